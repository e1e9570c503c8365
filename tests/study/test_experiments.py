"""The experiments of Section VI: each must show what it claims to re-enact (checked on the
recorded physics, not on the code's own summary), and its figure must be complete."""

import numpy as np
import pytest

from eshpc.study.experiments import infeasible_step, payload_manipulation, symmetric_barrier
from eshpc.viz.figures import FIGURES
from eshpc.control.perception import default_barrier
from eshpc.state import X

from tests.helpers import labelled


@pytest.mark.slow
def test_pushes_make_the_cable_slack_and_snap_taut(pushes):
    f = pushes.flights["es-hpc-mpc"]
    rec = f.record
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    l = f.reference.params.l
    for t0, t1, _ in pushes.windows:
        after = (rec.t >= t0) & (rec.t < t1 + 0.6)
        assert (rec.s[after] == 0).any(), f"push at {t0} s left the cable taut"
        assert d[after].min() < l - 0.01  # geometrically slack, not only flagged
    impacts = rec.impacts()
    assert len(impacts) >= len(pushes.windows)
    assert all(ev["energy_loss"] >= 0 and ev["closing_speed"] > 0 for ev in impacts)
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]


def test_symmetric_barrier_is_the_inscribed_circle():
    b, s = default_barrier(), symmetric_barrier()
    assert s.semi_axes[0] == pytest.approx(s.semi_axes[1]) == pytest.approx(min(b.semi_axes))


@pytest.mark.slow
def test_manipulation_holds_the_payload_with_a_slack_cable():
    exp = payload_manipulation(state="ideal", controllers=("geometric",))
    f = exp.flights["geometric"]
    rec = f.record
    lifted = (rec.t > 2.6) & (rec.t < 3.4)  # held 0.25 m up, paused: the cable cannot be taut
    d = np.linalg.norm(rec.x[:, X.xL] - rec.x[:, X.xQ], axis=1)
    assert (rec.s[lifted] == 0).all() and d[lifted].max() < f.reference.params.l - 0.1
    kinds = {e["kind"] for e in rec.events}
    assert {"grasp", "release"} <= kinds
    labelled(FIGURES["payload_manipulation"](exp))


@pytest.mark.slow
@pytest.mark.claim
def test_the_barrier_is_not_what_keeps_the_payload_swinging_after_a_push():
    """The book's explanation of the poor recovery of ES-HPC-MPC of record (chapters The ES-CLF,
    enforced, and Findings), in every rounding twin: without its CBF the swing does not decay,
    while the baseline's cost damps it; with the CBF the flight is chaotic (its twins part), so
    the book states that flight's swing as a distribution and asserts nothing about one twin.
    The configuration of record, named: the tuned ones are what a flight flies by default."""
    from eshpc.study.experiments import hover_push_over_twins

    exp, late = hover_push_over_twins(3, duration=6.0, config="default")
    es, nocbf, base = late["es-hpc-mpc"], late["es-no-cbf"], late["baseline"]
    assert es.paired_share(base, lambda a, b: a > 3 * b).always, late
    assert nocbf.paired_share(base, lambda a, b: a > 3 * b).always, late
    assert base.high < 5.0, late  # the baseline's cost damps it to a few degrees
    assert nocbf.low > 20.0 and nocbf.spread() < 1.0, late  # undamped, and not chaotic
    assert exp.flights["es-hpc-mpc"].summary["chaotic"], exp.flights["es-hpc-mpc"].summary
    assert not exp.flights["baseline"].summary["chaotic"] and exp.flights["baseline"].summary["twin_gap_m"] < 1e-6
    for f in exp.flights.values():
        assert f.summary["fallbacks"] == 0 and not f.record.metadata["diverged"]


@pytest.mark.slow
@pytest.mark.claim
def test_the_aspect_ratio_barrier_turns_the_vehicle_during_the_fast_move():
    """Section VI-C2's mechanism: the aspect-ratio K makes the MPC yaw (tens of degrees) so
    the swing falls on the image's wide axis; the swing is along the short axis at zero yaw.
    Checked on the flight and on its rounding twin, in the configuration of record (CBF rate
    20 1/s). The tuned configuration's barrier is faster (about 180 1/s) and does not need the
    turn: its heading changes by a few degrees (the robot-experiments chapter says which)."""
    from eshpc.study.experiments import heading_deg

    exp = infeasible_step(state="ideal", include_baseline=False, config="default")
    f = exp.flights["aspect_K"]
    for rec in (f.record, f.twin):
        turn = np.abs(heading_deg(rec)).max()
        assert turn >= 30.0, (turn, rec.metadata["twin"])


def test_stored_experiment_flights_are_the_flown_ones_and_a_changed_one_is_flown_again(tmp_path, monkeypatch):
    """With a store, an experiment's records are kept and read back bit for bit (the figures,
    tables and animations then show the same flights); a flight given anything different is
    flown, not read; a damaged file counts as absent."""
    import eshpc.study.experiments as ex
    from eshpc.study.trial_store import TrialStore

    store = TrialStore(tmp_path / "experiments", "experiments")
    plain = ex.hover_push(duration=1.2, state="ideal")
    first = ex.hover_push(duration=1.2, state="ideal", store=store)
    assert store.saved == 6 and store.reused == 0  # three flights and their sensitivity twins

    def no_flying(*a, **k):
        raise AssertionError("flown although stored")

    monkeypatch.setattr(ex, "fly", no_flying)
    again = ex.hover_push(duration=1.2, state="ideal", store=store)
    assert store.reused == 6
    for exp in (first, again):
        assert list(exp.flights) == list(plain.flights)
        for key, f in exp.flights.items():
            p = plain.flights[key]
            for name in ("t", "x", "u", "tension", "F_L", "F_Q", "tau_ext"):
                a, b = getattr(f.record, name), getattr(p.record, name)
                assert a.shape == b.shape and a.tobytes() == b.tobytes(), (key, name)
            assert sorted(f.record.controller) == sorted(p.record.controller)
            assert np.array_equal(f.reference.payload_positions(f.record.t), p.reference.payload_positions(p.record.t))
    # the table's step times are measured per flight: the stored ones, not the plain run's
    drop = lambda rows: [{k: v for k, v in r.items() if k != "median step [ms]"} for r in rows]
    assert drop(again.table()) == drop(plain.table()) and again.table() == first.table()
    with pytest.raises(AssertionError, match="flown although stored"):
        ex.hover_push(duration=1.2, magnitude=0.5, state="ideal", store=store)
    victim = sorted((tmp_path / "experiments").glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(AssertionError, match="flown although stored"):
        ex.hover_push(duration=1.2, state="ideal", store=store)


@pytest.mark.slow
def test_the_reader_table_is_the_numeric_table_formatted(pushes):
    """The page's table says the same as the saved one: same flights, the RMSE in cm, yes/no for
    the booleans, no Python reprs."""
    numeric, reader = pushes.table(), pushes.reader_table()
    assert [r["controller"] for r in numeric] == [r["controller"] for r in reader]
    for n, r in zip(numeric, reader):
        assert float(r["payload RMSE [cm]"]) == pytest.approx(100 * n["payload RMSE [m]"], abs=0.06)
        assert r["h < 0 at some time"] == ("yes" if n["h < 0 at some time"] else "no")
        assert not any(isinstance(v, (bool, list, dict)) for v in r.values())
