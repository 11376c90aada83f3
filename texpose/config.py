"""Typed configs from plain data: nested dataclasses built from JSON/YAML mappings and
dotted ``--set`` overrides, with errors that name the file and the key.

Every stage's options are a dataclass (``PoseTrainConfig``, ``TextureConfig``, ``RenderSettings``,
...); a pipeline config nests them. :func:`from_dict` builds such a tree strictly:

* an unknown key fails with the valid keys of its level, and, where the name is a key
  elsewhere in the tree, where it lives (``pose.samples: ... samples is a key of render``);
* a value of the wrong type fails with the expected type (``render.samples: expected an
  integer (got 'many')``); ints are accepted for floats, never bools for numbers;
* ``reserved`` keys (set by the run, e.g. a sub-config's ``seed``) fail with the reason;
* NaN and infinite numbers fail (``--set pose.minutes=NaN`` would otherwise pass every ``<`` /
  ``>`` check and start the run), unless the field's metadata has ``ALLOW_NON_FINITE: True``.

Dotted keys (``render.samples: 64``, ``--set render.samples=64``) are the same as nesting.

Seeds: every random stream of a run derives from its one ``seed`` by :func:`derive_seed` /
:func:`seed_sequence` (a ``numpy.random.SeedSequence`` with a named spawn key).
"""
from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any

import numpy as np

from .data.io import DataError, parse_id_list, read_id_file

#: dataclass field metadata key: ``field(default=math.inf, metadata={ALLOW_NON_FINITE: True})`` lets
#: a config key take NaN / inf (no key needs it today)
ALLOW_NON_FINITE = "allow_non_finite"


class ConfigError(DataError):
    """A config is malformed; the message names the file and the key."""


# ---------------------------------------------------------------- dotted keys
def expand_dotted(d: dict, where: str = "config") -> dict:
    """``{"render.samples": 64}`` -> ``{"render": {"samples": 64}}`` (recursively); a key given
    both ways is an error."""
    if not isinstance(d, dict):
        return d
    out: dict = {}
    for k, v in d.items():
        v = expand_dotted(v, where)
        parts = str(k).split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{where}: {k}: {p} is not a group of keys")
        leaf = parts[-1]
        if leaf in node:
            if isinstance(node[leaf], dict) and isinstance(v, dict):
                node[leaf] = merge(node[leaf], v)
                continue
            raise ConfigError(f"{where}: {k} is given twice")
        node[leaf] = v
    return out


def merge(base: dict, over: dict) -> dict:
    """Deep merge: ``over``'s values replace ``base``'s, mappings merge key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(out.get(k), dict) and isinstance(v, dict) else v
    return out


def parse_overrides(items: list[str], flag: str = "--set") -> dict:
    """``["render.samples=64", "pose.minutes=null"]`` -> a nested mapping. Values are JSON
    (numbers, true/false, null, lists); anything else is a string."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"{flag} {it!r}: expected KEY=VALUE (e.g. render.samples=64)")
        k, v = (s.strip() for s in it.split("=", 1))
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        out = merge(out, expand_dotted({k: val}, f"{flag} {it!r}"))
    return out


# ---------------------------------------------------------------- the tree's keys
def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _dataclass_of(hint) -> type | None:
    """The dataclass a field holds (``X`` or ``X | None``), else None."""
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return hint
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        core = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(core) == 1 and dataclasses.is_dataclass(core[0]):
            return core[0]
    return None


def leaf_keys(cls, prefix: str = "") -> list[str]:
    """Every settable dotted key of a config class, depth first (``render.crop.size``, ...)."""
    out = []
    for name, hint in _hints(cls).items():
        if name.startswith("_") or name not in {f.name for f in dataclasses.fields(cls)}:
            continue
        sub = _dataclass_of(hint)
        out += leaf_keys(sub, f"{prefix}{name}.") if sub is not None else [f"{prefix}{name}"]
    return out


# ---------------------------------------------------------------- coercion
_ATOMS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _atom(t, v):
    if t is bool:
        if isinstance(v, bool):
            return v
    elif t is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    elif t is float:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    elif t is str:
        if isinstance(v, str):
            return v
    elif isinstance(v, (str, Path)):  # Path and the like
        return t(v)
    raise TypeError(f"expected {_ATOMS.get(t, t.__name__)}")


