"""Linear analysis with python-control: the hover linearisation of the taut system and
the ideal error loops behind the W matrices.

The 22-state model has redundant coordinates (``|q| = 1``, ``|x_L - x_Q| = l``, x_L^C is a
function of the rest), so it is linearised in the minimal chart

    z = (x_Q, v_Q, cable angles a, b and their rates, attitude angles phi, omega),  16 states,

with xi = (sin b, -sin a cos b, -cos a cos b) (a about world x, b about world y) and
q = exp(phi / 2) as a quaternion.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.model.dynamics import camera_position_expr, dynamics_expr, hover_input
from eshpc.params import SystemParams
from eshpc.state import NR, NU

if TYPE_CHECKING:
    import control
    from numpy.typing import ArrayLike

__all__ = ["hover_linearization", "MINIMAL_STATE_NAMES", "pd_error_system"]

#: names of the 16 minimal coordinates of :func:`hover_linearization`, in order
MINIMAL_STATE_NAMES = ["x_Q", "y_Q", "z_Q", "vx_Q", "vy_Q", "vz_Q", "a", "b", "a_dot", "b_dot",
                       "phi_x", "phi_y", "phi_z", "omega_x", "omega_y", "omega_z"]


def _chart(params: SystemParams, z, position):
    xQ = ca.DM(position) + z[0:3]
    vQ = z[3:6]
    a, b, ad, bd = z[6], z[7], z[8], z[9]
    xi = ca.vertcat(ca.sin(b), -ca.sin(a) * ca.cos(b), -ca.cos(a) * ca.cos(b))
    xi_dot = ca.jtimes(xi, ca.vertcat(a, b), ca.vertcat(ad, bd))
    phi = z[10:13]
    th = ca.sqrt(ca.dot(phi, phi) + 1e-30)
    q = ca.vertcat(ca.cos(th / 2), ca.sin(th / 2) * phi / th)
    x = ca.vertcat(xQ + params.l * xi, vQ + params.l * xi_dot, xQ, vQ, q, z[13:16], ca.DM.zeros(3))
    x = ca.vertcat(x[0:NR], camera_position_expr(params, x))
    return x


def hover_linearization(params: SystemParams = SystemParams(), position: ArrayLike = (0.0, 0.0, 1.0)
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the taut system at hover in the 16-state minimal chart, inputs
    u - u_hover = (f - (m_Q + m_L) g, tau)."""
    z = ca.SX.sym("z", 16)
    u = ca.SX.sym("u", NU)
    x = _chart(params, z, position)
    G = ca.Function("G", [z], [ca.jacobian(x, z)])
    xs = ca.SX.sym("x", x.shape[0])
    xdot = dynamics_expr(params, xs, u, 1)
    fx = ca.Function("fx", [xs, u], [ca.jacobian(xdot, xs), ca.jacobian(xdot, u)])
    chart = ca.Function("chart", [z], [x])
    z0 = np.zeros(16)
    u0 = hover_input(params)
    Gm = np.asarray(G(z0))
    Ax, Bu = (np.asarray(M) for M in fx(chart(z0), u0))
    P = np.linalg.pinv(Gm)  # the flow is tangent to the chart's image, so this is exact
    # phi near zero: the quaternion entries are smooth in phi, Jacobian w.r.t. phi well defined
    return P @ Ax @ Gm, P @ Bu


def pd_error_system(k: float, kv: float, m: float) -> control.StateSpace:
    """State-space model of one axis of the ideal loop m e'' = -k e - kv e' (python-control)."""
    import control

    A = np.array([[0.0, 1.0], [-k / m, -kv / m]])
    return control.ss(A, np.zeros((2, 1)), np.eye(2), np.zeros((2, 1)))
