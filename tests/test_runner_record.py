import json
import zipfile

import numpy as np
import pytest

from eshpc import (QuadrotorSE3Controller, Record, RecordFormatError, StepForce, SystemParams, make_state,
                   simulate, swing_state)
from eshpc.sim.plant import Plant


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


def test_record_round_trip(tmp_path, params):
    plant = Plant(params.replace(m_L=0.15), disturbances=[StepForce(start=0.2, duration=0.1)])
    rec = simulate(QuadrotorSE3Controller(params), swing_state(params), 0.5, plant=plant, seed=7,
                   metadata={"scenario": "test"})
    path = rec.save(tmp_path / "run")
    assert path.suffix == ".npz"
    back = Record.load(path)
    for name in ("t", "x", "u", "s", "tension", "F_L", "F_Q", "tau_ext"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    assert back.controller.keys() == rec.controller.keys()
    for k in rec.controller:
        np.testing.assert_array_equal(back.controller[k], rec.controller[k])
    assert back.events == json.loads(json.dumps(rec.events))
    assert back.metadata["seed"] == 7 and back.metadata["scenario"] == "test"
    assert SystemParams.from_dict(back.metadata["plant_params"]).m_L == 0.15
    assert back.metadata["environment"]["packages"]["casadi"]
    assert back.metadata["disturbances"][0]["kind"] == "step_force"


def test_foreign_files_are_rejected(tmp_path):
    txt = tmp_path / "notes.npz"
    txt.write_text("hello")
    with pytest.raises(RecordFormatError, match="not a readable"):
        Record.load(txt)
    with pytest.raises(RecordFormatError, match="no such file"):
        Record.load(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.arange(3))
    with pytest.raises(RecordFormatError, match="not an eshpc record"):
        Record.load(other)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, metadata_json=np.array(json.dumps({"format": "something/9"})))
    with pytest.raises(RecordFormatError, match="unsupported record format"):
        Record.load(wrong)


def test_pickled_content_is_never_loaded(tmp_path):
    evil = tmp_path / "evil.npz"
    np.savez(evil, t=np.array([{"a": 1}], dtype=object),
             metadata_json=np.array(json.dumps({"format": "eshpc-record/1"})))
    with pytest.raises(RecordFormatError):
        Record.load(evil)
