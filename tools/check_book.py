"""After a build: every page of _toc.yml exists as HTML, its images and animations
are there, no page shows an execution error, every notebook page offers its ``.ipynb``
download, and the API reference documents every public name of every module.
Exit 1 with a list otherwise."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def toc_files(toc: Path) -> list[str]:
    return re.findall(r"^\s*(?:-\s*)?(?:file|root):\s*(\S+)", toc.read_text(), flags=re.M)


#: modules the API reference does not document on their own: the CLI entry point, and the
#: two packages whose names are all re-exports (tabled on the page, documented at their home)
API_SKIP = ("eshpc.__main__", "eshpc", "eshpc.control.mpc")


def is_notebook(page: str) -> bool:
    """A page with a kernel in its front matter is a notebook (executed, downloadable)."""
    src = ROOT / f"{page}.md"
    return src.is_file() and "kernelspec:" in src.read_text(encoding="utf-8").split("\n---", 1)[0]


def public_names() -> dict[str, list[str]]:
    """Every module of the package with its ``__all__``, and the HTML id autodoc gives each
    name where it is documented (its defining module)."""
    import importlib
    import pkgutil

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import eshpc
    from eshpc.viz.notebook import documented_at

    return {info.name: [documented_at(info.name, name) for name in getattr(importlib.import_module(info.name), "__all__", [])]
            for info in pkgutil.walk_packages(eshpc.__path__, "eshpc.") if info.name not in API_SKIP}


def api_missing(html: Path) -> list[str]:
    """Modules and public names with no entry on the API reference page."""
    if not html.is_file():
        return [f"no API reference page at {html}"]
    ids = set(re.findall(r'id="([^"]+)"', html.read_text(encoding="utf-8")))
    missing = []
    for module, names in public_names().items():
        if f"module-{module}" not in ids:
            missing.append(f"API reference: module {module} not documented")
        missing += [f"API reference: {n} not documented" for n in names if n not in ids]
    return missing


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
        if is_notebook(page):
            nb = html_dir / "_sources" / f"{page}.ipynb"
            if not nb.is_file() or nb.stat().st_size < 500:
                problems.append(f"{page}: no downloadable notebook at {nb}")
            elif f'{Path(page).name}.ipynb"' not in text:
                problems.append(f"{page}: the page does not link its .ipynb download")
    problems += api_missing(html_dir / "book" / "api.html")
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
