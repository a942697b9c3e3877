//! A run as a plan of tasks (`medzone plan`, `task`, `plan --status`,
//! `slurm --dry-run`, `k8s`): the tasks, in any order the phases allow and
//! run again, write the bytes of `medzone run`; the status follows the
//! records, locks and outputs; the scheduler files have the expected shape.

use std::path::Path;
use std::process::{Command, Output};

const PYTHON: &str = "/usr/bin/python3";

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().unwrap()
}

fn ok(out: &Output) -> String {
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The one `error:` line of a command that failed with exit status 2.
fn refused(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().filter(|l| l.starts_with("error: ")).count(), 1, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

// A γ whose decimal a plain JSON parser reads one unit off in the last place.
const RUN: [&str; 7] = ["builtin:gear", "-r", "96", "--gamma", "0.09090909090909091,0.5,0.8", "--shard-size", "64"];

/// The run's arguments with outputs in `out/`.
fn run_args(out: &str) -> Vec<String> {
    let mut a: Vec<String> = RUN.iter().map(|s| s.to_string()).collect();
    a.extend(["-o", &format!("{out}/z.vdb"), "--report", &format!("{out}/r.json"), "--ma-points", &format!("{out}/ma.ply")].map(String::from));
    a
}

fn status(dir: &Path, work: &str) -> Vec<String> {
    ok(&medzone(&["plan", "--status", work], dir)).lines().map(String::from).collect()
}

fn task(dir: &Path, work: &str, phase: &str, index: usize) -> Output {
    medzone(&["--quiet", "task", work, "--phase", phase, "--index", &index.to_string()], dir)
}

const MEMBERS: [&str; 3] = ["z_0001.vdb", "z_0002.vdb", "z_0003.vdb"];

#[test]
fn tasks_in_any_allowed_order_and_run_again_write_the_bytes_of_a_run() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let mut run = vec!["--quiet", "run"];
    let here = run_args("here");
    run.extend(here.iter().map(String::as_str));
    ok(&medzone(&run, dir));

    let mut plan = vec!["--quiet", "plan", "--work", "w", "--tile-tasks", "3"];
    let there = run_args("there");
    plan.extend(there.iter().map(String::as_str));
    ok(&medzone(&plan, dir));
    // distance 3, medial 3, shared 1, zones 3, finish 1.
    let before = status(dir, "w");
    assert_eq!(before.len(), 12, "{before:?}");
    assert!(before[..11].iter().all(|l| l.contains(" missing ")), "{before:?}");
    assert_eq!(before[11], "0 done, 0 running, 11 missing, 0 damaged");

    // The phases' order is kept: a member needs the shared task, which
    // needs the tile tasks.
    let err = refused(&task(dir, "w", "zones", 1));
    assert!(err.contains("task distance 0") && err.contains("is missing"), "{err}");
    let err = refused(&task(dir, "w", "zones", 3));
    assert!(err.contains("has 3 tasks (indices 0 to 2), not 3"), "{err}");
    // Each tile task says how many tiles it kept: `kept N distance tiles …`.
    let kept = |phase: &str, i: usize| -> u64 {
        let out = ok(&medzone(&["task", "w", "--phase", phase, "--index", &i.to_string()], dir));
        let line = out.lines().find(|l| l.starts_with("kept ")).unwrap_or_else(|| panic!("{out}"));
        line.split(' ').nth(1).unwrap().parse().unwrap()
    };
    let distance_tiles: u64 = [2, 0, 1].iter().map(|&i| kept("distance", i)).sum();
    let err = refused(&task(dir, "w", "shared", 0));
    assert!(err.contains("task medial 0") && err.contains("is missing"), "{err}");
    let medial_tiles: u64 = [1, 2, 0].iter().map(|&i| kept("medial", i)).sum();
    assert!(distance_tiles > 3 && medial_tiles > 3, "{distance_tiles} {medial_tiles}");
    // The shared task takes every tile from the tile tasks' stores, which
    // then go; the tile tasks stay done.
    let shared = ok(&medzone(&["task", "w", "--phase", "shared", "--index", "0"], dir));
    assert!(shared.contains(&format!("resumed {distance_tiles} distance tiles of the plan's tile tasks")), "{shared}");
    assert!(shared.contains(&format!("resumed {medial_tiles} medial-axis tiles of the plan's tile tasks")), "{shared}");
    let cache: Vec<String> = std::fs::read_dir(dir.join("w/cache")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(!cache.iter().any(|n| n.ends_with(".tasks")), "{cache:?}");
    assert!(status(dir, "w")[..7].iter().all(|l| l.contains(" done ")));
    // Members in reverse order; the finish task refuses until all are done.
    ok(&task(dir, "w", "zones", 2));
    ok(&task(dir, "w", "zones", 1));
    let err = refused(&task(dir, "w", "finish", 0));
    assert!(err.contains("task zones 0") && err.contains("is missing"), "{err}");
    ok(&task(dir, "w", "zones", 0));
    ok(&task(dir, "w", "finish", 0));
    let after = status(dir, "w");
    assert_eq!(after[11], "11 done, 0 running, 0 missing, 0 damaged", "{after:?}");
    for name in MEMBERS.iter().chain(&["ma.ply"]) {
        assert!(std::fs::read(dir.join("here").join(name)).unwrap() == std::fs::read(dir.join("there").join(name)).unwrap(), "{name} differs");
    }

    // Run again, a finished task does nothing.
    let again = medzone(&["task", "w", "--phase", "zones", "--index", "1"], dir);
    assert!(ok(&again).contains("was finished by an earlier run; nothing to do"));

    // An altered output makes its task damaged; run again, it writes the same bytes.
    let member = dir.join("there").join(MEMBERS[1]);
    let good = std::fs::read(&member).unwrap();
    let mut bad = good.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 1;
    std::fs::write(&member, &bad).unwrap();
    let s = status(dir, "w");
    assert!(s[8].contains(" damaged ") && s[8].contains("has changed since the task wrote it"), "{s:?}");
    ok(&task(dir, "w", "zones", 1));
    assert!(std::fs::read(&member).unwrap() == good);

    // The report gives each phase's tasks, time and largest task peak.
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("there/r.json")).unwrap()).unwrap();
    let phases = report["phases"].as_array().unwrap();
    let shape: Vec<(String, u64)> = phases.iter().map(|p| (p["phase"].as_str().unwrap().to_string(), p["tasks"].as_u64().unwrap())).collect();
    assert_eq!(shape, [("distance".into(), 3), ("medial".into(), 3), ("shared".into(), 1), ("zones".into(), 3), ("finish".into(), 1)]);
    for p in phases {
        assert!(p["largest_task_peak_rss_bytes"].as_u64().unwrap() > 1 << 20, "{p}");
        assert!(p["seconds"].as_f64().unwrap() >= p["longest_task_seconds"].as_f64().unwrap(), "{p}");
    }
    let local: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("here/r.json")).unwrap()).unwrap();
    assert_eq!(local["phases"].as_array().unwrap().len(), 3);
}

