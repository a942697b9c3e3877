//! medzone on a real Slurm cluster, the single-node one `.ci/run` starts:
//! a run submitted with `sbatch`, and a plan submitted with `medzone slurm`
//! (also with a task killed and the plan submitted again), write the same
//! bytes as the same run on this machine.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Whether a Slurm cluster answers; in CI (`CI` set) one must.
fn slurm_here() -> bool {
    let up = Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success());
    if !up {
        assert!(std::env::var_os("CI").is_none(), "no Slurm here (`sinfo` failed); `.ci/run` starts one");
        eprintln!("skipped: no Slurm here (`sinfo` failed); `bash .ci/run` starts one");
    }
    up
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(out.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// The arguments of one family run into `dir/z.vdb`.
fn family(dir: &Path) -> Vec<String> {
    let out = dir.join("z.vdb");
    ["--quiet", "run", "builtin:torus", "-r", "64", "--gamma", "0.3,0.7", "-o", out.to_str().unwrap()].map(String::from).to_vec()
}

#[test]
fn a_run_submitted_to_slurm_writes_the_same_bytes() {
    if !slurm_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (here, there) = (dir.path().join("here"), dir.path().join("slurm"));
    for d in [&here, &there] {
        std::fs::create_dir(d).unwrap();
    }
    let bin = env!("CARGO_BIN_EXE_medzone");
    run(Command::new(bin).args(family(&here)));
    let wrap = format!("exec {bin} {}", family(&there).join(" "));
    let job = run(Command::new("sbatch").arg("--parsable").arg("-o").arg(dir.path().join("job.out")).arg("--wrap").arg(&wrap));
    let job = job.trim().split(';').next().unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(300);
    // A job leaves the queue when it ends (a purged one is an error to squeue).
    let queued = || Command::new("squeue").args(["-h", "-j", &job, "-o", "%i"]).output().is_ok_and(|o| o.status.success() && !o.stdout.trim_ascii().is_empty());
    while queued() {
        assert!(Instant::now() < deadline, "job {job} still queued or running after 300 s");
        std::thread::sleep(Duration::from_millis(200));
    }
    let state = run(Command::new("scontrol").args(["show", "job", &job]));
    let log = std::fs::read_to_string(dir.path().join("job.out")).unwrap_or_default();
    assert!(state.contains("JobState=COMPLETED") && state.contains("ExitCode=0:0"), "job {job}: {state}\n{log}");
    for name in ["z_0001.vdb", "z_0002.vdb"] {
        let (a, b) = (std::fs::read(here.join(name)).unwrap(), std::fs::read(there.join(name)).unwrap());
        assert!(a == b, "{name}: the Slurm job's file differs from the local run's");
    }
}

/// The soccer ball at 256³ in shards of 64 (four a side; the thinning's
/// passes cross seams), two γ values, outputs in `out/`.
fn soccer(out: &Path) -> Vec<String> {
    let o = |name: &str| out.join(name).display().to_string();
    let mut a: Vec<String> = ["builtin:soccer-ball", "-r", "256", "--shard-size", "64", "--gamma", "0.3,0.7"].map(String::from).to_vec();
    a.extend(["-o".into(), o("z.vdb"), "--ma-points".into(), o("ma.ply")]);
    a
}

const SOCCER_FILES: [&str; 3] = ["z_0001.vdb", "z_0002.vdb", "ma.ply"];

/// The folder of a plan's outputs, in the test's folder.
const THERE: &str = "out there";

/// The soccer ball's files from a run on this machine (once per test binary).
fn soccer_here() -> &'static Path {
    static HERE: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &HERE
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let here = dir.path().join("here");
            let mut args = vec!["--quiet".to_string(), "run".into()];
            args.extend(soccer(&here));
            run(Command::new(env!("CARGO_BIN_EXE_medzone")).args(&args));
            (dir, here)
        })
        .1
}

/// Plans the soccer ball in `dir/work folder` with outputs in
/// `dir/out there`: Slurm's directives (the logs' `--output`) and the
/// tasks' command lines hold names with spaces.
fn plan_soccer(dir: &Path) -> PathBuf {
    let work = dir.join("work folder");
    let mut args = vec!["--quiet".to_string(), "plan".into(), "--work".into(), work.display().to_string(), "--tile-tasks".into(), "4".into()];
    args.extend(soccer(&dir.join(THERE)));
    run(Command::new(env!("CARGO_BIN_EXE_medzone")).args(&args));
    work
}

fn same_files(here: &Path, there: &Path) {
    for name in SOCCER_FILES {
        let (a, b) = (std::fs::read(here.join(name)).unwrap(), std::fs::read(there.join(name)).unwrap());
        assert!(a == b, "{name}: the plan's file differs from the local run's");
    }
}

#[test]
fn a_plan_submitted_to_slurm_writes_the_bytes_of_a_local_run() {
    if !slurm_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let work = plan_soccer(dir.path());
    let out = run(Command::new(env!("CARGO_BIN_EXE_medzone")).args(["slurm", &work.display().to_string(), "--wait", "--time", "20"]));
    let jobs: Vec<&str> = out.lines().filter(|l| l.contains(" tasks)")).collect();
    assert_eq!(jobs.len(), 5, "one job array per phase: {out}");
    same_files(soccer_here(), &dir.path().join(THERE));
    let status = run(Command::new(env!("CARGO_BIN_EXE_medzone")).args(["plan", "--status", &work.display().to_string()]));
    assert!(status.ends_with("12 done, 0 running, 0 missing, 0 damaged\n"), "{status}");
}

#[test]
fn a_task_killed_on_slurm_fails_its_phase_and_the_plan_submitted_again_ends_with_the_same_bytes() {
    if !slurm_here() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let work = plan_soccer(dir.path());
    let w = work.display().to_string();
    let bin = env!("CARGO_BIN_EXE_medzone");
    // Submitted and waited for; its lines name each phase's job.
    let mut first = Command::new(bin).args(["slurm", &w, "--wait"]).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(first.stdout.take().unwrap()));
    let shared = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| l.strip_prefix("shared ").and_then(|l| l.split(' ').next()).map(String::from))
        .expect("the shared phase's job id");
    // Kill the shared task once it has opened its checkpoint (it then
    // reads the tile tasks' tiles and thins, a few seconds).
    let deadline = Instant::now() + Duration::from_secs(120);
    let checkpoint =
        || std::fs::read_dir(work.join("cache")).is_ok_and(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().ends_with(".wip")));
    while !checkpoint() {
        assert!(Instant::now() < deadline, "the shared task did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(500));
    run(Command::new("scancel").args(["--signal=KILL", "--full", &shared]));
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let out = first.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{rest:?}\n{err}");
    assert!(err.contains("error: phase shared did not finish: task shared 0") && err.contains("logs/shared-0.out"), "{err}");
    let status = run(Command::new(bin).args(["plan", "--status", &w]));
    let shared_line = status.lines().find(|l| l.starts_with("shared ")).unwrap();
    assert!(shared_line.contains(" missing "), "{status}");
    let again = run(Command::new(bin).args(["slurm", &w, "--wait"]));
    assert!(again.contains("finish "), "{again}");
    same_files(soccer_here(), &dir.path().join(THERE));
}
