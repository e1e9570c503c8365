"""Equal-budget tuning of ES-HPC-MPC and of the HPA-MPC baseline with optuna (issue #15).

The paper tunes neither controller in public; comparing a hand-set ES-HPC-MPC with a hand-set
baseline measures the hands as much as the methods. Here both controllers get the same thing:

* the same **budget**: a number of finished optuna trials (one trial = one configuration flown
  over the whole tuning set);
* the same **tuning set** (:class:`TuningSet`): Table I's Lissajous flights and scenarios at
  peak speeds and sensor seeds that Table I never flies (:data:`TUNING_SPEEDS`,
  :data:`TUNING_SEEDS`; disjoint from :func:`eshpc.study.table1.protocol.trials`, tested), so a tuned
  configuration is judged on Table I's own grid afterwards, not on the flights it was tuned on;
* a stated **search space** each (:data:`SEARCH_SPACES`): every range is log-uniform over one
  decade either side of the configuration of record (x0.1 to x10), except ``clf_cost_scale``
  (x0.1 to x1000: the ES-CLF cost weighs the payload ~200 times less than the baseline's), ``decay_gamma``,
  which may only weaken the decay (0.1 to 1), and the CBF rate ``cbf_alpha`` (x0.5 to x10:
  much below its default the barrier rejects Table I's references themselves, see
  :data:`eshpc.control.perception.ADMISSIBLE_ALPHA`). The first trial of every study is the
  configuration of record itself (enqueued), so the tuner starts from Table I's settings.
  ES-HPC-MPC has 9 parameters, the baseline 10 (its eight cost weights and the same two input
  weights): each controller's own knobs, not the same number of them;
* the same **two objectives**, both minimised:

  1. ``payload_rmse_m``: the payload RMSE [m] averaged over the tuning set's flights;
  2. ``neg_min_h_m2``: the violation measure, ``-min h`` [m^2], the least barrier value
     over all the tuning set's flights, negated. It is chosen over the violation share
     because it is continuous (the share of n flights takes only n + 1 values and says
     nothing about how close a flight came, or how deep it went), its sign is exactly Table
     I's test (> 0 iff some flight had h(x) < 0, i.e. counts as a violation) and, being a
     worst case, it matches Table I's per-trial rule (one excursion makes a violation). The
     chosen configuration depends on its sign in each scenario only (:data:`SELECTION_RULE`);
     otherwise it measures the margin kept, the trade-off the Pareto front shows.

* the same **selection rule** (:data:`SELECTION_RULE`): in view wherever some trial keeps it,
  then the lowest payload RMSE.

Three search spaces (:data:`SPACES`). ``"record"`` (:data:`SEARCH_SPACES`) is the one the committed
configurations were tuned in. ``"wide"`` (:data:`WIDE_SEARCH_SPACES`, issue #32 item 4) reaches ES-HPC-MPC's
own ingredients, which ``"record"`` holds fixed: the CLF slack from cheap to effectively hard
(its linear penalty 1e-3 to 1e4, past :data:`eshpc.study.enforced_clf.ENFORCED_CLF_PENALTY`),
the nodes carrying the CLF row (``clf_nodes``), the structure of V
(:data:`eshpc.control.clf_variants.CLF_VARIANTS`, a categorical parameter) and the ES-CLF gains
inside their positive-definite region: three loop bandwidths, one damping ratio and the cross-gain
fraction of :func:`eshpc.control.lyapunov.clf_gains_for`, which places every cross gain at that
fraction of the largest value keeping the V bounds and W positive definite (:func:`wide_gains`
states the rule for a coupled decay). The baseline's space is the same in both (its own knobs).
``"horizon"`` (:data:`HORIZON_SEARCH_SPACES`, issue #32 item 6) is the wide space with the horizon N
and the node step dt tuned too, by both controllers from the same choices
(:data:`~eshpc.study.tuned.HORIZON_NODES`, :data:`~eshpc.study.tuned.NODE_PERIODS`: whole control
periods per node); for the baseline, its own space plus the same two.
:func:`best_so_far` gives the chosen configuration as a function of the budget, and
:func:`flattened` the stated rule for "the budget was enough".

A flight that raises, diverges or returns non-finite numbers does not stop the study: it
scores :data:`RMSE_PENALTY_M` and :data:`H_PENALTY_M2` and is counted in the trial's user
attributes (``failed_flights``, ``failure_reasons``).

The study lives in optuna's embedded SQLite storage (``sqlite:///PATH``); it is reopened
(``load_if_exists``) by a rerun, which counts the finished trials toward the budget (a rerun
with the same budget runs nothing new, a larger one continues). Trials run one after another
and the sampler (multivariate TPE) is re-seeded before each from (seed, number of finished
trials): with the flights deterministic, a trial's proposal depends only on the seed and the
trials before it, so a fresh study with the same seed, and a study interrupted and resumed,
propose the same configurations (optuna's own parallel trials would not). ``jobs`` instead
flies the tuning set's flights of one trial in parallel (:func:`eshpc.study.parallel.map_flights`).

No trial compiles a library of its own. The tuned numbers are not in any C code: they are an
input of the compiled stage or numbers of the QP, and every configuration with the same
:func:`eshpc.control.mpc.ocp.stage_key` (vehicle, kind, smoothing eps, barrier shape, which no
search space varies) shares one library (:func:`eshpc.control.mpc.ocp.parametric_stage_function`),
built once, in seconds, into :func:`eshpc.model.codegen.cache_dir`, or found there from an earlier
run. :func:`eshpc.study.flights.compile_controllers` before each trial's flights only makes sure
that library is built and loaded before the workers need it.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eshpc.atomic import check_output_dir, strict_json, write_text
from eshpc.control.clf_variants import CLF_VARIANTS
from eshpc.control.mpc import MpcConfig
from eshpc.sim.disturbances import PAPER_PUSH_DURATION_S
from eshpc.sim.provenance import environment_info, package_versions
from eshpc.study.flights import DISTURBANCE_ARGS, compile_controllers
from eshpc.study.metrics import flight_summary
from eshpc.study.sweep import FlightPlan, Sweep, run_sweep
# the search spaces and saved results live in eshpc.study.tuned (they fly nothing); imported here for
# this module's use and for callers that import them from the tuning
from eshpc.study.tuned import (CONTROLLERS, FORMAT, HORIZON_SEARCH_SPACES, OBJECTIVES, SEARCH_SPACES, SELECTION_RULE, SPACES,
                               WIDE_SEARCH_SPACES, WIDE_STUDY_SEEDS, Choice, Param, config_from_params,
                               attainable_scenarios, default_params, left_view, load_tuned_config, load_tuning,
                               search_space, select, select_previous, trial_entries, tunable_controller, wide_gains)
from eshpc.study.scenarios import BRANCHING_SCENARIOS, SCENARIOS, TABLE1_PUSH_START_S, Trial, scenario_fly_kwargs
from eshpc.validate import finite_number, state_kind
from eshpc.validate import jobs as check_jobs
from eshpc.validate import seed as check_seed
from eshpc.validate import whole_number

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

    import optuna

__all__ = ["TUNING_SPEEDS", "TUNING_SEEDS", "RMSE_PENALTY_M", "H_PENALTY_M2", "best_so_far", "flattened",
           "FLATTENING_RULE", "study_row", "TuningSet", "TuningFlight", "TuningSweep", "TUNING", "tune",
           "finished_trials", "pareto_front", "trial_rows", "choose", "tuning_document", "pareto_points",
           "scenario_pareto_points", "front_relation", "same_conditions", "reduction_band"]

# Table I flies np.linspace(1.5, 3.5, n) m/s. The tuning speeds are midpoints between Table I's
# 20 speeds (spacing 2/19 m/s), the first, the last and two evenly between: 1.553, 2.184,
# 2.816, 3.447 m/s, each 1/19 m/s (5.3 cm/s) from the nearest Table I speed.
_TABLE1_STEP = 2.0 / 19
#: peak speeds [m/s] of the tuning set: midpoints 0, 6, 12 and 18 between Table I's 20 speeds
TUNING_SPEEDS = tuple(float(1.5 + (i + 0.5) * _TABLE1_STEP) for i in (0, 6, 12, 18))
#: sensor (and push) seeds of the tuning set. Table I seeds trial (speed i, seed j) of ``--seed s``
#: with ``1000 s + 100 j + i`` (i < 100, j < 1000), at most ``1000 s + 99 999``; these lie above
#: that for every ``--seed`` below 999 900, so no Table I grid flies them
TUNING_SEEDS = tuple(1_000_000_000 + i for i in range(len(TUNING_SPEEDS)))

#: payload RMSE [m] scored by a flight that raised, diverged or gave non-finite numbers
RMSE_PENALTY_M = 1.0
#: -min h [m^2] scored by such a flight: as if the payload were 1 m off the camera axis
#: (h is r_max^2 at the centre of the view, about 0.055 m^2 for the default barrier)
H_PENALTY_M2 = 1.0

# -- the tuning set ---------------------------------------------------------------------------

@dataclass(frozen=True)
class TuningFlight:
    """One flight of the tuning set with the configuration under trial (picklable, for the workers)."""

    controller: str
    scenario: str
    speed: float
    seed: int
    duration: float
    state: str
    disturbance_start: float
    cfg: MpcConfig = field(default_factory=MpcConfig)
    index: int = 0  # of the speed in the tuning set

    def table1_trial(self) -> Trial:
        """The same flight as a Table I trial (for Table I's own conventions, e.g. the push size)."""
        return Trial(scenario=self.scenario, controller=self.controller, speed=self.speed, index=self.index,
                     seed=self.seed, duration=self.duration, state=self.state,
                     disturbance_start=self.disturbance_start)


@dataclass(frozen=True)
class TuningSet:
    """The flights every trial flies: each scenario at each (speed, seed) pair, as Table I flies
    them (:func:`eshpc.study.table1.protocol.run_trial`: ``mass`` is the payload mass x1.5, ``force`` a
    0.5 s push on the payload of a size drawn from the seed (:func:`eshpc.study.scenarios.push_magnitude`),
    ``moment`` the paper's 0.5 s moment, both from ``disturbance_start``), Lissajous of ``duration``
    seconds on the ``state`` (the onboard estimator by default, as Table I)."""

    speeds: tuple = TUNING_SPEEDS
    seeds: tuple = TUNING_SEEDS
    scenarios: tuple = SCENARIOS
    duration: float = 12.0
    state: str = "estimated"
    disturbance_start: float = TABLE1_PUSH_START_S

    def __post_init__(self) -> None:
        speeds = tuple(finite_number("tuning speed", v, positive=True) for v in self.speeds)
        seeds = tuple(check_seed(s, "tuning seed") for s in self.seeds)
        if not speeds or len(seeds) != len(speeds):
            raise ValueError(f"a tuning set needs one seed per speed (at least one), got {len(speeds)} speeds "
                             f"and {len(seeds)} seeds")
        scen = tuple(self.scenarios)
        if not scen or any(s not in SCENARIOS for s in scen) or len(set(scen)) != len(scen):
            raise ValueError(f"scenarios must be distinct names out of {', '.join(SCENARIOS)}, got {list(scen)!r}")
        duration = finite_number("duration", self.duration, positive=True)
        start = finite_number("disturbance_start", self.disturbance_start, nonneg=True)
        state_kind(self.state)
        pushed = [s for s in scen if s in ("force", "moment")]
        if pushed and start + PAPER_PUSH_DURATION_S > duration:
            raise ValueError(f"the {pushed[0]} push from {start:g} s to {start + PAPER_PUSH_DURATION_S:g} s does not "
                             f"fit in a {duration:g} s flight; fly longer or start the push earlier")
        for name, v in (("speeds", speeds), ("seeds", seeds), ("scenarios", scen), ("duration", duration),
                        ("disturbance_start", start)):
            object.__setattr__(self, name, v)

    def flights(self, controller: str, cfg: MpcConfig) -> list[TuningFlight]:
        """Every flight of the set for ``controller`` with ``cfg``: scenario-major, then speed."""
        return [TuningFlight(controller, sc, v, s, self.duration, self.state, self.disturbance_start, cfg, i)
                for sc in self.scenarios for i, (v, s) in enumerate(zip(self.speeds, self.seeds))]

    def to_dict(self) -> dict:
        """The set as a JSON-serialisable dict."""
        return {"speeds": list(self.speeds), "seeds": list(self.seeds), "scenarios": list(self.scenarios),
                "duration_s": self.duration, "state": self.state, "disturbance_start_s": self.disturbance_start}

    @classmethod
    def from_dict(cls, d: Mapping) -> TuningSet:
        """The inverse of :meth:`to_dict`."""
        return cls(tuple(d["speeds"]), tuple(d["seeds"]), tuple(d["scenarios"]), d["duration_s"], d["state"],
                   d["disturbance_start_s"])


def _failure(flight: TuningFlight, reason: str) -> dict:
    return {"scenario": flight.scenario, "speed": flight.speed, "seed": flight.seed, "payload_rmse_m": math.nan,
            "min_h": math.nan, "violation": None, "diverged": None, "fallbacks": None, "error": reason}


class TuningSweep(Sweep):
    """The tuning set's flights of one trial for the sweep runner (:func:`eshpc.study.sweep.run_sweep`);
    a speed's ideal, force and moment flights share their start, as in Table I."""

    def plan(self, flight: TuningFlight) -> FlightPlan:
        kw = scenario_fly_kwargs(flight.table1_trial())
        common = {"speed": flight.speed, "duration": flight.duration, "seed": flight.seed,
                  "controller_options": {"cfg": flight.cfg, "verbose": False},
                  **{k: v for k, v in kw.items() if k not in DISTURBANCE_ARGS}}
        return FlightPlan(flight.controller, "lissajous", common, {k: v for k, v in kw.items() if k in DISTURBANCE_ARGS})

    def result(self, flight: TuningFlight, flown, plan: FlightPlan | None, wall_s: float) -> dict:
        """The flight's summary (:func:`eshpc.study.metrics.flight_summary`); a flight that
        fails has its reason in ``error`` (it scores a penalty, it does not stop the study)."""
        try:
            if isinstance(flown, BaseException):
                raise flown
            rec, ref = flown
            s = flight_summary(rec, ref)
            out = {"scenario": flight.scenario, "speed": flight.speed, "seed": flight.seed,
                   **{k: s[k] for k in ("payload_rmse_m", "min_h", "violation", "diverged", "fallbacks")},
                   "push_n": plan.disturbance.get("magnitude"), "error": None}
            if s["diverged"]:
                out["error"] = "diverged"
            elif not (math.isfinite(s["payload_rmse_m"]) and math.isfinite(s["min_h"])):
                out["error"] = "non-finite payload RMSE or barrier value"
        except Exception as exc:  # noqa: BLE001 - a flight that fails is a bad score, not a crash
            out = _failure(flight, f"{type(exc).__name__}: {exc}")
        out["wall_s"] = wall_s
        return out

    def branch_key(self, f: TuningFlight, index: int):
        if f.scenario not in BRANCHING_SCENARIOS:
            return None
        return (f.controller, f.speed, f.seed, f.index, f.duration, f.state, f.disturbance_start, f.cfg)


#: the one tuning adapter
TUNING = TuningSweep()


def _score(results: Sequence[dict]) -> tuple[tuple[float, float], dict]:
    """The two objectives of a trial's flights and the user attributes recording them."""
    rm, nh, reasons = [], [], {}
    for r in results:
        if r["error"]:
            rm.append(RMSE_PENALTY_M)
            nh.append(H_PENALTY_M2)
            reason = str(r["error"])[:200]
            reasons[reason] = reasons.get(reason, 0) + 1
        else:
            rm.append(float(r["payload_rmse_m"]))
            nh.append(-float(r["min_h"]))
    values = (float(np.mean(rm)), float(np.max(nh)))
    attrs = {"failed_flights": sum(reasons.values()), "failure_reasons": reasons,
             "violations": sum(1 for r in results if r["violation"]),
             "flights": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
                         for r in results]}
    return values, attrs


