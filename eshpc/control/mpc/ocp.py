"""The optimal control problems of ES-HPC-MPC (paper eq. MPC) and of the HPA-MPC baseline,
as per-stage CasADi Functions with one common signature.

Stage function ``(x[22], u[4], r[19], r_dot[19], s) ->`` (and ``r_ddot[19]`` last, the reference's
jerk, for a V measured against the commanded attitude: :attr:`MpcConfig.clf_variant`)

::

    x_next   RK4 step of the hybrid model over dt (eq. dynamics)
    A, B     its Jacobians
    g, H     gradient and Gauss-Newton Hessian of the stage cost in x
    clf      V-dot(x, u) + gamma |z|^2_W  (<= 0 required, eq. inequality_constraint_clf; gamma = 1 in the paper)
    clf_x, clf_u
    cbf      h-dot(x) + alpha h(x)  (>= 0 required, eq. inequality_constraint_cbf)
    cbf_x
    V, h     the stage cost (ES: clf_cost_scale x the ES-CLF V) and the barrier h

The RTI solver runs the same stage with the configuration's numbers as a sixth input ``p``
(:func:`parametric_stage_function`, :func:`stage_numbers`), so that one compiled library serves
every configuration of a vehicle; :func:`stage_function` builds it with the numbers folded in.

ES-HPC-MPC's stage cost is the ES-CLF itself, V(x, r, s) (running cost L = V dt and
terminal cost V, eq. objective). Its gradient is exact; its Hessian is the Gauss-Newton
matrix of a residual whose squared norm equals V to second order about zero error
(exactly for the translational blocks; for the attitude block Psi is replaced by
``|e_R|^2 / 2``, its quadratic part), which is positive semi-definite by construction.

The baseline (a reconstruction of HPA-MPC, Sarvaiya et al.; its exact cost is not public)
tracks the payload when taut and the quadrotor when slack, with the weights of the same
group's acados payload MPC, and adds perception as a soft cost on the payload's lateral
camera-frame position. Its cost is a sum of squared residuals, solved by Gauss-Newton: the
Hessian is exact for the residuals linear in the state (positions, velocities, the camera-frame
position) and an approximation for the attitude and rate errors e_R, e_omega, which are not
(exercise 1 of the chapter *The baseline: HPA-MPC, reconstructed*).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field
from types import SimpleNamespace

import casadi as ca
import numpy as np

from eshpc.control.actuators import RotorLimits
from eshpc.control.clf_variants import ClfVariant, variant_expressions
from eshpc.control.lyapunov import ClfGains, LoopBandwidths, bound_matrices, clf_gains_for
from eshpc.control.payload_geometric import GeometricGains
from eshpc.model.dynamics import dynamics_expr
from eshpc.model.integrators import rk4
from eshpc.params import SystemParams
from eshpc.control.perception import PerceptionBarrier, barrier_expressions, default_barrier
from eshpc.model.so3 import attitude_errors, quat_to_rot
from eshpc.state import NR, NU, NX, X

__all__ = ["MpcConfig", "BaselineWeights", "stage_function", "stage_parts", "stage_numbers", "stage_key",
           "parametric_stage_function", "STAGE_OUTPUTS"]

#: outputs of the stage function, in order: next state, its Jacobians, cost gradient and Gauss-Newton
#: Hessian, the CLF and CBF rows with their Jacobians, the CLF value V and the barrier h
STAGE_OUTPUTS = ["x_next", "A", "B", "g", "H", "clf", "clf_x", "clf_u", "cbf", "cbf_x", "V", "h"]


@dataclass(frozen=True)
class BaselineWeights:
    """HPA-MPC reconstruction weights (the group's acados payload MPC: payload position
    100, velocity 20, quadrotor position 100, velocity 5, omega 0.2, attitude (50, 50, 100),
    inputs 1.5). ``perception`` weighs x_C^2 + y_C^2 of the payload in the camera frame;
    its value is our choice (the paper's is not public)."""

    payload_position: float = 100.0
    payload_velocity: float = 20.0
    quad_position: float = 100.0
    quad_velocity: float = 5.0
    attitude: tuple = (50.0, 50.0, 100.0)
    omega: float = 0.2
    perception: float = 50.0


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, discretisation, weights and limits shared by both MPCs.

    * N, dt : horizon length and step [s]; dt must be a whole number of control periods.
    * input_weight : diagonal weight on u - u_ref (thrust [1/N^2], torques [1/(N m)^2]),
      u_ref the flat reference's input.
    * clf_slack, cbf_slack : (linear, quadratic) penalties on the slack variables.
    * gains : the ES-CLF's gains. Default: matched to the geometric controller's loops
      (:func:`eshpc.control.lyapunov.clf_gains_for`), whose decay rates a vehicle can deliver.
      The development code's set (``ClfGains()``) asks the payload to converge at 62 rad/s;
      with it the CLF constraint is violated at every node after any disturbance, the
      slack gradient drives the inputs bang-bang and the RTI loop diverges (shown in the
      chapter *ES-HPC-MPC*).
    * clf_cost_scale : factor on the ES-CLF cost V (running and terminal); the constraint
      rows are unchanged. It sets how much the tracking cost weighs against the input
      weights without changing the decay the CLF rows demand.
    * clf_variant : the structure of the ES-CLF (:class:`eshpc.control.clf_variants.ClfVariant`):
      which attitude V_q measures against and which decay the CLF row demands. The default is
      the paper's (the flat reference's R_d, block-diagonal W). With ``attitude="commanded"`` both
      the cost V and the row use the attitude the geometric force law commands (its gains
      :class:`~eshpc.control.payload_geometric.GeometricGains` of record), and the stage reads the
      reference's jerk; with ``decay="coupled"`` the row demands ``z^T W_c z`` with the thrust-tilt
      cross terms, which certifies a decay only where W_c is positive definite
      (:func:`eshpc.control.clf_variants.coupled_gains` gives gains for which it is).
    * decay_gamma : factor gamma in (0, 1] on the decay matrices W of the CLF row,
      ``V-dot + gamma |z|^2_W <= 0`` (eq. inequality_constraint_clf). gamma W is still positive definite, so
      a V that satisfies the row still decays exponentially, at the rate gamma lambda_min(W) /
      lambda_max(P) instead of lambda_min(W) / lambda_max(P): a slower guaranteed rate, the same
      kind of guarantee.
    """

    N: int = 20
    dt: float = 0.02
    gains: ClfGains = field(default_factory=lambda: _default_mpc_gains())
    barrier: PerceptionBarrier | None = None
    input_weight: tuple = (0.2, 200.0, 200.0, 200.0)
    clf_slack: tuple = (0.01, 1e-4)
    cbf_slack: tuple = (1.0, 1.0)
    terminal_weight: float = 1.0
    clf_cost_scale: float = 1.0
    decay_gamma: float = 1.0
    clf_variant: ClfVariant = field(default_factory=ClfVariant)
    step_damping: float = 0.0  # Levenberg-Marquardt weight on each RTI step du (per stage, like input_weight)
    clf_nodes: int | None = None  # CLF rows at nodes 0..clf_nodes-1 (None: all N)
    cbf_nodes: int | None = None  # CBF rows at nodes 1..cbf_nodes (None: all N)
    eps_norm: float = 1e-3
    limits: RotorLimits = field(default_factory=RotorLimits)
    baseline: BaselineWeights = field(default_factory=BaselineWeights)

    def __post_init__(self) -> None:
        if not (isinstance(self.N, int) and 2 <= self.N <= 200):
            raise ValueError(f"MpcConfig.N must be a whole number in [2, 200], got {self.N!r}")
        if not (isinstance(self.dt, (int, float)) and 1e-4 <= self.dt <= 1.0):
            raise ValueError(f"MpcConfig.dt must be a step in [1e-4, 1] s, got {self.dt!r}")
        if not (isinstance(self.clf_cost_scale, (int, float)) and math.isfinite(self.clf_cost_scale)
                and self.clf_cost_scale > 0):
            raise ValueError(f"MpcConfig.clf_cost_scale must be a finite number > 0, got {self.clf_cost_scale!r}")
        if not (isinstance(self.decay_gamma, (int, float)) and 0 < self.decay_gamma <= 1):
            raise ValueError(f"MpcConfig.decay_gamma must lie in (0, 1], got {self.decay_gamma!r}")
        if not isinstance(self.clf_variant, ClfVariant):
            raise ValueError(f"MpcConfig.clf_variant must be a ClfVariant (eshpc.control.clf_variants), "
                             f"got {type(self.clf_variant).__name__}")
        if len(self.input_weight) != 4 or min(self.input_weight) <= 0:
            raise ValueError(f"MpcConfig.input_weight must be 4 positive numbers, got {self.input_weight!r}")

    def resolved_barrier(self, params: SystemParams) -> PerceptionBarrier:
        """``barrier``, or the default barrier of ``params`` when it is None."""
        return self.barrier if self.barrier is not None else default_barrier(params)

    def to_dict(self) -> dict:
        """The configuration as a JSON-serialisable dict (gains, limits and barrier included)."""
        d = asdict(self)
        d["gains"] = self.gains.to_dict()
        d["limits"] = self.limits.to_dict()
        d["barrier"] = self.barrier.to_dict() if self.barrier else None
        return d


def _default_mpc_gains() -> ClfGains:
    return clf_gains_for(LoopBandwidths(), SystemParams())


def _sqrt(v):
    """sqrt of a number (folded now) or of a CasADi symbol (computed in the stage)."""
    return math.sqrt(v) if isinstance(v, (int, float)) else ca.sqrt(v)


def _chol_upper(M: list) -> list:
    """The upper-triangular U with U^T U = M of a symmetric positive definite M given as nested
    lists of numbers or CasADi scalars (Cholesky-Banachiewicz): the same formula for a stage built
    on its configuration's numbers and for the parametric stage, where they are symbols. Zero
    entries that are Python numbers stay structural zeros."""
    n = len(M)
    U = [[0.0] * n for _ in range(n)]
    for i in range(n):
        U[i][i] = _sqrt(M[i][i] - sum(U[k][i] * U[k][i] for k in range(i)))
        for j in range(i + 1, n):
            U[i][j] = (M[i][j] - sum(U[k][i] * U[k][j] for k in range(i))) / U[i][i]
    return U


def _pair_residual(U: list, a, b):
    """``U [a; b]`` for a 2 x 2 upper-triangular U acting on two 3-vectors (the factor of the
    block ``[[k, c], [c, m]]`` kron I3 of a translational V block)."""
    return ca.vertcat(U[0][0] * a + U[0][1] * b, U[1][1] * b)


def _es_cost(params, ex, gains, scale, s):
    """V (exact, times ``scale``) and the Gauss-Newton residual whose ``|.|^2 / 2`` matches it to
    second order, from the ES-CLF's expressions ``ex``
    (:func:`eshpc.control.clf_variants.variant_expressions`): the error vectors of each V block
    weighted by the Cholesky factor of the block's quadratic form (k, c, m of V_xQ and V_xL; k_R,
    c_2, J of V_q with Psi -> |e_R|^2 / 2)."""
    g = gains
    w = _sqrt(scale)
    U1 = _chol_upper([[g.k_q, g.c_1], [g.c_1, params.m_Q]])
    U3 = _chol_upper([[g.k_l, g.c_3], [g.c_3, params.m_L]])
    J = [[float(v) for v in row] for row in np.asarray(params.J, float)]
    P2 = [[g.k_R if i == j else 0.0 for j in range(3)] + [g.c_2 if i == j else 0.0 for j in range(3)] for i in range(3)]
    P2 += [[g.c_2 if i == j else 0.0 for j in range(3)] + J[i] for i in range(3)]
    U2 = _chol_upper(P2)
    e2 = ca.vertcat(ex["e_R"], ex["e_w"])
    res2 = ca.vertcat(*[sum(U2[i][j] * e2[j] for j in range(i, 6)) for i in range(6)])
    res = w * ca.vertcat(
        _pair_residual(U1, ex["e_xQ"], ex["e_vQ"]),
        res2,
        s * _pair_residual(U3, ex["e_xL"], ex["e_vL"]),
    )
    return scale * ex["V"], res


def _baseline_residual(params, w, x, r, s):
    """The baseline's least-squares residual; ``w`` its weights (numbers or symbols)."""
    e_R, e_w = attitude_errors(quat_to_rot(x[X.q]), quat_to_rot(r[X.q]), x[X.omega], r[X.omega])
    att = ca.vertcat(_sqrt(w.attitude_x), _sqrt(w.attitude_y), _sqrt(w.attitude_z))
    return ca.vertcat(
        s * _sqrt(w.payload_position) * (x[X.xL] - r[X.xL]),
        s * _sqrt(w.payload_velocity) * (x[X.vL] - r[X.vL]),
        (1 - s) * _sqrt(w.quad_position) * (x[X.xQ] - r[X.xQ]),
        (1 - s) * _sqrt(w.quad_velocity) * (x[X.vQ] - r[X.vQ]),
        att * e_R,
        _sqrt(w.omega) * e_w,
        _sqrt(w.perception) * x[X.xLC][0:2],
    )


