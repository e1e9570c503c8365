"""Rotations and quaternions against scipy.spatial.transform.Rotation (an independent
implementation; its quaternions are scalar-last, ours Hamilton with w first)."""

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eshpc.model.so3 import (attitude_error_np, attitude_errors, exp_so3, exp_so3_batch, exp_so3_minus_identity,
                             exp_so3_sx, hat, hat_np, log_so3, log_so3_batch, log_so3_sx, matmul3_sx, quat_conj,
                             quat_from_axis_angle, quat_mul, quat_to_rot, quat_to_rot_np, rot_to_quat,
                             rot_to_quat_many, vee, vee_np)

from tests.helpers import random_unit


def _scipy(q):
    """scipy's rotation of our (w, x, y, z) quaternion."""
    q = np.asarray(q, float)
    return Rotation.from_quat(np.r_[q[1:], q[0]])


def _wxyz(rot):
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z])


def _dm(expr):
    return np.array(ca.DM(expr))


def test_quat_to_rot_matches_scipy(rng):
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.2, 3.0)  # not unit: both normalise first
        want = _scipy(q).as_matrix()
        np.testing.assert_allclose(_dm(quat_to_rot(ca.DM(q))), want, atol=1e-14)
        np.testing.assert_allclose(quat_to_rot_np(q), want, atol=1e-14)


def test_quat_to_rot_batch_equals_the_scalar_version(rng):
    Q = rng.normal(size=(5, 7, 4))
    R = quat_to_rot_np(Q)
    assert R.shape == (5, 7, 3, 3)
    for i in range(5):
        for j in range(7):
            np.testing.assert_allclose(R[i, j], _scipy(Q[i, j]).as_matrix(), atol=1e-14)
            np.testing.assert_allclose(R[i, j], quat_to_rot_np(Q[i, j]), atol=0, rtol=0)


def test_quat_to_rot_is_symbolic_in_casadi():
    q = ca.SX.sym("q", 4)
    f = ca.Function("R", [q], [quat_to_rot(q)])
    q0 = np.array([0.9, -0.1, 0.3, 0.2])
    np.testing.assert_allclose(np.array(f(q0)), _scipy(q0).as_matrix(), atol=1e-14)


def test_hat_vee_are_the_cross_product_and_its_inverse(rng):
    for _ in range(50):
        a, b = rng.normal(size=3), rng.normal(size=3)
        for H in (_dm(hat(ca.DM(a))), hat_np(a)):
            np.testing.assert_allclose(H @ b, np.cross(a, b), atol=1e-14)
            np.testing.assert_allclose(H, -H.T, atol=0)
        np.testing.assert_allclose(_dm(vee(hat(ca.DM(a)))).ravel(), a, atol=0)
        np.testing.assert_allclose(vee_np(hat_np(a)), a, atol=0)


def test_quat_mul_composes_rotations_as_scipy(rng):
    for _ in range(100):
        p, q = random_unit(rng, 4), random_unit(rng, 4)
        pq = _dm(quat_mul(ca.DM(p), ca.DM(q))).ravel()
        want = _wxyz(_scipy(p) * _scipy(q))
        assert min(np.abs(pq - want).max(), np.abs(pq + want).max()) < 1e-14  # q and -q: one rotation
        np.testing.assert_allclose(quat_to_rot_np(pq), quat_to_rot_np(p) @ quat_to_rot_np(q), atol=1e-14)
        np.testing.assert_allclose(quat_to_rot_np(_dm(quat_conj(ca.DM(q))).ravel()), quat_to_rot_np(q).T,
                                   atol=1e-14)


def test_quat_from_axis_angle_matches_scipy_rotvec(rng):
    for _ in range(50):
        axis = rng.normal(size=3) * 4
        angle = rng.uniform(-2 * np.pi, 2 * np.pi)
        q = quat_from_axis_angle(axis, angle)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        want = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
        np.testing.assert_allclose(quat_to_rot_np(q), want, atol=1e-14)
    np.testing.assert_allclose(quat_from_axis_angle([0, 0, 2], np.pi / 2),
                               [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    with pytest.raises(ValueError, match="non-zero"):
        quat_from_axis_angle([0, 0, 0], 1.0)


@pytest.mark.parametrize("case", ["random", "near pi about x", "near pi about y", "near pi about z", "identity"])
def test_rot_to_quat_inverts_quat_to_rot(rng, case):
    """Every branch of Shepperd's method (the trace and each largest diagonal element):
    the quaternion is scipy's, with the sign that makes w >= 0; and rot_to_quat_many's."""
    mats, wants = [], []
    for _ in range(50):
        if case == "random":
            rot = Rotation.from_quat(random_unit(rng, 4))
        elif case == "identity":
            rot = Rotation.from_rotvec(rng.normal(size=3) * 1e-9)
        else:
            axis = np.eye(3)["xyz".index(case[-1])] + rng.normal(size=3) * 0.05
            rot = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0.95 * np.pi, np.pi))
        want = _wxyz(rot)
        want = want if want[0] >= 0 else -want
        q = rot_to_quat(rot.as_matrix())
        assert q[0] >= 0
        np.testing.assert_allclose(q, want, atol=1e-12)
        np.testing.assert_allclose(quat_to_rot_np(q), rot.as_matrix(), atol=1e-12)
        mats.append(rot.as_matrix())
        wants.append(want)
    # the batch version: the same branch and operations for each matrix, so the same bits
    many = rot_to_quat_many(np.array(mats))
    assert many.tobytes() == np.array([rot_to_quat(M) for M in mats]).tobytes()
    np.testing.assert_allclose(many, np.array(wants), atol=1e-12)


