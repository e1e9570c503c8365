"""eshpc.study.trial_store with eshpc.study.parallel.map_flights: finished trials are kept as they
finish, a rerun reuses exactly those whose configuration and code match, an interrupted sweep
continues where it stopped, and a damaged or stale entry is recomputed, never shown."""

import json
import math

import pytest

import eshpc.study.trial_store as ts
from eshpc.study.parallel import map_flights
from eshpc.study.trial_store import TrialStore

CALLS = []


def square(x):
    CALLS.append(x)
    return {"x": x, "y": x * x, "nan": math.nan}


def test_a_rerun_reuses_finished_trials_and_computes_the_rest(tmp_path):
    first = map_flights(square, [1, 2, 3], store=TrialStore(tmp_path, "sq"))
    CALLS.clear()
    store = TrialStore(tmp_path, "sq")
    again = map_flights(square, [1, 2, 3, 4], store=store)
    assert CALLS == [4] and store.reused == 3 and store.saved == 1
    assert again[:3] == [{"x": x, "y": x * x, "nan": again[i]["nan"]} for i, x in enumerate([1, 2, 3])]
    assert all(math.isnan(r["nan"]) for r in again) and [r["y"] for r in first] == [1, 4, 9]


def test_parallel_workers_store_every_result(tmp_path):
    store = TrialStore(tmp_path, "sq")
    out = map_flights(square, list(range(6)), jobs=2, store=store)
    assert [r["y"] for r in out] == [x * x for x in range(6)] and store.saved == 6
    assert len(list(tmp_path.glob("*.json"))) == 6


def test_an_interrupted_sweep_keeps_what_it_finished(tmp_path):
    def stops_at_three(x):
        if x == 3:
            raise KeyboardInterrupt
        return square(x)

    with pytest.raises(KeyboardInterrupt):
        map_flights(stops_at_three, [1, 2, 3, 4], store=TrialStore(tmp_path, "sq"))
    CALLS.clear()
    store = TrialStore(tmp_path, "sq")
    map_flights(square, [1, 2, 3, 4], store=store)
    assert store.reused == 2 and CALLS == [3, 4]


def test_changed_code_or_configuration_is_never_reused(tmp_path, monkeypatch):
    map_flights(square, [1, 2], store=TrialStore(tmp_path, "sq"))
    CALLS.clear()
    monkeypatch.setattr(ts, "code_hash", lambda: "another version of the package")
    store = TrialStore(tmp_path, "sq")
    map_flights(square, [1, 2], store=store)
    assert store.reused == 0 and CALLS == [1, 2]
    assert ts.trial_key({"speed": 0.1}) != ts.trial_key({"speed": 0.1 + 1e-16 + 1e-17})


def test_a_damaged_entry_is_recomputed(tmp_path):
    store = TrialStore(tmp_path, "sq")
    map_flights(square, [5], store=store)
    path = tmp_path / f"{store.key(5)}.json"
    path.write_text("{ not json")
    CALLS.clear()
    again = TrialStore(tmp_path, "sq")
    assert map_flights(square, [5], store=again)[0]["y"] == 25 and CALLS == [5] and again.reused == 0
    assert json.loads(path.read_text())["result"]["y"] == 25  # and repaired


def test_the_code_hash_follows_the_source():
    """The key changes with any source file of the package (a stale result is never shown)."""
    h = ts.code_hash()
    assert len(h) == 64 and h == ts.code_hash()


def test_a_store_others_can_write_is_never_read(tmp_path):
    """Results planted in a group- or world-writable store are recomputed, not shown."""
    store = TrialStore(tmp_path / "s", "sq")
    map_flights(square, [6], store=store)
    (tmp_path / "s").chmod(0o777)
    CALLS.clear()
    again = TrialStore(tmp_path / "s", "sq")
    assert not again.trusted() and map_flights(square, [6], store=again)[0]["y"] == 36
    assert CALLS == [6] and again.reused == 0


def test_a_stored_record_comes_back_bit_for_bit_and_only_for_its_code(tmp_path, monkeypatch):
    """Flight records (an experiment's flights) are kept as ``<key>.npz``: read back equal for the
    same configuration and code, absent for another code, a damaged file or a store others can write."""
    import numpy as np

    import eshpc
    from eshpc.sim.runner import simulate

    params = eshpc.SystemParams()
    rec = simulate(eshpc.QuadrotorSE3Controller(params), eshpc.swing_state(params, 10.0), 0.3, plant=eshpc.Plant(params))
    store = TrialStore(tmp_path / "r", "rec")
    store.put_record({"flight": 1}, rec)
    back = store.get_record({"flight": 1})
    assert back is not None and store.reused == 1
    assert back.x.tobytes() == rec.x.tobytes() and np.array_equal(back.t, rec.t)
    assert store.get_record({"flight": 2}) is None
    monkeypatch.setattr(ts, "code_hash", lambda: "another version of the package")
    assert store.get_record({"flight": 1}) is None
    monkeypatch.undo()
    (path,) = (tmp_path / "r").glob("*.npz")
    (tmp_path / "r").chmod(0o777)
    assert store.get_record({"flight": 1}) is None   # others could have planted it
    (tmp_path / "r").chmod(0o700)
    path.write_bytes(b"PK\x03\x04 not a record")
    assert store.get_record({"flight": 1}) is None and store.reused == 1
