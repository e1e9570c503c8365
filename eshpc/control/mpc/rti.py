"""Real-time iteration: one Gauss-Newton SQP step per control period.

Per call: shift the previous plan by the time that has passed (warm start), evaluate all
N + 1 stage linearisations in one compiled CasADi call, condense the multiple-shooting QP
onto the inputs and slacks in numpy, solve it with DAQP (a dual active-set solver for
dense QPs, warm-started from the previous active set), and apply the first input.

QP variables: w = [du_0 .. du_{N-1} (4N), d_clf_0 .. d_clf_{N-1} (N), d_cbf_1 .. d_cbf_N (N)].
"""

from __future__ import annotations

import time

import daqp
import numpy as np
from threadpoolctl import ThreadpoolController

from eshpc.params import SystemParams
from eshpc.state import NR, NU, NX, X
from eshpc.control.mpc.codegen import compiled
from eshpc.control.mpc.ocp import MpcConfig, stage_function

__all__ = ["RtiSolver", "QpFailure"]

_INF = 1e30
# The condensing multiplies many small matrices. A multithreaded BLAS gains nothing on them
# and, when the other core is busy (a second flight, an estimator, the plant), its threads
# wait on each other: the median step went from 1.7 ms to over 20 ms. One BLAS thread per solve.
_BLAS = ThreadpoolController()


class QpFailure(RuntimeError):
    """The QP could not be solved (infeasible, iteration limit, NaN)."""


