"""State estimation and mode detection (paper Section V).

* :class:`PayloadEKF` - filterpy's extended Kalman filter on [xi, xi_dot] with inputs
  (f, q, omega): the process model is the paper's cable equation (taut) and, when the
  detector says slack, the relative free flight l xi'' = -f R e3 / m_Q; the measurement
  model is the paper's [x_L^Q, v_L^Q] = [R^T l xi, l (R^T xi_dot - omega x R^T xi)], with
  v_L^Q from differences of successive detections. In taut mode xi is projected back on
  the unit sphere after every update. Between detections the filter only predicts, so its
  covariance grows honestly through camera gaps.
* :class:`QuadrotorUKF` - filterpy's unscented Kalman filter on [p, v, phi, b_g, b_a]
  (phi the attitude as a rotation vector, gyro and accelerometer biases), predicted with
  the IMU and corrected by VIO.
* :class:`ModeDetector` - s = 0 if ``|x_L - x_Q| < l - eps`` (eps = 0.05 m, eq.
  slack_taut_condition_2) on the estimated positions, after a first-order low-pass filter,
  with hysteresis so that it does not chatter at the threshold.
* :class:`StateEstimator` - the chain, producing the 22-state estimate and the mode the
  controllers fly on; ``ideal=True`` passes the truth through (to isolate control from
  estimation).
"""

from __future__ import annotations

import math
import warnings
from time import perf_counter as _clock
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf as _dpotrf

from eshpc.model.codegen import compiled_once
from eshpc.model.fastcall import NumpyFunction
from eshpc.model.so3 import quat_to_rot, quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.estimation.sensors import CameraSample, Sensors
from eshpc.model.so3 import exp_so3 as expm_so3
from eshpc.model.so3 import exp_so3_batch, exp_so3_sx, log_so3_batch, log_so3_sx, matmul3_sx
from eshpc.model.so3 import hat_np as _hat
from eshpc.model.so3 import log_so3 as _log_so3
from eshpc.state import NX, X

if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from numpy.typing import ArrayLike

    from eshpc.estimation.sensors import SensorConfig, VioSample

__all__ = ["PayloadEKF", "QuadrotorUKF", "ModeDetector", "StateEstimator"]

_E3 = np.array([0.0, 0.0, 1.0])
_NEAR_PI = math.pi - 1e-6  # log_so3_batch hands rotations this close to pi to the scalar routine


# -- compiled kernels of the hot paths ----------------------------------------------------------
#
# At 150 Hz the filters' arithmetic is tiny; what cost a flight was numpy's per-call overhead on
# 3-vectors and 3 x 3 matrices. The kernels below are the same formulas as the numpy methods they
# replace (those stay, as the reference the tests hold the kernels to), written once as CasADi
# expressions, compiled to C and cached (:func:`eshpc.model.codegen.compiled`), and called through
# NumpyFunction. They agree with the numpy code to floating-point round-off (summation order).

def _kernel(key: tuple, build: Callable[[], ca.Function]) -> NumpyFunction:
    """A NumpyFunction (own buffers, so filters never share memory) of the compiled Function that
    ``build()`` makes; built and compiled once per process and ``key``
    (:func:`eshpc.model.codegen.compiled_once`)."""
    return NumpyFunction(compiled_once(("estimator",) + tuple(key), build)[0])


def _ukf_predict_function(g: float, Wm: np.ndarray, Wc: np.ndarray, n: int = 15) -> ca.Function:
    """``(U, x, imu, dt, Q) -> (sigmas_f, x, P, max_dphi2, max_angle)``: the quadrotor
    UKF's prediction in one call. The sigma points x, x + U[i], x - U[i] of the upper Cholesky
    factor ``U`` of (lambda + n) P (filterpy's MerweScaledSigmaPoints), each propagated by
    :meth:`QuadrotorUKF._fx_batch` (IMU strapdown with ``imu`` = [gyro, accel]), and their
    unscented transform with the weights ``Wm``, ``Wc`` (constants of the filter): the weighted
    mean and the weighted covariance (built exactly symmetric, as filterpy's sum of outer
    products) plus ``Q``. ``max_dphi2`` is the largest squared
    rotation-vector residual and ``max_angle`` the largest rotation angle that the log map met:
    beyond 0.01 the residual needs the SO(3) form, near pi the log needs the scalar routine, and
    the caller redoes the step with the numpy methods."""
    S = ca.SX.sym("sigma", n)
    imu = ca.SX.sym("imu", 6)
    dt = ca.SX.sym("dt")
    R = exp_so3_sx([S[6], S[7], S[8]], tiny_hat=False)
    w = [imu[i] - S[9 + i] for i in range(3)]
    f = [imu[3 + i] - S[12 + i] for i in range(3)]
    a = [R[i][0] * f[0] + R[i][1] * f[1] + R[i][2] * f[2] - (g if i == 2 else 0.0) for i in range(3)]
    p = [S[i] + S[3 + i] * dt + 0.5 * a[i] * dt * dt for i in range(3)]
    v = [S[3 + i] + a[i] * dt for i in range(3)]
    phi, th = log_so3_sx(matmul3_sx(R, exp_so3_sx([wi * dt for wi in w], tiny_hat=False)))
    fx = ca.Function("ukf_fx", [S, imu, dt], [ca.vertcat(*p, *v, *phi, S[9:n]), th])
    m = 2 * n + 1
    U = ca.MX.sym("U", n, n)
    x = ca.MX.sym("x", n)
    imu_m = ca.MX.sym("imu", 6)
    dt_m = ca.MX.sym("dt")
    Wm, Wc = ca.DM(Wm), ca.DM(Wc)
    Q = ca.MX.sym("Q", n, n)
    X1 = ca.repmat(x, 1, n)
    sig = ca.horzcat(x, X1 - (-U.T), X1 - U.T)  # filterpy's x - (-U), x - U
    out, angles = fx.map(m)(sig, imu_m, dt_m)
    xm = ca.mtimes(out, Wm)
    Y = out - ca.repmat(xm, 1, m)
    Pf = ca.mtimes(Y * ca.repmat(Wc.T, n, 1), Y.T)
    P = ca.densify(ca.triu(Pf) + ca.triu(Pf, False).T) + Q
    dphi = Y[6:9, :]
    return ca.Function("ukf_predict", [U, x, imu_m, dt_m, Q],
                       [out, xm, P, ca.mmax(ca.sum1(dphi * dphi)), ca.mmax(angles)],
                       ["U", "x", "imu", "dt", "Q"], ["sigmas_f", "x_pred", "P_pred", "max_dphi2", "max_angle"])


