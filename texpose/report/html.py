"""One self-contained HTML page per run: tables, figures, the resolved configs and versions, and an
interactive 3D view of the baked GLB.

The page refers only to files inside the run folder: figures by relative path, the GLB, and the 3D viewer
(Google's ``<model-viewer>``, Apache-2.0, three.js inside), copied from the package
(``texpose/report/vendor/``, fetched from npm by ``make``) into ``OUT/report_assets/``; nothing is
loaded from the network when the page is opened, so the folder can be zipped and sent. Without WebGL
(or without the viewer file) the page shows a static image of the model instead and says why. The page
records its state for people and tests alike: ``<body data-model="loading|loaded|error|no-webgl|none">``.
"""
from __future__ import annotations

import html
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ..data.io import write_text

VENDOR = Path(__file__).resolve().parent / "vendor"
VIEWER = "model-viewer.min.js"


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


_SCRIPT = """
(function () {
  const body = document.body, mv = document.querySelector('model-viewer');
  const status = document.getElementById('model-status');
  function state(s, text) { body.dataset.model = s; if (status) status.textContent = text; }
  function fallback(why) {
    const img = document.getElementById('model-fallback');
    if (img) img.hidden = false;
    if (mv) mv.remove();
    state(why === 'no WebGL' ? 'no-webgl' : 'error', 'static image shown: ' + why);
  }
  if (!mv) return;
  const c = document.createElement('canvas');
  if (!(c.getContext('webgl2') || c.getContext('webgl'))) { fallback('no WebGL'); return; }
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


def write_report(out_dir: str | Path, page: Page) -> Path:
    """Write ``OUT/report.html`` (and ``OUT/report_assets/``); returns the page's path."""
    out = Path(out_dir)
    parts = [f"<h1>{html.escape(page.title)}</h1>"]
    if page.summary:
        parts.append(f"<p>{html.escape(page.summary)}</p>")
    head = ""
    state = "none"
    if page.glb is not None:
        glb = _rel(out, page.glb)
        poster = _rel(out, page.poster) if page.poster else None
        fallback = (f'<img id="model-fallback" src="{html.escape(poster)}" alt="the baked model" hidden>' if poster
                    else '<p id="model-fallback" hidden>(no static image)</p>')
        if viewer_available():
            (out / "report_assets").mkdir(parents=True, exist_ok=True)
            shutil.copyfile(VENDOR / VIEWER, out / "report_assets" / VIEWER)
            head = f'<script type="module" src="report_assets/{VIEWER}"></script>'
            state = "loading"
            parts.append(f'<h2>The textured model</h2><model-viewer src="{html.escape(glb)}" camera-controls '
                         f'interaction-prompt="none" shadow-intensity="0" exposure="1" alt="the baked model">'
                         f'</model-viewer>{fallback}<p id="model-status" class="note">loading the model ...</p>'
                         f'<p class="note">File: <a href="{html.escape(glb)}">{html.escape(glb)}</a> (glTF: metres, '
                         f'+Y up)</p>')
        else:
            state = "error"
            parts.append(f'<h2>The textured model</h2>{fallback.replace(" hidden", "")}<p id="model-status" '
                         f'class="note">static image shown: the 3D viewer is not installed '
                         f'({html.escape(str(VENDOR / VIEWER))}; `make` fetches it)</p>')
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
    doc = (f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(page.title)}</title>'
           f'<link rel="icon" href="data:,"><style>{_STYLE}</style>{head}</head>'
           f'<body data-model="{state}">{"".join(parts)}<script>{_SCRIPT}</script></body></html>')
    path = out / "report.html"
    write_text(path, doc)
    return path
