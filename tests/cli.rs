//! The `medzone` binary end to end: bad inputs, the files it writes read
//! back by OpenVDB (pyopenvdb, vdb_print) and vdb-rs, determinism across
//! thread counts, families, reports and the demo.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use medzone::vdb::{read_file, GridClass};

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().expect("spawning medzone")
}

fn ok(out: &Output) -> String {
    assert!(out.status.success(), "medzone failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Writes small, deliberately broken (or not) mesh files.
fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

const TETRA_OFF: &str = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";

#[test]
fn bad_inputs_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = write(d, "tetra.off", TETRA_OFF.as_bytes());
    let mut truncated_stl = vec![0u8; 80];
    truncated_stl.extend(12u32.to_le_bytes());
    truncated_stl.extend([0u8; 50 * 3]);
    let cases: Vec<(PathBuf, &str)> = vec![
        (d.join("missing.stl"), "no such file"),
        (write(d, "mesh.xyz", b"1 2 3\n"), "unknown mesh file extension"),
        (write(d, "cut.stl", &truncated_stl), "truncated"),
        (write(d, "bad.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), "vertex"),
        (write(d, "empty.off", b"OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n"), "no triangles"),
        (write(d, "nan.off", b"OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"), "finite"),
        // Not regular files: refused before a byte is read, so a FIFO
        // with no writer does not hang and /dev/zero does not run on.
        (d.join("fifo.stl"), "a fifo, not a regular file"),
        (d.join("fifo.vdb"), "a fifo, not a regular file"),
        (d.join("zero.stl"), "a device, not a regular file"),
        (d.join("folder.obj"), "a directory, not a regular file"),
    ];
    mkfifo(&d.join("fifo.stl"));
    mkfifo(&d.join("fifo.vdb"));
    std::os::unix::fs::symlink("/dev/zero", d.join("zero.stl")).unwrap();
    std::fs::create_dir(d.join("folder.obj")).unwrap();
    let mut messages = Vec::new();
    for (input, expect) in &cases {
        let out_path = d.join("out.vdb");
        let out = medzone(&["sdf", input.to_str().unwrap(), "-o", out_path.to_str().unwrap(), "-r", "16"], d);
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(2), "{}: exit code; stderr {err}", input.display());
        assert!(err.starts_with("error:") && err.trim_end().lines().count() == 1, "{}: one-line error, got {err:?}", input.display());
        assert!(err.to_lowercase().contains(expect), "{}: expected {expect:?} in {err:?}", input.display());
        assert!(!out_path.exists(), "{}: an output file was written", input.display());
        messages.push(err);
    }
    messages.sort();
    messages.dedup();
    assert_eq!(messages.len(), cases.len(), "each bad input has its own error");
    // Bad parameters on a good input.
    for args in [
        vec!["sdf", good.to_str().unwrap(), "-o", "x.vdb", "-r", "0"],
        vec!["sdf", good.to_str().unwrap(), "-o", "x.vdb", "-r", "16", "--half-width", "0.5"],
        vec!["sdf", "builtin:nope", "-o", "x.vdb", "-r", "16"],
        vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--gamma", "1.5"],
        vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--tau", "2"],
        vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--noise", "-0.1"],
        vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--noise", "nan"],
    ] {
        let out = medzone(&args, d);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!d.join("x.vdb").exists());
    }
    // No temporary files are left behind.
    let leftovers: Vec<_> = std::fs::read_dir(d).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty());
}

/// Our reader's active voxels of `grid`.
fn ours(path: &Path, grid: &str) -> (HashMap<[i32; 3], f32>, GridClass) {
    let f = read_file(path).unwrap();
    let g = f.grids.iter().find(|g| g.info.name == grid).unwrap_or_else(|| panic!("no grid {grid}"));
    let mut m = HashMap::new();
    g.tree.as_ref().unwrap().for_each_active(|c, span, v| {
        assert_eq!(span, 1, "unexpected active tile");
        m.insert(c, v);
    });
    (m, g.info.class.unwrap())
}

/// OpenVDB (pyopenvdb and vdb_print) reads `path` and agrees on every active value of every grid.
fn openvdb_agrees(path: &Path, grids: &[&str]) {
    let out = Command::new("vdb_print").arg("-l").arg(path).output().expect("vdb_print (libopenvdb-tools)");
    assert!(out.status.success() && out.stderr.is_empty(), "vdb_print: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for g in grids {
        assert!(text.contains(&format!("Name: {g}")), "vdb_print does not list grid {g}");
        let (theirs, info) = common::openvdb_active(path, g);
        let (mine, class) = ours(path, g);
        assert!(!mine.is_empty(), "{g} is empty");
        assert_eq!(mine.len(), theirs.len(), "{g}: active voxel count");
        for (c, v) in &mine {
            assert_eq!(theirs.get(c).map(|x| x.to_bits()), Some(v.to_bits()), "{g} at {c:?}");
        }
        assert!(info.starts_with(class.as_str()), "{g}: OpenVDB says {info}, we wrote {class:?}");
    }
}

#[test]
fn sdf_files_are_read_by_openvdb_and_vdb_rs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let stl = d.join("gasket.stl");
    ok(&medzone(&["mesh", "builtin:gasket", "-o", stl.to_str().unwrap(), "--resolution", "96"], d));
    for (input, codec) in [("builtin:torus", "zip"), (stl.to_str().unwrap(), "blosc"), ("builtin:genus3", "none")] {
        let out = d.join(format!("{codec}.vdb"));
        ok(&medzone(&["sdf", input, "-o", out.to_str().unwrap(), "-r", "64", "--codec", codec], d));
        openvdb_agrees(&out, &["df"]);
        if codec == "none" {
            let mut r = vdb_rs::VdbReader::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap())).unwrap();
            let g = r.read_grid::<f32>("df").unwrap();
            let theirs: HashMap<[i32; 3], f32> = g.iter().map(|(c, v, _)| ([c.x as i32, c.y as i32, c.z as i32], v)).collect();
            assert_eq!(theirs, ours(&out, "df").0, "vdb-rs disagrees");
        }
    }
}

