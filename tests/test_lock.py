"""The lock file (constraints.txt): both README commands install from it, it pins every package of
their environment, and the installed environment is the locked one."""

from __future__ import annotations

import re
import tomllib

from eshpc.sim.provenance import lock_differences, read_lock

from tests.helpers import ROOT

LOCK = ROOT / "constraints.txt"


def _name(requirement: str) -> str:
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~;\[ ]", requirement, maxsplit=1)[0]).lower()


def test_the_installed_packages_are_the_locked_ones():
    """Fails as soon as a package of this environment is not at its pinned version."""
    assert lock_differences(LOCK) == []


def test_the_lock_pins_every_dependency_the_project_declares():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {_name(r) for r in project["dependencies"]}
    for extra in ("book", "test"):
        declared |= {_name(r) for r in project["optional-dependencies"][extra]}
    missing = declared - set(read_lock(LOCK))
    assert not missing, f"declared in pyproject.toml but not pinned in constraints.txt: {sorted(missing)}"


def test_both_readme_commands_install_from_the_lock():
    make = (ROOT / "Makefile").read_text()
    recipe = make.split("$(STAMP): pyproject.toml $(LOCK)", 1)[1].split("\n\n", 1)[0]
    assert "LOCK   := constraints.txt" in make
    installs = [ln for ln in recipe.splitlines() if "pip install" in ln]
    assert installs and all("-c $(LOCK)" in ln for ln in installs), installs
    assert "eshpc check-lock $(LOCK)" in recipe
    for target in ("book", "test"):
        assert re.search(rf"^{target}: \$\(STAMP\)", make, flags=re.M), target


def test_a_changed_pin_is_found(tmp_path):
    pins = read_lock(LOCK)
    changed = dict(pins, numpy="0.0.1")
    lock = tmp_path / "lock.txt"
    lock.write_text("# a comment\n\n" + "\n".join(f"{n}=={v}" for n, v in changed.items()) + "\n")
    assert [d for d in lock_differences(lock)] == ["numpy: locked at 0.0.1, installed " + pins["numpy"]]
