"""The CasADi model against derivations that do not use it, and property-based checks
(hypothesis) of its invariants over random states and inputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eshpc
from eshpc import NX, SystemParams, U, X, cable_tension, control_affine, hybrid_dynamics, make_state
from eshpc.verify.lagrangian import constrained_accelerations, rotation_matrix
from eshpc.model.dynamics import plant_dynamics

from tests.helpers import random_unit

E3 = np.array([0.0, 0.0, 1.0])


def random_state(params, rng, taut=True):
    q = random_unit(rng, 4)
    xi = random_unit(rng)
    x_Q = rng.normal(size=3)
    dist = params.l if taut else rng.uniform(0.1, 0.9) * params.l
    v_Q = rng.normal(size=3)
    w_perp = rng.normal(size=3)
    w_perp -= (w_perp @ xi) * xi  # taut: relative velocity tangent to the sphere
    v_L = v_Q + (w_perp if taut else rng.normal(size=3))
    return make_state(params, x_Q=x_Q, v_Q=v_Q, x_L=x_Q + dist * xi, v_L=v_L, q=q,
                      omega=rng.normal(size=3) * 2)


def random_input(params, rng):
    return np.concatenate([[rng.uniform(0.0, 2.5) * params.total_mass * params.g], rng.normal(size=3) * 0.05])


@pytest.fixture(params=["default", "odd"])
def any_params(request):
    if request.param == "default":
        return SystemParams()
    J = np.array([[0.003, 0.0004, -0.0002], [0.0004, 0.0025, 0.0001], [-0.0002, 0.0001, 0.005]])
    return SystemParams(m_Q=1.3, m_L=0.4, l=0.8, J=J, g=9.7)


def test_taut_translation_matches_constrained_lagrangian(any_params, rng):
    p = any_params
    f = hybrid_dynamics(p)
    fc_fn = cable_tension(p)
    for _ in range(200):
        x = random_state(p, rng, taut=True)
        u = random_input(p, rng)
        thrust = u[U.f] * rotation_matrix(x[X.q]) @ E3
        aL, aQ, T = constrained_accelerations(p, x[X.xL], x[X.vL], x[X.xQ], x[X.vQ], thrust)
        xdot = np.asarray(f(x, u, 1)).ravel()
        np.testing.assert_allclose(xdot[X.vL], aL, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(xdot[X.vQ], aQ, rtol=1e-10, atol=1e-10)
        assert float(fc_fn(x, u)) == pytest.approx(T, rel=1e-10, abs=1e-10)


def test_disturbed_taut_translation_matches_constrained_lagrangian(any_params, rng):
    p = any_params
    f = plant_dynamics(p)
    for _ in range(100):
        x = random_state(p, rng)
        u = random_input(p, rng)
        F_L, F_Q, M = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 0.01
        thrust = u[U.f] * rotation_matrix(x[X.q]) @ E3
        aL, aQ, _ = constrained_accelerations(p, x[X.xL], x[X.vL], x[X.xQ], x[X.vQ], thrust, F_L, F_Q)
        xdot = np.asarray(f(x, u, 1, np.concatenate([F_L, F_Q, M]))).ravel()
        np.testing.assert_allclose(xdot[X.vL], aL, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(xdot[X.vQ], aQ, rtol=1e-10, atol=1e-10)
        omega = x[X.omega]
        wdot = np.linalg.solve(p.J, u[U.tau] + M - np.cross(omega, p.J @ omega))
        np.testing.assert_allclose(xdot[X.omega], wdot, rtol=1e-10, atol=1e-10)


def test_slack_mode_is_free_flight(any_params, rng):
    p = any_params
    f = hybrid_dynamics(p)
    for _ in range(100):
        x = random_state(p, rng, taut=False)
        u = random_input(p, rng)
        xdot = np.asarray(f(x, u, 0)).ravel()
        np.testing.assert_allclose(xdot[X.vL], -p.g * E3, atol=1e-12)
        aQ = u[U.f] / p.m_Q * rotation_matrix(x[X.q]) @ E3 - p.g * E3
        np.testing.assert_allclose(xdot[X.vQ], aQ, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(xdot[X.xL], x[X.vL])
        np.testing.assert_allclose(xdot[X.xQ], x[X.vQ])


def test_quaternion_kinematics_matches_rotation_matrix_kinematics(any_params, rng):
    """d/dt R(q) = R hat(omega), with R from Rodrigues' formula (not the model's)."""
    p = any_params
    f = hybrid_dynamics(p)
    h = 1e-6
    for _ in range(100):
        x = random_state(p, rng)
        u = random_input(p, rng)
        qdot = np.asarray(f(x, u, 1)).ravel()[X.q]
        dR = (rotation_matrix(x[X.q] + h * qdot) - rotation_matrix(x[X.q] - h * qdot)) / (2 * h)
        w = x[X.omega]
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        np.testing.assert_allclose(dR, rotation_matrix(x[X.q]) @ W, atol=1e-7)
        assert abs(qdot @ x[X.q]) < 1e-12  # norm-preserving


def camera_position_numpy(p, x):
    R = rotation_matrix(x[X.q])
    R_QC = rotation_matrix(p.camera_quaternion)
    return R_QC.T @ (R.T @ (x[X.xL] - x[X.xQ]) - p.camera_position)


def test_camera_extrinsics_look_down(params):
    x = make_state(params)
    np.testing.assert_allclose(x[X.xLC], [0, 0, params.l - 0.075], atol=1e-12)
    R_QC = rotation_matrix(params.camera_quaternion)
    np.testing.assert_allclose(R_QC[:, 0], [0, -1, 0], atol=1e-12)  # camera x = -body y
    np.testing.assert_allclose(R_QC[:, 1], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R_QC[:, 2], [0, 0, -1], atol=1e-12)


def test_camera_velocity_matches_finite_differences(any_params, rng):
    p = any_params
    f = hybrid_dynamics(p)
    h = 1e-6
    for _ in range(100):
        x = random_state(p, rng, taut=bool(rng.integers(2)))
        np.testing.assert_allclose(x[X.xLC], camera_position_numpy(p, x), atol=1e-12)
        u = random_input(p, rng)
        s = int(rng.integers(2))
        xdot = np.asarray(f(x, u, s)).ravel()
        fd = (camera_position_numpy(p, x + h * xdot) - camera_position_numpy(p, x - h * xdot)) / (2 * h)
        np.testing.assert_allclose(xdot[X.xLC], fd, rtol=1e-6, atol=1e-7)


def test_control_affine_split(any_params, rng):
    p = any_params
    f_fn, g_fn = control_affine(p)
    dyn = hybrid_dynamics(p)
    for _ in range(50):
        x = random_state(p, rng, taut=bool(rng.integers(2)))
        u = random_input(p, rng)
        for s in (0, 1):
            lhs = np.asarray(f_fn(x, s)).ravel() + np.asarray(g_fn(x, s)) @ u
            np.testing.assert_allclose(lhs, np.asarray(dyn(x, u, s)).ravel(), rtol=1e-11, atol=1e-11)
    assert g_fn.size_out(0) == (NX, 4)


def test_hover_is_an_equilibrium(params):
    x = make_state(params)
    u = np.array([params.total_mass * params.g, 0, 0, 0])
    np.testing.assert_allclose(np.asarray(hybrid_dynamics(params)(x, u, 1)).ravel(), 0.0, atol=1e-12)
    assert float(cable_tension(params)(x, u)) == pytest.approx(params.m_L * params.g)


# -- property-based checks (hypothesis), each derived independently of the model's code ------

P = eshpc.SystemParams()
F = eshpc.hybrid_dynamics(P)
CAM = eshpc.payload_in_camera(P)

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
quat = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: np.array(q) / np.linalg.norm(q))
inputs = st.tuples(st.floats(0.0, 25.0), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)).map(np.array)


def taut_state(xQ, vQ, q, w, xi_raw, vrel_raw):
    """A state on the taut constraint: |x_L - x_Q| = l and the relative velocity tangent."""
    xi = xi_raw / max(np.linalg.norm(xi_raw), 1e-9)
    vrel = vrel_raw - (vrel_raw @ xi) * xi
    x = np.zeros(NX)
    x[X.xQ], x[X.vQ], x[X.q], x[X.omega] = xQ, vQ, q, w
    x[X.xL] = xQ + P.l * xi
    x[X.vL] = vQ + vrel
    x[X.xLC] = np.asarray(CAM(x)).ravel()
    return x


@settings(max_examples=150, deadline=None)
@given(vec3, vec3, quat, vec3, vec3.filter(lambda v: np.linalg.norm(v) > 0.1), vec3, inputs, st.sampled_from([0, 1]))
def test_quaternion_rate_is_tangent_so_unit_norm_is_kept(xQ, vQ, q, w, xi, vrel, u, s):
    x = taut_state(xQ, vQ, q, w, xi, vrel)
    xdot = np.asarray(F(x, u, s)).ravel()
    assert abs(q @ xdot[X.q]) < 1e-12 * (1 + np.linalg.norm(w))  # d|q|^2/dt = 2 q . q_dot = 0


@settings(max_examples=150, deadline=None)
@given(vec3, vec3, quat, vec3, vec3.filter(lambda v: np.linalg.norm(v) > 0.1), vec3, inputs)
def test_taut_dynamics_keep_the_cable_length(xQ, vQ, q, w, xi, vrel, u):
    """On the constraint, d^2/dt^2 |x_L - x_Q|^2 / 2 = d . a_rel + |v_rel|^2 must vanish
    (the tension is exactly the force that keeps the cable at length l)."""
    x = taut_state(xQ, vQ, q, w, xi, vrel)
    xdot = np.asarray(F(x, u, 1)).ravel()
    d = x[X.xL] - x[X.xQ]
    v = x[X.vL] - x[X.vQ]
    a = xdot[X.vL] - xdot[X.vQ]
    assert abs(d @ a + v @ v) < 1e-9 * (1 + v @ v + np.linalg.norm(a))


@settings(max_examples=150, deadline=None)
@given(vec3, vec3, quat)
def test_camera_frame_position_matches_an_independent_composition(xQ, xL, q):
    """x_C = R_QC^T (R(q)^T (x_L - x_Q) - t_C) with the rotations built by Rodrigues."""
    x = np.zeros(NX)
    x[X.xQ], x[X.xL], x[X.q] = xQ, xL, q
    got = np.asarray(CAM(x)).ravel()
    R, R_QC = rotation_matrix(q), rotation_matrix(P.camera_quaternion)
    want = R_QC.T @ (R.T @ (xL - xQ) - np.asarray(P.camera_position))
    assert np.allclose(got, want, atol=1e-12 * (1 + np.linalg.norm(want)))


@settings(max_examples=100, deadline=None)
@given(vec3, vec3, quat, vec3, vec3.filter(lambda v: np.linalg.norm(v) > 0.1), vec3, inputs)
def test_slack_payload_falls_freely(xQ, vQ, q, w, xi, vrel, u):
    x = taut_state(xQ, vQ, q, w, xi, vrel)
    xdot = np.asarray(F(x, u, 0)).ravel()
    assert np.allclose(xdot[X.vL], [0.0, 0.0, -P.g], atol=1e-12)
    assert np.allclose(xdot[X.xL], x[X.vL], atol=1e-12)
