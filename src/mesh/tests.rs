use super::stl::{STL_HEADER, STL_RECORD};
use super::*;
use std::f64::consts::PI;

/// Unit cube, quads counter-clockwise from outside.
const CUBE_V: [[f64; 3]; 8] = [[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.], [0., 0., 1.], [1., 0., 1.], [1., 1., 1.], [0., 1., 1.]];
const CUBE_F: [[u32; 4]; 6] = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [3, 7, 6, 2], [0, 4, 7, 3], [1, 2, 6, 5]];

fn cube_mesh() -> Mesh {
    Mesh {
        vertices: CUBE_V.iter().map(|&p| DVec3::from(p)).collect(),
        triangles: CUBE_F.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect(),
    }
}

fn euler(m: &Mesh) -> i64 {
    m.vertices.len() as i64 - edge_report(m).edges as i64 + m.triangles.len() as i64
}

fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.path().join(name);
    fs::write(&path, bytes).unwrap();
    path
}

fn load_bytes(name: &str, bytes: &[u8]) -> Result<LoadedMesh, MeshError> {
    let dir = tempfile::tempdir().unwrap();
    load(&write(&dir, name, bytes))
}

fn assert_cube(loaded: &LoadedMesh, format: MeshFormat) {
    assert_eq!(loaded.format, format);
    assert_eq!(loaded.mesh.vertices.len(), 8);
    assert_eq!(loaded.mesh.triangles.len(), 12);
    assert!(edge_report(&loaded.mesh).is_closed_manifold());
    assert!((loaded.mesh.signed_volume() - 1.0).abs() < 1e-12);
    assert_eq!(loaded.dropped_degenerate, 0);
    assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
}

fn cube_stl() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.stl");
    write_stl(&cube_mesh(), &path).unwrap();
    fs::read(path).unwrap()
}

fn cube_off() -> String {
    let mut s = String::from("OFF\n# a unit cube\n8 6 12\n");
    for p in CUBE_V {
        s += &format!("{} {} {}\n", p[0], p[1], p[2]);
    }
    for q in CUBE_F {
        s += &format!("4 {} {} {} {}  # quad\n", q[0], q[1], q[2], q[3]);
    }
    s
}

fn cube_obj() -> String {
    // Two objects sharing vertices; the second uses relative indices.
    let mut s = String::from("mtllib missing.mtl\n");
    for p in CUBE_V {
        s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
    }
    s += "vn 0 0 1\no first\nusemtl red\n";
    for q in &CUBE_F[..3] {
        s += &format!("f {}//1 {}//1 {}//1 {}//1\n", q[0] + 1, q[1] + 1, q[2] + 1, q[3] + 1);
    }
    s += "o second\n";
    for q in &CUBE_F[3..] {
        s += &format!("f {} {} {} {}\n", q[0] as i64 - 8, q[1] as i64 - 8, q[2] as i64 - 8, q[3] as i64 - 8);
    }
    s
}

fn cube_ply_ascii() -> String {
    let mut s = String::from(
        "ply\nformat ascii 1.0\ncomment unit cube\nelement vertex 8\nproperty float x\nproperty float y\n\
         property float z\nproperty uchar red\nelement face 6\nproperty list uchar int vertex_indices\n\
         element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n",
    );
    for p in CUBE_V {
        s += &format!("{} {} {} 255\n", p[0], p[1], p[2]);
    }
    for q in CUBE_F {
        s += &format!("4 {} {} {} {}\n", q[0], q[1], q[2], q[3]);
    }
    s + "0 1\n"
}

/// Binary PLY with double coordinates and a `vertex_index` uint list.
fn cube_ply_binary(big_endian: bool) -> Vec<u8> {
    let order = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
    let mut b = format!(
        "ply\nformat {order} 1.0\nelement vertex 8\nproperty double x\nproperty double y\nproperty double z\n\
         element face 6\nproperty uchar flags\nproperty list ushort uint vertex_index\nend_header\n"
    )
    .into_bytes();
    for p in CUBE_V {
        for c in p {
            b.extend(if big_endian { c.to_be_bytes() } else { c.to_le_bytes() });
        }
    }
    for q in CUBE_F {
        b.push(7);
        b.extend(if big_endian { 4u16.to_be_bytes() } else { 4u16.to_le_bytes() });
        for i in q {
            b.extend(if big_endian { i.to_be_bytes() } else { i.to_le_bytes() });
        }
    }
    b
}

