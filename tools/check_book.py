r"""After a build: every page of _toc.yml exists as HTML, its images and animations
are there, no page shows an execution error, every notebook page offers its ``.ipynb``
download, and the API reference documents every public name of every module.
Exit 1 with a list otherwise.

Typed numbers. A number in the book's prose must come from the cell that computed it
(MyST-NB ``glue``, rendered as ``<span class="pasted-text">``), or be a number the prose
quotes (the paper's, a reference note's, a setting the page states and the cell uses). The
check reads the built HTML of every page, drops what cells produced and what is not prose
(code cells and their outputs, including the tables cells print; code, literal blocks;
math; glued values; the bibliography), and reports every decimal number (``\d+\.\d+``)
left in the text. A quoted number is allowed by a line of ``tools/book_numbers_allowed.txt``:

    book/mpc  0.77  REFERENCE.md: acados RTI median

(page, number, and the reason it may be typed; the reason is required). Pages in
``TYPED_NUMBERS_STRICT`` fail the check on a typed number; the other pages only print a
warning (their prose is not yet converted); the API reference and the bibliography
(``TYPED_NUMBERS_EXEMPT``) are not prose and are skipped. Integers are not checked: they are mostly
counts and labels of the setup (N = 20 nodes, 150 Hz), and a check that flagged them
would drown the decimals that are results."""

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


def is_notebook(page: str, root: Path = ROOT) -> bool:
    """A page with a kernel in its front matter is a notebook (executed, downloadable)."""
    src = root / f"{page}.md"
    return src.is_file() and "kernelspec:" in src.read_text(encoding="utf-8").split("\n---", 1)[0]


def public_names() -> dict[str, list[str]]:
    """Every module of the package with its ``__all__``, and the HTML id autodoc gives each
    name where it is documented (its defining module)."""
    import importlib
    import pkgutil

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


#: pages whose prose may not type a decimal number that no cell glued (fail); other pages warn
TYPED_NUMBERS_STRICT = ("book/intro", "book/stability", "book/mpc", "book/baseline", "book/estimation",
                        "book/robot_experiments", "book/robustness", "book/using_eshpc", "book/notation",
                        "book/findings", "book/hybrid_dynamics", "book/perception", "book/paper_map",
                        "book/simulation_study", "book/rounding", "book/benchmarks", "book/enforced_clf",
                        "book/course", "book/primers")
#: pages that are not prose: the API reference (signatures and docstrings), the bibliography and
#: the notes page, whose every number is a quoted fact with its source named beside it
TYPED_NUMBERS_EXEMPT = ("book/api", "book/references", "book/notes")
ALLOWED_NUMBERS = ROOT / "tools" / "book_numbers_allowed.txt"
DECIMAL = re.compile(r"(?<![\w.])\d+\.\d+(?![\w])")
#: what is not prose, or not typed: cells and their outputs, code, math, glued values, citations
NOT_PROSE = ("div.cell", "div.cell_output", "div.output.text_html",  # the last: glued HTML pasted from another page
             "pre", "code", "span.math", "div.math", "script", "style",
             ".pasted-text", ".pasted-inline", ".pasted-block", ".pasted-math", "div.bibliography",
             "dl.citation", "a.headerlink", "nav")


def allowed_numbers(path: Path = ALLOWED_NUMBERS) -> dict[str, set[str]]:
    """page -> the numbers its prose may type, from the allow-list file (see the module docstring)."""
    out: dict[str, set[str]] = {}
    if not path.is_file():
        return out
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(None, 2)
        if len(parts) < 3:
            raise ValueError(f"{path.name}:{n}: need 'page number reason', got {line!r}")
        out.setdefault(parts[0], set()).add(parts[1])
    return out


def _main(html: str):
    from bs4 import BeautifulSoup

    soup = BeautifulSoup(html, "html.parser")
    return soup.find("article") or soup.find("main") or soup


