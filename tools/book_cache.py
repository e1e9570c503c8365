r"""Keep the book's execution cache only while nothing it depends on has changed.

``make book`` executes the pages with MyST-NB's cache (``execute_notebooks: cache``): a page
whose code cells are unchanged is not executed again, its stored outputs are rendered. That
cache keys a page by its own code cells only. It does not notice a changed ``eshpc`` package, a
changed dependency, FAST against full mode, or a page that reads what another page's code
produced -- on its own it would show stale results. This script runs before every build and
empties the cache unless all of these are exactly as when the cache was filled:

- ``package``: the SHA-256 of eshpc's source and data (``eshpc.study.trial_store.code_hash``);
- ``versions``: Python and the packages that change the numbers or the rendering;
- ``mode``: FAST or full (``ESHPC_FAST``), and ``ESHPC_BOOK_BUILD``;
- ``pages``: the code cells (source and metadata) of every page in ``_toc.yml``, so a code
  change on any page re-executes every page (pages paste each other's results);
- ``inputs``: ``_toc.yml`` and ``_config.yml``;
- the animations the pages wrote (``book/_static/anim``) must still be there.

A file that one page reads (``PAGE_INPUTS``: the first page's table of page times) re-executes
that page alone when it changes: its record is removed from the cache, the others are kept.

So a prose-only edit keeps every page's outputs (the rebuild only renders), and any other change
re-executes everything, its long studies then coming from the trial stores, which are keyed by
the same code hash (``eshpc.viz.notebook.study_store``). Usage::

    python -m tools.book_cache _build        # before jupyter-book build (make book does this)

Prints one line: kept, or emptied and why. The key is written atomically.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

from tools.check_book import is_notebook, toc_files

ROOT = Path(__file__).resolve().parent.parent
FORMAT = "eshpc-book-cache/1"
KEY_FILE = "eshpc-key.json"
#: files a single page reads at execution time (written by tools, not by other pages)
PAGE_INPUTS = {"book/intro": ("book/_static/page_times.json",)}
#: packages whose versions the outputs depend on beyond those that change the numbers
#: (``eshpc.numerics.NUMERIC_PACKAGES``, the one list of those): what draws and renders them
RENDERING = ("matplotlib", "meshcat", "control", "optuna", "jupyter-book", "myst-nb", "sphinx", "ipykernel")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def page_code(path: Path) -> str:
    """SHA-256 of a MyST notebook's code cells (source and metadata) and its kernel, read the way
    MyST-NB reads them."""
    from myst_nb.core.read import read_myst_markdown_notebook

    nb = read_myst_markdown_notebook(path.read_text(encoding="utf-8"))
    cells = [{"source": c.source, "metadata": c.get("metadata", {})} for c in nb.cells if c.cell_type == "code"]
    blob = json.dumps({"kernel": nb.metadata.get("kernelspec", {}), "cells": cells}, sort_keys=True, default=str)
    return _sha(blob.encode())


def current_key(root: Path = ROOT) -> dict:
    """What the cached outputs depend on, component by component."""
    from importlib.metadata import PackageNotFoundError, version

    from eshpc.numerics import NUMERIC_PACKAGES, numerics_key
    from eshpc.runmode import fast_mode
    from eshpc.study.trial_store import code_hash

    def ver(name: str) -> str | None:
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    pages = {}
    for page in toc_files(root / "_toc.yml"):
        src = root / f"{page}.md"
        pages[page] = (page_code(src) if is_notebook(page, root) else "no code") if src.is_file() else "missing"
    inputs = {}
    for f in [root / "_toc.yml", root / "_config.yml"]:
        inputs[str(f.relative_to(root))] = _sha(f.read_bytes()) if f.is_file() else "missing"
    page_inputs = {}
    for page, files in PAGE_INPUTS.items():
        blob = b"".join(f.encode() + b"\0" + ((root / f).read_bytes() if (root / f).is_file() else b"missing")
                        for f in files)
        page_inputs[page] = _sha(blob)
    return {
        "format": FORMAT,
        "package": code_hash(),
        "versions": {"python": platform.python_version(), **{n: ver(n) for n in (*NUMERIC_PACKAGES, *RENDERING)}},
        "mode": {"fast": bool(fast_mode()), "book_build": os.environ.get("ESHPC_BOOK_BUILD", ""),
                 "numerics": numerics_key()},
        "pages": pages,
        "inputs": inputs,
        "page_inputs": page_inputs,
    }


def _changes(old: dict, new: dict) -> list[str]:
    out = []
    for part in ("format", "package", "versions", "mode", "pages", "inputs"):
        a, b = old.get(part), new.get(part)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            names = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            out.append(f"{part} ({', '.join(names[:4])}{', ...' if len(names) > 4 else ''})")
        else:
            out.append(part)
    return out


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".key-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def refresh(build: Path, root: Path = ROOT, *, anim_dir: Path | None = None) -> tuple[bool, str]:
    """Empty ``build/.jupyter_cache`` unless its recorded key equals the current one (and the
    animations are in place); record the current key. Returns (kept, message)."""
    cache = Path(build) / ".jupyter_cache"
    key = current_key(root)
    anim = anim_dir if anim_dir is not None else root / "book" / "_static" / "anim"
    record = cache / KEY_FILE
    why: list[str] = []
    if not cache.is_dir():
        why = ["no cache yet"]
    else:
        try:
            old = json.loads(record.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if not isinstance(old, dict):
            why = ["no readable key"]
        else:
            why = _changes(old, key)
        if not why and not (anim.is_dir() and any(anim.iterdir())):
            why = [f"the animations in {anim} are missing"]
    if why and cache.is_symlink():
        raise SystemExit(f"error: {cache} is a symbolic link; remove it (the cache must be a directory of the build)")
    if why and cache.exists():
        shutil.rmtree(cache)
    cache.mkdir(parents=True, exist_ok=True)
    _write_atomic(record, json.dumps(key, indent=1, sort_keys=True))
    if not why:
        stale = [p for p in key["page_inputs"] if old.get("page_inputs", {}).get(p) != key["page_inputs"][p]]
        for page in stale:
            _forget_page(cache, root / (page + ".md"))
        again = f"; {', '.join(stale)} executes again (a file it reads changed)" if stale else ""
        return True, f"book execution cache kept: only prose changed since it was filled ({cache}){again}"
    return False, f"book execution cache emptied ({'; '.join(why)}): every page executes"


def _forget_page(cache: Path, source: Path) -> None:
    """Remove the cached execution of one page (matched by its code cells, as MyST-NB keys it)."""
    from jupyter_cache import get_cache
    from myst_nb.core.read import read_myst_markdown_notebook

    if not source.is_file():
        return
    jc = get_cache(str(cache))
    try:
        record = jc.match_cache_notebook(read_myst_markdown_notebook(source.read_text(encoding="utf-8")))
    except KeyError:
        return  # not cached: it executes anyway
    jc.remove_cache(record.pk)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("build", type=Path, help="the build directory (make book: _build)")
    args = ap.parse_args(argv)
    if args.build.exists() and not args.build.is_dir():
        ap.error(f"{args.build} is not a directory")
    _, msg = refresh(args.build)
    print(msg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
