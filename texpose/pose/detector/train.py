"""Training of the CenterNet detector on frames with ground truth (scene renders, a BOP train_pbr),
with the pose trainer's loop (:class:`texpose.pose.train.BudgetTrainer`: budget, resume, checkpoints)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ...data.io import DataError, atomic_path
from ...runinfo import check_device, to_jsonable
from ..augment import Augmenter
from ..model import count_parameters
from ..train import BudgetTrainer, lr_factor, read_checkpoint
from .config import DetectorModelConfig, DetectorTrainConfig
from .data import Frame, collate
from .model import CenterNet, detector_losses

CKPT_NAME = "checkpoint.pt"


class DetectorTrainer(BudgetTrainer):
    """Trains a CenterNet for ``cfg.obj_ids`` on ``frames``; writes OUT/checkpoint.pt (config, weights,
    optimiser, obj ids, history, RNG states), OUT/loss_curve.png, OUT/history.json and the run info."""

    stage, unit, postfix_keys = "train-detector", "images", ("total", "heat", "size")

    def __init__(self, cfg: DetectorTrainConfig, frames: list[Frame], out_dir: str | Path, resume: bool = True,
                 progress: bool = True):
        check_device(cfg.device)
        cfg.model.num_classes = len(cfg.obj_ids)
        self.cfg, self.frames, self.out, self.progress = cfg, frames, Path(out_dir), progress
        ck = self.out / CKPT_NAME
        with torch.random.fork_rng(devices=[]):  # seeded head init without touching the global RNG
            torch.manual_seed(cfg.seed)
            self.model = CenterNet(cfg.model, pretrained=not (resume and ck.is_file())).to(cfg.device)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.augment = Augmenter(cfg.augment)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.iteration, self.elapsed, self.history = 0, 0.0, []
        if resume and ck.is_file():
            st = load_detector(ck, cfg.device)
            if st["obj_ids"] != list(cfg.obj_ids):
                raise DataError(f"{ck}: detector of objects {st['obj_ids']}, not {cfg.obj_ids}")
            self.model.load_state_dict(st["model"])
            self.opt.load_state_dict(st["optimizer"])
            self.iteration, self.elapsed, self.history = st["iteration"], st["elapsed"], st["history"]
            self.rng.bit_generator.state = st["rng"]
            self.gen.set_state(st["torch_gen"])

    def step(self) -> dict[str, float]:
        cfg = self.cfg
        self.model.train()
        b = collate(self.frames, self.rng.integers(0, len(self.frames), cfg.batch_size), cfg, self.rng)
        b["img"] = self.augment(b["img"], None, self.gen)
        b = {k: v.to(cfg.device) for k, v in b.items()}
        for g in self.opt.param_groups:
            g["lr"] = cfg.lr * lr_factor(self.progress_fraction(), cfg.flat_fraction)
        terms = detector_losses(self.model(b["img"]), b, cfg.w_size, cfg.w_offset)
        self.opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.opt.step()
        return {k: float(v.detach()) for k, v in terms.items()}

    def save(self) -> Path:
        ck = {"kind": "texpose-detector", "config": to_jsonable(self.cfg), "model_config": to_jsonable(self.cfg.model),
              "model": self.model.state_dict(), "optimizer": self.opt.state_dict(), "obj_ids": list(self.cfg.obj_ids),
              "iteration": self.iteration, "elapsed": self.elapsed, "history": self.history,
              "rng": self.rng.bit_generator.state, "torch_gen": self.gen.get_state()}
        path = self.out / CKPT_NAME
        with atomic_path(path) as tmp:
            torch.save(ck, tmp)
        return path

    def run_info_extra(self) -> dict:
        return {"n_frames": len(self.frames), "n_instances": int(sum(len(f.boxes) for f in self.frames)),
                "parameters": count_parameters(self.model)}


def load_detector(path: str | Path, device: str = "cpu") -> dict:
    """A train-detector checkpoint as a dict (clear error if the file is not one)."""
    ck = read_checkpoint(path, "detector checkpoint", device)
    if not isinstance(ck, dict) or ck.get("kind") != "texpose-detector":
        raise DataError(f"{path}: not a texpose detector checkpoint (texpose train-detector writes them)")
    return ck


def detector_from_checkpoint(ck: dict, device: str = "cpu") -> CenterNet:
    model = CenterNet(DetectorModelConfig(**ck["model_config"]), pretrained=False).to(device)
    model.load_state_dict(ck["model"])
    return model.eval()


__all__ = ["DetectorTrainer", "load_detector", "detector_from_checkpoint"]
