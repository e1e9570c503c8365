"""eshpc.control.lyapunov.decay_margin, the exact margin of the decay condition over the rotor
box, against three independent routes: a brute-force grid of rotor thrusts evaluated through
clf_functions' V-dot, scipy's LP solver, and the CLF row of the MPC's own stage function."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from eshpc.control.actuators import RotorLimits
from eshpc.control.lyapunov import clf_functions, decay_margin
from eshpc.control.mpc import MpcConfig
from eshpc.control.mpc.ocp import stage_function
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.sim.initial_states import make_state

P = SystemParams()
CFG = MpcConfig()
LIM = RotorLimits()


def _states(n: int, seed: int, s: float):
    """n states scattered around a Lissajous reference (taut: cable length kept; slack: shorter)."""
    rng = np.random.default_rng(seed)
    ref = flat_reference(P, Lissajous(peak_speed=2.0, duration=8.0))
    tab = ref.table(rng.uniform(1.0, 7.0, n))
    xs = []
    for k in range(n):
        r = tab["r"][k]
        xi = rng.normal(size=3)
        xi = -np.abs(xi) * [0.4, 0.4, 1.0]
        xi /= np.linalg.norm(xi)
        x_Q = r[6:9] + rng.normal(scale=0.05, size=3)
        length = P.l if s == 1.0 else rng.uniform(0.5, 0.95) * P.l
        q = np.concatenate([[1.0], rng.normal(scale=0.1, size=3)])
        xs.append(make_state(P, x_Q=x_Q, v_Q=r[9:12] + rng.normal(scale=0.3, size=3), x_L=x_Q + length * xi,
                             v_L=r[3:6] + rng.normal(scale=0.3, size=3), q=q, omega=rng.normal(scale=0.5, size=3)))
    return np.array(xs), tab["r"], tab["r_dot"]


def _row(x, r, rd, s, T, gamma, eps=0.0):
    """V-dot + gamma |z|^2_W at rotor thrusts T, through clf_functions (not decay_condition)."""
    f = clf_functions(P, CFG.gains, eps)
    u = LIM.mixer @ T
    return float(f["Vdot"](x, u, r, rd, s)) + gamma * float(f["zWz"](x, r, s))


@pytest.mark.parametrize("s", [1.0, 0.0])
def test_the_margin_is_the_minimum_over_the_rotor_box(s):
    xs, rs, rds = _states(6, seed=3 if s else 4, s=s)
    m = decay_margin(xs, rs, rds, s, gains=CFG.gains, gamma=0.3, limits=LIM)
    grid = np.linspace(LIM.thrust_min, LIM.thrust_max, 5)
    for k in range(len(xs)):
        brute = min(_row(xs[k], rs[k], rds[k], s, np.array(T), 0.3) for T in itertools.product(grid, repeat=4))
        assert m.margin[k] == pytest.approx(brute, rel=1e-9, abs=1e-9)  # the box's vertices are in the grid
        assert _row(xs[k], rs[k], rds[k], s, m.thrusts[k], 0.3) == pytest.approx(m.margin[k], rel=1e-9, abs=1e-9)
        # and no interior point of a random sample does better
        rng = np.random.default_rng(k)
        for T in rng.uniform(LIM.thrust_min, LIM.thrust_max, (20, 4)):
            assert _row(xs[k], rs[k], rds[k], s, T, 0.3) >= m.margin[k] - 1e-9


def test_the_margin_equals_scipys_linear_programme():
    xs, rs, rds = _states(5, seed=5, s=1.0)
    m = decay_margin(xs, rs, rds, 1.0, gains=CFG.gains, gamma=1.0)
    for k in range(len(xs)):
        base = _row(xs[k], rs[k], rds[k], 1.0, np.zeros(4), 1.0)
        c = np.array([_row(xs[k], rs[k], rds[k], 1.0, e, 1.0) - base for e in np.eye(4)])  # finite in T: affine
        lp = linprog(c, bounds=[(LIM.thrust_min, LIM.thrust_max)] * 4, method="highs")
        assert lp.status == 0
        assert m.margin[k] == pytest.approx(base + lp.fun, rel=1e-8, abs=1e-8)


def test_the_margin_is_the_mpcs_own_clf_row_at_its_best_input():
    """With the MPC's norm smoothing and gamma, a + b.u is the stage's CLF row at any u."""
    cfg = MpcConfig(decay_gamma=0.5)
    stage = stage_function(P, cfg, "es-hpc-mpc")
    xs, rs, rds = _states(4, seed=6, s=1.0)
    m = decay_margin(xs, rs, rds, 1.0, gains=cfg.gains, gamma=0.5, eps=cfg.eps_norm)
    for k in range(len(xs)):
        clf = float(stage(xs[k], LIM.mixer @ m.thrusts[k], rs[k], rds[k], 1.0)[5])  # "clf" output
        assert clf == pytest.approx(m.margin[k], rel=1e-9, abs=1e-9)


def test_at_the_reference_nothing_is_demanded():
    """On the hover reference z = 0 and V's gradient vanishes: the margin is 0 for any input."""
    x0 = make_state(P)
    m = decay_margin(x0, x0[:19], np.zeros(19), 1.0, gains=CFG.gains)
    assert abs(m.margin[0]) < 1e-9 and m.demanded[0] == pytest.approx(0.0, abs=1e-12) and m.achievable[0]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="columns"):
        decay_margin(np.zeros((2, 5)), np.zeros(19), np.zeros(19), 1.0)
    with pytest.raises(ValueError, match="gamma"):
        decay_margin(make_state(P), np.zeros(19), np.zeros(19), 1.0, gamma=2.0)
    with pytest.raises(ValueError, match="finite"):
        decay_margin(np.full(22, np.nan), np.zeros(19), np.zeros(19), 1.0)
