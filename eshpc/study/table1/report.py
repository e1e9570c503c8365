"""Table I's numbers from its trials: the paper's table (:data:`PAPER_TABLE1`), the rows per
scenario and controller with their intervals (:func:`aggregate`), the table as Markdown, the
results saved with their parameters and read back, and the verdict on each claim of
Section VI-B (:func:`verdicts`). The intervals themselves are in :mod:`eshpc.study.statistics`.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eshpc.atomic import atomic_files
from eshpc.sim.provenance import environment_info
from eshpc.study.metrics import FAILED_OUTCOMES, OUTCOMES, classify
from eshpc.study.scenarios import SCENARIOS
from eshpc.study.statistics import mean_interval, reduction_interval, wilson_interval

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

__all__ = ["PAPER_TABLE1", "aggregate", "table1_markdown", "write_results", "load_results", "load_rows", "verdicts",
           "verdicts_across", "TRACKING_TOLERANCE_PTS"]

#: the paper's Table I: (ES-HPC-MPC mean, std, baseline mean, std, reduction %, violations ES, baseline)
PAPER_TABLE1 = {
    "ideal": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.076, 0.004, 0.0), "reduction": 35.5},
    "mass": {"es-hpc-mpc": (0.091, 0.003, 0.0), "baseline": (0.085, 0.003, 0.0), "reduction": -7.1},
    "force": {"es-hpc-mpc": (0.052, 0.001, 0.0), "baseline": (0.120, 0.040, 0.10), "reduction": 56.7},
    "moment": {"es-hpc-mpc": (0.049, 0.001, 0.0), "baseline": (0.0855, 0.013, 0.10), "reduction": 42.7},
}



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

        outcomes = [r.get("outcome") or classify(r) for r in rs]
        rows.append({"scenario": scen, "controller": ctrl, "variant": variant, "trials": len(rs),
                     "failed": int((~ok).sum()),
                     "outcomes": {o: outcomes.count(o) for o in OUTCOMES},
                     "failed_flights": sum(outcomes.count(o) for o in FAILED_OUTCOMES),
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


#: how far outside this reproduction's 95 % interval the paper's error reduction may lie and still
#: count as reproduced [percentage points]: the paper's own numbers are means of unstated trials
TRACKING_TOLERANCE_PTS = 5.0


def _tracking_verdict(ours: float, paper: float, ci: Sequence[float] | None = None) -> str:
    if not np.isfinite(ours):
        return "not measured"
    has_ci = ci is not None and len(ci) == 2 and bool(np.all(np.isfinite(ci)))
    if has_ci and ci[0] <= 0 <= ci[1]:
        return "inconclusive (the 95 % interval spans 0)"
    tol = TRACKING_TOLERANCE_PTS
    inside = (ci[0] - tol <= paper <= ci[1] + tol) if has_ci else abs(ours - paper) <= tol
    if inside:
        return "reproduced"
    if np.sign(ours) == np.sign(paper):
        return "partly (same sign; the paper's number outside the interval)"
    return "not reproduced"


def verdicts(rows: Iterable[dict], variant: str = "default") -> list[dict]:
    """The claims of Section VI-B, each with the paper's number, this reproduction's and a
    verdict by a fixed rule. A tracking claim is *inconclusive* when the paired bootstrap 95 %
    interval of the error reduction spans 0; otherwise *reproduced* when the paper's reduction lies
    inside that interval or within :data:`TRACKING_TOLERANCE_PTS` of it, *partly* when only the
    sign agrees, *not reproduced* with the opposite sign. A violation claim is *reproduced* when
    the paper's rate lies in the Wilson 95 % interval of the measured one (for a rate of 0 %: no
    trial violated); the claim that only the baseline loses the payload is *reproduced* when the
    baseline violates more often than ES-HPC-MPC and both rates agree with the paper's in that
    sense, *partly* when the baseline only violates more often, *inconclusive* when neither
    violates more often but the baseline's interval still holds the paper's rate (too few trials to
    tell), else *not reproduced*. ``variant`` selects the rows
    (the configuration of record, or e.g. ``tuned``)."""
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
    def covers(row: dict, rate: float) -> bool:  # the paper's rate inside the row's Wilson interval
        lo, hi = row.get("violation_ci95") or (math.nan, math.nan)
        return bool(np.isfinite(lo) and lo <= rate <= hi) if rate > 0 else row["violation_rate"] == 0

    if es_rates:
        zero = all(covers(by[(s, "es-hpc-mpc")], 0.0) for s in es_rates)
        out.append({"claim": "ES-HPC-MPC keeps the payload in view in every trial (0 % violations everywhere)",
                    "paper": "0 % in all four", "this reproduction": ", ".join(f"{s} {100 * v:.0f} %" for s, v in es_rates.items()),
                    "verdict": "reproduced" if zero else "not reproduced"})
    for s in ("force", "moment"):
        if s in bl_rates and s in es_rates:
            paper_b = PAPER_TABLE1[s]["baseline"][2]
            worse = bl_rates[s] > es_rates[s]
            both = covers(by[(s, "baseline")], paper_b) and covers(by[(s, "es-hpc-mpc")], 0.0)
            lo, hi = by[(s, "baseline")].get("violation_ci95") or (math.nan, math.nan)
            band = f" [{100 * lo:.0f}, {100 * hi:.0f}]" if np.isfinite(lo) and np.isfinite(hi) else ""
            out.append({"claim": f"{names[s]}: the baseline loses the payload from view, ES-HPC-MPC does not",
                        "paper": f"baseline {100 * paper_b:.0f} %, ES-HPC-MPC 0 %",
                        "this reproduction": (f"baseline {100 * bl_rates[s]:.0f} %{band}, ES-HPC-MPC {100 * es_rates[s]:.0f} % "
                                              f"({by[(s, 'baseline')].get('trials', '?')} trials each)"),
                        "verdict": ("reproduced" if worse and both else
                                    "partly (the baseline violates more)" if worse else
                                    "inconclusive (neither violates more; too few trials to tell)" if both else
                                    "not reproduced")})
    return out


def verdicts_across(rows: Iterable[dict], variants: Mapping[str, str]) -> list[dict]:
    """The claims of :func:`verdicts` side by side for several configurations flown on the same
    protocol: ``variants`` maps a variant of ``rows`` to its column's name. One row per claim,
    ``{"claim", <column>: verdict ...}`` (``None`` where a variant lacks the claim's scenarios), and
    ``"same"``: whether every column gives the claim the same verdict, reading only the verdict's
    first word (*partly (the baseline violates more)* and *partly* agree)."""
    rows = list(rows)
    table: dict[str, dict] = {}
    for v, col in variants.items():
        for r in verdicts(rows, variant=v):
            table.setdefault(r["claim"], {"claim": r["claim"]})[col] = r["verdict"]
    out = []
    for claim, r in table.items():
        cells = [r.get(col) for col in variants.values()]
        heads = {c.split(" (")[0] for c in cells if c is not None}
        out.append({"claim": claim, **{col: r.get(col) for col in variants.values()},
                    "same": None not in cells and len(heads) == 1})
    return out
