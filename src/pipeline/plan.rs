//! A family run as a plan of tasks in a work folder that every worker can
//! reach (a shared file system), for a cluster: `medzone plan` writes it,
//! `medzone task` runs one task, `medzone plan --status` says where it
//! stands, and the scheduler front ends ([`crate::cluster`]) submit it.
//!
//! The work folder holds
//! - `plan.json`: the job (every path absolute, the stage cache in
//!   `cache/` unless the job names one), the stage key's hash the input had
//!   when planned, and the phases with their tasks;
//! - `tasks/PHASE-INDEX.json`: a finished task's record (its wall time,
//!   its process' peak resident set, and the xxh3 of each of its outputs),
//!   written after its outputs, by a rename;
//! - `tasks/PHASE-INDEX.lock`: held by a running task (`flock`).
//!
//! The phases are [`Phase::ALL`]: shares of the distance stage's tiles,
//! shares of the medial stage's tiles, the shared stages (every tile taken
//! from the tile tasks' stores), a task per family member, then the report.
//! A task runs [`run_part`], the code `medzone run` runs as a whole
//! ([`crate::pipeline::run_family`]); the tasks pass their results on
//! through the stage cache (the tile tasks through stores of their own in
//! it, `cache/KEY.tasks/PHASE-INDEX`, gone once the shared task is done),
//! whose entries and records are checksummed and written by renames. So a task that is run
//! again (retried, requeued, or after a kill) either finds its record and
//! outputs intact and does nothing, or resumes from the cache's
//! checkpoints and writes the same bytes; two copies of one task at once
//! wait for each other on the task's lock.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::cache::{file_hash, EntryLock};
use crate::error::{Error, Result, StepContext};
use crate::input::BUILTIN_PREFIX;
use crate::pipeline::family::{check_outputs, member_paths, planned_outputs, prepare_outputs, run_part, stage_key, FamilyError, FamilyJob, Phase, TaskContext};
use crate::pipeline::report::{FamilyReport, PhaseReport};
use crate::progress::Observer;

/// The plan file in a work folder.
pub const PLAN_FILE: &str = "plan.json";

/// The version of the work folder's layout.
const PLAN_FORMAT: u32 = 1;

/// The most tasks a tiled phase can have.
pub const MAX_TILE_TASKS: usize = 4096;

/// A run's plan, as `plan.json` holds it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Plan {
    /// The work folder's layout version.
    pub format: u32,
    /// The medzone version that made the plan: tasks of another refuse it.
    pub medzone_version: String,
    /// The plan's id, 16 hex digits (from its folder's path when planned):
    /// its tile stores in a shared cache are its own.
    pub id: String,
    /// The run, with absolute paths and a stage cache.
    pub job: FamilyJob,
    /// The input as named when planning (the files' metadata shows it so).
    pub input_shown: String,
    /// The hash of the stage cache key when planned
    /// ([`crate::pipeline::family::stage_key`]).
    pub stage_key: String,
    /// Tasks per tiled phase (distance, medial).
    pub tile_tasks: usize,
    /// The phases in order, each with its tasks' labels.
    pub phases: Vec<PlannedPhase>,
}

/// One phase of a plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedPhase {
    /// Which phase.
    pub phase: Phase,
    /// A label per task (`γ 0.300`), in index order.
    pub tasks: Vec<String>,
}

/// One output of a finished task and its xxh3.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskOutput {
    /// The file.
    pub path: PathBuf,
    /// Its xxh3, hex.
    pub xxh3: String,
}

/// What a finished task recorded (`tasks/PHASE-INDEX.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskRecord {
    /// Its phase.
    pub phase: Phase,
    /// Its index in the phase.
    pub index: usize,
    /// Its label.
    pub label: String,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Peak resident set of its process, bytes (0 if unknown).
    pub peak_rss_bytes: u64,
    /// The machine it ran on.
    pub host: String,
    /// Its outputs.
    pub outputs: Vec<TaskOutput>,
}

