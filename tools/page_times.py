r"""Each notebook page's execution time, read from a built book, into ``book/_static/page_times.json``.

Where the times come from. MyST-NB (1.x) executes every notebook page while Sphinx reads it
and keeps, per page, the record of that execution in the Sphinx environment:
``env.nb_metadata[docname]["exec_data"]`` with ``runtime`` (seconds, the notebook's execution
alone, not its rendering), ``mtime`` (when it ran) and ``succeeded``
(``myst_nb.core.execute.direct``, ``myst_nb.sphinx_.NbMetadataCollector``). The environment is
pickled to ``<build>/.doctrees/environment.pickle``; this script reads it there. (It is the
same record MyST-NB's ``nb-exec-table`` directive prints, which can show only the build it is
part of; the book wants the full and the FAST run side by side.) In which mode a page ran is
read from that page's built HTML: every chapter shows a *FAST mode* or *Full run* banner
(``eshpc.viz.notebook.mode_banner``); a page without one (the first page, the API reference)
takes the mode of the build it ran in, if the build's banners agree on one.

Usage, after a build (``make book`` builds into ``_build``; a build with ``--path-output DIR``
into ``DIR/_build``)::

    python -m tools.page_times _build              # writes book/_static/page_times.json

Pages executed several at a time. ``make book`` executes the pages two at a time before the
build renders them (``tools/pre_execute.py``); a page's time is then its wall time while
sharing the machine, and the sum of the pages' times is more than the execution took. That run
logs itself in ``<build>/pre_execute.json``; when the log covers exactly the pages measured
here, with the same times, the entry records ``jobs`` (pages at once) and ``wall`` (the
execution's wall time, seconds), and the first page says so beside the table. Otherwise
``jobs`` is None: the times come from builds that executed the pages one after another or
from more than one run.

The JSON keeps one entry per mode (``"full"``, ``"FAST"``); a build updates the entry of the
mode its pages ran in and leaves the other, so running it after a full and after a FAST build
fills both columns of the table on the book's first page (``page_time_rows``). Nothing is
typed by hand: a mode never measured is reported as such.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "book" / "_static" / "page_times.json"
FORMAT = "eshpc-page-times/1"
MODES = ("full", "FAST")
#: tools/pre_execute.py's log of the run that executed the pages, in the build directory
RUN_LOG = "pre_execute.json"
RUN_LOG_FORMAT = "eshpc-pre-execute/1"
#: the banner's title: an admonition title in the book, bold text in a plain notebook
BANNER = re.compile(r">\s*(FAST mode|Full run)\.?\s*</")


def page_mode(html: Path) -> str | None:
    """``"FAST"`` or ``"full"`` from the mode banner of a built page; None if it has none."""
    if not html.is_file():
        return None
    found = set(BANNER.findall(html.read_text(encoding="utf-8")))
    if len(found) != 1:  # no banner (or, impossibly, both)
        return None
    return "FAST" if found == {"FAST mode"} else "full"


def read_exec_data(build: Path) -> dict[str, dict]:
    """docname -> MyST-NB's execution record, from the build's pickled Sphinx environment."""
    pickled = build / ".doctrees" / "environment.pickle"
    if not pickled.is_file():
        raise FileNotFoundError(f"no Sphinx environment at {pickled}; build the book first")
    with pickled.open("rb") as fh:
        env = pickle.load(fh)  # a file this machine's own build wrote (needs sphinx importable)
    meta = getattr(env, "nb_metadata", {}) or {}
    return {doc: dict(m["exec_data"]) for doc, m in meta.items() if m.get("exec_data")}


def _commit(repo: Path = ROOT) -> str | None:
    """The commit of the checkout that was built (the build directory's parent), not of this tool's."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def run_log(build: Path) -> dict | None:
    """``tools/pre_execute.py``'s log of the run that executed the pages, or None."""
    try:
        doc = json.loads((build / RUN_LOG).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == RUN_LOG_FORMAT else None


def _parallel_run(log: dict | None, pages: dict[str, float]) -> tuple[int | None, float | None]:
    """(pages at once, wall seconds) of the one pre-executed run that produced exactly these
    page times; (None, None) when there is none (executed one at a time, or by several runs)."""
    if not log or not isinstance(log.get("pages"), dict):
        return None, None
    ran = log["pages"]
    if set(ran) != set(pages):
        return None, None
    try:
        same = all(abs(float(ran[p]["seconds"]) - t) <= 0.15 for p, t in pages.items())
        return (int(log["jobs"]), round(float(log["wall_s"]), 1)) if same else (None, None)
    except (KeyError, TypeError, ValueError):
        return None, None


def measure(build: Path) -> dict[str, dict]:
    """mode -> {"pages": {docname: seconds}, "measured": ISO date of the latest run, ...} for the
    pages of this build that executed successfully and show a mode banner."""
    html = build / "html"
    runs = {doc: data for doc, data in read_exec_data(build).items()
            if data.get("succeeded") and data.get("runtime") is not None}
    modes = {doc: page_mode(html / f"{doc}.html") for doc in runs}
    # a page without a banner (the first page, the API reference) ran in the same build: it
    # takes the build's mode when every page that has a banner agrees on it
    build_modes = {m for m in modes.values() if m is not None}
    out: dict[str, dict] = {}
    for doc, data in sorted(runs.items()):
        mode = modes[doc] or (next(iter(build_modes)) if len(build_modes) == 1 else None)
        if mode is None:
            continue
        entry = out.setdefault(mode, {"pages": {}, "mtime": 0.0})
        entry["pages"][doc] = round(float(data["runtime"]), 1)
        entry["mtime"] = max(entry["mtime"], float(data.get("mtime") or 0.0))
    commit, cpus = _commit(build.resolve().parent), os.cpu_count()
    log = run_log(build)
    for entry in out.values():
        entry["measured"] = _dt.datetime.fromtimestamp(entry.pop("mtime")).strftime("%Y-%m-%d %H:%M")
        jobs, wall = _parallel_run(log, entry["pages"])
        entry.update(commit=commit, cpus=cpus, total=round(sum(entry["pages"].values()), 1), jobs=jobs, wall=wall)
    return out


def load(path: Path = OUT) -> dict:
    """The stored times (an empty record if there is none or it is not ours)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"format": FORMAT}
    return data if isinstance(data, dict) and data.get("format") == FORMAT else {"format": FORMAT}


def update(build: Path, path: Path = OUT) -> dict:
    """Measure ``build`` and merge it into ``path``: the modes it ran in are replaced."""
    data = load(path)
    data.update(measure(build))
    Path(path).write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return data


def page_time_rows(data: dict, pages: list[str]) -> list[dict]:
    """The table of the book's first page: one row per page, a column per mode (seconds, or
    *not measured*)."""
    def cell(mode: str, page: str) -> str:
        t = data.get(mode, {}).get("pages", {}).get(page)
        return "not measured" if t is None else (f"{t:.0f} s" if t >= 10 else f"{t:.1f} s")
    return [{"page": page, **{f"{mode} run": cell(mode, page) for mode in MODES}} for page in pages]


def toc_pages(toc: Path = ROOT / "_toc.yml") -> list[str]:
    return re.findall(r"^\s*(?:-\s*)?(?:file|root):\s*(\S+)", toc.read_text(), flags=re.M)


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="page_times.py", description=(
        "Read each page's execution time from a built book (MyST-NB's records in the Sphinx "
        "environment) and merge them into the page-times JSON, keeping the other mode's entry."))
    ap.add_argument("build", type=Path, help="the build directory (holds .doctrees/ and html/), e.g. _build")
    ap.add_argument("out", type=Path, nargs="?", default=OUT, help=f"the JSON to update (default {OUT})")
    args = ap.parse_args(argv[1:])
    build = args.build
    if (build / "_build").is_dir() and not (build / ".doctrees").is_dir():
        build = build / "_build"  # given the --path-output directory
    try:
        data = update(build, args.out)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for mode in MODES:
        if mode in data:
            e = data[mode]
            how = (f", {e['jobs']} at a time: {e['wall']:.0f} s of wall time" if e.get("jobs") else "")
            print(f"{mode}: {len(e['pages'])} pages, {e['total']:.0f} s in all{how}, measured {e['measured']} ({e['commit']})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
