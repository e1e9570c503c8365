"""The hybrid ES-CLF of the paper's Section IV-B to IV-E.

::

    V(x, x_ref, s) = V_xQ + V_q + s V_xL                          (eq. lyapunov_translation)
    V_xQ = 1/2 k_q |e_xQ|^2 + 1/2 m_Q |e_vQ|^2 + c_1 e_xQ . e_vQ   (eq. lyapunov_translation_quad)
    V_q  = k_R Psi(R, R_d) + 1/2 e_w . J e_w + c_2 e_R . e_w       (eq. lyapunov_rotational_quad)
    V_xL = 1/2 k_l |e_xL|^2 + 1/2 m_L |e_vL|^2 + c_3 e_xL . e_vL   (eq. lyapunov_translation_load)

with e_R = 1/2 (R_d^T R - R^T R_d)^vee, e_w = omega - R^T R_d omega_d,
Psi = 1/2 tr(I - R_d^T R), and the decay condition V-dot <= ``-|z|^2_W``
(eq. lyapunov_inequality_dot), ``z = (|e_xQ|, |e_vQ|, |e_R|, |e_w|, |e_xL|, |e_vL|)``.

The reference is a 19-vector r laid out like the first 19 entries of the state,
r = [x_L,d, v_L,d, x_Q,d, v_Q,d, q_d, omega_d], and V-dot is the Lie derivative
dV/dx f(x, u, s) + dV/dr r_dot, so the reference's own motion is included.

The bound matrices, including the corrections the numerical verification in the book
found necessary, are in :func:`bound_matrices`; the paper's matrices as printed are in
:func:`paper_bound_matrices`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np

from eshpc.control.actuators import RotorLimits
from eshpc.model.dynamics import dynamics_expr
from eshpc.params import SystemParams
from eshpc.model.so3 import attitude_errors, quat_to_rot
from eshpc.state import NR, NU, NX, X
from eshpc.validate import positive_fields

__all__ = ["ClfGains", "LoopBandwidths", "derive_gains", "matched_gains", "clf_gains_for", "bound_matrices", "paper_bound_matrices", "check_gains",
           "clf_expressions", "clf_functions", "PSI_MAX", "decay_condition", "DecayMargin", "decay_margin",
           "box_minimum", "guaranteed_rate"]

#: largest Psi on which the rotational upper bound ``Psi <= 2 |e_R|^2`` holds (120 deg of error)
PSI_MAX = 1.5


@dataclass(frozen=True)
class ClfGains:
    """ES-CLF gains (paper Sections IV-C, IV-D, VI-A).

    Default: the set in the first author's development code (late 2024):
    k_q = 20, c_1 = 1, k_vq = 1.35; k_R = 20, c_2 = 0.05, k_omega = 0.375;
    k_l = 399.15, c_3 = 2, k_vl = 2.35. All its bound and decay matrices are positive
    definite (checked by :func:`check_gains`)."""

    k_q: float = 20.0
    c_1: float = 1.0
    k_R: float = 20.0
    c_2: float = 0.05
    k_l: float = 399.15
    c_3: float = 2.0
    k_vq: float = 1.35
    k_omega: float = 0.375
    k_vl: float = 2.35

    def __post_init__(self) -> None:
        positive_fields(self, asdict(self))

    def to_dict(self) -> dict:
        """The gains as a dict (JSON-serialisable)."""
        return asdict(self)


def _spd_margin(M):
    return float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())


def derive_gains(params: SystemParams = SystemParams(), c_1: float = 1.0, c_2: float = 0.05,
                 c_3: float = 2.0, margin: float = 1.5) -> ClfGains:
    """Gains for which every matrix of :func:`bound_matrices` is positive definite.

    For each pair the damping is k_v = c + 0.35 (the development code's choice; any
    k_v > c works) and the stiffness is ``margin`` times the least value that makes both
    the lower bound and the decay matrix positive definite:

    * translations (mass m): k_p m > c^2 and k_p > c k_v^2 / (4 m (k_v - c));
    * rotation: k_R lambda_m > c_2^2 and k_R > c_2 lambda_M k_w^2 / (4 lambda_m^2 (k_w - c_2))."""
    if margin <= 1.0:
        raise ValueError(f"margin must be > 1 to leave the matrices strictly positive definite, got {margin!r}")
    lm, lM = params.inertia_eigenvalues

    def translational(m: float, c: float) -> tuple[float, float]:
        kv = c + 0.35
        return margin * max(c * c / m, c * kv * kv / (4 * m * (kv - c))), kv

    k_q, k_vq = translational(params.m_Q, c_1)
    k_l, k_vl = translational(params.m_L, c_3)
    k_w = c_2 + 0.35
    k_R = margin * max(c_2 * c_2 / lm, c_2 * lM * k_w * k_w / (4 * lm * lm * (k_w - c_2)))
    return ClfGains(k_q=k_q, c_1=c_1, k_R=k_R, c_2=c_2, k_l=k_l, c_3=c_3, k_vq=k_vq, k_omega=k_w, k_vl=k_vl)


def matched_gains(k_q: float, k_vq: float, k_R: float, k_omega: float, k_l: float, k_vl: float,
                  params: SystemParams = SystemParams(), fraction: float = 0.5) -> ClfGains:
    """ES-CLF gains whose (k, k_v) pairs are those of a given controller's ideal loops
    (m e'' = -k e - k_v e', J e_w' = -k_R e_R - k_w e_w), with each cross gain c set to
    ``fraction`` of the largest value that keeps the lower bound and decay matrix positive
    definite. Use it to evaluate the ES-CLF along a controller with other gains."""
    if not 0 < fraction < 1:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction!r}")
    lm, lM = params.inertia_eigenvalues

    def cross(k: float, kv: float, m: float) -> float:
        return fraction * min(4 * m * k * kv / (kv * kv + 4 * m * k), math.sqrt(k * m), kv)

    c2_max = min(4 * k_R * k_omega * lm * lm / (lM * k_omega**2 + 4 * k_R * lm * lm), math.sqrt(k_R * lm), k_omega)
    return ClfGains(k_q=k_q, c_1=cross(k_q, k_vq, params.m_Q), k_R=k_R, c_2=fraction * c2_max, k_l=k_l,
                    c_3=cross(k_l, k_vl, params.m_L), k_vq=k_vq, k_omega=k_omega, k_vl=k_vl)


@dataclass(frozen=True)
class LoopBandwidths:
    """Natural frequencies [rad/s] and damping ratios of ideal closed loops: the payload
    position, the attitude and the (slack-mode) quadrotor position. The defaults are the
    geometric controller's (:class:`~eshpc.control.payload_geometric.GeometricGains` adds its
    cable loop), loops a vehicle can deliver."""

    w_load: float = 2.2
    z_load: float = 0.9
    w_att: float = 22.0
    z_att: float = 0.9
    w_quad: float = 3.0
    z_quad: float = 0.9

    def __post_init__(self) -> None:
        positive_fields(self, asdict(self))


def clf_gains_for(loops: LoopBandwidths, params: SystemParams, fraction: float = 0.5) -> ClfGains:
    """ES-CLF gains matching ideal loops of the given bandwidths (:func:`matched_gains`): the
    quadrotor loop (k_q = m_Q w_quad^2, k_vq = 2 m_Q z_quad w_quad), the attitude loop
    (k_R = lambda_m w_att^2, ...) and the payload loop as the payload sees it
    (k_l = m_L w_load^2, ...)."""
    lam = params.inertia_eigenvalues[0]
    return matched_gains(
        k_q=params.m_Q * loops.w_quad**2, k_vq=2 * params.m_Q * loops.z_quad * loops.w_quad,
        k_R=lam * loops.w_att**2, k_omega=2 * lam * loops.z_att * loops.w_att,
        k_l=params.m_L * loops.w_load**2, k_vl=2 * params.m_L * loops.z_load * loops.w_load,
        params=params, fraction=fraction)


def paper_bound_matrices(gains: ClfGains = ClfGains(), params: SystemParams = SystemParams()) -> dict:
    """The matrices exactly as the paper prints them (Sections IV-C, IV-D, VI-A)."""
    g, m_Q, m_L = gains, params.m_Q, params.m_L
    lm, lM = params.inertia_eigenvalues
    return {
        "Q1_lower": 0.5 * np.array([[g.k_q, -g.c_1], [-g.c_1, m_Q]]),
        "Q1_upper": 0.5 * np.array([[g.k_q, g.c_1], [g.c_1, m_Q]]),
        "Q2_lower": 0.5 * np.array([[2 * g.k_R, -g.c_2], [-g.c_2, lm]]),
        "Q2_upper": 0.5 * np.array([[4 * g.k_R, g.c_2], [g.c_2, lM]]),
        "L1_lower": 0.5 * np.array([[g.k_l, -g.c_3], [-g.c_3, m_L]]),
        "L1_upper": 0.5 * np.array([[g.k_l, g.c_3], [g.c_3, m_L]]),
        "W1": np.array([[g.c_1 * g.k_q / m_Q, -g.c_1 * g.k_vq / (2 * m_Q)],
                        [-g.c_1 * g.k_vq / (2 * m_Q), g.k_vq - g.c_1]]),
        "W2": np.array([[g.c_2 * g.k_R / lm, g.c_2 * g.k_omega / (2 * lm)],
                        [g.c_2 * g.k_omega / (2 * lm), g.k_omega - 0.5 * g.c_2]]),
        "W3": np.array([[g.c_3 * g.k_l / m_L, -g.c_3 * g.k_vl / (2 * m_L)],
                        [-g.c_3 * g.k_vl / (2 * m_L), g.k_vl - g.c_3]]),
        "psi_max": PSI_MAX,
    }


def bound_matrices(gains: ClfGains = ClfGains(), params: SystemParams = SystemParams(),
                   psi_max: float = PSI_MAX, validate: bool = True) -> dict:
    """Bound and decay matrices as this package states and verifies them.

    z_b^T lower z_b <= V_b <= z_b^T upper z_b for each block b, and, along the ideal
    closed loops of the geometric controllers the W matrices come from,
    V_b-dot <= -z_b^T W_b z_b. Differences from the paper (shown with counterexamples in
    the chapter *Stability across hybrid modes*):

    * Q2_lower: ``Psi >= |e_R|^2 / 2`` (Lee 2012), not ``|e_R|^2``, so its (1,1) entry is k_R,
      not 2 k_R.
    * Q2_upper: ``Psi <= |e_R|^2 / (2 - psi_max)`` holds only for Psi <= psi_max < 2; with
      psi_max = 1.5 this is the paper's 4 k_R entry, valid up to a 120 deg attitude error.
    * W2: the (1,1) entry is c_2 k_R / lambda_M (lambda_m over-states the decay when J is
      not isotropic), the off-diagonal is -c_2 k_omega / (2 lambda_m) (the cross term can
      have either sign), and the (2,2) entry k_omega - c_2 (e_R-dot = C e_w with ``|C| <= 1``
      near zero error, not 1/2) (Lee, Leok, McClamroch 2010).

    Gains for which any of them is not positive definite raise ``ValueError`` naming
    the matrix and its eigenvalues.
    """
    if not (0 < psi_max < 2):
        raise ValueError(f"psi_max must lie in (0, 2), got {psi_max!r}")
    g = gains
    lm, lM = params.inertia_eigenvalues
    out = paper_bound_matrices(gains, params)
    out["Q2_lower"] = 0.5 * np.array([[g.k_R, -g.c_2], [-g.c_2, lm]])
    out["Q2_upper"] = 0.5 * np.array([[2 * g.k_R / (2 - psi_max), g.c_2], [g.c_2, lM]])
    out["W2"] = np.array([[g.c_2 * g.k_R / lM, -g.c_2 * g.k_omega / (2 * lm)],
                          [-g.c_2 * g.k_omega / (2 * lm), g.k_omega - g.c_2]])
    out["psi_max"] = float(psi_max)
    if validate:
        check_gains(out)
    return out


def check_gains(matrices: dict) -> None:
    """Raise ``ValueError`` naming every matrix that is not positive definite."""
    bad = []
    for name, M in matrices.items():
        if name == "psi_max":
            continue
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        if eig.min() <= 0:
            bad.append(f"{name} has eigenvalues {np.round(eig, 6).tolist()}")
    if bad:
        raise ValueError("ES-CLF gains give matrices that are not positive definite: " + "; ".join(bad)
                         + ". Use eshpc.control.lyapunov.derive_gains() for a valid set.")


def guaranteed_rate(gains: ClfGains, params: SystemParams, gamma: float = 1.0, mode: int = 1) -> float:
    """The decay rate [1/s] of V that the CLF row certifies while it holds with zero slack:
    ``V-dot <= -gamma |z|^2_W <= -gamma lambda_min(W) / lambda_max(Q_upper) V`` (paper eqs. (28), (29),
    with the bound matrices of :func:`bound_matrices`), so ``V(t) <= V(t_0) exp(-rate (t - t_0))``.
    ``mode`` 1 (taut) includes the payload block, 0 (slack) does not. The upper bound on V_q
    holds while Psi <= psi_max."""
    if mode not in (0, 1):
        raise ValueError(f"mode must be 1 (taut) or 0 (slack), got {mode!r}")
    if not (isinstance(gamma, (int, float)) and 0 < gamma <= 1):
        raise ValueError(f"gamma must lie in (0, 1], got {gamma!r}")
    m = bound_matrices(gains, params)
    pairs = [("W1", "Q1_upper"), ("W2", "Q2_upper")] + ([("W3", "L1_upper")] if mode == 1 else [])
    w = min(float(np.linalg.eigvalsh(m[a]).min()) for a, _ in pairs)
    q = max(float(np.linalg.eigvalsh(m[b]).max()) for _, b in pairs)
    return gamma * w / q


# ---------------------------------------------------------------------------
# CasADi expressions (shared with the MPC)
# ---------------------------------------------------------------------------

def _snorm(v, eps):
    """A norm that is smooth at zero when eps > 0 (for gradient-based solvers)."""
    return ca.sqrt(ca.dot(v, v) + eps * eps) - eps if eps > 0 else ca.norm_2(v)


def clf_expressions(params: SystemParams, gains: ClfGains, x: ca.SX | ca.MX, r: ca.SX | ca.MX,
                    s: ca.SX | ca.MX | float, eps: float = 0.0, W: dict | None = None) -> dict:
    """Errors, Psi, the three V blocks, V, z and ``|z|^2_W`` as CasADi expressions of the
    state x (22), the reference r (19) and the mode s. ``gains`` may hold CasADi symbols (the
    MPC's parametric stage), and then ``W`` the decay matrices W1..W3 (read as ``M[i, j]``) in
    symbols too; by default they are :func:`bound_matrices` of ``gains``."""
    g = gains
    W = bound_matrices(gains, params) if W is None else W
    R = quat_to_rot(x[X.q])
    Rd = quat_to_rot(r[X.q])
    J = ca.DM(params.J)
    e_R, e_w = attitude_errors(R, Rd, x[X.omega], r[X.omega])
    e = {
        "e_xQ": x[X.xQ] - r[X.xQ], "e_vQ": x[X.vQ] - r[X.vQ],
        "e_xL": x[X.xL] - r[X.xL], "e_vL": x[X.vL] - r[X.vL],
        "e_R": e_R, "e_w": e_w,
    }
    psi = 0.5 * (3 - ca.trace(ca.mtimes(Rd.T, R)))
    V_xQ = 0.5 * g.k_q * ca.dot(e["e_xQ"], e["e_xQ"]) + 0.5 * params.m_Q * ca.dot(e["e_vQ"], e["e_vQ"]) \
        + g.c_1 * ca.dot(e["e_xQ"], e["e_vQ"])
    V_q = g.k_R * psi + 0.5 * ca.dot(e["e_w"], ca.mtimes(J, e["e_w"])) + g.c_2 * ca.dot(e["e_R"], e["e_w"])
    V_xL = 0.5 * g.k_l * ca.dot(e["e_xL"], e["e_xL"]) + 0.5 * params.m_L * ca.dot(e["e_vL"], e["e_vL"]) \
        + g.c_3 * ca.dot(e["e_xL"], e["e_vL"])
    z = ca.vertcat(*[_snorm(e[k], eps) for k in ("e_xQ", "e_vQ", "e_R", "e_w", "e_xL", "e_vL")])

    def quad(M: np.ndarray, a: ca.SX | ca.MX, b: ca.SX | ca.MX) -> ca.SX | ca.MX:
        return M[0, 0] * a * a + 2 * M[0, 1] * a * b + M[1, 1] * b * b

    zWz = quad(W["W1"], z[0], z[1]) + quad(W["W2"], z[2], z[3]) + s * quad(W["W3"], z[4], z[5])
    return {**e, "Psi": psi, "V_xQ": V_xQ, "V_q": V_q, "V_xL": V_xL, "V": V_xQ + V_q + s * V_xL,
            "z": z, "zWz": zWz}


@functools.lru_cache(maxsize=16)
def clf_functions(params: SystemParams = SystemParams(), gains: ClfGains = ClfGains(),
                  eps: float = 0.0) -> dict:
    """CasADi Functions of the ES-CLF:

    * ``V(x, r, s)``, ``blocks(x, r) -> (V_xQ, V_q, V_xL, Psi)``, ``z(x, r)``,
      ``zWz(x, r, s)`` = ``|z|^2_W``,
    * ``Vdot(x, u, r, r_dot, s)``: the Lie derivative through the hybrid model,
    * ``blocks_dot(x, u, r, r_dot, s)``: each block's Lie derivative and its decay bound
      -z_b^T W_b z_b,
    * ``errors(x, r) -> (e_xQ, e_vQ, e_R, e_w, e_xL, e_vL)``.
    """
    if not isinstance(params, SystemParams) or not isinstance(gains, ClfGains):
        raise ValueError(f"clf_functions needs a SystemParams and a ClfGains, got {type(params).__name__} and "
                         f"{type(gains).__name__}")
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    r = ca.SX.sym("r", NR)
    rdot = ca.SX.sym("r_dot", NR)
    s = ca.SX.sym("s")
    ex = clf_expressions(params, gains, x, r, s, eps)
    xdot = dynamics_expr(params, x, u, s)
    V = ex["V"]

    def lie(expr: ca.SX) -> ca.SX:
        return ca.mtimes(ca.jacobian(expr, x), xdot) + ca.mtimes(ca.jacobian(expr, r), rdot)

    Vdot = lie(V)
    W = bound_matrices(gains, params)
    z = ex["z"]

    def zWz(M: np.ndarray, a: ca.SX, b: ca.SX) -> ca.SX:
        return M[0, 0] * a * a + 2 * M[0, 1] * a * b + M[1, 1] * b * b

    block_dots = [lie(ex["V_xQ"]), lie(ex["V_q"]), lie(ex["V_xL"])]
    block_bounds = [-zWz(W["W1"], z[0], z[1]), -zWz(W["W2"], z[2], z[3]), -zWz(W["W3"], z[4], z[5])]
    return {
        "V": ca.Function("V", [x, r, s], [V], ["x", "r", "s"], ["V"]),
        "blocks": ca.Function("V_blocks", [x, r], [ex["V_xQ"], ex["V_q"], ex["V_xL"], ex["Psi"]],
                              ["x", "r"], ["V_xQ", "V_q", "V_xL", "Psi"]),
        "z": ca.Function("z", [x, r], [ex["z"]], ["x", "r"], ["z"]),
        "zWz": ca.Function("zWz", [x, r, s], [ex["zWz"]], ["x", "r", "s"], ["zWz"]),
        "Vdot": ca.Function("Vdot", [x, u, r, rdot, s], [Vdot], ["x", "u", "r", "r_dot", "s"], ["Vdot"]),
        "blocks_dot": ca.Function("V_blocks_dot", [x, u, r, rdot, s], block_dots + block_bounds,
                                  ["x", "u", "r", "r_dot", "s"],
                                  ["V_xQ_dot", "V_q_dot", "V_xL_dot", "W1_bound", "W2_bound", "W3_bound"]),
        "errors": ca.Function("errors", [x, r], [ex[k] for k in ("e_xQ", "e_vQ", "e_R", "e_w", "e_xL", "e_vL")],
                              ["x", "r"], ["e_xQ", "e_vQ", "e_R", "e_w", "e_xL", "e_vL"]),
    }


# ---------------------------------------------------------------------------
# Where the decay condition can hold: its exact margin over the rotor box
# ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=32)
def decay_condition(params: SystemParams = SystemParams(), gains: ClfGains = ClfGains(), gamma: float = 1.0,
                    eps: float = 0.0) -> ca.Function:
    """``(x, r, r_dot, s) -> (a, b)`` with::

        V-dot(x, u) + gamma |z|^2_W = a + b . u   for every input u = (f, tau),

    the left side of the paper's CLF constraint (eq. inequality_constraint_clf, (11d)) as the MPC
    forms it (V-dot the Lie derivative through the hybrid model and the reference's motion,
    ``eps`` the norm smoothing of z, W of :func:`bound_matrices`). It is affine in u because the
    model is control-affine (eq. hybrid_dynamics_control_affine, (10)) and ``|z|^2_W`` does not
    depend on u: a is its value at u = 0, b its gradient in u."""
    if not (isinstance(gamma, (int, float)) and 0 < gamma <= 1):
        raise ValueError(f"gamma must lie in (0, 1], got {gamma!r}")
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    r, rdot, s = ca.SX.sym("r", NR), ca.SX.sym("r_dot", NR), ca.SX.sym("s")
    ex = clf_expressions(params, gains, x, r, s, eps)
    xdot = dynamics_expr(params, x, u, s)
    row = ca.mtimes(ca.jacobian(ex["V"], x), xdot) + ca.mtimes(ca.jacobian(ex["V"], r), rdot) + gamma * ex["zWz"]
    b = ca.jacobian(row, u)
    a = ca.substitute(row, u, ca.DM.zeros(NU))
    return ca.Function("decay_condition", [x, r, rdot, s], [a, b.T], ["x", "r", "r_dot", "s"], ["a", "b"])


@dataclass(frozen=True)
class DecayMargin:
    """The decay condition's exact margin at K states (:func:`decay_margin`)."""

    #: min over admissible inputs of ``V-dot + gamma |z|^2_W``, per state; <= 0: the condition can hold
    margin: np.ndarray
    #: the rotor thrusts [N] (K, 4) that reach it (a vertex of the rotor box)
    thrusts: np.ndarray
    #: V at each state
    V: np.ndarray
    #: ``gamma |z|^2_W`` at each state: the decay demanded
    demanded: np.ndarray

    @property
    def achievable(self) -> np.ndarray:
        """Per state: some admissible input satisfies ``V-dot <= -gamma |z|^2_W``."""
        return self.margin <= 0.0


def box_minimum(a: np.ndarray, b: np.ndarray, limits: RotorLimits) -> tuple[np.ndarray, np.ndarray]:
    """``(min over T in [thrust_min, thrust_max]^4 of a + b . (M T), the minimising T)`` for K rows
    of a (K,) and b (K, 4), M the rotor mixer (u = M T): a linear programme over a box, which
    separates; each rotor sits at the bound its coefficient ``(b^T M)_i`` points away from."""
    c = b @ limits.mixer  # the coefficient of each rotor thrust
    thrusts = np.where(c > 0, limits.thrust_min, limits.thrust_max)
    return a + np.sum(c * thrusts, axis=1), thrusts


def decay_margin(x, r, r_dot, s, *, params: SystemParams = SystemParams(), gains: ClfGains = ClfGains(),
                 gamma: float = 1.0, eps: float = 0.0, limits: RotorLimits = RotorLimits()) -> DecayMargin:
    """``min`` over rotor thrusts T in ``[thrust_min, thrust_max]^4`` of
    ``V-dot(x, M T) + gamma |z|^2_W`` at each of K states (x (K, 22), r and r_dot (K, 19), s (K,) or
    one mode), with M the rotor mixer (u = M T).

    The minimand is affine in T (:func:`decay_condition`), so this linear programme over a box
    separates: each rotor sits at the bound its coefficient (b^T M)_i points away from, and
    the minimum is ``a + sum_i min((b^T M)_i T_min, (b^T M)_i T_max)``, exact. A state with
    margin <= 0 is one at which some admissible input meets the decay condition; margin > 0
    means none does, whatever the optimiser."""
    x = np.atleast_2d(np.asarray(x, float))
    K = x.shape[0]
    r = np.broadcast_to(np.atleast_2d(np.asarray(r, float)), (K, NR))
    rd = np.broadcast_to(np.atleast_2d(np.asarray(r_dot, float)), (K, NR))
    s = np.broadcast_to(np.asarray(s, float).reshape(-1), (K,))
    if x.shape[1] != NX:
        raise ValueError(f"x must have {NX} columns (one state per row), got shape {x.shape}")
    if not (np.isfinite(x).all() and np.isfinite(r).all() and np.isfinite(rd).all()):
        raise ValueError("decay_margin needs finite states and references")
    fn = decay_condition(params, gains, float(gamma), float(eps)).map(K)
    a, b = fn(x.T, np.ascontiguousarray(r.T), np.ascontiguousarray(rd.T), s.reshape(1, -1))
    a, b = np.asarray(a).reshape(K), np.asarray(b).T  # (K,), (K, 4)
    margin, thrusts = box_minimum(a, b, limits)
    V = np.asarray(clf_functions(params, gains, eps)["V"].map(K)(x.T, np.ascontiguousarray(r.T),
                                                                  s.reshape(1, -1))).reshape(K)
    zWz = np.asarray(clf_functions(params, gains, eps)["zWz"].map(K)(x.T, np.ascontiguousarray(r.T),
                                                                      s.reshape(1, -1))).reshape(K)
    return DecayMargin(margin=margin, thrusts=thrusts, V=V, demanded=gamma * zWz)
