"""The verdict tables of a built book, as JSON: the claim and the verdict of every row of the
tables the first page pastes (*What is reproduced*) and of the Findings page, without their
measured numbers. Two builds (say one with ``ESHPC_TWIN=1`` or ``ESHPC_NUMERICS=native``) reach
the same conclusions when the two outputs are equal::

    python -m tools.verdict_tables _build/html > a.json
    python -m tools.verdict_tables other/_build/html > b.json && diff a.json b.json

``--words BUILD`` (the build directory, ``_build``) lists instead every text the pages glue into
their prose, each number in it replaced by ``#``: the words a page chose from its results ("larger",
"reproduced", "is chaotic"). Two builds whose lists differ worded a conclusion differently.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

PAGES = ("book/intro.html", "book/findings.html")


def verdict_rows(html_dir: Path) -> dict[str, list[dict]]:
    """Page -> the rows (claim columns and verdict) of each table with a 'verdict' column."""
    from bs4 import BeautifulSoup

    out = {}
    for page in PAGES:
        path = Path(html_dir) / page
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not built (run make book first)")
        soup = BeautifulSoup(path.read_text(encoding="utf-8"), "html.parser")
        rows = []
        for table in soup.find_all("table"):
            head = [th.get_text(" ", strip=True).lower() for th in table.find_all("th")]
            if "verdict" not in head:
                continue
            keep = [i for i, h in enumerate(head) if h in ("scenario", "experiment", "claim", "verdict")]
            for tr in table.find_all("tr"):
                cells = [td.get_text(" ", strip=True) for td in tr.find_all("td")]
                if len(cells) == len(head):
                    rows.append({head[i]: cells[i] for i in keep})
        out[page] = rows
    return out


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def glued_words(build: Path) -> dict[str, str]:
    """Glue name -> its text with every number replaced by '#', over the executed pages of the
    build's execution cache (``BUILD/.jupyter_cache``), for the glued values that are text."""
    out = {}
    pages = sorted(Path(build).glob(".jupyter_cache/executed/*/base.ipynb"))
    if not pages:
        raise FileNotFoundError(f"{build}: no executed pages in .jupyter_cache (run make book first)")
    for nb in pages:
        for cell in json.loads(nb.read_text(encoding="utf-8")).get("cells", []):
            for o in cell.get("outputs", []):
                book = o.get("metadata", {}).get("scrapbook")
                text = o.get("data", {}).get("application/papermill.record/text/plain")
                if book and isinstance(text, str) and re.search(r"[A-Za-z]{3}", text):
                    out[book["name"]] = _NUMBER.sub("#", text)
    return dict(sorted(out.items()))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.verdict_tables", description=__doc__.split("\n\n")[0],
                                 epilog="Two builds reach the same conclusions when the two outputs are equal.")
    ap.add_argument("path", type=Path, help="the built HTML (_build/html), or with --words the build (_build)")
    ap.add_argument("--words", action="store_true", help="list the words every page glues into its prose instead")
    args = ap.parse_args(argv)
    try:
        out = glued_words(args.path) if args.words else verdict_rows(args.path)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=1, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
