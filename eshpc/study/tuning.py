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
     chosen configuration depends on its sign only (:data:`SELECTION_RULE`); below zero it
     measures the margin kept, the trade-off the Pareto front shows.

* the same **selection rule** (:data:`SELECTION_RULE`) on the Pareto front.

Two search spaces (:data:`SPACES`). ``"record"`` (:data:`SEARCH_SPACES`) is the one the committed
configurations were tuned in. ``"wide"`` (:data:`WIDE_SEARCH_SPACES`, issue #32 item 4) reaches ES-HPC-MPC's
own ingredients, which ``"record"`` holds fixed: the CLF slack from cheap to effectively hard
(its linear penalty 1e-3 to 1e4, past :data:`eshpc.study.enforced_clf.ENFORCED_CLF_PENALTY`),
the nodes carrying the CLF row (``clf_nodes``), the structure of V
(:data:`eshpc.control.clf_variants.CLF_VARIANTS`, a categorical parameter) and the ES-CLF gains
inside their positive-definite region: three loop bandwidths, one damping ratio and the cross-gain
fraction of :func:`eshpc.control.lyapunov.clf_gains_for`, which places every cross gain at that
fraction of the largest value keeping the V bounds and W positive definite (:func:`wide_gains`
states the rule for a coupled decay). The baseline's space is the same in both (its own knobs).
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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from eshpc.atomic import check_output_dir, strict_json, write_text
from eshpc.control.clf_variants import CLF_VARIANTS, W_ATT_GRID, coupled_gains
from eshpc.control.lyapunov import LoopBandwidths, clf_gains_for
from eshpc.control.mpc import BaselineWeights, MpcConfig
from eshpc.control.perception import default_barrier
from eshpc.params import SystemParams
from eshpc.sim.disturbances import PAPER_PUSH_DURATION_S
from eshpc.sim.provenance import environment_info, package_versions
from eshpc.study.flights import DISTURBANCE_ARGS, compile_controllers
from eshpc.study.metrics import flight_summary
from eshpc.study.sweep import FlightPlan, Sweep, run_sweep
from eshpc.study.scenarios import BRANCHING_SCENARIOS, SCENARIOS, TABLE1_PUSH_START_S, Trial, scenario_fly_kwargs
from eshpc.validate import finite_number, state_kind
from eshpc.validate import jobs as check_jobs
from eshpc.validate import seed as check_seed
from eshpc.validate import whole_number

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

    import optuna

__all__ = ["FORMAT", "CONTROLLERS", "TUNING_SPEEDS", "TUNING_SEEDS", "RMSE_PENALTY_M", "H_PENALTY_M2",
           "OBJECTIVES", "SELECTION_RULE", "Param", "Choice", "SEARCH_SPACES", "WIDE_SEARCH_SPACES", "SPACES", "wide_gains",
           "best_so_far", "flattened", "FLATTENING_RULE", "study_row", "WIDE_STUDY_SEEDS", "TuningSet", "TuningFlight", "TuningSweep", "TUNING",
           "config_from_params", "default_params", "tune", "finished_trials", "pareto_front", "choose",
           "tuning_document", "load_tuning", "load_tuned_config", "pareto_points", "scenario_pareto_points", "front_relation",
           "same_conditions"]

#: the format tag of a saved tuning result
FORMAT = "eshpc-tuning/1"
#: the controllers that can be tuned (the geometric controller has no weights to tune)
CONTROLLERS = ("es-hpc-mpc", "baseline")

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

#: the sampler seeds of the wide-space studies (``--space wide``), the same for both controllers:
#: whether the chosen configuration and Table I's verdict depend on the seed is read across them
WIDE_STUDY_SEEDS = (0, 1, 2)

#: payload RMSE [m] scored by a flight that raised, diverged or gave non-finite numbers
RMSE_PENALTY_M = 1.0
#: -min h [m^2] scored by such a flight: as if the payload were 1 m off the camera axis
#: (h is r_max^2 at the centre of the view, about 0.055 m^2 for the default barrier)
H_PENALTY_M2 = 1.0

#: the two objectives, both minimised: (name, unit, meaning)
OBJECTIVES = (("payload_rmse_m", "m", "payload RMSE, mean over the tuning set's flights"),
              ("neg_min_h_m2", "m^2", "-min h(x): the least barrier value over all the tuning set's flights, "
                                      "negated (> 0: some flight left the camera's safe set)"))

#: how the configuration of record is chosen from the Pareto front
SELECTION_RULE = ("among the Pareto-optimal trials (of the first `budget` finished trials) with no violation on "
                  "the tuning set (neg_min_h_m2 <= 0, which also excludes any failed flight), the lowest "
                  "payload RMSE; if there is none, the lowest neg_min_h_m2; ties go to the earlier trial")


@dataclass(frozen=True)
class Param:
    """One tuned number: sampled in [low, high], log-uniformly when ``log``; ``default`` is the
    value of record (MpcConfig's); ``doc`` says what it is, with its unit."""

    low: float
    high: float
    default: float
    doc: str
    log: bool = True

    def __post_init__(self) -> None:
        if not (0 < self.low <= self.default <= self.high < math.inf):
            raise ValueError(f"Param needs 0 < low <= default <= high, got {self.low}, {self.default}, {self.high}")

    def to_dict(self) -> dict:
        """The range as a JSON-serialisable dict."""
        return asdict(self)


@dataclass(frozen=True)
class Choice:
    """One tuned choice among ``choices`` (a categorical parameter: names or whole numbers);
    ``default`` is the value of record; ``doc`` says what it is."""

    choices: tuple
    default: Any
    doc: str

    def __post_init__(self) -> None:
        ch = tuple(self.choices)
        if len(ch) < 2 or len(set(ch)) != len(ch) or not all(isinstance(c, (str, int)) and not isinstance(c, bool)
                                                           for c in ch):
            raise ValueError(f"Choice needs at least two distinct names or whole numbers, got {self.choices!r}")
        if self.default not in ch:
            raise ValueError(f"Choice default {self.default!r} is not one of {ch!r}")
        object.__setattr__(self, "choices", ch)

    def admits(self, value: Any) -> bool:
        """Whether ``value`` is one of the choices (a bool is not the whole number it equals)."""
        return not isinstance(value, bool) and value in self.choices

    def to_dict(self) -> dict:
        """The choice as a JSON-serialisable dict."""
        return {"choices": list(self.choices), "default": self.default, "doc": self.doc}


def _decade(default: float, doc: str) -> Param:
    """``default`` x0.1 to x10, log-uniform."""
    return Param(default / 10, default * 10, default, doc)


_CFG = MpcConfig()
_BW = BaselineWeights()
_BAR = default_barrier(SystemParams())

#: the search space of each controller (name -> :class:`Param`); see :func:`config_from_params`
SEARCH_SPACES: dict[str, dict[str, Param]] = {
    "es-hpc-mpc": {
        # three decades up, not one: with the loop-matched gains the ES-CLF cost weighs the payload
        # about 200 times less than the baseline's cost does, so x10 could not close that gap
        "clf_cost_scale": Param(_CFG.clf_cost_scale / 10, _CFG.clf_cost_scale * 1000, _CFG.clf_cost_scale,
                                "factor on the ES-CLF cost V (running and terminal) [-]"),
        "decay_gamma": Param(0.1, 1.0, _CFG.decay_gamma, "factor gamma on W in the CLF row "
                                                         "V-dot + gamma |z|^2_W <= 0 [-]"),
        "clf_slack_lin": _decade(_CFG.clf_slack[0], "linear penalty on the CLF slack [1/W]"),
        "clf_slack_quad": _decade(_CFG.clf_slack[1], "quadratic penalty on the CLF slack [1/W^2]"),
        "cbf_slack_lin": _decade(_CFG.cbf_slack[0], "linear penalty on the CBF slack [s/m^2]"),
        "cbf_slack_quad": _decade(_CFG.cbf_slack[1], "quadratic penalty on the CBF slack [s^2/m^4]"),
        "input_thrust": _decade(_CFG.input_weight[0], "input weight on the thrust [1/N^2]"),
        "input_torque": _decade(_CFG.input_weight[1], "input weight on each of the three torques [1/(N m)^2]"),
        # half a decade less down: below ~7.5 1/s the barrier rejects Table I's references themselves
        # (eshpc.control.perception.ADMISSIBLE_ALPHA), so a lower rate is no real choice
        "cbf_alpha": Param(_BAR.alpha / 2, _BAR.alpha * 10, _BAR.alpha, "CBF rate alpha of the default barrier "
                                                                        "[1/s]"),
    },
    "baseline": {
        "payload_position": _decade(_BW.payload_position, "weight on the payload position error (taut) [1/m^2]"),
        "payload_velocity": _decade(_BW.payload_velocity, "weight on the payload velocity error (taut) [s^2/m^2]"),
        "quad_position": _decade(_BW.quad_position, "weight on the quadrotor position error (slack) [1/m^2]"),
        "quad_velocity": _decade(_BW.quad_velocity, "weight on the quadrotor velocity error [s^2/m^2]"),
        "attitude_roll_pitch": _decade(_BW.attitude[0], "weight on the roll and pitch attitude errors [-]"),
        "attitude_yaw": _decade(_BW.attitude[2], "weight on the yaw attitude error [-]"),
        "omega": _decade(_BW.omega, "weight on the body-rate error [s^2]"),
        "perception": _decade(_BW.perception, "weight on x_C^2 + y_C^2 of the payload in the camera [1/m^2]"),
        "input_thrust": _decade(_CFG.input_weight[0], "input weight on the thrust [1/N^2]"),
        "input_torque": _decade(_CFG.input_weight[1], "input weight on each of the three torques [1/(N m)^2]"),
    },
}


_LOOPS = LoopBandwidths()
#: ES-HPC-MPC's wide search space (module doc); the baseline's is its record space
WIDE_SEARCH_SPACES: dict[str, dict[str, Param | Choice]] = {
    "es-hpc-mpc": {
        **{k: p for k, p in SEARCH_SPACES["es-hpc-mpc"].items() if k != "clf_slack_lin"},
        "clf_slack_lin": Param(1e-3, 1e4, _CFG.clf_slack[0], "linear penalty on the CLF slack [1/W], cheap (1e-3) to "
                                                             "effectively hard (1e4, above the enforced rule's 1e3)"),
        "clf_nodes": Choice((1, 5, _CFG.N), _CFG.N, f"nodes 0..n-1 that carry the CLF row ({_CFG.N}: every node)"),
        "clf_variant": Choice(tuple(CLF_VARIANTS), "paper", "structure of V: the attitude V_q measures against and the "
                                                           "decay matrix (eshpc.control.clf_variants.CLF_VARIANTS)"),
        "w_load": Param(0.5, 8.0, _LOOPS.w_load, "payload-loop bandwidth of the ES-CLF gains [rad/s]"),
        "w_att": Param(8.0, 80.0, _LOOPS.w_att, "attitude-loop bandwidth of the ES-CLF gains [rad/s]"),
        "w_quad": Param(1.0, 10.0, _LOOPS.w_quad, "quadrotor-loop bandwidth of the ES-CLF gains (slack mode) [rad/s]"),
        "zeta": Param(0.5, 1.5, _LOOPS.z_load, "damping ratio of the three loops of the ES-CLF gains [-]", log=False),
        "cross_fraction": Param(0.1, 0.9, 0.5, "each cross gain c_i as a fraction of the largest that keeps the V "
                                               "bounds and W positive definite [-]", log=False),
    },
    "baseline": SEARCH_SPACES["baseline"],
}
#: the search spaces by name: "record" (the committed tunings') and "wide"
SPACES = {"record": SEARCH_SPACES, "wide": WIDE_SEARCH_SPACES}


def _controller(controller: str) -> str:
    if controller not in CONTROLLERS:
        raise ValueError(f"cannot tune controller {controller!r}; valid: {', '.join(CONTROLLERS)}")
    return controller


def _space(controller: str, space: str) -> dict:
    if space not in SPACES:
        raise ValueError(f"unknown search space {space!r}; valid: {', '.join(SPACES)}")
    return SPACES[space][_controller(controller)]


def default_params(controller: str, space: str = "record") -> dict[str, Any]:
    """The configuration of record as search-space parameters (the first trial of every study)."""
    return {k: p.default for k, p in _space(controller, space).items()}


def wide_gains(params: Mapping[str, Any], system: SystemParams = SystemParams()):
    """The ES-CLF gains of a point of the wide space: :func:`~eshpc.control.lyapunov.clf_gains_for`
    of its loops (``w_load``, ``w_att``, ``w_quad``, one damping ratio ``zeta``) with the cross-gain
    ``cross_fraction``, positive definite by construction. For a coupled decay the attitude
    bandwidth is raised, when needed, to the least of ``w_att`` and the larger bandwidths of
    :data:`~eshpc.control.clf_variants.W_ATT_GRID` that makes W_c positive definite (the rule of
    :func:`~eshpc.control.clf_variants.coupled_gains`); where none does, the grid's last."""
    z = params["zeta"]
    loops = LoopBandwidths(w_load=params["w_load"], z_load=z, w_att=params["w_att"], z_att=z, w_quad=params["w_quad"],
                           z_quad=z)
    frac = params["cross_fraction"]
    variant = CLF_VARIANTS[params["clf_variant"]]
    if variant.decay != "coupled":
        return clf_gains_for(loops, system, fraction=frac)
    grid = (loops.w_att, *(w for w in W_ATT_GRID if w > loops.w_att))
    try:
        return coupled_gains(system, variant.thrust_bound, loops, grid, fraction=frac)[0]
    except ValueError:  # no bandwidth on the grid certifies: fly the grid's last
        return clf_gains_for(replace(loops, w_att=float(grid[-1])), system, fraction=frac)


def _checked(controller: str, params: Mapping[str, Any], space: str) -> dict:
    """``params`` checked against ``space``: exactly its names, numbers finite and positive, choices
    among their choices; raises ValueError saying which is wrong."""
    sp = _space(controller, space)
    if set(params) != set(sp):
        raise ValueError(f"{controller} parameters must be exactly {sorted(sp)}, got {sorted(params)}")
    out = {}
    for k, v in params.items():
        if isinstance(sp[k], Choice):
            if not sp[k].admits(v):
                raise ValueError(f"{k} must be one of {list(sp[k].choices)}, got {v!r}")
            out[k] = v
        else:
            out[k] = finite_number(k, v, positive=True)
    return out


def config_from_params(controller: str, params: Mapping[str, Any], space: str = "record") -> MpcConfig:
    """The :class:`~eshpc.control.mpc.MpcConfig` of a point of ``controller``'s search space ``space``
    (:data:`SPACES`; every other field at its default). ``default_params(c)`` gives ``MpcConfig()``'s
    weights; in the wide space also its CLF nodes, structure of V and gains."""
    p = _checked(controller, params, space)
    inputs = (p["input_thrust"], p["input_torque"], p["input_torque"], p["input_torque"])
    if controller == "es-hpc-mpc":
        cfg = MpcConfig(clf_cost_scale=p["clf_cost_scale"], decay_gamma=p["decay_gamma"],
                        clf_slack=(p["clf_slack_lin"], p["clf_slack_quad"]),
                        cbf_slack=(p["cbf_slack_lin"], p["cbf_slack_quad"]), input_weight=inputs,
                        barrier=replace(default_barrier(SystemParams()), alpha=p["cbf_alpha"]))
        if space == "wide":
            cfg = replace(cfg, clf_nodes=None if p["clf_nodes"] >= cfg.N else int(p["clf_nodes"]),
                          clf_variant=CLF_VARIANTS[p["clf_variant"]], gains=wide_gains(p))
        return cfg
    w = BaselineWeights(payload_position=p["payload_position"], payload_velocity=p["payload_velocity"],
                        quad_position=p["quad_position"], quad_velocity=p["quad_velocity"],
                        attitude=(p["attitude_roll_pitch"], p["attitude_roll_pitch"], p["attitude_yaw"]),
                        omega=p["omega"], perception=p["perception"])
    return MpcConfig(baseline=w, input_weight=inputs)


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
            for k, p in _space(controller, space).items()}


