"""The book: every page executes (FAST mode), its figures and animations exist, and
a real browser shows them (headless Chromium)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import ROOT
from tools import check_book, ipynb_download, page_times

BUILD = ROOT / "_build" / "test-book"
HTML = BUILD / "_build" / "html"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


# one xdist group: with ``pytest -n``, every test of the built book runs on the worker that built it
pytestmark = [pytest.mark.book, pytest.mark.slow, pytest.mark.xdist_group("built-book")]


@pytest.fixture(scope="session")
def book_cache(fresh_compile_cache) -> Path:
    """The compiled-function cache of this session's book build (empty at its start, as on a
    fresh machine; shared with the downloaded-notebook run)."""
    return fresh_compile_cache


@pytest.fixture(scope="session")
def built_book(book_cache, fresh_study_store):
    """Build the whole book once per session, in FAST mode, strictly (-W), with an empty
    compiled-function cache and study store, as on a fresh machine (both shared with the
    downloaded-notebook run, conftest). The same three steps as ``make book``: the cache check,
    the pages executed several at a time, longest first (``tools/pre_execute.py``), then the
    build, which finds every page executed."""
    env = dict(os.environ, ESHPC_FAST="1", ESHPC_BOOK_BUILD="1", ESHPC_CACHE=str(book_cache),
               ESHPC_STUDY_STORE=str(fresh_study_store))
    if BUILD.exists():
        shutil.rmtree(BUILD)
    jb = Path(sys.executable).parent / "jupyter-book"
    steps = [[sys.executable, "-m", "tools.book_cache", str(BUILD / "_build")],
             [sys.executable, "-m", "tools.pre_execute", str(BUILD / "_build")],
             [str(jb), "build", str(ROOT), "--all", "-W", "--keep-going", "--path-output", str(BUILD)]]
    for cmd in steps:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=3000)
        log = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"book build failed in {Path(cmd[1 if cmd[0] == sys.executable else 0]).name}:\n" + log[-6000:]
    return HTML


def test_every_page_builds_with_figures_and_animations(built_book):
    assert check_book.check(built_book) == []
    pages = check_book.toc_files(ROOT / "_toc.yml")
    assert "book/hybrid_dynamics" in pages
    text = (built_book / "book" / "hybrid_dynamics.html").read_text()
    assert "FAST mode" in text
    assert text.count("<img") >= 4
    assert 'class="eshpc-animation"' in text


def test_book_checker_can_fail(built_book, tmp_path):
    copy = tmp_path / "html"
    shutil.copytree(built_book, copy)
    (copy / "_static" / "anim" / "hybrid_dynamics_drop.html").unlink()
    imgs = sorted((copy / "_images").glob("*.png"))
    imgs[0].unlink()
    problems = check_book.check(copy)
    assert any("animation" in p for p in problems) and any("image" in p for p in problems)


def test_typed_number_check_can_fail():
    """The prose check reports a typed decimal, and nothing that a cell produced, glued, or
    that the allow-list quotes (no build needed: a page made up here)."""
    html = ('<html><body><article>'
            '<p>RMSE 1.23 cm, glued <span class="pasted-text">4.56</span>, math '
            '<span class="math notranslate nohighlight">\\(x = 7.89\\)</span>, code <code>dt=0.02</code>, '
            'quoted 0.77 ms</p>'
            '<div class="cell"><div class="cell_output"><table><tr><td>9.99</td></tr></table></div></div>'
            '<div class="output text_html"><table><tr><td>pasted from another page 8.88</td></tr></table></div>'
            '<table><tr><td>typed in a table 2.5</td></tr></table>'
            '<ul><li>typed in a list 3.25</li></ul>'
            '</article></body></html>')
    found = check_book.typed_numbers("book/mpc", html, {"book/mpc": {"0.77"}})
    numbers = sorted(f.split("typed number ")[1].split()[0] for f in found)
    assert numbers == ["1.23", "2.5", "3.25"], found
    assert check_book.typed_numbers("book/other", html, {"book/mpc": {"0.77"}, "book/other": {"1.23", "2.5", "3.25", "0.77"}}) == []
    allowed = check_book.allowed_numbers()      # the real allow-list parses, and every entry names a page
    pages = set(check_book.toc_files(ROOT / "_toc.yml"))
    assert allowed and set(allowed) <= pages


def test_equation_citation_check_can_fail():
    """A typed "eq. (21)" and a paper label cited as "eq. `label`" are reported; the book's {eq}
    links, the {paper} role's output and code that shows the syntax are not."""
    html = ('<html><body><article>'
            '<p>typed eq. (21) here, and eqs. <code>translation_error_quad</code> there.</p>'
            '<p>the book\'s <a class="reference internal" href="#equation-eq-x">eq. (3)</a>, the paper\'s '
            '<a class="reference internal" href="paper_map.html#paper-map"><span class="std std-ref">paper (21)</span></a>, '
            'syntax <code>eq. (3)</code>, a label named but not cited: <code>attitude_error_quad</code>.</p>'
            '<div class="cell"><pre>eq. (7)</pre></div></article></body></html>')
    found = check_book.paper_citations("book/mpc", html)
    assert len(found) == 2, found
    assert "'eq. (21)'" in found[0] and "translation_error_quad" in found[1]


