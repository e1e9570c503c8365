"""Where the controllers and the estimator stop working: fault injection, disturbance
limits and long flights. Every flight that goes wrong is a result (counted, classified),
never an exception or a NaN in a table.

* :func:`fault_flights` - ES-HPC-MPC on a Lissajous under one injected fault per flight:
  camera blackouts, spurious detections (with and without the EKF's gate), a VIO dropout,
  IMU bias steps, and QP failures or NaN solutions injected into the MPC's solver.
* :func:`limit_map` - force magnitude x direction (and moment magnitude) x payload-mass
  mismatch, per controller: each flight classified ``ok``, ``left view``, ``diverged`` or
  ``crashed``.
* :func:`long_flight` - one long flight: taut-constraint and quaternion drift, step times
  early against late, and the process's memory.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from eshpc.estimation.detector import ModeDetector
from eshpc.estimation.sensors import SensorConfig
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.runmode import fast_or_full
from eshpc.sim.disturbances import StepForce, StepMoment
from eshpc.state import X
from eshpc.study.flights import compile_controllers, fly
from eshpc.study.metrics import OUTCOMES, classify, flight_summary, payload_rmse
from eshpc.study.parallel import map_flights
from eshpc.study.sweep import FlightPlan, Sweep, run_sweep
from eshpc.study.trial_store import trial_key
from eshpc.validate import jobs as check_jobs

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from eshpc.study.trial_store import TrialStore
    from collections.abc import Iterable, Sequence

__all__ = ["FAULTS", "fault_flights", "limit_map", "long_flight", "long_flights", "run_specs", "RobustnessSweep", "ROBUSTNESS",
           "detector_chatter"]

#: name -> (sensor configuration, estimator options, solver fault) of each injected fault; the
#: windowed faults start at t = 3 s, the spurious detections are on for the whole flight
FAULTS = {
    "none": (SensorConfig(), {}, None),
    "camera blackout 0.5 s": (SensorConfig(blackouts=((3.0, 3.5),)), {}, None),
    "camera blackout 2 s": (SensorConfig(blackouts=((3.0, 5.0),)), {}, None),
    "10 % spurious detections": (SensorConfig(camera_outlier_rate=0.1), {}, None),
    "10 % spurious detections, gated EKF": (SensorConfig(camera_outlier_rate=0.1), {"outlier_gate": 50.0}, None),
    "VIO dropout 1 s": (SensorConfig(vio_dropouts=((3.0, 4.0),)), {}, None),
    "gyro bias step 0.05 rad/s": (SensorConfig(imu_bias_steps=((3.0, (0.05, 0.0, 0.0), (0.0, 0.0, 0.0)),)), {}, None),
    "accel bias step 0.3 m/s^2": (SensorConfig(imu_bias_steps=((3.0, (0.0, 0.0, 0.0), (0.3, 0.0, 0.0)),)), {}, None),
    "QP fails for 0.1 s": (SensorConfig(), {}, ("fail", 3.0, 3.1)),
    "NaN solution for 0.1 s": (SensorConfig(), {}, ("nan", 3.0, 3.1)),
    "QP fails for 1 s": (SensorConfig(), {}, ("fail", 3.0, 4.0)),
}


#: spec entries that only describe or make the disturbance (specs equal in all else share their start)
_DISTURBANCE_KEYS = ("disturbances", "kind", "magnitude", "direction")
#: spec entries that are inputs, not results (left out of a result)
_INPUT_ONLY_KEYS = ("disturbances", "sensor_config", "estimator_options", "keep_record")


class RobustnessSweep(Sweep):
    """The robustness sweeps' flights for the sweep runner (:func:`eshpc.study.sweep.run_sweep`).
    A spec is a dict: controller, duration, disturbances, mass_factor, state, sensor_config,
    estimator_options, solver_fault, seed, speed (a Lissajous), keep_record, and any labels."""

    def plan(self, spec: dict) -> FlightPlan:
        fault = spec.get("solver_fault")
        common = {"mass_factor": spec.get("mass_factor", 1.0), "seed": spec.get("seed", 0),
                  "state": spec.get("state", "estimated"), "sensor_config": spec.get("sensor_config"),
                  "estimator_options": spec.get("estimator_options"), "controller_options": {"verbose": False},
                  "controller_hook": (lambda c: c.inject_solver_faults([fault])) if fault else None}
        return FlightPlan(spec["controller"], Lissajous(peak_speed=spec.get("speed", 2.0), duration=spec["duration"]),
                          common, {"disturbance": spec.get("disturbances", ())})

    def result(self, spec: dict, flown, plan: FlightPlan | None, wall_s: float) -> dict:
        out = {k: v for k, v in spec.items() if k not in _INPUT_ONLY_KEYS}
        try:
            if isinstance(flown, BaseException):
                raise flown
            rec, ref = flown
            out.update(flight_summary(rec, ref, SystemParams()))
            out["error"] = None
            if spec.get("keep_record"):
                out["record"] = rec
                out["reference"] = ref
        except Exception as exc:  # noqa: BLE001 - a flight that cannot even run is reported
            out.update({"payload_rmse_m": math.nan, "error": f"{type(exc).__name__}: {exc}", "diverged": True})
        out["outcome"] = classify(out)
        out["wall_s"] = wall_s
        return out

    def branch_key(self, spec: dict, index: int):
        """Specs equal in everything but the disturbance, without a solver fault, whose
        disturbances all are steps that start later than 0 s, share their start."""
        dists = list(spec.get("disturbances", ()))
        if spec.get("solver_fault") or not dists or any(getattr(d, "start", 0.0) <= 0.0 for d in dists):
            return None
        try:
            return trial_key({k: v for k, v in spec.items() if k not in _DISTURBANCE_KEYS})
        except TypeError:  # a setting that has no stable form: flown alone
            return None


#: the one robustness adapter
ROBUSTNESS = RobustnessSweep()


def run_specs(specs: Iterable[dict], jobs: int = 1, progress: bool = False,
              store: TrialStore | None = None, executor: Executor | None = None) -> list[dict]:
    """Fly every spec (a dict: controller, duration, disturbances, mass_factor, state,
    sensor_config, estimator_options, solver_fault, seed), in parallel over ``jobs``; with
    ``store``, finished flights are saved as they finish and reused on a rerun (specs that keep
    their record are never stored: a record is not JSON). With ``executor`` (any
    :class:`concurrent.futures.Executor`) the flights run there and ``jobs`` is ignored."""
    jobs = check_jobs(jobs)
    specs = list(specs)
    if store is not None and any(s.get("keep_record") for s in specs):
        raise ValueError("specs with keep_record=True cannot be stored (a record is not JSON); pass store=None")
    compile_controllers()
    return run_sweep(ROBUSTNESS, specs, jobs=jobs, progress=progress, store=store, executor=executor)


def fault_flights(*, faults: Iterable[str] = tuple(FAULTS), controller: str = "es-hpc-mpc",
                  duration: float | None = None, jobs: int = 1, seed: int = 0,
                  store: TrialStore | None = None) -> list[dict]:
    """One flight per fault (Lissajous at 2.0 m/s, on the estimator; windowed faults from
    t = 3 s, spurious detections throughout); each result keeps its ``record`` and
    ``reference`` for plotting. With ``store``, a flight that finished without an error is kept
    (its numbers as JSON, its record as ``.npz``) and read back while the code is unchanged."""
    duration = fast_or_full(6.0, 10.0) if duration is None else duration
    specs = []
    for name in faults:
        if name not in FAULTS:
            raise ValueError(f"unknown fault {name!r}; valid: {', '.join(FAULTS)}")
        cfg, est_opts, solver_fault = FAULTS[name]
        specs.append({"fault": name, "controller": controller, "duration": duration, "sensor_config": cfg,
                      "estimator_options": est_opts, "solver_fault": solver_fault, "seed": seed, "speed": 2.0,
                      "keep_record": True})
    if store is None:
        return run_specs(specs, jobs=jobs)
    out: list = [_stored_fault_flight(store, s) for s in specs]
    todo = [i for i, r in enumerate(out) if r is None]
    for i, r in zip(todo, run_specs([specs[i] for i in todo], jobs=jobs) if todo else ()):
        out[i] = r
        if r.get("error") is None:  # a flight that could not run is tried again next time
            store.put(specs[i], {k: v for k, v in r.items() if k not in ("record", "reference")})
            store.put_record(specs[i], r["record"])
    return out


def _stored_fault_flight(store: TrialStore, spec: dict) -> dict | None:
    """A fault flight's result read back from ``store`` with its record and the reference
    :func:`eshpc.study.flights.fly` builds for it, or None if either part is missing."""
    result = store.peek(spec)
    rec = store.peek_record(spec) if result is not None else None
    if rec is None:
        return None  # flown again
    store.count_reused(2)  # its result and its record, as get() and get_record() count them
    result["record"] = rec
    result["reference"] = flat_reference(SystemParams(), ROBUSTNESS.plan(spec).trajectory)
    return result


_DIRS = {"+x": (1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}


def limit_map(*, controllers: Iterable[str] = ("es-hpc-mpc", "baseline", "geometric"),
              forces: Sequence[float] = (0.6, 1.2, 1.8, 2.4), directions: Sequence[str] = ("+x", "+y", "+z", "-z"),
              moments: Sequence[float] = (0.04, 0.08, 0.16), mass_factors: Sequence[float] = (1.0, 1.5),
              duration: float | None = None, state: str = "estimated", jobs: int = 1,
              store: TrialStore | None = None) -> list[dict]:
    """Every controller against payload forces (magnitude x direction, 0.5 s at t = 3 s) and
    quadrotor moments (about body x), at each payload-mass factor; Lissajous at 2.0 m/s.
    ``store`` keeps each finished flight (see :func:`run_specs`)."""
    duration = fast_or_full(6.0, 8.0) if duration is None else duration
    for d in directions:
        if d not in _DIRS:
            raise ValueError(f"unknown direction {d!r}; valid: {', '.join(_DIRS)}")
    specs = []
    for c in controllers:
        for m in mass_factors:
            for f in forces:
                for d in directions:
                    specs.append({"controller": c, "mass_factor": m, "kind": "force", "magnitude": f, "direction": d,
                                  "duration": duration, "state": state, "speed": 2.0,
                                  "disturbances": [StepForce(f, _DIRS[d], start=3.0, duration=0.5)]})
            for mo in moments:
                specs.append({"controller": c, "mass_factor": m, "kind": "moment", "magnitude": mo, "direction": "body x",
                              "duration": duration, "state": state, "speed": 2.0,
                              "disturbances": [StepMoment(mo, (1.0, 0.0, 0.0), start=3.0, duration=0.5)]})
    return run_specs(specs, jobs=jobs, store=store)


@dataclass
class LongFlightResult:
    """What :func:`long_flight` measured: drifts, step times early and late, memory, error and wall time."""

    controller: str
    duration_s: float
    max_taut_length_error_m: float
    max_quaternion_norm_error: float
    step_ms_first_minute: tuple  # (median, p99)
    step_ms_last_minute: tuple
    rss_mb_start: float
    rss_mb_end: float
    record_mb: float
    payload_rmse_m: float
    wall_s: float


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return math.nan


def long_flight(controller: str = "es-hpc-mpc", minutes: float | None = None, state: str = "ideal",
                speed: float = 2.0) -> LongFlightResult:
    """A Lissajous flown for ``minutes`` (default 10; FAST 1): does anything drift or grow?"""
    minutes = fast_or_full(1.0, 10.0) if minutes is None else minutes
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes must be a positive number, got {minutes!r}")
    rss0 = _rss_mb()
    start = time.perf_counter()
    rec, ref = fly(controller, Lissajous(peak_speed=speed, duration=60.0 * minutes), state=state,
                   controller_options={"verbose": False})
    wall = time.perf_counter() - start
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    taut = rec.s == 1
    steps = np.asarray(rec.controller["step_ms"])[1:]
    tc = np.asarray(rec.controller["t"])[1:]
    first, last = steps[tc < 60.0], steps[tc >= tc[-1] - 60.0]
    stat = lambda a: (float(np.median(a)), float(np.percentile(a, 99)))  # noqa: E731
    rec_mb = sum(a.nbytes for a in (rec.t, rec.x, rec.u, rec.s, rec.tension)) / 2**20
    return LongFlightResult(controller, float(rec.t[-1]), float(np.abs(d[taut] - ref.params.l).max()) if taut.any() else 0.0,
                            float(np.abs(np.linalg.norm(rec.x[:, X.q], axis=1) - 1).max()), stat(first), stat(last),
                            rss0, _rss_mb(), rec_mb, payload_rmse(rec, ref), wall)


def _long_flight_job(spec: dict) -> dict:
    """One :func:`long_flight` as a JSON dict (a worker of :func:`long_flights`)."""
    r = long_flight(spec["controller"], minutes=spec["minutes"], state=spec["state"], speed=spec["speed"])
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(r).items()}


def long_flights(controllers: Iterable[str] = ("geometric", "baseline", "es-hpc-mpc"), minutes: float | None = None,
                 state: str = "ideal", speed: float = 2.0, jobs: int = 1,
                 store: TrialStore | None = None) -> list[LongFlightResult]:
    """:func:`long_flight` for each controller, over ``jobs`` processes (one flight per core, so
    each one's step times are its own core's); with ``store`` the results are kept and reused
    while the package's source is unchanged (:mod:`eshpc.study.trial_store`), so a rebuild after a
    prose edit does not fly half an hour again. The keys hold the controller, the minutes
    (resolved: FAST and full differ), state and speed."""
    minutes = fast_or_full(1.0, 10.0) if minutes is None else minutes
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes must be a positive number, got {minutes!r}")
    specs = [{"kind": "long-flight", "controller": c, "minutes": float(minutes), "state": state, "speed": float(speed)}
             for c in controllers]
    compile_controllers()
    out = map_flights(_long_flight_job, specs, jobs=check_jobs(jobs), store=store)
    return [LongFlightResult(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}) for d in out]


def detector_chatter(*, amplitude: float = 0.01, frequency: float = 1.0, noise: float = 0.01,
                     duration: float | None = None, seed: int = 0, l: float = SystemParams().l) -> dict:
    """The mode detector fed a cable length hovering at its threshold: d(t) = l - eps +
    amplitude sin(2 pi frequency t) + white noise of ``noise`` m at the estimator's 150 Hz.
    Counts the switches of a bare threshold (the paper's condition without the filter),
    of the threshold after the low-pass filter, and of the detector (filter + hysteresis)."""
    duration = fast_or_full(5.0, 20.0) if duration is None else duration
    rng = np.random.default_rng(seed)
    det = ModeDetector(l)
    lowpass = ModeDetector(l, hysteresis=0.0)
    dt = 1.0 / 150.0
    t = np.arange(0.0, duration, dt)
    d = l - det.eps + amplitude * np.sin(2 * np.pi * frequency * t) + rng.normal(0.0, noise, len(t))
    bare = (d >= l - det.eps).astype(int)
    filt = np.array([lowpass.update(v, dt) for v in d])
    s_hat = np.array([det.update(v, dt) for v in d])
    count = lambda a: int(np.abs(np.diff(a)).sum())  # noqa: E731
    return {"t": t, "distance": d, "bare": bare, "lowpass": filt, "detector": s_hat, "threshold": l - det.eps,
            "hysteresis": det.hysteresis, "switches": {"bare threshold": count(bare), "low-pass only": count(filt),
                                                         "low-pass + hysteresis": count(s_hat)}}