def _prose_blocks(main) -> list:
    """The innermost prose blocks of a page (paragraphs, list items, cells of typed tables...)."""
    return [b for b in main.find_all(["p", "li", "td", "th", "dt", "dd", "h1", "h2", "h3", "h4", "figcaption"])
            if not b.find(["p", "li", "td", "th"])]


def typed_numbers(page: str, html: str, allowed: dict[str, set[str]] | None = None) -> list[str]:
    """The decimal numbers the prose of ``page`` types (not glued, not allowed), with context."""
    allowed = allowed_numbers() if allowed is None else allowed
    main = _main(html)
    for sel in NOT_PROSE:
        for el in main.select(sel):
            el.decompose()
    found = []
    for block in _prose_blocks(main):
        text = " ".join(block.get_text(" ").split())
        for m in DECIMAL.finditer(text):
            if m.group() not in allowed.get(page, set()):
                ctx = text[max(0, m.start() - 40):m.end() + 30]
                found.append(f"{page}: typed number {m.group()} in prose: ...{ctx}...")
    return found


# -- the paper's equation numbers -------------------------------------------------------------
#: a citation of an equation typed as "eq. (21)": the book's come from {eq} (a link to the
#: display) and the paper's from {paper} ("paper (21)"); a typed one is ambiguous
TYPED_EQ = re.compile(r"\b[Ee]q(?:s|n)?\.?\s*\(\d+[a-e]?\)")
CITED_LABEL = re.compile(r"\b[Ee]qs?\.\s*\(?\s*⟦code:(?:eq:)?([\w-]+)⟧")


def paper_citations(page: str, html: str) -> list[str]:
    """Equations cited in the prose other than through ``{eq}`` (the book's, "eq. (3)") or
    ``{paper}`` (the paper's, "paper (21)"): a typed "eq. (21)", or a paper label cited as
    "eq. `label`". Either reads as the book's own number or hides the printed one."""
    from eshpc.paper import EQUATIONS  # local: the check imports the package only when it runs

    labels = {e.label for e in EQUATIONS if e.label}
    main = _main(html)
    for sel in ("div.cell", "div.cell_output", "div.output", "pre", "span.math", "div.math", "script",
                "style", "nav", "div.bibliography", "a.headerlink"):
        for el in main.select(sel):
            el.decompose()
    for el in main.select("span.paper-eq") + main.select('a[href*="#equation-"]'):
        el.replace_with("⟦ref⟧")
    for el in main.find_all("code"):
        el.replace_with(f"⟦code:{el.get_text()}⟧")
    found = []
    for block in _prose_blocks(main):
        text = " ".join(block.get_text(" ").split())
        for m in TYPED_EQ.finditer(re.sub(r"⟦code:[^⟧]*⟧", "⟦code⟧", text)):  # code may show the syntax
            found.append(f"{page}: typed equation number {m.group()!r}: cite the book's with {{eq}}`label`, "
                         f"the paper's with {{paper}}`number or label`")
        for m in CITED_LABEL.finditer(text):
            if m.group(1) in labels:
                found.append(f"{page}: the paper's equation cited by its LaTeX label {m.group(1)!r}: write "
                             f"{{paper}}`{m.group(1)}`, which prints its number")
    return found


# -- typed verdicts ---------------------------------------------------------------------------
ALLOWED_VERDICTS = ROOT / "tools" / "book_verdicts_allowed.txt"
#: the words of a yes/no statement about a result
VERDICT = re.compile(r"\b(never|always|does not|do not|did not|doesn't|don't|cannot|keeps?|stays?|holds?|"
                     r"fails?|none|nowhere|no flight|not once|"
                     r"every(?: one of)?(?: [\w-]+){0,2} (?:twins?|flights?|trials?|seeds?|runs?|scenarios?|speeds?))\b", re.I)
#: what makes a sentence a statement about a computed result: it pastes a computed value, or
#: it says that this build, page or reproduction found or measured it
RESULT = re.compile(r"⟦glue⟧|\b(this build|in this reproduction|this reproduction|the chapter finds|"
                    r"finds that|found that|measured|on this machine|the table shows|the figure shows|"
                    r"the cell (?:above|below) shows|the flights? shows?)\b", re.I)
