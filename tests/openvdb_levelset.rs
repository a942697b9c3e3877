//! Our mesh level set against OpenVDB's own `createLevelSetFromPolygons`
//! (Debian's python3-openvdb, run with /usr/bin/python3) on the same mesh,
//! voxel size and half-width. Needs Debian's OpenVDB: this test fails, it
//! does not skip, when the binding is missing (`.ci/run` installs it).

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use medzone::tiles::Storage;
use medzone::distance::{mesh_sdf, MeshDistance, SignMode};
use medzone::lattice::GridSpec;
use medzone::geom::Aabb;
use medzone::progress::NoProgress;
use medzone::testmesh::{icosphere, torus, TriMesh};

const SCRIPT: &str = r#"
import sys, numpy as np, pyopenvdb as vdb
d = sys.argv[1]; h = float(sys.argv[2]); hw = float(sys.argv[3])
pts = np.fromfile(d + "/points.f32", dtype="<f4").reshape(-1, 3)
tris = np.fromfile(d + "/tris.i32", dtype="<i4").reshape(-1, 3)
g = vdb.FloatGrid.createLevelSetFromPolygons(pts, triangles=tris, transform=vdb.createLinearTransform(voxelSize=h), halfWidth=hw)
ijk, val = [], []
for it in g.iterOnValues():
    lo, hi = it["min"], it["max"]
    assert lo == hi, "unexpected active tile"
    ijk.append(lo); val.append(it["value"])
np.asarray(ijk, dtype="<i4").tofile(d + "/ijk.i32")
np.asarray(val, dtype="<f4").tofile(d + "/val.f32")
"#;

/// Active voxels of OpenVDB's level set of `mesh`.
fn openvdb_level_set(dir: &Path, mesh: &TriMesh, h: f64, hw: f64) -> HashMap<[i32; 3], f32> {
    let pts: Vec<u8> = mesh.0.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).flat_map(f32::to_le_bytes).collect();
    let tris: Vec<u8> = mesh.1.iter().flat_map(|t| t.map(|i| i as i32)).flat_map(i32::to_le_bytes).collect();
    std::fs::write(dir.join("points.f32"), pts).unwrap();
    std::fs::write(dir.join("tris.i32"), tris).unwrap();
    std::fs::write(dir.join("ls.py"), SCRIPT).unwrap();
    let out = Command::new("/usr/bin/python3")
        .arg(dir.join("ls.py"))
        .arg(dir)
        .arg(h.to_string())
        .arg(hw.to_string())
        .output()
        .expect("running /usr/bin/python3 (Debian's, with python3-openvdb)");
    assert!(out.status.success(), "OpenVDB script failed: {}", String::from_utf8_lossy(&out.stderr));
    let ijk = std::fs::read(dir.join("ijk.i32")).unwrap();
    let val = std::fs::read(dir.join("val.f32")).unwrap();
    let ijk: Vec<i32> = ijk.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap())).collect();
    let val: Vec<f32> = val.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    ijk.chunks_exact(3).zip(val).map(|(c, v)| ([c[0], c[1], c[2]], v)).collect()
}

fn compare(name: &str, mesh: TriMesh, resolution: u32) {
    // OpenVDB sees f32 points: give ours the same rounded mesh.
    let mesh: TriMesh = (mesh.0.iter().map(|p| p.as_vec3().as_dvec3()).collect(), mesh.1);
    let hw = 3.0;
    let bounds = Aabb::from_points(mesh.0.iter().copied());
    let spec = GridSpec::with_resolution(bounds, resolution, 5);
    let md = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
    let (tree, _) = mesh_sdf(&md, &spec, hw, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let mut ours = HashMap::new();
    tree.for_each_active(|c, _, v| {
        ours.insert(c, v);
    });

    let dir = tempfile::tempdir().unwrap();
    let theirs = openvdb_level_set(dir.path(), &mesh, spec.voxel_size, hw);
    let common: Vec<([i32; 3], f32, f32)> =
        ours.iter().filter_map(|(c, &a)| theirs.get(c).map(|&b| (*c, a, b))).collect();
    let union = ours.len() + theirs.len() - common.len();
    let iou = common.len() as f64 / union as f64;
    let h = spec.voxel_size as f32;
    let mut diffs: Vec<f32> = common.iter().map(|(_, a, b)| (a - b).abs() / h).collect();
    diffs.sort_by(f32::total_cmp);
    let median = diffs[diffs.len() / 2];
    let p99 = diffs[diffs.len() * 99 / 100];
    eprintln!(
        "{name}: ours {} theirs {} common {} IoU {iou:.4} median {median:.2e} p99 {p99:.2e} voxel",
        ours.len(),
        theirs.len(),
        common.len()
    );
    // Signs agree away from the surface. Within 5 % of a voxel of it
    // OpenVDB renormalizes and its sign can flip; there ours must agree
    // with the exact winding number instead.
    let mut near = 0;
    for (c, a, b) in &common {
        if (*a < 0.0) == (*b < 0.0) {
            continue;
        }
        assert!(a.abs() < 0.05 * h, "{name}: signs disagree at {c:?}: ours {a}, OpenVDB {b}");
        let w = md.winding_number(spec.world(*c));
        assert_eq!(*a < 0.0, w > 0.5, "{name}: our sign at {c:?} disagrees with the winding number {w}");
        near += 1;
    }
    assert!(near * 1000 <= common.len(), "{name}: {near} near-surface sign flips");
    assert!(iou >= 0.98, "{name}: IoU {iou}");
    assert!(median <= 1e-3, "{name}: median difference {median} voxel");
    assert!(p99 <= 0.1, "{name}: 99th percentile difference {p99} voxel");
}

#[test]
fn icosphere_agrees_with_openvdb() {
    compare("icosphere", icosphere(4), 100);
}

#[test]
fn torus_agrees_with_openvdb() {
    compare("torus", torus(1.0, 0.35, 96, 48), 120);
}
