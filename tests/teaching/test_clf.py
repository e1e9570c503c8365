"""The cart's CLF-QP (eshpc.teaching.clf) does what chapter Stability says it does."""

import numpy as np
import pytest

from eshpc.teaching import clf


def test_cart_clf_qp_decays_at_the_demanded_rate_with_a_free_input():
    r = clf.cart_clf_qp()
    g = r["settings"]["gamma"]
    envelope = r["V"][0] * np.exp(-g * r["t"])
    assert np.all(r["V"] <= envelope * (1 + 1e-9))
    assert np.nanmax(r["slack"]) == 0.0


def test_cart_clf_qp_uses_the_slack_when_the_input_is_bounded():
    r = clf.cart_clf_qp(u_max=1.0)
    assert np.nanmax(np.abs(r["u"])) <= 1.0 + 1e-9
    on = r["slack"][:-1] > 1e-9
    assert on.any()
    envelope = r["V"][0] * np.exp(-r["settings"]["gamma"] * r["t"])
    assert (r["V"] / envelope).max() > 1.05
    # the slack is exactly the violation of the decay row
    m, k, c, g = (r["settings"][n] for n in ("m", "k", "c", "gamma"))
    x, v, u = r["x"][:-1], r["v"][:-1], r["u"][:-1]
    V = 0.5 * k * x**2 + 0.5 * m * v**2 + c * x * v
    residual = k * x * v + c * v**2 + (v + c * x / m) * u + g * V
    assert np.allclose(np.maximum(residual, 0.0), r["slack"][:-1], atol=1e-7)


def test_cart_clf_qp_rejects_an_indefinite_v():
    with pytest.raises(ValueError):
        clf.cart_clf_qp(k=1.0, c=2.0)

