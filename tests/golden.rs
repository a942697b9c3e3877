//! Golden hashes of the binary's outputs: a change to any output byte of
//! nine reference runs fails this test.
//!
//! The nine cases (`CASES`) are the reference outputs the README's
//! performance section names: builtins (the soccer ball, `fin` with its
//! one-voxel plate), a mesh (`builtin:genus3` through `medzone mesh`, read
//! back as STL), both MA rules (every other case is `--ma feature`; one
//! `--ma laplacian`), the thinnings besides the default `full`
//! (`--thin anchored`, `--thin off`), `--kernel-grid`, `--regularize` and
//! `--ma-points`, at 64³ with one or two γ. `tests/golden/hashes.txt`
//! holds the xxh3-64 of every file each plain run writes (the per-γ VDB
//! files, the `--ma-points` PLY, and the mesh the mesh case generates);
//! the JSON report holds timings and is not hashed. The set of files must
//! match too: a file missing, or one more (a temporary left behind), fails.
//!
//! Every case is also run, and must give exactly the same bytes:
//! - **spilled**: `--threads 1 --memory-limit 32MiB`. The binary always
//!   keeps the level sets, DF, MA points, `ma` grid and kernel index in
//!   scratch files (the report's `scratch_bytes`, asserted non-zero; there
//!   is no in-memory mode to compare with); the budget shrinks the DF
//!   block cache thinning reads the spilled DF through from 2¹⁷ to 2¹¹
//!   blocks (direct-mapped, so colliding blocks are evicted and read
//!   back), and one thread instead of all cores checks that the bytes do
//!   not depend on the thread count;
//! - **cached**: `--threads 3 --cache DIR`, once filling the cache and
//!   once again, the outputs deleted first, served from it (the report's
//!   `cache.hit`), so the zones are rewritten from the cached stages;
//! - **resumed**: a cached run killed with SIGKILL once a checkpoint is
//!   committed (the process is stopped, the checkpoint checked, then
//!   killed), then started again: the distance/medial tiles, a thinning
//!   snapshot or a zone's kernel-search tiles (each case picks one,
//!   `Kill`), and the report must say that they were resumed.
//!
//! `UPDATE_GOLDEN=1 cargo test --test golden` rewrites the hash file from
//! the plain runs (the variants are still compared to them). Do that only
//! for a change meant to alter the outputs, and say so in its commit.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::Duration;

/// The checked-in hashes: `case file xxh3-64` per line.
const HASH_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/hashes.txt");

/// Lattice of every case (voxels along the longest side).
const RESOLUTION: &str = "64";

/// The mesh case's input: `medzone mesh builtin:genus3 --resolution 48`.
const MESH: &str = "genus3.stl";

/// Where a resumed run is killed: once this checkpoint is committed.
#[derive(Clone, Copy, Debug)]
enum Kill {
    /// The shared stages' checkpoint (distance and medial tiles).
    Tiles,
    /// A thinning snapshot (the run uses `--snapshot-interval 0`).
    Thinning,
    /// A γ's kernel-search checkpoint.
    Zone,
}

struct Case {
    name: &'static str,
    /// `builtin:NAME`, or [`MESH`] (generated in the run's folder).
    input: &'static str,
    gammas: &'static str,
    extra: &'static [&'static str],
    /// Also write `--ma-points NAME.ply`.
    ma_points: bool,
    kill: Kill,
}

const CASES: &[Case] = &[
    Case { name: "soccer-ball", input: "builtin:soccer-ball", gammas: "0.3,0.8", extra: &[], ma_points: false, kill: Kill::Thinning },
    Case { name: "fin", input: "builtin:fin", gammas: "0.5", extra: &[], ma_points: false, kill: Kill::Tiles },
    Case { name: "genus3-mesh", input: MESH, gammas: "0.2,0.6", extra: &[], ma_points: false, kill: Kill::Zone },
    Case { name: "laplacian", input: "builtin:gear", gammas: "0.5", extra: &["--ma", "laplacian"], ma_points: false, kill: Kill::Tiles },
    Case { name: "thin-anchored", input: "builtin:torus", gammas: "0.5", extra: &["--thin", "anchored"], ma_points: false, kill: Kill::Thinning },
    Case { name: "thin-off", input: "builtin:lblock", gammas: "0.3,0.7", extra: &["--thin", "off"], ma_points: false, kill: Kill::Zone },
    Case { name: "kernel-grid", input: "builtin:gear", gammas: "0.3,0.7", extra: &["--kernel-grid"], ma_points: false, kill: Kill::Zone },
    Case { name: "regularize", input: "builtin:cylinder", gammas: "0.5", extra: &["--regularize"], ma_points: false, kill: Kill::Tiles },
    Case { name: "ma-points", input: "builtin:genus3", gammas: "0.2,0.6", extra: &[], ma_points: true, kill: Kill::Thinning },
];

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_medzone"))
}

