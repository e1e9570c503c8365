"""The quadrotor UKF: IMU prediction, VIO correction (paper Section V-A).

* :class:`QuadrotorUKF` - filterpy's unscented Kalman filter on [p, v, phi, b_g, b_a]
  (phi the attitude as a rotation vector, gyro and accelerometer biases), predicted with
  the IMU and corrected by VIO.
* ``_BatchedUKF`` - the filterpy UKF it runs on, with the sigma points propagated in one
  vectorised call and predict / update as compiled kernels (:mod:`~eshpc.estimation.compiled`;
  the rotation maps from :mod:`eshpc.model.so3`), the numpy methods kept as the reference
  and the fallback.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf as _dpotrf

from eshpc.estimation.compiled import estimator_kernel
from eshpc.model.so3 import exp_so3 as expm_so3
from eshpc.model.so3 import exp_so3_batch, exp_so3_sx, log_so3_batch, log_so3_sx, matmul3_sx
from eshpc.model.so3 import log_so3 as _log_so3
from eshpc.model.so3 import quat_to_rot, quat_to_rot_np

if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from numpy.typing import ArrayLike

    from eshpc.estimation.sensors import SensorConfig, VioSample
    from eshpc.model.fastcall import NumpyFunction
    from eshpc.params import SystemParams

__all__ = ["QuadrotorUKF"]

_E3 = np.array([0.0, 0.0, 1.0])
_NEAR_PI = math.pi - 1e-6  # log_so3_batch hands rotations this close to pi to the scalar routine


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
            k = self._kernels[name] = estimator_kernel(key, build)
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