# -- the study --------------------------------------------------------------------------------

def _study_name(controller: str) -> str:
    return f"eshpc-tune-{controller}"


def _storage(path: Path | str) -> str:
    return f"sqlite:///{Path(path)}"


def _sampler(seed: int, k: int) -> optuna.samplers.BaseSampler:
    """The sampler proposing the trial after ``k`` finished ones: multivariate TPE seeded from
    (seed, k), so the proposal is a function of the seed and the finished trials only."""
    import optuna

    s = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=s, multivariate=True, constant_liar=False)


def _distributions(controller: str, space: str = "record") -> dict:
    import optuna

    return {k: (optuna.distributions.CategoricalDistribution(p.choices) if isinstance(p, Choice) else
                optuna.distributions.FloatDistribution(p.low, p.high, log=p.log))
            for k, p in search_space(controller, space).items()}


def _settings(controller: str, seed: int, tuning_set: TuningSet, space: str = "record") -> dict:
    """What a study is bound to: a rerun with other settings must use another study file. (The
    record space's settings are those its committed studies were started with.)"""
    return {"controller": controller, "seed": seed, "tuning_set": tuning_set.to_dict(),
            "search_space": {k: p.to_dict() for k, p in search_space(controller, space).items()},
            **({"space": space} if space != "record" else {})}


