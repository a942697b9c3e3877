//! OpenVDB level sets as input, made by OpenVDB itself
//! (`tests/python/make_level_sets.py`, Debian's `/usr/bin/python3` with
//! pyopenvdb; these tests fail, never skip, without it).
//!
//! - Ω of a run on a level set, at the level set's own voxel size and
//!   lattice, is exactly the voxels OpenVDB holds ≤ 0;
//! - OpenVDB's level set of a torus mesh gives the Ω of a run on the mesh
//!   itself up to the voxels on the surface (|value| < 10⁻⁴ voxel), the same
//!   Betti numbers for Ω and the zone, and, with the boundary noise that the
//!   level set's piecewise-linear surface is declared (`--noise 0.25`), a
//!   medial axis within a voxel of the mesh's;
//! - a sphere's medial axis is within a voxel of its centre;
//! - rotated and stretched lattices (an affine and a non-uniform scale map)
//!   give the torus's Betti numbers and its volume within 2 %;
//! - files without a level set, or with several and no `--grid`, fail with
//!   one `error:` line listing the grids.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use medzone::vdb::{read_file, GridClass};
use medzone::voxelset::VoxelSet;

const H: f64 = 0.05;

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().expect("spawning medzone")
}

/// The folder of OpenVDB's level sets, made once.
fn made() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/make_level_sets.py");
        let out = Command::new("/usr/bin/python3")
            .arg(&script)
            .arg(dir.path())
            .arg(H.to_string())
            .output()
            .expect("running /usr/bin/python3 (Debian's, with python3-openvdb)");
        assert!(out.status.success(), "make_level_sets.py failed (is python3-openvdb installed?): {}", String::from_utf8_lossy(&out.stderr));
        dir
    })
    .path()
}

struct Run {
    report: serde_json::Value,
    vdb: PathBuf,
}

fn run(input: &str, name: &str, extra: &[&str]) -> Run {
    let d = made();
    let vdb = d.join(format!("out_{name}.vdb"));
    let rep = d.join(format!("out_{name}.json"));
    let h = H.to_string();
    let mut args = vec!["run", input, "--voxel-size", &h, "-o", vdb.to_str().unwrap(), "--report", rep.to_str().unwrap(), "-q"];
    args.extend(extra);
    let o = medzone(&args, d);
    assert!(o.status.success(), "{input}: {}", String::from_utf8_lossy(&o.stderr));
    Run { report: serde_json::from_slice(&std::fs::read(rep).unwrap()).unwrap(), vdb }
}

fn betti(v: &serde_json::Value) -> [u64; 3] {
    [v["b0"].as_u64().unwrap(), v["b1"].as_u64().unwrap(), v["b2"].as_u64().unwrap()]
}

fn grid_set(path: &Path, name: &str) -> HashSet<[i32; 3]> {
    let f = read_file(path).unwrap();
    let g = f.grids.iter().find(|g| g.info.name == name).unwrap();
    let t = g.tree.as_ref().unwrap();
    let set = if g.info.class == Some(GridClass::LevelSet) { VoxelSet::inside_of(t) } else { VoxelSet::active_of(t) };
    set.iter().collect()
}

/// OpenVDB's voxels ≤ 0, as the script listed them.
fn openvdb_inside(name: &str) -> HashSet<[i32; 3]> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(made().join("values.json")).unwrap()).unwrap();
    v[name].as_array().unwrap().iter().map(|p| [0, 1, 2].map(|a| p[a].as_i64().unwrap() as i32)).collect()
}

