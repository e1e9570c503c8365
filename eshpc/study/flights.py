"""Named flights for the command line and the experiments: controller, trajectory,
disturbance and mismatch by name, with the paper's defaults.

Disturbances (Section VI): ``force`` is a 0.6 N step on the payload along world +x from
t = 4.0 s for 0.5 s; ``moment`` a 0.04 N m step on the quadrotor about its body x axis at
the same time. Magnitude, duration and start can be overridden.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from eshpc.study.metrics import cbf_series, payload_rmse
from eshpc.sim.disturbances import PayloadMotion, StepForce, StepMoment
from eshpc.reference.flatness import flat_reference
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.params import SystemParams
from eshpc.control.perception import default_barrier
from eshpc.sim.plant import Plant
from eshpc.sim.runner import simulate
from eshpc.reference.trajectories import Hover, Lissajous, PointToPoint, StraightLine, Trajectory

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable
    from typing import Any

    from eshpc.reference.flatness import FlatReference
    from eshpc.control.mpc.controllers import MpcController
    from eshpc.sim.record import Record
    from eshpc.estimation.sensors import SensorConfig

__all__ = ["CONTROLLERS", "TRAJECTORY_NAMES", "DISTURBANCES", "make_trajectory", "make_controller", "fly",
           "summarize"]

#: controller names :func:`fly` knows
CONTROLLERS = ("es-hpc-mpc", "baseline", "geometric")
#: trajectory names :func:`fly` knows (or pass a :class:`~eshpc.reference.trajectories.Trajectory`)
TRAJECTORY_NAMES = ("lissajous", "line", "step", "hover")
#: disturbance names :func:`fly` knows (or pass a list of StepForce / StepMoment)
DISTURBANCES = ("none", "force", "moment")


def make_trajectory(name: str, speed: float | None = None, duration: float | None = None) -> Trajectory:
    """The trajectory named ``name`` (``TRAJECTORY_NAMES``); ``speed`` and ``duration`` override its defaults."""
    if name not in TRAJECTORY_NAMES:
        raise ValueError(f"unknown trajectory {name!r}; valid: {', '.join(TRAJECTORY_NAMES)}")
    kw = {} if duration is None else {"duration": duration}
    if name == "lissajous":
        return Lissajous(peak_speed=2.4 if speed is None else speed, **kw)
    if name == "line":
        v = 2.0 if speed is None else speed
        return StraightLine(max_speed=v, length=max(6.0, 3.2 * v), duration=kw.get("duration", 6.5))
    if name == "step":
        return PointToPoint(**kw)
    return Hover(**kw)


def make_controller(name: str, params: SystemParams, reference: FlatReference,
                    **kw: Any) -> GeometricPayloadController | MpcController:
    """The controller named ``name`` (one of ``CONTROLLERS``) tracking ``reference``; ``kw`` go to the MPC."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}")
    if name == "geometric":
        return GeometricPayloadController(params, reference)
    from eshpc.control.mpc import BaselineMpc, EsHpcMpc

    return (EsHpcMpc if name == "es-hpc-mpc" else BaselineMpc)(params, reference, **kw)


def disturbances_for(name: str, magnitude: float | None = None, duration: float = 0.5,
                     start: float = 4.0) -> list[StepForce | StepMoment]:
    """The disturbance named ``name`` (one of ``DISTURBANCES``) as a list of steps (empty for ``none``)."""
    if name not in DISTURBANCES:
        raise ValueError(f"unknown disturbance {name!r}; valid: {', '.join(DISTURBANCES)}")
    if name == "force":
        return [StepForce(0.6 if magnitude is None else magnitude, (1.0, 0.0, 0.0), start=start, duration=duration)]
    if name == "moment":
        return [StepMoment(0.04 if magnitude is None else magnitude, (1.0, 0.0, 0.0), start=start, duration=duration)]
    return []


