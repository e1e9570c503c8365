"""The map of the paper's equations and the book's ``{paper}`` role that prints from it."""

from __future__ import annotations

import pytest

from eshpc.paper import EQUATIONS, printed_number
from tools.paper_refs import paper_text


def test_the_map_numbers_the_paper_as_printed():
    """Consecutive numbers, (1) to (35) with the OCP's rows (11a) to (11e) in place of (11), each
    label once: the order the paper's numbered environments print."""
    numbers = [e.number for e in EQUATIONS if e.number != "unnumbered"]
    assert numbers == [str(n) for n in range(1, 11)] + [f"11{c}" for c in "abcde"] + [str(n) for n in range(12, 36)]
    labels = [e.label for e in EQUATIONS if e.label]
    assert len(labels) == len(set(labels))
    assert all(e.implemented_by and all(name.startswith("eshpc.") for name in e.implemented_by) for e in EQUATIONS)


def test_printed_number_from_a_number_or_a_label():
    assert printed_number("rotational_error_bounds") == "21"
    assert printed_number("eq:objective") == "11a"
    assert printed_number(" 29 ") == "29"
    assert printed_number("11") == "11"                  # the block of sub-equations
    with pytest.raises(KeyError, match="did you mean rotational_error_bounds"):
        printed_number("rotational_error")
    with pytest.raises(KeyError, match="unnumbered"):
        printed_number("lyapunov_translation_load_inequality_dot")
    with pytest.raises(KeyError, match="no paper equation"):
        printed_number("36")


def test_the_role_prints_the_paper_prefix():
    assert paper_text("21") == "paper (21)"
    assert paper_text("translation_error_quad, attitude_error_quad") == "paper (13) and (18)"
    assert paper_text("22, 23, lyapunov_translation_load") == "paper (22), (23) and (25)"
    with pytest.raises(KeyError):
        paper_text(" , ")


def test_the_book_cites_its_own_equations_through_eq_alone():
    """``math_eqref_format`` prints "eq. (3)" for every ``{eq}``, so prose that types "eq." before it
    would read "eq. eq. (3)"; and the format must be the one the notation page describes."""
    import re

    from tests.helpers import ROOT

    assert 'math_eqref_format: "eq. ({number})"' in (ROOT / "_config.yml").read_text(encoding="utf-8")
    for page in sorted((ROOT / "book").glob("*.md")):
        prose = re.sub(r"```\{code-cell\}.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
        doubled = re.findall(r"\b[Ee]qs?\.\s+\{eq\}", prose)
        assert not doubled, f"{page.name}: write {{eq}}`label` alone, the format adds 'eq.'"
