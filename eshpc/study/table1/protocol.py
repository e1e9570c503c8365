"""Table I's trials and how they are flown: the grid of speeds, seeds and scenarios
(:func:`trials`, :func:`protocol_trials`), the study's adapter for the sweep runner
(:class:`Table1Sweep`) and :func:`run_table1`, which flies each distinct flight once.

Scenarios (Section VI-B): ``ideal`` (plant = model), ``mass`` (plant payload mass +50 %),
``force`` (a step on the payload along world +x for 0.5 s at ``disturbance_start``, its size drawn
per trial uniformly over the paper's 0.5-0.7 N: :func:`~eshpc.study.scenarios.push_magnitude`),
``moment`` (0.04 N m step on the quadrotor about its body x axis for 0.5 s).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eshpc.sim.disturbances import PAPER_PUSH_DURATION_S, StepForce
from eshpc.study.flights import DISTURBANCE_ARGS, compile_controllers
from eshpc.study.metrics import classify, flight_summary
from eshpc.study.scenarios import BRANCHING_SCENARIOS, SCENARIOS, TABLE1_PUSH_START_S, Trial, scenario_fly_kwargs
from eshpc.study.sweep import FlightPlan, Sweep, fly_item, run_sweep
from eshpc.study.table1.report import aggregate
from eshpc.study.table1.variants import SLACK_PUSH_N, SLACK_PUSH_S, VARIANTS, flown_trial, variant_options
from eshpc.study.trial_store import TrialStore
from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence
    from concurrent.futures import Executor

    from numpy.typing import ArrayLike

__all__ = ["PROTOCOL_SEEDS", "PROTOCOL_CONTROLLERS", "PROTOCOL_VARIANT", "trials", "protocol_trials", "Table1Sweep",
           "TABLE1", "run_trial", "compile_trial_controllers", "run_table1", "run_variants"]

#: the Table I protocol (the fair study of the chapter *Simulation study*): seeds per speed
PROTOCOL_SEEDS = 5
#: the Table I protocol's controllers, compared pair by pair
PROTOCOL_CONTROLLERS = ("es-hpc-mpc", "baseline")
#: the configurations the protocol flies: the committed equal-budget tuning (``VARIANTS``)
PROTOCOL_VARIANT = "tuned"



def trials(n_trials: int = 20, controllers: Sequence[str] = ("es-hpc-mpc", "baseline", "geometric"),
           scenarios: Sequence[str] = SCENARIOS, duration: float = 12.0, state: str = "estimated",
           disturbance_start: float = TABLE1_PUSH_START_S, seed: int = 0, variant: str = "default",
           speeds: ArrayLike | None = None, seeds: int = 1) -> list[Trial]:
    """The grid of trials: ``n_trials`` peak speeds evenly over 1.5-3.5 m/s (or the given
    ``speeds``) times ``seeds`` seeds per speed, per scenario and controller. Trial (speed i,
    seed j) is seeded ``1000 seed + 100 j + i``: the same sensor noise and push for every
    controller, so trials are paired by (speed, seed) across controllers."""
    if not (isinstance(n_trials, int) and 1 <= n_trials <= 100):
        raise ValueError(f"n_trials must be a whole number in [1, 100], got {n_trials!r}")
    if not (isinstance(seeds, int) and 1 <= seeds <= 1000):
        raise ValueError(f"seeds must be a whole number in [1, 1000] per speed, got {seeds!r}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
    for s in scenarios:
        if s not in SCENARIOS:
            raise ValueError(f"unknown scenario {s!r}; valid: {', '.join(SCENARIOS)}")
    if speeds is None:
        speeds = np.linspace(1.5, 3.5, n_trials) if n_trials > 1 else np.array([2.5])
    speeds = np.asarray(speeds, dtype=float).reshape(-1)
    if len(speeds) != n_trials or not np.all(np.isfinite(speeds) & (speeds > 0)):
        raise ValueError(f"speeds must be {n_trials} positive peak speeds [m/s], got {list(speeds)!r}")
    return [Trial(s, c, float(v), i, seed * 1000 + 100 * j + i, duration, state, disturbance_start, variant)
            for s in scenarios for c in controllers for j in range(seeds) for i, v in enumerate(speeds)]


def protocol_trials(n_trials: int = 20, seeds: int = PROTOCOL_SEEDS, **kw) -> list[Trial]:
    """Table I as the study flies it: ``n_trials`` speeds x ``seeds`` seeds per speed x the four
    scenarios, ES-HPC-MPC and the baseline each in the configuration its equal-budget tuning
    chose (:data:`PROTOCOL_VARIANT`), paired by (speed, seed). Other :func:`trials` arguments pass through."""
    kw.setdefault("controllers", PROTOCOL_CONTROLLERS)
    kw.setdefault("variant", PROTOCOL_VARIANT)
    return trials(n_trials, seeds=seeds, **kw)


class Table1Sweep(Sweep):
    """Table I's trials for the sweep runner (:func:`eshpc.study.sweep.run_sweep`): one
    Lissajous flight per trial; one pair's ideal, force and moment trials share their start."""

    desc = "Table I"

    def plan(self, trial: Trial) -> FlightPlan:
        fly_kw, opts = variant_options(trial.variant, trial.controller)
        kw = scenario_fly_kwargs(trial)
        if trial.variant == "force-on-quadrotor" and trial.scenario == "force":
            kw["disturbance"] = [StepForce(kw["magnitude"], (1.0, 0.0, 0.0), start=trial.disturbance_start,
                                           duration=PAPER_PUSH_DURATION_S, target="quadrotor")]
        if trial.variant in ("force-0.5N", "force-0.7N") and trial.scenario == "force":
            kw["magnitude"] = float(trial.variant[6:9])
        if trial.variant == "push-up-slack" and trial.scenario == "force":
            kw["magnitude"] = SLACK_PUSH_N
            kw["disturbance"] = [StepForce(SLACK_PUSH_N, (0.0, 0.0, 1.0), start=trial.disturbance_start,
                                           duration=SLACK_PUSH_S, target="payload")]
        kw.update(fly_kw)
        if opts:
            kw["controller_options"] = opts
        kw = {"speed": trial.speed, "duration": trial.duration, "seed": trial.seed, **kw}
        return FlightPlan(trial.controller, "lissajous", {k: v for k, v in kw.items() if k not in DISTURBANCE_ARGS},
                          {k: v for k, v in kw.items() if k in DISTURBANCE_ARGS})

    def result(self, trial: Trial, flown, plan: FlightPlan | None, wall_s: float) -> dict:
        try:
            if isinstance(flown, BaseException):
                raise flown
            rec, ref = flown
            out = flight_summary(rec, ref)
            after = rec.t >= ref.trajectory.ramp if hasattr(ref.trajectory, "ramp") else np.ones(len(rec), bool)
            if after.any():
                err = np.linalg.norm(rec.x[after][:, 0:3] - ref.payload_positions(rec.t[after]), axis=1)
                out["rmse_after_ramp_m"] = float(np.sqrt(np.mean(err**2)))
            else:  # a flight shorter than the ramp-in
                out["rmse_after_ramp_m"] = math.nan
            out["push_n"] = plan.disturbance.get("magnitude") if trial.scenario == "force" else None
            out["error"] = None
        except Exception as exc:  # noqa: BLE001 - a trial that fails is a result, not a crash
            out = {"payload_rmse_m": math.nan, "min_h": math.nan, "violation": None,
                   "error": f"{type(exc).__name__}: {exc}"}
        out.update(asdict(trial))
        out["outcome"] = classify(out)
        out["wall_s"] = wall_s
        return out

    def branch_key(self, t: Trial, index: int):
        if t.scenario not in BRANCHING_SCENARIOS:
            return None
        return (t.controller, t.speed, t.index, t.seed, t.duration, t.state, t.disturbance_start, t.variant)


