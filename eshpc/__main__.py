"""Command line: ``python -m eshpc --help``.

Usage errors exit with code 2 and a one-line message; results are saved with their
parameters and provenance.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import TYPE_CHECKING

from eshpc import QuadrotorSE3Controller, SystemParams, simulate
from eshpc.atomic import check_output_dir, strict_json
from eshpc.sim.initial_states import INITIAL_STATES
from eshpc.sim.provenance import environment_info, lock_differences, read_lock
from eshpc.sim.record import Record, RecordFormatError
from eshpc.state import X
from eshpc.study.bench import format_bench, run_bench
from eshpc.study.experiments import EXPERIMENTS
from eshpc.study.flights import CONTROLLERS, DISTURBANCES, TRAJECTORY_NAMES, fly
from eshpc.study.metrics import flight_summary
from eshpc.study.table1 import (PROTOCOL_CONTROLLERS, PROTOCOL_SEEDS, PROTOCOL_VARIANT, SCENARIOS, TABLE1_PUSH_START_S,
                                TUNED_VARIANTS, VARIANTS, aggregate, load_rows, protocol_trials, run_table1, table1_markdown,
                                trials, write_results)
from eshpc.study.trial_store import TrialStore
from eshpc.study.tuned import CONFIGS, DEFAULT_CONFIG, SPACES
from eshpc.study.tuning import TuningSet, finished_trials, tune
from eshpc.study.twins import twin_gap

if TYPE_CHECKING:
    from typing import NoReturn

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, no traceback
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(convert, ok, what: str):
    """An argparse type: ``convert(text)``, accepted when ``ok(value)``, else one line saying ``what``."""
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return v
    return parse


_positive = _number(float, lambda v: 0 < v < float("inf"), "a positive number")
_nonneg = _number(float, lambda v: 0 <= v < float("inf"), "a number >= 0")
_seed = _number(int, lambda v: v >= 0, "a seed: a whole number >= 0")
_count = _number(int, lambda v: v >= 1, "a whole number >= 1")


def _json(obj, **kw) -> str:
    """Strict JSON (no NaN, no Infinity): what ``--json`` prints."""
    return json.dumps(strict_json(obj), allow_nan=False, default=str, **kw)


class _UsageError(Exception):
    """A value the parser let through but the command cannot use: exit 2, one line."""


def _out_file(path: str | None, suffix: str = ".npz", option: str = "--out") -> str | None:
    """Check an ``--out`` file before any flying: not a folder, its folder creatable and writable."""
    if path is None:
        return None
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise _UsageError(f"{option} {path} is a folder; give a file name ({suffix})")
    try:
        check_output_dir(p.parent if str(p.parent) else ".")
    except ValueError as exc:
        raise _UsageError(f"{option} {path}: {exc}") from None
    return path


def _out_dir(path: str) -> str:
    """Check an ``--out`` folder before any flying: creatable, writable, not an existing file."""
    try:
        check_output_dir(path)
    except ValueError as exc:
        raise _UsageError(f"--out: {exc}") from None
    return path


def _cmd_info(args) -> int:
    out = {"params": SystemParams().to_dict(), "environment": environment_info()}
    print(_json(out, indent=2))
    return 0


def _cmd_check_lock(args) -> int:
    from pathlib import Path

    lock = Path(args.lock)
    if not lock.is_file():
        raise _UsageError(f"{lock}: no such lock file")
    try:
        diff = lock_differences(lock)
    except ValueError as exc:
        raise _UsageError(str(exc)) from None
    if diff:
        print(f"eshpc check-lock: the installed packages differ from {lock}:\n  " + "\n  ".join(diff)
              + f"\nreinstall them: rm -rf .venv && make test (or pip install -c {lock} ...)", file=sys.stderr)
        return 1
    print(f"installed packages match {lock} ({len(read_lock(lock))} pins)")
    return 0


def _cmd_show(args) -> int:
    import numpy as np

    try:
        rec = Record.load(args.file)
    except RecordFormatError as exc:
        print(f"eshpc show: error: {exc}", file=sys.stderr)
        return 2
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    l = float(rec.metadata.get("plant_params", {}).get("l", float("nan")))
    summary = {
        "file": str(args.file), "samples": len(rec), "duration_s": float(rec.t[-1] - rec.t[0]),
        "controller": rec.metadata.get("controller"), "seed": rec.metadata.get("seed"),
        "slack_share": float(np.mean(rec.s == 0)), "impacts": len(rec.impacts()),
        "max_tension_N": float(rec.tension.max()),
        "max_taut_length_error_m": float(np.abs(d[rec.s == 1] - l).max()) if (rec.s == 1).any() else 0.0,
        "controller_failures": rec.metadata.get("controller_failures"), "diverged": rec.metadata.get("diverged"),
    }
    print(_json(summary, indent=2))
    return 0


def _cmd_simulate(args) -> int:
    _out_file(args.out)
    params = SystemParams()
    x0 = INITIAL_STATES[args.initial](params)
    rec = simulate(QuadrotorSE3Controller(params), x0, args.duration, seed=args.seed, progress=not args.json,
                   metadata={"initial_state": args.initial, "command": " ".join(sys.argv)})
    path = rec.save(args.out) if args.out else None
    summary = {"initial_state": args.initial, "duration_s": args.duration, "samples": len(rec),
               "impacts": len(rec.impacts()), "slack_share": float((rec.s == 0).mean()),
               "saved": str(path) if path else None}
    print(_json(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


def _cmd_fly(args) -> int:
    _out_file(args.out)
    kw = dict(speed=args.speed, disturbance=args.disturbance, magnitude=args.magnitude,
              disturbance_duration=args.disturbance_duration, disturbance_start=args.disturbance_start,
              mass_factor=args.mass_factor, duration=args.duration, seed=args.seed, state=args.state)
    kw["config"] = args.config
    rec, ref = fly(args.controller, args.trajectory, progress=not args.json, twin=args.twin, **kw)
    summary = flight_summary(rec, ref)
    if args.sensitivity:  # the next twin: how far the flight's outcome is decided by rounding

        summary.update(twin_gap(rec, fly(args.controller, args.trajectory, progress=False,
                                         twin=rec.metadata["twin"] + 1, **kw)[0]))
    if args.out:
        rec.metadata["summary"] = summary
        summary["saved"] = str(rec.save(args.out))
    if args.json:
        print(_json(summary))
    else:
        for k, v in summary.items():
            print(f"{k:22s} {v}")
    return 0


def _cmd_bench(args) -> int:
    result = run_bench(quick=args.quick, progress=not args.json)
    if args.json:
        print(_json(result, indent=2))
    else:
        print(format_bench(result))
    return 0


def _cluster(address: str | None, timeout: float = 10.0):
    """A context manager giving the executor of the Dask scheduler at ``address`` (None: no
    executor, local processes); a missing dask or an unreachable scheduler is a usage error
    (one line on stderr, exit 2; the connection gives up after ``timeout`` seconds)."""
    import contextlib

    if address is None:
        return contextlib.nullcontext(None)
    try:
        from distributed import Client
    except ImportError:
        raise _UsageError("--scheduler needs dask.distributed: pip install 'eshpc[cluster]'") from None
    try:
        client = Client(address, timeout=timeout)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (a bad address), ...
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _UsageError(f"cannot reach the Dask scheduler at {address}: {reason}") from None

    @contextlib.contextmanager
    def executor():
        try:
            yield client.get_executor()
        finally:
            client.close()

    return executor()


def _cmd_table1(args) -> int:
    from pathlib import Path

    _out_dir(args.out)
    tl = trials(args.trials, controllers=tuple(args.controllers), duration=args.duration, state=args.state,
                seed=args.seed, seeds=args.seeds, variant=args.variant)
    store = TrialStore(Path(args.out) / "trials", "table1")
    start = time.perf_counter()
    try:
        with _cluster(args.scheduler, args.connect_timeout) as executor:
            results = run_table1(tl, jobs=args.jobs, progress=not args.json, store=store, executor=executor)
    except KeyboardInterrupt:
        print(f"eshpc table1: interrupted; {store.saved + store.reused} of {len(tl)} trials are kept in "
              f"{store.directory}; run the same command again to continue", file=sys.stderr)
        return 130
    rows = aggregate(results)
    failures = [r for r in results if r.get("error")]
    config = {"trials": args.trials, "seeds_per_speed": args.seeds, "variant": args.variant,
              "controllers": list(args.controllers), "jobs": None if args.scheduler else args.jobs, "scheduler": args.scheduler,
              "duration_s": args.duration, "state": args.state, "seed": args.seed, "wall_s": time.perf_counter() - start, "reused_trials": store.reused,
              "failed_trials": len(failures)}
    paths = write_results(results, rows, args.out, config)
    reasons: dict[str, int] = {}
    for r in failures:
        reasons[r["error"]] = reasons.get(r["error"], 0) + 1
    if args.json:
        keys = ("scenario", "controller", "trials", "failed", "rmse_mean_m", "rmse_std_m", "rmse_after_ramp_m",
                "violation_rate", "min_h", "reduction_pct", "reduction_ci95", "clf_active_share",
                "cbf_active_share", "slack_share")
        print(_json({"rows": [{k: r.get(k) for k in keys if k in r or not k.startswith("reduction")} for r in rows],
                     "trials": len(results), "failed_trials": len(failures), "failure_reasons": reasons,
                     "reused_trials": store.reused, "saved": paths}))
    else:
        print(table1_markdown(rows))
        print(f"\nsaved: {paths['markdown']}, {paths['table_csv']}, {paths['json']} ({config['wall_s']:.0f} s, "
              f"{store.reused} trials reused)")
    if failures and len(failures) == len(results):
        print(f"eshpc table1: error: every trial failed; first reason: {failures[0]['error']}", file=sys.stderr)
        return 1
    if failures:
        print(f"eshpc table1: warning: {len(failures)} of {len(results)} trials failed "
              f"(see {paths['trials_csv']}, column 'error')", file=sys.stderr)
    return 0


def _cmd_experiment(args) -> int:
    from eshpc.viz.figures import FIGURES  # local: matplotlib and meshcat load only for the commands that draw
    from eshpc.viz.plotting import save_figure  # local: matplotlib and meshcat load only for the commands that draw

    _out_dir(args.out)
    exp = EXPERIMENTS[args.name](state=args.state, seed=args.seed, progress=not args.json, config=args.config)
    out = exp.save(args.out)
    summary = {"experiment": args.name, "saved": str(out), "flights": exp.table()}
    if args.figure:
        summary["figure"] = str(save_figure(FIGURES[args.name](exp), f"experiment_{args.name}", args.out))
    if args.animate:
        from eshpc.viz.animation import animate_record  # local: matplotlib and meshcat load only for the commands that draw

        anim = []
        for key, f in exp.flights.items():
            ref = f.reference.payload_positions(f.record.t)
            anim.append(str(animate_record(f.record, f"{args.out}/{args.name}_{key}.html", reference=ref)))
        summary["animations"] = anim
    if args.json:
        print(_json(summary))
    else:
        from eshpc.viz.notebook import table_markdown  # local: matplotlib and meshcat load only for the commands that draw

        print(table_markdown(summary["flights"]))
        print(f"\nsaved: {out}" + (f", {summary['figure']}" if args.figure else ""))
    return 0


def _cmd_figures(args) -> int:
    _out_dir(args.out)
    _out_dir(args.records)

    rows = None
    if args.table1:
        try:
            rows = load_rows(args.table1)
        except (OSError, ValueError) as exc:
            print(f"eshpc figures: error: {exc}", file=sys.stderr)
            return 2
    elif not args.skip_table1:
        tl = protocol_trials(args.trials, seeds=args.seeds)
        with _cluster(args.scheduler, args.connect_timeout) as executor:
            results = run_table1(tl, jobs=args.jobs, progress=True, store=args.records + "/table1/trials",
                                 executor=executor)
        rows = aggregate(results)
        write_results(results, rows, args.records + "/table1", {"trials": args.trials, "seeds_per_speed": args.seeds,
                                                                "jobs": None if args.scheduler else args.jobs,
                                                                "scheduler": args.scheduler, "command": "figures"})
    names = args.only or None
    from eshpc.viz.figure_files import write_figures  # local: matplotlib and meshcat load only for the commands that draw

    paths = write_figures(args.out, names, state=args.state, table1_rows=rows, records_dir=args.records)
    for p in paths:
        print(f"{p} (+ .svg)")
    return 0


def _cmd_tune(args) -> int:
    from pathlib import Path

    _out_file(args.study, ".db", "--study")
    _out_file(args.out, ".json")
    try:
        tset = TuningSet(scenarios=tuple(args.scenario), duration=args.duration, state=args.state,
                         disturbance_start=args.disturbance_start)
        doc = tune(args.controller, args.budget, study=args.study, seed=args.seed, jobs=args.jobs, tuning_set=tset,
                   out=args.out, progress=not args.json, space=args.space)
    except ValueError as exc:
        raise _UsageError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"eshpc tune: interrupted; {finished_trials(args.study, args.controller)} of {args.budget} trials are "
              f"kept in {Path(args.study)}; run the same command again to continue", file=sys.stderr)
        return 130
    chosen = doc["chosen"]
    summary = {"controller": doc["controller"], "budget": doc["budget"], "finished_trials": doc["finished_trials"],
               "new_trials": doc["new_trials"], "chosen_trial": chosen["trial"], "chosen_values": chosen["values"],
               "chosen_params": chosen["params"], "pareto_trials": len(doc["pareto_front"]),
               "failed_flights": doc["failed_flights"], "saved": doc["saved"]}
    if args.json:
        print(_json(summary))
    else:
        for k, v in summary.items():
            print(f"{k:16s} {v}")
    if doc["failed_flights"]:
        print(f"eshpc tune: warning: {doc['failed_flights']} tuning flights failed in "
              f"{doc['trials_with_failed_flights']} trials (scored as penalties; see the trials' user attributes "
              f"in {args.study})", file=sys.stderr)
    return 0


def _sweep_options(s: argparse.ArgumentParser) -> None:
    """--jobs and --scheduler: where a sweep's Table I flights run."""
    s.add_argument("--jobs", type=_count, default=os.cpu_count() or 1,
                   help="local worker processes for Table I (default: all cores; ignored with --scheduler)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run Table I on the Dask cluster of this scheduler (e.g. tcp://127.0.0.1:8786; needs "
                        "pip install 'eshpc[cluster]' here and eshpc on the workers); --jobs is then ignored")
    s.add_argument("--connect-timeout", type=_positive, default=10.0, metavar="SECONDS",
                   help="with --scheduler: give up reaching the scheduler after this long (default 10 s)")


