//! A plan ([`crate::pipeline::plan`]) on a cluster's scheduler: Slurm
//! (`sbatch` job arrays, one per phase, chained with
//! `--dependency=afterok`), and Kubernetes (an Indexed Job per phase, as
//! YAML). Every task is `medzone task DIR --phase P --index I`, so a
//! retried or requeued task is harmless.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::error::{Error, Result, StepContext};
use crate::pipeline::family::Phase;
use crate::pipeline::plan::{self, Plan, TaskState};

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

/// A word for a POSIX shell, in single quotes where it needs them.
fn shell_word(s: &str) -> String {
    if !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,@".contains(&b)) {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// What every task's command line starts with: the binary, and the
/// threads and memory budget a task gets.
#[derive(Clone, Debug)]
pub struct TaskCommand {
    /// The `medzone` binary the workers run (a path they can reach).
    pub exe: PathBuf,
    /// `--threads` of each task, if set.
    pub threads: Option<u32>,
    /// `--memory-limit` of each task in bytes, if set.
    pub memory_limit: Option<u64>,
}

impl TaskCommand {
    /// The arguments of task `index` of `phase` of the plan in `dir`
    /// (`index` as given, e.g. a shell variable).
    fn args(&self, dir: &Path, phase: Phase, index: &str) -> Vec<String> {
        let mut a = vec![self.exe.display().to_string()];
        if let Some(t) = self.threads {
            a.extend(["--threads".into(), t.to_string()]);
        }
        if let Some(m) = self.memory_limit {
            a.extend(["--memory-limit".into(), m.to_string()]);
        }
        a.extend(["task".into(), dir.display().to_string(), "--phase".into(), phase.name().into(), "--index".into(), index.into()]);
        a
    }
}

/// The resources and placement of a plan's Slurm jobs.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--cpus-per-task` (also each task's `--threads`).
    pub cpus_per_task: Option<u32>,
    /// `--mem` in bytes (also each task's `--memory-limit`).
    pub mem: Option<u64>,
    /// `--time`, in Slurm's notation (`30`, `2:00:00`, `1-00:00:00`).
    pub time: Option<String>,
}

/// The sbatch script of one phase.
#[derive(Clone, Debug)]
pub struct SlurmScript {
    /// Its phase.
    pub phase: Phase,
    /// Its tasks (the array's size).
    pub tasks: usize,
    /// Where it is written: `DIR/slurm/PHASE.sbatch`.
    pub path: PathBuf,
    /// Its text.
    pub text: String,
}

/// The folder of a plan's task logs: `DIR/logs`, one `PHASE-INDEX.out` each.
pub fn log_dir(dir: &Path) -> PathBuf {
    dir.join("logs")
}