#[test]
fn output_does_not_depend_on_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let files: Vec<Vec<u8>> = ["1", "2"]
        .iter()
        .map(|t| {
            let out = d.join(format!("t{t}.vdb"));
            ok(&medzone(&["--threads", t, "run", "builtin:gear", "-o", out.to_str().unwrap(), "-r", "48", "--kernel-grid"], d));
            std::fs::read(out).unwrap()
        })
        .collect();
    assert!(files[0] == files[1], "output differs between 1 and 2 threads");
}

#[test]
fn family_files_report_and_topology() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let report = d.join("r.json");
    let stdout = ok(&medzone(&["run", "builtin:torus", "-o", "fam/torus.vdb", "-r", "64", "--gamma", "0.2:0.8:0.3", "--kernel-grid", "--report", "r.json"], d));
    assert!(stdout.contains("fam/torus_0003.vdb"));
    for i in 1..=3 {
        let f = d.join(format!("fam/torus_{i:04}.vdb"));
        openvdb_agrees(&f, &["mz", "df", "ma", "mz_kernel"]);
    }
    assert!(!d.join("fam/torus_0004.vdb").exists());
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for key in ["stage_seconds", "peak_rss_bytes", "ma_points", "domain_voxels", "df_active_voxels", "domain_betti", "zones"] {
        assert!(r.get(key).is_some(), "report lacks {key}");
    }
    // The torus has a known medial axis: its figures are in the report.
    let acc = &r["ma_accuracy"];
    assert_eq!(acc["ma_voxels"], r["ma_points"]);
    assert!(acc["within_one_voxel"].as_f64().unwrap() >= 0.99 && acc["covered"].as_f64().unwrap() >= 0.99, "{acc}");
    let zones = r["zones"].as_array().unwrap();
    assert_eq!(zones.len(), 3);
    assert_eq!(zones[0]["gamma"], 0.2);
    assert_eq!(zones[2]["output"], "fam/torus_0003.vdb");
    for z in zones {
        assert_eq!(z["betti"], r["domain_betti"]);
        assert_eq!(z["ma_outside_mz"], 0);
        assert_eq!(z["mz_outside_domain"], 0);
    }
    // The topology command agrees with the report.
    let t = ok(&medzone(&["topology", "fam/torus_0002.vdb"], d));
    assert!(t.contains("b0 = 1") && t.contains("b1 = 1") && t.contains("b2 = 0"), "{t}");
    // The fog volume: max G ≥ τ on every voxel of the zone but those the
    // repairs added, and on none outside it.
    let added: u64 = ["cavity_voxels", "tunnel_voxels", "joint_voxels"].iter().map(|k| zones[1]["repairs"][k].as_u64().unwrap()).sum();
    let f = read_file(&d.join("fam/torus_0002.vdb")).unwrap();
    let tree = |n: &str| f.grids.iter().find(|g| g.info.name == n).unwrap().tree.clone().unwrap();
    let (mz, kernel) = (tree("mz"), tree("mz_kernel"));
    let (mut checked, mut repaired) = (0, 0);
    kernel.for_each_active(|c, _, g| {
        assert!((0.0..=1.0).contains(&g));
        let inside = mz.get(c) < 0.0;
        assert!(inside || g < 0.01, "G = {g} at {c:?} vs mz {}", mz.get(c));
        repaired += (inside && g < 0.01) as u64;
        checked += 1;
    });
    assert!(checked > 1000);
    // (A repaired voxel where G is below 10⁻⁶ is not in the fog at all.)
    assert!(repaired <= added, "{repaired} zone voxels below τ, {added} added by the repairs");
    // The laplacian rule runs and reports its topology.
    ok(&medzone(&["run", "builtin:torus", "-o", "lap.vdb", "-r", "48", "--ma", "laplacian", "--report", "lap.json"], d));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("lap.json")).unwrap()).unwrap();
    assert_eq!(r["ma_method"], "laplacian");
    assert!(r["zones"][0]["betti"]["b0"].as_u64().unwrap() >= 1);
}

#[test]
fn inspect_reads_foreign_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let script = "import pyopenvdb as v; g = v.createLevelSetSphere(radius=2.0, voxelSize=0.1); g.name = 'sphere'; v.write('sphere.vdb', grids=[g])";
    let out = Command::new(common::PYTHON).arg("-c").arg(script).current_dir(d).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = ok(&medzone(&["inspect", "sphere.vdb"], d));
    assert!(text.contains("grid \"sphere\"") && text.contains("level set"), "{text}");
    let (theirs, _) = common::openvdb_active(&d.join("sphere.vdb"), "sphere");
    assert!(text.contains(&format!("{} active voxels", theirs.len())), "{text}");
    let t = ok(&medzone(&["topology", "sphere.vdb", "--grid", "sphere"], d));
    assert!(t.contains("b0 = 1") && t.contains("b1 = 0") && t.contains("b2 = 0"), "{t}");
}

#[test]
fn demo_writes_the_family() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&medzone(&["demo"], dir.path()));
    assert!(text.contains("Blender"));
    for i in 1..=10 {
        assert!(dir.path().join(format!("medzone_demo/soccer_ball_{i:04}.vdb")).exists());
    }
    // Beside them, the contact sheet of their slices: two rows of five.
    let png = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(dir.path().join("medzone_demo/soccer_ball.png")).unwrap()));
    let info = png.read_info().unwrap().info().clone();
    let panel = (info.width - 4 * medzone::preview::sheet::GAP) / 5;
    assert_eq!(info.width, 5 * panel + 4 * medzone::preview::sheet::GAP);
    assert_eq!(info.height, 2 * (medzone::preview::sheet::CAPTION + panel) + medzone::preview::sheet::GAP, "square panels of a ball's slice");
}

