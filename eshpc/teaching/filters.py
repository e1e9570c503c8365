"""Filters written for reading, for chapter *State estimation and mode detection*.

* a 1-D constant-velocity Kalman filter with its NEES over Monte-Carlo runs, optionally fed
  late measurements (:func:`kalman_cv_runs`, :func:`cv_steady_state_covariance`), a toy small
  enough to have a closed form;
* the didactic filters (:func:`ekf_payload_predict`, :func:`ekf_payload_update`,
  :func:`merwe_sigma_points`, :func:`ukf_predict_strapdown`) write the payload EKF's and the
  quadrotor UKF's steps of :mod:`eshpc.estimation.ekf` and :mod:`eshpc.estimation.ukf` as plain equations, without the
  package's caching, vectorisation and failure handling. The book shows their source and
  asserts that they give the package's numbers on the same inputs (and so do the tests).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from eshpc.model.so3 import exp_so3, hat_np, log_so3, quat_to_rot_np
from eshpc.params import SystemParams

__all__ = ["kalman_cv_runs", "cv_steady_state_covariance", "cable_acceleration",
           "ekf_payload_predict", "project_to_sphere", "ekf_payload_measurement",
           "ekf_payload_detections", "ekf_payload_update", "merwe_sigma_points", "ukf_predict_strapdown"]

_E3 = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# A 1-D Kalman filter and its NEES
# --------------------------------------------------------------------------------------------

def _cv_model(dt: float, q: float):
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    return F, Q


def cv_steady_state_covariance(dt: float, q: float, r: float) -> np.ndarray:
    """The predicted covariance a constant-velocity Kalman filter (position measured with
    standard deviation ``r`` [m] every ``dt``, white acceleration of intensity ``q``) converges to: the
    solution of the discrete algebraic Riccati equation (scipy), for the tests."""
    F, Q = _cv_model(dt, q)
    H = np.array([[1.0, 0.0]])
    return scipy.linalg.solve_discrete_are(F.T, H.T, Q, np.array([[r**2]]))


def kalman_cv_runs(runs: int = 50, T: float = 10.0, dt: float = 0.1, q_true: float = 0.5, r: float = 0.25,
                   q_filter: float | None = None, delay_steps: int = 0, seed: int = 0) -> dict:
    """``runs`` Monte-Carlo runs of a 1-D target with white-noise acceleration (intensity
    ``q_true`` [m^2/s^3]), its position measured every ``dt`` with standard deviation ``r``
    [m], tracked by a constant-velocity Kalman filter that assumes ``q_filter`` (default the
    truth) and is handed each measurement ``delay_steps`` steps late as if it were current.

    Returns t (n,), truth (runs, n, 2), z (runs, n), x_hat (runs, n, 2), P (runs, n, 2, 2) and
    nees (runs, n): e^T P^-1 e of the true error, chi-square with 2 degrees of freedom for a
    consistent filter."""
    q_filter = q_true if q_filter is None else q_filter
    F, Q_true = _cv_model(dt, q_true)
    _, Q = _cv_model(dt, q_filter)
    H = np.array([1.0, 0.0])
    n = int(round(T / dt)) + 1
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(Q_true)
    truth = np.zeros((runs, n, 2))
    truth[:, 0] = rng.normal(size=(runs, 2)) * [1.0, 0.5]
    for k in range(1, n):
        truth[:, k] = truth[:, k - 1] @ F.T + rng.normal(size=(runs, 2)) @ L.T
    z = truth[:, :, 0] + r * rng.normal(size=(runs, n))
    x_hat, P = np.zeros((runs, n, 2)), np.zeros((runs, n, 2, 2))
    P0 = np.diag([1.0, 0.25])
    for j in range(runs):
        x, Pk = np.zeros(2), P0.copy()
        for k in range(n):
            if k > 0:  # predict
                x, Pk = F @ x, F @ Pk @ F.T + Q
            zk = z[j, max(k - delay_steps, 0)]  # the measurement that arrives now
            S = H @ Pk @ H + r**2  # update
            K = Pk @ H / S
            x = x + K * (zk - H @ x)
            Pk = Pk - np.outer(K, K) * S
            x_hat[j, k], P[j, k] = x, Pk
    e = truth - x_hat
    nees = np.einsum("rki,rkij,rkj->rk", e, np.linalg.inv(P), e)
    return {"t": np.arange(n) * dt, "truth": truth, "z": z, "x_hat": x_hat, "P": P, "nees": nees}


# --------------------------------------------------------------------------------------------
# The payload EKF, step by step (eshpc.estimation.ekf.PayloadEKF)
# --------------------------------------------------------------------------------------------

def cable_acceleration(x: np.ndarray, f: float, R: np.ndarray, s: int, params: SystemParams = SystemParams()):
    """xi'' of the EKF's process model: taut, the paper's cable equation
    ``xi x (xi x R e3) f / (m_Q l) - |xi'|^2 xi``; slack, the relative free flight ``-f R e3 / (m_Q l)``."""
    xi, xd = x[:3], x[3:]
    b3, k = R @ _E3, f / (params.m_Q * params.l)
    if s == 1:
        return k * np.cross(xi, np.cross(xi, b3)) - (xd @ xd) * xi
    return -k * b3


