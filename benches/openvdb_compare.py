"""medzone sdf side by side with OpenVDB's mesh-to-level-set on the same mesh.

Run with Debian's interpreter (it has pyopenvdb):
    /usr/bin/python3 benches/openvdb_compare.py MESH.{stl,off} --voxel-size S \
        [--half-width 3] [--runs 3] [--medzone target/release/medzone] [--json OUT]

Times OpenVDB's FloatGrid.createLevelSetFromPolygons (the call alone) and
`medzone sdf` (its distance stage as it reports it, and the whole process),
reports medians and the time ratio, and checks that the two grids agree:
IoU of the active voxel sets, sign agreement and value differences on the
common active voxels (in voxels).
"""
import argparse
import json
import re
import statistics
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyopenvdb as vdb


def load_mesh(path):
    if path.lower().endswith(".off"):
        tokens = []
        with open(path) as f:
            for line in f:
                line = line.split("#")[0].strip()
                if line:
                    tokens.extend(line.split())
        if tokens[0].upper() == "OFF":
            tokens = tokens[1:]
        nv, nf = int(tokens[0]), int(tokens[1])
        v = np.array(tokens[3:3 + 3 * nv], dtype=np.float64).reshape(nv, 3)
        tris, i = [], 3 + 3 * nv
        for _ in range(nf):
            n = int(tokens[i])
            idx = [int(t) for t in tokens[i + 1:i + 1 + n]]
            tris.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, n - 1))
            i += 1 + n
        return v.astype(np.float32), np.array(tris, dtype=np.int32)
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack_from("<I", data, 80)
    if len(data) != 84 + 50 * n:
        sys.exit("only binary STL and OFF are supported here")
    rec = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n, offset=84)
    pts = rec["v"].reshape(-1, 3)
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    return uniq.astype(np.float32), inv.reshape(-1, 3).astype(np.int32)


def active(grid):
    out = {}
    for it in grid.iterOnValues():
        out[it["min"]] = it["value"]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh")
    ap.add_argument("--voxel-size", type=float, required=True)
    ap.add_argument("--half-width", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--medzone", default="target/release/medzone")
    ap.add_argument("--json")
    a = ap.parse_args()

    pts, tris = load_mesh(a.mesh)
    xf = vdb.createLinearTransform(voxelSize=a.voxel_size)
    ov_times = []
    for _ in range(a.runs):
        t = time.perf_counter()
        ref = vdb.FloatGrid.createLevelSetFromPolygons(pts, triangles=tris, transform=xf, halfWidth=a.half_width)
        ov_times.append(time.perf_counter() - t)

    mz_stage, mz_wall = [], []
    with tempfile.TemporaryDirectory() as d:
        out = d + "/df.vdb"
        for _ in range(a.runs):
            t = time.perf_counter()
            res = subprocess.run(
                [a.medzone, "sdf", a.mesh, "-o", out, "--voxel-size", repr(a.voxel_size), "--half-width", str(a.half_width), "--codec", "none"],
                capture_output=True, text=True, check=True)
            mz_wall.append(time.perf_counter() - t)
            mz_stage.append(float(re.search(r"distance ([0-9.]+)s", res.stdout).group(1)))
        ours = active(vdb.read(out, "df"))
    theirs = active(ref)
    common = set(ours) & set(theirs)
    union = len(ours) + len(theirs) - len(common)
    diffs = np.array(sorted(abs(ours[c] - theirs[c]) / a.voxel_size for c in common))
    sign = sum(1 for c in common if (ours[c] < 0) != (theirs[c] < 0))
    result = {
        "mesh": a.mesh,
        "triangles": int(len(tris)),
        "voxel_size": a.voxel_size,
        "half_width": a.half_width,
        "openvdb_seconds_median": statistics.median(ov_times),
        "medzone_distance_seconds_median": statistics.median(mz_stage),
        "medzone_process_seconds_median": statistics.median(mz_wall),
        "time_ratio_openvdb_over_medzone_distance": statistics.median(ov_times) / statistics.median(mz_stage),
        "medzone_active_voxels": len(ours),
        "openvdb_active_voxels": len(theirs),
        "medzone_voxels_per_second": len(ours) / statistics.median(mz_stage),
        "iou": len(common) / union,
        "sign_mismatches": sign,
        "median_diff_voxels": float(np.median(diffs)),
        "p99_diff_voxels": float(diffs[int(len(diffs) * 0.99)]),
        "max_diff_voxels": float(diffs[-1]),
    }
    print(json.dumps(result, indent=2))
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
