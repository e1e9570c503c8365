"""Why ES-HPC-MPC's payload swing does not die out after a push at hover (issue #32, item 3).

Three kinds of evidence, along the hover push of :func:`eshpc.study.experiments.hover_push`:

* the **swing energy** (:func:`swing_energy`): the payload's kinetic energy relative to the
  vehicle plus the pendulum's potential energy, ``1/2 m_L |v_L - v_Q|^2 + m_L g l (1 - cos theta)``,
  and the rate at which it decays after the push (:func:`energy_decay_rate`);
* the **attitude the vehicle takes against the one damping needs** (:func:`tilt_gaps`): the angle
  between the vehicle's thrust axis and the flat reference's (what the paper's V_q measures), and
  between it and the thrust axis that the geometric force law commands
  (:func:`eshpc.control.clf_variants.commanded_attitude_expr`, whose payload and cable loops damp
  the swing);
* an **ablation** (:data:`ABLATIONS`): the same flight with one ingredient of ES-HPC-MPC removed or
  rescaled at a time (its CBF row, its CLF row, both, the weight of the ES-CLF cost against the
  input weight), each over rounding twins, with the activity of each row
  (:func:`eshpc.study.metrics.flight_summary`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Iterable

import casadi as ca
import numpy as np

from eshpc.control.clf_variants import commanded_attitude_expr
from eshpc.control.mpc import MpcConfig
from eshpc.control.payload_geometric import GeometricGains
from eshpc.model.so3 import quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.reference.trajectories import Hover
from eshpc.runmode import fast_or_full
from eshpc.sim.disturbances import StepForce
from eshpc.state import NR, NX, X
from eshpc.study.experiments import late_swing_deg, swing_angle_deg
from eshpc.study.flights import fly
from eshpc.study.metrics import clf_series, flight_summary
from eshpc.study.parallel import map_flights
from eshpc.study.tuned import STUDY_SEEDS, committed_seeds, mpc_config, study_config
from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from eshpc.reference.flatness import FlatReference
    from eshpc.sim.record import Record
    from eshpc.study.trial_store import TrialStore

__all__ = ["PUSH", "ABLATIONS", "TUNED_ABLATIONS", "swing_energy", "energy_decay_rate", "tilt_gaps", "cost_terms", "ablation_flight", "swing_flight",
           "swing_study"]

#: the push of the hover experiment: (start, end) [s], 0.6 N on the payload along +x
PUSH = (1.0, 1.5)

#: name -> (controller, the configuration it starts from (:data:`eshpc.study.tuned.CONFIGS`), MpcConfig
#: overrides, solver options): ES-HPC-MPC of record with one of its ingredients removed or rescaled,
#: the baseline of record, and every tuned configuration the book flies (the record space's and the
#: committed studies of the wide and the horizon space, each sampler seed, both controllers), so that the hover push's swing of each is
#: measured the same way. "ES-CLF cost xK" multiplies the running and terminal V
#: (``clf_cost_scale``) and so divides the relative weight of the inputs and of both slack
#: penalties by K; "input weight /10" divides only the inputs'
ABLATIONS = {
    "ES-HPC-MPC of record": ("es-hpc-mpc", "default", {}, {}),
    "without the CBF row": ("es-hpc-mpc", "default", {}, {"constrain_cbf": False}),
    "without the CLF row": ("es-hpc-mpc", "default", {}, {"constrain_clf": False}),
    "without both rows": ("es-hpc-mpc", "default", {}, {"constrain_clf": False, "constrain_cbf": False}),
    "without both rows, input weight /10": ("es-hpc-mpc", "default",
                                            {"input_weight": tuple(w / 10 for w in MpcConfig().input_weight)},
                                            {"constrain_clf": False, "constrain_cbf": False}),
    "input weight /10": ("es-hpc-mpc", "default", {"input_weight": tuple(w / 10 for w in MpcConfig().input_weight)}, {}),
    "ES-CLF cost x10": ("es-hpc-mpc", "default", {"clf_cost_scale": 10.0}, {}),
    "ES-CLF cost x100": ("es-hpc-mpc", "default", {"clf_cost_scale": 100.0}, {}),
    "CLF row enforced at node 0": ("es-hpc-mpc", "default", {"clf_slack": (1e3, MpcConfig().clf_slack[1]), "clf_nodes": 1}, {}),
    "baseline (HPA-MPC)": ("baseline", "default", {}, {}),
    **{f"{label}, {config}": (controller, config, {}, {})
       for config in ("tuned", *(study_config(sp, k) for sp in STUDY_SEEDS for k in committed_seeds(sp)))
       for controller, label in (("es-hpc-mpc", "ES-HPC-MPC"), ("baseline", "baseline"))},
}
#: the rows of :data:`ABLATIONS` that are a committed tuned configuration, flown as it is
TUNED_ABLATIONS = tuple(a for a, (_, config, overrides, options) in ABLATIONS.items()
                        if config != "default" and not overrides and not options)


def swing_energy(record: Record, params: SystemParams = SystemParams()) -> np.ndarray:
    """The swing's energy [J] at each sample: ``1/2 m_L |v_L - v_Q|^2 + m_L g l (1 - cos theta)``,
    theta the cable's angle from the vertical. Zero for a payload hanging still under the vehicle."""
    v_rel = record.x[:, X.vL] - record.x[:, X.vQ]
    theta = np.deg2rad(swing_angle_deg(record))
    return 0.5 * params.m_L * np.sum(v_rel**2, axis=1) + params.m_L * params.g * params.l * (1 - np.cos(theta))


