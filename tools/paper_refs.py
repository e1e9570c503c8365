"""Sphinx extension: the ``{paper}`` role, which writes a reference to the paper's equations.

``{paper}`21``` renders as "paper (21)", ``{paper}`translation_error_quad, attitude_error_quad```
as "paper (13) and (18)": a printed number or a LaTeX label goes in, the paper's printed number
comes out, from the one map of the paper's equations (:data:`eshpc.paper.EQUATIONS`), linked to
the book's *Paper map* page. The word "paper" in front is what keeps the paper's numbers apart
from the book's own, which Sphinx prints as "(3)" beside each display and the prose cites as
"eq. (3)". A number or label the paper does not have is a build error (the book builds with
``-W``), with the closest labels named.
"""

from __future__ import annotations

from typing import Any

from docutils import nodes
from sphinx import addnodes

#: the label of the book's page that tables the paper's equations
PAPER_MAP_LABEL = "paper-map"


def joined(numbers: list[str]) -> str:
    """ "(13)", "(13) and (18)", "(13), (18) and (19)"."""
    parts = [f"({n})" for n in numbers]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def paper_text(text: str) -> str:
    """The rendered text of the role's content: "paper (21)"; ``KeyError`` on an unknown reference."""
    from eshpc.paper import printed_number  # local: the package is imported only when a page uses the role

    refs = [r.strip() for r in text.split(",") if r.strip()]
    if not refs:
        raise KeyError("empty {paper} role: give a printed number or a LaTeX label, e.g. {paper}`21`")
    return "paper " + joined([printed_number(r) for r in refs])


def paper_role(name: str, rawtext: str, text: str, lineno: int, inliner: Any,
               options: dict | None = None, content: list | None = None):
    try:
        label = paper_text(text)
    except KeyError as exc:
        msg = inliner.reporter.error(f"{{paper}} role: {exc.args[0]}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, msg)], [msg]
    node = addnodes.pending_xref(rawtext, refdomain="std", reftype="ref", reftarget=PAPER_MAP_LABEL,
                                 refexplicit=True, refwarn=True)
    node += nodes.inline(label, label, classes=["paper-eq"])
    return [node], []


def setup(app: Any) -> dict:
    app.add_role("paper", paper_role)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