def _open_study(path: Path | str, controller: str, seed: int, tuning_set: TuningSet, create: bool = True,
                space: str = "record"):
    import optuna

    path = Path(path)
    if path.is_dir():
        raise ValueError(f"study {path} is a folder; give a file name for the SQLite study (e.g. tuning.db)")
    if not create and not path.is_file():
        raise ValueError(f"no tuning study at {path}")
    try:
        study = optuna.create_study(storage=_storage(path), study_name=_study_name(controller),
                                    directions=["minimize", "minimize"], load_if_exists=True,
                                    sampler=_sampler(seed, 0))
    except Exception as exc:  # noqa: BLE001 - sqlalchemy's DatabaseError and the like: not a study file
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"cannot open {path} as an optuna SQLite study: {reason}") from None
    want = json.loads(json.dumps(_settings(controller, seed, tuning_set, space)))
    have = study.user_attrs.get("eshpc_tuning")
    if have is None and not study.trials:
        study.set_user_attr("eshpc_tuning", want)
        study.enqueue_trial(default_params(controller, space))
    elif have != want:
        diff = [k for k in want if (have or {}).get(k) != want[k]] or ["settings"]
        raise ValueError(f"study {path} ({_study_name(controller)}) was started with another {', '.join(diff)}; "
                         f"rerun with the same settings, or give a new --study file")
    return study


