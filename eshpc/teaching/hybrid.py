"""A ball on a string swung from a fixed pivot (:func:`ball_on_a_string`), the toy chapter *Hybrid
dynamics* opens with: a pendulum while the string pulls, a parabola once the tension would have
to push, an inelastic catch when the string snaps taut again, the hybrid system of the quadrotor
and its payload in two dimensions, small enough to have closed forms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eshpc.model.integrators import rk4

__all__ = ["ball_on_a_string", "BallOnString"]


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
            th, w = rk4(f, np.array([th, w]), dt)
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