#[test]
fn medial_axis_point_cloud() {
    use ply_rs_bw::{
        parser::Parser,
        ply::{DefaultElement, Property},
    };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&medzone(&["run", "builtin:torus", "-o", "c.vdb", "-r", "48", "--gamma", "0.5,1", "--ma-points", "ma.ply", "--report", "r.json"], d));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    let ply = Parser::<DefaultElement>::new().read_ply(&mut std::fs::File::open(d.join("ma.ply")).unwrap()).unwrap();
    let pts = &ply.payload["vertex"];
    assert_eq!(pts.len() as u64, r["ma_points"].as_u64().unwrap());
    let f = |e: &DefaultElement, k: &str| match e[k] {
        Property::Float(v) => v,
        ref other => panic!("{k}: {other:?}"),
    };
    // Every point is an MA voxel of the `ma` grid, with pscale = df = its DF,
    // and DFker ≤ DF, equal at γ = 1 (mixed rule).
    let ma = read_file(&d.join("c_0001.vdb")).unwrap();
    let tree = ma.grids.iter().find(|g| g.info.name == "ma").unwrap().tree.clone().unwrap();
    let h = ma.grids[0].info.transform.scale[0];
    for e in pts {
        let c = [f(e, "x"), f(e, "y"), f(e, "z")].map(|v| (v as f64 / h).round() as i32);
        let probe = tree.probe(c);
        assert!(probe.active(), "point {c:?} is not an MA voxel");
        assert_eq!(f(e, "pscale"), probe.value());
        assert_eq!(f(e, "df"), probe.value());
        assert!(f(e, "dfker_1") <= f(e, "df") && f(e, "dfker_1") > 0.0);
        assert!((f(e, "dfker_2") - f(e, "df")).abs() <= 1e-6 * f(e, "df").abs());
    }
}

/// `--memory-limit`: a run under a small budget that fits
/// completes and records the budget, its peak under it; one that does not
/// fit stops with exit status 3 and a clear message, leaving neither the
/// output nor a temporary file; bad sizes are refused.
#[test]
fn memory_limit_is_honoured() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let fits =
        medzone(&["run", "builtin:soccer-ball", "-r", "160", "--gamma", "0.5", "-q", "--memory-limit", "200MiB", "-o", "fits.vdb", "--report", "fits.json"], d);
    ok(&fits);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("fits.json")).unwrap()).unwrap();
    assert_eq!(report["memory_limit_bytes"], 200u64 << 20);
    assert!(report["peak_rss_bytes"].as_u64().unwrap() <= 200 << 20);
    assert!(d.join("fits.vdb").exists());
    // The same solid at 320³ needs well over 40 MiB (51 MiB at 256³).
    let over =
        medzone(&["run", "builtin:soccer-ball", "-r", "320", "--gamma", "0.3,0.6", "--memory-limit", "40MiB", "-o", "over.vdb", "--report", "over.json"], d);
    let err = String::from_utf8_lossy(&over.stderr);
    assert_eq!(over.status.code(), Some(3), "exit status; stderr {err}");
    assert!(err.contains("--memory-limit 40 MiB") && err.contains("stopped"), "{err}");
    for name in ["over_0001.vdb", "over_0002.vdb", "over.json"] {
        assert!(!d.join(name).exists(), "{name} was written");
    }
    let leftovers: Vec<_> = std::fs::read_dir(d).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    for (size, expect) in [("lots", "not a size"), ("1MiB", "smallest budget"), ("12 apples", "not a size")] {
        let out = medzone(&["run", "builtin:box", "-r", "16", "--memory-limit", size, "-o", "x.vdb"], d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{size}: {err}");
        assert!(err.contains(expect), "{size}: {err}");
    }
}

// ------------------------------------------------ where outputs may be written

/// A refusal before any work: exit status 2, one `error:` line saying
/// `expect`, nothing on standard output (nothing was computed).
fn refused(args: &[&str], cwd: &Path, expect: &str) {
    let out = medzone(args, cwd);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{args:?}: exit status; stderr {err}");
    assert!(err.starts_with("error:") && err.trim_end().lines().count() == 1, "{args:?}: one-line error, got {err:?}");
    assert!(err.contains(expect), "{args:?}: expected {expect:?} in {err:?}");
    assert!(out.stdout.is_empty(), "{args:?}: work was done: {}", String::from_utf8_lossy(&out.stdout));
}

fn file_type(p: &Path) -> std::fs::FileType {
    std::fs::symlink_metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).file_type()
}

fn mkfifo(p: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0, "mkfifo {}", p.display());
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// The temporary files (`*.tmp`) in `dir`.
fn temporaries(dir: &Path) -> Vec<String> {
    names(dir).into_iter().filter(|n| n.ends_with(".tmp")).collect()
}

