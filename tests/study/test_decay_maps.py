"""eshpc.study.decay_maps: phase shares, the sampled guaranteed level, the swing grid."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from eshpc.control.lyapunov import DecayMargin
from eshpc.study.decay_maps import guaranteed_level, phase_shares, swing_grid


def _margins(margin, V):
    margin, V = np.asarray(margin, float), np.asarray(V, float)
    return DecayMargin(margin=margin, thrusts=np.zeros((len(margin), 4)), V=V, demanded=np.zeros(len(margin)))


def test_the_guaranteed_level_is_the_least_V_where_the_condition_fails():
    m = _margins([-1.0, 0.5, -0.2, 2.0, 0.0], [0.1, 0.9, 1.5, 0.4, 3.0])
    assert guaranteed_level(m) == 0.4  # below it every sample is achievable (0.1 only); 0.0 counts as achievable
    assert guaranteed_level(_margins([-1.0, 0.0], [1.0, 2.0])) == math.inf


def test_phase_shares_split_at_the_push():
    rec = SimpleNamespace(t=np.arange(10) * 0.5)  # 0 .. 4.5 s
    m = _margins([-1, -1, 1, -1, 1, 1, -1, -1, -1, 1], np.zeros(10))
    ps = phase_shares(rec, m, (1.0, 2.0))  # before: t < 1 (2), during: 1 <= t < 2 (2), after (6)
    assert ps.counts == (2, 2, 6)
    assert (ps.before, ps.during, ps.after) == (1.0, 0.5, pytest.approx(0.5))


def test_the_swing_grid_is_zero_on_the_reference_and_refuses_bad_settings():
    g = swing_grid([0.0, 20.0], [0.0, 90.0], gamma=1.0, mode=1)
    assert g.margin.shape == (2, 2) and abs(g.margin[0, 0]) < 1e-9 and g.V[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert g.V[1, 1] > g.V[1, 0] > 0  # a swing moving away has more energy than one at rest
    with pytest.raises(ValueError, match="mode"):
        swing_grid([0.0], [0.0], mode=2)
    with pytest.raises(ValueError, match="slack_length"):
        swing_grid([0.0], [0.0], mode=0, slack_length=1.2)


def test_the_grid_about_a_moving_reference_starts_on_it():
    from eshpc.params import SystemParams
    from eshpc.reference.flatness import flat_reference
    from eshpc.reference.trajectories import Lissajous

    ref = flat_reference(SystemParams(), Lissajous(peak_speed=2.4, duration=10.0))
    g = swing_grid([0.0, 25.0], [0.0, -80.0], gamma=1.0, reference=ref, t=4.0)
    assert abs(g.margin[0, 0]) < 1e-9 and g.V[0, 0] < 1e-20  # the reference itself: nothing demanded
    assert (g.V[1] > 0).all() and g.V[0, 1] > 0


def test_grid_level_and_the_at_rest_swing_it_contains():
    from eshpc.study.decay_maps import SwingGrid, at_rest_swing_deg, grid_level
    angles = np.array([-20.0, -10.0, 10.0, 20.0, 30.0])
    rates = np.array([-5.0, 0.0, 5.0])
    V = np.array([[4.0, 4.0, 4.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [4.0, 3.0, 4.0], [9.0, 9.0, 9.0]])
    margin = -np.ones_like(V)
    margin[3, 2] = 0.5  # fails at V = 4
    G = SwingGrid(angles, rates, margin, V, 1, 1.0)
    assert grid_level(G) == 4.0
    # at zero rate, by |angle|: V 1, 1 (+-10 deg), 4, 3 (+-20 deg), 9 (30 deg)
    assert at_rest_swing_deg(G, 4.0) == 10.0  # the -20 deg state has V = 4, not below
    assert at_rest_swing_deg(G, 4.5) == 20.0
    assert at_rest_swing_deg(G, 10.0) == 30.0
    assert at_rest_swing_deg(G, 0.5) == 0.0
    assert grid_level(SwingGrid(angles, rates, -np.ones_like(V), V, 1, 1.0)) == math.inf
