"""Real-time iteration: one Gauss-Newton SQP step per control period.

Per call: shift the previous plan by the time that has passed (warm start), evaluate all
N + 1 stage linearisations in one compiled CasADi call, condense the multiple-shooting QP
onto the inputs and slacks, solve it with DAQP (a dual active-set solver for dense QPs,
warm-started from the previous active set), and apply the first input.

Condensing is O(N^2) on preallocated buffers whose upper block triangle stays zero: a
forward sweep for the state sensitivities and a backward sweep of 23 x 23 cost-to-go
matrices on the state augmented with a constant 1, from which the condensed Hessian and
gradient follow. The sweeps run in one call of a small C kernel (``condense.c``, compiled
once for this CPU and cached like the CasADi code), or in numpy where no C compiler is
found (``condensing='numpy'``, the reference the kernel is tested against). The condensed QP is handed to
DAQP in least-distance form (its Hessian factorised here, DAQP gets H = I), which is the same
QP with the same constraints; only the solution is mapped back. With the kernel, the
constraint rows, that factorisation, the transformed rows and the step back are C calls too
(``eshpc_ldp``, ``eshpc_apply``); the numpy path does them with LAPACK (``_ldp_numpy``,
``_apply_numpy``), and the two are tested against each other.

QP variables: w = [du_0 .. du_{N-1} (4N), d_clf_0 .. d_clf_{N-1} (N), d_cbf_1 .. d_cbf_N (N)].
"""

from __future__ import annotations

import ctypes
import math
import time
import warnings
from pathlib import Path

import daqp
import numpy as np
from scipy.linalg.lapack import dpotrf, dtrtrs
from threadpoolctl import ThreadpoolController

from eshpc.params import SystemParams
from eshpc.state import NR, NU, NX, X
from eshpc.model.codegen import BoundedDict, compiled_kernel, compiled_once
from eshpc.control.mpc.ocp import MpcConfig, parametric_stage_function, stage_key, stage_numbers

__all__ = ["RtiSolver", "QpFailure", "ACTIVE_SLACK_TOL", "condensing_path"]

_INF = 1e30
_KERNEL_SOURCE = Path(__file__).with_name("condense.c")
#: a CLF / CBF row counts as active when its dual is nonzero or its slack exceeds this (in the
#: row's own scaled units: each row is divided by the norm of its input gradient)
ACTIVE_SLACK_TOL = 1e-6
# DAQP's primal tolerance. It applies to the least-distance rows, whose norms differ from
# the unit-scaled QP rows by up to ~1e2 (the slack weights are 1e-4), so 1e-6 let the
# warm-started answers violate a constraint by ~1e-5; 1e-9 keeps them within 1e-6.
_PTOL = 1e-9
# The condensing multiplies many small matrices. A multithreaded BLAS gains nothing on them
# and, when the other core is busy (a second flight, an estimator, the plant), its threads
# wait on each other: the median step went from 1.7 ms to over 20 ms. One BLAS thread per solve.
_BLAS_LIBS: list | None = None  # threadpoolctl's controllers of the loaded BLAS libraries, found once


class _OneBlasThread:
    """Run the block with every loaded BLAS library on one thread, then restore each one's
    count. threadpoolctl's own ``limit()`` inspects all loaded libraries on every entry (tens
    of microseconds, a few per cent of a step); the libraries are looked up once here, and a
    step only reads and, where needed, sets their thread counts (about a microsecond each)."""

    def __enter__(self):
        global _BLAS_LIBS
        if _BLAS_LIBS is None:
            _BLAS_LIBS = list(ThreadpoolController().select(user_api="blas").lib_controllers)
        self._saved = [(lc, n) for lc in _BLAS_LIBS if (n := lc.num_threads) != 1]
        for lc, _ in self._saved:
            lc.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        for lc, n in self._saved:
            lc.set_num_threads(n)
        return False


_MAPPED = BoundedDict(64)  # (stage key, numbers' names, N) -> (the loaded stage Function, its map over the N + 1 nodes)


def _compiled_stages(params: SystemParams, cfg: MpcConfig, kind: str, names: tuple, verbose: bool) -> tuple:
    """The N + 1 stage linearisations as one Function of ``(X, U, R, RD, S, P)``: the compiled
    parametric stage (:func:`eshpc.control.mpc.ocp.parametric_stage_function`, one library per
    vehicle, kind and barrier shape, loaded once per process by
    :func:`eshpc.model.codegen.compiled_once`) mapped over the nodes, P its numbers at every node.
    The library holds one stage with the configuration's numbers as an input, not the map: a
    horizon only says how many times it is called (CasADi's map loop costs microseconds a step),
    and the gains, weights, barrier and step are only numbers, so the horizon sweeps, the
    ablation variants and every trial of a tuning study share one library instead of compiling
    another (each costs seconds of the C compiler). ``names``: those of :func:`stage_numbers`."""
    key = stage_key(params, cfg, kind)
    stage, info = compiled_once(("rti-stage", key, names), lambda: parametric_stage_function(key, names),
                                verbose=verbose)
    mkey = (key, names, cfg.N)
    hit = _MAPPED.get(mkey)
    if hit is None or hit[0] is not stage:  # a stage loaded again (forget_compiled) gets a new map
        hit = _MAPPED[mkey] = (stage, stage.map(cfg.N + 1, "serial"))
    return hit[1], info