def _complete(study) -> list:
    from optuna.trial import TrialState

    return sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.number)


def finished_trials(path: Path | str, controller: str) -> int:
    """How many trials of ``controller``'s study in ``path`` have finished (0 without a study)."""
    import optuna

    path = Path(path)
    if not path.is_file():
        return 0
    try:
        study = optuna.load_study(study_name=_study_name(controller), storage=_storage(path))
    except Exception:  # noqa: BLE001 - no such study in the file
        return 0
    return len(_complete(study))


def _stop_on_sigterm():
    """Make SIGTERM (``kill``, a batch scheduler's stop) stop a study as Ctrl-C does: the running
    trial is marked failed instead of being left RUNNING in the study file. A study run in the
    background needs it: its shell ignores SIGINT there. Forked flight workers keep the default
    (die), which the pool's own shutdown relies on. Returns the function that restores the handler."""
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    main_pid = os.getpid()

    def stop(signum, frame):
        if os.getpid() != main_pid:  # a forked worker: die as it would have
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        raise KeyboardInterrupt("stopped by SIGTERM")
    previous = signal.signal(signal.SIGTERM, stop)
    return lambda: signal.signal(signal.SIGTERM, previous)


def tune(controller: str, budget: int, *, study: Path | str, seed: int = 0, jobs: int = 1,
         tuning_set: TuningSet = TuningSet(), out: Path | str | None = None, progress: bool = True,
         space: str = "record") -> dict:
    """Run ``controller``'s study in the SQLite file ``study`` until ``budget`` trials have
    finished (those already there count), choose a configuration from the Pareto front
    (:data:`SELECTION_RULE`) and save the result (:func:`tuning_document`) atomically as JSON
    to ``out`` (default: ``tuned-<controller>.json`` beside the study). Returns the document
    with ``new_trials`` (trials run by this call) and ``saved`` (the path).

    ``jobs`` flies each trial's tuning flights in parallel; trials run one after another (see
    the module doc: this keeps a seeded study reproducible). Ctrl-C or SIGTERM marks the running trial
    failed (it does not count) and raises ``KeyboardInterrupt``; the same call continues. ``space``: the search space (:data:`SPACES`)."""
    import optuna
    from optuna.trial import TrialState

    controller = tunable_controller(controller)
    search_space(controller, space)
    budget = whole_number("budget", budget, 1)
    seed, jobs = check_seed(seed), check_jobs(jobs)
    study_path = Path(study)
    out = Path(out) if out is not None else study_path.parent / f"tuned-{controller}.json"
    if out.is_dir():
        raise ValueError(f"output {out} is a folder; give a file name (.json)")
    check_output_dir(study_path.parent)
    check_output_dir(out.parent)
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    start = time.perf_counter()
    new = 0
    restore = _stop_on_sigterm()
    try:
        st = _open_study(study_path, controller, seed, tuning_set, space=space)
        done = len(_complete(st))
        dists = _distributions(controller, space)
        bar = None
        if progress and done < budget:
            from tqdm.auto import tqdm

            bar = tqdm(total=budget, initial=done, desc=f"tune {controller}", unit="trial")
        try:
            while done < budget:
                st.sampler = _sampler(seed, done)
                trial = st.ask(fixed_distributions=dists)
                try:
                    t0 = time.perf_counter()
                    cfg = config_from_params(controller, trial.params, space)
                    flights = tuning_set.flights(controller, cfg)
                    try:
                        compile_controllers([(controller, {"cfg": cfg})])  # once, before the workers load it
                        results = run_sweep(TUNING, flights, jobs=jobs)
                    except Exception as exc:  # noqa: BLE001 - a configuration the MPC cannot build
                        results = [_failure(f, f"build: {type(exc).__name__}: {exc}") for f in flights]
                    values, attrs = _score(results)
                    attrs["wall_s"] = time.perf_counter() - t0
                    for k, v in attrs.items():
                        trial.set_user_attr(k, v)
                except BaseException:
                    st.tell(trial, state=TrialState.FAIL)
                    raise
                st.tell(trial, list(values))
                done += 1
                new += 1
                if bar is not None:
                    bar.update()
                    bar.set_postfix(rmse_cm=f"{100 * values[0]:.1f}", neg_min_h=f"{values[1]:.4f}")
        finally:
            if bar is not None:
                bar.close()
        doc = tuning_document(st, controller, budget, seed, tuning_set, study_path, space)
    finally:
        restore()
        optuna.logging.set_verbosity(verbosity)
    doc["new_trials"] = new
    doc["run_wall_s"] = time.perf_counter() - start
    write_text(out, json.dumps(strict_json(doc), indent=1, allow_nan=False) + "\n")
    doc["saved"] = str(out)
    return doc


