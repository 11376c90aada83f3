"""Typed configs of the pose estimator: network, augmentation, training.

Each config is paired with what it builds: PoseModelConfig -> :class:`texpose.pose.model.PoseNet`,
AugmentConfig -> :class:`texpose.pose.augment.Augmenter`, PoseTrainConfig -> :class:`texpose.pose.train.PoseTrainer`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .scenes import SceneRenderConfig


BACKBONES = ("resnet", "efficientnet-lite0")


@dataclass
class PoseModelConfig:
    """GDR-Net-style encoder-decoder: crop (B, 3, S, S) -> mask logits and NOCS xyz at S / 2."""

    input_size: int = 64              # crop side S (64 or 128 on a CPU; 256 as GDR-Net on a GPU)
    backbone: str = "resnet"          # resnet (from scratch) | efficientnet-lite0 (ImageNet-pretrained)
    pretrained: bool = True           # efficientnet-lite0: start from the ImageNet weights
    backbone_weights: str | None = None  # efficientnet-lite0: a state dict file; None: the package's
    width: int = 32                   # resnet: channels of the first stage (ResNet-18 uses 64: half width)
    blocks: tuple[int, ...] = (2, 2, 2, 2)  # resnet: residual blocks per encoder stage (ResNet-18 layout)
    decoder_width: int = 64
    decoder_fine_width: int | None = None  # channels of the finest (S/2) decoder level; None: decoder_width
                                           # (at 128 px its two 3x3 convolutions cost more than the encoder)
    num_objects: int = 1              # one output head (mask + xyz) per object
    amodal_mask: bool = False         # also the amodal (occluded parts included) mask: the whole silhouette, which
                                      # predict's silhouette fit of the translation needs
    patch_pnp: bool = False           # optional learned Patch-PnP head (allocentric 6D R + SITE)
    patch_pnp_detach: bool = True     # head input detached from the maps: trained end to end, its gradients
                                      # wreck the xyz maps in a short budget (12 CPU-min: ADD 22 % vs 56 %)
    pad_scale: float = 1.5            # crop side = pad_scale * max(box w, h)
    channels_last: bool = True        # NHWC activations: oneDNN convolutions run ~25 % faster on a CPU

    @property
    def output_size(self) -> int:
        return self.input_size // 2

    @property
    def channels_per_object(self) -> int:
        """Head outputs of one object: visible-mask logit, xyz (3) and, with amodal_mask, its logit."""
        return 5 if self.amodal_mask else 4

    def __post_init__(self):
        if self.input_size % 32 != 0:
            raise ValueError(f"input_size must be a multiple of 32, got {self.input_size}")
        self.blocks = tuple(int(b) for b in self.blocks)
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {BACKBONES}, got {self.backbone!r}")


@dataclass
class AugmentConfig:
    """Sim-to-real image augmentation (all sampled from one torch.Generator).

    The defaults are the mild jitter of the first recipes; :func:`strong_augment` gives the
    strength of GDR-Net's public LM-O configs (colour multiply 0.6-1.4, contrast 0.5-2.2,
    blur, additive colour shifts, coarse dropout) with photo backgrounds."""

    p_background: float = 1.0         # replace the background where a foreground mask is known
    background_dir: str | None = None  # folder of photos (e.g. a loop's own unlabelled training photos)
    backgrounds: str = "procedural"   # without background_dir: procedural (colour fields + noise) | hdri
                                      # (random crops of the real HDR photos bundled with Blender) | mixed |
                                      # clutter (the dataset's other CAD models ray cast in front of those:
                                      # texpose.pose.clutter; made when training starts, cached in OUT)
    p_procedural: float = 0.25        # "mixed" / "clutter" / background_dir: share of procedural backgrounds
    clutter_images: int = 400         # "clutter": images of clutter_size px, clutter_objects models each
    clutter_size: int = 256
    clutter_objects: tuple[int, int] = (3, 8)
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.03
    p_multiply: float = 0.0           # colour multiply U(multiply) (per channel in half of the draws)
    multiply: tuple[float, float] = (0.6, 1.4)
    p_add: float = 0.0                # additive shift U(-add, add) (per channel in a third of the draws)
    add: float = 25.0 / 255.0
    p_contrast: float = 0.0           # linear contrast U(contrast_range) about the mean
    contrast_range: tuple[float, float] = (0.5, 2.2)
    p_dropout: float = 0.0            # coarse dropout: cells of dropout_cell x the crop side set to 0
    dropout_fraction: float = 0.2     # share of cells dropped
    dropout_cell: float = 1.0 / 13.0  # imgaug's size_percent 0.05 at GDR-Net's 256 px: a 13 x 13 grid of cells
    p_blur: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    noise_std: float = 0.03           # max std of additive Gaussian noise, image in [0, 1]
    p_distractor: float = 0.0         # paste another crop's object behind the target (where fg is known):
                                      # teaches the masks that not every object-like blob is the target
    distractor_scale: tuple[float, float] = (0.5, 0.9)
    enabled: bool = True

    def __post_init__(self):
        if self.backgrounds not in ("procedural", "hdri", "mixed", "clutter"):
            raise ValueError(f"augment.backgrounds must be procedural, hdri, mixed or clutter, got {self.backgrounds!r}")
        if self.clutter_images < 1 or self.clutter_size < 16:
            raise ValueError(f"augment.clutter_images must be >= 1 and clutter_size >= 16, got "
                             f"{self.clutter_images} and {self.clutter_size}")
        lo, hi = self.clutter_objects
        if not 0 <= lo <= hi:
            raise ValueError(f"augment.clutter_objects must be (min, max) with 0 <= min <= max, got {self.clutter_objects}")


def strong_augment(**overrides) -> AugmentConfig:
    """GDR-Net-strength augmentation (its public LM-O configs, as DeepIM / CDPN): each op with
    probability 0.5, photo backgrounds (the bundled HDRIs, a quarter procedural)."""
    base = dict(backgrounds="mixed", brightness=0.0, contrast=0.0, saturation=0.2, hue=0.02, p_multiply=0.5,
                p_add=0.5, p_contrast=0.5, p_dropout=0.5, p_blur=0.5, blur_sigma=(0.2, 1.2), noise_std=0.04)
    return AugmentConfig(**{**base, **overrides})


@dataclass
class PoseTrainConfig:
    """Optimisation: AdamW, flat then cosine ending exactly at the budget (time or iterations)."""

    obj_ids: list[int] = field(default_factory=lambda: [1])
    model: PoseModelConfig = field(default_factory=PoseModelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    lr: float = 1e-3
    encoder_lr: float | None = None   # the encoder's own learning rate (None: lr); an ImageNet encoder is
                                      # fine-tuned ~10x slower than a new head, or it forgets its features
    freeze_encoder: bool = False      # train only decoder and heads (the encoder's batch norm kept too)
    weight_decay: float = 1e-4
    batch_size: int = 32
    iterations: int = 20000           # iteration budget (used when minutes is None): results do not
                                      # depend on the machine's speed
    minutes: float | None = None      # wall-clock budget instead; the anneal ends exactly there
    flat_fraction: float = 0.5        # share of the budget at constant lr before the cosine
    w_mask: float = 1.0
    w_xyz: float = 1.0
    w_head: float = 1.0
    zoom_shift: float = 0.25          # dynamic zoom-in: box centre shift, x box size
    zoom_scale: float = 0.25          # and scale change, +-fraction
    fine_tune: bool = False           # lr 1e-4 and frozen batch-norm statistics (set via fine_tune_config)
    init_checkpoint: str | None = None
    device: str = "cpu"
    # bf16 autocast of the forward pass (the losses in fp32); None: where bf16 runs natively (a CPU with
    # AVX512-BF16 or AMX, a CUDA GPU: texpose.runinfo.bf16_fast); off by default until measured at equal iterations
    bf16: bool | None = False
    seed: int = 0
    threads: int | None = None        # None: every core (texpose.runinfo.set_threads)
    log_every: int = 20
    checkpoint_every_s: float = 120.0
    num_synth: int = 2000             # ray-cast crops per object (CAD colours, random backgrounds)
    supersample: int = 2              # rays per pixel side of the ray-cast crops (area-averaged; 1: point samples)
    p_specular: float = 0.0           # ray-cast crops with highlights, and the object's colour jitter
    object_jitter: float = 0.0        # (texpose.pose.synth.SynthConfig)
    refresh_workers: int = 0          # processes that ray cast new crops during training into the bank (each
                                      # replaces the oldest), so that crops repeat less; 0: a fixed bank
    views: str = "sphere"             # rotations of the ray-cast crops: uniform, or "upper" (camera above the
                                      # model's xy plane: LineMOD / BOP PBR convention, model +z up)
    depth_mm: tuple[float, float] = (550.0, 1250.0)  # object distances of the ray-cast crops (LM-O range)
    workers: int = 0                  # processes that ray cast the crops (0: every core; the crops are the same)
    crops_per_instance: int = 2       # crops of each GT instance of a BOP training dataset (and of the scenes)
    # ray-cast crops of another look of the same objects: a coloured mesh per object of obj_ids (in their order)
    # with the dataset model's geometry, e.g. a texture baked by `texpose bake` (its BOP PLY), num_textured crops
    # of each, drawn as the CAD crops are (views, light, highlights, colour jitter, clutter, augmentation); the
    # self-supervision loop fine-tunes on these (finetune.textured_crops), so that (b) differs from (a) in the
    # texture alone
    textured_models: list[str] = field(default_factory=list)
    num_textured: int = 3000
    # the share of a textured model's colour shown unlit in its crops, U(lo, hi) (SynthConfig.emission): a texture
    # learned from photos holds their light already
    textured_emission: tuple[float, float] = (0.0, 0.0)
    scenes: SceneRenderConfig = field(default_factory=SceneRenderConfig)  # Blender scene renders (frames 0: none)

    def __post_init__(self):
        import math

        # a budget of 0 divides by zero, NaN never ends and a negative one never starts
        if self.minutes is not None and not (math.isfinite(self.minutes) and self.minutes > 0):
            raise ValueError(f"minutes must be a finite number > 0 (or None: iterations), got {self.minutes}")
        if self.minutes is None and self.iterations <= 0:
            raise ValueError(f"iterations must be > 0, got {self.iterations}")
        for name in ("lr", "encoder_lr"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if not (0 <= self.p_specular <= 1 and 0 <= self.object_jitter < 1):
            raise ValueError(f"p_specular must be in [0, 1] and object_jitter in [0, 1), got {self.p_specular}, "
                             f"{self.object_jitter}")
        if self.textured_models and len(self.textured_models) != len(self.obj_ids):
            raise ValueError(f"textured_models: one per object of obj_ids {list(self.obj_ids)}, got "
                             f"{len(self.textured_models)}")
        if self.num_textured < 0:
            raise ValueError(f"num_textured must be >= 0, got {self.num_textured}")
        lo, hi = self.textured_emission
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"textured_emission: need 0 <= lo <= hi <= 1, got {list(self.textured_emission)}")
        if self.supersample < 1 or self.refresh_workers < 0:
            raise ValueError(f"supersample must be >= 1 and refresh_workers >= 0, got {self.supersample}, "
                             f"{self.refresh_workers}")


PRESETS = ("cpu", "gpu")


def pose_recipe(preset: str = "cpu") -> PoseTrainConfig:
    """The recommended training of `texpose train-pose` (its defaults) and the loop's pretraining.

    cpu: 64 px crops, 32 x 32 maps, the from-scratch half-width ResNet-18 (on 2 cores it beat the
    ImageNet-pretrained EfficientNet-Lite0 at equal time, docs/experiments.md), the Patch-PnP head
    (its translation, used by the hybrid pose, halves the depth error), the amodal mask (predict fits the
    translation to it: on held-out crops of the duck 2.5 -> 0.9 % median depth error), 3000 ray-cast crops per
    object from the upper hemisphere (LineMOD / BOP PBR views, model +z up; lit from the camera's side,
    2 x 2 rays per pixel; glossy highlights in half of them and the object's colours jittered), the mild
    augmentation over clutter backgrounds (the dataset's other models ray cast in front of photo windows:
    texpose.pose.clutter). On the duck (6000 iterations) the clutter and the glossy look took LM-O from 8.7
    to 24.6 % ADD(-S) (rotation 23.8 -> 15.1 deg, depth 3.97 -> 1.53 %) and held-out Blender renders from
    12.5 to 27.5 %; GDR-Net-strength augmentation (:func:`strong_augment`, ``--augment strong``) over the
    clutter reached 12.7 % there (docs/experiments.md, 2026-12-21),
    8000 iterations of 32 (31-61 min on 2 cores, which ran at 70-160 crops/s on this project's machines). gpu: the paper's sizes: 256 px crops, 128 x 128
    maps, the pretrained encoder at GDR-Net's learning rate 1e-4 (the heads at 1e-3), GDR-Net-strength
    augmentation over photo backgrounds, the amodal mask, 4000 crops per object (0.5 GB each at 256 px,
    in memory), batch 64, 30000 iterations (not yet run: no GPU has been lent).
    """
    if preset == "cpu":
        return PoseTrainConfig(model=PoseModelConfig(patch_pnp=True, amodal_mask=True), num_synth=3000, views="upper",
                               iterations=8000, augment=AugmentConfig(backgrounds="clutter"), p_specular=0.5,
                               object_jitter=0.3)
    if preset == "gpu":
        return PoseTrainConfig(model=PoseModelConfig(input_size=256, backbone="efficientnet-lite0", patch_pnp=True,
                                                     amodal_mask=True),
                               augment=strong_augment(), encoder_lr=1e-4, num_synth=4000, views="upper",
                               iterations=30000, batch_size=64, device="cuda")
    raise ValueError(f"pose preset must be one of {PRESETS}, got {preset!r}")


def fine_tune_config(cfg: PoseTrainConfig, init_checkpoint: str) -> PoseTrainConfig:
    """Fine-tuning on synthesised views: lr 1e-4 (GDR-Net's own learning rate) and batch-norm statistics
    frozen, so that a small, shifted data set does not move the statistics the encoder was trained with."""
    from dataclasses import replace

    return replace(cfg, lr=1e-4, fine_tune=True, init_checkpoint=str(init_checkpoint))