const TETRA_ASCII_STL: &str = "solid tetra\n\
    facet normal 0 0 0\n outer loop\n  vertex 1 0 0\n  vertex 0 1 0\n  vertex 0 0 1\n endloop\nendfacet\n\
    facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 0 0 1\n  vertex 0 1 0\n endloop\nendfacet\n\
    facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 0 1\n endloop\nendfacet\n\
    facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 0 1 0\n  vertex 1 0 0\n endloop\nendfacet\n\
    endsolid tetra\n";

#[test]
fn folds_are_found() {
    // A closed tetrahedron has none; pushing one vertex through the
    // opposite face folds the three triangles around it back.
    let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z];
    let t = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let mut m = Mesh { vertices: v, triangles: t };
    assert_eq!(folded_edges(&m), 0);
    let sphere = polygonize(&|p: DVec3| p.length() - 1.0, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.1);
    assert_eq!(folded_edges(&sphere), 0);
    m.vertices[3] = DVec3::new(0.25, 0.25, -0.001);
    assert!(folded_edges(&m) >= 1);
}

#[test]
fn stl_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cube.stl");
    write_stl(&cube_mesh(), &path).unwrap();
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1, "only the STL, no temporary");
    let loaded = load(&path).unwrap();
    assert_cube(&loaded, MeshFormat::Stl);
    let corners = |m: &Mesh| (0..m.triangles.len()).map(|i| m.triangle(i)).collect::<Vec<_>>();
    assert_eq!(corners(&loaded.mesh), corners(&cube_mesh()));
    // A loaded mesh (vertices in first-use order) survives exactly.
    write_stl(&loaded.mesh, &path).unwrap();
    assert_eq!(load(&path).unwrap().mesh, loaded.mesh);
}

#[test]
fn ascii_stl_is_welded() {
    let loaded = load_bytes("t.STL", TETRA_ASCII_STL.as_bytes()).unwrap();
    assert_eq!(loaded.mesh.vertices.len(), 4);
    assert_eq!(loaded.mesh.triangles.len(), 4);
    assert!(edge_report(&loaded.mesh).is_closed_manifold());
    assert!((loaded.mesh.signed_volume() - 1.0 / 6.0).abs() < 1e-12);
    assert!(loaded.warnings.is_empty());
    // A bare "solid" line and -0.0 coordinates (welded with 0.0) also work.
    let text = TETRA_ASCII_STL.replacen("solid tetra", "solid", 1).replacen("vertex 0 0 0", "vertex -0 0 -0", 2);
    let loaded = load_bytes("t.stl", text.as_bytes()).unwrap();
    assert_eq!(loaded.mesh.vertices.len(), 4);
    assert!(edge_report(&loaded.mesh).is_closed_manifold());
}

#[test]
fn binary_stl_with_solid_header() {
    let mut bytes = cube_stl();
    bytes[..12].copy_from_slice(b"solid cube\n ");
    assert_cube(&load_bytes("c.stl", &bytes).unwrap(), MeshFormat::Stl);
    // Trailing bytes are ignored with a warning.
    bytes.extend([0; 7]);
    let loaded = load_bytes("c.stl", &bytes).unwrap();
    assert_eq!(loaded.mesh.triangles.len(), 12);
    assert_eq!(loaded.warnings, ["ignored 7 bytes after the last of 12 triangles"]);
}

#[test]
fn obj_objects_are_merged() {
    assert_cube(&load_bytes("c.Obj", cube_obj().as_bytes()).unwrap(), MeshFormat::Obj);
}

#[test]
fn ply_ascii_and_binary() {
    assert_cube(&load_bytes("c.ply", cube_ply_ascii().as_bytes()).unwrap(), MeshFormat::Ply);
    assert_cube(&load_bytes("c.ply", &cube_ply_binary(false)).unwrap(), MeshFormat::Ply);
    assert_cube(&load_bytes("c.PLY", &cube_ply_binary(true)).unwrap(), MeshFormat::Ply);
}

#[test]
fn off_variants() {
    assert_cube(&load_bytes("c.off", cube_off().as_bytes()).unwrap(), MeshFormat::Off);
    let headerless = cube_off().replacen("OFF\n", "", 1);
    assert_cube(&load_bytes("c.off", headerless.as_bytes()).unwrap(), MeshFormat::Off);
    let one_line = cube_off().replacen("OFF\n# a unit cube\n8 6 12", "COFF 8 6 0", 1).replace(" 0\n", " 0 1 0 0 1\n");
    assert_cube(&load_bytes("c.off", one_line.as_bytes()).unwrap(), MeshFormat::Off);
}