def _add_inspection(sub) -> None:
    """info, check-lock, show: the installation and saved records, no flying."""
    s = sub.add_parser("info", help="parameters and package versions as JSON")
    s.set_defaults(func=_cmd_info)
    s = sub.add_parser("check-lock", help="check the installed packages against a lock file (constraints.txt)")
    s.add_argument("lock", help="the lock file: one name==version per line")
    s.set_defaults(func=_cmd_check_lock)
    s = sub.add_parser("show", help="summarise a saved flight record (.npz)")
    s.add_argument("file", help="a record written by eshpc (Record.save / --out)")
    s.set_defaults(func=_cmd_show)


def _config_option(s) -> None:
    """--config: which configuration the MPCs fly (eshpc.study.tuned.CONFIGS)."""
    s.add_argument("--config", choices=list(CONFIGS), default=DEFAULT_CONFIG, metavar="CONFIG",
                   help=f"the MPCs' configuration (default {DEFAULT_CONFIG!r}: what their committed equal-budget "
                        "tuning chose, as in Table I; 'default': the hand-set configuration of record; "
                        + "; ".join(f"{', '.join(names)}: {what}" for names, what in (
                            ([c for c in CONFIGS if c.startswith("wide-")], "what the wide-space study of that sampler "
                                                                             "seed chose"),
                            ([c for c in CONFIGS if c.startswith("horizon-")], "the same for the horizon space, where "
                                                                                "both MPCs also tune N and dt"))
                            if names) + ")")


