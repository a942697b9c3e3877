//! The stage cache end to end (`medzone run --cache DIR`), through the real
//! binary: reuse across γ values, resume after a real SIGKILL at several
//! points of a run, a flipped byte in a cached tile, an unusable cache
//! folder. The reference in every case is the same run without a cache:
//! outputs must be byte-identical to it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const INPUT: &str = "builtin:gear";
const RESOLUTION: &str = "112";
const GAMMAS: &str = "0.3,0.7";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_medzone"))
}

/// `run` arguments writing `out` (numbered per γ), with `extra` appended.
fn run_args(out: &Path, gammas: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["run", INPUT, "-r", RESOLUTION, "--gamma", gammas, "-q", "-o"].map(String::from).to_vec();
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

/// The per-γ files of a run writing `out` with two γ values.
fn outputs(out: &Path) -> Vec<PathBuf> {
    let stem = out.file_stem().unwrap().to_str().unwrap();
    (1..=2).map(|i| out.with_file_name(format!("{stem}_{i:04}.vdb"))).collect()
}

fn bytes(paths: &[PathBuf]) -> Vec<Vec<u8>> {
    paths.iter().map(|p| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).collect()
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Flips `bit` in the middle byte of the largest data segment of the tile
/// store in `dir`; gives the segment's path.
fn flip_a_byte_of_the_largest_segment(dir: &Path, bit: u8) -> PathBuf {
    let seg = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mzs"))
        .max_by_key(|p| std::fs::metadata(p).unwrap().len())
        .unwrap();
    let mut bytes = std::fs::read(&seg).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= bit;
    std::fs::write(&seg, &bytes).unwrap();
    seg
}

/// Sends `sig` (`-STOP`, `-CONT`) to process `pid`.
fn signal(pid: u32, sig: &str) {
    let s = Command::new("kill").args([sig, &pid.to_string()]).status().expect("running kill");
    assert!(s.success(), "kill {sig} {pid}");
}

/// A family member's zone key in the tests of checkpoints: γ and a
/// parameter text.
fn zone_key(gamma: f64, params: &str) -> medzone::cache::CacheKey {
    let mut k = medzone::cache::CacheKey::default();
    k.push("gamma", gamma);
    k.push("params", params);
    k
}

/// The reference run (no cache): its output bytes and wall time.
fn reference(dir: &Path) -> (Vec<Vec<u8>>, Duration) {
    let out = dir.join("ref.vdb");
    let t = Instant::now();
    ok(run(&run_args(&out, GAMMAS, &[])));
    (bytes(&outputs(&out)), t.elapsed())
}

#[test]
fn second_run_reuses_the_shared_stages() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let cache = d.join("cache");
    let cache_s = cache.to_str().unwrap();
    // First run: one γ, fills the cache.
    let first = d.join("first.json");
    ok(run(&run_args(&d.join("one.vdb"), "0.3", &["--cache", cache_s, "--report", first.to_str().unwrap()])));
    let r = report(&first);
    assert_eq!(r["cache"]["hit"], false, "{r}");
    assert!(r["stage_seconds"]["thinning"].is_number());
    // Second run, other γ values: reads them, skips the stages, same bytes.
    let out = d.join("two.vdb");
    let second = d.join("second.json");
    ok(run(&run_args(&out, GAMMAS, &["--cache", cache_s, "--report", second.to_str().unwrap()])));
    let r = report(&second);
    assert_eq!(r["cache"]["hit"], true, "{r}");
    let skipped: Vec<&str> = r["cache"]["skipped_stages"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    for stage in ["distance", "medial_axis", "thinning"] {
        assert!(skipped.contains(&stage), "{skipped:?}");
        assert!(r["stage_seconds"].get(stage).is_none(), "{stage} ran: {r}");
    }
    assert_eq!(bytes(&outputs(&out)), want);
    // Another parameter of the shared stages is another entry.
    let third = d.join("third.json");
    ok(run(&run_args(&d.join("three.vdb"), "0.3", &["--cache", cache_s, "--lambda", "3", "--report", third.to_str().unwrap()])));
    assert_eq!(report(&third)["cache"]["hit"], false);
}

/// SIGKILL the spawned binary at several points of a run (fractions of the
/// reference run's wall time, so in the distance, MA, thinning, zone and
/// write stages alike), then start it again: the output is byte-identical
/// to the reference, and a killed run never leaves a partial output file.
#[test]
fn killed_runs_resume_to_identical_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, wall) = reference(d);
    for (k, fraction) in [0.1, 0.3, 0.5, 0.7, 0.9].into_iter().enumerate() {
        let cache = d.join(format!("cache{k}"));
        let out = d.join(format!("killed{k}.vdb"));
        let args = run_args(&out, GAMMAS, &["--cache", cache.to_str().unwrap()]);
        let mut child = bin().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        std::thread::sleep(wall.mul_f64(fraction));
        let _ = child.kill(); // SIGKILL on Unix
        let status = child.wait().unwrap();
        // Whatever was written under the final names is complete.
        for (p, w) in outputs(&out).iter().zip(&want) {
            if p.exists() {
                assert_eq!(&std::fs::read(p).unwrap(), w, "kill at {fraction}: {} is partial", p.display());
            }
        }
        ok(run(&args));
        assert_eq!(bytes(&outputs(&out)), want, "kill at {fraction} (status {status})");
    }
}

