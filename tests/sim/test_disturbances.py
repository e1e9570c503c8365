"""The disturbances and the gripper: step windows, magnitudes and directions against their
definitions, the minimum-jerk gripper against its hand-derived polynomial, validation."""

import numpy as np
import pytest

from eshpc import PayloadMotion, Plant, QuadrotorSE3Controller, StepForce, StepMoment, X, make_state, simulate


def test_step_force_and_moment_windows(params):
    force = StepForce(0.6, (0, 1, 0), start=0.1, duration=0.5)
    moment = StepMoment(0.04, (1, 0, 0), start=0.2, duration=0.5)
    plant = Plant(params, disturbances=[force, moment])
    assert np.allclose(plant.w(0.05), 0)
    np.testing.assert_allclose(plant.w(0.1)[0:3], [0, 0.6, 0])
    np.testing.assert_allclose(plant.w(0.3)[6:9], [0.04, 0, 0])
    assert np.allclose(plant.w(0.6)[0:3], 0) and np.allclose(plant.w(0.7), 0)
    rec = simulate(QuadrotorSE3Controller(params), make_state(params), 1.0, plant=plant)
    active = (rec.t >= 0.1) & (rec.t < 0.6)
    np.testing.assert_allclose(rec.F_L[active], [[0, 0.6, 0]] * active.sum())
    assert np.all(rec.F_L[~active] == 0)
    assert rec.x[-1, X.xL][1] > 0.01  # pushed along +y


def test_bad_disturbances_are_rejected():
    with pytest.raises(ValueError, match="direction"):
        StepForce(0.6, (0, 0, 0))
    with pytest.raises(ValueError, match="duration"):
        StepForce(0.6, (1, 0, 0), duration=0)
    with pytest.raises(ValueError, match="target"):
        StepForce(0.6, (1, 0, 0), target="camera")
    with pytest.raises(ValueError, match="magnitude"):
        StepMoment(float("nan"))
    with pytest.raises(ValueError, match="offsets"):
        PayloadMotion(offsets=[[0, 0]])


# -- the disturbances on their own, against their definitions -----------------------------

def test_step_force_is_zero_outside_its_window_and_the_stated_vector_inside():
    f = StepForce(0.5, (0.0, 3.0, 4.0), start=1.0, duration=0.25)  # direction normalised: (0, 0.6, 0.8)
    for t in (0.0, 0.999, 1.25, 1.2500001, 7.0):
        np.testing.assert_array_equal(f.w(t), np.zeros(9))
        assert not f.active(t)
    for t in (1.0, 1.1, 1.2499):
        np.testing.assert_allclose(f.w(t), [0, 0.3, 0.4, 0, 0, 0, 0, 0, 0], atol=1e-15)
        assert f.active(t)
    on_quad = StepForce(2.0, (-1.0, 0.0, 0.0), start=0.0, duration=1.0, target="quadrotor")
    np.testing.assert_allclose(on_quad.w(0.0), [0, 0, 0, -2.0, 0, 0, 0, 0, 0], atol=0)


def test_step_moment_acts_on_the_body_for_its_window():
    m = StepMoment(0.04, (1.0, -1.0, 0.0), start=2.0, duration=0.5)
    np.testing.assert_array_equal(m.w(1.99), np.zeros(9))
    np.testing.assert_array_equal(m.w(2.5), np.zeros(9))
    c = 0.04 / np.sqrt(2)
    np.testing.assert_allclose(m.w(2.0), [0, 0, 0, 0, 0, 0, c, -c, 0], atol=1e-15)
    assert np.linalg.norm(m.w(2.3)) == pytest.approx(0.04, rel=1e-15)


def test_defaults_are_the_papers_push_and_moment():
    """0.6 N for 0.5 s on the payload and 0.04 N m for 0.5 s on the quadrotor (Section VI-B)."""
    f, m = StepForce(), StepMoment()
    assert (f.magnitude, f.duration, f.target) == (0.6, 0.5, "payload")
    assert (m.magnitude, m.duration) == (0.04, 0.5)