#[test]
fn degenerate_and_open_meshes_warn() {
    let text = "OFF\n5 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n2 0 0\n\
                3 1 2 3\n3 0 3 2\n3 0 1 3\n3 0 2 1\n3 0 1 4\n";
    let loaded = load_bytes("d.off", text.as_bytes()).unwrap();
    assert_eq!(loaded.dropped_degenerate, 1);
    assert_eq!(loaded.mesh.triangles.len(), 4);
    assert_eq!(loaded.warnings, ["dropped 1 degenerate triangles (zero area or a repeated vertex)"]);

    let text = "OFF\n4 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 0 3\n2 0 1\n";
    let loaded = load_bytes("o.off", text.as_bytes()).unwrap();
    assert_eq!(loaded.dropped_degenerate, 2);
    assert_eq!(
        loaded.warnings[1],
        "mesh is not closed: 3 boundary edges, 0 non-manifold edges; the sign will use the magnitude of the generalized winding number, whatever the orientation"
    );
}

#[test]
fn duplicates_are_dropped_and_counted_with_degenerate_ones() {
    let tetra = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    let once = load_bytes("t.off", tetra.as_bytes()).unwrap();
    // Copies in the same order, rotated and reversed, and a degenerate one.
    let faces = "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n3 2 1 0\n3 3 0 1\n3 3 2 1\n3 1 1 2\n";
    let text = format!("OFF\n4 15 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n{faces}{}", &faces[..faces.len() - 8]);
    let loaded = load_bytes("d.off", text.as_bytes()).unwrap();
    assert_eq!(loaded.mesh, once.mesh, "the first of each set of corners stays, in its place");
    assert_eq!((loaded.dropped_degenerate, loaded.dropped_duplicate), (1, 10));
    assert_eq!(loaded.warnings, ["dropped 1 degenerate and 10 duplicate triangles (zero area or a repeated vertex; the same corners as an earlier one)"]);
    let only = format!("OFF\n4 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n{}3 1 3 2\n", &faces[..32]);
    let loaded = load_bytes("d.off", only.as_bytes()).unwrap();
    assert_eq!(loaded.warnings, ["dropped 1 duplicate triangles (the same corners as an earlier one)"]);
}

