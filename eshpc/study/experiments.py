"""The paper's experiments (Section VI), as functions that fly them and return the flights.

* :func:`lissajous_disturbance` - the simulation figure: Lissajous up to 2.4 m/s, a 0.6 N
  step force on the payload for 0.5 s; ES-HPC-MPC against the baseline.
* :func:`line_with_pushes` - robot experiment VI-C1: a straight line up to 2.0 m/s while
  the payload is pushed upward (the cable goes slack and snaps taut again).
* :func:`infeasible_step` - robot experiment VI-C2: 1.5 m in 1.5 s; ES-HPC-MPC with the
  aspect-ratio barrier K against the same controller with a symmetric K (the ablation).
* :func:`payload_manipulation` - robot experiment VI-C3: hover while a gripper grasps the
  payload and moves it in all three directions.

Every flight runs on the onboard estimator by default (``state='estimated'``), as on the
robot. In FAST mode (``ESHPC_FAST=1``) the flights are shortened where that keeps the
experiment's point (the disturbance still happens); the full durations are the defaults.
The choices the paper does not state (push strength and timing, gripper path, step
direction) are the documented defaults of each function. With ``store`` (a
:class:`~eshpc.study.trial_store.TrialStore`) each flight's record is kept under a key of everything
the flight is given and the package's code hash, and read back instead of flown again.

Every function flies the MPCs in their configuration ``config`` (:data:`eshpc.study.tuned.CONFIGS`;
default ``"tuned"``, the committed tuned configurations that Table I flies; ``"default"`` the
hand-set configuration of record) and rounding twin ``twin`` of its flights (default ``$ESHPC_TWIN``, 0: the
flights themselves) and, with ``sensitivity`` (the default), the next twin as well: each flight's
summary then says the largest distance between the two payloads over the flight (``twin_gap_m``) and when they part
(``twin_parted_s``), and ``chaotic`` marks a flight whose outcome rounding can change
(:mod:`eshpc.study.twins`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eshpc.atomic import write_text
from eshpc.validate import state_kind
from eshpc.study.metrics import cbf_series, clf_series, flight_summary
from eshpc.study.twins import PARTED_M
from eshpc.model.camera import CameraIntrinsics, render_payload_image
from eshpc.runmode import fast_or_full
from eshpc.sim.disturbances import PayloadMotion, StepForce
from eshpc.reference.flatness import FlatReference, flat_reference
from eshpc.study.flights import fly
from eshpc.study.tuned import DEFAULT_CONFIG, config_name, mpc_config
from eshpc.study.twins import TwinOutcome, twin_gap, twins_of
from eshpc.numerics import twin_index
from eshpc.control.mpc import MpcConfig
from eshpc.model.so3 import quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.control.perception import PerceptionBarrier, default_barrier
from eshpc.sim.provenance import environment_info
from eshpc.sim.record import Record
from eshpc.state import X
from eshpc.reference.trajectories import Hover, Lissajous, PointToPoint, StraightLine
from eshpc.model.camera import project

if TYPE_CHECKING:
    from eshpc.study.trial_store import TrialStore
    from collections.abc import Iterable, Sequence

    from numpy.typing import ArrayLike

__all__ = ["ExperimentFlight", "Experiment", "readable_distance", "lissajous_disturbance", "line_with_pushes", "infeasible_step",
           "payload_manipulation", "symmetric_barrier", "camera_images", "heading_deg",
           "robot_verdicts", "step_numbers", "yaw_verdict", "tilt_deg", "hover_push", "hover_push_over_twins", "swing_angle_deg", "late_swing_deg",
           "EXPERIMENTS"]

LABELS = {"es-hpc-mpc": "ES-HPC-MPC", "baseline": "baseline (HPA-MPC)", "geometric": "geometric"}


@dataclass
class ExperimentFlight:
    """One flight of an experiment with what it is judged by (the closed loop in progress is
    :class:`eshpc.sim.runner.Flight`; this is its finished record, reference, barrier, summary)."""

    label: str
    controller: str
    record: Record
    reference: FlatReference
    barrier: PerceptionBarrier
    summary: dict = field(default_factory=dict)
    twin: Record | None = None  #: the record of the flight's next rounding twin (None: not flown)

    def clf(self) -> dict:
        """ES-CLF series along the flight (:func:`eshpc.study.metrics.clf_series`) with the MPC's
        gains: the V that ES-HPC-MPC enforces, evaluated on any controller's flight."""
        return clf_series(self.record, self.reference, gains=MpcConfig().gains)

    def cbf(self) -> dict:
        """Barrier h(x) along the flight, for this flight's K."""
        return cbf_series(self.record, self.reference.params, self.barrier)

    def payload_error(self) -> np.ndarray:
        """Payload position error x_L - x_L,d (K, 3) [m]."""
        return self.record.x[:, X.xL] - self.reference.payload_positions(self.record.t)

    def payload_velocity_error(self) -> np.ndarray:
        """Payload velocity error v_L - v_L,d (K, 3) [m/s]."""
        ref = self.reference.table(self.record.t)["r"][:, 3:6]
        return self.record.x[:, X.vL] - ref


