"""medzone sdf side by side with OpenVDB's mesh-to-level-set on the same mesh.

Run with Debian's interpreter (it has pyopenvdb):
    /usr/bin/python3 benches/openvdb_compare.py MESH [MESH ...] --voxel-size S[,S...] \
        [--subdivide K] [--mesh-resolution R] [--half-width 3] [--runs 3] \
        [--medzone target/release/medzone] [--json OUT.jsonl] [--markdown OUT.md]

MESH is a binary STL or OFF file, or `builtin:NAME`: a builtin solid is first
polygonized by `medzone mesh builtin:NAME --resolution R` into a temporary
binary STL (R = --mesh-resolution, default 128) and both tools get that STL.
`--subdivide K` splits every triangle of the mesh files (not of the builtins,
whose size --mesh-resolution sets) 4-way at its edge midpoints K times: the
surface is exactly the same, with 4^K times the triangles (refined_elephant,
88,928 triangles, becomes 355,712 with K = 1). The subdivided mesh is written
to a temporary binary STL, so both tools see the same float32 vertices.
Every mesh is run at every voxel size (a comma-separated list).

For each (mesh, voxel size) it times OpenVDB's
FloatGrid.createLevelSetFromPolygons (the call alone) and `medzone sdf` (its
distance stage as it reports it, its read and index stages (reading the mesh,
then building its BVH and normals), and the whole process), each --runs times, reports medians and the time
ratio, and checks that the two grids agree: IoU of the active voxel sets,
sign agreement and value differences on the common active voxels (in voxels).
Where they disagree is reported too: the largest |value| (in voxels) at a
sign mismatch (near 0: a voxel on the surface) and the smallest |value| of
the voxels active in only one grid (near the half-width: the band's outer
edge, where exact and OpenVDB's distances round differently).
One JSON object per (mesh, voxel size) is printed, appended to --json as a
line, and a markdown table of all of them goes to stdout (and --markdown).
"""
import argparse
import json
import os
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
    """(vertices float32 (n, 3), triangles int32 (m, 3)) of a binary STL or OFF file."""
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


def subdivide(pts, tris):
    """One 4-way midpoint subdivision: every triangle (a, b, c) becomes
    (a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca), with one shared
    midpoint per edge (so a closed manifold stays one) and the orientation
    kept. The midpoints lie on the old triangles: the surface is unchanged."""
    m = len(tris)
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    uniq, inv = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = ((pts[uniq[:, 0]].astype(np.float64) + pts[uniq[:, 1]]) * 0.5).astype(np.float32)
    base = len(pts)
    ab, bc, ca = (base + inv[k * m:(k + 1) * m] for k in range(3))
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    new = np.concatenate([
        np.stack([a, ab, ca], axis=1),
        np.stack([ab, b, bc], axis=1),
        np.stack([ca, bc, c], axis=1),
        np.stack([ab, bc, ca], axis=1),
    ]).astype(np.int32)
    return np.concatenate([pts, mid]), new


