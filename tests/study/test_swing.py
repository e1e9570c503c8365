"""eshpc.study.swing: the swing energy against the pendulum's closed form, the decay rate against a
known exponential, the tilt gaps on the reference itself (zero: R_c is R_d there), bad names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Lissajous
from eshpc.sim.initial_states import make_state
from eshpc.sim.record import Record
from eshpc.study.swing import ablation_flight, energy_decay_rate, swing_energy, swing_study, tilt_gaps

P = SystemParams()


def _record(xs, t=None, s=None):
    xs = np.asarray(xs, float)
    K = len(xs)
    t = np.arange(K) * 0.01 if t is None else np.asarray(t, float)
    z = np.zeros((K, 3))
    return Record(t=t, x=xs, u=np.zeros((K, 4)), s=np.ones(K) if s is None else s, tension=np.zeros(K), F_L=z, F_Q=z,
                  tau_ext=z)


def test_the_swing_energy_is_the_pendulums():
    """A payload at angle theta from the vertical, moving at w (rad/s) about the vehicle, which itself moves:
    m_L g l (1 - cos theta) + 1/2 m_L (l w)^2, whatever the vehicle's own velocity."""
    xs, want = [], []
    for theta, w in ((0.0, 0.0), (0.3, 0.0), (0.7, 1.5), (1.2, -2.0)):
        x_Q = np.array([0.4, -0.2, 1.5])
        d = P.l * np.array([math.sin(theta), 0.0, -math.cos(theta)])
        v_rel = P.l * w * np.array([math.cos(theta), 0.0, math.sin(theta)])
        xs.append(make_state(P, x_Q=x_Q, v_Q=(0.8, 0.3, -0.1), x_L=x_Q + d, v_L=np.array([0.8, 0.3, -0.1]) + v_rel))
        want.append(P.m_L * P.g * P.l * (1 - math.cos(theta)) + 0.5 * P.m_L * (P.l * w) ** 2)
    np.testing.assert_allclose(swing_energy(_record(xs)), want, rtol=1e-12, atol=1e-15)


def test_the_decay_rate_of_an_exponential_is_its_exponent():
    t = np.linspace(0, 5, 501)
    assert energy_decay_rate(t, 3.0 * np.exp(-0.7 * t), 1.0) == pytest.approx(-0.7, rel=1e-9)
    assert energy_decay_rate(t, np.full_like(t, 2.0), 1.0) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(energy_decay_rate(t, np.zeros_like(t), 1.0))


def test_on_the_reference_the_thrust_axis_is_the_commanded_one():
    ref = flat_reference(P, Lissajous(peak_speed=2.0, duration=6.0))
    t = np.linspace(0.5, 5.5, 11)
    g = tilt_gaps(_record([ref.state(tk) for tk in t], t=t), ref)
    assert np.max(g["flat"]) < 1e-5 and np.max(g["commanded"]) < 1e-5 and np.max(g["commanded_tilt"]) < 1e-5
    # a payload swung off the reference: the force law commands a tilt the level vehicle does not have
    x = ref.state(1.0).copy()
    x[3:6] += (1.5, 0.0, 0.0)
    g = tilt_gaps(_record([x], t=[1.0]), ref)
    assert g["commanded_tilt"][0] > 1.0 and g["commanded"][0] == pytest.approx(g["commanded_tilt"][0], abs=1e-6)


def test_unknown_ablations_are_refused():
    with pytest.raises(ValueError, match="unknown ablation"):
        ablation_flight("no such thing")
    with pytest.raises(ValueError, match="unknown ablation"):
        swing_study(["no such thing"])


def test_the_cost_terms_add_up_to_the_scaled_clf_and_the_input_cost():
    """The three blocks sum to dt x scale x V of clf_series (the same V the MPC minimises), and the
    input term is dt/2 (u - u_ref)^T R (u - u_ref) by hand at one step."""
    from eshpc.control.mpc import MpcConfig
    from eshpc.study.metrics import clf_series
    from eshpc.study.swing import cost_terms

    cfg = MpcConfig(clf_cost_scale=3.0)
    rec, ref = ablation_flight("ES-HPC-MPC of record", 0, 2.0)
    ct = cost_terms(rec, ref, cfg)
    tc = ct["t"]
    k = np.clip(np.searchsorted(rec.t, tc), 0, len(rec) - 1)
    V = clf_series(rec, ref, P, cfg.gains)["V"][k]
    np.testing.assert_allclose(ct["V_xQ"] + ct["V_q"] + ct["V_xL"], cfg.dt * 3.0 * V, rtol=1e-9, atol=1e-15)
    j = len(tc) // 2 + 7
    u = rec.u[np.searchsorted(rec.t, tc[j], side="right") - 1]
    du = u - ref.table([tc[j]])["u"][0]
    assert ct["input"][j] == pytest.approx(0.5 * cfg.dt * float(np.dot(cfg.input_weight, du**2)), rel=1e-12)
    assert np.all(np.isfinite(ct["clf_slack"])) and np.all(ct["clf_slack"] >= 0)
