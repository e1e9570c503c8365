"""Fault injection on the sensors and the solver: the flight goes on, the estimator's
uncertainty says what it knows, and every fault is counted, never a crash or a NaN."""

import numpy as np
import pytest

from eshpc.study.flights import fly
from eshpc.estimation.sensors import SensorConfig
from eshpc.state import X


def _hover_flight(config, duration=6.0, controller="geometric"):
    return fly(controller, "hover", duration=duration, state="estimated", sensor_config=config, seed=3)


@pytest.mark.slow
def test_vio_dropout_lets_the_quadrotor_estimate_drift_then_recover():
    rec, _ = _hover_flight(SensorConfig(vio_dropouts=((2.0, 3.5),)))
    tc = rec.controller["t"]
    err = np.linalg.norm(rec.controller["x_hat"][:, X.xQ] - rec.x[np.searchsorted(rec.t, tc)][:, X.xQ], axis=1)
    before, during, after = err[tc < 2.0].max(), err[(tc > 3.0) & (tc < 3.5)].max(), err[tc > 5.0].max()
    assert during > 2 * before  # IMU-only dead reckoning drifts
    assert after < 0.5 * during  # VIO back: the estimate returns
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]


@pytest.mark.slow
def test_camera_outliers_are_survived_and_counted():
    cfg = SensorConfig(camera_outlier_rate=0.2)
    rec, _ = _hover_flight(cfg)
    nis = rec.controller["est_nis"]
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]
    assert np.nanmax(nis) > 30  # outliers show up as huge innovations
    clean, _ = _hover_flight(SensorConfig())
    assert np.nanmax(clean.controller["est_nis"]) < np.nanmax(nis)

    def payload_error(r):
        tc = r.controller["t"]
        return np.abs(r.controller["x_hat"][:, X.xL] - r.x[np.searchsorted(r.t, tc)][:, X.xL]).max()

    gated, _ = fly("geometric", "hover", duration=6.0, state="estimated", sensor_config=cfg, seed=3,
                   estimator_options={"outlier_gate": 50.0})
    assert gated.controller["est_rejected"][-1] > 10  # the gate caught outliers
    assert payload_error(gated) < 0.3 * payload_error(rec)  # and kept the payload estimate sane


@pytest.mark.slow
def test_injected_solver_failures_and_nans_are_survived_and_counted():
    from eshpc.study.robustness import fault_flights

    res = {r["fault"]: r for r in fault_flights(faults=("none", "NaN solution for 0.1 s", "QP fails for 0.1 s"),
                                               duration=4.0)}
    assert res["none"]["fallbacks"] == 0
    for name in ("NaN solution for 0.1 s", "QP fails for 0.1 s"):
        r = res[name]
        assert r["error"] is None and not r["diverged"]
        assert 14 <= r["fallbacks"] <= 16  # 0.1 s at 150 Hz: every solve in the window fell back
        assert r["hover_fallbacks"] == r["fallbacks"] - 5  # five shifted plans, then hover
        assert np.isfinite(r["payload_rmse_m"])


def test_outcomes_are_classified_by_their_stated_rules():
    from eshpc.study.metrics import classify

    assert classify({"final_error_m": 0.1, "violation": False, "min_quad_height_m": 1.4}) == "ok"
    assert classify({"final_error_m": 0.1, "violation": True, "min_quad_height_m": 1.4}) == "left view"
    assert classify({"final_error_m": 0.7, "violation": True, "min_quad_height_m": 1.4}) == "diverged"
    assert classify({"final_error_m": 0.1, "violation": False, "ground_contact": True}) == "crashed"
    assert classify({"final_error_m": 0.1, "violation": False, "min_quad_height_m": 0.1}) == "ok"  # low, not down
    assert classify({"error": "RuntimeError: x", "diverged": True}) == "crashed"


@pytest.mark.slow
def test_a_long_flight_does_not_drift():
    from eshpc.study.robustness import long_flight

    r = long_flight("geometric", minutes=0.5)
    assert r.duration_s == 30.0
    assert r.max_taut_length_error_m < 1e-12 and r.max_quaternion_norm_error < 1e-12
    assert r.payload_rmse_m < 0.01


