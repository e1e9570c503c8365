"""``python -m eshpc bench``: how fast the controllers are, measured on this machine.

A benchmark, not a test: it reports numbers (median, p95, p99, max per control step,
where the time goes, an N sweep, first-build and cached-start times) and never fails on
them. The 150 Hz real-time budget is 6.67 ms per step.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import time
from typing import TYPE_CHECKING

import numpy as np

from eshpc.numerics import numerics
from eshpc.sim.provenance import environment_info
from eshpc.control.mpc import EsHpcMpc, MpcConfig
from eshpc.control.mpc.rti import condensing_path
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.sim.disturbances import DEFAULT_PUSH_START_S, StepForce
from eshpc.sim.plant import Plant
from eshpc.sim.runner import simulate
from eshpc.study.flights import fly
from eshpc.study.tuned import CONFIGS, mpc_config

if TYPE_CHECKING:
    from typing import Any

__all__ = ["run_bench", "format_bench", "numerics_ab"]

BUDGET_MS = 1000.0 / 150.0


def _stats(ms) -> dict:
    a = np.asarray(ms, float)
    a = a[np.isfinite(a)]
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "steps": int(a.size)}


def _flight_timing(controller: str, N: int, duration: float, condensing: str = "auto",
                   cfg: MpcConfig | None = None) -> dict:
    cfg = MpcConfig(N=N) if cfg is None else cfg
    rec, _ = fly(controller, "lissajous", disturbance="force", duration=duration,
                 controller_options={"cfg": cfg, "verbose": False, "condensing": condensing})
    c = rec.controller
    out = _stats(np.asarray(c["solve_ms"])[1:])
    for part in ("t_linearize_ms", "t_condense_ms", "t_qp_ms"):
        out[part.replace("t_", "").replace("_ms", "") + "_median_ms"] = float(np.nanmedian(c[part]))
    out["qp_iterations_median"] = float(np.nanmedian(c["qp_iterations"]))
    out["failures"] = int(np.nansum(np.asarray(c["fallback"]) > 0))
    return out


def numerics_ab(duration: float = 3.0, N: int = 20, rounds: int = 2) -> dict:
    """The cost of portable numerics: ES-HPC-MPC's step time on the same flight with the
    condensing kernel compiled portable and with ``-march=native`` (:mod:`eshpc.numerics`),
    interleaved ``rounds`` times (portable, native, portable, ...: this machine's speed drifts
    within minutes). Per mode: the step statistics of each run (median, p95, p99 [ms]) and the
    median of the condensing part. The native kernel is compiled on its first use."""
    runs = {"portable": [], "native": []}
    for _ in range(int(rounds)):
        for mode in runs:
            with numerics(mode):
                runs[mode].append(_flight_timing("es-hpc-mpc", N, duration, "c"))
    keys = ("median_ms", "p95_ms", "p99_ms", "condense_median_ms")
    return {"N": N, "duration_s": duration, "rounds": int(rounds),
            **{mode: {k: [r[k] for r in rs] for k in keys} for mode, rs in runs.items()}}


def _estimated_flight(duration: float) -> dict:
    """Wall time of the Table I flight on the estimator (ES-HPC-MPC, Lissajous 2.5 m/s, payload
    push) and where it goes: the runner's accumulators (``metadata['timing_s']``).

    Measured in a process that has flown once before (a 0.2 s flight of the same kind), as every
    flight of a sweep but a worker's first is: the compiled functions are loaded and the
    symbolic model built. What a process's first flight adds is ``first_flight_extra_s``
    (loading the compiled libraries from the disk cache, building the CasADi expressions)."""
    t0 = time.perf_counter()
    fly("es-hpc-mpc", "lissajous", speed=2.5, disturbance="force", duration=0.2, state="estimated",
        controller_options={"verbose": False})
    warmup = time.perf_counter() - t0
    t0 = time.perf_counter()
    rec, _ = fly("es-hpc-mpc", "lissajous", speed=2.5, disturbance="force", duration=duration,
                 state="estimated", controller_options={"verbose": False})
    wall = time.perf_counter() - t0
    tm = rec.metadata.get("timing_s", {})
    out = {"duration_s": duration, "wall_s": wall, "loop_s": tm.get("total_s", float("nan"))}
    for part in ("controller", "plant", "sensors", "estimator", "runner"):
        out[f"{part}_s"] = tm.get(f"{part}_s", float("nan"))
    out["setup_s"] = wall - out["loop_s"]  # reference table, controller build, record assembly
    out["first_flight_extra_s"] = max(warmup - 0.2 / duration * out["loop_s"] - out["setup_s"], 0.0)
    return out


def _converged_timing(duration: float) -> dict:
    rec, _ = fly("es-hpc-mpc", "lissajous", disturbance="force", disturbance_start=0.5, duration=duration,
                 controller_options={"solver": "ipopt", "verbose": False})
    return _stats(np.asarray(rec.controller["solve_ms"])[1:])


def _qp_solvers(n: int) -> dict:
    """DAQP against Clarabel (interior point) on QPs captured from a disturbed flight."""
    import daqp

    p = SystemParams()
    ref = flat_reference(p, Lissajous(duration=4.0))
    c = EsHpcMpc(p, ref, verbose=False)
    c.solver.keep_qp = True
    qps = []
    orig = c.solver.solve

    def spy(*a: Any) -> np.ndarray:
        u = orig(*a)
        qps.append(c.solver.last_qp)
        return u

    c.solver.solve = spy
    simulate(c, ref.state(0.0), n / 150.0 + 0.01, plant=Plant(p, disturbances=[StepForce(0.6, start=0.3)]))
    out = {"daqp_ms": [], "clarabel_ms": []}
    try:
        import clarabel
        import scipy.sparse as sp
    except ImportError:
        clarabel = None
    for H, f, A, bu, bl in qps:
        t = time.perf_counter()
        daqp.solve(H, f, A, bu, bl, np.zeros(len(bu), dtype=np.int32), iter_limit=2000)
        out["daqp_ms"].append(1e3 * (time.perf_counter() - t))
        if clarabel is not None:
            nvar = len(f)
            M = np.vstack([np.eye(nvar), A])
            fu, fl = bu < 1e29, bl > -1e29
            G = sp.csc_matrix(np.vstack([M[fu], -M[fl]]))
            h = np.concatenate([bu[fu], -bl[fl]])
            st = clarabel.DefaultSettings()
            st.verbose = False
            t = time.perf_counter()
            clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), f, G, h, [clarabel.NonnegativeConeT(len(h))], st).solve()
            out["clarabel_ms"].append(1e3 * (time.perf_counter() - t))
    return {k: (_stats(v) if v else None) for k, v in out.items()}


_STARTUP = """
import time; t0 = time.perf_counter()
import eshpc
from eshpc.reference.flatness import flat_reference
from eshpc.control.mpc import EsHpcMpc
p = eshpc.SystemParams()
EsHpcMpc(p, flat_reference(p, eshpc.Lissajous(duration=2.0)), verbose=False)
print(time.perf_counter() - t0)
"""


def _startup(cache: str) -> float:
    env = dict(os.environ, ESHPC_CACHE=cache)
    out = subprocess.run([sys.executable, "-c", _STARTUP], env=env, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"start-up benchmark failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def run_bench(quick: bool = False, progress: bool = True) -> dict:
    """Run every measurement; returns a JSON-serialisable dict."""
    duration = 1.0 if quick else 10.0  # quick: every measurement taken once, on 150 steps each
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    result = {"budget_ms": BUDGET_MS, "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                                  "processor": platform.processor() or platform.machine()},
              "environment": environment_info(), "flight": f"the Lissajous at 2.4 m/s for {duration:.0f} s at 150 Hz, "
              + (f"with the 0.6 N payload push at {DEFAULT_PUSH_START_S:g} s" if duration > DEFAULT_PUSH_START_S
                 else f"before its 0.6 N payload push (at {DEFAULT_PUSH_START_S:g} s)")}

    result["condensing"] = condensing_path()
    with tempfile.TemporaryDirectory() as cache:
        log("bench: first build (empty cache) ...")
        result["first_build_s"] = _startup(cache)
        log("bench: cached start ...")
        result["cached_start_s"] = _startup(cache)
    log("bench: Table I flight on the estimator ...")
    result["estimated_flight"] = _estimated_flight(2.0 if quick else 12.0)
    result["controllers"] = {}
    for name in ("es-hpc-mpc", "baseline"):
        log(f"bench: {name} at N = 20 ...")
        result["controllers"][name] = _flight_timing(name, 20, duration)
    log("bench: converged IPOPT solve of the same OCP ...")
    result["converged_ipopt"] = _converged_timing(0.2 if quick else 2.0)  # ~0.2 s a step
    log("bench: QP solvers on the same condensed QPs ...")
    result["qp_solvers"] = _qp_solvers(60 if quick else 200)
    result["horizon_sweep"] = {}
    for N in (10, 20, 40):
        log(f"bench: es-hpc-mpc at N = {N} ...")
        result["horizon_sweep"][str(N)] = _flight_timing("es-hpc-mpc", N, min(duration, 4.0))
    # the committed tuned configurations, horizons included: whether each fits the control period
    result["tuned_configs"] = {}
    for config in CONFIGS:
        if config == "default":
            continue
        for name in ("es-hpc-mpc", "baseline"):
            cfg = mpc_config(name, config)
            log(f"bench: {name}, configuration {config} (N = {cfg.N}, dt = {cfg.dt:.4g} s) ...")
            result["tuned_configs"][f"{config}/{name}"] = {"config": config, "controller": name, "N": cfg.N,
                                                          "dt_s": cfg.dt,
                                                          **_flight_timing(name, cfg.N, min(duration, 4.0), cfg=cfg)}
    if result["condensing"] == "c":
        # the C kernels against the numpy + LAPACK path on the same flight, interleaved (c, numpy, c,
        # numpy): this machine's speed drifts within minutes, so back-to-back blocks would not compare
        result["condensing_ab"] = {}
        for N in (20, 40):
            log(f"bench: es-hpc-mpc at N = {N}, C kernels against numpy + LAPACK ...")
            runs = {"c": [], "numpy": []}
            for path in ("c", "numpy", "c", "numpy"):
                runs[path].append(_flight_timing("es-hpc-mpc", N, min(duration, 3.0), path))
            result["condensing_ab"][str(N)] = {
                path: {"step_median_ms": [r["median_ms"] for r in rs], "condense_median_ms": [r["condense_median_ms"] for r in rs]}
                for path, rs in runs.items()}
        log("bench: portable against -march=native kernel, interleaved ...")
        result["numerics_ab"] = numerics_ab(min(duration, 3.0))
    return result


def format_bench(r: dict) -> str:
    """The result of :func:`run_bench` as a plain-text report."""
    lines = [f"machine: {r['machine']['platform']}, {r['machine']['cpus']} CPUs; budget {r['budget_ms']:.2f} ms (150 Hz); run it on an otherwise idle machine",
             f"flight: {r['flight']}; condensing: {r.get('condensing', '?')}",
             f"first build (empty cache): {r['first_build_s']:.1f} s; cached start: {r['cached_start_s']:.1f} s", "",
             f"{'controller':14s} {'median':>8s} {'p95':>8s} {'p99':>8s} {'max':>8s}   linearize condense  QP   [ms]"]
    for name, s in r["controllers"].items():
        lines.append(f"{name:14s} {s['median_ms']:8.2f} {s['p95_ms']:8.2f} {s['p99_ms']:8.2f} {s['max_ms']:8.2f}   "
                     f"{s['linearize_median_ms']:8.2f} {s['condense_median_ms']:8.2f} {s['qp_median_ms']:5.2f}")
    ci = r["converged_ipopt"]
    lines.append(f"{'IPOPT (conv.)':14s} {ci['median_ms']:8.2f} {ci['p95_ms']:8.2f} {ci['p99_ms']:8.2f} {ci['max_ms']:8.2f}")
    q = r["qp_solvers"]
    lines.append("")
    lines.append(f"QP alone (same condensed QPs): DAQP median {q['daqp_ms']['median_ms']:.2f} ms"
                 + (f", Clarabel median {q['clarabel_ms']['median_ms']:.2f} ms" if q.get("clarabel_ms") else ""))
    ef = r.get("estimated_flight")
    if ef:
        lines += ["", f"Table I flight on the estimator ({ef['duration_s']:.0f} s, es-hpc-mpc, lissajous 2.5 m/s, force push): "
                  f"{ef['wall_s']:.2f} s wall = controller {ef['controller_s']:.2f} + plant {ef['plant_s']:.2f} + sensors "
                  f"{ef['sensors_s']:.2f} + estimator {ef['estimator_s']:.2f} + runner {ef['runner_s']:.2f} + set-up {ef['setup_s']:.2f} s "
                  f"(a process's first flight adds {ef.get('first_flight_extra_s', float('nan')):.2f} s)"]
    lines += ["", "ES-HPC-MPC horizon sweep:"]
    for N, s in r["horizon_sweep"].items():
        lines.append(f"  N = {N:>3s}: median {s['median_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms"
                     f" (condensing {s['condense_median_ms']:.2f} ms)")
    tc = r.get("tuned_configs") or {}
    if tc:
        lines += ["", "The committed tuned configurations (step median / p95 / p99, ms):"]
    for s in tc.values():
        lines.append(f"  {s['config']:12s} {s['controller']:11s} N = {s['N']:>3d}, dt = {s['dt_s']:.4f} s: "
                     f"{s['median_ms']:.2f} / {s['p95_ms']:.2f} / {s['p99_ms']:.2f}")
    ab = r.get("condensing_ab") or {}
    if ab:
        lines += ["", "QP assembly (condensing, rows, factorisation), C kernels against numpy + LAPACK, interleaved runs (step median / assembly median, ms):"]
    for N, s in ab.items():
        def runs(path):
            return ", ".join(f"{a:.2f} / {b:.2f}" for a, b in zip(s[path]["step_median_ms"], s[path]["condense_median_ms"]))
        lines.append(f"  N = {N:>3s}: C kernel {runs('c')}; numpy {runs('numpy')}")
    na = r.get("numerics_ab")
    if na:
        lines += ["", f"Portable numerics against -march=native (condensing kernel), ES-HPC-MPC N = {na['N']}, "
                  "interleaved runs (step median / p99 / condensing median, ms):"]
        for mode in ("portable", "native"):
            m = na[mode]
            lines.append(f"  {mode:8s}: " + ", ".join(f"{a:.2f} / {b:.2f} / {c:.2f}" for a, b, c in
                                                    zip(m["median_ms"], m["p99_ms"], m["condense_median_ms"])))
    return "\n".join(lines)
