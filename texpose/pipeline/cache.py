"""Stage caching: each stage owns OUT/<stage>/ and, when it finished, a done marker
(``.done.json``) holding the hash of its key (its config + the hashes of its inputs).

* marker present with the same hash: the stage is skipped and its recorded result returned;
* folder started with another key (``.started.json`` differs) or a stale marker: the folder is
  wiped and the stage re-run from scratch;
* folder started with the same key but no marker (a killed run): the stage runs again in
  the same folder, so stages that checkpoint (pose training, texture learning, Blender
  shards) resume where they stopped.

Every run's wall time goes into OUT/timings.json.
"""
from __future__ import annotations

import hashlib
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..data.io import read_json, write_json
from ..runinfo import key_hash, to_jsonable

log = logging.getLogger(__name__)

DONE = ".done.json"
STARTED = ".started.json"


def file_hash(path: str | Path) -> str:
    """Content hash of a file (inputs given from outside, e.g. a checkpoint)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


@dataclass
class StageRecord:
    name: str
    hash: str
    result: Any
    wall_s: float
    skipped: bool


@dataclass
class StageRunner:
    """Runs named stages under ``out`` with caching; records timings and what ran."""

    out: Path
    records: list[StageRecord] = field(default_factory=list)

    def __post_init__(self):
        self.out = Path(self.out)

    def stage_dir(self, name: str) -> Path:
        return self.out / name

    def is_current(self, name: str, key: Any) -> bool:
        m = self.stage_dir(name) / DONE
        if not m.is_file():
            return False
        try:
            return read_json(m).get("hash") == key_hash(key)
        except Exception:
            return False

    def run(self, name: str, key: Any, fn: Callable[[Path], Any]) -> Any:
        """``fn(stage_dir) -> JSON-able result``, unless the stage is current."""
        d = self.stage_dir(name)
        h = key_hash(key)
        marker = d / DONE
        if marker.is_file():
            try:
                rec = read_json(marker)
            except Exception:
                rec = {}
            if rec.get("hash") == h:
                log.info("stage %s: current (hash %s), skipped", name, h)
                self.records.append(StageRecord(name, h, rec.get("result"), rec.get("wall_s", 0.0), True))
                self._timing(name, rec.get("wall_s", 0.0), True)
                return rec.get("result")
        started = d / STARTED
        resumed = False
        if d.exists():
            prev = None
            if started.is_file():
                try:
                    prev = read_json(started).get("hash")
                except Exception:
                    prev = None
            if prev != h:  # another config's (or a finished stale) outputs: start over
                log.info("stage %s: config changed (%s -> %s), re-running from scratch", name, prev, h)
                shutil.rmtree(d)
            else:  # a killed (or stale-marker) run of the same key: resume in place
                resumed = True
                if marker.is_file():
                    marker.unlink()
        d.mkdir(parents=True, exist_ok=True)
        write_json(started, {"hash": h, "key": to_jsonable(key)})
        log.info("stage %s: running (hash %s)", name, h)
        t0 = time.perf_counter()
        result = to_jsonable(fn(d))
        wall = time.perf_counter() - t0
        write_json(marker, {"hash": h, "key": to_jsonable(key), "result": result, "wall_s": wall,
                            "resumed": resumed, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        self.records.append(StageRecord(name, h, result, wall, False))
        self._timing(name, wall, False, resumed)
        return result

    def _timing(self, name: str, wall: float, skipped: bool, resumed: bool = False) -> None:
        """OUT/timings.json: wall time of the run that finished the stage (a resumed stage: only the
        part after the resume, flagged ``resumed``)."""
        p = self.out / "timings.json"
        t = read_json(p) if p.is_file() else {}
        prev = t.get(name, {})
        t[name] = {"wall_s": round(float(wall), 2), "last_run": "skipped" if skipped else "ran",
                   "runs": int(prev.get("runs", 0)) + (0 if skipped else 1),
                   "resumed": bool(prev.get("resumed", False)) if skipped else resumed}
        write_json(p, t)

    @property
    def ran(self) -> list[str]:
        return [r.name for r in self.records if not r.skipped]

    @property
    def skipped(self) -> list[str]:
        return [r.name for r in self.records if r.skipped]
