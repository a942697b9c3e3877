"""The README's "Real meshes" and Blender tables, measured again.

    /usr/bin/python3 benches/real_meshes.py MEDZONE_BINARY MESH_DIR OUT_DIR [RES]

MESH_DIR holds CGAL's demo meshes (Debian's libcgal-demo,
/usr/share/doc/libcgal-demo/data.tar.gz, data/meshes). For each mesh it
runs `medzone run MESH -r RES --gamma 0.1,0.3,0.6,1` (default RES 128),
meshes every output's `mz` and `df` grids with OpenVDB's own mesher
(tests/python/mesh_vdb.py: what Blender's Volume to Mesh makes of them) and
prints one Markdown row per mesh: Ω's Betti numbers, the zone's at each γ,
OpenVDB's mesh of mz against its mesh of df (shells, χ), and what the
repairs added (voxels, share of the zone, seconds). Needs Debian's
python3-openvdb. A manual trial; tests/mesher_topology.rs checks the same
properties in CI.
"""

import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests", "python"))
import mesh_vdb  # noqa: E402

MESHES = ["rotor_small", "turbine", "knot1", "femur", "fandisk", "armadillo", "3torus", "pinion_small"]
GAMMAS = "0.1,0.3,0.6,1"


def betti(b):
    return "(%d,%d,%d)" % (b["b0"], b["b1"], b["b2"])


def main():
    binary, mesh_dir, out_dir = sys.argv[1:4]
    res = sys.argv[4] if len(sys.argv) > 4 else "128"
    os.makedirs(out_dir, exist_ok=True)
    totals = {"added": 0, "zone": 0, "repair_s": 0.0, "zones_s": 0.0, "n": 0}
    print("| mesh | Betti(Ω) | Betti(MZ) at γ = %s | OpenVDB's mesh of mz / of df (shells, χ) | repairs added (voxels, %% of the zone) | wall |" % GAMMAS.replace(",", " / "))
    print("|---|---|---|---|---|---|")
    for name in MESHES:
        out = os.path.join(out_dir, name + ".vdb")
        report = os.path.join(out_dir, name + ".json")
        t = time.time()
        subprocess.run([binary, "--quiet", "run", os.path.join(mesh_dir, name + ".off"), "-r", res,
                        "--gamma", GAMMAS, "-o", out, "--report", report], check=True)
        wall = time.time() - t
        r = json.load(open(report))
        zones = r["zones"]
        equal = all(z["betti"] == r["domain_betti"] for z in zones)
        meshes = [mesh_vdb.check(z["output"]) for z in zones]
        pairs = {("%d,%d" % (m["mz"]["shells"], m["mz"]["euler"]), "%d,%d" % (m["df"]["shells"], m["df"]["euler"])) for m in meshes}
        added = [z["repairs"]["cavity_voxels"] + z["repairs"]["tunnel_voxels"] + z["repairs"]["joint_voxels"] for z in zones]
        share = [a / max(z["inside_voxels"], 1) for a, z in zip(added, zones)]
        totals["added"] += sum(added)
        totals["zone"] += sum(z["inside_voxels"] for z in zones)
        totals["repair_s"] += sum(z["repairs"]["seconds"] for z in zones)
        totals["zones_s"] += r["stage_seconds"]["zones"]
        totals["n"] += len(zones)
        print("| %s | %s | %s | %s | %s (%s) | %.0f s |" % (
            name, betti(r["domain_betti"]),
            "all equal" if equal else " / ".join(betti(z["betti"]) for z in zones),
            "; ".join("%s / %s" % p for p in sorted(pairs)),
            " / ".join(str(a) for a in added), " / ".join("%.0f %%" % (100 * s) for s in share), wall))
    print()
    print("average per zone: %.0f voxels added, %.1f %% of the zone; repairs %.2f s of %.2f s in the zone stage (%.1f %%)" % (
        totals["added"] / totals["n"], 100 * totals["added"] / totals["zone"],
        totals["repair_s"] / totals["n"], totals["zones_s"] / totals["n"], 100 * totals["repair_s"] / totals["zones_s"]))


if __name__ == "__main__":
    main()