SENTENCE_END = re.compile(r"(?<=[.!?;])\s+(?=[A-Z⟦(*])")


def allowed_verdicts(path: Path = ALLOWED_VERDICTS) -> list[tuple[str, str, str]]:
    """(page, phrase, reason) lines of the verdict allow-list: ``PAGE | PHRASE | REASON``."""
    out = []
    if not path.is_file():
        return out
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [p.strip() for p in line.split("|")]
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"{path.name}:{n}: need 'page | phrase | reason', got {line!r}")
        out.append((parts[0], parts[1], parts[2]))
    return out


def verdict_backing(page: str, reason: str, root: Path = ROOT) -> str | None:
    """What is wrong with an allow-list reason, or None. ``assert: NAME`` must name something a
    code cell of the page asserts (so the build fails when the verdict does); ``not computed:``
    says the sentence states no computed result (a definition, a setting, the paper's claim)."""
    if reason.startswith("not computed:") and len(reason) > len("not computed:") + 10:
        return None
    if reason.startswith("assert:"):
        name = reason.split(":", 1)[1].strip()
        src = root / f"{page}.md"
        cells = re.findall(r"```\{code-cell\}.*?```", src.read_text(encoding="utf-8"), flags=re.S) if src.is_file() else []
        asserts = [line for c in cells for line in c.splitlines() if line.strip().startswith("assert")]
        if name and any(name in a for a in asserts):
            return None
        return f"no assert in a code cell of {page}.md mentions {name!r}"
    return "the reason must start with 'assert: NAME' or 'not computed: why'"


def typed_verdicts(page: str, html: str, allowed: list[tuple[str, str, str]] | None = None) -> list[str]:
    """Sentences of the prose that state a yes/no verdict about a computed result in typed words.

    A sentence is about a computed result when it pastes a glued value or says this build or
    this reproduction found it (``RESULT``); its verdict words (``VERDICT``: never, always, does
    not, keeps, every...) must then be glued too, computed from a boolean, so that the prose
    turns when the result does. A typed verdict may stay only when the allow-list names the
    assert that backs it, or says why it states nothing computed."""
    allowed = allowed_verdicts() if allowed is None else allowed
    mine = [(phrase, reason) for p, phrase, reason in allowed if p == page]
    main = _main(html)
    for sel in NOT_PROSE:
        if sel.startswith(".pasted"):
            continue
        for el in main.select(sel):
            el.decompose()
    for el in main.select(".pasted-text, .pasted-inline"):
        el.replace_with(" ⟦glue⟧ ")
    for el in main.find_all("a"):  # a link's text is a page's title, not a statement
        el.replace_with(" ⟦ref⟧ ")
    found = []
    for block in _prose_blocks(main):
        text = " ".join(block.get_text(" ").split())
        for sentence in SENTENCE_END.split(text):
            words = sorted({w.lower().split()[0] if w.lower().startswith("every") else w.lower()
                            for w in VERDICT.findall(sentence)})
            if not words or not RESULT.search(sentence):
                continue
            if any(phrase.lower() in sentence.lower() for phrase, _ in mine):
                continue
            found.append(f"{page}: typed verdict ({', '.join(words)}) about a computed result: {sentence[:220]}")
    return found


def verdict_allowlist_problems(root: Path = ROOT) -> list[str]:
    """Allow-list lines whose reason names no assert of the page, or no reason at all."""
    out = []
    for page, phrase, reason in allowed_verdicts():
        why = verdict_backing(page, reason, root)
        if why:
            out.append(f"book_verdicts_allowed.txt: {page} | {phrase}: {why}")
    return out


