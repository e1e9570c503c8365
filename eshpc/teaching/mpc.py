"""MPC by real-time iteration, in two worked examples (chapter *ES-HPC-MPC*):

* :func:`pendulum_mpc` - a two-state pendulum held upright by an MPC, solved either by real-time
  iteration (one Gauss-Newton QP per step, :func:`pendulum_gn_step`) or to convergence by IPOPT
  (:func:`pendulum_nlp`);
* :func:`rti_step` - one real-time iteration on the package's own OCP, in plain loops:
  linearise, condense, solve the QP; the book asserts it equals
  :class:`~eshpc.control.mpc.rti.RtiSolver`'s step.

Nothing here is used by the controllers; the tests check each example against its claims.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import daqp
import numpy as np

from eshpc.state import NU, NX, X
from eshpc.control.mpc.ocp import stage_function
from eshpc.model.integrators import rk4

if TYPE_CHECKING:
    from eshpc.control.mpc.ocp import MpcConfig
    from eshpc.params import SystemParams

__all__ = ["PENDULUM", "pendulum_model", "pendulum_gn_step", "pendulum_nlp", "pendulum_mpc", "rti_step"]


PENDULUM = {"g_over_l": 9.81, "damping": 0.1, "inertia": 0.1}
"""The toy pendulum: g/l [1/s^2], damping b [1/s] and inertia m l^2 [kg m^2]."""


def pendulum_model(dt: float, g_over_l: float = PENDULUM["g_over_l"], damping: float = PENDULUM["damping"],
                   inertia: float = PENDULUM["inertia"]) -> ca.Function:
    """RK4 step ``F(x, u) -> (x_next, A, B)`` over dt [s] of the pendulum
    ``theta'' = (g/l) sin(theta) - b theta' + u / (m l^2)``, theta [rad] measured from upright."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")

    def f(y):
        return ca.vertcat(y[1], g_over_l * ca.sin(y[0]) - damping * y[1] + u / inertia)

    xn = rk4(f, x, dt)
    return ca.Function("F", [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)], ["x", "u"], ["x_next", "A", "B"])