fn ok(what: &str, out: Output) -> Output {
    assert!(out.status.success(), "{what}: medzone failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    out
}

fn report(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap()
}

/// One case's folder: the mesh input (if any) at its root, which is the
/// binary's working folder, so that the input's name (in the metadata and
/// the PLY's comments) is the same wherever the test runs.
struct Work {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

impl Work {
    fn new() -> Work {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        Work { _dir: dir, root }
    }

    /// `run` arguments of `case` writing into `out` (a new folder), with
    /// `extra` appended.
    fn args(&self, case: &Case, out: &Path, rep: &Path, extra: &[&str]) -> Vec<String> {
        std::fs::create_dir_all(out).unwrap();
        let mut a: Vec<String> = ["-q", "run", case.input, "-r", RESOLUTION, "--gamma", case.gammas].map(String::from).to_vec();
        a.extend(case.extra.iter().map(|s| s.to_string()));
        a.extend(["-o".into(), out.join(format!("{}.vdb", case.name)).display().to_string()]);
        if case.ma_points {
            a.extend(["--ma-points".into(), out.join(format!("{}.ply", case.name)).display().to_string()]);
        }
        a.extend(["--report".into(), rep.display().to_string()]);
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    }

    fn command(&self, args: &[String]) -> Command {
        let mut c = bin();
        c.current_dir(&self.root).args(args);
        c
    }

    fn run(&self, what: &str, args: &[String]) -> Output {
        ok(what, self.command(args).output().expect("spawning medzone"))
    }
}

/// The xxh3-64 of every file in `dir`, by name.
fn hashes(dir: &Path) -> BTreeMap<String, String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p.file_name().unwrap().to_string_lossy().into_owned(), format!("{:016x}", xxhash_rust::xxh3::xxh3_64(&bytes)))
        })
        .collect()
}

/// The hash file: case → file → hash.
type Golden = BTreeMap<String, BTreeMap<String, String>>;

fn read_golden() -> Golden {
    let mut g = Golden::new();
    let Ok(text) = std::fs::read_to_string(HASH_FILE) else { return g };
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        assert!(f.len() == 3, "{HASH_FILE}:{}: expected `case file hash`, got {line:?}", i + 1);
        g.entry(f[0].to_string()).or_default().insert(f[1].to_string(), f[2].to_string());
    }
    g
}

/// Whether `UPDATE_GOLDEN` (not empty, not `0`) asks for the hash file to be rewritten.
fn updating() -> bool {
    std::env::var_os("UPDATE_GOLDEN").is_some_and(|v| !v.is_empty() && v != "0")
}

/// Serializes the tests' rewrites of the hash file (they run in threads).
static HASH_FILE_LOCK: Mutex<()> = Mutex::new(());

/// Replaces `case`'s lines of the hash file by `files`.
fn update_golden(case: &str, files: &BTreeMap<String, String>) {
    let _guard = HASH_FILE_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let mut g = read_golden();
    g.insert(case.to_string(), files.clone());
    let mut text = String::from(
        "# xxh3-64 of every file the golden runs of tests/golden.rs write: case, file, hash.\n\
         # Regenerate only for a change meant to alter outputs: UPDATE_GOLDEN=1 cargo test --test golden\n",
    );
    for (case, files) in &g {
        for (file, hash) in files {
            text.push_str(&format!("{case} {file} {hash}\n"));
        }
    }
    std::fs::create_dir_all(Path::new(HASH_FILE).parent().unwrap()).unwrap();
    std::fs::write(HASH_FILE, text).unwrap();
}