#[test]
fn a_mesh_named_by_a_relative_path_gives_the_bytes_of_a_run_from_any_folder() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    ok(&medzone(&["--quiet", "mesh", "builtin:torus", "-o", "t.stl", "--resolution", "24"], dir));
    ok(&medzone(&["--quiet", "run", "t.stl", "-r", "40", "-o", "here/z.vdb"], dir));
    ok(&medzone(&["--quiet", "plan", "t.stl", "-r", "40", "-o", "there/z.vdb", "--work", "w", "--tile-tasks", "2"], dir));
    // The tasks run elsewhere, as on another machine.
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    let work = dir.join("w").display().to_string();
    for (phase, tasks) in [("distance", 2), ("medial", 2), ("shared", 1), ("zones", 1), ("finish", 1)] {
        for i in 0..tasks {
            ok(&task(&elsewhere, &work, phase, i));
        }
    }
    assert!(std::fs::read(dir.join("here/z.vdb")).unwrap() == std::fs::read(dir.join("there/z.vdb")).unwrap(), "the plan's file differs");
}

#[test]
fn a_running_task_is_seen_and_waited_for() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    ok(&medzone(&["--quiet", "plan", "builtin:box", "-r", "24", "-o", "o/z.vdb", "--work", "w", "--tile-tasks", "1"], dir));
    let lock = dir.join("w/tasks/distance-0.lock");
    let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&lock).unwrap();
    file.lock().unwrap();
    assert!(status(dir, "w")[0].contains(" running "));
    let mut child = Command::new(env!("CARGO_BIN_EXE_medzone"))
        .args(["task", "w", "--phase", "distance", "--index", "0"])
        .current_dir(dir)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(child.try_wait().unwrap().is_none(), "the task did not wait for the lock");
    drop(file);
    let out = child.wait_with_output().unwrap();
    assert!(ok(&out).contains("waiting for another process running it"));
    assert!(status(dir, "w")[0].contains(" done "));
}

#[test]
fn a_plan_is_refused_for_another_run_or_a_changed_input() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    ok(&medzone(&["--quiet", "mesh", "builtin:torus", "-o", "t.stl", "--resolution", "24"], dir));
    let plan = ["--quiet", "plan", "t.stl", "-r", "24", "-o", "o/z.vdb", "--work", "w"];
    ok(&medzone(&plan, dir));
    // The same plan again is taken as it is; another one is refused.
    ok(&medzone(&plan, dir));
    let err = refused(&medzone(&["plan", "t.stl", "-r", "32", "-o", "o/z.vdb", "--work", "w"], dir));
    assert!(err.contains("holds the plan of another run"), "{err}");
    // The input changed after planning: the task refuses it.
    ok(&medzone(&["--quiet", "mesh", "builtin:torus", "-o", "t.stl", "--resolution", "20"], dir));
    let err = refused(&task(dir, "w", "distance", 0));
    assert!(err.contains("is not the input the plan was made for"), "{err}");
    // No plan there.
    let err = refused(&medzone(&["plan", "--status", "nowhere"], dir));
    assert!(err.contains("made by `medzone plan`"), "{err}");
    let err = refused(&medzone(&["plan", "--status", "w", "-r", "8"], dir));
    assert!(err.contains("cannot be used with"), "{err}");
}

