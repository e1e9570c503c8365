"""The hover linearisation: the pendulum frequency and controllability."""

import numpy as np
import pytest


def test_hover_linearisation_pendulum_frequency_and_controllability(params):
    import control
    from eshpc.control.linearization import hover_linearization
    A, B = hover_linearization(params)
    w = np.abs(np.linalg.eigvals(A).imag).max()
    assert w == pytest.approx(np.sqrt(params.g * params.total_mass / (params.m_Q * params.l)), rel=1e-9)
    assert np.linalg.matrix_rank(control.ctrb(A, B)) == 16
