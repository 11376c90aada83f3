"""Typed configs of the texture learner (no torch import): the field's network, the ray
sampler, geometric pretraining (E_pre) and texture learning (E_tex).

Each is paired with what it builds: FieldConfig -> :class:`texpose.texture.field.TextureField`,
SamplerConfig -> :func:`texpose.texture.sampler.shell_samples`, PretrainConfig ->
:func:`texpose.texture.trainer.pretrain_geometry`, TextureConfig ->
:class:`texpose.texture.trainer.TextureTrainer`; LearnConfig holds both stages and the crops
(what ``texpose learn-texture``, ``texpose bake`` and the loop's texture stage run).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass
class FieldConfig:
    """Network sizes. Paper: geo 8x256 skip 4, heads 3x256, PE 10/4, codes 48/16."""

    geo_depth: int = 8
    geo_width: int = 128
    geo_skip: int = 4
    head_depth: int = 3
    head_width: int = 128
    xyz_freqs: int = 10
    dir_freqs: int = 4
    lighting_dim: int = 48
    transient_dim: int = 16
    beta_min: float = 0.05
    # what the static head sees of x besides the geometry feature: 'pe' (the paper's
    # NeRF positional encoding), 'hashgrid' (fast to train on CPU, see
    # texpose.texture.encoding) or both
    texture_encoding: str = "hashgrid"
    grid_levels: int = 8
    # PE frequencies of x the static head sees (None: all xyz_freqs, as the paper); with
    # the hash grid holding the detail, a few low ones extrapolate smoothly without
    # the high-frequency ringing short training leaves
    static_pe_freqs: int | None = None
    # the static head sees PE(d) as in the paper; off, the learned texture is view
    # independent: with noisy poses the view input mostly fits per-image misalignment
    static_view_dirs: bool = True
    # where a CAD-hit ray takes its static colour: 'volume' (NeRF: the head at every
    # sample, composited) or 'surface' (the head at the ray's CAD hit point, composited
    # with the same frozen weights). 'surface' makes the colour a function on the
    # surface, so a texture atlas holds exactly what the renders show
    static_colour: str = "volume"
    grid_features: int = 2
    grid_log2_table: int = 17
    grid_base_res: int = 16
    grid_max_res: int = 512
    # densities are softplus(raw) * density_scale (per field unit): the shell is only
    # ~0.16 units thick, so a surface needs sigma ~30; the scale gets there in few steps
    density_scale: float = 30.0
    n_images: int = 0  # number of per-image codes (set by the texture trainer)


@dataclass
class SamplerConfig:
    """Shell sampler settings (``shell_eps`` in field units)."""

    n_shell: int = 8
    shell_eps: float = 0.16
    n_front: int = 0
    box_scale: float = 1.25


@dataclass
class PretrainConfig:
    """E_pre training on synthetic CAD views (official: 50k iterations, Adam 5e-4)."""

    iters: int = 1000
    rays: int = 1024
    lr: float = 1e-3  # official 5e-4 over 50k iterations; the CPU schedule is short
    lr_end: float = 2e-4
    n_views: int = 64
    view_size: int = 64
    lambda_mask: float = 1.0  # official 0.1; stronger for the short CPU schedule
    lambda_depth: float = 1.0  # official 0.1
    lambda_free: float = 1.0  # not in the paper: empty space in front of the CAD surface
    # a tight shell (0.08) while pretraining gives the sharpest surface; texture learning
    # and renders use the wider default (0.16), which holds all of the frozen density
    # (LM-O duck: median opacity of CAD-hit rays 0.90 -> 0.99)
    sampler: SamplerConfig = field(default_factory=lambda: SamplerConfig(n_shell=8, n_front=8, shell_eps=0.08))
    field: FieldConfig = field(default_factory=FieldConfig)
    bf16: bool | None = None  # bf16 autocast; None: where it runs natively (rays.bf16_fast)
    device: str = "cpu"
    seed: int = 0
    progress: bool = True


@dataclass
class RefineConfig:
    """Per-view pose refinement while the texture is learned (:mod:`texpose.texture.poses`)."""

    # off by default on real data (LM-O, 63-67 photos per object, held-out PSNR; docs/experiments.md): with
    # masks made from the poses nothing anchors a view to its photo (duck -1.2 dB, rotations 3.0 -> 8.8 deg);
    # with accurate masks of the photo (GT visible masks) +0.42 / +0.36 / +0.88 dB on can / duck / holepuncher
    # at 5 deg / 5 mm / 2 % noise; with the estimator's predicted masks +0.03 dB while the duck's rotations
    # went from 3.7 to 6.6 deg, and +0.02 dB from its own poses (23 deg off): the loop does not refine
    enabled: bool = False
    lr_rot: float = 5e-3          # Adam, rad
    lr_trans: float = 2e-3        # Adam, in units of the view's depth (1e-3 at 800 mm: 0.8 mm)
    lr_end_frac: float = 0.3      # both decay exponentially to this fraction
    warmup_frac: float = 0.1      # the first steps learn the texture only (a blurry average to align to)
    # BARF's coarse-to-fine window: from c2f_start to c2f_end (fractions of iters) the static head's
    # hash-grid levels and PE frequencies open from c2f_levels / c2f_freqs to all of them. A synthetic
    # object, 20 views at 5 deg / 11 mm (2026-12-20): 0 -> 0.3 from 4 levels 1.6 deg / 2.5 mm, 29.8 dB;
    # 0.1 -> 0.5 from 2 levels diverged (the early texture too coarse to pin the depth); none 24.0 dB
    c2f_start: float = 0.0
    c2f_end: float = 0.3
    c2f_levels: float = 4.0
    c2f_freqs: float = 3.0
    max_rot_deg: float = 15.0     # a view refined further than this is dropped (named in the report)
    max_trans_frac: float = 0.3   # ... or moved further than this x the object's diameter
    outlier_factor: float = 10.0  # ... or whose mean colour residual (MSE) is above this x the median view's
    outlier_min_mse: float = 0.005  # ... and above this (a sharp texture makes the median tiny)
    check_every: int = 25         # steps between those checks (after the warm-up) and mask updates
    # no common model-frame drift of all views (PoseRefiner.fix_gauge); off: on the synthetic object
    # above it ended at 3.0 deg / 4.3 mm against 1.6 / 2.5 without (the noise's own mean is not zero)
    fix_gauge: bool = False
    # where the views' masks came from the photo (or an estimator), not from the poses: a term that pulls
    # the model's silhouette over the mask pixels it misses (texpose.texture.poses.silhouette_loss; pixels
    # outside the visible mask, which may be occluded, never pull), and the guard: a view whose refined
    # silhouette fits its mask worse (IoU) than the initial one by more than guard_tol keeps its initial pose
    w_silhouette: float = 1.0    # benchmarks/refine_silhouette.py: 0.1 / 1 / 10 in docs/experiments.md
    silhouette_points: int = 256  # missed mask pixels per view and step
    guard: bool = True
    guard_tol: float = 0.0

    def __post_init__(self):
        if self.w_silhouette < 0 or self.silhouette_points < 1 or self.guard_tol < 0:
            raise ValueError(f"refine.w_silhouette and refine.guard_tol must be >= 0 and silhouette_points >= 1, "
                             f"got {self.w_silhouette}, {self.guard_tol} and {self.silhouette_points}")


@dataclass
class TextureConfig:
    """E_tex training on real patches (official: 8 x 16x16 patches, Adam 1e-3 -> 1e-4)."""

    iters: int = 1000
    batch_images: int = 8
    patch: int = 16
    lr: float = 1e-3  # official; 5e-3 learned faster on toy data but made the static head collapse on LM-O
    lr_end: float = 1e-4
    lr_grid: float = 1e-2  # hash-grid table (Instant-NGP uses 1e-2); decays like lr
    texture_encoding: str = "pe+hashgrid"  # 'pe' (the paper's), 'hashgrid' or both
    grid_levels: int = 8
    static_pe_freqs: int | None = None  # None: all of the geometry's PE frequencies
    # the paper's static head sees the view direction and is volume-rendered; the defaults
    # make the learned colour a function on the CAD surface, which is what a texture atlas
    # can hold (LM-O: same held-out PSNR, bake vs field render 24-32 -> 30-51 dB, see README)
    static_view_dirs: bool = False      # True: the static head sees PE(d)
    static_colour: str = "surface"      # 'volume': NeRF compositing of the head at every sample
    grid_max_res: int | None = None  # None: from the training-pixel footprint (grid_resolution_for)
    grid_cell_px: float = 1.0  # finest grid cell, in median training-pixel footprints
    pixel_rays: int = 256  # per image and step: full-resolution E_rec rays besides the patches
    scale_min_start: float = 0.8
    scale_min_end: float = 0.25
    scale_anneal_iters: int | None = None  # None: half of iters (official ~7k of 138k)
    use_adv: bool = True
    use_reg: bool = True
    lambda_adv: float = 0.1
    lambda_reg: float = 0.01
    lambda_fg: float = 5.0
    lambda_transient: float = 0.01
    r1_gamma: float = 10.0
    d_lr: float = 1e-4
    vgg19_weights: str | None = None
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    bf16: bool | None = None  # bf16 autocast; None: where it runs natively (rays.bf16_fast)
    device: str = "cpu"
    seed: int = 0
    ckpt_every: int = 250
    progress: bool = True


@dataclass
class LearnConfig:
    """Both stages of texture learning and the training crops they see."""

    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    train: TextureConfig = field(default_factory=TextureConfig)
    crop_size: int = 128              # side of the zoomed training crops (the official crop)

    def with_run(self, device: str, seed: int, progress: bool | None = None) -> "LearnConfig":
        """A copy whose two stages run on the run's device and seed (and show its progress bars)."""
        run = {"device": device, "seed": seed, **({} if progress is None else {"progress": progress})}
        return replace(self, pretrain=replace(self.pretrain, **run), train=replace(self.train, **run))
