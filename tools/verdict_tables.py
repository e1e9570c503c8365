"""The verdict tables of a built book, as JSON: the claim and the verdict of every row of the
tables the first page pastes (*What is reproduced*) and of the Findings page, without their
measured numbers. Two builds (say one with ``ESHPC_TWIN=1`` or ``ESHPC_NUMERICS=native``) reach
the same conclusions when the two outputs are equal::

    python tools/verdict_tables.py _build/html > a.json
    python tools/verdict_tables.py other/_build/html > b.json && diff a.json b.json
"""

from __future__ import annotations

import json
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


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    print(json.dumps(verdict_rows(Path(argv[0])), indent=1, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