def ekf_payload_predict(x: np.ndarray, P: np.ndarray, f: float, R: np.ndarray, s: int, dt: float,
                        params: SystemParams = SystemParams(), q_accel: float = 14.0):
    """One EKF prediction of [xi, xi_dot] over dt with thrust f and attitude R in mode s."""
    xi, xd = x[:3], x[3:]
    b3, k = R @ _E3, f / (params.m_Q * params.l)
    a = cable_acceleration(x, f, R, s, params)
    if s == 1:  # taut: the Jacobian of the paper's cable equation
        A_xi = k * (np.outer(xi, b3) + (xi @ b3) * np.eye(3) - 2 * np.outer(b3, xi)) - (xd @ xd) * np.eye(3)
        A_xd = -2 * np.outer(xi, xd)
    else:  # slack: relative free flight, no dependence on the state
        A_xi, A_xd = np.zeros((3, 3)), np.zeros((3, 3))
    x_new = np.concatenate([xi + dt * xd + dt**2 / 2 * a, xd + dt * a])  # constant-acceleration step
    F = np.block([[np.eye(3) + dt**2 / 2 * A_xi, dt * np.eye(3) + dt**2 / 2 * A_xd],
                  [dt * A_xi, np.eye(3) + dt * A_xd]])
    G = np.vstack([dt**2 / 2 * np.eye(3), dt * np.eye(3)])  # white acceleration noise
    P_new = F @ P @ F.T + q_accel**2 * G @ G.T
    if s == 1:
        x_new = project_to_sphere(x_new)
    return x_new, P_new


def project_to_sphere(x: np.ndarray) -> np.ndarray:
    """[xi, xi_dot] with xi back on the unit sphere and xi_dot on its tangent plane (taut cable)."""
    xi = x[:3] / np.linalg.norm(x[:3])
    return np.concatenate([xi, x[3:] - (xi @ x[3:]) * xi])


def ekf_payload_measurement(x: np.ndarray, R: np.ndarray, omega: np.ndarray, l: float, lag: float = 0.0,
                            acc: np.ndarray | None = None):
    """The paper's measurement model y = [R^T l xi, l (R^T xi_dot - omega x R^T xi)] and its
    Jacobian; the rate part is taken ``lag`` seconds back (with the model's acceleration
    ``acc``), at the middle of the two detections it is differenced from."""
    xi, xd = x[:3], x[3:]
    if acc is not None and lag > 0:
        xi_m, xd_m = xi - lag * xd, xd - lag * acc
    else:
        xi_m, xd_m = xi, xd
    y = np.concatenate([R.T @ (l * xi), l * (R.T @ xd_m - np.cross(omega, R.T @ xi_m))])
    H = np.block([[l * R.T, np.zeros((3, 3))], [-l * hat_np(omega) @ R.T, l * R.T]])
    return y, H