@pytest.mark.parametrize("make,words", [
    (lambda: StepForce(-0.1), "magnitude"),
    (lambda: StepForce("strong"), "magnitude"),
    (lambda: StepForce(0.6, (1, 0)), "direction"),
    (lambda: StepForce(0.6, (1, np.nan, 0)), "direction"),
    (lambda: StepForce(0.6, start=-1.0), "start"),
    (lambda: StepForce(0.6, start=float("inf")), "start"),
    (lambda: StepForce(0.6, duration=-0.5), "duration"),
    (lambda: StepMoment(0.04, (0, 0, 0)), "axis"),
    (lambda: StepMoment(0.04, "up"), "StepMoment.axis must be a finite 3-vector"),
    (lambda: StepForce(0.6, ("x", 0, 0)), "StepForce.direction must be a finite 3-vector"),
    (lambda: StepMoment(0.04, duration=0.0), "duration"),
    (lambda: PayloadMotion(offsets=[]), "offsets"),
    (lambda: PayloadMotion(offsets=[(0, 0, np.nan)]), "offsets"),
    (lambda: PayloadMotion(segment_time=0.0), "segment_time"),
    (lambda: PayloadMotion(hold_time=-1.0), "hold_time"),
    (lambda: PayloadMotion(grasp_time=2.0, release_time=1.0), "release_time"),
])
def test_bad_arguments_raise_a_value_error_naming_them(make, words):
    with pytest.raises(ValueError, match=words):
        make()


def test_gripper_follows_the_minimum_jerk_blend():
    """Each segment is a + p(tau) (b - a) with p = 10 tau^3 - 15 tau^4 + 6 tau^5: at mid-segment
    p = 1/2, p' = 15/8 and p'' = 0; the velocity and acceleration are its time derivatives."""
    g = PayloadMotion(offsets=[(0.0, 0.0, 0.2), (0.4, 0.0, 0.2)], grasp_time=1.0, segment_time=2.0,
                      hold_time=0.5)
    assert g.release_time == pytest.approx(1.0 + 2 * (2.0 + 0.5))  # default: after the last hold
    assert not g.held(0.99) and g.held(1.0) and g.held(5.99) and not g.held(6.0)
    for t in (0.0, 0.999):
        assert all(np.array_equal(a, np.zeros(3)) for a in g.offset(t))
    p, v, a = g.offset(1.0 + 1.0)  # middle of the first segment
    np.testing.assert_allclose(p, [0, 0, 0.1], atol=1e-15)
    np.testing.assert_allclose(v, [0, 0, 15 / 8 * 0.2 / 2.0], atol=1e-15)
    np.testing.assert_allclose(a, [0, 0, 0], atol=1e-14)
    p, v, a = g.offset(1.0 + 2.0 + 0.25)  # holding at the first offset
    np.testing.assert_allclose(p, [0, 0, 0.2], atol=0)
    assert not v.any() and not a.any()
    p, _, _ = g.offset(1.0 + 2.5 + 0.5)  # a quarter into the second segment
    tau = 0.25
    np.testing.assert_allclose(p, [0.4 * (10 * tau**3 - 15 * tau**4 + 6 * tau**5), 0, 0.2], atol=1e-15)
    np.testing.assert_allclose(g.offset(100.0)[0], [0.4, 0, 0.2], atol=0)  # after the last: held there
    h = 1e-6
    for t in np.linspace(1.01, 5.9, 37):  # velocity and acceleration are the derivatives of the position
        (pm, vm, _), (_, v0, a0), (pp, vp, _) = g.offset(t - h), g.offset(t), g.offset(t + h)
        np.testing.assert_allclose((pp - pm) / (2 * h), v0, atol=1e-7)
        np.testing.assert_allclose((vp - vm) / (2 * h), a0, atol=1e-5)


def test_saved_disturbances_rebuild_the_same_inputs():
    from eshpc.sim.disturbances import disturbance_from_dict

    ds = [StepForce(0.7, (0, 1, 1), start=0.3, duration=0.2, target="quadrotor"), StepMoment(0.02, (0, 0, 1)),
          PayloadMotion(offsets=[(0.1, 0.0, 0.2)], grasp_time=0.5, release_time=3.0)]
    for d in ds:
        back = disturbance_from_dict(d.to_dict())
        assert type(back) is type(d)
        for t in np.linspace(0, 4, 81):
            if isinstance(d, PayloadMotion):
                assert back.held(t) == d.held(t)
                for x, y in zip(back.offset(t), d.offset(t)):
                    np.testing.assert_array_equal(x, y)
            else:  # the saved unit vector is normalised again: equal to the last bit or two
                np.testing.assert_allclose(back.w(t), d.w(t), rtol=1e-15, atol=0)
    with pytest.raises(ValueError, match="unknown disturbance kind"):
        disturbance_from_dict({"kind": "wind"})
    with pytest.raises(ValueError, match="not a disturbance"):
        disturbance_from_dict(["step_force"])