/// SIGKILL the spawned binary as soon as thinning has finished a snapshot
/// of its state (`--snapshot-interval 0`: one between every two distance
/// buckets), then start it again: thinning resumes from the snapshot (the
/// report says so) and the output is byte-identical to the reference.
#[test]
fn killed_in_thinning_resumes_from_its_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let cache = d.join("cache");
    let out = d.join("thin.vdb");
    let rep = d.join("thin.json");
    let args = run_args(&out, GAMMAS, &["--cache", cache.to_str().unwrap(), "--snapshot-interval", "0", "--report", rep.to_str().unwrap()]);
    let mut child = bin().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let snapshot = || std::fs::read_dir(&cache).into_iter().flatten().any(|e| e.unwrap().path().join("thin").is_dir());
    while !snapshot() {
        assert!(child.try_wait().unwrap().is_none(), "the run finished before thinning wrote a snapshot");
        std::thread::sleep(Duration::from_millis(2));
    }
    let _ = child.kill(); // SIGKILL on Unix
    child.wait().unwrap();
    assert!(!rep.exists());
    ok(run(&args));
    let r = report(&rep);
    assert_eq!(r["cache"]["resumed_thinning"], true, "{r}");
    assert_eq!(r["cache"]["hit"], false, "{r}");
    assert_eq!(bytes(&outputs(&out)), want);
}

#[test]
fn flipped_byte_in_a_cached_tile_is_caught_and_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let cache = d.join("cache");
    let cache_s = cache.to_str().unwrap();
    ok(run(&run_args(&d.join("fill.vdb"), GAMMAS, &["--cache", cache_s])));
    // The entry's largest data segment: flip one byte in its middle. (The
    // entry is the folder named by the bare key; `KEY.zones` beside it
    // records the finished family members.)
    let entry = std::fs::read_dir(&cache).unwrap().map(|e| e.unwrap().path()).find(|p| p.is_dir() && p.extension().is_none()).unwrap();
    let seg = flip_a_byte_of_the_largest_segment(&entry, 0x01);
    let out = d.join("after.vdb");
    let rep = d.join("after.json");
    // Not quiet: warnings are printed then (`-q` keeps only errors).
    let args: Vec<String> = run_args(&out, GAMMAS, &["--cache", cache_s, "--report", rep.to_str().unwrap()]).into_iter().filter(|a| a != "-q").collect();
    let o = ok(run(&args));
    let err = String::from_utf8_lossy(&o.stderr);
    // The zstd frame check or the xxh3 checksum catches it, depending on
    // where the byte lies.
    assert!(err.contains("damaged") && err.contains(seg.file_name().unwrap().to_str().unwrap()), "not reported: {err}");
    let r = report(&rep);
    assert_eq!(r["cache"]["hit"], false);
    assert!(r["cache"]["rejected"].as_str().unwrap().contains("tile kind"), "{r}");
    assert_eq!(bytes(&outputs(&out)), want);
    // The recomputed entry is whole again.
    let again = d.join("again.json");
    ok(run(&run_args(&d.join("again.vdb"), GAMMAS, &["--cache", cache_s, "--report", again.to_str().unwrap()])));
    assert_eq!(report(&again)["cache"]["hit"], true);
}

