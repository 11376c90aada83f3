"""Training of PoseNet on crop banks: losses, schedule, checkpoints, resume.

Losses (GDR-Net): BCE on the visible mask (and on the amodal one, with
``model.amodal_mask``), L1 on NOCS xyz inside the visible GT mask (targets are symmetry-aware, see texpose.pose.crops); with the optional
Patch-PnP head, L1 on SITE and a point-matching loss on the rotation (model box
corners in NOCS units). Schedule: AdamW, lr flat for ``flat_fraction`` of the
budget, then cosine to 0 exactly at the budget, the budget being the iteration
count or, with ``minutes``, wall-clock time (measured on 2 cores: ending the anneal
exactly at the budget roughly doubled ADD at 12 min). With ``encoder_lr`` the encoder
has its own parameter group (its share of the schedule); ``freeze_encoder`` trains
the rest only.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..checkpoint import load_torch_file, plain
from ..data.io import DataError, atomic_path, write_json
from ..geometry.rotations import egocentric_to_allocentric, rot6d_to_matrix
from ..runinfo import autocast_ctx, check_device, resolve_bf16, set_threads, to_jsonable, write_run_info
from .augment import Augmenter
from .bank import CropBank
from .config import AugmentConfig, PoseModelConfig, PoseTrainConfig
from .model import PoseNet, count_parameters, site_targets
from .objects import ObjectModel

CKPT_NAME = "checkpoint.pt"


def lr_factor(progress: float, flat_fraction: float) -> float:
    """Flat, then cosine from 1 to 0 at progress 1."""
    if progress <= flat_fraction:
        return 1.0
    p = min((progress - flat_fraction) / max(1.0 - flat_fraction, 1e-9), 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * p))


def freeze_batchnorm(model: torch.nn.Module) -> None:
    """Keep running statistics fixed (fine-tuning on a small, shifted data set)."""
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


def batch_tensors(bank: CropBank, idx: np.ndarray, device: str) -> dict[str, torch.Tensor]:
    """Crop bank rows -> tensors: img (B, 3, S, S) in [0, 1], fg (B, S, S) coverage in [0, 1] or None,
    mask_visib (B, 1, s, s),
    xyz (B, 3, s, s), K_crop (B, 3, 3), T_m2c (B, 4, 4), obj_index (B,)."""
    t = {"img": torch.from_numpy(bank.rgb[idx]).permute(0, 3, 1, 2).float() / 255.0,
         "fg": None if bank.fg is None else torch.from_numpy(bank.fg[idx]).float() / 255.0,
         "mask_visib": torch.from_numpy(bank.mask_visib[idx]).float().unsqueeze(1),
         "mask": torch.from_numpy(bank.mask[idx]).float().unsqueeze(1),
         "xyz": torch.from_numpy(bank.xyz[idx]).permute(0, 3, 1, 2).float(),
         "K_crop": torch.from_numpy(bank.K_crop[idx]).float(),
         "T_m2c": torch.from_numpy(bank.T_m2c[idx]).float(),
         "obj_index": torch.from_numpy(bank.obj_index[idx]).long()}
    return {k: (v.to(device) if v is not None else None) for k, v in t.items()}


def pose_losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cfg: PoseTrainConfig,
                objects: list[ObjectModel] | None = None) -> dict[str, torch.Tensor]:
    """Loss terms (scalars) and their weighted sum under "total"."""
    m = batch["mask_visib"]
    loss_mask = F.binary_cross_entropy_with_logits(out["mask_logits"], m)
    loss_xyz = ((out["xyz"] - batch["xyz"]).abs() * m).sum() / (3 * m.sum()).clamp_min(1.0)
    terms = {"mask": loss_mask, "xyz": loss_xyz}
    total = cfg.w_mask * loss_mask + cfg.w_xyz * loss_xyz
    if "amodal_logits" in out:
        terms["amodal"] = F.binary_cross_entropy_with_logits(out["amodal_logits"], batch["mask"])
        total = total + cfg.w_mask * terms["amodal"]
    if "site" in out and objects is not None:
        diag = torch.tensor([objects[i].nocs.diag for i in batch["obj_index"].tolist()], dtype=out["site"].dtype,
                            device=out["site"].device)
        S = cfg.model.input_size
        site_gt = site_targets(batch["T_m2c"], batch["K_crop"], S, diag)
        T = batch["T_m2c"].detach().cpu().double().numpy()
        R_allo = torch.from_numpy(egocentric_to_allocentric(T[:, :3, :3], T[:, :3, 3])).to(out["site"])
        corners = torch.tensor([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)],
                               dtype=out["site"].dtype, device=out["site"].device)
        R = rot6d_to_matrix(out["rot6d_allo"])
        loss_rot = (corners @ R.transpose(1, 2) - corners @ R_allo.transpose(1, 2)).abs().mean()
        loss_site = (out["site"] - site_gt).abs().mean()
        terms.update(rot=loss_rot, site=loss_site)
        total = total + cfg.w_head * (loss_rot + loss_site)
    terms["total"] = total
    return terms


class BudgetTrainer:
    """The loop that the trainers share: steps to the budget (``cfg.iterations``, or ``cfg.minutes`` of
    wall-clock time), a progress bar over that budget with the rate and an ETA, a history record every
    ``cfg.log_every`` steps, checkpoints every ``cfg.checkpoint_every_s``, and at the end the
    checkpoint, OUT/history.json and OUT/loss_curve.png. Subclasses set ``stage``, ``unit`` (what the
    rate counts) and ``postfix_keys`` and provide step(), save() and run_info_extra()."""

    stage, unit, postfix_keys = "train", "crops", ("total",)
    # called as after_step(trainer) after every step, outside the timed part (a benchmark's learning curve)
    after_step = None

    def progress_fraction(self) -> float:
        cfg = self.cfg
        if cfg.minutes is not None:
            return self.elapsed / (60.0 * cfg.minutes)
        return self.iteration / max(cfg.iterations, 1)

    def train(self) -> Path:
        """Run to the budget (resuming where a checkpoint left off); returns the checkpoint path."""
        cfg = self.cfg
        if cfg.threads is not None or cfg.device == "cpu":
            set_threads(cfg.threads)
        self.out.mkdir(parents=True, exist_ok=True)
        write_run_info(self.out, self.stage.replace("-", "_"), cfg, cfg.seed, extra=self.run_info_extra())
        # the bar counts the budget: iterations, or seconds of a wall-clock budget (so both show an ETA)
        timed = cfg.minutes is not None
        bar = tqdm(total=round(60 * cfg.minutes) if timed else cfg.iterations,
                   initial=round(self.elapsed) if timed else self.iteration, desc=self.stage,
                   disable=not self.progress, unit="s" if timed else "it",
                   bar_format=("{l_bar}{bar}| {n:.0f}/{total_fmt} s [{elapsed}<{remaining}{postfix}]"
                               if timed else None))
        last_ck = time.monotonic()
        win_t, win_n = time.monotonic(), 0
        while self.progress_fraction() < 1.0:
            t0 = time.monotonic()
            terms = self.step()
            dt = time.monotonic() - t0
            self.elapsed += dt
            self.iteration += 1
            win_n += cfg.batch_size
            bar.update(dt if timed else 1)
            if self.iteration % cfg.log_every == 0 or self.progress_fraction() >= 1.0:
                rate = win_n / max(time.monotonic() - win_t, 1e-9)
                win_t, win_n = time.monotonic(), 0
                rec = {"iteration": self.iteration, "elapsed_s": round(self.elapsed, 2),
                       f"{self.unit}_per_s": rate, "lr": self.opt.param_groups[0]["lr"], **terms}
                self.history.append(rec)
                bar.set_postfix({"loss" if k == "total" else k: f"{terms[k]:.4f}" for k in self.postfix_keys}
                                | {f"{self.unit}_s": f"{rate:.0f}"})
            if self.after_step is not None:
                self.after_step(self)  # an instance attribute: a plain function of the trainer
            if time.monotonic() - last_ck > cfg.checkpoint_every_s:
                self.save()
                last_ck = time.monotonic()
        bar.close()
        path = self.save()
        write_json(self.out / "history.json", self.history)
        plot_history(self.history, self.out / "loss_curve.png")
        return path


class PoseTrainer(BudgetTrainer):
    """Trains a PoseNet for ``cfg.obj_ids`` on a CropBank; writes OUT/checkpoint.pt (config, weights,
    optimiser, obj ids, object models, history), OUT/loss_curve.png, OUT/history.json, run info."""

    stage, unit, postfix_keys = "train-pose", "crops", ("total", "xyz", "mask")

    def __init__(self, cfg: PoseTrainConfig, objects: list[ObjectModel], bank: CropBank, out_dir: str | Path,
                 resume: bool = True, progress: bool = True, stream=None, clutter: torch.Tensor | None = None):
        """``stream``: a :class:`texpose.pose.synth.CropStream` that refreshes the bank's ray-cast rows
        during training (closed when training ends); ``clutter``: the background pool of
        ``augment.backgrounds="clutter"`` (texpose.pose.clutter)."""
        if [o.obj_id for o in objects] != list(cfg.obj_ids):
            raise ValueError(f"objects {[o.obj_id for o in objects]} do not match cfg.obj_ids {cfg.obj_ids}")
        if len(bank) == 0:
            raise DataError("the training crop bank is empty")
        if bank.rgb.shape[1] != cfg.model.input_size:
            raise ValueError(f"crops are {bank.rgb.shape[1]} px, the model expects {cfg.model.input_size}")
        check_device(cfg.device)
        from dataclasses import replace

        # the model's head count follows the objects; the caller's config stays as it was
        cfg = replace(cfg, model=replace(cfg.model, num_objects=len(cfg.obj_ids)))
        self.cfg, self.objects, self.bank, self.stream = cfg, objects, bank, stream
        self.refreshed = 0
        self.out = Path(out_dir)
        self.progress = progress
        ck = self.out / CKPT_NAME
        from_checkpoint = (resume and ck.is_file()) or bool(cfg.init_checkpoint)
        with torch.random.fork_rng(devices=[]):  # seeded weight init without touching the global RNG
            torch.manual_seed(cfg.seed)
            self.model = PoseNet(cfg.model, pretrained=not from_checkpoint).to(cfg.device)
        # fused: one kernel for all parameters instead of a loop of small ops (5 % of a CPU step)
        self.opt = torch.optim.AdamW(self.param_groups(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        self.augment = Augmenter(cfg.augment, clutter)
        self.bf16 = resolve_bf16(cfg.bf16, cfg.device)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.iteration, self.elapsed = 0, 0.0
        self.history: list[dict] = []
        if resume and ck.is_file():
            self._load_state(load_checkpoint(ck, cfg.device), full=True)
        elif cfg.init_checkpoint:
            self._load_state(load_checkpoint(cfg.init_checkpoint, cfg.device), full=False)

    def param_groups(self) -> list[dict]:
        """The encoder's parameters at ``encoder_lr`` (none with ``freeze_encoder``), the rest at ``lr``;
        each group's ``lr_scale`` is its share of the scheduled learning rate."""
        cfg = self.cfg
        enc = list(self.model.encoder.parameters())
        ids = {id(q) for q in enc}
        rest = [q for q in self.model.parameters() if id(q) not in ids]
        if cfg.freeze_encoder:
            for q in enc:
                q.requires_grad_(False)
            return [{"params": rest, "lr_scale": 1.0}]
        scale = 1.0 if cfg.encoder_lr is None else cfg.encoder_lr / cfg.lr
        return [{"params": enc, "lr_scale": scale}, {"params": rest, "lr_scale": 1.0}]

    def _load_state(self, ck: dict, full: bool) -> None:
        if ck["obj_ids"] != list(self.cfg.obj_ids):
            raise DataError(f"checkpoint objects {ck['obj_ids']} differ from {self.cfg.obj_ids}")
        try:
            self.model.load_state_dict(ck["model"])
        except RuntimeError as e:
            raise DataError(f"checkpoint network does not match the configured one "
                            f"({ck['model_config']} vs {to_jsonable(self.cfg.model)}): {str(e)[:200]}") from None
        if full:
            try:
                self.opt.load_state_dict(ck["optimizer"])
            except ValueError as e:  # parameter groups of another encoder_lr / freeze_encoder setting
                raise DataError(f"{self.out / CKPT_NAME}: its optimiser state does not fit this run's settings "
                                f"({e}); resume with the settings it was trained with, or --no-resume") from None
            self.iteration, self.elapsed = ck["iteration"], ck["elapsed"]
            self.history = ck.get("history", [])
            if "rng" in ck:
                self.rng.bit_generator.state = ck["rng"]
                self.gen.set_state(ck["torch_gen"])

    def save(self) -> Path:
        # plain data beside the tensors (no numpy object): it loads with weights_only=True
        ck = {"config": plain(to_jsonable(self.cfg)), "model_config": plain(to_jsonable(self.cfg.model)),
              "model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
              "iteration": int(self.iteration), "elapsed": float(self.elapsed),
              "obj_ids": plain(list(self.cfg.obj_ids)),
              "objects": plain([o.to_dict() for o in self.objects]), "history": plain(self.history),
              "rng": plain(self.rng.bit_generator.state), "torch_gen": self.gen.get_state()}
        path = self.out / CKPT_NAME
        with atomic_path(path) as tmp:
            torch.save(ck, tmp)
        return path

    def step(self) -> dict[str, float]:
        cfg = self.cfg
        self.model.train()
        if cfg.fine_tune:
            freeze_batchnorm(self.model)
        elif cfg.freeze_encoder:
            freeze_batchnorm(self.model.encoder)
        if self.stream is not None:
            self.refreshed += self.stream.refresh(self.bank)
        idx = self.rng.integers(0, len(self.bank), cfg.batch_size)
        b = batch_tensors(self.bank, idx, "cpu")
        b["img"] = self.augment(b["img"], b["fg"], self.gen)  # on CPU: the generator lives there
        b = {k: (v.to(cfg.device) if v is not None else None) for k, v in b.items()}
        for g in self.opt.param_groups:
            g["lr"] = cfg.lr * g.get("lr_scale", 1.0) * lr_factor(self.progress_fraction(), cfg.flat_fraction)
        with autocast_ctx(cfg.device, self.bf16):
            out = self.model(b["img"], b["obj_index"])
        out = {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}  # the losses in fp32
        terms = pose_losses(out, b, cfg, self.objects)
        self.opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.opt.step()
        return {k: float(v.detach()) for k, v in terms.items()}

    def run_info_extra(self) -> dict:
        return {"n_crops": len(self.bank), "parameters": count_parameters(self.model), "bf16": self.bf16}

    def train(self) -> Path:
        try:
            path = super().train()
        finally:
            if self.stream is not None:
                self.stream.close()
        if self.stream is not None:
            write_json(self.out / "crop_stream.json", {"fresh_crops": self.refreshed, "bank": len(self.bank)})
        return path


