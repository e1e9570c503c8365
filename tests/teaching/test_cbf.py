"""The CBF toys (eshpc.teaching.cbf) against the QP they solve and their closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from eshpc.teaching import cbf


def test_disc_cbf_filter_is_the_qp_solution():
    rng = np.random.default_rng(0)
    active = 0
    for _ in range(60):
        x = rng.uniform(-0.7, 0.7, 2)
        u_des = rng.normal(size=2) * 2
        u = cbf.disc_cbf_filter(x, u_des, 1.0, 2.0)
        cons = {"type": "ineq", "fun": lambda w: -2 * x @ w + 2.0 * (1 - x @ x)}
        ref = minimize(lambda w: np.sum((w - u_des) ** 2), u_des * 0, constraints=[cons], method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 200}).x
        assert np.allclose(u, ref, atol=1e-6)
        active += not np.allclose(u, u_des)
    assert 5 < active < 55  # both branches were exercised


@pytest.mark.parametrize("alpha", [0.5, 2.0, 10.0])
def test_disc_cbf_closed_loop_keeps_h_above_its_exponential_bound(alpha):
    r = cbf.simulate_disc_cbf(np.array([-0.6, -0.3]), np.array([1.5, 0.8]), 1.0, alpha)
    h0 = r["h"][0]
    assert np.all(r["h"] >= h0 * np.exp(-alpha * r["t"]) - 1e-9)   # comparison lemma
    assert r["h"].min() > -1e-12
    if alpha >= 2.0:   # ends at the boundary point closest to the goal
        assert np.allclose(r["x"][-1], np.array([1.5, 0.8]) / np.hypot(1.5, 0.8), atol=1e-3)


def test_wall_filters_closed_forms():
    # next node: the condition holds with equality at the next (exactly integrated) node when active
    h, v, dt, a = 1.0, 2.0, 0.02, 1.0
    u = cbf.wall_filters(h, v, 1.0, alpha=a, alpha2=1.0, dt=dt)["next_node"]
    h1, v1 = h - dt * v - 0.5 * dt * dt * u, v + dt * u
    assert abs(-v1 + a * h1) < 1e-12
    assert cbf.wall_filters(h, v, 1.0, alpha=a, alpha2=1.0, dt=dt)["first_order"] is None
    # the high-order CBF keeps h >= 0 in continuous time from psi_1(0) >= 0
    a1, a2 = 2.0, 3.0
    rhs = lambda t, y: [y[1], cbf.wall_filters(1.0 - y[0], y[1], 1.0, alpha=a1, alpha2=a2, dt=1e-3)["high_order"]]
    sol = solve_ivp(rhs, (0, 4), [0.0, 2.0], max_step=1e-3, rtol=1e-10, atol=1e-12)
    assert np.all(1.0 - sol.y[0] >= -1e-8)


def test_next_node_braking_grows_as_one_over_dt():
    peaks = [np.abs(cbf.simulate_wall("next_node", dt=dt).u).max() for dt in (0.04, 0.02, 0.01)]
    assert 1.8 < peaks[1] / peaks[0] < 2.2 and 1.8 < peaks[2] / peaks[1] < 2.2
    assert cbf.simulate_wall("first_order").h.min() < 0 < cbf.simulate_wall("next_node").h.min()
