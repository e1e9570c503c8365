"""Fixed-step explicit integrators built as single CasADi Functions.

One call per step keeps the plant fast (the call overhead of a CasADi Function
dominates the arithmetic of a 22-state model)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import casadi as ca

if TYPE_CHECKING:
    import numpy as np

__all__ = ["rk4", "rk4_step"]


def rk4(f: Callable, x: ca.SX | np.ndarray, dt: float | ca.SX, f_mid: Callable | None = None,
        f_end: Callable | None = None) -> ca.SX | np.ndarray:
    """One classical Runge-Kutta step x + dt/6 (k1 + 2 k2 + 2 k3 + k4) of x' = f(x), the one RK4
    formula of the package (the plant's step and the MPC's discretisation, paper eq. dynamics;
    the book's worked examples in :mod:`eshpc.teaching`). ``x`` is a CasADi expression or a
    numpy array: the step uses only sums and products with scalars, so the same formula builds
    a symbolic step or takes a numeric one. ``f_mid`` and ``f_end`` evaluate the right-hand side
    at the step's middle and end when it depends on time through an exogenous input (default:
    ``f``)."""
    f_mid = f if f_mid is None else f_mid
    f_end = f if f_end is None else f_end
    k1 = f(x)
    k2 = f_mid(x + dt / 2 * k1)
    k3 = f_mid(x + dt / 2 * k2)
    k4 = f_end(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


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
    x_next = rk4(lambda y: xdot(y, u, s, w0), x, dt, f_mid=lambda y: xdot(y, u, s, wm),
                 f_end=lambda y: xdot(y, u, s, w1))
    return ca.Function(name, [x, u, s, w0, wm, w1, dt], [x_next],
                       ["x", "u", "s", "w0", "wm", "w1", "dt"], ["x_next"])
