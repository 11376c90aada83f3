"""An --out that cannot be written (an existing file given as the output folder, a folder under a file, a
folder where a file is to be written) and OSErrors on the user's paths: one line naming the path, no
traceback, before any work is done."""
import errno
import subprocess
import sys

import pytest

from texpose.cli import main, os_error_message
from texpose.data.io import DataError, ensure_dir, write_json

# each command with the arguments it requires besides --out; none reaches its work (reading the
# dataset, training), so the paths need not exist
COMMANDS = {
    "gt-masks": ["--dataset", "DS", "--scene-id", "2"],
    "render": ["--models", "M", "--poses", "P.json", "--cameras", "C.json"],
    "learn-texture": ["--dataset", "DS", "--scene-id", "2", "--obj-id", "1", "--poses", "P.json"],
    "train-pose": ["--dataset", "DS", "--obj-ids", "1"],
    "predict": ["--checkpoint", "CK.pt", "--dataset", "DS", "--scene-id", "2"],
    "selfsup": ["--dataset", "DS", "--scene-id", "2", "--obj-ids", "1", "--train-images", "1",
                "--test-images", "2"],
    "overlay": ["--dataset", "DS", "--results", "R.csv", "--scene-id", "2"],
}


@pytest.fixture
def a_file(tmp_path):
    f = tmp_path / "existing.txt"
    f.write_text("not a folder\n")
    return f


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_out_an_existing_file(command, a_file, capsys):
    assert main([command, *COMMANDS[command], "--out", str(a_file)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"texpose {command}: error: --out {a_file}: is an existing file, not a folder; give a folder " \
                  f"(it is created)"
    assert a_file.read_text() == "not a folder\n"


@pytest.mark.parametrize("command", ["gt-masks", "render", "train-pose"])
def test_out_below_an_existing_file(command, a_file, capsys):
    out = a_file / "sub" / "run"
    assert main([command, *COMMANDS[command], "--out", str(out)]) == 1
    assert capsys.readouterr().err.strip() == f"texpose {command}: error: --out {out}: {a_file} is a file, not a folder"


def test_eval_out_is_a_file_to_write(lmo_root, tmp_path, a_file, capsys):
    """eval's --out is the metrics JSON: an existing file is overwritten; a folder, or a path below a file,
    is refused before the evaluation."""
    res = tmp_path / "r.csv"
    res.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,1,1 0 0 0 1 0 0 0 1,0 0 500,1\n")
    base = ["eval", "--dataset", str(lmo_root), "--results", str(res), "--images", "3"]
    assert main([*base, "--out", str(tmp_path)]) == 1
    assert capsys.readouterr().err.strip() == (f"texpose eval: error: --out {tmp_path}: is a folder; give the path "
                                               f"of the file to write")
    assert main([*base, "--out", str(a_file / "m.json")]) == 1
    assert f"--out {a_file / 'm.json'}: {a_file} is a file, not a folder" in capsys.readouterr().err
    assert main([*base, "--out", str(a_file)]) == 0
    assert a_file.read_text().startswith("{")


def test_an_oserror_on_a_users_path_is_one_line(lmo_root, tmp_path):
    """An OSError inside a command (a file name too long for the file system) names the argument and the
    failing path, in a subprocess: the real exit code and stderr, no traceback."""
    out = tmp_path / ("x" * 300) / "masks"
    p = subprocess.run([sys.executable, "-m", "texpose.cli", "gt-masks", "--dataset", str(lmo_root), "--scene-id",
                        "2", "--images", "3", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stderr.startswith(f"texpose gt-masks: error: --out {out}: File name too long ({out.parent})")


def test_os_error_message_names_the_argument():
    given = [("--dataset", "/data/lmo"), ("--out", "runs/a"), ("--images", "3,8")]
    e = IsADirectoryError(errno.EISDIR, "Is a directory", "runs/.a.x1.tmp", None, "runs/a")
    assert os_error_message(e, given) == "--out runs/a: Is a directory"
    e = PermissionError(errno.EACCES, "Permission denied", "runs/a/logs/x.log")
    assert os_error_message(e, given) == "--out runs/a: Permission denied (runs/a/logs/x.log)"
    e = OSError(errno.ENAMETOOLONG, "File name too long", "/data")
    assert os_error_message(e, given) == "--dataset /data/lmo: File name too long (/data)"
    e = PermissionError(errno.EACCES, "Permission denied", "/elsewhere/f")
    assert os_error_message(e, given) == "/elsewhere/f: Permission denied"


def test_io_names_the_file_in_the_way(a_file, tmp_path):
    """The same for callers of the API: a DataError naming the file where a folder has to be."""
    with pytest.raises(DataError, match=rf"^{a_file}: is a file, not a folder \(needed for {a_file / 'sub'}\)$"):
        write_json(a_file / "sub" / "m.json", {})
    with pytest.raises(DataError, match=rf"^{a_file}: is a file, not a folder$"):
        ensure_dir(a_file)
    with pytest.raises(DataError, match=rf"^{tmp_path}: is a folder; a file of this name is to be written$"):
        write_json(tmp_path, {})
    assert ensure_dir(tmp_path / "new" / "deep").is_dir()
