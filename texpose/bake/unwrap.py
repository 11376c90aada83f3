"""UV unwrapping with xatlas, run in a child process with retries.

xatlas segfaults on some closed smooth meshes (an 82k-face icosphere here), so it
runs in a separate interpreter; when the child dies, the parent retries with a
tiny vertex jitter and a smaller ``max_chart_area``.

UV convention of :class:`UVAtlas` (the OBJ/Blender/BOP one): ``uv`` (V, 2) in
[0, 1] with v = 0 at the *bottom* of the texture image; texel (i, j) of an (H, W)
image (row 0 at the top) is centred at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H,
as :func:`texpose.geometry.mesh.sample_texture` reads it. xatlas' own uvs have
v = 0 at row 0; :func:`unwrap` flips them.
"""
from __future__ import annotations

import hashlib
import logging
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry.mesh import Mesh

log = logging.getLogger(__name__)

_CHILD = Path(__file__).with_name("_xatlas_child.py")


class UnwrapError(RuntimeError):
    """xatlas failed on every attempt, or gave an unusable atlas."""


@dataclass
class UnwrapConfig:
    """Options of :func:`unwrap`.

    resolution: side of the square atlas (texels); padding: texels between charts;
    max_chart_area_frac: xatlas' max_chart_area as a fraction of the surface area
    (0: unlimited). Bounded charts make xatlas much faster on scanned meshes
    (LM-O holepuncher: 50 s unbounded, ~4 s at 1/50); retries divide it by ``retry_area_div``.
    attempts: total tries; jitter_frac: vertex jitter (std) on the first retry, as
    a fraction of the mesh extent, x3 on each further retry (charting only: the
    atlas keeps the exact vertices); timeout_s per try; cache_dir: keep atlases keyed by mesh and
    options (None: no cache); crash_attempts: test hook, the first n children
    kill themselves with SIGSEGV.
    """

    resolution: int = 1024
    padding: int = 4
    max_chart_area_frac: float = 1.0 / 64.0
    max_cost: float = 2.0
    block_align: bool = False
    attempts: int = 3
    retry_area_div: float = 4.0
    jitter_frac: float = 1e-4
    timeout_s: float = 600.0
    seed: int = 0
    cache_dir: Path | None = None
    crash_attempts: int = 0