def test_verdict_check_can_fail(tmp_path):
    """A typed verdict in a sentence that pastes a computed value is reported; a glued verdict, a
    verdict in a sentence about nothing computed, and an allow-listed one backed by an assert are not."""
    html = ('<html><body><article>'
            '<p>The swing is <span class="pasted-text">18°</span> and the barrier never lets it decay. '
            'A definition: a CBF never lets h turn negative. '
            'Glued: the controller <span class="pasted-text">does not recover</span> (RMSE <span class="pasted-text">4 cm</span>).</p>'
            '<p>In this reproduction switching the CBF off does not make the swing decay.</p>'
            '<p>The cost damps it in every twin (<span class="pasted-text">1.4°</span>).</p>'
            '</article></body></html>')
    found = check_book.typed_verdicts("book/mpc", html, [])
    assert len(found) == 3, found
    assert "(never)" in found[0] and "(does not)" in found[1] and "(every)" in found[2]
    allowed = [("book/mpc", "in every twin", "assert: cost_damps.always")]
    assert len(check_book.typed_verdicts("book/mpc", html, allowed)) == 2
    page = tmp_path / "book" / "mpc.md"
    page.parent.mkdir()
    page.write_text("text\n\n```{code-cell} ipython3\nassert cost_damps.always, 'why'\n```\n")
    assert check_book.verdict_backing("book/mpc", "assert: cost_damps.always", tmp_path) is None
    assert "no assert" in check_book.verdict_backing("book/mpc", "assert: cost_beats.always", tmp_path)
    assert check_book.verdict_backing("book/mpc", "because I say so", tmp_path)
    assert check_book.verdict_allowlist_problems() == []   # the real allow-list: every reason is backed


def test_raw_output_check_can_fail():
    """Reprs, unrounded numbers and commit labels in what a page shows are reported; the code a
    cell shows and formatted numbers are not."""
    html = ('<html><body><article>'
            '<div class="cell"><div class="cell_input"><pre>ClfGains(c_1=1.0)</pre></div>'
            '<div class="cell_output"><pre>ClfGains(c_1=1.066574585635359, k_l=0.49852)</pre>'
            '<pre>xdot at hover: 1.7763568394002505e-15</pre><pre>[-0. -0. 0.406]</pre>'
            "<pre>{'a': 1}</pre><pre>slice(12, 16, None)</pre></div></div>"
            '<p>recorded at commit 3110e9d, build 3110e9d-dirty; RMSE 4.06 cm, 1.2e-15 m; the API '
            '<code>MpcConfig(clf_cost_scale=100.0)</code> quoted</p><pre>Plant(ground=0.0)</pre>'
            '</article></body></html>')
    found = check_book.raw_outputs("book/mpc", html)
    kinds = {f.split("shows ", 1)[1].split(" «")[0] for f in found}
    matched = [f.split("«", 1)[1].split("»")[0] for f in found]
    assert {"an object's repr (Name(field=...))", "an unformatted long number", "a numpy array print ([-0. 0.4])",
            "a dict repr", "a slice repr", "a commit label"} <= kinds, found
    assert not any("4.06" in m or "1.2e-15" in m or "1.0)" in m or "MpcConfig" in m or "Plant" in m for m in matched), matched


