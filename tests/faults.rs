//! Faults of the machine, for real, through the binary: a full disk under
//! the output folder (the output file, the scratch files beside it) and
//! under the cache folder, read-only output and cache folders, and SIGKILL
//! at twenty points of a cached run. The disks are small tmpfs file
//! systems mounted by the test, which needs root (CI runs as root): a test
//! that cannot mount fails, it is never skipped. The reference in every
//! case is the same run on a roomy disk without a cache: a run started
//! again with room must give its bytes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Instant;

const INPUT: &str = "builtin:soccer-ball";
const RESOLUTION: &str = "64";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_medzone"))
}

/// `run` arguments writing `out` (numbered per γ when there are several),
/// with `extra` appended.
fn run_args(out: &Path, gammas: &str, extra: &[&str]) -> Vec<String> {
    run_args_at(RESOLUTION, out, gammas, extra)
}

/// [`run_args`] at resolution `res`.
fn run_args_at(res: &str, out: &Path, gammas: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["run", INPUT, "-r", res, "--gamma", gammas, "-q", "-o"].map(String::from).to_vec();
    a.push(out.to_str().unwrap().to_string());
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn run(args: &[String]) -> Output {
    bin().args(args).output().expect("spawning medzone")
}

fn ok(out: Output) -> Output {
    assert!(out.status.success(), "medzone failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Checks that a run failed as it should: status 2 and one `error:` line
/// (the runs are `-q`) holding every string of `expect`; gives the line.
fn failed(out: &Output, expect: &[&str], what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{what}: exit status; stderr {err}");
    assert!(err.starts_with("error:") && err.trim_end().lines().count() == 1, "{what}: one error line, got {err:?}");
    for e in expect {
        assert!(err.contains(e), "{what}: expected {e:?} in {err:?}");
    }
    err
}

/// The names in `dir` (hidden ones too), sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Every file under `dir`, recursively.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// The bytes of the files of a run writing `out` with `n` γ values.
fn outputs(out: &Path, n: usize) -> Vec<PathBuf> {
    if n == 1 {
        return vec![out.to_path_buf()];
    }
    let stem = out.file_stem().unwrap().to_str().unwrap();
    (1..=n).map(|i| out.with_file_name(format!("{stem}_{i:04}.vdb"))).collect()
}

fn bytes(paths: &[PathBuf]) -> Vec<Vec<u8>> {
    paths.iter().map(|p| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).collect()
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// A tmpfs of `size` bytes mounted on a fresh folder; unmounted when
/// dropped, a panicking test's too (lazily, so that a file a killed child
/// held open does not keep it mounted), before the folder is removed.
struct Tmpfs {
    dir: tempfile::TempDir,
}

fn mount(args: &[&str]) {
    let out = Command::new("mount").args(args).output().expect("running mount");
    assert!(out.status.success(), "mount {args:?} failed (these tests need root, as in CI): {}", String::from_utf8_lossy(&out.stderr));
}

impl Tmpfs {
    fn new(size: u64) -> Tmpfs {
        let dir = tempfile::tempdir().unwrap();
        mount(&["-t", "tmpfs", "-o", &format!("size={size},mode=0755"), "tmpfs", dir.path().to_str().unwrap()]);
        Tmpfs { dir }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Mounts it again with `options` (`size=…`, `ro`, `rw`), its files kept.
    fn remount(&self, options: &str) {
        mount(&["-o", &format!("remount,{options}"), self.path().to_str().unwrap()]);
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(self.dir.path()).status();
    }
}

/// Room enough for any run here.
const ROOMY: u64 = 64 << 20;

/// The output folder on a full disk: first the first scratch file does
/// not fit, then a later one (a zone's), then the output file itself
/// (sized from a reference run: every scratch file fits, with half the
/// output). Each is status 2 with one error line naming what did not fit,
/// and leaves the folder empty (no partial output, no temporary); the same
/// run with room on that disk gives the reference's bytes.
#[test]
fn full_output_disk_is_a_clear_error_and_leaves_nothing() {
    let roomy = tempfile::tempdir().unwrap();
    let reference = roomy.path().join("ref.vdb");
    let json = roomy.path().join("ref.json");
    ok(run(&run_args(&reference, "0.5", &["--report", json.to_str().unwrap()])));
    let want = std::fs::read(&reference).unwrap();
    let r = report(&json);
    let scratch: u64 = ["depth", "level_set", "largest_zone", "ma", "ma_points", "kernel_index"]
        .iter()
        .map(|k| r["scratch_bytes"][k].as_u64().unwrap_or_else(|| panic!("scratch_bytes.{k}: {r}")))
        .sum();
    let output = want.len() as u64;
    for (size, what) in [(64 << 10, "scratch file"), (scratch / 2, "scratch file"), (scratch + output / 2, "o.vdb")] {
        let disk = Tmpfs::new(size);
        let out = disk.path().join("o.vdb");
        let o = run(&run_args(&out, "0.5", &[]));
        failed(&o, &[what, "No space left on device"], &format!("a disk of {size} B"));
        assert!(names(disk.path()).is_empty(), "a disk of {size} B: left {:?}", names(disk.path()));
        disk.remount(&format!("size={ROOMY}"));
        ok(run(&run_args(&out, "0.5", &[])));
        assert!(std::fs::read(&out).unwrap() == want, "a disk of {size} B, then room: the output differs from the reference");
        assert_eq!(names(disk.path()), ["o.vdb"]);
    }
}

/// The `--cache` folder on a full disk, the output on a roomy one: where
/// the shared stages' entry does not fit (its index, then its segment) and
/// where it fits but a γ's record does not. Each is status 2 with one
/// error line naming the cache; the output folder holds no temporary and
/// only complete files; the cache holds no entry but a whole one, and
/// every resume checkpoint (`.wip`) left on the full disk is named in the
/// error line with its size. Remounted with room, the same run on the same
/// cache gives the reference's bytes, and a run after it reads the entry
/// (a hit) and gives them again.
#[test]
fn full_cache_disk_is_a_clear_error_and_damages_nothing() {
    let roomy = tempfile::tempdir().unwrap();
    let gammas = "0.3,0.7";
    let reference = roomy.path().join("ref.vdb");
    ok(run(&run_args(&reference, gammas, &[])));
    let want = bytes(&outputs(&reference, 2));
    for (k, (size, what)) in
        [(64u64 << 10, "writing the cache entry"), (256 << 10, "writing the cache entry"), (400 << 10, "in the cache")].into_iter().enumerate()
    {
        let disk = Tmpfs::new(size);
        let cache = disk.path();
        let out_dir = roomy.path().join(format!("out{k}"));
        let out = out_dir.join("o.vdb");
        let args = run_args(&out, gammas, &["--cache", cache.to_str().unwrap()]);
        let err = failed(&run(&args), &[what, "No space left on device"], &format!("a cache disk of {size} B"));
        let left = names(&out_dir);
        for (p, w) in outputs(&out, 2).iter().zip(&want) {
            if p.exists() {
                assert!(&std::fs::read(p).unwrap() == w, "a cache disk of {size} B: {} is partial", p.display());
            }
        }
        assert!(left.iter().all(|n| n.starts_with("o_") && n.ends_with(".vdb")), "a cache disk of {size} B: left {left:?}");
        // What is on the full disk: an entry only if whole (a hit below
        // checks it), no partial one, and each checkpoint named with its size.
        let files = walk(cache);
        assert!(files.iter().all(|p| !p.to_string_lossy().contains(".partial")), "a partial entry was left: {files:?}");
        let mut wips: Vec<PathBuf> = names(cache).iter().filter(|n| n.ends_with(".wip")).map(|n| cache.join(n)).collect();
        for z in names(cache).iter().filter(|n| n.ends_with(".zones")) {
            wips.extend(names(&cache.join(z)).iter().filter(|n| n.ends_with(".wip")).map(|n| cache.join(z).join(n)));
        }
        for w in &wips {
            let held: u64 = walk(w).iter().map(|p| std::fs::metadata(p).unwrap().len()).sum();
            assert!(
                err.contains(&format!("kept {held} bytes in {}", w.display())) || err.contains(&format!("and {held} bytes in {}", w.display())),
                "a cache disk of {size} B: the checkpoint {} ({held} B) is not reported: {err}",
                w.display()
            );
        }
        disk.remount(&format!("size={ROOMY}"));
        ok(run(&args));
        assert!(bytes(&outputs(&out, 2)) == want, "a cache disk of {size} B, then room: the files differ from the reference");
        let json = roomy.path().join(format!("hit{k}.json"));
        let again = out_dir.join("again.vdb");
        ok(run(&run_args(&again, gammas, &["--cache", cache.to_str().unwrap(), "--report", json.to_str().unwrap()])));
        assert_eq!(report(&json)["cache"]["hit"], true, "a cache disk of {size} B: the entry saved after it is not used");
        assert!(bytes(&outputs(&again, 2)) == want, "a cache disk of {size} B: the cached run's files differ from the reference");
    }
}

/// A read-only output folder (a tmpfs remounted read-only: permission
/// bits do not stop root) and a read-only cache folder holding an entry:
/// status 2, one error line naming the folder and the cause, and nothing
/// written anywhere (not the report or the point cloud in a writable
/// folder either).
#[test]
fn read_only_folders_are_clear_errors_and_nothing_is_written() {
    let roomy = tempfile::tempdir().unwrap();
    let side = roomy.path().join("side");
    std::fs::create_dir(&side).unwrap();
    let (json, ply) = (side.join("r.json"), side.join("ma.ply"));
    let extra = ["--report", json.to_str().unwrap(), "--ma-points", ply.to_str().unwrap()];
    let disk = Tmpfs::new(ROOMY);
    disk.remount("ro");
    let ro = disk.path().to_str().unwrap();
    for out in [disk.path().join("o.vdb"), disk.path().join("sub").join("o.vdb")] {
        let o = run(&run_args(&out, "0.5", &extra));
        failed(&o, &[ro, "Read-only file system"], &out.display().to_string());
        assert!(names(disk.path()).is_empty() && names(&side).is_empty(), "{}: written {:?} {:?}", out.display(), names(disk.path()), names(&side));
    }
    // The cache: filled while writable, then read-only.
    disk.remount("rw");
    ok(run(&run_args(&roomy.path().join("fill.vdb"), "0.5", &["--cache", ro])));
    let before: Vec<(PathBuf, Vec<u8>)> = walk(disk.path()).into_iter().map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect();
    disk.remount("ro");
    let out = side.join("o.vdb");
    let o = run(&run_args(&out, "0.5", &[&["--cache", ro][..], &extra[..]].concat()));
    failed(&o, &["cache folder", ro, "not writable", "Read-only file system"], "a read-only cache");
    assert!(names(&side).is_empty(), "a read-only cache: written {:?}", names(&side));
    let after: Vec<(PathBuf, Vec<u8>)> = walk(disk.path()).into_iter().map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect();
    assert!(before == after, "the read-only cache changed");
}

/// SIGKILL a cached run at twenty points spread over its whole length
/// (i/21 of the reference run's wall time, i = 1 … 20: the distance,
/// medial, thinning (snapshots every 20 ms), zone and write stages), each
/// in a run of its own from an empty cache, then start it again on that
/// cache: whatever the killed run left under an output's name is
/// complete, and the run started again gives the reference's bytes and
/// leaves neither a temporary in the output folder nor a checkpoint or
/// partial entry in the cache. The timing only picks the kill points; no
/// assertion depends on it.
#[test]
fn killed_anywhere_resumes_to_identical_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The demo's solid and lattice (`medzone demo`: the soccer ball at
    // 96³), three of its γ.
    let gammas = "0.2,0.5,0.8";
    let reference = d.join("ref.vdb");
    let t = Instant::now();
    ok(run(&run_args_at("96", &reference, gammas, &[])));
    let wall = t.elapsed();
    let want = bytes(&outputs(&reference, 3));
    let mut landed = 0;
    for i in 1..=20u32 {
        let point = d.join(format!("k{i}"));
        let (cache, out) = (point.join("cache"), point.join("out").join("k.vdb"));
        let args = run_args_at("96", &out, gammas, &["--cache", cache.to_str().unwrap(), "--snapshot-interval", "0.02"]);
        let mut child = bin().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        std::thread::sleep(wall.mul_f64(i as f64 / 21.0));
        if child.try_wait().unwrap().is_none() {
            landed += 1;
        }
        let _ = child.kill(); // SIGKILL on Unix
        let status = child.wait().unwrap();
        for (p, w) in outputs(&out, 3).iter().zip(&want) {
            if p.exists() {
                assert!(&std::fs::read(p).unwrap() == w, "kill {i}/21: {} is partial", p.display());
            }
        }
        let again = run(&args);
        assert!(again.status.success(), "kill {i}/21 ({status}): the run started again failed: {}", String::from_utf8_lossy(&again.stderr));
        assert!(bytes(&outputs(&out, 3)) == want, "kill {i}/21 ({status}): the files differ from the reference");
        let left = names(out.parent().unwrap());
        assert!(left.iter().all(|n| !n.ends_with(".tmp")), "kill {i}/21: temporaries left {left:?}");
        let held: Vec<PathBuf> =
            walk(&cache).into_iter().filter(|p| p.to_string_lossy().contains(".wip") || p.to_string_lossy().contains(".partial")).collect();
        assert!(held.is_empty(), "kill {i}/21: the cache still holds {held:?}");
        std::fs::remove_dir_all(&point).unwrap();
    }
    // Not asserted (it depends on the machine's load): how many kills
    // landed while the run was still going.
    eprintln!("{landed} of 20 kills landed inside the run ({wall:?} uninterrupted)");
}
