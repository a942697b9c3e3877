//! `medzone plan`, `task`, `slurm` and `k8s`: a run as a plan of tasks
//! ([`medzone::pipeline::plan`]) and its scheduler front ends
//! ([`medzone::cluster`]).

use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context, Result};

use medzone::cluster::{self, K8sOptions, SlurmOptions};
use medzone::pipeline::family::Phase;
use medzone::pipeline::plan::{self, TaskState};
use medzone::progress::Observer;

use crate::cli::{K8sArgs, PlanArgs, SlurmArgs};
use crate::Ui;

/// Writes the plan, or with `--status` says where its tasks stand.
pub(crate) fn plan(ui: &Ui, a: &PlanArgs) -> Result<()> {
    if let Some(dir) = &a.status {
        return status(dir);
    }
    let Some(dir) = &a.work else { bail!("`medzone plan` needs --work DIR") };
    let job = a.run.job()?;
    crate::writes_files();
    let p = plan::make(&job, dir, a.tile_tasks, ui)?;
    let tasks: usize = p.phases.iter().map(|ph| ph.tasks.len()).sum();
    let each: Vec<String> = p.phases.iter().map(|ph| format!("{} {}", ph.phase.name(), ph.tasks.len())).collect();
    ui.say(&format!("planned {tasks} tasks in {} ({}); run them with `medzone slurm`, `medzone k8s` or `medzone task`", dir.display(), each.join(", ")));
    Ok(())
}

/// One line per task: phase, index, state, label (and why, if damaged),
/// then the count of each state.
pub(crate) fn status(dir: &Path) -> Result<()> {
    let tasks = plan::status(dir)?;
    let mut counts = [0usize; 4];
    for t in &tasks {
        let (slot, extra) = match &t.state {
            TaskState::Done(r) => (0, format!(" ({:.1} s, peak {:.0} MiB, on {})", r.seconds, r.peak_rss_bytes as f64 / 1048576.0, r.host)),
            TaskState::Running => (1, String::new()),
            TaskState::Missing => (2, String::new()),
            TaskState::Damaged(why) => (3, format!(": {why}")),
        };
        counts[slot] += 1;
        println!("{:<8} {:>4}  {:<8} {}{extra}", t.phase.name(), t.index, t.state.word(), t.label);
    }
    println!("{} done, {} running, {} missing, {} damaged", counts[0], counts[1], counts[2], counts[3]);
    Ok(())
}

/// Runs one task of a plan.
pub(crate) fn task(ui: &Ui, dir: &Path, phase: Phase, index: usize) -> Result<()> {
    crate::writes_files();
    let outcome = plan::run_task(dir, phase, index, ui)?;
    if !outcome.already_done {
        let r = &outcome.record;
        ui.say(&format!("task {} {} ({}) done in {:.1} s, peak {:.0} MiB", phase.name(), index, r.label, r.seconds, r.peak_rss_bytes as f64 / 1048576.0));
    }
    Ok(())
}

/// Writes and submits (or prints) the plan's sbatch scripts.
pub(crate) fn slurm(ui: &Ui, a: &SlurmArgs) -> Result<()> {
    let dir = std::path::absolute(&a.dir).with_context(|| a.dir.display().to_string())?;
    let p = plan::load(&dir)?;
    let exe = std::env::current_exe().context("finding the medzone binary for the tasks")?;
    let opts = SlurmOptions { partition: a.partition.clone(), cpus_per_task: a.cpus_per_task, mem: a.mem, time: a.time.clone() };
    let scripts = cluster::slurm_scripts(&dir, &p, &exe, &opts)?;
    if a.dry_run {
        for s in &scripts {
            println!("# {}\n{}", s.path.display(), s.text);
        }
        return Ok(());
    }
    crate::writes_files();
    let jobs = cluster::submit(&dir, &scripts)?;
    for (j, s) in jobs.iter().zip(&scripts) {
        // The job ids go to standard output, one per phase, for scripts.
        println!("{} {} ({} tasks)", j.phase.name(), j.id, s.tasks);
    }
    if a.wait {
        ui.say("waiting for the jobs to end");
        cluster::wait(&dir, &jobs, Duration::from_secs(1))?;
        ui.say(&format!("every task of the plan in {} is done", dir.display()));
    }
    Ok(())
}

/// Prints the plan's Kubernetes Jobs.
pub(crate) fn k8s(a: &K8sArgs) -> Result<()> {
    let dir = std::path::absolute(&a.dir).with_context(|| a.dir.display().to_string())?;
    let p = plan::load(&dir)?;
    let opts = K8sOptions {
        image: a.image.clone(),
        claim: a.claim.clone(),
        mount: a.mount.clone().unwrap_or_else(|| dir.clone()),
        cpus: a.cpus,
        memory: a.memory,
        parallelism: a.parallelism,
        phase: a.phase.map(|p| p.phase()),
    };
    println!("{}", cluster::k8s_jobs(&dir, &p, &opts)?.trim_end());
    Ok(())
}
