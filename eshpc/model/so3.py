"""Rotation helpers for CasADi expressions (and plain numbers).

Quaternions are Hamilton, w first, and rotate body vectors into the world:
v^W = R(q) v^Q (the paper's "quaternion-to-rotation operator").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["hat", "vee", "quat_to_rot", "attitude_errors", "quat_mul", "hamilton_plus", "quat_from_axis_angle",
           "rot_to_quat", "rot_to_quat_many", "quat_conj", "hat_np", "vee_np", "quat_to_rot_np", "attitude_error_np", "exp_so3",
           "exp_so3_minus_identity", "exp_so3_batch", "log_so3", "log_so3_batch", "matmul3_sx", "exp_so3_sx", "log_so3_sx"]


def hat(v: ca.SX | ca.MX | ca.DM | ArrayLike) -> ca.SX | ca.MX | ca.DM:
    """Skew-symmetric matrix with hat(a) b = a x b."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def vee(M: ca.SX | ca.MX | ca.DM | np.ndarray) -> ca.SX | ca.MX | ca.DM:
    """Inverse of :func:`hat` (the paper's ``[.]^vee``)."""
    return ca.vertcat(M[2, 1], M[0, 2], M[1, 0])


def quat_to_rot(q: ca.SX | ca.MX | ca.DM | ArrayLike) -> ca.SX | ca.MX | ca.DM:
    """R(q) for a quaternion (w, x, y, z); the quaternion is normalised first so that
    a slightly non-unit q (integration drift inside an MPC horizon) still maps to SO(3)."""
    q = q / ca.sqrt(ca.dot(q, q))
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def attitude_errors(R: ca.SX | ca.MX, Rd: ca.SX | ca.MX, omega: ca.SX | ca.MX, omega_d: ca.SX | ca.MX
                    ) -> tuple[ca.SX | ca.MX, ca.SX | ca.MX]:
    """The attitude and rate errors of Lee, Leok and McClamroch (2010), used by the ES-CLF
    (paper eq. lyapunov_rotational_quad) and by the baseline's cost:
    e_R = 1/2 (R_d^T R - R^T R_d)^vee,  e_omega = omega - R^T R_d omega_d."""
    e_R = 0.5 * vee(ca.mtimes(Rd.T, R) - ca.mtimes(R.T, Rd))
    e_w = omega - ca.mtimes(ca.mtimes(R.T, Rd), omega_d)
    return e_R, e_w