#[test]
fn unusable_cache_folder_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let file = d.join("plain-file");
    std::fs::write(&file, b"not a folder").unwrap();
    let bad = file.join("cache");
    let out = d.join("out.vdb");
    let o = run(&run_args(&out, "0.5", &["--cache", bad.to_str().unwrap()]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.starts_with("error:") && err.contains("cache folder") && err.contains("not writable"), "{err}");
    assert!(!out.exists());
}

/// A write that fails part-way (a file-size limit stands in for a full
/// disk: past it every write fails with EFBIG, as it would with ENOSPC) is a
/// clear error, and leaves neither an output file, nor its temporary, nor a
/// cache entry behind.
#[test]
fn failing_writes_are_clear_errors_and_leave_nothing() {
    use std::os::unix::process::CommandExt;
    let limited = |args: &[String], bytes: u64| {
        let mut cmd = bin();
        cmd.args(args);
        // SAFETY: only async-signal-safe libc calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let lim = libc::rlimit { rlim_cur: bytes, rlim_max: bytes };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        cmd.output().expect("spawning medzone")
    };
    // At 64³, not the other tests' 112³: the cache segment (level set and
    // MA) grows with the surface, the DF scratch file (every Ω block) with
    // the volume, and the last part below needs the segment the larger.
    let at = |n: &str, out: &Path, gammas: &str, extra: &[&str]| {
        let mut a = run_args(out, gammas, extra);
        let r = a.iter().position(|x| x == "-r").expect("a resolution") + 1;
        a[r] = n.into();
        a
    };
    let run_args = |out: &Path, gammas: &str, extra: &[&str]| at("64", out, gammas, extra);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // How large the scratch file and the output get without a limit.
    let report = dir.path().join("report.json");
    let out = d.join("big.vdb");
    ok(run(&run_args(&out, "0.5", &["--report", report.to_str().unwrap()])));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let sizes = ["depth", "level_set", "largest_zone", "ma", "ma_points", "kernel_index"].map(|k| r["scratch_bytes"][k].as_u64().unwrap());
    let (scratch, smallest) = (*sizes.iter().max().unwrap(), *sizes.iter().min().unwrap());
    let output = std::fs::metadata(&out).unwrap().len();
    assert!(smallest > 0 && scratch + 4096 < output, "scratch {sizes:?} B, output {output} B");
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(&report).unwrap();
    // The output file does not fit; then the scratch file does not.
    for (limit, names) in [(scratch + 4096, "big.vdb"), (smallest / 2, "scratch file")] {
        let o = limited(&run_args(&out, "0.5", &[]), limit);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.starts_with("error:") && err.contains(names) && err.matches("File too large").count() == 1, "{err}");
        let left: Vec<_> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }
    // The cache entry does not fit: a limit under its largest file
    // (a segment holding the level set's nodes and leaves and the MA, so
    // larger than the level set's part of the scratch file, written first).
    // At 40³: the DF scratch file also holds the marked points while
    // thinning runs, and at 48³ it outgrows the segment (22.8 kB against
    // 26.9 kB at 40³, 32.9 kB against 34.5 kB at 48³).
    let run_args = |out: &Path, gammas: &str, extra: &[&str]| at("40", out, gammas, extra);
    let sized = d.join("sized");
    ok(run(&run_args(&out, "0.5", &["--cache", sized.to_str().unwrap(), "--report", report.to_str().unwrap()])));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let sizes = ["depth", "level_set"].map(|k| r["scratch_bytes"][k].as_u64().unwrap());
    let largest = walk(&sized).iter().filter(|p| !p.to_string_lossy().contains(".wip")).map(|p| std::fs::metadata(p).unwrap().len()).max().unwrap();
    std::fs::remove_dir_all(&sized).unwrap();
    std::fs::remove_file(&out).unwrap();
    // The segment's size varies by a few bytes from run to run (it holds
    // the stage timings as text), so the limit stays well under it. (Only
    // the scratch files written before the entry is saved count: DF and the
    // level set; the zones come after.)
    let limit = largest - largest / 16;
    assert!(sizes[0].max(sizes[1]) < limit, "scratch files ({sizes:?} B) must fit where the cache segment ({largest} B) does not");
    let cache = d.join("cache");
    let o = limited(&run_args(&out, "0.5", &["--cache", cache.to_str().unwrap()]), limit);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.starts_with("error:") && err.contains("cache entry"), "{err}");
    assert!(!out.exists());
    // No entry and no partial one; at most the resume checkpoint (`.wip`),
    // whose tiles are committed and checksummed, and the entry's lock (an
    // empty file).
    let entries: Vec<String> = std::fs::read_dir(&cache).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    let empty = |e: &str| std::fs::metadata(cache.join(e)).unwrap().len() == 0;
    assert!(entries.iter().all(|e| e.ends_with(".wip") || (e.ends_with(".lock") && empty(e))), "cache left: {entries:?}");
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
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

