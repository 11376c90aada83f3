"""Which frames a shard renders, and where (pure Python)."""
from __future__ import annotations

from pathlib import Path

from .spec import JobSpec


def shard_frames(num_frames: int, shards: int, shard: int) -> list[int]:
    """Contiguous, balanced split of frames 0..num_frames-1 into ``shards`` parts."""
    if not 0 <= shard < shards:
        raise ValueError(f"shard {shard} out of range for {shards} shards")
    lo = (num_frames * shard) // shards
    hi = (num_frames * (shard + 1)) // shards
    return list(range(lo, hi))


def chunk_dir(job: JobSpec, shard: int) -> Path:
    """BOP chunk (scene folder) of a shard: OUT/SPLIT/{shard:06d}."""
    return Path(job.out_path) / job.split / f"{shard:06d}"
