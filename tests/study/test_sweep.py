"""eshpc.study.sweep, the one runner of Table I, robustness and tuning: branches give the bits of
flights flown alone, every way a flight can fail becomes that item's result, and the store
keeps finished items for a rerun. The adapter here is a minimal one on the geometric controller
(fast, no MPC to compile); the studies' own adapters are tested in their test files."""

from __future__ import annotations

import numpy as np
import pytest

from eshpc.study import sweep
from eshpc.study.sweep import FlightPlan, Sweep, branch_groups, fly_group, fly_item, run_sweep
from eshpc.study.trial_store import TrialStore


class Pushes(Sweep):
    """Items (name, moment start s or None, duration s): a hover flight, pushed or not."""

    def plan(self, item):
        name, start, duration = item
        if duration <= 0:
            raise ValueError(f"duration must be positive, got {duration}")
        dist = {} if start is None else {"disturbance": "moment", "disturbance_start": start}
        return FlightPlan("geometric", "hover", {"duration": duration}, dist)

    def result(self, item, flown, plan, wall_s):
        if isinstance(flown, BaseException):
            return {"item": list(item), "error": f"{type(flown).__name__}: {flown}", "planned": plan is not None}
        rec, _ = flown
        return {"item": list(item), "error": None, "x_end": rec.x[-1].tolist(), "n": len(rec)}

    def failed(self, item, exc):
        return {"item": list(item), "error": f"WorkerError: {exc}"}

    def branch_key(self, item, index):
        return None if item[1] is None else ("pushed", item[2])


PUSHES = Pushes()


def test_branches_equal_flights_flown_alone():
    items = [("a", 0.4, 1.0), ("b", 0.6, 1.0), ("c", None, 1.0)]
    assert branch_groups(PUSHES, items) == [(0, 1), (2,)]
    together = fly_group(PUSHES, items[:2])
    alone = [fly_item(PUSHES, i) for i in items[:2]]
    assert together == alone
    assert together[0]["x_end"] != together[1]["x_end"]  # the two pushes are different flights


def test_every_failure_is_a_result(monkeypatch):
    bad = fly_item(PUSHES, ("bad", None, -1.0))
    assert bad["error"].startswith("ValueError: duration must be positive") and not bad["planned"]
    # an item of a group that cannot be planned: the group is flown item by item
    out = fly_group(PUSHES, [("ok", 0.4, 0.6), ("bad", 0.4, -1.0)])
    assert out[0]["error"] is None and out[1]["error"].startswith("ValueError")

    # the shared part fails: each item is flown (and reported) alone
    def broken_trunk(*a, **k):
        raise RuntimeError("trunk broke")

    monkeypatch.setattr(sweep, "fly_branches", broken_trunk)
    items = [("a", 0.4, 0.6), ("b", 0.5, 0.6)]
    assert fly_group(PUSHES, items) == [fly_item(PUSHES, i) for i in items]


def test_groups_whose_trunks_differ_are_flown_alone(monkeypatch):
    class Mislabelled(Pushes):
        def branch_key(self, item, index):  # wrongly puts flights of different lengths together
            return "all"

    calls = []
    real = sweep.fly_branches
    monkeypatch.setattr(sweep, "fly_branches", lambda *a, **k: calls.append(1) or real(*a, **k))
    items = [("a", 0.3, 0.5), ("b", 0.3, 0.7)]
    out = fly_group(Mislabelled(), items)
    assert calls == [] and [r["n"] for r in out] != [out[0]["n"]] * 2


def test_a_worker_that_fails_twice_gives_failed_and_the_store_resumes(tmp_path, monkeypatch):
    items = [("a", 0.4, 0.6), ("b", 0.5, 0.6), ("c", None, 0.6)]
    store = TrialStore(tmp_path, "sweep-test")
    first = run_sweep(PUSHES, items, store=store)
    assert store.saved == 3 and all(r["error"] is None for r in first)

    def dies(adapter, group):
        raise OSError("worker died")

    monkeypatch.setattr(sweep, "fly_group", dies)
    again = TrialStore(tmp_path, "sweep-test")
    assert run_sweep(PUSHES, items, store=again) == first and again.reused == 3  # nothing flown
    out = run_sweep(PUSHES, [("d", None, 0.6)], store=again)
    assert out == [{"item": ["d", None, 0.6], "error": "WorkerError: worker died"}]
    assert again.peek(("d", None, 0.6)) is None  # a failure is not stored: a rerun tries it again


def test_results_keep_the_order_of_the_items():
    items = [("c", None, 0.4), ("a", 0.2, 0.4), ("d", None, 0.4), ("b", 0.3, 0.4)]
    out = run_sweep(PUSHES, items)
    assert [r["item"][0] for r in out] == ["c", "a", "d", "b"]
    assert np.isfinite([v for r in out for v in r["x_end"]]).all()


def test_an_adapter_without_its_methods_says_so():
    with pytest.raises(NotImplementedError):
        Sweep().plan(("a", None, 1.0))


def test_the_default_failed_is_the_result_of_a_worker_error():
    class NoFailed(Pushes):
        failed = Sweep.failed

    r = NoFailed().failed(("a", None, 1.0), OSError("worker died"))
    assert r == {"item": ["a", None, 1.0], "error": "WorkerError: OSError: worker died", "planned": False}