/// Where a task stands.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskState {
    /// Its record is there and its outputs have the recorded bytes.
    Done(TaskRecord),
    /// A process holds its lock.
    Running,
    /// Not run, or it failed or was killed before it finished.
    Missing,
    /// Its record or an output is unreadable or altered: it runs again.
    Damaged(String),
}

impl TaskState {
    /// One word: `done`, `running`, `missing`, `damaged`.
    pub fn word(&self) -> &'static str {
        match self {
            TaskState::Done(_) => "done",
            TaskState::Running => "running",
            TaskState::Missing => "missing",
            TaskState::Damaged(_) => "damaged",
        }
    }
}

/// One task of a plan and where it stands.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskStatus {
    /// Its phase.
    pub phase: Phase,
    /// Its index in the phase.
    pub index: usize,
    /// Its label.
    pub label: String,
    /// Where it stands.
    pub state: TaskState,
}

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

/// `path` made absolute against the current folder (not resolved: a link
/// stays a link for the output checks to refuse).
fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).map_err(|e| invalid(format!("{}: {e}", path.display())))
}

impl Plan {
    /// The phase `phase` of the plan.
    pub fn phase(&self, phase: Phase) -> Option<&PlannedPhase> {
        self.phases.iter().find(|p| p.phase == phase)
    }

    /// The stage cache's folder.
    pub fn cache(&self) -> &Path {
        self.job.cache.as_deref().expect("a plan's job has a cache")
    }

    /// The id as a number.
    pub fn id_number(&self) -> u64 {
        u64::from_str_radix(&self.id, 16).expect("a loaded plan's id is hex")
    }

    /// The folder of the tile tasks' stores.
    fn tile_stores(&self) -> PathBuf {
        crate::cache::tile_tasks_dir(self.cache(), &self.stage_key, self.id_number())
    }

    /// The outputs task `index` of `phase` writes, as they are named before
    /// it runs: a tile task's store, the shared task's cache entry, the
    /// members' files, the report and point cloud.
    fn outputs(&self, phase: Phase, index: usize) -> Vec<PathBuf> {
        let job = &self.job;
        match phase {
            Phase::Distance | Phase::Medial => {
                vec![self.tile_stores().join(format!("{}-{index}", phase.name())).join(crate::store::INDEX_NAME)]
            }
            Phase::Shared => vec![self.cache().join(&self.stage_key).join(crate::store::INDEX_NAME)],
            Phase::Zones => vec![member_paths(&job.output, job.gammas.len())[index].clone()],
            Phase::Finish => job.report.iter().chain(&job.ma_points).cloned().collect(),
        }
    }
}