def _ukf_update_function(Wm: np.ndarray, Wc: np.ndarray, n: int = 15, nz: int = 9) -> ca.Function:
    """``(U, x, R) -> (sigmas, zp, S, Pxz, max_dphi2)``: the unscented transform (weights ``Wm``,
    ``Wc``) of the quadrotor UKF's VIO update (filterpy's UnscentedKalmanFilter.update with hx(x) = x[0:9]): the sigma
    points of the upper Cholesky factor ``U`` of (lambda + n) P around ``x``, the predicted
    measurement zp, its covariance S (+ ``R``) and the cross covariance Pxz. ``max_dphi2`` is the
    largest squared rotation-vector residual (of states and measurements): beyond 0.01 the caller
    uses the numpy residuals (the SO(3) form)."""
    m = 2 * n + 1
    U = ca.MX.sym("U", n, n)  # matrix operations (MX): compact C, compiled in a second
    x = ca.MX.sym("x", n)
    R = ca.MX.sym("R", nz, nz)
    Wm, Wc = ca.DM(Wm), ca.DM(Wc)
    X1 = ca.repmat(x, 1, n)
    sig = ca.horzcat(x, X1 - (-U.T), X1 - U.T)
    H = sig[0:nz, :]
    zp = ca.mtimes(H, Wm)
    dz = H - ca.repmat(zp, 1, m)
    dx = sig - ca.repmat(x, 1, m)
    dzw = dz * ca.repmat(Wc.T, nz, 1)
    Sf = ca.mtimes(dzw, dz.T)
    S = ca.densify(ca.triu(Sf) + ca.triu(Sf, False).T) + R
    Pxz = ca.mtimes(dx * ca.repmat(Wc.T, n, 1), dz.T)
    d2 = ca.fmax(ca.mmax(ca.sum1(dx[6:9, :] * dx[6:9, :])), ca.mmax(ca.sum1(dz[6:9, :] * dz[6:9, :])))
    return ca.Function("ukf_update", [U, x, R], [sig, zp, S, Pxz, d2], ["U", "x", "R"],
                       ["sigmas", "zp", "S", "Pxz", "max_dphi2"])


def _attitude_function() -> ca.Function:
    """``phi -> (q, R)``: the attitude quaternion of the rotation vector ``phi`` as
    ``rot_to_quat(exp_so3(phi))`` (Shepperd's method, its four branches selected as there; unit
    norm, w >= 0) and R(q) as ``quat_to_rot_np(q)`` (column-major)."""
    phi = ca.SX.sym("phi", 3)
    R = exp_so3_sx([phi[0], phi[1], phi[2]], tiny_hat=True)
    tr = R[0][0] + R[1][1] + R[2][2]
    S1 = ca.sqrt(tr + 1.0) * 2
    q1 = [0.25 * S1, (R[2][1] - R[1][2]) / S1, (R[0][2] - R[2][0]) / S1, (R[1][0] - R[0][1]) / S1]
    S2 = ca.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2]) * 2
    q2 = [(R[2][1] - R[1][2]) / S2, 0.25 * S2, (R[0][1] + R[1][0]) / S2, (R[0][2] + R[2][0]) / S2]
    S3 = ca.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2]) * 2
    q3 = [(R[0][2] - R[2][0]) / S3, (R[0][1] + R[1][0]) / S3, 0.25 * S3, (R[1][2] + R[2][1]) / S3]
    S4 = ca.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1]) * 2
    q4 = [(R[1][0] - R[0][1]) / S4, (R[0][2] + R[2][0]) / S4, (R[1][2] + R[2][1]) / S4, 0.25 * S4]
    b1 = tr > 0
    b2 = ca.logic_and(R[0][0] > R[1][1], R[0][0] > R[2][2])
    b3 = R[1][1] > R[2][2]
    q = ca.if_else(b1, ca.vertcat(*q1), ca.if_else(b2, ca.vertcat(*q2), ca.if_else(b3, ca.vertcat(*q3), ca.vertcat(*q4))))
    q = q / ca.sqrt(ca.dot(q, q))
    q = ca.if_else(q[0] >= 0, q, -q)
    return ca.Function("attitude", [phi], [q, ca.reshape(quat_to_rot(q), 9, 1)], ["phi"], ["q", "R"])


def _estimate_function(params: SystemParams) -> ca.Function:
    """``(x_ukf, x_ekf, q, R, gyro) -> (x_hat, d2)``: the 22-state estimate from the quadrotor UKF's
    state [p, v, phi, b_g, b_a], the payload EKF's [xi, xi_dot], the attitude q with R = R(q)
    (column-major) and the averaged gyro: x_L = p + l xi, v_L = v + l xi_dot, omega = gyro - b_g,
    x_L^C = R_QC^T (R^T (x_L - p) - camera_position); ``d2`` = |l xi|^2 (the detector's distance
    between detections)."""
    xu, xe = ca.SX.sym("x_ukf", 15), ca.SX.sym("x_ekf", 6)
    q, gyro = ca.SX.sym("q", 4), ca.SX.sym("gyro", 3)
    R = ca.SX.sym("R", 3, 3)
    l = params.l
    pQ, vQ = xu[0:3], xu[3:6]
    xi, xd = xe[0:3], xe[3:6]
    xL = pQ + l * xi
    R_QC = ca.DM(quat_to_rot_np(params.camera_quaternion))
    xLC = ca.mtimes(R_QC.T, ca.mtimes(R.T, xL - pQ) - ca.DM(np.asarray(params.camera_position, float)))
    lxi = l * xi
    x_hat = ca.SX.zeros(NX)
    x_hat[X.xL.start:X.xL.stop] = xL
    x_hat[X.vL.start:X.vL.stop] = vQ + l * xd
    x_hat[X.xQ.start:X.xQ.stop] = pQ
    x_hat[X.vQ.start:X.vQ.stop] = vQ
    x_hat[X.q.start:X.q.stop] = q
    x_hat[X.omega.start:X.omega.stop] = gyro - xu[9:12]
    x_hat[X.xLC.start:X.xLC.stop] = xLC
    return ca.Function("estimate", [xu, xe, q, R, gyro], [x_hat, ca.dot(lxi, lxi)],
                       ["x_ukf", "x_ekf", "q", "R", "gyro"], ["x_hat", "d2"])