def fly(controller: str = "es-hpc-mpc", trajectory: str | Trajectory = "lissajous", *, speed: float | None = None,
        disturbance: str | Iterable[StepForce | StepMoment] = "none", magnitude: float | None = None,
        disturbance_duration: float = 0.5, disturbance_start: float = 4.0, mass_factor: float = 1.0,
        duration: float | None = None, seed: int = 0, params: SystemParams = SystemParams(), progress: bool = False,
        controller_options: dict | None = None, state: str = "ideal", payload_motion: PayloadMotion | None = None,
        sensor_config: SensorConfig | None = None, estimator_options: dict | None = None,
        controller_hook: Callable[[GeometricPayloadController | MpcController], object] | None = None
        ) -> tuple[Record, FlatReference]:
    """One closed-loop flight; returns (record, reference).

    * trajectory : a name from ``TRAJECTORY_NAMES`` (with ``speed``, ``duration``) or a
      :class:`~eshpc.reference.trajectories.Trajectory`.
    * disturbance : a name from ``DISTURBANCES`` (with ``magnitude``, ``disturbance_duration``,
      ``disturbance_start``) or a list of :class:`StepForce` / :class:`StepMoment`.
    * payload_motion : a gripper moving the payload (:class:`PayloadMotion`), or None.

    The controller's model uses ``params``; the plant's payload mass is ``mass_factor``
    times it. ``state='estimated'`` flies on the onboard estimator (sensors seeded with
    ``seed``, configured by ``sensor_config``; ``estimator_options`` go to
    :class:`~eshpc.estimation.StateEstimator`), ``'ideal'`` on the truth.

    * controller_hook : called with the controller before the flight (e.g. to inject solver
      faults, :mod:`eshpc.study.robustness`)."""
    if state not in ("ideal", "estimated"):
        raise ValueError(f"state must be 'ideal' or 'estimated', got {state!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be a whole number, got {seed!r}")
    if not (isinstance(mass_factor, (int, float)) and mass_factor > 0 and np.isfinite(mass_factor)):
        raise ValueError(f"mass_factor must be a positive number, got {mass_factor!r}")
    if isinstance(trajectory, Trajectory):
        traj, traj_name = trajectory, type(trajectory).__name__
    else:
        traj, traj_name = make_trajectory(trajectory, speed, duration), trajectory
    if isinstance(disturbance, str):
        dists, dist_name = disturbances_for(disturbance, magnitude, disturbance_duration, disturbance_start), disturbance
    else:
        dists, dist_name = list(disturbance), "custom"
    ref = flat_reference(params, traj)
    ctrl = make_controller(controller, params, ref, **(controller_options or {}))
    if controller_hook is not None:
        controller_hook(ctrl)
    plant = Plant(params.replace(m_L=params.m_L * mass_factor), disturbances=dists, payload_motion=payload_motion)
    meta = {"flight": {"controller": controller, "trajectory": traj_name, "trajectory_config": traj.config(),
                       "speed": speed, "disturbance": dist_name,
                       "magnitude": magnitude, "disturbance_duration": disturbance_duration,
                       "disturbance_start": disturbance_start, "mass_factor": mass_factor},
            "controller_params": params.to_dict()}
    estimator = None
    if state == "estimated":
        from eshpc.estimation.filters import StateEstimator
        from eshpc.estimation.sensors import Sensors
        sensors = Sensors(params, seed=seed) if sensor_config is None else Sensors(params, sensor_config, seed=seed)
        estimator = StateEstimator(params, sensors, **(estimator_options or {}))
    meta["flight"]["state"] = state
    rec = simulate(ctrl, ref.state(0.0), traj.duration, plant=plant, seed=seed, progress=progress, metadata=meta,
                   estimator=estimator)
    return rec, ref


def summarize(record: Record, reference: FlatReference, params: SystemParams = SystemParams()) -> dict:
    """The numbers a flight is judged by."""
    cb = cbf_series(record, params, default_barrier(params))
    steps = np.asarray(record.controller.get("step_ms", [np.nan]))[1:]  # the first call builds the plan
    fails = record.controller.get("fallback")
    return {
        "payload_rmse_m": payload_rmse(record, reference),
        "min_cbf": cb["min_h"],
        "cbf_violation": cb["violation"],
        "max_step_ms": float(np.nanmax(steps)) if steps.size else float("nan"),
        "median_step_ms": float(np.nanmedian(steps)) if steps.size else float("nan"),
        "solver_failures": int(np.nansum(np.asarray(fails) > 0)) if fails is not None else 0,
        "controller_failures": record.metadata.get("controller_failures", 0),
        "slack_share": float(np.mean(record.s == 0)),
        "impacts": len(record.impacts()),
        "diverged": bool(record.metadata.get("diverged")),
    }
