"""The simulation study of the paper's Table I: Lissajous trajectories with peak speeds spread
over 1.5-3.5 m/s, four scenarios, each controller; payload RMSE (mean +- std over trials) and
the perception violation rate (share of trials with h(x) < 0 at some time).

Scenarios (Section VI-B): ``ideal`` (plant = model), ``mass`` (plant payload mass +50 %),
``force`` (a step on the payload along world +x for 0.5 s at ``disturbance_start``, its size drawn
per trial uniformly over the paper's 0.5-0.7 N: :func:`push_magnitude`),
``moment`` (0.04 N m step on the quadrotor about its body x axis for 0.5 s).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eshpc.atomic import atomic_files
from eshpc.control.lyapunov import LoopBandwidths, clf_gains_for
from eshpc.control.mpc import MpcConfig
from eshpc.control.perception import PerceptionBarrier, default_barrier
from eshpc.params import SystemParams
from eshpc.sim.disturbances import PAPER_PUSH_DURATION_S, StepForce
from eshpc.study.flights import DISTURBANCE_ARGS, compile_controllers
from eshpc.study.metrics import flight_summary
from eshpc.study.sweep import FlightPlan, Sweep, fly_item, run_sweep
from eshpc.study.trial_store import TrialStore
from eshpc.study.tuning import load_tuned_config
from eshpc.study.scenarios import (BRANCHING_SCENARIOS, SCENARIOS, TABLE1_PUSH_START_S, Trial,
                                    push_magnitude, scenario_fly_kwargs)
from eshpc.study.statistics import BOOTSTRAP_RESAMPLES, mean_interval, reduction_interval, wilson_interval  # noqa: F401
from eshpc.sim.provenance import environment_info
from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from collections.abc import Iterable, Sequence

    from numpy.typing import ArrayLike

# Trial, SCENARIOS, scenario_fly_kwargs and the intervals are imported from their homes
# (eshpc.study.scenarios, eshpc.study.statistics) and may still be imported from here.
__all__ = ["PAPER_TABLE1", "PROTOCOL_SEEDS", "PROTOCOL_CONTROLLERS", "PROTOCOL_VARIANT", "protocol_trials",
           "LADDER", "tuned_config", "tuned_config_path", "trials", "flown_trial", "Table1Sweep",
           "TABLE1", "run_trial", "compile_trial_controllers", "run_table1", "aggregate",
           "table1_markdown", "write_results", "load_results", "load_rows"]

#: the Table I protocol (the fair study of the chapter *Simulation study*): seeds per speed
PROTOCOL_SEEDS = 5
#: the Table I protocol's controllers, compared pair by pair
PROTOCOL_CONTROLLERS = ("es-hpc-mpc", "baseline")
#: the configurations the protocol flies: the committed equal-budget tuning (``VARIANTS``)
PROTOCOL_VARIANT = "tuned"

#: the slack variant's push: straight up on the payload, above its weight m_L g = 1.01 N
SLACK_PUSH_N, SLACK_PUSH_S = 1.5, 0.2


#: the paper's Table I: (ES-HPC-MPC mean, std, baseline mean, std, reduction %, violations ES, baseline)
PAPER_TABLE1 = {
    "ideal": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.076, 0.004, 0.0), "reduction": 35.5},
    "mass": {"es-hpc-mpc": (0.091, 0.003, 0.0), "baseline": (0.085, 0.003, 0.0), "reduction": -7.1},
    "force": {"es-hpc-mpc": (0.052, 0.001, 0.0), "baseline": (0.120, 0.040, 0.10), "reduction": 56.7},
    "moment": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.0855, 0.013, 0.10), "reduction": 42.7},
}


#: Departures from the settings of record, for investigating where the reproduction and the
#: paper disagree (the chapter *Simulation study*). Each is one change; none is the default.
VARIANTS = {
    "default": "the settings of record",
    "true-state": "fly on the true state instead of the onboard estimate",
    "horizon-N40": "MPC horizon N = 40 (0.8 s) instead of 20 (0.4 s)",
    "horizon-N10-1s": "N = 10 steps of 0.1 s (1 s), like the group's acados payload MPC",
    "force-0.5N": "the lower end of the paper's force range: 0.5 N instead of 0.6 N",
    "force-0.7N": "the upper end of the paper's force range: 0.7 N instead of 0.6 N",
    "force-on-quadrotor": "the step force acts on the quadrotor instead of the payload",
    "payload-loop-x2": "ES-CLF payload gains from a payload loop twice as fast (w_load 4.4 rad/s)",
    "payload-loop-x4": "ES-CLF payload gains from a payload loop four times as fast (w_load 8.8 rad/s)",
    "no-cbf": "CBF slack penalties ~0 (1e-6): the barrier switched off, only the ES-CLF parts remain",
    "no-clf-constraint": "CLF slack penalties ~0 (1e-8): the decay constraint switched off, the ES-CLF cost kept",
    "light-inputs": "ES-HPC-MPC's input weights / 100: the ES-CLF cost dominates the input regularisation",
    "hard-cbf": "CBF slack penalties x100 (1e2, 1e2): the barrier nearly hard",
    "cbf-first-node": "the CBF row only at the first predicted node (a safety filter) instead of all N",
    "cbf-alpha-1": "CBF rate alpha = 1 1/s (the development code's) instead of 20: it does not admit the fast references",
    "barrier-cylinder": "the paper's literal K = diag(kappa_x, kappa_y, 0): a cylinder that ignores the depth",
    "barrier-dev-code": "the development code's barrier: a circle, r_max = 0.30 m, K = diag(1, 1, 0), alpha = 1",
    "cost-only": "ES-HPC-MPC with the ES-CLF cost alone: CLF and CBF slacks ~0, both constraints switched off",
    "tuned": "each MPC flies the configuration its equal-budget tuning study chose (eshpc/data/tuned-*.json)",
    "push-up-slack": "the force scenario's push straight up (world +z) at 1.5 N for 0.2 s: more than m_L g, the cable goes slack",
}


def variant_options(variant: str, controller: str) -> tuple[dict, dict]:
    """(extra arguments of :func:`eshpc.study.flights.fly`, controller options) of a variant."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")

    fly_kw, cfg = {}, None
    if variant == "true-state":
        fly_kw["state"] = "ideal"
    elif variant == "horizon-N40":
        cfg = MpcConfig(N=40)
    elif variant == "horizon-N10-1s":
        cfg = MpcConfig(N=10, dt=0.1)
    elif variant in ("payload-loop-x2", "payload-loop-x4") and controller == "es-hpc-mpc":
        f = 2.0 if variant.endswith("x2") else 4.0
        g = LoopBandwidths()
        cfg = MpcConfig(gains=clf_gains_for(replace(g, w_load=f * g.w_load), SystemParams()))
    elif variant == "no-cbf" and controller == "es-hpc-mpc":
        cfg = MpcConfig(cbf_slack=(1e-6, 1e-6))
    elif variant == "no-clf-constraint" and controller == "es-hpc-mpc":
        cfg = MpcConfig(clf_slack=(1e-8, 1e-8))
    elif variant == "light-inputs" and controller == "es-hpc-mpc":
        cfg = MpcConfig(input_weight=tuple(w / 100 for w in MpcConfig().input_weight))
    elif variant == "hard-cbf" and controller == "es-hpc-mpc":
        cfg = MpcConfig(cbf_slack=(100.0, 100.0))
    elif variant == "cbf-first-node" and controller == "es-hpc-mpc":
        cfg = MpcConfig(cbf_nodes=1)
    elif variant == "cost-only" and controller == "es-hpc-mpc":
        cfg = MpcConfig(clf_slack=(1e-8, 1e-8), cbf_slack=(1e-6, 1e-6))
    elif variant == "tuned" and controller in ("es-hpc-mpc", "baseline"):
        cfg = tuned_config(controller)
    elif variant == "cbf-alpha-1" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=replace(default_barrier(SystemParams()), alpha=1.0))
    elif variant == "barrier-cylinder" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=default_barrier(SystemParams(), cone=False))
    elif variant == "barrier-dev-code" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=PerceptionBarrier(r_max=0.30, kappa_x=1.0, kappa_y=1.0, alpha=1.0))
    opts = {"verbose": False}
    if cfg is not None:
        opts["cfg"] = cfg
    return fly_kw, opts


