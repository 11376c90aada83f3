"""Child process that runs xatlas (it segfaults on some meshes; the parent survives).

Usage: python _xatlas_child.py IN.npz OUT.npz
IN holds V (N, 3) float32, F (M, 3) uint32, N (N, 3) float32 or empty, and
options as scalars. Runs as a plain script (imports only numpy and xatlas) so the
start-up stays short.
"""
import os
import signal
import sys

import numpy as np


def main(src: str, dst: str) -> None:
    d = np.load(src)
    if int(d["crash"]):  # test hook: behave like the xatlas segfault
        os.kill(os.getpid(), signal.SIGSEGV)
    import xatlas

    atlas = xatlas.Atlas()
    normals = d["N"] if d["N"].size else None
    atlas.add_mesh(d["V"], d["F"], normals)
    co, po = xatlas.ChartOptions(), xatlas.PackOptions()
    if float(d["max_chart_area"]) > 0:
        co.max_chart_area = float(d["max_chart_area"])
    co.max_cost = float(d["max_cost"])
    po.resolution = int(d["resolution"])
    po.padding = int(d["padding"])
    po.bilinear = True
    po.blockAlign = bool(d["block_align"])
    atlas.generate(chart_options=co, pack_options=po)
    vmapping, indices, uvs = atlas[0]
    np.savez(dst, vmapping=np.asarray(vmapping, np.int64), indices=np.asarray(indices, np.int64),
             uvs=np.asarray(uvs, np.float64), width=atlas.width, height=atlas.height,
             atlas_count=atlas.atlas_count, chart_count=atlas.chart_count,
             utilization=float(np.atleast_1d(atlas.utilization)[0]))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