def write_stl(path, pts, tris):
    """Binary STL (float32 vertices, exactly the ones OpenVDB gets)."""
    rec = np.zeros(len(tris), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["v"] = pts[tris]
    e1 = rec["v"][:, 1].astype(np.float64) - rec["v"][:, 0]
    e2 = rec["v"][:, 2].astype(np.float64) - rec["v"][:, 0]
    nrm = np.cross(e1, e2)
    rec["n"] = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    with open(path, "wb") as f:
        f.write(b"binary STL written by benches/openvdb_compare.py".ljust(80, b" "))
        f.write(struct.pack("<I", len(tris)))
        f.write(rec.tobytes())


def active(grid):
    """Active voxels of a float grid as (sorted int64 keys, float32 values).
    Active tiles, if any, are expanded voxel by voxel."""
    coords, values = [], []
    for it in grid.iterOnValues():
        if it["count"] == 1:
            coords.append(it["min"])
            values.append(it["value"])
        else:
            lo, hi = it["min"], it["max"]
            for x in range(lo[0], hi[0] + 1):
                for y in range(lo[1], hi[1] + 1):
                    for z in range(lo[2], hi[2] + 1):
                        coords.append((x, y, z))
                        values.append(it["value"])
    c = np.array(coords, dtype=np.int64).reshape(-1, 3) + (1 << 20)
    keys = (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]
    order = np.argsort(keys)
    return keys[order], np.array(values, dtype=np.float32)[order]


def prepare(spec, a, tmp):
    """(label, path medzone reads, vertices, triangles) of one MESH argument."""
    if spec.startswith("builtin:"):
        path = os.path.join(tmp, spec.split(":", 1)[1] + ".stl")
        subprocess.run([a.medzone, "mesh", spec, "-o", path, "--resolution", str(a.mesh_resolution), "-q"], check=True)
        pts, tris = load_mesh(path)
        return f"{spec} (STL, mesh resolution {a.mesh_resolution})", path, pts, tris
    pts, tris = load_mesh(spec)
    label = os.path.basename(spec)
    if a.subdivide == 0:
        return label, spec, pts, tris
    for _ in range(a.subdivide):
        pts, tris = subdivide(pts, tris)
    path = os.path.join(tmp, os.path.splitext(label)[0] + f"_sub{a.subdivide}.stl")
    write_stl(path, pts, tris)
    return f"{label} subdivided {a.subdivide}x", path, pts, tris


def compare(spec, label, path, pts, tris, voxel_size, a, tmp):
    xf = vdb.createLinearTransform(voxelSize=voxel_size)
    ov_times = []
    for _ in range(a.runs):
        t = time.perf_counter()
        ref = vdb.FloatGrid.createLevelSetFromPolygons(pts, triangles=tris, transform=xf, halfWidth=a.half_width)
        ov_times.append(time.perf_counter() - t)

    mz_stage, mz_read, mz_wall = [], [], []
    out = os.path.join(tmp, "df.vdb")
    for _ in range(a.runs):
        t = time.perf_counter()
        res = subprocess.run(
            [a.medzone, "sdf", path, "-o", out, "--voxel-size", repr(voxel_size), "--half-width", str(a.half_width), "--codec", "none"],
            capture_output=True, text=True, check=True)
        mz_wall.append(time.perf_counter() - t)
        mz_stage.append(float(re.search(r"distance ([0-9.]+)s", res.stdout).group(1)))
        # Reading the mesh and building its BVH ("read" and "index").
        mz_read.append(sum(float(re.search(rf"{k} ([0-9.]+)s", res.stdout).group(1)) for k in ("read", "index")))
    ok, ov = active(vdb.read(out, "df"))
    tk, tv = active(ref)
    del ref
    common, io, it = np.intersect1d(ok, tk, assume_unique=True, return_indices=True)
    union = len(ok) + len(tk) - len(common)
    diffs = np.sort(np.abs(ov[io].astype(np.float64) - tv[it]) / voxel_size)
    flip = (ov[io] < 0) != (tv[it] < 0)
    sign = int(np.count_nonzero(flip))
    # Where the two disagree: a sign flip at |value| ≈ 0 is a voxel on the
    # surface; voxels active in one grid only at |value| ≈ half-width are
    # the band's outer edge.
    flip_depth = np.minimum(np.abs(ov[io][flip]), np.abs(tv[it][flip])) / voxel_size
    only_ours = np.abs(np.delete(ov, io)) / voxel_size
    only_theirs = np.abs(np.delete(tv, it)) / voxel_size
    med = statistics.median
    return {
        "mesh": label,
        "source": spec,
        "subdivisions": 0 if spec.startswith("builtin:") else a.subdivide,
        "mesh_resolution": a.mesh_resolution if spec.startswith("builtin:") else None,
        "triangles": int(len(tris)),
        "voxel_size": voxel_size,
        "half_width": a.half_width,
        "runs": a.runs,
        "openvdb_seconds": ov_times,
        "medzone_distance_seconds": mz_stage,
        "medzone_read_seconds": mz_read,
        "medzone_process_seconds": mz_wall,
        "openvdb_seconds_median": med(ov_times),
        "medzone_distance_seconds_median": med(mz_stage),
        "medzone_read_seconds_median": med(mz_read),
        "medzone_process_seconds_median": med(mz_wall),
        "time_ratio_openvdb_over_medzone_distance": med(ov_times) / med(mz_stage),
        "time_ratio_openvdb_over_medzone_read_plus_distance": med(ov_times) / (med(mz_read) + med(mz_stage)),
        "medzone_active_voxels": int(len(ok)),
        "openvdb_active_voxels": int(len(tk)),
        "medzone_voxels_per_second": len(ok) / med(mz_stage),
        "iou": len(common) / union,
        "sign_mismatches": sign,
        "sign_mismatch_max_depth_voxels": float(flip_depth.max()) if sign else 0.0,
        "only_medzone_voxels": int(len(only_ours)),
        "only_medzone_min_abs_voxels": float(only_ours.min()) if len(only_ours) else None,
        "only_openvdb_voxels": int(len(only_theirs)),
        "only_openvdb_min_abs_voxels": float(only_theirs.min()) if len(only_theirs) else None,
        "median_diff_voxels": float(np.median(diffs)),
        "p99_diff_voxels": float(diffs[int(len(diffs) * 0.99)]),
        "max_diff_voxels": float(diffs[-1]),
        "loadavg_1min_at_end": os.getloadavg()[0],
    }


def fmt_v(x):
    return "—" if x is None else f"{x:.2f}"


def markdown(results):
    rows = [
        "| mesh | triangles | voxel size | active voxels (medzone / OpenVDB) | OpenVDB | medzone distance | medzone read+distance | ratio (distance) | ratio (read+distance) | IoU | one-grid-only voxels: min abs value | sign mismatches (max depth) | p99 diff | max diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        rows.append(
            f"| {r['mesh']} | {r['triangles']:,} | {r['voxel_size']:g} | {r['medzone_active_voxels']:,} / {r['openvdb_active_voxels']:,} "
            f"| {r['openvdb_seconds_median']:.2f} s | {r['medzone_distance_seconds_median']:.2f} s "
            f"| {r['medzone_read_seconds_median'] + r['medzone_distance_seconds_median']:.2f} s "
            f"| {r['time_ratio_openvdb_over_medzone_distance']:.2f}x | {r['time_ratio_openvdb_over_medzone_read_plus_distance']:.2f}x "
            f"| {r['iou']:.4f} | {fmt_v(r['only_medzone_min_abs_voxels'])} / {fmt_v(r['only_openvdb_min_abs_voxels'])} "
            f"| {r['sign_mismatches']:,} ({r['sign_mismatch_max_depth_voxels']:.3f} vox) "
            f"| {r['p99_diff_voxels']:.3f} vox | {r['max_diff_voxels']:.3f} vox |")
    return "\n".join(rows) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh", nargs="+", help="binary STL or OFF file, or builtin:NAME")
    ap.add_argument("--voxel-size", required=True, help="one voxel size or a comma-separated list")
    ap.add_argument("--half-width", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--subdivide", type=int, default=0, help="4-way midpoint subdivisions of the mesh files")
    ap.add_argument("--mesh-resolution", type=int, default=128, help="`medzone mesh --resolution` for builtins")
    ap.add_argument("--medzone", default="target/release/medzone")
    ap.add_argument("--json", help="append one JSON line per (mesh, voxel size)")
    ap.add_argument("--markdown", help="also write the markdown table here")
    a = ap.parse_args()
    sizes = [float(s) for s in a.voxel_size.split(",")]

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in a.mesh:
            label, path, pts, tris = prepare(spec, a, tmp)
            print(f"{label}: {len(tris):,} triangles, {len(pts):,} vertices", file=sys.stderr)
            for s in sizes:
                r = compare(spec, label, path, pts, tris, s, a, tmp)
                print(json.dumps(r, indent=2))
                if a.json:
                    with open(a.json, "a") as f:
                        f.write(json.dumps(r) + "\n")
                results.append(r)
    table = markdown(results)
    print(table)
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(table)


if __name__ == "__main__":
    main()