def _browser():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed; .ci/run must apt-get install chromium")
        pytest.skip("chromium not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright
    return sync_playwright


def _launch(p):
    return p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
        "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--disable-quic"])


def _png_stats(png: bytes):
    from io import BytesIO

    from PIL import Image
    im = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(float)
    return im, float(im.std()), len(np.unique(im.reshape(-1, 3)[::7], axis=0))


def test_hybrid_dynamics_page_renders_in_chromium(built_book, tmp_path):
    sync_playwright = _browser()
    url = (built_book / "book" / "hybrid_dynamics.html").as_uri()
    with sync_playwright() as p:
        browser = _launch(p)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        page.goto(url)
        page.wait_for_load_state("load")
        # every figure decoded with real pixels
        sizes = page.eval_on_selector_all("img", "els => els.map(e => [e.complete, e.naturalWidth])")
        assert len(sizes) >= 4 and all(ok and w > 100 for ok, w in sizes), sizes
        # math typeset by the bundled (offline) MathJax
        page.wait_for_selector("mjx-container", timeout=20000)
        assert page.locator("mjx-container").count() > 20
        # the animation: a WebGL canvas in the iframe, non-blank, and moving
        frame_el = page.locator("iframe.eshpc-animation").first
        frame_el.scroll_into_view_if_needed()
        frame = frame_el.element_handle().content_frame()
        frame.wait_for_selector("canvas", timeout=20000)
        page.wait_for_timeout(1500)
        shot1 = frame_el.screenshot(path=str(tmp_path / "anim1.png"))
        page.wait_for_timeout(1200)
        shot2 = frame_el.screenshot(path=str(tmp_path / "anim2.png"))
        browser.close()
    im1, std1, colours1 = _png_stats(shot1)
    im2, _, _ = _png_stats(shot2)
    assert std1 > 10 and colours1 > 50, (std1, colours1)  # a rendered scene, not a blank frame
    assert np.abs(im1 - im2).mean() > 0.05  # the animation plays


#: tables that may scroll sideways in the text column: {(page, text of the first header row): reason}.
#: None today; a table that must scroll is listed here with the reason, any other that does fails.
TABLES_THAT_MAY_SCROLL: dict[tuple[str, str], str] = {}

#: for every table: the page, its first header row, and the widths of the element that scrolls it
#: (the theme's ``pst-scrollable-table-container``, or the nearest ancestor that scrolls sideways)
_TABLE_WIDTHS_JS = """() => Array.from(document.querySelectorAll('article table')).map(t => {
  let w = t.parentElement;
  while (w && w !== document.body && !['auto', 'scroll'].includes(getComputedStyle(w).overflowX)) w = w.parentElement;
  if (!w || w === document.body) w = t.parentElement;
  const row = t.querySelector('tr');
  return {head: row ? row.innerText.replace(/\\s+/g, ' ').trim().slice(0, 80) : '',
          scroll: w.scrollWidth, client: w.clientWidth, table: t.getBoundingClientRect().width};
})"""
_IMAGE_WIDTHS_JS = """() => { const a = document.querySelector('article').getBoundingClientRect();
  return Array.from(document.querySelectorAll('article img')).map(i => {
    const r = i.getBoundingClientRect(); return {src: i.getAttribute('src'), right: r.right, article: a.right}; }); }"""


