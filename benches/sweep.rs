//! Scaling sweep of the whole `medzone run` pipeline: wall time, stage times,
//! throughput and peak memory against resolution, kept as a JSON-lines
//! history, drawn as a log–log plot, and compared sweep against sweep.
//!
//! ```text
//! cargo bench --bench sweep -- [--resolutions 128,256,512,1024,2048]
//!     [--inputs builtin:soccer-ball,builtin:gear,PATH.off] [--gamma 0.5] [--out DIR]
//!     [--repeat K [--repeat-max-seconds S]] [--timeout SECS] [--memory-limit-gib GIB]
//!     [--medzone PATH]
//! cargo bench --bench sweep -- compare DIR/sweep.jsonl [--threshold 0.10] [--min-seconds 0.05]
//! cargo bench --bench sweep -- plot DIR/sweep.jsonl [--png OUT.png]
//! cargo bench --bench sweep -- table DIR/sweep.jsonl
//! ```
//!
//! **Sweep** (the default): for every (input, resolution) it runs the release
//! binary, `medzone run INPUT --resolution N --gamma G -o … --report … -q --memory-limit 0`,
//! as a child process, reaped with `wait4` so its own peak RSS and CPU times
//! come with it, reads the run report, and appends one JSON line to
//! `DIR/sweep.jsonl` (default `target/sweep`): sweep id, timestamp, git
//! commit (and whether the work tree had changes), machine, load average
//! before the run, input, resolution, status, wall / user / sys seconds,
//! the report's per-stage wall seconds, voxels evaluated (`df_active_voxels`,
//! the narrow band of the distance stage, plus `domain_voxels`, Ω of the
//! interior-distance stage) and voxels per second, peak RSS (from `wait4`
//! and from the report) and the size of the VDB written. Lines are appended
//! as each run ends, so an interrupted sweep keeps what it measured. A run
//! that fails, runs out of memory (the child runs under an address-space
//! limit, by default 90 % of physical memory, so it fails cleanly instead of
//! calling the kernel's OOM killer) or passes `--timeout` is recorded with
//! that status; the larger resolutions of that input are then recorded as
//! skipped. With `--repeat K` each run whose first wall time is under
//! `--repeat-max-seconds` (120 s) is made K times and the record keeps the
//! fastest time of every stage: on a shared machine one run can be 50–90 %
//! slower in a stage for no reason of its own, which a 10 % regression gate
//! cannot tell from a real slow-down. After the runs it draws
//! `DIR/sweep.png` (see **plot**).
//!
//! **plot**: wall time and peak RSS against resolution on log–log axes, one
//! line per input, with the least-squares slope of log y on log x in the
//! legend (3 means "grows like N³"), from the last sweep in the file. Text is
//! drawn with plotters' `ab_glyph` feature from a TrueType file read at run
//! time (`$MEDZONE_PLOT_FONT`, else DejaVu Sans or Liberation Sans from
//! Debian's fonts-dejavu-core / fonts-liberation), so no fontconfig or
//! freetype is needed; without a font the plot is skipped with a warning.
//!
//! **table**: the last sweep of the file as a markdown table (per-stage
//! seconds, voxels, throughput, peak RSS, output size).
//!
//! **compare**: reads the last two sweeps of the file and prints, for every
//! (input, resolution) in both, every stage's seconds before and after; it
//! exits with status 1 when any stage (or the total wall time) got slower by
//! more than `--threshold` (10 %), a run's peak RSS grew by more than that,
//! or a run that worked before failed now. Stages under `--min-seconds`
//! (0.05 s) in both sweeps are not judged: there timer noise and scheduling
//! dominate; nor are peaks under 32 MiB in both, the process's fixed cost.
//!
//! The medzone binary is the one cargo builds beside this bench
//! (`CARGO_BIN_EXE_medzone`: `cargo bench` builds it with the release
//! settings), or `--medzone PATH`. Note that a bare `cargo bench` runs this
//! sweep with its defaults too, after the criterion benches; run those alone
//! with `cargo bench --bench stages`.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use serde_json::{json, Map, Value};