#: the ablation ladder of ES-HPC-MPC: each rung adds one ingredient (variant, label)
LADDER = (("cost-only", "ES-CLF cost only"), ("no-cbf", "+ CLF rows"), ("no-clf-constraint", "cost + CBF rows"),
          ("default", "full (cost + CLF + CBF)"))


def tuned_config_path(controller: str) -> Path:
    """Where the committed tuned configuration of ``controller`` lives (package data)."""
    return Path(__file__).resolve().parent.parent / "data" / f"tuned-{controller}.json"


def tuned_config(controller: str):
    """The :class:`~eshpc.control.mpc.MpcConfig` the committed tuning study chose for ``controller``."""
    path = tuned_config_path(controller)
    if not path.is_file():
        raise ValueError(f"no tuned configuration for {controller} at {path}; run "
                         f"'python -m eshpc tune --controller {controller} --out {path}' (README, Tuning)")
    return load_tuned_config(path)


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
        out["wall_s"] = wall_s
        return out

    def failed(self, trial: Trial, exc: BaseException) -> dict:
        out = {"payload_rmse_m": math.nan, "min_h": math.nan, "violation": None,
               "error": f"WorkerError: {type(exc).__name__}: {exc}"}
        out.update(asdict(trial))
        out["wall_s"] = math.nan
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


