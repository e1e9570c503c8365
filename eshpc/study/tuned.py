"""Tuned configurations, read without flying anything: the search spaces, the saved results of
:mod:`eshpc.study.tuning`, and which configuration an MPC flies by default (issue #32, item 7).

* The search spaces (:data:`SEARCH_SPACES`, :data:`WIDE_SEARCH_SPACES`, :data:`SPACES`) and the
  map from a point of a space to an :class:`~eshpc.control.mpc.MpcConfig`
  (:func:`config_from_params`).
* A saved result (:func:`load_tuning`, checked; :func:`load_tuned_config`, its chosen
  configuration), the objectives and the selection rule it was chosen by (:data:`OBJECTIVES`,
  :data:`SELECTION_RULE`).
* **The same controller everywhere** (:data:`CONFIGS`, :func:`mpc_config`): every flight of the
  package, the command line and the book flies the committed tuned configuration of its MPC
  (``"tuned"``, ``eshpc/data/tuned-<controller>.json``) unless it names another: ``"default"``
  is the hand-set configuration of record (``MpcConfig()``), ``"wide-s<k>"`` and ``"horizon-s<k>"``
  what the wide or the horizon space's study with sampler seed k chose. Table I's protocol flies the
  same ``"tuned"``.

This module flies nothing, so :mod:`eshpc.study.flights` can read the tuned configurations
without importing the tuning machinery (which flies through it).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eshpc.control.clf_variants import CLF_VARIANTS, W_ATT_GRID, coupled_gains
from eshpc.control.lyapunov import LoopBandwidths, clf_gains_for
from eshpc.control.mpc import BaselineWeights, MpcConfig
from eshpc.control.mpc.controllers import CONTROL_RATE_HZ
from eshpc.control.perception import default_barrier
from eshpc.params import SystemParams
from eshpc.validate import finite_number

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

__all__ = ["FORMAT", "CONTROLLERS", "STUDY_SEEDS", "WIDE_STUDY_SEEDS", "STUDY_BUDGETS", "OBJECTIVES", "SELECTION_RULE", "PREVIOUS_SELECTION_RULE",
           "trial_entries", "attainable_scenarios", "left_view", "select", "select_previous", "reselected", "Param", "Choice",
           "SEARCH_SPACES", "WIDE_SEARCH_SPACES", "HORIZON_NODES", "NODE_PERIODS", "HORIZON_SEARCH_SPACES", "SPACES", "tunable_controller", "search_space", "default_params",
           "wide_gains", "checked_params", "config_from_params", "load_tuning", "load_tuned_config", "selection_summary",
           "CONFIGS", "DEFAULT_CONFIG", "config_name", "study_config", "wide_config", "study_of", "wide_seed_of",
           "tuned_config_path", "committed_seeds", "tuned_config", "mpc_config"]

#: the format tag of a saved tuning result
FORMAT = "eshpc-tuning/1"
#: the controllers that can be tuned (the geometric controller has no weights to tune)
CONTROLLERS = ("es-hpc-mpc", "baseline")

#: the sampler seeds of the seeded studies of each space beyond the record's (``--space wide``,
#: ``--space horizon``), the same for both controllers: whether the chosen configuration and Table
#: I's verdict depend on the seed is read across them
STUDY_SEEDS = {"wide": (0, 1, 2), "horizon": (0, 1, 2)}
#: the sampler seeds of the wide-space studies
WIDE_STUDY_SEEDS = STUDY_SEEDS["wide"]
#: the budget (finished trials) the committed studies of each seeded space were run to, the same for
#: both controllers (``make tuning-SPACE`` reruns them to it)
STUDY_BUDGETS = {"wide": 150, "horizon": 150}

#: the two objectives, both minimised: (name, unit, meaning)
OBJECTIVES = (("payload_rmse_m", "m", "payload RMSE, mean over the tuning set's flights"),
              ("neg_min_h_m2", "m^2", "-min h(x): the least barrier value over all the tuning set's flights, "
                                      "negated (> 0: some flight left the camera's safe set)"))

#: how the configuration of record is chosen (issue #32, item 6). In view is required where some
#: configuration can keep it, and only there: a scenario that no trial keeps in view (the 0.6 N
#: force of every committed study) would otherwise turn the choice into "least excursion", a knife
#: edge that picks the worst-tracking end of a front by differences of 1e-4 m^2 in -min h
SELECTION_RULE = ("a scenario of the tuning set counts as attainable when at least one trial (of the first `budget` "
                  "finished trials) keeps the payload in view in every one of its flights (neg_min_h_m2 <= 0 on that "
                  "scenario); the chosen trial is the one that leaves the view in the fewest attainable scenarios and, "
                  "among those, has the lowest payload RMSE on the whole tuning set; ties go to the earlier trial; a "
                  "failed flight counts as leaving the view")
#: the rule the committed studies were first chosen by (kept to show what it did, :func:`selection_summary`)
PREVIOUS_SELECTION_RULE = ("among the Pareto-optimal trials (of the first `budget` finished trials) with no violation on "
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
#: the horizons N [nodes] a horizon-space point chooses from (issue #32, item 6)
HORIZON_NODES = (10, 20, 30, 40)
#: the node steps a horizon-space point chooses from, in control periods of the MPC's control rate per
#: node (whole periods: the MPC refuses any other step): 2, 3, 4, 6 periods are 0.013 to 0.04 s
NODE_PERIODS = (2, 3, 4, 6)
_HORIZON = {
    "horizon_nodes": Choice(HORIZON_NODES, _CFG.N, "nodes N of the prediction horizon [-]"),
    "node_periods": Choice(NODE_PERIODS, round(_CFG.dt * CONTROL_RATE_HZ),
                           f"control periods per node: the node step dt = node_periods / {CONTROL_RATE_HZ} Hz "
                           f"({', '.join(f'{k / CONTROL_RATE_HZ:.4g}' for k in NODE_PERIODS)} s)"),
}
#: the horizon space: the wide space with the horizon N and the node step dt tuned too, for both
#: controllers (the same two knobs each); ``clf_nodes`` here says "all" for every node, whatever N is
HORIZON_SEARCH_SPACES: dict[str, dict[str, Param | Choice]] = {
    "es-hpc-mpc": {**{k: p for k, p in WIDE_SEARCH_SPACES["es-hpc-mpc"].items() if k != "clf_nodes"},
                   "clf_nodes": Choice((1, 5, "all"), "all", "nodes 0..n-1 that carry the CLF row ('all': every node "
                                                            "of the horizon)"),
                   **_HORIZON},
    "baseline": {**SEARCH_SPACES["baseline"], **_HORIZON},
}
#: the search spaces by name: "record" (the committed tunings'), "wide" and "horizon"
SPACES = {"record": SEARCH_SPACES, "wide": WIDE_SEARCH_SPACES, "horizon": HORIZON_SEARCH_SPACES}


def tunable_controller(controller: str) -> str:
    """``controller`` checked to be one of :data:`CONTROLLERS`; raises ValueError naming the valid ones."""
    if controller not in CONTROLLERS:
        raise ValueError(f"cannot tune controller {controller!r}; valid: {', '.join(CONTROLLERS)}")
    return controller


def search_space(controller: str, space: str) -> dict:
    """The search space ``space`` (:data:`SPACES`) of ``controller``: tuned name -> :class:`Param` or :class:`Choice`."""
    if space not in SPACES:
        raise ValueError(f"unknown search space {space!r}; valid: {', '.join(SPACES)}")
    return SPACES[space][tunable_controller(controller)]


def default_params(controller: str, space: str = "record") -> dict[str, Any]:
    """The configuration of record as search-space parameters (the first trial of every study)."""
    return {k: p.default for k, p in search_space(controller, space).items()}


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


def checked_params(controller: str, params: Mapping[str, Any], space: str) -> dict:
    """``params`` checked against ``space``: exactly its names, numbers finite and positive, choices
    among their choices; raises ValueError saying which is wrong."""
    sp = search_space(controller, space)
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
    weights; in the wide space also its CLF nodes, structure of V and gains; in the horizon space also
    its horizon N and node step dt (``node_periods`` control periods of :data:`CONTROL_RATE_HZ`)."""
    p = checked_params(controller, params, space)
    inputs = (p["input_thrust"], p["input_torque"], p["input_torque"], p["input_torque"])
    horizon = ({"N": int(p["horizon_nodes"]), "dt": p["node_periods"] / CONTROL_RATE_HZ} if space == "horizon" else {})
    if controller == "es-hpc-mpc":
        cfg = MpcConfig(clf_cost_scale=p["clf_cost_scale"], decay_gamma=p["decay_gamma"],
                        clf_slack=(p["clf_slack_lin"], p["clf_slack_quad"]),
                        cbf_slack=(p["cbf_slack_lin"], p["cbf_slack_quad"]), input_weight=inputs,
                        barrier=replace(default_barrier(SystemParams()), alpha=p["cbf_alpha"]), **horizon)
        if space in ("wide", "horizon"):
            nodes = p["clf_nodes"]
            cfg = replace(cfg, clf_nodes=None if nodes == "all" or nodes >= cfg.N else int(nodes),
                          clf_variant=CLF_VARIANTS[p["clf_variant"]], gains=wide_gains(p))
        return cfg
    w = BaselineWeights(payload_position=p["payload_position"], payload_velocity=p["payload_velocity"],
                        quad_position=p["quad_position"], quad_velocity=p["quad_velocity"],
                        attitude=(p["attitude_roll_pitch"], p["attitude_roll_pitch"], p["attitude_yaw"]),
                        omega=p["omega"], perception=p["perception"])
    return MpcConfig(baseline=w, input_weight=inputs, **horizon)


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


