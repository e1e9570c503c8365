"""Payload reference trajectories as CasADi expressions of time.

Each trajectory gives the payload position x_L(t) and the yaw psi(t) (the flat
outputs of the quadrotor-payload system, Sreenath et al. 2013) as smooth symbolic
expressions, so every time derivative that differential flatness needs (up to the
6th, for the angular acceleration) is exact, by automatic differentiation.

* :class:`Lissajous` - x = c_x + A sin(w t), y = c_y + A sin(2 w t), z = c_z, the
  simulation study's family, parameterised by its peak speed A w sqrt(5), with an
  optional smooth ramp-in so the flight starts from rest.
* :class:`StraightLine` - accelerate, cruise at ``max_speed``, decelerate.
* :class:`PointToPoint` - a rest-to-rest move (the paper's 1.5 m in 1.5 s).
* :class:`Hover` - a fixed point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.validate import finite_number

if TYPE_CHECKING:
    from typing import Any

    from numpy.typing import ArrayLike

__all__ = ["Trajectory", "Lissajous", "StraightLine", "PointToPoint", "Hover", "smoothstep", "ramped_time",
           "trajectory_from_name", "TRAJECTORIES"]

#: smoothness order: the blend's derivatives 1..K vanish at both ends (K = 6 -> degree 13)
_K = 6


def _smoothstep_coeffs(k: int = _K) -> np.ndarray:
    """Coefficients (highest first) of the polynomial S on [0, 1] with S(0) = 0, S(1) = 1
    and derivatives 1..k zero at both ends (degree 2k + 1)."""
    n = 2 * k + 2
    A, b = [], []
    for end in (0.0, 1.0):
        for d in range(k + 1):
            row = [0.0] * n
            for p in range(d, n):  # coefficient index p (lowest first): d/dx^d x^p
                row[p] = math.perm(p, d) * end ** (p - d)
            A.append(row)
            b.append(1.0 if (end == 1.0 and d == 0) else 0.0)
    low_first = np.linalg.solve(np.array(A), np.array(b))
    return low_first[::-1]


_S = _smoothstep_coeffs()
_S_INT = np.polyint(_S)  # antiderivative, zero at 0


def _polyval(c, x):
    out = 0
    for a in c:
        out = out * x + float(a)
    return out


def smoothstep(tau: ca.SX | ca.MX | float) -> ca.SX | ca.MX | ca.DM:
    """S(tau): 0 for tau <= 0, 1 for tau >= 1, a degree-13 polynomial in between whose first
    six derivatives vanish at both ends (a CasADi expression or a number)."""
    inside = _polyval(_S, tau)
    return ca.if_else(tau <= 0, 0, ca.if_else(tau >= 1, 1, inside))


def _smoothstep_integral(tau):
    """int_0^tau S (continuous, linear beyond 1)."""
    inside = _polyval(_S_INT, tau)
    end = float(np.polyval(_S_INT, 1.0))
    return ca.if_else(tau <= 0, 0, ca.if_else(tau >= 1, end + (tau - 1), inside))


def _warp(t, ramp):
    """:func:`ramped_time` for a ramp > 0 that may be a symbol (no checks)."""
    return ramp * _smoothstep_integral(t / ramp)


def ramped_time(t: ca.SX | ca.MX | float, ramp: float) -> ca.SX | ca.MX | ca.DM:
    """A time warp tau(t) = int_0^t S(s / ramp) ds that starts a trajectory at rest: its rate
    d tau / dt rises from 0 to 1 over ``ramp`` seconds along :func:`smoothstep`, whose first six
    derivatives vanish at both ends, so a reference written in tau asks for no jump in thrust
    or its derivatives (the flat outputs need four). Equal to ``t - c`` after the ramp, with
    ``c = ramp * (1 - int_0^1 S)``. ``ramp = 0`` returns ``t``. Used by :class:`Lissajous`."""
    ramp = float(ramp)
    if not math.isfinite(ramp) or ramp < 0:
        raise ValueError(f"ramp must be a non-negative number of seconds, got {ramp!r}")
    if ramp == 0:
        return t
    return _warp(t, ramp)


def _set_start_and_direction(line: StraightLine | PointToPoint) -> None:
    """Validate a straight move's ``start`` and normalise its ``direction`` (in place, frozen)."""
    name = type(line).__name__
    object.__setattr__(line, "start", tuple(_vec3(f"{name}.start", line.start)))
    d = _vec3(f"{name}.direction", line.direction)
    if np.linalg.norm(d) == 0:
        raise ValueError(f"{name}.direction must be non-zero")
    object.__setattr__(line, "direction", tuple(d / np.linalg.norm(d)))


def _along(p, i: int, s):
    """start + direction * s, the start at ``p[i:i+3]`` and the direction at ``p[i+3:i+6]``."""
    return ca.vertcat(*(p[i + k] + p[i + 3 + k] * s for k in range(3)))


def _vec3(name, v):
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    return a