def pareto_front(trials: Iterable) -> list:
    """The trials (optuna FrozenTrials, or anything with ``.values`` and ``.number``) that no other
    trial dominates (both objectives minimised), in order of payload RMSE."""
    trials = list(trials)
    front = []
    for t in trials:
        a = t.values
        dominated = any(all(b_i <= a_i for b_i, a_i in zip(o.values, a)) and any(b_i < a_i for b_i, a_i in zip(o.values, a))
                        for o in trials if o is not t)
        if not dominated:
            front.append(t)
    return sorted(front, key=lambda t: (t.values[0], t.values[1], t.number))


def trial_rows(trials: Iterable) -> list[dict]:
    """Optuna's finished trials as a saved result's ``trials`` rows: ``trial``, ``values`` (the two
    objectives) and ``per_scenario`` (the same two over each scenario's flights)."""
    return [{"trial": t.number, "values": {name: float(v) for (name, _, _), v in zip(OBJECTIVES, t.values)},
             "per_scenario": _scenario_values(t)} for t in trials]


def choose(trials: Sequence):
    """The configuration of record out of optuna's finished trials (:data:`SELECTION_RULE`,
    :func:`eshpc.study.tuned.select`)."""
    trials = list(trials)
    number = select(trial_rows(trials))["trial"]
    return next(t for t in trials if t.number == number)


