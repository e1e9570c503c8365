"""Small helpers for the book's pages: the FAST-mode banner and embedded animations."""

from __future__ import annotations

import html
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

from eshpc.runmode import fast_mode
from eshpc.study.trial_store import TrialStore

if TYPE_CHECKING:
    from eshpc.study.trial_store import TrialStore

__all__ = ["study_store", "mode_banner", "animation_path", "animation_bundle", "show_animation", "markdown_table", "glue_table", "table_markdown",
           "documented_at", "sci"]


def _in_book() -> bool:
    """True while ``make book`` (or the tests' book build) executes the page."""
    return os.environ.get("ESHPC_BOOK_BUILD") == "1"


def study_store(kind: str) -> TrialStore | None:
    """Where a page keeps the finished trials of a long study between builds, so that a rebuild
    after a prose change reruns no flight: ``$ESHPC_STUDY_STORE/<kind>`` if set, else during a
    book build ``_build/.eshpc-trials/<kind>`` of the repository, else None (compute everything).
    Each trial's key holds the SHA-256 of the package's source and the dependency versions
    (:mod:`eshpc.study.trial_store`): a changed package recomputes, a stale result is never shown."""
    root = os.environ.get("ESHPC_STUDY_STORE")
    if root:
        return TrialStore(Path(root) / kind, kind)
    if _in_book():
        return TrialStore(Path(__file__).resolve().parents[2] / "_build" / ".eshpc-trials" / kind, kind)
    return None


def mode_banner() -> None:
    """Display, at the top of a page, whether it ran in FAST mode (a MyST admonition in the
    book; plain Markdown in a downloaded notebook, where MyST directives do not render)."""
    from IPython.display import Markdown, display

    if fast_mode():
        title, kind = "FAST mode", "warning"
        body = ("This page was executed with `ESHPC_FAST=1`: sample counts and flight durations are "
                "shortened. Run `make book` for the full-size results.")
    else:
        title, kind = "Full run", "tip"
        body = "This page was executed at full size (not in FAST mode)."
    if _in_book():
        display(Markdown(f"```{{admonition}} {title}\n:class: {kind}\n{body}\n```"))
    else:
        display(Markdown(f"> **{title}.** {body}"))


def animation_path(name: str) -> Path:
    """Where a page writes animation ``name`` (an ``.html`` file): ``_static/anim/``
    next to the page (the book's pages run in ``book/``)."""
    if not name.endswith(".html") or "/" in name or "\\" in name:
        raise ValueError(f"animation name must be a plain file name ending in .html, got {name!r}")
    return Path(os.environ.get("ESHPC_STATIC_DIR", "_static")) / "anim" / name


def animation_bundle(path: Path | str, height: int = 480, title: str = "meshcat animation") -> dict[str, str]:
    """The display bundle of a saved meshcat page: an iframe (``text/html``) for the HTML book
    and Jupyter, and the still frame with where to find the animation (``text/markdown``),
    which the PDF shows instead (the book's LaTeX build prefers Markdown to HTML).

    In the built book (``ESHPC_BOOK_BUILD=1``, set by ``make book``) the iframe loads the copy
    Sphinx places in ``_build/html/_static``; in a live notebook the page is inlined
    (``srcdoc``) so it plays without a file server. The link in the PDF points to
    ``$ESHPC_BOOK_URL/_static/anim/<name>`` when that variable names where the HTML book is
    served, else to the file in the local HTML build."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no animation at {path}; write it with eshpc.viz.animation.animate_record first")
    style = f'width="100%" height="{int(height)}" style="border:1px solid #ccc" title="{html.escape(title)}"'
    if _in_book():
        tag = f'<iframe class="eshpc-animation" src="../_static/anim/{path.name}" {style}></iframe>'
    else:
        doc = html.escape(path.read_text(encoding="utf-8"), quote=True)
        tag = f'<iframe class="eshpc-animation" srcdoc="{doc}" {style}></iframe>'
    still = path.with_suffix(".png")
    base = os.environ.get("ESHPC_BOOK_URL", "").rstrip("/")
    where = (f"[{title}, 3D animation]({base}/_static/anim/{path.name})" if base else
             f"{title}: the 3D animation is `_static/anim/{path.name}` of the HTML book (`make book`)")
    md = (f"![Still frame: {title}]({still.as_posix()})\n\n{where}" if still.is_file() else where)
    return {"text/html": tag, "text/markdown": md, "text/plain": f"<meshcat animation {path.name}>"}


def show_animation(path: Path | str, height: int = 480, title: str = "meshcat animation") -> None:
    """Show a saved meshcat page: an iframe in the HTML book and in Jupyter, its still frame
    and a pointer to it in the PDF (see :func:`animation_bundle`)."""
    from IPython.display import display

    with warnings.catch_warnings():  # IPython suggests IFrame, which cannot inline a page
        warnings.simplefilter("ignore")
        display(animation_bundle(path, height, title), raw=True)


def table_markdown(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A list of dicts as the text of a Markdown table."""
    rows = list(rows)
    if not rows:
        raise ValueError("a table needs at least one row")
    columns = columns or list(rows[0])
    lines = ["| " + " | ".join(str(c).replace("|", "\\|") for c in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c, "")).replace("|", "\\|") for c in columns) + " |")
    return "\n".join(lines)


