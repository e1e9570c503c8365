"""Named flights for the command line and the experiments: controller, trajectory,
disturbance and mismatch by name, with the paper's defaults.

The MPCs fly their committed tuned configurations unless told otherwise (``config``, see
:data:`eshpc.study.tuned.CONFIGS`; ``config="default"`` is the hand-set configuration of record),
the same as Table I: one controller everywhere. A ``cfg`` in ``controller_options`` wins.

Disturbances (Section VI): ``force`` is a 0.6 N step on the payload along world +x from
t = 4.0 s for 0.5 s; ``moment`` a 0.04 N m step on the quadrotor about its body x axis at
the same time. Magnitude, duration and start can be overridden.
"""

from __future__ import annotations

from typing import TYPE_CHECKING


from eshpc.sim.disturbances import (DEFAULT_PUSH_START_S, PAPER_PUSH_DURATION_S, PAPER_PUSH_FORCE_N, PAPER_PUSH_MOMENT_NM,
                                    PayloadMotion, StepForce, StepMoment)
from eshpc.reference.flatness import flat_reference
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.params import SystemParams
from eshpc.sim.plant import Plant
from eshpc.sim.runner import Flight
from eshpc.reference.trajectories import Hover, Lissajous, PointToPoint, StraightLine, Trajectory
from eshpc.validate import finite_number, state_kind
from eshpc.validate import seed as check_seed
from eshpc.control.mpc import BaselineMpc, EsHpcMpc
from eshpc.estimation.estimator import StateEstimator
from eshpc.estimation.sensors import Sensors
from eshpc.study.tuned import DEFAULT_CONFIG, config_name, mpc_config

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Sequence
    from typing import Any

    from eshpc.reference.flatness import FlatReference
    from eshpc.control.mpc.controllers import MpcController
    from eshpc.sim.record import Record
    from eshpc.estimation.sensors import SensorConfig

