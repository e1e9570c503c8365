"""map_flights on any concurrent.futures.Executor: a dask.distributed LocalCluster (loopback only,
no dashboard) and a thread pool give the serial results, in order, stored as they arrive; a call
that fails is retried once and then reported through on_error, never lost."""

from __future__ import annotations

import concurrent.futures as cf
import math
import os
import threading

import pytest

from eshpc.study.parallel import map_flights, quiet_worker_shutdown
from eshpc.study.trial_store import TrialStore

# helpers at module level: the cluster's worker processes import them from this module


def square(x: int) -> dict:
    return {"x": x, "y": x * x, "root": math.sqrt(x)}


def fails_on_three(x: int) -> dict:
    if x == 3:
        raise RuntimeError("boom")
    return square(x)


_calls: dict[int, int] = {}
_lock = threading.Lock()


def fails_once_on_three(x: int) -> dict:
    """Fails the first time it is called for 3 (in this process), then works: a flaky worker."""
    with _lock:
        _calls[x] = _calls.get(x, 0) + 1
        first = _calls[x] == 1
    if x == 3 and first:
        raise OSError("worker lost")
    return square(x)


def reported(x, exc) -> dict:
    return {"x": x, "error": f"WorkerError: {type(exc).__name__}: {exc}"}


#: measured times, different on every run
TIMINGS = ("wall_s", "max_step_ms", "median_step_ms")


def _numbers(results: list[dict]) -> list[dict]:
    """Everything but the measured times, NaN made comparable."""
    return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items() if k not in TIMINGS}
            for r in results]


@pytest.fixture(scope="module")
def cluster_executor():
    distributed = pytest.importorskip("distributed")
    # loopback only and no dashboard; the scheduler's small HTTP server (health, metrics) on a free loopback port
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, worker_dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster, \
            distributed.Client(cluster) as client:
        quiet_worker_shutdown(client)
        ex = client.get_executor()
        ex.client = client
        yield ex


def _worker_log_drops(msg: str) -> bool:
    import logging

    rec = logging.LogRecord("distributed.worker", logging.ERROR, __file__, 0, msg, None, None)
    return not logging.getLogger("distributed.worker").filter(rec)


@pytest.mark.slow
def test_workers_drop_the_shutdown_heartbeat_error_and_nothing_else(cluster_executor):
    """quiet_worker_shutdown ran on every worker: the heartbeat race's message is dropped there,
    any other error kept (the book's Dask cell treats stderr as an error)."""
    from eshpc.study.parallel import SHUTDOWN_HEARTBEAT_ERROR

    client = cluster_executor.client
    dropped = client.run(_worker_log_drops, SHUTDOWN_HEARTBEAT_ERROR + ".")
    kept = client.run(_worker_log_drops, "Failed to communicate with scheduler")
    assert len(dropped) == 2 and all(dropped.values()) and not any(kept.values())


@pytest.mark.slow
def test_a_local_cluster_gives_the_serial_results_and_stores_each(cluster_executor, tmp_path):
    items = list(range(12))
    serial = map_flights(square, items)
    store = TrialStore(tmp_path / "store", "parallel-test")
    assert map_flights(square, items, executor=cluster_executor, store=store, progress=True, desc="t") == serial
    assert store.saved == len(items) and len(list((tmp_path / "store").glob("*.json"))) == len(items)
    again = TrialStore(tmp_path / "store", "parallel-test")  # a rerun reuses every stored result
    assert map_flights(square, items, executor=cluster_executor, store=again) == serial
    assert again.reused == len(items) and again.saved == 0


@pytest.mark.slow
def test_a_tiny_table1_on_a_local_cluster_matches_the_serial_run(cluster_executor):
    from eshpc.study.table1 import run_table1, trials

    tl = trials(1, controllers=("geometric",), scenarios=("ideal", "force"), duration=1.0, state="ideal")
    serial = run_table1(tl, jobs=1, progress=False)
    clustered = run_table1(tl, progress=False, executor=cluster_executor)
    assert all(r["error"] is None for r in serial)
    assert _numbers(clustered) == _numbers(serial)


@pytest.mark.slow
def test_a_failing_item_on_a_cluster_is_retried_then_reported(cluster_executor):
    out = map_flights(fails_on_three, range(6), executor=cluster_executor, on_error=reported)
    assert out[3] == {"x": 3, "error": "WorkerError: RuntimeError: boom"}
    assert [r for i, r in enumerate(out) if i != 3] == [square(i) for i in range(6) if i != 3]


@pytest.mark.parametrize("workers", [1, 3])
def test_a_thread_pool_executor_gives_the_serial_results(workers, tmp_path):
    items = list(range(20))
    store = TrialStore(tmp_path, "parallel-test")
    with cf.ThreadPoolExecutor(workers) as ex:
        assert map_flights(square, items, executor=ex, store=store) == [square(i) for i in items]
    assert store.saved == len(items)


