"""One sweep runner for every study: items in, one result per item out.

Table I (:mod:`eshpc.study.table1`), the robustness sweeps (:mod:`eshpc.study.robustness`) and the
tuning (:mod:`eshpc.study.tuning`) all fly many flights of Section VI's kind and differ only in
what an item is and what a result holds. Each is a :class:`Sweep`, an adapter of four small
methods; everything else lives here once:

* **the flight**: :meth:`Sweep.plan` turns an item into a :class:`FlightPlan` (the arguments of
  :func:`eshpc.study.flights.fly`); a flight that raises is a result, not a crash
  (:meth:`Sweep.result` gets the exception);
* **branching**: items with the same :meth:`Sweep.branch_key` differ only in a disturbance that
  starts later, so they are one flight until then and are flown as branches of it
  (:func:`eshpc.study.flights.fly_branches`); if the shared part fails, each item is flown alone.
  Branches give the bits of flights flown alone (tested), so this saves time and changes nothing;
* **the time split**: each result's ``wall_s`` is its own branch plus an equal share of the trunk;
* **the store and parallel execution**: results already in a
  :class:`~eshpc.study.trial_store.TrialStore` are reused item by item; the rest are grouped,
  run by :func:`eshpc.study.parallel.map_flights` (serial, forked processes, or any
  :class:`concurrent.futures.Executor` such as a dask.distributed client's), each stored the
  moment it finishes; a group whose worker fails twice gets :meth:`Sweep.failed` per item.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from eshpc.study.flights import fly, fly_branches
from eshpc.study.parallel import map_flights
from eshpc.study.trial_store import GroupedStore

if TYPE_CHECKING:
    from collections.abc import Hashable, Iterable, Sequence
    from concurrent.futures import Executor

    from eshpc.study.trial_store import TrialStore

__all__ = ["FlightPlan", "Sweep", "WorkerError", "fly_item", "fly_group", "branch_groups", "run_sweep"]


@dataclass(frozen=True)
class FlightPlan:
    """The call of :func:`eshpc.study.flights.fly` that flies one item:
    ``fly(controller, trajectory, **common, **disturbance)``. ``disturbance`` holds only the
    arguments a branch of :func:`~eshpc.study.flights.fly_branches` may set (the disturbance
    and its size and timing); everything else is in ``common``."""

    controller: str
    trajectory: Any
    common: dict = field(default_factory=dict)
    disturbance: dict = field(default_factory=dict)

    def fly(self):
        """Fly it: (record, reference)."""
        return fly(self.controller, self.trajectory, **self.common, **self.disturbance)

    def shares_trunk_with(self, other: FlightPlan) -> bool:
        """True when ``other`` is the same flight but for its disturbance."""
        try:
            return (self.controller == other.controller and self.trajectory == other.trajectory
                    and bool(self.common == other.common))
        except Exception:  # noqa: BLE001 - settings without a usable equality (arrays): flown alone
            return False


class WorkerError(RuntimeError):
    """A worker that failed twice on an item (it died, or raised outside the flight)."""


class Sweep:
    """A study's adapter (subclass it at module level: the runner pickles it for the workers)."""

    #: the progress bar's label
    desc: str | None = None

    def plan(self, item) -> FlightPlan:
        """The flight of ``item``."""
        raise NotImplementedError

    def result(self, item, flown, plan: FlightPlan | None, wall_s: float) -> dict:
        """``item``'s result from ``flown``: (record, reference), or the exception that
        :meth:`plan` or the flight raised (``plan`` is then None if planning failed)."""
        raise NotImplementedError

    def failed(self, item, exc: BaseException) -> dict:
        """The result of an item whose worker failed twice (a result, so the sweep goes on): by
        default :meth:`result` of a :class:`WorkerError` naming ``exc``, with no wall time."""
        return self.result(item, WorkerError(f"{type(exc).__name__}: {exc}"), None, math.nan)

    def branch_key(self, item, index: int) -> Hashable | None:
        """Items with the same key (not None) are one flight until their disturbances start;
        None (the default) flies the item alone. ``index`` is the item's position."""
        return None


def fly_item(sweep: Sweep, item) -> dict:
    """One item flown alone; never raises for a flight that goes wrong (it is the result)."""
    start = time.perf_counter()
    plan = None
    try:
        plan = sweep.plan(item)
        flown = plan.fly()
    except Exception as exc:  # noqa: BLE001 - reported by Sweep.result
        flown = exc
    return sweep.result(item, flown, plan, time.perf_counter() - start)


def fly_group(sweep: Sweep, group: Sequence) -> list[dict]:
    """``[fly_item(sweep, i) for i in group]``, the same results, the group flown as branches of
    one flight when the items share everything but their disturbance."""
    group = list(group)
    if len(group) == 1:
        return [fly_item(sweep, group[0])]
    try:
        plans = [sweep.plan(i) for i in group]
    except Exception:  # noqa: BLE001 - an item that cannot be planned is reported by fly_item
        return [fly_item(sweep, i) for i in group]
    if not all(plans[0].shares_trunk_with(p) for p in plans[1:]):
        return [fly_item(sweep, i) for i in group]
    start = time.perf_counter()
    try:
        flown = fly_branches(plans[0].controller, plans[0].trajectory, branches=[p.disturbance for p in plans],
                             **plans[0].common)
    except Exception:  # noqa: BLE001 - the shared part failed: each item flown (and reported) alone
        return [fly_item(sweep, i) for i in group]
    share = (time.perf_counter() - start) / len(group)
    return [sweep.result(i, f, p, share) for i, f, p in zip(group, flown, plans)]


def branch_groups(sweep: Sweep, items: Sequence) -> list[tuple[int, ...]]:
    """The positions of ``items`` in groups of equal :meth:`Sweep.branch_key`, each other item
    alone; groups and their members in first-seen order."""
    groups: dict = {}
    for i, item in enumerate(items):
        key = sweep.branch_key(item, i)
        groups.setdefault(("alone", i) if key is None else ("branch", key), []).append(i)
    return [tuple(g) for g in groups.values()]


def run_sweep(sweep: Sweep, items: Iterable, *, jobs: int = 1, progress: bool = False, desc: str | None = None,
              store: TrialStore | None = None, executor: Executor | None = None) -> list[dict]:
    """Every item's result, in the order of ``items``. With ``store``, items already stored for
    this code are reused and each new result is saved as it finishes (an interrupted sweep
    continues where it stopped); ``jobs`` parallel processes, or ``executor`` (then ``jobs`` is
    ignored). See the module doc for branching and failures."""
    items = list(items)
    out: list = [None] * len(items)
    todo = []
    for i, item in enumerate(items):
        hit = store.get(item) if store is not None else None
        if hit is None:
            todo.append(i)
        else:
            out[i] = hit
    positions = [tuple(todo[j] for j in g) for g in branch_groups(sweep, [items[i] for i in todo])]
    groups = [tuple(items[i] for i in g) for g in positions]
    done = map_flights(functools.partial(fly_group, sweep), groups, jobs=jobs, progress=progress,
                       desc=desc or sweep.desc, unit="flight group",
                       store=None if store is None else GroupedStore(store), executor=executor,
                       on_error=lambda group, exc: [sweep.failed(i, exc) for i in group])
    for g, results in zip(positions, done):
        for i, r in zip(g, results):
            out[i] = r
    return out