/// Scaling sweep of `medzone run` (see the module docs of benches/sweep.rs).
#[derive(Parser)]
#[command(
    name = "sweep",
    bin_name = "cargo bench --bench sweep --",
    args_conflicts_with_subcommands = true,
    after_help = "Without a subcommand it runs a sweep. `compare` exits 1 when a stage got more than \
                  --threshold slower or a run's peak RSS more than --threshold larger; stages under \
                  --min-seconds (0.05 s) and peaks under 32 MiB in both sweeps are ignored, since noise \
                  and the process's fixed cost dominate there."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    sweep: SweepArgs,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, global = true, hide = true)]
    bench: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Compare the last two sweeps of a history file; exit 1 on a regression.
    Compare {
        /// The sweep.jsonl history.
        file: PathBuf,
        /// Relative slow-down that counts as a regression.
        #[arg(long, default_value_t = 0.10)]
        threshold: f64,
        /// Stages under this many seconds in both sweeps are ignored (noise).
        #[arg(long, default_value_t = 0.05)]
        min_seconds: f64,
    },
    /// Print the last sweep of a history file as a markdown table.
    Table {
        /// The sweep.jsonl history.
        file: PathBuf,
    },
    /// Draw time and peak RSS against resolution for the last sweep of a history file.
    Plot {
        /// The sweep.jsonl history.
        file: PathBuf,
        /// Output PNG (default: sweep.png beside the history file).
        #[arg(long)]
        png: Option<PathBuf>,
    },
}