def condensing_path() -> str:
    """'c' if the compiled condensing kernel is available here (built or cached), else 'numpy'."""
    return "c" if compiled_kernel(_KERNEL_SOURCE)[0] is not None else "numpy"


def _normalize_quaternions(Xp: np.ndarray) -> None:
    """Scale each node's quaternion of the plan ``Xp`` (N+1, 22) to unit norm, in place
    (interpolated and Gauss-Newton-updated quaternions leave the unit sphere)."""
    q = Xp[:, X.q]
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]


class QpFailure(RuntimeError):
    """The QP could not be solved (infeasible, iteration limit, NaN)."""


class RtiSolver:
    """RTI for the OCP of ``kind`` ('es-hpc-mpc' or 'baseline').

    ``solve(x0, s, R, RD, UREF)`` with the reference at the N + 1 nodes (R, RD: (N+1, 19),
    UREF: (N, 4)) returns the first input; ``plan`` holds the predicted states and inputs.
    ``constrain_clf`` / ``constrain_cbf`` switch the constraint rows on or off.
    """

    def __init__(self, params: SystemParams, cfg: MpcConfig, kind: str, *, constrain_clf: bool | None = None,
                 constrain_cbf: bool | None = None, verbose: bool = True, warm_start: bool = True,
                 condensing: str = "auto"):
        if condensing not in ("auto", "c", "numpy"):
            raise ValueError(f"condensing must be 'auto', 'c' or 'numpy', got {condensing!r}")
        self.params, self.cfg, self.kind = params, cfg, kind
        self.warm_start = warm_start
        self.keep_qp = False  # keep the last QP's data (for checking it with another solver)
        self.constrain_clf = (kind == "es-hpc-mpc") if constrain_clf is None else constrain_clf
        self.constrain_cbf = (kind == "es-hpc-mpc") if constrain_cbf is None else constrain_cbf
        start = time.perf_counter()
        numbers = stage_numbers(params, cfg, kind)  # the decay matrices' eigenvalues: computed once
        self._fn, self.build_info = _compiled_stages(params, cfg, kind, tuple(numbers), verbose)
        self.build_info["startup_s"] = time.perf_counter() - start
        N = cfg.N
        self.nw = NU * N + 2 * N
        self.Rw = np.diag(np.tile(np.asarray(cfg.input_weight, float), N)) * cfg.dt
        self.alloc = cfg.limits.allocation
        # preallocated buffers, in CasADi's column-major layout (C-order transposes), keyed by the
        # stage Function's input and output names (STAGE_OUTPUTS) so that no code depends on their order
        n1 = N + 1
        self._in = {"x": np.zeros((n1, NX)), "u": np.zeros((n1, NU)), "r": np.zeros((n1, NR)),
                    "r_dot": np.zeros((n1, NR)), "s": np.zeros(n1),
                    "p": np.tile(np.fromiter(numbers.values(), float), (n1, 1))}
        self.needs_jerk = "r_ddot" in self._fn.name_in()  # a V against the commanded attitude (MpcConfig.clf_variant)
        if self.needs_jerk:
            self._in["r_ddot"] = np.zeros((n1, NR))
        shapes = {"x_next": (n1, NX), "A": (n1 * NX, NX), "B": (n1 * NU, NX), "g": (n1, NX), "H": (n1 * NX, NX),
                  "clf": (n1,), "clf_x": (n1 * NX,), "clf_u": (n1 * NU,), "cbf": (n1,), "cbf_x": (n1 * NX,),
                  "V": (n1,), "h": (n1,)}
        self._out = {name: np.zeros(sh) for name, sh in shapes.items()}
        self._buf, self._trigger = self._bind_buffers(self._fn, self._in, self._out)
        C = 1 + NU * N
        self._Z = np.zeros((n1, NX + 1, C))  # Z[k] = [S_k; e_0], see _solve
        self._Z[:, NX, 0] = 1.0
        zv = self._Z[1:, :NX, 1:]  # the B_k blocks of S_{k+1}: (N, 22, 4) strided view
        self._Bblk = np.lib.stride_tricks.as_strided(
            zv, shape=(N, NX, NU), strides=(zv.strides[0] + NU * zv.strides[2], zv.strides[1], zv.strides[2]),
            writeable=True)
        self._AD = np.zeros((N, NX + 1, NX + 1))  # A~_k = [[A_k, d_k], [0, 1]]
        self._AD[:, NX, NX] = 1.0
        self._W = np.zeros((n1, NX + 1, NX + 1))  # w_k [[H_k, g_k], [g_k^T, 0]]
        self._P = np.zeros((n1, NX + 1, NX + 1))
        self._tmp = np.zeros((NX + 1, NX + 1))
        self._wt = np.full(n1, cfg.dt)
        self._wt[N] = cfg.terminal_weight
        self._rd = np.diag(self.Rw) * (1.0 + cfg.step_damping)
        # constraint rows [rotor (4N); CLF (nc); CBF (nb)] x [du | d_clf | d_cbf]; the rotor
        # rows and the slack columns never change, the du columns of CLF/CBF rows are refilled
        self._nc = (N if cfg.clf_nodes is None else min(cfg.clf_nodes, N)) if self.constrain_clf else 0
        self._nb = (N if cfg.cbf_nodes is None else min(cfg.cbf_nodes, N)) if self.constrain_cbf else 0
        nc, nb, nu = self._nc, self._nb, NU * N
        self._Aq = np.zeros((4 * N + nc + nb, self.nw))
        for k in range(N):
            self._Aq[4 * k:4 * k + 4, NU * k:NU * (k + 1)] = self.alloc
        self._Aq[4 * N + np.arange(nc), nu + np.arange(nc)] = -1.0
        self._Aq[4 * N + nc + np.arange(nb), nu + N + np.arange(nb)] = 1.0
        self._rotor_scale = np.tile(1.0 / np.linalg.norm(self.alloc, axis=1), N)
        self._Aq[:4 * N] *= self._rotor_scale[:, None]
        ls, qs = cfg.clf_slack
        lb_, qb_ = cfg.cbf_slack
        self._qd = np.concatenate([np.full(N, float(qs)), np.full(N, float(qb_))])  # slack Hessian (diagonal)
        self._fd = np.concatenate([np.full(N, float(ls)), np.full(N, float(lb_))])
        self._sqd = np.sqrt(self._qd)
        self._bu = np.full(self.nw + len(self._Aq), _INF)
        self._bl = np.full(self.nw + len(self._Aq), -_INF)
        self._bl[nu:self.nw] = 0.0
        self._eye = np.eye(self.nw)  # DAQP's Hessian in the least-distance form
        self._clf_r = np.repeat(np.arange(nc), NU)  # entries of clf_u in the CLF rows
        self._clf_c = 1 + np.arange(NU * nc)
        flat = self._Aq.reshape(-1)  # diagonal views of the slack columns of the CLF / CBF rows
        self._clf_diag = flat[nu * self.nw + nu::self.nw + 1][:nc]
        self._cbf_diag = flat[(nu + nc) * self.nw + nu + N::self.nw + 1][:nb]
        self._rhs = np.empty((nu, len(self._Aq) + 1), order="F")
        self._rw = self.Rw.diagonal().copy()
        # the condensed [q | Q] (4N x 1+4N) is written into one buffer; its diagonal is a strided view
        self._Qbuf = np.zeros((N, NU, 1 + nu))
        self._Qdiag = self._Qbuf.reshape(-1)[1::nu + 2][:nu]
        self._shift_stages = 0.0
        self._shift_key = None  # the fraction whose interpolation indices are in _shift_ix
        self._shift_ix = None
        self.X = None  # (N+1, 22) predicted states
        self.U = None  # (N, 4) predicted inputs
        self._sense = None
        self.last = {}
        self._kernel = None if condensing == "numpy" else self._condense_kernel(condensing == "c", verbose)
        self.condensing = "numpy" if self._kernel is None else "c"
        self._ldp = self._apply = self._shift_c = None
        if self._kernel is not None:
            self._ldp, self._apply = self._bind_ldp(self._kernel_lib)
            self._shift_c = self._bind_shift(self._kernel_lib)

    @staticmethod
    def _bind_buffers(fn, inputs: dict, outputs: dict) -> tuple:
        """``fn``'s raw buffer with its arguments and results bound, by name, to the arrays of
        ``inputs`` and ``outputs`` (one for each of ``fn``'s names, of its number of entries);
        returns ``(buffer, trigger)``, the trigger evaluating ``fn`` in place."""
        for kind, arrays, names in (("input", inputs, fn.name_in()), ("output", outputs, fn.name_out())):
            if sorted(arrays) != sorted(names):
                raise RuntimeError(f"RtiSolver: buffers for the stage {kind}s {sorted(arrays)}, "
                                   f"the Function has {names}")
        buf, trigger = fn.buffer()
        for name, a in inputs.items():
            i = fn.index_in(name)
            if a.size != fn.numel_in(i):
                raise RuntimeError(f"RtiSolver: input {name!r} has {fn.numel_in(i)} entries, its buffer {a.size}")
            buf.set_arg(i, memoryview(a))
        for name, a in outputs.items():
            i = fn.index_out(name)
            if a.size != fn.numel_out(i):
                raise RuntimeError(f"RtiSolver: output {name!r} has {fn.numel_out(i)} entries, its buffer {a.size}")
            buf.set_res(i, memoryview(a))
        return buf, trigger

    #: what a solver carries from one step to the next (the rest is scratch, refilled every step)
    _STATE = ("X", "U", "_sense", "_shift_stages", "_shift_key", "_shift_ix", "last", "keep_qp", "_last_solution",
              "last_qp", "build_info")

    def __deepcopy__(self, memo):
        """A solver in the same state (a branched flight's controller, :class:`eshpc.sim.runner.Flight`):
        a new one, with its own buffers bound to its compiled code, given this one's plan, warm
        start and settings. (Copying the buffers would leave the compiled code and the kernels
        bound to this solver's memory.)"""
        import copy

        other = RtiSolver(self.params, self.cfg, self.kind, constrain_clf=self.constrain_clf,
                          constrain_cbf=self.constrain_cbf, verbose=False, warm_start=self.warm_start,
                          condensing=self.condensing)
        memo[id(self)] = other
        for name in self._STATE:
            if name in self.__dict__:
                setattr(other, name, copy.deepcopy(self.__dict__[name], memo))
        return other

    def reset(self) -> None:
        """Forget the plan (the next solve needs :meth:`initialize` first)."""
        self.X = None
        self.U = None
        self._sense = None
        self._shift_stages = 0.0

    # -- warm start --------------------------------------------------------------
    def initialize(self, X0: np.ndarray, U0: np.ndarray) -> None:
        """Set the plan: predicted states ``X0`` (N+1, 22) and inputs ``U0`` (N, 4)."""
        self.X = np.array(X0, float)
        self.U = np.array(U0, float)
        self._sense = None
        self._shift_stages = 0.0

    def shift(self, fraction: float) -> None:
        """Move the plan forward by ``fraction`` of a stage (linear interpolation, the
        last node held)."""
        if self.X is None or fraction <= 0:
            return
        self._shift_stages += fraction
        if self._shift_c is not None:
            self.X, self.U = self._shift_c(fraction)
            return
        # a flight shifts by the same fraction (control period / dt) at every call, up to the
        # rounding of (t - t_prev) / dt: the interpolation indices and weights are computed
        # once per fraction
        key = round(fraction, 12)
        if self._shift_key != key:
            N = self.cfg.N
            idx = np.arange(N + 1) + fraction
            i = np.minimum(np.floor(idx).astype(int), N)
            a = (idx - i)[:, None]
            j = np.minimum(i + 1, N)
            iu = np.minimum(i[:N], N - 1)
            self._shift_key = key
            self._shift_ix = (i, j, 1.0 - a, a, iu, np.minimum(iu + 1, N - 1), 1.0 - a[:N], a[:N])
        i, j, b, a, iu, ju, bu_, au = self._shift_ix
        self.X = b * self.X[i] + a * self.X[j]
        _normalize_quaternions(self.X)
        self.U = bu_ * self.U[iu] + au * self.U[ju]

    # -- one iteration -------------------------------------------------------------
    def solve(self, x0: np.ndarray, s: int, R: np.ndarray, RD: np.ndarray, UREF: np.ndarray,
              RDD: np.ndarray | None = None) -> np.ndarray:
        """The first input of the plan after one RTI step from ``x0`` in mode ``s``; raises :class:`QpFailure`.
        ``RDD`` (N+1, 19): the reference's jerk at the nodes, needed (only) by a V against the
        commanded attitude (:attr:`needs_jerk`)."""
        if self.needs_jerk:
            if RDD is None:
                raise ValueError("this ES-CLF measures the attitude against the commanded one and needs the "
                                 "reference's jerk: pass RDD (eshpc.control.clf_variants.reference_jerk)")
            self._in["r_ddot"][:] = RDD
        # a diverging plan overflows the condensing products; that is detected below and
        # raised as QpFailure, so numpy's floating-point warnings would only be noise. The
        # compiled path calls no BLAS; the numpy path's small products run on one BLAS thread.
        with np.errstate(all="ignore"):
            if self._ldp is not None:
                return self._solve(x0, s, R, RD, UREF)
            with _OneBlasThread():
                return self._solve(x0, s, R, RD, UREF)

    def _solve(self, x0, s, R, RD, UREF):
        N = self.cfg.N
        t0 = time.perf_counter()
        inp = self._in
        inp["x"][:] = self.X
        inp["u"][:N] = self.U
        inp["u"][N] = self.U[-1]
        inp["r"][:] = R
        inp["r_dot"][:] = RD
        inp["s"][:] = float(s)
        self._trigger()
        o = self._out
        clf, cbf, V, h = o["clf"], o["cbf"], o["V"], o["h"]  # CLF / CBF residuals and values per node
        t1 = time.perf_counter()
        # -- condensing: dx_k = Su_k du + m_k ---------------------------------------------
        # Z[k] = [S_k; e_0] with S_k = [m_k | Su_k] (22 x 1+4N) and e_0 the constant row that
        # carries the affine terms. Only the lower block triangle is ever written (columns of
        # du_j, j < k, at node k), so the rest stays zero without re-zeroing (both condensing
        # paths rely on it: the C kernel and _condense_numpy write the same entries).
        self._condense(o, x0)
        # -- constraint rows and least-distance form (see _ldp_numpy) ---------------------
        if self._ldp is not None:
            M, fz = self._ldp(UREF)
        else:
            M, fz = self._ldp_numpy(o, UREF)
        bu, bl = self._bu, self._bl
        nu, nw, nc, nb = NU * N, self.nw, self._nc, self._nb
        t2 = time.perf_counter()
        sense = self._warm_sense(len(bu))
        sol, fval, flag, info = daqp.solve(self._eye, fz, M, bu, bl, sense, iter_limit=2000, primal_tol=_PTOL)
        # (a sum is NaN or inf when any entry is; an overflow of finite entries is a failure too)
        if (flag < 1 or not math.isfinite(sol.sum())) and sense is not None and flag not in (-1,):
            # a warm start that did not work out (overdetermined, cycling, limit): once cold
            sol, fval, flag, info = daqp.solve(self._eye, fz, M, bu, bl, None, iter_limit=2000, primal_tol=_PTOL)
        t3 = time.perf_counter()
        if flag < 1 or not math.isfinite(sol.sum()):
            self._sense = None
            raise QpFailure(f"DAQP exit flag {flag}")
        lam = np.asarray(info.get("lam", ()))
        if self.warm_start and len(lam) == len(bu):
            sn = np.zeros(len(bu), dtype=np.int32)
            sn[lam > 0] = 1  # active at the upper bound
            sn[lam < 0] = 3  # active at the lower bound (DAQP: ACTIVE | LOWER)
            self._sense = sn
        else:
            self._sense = None
        self._shift_stages = 0.0
        sol = self._apply(sol) if self._apply is not None else self._apply_numpy(sol)
        self._last_solution = sol
        # activity of the rows the applied input answers to: CLF at node 0, CBF at node 1 (the
        # first the input can move): the row is on its bound (nonzero dual) or its slack is used
        ic, ib = nw + nu, nw + nu + nc
        s_clf0 = float(sol[nu]) if nc else np.nan
        s_cbf1 = float(sol[nu + N]) if nb else np.nan
        self.last = {
            "V": float(V[0]), "h": float(h[0]), "clf_residual": float(clf[0]), "cbf_residual": float(cbf[1]),
            "slack_clf": float(sol[nu:nu + N].max()), "slack_cbf": float(sol[nu + N:].max()),
            "slack_clf0": s_clf0, "slack_cbf1": s_cbf1,
            "clf_active": float((len(lam) > ic and lam[ic] != 0) or s_clf0 > ACTIVE_SLACK_TOL) if nc else np.nan,
            "cbf_active": float((len(lam) > ib and lam[ib] != 0) or s_cbf1 > ACTIVE_SLACK_TOL) if nb else np.nan,
            "qp_iterations": float(info.get("iterations", np.nan)),
            "t_linearize_ms": 1e3 * (t1 - t0), "t_condense_ms": 1e3 * (t2 - t1), "t_qp_ms": 1e3 * (t3 - t2),
        }
        return self.U[0].copy()

    def _condense(self, o, x0) -> None:
        """Fill ``_Z`` (the state sensitivities [S_k; e_0]) and ``_Qbuf`` ([q | Q] of the
        condensed QP, lower block triangle) from the stage outputs ``o`` (name -> array): by the
        compiled kernel (``condense.c``) when it is available, else by :meth:`_condense_numpy`."""
        if self._kernel is not None:
            self._kernel(o, x0)
        else:
            self._condense_numpy(o, x0)

    def _condense_kernel(self, required: bool, verbose: bool):
        """``kernel(o, x0)``: the compiled ``condense.c`` bound to this solver's buffers, or None
        (with a warning) when it cannot be built; ``required`` makes that an error instead."""
        lib, info = compiled_kernel(_KERNEL_SOURCE, verbose=verbose)
        if lib is None:
            msg = f"eshpc: the compiled condensing kernel is not available ({info['why']}); using numpy"
            if required:
                raise RuntimeError(msg.replace("; using numpy", ""))
            warnings.warn(msg, RuntimeWarning, stacklevel=3)
            return None
        self._kernel_lib = lib
        fn = lib.eshpc_condense
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_int] * 3 + [ctypes.c_void_p] * 12
        N = self.cfg.N
        n = NX + 1
        self._work = np.zeros(3 * n * n + NU * n)
        self._x0 = np.zeros(NX)
        o = self._out
        # in the order of eshpc_condense's pointer arguments
        bufs = (o["A"], o["B"], o["H"], o["g"], o["x_next"], self._in["x"], self._x0, self._wt, self._Z, self._P,
                self._Qbuf, self._work)
        if not all(a.flags.c_contiguous and a.dtype == np.float64 for a in bufs):
            raise RuntimeError("RtiSolver: a condensing buffer is not a C-contiguous float64 array")
        ptr = [a.ctypes.data for a in bufs]
        x0buf = self._x0

        def kernel(o_, x0) -> None:  # o_ is self._out, whose pointers are bound above
            x0buf[:] = x0
            if fn(N, NX, NU, *ptr) != 0:
                raise QpFailure("condensing kernel rejected its dimensions")

        return kernel

    def _bind_ldp(self, lib):
        """``(ldp(UREF), apply(z))``: ``condense.c``'s least-distance QP and step back, bound to
        this solver's buffers (the compiled forms of :meth:`_ldp_numpy` and :meth:`_apply_numpy`)."""
        N, nu, nw = self.cfg.N, NU * self.cfg.N, self.nw
        nc, nb = self._nc, self._nb
        m = len(self._Aq)
        ldp, app = lib.eshpc_ldp, lib.eshpc_apply
        ldp.restype = app.restype = ctypes.c_int
        ldp.argtypes = [ctypes.c_int] * 5 + [ctypes.c_void_p] * 13 + [ctypes.c_double] * 2 + [ctypes.c_void_p] * 9
        app.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 7
        self._Ucur = np.zeros((N, NU))  # the plan's inputs, then (after apply) the new ones
        self._Uref = np.zeros((N, NU))
        self._M = np.zeros((m, nw))  # DAQP's rows; entries the kernel never writes stay zero
        self._fz = np.zeros(nw)
        self._Uf = np.zeros((nu, nu))
        self._Yw = np.zeros((nu, nc + nb + 1 + 4 * N))
        self._alloc = np.ascontiguousarray(self.alloc, dtype=float)
        self._solbuf = np.zeros(nw)
        self._z = np.zeros(nw)
        o = self._out
        # eshpc_ldp's pointer arguments in its order (its 13 before the thrust limits, then 9), then X and sol
        bufs = (self._Z, self._Qbuf, self._rd, self._rw, self._Ucur, self._Uref, o["clf"], o["clf_x"], o["clf_u"],
                o["cbf"], o["cbf_x"], self._alloc, self._rotor_scale, self._sqd, self._fd, self._Aq, self._bu,
                self._bl, self._M, self._fz, self._Uf, self._Yw, self._in["x"], self._solbuf)
        if not all(a.flags.c_contiguous and a.dtype == np.float64 for a in bufs):
            raise RuntimeError("RtiSolver: a QP buffer is not a C-contiguous float64 array")
        p = [a.ctypes.data for a in bufs]
        lim = self.cfg.limits
        largs = (N, NX, NU, nc, nb, *p[:13], float(lim.thrust_min), float(lim.thrust_max), *p[13:22])
        # eshpc_apply's pointers (Uf, z, sqd, Z, sol, U, X) by name, not by their place in ``bufs``
        aargs = (N, NX, NU, X.q.start, *(a.ctypes.data for a in (self._Uf, self._z, self._sqd, self._Z, self._solbuf,
                                                                  self._Ucur, self._in["x"])))
        Ucur, Uref, zbuf = self._Ucur, self._Uref, self._z

        def ldp_c(UREF):
            Ucur[:] = self.U
            Uref[:] = UREF
            rc = ldp(*largs)
            if rc == 1:
                raise QpFailure("non-finite QP data (the linearisation produced NaN or inf)")
            if rc >= 2:
                raise QpFailure(f"condensed Hessian not positive definite (pivot {rc - 2})")
            if rc != 0:
                raise QpFailure("least-distance kernel rejected its dimensions")
            if self.keep_qp:
                self._keep_qp(self._Qbuf[:, :, 1:].reshape(nu, nu) + np.diag(self._rd),
                              self._Qbuf[:, :, 0].ravel() + self._rw * (self.U - UREF).ravel())
            return self._M, self._fz

        def apply_c(z):
            # the new plan is written over the stage function's input buffers (the plan this
            # step linearised at); they are refilled at the start of the next step
            zbuf[:] = z
            if app(*aargs) != 0:
                raise QpFailure("step-back kernel rejected its dimensions")
            self.U = Ucur.copy()
            self.X = self._in["x"].copy()
            return self._solbuf.copy()

        return ldp_c, apply_c

    def _bind_shift(self, lib):
        """``shift(fraction) -> (X, U)``: ``condense.c``'s ``eshpc_shift`` (the numpy code of
        :meth:`shift`), into new arrays."""
        fn = lib.eshpc_shift
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_int] * 4 + [ctypes.c_double] + [ctypes.c_void_p] * 4
        N = self.cfg.N
        q0 = X.q.start

        def shift_c(fraction):
            Xo = np.ascontiguousarray(self.X, dtype=float)
            Uo = np.ascontiguousarray(self.U, dtype=float)
            Xn, Un = np.empty((N + 1, NX)), np.empty((N, NU))
            if Xo.shape != Xn.shape or Uo.shape != Un.shape:
                raise ValueError(f"RtiSolver.shift: the plan has shapes {Xo.shape}, {Uo.shape}, "
                                 f"expected {Xn.shape}, {Un.shape}")
            if fn(N, NX, NU, q0, float(fraction), Xo.ctypes.data, Uo.ctypes.data, Xn.ctypes.data, Un.ctypes.data):
                raise ValueError(f"RtiSolver.shift: cannot shift by {fraction!r}")
            return Xn, Un

        return shift_c

    def _keep_qp(self, Q, q) -> None:
        """Keep this step's QP (Hessian from the lower triangle of ``Q``, gradient ``q``) in
        ``last_qp`` for checking it with another solver."""
        N, nu, nw = self.cfg.N, NU * self.cfg.N, self.nw
        Hq = np.zeros((nw, nw))
        Hq[:nu, :nu] = np.tril(Q) + np.tril(Q, -1).T
        Hq[nu + np.arange(2 * N), nu + np.arange(2 * N)] = self._qd
        self.last_qp = (Hq, np.concatenate([q, self._fd]), self._Aq.copy(), self._bu.copy(), self._bl.copy())

    def _ldp_numpy(self, o, UREF):
        """The QP's constraint rows, then its least-distance form ``(M, fz)`` (the bounds in
        ``_bu``, ``_bl``): numpy and LAPACK, the reference for ``condense.c``'s ``eshpc_ldp``.

        QP in w = [du, d_clf, d_cbf]: min w^T H w / 2 + f^T w with H = blockdiag(Q, diag(qd)).
        With H = R^T R (R = blockdiag(chol(Q)^T, sqrt(qd))), z = R w: min |z|^2 / 2 + fz^T z,
        fz = R^-T f, rows M = A R^-1. DAQP factorises a dense H in plain loops (about 1 ms at
        N = 20); with the factor computed here, DAQP gets H = I. Same QP, same constraints
        (simple bounds on the slacks stay simple bounds), solution mapped back exactly."""
        cfg, N = self.cfg, self.cfg.N
        n1 = N + 1
        clf, clf_x, clf_u = o["clf"], o["clf_x"].reshape(n1, NX), o["clf_u"].reshape(n1, NU)
        cbf, cbf_x = o["cbf"], o["cbf_x"].reshape(n1, NX)
        nu, nw = NU * N, self.nw
        Qb = self._Qbuf.reshape(nu, 1 + nu)
        S = self._Z[:, :NX, :]
        Q = Qb[:, 1:]  # lower block triangle; the Cholesky factorisation reads only the lower triangle
        self._Qdiag += self._rd
        q = Qb[:, 0] + self._rw * (self.U - UREF).ravel()
        nc, nb = self._nc, self._nb
        Aq, bu, bl = self._Aq, self._bu, self._bl
        # rotor thrust bounds on u_k + du_k
        T_now = (self.U @ self.alloc.T).ravel()  # (4N,)
        bu[nw:nw + nu] = (cfg.limits.thrust_max - T_now) * self._rotor_scale
        bl[nw:nw + nu] = (cfg.limits.thrust_min - T_now) * self._rotor_scale
        r0 = nw + nu
        if nc:  # clf_k + clf_x (Su du + m) + clf_u du_k - d_k <= 0
            Ac = np.matmul(clf_x[:nc, None, :], S[:nc])[:, 0, :]
            Ac[self._clf_r, self._clf_c] += clf_u[:nc].ravel()
            sc = 1.0 / np.sqrt(np.einsum("ij,ij->i", Ac[:, 1:], Ac[:, 1:]) + 1.0)
            np.multiply(Ac[:, 1:], sc[:, None], out=Aq[nu:nu + nc, :nu])
            np.negative(sc, out=self._clf_diag)
            bu[r0:r0 + nc] = -(clf[:nc] + Ac[:, 0]) * sc
        if nb:  # cbf_k + cbf_x (Su du + m) + d_k >= 0, nodes 1..N
            Ab = np.matmul(cbf_x[1:nb + 1, None, :], S[1:nb + 1])[:, 0, :]
            sb = 1.0 / np.sqrt(np.einsum("ij,ij->i", Ab[:, 1:], Ab[:, 1:]) + 1.0)
            rb = nu + nc
            np.multiply(Ab[:, 1:], sb[:, None], out=Aq[rb:rb + nb, :nu])
            self._cbf_diag[:] = sb
            bl[r0 + nc:r0 + nc + nb] = -(cbf[1:nb + 1] + Ab[:, 0]) * sb
        fd = self._fd
        # one reduction: NaN and inf propagate through the sums (an overflowing sum of finite
        # entries, |.| ~ 1e308, is a diverged plan all the same)
        if not np.isfinite(Qb.sum() + Aq.sum() + bu[nw:nw + nu + nc].sum() + bl[nw:].sum()):
            raise QpFailure("non-finite QP data (the linearisation produced NaN or inf)")
        if self.keep_qp:
            self._keep_qp(Q, q)
        L, info_c = dpotrf(Q, lower=1, clean=1)
        if info_c != 0:
            raise QpFailure(f"condensed Hessian not positive definite (dpotrf info {info_c})")
        rhs = self._rhs
        rhs[:, :-1] = Aq[:, :nu].T
        rhs[:, -1] = q
        Li, info_t = dtrtrs(L, rhs, lower=1)  # L^-1 [A_u^T | q]
        if info_t != 0:
            raise QpFailure(f"singular Cholesky factor (dtrtrs info {info_t})")
        self._L = L
        M = np.empty_like(Aq)
        M[:, :nu] = Li[:, :-1].T
        M[:, nu:] = Aq[:, nu:] / self._sqd
        return M, np.concatenate([Li[:, -1], fd / self._sqd])

    def _apply_numpy(self, z):
        """DAQP's ``z`` back to w = R^-1 z, and the plan moved by it (du, and dx = S du + m);
        the reference for ``condense.c``'s ``eshpc_apply``. Returns w."""
        N, nu = self.cfg.N, NU * self.cfg.N
        S = self._Z[:, :NX, :]
        du = dtrtrs(self._L, z[:nu], lower=1, trans=1)[0]
        self.U = self.U + du.reshape(N, NU)
        self.X = self.X + (S[:, :, 1:] @ du + S[:, :, 0])
        _normalize_quaternions(self.X)
        return np.concatenate([du, z[nu:] / self._sqd])

    def _condense_numpy(self, o, x0) -> None:
        """The condensing sweeps in numpy (the reference for the compiled kernel, and the path
        used without a C compiler)."""
        N = self.cfg.N
        n1 = N + 1
        xn, g = o["x_next"], o["g"]
        At = o["A"].reshape(n1, NX, NX)  # At[k] = A_k^T (C-contiguous)
        Bt = o["B"].reshape(n1, NU, NX)  # Bt[k] = B_k^T
        Hc = o["H"].reshape(n1, NX, NX)  # symmetric
        Z, AD, W, P, tmp, wt = self._Z, self._AD, self._W, self._P, self._tmp, self._wt
        Z[0, :NX, 0] = x0 - self.X[0]
        self._Bblk[:] = Bt[:N].transpose(0, 2, 1)
        AD[:, :NX, :NX] = At[:N].transpose(0, 2, 1)
        AD[:, :NX, NX] = xn[:N] - self.X[1:]
        np.multiply(Hc, wt[:, None, None], out=W[:, :NX, :NX])
        np.multiply(g, wt[:, None], out=W[:, :NX, NX])
        W[:, NX, :NX] = W[:, :NX, NX]
        for k in range(N):  # S_{k+1} = [A_k | d_k] [S_k; e_0]
            c = 1 + NU * k
            np.matmul(AD[k, :NX], Z[k, :, :c], out=Z[k + 1, :NX, :c])
        # backward: P_k = W_k + A~_k^T P_{k+1} A~_k on the augmented state [x; 1]
        # (A~ = [[A, d], [0, 1]], W = w [[H, g], [g^T, 0]]), linear in N
        P[N] = W[N]
        for k in range(N - 1, 0, -1):
            np.matmul(P[k + 1], AD[k], out=tmp)
            np.matmul(AD[k].T, tmp, out=P[k])
            P[k] += W[k]
        # [q_i | Q_i,0..i] = B_i^T P_{i+1} [S_{i+1}; e_0] (the upper block triangle comes out zero)
        PB = np.matmul(Bt[:N], P[1:, :NX, :])  # (N, 4, 23) = B_i^T P_{i+1}[:22, :]
        np.matmul(PB, Z[1:], out=self._Qbuf)

    # -- warm start of the active set ------------------------------------------------
    def _warm_sense(self, m: int):
        """The previous active set, moved by the whole stages the plan was shifted (the last
        stage's entries held), or None (cold start)."""
        sn = self._sense
        if sn is None or len(sn) != m:
            return None
        j = int(round(self._shift_stages))
        if j <= 0:
            return sn.copy()
        N, nu, nw = self.cfg.N, NU * self.cfg.N, self.nw
        j = min(j, N - 1)
        out = sn.copy()

        def mv(a, b, per):  # entries [a, b) in stage blocks of ``per``
            blk = out[a:b]
            src = sn[a:b]
            n = len(blk) // per
            if n > j:
                blk[:(n - j) * per] = src[j * per:]
                blk[(n - j) * per:] = np.tile(src[(n - 1) * per:], j)

        mv(0, nu, NU)
        mv(nu, nu + N, 1)
        mv(nu + N, nw, 1)
        mv(nw, nw + nu, NU)
        mv(nw + nu, nw + nu + self._nc, 1)
        mv(nw + nu + self._nc, m, 1)
        return out
