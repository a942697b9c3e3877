//! Our mesh level set against OpenVDB's own `createLevelSetFromPolygons`
//! (Debian's python3-openvdb, run with /usr/bin/python3) on the same mesh,
//! voxel size and half-width. Needs Debian's OpenVDB: this test fails, it
//! does not skip, when the binding is missing (`.ci/run` installs it).

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use glam::DVec3;
use medzone::distance::{mesh_sdf, MeshDistance, SignMode};
use medzone::geom::Aabb;
use medzone::lattice::GridSpec;
use medzone::progress::NoProgress;
use medzone::testmesh::{icosphere, torus, TriMesh};
use medzone::tiles::Storage;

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
    let common: Vec<([i32; 3], f32, f32)> = ours.iter().filter_map(|(c, &a)| theirs.get(c).map(|&b| (*c, a, b))).collect();
    let union = ours.len() + theirs.len() - common.len();
    let iou = common.len() as f64 / union as f64;
    let h = spec.voxel_size as f32;
    let mut diffs: Vec<f32> = common.iter().map(|(_, a, b)| (a - b).abs() / h).collect();
    diffs.sort_by(f32::total_cmp);
    let median = diffs[diffs.len() / 2];
    let p99 = diffs[diffs.len() * 99 / 100];
    eprintln!("{name}: ours {} theirs {} common {} IoU {iou:.4} median {median:.2e} p99 {p99:.2e} voxel", ours.len(), theirs.len(), common.len());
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

/// A box whose faces lie on lattice planes, as CAD parts' faces often do.
/// The band is OpenVDB's convention, active iff |d| < W·h: voxels exactly
/// W·h from a face are not in it. Ours holds exactly the voxels of the box's
/// closed-form distance below W·h, and every voxel of OpenVDB's own band
/// (which leaves out some at 2√2 voxels from a convex edge, where its band's
/// dilation by face steps does not reach).
#[test]
fn lattice_aligned_faces_keep_openvdbs_band() {
    let h = 0.125; // exact in f32, so both sides see the same planes
    let (lo, hi) = (DVec3::new(-1.0, -0.75, -0.5), DVec3::new(1.25, 0.5, 0.625));
    let corner = |i: usize| DVec3::new(if i & 1 == 0 { lo.x } else { hi.x }, if i & 2 == 0 { lo.y } else { hi.y }, if i & 4 == 0 { lo.z } else { hi.z });
    let points: Vec<DVec3> = (0..8).map(corner).collect();
    // Outward-facing quads of the box, as two triangles each.
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let tris: Vec<[u32; 3]> = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    let mesh: TriMesh = (points, tris);
    let hw = 3.0;
    let spec = GridSpec::with_voxel_size(Aabb::new(lo, hi), h, 5);
    let md = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
    let (tree, _) = mesh_sdf(&md, &spec, hw, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let mut ours = std::collections::BTreeSet::new();
    tree.for_each_active(|c, _, _| {
        ours.insert(c);
    });
    // The box's distance in closed form.
    let (centre, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
    let exact = |p: DVec3| {
        let q = (p - centre).abs() - half;
        q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
    };
    let mut expected = std::collections::BTreeSet::new();
    let (a, b) = (spec.min, spec.max);
    for x in a[0]..=b[0] {
        for y in a[1]..=b[1] {
            for z in a[2]..=b[2] {
                if exact(spec.world([x, y, z])).abs() < hw * h {
                    expected.insert([x, y, z]);
                }
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let theirs: std::collections::BTreeSet<[i32; 3]> = openvdb_level_set(dir.path(), &mesh, h, hw).into_keys().collect();
    assert!(ours == expected, "{} voxels, {} with |d| < W·h; {} of them not ours", ours.len(), expected.len(), expected.difference(&ours).count());
    let missing: Vec<_> = theirs.difference(&ours).take(5).collect();
    assert!(missing.is_empty(), "OpenVDB's band has voxels ours lacks: {missing:?}");
    assert!(theirs.len() * 100 >= ours.len() * 95, "OpenVDB's band {} voxels, ours {}", theirs.len(), ours.len());
}