def _add_flights(sub) -> None:
    """simulate and fly: one flight each."""
    s = sub.add_parser("simulate", help="fly one of the first chapter's initial states with the SE(3) controller")
    s.add_argument("--initial", choices=tuple(INITIAL_STATES), default="drop",
                   help="initial state: hover, swing (30 deg) or drop (slack cable; default)")
    s.add_argument("--duration", type=_positive, default=5.0, help="seconds to simulate (default: 5)")
    s.add_argument("--seed", type=_seed, default=0, help="recorded with the result (the flight is deterministic)")
    s.add_argument("--out", help="save the record to this .npz file (an existing file is replaced atomically)")
    s.add_argument("--json", action="store_true", help="print a one-line JSON summary, no progress bar")
    s.set_defaults(func=_cmd_simulate)
    s = sub.add_parser("fly", help="a closed-loop flight: controller, trajectory, disturbance, mismatch",
                       description="Fly a controller on the hybrid plant. force = 0.6 N on the payload along +x "
                                   "from 4.0 s for 0.5 s; moment = 0.04 N m about body x, same window.")
    s.add_argument("--controller", choices=CONTROLLERS, default="es-hpc-mpc")
    s.add_argument("--trajectory", choices=TRAJECTORY_NAMES, default="lissajous")
    s.add_argument("--speed", type=_positive, help="peak speed [m/s] (lissajous 2.4, line 2.0 by default)")
    s.add_argument("--disturbance", choices=DISTURBANCES, default="none")
    s.add_argument("--magnitude", type=_nonneg, help="disturbance magnitude (N or N m)")
    s.add_argument("--disturbance-duration", type=_positive, default=0.5, help="seconds (default 0.5)")
    s.add_argument("--disturbance-start", type=_nonneg, default=4.0, help="seconds (default 4.0)")
    s.add_argument("--mass-factor", type=_positive, default=1.0, help="plant payload mass / model mass (1.5 = +50 %%)")
    s.add_argument("--duration", type=_positive, help="flight length [s] (default: the trajectory's)")
    s.add_argument("--seed", type=_seed, default=0, help="seeds the sensors' noise (the plant is deterministic)")
    s.add_argument("--state", choices=("ideal", "estimated"), default="ideal",
                   help="fly on the true state or on the onboard estimator (IMU+VIO UKF, camera EKF, detector)")
    _config_option(s)
    s.add_argument("--twin", type=_seed, default=None,
                   help="fly rounding twin K: vehicle and payload start 1e-9 m away (default $ESHPC_TWIN, 0: none)")
    s.add_argument("--sensitivity", action="store_true",
                   help="also fly the next twin and report how far the two end apart and when they part")
    s.add_argument("--out", help="save the record (.npz; an existing file is replaced atomically)")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=_cmd_fly)