def trial_entries(doc: Mapping) -> list[dict]:
    """A saved result's ``trials`` rows in trial order, checked to carry the per-scenario values the
    selection rule reads; raises ValueError saying how to write them."""
    rows = sorted(doc.get("trials") or (), key=lambda r: r["trial"])
    if not rows or any("per_scenario" not in r for r in rows):
        raise ValueError("the tuning result has no per-scenario values of its trials; rerun its 'python -m eshpc tune' "
                         "command to write them")
    return rows


def attainable_scenarios(entries: Sequence[Mapping]) -> tuple[str, ...]:
    """The scenarios in which at least one of ``entries`` (a saved result's ``trials``: ``trial``,
    ``values``, ``per_scenario``) keeps the payload in view in every flight (:data:`SELECTION_RULE`),
    in the order of the first entry's scenarios."""
    if not entries:
        return ()
    scen = list(entries[0]["per_scenario"])
    return tuple(sc for sc in scen if any(e["per_scenario"][sc]["neg_min_h_m2"] <= 0 for e in entries))


def left_view(entry: Mapping, scenarios: Sequence[str]) -> int:
    """In how many of ``scenarios`` the trial ``entry`` leaves the view in some flight (a NaN counts
    as leaving it, as a failed flight does)."""
    return sum(1 for sc in scenarios if not entry["per_scenario"][sc]["neg_min_h_m2"] <= 0)


