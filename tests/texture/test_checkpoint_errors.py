"""Checkpoints that cannot be used (damaged, not a texture field, trained on other images or another
geometry): `texpose learn-texture` says so in one line naming the file, no traceback."""
import pytest

from texpose.cli import main
from texpose.data.io import DataError
from texpose.texture.trainer import load_pretrained

from conftest import write_tiny_bop

TINY = ["--pretrain-iters", "2", "--iters", "2", "--crop-size", "32", "--batch-images", "2", "--geo-width", "16",
        "--head-width", "16", "--threads", "1"]


@pytest.fixture
def tiny_bop(scene, tmp_path):
    """A BOP dataset of three photos of the generated object and the learn-texture arguments for it."""
    root = write_tiny_bop(scene, tmp_path / "ds", tmp_path / "poses.json")
    return ["learn-texture", "--dataset", str(root), "--scene-id", "1", "--obj-id", "1", "--poses",
            str(tmp_path / "poses.json"), *TINY]


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "Traceback" not in "\n".join(err)
    return err[-1]


def test_a_damaged_pretrained_checkpoint(tiny_bop, tmp_path, capsys):
    bad = tmp_path / "pretrain.pt"
    bad.write_bytes(b"PK\x03\x04 cut off")
    assert main([*tiny_bop, "--out", str(tmp_path / "out"), "--pretrained", str(bad)]) == 1
    assert _error(capsys).startswith(f"texpose learn-texture: error: {bad}: cannot read the pretrained checkpoint (")
    missing = tmp_path / "nowhere.pt"
    with pytest.raises(DataError, match=rf"^{missing}: pretrained checkpoint not found$"):
        load_pretrained(missing)


def test_resume_from_unusable_checkpoints(tiny_bop, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*tiny_bop, "--out", str(out)]) == 0
    capsys.readouterr()
    # trained on images 0, 1, 2: a run on two of them cannot continue it
    assert main([*tiny_bop, "--out", str(out), "--images", "0,1"]) == 1
    assert _error(capsys) == (f"texpose learn-texture: error: {out / 'texture.pt'}: checkpoint was trained on other "
                              f"images; use another output folder or start over with --no-resume")
    # a texture checkpoint cut off mid-write (a full disk, a copy interrupted)
    data = (out / "texture.pt").read_bytes()
    (out / "texture.pt").write_bytes(data[: len(data) // 2])
    assert main([*tiny_bop, "--out", str(out)]) == 1
    assert _error(capsys).startswith(f"texpose learn-texture: error: {out / 'texture.pt'}: cannot read the texture "
                                     f"checkpoint (")
    # a pretraining of another geometry
    wide = [*tiny_bop[:-len(TINY)], *TINY[:TINY.index("--geo-width")], "--geo-width", "32",
            *TINY[TINY.index("--geo-width") + 2:]]
    assert main([*wide, "--out", str(out)]) == 1
    err = _error(capsys)
    assert err.startswith(f"texpose learn-texture: error: {out / 'pretrain.pt'}: pretrained with another geometry "
                          f"configuration (")
    assert err.endswith("use another output folder or start over with --no-resume")
    # something else under the checkpoint's name
    (out / "pretrain.pt").write_bytes(b"")
    assert main([*tiny_bop, "--out", str(out)]) == 1
    assert f"{out / 'pretrain.pt'}: cannot read the pretraining checkpoint (" in _error(capsys)