/// A device, a FIFO, a socket, a folder or a symbolic link (to a file or a
/// folder) as any output (`sdf -o`, `mesh -o`, `run -o`, `--report`,
/// `--ma-points`) is refused before any work, and left as it was.
#[test]
fn outputs_go_only_to_regular_files_or_new_names() {
    use std::os::unix::fs::{symlink, FileTypeExt};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    refused(&["sdf", "builtin:torus", "-r", "16", "-o", "/dev/null"], d, "-o /dev/null is a character device");
    assert!(file_type(Path::new("/dev/null")).is_char_device(), "/dev/null is no longer a device");
    refused(&["run", "builtin:torus", "-r", "16", "-o", "t.vdb", "--report", "/dev/null"], d, "character device");
    assert!(file_type(Path::new("/dev/null")).is_char_device(), "/dev/null is no longer a device");
    mkfifo(&d.join("fifo"));
    let _socket = std::os::unix::net::UnixListener::bind(d.join("sock")).unwrap();
    std::fs::write(d.join("victim.txt"), "keep me").unwrap();
    symlink("victim.txt", d.join("link.vdb")).unwrap();
    std::fs::create_dir(d.join("folder")).unwrap();
    symlink("folder", d.join("dirlink")).unwrap();
    let before = names(d);
    for (args, expect) in [
        (vec!["sdf", "builtin:torus", "-r", "16", "-o", "fifo"], "fifo is a FIFO"),
        (vec!["mesh", "builtin:torus", "--resolution", "8", "-o", "fifo"], "a FIFO"),
        (vec!["run", "builtin:torus", "-r", "16", "-o", "t.vdb", "--report", "fifo"], "--report fifo is a FIFO"),
        (vec!["run", "builtin:torus", "-r", "16", "-o", "t.vdb", "--ma-points", "sock"], "a socket"),
        (vec!["sdf", "builtin:torus", "-r", "16", "-o", "link.vdb"], "symbolic link"),
        (vec!["mesh", "builtin:torus", "--resolution", "8", "-o", "link.vdb"], "symbolic link"),
        (vec!["run", "builtin:torus", "-r", "16", "-o", "dirlink"], "symbolic link"),
        (vec!["run", "builtin:torus", "-r", "16", "-o", "folder"], "a folder"),
    ] {
        refused(&args, d, expect);
    }
    assert_eq!(names(d), before, "a file was added or removed");
    assert!(file_type(&d.join("fifo")).is_fifo() && file_type(&d.join("sock")).is_socket());
    assert!(file_type(&d.join("link.vdb")).is_symlink() && file_type(&d.join("dirlink")).is_symlink());
    assert_eq!(std::fs::read_to_string(d.join("victim.txt")).unwrap(), "keep me");
    assert!(names(&d.join("folder")).is_empty());
}

/// Files (or links) that happen to have the names temporaries used to get
/// (`NAME.tmp`, `NAME.ply.tmp`, `NAME.json.tmp`) are neither followed nor
/// replaced: every writer makes a new temporary of its own.
#[test]
fn files_named_like_temporaries_are_left_alone() {
    use std::os::unix::fs::symlink;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("victim.txt"), "keep me").unwrap();
    let links = ["out.vdb.tmp", "c.vdb.tmp", "ma.ply.tmp", "r.json.tmp", "m.stl.tmp"];
    for name in links {
        symlink("victim.txt", d.join(name)).unwrap();
    }
    std::fs::write(d.join("mine.vdb.tmp"), "the user's own file").unwrap();
    ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", "out.vdb"], d));
    ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", "mine.vdb"], d));
    ok(&medzone(&["run", "builtin:torus", "-r", "16", "-o", "c.vdb", "--ma-points", "ma.ply", "--report", "r.json"], d));
    ok(&medzone(&["mesh", "builtin:torus", "--resolution", "8", "-o", "m.stl"], d));
    assert_eq!(std::fs::read_to_string(d.join("victim.txt")).unwrap(), "keep me");
    assert_eq!(std::fs::read_to_string(d.join("mine.vdb.tmp")).unwrap(), "the user's own file");
    for name in links {
        assert!(file_type(&d.join(name)).is_symlink(), "{name} was replaced");
    }
    for name in ["out.vdb", "mine.vdb", "c.vdb", "ma.ply", "r.json", "m.stl"] {
        assert!(file_type(&d.join(name)).is_file(), "{name} is not a regular file");
    }
    read_file(&d.join("out.vdb")).unwrap();
    let _: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("r.json")).unwrap()).unwrap();
    assert_eq!(names(d).len(), 13, "{:?}", names(d));
}

/// An output may not be the input (however spelled, or a hard link to it),
/// and no two outputs of a run (the γ family's files, `--report`,
/// `--ma-points`) may be the same file: refused before any work.
#[test]
fn outputs_are_neither_the_input_nor_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "tetra.off", TETRA_OFF.as_bytes());
    std::fs::create_dir(d.join("sub")).unwrap();
    std::fs::hard_link(d.join("tetra.off"), d.join("hard.off")).unwrap();
    let torus = ["run", "builtin:torus", "-r", "16"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> { torus.iter().chain(extra).copied().collect() };
    for (args, expect) in [
        (vec!["sdf", "tetra.off", "-r", "16", "-o", "tetra.off"], "-o tetra.off is the input tetra.off"),
        (vec!["run", "tetra.off", "-r", "16", "-o", "sub/../tetra.off"], "is the input"),
        (vec!["sdf", "tetra.off", "-r", "16", "-o", "hard.off"], "is the input"),
        (vec!["run", "./sub/../tetra.off", "-r", "16", "-o", "x.vdb", "--report", "tetra.off"], "--report tetra.off is the input"),
        (with(&["-o", "x.vdb", "--report", "x.vdb"]), "-o x.vdb and --report x.vdb are the same file"),
        (with(&["-o", "x.vdb", "--ma-points", "sub/../x.vdb"]), "the same file"),
        (
            with(&["-o", "f.vdb", "--gamma", "0.2,0.5", "--ma-points", "f_0002.vdb"]),
            "f_0002.vdb (the file of γ 0.5) and --ma-points f_0002.vdb are the same file",
        ),
        (with(&["-o", "x.vdb", "--report", "r.json", "--ma-points", "r.json"]), "the same file"),
    ] {
        refused(&args, d, expect);
    }
    assert_eq!(std::fs::read_to_string(d.join("tetra.off")).unwrap(), TETRA_OFF);
    assert_eq!(names(d), ["hard.off", "sub", "tetra.off"]);
}

