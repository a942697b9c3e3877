"""Level sets made by OpenVDB itself, for tests/vdb_input.rs.

    /usr/bin/python3 tests/python/make_level_sets.py DIR H

writes into DIR, with voxel size H (OpenVDB's index-to-world scale, no
translation, so voxel (i, j, k) is the world point (i, j, k)·H as on
medzone's lattice):

- torus.obj: a torus (R = 1, r = 0.4, 48 × 24 quads as triangles), and
  torus.vdb: OpenVDB's `createLevelSetFromPolygons` of the same triangles,
  grid "surface", half-width 3;
- sphere.vdb: `createLevelSetSphere` (radius 0.83, centre (0.1, -0.05, 0.2)),
  grid "sphere";
- torus_rotated.vdb: the torus voxelized on a rotated lattice (an AffineMap
  of a rotation about (1, 1, 1) and voxel size H), grid "surface";
- torus_stretched.vdb: on a lattice with voxels H × 1.5H × 0.75H
  (ScaleMap), grid "surface";
- two.vdb: level sets "a" (the torus) and "b" (the sphere) and a fog volume
  "density"; fog.vdb: the fog volume alone;
- values.json: for torus.vdb and sphere.vdb, the voxels OpenVDB holds ≤ 0
  (leaf voxels and tiles, expanded) within their active bounding boxes
  grown by the half-width, as sorted [i, j, k] lists.
"""

import json
import math
import os
import sys

import numpy as np
import pyopenvdb as vdb


def torus(big=1.0, small=0.4, nu=48, nv=24):
    pts = []
    for i in range(nu):
        u = 2 * math.pi * i / nu
        for j in range(nv):
            v = 2 * math.pi * j / nv
            pts.append(((big + small * math.cos(v)) * math.cos(u), (big + small * math.cos(v)) * math.sin(u), small * math.sin(v)))
    tris = []
    for i in range(nu):
        for j in range(nv):
            a = i * nv + j
            b = ((i + 1) % nu) * nv + j
            c = ((i + 1) % nu) * nv + (j + 1) % nv
            d = i * nv + (j + 1) % nv
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.array(pts, dtype=np.float32), np.array(tris, dtype=np.int32)


def inside_voxels(grid, pad):
    lo, hi = grid.evalActiveVoxelBoundingBox()
    lo = [c - pad for c in lo]
    hi = [c + pad for c in hi]
    shape = [hi[a] - lo[a] + 1 for a in range(3)]
    arr = np.zeros(shape, dtype=np.float32)
    grid.copyToArray(arr, ijk=lo)
    idx = np.argwhere(arr <= 0.0)
    return sorted([int(i + lo[0]), int(j + lo[1]), int(k + lo[2])] for i, j, k in idx)


def rotation(axis, angle):
    x, y, z = axis / np.linalg.norm(axis)
    c, s = math.cos(angle), math.sin(angle)
    return np.array([
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ])


def main():
    out, h = sys.argv[1], float(sys.argv[2])
    pts, tris = torus()
    with open(os.path.join(out, "torus.obj"), "w") as f:
        for p in pts:
            f.write("v %r %r %r\n" % tuple(float(c) for c in p))
        for t in tris:
            f.write("f %d %d %d\n" % tuple(int(i) + 1 for i in t))

    def from_polygons(xform, name="surface"):
        g = vdb.FloatGrid.createLevelSetFromPolygons(pts, triangles=tris, transform=xform, halfWidth=3.0)
        g.name = name
        return g

    ts = from_polygons(vdb.createLinearTransform(voxelSize=h))
    vdb.write(os.path.join(out, "torus.vdb"), grids=[ts])

    sp = vdb.createLevelSetSphere(radius=0.83, center=(0.1, -0.05, 0.2), voxelSize=h, halfWidth=3.0)
    sp.name = "sphere"
    vdb.write(os.path.join(out, "sphere.vdb"), grids=[sp])

    # OpenVDB's matrices act on row vectors: world = (i, j, k, 1) · M.
    m = np.identity(4)
    m[:3, :3] = (rotation(np.array([1.0, 1.0, 1.0]), 0.6) * h).T
    rot = from_polygons(vdb.createLinearTransform(m.tolist()))
    vdb.write(os.path.join(out, "torus_rotated.vdb"), grids=[rot])

    s = np.diag([h, 1.5 * h, 0.75 * h, 1.0])
    st = from_polygons(vdb.createLinearTransform(s.tolist()))
    vdb.write(os.path.join(out, "torus_stretched.vdb"), grids=[st])

    fog = vdb.FloatGrid()
    fog.name = "density"
    fog.gridClass = vdb.GridClass.FOG_VOLUME
    fog.transform = vdb.createLinearTransform(voxelSize=h)
    fog.fill((0, 0, 0), (7, 7, 7), 1.0)
    a = from_polygons(vdb.createLinearTransform(voxelSize=h), "a")
    b = sp.deepCopy()
    b.name = "b"
    vdb.write(os.path.join(out, "two.vdb"), grids=[a, b, fog])
    vdb.write(os.path.join(out, "fog.vdb"), grids=[fog])

    values = {"torus": inside_voxels(ts, 4), "sphere": inside_voxels(sp, 4)}
    with open(os.path.join(out, "values.json"), "w") as f:
        json.dump(values, f)
    print(json.dumps({"rotated_map": rot.transform.typeName, "stretched_map": st.transform.typeName}))


main()
