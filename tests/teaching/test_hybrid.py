"""The ball on a string (eshpc.teaching.hybrid) against its closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from eshpc.teaching import hybrid


def test_ball_on_a_string_slackens_where_the_closed_form_says_and_loses_only_at_the_catch():
    g, l, m = 9.81, 1.0, 1.0
    for cos_s in (-0.5, -0.2):  # choose the slack angle, start with the speed that reaches it
        w0 = np.sqrt(g / l * (2.0 - 3.0 * cos_s))  # T = 0 where l w^2 + g cos = 0, w^2 from energy
        b = hybrid.ball_on_a_string(w0, l=l, m=m, g=g, duration=2.5)
        assert np.cos(b.theta_slack) == pytest.approx(cos_s, abs=1e-3)
        E = b.energy(m, g)
        i_s, i_c = np.searchsorted(b.t, b.t_slack), np.searchsorted(b.t, b.t_catch)
        assert np.ptp(E[:i_s]) < 1e-9 and np.ptp(E[i_s:i_c]) < 1e-9 and np.ptp(E[i_c:]) < 1e-9
        # the catch removes exactly the radial kinetic energy, and the ball is back on the circle
        assert E[i_c - 1] - E[i_c] == pytest.approx(0.5 * m * b.catch_radial_speed ** 2, rel=1e-6)
        assert np.abs(np.linalg.norm(b.r[b.mode == 1], axis=1) - l).max() < 1e-12
        assert (b.tension[b.mode == 0] == 0).all() and (b.tension >= 0).all()
    with pytest.raises(ValueError, match="positive"):
        hybrid.ball_on_a_string(-1.0)
