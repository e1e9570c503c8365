"""Geometric controller for the quadrotor with a suspended payload, in both modes.

Taut (s = 1): the payload position loop, cable direction loop and attitude loop of
Sreenath, Lee and Kumar (CDC 2013), with the desired cable direction's derivatives taken
from the flat reference (the usual practical simplification; the paper's proof uses the
derivatives of the feedback-corrected direction)::

    A    = -k_x e_xL - k_v e_vL + (m_Q + m_L)(a_L,d + g e3) + m_Q l |xi_dot|^2 xi
    xi_c = -A / |A|
    F    = (A . xi) xi + m_Q l P_xi [k_q (xi - xi_c) + k_d (xi_dot - xi_c_dot) - xi_c_ddot]

(the cable loop is written with xi_dot rather than Sreenath's cable angular velocity;
P_xi = I - xi xi^T projects onto the plane normal to the cable)

::

    f    = F . R e3,   attitude: Lee, Leok, McClamroch (2010) towards b3 = F / |F|

Slack (s = 0): the quadrotor alone tracks the flat reference's x_Q, v_Q, a_Q with its own
mass, and the same attitude loop; the payload is in free fall and nothing can act on it
until the cable catches it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from eshpc.control.lyapunov import LoopBandwidths
from eshpc.reference.flatness import FlatReference
from eshpc.params import SystemParams
from eshpc.model.so3 import attitude_error_np, quat_to_rot_np
from eshpc.model.so3 import hat_np as _hat
from eshpc.state import NU, U, X

__all__ = ["GeometricGains", "GeometricPayloadController"]

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class GeometricGains(LoopBandwidths):
    """Natural frequencies [rad/s] and damping ratios of the three nested loops (payload
    position, cable direction, attitude) and of the slack-mode quadrotor loop; the controller
    scales them by the relevant masses and inertia. The payload, attitude and quadrotor loops
    are those of :class:`~eshpc.control.lyapunov.LoopBandwidths` (the ES-CLF gains matched to
    this controller are :func:`~eshpc.control.lyapunov.clf_gains_for` of these gains)."""

    w_cable: float = 7.0
    z_cable: float = 0.9


class GeometricPayloadController:
    """Track a :class:`~eshpc.reference.flatness.FlatReference` in both cable modes.

    ``__call__(t, x, s)`` returns u = [f, tau]; ``diagnostics`` holds the thrust
    direction error and the desired cable direction after each call."""

    name = "geometric"

    def __init__(self, params: SystemParams, reference: FlatReference, gains: GeometricGains = GeometricGains(),
                 max_thrust: float | None = None):
        if not isinstance(reference, FlatReference):
            raise ValueError(f"reference must be a FlatReference, got {type(reference).__name__}")
        self.params = params
        self.reference = reference
        self.gains = gains
        self.max_thrust = max_thrust
        self.diagnostics: dict[str, float] = {}

    def reset(self) -> None:
        """Clear the diagnostics (before a flight)."""
        self.diagnostics = {}

    def config(self) -> dict:
        """The gains, trajectory and thrust limit as a JSON-serialisable dict (recorded with a flight)."""
        return {"gains": asdict(self.gains), "trajectory": self.reference.trajectory.config(),
                "max_thrust": self.max_thrust}

    def __call__(self, t: float, x: np.ndarray, s: int) -> np.ndarray:
        p, g = self.params, self.gains
        r = self.reference.at(t)
        R = quat_to_rot_np(x[X.q])
        omega = x[X.omega]
        if s == 1:
            F, w_d, wdot_d = self._taut_force(x, r)
        else:
            M = p.m_Q
            e_x, e_v = x[X.xQ] - r["x_Q"], x[X.vQ] - r["v_Q"]
            F = M * (-g.w_quad**2 * e_x - 2 * g.z_quad * g.w_quad * e_v + r["a_Q"] + p.g * _E3)
            w_d, wdot_d = r["omega_d"], r["omega_dot_d"]
        f = float(F @ (R @ _E3))
        if self.max_thrust is not None:
            f = min(max(f, 0.0), self.max_thrust)
        # attitude loop (Lee et al. 2010) towards b3 = F/|F| with the reference's yaw
        b3 = F / np.linalg.norm(F)
        b1c = np.array([np.cos(r["psi"]), np.sin(r["psi"]), 0.0])
        b2 = np.cross(b3, b1c)
        b2 /= np.linalg.norm(b2)
        Rc = np.column_stack([np.cross(b2, b3), b2, b3])
        e_R = attitude_error_np(R, Rc)
        e_w = omega - R.T @ Rc @ w_d
        J = p.J
        tau = J @ (-g.w_att**2 * e_R - 2 * g.z_att * g.w_att * e_w) + np.cross(omega, J @ omega) \
            - J @ (_hat(omega) @ R.T @ Rc @ w_d - R.T @ Rc @ wdot_d)
        u = np.zeros(NU)
        u[U.f] = f
        u[U.tau] = tau
        self.diagnostics = {"e_R_norm": float(np.linalg.norm(e_R)), "thrust": f}
        return u

    def _taut_force(self, x, r):
        p, g = self.params, self.gains
        M = p.m_Q + p.m_L
        xi = (x[X.xL] - x[X.xQ]) / p.l
        xi_dot = (x[X.vL] - x[X.vQ]) / p.l
        e_x, e_v = x[X.xL] - r["x_L"], x[X.vL] - r["v_L"]
        A = M * (-g.w_load**2 * e_x - 2 * g.z_load * g.w_load * e_v + r["a_L"] + p.g * _E3) \
            + p.m_Q * p.l * (xi_dot @ xi_dot) * xi
        xi_c = -A / np.linalg.norm(A)
        # cable direction loop. Across the cable, m_Q l xi'' = -(f R e3)_perp, so the force
        # component normal to xi places xi'' = xi_c'' - k_q (xi - xi_c) - k_d (xi' - xi_c')
        # (the desired direction's rates are the flat reference's)
        P = np.eye(3) - np.outer(xi, xi)
        e_xi = P @ (xi - xi_c)
        e_dxi = xi_dot - r["xi_dot"]
        mql = p.m_Q * p.l
        F_perp = mql * P @ (g.w_cable**2 * e_xi + 2 * g.z_cable * g.w_cable * e_dxi - r["xi_ddot"])
        F = (A @ xi) * xi + F_perp
        return F, r["omega_d"], r["omega_dot_d"]
