"""A CLF-QP on a cart (two states, one input), the worked example of chapter *Stability*: the
exponential decay the CLF demands, and what the slack does when the input is bounded.

Nothing here is used by the controllers; the tests check the example against its claims.
"""

from __future__ import annotations

import daqp
import numpy as np

__all__ = ["cart_clf_qp"]


def cart_clf_qp(x0: float = 1.0, v0: float = 0.0, *, m: float = 1.0, k: float = 4.0, c: float = 1.0,
                gamma: float = 1.5, u_max: float = np.inf, slack_weight: tuple = (10.0, 1.0),
                duration: float = 4.0, dt: float = 1e-3) -> dict:
    """A cart of mass ``m`` [kg] at position x [m], speed v [m/s], pushed by a force u [N]:
    ``x' = v, m v' = u``. The CLF ``V = k x^2 / 2 + m v^2 / 2 + c x v`` (the shape of the paper's
    V_xQ) is made to decay at the rate ``gamma`` [1/s] by a QP at every step::

        min_{u, d}  u^2 / 2 + rho_1 d + rho_2 d^2 / 2
        s.t.        L_f V + L_g V u + gamma V <= d,   |u| <= u_max,   d >= 0

    (``L_f V = k x v + c v^2``, ``L_g V = v + c x / m``). The QP is solved by DAQP, the solver of
    the book's MPC; the input is held over each step of ``dt`` [s] and the cart moves exactly
    under it. Returns arrays t, x, v, u, V, slack (the QP's d) and the settings."""
    if not (k > 0 and m > 0 and c * c < k * m):
        raise ValueError("V must be positive definite: need k > 0, m > 0 and c^2 < k m")
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    xs, vs, us, ds = np.empty(n + 1), np.empty(n + 1), np.full(n + 1, np.nan), np.full(n + 1, np.nan)
    xs[0], vs[0] = x0, v0
    H = np.diag([1.0, slack_weight[1]])
    f = np.array([0.0, slack_weight[0]])
    ub = np.array([u_max if np.isfinite(u_max) else 1e30, 1e30, 0.0])
    lb = np.array([-ub[0], 0.0, -1e30])
    for i in range(n):
        x, v = xs[i], vs[i]
        V = 0.5 * k * x * x + 0.5 * m * v * v + c * x * v
        LfV, LgV = k * x * v + c * v * v, v + c * x / m
        ub[2] = -(LfV + gamma * V)                        # row: L_g V u - d <= -(L_f V + gamma V)
        sol, _, flag, _ = daqp.solve(H, f, np.array([[LgV, -1.0]]), ub, lb, np.zeros(3, dtype=np.int32))
        if flag < 1:
            raise RuntimeError(f"DAQP exit flag {flag}")
        u, us[i], ds[i] = sol[0], sol[0], max(sol[1], 0.0)
        a = u / m
        xs[i + 1], vs[i + 1] = x + v * dt + 0.5 * a * dt * dt, v + a * dt
    V = 0.5 * k * xs**2 + 0.5 * m * vs**2 + c * xs * vs
    return {"t": t, "x": xs, "v": vs, "u": us, "V": V, "slack": ds,
            "settings": {"m": m, "k": k, "c": c, "gamma": gamma, "u_max": u_max, "dt": dt}}
