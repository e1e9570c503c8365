"""Toy problems the book's chapters open with, and short didactic versions of the package's filters.

The toys are small enough to have closed forms, so a reader can see an idea work before
meeting it on the 22-state model:

* a ball on a string swung from a fixed pivot (:func:`ball_on_a_string`): a pendulum while
  the string pulls, a parabola once the tension would have to push, an inelastic catch when the
  string snaps taut again, the hybrid system of chapter *Hybrid dynamics* in two dimensions;
* a planar single integrator kept inside a disc by a CBF-QP (:func:`disc_cbf_filter`,
  :func:`simulate_disc_cbf`), the idea of chapter *Keeping the payload in view*;
* a 1-D double integrator driven at a wall, where the barrier has relative degree two: a
  first-order condition the input cannot reach, a high-order CBF, and a first-order condition
  imposed on the next node of a discretisation, as an MPC does (:func:`wall_filters`,
  :func:`simulate_wall`);
* a 1-D constant-velocity Kalman filter with its NEES over Monte-Carlo runs, optionally fed
  late measurements (:func:`kalman_cv_runs`, :func:`cv_steady_state_covariance`), the idea of
  chapter *State estimation and mode detection*.

The didactic filters (:func:`ekf_payload_predict`, :func:`ekf_payload_update`,
:func:`merwe_sigma_points`, :func:`ukf_predict_strapdown`) write the steps of the payload EKF
(:mod:`eshpc.estimation.ekf`) and the quadrotor UKF (:mod:`eshpc.estimation.ukf`) as plain
equations, without the package's caching, vectorisation and failure handling. The book shows
their source and asserts that they give the package's numbers on the same inputs (and so do the
tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from eshpc.model.so3 import exp_so3, hat_np, log_so3, quat_to_rot_np
from eshpc.params import SystemParams

__all__ = ["ball_on_a_string", "BallOnString", "disc_cbf_filter", "simulate_disc_cbf", "wall_filters", "simulate_wall", "WallRun",
           "kalman_cv_runs", "cv_steady_state_covariance", "cable_acceleration",
           "ekf_payload_predict", "project_to_sphere", "ekf_payload_measurement",
           "ekf_payload_detections", "ekf_payload_update", "merwe_sigma_points", "ukf_predict_strapdown"]

_E3 = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# A planar CBF-QP with a closed-form solution
# --------------------------------------------------------------------------------------------

@dataclass
class BallOnString:
    """A :func:`ball_on_a_string` flight: time [s], position (K, 2) [m] (x right, z up, pivot at
    the origin), velocity (K, 2) [m/s], mode (1 taut, 0 slack), tension [N] (0 while slack), and
    the events: the slack instant and angle, the catch instant, the radial speed the catch
    removed and the energy it dissipated."""

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    mode: np.ndarray
    tension: np.ndarray
    t_slack: float
    theta_slack: float
    t_catch: float
    catch_radial_speed: float
    catch_energy_loss: float

    def energy(self, m: float, g: float) -> np.ndarray:
        """Kinetic plus potential energy [J] at each sample."""
        return 0.5 * m * (self.v ** 2).sum(axis=1) + m * g * self.r[:, 1]


def ball_on_a_string(omega0: float, *, l: float = 1.0, m: float = 1.0, g: float = 9.81, duration: float = 3.0,
                     dt: float = 1e-4) -> BallOnString:
    """A ball of mass ``m`` on a string of length ``l`` from a fixed pivot, started hanging with
    angular speed ``omega0`` [rad/s]: the hybrid system of the quadrotor and its payload with the
    quadrotor held still.

    Taut: the pendulum theta'' = -(g / l) sin theta (theta from the downward vertical, RK4 with
    step ``dt``) with tension T = m (l theta'^2 + g cos theta). When T would turn negative (a
    string cannot push) the ball flies free, r(t) = r_s + v_s t - g t^2 / 2 e_z, until
    ``|r| = l`` again (found by bisection); the catch is perfectly inelastic: the radial velocity
    is removed, the tangential one kept, and the energy m v_r^2 / 2 is lost."""
    if not (omega0 > 0 and l > 0 and m > 0 and g > 0 and duration > 0 and dt > 0):
        raise ValueError("ball_on_a_string needs positive omega0, l, m, g, duration and dt")
    th, w, t = 0.0, float(omega0), 0.0
    ts, rs, vs, ms, Ts = [], [], [], [], []
    t_slack = theta_slack = t_catch = v_r = loss = float("nan")

    def f(y):
        return np.array([y[1], -g / l * np.sin(y[0])])

    def taut_sample(th, w):
        r = l * np.array([np.sin(th), -np.cos(th)])
        v = l * w * np.array([np.cos(th), np.sin(th)])
        return r, v, m * (l * w * w + g * np.cos(th))

    mode = 1
    r0 = v0 = None
    t0 = 0.0
    while t < duration:
        if mode == 1:
            r, v, T = taut_sample(th, w)
            if T < 0.0 and np.isnan(t_slack):  # the string would have to push: free flight
                mode, r0, v0, t0 = 0, r, v, t
                t_slack, theta_slack = t, th
                continue
            ts.append(t); rs.append(r); vs.append(v); ms.append(1); Ts.append(max(T, 0.0))
            y = np.array([th, w])
            k1 = f(y); k2 = f(y + dt / 2 * k1); k3 = f(y + dt / 2 * k2); k4 = f(y + dt * k3)
            th, w = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:
            tau = t - t0
            r = r0 + v0 * tau + 0.5 * np.array([0.0, -g]) * tau * tau
            if tau > 0 and r @ r >= l * l:  # the string snaps taut inside the last step: locate it
                lo, hi = tau - dt, tau
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    rm = r0 + v0 * mid + 0.5 * np.array([0.0, -g]) * mid * mid
                    lo, hi = (mid, hi) if rm @ rm < l * l else (lo, mid)
                tau = hi
                r = r0 + v0 * tau + 0.5 * np.array([0.0, -g]) * tau * tau
                v = v0 + np.array([0.0, -g]) * tau
                e = r / np.linalg.norm(r)
                v_r = float(v @ e)
                loss = 0.5 * m * v_r * v_r
                t_catch = t0 + tau
                th = float(np.arctan2(r[0], -r[1]))
                w = float((v - v_r * e) @ np.array([np.cos(th), np.sin(th)]) / l)
                mode, t = 1, t0 + tau
                continue
            v = v0 + np.array([0.0, -g]) * tau
            ts.append(t); rs.append(r); vs.append(v); ms.append(0); Ts.append(0.0)
        t += dt
    return BallOnString(np.array(ts), np.array(rs), np.array(vs), np.array(ms), np.array(Ts),
                        t_slack, theta_slack, t_catch, v_r, loss)


def disc_cbf_filter(x: np.ndarray, u_des: np.ndarray, radius: float, alpha: float) -> np.ndarray:
    """The CBF-QP of a single integrator x' = u in the plane, kept in the disc ``norm(x) <= radius``::

        min_u |u - u_des|^2   s.t.   grad h . u + alpha h >= 0,   h = radius^2 - |x|^2.

    One affine constraint a . u + b >= 0 (a = -2 x, b = alpha h): the solution is u_des when it
    satisfies it, else u_des moved along a onto the constraint's boundary."""
    x, u_des = np.asarray(x, float), np.asarray(u_des, float)
    a = -2.0 * x
    b = alpha * (radius**2 - x @ x)
    viol = a @ u_des + b
    if viol >= 0 or not a @ a > 0:
        return u_des.copy()
    return u_des - viol / (a @ a) * a


