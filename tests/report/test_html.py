"""report.html: the page's content, its fallbacks, and the page in a real browser (headless Chromium through
Playwright), opened as people open it, by its file path (file://, no server), and served over loopback HTTP:
no console errors, the 3D view reports the model loaded, the model region is not blank and the model turns
when dragged; without WebGL, or with a model too large to embed, the static image is shown and says why."""
from __future__ import annotations

import base64
import functools
import http.server
import re
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
import trimesh

from texpose.bake.export import TexturedMesh, export_glb
from texpose.data.io import write_image, write_json
from texpose.report import html as report_html
from texpose.report.html import Page, Table, write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# the flags of a closed network: no background connections, no GPU (WebGL through SwiftShader)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
GLB = "baked/obj_000001.glb"


def _run(tmp_path: Path, name: str = "run") -> Path:
    """A tiny generated run: a textured box as GLB, a figure, a run info and a report."""
    out = tmp_path / name
    (out / "baked").mkdir(parents=True)
    box = trimesh.creation.box((80.0, 50.0, 30.0))
    V = np.asarray(box.vertices)
    uv = (V[:, :2] - V[:, :2].min(0)) / np.ptp(V[:, :2], 0)
    y, x = np.mgrid[0:64, 0:64]
    tex = np.stack([x * 4, y * 4, ((x // 8 + y // 8) % 2) * 255], -1).astype(np.uint8)  # bright, not blank
    export_glb(TexturedMesh(V, np.asarray(box.faces), np.asarray(box.vertex_normals), uv, tex), out / GLB)
    write_image(out / "side_by_side.png", np.tile(tex, (1, 3, 1)))
    write_json(out / "run_info_demo.json", {"stage": "demo", "config": {"seed": 0}, "versions": {"texpose": "x"}})
    page = Page(title="tiny run", summary="a generated box", glb=GLB, poster="side_by_side.png",
                tables=[Table("PSNR (dB)", ["reference", "CAD", "learned"], [["true texture", 12.5, 14.25]])],
                figures=[("side_by_side.png", "photo | CAD | learned")], configs=["run_info_demo.json"],
                extra_json={"report.json": {"psnr_db": {"cad": 12.5}}})
    write_report(out, page)
    return out


def _markup(doc: str) -> str:
    """The page without the inlined viewer's code (whose strings name URLs it never loads for a plain GLB)."""
    return re.sub(r'<script type="module" id="model-viewer-code">.*?</script>', "", doc, flags=re.S)


def test_report_page_content(tmp_path):
    out = _run(tmp_path)
    doc = (out / "report.html").read_text()
    assert "<td>true texture</td><td>12.5</td><td>14.25</td>" in doc
    assert f'<model-viewer src="{GLB}"' in doc and 'src="side_by_side.png"' in doc
    assert "run_info_demo.json" in doc and "&quot;seed&quot;: 0" in doc
    # one file plus its figures: the viewer inlined, the GLB embedded, nothing beside the page, nothing remote
    assert 'data-model="loading"' in doc and "report_assets" not in doc and not (out / "report_assets").exists()
    assert base64.b64encode((out / GLB).read_bytes()).decode() in doc
    assert "customElements.define(\"model-viewer\"" in doc
    assert "http://" not in _markup(doc) and "https://" not in _markup(doc)
    # the inline scripts end only where they should (the viewer's own text holds no closing tag)
    assert doc.lower().count("</script") == doc.lower().count("<script")


def test_inline_script_escaping():
    code = 'a="</script>";b=`<!-- x -->`;c=/<\\/SCRIPT/i;d="</Script >"'
    esc = report_html._inline_js(code)
    assert "</script" not in esc.lower() and "<!--" not in esc
    # the same values once a JS engine reads the literals: \x3C is "<" in strings, templates and regexes
    assert esc == 'a="\\x3C/script>";b=`\\x3C!-- x -->`;c=/<\\/SCRIPT/i;d="\\x3C/Script >"'


def test_report_without_viewer_shows_the_image(tmp_path, monkeypatch):
    monkeypatch.setattr(report_html, "VENDOR", tmp_path / "none")
    out = _run(tmp_path)
    doc = (out / "report.html").read_text()
    assert 'data-model="error"' in doc and "<model-viewer" not in doc
    assert '<img id="model-fallback" src="side_by_side.png" alt="the baked model">' in doc  # not hidden
    assert "the 3D viewer is not installed" in doc


def test_report_too_large_to_embed(tmp_path, monkeypatch):
    monkeypatch.setattr(report_html, "MAX_PAGE_BYTES", 200_000)  # below the viewer's own size
    out = _run(tmp_path)
    doc = (out / "report.html").read_text()
    assert 'id="model-data"' not in doc and f'<model-viewer src="{GLB}"' in doc
    assert "too large to embed" in doc


def _browser_or_skip():
    missing = [what for what, ok in (("Chromium (/usr/bin/chromium: apt-get install chromium)", CHROMIUM),
                                     ("the viewer (make texpose/report/vendor/model-viewer.min.js)",
                                      report_html.viewer_available())) if not ok]
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing.append("playwright (pip install -e '.[dev]')")
        sync_playwright = None
    if missing:
        pytest.skip("the browser test needs " + " and ".join(missing))
    return sync_playwright


@pytest.fixture(scope="module")
def browser():
    sync_playwright = _browser_or_skip()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def _serve(folder: Path):
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    handler.log_message = lambda *a, **k: None
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)  # loopback only
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv


def _open(browser, url: str, no_webgl: bool = False):
    """The page at ``url`` once it has settled (data-model no longer 'loading'), and its console errors."""
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    if no_webgl:
        page.add_init_script("HTMLCanvasElement.prototype.getContext = function () { return null; };")
    page.goto(url)
    page.wait_for_function("document.body.dataset.model !== 'loading'", timeout=60000)
    return page, errors


def _not_blank(img: np.ndarray) -> float:
    """The share of pixels that differ from the region's median colour (its background)."""
    bg = np.median(img.reshape(-1, 3), 0)
    return float((np.abs(img.astype(int) - bg).sum(-1) > 40).mean())


def _model_shots(page) -> tuple[np.ndarray, np.ndarray]:
    """The model region before and after a horizontal drag across it (RGB)."""
    import cv2

    page.wait_for_timeout(1000)  # the first frames
    box = page.locator("model-viewer").bounding_box()
    before = cv2.imdecode(np.frombuffer(page.screenshot(clip=box), np.uint8), cv2.IMREAD_COLOR)
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx - 150, cy)
    page.mouse.down()
    page.mouse.move(cx + 150, cy, steps=15)
    page.mouse.up()
    page.wait_for_timeout(1500)  # the camera's damping settles
    after = cv2.imdecode(np.frombuffer(page.screenshot(clip=box), np.uint8), cv2.IMREAD_COLOR)
    return before[..., ::-1], after[..., ::-1]


def _assert_shows_the_model(page, errors):
    assert page.evaluate("document.body.dataset.model") == "loaded", page.inner_text("#model-status")
    before, after = _model_shots(page)
    assert not errors, errors
    differs = _not_blank(before)
    assert differs > 0.03, f"the model region is blank ({differs:.3f} of its pixels differ from the background)"
    turned = float((np.abs(before.astype(int) - after.astype(int)).sum(-1) > 40).mean())
    assert turned > 0.01, f"the model did not turn when dragged ({turned:.3f} of the pixels changed)"
    return before, after


def test_report_opened_from_disk(tmp_path, browser):
    """As people open it: the file's path in the browser, no server (file:// forbids module scripts by
    URL and fetches of other files, so the page must need neither)."""
    out = _run(tmp_path)
    page, errors = _open(browser, (out / "report.html").as_uri())
    _assert_shows_the_model(page, errors)
    page.close()
    # no WebGL: the static image, said so
    nogl, errors = _open(browser, (out / "report.html").as_uri(), no_webgl=True)
    assert nogl.evaluate("document.body.dataset.model") == "no-webgl"
    assert nogl.locator("#model-fallback").is_visible() and nogl.locator("model-viewer").count() == 0
    assert not errors, errors
    nogl.close()


def test_report_too_large_opened_from_disk_and_served(tmp_path, browser, monkeypatch):
    """A model too large to embed: from disk the static image and a one-line hint (no blocked fetch);
    served, the viewer loads the GLB beside the page."""
    monkeypatch.setattr(report_html, "MAX_PAGE_BYTES", 200_000)
    out = _run(tmp_path)
    page, errors = _open(browser, (out / "report.html").as_uri())
    assert page.evaluate("document.body.dataset.model") == "too-large"
    assert page.locator("#model-fallback").is_visible() and "too large" in page.inner_text("#model-status")
    assert not errors, errors
    page.close()
    srv = _serve(out)
    try:
        page, errors = _open(browser, f"http://127.0.0.1:{srv.server_address[1]}/report.html")
        _assert_shows_the_model(page, errors)
        page.close()
    finally:
        srv.shutdown()


def test_report_served_over_loopback_http(tmp_path, browser):
    out = _run(tmp_path)
    srv = _serve(out)
    url = f"http://127.0.0.1:{srv.server_address[1]}/report.html"
    try:
        page, errors = _open(browser, url)
        _assert_shows_the_model(page, errors)
        page.close()
        nogl, errors = _open(browser, url, no_webgl=True)
        assert nogl.evaluate("document.body.dataset.model") == "no-webgl"
        assert nogl.locator("#model-fallback").is_visible() and nogl.locator("model-viewer").count() == 0
        assert not errors, errors
        nogl.close()
    finally:
        srv.shutdown()
