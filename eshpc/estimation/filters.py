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

import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf as _dpotrf

from eshpc.model.so3 import quat_to_rot_np
from eshpc.params import SystemParams
from eshpc.estimation.sensors import CameraSample, Sensors
from eshpc.model.so3 import exp_so3 as expm_so3
from eshpc.model.so3 import exp_so3_batch, log_so3_batch, rot_to_quat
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

    def predict(self, f: float, q: ArrayLike, dt: float, s: int) -> None:
        """Propagate over ``dt`` with thrust ``f`` and attitude ``q`` in mode ``s``."""
        self._last_f = f
        R = quat_to_rot_np(q)
        x = self.ekf.x
        F = self._jacobian(x, f, R, s, dt)
        key = (dt, self.q_accel)
        if self._GQ_key != key:  # the process noise depends only on dt and q_accel: built once
            G = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
            self._GQ = G @ G.T * self.q_accel**2
            self._GQ_key = key
        with np.errstate(invalid="ignore", over="ignore"):  # checked just below
            x_new = self._step(x, f, R, s, dt)
            P_new = F @ self.ekf.P @ F.T + self._GQ
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(P_new))):
            # the state ran away (a wild detection got in): keep the last finite estimate, and
            # let the next detection restart the filter (see update); counted, not raised
            self.failed_predictions += 1
            self._restart = True
            return
        self.ekf.x, self.ekf.P = x_new, P_new
        if s == 1:
            self._project()

    def _h(self, x, R, omega, lag=0.0, acc=None):
        l = self.params.l
        xi, xd = x[0:3], x[3:6]
        if acc is not None and lag > 0:
            # the differenced rate belongs to the middle of the two detections
            xi, xd = xi - lag * xd, xd - lag * acc
        return np.concatenate([R.T @ (l * x[0:3]), l * (R.T @ xd - np.cross(omega, R.T @ xi))])

    def _H(self, x, R, omega):
        l = self.params.l
        H = np.zeros((6, 6))
        H[0:3, 0:3] = l * R.T
        H[3:6, 0:3] = -l * _hat(omega) @ R.T
        H[3:6, 3:6] = l * R.T
        return H

    def update(self, sample: CameraSample, R_pos: np.ndarray, q: ArrayLike, omega: np.ndarray, s: int,
               P_att: np.ndarray | None = None) -> float | None:
        """Fuse one detection: body-frame payload position from the camera, and its rate by
        difference with the previous detection. Returns the normalised innovation squared, or
        None when there is no previous detection within 0.2 s to take the rate from (the first
        detection, or the first after a gap): that one is only stored, not fused."""
        p = self.params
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
    The sigma points of the predicted state are only drawn when an update needs them."""

    def __init__(self, fx_batch: Callable[[np.ndarray, float], np.ndarray],
                 residual_rows: Callable[[np.ndarray, np.ndarray], np.ndarray], **kw: Any):
        super().__init__(fx=lambda x, dt: fx_batch(np.asarray(x, float)[None, :], dt)[0], **kw)
        self._fx_batch = fx_batch
        self._residual_rows = residual_rows
        self._sigmas_stale = False
        pts = self.points_fn
        self._lambda_n = (pts.alpha**2 * (pts.n + pts.kappa) - pts.n) + pts.n  # filterpy's (lambda_ + n), rounding included
        self.covariance_repairs = 0  # indefinite covariances replaced by the nearest positive definite one

    def _sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """filterpy's MerweScaledSigmaPoints.sigma_points (same LAPACK call, same arithmetic)."""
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
        n = x.shape[0]
        sigmas = np.empty((2 * n + 1, n))
        sigmas[0] = x
        sigmas[1:n + 1] = x - (-U)
        sigmas[n + 1:] = x - U
        return sigmas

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
        self.compute_process_sigmas(dt)
        self.x, self.P = self._ut(self.sigmas_f, self.Q)
        self._sigmas_stale = True  # sigmas_f = sigma_points(x, P), drawn when needed
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def update(self, z: Any, R: Any = None, UT: Any = None, hx: Any = None, **hx_args: Any) -> None:
        if self._sigmas_stale:
            self.sigmas_f = self._sigma_points(self.x, self.P)
            self._sigmas_stale = False
        if z is None or UT is not None or hx is not None or hx_args or R is not None:
            return super().update(z, R=R, UT=UT, hx=hx, **hx_args)
        R = self.R
        self.sigmas_h = self.sigmas_f[:, 0:self._dim_z].copy()  # hx(x) = x[0:9]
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
        self.ukf = _BatchedUKF(self._fx_batch, self._residual_rows, dim_x=15, dim_z=9, dt=1.0, hx=self._hx, points=pts,
                               residual_z=self._residual, residual_x=self._residual)
        self.cfg = c
        self._imu = None
        self._Q_key = None
        self._Q = None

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
        return x[0:3], x[3:6], rot_to_quat(expm_so3(x[6:9]))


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
        self._imu_buf = []

    def on_plant_step(self, t: float, x: np.ndarray, xdot: np.ndarray) -> None:
        """Sample the IMU at the plant rate; samples are averaged into the next prediction."""
        if not self.ideal:
            c0 = _clock()
            self._imu_buf.append(self.sensors.imu(t, x, xdot))
            self.sensor_time_s += _clock() - c0

    def step(self, t: float, x: np.ndarray, xdot: np.ndarray, u: np.ndarray, s_true: int) -> tuple[np.ndarray, int]:
        """The estimate (x_hat[22], s_hat) at ``t`` after this control period's measurements."""
        if self.ideal:
            self.diagnostics = {"s_hat": float(s_true), "visible": 1.0, "camera_frame": 1.0}
            return x.copy(), int(s_true)
        sen, c = self.sensors, self.sensors.config
        if self._imu_buf:  # IMU samples taken at the plant rate since the last step, averaged
            gyro = np.mean([s.gyro for s in self._imu_buf], axis=0)
            accel = np.mean([s.accel for s in self._imu_buf], axis=0)
            self._imu_buf = []
        else:  # called without the runner's plant-rate hook: sample now
            c0 = _clock()
            imu = sen.imu(t, x, xdot)
            self.sensor_time_s += _clock() - c0
            gyro, accel = imu.gyro, imu.accel
        self.ukf.predict(gyro, accel, self.dt)
        if t + 1e-9 >= self._next_vio:
            c0 = _clock()
            vio = sen.vio(t, x)
            self.sensor_time_s += _clock() - c0
            if vio is not None:  # None during a VIO dropout: the UKF runs on the IMU alone
                self.ukf.update(vio)
            self._next_vio += 1.0 / c.vio_rate
        pQ, vQ, q = self.ukf.estimate()
        omega = gyro - self.ukf.ukf.x[9:12]
        s_hat = self.detector.s
        self.ekf.predict(float(u[0]), q, self.dt, s_hat)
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
                nis = self.ekf.update(det, self._camera_cov(det), q, omega, s_hat, P_att=self.ukf.ukf.P[6:9, 6:9])
        l = self.params.l
        xi, xi_dot = self.ekf.xi, self.ekf.xi_dot
        x_hat = np.zeros(NX)
        x_hat[X.xQ], x_hat[X.vQ], x_hat[X.q], x_hat[X.omega] = pQ, vQ, q, omega
        x_hat[X.xL] = pQ + l * xi
        x_hat[X.vL] = vQ + l * xi_dot
        R = quat_to_rot_np(q)
        R_QC = self.ekf._R_QC
        x_hat[X.xLC] = R_QC.T @ (R.T @ (x_hat[X.xL] - pQ) - self.params.camera_position)
        # the detector watches the estimated distance; a fresh detection measures it directly
        # (|x_L^Q| from the camera), between detections the EKF's prediction stands in
        fresh = visible and self.ekf.last_body_position is not None
        d_vec = self.ekf.last_body_position if fresh else l * xi
        dist = math.sqrt(float(d_vec.dot(d_vec)))  # = np.linalg.norm(d_vec), the same operations
        s_hat = self.detector.update(dist, self.dt)
        self.diagnostics = {"s_hat": float(s_hat), "visible": visible, "camera_frame": frame,
                            "nis": float("nan") if nis is None else nis,
                            "time_since_seen": t - self.t_last_seen, "rejected": float(self.ekf.rejections),
                            "P_xi_trace": float(np.trace(self.ekf.ekf.P[0:3, 0:3])),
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