/// The per-tile checkpoints of the distance and medial stages: a run that
/// stopped after committing its tiles resumes from all of them with the
/// same result (level set, Ω, figures, MA), and a damaged checkpointed tile
/// is computed again, never used.
#[test]
fn medial_tiles_resume_from_a_checkpoint() {
    use medzone::cache::{CacheKey, StageCache};
    use medzone::distance::SignMode;
    use medzone::input::{InputOptions, Source};
    use medzone::lattice::GridSpec;
    use medzone::medial::rule::MaMethod;
    use medzone::medial::Thinning;
    use medzone::pipeline;
    use medzone::progress::NoProgress;
    use medzone::tiles::TileCheckpoint;
    let dir = tempfile::tempdir().unwrap();
    let mut key = CacheKey::new();
    key.push("test", "resume");
    let cache = StageCache::new(dir.path(), key);
    let opts = InputOptions { sign: SignMode::Auto, builtin: Default::default(), grid: None };
    let source = Source::open("builtin:soccer-ball", &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), 150, 4);
    let prep = |k: &dyn TileCheckpoint| {
        pipeline::prepare(
            &source,
            spec,
            3.0,
            MaMethod::feature(2.0),
            Thinning::Full,
            &pipeline::PrepareOptions { checkpoint: Some(k), scratch: Some(dir.path()), ..pipeline::PrepareOptions::IN_MEMORY },
            &NoProgress,
        )
        .unwrap()
    };
    let first = cache.checkpoint().unwrap();
    let a = prep(&first);
    assert_eq!(a.resumed_tiles, 0);
    drop(first); // as if killed once the medial stage had committed its tiles
    let second = cache.checkpoint().unwrap();
    let b = prep(&second);
    // Every tile: the last ones were committed at the end of the stage.
    let medial_tiles =
        a.domain.blocks().map(|(o, _)| medzone::tree::align(o, medzone::medial::MEDIAL_TILE)).collect::<std::collections::BTreeSet<_>>().len() as u64;
    assert!(medial_tiles >= 8 && b.resumed_tiles == medial_tiles, "{} of {medial_tiles} tiles resumed", b.resumed_tiles);
    let tiles = a.sdf_stats.tiles;
    assert!(tiles >= 8 && second.resumed_distance_tiles() == tiles, "{} of {tiles} distance tiles resumed", second.resumed_distance_tiles());
    assert_eq!(second.rejected(), 0);
    assert_eq!((&b.ma.view().unwrap()[..], b.marked_voxels), (&a.ma.view().unwrap()[..], a.marked_voxels));
    assert_eq!((&b.domain, b.sdf_stats), (&a.domain, a.sdf_stats));
    let leaves = |p: &pipeline::Prepared| {
        let t = match &p.level_set {
            medzone::store::TreeData::Spilled(t) => t.to_tree().unwrap(),
            medzone::store::TreeData::Memory(_) => panic!("the level set should be spilled"),
        };
        t.leaves().map(|l| (l.origin, l.active.clone(), l.values.to_vec())).collect::<Vec<_>>()
    };
    assert_eq!(leaves(&b), leaves(&a));
    let resumed_b = b.resumed_tiles + second.resumed_distance_tiles();
    drop(second);
    // Damage the largest segment of the checkpoint.
    let wip = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).find(|p| p.to_string_lossy().ends_with(".wip")).unwrap();
    flip_a_byte_of_the_largest_segment(&wip, 0x40);
    let third = cache.checkpoint().unwrap();
    let c = prep(&third);
    assert!(third.rejected() >= 1);
    assert!(c.resumed_tiles + third.resumed_distance_tiles() < resumed_b);
    assert_eq!(&c.ma.view().unwrap()[..], &a.ma.view().unwrap()[..]);
    assert_eq!(leaves(&c), leaves(&a));
    third.finish();
    assert!(!wip.exists());
}

