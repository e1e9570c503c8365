"""The plant simulator: against solve_ivp, conservation laws and analytic solutions."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eshpc import (PayloadMotion, Plant, QuadrotorSE3Controller,
                   X, drop_state, hybrid_dynamics, make_state, simulate, swing_state)
from eshpc.verify.lagrangian import energy, momentum
from eshpc.model.so3 import quat_from_axis_angle

E3 = np.array([0.0, 0.0, 1.0])


def run_open_loop(plant, x0, u_of_t, T):
    plant.reset(x0)
    xs, ss, events = [plant.x], [plant.s], []
    n = int(round(T / plant.dt))
    for k in range(n):
        info = plant.step(u_of_t(k * plant.dt))
        events += info.events
        xs.append(plant.x)
        ss.append(plant.s)
    return np.array(xs), np.array(ss), events


@pytest.mark.parametrize("mode", ["taut", "slack"])
def test_rk4_plant_matches_solve_ivp_within_a_mode(params, mode):
    """2 s of flight with a time-varying torque: the 500 Hz RK4 plant (with its
    projections) against an adaptive 8th-order solve_ivp of the same model."""
    f = hybrid_dynamics(params)
    if mode == "taut":
        x0 = swing_state(params, 10.0)
        s, T = 1, 2.0
    else:  # payload thrown upward inside the slack sphere, quadrotor hovering alone
        x0 = make_state(params, x_L=[0.0, 0.0, 1.0 - 0.3], v_L=[0.3, 0.0, 1.2])
        s, T = 0, 0.25
    hover = params.total_mass * params.g if s else params.m_Q * params.g
    # inputs held over each plant step (zero-order hold), as the simulator applies them
    dt = 1 / 500
    def u_zoh(t):
        tk = np.floor(t / dt + 1e-9) * dt
        return np.array([hover * (1 + 0.05 * np.sin(3 * tk)), 1e-4 * np.sin(5 * tk), 2e-4, -1e-4])
    plant = Plant(params)
    xs, ss, events = run_open_loop(plant, x0, u_zoh, T)
    assert set(ss) == {s}, f"left the {mode} mode: {events}"
    t_eval = np.arange(xs.shape[0]) * dt
    # integrate each ZOH interval separately so the reference sees the same inputs
    ref = [x0]
    x = x0
    for k in range(len(t_eval) - 1):
        uk = u_zoh(t_eval[k])
        sol = solve_ivp(lambda t, y: np.asarray(f(y, uk, s)).ravel(), (t_eval[k], t_eval[k + 1]), x,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    pos = np.r_[X.xL.start:X.vQ.stop]
    err = np.abs(xs[:, pos] - ref[:, pos]).max()
    assert err < 1e-8, err
    assert np.abs(xs[:, X.q] - ref[:, X.q]).max() < 1e-8


def test_impact_time_momentum_and_energy(params):
    """Payload dropped from rest h below the taut length, quadrotor hovering alone
    (f = m_Q g, so it stays put until the cable catches): the impact happens at
    t* = sqrt(2 h / g), conserves momentum and dissipates exactly mu v_n^2 / 2."""
    h = 0.2
    x0 = make_state(params, x_L=[0.0, 0.0, 1.0 - (params.l - h)])
    plant = Plant(params)
    plant.reset(x0)
    assert plant.s == 0
    u = np.array([params.m_Q * params.g, 0, 0, 0])
    t_star = np.sqrt(2 * h / params.g)
    n = int(np.ceil(t_star / plant.dt))
    for _ in range(n - 1):
        plant.step(u)
    before = plant.x
    info = plant.step(u)
    impacts = [e for e in info.events if e["kind"] == "impact"]
    assert len(impacts) == 1 and plant.s == 1
    ev = impacts[0]
    assert ev["t"] == pytest.approx(t_star, abs=1e-9)
    v_n = params.g * t_star
    assert ev["closing_speed"] == pytest.approx(v_n, rel=1e-9)
    assert ev["energy_loss"] == pytest.approx(0.5 * params.reduced_mass * v_n**2, rel=1e-9)
    assert ev["energy_loss"] > 0
    # momentum: only gravity and thrust act across the step (impulse is internal)
    after = plant.x
    p0 = momentum(params, before[X.vL], before[X.vQ])
    p1 = momentum(params, after[X.vL], after[X.vQ])
    ext = (u[0] - params.total_mass * params.g) * E3 * plant.dt
    np.testing.assert_allclose(p1 - p0, ext, atol=1e-12)
    # after the catch both move together along the cable
    xi = (after[X.xL] - after[X.xQ]) / params.l
    assert abs(xi @ (after[X.vL] - after[X.vQ])) < 1e-12


def test_impact_never_gains_energy(params, rng):
    for _ in range(30):
        x0 = make_state(params, x_L=np.array([0, 0, 1.0]) + 0.5 * params.l * np.array([0.3, 0.2, -1.0]),
                        v_L=rng.normal(size=3) * 2, v_Q=rng.normal(size=3))
        plant = Plant(params)
        plant.reset(x0)
        u = np.array([params.m_Q * params.g, 0, 0, 0])
        for _ in range(300):
            info = plant.step(u)
            for e in info.events:
                if e["kind"] == "impact":
                    assert e["energy_loss"] >= 0


def test_taut_to_slack_when_tension_would_be_negative(params):
    """Upside down, the thrust pushes the quadrotor towards the payload: the cable
    must go slack and the payload then falls freely."""
    q = quat_from_axis_angle([1, 0, 0], np.pi)
    x0 = make_state(params, q=q)
    plant = Plant(params)
    plant.reset(x0)
    assert plant.s == 1
    info = plant.step(np.array([5.0, 0, 0, 0]))
    assert plant.s == 0 and any(e["kind"] == "slack" for e in info.events)
    x1 = plant.x
    for _ in range(20):
        plant.step(np.array([5.0, 0, 0, 0]))
    t = plant.t
    np.testing.assert_allclose(plant.x[X.xL][2], x0[X.xL][2] - 0.5 * params.g * t**2, atol=1e-12)
    assert x1[X.xL][2] < x0[X.xL][2]


def test_free_fall_of_the_payload_in_slack_mode(params):
    x0 = drop_state(params, drop=0.3)
    plant = Plant(params)
    plant.reset(x0)
    u = np.array([params.m_Q * params.g, 0, 0, 0])
    for _ in range(50):
        plant.step(u)
    t = plant.t
    expected = x0[X.xL] - 0.5 * params.g * t**2 * E3
    np.testing.assert_allclose(plant.x[X.xL], expected, atol=1e-12)
    assert plant.s == 0


def test_work_energy_balance_in_taut_mode(params):
    """Thrust and torque power equals the rate of change of the total energy."""
    ctrl = QuadrotorSE3Controller(params, position=(0.2, -0.1, 1.1))
    rec = simulate(ctrl, swing_state(params, 25.0), 4.0)
    assert np.all(rec.s == 1)
    x = rec.x
    E = np.array([energy(params, r[X.xL], r[X.vL], r[X.xQ], r[X.vQ], r[X.omega]) for r in x])
    from eshpc.verify.lagrangian import rotation_matrix
    power = np.array([r_u[0] * (rotation_matrix(r[X.q]) @ E3) @ r[X.vQ] + r_u[1:] @ r[X.omega]
                      for r, r_u in zip(x, rec.u)])
    # the input is piecewise constant, so integrate power per step with the input of that step
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[:-1] + np.array(
        [rec.u[k, 0] * (rotation_matrix(x[k + 1][X.q]) @ E3) @ x[k + 1][X.vQ] + rec.u[k, 1:] @ x[k + 1][X.omega]
         for k in range(len(x) - 1)])) * np.diff(rec.t))])
    scale = np.abs(E - E[0]).max()
    assert scale > 0.05  # the check is not vacuous
    assert np.abs((E - E[0]) - work).max() < 1e-3 * scale


@pytest.mark.slow
def test_no_drift_over_a_long_flight(params):
    ctrl = QuadrotorSE3Controller(params)
    rec = simulate(ctrl, swing_state(params, 30.0), 60.0)
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    assert np.abs(d - params.l).max() < 1e-12
    assert np.abs(np.linalg.norm(rec.x[:, X.q], axis=1) - 1).max() < 1e-14
    assert np.all(rec.s == 1) and np.all(np.isfinite(rec.x))


def test_gripper_prescribes_the_payload_and_slackens_the_cable(params):
    motion = PayloadMotion(offsets=[(0.0, 0.0, 0.2), (0.0, 0.0, 0.0)], grasp_time=0.5,
                           segment_time=1.0, hold_time=0.5)
    plant = Plant(params, payload_motion=motion)
    rec = simulate(QuadrotorSE3Controller(params), make_state(params), 4.0, plant=plant)
    grasp = rec.x[np.searchsorted(rec.t, 0.5), X.xL]
    k = np.searchsorted(rec.t, 0.5 + 1.0 + 0.25)  # during the hold at +0.2 m
    np.testing.assert_allclose(rec.x[k, X.xL], grasp + [0, 0, 0.2], atol=1e-9)
    assert rec.s[k] == 0  # lifted: the cable is slack
    kinds = {e["kind"] for e in rec.events}
    assert {"grasp", "release", "slack", "taut"} <= kinds
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    assert d.max() <= params.l * (1 + 1e-9)


def test_plant_input_validation(params):
    plant = Plant(params)
    with pytest.raises(RuntimeError, match="reset"):
        plant.step(np.zeros(4))
    with pytest.raises(ValueError, match="shape"):
        plant.reset(np.zeros(5))
    x = make_state(params)
    bad = x.copy(); bad[X.q] = [2, 0, 0, 0]
    with pytest.raises(ValueError, match="quaternion"):
        plant.reset(bad)
    far = x.copy(); far[X.xL] = x[X.xQ] - [0, 0, 2 * params.l]
    with pytest.raises(ValueError, match="longer than the cable"):
        plant.reset(far)
    plant.reset(x)
    with pytest.raises(ValueError, match="non-finite"):
        plant.step([np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="rate_hz"):
        Plant(params, rate_hz=-5)
    with pytest.raises(ValueError, match="SystemParams"):
        Plant({"m_Q": 1})


def _flip_flop_input(params):
    """Upside down for a while (the cable goes slack), then hover thrust (it catches again)."""
    def u(k):
        return np.array([5.0, 0.01, 0, 0]) if k < 15 else np.array([params.total_mass * params.g * 1.05, 0, 0.002, 0])
    return u


def test_prepare_gives_the_same_bits_as_separate_calls(params):
    """The fused evaluation (Plant.prepare: tension, xdot and the RK4 step in one CasADi call)
    is only an optimisation: through taut -> slack -> impact -> taut, with whole and split
    steps, the states, tensions, derivatives and events are bit for bit those of the
    separate calls."""
    from eshpc.sim.disturbances import StepForce

    x0 = make_state(params, q=quat_from_axis_angle([1, 0, 0], np.pi))
    a = Plant(params, disturbances=[StepForce(0.6, start=0.01, duration=0.03)])
    b = Plant(params, disturbances=[StepForce(0.6, start=0.01, duration=0.03)])
    a.reset(x0)
    b.reset(x0)
    u_of = _flip_flop_input(params)
    kinds = set()
    for k in range(400):
        u = u_of(k)
        dt = a.dt if k % 3 else a.dt / 3  # split steps as at control instants
        b.prepare(u, dt)
        assert a.tension(u) == b.tension(u)
        assert np.array_equal(a.xdot(u), b.xdot(u))
        ia, ib = a.step(u, dt), b.step(u, dt)
        assert ia.events == ib.events and ia.tension == ib.tension
        kinds |= {e["kind"] for e in ia.events}
        assert np.array_equal(a.x, b.x) and a.s == b.s and a.t == b.t
    assert {"slack", "impact", "taut"} <= kinds


def test_prepare_for_another_input_or_step_is_ignored(params):
    """A prepared evaluation is used only for the same state, input and step length."""
    x0 = make_state(params)
    a, b = Plant(params), Plant(params)
    a.reset(x0)
    b.reset(x0)
    u = np.array([params.total_mass * params.g * 1.01, 0, 0, 0])
    b.prepare(u + 0.1, a.dt)  # another input: not used
    assert a.tension(u) == b.tension(u)
    b.prepare(u, a.dt / 2)  # another step length: not used by step(u, dt)
    a.step(u)
    b.step(u)
    assert np.array_equal(a.x, b.x)


def test_advance_gives_the_bits_of_single_steps(params):
    """Plant.advance (a control period's steps in one compiled call) is only an optimisation:
    through taut -> slack -> impact -> taut under a push, with the uneven steps of a 150 Hz
    period on a 500 Hz plant, its states, tensions and derivatives at every step start are bit
    for bit those of prepare + step one at a time; it declines (None, plant unchanged) exactly
    where a step switches mode, and takes the other periods."""
    from eshpc.sim.disturbances import StepForce

    x0 = make_state(params, q=quat_from_axis_angle([1, 0, 0], np.pi))
    push = [StepForce(0.6, start=0.01, duration=0.03)]
    a, b = Plant(params, disturbances=push), Plant(params, disturbances=push)
    a.reset(x0)
    b.reset(x0)
    u_of = _flip_flop_input(params)
    patterns = [(3, 3, 3, 1), (2, 3, 3, 2), (1, 3, 3, 3)]  # ticks of 1/1500 s in each period
    used = declined = 0
    for k in range(120):
        u = u_of(k // 3)
        dts = tuple(n / 1500 for n in patterns[k % 3])
        before = (b.x, b.s, b.t)
        res = b.advance(u, dts)
        starts, fcs, xds, events = [], [], [], []
        for dt in dts:
            a.prepare(u, dt)
            starts.append(a.x)
            fcs.append(a.tension(u))
            xds.append(a.xdot(u))
            events += a.step(u, dt).events
        if res is None:
            declined += 1
            assert np.array_equal(b.x, before[0]) and (b.s, b.t) == before[1:]
            for dt in dts:
                b.step(u, dt)
        else:
            used += 1
            assert not events  # taken only where no step switches mode
            Xs, fc, xd, _ = res
            assert np.array_equal(Xs[:-1], np.array(starts)) and np.array_equal(xd, np.array(xds))
            assert [max(f, 0.0) if b.s == 1 else 0.0 for f in fc] == fcs
        assert np.array_equal(a.x, b.x) and a.s == b.s and a.t == b.t
        if events:
            assert res is None
    assert used > 80 and declined >= 2  # the taut -> slack period and the impact period


def test_runner_gives_the_same_flight_with_and_without_advance(params):
    """A flight on the estimator (IMU sampled at the plant rate) through slack and taut phases
    records the same numbers whether the runner takes whole periods (Plant.advance) or steps."""
    from eshpc.estimation import StateEstimator
    from eshpc.sim.disturbances import StepForce

    class StepByStep(Plant):
        def advance(self, u, dts):
            return None

    x0 = make_state(params, q=quat_from_axis_angle([1, 0, 0], np.pi))
    u_of = _flip_flop_input(params)

    def fly(cls):
        # no ground: the upside-down vehicle falls through z = 0 within the second it needs
        plant = cls(params, disturbances=[StepForce(0.6, start=0.05, duration=0.1)], ground=None)
        return simulate(lambda t, x, s: u_of(int(t * 150)), x0, 1.0, plant=plant,
                        estimator=StateEstimator(params))

    r1, r2 = fly(Plant), fly(StepByStep)
    for name in ("t", "x", "u", "s", "tension", "F_L"):
        assert np.array_equal(getattr(r1, name), getattr(r2, name)), name
    assert np.array_equal(r1.controller["x_hat"], r2.controller["x_hat"])
    assert r1.events == r2.events and {"slack", "taut"} <= {e["kind"] for e in r1.events}
