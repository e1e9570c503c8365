"""Provenance attached to every saved result: package versions, how the numbers were made, machine,
git commit; and the check of the installed packages against the lock file (``constraints.txt``)."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from eshpc.numerics import NUMERIC_PACKAGES, kernel_cflags, numerics_key

__all__ = ["environment_info", "package_versions", "blas_info", "read_lock", "lock_differences", "PACKAGES"]

#: the packages whose versions every saved result records: those that change its numbers
#: (:data:`eshpc.numerics.NUMERIC_PACKAGES`) and those that draw or describe it
PACKAGES = ("eshpc", *NUMERIC_PACKAGES, "control", "matplotlib", "meshcat")


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[2]  # the repository: eshpc/sim/provenance.py -> ../../
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """The installed version of each package in ``names`` (None where it is not installed)."""
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def blas_info() -> list[dict]:
    """Each loaded BLAS: its library, version and the kernel it picked for this CPU
    (OpenBLAS's ``architecture``, which ``OPENBLAS_CORETYPE`` overrides): numpy's matrix
    products round by that kernel, so it belongs to a result's provenance."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # a declared dependency; without it the provenance says so
        return [{"error": "threadpoolctl is not installed"}]
    return [{k: d.get(k) for k in ("internal_api", "version", "architecture", "filepath")}
            for d in threadpool_info() if d.get("user_api") == "blas"]


def environment_info() -> dict:
    """Versions of Python and of every package the results depend on, how the numbers are made
    (:func:`eshpc.numerics.numerics_key`: compiler flags, CPU-specific mode, rounding twin; the BLAS
    kernels), the machine, the git commit of the code and the time (UTC)."""
    return {
        "python": platform.python_version(),
        "packages": package_versions(),
        "numerics": {**numerics_key(), "kernel_cflags_built": kernel_cflags(), "blas": blas_info(),
                     "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE")},
        "machine": {"platform": platform.platform(), "processor": platform.machine(),
                    "cpus": os.cpu_count()},
        "git_commit": _git_commit(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def read_lock(path: Path | str) -> dict[str, str]:
    """The ``name==version`` pins of a lock file (``constraints.txt``): canonical name -> version.
    Comments and blank lines are skipped; any other line is an error that names it."""
    pins = {}
    for i, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        name, sep, version = text.partition("==")
        if not sep or not name.strip() or not version.strip() or ";" in version:
            raise ValueError(f"{path}:{i}: {line!r} is not a 'name==version' pin")
        pins[_canonical(name)] = version.strip()
    return pins


def lock_differences(path: Path | str) -> list[str]:
    """How the installed packages differ from the lock file at ``path``: one line per package
    that is pinned there but installed at another version or not at all (empty: they match)."""
    out = []
    for name, want in sorted(read_lock(path).items()):
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            out.append(f"{name}: locked at {want}, not installed")
            continue
        if have != want:
            out.append(f"{name}: locked at {want}, installed {have}")
    return out


def _canonical(name: str) -> str:
    """A distribution's name as PEP 503 compares them (case, '-', '_' and '.' alike)."""
    import re

    return re.sub(r"[-_.]+", "-", name.strip()).lower()