/// The sbatch scripts of the plan in `dir`, one job array per phase.
///
/// # Errors
/// A folder name Slurm's directives cannot hold (a newline), a time limit
/// not in Slurm's notation, or a partition name with spaces.
pub fn slurm_scripts(dir: &Path, plan: &Plan, exe: &Path, opts: &SlurmOptions) -> Result<Vec<SlurmScript>> {
    let text = dir.to_string_lossy();
    if text.contains(['\n', '"', '\\']) {
        return Err(invalid(format!("{}: a work folder for Slurm cannot have a newline, a double quote or a backslash in its name", dir.display())));
    }
    if let Some(t) = &opts.time {
        if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit() || b == b':' || b == b'-') {
            return Err(invalid(format!("--time {t}: Slurm's time limits are MINUTES, HH:MM:SS or D-HH:MM:SS")));
        }
    }
    if let Some(p) = &opts.partition {
        if p.is_empty() || !p.bytes().all(|b| b.is_ascii_alphanumeric() || b"_-.,".contains(&b)) {
            return Err(invalid(format!("--partition {p}: not a partition name")));
        }
    }
    let command = TaskCommand { exe: exe.to_path_buf(), threads: opts.cpus_per_task, memory_limit: opts.mem };
    // `%` starts a pattern in Slurm's file names; `%%` is a `%`.
    let logs = log_dir(dir).to_string_lossy().replace('%', "%%");
    Ok(plan
        .phases
        .iter()
        .map(|p| {
            let name = p.phase.name();
            let mut s = String::from("#!/bin/sh\n");
            s += &format!("#SBATCH --job-name=medzone-{name}\n");
            s += &format!("#SBATCH --array=0-{}\n", p.tasks.len() - 1);
            s += &format!("#SBATCH --output=\"{logs}/{name}-%a.out\"\n");
            if let Some(part) = &opts.partition {
                s += &format!("#SBATCH --partition={part}\n");
            }
            if let Some(c) = opts.cpus_per_task {
                s += &format!("#SBATCH --cpus-per-task={c}\n");
            }
            if let Some(m) = opts.mem {
                s += &format!("#SBATCH --mem={}M\n", m.div_ceil(1 << 20));
            }
            if let Some(t) = &opts.time {
                s += &format!("#SBATCH --time={t}\n");
            }
            s += "#SBATCH --requeue\n#SBATCH --kill-on-invalid-dep=yes\n";
            s += &format!("# Phase {name} of the medzone plan in {}: {} task(s).\n", dir.display(), p.tasks.len());
            let args = command.args(dir, p.phase, "__INDEX__");
            let line: Vec<String> = args.iter().map(|a| if a == "__INDEX__" { "\"$SLURM_ARRAY_TASK_ID\"".into() } else { shell_word(a) }).collect();
            s += &format!("exec {}\n", line.join(" "));
            SlurmScript { phase: p.phase, tasks: p.tasks.len(), path: dir.join("slurm").join(format!("{name}.sbatch")), text: s }
        })
        .collect())
}

/// A job `sbatch` accepted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SubmittedJob {
    /// Its phase.
    pub phase: Phase,
    /// Its job id.
    pub id: String,
}

