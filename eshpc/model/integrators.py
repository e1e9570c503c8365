"""Fixed-step explicit integrators built as single CasADi Functions.

One call per step keeps the plant fast (the call overhead of a CasADi Function
dominates the arithmetic of a 22-state model)."""

from __future__ import annotations

import casadi as ca

__all__ = ["rk4_step"]


def rk4_step(xdot: ca.Function, name: str = "rk4") -> ca.Function:
    """Classical 4th-order Runge-Kutta step of ``xdot(x, u, s, w)``:
    ``(x, u, s, w0, wm, w1, dt) -> x_next`` with the exogenous input sampled at the
    step's start (w0), middle (wm) and end (w1); u and s are held (zero-order hold)."""
    nx = xdot.size1_in(0)
    nu = xdot.size1_in(1)
    nw = xdot.size1_in(3)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    s = ca.SX.sym("s")
    w0, wm, w1 = ca.SX.sym("w0", nw), ca.SX.sym("wm", nw), ca.SX.sym("w1", nw)
    dt = ca.SX.sym("dt")
    k1 = xdot(x, u, s, w0)
    k2 = xdot(x + dt / 2 * k1, u, s, wm)
    k3 = xdot(x + dt / 2 * k2, u, s, wm)
    k4 = xdot(x + dt * k3, u, s, w1)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, u, s, w0, wm, w1, dt], [x_next],
                       ["x", "u", "s", "w0", "wm", "w1", "dt"], ["x_next"])
