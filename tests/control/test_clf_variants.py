"""eshpc.control.clf_variants against independent routes: the flatness map (R_c is R_d on the
reference), the numpy geometric controller (the force law), a finite difference in time of V along
the model and the reference (the Lie derivative, jerk term included), a brute-force grid of rotor
thrusts (the margin), and the tilt inequality behind the coupled decay."""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np
import pytest

from eshpc.control.actuators import RotorLimits
from eshpc.control.clf_variants import (CLF_VARIANTS, ClfVariant, commanded_attitude_expr, commanded_force_expr,
                                        coupled_decay_matrix, coupled_gains, reference_jerk, variant_condition,
                                        variant_margin)
from eshpc.control.lyapunov import decay_margin
from eshpc.control.mpc import MpcConfig
from eshpc.control.payload_geometric import GeometricGains, GeometricPayloadController
from eshpc.model.dynamics import dynamics_expr
from eshpc.model.so3 import attitude_error_np, exp_so3, quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.state import NR, NU, NX, X

from tests.control.test_decay_margin import _states

P = SystemParams()
CFG = MpcConfig()
LIM = RotorLimits()
REF = flat_reference(P, Lissajous(peak_speed=2.0, duration=8.0))


def _sym():
    return ca.SX.sym("x", NX), ca.SX.sym("r", NR), ca.SX.sym("rd", NR), ca.SX.sym("s")


def test_the_paper_variant_is_decay_margin():
    xs, rs, rds = _states(6, seed=3, s=1.0)
    a = decay_margin(xs, rs, rds, 1.0, gains=CFG.gains, gamma=0.3, eps=1e-3)
    b = variant_margin(CLF_VARIANTS["paper"], xs, rs, rds, np.zeros_like(rs), 1.0, gains=CFG.gains, gamma=0.3,
                       eps=1e-3)
    np.testing.assert_allclose(b.margin, a.margin, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.V, a.V, rtol=1e-12)


def test_the_commanded_attitude_on_the_reference_is_the_flat_attitude():
    x, r, rd, s = _sym()
    f = ca.Function("Rc", [x, r, rd, s], [commanded_attitude_expr(P, GeometricGains(), x, r, rd, s)])
    t = np.array([0.7, 2.3, 4.1, 6.6])
    tab = REF.table(t)
    for k in range(len(t)):
        Rc = np.asarray(f(REF.state(t[k]), tab["r"][k], tab["r_dot"][k], 1.0))
        np.testing.assert_allclose(Rc, quat_to_rot_np(tab["r"][k][X.q]), atol=1e-9)


@pytest.mark.parametrize("s", [1, 0])
def test_the_force_law_is_the_geometric_controllers(s):
    xs, _, _ = _states(5, seed=8, s=float(s))
    x, r, rd, ss = _sym()
    f = ca.Function("F", [x, r, rd, ss], [commanded_force_expr(P, GeometricGains(), x, r, rd, ss)])
    c = GeometricPayloadController(P, REF)
    for k, t in enumerate((1.1, 2.2, 3.3, 4.4, 5.5)):
        tab = REF.table([t])
        got = np.asarray(f(xs[k], tab["r"][0], tab["r_dot"][0], float(s))).ravel()
        c(t, xs[k], s)
        if s == 1:
            want = c._taut_force(xs[k], REF.at(t))[0]
        else:  # the slack loop's force, recovered from the controller's thrust direction and magnitude
            ref = REF.at(t)
            g = c.gains
            want = P.m_Q * (-g.w_quad**2 * (xs[k][X.xQ] - ref["x_Q"]) - 2 * g.z_quad * g.w_quad * (xs[k][X.vQ] - ref["v_Q"])
                            + ref["a_Q"] + P.g * np.array([0, 0, 1.0]))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["commanded", "commanded+coupled", "coupled"])
def test_vdot_is_the_time_derivative_of_v_along_the_model_and_the_reference(name):
    """(V(t + h) - V(t - h)) / 2h with the state moved along the model's x-dot(u) and the reference
    read at t +- h, against the variant's a + b . u - gamma demand."""
    variant = CLF_VARIANTS[name]
    gains = coupled_gains(P)[0]
    fn = variant_condition(variant, P, gains, 1.0, 0.0)
    x, u, s = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("s")
    xdot = ca.Function("xdot", [x, u, s], [dynamics_expr(P, x, u, s)])
    rng = np.random.default_rng(5)
    xs, _, _ = _states(4, seed=9, s=1.0)
    h = 1e-5
    for k, t in enumerate((1.4, 2.9, 4.3, 5.8)):
        uk = LIM.mixer @ rng.uniform(LIM.thrust_min, LIM.thrust_max, 4)
        tab = REF.table([t - h, t, t + h])
        jerk = reference_jerk(REF, [t - h, t, t + h])
        a, b, _, demand = (np.asarray(v).ravel() for v in fn(xs[k], tab["r"][1], tab["r_dot"][1], jerk[1], 1.0))
        vdot = float(a[0] + b @ uk - demand[0])
        dx = np.asarray(xdot(xs[k], uk, 1.0)).ravel()
        V = [float(fn(xs[k] + sgn * h * dx, tab["r"][i], tab["r_dot"][i], jerk[i], 1.0)[2])
             for sgn, i in ((-1, 0), (1, 2))]
        assert vdot == pytest.approx((V[1] - V[0]) / (2 * h), rel=1e-5, abs=1e-6)


