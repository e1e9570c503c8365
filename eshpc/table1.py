"""The simulation study of the paper's Table I: Lissajous trajectories with peak speeds spread
over 1.5-3.5 m/s, four scenarios, each controller; payload RMSE (mean +- std over trials) and
the perception violation rate (share of trials with h(x) < 0 at some time).

Scenarios (Section VI-B): ``ideal`` (plant = model), ``mass`` (plant payload mass +50 %),
``force`` (0.6 N step on the payload along world +x for 0.5 s, at ``disturbance_start``),
``moment`` (0.04 N m step on the quadrotor about its body x axis for 0.5 s).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .provenance import environment_info

__all__ = ["PAPER_TABLE1", "SCENARIOS", "Trial", "trials", "run_trial", "run_table1", "aggregate", "write_results"]

SCENARIOS = ("ideal", "mass", "force", "moment")

#: the paper's Table I: (ES-HPC-MPC mean, std, baseline mean, std, reduction %, violations ES, baseline)
PAPER_TABLE1 = {
    "ideal": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.076, 0.004, 0.0), "reduction": 35.5},
    "mass": {"es-hpc-mpc": (0.091, 0.003, 0.0), "baseline": (0.085, 0.003, 0.0), "reduction": -7.1},
    "force": {"es-hpc-mpc": (0.052, 0.001, 0.0), "baseline": (0.120, 0.040, 0.10), "reduction": 56.7},
    "moment": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.0855, 0.013, 0.10), "reduction": 42.7},
}


@dataclass(frozen=True)
class Trial:
    scenario: str
    controller: str
    speed: float
    index: int
    seed: int
    duration: float
    state: str
    disturbance_start: float


def trials(n_trials: int = 20, controllers=("es-hpc-mpc", "baseline", "geometric"), scenarios=SCENARIOS,
           duration: float = 12.0, state: str = "estimated", disturbance_start: float = 6.0, seed: int = 0):
    """The grid of trials: ``n_trials`` peak speeds evenly over 1.5-3.5 m/s per scenario and
    controller, each trial seeded from ``seed`` and its index (same sensors for every controller)."""
    if not (isinstance(n_trials, int) and n_trials >= 1):
        raise ValueError(f"n_trials must be a whole number >= 1, got {n_trials!r}")
    for s in scenarios:
        if s not in SCENARIOS:
            raise ValueError(f"unknown scenario {s!r}; valid: {', '.join(SCENARIOS)}")
    speeds = np.linspace(1.5, 3.5, n_trials) if n_trials > 1 else np.array([2.5])
    return [Trial(s, c, float(v), i, seed * 1000 + i, duration, state, disturbance_start)
            for s in scenarios for c in controllers for i, v in enumerate(speeds)]


def run_trial(trial: Trial) -> dict:
    """One flight; never raises for a flight that goes wrong (it is reported)."""
    from .flights import fly, summarize

    kw = {"disturbance": {"force": "force", "moment": "moment"}.get(trial.scenario, "none"),
          "mass_factor": 1.5 if trial.scenario == "mass" else 1.0}
    opts = {} if trial.controller == "geometric" else {"controller_options": {"verbose": False}}
    start = time.perf_counter()
    try:
        rec, ref = fly(trial.controller, "lissajous", speed=trial.speed, duration=trial.duration, seed=trial.seed,
                       state=trial.state, disturbance_start=trial.disturbance_start, **kw, **opts)
        out = summarize(rec, ref)
        out["error"] = None
    except Exception as exc:  # noqa: BLE001 - a trial that fails is a result, not a crash
        out = {"payload_rmse_m": math.nan, "min_cbf": math.nan, "cbf_violation": None, "error": f"{type(exc).__name__}: {exc}"}
    out.update(asdict(trial))
    out["wall_s"] = time.perf_counter() - start
    return out


def _warm_cache():
    """Compile the MPC functions once before the workers start (they then only load them)."""
    from .flatness import flat_reference
    from .mpc import BaselineMpc, EsHpcMpc
    from .params import SystemParams
    from .trajectories import Lissajous

    p = SystemParams()
    ref = flat_reference(p, Lissajous(duration=1.0))
    EsHpcMpc(p, ref)
    BaselineMpc(p, ref)


def run_table1(trial_list, jobs: int = 1, progress: bool = True) -> list[dict]:
    """Run every trial, in parallel over ``jobs`` processes, with a progress bar."""
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ValueError(f"jobs must be a whole number >= 1, got {jobs!r}")
    _warm_cache()
    results = []
    from tqdm.auto import tqdm

    bar = tqdm(total=len(trial_list), desc="Table I", unit="flight", disable=not progress)
    if jobs == 1:
        for t in trial_list:
            results.append(run_trial(t))
            bar.update()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
        with ctx.Pool(jobs) as pool:
            for r in pool.imap_unordered(run_trial, trial_list):
                results.append(r)
                bar.update()
    bar.close()
    key = {(t.scenario, t.controller, t.index): k for k, t in enumerate(trial_list)}
    results.sort(key=lambda r: key[(r["scenario"], r["controller"], r["index"])])
    return results


def aggregate(results: list[dict]) -> list[dict]:
    """Per scenario and controller: RMSE mean and std, violation rate, the paper's values,
    the error reduction of ES-HPC-MPC against the baseline, and the failed trials."""
    rows = []
    groups = {}
    for r in results:
        groups.setdefault((r["scenario"], r["controller"]), []).append(r)
    for (scen, ctrl), rs in groups.items():
        rm = np.array([r["payload_rmse_m"] for r in rs], float)
        ok = np.isfinite(rm)
        viol = [bool(r["cbf_violation"]) for r in rs if r["cbf_violation"] is not None]
        paper = PAPER_TABLE1.get(scen, {}).get(ctrl)
        rows.append({"scenario": scen, "controller": ctrl, "trials": len(rs), "failed": int((~ok).sum()),
                     "rmse_mean_m": float(rm[ok].mean()) if ok.any() else math.nan,
                     "rmse_std_m": float(rm[ok].std(ddof=1)) if ok.sum() > 1 else 0.0,
                     "violation_rate": float(np.mean(viol)) if viol else math.nan,
                     "paper_rmse_mean_m": paper[0] if paper else None, "paper_rmse_std_m": paper[1] if paper else None,
                     "paper_violation_rate": paper[2] if paper else None})
    by = {(r["scenario"], r["controller"]): r for r in rows}
    for r in rows:
        if r["controller"] == "es-hpc-mpc" and (r["scenario"], "baseline") in by:
            b = by[(r["scenario"], "baseline")]["rmse_mean_m"]
            r["reduction_pct"] = float(100 * (b - r["rmse_mean_m"]) / b) if b and np.isfinite(b) else math.nan
            r["paper_reduction_pct"] = PAPER_TABLE1[r["scenario"]]["reduction"]
    return rows


def _md_table(rows) -> str:
    head = "| scenario | controller | RMSE [m] (mean +- std) | paper | violations | paper | reduction | paper |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = (f"{r['paper_rmse_mean_m']:.3f} +- {r['paper_rmse_std_m']:.3f}" if r["paper_rmse_mean_m"] is not None else "-")
        pv = f"{r['paper_violation_rate'] * 100:.0f} %" if r["paper_violation_rate"] is not None else "-"
        red = f"{r['reduction_pct']:.1f} %" if "reduction_pct" in r else ""
        pred = f"{r['paper_reduction_pct']:.1f} %" if "paper_reduction_pct" in r else ""
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['rmse_mean_m']:.3f} +- {r['rmse_std_m']:.3f} | {paper} | "
                     f"{r['violation_rate'] * 100:.0f} % | {pv} | {red} | {pred} |")
    return "\n".join(lines)


def write_results(results, rows, out_dir, config: dict) -> dict:
    """CSV (per trial and aggregated), Markdown and JSON with provenance; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"trials_csv": out / "table1_trials.csv", "table_csv": out / "table1.csv",
             "markdown": out / "table1.md", "json": out / "table1.json"}
    with open(paths["trials_csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for r in results for k in r}))
        w.writeheader()
        w.writerows(results)
    with open(paths["table_csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    paths["markdown"].write_text(_md_table(rows) + "\n")
    paths["json"].write_text(json.dumps({"format": "eshpc-table1/1", "config": config, "rows": rows, "trials": results,
                                         "environment": environment_info()}, indent=1, default=str))
    return {k: str(v) for k, v in paths.items()}