def select(entries: Sequence[Mapping], attainable: Sequence[str] | None = None) -> Mapping:
    """The trial :data:`SELECTION_RULE` chooses out of ``entries`` (a saved result's ``trials``, or
    the same fields built from optuna's trials by :func:`eshpc.study.tuning.tuning_document`);
    ``attainable``: their :func:`attainable_scenarios`, when the caller has them already."""
    if not entries:
        raise ValueError("no finished trial to choose from")
    att = attainable_scenarios(entries) if attainable is None else attainable

    def key(e):
        rmse = float(e["values"]["payload_rmse_m"])
        return (left_view(e, att), rmse if math.isfinite(rmse) else math.inf, e["trial"])
    return min(entries, key=key)


def select_previous(front: Sequence[Mapping]) -> Mapping:
    """The trial :data:`PREVIOUS_SELECTION_RULE` chose out of a saved Pareto front."""
    if not front:
        raise ValueError("no finished trial to choose from")
    v = lambda e: (e["values"]["payload_rmse_m"], e["values"]["neg_min_h_m2"])  # noqa: E731
    safe = [e for e in front if v(e)[1] <= 0]
    if safe:
        return min(safe, key=lambda e: (v(e)[0], e["trial"]))
    return min(front, key=lambda e: (v(e)[1], v(e)[0], e["trial"]))


