"""The downward camera: pinhole intrinsics for the paper's 1280 x 720 image.

The paper gives the resolution (Section VI-C2) but no intrinsics. The default
focal length fx = fy = 500 px gives a 104 deg x 72 deg field of view, a wide-angle
lens of the kind such platforms carry so that a payload swinging under the vehicle
stays in view; with it the development code's r_max = 0.30 m circle at the hover
depth l - 0.075 = 0.406 m reaches 36.5 deg off-axis, just at the image's short-side
edge (35.8 deg), and well inside its long side (52 deg). The perception chapter
works with these numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraIntrinsics", "project"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics [px]; image x (columns, ``width``) is the long axis."""

    width: int = 1280
    height: int = 720
    fx: float = 500.0
    fy: float = 500.0
    cx: float = 640.0
    cy: float = 360.0

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"CameraIntrinsics.{name} must be a positive whole number of pixels, got {v!r}")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CameraIntrinsics.{name} must be > 0 px, got {v!r}")
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"CameraIntrinsics.{name} must be finite, got {v!r}")

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view [deg] for a centred principal point."""
        return (math.degrees(2 * math.atan(self.width / 2 / self.fx)),
                math.degrees(2 * math.atan(self.height / 2 / self.fy)))


def project(intrinsics: CameraIntrinsics, p_c) -> tuple[np.ndarray, bool]:
    """Pixel (u, v) of a camera-frame point and whether it lies in the image
    (in front of the camera and inside [0, width) x [0, height))."""
    p = np.asarray(p_c, dtype=float).reshape(3)
    if p[2] <= 0:
        return np.array([np.nan, np.nan]), False
    uv = np.array([intrinsics.fx * p[0] / p[2] + intrinsics.cx, intrinsics.fy * p[1] / p[2] + intrinsics.cy])
    inside = bool(0 <= uv[0] < intrinsics.width and 0 <= uv[1] < intrinsics.height)
    return uv, inside