def _trial_entry(t) -> dict:
    return {"trial": t.number, "params": dict(t.params),
            "values": {name: float(v) for (name, _, _), v in zip(OBJECTIVES, t.values)},
            "failed_flights": t.user_attrs.get("failed_flights"), "violations": t.user_attrs.get("violations")}


def _scenario_values(t) -> dict:
    """Per scenario of the tuning set, the two objectives of trial ``t`` over that scenario's
    flights, computed as :func:`_score` computes them over all of them (mean payload RMSE,
    largest -min h; a failed flight counts with the penalties)."""
    per: dict[str, tuple[list, list]] = {}
    for f in t.user_attrs.get("flights") or ():
        rm, nh = per.setdefault(str(f.get("scenario")), ([], []))
        if f.get("error"):
            rm.append(RMSE_PENALTY_M)
            nh.append(H_PENALTY_M2)
        else:
            rm.append(math.nan if f.get("payload_rmse_m") is None else float(f["payload_rmse_m"]))
            nh.append(math.nan if f.get("min_h") is None else -float(f["min_h"]))
    return {sc: {"payload_rmse_m": float(np.mean(rm)), "neg_min_h_m2": float(np.max(nh))}
            for sc, (rm, nh) in per.items()}


def tuning_document(study, controller: str, budget: int, seed: int, tuning_set: TuningSet,
                    study_path: Path | str, space: str = "record") -> dict:
    """The result of a study, as saved: settings, search space, the chosen configuration and
    its objective values, the whole Pareto front, the configuration of record's values, failed
    flights, times and provenance. Only the first ``budget`` finished trials are used, so the
    result of a budget does not depend on trials run later for a larger one."""
    trials = _complete(study)[:budget]
    front = pareto_front(trials)
    rows = trial_rows(trials)
    best = choose(trials)
    defaults = default_params(controller, space)
    default_trial = next((t for t in trials if t.params == defaults), None)
    env = environment_info()
    return {
        "format": FORMAT, "controller": controller, "budget": budget, "seed": seed,
        "finished_trials": len(_complete(study)), "trials_used": len(trials),
        "study": {"path": str(study_path), "name": study.study_name, "storage": "sqlite"},
        "tuning_set": tuning_set.to_dict(),
        "objectives": [{"name": n, "unit": u, "meaning": m, "direction": "minimize"} for n, u, m in OBJECTIVES],
        "penalties": {"payload_rmse_m": RMSE_PENALTY_M, "neg_min_h_m2": H_PENALTY_M2},
        "search_space": {k: p.to_dict() for k, p in search_space(controller, space).items()},
        **({"space": space} if space != "record" else {}),
        "selection_rule": SELECTION_RULE,
        "chosen": {**_trial_entry(best), "mpc_config": config_from_params(controller, best.params, space).to_dict()},
        "default": _trial_entry(default_trial) if default_trial is not None else None,
        "pareto_front": [_trial_entry(t) for t in front],
        "trials": rows,
        "failed_flights": sum(t.user_attrs.get("failed_flights", 0) for t in trials),
        "trials_with_failed_flights": sum(1 for t in trials if t.user_attrs.get("failed_flights")),
        "wall_s": float(sum(t.user_attrs.get("wall_s", 0.0) for t in trials)),
        "eshpc_version": env["packages"].get("eshpc"), "git_commit": env["git_commit"],
        "optuna_version": package_versions(("optuna",))["optuna"], "environment": env,
    }


# -- reading a saved result -----------------------------------------------------------------

