"""The perception control barrier function of the paper's Section IV-F.

    h(x) = r_max^2 - x_L^C^T K x_L^C >= 0             (eq. barrier_function_perception)
    h-dot(x, u) >= -alpha h(x)                         (eq. barrier_set_condition_perception)

K is diagonal, K = diag(kappa_x, kappa_y, 0): it weighs the payload's lateral offset in
the camera frame and not its depth, like the development code's diag(1, 1, 0), and it is
shaped by the image's aspect ratio, kappa_x / kappa_y = (720 / 1280)^2, so the safe set is
an ellipse 16/9 times wider along the image's long axis (camera x = -body y). The paper
writes K > 0; with a zero depth entry K is only positive semi-definite, which is what a
lateral-offset barrier needs (a depth term would penalise the cable length).

r_max is chosen so that, at the hover depth d = l - 0.075 m, the safe ellipse fills
``margin`` (default 80 %) of the image's half-extents.

Note on relative degree: x_L^C-dot depends on velocities and omega but not on u, so
h-dot does not depend on u either. In the MPC the condition at node k+1 is what the input
at node k can influence.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from eshpc.model.camera import CameraIntrinsics, project
from eshpc.model.dynamics import dynamics_expr
from eshpc.params import SystemParams
from eshpc.state import NU, NX, X
from eshpc.validate import positive_fields

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike

__all__ = ["PerceptionBarrier", "default_barrier", "barrier_functions", "barrier_expressions", "h_numpy", "visibility_regions",
           "safe_ellipse_pixels"]


@dataclass(frozen=True)
class PerceptionBarrier:
    """h = r_max^2 - kappa_x x_C^2 - kappa_y y_C^2, with the CBF rate ``alpha`` [1/s]
    (the development code's monitor used alpha = 1)."""

    r_max: float
    kappa_x: float
    kappa_y: float = 1.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        positive_fields(self, ("r_max", "kappa_x", "kappa_y", "alpha"))

    @property
    def K(self) -> np.ndarray:
        """The weight matrix K = diag(kappa_x, kappa_y, 0)."""
        return np.diag([self.kappa_x, self.kappa_y, 0.0])

    @property
    def semi_axes(self) -> tuple[float, float]:
        """Semi-axes [m] of the safe ellipse along camera x and y."""
        return self.r_max / math.sqrt(self.kappa_x), self.r_max / math.sqrt(self.kappa_y)

    def to_dict(self) -> dict:
        """The barrier's parameters as a JSON-serialisable dict."""
        return {"r_max": self.r_max, "kappa_x": self.kappa_x, "kappa_y": self.kappa_y, "alpha": self.alpha}


def default_barrier(params: SystemParams = SystemParams(), intrinsics: CameraIntrinsics = CameraIntrinsics(),
                    margin: float = 0.8, alpha: float = 1.0) -> PerceptionBarrier:
    """The barrier for the 1280 x 720 camera: aspect-ratio K, r_max at ``margin`` of the
    image's short half-extent at the hover depth ``l - |x^Q_C,z|``."""
    if not 0 < margin <= 1:
        raise ValueError(f"margin must lie in (0, 1], got {margin!r}")
    depth = params.l - abs(float(params.camera_position[2]))
    half_y = depth * (intrinsics.height / 2) / intrinsics.fy  # metric half-extent along camera y
    half_x = depth * (intrinsics.width / 2) / intrinsics.fx
    kappa_x = (half_y / half_x) ** 2
    return PerceptionBarrier(r_max=margin * half_y, kappa_x=kappa_x, kappa_y=1.0, alpha=alpha)


def h_numpy(barrier: PerceptionBarrier, x_c: ArrayLike) -> np.ndarray:
    """h for camera-frame positions (..., 3)."""
    x_c = np.asarray(x_c, float)
    return barrier.r_max**2 - barrier.kappa_x * x_c[..., 0] ** 2 - barrier.kappa_y * x_c[..., 1] ** 2


@functools.lru_cache(maxsize=16)
def barrier_functions(params: SystemParams, barrier: PerceptionBarrier) -> dict:
    """CasADi Functions ``h(x)``, ``hdot(x, u, s)`` (Lie derivative through the hybrid
    model) and ``cbf(x, u, s)`` = h-dot + alpha h (>= 0 required)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    s = ca.SX.sym("s")
    e = barrier_expressions(params, barrier, x, u, s)
    return {
        "h": ca.Function("h", [x], [e["h"]], ["x"], ["h"]),
        "hdot": ca.Function("hdot", [x, u, s], [e["hdot"]], ["x", "u", "s"], ["hdot"]),
        "cbf": ca.Function("cbf", [x, u, s], [e["cbf"]], ["x", "u", "s"], ["cbf"]),
    }


def barrier_expressions(params: SystemParams, barrier: PerceptionBarrier, x: ca.SX, u: ca.SX, s: ca.SX | float,
                        xdot: ca.SX | None = None) -> dict:
    """h(x) (eq. barrier_function_perception), its Lie derivative h-dot through the hybrid model
    and the CBF row h-dot + alpha h (>= 0 required, eq. barrier_set_condition_perception) as
    CasADi expressions; ``xdot`` reuses a model expression the caller already built."""
    xc = x[X.xLC]
    h = barrier.r_max**2 - ca.dot(xc, ca.mtimes(ca.DM(barrier.K), xc))
    xdot = dynamics_expr(params, x, u, s) if xdot is None else xdot
    hdot = ca.mtimes(ca.jacobian(h, x), xdot)
    return {"h": h, "hdot": hdot, "cbf": hdot + barrier.alpha * h}


def visibility_regions(barrier: PerceptionBarrier, intrinsics: CameraIntrinsics = CameraIntrinsics(),
                       depths: Sequence[float] = (0.2, 0.48), lateral: float = 0.8, n: int = 200_000,
                       seed: int = 0) -> dict:
    """Share of camera-frame positions (uniform in a box of +-``lateral`` m and ``depths``)
    that are visible, safe (h >= 0), visible but unsafe and safe but invisible."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-lateral, lateral, n), rng.uniform(-lateral, lateral, n),
                           rng.uniform(depths[0], depths[1], n)])
    u = intrinsics.fx * pts[:, 0] / pts[:, 2] + intrinsics.cx
    v = intrinsics.fy * pts[:, 1] / pts[:, 2] + intrinsics.cy
    vis = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    safe = h_numpy(barrier, pts) >= 0
    return {"points": pts, "visible": vis, "safe": safe,
            "visible_share": float(vis.mean()), "safe_share": float(safe.mean()),
            "visible_but_unsafe": float((vis & ~safe).sum() / max(vis.sum(), 1)),
            "safe_but_invisible": float((safe & ~vis).sum() / max(safe.sum(), 1))}


def safe_ellipse_pixels(barrier: PerceptionBarrier, depth: float,
                        intrinsics: CameraIntrinsics = CameraIntrinsics(), n: int = 200) -> np.ndarray:
    """Pixel coordinates (n, 2) of the boundary h = 0 at a given depth."""
    a, b = barrier.semi_axes
    th = np.linspace(0, 2 * np.pi, n)
    pts = np.column_stack([a * np.cos(th), b * np.sin(th), np.full(n, depth)])
    return np.array([project(intrinsics, p)[0] for p in pts])