@pytest.mark.parametrize("how", ["serial", "threads", "processes"])
def test_a_call_that_raises_is_retried_once_then_reported(how, tmp_path):
    store = TrialStore(tmp_path, "parallel-test")
    if how == "threads":
        with cf.ThreadPoolExecutor(2) as ex:
            out = map_flights(fails_on_three, range(6), executor=ex, on_error=reported, store=store)
    else:
        out = map_flights(fails_on_three, range(6), jobs=1 if how == "serial" else 2, on_error=reported, store=store)
    assert out[3] == {"x": 3, "error": "WorkerError: RuntimeError: boom"}
    assert [r for i, r in enumerate(out) if i != 3] == [square(i) for i in range(6) if i != 3]
    assert store.saved == 5  # a reported failure is not stored: a rerun tries it again


def test_a_flaky_call_succeeds_on_its_retry():
    _calls.clear()
    with cf.ThreadPoolExecutor(2) as ex:
        out = map_flights(fails_once_on_three, range(5), executor=ex,
                          on_error=lambda x, e: pytest.fail(f"{x} was not retried: {e}"))
    assert out == [square(i) for i in range(5)] and _calls[3] == 2


def test_without_on_error_a_failure_is_raised():
    with cf.ThreadPoolExecutor(2) as ex, pytest.raises(RuntimeError, match="boom"):
        map_flights(fails_on_three, range(6), executor=ex)
    with pytest.raises(RuntimeError, match="boom"):
        map_flights(fails_on_three, range(6))


_slow_calls = []


def slow_square(x: int) -> dict:
    import time

    _slow_calls.append(x)
    time.sleep(0.01)
    return square(x)


class _InterruptedStore(TrialStore):
    """Ctrl-C arrives while the fifth result is being saved."""

    def put(self, config, result):
        if self.saved == 4:
            raise KeyboardInterrupt
        super().put(config, result)


def test_ctrl_c_cancels_the_pending_futures_and_keeps_the_finished(tmp_path):
    store = _InterruptedStore(tmp_path, "parallel-test")
    _slow_calls.clear()
    with cf.ThreadPoolExecutor(1) as ex, pytest.raises(KeyboardInterrupt):
        map_flights(slow_square, range(100), executor=ex, store=store)
    assert len(_slow_calls) < 20  # the pending ones were cancelled, not run
    assert store.saved == 4 and len(list(tmp_path.glob("*.json"))) == 4
    rerun = TrialStore(tmp_path, "parallel-test")
    # which 4 were saved depends on the order the finished futures were collected in (a set, under
    # load): rerun every item, so that all 4 are found whichever they are
    assert map_flights(square, range(100), store=rerun) == [square(i) for i in range(100)] and rerun.reused == 4


def test_an_executor_that_is_not_one_is_refused():
    with pytest.raises(TypeError, match="concurrent.futures.Executor"):
        map_flights(square, [1], executor=os)


def test_scheduler_without_dask_is_a_one_line_usage_error(tmp_path, monkeypatch, capsys):
    import sys

    import eshpc.study.table1.protocol as protocol
    from eshpc.__main__ import main

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask.distributed were not installed
    monkeypatch.setattr(protocol, "compile_trial_controllers", lambda trial_list=(): None)
    code = main(["table1", "--trials", "1", "--scheduler", "tcp://127.0.0.1:8786", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert err == "eshpc table1: error: --scheduler needs dask.distributed: pip install 'eshpc[cluster]'\n"


@pytest.mark.slow
def test_an_unreachable_scheduler_is_a_one_line_usage_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    from eshpc.__main__ import main

    code = main(["figures", "--trials", "1", "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1",
                 "--out", str(tmp_path / "f"), "--records", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("eshpc figures: error: cannot reach the Dask scheduler at tcp://127.0.0.1:9")
    assert err.count("\n") == 1


def dies_on_three(x: int) -> dict:
    if x == 3:
        os._exit(1)  # the worker process dies mid-flight
    return square(x)


@pytest.mark.slow
def test_a_flight_whose_worker_dies_is_retried_then_reported_and_the_others_kept():
    dask = pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    # worker-saturation 1.0 hands a single-threaded worker one task at a time: otherwise a task
    # queued behind the dying one dies with it, and with allowed-failures 0 (so the dying flight
    # is declared lost at once) the bystander is reported lost too, at random.
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.scheduler.worker-saturation": 1.0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) \
            as cluster, distributed.Client(cluster) as client:
        out = map_flights(dies_on_three, range(6), executor=client.get_executor(), on_error=reported)
    assert out[3]["x"] == 3 and out[3]["error"].startswith("WorkerError: KilledWorker")
    assert [r for i, r in enumerate(out) if i != 3] == [square(i) for i in range(6) if i != 3]