/// Family members a run finished are kept when it is started again: only
/// the missing or altered outputs are computed, and every file ends up
/// byte-identical to the reference.
#[test]
fn finished_family_members_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let cache = d.join("cache");
    let out = d.join("family.vdb");
    let rep = d.join("r.json");
    let args = run_args(&out, GAMMAS, &["--cache", cache.to_str().unwrap(), "--report", rep.to_str().unwrap()]);
    ok(run(&args));
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 0);
    let files = outputs(&out);
    // The second output is lost: the first is kept, the second computed.
    std::fs::remove_file(&files[1]).unwrap();
    ok(run(&args));
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 1);
    assert_eq!(bytes(&files), want);
    // An altered output is not trusted: computed again.
    let mut b = std::fs::read(&files[0]).unwrap();
    let at = b.len() / 2;
    b[at] ^= 1;
    std::fs::write(&files[0], &b).unwrap();
    ok(run(&args));
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 1, "only the untouched second file is kept");
    assert_eq!(bytes(&files), want);
}

/// A γ's kernel search keeps its finished tiles in the γ's checkpoint: a
/// zone computed again after the checkpoint was committed takes every tile
/// from it and comes out the same (level set, voxels, figures); another γ
/// has a checkpoint of its own; a damaged tile is searched again, never
/// used.
#[test]
fn zone_tiles_resume_from_a_checkpoint() {
    use medzone::cache::{CacheKey, StageCache};
    use medzone::distance::SignMode;
    use medzone::input::{InputOptions, Source};
    use medzone::lattice::GridSpec;
    use medzone::medial::rule::MaMethod;
    use medzone::medial::Thinning;
    use medzone::pipeline::{self, ZoneConfig};
    use medzone::progress::NoProgress;
    use medzone::tiles::TileCheckpoint;
    let dir = tempfile::tempdir().unwrap();
    let mut key = CacheKey::new();
    key.push("test", "zone resume");
    let records = StageCache::new(dir.path(), key).zone_records();
    let opts = InputOptions { sign: SignMode::Auto, builtin: Default::default(), grid: None };
    let source = Source::open("builtin:soccer-ball", &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), 96, 4);
    let ma = MaMethod::feature(2.0);
    let prep = pipeline::prepare(
        &source,
        spec,
        3.0,
        ma,
        Thinning::Full,
        &pipeline::PrepareOptions { scratch: Some(dir.path()), ..pipeline::PrepareOptions::IN_MEMORY },
        &NoProgress,
    )
    .unwrap();
    let cfg = ZoneConfig::standard(ma);
    let zone = |gamma: f64, k: &dyn TileCheckpoint| {
        let spill = std::sync::Arc::new(medzone::store::Spill::create_in(dir.path()).unwrap());
        let z = pipeline::zone(&prep, gamma, &cfg, &Storage::spilled(&spill, Some(k)), &NoProgress).unwrap();
        k.flush();
        let t = match &z.level_set {
            medzone::store::TreeData::Spilled(t) => t.to_tree().unwrap(),
            medzone::store::TreeData::Memory(_) => panic!("the zone should be spilled"),
        };
        let leaves: Vec<_> = t.leaves().map(|l| (l.origin, l.active.clone(), l.values.to_vec())).collect();
        (leaves, z.set, z.summary.inside_voxels, z.summary.betti, z.summary.repairs.cavity_voxels)
    };
    let tiles = spec.tiles().len() as u64;
    assert!(tiles >= 8, "{tiles} tiles");
    let first = records.checkpoint(&zone_key(0.5, "params")).unwrap();
    let a = zone(0.5, &first);
    assert_eq!(first.resumed_zone_tiles(), 0);
    drop(first); // as if killed once the search had committed its tiles
    let second = records.checkpoint(&zone_key(0.5, "params")).unwrap();
    let b = zone(0.5, &second);
    assert_eq!((second.resumed_zone_tiles(), second.rejected()), (tiles, 0));
    assert_eq!(second.resumed_distance_tiles(), 0, "a zone's tiles counted as distance tiles");
    assert!(b == a, "the resumed zone differs");
    drop(second);
    // Another γ, or other zone parameters, start afresh.
    for (gamma, params) in [(0.25, "params"), (0.5, "other params")] {
        let other = records.checkpoint(&zone_key(gamma, params)).unwrap();
        assert_eq!(other.resumed_zone_tiles(), 0);
        other.finish();
    }
    // Damage the largest segment of the γ's checkpoint.
    let zones = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).find(|p| p.to_string_lossy().ends_with(".zones")).unwrap();
    let wips: Vec<_> = std::fs::read_dir(&zones).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(wips.len(), 1, "{wips:?}");
    flip_a_byte_of_the_largest_segment(&wips[0], 0x40);
    let third = records.checkpoint(&zone_key(0.5, "params")).unwrap();
    let c = zone(0.5, &third);
    assert!(third.rejected() >= 1 && third.resumed_zone_tiles() < tiles, "{} rejected", third.rejected());
    assert!(c == a, "the zone with a damaged checkpoint differs");
    third.finish();
    assert!(!wips[0].exists());
}