def test_exp_and_log_match_scipy_and_invert_each_other(rng):
    for _ in range(200):
        w = random_unit(rng) * rng.uniform(0.0, np.pi - 1e-3)
        R = exp_so3(w)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(log_so3(R), w, atol=1e-10)
        np.testing.assert_allclose(log_so3(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-10)
    for _ in range(50):  # near and at pi the rotation vector's sign is free: exp(log(R)) = R
        w = random_unit(rng) * rng.uniform(np.pi - 1e-7, np.pi)
        R = Rotation.from_rotvec(w).as_matrix()
        v = log_so3(R)
        assert np.linalg.norm(v) == pytest.approx(np.linalg.norm(w), abs=1e-6)
        np.testing.assert_allclose(exp_so3(v), R, atol=1e-6)


def test_exp_minus_identity_is_accurate_for_tiny_angles(rng):
    """exp(hat w) - I = hat w + hat(w)^2 / 2 + O(|w|^3): no cancellation at |w| ~ 1e-9."""
    for _ in range(20):
        w = random_unit(rng) * 1e-9
        K = hat_np(w)
        series = K + K @ K / 2 + K @ K @ K / 6
        np.testing.assert_allclose(exp_so3_minus_identity(w), series, rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(exp_so3(np.zeros(3)), np.eye(3), atol=0)


def test_batch_exp_and_log_equal_the_scalar_versions(rng):
    W = np.vstack([random_unit(rng) * rng.uniform(0, np.pi - 1e-3) for _ in range(100)]
                  + [np.zeros(3), [1e-16, 0, 0], random_unit(rng) * (np.pi - 1e-8), [np.pi, 0, 0]])
    Rb = exp_so3_batch(W)
    assert Rb.shape == (len(W), 3, 3)
    for w, R in zip(W, Rb):
        np.testing.assert_allclose(R, exp_so3(w), atol=1e-15)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    Lb = log_so3_batch(Rb)
    for R, v in zip(Rb, Lb):
        np.testing.assert_allclose(v, log_so3(R), atol=1e-12)


def test_attitude_error_of_a_rotation_about_an_axis(rng):
    """R = R_d exp(theta hat k): e_R = 1/2 (R_d^T R - R^T R_d)^vee = sin(theta) k (Lee 2010)."""
    Rs, Rds = ca.SX.sym("R", 3, 3), ca.SX.sym("Rd", 3, 3)
    w, wd = ca.SX.sym("w", 3), ca.SX.sym("wd", 3)
    f = ca.Function("e", [Rs, Rds, w, wd], list(attitude_errors(Rs, Rds, w, wd)))
    for _ in range(50):
        k = random_unit(rng)
        theta = rng.uniform(-np.pi, np.pi)
        Rd = Rotation.from_quat(random_unit(rng, 4)).as_matrix()
        R = Rd @ Rotation.from_rotvec(theta * k).as_matrix()
        np.testing.assert_allclose(attitude_error_np(R, Rd), np.sin(theta) * k, atol=1e-14)
        om, om_d = rng.normal(size=3), rng.normal(size=3)
        e_R, e_w = f(R, Rd, om, om_d)
        np.testing.assert_allclose(np.array(e_R).ravel(), np.sin(theta) * k, atol=1e-14)
        np.testing.assert_allclose(np.array(e_w).ravel(), om - R.T @ Rd @ om_d, atol=1e-14)


def test_single_quaternion_rotation_is_bitwise_the_batch_one(rng):
    """so3.quat_to_rot_np's fast path for one quaternion (Python floats) gives the same bits as its
    batch path (numpy arrays), so the estimator's speed-up changes no number."""
    for _ in range(2000):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        assert np.array_equal(quat_to_rot_np(q), quat_to_rot_np(q[None])[0])


def test_sx_exp_and_log_are_the_numpy_maps(rng):
    """exp_so3_sx and log_so3_sx (the estimator's compiled kernels are built from them) against
    exp_so3_batch, exp_so3 and log_so3_batch, tiny angles included."""
    w = ca.SX.sym("w", 3)
    exp_fns = {tiny: ca.Function("e", [w], [ca.vertcat(*[ca.horzcat(*row) for row in exp_so3_sx([w[0], w[1], w[2]], tiny)])])
               for tiny in (False, True)}
    R = ca.SX.sym("R", 3, 3)
    phi, th = log_so3_sx([[R[i, j] for j in range(3)] for i in range(3)])
    log_fn = ca.Function("l", [R], [ca.vertcat(*phi), th])
    W = np.vstack([random_unit(rng) * s for s in (0.0, 1e-16, 1e-12, 1e-6, 0.1, 1.0, 3.0) for _ in range(20)])
    for wi in W:
        np.testing.assert_allclose(np.array(exp_fns[False](wi)), exp_so3_batch(wi[None])[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.array(exp_fns[True](wi)), exp_so3(wi), rtol=0, atol=1e-15)
        Ri = exp_so3(wi)
        v, angle = log_fn(Ri)
        np.testing.assert_allclose(np.array(v).ravel(), log_so3_batch(Ri[None])[0], rtol=0, atol=1e-12)
        assert abs(float(angle) - np.linalg.norm(wi)) < 1e-7
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    np.testing.assert_allclose(np.array(matmul3_sx(A.tolist(), B.tolist())), A @ B, rtol=1e-15, atol=1e-15)