def pareto_points(doc: Mapping) -> list[tuple[float, float]]:
    """(payload RMSE [m], -min h [m^2]) of each Pareto-optimal trial of a saved result, for
    :func:`eshpc.viz.figures.pareto_fronts`."""
    return [(float(e["values"]["payload_rmse_m"]), float(e["values"]["neg_min_h_m2"])) for e in doc["pareto_front"]]


def scenario_pareto_points(doc: Mapping, scenario: str) -> tuple[list[tuple[float, float]], tuple[float, float]]:
    """The Pareto front of a saved result's trials on one scenario of the tuning set alone
    ((payload RMSE [m], -min h [m^2]) of the trials no other trial beats on both), and the
    chosen configuration's point there; from the per-scenario values the document keeps
    (``trials``). Raises ValueError for a document without them (written before they were kept)."""
    rows = doc.get("trials")
    if not rows or not all(scenario in r.get("per_scenario", {}) for r in rows):
        raise ValueError(f"the tuning result of {doc.get('controller')} has no per-scenario values for "
                         f"{scenario!r}; rerun its 'python -m eshpc tune' command (with the same --budget it "
                         f"flies nothing and rewrites the result from the study)")
    pts = {r["trial"]: (float(r["per_scenario"][scenario]["payload_rmse_m"]),
                        float(r["per_scenario"][scenario]["neg_min_h_m2"])) for r in rows}
    front = [p for k, p in pts.items()
             if not any(q[0] <= p[0] and q[1] <= p[1] and q != p for j, q in pts.items() if j != k)]
    return sorted(set(front)), pts[doc["chosen"]["trial"]]


def front_relation(a: Sequence[tuple[float, float]], b: Sequence[tuple[float, float]]) -> str:
    """How Pareto front ``a`` stands to front ``b`` (both objectives minimised): 'dominates'
    when every point of b is matched or beaten on both objectives by some point of a (and not
    the other way round), 'dominated' in the mirror case, 'equal', or 'neither' (the fronts cross)."""
    def covers(p, q):  # every point of q weakly dominated by a point of p
        return all(any(x[0] <= y[0] and x[1] <= y[1] for x in p) for y in q)

    if not a or not b:
        raise ValueError("front_relation needs two non-empty fronts")
    ab, ba = covers(a, b), covers(b, a)
    return "equal" if ab and ba else "dominates" if ab else "dominated" if ba else "neither"


def reduction_band(es_doc: Mapping, baseline_doc: Mapping) -> dict[str, dict]:
    """How much the choice of configuration can decide a tracking verdict, read from two saved
    results (ES-HPC-MPC's and the baseline's, tuned on the same set) without flying anything.

    Per scenario of the tuning set: ES-HPC-MPC's error reduction against the baseline,
    ``100 (b - e) / b`` [%] of the two scenario RMSEs, for every pair of a trial of ES-HPC-MPC's
    Pareto front and one of the baseline's: ``low`` and ``high`` (its range over all pairs),
    ``chosen`` (the pair :data:`SELECTION_RULE` chose), ``previous`` (the pair
    :data:`eshpc.study.tuned.PREVIOUS_SELECTION_RULE` chose), ``pairs``, and ``sign``: ``"+"``
    when ES-HPC-MPC tracks better in every pair, ``"-"`` when worse in every pair, ``"open"`` when
    the fronts allow both, so that the chosen pair, not the method, decides the sign. Also
    ``in_view``: per controller, whether any trial of its front keeps the payload in view in every
    flight of the scenario."""
    same_conditions(es_doc, baseline_doc)
    if es_doc["controller"] != "es-hpc-mpc" or baseline_doc["controller"] != "baseline":
        raise ValueError("reduction_band takes ES-HPC-MPC's saved result, then the baseline's")
    per = {}
    for doc in (es_doc, baseline_doc):
        rows = {r["trial"]: r for r in trial_entries(doc)}
        missing = [e["trial"] for e in doc["pareto_front"] if e["trial"] not in rows]
        if missing:
            raise ValueError(f"the {doc['controller']} result's front has trials {missing[:5]} that are not among its "
                             "trials; rerun its 'python -m eshpc tune' command")
        per[doc["controller"]] = ({e["trial"]: rows[e["trial"]]["per_scenario"] for e in doc["pareto_front"]},
                                  rows[select(list(rows.values()))["trial"]]["per_scenario"],
                                  rows[select_previous(doc["pareto_front"])["trial"]]["per_scenario"])

    def red(e, b):
        return 100.0 * (b["payload_rmse_m"] - e["payload_rmse_m"]) / b["payload_rmse_m"]
    (es_front, es_ch, es_prev), (bl_front, bl_ch, bl_prev) = per["es-hpc-mpc"], per["baseline"]
    out = {}
    for sc in es_doc["tuning_set"]["scenarios"]:
        vals = [red(e[sc], b[sc]) for e in es_front.values() for b in bl_front.values()]
        lo, hi = float(min(vals)), float(max(vals))
        out[sc] = {"low": lo, "high": hi, "pairs": len(vals), "chosen": red(es_ch[sc], bl_ch[sc]),
                   "previous": red(es_prev[sc], bl_prev[sc]), "sign": "+" if lo > 0 else "-" if hi < 0 else "open",
                   "in_view": {c: any(v[sc]["neg_min_h_m2"] <= 0 for v in f.values())
                               for c, f in (("es-hpc-mpc", es_front), ("baseline", bl_front))}}
    return out


