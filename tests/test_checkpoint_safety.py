"""Checkpoints are data (issue 53): texpose.checkpoint reads a .pt file with weights_only, so a file
whose pickle would run code is refused in one line naming it, and its code never runs; checkpoints
that texpose wrote before it saved plain data (numpy arrays and scalars) still load."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from texpose.checkpoint import load_torch_file, plain
from texpose.data.io import DataError

REPO = Path(__file__).resolve().parents[1]




HOW = ["shell", "python-in-checkpoint", "raw-pickle"]


def assert_refused(e: pytest.ExceptionInfo, path: Path, marker: Path) -> None:
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    assert not marker.exists(), "the checkpoint's code ran"


def test_the_payload_runs_code_when_unpickled_unsafely(tmp_path, write_evil):
    """The test files are real: loaded the old way (weights_only=False) they run their code."""
    marker = tmp_path / "ran"
    torch.load(write_evil(tmp_path / "evil.pt", marker, "shell"), weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize("how", HOW)
def test_load_torch_file_refuses_code(tmp_path, how, write_evil):
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker, how)
    with pytest.raises(DataError) as e:
        load_torch_file(evil, "pose checkpoint")
    assert_refused(e, evil, marker)
    assert "not a texpose pose checkpoint" in str(e.value)
    if how != "raw-pickle":
        assert ("posix.system" if how == "shell" else "exec") in str(e.value)


def test_damaged_and_foreign_files(tmp_path):
    for name, data in (("empty.pt", b""), ("cut.pt", b"PK\x03\x04 cut off"), ("text.pt", b"hello")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DataError, match=rf"^{tmp_path / name}: cannot read the texture checkpoint \(") as e:
            load_torch_file(tmp_path / name, "texture checkpoint")
        assert "\n" not in str(e.value)
    torch.save({"o": np.array([1, "a"], object)}, tmp_path / "objects.pt")  # object arrays hold any object
    with pytest.raises(DataError, match="not a texpose checkpoint .*more than tensors and plain data") as e:
        load_torch_file(tmp_path / "objects.pt", "checkpoint")
    assert "\n" not in str(e.value)
    with pytest.raises(DataError, match=rf"^{tmp_path / 'none.pt'}: checkpoint not found$"):
        load_torch_file(tmp_path / "none.pt", "checkpoint")


def test_old_numpy_data_loads_and_plain_removes_it(tmp_path):
    old = {"active": np.array([True, False]), "residual": np.array([np.nan, 0.5]), "dropped": {np.int64(1): "why"},
           "diameter": np.float64(108.9), "n": np.int32(3), "frame": (np.float32(1.5),), "w": torch.ones(2)}
    torch.save(old, tmp_path / "old.pt")
    st = load_torch_file(tmp_path / "old.pt", "checkpoint")
    assert st["active"].tolist() == [True, False] and st["dropped"] == {1: "why"} and st["diameter"] == 108.9
    p = plain(old)
    assert p["active"] == [True, False] and np.isnan(p["residual"][0]) and type(p["diameter"]) is float
    assert type(next(iter(p["dropped"]))) is int and p["frame"] == (1.5,) and p["w"] is old["w"]
    torch.save(p, tmp_path / "new.pt")
    torch.load(tmp_path / "new.pt", weights_only=True)  # plain data: no numpy global needed


def test_the_held_out_benchmark_reads_checkpoints_as_data(tmp_path, write_evil):
    spec = importlib.util.spec_from_file_location("pose_heldout", REPO / "benchmarks" / "pose_heldout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker, "shell")
    with pytest.raises(DataError) as e:
        mod.variants(evil)
    assert_refused(e, evil, marker)
