//! glTF input: the fixtures of `fixtures/make_gltf.py` (a torus of triangle
//! strips under two nested node transforms in a `.glb`, a mirrored cube of
//! triangle fans in a `.gltf` with an external buffer) give the mesh, Ω and
//! Betti numbers of the same triangles written in world space as OBJ, and
//! bad files give one `error:` line and exit status 2.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use medzone::mesh;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/gltf").join(name)
}

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().expect("spawning medzone")
}

#[test]
fn gltf_meshes_are_their_world_space_obj() {
    for (gltf, obj, triangles) in [("torus.glb", "torus_world.obj", 576), ("cube.gltf", "cube_world.obj", 12)] {
        let a = mesh::load(&fixture(gltf)).unwrap();
        let b = mesh::load(&fixture(obj)).unwrap();
        assert_eq!(a.mesh.triangles.len(), triangles, "{gltf}");
        // The same triangles, corner for corner and in the same order (the
        // OBJ reader numbers vertices by first use, so the numbering differs).
        let corners = |m: &mesh::Mesh| (0..m.triangles.len()).map(|i| m.triangle(i)).collect::<Vec<_>>();
        let (ca, cb) = (corners(&a.mesh), corners(&b.mesh));
        let first = ca.iter().zip(&cb).position(|(x, y)| x != y);
        assert!(ca.len() == cb.len() && first.is_none(), "{gltf}: the triangles differ from {obj}'s, first at {first:?}: {:?}", first.map(|i| (ca[i], cb[i])));
        assert!(a.warnings.is_empty(), "{gltf}: {:?}", a.warnings);
        assert_eq!(a.flipped_components, 0, "{gltf}: the node transforms' winding was not kept");
        assert!(mesh::edge_report(&a.mesh).is_closed_manifold(), "{gltf}");
    }
}

fn report(dir: &Path, input: &Path, name: &str, h: &str) -> serde_json::Value {
    let out = dir.join(format!("{name}.vdb"));
    let rep = dir.join(format!("{name}.json"));
    let o = medzone(&["run", input.to_str().unwrap(), "--voxel-size", h, "-o", out.to_str().unwrap(), "--report", rep.to_str().unwrap(), "-q"], dir);
    assert!(o.status.success(), "{}: {}", input.display(), String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&std::fs::read(rep).unwrap()).unwrap()
}

#[test]
fn gltf_runs_give_the_obj_runs_omega_and_betti_numbers() {
    let dir = tempfile::tempdir().unwrap();
    for (gltf, obj, betti) in [("torus.glb", "torus_world.obj", [1, 1, 0]), ("cube.gltf", "cube_world.obj", [1, 0, 0])] {
        let a = report(dir.path(), &fixture(gltf), "a", "0.1");
        let b = report(dir.path(), &fixture(obj), "b", "0.1");
        let betti_of = |v: &serde_json::Value| [v["b0"].as_u64().unwrap(), v["b1"].as_u64().unwrap(), v["b2"].as_u64().unwrap()];
        assert_eq!(betti_of(&a["domain_betti"]), betti, "{gltf}");
        for k in ["domain_voxels", "domain_betti", "df_active_voxels", "ma_points"] {
            assert_eq!(a[k], b[k], "{gltf}: {k}");
        }
        assert_eq!(betti_of(&a["zones"][0]["betti"]), betti_of(&b["zones"][0]["betti"]), "{gltf}: the zone's Betti numbers");
        // The level sets hold the same values voxel for voxel.
        let df = |p: &str| {
            let f = medzone::vdb::read_file(&dir.path().join(p)).unwrap();
            f.grids.into_iter().find(|g| g.info.name == "df").unwrap().tree.unwrap()
        };
        assert!(df("a.vdb") == df("b.vdb"), "{gltf}: the df grids differ");
    }
}

/// A one-triangle-list glTF with an embedded buffer; `doc` edits the
/// JSON before it is written.
fn gltf_with(dir: &Path, name: &str, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    use base64::Engine as _;
    let pos: Vec<u8> = [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.], [0., 0., 1.]].iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
    let idx: Vec<u8> = [0u16, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3].iter().flat_map(|x| x.to_le_bytes()).collect();
    let mut bin = pos.clone();
    bin.extend(&idx);
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&bin));
    let mut doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 1]},
            {"bufferView": 1, "componentType": 5123, "count": 12, "type": "SCALAR"}
        ],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 24}],
        "buffers": [{"uri": uri, "byteLength": bin.len()}]
    });
    edit(&mut doc);
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
    p
}

