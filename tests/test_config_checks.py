"""Config checks that must fail in seconds, not hours into a run (issue 39, items 5, 12), and the
one seed rule (item 13): every stream of a run is a named SeedSequence spawn key of its seed."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from texpose.config import ALLOW_NON_FINITE, ConfigError, derive_seed, from_dict, merge, parse_overrides, seed_sequence
from texpose.pipeline.config import config_from_dict

REPO = Path(__file__).resolve().parents[1]
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def _base(tmp_path, **kw) -> dict:
    return {"dataset": str(LMO), "scene_id": 2, "obj_ids": [9], "train_images": [3, 8], "test_images": [39, 41],
            "out": str(tmp_path / "out"), **kw}


# ---------------------------------------------------------------- 5. NaN and inf
@pytest.mark.parametrize("item, key", [("pose.minutes=NaN", "pose.minutes"),
                                       ("render.rot_deg=Infinity", "render.rot_deg"),
                                       ("render.emission=[0.5, -Infinity]", "render.emission"),
                                       ("finetune.minutes=NaN", "finetune.minutes")])
def test_nan_and_inf_are_invalid_for_float_keys(tmp_path, item, key):
    with pytest.raises(ConfigError, match=rf"texpose selfsup: {key}: NaN and infinite values are not allowed"):
        config_from_dict(merge(_base(tmp_path), parse_overrides([item])), where="texpose selfsup")


def test_nan_fails_on_the_command_line_before_the_loop_starts(tmp_path, capsys, monkeypatch):
    import texpose.pipeline.loop as loop
    from texpose.cli import main

    def started(*a, **k):
        raise AssertionError("the loop started with an invalid config")

    monkeypatch.setattr(loop, "run_selfsup", started)
    rc = main(["selfsup", "--dataset", str(LMO), "--scene-id", "2", "--obj-ids", "9", "--train-images", "3",
               "--test-images", "8", "--out", str(tmp_path / "o"), "--quiet", "--set", "pose.minutes=NaN"])
    err = capsys.readouterr().err
    assert rc == 1 and "pose.minutes: NaN and infinite values are not allowed (got nan)" in err, err


def test_a_key_may_allow_non_finite_values():
    @dataclass
    class Limits:
        timeout_s: float = field(default=60.0, metadata={ALLOW_NON_FINITE: True})
        rate: float = 1.0

    assert from_dict(Limits, {"timeout_s": float("inf")}).timeout_s == float("inf")
    with pytest.raises(ConfigError, match="rate: NaN and infinite values are not allowed"):
        from_dict(Limits, {"rate": float("nan")})


# ---------------------------------------------------------------- 12. every check in the validation
def test_stage_checks_fail_when_the_config_is_read(tmp_path):
    cfg = config_from_dict(_base(tmp_path))  # the defaults pass every check
    assert cfg.render.poses == "refined" and "ply" in cfg.bake.formats
    bad = _base(tmp_path, render={"poses": "refind"},
                bake={"unseen": "magic", "supersample_mode": "some", "formats": ["obj"], "glb_frame": "z-up"},
                texture={"train": {"texture_encoding": "grid"}, "pretrain": {"field": {"static_colour": "x"}}},
                seed=-1)
    with pytest.raises(ConfigError) as e:
        config_from_dict(bad)
    msg = str(e.value)
    for part in ("render.poses: 'refind' not in refined, labels", "bake.unseen: 'magic' not in cad, nearest",
                 "bake.supersample_mode: 'some' not in full, edges", "bake.formats: the loop needs 'ply'",
                 "bake.glb_frame: 'z-up' not in gltf, bop", "texture.train.texture_encoding: 'grid' not in",
                 "texture.pretrain.field.static_colour: 'x' not in volume, surface", "seed: must be >= 0"):
        assert part in msg, (part, msg)
    with pytest.raises(ConfigError, match="texture.train.vgg19_weights: .*nope.pt: file not found"):
        config_from_dict(_base(tmp_path, texture={"train": {"vgg19_weights": str(tmp_path / "nope.pt")}}))


# ---------------------------------------------------------------- 13. seeds
def test_derived_seeds_are_stable_and_do_not_collide():
    # pinned: a change here changes every render job's key (its seed) and so reruns cached renders
    assert derive_seed(0, "cad_render", 9) == 169978701
    assert derive_seed(0, "render", 1, 9) == 1924386949
    assert derive_seed(0, "cycles", 0) == 1933430875
    # the old rule's collision: seed + 500 + oid at oid 500 == seed + 1000 * loop + oid at loop 1, oid 0
    assert derive_seed(0, "cad_render", 500) != derive_seed(0, "render", 1, 0)
    seeds = {derive_seed(s, name, k) for s in range(3) for name in ("cad_render", "cycles") for k in range(600)}
    assert len(seeds) == 3 * 2 * 600 and all(0 <= x < 2 ** 31 for x in seeds)
    a, b = seed_sequence(0, "demo_pose_noise").generate_state(4), seed_sequence(1, "demo_pose_noise").generate_state(4)
    assert (a != b).any()
    with pytest.raises(ValueError, match=">= 0"):
        derive_seed(-1, "render")


def test_the_loops_render_jobs_take_named_seeds(tmp_path):
    from texpose.data.bop import BopDataset
    from texpose.pipeline.stages import cad_render_job, render_job

    cfg = config_from_dict(_base(tmp_path, seed=7))
    ds = BopDataset(LMO)
    assert cad_render_job(cfg, ds, 9, tmp_path / "c").seed == derive_seed(7, "cad_render", 9)
    model = str(LMO / "models" / "obj_000009.ply")
    assert render_job(cfg, ds, 9, model, None, 2, tmp_path / "r").seed == derive_seed(7, "render", 2, 9)