def pendulum_gn_step(F: ca.Function, Xp: np.ndarray, Up: np.ndarray, x: np.ndarray, *, dt: float, q: tuple,
                     r: float, u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """One Gauss-Newton SQP step of the pendulum MPC from the plan ``Xp`` (N+1, 2), ``Up`` (N,)
    and the measured state ``x``: returns the new plan. The cost is
    ``sum_{k=1..N} dt (q_0 theta_k^2 + q_1 omega_k^2) / 2 + sum_k dt r u_k^2 / 2``."""
    N, w = len(Up), dt * np.asarray(q, float)
    # 1. linearise every node of the plan: x_{k+1} ~ F(x_k, u_k) + A_k dx_k + B_k du_k
    xn, A, B = (np.asarray(o) for o in F.map(N)(Xp[:N].T, Up[None, :]))
    A, B = A.reshape(2, N, 2).transpose(1, 0, 2), B.reshape(2, N).T
    gaps = xn.T - Xp[1:]                                     # F(x_k, u_k) - x_{k+1}
    # 2. condense: dx_k = S_k du + m_k, with dx_0 = x - Xp[0]
    S, m = np.zeros((N + 1, 2, N)), np.zeros((N + 1, 2))
    m[0] = x - Xp[0]
    for k in range(N):
        S[k + 1] = A[k] @ S[k]
        S[k + 1][:, k] += B[k]
        m[k + 1] = A[k] @ m[k] + gaps[k]
    # 3. the QP in du: Gauss-Newton Hessian of the least-squares cost, input bounds (DAQP)
    H = r * dt * np.eye(N) + sum(S[k].T @ (w[:, None] * S[k]) for k in range(1, N + 1))
    f = r * dt * Up + sum(S[k].T @ (w * (Xp[k] + m[k])) for k in range(1, N + 1))
    du, _, flag, _ = daqp.solve(H, f, np.zeros((0, N)), u_max - Up, -u_max - Up, np.zeros(N, np.int32))
    if flag < 1:
        raise RuntimeError(f"DAQP exit flag {flag}")
    return Xp + m + S @ du, Up + du


def pendulum_mpc(solver: str = "rti", *, theta0: float = 0.6, N: int = 30, dt: float = 0.02, duration: float = 2.0,
                 u_max: float = 0.6, q: tuple = (10.0, 0.1), r: float = 0.5, kick: tuple | None = None,
                 compare_nlp: bool = False) -> dict:
    """The pendulum of :func:`pendulum_model` (torque u [N m], ``|u| <= u_max``) started ``theta0``
    [rad] from upright and held there by an MPC over N nodes of dt [s], the cost of
    :func:`pendulum_gn_step` and the RK4 model as multiple-shooting constraints; the plant is the
    model itself, and ``kick = (t, d_omega)`` adds d_omega [rad/s] to its rate at time t [s].

    ``solver='rti'``: one Gauss-Newton QP per control step (:func:`pendulum_gn_step`), then the
    plan is shifted by one node; ``'ipopt'``: the same NLP solved to convergence at every step.
    ``compare_nlp`` (RTI only): also solve the converged NLP from every state the RTI loop visits,
    so ``u_nlp`` is what the converged MPC would apply there. Returns arrays t, theta, omega, u
    (and u_nlp)."""
    if solver not in ("rti", "ipopt"):
        raise ValueError(f"solver must be 'rti' or 'ipopt', got {solver!r}")
    F = pendulum_model(dt)
    nlp = pendulum_nlp(F, N, dt, u_max, q, r) if (solver == "ipopt" or compare_nlp) else None
    steps = int(round(duration / dt))
    x = np.array([theta0, 0.0])
    Xp, Up = np.tile(x, (N + 1, 1)), np.zeros(N)            # the plan: states (N+1, 2), inputs (N,)
    guess = (Xp.copy(), Up.copy())
    out = {"t": np.arange(steps) * dt, "theta": [], "omega": [], "u": [], "u_nlp": []}
    for i in range(steps):
        if kick is not None and abs(i * dt - kick[0]) < dt / 2:
            x = x + np.array([0.0, kick[1]])
        if solver == "rti":
            Xp, Up = pendulum_gn_step(F, Xp, Up, x, dt=dt, q=q, r=r, u_max=u_max)
        if nlp is not None:
            guess = nlp(x, *guess)
            out["u_nlp"].append(guess[1][0])
        u = Up[0] if solver == "rti" else guess[1][0]
        out["theta"].append(x[0]); out["omega"].append(x[1]); out["u"].append(u)
        x = np.asarray(F(x, u)[0]).ravel()
        # 4. shift: the plan starts one node later, its last node repeated
        Xp, Up = np.vstack([Xp[1:], Xp[-1:]]), np.append(Up[1:], Up[-1])
        guess = (np.vstack([guess[0][1:], guess[0][-1:]]), np.append(guess[1][1:], guess[1][-1]))
    return {k: np.asarray(v) for k, v in out.items() if len(v)} | {"settings": {
        "N": N, "dt": dt, "u_max": u_max, "q": q, "r": r, "theta0": theta0, "solver": solver, "kick": kick}}


def pendulum_nlp(F: ca.Function, N: int, dt: float, u_max: float, q: tuple, r: float):
    """The converged NLP of :func:`pendulum_mpc` (IPOPT, exact Hessian): a function
    ``(x0, X guess, U guess) -> (X, U)``."""
    opti = ca.Opti()
    Xv, Uv, x0 = opti.variable(2, N + 1), opti.variable(1, N), opti.parameter(2)
    opti.minimize(0.5 * dt * (q[0] * ca.sumsqr(Xv[0, 1:]) + q[1] * ca.sumsqr(Xv[1, 1:]) + r * ca.sumsqr(Uv)))
    opti.subject_to(Xv[:, 0] == x0)
    for k in range(N):
        opti.subject_to(Xv[:, k + 1] == F(Xv[:, k], Uv[k])[0])
    opti.subject_to(opti.bounded(-u_max, Uv, u_max))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-10})

    def solve(x, Xg, Ug):
        opti.set_value(x0, x)
        opti.set_initial(Xv, Xg.T)
        opti.set_initial(Uv, Ug[None, :])
        sol = opti.solve()
        return np.asarray(sol.value(Xv)).T, np.atleast_1d(np.asarray(sol.value(Uv))).ravel()

    return solve