__all__ = ["CONTROLLERS", "TRAJECTORY_NAMES", "DISTURBANCES", "make_trajectory", "make_controller", "compile_controllers", "fly", "fly_branches", "DISTURBANCE_ARGS"]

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
                    **mpc_options: Any) -> GeometricPayloadController | MpcController:
    """The controller named ``name`` (one of ``CONTROLLERS``) tracking ``reference``.
    ``mpc_options`` (``cfg``, ``verbose``, ``solver``, ...) go to the MPCs; the geometric
    controller has none and ignores them, so a sweep passes the same options to every controller."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}")
    if name == "geometric":
        return GeometricPayloadController(params, reference)

    return (EsHpcMpc if name == "es-hpc-mpc" else BaselineMpc)(params, reference, **mpc_options)


def compile_controllers(configs: Iterable[tuple[str, dict]] = (("es-hpc-mpc", {}), ("baseline", {})),
                        params: SystemParams = SystemParams()) -> None:
    """Build each (controller name, MPC options) once, so that its CasADi functions are compiled
    and cached before a parallel sweep starts (its workers then only load them)."""
    ref = flat_reference(params, Lissajous(duration=1.0))
    for name, options in configs:
        make_controller(name, params, ref, **{"verbose": False, **options})


def disturbances_for(name: str, magnitude: float | None = None, duration: float = PAPER_PUSH_DURATION_S,
                     start: float = DEFAULT_PUSH_START_S) -> list[StepForce | StepMoment]:
    """The disturbance named ``name`` (one of ``DISTURBANCES``) as a list of steps (empty for ``none``)."""
    if name not in DISTURBANCES:
        raise ValueError(f"unknown disturbance {name!r}; valid: {', '.join(DISTURBANCES)}")
    if name == "force":
        return [StepForce(PAPER_PUSH_FORCE_N if magnitude is None else magnitude, (1.0, 0.0, 0.0), start=start, duration=duration)]
    if name == "moment":
        return [StepMoment(PAPER_PUSH_MOMENT_NM if magnitude is None else magnitude, (1.0, 0.0, 0.0), start=start, duration=duration)]
    return []


#: the arguments of :func:`fly` that only say which disturbance acts (what :func:`fly_branches` varies)
DISTURBANCE_ARGS = ("disturbance", "magnitude", "disturbance_duration", "disturbance_start")


def _disturbance(disturbance, magnitude, disturbance_duration, disturbance_start) -> tuple[list, str]:
    if isinstance(disturbance, str):
        return disturbances_for(disturbance, magnitude, disturbance_duration, disturbance_start), disturbance
    return list(disturbance), "custom"


def _flight_meta(controller, traj_name, traj, speed, dist_name, magnitude, disturbance_duration, disturbance_start,
                 mass_factor, params, state, config=DEFAULT_CONFIG) -> dict:
    return {"flight": {"controller": controller, "config": config, "trajectory": traj_name,
                       "trajectory_config": traj.config(), "speed": speed, "disturbance": dist_name,
                       "magnitude": magnitude, "disturbance_duration": disturbance_duration,
                       "disturbance_start": disturbance_start, "mass_factor": mass_factor, "state": state},
            "controller_params": params.to_dict()}


def fly(controller: str = "es-hpc-mpc", trajectory: str | Trajectory = "lissajous", *, speed: float | None = None,
        disturbance: str | Iterable[StepForce | StepMoment] = "none", magnitude: float | None = None,
        disturbance_duration: float = PAPER_PUSH_DURATION_S, disturbance_start: float = DEFAULT_PUSH_START_S,
        mass_factor: float = 1.0,
        duration: float | None = None, seed: int = 0, params: SystemParams = SystemParams(), progress: bool = False,
        controller_options: dict | None = None, state: str = "ideal", payload_motion: PayloadMotion | None = None,
        sensor_config: SensorConfig | None = None, estimator_options: dict | None = None,
        controller_hook: Callable[[GeometricPayloadController | MpcController], object] | None = None,
        twin: int | None = None, config: str = DEFAULT_CONFIG) -> tuple[Record, FlatReference]:
    """One closed-loop flight; returns (record, reference).

    * config : which configuration an MPC flies (:data:`eshpc.study.tuned.CONFIGS`): ``"tuned"``
      (default, the committed equal-budget tuning's, as Table I), ``"default"`` (the hand-set
      configuration of record), ``"wide-s<k>"``. A ``cfg`` in ``controller_options`` overrides it;
      the record's ``metadata['flight']['config']`` says which was flown (``"custom"`` for a ``cfg``).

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
      faults, :mod:`eshpc.study.robustness`).
    * twin : fly this flight's rounding twin ``twin`` (:func:`eshpc.numerics.twin_perturbation`:
      vehicle and payload start 1e-9 m away); None takes ``$ESHPC_TWIN`` (0: the flight itself)."""
    flight, ref = _set_up_flight(controller, trajectory, speed=speed, disturbance=disturbance, magnitude=magnitude,
                          disturbance_duration=disturbance_duration, disturbance_start=disturbance_start,
                          mass_factor=mass_factor, duration=duration, seed=seed, params=params, progress=progress,
                          controller_options=controller_options, state=state, payload_motion=payload_motion,
                          sensor_config=sensor_config, estimator_options=estimator_options,
                          controller_hook=controller_hook, twin=twin, config=config)
    return flight.run().record(), ref


def _set_up_flight(controller, trajectory, *, speed, disturbance, magnitude, disturbance_duration, disturbance_start,
                   mass_factor, duration, seed, params, progress, controller_options, state, payload_motion,
                   sensor_config, estimator_options, controller_hook, twin=None,
                   config=DEFAULT_CONFIG) -> tuple[Flight, FlatReference]:
    """:func:`fly`'s flight, set up and not yet flown (:class:`~eshpc.sim.runner.Flight`), and its reference."""
    state_kind(state)
    config_name(config)
    options = dict(controller_options or {})
    if "cfg" in options:
        config = "custom"
    elif (cfg := mpc_config(controller, config)) is not None:
        options["cfg"] = cfg
    else:
        config = None  # not an MPC: nothing to configure
    seed = check_seed(seed)
    mass_factor = finite_number("mass_factor", mass_factor, positive=True)
    if isinstance(trajectory, Trajectory):
        traj, traj_name = trajectory, type(trajectory).__name__
    else:
        traj, traj_name = make_trajectory(trajectory, speed, duration), trajectory
    dists, dist_name = _disturbance(disturbance, magnitude, disturbance_duration, disturbance_start)
    ref = flat_reference(params, traj)
    ctrl = make_controller(controller, params, ref, **options)
    if controller_hook is not None:
        controller_hook(ctrl)
    plant = Plant(params.replace(m_L=params.m_L * mass_factor), disturbances=dists, payload_motion=payload_motion)
    meta = _flight_meta(controller, traj_name, traj, speed, dist_name, magnitude, disturbance_duration,
                        disturbance_start, mass_factor, params, state, config)
    estimator = None
    if state == "estimated":
        sensors = Sensors(params, seed=seed) if sensor_config is None else Sensors(params, sensor_config, seed=seed)
        estimator = StateEstimator(params, sensors, **(estimator_options or {}))
    flight = Flight(ctrl, ref.state(0.0), traj.duration, plant=plant, seed=seed, progress=progress, metadata=meta,
                    estimator=estimator, twin=twin)
    return flight, ref


