"""Two sweeps on one store share the work instead of doing it twice: map_flights claims each
item it is about to compute (``<key>.claim``), waits for an item another live process has
claimed and reads it from the store, takes over a claim whose process is gone or that was
released without a result, and leaves no claim behind however it ends."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from eshpc.study import parallel
from eshpc.study.parallel import map_flights
from eshpc.study.trial_store import GroupedStore, TrialStore


def square(x: int) -> dict:
    return {"x": x, "y": x * x}


def never(x: int) -> dict:
    raise AssertionError(f"computed {x}, which another process was computing")


def _claims(d) -> list:
    return sorted(p.name for p in d.glob("*.claim"))


def _holder(directory, items, *, hold_s: float, store_results: bool) -> subprocess.Popen:
    """Another process that claims ``items`` in the store, holds the claims ``hold_s`` seconds,
    then stores their results (or not) and releases them; it prints 'claimed' once it holds them."""
    code = textwrap.dedent(f"""
        import time
        from eshpc.study.trial_store import TrialStore
        st = TrialStore({str(directory)!r}, "t")
        items = {list(items)!r}
        assert all(st.claim(x) for x in items)
        print("claimed", flush=True)
        time.sleep({hold_s})
        for x in items:
            if {store_results}:
                st.put(x, {{"x": x, "y": x * x}})
            st.release(x)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "claimed"
    return proc


def test_items_another_process_is_computing_are_waited_for_not_computed(tmp_path, monkeypatch):
    monkeypatch.setattr(parallel, "CLAIM_POLL_S", 0.05)
    store = TrialStore(tmp_path / "s", "t")
    store.directory.mkdir(mode=0o700)
    other = _holder(store.directory, [1, 2], hold_s=1.0, store_results=True)
    calls = []

    def mine(x):
        calls.append(x)
        return square(x)

    start = time.perf_counter()
    out = map_flights(lambda x: never(x) if x in (1, 2) else mine(x), [0, 1, 2, 3], store=store)
    other.wait(timeout=30)
    assert out == [square(x) for x in range(4)]
    assert sorted(calls) == [0, 3]            # only what nobody else was computing
    assert time.perf_counter() - start >= 0.5  # it did wait for the other process
    assert _claims(store.directory) == []


def test_a_result_stored_between_the_look_and_the_claim_is_read_not_computed():
    """The other process stores the item and lets its claim go after this one found no result
    but before it claims: the claim succeeds, and the result is there to be read."""

    class Racing:
        def __init__(self):
            self.looks, self.held = 0, set()

        def get(self, x):
            self.looks += 1
            return None if self.looks == 1 else square(x)  # stored right after the first look

        def claim(self, x):
            self.held.add(x)
            return True

        def release(self, x):
            self.held.discard(x)

        def release_all(self):
            self.held.clear()

        def put(self, x, r):
            raise AssertionError("nothing was computed, nothing to store")

    st = Racing()
    assert map_flights(never, [4], store=st) == [square(4)] and st.held == set()


def test_a_claim_released_without_a_result_is_computed_here(tmp_path, monkeypatch):
    monkeypatch.setattr(parallel, "CLAIM_POLL_S", 0.05)
    store = TrialStore(tmp_path / "s", "t")
    store.directory.mkdir(mode=0o700)
    other = _holder(store.directory, [5], hold_s=0.5, store_results=False)
    out = map_flights(square, [4, 5], store=store)
    other.wait(timeout=30)
    assert out == [square(4), square(5)] and store.get(5) == square(5)
    assert _claims(store.directory) == []


def test_a_claim_of_a_dead_process_is_taken_over(tmp_path):
    store = TrialStore(tmp_path / "s", "t")
    store.directory.mkdir(mode=0o700)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (store.directory / f"{store.key(7)}.claim").write_text(
        json.dumps({"host": socket.gethostname(), "pid": pid, "time": time.time()}))
    assert map_flights(square, [7], store=store) == [square(7)]
    assert _claims(store.directory) == []


def test_a_live_claim_blocks_a_second_claimant_until_released(tmp_path):
    a, b = TrialStore(tmp_path / "s", "t"), TrialStore(tmp_path / "s", "t")
    a.directory.mkdir(mode=0o700)
    other = _holder(a.directory, [9], hold_s=30.0, store_results=False)
    try:
        assert not a.claim(9) and not b.claim(9)  # another live process holds it
        assert a.claim(8) and a.claim(8) and not b.claim(8)  # a holds 8: another sweep of this process waits
        a.release(8)
        assert b.claim(8)
    finally:
        other.kill()
        other.wait()
    assert a.claim(9)  # its process is gone


def test_claims_are_released_when_a_sweep_fails_or_is_interrupted(tmp_path):
    store = TrialStore(tmp_path / "s", "t")

    def boom(x):
        raise KeyboardInterrupt if x == 2 else RuntimeError("no")

    out = map_flights(boom, [0, 1], store=store, on_error=lambda x, e: {"x": x, "error": str(e)})
    assert [r["error"] for r in out] == ["no", "no"] and _claims(store.directory) == []
    with pytest.raises(KeyboardInterrupt):
        map_flights(boom, [1, 2, 3], store=store, on_error=lambda x, e: {"x": x, "error": str(e)})
    assert _claims(store.directory) == []


def test_a_group_is_claimed_whole_or_not_at_all(tmp_path):
    store = TrialStore(tmp_path / "s", "t")
    store.directory.mkdir(mode=0o700)
    other = _holder(store.directory, [2], hold_s=30.0, store_results=False)
    try:
        g = GroupedStore(store)
        assert not g.claim((1, 2, 3))
        assert _claims(store.directory) == [f"{store.key(2)}.claim"]  # 1 and 3 given back
        store.put(1, square(1))
        assert g.claim((1, 3)) and len(_claims(store.directory)) == 2  # 3 claimed, 1 already stored
        g.release_all()
    finally:
        other.kill()
        other.wait()


def test_a_new_store_is_claimed_from_its_first_item(tmp_path):
    """Two sweeps that start together on a store nobody has written yet still share the work."""
    store = TrialStore(tmp_path / "new" / "s", "t")
    assert store.claim(1) and (store.directory / f"{store.key(1)}.claim").is_file()
    assert not TrialStore(store.directory, "t").claim(1)
    store.release_all()
    assert _claims(store.directory) == []


def test_claims_mean_nothing_in_a_directory_others_can_write(tmp_path):
    store = TrialStore(tmp_path / "s", "t")
    store.directory.mkdir()
    os.chmod(store.directory, 0o777)
    other = _holder(store.directory, [1], hold_s=30.0, store_results=False)
    try:
        assert map_flights(square, [1], store=store) == [square(1)]  # computed: nothing is read from there
    finally:
        other.kill()
        other.wait()