# -- outputs a reader cannot read -------------------------------------------------------------
#: what a cell prints when it prints Python's repr instead of a formatted quantity
RAW_OUTPUT = [
    (re.compile(r"\b[A-Z]\w+\((?:[a-z_]\w*=)"), "an object's repr (Name(field=...))"),
    (re.compile(r"\bslice\(\d+, \d+, None\)"), "a slice repr"),
    (re.compile(r"\b(?:SX|MX)?Function\(|\bSXFunction\b|\bMXFunction\b|<casadi"), "a CasADi function repr"),
    (re.compile(r" object at 0x[0-9a-f]+"), "an object's address"),
    (re.compile(r"(?<!np\.)\barray\(\["), "a numpy array repr"),
    (re.compile(r"\[\s*-?\d+\.(?=\s)"), "a numpy array print ([-0. 0.4])"),
    (re.compile(r"\{'[\w ]+': "), "a dict repr"),
    (re.compile(r"(?<![\w.])-?\d+\.\d{7,}(?:e[-+]?\d+)?"), "an unformatted long number"),
    (re.compile(r"(?<![\w.])-?\d\.\d{5,}e[-+]?\d+"), "an unformatted long number"),
    (re.compile(r"\b[0-9a-f]{7,12}-dirty\b|\bcommit [0-9a-f]{7,40}\b"), "a commit label"),
]


def raw_outputs(page: str, html: str) -> list[str]:
    """What the page shows a reader in Python's words: reprs, long unrounded numbers, commit
    labels, in what cells print and in the prose (not in the code a cell shows)."""
    main = _main(html)
    for sel in ("div.cell_input", "script", "style", "nav", "span.math", "div.math"):
        for el in main.select(sel):
            el.decompose()
    for el in main.find_all(["code", "pre"]):  # code the prose quotes on purpose; a cell's output stays
        if el.find_parent("div", class_="cell_output") is None:
            el.decompose()
    text = main.get_text(" ")
    found = []
    for pattern, what in RAW_OUTPUT:
        for m in pattern.finditer(text):
            found.append(f"{page}: shows {what} «{m.group()}»: ...{' '.join(text[max(0, m.start() - 40):m.end() + 40].split())}...")
    return found


def typed_number_warnings(html_dir: Path) -> list[str]:
    """The typed numbers of the pages that are not strict (printed, not failed)."""
    allowed = allowed_numbers()
    out = []
    for page in toc_files(ROOT / "_toc.yml"):
        html = html_dir / f"{page}.html"
        if page not in TYPED_NUMBERS_STRICT and page not in TYPED_NUMBERS_EXEMPT and html.is_file():
            out += typed_numbers(page, html.read_text(encoding="utf-8"), allowed)
    return out


def check(html_dir: Path) -> list[str]:
    problems = verdict_allowlist_problems()
    allowed = allowed_numbers()
    verdicts = allowed_verdicts()
    for page in toc_files(ROOT / "_toc.yml"):
        html = html_dir / f"{page}.html"
        if not html.is_file():
            problems.append(f"{page}: no {html}")
            continue
        text = html.read_text(encoding="utf-8")
        if page in TYPED_NUMBERS_STRICT:
            problems += typed_numbers(page, text, allowed)
        if page not in TYPED_NUMBERS_EXEMPT:
            problems += paper_citations(page, text) + typed_verdicts(page, text, verdicts) + raw_outputs(page, text)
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
        print("usage: python -m tools.check_book BUILD_HTML_DIR", file=sys.stderr)
        return 2
    html_dir = Path(argv[1])
    if not html_dir.is_dir():
        print(f"error: {html_dir} is not a directory; build the book first (make book)", file=sys.stderr)
        return 2
    problems = check(html_dir)
    pages = toc_files(ROOT / "_toc.yml")
    warnings = typed_number_warnings(html_dir)
    if warnings:
        print(f"book check: {len(warnings)} typed numbers on pages not yet checked strictly (warnings):\n  "
              + "\n  ".join(warnings))
    if problems:
        print("book check FAILED:\n  " + "\n  ".join(problems))
        return 1
    print(f"book check: {len(pages)} pages, their images and animations are present")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