_BARRIER_NUMBERS = ("r_max", "kappa_x", "kappa_y", "alpha")  # and "depth" for the visibility cone
_GAIN_NUMBERS = ("k_q", "c_1", "k_R", "c_2", "k_l", "c_3")
_DECAY_NUMBERS = tuple(f"{b}_{ij}" for b in ("W1", "W2", "W3") for ij in ("00", "01", "11"))
_GEOMETRIC_NUMBERS = tuple(f"geometric_{k}" for k in ("w_load", "z_load", "w_att", "z_att", "w_quad", "z_quad",
                                                       "w_cable", "z_cable"))
_BASELINE_NUMBERS = ("payload_position", "payload_velocity", "quad_position", "quad_velocity",
                     "attitude_x", "attitude_y", "attitude_z", "omega", "perception")


def _check_kind(kind: str) -> None:
    if kind not in ("es-hpc-mpc", "baseline"):
        raise ValueError(f"unknown MPC kind {kind!r}; valid: es-hpc-mpc, baseline")


def stage_numbers(params: SystemParams, cfg: MpcConfig, kind: str) -> dict[str, float]:
    """The numbers of ``cfg`` a stage of ``kind`` depends on, by name, in the order of the
    parametric stage's input ``p`` (:func:`parametric_stage_function`): the step dt, the
    barrier's r_max, kappa_x, kappa_y, alpha (and depth), and for ES-HPC-MPC the ES-CLF gains,
    the entries of its decay matrices W1..W3 (:func:`eshpc.control.lyapunov.bound_matrices`), the
    cost scale and gamma, and for its variants (:attr:`MpcConfig.clf_variant`) the force law's
    gains (commanded attitude) and the thrust bound (coupled decay); for the baseline its weights. Everything else a stage depends on is
    :func:`stage_key`."""
    _check_kind(kind)
    bar = cfg.resolved_barrier(params)
    d = {"dt": float(cfg.dt), **{k: float(getattr(bar, k)) for k in _BARRIER_NUMBERS}}
    if bar.depth is not None:
        d["depth"] = float(bar.depth)
    if kind == "es-hpc-mpc":
        d.update({k: float(getattr(cfg.gains, k)) for k in _GAIN_NUMBERS})
        W = bound_matrices(cfg.gains, params)
        for b in ("W1", "W2", "W3"):
            d[f"{b}_00"], d[f"{b}_01"], d[f"{b}_11"] = (float(W[b][0, 0]), float(W[b][0, 1]), float(W[b][1, 1]))
        d["clf_cost_scale"] = float(cfg.clf_cost_scale)
        d["decay_gamma"] = float(cfg.decay_gamma)
        variant = cfg.clf_variant
        if variant.attitude == "commanded":
            geo = GeometricGains()
            d.update({k: float(getattr(geo, k.removeprefix("geometric_"))) for k in _GEOMETRIC_NUMBERS})
        if variant.decay == "coupled":
            d["thrust_bound"] = variant.bound(params)
    else:
        w = cfg.baseline
        attitude = dict(zip(("attitude_x", "attitude_y", "attitude_z"), w.attitude))  # per body axis
        d.update({k: float(attitude[k] if k in attitude else getattr(w, k)) for k in _BASELINE_NUMBERS})
    return d


