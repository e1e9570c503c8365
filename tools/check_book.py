"""After a build: every page of _toc.yml exists as HTML, its images and animations
are there, and no page shows an execution error. Exit 1 with a list otherwise."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def toc_files(toc: Path) -> list[str]:
    return re.findall(r"^\s*(?:-\s*)?(?:file|root):\s*(\S+)", toc.read_text(), flags=re.M)


def check(html_dir: Path) -> list[str]:
    problems = []
    for page in toc_files(ROOT / "_toc.yml"):
        html = html_dir / f"{page}.html"
        if not html.is_file():
            problems.append(f"{page}: no {html}")
            continue
        text = html.read_text(encoding="utf-8")
        for src in re.findall(r'<img[^>]+src="([^"]+)"', text):
            if src.startswith("data:") or src.startswith("http"):
                continue
            if not (html.parent / src).resolve().is_file():
                problems.append(f"{page}: image {src} missing")
        for src in re.findall(r'<iframe[^>]+src="([^"]+)"', text):
            target = (html.parent / src).resolve()
            if not target.is_file() or target.stat().st_size < 10_000:
                problems.append(f"{page}: animation {src} missing or empty")
        if "Traceback (most recent call last)" in text or 'class="output traceback' in text:
            problems.append(f"{page}: shows a traceback")
    return problems


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: check_book.py BUILD_HTML_DIR", file=sys.stderr)
        return 2
    html_dir = Path(argv[1])
    if not html_dir.is_dir():
        print(f"error: {html_dir} is not a directory; build the book first (make book)", file=sys.stderr)
        return 2
    problems = check(html_dir)
    pages = toc_files(ROOT / "_toc.yml")
    if problems:
        print("book check FAILED:\n  " + "\n  ".join(problems))
        return 1
    print(f"book check: {len(pages)} pages, their images and animations are present")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
