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


def test_curves_of_one_family_share_one_compiled_library(params, tmp_path, monkeypatch):
    """Table I's Lissajous speeds (and other centres and amplitudes) are one compiled library,
    fed each curve's numbers; a ramp of zero is another form, hence another library. The
    compiled table equals the interpreted at() bit for bit, and the family function (numbers as
    inputs) equals the curve written with its numbers folded in as constants (another CasADi
    expression of the same curve) to rounding."""
    from eshpc.reference import flatness

    monkeypatch.setenv("ESHPC_CACHE", str(tmp_path))
    flatness._compiled_reference.cache_clear()
    curves = [Lissajous(peak_speed=v, duration=6.0) for v in (1.5, 2.5, 3.5)]
    curves.append(Lissajous(peak_speed=2.0, amplitude=0.8, center=(0.3, -0.2, 1.2), yaw=0.4, ramp=2.0))
    times = np.linspace(0.0, 6.0, 301)
    for traj in curves:
        ref = flat_reference(params, traj)
        tab = ref.table(times)
        for k in (0, 77, 200, 300):
            r = ref.at(times[k])
            assert tab["u"][k].tobytes() == r["u"].tobytes()
            assert tab["r"][k, 6:9].tobytes() == r["x_Q"].tobytes()
        folded = flatness._curve_function(params, traj)  # t alone, the numbers as constants
        want = np.asarray(folded.map(len(times))(times[None, :])[folded.name_out().index("tau_d")]).T
        np.testing.assert_allclose(tab["u"][:, 1:], want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert len(list(tmp_path.glob("flat_reference_family_*.so"))) == 1
    flat_reference(params, Lissajous(peak_speed=2.5, ramp=0.0)).table(times)
    assert len(list(tmp_path.glob("flat_reference_family_*.so"))) == 2
    assert len(list(tmp_path.glob("*.so"))) == 2  # and no library of a single curve
    flatness._compiled_reference.cache_clear()


def test_a_trajectory_written_only_as_expr_gets_its_own_function(params):
    """A user's Trajectory with nothing but expr(t) (no numbers): compiled per curve, and the
    same reference as the built-in curve it copies, to rounding; a subclass of a built-in one
    that redefines expr(t) is flown on its own curve."""
    from dataclasses import dataclass

    from eshpc.reference.trajectories import Trajectory

    @dataclass(frozen=True)
    class Copied(Trajectory):
        duration: float = 6.0

        def expr(self, t):
            return Lissajous(peak_speed=2.7).expr(t)

    assert Copied().numbers() is None and Lissajous().numbers() is not None

    @dataclass(frozen=True)
    class Slower(Lissajous):  # inherits numbers() and expr_with, redefines the curve
        def expr(self, t):
            return Lissajous(peak_speed=2.7).expr(t)

    # its own expr counts, not the Lissajous family's: the same reference as Copied's
    slower = flat_reference(params, Slower(peak_speed=1.0)).table(np.linspace(0.0, 6.0, 181))
    np.testing.assert_array_equal(slower["u"], flat_reference(params, Copied()).table(np.linspace(0.0, 6.0, 181))["u"])
    times = np.linspace(0.0, 6.0, 181)
    mine = flat_reference(params, Copied()).table(times)
    built_in = flat_reference(params, Lissajous(peak_speed=2.7)).table(times)
    for k in ("r", "r_dot", "u", "x_LC"):
        np.testing.assert_allclose(mine[k], built_in[k], rtol=1e-9, atol=1e-9 * np.abs(built_in[k]).max())


def test_the_table_keeps_the_quaternion_continuous_where_w_changes_sign(params):
    """Yawed by nearly pi, the tilts of the Lissajous turn the attitude through pi, where
    rot_to_quat's w >= 0 flips the sign: the table follows at()'s sign (the previous sample's),
    sample for sample, and has no jump."""
    ref = flat_reference(params, Lissajous(peak_speed=3.0, yaw=np.pi - 0.03, duration=6.0))
    times = np.linspace(0.0, 6.0, 900)
    q = ref.table(times)["r"][:, 12:16]
    assert (q[:, 0] < 0).any() and (q[:, 0] > 0).any()  # both signs of w occur
    assert (np.einsum("ij,ij->i", q[1:], q[:-1]) > 0).all()
    seq = flat_reference(params, ref.trajectory)
    assert q.tobytes() == np.array([seq.at(t)["q_d"] for t in times]).tobytes()