def hamilton_plus(q: ca.SX | ca.MX | ca.DM | ArrayLike) -> ca.SX | ca.MX | ca.DM:
    """Lambda^+(q): the 4x4 matrix with Lambda^+(q) p = q (x) p (Hamilton product)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(w, -x, -y, -z),
        ca.horzcat(x, w, -z, y),
        ca.horzcat(y, z, w, -x),
        ca.horzcat(z, -y, x, w),
    )


def quat_mul(p: ca.SX | ca.MX | ca.DM | ArrayLike, q: ca.SX | ca.MX | ca.DM | ArrayLike) -> ca.SX | ca.MX | ca.DM:
    """Hamilton product p (x) q."""
    return ca.mtimes(hamilton_plus(p), q)


def quat_conj(q: ca.SX | ca.MX | ca.DM | ArrayLike) -> ca.SX | ca.MX | ca.DM:
    """Conjugate (w, -x, -y, -z) of a quaternion: the inverse rotation for a unit q."""
    return ca.vertcat(q[0], -q[1], -q[2], -q[3])


def quat_from_axis_angle(axis: ArrayLike, angle: float) -> np.ndarray:
    """Unit quaternion (numpy) of a rotation by ``angle`` [rad] about ``axis``."""
    a = np.asarray(axis, dtype=float)
    n = np.linalg.norm(a)
    if n == 0.0:
        raise ValueError("rotation axis must be non-zero")
    a = a / n
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a numpy rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        S = np.sqrt(tr + 1.0) * 2
        q = [0.25 * S, (R[2, 1] - R[1, 2]) / S, (R[0, 2] - R[2, 0]) / S, (R[1, 0] - R[0, 1]) / S]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        S = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / S, 0.25 * S, (R[0, 1] + R[1, 0]) / S, (R[0, 2] + R[2, 0]) / S]
    elif R[1, 1] > R[2, 2]:
        S = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / S, (R[0, 1] + R[1, 0]) / S, 0.25 * S, (R[1, 2] + R[2, 1]) / S]
    else:
        S = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / S, (R[0, 2] + R[2, 0]) / S, (R[1, 2] + R[2, 1]) / S, 0.25 * S]
    q = np.array(q)
    q /= math.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])  # the order of rot_to_quat_many
    return q if q[0] >= 0 else -q


def rot_to_quat_many(R: np.ndarray) -> np.ndarray:
    """:func:`rot_to_quat` of many rotation matrices (K, 3, 3) -> (K, 4): the same branch of
    Shepperd's method for each and the same operations, vectorised."""
    R = np.asarray(R, dtype=float)
    K = R.shape[0]
    q = np.empty((K, 4))
    r = [[R[:, i, j] for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    b0 = tr > 0
    b1 = ~b0 & (r[0][0] > r[1][1]) & (r[0][0] > r[2][2])
    b2 = ~b0 & ~b1 & (r[1][1] > r[2][2])
    b3 = ~b0 & ~b1 & ~b2
    with np.errstate(invalid="ignore", divide="ignore"):  # each branch is kept only where it is chosen
        S = np.sqrt(tr + 1.0) * 2
        q[b0] = np.column_stack([0.25 * S, (r[2][1] - r[1][2]) / S, (r[0][2] - r[2][0]) / S, (r[1][0] - r[0][1]) / S])[b0]
        S = np.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2]) * 2
        q[b1] = np.column_stack([(r[2][1] - r[1][2]) / S, 0.25 * S, (r[0][1] + r[1][0]) / S, (r[0][2] + r[2][0]) / S])[b1]
        S = np.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2]) * 2
        q[b2] = np.column_stack([(r[0][2] - r[2][0]) / S, (r[0][1] + r[1][0]) / S, 0.25 * S, (r[1][2] + r[2][1]) / S])[b2]
        S = np.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1]) * 2
        q[b3] = np.column_stack([(r[1][0] - r[0][1]) / S, (r[0][2] + r[2][0]) / S, (r[1][2] + r[2][1]) / S, 0.25 * S])[b3]
    q /= np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2]) + q[:, 3] * q[:, 3])[:, None]
    q[q[:, 0] < 0] *= -1
    return q


# -- numpy versions (estimators, verification) --------------------------------------