def _settings(controller: str, seed: int, tuning_set: TuningSet, space: str = "record") -> dict:
    """What a study is bound to: a rerun with other settings must use another study file. (The
    record space's settings are those its committed studies were started with.)"""
    return {"controller": controller, "seed": seed, "tuning_set": tuning_set.to_dict(),
            "search_space": {k: p.to_dict() for k, p in _space(controller, space).items()},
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


def tune(controller: str, budget: int, *, study: Path | str, seed: int = 0, jobs: int = 1,
         tuning_set: TuningSet = TuningSet(), out: Path | str | None = None, progress: bool = True,
         space: str = "record") -> dict:
    """Run ``controller``'s study in the SQLite file ``study`` until ``budget`` trials have
    finished (those already there count), choose a configuration from the Pareto front
    (:data:`SELECTION_RULE`) and save the result (:func:`tuning_document`) atomically as JSON
    to ``out`` (default: ``tuned-<controller>.json`` beside the study). Returns the document
    with ``new_trials`` (trials run by this call) and ``saved`` (the path).

    ``jobs`` flies each trial's tuning flights in parallel; trials run one after another (see
    the module doc: this keeps a seeded study reproducible). Ctrl-C marks the running trial
    failed (it does not count) and raises ``KeyboardInterrupt``; the same call continues. ``space``: the search space (:data:`SPACES`)."""
    import optuna
    from optuna.trial import TrialState

    controller = _controller(controller)
    _space(controller, space)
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


def choose(front: Sequence):
    """The configuration of record out of a Pareto front (:data:`SELECTION_RULE`)."""
    if not front:
        raise ValueError("no finished trial to choose from")
    safe = [t for t in front if t.values[1] <= 0]
    if safe:
        return min(safe, key=lambda t: (t.values[0], t.number))
    return min(front, key=lambda t: (t.values[1], t.values[0], t.number))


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
    best = choose(front)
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
        "search_space": {k: p.to_dict() for k, p in _space(controller, space).items()},
        **({"space": space} if space != "record" else {}),
        "selection_rule": SELECTION_RULE,
        "chosen": {**_trial_entry(best), "mpc_config": config_from_params(controller, best.params, space).to_dict()},
        "default": _trial_entry(default_trial) if default_trial is not None else None,
        "pareto_front": [_trial_entry(t) for t in front],
        "trials": [{"trial": t.number, "values": {name: float(v) for (name, _, _), v in zip(OBJECTIVES, t.values)},
                    "per_scenario": _scenario_values(t)} for t in trials],
        "failed_flights": sum(t.user_attrs.get("failed_flights", 0) for t in trials),
        "trials_with_failed_flights": sum(1 for t in trials if t.user_attrs.get("failed_flights")),
        "wall_s": float(sum(t.user_attrs.get("wall_s", 0.0) for t in trials)),
        "eshpc_version": env["packages"].get("eshpc"), "git_commit": env["git_commit"],
        "optuna_version": package_versions(("optuna",))["optuna"], "environment": env,
    }


