"""The Lyapunov-bound verifier against known truths: it finds the paper's counterexamples,
catches a deliberately wrong matrix, and its Psi and e_R match the rotation angle."""

import numpy as np
import pytest

from eshpc.verify.lyapunov_bounds import attitude_error, check_inequality, psi, random_rotations, run_all_checks
from eshpc.verify.lagrangian import rotation_matrix
from eshpc.control.lyapunov import ClfGains, bound_matrices, paper_bound_matrices

from tests.helpers import random_unit


def test_verifier_finds_the_paper_counterexamples(params):
    P = paper_bound_matrices(ClfGains(), params)
    reports = {r.name: r for r in run_all_checks(ClfGains(), params, P, n=900, seed=3)}
    # Psi >= |e_R|^2 fails at small errors, by a factor 2 (Psi ~ theta^2/2, |e_R|^2 ~ theta^2)
    r = reports["Psi lower (paper)"]
    assert not r.holds and r.worst_ratio == pytest.approx(2.0, rel=1e-3)
    assert not reports["Q2 lower"].holds
    assert not reports["Psi upper, all attitudes"].holds  # only for Psi <= 1.5
    assert not reports["W2 decay"].holds


def test_verifier_catches_a_deliberately_wrong_matrix(params):
    M = dict(bound_matrices(ClfGains(), params))
    M["Q1_lower"] = 1.05 * M["Q1_lower"]
    M["W3"] = 1.05 * M["W3"]
    reports = {r.name: r for r in run_all_checks(ClfGains(), params, M, n=900, seed=4)}
    assert not reports["Q1 lower"].holds
    assert not reports["L1 decay"].holds


def test_psi_against_rotation_angle(rng):
    """Psi = 1 - cos(theta) and |e_R| = sin(theta) for a rotation error of angle theta."""
    for R in random_rotations(60, rng):
        Rd = rotation_matrix(random_unit(rng, 4))
        Ra = Rd @ R
        theta = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        assert psi(Ra, Rd) == pytest.approx(1 - np.cos(theta), abs=1e-12)
        assert np.linalg.norm(attitude_error(Ra, Rd)) == pytest.approx(np.sin(theta), abs=1e-9)


def test_check_inequality_reports_the_worst_sample():
    r = check_inequality("t", "a <= b", [1.0, 3.0, 2.0], [2.0, 2.0, 2.0], {"k": np.array([0, 1, 2])})
    assert not r.holds and r.worst_sample["k"] == 1 and r.worst_ratio == pytest.approx(1.5)