#[test]
fn large_polygons_are_triangulated_in_linear_time() {
    // Small polygons: the fan, as before and as other tools cut them.
    let mut out = Vec::new();
    triangulate_polygon(&[0, 1, 2, 3, 4], &mut out);
    assert_eq!(out, [[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    // A regular polygon of n corners: n − 2 triangles, all facing the
    // polygon's way, covering its area once, and (unlike a fan, whose
    // slivers reach across it: n·2 in total) of total perimeter
    // O(log n) times the polygon's.
    for n in [17usize, 18, 100, 1001, 65_536] {
        let ring: Vec<u32> = (0..n as u32).collect();
        let at = |i: u32| {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            DVec3::new(a.cos(), a.sin(), 0.0)
        };
        out.clear();
        triangulate_polygon(&ring, &mut out);
        assert_eq!(out.len(), n - 2);
        let mut used = vec![0usize; n];
        let (mut area, mut perimeter) = (0.0, 0.0);
        for t in &out {
            let [a, b, c] = t.map(at);
            let z = (b - a).cross(c - a).z;
            assert!(z > 0.0, "{n}: {t:?} faces the other way");
            area += z / 2.0;
            perimeter += (b - a).length() + (c - b).length() + (a - c).length();
            t.iter().for_each(|&i| used[i as usize] += 1);
        }
        assert!(used.iter().all(|&u| u > 0));
        let polygon_area = n as f64 / 2.0 * (std::f64::consts::TAU / n as f64).sin();
        assert!((area - polygon_area).abs() < 1e-9, "{n}: area {area} against {polygon_area}");
        let bound = 3.0 * std::f64::consts::TAU * ((n as f64).log2() + 2.0);
        assert!(perimeter < bound, "{n}: total perimeter {perimeter}, more than {bound}");
    }
    // Through a file: an OBJ polygon of 65,536 corners (tobj triangulated
    // it as a fan before).
    let n = 65_536;
    let mut obj = String::new();
    for i in 0..n {
        let a = i as f64 / n as f64 * std::f64::consts::TAU;
        obj += &format!("v {} {} 0\n", a.cos(), a.sin());
    }
    obj += "f";
    for i in 1..=n {
        obj += &format!(" {i}");
    }
    let loaded = load_bytes("p.obj", (obj + "\n").as_bytes()).unwrap();
    // Corners next to each other on the circle are collinear in f32.
    assert_eq!(loaded.mesh.triangles.len() + loaded.dropped_degenerate, n - 2);
    let longest = (0..loaded.mesh.triangles.len())
        .map(|i| {
            let [a, b, c] = loaded.mesh.triangle(i);
            (b - a).length().max((c - b).length()).max((a - c).length())
        })
        .filter(|&l| l > 0.5)
        .count();
    assert!(longest < 64, "{longest} triangles with an edge longer than half the radius");
}

#[test]
fn orientation_survives_huge_coordinates() {
    let s = 1e300;
    let v = vec![DVec3::ZERO, DVec3::X * s, DVec3::Y * s, DVec3::Z * s];
    let mut m = Mesh { vertices: v, triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]] };
    assert_eq!(orient_closed_components(&mut m), 0, "an outward tetrahedron is not flipped");
    m.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    assert_eq!(orient_closed_components(&mut m), 1);
}

#[test]
fn closed_components_wound_inward_are_flipped() {
    let sphere = |r: f64, c: DVec3, inward: bool| {
        let (v, t) = crate::testmesh::icosphere(2);
        let t = t.into_iter().map(|f| if inward { [f[0], f[2], f[1]] } else { f }).collect::<Vec<_>>();
        (v.into_iter().map(|p| p * r + c).collect::<Vec<_>>(), t)
    };
    let join = |parts: &[(Vec<DVec3>, Vec<[u32; 3]>)]| {
        let mut m = Mesh::default();
        for (v, t) in parts {
            let base = m.vertices.len() as u32;
            m.vertices.extend(v);
            m.triangles.extend(t.iter().map(|f| f.map(|i| i + base)));
        }
        m
    };
    let far = DVec3::new(5.0, 0.0, 0.0);
    // A hollow sphere (the inner wall faces inward, into the cavity) and
    // a separate ball: already right.
    let right = join(&[sphere(2.0, DVec3::ZERO, false), sphere(1.0, DVec3::ZERO, true), sphere(0.5, far, false)]);
    let mut m = right.clone();
    assert_eq!(orient_closed_components(&mut m), 0);
    assert_eq!(m, right);
    // Every shell the wrong way round: all three flipped.
    let wrong = join(&[sphere(2.0, DVec3::ZERO, true), sphere(1.0, DVec3::ZERO, false), sphere(0.5, far, true)]);
    let mut m = wrong.clone();
    assert_eq!(orient_closed_components(&mut m), 3);
    assert_eq!(m, right);
    // Only the cavity's wall wrong (it would fill the cavity twice).
    let mut m = join(&[sphere(2.0, DVec3::ZERO, false), sphere(1.0, DVec3::ZERO, false), sphere(0.5, far, false)]);
    assert_eq!(orient_closed_components(&mut m), 1);
    assert_eq!(m, right);
    // An open component is left as it is.
    let (v, t) = sphere(1.0, DVec3::ZERO, true);
    let mut open = Mesh { vertices: v, triangles: t[1..].to_vec() };
    let before = open.clone();
    assert_eq!(orient_closed_components(&mut open), 0);
    assert_eq!(open, before);
    // Through a file: the warning, and the outward mesh.
    let (v, t) = sphere(1.0, DVec3::ZERO, true);
    let mut text = format!("OFF\n{} {} 0\n", v.len(), t.len());
    v.iter().for_each(|p| text += &format!("{:?} {:?} {:?}\n", p.x, p.y, p.z));
    t.iter().for_each(|f| text += &format!("3 {} {} {}\n", f[0], f[1], f[2]));
    let loaded = load_bytes("in.off", text.as_bytes()).unwrap();
    assert_eq!(loaded.flipped_components, 1);
    assert_eq!(loaded.warnings, ["flipped 1 closed components wound inward (their triangles faced into the solid)"]);
    assert!(loaded.mesh.signed_volume() > 0.0 && edge_report(&loaded.mesh).is_closed_manifold());
}

#[test]
fn errors() {
    let dir = tempfile::tempdir().unwrap();
    let err = |name: &str, bytes: &[u8]| load(&write(&dir, name, bytes)).unwrap_err();

    let e = load(&dir.path().join("absent.stl")).unwrap_err();
    assert!(matches!(e, MeshError::NotFound { .. }) && e.to_string().contains("absent.stl"), "{e}");
    fs::create_dir(dir.path().join("folder.obj")).unwrap();
    let e = load(&dir.path().join("folder.obj")).unwrap_err();
    assert!(matches!(e, MeshError::Read { .. }), "{e}");
    assert!(matches!(err("m.xyz", b""), MeshError::UnknownFormat { .. }));
    assert!(matches!(err("noext", b""), MeshError::UnknownFormat { .. }));

    let mut stl = cube_stl();
    stl.truncate(STL_HEADER + 3 * STL_RECORD + 20);
    let e = err("cut.stl", &stl);
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    assert!(e.to_string().contains("cut.stl: truncated stl file: file ends after 3 of 12 triangles"), "{e}");
    assert!(matches!(err("short.stl", b"abc"), MeshError::Truncated { .. }));
    let cut: String = TETRA_ASCII_STL.lines().take(12).map(|l| format!("{l}\n")).collect();
    let e = err("cut.stl", cut.as_bytes());
    assert!(matches!(e, MeshError::Truncated { .. }) && e.to_string().contains("after 1 triangles"), "{e}");
    let e = err("bad.stl", TETRA_ASCII_STL.replacen("outer loop", "outer lop", 1).as_bytes());
    assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

    let ply = cube_ply_binary(false);
    let e = err("cut.ply", &ply[..ply.len() - 10]);
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    let ply: String = cube_ply_ascii().lines().take(20).map(|l| format!("{l}\n")).collect();
    let e = err("cut.ply", ply.as_bytes());
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    let e = err("noz.ply", cube_ply_ascii().replace("property float z\n", "").as_bytes());
    assert!(e.to_string().contains("no property 'z'"), "{e}");
    let e = err("float.ply", cube_ply_ascii().replace("uchar int vertex_indices", "uchar float vertex_indices").as_bytes());
    assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

    let off = cube_off();
    let cut: String = off.lines().take(6).map(|l| format!("{l}\n")).collect();
    let e = err("cut.off", cut.as_bytes());
    assert!(e.to_string().contains("file ends after 3 of 8 vertices"), "{e}");
    let e = err("cut.off", off.replace("4 1 2 6 5  # quad\n", "").as_bytes());
    assert!(e.to_string().contains("file ends after 5 of 6 faces"), "{e}");
    let e = err("far.off", off.replace("4 1 2 6 5", "4 1 2 6 99").as_bytes());
    assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
    assert!(e.to_string().contains("face 5 refers to vertex 99 but there are 8 vertices"), "{e}");
    let e = err("short.off", off.replace("4 1 2 6 5", "4 1 2 6").as_bytes());
    assert!(e.to_string().contains("face 5 lists 3 of its 4 vertices"), "{e}");
    assert!(matches!(err("empty.off", b"# nothing\n"), MeshError::Truncated { .. }));
    assert!(matches!(err("words.off", b"OFF\nmany few\n"), MeshError::Malformed { .. }));

    let e = err("bad.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
    assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
    // Would overflow inside tobj (debug builds) without the panic guard.
    let e = err("huge.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/-9223372036854775807 2/1 3/1\n");
    assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

    let e = err("nan.off", off.replacen("1 1 0", "1 nan 0", 1).as_bytes());
    assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("vertex 2"), "{e}");
    let e = err("nan.obj", cube_obj().replacen("v 1 1 0", "v 1 inf 0", 1).as_bytes());
    assert!(e.to_string().contains("vertex 3 (line 4)"), "{e}");
    let mut stl = cube_stl();
    stl[STL_HEADER + STL_RECORD + 28..][..4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = err("nan.stl", &stl);
    assert!(e.to_string().contains("triangle 1 corner 1"), "{e}");
    let e = err("inf.stl", TETRA_ASCII_STL.replacen("vertex 0 1 0", "vertex 0 1e99 0", 1).as_bytes());
    assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("triangle 0"), "{e}");
    let mut ply = cube_ply_binary(true);
    let at = ply.len() - 6 * 19 - 8 * 24 + 24 + 8;
    ply[at..at + 8].copy_from_slice(&f64::INFINITY.to_be_bytes());
    let e = err("inf.ply", &ply);
    assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("vertex 1"), "{e}");

    let e = err("flat.off", b"OFF\n3 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n3 0 0 1\n");
    assert!(matches!(e, MeshError::NoTriangles { dropped: 2, .. }), "{e}");
    let e = err("empty.stl", b"solid empty\nendsolid empty\n");
    assert!(matches!(e, MeshError::NoTriangles { dropped: 0, .. }), "{e}");

    let e = write_stl(&cube_mesh(), &dir.path().join("no/such/dir/x.stl")).unwrap_err();
    assert!(matches!(e, MeshError::Write { .. }), "{e}");
    assert!(!dir.path().join("no").exists());
}