#: the one Table I adapter
TABLE1 = Table1Sweep()


def run_trial(trial: Trial) -> dict:
    """One trial flown alone; never raises for a flight that goes wrong (it is reported)."""
    return fly_item(TABLE1, trial)



def compile_trial_controllers(trial_list: Iterable[Trial] = ()) -> None:
    """Compile the MPC functions of every (controller, variant) of ``trial_list`` (and the two
    MPCs' defaults) once, before the workers start."""
    pairs = {("es-hpc-mpc", "default"), ("baseline", "default")} | {(t.controller, t.variant) for t in trial_list}
    compile_controllers([(c, variant_options(v, c)[1]) for c, v in sorted(pairs)])


def run_table1(trial_list: Sequence[Trial], jobs: int = 1, progress: bool = True,
               store: TrialStore | Path | str | None = None, executor: Executor | None = None) -> list[dict]:
    """Run every trial, in parallel over ``jobs`` processes, with a progress bar; results in
    the order of ``trial_list``. With ``store`` (a :class:`~eshpc.study.trial_store.TrialStore`
    or its folder) each finished trial is saved as it finishes and trials already there for
    this code are reused (an interrupted run continues). With ``executor`` (any
    :class:`concurrent.futures.Executor`, e.g. a dask.distributed ``client.get_executor()``)
    the trials run there and ``jobs`` is ignored; a trial whose worker fails twice is
    reported as failed (:meth:`Table1Sweep.failed`)."""
    jobs = check_jobs(jobs)
    if store is not None and not isinstance(store, TrialStore):
        store = TrialStore(store, "table1")
    trial_list = list(trial_list)
    flown = [flown_trial(t) for t in trial_list]
    unique = list(dict.fromkeys(flown))  # each distinct flight once, in first-seen order
    compile_trial_controllers(unique)
    done = dict(zip(unique, run_sweep(TABLE1, unique, jobs=jobs, progress=progress, store=store, executor=executor)))
    return [{**done[f], **asdict(t)} for t, f in zip(trial_list, flown)]



def run_variants(variants: Iterable[str] = tuple(VARIANTS), *, speeds: Sequence[float] = (1.5, 2.5, 3.5),
                 scenarios: Sequence[str] = ("ideal", "force"), controllers: Sequence[str] = ("es-hpc-mpc", "baseline"),
                 duration: float = 12.0, state: str = "estimated", jobs: int = 1,
                 progress: bool = True, store: TrialStore | Path | str | None = None,
                 disturbance_start: float = TABLE1_PUSH_START_S) -> list[dict]:
    """Table I's rows again under each variant (:data:`VARIANTS`), on a subset of speeds and
    scenarios: how much each unpublished choice moves the comparison. Returns aggregated rows
    with a ``variant`` column. ``duration`` and ``disturbance_start`` [s] as in :func:`trials`."""
    tl = []
    for v in variants:
        tl += trials(len(speeds), controllers=controllers, scenarios=scenarios, duration=duration, state=state,
                     variant=v, speeds=np.asarray(speeds, float), disturbance_start=disturbance_start)
    return aggregate(run_table1(tl, jobs=jobs, progress=progress, store=store))