def simulate_disc_cbf(x0: np.ndarray, goal: np.ndarray, radius: float, alpha: float, k: float = 1.0,
                      T: float = 6.0, dt: float = 0.005) -> dict:
    """The closed loop x' = disc_cbf_filter(x, k (goal - x)) integrated with classical RK4.

    Returns t (n,), x (n, 2), u_des and u (n, 2) [m/s], h (n,) [m^2]."""
    f = lambda x: disc_cbf_filter(x, k * (np.asarray(goal, float) - x), radius, alpha)
    n = int(round(T / dt)) + 1
    xs = np.zeros((n, 2))
    xs[0] = x0
    for i in range(n - 1):
        x = xs[i]
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        xs[i + 1] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    u_des = k * (np.asarray(goal, float) - xs)
    u = np.array([f(x) for x in xs])
    return {"t": np.arange(n) * dt, "x": xs, "u_des": u_des, "u": u, "h": radius**2 - np.sum(xs**2, axis=1)}


# --------------------------------------------------------------------------------------------
# Relative degree two: a double integrator at a wall
# --------------------------------------------------------------------------------------------

def wall_filters(h: float, v: float, u_des: float, *, alpha: float, alpha2: float, dt: float) -> dict:
    """Three safety filters for p'' = u at a wall p <= p_max, with h = p_max - p (so h' = -v,
    h'' = -u). Each returns the input closest to ``u_des`` its condition admits (or None when
    it admits none):

    * ``first_order``: h' + alpha h >= 0 does not contain u (relative degree two): the filter
      can only pass u_des through when the condition holds and has no answer when it does not;
    * ``high_order``: the high-order CBF psi_1 = h' + alpha h, psi_1' + alpha2 psi_1 >= 0, i.e.
      u <= -(alpha + alpha2) v + alpha alpha2 h (also the exponential CBF with poles -alpha, -alpha2);
    * ``next_node``: the first-order condition imposed at the next node of a step dt,
      -v_1 + alpha h_1 >= 0 with the input held over the step (v_1 = v + dt u,
      h_1 = h - dt v - dt^2 u / 2), i.e. u <= (alpha (h - dt v) - v) / (dt (1 + alpha dt / 2)),
      the way an MPC's node k+1 constrains its input k."""
    first = u_des if -v + alpha * h >= 0 else None
    high = min(u_des, -(alpha + alpha2) * v + alpha * alpha2 * h)
    nxt = min(u_des, (alpha * (h - dt * v) - v) / (dt * (1 + alpha * dt / 2)))
    return {"first_order": first, "high_order": high, "next_node": nxt}


