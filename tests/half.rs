//! `--half`: the grids of `sdf` and `run` stored as 16-bit halves, as
//! OpenVDB's `saveFloatAsHalf` stores them. OpenVDB itself (pyopenvdb and
//! `vdb_print`, which FAIL, never skip, when missing) reads the same active
//! voxels as in the full-precision file, each value that value rounded to
//! half precision, with the background rounded too and the grid class
//! kept; our reader reads the files back alike.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use half::f16;
use medzone::vdb::{read_file, MetaValue, ReadGrid};

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().expect("spawning medzone")
}

fn ok(out: &Output) {
    assert!(out.status.success(), "medzone failed: {}", String::from_utf8_lossy(&out.stderr));
}

fn half(v: f32) -> f32 {
    f16::from_f32(v).to_f32()
}

/// Compares the grid `name` of the half file with that of the full one.
fn check(full: &Path, halved: &Path, name: &str) {
    let f = read_file(full).unwrap();
    let h = read_file(halved).unwrap();
    let grid = |file: &medzone::vdb::VdbFile| -> ReadGrid { file.grids.iter().find(|g| g.info.name == name).unwrap().clone() };
    let (fg, hg) = (grid(&f), grid(&h));
    assert!(!fg.info.half_float && hg.info.half_float, "{name}");
    assert_eq!(hg.info.type_name, "Tree_float_5_4_3");
    let meta = |g: &ReadGrid, k: &str| g.info.metadata.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
    assert_eq!(meta(&hg, "is_saved_as_half_float"), Some(MetaValue::Bool(true)), "{name}");
    assert_eq!(meta(&fg, "is_saved_as_half_float"), None, "{name}");
    let (ft, ht) = (fg.tree.as_ref().unwrap(), hg.tree.as_ref().unwrap());
    assert_eq!(ht.background.to_bits(), half(ft.background).to_bits(), "{name}: background");
    // Our reader: every active value rounded, and inactive ones too (the
    // signs of a level set's outside and inside).
    let mut full_active = std::collections::HashMap::new();
    ft.for_each_active(|c, span, v| {
        assert_eq!(span, 1);
        full_active.insert(c, v);
        assert_eq!(ht.get(c).to_bits(), half(v).to_bits(), "{name} at {c:?}");
    });
    for l in ft.leaves() {
        for n in 0..512 {
            let c = l.coord(n);
            assert_eq!(ht.get(c).to_bits(), half(l.values[n]).to_bits(), "{name} at {c:?}");
        }
    }
    assert_eq!(ht.active_voxel_count(), ft.active_voxel_count(), "{name}");
    // OpenVDB.
    let (theirs, line) = common::openvdb_active(halved, name);
    assert_eq!(theirs.len(), full_active.len(), "{name}: OpenVDB's active voxel count");
    for (c, v) in &full_active {
        assert_eq!(theirs.get(c).map(|x| x.to_bits()), Some(half(*v).to_bits()), "{name} at {c:?}: OpenVDB's value");
    }
    let class = fg.info.class.unwrap().as_str();
    let fields: Vec<&str> = line.rsplitn(3, ' ').collect();
    assert_eq!(fields.len(), 3, "{line}");
    assert_eq!(fields[2], class, "{name}: OpenVDB's class");
    assert_eq!(fields[1].parse::<f64>().unwrap(), fg.info.transform.scale[0], "{name}: voxel size");
    assert_eq!(fields[0].parse::<f64>().unwrap(), half(ft.background) as f64, "{name}: OpenVDB's background");
}

fn vdb_print_reads(path: &Path, grids: &[&str]) {
    let out = Command::new("vdb_print").arg("-l").arg(path).output().expect("vdb_print (libopenvdb-tools)");
    assert!(out.status.success() && out.stderr.is_empty(), "vdb_print: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for g in grids {
        assert!(text.contains(&format!("Name: {g}")), "vdb_print does not list grid {g}");
    }
    assert!(text.contains("is_saved_as_half_float: true"), "{text}");
}

#[test]
fn half_files_read_as_rounded_values_by_openvdb() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // `sdf` with each codec.
    for codec in ["blosc", "zip", "none"] {
        let (full, halved) = (format!("sdf_{codec}.vdb"), format!("sdf_{codec}_half.vdb"));
        ok(&medzone(&["sdf", "builtin:torus", "-r", "40", "--codec", codec, "-o", &full, "-q"], d));
        ok(&medzone(&["sdf", "builtin:torus", "-r", "40", "--codec", codec, "--half", "-o", &halved, "-q"], d));
        check(&d.join(&full), &d.join(&halved), "df");
        let (a, b) = (std::fs::metadata(d.join(&full)).unwrap().len(), std::fs::metadata(d.join(&halved)).unwrap().len());
        assert!(b < a, "{codec}: half {b} bytes, full {a}");
    }
    vdb_print_reads(&d.join("sdf_blosc_half.vdb"), &["df"]);
    // `run` with every grid: the level sets, the axis and the kernel fog.
    let run = |extra: &[&str], out: &str| {
        let mut args = vec!["run", "builtin:torus", "-r", "40", "--gamma", "0.5", "--kernel-grid", "-o", out, "-q"];
        args.extend_from_slice(extra);
        ok(&medzone(&args, d));
    };
    run(&[], "run.vdb");
    run(&["--half"], "run_half.vdb");
    for g in ["mz", "df", "ma", "mz_kernel"] {
        check(&d.join("run.vdb"), &d.join("run_half.vdb"), g);
    }
    vdb_print_reads(&d.join("run_half.vdb"), &["mz", "df", "ma", "mz_kernel"]);
    // Rounding keeps every sign (a negative value never becomes −0), so
    // the slices of both files are the same picture.
    for (f, png) in [("run.vdb", "full.png"), ("run_half.vdb", "half.png")] {
        ok(&medzone(&["preview", f, "-o", png, "-q"], d));
    }
    assert_eq!(std::fs::read(d.join("full.png")).unwrap(), std::fs::read(d.join("half.png")).unwrap());
}
