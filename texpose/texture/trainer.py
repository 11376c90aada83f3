"""Geometric pretraining and texture learning (paper sec. 3.2), with checkpoints and resume.

Stage 1 :func:`pretrain_geometry`: h_sigma + throw-away radiance on exact CAD views
(E_pre), shell sampler with extra samples in front of the surface to teach empty space.
Stage 2 :class:`TextureTrainer`: geometry frozen (coordinate frame and shape stay the
CAD's), static + transient heads and per-image codes learned from real patches at the
*initial pose estimates* with E_tex = E_rec + lambda_adv E_adv + lambda_reg E_reg.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from ..checkpoint import load_torch_file, plain
from ..data.io import DataError, atomic_path
from ..geometry.mesh import Mesh
from ..runinfo import check_device, write_run_info
from .data import PatchBatch, SyntheticRays, TextureDataset, synthetic_views
from .config import FieldConfig, PretrainConfig, TextureConfig
from .field import TextureField, build_field
from .frame import FieldFrame
from .losses import PatchDiscriminator, d_loss, g_adv_loss, pretrain_loss, rec_loss, reg_loss
from .rays import RayBatch, autocast_ctx, render_rays, resolve_bf16

log = logging.getLogger(__name__)


def _adam(params, lr: float):
    try:  # fused Adam is much faster for the embedding tables on CPU
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


def _exp_decay(opt, lr0: float, lr1: float, iters: int, warmup: int = 0):
    """lr0 -> lr1 exponentially over ``iters``, after a linear warm-up of ``warmup`` steps."""
    g = (lr1 / lr0) ** (1.0 / max(iters, 1))
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda it: g ** min(it, iters) * (min(1.0, (it + 1) / warmup) if warmup > 0 else 1.0))


def write_loss_curves(path: str | Path, history: dict[str, list[float]], title: str = "") -> None:
    """Loss terms vs iteration as a PNG (matplotlib Agg), written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in history if k not in ("iter", "time") and len(history[k])]
    n = max(len(keys), 1)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    it = np.asarray(history.get("iter", []))
    for ax, k in zip(axes.flat, keys):
        y = np.asarray(history[k], dtype=np.float64)
        x = it[:len(y)] if len(it) >= len(y) else np.arange(len(y))
        ax.plot(x, y, lw=0.6, alpha=0.4)
        if len(y) > 10:
            w = max(len(y) // 30, 2)
            ax.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, mode="valid"), lw=1.2)
        ax.set_title(k, fontsize=9)
        if (y > 0).all():
            ax.set_yscale("log")
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    # fixed margins: tight_layout on log axes took ~10 s per figure here
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.1, top=0.85, wspace=0.35, hspace=0.6)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def _save(path: Path, obj: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _load(path: Path, device, what: str) -> dict:
    """A checkpoint's state dict; a missing, truncated or foreign file (one that would run code when
    unpickled included, see :mod:`texpose.checkpoint`) raises :class:`DataError` naming it."""
    path = Path(path)
    st = load_torch_file(path, what, device)  # as data only: a file that would run code is refused
    if not isinstance(st, dict) or "field" not in st:
        raise DataError(f"{path}: not a texpose {what} (no texture-field state in it)")
    return st


_RESUME_HINT = "use another output folder or start over with --no-resume"


# ---------------------------------------------------------------- stage 1
# FieldConfig fields that shape the pretrained part (geometry branch + pre_head)
_GEOMETRY_KEYS = ("geo_depth", "geo_width", "geo_skip", "xyz_freqs", "dir_freqs", "density_scale")


def pretrain_geometry(mesh: Mesh, cfg: PretrainConfig, out_dir: str | Path | None = None,
                      pool: SyntheticRays | None = None, resume: bool = True) -> TextureField:
    """Train h_sigma (+ throw-away head) on exact CAD views. Writes ``OUT/pretrain.pt``.

    ``pool`` replaces the ray-cast views, e.g. by
    :func:`texpose.texture.data.synthetic_views_from_bop` on a Blender-rendered scene.
    """
    cfg = replace(cfg, bf16=resolve_bf16(cfg.bf16, cfg.device))  # the run info records what ran
    dev = torch.device(check_device(cfg.device))
    out = Path(out_dir) if out_dir is not None else None
    ckpt = out / "pretrain.pt" if out is not None else None
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    if pool is None:
        pool = synthetic_views(mesh, cfg.n_views, cfg.view_size, rng, box_scale=cfg.sampler.box_scale)
    pool = pool.to(dev)
    with torch.random.fork_rng(devices=[]):  # seeded weight init without touching the global RNG
        torch.manual_seed(cfg.seed)
        fld = TextureField(cfg.field, FieldFrame.from_mesh(mesh)).to(dev)
    opt = _adam([p for n, p in fld.named_parameters() if n.startswith(("geometry", "pre_head"))], cfg.lr)
    sched = _exp_decay(opt, cfg.lr, cfg.lr_end, cfg.iters)
    hist: dict[str, list[float]] = {"iter": [], "total": [], "rgb": [], "mask": [], "depth": [], "free": []}
    start = 0
    if resume and ckpt is not None and ckpt.is_file():
        st = _load(ckpt, dev, "pretraining checkpoint")
        old, new = st.get("field_config") or {}, asdict(fld.cfg)
        if any(old.get(k) != new[k] for k in _GEOMETRY_KEYS):
            raise DataError(f"{ckpt}: pretrained with another geometry configuration "
                            f"({ {k: old.get(k) for k in _GEOMETRY_KEYS} }); {_RESUME_HINT}")
        try:
            # only the geometry branch and its throw-away head are pretrained: texture-head
            # settings may have changed since
            fld.load_state_dict({k: v for k, v in st["field"].items()
                                 if k.startswith(("geometry.", "pre_head."))}, strict=False)
            if st.get("opt") is not None:
                opt.load_state_dict(st["opt"])
                sched.load_state_dict(st["sched"])
            gen.set_state(st["gen"])
            hist, start = st["history"], st["iteration"]
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise DataError(f"{ckpt}: cannot resume from this pretraining checkpoint "
                            f"({type(e).__name__}: {e}); {_RESUME_HINT}") from None
        log.info("pretraining resumed at iteration %d from %s", start, ckpt)
    if out is not None:
        write_run_info(out, "pretrain_texture", cfg, cfg.seed)
    from tqdm import tqdm

    bar = tqdm(range(start, cfg.iters), desc="pretrain geometry", disable=not cfg.progress)
    for it in bar:
        b = pool.sample(cfg.rays, gen)
        r = render_rays(fld, b.rays, "pretrain", cfg.sampler, generator=gen, bf16=cfg.bf16).full
        nf = cfg.sampler.n_front
        fw = r.weights[:, :nf].sum(-1) if nf > 0 else None
        # random background behind the rendered colour: a colour head cannot make up for
        # missing opacity (otherwise colour and density co-adapt into a soft surface)
        bg = torch.rand((len(b), 3), generator=gen).to(dev)
        rgb = r.rgb + (1.0 - r.opacity[:, None]) * bg
        L = pretrain_loss(rgb, r.opacity, r.depth, b.rgb, b.mask, b.rgb_valid, b.depth,
                          cfg.lambda_mask, cfg.lambda_depth, fw, cfg.lambda_free)
        opt.zero_grad(set_to_none=True)
        L["total"].backward()
        opt.step()
        sched.step()
        hist["iter"].append(it)
        for k in ("total", "rgb", "mask", "depth", "free"):
            hist[k].append(float(L[k].detach()))
        if it % 10 == 0:
            bar.set_postfix({k: f"{hist[k][-1]:.4f}" for k in ("rgb", "mask", "depth")})
    state = {**fld.state(), "opt": opt.state_dict(), "sched": sched.state_dict(), "gen": gen.get_state(),
             "history": plain(hist), "iteration": int(cfg.iters), "stage": "pretrain"}
    if ckpt is not None:
        _save(ckpt, state)
        write_loss_curves(out / "pretrain_losses.png", hist, "geometric pretraining (E_pre)")
    fld.history = hist  # type: ignore[attr-defined]
    return fld


# ---------------------------------------------------------------- stage 2
def texture_field_from_pretrained(pre: TextureField, n_images: int, **overrides) -> TextureField:
    """A new field with n_images codes, the pretrained geometry (frozen) and fresh heads
    (``overrides``: texture-head fields of :class:`FieldConfig`, e.g. the encoding)."""
    cfg = FieldConfig(**{**pre.cfg.__dict__, **overrides, "n_images": n_images})
    fld = TextureField(cfg, pre.frame)
    sd = {k: v for k, v in pre.state_dict().items() if k.startswith(("geometry.", "pre_head."))}
    missing = fld.load_state_dict(sd, strict=False)
    assert not missing.unexpected_keys
    fld.freeze_geometry()
    return fld.to(next(pre.parameters()).device)


def grid_resolution_for(dataset: TextureDataset, radius_mm: float, cell_px: float = 1.0, lo: int = 32,
                        hi: int = 2048) -> int:
    """Finest hash-grid resolution with one cell per ``cell_px`` median training-pixel footprints.

    The grid spans 2 field units = 2 radius_mm; a crop pixel at the object's depth z
    covers z / f_crop mm. Finer cells would only be seen by single pixels of single
    views and learn their noise and pose error instead of texture.
    """
    fp = [v.T_m2c[2, 3] / v.K_crop[0, 0] for v in dataset.views]
    return int(np.clip(round(2.0 * radius_mm / (cell_px * float(np.median(fp)))), lo, hi))


class TextureTrainer:
    """Texture learning on a :class:`TextureDataset` from a pretrained field.

    Writes into ``out_dir``: ``texture.pt`` (checkpoint, resumable; loadable with
    :func:`texpose.texture.field.load_texture_field`), ``texture_losses.png``,
    ``run_info_learn_texture.json``.
    """

    def __init__(self, pretrained: TextureField, dataset: TextureDataset, cfg: TextureConfig,
                 out_dir: str | Path | None = None):
        self.cfg = cfg = replace(cfg, bf16=resolve_bf16(cfg.bf16, cfg.device))  # the run info records what ran
        self.ds = dataset
        self.dev = torch.device(check_device(cfg.device))
        self.out = Path(out_dir) if out_dir is not None else None
        with torch.random.fork_rng(devices=[]):  # seeded weight init without touching the global RNG
            torch.manual_seed(cfg.seed)
            enc = {"texture_encoding": cfg.texture_encoding, "static_pe_freqs": cfg.static_pe_freqs,
                   "static_view_dirs": cfg.static_view_dirs, "static_colour": cfg.static_colour}
            if "hashgrid" in cfg.texture_encoding:
                enc.update(grid_levels=cfg.grid_levels,
                           grid_max_res=cfg.grid_max_res or grid_resolution_for(dataset, pretrained.frame.radius_mm,
                                                                                cfg.grid_cell_px))
            self.field = texture_field_from_pretrained(pretrained.to(self.dev), len(dataset), **enc).to(self.dev)
            self.D = PatchDiscriminator(9, 64, cfg.patch).to(self.dev) if cfg.use_adv else None
        groups = [{"params": self.field.texture_params() + self.field.embedding_params(), "lr": cfg.lr}]
        if self.field.grid_params():
            groups.append({"params": self.field.grid_params(), "lr": cfg.lr_grid})
        self.opt = _adam(groups, cfg.lr)
        self.sched = _exp_decay(self.opt, cfg.lr, cfg.lr_end, cfg.iters, warmup=0)
        self.d_opt = self.vgg = None
        if cfg.use_adv:
            self.d_opt = torch.optim.RMSprop(self.D.parameters(), lr=cfg.d_lr)
        if cfg.use_reg:
            from .vgg import load_vgg_features
            self.vgg = load_vgg_features(cfg.vgg19_weights).to(self.dev)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.iteration = 0
        self.history: dict[str, list[float]] = {"iter": [], "time": []}
        # pose refinement: corrections, their optimiser, which views still count and why not
        V = len(dataset)
        self.refiner = self.pose_opt = self.pose_sched = None
        self.active = np.ones(V, bool)
        self.residual = np.full(V, np.nan)       # running mean colour residual (MSE) per view
        self.dropped: dict[int, str] = {}        # view index -> why it was dropped
        self.guarded: dict[int, str] = {}        # view index -> why it keeps its initial pose (the guard)
        self.iou0: dict[int, float] = {}         # the initial silhouette's IoU with the given mask
        rc = cfg.refine
        if rc.enabled:
            from .poses import PoseRefiner

            self.refiner = PoseRefiner(np.stack([v.T_m2c for v in dataset.views])).to(self.dev)
            self.pose_opt = torch.optim.Adam([{"params": [self.refiner.rot], "lr": rc.lr_rot},
                                              {"params": [self.refiner.trans], "lr": rc.lr_trans}])
            n = max(cfg.iters - self.warmup_iters, 1)
            self.pose_sched = _exp_decay(self.pose_opt, 1.0, rc.lr_end_frac, n)

    @property
    def warmup_iters(self) -> int:
        return int(round(self.cfg.refine.warmup_frac * self.cfg.iters))

    def c2f_progress(self, it: int) -> float | None:
        """Where BARF's coarse-to-fine window stands (0..1), None once fully open or without refinement."""
        rc = self.cfg.refine
        if self.refiner is None:
            return None
        a, b = rc.c2f_start * self.cfg.iters, rc.c2f_end * self.cfg.iters
        if it >= b:
            return None
        return float(np.clip((it - a) / max(b - a, 1.0), 0.0, 1.0))

    def refined_poses(self) -> np.ndarray:
        """(V, 4, 4) the current poses of the training views (the initial ones without refinement)."""
        if self.refiner is None:
            return np.stack([v.T_m2c for v in self.ds.views])
        return self.refiner.current()

    def refinement_report(self) -> dict:
        """Per view: the correction (deg, mm), the residual, whether it was dropped and why; medians."""
        if self.refiner is None:
            return {"enabled": False}
        deg, mm = self.refiner.corrections()
        views = [{"im_id": int(v.im_id), "rot_deg": float(deg[i]), "trans_mm": float(mm[i]),
                  "residual_mse": None if np.isnan(self.residual[i]) else float(self.residual[i]),
                  "dropped": i in self.dropped, **({"why": self.dropped[i]} if i in self.dropped else {}),
                  "kept_initial": i in self.guarded, **({"guard": self.guarded[i]} if i in self.guarded else {})}
                 for i, v in enumerate(self.ds.views)]
        keep = self.active
        return {"enabled": True, "median_rot_deg": float(np.median(deg[keep])),
                "median_trans_mm": float(np.median(mm[keep])),
                "dropped_im_ids": [int(self.ds.views[i].im_id) for i in sorted(self.dropped)],
                "kept_initial_im_ids": [int(self.ds.views[i].im_id) for i in sorted(self.guarded)], "views": views}

    def _follow_corrections(self, rays: RayBatch, view: torch.Tensor, idx: np.ndarray, T_cur: np.ndarray
                            ) -> RayBatch:
        """Pixel rays cast at the current poses T_cur (of the views ``idx``) moved by the corrections:
        the identity in value, their gradient in backward. Only the full-resolution pixel rays carry the
        pose gradient; the patches stay at the current poses (half the backward cost, and the finest
        pixels carry the sharpest alignment signal)."""
        from .poses import moved_rays

        uniq, pos = np.unique(idx, return_index=True)
        u = torch.as_tensor(uniq, device=self.dev)
        M = self.refiner.relative(u, T_cur[pos])
        lookup = torch.full((len(self.ds),), -1, dtype=torch.long, device=self.dev)
        lookup[u] = torch.arange(len(uniq), device=self.dev)
        return moved_rays(rays, M[lookup[view]])

    def _silhouette_term(self, idx: np.ndarray, T_cur: np.ndarray) -> torch.Tensor | None:
        """The mean over the batch's views with a given mask of texpose.texture.poses.silhouette_loss at their
        current poses (differentiable in the corrections); None where no view misses any mask pixel."""
        from .poses import silhouette_loss, silhouette_targets

        S, rc = self.ds.crop_size, self.cfg.refine
        uniq, pos = np.unique(idx, return_index=True)
        terms = []
        for i, p in zip(uniq, pos):
            v = self.ds.views[int(i)]
            if v.given is None or not self.active[i] or int(i) in self.guarded:
                continue
            gb = self.ds.caster.render(T_cur[p], v.K_crop, S, S, with_color=False)
            # the object may hide behind an occluder where the initial silhouette left the mask, nowhere else
            allowed = v.given | v.occluded if v.occluded is not None else v.given
            q, X, w = silhouette_targets(gb.hit, gb.xyz_m, v.given, allowed, rc.silhouette_points, self.rng)
            if len(q) == 0:
                continue
            R, t = self.refiner.poses_torch(torch.as_tensor([int(i)], device=self.dev))
            terms.append(silhouette_loss(R[0], t[0], v.K_crop, q, X, w, int(v.given.sum())))
        return torch.stack(terms).mean() if terms else None

    def _silhouette_iou(self, i: int, T: np.ndarray) -> float:
        from .poses import mask_iou

        v, S = self.ds.views[i], self.ds.crop_size
        return mask_iou(self.ds.caster.render(T, v.K_crop, S, S, with_color=False).hit, v.given)

    def _guard_views(self) -> None:
        """The guard: a view (with a given mask) whose refined silhouette fits that mask worse than its initial
        one keeps its initial pose from then on."""
        rc = self.cfg.refine
        if not rc.guard or self.ds.masks_from_poses:
            return
        T = self.refiner.current()
        for i in np.flatnonzero(self.active):
            i = int(i)
            v = self.ds.views[i]
            if v.given is None or i in self.guarded:
                continue
            if i not in self.iou0:
                self.iou0[i] = self._silhouette_iou(i, self.refiner.T0[i])
            iou = self._silhouette_iou(i, T[i])
            if iou < self.iou0[i] - rc.guard_tol:
                self.guarded[i] = f"refined silhouette IoU {iou:.3f} < initial {self.iou0[i]:.3f}"
                with torch.no_grad():
                    self.refiner.rot[i] = 0.0
                    self.refiner.trans[i] = 0.0
                log.info("texture view %d (image %d) keeps its initial pose: %s", i, v.im_id, self.guarded[i])

    def _check_views(self) -> None:
        """Drop views that moved beyond the bounds or fit far worse than the others; re-derive the
        masks that came from the poses at the refined poses."""
        rc = self.cfg.refine
        deg, mm = self.refiner.corrections()
        diam = float(np.linalg.norm(self.ds.mesh.vertices.max(0) - self.ds.mesh.vertices.min(0)))  # bbox diagonal
        res = np.where(self.active, self.residual, np.nan)
        med = np.nanmedian(res) if np.isfinite(res).any() else np.nan
        for i in np.flatnonzero(self.active):
            why = None
            if deg[i] > rc.max_rot_deg or mm[i] > rc.max_trans_frac * diam:
                why = f"refined by {deg[i]:.1f} deg / {mm[i]:.1f} mm (bounds {rc.max_rot_deg} deg / " \
                      f"{rc.max_trans_frac:g} x {diam:.0f} mm)"
            elif np.isfinite(med) and res[i] > max(rc.outlier_factor * med, rc.outlier_min_mse):
                why = f"colour residual {res[i]:.4f} > {rc.outlier_factor:g} x the median {med:.4f} " \
                      f"(and > {rc.outlier_min_mse:g})"
            if why is not None and self.active.sum() > max(2, len(self.active) // 2):
                self.active[i] = False
                self.dropped[int(i)] = why
                log.warning("texture view %d (image %d) dropped: %s", i, self.ds.views[i].im_id, why)
        self._guard_views()
        self._rederive_masks()

    def _rederive_masks(self) -> None:
        """The active views' masks at their refined poses, where the masks came from the poses."""
        if self.ds.masks_from_poses:
            T = self.refiner.current()
            for i in np.flatnonzero(self.active):
                self.ds.set_mask(int(i), self.ds.mask_at(int(i), T[i]))

    # ------------------------------------------------------------ checkpoints
    @property
    def ckpt_path(self) -> Path | None:
        return self.out / "texture.pt" if self.out is not None else None

    def save(self) -> None:
        if self.ckpt_path is None:
            return
        # plain data beside the tensors (numpy arrays and scalars as lists and Python numbers): it
        # loads with weights_only=True
        st = {**self.field.state(), "stage": "texture", "iteration": int(self.iteration),
              "opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
              "D": self.D.state_dict() if self.D is not None else None,
              "d_opt": self.d_opt.state_dict() if self.d_opt is not None else None,
              "rng": plain(self.rng.bit_generator.state), "gen": self.gen.get_state(),
              "history": plain(self.history), "im_ids": plain([v.im_id for v in self.ds.views])}
        if self.refiner is not None:
            st.update(refiner=self.refiner.state_dict(), pose_opt=self.pose_opt.state_dict(),
                      pose_sched=self.pose_sched.state_dict(), active=plain(self.active),
                      residual=plain(self.residual), dropped=plain(self.dropped), guarded=plain(self.guarded),
                      iou0=plain(self.iou0))
        _save(self.ckpt_path, st)

    def try_resume(self) -> bool:
        p = self.ckpt_path
        if p is None or not p.is_file():
            return False
        st = _load(p, self.dev, "texture checkpoint")
        if st.get("im_ids") != [v.im_id for v in self.ds.views]:
            raise DataError(f"{p}: checkpoint was trained on other images; {_RESUME_HINT}")
        try:
            self._restore(st, p)
        except DataError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError) as e:  # another configuration, an older format
            raise DataError(f"{p}: cannot resume from this texture checkpoint ({type(e).__name__}: {e}); "
                            f"{_RESUME_HINT}") from None
        log.info("texture learning resumed at iteration %d from %s", self.iteration, p)
        return True

    def _restore(self, st: dict, p: Path) -> None:
        self.field.load_state_dict(st["field"])
        self.opt.load_state_dict(st["opt"])
        self.sched.load_state_dict(st["sched"])
        if self.D is not None and st.get("D") is not None:
            self.D.load_state_dict(st["D"])
            self.d_opt.load_state_dict(st["d_opt"])
        self.rng.bit_generator.state = st["rng"]
        self.gen.set_state(st["gen"])
        if self.refiner is not None:
            if st.get("refiner") is None:
                raise DataError(f"{p}: checkpoint was trained without pose refinement; use another output "
                                f"folder, --no-refine-poses or --no-resume")
            self.refiner.load_state_dict(st["refiner"])
            self.pose_opt.load_state_dict(st["pose_opt"])
            self.pose_sched.load_state_dict(st["pose_sched"])
            # lists in checkpoints of today, numpy arrays in older ones
            self.active, self.residual = np.array(st["active"], bool), np.array(st["residual"], np.float64)
            self.dropped = {int(k): v for k, v in st["dropped"].items()}
            self.guarded = {int(k): v for k, v in st.get("guarded", {}).items()}
            self.iou0 = {int(k): float(v) for k, v in st.get("iou0", {}).items()}
            self._rederive_masks()
        self.history, self.iteration = st["history"], st["iteration"]

    # ------------------------------------------------------------ training
    def scale_min(self, it: int) -> float:
        c = self.cfg
        n = c.scale_anneal_iters if c.scale_anneal_iters is not None else max(c.iters // 2, 1)
        a = min(it / max(n, 1), 1.0)
        return c.scale_min_start + a * (c.scale_min_end - c.scale_min_start)

    def step(self) -> dict[str, float]:
        c, f, rf = self.cfg, self.field, self.refiner
        B, P = c.batch_images, c.patch
        act = np.flatnonzero(self.active)
        idx = self.rng.choice(act, B, replace=len(act) < B)
        T_cur = None
        if rf is not None:
            T_cur = rf.current()[idx]  # cast at the current refined poses
            f.set_coarse_to_fine(self.c2f_progress(self.iteration), c.refine.c2f_levels, c.refine.c2f_freqs)
        b: PatchBatch = self.ds.sample_patches(idx, P, self.scale_min(self.iteration), self.rng,
                                               poses=T_cur).to(self.dev)
        rep = P * P
        light = f.lighting(b.view).repeat_interleave(rep, 0)
        trans = f.transient_codes(b.view).repeat_interleave(rep, 0)
        gt = b.rgb.permute(0, 2, 3, 1).reshape(-1, 3)
        m = b.mask.reshape(-1) > 0.5
        rays = b.rays
        ray_view = b.view.repeat_interleave(rep, 0)
        refining = rf is not None and self.iteration >= self.warmup_iters
        if c.pixel_rays > 0:  # full-resolution pixels: the patches see the texture downsampled
            pr, prgb, pview = self.ds.sample_pixels(idx, c.pixel_rays, self.rng, poses=T_cur)
            if pr is not None:
                pr = pr.to(self.dev)
                if refining:
                    pr = self._follow_corrections(pr, pview.to(self.dev), idx, T_cur)
                rays = RayBatch.cat([rays, pr])
                light = torch.cat([light, f.lighting(pview.to(self.dev))])
                trans = torch.cat([trans, f.transient_codes(pview.to(self.dev))])
                gt = torch.cat([gt, prgb.to(self.dev)])
                m = torch.cat([m, torch.ones(len(pr), dtype=torch.bool, device=self.dev)])
                ray_view = torch.cat([ray_view, pview.to(self.dev)])
        out = render_rays(f, rays, "texture", c.sampler, light, trans, generator=self.gen, bf16=c.bf16)
        L = rec_loss(out.full.rgb, out.full.beta, out.sigma_t, gt, m, c.lambda_transient)
        if refining and c.refine.w_silhouette > 0 and not self.ds.masks_from_poses:
            sil = self._silhouette_term(idx, T_cur)
            if sil is not None:
                L["silhouette"] = sil
                L["total"] = L["total"] + c.refine.w_silhouette * sil
        if rf is not None:  # running per-view colour residual (outlier views)
            with torch.no_grad():
                se = ((out.full.rgb - gt) ** 2).mean(-1)[m].double().cpu().numpy()
                v = ray_view[m].cpu().numpy()
                n = np.bincount(v, minlength=len(self.ds))
                s = np.bincount(v, weights=se, minlength=len(self.ds))
                seen = n > 0
                cur = s[seen] / n[seen]
                old = self.residual[seen]
                self.residual[seen] = np.where(np.isnan(old), cur, 0.9 * old + 0.1 * cur)
        total = L["total"]
        logs = {k: float(v.detach()) for k, v in L.items()}
        P_img = out.static.rgb[:B * rep].reshape(B, P, P, 3).permute(0, 3, 1, 2)
        cond = torch.cat([b.nocs, b.normal], 1)
        if self.D is not None:
            # paper's eq.: D sees the real patch masked by M and the rendered patch on black
            real = torch.cat([b.mask * b.rgb, cond], 1)
            fake = torch.cat([P_img, cond], 1)
            ld, r1 = d_loss(self.D, real, fake, c.r1_gamma)  # fp32: R1 needs double backward
            self.d_opt.zero_grad(set_to_none=True)
            ld.backward()
            self.d_opt.step()
            self.D.requires_grad_(False)
            lg = g_adv_loss(self.D, fake)
            self.D.requires_grad_(True)
            total = total + c.lambda_adv * lg
            logs.update({"adv_g": float(lg.detach()), "adv_d": float(ld.detach()), "r1": float(r1)})
        if self.vgg is not None:
            with autocast_ctx(self.dev, c.bf16):
                lr_ = reg_loss(self.vgg, P_img, b.rgb, b.rgb_syn, b.mask, b.mask_syn, c.lambda_fg)
            total = total + c.lambda_reg * lr_
            logs["reg"] = float(lr_.detach())
        self.opt.zero_grad(set_to_none=True)
        if rf is not None:
            self.pose_opt.zero_grad(set_to_none=True)
        total.backward()
        self.opt.step()
        self.sched.step()
        if refining:
            self.pose_opt.step()
            self.pose_sched.step()
            if self.guarded:  # those views keep their initial poses
                with torch.no_grad():
                    g = torch.as_tensor(sorted(self.guarded), device=self.dev)
                    self.refiner.rot[g] = 0.0
                    self.refiner.trans[g] = 0.0
            if c.refine.fix_gauge:
                self.refiner.fix_gauge(torch.as_tensor(self.active, device=self.dev))
            if (self.iteration + 1) % c.refine.check_every == 0:
                self._check_views()
        logs["total"] = float(total.detach())
        return logs

    def train(self, resume: bool = True, callback=None, callback_every: int = 0) -> dict[str, list[float]]:
        """Run to ``cfg.iters``; ``callback(trainer)`` every ``callback_every`` iterations."""
        from tqdm import tqdm

        if resume:
            self.try_resume()
        if self.out is not None:
            write_run_info(self.out, "learn_texture", self.cfg, self.cfg.seed,
                           extra={"im_ids": [v.im_id for v in self.ds.views]})
        bar = tqdm(range(self.iteration, self.cfg.iters), desc="learn texture", disable=not self.cfg.progress)
        t0 = time.perf_counter()
        for it in bar:
            logs = self.step()
            self.iteration = it + 1
            self.history["iter"].append(it)
            self.history["time"].append(time.perf_counter() - t0)
            for k, v in logs.items():
                self.history.setdefault(k, []).append(v)
            if it % 10 == 0:
                bar.set_postfix({k: f"{logs[k]:.3g}" for k in ("mse", "rec", "adv_g", "reg") if k in logs})
            if self.cfg.ckpt_every and self.iteration % self.cfg.ckpt_every == 0:
                self.save()
            if callback is not None and callback_every and self.iteration % callback_every == 0:
                callback(self)
        if self.refiner is not None:
            self.field.set_coarse_to_fine(None)
            self._guard_views()  # the last word on the final poses
        self.save()
        if self.out is not None:
            write_loss_curves(self.out / "texture_losses.png", self.history, "texture learning (E_tex)")
        return self.history


def load_pretrained(path: str | Path, device: str = "cpu") -> TextureField:
    """The field of a pretraining (or texture) checkpoint; a bad file raises :class:`DataError` naming it."""
    st = _load(Path(path), device, "pretrained checkpoint")
    try:
        return build_field(st, device)
    except ValueError as e:
        raise DataError(f"{path}: {e}") from None