def same_conditions(*docs: Mapping) -> None:
    """Check that saved results were tuned under equal conditions (budget, seed, tuning set);
    raises ValueError saying which differs."""
    for key in ("budget", "seed", "tuning_set"):
        vals = [json.dumps(d.get(key), sort_keys=True) for d in docs]
        if len(set(vals)) > 1:
            raise ValueError(f"the tuning results differ in {key}: " + ", ".join(
                f"{d.get('controller')}: {d.get(key)!r}" for d in docs))


# -- was the budget enough? ---------------------------------------------------------------------

#: when a study's budget counts as enough (:func:`flattened`)
FLATTENING_RULE = ("the configuration chosen from the first k trials (SELECTION_RULE) is followed as k grows; the budget "
                   "n counts as enough when, over the last quarter of it (k from 3n/4 to n), the chosen configuration "
                   "leaves the view in the same number of attainable scenarios (SELECTION_RULE) and its payload RMSE falls by "
                   "less than 2 %")


def best_so_far(doc: Mapping) -> list[dict]:
    """The chosen configuration (:data:`SELECTION_RULE`) of the first k trials of a saved result, for
    k = 1 .. trials used: ``{"k", "trial", "payload_rmse_m", "neg_min_h_m2", "left_view"}`` each
    (``left_view``: the attainable scenarios of those k trials that the chosen one leaves the view in)."""
    rows = trial_entries(doc)
    out = []
    for k in range(1, len(rows) + 1):
        att = attainable_scenarios(rows[:k])
        best = select(rows[:k], att)
        out.append({"k": k, "trial": best["trial"], "payload_rmse_m": float(best["values"]["payload_rmse_m"]),
                    "neg_min_h_m2": float(best["values"]["neg_min_h_m2"]), "left_view": left_view(best, att)})
    return out


def flattened(curve: Sequence[Mapping], tail: float = 0.25, rel_tol: float = 0.02) -> bool:
    """:data:`FLATTENING_RULE` on a :func:`best_so_far` curve (``tail``: the last share of the budget
    looked at; ``rel_tol``: the relative RMSE improvement that still counts as flat). False for a
    curve of fewer than 8 trials: too short to say."""
    n = len(curve)
    if n < 8:
        return False
    a, b = curve[int(math.ceil((1 - tail) * n)) - 1], curve[-1]
    same_status = a["left_view"] == b["left_view"]
    return bool(same_status and b["payload_rmse_m"] >= (1 - rel_tol) * a["payload_rmse_m"])


def study_row(doc: Mapping) -> dict:
    """One saved result as a row for a reader: controller, search space, sampler seed, trials used,
    the chosen trial, its payload RMSE [cm] and -min h [m^2] on the tuning set, whether it kept the
    payload in view, whether the budget counts as enough (:func:`flattened`), for a wide or horizon
    ES-HPC-MPC study the chosen structure of V, CLF nodes and CLF slack penalty and, for a horizon
    study of either controller, the chosen horizon N and node step dt [s]."""
    ch = doc["chosen"]
    row = {"controller": doc["controller"], "space": doc.get("space", "record"), "seed": doc["seed"],
           "trials": doc["trials_used"], "chosen trial": ch["trial"],
           "payload RMSE [cm]": 100 * float(ch["values"]["payload_rmse_m"]),
           "-min h [m²]": float(ch["values"]["neg_min_h_m2"]),
           "in view": bool(ch["values"]["neg_min_h_m2"] <= 0),
           "budget enough": flattened(best_so_far(doc))}
    p = ch["params"]
    if doc["controller"] == "es-hpc-mpc" and doc.get("space") in ("wide", "horizon"):
        row.update({"V": CLF_VARIANTS[p["clf_variant"]].label, "CLF nodes": p["clf_nodes"],
                    "CLF slack penalty": float(p["clf_slack_lin"])})
    if doc.get("space") == "horizon":
        cfg = config_from_params(doc["controller"], p, "horizon")
        row.update({"N": cfg.N, "dt [s]": cfg.dt})
    return row
