"""Small helpers for the book's pages: the FAST-mode banner and embedded animations."""

from __future__ import annotations

import html
import os
import warnings
from pathlib import Path

from .config import fast_mode

__all__ = ["mode_banner", "animation_path", "show_animation", "markdown_table", "table_markdown"]


def mode_banner():
    """Display, at the top of a page, whether it ran in FAST mode."""
    from IPython.display import Markdown, display

    if fast_mode():
        text = ("```{admonition} FAST mode\n:class: warning\nThis page was executed with `ESHPC_FAST=1`: "
                "sample counts and flight durations are shortened. Run `make book` for the full-size results.\n```")
    else:
        text = ("```{admonition} Full run\n:class: tip\nThis page was executed at full size "
                "(not in FAST mode).\n```")
    display(Markdown(text))


def animation_path(name: str) -> Path:
    """Where a page writes animation ``name`` (an ``.html`` file): ``_static/anim/``
    next to the page (the book's pages run in ``book/``)."""
    if not name.endswith(".html") or "/" in name or "\\" in name:
        raise ValueError(f"animation name must be a plain file name ending in .html, got {name!r}")
    return Path(os.environ.get("ESHPC_STATIC_DIR", "_static")) / "anim" / name


def show_animation(path, height: int = 480, title: str = "meshcat animation"):
    """Show a saved meshcat page in an iframe.

    In the built book (``ESHPC_BOOK_BUILD=1``, set by ``make book``) the iframe loads
    the copy Sphinx places in ``_build/html/_static``; in a live notebook the page is
    inlined (``srcdoc``) so it plays without a file server."""
    from IPython.display import HTML, display

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no animation at {path}; write it with eshpc.animation.animate_record first")
    style = f'width="100%" height="{int(height)}" style="border:1px solid #ccc" title="{html.escape(title)}"'
    if os.environ.get("ESHPC_BOOK_BUILD") == "1":
        src = f"../_static/anim/{path.name}"
        tag = f'<iframe class="eshpc-animation" src="{src}" {style}></iframe>'
    else:
        doc = html.escape(path.read_text(encoding="utf-8"), quote=True)
        tag = f'<iframe class="eshpc-animation" srcdoc="{doc}" {style}></iframe>'
    with warnings.catch_warnings():  # IPython suggests IFrame, which cannot inline a page
        warnings.simplefilter("ignore")
        display(HTML(tag))


def table_markdown(rows, columns=None) -> str:
    """A list of dicts as the text of a Markdown table."""
    rows = list(rows)
    if not rows:
        raise ValueError("a table needs at least one row")
    columns = columns or list(rows[0])
    lines = ["| " + " | ".join(str(c).replace("|", "\\|") for c in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c, "")).replace("|", "\\|") for c in columns) + " |")
    return "\n".join(lines)


def markdown_table(rows, columns=None):
    """Display a list of dicts as a Markdown table (rendered by the book, readable in Jupyter)."""
    from IPython.display import Markdown, display

    display(Markdown(table_markdown(rows, columns)))
