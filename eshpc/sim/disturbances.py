"""Exogenous inputs for the plant: the disturbances and the gripper of Section VI.

* :class:`StepForce` - a constant force on the payload (or the quadrotor) for a
  time window; the paper's simulation study uses 0.6 N for 0.5 s (range 0.5-0.7 N).
* :class:`StepMoment` - a constant moment on the quadrotor (body frame), 0.04 N m
  for 0.5 s in the paper.
* :class:`PayloadMotion` - a gripper grasps the payload and moves it through
  waypoints (the human-payload manipulation experiment); while held, the payload
  follows the prescribed motion and the cable may stay slack for long stretches.

Disturbances are sampled at the start of each plant step and held over it, so the
plant sees exactly the same inputs whatever the controller rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from eshpc.validate import finite_number

__all__ = ["StepForce", "StepMoment", "PayloadMotion", "disturbance_from_dict", "PAPER_PUSH_FORCE_N",
           "PAPER_PUSH_FORCE_RANGE_N", "PAPER_PUSH_MOMENT_NM", "PAPER_PUSH_DURATION_S", "DEFAULT_PUSH_START_S"]

#: the simulation study's push on the payload [N] (paper Section VI-B)
PAPER_PUSH_FORCE_N = 0.6
#: the range of push magnitudes the paper's text gives [N]
PAPER_PUSH_FORCE_RANGE_N = (0.5, 0.7)
#: the simulation study's moment on the quadrotor [N m]
PAPER_PUSH_MOMENT_NM = 0.04
#: how long each push lasts [s]
PAPER_PUSH_DURATION_S = 0.5
#: when a named push starts by default [s]: the paper does not say; this is after the reference's
#: ramp-in (Table I starts its pushes later, at ``eshpc.study.scenarios.TABLE1_PUSH_START_S``)
DEFAULT_PUSH_START_S = 4.0


def _unit(name: str, v: Any) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):  # not numbers at all: numpy's message would not name the argument
        a = None
    if a is None or a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    n = np.linalg.norm(a)
    if n == 0.0:
        raise ValueError(f"{name} must be non-zero, got {v!r}")
    return a / n


class _Step:
    """What :class:`StepForce` and :class:`StepMoment` share: ``magnitude`` along the unit vector
    in the field named ``_VECTOR`` for ``start <= t < start + duration`` [s], and the checks of
    those four arguments (in one place, so both name a bad argument the same way:
    ``<Class>.<field> must be ...``)."""

    _VECTOR: str  # the name of the subclass's unit-vector field

    def __post_init__(self) -> None:
        cls, vec = type(self).__name__, self._VECTOR
        object.__setattr__(self, "magnitude", finite_number(f"{cls}.magnitude", self.magnitude, nonneg=True))
        object.__setattr__(self, vec, _unit(f"{cls}.{vec}", getattr(self, vec)))
        object.__setattr__(self, "start", finite_number(f"{cls}.start", self.start, nonneg=True))
        object.__setattr__(self, "duration", finite_number(f"{cls}.duration", self.duration, positive=True))

    def active(self, t: float) -> bool:
        """Whether the push acts at time t."""
        return self.start <= t < self.start + self.duration


@dataclass(frozen=True)
class StepForce(_Step):
    """Force ``magnitude`` [N] along ``direction`` (world frame) on ``target``
    ('payload' or 'quadrotor') for ``start <= t < start + duration`` [s]."""

    magnitude: float = PAPER_PUSH_FORCE_N
    direction: Any = (1.0, 0.0, 0.0)
    start: float = 2.0
    duration: float = PAPER_PUSH_DURATION_S
    target: str = "payload"

    _VECTOR = "direction"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.target not in ("payload", "quadrotor"):
            raise ValueError(f"StepForce.target must be 'payload' or 'quadrotor', got {self.target!r}")

    def w(self, t: float) -> np.ndarray:
        """Contribution to w = [F_L, F_Q, tau_ext] at time t."""
        out = np.zeros(9)
        if self.active(t):
            sl = slice(0, 3) if self.target == "payload" else slice(3, 6)
            out[sl] = self.magnitude * self.direction
        return out

    def to_dict(self) -> dict:
        """The force as a JSON-serialisable dict (inverse: :func:`disturbance_from_dict`)."""
        return {"kind": "step_force", "magnitude": self.magnitude, "direction": self.direction.tolist(),
                "start": self.start, "duration": self.duration, "target": self.target}


@dataclass(frozen=True)
class StepMoment(_Step):
    """Moment ``magnitude`` [N m] about ``axis`` (quadrotor body frame) for
    ``start <= t < start + duration`` [s]."""

    magnitude: float = PAPER_PUSH_MOMENT_NM
    axis: Any = (1.0, 0.0, 0.0)
    start: float = 2.0
    duration: float = PAPER_PUSH_DURATION_S

    _VECTOR = "axis"

    def w(self, t: float) -> np.ndarray:
        """Contribution to w = [F_L, F_Q, tau_ext] at time t."""
        out = np.zeros(9)
        if self.active(t):
            out[6:9] = self.magnitude * self.axis
        return out

    def to_dict(self) -> dict:
        """The moment as a JSON-serialisable dict (inverse: :func:`disturbance_from_dict`)."""
        return {"kind": "step_moment", "magnitude": self.magnitude, "axis": self.axis.tolist(),
                "start": self.start, "duration": self.duration}


def _min_jerk(tau: float) -> tuple[float, float, float]:
    """Position, velocity and acceleration of the minimum-jerk blend on [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    p = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    v = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    a = 60 * tau - 180 * tau**2 + 120 * tau**3
    return p, v, a


@dataclass(frozen=True)
class PayloadMotion:
    """A gripper that holds the payload from ``grasp_time`` to ``release_time`` and
    moves it through ``offsets`` (relative to where it was grasped, world frame [m]),
    one minimum-jerk segment of ``segment_time`` [s] per offset, pausing ``hold_time``
    between segments. After the last segment it holds until release; at release the
    payload is free again with zero velocity (every segment ends at rest)."""

    offsets: Sequence[Sequence[float]] = ((0.0, 0.0, 0.25), (0.3, 0.0, 0.25), (0.3, 0.3, 0.25),
                                          (0.0, 0.0, 0.0))
    grasp_time: float = 1.0
    segment_time: float = 1.5
    hold_time: float = 1.0
    release_time: float | None = None
    _offsets: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=float)
        if off.ndim != 2 or off.shape[1] != 3 or off.shape[0] < 1 or not np.all(np.isfinite(off)):
            raise ValueError(f"PayloadMotion.offsets must be a non-empty list of finite 3-vectors, got {self.offsets!r}")
        object.__setattr__(self, "_offsets", np.vstack([np.zeros(3), off]))
        object.__setattr__(self, "grasp_time", finite_number("PayloadMotion.grasp_time", self.grasp_time, nonneg=True))
        object.__setattr__(self, "segment_time", finite_number("PayloadMotion.segment_time", self.segment_time, positive=True))
        object.__setattr__(self, "hold_time", finite_number("PayloadMotion.hold_time", self.hold_time, nonneg=True))
        end = self.grasp_time + len(off) * (self.segment_time + self.hold_time)
        rel = end if self.release_time is None else finite_number("PayloadMotion.release_time", self.release_time)
        if rel <= self.grasp_time:
            raise ValueError(f"PayloadMotion.release_time must be after grasp_time, got {rel!r}")
        object.__setattr__(self, "release_time", rel)

    def held(self, t: float) -> bool:
        """Whether the gripper holds the payload at time t."""
        return self.grasp_time <= t < self.release_time

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position offset, velocity, acceleration) of the gripper at time t."""
        T = self.segment_time + self.hold_time
        k = int((t - self.grasp_time) // T) if t >= self.grasp_time else -1
        n = len(self._offsets) - 1
        if k < 0:
            return np.zeros(3), np.zeros(3), np.zeros(3)
        if k >= n:
            return self._offsets[-1].copy(), np.zeros(3), np.zeros(3)
        tau = (t - self.grasp_time - k * T) / self.segment_time
        a, b = self._offsets[k], self._offsets[k + 1]
        p, v, acc = _min_jerk(tau)
        d = b - a
        if tau >= 1.0:
            return b.copy(), np.zeros(3), np.zeros(3)
        return a + p * d, v * d / self.segment_time, acc * d / self.segment_time**2

    def to_dict(self) -> dict:
        """The gripper's motion as a JSON-serialisable dict (inverse: :func:`disturbance_from_dict`)."""
        return {"kind": "payload_motion", "offsets": self._offsets[1:].tolist(),
                "grasp_time": self.grasp_time, "segment_time": self.segment_time,
                "hold_time": self.hold_time, "release_time": self.release_time}


def disturbance_from_dict(d: dict) -> StepForce | StepMoment | PayloadMotion:
    """Rebuild a disturbance saved with ``to_dict`` (used when loading records)."""
    if not isinstance(d, dict) or "kind" not in d:
        raise ValueError(f"not a disturbance description: {d!r}")
    kinds = {"step_force": StepForce, "step_moment": StepMoment, "payload_motion": PayloadMotion}
    kind = d["kind"]
    if kind not in kinds:
        raise ValueError(f"unknown disturbance kind {kind!r}; valid: {sorted(kinds)}")
    args = {k: v for k, v in d.items() if k != "kind"}
    return kinds[kind](**args)