def readable_distance(x: float) -> str:
    """A distance [m] for a reader, in the unit that reads best: nm, µm, cm or m ("not measured"
    when it is not finite)."""
    if not np.isfinite(x):
        return "not measured"
    for scale, unit, limit in ((1e9, "nm", 1e-6), (1e6, "µm", 1e-3), (1e2, "cm", 1.0)):
        if abs(x) < limit:
            return f"{scale * x:.{0 if unit in ('nm', 'µm') else 1}f} {unit}"
    return f"{x:.2f} m"


@dataclass
class Experiment:
    """Flights of one experiment plus the settings that define it."""

    name: str
    title: str
    flights: dict
    settings: dict
    windows: list = field(default_factory=list)  # (start, end, label) of the disturbances [s]

    def table(self) -> list[dict]:
        """One row of numbers per flight (what the CLI saves as JSON; :meth:`reader_table` is the
        same for a page)."""
        rows = []
        for key, f in self.flights.items():
            s = f.summary
            rows.append({"flight": key, "controller": f.label, "payload RMSE [m]": round(s["payload_rmse_m"], 4),
                         "min h [m^2]": round(s["min_h"], 4), "h < 0 at some time": s["violation"],
                         "slack share": round(s["slack_share"], 3), "impacts": s["impacts"],
                         "QP fallbacks": s["fallbacks"], "median step [ms]": round(s["median_step_ms"], 2),
                         **({"twin gap [m]": float(f"{s['twin_gap_m']:.2g}"), "chaotic": s["chaotic"]}
                            if "twin_gap_m" in s else {})})
        return rows

    def reader_table(self) -> list[dict]:
        """:meth:`table` formatted for a reader: units in the headers, yes/no for the booleans,
        percentages, and the twin columns named for what they are (the largest distance between
        the twins' payloads over the flight; whether they part by more than ``PARTED_M``)."""
        rows = []
        for key, f in self.flights.items():
            s = f.summary
            rows.append({"controller": f.label, "payload RMSE [cm]": f"{100 * s['payload_rmse_m']:.1f}",
                         "smallest h [m²]": f"{s['min_h']:.4f}", "h < 0 at some time": "yes" if s["violation"] else "no",
                         "slack time": f"{s['slack_share']:.1%}", "impacts": s["impacts"],
                         "QP fallbacks": s["fallbacks"], "median step [ms]": f"{s['median_step_ms']:.2f}",
                         **({"largest twin gap": readable_distance(s["twin_gap_m"]),
                             f"chaotic (twins > {100 * PARTED_M:g} cm apart)": "yes" if s["chaotic"] else "no"}
                            if "twin_gap_m" in s else {})})
        return rows

    def twin_experiment(self) -> Experiment | None:
        """The same experiment made of every flight's rounding twin (None if any was not flown):
        what a machine that rounds differently could have shown. Its flights have no twins."""
        if any(f.twin is None for f in self.flights.values()):
            return None
        flights = {k: ExperimentFlight(f.label, f.controller, f.twin, f.reference, f.barrier,
                             flight_summary(f.twin, f.reference, f.reference.params, f.barrier))
                   for k, f in self.flights.items()}
        return Experiment(self.name, self.title, flights, {**self.settings, "twin_of": True}, list(self.windows))

    def save(self, directory: Path | str) -> Path:
        """Write each flight's record (``<name>_<flight>.npz``) and a JSON summary with the
        settings and provenance; returns the JSON path."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for key, f in self.flights.items():
            f.record.save(d / f"{self.name}_{key}.npz")
        out = d / f"{self.name}.json"
        write_text(out, json.dumps({"experiment": self.name, "title": self.title, "settings": self.settings,
                                    "windows": self.windows, "flights": {k: {"label": f.label, **f.summary}
                                                                          for k, f in self.flights.items()},
                                    "environment": environment_info()}, indent=2, default=str))
        return out


def symmetric_barrier(params: SystemParams = SystemParams(), alpha: float | None = None) -> PerceptionBarrier:
    """The ablation's barrier: K = diag(1, 1, 0), the circle inscribed in the default
    ellipse (same r_max, so the image's short half-extent bounds every direction), with the CBF
    rate ``alpha`` (default: the default barrier's)."""
    b = default_barrier(params)
    return PerceptionBarrier(r_max=b.r_max, kappa_x=1.0, kappa_y=1.0, alpha=b.alpha if alpha is None else alpha,
                             depth=b.depth)


def camera_images(record: Record, times: ArrayLike, intrinsics: CameraIntrinsics = CameraIntrinsics(),
                  scale: int = 4) -> list[np.ndarray]:
    """Simulated onboard camera images of the payload at ``times`` [s] (true positions)."""
    idx = np.clip(np.searchsorted(record.t, np.asarray(times, float)), 0, len(record) - 1)
    return [render_payload_image(intrinsics, record.x[k, X.xLC], scale=scale) for k in idx]


def _experiment_flight(key, controller, trajectory, *, barrier=None, cfg: MpcConfig | None = None,
                       config: str = DEFAULT_CONFIG, label: str | None = None, state="estimated", seed=0,
                       params=SystemParams(), progress=False, store: TrialStore | None = None, twin: int | None = None,
                       sensitivity: bool = True, **kw) -> tuple[str, ExperimentFlight]:
    """One flight of ``controller`` in its configuration ``config`` (:data:`eshpc.study.tuned.CONFIGS`)
    or in ``cfg``, with ``barrier`` in place of the configuration's when given, judged against its
    own barrier (the configuration's, else the default).
    With ``store``, its record is read back if this flight (everything :func:`fly` is given) was
    flown by this code before, else flown and kept (:meth:`TrialStore.put_record`).

    The flight is rounding twin ``twin`` (default ``$ESHPC_TWIN``); with ``sensitivity`` its next
    twin is flown too and the summary says how far the two end apart and when they part
    (:func:`eshpc.study.twins.twin_gap`: ``twin_gap_m``, ``twin_parted_s``, ``chaotic``)."""
    named = cfg is None and barrier is None  # flown as the configuration ``config`` itself (its name recorded)
    if cfg is None:
        cfg = mpc_config(controller, config) or MpcConfig()  # the geometric controller: judged by the default barrier
    if barrier is not None:
        cfg = replace(cfg, barrier=barrier)
    barrier = cfg.resolved_barrier(params)
    options = {"verbose": False} if named else {"verbose": False, "cfg": cfg}
    base = twin_index() if twin is None else int(twin)

    def flown(k: int):
        spec = {"controller": controller, "trajectory": trajectory, "cfg": cfg, "state": state, "seed": seed,
                "params": params, "twin": k, **kw}
        rec = store.get_record(spec) if store is not None else None
        if rec is None:
            rec, ref = fly(controller, trajectory, state=state, seed=seed, params=params, progress=progress,
                           controller_options=options, config=config, twin=k, **kw)
            if store is not None:
                store.put_record(spec, rec)
        else:
            ref = flat_reference(params, trajectory)  # what fly() builds for a Trajectory
        return rec, ref

    rec, ref = flown(base)
    summ = flight_summary(rec, ref, params, barrier)
    twin = flown(base + 1)[0] if sensitivity else None
    if twin is not None:
        summ.update(twin_gap(rec, twin))
    return key, ExperimentFlight(label or LABELS.get(controller, controller), controller, rec, ref, barrier, summ, twin)


def lissajous_disturbance(*, speed: float = 2.4, magnitude: float = 0.6, push_duration: float = 0.5,
                          duration: float | None = None, start: float | None = None, state: str = "estimated",
                          controllers: Sequence[str] = ("es-hpc-mpc", "baseline"), seed: int = 0,
                          progress: bool = False, store: TrialStore | None = None,
        twin: int | None = None, sensitivity: bool = True, config: str = DEFAULT_CONFIG) -> Experiment:
    """Section VI-B's figure: both controllers on a Lissajous with peak speed ``speed`` and a
    ``magnitude`` N step force on the payload along world +x from ``start`` for
    ``push_duration`` s (defaults: a 12 s flight, force at 6 s; FAST: 7 s, force at 3 s)."""
    state_kind(state)
    config_name(config)
    duration = fast_or_full(7.0, 12.0) if duration is None else duration
    start = fast_or_full(3.0, 6.0) if start is None else start
    traj = Lissajous(peak_speed=speed, duration=duration)
    push = [StepForce(magnitude, (1.0, 0.0, 0.0), start=start, duration=push_duration)]
    flights = dict(_experiment_flight(c, c, traj, disturbance=push, state=state, seed=seed, progress=progress,
                           store=store, twin=twin, sensitivity=sensitivity, config=config)
                   for c in controllers)
    return Experiment("lissajous_disturbance", f"Lissajous up to {speed} m/s, {magnitude} N step force for "
                      f"{push_duration} s", flights,
                      {"speed": speed, "magnitude": magnitude, "push_duration": push_duration, "duration": duration,
                       "start": start, "state": state, "seed": seed, "controllers": list(controllers), "config": config},
                      [(start, start + push_duration, f"{magnitude} N push")])


def line_with_pushes(*, max_speed: float = 2.0, push_times: Iterable[float] | None = None, push_force: float = 1.6,
                     push_duration: float = 0.15, state: str = "estimated",
                     controllers: Sequence[str] = ("es-hpc-mpc", "baseline"), seed: int = 0,
                     progress: bool = False, store: TrialStore | None = None,
        twin: int | None = None, sensitivity: bool = True, config: str = DEFAULT_CONFIG) -> Experiment:
    """Section VI-C1: a straight line along world x accelerating to ``max_speed`` m/s, with
    upward pushes of ``push_force`` N on the payload for ``push_duration`` s at ``push_times``
    (default 2.0 and 4.0 s: during the acceleration and the cruise). The payload weighs
    m_L g = 1.01 N, so a 1.6 N push lifts it at ~5.7 m/s^2: the cable goes slack for a few
    tenths of a second and snaps taut again with an inelastic impact."""
    state_kind(state)
    config_name(config)
    push_times = (2.0, 4.0) if push_times is None else tuple(push_times)
    traj = StraightLine(max_speed=max_speed, length=max(6.0, 3.2 * max_speed), duration=7.0)
    pushes = [StepForce(push_force, (0.0, 0.0, 1.0), start=t0, duration=push_duration) for t0 in push_times]
    flights = dict(_experiment_flight(c, c, traj, disturbance=pushes, state=state, seed=seed, progress=progress,
                           store=store, twin=twin, sensitivity=sensitivity, config=config)
                   for c in controllers)
    return Experiment("line_with_pushes", f"Straight line up to {max_speed} m/s with upward pushes on the payload",
                      flights, {"max_speed": max_speed, "push_times": list(push_times), "push_force": push_force,
                                "push_duration": push_duration, "state": state, "seed": seed, "config": config,
                                "controllers": list(controllers)},
                      [(t0, t0 + push_duration, "push") for t0 in push_times])


def infeasible_step(*, distance: float = 1.5, move_time: float = 1.5, state: str = "estimated", seed: int = 0,
                    include_baseline: bool = True, progress: bool = False, store: TrialStore | None = None,
        twin: int | None = None, sensitivity: bool = True, config: str = DEFAULT_CONFIG) -> Experiment:
    """Section VI-C2: a rest-to-rest move of ``distance`` m in ``move_time`` s along world x
    with the yaw reference fixed at 0, so the payload swings along the body x axis, which
    the downward camera sees along its *short* image axis (camera y = -body x). Flights:
    ES-HPC-MPC with the aspect-ratio K, ES-HPC-MPC with a symmetric K (the ablation), and
    (optionally) the baseline."""
    state_kind(state)
    config_name(config)
    traj = PointToPoint(distance=distance, move_time=move_time, t0=1.0, duration=fast_or_full(4.0, 5.0))
    p = SystemParams()
    aspect = (mpc_config("es-hpc-mpc", config)).resolved_barrier(p)  # the configuration's barrier, its CBF rate kept
    specs = [("aspect_K", "es-hpc-mpc", aspect, "ES-HPC-MPC, aspect-ratio K"),
             ("symmetric_K", "es-hpc-mpc", symmetric_barrier(p, alpha=aspect.alpha), "ES-HPC-MPC, symmetric K")]
    if include_baseline:
        specs.append(("baseline", "baseline", default_barrier(p), LABELS["baseline"]))
    flights = dict(_experiment_flight(key, c, traj, barrier=b, label=label, state=state, seed=seed, progress=progress,
                           store=store, twin=twin, sensitivity=sensitivity, config=config)
                   for key, c, b, label in specs)
    return Experiment("infeasible_step", f"{distance} m in {move_time} s", flights,
                      {"distance": distance, "move_time": move_time, "state": state, "seed": seed, "config": config,
                       "barriers": {k: b.to_dict() for k, _, b, _ in specs}},
                      [(1.0, 1.0 + move_time, "move")])


def payload_manipulation(*, offsets: Sequence[Sequence[float]] | None = None, state: str = "estimated",
                         controllers: Sequence[str] = ("es-hpc-mpc", "baseline"), seed: int = 0,
                         progress: bool = False, store: TrialStore | None = None,
        twin: int | None = None, sensitivity: bool = True, config: str = DEFAULT_CONFIG) -> Experiment:
    """Section VI-C3: hover at (0, 0, 1) m while a gripper grasps the payload at t = 1 s and
    moves it (minimum-jerk segments of 1.5 s, 1 s pauses) up by 0.25 m (the cable goes
    slack), then +0.3 m in x, +0.3 m in y, and back, and releases it."""
    state_kind(state)
    config_name(config)
    offsets = ((0.0, 0.0, 0.25), (0.3, 0.0, 0.25), (0.3, 0.3, 0.25), (0.0, 0.0, 0.0)) if offsets is None else offsets
    motion = PayloadMotion(offsets=offsets, grasp_time=1.0, segment_time=1.5, hold_time=1.0)
    duration = motion.release_time + 2.0
    traj = Hover(position=(0.0, 0.0, 1.0), duration=duration)
    flights = dict(_experiment_flight(c, c, traj, payload_motion=motion, state=state, seed=seed, progress=progress,
                           store=store, twin=twin, sensitivity=sensitivity, config=config)
                   for c in controllers)
    return Experiment("payload_manipulation", "Hover while a gripper moves the payload", flights,
                      {"motion": motion.to_dict(), "state": state, "seed": seed, "controllers": list(controllers),
                       "config": config},
                      [(motion.grasp_time, motion.release_time, "payload held")])


def hover_push(*, magnitude: float = 0.6, duration: float | None = None, state: str = "ideal", seed: int = 0,
               progress: bool = False, store: TrialStore | None = None,
        twin: int | None = None, sensitivity: bool = True, config: str = DEFAULT_CONFIG) -> Experiment:
    """A diagnostic, not a paper experiment: the Table I push (0.6 N on the payload along +x
    for 0.5 s, at t = 1 s) while hovering, for ES-HPC-MPC, ES-HPC-MPC without its barrier
    (CBF slack penalties ~0, the rest of its configuration ``config`` kept) and the baseline. Separates what the barrier does to the swing
    from what the moving reference does."""
    state_kind(state)
    config_name(config)
    duration = fast_or_full(6.0, 10.0) if duration is None else duration
    traj = Hover(position=(0.0, 0.0, 1.0), duration=duration)
    push = [StepForce(magnitude, (1.0, 0.0, 0.0), start=1.0, duration=0.5)]
    es = mpc_config("es-hpc-mpc", config)
    flights = dict(_experiment_flight(key, c, traj, cfg=cfg, label=label, disturbance=push, state=state, seed=seed,
                                      progress=progress, store=store, twin=twin, sensitivity=sensitivity)
                   for key, c, cfg, label in (("es-hpc-mpc", "es-hpc-mpc", es, "ES-HPC-MPC"),
                                              ("es-no-cbf", "es-hpc-mpc", replace(es, cbf_slack=(1e-6, 1e-6)),
                                               "ES-HPC-MPC without CBF"),
                                              ("baseline", "baseline", mpc_config("baseline", config),
                                               LABELS["baseline"])))
    return Experiment("hover_push", f"Hover, {magnitude} N push on the payload at 1 s", flights,
                      {"magnitude": magnitude, "duration": duration, "state": state, "seed": seed, "config": config},
                      [(1.0, 1.5, f"{magnitude} N push")])


def swing_angle_deg(record: Record) -> np.ndarray:
    """Angle between the cable and the vertical [deg] at each sample."""
    d = record.x[:, X.xL] - record.x[:, X.xQ]
    return np.degrees(np.arctan2(np.linalg.norm(d[:, :2], axis=1), -d[:, 2]))


def late_swing_deg(record: Record, last_s: float = 2.0) -> float:
    """The largest cable angle [deg] in the last ``last_s`` seconds of the flight: whether a swing
    has died out."""
    return float(swing_angle_deg(record)[record.t > record.t[-1] - last_s].max())


def hover_push_over_twins(n_twins: int = 8, *, last_s: float = 2.0, store: TrialStore | None = None,
                          **kwargs) -> tuple[Experiment, dict[str, TwinOutcome]]:
    """:func:`hover_push` flown as ``n_twins`` rounding twins (:func:`eshpc.study.twins.twins_of`):
    the first twin's experiment (with its sensitivity figures) and, per flight, the late swing
    (:func:`late_swing_deg`) over all twins. A claim about the swing is made of these
    distributions, since one ES-HPC-MPC flight's late swing is decided by rounding."""
    twins = twins_of(n_twins)
    first = hover_push(twin=twins[0], store=store, **kwargs)
    runs = [first, *(hover_push(twin=k, sensitivity=False, store=store, **kwargs) for k in twins[1:])]
    late = {key: TwinOutcome.of(f"late swing, {f.label} [deg]", twins,
                                [late_swing_deg(r.flights[key].record, last_s) for r in runs])
            for key, f in first.flights.items()}
    return first, late


#: experiment name -> the function that runs it (``python -m eshpc experiment NAME``)
EXPERIMENTS = {"lissajous_disturbance": lissajous_disturbance, "line_with_pushes": line_with_pushes,
               "infeasible_step": infeasible_step, "payload_manipulation": payload_manipulation,
               "hover_push": hover_push}


def _visible_share(f: ExperimentFlight, intrinsics: CameraIntrinsics = CameraIntrinsics()) -> float:
    """Share of samples at which the payload projects inside the image (true state)."""
    return float(np.mean([project(intrinsics, p)[1] for p in f.record.x[:, X.xLC]]))


def heading_deg(record: Record) -> np.ndarray:
    """Unwrapped heading of the body x axis projected on the ground [deg]."""
    b1 = quat_to_rot_np(record.x[:, X.q])[:, :, 0]  # the body x axis in the world frame
    return np.degrees(np.unwrap(np.arctan2(b1[:, 1], b1[:, 0])))


def _v(ok: bool, partly: bool = False) -> str:
    return "reproduced" if ok else ("partly" if partly else "not reproduced")


#: the infeasible-step yaw claim's rule [deg]: the vehicle must stay within TILT_UPRIGHT of upright
#: (body z from vertical) for "reproduced", within TILT_INVERTED (thrust above the horizon) for
#: "partly"; the heading must turn by HEADING_MIN at least, and by HEADING_MAX at most (more is a
#: spin, not a turn of the image's wide axis into the motion)
TILT_UPRIGHT, TILT_INVERTED, HEADING_MIN, HEADING_MAX = 60.0, 90.0, 30.0, 180.0


def tilt_deg(record: Record) -> np.ndarray:
    """Angle between the body z axis and the vertical [deg] at each sample."""
    q = record.x[:, X.q]
    return np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1)))


