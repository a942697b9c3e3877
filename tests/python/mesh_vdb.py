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
    faces = [list(t) for t in tris] + [list(q) for q in quads]
    edges = {}
    for f in faces:
        for a, b in zip(f, f[1:] + f[:1]):
            k = (a, b) if a < b else (b, a)
            edges[k] = edges.get(k, 0) + 1
    parent = list(range(len(points)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    used = {v for f in faces for v in f}
    return {
        "vertices": len(points),
        "faces": len(faces),
        "euler": len(used) - len(edges) + len(faces),
        "shells": len({find(v) for v in used}),
        "bad_edges": sum(1 for n in edges.values() if n != 2),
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
