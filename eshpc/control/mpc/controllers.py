"""ES-HPC-MPC and the HPA-MPC baseline as controllers for :func:`eshpc.simulate`.

Both run the same real-time-iteration machinery (:mod:`eshpc.control.mpc.rti`) on the same model,
horizon and solver; they differ only in their OCP (:mod:`eshpc.control.mpc.ocp`). A failed QP or a
NaN never ends a flight: the controller applies the previous plan shifted in time, then,
after ``max_fallbacks`` consecutive failures, the hover command, and counts both in its
diagnostics.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from eshpc.reference.flatness import FlatReference
from eshpc.params import SystemParams
from eshpc.state import NR, NU, NX, X
from eshpc.control.mpc.ocp import MpcConfig
from eshpc.control.mpc.rti import QpFailure, RtiSolver
from eshpc.model.dynamics import hover_input
from eshpc.control.mpc.ipopt import IpoptSolver
from eshpc.control.clf_variants import reference_jerk

if TYPE_CHECKING:
    from collections.abc import Iterable
    from typing import Any

__all__ = ["CONTROL_RATE_HZ", "MpcController", "EsHpcMpc", "BaselineMpc"]

#: the rate [Hz] an MPC is called at unless told otherwise (the paper's Table II: 150 Hz)
CONTROL_RATE_HZ = 150


class MpcController:
    """An RTI MPC tracking a flat reference, called at ``control_rate_hz``.

    The MPC's step ``cfg.dt`` must be a whole number of control periods, so every node of
    every horizon falls on a pre-computed reference sample."""

    kind = "es-hpc-mpc"
    name = "mpc"

    def __init__(self, params: SystemParams, reference: FlatReference, cfg: MpcConfig = MpcConfig(), *,
                 control_rate_hz: int = CONTROL_RATE_HZ, max_fallbacks: int = 5, verbose: bool = True,
                 solver: str = "rti", **solver_options: Any):
        if not isinstance(reference, FlatReference):
            raise ValueError(f"reference must be a FlatReference, got {type(reference).__name__}")
        ratio = cfg.dt * control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"MpcConfig.dt = {cfg.dt} s must be a whole number of control periods "
                             f"(1/{control_rate_hz} s); e.g. dt = {3 / control_rate_hz:.4f}")
        self.params, self.reference, self.cfg = params, reference, cfg
        self.rate = int(control_rate_hz)
        self.n_sub = int(round(ratio))
        self.max_fallbacks = int(max_fallbacks)
        if solver not in ("rti", "ipopt"):
            raise ValueError(f"solver must be 'rti' or 'ipopt' (converged, for validation), got {solver!r}")
        if solver == "rti":
            self.solver = RtiSolver(params, cfg, self.kind, verbose=verbose, **solver_options)
        else:
            self.solver = IpoptSolver(params, cfg, self.kind, verbose=verbose, **solver_options)
        self.solver_name = solver
        horizon = reference.trajectory.duration + (cfg.N + 2) * cfg.dt + 1.0
        times = np.arange(0.0, horizon, 1.0 / self.rate)
        self._table = reference.table(times)
        if self.solver.needs_jerk:  # a V against the commanded attitude moves with the reference's accelerations
            self._table["r_ddot"] = reference_jerk(reference, times)
        self._node_offsets = self.n_sub * np.arange(cfg.N + 1)
        self._hover = hover_input(params)
        self._faults: tuple[tuple[str, float, float], ...] = ()
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the previous call and the failure counts (before a flight)."""
        self.solver.reset()
        self._t_prev = None
        self._s_prev = None
        self._fails = 0
        self.failures = 0
        self.hover_fallbacks = 0
        self.diagnostics: dict[str, float] = {}

    def inject_solver_faults(self, windows: Iterable[tuple[str, float, float]]) -> None:
        """Fault injection for robustness tests: within each window ``(kind, start, stop)`` [s]
        of control time the solver fails (``kind`` 'fail': it raises :class:`QpFailure`) or
        returns NaN ('nan'), so the fallbacks are exercised. Replaces earlier windows; kept
        across :meth:`reset`."""
        faults = []
        for kind, a, b in windows:
            if kind not in ("fail", "nan") or not (float(a) < float(b)):
                raise ValueError(f"a solver fault is ('fail' or 'nan', start, stop) with start < stop, "
                                 f"got {(kind, a, b)!r}")
            faults.append((kind, float(a), float(b)))
        self._faults = tuple(faults)

    def _solve(self, t: float, x: np.ndarray, s: int, R: np.ndarray, RD: np.ndarray, UREF: np.ndarray,
               RDD: np.ndarray | None) -> np.ndarray:
        for kind, a, b in self._faults:
            if a <= t < b:
                if kind == "fail":
                    raise QpFailure("injected failure")
                return np.full(NU, np.nan)
        if RDD is None:  # the paper's V: the five-argument call that solvers (and wrappers of them) take
            return self.solver.solve(np.asarray(x, float), int(s), R, RD, UREF)
        return self.solver.solve(np.asarray(x, float), int(s), R, RD, UREF, RDD)

    def config(self) -> dict:
        """The MPC's settings, trajectory and build information as a dict (recorded with a flight)."""
        return {"kind": self.kind, "solver": self.solver_name, "mpc": self.cfg.to_dict(), "trajectory": self.reference.trajectory.config(),
                "control_rate_hz": self.rate, "build": self.solver.build_info}

    def _nodes(self, t: float):
        j = int(round(t * self.rate))
        return np.minimum(j + self._node_offsets, len(self._table["t"]) - 1)

    def _initial_plan(self, x: np.ndarray, idx: np.ndarray):
        Xp = np.zeros((self.cfg.N + 1, NX))
        Xp[:, :NR] = self._table["r"][idx]
        Xp[:, X.xLC] = self._table["x_LC"][idx]
        Xp[0] = x
        return Xp, self._table["u"][idx[:-1]].copy()

    def __call__(self, t: float, x: np.ndarray, s: int) -> np.ndarray:
        start = time.perf_counter()
        idx = self._nodes(t)
        j, n_sub = int(idx[0]), self.n_sub
        if idx[-1] == j + n_sub * self.cfg.N:  # inside the table: every node a basic slice, no copies
            R, RD = self._table["r"][j:idx[-1] + 1:n_sub], self._table["r_dot"][j:idx[-1] + 1:n_sub]
            UREF = self._table["u"][j:idx[-2] + 1:n_sub]
            RDD = self._table["r_ddot"][j:idx[-1] + 1:n_sub] if "r_ddot" in self._table else None
        else:  # the last nodes past the table's end hold its last row
            R, RD, UREF = self._table["r"][idx], self._table["r_dot"][idx], self._table["u"][idx[:-1]]
            RDD = self._table["r_ddot"][idx] if "r_ddot" in self._table else None
        if self.solver.X is None or s != self._s_prev:
            # first call, or the cable changed mode: the old plan was predicted with the
            # other model (a slack-mode plan lets the payload fall through the cable length),
            # so restart from the reference
            self.solver.initialize(*self._initial_plan(x, idx))
            self._s_prev = s
        elif self._t_prev is not None:
            self.solver.shift((t - self._t_prev) / self.cfg.dt)
        self._t_prev = t
        fallback = 0.0
        try:
            u = self._solve(t, x, s, R, RD, UREF, RDD)
            if not np.all(np.isfinite(u)):
                raise FloatingPointError("non-finite input from the QP")
            self._fails = 0
        except Exception as exc:  # noqa: BLE001 - a failed solve must not end the flight
            self.failures += 1
            self._fails += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            fallback = 1.0
            plan_ok = self.solver.U is not None and np.all(np.isfinite(self.solver.U))
            if self._fails <= self.max_fallbacks and plan_ok:
                u = self.solver.U[0].copy()
            else:
                self.hover_fallbacks += 1
                fallback = 2.0
                u = self._hover.copy()
                self.solver.reset()
        d = dict(self.solver.last) if fallback == 0.0 else {}
        d.update({"fallback": fallback, "qp_failures": float(self.failures), "solve_ms": 1e3 * (time.perf_counter() - start),
                  "mode": float(s)})  # the mode the OCP was built for (the detector's, on the estimator)
        self.diagnostics = d
        return u


class EsHpcMpc(MpcController):
    """ES-HPC-MPC: ES-CLF running and terminal cost, CLF and CBF constraints with slacks."""

    kind = "es-hpc-mpc"
    name = "es-hpc-mpc"


class BaselineMpc(MpcController):
    """HPA-MPC reconstruction: per-mode tracking cost, perception as a soft cost,
    no CLF or CBF constraints (same model, horizon and solver)."""

    kind = "baseline"
    name = "baseline"
