"""The payload EKF: cable direction and rate (paper Section V-B, eqs. (32)-(34)).

:class:`PayloadEKF` - filterpy's extended Kalman filter on [xi, xi_dot] with inputs
(f, q, omega) (eq. (32)): the process model (eq. (33)) is the paper's cable equation (taut,
eq. (5) ``cable-dynamics``) and, when the detector says slack, the relative free flight
l xi'' = -f R e3 / m_Q; the measurement model (eq. (34)) is the paper's
[x_L^Q, v_L^Q] = [R^T l xi, l (R^T xi_dot - omega x R^T xi)], with v_L^Q from differences of
successive detections. In taut mode xi is projected back on the unit sphere after every update.
Between detections the filter only predicts, so its covariance grows honestly through camera
gaps. Its prediction runs as one compiled kernel (:mod:`~eshpc.estimation.compiled`).
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter

from eshpc.estimation.compiled import estimator_kernel
from eshpc.model.so3 import hat_np as _hat
from eshpc.model.so3 import quat_to_rot_np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from eshpc.estimation.sensors import CameraSample
    from eshpc.model.fastcall import NumpyFunction
    from eshpc.params import SystemParams

__all__ = ["PayloadEKF"]

_E3 = np.array([0.0, 0.0, 1.0])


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
            self._predict_kernel = estimator_kernel(("ekf_predict", p.m_Q, p.l), lambda: _ekf_predict_function(p.m_Q, p.l))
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