/// Waits until a temporary file of an output appears in `dir` while
/// `child` runs, stops the child (SIGSTOP) and gives the temporary's name,
/// or `None` when the child ended first. `want` picks the temporaries
/// to wait for.
fn stop_while_writing(child: &mut std::process::Child, dir: &Path, want: &dyn Fn(&str) -> bool) -> Option<String> {
    loop {
        if let Some(t) = temporaries(dir).into_iter().find(|t| want(t)) {
            signal(child.id(), "-STOP");
            if dir.join(&t).exists() {
                return Some(t);
            }
            signal(child.id(), "-CONT");
        }
        if child.try_wait().unwrap().is_some() {
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// Sends `sig` (`-STOP`, `-TERM`, …) to process `pid`.
fn signal(pid: u32, sig: &str) {
    let s = Command::new("kill").args([sig, &pid.to_string()]).status().expect("running kill");
    assert!(s.success(), "kill {sig} {pid}");
}

/// A run killed (SIGKILL) while it writes an output leaves its temporary;
/// the next run writing to the same folder removes it and says so.
#[test]
fn a_killed_runs_temporary_is_removed_by_the_next_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["run", "builtin:torus", "-r", "160", "--gamma", "0.2,0.4,0.6,0.8", "-q", "-o", "k.vdb"];
    // The window is short (a file's write): a run that ends before it was
    // caught is run again, on a machine busy enough to need it.
    let (mut child, tmp) = (1..=5)
        .find_map(|_| {
            let mut child = Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(d).spawn().unwrap();
            // Not the scratch files, which are unlinked the moment they are made.
            stop_while_writing(&mut child, d, &|t| !t.starts_with(".medzone-")).map(|t| (child, t))
        })
        .expect("five runs ended before a temporary was seen");
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(d.join(&tmp).exists(), "{tmp} is gone with the killed run");
    let said = ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", "other.vdb"], d));
    assert!(temporaries(d).is_empty(), "{:?} left; stdout {said}", temporaries(d));
    assert!(said.contains("removed") && said.contains(&tmp), "{said}");
}

/// SIGTERM or SIGINT while a run writes its second γ's file: the process
/// ends by that signal, its temporary files are gone, the files in place
/// are complete, and with `--cache` a run started again keeps the first
/// γ's file and gives the same bytes as a run never stopped.
#[test]
fn signals_remove_temporaries_and_keep_what_resumes() {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |out: &str, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["run", "builtin:torus", "-r", "160", "--gamma", "0.3,0.7", "-q", "-o", out].map(String::from).to_vec();
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let files = |stem: &str| -> Vec<PathBuf> { (1..=2).map(|i| d.join(format!("{stem}_{i:04}.vdb"))).collect() };
    ok(&medzone(&run("ref.vdb", &[]).iter().map(String::as_str).collect::<Vec<_>>(), d));
    let want: Vec<Vec<u8>> = files("ref").iter().map(|p| std::fs::read(p).unwrap()).collect();
    for (sig, name, number) in [("-TERM", "SIGTERM", libc::SIGTERM), ("-INT", "SIGINT", libc::SIGINT)] {
        let stem = format!("s{number}");
        let args = run(&format!("{stem}.vdb"), &["--cache", "cache"]);
        let second = format!("{stem}_0002.vdb");
        // The window is short (a file's write): a run that ends before it
        // was caught is run again from scratch.
        let (child, tmp) = (1..=5)
            .find_map(|_| {
                for p in files(&stem) {
                    let _ = std::fs::remove_file(p);
                }
                let _ = std::fs::remove_dir_all(d.join("cache"));
                let mut command = Command::new(env!("CARGO_BIN_EXE_medzone"));
                command.args(&args).current_dir(d).stderr(std::process::Stdio::piped());
                // A test run started in the background inherits SIGINT as
                // ignored, which medzone keeps (as under nohup): give the
                // child the default actions this test is about.
                // SAFETY: only async-signal-safe calls between fork and exec.
                unsafe {
                    std::os::unix::process::CommandExt::pre_exec(&mut command, || {
                        libc::signal(libc::SIGINT, libc::SIG_DFL);
                        libc::signal(libc::SIGTERM, libc::SIG_DFL);
                        Ok(())
                    });
                }
                let mut child = command.spawn().unwrap();
                stop_while_writing(&mut child, d, &|t| t.contains(&second)).map(|t| (child, t))
            })
            .expect("five runs ended before their second file was written");
        signal(child.id(), sig);
        signal(child.id(), "-CONT");
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.signal(), Some(number), "{name}: {:?}; stderr {err}", out.status);
        assert!(err.contains(&format!("stopped by {name}")), "{name}: {err}");
        assert!(temporaries(d).is_empty(), "{name}: {:?} left (was writing {tmp})", temporaries(d));
        for (p, w) in files(&stem).iter().zip(&want) {
            if p.exists() {
                assert!(&std::fs::read(p).unwrap() == w, "{name}: {} is partial", p.display());
            }
        }
        let report = format!("{stem}.json");
        ok(&medzone(&run(&format!("{stem}.vdb"), &["--cache", "cache", "--report", &report]).iter().map(String::as_str).collect::<Vec<_>>(), d));
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join(&report)).unwrap()).unwrap();
        assert!(r["cache"]["resumed_zones"].as_u64().unwrap() >= 1, "{name}: the first γ was not kept: {}", r["cache"]);
        let got: Vec<Vec<u8>> = files(&stem).iter().map(|p| std::fs::read(p).unwrap()).collect();
        assert!(got == want, "{name}: the resumed run's files differ from the reference");
    }
}

