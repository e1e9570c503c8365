"""A converged solve of the same OCP with IPOPT (exact Hessian), to validate the RTI.

Same model, discretisation, cost, constraints, slacks and input bounds as
:class:`~eshpc.control.mpc.rti.RtiSolver`; solved to IPOPT's tolerance at every control step,
warm-started from the previous (shifted) solution. Slow (tens of ms per step): for
validation only.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.params import SystemParams
from eshpc.state import NR, NU, NX, X
from eshpc.control.mpc.ocp import MpcConfig, stage_parts
from eshpc.control.mpc.rti import RtiSolver

if TYPE_CHECKING:
    from typing import Any

    from numpy.typing import ArrayLike

__all__ = ["IpoptSolver"]


class IpoptSolver:
    """Drop-in replacement for :class:`RtiSolver` that solves each OCP to convergence."""

    def __init__(self, params: SystemParams, cfg: MpcConfig, kind: str, *, verbose: bool = True,
                 constrain_clf: bool | None = None, constrain_cbf: bool | None = None, tol: float = 1e-6,
                 **_: Any):
        self.params, self.cfg, self.kind = params, cfg, kind
        clf_on = (kind == "es-hpc-mpc") if constrain_clf is None else constrain_clf
        cbf_on = (kind == "es-hpc-mpc") if constrain_cbf is None else constrain_cbf
        N = cfg.N
        t0 = time.perf_counter()
        F = stage_parts(params, cfg, kind)
        Xs = ca.MX.sym("X", NX, N + 1)
        Us = ca.MX.sym("U", NU, N)
        Dc = ca.MX.sym("d_clf", N)
        Db = ca.MX.sym("d_cbf", N)
        P_x0 = ca.MX.sym("x0", NX)
        P_R = ca.MX.sym("R", NR, N + 1)
        P_RD = ca.MX.sym("RD", NR, N + 1)
        P_UR = ca.MX.sym("UREF", NU, N)
        P_s = ca.MX.sym("s")
        self.needs_jerk = "r_ddot" in F.name_in()  # a V against the commanded attitude (MpcConfig.clf_variant)
        P_RDD = ca.MX.sym("RDD", NR, N + 1)
        jerk = {"r_ddot": P_RDD} if self.needs_jerk else {}
        Ue = ca.horzcat(Us, Us[:, -1])
        out = F.map(N + 1)(x=Xs, u=Ue, r=P_R, r_dot=P_RD, s=ca.repmat(P_s, 1, N + 1), **jerk)
        xn, cost, clf, cbf = out["x_next"], out["cost"], out["clf"], out["cbf"]
        Rw = ca.DM(np.diag(cfg.input_weight))
        J = cfg.dt * ca.sum2(cost[:, :N]) + cfg.terminal_weight * cost[:, N]
        dU = Us - P_UR
        J += 0.5 * cfg.dt * ca.sum2(ca.sum1(dU * ca.mtimes(Rw, dU)))
        J += cfg.clf_slack[0] * ca.sum1(Dc) + 0.5 * cfg.clf_slack[1] * ca.sumsqr(Dc)
        J += cfg.cbf_slack[0] * ca.sum1(Db) + 0.5 * cfg.cbf_slack[1] * ca.sumsqr(Db)
        g = [Xs[:, 0] - P_x0, ca.vec(xn[:, :N] - Xs[:, 1:])]
        lbg = [np.zeros(NX), np.zeros(NX * N)]
        ubg = [np.zeros(NX), np.zeros(NX * N)]
        alloc = ca.DM(cfg.limits.allocation)
        g.append(ca.vec(ca.mtimes(alloc, Us)))
        lbg.append(np.full(4 * N, cfg.limits.thrust_min))
        ubg.append(np.full(4 * N, cfg.limits.thrust_max))
        # the rows at the nodes RtiSolver imposes them: CLF at 0..clf_nodes-1, CBF at 1..cbf_nodes
        nc = (N if cfg.clf_nodes is None else min(cfg.clf_nodes, N)) if clf_on else 0
        nb = (N if cfg.cbf_nodes is None else min(cfg.cbf_nodes, N)) if cbf_on else 0
        if nc:
            g.append(clf[:, :nc].T - Dc[:nc])
            lbg.append(np.full(nc, -np.inf))
            ubg.append(np.zeros(nc))
        if nb:
            g.append(cbf[:, 1:nb + 1].T + Db[:nb])
            lbg.append(np.zeros(nb))
            ubg.append(np.full(nb, np.inf))
        self._nc, self._nb = nc, nb
        w = ca.vertcat(ca.vec(Xs), ca.vec(Us), Dc, Db)
        p = ca.vertcat(P_x0, ca.vec(P_R), ca.vec(P_RD), ca.vec(P_UR), P_s, *([ca.vec(P_RDD)] if self.needs_jerk else []))
        nlp = {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol, "ipopt.max_iter": 200,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4, "expand": True,
                "ipopt.sb": "yes"}
        self._solver = ca.nlpsol("converged_mpc", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        nw = w.shape[0]
        self._lbw = np.full(nw, -np.inf)
        self._lbw[-2 * N:] = 0.0
        self._ubw = np.full(nw, np.inf)
        self.build_info = {"cached": False, "build_s": time.perf_counter() - t0, "startup_s": time.perf_counter() - t0}
        self.X = None
        self.U = None
        self._lam = None
        self._shift_stages = 0.0  # kept by RtiSolver.shift (its warm-start bookkeeping)
        self._shift_key = self._shift_ix = None  # RtiSolver.shift's interpolation cache
        self._shift_c = None  # RtiSolver.shift's compiled form: the numpy one here (tens of ms a step anyway)
        self.last = {}

    def reset(self) -> None:
        """Forget the plan and the multipliers (the next solve needs :meth:`initialize` first)."""
        self.X = self.U = self._lam = None
        self._shift_stages = 0.0

    def initialize(self, X0: ArrayLike, U0: ArrayLike) -> None:
        """Set the plan: predicted states ``X0`` (N+1, 22) and inputs ``U0`` (N, 4)."""
        self.X, self.U = np.array(X0, float), np.array(U0, float)
        self._lam = None
        self._shift_stages = 0.0

    def shift(self, fraction: float) -> None:
        """Move the plan forward by ``fraction`` of a stage, as :meth:`RtiSolver.shift`."""
        RtiSolver.shift(self, fraction)

    def solve(self, x0: np.ndarray, s: int, R: np.ndarray, RD: np.ndarray, UREF: np.ndarray,
              RDD: np.ndarray | None = None) -> np.ndarray:
        """The first input of the converged plan from ``x0`` in mode ``s``; raises ``RuntimeError`` if IPOPT fails.
        ``RDD``: the reference's jerk at the nodes, as :meth:`RtiSolver.solve`."""
        N = self.cfg.N
        t0 = time.perf_counter()
        if self.needs_jerk and RDD is None:
            raise ValueError("this ES-CLF measures the attitude against the commanded one and needs the "
                             "reference's jerk: pass RDD (eshpc.control.clf_variants.reference_jerk)")
        w0 = np.concatenate([self.X.ravel(), self.U.ravel(), np.zeros(2 * N)])
        p = np.concatenate([x0, R.ravel(), RD.ravel(), UREF.ravel(), [float(s)],
                            *([np.asarray(RDD, float).ravel()] if self.needs_jerk else [])])
        args = {"x0": w0, "p": p, "lbx": self._lbw, "ubx": self._ubw, "lbg": self._lbg, "ubg": self._ubg}
        if self._lam is not None:
            args["lam_g0"] = self._lam
        sol = self._solver(**args)
        stats = self._solver.stats()
        if not stats.get("success", False):
            raise RuntimeError(f"IPOPT: {stats.get('return_status')}")
        wv = np.asarray(sol["x"]).ravel()
        self._lam = np.asarray(sol["lam_g"]).ravel()
        self.X = wv[:NX * (N + 1)].reshape(N + 1, NX)
        self.U = wv[NX * (N + 1):NX * (N + 1) + NU * N].reshape(N, NU)
        self.X[:, X.q] /= np.linalg.norm(self.X[:, X.q], axis=1, keepdims=True)
        d = wv[-2 * N:]
        self.last = {"slack_clf": float(d[:N].max()), "slack_cbf": float(d[N:].max()),
                     "slack_clf0": float(d[0]) if self._nc else np.nan, "slack_cbf1": float(d[N]) if self._nb else np.nan,
                     "ipopt_iterations": float(stats.get("iter_count", np.nan)),
                     "t_solve_ms": 1e3 * (time.perf_counter() - t0)}
        return self.U[0].copy()