def _ekf_predict_function(m_Q: float, l: float) -> ca.Function:
    """``(x, P, f, R, dt, s, GQ) -> (x_step, x_proj, P_new, check)``: one prediction of the payload
    EKF, :meth:`PayloadEKF._step` and F P F^T + GQ with F :meth:`PayloadEKF._jacobian` in mode
    ``s`` (1 taut: the cable equation; else free flight), thrust ``f`` and attitude ``R``
    (column-major 3 x 3). ``x_proj`` is ``x_step`` after :meth:`PayloadEKF._project` (xi back on
    the unit sphere), ``check`` the sum of every entry of x_step and P_new: finite exactly when they
    all are, unless the sum overflows."""
    x = ca.SX.sym("x", 6)
    P = ca.SX.sym("P", 6, 6)
    f, dt, s = ca.SX.sym("f"), ca.SX.sym("dt"), ca.SX.sym("s")
    R = ca.SX.sym("R", 3, 3)
    GQ = ca.SX.sym("GQ", 6, 6)
    xi, xd = x[0:3], x[3:6]
    b = R[:, 2]  # R e3
    taut = s == 1
    k = f / (m_Q * l)
    xb, xx, dd = ca.dot(xi, b), ca.dot(xi, xi), ca.dot(xd, xd)
    acc = ca.if_else(taut, (xi * xb - b * xx) * f / (m_Q * l) - dd * xi, -f * b / (m_Q * l))
    I3 = ca.SX.eye(3)
    A_xi = ca.if_else(taut, k * (ca.mtimes(xi, b.T) + xb * I3 - 2 * ca.mtimes(b, xi.T)) - dd * I3, ca.SX.zeros(3, 3))
    A_xd = ca.if_else(taut, -2 * ca.mtimes(xi, xd.T), ca.SX.zeros(3, 3))
    h2 = 0.5 * dt * dt
    F = ca.vertcat(ca.horzcat(I3 + h2 * A_xi, dt * I3 + h2 * A_xd), ca.horzcat(dt * A_xi, I3 + dt * A_xd))
    x_step = ca.vertcat(xi + dt * xd + 0.5 * dt * dt * acc, xd + dt * acc)
    P_new = ca.mtimes(ca.mtimes(F, P), F.T) + GQ
    nxi = x_step[0:3]
    nrm = ca.sqrt(ca.dot(nxi, nxi))
    u = nxi / ca.if_else(nrm > 0, nrm, 1.0)
    nxd = x_step[3:6]
    x_proj = ca.if_else(nrm > 0, ca.vertcat(u, nxd - ca.dot(u, nxd) * u), x_step)
    check = ca.sum1(x_step) + ca.sum1(ca.sum2(P_new))
    return ca.Function("ekf_predict", [x, P, f, R, dt, s, GQ], [x_step, x_proj, P_new, check],
                       ["x", "P", "f", "R", "dt", "s", "GQ"], ["x_step", "x_proj", "P_new", "check"])