#: variants that change only the force scenario's push: in the other scenarios they fly the default
DISTURBANCE_VARIANTS = ("force-0.5N", "force-0.7N", "force-on-quadrotor", "push-up-slack")


def flown_trial(trial: Trial) -> Trial:
    """The flight that ``trial`` actually is: a variant that changes nothing for this controller
    and scenario (an ES-HPC-MPC-only setting on the baseline, a push variant without a push) is
    the default flight, and *true-state* is the default flight on the true state. Flying that
    one instead of a copy under another name saves the duplicates (about 90 of the study's
    variant flights); :func:`run_table1` gives the result back under the trial's own name."""
    if trial.variant == "default":
        return trial
    if trial.variant in DISTURBANCE_VARIANTS:
        return trial if trial.scenario == "force" else replace(trial, variant="default")
    fly_kw, opts = variant_options(trial.variant, trial.controller)
    if "cfg" in opts:
        return trial
    if not fly_kw:
        return replace(trial, variant="default")
    if set(fly_kw) == {"state"}:
        return replace(trial, variant="default", state=fly_kw["state"])
    return trial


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


def aggregate(results: list[dict]) -> list[dict]:
    """Per scenario and controller: RMSE mean and std, violation rate, the paper's values,
    the error reduction of ES-HPC-MPC against the baseline, and the failed trials."""
    rows = []
    groups = {}
    for r in results:
        groups.setdefault((r["scenario"], r["controller"], r.get("variant", "default")), []).append(r)
    for (scen, ctrl, variant), rs in groups.items():
        rm = np.array([r["payload_rmse_m"] for r in rs], float)
        ok = np.isfinite(rm)
        viol = [bool(r["violation"]) for r in rs if r["violation"] is not None]
        paper = PAPER_TABLE1.get(scen, {}).get(ctrl)
        def mean_of(key, rs=rs):
            v = np.array([r.get(key, math.nan) for r in rs], float)
            return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan

        rows.append({"scenario": scen, "controller": ctrl, "variant": variant, "trials": len(rs),
                     "failed": int((~ok).sum()),
                     "rmse_after_ramp_m": mean_of("rmse_after_ramp_m"),
                     "min_h": _nanmin([r.get("min_h", math.nan) for r in rs]),
                     "clf_active_share": mean_of("clf_active_share"), "cbf_active_share": mean_of("cbf_active_share"),
                     "slack_share": mean_of("slack_share"),
                     "rmse_mean_m": float(rm[ok].mean()) if ok.any() else math.nan,
                     "rmse_std_m": float(rm[ok].std(ddof=1)) if ok.sum() > 1 else 0.0,
                     "rmse_median_m": float(np.median(rm[ok])) if ok.any() else math.nan,
                     "rmse_ci95": mean_interval(rm[ok]),
                     "violation_rate": float(np.mean(viol)) if viol else math.nan,
                     "violation_ci95": wilson_interval(sum(viol), len(viol)),
                     "paper_rmse_mean_m": paper[0] if paper else None, "paper_rmse_std_m": paper[1] if paper else None,
                     "paper_violation_rate": paper[2] if paper else None})
    by = {(r["scenario"], r["controller"], r["variant"]): r for r in rows}
    for r in rows:
        if r["controller"] == "es-hpc-mpc" and (r["scenario"], "baseline", r["variant"]) in by:
            b = by[(r["scenario"], "baseline", r["variant"])]["rmse_mean_m"]
            r["reduction_pct"] = float(100 * (b - r["rmse_mean_m"]) / b) if b and np.isfinite(b) else math.nan
            r["reduction_ci95"] = reduction_interval(groups[(r["scenario"], "es-hpc-mpc", r["variant"])],
                                                     groups[(r["scenario"], "baseline", r["variant"])])
            r["paper_reduction_pct"] = PAPER_TABLE1[r["scenario"]]["reduction"]
    return rows


