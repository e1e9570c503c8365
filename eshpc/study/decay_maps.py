"""Where the ES-CLF's decay condition can hold: maps of its exact margin
(:func:`eshpc.control.lyapunov.decay_margin`) over the states a flight visits and over a grid of
swing states, and the largest sampled sublevel set of V inside which it holds everywhere.

The paper's CLF constraint (eq. inequality_constraint_clf, (11d)) asks for
``V-dot <= -gamma |z|^2_W`` at every step. Whether *some* admissible input meets it at a state is a
property of the state, the gains and the rotor limits, not of the optimiser; these maps separate
"the condition cannot hold here" from "the controller does not make it hold".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from eshpc.control.clf_variants import ClfVariant, reference_jerk, variant_margin
from eshpc.control.lyapunov import ClfGains, DecayMargin, decay_margin
from eshpc.control.mpc import MpcConfig
from eshpc.params import SystemParams
from eshpc.reference.flatness import flat_reference
from eshpc.reference.trajectories import Hover
from eshpc.sim.initial_states import make_state
from eshpc.state import X

if TYPE_CHECKING:
    from collections.abc import Sequence

    from eshpc.reference.flatness import FlatReference
    from eshpc.sim.record import Record

__all__ = ["margins_at", "flight_margins", "PhaseShares", "phase_shares", "SwingGrid", "swing_grid", "guaranteed_level",
           "grid_level", "at_rest_swing_deg"]


def margins_at(x, reference: FlatReference, times, s, *, gains: ClfGains, gamma: float, eps: float,
               params: SystemParams = SystemParams(), variant: ClfVariant | None = None,
               limits=MpcConfig().limits) -> DecayMargin:
    """The margin at states x (K, 22) in modes s against ``reference`` at ``times``: the paper's V
    (:func:`~eshpc.control.lyapunov.decay_margin`) when ``variant`` is None, else the variant's
    (:func:`~eshpc.control.clf_variants.variant_margin`, with the reference's jerk)."""
    tab = reference.table(times)
    if variant is None:
        return decay_margin(x, tab["r"], tab["r_dot"], s, params=params, gains=gains, gamma=gamma, eps=eps,
                            limits=limits)
    return variant_margin(variant, x, tab["r"], tab["r_dot"], reference_jerk(reference, times), s, params=params,
                          gains=gains, gamma=gamma, eps=eps, limits=limits)


def flight_margins(record: Record, reference: FlatReference, cfg: MpcConfig = MpcConfig(),
                   params: SystemParams = SystemParams(), gamma: float | None = None,
                   variant: ClfVariant | None = None, gains: ClfGains | None = None) -> DecayMargin:
    """The decay condition's margin at every recorded state of a flight (the true state, its mode
    and the reference at the sample's time), with ``cfg``'s ES-CLF gains (``gains`` overrides
    them), norm smoothing and gamma (``gamma`` overrides it), as the MPC's CLF row would see
    them; for a ``variant`` of V, its own condition."""
    return margins_at(record.x, reference, record.t, np.asarray(record.s, float),
                      gains=cfg.gains if gains is None else gains,
                      gamma=cfg.decay_gamma if gamma is None else gamma, eps=cfg.eps_norm, params=params,
                      variant=variant, limits=cfg.limits)


@dataclass(frozen=True)
class PhaseShares:
    """Share of a flight's states at which the decay condition can hold, before, during and
    after a push, and the number of states in each phase."""

    before: float
    during: float
    after: float
    counts: tuple[int, int, int]


def phase_shares(record: Record, margins: DecayMargin, push: tuple[float, float]) -> PhaseShares:
    """:class:`PhaseShares` of ``margins`` (one per sample of ``record``) for the push window
    ``push`` = (start, end) [s]."""
    t = np.asarray(record.t)
    ok = margins.achievable
    phases = (t < push[0], (t >= push[0]) & (t < push[1]), t >= push[1])
    shares = [float(ok[m].mean()) if m.any() else math.nan for m in phases]
    return PhaseShares(*shares, counts=tuple(int(m.sum()) for m in phases))


@dataclass(frozen=True)
class SwingGrid:
    """The margin over a grid of swing states about a reference (:func:`swing_grid`): cable angle
    [deg] from the reference's cable direction (rows) x its rate [deg/s] (columns)."""

    angles_deg: np.ndarray
    rates_deg_s: np.ndarray
    margin: np.ndarray  # (angles, rates)
    V: np.ndarray
    mode: int
    gamma: float

    @property
    def achievable(self) -> np.ndarray:
        return self.margin <= 0.0


def swing_grid(angles_deg: Sequence[float], rates_deg_s: Sequence[float], *, gains: ClfGains = MpcConfig().gains,
               gamma: float = 1.0, mode: int = 1, slack_length: float = 0.8, eps: float = MpcConfig().eps_norm,
               params: SystemParams = SystemParams(), position: Sequence[float] = (0.0, 0.0, 1.0),
               reference: FlatReference | None = None, t: float = 0.5,
               variant: ClfVariant | None = None) -> SwingGrid:
    """:class:`SwingGrid` about a reference at time ``t``: the hover reference that holds the
    payload at ``position`` by default, or ``reference``. The vehicle is where the reference puts
    it (position, velocity, attitude, rates); the payload's cable is turned by each angle from the
    reference's cable direction, towards world +x (the push's direction; towards +y if the cable
    is along x), and turns at each rate on top of the reference's own cable motion. In ``mode`` 1
    (taut) the payload is a cable length from the vehicle; in mode 0 (slack) at ``slack_length``
    of it. ``variant``: a variant of V (:mod:`eshpc.control.clf_variants`); None is the paper's."""
    if mode not in (0, 1):
        raise ValueError(f"mode must be 1 (taut) or 0 (slack), got {mode!r}")
    if not 0 < slack_length < 1:
        raise ValueError(f"slack_length must lie in (0, 1) (a share of the cable length), got {slack_length!r}")
    angles = np.asarray(angles_deg, float)
    rates = np.asarray(rates_deg_s, float)
    ref = reference if reference is not None else flat_reference(
        params, Hover(position=tuple(float(v) for v in position), duration=1.0))
    tab = ref.table([float(t)])
    r, rd = tab["r"][0], tab["r_dot"][0]
    x_Q, v_Q = r[X.xQ], r[X.vQ]
    xi_d = (r[X.xL] - x_Q) / params.l
    dxi_d = (r[X.vL] - v_Q) / params.l
    toward = np.array([1.0, 0.0, 0.0]) if abs(xi_d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e_perp = toward - toward.dot(xi_d) * xi_d
    e_perp /= np.linalg.norm(e_perp)
    length = params.l if mode == 1 else slack_length * params.l
    xs = []
    for a in np.deg2rad(angles):
        xi = math.cos(a) * xi_d + math.sin(a) * e_perp
        tangent = -math.sin(a) * xi_d + math.cos(a) * e_perp
        for w in np.deg2rad(rates):
            v_rel = length * (dxi_d + w * tangent)
            if mode == 1:  # taut: the cable's length does not change
                v_rel = v_rel - v_rel.dot(xi) * xi
            xs.append(make_state(params, x_Q=x_Q, v_Q=v_Q, x_L=x_Q + length * xi, v_L=v_Q + v_rel, q=r[X.q],
                                 omega=r[X.omega]))
    xs = np.array(xs)
    m = margins_at(xs, ref, np.full(len(xs), float(t)), float(mode), gains=gains, gamma=gamma, eps=eps, params=params,
                   variant=variant)
    shape = (len(angles), len(rates))
    return SwingGrid(angles, rates, m.margin.reshape(shape), m.V.reshape(shape), mode, float(gamma))


def guaranteed_level(margins: DecayMargin) -> float:
    """The largest c such that every sampled state with V < c has the decay condition achievable:
    the least V among the states where it is not (inf when it is achievable at all of them). A
    sampled estimate of the region where exponential stability can be guaranteed, not a proof:
    a state between the samples may still fail."""
    bad = ~margins.achievable
    return float(margins.V[bad].min()) if bad.any() else math.inf


def grid_level(grid: SwingGrid) -> float:
    """:func:`guaranteed_level` of a :class:`SwingGrid`: the least V among its states where the
    condition cannot hold (inf when it can at all of them)."""
    bad = ~grid.achievable
    return float(grid.V[bad].min()) if bad.any() else math.inf


def at_rest_swing_deg(grid: SwingGrid, level: float) -> float:
    """The largest cable angle [deg] a of the grid such that every state of the grid at zero swing
    rate and angle within +-a has V below ``level``: the sublevel set read as a swing amplitude
    (0 when the smallest angle is already outside; NaN when the grid has no zero rate)."""
    j = np.flatnonzero(grid.rates_deg_s == 0.0)
    if not j.size:
        return math.nan
    order = np.argsort(np.abs(grid.angles_deg))
    inside = grid.V[order, j[0]] < level
    n = len(inside) if inside.all() else int(np.argmin(inside))
    return float(np.abs(grid.angles_deg[order][n - 1])) if n else 0.0