def energy_decay_rate(t: np.ndarray, energy: np.ndarray, after: float) -> float:
    """The least-squares slope [1/s] of ``log E`` over the samples at ``t >= after``: negative when the
    swing's energy decays (E ~ exp(slope t)), about zero when it does not; NaN for fewer than two
    samples with E > 0."""
    sel = (np.asarray(t) >= after) & (np.asarray(energy) > 0)
    if sel.sum() < 2:
        return math.nan
    return float(np.polyfit(np.asarray(t)[sel], np.log(np.asarray(energy)[sel]), 1)[0])


def tilt_gaps(record: Record, reference: FlatReference, params: SystemParams = SystemParams(),
              gains: GeometricGains = GeometricGains()) -> dict:
    """Per sample, the angle [deg] between the vehicle's thrust axis b3 and (``flat``) the flat
    reference's b3_d, (``commanded``) the b3_c the geometric force law commands at that state, and
    (``commanded_tilt``) the angle of b3_c from the flat b3_d: the tilt damping would need."""
    x, r, rd, s = ca.SX.sym("x", NX), ca.SX.sym("r", NR), ca.SX.sym("r_dot", NR), ca.SX.sym("s")
    fn = ca.Function("b3c", [x, r, rd, s], [commanded_attitude_expr(params, gains, x, r, rd, s)[:, 2]])
    K = len(record)
    tab = reference.table(record.t)
    b3c = np.asarray(fn.map(K)(record.x.T, tab["r"].T, tab["r_dot"].T,
                               np.asarray(record.s, float)[None, :])).T
    b3 = quat_to_rot_np(record.x[:, X.q])[:, :, 2]
    b3d = quat_to_rot_np(tab["r"][:, X.q])[:, :, 2]

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))

    return {"t": record.t, "flat": angle(b3, b3d), "commanded": angle(b3, b3c), "commanded_tilt": angle(b3c, b3d)}


def ablation_flight(name: str, twin: int = 0, duration: float | None = None) -> tuple[Record, FlatReference]:
    """Fly the hover push with ablation ``name`` (:data:`ABLATIONS`: a configuration, changed or as
    it is) as rounding twin ``twin``, for ``duration`` s (default 10 s, FAST 6 s), on the true state."""
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r}; valid: {', '.join(ABLATIONS)}")
    controller, config, overrides, options = ABLATIONS[name]
    cfg = replace(mpc_config(controller, config), **overrides)
    duration = fast_or_full(6.0, 10.0) if duration is None else float(duration)
    return fly(controller, Hover(position=(0.0, 0.0, 1.0), duration=duration),
               disturbance=[StepForce(0.6, (1.0, 0.0, 0.0), start=PUSH[0], duration=PUSH[1] - PUSH[0])],
               controller_options={"cfg": cfg, "verbose": False, **options}, twin=twin)


