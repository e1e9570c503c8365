"""One way to run many independent flights: over ``jobs`` processes, with an optional
progress bar, results returned in the order of the inputs; with a
:class:`~eshpc.sim.trial_store.TrialStore`, each finished result is saved as it arrives and a
rerun reuses the ones already finished (same configuration, same code)."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable
    from typing import Any, TypeVar

    from eshpc.sim.trial_store import TrialStore

    T = TypeVar("T")
    R = TypeVar("R")

__all__ = ["map_flights"]


def _indexed(arg):
    fn, i, item = arg
    return i, fn(item)


def map_flights(fn: Callable[[T], R], items: Iterable[T], *, jobs: int = 1, progress: bool = False,
                desc: str | None = None, store: TrialStore | None = None,
                config: Callable[[T], Any] | None = None) -> list[R]:
    """``[fn(item) for item in items]``, in parallel over ``jobs`` forked processes (results
    arrive as they finish, for the progress bar, and are returned in input order). ``fn``
    must be a module-level function and must not raise for a flight that goes wrong.

    ``store``: results already in it for ``config(item)`` (default: the item itself) are reused,
    the others are computed and each is saved the moment it arrives, so an interrupted sweep
    (Ctrl-C raises ``KeyboardInterrupt`` here, after the pool is stopped) keeps its finished
    trials and the same call continues where it stopped. Results must then be JSON dicts."""
    jobs = check_jobs(jobs)
    items = list(items)
    config = config or (lambda item: item)
    out: list = [None] * len(items)
    todo = []
    for i, item in enumerate(items):
        hit = store.get(config(item)) if store is not None else None
        if hit is None:
            todo.append(i)
        else:
            out[i] = hit
    bar = None
    if progress:  # imported only when shown: tqdm.auto warns on stderr in a kernel without ipywidgets
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), initial=len(items) - len(todo), desc=desc, unit="flight")

    def finished(i: int, r: R) -> None:
        out[i] = r
        if store is not None:
            store.put(config(items[i]), r)
        if bar is not None:
            bar.update()

    try:
        if jobs == 1 or len(todo) <= 1:
            for i in todo:
                finished(i, fn(items[i]))
        else:
            import multiprocessing as mp

            ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
            pool = ctx.Pool(min(jobs, len(todo)))
            try:
                for i, r in pool.imap_unordered(_indexed, [(fn, i, items[i]) for i in todo]):
                    finished(i, r)
                pool.close()
            except BaseException:
                pool.terminate()
                raise
            finally:
                pool.join()
    finally:
        if bar is not None:
            bar.close()
    return out