def test_the_variant_margin_is_the_minimum_over_the_rotor_box():
    variant = CLF_VARIANTS["commanded+coupled"]
    gains = coupled_gains(P)[0]
    xs, rs, rds = _states(4, seed=11, s=1.0)
    rdd = np.random.default_rng(2).normal(size=rs.shape)
    m = variant_margin(variant, xs, rs, rds, rdd, 1.0, gains=gains, gamma=0.3, limits=LIM)
    fn = variant_condition(variant, P, gains, 0.3, 0.0)
    grid = np.linspace(LIM.thrust_min, LIM.thrust_max, 5)
    for k in range(len(xs)):
        a, b, _, _ = (np.asarray(v).ravel() for v in fn(xs[k], rs[k], rds[k], rdd[k], 1.0))
        brute = min(a[0] + b @ (LIM.mixer @ np.array(T)) for T in itertools.product(grid, repeat=4))
        assert m.margin[k] == pytest.approx(brute, rel=1e-9, abs=1e-9)


def test_the_tilt_of_a_projected_thrust_is_bounded_by_the_attitude_error():
    """The coupled decay's premise: with thrust f = F . R e3 along R e3, ``|F - f R e3| <= |F| |e_R|``
    (e_R against R_c, b3_c = F / |F|) for attitude errors below 90 degrees."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        Rc = exp_so3(rng.normal(size=3))
        axis = rng.normal(size=3)
        R = Rc @ exp_so3(axis / np.linalg.norm(axis) * rng.uniform(0, np.pi / 2 - 1e-6))
        F = rng.uniform(1, 20) * Rc[:, 2]
        f = F @ R[:, 2]
        assert np.linalg.norm(F - f * R[:, 2]) <= np.linalg.norm(F) * np.linalg.norm(attitude_error_np(R, Rc)) + 1e-12


def test_coupled_decay_matrix_is_block_diagonal_without_a_thrust_bound_and_loses_definiteness_with_one():
    g = CFG.gains
    W0 = coupled_decay_matrix(g, P, 1e-12)
    assert np.allclose(W0[0:2, 2:], 0) and np.allclose(W0[2:4, 4:], 0)
    assert np.linalg.eigvalsh(W0).min() > 0
    assert np.linalg.eigvalsh(coupled_decay_matrix(g, P, ClfVariant(decay="coupled").bound(P))).min() < 0
    gc, w = coupled_gains(P)
    assert np.linalg.eigvalsh(coupled_decay_matrix(gc, P, ClfVariant(decay="coupled").bound(P))).min() > 0
    assert w > 22.0
    with pytest.raises(ValueError, match="positive definite"):
        coupled_gains(P, thrust_bound=1e4)


def test_bad_variants_say_what_is_wrong():
    with pytest.raises(ValueError, match="attitude"):
        ClfVariant(attitude="level")
    with pytest.raises(ValueError, match="decay"):
        ClfVariant(decay="full")
    with pytest.raises(ValueError, match="thrust_bound"):
        ClfVariant(thrust_bound=-1.0)


def test_the_variant_rate_is_what_its_decay_certifies():
    """gamma z^T W_c z >= rate z^T Q z for every z (Q the blocks' upper bound matrices), and a W_c
    that is not positive definite certifies no rate."""
    from eshpc.control.clf_variants import variant_guaranteed_rate
    from eshpc.control.lyapunov import bound_matrices, guaranteed_rate

    assert variant_guaranteed_rate(CLF_VARIANTS["commanded"], CFG.gains, P, 0.3) == guaranteed_rate(CFG.gains, P, 0.3)
    assert np.isnan(variant_guaranteed_rate(CLF_VARIANTS["coupled"], CFG.gains, P))  # W_c indefinite here
    gains = coupled_gains(P)[0]
    v = CLF_VARIANTS["coupled"]
    rate = variant_guaranteed_rate(v, gains, P, 0.5)
    Wc = coupled_decay_matrix(gains, P, v.bound(P))
    m = bound_matrices(gains, P)
    Q = np.zeros((6, 6))
    for b, sl in (("Q1_upper", slice(0, 2)), ("Q2_upper", slice(2, 4)), ("L1_upper", slice(4, 6))):
        Q[sl, sl] = m[b]
    z = np.abs(np.random.default_rng(3).normal(size=(2000, 6)))
    lhs = 0.5 * np.einsum("ki,ij,kj->k", z, Wc, z)
    rhs = rate * np.einsum("ki,ij,kj->k", z, Q, z)
    assert rate > 0 and np.all(lhs >= rhs * (1 - 1e-12))