def _add_table1(sub) -> None:
    """table1: the simulation study of Table I."""
    s = sub.add_parser("table1", help="the simulation study of Table I (parallel, seeded, saved with provenance)",
                       description="Table I's protocol: peak speeds x seeds x the four scenarios, both MPCs in their "
                                   "committed tuned configurations, paired by speed and seed.")
    s.add_argument("--trials", type=_count, default=20,
                   help="Lissajous peak speeds over 1.5-3.5 m/s (default 20, at most 100)")
    s.add_argument("--seeds", type=_count, default=PROTOCOL_SEEDS,
                   help=f"seeds per speed (default {PROTOCOL_SEEDS}, the study's protocol): sensor noise and push size; "
                        "trials are paired by speed and seed across controllers")
    s.add_argument("--variant", choices=list(VARIANTS), default=PROTOCOL_VARIANT, metavar="VARIANT",
                   help=f"the controllers' settings (default {PROTOCOL_VARIANT!r}: each MPC flies the configuration "
                        "its committed equal-budget tuning chose; 'wide-s0', 'wide-s1', ...: what the wide-space study "
                        "of that sampler seed chose; 'horizon-s0', ...: the same for the horizon space; 'default': the hand-set configuration of record; "
                        "the others, eshpc.study.table1.VARIANTS: " + ", ".join(v for v in VARIANTS
                                                                              if v not in TUNED_VARIANTS and v != "default") + ")")
    s.add_argument("--controllers", nargs="+", choices=("es-hpc-mpc", "baseline", "geometric"),
                   default=list(PROTOCOL_CONTROLLERS),
                   help="controllers to fly (default: ES-HPC-MPC and the baseline; 'geometric' adds the "
                        "non-predictive payload controller)")
    _sweep_options(s)
    s.add_argument("--duration", type=_positive, default=12.0, help="seconds per flight (default 12)")
    s.add_argument("--state", choices=("estimated", "ideal"), default="estimated",
                   help="fly on the onboard estimator (default, as on the robot) or on the true state")
    s.add_argument("--seed", type=_seed, default=0, help="seeds the sensors' noise (default 0)")
    s.add_argument("--out", default="results/table1",
                   help="output folder (default results/table1). Each finished trial is saved in OUT/trials as it "
                        "finishes; running the same command again reuses the trials whose configuration and code "
                        "match (Ctrl-C keeps what is done) and recomputes the rest; the tables are replaced, all "
                        "four files or none")
    s.add_argument("--json", action="store_true", help="print the aggregated rows as JSON")
    s.set_defaults(func=_cmd_table1)