/// A closed pipe ends the program quietly: `inspect`, `topology` and
/// `builtins` exit 0 with nothing on stderr, as if their reader (`| head`)
/// had read all it wanted; a command writing files (its stdout closed, or
/// its stderr when it warns) stops with status 141 and leaves no
/// temporary or partial file.
#[test]
fn closed_pipes_end_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "open.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
    ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", "t.vdb"], d));
    let closed = || {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        std::process::Stdio::from(writer)
    };
    for args in [vec!["inspect", "t.vdb"], vec!["topology", "t.vdb", "--grid", "df"], vec!["builtins"]] {
        let out = Command::new(env!("CARGO_BIN_EXE_medzone")).args(&args).current_dir(d).stdout(closed()).output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{args:?}: {:?}, stderr {}", out.status, String::from_utf8_lossy(&out.stderr));
        assert!(out.stderr.is_empty(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let out =
        Command::new(env!("CARGO_BIN_EXE_medzone")).args(["run", "builtin:torus", "-r", "32", "-o", "r.vdb"]).current_dir(d).stdout(closed()).output().unwrap();
    assert_eq!(out.status.code(), Some(141), "run: {:?}, stderr {}", out.status, String::from_utf8_lossy(&out.stderr));
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
    let out =
        Command::new(env!("CARGO_BIN_EXE_medzone")).args(["sdf", "open.off", "-r", "16", "-o", "o.vdb"]).current_dir(d).stderr(closed()).output().unwrap();
    assert_eq!(out.status.code(), Some(141), "sdf with a warning: {:?}", out.status);
    assert_eq!(names(d), ["open.off", "t.vdb"]);
}

/// `sdf` creates a missing output folder as `run` does, and `run` creates
/// those of `--report` and `--ma-points` too, before any work.
#[test]
fn missing_output_folders_are_created() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", "new/deeper/t.vdb"], d));
    read_file(&d.join("new/deeper/t.vdb")).unwrap();
    ok(&medzone(&["mesh", "builtin:torus", "--resolution", "8", "-o", "m/t.stl"], d));
    ok(&medzone(&["run", "builtin:torus", "-r", "16", "-o", "a/t.vdb", "--report", "b/r.json", "--ma-points", "c/ma.ply"], d));
    for f in ["m/t.stl", "a/t.vdb", "b/r.json", "c/ma.ply"] {
        assert!(file_type(&d.join(f)).is_file(), "{f}");
    }
}

/// Output names up to 255 bytes work for every writer (the temporaries'
/// names stay within the limit), and a family whose numbered names would
/// be longer is refused before any work.
#[test]
fn output_names_up_to_the_file_system_limit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let name = |c: &str, len: usize, ext: &str| c.repeat(len - ext.len()) + ext;
    let vdb = name("a", 255, ".vdb");
    ok(&medzone(&["sdf", "builtin:torus", "-r", "16", "-o", &vdb], d));
    read_file(&d.join(&vdb)).unwrap();
    let stl = name("m", 255, ".stl");
    ok(&medzone(&["mesh", "builtin:torus", "--resolution", "8", "-o", &stl], d));
    let (one, report, ply) = (name("o", 255, ".vdb"), name("r", 255, ".json"), name("p", 255, ".ply"));
    ok(&medzone(&["run", "builtin:torus", "-r", "16", "-o", &one, "--report", &report, "--ma-points", &ply], d));
    // `_0001` makes 250 bytes 255.
    let family = name("f", 250, ".vdb");
    ok(&medzone(&["run", "builtin:torus", "-r", "16", "--gamma", "0.3,0.6", "-o", &family], d));
    let numbered = |f: &str, i: usize| f.replace(".vdb", &format!("_{i:04}.vdb"));
    for i in 1..=2 {
        read_file(&d.join(numbered(&family, i))).unwrap();
    }
    let mut want = vec![vdb, stl, one, report, ply, numbered(&family, 1), numbered(&family, 2)];
    want.sort();
    assert_eq!(names(d), want);
    let long = name("g", 251, ".vdb");
    refused(&["run", "builtin:torus", "-r", "16", "--gamma", "0.3,0.6", "-o", &long], d, "256 bytes, longer than the 255");
    assert_eq!(names(d).len(), 7);
}

/// Runs the binary, killing it after `secs` seconds: `None` when it was
/// still running then (a hang, or a cost out of proportion to the input).
fn medzone_within(args: &[&str], cwd: &Path, secs: u64) -> Option<Output> {
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let mut child = Command::new(env!("CARGO_BIN_EXE_medzone"))
        .args(args)
        .current_dir(cwd)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning medzone");
    let deadline = Instant::now() + Duration::from_secs(secs);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(child.wait_with_output().unwrap())
}

/// `out` ended with exit status 2 and exactly one line on stderr, an
/// `error:` line containing `expect`; returns that line.
fn one_error_line(out: &Output, expect: &str, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{what}: exit status; stderr {err:?}");
    assert!(err.starts_with("error: ") && err.trim_end().lines().count() == 1, "{what}: not one error line: {err:?}");
    assert!(err.contains(expect), "{what}: expected {expect:?} in {err:?}");
    err
}

/// A mesh as OFF text.
fn off_text(vertices: &[glam::DVec3], triangles: &[[u32; 3]]) -> String {
    let mut s = format!("OFF\n{} {} 0\n", vertices.len(), triangles.len());
    for v in vertices {
        s += &format!("{:?} {:?} {:?}\n", v.x, v.y, v.z);
    }
    for t in triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s
}

#[test]
fn argument_errors_are_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tetra = write(d, "tetra.off", TETRA_OFF.as_bytes());
    let t = tetra.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["sdf", t, "-o", "x.vdb", "-r", "-5"], "-5"),
        (vec!["--memory-limit", "foo", "run", "builtin:box", "-r", "16", "-o", "x.vdb"], "not a size"),
        (vec!["sdf", t, "-o", "x.vdb", "-r", "abc"], "abc"),
        (vec!["sdf", t, "-o", "x.vdb"], "--resolution"),
        (vec!["sdf", t, "-o", "x.vdb", "-r", "16", "--voxel-size", "0.1"], "cannot be used with"),
        (vec!["sdf", t, "-r", "16"], "--output"),
        (vec!["sdf"], "required"),
        (vec!["frobnicate"], "frobnicate"),
        (vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--ma", "nope"], "nope"),
        (vec!["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--bogus"], "--bogus"),
        (vec!["--threads", "many", "run", "builtin:box", "-o", "x.vdb", "-r", "16"], "many"),
        (vec!["mesh", "builtin:box", "-o", "x.stl", "--resolution", "-3"], "-3"),
        (vec!["topology"], "required"),
        (vec!["inspect", "a.vdb", "b.vdb"], "b.vdb"),
        (vec![], "command"),
    ];
    for (args, expect) in &cases {
        one_error_line(&medzone(args, d), expect, &format!("{args:?}"));
    }
    // Help and version still print in full and succeed.
    for args in [vec!["--help"], vec!["run", "--help"], vec!["help", "sdf"]] {
        let text = ok(&medzone(&args, d));
        assert!(text.contains("Usage:"), "{args:?}: {text}");
    }
    assert!(ok(&medzone(&["--version"], d)).starts_with("medzone "));
}

