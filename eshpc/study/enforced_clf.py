"""ES-HPC-MPC with its CLF row enforced, as the paper intends (issue #32, item 2).

The paper's CLF row (paper eq. (11d)) asks for ``V-dot <= -gamma |z|^2_W`` at every node, with a
slack "to mitigate conflicts between stabilization and safety". The configuration of record
penalises that slack lightly (``MpcConfig().clf_slack`` = (0.01, 1e-4)), so the row is relaxed
whenever the tracking cost prefers it. Here it is flown as a constraint:

* **The rule.** The slack's linear penalty is :data:`ENFORCED_CLF_PENALTY`. An l1 penalty larger
  than the row's Lagrange multiplier is *exact* (the exact-penalty theorem; Fletcher 1987): the slack is
  then zero wherever the hard row is feasible. The rule is checked, not assumed: at node 0 the
  row is feasible exactly when the decay condition's margin at the measured state is <= 0
  (:func:`eshpc.control.lyapunov.decay_margin`, the same linear programme over the same rotor
  box), so :func:`enforcement_report` counts the control steps at which the margin says the row
  could hold but the solver relaxed it (``achievable_relaxed_share``; zero for an exact penalty
  and a converged solve).
* **Where.** With the row at node 0 only (``clf_nodes=1``: the row the applied input answers to)
  and at every node (the paper's).
* **How it is solved.** With the RTI (one SQP step per period, as in the paper) and with IPOPT to
  convergence (:class:`eshpc.control.mpc.ipopt.IpoptSolver`), which separates the formulation from
  the solver.

* **Which V.** The paper's (:data:`eshpc.control.clf_variants.CLF_VARIANTS` ``"paper"``) and the
  other structures of V that the *Stability* page maps (``variant``): the attitude measured against
  the one the geometric force law commands, the decay with the thrust-tilt cross terms, and both.
  Each is flown as the MPC's cost and row (:attr:`eshpc.control.mpc.MpcConfig.clf_variant`); a
  coupled decay gets the gains of :func:`eshpc.control.clf_variants.coupled_gains` (the least
  attitude bandwidth that makes its W_c positive definite), the others the gains of record.

Each flight reports the share of control steps with zero slack, the share at which the row is
feasible at all, and V against the envelope the row guarantees while its slack is zero
(:func:`eshpc.control.lyapunov.guaranteed_rate`). The scenarios (:data:`SCENARIOS`) are the hover
push, Table I's four scenarios at three speeds (:func:`eshpc.study.table1.protocol.trials`, on the
estimator) and the two robot experiments with pushes (Section VI-B, VI-C1), all flown from the
configuration of record with only the CLF settings changed.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from dataclasses import replace
from typing import TYPE_CHECKING, Iterable

import numpy as np

from eshpc.control.clf_variants import CLF_VARIANTS, coupled_gains, variant_guaranteed_rate
from eshpc.control.mpc import MpcConfig
from eshpc.control.mpc.rti import ACTIVE_SLACK_TOL
from eshpc.paper import printed_number
from eshpc.params import SystemParams
from eshpc.reference.trajectories import Hover, Lissajous, StraightLine
from eshpc.runmode import fast_or_full
from eshpc.sim.disturbances import StepForce
from eshpc.study.decay_maps import margins_at
from eshpc.study.experiments import late_swing_deg
from eshpc.study.flights import fly
from eshpc.study.metrics import classify, flight_summary
from eshpc.study.parallel import map_flights
from eshpc.study.scenarios import scenario_fly_kwargs
from eshpc.study.table1.protocol import trials
from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from eshpc.reference.flatness import FlatReference
    from eshpc.sim.record import Record
    from eshpc.study.trial_store import TrialStore

__all__ = ["ENFORCED_CLF_PENALTY", "V_FLOOR", "PENALTIES", "NODES", "SOLVERS", "SCENARIOS", "VARIANTS", "enforced_config",
           "flight_spec",
           "fly_spec", "zero_slack_runs", "enforcement_report", "enforced_flight", "enforced_clf_study", "SCENARIO_GROUPS",
           "summary_rows", "HOLDS_SHARE", "EXACT_RELAXED_SHARE", "DEAD_SWING_DEG", "stability_verdicts"]

#: the enforced CLF slack's linear penalty: five decades above the configuration of record's 0.01
#: and four above the top of the tuning's search space; exactness is checked per flight
#: (:func:`enforcement_report`), not assumed
ENFORCED_CLF_PENALTY = 1e3
#: V [J] below which a zero-slack run is not checked against its envelope (a ratio of rounding errors)
V_FLOOR = 1e-6
#: the CLF slack penalties (linear, quadratic) compared, by name
PENALTIES = {"of record": MpcConfig().clf_slack, "enforced": (ENFORCED_CLF_PENALTY, MpcConfig().clf_slack[1])}
#: where the CLF row is imposed: ``MpcConfig.clf_nodes`` by name
NODES = {"node 0": 1, "every node": None}
#: the two ways of solving the OCP at each control step
SOLVERS = ("rti", "ipopt")
#: the scenarios, by name: hover push (true state), Table I's (estimator) and the robot experiments (estimator)
SCENARIOS = ("hover push", "Table I ideal", "Table I mass", "Table I force", "Table I moment",
             "Lissajous push", "line with pushes")
#: Table I's speeds flown here [m/s] (its grid's first, middle and last)
TABLE1_SPEEDS = (1.5, 2.5, 3.5)
#: the structures of V flown, by name (:data:`eshpc.control.clf_variants.CLF_VARIANTS`): the paper's first
VARIANTS = tuple(CLF_VARIANTS)


def enforced_config(penalty: str, nodes: str, base: MpcConfig = MpcConfig(), variant: str = "paper",
                    params: SystemParams = SystemParams()) -> MpcConfig:
    """``base`` with the CLF slack penalty ``PENALTIES[penalty]``, the row at ``NODES[nodes]`` and the
    structure of V ``CLF_VARIANTS[variant]``; a coupled decay with the gains of
    :func:`~eshpc.control.clf_variants.coupled_gains` (``base``'s own gains make its W_c indefinite)."""
    if penalty not in PENALTIES:
        raise ValueError(f"unknown penalty {penalty!r}; valid: {', '.join(PENALTIES)}")
    if nodes not in NODES:
        raise ValueError(f"unknown nodes {nodes!r}; valid: {', '.join(NODES)}")
    if variant not in CLF_VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid: {', '.join(CLF_VARIANTS)}")
    v = CLF_VARIANTS[variant]
    gains = coupled_gains(params, v.thrust_bound)[0] if v.decay == "coupled" else base.gains
    return replace(base, clf_slack=PENALTIES[penalty], clf_nodes=NODES[nodes], clf_variant=v, gains=gains)


def flight_spec(scenario: str, penalty: str, nodes: str, solver: str = "rti", *, speed: float | None = None,
                twin: int = 0, duration: float | None = None, variant: str = "paper") -> dict:
    """The JSON description of one flight of the study (what :func:`fly_spec` flies and the store
    keys by). ``speed`` is for the Table I scenarios (one of :data:`TABLE1_SPEEDS`); ``duration``
    [s] shortens or lengthens the scenario's flight (default: the scenario's own); ``variant``: the
    structure of V (:data:`VARIANTS`)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; valid: {', '.join(SOLVERS)}")
    enforced_config(penalty, nodes, variant=variant)  # checks the three names
    if scenario.startswith("Table I") and speed not in TABLE1_SPEEDS:
        raise ValueError(f"a Table I scenario needs speed in {TABLE1_SPEEDS}, got {speed!r}")
    if duration is not None and not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    spec = {"scenario": scenario, "penalty": penalty, "nodes": nodes, "solver": solver,
            "speed": speed if scenario.startswith("Table I") else None, "twin": int(twin),
            "duration": _duration(scenario) if duration is None else float(duration)}
    if variant != "paper":  # the paper's V keeps the specs (and stored flights) it had before variants were flown
        spec["variant"] = variant
    return spec


def _duration(scenario: str) -> float:
    if scenario == "hover push":
        return fast_or_full(6.0, 10.0)
    if scenario == "Lissajous push":
        return fast_or_full(7.0, 12.0)
    if scenario == "line with pushes":
        return 7.0
    return fast_or_full(8.0, 12.0)  # Table I: its 12 s flight; FAST keeps 2 s after the push


def _fly_arguments(spec: dict) -> tuple:
    """(trajectory, fly keyword arguments, push window) of a spec, each scenario defined as its study
    defines it: the hover push of :func:`eshpc.study.experiments.hover_push`, Table I's trials
    (:func:`eshpc.study.scenarios.scenario_fly_kwargs`), the experiments of Section VI-B and VI-C1."""
    sc, T = spec["scenario"], spec["duration"]
    if sc == "hover push":
        return Hover(position=(0.0, 0.0, 1.0), duration=T), \
            {"disturbance": [StepForce(0.6, (1.0, 0.0, 0.0), start=1.0, duration=0.5)], "state": "ideal"}, (1.0, 1.5)
    if sc.startswith("Table I"):
        name = sc.split()[-1]
        speeds = np.asarray(TABLE1_SPEEDS)
        trial = next(t for t in trials(len(speeds), controllers=("es-hpc-mpc",), scenarios=(name,), duration=T,
                                        speeds=speeds, disturbance_start=fast_or_full(3.0, 6.0))
                     if t.speed == spec["speed"])
        kw = {**scenario_fly_kwargs(trial), "seed": trial.seed, "speed": trial.speed}
        window = (trial.disturbance_start, trial.disturbance_start + 0.5) if name in ("force", "moment") else (T, T)
        return "lissajous", kw, window
    if sc == "Lissajous push":
        start = fast_or_full(3.0, 6.0)
        return Lissajous(peak_speed=2.4, duration=T), \
            {"disturbance": [StepForce(0.6, (1.0, 0.0, 0.0), start=start, duration=0.5)], "state": "estimated"}, \
            (start, start + 0.5)
    pushes = [StepForce(1.6, (0.0, 0.0, 1.0), start=t0, duration=0.15) for t0 in (2.0, 4.0)]
    return StraightLine(max_speed=2.0, length=6.4, duration=T), {"disturbance": pushes, "state": "estimated"}, \
        (2.0, 4.15)


def enforced_flight(spec: dict, params: SystemParams = SystemParams()) -> tuple[Record, FlatReference, MpcConfig, tuple]:
    """Fly one spec: (record, reference, the MPC's configuration, the push window (start, end) [s])."""
    cfg = enforced_config(spec["penalty"], spec["nodes"], variant=spec.get("variant", "paper"), params=params)
    traj, kw, window = _fly_arguments(spec)
    rec, ref = fly("es-hpc-mpc", traj, duration=spec["duration"], params=params, twin=spec["twin"],
                   controller_options={"cfg": cfg, "verbose": False, "solver": spec["solver"]}, **kw)
    return rec, ref, cfg, window


def zero_slack_runs(zero: np.ndarray, V: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` step indices of every run of at least 2 consecutive steps with ``zero``
    true whose first V is above :data:`V_FLOOR`: the runs :func:`enforcement_report` checks
    against the guaranteed envelope."""
    runs, i, n = [], 0, len(zero)
    while i < n:
        j = i
        while zero[i] and j + 1 < n and zero[j + 1]:
            j += 1
        if j > i and V[i] > V_FLOOR:
            runs.append((i, j))
        i = j + 1
    return runs


def enforcement_report(record: Record, reference: FlatReference, cfg: MpcConfig,
                       params: SystemParams = SystemParams()) -> dict:
    """What the CLF row did in one flight, per control step:

    * ``zero_slack_share``: the row at node 0 held with zero slack (slack <= ACTIVE_SLACK_TOL);
    * ``achievable_share``: the decay condition could hold at the step's measured state (margin
      <= 0 over the rotor box): the hard row at node 0 was feasible (for ``cfg``'s structure of V,
      :attr:`~eshpc.control.mpc.MpcConfig.clf_variant`);
    * ``achievable_relaxed_share``: it could hold, yet the slack was not zero; 0 for an exact
      penalty solved to convergence;
    * ``envelope_ratio_max``: over every run of at least 2 consecutive zero-slack steps whose
      first V is above :data:`V_FLOOR`, the largest ``V_k / (V_i exp(-rate (t_k - t_i)))``, V at the
      state the controller was given at step k, i the run's first step, rate
      :func:`~eshpc.control.clf_variants.variant_guaranteed_rate` (taut); <= 1 where the certificate holds
      (the row is imposed at the steps and the input held between them, and V jumps at impacts);
      ``envelope_runs`` such runs, ``envelope_broken_runs`` those with a ratio above 1.001.
    """
    c = record.controller
    tc = np.asarray(c["t"], float)
    k = np.clip(np.searchsorted(record.t, tc), 0, len(record) - 1)
    x0 = np.asarray(c["x_hat"], float) if "x_hat" in c else record.x[k]
    s0 = np.asarray(c["mode"], float) if "mode" in c else np.asarray(record.s, float)[k]
    if "mode" in c:  # a step whose solve failed recorded its mode too; NaN only if none did
        s0 = np.where(np.isfinite(s0), s0, np.asarray(record.s, float)[k])
    variant = None if cfg.clf_variant == CLF_VARIANTS["paper"] else cfg.clf_variant
    m = margins_at(x0, reference, tc, s0, gains=cfg.gains, gamma=cfg.decay_gamma, eps=cfg.eps_norm, params=params,
                   limits=cfg.limits, variant=variant)
    slack = np.asarray(c["slack_clf0"], float)
    ok = np.isfinite(slack)
    zero = ok & (slack <= ACTIVE_SLACK_TOL)
    ach = m.achievable
    rate = variant_guaranteed_rate(cfg.clf_variant, cfg.gains, params, cfg.decay_gamma, 1)
    ratios = []
    for i, j in (zero_slack_runs(zero, m.V) if math.isfinite(rate) else ()):  # no certified rate: no envelope
        env = m.V[i] * np.exp(-rate * (tc[i:j + 1] - tc[i]))
        ratios.append(float(np.max(m.V[i:j + 1] / env)))
    return {"steps": int(len(tc)), "zero_slack_share": float(zero.mean()), "achievable_share": float(ach.mean()),
            "achievable_relaxed_share": float(np.mean(ach & ok & ~zero)),
            "max_slack": float(np.nanmax(slack)) if ok.any() else math.nan,
            "envelope_ratio_max": max(ratios) if ratios else math.nan, "envelope_runs": len(ratios),
            "envelope_broken_runs": int(sum(r > 1.001 for r in ratios)), "guaranteed_rate": rate}


def fly_spec(spec: dict) -> dict:
    """One flight of :func:`enforced_clf_study` as a JSON dict: the spec, its summary
    (:func:`eshpc.study.metrics.flight_summary`, with its outcome), the enforcement report and, for the
    hover push, the late swing [deg]. A flight that raises is a result (``error``), not a crash
    (module level: it runs in worker processes)."""
    try:
        rec, ref, cfg, window = enforced_flight(spec)
        summ = flight_summary(rec, ref)
        out = {**spec, **{k: summ[k] for k in ("payload_rmse_m", "final_error_m", "min_h", "violation", "fallbacks",
                                                "median_step_ms", "diverged", "ground_contact", "min_quad_height_m")},
               **enforcement_report(rec, ref, cfg)}
        out["outcome"] = classify(summ)
        out["late_swing_deg"] = late_swing_deg(rec) if spec["scenario"] == "hover push" else math.nan
        return out
    except Exception as exc:  # noqa: BLE001 - a flight that fails is a result of the study
        return {**spec, "error": f"{type(exc).__name__}: {exc}", "outcome": classify({"error": True})}


def enforced_clf_study(scenarios: Iterable[str] = SCENARIOS, *, penalties: Iterable[str] = tuple(PENALTIES),
                       nodes: Iterable[str] = tuple(NODES), solvers: Iterable[str] = ("rti",),
                       twins: Iterable[int] = (0,), duration: float | None = None,
                       speeds: Iterable[float] = TABLE1_SPEEDS, variants: Iterable[str] = ("paper",), jobs: int = 1,
                       store: TrialStore | None = None, progress: bool = False) -> list[dict]:
    """Every combination of scenario (Table I's at each of ``speeds``, some of :data:`TABLE1_SPEEDS`), structure
    of V (``variants``, of :data:`VARIANTS`), penalty, nodes, solver and rounding twin, flown ``jobs`` at a
    time (each finished flight kept in ``store`` and reused), for ``duration`` s (default: each
    scenario's own). Returns :func:`fly_spec`'s dicts in that order."""
    specs = [flight_spec(sc, p, n, sv, speed=v, twin=k, duration=duration, variant=var)
             for sc in scenarios for v in (tuple(speeds) if sc.startswith("Table I") else (None,))
             for var in variants for p in penalties for n in nodes for sv in solvers for k in twins]
    return map_flights(fly_spec, specs, jobs=check_jobs(jobs), store=store, progress=progress,
                       desc="enforced CLF")


#: how :func:`summary_rows` groups the scenarios
SCENARIO_GROUPS = {"hover push": "hover push (true state)", "Table I ideal": "Table I (estimator)",
                   "Table I mass": "Table I (estimator)", "Table I force": "Table I (estimator)",
                   "Table I moment": "Table I (estimator)", "Lissajous push": "robot experiments (estimator)",
                   "line with pushes": "robot experiments (estimator)"}


def _median(v) -> float:
    v = np.asarray([x for x in v if x is not None and np.isfinite(x)], float)
    return float(np.median(v)) if v.size else math.nan


def summary_rows(results: Iterable[dict]) -> list[dict]:
    """One row per (scenario group, structure of V, penalty, nodes, solver) of :func:`fly_spec` results (the
    column ``V``, the structure's name in :data:`VARIANTS`, only when the results hold more than one): the number
    of flights, the median shares of zero-slack, achievable and achievable-but-relaxed steps, the
    median payload RMSE [m], the share of zero-slack runs whose V outgrew its envelope, and the
    outcomes (:data:`eshpc.study.metrics.OUTCOMES`) counted."""
    results = list(results)
    several = len({r.get("variant", "paper") for r in results}) > 1
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in results:
        groups[(SCENARIO_GROUPS[r["scenario"]], r.get("variant", "paper"), r["penalty"], r["nodes"], r["solver"])].append(r)
    rows = []
    for (group, variant, penalty, nodes, solver), rs in groups.items():
        ok = [r for r in rs if "error" not in r]
        runs = sum(r["envelope_runs"] for r in ok)
        broken = sum(r["envelope_broken_runs"] for r in ok)
        rows.append({"scenarios": group, **({"V": variant} if several else {}), "CLF slack": penalty, "row at": nodes, "solver": solver, "flights": len(rs),
                     "zero slack": _median(r["zero_slack_share"] for r in ok),
                     "row feasible": _median(r["achievable_share"] for r in ok),
                     "feasible yet relaxed": _median(r["achievable_relaxed_share"] for r in ok),
                     "payload RMSE [m]": _median(r["payload_rmse_m"] for r in ok),
                     "V above envelope": broken / runs if runs else math.nan,
                     "outcomes": dict(Counter(r["outcome"] for r in rs))})
    return rows


#: the verdict rules' thresholds: a row "holds" at a share of steps of at least HOLDS_SHARE; an exact
#: penalty relaxes it at no more than EXACT_RELAXED_SHARE of the steps where it can hold; a swing has
#: died out when its late swing is below DEAD_SWING_DEG [deg]
HOLDS_SHARE, EXACT_RELAXED_SHARE, DEAD_SWING_DEG = 0.99, 0.05, 5.0


def stability_verdicts(rti: Iterable[dict], ipopt: Iterable[dict], swing: Iterable[dict]) -> list[dict]:
    """The verdicts on the paper's two stability claims, by the rules in each row's *rule*, from
    :func:`enforced_clf_study`'s RTI and IPOPT results and :func:`eshpc.study.swing.swing_study`'s.

    1. Section VI-A: "we enforce the derivative of the CLF to satisfy the inequality" (paper (29)).
    2. Section VI-B: "our approach guarantees [...] exponential stability, even during slack-to-taut
       transitions"."""
    # the claims are the paper's, about its V: flights of other structures of V do not enter
    rti = [r for r in rti if "error" not in r and r.get("variant", "paper") == "paper"]
    ipopt = [r for r in ipopt if "error" not in r and r.get("variant", "paper") == "paper"]
    swing = [r for r in swing if "error" not in r]
    if not rti or not swing:
        raise ValueError("stability_verdicts needs finished RTI flights and swing flights")
    record = [r for r in rti if r["penalty"] == "of record"]
    enforced = [r for r in rti + ipopt if r["penalty"] == "enforced"]
    rec_holds = min(r["zero_slack_share"] for r in record)
    enf_relaxed = max(r["achievable_relaxed_share"] for r in enforced)
    enf_feasible = min(r["achievable_share"] for r in enforced)
    if rec_holds >= HOLDS_SHARE:
        v1 = "reproduced"
    elif enf_relaxed <= EXACT_RELAXED_SHARE:
        v1 = "partly"
    else:
        v1 = "not reproduced"
    runs = sum(r["envelope_runs"] for r in enforced)
    broken = sum(r["envelope_broken_runs"] for r in enforced)
    late = [r["late_swing_deg"] for r in swing if r["ablation"] == "ES-HPC-MPC of record"]
    dies = bool(late) and max(late) < DEAD_SWING_DEG
    envelope_ok = runs > 0 and broken == 0
    v2 = "reproduced" if (dies and envelope_ok) else ("partly" if (dies or envelope_ok) else "not reproduced")
    return [
        {"claim": f"the MPC enforces the CLF decay condition (Sec. VI-A, paper ({printed_number('lyapunov_inequality_dot')}))",
         "rule": f"reproduced: the CLF row as the configuration of record flies it (slack-relaxed, penalty "
                 f"{PENALTIES['of record'][0]:g}) holds with zero slack at {HOLDS_SHARE:.0%} of the steps of every "
                 f"flight; partly: enforced (slack penalty {ENFORCED_CLF_PENALTY:g}), it is relaxed at no more than "
                 f"{EXACT_RELAXED_SHARE:.0%} of the steps where it is feasible",
         "this reproduction": f"of record: zero slack at {rec_holds:.0%} of the steps in the worst flight; enforced: "
                              f"relaxed at up to {enf_relaxed:.1%} of the steps where it is feasible, which are as few "
                              f"as {enf_feasible:.0%} of a flight's steps",
         "verdict": v1},
        {"claim": "exponential stability, even during slack-to-taut transitions (Sec. VI-B)",
         "rule": f"reproduced: the swing dies out after the hover push (late swing below {DEAD_SWING_DEG:g} deg in every "
                 "twin) and V stays under its guaranteed envelope in every zero-slack run (a stretch of a flight over "
                 "which the CLF slack stays zero) of the enforced flights; "
                 "partly: one of the two",
         "this reproduction": f"late swing {min(late):.0f} to {max(late):.0f} deg over {len(late)} twins; V above its "
                              f"envelope in {broken} of {runs} zero-slack runs",
         "verdict": v2},
    ]