def _nanmin(values) -> float:
    v = np.array([math.nan if x is None else x for x in values], float)
    return float(np.nanmin(v)) if np.isfinite(v).any() else math.nan


def table1_markdown(rows: Iterable[dict]) -> str:
    """The aggregated Table I rows (:func:`aggregate`) as a Markdown table beside the paper's numbers."""
    head = "| scenario | controller | RMSE [m] (mean +- std) | paper | violations | paper | reduction [95 % CI] | paper |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = (f"{r['paper_rmse_mean_m']:.3f} +- {r['paper_rmse_std_m']:.3f}" if r["paper_rmse_mean_m"] is not None else "-")
        pv = f"{r['paper_violation_rate'] * 100:.0f} %" if r["paper_violation_rate"] is not None else "-"
        ci = r.get("reduction_ci95") or [math.nan, math.nan]
        red = (f"{r['reduction_pct']:.1f} % [{ci[0]:.0f}, {ci[1]:.0f}]" if "reduction_pct" in r else "")
        pred = f"{r['paper_reduction_pct']:.1f} %" if "paper_reduction_pct" in r else ""
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['rmse_mean_m']:.3f} +- {r['rmse_std_m']:.3f} | {paper} | "
                     f"{r['violation_rate'] * 100:.0f} % | {pv} | {red} | {pred} |")
    return "\n".join(lines)