#[test]
fn limits_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |args: &[&str]| medzone_within(args, d, 30).unwrap_or_else(|| panic!("{args:?} still running after 30 s"));
    // Lattices that cannot be represented.
    for (size, expect) in [("1e300", "fewer than 2 voxels"), ("1e-30", "voxel size"), ("inf", "voxel size"), ("5", "fewer than 2 voxels")] {
        let out = run(&["sdf", "builtin:box", "-o", "x.vdb", "--voxel-size", size]);
        one_error_line(&out, expect, size);
    }
    let scaled = |s: &str| format!("OFF\n4 4 0\n0 0 0\n{s} 0 0\n0 {s} 0\n0 0 {s}\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n");
    let tiny = write(d, "tiny.off", scaled("1e-30").as_bytes());
    let out = run(&["run", tiny.to_str().unwrap(), "-o", "x.vdb", "-r", "16", "--report", "r.json"]);
    one_error_line(&out, "voxel size", "a tetrahedron of size 1e-30");
    assert!(String::from_utf8_lossy(&out.stdout).is_empty(), "work started: {}", String::from_utf8_lossy(&out.stdout));
    let huge = write(d, "huge.off", scaled("1e300").as_bytes());
    one_error_line(&run(&["sdf", huge.to_str().unwrap(), "-o", "x.vdb", "-r", "16"]), "too large", "a tetrahedron of size 1e300");
    // Families of more than 10,000 members.
    for g in ["0:1:1e-9", "0:1:0.00001", "0:1:0"] {
        one_error_line(&run(&["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--gamma", g]), "--gamma", g);
    }
    let list = vec!["0.5"; 10_001].join(",");
    one_error_line(&run(&["run", "builtin:box", "-o", "x.vdb", "-r", "16", "--gamma", &list]), "10000", "a list of 10,001");
    assert!(!d.join("x.vdb").exists());
    // Absurd thread counts are capped, with a warning.
    let out = run(&["--threads", "1000000", "sdf", "builtin:box", "-o", "t.vdb", "-r", "16"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.starts_with("warning: --threads 1000000") && err.lines().count() == 1, "{err}");
}

#[test]
fn costs_follow_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // One polygon of 200,000 corners (a wavy disc).
    let n = 200_000;
    let mut obj = String::new();
    for i in 0..n {
        let a = i as f64 / n as f64 * std::f64::consts::TAU;
        obj += &format!("v {} {} {}\n", a.cos(), a.sin(), 0.1 * (7.0 * a).sin());
    }
    obj += "f";
    for i in 1..=n {
        obj += &format!(" {i}");
    }
    obj += "\n";
    let poly = write(d, "poly.obj", obj.as_bytes());
    let out = medzone_within(&["sdf", poly.to_str().unwrap(), "-o", "p.vdb", "-r", "16"], d, 60).expect("a 200k-gon still reading after 60 s");
    ok(&out);
    // One tetrahedron's faces repeated 20,000 times, and some degenerate ones.
    let (v, t): (Vec<glam::DVec3>, Vec<[u32; 3]>) =
        (vec![glam::DVec3::ZERO, glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z], vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]);
    let mut many: Vec<[u32; 3]> = Vec::new();
    for k in 0..20_000 {
        many.extend(t.iter().map(|f| if k % 2 == 0 { *f } else { [f[1], f[2], f[0]] }));
    }
    many.extend([[0, 0, 1], [1, 2, 1]]);
    let dup = write(d, "dup.off", off_text(&v, &many).as_bytes());
    let out = medzone_within(&["sdf", dup.to_str().unwrap(), "-o", "dup.vdb", "-r", "16"], d, 30)
        .expect("80,000 triangles of one tetrahedron still running after 30 s");
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("dropped 2 degenerate and 79996 duplicate triangles"), "{err}");
    // The same level set as the tetrahedron once.
    let once = write(d, "once.off", TETRA_OFF.as_bytes());
    ok(&medzone(&["sdf", once.to_str().unwrap(), "-o", "once.vdb", "-r", "16"], d));
    assert_eq!(ours(&d.join("dup.vdb"), "df"), ours(&d.join("once.vdb"), "df"));
}

/// A VDB file of one float grid named `g`.
fn vdb_with(path: &Path, class: GridClass, tree: medzone::tree::Tree) {
    let grid = medzone::vdb::Grid { name: "g".into(), class, transform: medzone::vdb::Transform::uniform(0.1), tree, metadata: Vec::new() };
    medzone::vdb::write_file(path, &[&grid], &medzone::vdb::WriteOptions::default()).unwrap();
}

