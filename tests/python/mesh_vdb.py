"""Mesh grids of medzone outputs with OpenVDB's own mesher and report their topology.

    /usr/bin/python3 tests/python/mesh_vdb.py FILE.vdb [FILE.vdb ...]

For each file, one JSON line: for each level-set grid (`mz`, `df`), the mesh
of `FloatGrid.convertToPolygons(0, 0)` (isovalue 0, adaptivity 0: what
Blender's Volume to Mesh and Houdini's Convert VDB make of it), its Euler
characteristic V - E + F, its shells (connected pieces), and its boundary
and non-manifold edges (an edge not in exactly two faces); and how many
active voxels of `ma` OpenVDB reads as outside `df` or `mz` (value >= 0).
Vertices are taken as the mesher numbers them (it shares a vertex between
the faces around it).
"""

import json
import sys

import numpy as np
import pyopenvdb as vdb


def mesh_topology(grid):
    points, tris, quads = grid.convertToPolygons(0.0, 0.0)
    n = len(points)
    if n == 0:
        return {"vertices": 0, "faces": 0, "euler": 0, "shells": 0, "bad_edges": 0}
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    quads = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    # Every face's edges, undirected, as one key each.
    sides = [np.stack([f[:, k], f[:, (k + 1) % f.shape[1]]], axis=1) for f in (tris, quads) for k in range(f.shape[1])]
    sides = np.concatenate(sides)
    keys = sides.min(axis=1) * n + sides.max(axis=1)
    edges, counts = np.unique(keys, return_counts=True)
    # Shells: union-find over the edges, whole arrays at a time. Each round
    # hooks every root to the least root it shares an edge with, then
    # jumps pointers until each vertex points at its root.
    a, b = edges // n, edges % n
    parent = np.arange(n)
    while True:
        ra, rb = parent[a], parent[b]
        if np.array_equal(ra, rb):
            break
        np.minimum.at(parent, np.maximum(ra, rb), np.minimum(ra, rb))
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    used = np.unique(np.concatenate([tris.ravel(), quads.ravel()]))
    faces = len(tris) + len(quads)
    return {
        "vertices": n,
        "faces": faces,
        "euler": int(len(used) - len(edges) + faces),
        "shells": int(len(np.unique(parent[used]))),
        "bad_edges": int(np.count_nonzero(counts != 2)),
    }


def check(path):
    grids = {g.name: g for g in vdb.readAll(path)[0]}
    out = {"file": path}
    for name in ("mz", "df"):
        if name in grids:
            out[name] = mesh_topology(grids[name])
    if "ma" in grids:
        ma = grids["ma"]
        outside = {name: 0 for name in ("df", "mz") if name in grids}
        acc = {name: grids[name].getConstAccessor() for name in outside}
        for item in ma.iterOnValues():
            if item.count != 1:
                continue
            for name in outside:
                if not acc[name].getValue(item.min) < 0.0:
                    outside[name] += 1
        out["ma_outside"] = outside
    return out


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(check(p)), flush=True)
