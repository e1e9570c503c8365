"""An independent derivation of the taut-cable dynamics, for checking the model.

The paper obtains the tension and the cable equation through the Lagrange-d'Alembert
principle on S^2 (Sreenath et al. 2013). Here the same system is written as two
point masses in R^3 with the holonomic constraint

::

    phi(x_L, x_Q) = 1/2 (|x_L - x_Q|^2 - l^2) = 0,

whose Euler-Lagrange equations with multiplier lambda form an index-1 DAE after
differentiating phi twice (the KKT system below). Nothing here uses CasADi or
:mod:`eshpc.model.dynamics`; plain numpy and a linear solve.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from eshpc.params import SystemParams

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["constrained_accelerations", "rotation_matrix", "energy", "momentum"]


def rotation_matrix(q: ArrayLike) -> np.ndarray:
    """R(q) from the axis-angle form (Rodrigues), independent of the model's
    polynomial formula: q = (cos(a/2), sin(a/2) n) -> R = I + sin a [n]x + (1 - cos a) [n]x^2."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    angle = 2.0 * np.arctan2(np.linalg.norm(q[1:]), q[0])
    s = np.linalg.norm(q[1:])
    if s < 1e-15:
        return np.eye(3)
    n = q[1:] / s
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def constrained_accelerations(params: SystemParams, x_L: ArrayLike, v_L: ArrayLike, x_Q: ArrayLike,
                              v_Q: ArrayLike, thrust_vector: ArrayLike, F_L: ArrayLike = np.zeros(3),
                              F_Q: ArrayLike = np.zeros(3)) -> tuple[np.ndarray, np.ndarray, float]:
    """Solve the KKT system of the constrained Lagrangian

    ::

        [ M   G^T ] [ a      ]   [ F          ]
        [ G   0   ] [ lambda ] = [ -|v_L - v_Q|^2 ]

    with a = (a_L, a_Q), M = diag(m_L I, m_Q I), G = d phi/d(x_L, x_Q) = (d^T, -d^T),
    d = x_L - x_Q and F the applied forces (gravity, thrust f R e3, disturbances).

    so that M a = F - G^T lambda. Returns (a_L, a_Q, tension): the constraint force on
    the payload is -lambda d = -tension xi, i.e. tension = lambda ``|d|``.
    """
    p = params
    d = np.asarray(x_L, float) - np.asarray(x_Q, float)
    v = np.asarray(v_L, float) - np.asarray(v_Q, float)
    e3 = np.array([0.0, 0.0, 1.0])
    F = np.concatenate([-p.m_L * p.g * e3 + F_L, -p.m_Q * p.g * e3 + np.asarray(thrust_vector, float) + F_Q])
    M = np.diag([p.m_L] * 3 + [p.m_Q] * 3)
    G = np.concatenate([d, -d])[None, :]
    K = np.block([[M, G.T], [G, np.zeros((1, 1))]])
    rhs = np.concatenate([F, [-(v @ v)]])
    sol = np.linalg.solve(K, rhs)
    lam = sol[6]
    return sol[0:3], sol[3:6], lam * np.linalg.norm(d)


def energy(params: SystemParams, x_L: np.ndarray, v_L: np.ndarray, x_Q: np.ndarray, v_Q: np.ndarray,
           omega: np.ndarray) -> float:
    """Total mechanical energy: kinetic (both masses, rotation) plus gravity [J]."""
    p = params
    return float(0.5 * p.m_L * np.dot(v_L, v_L) + 0.5 * p.m_Q * np.dot(v_Q, v_Q)
                 + 0.5 * omega @ p.J @ omega + p.g * (p.m_L * x_L[2] + p.m_Q * x_Q[2]))


def momentum(params: SystemParams, v_L: ArrayLike, v_Q: ArrayLike) -> np.ndarray:
    """Total linear momentum m_L v_L + m_Q v_Q [kg m/s]."""
    return params.m_L * np.asarray(v_L) + params.m_Q * np.asarray(v_Q)
