"""The perception barrier: it fits the image, its h-dot integrates to h along a flight, and
the visibility regions are consistent."""

from dataclasses import replace

import numpy as np
import pytest

import eshpc
from eshpc.model.camera import CameraIntrinsics, project
from eshpc.reference.flatness import flat_reference
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.control.perception import PerceptionBarrier, barrier_functions, default_barrier, h_numpy, visibility_regions
from eshpc.reference.trajectories import Lissajous


def test_default_barrier_fits_the_image(params):
    b = default_barrier(params)
    cam = CameraIntrinsics()
    depth = params.l - 0.075
    a, c = b.semi_axes
    assert a / c == pytest.approx(1280 / 720)
    # the ellipse's extreme points project inside the image, at 80 % of the half-extents
    (u, v), inside = project(cam, [a, 0, depth])
    assert inside and (u - 640) / 640 == pytest.approx(0.8)
    (u, v), inside = project(cam, [0, c, depth])
    assert inside and (v - 360) / 360 == pytest.approx(0.8)
    x = eshpc.hover_state(params)
    assert float(barrier_functions(params, b)["h"](x)) == pytest.approx(b.r_max**2)


def test_hdot_matches_finite_differences_along_a_flight(params):
    b = default_barrier(params)
    F = barrier_functions(params, b)
    ref = flat_reference(params, Lissajous(peak_speed=3.0, duration=6.0))
    plant = eshpc.Plant(params, disturbances=[eshpc.StepForce(0.6, (0, 1, 0), start=3.0, duration=0.5)])
    rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 6.0, plant=plant)
    h = np.array([float(F["h"](x)) for x in rec.x])
    hdot = np.array([float(F["hdot"](x, u, s)) for x, u, s in zip(rec.x, rec.u, rec.s)])
    # each step's change of h against the trapezoid integral of h-dot over it
    dh = np.diff(h)
    trap = 0.5 * (hdot[1:] + hdot[:-1]) * np.diff(rec.t)
    keep = np.ones(len(dh), bool)
    for e in rec.impacts() + [ev for ev in rec.events if ev["kind"] in ("slack", "taut")]:
        keep &= np.abs(rec.t[:-1] - e["t"]) > 0.01  # h-dot jumps at impacts
    assert np.abs(dh).max() > 2e-4  # h moves: the comparison is not vacuous
    assert np.abs(dh - trap)[keep].max() < 1e-3 * np.abs(dh).max()


def test_the_default_safe_set_is_visibility_at_every_depth_and_the_cylinder_is_not():
    b = default_barrier()
    assert b.depth == pytest.approx(0.406)
    for depths in ((0.406, 0.406 + 1e-9), (0.15, 0.2), (0.02, 0.6)):
        r = visibility_regions(b, depths=depths, n=20000)
        assert r["safe_share"] > 0.01 and r["safe_but_invisible"] == 0.0  # safe implies in the image
    cyl = default_barrier(cone=False)
    assert visibility_regions(cyl, depths=(0.406, 0.406 + 1e-9), n=20000)["safe_but_invisible"] == 0.0
    assert visibility_regions(cyl, depths=(0.15, 0.2), n=20000)["safe_but_invisible"] > 0.1  # close: safe, unseen
    behind = [0.0, 0.0, -0.3]  # on the optical axis, behind the lens
    assert h_numpy(b, behind) < 0 < h_numpy(cyl, behind)
    with pytest.raises(ValueError, match="r_max"):
        PerceptionBarrier(r_max=0, kappa_x=0.3)
    with pytest.raises(ValueError, match="depth"):
        PerceptionBarrier(r_max=0.2, kappa_x=0.3, depth=-1.0)
    assert h_numpy(b, [0, 0, 0.406]) == pytest.approx(b.r_max**2)


def _pixel_ellipse_h(b, cam, p):
    """h recomputed from the pinhole image: the point's normalised image offset inside the
    ellipse that fills 80 % of the half-extents, scaled back by (z r_max / d)^2 (independent of
    the package's formula; z > 0 only)."""
    (u, v), _ = project(cam, p)
    eu, ev = (u - cam.cx) / (0.8 * cam.width / 2), (v - cam.cy) / (0.8 * cam.height / 2)
    return (b.r_max * p[2] / b.depth) ** 2 * (1.0 - eu**2 - ev**2)


def test_the_cone_barrier_is_the_image_ellipse_in_front_of_the_lens(params):
    b, cam = default_barrier(params), CameraIntrinsics()
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.5, 0.5, 200), rng.uniform(0.05, 0.8, 200)])
    np.testing.assert_allclose(h_numpy(b, pts), [_pixel_ellipse_h(b, cam, p) for p in pts], rtol=1e-9, atol=1e-12)


def test_every_table1_reference_is_admissible_under_the_default_barrier(params):
    """The 20 Table I Lissajous references (1.5-3.5 m/s, 12 s, ramp-in included) keep h at or
    above half its hover value and satisfy h-dot + (alpha / 2) h >= 0 at all times: the task
    is inside the safe set with a factor-two margin on the rate."""
    from eshpc.control.perception import ADMISSIBLE_ALPHA, reference_margins, required_alpha
    from eshpc.study.flights import make_trajectory

    b = default_barrier(params)
    refs = [flat_reference(params, make_trajectory("lissajous", float(v), 12.0)) for v in np.linspace(1.5, 3.5, 20)]
    t = np.arange(0.0, 12.0, 1 / 150)
    half = replace(b, alpha=b.alpha / 2)
    for r in refs:
        m = reference_margins(half, r, t)
        assert m["min_h_share"] >= 0.5, r.trajectory.peak_speed
        assert m["min_cbf"] >= 0.0, r.trajectory.peak_speed
    need = required_alpha(b, refs)
    series = [c * 10.0**e for e in range(-1, 4) for c in (1, 2, 5)]
    assert ADMISSIBLE_ALPHA == min(a for a in series if a >= 2 * need)  # the stated rule
    # the development code's rate (alpha = 1) does not admit the fast references
    slow = replace(b, alpha=1.0)
    assert min(reference_margins(slow, r, t)["min_cbf"] for r in refs) < 0
