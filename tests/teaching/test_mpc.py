"""The pendulum MPC and the plain RTI step (eshpc.teaching.mpc) do what chapter ES-HPC-MPC says
they do."""

import numpy as np

import eshpc
from eshpc import X
from eshpc.state import NR, NX
from eshpc.teaching import mpc


def test_pendulum_rti_tracks_the_converged_nlp():
    r = mpc.pendulum_mpc("rti", theta0=1.0, u_max=1.2, duration=1.0, kick=(0.5, 1.0), compare_nlp=True)
    assert np.abs(r["u"]).max() <= 1.2 + 1e-9
    assert np.abs(r["u"] - r["u_nlp"]).max() < 1e-3
    n = mpc.pendulum_mpc("ipopt", theta0=1.0, u_max=1.2, duration=1.0, kick=(0.5, 1.0))
    assert np.abs(r["theta"] - n["theta"]).max() < 1e-3
    assert abs(r["theta"][-1]) < abs(r["theta"][0])


def test_pendulum_gauss_newton_iterations_converge_to_the_nlp():
    F, N, dt, q, rr, umax = mpc.pendulum_model(0.02), 30, 0.02, (10.0, 0.1), 0.5, 1.2
    x = np.array([1.0, 0.0])
    Xs, Us = mpc.pendulum_nlp(F, N, dt, umax, q, rr)(x, np.tile(x, (N + 1, 1)), np.zeros(N))
    Xp, Up, err = np.tile(x, (N + 1, 1)), np.zeros(N), []
    for _ in range(4):
        Xp, Up = mpc.pendulum_gn_step(F, Xp, Up, x, dt=dt, q=q, r=rr, u_max=umax)
        err.append(np.abs(Up - Us).max())
    assert err[1] < 1e-2 * err[0] and err[-1] < 1e-6


def test_rti_step_equals_the_package_rti_solver():
    from eshpc.control.mpc import MpcConfig
    from eshpc.control.mpc.rti import RtiSolver

    params, cfg = eshpc.SystemParams(), MpcConfig(N=8)
    N, dt = cfg.N, cfg.dt
    ref = eshpc.flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=5.0))
    tab = ref.table(2.0 + dt * np.arange(N + 1))
    R, RD, UREF = tab["r"], tab["r_dot"], tab["u"][:N]
    x0 = ref.state(2.0).copy()
    x0[X.vL] += [0.3, 0.0, 0.0]
    Xg = np.zeros((N + 1, NX))
    Xg[:, :NR], Xg[:, X.xLC], Xg[0] = R, tab["x_LC"], x0
    for kind in ("es-hpc-mpc", "baseline"):
        rs = RtiSolver(params, cfg, kind, verbose=False)
        rs.initialize(Xg, UREF)
        rs.solve(x0, 1, R, RD, UREF)
        mine = mpc.rti_step(params, cfg, Xg, UREF, x0, 1, R, RD, UREF, kind=kind)
        assert np.abs(mine["U"] - rs.U).max() < 1e-6, kind
        assert np.abs(mine["X"] - rs.X).max() < 1e-6, kind
        assert np.all(mine["d_clf"] >= -1e-9) and np.all(mine["d_cbf"] >= -1e-9)