#[test]
fn bad_gltf_files_fail_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = gltf_with(d, "good.gltf", |_| {});
    assert_eq!(mesh::load(&good).unwrap().mesh.triangles.len(), 4);
    let mut glb_no_bin = std::fs::read(fixture("torus.glb")).unwrap();
    // Cut the binary chunk off and fix the header's length.
    let json_len = u32::from_le_bytes(glb_no_bin[12..16].try_into().unwrap()) as usize;
    glb_no_bin.truncate(20 + json_len);
    let total = glb_no_bin.len() as u32;
    glb_no_bin[8..12].copy_from_slice(&total.to_le_bytes());
    std::fs::write(d.join("nobin.glb"), &glb_no_bin).unwrap();
    let mut short = glb_no_bin.clone();
    short[8..12].copy_from_slice(&4u32.to_le_bytes());
    std::fs::write(d.join("short.glb"), &short).unwrap();
    let cases: Vec<(PathBuf, &str)> = vec![
        (gltf_with(d, "points.gltf", |j| j["meshes"][0]["primitives"][0]["mode"] = 0.into()), "made of points"),
        (gltf_with(d, "lines.gltf", |j| j["meshes"][0]["primitives"][0]["mode"] = 1.into()), "made of lines"),
        (gltf_with(d, "missing.gltf", |j| j["buffers"][0]["uri"] = "missing.bin".into()), "cannot be read"),
        (gltf_with(d, "short.gltf", |j| j["buffers"][0]["byteLength"] = 4000.into()), "declares 4000 bytes"),
        (gltf_with(d, "view.gltf", |j| j["bufferViews"][1]["byteLength"] = 2.into()), "runs past the end of buffer view"),
        (
            gltf_with(d, "index.gltf", |j| {
                j["accessors"][1]["componentType"] = 5125.into();
                j["accessors"][1]["count"] = 6.into();
            }),
            "index 0 is 131072",
        ),
        (gltf_with(d, "cycle.gltf", |j| j["nodes"] = serde_json::json!([{"mesh": 0, "children": [1]}, {"children": [0]}])), "reached twice"),
        (
            gltf_with(d, "sparse.gltf", |j| {
                j["accessors"][0]["sparse"] = serde_json::json!({"count": 1, "indices": {"bufferView": 1, "componentType": 5123}, "values": {"bufferView": 0}})
            }),
            "sparse",
        ),
        (gltf_with(d, "nomesh.gltf", |j| j["nodes"] = serde_json::json!([{}])), "places no mesh"),
        (d.join("nobin.glb"), "binary chunk"),
        (d.join("short.glb"), "the glb header states a length of 4 bytes"),
        (gltf_with(d, "json.gltf", |j| *j = serde_json::json!({"asset": 3})), "malformed gltf"),
    ];
    for (input, expect) in &cases {
        let out_path = d.join("out.vdb");
        let out = medzone(&["run", input.to_str().unwrap(), "-o", out_path.to_str().unwrap(), "-r", "16"], d);
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(2), "{}: exit code; stderr {err}", input.display());
        assert!(err.starts_with("error:") && err.trim_end().lines().count() == 1, "{}: one-line error, got {err:?}", input.display());
        assert!(err.to_lowercase().contains(expect), "{}: expected {expect:?} in {err:?}", input.display());
        assert!(!out_path.exists(), "{}: an output file was written", input.display());
    }
}

#[test]
fn strips_fans_and_scenes_without_a_default() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // No default scene: every root node; a mesh placed twice (two roots), the second moved.
    let p = gltf_with(d, "two.gltf", |j| {
        j.as_object_mut().unwrap().remove("scene");
        j["nodes"] = serde_json::json!([{"mesh": 0}, {"mesh": 0, "translation": [5, 0, 0]}]);
    });
    let m = mesh::load(&p).unwrap();
    assert_eq!(m.mesh.triangles.len(), 8);
    assert!((m.mesh.bounds().max.x - 6.0).abs() < 1e-12);
    // A strip and a fan of the four corners in order: (0 1 2), (2 1 3) and (0 1 2), (0 2 3).
    for (mode, second) in [(5, [2, 1, 3]), (6, [0, 2, 3])] {
        let p = gltf_with(d, "strip.gltf", |j| {
            j["meshes"][0]["primitives"][0]["mode"] = mode.into();
            j["meshes"][0]["primitives"][0].as_object_mut().unwrap().remove("indices");
        });
        let m = mesh::load(&p).unwrap().mesh;
        let corners = |t: [u32; 3]| t.map(|i| m.vertices[i as usize]);
        let v = |i: usize| [[0., 0., 0.], [1., 0., 0.], [0., 1., 0.], [0., 0., 1.]][i].into();
        assert_eq!(m.triangles.len(), 2, "mode {mode}");
        assert_eq!(corners(m.triangles[0]), [0, 1, 2].map(v), "mode {mode}");
        assert_eq!(corners(m.triangles[1]), second.map(v), "mode {mode}");
    }
}
