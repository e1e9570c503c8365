"""Control barrier functions on toys with closed forms, the ideas of chapter *Keeping the payload
in view*:

* a planar single integrator kept inside a disc by a CBF-QP (:func:`disc_cbf_filter`,
  :func:`simulate_disc_cbf`);
* a 1-D double integrator driven at a wall, where the barrier has relative degree two: a
  first-order condition the input cannot reach, a high-order CBF, and a first-order condition
  imposed on the next node of a discretisation, as an MPC does (:func:`wall_filters`,
  :func:`simulate_wall`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eshpc.model.integrators import rk4

__all__ = ["disc_cbf_filter", "simulate_disc_cbf", "wall_filters", "simulate_wall", "WallRun"]


# --------------------------------------------------------------------------------------------
# A planar CBF-QP with a closed-form solution
# --------------------------------------------------------------------------------------------

def disc_cbf_filter(x: np.ndarray, u_des: np.ndarray, radius: float, alpha: float) -> np.ndarray:
    """The CBF-QP of a single integrator x' = u in the plane, kept in the disc ``norm(x) <= radius``::

        min_u |u - u_des|^2   s.t.   grad h . u + alpha h >= 0,   h = radius^2 - |x|^2.

    One affine constraint a . u + b >= 0 (a = -2 x, b = alpha h): the solution is u_des when it
    satisfies it, else u_des moved along a onto the constraint's boundary."""
    x, u_des = np.asarray(x, float), np.asarray(u_des, float)
    a = -2.0 * x
    b = alpha * (radius**2 - x @ x)
    viol = a @ u_des + b
    if viol >= 0 or not a @ a > 0:
        return u_des.copy()
    return u_des - viol / (a @ a) * a


def simulate_disc_cbf(x0: np.ndarray, goal: np.ndarray, radius: float, alpha: float, k: float = 1.0,
                      T: float = 6.0, dt: float = 0.005) -> dict:
    """The closed loop x' = disc_cbf_filter(x, k (goal - x)) integrated with classical RK4.

    Returns t (n,), x (n, 2), u_des and u (n, 2) [m/s], h (n,) [m^2]."""
    f = lambda x: disc_cbf_filter(x, k * (np.asarray(goal, float) - x), radius, alpha)
    n = int(round(T / dt)) + 1
    xs = np.zeros((n, 2))
    xs[0] = x0
    for i in range(n - 1):
        xs[i + 1] = rk4(f, xs[i], dt)
    u_des = k * (np.asarray(goal, float) - xs)
    u = np.array([f(x) for x in xs])
    return {"t": np.arange(n) * dt, "x": xs, "u_des": u_des, "u": u, "h": radius**2 - np.sum(xs**2, axis=1)}


# --------------------------------------------------------------------------------------------
# Relative degree two: a double integrator at a wall
# --------------------------------------------------------------------------------------------

def wall_filters(h: float, v: float, u_des: float, *, alpha: float, alpha2: float, dt: float) -> dict:
    """Three safety filters for p'' = u at a wall p <= p_max, with h = p_max - p (so h' = -v,
    h'' = -u). Each returns the input closest to ``u_des`` its condition admits (or None when
    it admits none):

    * ``first_order``: h' + alpha h >= 0 does not contain u (relative degree two): the filter
      can only pass u_des through when the condition holds and has no answer when it does not;
    * ``high_order``: the high-order CBF psi_1 = h' + alpha h, psi_1' + alpha2 psi_1 >= 0, i.e.
      u <= -(alpha + alpha2) v + alpha alpha2 h (also the exponential CBF with poles -alpha, -alpha2);
    * ``next_node``: the first-order condition imposed at the next node of a step dt,
      -v_1 + alpha h_1 >= 0 with the input held over the step (v_1 = v + dt u,
      h_1 = h - dt v - dt^2 u / 2), i.e. u <= (alpha (h - dt v) - v) / (dt (1 + alpha dt / 2)),
      the way an MPC's node k+1 constrains its input k."""
    first = u_des if -v + alpha * h >= 0 else None
    high = min(u_des, -(alpha + alpha2) * v + alpha * alpha2 * h)
    nxt = min(u_des, (alpha * (h - dt * v) - v) / (dt * (1 + alpha * dt / 2)))
    return {"first_order": first, "high_order": high, "next_node": nxt}


@dataclass
class WallRun:
    """One flight at the wall: time [s], wall clearance h [m], velocity v [m/s], input u [m/s^2]."""

    t: np.ndarray
    h: np.ndarray
    v: np.ndarray
    u: np.ndarray


def simulate_wall(kind: str, h0: float = 1.0, v0: float = 2.0, u_des: float = 1.0, *, alpha: float = 1.0,
                  alpha2: float = 1.0, dt: float = 0.02, T: float = 3.0) -> WallRun:
    """Fly p'' = u towards the wall from clearance ``h0`` at speed ``v0`` (towards the wall),
    the nominal input pushing on with ``u_des``, filtered by :func:`wall_filters` ``kind``,
    with a zero-order hold over ``dt`` (exact integration). A first-order filter with no
    answer passes u_des through (what a soft constraint with a cheap slack does)."""
    n = int(round(T / dt)) + 1
    h, v, u = np.zeros(n), np.zeros(n), np.zeros(n)
    h[0], v[0] = h0, v0
    for i in range(n - 1):
        out = wall_filters(h[i], v[i], u_des, alpha=alpha, alpha2=alpha2, dt=dt)[kind]
        u[i] = u_des if out is None else out
        h[i + 1] = h[i] - dt * v[i] - 0.5 * dt * dt * u[i]
        v[i + 1] = v[i] + dt * u[i]
    u[-1] = u[-2]
    return WallRun(np.arange(n) * dt, h, v, u)
