"""What a course needs from every chapter, checked on the sources: learning objectives at the top,
check-your-understanding questions with hidden answers before the exercises, and the front matter
(the course plan with its light lab path, the primers) in the table of contents."""

from __future__ import annotations

import re

import pytest

from tests.book.test_book import EXERCISE_PAGES
from tests.helpers import ROOT
from tools import check_book


@pytest.mark.parametrize("name", EXERCISE_PAGES)
def test_every_chapter_opens_with_objectives_and_closes_with_questions(name):
    src = (ROOT / "book" / f"{name}.md").read_text(encoding="utf-8")
    first_section = src.split("\n## ", 1)[0]
    objectives = re.search(r":::\{admonition\} Learning objectives\n(.*?)\n:::", first_section, flags=re.S)
    assert objectives, f"{name}: no learning objectives before its first section"
    assert len(re.findall(r"^\* ", objectives.group(1), flags=re.M)) >= 3, f"{name}: fewer than three objectives"
    quiz = src.split("\n## Check your understanding\n", 1)
    assert len(quiz) == 2, f"{name}: no 'Check your understanding' section"
    before_exercises = quiz[1].split("\n## Exercises", 1)
    assert len(before_exercises) == 2, f"{name}: the questions must come before the exercises"
    questions = re.findall(r"^\d+\. ", before_exercises[0], flags=re.M)
    answers = re.findall(r":::\{admonition\} Answer\n\s*:class: dropdown", before_exercises[0])
    assert len(questions) >= 3 and len(answers) == len(questions), (name, len(questions), len(answers))


def test_the_front_matter_has_the_course_plan_and_the_primers():
    pages = check_book.toc_files(ROOT / "_toc.yml")
    assert pages.index("book/course") < pages.index("book/hybrid_dynamics")
    course = (ROOT / "book" / "course.md").read_text(encoding="utf-8")
    assert "(course-light-lab)=" in course and "## A two-week module" in course
    days = re.findall(r"^\| (\d+) \|", course, flags=re.M)
    assert days == [str(d) for d in range(1, 11)], days
    primers = (ROOT / "book" / "primers.md").read_text(encoding="utf-8")
    for label in ("primer-statistics", "primer-hybrid-lyapunov", "primer-barriers"):
        assert f"({label})=" in primers, label
