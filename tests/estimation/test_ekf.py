"""The payload EKF (:mod:`eshpc.estimation.ekf`): its Jacobians and process model against the
model, its consistency over seeded flights, the compiled prediction, and its failure handling."""

import numpy as np
import pytest
from scipy.stats import chi2

import eshpc
from eshpc import X
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.estimation.ekf import PayloadEKF
from eshpc.estimation.estimator import StateEstimator
from eshpc.estimation.sensors import Sensors
from eshpc.reference.flatness import flat_reference
from eshpc.verify.lagrangian import rotation_matrix

from tests.helpers import random_unit


def test_ekf_measurement_jacobian_matches_finite_differences(params, rng):
    ekf = PayloadEKF(params)
    for _ in range(20):
        x = np.concatenate([random_unit(rng), rng.normal(size=3)])
        R = rotation_matrix(random_unit(rng, 4))
        w = rng.normal(size=3)
        H = ekf._H(x, R, w)
        fd = np.column_stack([(ekf._h(x + h, R, w) - ekf._h(x - h, R, w)) / 2e-6 for h in np.eye(6) * 1e-6])
        np.testing.assert_allclose(H, fd, atol=1e-7)


def test_ekf_process_model_is_the_models_cable_equation(params, rng):
    """The EKF's taut process model against the CasADi model's relative acceleration."""
    f = eshpc.hybrid_dynamics(params)
    ekf = PayloadEKF(params)
    for _ in range(20):
        xi = random_unit(rng)
        x = eshpc.make_state(params, x_Q=[0, 0, 1], x_L=np.array([0, 0, 1]) + params.l * xi,
                             v_L=np.cross(rng.normal(size=3), xi), q=random_unit(rng, 4))
        u = np.array([rng.uniform(2, 15), 0, 0, 0])
        xd = np.asarray(f(x, u, 1)).ravel()
        xi_ddot = (xd[X.vL] - xd[X.vQ]) / params.l
        state = np.concatenate([xi, (x[X.vL] - x[X.vQ]) / params.l])
        np.testing.assert_allclose(ekf._accel(state, u[0], rotation_matrix(x[X.q]), 1), xi_ddot, atol=1e-10)


def test_ekf_process_jacobian_matches_finite_differences(params, rng):
    ekf = PayloadEKF(params)
    for s in (1, 0):
        for _ in range(10):
            x = np.concatenate([random_unit(rng), rng.normal(size=3)])
            R = rotation_matrix(random_unit(rng, 4))
            f, dt = rng.uniform(2, 15), 1 / 150
            J = ekf._jacobian(x, f, R, s, dt)
            fd = np.column_stack([(ekf._step(x + h, f, R, s, dt) - ekf._step(x - h, f, R, s, dt)) / 2e-6
                                  for h in np.eye(6) * 1e-6])
            np.testing.assert_allclose(J, fd, atol=1e-6)


class _NeesEstimator(StateEstimator):
    def step(self, t, x, xdot, u, s):
        out = super().step(t, x, xdot, u, s)
        e = np.concatenate([(x[X.xL] - x[X.xQ]), (x[X.vL] - x[X.vQ])]) / self.params.l - self.ekf.ekf.x
        self.diagnostics["nees"] = float(e @ np.linalg.solve(self.ekf.ekf.P, e))
        return out


@pytest.mark.slow
def test_payload_ekf_is_consistent_over_monte_carlo_runs(params):
    ref = flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=3.0))
    runs = []
    for seed in range(4):
        est = _NeesEstimator(params, Sensors(params, seed=seed))
        rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 3.0, estimator=est)
        runs.append(rec.controller["est_nees"][75:])
    nees = np.mean(runs)  # average over runs and time
    M = len(runs)
    lo, hi = chi2.ppf([0.0025, 0.9975], 6 * M) / M
    assert lo < nees < hi, (nees, lo, hi)


def test_compiled_ekf_prediction_is_the_numpy_model(params, rng):
    """PayloadEKF.predict (compiled) against the numpy _step, _jacobian and _project it replaces,
    in both modes."""
    from eshpc.model.so3 import quat_to_rot_np

    ekf = PayloadEKF(params)
    dt = 1 / 150
    G = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
    GQ = G @ G.T * ekf.q_accel**2
    for s in (1, 0):
        for _ in range(30):
            xi = random_unit(rng)
            ekf.reset(xi, np.cross(rng.normal(size=3), xi))
            A = rng.normal(size=(6, 6)) * 1e-2
            ekf.ekf.P = A @ A.T + np.eye(6) * 1e-4
            x0, P0 = ekf.ekf.x.copy(), ekf.ekf.P.copy()
            q = random_unit(rng, 4)
            f = rng.uniform(2, 15)
            ekf.predict(f, q, dt, s)
            R = quat_to_rot_np(q)
            x_ref = ekf._step(x0, f, R, s, dt)
            F = ekf._jacobian(x0, f, R, s, dt)
            P_ref = F @ P0 @ F.T + GQ
            if s == 1:
                n = np.linalg.norm(x_ref[0:3])
                x_ref = np.concatenate([x_ref[0:3] / n, x_ref[3:6] - (x_ref[0:3] / n @ x_ref[3:6]) * x_ref[0:3] / n])
            np.testing.assert_allclose(ekf.ekf.x, x_ref, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(ekf.ekf.P, P_ref, rtol=1e-12, atol=1e-18)


def test_runaway_ekf_prediction_is_held_and_counted(params):
    """A prediction that overflows keeps the last finite estimate, is counted, and the next
    detection restarts the filter."""
    ekf = PayloadEKF(params)
    ekf.reset(np.array([0.0, 0.0, -1.0]), np.array([1e200, 0.0, 0.0]))
    x0 = ekf.ekf.x.copy()
    ekf.predict(8.0, np.array([1.0, 0, 0, 0]), 1 / 150, 1)
    assert ekf.failed_predictions == 1 and ekf._restart
    np.testing.assert_array_equal(ekf.ekf.x, x0)


def test_a_non_finite_ekf_update_is_dropped_and_counted(params):
    """A detection that makes the update non-finite is dropped (the prediction kept), counted in
    ``failed_updates``, and the filter goes on."""
    from eshpc.estimation.sensors import CameraSample

    ekf = PayloadEKF(params)
    ekf.reset(np.array([0.0, 0.0, -1.0]), np.zeros(3))
    q, w = np.array([1.0, 0, 0, 0]), np.zeros(3)
    good = np.array([0.0, 0.0, params.l * 0.9])
    assert ekf.update(CameraSample(0.0, np.zeros(2), 10.0, good), np.zeros((3, 3)), q, w, 1) is None  # stored only
    x0 = ekf.ekf.x.copy()
    bad = CameraSample(1 / 30, np.zeros(2), 10.0, np.array([np.nan, 0.0, params.l]))
    nis = ekf.update(bad, 1e-4 * np.eye(3), q, w, 1)
    assert ekf.failed_updates == 1 and np.isnan(nis)
    np.testing.assert_array_equal(ekf.ekf.x, x0)
    assert np.all(np.isfinite(ekf.ekf.P))
