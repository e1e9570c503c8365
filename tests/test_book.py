"""The book: every page executes (FAST mode), its figures and animations exist, and
a real browser shows them (headless Chromium)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
BUILD = ROOT / "_build" / "test-book"
HTML = BUILD / "_build" / "html"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

sys.path.insert(0, str(ROOT / "tools"))
import check_book  # noqa: E402

pytestmark = pytest.mark.book


@pytest.fixture(scope="session")
def built_book(tmp_path_factory):
    """Build the whole book once per session, in FAST mode, strictly (-W), with an empty
    compiled-function cache, as on a fresh machine."""
    env = dict(os.environ, ESHPC_FAST="1", ESHPC_BOOK_BUILD="1",
               ESHPC_CACHE=str(tmp_path_factory.mktemp("eshpc-cache")))
    if BUILD.exists():
        shutil.rmtree(BUILD)
    jb = Path(sys.executable).parent / "jupyter-book"
    proc = subprocess.run([str(jb), "build", str(ROOT), "--all", "-W", "--keep-going",
                           "--path-output", str(BUILD)], env=env, capture_output=True, text=True,
                          timeout=3000)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, "book build failed:\n" + log[-6000:]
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


def test_every_page_renders_its_figures_and_math(built_book):
    sync_playwright = _browser()
    pages = check_book.toc_files(ROOT / "_toc.yml")
    with sync_playwright() as p:
        browser = _launch(p)
        page = browser.new_page()
        for name in pages:
            page.goto((built_book / f"{name}.html").as_uri())
            page.wait_for_load_state("load")
            sizes = page.eval_on_selector_all("img", "els => els.map(e => [e.complete, e.naturalWidth])")
            assert all(ok and w > 50 for ok, w in sizes), (name, sizes)
            assert page.locator("div.cell_output .traceback, .output.traceback").count() == 0, name
            if name not in ("book/references",):
                assert page.locator("main").inner_text().strip(), name
        browser.close()