def hat_np(v: ArrayLike) -> np.ndarray:
    """numpy skew-symmetric matrix with hat(a) b = a x b."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vee_np(M: np.ndarray) -> np.ndarray:
    """numpy inverse of :func:`hat_np`."""
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def quat_to_rot_np(q: ArrayLike) -> np.ndarray:
    """numpy R(q) of :func:`quat_to_rot` (same formula, q normalised first) for one quaternion
    (4,) -> (3, 3) or many (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # one quaternion: the same operations on Python floats, ~50x faster
        w, x, y, z = (float(c) for c in q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)
    return R


def attitude_error_np(R: np.ndarray, Rd: np.ndarray) -> np.ndarray:
    """numpy e_R = 1/2 (R_d^T R - R^T R_d)^vee of :func:`attitude_errors`."""
    return 0.5 * vee_np(Rd.T @ R - R.T @ Rd)


def exp_so3_minus_identity(w: np.ndarray) -> np.ndarray:
    """exp(hat(w)) - I, accurate for small ``|w|`` (1 - cos written as 2 sin^2(th/2))."""
    th = np.linalg.norm(w)
    if th < 1e-14:
        return hat_np(w)
    K = hat_np(w / th)
    return np.sin(th) * K + 2.0 * np.sin(0.5 * th) ** 2 * K @ K


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation exp(hat(w)) (Rodrigues)."""
    return np.eye(3) + exp_so3_minus_identity(w)


def exp_so3_batch(W: ArrayLike) -> np.ndarray:
    """Rotations exp(hat(w_i)) of the rows of ``W`` (n, 3) -> (n, 3, 3), as :func:`exp_so3`."""
    W = np.asarray(W, dtype=float)
    th = np.linalg.norm(W, axis=1)
    small = th < 1e-14
    k = W / np.where(small, 1.0, th)[:, None]
    K = np.zeros((len(W), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s = np.where(small, 0.0, np.sin(th))[:, None, None]
    c = np.where(small, 0.0, 2.0 * np.sin(0.5 * th) ** 2)[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


def log_so3_batch(R: ArrayLike) -> np.ndarray:
    """Rotation vectors of the rotations ``R`` (n, 3, 3) -> (n, 3), as :func:`log_so3`
    (the rare angles within 1e-6 of pi go through the scalar routine)."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    tiny = th < 1e-9
    scale = np.where(tiny, 0.5, th / (2 * np.sin(np.where(tiny, 1.0, th))))
    out = scale[:, None] * w
    for i in np.flatnonzero(th > np.pi - 1e-6):
        out[i] = log_so3(R[i])
    return out


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of :func:`exp_so3`), also near pi."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return w / 2
    if th > np.pi - 1e-6:  # near pi: axis from the symmetric part
        A = (R + np.eye(3)) / 2
        k = int(np.argmax(np.diag(A)))
        return A[:, k] / np.sqrt(max(A[k, k], 1e-12)) * th
    return th / (2 * np.sin(th)) * w


# -- CasADi scalar (SX) versions of the numpy maps, for compiled kernels ------------------------
#
# Written on nested lists of SX scalars rather than SX matrices so that each entry is the same
# sum, in the same order, as the numpy routine it mirrors: the estimator's compiled kernels are
# held to the numpy code to round-off (eshpc.estimation.ukf).

def matmul3_sx(A: list, B: list) -> list:
    """A B of 3 x 3 nested lists, the terms summed in order (as numpy's small matmul)."""
    return [[A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)] for i in range(3)]


def exp_so3_sx(w: list, tiny_hat: bool) -> list:
    """exp(hat(w)) (Rodrigues) as nested lists of SX: :func:`exp_so3_batch`
    (``tiny_hat=False``: identity below ``|w| = 1e-14``) or :func:`exp_so3`
    (``tiny_hat=True``: I + hat(w) there)."""
    th = ca.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    small = th < 1e-14
    d = ca.if_else(small, 1.0, th)
    k = [wi / d for wi in w]
    K = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]]
    KK = matmul3_sx(K, K)
    s, c = ca.sin(th), 2.0 * ca.sin(0.5 * th) ** 2
    if tiny_hat:
        Wh = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
        return [[(1.0 if i == j else 0.0) + ca.if_else(small, Wh[i][j], s * K[i][j] + c * KK[i][j])
                 for j in range(3)] for i in range(3)]
    s, c = ca.if_else(small, 0.0, s), ca.if_else(small, 0.0, c)
    return [[(1.0 if i == j else 0.0) + s * K[i][j] + c * KK[i][j] for j in range(3)] for i in range(3)]


def log_so3_sx(R: list) -> tuple[list, ca.SX]:
    """Rotation vector of R (nested lists of SX) as :func:`log_so3_batch` away from pi, and the
    angle, so that the caller can hand angles near pi to the scalar routine (:func:`log_so3`)."""
    c = ca.fmin(ca.fmax((R[0][0] + R[1][1] + R[2][2] - 1) / 2, -1.0), 1.0)
    th = ca.acos(c)
    w = [R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1]]
    tiny = th < 1e-9
    scale = ca.if_else(tiny, 0.5, th / (2 * ca.sin(ca.if_else(tiny, 1.0, th))))
    return [scale * wi for wi in w], th
