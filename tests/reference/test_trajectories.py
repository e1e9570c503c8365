"""The payload trajectories: peak speeds, ramps, rest-to-rest moves and validation."""

import numpy as np
import pytest

from eshpc import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous, PointToPoint, StraightLine, smoothstep, trajectory_from_name


def test_lissajous_peak_speed_and_ramp():
    tr = Lissajous(peak_speed=2.4, ramp=0.0)
    ref = flat_reference(SystemParams(), tr)
    assert np.linalg.norm(ref.at(0.0)["v_L"]) == pytest.approx(2.4, rel=1e-12)
    speeds = [np.linalg.norm(ref.at(t)["v_L"]) for t in np.linspace(0, 10, 2001)]
    assert max(speeds) == pytest.approx(2.4, rel=1e-4)
    ramped = flat_reference(SystemParams(), Lissajous(peak_speed=2.4, ramp=2.0))
    assert np.linalg.norm(ramped.at(0.0)["v_L"]) == 0.0


def test_point_to_point_is_rest_to_rest(params):
    tr = PointToPoint(distance=1.5, move_time=1.5, t0=1.0)
    ref = flat_reference(params, tr)
    assert np.allclose(ref.at(0.5)["v_L"], 0) and np.allclose(ref.at(3.0)["v_L"], 0)
    np.testing.assert_allclose(ref.at(3.0)["x_L"] - ref.at(0.0)["x_L"], [1.5, 0, 0], atol=1e-12)
    s = [float(smoothstep(x)) for x in (-1, 0, 0.5, 1, 2)]
    assert s == [0, 0, pytest.approx(0.5), 1, 1]


def test_bad_trajectories():
    with pytest.raises(ValueError, match="peak_speed"):
        Lissajous(peak_speed=-1)
    with pytest.raises(ValueError, match="lower max_speed"):
        StraightLine(length=1.0, max_speed=3.0)
    with pytest.raises(ValueError, match="valid: lissajous"):
        trajectory_from_name("circle")
