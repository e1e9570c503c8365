"""Simulated onboard sensors (paper Section V): IMU, visual-inertial odometry and the
downward camera that detects the payload.

All rates and noise levels are in :class:`SensorConfig`, every draw comes from one seeded
generator, so a flight's measurements are reproducible.

The camera detects the payload only when it projects inside the 1280 x 720 image. It
measures the payload's pixel centre and its apparent radius; with the payload's known
radius the apparent size gives the depth (z_C = f R / r_px), and pixel plus depth give
x_L^C. That is how a single camera recovers a 3D position of a ball of known size.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from eshpc.model.camera import CameraIntrinsics, project
from eshpc.params import SystemParams
from eshpc.state import X
from eshpc.validate import seed as check_seed

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["SensorConfig", "Sensors", "ImuSample", "VioSample", "CameraSample"]


@dataclass(frozen=True)
class SensorConfig:
    """Rates [Hz], noise standard deviations (per sample) and camera options.

    The IMU is sampled at the plant rate (500 Hz, by the runner; ``imu_rate`` documents it)
    and its samples are averaged over each estimator period. Defaults: a consumer MEMS IMU
    (gyro 0.005 rad/s and accelerometer 0.05 m/s^2 per sample, biases 0.01 rad/s and 0.1 m/s^2 walking slowly), VIO at 30 Hz with 1 cm,
    2 cm/s and 0.5 deg errors, the camera at 30 Hz with 1 px of centroid noise and 0.5 px of
    radius noise on a payload of 3 cm radius."""

    imu_rate: float = 500.0
    gyro_noise: float = 0.005
    accel_noise: float = 0.05
    gyro_bias: float = 0.01
    accel_bias: float = 0.1
    bias_walk: float = 1e-4
    vio_rate: float = 30.0
    vio_position_noise: float = 0.01
    vio_velocity_noise: float = 0.02
    vio_attitude_noise: float = math.radians(0.5)
    camera_rate: float = 30.0
    pixel_noise: float = 1.0
    radius_noise: float = 0.5
    payload_radius: float = 0.03
    camera_latency: float = 0.0
    camera_dropout: float = 0.0
    blackouts: tuple = ()  # ((start, end), ...) windows in which the camera sees nothing
    # fault injection (all off by default; when off they draw no random numbers, so the
    # measurements of a fault-free flight do not depend on these fields)
    vio_dropouts: tuple = ()  # ((start, end), ...) windows without VIO
    camera_outlier_rate: float = 0.0  # probability that a camera frame reports a spurious detection
    imu_bias_steps: tuple = ()  # ((t, (gyro step x3) [rad/s], (accel step x3) [m/s^2]), ...)

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if k in ("blackouts", "vio_dropouts"):
                for w in v:
                    if len(w) != 2 or not (w[0] < w[1]):
                        raise ValueError(f"SensorConfig.{k} must be (start, end) pairs with start < end, got {v!r}")
                continue
            if k == "imu_bias_steps":
                for st in v:
                    ok = (len(st) == 3 and np.isfinite(st[0]) and len(st[1]) == 3 and len(st[2]) == 3
                          and np.all(np.isfinite(st[1])) and np.all(np.isfinite(st[2])))
                    if not ok:
                        raise ValueError("SensorConfig.imu_bias_steps must be (t, (gx, gy, gz), (ax, ay, az)) "
                                         f"entries of finite numbers, got {v!r}")
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SensorConfig.{k} must be a number >= 0, got {v!r}")
        for k in ("imu_rate", "vio_rate", "camera_rate", "payload_radius"):
            if getattr(self, k) <= 0:
                raise ValueError(f"SensorConfig.{k} must be > 0, got {getattr(self, k)!r}")
        for k in ("camera_dropout", "camera_outlier_rate"):
            if getattr(self, k) >= 1:
                raise ValueError(f"SensorConfig.{k} must be < 1, got {getattr(self, k)!r}")

    def to_dict(self) -> dict:
        """The configuration as a dict (JSON-serialisable)."""
        return asdict(self)


@dataclass
class ImuSample:
    """One IMU sample: time [s], gyro [rad/s] and accelerometer [m/s^2] readings (body frame)."""

    t: float
    gyro: np.ndarray  # body rate + bias + noise [rad/s]
    accel: np.ndarray  # specific force in the body frame + bias + noise [m/s^2]


@dataclass
class VioSample:
    """One VIO sample: time [s], quadrotor position [m] and velocity [m/s] (world frame), attitude quaternion."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray


@dataclass
class CameraSample:
    """One payload detection: time [s] (capture plus latency), pixel centre and apparent radius
    [px], and the reconstructed camera-frame position [m]."""

    t: float
    pixel: np.ndarray  # (u, v) [px]
    radius_px: float
    x_c: np.ndarray  # reconstructed camera-frame payload position [m]


def _quat_mul(p, q):
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


class Sensors:
    """Measurements of the true state, drawn from one seeded generator."""

    def __init__(self, params: SystemParams = SystemParams(), config: SensorConfig = SensorConfig(),
                 intrinsics: CameraIntrinsics = CameraIntrinsics(), seed: int = 0):
        for name, v, kind in (("params", params, SystemParams), ("config", config, SensorConfig),
                              ("intrinsics", intrinsics, CameraIntrinsics)):
            if not isinstance(v, kind):
                raise ValueError(f"Sensors: {name} must be a {kind.__name__}, got {type(v).__name__}")
        seed = check_seed(seed, "Sensors: seed")
        self.params, self.config, self.intrinsics = params, config, intrinsics
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Reseed the generator and redraw the biases: the same measurements again."""
        c = self.config
        self.rng = np.random.default_rng(self.seed)
        # the gyro and accelerometer biases live in one array (b_g, b_a are views of it), so that a
        # sample updates and adds both with one numpy operation each
        self._b = np.empty(6)
        self._b[0:3] = self.rng.normal(0, c.gyro_bias, 3)
        self._b[3:6] = self.rng.normal(0, c.accel_bias, 3)
        self._noise_sd = np.repeat([c.gyro_noise, c.accel_noise], 3)
        self._pending: list[CameraSample] = []
        self._bias_steps = sorted(c.imu_bias_steps, key=lambda st: st[0])  # applied in time order
        self._steps_done = 0
        self.outliers = 0  # spurious detections delivered so far (fault injection)

    @property
    def b_g(self) -> np.ndarray:
        """The gyro bias now (3,) [rad/s] (a view: changing it changes the sensor)."""
        return self._b[0:3]

    @b_g.setter
    def b_g(self, value: ArrayLike) -> None:
        self._b[0:3] = value

    @property
    def b_a(self) -> np.ndarray:
        """The accelerometer bias now (3,) [m/s^2] (a view: changing it changes the sensor)."""
        return self._b[3:6]

    @b_a.setter
    def b_a(self, value: ArrayLike) -> None:
        self._b[3:6] = value

    def imu(self, t: float, x: np.ndarray, xdot: np.ndarray) -> ImuSample:
        """Gyro and accelerometer from the true state and its derivative (specific force
        R^T (a_Q + g e3))."""
        m = self.imu_vector(t, x, xdot)
        return ImuSample(t, m[0:3], m[3:6])

    def imu_vector(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        """The readings of :meth:`imu` as one array [gyro (3), accel (3)] (the estimator's hot
        path at the plant rate: no sample object)."""
        c = self.config
        # one draw of 12 standard normals: the same numbers, in the same order, as four
        # rng.normal(0, sigma, 3) calls (normal(0, s) is 0 + s * standard_normal)
        n = self.rng.standard_normal(12)
        self._b += 0.0 + c.bias_walk * n[0:6]
        steps = self._bias_steps
        while self._steps_done < len(steps) and t >= steps[self._steps_done][0]:
            _, dg, da = steps[self._steps_done]
            self._b[0:3] += np.asarray(dg, float)
            self._b[3:6] += np.asarray(da, float)
            self._steps_done += 1
        # R(q)^T (a_Q + g e3) on Python floats: R as quat_to_rot_np builds it (q normalised
        # first), without the small arrays that dominated a sample's cost
        w, qx, qy, qz = x[X.q].tolist()
        nq = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
        w, qx, qy, qz = w / nq, qx / nq, qy / nq, qz / nq
        ax, ay, az = xdot[X.vQ].tolist()
        ax, ay, az = ax + 0.0, ay + 0.0, az + self.params.g
        m = np.empty(6)
        m[0:3] = x[X.omega]
        m[3] = (1 - 2 * (qy * qy + qz * qz)) * ax + 2 * (qx * qy + w * qz) * ay + 2 * (qx * qz - w * qy) * az
        m[4] = 2 * (qx * qy - w * qz) * ax + (1 - 2 * (qx * qx + qz * qz)) * ay + 2 * (qy * qz + w * qx) * az
        m[5] = 2 * (qx * qz + w * qy) * ax + 2 * (qy * qz - w * qx) * ay + (1 - 2 * (qx * qx + qy * qy)) * az
        m += self._b
        m += 0.0 + self._noise_sd * n[6:12]
        return m

    def vio(self, t: float, x: np.ndarray) -> VioSample | None:
        """A VIO pose and velocity; None inside a dropout window."""
        c = self.config
        if any(a <= t < b for a, b in c.vio_dropouts):
            return None
        dphi = self.rng.normal(0, c.vio_attitude_noise, 3)
        ang = np.linalg.norm(dphi)
        dq = np.concatenate([[math.cos(ang / 2)], (math.sin(ang / 2) / ang if ang > 0 else 0.5) * dphi])
        q = _quat_mul(x[X.q], dq)
        return VioSample(t, x[X.xQ] + self.rng.normal(0, c.vio_position_noise, 3),
                         x[X.vQ] + self.rng.normal(0, c.vio_velocity_noise, 3), q / np.linalg.norm(q))

    def camera(self, t: float, x: np.ndarray) -> CameraSample | None:
        """A detection taken at t, delivered after the latency; None when the payload is out
        of view, in a blackout, or dropped. Returns the detection due now, if any."""
        c, K = self.config, self.intrinsics
        sample = None
        blacked = any(a <= t < b for a, b in c.blackouts)
        p = x[X.xLC]
        uv, inside = project(K, p)
        dropped = c.camera_dropout > 0 and self.rng.random() < c.camera_dropout
        if inside and not blacked and not dropped and p[2] > c.payload_radius:
            uv_m = uv + self.rng.normal(0, c.pixel_noise, 2)
            r_px = K.fx * c.payload_radius / p[2] + self.rng.normal(0, c.radius_noise)
            if r_px > 0.5:
                z = K.fx * c.payload_radius / r_px
                xc = np.array([(uv_m[0] - K.cx) / K.fx * z, (uv_m[1] - K.cy) / K.fy * z, z])
                sample = CameraSample(t + c.camera_latency, uv_m, r_px, xc)
        if c.camera_outlier_rate > 0 and self.rng.random() < c.camera_outlier_rate:
            # a spurious detection anywhere in the image, of any plausible size (glare, clutter)
            uv_m = np.array([self.rng.uniform(0, K.width), self.rng.uniform(0, K.height)])
            r_px = self.rng.uniform(4.0, 60.0)
            z = K.fx * c.payload_radius / r_px
            xc = np.array([(uv_m[0] - K.cx) / K.fx * z, (uv_m[1] - K.cy) / K.fy * z, z])
            sample = CameraSample(t + c.camera_latency, uv_m, r_px, xc)
            self.outliers += 1
        if sample is not None:
            self._pending.append(sample)
        due = [s for s in self._pending if s.t <= t + 1e-12]
        self._pending = [s for s in self._pending if s.t > t + 1e-12]
        return due[-1] if due else None