#[test]
fn mutated_files_never_panic() {
    let seeds: Vec<(&str, Vec<u8>)> = vec![
        ("f.stl", cube_stl()),
        ("f.stl", TETRA_ASCII_STL.as_bytes().to_vec()),
        ("f.obj", cube_obj().into_bytes()),
        ("f.ply", cube_ply_ascii().into_bytes()),
        ("f.ply", cube_ply_binary(false)),
        ("f.ply", cube_ply_binary(true)),
        ("f.off", cube_off().into_bytes()),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = |n: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n.max(1) as u64) as usize
    };
    for (name, seed) in &seeds {
        for round in 0..300 {
            let mut bytes = seed.clone();
            if round % 3 != 1 {
                bytes.truncate(rnd(seed.len()));
            }
            if round % 3 != 0 {
                for _ in 0..1 + rnd(4) {
                    let at = rnd(bytes.len());
                    if let Some(b) = bytes.get_mut(at) {
                        *b ^= 1 + rnd(255) as u8;
                    }
                }
            }
            if let Err(e) = load(&write(&dir, name, &bytes)) {
                assert!(!e.to_string().contains("parser failed"), "{name}: {e}");
            }
        }
    }
}

#[test]
fn edge_reports() {
    let tetra = Mesh { vertices: vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z], triangles: vec![[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]] };
    let r = edge_report(&tetra);
    assert_eq!(r, EdgeReport { edges: 6, ..Default::default() });
    assert!(r.is_closed_manifold());
    let mut flipped = tetra.clone();
    flipped.triangles[0] = [1, 3, 2];
    assert_eq!(edge_report(&flipped).inconsistent_edges, 3);
    let mut fin = tetra.clone();
    fin.vertices.push(DVec3::ONE);
    fin.triangles.push([1, 2, 4]);
    let r = edge_report(&fin);
    assert_eq!((r.non_manifold_edges, r.boundary_edges, r.edges), (1, 2, 8));
    assert!(!r.is_closed_manifold());
    assert_eq!(tetra.bounds(), Aabb::new(DVec3::ZERO, DVec3::ONE));
    assert_eq!(tetra.triangle(3), [DVec3::ZERO, DVec3::Y, DVec3::X]);
    assert_eq!(MeshFormat::Ply.to_string(), "ply");
}

