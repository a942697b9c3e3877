"""Open medzone outputs in Blender, headless, and mesh their `mz` grid.

    blender -b --factory-startup --python-exit-code 1 \
        --python benches/blender_check.py -- OUT.vdb [OUT2.vdb ...] [--grid mz] [--threshold T]

For each file: File > Import > OpenVDB (bpy.ops.object.volume_import), a
Volume to Mesh modifier on the grid (threshold T, default 0, in world
units; adaptivity 0; the grid's own voxels), the evaluated mesh, and one JSON line on stdout with its
vertices, edges, faces, Euler characteristic, shells (connected surface
pieces), boundary and non-manifold edges and the seconds it took. A closed
surface around a solid of Betti numbers (b0, b1, b2) has χ = 2(b0 − b1 + b2)
and b0 + b2 shells, which is what to compare with the run's report.

A manual trial, not part of CI (Blender is not among the test
dependencies); README "Opening the result in Blender" has the figures.
"""

import json
import sys
import time

import bpy


def shells(mesh):
    """Connected pieces of the mesh, by union-find over its edges."""
    parent = list(range(len(mesh.vertices)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for e in mesh.edges:
        a, b = find(e.vertices[0]), find(e.vertices[1])
        if a != b:
            parent[a] = b
    return len({find(i) for i in range(len(parent))})


def edge_faces(mesh):
    """How many faces share each edge."""
    count = {}
    for p in mesh.polygons:
        vs = list(p.vertices)
        for a, b in zip(vs, vs[1:] + vs[:1]):
            k = (a, b) if a < b else (b, a)
            count[k] = count.get(k, 0) + 1
    return count


def check(path, grid, threshold):
    t = time.time()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    d, name = path.rsplit("/", 1) if "/" in path else (".", path)
    bpy.ops.object.volume_import(
        filepath=path, directory=d + "/", files=[{"name": name}], align="WORLD",
        location=(0, 0, 0), use_sequence_detection=False)
    vol = bpy.context.selected_objects[0]
    vol.data.grids.load()
    grids = [g.name for g in vol.data.grids]
    if grid not in grids:
        raise SystemExit(f"{path}: no grid {grid!r} (grids: {grids})")
    mesh_obj = bpy.data.objects.new("mesh", bpy.data.meshes.new("mesh"))
    bpy.context.scene.collection.objects.link(mesh_obj)
    mod = mesh_obj.modifiers.new("v2m", "VOLUME_TO_MESH")
    mod.object = vol
    mod.grid_name = grid
    mod.resolution_mode = "GRID"
    mod.threshold = threshold
    mod.adaptivity = 0.0
    dg = bpy.context.evaluated_depsgraph_get()
    m = mesh_obj.evaluated_get(dg).to_mesh()
    ef = edge_faces(m)
    v, e, f = len(m.vertices), len(m.edges), len(m.polygons)
    return {
        "file": path, "grid": grid, "threshold": threshold, "grids": grids, "vertices": v, "edges": e, "faces": f,
        "euler": v - e + f, "shells": shells(m),
        "boundary_edges": sum(1 for c in ef.values() if c == 1),
        "non_manifold_edges": sum(1 for c in ef.values() if c > 2),
        "seconds": round(time.time() - t, 2),
    }


def main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    grid, threshold = "mz", 0.0
    for flag in ("--grid", "--threshold"):
        if flag in args:
            i = args.index(flag)
            if flag == "--grid":
                grid = args[i + 1]
            else:
                threshold = float(args[i + 1])
            del args[i:i + 2]
    if not args:
        raise SystemExit("usage: blender -b --python benches/blender_check.py -- OUT.vdb ... [--grid mz] [--threshold T]")
    for path in args:
        print("BLENDER_CHECK " + json.dumps(check(path, grid, threshold)), flush=True)


main()