def stage_key(params: SystemParams, cfg: MpcConfig, kind: str) -> tuple:
    """What a stage of ``kind`` depends on besides :func:`stage_numbers`: the vehicle, the kind,
    the smoothing eps of the CLF's norms (it selects a formula), whether the barrier is the
    visibility cone or the cylinder, and for ES-HPC-MPC the structure of its ES-CLF (the
    ``(attitude, decay)`` of :attr:`MpcConfig.clf_variant`; the baseline has none). Configurations
    with the same key share one parametric stage (one compiled library)."""
    _check_kind(kind)
    v = cfg.clf_variant if kind == "es-hpc-mpc" else ClfVariant()
    return params, kind, float(cfg.eps_norm), cfg.resolved_barrier(params).depth is not None, (v.attitude, v.decay)


def _needs_jerk(key: tuple) -> bool:
    """Whether the stage of ``key`` reads the reference's jerk (``r_ddot``): a V against R_c."""
    return key[4][0] == "commanded"


def _stage_outputs(params: SystemParams, kind: str, eps: float, structure: tuple, n, x, u, r, rd, s, rdd) -> list:
    """The stage's outputs, in the order of ``STAGE_OUTPUTS``, from the numbers ``n`` (name ->
    number or symbol, the names of :func:`stage_numbers`): the one body behind
    :func:`stage_function` and :func:`parametric_stage_function`. It reads no configuration, only
    ``n`` and the ES-CLF's ``structure`` (``(attitude, decay)``), so that what it depends on is
    exactly :func:`stage_key` and :func:`stage_numbers`. ``rdd``: the reference's jerk (only
    read by a V against the commanded attitude)."""
    xn = rk4(lambda y: dynamics_expr(params, y, u, s), x, n["dt"])
    A = ca.jacobian(xn, x)
    B = ca.jacobian(xn, u)
    xdot = dynamics_expr(params, x, u, s)
    barrier = SimpleNamespace(**{k: n[k] for k in _BARRIER_NUMBERS}, depth=n.get("depth"))
    bar = barrier_expressions(params, barrier, x, u, s, xdot)
    h, cbf = bar["h"], bar["cbf"]
    if kind == "es-hpc-mpc":
        gains = SimpleNamespace(**{k: n[k] for k in _GAIN_NUMBERS})
        W = {b: _Sym2(n[f"{b}_00"], n[f"{b}_01"], n[f"{b}_11"]) for b in ("W1", "W2", "W3")}
        variant = ClfVariant(*structure)
        geo = SimpleNamespace(**{k.removeprefix("geometric_"): n[k] for k in _GEOMETRIC_NUMBERS if k in n})
        ex = variant_expressions(variant, params, gains, x, r, rd, s, eps, W=W, thrust_bound=n.get("thrust_bound"),
                                 geometric=geo)
        V, res = _es_cost(params, ex, gains, n["clf_cost_scale"], s)
        Jr = ca.jacobian(res, x)
        g = ca.jacobian(V, x).T
        H = ca.mtimes(Jr.T, Jr)
        # the row uses V itself, not the scaled cost: the decay demanded is independent of the scale
        Vdot = ca.mtimes(ca.jacobian(ex["V"], x), xdot) + ca.mtimes(ca.jacobian(ex["V"], r), rd)
        if variant.attitude == "commanded":  # R_c moves with the reference's accelerations
            Vdot = Vdot + ca.mtimes(ca.jacobian(ex["V"], rd), rdd)
        clf = Vdot + n["decay_gamma"] * ex["demand"]
    else:
        res = _baseline_residual(params, SimpleNamespace(**{k: n[k] for k in _BASELINE_NUMBERS}), x, r, s)
        Jr = ca.jacobian(res, x)
        g = ca.mtimes(Jr.T, res)
        H = ca.mtimes(Jr.T, Jr)
        V = 0.5 * ca.dot(res, res)
        clf = ca.SX(0)
    out = {"x_next": xn, "A": A, "B": B, "g": g, "H": H, "clf": clf, "clf_x": ca.jacobian(clf, x),
           "clf_u": ca.jacobian(clf, u), "cbf": cbf, "cbf_x": ca.jacobian(cbf, x), "V": V, "h": h}
    # dense outputs: the solver reads them through a raw buffer, entry by entry
    return [ca.densify(out[name]) for name in STAGE_OUTPUTS]