def plot_history(history: list[dict], path: str | Path) -> None:
    """Loss curves (log scale) against iterations, PNG."""
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [h["iteration"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    for k in ("total", "mask", "amodal", "xyz", "rot", "site", "heat", "size", "offset"):
        if k in history[0]:
            ax.plot(it, [h[k] for h in history], label=k)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def read_checkpoint(path: str | Path, what: str, device: str = "cpu") -> dict:
    """A torch checkpoint file as loaded, as data only (``weights_only``: a file that would run code is
    refused, its code never runs); a one-line error naming the file and ``what`` (e.g. "pose
    checkpoint") if it is missing, unreadable or not plain data. See :mod:`texpose.checkpoint`."""
    return load_torch_file(path, what, device)


def load_checkpoint(path: str | Path, device: str = "cpu") -> dict:
    """A train-pose checkpoint as a dict (clear error if the file is not one)."""
    ck = read_checkpoint(path, "pose checkpoint", device)
    if not isinstance(ck, dict):
        raise DataError(f"{path}: not a texpose pose checkpoint")
    for k in ("model", "model_config", "obj_ids", "objects"):
        if k not in ck:
            raise DataError(f"{path}: not a texpose pose checkpoint (no {k!r})")
    return ck


def model_from_checkpoint(ck: dict, device: str = "cpu", source: str | Path = "pose checkpoint"
                          ) -> tuple[PoseNet, list[ObjectModel]]:
    """The network and objects of a loaded checkpoint; ``source`` (its file) names it in errors."""
    mc = dict(ck["model_config"])
    mc["blocks"] = tuple(mc["blocks"])
    try:
        model = PoseNet(PoseModelConfig(**mc), pretrained=False).to(device)  # the weights are the checkpoint's
    except (TypeError, ValueError) as e:
        raise DataError(f"{source}: bad model_config ({e})") from None
    try:
        res = model.load_state_dict(ck["model"], strict=False)
    except RuntimeError as e:  # shapes differ: torch lists each "size mismatch for KEY: ..." on its own line
        lines = [ln.strip() for ln in str(e).splitlines() if "size mismatch" in ln]
        raise DataError(f"{source}: its weights do not match its model_config: "
                        f"{'; '.join(lines[:4]) or str(e)[:300]}") from None
    bad = [f"missing {k}" for k in res.missing_keys] + [f"unexpected {k}" for k in res.unexpected_keys]
    if bad:
        raise DataError(f"{source}: its weights do not match its model_config: {', '.join(bad[:6])}"
                        f"{' ...' if len(bad) > 6 else ''}")
    model.eval()
    return model, [ObjectModel.from_dict(d) for d in ck["objects"]]


def select_objects(ck: dict, obj_ids: list[int]) -> dict:
    """The checkpoint ``ck`` of a multi-object model restricted to ``obj_ids`` (any subset of its
    objects, in the given order): their output channels of the per-object head; encoder, decoder
    and Patch-PnP head are shared by all objects and kept. Weights only (no optimiser state): a
    model to predict with or to fine-tune from (``init_checkpoint``)."""
    known = list(ck["obj_ids"])
    missing = [o for o in obj_ids if o not in known]
    if missing or not obj_ids:
        raise DataError(f"the pose model knows objects {known}; {missing or 'no object'} asked for")
    idx = [known.index(o) for o in obj_ids]
    per = 5 if ck["model_config"].get("amodal_mask") else 4  # head output: (objects, per) channels
    ch = torch.tensor([per * i + c for i in idx for c in range(per)])
    model = dict(ck["model"])
    model["head.weight"], model["head.bias"] = model["head.weight"][ch], model["head.bias"][ch]
    objects = {d["obj_id"]: d for d in ck["objects"]}
    return {"model": model, "model_config": {**ck["model_config"], "num_objects": len(obj_ids)},
            "obj_ids": list(obj_ids), "objects": [objects[o] for o in obj_ids],
            "selected_from": {"obj_ids": known, "iteration": ck.get("iteration")}}


__all__ = ["PoseTrainer", "pose_losses", "lr_factor", "load_checkpoint", "model_from_checkpoint", "select_objects",
           "plot_history", "batch_tensors", "BudgetTrainer", "freeze_batchnorm"]
