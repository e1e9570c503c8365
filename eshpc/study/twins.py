"""Rounding twins: is a flight's outcome a fact about the controller, or an accident of its last bits?

A twin of a flight is the same flight started :data:`eshpc.numerics.TWIN_SHIFT_M` = 1e-9 m away
(:func:`eshpc.numerics.twin_perturbation`). A machine with another CPU, BLAS kernel or compiler
changes a flight by far less than that at its start, so what twins disagree on is what two
machines may disagree on. A flight whose twins part (their payloads more than ``PARTED_M`` = 1 cm
apart, ten million times the initial shift, a difference a plot of the flight shows) is **chaotic**: its outcome is stated as a
distribution over twins, with an interval, never as the outcome of one flight.

* :func:`twin_gap` - how far two twin flights end apart and when they part (the sensitivity
  figure of :class:`eshpc.study.experiments.ExperimentFlight` summaries).
* :func:`fly_twins` - one flight of :func:`eshpc.study.flights.fly` flown as several twins.
* :class:`TwinOutcome` - a scalar outcome over twins: its spread, its median, and the share of
  twins for which a claim holds, with its Wilson interval (:meth:`TwinOutcome.share`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from eshpc.numerics import twin_index
from eshpc.state import X
from eshpc.study.statistics import wilson_interval

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

    from eshpc.reference.flatness import FlatReference
    from eshpc.sim.record import Record

__all__ = ["PARTED_M", "twin_gap", "twins_of", "fly_twins", "TwinOutcome", "Share"]

#: two twins have parted once their payloads are this far apart [m]: ten million initial shifts, and
#: a difference a plot shows. A neutral oscillation (an undamped swing) drifts in phase by far less
#: over a flight (the hover push without CBF: under a millimetre in 6 s); a chaotic flight goes past
#: it by orders of magnitude (the hover push with it: metres)
PARTED_M = 1e-2


def twin_gap(a: Record, b: Record) -> dict:
    """How far the payloads of two flights of the same experiment end apart:

    * twin_gap_m : the largest distance between their payload positions [m];
    * twin_end_gap_m : the distance at the last sample both have [m];
    * twin_parted_s : when it first exceeded ``PARTED_M`` [s] (NaN if never);
    * chaotic : whether they parted, or one ended early (diverged) and the other did not.
    """
    n = min(len(a), len(b))
    if n == 0:
        raise ValueError("twin_gap needs two non-empty records")
    if not np.array_equal(a.t[:n], b.t[:n]):
        raise ValueError("twin_gap: the two records are not sampled at the same times (not twins of one flight)")
    gap = np.linalg.norm(a.x[:n, X.xL] - b.x[:n, X.xL], axis=1)
    gap = np.where(np.isfinite(gap), gap, np.inf)
    parted = np.flatnonzero(gap > PARTED_M)
    return {"twin_gap_m": float(gap.max()), "twin_end_gap_m": float(gap[-1]),
            "twin_parted_s": float(a.t[parted[0]]) if parted.size else math.nan,
            "chaotic": bool(parted.size) or len(a) != len(b)}


def twins_of(n: int, base: int | None = None) -> list[int]:
    """``n`` twin indices starting at ``base`` (default ``$ESHPC_TWIN``, so that a process run
    as twin k studies twins k, k + 1, ...: another set of the same size)."""
    if int(n) < 1:
        raise ValueError(f"the number of twins must be at least 1, got {n}")
    base = twin_index() if base is None else int(base)
    return list(range(base, base + int(n)))


def fly_twins(n: int, *args, base: int | None = None, **kwargs) -> list[tuple[Record, FlatReference]]:
    """``[fly(*args, twin=k, **kwargs) for k in twins_of(n, base)]``: the flight and its twins."""
    from eshpc.study.flights import fly  # local: flights imports the MPCs (casadi); twin_gap needs none

    return [fly(*args, twin=k, **kwargs) for k in twins_of(n, base)]


@dataclass(frozen=True)
class Share:
    """How many of ``n`` twins satisfy a claim, with the Wilson 95 % interval of that share."""

    k: int
    n: int

    @property
    def value(self) -> float:
        return self.k / self.n

    @property
    def interval(self) -> list[float]:
        return wilson_interval(self.k, self.n)

    @property
    def always(self) -> bool:
        return self.k == self.n

    @property
    def never(self) -> bool:
        return self.k == 0

    def text(self) -> str:
        lo, hi = self.interval
        return f"{self.k} of {self.n} twins ({100 * self.value:.0f} %, Wilson 95 % interval {100 * lo:.0f}–{100 * hi:.0f} %)"


@dataclass(frozen=True)
class TwinOutcome:
    """One scalar outcome of a flight (a late swing angle, an RMSE) over its twins."""

    name: str
    twins: tuple
    values: tuple

    @classmethod
    def of(cls, name: str, twins: Iterable[int], values: Iterable[float]) -> TwinOutcome:
        t, v = tuple(int(k) for k in twins), tuple(float(x) for x in values)
        if len(t) != len(v) or not t:
            raise ValueError(f"TwinOutcome {name!r}: {len(t)} twins but {len(v)} values")
        return cls(name, t, v)

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.values, float)

    @property
    def median(self) -> float:
        return float(np.median(self.array))

    @property
    def low(self) -> float:
        return float(self.array.min())

    @property
    def high(self) -> float:
        return float(self.array.max())

    def spread(self, relative_to: float | None = None) -> float:
        """max - min, divided by ``relative_to`` if given."""
        d = self.high - self.low
        return d / relative_to if relative_to else d

    def share(self, claim: Callable[[float], bool]) -> Share:
        """How many twins' values satisfy ``claim``."""
        return Share(sum(bool(claim(v)) for v in self.values), len(self.values))

    def paired_share(self, other: TwinOutcome, claim: Callable[[float, float], bool]) -> Share:
        """How many twins satisfy ``claim(mine, other's)``, paired by twin index."""
        if self.twins != other.twins:
            raise ValueError(f"{self.name!r} and {other.name!r} are not over the same twins")
        return Share(sum(bool(claim(a, b)) for a, b in zip(self.values, other.values)), len(self.values))

    def text(self, fmt: str = ".1f", unit: str = "") -> str:
        """'median 142.5° (range 34.2–174.8°) over 8 twins' (a degree sign sticks to its number)."""
        u = unit if unit == "°" else f" {unit}" if unit else ""
        return (f"median {self.median:{fmt}}{u} (range {self.low:{fmt}}-{self.high:{fmt}}{u}) "
                f"over {len(self.values)} twins")
