"""Sphinx extension: the book's TeX macros are written once, in ``_config.yml`` under
``mathjax3_config.tex.macros`` (what the HTML book's MathJax uses); this passes the same
macros to the LaTeX/PDF build as ``\\newcommand`` lines in the preamble."""

from __future__ import annotations

from typing import Any


def _add_macros(app: Any, config: Any) -> None:
    macros = ((config.mathjax3_config or {}).get("tex", {}) or {}).get("macros", {}) or {}
    lines = []
    for name, body in macros.items():
        if isinstance(body, (list, tuple)):  # MathJax form [body, n_args]
            body, nargs = body[0], int(body[1])
            lines.append(f"\\newcommand{{\\{name}}}[{nargs}]{{{body}}}")
        else:
            lines.append(f"\\newcommand{{\\{name}}}{{{body}}}")
    elements = dict(config.latex_elements or {})
    elements["preamble"] = elements.get("preamble", "") + "\n" + "\n".join(lines) + "\n"
    config.latex_elements = elements


def setup(app: Any) -> dict:
    app.connect("config-inited", _add_macros)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