def swing_flight(spec: dict) -> dict:
    """One flight of :func:`swing_study` as a JSON dict (module level: it runs in worker
    processes): the late swing [deg] (:func:`~eshpc.study.experiments.late_swing_deg`), the energy's
    decay rate after the push [1/s], the median tilt gaps after the push [deg], the rows' activity
    and the flight's RMSE; ``error`` if it raised."""
    try:
        rec, ref = ablation_flight(spec["ablation"], spec["twin"], spec["duration"])
        summ = flight_summary(rec, ref)
        E = swing_energy(rec)
        tg = tilt_gaps(rec, ref)
        after = rec.t >= PUSH[1]
        return {**spec, "late_swing_deg": late_swing_deg(rec), "energy_decay_per_s": energy_decay_rate(rec.t, E, PUSH[1]),
                "energy_at_end_J": float(E[-1]),
                "tilt_from_flat_deg": float(np.median(tg["flat"][after])),
                "tilt_from_commanded_deg": float(np.median(tg["commanded"][after])),
                "commanded_tilt_deg": float(np.median(tg["commanded_tilt"][after])),
                **{k: summ[k] for k in ("payload_rmse_m", "clf_active_share", "cbf_active_share", "mean_slack_clf",
                                        "mean_slack_cbf", "fallbacks")}}
    except Exception as exc:  # noqa: BLE001 - a flight that fails is a result of the study
        return {**spec, "error": f"{type(exc).__name__}: {exc}"}


def swing_study(ablations: Iterable[str] = tuple(ABLATIONS), twins: Iterable[int] = (0,), *,
                duration: float | None = None, jobs: int = 1, store: TrialStore | None = None,
                progress: bool = False) -> list[dict]:
    """:func:`swing_flight` for every ablation and twin, ``jobs`` at a time, each finished flight kept
    in ``store`` and reused."""
    duration = fast_or_full(6.0, 10.0) if duration is None else float(duration)
    specs = []
    for a in ablations:
        if a not in ABLATIONS:
            raise ValueError(f"unknown ablation {a!r}; valid: {', '.join(ABLATIONS)}")
        specs += [{"ablation": a, "twin": int(k), "duration": duration} for k in twins]
    return map_flights(swing_flight, specs, jobs=check_jobs(jobs), store=store, progress=progress, desc="swing")


def cost_terms(record: Record, reference: FlatReference, cfg: MpcConfig = MpcConfig(),
               params: SystemParams = SystemParams()) -> dict:
    """What each term of ES-HPC-MPC's objective weighs at each control step of a flight, as the
    node-0 stage of its OCP counts them (:mod:`eshpc.control.mpc.ocp`): the ES-CLF cost's blocks
    ``dt scale V_xQ``, ``dt scale V_q``, ``dt scale s V_xL``, the input cost
    ``dt/2 (u - u_ref)^T R (u - u_ref)`` of the applied input, and the slack penalties of the CLF row at
    node 0 and the CBF row at node 1 (``rho_1 delta + rho_2 delta^2 / 2``, NaN at a step without
    them). Returns the control times ``t`` and one array per term."""
    c = record.controller
    tc = np.asarray(c["t"], float)
    k = np.clip(np.searchsorted(record.t, tc), 0, len(record) - 1)
    series = clf_series(record, reference, params, cfg.gains)
    scale = cfg.dt * cfg.clf_cost_scale
    s = np.asarray(record.s, float)[k]
    du = record.u[np.clip(np.searchsorted(record.t, tc, side="right") - 1, 0, len(record) - 1)] - reference.table(tc)["u"]
    R = np.asarray(cfg.input_weight, float)
    out = {"t": tc, "V_xQ": scale * series["V_xQ"][k], "V_q": scale * series["V_q"][k],
           "V_xL": scale * s * series["V_xL"][k], "input": 0.5 * cfg.dt * np.sum(R * du**2, axis=1)}
    for row, node, (lin, quad) in (("clf", "0", cfg.clf_slack), ("cbf", "1", cfg.cbf_slack)):
        d = np.asarray(c.get(f"slack_{row}{node}", np.full(len(tc), np.nan)), float)
        out[f"{row}_slack"] = lin * d + 0.5 * quad * d**2
    return out
