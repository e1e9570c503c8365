"""One way to run many independent flights: over ``jobs`` processes, with an optional
progress bar, results returned in the order of the inputs."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable
    from typing import TypeVar

    T = TypeVar("T")
    R = TypeVar("R")

__all__ = ["map_flights"]


def _indexed(arg):
    fn, i, item = arg
    return i, fn(item)


def map_flights(fn: Callable[[T], R], items: Iterable[T], *, jobs: int = 1, progress: bool = False,
                desc: str | None = None) -> list[R]:
    """``[fn(item) for item in items]``, in parallel over ``jobs`` forked processes (results
    arrive as they finish, for the progress bar, and are returned in input order). ``fn``
    must be a module-level function and must not raise for a flight that goes wrong."""
    if not (isinstance(jobs, int) and not isinstance(jobs, bool) and jobs >= 1):
        raise ValueError(f"jobs must be a whole number >= 1, got {jobs!r}")
    items = list(items)
    bar = None
    if progress:  # imported only when shown: tqdm.auto warns on stderr in a kernel without ipywidgets
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc=desc, unit="flight")
    out = [None] * len(items)
    if jobs == 1:
        pairs = ((i, fn(item)) for i, item in enumerate(items))
        for i, r in pairs:
            out[i] = r
            if bar is not None:
                bar.update()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
        with ctx.Pool(jobs) as pool:
            for i, r in pool.imap_unordered(_indexed, [(fn, i, item) for i, item in enumerate(items)]):
                out[i] = r
                if bar is not None:
                    bar.update()
    if bar is not None:
        bar.close()
    return out