class ModeDetector:
    """Hybrid mode from estimated positions (paper eq. slack_taut_condition_2)."""

    def __init__(self, l: float, eps: float = 0.05, tau: float = 0.02, hysteresis: float = 0.02):
        if not (0 < eps < l):
            raise ValueError(f"eps must lie in (0, l = {l}), got {eps!r}")
        if tau < 0 or hysteresis < 0 or hysteresis >= eps:
            raise ValueError(f"need tau >= 0 and 0 <= hysteresis < eps, got tau={tau!r}, hysteresis={hysteresis!r}")
        self.l, self.eps, self.tau, self.hysteresis = l, eps, tau, hysteresis
        self.reset()

    def reset(self, s: int = 1) -> None:
        """Start in mode ``s`` with an empty filter."""
        self.d = None
        self.s = int(s)

    def update(self, distance: float, dt: float) -> int:
        """The mode (1 taut, 0 slack) after filtering the new ``distance`` [m], ``dt`` [s] after the last."""
        a = 1.0 if self.tau == 0 or self.d is None else min(1.0, dt / self.tau)
        self.d = distance if self.d is None else self.d + a * (distance - self.d)
        if self.s == 1 and self.d < self.l - self.eps:
            self.s = 0
        elif self.s == 0 and self.d > self.l - self.eps + self.hysteresis:
            self.s = 1
        return self.s


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors: np.cross's arithmetic on Python floats, without its generic setup."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class PayloadEKF:
    """Cable direction and rate (paper Section V-B), with filterpy's EKF."""

    def __init__(self, params: SystemParams, q_accel: float = 14.0, p0: float = 1e-3, gate: float | None = None,
                 max_rejections: int = 3):
        """``gate``: reject a detection whose normalised innovation squared exceeds it (an
        outlier; chi-square with 6 degrees of freedom, so e.g. 50 is a p-value of 1e-8), but
        accept the next one after ``max_rejections`` rejections in a row, so that a real
        jump (a push) is re-acquired rather than ignored for good. None: no gate."""
        if gate is not None and not (isinstance(gate, (int, float)) and gate > 0):
            raise ValueError(f"gate must be a positive number or None, got {gate!r}")
        self.params = params
        self.q_accel = q_accel
        self.ekf = ExtendedKalmanFilter(dim_x=6, dim_z=6)
        self.p0 = p0
        self.gate = gate
        self.max_rejections = int(max_rejections)
        self.rejections = 0
        self._in_a_row = 0
        self.failed_updates = 0  # updates dropped or restarted (singular, ill-conditioned, non-finite)
        self.failed_predictions = 0  # predictions that ran away and were held
        self._restart = False  # the next detection restarts the filter
        self._GQ_key = None
        self._GQ = None
        self._R_QC = quat_to_rot_np(params.camera_quaternion)
        self._predict_kernel: NumpyFunction | None = None  # built at the first prediction

    def reset(self, xi: ArrayLike, xi_dot: ArrayLike) -> None:
        """Start from the cable direction ``xi`` and its rate ``xi_dot`` with the initial covariance."""
        self.ekf.x = np.concatenate([xi, xi_dot]).astype(float)
        self.ekf.P = np.eye(6) * self.p0
        self._last_meas = None
        self._last_f = None
        self.last_body_position = None
        self.rejections = 0
        self._in_a_row = 0

    @property
    def xi(self) -> np.ndarray:
        """Estimated cable direction xi (3,)."""
        return self.ekf.x[0:3]

    @property
    def xi_dot(self) -> np.ndarray:
        """Estimated cable direction rate xi_dot (3,) [1/s]."""
        return self.ekf.x[3:6]

    def _accel(self, x, f, R, s):
        xi, xd = x[0:3], x[3:6]
        p = self.params
        b3 = R @ _E3
        if s == 1:  # the paper's cable equation, with xi x (xi x b) = xi (xi . b) - b (|xi| = 1)
            return (xi * (xi @ b3) - b3 * (xi @ xi)) * f / (p.m_Q * p.l) - (xd @ xd) * xi
        return -f * b3 / (p.m_Q * p.l)  # slack: relative free flight (gravity cancels)

    def _jacobian(self, x, f, R, s, dt):
        """Analytic Jacobian of :meth:`_step` (checked against finite differences in the tests)."""
        I3 = np.eye(3)
        if s == 1:
            p = self.params
            xi, xd = x[0:3], x[3:6]
            b = R @ _E3
            k = f / (p.m_Q * p.l)
            A_xi = k * (np.outer(xi, b) + (xi @ b) * I3 - 2 * np.outer(b, xi)) - (xd @ xd) * I3
            A_xd = -2 * np.outer(xi, xd)
        else:
            A_xi = np.zeros((3, 3))
            A_xd = np.zeros((3, 3))
        h2 = 0.5 * dt * dt
        F = np.empty((6, 6))  # the blocks of [[I + h2 A_xi, dt I + h2 A_xd], [dt A_xi, I + dt A_xd]]
        F[0:3, 0:3] = I3 + h2 * A_xi
        F[0:3, 3:6] = dt * I3 + h2 * A_xd
        F[3:6, 0:3] = dt * A_xi
        F[3:6, 3:6] = I3 + dt * A_xd
        return F

    def _step(self, x, f, R, s, dt):
        a = self._accel(x, f, R, s)
        return np.concatenate([x[0:3] + dt * x[3:6] + 0.5 * dt * dt * a, x[3:6] + dt * a])

    def predict(self, f: float, q: ArrayLike, dt: float, s: int, R: np.ndarray | None = None) -> None:
        """Propagate over ``dt`` with thrust ``f`` and attitude ``q`` in mode ``s``: x by
        :meth:`_step`, P by F P F^T + G Q G^T with F = :meth:`_jacobian`, and in taut mode xi
        back on the unit sphere (:meth:`_project`), all in one compiled call
        (:func:`_ekf_predict_function`). ``R``: R(q) if the caller has it already (3 x 3, or its
        9 entries column-major)."""
        self._last_f = f
        if R is None:
            R = quat_to_rot_np(q)
        key = (dt, self.q_accel)
        if self._GQ_key != key:  # the process noise depends only on dt and q_accel: built once
            G = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
            self._GQ = G @ G.T * self.q_accel**2
            self._GQ_key = key
        if self._predict_kernel is None:
            p = self.params
            self._predict_kernel = _kernel(("ekf_predict", p.m_Q, p.l), lambda: _ekf_predict_function(p.m_Q, p.l))
        x_new, x_proj, P_new, check = self._predict_kernel(self.ekf.x, self.ekf.P, f, R, dt, s, self._GQ)
        P_new = P_new.reshape(6, 6, order="F")
        # a finite sum means every entry is finite; only an infinite one (or an overflow) needs the look
        if not math.isfinite(check[0]) and not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(P_new))):
            # the state ran away (a wild detection got in): keep the last finite estimate, and
            # let the next detection restart the filter (see update); counted, not raised
            self.failed_predictions += 1
            self._restart = True
            return
        self.ekf.x, self.ekf.P = (x_proj if s == 1 else x_new), P_new

    def _h(self, x, R, omega, lag=0.0, acc=None):
        l = self.params.l
        xi, xd = x[0:3], x[3:6]
        if acc is not None and lag > 0:
            # the differenced rate belongs to the middle of the two detections
            xi, xd = xi - lag * xd, xd - lag * acc
        return np.concatenate([R.T @ (l * x[0:3]), l * (R.T @ xd - _cross(omega, R.T @ xi))])

    def _H(self, x, R, omega):
        l = self.params.l
        H = np.zeros((6, 6))
        H[0:3, 0:3] = l * R.T
        H[3:6, 0:3] = -l * _hat(omega) @ R.T
        H[3:6, 3:6] = l * R.T
        return H

    def update(self, sample: CameraSample, R_pos: np.ndarray, q: ArrayLike, omega: np.ndarray, s: int,
               P_att: np.ndarray | None = None, R: np.ndarray | None = None) -> float | None:
        """Fuse one detection: body-frame payload position from the camera, and its rate by
        difference with the previous detection. Returns the normalised innovation squared, or
        None when there is no previous detection within 0.2 s to take the rate from (the first
        detection, or the first after a gap): that one is only stored, not fused. ``R``: R(q) if
        the caller has it already."""
        p = self.params
        if R is None:
            R = quat_to_rot_np(q)
        R_QC = self._R_QC
        xq = p.camera_position + R_QC @ sample.x_c
        Rq = R_QC @ R_pos @ R_QC.T
        if self._last_meas is None or sample.t - self._last_meas[0] > 0.2:
            self._last_meas = (sample.t, xq, Rq)
            self.last_body_position = xq
            return None
        t0, xq0, Rq0 = self._last_meas
        dt = sample.t - t0
        if not dt > 1e-6:  # a second detection at the same instant carries no rate
            return None
        vq = (xq - xq0) / dt
        z = np.concatenate([xq, vq])
        Rz = np.zeros((6, 6))
        Rz[0:3, 0:3] = Rq
        Rz[3:6, 3:6] = (Rq + Rq0) / dt**2 + np.eye(3) * 0.02**2  # plus the rate's discretisation error
        Rz[0:3, 3:6] = Rz[3:6, 0:3] = Rq / dt
        if P_att is not None:  # the world-frame state is seen through the estimated attitude
            B = _hat(xq)
            Rz[0:3, 0:3] += B @ P_att @ B.T
        acc = self._accel(self.ekf.x, self._last_f, R, s) if self._last_f is not None else None
        if self.gate is not None:
            H = self._H(self.ekf.x, R, omega)
            y = z - self._h(self.ekf.x, R, omega, dt / 2, acc)
            nis = float(y @ np.linalg.solve(H @ self.ekf.P @ H.T + Rz, y))
            if nis > self.gate and self._in_a_row < self.max_rejections:
                self._in_a_row += 1
                self.rejections += 1
                return nis  # the previous detection stays the reference for the next rate
            self._in_a_row = 0
        self._last_meas = (sample.t, xq, Rq)
        self.last_body_position = xq
        x_prev, P_prev = self.ekf.x.copy(), self.ekf.P.copy()
        restart = self._restart
        ok = False
        if not restart:
            try:
                with np.errstate(invalid="ignore", over="ignore", divide="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("error", scipy.linalg.LinAlgWarning)  # ill-conditioned S: a failure
                    self.ekf.update(z, lambda x: self._H(x, R, omega), lambda x: self._h(x, R, omega, dt / 2, acc),
                                    R=Rz)
                ok = bool(np.all(np.isfinite(self.ekf.x)) and np.all(np.isfinite(self.ekf.P)))
            except (np.linalg.LinAlgError, ValueError, scipy.linalg.LinAlgWarning):
                ok = False
        if not ok:
            self._restart = False
            # a wild (ungated, spurious) detection broke the update: drop it and keep the
            # prediction if that is still finite, else restart the filter from this detection
            # (cable direction and rate in the world frame); count it, the flight goes on
            self.failed_updates += 1
            if not restart and np.all(np.isfinite(x_prev)) and np.all(np.isfinite(P_prev)):
                self.ekf.x, self.ekf.P = x_prev, P_prev
            else:
                n = float(np.linalg.norm(xq))
                rej = self.rejections
                self.reset(R @ xq / n if n > 0 else -_E3, R @ vq / self.params.l)
                self.rejections = rej
                self._last_meas = (sample.t, xq, Rq)
            return math.nan
        if s == 1 and np.linalg.norm(xq) > p.l - 0.02:
            # keep xi on the unit sphere while the camera agrees the cable is at full length;
            # a detection well inside the sphere is left alone so the detector can see it
            self._project()
        y = self.ekf.y
        return float(y @ np.linalg.solve(self.ekf.S, y))

    def _project(self):
        xi = self.ekf.x[0:3]
        n = math.sqrt(xi.dot(xi))  # = np.linalg.norm(xi), the same operations
        if n > 0:
            xi = xi / n
            xd = self.ekf.x[3:6]
            self.ekf.x = np.concatenate([xi, xd - (xi @ xd) * xi])


class _BatchedUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the sigma points propagated in one vectorised call (the stock
    loop calls fx once per point, which dominated a flight's cost), and predict / update
    vectorised: the same floating-point operations as filterpy's (the weighted outer products
    are summed in the same order), so the same numbers, without its per-point Python loops.
    The sigma points of the predicted state are only drawn when an update needs them.

    ``fused_predict(U, x, dt, Q)`` and ``fused_update(U, x, R)`` (optional) do a whole unscented
    transform in one compiled call from the Cholesky factor U (see :func:`_ukf_predict_function`,
    :func:`_ukf_update_function`): the same formulas, equal to round-off (summation order). A
    step whose rotation-vector residuals need the SO(3) form, or whose log map meets an angle
    near pi, is redone with the vectorised numpy methods."""

    def __init__(self, fx_batch: Callable[[np.ndarray, float], np.ndarray],
                 residual_rows: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 fused_predict: Callable | None = None, fused_update: Callable | None = None, **kw: Any):
        super().__init__(fx=lambda x, dt: fx_batch(np.asarray(x, float)[None, :], dt)[0], **kw)
        self._fx_batch = fx_batch
        self._residual_rows = residual_rows
        self._fused_predict = fused_predict
        self._fused_update = fused_update
        self._sigmas_stale = False
        pts = self.points_fn
        self._lambda_n = (pts.alpha**2 * (pts.n + pts.kappa) - pts.n) + pts.n  # filterpy's (lambda_ + n), rounding included
        self.covariance_repairs = 0  # indefinite covariances replaced by the nearest positive definite one

    def _sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """filterpy's MerweScaledSigmaPoints.sigma_points (same LAPACK call, same arithmetic)."""
        return self._points_from(x, self._sqrt_factor(x, P))

    @staticmethod
    def _points_from(x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The sigma points x, x + U[i], x - U[i] (written as filterpy's x - (-U), x - U)."""
        n = x.shape[0]
        sigmas = np.empty((2 * n + 1, n))
        sigmas[0] = x
        sigmas[1:n + 1] = x - (-U)
        sigmas[n + 1:] = x - U
        return sigmas

    def _sqrt_factor(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """The upper Cholesky factor U of (lambda + n) P, with U^T U = (lambda + n) P."""
        U, info = _dpotrf(self._lambda_n * P, lower=0, clean=1, overwrite_a=0)
        if info != 0:
            # rounding after a large update (a hard push, a slack phase) left P indefinite: use
            # the nearest positive definite matrix (symmetric part, eigenvalues floored at a
            # tiny share of the largest), keep it as the filter's P, and count the repair
            # instead of ending the flight
            S = 0.5 * (P + P.T)
            w, V = np.linalg.eigh(S)
            if not np.all(np.isfinite(w)):
                raise FloatingPointError("the UKF covariance is not finite")
            w = np.maximum(w, max(float(w.max()), 1e-12) * 1e-12)
            P = (V * w) @ V.T
            P = 0.5 * (P + P.T)
            if x is self.x:
                self.P = P
            self.covariance_repairs += 1
            U, info = _dpotrf(self._lambda_n * P, lower=0, clean=1, overwrite_a=0)
            if info != 0:  # let scipy raise its usual error
                U = self.points_fn.sqrt(self._lambda_n * P)
        return U

    @staticmethod
    def _weighted_outer_sum(Wc: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """sum_k Wc[k] * outer(A[k], B[k]), accumulated in k order (as filterpy's loops)."""
        return np.add.reduce(Wc[:, None, None] * (A[:, :, None] * B[:, None, :]), axis=0)

    def _ut(self, sigmas: np.ndarray, noise_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.dot(self.Wm, sigmas)
        Y = self._residual_rows(sigmas, x)
        P = self._weighted_outer_sum(self.Wc, Y, Y)
        P += noise_cov
        return x, P

    def compute_process_sigmas(self, dt: float, fx: Callable | None = None, **fx_args: Any) -> None:
        self.sigmas_f = self._fx_batch(self._sigma_points(self.x, self.P), dt)

    def predict(self, dt: float | None = None, UT: Any = None, fx: Any = None, **fx_args: Any) -> None:
        if UT is not None or fx is not None or fx_args:
            self._sigmas_stale = False
            return super().predict(dt=dt, UT=UT, fx=fx, **fx_args)
        dt = self._dt if dt is None else dt
        if self._fused_predict is None:
            self.compute_process_sigmas(dt)
            self.x, self.P = self._ut(self.sigmas_f, self.Q)
        else:
            n = self._dim_x
            U = self._sqrt_factor(self.x, self.P)  # may repair self.P
            sf, x, P, dphi2, angle = self._fused_predict(U, self.x, dt, self.Q)
            if angle[0] > _NEAR_PI:  # the log map near pi: numpy's scalar routine for those points
                sf = self._fx_batch(self._points_from(self.x, U), dt)
                x, P = self._ut(sf, self.Q)
            else:
                sf = sf.reshape(2 * n + 1, n)  # column-major n x (2n + 1): one sigma point per row
                if dphi2[0] > 0.01:  # residuals across the rotation-vector wrap: the SO(3) form
                    x, P = self._ut(sf, self.Q)
                else:
                    P = P.reshape(n, n)  # symmetric: column- and row-major alike
            self.sigmas_f, self.x, self.P = sf, x, P
        self._sigmas_stale = True  # sigmas_f = sigma_points(x, P), drawn when needed
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update(self, z: Any, R: Any = None, UT: Any = None, hx: Any = None, **hx_args: Any) -> None:
        fused = None
        if self._sigmas_stale:
            stock = z is None or UT is not None or hx is not None or hx_args or R is not None
            if self._fused_update is not None and not stock:
                n, nz = self._dim_x, self._dim_z
                sig, zp, S, Pxz, dphi2 = self._fused_update(self._sqrt_factor(self.x, self.P), self.x, self.R)
                self.sigmas_f = sig.reshape(2 * n + 1, n)
                if dphi2[0] <= 0.01:  # else the residuals need the SO(3) form: numpy below
                    fused = zp, S.reshape(nz, nz), Pxz.reshape(n, nz, order="F")
            else:
                self.sigmas_f = self._sigma_points(self.x, self.P)
            self._sigmas_stale = False
        if z is None or UT is not None or hx is not None or hx_args or R is not None:
            return super().update(z, R=R, UT=UT, hx=hx, **hx_args)
        R = self.R
        self.sigmas_h = self.sigmas_f[:, 0:self._dim_z].copy()  # hx(x) = x[0:9]
        if fused is not None:
            zp, self.S, Pxz = fused
            self.SI = self.inv(self.S)
        else:
            zp, self.S = self._ut(self.sigmas_h, R)
            self.SI = self.inv(self.S)
            dx = self._residual_rows(self.sigmas_f, self.x)
            dz = self._residual_rows(self.sigmas_h, zp)
            Pxz = self._weighted_outer_sum(self.Wc, dx, dz)
        self.K = np.dot(Pxz, self.SI)
        self.y = self.residual_z(z, zp)
        self.x = self.state_add(self.x, np.dot(self.K, self.y))
        self.P = self.P - np.dot(self.K, np.dot(self.S, self.K.T))
        self.z = np.array(z, copy=True)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self._log_likelihood = None
        self._likelihood = None
        self._mahalanobis = None


class QuadrotorUKF:
    """IMU-driven UKF on [p, v, phi, b_g, b_a] corrected by VIO [p, v, phi]."""

    def __init__(self, params: SystemParams, sensor_config: SensorConfig):
        self.params = params
        c = sensor_config
        pts = MerweScaledSigmaPoints(15, alpha=0.1, beta=2.0, kappa=0.0)
        self.ukf = _BatchedUKF(self._fx_batch, self._residual_rows, self._fused_predict, self._fused_update, dim_x=15,
                               dim_z=9, dt=1.0, hx=self._hx, points=pts, residual_z=self._residual,
                               residual_x=self._residual)
        self.cfg = c
        self._imu = None
        self._imu6 = None
        self._Q_key = None
        self._Q = None
        self._kernels: dict[str, NumpyFunction] = {}  # built when first needed

    def _k(self, name: str) -> NumpyFunction:
        k = self._kernels.get(name)
        if k is None:
            g, Wm, Wc = self.params.g, self.ukf.Wm, self.ukf.Wc
            build = {"predict": lambda: _ukf_predict_function(g, Wm, Wc), "update": lambda: _ukf_update_function(Wm, Wc),
                     "attitude": _attitude_function}[name]
            key = (f"ukf_{name}", g, Wm.tobytes(), Wc.tobytes()) if name != "attitude" else ("ukf_attitude",)
            k = self._kernels[name] = _kernel(key, build)
        return k

    def _fused_predict(self, U, x, dt, Q):
        return self._k("predict")(U, x, self._imu6, dt, Q)

    def _fused_update(self, U, x, R):
        return self._k("update")(U, x, R)

    def reset(self, p: ArrayLike, v: ArrayLike, q: ArrayLike) -> None:
        """Start from position ``p``, velocity ``v`` and attitude ``q`` with zero biases."""
        u = self.ukf
        u.x = np.concatenate([p, v, _log_so3(quat_to_rot_np(q)), np.zeros(6)])
        c = self.cfg
        u.P = np.diag(np.concatenate([np.full(3, 1e-4), np.full(3, 1e-4), np.full(3, 1e-4),
                                      np.full(3, max(c.gyro_bias, 1e-4) ** 2), np.full(3, max(c.accel_bias, 1e-3) ** 2)]))
        u.R = np.diag(np.concatenate([np.full(3, c.vio_position_noise**2), np.full(3, c.vio_velocity_noise**2),
                                      np.full(3, c.vio_attitude_noise**2)]) + 1e-12)

    def _fx_batch(self, S, dt):
        """IMU strapdown propagation of the sigma points ``S`` (n, 15), all at once."""
        gyro, acc = self._imu
        R = exp_so3_batch(S[:, 6:9])
        w = gyro[None, :] - S[:, 9:12]
        a = np.einsum("nij,nj->ni", R, acc[None, :] - S[:, 12:15]) - self.params.g * _E3
        p = S[:, 0:3] + S[:, 3:6] * dt + 0.5 * a * dt * dt
        v = S[:, 3:6] + a * dt
        phi = log_so3_batch(R @ exp_so3_batch(w * dt))
        return np.hstack([p, v, phi, S[:, 9:15]])

    @staticmethod
    def _hx(x):
        return x[0:9]

    @staticmethod
    def _residual(a, b):
        """Residual of [p, v, phi, ...] vectors (states and VIO measurements alike). phi is a
        rotation vector: the plain difference is consistent with the filter's weighted-average
        mean; only across the rotation-vector wrap (far apart) is the SO(3) residual needed."""
        r = a - b
        if r[6:9] @ r[6:9] > 0.01:
            r[6:9] = _log_so3(expm_so3(b[6:9]).T @ expm_so3(a[6:9]))
        return r

    @classmethod
    def _residual_rows(cls, A, b):
        """:meth:`_residual` of every row of ``A`` (n, m) against ``b`` (m,)."""
        r = A - b[None, :]
        ang = r[:, 6:9]
        for i in np.flatnonzero(np.einsum("ij,ij->i", ang, ang) > 0.01):
            r[i] = cls._residual(A[i], b)
        return r

    def predict(self, gyro: ArrayLike, accel: ArrayLike, dt: float) -> None:
        """Propagate over ``dt`` with the (averaged) gyro and accelerometer readings."""
        c = self.cfg
        self._imu = (np.asarray(gyro), np.asarray(accel))
        self._imu6 = np.concatenate(self._imu)
        if self._Q_key is None or self._Q_key[0] != dt or self._Q_key[1] is not c:
            # Q depends only on dt and the configuration: built once
            qd = np.concatenate([np.full(3, (c.accel_noise * dt) ** 2 * 0.25 * dt ** 2 + 1e-12),
                                 np.full(3, (c.accel_noise * dt) ** 2 + 1e-12), np.full(3, (c.gyro_noise * dt) ** 2 + 1e-12),
                                 np.full(3, c.bias_walk**2 * dt * 150), np.full(3, c.bias_walk**2 * dt * 150)])
            self._Q = np.diag(qd) * 4.0
            self._Q_key = (dt, c)
        self.ukf.Q = self._Q
        self.ukf.predict(dt=dt)

    def update(self, vio: VioSample) -> None:
        """Correct with one VIO sample."""
        z = np.concatenate([vio.position, vio.velocity, _log_so3(quat_to_rot_np(vio.quaternion))])
        self.ukf.update(z)

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The estimated (position, velocity, attitude quaternion) of the quadrotor."""
        x = self.ukf.x
        return x[0:3], x[3:6], self.attitude()[0]

    def attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """The estimated attitude as (q, R(q)): ``rot_to_quat(exp_so3(phi))`` and
        ``quat_to_rot_np`` of it, in one compiled call (:func:`_attitude_function`)."""
        q, R = self._k("attitude")(self.ukf.x[6:9])
        return q, R.reshape(3, 3, order="F")


def _trace3(P: np.ndarray) -> float:
    """P[0, 0] + P[1, 1] + P[2, 2] (np.trace of the leading 3 x 3 block, the same sum)."""
    d = P.diagonal()[0:3].tolist()
    return d[0] + d[1] + d[2]


class StateEstimator:
    """Sensors -> quadrotor UKF, payload EKF, mode detector -> (x_hat[22], s_hat).

    Called once per control period by :func:`eshpc.simulate` with the true state, its
    derivative and the last input. ``ideal=True`` returns the truth (and the true mode)."""

    def __init__(self, params: SystemParams = SystemParams(), sensors: Sensors | None = None, *, ideal: bool = False,
                 detector: ModeDetector | None = None, rate_hz: float = 150.0, outlier_gate: float | None = None):
        if not isinstance(params, SystemParams):
            raise ValueError(f"params must be an eshpc.SystemParams, got {type(params).__name__}")
        if sensors is not None and not isinstance(sensors, Sensors):
            raise ValueError(f"sensors must be an eshpc.estimation.sensors.Sensors (or None), got {type(sensors).__name__}")
        self.params = params
        self.sensors = sensors or Sensors(params)
        self.ideal = ideal
        self.detector = detector or ModeDetector(params.l)
        self.dt = 1.0 / rate_hz
        self.ukf = QuadrotorUKF(params, self.sensors.config)
        self.ekf = PayloadEKF(params, gate=outlier_gate)
        self.diagnostics: dict[str, float] = {}
        #: wall time spent drawing measurements [s], accumulated over the estimator's life
        #: (the runner reports the sensors apart from the filters with it)
        self.sensor_time_s = 0.0
        self._estimate_kernel: NumpyFunction | None = None  # built at the first step

    def reset(self, x0: np.ndarray, s0: int = 1) -> None:
        """Start every filter from the state ``x0`` and the detector in mode ``s0`` (before a flight)."""
        self.sensors.reset()
        self.ukf.reset(x0[X.xQ], x0[X.vQ], x0[X.q])
        d = x0[X.xL] - x0[X.xQ]
        self.ekf.reset(d / self.params.l, (x0[X.vL] - x0[X.vQ]) / self.params.l)
        self.detector.reset(s0)
        self._next_vio = 0.0
        self._next_cam = 0.0
        self.t_last_seen = 0.0
        self._imu_sum = None  # sum of the [gyro, accel] samples since the last step
        self._imu_n = 0

    def on_plant_step(self, t: float, x: np.ndarray, xdot: np.ndarray) -> None:
        """Sample the IMU at the plant rate; samples are averaged into the next prediction."""
        if not self.ideal:
            c0 = _clock()
            m = self.sensors.imu_vector(t, x, xdot)
            # summed in arrival order and divided by the count at the step: np.mean's arithmetic
            # on the list of samples, without keeping the list
            if self._imu_n:
                self._imu_sum += m
            else:
                self._imu_sum = m
            self._imu_n += 1
            self.sensor_time_s += _clock() - c0

    def step(self, t: float, x: np.ndarray, xdot: np.ndarray, u: np.ndarray, s_true: int) -> tuple[np.ndarray, int]:
        """The estimate (x_hat[22], s_hat) at ``t`` after this control period's measurements."""
        if self.ideal:
            self.diagnostics = {"s_hat": float(s_true), "visible": 1.0, "camera_frame": 1.0}
            return x.copy(), int(s_true)
        sen, c = self.sensors, self.sensors.config
        if self._imu_n:  # IMU samples taken at the plant rate since the last step, averaged
            m = self._imu_sum / self._imu_n
            self._imu_sum, self._imu_n = None, 0
        else:  # called without the runner's plant-rate hook: sample now
            c0 = _clock()
            m = sen.imu_vector(t, x, xdot)
            self.sensor_time_s += _clock() - c0
        gyro, accel = m[0:3], m[3:6]
        self.ukf.predict(gyro, accel, self.dt)
        if t + 1e-9 >= self._next_vio:
            c0 = _clock()
            vio = sen.vio(t, x)
            self.sensor_time_s += _clock() - c0
            if vio is not None:  # None during a VIO dropout: the UKF runs on the IMU alone
                self.ukf.update(vio)
            self._next_vio += 1.0 / c.vio_rate
        x_ukf = self.ukf.ukf.x
        pQ, vQ = x_ukf[0:3], x_ukf[3:6]
        q, R = self.ukf.attitude()
        omega = gyro - x_ukf[9:12]  # the EKF's measurement model takes the body rate
        s_hat = self.detector.s
        self.ekf.predict(float(u[0]), q, self.dt, s_hat, R=R)
        nis = None
        visible = 0.0
        frame = 0.0
        if t + 1e-9 >= self._next_cam:
            frame = 1.0
            self._next_cam += 1.0 / c.camera_rate
            c0 = _clock()
            det = sen.camera(t, x)
            self.sensor_time_s += _clock() - c0
            if det is not None:
                visible = 1.0
                self.t_last_seen = t
                nis = self.ekf.update(det, self._camera_cov(det), q, omega, s_hat, P_att=self.ukf.ukf.P[6:9, 6:9], R=R)
        if self._estimate_kernel is None:
            p = self.params
            self._estimate_kernel = _kernel(("estimate", p.l, tuple(p.camera_quaternion), tuple(p.camera_position)),
                                            lambda: _estimate_function(p))
        x_hat, d2 = self._estimate_kernel(x_ukf, self.ekf.ekf.x, q, R, gyro)
        # the detector watches the estimated distance; a fresh detection measures it directly
        # (|x_L^Q| from the camera), between detections the EKF's prediction stands in
        fresh = visible and self.ekf.last_body_position is not None
        if fresh:
            d_vec = self.ekf.last_body_position
            dist = math.sqrt(float(d_vec.dot(d_vec)))  # = np.linalg.norm(d_vec), the same operations
        else:
            dist = math.sqrt(d2[0])
        s_hat = self.detector.update(dist, self.dt)
        self.diagnostics = {"s_hat": float(s_hat), "visible": visible, "camera_frame": frame,
                            "nis": float("nan") if nis is None else nis,
                            "time_since_seen": t - self.t_last_seen, "rejected": float(self.ekf.rejections),
                            "P_xi_trace": _trace3(self.ekf.ekf.P),
                            # numerical repairs so far (counted, never raised): UKF covariances made
                            # positive definite, payload-EKF updates dropped or restarted, predictions held
                            "ukf_repairs": float(self.ukf.ukf.covariance_repairs),
                            "ekf_failures": float(self.ekf.failed_updates + self.ekf.failed_predictions)}
        return x_hat, s_hat

    def _camera_cov(self, det: CameraSample) -> np.ndarray:
        """First-order covariance of the reconstructed x_C from pixel and radius noise."""
        c, K = self.sensors.config, self.sensors.intrinsics
        u, v = det.pixel
        r = det.radius_px
        z = K.fx * c.payload_radius / r
        dz_dr = -z / r
        J = np.array([[z / K.fx, 0, (u - K.cx) / K.fx * dz_dr],
                      [0, z / K.fy, (v - K.cy) / K.fy * dz_dr],
                      [0, 0, dz_dr]])
        S = np.diag([c.pixel_noise**2, c.pixel_noise**2, c.radius_noise**2])
        return J @ S @ J.T + np.eye(3) * 1e-8