#[test]
fn vdb_files_never_panic_or_hang() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Voxels at both ends of the coordinate range, and at 0.
    for class in [GridClass::LevelSet, GridClass::FogVolume] {
        let mut far = medzone::tree::Tree::new(0.3);
        for c in [[i32::MIN, i32::MIN, i32::MIN], [0, 0, 0], [i32::MAX, i32::MAX, i32::MAX]] {
            far.set_voxel(c, -0.1, true);
        }
        let name = format!("far_{}.vdb", class.as_str().replace(' ', "_"));
        vdb_with(&d.join(&name), class, far);
        ok(&medzone(&["inspect", &name], d));
        let out = medzone_within(&["topology", &name, "--grid", "g"], d, 30).expect("topology still running after 30 s");
        one_error_line(&out, "too large", &name);
    }
    // A level set whose background is not positive: every voxel is inside.
    for bg in [0.0f32, -0.3, f32::NAN] {
        let mut t = medzone::tree::Tree::new(bg);
        t.set_voxel([0, 0, 0], -0.1, true);
        vdb_with(&d.join("bg.vdb"), GridClass::LevelSet, t);
        ok(&medzone(&["inspect", "bg.vdb"], d));
        let out = medzone_within(&["topology", "bg.vdb", "--grid", "g"], d, 30).expect("topology still running after 30 s");
        one_error_line(&out, "background", &format!("background {bg}"));
    }
    // A lone voxel far out still works.
    let mut t = medzone::tree::Tree::new(0.3);
    t.set_voxel([-2_000_000_000, 5, 1_999_999_999], -0.1, true);
    vdb_with(&d.join("one.vdb"), GridClass::LevelSet, t);
    let text = ok(&medzone(&["topology", "one.vdb", "--grid", "g"], d));
    assert!(text.contains("1 inside voxels") && text.contains("b0 = 1"), "{text}");
}

#[test]
fn inside_out_and_empty_solids() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (v, t) = medzone::testmesh::torus(1.0, 0.4, 48, 24);
    let inward: Vec<[u32; 3]> = t.iter().map(|f| [f[0], f[2], f[1]]).collect();
    let outward = write(d, "out.off", off_text(&v, &t).as_bytes());
    let closed_in = write(d, "in.off", off_text(&v, &inward).as_bytes());
    // Open (a strip of triangles gone), both ways round.
    let open_out = write(d, "open_out.off", off_text(&v, &t[40..]).as_bytes());
    let open_in = write(d, "open_in.off", off_text(&v, &inward[40..]).as_bytes());
    let sdf = |input: &Path, out: &str| {
        let o = medzone(&["sdf", input.to_str().unwrap(), "-o", out, "-r", "40"], d);
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert_eq!(sdf(&outward, "out.vdb"), "", "an outward closed mesh has nothing to warn about");
    let w = sdf(&closed_in, "in.vdb");
    assert!(w.contains("wound inward") && w.contains("flipped"), "{w}");
    assert_eq!(ours(&d.join("in.vdb"), "df"), ours(&d.join("out.vdb"), "df"), "the flipped mesh is the outward one");
    sdf(&open_out, "open_out.vdb");
    let w = sdf(&open_in, "open_in.vdb");
    assert!(w.contains("orientation"), "{w}");
    let (a, b) = (ours(&d.join("open_in.vdb"), "df").0, ours(&d.join("open_out.vdb"), "df").0);
    // The same voxels, signs and (to rounding) values either way round.
    assert_eq!(a.len(), b.len());
    for (c, x) in &a {
        let y = b.get(c).copied().unwrap_or(f32::NAN);
        // On the surface itself (|d| at most the inside floor, 2⁻¹⁰ voxel)
        // the side is a tie either way round.
        let on_surface = x.abs().max(y.abs()) <= 1e-4;
        assert!(on_surface || x.signum() == y.signum() && (x - y).abs() <= 1e-6, "{c:?}: {x} against {y}");
    }
    assert!(a.values().any(|&x| x < 0.0), "the open torus has an inside");
    // The whole family from the inward open mesh is not empty.
    let o = medzone(&["run", open_in.to_str().unwrap(), "-o", "z.vdb", "-r", "40"], d);
    let text = ok(&o);
    assert!(!text.contains(" 0 voxels in Ω"), "{text}");
    // A flat sheet has no inside: an error, and no file.
    let sheet = write(d, "sheet.off", b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n");
    for cmd in ["sdf", "run"] {
        let o = medzone(&[cmd, sheet.to_str().unwrap(), "-o", "s.vdb", "-r", "16"], d);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {err}");
        let last = err.trim_end().lines().last().unwrap_or_default().to_string();
        assert!(last.starts_with("error: ") && last.contains("empty"), "{cmd}: {err}");
        assert!(!d.join("s.vdb").exists(), "{cmd} wrote a file");
    }
}

/// `--shard-size`: a solid within one shard gives the bytes of one global
/// order; one cut by seams keeps Ω's topology in every zone and gives the
/// same bytes on one thread and two (on the clean gear they are even the
/// bytes of one global order, as on the other clean builtins at 96³); a
/// size that is not a multiple of 64 is refused.
#[test]
fn runs_in_shards() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |name: &str, extra: &[&str]| -> Vec<u8> {
        let mut args = vec!["run", "builtin:gear", "-r", "96", "--gamma", "0.5", "-o", name, "--report"];
        let report = format!("{name}.json");
        args.push(&report);
        args.extend_from_slice(extra);
        ok(&medzone(&args, d));
        std::fs::read(d.join(name)).unwrap()
    };
    let whole = run("whole.vdb", &[]);
    assert!(run("one.vdb", &["--shard-size", "128"]) == whole, "a solid within one shard changed");
    let cut = run("cut.vdb", &["--shard-size", "64"]);
    assert!(run("cut1.vdb", &["--shard-size", "64", "--threads", "1"]) == cut, "shards differ with the thread count");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("cut.vdb.json")).unwrap()).unwrap();
    assert_eq!(r["shard_size"], 64);
    assert_eq!(r["zones"][0]["betti"], r["domain_betti"]);
    let w: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("whole.vdb.json")).unwrap()).unwrap();
    assert!(w["shard_size"].is_null());
    refused(&["run", "builtin:gear", "-r", "32", "-o", "x.vdb", "--shard-size", "100"], d, "--shard-size must be a multiple of 64");
}
