"""The perception control barrier function of the paper's Section IV-F.

    h(x) = r_max^2 - x_L^C^T K x_L^C >= 0             (eq. barrier_function_perception)
    h-dot(x, u) >= -alpha h(x)                         (eq. barrier_set_condition_perception)

The paper's K is a fixed matrix; with the development code's K = diag(1, 1, 0) the safe set
{h >= 0} is a cylinder about the optical axis: it ignores the depth, so a payload behind
the lens or close to it (where a small lateral offset leaves the image) counts as safe.
This package's default barrier means visibility instead: the same ellipse, written in
normalised image coordinates (x_C / z_C, y_C / z_C) and multiplied by z_C^2 (z_C abs(z_C), so
the set lies in front of the lens),

    h(x) = r_max^2 z_C abs(z_C) / d^2 - kappa_x x_C^2 - kappa_y y_C^2,

a cone with its apex at the lens whose cross-section at the reference depth d = l - 0.075 m
(the hover depth) is the paper's ellipse. h >= 0 if and only if z_C >= 0 and the payload's
image lies in the ellipse that fills ``margin`` of the image's half-extents, at every depth.
z abs(z) has the continuous derivative 2 abs(z), so h is C^1 and the CBF row is well defined.
``PerceptionBarrier(depth=None)`` is the paper's literal cylinder (the development code's).

Shape: kappa_x / kappa_y = (720 / 1280)^2 (with square pixels), an ellipse 16/9 times wider
along the image's long axis (camera x = -body y).

Default rate alpha (:data:`ADMISSIBLE_ALPHA`): the barrier must admit the task. Along every
Table I reference the exact condition h-dot + alpha h >= 0 must hold, with margin, else a
controller that obeys the barrier has to leave the reference and is penalised by
construction. The rule: alpha is twice the largest rate any of the 20 Table I references
needs (:func:`required_alpha`), rounded up to the 1-2-5 series. The chapter *Perception*
computes it (7.5 1/s with the 3 s ramp-in, hence 20 1/s) and a test checks all 20 references.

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
from eshpc.state import NR

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike

    from eshpc.reference.flatness import FlatReference

__all__ = ["ADMISSIBLE_ALPHA", "PerceptionBarrier", "default_barrier", "reference_margins", "required_alpha", "barrier_functions", "barrier_expressions", "h_numpy", "visibility_regions",
           "safe_ellipse_pixels"]


#: the default CBF rate [1/s]: twice the largest rate a Table I reference needs, on the 1-2-5 series
ADMISSIBLE_ALPHA = 20.0


@dataclass(frozen=True)
class PerceptionBarrier:
    """h = r_max^2 z abs(z) / depth^2 - kappa_x x_C^2 - kappa_y y_C^2 (a visibility cone), or with
    ``depth=None`` the paper's literal h = r_max^2 - kappa_x x_C^2 - kappa_y y_C^2 (a cylinder);
    CBF rate ``alpha`` [1/s]."""

    r_max: float
    kappa_x: float
    kappa_y: float = 1.0
    alpha: float = ADMISSIBLE_ALPHA
    depth: float | None = None

    def __post_init__(self) -> None:
        positive_fields(self, ("r_max", "kappa_x", "kappa_y", "alpha"))
        if self.depth is not None:
            positive_fields(self, ("depth",))

    @property
    def K(self) -> np.ndarray:
        """The weight matrix K = diag(kappa_x, kappa_y, 0)."""
        return np.diag([self.kappa_x, self.kappa_y, 0.0])

    @property
    def semi_axes(self) -> tuple[float, float]:
        """Semi-axes [m] of the safe ellipse along camera x and y (at ``depth`` for the cone)."""
        return self.r_max / math.sqrt(self.kappa_x), self.r_max / math.sqrt(self.kappa_y)

    def semi_axes_at(self, depth: float) -> tuple[float, float]:
        """Semi-axes [m] of the safe set's cross-section at camera depth ``depth`` [m]."""
        a, b = self.semi_axes
        if self.depth is None:
            return a, b
        f = max(float(depth), 0.0) / self.depth
        return a * f, b * f

    def to_dict(self) -> dict:
        """The barrier's parameters as a JSON-serialisable dict."""
        return {"r_max": self.r_max, "kappa_x": self.kappa_x, "kappa_y": self.kappa_y, "alpha": self.alpha,
                "depth": self.depth}


