"""Saved flights: the round trip keeps every array and the metadata; foreign, missing and
pickled files are refused with a RecordFormatError."""

import json

import numpy as np
import pytest

from eshpc import QuadrotorSE3Controller, Record, RecordFormatError, StepForce, SystemParams, simulate, swing_state
from eshpc.sim.plant import Plant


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