/// SIGKILL the spawned binary while a γ's checkpoint holds its finished
/// kernel-search tiles (the process is stopped first, and killed only if
/// the checkpoint is still there, so the kill lands inside that zone),
/// then start it again: the search takes the tiles (the report says so)
/// and the output is byte-identical to the reference.
#[test]
fn killed_in_a_zone_resumes_its_kernel_search() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    // A zone checkpoint with at least one tile committed (the index holds
    // its 16-byte head and 36 bytes per entry, the description's included).
    let committed = |cache: &Path| {
        let zones = std::fs::read_dir(cache).into_iter().flatten().map(|e| e.unwrap().path()).filter(|p| p.to_string_lossy().ends_with(".zones"));
        zones
            .flat_map(|z| std::fs::read_dir(z).into_iter().flatten())
            .any(|w| std::fs::metadata(w.unwrap().path().join("index.mzi")).is_ok_and(|m| m.len() >= 16 + 36 * 2))
    };
    for attempt in 0..5 {
        let cache = d.join(format!("cache{attempt}"));
        let out = d.join(format!("zone{attempt}.vdb"));
        let rep = d.join(format!("zone{attempt}.json"));
        let args = run_args(&out, GAMMAS, &["--cache", cache.to_str().unwrap(), "--report", rep.to_str().unwrap()]);
        let mut child = bin().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        let mut killed = false;
        while child.try_wait().unwrap().is_none() {
            if committed(&cache) {
                signal(child.id(), "-STOP");
                if committed(&cache) {
                    let _ = child.kill(); // SIGKILL on Unix
                    killed = true;
                    break;
                }
                signal(child.id(), "-CONT");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        child.wait().unwrap();
        if !killed {
            continue; // the run went past both zones' windows; try again
        }
        assert!(!rep.exists());
        ok(run(&args));
        let r = report(&rep);
        assert!(r["cache"]["resumed_zone_tiles"].as_u64().unwrap() > 0, "{r}");
        assert_eq!(bytes(&outputs(&out)), want);
        return;
    }
    panic!("five runs finished before a zone's checkpoint could be seen");
}

/// Under the Laplacian rule, whose distance stage keeps the level set in
/// memory for the medial stage, the distance stage is checkpointed too: a
/// run that stopped after committing its tiles takes every one of them and
/// gives the same level set, Ω and MA.
#[test]
fn laplacian_distance_tiles_resume_from_a_checkpoint() {
    use medzone::cache::{CacheKey, StageCache};
    use medzone::distance::SignMode;
    use medzone::input::{InputOptions, Source};
    use medzone::lattice::GridSpec;
    use medzone::medial::rule::MaMethod;
    use medzone::medial::Thinning;
    use medzone::pipeline;
    use medzone::progress::NoProgress;
    use medzone::tiles::TileCheckpoint;
    let dir = tempfile::tempdir().unwrap();
    let mut key = CacheKey::new();
    key.push("test", "laplacian resume");
    let cache = StageCache::new(dir.path(), key);
    let opts = InputOptions { sign: SignMode::Auto, builtin: Default::default(), grid: None };
    let source = Source::open("builtin:torus", &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), 96, 4);
    let ma = MaMethod::Laplacian { threshold: MaMethod::DEFAULT_LAPLACIAN_THRESHOLD };
    assert!(ma.reads_level_set());
    let prep = |k: &dyn TileCheckpoint| {
        pipeline::prepare(
            &source,
            spec,
            3.0,
            ma,
            Thinning::Full,
            &pipeline::PrepareOptions { checkpoint: Some(k), scratch: Some(dir.path()), ..pipeline::PrepareOptions::IN_MEMORY },
            &NoProgress,
        )
        .unwrap()
    };
    let leaves = |p: &pipeline::Prepared| {
        let t = match &p.level_set {
            medzone::store::TreeData::Spilled(t) => t.to_tree().unwrap(),
            medzone::store::TreeData::Memory(t) => t.clone(),
        };
        t.leaves().map(|l| (l.origin, l.active.clone(), l.values.to_vec())).collect::<Vec<_>>()
    };
    let first = cache.checkpoint().unwrap();
    let a = prep(&first);
    assert_eq!(first.resumed_distance_tiles(), 0);
    drop(first);
    let second = cache.checkpoint().unwrap();
    let b = prep(&second);
    let tiles = a.sdf_stats.tiles;
    assert!(tiles >= 8 && second.resumed_distance_tiles() == tiles, "{} of {tiles} distance tiles resumed", second.resumed_distance_tiles());
    assert_eq!((&b.domain, b.sdf_stats), (&a.domain, a.sdf_stats));
    assert_eq!(leaves(&b), leaves(&a));
    assert!(!a.ma.is_empty());
    assert_eq!(&b.ma.view().unwrap()[..], &a.ma.view().unwrap()[..]);
    // A kept tile whose words pass their checksum but do not read back as a
    // tile is computed again and counted as rejected, not as resumed.
    let tile = medzone::tree::align(leaves(&a)[0].0, 128);
    second.save(medzone::tiles::TileKind::Distance, tile, &[7]);
    second.flush();
    drop(second);
    let third = cache.checkpoint().unwrap();
    let c = prep(&third);
    assert_eq!((third.resumed_distance_tiles(), third.rejected()), (tiles - 1, 1));
    assert_eq!(leaves(&c), leaves(&a));
    third.finish();
}