@pytest.fixture(scope="module")
def rendered_pages(built_book):
    """Every page of the table of contents opened once in headless Chromium at a laptop's
    1280 x 900 px, after its load event: {page: what the checks below read} (the images' load
    state and natural widths, error tracebacks shown, the main text, the tables' and images'
    widths against their column). One visit per page serves both checks (each visit loads
    MathJax and the page's figures: the slow part)."""
    sync_playwright = _browser()
    out = {}
    with sync_playwright() as p:
        browser = _launch(p)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        for name in check_book.toc_files(ROOT / "_toc.yml"):
            page.goto((built_book / f"{name}.html").as_uri())
            page.wait_for_load_state("load")
            out[name] = {
                "images": page.eval_on_selector_all("img", "els => els.map(e => [e.complete, e.naturalWidth])"),
                "tracebacks": page.locator("div.cell_output .traceback, .output.traceback").count(),
                "text": page.locator("main").inner_text().strip(),
                "tables": page.evaluate(_TABLE_WIDTHS_JS),
                "image_widths": page.evaluate(_IMAGE_WIDTHS_JS),
            }
        browser.close()
    return out


def test_every_page_renders_its_figures_and_math(rendered_pages):
    assert len(rendered_pages) >= 15
    for name, seen in rendered_pages.items():
        assert all(ok and w > 50 for ok, w in seen["images"]), (name, seen["images"])
        assert seen["tracebacks"] == 0, name
        if name not in ("book/references",):
            assert seen["text"], name


def test_every_table_fits_its_column(rendered_pages):
    """Pages a reader can see whole: at a laptop's 1280 px, no table scrolls sideways (its
    scroll wrapper's content is no wider than the wrapper) unless listed above with its reason,
    and no figure reaches past the text column (book/_static/eshpc.css)."""
    too_wide, seen = [], 0
    for name, page in rendered_pages.items():
        for t in page["tables"]:
            seen += 1
            if t["scroll"] > t["client"] + 1 and (name, t["head"]) not in TABLES_THAT_MAY_SCROLL:
                too_wide.append(f"{name}: table '{t['head']}' is {t['scroll']} px in a {t['client']} px column")
        too_wide += [f"{name}: image {i['src']} ends at {i['right']:.0f} px, past the column's {i['article']:.0f} px"
                     for i in page["image_widths"] if i["right"] > i["article"] + 1]
    assert seen > 20  # the pages' tables were found
    assert not too_wide, "\n".join(too_wide)


def test_page_times_reads_a_build_and_keeps_the_other_mode(tmp_path):
    """tools/page_times.py: per-page times from the pickled Sphinx environment (MyST-NB's
    exec_data), the mode from each page's banner; a FAST build leaves a recorded full run in
    place; a mode never recorded shows as 'not measured' (no build needed: a made-up one)."""
    import pickle
    from types import SimpleNamespace

    build = tmp_path / "_build"
    (build / ".doctrees").mkdir(parents=True)
    (build / "html" / "book").mkdir(parents=True)
    env = SimpleNamespace(nb_metadata={
        "book/a": {"exec_data": {"runtime": 12.34, "mtime": 1.7e9, "succeeded": True}},
        "book/b": {"exec_data": {"runtime": 3.0, "mtime": 1.7e9, "succeeded": False}},   # failed: not a time
        "book/c": {"exec_data": {"runtime": 5.0, "mtime": 1.7e9, "succeeded": True}},    # no banner: the build's mode
        "book/d": {}})
    (build / ".doctrees" / "environment.pickle").write_bytes(pickle.dumps(env))
    banner = '<p class="admonition-title">FAST mode</p>'
    for page, html in (("a", banner), ("b", banner), ("c", "<p>no banner</p>")):
        (build / "html" / "book" / f"{page}.html").write_text(html)
    out = tmp_path / "page_times.json"
    out.write_text('{"format": "eshpc-page-times/1", "full": {"pages": {"book/a": 100.0}, "total": 100.0}}')
    data = page_times.update(build, out)
    assert data["FAST"]["pages"] == {"book/a": 12.3, "book/c": 5.0} and data["full"]["pages"] == {"book/a": 100.0}
    rows = page_times.page_time_rows(page_times.load(out), ["book/a", "book/c", "book/d"])
    assert rows == [{"page": "book/a", "full run": "100 s", "FAST run": "12 s"},
                    {"page": "book/c", "full run": "not measured", "FAST run": "5.0 s"},
                    {"page": "book/d", "full run": "not measured", "FAST run": "not measured"}]