@dataclass
class UVAtlas:
    """A mesh cut along UV seams with one square atlas page.

    vertices (Va, 3) mm; faces (F, 3) (same order and corners as the unwrapped
    mesh); normals (Va, 3); uv (Va, 2) (v = 0 at the bottom, see the module doc);
    vmapping (Va,) index of each atlas vertex in the unwrapped mesh; size: atlas
    side in texels.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    vmapping: np.ndarray
    size: int
    padding: int
    chart_count: int
    utilization: float
    attempts: int
    stats: dict = field(default_factory=dict)

    def uv_pixels(self, size: int | None = None) -> np.ndarray:
        """(Va, 2) continuous image coordinates (x right, y down; texel centres at
        k + 0.5) in an atlas of side ``size`` (default: the atlas size)."""
        s = self.size if size is None else size
        return np.stack([self.uv[:, 0] * s, (1.0 - self.uv[:, 1]) * s], 1)


def _run_child(V: np.ndarray, F: np.ndarray, N: np.ndarray | None, opts: dict, timeout_s: float):
    with tempfile.TemporaryDirectory(prefix="texpose_xatlas_") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, V=V.astype(np.float32), F=F.astype(np.uint32),
                 N=np.zeros(0, np.float32) if N is None else N.astype(np.float32), **opts)
        try:
            proc = subprocess.run([sys.executable, str(_CHILD), str(src), str(dst)], capture_output=True,
                                  timeout=timeout_s, text=True)
        except subprocess.TimeoutExpired:
            return None, f"timed out after {timeout_s:.0f} s"
        if proc.returncode != 0 or not dst.is_file():
            why = (f"killed by signal {-proc.returncode}" if proc.returncode < 0
                   else f"exit status {proc.returncode}")
            tail = proc.stderr.strip().splitlines()[-1:] if proc.stderr else []
            return None, why + (f" ({tail[0]})" if tail else "")
        with np.load(dst) as d:
            return {k: d[k] for k in d.files}, None


def _cache_key(V, F, cfg: UnwrapConfig) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(F, np.int64).tobytes())
    h.update(repr((cfg.resolution, cfg.padding, cfg.max_chart_area_frac, cfg.max_cost, cfg.block_align,
                   cfg.retry_area_div, cfg.jitter_frac, cfg.seed)).encode())
    return h.hexdigest()[:20]


def unwrap(mesh: Mesh, cfg: UnwrapConfig | None = None) -> UVAtlas:
    """Unwrap ``mesh`` (clean it first: :func:`texpose.bake.clean.clean_mesh`) into
    one square atlas page of ``cfg.resolution`` texels, charts ``cfg.padding`` apart.

    Raises :class:`UnwrapError` naming the mesh when every attempt fails.
    """
    cfg = cfg or UnwrapConfig()
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    name = str(mesh.path) if mesh.path is not None else "mesh"
    cache = None
    if cfg.cache_dir is not None:
        cache = Path(cfg.cache_dir) / f"uv_{_cache_key(V, F, cfg)}.npz"
        if cache.is_file():
            with np.load(cache) as d:
                res = {k: d[k] for k in d.files}
            return _build(V, F, mesh.vertex_normals, res, cfg, int(res["attempt"]), {"cached": True})
    area = float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum() / 2)
    extent = float((V.max(0) - V.min(0)).max())
    rng = np.random.default_rng(cfg.seed)
    errors = []
    for attempt in range(cfg.attempts):
        Vi = V
        frac = cfg.max_chart_area_frac
        if attempt > 0:
            # 1e-4 of the extent is well below a texel and enough to get past the
            # 82k-face icosphere crash (1e-5 is not); grows x3 per retry
            Vi = V + rng.normal(scale=cfg.jitter_frac * extent * 3.0 ** (attempt - 1), size=V.shape)
            frac = (frac or 1.0) / cfg.retry_area_div ** attempt
        # xatlas overshoots the resolution by 10-50 % (then rescaled in _build): ask
        # for a wider padding so the final gap stays near cfg.padding
        opts = dict(resolution=cfg.resolution, padding=int(np.ceil(cfg.padding / 0.8)), max_chart_area=frac * area,
                    max_cost=cfg.max_cost, block_align=cfg.block_align,
                    crash=int(attempt < cfg.crash_attempts))
        t0 = time.perf_counter()
        res, err = _run_child(Vi, F, mesh.vertex_normals, opts, cfg.timeout_s)
        if res is not None and int(res["atlas_count"]) != 1:
            res, err = None, f"{int(res['atlas_count'])} atlas pages instead of one"
        if res is not None and not np.array_equal(res["vmapping"][res["indices"]], F):
            res, err = None, "face order changed"
        if res is None:
            log.warning("%s: xatlas attempt %d/%d failed: %s; retrying with jitter and smaller charts",
                        name, attempt + 1, cfg.attempts, err)
            errors.append(err)
            continue
        res["attempt"] = np.int64(attempt + 1)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_suffix(".tmp.npz")
            np.savez(tmp, **res)
            tmp.replace(cache)
        return _build(V, F, mesh.vertex_normals, res, cfg, attempt + 1,
                      {"unwrap_s": time.perf_counter() - t0, "errors": errors})
    raise UnwrapError(f"{name}: xatlas failed {cfg.attempts} times ({'; '.join(errors)}); "
                      f"try other UnwrapConfig.max_chart_area_frac or simplify the mesh")


def _build(V, F, normals, res: dict, cfg: UnwrapConfig, attempts: int, stats: dict) -> UVAtlas:
    vm = np.asarray(res["vmapping"], np.int64)
    W, H = int(res["width"]), int(res["height"])
    # xatlas' size only approximates the requested resolution: rescale its texel
    # grid uniformly (square texels) so the whole layout fits the square page.
    scale = cfg.resolution / max(W, H)
    px = np.asarray(res["uvs"], np.float64) * np.array([W, H]) * scale
    uv = np.stack([px[:, 0] / cfg.resolution, 1.0 - px[:, 1] / cfg.resolution], 1)
    stats = dict(stats, xatlas_size=(W, H), scale=scale,
                 effective_padding=float(np.ceil(cfg.padding / 0.8) * scale))
    return UVAtlas(vertices=V[vm], faces=np.asarray(res["indices"], np.int64), normals=np.asarray(normals)[vm],
                   uv=uv, vmapping=vm, size=cfg.resolution, padding=cfg.padding,
                   chart_count=int(res["chart_count"]), utilization=float(res["utilization"]),
                   attempts=attempts, stats=stats)