def _add_experiments(sub) -> None:
    """experiment and figures: the paper's experiments, their records and figures."""
    s = sub.add_parser("experiment", help="rerun one of the paper's experiments (Section VI) and save its flights",
                       description="Experiments: " + ", ".join(EXPERIMENTS) + ". Flights run on the onboard "
                                   "estimator by default, as on the robot.")
    s.add_argument("name", choices=list(EXPERIMENTS))
    s.add_argument("--state", choices=("estimated", "ideal"), default="estimated")
    _config_option(s)
    s.add_argument("--seed", type=_seed, default=0, help="seeds the sensors' noise")
    s.add_argument("--out", default="results/experiments",
                   help="folder for records, JSON and figure (existing files of this experiment are replaced atomically)")
    s.add_argument("--figure", action="store_true", help="also save the figure (PNG and SVG) in --out")
    s.add_argument("--animate", action="store_true", help="also write a meshcat HTML animation per flight")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=_cmd_experiment)
    s = sub.add_parser("figures", help="rerun the experiments and write every figure of record (PNG and SVG)",
                       description="Writes figures/experiment_<name>.png/.svg and figures/table1.png/.svg. "
                                   "Table I is rerun (the study's protocol: --trials, --seeds, --jobs) unless "
                                   "--table1 gives saved results or --skip-table1 is set.")
    s.add_argument("--out", default="figures", help="output folder (default figures/; figures are replaced atomically)")
    s.add_argument("--only", nargs="+", choices=list(EXPERIMENTS), help="only these experiments")
    s.add_argument("--state", choices=("estimated", "ideal"), default="estimated")
    s.add_argument("--table1", help="plot Table I from a saved table1.json instead of rerunning it")
    s.add_argument("--skip-table1", action="store_true", help="no Table I figure")
    s.add_argument("--trials", type=_count, default=20, help="Table I peak speeds when rerun (default 20)")
    s.add_argument("--seeds", type=_count, default=PROTOCOL_SEEDS,
                   help=f"Table I seeds per speed when rerun (default {PROTOCOL_SEEDS})")
    _sweep_options(s)
    s.add_argument("--records", default="results/figures",
                   help="where the flights behind the figures are saved (Table I's finished trials in "
                        "RECORDS/table1/trials are reused on a rerun with the same code)")
    s.set_defaults(func=_cmd_figures)