def coerce(hint, v, key: str, ctx: "_Ctx"):
    """``v`` as the annotation ``hint`` says (nested dataclasses built), or TypeError/ConfigError."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        return v
    if origin in (typing.Union, types.UnionType):
        if v is None:
            if type(None) in args:
                return None
            raise TypeError("may not be null")
        errs = []
        for a in (a for a in args if a is not type(None)):
            try:
                return coerce(a, v, key, ctx)
            except TypeError as e:
                errs.append(str(e))
        raise TypeError(" or ".join(dict.fromkeys(errs)))
    if v is None:
        raise TypeError("may not be null")
    if dataclasses.is_dataclass(hint):
        if isinstance(v, hint):
            return v
        if not isinstance(v, dict):
            raise TypeError(f"expected a mapping of {hint.__name__} keys")
        return _build(hint, v, f"{key}.", ctx)
    if origin is list:
        (item,) = args or (Any,)
        if item is int and isinstance(v, str):  # id lists: "3,8,17", "@FILE" or FILE: a file of ids
            return _config_id_list(v, key, ctx)
        if not isinstance(v, (list, tuple)):
            raise TypeError("expected a list")
        return [coerce(item, x, f"{key}[{i}]", ctx) for i, x in enumerate(v)]
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise TypeError(_tuple_name(args))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], x, key, ctx) for x in v)
        if len(v) != len(args):
            raise TypeError(_tuple_name(args))
        try:
            return tuple(coerce(a, x, key, ctx) for a, x in zip(args, v))
        except TypeError:
            raise TypeError(_tuple_name(args)) from None
    if origin is dict:
        if not isinstance(v, dict):
            raise TypeError("expected a mapping")
        return dict(v)
    return _atom(hint, v)


def _config_id_list(v: str, key: str, ctx: "_Ctx") -> list[int]:
    """An id list of a config file: "3,8,17", or a file of ids (relative to the config's folder) named
    "@FILE" or, as config files always could, FILE; an empty string is an empty list."""
    name = v[1:] if v.startswith("@") else v
    p = Path(name).expanduser()
    p = p if p.is_absolute() or ctx.base is None else ctx.base / p
    try:
        is_file = p.is_file()
    except OSError:  # a long id list is no valid file name (ENAMETOOLONG)
        is_file = False
    what = f"{ctx.where}: {key}"
    if v.startswith("@") or is_file:
        return read_id_file(p, what)
    return parse_id_list(v, what) if v.replace(",", " ").split() else []


def _finite(v) -> bool:
    """No NaN or infinity in ``v`` (a number, or a list / tuple of them)."""
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, (list, tuple)):
        return all(_finite(x) for x in v)
    return True


def _tuple_name(args) -> str:
    if len(args) == 2 and args[0] == args[1]:
        kind = {int: " of integers", float: ""}.get(args[0], "")
        return f"expected a [lo, hi] pair{kind}"
    return f"expected a list of {len(args)} values"


# ---------------------------------------------------------------- building
@dataclasses.dataclass
class _Ctx:
    root: type
    where: str
    base: Path | None
    reserved: dict[str, str]
    paths: frozenset[str]


def _check(cls, d: dict, prefix: str, ctx: _Ctx) -> dict[str, Any]:
    """The coerced values of ``d``'s keys for ``cls``; sub-configs given as mappings stay mappings
    (applied onto the defaults by the caller). Unknown, reserved and mistyped keys raise."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        msgs = []
        for k in unknown:
            elsewhere = [e for e in leaf_keys(ctx.root) if e.rsplit(".", 1)[-1] == k]
            groups = sorted({e.rsplit(".", 1)[0] if "." in e else "the top level" for e in elsewhere})
            msgs.append(f"{prefix}{k}" + (f" ({k} is a key of {', '.join(groups)}: {', '.join(elsewhere)})"
                                          if elsewhere else ""))
        level = prefix.rstrip(".") or "the top level"
        raise ConfigError(f"{ctx.where}: unknown key(s) {', '.join(msgs)}; valid keys of {level}: "
                          f"{sorted(fields)}")
    hints = _hints(cls)
    kw = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if key in ctx.reserved:
            raise ConfigError(f"{ctx.where}: {key}: {ctx.reserved[key]}")
        if _dataclass_of(hints[k]) is not None and isinstance(v, dict):
            kw[k] = v
            continue
        try:
            val = coerce(hints[k], v, key, ctx)
        except ConfigError:
            raise
        except (TypeError, DataError) as e:
            raise ConfigError(f"{ctx.where}: {key}: {e} (got {v!r})") from None
        if not (fields[k].metadata.get(ALLOW_NON_FINITE) or _finite(val)):
            raise ConfigError(f"{ctx.where}: {key}: NaN and infinite values are not allowed (got {v!r})")
        if key in ctx.paths and isinstance(val, str) and ctx.base is not None:
            p = Path(val).expanduser()
            val = str(p if p.is_absolute() else ctx.base / p)
        kw[k] = val
    return kw


def _groups(cls, kw: dict) -> dict[str, type]:
    hints = _hints(cls)
    return {k: _dataclass_of(hints[k]) for k, v in kw.items() if isinstance(v, dict)
            and _dataclass_of(hints[k]) is not None}


def _make(where: str, prefix: str, fn, *args, **kw):
    try:  # a config's own checks (__post_init__) name the group
        return fn(*args, **kw)
    except (TypeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{where}: {prefix.rstrip('.') or 'config'}: {e}") from None


def _build(cls, d: dict, prefix: str, ctx: _Ctx):
    """A new ``cls`` from its defaults with the keys of ``d`` set."""
    kw = _check(cls, d, prefix, ctx)
    groups = _groups(cls, kw)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    required = [n for n, f in fields.items()
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [n for n in required if n not in kw]
    if missing:
        raise ConfigError(f"{ctx.where}: missing required key(s) {[prefix + m for m in missing]}")
    now = {k: (_build(groups[k], v, f"{prefix}{k}.", ctx) if k in groups and k in required else v)
           for k, v in kw.items() if k not in groups or k in required}
    obj = _make(ctx.where, prefix, cls, **now)
    later = {k: _apply(getattr(obj, k), groups[k], kw[k], f"{prefix}{k}.", ctx)
             for k in groups if k not in required}
    return _make(ctx.where, prefix, dataclasses.replace, obj, **later) if later else obj


def _apply(obj, cls: type, d: dict, prefix: str, ctx: _Ctx):
    """``obj`` (a sub-config's default, or None) with the keys of ``d`` set; deeper groups likewise."""
    if obj is None:
        return _build(cls, d, prefix, ctx)
    kw = _check(type(obj), d, prefix, ctx)
    groups = _groups(type(obj), kw)
    kw.update({k: _apply(getattr(obj, k), groups[k], kw[k], f"{prefix}{k}.", ctx) for k in groups})
    return _make(ctx.where, prefix, dataclasses.replace, obj, **kw)


def from_dict(cls, d: dict, where: str = "config", base_dir: str | Path | None = None,
              reserved: dict[str, str] | None = None, path_keys: tuple[str, ...] = ()):
    """A ``cls`` tree from a (nested or dotted) mapping; unset keys keep the defaults of
    ``cls`` (and of its sub-config defaults: ``{"pose": {"minutes": 5}}`` changes only that key).

    ``base_dir``: folder that relative paths (``path_keys``) and id-list files are relative to;
    ``reserved``: dotted keys the caller sets itself, with the message to fail with."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: a config is a mapping of keys to values, got {type(d).__name__}")
    ctx = _Ctx(cls, where, Path(base_dir) if base_dir is not None else None, dict(reserved or {}),
               frozenset(path_keys))
    return _build(cls, expand_dotted(d, where), "", ctx)


def load_mapping(path: str | Path, what: str = "config") -> dict:
    """The mapping in a JSON or YAML ``what`` file (a clear error for anything else)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: {what} file not found")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        import yaml

        try:
            d = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: malformed YAML: {e}") from None
    elif suffix == ".json":
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ConfigError(f"{path}: malformed JSON: {e}") from None
    else:
        raise ConfigError(f"{path}: a {what} file must be .json, .yaml or .yml")
    return d


# ---------------------------------------------------------------- seeds
def seed_sequence(seed: int, *key: str | int) -> np.random.SeedSequence:
    """The stream named ``key`` of a run's ``seed``: ``seed_sequence(seed, "render", loop, oid)``.

    Names come first, then ids. Distinct keys give independent streams (numpy's spawn keys), where
    sums such as ``seed + 500 + oid`` and ``seed + 1000 * loop + oid`` overlap once an id reaches the
    offset. A name enters as the integer of its UTF-8 bytes: stable across processes and versions
    (Python's ``hash`` of a string is not)."""
    parts = tuple(int.from_bytes(k.encode(), "little") if isinstance(k, str) else int(k) for k in key)
    if int(seed) < 0 or any(p < 0 for p in parts):
        raise ValueError(f"seeds and ids must be >= 0, got seed {seed} and key {key}")
    return np.random.SeedSequence(int(seed), spawn_key=parts)


def derive_seed(seed: int, *key: str | int) -> int:
    """An integer seed of the stream ``key`` (see :func:`seed_sequence`) for whatever takes an int
    (a render job's seed, Cycles' sampling seed): 31 bits, so valid for numpy, torch and Blender."""
    return int(seed_sequence(seed, *key).generate_state(1, np.uint32)[0] >> 1)


# ---------------------------------------------------------------- command lines
BF16_CHOICES = {"auto": None, "on": True, "off": False}  # --bf16 -> the configs' bf16 (None: auto)


def add_bf16_option(p, what: str, default: str) -> None:
    """``--bf16 auto|on|off``: bf16 autocast of ``what`` (the configs' ``bf16``, :data:`BF16_CHOICES`)."""
    p.add_argument("--bf16", default=default, choices=list(BF16_CHOICES),
                   help=f"bf16 autocast of {what} (default {default}); auto: where bf16 runs natively (a CPU with "
                   "AVX512-BF16 or AMX, a CUDA GPU with bf16); elsewhere it is emulated and slower than fp32")


# subcommands whose --out is a file (a JSON to write); every other --out is a folder
OUT_IS_FILE = ("detect", "eval", "eval-detections")


def check_out(command: str, out: str | None) -> None:
    """Refuse an --out that cannot be written before any work is done (a training run would
    otherwise fail only when it saves): a folder given as an existing file, or the reverse."""
    if out is None:
        return
    p = Path(out)
    blocker = next((q for q in (p.parent, *p.parent.parents) if q.exists() and not q.is_dir()), None)
    if blocker is not None:
        raise DataError(f"--out {out}: {blocker} is a file, not a folder")
    if command in OUT_IS_FILE:
        if p.is_dir():
            raise DataError(f"--out {out}: is a folder; give the path of the file to write")
    elif p.exists() and not p.is_dir():
        raise DataError(f"--out {out}: is an existing file, not a folder; give a folder (it is created)")


def user_paths(ap: argparse.ArgumentParser, args: argparse.Namespace) -> list[tuple[str, str]]:
    """(option, value) of every string argument of the subcommand (the paths among them)."""
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    out = []
    for a in sub.choices[args.command]._actions:
        v = getattr(args, a.dest, None)
        for x in (v if isinstance(v, (list, tuple)) else [v]):
            if isinstance(x, str) and x:
                out.append((a.option_strings[-1] if a.option_strings else a.dest.upper(), x))
    return out


def os_error_message(e: OSError, given: list[tuple[str, str]]) -> str:
    """One line for an OSError: the argument whose path it is (the path itself, else the argument
    whose folder holds the failing path, else the one below it), the reason and the failing path."""
    names = [str(n) for n in (e.filename2, e.filename) if n is not None]
    reason = e.strerror or str(e)
    best = None
    for option, value in given:
        v = os.path.abspath(value)
        for n in names:
            a = os.path.abspath(n)
            if a == v:
                rank = (0, 0)
            elif a.startswith(v.rstrip(os.sep) + os.sep):  # inside the argument's folder: the deepest one
                rank = (1, -len(v))
            elif v.startswith(a.rstrip(os.sep) + os.sep):  # a folder on the way to the argument's path
                rank = (2, len(v))
            else:
                continue
            if best is None or rank < best[0]:
                best = (rank, option, value, n)
    if best is not None:
        rank, option, value, n = best
        return f"{option} {value}: {reason}" + ("" if rank[0] == 0 else f" ({n})")
    return f"{names[-1]}: {reason}" if names else reason


def is_disk_full(e: OSError) -> bool:
    """Whether ``e`` is a write that found no room (the disk full, the quota used up)."""
    return e.errno in (errno.ENOSPC, errno.EDQUOT)


def kept_note(out: str | None, then: str = "rerun") -> str:
    """What an interrupted or failed run leaves: every output is written whole or not at all."""
    where = f"in {out}" if out else "in its output folder"
    return (f"the finished outputs and checkpoints {where} were kept (no file is left half-written); {then} the "
            f"same command to resume")


def disk_full_message(e: OSError, given: list[tuple[str, str]], out: str | None) -> str:
    """One line for a write that ran out of disk space: the file, the problem, what was kept."""
    return f"{os_error_message(e, given)}; {kept_note(out, 'free some space and rerun')}"


def interrupted_message(out: str | None) -> str:
    """One line for Ctrl-C."""
    return f"interrupted; {kept_note(out)}"


def hidden_alias(p: argparse.ArgumentParser, old: str, new: str, **kw) -> None:
    """Accept ``old`` (an earlier spelling) as ``new`` without listing it in ``--help``."""
    dest = new.lstrip("-").replace("-", "_")
    p.add_argument(old, dest=dest, help=argparse.SUPPRESS, **kw)


def default_of(cls, name: str):
    """The declared default of a config field (so that a CLI or another config states it once)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default_factory() if f.default is dataclasses.MISSING else f.default
