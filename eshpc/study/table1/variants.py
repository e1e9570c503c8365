"""Table I's variants: one departure each from the configuration of record (a choice the paper
leaves open, or the committed tuning), and which of them are the same flight as another.

The paper fixes neither the controllers' weights nor several details of its scenarios; each
variant changes one of them (:data:`VARIANTS`), so the chapter *Simulation study* can show how
much each choice moves the comparison. :func:`flown_trial` maps a variant that changes nothing
for a controller and scenario to the default flight, which is then flown once.
"""

from __future__ import annotations

from dataclasses import replace

from eshpc.control.lyapunov import LoopBandwidths, clf_gains_for
from eshpc.control.mpc import MpcConfig
from eshpc.control.perception import PerceptionBarrier, default_barrier
from eshpc.params import SystemParams
from eshpc.study.scenarios import Trial
from eshpc.study.tuned import STUDY_SEEDS, committed_seeds, study_config, study_of, tuned_config, tuned_config_path, wide_config

__all__ = ["VARIANTS", "TUNED_VARIANTS", "variant_options", "LADDER", "study_variant", "wide_variant",
           "DISTURBANCE_VARIANTS",
           "flown_trial", "SLACK_PUSH_N", "SLACK_PUSH_S"]

#: the slack variant's push: straight up on the payload, above its weight m_L g = 1.01 N
SLACK_PUSH_N, SLACK_PUSH_S = 1.5, 0.2


#: Departures from the configuration of record, for investigating where the reproduction and the
#: paper disagree (the chapter *Simulation study*). Each is one change; none is the default.
VARIANTS = {
    "default": "the configuration of record",
    "true-state": "fly on the true state instead of the onboard estimate",
    "horizon-N40": "MPC horizon N = 40 (0.8 s) instead of 20 (0.4 s)",
    "horizon-N10-1s": "N = 10 steps of 0.1 s (1 s), like the group's acados payload MPC",
    "force-0.5N": "the lower end of the paper's force range: 0.5 N instead of 0.6 N",
    "force-0.7N": "the upper end of the paper's force range: 0.7 N instead of 0.6 N",
    "force-on-quadrotor": "the step force acts on the quadrotor instead of the payload",
    "payload-loop-x2": "ES-CLF payload gains from a payload loop twice as fast (ω_load = 4.4 rad/s)",
    "payload-loop-x4": "ES-CLF payload gains from a payload loop four times as fast (ω_load = 8.8 rad/s)",
    "no-cbf": "CBF slack penalties ~0 (10⁻⁶): the barrier switched off, only the ES-CLF parts remain",
    "no-clf-constraint": "CLF slack penalties ~0 (10⁻⁸): the decay constraint switched off, the ES-CLF cost kept",
    "light-inputs": "ES-HPC-MPC's input weights ÷ 100: the ES-CLF cost dominates the input regularisation",
    "hard-cbf": "CBF slack penalties ×100 (10², 10²): the barrier nearly hard",
    "cbf-first-node": "the CBF row only at the first predicted node (a safety filter) instead of all N",
    "cbf-alpha-1": "CBF rate α = 1 1/s (the development code's) instead of 20: it does not admit the fast references",
    "barrier-cylinder": "the paper's literal K = diag(κ_x, κ_y, 0): a cylinder that ignores the depth",
    "barrier-dev-code": "the development code's barrier: a circle, r_max = 0.30 m, K = diag(1, 1, 0), α = 1",
    "cost-only": "ES-HPC-MPC with the ES-CLF cost alone: CLF and CBF slacks ~0, both constraints switched off",
    "push-up-slack": "the force scenario's push straight up (world +z) at 1.5 N for 0.2 s: above m_L g, and above the m_L g (1 + m_L/m_Q) that slackens the cable with the thrust held",
}


#: The tuned configurations: Table I's protocol flies ``tuned`` (the record search space); each
#: ``<space>-s<k>`` flies what that space's study with sampler seed k chose (``STUDY_SEEDS``: the wide
#: space, and the horizon space, which tunes N and dt too), once it is committed for both MPCs.
#: They are not single departures from the record, so the ablation leaves them out.
TUNED_VARIANTS = {
    "tuned": "each MPC flies the configuration its equal-budget tuning study chose (eshpc/data/tuned-*.json)",
    **{study_config(sp, k): f"each MPC flies the configuration its {sp}-space tuning study with sampler seed {k} chose "
                            f"(eshpc/data/tuning-{sp}/tuned-*-s{k}.json)" for sp in STUDY_SEEDS for k in committed_seeds(sp)},
}
VARIANTS.update(TUNED_VARIANTS)


def study_variant(space: str, seed: int) -> str:
    """The Table I variant that flies the ``space`` studies of sampler seed ``seed``."""
    return study_config(space, seed)  # the name eshpc.study.tuned.CONFIGS gives it


def wide_variant(seed: int) -> str:
    """The Table I variant that flies the wide-space studies of sampler seed ``seed``."""
    return wide_config(seed)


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
    elif variant in TUNED_VARIANTS and controller in ("es-hpc-mpc", "baseline"):
        study = study_of(variant)  # None for "tuned": the record space's
        cfg = tuned_config(controller) if study is None else tuned_config(controller, study[1], study[0])
    elif variant == "cbf-alpha-1" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=replace(default_barrier(SystemParams()), alpha=1.0))
    elif variant == "barrier-cylinder" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=default_barrier(SystemParams(), cone=False))
    elif variant == "barrier-dev-code" and controller == "es-hpc-mpc":
        cfg = MpcConfig(barrier=PerceptionBarrier(r_max=0.30, kappa_x=1.0, kappa_y=1.0, alpha=1.0))
    # named even when it is the configuration of record: fly() would otherwise fly the tuned one
    return fly_kw, {"verbose": False, "cfg": MpcConfig() if cfg is None else cfg}


#: the ablation ladder of ES-HPC-MPC: each rung adds one ingredient (variant, label)
LADDER = (("cost-only", "ES-CLF cost only"), ("no-cbf", "+ CLF rows"), ("no-clf-constraint", "cost + CBF rows"),
          ("default", "full (cost + CLF + CBF)"))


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
    if opts["cfg"] != MpcConfig():  # a configuration of its own
        return trial
    if not fly_kw:
        return replace(trial, variant="default")
    if set(fly_kw) == {"state"}:
        return replace(trial, variant="default", state=fly_kw["state"])
    return trial
