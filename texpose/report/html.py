"""One self-contained HTML page per run: tables, figures, the resolved configs and versions, and an
interactive 3D view of the baked GLB.

The page is one file plus the figures it shows (by relative path, inside the run folder), and it works when
opened by its path (file://), as people open it, as well as served. A file:// page has an opaque origin, so
the browser refuses module scripts loaded by URL and fetches of other files; hence the 3D viewer (Google's
``<model-viewer>``, Apache-2.0, three.js inside; ``texpose/report/vendor/``, fetched from npm by ``make``; package
data of a wheel built after that) is inlined as a module script and the GLB is embedded as base64, handed to the
viewer as a ``data:`` URI.
Nothing is loaded from the network, so the folder can be zipped and sent. A page that would exceed
``MAX_PAGE_BYTES`` with the GLB embedded keeps only a link to it: opened from disk it shows the static image
with a one-line hint, served it loads the GLB beside it. Without WebGL (or without the viewer file) the page
shows the static image too and says why. The page records its state for people and tests alike:
``<body data-model="loading|loaded|error|no-webgl|too-large|none">``.
"""
from __future__ import annotations

import base64
import html
import importlib.resources
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ..data.io import write_text

# package data (git-ignored: `make` fetches it; a wheel or install made before that has no viewer and its pages show
# the static image), found through the import system wherever texpose is installed
VENDOR = importlib.resources.files("texpose.report") / "vendor"
VIEWER = "model-viewer.min.js"
# above this the page is slow to open and to send (the GLB grows by 4/3 as base64); the viewer is ~1.1 MB
MAX_PAGE_BYTES = 20_000_000


@dataclass
class Table:
    """A metric table: caption, header (C,), rows (R, C) of cells (numbers are formatted)."""

    caption: str
    header: Sequence[str]
    rows: Sequence[Sequence[Any]]
    note: str = ""


@dataclass
class Page:
    """What one report page shows; paths are relative to the run folder (or absolute inside it)."""

    title: str
    summary: str = ""
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)   # (path, caption)
    glb: str | None = None                                          # the 3D view
    poster: str | None = None                                       # its static fallback image
    configs: list[str] = field(default_factory=list)                # run_info_*.json to show
    extra_json: dict[str, Any] = field(default_factory=dict)        # e.g. report.json, shown folded


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "-" if v != v else f"{v:.4g}"
    return html.escape(str(v))


def _rel(out: Path, p: str) -> str:
    q = Path(p)
    if q.is_absolute():
        q = q.resolve().relative_to(out.resolve())
    return q.as_posix()


def viewer_available() -> bool:
    return (VENDOR / VIEWER).is_file()


_UNSAFE_IN_SCRIPT = re.compile(r"<(/script|!--)", re.I)


def _inline_js(code: str) -> str:
    """``code`` made safe as the text of an inline ``<script>``: the HTML parser ends a script at the first
    ``</script`` whatever JS context it sits in, and ``<!--`` (then ``<script``) can make it skip the real
    end tag. In minified code both occur only in string, template and regex literals or in comments, where
    ``\\x3C`` reads as ``<``."""
    return _UNSAFE_IN_SCRIPT.sub(lambda m: "\\x3C" + m.group(1), code)


def _viewer_code() -> str:
    code = (VENDOR / VIEWER).read_text(encoding="utf-8")
    # the source map is not shipped; a relative map URL would point beside the page, at nothing
    code = re.sub(r"\n//# sourceMappingURL=\S*\s*$", "\n", code)
    return _inline_js(code)