def rti_step(params: SystemParams, cfg: MpcConfig, Xp: np.ndarray, Up: np.ndarray, x0: np.ndarray, s: int,
             R: np.ndarray, RD: np.ndarray, UREF: np.ndarray, kind: str = "es-hpc-mpc") -> dict:
    """One real-time iteration of the package's OCP from the plan ``Xp`` (N+1, 22), ``Up`` (N, 4),
    written for reading rather than speed (the package's :class:`~eshpc.control.mpc.rti.RtiSolver`
    does the same with preallocated buffers and a factorised QP). CLF rows at nodes 0..N-1 and CBF
    rows at nodes 1..N, both with slacks, for ``kind='es-hpc-mpc'``; none for the baseline.
    Returns the new plan X, U, the step du and the slacks d_clf, d_cbf."""
    N, dt = cfg.N, cfg.dt
    F = stage_function(params, cfg, kind)
    # 1. linearise: every node of the plan through the stage function (the last input repeated)
    Ue = np.vstack([Up, Up[-1:]])
    st = [F(x=Xp[k], u=Ue[k], r=R[k], r_dot=RD[k], s=s) for k in range(N + 1)]
    o = {name: [np.asarray(st[k][name], float) for k in range(N + 1)] for name in st[0].keys()}
    # 2. condense: dx_k = S_k du + m_k over du = (du_0, ..., du_{N-1}), dx_0 = x0 - Xp[0]
    S, mv = [np.zeros((NX, NU * N))], [x0 - Xp[0]]
    for k in range(N):
        Sk = o["A"][k] @ S[k]
        Sk[:, NU * k:NU * (k + 1)] += o["B"][k]
        S.append(Sk)
        mv.append(o["A"][k] @ mv[k] + o["x_next"][k].ravel() - Xp[k + 1])
    # cost: sum_k w_k (dx_k' H_k dx_k / 2 + g_k' dx_k) + inputs (u - u_ref)' R (u - u_ref) dt / 2
    wk = [dt] * N + [cfg.terminal_weight]
    Rw = np.diag(np.tile(cfg.input_weight, N)) * dt
    Hu, fu = Rw * (1.0 + cfg.step_damping), Rw @ (Up - UREF).ravel()
    for k in range(1, N + 1):
        Hk, gk = o["H"][k], o["g"][k].ravel()
        Hu = Hu + wk[k] * S[k].T @ Hk @ S[k]
        fu = fu + wk[k] * S[k].T @ (Hk @ mv[k] + gk)
    # 3. the QP in w = (du, d_clf, d_cbf), rows: rotor thrusts, CLF (<= 0), CBF (>= 0)
    on = kind == "es-hpc-mpc"
    nu, nw = NU * N, NU * N + 2 * N
    (l_c, q_c), (l_b, q_b) = cfg.clf_slack, cfg.cbf_slack
    H = np.zeros((nw, nw))
    H[:nu, :nu] = Hu
    H[nu:, nu:] = np.diag([q_c] * N + [q_b] * N)
    f = np.concatenate([fu, [l_c] * N, [l_b] * N])
    alloc, lim = cfg.limits.allocation, cfg.limits
    rows, lo, hi = [], [], []
    for k in range(N):                                          # T_min <= alloc (u_k + du_k) <= T_max
        row = np.zeros((4, nw))
        row[:, NU * k:NU * (k + 1)] = alloc
        rows.append(row)
        lo.append(lim.thrust_min - alloc @ Up[k])
        hi.append(lim.thrust_max - alloc @ Up[k])
    for k in range(N if on else 0):                             # clf_k + d clf_k <= d_clf_k
        row = np.zeros(nw)
        row[:nu] = o["clf_x"][k].ravel() @ S[k]
        row[NU * k:NU * (k + 1)] += o["clf_u"][k].ravel()
        row[nu + k] = -1.0
        rows.append(row[None, :])
        lo.append([-1e30])
        hi.append([-(o["clf"][k].item() + o["clf_x"][k].ravel() @ mv[k])])
    for k in range(1, N + 1 if on else 1):                       # cbf_k + d cbf_k + d_cbf_k >= 0
        row = np.zeros(nw)
        row[:nu] = o["cbf_x"][k].ravel() @ S[k]
        row[nu + N + k - 1] = 1.0
        rows.append(row[None, :])
        lo.append([-(o["cbf"][k].item() + o["cbf_x"][k].ravel() @ mv[k])])
        hi.append([1e30])
    A = np.vstack(rows)
    bu = np.concatenate([np.full(nu, 1e30), np.full(2 * N, 1e30 if on else 0.0), np.concatenate(hi)])
    bl = np.concatenate([np.full(nu, -1e30), np.zeros(2 * N), np.concatenate(lo)])
    sol, _, flag, _ = daqp.solve(H, f, A, bu, bl, np.zeros(len(bu), np.int32), primal_tol=1e-10)
    if flag < 1:
        raise RuntimeError(f"DAQP exit flag {flag}")
    du = sol[:nu]
    Xn = Xp + np.array([S[k] @ du + mv[k] for k in range(N + 1)])
    Xn[:, X.q] /= np.linalg.norm(Xn[:, X.q], axis=1, keepdims=True)
    return {"X": Xn, "U": Up + du.reshape(N, NU), "du": du.reshape(N, NU),
            "d_clf": sol[nu:nu + N], "d_cbf": sol[nu + N:]}
