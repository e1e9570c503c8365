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
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["CameraIntrinsics", "project", "render_payload_image"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics [px]; image x (columns, ``width``) is the long axis."""

    width: int = 1280
    height: int = 720
    fx: float = 500.0
    fy: float = 500.0
    cx: float = 640.0
    cy: float = 360.0

    def __post_init__(self) -> None:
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


def project(intrinsics: CameraIntrinsics, p_c: ArrayLike) -> tuple[np.ndarray, bool]:
    """Pixel (u, v) of a camera-frame point and whether it lies in the image
    (in front of the camera and inside [0, width) x [0, height))."""
    p = np.asarray(p_c, dtype=float).reshape(3)
    if p[2] <= 0:
        return np.array([np.nan, np.nan]), False
    uv = np.array([intrinsics.fx * p[0] / p[2] + intrinsics.cx, intrinsics.fy * p[1] / p[2] + intrinsics.cy])
    inside = bool(0 <= uv[0] < intrinsics.width and 0 <= uv[1] < intrinsics.height)
    return uv, inside


def render_payload_image(intrinsics: CameraIntrinsics, p_c: ArrayLike, radius: float = 0.03,
                         scale: int = 4) -> np.ndarray:
    """A synthetic grey-level image (height/scale x width/scale) of the payload, a sphere of
    ``radius`` [m] at camera-frame position ``p_c``, seen by the downward camera: floor
    texture at mid grey, the payload a dark shaded disk of its projected size. Returns
    values in [0, 1]; an empty floor if the payload is behind the camera."""
    if not (isinstance(scale, int) and scale >= 1):
        raise ValueError(f"scale must be a whole number >= 1, got {scale!r}")
    h, w = intrinsics.height // scale, intrinsics.width // scale
    vv, uu = np.mgrid[0:h, 0:w]
    img = 0.75 + 0.05 * ((uu // 20 + vv // 20) % 2)  # a checker floor, so motion is visible
    p = np.asarray(p_c, dtype=float).reshape(3)
    if p[2] <= radius:
        return img
    (u, v), _ = project(intrinsics, p)
    rpix = intrinsics.fx * radius / p[2] / scale
    d2 = (uu - u / scale) ** 2 + (vv - v / scale) ** 2
    disk = d2 <= rpix**2
    shade = 0.15 + 0.25 * np.sqrt(np.clip(d2 / max(rpix**2, 1e-12), 0, 1))
    img[disk] = shade[disk]
    return img