# -- reading a saved result -----------------------------------------------------------------

def load_tuning(path: Path | str) -> dict:
    """Read and check a result written by :func:`tune` (plain JSON: nothing is executed);
    raises ValueError naming the file and what is wrong with it."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"no tuning result at {p}; run `python -m eshpc tune ... --out {p}` first") from None
    except IsADirectoryError:
        raise ValueError(f"{p} is a folder, not a tuning result (.json)") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p} is not a JSON file written by eshpc tune ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{p} is not an eshpc tuning result (expected format {FORMAT!r})")
    controller = doc.get("controller")
    if controller not in CONTROLLERS:
        raise ValueError(f"{p}: 'controller' must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    chosen = doc.get("chosen")
    if not isinstance(chosen, dict) or not isinstance(chosen.get("params"), dict):
        raise ValueError(f"{p}: 'chosen.params' must be an object of parameters")
    space_name = doc.get("space", "record")
    if space_name not in SPACES:
        raise ValueError(f"{p}: 'space' must be one of {', '.join(SPACES)}, got {space_name!r}")
    params, space = chosen["params"], SPACES[space_name][controller]
    if set(params) != set(space):
        missing, extra = sorted(set(space) - set(params)), sorted(set(params) - set(space))
        raise ValueError(f"{p}: 'chosen.params' do not match the {controller} search space"
                         + (f"; missing {missing}" if missing else "") + (f"; unknown {extra}" if extra else ""))
    for k, v in params.items():
        if isinstance(space[k], Choice):
            if not space[k].admits(v):
                raise ValueError(f"{p}: 'chosen.params.{k}' must be one of {list(space[k].choices)}, got {v!r}")
            continue
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or not (space[k].low * (1 - 1e-9) <= v <= space[k].high * (1 + 1e-9)):
            raise ValueError(f"{p}: 'chosen.params.{k}' must be a number in [{space[k].low:g}, {space[k].high:g}], "
                             f"got {v!r}")
    if not isinstance(doc.get("pareto_front"), list):
        raise ValueError(f"{p}: 'pareto_front' must be a list of trials")
    return doc


def load_tuned_config(path: Path | str) -> MpcConfig:
    """The chosen :class:`~eshpc.control.mpc.MpcConfig` of a saved tuning result (checked by
    :func:`load_tuning`); fly it with ``controller_options={"cfg": cfg}`` and the result's
    ``controller``."""
    doc = load_tuning(path)
    try:
        return config_from_params(doc["controller"], doc["chosen"]["params"], doc.get("space", "record"))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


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
                   "keeps the same violation status on the tuning set and its payload RMSE falls by less than 2 %")


def best_so_far(doc: Mapping) -> list[dict]:
    """The chosen configuration (:data:`SELECTION_RULE`) of the first k trials of a saved result, for
    k = 1 .. trials used: ``{"k", "trial", "payload_rmse_m", "neg_min_h_m2"}`` each. The Pareto front
    is kept incrementally (a trial once dominated never returns to it)."""
    from types import SimpleNamespace  # local: only this reader needs a stand-in for optuna's trials

    rows = sorted(doc.get("trials") or (), key=lambda r: r["trial"])
    if not rows:
        raise ValueError("the tuning result has no per-trial values; rerun its 'python -m eshpc tune' command")
    front, out = [], []
    for k, r in enumerate(rows, start=1):
        t = SimpleNamespace(number=r["trial"], values=(float(r["values"]["payload_rmse_m"]),
                                                       float(r["values"]["neg_min_h_m2"])))
        front = pareto_front(front + [t])
        best = choose(front)
        out.append({"k": k, "trial": best.number, "payload_rmse_m": best.values[0], "neg_min_h_m2": best.values[1]})
    return out


def flattened(curve: Sequence[Mapping], tail: float = 0.25, rel_tol: float = 0.02) -> bool:
    """:data:`FLATTENING_RULE` on a :func:`best_so_far` curve (``tail``: the last share of the budget
    looked at; ``rel_tol``: the relative RMSE improvement that still counts as flat). False for a
    curve of fewer than 8 trials: too short to say."""
    n = len(curve)
    if n < 8:
        return False
    a, b = curve[int(math.ceil((1 - tail) * n)) - 1], curve[-1]
    same_status = (a["neg_min_h_m2"] <= 0) == (b["neg_min_h_m2"] <= 0)
    return bool(same_status and b["payload_rmse_m"] >= (1 - rel_tol) * a["payload_rmse_m"])


def study_row(doc: Mapping) -> dict:
    """One saved result as a row for a reader: controller, search space, sampler seed, trials used,
    the chosen trial, its payload RMSE [cm] and -min h [m^2] on the tuning set, whether it kept the
    payload in view, whether the budget counts as enough (:func:`flattened`) and, for a wide
    ES-HPC-MPC study, the chosen structure of V, CLF nodes and CLF slack penalty."""
    ch = doc["chosen"]
    row = {"controller": doc["controller"], "space": doc.get("space", "record"), "seed": doc["seed"],
           "trials": doc["trials_used"], "chosen trial": ch["trial"],
           "payload RMSE [cm]": 100 * float(ch["values"]["payload_rmse_m"]),
           "-min h [m²]": float(ch["values"]["neg_min_h_m2"]),
           "in view": bool(ch["values"]["neg_min_h_m2"] <= 0),
           "budget enough": flattened(best_so_far(doc))}
    if doc["controller"] == "es-hpc-mpc" and doc.get("space") == "wide":
        p = ch["params"]
        row.update({"V": CLF_VARIANTS[p["clf_variant"]].label, "CLF nodes": p["clf_nodes"],
                    "CLF slack penalty": float(p["clf_slack_lin"])})
    return row
