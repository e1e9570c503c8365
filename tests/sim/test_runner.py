"""The closed-loop runner: controller rate and zero-order hold, failures counted not fatal,
divergence ends a flight cleanly, argument validation."""

import numpy as np
import pytest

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