def default_barrier(params: SystemParams = SystemParams(), intrinsics: CameraIntrinsics = CameraIntrinsics(),
                    margin: float = 0.8, alpha: float = ADMISSIBLE_ALPHA, cone: bool = True) -> PerceptionBarrier:
    """The barrier for the 1280 x 720 camera: aspect-ratio K, r_max at ``margin`` of the
    image's short half-extent at the hover depth d = ``l - |x^Q_C,z|``; with ``cone`` (default)
    the visibility cone through that ellipse, else the paper's cylinder."""
    if not 0 < margin <= 1:
        raise ValueError(f"margin must lie in (0, 1], got {margin!r}")
    depth = params.l - abs(float(params.camera_position[2]))
    half_y = depth * (intrinsics.height / 2) / intrinsics.fy  # metric half-extent along camera y
    half_x = depth * (intrinsics.width / 2) / intrinsics.fx
    kappa_x = (half_y / half_x) ** 2
    return PerceptionBarrier(r_max=margin * half_y, kappa_x=kappa_x, kappa_y=1.0, alpha=alpha,
                             depth=depth if cone else None)


def h_numpy(barrier: PerceptionBarrier, x_c: ArrayLike) -> np.ndarray:
    """h for camera-frame positions (..., 3)."""
    x_c = np.asarray(x_c, float)
    lateral = barrier.kappa_x * x_c[..., 0] ** 2 + barrier.kappa_y * x_c[..., 1] ** 2
    if barrier.depth is None:
        return barrier.r_max**2 - lateral
    z = x_c[..., 2]
    return barrier.r_max**2 * z * np.abs(z) / barrier.depth**2 - lateral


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
    # as h_numpy writes it; the numbers may be CasADi symbols (the MPC's parametric stage)
    lateral = barrier.kappa_x * xc[0] ** 2 + barrier.kappa_y * xc[1] ** 2
    if barrier.depth is None:
        h = barrier.r_max**2 - lateral
    else:
        h = barrier.r_max**2 * xc[2] * ca.fabs(xc[2]) / barrier.depth**2 - lateral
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
    a, b = barrier.semi_axes_at(depth)
    th = np.linspace(0, 2 * np.pi, n)
    pts = np.column_stack([a * np.cos(th), b * np.sin(th), np.full(n, depth)])
    return np.array([project(intrinsics, p)[0] for p in pts])


def reference_margins(barrier: PerceptionBarrier, reference: FlatReference, times: ArrayLike) -> dict:
    """The barrier along a flat reference, the taut-mode trajectory the controllers are asked
    to follow (state and input from differential flatness):

    * h (K,), cbf (K,) = h-dot + alpha h at the reference input (eq. barrier_set_condition_perception),
    * min_h, min_h_share = min h / r_max^2, min_cbf,
    * alpha_needed : the least alpha with h-dot + alpha h >= 0 at every time (inf if h <= 0
      somewhere h falls: no rate admits it).
    """
    times = np.asarray(times, float).reshape(-1)
    tab = reference.table(times)
    x = np.zeros((len(times), NX))
    x[:, :NR] = tab["r"]
    x[:, NR:] = tab["x_LC"]
    fns = barrier_functions(reference.params, barrier)
    K = len(times)
    h = np.asarray(fns["h"].map(K)(x.T)).ravel()
    hdot = np.asarray(fns["hdot"].map(K)(x.T, tab["u"].T, np.ones(K))).ravel()
    falling = hdot < 0
    if np.any(falling & (h <= 0)):
        need = math.inf
    else:
        need = float(np.max(-hdot[falling] / h[falling])) if falling.any() else 0.0
    cbf = hdot + barrier.alpha * h
    return {"t": times, "h": h, "cbf": cbf, "min_h": float(h.min()), "min_h_share": float(h.min() / barrier.r_max**2),
            "min_cbf": float(cbf.min()), "alpha_needed": need}


def required_alpha(barrier: PerceptionBarrier, references: Sequence[FlatReference], dt: float = 1 / 150) -> float:
    """The largest :func:`reference_margins` ``alpha_needed`` over ``references`` (sampled every
    ``dt`` over each trajectory's duration)."""
    return max(reference_margins(barrier, r, np.arange(0.0, r.trajectory.duration, dt))["alpha_needed"]
               for r in references)