def _add_bench(sub) -> None:
    """bench: the solvers' timing."""
    s = sub.add_parser("bench", help="solver timing: median, p95, p99, max per step; N sweep; build and start times")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--quick", action="store_true", help="shorter flights (for smoke tests)")
    s.set_defaults(func=_cmd_bench)


def _add_tune(sub) -> None:
    """tune: the equal-budget tuning of one MPC."""
    s = sub.add_parser("tune", help="equal-budget tuning of one MPC's weights with optuna (resumable, seeded)",
                       description="Tune ES-HPC-MPC or the baseline on a tuning set disjoint from Table I's flights "
                                   "(other peak speeds, other seeds; eshpc.study.tuning): two objectives, the mean "
                                   "payload RMSE and -min h over the flights, minimised by seeded multivariate TPE, "
                                   "one trial after another; the configuration chosen from the Pareto front (lowest "
                                   "RMSE without a violation) is saved as JSON with the whole front. Give both "
                                   "controllers the same --budget, --seed and tuning set.")
    s.add_argument("--controller", choices=("es-hpc-mpc", "baseline"), required=True)
    s.add_argument("--budget", type=_count, default=100,
                   help="finished trials in total, those already in --study included (default 100); a rerun with "
                        "the same budget runs nothing new, a larger one continues")
    s.add_argument("--jobs", type=_count, default=os.cpu_count() or 1,
                   help="worker processes for the flights inside one trial (default: all cores)")
    s.add_argument("--study", default="results/tuning/tuning.db",
                   help="the SQLite file of the optuna study (default results/tuning/tuning.db; one study per "
                        "controller inside); an interrupted study resumes from it")
    s.add_argument("--seed", type=_seed, default=0, help="seeds the sampler (default 0); the flights' seeds are fixed")
    s.add_argument("--space", choices=tuple(SPACES), default="record",
                   help="the search space (eshpc.study.tuning.SPACES): 'record', the one the committed configurations "
                        "were tuned in (default); 'wide', which also tunes ES-HPC-MPC's CLF slack from cheap to "
                        "hard, the nodes of its CLF row, its structure of V and its ES-CLF gains; or 'horizon', the "
                        "wide space with both controllers also tuning the horizon N and the node step dt; give each "
                        "study its own --study file")
    s.add_argument("--scenario", nargs="+", choices=SCENARIOS, default=list(SCENARIOS),
                   help="Table I scenarios of the tuning set (default: all four)")
    s.add_argument("--duration", type=_positive, default=12.0, help="seconds per flight (default 12, as Table I)")
    s.add_argument("--disturbance-start", type=_nonneg, default=TABLE1_PUSH_START_S,
                   help=f"start of the force and moment pushes [s] (default {TABLE1_PUSH_START_S:g}, as Table I)")
    s.add_argument("--state", choices=("estimated", "ideal"), default="estimated",
                   help="fly on the onboard estimator (default, as Table I) or on the true state")
    s.add_argument("--out", help="the result (.json; default tuned-CONTROLLER.json beside --study; replaced atomically)")
    s.add_argument("--json", action="store_true", help="print the summary as JSON, no progress bar")
    s.set_defaults(func=_cmd_tune)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m eshpc`` with its sub-commands."""
    p = _Parser(prog="eshpc", description="ES-HPC-MPC from first principles: model, simulator and tools.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_inspection(sub)
    _add_flights(sub)
    _add_table1(sub)
    _add_experiments(sub)
    _add_bench(sub)
    _add_tune(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the command in ``argv`` (default: the command line); returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except _UsageError as exc:
        print(f"eshpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"eshpc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # a command-line run draws to files only; MPLBACKEND set by the user still wins, and
    # main() called from a notebook leaves the kernel's backend alone
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main())