#[test]
fn slurm_scripts_and_kubernetes_jobs_run_every_task() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    ok(&medzone(&["--quiet", "plan", "builtin:box", "-r", "24", "--gamma", "0.2,0.4,0.6,0.8", "-o", "o/z.vdb", "--work", "my work", "--tile-tasks", "2"], dir));
    let work = dir.join("my work").canonicalize().unwrap();
    let scripts = ok(&medzone(&["slurm", "my work", "--dry-run", "--partition", "batch", "--cpus-per-task", "4", "--mem", "3GiB", "--time", "1:00:00"], dir));
    for (phase, n) in [("distance", 2), ("medial", 2), ("shared", 1), ("zones", 4), ("finish", 1)] {
        assert!(scripts.contains(&format!("#SBATCH --job-name=medzone-{phase}\n#SBATCH --array=0-{}\n", n - 1)), "{scripts}");
        let exec = format!("--threads 4 --memory-limit 3221225472 task '{}' --phase {phase} --index \"$SLURM_ARRAY_TASK_ID\"\n", work.display());
        assert!(scripts.contains(&exec), "{scripts}");
    }
    for line in ["#SBATCH --partition=batch", "#SBATCH --cpus-per-task=4", "#SBATCH --mem=3072M", "#SBATCH --time=1:00:00", "#SBATCH --kill-on-invalid-dep=yes"]
    {
        assert_eq!(scripts.matches(line).count(), 5, "{line}\n{scripts}");
    }
    assert!(!work.join("slurm").exists(), "--dry-run wrote the scripts");
    let err = refused(&medzone(&["slurm", "my work", "--time", "an hour"], dir));
    assert!(err.contains("--time an hour"), "{err}");

    let yaml = ok(&medzone(&["k8s", "my work", "--image", "registry.example/medzone:1", "--claim", "shared-fs", "--cpus", "2", "--memory", "1GiB"], dir));
    let check = r#"
import sys, yaml
docs = [d for d in yaml.safe_load_all(sys.stdin) if d]
work = sys.argv[1]
assert [d["kind"] for d in docs] == ["Job"] * 5, docs
for d, (phase, n) in zip(docs, [("distance", 2), ("medial", 2), ("shared", 1), ("zones", 4), ("finish", 1)]):
    s = d["spec"]
    assert d["apiVersion"] == "batch/v1" and d["metadata"]["name"].endswith("-" + phase)
    assert d["metadata"]["labels"]["medzone/phase"] == phase and len(d["metadata"]["labels"]["medzone/plan"]) == 8
    assert s["completionMode"] == "Indexed" and s["completions"] == n and s["parallelism"] == n, s
    pod = s["template"]["spec"]
    assert pod["restartPolicy"] == "Never"
    c = pod["containers"][0]
    assert c["image"] == "registry.example/medzone:1"
    assert c["command"] == ["medzone", "--threads", "2", "--memory-limit", str(1 << 30), "task", work, "--phase", phase, "--index", "$(JOB_COMPLETION_INDEX)"], c["command"]
    env = {e["name"]: e for e in c["env"]}
    assert env["JOB_COMPLETION_INDEX"]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    assert c["resources"]["limits"] == {"cpu": "2", "memory": "1024Mi"} == c["resources"]["requests"]
    assert c["volumeMounts"] == [{"name": "work", "mountPath": work}]
    assert pod["volumes"] == [{"name": "work", "persistentVolumeClaim": {"claimName": "shared-fs"}}]
print("ok")
"#;
    let mut py = Command::new(PYTHON)
        .args(["-c", check, &work.display().to_string()])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("/usr/bin/python3 with PyYAML (python3-yaml)");
    std::io::Write::write_all(py.stdin.as_mut().unwrap(), yaml.as_bytes()).unwrap();
    let out = py.wait_with_output().unwrap();
    assert!(out.status.success() && out.stdout == b"ok\n", "{}\n{yaml}", String::from_utf8_lossy(&out.stderr));
    let one = ok(&medzone(&["k8s", "my work", "--image", "x", "--claim", "c", "--phase", "zones"], dir));
    assert_eq!(one.matches("kind: Job").count(), 1, "{one}");
    assert!(one.contains("  name: medzone-") && one.contains("-zones\n") && one.contains("  completions: 4\n"), "{one}");
    let err = refused(&medzone(&["k8s", "my work", "--image", "x", "--claim", "Not_A_Name"], dir));
    assert!(err.contains("--claim"), "{err}");
}