/// Fails, naming the case, the variant and each file, unless `got` is `want`.
fn compare(case: &str, variant: &str, want: &BTreeMap<String, String>, got: &BTreeMap<String, String>) {
    if want == got {
        return;
    }
    let mut lines = Vec::new();
    for (file, w) in want {
        match got.get(file) {
            None => lines.push(format!("  {file}: missing (golden {w})")),
            Some(g) if g != w => lines.push(format!("  {file}: got {g}, golden {w}")),
            _ => {}
        }
    }
    lines.extend(got.iter().filter(|(f, _)| !want.contains_key(*f)).map(|(f, g)| format!("  {f}: not in the golden set ({g})")));
    panic!(
        "case {case}, {variant} run: the outputs differ from {HASH_FILE}:\n{}\n\
         If the change is meant to alter the outputs, regenerate the hashes with \
         `UPDATE_GOLDEN=1 cargo test --test golden` and say so in the commit.",
        lines.join("\n")
    );
}

/// Sends `sig` (`-STOP`, `-CONT`) to process `pid`.
fn signal(pid: u32, sig: &str) {
    let s = Command::new("kill").args([sig, &pid.to_string()]).status().expect("running kill");
    assert!(s.success(), "kill {sig} {pid}");
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir).into_iter().flatten().map(|e| e.unwrap().path()).collect()
}

fn ends_with(p: &Path, suffix: &str) -> bool {
    p.to_string_lossy().ends_with(suffix)
}

/// Whether the cache folder holds a committed checkpoint of the kind `kill` waits for.
fn committed(cache: &Path, kill: Kill) -> bool {
    // At least one tile: the index's 16-byte head and 36 bytes an entry,
    // the description's included.
    let holds_a_tile = |w: &Path| std::fs::metadata(w.join("index.mzi")).is_ok_and(|m| m.len() >= 16 + 36 * 2);
    let wips = |dir: &Path| entries(dir).into_iter().filter(|p| ends_with(p, ".wip"));
    match kill {
        Kill::Tiles => wips(cache).any(|w| holds_a_tile(&w)),
        Kill::Thinning => wips(cache).any(|w| w.join("thin").join("index.mzi").is_file()),
        Kill::Zone => entries(cache).into_iter().filter(|p| ends_with(p, ".zones")).any(|z| wips(&z).any(|w| holds_a_tile(&w))),
    }
}