#[test]
fn kuhn_tetrahedra_are_positive_and_tile_the_cube() {
    let corner = |c: usize| DVec3::new((c & 1) as f64, (c >> 1 & 1) as f64, (c >> 2 & 1) as f64);
    let mut total = 0.0;
    for t in KUHN {
        let [a, b, c, d] = t.map(corner);
        let det = (b - a).cross(c - a).dot(d - a);
        assert!(det > 0.0, "{t:?}");
        total += det / 6.0;
    }
    assert!((total - 1.0).abs() < 1e-15);
}

fn check_closed(m: &Mesh) {
    assert!(edge_report(m).is_closed_manifold(), "{:?}", edge_report(m));
    for i in 0..m.triangles.len() {
        let [a, b, c] = m.triangle(i);
        assert!((b - a).cross(c - a) != DVec3::ZERO, "zero-area triangle {i}");
    }
}

#[test]
fn polygonize_sphere() {
    let f = |p: DVec3| p.length() - 1.0;
    let m = polygonize(&f, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.05);
    check_closed(&m);
    assert_eq!(euler(&m), 2);
    let v = m.signed_volume();
    let exact = 4.0 / 3.0 * PI;
    assert!(v > 0.0 && (v - exact).abs() < 0.01 * exact, "volume {v} vs {exact}");
    for p in &m.vertices {
        assert!((p.length() - 1.0).abs() < 0.01);
    }
}

#[test]
fn polygonize_torus() {
    let f = |p: DVec3| DVec3::new(p.x.hypot(p.y) - 1.0, 0.0, p.z).length() - 0.35;
    let m = polygonize(&f, Aabb::new(DVec3::new(-1.4, -1.4, -0.4), DVec3::new(1.4, 1.4, 0.4)), 0.05);
    check_closed(&m);
    assert_eq!(euler(&m), 0);
    let exact = 2.0 * PI * PI * 0.35 * 0.35;
    assert!((m.signed_volume() - exact).abs() < 0.02 * exact);
}

