"""What one flight of Table I is: its scenario, controller, speed, seed and settings (:class:`Trial`),
and the arguments of :func:`eshpc.study.flights.fly` that make it that scenario. Shared by Table I
(:mod:`eshpc.study.table1`) and the tuning set (:mod:`eshpc.study.tuning`), which must fly the same
scenarios the same way (paper Section VI-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eshpc.sim.disturbances import PAPER_PUSH_FORCE_RANGE_N

__all__ = ["SCENARIOS", "BRANCHING_SCENARIOS", "TABLE1_PUSH_START_S", "Trial", "push_magnitude", "scenario_fly_kwargs"]

#: when Table I's pushes start [s]: the paper does not say; after the 12 s flight's ramp-in
TABLE1_PUSH_START_S = 6.0

#: the four scenarios of Table I: nominal, +50 % payload mass, 0.6 N force on the payload, 0.04 N m moment
SCENARIOS = ("ideal", "mass", "force", "moment")


@dataclass(frozen=True)
class Trial:
    """One flight of the Table I grid: scenario, controller, peak speed, seed and settings."""

    scenario: str
    controller: str
    speed: float
    index: int
    seed: int
    duration: float
    state: str
    disturbance_start: float
    variant: str = "default"


#: the scenarios whose flights of one (controller, speed, seed, settings) are the same flight until
#: the push: same plant, same sensor noise (:func:`eshpc.study.sweep.fly_group` flies that part once)
BRANCHING_SCENARIOS = ("ideal", "force", "moment")


def push_magnitude(trial: Trial) -> float:
    """The force scenario's push [N] of a trial: uniform over the paper's 0.5-0.7 N (Section
    VI-B), drawn from the trial's seed, so both controllers of a pair get the same push."""
    lo, hi = PAPER_PUSH_FORCE_RANGE_N
    return float(np.random.default_rng([trial.seed, 7]).uniform(lo, hi))


def scenario_fly_kwargs(trial: Trial) -> dict:
    """The arguments of :func:`eshpc.study.flights.fly` that make a flight ``trial.scenario``
    of Table I (disturbance, plant mass, state, push start and, for ``force``, the push drawn
    by :func:`push_magnitude`); shared by Table I and the tuning set."""
    kw = {"disturbance": {"force": "force", "moment": "moment"}.get(trial.scenario, "none"),
          "mass_factor": 1.5 if trial.scenario == "mass" else 1.0, "state": trial.state,
          "disturbance_start": trial.disturbance_start}
    if trial.scenario == "force":
        kw["magnitude"] = push_magnitude(trial)
    return kw