def _front_place(front: Sequence[Mapping], trial: int) -> tuple[int | None, str | None]:
    order = sorted(front, key=lambda e: (e["values"]["payload_rmse_m"], e["trial"]))
    rank = next((i + 1 for i, e in enumerate(order) if e["trial"] == trial), None)
    if rank is None:
        return None, None
    return rank, "lowest RMSE" if rank == 1 else "highest RMSE" if rank == len(order) else "between"


def selection_summary(doc: Mapping) -> dict:
    """What :data:`SELECTION_RULE` did in a saved result ``doc`` (:func:`load_tuning`), beside what
    :data:`PREVIOUS_SELECTION_RULE` did: ``attainable`` and ``unattainable`` (the scenarios where some
    trial keeps the payload in view, and where none does), ``front`` (the Pareto front's size),
    ``trial``, ``rmse_rank`` and ``end`` (the chosen trial, its place on the front by payload RMSE,
    1 = the lowest, and ``"lowest RMSE"``, ``"highest RMSE"`` or ``"between"``; None off the front),
    and ``previous_trial``, ``previous_rank``, ``previous_end`` for the previous rule."""
    rows = trial_entries(doc)
    front = doc["pareto_front"]
    att = attainable_scenarios(rows)
    chosen = select(rows)["trial"]
    prev = select_previous(front)["trial"]
    rank, end = _front_place(front, chosen)
    prank, pend = _front_place(front, prev)
    return {"attainable": list(att), "unattainable": [sc for sc in rows[0]["per_scenario"] if sc not in att],
            "front": len(front), "trial": chosen, "rmse_rank": rank, "end": end,
            "previous_trial": prev, "previous_rank": prank, "previous_end": pend}


def reselected(doc: Mapping) -> dict:
    """``doc`` (a saved result, :func:`load_tuning`) with its configuration chosen again by
    :data:`SELECTION_RULE` from its own saved trials, without flying anything. The chosen trial's
    parameters must be saved, i.e. it must lie on the saved Pareto front (otherwise: ValueError,
    rerun the study's ``tune`` command, which saves them). The earlier choice is kept under
    ``reselection`` (``previous_rule``, ``previous_trial``)."""
    rows = trial_entries(doc)
    trial = select(rows)["trial"]
    entry = next((e for e in doc["pareto_front"] if e["trial"] == trial), None)
    if entry is None:
        raise ValueError(f"trial {trial}, chosen by the selection rule, is not on the saved Pareto front, so its "
                         "parameters are not saved; rerun the study's 'python -m eshpc tune' command")
    out = dict(doc)
    space = doc.get("space", "record")
    out["chosen"] = {**entry, "mpc_config": config_from_params(doc["controller"], entry["params"], space).to_dict()}
    if doc.get("selection_rule") != SELECTION_RULE:
        out["reselection"] = {"previous_rule": doc.get("selection_rule"), "previous_trial": doc["chosen"]["trial"]}
    out["selection_rule"] = SELECTION_RULE
    return out


def load_tuned_config(path: Path | str) -> MpcConfig:
    """The chosen :class:`~eshpc.control.mpc.MpcConfig` of a saved tuning result (checked by
    :func:`load_tuning`); fly it with ``controller_options={"cfg": cfg}`` and the result's
    ``controller``."""
    doc = load_tuning(path)
    try:
        return config_from_params(doc["controller"], doc["chosen"]["params"], doc.get("space", "record"))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


# -- which configuration a flight flies ------------------------------------------------------

def study_config(space: str, seed: int) -> str:
    """The name of the configuration the ``space`` studies (:data:`STUDY_SEEDS`) of sampler seed ``seed``
    chose: ``<space>-s<seed>``."""
    if space not in STUDY_SEEDS:
        raise ValueError(f"no seeded tuning studies in space {space!r}; the seeded spaces are {', '.join(STUDY_SEEDS)}")
    if seed in STUDY_SEEDS[space] and not isinstance(seed, bool):
        return f"{space}-s{seed}"
    raise ValueError(f"no {space}-space study seed {seed!r}; the studies' seeds are {list(STUDY_SEEDS[space])}")


def wide_config(seed: int) -> str:
    """The name of the configuration the wide-space studies of sampler seed ``seed`` chose (``wide-s<seed>``)."""
    return study_config("wide", seed)