@dataclass
class WallRun:
    """One flight at the wall: time [s], wall clearance h [m], velocity v [m/s], input u [m/s^2]."""

    t: np.ndarray
    h: np.ndarray
    v: np.ndarray
    u: np.ndarray


def simulate_wall(kind: str, h0: float = 1.0, v0: float = 2.0, u_des: float = 1.0, *, alpha: float = 1.0,
                  alpha2: float = 1.0, dt: float = 0.02, T: float = 3.0) -> WallRun:
    """Fly p'' = u towards the wall from clearance ``h0`` at speed ``v0`` (towards the wall),
    the nominal input pushing on with ``u_des``, filtered by :func:`wall_filters` ``kind``,
    with a zero-order hold over ``dt`` (exact integration). A first-order filter with no
    answer passes u_des through (what a soft constraint with a cheap slack does)."""
    n = int(round(T / dt)) + 1
    h, v, u = np.zeros(n), np.zeros(n), np.zeros(n)
    h[0], v[0] = h0, v0
    for i in range(n - 1):
        out = wall_filters(h[i], v[i], u_des, alpha=alpha, alpha2=alpha2, dt=dt)[kind]
        u[i] = u_des if out is None else out
        h[i + 1] = h[i] - dt * v[i] - 0.5 * dt * dt * u[i]
        v[i + 1] = v[i] + dt * u[i]
    u[-1] = u[-2]
    return WallRun(np.arange(n) * dt, h, v, u)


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

