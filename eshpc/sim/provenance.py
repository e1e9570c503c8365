"""Provenance attached to every saved result: package versions, machine, git commit."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["environment_info", "package_versions", "PACKAGES"]

#: the packages whose versions every saved result records
PACKAGES = ("eshpc", "casadi", "numpy", "scipy", "control", "filterpy", "matplotlib", "meshcat")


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


def environment_info() -> dict:
    """Versions of Python and of every package the results depend on, the machine,
    the git commit of the code and the time (UTC)."""
    return {
        "python": platform.python_version(),
        "packages": package_versions(),
        "machine": {"platform": platform.platform(), "processor": platform.machine(),
                    "cpus": os.cpu_count()},
        "git_commit": _git_commit(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
