"""The pinhole camera against hand computations with its intrinsics."""

import math

import numpy as np
import pytest

from eshpc.model.camera import CameraIntrinsics, project, render_payload_image


def test_projection_is_the_pinhole_formula():
    cam = CameraIntrinsics()  # fx = fy = 500 px, principal point (640, 360)
    (u, v), inside = project(cam, [0.1, -0.05, 0.4])
    assert (u, v) == (pytest.approx(500 * 0.1 / 0.4 + 640), pytest.approx(500 * -0.05 / 0.4 + 360))
    assert (u, v) == (pytest.approx(765.0), pytest.approx(297.5)) and inside
    odd = CameraIntrinsics(width=200, height=100, fx=400.0, fy=300.0, cx=90.0, cy=40.0)
    (u, v), inside = project(odd, np.array([[-0.02], [0.03], [0.5]]))  # any shape with 3 numbers
    assert (u, v) == (pytest.approx(400 * -0.02 / 0.5 + 90), pytest.approx(300 * 0.03 / 0.5 + 40)) and inside
    (u, v), _ = project(cam, [0.0, 0.0, 2.0])
    assert (u, v) == (640.0, 360.0)  # the optical axis meets the principal point


def test_inside_is_the_half_open_image_rectangle():
    cam = CameraIntrinsics()
    z = 0.5
    # u = fx x / z + cx: x = (u - cx) z / fx puts the point on column u
    on_left = [(0 - 640) * z / 500, 0.0, z]
    on_right = [(1280 - 640) * z / 500, 0.0, z]
    just_in = [(1279.9 - 640) * z / 500, (719.9 - 360) * z / 500, z]
    below = [0.0, (720 - 360) * z / 500, z]
    assert project(cam, on_left)[1] and project(cam, just_in)[1]
    (u, _), inside = project(cam, on_right)
    assert u == pytest.approx(1280) and not inside
    assert not project(cam, below)[1]
    (u, v), inside = project(cam, [3.0, -2.0, 0.5])  # far outside, but in front: finite pixel, not inside
    assert np.isfinite([u, v]).all() and not inside


@pytest.mark.parametrize("z", [0.0, -1e-9, -0.4])
def test_points_behind_or_on_the_lens_plane_are_not_seen(z):
    """The module's rule: a point with z <= 0 has no pixel (NaN, NaN) and is not in the image."""
    uv, inside = project(CameraIntrinsics(), [0.01, 0.01, z])
    assert np.isnan(uv).all() and uv.shape == (2,) and inside is False


def test_field_of_view_from_the_intrinsics():
    h, v = CameraIntrinsics().fov_deg
    assert h == pytest.approx(2 * math.degrees(math.atan(640 / 500)))  # 104.0 deg
    assert v == pytest.approx(2 * math.degrees(math.atan(360 / 500)))  # 71.5 deg
    assert round(h) == 104 and round(v) == 72  # the module's stated 104 deg x 72 deg


@pytest.mark.parametrize("field,value", [("width", 0), ("height", 72.5), ("fx", 0.0), ("fy", -500.0),
                                         ("fx", float("nan")), ("cx", float("inf")), ("cy", "centre")])
def test_bad_intrinsics_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"CameraIntrinsics.{field}"):
        CameraIntrinsics(**{field: value})


def test_rendered_payload_is_a_disk_of_its_projected_size():
    cam = CameraIntrinsics()
    scale, radius, p = 4, 0.03, np.array([0.05, -0.02, 0.406])
    img = render_payload_image(cam, p, radius=radius, scale=scale)
    assert img.shape == (720 // scale, 1280 // scale) and img.min() >= 0 and img.max() <= 1
    # centre and radius on the downscaled grid, by hand
    uc, vc = (500 * p[0] / p[2] + 640) / scale, (500 * p[1] / p[2] + 360) / scale
    r = 500 * radius / p[2] / scale  # 9.2 px
    dark = img < 0.5  # the floor is 0.75 or 0.80, the disk 0.15 to 0.40
    assert dark.sum() == pytest.approx(math.pi * r**2, rel=0.1)
    rows, cols = np.nonzero(dark)
    assert cols.mean() == pytest.approx(uc, abs=0.6) and rows.mean() == pytest.approx(vc, abs=0.6)
    assert np.hypot(cols - uc, rows - vc).max() <= r + 1e-9
    assert img[int(round(vc)), int(round(uc))] == pytest.approx(0.15, abs=0.03)  # darkest at the centre


def test_payload_behind_the_camera_leaves_an_empty_floor():
    img = render_payload_image(CameraIntrinsics(), [0.0, 0.0, -0.4])
    assert img.min() >= 0.75
    with pytest.raises(ValueError, match="scale"):
        render_payload_image(CameraIntrinsics(), [0, 0, 0.4], scale=0)