/// Spawns `args` and SIGKILLs the run once `kill`'s checkpoint is
/// committed; false when the run ended before that could be seen.
fn kill_at_checkpoint(w: &Work, args: &[String], cache: &Path, kill: Kill) -> bool {
    let mut child = w.command(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("spawning medzone");
    while child.try_wait().unwrap().is_none() {
        if committed(cache, kill) {
            signal(child.id(), "-STOP");
            if committed(cache, kill) {
                let _ = child.kill(); // SIGKILL on Unix
                child.wait().unwrap();
                return true;
            }
            signal(child.id(), "-CONT");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    false
}

/// Runs `case` plain (its hashes are the golden ones, or become them
/// under `UPDATE_GOLDEN=1`), then spilled, cached and resumed.
fn check(case: &Case) {
    let w = Work::new();
    let name = case.name;
    let folder = |variant: &str| w.root.join(variant);
    let rep = |variant: &str| w.root.join(format!("{variant}.json"));

    // Plain.
    let mut want = BTreeMap::new();
    if case.input == MESH {
        let mesh = folder("mesh");
        std::fs::create_dir_all(&mesh).unwrap();
        w.run("mesh", &["-q", "mesh", "builtin:genus3", "--resolution", "48", "-o", "mesh/genus3.stl"].map(String::from));
        want = hashes(&mesh);
        std::fs::rename(mesh.join(MESH), w.root.join(MESH)).unwrap();
    }
    let args = w.args(case, &folder("plain"), &rep("plain"), &[]);
    w.run("plain", &args);
    want.extend(hashes(&folder("plain")));
    if updating() {
        update_golden(name, &want);
        eprintln!("{name}: wrote its hashes to {HASH_FILE}");
    } else {
        let golden = read_golden()
            .remove(name)
            .unwrap_or_else(|| panic!("case {name} has no hashes in {HASH_FILE}; generate them with `UPDATE_GOLDEN=1 cargo test --test golden`"));
        compare(name, "plain", &golden, &want);
        want = golden;
    }
    // The mesh is the mesh case's input: the variants only rewrite the runs' outputs.
    let want_run: BTreeMap<String, String> = want.into_iter().filter(|(f, _)| f != MESH).collect();

    // Spilled: a small DF block cache, one thread.
    let args = w.args(case, &folder("spilled"), &rep("spilled"), &["--threads", "1", "--memory-limit", "32MiB"]);
    w.run("spilled", &args);
    let r = report(&rep("spilled"));
    assert_eq!(r["memory_limit_bytes"], 32u64 << 20, "{name}: {r}");
    for kind in ["depth", "level_set", "largest_zone", "ma", "ma_points", "kernel_index"] {
        assert!(r["scratch_bytes"][kind].as_u64().unwrap() > 0, "{name}: nothing spilled as {kind}: {}", r["scratch_bytes"]);
    }
    compare(name, "spilled", &want_run, &hashes(&folder("spilled")));

    // Cached: filled, then read back with the outputs deleted.
    let cache = w.root.join("cache");
    let args = w.args(case, &folder("cached"), &rep("cached"), &["--threads", "3", "--cache", cache.to_str().unwrap()]);
    w.run("cache filled", &args);
    assert_eq!(report(&rep("cached"))["cache"]["hit"], false, "{name}");
    compare(name, "cache-filling", &want_run, &hashes(&folder("cached")));
    std::fs::remove_dir_all(folder("cached")).unwrap();
    let args = w.args(case, &folder("cached"), &rep("cached"), &["--threads", "3", "--cache", cache.to_str().unwrap()]);
    w.run("cache hit", &args);
    let r = report(&rep("cached"));
    assert!(r["cache"]["hit"] == true && r["cache"]["resumed_zones"] == 0, "{name}: not served from the cache: {}", r["cache"]);
    compare(name, "cached", &want_run, &hashes(&folder("cached")));

    // Resumed: killed once a checkpoint is committed, started again.
    for attempt in 0..8 {
        let variant = format!("resumed{attempt}");
        let cache = w.root.join(format!("cache-{variant}"));
        let mut extra = vec!["--cache", cache.to_str().unwrap()];
        if let Kill::Thinning = case.kill {
            extra.extend(["--snapshot-interval", "0"]);
        }
        let args = w.args(case, &folder(&variant), &rep(&variant), &extra);
        if !kill_at_checkpoint(&w, &args, &cache, case.kill) {
            continue; // the run went past the checkpoint's window; try again
        }
        assert!(!rep(&variant).exists(), "{name}: the killed run finished");
        w.run("resumed", &args);
        let c = &report(&rep(&variant))["cache"];
        let resumed = match case.kill {
            Kill::Tiles => c["resumed_distance_tiles"].as_u64().unwrap() + c["resumed_medial_tiles"].as_u64().unwrap() > 0,
            Kill::Thinning => c["resumed_thinning"] == true,
            Kill::Zone => c["resumed_zone_tiles"].as_u64().unwrap() > 0,
        };
        assert!(resumed, "{name}: killed at a committed {:?} checkpoint, but nothing of it was resumed: {c}", case.kill);
        compare(name, &format!("resumed ({:?} checkpoint)", case.kill), &want_run, &hashes(&folder(&variant)));
        return;
    }
    panic!("{name}: eight runs ended before a {:?} checkpoint could be seen committed", case.kill);
}

fn case(name: &str) -> &'static Case {
    CASES.iter().find(|c| c.name == name).unwrap()
}

#[test]
fn soccer_ball() {
    check(case("soccer-ball"));
}

#[test]
fn fin() {
    check(case("fin"));
}

#[test]
fn genus3_mesh() {
    check(case("genus3-mesh"));
}

#[test]
fn laplacian() {
    check(case("laplacian"));
}

#[test]
fn thin_anchored() {
    check(case("thin-anchored"));
}

#[test]
fn thin_off() {
    check(case("thin-off"));
}

#[test]
fn kernel_grid() {
    check(case("kernel-grid"));
}

#[test]
fn regularize() {
    check(case("regularize"));
}

#[test]
fn ma_points() {
    check(case("ma-points"));
}

/// The hash file holds exactly the nine cases (none left over from a case
/// renamed or removed).
#[test]
fn hash_file_has_exactly_the_cases() {
    if updating() {
        return;
    }
    let g = read_golden();
    let names: Vec<&str> = g.keys().map(|s| s.as_str()).collect();
    let mut cases: Vec<&str> = CASES.iter().map(|c| c.name).collect();
    cases.sort();
    assert_eq!(names, cases, "{HASH_FILE} does not list the cases of tests/golden.rs; regenerate it with `UPDATE_GOLDEN=1 cargo test --test golden`");
}
