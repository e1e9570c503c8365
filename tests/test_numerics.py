"""Portable numerics and rounding twins (eshpc.numerics, eshpc.study.twins): the flags give the C
source's own rounding, the mode is part of every key, a twin is a valid nearby flight, and the
sensitivity figures measure what they say."""

from __future__ import annotations

import math

import numpy as np
import pytest

import eshpc
from eshpc import numerics
from eshpc.state import X


# -- the flags -----------------------------------------------------------------------------

def test_portable_flags_forbid_contraction_and_cpu_specific_code(monkeypatch):
    monkeypatch.delenv("ESHPC_NUMERICS", raising=False)
    assert numerics.numerics_mode() == "portable"
    for flags in (numerics.casadi_cflags(), *numerics.kernel_flag_candidates("portable")):
        assert "-ffp-contract=off" in flags
        assert not any(f.startswith(("-march", "-mtune", "-mfma")) or "fast-math" in f for f in flags)
        assert set(f for f in flags if f.startswith("-mavx")) <= {"-mavx2"}  # no FMA, no AVX-512
    assert "-march=native" in numerics.kernel_cflags("native")


def test_a_bad_numerics_mode_or_twin_is_an_error_that_says_what_to_use(monkeypatch):
    monkeypatch.setenv("ESHPC_NUMERICS", "fastest")
    with pytest.raises(ValueError, match="portable.*native"):
        numerics.numerics_mode()
    monkeypatch.delenv("ESHPC_NUMERICS")
    for bad in ("-1", "one", "1.5"):
        monkeypatch.setenv("ESHPC_TWIN", bad)
        with pytest.raises(ValueError, match="whole number >= 0"):
            numerics.twin_index()
    with pytest.raises(ValueError, match="numerics mode must be"):
        with numerics.numerics("turbo"):
            pass


def test_the_mode_and_the_twin_are_part_of_every_store_key(monkeypatch):
    from eshpc.study.trial_store import trial_key

    monkeypatch.delenv("ESHPC_NUMERICS", raising=False)
    monkeypatch.delenv("ESHPC_TWIN", raising=False)
    base = trial_key({"a": 1})
    with numerics.numerics("native"):
        native = trial_key({"a": 1})
    monkeypatch.setenv("ESHPC_TWIN", "2")
    twin = trial_key({"a": 1})
    assert len({base, native, twin}) == 3
    monkeypatch.setenv("ESHPC_TWIN", "0")
    assert trial_key({"a": 1}) == base
    # portable: one key on every CPU (the AVX2 build rounds as the baseline one, tested below)
    assert numerics.numerics_key() == {"mode": "portable", "casadi_cflags": numerics.casadi_cflags(),
                                       "kernel_cflags": numerics.kernel_flag_candidates("portable")[-1]}


def test_the_provenance_names_the_numerics_and_the_blas_kernel():
    from eshpc.sim.provenance import environment_info

    env = environment_info()
    assert env["numerics"]["mode"] in numerics.MODES and env["numerics"]["kernel_cflags"]
    assert all(name in env["packages"] for name in numerics.NUMERIC_PACKAGES)  # daqp too
    assert any(b.get("internal_api") for b in env["numerics"]["blas"])  # numpy's BLAS is loaded


@pytest.mark.slow
def test_every_portable_kernel_build_rounds_as_the_unoptimised_c_source(monkeypatch):
    """A pushed ES-HPC-MPC flight with the condensing kernel built at each portable set of flags
    (-O3; -O3 -mavx2 where the CPU has AVX2, the build portable mode loads there) and at -O0
    (every operation as written, in order): the records are equal bit for bit, so neither the
    optimiser nor the wider vectors changed a rounding, and the kernel gives the C source's numbers
    on any CPU. Fails if the flags let GCC contract (FMA) or reorder floating-point operations."""
    from eshpc.model import codegen
    from eshpc.study.flights import fly

    def flight(flags):
        monkeypatch.setattr(codegen, "_KERNELS", {})
        monkeypatch.setattr(codegen, "kernel_flag_candidates", lambda mode=None: [list(flags)])
        rec, _ = fly("es-hpc-mpc", "lissajous", duration=2.5, disturbance="force", disturbance_start=0.5,
                     controller_options={"verbose": False, "condensing": "c"})
        return rec

    monkeypatch.delenv("ESHPC_NUMERICS", raising=False)
    builds = numerics.kernel_flag_candidates("portable")
    assert builds[-1] == ["-O3", "-ffp-contract=off", "-fPIC", "-shared"]
    assert numerics.has_avx2() == (len(builds) == 2)
    plain = flight(["-O0", "-ffp-contract=off", "-fPIC", "-shared"])
    for flags in builds:
        rec = flight(flags)
        for name in ("x", "u"):
            assert getattr(rec, name).tobytes() == getattr(plain, name).tobytes(), (flags, name)


# -- the twins -----------------------------------------------------------------------------

