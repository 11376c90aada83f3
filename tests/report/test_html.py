"""report.html: the page's content, its fallback without the viewer, and the page in a real browser
(headless Chromium through Playwright: no console errors, the 3D view reports the model loaded, the
screenshot's model region is not blank; without WebGL the static image is shown)."""
from __future__ import annotations

import functools
import http.server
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


def _run(tmp_path: Path) -> Path:
    """A tiny generated run: a textured box as GLB, a figure, a run info and a report."""
    out = tmp_path / "run"
    (out / "baked").mkdir(parents=True)
    box = trimesh.creation.box((80.0, 50.0, 30.0))
    V = np.asarray(box.vertices)
    uv = (V[:, :2] - V[:, :2].min(0)) / np.ptp(V[:, :2], 0)
    y, x = np.mgrid[0:64, 0:64]
    tex = np.stack([x * 4, y * 4, ((x // 8 + y // 8) % 2) * 255], -1).astype(np.uint8)  # bright, not blank
    export_glb(TexturedMesh(V, np.asarray(box.faces), np.asarray(box.vertex_normals), uv, tex),
               out / "baked" / "obj_000001.glb")
    write_image(out / "side_by_side.png", np.tile(tex, (1, 3, 1)))
    write_json(out / "run_info_demo.json", {"stage": "demo", "config": {"seed": 0}, "versions": {"texpose": "x"}})
    page = Page(title="tiny run", summary="a generated box", glb="baked/obj_000001.glb", poster="side_by_side.png",
                tables=[Table("PSNR (dB)", ["reference", "CAD", "learned"], [["true texture", 12.5, 14.25]])],
                figures=[("side_by_side.png", "photo | CAD | learned")], configs=["run_info_demo.json"],
                extra_json={"report.json": {"psnr_db": {"cad": 12.5}}})
    write_report(out, page)
    return out


def test_report_page_content(tmp_path):
    out = _run(tmp_path)
    doc = (out / "report.html").read_text()
    assert "<td>true texture</td><td>12.5</td><td>14.25</td>" in doc
    assert 'src="baked/obj_000001.glb"' in doc and 'src="side_by_side.png"' in doc
    assert "run_info_demo.json" in doc and "&quot;seed&quot;: 0" in doc
    # self-contained: the viewer is copied beside the page, nothing is fetched from elsewhere
    assert (out / "report_assets" / "model-viewer.min.js").is_file()
    assert "http://" not in doc and "https://" not in doc


def test_report_without_viewer_shows_the_image(tmp_path, monkeypatch):
    monkeypatch.setattr(report_html, "VENDOR", tmp_path / "none")
    out = _run(tmp_path)
    doc = (out / "report.html").read_text()
    assert 'data-model="error"' in doc and "<model-viewer" not in doc
    assert '<img id="model-fallback" src="side_by_side.png" alt="the baked model">' in doc  # not hidden
    assert "the 3D viewer is not installed" in doc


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


def _serve(folder: Path):
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    handler.log_message = lambda *a, **k: None
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)  # loopback only
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv


def test_report_in_headless_chromium(tmp_path):
    sync_playwright = _browser_or_skip()
    out = _run(tmp_path)
    srv = _serve(out)
    url = f"http://127.0.0.1:{srv.server_address[1]}/report.html"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            errors = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.body.dataset.model !== 'loading'", timeout=60000)
            assert page.evaluate("document.body.dataset.model") == "loaded", page.inner_text("#model-status")
            page.wait_for_timeout(1000)  # the first frames
            shot = tmp_path / "report.png"
            box = page.locator("model-viewer").bounding_box()
            page.screenshot(path=str(shot), clip=box)
            # no WebGL: the static image, said so
            nogl = browser.new_page()
            page_nogl_errors = []
            nogl.on("pageerror", lambda e: page_nogl_errors.append(str(e)))
            nogl.add_init_script("HTMLCanvasElement.prototype.getContext = function () { return null; };")
            nogl.goto(url)
            nogl.wait_for_function("document.body.dataset.model !== 'loading'", timeout=30000)
            assert nogl.evaluate("document.body.dataset.model") == "no-webgl"
            assert nogl.locator("#model-fallback").is_visible() and nogl.locator("model-viewer").count() == 0
            assert not page_nogl_errors, page_nogl_errors
            browser.close()
    finally:
        srv.shutdown()
    assert not errors, errors
    import cv2

    img = cv2.imread(str(shot))
    bg = np.median(img.reshape(-1, 3), 0)
    differs = (np.abs(img.astype(int) - bg).sum(-1) > 40).mean()
    assert differs > 0.03, f"the model region is blank ({differs:.3f} of its pixels differ from the background)"
