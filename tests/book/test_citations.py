"""The book cites only what the repository holds: no page points outside it, and every citation
key is in references.bib."""

from __future__ import annotations

import re

from tests.helpers import ROOT


def test_no_page_points_outside_the_repository():
    for page in sorted((ROOT / "book").glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for bad in ("../shared", "REFERENCE.md", "/work/"):
            assert bad not in text, f"{page.name} refers to {bad!r}, which a reader's clone does not hold"


def test_every_citation_is_in_the_bibliography():
    keys = set(re.findall(r"^@\w+\{([^,]+),", (ROOT / "references.bib").read_text(encoding="utf-8"), flags=re.M))
    cited = set()
    for page in (ROOT / "book").glob("*.md"):
        for group in re.findall(r"\{cite(?::\w+)?\}`([^`]+)`", page.read_text(encoding="utf-8")):
            cited |= {k.strip() for k in group.split(",")}
    assert cited and cited <= keys, sorted(cited - keys)
