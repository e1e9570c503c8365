"""Sphinx extension: offer every MyST notebook page of the book as a plain ``.ipynb`` download.

The notebook is generated from the page's MyST source at build time (never committed) and
written to ``_sources/<page>.ipynb`` of the HTML output, where sphinx-book-theme's download
menu links it (the theme adds the ``.ipynb`` entry whenever ``ipynb_source`` is set in the
page context). The notebook carries no outputs: it is the page as a reader runs it, in a plain
Jupyter with ``eshpc`` installed. The tests run these notebooks in a fresh kernel
(``tests/book/test_notebooks.py``) and check that the built book's downloads are exactly them
(``tests/book/test_book.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import nbformat

PREAMBLE = (
    "*This notebook is the page **{title}** of the book* ES-HPC-MPC from first principles, "
    "*generated from its MyST source.* It needs the `eshpc` package: from a clone of the "
    "repository, `pip install -e .` (or `make test`, which creates `.venv`). Cross-references, "
    "citations and admonitions such as `{{ref}}` are rendered in the book, not here. Set the "
    "environment variable `ESHPC_FAST=1` before starting Jupyter for the short runs."
)


def notebook_from_myst(source: Path) -> nbformat.NotebookNode:
    """The ``.ipynb`` notebook of a MyST Markdown page: its cells, a kernel spec, no outputs,
    and a first cell that says where it comes from and what it needs."""
    from myst_nb.core.read import read_myst_markdown_notebook

    source = Path(source)
    nb = read_myst_markdown_notebook(source.read_text(encoding="utf-8"), path=source)
    nb.metadata.pop("jupytext", None)  # a plain notebook, not a paired jupytext file
    nb.metadata.setdefault("kernelspec", {"display_name": "Python 3", "language": "python", "name": "python3"})
    nb.metadata.setdefault("language_info", {"name": "python"})
    heading = next((line.lstrip("# ").strip() for c in nb.cells if c.cell_type == "markdown"
                    for line in c.source.splitlines() if line.startswith("# ")), source.stem)
    nb.cells.insert(0, nbformat.v4.new_markdown_cell(PREAMBLE.format(title=heading)))
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"cell-{i}"  # stable ids: the same source gives the same file
    nbformat.validate(nb)
    return nb


def _add_notebook(app: Any, pagename: str, templatename: str, context: dict, doctree: Any) -> None:
    if doctree is None or app.builder.format != "html":
        return
    source = Path(app.env.doc2path(pagename))
    if source.suffix != ".md" or not app.env.metadata.get(pagename, {}).get("kernelspec"):
        return  # plain Markdown pages (references) are not notebooks
    target = Path(app.outdir) / "_sources" / f"{pagename}.ipynb"
    target.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(notebook_from_myst(source), target)
    context["ipynb_source"] = f"{pagename}.ipynb"


def setup(app: Any) -> dict:
    # Priority 500: before sphinx-book-theme builds its download menu (priority 501).
    app.connect("html-page-context", _add_notebook, priority=500)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
