"""The perception barrier: it fits the image, its h-dot integrates to h along a flight, and
the visibility regions are consistent."""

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
    assert np.abs(dh).max() > 1e-3
    assert np.abs(dh - trap)[keep].max() < 1e-3 * np.abs(dh).max()


def test_visibility_regions_are_consistent():
    b = default_barrier()
    r = visibility_regions(b, depths=(0.406, 0.406 + 1e-9), n=20000)
    assert r["safe_but_invisible"] == 0.0  # at the design depth the safe set lies inside the image
    r2 = visibility_regions(b, depths=(0.15, 0.2), n=20000)
    assert r2["safe_but_invisible"] > 0.1  # a payload much closer than designed can be safe yet out of view
    with pytest.raises(ValueError, match="r_max"):
        PerceptionBarrier(r_max=0, kappa_x=0.3)
    assert h_numpy(b, [0, 0, 0.4]) == pytest.approx(b.r_max**2)