def fly_branches(controller: str = "es-hpc-mpc", trajectory: str | Trajectory = "lissajous", *,
                 branches: Sequence[dict], **common: Any) -> list[tuple[Record, FlatReference]]:
    """``[fly(controller, trajectory, **common, **b) for b in branches]``, the same records bit for
    bit, with the seconds the flights share flown once: each branch may set only the disturbance
    (``DISTURBANCE_ARGS``); until the first push of any branch begins they are the same flight,
    which is flown to the last control instant before it and then copied for each branch
    (:meth:`eshpc.sim.runner.Flight.branch`). Table I's ideal, force and moment scenarios of a
    trial share their first 6 s of 12 this way. A ``controller_hook`` cannot be combined with
    branches (what it does to the controller would not be copied)."""
    branches = [dict(b) for b in branches]
    for b in branches:
        bad = set(b) - set(DISTURBANCE_ARGS)
        if bad:
            raise ValueError(f"fly_branches: a branch may set only {', '.join(DISTURBANCE_ARGS)}; got {sorted(bad)}")
    bad = set(common) & set(DISTURBANCE_ARGS)
    if bad:
        raise ValueError(f"fly_branches: {sorted(bad)} belong in the branches, not in the common arguments")
    if common.get("controller_hook") is not None:
        raise ValueError("fly_branches: a controller_hook cannot be combined with branches; use fly() per flight")
    if not branches:
        return []
    defaults = {"disturbance": "none", "magnitude": None, "disturbance_duration": PAPER_PUSH_DURATION_S,
                "disturbance_start": DEFAULT_PUSH_START_S}
    args = {"speed": None, "mass_factor": 1.0, "duration": None, "seed": 0, "params": SystemParams(), "progress": False,
            "controller_options": None, "state": "ideal", "payload_motion": None, "sensor_config": None,
            "estimator_options": None, "controller_hook": None, "twin": None, "config": DEFAULT_CONFIG}
    unknown = set(common) - set(args)
    if unknown:
        raise TypeError(f"fly_branches got unexpected arguments {sorted(unknown)}")
    args.update(common)
    specs = [{**defaults, **b} for b in branches]
    dists = [_disturbance(sp["disturbance"], sp["magnitude"], sp["disturbance_duration"], sp["disturbance_start"])
             for sp in specs]
    starts = [d.start for ds, _ in dists for d in ds]
    trunk, ref = _set_up_flight(controller, trajectory, **defaults, **args)
    trunk.run(min(starts) if starts else None)
    out = []
    for sp, (ds, name) in zip(specs, dists):
        f = trunk.branch(ds)
        f.metadata = {**trunk.metadata, **_flight_meta(controller, trunk.metadata["flight"]["trajectory"],
                                                       ref.trajectory, args["speed"], name, sp["magnitude"],
                                                       sp["disturbance_duration"], sp["disturbance_start"],
                                                       args["mass_factor"], args["params"], args["state"],
                                                       trunk.metadata["flight"]["config"])}
        out.append((f.run().record(), ref))
    return out
