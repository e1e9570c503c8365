"""Physical parameters of the quadrotor-payload system.

Defaults are the paper's Table II (``tab:simulation_parameters``) and the camera
extrinsics from the first author's public development code (see the book's
introduction for sources).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eshpc.validate import finite_number

__all__ = ["SystemParams"]

_SQRT1_2 = math.sqrt(0.5)


def _as_vector(name: str, value: Any, size: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else None
    except (TypeError, ValueError):
        raise ValueError(f"SystemParams.{name} must be {size} numbers, got {value!r}") from None
    if arr is None or arr.shape != (size,):
        raise ValueError(f"SystemParams.{name} must have shape ({size},), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"SystemParams.{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SystemParams:
    """Parameters of the quadrotor with a cable-suspended point-mass payload.

    Field names follow the paper's symbols (Section III, Table II):

    * m_Q : quadrotor mass [kg] (Table II: 0.715)
    * m_L : payload mass [kg] (Table II: 0.103)
    * l : cable length [m] (Table II: 0.481)
    * J : 3x3 inertia matrix of the quadrotor in its body frame [kg m^2] (Table II: 0.002 I3)
    * g : gravity [m/s^2] (9.81)
    * camera_position : camera origin in the quadrotor frame, x^Q_C [m]
    * camera_quaternion : rotation quadrotor -> camera, q_QC = (w, x, y, z), unit norm.
      The default (0, -1/sqrt2, 1/sqrt2, 0) makes the camera look straight down:
      camera x = -body y, camera y = -body x, camera z = -body z.

    Every field is validated; a bad value raises ``ValueError`` naming the field.
    Instances are immutable; use :meth:`replace` to derive a variant
    (e.g. ``p.replace(m_L=1.5 * p.m_L)`` for the +50 % payload-mass mismatch).
    """

    m_Q: float = 0.715
    m_L: float = 0.103
    l: float = 0.481
    J: Any = field(default_factory=lambda: 0.002 * np.eye(3))
    g: float = 9.81
    camera_position: Any = field(default_factory=lambda: np.array([0.0, 0.0, -0.075]))
    camera_quaternion: Any = field(default_factory=lambda: np.array([0.0, -_SQRT1_2, _SQRT1_2, 0.0]))

    def __post_init__(self) -> None:
        for name in ("m_Q", "m_L", "l", "g"):
            object.__setattr__(self, name, finite_number(f"SystemParams.{name}", getattr(self, name), positive=True))
        try:
            J = np.array(self.J, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"SystemParams.J must be a 3x3 matrix, got {self.J!r}") from None
        if J.shape != (3, 3):
            raise ValueError(f"SystemParams.J must have shape (3, 3), got shape {J.shape}")
        if not np.all(np.isfinite(J)):
            raise ValueError(f"SystemParams.J must be finite, got {J.tolist()}")
        if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(J).max())):
            raise ValueError(f"SystemParams.J must be symmetric, got {J.tolist()}")
        eig = np.linalg.eigvalsh(J)
        if eig.min() <= 0.0:
            raise ValueError(
                f"SystemParams.J must be positive definite, got eigenvalues {eig.tolist()}"
            )
        J.setflags(write=False)
        object.__setattr__(self, "J", J)
        object.__setattr__(
            self, "camera_position", _as_vector("camera_position", self.camera_position, 3)
        )
        q = _as_vector("camera_quaternion", self.camera_quaternion, 4)
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise ValueError(
                "SystemParams.camera_quaternion must be a unit quaternion (w, x, y, z), "
                f"got {q.tolist()} with norm {np.linalg.norm(q):.6g}"
            )
        object.__setattr__(self, "camera_quaternion", q)

    def __repr__(self) -> str:
        J = self.J
        Js = f"{J[0, 0]:g} I3" if np.allclose(J, J[0, 0] * np.eye(3)) else repr(J.tolist())
        cp = ", ".join(f"{v:g}" for v in self.camera_position)
        cq = ", ".join(f"{v:.4g}" for v in self.camera_quaternion)
        return (f"SystemParams(m_Q={self.m_Q:g} kg, m_L={self.m_L:g} kg, l={self.l:g} m, J={Js} kg m^2, "
                f"g={self.g:g} m/s^2, camera_position=({cp}) m, camera_quaternion=({cq}))")

    # -- derived quantities -------------------------------------------------
    @property
    def total_mass(self) -> float:
        """m_Q + m_L [kg]."""
        return self.m_Q + self.m_L

    @property
    def reduced_mass(self) -> float:
        """m_Q m_L / (m_Q + m_L) [kg]: the mass that feels the cable impulse."""
        return self.m_Q * self.m_L / (self.m_Q + self.m_L)

    @property
    def inertia_eigenvalues(self) -> tuple[float, float]:
        """(lambda_m, lambda_M): smallest and largest eigenvalue of J (paper eq. rotational_error_bounds_inertia)."""
        eig = np.linalg.eigvalsh(self.J)
        return float(eig[0]), float(eig[-1])

    def replace(self, **changes: Any) -> "SystemParams":
        """A validated copy with some fields changed."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            valid = ", ".join(f.name for f in dataclasses.fields(self))
            raise ValueError(f"SystemParams has no field(s) {sorted(unknown)}; valid: {valid}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dictionary (for result provenance)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "SystemParams":
        """Inverse of :meth:`to_dict`, validated; unknown keys are an error."""
        if not isinstance(data, dict):
            raise ValueError(f"SystemParams.from_dict expects a dict, got {type(data).__name__}")
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - valid
        if unknown:
            raise ValueError(
                f"unknown SystemParams field(s) {sorted(unknown)}; valid: {sorted(valid)}"
            )
        return cls(**data)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SystemParams):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(sorted(self.to_dict().items())))
