"""`--executor ray --ray-address` where no Ray head node listens: a clear error within seconds (ray.init
alone retries for minutes), naming the address and how to start a head node; nothing rendered."""
from __future__ import annotations

import importlib.util
import json
import socket
import subprocess
import sys
import time

import pytest

from texpose.render.ray_executor import check_address
from texpose.render.runner import RenderError, run_job
from texpose.render.spec import job_from_dict

if importlib.util.find_spec("ray") is None:
    pytest.skip("Ray is installed by make test (pip install -e '.[dev,ray]')", allow_module_level=True)


def _closed_port() -> int:
    """A loopback port where nothing listens (bound once by the OS, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_cluster_at_the_address_fails_fast(tiny_job, gen_mesh_path, tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    d = tiny_job([{"path": str(gen_mesh_path), "obj_id": 100}])
    job_file = tmp_path / "job.json"
    job_file.write_text(json.dumps(d))
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "texpose.cli", "render", str(job_file), "--executor", "ray",
                        "--ray-address", address, "--no-progress"], capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 30
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.startswith(f"texpose render: error: no Ray cluster at {address} (Connection refused); "), p.stderr
    assert "`ray start --head`" in p.stderr
    # the API: the same error, before the job's set-up (no output folder)
    t0 = time.monotonic()
    with pytest.raises(RenderError, match=rf"no Ray cluster at {address} .*ray start --head"):
        run_job(job_from_dict(d), executor="ray", ray_address=address, progress=False)
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "out").exists()


def test_address_forms():
    port = _closed_port()
    for address in (f"ray://127.0.0.1:{port}", f"[::1]:{port}"):
        with pytest.raises(RenderError, match=r"no Ray cluster at .*ray start --head"):
            check_address(address)
    with pytest.raises(RenderError, match=r"--ray-address headnode: expected HOST:PORT"):
        check_address("headnode")
    with socket.socket() as s:  # something listening: left to ray.init
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        check_address(f"127.0.0.1:{s.getsockname()[1]}")
    check_address("auto")  # Ray's own lookup (RAY_ADDRESS, the cluster this machine runs)
