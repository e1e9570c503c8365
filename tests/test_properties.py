"""Property-based checks (hypothesis) of the model's invariants over random states and
inputs: each property is derived independently of the code that implements the model."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import eshpc
from eshpc.verify.lagrangian import rotation_matrix
from eshpc.state import NX, X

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