def write_results(results: Sequence[dict], rows: Sequence[dict], out_dir: Path | str, config: dict) -> dict[str, str]:
    """CSV (per trial and aggregated), Markdown and JSON with provenance, all four or none
    (each written to a temporary file, all renamed into place at the end); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"trials_csv": out / "table1_trials.csv", "table_csv": out / "table1.csv",
             "markdown": out / "table1.md", "json": out / "table1.json"}

    def csv_writer(table: Sequence[dict]):
        def write(fh) -> None:
            w = csv.DictWriter(fh, fieldnames=sorted({k for r in table for k in r}))
            w.writeheader()
            w.writerows(table)
        return write

    doc = {"format": "eshpc-table1/1", "config": config, "rows": rows, "trials": results,
           "environment": environment_info()}
    atomic_files({paths["trials_csv"]: csv_writer(results), paths["table_csv"]: csv_writer(rows),
                  paths["markdown"]: lambda fh: fh.write(table1_markdown(rows) + "\n"),
                  paths["json"]: lambda fh: fh.write(json.dumps(doc, indent=1, default=str))})
    return {k: str(v) for k, v in paths.items()}


def load_results(path: Path | str) -> dict:
    """Read a ``table1.json`` written by :func:`write_results` (plain JSON: nothing is
    executed). Raises ValueError saying what is wrong with a foreign or damaged file."""
    p = Path(path)
    if p.is_dir():
        p = p / "table1.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"no Table I results at {p}; run `python -m eshpc table1 --out {p.parent}` first") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p} is not a JSON file written by eshpc table1 ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != "eshpc-table1/1":
        raise ValueError(f"{p} is not an eshpc Table I result (expected format 'eshpc-table1/1')")
    rows = data.get("rows")
    need = {"scenario", "controller", "rmse_mean_m", "rmse_std_m", "violation_rate"}
    if not isinstance(rows, list) or not all(isinstance(r, dict) and need <= set(r) for r in rows):
        raise ValueError(f"{p}: 'rows' must be a list of rows with {sorted(need)}")
    return data


def load_rows(path: Path | str) -> list[dict]:
    """The aggregated rows of a saved Table I (see :func:`load_results`)."""
    return load_results(path)["rows"]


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


def _tracking_verdict(ours: float, paper: float, ci: Sequence[float] | None = None) -> str:
    if not np.isfinite(ours):
        return "not measured"
    if ci is not None and len(ci) == 2 and np.all(np.isfinite(ci)) and ci[0] <= 0 <= ci[1]:
        return "inconclusive (the 95 % interval spans 0)"
    if np.sign(ours) != np.sign(paper):
        return "not reproduced"
    return "reproduced" if abs(ours - paper) <= 15.0 else "partly (same sign, different size)"


def verdicts(rows: Iterable[dict], variant: str = "default") -> list[dict]:
    """The claims of Section VI-B, each with the paper's number, this reproduction's and a
    verdict by a fixed rule: a tracking claim is *inconclusive* when the paired bootstrap 95 %
    interval of the error reduction spans 0; otherwise *reproduced* when the reduction has the
    paper's sign and lies within 15 percentage points of it, *partly* with the sign only, *not
    reproduced* with the opposite sign. Perception claims compare violation rates. ``variant``
    selects the rows (the settings of record, or e.g. ``tuned``)."""
    by = {(r["scenario"], r["controller"]): r for r in rows if r.get("variant", "default") == variant}
    names = {"ideal": "ideal model", "mass": "payload mass +50 %", "force": "0.6 N force", "moment": "0.04 N m moment"}
    out = []
    for s in SCENARIOS:
        es, bl = by.get((s, "es-hpc-mpc")), by.get((s, "baseline"))
        if not es or not bl:
            continue
        paper = PAPER_TABLE1[s]["reduction"]
        ours = es.get("reduction_pct", math.nan)
        ci = es.get("reduction_ci95")
        better = "ES-HPC-MPC" if paper > 0 else "the baseline"
        shown = f"{ours:+.1f} %" + (f" [{ci[0]:+.0f}, {ci[1]:+.0f}]" if ci and np.all(np.isfinite(ci)) else "")
        out.append({"claim": f"{names[s]}: {better} tracks the payload better ({paper:+.1f} % error reduction)",
                    "paper": f"{paper:+.1f} %", "this reproduction": shown,
                    "verdict": _tracking_verdict(ours, paper, ci)})
    es_rates = {s: by[(s, "es-hpc-mpc")]["violation_rate"] for s in SCENARIOS if (s, "es-hpc-mpc") in by}
    bl_rates = {s: by[(s, "baseline")]["violation_rate"] for s in SCENARIOS if (s, "baseline") in by}
    if es_rates:
        zero = all(v == 0 for v in es_rates.values())
        fewer = all(es_rates[s] <= bl_rates.get(s, 1.0) for s in es_rates)
        out.append({"claim": "ES-HPC-MPC keeps the payload in view in every trial (0 % violations everywhere)",
                    "paper": "0 % in all four", "this reproduction": ", ".join(f"{s} {100 * v:.0f} %" for s, v in es_rates.items()),
                    "verdict": "reproduced" if zero else ("partly (nowhere more violations than the baseline)" if fewer
                                                          else "not reproduced")})
    for s in ("force", "moment"):
        if s in bl_rates and s in es_rates:
            paper_b = PAPER_TABLE1[s]["baseline"][2]
            worse = bl_rates[s] > es_rates[s]
            out.append({"claim": f"{names[s]}: the baseline loses the payload from view, ES-HPC-MPC does not",
                        "paper": f"baseline {100 * paper_b:.0f} %, ES-HPC-MPC 0 %",
                        "this reproduction": f"baseline {100 * bl_rates[s]:.0f} %, ES-HPC-MPC {100 * es_rates[s]:.0f} %",
                        "verdict": ("reproduced" if worse and es_rates[s] == 0 else
                                    "partly (the baseline violates more)" if worse else "not reproduced")})
    return out