_SCRIPT = """
(function () {
  const body = document.body, mv = document.querySelector('model-viewer');
  const status = document.getElementById('model-status');
  function state(s, text) { body.dataset.model = s; if (status) status.textContent = text; }
  function fallback(why, s) {
    const img = document.getElementById('model-fallback');
    if (img) img.hidden = false;
    if (mv) mv.remove();
    state(s || (why === 'no WebGL' ? 'no-webgl' : 'error'), 'static image shown: ' + why);
  }
  if (!mv) return;
  const c = document.createElement('canvas');
  if (!(c.getContext('webgl2') || c.getContext('webgl'))) { fallback('no WebGL'); return; }
  // this classic script runs before the (deferred) inline module defines the viewer's element, so the
  // element starts with the embedded GLB and never fetches the file by its path (refused on file://)
  const data = document.getElementById('model-data');
  if (data) mv.setAttribute('src', 'data:model/gltf-binary;base64,' + data.textContent.trim());
  else if (location.protocol === 'file:') { fallback(mv.dataset.tooLarge, 'too-large'); return; }
  setTimeout(() => { if (!customElements.get('model-viewer')) fallback('the 3D viewer did not load'); }, 10000);
  mv.addEventListener('load', () => state('loaded', 'model loaded: drag to turn it, scroll to zoom'));
  mv.addEventListener('error', (e) => fallback('the model did not load'));
})();
"""

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; padding: 0 1em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
caption { text-align: left; font-weight: 600; padding-bottom: 0.3em; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
model-viewer, #model-fallback { width: 100%; height: 480px; background: #f3f3f3; }
pre { background: #f6f6f6; padding: 0.8em; overflow: auto; max-height: 30em; }
.note { color: #666; font-size: 0.9em; }
"""


def _drop_old_assets(out: Path) -> None:
    """Remove the viewer copy that earlier versions put beside the page; the page no longer reads it."""
    old = out / "report_assets" / VIEWER
    if old.is_file():
        old.unlink()
        try:
            (out / "report_assets").rmdir()
        except OSError:  # other files in it: not ours to remove
            pass


def _model_section(glb: str, fallback: str, embedded: str | None, size_mb: float) -> str:
    """The 3D view of ``glb``: with the GLB embedded (base64), or, too large for that, only its path and the
    hint the page shows when it cannot fetch that path (opened from disk)."""
    g = html.escape(glb)
    if embedded is not None:
        extra, data = "", f'<script type="application/octet-stream" id="model-data">{embedded}</script>'
    else:
        hint = (f"the model ({size_mb:.1f} MB) is too large to embed in this page: open {glb} in a glTF viewer, "
                f"or serve this folder over loopback HTTP (see the README on opening report pages)")
        extra, data = f' data-too-large="{html.escape(hint)}"', ""
    return (f'<h2>The textured model</h2><model-viewer src="{g}" camera-controls interaction-prompt="none" '
            f'shadow-intensity="0" exposure="1" alt="the baked model"{extra}></model-viewer>{data}{fallback}'
            f'<p id="model-status" class="note">loading the model ...</p>'
            f'<p class="note">File: <a href="{g}">{g}</a> (glTF: metres, +Y up)</p>')


def write_report(out_dir: str | Path, page: Page) -> Path:
    """Write ``OUT/report.html``; returns the page's path."""
    out = Path(out_dir)
    parts = [f"<h1>{html.escape(page.title)}</h1>"]
    if page.summary:
        parts.append(f"<p>{html.escape(page.summary)}</p>")
    head = ""
    state = "none"
    model = None  # (index in parts, GLB path, fallback, GLB bytes) of a 3D view still to be written
    if page.glb is not None:
        glb = _rel(out, page.glb)
        poster = _rel(out, page.poster) if page.poster else None
        fallback = (f'<img id="model-fallback" src="{html.escape(poster)}" alt="the baked model" hidden>' if poster
                    else '<p id="model-fallback" hidden>(no static image)</p>')
        if viewer_available():
            _drop_old_assets(out)
            head = f'<script type="module" id="model-viewer-code">{_viewer_code()}</script>'
            state = "loading"
            model = (len(parts), glb, fallback, (out / glb).read_bytes())
            parts.append("")
        else:
            state = "error"
            parts.append(f'<h2>The textured model</h2>{fallback.replace(" hidden", "")}<p id="model-status" '
                         f'class="note">static image shown: the 3D viewer is not installed '
                         f'({html.escape(str(VENDOR / VIEWER))}; `make` fetches it into the source tree, and a '
                         f'wheel built after that carries it)</p>')
    for t in page.tables:
        rows = "".join("<tr>" + "".join(f"<td>{_cell(c)}</td>" for c in r) + "</tr>" for r in t.rows)
        hdr = "".join(f"<th>{html.escape(str(h))}</th>" for h in t.header)
        parts.append(f"<table><caption>{html.escape(t.caption)}</caption><tr>{hdr}</tr>{rows}</table>")
        if t.note:
            parts.append(f'<p class="note">{html.escape(t.note)}</p>')
    for path, cap in page.figures:
        rel = _rel(out, path)
        parts.append(f'<figure><img src="{html.escape(rel)}" alt="{html.escape(cap)}">'
                     f"<figcaption>{html.escape(cap)}</figcaption></figure>")
    if page.configs or page.extra_json:
        parts.append("<h2>Configuration, seeds and versions</h2>")
    for c in page.configs:
        p = out / c
        if p.is_file():
            parts.append(f"<details><summary>{html.escape(c)}</summary><pre>"
                         f"{html.escape(json.dumps(json.loads(p.read_text()), indent=1))}</pre></details>")
    for name, obj in page.extra_json.items():
        parts.append(f"<details><summary>{html.escape(name)}</summary><pre>"
                     f"{html.escape(json.dumps(obj, indent=1, default=str))}</pre></details>")

    def document() -> str:
        return (f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(page.title)}'
                f'</title><link rel="icon" href="data:,"><style>{_STYLE}</style>{head}</head>'
                f'<body data-model="{state}">{"".join(parts)}<script>{_SCRIPT}</script></body></html>')

    if model is not None:
        i, glb, fallback, data = model
        parts[i] = _model_section(glb, fallback, base64.b64encode(data).decode("ascii"), len(data) / 1e6)
        doc = document()
        if len(doc.encode("utf-8")) > MAX_PAGE_BYTES:
            parts[i] = _model_section(glb, fallback, None, len(data) / 1e6)
            doc = document()
    else:
        doc = document()
    path = out / "report.html"
    write_text(path, doc)
    return path
