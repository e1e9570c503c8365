"""How the package's numbers are made, in one place: the compiler flags of every library it
compiles, the rounding twin of a flight, and the packages whose versions change the numbers.

**Portable by default.** The CasADi code and the condensing kernel are compiled for plain x86-64
(or the machine's baseline elsewhere) with ``-ffp-contract=off``: no ``-march=native``, and no
fused multiply-add contracted by the compiler, which GCC does by default wherever the target has
FMA (``-ffp-contract=fast`` outside ISO mode). Every operation then rounds as the C source says,
so a library gives the same bits on any CPU that runs it. Where the CPU has AVX2 the kernel is
built with ``-mavx2`` too, which vectorises wider without FMA or reordering and so rounds exactly
as the plain build (tested bit for bit). ``ESHPC_NUMERICS=native`` opts into
``-O3 -march=native`` for the kernel (vectorised, with FMA where the CPU has it): faster, and
CPU-dependent in its last bits. The mode, its flags and, for ``native``, the CPU's identity are
part of every library name, trial-store key and book-cache key (:func:`numerics_key`), and of the
provenance of every saved result.

**The rounding twin.** Rounding is not the only path to other bits: numpy's BLAS and SIMD
loops pick kernels by CPU too. A result that a change in the last bits can flip is chaotic, and
no choice of flags makes it a fact. :func:`twin_perturbation` gives the initial state of a
flight's twin ``k``: the whole vehicle and payload moved by ``TWIN_SHIFT_M`` = 1e-9 m in a
seeded direction, some 4.5e6 ulp of a position of 1 m, so it dominates every rounding
difference a machine could make and grows, or dies out, as they would. ``ESHPC_TWIN=k`` flies
every flight of a process as its twin ``k`` (``0``, the default, is the flight itself): the book
and the experiment tests run under it to show that their verdicts survive rounding.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform

import numpy as np

__all__ = ["numerics_mode", "numerics", "casadi_cflags", "kernel_cflags", "kernel_flag_candidates", "has_avx2",
           "cpu_identity", "numerics_key",
           "twin_index", "twin_perturbation", "TWIN_SHIFT_M", "NUMERIC_PACKAGES", "MODES"]

#: ``ESHPC_NUMERICS`` values: 'portable' (the default: the same bits on any CPU) or 'native'
MODES = ("portable", "native")
#: how far a flight's twin starts from it [m]: the whole system translated by this much
TWIN_SHIFT_M = 1e-9
#: the packages whose versions change a flight's numbers: every trial-store key, every book-cache
#: key and every result's provenance records them (the lock file pins them, with all the rest)
NUMERIC_PACKAGES = ("casadi", "numpy", "scipy", "filterpy", "daqp")

# Compiler flags. CasADi's generated code: -Og (it is straight-line arithmetic, which -Og schedules
# as well as -O2 at a quarter of the compile time, measured in eshpc.model.codegen). The kernel: -O3,
# whose vectorisation keeps IEEE semantics (GCC reorders no floating-point sum without -ffast-math).
_PORTABLE = ["-ffp-contract=off"]
_CASADI_FLAGS = ["-Og", *_PORTABLE, "-fPIC", "-shared"]
_KERNEL_FLAGS = {"portable": ["-O3", *_PORTABLE, "-fPIC", "-shared"],
                 "native": ["-O3", "-march=native", "-fPIC", "-shared"]}
# On an x86-64 CPU with AVX2 the portable kernel is built with -mavx2 too: four doubles per
# instruction instead of two, and still no FMA (-mavx2 does not imply -mfma) and no reordering, so
# it rounds exactly as the baseline build (tests/test_numerics.py flies both and compares the bits).
# It gives back most of what -march=native was faster by (the condensing median 0.19 ms against
# 0.28 ms for the baseline build and 0.19-0.21 ms native, measured interleaved on an AMD EPYC).
_PORTABLE_AVX2 = ["-O3", "-mavx2", *_PORTABLE, "-fPIC", "-shared"]


def numerics_mode() -> str:
    """``$ESHPC_NUMERICS``: 'portable' (default) or 'native'; anything else is an error."""
    mode = os.environ.get("ESHPC_NUMERICS", "portable").strip().lower() or "portable"
    if mode not in MODES:
        raise ValueError(f"ESHPC_NUMERICS={mode!r} is not a numerics mode; use one of {', '.join(MODES)} "
                         "(portable: the same bits on any CPU; native: -march=native, faster, CPU-dependent)")
    return mode


@contextlib.contextmanager
def numerics(mode: str):
    """``ESHPC_NUMERICS=mode`` inside the block: a solver built there loads that mode's kernel
    (to compare the two in one process); the previous setting is restored after it."""
    if mode not in MODES:
        raise ValueError(f"numerics mode must be one of {', '.join(MODES)}, got {mode!r}")
    old = os.environ.get("ESHPC_NUMERICS")
    os.environ["ESHPC_NUMERICS"] = mode
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("ESHPC_NUMERICS", None)
        else:
            os.environ["ESHPC_NUMERICS"] = old


def casadi_cflags() -> list[str]:
    """Flags of the CasADi-generated libraries (portable in both modes: the gain of -march=native
    on straight-line generated code was within noise, and they are most of the numbers)."""
    return list(_CASADI_FLAGS)


def kernel_cflags(mode: str | None = None) -> list[str]:
    """Flags of the hand-written C kernels (``condense.c``) in ``mode`` (default: the current one):
    in 'portable' mode the AVX2 build where the CPU has AVX2 (:func:`has_avx2`), which rounds as the
    baseline build does; :func:`kernel_flag_candidates` lists what is tried, in order."""
    return list(kernel_flag_candidates(mode)[0])


def kernel_flag_candidates(mode: str | None = None) -> list[list[str]]:
    """The kernel's flags to try in ``mode``, best first; the next is used if the compiler refuses
    one (-march=native or -mavx2 on a compiler that does not know them)."""
    mode = numerics_mode() if mode is None else mode
    if mode not in MODES:
        raise ValueError(f"numerics mode must be one of {', '.join(MODES)}, got {mode!r}")
    base = list(_KERNEL_FLAGS["portable"])
    if mode == "native":
        return [list(_KERNEL_FLAGS["native"]), base]
    return [list(_PORTABLE_AVX2), base] if has_avx2() else [base]


def has_avx2() -> bool:
    """Whether this is an x86-64 CPU that reports AVX2 (Linux's /proc/cpuinfo flags)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    flags = next((ln for ln in cpu_identity().splitlines() if ln.split(":")[0].strip() == "flags"), "")
    return "avx2" in flags.split(":", 1)[-1].split()


@functools.lru_cache(maxsize=1)
def cpu_identity() -> str:
    """What -march=native compiles for: the CPU's model and feature flags (Linux), else the
    platform's machine and processor names."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f.read().split("\n\n")[0].splitlines()
                     if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags", "Features", "CPU part")]
        if lines:
            return "\n".join(lines)
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


def twin_index() -> int:
    """``$ESHPC_TWIN``: which rounding twin every flight of this process is (0: none)."""
    raw = os.environ.get("ESHPC_TWIN", "0").strip() or "0"
    try:
        k = int(raw)
    except ValueError:
        k = -1
    if k < 0:
        raise ValueError(f"ESHPC_TWIN={raw!r} must be a whole number >= 0 (0: the flights themselves, "
                         f"k >= 1: every flight moved by {TWIN_SHIFT_M:g} m in direction k)")
    return k


def twin_perturbation(k: int) -> np.ndarray:
    """The shift [m] of twin ``k``'s vehicle and payload (3-vector, length ``TWIN_SHIFT_M``; zero
    for k = 0). A translation keeps the cable's length and mode exactly, so every twin is a valid
    initial state; its direction is drawn from ``default_rng(k)``, the same on every machine."""
    k = int(k)
    if k < 0:
        raise ValueError(f"twin index must be >= 0, got {k}")
    if k == 0:
        return np.zeros(3)
    d = np.random.default_rng([0x7417, k]).standard_normal(3)
    return TWIN_SHIFT_M * d / np.linalg.norm(d)


def numerics_key() -> dict:
    """What, beyond the code and the package versions, decides a result's bits: the mode, both
    sets of flags, the CPU for 'native', the twin. Part of every store and cache key."""
    mode = numerics_mode()
    # portable: the baseline flags name the numbers on every CPU (the AVX2 build rounds the same)
    kernel = _KERNEL_FLAGS["portable"] if mode == "portable" else kernel_cflags(mode)
    key = {"mode": mode, "casadi_cflags": casadi_cflags(), "kernel_cflags": list(kernel)}
    if mode == "native":
        key["cpu"] = hashlib.sha256(cpu_identity().encode()).hexdigest()[:16]
    if twin_index():
        key["twin"] = twin_index()
    return key
