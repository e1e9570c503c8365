"""Differential flatness: the reference must be a solution of the model."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eshpc import X, hybrid_dynamics
from eshpc.reference.flatness import flat_reference
from eshpc.verify.lagrangian import rotation_matrix
from eshpc.reference.trajectories import Hover, Lissajous, PointToPoint, StraightLine

TRAJS = [Lissajous(), Lissajous(peak_speed=3.5, yaw=0.7, ramp=0.0), StraightLine(), PointToPoint(), Hover()]


@pytest.mark.parametrize("traj", TRAJS, ids=lambda t: type(t).__name__)
def test_reference_satisfies_the_model(params, traj):
    """f(x_ref(t), u_ref(t), s=1) equals d/dt x_ref(t) at every sampled time."""
    ref = flat_reference(params, traj)
    f = hybrid_dynamics(params)
    for t in np.linspace(0, traj.duration, 97):
        r = ref.at(t)
        x = ref.state(t, r)
        xdot = np.asarray(f(x, r["u"], 1)).ravel()[:19]
        np.testing.assert_allclose(xdot, ref.rate(t, r), atol=1e-9)
        assert r["tension"] > 0
        np.testing.assert_allclose(np.linalg.norm(x[X.xL] - x[X.xQ]), params.l, rtol=1e-12)
        np.testing.assert_allclose(rotation_matrix(r["q_d"]), r["R_d"], atol=1e-12)


def test_derivatives_match_finite_differences(params):
    traj = Lissajous(peak_speed=3.0)
    ref = flat_reference(params, traj)
    h = 1e-5
    for t in (0.5, 2.3, 7.1):
        a, b = ref.at(t - h), ref.at(t + h)
        r = ref.at(t)
        np.testing.assert_allclose((b["x_L"] - a["x_L"]) / (2 * h), r["v_L"], atol=1e-7)
        np.testing.assert_allclose((b["a_Q"] - a["a_Q"]) / (2 * h), ((ref.at(t + 2 * h)["v_Q"] - 2 * r["v_Q"] + ref.at(t - 2 * h)["v_Q"]) / (4 * h * h)), atol=1e-2)
        np.testing.assert_allclose((b["omega_d"] - a["omega_d"]) / (2 * h), r["omega_dot_d"], atol=1e-5)


def test_open_loop_flat_inputs_recover_the_trajectory(params):
    """Feeding the flat inputs into the model from the reference's initial state
    retraces the trajectory (for a short while: the open loop is unstable)."""
    traj = Lissajous(peak_speed=1.5)
    ref = flat_reference(params, traj)
    f = hybrid_dynamics(params)
    x0 = ref.state(0.0)
    sol = solve_ivp(lambda t, x: np.asarray(f(x, ref.at(t)["u"], 1)).ravel(), (0, 1.5), x0,
                    rtol=1e-10, atol=1e-10, dense_output=True)
    for t in np.linspace(0, 1.5, 7):
        np.testing.assert_allclose(sol.sol(t)[X.xL], ref.at(t)["x_L"], atol=1e-5)
