"""The geometric payload controller: tracking a Lissajous figure and recovering from a drop
(slack cable, impact) to hover."""

import numpy as np
import pytest

import eshpc
from eshpc import X
from eshpc.reference.flatness import flat_reference
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.reference.trajectories import Lissajous


@pytest.mark.slow
def test_geometric_controller_tracks_lissajous(params):
    ref = flat_reference(params, Lissajous(peak_speed=2.4, duration=8.0))
    rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 8.0)
    err = np.linalg.norm(rec.x[:, X.xL] - np.array([ref.at(t)["x_L"] for t in rec.t]), axis=1)
    assert err.max() < 0.01 and not rec.metadata["diverged"]


def test_geometric_controller_recovers_from_a_drop(params):
    from eshpc.reference.trajectories import Hover
    ref = flat_reference(params, Hover(position=(0, 0, 1 - params.l)))
    x0 = eshpc.drop_state(params, drop=0.3)
    rec = eshpc.simulate(GeometricPayloadController(params, ref), x0, 6.0)
    assert len(rec.impacts()) >= 1 and rec.s[-1] == 1
    err = np.linalg.norm(rec.x[-1, X.xL] - ref.at(6.0)["x_L"])
    assert err < 0.02
