"""The MPC controllers: closed-loop behaviour (ES-HPC-MPC keeps the payload in view where the
baseline does not), fallbacks on failed QPs, configuration checks."""

import numpy as np
import pytest

import eshpc
from eshpc.study.flights import fly
from eshpc.study.metrics import flight_summary
from eshpc.control.mpc import EsHpcMpc, MpcConfig


@pytest.mark.slow
def test_es_hpc_mpc_tracks_and_keeps_the_payload_in_view(params, ref):
    rec, r = fly("es-hpc-mpc", "lissajous", disturbance="force", duration=6.0)
    s = flight_summary(rec, r)
    assert not s["violation"] and s["fallbacks"] == 0 and not s["diverged"]
    rec_b, _ = fly("baseline", "lissajous", disturbance="force", duration=6.0)
    sb = flight_summary(rec_b, r)
    assert sb["violation"]  # without the barrier the push takes the payload out of the safe set
    rec0, _ = fly("es-hpc-mpc", "lissajous", duration=6.0)
    assert flight_summary(rec0, r)["payload_rmse_m"] < 0.01


def test_qp_failures_fall_back_and_are_counted(params, ref, monkeypatch):
    import daqp
    c = EsHpcMpc(params, ref, verbose=False)
    real = daqp.solve
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if 50 <= calls["n"] < 53 or 200 <= calls["n"] < 220:
            return np.full(len(a[1]), np.nan), np.nan, -1, {}
        return real(*a, **k)

    monkeypatch.setattr("eshpc.control.mpc.rti.daqp.solve", flaky)
    rec = eshpc.simulate(c, ref.state(0.0), 2.0)
    fb = rec.controller["fallback"]
    assert np.sum(fb == 1) >= 3 + 5 and np.sum(fb == 2) >= 1  # shifted plan first, then hover
    assert c.failures == 23 and not rec.metadata["diverged"]
    assert np.all(np.isfinite(rec.x))


def test_bad_configuration_is_rejected(params, ref):
    with pytest.raises(ValueError, match="whole number of control periods"):
        EsHpcMpc(params, ref, MpcConfig(dt=0.015), verbose=False)
    with pytest.raises(ValueError, match="MpcConfig.N"):
        MpcConfig(N=1)
    with pytest.raises(ValueError, match="valid: lissajous"):
        fly("es-hpc-mpc", "circle")
    with pytest.raises(ValueError, match="mass_factor"):
        fly("geometric", "hover", mass_factor=-1)