#[derive(Args)]
struct SweepArgs {
    /// Resolutions (voxels along the longest side), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "128,256,512,1024,2048")]
    resolutions: Vec<u32>,
    /// Inputs: `builtin:NAME` or mesh files, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "builtin:soccer-ball,builtin:gear")]
    inputs: Vec<String>,
    /// γ of the zone (`medzone run --gamma`).
    #[arg(long, default_value = "0.5")]
    gamma: String,
    /// Folder of sweep.jsonl, sweep.png and the runs' scratch files.
    #[arg(long, default_value = "target/sweep")]
    out: PathBuf,
    /// Kill a run after this many seconds and record it as timed out (0: never).
    #[arg(long, default_value_t = 0)]
    timeout: u64,
    /// Address-space limit of each run in GiB (default 90 % of physical memory; 0: none).
    #[arg(long)]
    memory_limit_gib: Option<f64>,
    /// The medzone binary (default: the one cargo built for this bench).
    #[arg(long)]
    medzone: Option<PathBuf>,
    /// Run each (input, resolution) up to this many times and keep, per
    /// stage, the fastest (the least disturbed by other work on the machine).
    #[arg(long, default_value_t = 1)]
    repeat: u32,
    /// Repeat only runs whose first wall time is under this many seconds.
    #[arg(long, default_value_t = 120.0)]
    repeat_max_seconds: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => sweep(&cli.sweep).map(|()| true),
        Some(Cmd::Compare { file, threshold, min_seconds }) => compare(&file, threshold, min_seconds),
        Some(Cmd::Table { file }) => table(&file).map(|()| true),
        Some(Cmd::Plot { file, png }) => {
            let png = png.unwrap_or_else(|| file.with_file_name("sweep.png"));
            plot(&file, &png).map(|()| true)
        }
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("sweep: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

// ---------------------------------------------------------------- sweep

fn sweep(a: &SweepArgs) -> Result<()> {
    let medzone = a.medzone.clone().unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_medzone")));
    if !medzone.is_file() {
        bail!("{}: no medzone binary (build it with `cargo build --release` or pass --medzone)", medzone.display());
    }
    fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let history = a.out.join("sweep.jsonl");
    let (commit, dirty) = git_commit();
    let started = SystemTime::now();
    let sweep_id = format!("{}-{}", compact_utc(started), &commit[..commit.len().min(12)]);
    let machine = machine();
    let limit = match a.memory_limit_gib {
        Some(g) if g > 0.0 => Some((g * (1u64 << 30) as f64) as u64),
        Some(_) => None,
        None => machine["mem_total_bytes"].as_u64().map(|m| m / 10 * 9),
    };
    let mut resolutions = a.resolutions.clone();
    resolutions.sort_unstable();
    eprintln!("sweep {sweep_id}: {} × {:?}, γ {}, into {}", a.inputs.join(", "), resolutions, a.gamma, history.display());
    for input in &a.inputs {
        let mut blocked: Option<String> = None;
        for &n in &resolutions {
            let mut rec = Map::new();
            rec.insert("sweep_id".into(), json!(sweep_id));
            rec.insert("timestamp".into(), json!(rfc3339_utc(SystemTime::now())));
            rec.insert("git_commit".into(), json!(commit));
            rec.insert("git_dirty".into(), json!(dirty));
            rec.insert("machine".into(), machine.clone());
            rec.insert("input".into(), json!(input));
            rec.insert("resolution".into(), json!(n));
            rec.insert("gamma".into(), json!(a.gamma));
            rec.insert("memory_limit_bytes".into(), json!(limit));
            if let Some(why) = &blocked {
                rec.insert("status".into(), json!("skipped"));
                rec.insert("detail".into(), json!(why));
            } else {
                rec.insert("loadavg_before".into(), json!(loadavg()));
                let mut runs = vec![run_one(&medzone, input, n, &a.gamma, &a.out, a.timeout, limit)?];
                while runs.len() < a.repeat.max(1) as usize
                    && runs.iter().all(|r| r["status"] == "ok")
                    && runs[0]["wall_seconds"].as_f64().unwrap_or(f64::INFINITY) < a.repeat_max_seconds
                {
                    runs.push(run_one(&medzone, input, n, &a.gamma, &a.out, a.timeout, limit)?);
                }
                rec.extend(fastest(runs));
                let status = rec["status"].as_str().unwrap_or("").to_string();
                if status == "out_of_memory" || status == "timeout" {
                    blocked = Some(format!("resolution {n} ended with {status}"));
                }
            }
            eprintln!("  {}", summary_line(&rec));
            let mut f = OpenOptions::new().create(true).append(true).open(&history).with_context(|| format!("opening {}", history.display()))?;
            writeln!(f, "{}", Value::Object(rec))?;
        }
    }
    if let Err(e) = plot(&history, &a.out.join("sweep.png")) {
        eprintln!("sweep: warning: no plot: {e:#}");
    }
    Ok(())
}

/// One `medzone run` under wait4: the record's measured fields.
fn run_one(medzone: &Path, input: &str, n: u32, gamma: &str, out: &Path, timeout: u64, limit: Option<u64>) -> Result<Map<String, Value>> {
    let scratch = tempfile::Builder::new().prefix("run-").tempdir_in(out)?;
    let vdb = scratch.path().join("out.vdb");
    let report = scratch.path().join("report.json");
    let stderr_path = scratch.path().join("stderr.txt");
    let args: Vec<String> = vec![
        "run".into(),
        input.into(),
        "--resolution".into(),
        n.to_string(),
        "--gamma".into(),
        gamma.into(),
        "-o".into(),
        vdb.display().to_string(),
        "--report".into(),
        report.display().to_string(),
        "-q".into(),
        // Measure the peak, never stop at the default budget.
        "--memory-limit".into(),
        "0".into(),
    ];
    let mut cmd = Command::new(medzone);
    cmd.args(&args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(File::create(&stderr_path)?);
    if let Some(bytes) = limit {
        let rl = libc::rlimit { rlim_cur: bytes as libc::rlim_t, rlim_max: bytes as libc::rlim_t };
        // SAFETY: setrlimit is async-signal-safe and touches only the child.
        unsafe {
            cmd.pre_exec(move || {
                if libc::setrlimit(libc::RLIMIT_AS, &rl) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let t0 = Instant::now();
    let child = cmd.spawn().with_context(|| format!("starting {}", medzone.display()))?;
    let (status, ru, timed_out) = wait_rusage(child.id() as libc::pid_t, t0, timeout)?;
    let wall = t0.elapsed().as_secs_f64();

    let mut rec = Map::new();
    rec.insert("medzone_args".into(), json!(args[..6]));
    rec.insert("wall_seconds".into(), json!(wall));
    rec.insert("user_seconds".into(), json!(tv_secs(ru.ru_utime)));
    rec.insert("sys_seconds".into(), json!(tv_secs(ru.ru_stime)));
    rec.insert("peak_rss_bytes".into(), json!(ru.ru_maxrss as u64 * 1024));
    let stderr = fs::read_to_string(&stderr_path).unwrap_or_default();
    let exited = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    let signal = libc::WIFSIGNALED(status).then(|| libc::WTERMSIG(status));
    let oom_message = stderr.contains("memory allocation of") || stderr.contains("capacity overflow");
    let verdict = if timed_out {
        "timeout"
    } else if exited == Some(0) {
        "ok"
    } else if oom_message || signal == Some(libc::SIGKILL) {
        // An allocation refused under the address-space limit aborts with
        // Rust's message; SIGKILL that we did not send is the OOM killer.
        "out_of_memory"
    } else {
        "failed"
    };
    rec.insert("status".into(), json!(verdict));
    rec.insert("exit_code".into(), json!(exited));
    rec.insert("signal".into(), json!(signal));
    if verdict != "ok" {
        let tail: String = stderr.chars().rev().take(2000).collect::<Vec<_>>().into_iter().rev().collect();
        rec.insert("stderr_tail".into(), json!(tail));
        return Ok(rec);
    }
    let r: Value = serde_json::from_str(&fs::read_to_string(&report).context("reading the run report")?).context("parsing the run report")?;
    let stages = r["stage_seconds"].clone();
    let secs = |k: &str| stages[k].as_f64().unwrap_or(0.0);
    let df = r["df_active_voxels"].as_u64().unwrap_or(0);
    let dom = r["domain_voxels"].as_u64().unwrap_or(0);
    let total = r["total_seconds"].as_f64().unwrap_or(wall);
    let ratio = |v: u64, s: f64| if s > 0.0 { json!(v as f64 / s) } else { Value::Null };
    rec.insert("stage_seconds".into(), stages.clone());
    rec.insert("report_total_seconds".into(), json!(total));
    rec.insert("report_peak_rss_bytes".into(), r["peak_rss_bytes"].clone());
    rec.insert("voxel_size".into(), r["voxel_size"].clone());
    rec.insert("df_active_voxels".into(), json!(df));
    rec.insert("domain_voxels".into(), json!(dom));
    rec.insert("marked_voxels".into(), r["marked_voxels"].clone());
    rec.insert("ma_points".into(), r["ma_points"].clone());
    rec.insert("voxels_evaluated".into(), json!(df + dom));
    rec.insert("voxels_per_second".into(), ratio(df + dom, total));
    rec.insert("distance_voxels_per_second".into(), ratio(df, secs("distance")));
    // The interior field is part of the medial stage since it runs per tile
    // (older sweeps timed it as `interior_distance`).
    rec.insert("interior_voxels_per_second".into(), ratio(dom, secs("interior_distance") + secs("medial_axis")));
    let mut bytes = 0u64;
    for e in fs::read_dir(scratch.path())? {
        let e = e?;
        if e.path().extension().is_some_and(|x| x == "vdb") {
            bytes += e.metadata()?.len();
        }
    }
    rec.insert("output_bytes".into(), json!(bytes));
    Ok(rec)
}

/// One record from repeated runs of the same (input, resolution): the first
/// failure if any; else the per-stage minimum of the seconds (and the minimum
/// wall, user and sys time), the maximum peak RSS, each run's wall and stage
/// seconds under `*_runs`, and the throughputs recomputed from the minima.
fn fastest(mut runs: Vec<Map<String, Value>>) -> Map<String, Value> {
    if let Some(i) = runs.iter().position(|r| r["status"] != "ok") {
        return runs.swap_remove(i);
    }
    let mut out = runs[0].clone();
    out.insert("repeats".into(), json!(runs.len()));
    if runs.len() == 1 {
        return out;
    }
    let min_of = |k: &str| runs.iter().filter_map(|r| r[k].as_f64()).fold(f64::INFINITY, f64::min);
    for k in ["wall_seconds", "user_seconds", "sys_seconds", "report_total_seconds"] {
        out.insert(k.into(), json!(min_of(k)));
    }
    for k in ["peak_rss_bytes", "report_peak_rss_bytes"] {
        out.insert(k.into(), json!(runs.iter().filter_map(|r| r[k].as_u64()).max()));
    }
    let mut stages = Map::new();
    if let Some(first) = runs[0]["stage_seconds"].as_object() {
        for k in first.keys() {
            let m = runs.iter().filter_map(|r| r["stage_seconds"][k].as_f64()).fold(f64::INFINITY, f64::min);
            stages.insert(k.clone(), json!(m));
        }
    }
    let ratio = |v: Option<u64>, s: f64| match v {
        Some(v) if s > 0.0 => json!(v as f64 / s),
        _ => Value::Null,
    };
    let secs = |k: &str| stages.get(k).and_then(Value::as_f64).unwrap_or(0.0);
    out.insert("voxels_per_second".into(), ratio(out["voxels_evaluated"].as_u64(), min_of("report_total_seconds")));
    out.insert("distance_voxels_per_second".into(), ratio(out["df_active_voxels"].as_u64(), secs("distance")));
    out.insert("interior_voxels_per_second".into(), ratio(out["domain_voxels"].as_u64(), secs("interior_distance") + secs("medial_axis")));
    out.insert("stage_seconds".into(), Value::Object(stages));
    out.insert("wall_seconds_runs".into(), json!(runs.iter().map(|r| r["wall_seconds"].clone()).collect::<Vec<_>>()));
    out.insert("stage_seconds_runs".into(), json!(runs.iter().map(|r| r["stage_seconds"].clone()).collect::<Vec<_>>()));
    out
}

/// Reaps `pid` with wait4, killing it after `timeout` seconds (0: never).
fn wait_rusage(pid: libc::pid_t, t0: Instant, timeout: u64) -> Result<(libc::c_int, libc::rusage, bool)> {
    let mut status: libc::c_int = 0;
    // SAFETY: rusage is plain old data; wait4 fills it.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let mut timed_out = false;
    loop {
        let flags = if timeout == 0 || timed_out { 0 } else { libc::WNOHANG };
        // SAFETY: valid pointers to locals; pid is our own child.
        let r = unsafe { libc::wait4(pid, &mut status, flags, &mut ru) };
        if r == pid {
            return Ok((status, ru, timed_out));
        }
        if r < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e).context("wait4");
        }
        if t0.elapsed() > Duration::from_secs(timeout) {
            // SAFETY: signalling our own, not yet reaped, child.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            timed_out = true;
        } else {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn tv_secs(t: libc::timeval) -> f64 {
    t.tv_sec as f64 + t.tv_usec as f64 * 1e-6
}

fn summary_line(rec: &Map<String, Value>) -> String {
    let s = rec["status"].as_str().unwrap_or("?");
    let head = format!("{} @ {}: {s}", rec["input"].as_str().unwrap_or("?"), rec["resolution"]);
    if s != "ok" {
        let why = rec.get("detail").or_else(|| rec.get("stderr_tail")).and_then(Value::as_str).unwrap_or("");
        return format!("{head}: {}", why.trim().lines().next().unwrap_or(""));
    }
    format!(
        "{head}, {:.2} s wall, {:.0} MiB peak, {:.2} M voxels/s",
        rec["wall_seconds"].as_f64().unwrap_or(0.0),
        rec["peak_rss_bytes"].as_f64().unwrap_or(0.0) / (1u64 << 20) as f64,
        rec["voxels_per_second"].as_f64().unwrap_or(0.0) / 1e6
    )
}

/// HEAD of the repository this bench belongs to, and whether tracked files changed.
fn git_commit() -> (String, bool) {
    let dir = env!("CARGO_MANIFEST_DIR");
    let git = |args: &[&str]| {
        Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    (commit, dirty)
}

/// Cores, memory and processor of this machine.
fn machine() -> Value {
    let meminfo = fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let mem = meminfo.lines().find(|l| l.starts_with("MemTotal:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok()).map(|kb| kb * 1024);
    let cpuinfo = fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, m)| m.trim().to_string());
    json!({
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "mem_total_bytes": mem,
        "cpu_model": model,
        "kernel": fs::read_to_string("/proc/sys/kernel/osrelease").ok().map(|s| s.trim().to_string()),
    })
}

/// The 1, 5 and 15 minute load averages (other work on the machine skews timings).
fn loadavg() -> Option<Vec<f64>> {
    let s = fs::read_to_string("/proc/loadavg").ok()?;
    Some(s.split_whitespace().take(3).filter_map(|t| t.parse().ok()).collect())
}

/// (year, month, day, hour, minute, second) in UTC.
fn utc(t: SystemTime) -> (i64, u32, u32, u64, u64, u64) {
    let secs = t.duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    // Days to civil date (H. Hinnant's algorithm).
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    let s = secs % 86_400;
    (y, m, d, s / 3600, s / 60 % 60, s % 60)
}

fn rfc3339_utc(t: SystemTime) -> String {
    let (y, mo, d, h, mi, s) = utc(t);
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}Z")
}

fn compact_utc(t: SystemTime) -> String {
    let (y, mo, d, h, mi, s) = utc(t);
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z")
}

// ---------------------------------------------------------------- history

/// The records of a history file, grouped by sweep id in file order.
fn sweeps(file: &Path) -> Result<Vec<(String, Vec<Value>)>> {
    let f = File::open(file).with_context(|| format!("opening {}", file.display()))?;
    let mut out: Vec<(String, Vec<Value>)> = Vec::new();
    for (i, line) in BufReader::new(f).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(&line).with_context(|| format!("{}:{}: not JSON", file.display(), i + 1))?;
        let id = v["sweep_id"].as_str().unwrap_or("").to_string();
        match out.iter_mut().find(|(s, _)| *s == id) {
            Some((_, recs)) => recs.push(v),
            None => out.push((id, vec![v])),
        }
    }
    Ok(out)
}

/// (input, resolution) → record; a later record of the same pair wins.
fn by_run(recs: &[Value]) -> BTreeMap<(String, u64), &Value> {
    recs.iter().map(|r| ((r["input"].as_str().unwrap_or("").to_string(), r["resolution"].as_u64().unwrap_or(0)), r)).collect()
}

/// Peak RSS (MiB) below which `compare` does not judge a run's memory.
const MIN_PEAK_MIB: f64 = 32.0;

fn compare(file: &Path, threshold: f64, min_seconds: f64) -> Result<bool> {
    let all = sweeps(file)?;
    if all.len() < 2 {
        println!("{}: {} sweep(s), nothing to compare", file.display(), all.len());
        return Ok(true);
    }
    let (old_id, old) = &all[all.len() - 2];
    let (new_id, new) = &all[all.len() - 1];
    let commit = |recs: &[Value]| recs[0]["git_commit"].as_str().unwrap_or("?").chars().take(12).collect::<String>();
    println!("before: {old_id} (commit {})", commit(old));
    println!("after:  {new_id} (commit {})", commit(new));
    println!(
        "a stage counts as slower, and a peak RSS as larger, above +{:.0} %; stages under {min_seconds} s and peaks under {MIN_PEAK_MIB} MiB in both sweeps are not judged\n",
        threshold * 100.0
    );
    let (old, new) = (by_run(old), by_run(new));
    let mut regressions = Vec::new();
    println!("| input | N | stage | before s | after s | change | |");
    println!("|---|---|---|---|---|---|---|");
    for (key, n) in &new {
        let Some(o) = old.get(key) else {
            println!("| {} | {} | (new run) | | | | |", key.0, key.1);
            continue;
        };
        let (os, ns) = (o["status"].as_str().unwrap_or("?"), n["status"].as_str().unwrap_or("?"));
        if os != "ok" || ns != "ok" {
            let flag = if os == "ok" { "REGRESSION" } else { "" };
            println!("| {} | {} | status | {os} | {ns} | | {flag} |", key.0, key.1);
            if os == "ok" {
                regressions.push(format!("{} @ {}: {ns}", key.0, key.1));
            }
            continue;
        }
        let stage_names = ordered_stages([*o, *n].into_iter());
        let mut rows: Vec<(String, Option<f64>, Option<f64>)> =
            stage_names.into_iter().map(|s| (s.clone(), o["stage_seconds"][&s].as_f64(), n["stage_seconds"][&s].as_f64())).collect();
        rows.push(("(wall)".into(), o["wall_seconds"].as_f64(), n["wall_seconds"].as_f64()));
        for (stage, b, a) in rows {
            let (Some(b), Some(a)) = (b, a) else {
                println!("| {} | {} | {stage} | {} | {} | | |", key.0, key.1, fmt_opt(b), fmt_opt(a));
                continue;
            };
            let (change, flag) = judge(b, a, b >= min_seconds || a >= min_seconds, threshold, "(noise)", "SLOWER");
            if flag == "SLOWER" {
                regressions.push(format!("{} @ {} {stage}: {b:.3} s -> {a:.3} s ({:+.1} %)", key.0, key.1, change * 100.0));
            }
            println!("| {} | {} | {stage} | {b:.3} | {a:.3} | {:+.1} % | {flag} |", key.0, key.1, change * 100.0);
        }
        // Peak memory is judged too, by the same threshold: a run may not
        // buy its time with memory unseen. Peaks under MIN_PEAK_MIB in both
        // are the process's fixed cost and are not judged.
        let mib = |r: &Value| r["peak_rss_bytes"].as_f64().map(|b| b / (1u64 << 20) as f64);
        if let (Some(b), Some(a)) = (mib(o), mib(n)) {
            let (change, flag) = judge(b, a, b >= MIN_PEAK_MIB || a >= MIN_PEAK_MIB, threshold, "(small)", "LARGER");
            if flag == "LARGER" {
                regressions.push(format!("{} @ {} peak RSS: {b:.0} MiB -> {a:.0} MiB ({:+.1} %)", key.0, key.1, change * 100.0));
            }
            println!("| {} | {} | (peak RSS, MiB) | {b:.0} | {a:.0} | {:+.1} % | {flag} |", key.0, key.1, change * 100.0);
        }
    }
    for key in old.keys().filter(|k| !new.contains_key(*k)) {
        println!("| {} | {} | (not in the later sweep) | | | | |", key.0, key.1);
    }
    println!();
    if regressions.is_empty() {
        println!("no regression");
        Ok(true)
    } else {
        println!("{} regression(s):", regressions.len());
        for r in &regressions {
            println!("  {r}");
        }
        Ok(false)
    }
}

/// The relative change from `b` to `a`, and its flag: `quiet` when it is
/// not `judged`, `worse` above `threshold`, else none.
fn judge(b: f64, a: f64, judged: bool, threshold: f64, quiet: &'static str, worse: &'static str) -> (f64, &'static str) {
    let change = if b > 0.0 { a / b - 1.0 } else { 0.0 };
    let flag = if !judged {
        quiet
    } else if change > threshold {
        worse
    } else {
        ""
    };
    (change, flag)
}

/// The stage names of `recs`, in pipeline order (unknown ones after, by name).
fn ordered_stages<'a>(recs: impl Iterator<Item = &'a Value>) -> Vec<String> {
    const ORDER: [&str; 7] = ["distance", "domain_topology", "interior_distance", "medial_axis", "thinning", "zones", "write"];
    let names: BTreeSet<String> = recs.filter_map(|r| r["stage_seconds"].as_object()).flat_map(|m| m.keys().cloned()).collect();
    let rank = |s: &String| ORDER.iter().position(|o| o == s).unwrap_or(ORDER.len());
    let mut v: Vec<String> = names.into_iter().collect();
    v.sort_by_key(|s| (rank(s), s.clone()));
    v
}

fn table(file: &Path) -> Result<()> {
    let all = sweeps(file)?;
    let Some((id, recs)) = all.last() else { bail!("{}: no sweep", file.display()) };
    let r0 = &recs[0];
    println!(
        "sweep {id}: commit {}{}, {} CPUs, {:.0} GiB, γ {}\n",
        r0["git_commit"].as_str().unwrap_or("?").chars().take(12).collect::<String>(),
        if r0["git_dirty"] == true { " (work tree had changes)" } else { "" },
        r0["machine"]["cpus"],
        r0["machine"]["mem_total_bytes"].as_f64().unwrap_or(0.0) / (1u64 << 30) as f64,
        r0["gamma"].as_str().unwrap_or("?"),
    );
    let stages = ordered_stages(recs.iter());
    println!(
        "| input | N | status | wall s | {} | band voxels | Ω voxels | M voxels/s | peak RSS MiB | output MiB | load before |",
        stages.join(" s | ") + " s"
    );
    println!("|{}", "---|".repeat(10 + stages.len()));
    for r in recs {
        let status = r["status"].as_str().unwrap_or("?");
        let num = |k: &str, scale: f64, digits: usize| r[k].as_f64().map_or_else(|| "—".to_string(), |v| format!("{:.*}", digits, v / scale));
        let st: Vec<String> = stages.iter().map(|s| r["stage_seconds"][s].as_f64().map_or_else(|| "—".into(), |v| format!("{v:.2}"))).collect();
        let mib = (1u64 << 20) as f64;
        println!(
            "| {} | {} | {status} | {} | {} | {} | {} | {} | {} | {} | {} |",
            short_name(r["input"].as_str().unwrap_or("?")),
            r["resolution"],
            num("wall_seconds", 1.0, 2),
            st.join(" | "),
            r["df_active_voxels"].as_u64().map_or_else(|| "—".into(), thousands),
            r["domain_voxels"].as_u64().map_or_else(|| "—".into(), thousands),
            num("voxels_per_second", 1e6, 2),
            num("peak_rss_bytes", mib, 0),
            num("output_bytes", mib, 1),
            r["loadavg_before"][0].as_f64().map_or_else(|| "—".into(), |l| format!("{l:.2}")),
        );
    }
    Ok(())
}

fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn fmt_opt(x: Option<f64>) -> String {
    x.map_or_else(|| "—".into(), |v| format!("{v:.3}"))
}

// ---------------------------------------------------------------- plot

/// Least-squares slope of ln y against ln x (None with fewer than two points).
fn loglog_slope(pts: &[(f64, f64)]) -> Option<f64> {
    if pts.len() < 2 {
        return None;
    }
    let l: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x.ln(), y.ln())).collect();
    let n = l.len() as f64;
    let mx = l.iter().map(|p| p.0).sum::<f64>() / n;
    let my = l.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = l.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = l.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// An input as the legend shows it: `builtin:NAME`, or a file's name.
fn short_name(input: &str) -> String {
    if input.starts_with("builtin:") {
        return input.to_string();
    }
    Path::new(input).file_name().map_or_else(|| input.to_string(), |f| f.to_string_lossy().into_owned())
}

/// Registers a TrueType font as plotters' "sans-serif".
fn load_font() -> Result<()> {
    let candidates: Vec<PathBuf> = std::env::var_os("MEDZONE_PLOT_FONT")
        .map(PathBuf::from)
        .into_iter()
        .chain(
            [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
                "/usr/share/fonts/truetype/liberation2/LiberationSans-Regular.ttf",
            ]
            .map(PathBuf::from),
        )
        .collect();
    for p in &candidates {
        if let Ok(bytes) = fs::read(p) {
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes).is_ok() {
                return Ok(());
            }
        }
    }
    bail!(
        "no TrueType font found (tried {}); set MEDZONE_PLOT_FONT or install fonts-dejavu-core",
        candidates.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )
}

/// (resolution, wall seconds, peak RSS MiB) of one run.
type PlotPoint = (f64, f64, f64);

fn plot(file: &Path, png: &Path) -> Result<()> {
    use plotters::prelude::*;

    let all = sweeps(file)?;
    let Some((id, recs)) = all.last() else { bail!("{}: no sweep", file.display()) };
    load_font()?;
    // input → [(resolution, wall s, peak RSS MiB)] of the runs that worked,
    // and the runs that did not, for the legend.
    let mut series: Vec<(String, Vec<PlotPoint>)> = Vec::new();
    let mut not_ok: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for r in recs {
        let input = short_name(r["input"].as_str().unwrap_or("?"));
        if r["status"] != "ok" {
            not_ok.entry(input).or_default().push(format!("{}: {}", r["resolution"], r["status"].as_str().unwrap_or("?")));
            continue;
        }
        let rss = r["peak_rss_bytes"].as_f64().or_else(|| r["report_peak_rss_bytes"].as_f64()).unwrap_or(0.0);
        let p = (r["resolution"].as_f64().unwrap_or(0.0), r["wall_seconds"].as_f64().unwrap_or(0.0), rss / (1u64 << 20) as f64);
        match series.iter_mut().find(|(s, _)| *s == input) {
            Some((_, v)) => v.push(p),
            None => series.push((input, vec![p])),
        }
    }
    if series.is_empty() {
        bail!("sweep {id}: no run succeeded, nothing to plot");
    }
    for (_, v) in series.iter_mut() {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let pts = || series.iter().flat_map(|(_, v)| v.iter());
    let range = |f: &dyn Fn(&PlotPoint) -> f64| {
        let lo = pts().map(f).fold(f64::INFINITY, f64::min);
        let hi = pts().map(f).fold(0.0, f64::max);
        (lo / 1.5)..(hi * 1.5)
    };
    let xr = range(&|p| p.0);
    let root = BitMapBackend::new(png, (1400, 620)).into_drawing_area();
    root.fill(&WHITE)?;
    let commit = recs[0]["git_commit"].as_str().unwrap_or("?").chars().take(10).collect::<String>();
    let gamma = recs[0]["gamma"].as_str().unwrap_or("?").to_string();
    let root = root.titled(&format!("medzone run, γ {gamma}: sweep {id} (commit {commit})"), ("sans-serif", 22))?;
    let panels = root.split_evenly((1, 2));
    let palette =
        [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189), RGBColor(255, 127, 14), RGBColor(23, 190, 207)];
    for (k, (area, (name, pick))) in
        panels.iter().zip([("wall time [s]", (|p: &PlotPoint| p.1) as fn(&PlotPoint) -> f64), ("peak RSS [MiB]", |p: &PlotPoint| p.2)]).enumerate()
    {
        let yr = range(&pick);
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .caption(if k == 0 { "time vs resolution (log-log)" } else { "peak memory vs resolution (log-log)" }, ("sans-serif", 18))
            .build_cartesian_2d(xr.clone().log_scale().base(2.0), yr.log_scale())?;
        chart
            .configure_mesh()
            .x_desc("resolution (voxels along the longest side)")
            .y_desc(name)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| if *v >= 10.0 { format!("{v:.0}") } else { format!("{v:.2}") })
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, (input, v)) in series.iter().enumerate() {
            let color = palette[i % palette.len()];
            let xy: Vec<(f64, f64)> = v.iter().map(|p| (p.0, pick(p))).collect();
            let mut label = match loglog_slope(&xy) {
                Some(s) => format!("{input} (slope {s:.2})"),
                None => input.clone(),
            };
            if let Some(v) = not_ok.get(input) {
                label += &format!(" [{}]", v.join(", "));
            }
            chart
                .draw_series(LineSeries::new(xy.iter().copied(), color.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            chart.draw_series(xy.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present().with_context(|| format!("writing {}", png.display()))?;
    eprintln!("sweep: wrote {}", png.display());
    Ok(())
}
