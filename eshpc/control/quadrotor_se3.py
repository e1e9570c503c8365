"""Geometric SE(3) position controller for the quadrotor alone (Lee, Leok and
McClamroch, CDC 2010), used in the first chapter to hold the vehicle while the
payload swings, drops and is caught.

It knows about the payload only through a mass feed-forward (m_Q + s m_L); it does
not damp the pendulum. That is the point of the first chapter's demos: the payload
keeps swinging, which is what the payload-aware controllers of later chapters fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from eshpc.model.so3 import attitude_error_np, quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.state import NU, X, U
from eshpc.validate import positive_fields

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["SE3Gains", "QuadrotorSE3Controller"]


@dataclass(frozen=True)
class SE3Gains:
    """Position (k_x, k_v) and attitude (k_R, k_omega, multiplying J) gains.
    Defaults give a ~1.5 rad/s translational and ~20 rad/s attitude bandwidth."""

    k_x: float = 2.5
    k_v: float = 2.0
    k_R: float = 400.0
    k_omega: float = 40.0

    def __post_init__(self) -> None:
        positive_fields(self, ("k_x", "k_v", "k_R", "k_omega"))


class QuadrotorSE3Controller:
    """Hold the quadrotor at ``position`` with yaw ``yaw`` (Lee et al. 2010, eqs. 15-16):
    f = -(-k_x e_x - k_v e_v + m g e3) . R e3 with m = m_Q + s m_L,
    tau = J(-k_R e_R - k_omega e_omega) + omega x J omega (gains scaled by J)."""

    name = "se3-quadrotor"

    def __init__(self, params: SystemParams = SystemParams(), position: ArrayLike = (0.0, 0.0, 1.0),
                 yaw: float = 0.0, gains: SE3Gains = SE3Gains()):
        self.params = params
        self.position = np.asarray(position, dtype=float).reshape(3)
        self.yaw = float(yaw)
        self.gains = gains
        self.diagnostics: dict[str, float] = {}

    def reset(self) -> None:
        """Clear the diagnostics (before a flight)."""
        self.diagnostics = {}

    def config(self) -> dict:
        """The set-point and gains as a JSON-serialisable dict (recorded with a flight)."""
        return {"position": self.position.tolist(), "yaw": self.yaw, "gains": vars(self.gains)}

    def __call__(self, t: float, x: np.ndarray, s: int) -> np.ndarray:
        p, g = self.params, self.gains
        m = p.m_Q + s * p.m_L
        e3 = np.array([0.0, 0.0, 1.0])
        R = quat_to_rot_np(x[X.q])
        omega = x[X.omega]
        e_x = x[X.xQ] - self.position
        e_v = x[X.vQ]
        F = -g.k_x * m * e_x - g.k_v * m * e_v + m * p.g * e3
        b3 = F / np.linalg.norm(F)
        b1d = np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])
        b2 = np.cross(b3, b1d)
        b2 /= np.linalg.norm(b2)
        Rd = np.column_stack([np.cross(b2, b3), b2, b3])
        e_R = attitude_error_np(R, Rd)
        e_w = omega  # set-point: omega_d = 0
        J = p.J
        tau = J @ (-g.k_R * e_R - g.k_omega * e_w) + np.cross(omega, J @ omega)
        u = np.zeros(NU)
        u[U.f] = F @ (R @ e3)
        u[U.tau] = tau
        self.diagnostics = {"e_x_norm": float(np.linalg.norm(e_x)), "e_R_norm": float(np.linalg.norm(e_R))}
        return u
