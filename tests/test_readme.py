"""The README's layout is the tree: every module of the package and every tool is named in it, and
every file it names exists."""

from __future__ import annotations

import re

from tests.helpers import ROOT


def _layout() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    return section.split("```", 2)[1]


def test_the_readme_layout_names_every_module_and_tool():
    block = _layout()
    named = set(re.findall(r"[\w.-]+\.(?:py|c|json)\b", block))
    have = {p.name for p in (ROOT / "eshpc").rglob("*") if p.suffix in (".py", ".c", ".json")
            and "__pycache__" not in p.parts and not {"tuning-wide", "tuning-horizon"} & set(p.parts)  # one per study
            and p.name not in ("__init__.py", "__main__.py")}
    have |= {p.name for p in (ROOT / "tools").glob("*.py") if p.name != "__init__.py"}
    assert not have - named, f"in the tree but not in the README's layout: {sorted(have - named)}"
    assert not named - have - {"book_numbers_allowed.txt"}, f"named in the layout but not in the tree: {sorted(named - have)}"


def test_the_readme_layout_names_only_folders_that_exist():
    block = _layout()
    for folder in re.findall(r"^\s*([a-z_]+)/", block, flags=re.M):
        assert (ROOT / folder).is_dir() or any((ROOT / "eshpc").rglob(folder)), folder