def test_page_times_of_the_built_book(built_book):
    """The real build records a FAST time for every notebook page (the mechanism the first
    page's table relies on exists in this MyST-NB)."""
    measured = page_times.measure(built_book.parent)
    notebooks = [p for p in check_book.toc_files(ROOT / "_toc.yml") if check_book.is_notebook(p)]
    assert set(measured) == {"FAST"}, measured.keys()
    assert set(measured["FAST"]["pages"]) == set(notebooks)
    assert all(t > 0 for t in measured["FAST"]["pages"].values())


# -- reuse and teaching -------------------------------------------------------------------

EXERCISE_PAGES = ("hybrid_dynamics", "stability", "perception", "mpc", "baseline", "enforced_clf", "estimation",
                  "simulation_study", "robot_experiments", "findings", "robustness", "using_eshpc")


def test_api_reference_documents_every_public_name(built_book):
    assert check_book.api_missing(built_book / "book" / "api.html") == []
    names = sum(len(v) for v in check_book.public_names().values())
    assert names > 150  # the walk found the package, not an empty list


def test_api_check_can_fail(built_book, tmp_path):
    text = (built_book / "book" / "api.html").read_text()
    broken = tmp_path / "api.html"
    broken.write_text(text.replace('id="eshpc.sim.plant.Plant"', 'id="gone"').replace('id="module-eshpc.model.so3"', ""))
    missing = check_book.api_missing(broken)
    assert "API reference: eshpc.sim.plant.Plant not documented" in missing
    assert "API reference: module eshpc.model.so3 not documented" in missing


def test_every_chapter_ends_with_exercises_and_hidden_solutions(built_book):
    import re

    for name in EXERCISE_PAGES:
        src = (ROOT / "book" / f"{name}.md").read_text()
        tail = src.split("## Exercises", 1)
        assert len(tail) == 2, f"{name}: no '## Exercises' section"
        exercises = re.findall(r"^### Exercise \d+ \((derive|implement|predict)\)", tail[1], flags=re.M)
        assert len(exercises) >= 3, (name, exercises)
        assert tail[1].count(":tags: [hide-cell]") >= len(exercises) - 1, name
        html = (built_book / "book" / f"{name}.html").read_text()
        assert 'id="exercises"' in html or "-exercises" in html, name
        assert "tag_hide-cell" in html, name  # the solutions are behind a toggle in the page


def test_solutions_are_hidden_until_clicked(built_book):
    sync_playwright = _browser()
    with sync_playwright() as p:
        browser = _launch(p)
        page = browser.new_page()
        page.goto((built_book / "book" / "perception.html").as_uri())
        page.wait_for_load_state("load")
        solution = page.locator("div.tag_hide-cell").first
        solution.scroll_into_view_if_needed()
        code = solution.locator("div.cell_input").first
        assert not code.is_visible()  # hidden at first
        solution.locator("summary").first.click()
        code.wait_for(state="visible", timeout=5000)
        browser.close()


def test_downloaded_notebooks_are_generated_from_the_sources(built_book):
    """The .ipynb files the book offers are exactly what ``ipynb_download.notebook_from_myst``
    makes of each page's MyST source, with no outputs: the notebooks that
    ``tests/book/test_notebooks.py`` runs in a fresh kernel are the downloads."""
    import nbformat

    pages = [p for p in check_book.toc_files(ROOT / "_toc.yml") if check_book.is_notebook(p)]
    assert len(pages) >= 12
    for page in pages:
        path = built_book / "_sources" / f"{page}.ipynb"
        assert path.is_file(), path
        nb = nbformat.read(path, as_version=4)
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")  # clean download
        assert nb == ipynb_download.notebook_from_myst(ROOT / f"{page}.md"), page
