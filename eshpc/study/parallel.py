"""One way to run many independent flights: serially, over ``jobs`` local processes, or on any
:class:`concurrent.futures.Executor` (a :class:`~concurrent.futures.ThreadPoolExecutor`, a
``dask.distributed`` cluster's ``client.get_executor()``, ...), with an optional progress bar,
results returned in the order of the inputs; with a :class:`~eshpc.study.trial_store.TrialStore`,
each finished result is saved as it arrives and a rerun reuses the ones already finished (same
configuration, same code). A flight whose worker fails is retried once, then reported through
``on_error`` (or raised): never silently lost."""

from __future__ import annotations

import concurrent.futures as cf
import os
import time
from typing import TYPE_CHECKING

from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable
    from typing import Any, TypeVar

    from eshpc.study.trial_store import TrialStore

    T = TypeVar("T")
    R = TypeVar("R")

__all__ = ["map_flights", "quiet_worker_shutdown", "RETRIES", "CLAIM_POLL_S"]

#: how many times a flight whose worker failed (or whose function raised) is resubmitted
RETRIES = 1

#: how often [s] a sweep looks for the results of items another process has claimed
CLAIM_POLL_S = 0.5


#: what a Dask worker logs when its cluster closes under a heartbeat in flight (dask/distributed#7105)
SHUTDOWN_HEARTBEAT_ERROR = "Failed to communicate with scheduler during heartbeat"


class _DropShutdownHeartbeat:
    """A logging filter that drops :data:`SHUTDOWN_HEARTBEAT_ERROR` and nothing else."""

    def filter(self, record) -> bool:
        return not str(record.msg).startswith(SHUTDOWN_HEARTBEAT_ERROR)


def _drop_shutdown_heartbeat() -> None:
    import logging

    log = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _DropShutdownHeartbeat) for f in log.filters):
        log.addFilter(_DropShutdownHeartbeat())


def quiet_worker_shutdown(client: Any) -> None:
    """Make the workers of a ``dask.distributed`` ``client`` drop the one error a worker may log
    while its cluster closes: a heartbeat in flight when the scheduler's connection closes
    ("Failed to communicate with scheduler during heartbeat", a known race of closing a
    LocalCluster, dask/distributed#7105; on a loaded machine it comes at random). Every other
    message stays. The book needs it because it treats any output on stderr as an error."""
    client.run(_drop_shutdown_heartbeat)


def _indexed(arg):
    fn, i, item = arg
    try:
        return i, True, fn(item)
    except Exception as exc:  # noqa: BLE001 - sent back to the parent, which retries or reports it
        return i, False, exc


def _submit(executor: cf.Executor, fn, item) -> cf.Future:
    """``executor.submit(fn, item)``; a submission that raises (say, an item that cannot be
    pickled) becomes a failed future, retried and reported like any other failure. On a
    dask.distributed executor the task is impure, so that a retry really runs again (a pure
    task of the same function and item would get the same, failed, key)."""
    try:
        if type(executor).__module__.startswith("distributed"):
            return executor.submit(fn, item, pure=False)
        return executor.submit(fn, item)
    except Exception as exc:  # noqa: BLE001
        f: cf.Future = cf.Future()
        f.set_exception(exc)
        return f


def map_flights(fn: Callable[[T], R], items: Iterable[T], *, jobs: int = 1, progress: bool = False,
                desc: str | None = None, store: TrialStore | None = None,
                config: Callable[[T], Any] | None = None, executor: cf.Executor | None = None,
                on_error: Callable[[T, BaseException], R] | None = None, unit: str = "flight") -> list[R]:
    """``[fn(item) for item in items]``: serially, in parallel over ``jobs`` forked processes, or,
    with ``executor`` (any :class:`concurrent.futures.Executor`; ``jobs`` is then ignored), one
    ``executor.submit(fn, item)`` per item. Results arrive as they finish (for the progress bar
    and the store) and are returned in input order. ``fn`` must be a module-level function (it
    is pickled for processes and clusters) and should not raise for a flight that goes wrong.

    A call that raises anyway, or whose worker died, is retried ``RETRIES`` (1) time; if it fails
    again, ``on_error(item, exception)`` gives its result (default: the exception is raised, after
    the other pending flights are cancelled). Results from ``on_error`` are returned but not stored,
    so a rerun tries those flights again.

    ``store``: results already in it for ``config(item)`` (default: the item itself) are reused,
    the others are computed and each is saved the moment it arrives, so an interrupted sweep
    (Ctrl-C raises ``KeyboardInterrupt`` here, after the pool is stopped or the executor's pending
    futures are cancelled) keeps its finished trials and the same call continues where it
    stopped. Results must then be JSON dicts. ``unit`` names an item on the progress bar.

    With a store that takes claims (:meth:`~eshpc.study.trial_store.TrialStore.claim`), each item
    to compute is claimed first; an item another live process has claimed is not computed here
    but waited for (polled every :data:`CLAIM_POLL_S` seconds) and read from the store when it
    arrives, or computed here after all if that claim is released without a result or goes
    stale. Two sweeps on one store thus share the work instead of doing it twice. This
    process's claims are released as results are stored, and all of them when the call ends,
    however it ends."""
    if executor is None:
        jobs = check_jobs(jobs)
    elif not isinstance(executor, cf.Executor):
        raise TypeError(f"executor must be a concurrent.futures.Executor, got {type(executor).__name__}")
    items = list(items)
    results = _Results(items, store, config, on_error)
    todo, waiting = results.sort(range(len(items)))
    if progress:
        results.show_progress(desc, unit, done=len(items) - len(todo) - len(waiting))
    try:
        _compute(fn, items, todo, results.finished, results.failed, jobs, executor)
        while waiting:
            time.sleep(CLAIM_POLL_S)
            ours, waiting = results.sort(waiting, count_hits=True)
            _compute(fn, items, ours, results.finished, results.failed, jobs, executor)
    finally:
        results.close()
    return results.out


