"""The hybrid quadrotor-payload model of the paper's Section III, written once.

Everything that needs the dynamics (the plant simulator, the controllers, the
estimator) builds on :func:`dynamics_expr`; the public constructors wrap it in
CasADi ``Function`` objects.

Conventions: ``xi = (x_L - x_Q) / l`` is the cable direction from quadrotor to
payload (eq. quad_load_geometry), ``s = 1`` taut, ``s = 0`` slack, ``e3 = (0, 0, 1)``.

Beyond the paper, the expressions accept exogenous forces ``F_L`` (on the payload),
``F_Q`` (on the quadrotor) and a moment ``tau_ext`` (on the quadrotor, body frame);
with all three zero they reduce exactly to the paper's equations. The simulator
uses them for the disturbance experiments of Section VI.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.params import SystemParams
from eshpc.model.so3 import hamilton_plus, quat_to_rot
from eshpc.state import NU, NX, U, X

if TYPE_CHECKING:
    from typing import Any

__all__ = [
    "hover_input",
    "dynamics_expr",
    "tension_expr",
    "camera_position_expr",
    "camera_frame_expr",
    "hybrid_dynamics",
    "cable_tension",
    "control_affine",
    "payload_in_camera",
    "plant_dynamics",
    "held_payload_dynamics",
    "held_payload_tension",
    "NW",
]


def hover_input(params: SystemParams) -> np.ndarray:
    """The input that holds the whole system still, taut cable at rest: f = (m_Q + m_L) g, tau = 0
    (the equilibrium of eq. hybrid_dynamics_control_affine with s = 1)."""
    u = np.zeros(NU)
    u[U.f] = params.total_mass * params.g
    return u

#: number of exogenous inputs w = [F_L (3), F_Q (3), tau_ext (3)]
NW = 9

_E3 = ca.DM([0.0, 0.0, 1.0])


def _parts(params: SystemParams, x, u):
    R = quat_to_rot(x[X.q])
    xi = (x[X.xL] - x[X.xQ]) / params.l
    xi_dot = (x[X.vL] - x[X.vQ]) / params.l
    thrust_w = u[U.f] * ca.mtimes(R, _E3)  # f R e3
    return R, xi, xi_dot, thrust_w


def tension_expr(params: SystemParams, x: ca.SX | ca.MX, u: ca.SX | ca.MX, F_L: ca.SX | ca.MX | ca.DM | float = 0,
                 F_Q: ca.SX | ca.MX | ca.DM | float = 0) -> ca.SX | ca.MX:
    """Cable tension f_c (paper eq. for f_c, generalised to external forces).

    f_c = m_L m_Q / (m_L + m_Q) (l ``|xi_dot|^2`` + xi.F_L / m_L - xi.(f R e3 + F_Q) / m_Q),
    which for F_L = F_Q = 0 is the paper's
    f_c = m_L / (m_L + m_Q) (l m_Q ``|xi_dot|^2`` - xi.(R e3 f)).
    """
    _, xi, xi_dot, thrust_w = _parts(params, x, u)
    F_L = ca.DM.zeros(3) if isinstance(F_L, (int, float)) else F_L
    F_Q = ca.DM.zeros(3) if isinstance(F_Q, (int, float)) else F_Q
    mu = params.reduced_mass
    return mu * (
        params.l * ca.dot(xi_dot, xi_dot)
        + ca.dot(xi, F_L) / params.m_L
        - ca.dot(xi, thrust_w + F_Q) / params.m_Q
    )


def camera_position_expr(params: SystemParams, x: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """x_L^C = R(q_CW) (x_L - x_Q) - R(q_CQ) x^Q_C  (paper eq. loadpos_in_cam_fram)."""
    return camera_frame_expr(params, quat_to_rot(x[X.q]), x[X.xL] - x[X.xQ])


def camera_frame_expr(params: SystemParams, R, d):
    """The camera-frame position of a point ``d`` from the quadrotor (world frame) with the
    vehicle's attitude ``R``: R_QC^T (R^T d - x^Q_C), the body of eq. loadpos_in_cam_fram ((8)),
    for callers that hold R already (the estimator's kernel)."""
    R_QC = quat_to_rot(ca.DM(params.camera_quaternion))
    return ca.mtimes(R_QC.T, ca.mtimes(R.T, d) - ca.DM(params.camera_position))


def _camera_velocity(params: SystemParams, x, R):
    """Time derivative of x_L^C (paper eq. for the camera-frame payload velocity):
    x_L^C x omega^C + R(q_CQ) (x^Q_C x omega) + R(q_CW) (v_L - v_Q), omega^C = R(q_CQ) omega."""
    R_CQ = quat_to_rot(ca.DM(params.camera_quaternion)).T
    omega = x[X.omega]
    omega_c = ca.mtimes(R_CQ, omega)
    t_c = ca.DM(params.camera_position)
    return (
        ca.cross(x[X.xLC], omega_c)
        + ca.mtimes(R_CQ, ca.cross(t_c, omega))
        + ca.mtimes(ca.mtimes(R_CQ, R.T), x[X.vL] - x[X.vQ])
    )


def _attitude_rates(params: SystemParams, x, u, tau_ext):
    """Quaternion kinematics and Euler's equation (paper eqs. hybrid_system_dynamics,
    quad_rotation_dynamics): q_dot = 1/2 Lambda^+(q) [0; omega],
    omega_dot = J^-1 (tau + tau_ext - omega x J omega)."""
    J = ca.DM(params.J)
    omega = x[X.omega]
    q_dot = 0.5 * ca.mtimes(hamilton_plus(x[X.q]), ca.vertcat(0, omega))
    omega_dot = ca.solve(J, u[U.tau] + tau_ext - ca.cross(omega, ca.mtimes(J, omega)))
    return q_dot, omega_dot


def _split_w(w):
    if w is None:
        z = ca.DM.zeros(3)
        return z, z, z
    return w[0:3], w[3:6], w[6:9]


def dynamics_expr(params: SystemParams, x: ca.SX | ca.MX, u: ca.SX | ca.MX, s: ca.SX | ca.MX | float,
                  w: ca.SX | ca.MX | None = None) -> ca.SX | ca.MX:
    """x_dot of the hybrid system (paper eqs. hybrid_system_dynamics to
    hybrid_dynamics_control_affine) as a CasADi expression.

    x_L_dot = v_L,   v_L_dot = -f_c/m_L xi s - g e3 (+ F_L/m_L)
    x_Q_dot = v_Q,   v_Q_dot = f/m_Q R e3 - g e3 + f_c/m_Q xi s (+ F_Q/m_Q)
    q_dot = 1/2 Lambda^+(q) [0; omega],  omega_dot = J^-1 (tau - omega x J omega) (+ tau_ext)
    x_L^C_dot as the time derivative of eq. loadpos_in_cam_fram (the paper's unlabelled eq. 9).
    ``w`` = [F_L, F_Q, tau_ext] or None for the paper's undisturbed model.
    """
    F_L, F_Q, tau_ext = _split_w(w)
    R, xi, _, thrust_w = _parts(params, x, u)
    fc = tension_expr(params, x, u, F_L, F_Q)
    g = params.g
    aL = -fc / params.m_L * xi * s - g * _E3 + F_L / params.m_L
    aQ = thrust_w / params.m_Q - g * _E3 + fc / params.m_Q * xi * s + F_Q / params.m_Q
    q_dot, omega_dot = _attitude_rates(params, x, u, tau_ext)
    return ca.vertcat(x[X.vL], aL, x[X.vQ], aQ, q_dot, omega_dot, _camera_velocity(params, x, R))


def _checked(fn):
    """Reject anything but a SystemParams with a message that says so (not an AttributeError
    from deep inside the expression graph)."""
    @functools.wraps(fn)
    def wrapper(params: SystemParams = SystemParams(), *args: Any, **kw: Any) -> Any:
        if not isinstance(params, SystemParams):
            raise ValueError(f"{fn.__name__}: params must be an eshpc.SystemParams, got {type(params).__name__}")
        return fn(params, *args, **kw)
    return wrapper


def _symbols():
    return ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("s")


@_checked
@functools.lru_cache(maxsize=32)
def hybrid_dynamics(params: SystemParams = SystemParams()) -> ca.Function:
    """CasADi ``Function`` ``(x[22], u[4], s) -> xdot[22]``: the paper's hybrid model
    (eq. hybrid_dynamics_control_affine) with s = 1 taut and s = 0 slack."""
    x, u, s = _symbols()
    return ca.Function(
        "hybrid_dynamics", [x, u, s], [dynamics_expr(params, x, u, s)], ["x", "u", "s"], ["xdot"]
    )


@_checked
@functools.lru_cache(maxsize=32)
def cable_tension(params: SystemParams = SystemParams()) -> ca.Function:
    """CasADi ``Function`` ``(x[22], u[4]) -> f_c``, the taut-mode cable tension
    (paper eq. for f_c). Negative values mean the cable cannot stay taut."""
    x, u, _ = _symbols()
    return ca.Function("cable_tension", [x, u], [tension_expr(params, x, u)], ["x", "u"], ["f_c"])


@_checked
@functools.lru_cache(maxsize=32)
def control_affine(params: SystemParams = SystemParams()) -> tuple[ca.Function, ca.Function]:
    """The split x_dot = f(x, s) + g(x, s) u of eq. (hybrid_dynamics_control_affine):
    ``(f, g)`` with f: (x, s) -> R^22 and g: (x, s) -> R^{22x4}.

    The model is affine in u (the tension is linear in the thrust), so g is the exact
    input Jacobian and f the drift at u = 0."""
    x, u, s = _symbols()
    xdot = dynamics_expr(params, x, u, s)
    g_expr = ca.jacobian(xdot, u)
    f_expr = ca.substitute(xdot, u, ca.DM.zeros(NU))
    g_expr = ca.substitute(g_expr, u, ca.DM.zeros(NU))
    return (
        ca.Function("f_drift", [x, s], [f_expr], ["x", "s"], ["f"]),
        ca.Function("g_input", [x, s], [g_expr], ["x", "s"], ["g"]),
    )


@_checked
@functools.lru_cache(maxsize=32)
def payload_in_camera(params: SystemParams = SystemParams()) -> ca.Function:
    """CasADi ``Function`` ``x[22] -> x_L^C[3]`` (eq. loadpos_in_cam_fram), computed
    from positions and attitude (not from the x_L^C entries of x)."""
    x, _, _ = _symbols()
    return ca.Function("payload_in_camera", [x], [camera_position_expr(params, x)], ["x"], ["xLC"])


@_checked
@functools.lru_cache(maxsize=32)
def plant_dynamics(params: SystemParams = SystemParams()) -> ca.Function:
    """``(x, u, s, w[9]) -> xdot``: the same model with exogenous inputs
    w = [F_L (payload force, W), F_Q (quadrotor force, W), tau_ext (moment, body)]."""
    x, u, s = _symbols()
    w = ca.SX.sym("w", NW)
    return ca.Function(
        "plant_dynamics", [x, u, s, w], [dynamics_expr(params, x, u, s, w)],
        ["x", "u", "s", "w"], ["xdot"],
    )


def held_payload_tension_expr(params: SystemParams, x: ca.SX | ca.MX, u: ca.SX | ca.MX, a_L: ca.SX | ca.MX,
                              F_Q: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """Tension when the payload's motion is prescribed (held by a gripper, i.e. the
    infinite-payload-mass limit): from xi.(a_L - a_Q) = -l ``|xi_dot|^2``,
    f_c = m_Q (xi.a_L + l ``|xi_dot|^2`` + g xi.e3) - xi.(f R e3 + F_Q)."""
    _, xi, xi_dot, thrust_w = _parts(params, x, u)
    return params.m_Q * (
        ca.dot(xi, a_L) + params.l * ca.dot(xi_dot, xi_dot) + params.g * xi[2]
    ) - ca.dot(xi, thrust_w + F_Q)


@_checked
@functools.lru_cache(maxsize=32)
def held_payload_tension(params: SystemParams = SystemParams()) -> ca.Function:
    """``(x, u, w[9]) -> f_c`` with w = [a_L (prescribed payload acceleration), F_Q, tau_ext]."""
    x, u, _ = _symbols()
    w = ca.SX.sym("w", NW)
    return ca.Function(
        "held_payload_tension", [x, u, w], [held_payload_tension_expr(params, x, u, w[0:3], w[3:6])],
        ["x", "u", "w"], ["f_c"],
    )


@_checked
@functools.lru_cache(maxsize=32)
def held_payload_dynamics(params: SystemParams = SystemParams()) -> ca.Function:
    """``(x, u, s, w[9]) -> xdot`` when a gripper prescribes the payload's motion;
    w = [a_L (prescribed payload acceleration), F_Q, tau_ext]. The quadrotor feels the
    cable tension when taut (s = 1) exactly as in the free model."""
    x, u, s = _symbols()
    w = ca.SX.sym("w", NW)
    a_L, F_Q, tau_ext = w[0:3], w[3:6], w[6:9]
    R, xi, _, thrust_w = _parts(params, x, u)
    fc = held_payload_tension_expr(params, x, u, a_L, F_Q)
    aQ = thrust_w / params.m_Q - params.g * _E3 + fc / params.m_Q * xi * s + F_Q / params.m_Q
    q_dot, omega_dot = _attitude_rates(params, x, u, tau_ext)
    xdot = ca.vertcat(x[X.vL], a_L, x[X.vQ], aQ, q_dot, omega_dot, _camera_velocity(params, x, R))
    return ca.Function("held_payload_dynamics", [x, u, s, w], [xdot], ["x", "u", "s", "w"], ["xdot"])
