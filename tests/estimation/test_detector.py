"""The mode detector (:mod:`eshpc.estimation.detector`)."""

import numpy as np
import pytest

from eshpc.estimation.detector import ModeDetector


def test_mode_detector_threshold_lowpass_and_hysteresis():
    det = ModeDetector(l=0.481, eps=0.05, tau=0.0, hysteresis=0.02)
    assert det.update(0.481, 0.01) == 1
    assert det.update(0.425, 0.01) == 0  # below l - eps
    assert det.update(0.435, 0.01) == 0  # above the threshold but inside the hysteresis band
    assert det.update(0.455, 0.01) == 1
    noisy = ModeDetector(l=0.481, eps=0.05, tau=0.05, hysteresis=0.02)
    rng = np.random.default_rng(0)
    switches = 0
    s_prev = 1
    for k in range(500):  # jitter around the threshold does not chatter
        s = noisy.update(0.431 + rng.normal(0, 0.01), 1 / 150)
        switches += s != s_prev
        s_prev = s
    assert switches <= 2
    with pytest.raises(ValueError, match="eps"):
        ModeDetector(l=0.481, eps=0.6)