class _Results:
    """One :func:`map_flights` call's results as they arrive: the store and this process's claims
    on it, the failures handed to ``on_error``, the progress bar."""

    def __init__(self, items: list, store, config, on_error) -> None:
        self.items, self.store, self.on_error = items, store, on_error
        self.config = config or (lambda item: item)
        self.out: list = [None] * len(items)
        self.claims = store is not None and callable(getattr(store, "claim", None))
        self.bar = None

    def look(self, i: int) -> str:
        """'hit' (the result is in the store, now in ``out``), 'mine' (claimed: compute it here)
        or 'theirs' (another process holds the claim)."""
        if self.store is None:
            return "mine"
        key = self.config(self.items[i])
        hit = self.store.get(key)
        if hit is None and self.claims:
            if not self.store.claim(key):
                return "theirs"
            # the holder may have stored it and let go between the look and the claim
            if (hit := self.store.get(key)) is not None:
                self.store.release(key)
        if hit is None:
            return "mine"
        self.out[i] = hit
        return "hit"

    def sort(self, indices, count_hits: bool = False) -> tuple[list[int], list[int]]:
        """(the items to compute here, the items another process is computing); the others were
        in the store (ticked on the progress bar with ``count_hits``: those that were waited for)."""
        mine, theirs = [], []
        for i in indices:
            found = self.look(i)
            if found == "mine":
                mine.append(i)  # not stored, or released without a result, or its process is gone
            elif found == "theirs":
                theirs.append(i)
            elif count_hits and self.bar is not None:
                self.bar.update()
        return mine, theirs

    def show_progress(self, desc: str | None, unit: str, done: int) -> None:
        # imported only when shown: tqdm.auto warns on stderr in a kernel without ipywidgets
        from tqdm.auto import tqdm

        self.bar = tqdm(total=len(self.items), initial=done, desc=desc, unit=unit)

    def finished(self, i: int, r) -> None:
        self.out[i] = r
        if self.store is not None:
            self.store.put(self.config(self.items[i]), r)
            if self.claims:
                self.store.release(self.config(self.items[i]))
        if self.bar is not None:
            self.bar.update()

    def failed(self, i: int, exc: BaseException) -> None:
        if self.on_error is None:
            raise exc
        self.out[i] = self.on_error(self.items[i], exc)
        if self.claims:
            self.store.release(self.config(self.items[i]))  # not stored: whoever needs it next computes it
        if self.bar is not None:
            self.bar.update()

    def close(self) -> None:
        """Release every claim of this process and close the bar, however the call ended."""
        if self.claims:
            self.store.release_all()
        if self.bar is not None:
            self.bar.close()


def _compute(fn, items: list, todo: list[int], finished, failed, jobs: int, executor: cf.Executor | None) -> None:
    """Compute ``items[i]`` for ``i`` in ``todo``: serially, over ``jobs`` forked processes or on
    ``executor``, each result handed to ``finished(i, r)`` as it arrives, a call that failed
    ``RETRIES`` + 1 times to ``failed(i, exc)``."""
    if not todo:
        return
    if executor is not None:
        _run_executor(executor, fn, items, todo, finished, failed)
    elif jobs == 1 or len(todo) <= 1:
        for i in todo:
            for attempt in range(RETRIES + 1):
                _, ok, r = _indexed((fn, i, items[i]))
                if ok:
                    finished(i, r)
                    break
                if attempt == RETRIES:
                    failed(i, r)
    else:
        import multiprocessing as mp

        ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
        pool = ctx.Pool(min(jobs, len(todo)))
        try:
            args = [(fn, i, items[i]) for i in todo]
            for attempt in range(RETRIES + 1):
                again = []
                for i, ok, r in pool.imap_unordered(_indexed, args):
                    if ok:
                        finished(i, r)
                    elif attempt < RETRIES:
                        again.append((fn, i, items[i]))
                    else:
                        failed(i, r)
                args = again
                if not args:
                    break
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()


def _run_executor(executor: cf.Executor, fn, items: list, todo: list[int], finished, failed) -> None:
    """Submit every pending item, collect them as they complete, retry a failed one ``RETRIES``
    times; on any exception (Ctrl-C, a failure without ``on_error``) cancel what is still pending."""
    pending: dict[cf.Future, tuple[int, int]] = {}  # future -> (index, attempt)
    try:
        for i in todo:
            pending[_submit(executor, fn, items[i])] = (i, 0)
        while pending:
            done, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for f in done:
                i, attempt = pending.pop(f)
                try:
                    r = f.result()
                except (Exception, cf.CancelledError) as exc:  # noqa: BLE001 - a worker died or fn raised
                    if attempt < RETRIES:
                        pending[_submit(executor, fn, items[i])] = (i, attempt + 1)
                    else:
                        failed(i, exc)
                else:
                    finished(i, r)
    except BaseException:
        for f in pending:
            f.cancel()
        raise
