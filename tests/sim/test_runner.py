"""The closed-loop runner: controller rate and zero-order hold, failures counted not fatal,
divergence ends a flight cleanly, argument validation."""

import numpy as np
import pytest

import eshpc
from eshpc import QuadrotorSE3Controller, make_state, simulate


class Recorder:
    name = "recorder"

    def __init__(self, params, fail_at=(), nan_at=()):
        self.inner = QuadrotorSE3Controller(params)
        self.calls = []
        self.fail_at, self.nan_at = set(fail_at), set(nan_at)

    def reset(self):
        self.calls = []

    def __call__(self, t, x, s):
        k = len(self.calls)
        self.calls.append(t)
        if k in self.fail_at:
            raise RuntimeError("QP infeasible")
        if k in self.nan_at:
            return np.full(4, np.nan)
        return self.inner(t, x, s)


def test_controller_runs_at_its_rate_with_zero_order_hold(params):
    c = Recorder(params)
    rec = simulate(c, make_state(params), 1.0)
    np.testing.assert_allclose(c.calls, np.arange(150) / 150, atol=1e-12)
    np.testing.assert_allclose(rec.t, np.arange(501) / 500, atol=1e-12)
    # the input recorded at plant time t is the command of the last control instant <= t
    k_ctrl = np.floor(rec.t[:-1] * 150 + 1e-9).astype(int)
    changes = np.flatnonzero(np.any(np.diff(rec.u[:-1], axis=0) != 0, axis=1)) + 1
    assert set(np.unique(k_ctrl[changes])) <= set(range(150))
    assert np.all(np.diff(k_ctrl)[changes - 1] == 1)  # u only changes where a new control period began


def test_controller_failures_are_counted_not_fatal(params):
    c = Recorder(params, fail_at={10, 11}, nan_at={20})
    rec = simulate(c, make_state(params), 0.5)
    assert rec.metadata["controller_failures"] == 3
    kinds = [e for e in rec.events if e["kind"] == "controller_failure"]
    assert len(kinds) == 3 and "QP infeasible" in kinds[0]["error"]
    assert np.all(np.isfinite(rec.x)) and rec.t[-1] == pytest.approx(0.5)


def test_diverging_plant_ends_the_flight_cleanly(params):
    def crazy(t, x, s):
        return np.array([1e200, 1e200, 0, 0])
    rec = simulate(crazy, make_state(params), 1.0)
    assert rec.metadata["diverged"] and rec.t[-1] < 1.0
    assert np.all(np.isfinite(rec.x))


def test_simulate_validates_arguments(params):
    with pytest.raises(ValueError, match="duration"):
        simulate(QuadrotorSE3Controller(params), make_state(params), -1)
    with pytest.raises(ValueError, match="control_rate_hz"):
        simulate(QuadrotorSE3Controller(params), make_state(params), 1, control_rate_hz=150.5)
    with pytest.raises(ValueError, match="callable"):
        simulate(42, make_state(params), 1)


def test_simulate_records_where_the_time_goes(params):
    """metadata['timing_s']: controller, plant, sensors, estimator and runner add up to the loop."""
    from eshpc.estimation import StateEstimator

    rec = simulate(QuadrotorSE3Controller(params), make_state(params), 0.1, params=params,
                   estimator=StateEstimator(params))
    tm = rec.metadata["timing_s"]
    parts = ("controller_s", "plant_s", "sensors_s", "estimator_s", "runner_s")
    assert all(tm[k] >= 0 for k in parts) and tm["sensors_s"] > 0 and tm["plant_s"] > 0
    assert sum(tm[k] for k in parts) == pytest.approx(tm["total_s"], rel=1e-9)


def test_diagnostics_that_come_and_go_are_aligned_with_nan(params):
    """A controller's diagnostics become columns of ``record.controller``, one entry per control
    step: a key first seen later is NaN before, a key missing at a step is NaN there."""

    class Moody(Recorder):
        def __call__(self, t, x, s):
            k = len(self.calls)
            self.diagnostics = {"always": float(k)}
            if k % 3 == 0:
                self.diagnostics["every_third"] = 1.0
            if k >= 5:
                self.diagnostics["late"] = 2.0
            return super().__call__(t, x, s)

    rec = simulate(Moody(params), make_state(params), 0.1)
    c = rec.controller
    n = len(c["t"])
    assert n == 15 and all(len(c[k]) == n for k in ("step_ms", "always", "every_third", "late"))
    np.testing.assert_array_equal(c["always"], np.arange(n))
    np.testing.assert_array_equal(np.isnan(c["every_third"]), np.arange(n) % 3 != 0)
    np.testing.assert_array_equal(np.isnan(c["late"]), np.arange(n) < 5)


def _same_flight(a, b):
    for name in ("t", "x", "u", "s", "tension", "F_L", "F_Q", "tau_ext"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    timing = ("step_ms", "solve_ms", "t_linearize_ms", "t_condense_ms", "t_qp_ms")
    assert set(a.controller) == set(b.controller)
    for k in a.controller:
        if k not in timing:
            assert np.array_equal(a.controller[k], b.controller[k], equal_nan=True), k
    assert a.events == b.events


@pytest.mark.parametrize("controller", ["es-hpc-mpc", "baseline", "geometric"])
def test_a_branched_flight_is_the_flight_flown_from_the_start(controller):
    """Flight.branch copies everything (plant, controller with its plan and warm start, estimator
    with its random generator, the record so far): a push added to a branch at 1.5 s gives, bit
    for bit, the flight that had the push from the start, and the trunk flown on is the flight
    without it."""
    from eshpc.sim.disturbances import StepForce
    from eshpc.study.flights import _set_up_flight

    args = dict(speed=2.5, disturbance="none", magnitude=None, disturbance_duration=0.5, disturbance_start=1.5,
                mass_factor=1.0, duration=3.0, seed=3, params=eshpc.SystemParams(), progress=False,
                controller_options={"verbose": False}, state="estimated", payload_motion=None, sensor_config=None,
                estimator_options=None, controller_hook=None)
    trunk, _ = _set_up_flight(controller, "lissajous", **args)
    trunk.run(1.5)
    assert trunk.tick == trunk.split_tick(1.5) == 1.5 * trunk.base
    push = [StepForce(0.7, (1.0, 0.0, 0.0), start=1.5, duration=0.5)]
    branch = trunk.branch(push).run().record()
    alone, _ = _set_up_flight(controller, "lissajous", **{**args, "disturbance": push})
    _same_flight(branch, alone.run().record())
    plain, _ = _set_up_flight(controller, "lissajous", **args)
    _same_flight(trunk.run().record(), plain.run().record())
    assert branch.metadata["disturbances"] == [push[0].to_dict()]


def test_a_branch_refuses_a_push_that_has_begun(params):
    from eshpc.sim.disturbances import StepForce
    from eshpc.sim.runner import Flight

    f = Flight(QuadrotorSE3Controller(params), make_state(params), 1.0)
    with pytest.raises(RuntimeError, match="before the flight has run"):
        f.record()
    f.run(0.5)
    with pytest.raises(ValueError, match="at or after the branching instant"):
        f.branch([StepForce(0.6, start=0.2)])
    assert len(f.branch([StepForce(0.6, start=0.5)]).run().record().t) == len(f.run().record().t)