def test_a_twin_is_the_whole_system_moved_by_the_stated_distance():
    shifts = [numerics.twin_perturbation(k) for k in range(1, 6)]
    assert np.array_equal(numerics.twin_perturbation(0), np.zeros(3))
    assert all(math.isclose(np.linalg.norm(d), numerics.TWIN_SHIFT_M, rel_tol=1e-12) for d in shifts)
    assert min(np.linalg.norm(a - b) for i, a in enumerate(shifts) for b in shifts[i + 1:]) > 1e-11  # other directions
    assert np.array_equal(numerics.twin_perturbation(3), shifts[2])  # seeded: the same on every call


def test_a_twin_flight_starts_moved_keeps_its_cable_and_records_its_index(params):
    ctrl = eshpc.QuadrotorSE3Controller(params)
    x0 = eshpc.hover_state(params)
    a = eshpc.simulate(ctrl, x0, 0.2, twin=0)
    b = eshpc.simulate(ctrl, x0, 0.2, twin=4)
    d = numerics.twin_perturbation(4)
    assert np.allclose(b.x[0, X.xL] - a.x[0, X.xL], d, rtol=0, atol=1e-15)
    assert np.allclose(b.x[0, X.xQ] - a.x[0, X.xQ], d, rtol=0, atol=1e-15)
    cable = lambda r: np.linalg.norm(r.x[0, X.xL] - r.x[0, X.xQ])
    assert abs(cable(b) - cable(a)) < 1e-15 and b.s[0] == a.s[0] == 1
    assert (a.metadata["twin"], b.metadata["twin"]) == (0, 4)
    assert np.array_equal(x0, eshpc.hover_state(params))  # the caller's state is not moved


def test_the_environment_makes_every_flight_a_twin(params, monkeypatch):
    ctrl = eshpc.QuadrotorSE3Controller(params)
    monkeypatch.setenv("ESHPC_TWIN", "4")
    env = eshpc.simulate(ctrl, eshpc.hover_state(params), 0.1)
    monkeypatch.delenv("ESHPC_TWIN")
    explicit = eshpc.simulate(ctrl, eshpc.hover_state(params), 0.1, twin=4)
    assert env.metadata["twin"] == 4 and env.x.tobytes() == explicit.x.tobytes()


def test_twin_gap_measures_distance_and_parting_time():
    from eshpc.sim.record import Record
    from eshpc.study.twins import PARTED_M, twin_gap

    t = np.linspace(0.0, 1.0, 11)
    x = np.zeros((11, 22))
    y = x.copy()
    y[:, X.xL.start] = np.where(t >= 0.6, 2 * PARTED_M * (t - 0.5) * 10, 1e-9)  # twice PARTED_M at 0.6 s, growing
    mk = lambda xs, n=11: Record(t=t[:n], x=xs[:n], u=np.zeros((n, 4)), s=np.ones(n, int), tension=np.zeros(n),
                                 F_L=np.zeros((n, 3)), F_Q=np.zeros((n, 3)), tau_ext=np.zeros((n, 3)))
    g = twin_gap(mk(x), mk(y))
    assert g["twin_parted_s"] == pytest.approx(0.6) and g["chaotic"]
    assert g["twin_gap_m"] == pytest.approx(2 * PARTED_M * 5) and g["twin_end_gap_m"] == g["twin_gap_m"]
    calm = twin_gap(mk(x), mk(x + 1e-9))
    assert math.isnan(calm["twin_parted_s"]) and not calm["chaotic"] and calm["twin_gap_m"] < 1e-8
    assert twin_gap(mk(x), mk(x, 7))["chaotic"]  # one of the two ended early (diverged)


def test_twin_outcomes_count_claims_with_their_interval():
    from scipy.stats import binomtest

    from eshpc.study.twins import TwinOutcome, twins_of

    a = TwinOutcome.of("a", [0, 1, 2, 3], [10.0, 40.0, 150.0, 160.0])
    b = TwinOutcome.of("b", [0, 1, 2, 3], [33.0, 33.0, 33.0, 33.0])
    assert (a.median, a.low, a.high, b.spread()) == (95.0, 10.0, 160.0, 0.0)
    s = a.paired_share(b, lambda x, y: x > y)
    assert (s.k, s.n, s.always, s.never) == (3, 4, False, False)
    lo, hi = s.interval
    ci = binomtest(3, 4).proportion_ci(method="wilson")
    assert lo == pytest.approx(ci.low) and hi == pytest.approx(ci.high)
    assert b.share(lambda v: v > 20).always and "4 of 4 twins" in b.share(lambda v: v > 20).text()
    with pytest.raises(ValueError, match="not over the same twins"):
        a.paired_share(TwinOutcome.of("c", [1, 2, 3, 4], [1, 2, 3, 4]), lambda x, y: True)
    with pytest.raises(ValueError, match="2 twins but 1 values"):
        TwinOutcome.of("d", [0, 1], [1.0])
    assert twins_of(3, base=5) == [5, 6, 7]
    with pytest.raises(ValueError, match="at least 1"):
        twins_of(0)