#[test]
fn polygonize_exact_zeros_and_clipping() {
    // A box whose faces pass exactly through grid corners.
    let f = |p: DVec3| p.abs().max_element() - 0.5;
    let m = polygonize(&f, Aabb::new(DVec3::splat(-0.5), DVec3::splat(0.5)), 0.125);
    check_closed(&m);
    assert_eq!(euler(&m), 2);
    // Vertices sit on the faces (within the edge margin); the box's
    // sharp edges are chamfered, as sampling must.
    assert!(m.vertices.iter().all(|p| (p.abs().max_element() - 0.5).abs() < 2e-5));
    assert!((m.signed_volume() - 1.0).abs() < 0.05, "{}", m.signed_volume());
    // A solid larger than the bounds is clipped to a closed mesh.
    let g = |p: DVec3| p.length() - 10.0;
    let m = polygonize(&g, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.25);
    check_closed(&m);
    assert_eq!(euler(&m), 2);
    // NaN counts as outside; no crossing gives an empty mesh.
    let m = polygonize(&|p: DVec3| if p.x > 0.0 { f64::NAN } else { p.length() - 0.5 }, Aabb::new(-DVec3::ONE, DVec3::ONE), 0.1);
    check_closed(&m);
    assert!(polygonize(&|_| 1.0, Aabb::new(-DVec3::ONE, DVec3::ONE), 0.1).triangles.is_empty());
    assert!(polygonize(&|_| 1.0, Aabb::EMPTY, 0.1).triangles.is_empty());
}

#[test]
fn polygonize_is_deterministic() {
    let f = |p: DVec3| (p - DVec3::new(0.1, 0.2, 0.3)).length() - 0.7 + 0.1 * (5.0 * p.x).sin();
    let b = Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0));
    let run = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| polygonize(&f, b, 0.07));
    let one = run(1);
    check_closed(&one);
    assert_eq!(one, run(2));
    assert_eq!(one, run(5));
}

/// A plain reference for [`load`]'s welding, dropping and edge counts:
/// ordered maps, one triangle at a time. Returns the triangles (corners
/// as welded), the counts of degenerate and duplicate triangles, and the
/// boundary, non-manifold and inconsistent edge counts.
fn reference_checks(corners: &[[DVec3; 3]]) -> (Vec<[u32; 3]>, usize, usize, [usize; 3]) {
    use std::collections::{BTreeMap, BTreeSet};
    let mut index: BTreeMap<[u64; 3], u32> = BTreeMap::new();
    let mut points: Vec<DVec3> = Vec::new();
    let mut id = |p: DVec3| {
        let p = p + DVec3::ZERO;
        *index.entry(p.to_array().map(f64::to_bits)).or_insert_with(|| {
            points.push(p);
            points.len() as u32 - 1
        })
    };
    let welded: Vec<[u32; 3]> = corners.iter().map(|c| c.map(&mut id)).collect();
    let (mut kept, mut degenerate, mut seen, mut duplicate) = (Vec::new(), 0, BTreeSet::new(), 0);
    for t in welded {
        let [p, q, r] = t.map(|i| points[i as usize]);
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || (q - p).cross(r - p) == DVec3::ZERO {
            degenerate += 1;
            continue;
        }
        let mut k = t;
        k.sort_unstable();
        if seen.insert(k) {
            kept.push(t);
        } else {
            duplicate += 1;
        }
    }
    let mut by_edge: BTreeMap<(u32, u32), Vec<bool>> = BTreeMap::new();
    for t in &kept {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(a < b);
        }
    }
    let count = |f: &dyn Fn(&Vec<bool>) -> bool| by_edge.values().filter(|d| f(d)).count();
    let edges = [count(&|d| d.len() == 1), count(&|d| d.len() > 2), count(&|d| d.len() == 2 && d[0] == d[1])];
    (kept, degenerate, duplicate, edges)
}

