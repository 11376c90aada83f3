"""The `texpose` command end to end on real data: eval, overlay, gt-masks, clear errors."""
import json
import subprocess
import sys

import numpy as np

from texpose.cli import main
from texpose.data import PoseEstimate, read_mask, write_results
from texpose.geometry import perturb_pose


def test_eval_overlay_cli(lmo_root, lmo_scene, tmp_path, capsys):
    rng = np.random.default_rng(0)
    ims = lmo_scene.image_ids[:6]
    ests = [PoseEstimate(2, im, g.obj_id, 1.0, perturb_pose(g.T_m2c, rng, 2, 2, 0.005))
            for im in ims for g in lmo_scene.gt[im] if g.obj_id in (5, 10)]
    res = tmp_path / "r.csv"
    write_results(res, ests)
    out = tmp_path / "m.json"
    rc = main(["eval", "--dataset", str(lmo_root), "--results", str(res), "--images", ",".join(map(str, ims)),
               "--out", str(out), "--curves", str(tmp_path / "c.png")])
    assert rc == 0
    table = capsys.readouterr().out
    assert "add_s_recall" in table and "mean" in table
    m = json.loads(out.read_text())
    assert set(m["per_object"]) == {"5", "10"}
    for k in ("n", "add_s_recall", "proj2d_recall", "cm5deg5_recall", "auc_add_s"):
        assert k in m["mean"] and k in m["per_object"]["5"]
    assert m["per_object"]["5"]["n"] == 6 and 0 <= m["mean"]["add_s_recall"] <= 1
    assert (tmp_path / "c.png").stat().st_size > 1000
    rc = main(["overlay", "--dataset", str(lmo_root), "--results", str(res), "--scene", "2", "--out",
               str(tmp_path / "ov"), "--images", f"{ims[0]},{ims[1]}"])
    assert rc == 0 and (tmp_path / "ov" / "overlay_grid.png").is_file()


def test_gt_masks_cli(lmo_root, tmp_path):
    rc = main(["gt-masks", "--dataset", str(lmo_root), "--scene", "2", "--images", "3", "--out", str(tmp_path)])
    assert rc == 0
    info = json.loads((tmp_path / "scene_gt_info.json").read_text())
    assert read_mask(tmp_path / "mask_visib" / "000003_000000.png").sum() == info["3"][0]["px_count_visib"]


def test_cli_errors_are_clear(lmo_root, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,1,1 0 0,0 0 0,1\n")
    p = subprocess.run([sys.executable, "-m", "texpose.cli", "eval", "--dataset", str(lmo_root), "--results", str(bad)],
                       capture_output=True, text=True)
    assert p.returncode == 1
    assert "bad.csv: line 2" in p.stderr and "Traceback" not in p.stderr