def test_the_detector_does_not_chatter_at_its_threshold():
    from eshpc.study.robustness import detector_chatter

    r = detector_chatter(duration=10.0)
    sw = r["switches"]
    assert sw["bare threshold"] > 100  # the raw condition flips with every noise sample
    assert sw["low-pass + hysteresis"] <= 6 < sw["low-pass only"]


@pytest.mark.slow
def test_ungated_spurious_detections_degrade_the_flight_but_never_end_it():
    """10 % wild detections wreck the ungated payload EKF's estimate; the estimator never ends the
    flight (it runs to its end or until the vehicle, following the estimate, takes the payload to
    the ground, a crash) and reports the filter's numerical failures (how many depends on the
    flight: the compiled prediction keeps P well conditioned here; dropping and counting a failed
    update is tested in tests/estimation/test_ekf.py)."""
    from eshpc.study.robustness import fault_flights

    (r,) = fault_flights(faults=("10 % spurious detections",), duration=4.0)
    assert r["error"] is None and len(r["record"]) > 0
    contact = r["record"].metadata["ground_contact"]
    assert abs(r["record"].t[-1] - 4.0) < 0.01 or (contact and r["outcome"] == "crashed")
    assert r["payload_rmse_m"] > 0.1  # degraded: the estimate is wrong, the controller follows it
    assert r["estimator_ekf_failures"] >= 0 and r["estimator_ukf_repairs"] >= 0  # reported


@pytest.mark.slow
def test_long_flights_in_parallel_equal_serial_and_are_reused_from_the_store(tmp_path):
    from eshpc.study.trial_store import TrialStore
    from eshpc.study.robustness import long_flight, long_flights

    store = TrialStore(tmp_path, "long-flights")
    par = long_flights(("geometric", "baseline"), minutes=0.1, jobs=2, store=store)
    ser = long_flight("baseline", minutes=0.1)
    assert [r.controller for r in par] == ["geometric", "baseline"]
    # the flight itself is deterministic; only the timing and memory fields differ between runs
    assert par[1].payload_rmse_m == ser.payload_rmse_m and par[1].duration_s == ser.duration_s
    assert par[1].max_taut_length_error_m == ser.max_taut_length_error_m
    again = long_flights(("geometric", "baseline"), minutes=0.1, jobs=2, store=store)
    assert again == par  # from the store: the same measured numbers, not a new flight
    assert isinstance(again[0].step_ms_first_minute, tuple)


def test_stored_fault_flights_come_back_with_their_records(tmp_path, monkeypatch):
    """fault_flights with a store: the second call flies nothing and gives the same numbers,
    records and references; a flight with other settings is flown."""
    import eshpc.study.robustness as rb
    from eshpc.study.trial_store import TrialStore

    store = TrialStore(tmp_path / "faults", "faults")
    kw = dict(faults=("none", "QP fails for 0.1 s"), duration=3.3)
    first = rb.fault_flights(store=store, **kw)
    assert store.saved == 4 and all(r["error"] is None for r in first)  # 2 x (numbers, record)

    def no_flying(*a, **k):
        raise AssertionError("flown although stored")

    monkeypatch.setattr(rb, "run_specs", no_flying)
    again = rb.fault_flights(store=store, **kw)
    assert store.reused == 4
    for a, b in zip(first, again):
        assert {k: v for k, v in a.items() if k not in ("record", "reference", "solver_fault")} == \
               {k: v for k, v in b.items() if k not in ("record", "reference", "solver_fault")}
        assert a["record"].x.tobytes() == b["record"].x.tobytes()
        assert np.array_equal(a["reference"].payload_positions(a["record"].t), b["reference"].payload_positions(b["record"].t))
    with pytest.raises(AssertionError, match="flown although stored"):
        rb.fault_flights(store=store, faults=("none",), duration=3.4)
