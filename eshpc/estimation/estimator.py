"""The state estimator: sensors, the two filters and the mode detector in one chain (paper Section V).

:class:`StateEstimator` - the chain, producing the 22-state estimate and the mode the
controllers fly on: the quadrotor UKF (:mod:`~eshpc.estimation.ukf`), the payload EKF
(:mod:`~eshpc.estimation.ekf`) and the mode detector (:mod:`~eshpc.estimation.detector`, eq. (35)),
their states combined by the payload geometry x_L = x_Q + l xi, v_L = v_Q + l xi_dot
(eq. (4) ``quad_load_geometry``) and the payload in the camera frame (eq. (8)
``loadpos_in_cam_fram``); ``ideal=True`` passes the truth through (to isolate control from
estimation).
"""

from __future__ import annotations

import math
from time import perf_counter as _clock
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.estimation.compiled import estimator_kernel
from eshpc.estimation.detector import ModeDetector
from eshpc.estimation.ekf import PayloadEKF
from eshpc.estimation.sensors import Sensors
from eshpc.estimation.ukf import QuadrotorUKF
from eshpc.model.dynamics import camera_frame_expr
from eshpc.params import SystemParams
from eshpc.state import NX, X

if TYPE_CHECKING:
    from eshpc.estimation.sensors import CameraSample
    from eshpc.model.fastcall import NumpyFunction

__all__ = ["StateEstimator"]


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
    xLC = camera_frame_expr(params, R, xL - pQ)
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
            self._estimate_kernel = estimator_kernel(("estimate", p.l, tuple(p.camera_quaternion), tuple(p.camera_position)),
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