def markdown_table(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] | None = None) -> None:
    """Display a list of dicts as a Markdown table (rendered by the book, readable in Jupyter)."""
    from IPython.display import Markdown, display

    display(Markdown(table_markdown(rows, columns)))


def glue_table(name: str, rows: Iterable[Mapping[str, Any]], columns: Sequence[str] | None = None) -> None:
    """Glue a list of dicts as an HTML table under ``name`` (MyST-NB ``glue``, not displayed), so
    that another page can paste the table this page computed (``{glue}`` with ``:doc:``): the
    first page's verdict tables come from the chapters' cells of the same build."""
    from IPython.display import HTML
    from markdown_it import MarkdownIt
    from myst_nb import glue

    html = MarkdownIt("commonmark").enable("table").render(table_markdown(rows, columns))
    glue(name, HTML(html), display=False)


def documented_at(module: str, name: str) -> str:
    """The dotted name under which the API reference documents ``name`` of ``module``'s
    ``__all__``: a class or function where it is defined (``obj.__module__``), data in the
    module that defines it: ``module`` itself, or for a package that re-exports it, the
    submodule whose ``__all__`` lists the same object."""
    import importlib
    import pkgutil

    mod = importlib.import_module(module)
    obj = getattr(mod, name)
    if hasattr(obj, "__qualname__") and hasattr(obj, "__module__"):
        return f"{obj.__module__}.{obj.__qualname__}"
    if not hasattr(mod, "__path__"):
        return f"{module}.{name}"
    for info in pkgutil.walk_packages(mod.__path__, f"{module}."):
        sub = importlib.import_module(info.name)
        if not hasattr(sub, "__path__") and name in getattr(sub, "__all__", ()) and getattr(sub, name) is obj:
            return f"{info.name}.{name}"
    raise LookupError(f"{module}.{name} is data re-exported from no submodule that lists it in __all__")


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def sci(x: float, digits: int = 1) -> str:
    """A number for prose in scientific notation, as a reader writes it: ``sci(5.2e-9)`` is
    "5 × 10⁻⁹" (``digits`` significant digits), not Python's "5e-09", and ``sci(1e-9)`` is
    "10⁻⁹". Zero, NaN and the infinities are written as such."""
    x = float(x)
    if x == 0 or x != x or x in (float("inf"), float("-inf")):
        return "0" if x == 0 else str(x)
    mantissa, exponent = f"{x:.{max(digits, 1) - 1}e}".split("e")
    power = f"10{str(int(exponent)).translate(_SUPERSCRIPT)}"
    if mantissa.lstrip("-") == "1":  # "10⁻⁹", not "1 × 10⁻⁹"; with more digits asked, they are shown
        return ("-" if mantissa.startswith("-") else "") + power
    return f"{mantissa} × {power}"