class RtiSolver:
    """RTI for the OCP of ``kind`` ('es-hpc-mpc' or 'baseline').

    ``solve(x0, s, R, RD, UREF)`` with the reference at the N + 1 nodes (R, RD: (N+1, 19),
    UREF: (N, 4)) returns the first input; ``plan`` holds the predicted states and inputs.
    ``constrain_clf`` / ``constrain_cbf`` switch the constraint rows on or off.
    """

    def __init__(self, params: SystemParams, cfg: MpcConfig, kind: str, *, constrain_clf: bool | None = None,
                 constrain_cbf: bool | None = None, verbose: bool = True, warm_start: bool = False):
        self.params, self.cfg, self.kind = params, cfg, kind
        self.warm_start = warm_start
        self.keep_qp = False  # keep the last QP's data (for checking it with another solver)
        self.constrain_clf = (kind == "es-hpc-mpc") if constrain_clf is None else constrain_clf
        self.constrain_cbf = (kind == "es-hpc-mpc") if constrain_cbf is None else constrain_cbf
        start = time.perf_counter()
        fn = stage_function(params, cfg, kind).map(cfg.N + 1, "serial")
        self._fn, self.build_info = compiled(fn, verbose=verbose)
        self.build_info["startup_s"] = time.perf_counter() - start
        N = cfg.N
        self.nw = NU * N + 2 * N
        self.Rw = np.diag(np.tile(np.asarray(cfg.input_weight, float), N)) * cfg.dt
        self.alloc = cfg.limits.allocation
        # preallocated buffers, in CasADi's column-major layout (C-order transposes)
        n1 = N + 1
        self._in = [np.zeros((n1, NX)), np.zeros((n1, NU)), np.zeros((n1, NR)), np.zeros((n1, NR)), np.zeros(n1)]
        shapes = [(n1, NX), (n1 * NX, NX), (n1 * NU, NX), (n1, NX), (n1 * NX, NX), (n1,), (n1 * NX,), (n1 * NU,),
                  (n1,), (n1 * NX,), (n1,), (n1,)]
        self._out = [np.zeros(sh) for sh in shapes]
        self._buf, self._trigger = self._fn.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))
        self._Ain = np.zeros((4 * N, self.nw))
        for k in range(N):
            self._Ain[4 * k:4 * k + 4, NU * k:NU * (k + 1)] = self.alloc
        self._Su = np.zeros((n1, NX, NU * N))
        self.X = None  # (N+1, 22) predicted states
        self.U = None  # (N, 4) predicted inputs
        self._sense = None
        self.last = {}

    def reset(self) -> None:
        """Forget the plan (the next solve needs :meth:`initialize` first)."""
        self.X = None
        self.U = None
        self._sense = None

    # -- warm start --------------------------------------------------------------
    def initialize(self, X0: np.ndarray, U0: np.ndarray) -> None:
        """Set the plan: predicted states ``X0`` (N+1, 22) and inputs ``U0`` (N, 4)."""
        self.X = np.array(X0, float)
        self.U = np.array(U0, float)
        self._sense = None

    def shift(self, fraction: float) -> None:
        """Move the plan forward by ``fraction`` of a stage (linear interpolation, the
        last node held)."""
        if self.X is None or fraction <= 0:
            return
        N = self.cfg.N
        idx = np.arange(N + 1) + fraction
        i = np.minimum(np.floor(idx).astype(int), N)
        a = (idx - i)[:, None]
        j = np.minimum(i + 1, N)
        self.X = (1 - a) * self.X[i] + a * self.X[j]
        self.X[:, X.q] /= np.linalg.norm(self.X[:, X.q], axis=1, keepdims=True)
        iu = np.minimum(i[:N], N - 1)
        ju = np.minimum(iu + 1, N - 1)
        self.U = (1 - a[:N]) * self.U[iu] + a[:N] * self.U[ju]

    # -- one iteration -------------------------------------------------------------
    def solve(self, x0: np.ndarray, s: int, R: np.ndarray, RD: np.ndarray, UREF: np.ndarray) -> np.ndarray:
        """The first input of the plan after one RTI step from ``x0`` in mode ``s``; raises :class:`QpFailure`."""
        # a diverging plan overflows the condensing products; that is detected below and
        # raised as QpFailure, so numpy's floating-point warnings would only be noise
        with np.errstate(all="ignore"), _BLAS.limit(limits=1, user_api="blas"):
            return self._solve(x0, s, R, RD, UREF)

    def _solve(self, x0, s, R, RD, UREF):
        cfg, N = self.cfg, self.cfg.N
        t0 = time.perf_counter()
        n1 = N + 1
        self._in[0][:] = self.X
        self._in[1][:N] = self.U
        self._in[1][N] = self.U[-1]
        self._in[2][:] = R
        self._in[3][:] = RD
        self._in[4][:] = float(s)
        self._trigger()
        o = self._out
        xn = o[0]
        A = o[1].reshape(n1, NX, NX).transpose(0, 2, 1)
        B = o[2].reshape(n1, NU, NX).transpose(0, 2, 1)
        g = o[3]
        H = o[4].reshape(n1, NX, NX).transpose(0, 2, 1)
        clf, clf_x, clf_u = o[5], o[6].reshape(n1, NX), o[7].reshape(n1, NU)
        cbf, cbf_x, V, h = o[8], o[9].reshape(n1, NX), o[10], o[11]
        t1 = time.perf_counter()
        # -- condensing: dx_k = Su[k] du + m[k] -------------------------------------------
        nu = NU * N
        Su = self._Su
        Su[:] = 0.0
        m = np.empty((n1, NX))
        m[0] = x0 - self.X[0]
        d = xn[:N] - self.X[1:]
        for k in range(N):
            np.matmul(A[k], Su[k], out=Su[k + 1])
            Su[k + 1][:, NU * k:NU * (k + 1)] += B[k]
            m[k + 1] = A[k] @ m[k] + d[k]
        w = np.full(n1, cfg.dt)
        w[N] = cfg.terminal_weight
        HS = np.matmul(H, Su).reshape(n1 * NX, nu)
        Suw = (Su * w[:, None, None]).reshape(n1 * NX, nu)
        Q = Suw.T @ HS + self.Rw * (1.0 + cfg.step_damping)
        grad_x = (np.matmul(H, m[:, :, None])[:, :, 0] + g).reshape(-1)
        q = Suw.T @ grad_x + self.Rw @ (self.U - UREF).ravel()
        # -- full QP in w = [du, d_clf, d_cbf] -----------------------------------------
        nw = self.nw
        Hq = np.zeros((nw, nw))
        Hq[:nu, :nu] = Q
        fq = np.zeros(nw)
        fq[:nu] = q
        ls, qs = cfg.clf_slack
        lb_, qb_ = cfg.cbf_slack
        Hq[nu + np.arange(N), nu + np.arange(N)] = qs
        Hq[nu + N + np.arange(N), nu + N + np.arange(N)] = qb_
        fq[nu:nu + N] = ls
        fq[nu + N:] = lb_
        rows, upper, lower = [], [], []
        # rotor thrust bounds on u_k + du_k
        T_now = self.U @ self.alloc.T  # (N, 4)
        rows.append(self._Ain)
        upper.append((cfg.limits.thrust_max - T_now).ravel())
        lower.append((cfg.limits.thrust_min - T_now).ravel())
        if self.constrain_clf:  # clf_k + clf_x (Su du + m) + clf_u du_k - d_k <= 0
            nc = N if cfg.clf_nodes is None else min(cfg.clf_nodes, N)
            Ac = np.matmul(clf_x[:nc, None, :], Su[:nc])[:, 0, :]
            for k in range(nc):
                Ac[k, NU * k:NU * (k + 1)] += clf_u[k]
            Ac = np.hstack([Ac, -np.eye(N)[:nc], np.zeros((nc, N))])
            rows.append(Ac)
            upper.append(-(clf[:nc] + (clf_x[:nc] * m[:nc]).sum(1)))
            lower.append(np.full(nc, -_INF))
        if self.constrain_cbf:  # cbf_k + cbf_x (Su du + m) + d_k >= 0, nodes 1..N
            nb = N if cfg.cbf_nodes is None else min(cfg.cbf_nodes, N)
            Ab = np.matmul(cbf_x[1:nb + 1, None, :], Su[1:nb + 1])[:, 0, :]
            Ab = np.hstack([Ab, np.zeros((nb, N)), np.eye(N)[:nb]])
            rows.append(Ab)
            upper.append(np.full(nb, _INF))
            lower.append(-(cbf[1:nb + 1] + (cbf_x[1:nb + 1] * m[1:nb + 1]).sum(1)))
        Aq = np.vstack(rows)
        bu_g = np.concatenate(upper)
        bl_g = np.concatenate(lower)
        # scale each row to unit norm: same feasible set, far better conditioned for the
        # dual active-set solver (CLF rows are in watts, CBF rows in m^2/s, rotor rows in N)
        scale = 1.0 / np.maximum(np.linalg.norm(Aq, axis=1), 1e-12)
        Aq = Aq * scale[:, None]
        bu_g = np.where(bu_g >= _INF, _INF, bu_g * scale)
        bl_g = np.where(bl_g <= -_INF, -_INF, bl_g * scale)
        bu = np.concatenate([np.full(nu, _INF), np.full(2 * N, _INF), bu_g])
        bl = np.concatenate([np.full(nu, -_INF), np.zeros(2 * N), bl_g])
        t2 = time.perf_counter()
        if not (np.all(np.isfinite(Hq)) and np.all(np.isfinite(fq)) and np.all(np.isfinite(Aq))):
            raise QpFailure("non-finite QP data (the linearisation produced NaN or inf)")
        if self.keep_qp:
            self.last_qp = (Hq.copy(), fq.copy(), Aq.copy(), bu.copy(), bl.copy())
        sense = np.zeros(len(bu), dtype=np.int32) if self._sense is None or len(self._sense) != len(bu) else self._sense
        sol, fval, flag, info = daqp.solve(Hq, fq, Aq, bu, bl, sense, iter_limit=2000)
        t3 = time.perf_counter()
        if flag < 1 or not np.all(np.isfinite(sol)):
            self._sense = None
            raise QpFailure(f"DAQP exit flag {flag}")
        self._sense = None if not self.warm_start else np.where(np.asarray(info.get("lam", np.zeros(len(bu)))) != 0, 1, 0).astype(np.int32) \
            if "lam" in info else None
        self._last_solution = sol
        du = sol[:nu].reshape(N, NU)
        self.U = self.U + du
        dx = (Su.reshape(n1 * NX, nu) @ sol[:nu]).reshape(n1, NX) + m
        self.X = self.X + dx
        self.X[:, X.q] /= np.linalg.norm(self.X[:, X.q], axis=1, keepdims=True)
        self.last = {
            "V": float(V[0]), "h": float(h[0]), "clf_residual": float(clf[0]), "cbf_residual": float(cbf[1]),
            "slack_clf": float(sol[nu:nu + N].max()), "slack_cbf": float(sol[nu + N:].max()),
            "qp_iterations": float(info.get("iterations", np.nan)),
            "t_linearize_ms": 1e3 * (t1 - t0), "t_condense_ms": 1e3 * (t2 - t1), "t_qp_ms": 1e3 * (t3 - t2),
        }
        return self.U[0].copy()