def step_numbers(f: ExperimentFlight) -> dict:
    """What the infeasible-step claims are judged by: largest tilt and heading change [deg], peak
    yaw rate [rad/s], least h, payload RMSE [m]."""
    return {"tilt": float(tilt_deg(f.record).max()), "heading": float(np.abs(heading_deg(f.record)).max()),
            "yaw_rate": float(np.abs(f.record.x[:, X.omega][:, 2]).max()), "min_h": float(f.cbf()["h"].min()),
            "rmse": float(f.summary["payload_rmse_m"]), "label": f.label}


def yaw_verdict(n: dict) -> str:
    """The infeasible-step yaw claim on :func:`step_numbers`: the heading turns (but does not spin)
    AND the vehicle stays upright."""
    if HEADING_MIN <= n["heading"] <= HEADING_MAX and n["tilt"] <= TILT_UPRIGHT:
        return "reproduced"
    if 10.0 <= n["heading"] <= HEADING_MAX and n["tilt"] <= TILT_INVERTED:
        return "partly"
    return "not reproduced"


def robot_verdicts(line: Experiment | None = None, step: Experiment | None = None,
                   manip: Experiment | None = None) -> list[dict]:
    """The claims of Section VI-C, each with a verdict computed from the flights by a fixed
    rule (stated in the claim's ``test`` column), and checked on the flights' rounding twins
    (:meth:`Experiment.twin_experiment`, where they were flown): a verdict the twins do not
    share is reported as ``chaotic`` with both outcomes (``twin_verdict``), never as the outcome
    of one flight. ``twin_checked`` says whether the twins were there to check it."""
    rows = _verdict_rows(line, step, manip)
    twins = [e.twin_experiment() if e is not None else None for e in (line, step, manip)]
    if any(e is not None and t is None for e, t in zip((line, step, manip), twins)):
        return [{**r, "twin_checked": False} for r in rows]
    twin_rows = _verdict_rows(*twins)
    out = []
    for r, tr in zip(rows, twin_rows):
        row = {**r, "twin_checked": True, "twin_verdict": tr["verdict"]}
        if tr["verdict"] != r["verdict"]:
            row["verdict"] = f"chaotic ({r['verdict']} / {tr['verdict']} in two rounding twins)"
            row["result"] = f"{r['result']}; its twin: {tr['result']}"
        out.append(row)
    return out