/// The plan of `job` in the work folder `dir`, with `tile_tasks` tasks
/// for each tiled phase (at least 1): the job's paths made
/// absolute (the tasks run elsewhere, in other folders), its cache in
/// `dir/cache` unless it names one, its outputs checked as `medzone run`
/// checks them, its input read once for the stage key; written to
/// `dir/plan.json`. A folder that holds the same plan already is taken as
/// it is (its finished tasks stay finished); one that holds another plan is
/// refused.
///
/// # Errors
/// An input that cannot be read, an output refused, a folder that cannot
/// be written, or a folder holding another plan.
pub fn make(job: &FamilyJob, dir: &Path, tile_tasks: usize, observer: &dyn Observer) -> Result<Plan> {
    if !(1..=MAX_TILE_TASKS).contains(&tile_tasks) {
        return Err(invalid(format!("a plan has 1 to {MAX_TILE_TASKS} tasks per tiled phase, not {tile_tasks}")));
    }
    let dir = absolute(dir)?;
    let mut job = job.clone();
    let input_shown = job.input.clone();
    if !job.input.starts_with(BUILTIN_PREFIX) {
        job.input = absolute(Path::new(&job.input))?.to_string_lossy().into_owned();
    }
    job.output = absolute(&job.output)?;
    job.report = job.report.as_deref().map(absolute).transpose()?;
    job.ma_points = job.ma_points.as_deref().map(absolute).transpose()?;
    job.cache = Some(absolute(job.cache.as_deref().unwrap_or(&dir.join("cache")))?);
    // The checks of a run; killed runs' temporaries are removed only for a
    // new plan (the tasks of one already there may be writing theirs).
    let outputs = planned_outputs(&job);
    check_outputs(&outputs, &job.input)?;
    let paths = member_paths(&job.output, job.gammas.len());
    let key = stage_key(&job)?;
    let phases = Phase::ALL
        .iter()
        .map(|&phase| PlannedPhase {
            phase,
            tasks: (0..phase.tasks(job.gammas.len(), tile_tasks))
                .map(|i| match phase {
                    Phase::Distance => format!("distance tiles, share {} of {tile_tasks}", i + 1),
                    Phase::Medial => format!("medial-axis tiles, share {} of {tile_tasks}", i + 1),
                    Phase::Shared => "distance, Ω's topology, medial axis, thinning".to_string(),
                    Phase::Zones => format!("γ {:.3} → {}", job.gammas[i], paths[i].display()),
                    Phase::Finish => "report and point cloud".to_string(),
                })
                .collect(),
        })
        .collect();
    let id = format!("{:016x}", xxhash_rust::xxh3::xxh3_64(dir.as_os_str().as_encoded_bytes()));
    let plan = Plan { format: PLAN_FORMAT, medzone_version: env!("CARGO_PKG_VERSION").into(), id, job, input_shown, stage_key: key, tile_tasks, phases };
    std::fs::create_dir_all(dir.join("tasks")).step(|| format!("creating the work folder {}", dir.display()))?;
    let file = dir.join(PLAN_FILE);
    if file.exists() {
        let there = load(&dir)?;
        let same = serde_json::to_value(&there.job).ok() == serde_json::to_value(&plan.job).ok()
            && there.stage_key == plan.stage_key
            && there.input_shown == plan.input_shown
            && there.tile_tasks == plan.tile_tasks;
        if !same {
            return Err(invalid(format!("{} holds the plan of another run; plan this one in a folder of its own (or remove that one)", dir.display())));
        }
        observer.say(&format!("{}: the same plan is there already; its finished tasks stay finished", dir.display()));
        return Ok(there);
    }
    prepare_outputs(observer, &outputs, &plan.job.input)?;
    let text = serde_json::to_vec_pretty(&plan).map_err(|e| Error::Other(Box::new(e)))?;
    crate::output::write_with(&file, |f| std::io::Write::write_all(f, &text)).step(|| format!("writing {}", file.display()))?;
    Ok(plan)
}

/// The plan in the work folder `dir`.
///
/// # Errors
/// No plan there, an unreadable one, or one of another layout or version.
pub fn load(dir: &Path) -> Result<Plan> {
    let file = dir.join(PLAN_FILE);
    let bytes = crate::infile::read(&file).step(|| format!("reading the plan {} (made by `medzone plan`)", file.display()))?;
    let plan: Plan = serde_json::from_slice(&bytes).map_err(|e| invalid(format!("{} is not a plan medzone can read: {e}", file.display())))?;
    if plan.format != PLAN_FORMAT || plan.medzone_version != env!("CARGO_PKG_VERSION") {
        return Err(invalid(format!(
            "{} was made by medzone {} (layout {}); this is medzone {}: plan the run again with this version",
            file.display(),
            plan.medzone_version,
            plan.format,
            env!("CARGO_PKG_VERSION")
        )));
    }
    let hex16 = |s: &str| s.len() == 16 && s.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase());
    let damaged = |what: &str| invalid(format!("{} is not a plan medzone can read: {what}", file.display()));
    if plan.job.cache.is_none() || plan.phases.iter().map(|p| p.phase).ne(Phase::ALL) {
        return Err(damaged("its cache or phases are missing"));
    }
    if !hex16(&plan.id) || !hex16(&plan.stage_key) {
        return Err(damaged("its id or stage key is not 16 hex digits"));
    }
    if plan.job.gammas.is_empty() || !(1..=MAX_TILE_TASKS).contains(&plan.tile_tasks) {
        return Err(damaged("it has no γ, or tile tasks out of range"));
    }
    for p in &plan.phases {
        if p.tasks.len() != p.phase.tasks(plan.job.gammas.len(), plan.tile_tasks) {
            return Err(invalid(format!("{} is not a plan medzone can read: phase {} has {} tasks", file.display(), p.phase.name(), p.tasks.len())));
        }
    }
    Ok(plan)
}