@dataclass(frozen=True)
class Trajectory:
    """Base: subclasses define :meth:`expr` (payload position and yaw as SX of t).

    A subclass may also write its curve as one expression of ``t`` and a vector of numbers
    (:meth:`numbers`, :meth:`expr_with`, :meth:`form`): the built-in ones do, so that
    :meth:`eshpc.reference.flatness.FlatReference.table` compiles one C function per family
    (say every Lissajous with a ramp-in) and feeds it the numbers, instead of one per curve.
    A subclass that defines only :meth:`expr` gets a compiled function of its own per curve."""

    duration: float = field(default=10.0)

    def expr(self, t: ca.SX | ca.MX | float) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """The payload position x_L(t) (3-vector) and the yaw psi(t) as CasADi expressions of ``t``."""
        numbers = self.numbers()
        if numbers is None:  # pragma: no cover - abstract
            raise NotImplementedError(f"{type(self).__name__} must define expr(t)")
        return self.expr_with(t, numbers)

    def numbers(self) -> tuple[float, ...] | None:
        """The numbers :meth:`expr_with` builds this curve from, in its order; ``None`` (the
        default) when the curve is written only as :meth:`expr`."""
        return None

    def expr_with(self, t: ca.SX | ca.MX | float, p) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """(x_L(t), psi(t)) built from the numbers ``p`` (a tuple like :meth:`numbers`, or the
        entries of a CasADi symbol): the same expression whether they are numbers or symbols, but
        for CasADi folding operations on constants, so a function with ``p`` as an input gives this
        curve's values to rounding (about 1e-11 relative in the sixth derivatives)."""
        raise NotImplementedError(f"{type(self).__name__} defines no expr_with")  # pragma: no cover - abstract

    def form(self) -> tuple:
        """What fixes the expression of :meth:`expr_with` besides the numbers (the class, and a
        choice of branch such as a ramp of zero): curves of one form share a compiled function."""
        return (type(self),)

    def config(self) -> dict:
        """The trajectory's kind and fields as a JSON-serialisable dict."""
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return {"kind": type(self).__name__, **d}

    def function(self) -> ca.Function:
        """``t -> (x_L, psi)``."""
        t = ca.SX.sym("t")
        p, psi = self.expr(t)
        return ca.Function(type(self).__name__, [t], [p, psi], ["t"], ["x_L", "psi"])

    def sample(self, times: ArrayLike) -> np.ndarray:
        """Payload positions (K, 3) at ``times``."""
        f = self.function()
        return np.array([np.asarray(f(t)[0]).ravel() for t in np.asarray(times, float)])


@dataclass(frozen=True)
class Lissajous(Trajectory):
    """x = c_x + A sin(w t'), y = c_y + A sin(2 w t'), z = c_z, with w = v_peak / (A sqrt 5)
    (the peak speed A w sqrt 5 is reached where both sines cross zero). ``ramp`` seconds of
    smooth time-warp t'(t) start the flight from rest; 0 gives the plain curve."""

    peak_speed: float = 2.4
    amplitude: float = 1.0
    center: tuple = (0.0, 0.0, 1.0)
    # 3 s, not 2: with a 2 s ramp the warp's own acceleration swings the payload of the
    # 3.5 m/s curve to the image's edge (h = 0.01 r_max^2 under the inscribed ellipse) early in
    # the ramp; from 3 s on the ramp is no harder than the curve (chapter *Perception*)
    ramp: float = 3.0
    duration: float = 20.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "peak_speed", finite_number("Lissajous.peak_speed", self.peak_speed, positive=True))
        object.__setattr__(self, "amplitude", finite_number("Lissajous.amplitude", self.amplitude, positive=True))
        object.__setattr__(self, "center", tuple(_vec3("Lissajous.center", self.center)))
        object.__setattr__(self, "duration", finite_number("Lissajous.duration", self.duration, positive=True))
        if not (math.isfinite(self.ramp) and self.ramp >= 0):
            raise ValueError(f"Lissajous.ramp must be >= 0 s, got {self.ramp!r}")

    @property
    def omega(self) -> float:
        """w = v_peak / (A sqrt 5) [rad/s]."""
        return self.peak_speed / (self.amplitude * math.sqrt(5.0))

    def warped_time(self, t: ca.SX | ca.MX | float) -> ca.SX | ca.MX | ca.DM | float:
        """The time-warped t'(t) of the ramp-in (:func:`ramped_time`; ``t`` itself when ``ramp`` is 0)."""
        return ramped_time(t, self.ramp)

    def numbers(self) -> tuple[float, ...]:
        """(w, A, c_x, c_y, c_z, yaw, ramp)."""
        return (self.omega, self.amplitude, *self.center, self.yaw, self.ramp)

    def form(self) -> tuple:
        """Lissajous curves with and without a ramp-in are two forms (the warp is left out at 0)."""
        return (type(self), self.ramp > 0)

    def expr_with(self, t: ca.SX | ca.MX | float, p) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """(x_L(t), psi(t)) of the Lissajous curve with numbers ``p`` (:meth:`numbers`)."""
        w, A, cx, cy, cz, yaw, ramp = (p[i] for i in range(7))
        tw = _warp(t, ramp) if self.ramp > 0 else t
        pos = ca.vertcat(cx + A * ca.sin(w * tw), cy + A * ca.sin(2 * w * tw), cz + 0 * t)
        return pos, yaw + 0 * t