def _verdict_rows(line: Experiment | None, step: Experiment | None, manip: Experiment | None) -> list[dict]:
    """:func:`robot_verdicts` of one set of flights."""
    out = []
    if line is not None:
        f = line.flights["es-hpc-mpc"]
        V = f.clf()["V"]
        t = f.record.t
        settled = []
        for t0, t1, _ in line.windows:
            win = (t >= t0) & (t < t1 + 0.5)
            later = (t >= t1 + 1.5) & (t < t1 + 1.7)
            settled.append(bool(later.any() and V[later].max() < 0.25 * V[win].max()))
        h = f.cbf()["h"]
        slack = bool((f.record.s == 0).any()) and len(f.record.impacts()) > 0
        out.append({"experiment": "line with pushes", "claim": "stable through the slack-to-taut transitions",
                    "test": "V 1.5 s after each push below 25 % of its peak during it",
                    "result": f"{sum(settled)}/{len(settled)} pushes" + ("" if slack else " (no slack occurred)"),
                    "verdict": _v(all(settled) and slack, any(settled))})
        out.append({"experiment": "line with pushes", "claim": "the perception constraint is maintained",
                    "test": "min h >= 0 over the flight", "result": f"min h = {h.min():.4f} m²",
                    "verdict": _v(h.min() >= 0, h.min() > -0.01)})
        vis = _visible_share(f)
        out.append({"experiment": "line with pushes", "claim": "the camera images always contain the payload",
                    "test": "payload projects inside the 1280 x 720 image at every sample",
                    "result": f"{100 * vis:.1f} % of samples", "verdict": _v(vis == 1.0, vis > 0.95)})
    if step is not None:
        a, s = step_numbers(step.flights["aspect_K"]), step_numbers(step.flights["symmetric_K"])
        out.append({"experiment": "infeasible step", "claim": "the controller raises the yaw rate ω_z to turn the camera's "
                    "wide axis into the motion",
                    "test": f"heading change in [{HEADING_MIN:g}, {HEADING_MAX:g}] deg with the barrier's aspect-ratio shape matrix K "
                            f"(the image's ellipse) AND "
                            f"largest tilt <= {TILT_UPRIGHT:g} deg (partly: [10, {HEADING_MAX:g}] deg, tilt <= "
                            f"{TILT_INVERTED:g} deg)",
                    "result": f"peak yaw rate {a['yaw_rate']:.2f} rad/s, heading change {a['heading']:.0f} deg "
                              f"(round barrier, symmetric K: {s['heading']:.0f} deg), largest tilt {a['tilt']:.0f} deg",
                    "verdict": yaw_verdict(a)})
        a = step.flights["aspect_K"]
        h = a.cbf()["h"]
        below = (h < 0).sum() / a.record.metadata["plant_rate_hz"]
        out.append({"experiment": "infeasible step", "claim": "the perception constraint is met during the move",
                    "test": "min h >= 0 (barrier with the aspect-ratio K); partly: below 0 for less than 0.2 s",
                    "result": f"min h = {h.min():.4f} m², {1e3 * below:.0f} ms below 0",
                    "verdict": _v(h.min() >= 0, below < 0.2)})
    if manip is not None:
        es = manip.flights["es-hpc-mpc"]
        h = es.cbf()["h"]
        out.append({"experiment": "payload manipulation", "claim": "the payload stays in the field of view",
                    "test": "min h >= 0 while the payload is moved", "result": f"min h = {h.min():.4f} m²",
                    "verdict": _v(h.min() >= 0, _visible_share(es) == 1.0)})
        if "baseline" in manip.flights:
            def follow(f: ExperimentFlight) -> float:
                held = (f.record.t > manip.windows[0][0]) & (f.record.t < manip.windows[0][1])
                off = np.linalg.norm((f.record.x[:, X.xQ] - f.record.x[:, X.xL])[:, :2], axis=1)
                return float(np.sqrt(np.mean(off[held] ** 2)))
            fe, fb = follow(es), follow(manip.flights["baseline"])
            out.append({"experiment": "payload manipulation", "claim": "the quadrotor follows the payload faster "
                        "than HPA-MPC", "test": "RMS horizontal quadrotor-payload offset while held: smaller",
                        "result": f"ES-HPC-MPC {100 * fe:.1f} cm, baseline {100 * fb:.1f} cm",
                        "verdict": _v(fe < 0.9 * fb, fe < fb)})
    return out
