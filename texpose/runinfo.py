"""Reproducibility records: every stage writes its resolved config, seed and the
library versions next to its outputs (``run_info.json``)."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from .data.io import write_json

_PACKAGES = ("texpose", "numpy", "torch", "bpy", "trimesh", "xatlas", "embreex", "opencv-python-headless",
             "kornia", "scipy", "OpenEXR")


def versions() -> dict[str, str]:
    """Installed versions of the packages a stage's output depends on."""
    out = {"python": platform.python_version()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


def to_jsonable(cfg: Any) -> Any:
    """Dataclass configs (nested) -> plain dicts."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_jsonable(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, dict):
        return {str(k): to_jsonable(v) for k, v in cfg.items()}
    if isinstance(cfg, (list, tuple)):
        return [to_jsonable(v) for v in cfg]
    if isinstance(cfg, Path):
        return str(cfg)
    return cfg


def key_hash(key: Any) -> str:
    """Stable hash of a JSON-able key."""
    s = json.dumps(to_jsonable(key), sort_keys=True, default=str)
    return hashlib.sha256(s.encode()).hexdigest()[:16]


#: config fields that change how fast a stage runs, not what it writes: left out of stage keys
EXECUTION_ONLY = frozenset({"threads", "progress", "workers", "executor", "ray_address", "shared_fs"})


def config_key(cfg: Any) -> Any:
    """A stage config (nested dataclasses) as its part of a stage key: every field but the
    EXECUTION_ONLY ones, so that the key follows the config without a hand-typed list. A dataclass's
    ``KEY_SINCE`` maps fields added later to the default that behaves as before: at that value they are
    left out, so that caches and finished stages of earlier versions keep their keys; its method
    ``key_ignored()`` names fields that the others make irrelevant (a denoiser's settings without it)."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        since = getattr(cfg, "KEY_SINCE", {})
        ignored = cfg.key_ignored() if hasattr(cfg, "key_ignored") else set()
        return {f.name: config_key(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                if f.name not in EXECUTION_ONLY and f.name not in ignored
                and not (f.name in since and getattr(cfg, f.name) == since[f.name])}
    d = to_jsonable(cfg)
    if isinstance(d, dict):
        return {k: config_key(v) for k, v in d.items() if k not in EXECUTION_ONLY}
    if isinstance(d, list):
        return [config_key(v) for v in d]
    return d


def write_run_info(out_dir: str | Path, stage: str, config: Any, seed: int | None,
                   extra: dict | None = None) -> Path:
    """Write ``OUT/run_info.json`` (or ``run_info_<stage>.json`` if one exists for another stage)."""
    out_dir = Path(out_dir)
    rec = {"stage": stage, "config": to_jsonable(config), "seed": seed, "versions": versions(),
           "command": sys.argv, "cwd": os.getcwd(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "threads": _threads()}
    if extra:
        rec.update(to_jsonable(extra))
    path = out_dir / f"run_info_{stage}.json"
    write_json(path, rec)
    return path


def _threads() -> int:
    try:
        import torch

        return torch.get_num_threads()
    except Exception:
        return os.cpu_count() or 1


def set_threads(n: int | None = None) -> int:
    """Use the cores we have (``n`` or the affinity mask) for torch and OpenCV."""
    n = n or len(os.sched_getaffinity(0))
    try:
        import torch

        torch.set_num_threads(n)
    except ImportError:
        pass
    import cv2

    cv2.setNumThreads(n)
    return n


class DeviceError(RuntimeError):
    """A torch device this machine does not have (named, expected: the CLI prints it)."""


def check_device(device: str) -> str:
    """``device`` if torch can use it here, else a DeviceError that says why."""
    import torch

    if device == "cpu":
        return device
    if not device.startswith("cuda"):
        raise DeviceError(f"device {device!r}: texpose runs on 'cpu' or 'cuda' ('cuda:N')")
    if not torch.cuda.is_available():
        raise DeviceError(f"device {device!r}: torch {torch.__version__} sees no CUDA device (a CPU build of torch "
                          f"or no GPU on this machine); use --device cpu (and the cpu preset)")
    return device


#: what Cycles' CUDA and OptiX devices need on the machine: the NVIDIA driver (Linux; /dev/dxg: WSL's GPU)
NVIDIA_DRIVER_PATHS = ("/proc/driver/nvidia/version", "/dev/nvidiactl", "/dev/dxg")


def check_render_device(device: str, option: str = "--device") -> str:
    """``device`` for Blender (Cycles: cpu, cuda, optix) if it can be on this machine, else a DeviceError at
    once, before any render: cuda and optix need the NVIDIA driver. (Which GPUs Cycles sees, each worker
    checks when it starts.)"""
    if device == "cpu":
        return device
    if device not in ("cuda", "optix"):
        raise DeviceError(f"{option} {device!r}: Blender renders on 'cpu', 'cuda' or 'optix'")
    if not any(os.path.exists(p) for p in NVIDIA_DRIVER_PATHS):
        raise DeviceError(f"{option} {device}: this machine has no NVIDIA GPU driver (none of "
                          f"{', '.join(NVIDIA_DRIVER_PATHS)}), which Cycles' {device.upper()} device needs; "
                          f"use {option} cpu")
    return device


def bf16_fast(device) -> bool:
    """Whether bf16 matmuls run natively here: a CUDA GPU with bf16, or a CPU with AVX512-BF16
    or AMX. Elsewhere oneDNN emulates them, and autocast is slower than fp32 (an AVX512 Xeon
    without either: 2.6x slower per texture-learner step, benchmarks/texture_throughput.py)."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if dev.type != "cpu":
        return False
    return any(getattr(torch.cpu, f, lambda: False)() for f in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))


def resolve_bf16(flag: bool | None, device) -> bool:
    """``None`` (auto): bf16 autocast where :func:`bf16_fast`; True / False as given."""
    return bf16_fast(device) if flag is None else bool(flag)


def autocast_ctx(device, enabled: bool):
    """bf16 autocast (CPU with AVX512-BF16 / AMX, CUDA) or nothing."""
    import contextlib

    import torch

    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)