def ekf_payload_detections(x_c0: np.ndarray, x_c1: np.ndarray, dt: float, R_c0: np.ndarray, R_c1: np.ndarray,
                            P_att: np.ndarray | None = None, params: SystemParams = SystemParams()):
    """The measurement z = [x_L^Q, v_L^Q] made of two camera detections ``dt`` apart (camera-frame
    positions with covariances ``R_c0``, ``R_c1``), and its covariance: x_L^Q = x_C^Q + R_QC x_L^C,
    v_L^Q by difference (correlated with the position, plus 2 cm/s for the difference's
    discretisation error), and the attitude's uncertainty ``P_att`` seen through x_L^Q."""
    R_QC = quat_to_rot_np(params.camera_quaternion)
    xq0, xq1 = params.camera_position + R_QC @ x_c0, params.camera_position + R_QC @ x_c1
    Rq0, Rq1 = R_QC @ R_c0 @ R_QC.T, R_QC @ R_c1 @ R_QC.T
    z = np.concatenate([xq1, (xq1 - xq0) / dt])
    R_z = np.block([[Rq1, Rq1 / dt], [Rq1 / dt, (Rq1 + Rq0) / dt**2 + 0.02**2 * np.eye(3)]])
    if P_att is not None:
        R_z[:3, :3] += hat_np(xq1) @ P_att @ hat_np(xq1).T
    return z, R_z


def ekf_payload_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, y: np.ndarray, H: np.ndarray,
                       R_z: np.ndarray):
    """The EKF update with innovation z - y, in Joseph form (as filterpy's); returns x, P and
    the normalised innovation squared."""
    S = H @ P @ H.T + R_z
    K = P @ H.T @ np.linalg.inv(S)
    innov = z - y
    I_KH = np.eye(len(x)) - K @ H
    return x + K @ innov, I_KH @ P @ I_KH.T + K @ R_z @ K.T, float(innov @ np.linalg.solve(S, innov))


# --------------------------------------------------------------------------------------------
# The quadrotor UKF's sigma-point step (eshpc.estimation.ukf.QuadrotorUKF)
# --------------------------------------------------------------------------------------------

def merwe_sigma_points(x: np.ndarray, P: np.ndarray, alpha: float = 0.1, beta: float = 2.0, kappa: float = 0.0):
    """Van der Merwe's scaled sigma points: 2n + 1 points x, x +- rows of chol((n + lambda) P),
    lambda = alpha^2 (n + kappa) - n, with their mean and covariance weights."""
    n = len(x)
    lam = alpha**2 * (n + kappa) - n
    U = scipy.linalg.cholesky((n + lam) * P)  # upper triangular: (n + lambda) P = U^T U
    sigmas = np.vstack([x, x + U, x - U])
    Wm = np.full(2 * n + 1, 1.0 / (2 * (n + lam)))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + 1 - alpha**2 + beta
    return sigmas, Wm, Wc


def ukf_predict_strapdown(x: np.ndarray, P: np.ndarray, Q: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                          dt: float, g: float = 9.81):
    """One UKF prediction of [p, v, phi, b_g, b_a] with the IMU: each sigma point is moved by
    the strapdown equations, the prediction is their weighted mean and covariance plus Q."""
    sigmas, Wm, Wc = merwe_sigma_points(x, P)
    moved = []
    for sp in sigmas:
        p, v, phi, b_g, b_a = sp[0:3], sp[3:6], sp[6:9], sp[9:12], sp[12:15]
        R = exp_so3(phi)
        a = R @ (accel - b_a) - g * _E3  # world-frame acceleration
        moved.append(np.concatenate([p + v * dt + a * dt**2 / 2, v + a * dt,
                                     log_so3(R @ exp_so3((gyro - b_g) * dt)), b_g, b_a]))
    moved = np.array(moved)
    x_pred = Wm @ moved
    d = moved - x_pred
    return x_pred, (Wc[:, None] * d).T @ d + Q