def config_name(config: str) -> str:
    """``config`` checked against :data:`CONFIGS`; raises ValueError listing the valid names."""
    if not isinstance(config, str) or config not in CONFIGS:
        raise ValueError(f"unknown configuration {config!r}; valid: {', '.join(CONFIGS)}")
    return config


def study_of(config: str) -> tuple[str, int] | None:
    """(space, sampler seed) of a ``<space>-s<k>`` configuration, None for ``tuned`` and ``default``."""
    config_name(config)
    return next(((sp, k) for sp, seeds in STUDY_SEEDS.items() for k in seeds if study_config(sp, k) == config), None)


def wide_seed_of(config: str) -> int | None:
    """The sampler seed of a ``wide-s<k>`` configuration, None for any other."""
    study = study_of(config)
    return study[1] if study is not None and study[0] == "wide" else None


def tuned_config_path(controller: str, seed: int | None = None, space: str = "wide") -> Path:
    """Where the committed tuned configuration of ``controller`` lives (package data): the record
    space's study, or with ``seed`` the ``space`` study (:data:`STUDY_SEEDS`) of that sampler seed."""
    data = Path(__file__).resolve().parents[1] / "data"
    if seed is None:
        return data / f"tuned-{controller}.json"
    study_config(space, seed)
    return data / f"tuning-{space}" / f"tuned-{controller}-s{seed}.json"


def committed_seeds(space: str) -> tuple[int, ...]:
    """The sampler seeds of ``space`` (:data:`STUDY_SEEDS`) whose studies are committed for both
    controllers (a study not yet run has no file)."""
    if space not in STUDY_SEEDS:
        raise ValueError(f"no seeded tuning studies in space {space!r}; the seeded spaces are {', '.join(STUDY_SEEDS)}")
    return tuple(k for k in STUDY_SEEDS[space] if all(tuned_config_path(c, k, space).is_file() for c in CONTROLLERS))


_SPACE_WORDS = {"wide": "wide-space", "horizon": "horizon-space (N and dt tuned too)"}

#: the configurations an MPC can fly, by name (``--config`` on the command line, ``config=`` of
#: :func:`eshpc.study.flights.fly` and of the experiments); Table I's variants of the same names
#: fly the same configurations. A seeded study's name is here once it is committed for both
#: controllers (:func:`committed_seeds`): a name always flies something
CONFIGS = {
    "tuned": "the configuration the committed equal-budget tuning chose (eshpc/data/tuned-<controller>.json)",
    "default": "the hand-set configuration of record (MpcConfig())",
    **{study_config(sp, k): f"what the {_SPACE_WORDS[sp]} tuning study with sampler seed {k} chose "
                            f"(eshpc/data/tuning-{sp}/tuned-<controller>-s{k}.json)"
       for sp in STUDY_SEEDS for k in committed_seeds(sp)},
}
#: what every flight flies unless it says otherwise: the same controller everywhere
DEFAULT_CONFIG = "tuned"


def tuned_config(controller: str, seed: int | None = None, space: str = "wide") -> MpcConfig:
    """The :class:`~eshpc.control.mpc.MpcConfig` the committed tuning study chose for ``controller``
    (the record space's, or with ``seed`` the ``space`` study of that sampler seed)."""
    path = tuned_config_path(controller, seed, space)
    if not path.is_file():
        how = "" if seed is None else f" --space {space} --seed {seed}"
        raise ValueError(f"no tuned configuration for {controller} at {path}; run "
                         f"'python -m eshpc tune --controller {controller}{how} --out {path}' (README, Tuning)")
    return load_tuned_config(path)


def mpc_config(controller: str, config: str = DEFAULT_CONFIG) -> MpcConfig | None:
    """The :class:`~eshpc.control.mpc.MpcConfig` that ``controller`` flies under the name ``config``
    (:data:`CONFIGS`); None for a controller that is not an MPC (the geometric controller has none)."""
    config_name(config)
    if controller not in CONTROLLERS:
        return None
    if config == "default":
        return MpcConfig()
    study = study_of(config)
    return tuned_config(controller) if study is None else tuned_config(controller, study[1], study[0])
