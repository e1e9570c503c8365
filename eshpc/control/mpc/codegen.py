"""Compile CasADi Functions to C once and cache the shared library on disk.

The cache key is a hash of the Function's serialised form, the CasADi version and the
compiler flags, so a changed model or option builds a new library and a later process
loads the old one in milliseconds. Without a C compiler the Function is used as is
(interpreted, several times slower), with a warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiled"]

CFLAGS = ["-O2", "-fPIC", "-shared"]  # no -march=native: a cached library must run on any x86-64


def cache_dir() -> Path:
    """``$ESHPC_CACHE`` or ``~/.cache/eshpc``."""
    return Path(os.environ.get("ESHPC_CACHE", Path.home() / ".cache" / "eshpc"))


def compiled(fn: ca.Function, *, verbose: bool = True) -> tuple[ca.Function, dict]:
    """The compiled (cached) version of ``fn`` and a dict with ``cached`` and ``build_s``."""
    key_src = fn.serialize() + ca.__version__ + " ".join(CFLAGS)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    d = cache_dir()
    so = d / f"{fn.name()}_{key}.so"
    info = {"cached": so.is_file(), "build_s": 0.0, "path": str(so)}
    if not so.is_file():
        cc = shutil.which(os.environ.get("CC", "gcc"))
        if cc is None:
            warnings.warn("no C compiler found (set CC or install gcc): using the slower interpreted CasADi Function",
                          RuntimeWarning, stacklevel=2)
            info["interpreted"] = True
            return fn, info
        d.mkdir(parents=True, exist_ok=True)
        if verbose:
            print(f"eshpc: compiling {fn.name()} to C once (cached in {d}) ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        csrc = d / f"{fn.name()}_{key}_p{os.getpid()}.c"  # per process: parallel builds never share a file
        cwd = os.getcwd()
        try:
            os.chdir(d)  # CasADi writes the file into the working directory
            fn.generate(csrc.name)
        finally:
            os.chdir(cwd)
        tmp = so.with_suffix(f".{os.getpid()}.tmp")
        proc = subprocess.run([cc, *CFLAGS, str(csrc), "-o", str(tmp), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {csrc} failed:\n{proc.stderr[-2000:]}")
        os.replace(tmp, so)  # atomic: parallel processes never load a half-written library
        csrc.unlink(missing_ok=True)
        info["build_s"] = time.perf_counter() - start
        if verbose:
            print(f"eshpc: built {so.name} in {info['build_s']:.1f} s", file=sys.stderr, flush=True)
    return ca.external(fn.name(), str(so)), info