/// Two runs of the same key at once: the second waits for the first's
/// lock (it says so), then takes the shared stages from the entry the first
/// stored; each γ is computed by one of them and found recorded by the
/// other (which of them gets to a γ first is theirs to race for).
#[test]
fn runs_sharing_a_cache_entry_take_turns() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let cache = d.join("cache");
    let out = d.join("shared.vdb");
    let args = run_args(&out, GAMMAS, &["--cache", cache.to_str().unwrap()]);
    let first_rep = d.join("first.json");
    let first_args = [args.clone(), vec!["--report".to_string(), first_rep.to_str().unwrap().to_string()]].concat();
    let mut first = bin().args(&first_args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    // The first run holds the lock once its checkpoint exists; stop it there.
    let has_checkpoint = || std::fs::read_dir(&cache).into_iter().flatten().any(|e| e.unwrap().path().extension().is_some_and(|x| x == "wip"));
    let t = Instant::now();
    while !has_checkpoint() {
        assert!(first.try_wait().unwrap().is_none(), "the first run ended before its checkpoint was seen");
        assert!(t.elapsed() < Duration::from_secs(120));
        std::thread::sleep(Duration::from_millis(1));
    }
    signal(first.id(), "-STOP");
    let rep = d.join("second.json");
    let mut second_args: Vec<String> = args.iter().filter(|a| *a != "-q").cloned().collect();
    second_args.extend(["--report".to_string(), rep.to_str().unwrap().to_string()]);
    let mut second = bin().args(&second_args).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stdout = second.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let _ = tx.send(line.unwrap());
        }
    });
    let waiting = loop {
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(line) if line.contains("waiting for another run") => break line,
            Ok(_) => {}
            Err(e) => panic!("the second run never said it waits ({e})"),
        }
    };
    assert!(waiting.contains("cache entry"), "{waiting}");
    std::thread::sleep(Duration::from_millis(300));
    assert!(second.try_wait().unwrap().is_none(), "the second run went on while the first held the entry");
    signal(first.id(), "-CONT");
    assert!(first.wait().unwrap().success());
    assert!(second.wait().unwrap().success());
    reader.join().unwrap();
    let (r1, r2) = (report(&first_rep), report(&rep));
    assert_eq!(r1["cache"]["hit"], false, "{r1}");
    assert_eq!(r2["cache"]["hit"], true, "{r2}");
    let kept = |r: &serde_json::Value| r["cache"]["resumed_zones"].as_u64().unwrap();
    assert_eq!(kept(&r1) + kept(&r2), 2, "a γ computed twice or by neither: {r1} {r2}");
    assert_eq!(bytes(&outputs(&out)), want);
}