fn record_path(dir: &Path, phase: Phase, index: usize) -> PathBuf {
    dir.join("tasks").join(format!("{}-{index}.json", phase.name()))
}

fn lock_path(dir: &Path, phase: Phase, index: usize) -> PathBuf {
    dir.join("tasks").join(format!("{}-{index}.lock", phase.name()))
}

/// Where task `index` of `phase` stands, from its lock, its record and
/// its outputs' bytes.
fn state(dir: &Path, phase: Phase, index: usize) -> TaskState {
    if EntryLock::is_held(&lock_path(dir, phase, index)) {
        return TaskState::Running;
    }
    recorded(dir, phase, index)
}

/// Where task `index` of `phase` stands from its record and its outputs'
/// bytes alone (for the holder of its lock). A tile task's store is gone
/// once the shared task, which takes its tiles, is done: it is done then.
fn recorded(dir: &Path, phase: Phase, index: usize) -> TaskState {
    let path = record_path(dir, phase, index);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return TaskState::Missing,
        Err(e) => return TaskState::Damaged(format!("{}: {e}", path.display())),
    };
    let record: TaskRecord = match serde_json::from_slice(&bytes) {
        Ok(r) => r,
        Err(e) => return TaskState::Damaged(format!("{}: {e}", path.display())),
    };
    if record.phase != phase || record.index != index {
        return TaskState::Damaged(format!("{} records task {} of phase {}", path.display(), record.index, record.phase.name()));
    }
    let altered = record.outputs.iter().find_map(|o| match file_hash(&o.path) {
        Ok(h) if h == o.xxh3 => None,
        Ok(_) => Some(format!("{} has changed since the task wrote it", o.path.display())),
        Err(e) => Some(format!("{}: {e}", o.path.display())),
    });
    match altered {
        Some(why) if !(matches!(phase, Phase::Distance | Phase::Medial) && matches!(recorded(dir, Phase::Shared, 0), TaskState::Done(_))) => {
            TaskState::Damaged(why)
        }
        _ => TaskState::Done(record),
    }
}

/// Every task of the plan in `dir` and where it stands.
///
/// # Errors
/// As [`load`].
pub fn status(dir: &Path) -> Result<Vec<TaskStatus>> {
    let plan = load(dir)?;
    Ok(plan
        .phases
        .iter()
        .flat_map(|p| {
            p.tasks.iter().enumerate().map(|(index, label)| TaskStatus { phase: p.phase, index, label: label.clone(), state: state(dir, p.phase, index) })
        })
        .collect())
}

/// What running a task came to.
#[derive(Debug)]
pub struct TaskOutcome {
    /// Its record.
    pub record: TaskRecord,
    /// Whether an earlier run had finished it (nothing was done).
    pub already_done: bool,
    /// The report, from the finish task.
    pub report: Option<FamilyReport>,
}