/// The largest distance, in voxels, from a voxel of `a` to the nearest of `b`.
fn directed_hausdorff(a: &HashSet<[i32; 3]>, b: &HashSet<[i32; 3]>) -> f64 {
    let b: Vec<[i32; 3]> = b.iter().copied().collect();
    a.iter().map(|p| b.iter().map(|q| (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>()).fold(f64::INFINITY, f64::min).sqrt()).fold(0.0, f64::max)
}

#[test]
fn omega_of_a_level_set_is_openvdbs_inside() {
    for (file, name) in [("torus.vdb", "torus"), ("sphere.vdb", "sphere")] {
        let r = run(file, &format!("omega_{name}"), &[]);
        let omega = grid_set(&r.vdb, "df");
        let inside = openvdb_inside(name);
        assert!(!inside.is_empty());
        assert_eq!(omega.len(), inside.len(), "{file}: Ω has {} voxels, OpenVDB {} inside", omega.len(), inside.len());
        assert!(omega == inside, "{file}: Ω is not OpenVDB's inside");
        assert_eq!(r.report["domain_voxels"].as_u64().unwrap(), inside.len() as u64);
        // `sdf` reads it the same way.
        let out = made().join(format!("sdf_{name}.vdb"));
        let o = medzone(&["sdf", file, "--voxel-size", &H.to_string(), "-o", out.to_str().unwrap(), "-q"], made());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(grid_set(&out, "df") == inside, "{file}: sdf's inside is not OpenVDB's");
    }
}

#[test]
fn a_torus_level_set_runs_as_its_mesh() {
    let ls = run("torus.vdb", "torus_ls", &["--noise", "0.25"]);
    let mesh = run("torus.obj", "torus_mesh", &["--noise", "0.25"]);
    assert_eq!(betti(&ls.report["domain_betti"]), [1, 1, 0]);
    assert_eq!(betti(&ls.report["domain_betti"]), betti(&mesh.report["domain_betti"]));
    assert_eq!(betti(&ls.report["zones"][0]["betti"]), betti(&mesh.report["zones"][0]["betti"]));
    // Ω: the same but for voxels on the surface, where OpenVDB's float
    // distance and the exact one round to opposite signs.
    let (a, b) = (grid_set(&ls.vdb, "df"), grid_set(&mesh.vdb, "df"));
    let f = read_file(&made().join("torus.vdb")).unwrap();
    let t = f.grids[0].tree.as_ref().unwrap();
    let differ: Vec<[i32; 3]> = a.symmetric_difference(&b).copied().collect();
    assert!(differ.len() * 1000 < a.len(), "{} of {} voxels differ", differ.len(), a.len());
    for p in &differ {
        assert!(f64::from(t.get(*p)).abs() < 1e-4 * H, "voxel {p:?} differs but OpenVDB's value there is {}", t.get(*p));
    }
    // The medial axes, within a voxel of each other both ways.
    let (ma, mb) = (grid_set(&ls.vdb, "ma"), grid_set(&mesh.vdb, "ma"));
    assert!(!ma.is_empty() && !mb.is_empty());
    let (d1, d2) = (directed_hausdorff(&ma, &mb), directed_hausdorff(&mb, &ma));
    assert!(d1 <= 3f64.sqrt() + 1e-9 && d2 <= 3f64.sqrt() + 1e-9, "MA Hausdorff distances {d1} and {d2} voxels");
}

#[test]
fn a_sphere_level_set_has_its_centre_for_medial_axis() {
    let r = run("sphere.vdb", "sphere", &["--grid", "sphere"]);
    assert_eq!(betti(&r.report["domain_betti"]), [1, 0, 0]);
    assert_eq!(betti(&r.report["zones"][0]["betti"]), [1, 0, 0]);
    let ma = grid_set(&r.vdb, "ma");
    let centre = [0.1, -0.05, 0.2].map(|c| c / H);
    assert!(!ma.is_empty());
    for p in &ma {
        let d = (0..3).map(|k| (f64::from(p[k]) - centre[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d <= 3f64.sqrt(), "MA voxel {p:?} is {d} voxels from the centre");
    }
}

#[test]
fn rotated_and_stretched_lattices_give_the_torus() {
    let mesh = run("torus.obj", "torus_plain", &[]);
    let n = mesh.report["domain_voxels"].as_f64().unwrap();
    for file in ["torus_rotated.vdb", "torus_stretched.vdb"] {
        let r = run(file, &file.replace(".vdb", ""), &[]);
        assert_eq!(betti(&r.report["domain_betti"]), [1, 1, 0], "{file}");
        assert_eq!(betti(&r.report["zones"][0]["betti"]), [1, 1, 0], "{file}");
        let m = r.report["domain_voxels"].as_f64().unwrap();
        assert!((m - n).abs() < 0.02 * n, "{file}: Ω has {m} voxels, the mesh's {n}");
    }
}

#[test]
fn files_without_one_level_set_fail_naming_their_grids() {
    let d = made();
    let cases: [(&[&str], &str); 5] = [
        (&["fog.vdb"], "no level set grid (a float grid of class \"level set\"); the grids are \"density\" (fog volume, float)"),
        (&["two.vdb"], "2 level sets (\"a\" (level set, float), \"b\" (level set, float)) and none named surface, sdf, df: choose one with --grid NAME"),
        (&["two.vdb", "--grid", "density"], "grid \"density\" (fog volume, float) is not a level set"),
        (&["two.vdb", "--grid", "c"], "no grid named \"c\"; the grids are \"a\""),
        (&["torus.obj", "--grid", "a"], "--grid picks a grid of a .vdb input"),
    ];
    for (args, expect) in cases {
        for cmd in ["run", "sdf"] {
            let out = d.join("bad.vdb");
            let mut a = vec![cmd];
            a.extend(args);
            a.extend(["-r", "16", "-o", out.to_str().unwrap()]);
            let o = medzone(&a, d);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{a:?}: {err}");
            assert!(err.starts_with("error:") && err.trim_end().lines().count() == 1, "{a:?}: {err:?}");
            assert!(err.contains(expect), "{a:?}: expected {expect:?} in {err:?}");
            assert!(!out.exists());
        }
    }
    // --grid picks one of several.
    let r = run("two.vdb", "two_a", &["--grid", "a"]);
    assert_eq!(betti(&r.report["domain_betti"]), [1, 1, 0]);
}