@dataclass(frozen=True)
class StraightLine(Trajectory):
    """Along ``direction`` from ``start``: accelerate over ``accel_time`` to ``max_speed``,
    cruise, decelerate over ``accel_time`` to rest at ``length`` metres."""

    length: float = 6.0
    max_speed: float = 2.0
    accel_time: float = 1.5
    start: tuple = (-3.0, 0.0, 1.0)
    direction: tuple = (1.0, 0.0, 0.0)
    duration: float = 6.5
    yaw: float = 0.0

    def __post_init__(self) -> None:
        for k in ("length", "max_speed", "accel_time", "duration"):
            object.__setattr__(self, k, finite_number(f"StraightLine.{k}", getattr(self, k), positive=True))
        _set_start_and_direction(self)
        accel_dist = self.max_speed * self.accel_time * float(np.polyval(_S_INT, 1.0))
        if 2 * accel_dist > self.length:
            raise ValueError(
                f"StraightLine: reaching {self.max_speed} m/s and stopping needs {2 * accel_dist:.2f} m, "
                f"more than length = {self.length} m; lower max_speed or raise length")

    @property
    def cruise_time(self) -> float:
        """Time spent at ``max_speed`` between the two blends [s]."""
        accel_dist = self.max_speed * self.accel_time * float(np.polyval(_S_INT, 1.0))
        return (self.length - 2 * accel_dist) / self.max_speed

    def numbers(self) -> tuple[float, ...]:
        """(accel_time, cruise_time, max_speed, start (3), direction (3), yaw)."""
        return (self.accel_time, self.cruise_time, self.max_speed, *self.start, *self.direction, self.yaw)

    def expr_with(self, t: ca.SX | ca.MX | float, p) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """(x_L(t), psi(t)) of the straight line with numbers ``p`` (:meth:`numbers`)."""
        Ta, Tc, v = p[0], p[1], p[2]
        # speed v (S(t/Ta) - S((t - Ta - Tc)/Ta)); distance is its integral
        s = v * Ta * (_smoothstep_integral(t / Ta) - _smoothstep_integral((t - Ta - Tc) / Ta))
        return _along(p, 3, s), p[9] + 0 * t


@dataclass(frozen=True)
class PointToPoint(Trajectory):
    """Rest-to-rest move of ``distance`` metres along ``direction`` in ``move_time`` seconds,
    starting at ``t0`` (the paper's dynamically infeasible step: 1.5 m in 1.5 s)."""

    distance: float = 1.5
    move_time: float = 1.5
    t0: float = 1.0
    start: tuple = (0.0, 0.0, 1.0)
    direction: tuple = (1.0, 0.0, 0.0)
    duration: float = 5.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        for k in ("distance", "move_time", "duration"):
            object.__setattr__(self, k, finite_number(f"PointToPoint.{k}", getattr(self, k), positive=True))
        _set_start_and_direction(self)

    def numbers(self) -> tuple[float, ...]:
        """(distance, move_time, t0, start (3), direction (3), yaw)."""
        return (self.distance, self.move_time, self.t0, *self.start, *self.direction, self.yaw)

    def expr_with(self, t: ca.SX | ca.MX | float, p) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """(x_L(t), psi(t)) of the rest-to-rest move with numbers ``p`` (:meth:`numbers`)."""
        s = p[0] * smoothstep((t - p[2]) / p[1])
        return _along(p, 3, s), p[9] + 0 * t


@dataclass(frozen=True)
class Hover(Trajectory):
    """The payload held at ``position``."""

    position: tuple = (0.0, 0.0, 1.0)
    duration: float = 10.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", tuple(_vec3("Hover.position", self.position)))
        object.__setattr__(self, "duration", finite_number("Hover.duration", self.duration, positive=True))

    def numbers(self) -> tuple[float, ...]:
        """(position (3), yaw)."""
        return (*self.position, self.yaw)

    def expr_with(self, t: ca.SX | ca.MX | float, p) -> tuple[ca.SX | ca.MX | ca.DM, ca.SX | ca.MX | float]:
        """(x_L(t), psi(t)) of the fixed point with numbers ``p`` (:meth:`numbers`)."""
        return ca.vertcat(p[0] + 0 * t, p[1] + 0 * t, p[2] + 0 * t), p[3] + 0 * t


#: trajectory name -> its class (:func:`trajectory_from_name`)
TRAJECTORIES = {"lissajous": Lissajous, "line": StraightLine, "step": PointToPoint, "hover": Hover}


def trajectory_from_name(name: str, **kwargs: Any) -> Trajectory:
    """Build a trajectory by its CLI name; unknown names list the valid ones."""
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {name!r}; valid: {', '.join(TRAJECTORIES)}")
    return TRAJECTORIES[name](**kwargs)
