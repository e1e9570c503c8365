"""Variants of the ES-CLF, to ask which structure of V lets the decay condition hold.

The paper's V (Sec. IV-B to IV-D, paper eqs. (12), (14), (19), (25)) measures the attitude against
R_d, the attitude of the flat reference, and its CLF row (paper eq. (11d)) asks for the decay
``V-dot <= -gamma |z|^2_W`` with a block-diagonal W (paper eq. (29), its blocks
those of eqs. (16), (23), (27)). The geometric proofs that the paper's blocks come from are
built differently (Lee, Leok and McClamroch 2010; Sreenath, Lee and Kumar 2013):

* **commanded attitude.** The attitude error is measured against R_c, the attitude that the
  translational loop commands: ``b3_c = F / |F|`` with F the force law of
  :class:`~eshpc.control.payload_geometric.GeometricPayloadController` (the payload, cable and
  quadrotor loops), the heading taken from the flat reference. To damp a swing, the vehicle has
  to tilt away from the flat R_d; it tilts *towards* R_c. The rate error keeps the flat
  reference's rate, ``e_w = omega - R^T R_c omega_d``: the commanded rate would be the
  derivative of R_c, which depends on the accelerations and therefore on the input, and V would
  no longer be a function of the state (Lee et al. avoid it with a bound on that derivative).
  R_c depends on the reference's accelerations, so V-dot carries the reference's jerk.
* **coupled decay.** The tilt of the thrust away from its commanded direction perturbs each
  translational block: with ``|f (R e3 - R_d e3)| <= B |e_R|`` for a thrust bound B, the
  proofs' V-dot bound gains the cross terms ``+B |e_R| (c_1/m_Q |e_xQ| + |e_vQ|)`` for the
  vehicle and, through the cable, ``+B m_L/(m_Q + m_L) |e_R| (c_3/m_L |e_xL| + |e_vL|)`` for the
  payload (the payload feels its mass's share of a force on the pair). The demanded decay is
  then ``z^T W_c z`` with W_c the block matrix with these cross entries
  (:func:`coupled_decay_matrix`); it certifies exponential stability only where W_c is positive
  definite, which asks the attitude blocks to be stiff enough (Lee et al. 2010, Prop. 2).

:func:`variant_margin` is the exact margin of a variant's decay condition over the rotor box,
the same linear programme as :func:`eshpc.control.lyapunov.decay_margin`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from eshpc.control.actuators import RotorLimits
from eshpc.control.lyapunov import (ClfGains, DecayMargin, LoopBandwidths, bound_matrices, box_minimum, clf_expressions,
                                    clf_gains_for, guaranteed_rate)
from eshpc.control.payload_geometric import GeometricGains
from eshpc.model.dynamics import dynamics_expr
from eshpc.model.so3 import attitude_errors, quat_to_rot
from eshpc.params import SystemParams
from eshpc.state import NR, NU, NX, X

__all__ = ["ClfVariant", "CLF_VARIANTS", "commanded_force_expr", "commanded_attitude_expr",
           "coupled_decay_matrix", "coupled_cross_terms", "variant_expressions", "variant_guaranteed_rate", "W_ATT_GRID", "coupled_gains", "variant_condition", "variant_margin", "reference_jerk"]

_E3 = ca.DM([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ClfVariant:
    """Which attitude V_q measures against (``"flat"``: the flat reference's R_d, the paper's;
    ``"commanded"``: R_c of the geometric force law) and which decay it demands (``"block"``:
    the paper's block-diagonal W; ``"coupled"``: W_c with the thrust-tilt cross terms of thrust
    bound ``thrust_bound`` [N], default the hover thrust (m_Q + m_L) g)."""

    attitude: str = "flat"
    decay: str = "block"
    thrust_bound: float | None = None

    def __post_init__(self) -> None:
        if self.attitude not in ("flat", "commanded"):
            raise ValueError(f"ClfVariant.attitude must be 'flat' or 'commanded', got {self.attitude!r}")
        if self.decay not in ("block", "coupled"):
            raise ValueError(f"ClfVariant.decay must be 'block' or 'coupled', got {self.decay!r}")
        if self.thrust_bound is not None and not (np.isfinite(self.thrust_bound) and self.thrust_bound > 0):
            raise ValueError(f"ClfVariant.thrust_bound must be a thrust > 0 [N] or None, got {self.thrust_bound!r}")

    def bound(self, params: SystemParams) -> float:
        """The thrust bound B [N] of the coupled decay."""
        return float((params.m_Q + params.m_L) * params.g if self.thrust_bound is None else self.thrust_bound)

    @property
    def label(self) -> str:
        """For a reader: which attitude, which decay matrix."""
        return ({"flat": "flat R_d", "commanded": "commanded R_c"}[self.attitude] + ", "
                + {"block": "block-diagonal W", "coupled": "coupled W_c"}[self.decay])


#: the four structures compared on the *Stability* page: the paper's first
CLF_VARIANTS = {
    "paper": ClfVariant("flat", "block"),
    "commanded": ClfVariant("commanded", "block"),
    "coupled": ClfVariant("flat", "coupled"),
    "commanded+coupled": ClfVariant("commanded", "coupled"),
}


def commanded_force_expr(params: SystemParams, gains: GeometricGains, x, r, r_dot, s):
    """The force F [N] the geometric controller commands (:mod:`eshpc.control.payload_geometric`)
    as a CasADi expression of the state, the reference r (19), its rate r_dot (19) and the mode:
    in taut mode Sreenath et al.'s payload and cable loops, in slack mode the quadrotor's loop.
    The desired cable direction's rates are the flat reference's, as in the controller."""
    p, g = params, gains
    M = p.m_Q + p.m_L
    a_L, a_Q = r_dot[X.vL], r_dot[X.vQ]
    xi = (x[X.xL] - x[X.xQ]) / p.l
    xi_dot = (x[X.vL] - x[X.vQ]) / p.l
    A = M * (-g.w_load**2 * (x[X.xL] - r[X.xL]) - 2 * g.z_load * g.w_load * (x[X.vL] - r[X.vL]) + a_L + p.g * _E3) \
        + p.m_Q * p.l * ca.dot(xi_dot, xi_dot) * xi
    xi_c = -A / ca.norm_2(A)
    P = ca.DM.eye(3) - ca.mtimes(xi, xi.T)
    xi_dot_d = (r[X.vL] - r[X.vQ]) / p.l
    xi_ddot_d = (a_L - a_Q) / p.l
    F_perp = p.m_Q * p.l * ca.mtimes(P, g.w_cable**2 * ca.mtimes(P, xi - xi_c)
                                     + 2 * g.z_cable * g.w_cable * (xi_dot - xi_dot_d) - xi_ddot_d)
    F_taut = ca.dot(A, xi) * xi + F_perp
    F_slack = p.m_Q * (-g.w_quad**2 * (x[X.xQ] - r[X.xQ]) - 2 * g.z_quad * g.w_quad * (x[X.vQ] - r[X.vQ])
                       + a_Q + p.g * _E3)
    return s * F_taut + (1 - s) * F_slack


def commanded_attitude_expr(params: SystemParams, gains: GeometricGains, x, r, r_dot, s):
    """``R_c = [b2 x b3, b2, b3]`` with ``b3 = F / |F|`` (:func:`commanded_force_expr`) and the heading
    b1_c = (cos psi, sin psi, 0) of the flat reference (recovered from R_d: ``b2_d x e3``), as the
    geometric controller builds it (Lee et al. 2010)."""
    F = commanded_force_expr(params, gains, x, r, r_dot, s)
    b3 = F / ca.norm_2(F)
    Rd = quat_to_rot(r[X.q])
    b1c = ca.vertcat(Rd[1, 1], -Rd[0, 1], 0.0)  # b2_d x e3: the horizontal (cos psi, sin psi, 0) of R_d
    b1c = b1c / ca.norm_2(b1c)
    b2 = ca.cross(b3, b1c)
    b2 = b2 / ca.norm_2(b2)
    return ca.horzcat(ca.cross(b2, b3), b2, b3)


def coupled_decay_matrix(gains: ClfGains, params: SystemParams, thrust_bound: float) -> np.ndarray:
    """W_c (6 x 6) on ``z = (|e_xQ|, |e_vQ|, |e_R|, |e_w|, |e_xL|, |e_vL|)``: the block-diagonal
    W1, W2, W3 of :func:`~eshpc.control.lyapunov.bound_matrices` with the cross entries of the
    thrust tilt (module docstring) between e_R and each translational block. Its least
    eigenvalue says whether the coupled decay certifies anything (> 0) at these gains."""
    W = bound_matrices(gains, params)
    M = np.zeros((6, 6))
    for b, sl in (("W1", slice(0, 2)), ("W2", slice(2, 4)), ("W3", slice(4, 6))):
        M[sl, sl] = W[b]
    wq0, wq1, wl0, wl1 = coupled_cross_terms(gains, params, thrust_bound)
    for i, w in ((0, wq0), (1, wq1), (4, wl0), (5, wl1)):
        M[i, 2] = M[2, i] = w
    return M


def coupled_cross_terms(gains, params: SystemParams, thrust_bound) -> tuple:
    """The cross entries of W_c (:func:`coupled_decay_matrix`) between e_R and the vehicle's
    (e_xQ, e_vQ) and the payload's (e_xL, e_vL) errors: ``(w_q0, w_q1, w_l0, w_l1)``, each the
    matrix entry (so ``z^T W_c z`` gains ``2 w z_i z_R``). ``gains`` and ``thrust_bound`` may be
    numbers or CasADi symbols (the MPC's parametric stage)."""
    B = thrust_bound
    bl = B * params.m_L / (params.m_Q + params.m_L)
    return -B * gains.c_1 / params.m_Q / 2, -B / 2, -bl * gains.c_3 / params.m_L / 2, -bl / 2


def variant_expressions(variant: ClfVariant, params: SystemParams, gains, x, r, r_dot, s, eps: float = 0.0,
                        W: dict | None = None, thrust_bound=None, geometric=GeometricGains()) -> dict:
    """The variant's V, its blocks, its attitude errors e_R and e_w, z and the demanded decay
    ``demand`` (``|z|^2_W``, or ``z^T S W_c S z`` with S = diag(1, 1, 1, 1, s, s) for the coupled
    decay) as CasADi expressions, as :func:`~eshpc.control.lyapunov.clf_expressions` gives them for
    the paper's V, which the ``"flat"``/``"block"`` variant returns unchanged. ``gains``, ``W``,
    ``thrust_bound`` (default :meth:`ClfVariant.bound`) and ``geometric`` (the force law's gains,
    for R_c) may hold CasADi symbols: the MPC's parametric stage builds its CLF row from this one
    formula. For the commanded attitude V depends on ``r_dot`` (through R_c), so its time
    derivative needs the reference's jerk (:func:`variant_condition`)."""
    ex = clf_expressions(params, gains, x, r, s, eps, W=W)
    out = dict(ex)
    if variant.attitude == "commanded":
        R, J = quat_to_rot(x[X.q]), ca.DM(params.J)
        Rc = commanded_attitude_expr(params, geometric, x, r, r_dot, s)
        e_R, e_w = attitude_errors(R, Rc, x[X.omega], r[X.omega])
        psi = 0.5 * (3 - ca.trace(ca.mtimes(Rc.T, R)))
        V_q = gains.k_R * psi + 0.5 * ca.dot(e_w, ca.mtimes(J, e_w)) + gains.c_2 * ca.dot(e_R, e_w)
        norm = (lambda v: ca.sqrt(ca.dot(v, v) + eps * eps) - eps) if eps > 0 else ca.norm_2
        z = ex["z"]
        out.update(e_R=e_R, e_w=e_w, Psi=psi, V_q=V_q, V=ex["V_xQ"] + V_q + s * ex["V_xL"],
                   z=ca.vertcat(z[0], z[1], norm(e_R), norm(e_w), z[4], z[5]))
    z = out["z"]
    Wb = bound_matrices(gains, params) if W is None else W

    def quad(M, a, b):
        return M[0, 0] * a * a + 2 * M[0, 1] * a * b + M[1, 1] * b * b

    demand = quad(Wb["W1"], z[0], z[1]) + quad(Wb["W2"], z[2], z[3]) + s * quad(Wb["W3"], z[4], z[5])
    if variant.decay == "coupled":
        B = variant.bound(params) if thrust_bound is None else thrust_bound
        wq0, wq1, wl0, wl1 = coupled_cross_terms(gains, params, B)
        demand = demand + 2 * z[2] * (wq0 * z[0] + wq1 * z[1]) + 2 * s * z[2] * (wl0 * z[4] + wl1 * z[5])
    out["demand"] = demand
    return out


@functools.lru_cache(maxsize=32)
def variant_condition(variant: ClfVariant, params: SystemParams, gains: ClfGains, gamma: float, eps: float,
                      geometric: GeometricGains = GeometricGains()) -> ca.Function:
    """``(x, r, r_dot, r_ddot, s) -> (a, b, V, demand)`` with ``V-dot + gamma demand = a + b . u``
    for the variant's V and its demanded decay ``demand`` (``|z|^2_W`` or ``z^T W_c z``;
    :func:`variant_expressions`). V-dot is the Lie derivative through the hybrid model, the
    reference's rate and, for the commanded attitude, the rate of the reference's accelerations
    (``r_ddot``; only its v_L and v_Q entries, the payload's and the vehicle's jerk, enter)."""
    if not (isinstance(gamma, (int, float)) and 0 < gamma <= 1):
        raise ValueError(f"gamma must lie in (0, 1], got {gamma!r}")
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    r, rd, rdd, s = ca.SX.sym("r", NR), ca.SX.sym("r_dot", NR), ca.SX.sym("r_ddot", NR), ca.SX.sym("s")
    ex = variant_expressions(variant, params, gains, x, r, rd, s, eps, geometric=geometric)
    V, demand = ex["V"], ex["demand"]
    xdot = dynamics_expr(params, x, u, s)
    row = ca.mtimes(ca.jacobian(V, x), xdot) + ca.mtimes(ca.jacobian(V, r), rd) + ca.mtimes(ca.jacobian(V, rd), rdd) \
        + gamma * demand
    b = ca.jacobian(row, u)
    a = ca.substitute(row, u, ca.DM.zeros(NU))
    return ca.Function("variant_condition", [x, r, rd, rdd, s], [a, b.T, V, demand],
                       ["x", "r", "r_dot", "r_ddot", "s"], ["a", "b", "V", "demand"])


def reference_jerk(reference, times, h: float = 1e-4) -> np.ndarray:
    """r_ddot (K, 19) of a flat reference at ``times`` with its v_L and v_Q entries (the payload's
    and the vehicle's jerk) by central differences of ``r_dot`` over ``h`` [s], zero elsewhere:
    the part of the reference's second rate that :func:`variant_condition` uses."""
    t = np.asarray(times, float).reshape(-1)
    hi, lo = reference.table(t + h)["r_dot"], reference.table(t - h)["r_dot"]
    out = np.zeros((len(t), NR))
    for sl in (X.vL, X.vQ):
        out[:, sl] = (hi[:, sl] - lo[:, sl]) / (2 * h)
    return out


def variant_margin(variant: ClfVariant, x, r, r_dot, r_ddot, s, *, params: SystemParams = SystemParams(),
                   gains: ClfGains = ClfGains(), gamma: float = 1.0, eps: float = 0.0,
                   limits: RotorLimits = RotorLimits(), geometric: GeometricGains = GeometricGains()) -> DecayMargin:
    """The variant's exact margin ``min`` over the rotor box of ``V-dot + gamma demand`` at K states
    (as :func:`eshpc.control.lyapunov.decay_margin`, which the paper's variant reproduces)."""
    x = np.atleast_2d(np.asarray(x, float))
    K = x.shape[0]
    if x.shape[1] != NX:
        raise ValueError(f"x must have {NX} columns (one state per row), got shape {x.shape}")
    cols = [np.ascontiguousarray(np.broadcast_to(np.atleast_2d(np.asarray(v, float)), (K, NR)).T)
            for v in (r, r_dot, r_ddot)]
    s = np.broadcast_to(np.asarray(s, float).reshape(-1), (K,)).reshape(1, -1)
    if not (np.isfinite(x).all() and all(np.isfinite(c).all() for c in cols)):
        raise ValueError("variant_margin needs finite states and references")
    fn = variant_condition(variant, params, gains, float(gamma), float(eps), geometric).map(K)
    a, b, V, demand = (np.asarray(v) for v in fn(x.T, *cols, s))
    margin, thrusts = box_minimum(a.reshape(K), b.T, limits)
    return DecayMargin(margin=margin, thrusts=thrusts, V=V.reshape(K), demanded=gamma * demand.reshape(K))


def variant_guaranteed_rate(variant: ClfVariant, gains: ClfGains, params: SystemParams, gamma: float = 1.0,
                            mode: int = 1) -> float:
    """The decay rate [1/s] of the variant's V that its CLF row certifies while it holds with zero
    slack, as :func:`~eshpc.control.lyapunov.guaranteed_rate` for the paper's:
    ``V-dot <= -gamma demand <= -gamma lambda_min(W) |z|^2`` and ``V <= lambda_max(Q_upper) |z|^2``. The commanded attitude
    changes only which attitude e_R is measured against, so the paper's bounds and rate hold
    for it; the coupled decay's lambda_min is W_c's (its payload rows dropped in slack mode,
    ``mode`` 0), and a W_c that is not positive definite certifies nothing: the rate is then
    NaN."""
    if variant.decay == "block":
        return guaranteed_rate(gains, params, gamma, mode)
    if mode not in (0, 1):
        raise ValueError(f"mode must be 1 (taut) or 0 (slack), got {mode!r}")
    if not (isinstance(gamma, (int, float)) and 0 < gamma <= 1):
        raise ValueError(f"gamma must lie in (0, 1], got {gamma!r}")
    Wc = coupled_decay_matrix(gains, params, variant.bound(params))
    keep = slice(0, 6 if mode == 1 else 4)
    w = float(np.linalg.eigvalsh(Wc[keep, keep]).min())
    if w <= 0:
        return math.nan
    m = bound_matrices(gains, params)
    q = max(float(np.linalg.eigvalsh(m[b]).max()) for b in ("Q1_upper", "Q2_upper", "L1_upper")[:3 if mode == 1 else 2])
    return gamma * w / q


#: the attitude bandwidths [rad/s] :func:`coupled_gains` tries, in order: 22 (the gains of record) to 120, steps of 2
W_ATT_GRID = tuple(float(w) for w in range(22, 121, 2))


def coupled_gains(params: SystemParams, thrust_bound: float | None = None, loops: LoopBandwidths = LoopBandwidths(),
                  w_att_grid: Sequence[float] = W_ATT_GRID, fraction: float = 0.5) -> tuple[ClfGains, float]:
    """The ES-CLF gains of :func:`~eshpc.control.lyapunov.clf_gains_for` with the least attitude
    bandwidth ``w_att`` [rad/s] on ``w_att_grid`` (default :data:`W_ATT_GRID`; the other
    loops as ``loops``) for which the coupled decay matrix W_c is positive definite, and that
    bandwidth: the stated rule by which the coupled variant gets gains it can certify with
    (``fraction``: the cross-gain fraction of ``clf_gains_for``). Raises ``ValueError`` when no bandwidth on the grid makes W_c positive definite."""
    B = ClfVariant(decay="coupled", thrust_bound=thrust_bound).bound(params)
    for w in w_att_grid:
        g = clf_gains_for(replace(loops, w_att=float(w)), params, fraction=fraction)
        if np.linalg.eigvalsh(coupled_decay_matrix(g, params, B)).min() > 0:
            return g, float(w)
    raise ValueError(f"no attitude bandwidth in {w_att_grid[0]:g}..{w_att_grid[-1]:g} rad/s makes the coupled decay "
                     f"matrix positive definite for thrust bound {B:g} N; lower the bound or widen the grid")