/// Runs task `index` of `phase` of the plan in `dir` (waiting while
/// another process runs the same task), unless it is done: its part of
/// the run ([`run_part`]), then its record. The tasks of the phases before
/// must be done.
///
/// # Errors
/// An unreadable plan, a task out of range, earlier tasks not done, or the
/// part's failure (with the checkpoints it kept for the next try).
pub fn run_task(dir: &Path, phase: Phase, index: usize, observer: &dyn Observer) -> Result<TaskOutcome, FamilyError> {
    let plain = |error: Error| FamilyError { error, kept: Vec::new() };
    let t0 = Instant::now();
    let plan = load(dir).map_err(plain)?;
    let planned = plan.phase(phase).expect("a loaded plan has every phase");
    let Some(label) = planned.tasks.get(index) else {
        return Err(plain(invalid(format!(
            "phase {} of the plan in {} has {} tasks (indices 0 to {}), not {index}",
            phase.name(),
            dir.display(),
            planned.tasks.len(),
            planned.tasks.len().saturating_sub(1)
        ))));
    };
    let lock = lock_path(dir, phase, index);
    let _lock = EntryLock::acquire(&lock, || observer.say(&format!("task {} {index}: waiting for another process running it", phase.name())))
        .map_err(|e| plain(Error::Other(Box::new(e))))?;
    if let TaskState::Done(record) = recorded(dir, phase, index) {
        observer.say(&format!("task {} {index} ({label}) was finished by an earlier run; nothing to do", phase.name()));
        return Ok(TaskOutcome { record, already_done: true, report: None });
    }
    let mut earlier = Vec::new();
    for p in plan.phases.iter().take_while(|p| p.phase != phase) {
        let mut tasks = Vec::new();
        for i in 0..p.tasks.len() {
            match state(dir, p.phase, i) {
                TaskState::Done(r) => tasks.push((r.seconds, r.peak_rss_bytes)),
                other => {
                    return Err(plain(invalid(format!(
                        "task {} {i} ({}) is {}: the tasks of phase {} need every task of the phases before",
                        p.phase.name(),
                        p.tasks[i],
                        other.word(),
                        phase.name()
                    ))))
                }
            }
        }
        earlier.push(PhaseReport::of(p.phase.name(), tasks));
    }
    let task = TaskContext { earlier: &earlier, stage_key: Some(&plan.stage_key), shown_input: Some(&plan.input_shown) };
    let report = run_part(&plan.job, phase.part(index, plan.tile_tasks, plan.id_number()), task, observer)?;
    let mut outputs = Vec::new();
    for path in plan.outputs(phase, index) {
        let xxh3 = file_hash(&path).step(|| format!("reading {}, an output of task {} {index}", path.display(), phase.name())).map_err(plain)?;
        outputs.push(TaskOutput { path, xxh3 });
    }
    let record = TaskRecord {
        phase,
        index,
        label: label.clone(),
        seconds: t0.elapsed().as_secs_f64(),
        peak_rss_bytes: crate::memory::peak_rss().unwrap_or(0),
        host: host_name(),
        outputs,
    };
    let path = record_path(dir, phase, index);
    let text = serde_json::to_vec_pretty(&record).map_err(|e| plain(Error::Other(Box::new(e))))?;
    crate::output::write_with(&path, |f| std::io::Write::write_all(f, &text)).step(|| format!("writing {}", path.display())).map_err(plain)?;
    if phase == Phase::Shared {
        // Its cache entry holds what the tile tasks' stores did.
        let stores = plan.tile_stores();
        if stores.exists() {
            std::fs::remove_dir_all(&stores).step(|| format!("removing {}, the tile tasks' stores", stores.display())).map_err(plain)?;
        }
        // The key's folder of plans' stores, when no other plan has any.
        if let Some(parent) = stores.parent() {
            let _ = std::fs::remove_dir(parent);
        }
    }
    Ok(TaskOutcome { record, already_done: false, report })
}

/// This machine's name, for the task records.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").map(|s| s.trim().to_string()).unwrap_or_default()
}