class _Sym2:
    """A symmetric 2 x 2 matrix read as ``M[i, j]`` (the decay matrices in ``|z|^2_W``)."""

    def __init__(self, a, b, c):
        self._m = ((a, b), (b, c))

    def __getitem__(self, ij):
        return self._m[ij[0]][ij[1]]


def _stage_symbols(jerk: bool) -> tuple:
    """The stage's inputs ``(x, u, r, r_dot, s, r_ddot)`` and their names (``r_ddot`` only when ``jerk``)."""
    syms = (ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("r", NR), ca.SX.sym("r_dot", NR), ca.SX.sym("s"),
            ca.SX.sym("r_ddot", NR))
    names = ["x", "u", "r", "r_dot", "s"] + (["r_ddot"] if jerk else [])
    return syms, names


@functools.lru_cache(maxsize=16)
def stage_parts(params: SystemParams, cfg: MpcConfig, kind: str) -> ca.Function:
    """``(x, u, r, r_dot, s[, r_ddot]) -> (x_next, cost, clf, cbf)`` without derivatives, for the
    converged (IPOPT) solve of the same OCP: the exact cost V (ES) or the least-squares cost
    (baseline), the same RK4 step and the same constraint functions (``r_ddot`` as in
    :func:`stage_function`)."""
    full = stage_function(params, cfg, kind)
    (x, u, r, rd, s, rdd), names = _stage_symbols(_needs_jerk(stage_key(params, cfg, kind)))
    args = dict(zip(names, (x, u, r, rd, s, rdd)))
    out = full(**args)
    return ca.Function("stage_parts_" + kind.replace("-", "_"), list(args.values()),
                       [out["x_next"], out["V"], out["clf"], out["cbf"]], names, ["x_next", "cost", "clf", "cbf"])