proptest::proptest! {
    /// Random triangle soups over a few points (with repeats, -0.0,
    /// degenerate and duplicate triangles, either orientation), read as
    /// binary STL and as OFF: the same mesh as each other and as the plain
    /// reference, up to the flips of closed components.
    #[test]
    fn loading_matches_a_plain_reference(
        picks in proptest::collection::vec((0usize..8, 0usize..8, 0usize..8), 1..60),
    ) {
        // Points 0 and 1, and 2 and 3, differ only in the sign of zero.
        let pool = [
            [0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [1.0, 0.0, 0.0], [1.0, -0.0, 0.0],
            [0.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.5, 0.5, 0.0], [2.0, 0.0, 1.0],
        ]
        .map(DVec3::from);
        let corners: Vec<[DVec3; 3]> = picks.iter().map(|&(a, b, c)| [pool[a], pool[b], pool[c]]).collect();
        let (kept, degenerate, duplicate, [boundary, non_manifold, inconsistent]) = reference_checks(&corners);
        let soup = Mesh {
            vertices: corners.iter().flatten().copied().collect(),
            triangles: (0..corners.len() as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        let stl = dir.path().join("s.stl");
        write_stl(&soup, &stl).unwrap();
        let mut off = format!("OFF\n{} {} 0\n", soup.vertices.len(), soup.triangles.len());
        soup.vertices.iter().for_each(|p| off += &format!("{:?} {:?} {:?}\n", p.x, p.y, p.z));
        soup.triangles.iter().for_each(|f| off += &format!("3 {} {} {}\n", f[0], f[1], f[2]));
        let read = [load(&stl), load(&write(&dir, "s.off", off.as_bytes()))];
        if kept.is_empty() {
            let none = read.iter().all(|r| matches!(r, Err(MeshError::NoTriangles { .. })));
            proptest::prop_assert!(none, "a mesh of no triangles was read");
            return Ok(());
        }
        let [a, b] = read.map(Result::unwrap);
        proptest::prop_assert_eq!(&a.mesh, &b.mesh);
        proptest::prop_assert_eq!((a.dropped_degenerate, a.dropped_duplicate), (degenerate, duplicate));
        let e = a.edges;
        proptest::prop_assert_eq!((e.boundary_edges, e.non_manifold_edges, e.inconsistent_edges), (boundary, non_manifold, inconsistent));
        proptest::prop_assert_eq!(e, edge_report(&a.mesh));
        // The same triangles in the same order; a flip swaps two corners.
        proptest::prop_assert_eq!(a.mesh.triangles.len(), kept.len());
        for (t, r) in a.mesh.triangles.iter().zip(&kept) {
            proptest::prop_assert!(t == r || *t == [r[0], r[2], r[1]], "{:?} against {:?}", t, r);
        }
    }
}

/// A binary STL read from its file in chunks gives what parsing its bytes
/// whole gives: over several chunks, with a header that begins with
/// `solid`, with bytes after the last record, and cut short.
#[test]
fn stl_files_read_in_chunks_as_parsed_whole() {
    let (vertices, triangles) = crate::testmesh::icosphere(5); // 20,480 triangles: five chunks
    assert!(triangles.len() > 4 * stl::CHUNK_RECORDS);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sphere.stl");
    write_stl(&Mesh { vertices, triangles }, &path).unwrap();
    let plain = fs::read(&path).unwrap();
    let mut solid = plain.clone();
    solid[..5].copy_from_slice(b"solid");
    let mut extra = plain.clone();
    extra.extend([7u8; 30]);
    let cut = plain[..plain.len() - 70].to_vec();
    for (name, bytes) in [("plain", plain), ("solid", solid), ("extra", extra), ("cut", cut)] {
        let file = write(&dir, &format!("{name}.stl"), &bytes);
        let (read, parsed) = (load(&file), parse(&file, &bytes));
        match (read, parsed) {
            (Ok(a), Ok(b)) => {
                assert_eq!(a.mesh, b.mesh, "{name}");
                assert_eq!(a.warnings, b.warnings, "{name}");
                assert_eq!(a.mesh.triangles.len(), 20_480, "{name}");
                assert_eq!(a.mesh.vertices.len(), 10_242, "{name}: welded");
            }
            (Err(a), Err(b)) => {
                assert_eq!(a.to_string(), b.to_string(), "{name}");
                assert_eq!(name, "cut");
                assert!(matches!(a, MeshError::Truncated { .. }), "{name}: {a}");
            }
            (a, b) => panic!("{name}: read {:?}, parsed {:?}", a.map(|m| m.warnings), b.map(|m| m.warnings)),
        }
    }
}

#[test]
fn a_guarded_parser_is_known_while_it_runs_and_after_its_panic_no_longer() {
    assert!(!in_guarded_parser());
    assert_eq!(guard(in_guarded_parser).ok(), Some(true));
    let nested = guard(|| guard(|| 0).map(|_| in_guarded_parser()));
    assert!(matches!(nested, Ok(Ok(true))), "still inside the outer guard");
    assert!(!in_guarded_parser());
    let caught = guard(|| -> u32 {
        assert!(in_guarded_parser());
        panic!("a parser's bug")
    });
    assert!(matches!(caught, Err(Bad::Malformed(_))));
    assert!(!in_guarded_parser(), "a caught panic leaves the thread unguarded");
}
