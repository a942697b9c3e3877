//! medzone on a real Slurm cluster, the single-node one `.ci/run` starts:
//! a run submitted with `sbatch` writes the same bytes as the same run on
//! this machine.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn have_slurm() -> bool {
    Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success())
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
    if !have_slurm() {
        assert!(std::env::var_os("CI").is_none(), "no Slurm here (`sinfo` failed); `.ci/run` starts one");
        eprintln!("skipped: no Slurm here (`sinfo` failed); `bash .ci/run` starts one");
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