@functools.lru_cache(maxsize=16)
def stage_function(params: SystemParams, cfg: MpcConfig, kind: str) -> ca.Function:
    """The stage Function ``(x, u, r, r_dot, s) -> STAGE_OUTPUTS`` of ``kind`` 'es-hpc-mpc' or
    'baseline' with ``cfg``'s numbers built in (see module doc): what the book's pages inspect and
    the converged solve uses. A V against the commanded attitude adds the input ``r_ddot``, the
    reference's jerk (:func:`eshpc.control.clf_variants.reference_jerk`). The RTI solver runs
    :func:`parametric_stage_function` instead, the same body with the numbers as an input."""
    key = stage_key(params, cfg, kind)  # checks the kind
    (x, u, r, rd, s, rdd), names = _stage_symbols(_needs_jerk(key))
    outs = _stage_outputs(params, kind, key[2], key[4], stage_numbers(params, cfg, kind), x, u, r, rd, s, rdd)
    name = "eshpc_stage_" + kind.replace("-", "_")
    return ca.Function(name, [x, u, r, rd, s, rdd][:len(names)], outs, names, STAGE_OUTPUTS)


@functools.lru_cache(maxsize=16)
def parametric_stage_function(key: tuple, names: tuple) -> ca.Function:
    """``(x, u, r, r_dot, s, p) -> STAGE_OUTPUTS``: the stage of :func:`stage_key` ``key`` with
    the numbers ``names`` (those of :func:`stage_numbers`, in order) as the input ``p``. One
    Function, hence one compiled library, serves every configuration of the key: the horizon
    sweeps, ablation variants and every trial of a tuning study, which change only numbers,
    compile nothing new."""
    params, kind, eps, _cone, structure = key
    syms = {k: ca.SX.sym(k) for k in names}
    (x, u, r, rd, s, rdd), inputs = _stage_symbols(_needs_jerk(key))
    outs = _stage_outputs(params, kind, eps, structure, syms, x, u, r, rd, s, rdd)
    p = ca.vertcat(*syms.values())
    name = "eshpc_pstage_" + kind.replace("-", "_")
    args = [x, u, r, rd, s, rdd][:len(inputs)]
    return ca.Function(name, [*args[:5], p, *args[5:]], outs, [*inputs[:5], "p", *inputs[5:]], STAGE_OUTPUTS)
