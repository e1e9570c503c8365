"""Numerical checks of the model, used by the book's first chapter.

Each function returns plain numbers and arrays so a page can print and plot them;
the independent side of every comparison comes from :mod:`eshpc.verify.lagrangian`.
"""

from __future__ import annotations

import numpy as np

from eshpc.verify.lagrangian import constrained_accelerations, energy, momentum, rotation_matrix
from eshpc.model.dynamics import cable_tension, hybrid_dynamics
from eshpc.params import SystemParams
from eshpc.sim.record import Record
from eshpc.sim.initial_states import make_state
from eshpc.state import U, X

__all__ = ["random_taut_states", "tension_against_dae", "work_energy_balance", "impact_balance"]

_E3 = np.array([0.0, 0.0, 1.0])


def random_taut_states(params: SystemParams, n: int, rng: np.random.Generator,
                       speed: float = 3.0, rate: float = 6.0, thrust_factor: float = 2.5
                       ) -> tuple[np.ndarray, np.ndarray]:
    """n random taut states (uniform attitude and cable direction on their spheres,
    Gaussian velocities and body rates) and inputs (thrust in [0, thrust_factor m g])."""
    xs, us = [], []
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        xi = rng.normal(size=3)
        xi /= np.linalg.norm(xi)
        x_Q = rng.normal(size=3)
        v_Q = rng.normal(size=3) * speed
        w = rng.normal(size=3) * speed
        w -= (w @ xi) * xi
        xs.append(make_state(params, x_Q=x_Q, v_Q=v_Q, x_L=x_Q + params.l * xi, v_L=v_Q + w, q=q,
                             omega=rng.normal(size=3) * rate))
        us.append(np.concatenate([[rng.uniform(0, thrust_factor) * params.total_mass * params.g],
                                  rng.normal(size=3) * 0.05]))
    return np.array(xs), np.array(us)


def tension_against_dae(params: SystemParams, xs: np.ndarray, us: np.ndarray) -> dict:
    """Tension and accelerations of the model against the constrained-Lagrangian KKT
    solution at each (x, u). Returns both tensions and the worst absolute and
    relative differences."""
    f = hybrid_dynamics(params)
    fc = cable_tension(params)
    T_model, T_dae, acc_err = [], [], []
    for x, u in zip(xs, us):
        thrust = u[U.f] * rotation_matrix(x[X.q]) @ _E3
        aL, aQ, T = constrained_accelerations(params, x[X.xL], x[X.vL], x[X.xQ], x[X.vQ], thrust)
        xdot = np.asarray(f(x, u, 1)).ravel()
        acc_err.append(max(np.abs(xdot[X.vL] - aL).max(), np.abs(xdot[X.vQ] - aQ).max()))
        T_model.append(float(fc(x, u)))
        T_dae.append(T)
    T_model, T_dae = np.array(T_model), np.array(T_dae)
    abs_err = np.abs(T_model - T_dae)
    return {"T_model": T_model, "T_dae": T_dae, "max_abs_error": float(abs_err.max()),
            "max_rel_error": float((abs_err / np.maximum(np.abs(T_dae), 1e-9)).max()),
            "max_accel_error": float(max(acc_err)), "negative_share": float(np.mean(T_dae < 0))}


def work_energy_balance(record: Record, params: SystemParams) -> dict:
    """Total energy E(t) against E(0) + the work of thrust and torques,
    W(t) = int_0^t (f R e3 . v_Q + tau . omega) dt (trapezoid per held input).
    Valid for undisturbed flights; impacts show up as energy lost."""
    x, u = record.x, record.u
    E = np.array([energy(params, r[X.xL], r[X.vL], r[X.xQ], r[X.vQ], r[X.omega]) for r in x])

    def power(k_state: int, k_input: int) -> float:
        r, c = x[k_state], u[k_input]
        return c[U.f] * (rotation_matrix(r[X.q]) @ _E3) @ r[X.vQ] + c[U.tau] @ r[X.omega]

    steps = [0.5 * (power(k, k) + power(k + 1, k)) * (record.t[k + 1] - record.t[k]) for k in range(len(x) - 1)]
    W = np.concatenate([[0.0], np.cumsum(steps)])
    resid = (E - E[0]) - W
    return {"t": record.t, "E": E, "W": W, "residual": resid,
            "max_residual": float(np.abs(resid).max()), "energy_swing": float(np.ptp(E))}


def impact_balance(before: np.ndarray, after: np.ndarray, params: SystemParams) -> dict:
    """Momentum and kinetic energy across an impulse between two states."""
    p0 = momentum(params, before[X.vL], before[X.vQ])
    p1 = momentum(params, after[X.vL], after[X.vQ])

    def kin(x: np.ndarray) -> float:
        return 0.5 * params.m_L * x[X.vL] @ x[X.vL] + 0.5 * params.m_Q * x[X.vQ] @ x[X.vQ]

    xi = (before[X.xL] - before[X.xQ]) / np.linalg.norm(before[X.xL] - before[X.xQ])
    v_n = float(xi @ (before[X.vL] - before[X.vQ]))
    return {"momentum_before": p0, "momentum_after": p1, "momentum_change": float(np.linalg.norm(p1 - p0)),
            "energy_loss": float(kin(before) - kin(after)),
            "predicted_loss": 0.5 * params.reduced_mass * max(v_n, 0.0) ** 2, "closing_speed": v_n}
