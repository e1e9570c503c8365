"""The optimal control problems of ES-HPC-MPC (paper eq. MPC) and of the HPA-MPC baseline,
as per-stage CasADi Functions with one common signature.

Stage function ``(x[22], u[4], r[19], r_dot[19], s) ->``

::

    x_next   RK4 step of the hybrid model over dt (eq. dynamics)
    A, B     its Jacobians
    g, H     gradient and Gauss-Newton Hessian of the stage cost in x
    clf      V-dot(x, u) + gamma |z|^2_W  (<= 0 required, eq. inequality_constraint_clf; gamma = 1 in the paper)
    clf_x, clf_u
    cbf      h-dot(x) + alpha h(x)  (>= 0 required, eq. inequality_constraint_cbf)
    cbf_x
    V, h     the stage cost (ES: clf_cost_scale x the ES-CLF V) and the barrier h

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

import casadi as ca
import numpy as np

from eshpc.control.actuators import RotorLimits
from eshpc.control.lyapunov import ClfGains, LoopBandwidths, clf_expressions, clf_gains_for
from eshpc.model.dynamics import dynamics_expr
from eshpc.model.integrators import rk4
from eshpc.params import SystemParams
from eshpc.control.perception import PerceptionBarrier, barrier_expressions, default_barrier
from eshpc.model.so3 import attitude_errors, quat_to_rot
from eshpc.state import NR, NU, NX, X

__all__ = ["MpcConfig", "BaselineWeights", "stage_function", "stage_parts", "STAGE_OUTPUTS"]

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


def _chol2(M):
    return np.linalg.cholesky(np.asarray(M, float))


def _es_cost(params, cfg, x, r, s):
    """V (exact) and the Gauss-Newton residual whose ``|.|^2 / 2`` matches V to second order."""
    g = cfg.gains
    ex = clf_expressions(params, g, x, r, s, cfg.eps_norm)
    w = math.sqrt(cfg.clf_cost_scale)
    L1 = _chol2([[g.k_q, g.c_1], [g.c_1, params.m_Q]]).T
    L3 = _chol2([[g.k_l, g.c_3], [g.c_3, params.m_L]]).T
    Jm = np.asarray(params.J)
    P2 = np.block([[g.k_R * np.eye(3), g.c_2 * np.eye(3)], [g.c_2 * np.eye(3), Jm]])
    L2 = np.linalg.cholesky(P2).T
    res = w * ca.vertcat(
        ca.mtimes(ca.DM(np.kron(L1, np.eye(3))), ca.vertcat(ex["e_xQ"], ex["e_vQ"])),
        ca.mtimes(ca.DM(L2), ca.vertcat(ex["e_R"], ex["e_w"])),
        s * ca.mtimes(ca.DM(np.kron(L3, np.eye(3))), ca.vertcat(ex["e_xL"], ex["e_vL"])),
    )
    return cfg.clf_cost_scale * ex["V"], res, ex


def _baseline_residual(params, cfg, x, r, s):
    w = cfg.baseline
    e_R, e_w = attitude_errors(quat_to_rot(x[X.q]), quat_to_rot(r[X.q]), x[X.omega], r[X.omega])
    sq = np.sqrt
    return ca.vertcat(
        s * sq(w.payload_position) * (x[X.xL] - r[X.xL]),
        s * sq(w.payload_velocity) * (x[X.vL] - r[X.vL]),
        (1 - s) * sq(w.quad_position) * (x[X.xQ] - r[X.xQ]),
        (1 - s) * sq(w.quad_velocity) * (x[X.vQ] - r[X.vQ]),
        ca.DM(np.sqrt(w.attitude)) * e_R,
        sq(w.omega) * e_w,
        sq(w.perception) * x[X.xLC][0:2],
    )


@functools.lru_cache(maxsize=16)
def stage_parts(params: SystemParams, cfg: MpcConfig, kind: str) -> ca.Function:
    """``(x, u, r, r_dot, s) -> (x_next, cost, clf, cbf)`` without derivatives, for the
    converged (IPOPT) solve of the same OCP: the exact cost V (ES) or the least-squares cost
    (baseline), the same RK4 step and the same constraint functions."""
    full = stage_function(params, cfg, kind)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    r = ca.SX.sym("r", NR)
    rd = ca.SX.sym("r_dot", NR)
    s = ca.SX.sym("s")
    out = full(x=x, u=u, r=r, r_dot=rd, s=s)
    return ca.Function("stage_parts_" + kind.replace("-", "_"), [x, u, r, rd, s],
                       [out["x_next"], out["V"], out["clf"], out["cbf"]], ["x", "u", "r", "r_dot", "s"],
                       ["x_next", "cost", "clf", "cbf"])


@functools.lru_cache(maxsize=16)
def stage_function(params: SystemParams, cfg: MpcConfig, kind: str) -> ca.Function:
    """The stage Function for ``kind`` 'es-hpc-mpc' or 'baseline' (see module doc)."""
    if kind not in ("es-hpc-mpc", "baseline"):
        raise ValueError(f"unknown MPC kind {kind!r}; valid: es-hpc-mpc, baseline")
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    r = ca.SX.sym("r", NR)
    rd = ca.SX.sym("r_dot", NR)
    s = ca.SX.sym("s")
    xn = rk4(lambda y: dynamics_expr(params, y, u, s), x, cfg.dt)
    A = ca.jacobian(xn, x)
    B = ca.jacobian(xn, u)
    xdot = dynamics_expr(params, x, u, s)
    bar = barrier_expressions(params, cfg.resolved_barrier(params), x, u, s, xdot)
    h, cbf = bar["h"], bar["cbf"]
    if kind == "es-hpc-mpc":
        V, res, ex = _es_cost(params, cfg, x, r, s)
        Jr = ca.jacobian(res, x)
        g = ca.jacobian(V, x).T
        H = ca.mtimes(Jr.T, Jr)
        # the row uses V itself, not the scaled cost: the decay demanded is independent of the scale
        Vdot = ca.mtimes(ca.jacobian(ex["V"], x), xdot) + ca.mtimes(ca.jacobian(ex["V"], r), rd)
        clf = Vdot + cfg.decay_gamma * ex["zWz"]
    else:
        res = _baseline_residual(params, cfg, x, r, s)
        Jr = ca.jacobian(res, x)
        g = ca.mtimes(Jr.T, res)
        H = ca.mtimes(Jr.T, Jr)
        V = 0.5 * ca.dot(res, res)
        clf = ca.SX(0)
    # dense outputs: the solver reads them through a raw buffer, entry by entry
    outs = [ca.densify(o) for o in (xn, A, B, g, H, clf, ca.jacobian(clf, x), ca.jacobian(clf, u), cbf,
                                    ca.jacobian(cbf, x), V, h)]
    name = "eshpc_stage_" + kind.replace("-", "_")
    return ca.Function(name, [x, u, r, rd, s], outs, ["x", "u", "r", "r_dot", "s"], STAGE_OUTPUTS)