fn run_tool(cmd: &mut Command) -> Result<String> {
    let name = format!("{:?}", cmd.get_program());
    let out = cmd.output().step(|| format!("running {name} (is Slurm installed here?)"))?;
    if !out.status.success() {
        return Err(invalid(format!("{name} failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim())));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Writes the scripts into `DIR/slurm/` and submits them in phase order,
/// each phase after the one before has ended well (`afterok`; a failed
/// phase cancels those after it). Gives the jobs.
///
/// # Errors
/// A script that cannot be written, or `sbatch` missing or refusing one.
pub fn submit(dir: &Path, scripts: &[SlurmScript]) -> Result<Vec<SubmittedJob>> {
    std::fs::create_dir_all(dir.join("slurm")).step(|| format!("creating {}", dir.join("slurm").display()))?;
    std::fs::create_dir_all(log_dir(dir)).step(|| format!("creating {}", log_dir(dir).display()))?;
    let mut jobs: Vec<SubmittedJob> = Vec::new();
    for s in scripts {
        crate::output::write_with(&s.path, |f| std::io::Write::write_all(f, s.text.as_bytes())).step(|| format!("writing {}", s.path.display()))?;
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable");
        if let Some(prev) = jobs.last() {
            cmd.arg(format!("--dependency=afterok:{}", prev.id));
        }
        let out = run_tool(cmd.arg(&s.path))?;
        // `--parsable` prints `ID` or `ID;CLUSTER`.
        let id = out.trim().split(';').next().unwrap_or_default().to_string();
        if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
            return Err(invalid(format!("sbatch accepted {} but printed {:?}, not a job id", s.path.display(), out.trim())));
        }
        jobs.push(SubmittedJob { phase: s.phase, id });
    }
    Ok(jobs)
}

/// Whether any of `jobs` is still queued or running (a job Slurm no
/// longer knows has ended); `None` when `squeue` failed otherwise (the
/// controller busy, say).
fn any_queued(jobs: &[SubmittedJob]) -> Result<Option<bool>> {
    let ids: Vec<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
    let out = Command::new("squeue").args(["-h", "-o", "%i", "-j", &ids.join(",")]).output().step(|| "running squeue".to_string())?;
    if out.status.success() {
        return Ok(Some(!out.stdout.trim_ascii().is_empty()));
    }
    // squeue refuses a list of ids none of which it knows: all have ended.
    Ok(String::from_utf8_lossy(&out.stderr).contains("Invalid job id").then_some(false))
}

/// How long `wait` goes on polling through failures of `squeue`.
const SQUEUE_PATIENCE: Duration = Duration::from_secs(300);

/// Waits until `jobs` have left the queue, polling every `poll`, then
/// checks the plan: every task done.
///
/// # Errors
/// `squeue` missing, or a task not done: the message names each such task
/// (phase, index, label), what it is, and the last line of its log.
pub fn wait(dir: &Path, jobs: &[SubmittedJob], poll: Duration) -> Result<()> {
    let mut failing_since: Option<std::time::Instant> = None;
    loop {
        match any_queued(jobs)? {
            Some(false) => break,
            Some(true) => failing_since = None,
            None => {
                let since = *failing_since.get_or_insert_with(std::time::Instant::now);
                if since.elapsed() > SQUEUE_PATIENCE {
                    return Err(invalid(format!("squeue has failed for {} s; the jobs may still run", SQUEUE_PATIENCE.as_secs())));
                }
            }
        }
        std::thread::sleep(poll);
    }
    check_done(dir)
}

/// `Ok` when every task of the plan in `dir` is done; else an error naming
/// the first phase with a task not done, each such task and its log's last
/// line.
///
/// # Errors
/// As said.
pub fn check_done(dir: &Path) -> Result<()> {
    let status = plan::status(dir)?;
    let Some(first) = status.iter().find(|t| !matches!(t.state, TaskState::Done(_))) else { return Ok(()) };
    let phase = first.phase;
    let failed: Vec<String> = status
        .iter()
        .filter(|t| t.phase == phase && !matches!(t.state, TaskState::Done(_)))
        .map(|t| {
            let log = log_dir(dir).join(format!("{}-{}.out", t.phase.name(), t.index));
            let last = std::fs::read_to_string(&log)
                .ok()
                .and_then(|s| s.lines().rev().find(|l| !l.trim().is_empty()).map(|l| format!(": {}", l.trim())))
                .unwrap_or_default();
            let why = match &t.state {
                TaskState::Damaged(why) => format!(" ({why})"),
                _ => String::new(),
            };
            format!("task {} {} ({}) is {}{why}; its log {}{last}", t.phase.name(), t.index, t.label, t.state.word(), log.display())
        })
        .collect();
    Err(invalid(format!("phase {} did not finish: {}", phase.name(), failed.join("; "))))
}

/// Where a plan's Kubernetes Jobs find the work folder and the binary.
#[derive(Clone, Debug)]
pub struct K8sOptions {
    /// The container image, with `medzone` on its PATH.
    pub image: String,
    /// The PersistentVolumeClaim of the shared file system.
    pub claim: String,
    /// Where the claim is mounted in the container. The plan's paths (work
    /// folder, input, outputs) must be valid there as they are.
    pub mount: PathBuf,
    /// CPUs per task (requests and limits; also `--threads`).
    pub cpus: Option<u32>,
    /// Memory per task in bytes (requests and limits; also `--memory-limit`).
    pub memory: Option<u64>,
    /// Tasks of a phase run at once, at most (default: all).
    pub parallelism: Option<u32>,
    /// Only this phase's Job (default: every phase's).
    pub phase: Option<Phase>,
}

/// A YAML scalar in double quotes.
fn yaml_str(s: &str) -> String {
    serde_json::to_string(s).expect("a string serializes")
}

/// The plan in `dir` as Kubernetes Indexed Jobs, one per phase, as one
/// YAML stream (or the one of [`K8sOptions::phase`]): each Job's pods run
/// `medzone task` with the index from `JOB_COMPLETION_INDEX`. Kubernetes
/// does not chain Jobs: apply each once the one before is complete
/// (`kubectl wait --for=condition=complete`).
///
/// # Errors
/// A name Kubernetes would refuse.
pub fn k8s_jobs(dir: &Path, plan: &Plan, opts: &K8sOptions) -> Result<String> {
    if opts.image.is_empty() || opts.image.chars().any(char::is_whitespace) {
        return Err(invalid(format!("--image {:?}: not an image reference", opts.image)));
    }
    let dns = |s: &str| !s.is_empty() && s.len() <= 63 && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
    if !dns(&opts.claim) {
        return Err(invalid(format!("--claim {:?}: a claim's name is lower-case letters, digits and '-'", opts.claim)));
    }
    // `$(…)` and `$$` mean something to Kubernetes in a command.
    for p in [dir, opts.mount.as_path()] {
        if p.to_string_lossy().contains('$') {
            return Err(invalid(format!("{}: a path for Kubernetes cannot have a `$` in it", p.display())));
        }
    }
    // Job names: medzone-<the plan id's first 8 hex digits>-<phase>.
    let id = plan.id.get(..8).unwrap_or(&plan.id);
    let command = TaskCommand { exe: PathBuf::from("medzone"), threads: opts.cpus, memory_limit: opts.memory };
    let mut y =
        format!("# The medzone plan in {}, as Kubernetes Indexed Jobs: one per phase,\n# each applied once the one before is complete.\n", dir.display());
    for p in plan.phases.iter().filter(|p| opts.phase.is_none_or(|only| only == p.phase)) {
        let name = p.phase.name();
        let args: Vec<String> = command.args(dir, p.phase, "$(JOB_COMPLETION_INDEX)").into_iter().map(|a| yaml_str(&a)).collect();
        y += "---\n";
        y += "apiVersion: batch/v1\nkind: Job\nmetadata:\n";
        y += &format!("  name: medzone-{id}-{name}\n");
        y += &format!("  labels:\n    app.kubernetes.io/name: medzone\n    medzone/plan: \"{id}\"\n    medzone/phase: {name}\n");
        y += "spec:\n  completionMode: Indexed\n";
        y += &format!("  completions: {}\n", p.tasks.len());
        y += &format!("  parallelism: {}\n", opts.parallelism.map_or(p.tasks.len(), |n| (n as usize).min(p.tasks.len())));
        y += "  backoffLimit: 6\n  template:\n    metadata:\n      labels:\n        app.kubernetes.io/name: medzone\n";
        y += &format!("        medzone/phase: {name}\n");
        y += "    spec:\n      restartPolicy: Never\n      containers:\n      - name: task\n";
        y += &format!("        image: {}\n", yaml_str(&opts.image));
        y += &format!("        command: [{}]\n", args.join(", "));
        // Set by the Job controller too; named here so that `$(…)` above
        // expands whatever the cluster's version.
        y += "        env:\n        - name: JOB_COMPLETION_INDEX\n          valueFrom:\n            fieldRef:\n";
        y += "              fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']\n";
        if opts.cpus.is_some() || opts.memory.is_some() {
            let mut r = String::new();
            if let Some(c) = opts.cpus {
                r += &format!("            cpu: \"{c}\"\n");
            }
            if let Some(m) = opts.memory {
                r += &format!("            memory: \"{}Mi\"\n", m.div_ceil(1 << 20));
            }
            y += &format!("        resources:\n          requests:\n{r}          limits:\n{r}");
        }
        y += &format!("        volumeMounts:\n        - name: work\n          mountPath: {}\n", yaml_str(&opts.mount.to_string_lossy()));
        y += &format!("      volumes:\n      - name: work\n        persistentVolumeClaim:\n          claimName: {}\n", opts.claim);
    }
    Ok(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_words_survive_quotes_and_spaces() {
        assert_eq!(shell_word("/a/b-c.vdb"), "/a/b-c.vdb");
        assert_eq!(shell_word("a b"), "'a b'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
        assert_eq!(shell_word(""), "''");
    }
}