/// A zone record that no longer parses is reported, like other damage to
/// the cache, and its γ is computed again, to the same bytes.
#[test]
fn a_damaged_zone_record_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cache = d.join("cache");
    let out = d.join("box.vdb");
    let rep = d.join("r.json");
    let args: Vec<String> = [
        "run",
        "builtin:box",
        "-r",
        "24",
        "--gamma",
        "0.5",
        "-o",
        out.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    ok(run(&args));
    let want = std::fs::read(&out).unwrap();
    let zones = std::fs::read_dir(&cache).unwrap().map(|e| e.unwrap().path()).find(|p| p.to_string_lossy().ends_with(".zones")).unwrap();
    let records: Vec<PathBuf> = std::fs::read_dir(&zones).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "json")).collect();
    assert_eq!(records.len(), 1, "{records:?}");
    // Untouched, the record is used.
    ok(run(&args));
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 1);
    let text = std::fs::read(&records[0]).unwrap();
    std::fs::write(&records[0], &text[..text.len() / 2]).unwrap();
    let o = ok(run(&args));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.lines().any(|l| l.starts_with("warning: ") && l.contains("record") && l.contains("damaged")), "{err}");
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 0);
    assert_eq!(std::fs::read(&out).unwrap(), want);
    // The record was written again: the next run keeps the file.
    ok(run(&args));
    assert_eq!(report(&rep)["cache"]["resumed_zones"], 1);
}

/// A library user runs a cached family with one call: the files are the
/// binary's bytes, and a second call with other γ values reads the shared
/// stages from the entry the first stored.
#[test]
fn a_library_call_runs_a_cached_family() {
    use medzone::input::InputOptions;
    use medzone::medial::rule::MaMethod;
    use medzone::pipeline::{run_family, FamilyJob, Sampling, ZoneConfig};
    use medzone::progress::NoProgress;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (want, _) = reference(d);
    let job = FamilyJob {
        input: INPUT.into(),
        input_options: InputOptions { sign: medzone::distance::SignMode::Auto, builtin: Default::default(), grid: None },
        sampling: Sampling::Resolution(RESOLUTION.parse().unwrap()),
        half_width: 3.0,
        config: ZoneConfig::standard(MaMethod::feature(MaMethod::DEFAULT_LAMBDA)),
        gammas: vec![0.3, 0.7],
        output: d.join("lib.vdb"),
        codec: medzone::vdb::Codec::Blosc,
        half_float: false,
        report: None,
        ma_points: None,
        cache: Some(d.join("cache")),
        snapshot_interval: Duration::from_secs(300),
        refine: true,
        shard_size: None,
    };
    let first = run_family(&job, &NoProgress).unwrap();
    assert!(!first.cache.as_ref().unwrap().hit);
    assert_eq!(first.zones.len(), 2);
    assert_eq!(bytes(&outputs(&job.output)), want);
    let again = FamilyJob { gammas: vec![0.5], output: d.join("one.vdb"), ..job.clone() };
    let second = run_family(&again, &NoProgress).unwrap();
    assert!(second.cache.as_ref().unwrap().hit);
    assert!(second.stage_seconds.contains_key("cache_load") && !second.stage_seconds.contains_key("thinning"));
    assert!(d.join("one.vdb").is_file());
    // Parameters out of range are an error before any work.
    let bad = FamilyJob { half_width: 0.5, output: d.join("bad.vdb"), ..job };
    let e = run_family(&bad, &NoProgress).unwrap_err();
    assert_eq!(e.to_string(), "--half-width must be between 1 and 64 voxels, got 0.5");
    assert!(e.kept.is_empty() && !d.join("bad.vdb").exists());
}
use medzone::tiles::Storage;
