//! A whole family run, as the command line's `medzone run` does it: the
//! outputs checked before any work, the shared stages read from the stage
//! cache or computed (and stored) under the entry's lock, the scratch
//! files beside the outputs, then per γ (under its own lock) a member kept
//! from an earlier run or computed, written and recorded, then the MA's
//! point cloud and the report. One call: [`run_family`].
//!
//! Scratch files go in the first output's folder (a disk the outputs must
//! fit on anyway) and are unlinked at creation, so nothing is left behind
//! even by a killed run. Resume checkpoints are kept on disk when the run
//! fails, and [`FamilyError::kept`] names them.

use std::cell::RefCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::cache::{Checkpoint, EntryLock, Lookup, StageCache, ZoneLookup, ZoneRecords};
use crate::error::{Error, Result, StepContext};
use crate::input::{InputOptions, Source, BUILTIN_PREFIX};
use crate::lattice::GridSpec;
use crate::medial::rule::MaMethod;
use crate::output::Planned;
use crate::pipeline::key::{StageKey, ZoneKey};
use crate::pipeline::metadata::{self, Meta};
use crate::pipeline::report::{CacheReport, FamilyReport, PhaseReport, RefinementReport, ScratchReport, ZoneReport};
use crate::pipeline::sampling::{check_half_width, Sampling};
use crate::pipeline::{self as stages, Prepared, Stage, ZoneConfig, ZoneResult, ZoneSummary};
use crate::progress::Observer;
use crate::store::{LeafSource, Spill, StoreError, TreeData};
use crate::tiles::{Storage, TileCheckpoint, TileKind};
use crate::vdb::{self, Codec, GridClass, GridView, Transform, WriteOptions};

/// A family run: the input, the lattice, the parameters, the γ values and
/// where everything goes.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct FamilyJob {
    /// A mesh file (.stl, .obj, .ply, .off) or `builtin:NAME`.
    pub input: String,
    /// How the input is read (sign rule, builtin parameters).
    pub input_options: InputOptions,
    /// How the lattice is chosen.
    pub sampling: Sampling,
    /// Narrow-band half-width in voxels, 1 to 64.
    pub half_width: f64,
    /// The medial-axis and zone parameters.
    pub config: ZoneConfig,
    /// The γ values, ascending and distinct, in [0, 1].
    pub gammas: Vec<f64>,
    /// The file of a single γ, or the name the members are numbered after
    /// ([`member_paths`]).
    pub output: PathBuf,
    /// Compression of the files' leaf buffers.
    pub codec: Codec,
    /// Store the grids' values as 16-bit halves
    /// ([`WriteOptions::half_float`]).
    pub half_float: bool,
    /// Where the JSON report goes, if anywhere.
    pub report: Option<PathBuf>,
    /// Where the MA's PLY point cloud goes, if anywhere.
    pub ma_points: Option<PathBuf>,
    /// The stage cache's folder, if any.
    pub cache: Option<PathBuf>,
    /// With a cache: thinning time between two snapshots of its state.
    pub snapshot_interval: Duration,
    /// Whether the medial stage searches closest points only where a
    /// coarse cell's closest feature is not known (the result is the same).
    pub refine: bool,
    /// Edge of thinning's shards, voxels, if any
    /// ([`stages::PrepareOptions::shard_size`]).
    pub shard_size: Option<u32>,
}

/// A resume checkpoint a failed run left on disk.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeptCheckpoint {
    /// Its folder.
    pub dir: PathBuf,
    /// The bytes it holds.
    pub bytes: u64,
}

/// Why a family run failed, and the resume checkpoints it kept (a run
/// started again takes their finished tiles; removing them is safe). Its
/// message and sources are the error's own.
#[derive(Debug)]
pub struct FamilyError {
    /// What failed.
    pub error: Error,
    /// The checkpoints left on disk.
    pub kept: Vec<KeptCheckpoint>,
}

impl std::fmt::Display for FamilyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.error.fmt(f)
    }
}

impl std::error::Error for FamilyError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.error.source()
    }
}

/// `dir/name.vdb` → `dir/name_0001.vdb` for the i-th (1-based) file of a family.
pub fn numbered(output: &Path, i: usize) -> PathBuf {
    let stem = output.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = output.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "vdb".into());
    output.with_file_name(format!("{stem}_{i:04}.{ext}"))
}

/// The files of a family of `members` γ values: `output` itself for one,
/// else `output` numbered from 1 ([`numbered`]).
pub fn member_paths(output: &Path, members: usize) -> Vec<PathBuf> {
    if members == 1 {
        return vec![output.to_path_buf()];
    }
    (1..=members).map(|i| numbered(output, i)).collect()
}

/// An output named in messages by its option: `-o out.vdb`.
pub fn planned(option: &str, path: &Path) -> Planned {
    Planned { label: format!("{option} {}", path.display()), path: path.to_path_buf() }
}

/// The outputs of `job` as its messages name them: the members' files (by
/// `-o` for one), then `--report` and `--ma-points` if given.
pub fn planned_outputs(job: &FamilyJob) -> Vec<Planned> {
    let gammas = &job.gammas;
    let mut outputs: Vec<Planned> = if gammas.len() == 1 {
        vec![planned("-o", &job.output)]
    } else {
        let paths = member_paths(&job.output, gammas.len());
        paths.iter().zip(gammas).map(|(p, g)| Planned { label: format!("{} (the file of γ {g})", p.display()), path: p.clone() }).collect()
    };
    outputs.extend(job.report.iter().map(|r| planned("--report", r)));
    outputs.extend(job.ma_points.iter().map(|m| planned("--ma-points", m)));
    outputs
}

/// Checks a command's outputs before any work ([`crate::output::prepare`]:
/// regular files or new names, none the input, no two the same, names
/// that fit; their folders created) and says which stale temporaries of
/// killed runs it removed from their folders.
///
/// # Errors
/// [`Error::Other`] with the first output refused.
pub fn prepare_outputs(observer: &dyn Observer, outputs: &[Planned], input: &str) -> Result<()> {
    for p in crate::output::prepare(outputs, &inputs_of(input)).map_err(|e| Error::Other(Box::new(e)))? {
        observer.say(&format!("removed {}, a temporary file left by a run that was killed", p.display()));
    }
    Ok(())
}

/// [`prepare_outputs`] without removing stale temporaries
/// ([`crate::output::check`]): for a plan's tasks, and a plan already there.
///
/// # Errors
/// As [`prepare_outputs`].
pub fn check_outputs(outputs: &[Planned], input: &str) -> Result<()> {
    crate::output::check(outputs, &inputs_of(input)).map_err(|e| Error::Other(Box::new(e)))?;
    Ok(())
}

/// The input files an output may not replace: `input`, unless a builtin.
fn inputs_of(input: &str) -> Vec<&Path> {
    if input.starts_with(BUILTIN_PREFIX) {
        Vec::new()
    } else {
        vec![Path::new(input)]
    }
}

/// The error for a solid with no voxel inside: there is nothing to write.
pub fn empty_solid(source: &Source, spec: &GridSpec) -> Error {
    Error::Invalid(format!(
        "the solid is empty: no voxel of the lattice (voxel size {}) lies inside {}; a mesh that encloses no volume (open or flat) has none, \
         and a part thinner than a voxel needs a finer --resolution",
        spec.voxel_size,
        source.label()
    ))
}

/// Runs the family `job`: writes its members (and the report and point
/// cloud it asks for) and returns the report. With a cache, the shared
/// stages come from its entry when it holds them, members an earlier run
/// finished are kept, and a killed run's checkpoints are resumed; runs
/// sharing the cache are kept apart by its locks (`observer` hears when
/// one waits). Every output is written through [`crate::output`]: a
/// temporary file renamed into place.
///
/// # Errors
/// Parameters out of range and an empty solid ([`Error::Invalid`]), an
/// input that cannot be read, an output refused before any work, and any
/// failing write (of an output, a scratch file or the cache); the error
/// names the checkpoints kept for resuming.
pub fn run_family(job: &FamilyJob, observer: &dyn Observer) -> Result<FamilyReport, FamilyError> {
    let report = run_part(job, Part::All, TaskContext::default(), observer)?;
    Ok(report.expect("a whole run gives its report"))
}

/// A part of a family run: the whole of it, as `medzone run` does, or one
/// task of its plan ([`crate::pipeline::plan`]), which passes its results
/// on through the stage cache.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Everything, in this process.
    All,
    /// Share `index` of `of` of the tiles of the distance stage
    /// ([`Phase::Distance`]) or of the medial stage ([`Phase::Medial`]),
    /// kept in the task's store ([`StageCache::tile_task`]).
    Tiles {
        /// The tiled phase.
        phase: Phase,
        /// The share.
        index: usize,
        /// Of how many.
        of: usize,
        /// The plan's id (its tile stores are its own).
        plan: u64,
    },
    /// The shared stages (distance, Ω's topology, medial, thinning),
    /// stored in the cache, taking the tiles of `tile_tasks` tasks of each
    /// tiled phase from their stores.
    Shared {
        /// Tasks per tiled phase (0: none ran).
        tile_tasks: usize,
        /// The plan's id (whose tile stores it reads).
        plan: u64,
    },
    /// Member `i` (from 0) from the cached shared stages: its file written
    /// and recorded in the cache.
    Member(usize),
    /// Every member kept from the cache's records, then the point cloud
    /// and the report.
    Finish,
}

/// The phases of a run, in order; the tasks of one phase are independent
/// of each other and need every task of the phases before.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// The distance stage's tiles, in shares: [`Part::Tiles`].
    Distance,
    /// The medial stage's tiles, in shares: [`Part::Tiles`].
    Medial,
    /// One task: [`Part::Shared`].
    Shared,
    /// A task per member: [`Part::Member`].
    Zones,
    /// One task: [`Part::Finish`].
    Finish,
}

impl Phase {
    /// Every phase, in order.
    pub const ALL: [Phase; 5] = [Phase::Distance, Phase::Medial, Phase::Shared, Phase::Zones, Phase::Finish];

    /// Its name (the plan's, the command line's, the report's).
    pub const fn name(self) -> &'static str {
        match self {
            Phase::Distance => "distance",
            Phase::Medial => "medial",
            Phase::Shared => "shared",
            Phase::Zones => "zones",
            Phase::Finish => "finish",
        }
    }

    /// Its tasks in a family of `members` with `tile_tasks` tasks per
    /// tiled phase.
    pub fn tasks(self, members: usize, tile_tasks: usize) -> usize {
        match self {
            Phase::Distance | Phase::Medial => tile_tasks,
            Phase::Zones => members,
            Phase::Shared | Phase::Finish => 1,
        }
    }

    /// Task `index` of the phase (within [`Phase::tasks`]) of plan `plan`.
    pub fn part(self, index: usize, tile_tasks: usize, plan: u64) -> Part {
        match self {
            Phase::Distance | Phase::Medial => Part::Tiles { phase: self, index, of: tile_tasks, plan },
            Phase::Shared => Part::Shared { tile_tasks, plan },
            Phase::Zones => Part::Member(index),
            Phase::Finish => Part::Finish,
        }
    }
}

/// What a plan's task adds to its part of the run ([`run_part`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct TaskContext<'a> {
    /// The phases before (the finish task's report gives them).
    pub earlier: &'a [PhaseReport],
    /// The hash of the stage key the plan was made for ([`stage_key`]).
    pub stage_key: Option<&'a str>,
    /// The input as named when planning: the files' metadata names it so,
    /// as `medzone run` would, though the job holds it made absolute.
    pub shown_input: Option<&'a str>,
}

/// Runs `part` of `job`; the whole run and [`Part::Finish`] give the
/// report, whose phases are `task.earlier` followed by what this process
/// did (for [`Part::All`], every phase). A part other than [`Part::All`] needs
/// the job's cache, checks its outputs without removing other processes'
/// temporaries ([`crate::output::check`]: they may run on other machines)
/// and fails on a member index out of range. With `task.stage_key`, the
/// run fails unless the stage cache key it computes has that hash
/// ([`stage_key`]): a plan's input changed after planning is refused, not
/// recomputed.
///
/// # Errors
/// As [`run_family`].
pub fn run_part(job: &FamilyJob, part: Part, task: TaskContext<'_>, observer: &dyn Observer) -> Result<Option<FamilyReport>, FamilyError> {
    let open = OpenCheckpoints::default();
    Family { job, observer, open: &open, stage_key: task.stage_key, shown_input: task.shown_input }
        .run(part, task.earlier)
        .map_err(|error| FamilyError { error, kept: open.kept() })
}

/// The hash of the stage cache key of `job` (its input read and hashed,
/// its lattice chosen): what [`run_part`] checks a plan's tasks against.
///
/// # Errors
/// An input that cannot be read; parameters out of range.
pub fn stage_key(job: &FamilyJob) -> Result<String> {
    check_half_width(job.half_width)?;
    let source = Source::open(&job.input, &job.input_options)?;
    let spec = job.sampling.lattice(&source, job.half_width)?;
    let key = StageKey::of(&job.input, &job.input_options, &spec, job.half_width, job.config.ma, job.config.thinning, job.shard_size)?;
    Ok(key.cache_key().hash())
}

/// The resume checkpoints (`DIR/<key>.wip/`, `DIR/<key>.zones/<id>.wip/`)
/// a run opened and has not finished.
#[derive(Default)]
struct OpenCheckpoints(RefCell<Vec<PathBuf>>);

impl OpenCheckpoints {
    /// Notes a checkpoint opened by this run.
    fn opened(&self, k: Checkpoint) -> Checkpoint {
        self.0.borrow_mut().push(k.dir().to_path_buf());
        k
    }

    /// Deletes a checkpoint whose stage (or γ) is saved.
    fn finished(&self, k: Checkpoint) {
        self.0.borrow_mut().retain(|d| d != k.dir());
        k.finish();
    }

    /// Those still on disk, with their size.
    fn kept(&self) -> Vec<KeptCheckpoint> {
        fn size(p: &Path) -> u64 {
            match std::fs::symlink_metadata(p) {
                Ok(m) if m.is_dir() => std::fs::read_dir(p).map_or(0, |d| d.filter_map(|e| e.ok()).map(|e| size(&e.path())).sum()),
                Ok(m) => m.len(),
                Err(_) => 0,
            }
        }
        self.0.borrow().iter().filter(|d| d.exists()).map(|d| KeptCheckpoint { dir: d.clone(), bytes: size(d) }).collect()
    }
}

/// One run of a job.
struct Family<'a> {
    job: &'a FamilyJob,
    observer: &'a dyn Observer,
    open: &'a OpenCheckpoints,
    /// The stage key's hash this run must have ([`run_part`]).
    stage_key: Option<&'a str>,
    /// How the input is named in the files ([`TaskContext::shown_input`]).
    shown_input: Option<&'a str>,
}

/// The lock, or a warning that this run goes on without one (a file system
/// without `flock`): runs sharing the entry are then not kept apart.
fn lock_or_warn(observer: &dyn Observer, what: &str, lock: Result<EntryLock, StoreError>) -> Option<EntryLock> {
    lock.map_err(|e| observer.warn(&format!("could not lock {what} ({e}); runs sharing it are not kept apart"))).ok()
}

impl Family<'_> {
    fn say(&self, line: impl AsRef<str>) {
        self.observer.say(line.as_ref());
    }

    fn warn(&self, line: impl AsRef<str>) {
        self.observer.warn(line.as_ref());
    }

    fn run(&self, part: Part, earlier: &[PhaseReport]) -> Result<Option<FamilyReport>> {
        let t0 = Instant::now();
        let job = self.job;
        let cfg = &job.config;
        check_half_width(job.half_width)?;
        let gammas = &job.gammas;
        if gammas.is_empty() || gammas.windows(2).any(|w| !(w[0] < w[1])) || gammas.iter().any(|g| !(0.0..=1.0).contains(g)) {
            return Err(Error::Invalid(format!("a family's γ values must be ascending, distinct and in [0, 1], got {gammas:?}")));
        }
        if part != Part::All && job.cache.is_none() {
            return Err(Error::Invalid("a part of a run passes its results on through the stage cache, and this job has none".into()));
        }
        if let Part::Member(i) = part {
            if i >= gammas.len() {
                return Err(Error::Invalid(format!("member {i} of a family of {} (they count from 0)", gammas.len())));
            }
        }
        let paths = member_paths(&job.output, gammas.len());
        let outputs = planned_outputs(job);
        match part {
            Part::All => prepare_outputs(self.observer, &outputs, &job.input)?,
            Part::Tiles { .. } | Part::Shared { .. } => {}
            Part::Member(i) => check_outputs(&outputs[i..=i], &job.input)?,
            Part::Finish => check_outputs(&outputs, &job.input)?,
        }
        let source = Source::open(&job.input, &job.input_options)?;
        let source = match self.shown_input {
            Some(shown) => source.shown_as(Path::new(shown)),
            None => source,
        };
        for w in source.warnings() {
            self.warn(w);
        }
        let spec = job.sampling.lattice(&source, job.half_width)?;
        let out_dir = crate::output::folder_of(&job.output).to_path_buf();
        let stage_cache = match &job.cache {
            Some(root) => {
                let key = StageKey::of(&job.input, &job.input_options, &spec, job.half_width, cfg.ma, cfg.thinning, job.shard_size)?.cache_key();
                if let Some(planned) = self.stage_key.filter(|&k| k != key.hash()) {
                    return Err(Error::Invalid(format!(
                        "{} is not the input the plan was made for (its stage key is {} now, {planned} in the plan): plan the run again in a new folder",
                        job.input,
                        key.hash()
                    )));
                }
                let cache = StageCache::new(root, key);
                cache.check_writable().step(|| format!("the cache folder {} is not writable", root.display()))?;
                Some(cache)
            }
            None => None,
        };
        if let (Part::Tiles { phase, index, of, plan }, Some(cache)) = (part, &stage_cache) {
            self.tile_task(&source, spec, cache, (phase, index, of, plan), &out_dir)?;
            return Ok(None);
        }
        let tiles_of = match part {
            Part::Shared { tile_tasks, plan } => (tile_tasks, plan),
            _ => (0, 0),
        };
        // Another run sharing the cache entry finishes its shared stages (and
        // stores them) before this one reads the entry. A plan's later tasks
        // read an entry its shared task finished, all at once.
        let reads_only = matches!(part, Part::Member(_) | Part::Finish);
        let entry_lock = stage_cache.as_ref().filter(|_| !reads_only).and_then(|k| {
            let entry = k.dir().display().to_string();
            lock_or_warn(self.observer, &entry, k.lock(|| self.say(format!("waiting for another run using the cache entry {entry}"))))
        });
        let (prep, cache_report) = self.prepare_cached(&source, spec, stage_cache.as_ref(), reads_only, tiles_of, &out_dir)?;
        drop(entry_lock);
        let shared_phase = PhaseReport::of(Phase::Shared.name(), [(t0.elapsed().as_secs_f64(), prep.stage_peaks.iter().map(|p| p.1).max().unwrap_or(0))]);
        let ma_context = || format!("reading the medial axis from its scratch file in {}", out_dir.display());
        // Ω holds the voxels ≤ 0; a solid with volume has some strictly inside,
        // and so an MA point of positive DF.
        let has_volume = !prep.domain.is_empty() && prep.ma.view().step(ma_context)?.iter().any(|p| p.df > 0.0);
        if !has_volume {
            return Err(empty_solid(&source, &spec));
        }
        if let Part::Shared { .. } = part {
            return Ok(None);
        }
        let zone_records = stage_cache.as_ref().map(|k| k.zone_records());
        self.say(format!(
            "{}: {} voxels in Ω, Betti {}, {} medial-axis points ({} rule)",
            source.label(),
            prep.domain.len(),
            prep.domain_betti,
            prep.ma.len(),
            cfg.ma.name()
        ));
        if prep.domain_mesh.critical_cells > 0 {
            self.warn(format!(
                "the solid is thinner than the lattice shows in {} cells (voxels touching only at an edge or a corner): a mesher (Blender, Houdini) may separate it there",
                prep.domain_mesh.critical_cells
            ));
        }
        let run_meta = metadata::run_metadata(&source, job.half_width);
        // The `ma` grid goes to its own scratch file: its leaves (8³ each,
        // mostly empty around a thin axis) would sit in memory through every
        // zone.
        let ma_spill = Arc::new(Spill::create_in(&out_dir).step(|| format!("creating a scratch file in {}", out_dir.display()))?);
        let ma_grid = stages::ma_tree(&prep, Some(&ma_spill)).step(|| format!("writing the medial axis to the scratch file {}", ma_spill.path().display()))?;
        crate::memory::release_free();
        let shared = Shared { prep: &prep, records: zone_records.as_ref(), run_meta: &run_meta, ma_grid: &ma_grid, out_dir: &out_dir };
        let mut members = Members {
            cache: cache_report,
            zones: Vec::new(),
            zone_secs: 0.0,
            write_secs: 0.0,
            zone_peak: 0,
            write_peak: crate::memory::take_stage_peak(),
            zone_scratch: 0,
            tasks: Vec::new(),
        };
        for (i, (&g, path)) in gammas.iter().zip(&paths).enumerate() {
            if matches!(part, Part::Member(m) if m != i) {
                continue;
            }
            let zone = ZoneKey::new(cfg, job.codec, job.half_float, g).cache_key();
            self.member(&shared, g, path, &zone, &mut members)?;
        }
        if let Part::Member(_) = part {
            return Ok(None);
        }
        let finish_start = Instant::now();
        if let Some(ply) = &job.ma_points {
            let ma = prep.ma.view().step(ma_context)?;
            let extra: Vec<(String, Vec<f64>)> = gammas
                .iter()
                .enumerate()
                .map(|(i, &g)| (format!("dfker_{}", i + 1), crate::zone::kernel_widths(&ma, prep.spec.voxel_size, g, cfg.dfker, cfg.regularize)))
                .collect();
            let mut comments = vec![format!("medzone {} medial axis of {}", env!("CARGO_PKG_VERSION"), source.label())];
            comments.push(format!("voxel_size {}", spec.voxel_size));
            comments.extend(gammas.iter().enumerate().map(|(i, g)| format!("dfker_{} gamma {g}", i + 1)));
            crate::medial::points::write_ply(ply, &ma, prep.spec.voxel_size, &extra, &comments).step(|| format!("writing {}", ply.display()))?;
            self.say(format!("wrote {}: {} medial-axis points", ply.display(), prep.ma.len()));
        }
        // The axis against its closed form (five builtins), sampled at a
        // quarter voxel over the true axis: on a solid of sheets (the box)
        // it takes more memory than the stages, so it comes before the
        // finish phase's and the run's peak and time are read (not the
        // write stage's).
        let write_peak = members.write_peak.max(crate::memory::take_stage_peak());
        let ma_accuracy = match (&source, cfg.ma) {
            (Source::Builtin { name, .. }, MaMethod::Feature { lambda, .. }) => {
                crate::reference::accuracy(name, || prep.ma_positions(), spec.voxel_size, lambda).step(ma_context)?
            }
            _ => None,
        };
        let accuracy_peak = crate::memory::take_stage_peak();
        let mut stage_seconds: std::collections::BTreeMap<String, f64> = prep.timings.iter().cloned().collect();
        let mut stage_peak_rss_bytes: std::collections::BTreeMap<String, u64> = prep.stage_peaks.iter().cloned().collect();
        stage_seconds.insert(Stage::Zones.key().into(), members.zone_secs);
        stage_seconds.insert(Stage::Write.key().into(), members.write_secs);
        stage_peak_rss_bytes.insert(Stage::Zones.key().into(), members.zone_peak);
        stage_peak_rss_bytes.insert(Stage::Write.key().into(), write_peak);
        let mut phases = earlier.to_vec();
        if part == Part::All {
            phases.push(shared_phase);
            phases.push(PhaseReport::of(Phase::Zones.name(), members.tasks.iter().copied()));
            phases.push(PhaseReport::of(Phase::Finish.name(), [(finish_start.elapsed().as_secs_f64(), crate::memory::take_stage_peak().max(accuracy_peak))]));
        } else {
            // This process is the finish task: its peak is the process's.
            let peak = crate::memory::peak_rss().unwrap_or(0);
            phases.push(PhaseReport::of(Phase::Finish.name(), [(t0.elapsed().as_secs_f64(), peak)]));
        }
        let report = FamilyReport {
            medzone_version: env!("CARGO_PKG_VERSION"),
            input: source.label(),
            voxel_size: spec.voxel_size,
            grid_min: spec.min,
            grid_max: spec.max,
            half_width: job.half_width,
            ma_method: cfg.ma.name(),
            ma_parameter: cfg.ma.parameter(),
            ma_lambda_growth: cfg.ma.growth(),
            ma_noise: cfg.ma.noise(),
            thinning: cfg.thinning.name(),
            shard_size: job.shard_size,
            marked_voxels: prep.marked_voxels,
            stage_seconds,
            total_seconds: t0.elapsed().as_secs_f64(),
            peak_rss_bytes: crate::memory::peak_rss(),
            memory_limit_bytes: crate::memory::limit(),
            stage_peak_rss_bytes,
            scratch_bytes: ScratchReport {
                depth: prep.depth_scratch_bytes,
                level_set: match &prep.level_set {
                    TreeData::Spilled(t) => t.spilled_bytes(),
                    TreeData::Memory(_) => 0,
                },
                largest_zone: members.zone_scratch,
                ma: ma_spill.len(),
                ma_points: prep.ma.scratch_bytes(),
                kernel_index: prep.kernel_index.get().map_or(0, |i| i.scratch_bytes()),
            },
            df_active_voxels: prep.sdf_stats.active_voxels,
            domain_voxels: prep.domain.len(),
            domain_betti: prep.domain_betti,
            domain_mesh: prep.domain_mesh,
            ma_points: prep.ma.len(),
            refinement: (!prep.from_cache).then(|| RefinementReport::of(&prep.refinement)),
            ma_accuracy,
            cache: members.cache,
            zones: members.zones,
            phases,
        };
        if let Some(r) = &job.report {
            let text = serde_json::to_string_pretty(&report).map_err(|e| Error::Other(Box::new(e)))?;
            crate::output::write_with(r, |f| f.write_all(text.as_bytes())).step(|| format!("writing {}", r.display()))?;
        }
        Ok(Some(report))
    }

    /// A plan's tile task: share `index` of `of` of a tiled stage's tiles
    /// into the task's store; the medial stage's tasks read the distance
    /// stage's tiles from the stores of that phase's tasks.
    fn tile_task(&self, source: &Source, spec: GridSpec, cache: &StageCache, task: (Phase, usize, usize, u64), scratch: &Path) -> Result<()> {
        let (phase, index, of, plan) = task;
        let job = self.job;
        let (stage, kind) = match phase {
            Phase::Distance => (Stage::Distance, TileKind::Distance),
            Phase::Medial => (Stage::MedialAxis, TileKind::Medial),
            _ => return Err(Error::Invalid(format!("phase {} is not tiled", phase.name()))),
        };
        if index >= of {
            return Err(Error::Invalid(format!("share {index} of {of} (they count from 0)")));
        }
        let reads: Vec<PathBuf> = match phase {
            Phase::Medial => (0..of).map(|j| cache.tile_task_dir(plan, Phase::Distance.name(), j)).collect(),
            _ => Vec::new(),
        };
        let store = cache.tile_task_dir(plan, phase.name(), index);
        let context = || format!("the store {}", store.display());
        let k = cache
            .tile_task(plan, phase.name(), index)
            .step(context)?
            .reading(&reads)
            .step(|| "reading the distance tasks' stores".to_string())?
            .sharing(kind, index, of);
        let options = stages::PrepareOptions { refine: job.refine, checkpoint: Some(&k), scratch: Some(scratch), shard_size: job.shard_size };
        stages::prepare_tiles(source, spec, job.half_width, job.config.ma, &options, stage, self.observer.progress())
            .step(|| format!("using a scratch file in {}", scratch.display()))?;
        if !k.kept_all() {
            return Err(Error::Invalid(format!("could not keep every tile in {}: the disk may be full", store.display())));
        }
        self.say(format!("kept {} {} tiles (share {} of {of}) in {}", k.tiles(kind), kind.label(), index + 1, store.display()));
        Ok(())
    }

    /// The shared stages: from the cache when it holds them, else computed
    /// (and stored when a cache is given), taking the tiles of a plan's
    /// `tiles_of.0` tasks per tiled phase of plan `tiles_of.1` from their
    /// stores; with
    /// `reads_only`, an entry that is not there whole is an error.
    fn prepare_cached(
        &self,
        source: &Source,
        spec: GridSpec,
        cache: Option<&StageCache>,
        reads_only: bool,
        tiles_of: (usize, u64),
        scratch: &Path,
    ) -> Result<(Prepared, Option<CacheReport>)> {
        let job = self.job;
        let cfg = &job.config;
        let progress = self.observer.progress();
        let spill_context = || format!("using a scratch file in {}", scratch.display());
        let prepare = |k: Option<&dyn TileCheckpoint>| {
            let options = stages::PrepareOptions { refine: job.refine, checkpoint: k, scratch: Some(scratch), shard_size: job.shard_size };
            stages::prepare(source, spec, job.half_width, cfg.ma, cfg.thinning, &options, progress)
        };
        let Some(cache) = cache else {
            let mut prep = prepare(None).step(spill_context)?;
            prep.release_depth();
            return Ok((prep, None));
        };
        let entry = cache.dir().display().to_string();
        let t = Instant::now();
        // A hit's level set goes to a scratch file as it is read.
        let spill = Arc::new(Spill::create_in(scratch).step(spill_context)?);
        let lookup = cache.load_into(Some(&spill));
        if reads_only && !matches!(lookup, Lookup::Hit(_)) {
            let why = match lookup {
                Lookup::Corrupt(why) => format!("it is damaged: {why}"),
                _ => "it is not there".into(),
            };
            return Err(Error::Invalid(format!("the shared stages' cache entry {entry} cannot be read ({why}): run the plan's shared task again")));
        }
        let rejected = match lookup {
            Lookup::Hit(cached) => {
                if !reads_only {
                    cache.discard_checkpoint();
                }
                let prep =
                    Prepared::from_cached(*cached, spec, job.half_width, t.elapsed().as_secs_f64(), Some(scratch), job.shard_size).step(spill_context)?;
                let skipped: Vec<String> = Stage::SHARED.iter().map(|s| s.key().to_string()).collect();
                self.say(format!("cache hit: {entry} (skipped {})", skipped.join(", ")));
                let report = CacheReport { entry, hit: true, skipped_stages: skipped, ..CacheReport::default() };
                return Ok((prep, Some(report)));
            }
            Lookup::Miss => None,
            Lookup::Corrupt(why) => {
                self.warn(format!("cache entry {entry} is damaged and will be recomputed: {why}"));
                cache.remove().step(|| format!("removing the damaged cache entry {entry}"))?;
                Some(why)
            }
        };
        let checkpoint = match cache.checkpoint() {
            Ok(k) => Some(self.open.opened(k).with_snapshot_interval(job.snapshot_interval)),
            Err(e) => {
                self.warn(format!("no resume checkpoints for this run: {e}"));
                None
            }
        };
        let (tile_tasks, plan) = tiles_of;
        let tile_stores: Vec<PathBuf> =
            [Phase::Distance, Phase::Medial].iter().flat_map(|p| (0..tile_tasks).map(move |j| cache.tile_task_dir(plan, p.name(), j))).collect();
        let checkpoint = match checkpoint {
            Some(k) if tile_tasks > 0 => {
                Some(k.reading(&tile_stores).step(|| format!("reading the tile tasks' stores in {}", cache.tile_tasks_dir(plan).display()))?)
            }
            other => other,
        };
        let mut prep = prepare(checkpoint.as_ref().map(|k| k as &dyn TileCheckpoint)).step(spill_context)?;
        prep.release_depth();
        let of = if tile_tasks > 0 { "the plan's tile tasks (or an earlier try)" } else { "an earlier run" };
        if prep.resumed_tiles > 0 {
            self.say(format!("resumed {} medial-axis tiles of {of}", prep.resumed_tiles));
        }
        let resumed_distance_tiles = checkpoint.as_ref().map_or(0, |k| k.resumed_distance_tiles());
        if resumed_distance_tiles > 0 {
            self.say(format!("resumed {resumed_distance_tiles} distance tiles of {of}"));
        }
        let resumed_thinning = checkpoint.as_ref().is_some_and(|k| k.resumed_thinning());
        if resumed_thinning {
            self.say("resumed thinning from a snapshot of an earlier run");
        }
        let rejected_tiles = checkpoint.as_ref().map_or(0, |k| k.rejected());
        if rejected_tiles > 0 {
            self.warn(format!("{rejected_tiles} checkpointed tiles were damaged and were computed again"));
        }
        cache
            .save(prep.level_set.as_ref(), prep.sdf_stats, prep.domain_betti, prep.marked_voxels, &prep.ma.view().step(spill_context)?, &prep.timings)
            .step(|| format!("writing the cache entry {entry}"))?;
        if let Some(k) = checkpoint {
            self.open.finished(k);
        }
        let report = CacheReport {
            entry,
            rejected,
            resumed_distance_tiles,
            resumed_medial_tiles: prep.resumed_tiles,
            rejected_medial_tiles: rejected_tiles,
            resumed_thinning,
            ..CacheReport::default()
        };
        Ok((prep, Some(report)))
    }

    /// One family member: kept when an earlier run finished it, else
    /// computed, written and recorded.
    fn member(&self, shared: &Shared<'_>, g: f64, path: &Path, zone: &crate::cache::CacheKey, members: &mut Members) -> Result<()> {
        let Shared { prep, records, run_meta, ma_grid, out_dir } = *shared;
        let cfg = &self.job.config;
        // Held until this γ is written and recorded: a run computing the
        // same γ of the same entry waits, then finds it recorded when it
        // writes the same file.
        let _gamma_lock = records.and_then(|r| {
            let what = format!("γ {g:.3} of the cache entry");
            lock_or_warn(self.observer, &what, r.lock(zone, || self.say(format!("γ {g:.3}: waiting for another run computing it"))))
        });
        let recorded = match records.map(|r| r.lookup::<ZoneSummary>(zone, path)) {
            Some(ZoneLookup::Done(summary)) => Some(summary),
            Some(ZoneLookup::Damaged(why)) => {
                self.warn(format!("γ {g}: the cache's record of {} is damaged and the γ will be recomputed: {why}", path.display()));
                None
            }
            _ => None,
        };
        if let Some(summary) = recorded {
            if let Some(r) = records {
                r.discard_checkpoint(zone);
            }
            members.tasks.push((0.0, 0));
            self.say(format!("γ {g:.3}: {} (finished by an earlier run, kept)", path.display()));
            if let Some(r) = members.cache.as_mut() {
                r.resumed_zones += 1;
            }
            members.zones.push(ZoneReport { output: path.display().to_string(), summary });
            return Ok(());
        }
        let tz = Instant::now();
        Stage::Zones.enter();
        // A scratch file per zone, gone with it once its file is written.
        let zone_spill = Arc::new(Spill::create_in(out_dir).step(|| format!("creating a scratch file in {}", out_dir.display()))?);
        // With a cache the kernel search keeps its finished tiles, so a
        // killed run started again takes them instead of searching again.
        let checkpoint = records.and_then(|r| match r.checkpoint(zone) {
            Ok(k) => Some(self.open.opened(k)),
            Err(e) => {
                self.warn(format!("γ {g}: no resume checkpoints for its kernel search: {e}"));
                None
            }
        });
        let progress = self.observer.progress();
        let storage = Storage::spilled(&zone_spill, checkpoint.as_ref().map(|k| k as &dyn TileCheckpoint));
        let z =
            stages::zone(prep, g, cfg, &storage, progress).step(|| format!("writing the zone's leaves to the scratch file {}", zone_spill.path().display()))?;
        if let Some(k) = &checkpoint {
            k.flush();
            let (resumed, rejected) = (k.resumed_zone_tiles(), k.rejected());
            if resumed > 0 {
                self.say(format!("γ {g:.3}: resumed {resumed} kernel-search tiles of an earlier run"));
            }
            if rejected > 0 {
                self.warn(format!("γ {g}: {rejected} checkpointed kernel-search tiles were damaged and were computed again"));
            }
            if let Some(r) = members.cache.as_mut() {
                r.resumed_zone_tiles += resumed;
            }
        }
        members.zone_scratch = members.zone_scratch.max(zone_spill.len());
        members.zone_secs += tz.elapsed().as_secs_f64();
        let zone_peak = crate::memory::take_stage_peak();
        members.zone_peak = members.zone_peak.max(zone_peak);
        let summary = z.summary.clone();
        let tw = Instant::now();
        let meta = metadata::zone_metadata(run_meta, cfg, &summary);
        Stage::Write.enter();
        let opts = WriteOptions { codec: self.job.codec, half_float: self.job.half_float, ..WriteOptions::default() };
        write_zone_file(path, prep.spec.voxel_size, z, prep.level_set.as_ref(), ma_grid.as_ref(), &meta, &opts)?;
        crate::memory::release_free();
        if let Some(r) = records {
            r.store(zone, path, &summary).step(|| format!("recording {} in the cache", path.display()))?;
        }
        if let Some(k) = checkpoint {
            self.open.finished(k);
        }
        members.write_secs += tw.elapsed().as_secs_f64();
        let write_peak = crate::memory::take_stage_peak();
        members.write_peak = members.write_peak.max(write_peak);
        members.tasks.push((tz.elapsed().as_secs_f64(), zone_peak.max(write_peak)));
        let flag = if summary.betti_matches_domain { "" } else { "  <-- Betti differs from the domain" };
        let r = &summary.repairs;
        self.say(format!(
            "γ {:.3}: {} ({} voxels, {:.1}% of Ω, Betti {}, mesh {} shells χ {}; added {} cavity, {} tunnel, {} joint voxels){flag}",
            g,
            path.display(),
            summary.inside_voxels,
            summary.volume_ratio * 100.0,
            summary.betti,
            summary.mesh.shells,
            summary.mesh.euler,
            r.cavity_voxels,
            r.tunnel_voxels,
            r.joint_voxels,
        ));
        if r.joints_left > 0 {
            self.warn(format!(
                "γ {g}: {} cells where zone voxels touch only at an edge or a corner could not be joined with voxels of Ω; a mesher may separate them there",
                r.joints_left
            ));
        }
        if summary.ma_outside_mz > 0 || summary.mz_outside_domain > 0 {
            self.warn(format!(
                "γ {g}: containment violated: {} MA voxels outside the zone, {} zone voxels outside Ω",
                summary.ma_outside_mz, summary.mz_outside_domain
            ));
        }
        members.zones.push(ZoneReport { output: path.display().to_string(), summary });
        Ok(())
    }
}

/// What every member of a family reads: the shared stages, the cache's
/// records of members, the metadata every file carries, the `ma` grid and
/// the scratch folder.
#[derive(Clone, Copy)]
struct Shared<'a> {
    prep: &'a Prepared,
    records: Option<&'a ZoneRecords>,
    run_meta: &'a [Meta],
    ma_grid: &'a TreeData,
    out_dir: &'a Path,
}

/// What the members of a family add up to: the cache's part of the
/// report (members kept, tiles resumed), their figures, times, peaks and
/// the largest scratch file.
struct Members {
    cache: Option<CacheReport>,
    zones: Vec<ZoneReport>,
    zone_secs: f64,
    write_secs: f64,
    zone_peak: u64,
    write_peak: u64,
    zone_scratch: u64,
    /// Each member's wall time and largest stage peak (zeros for one kept).
    tasks: Vec<(f64, u64)>,
}

/// Writes one family member: `mz` (and `mz_kernel`) of this γ beside the
/// shared `df` grid (the level set, its leaves streamed back from the
/// spill) and `ma` grid, which are built once per run and only get this
/// γ's metadata.
fn write_zone_file(path: &Path, h: f64, z: ZoneResult, df: &dyn LeafSource, ma: &dyn LeafSource, meta: &[Meta], opts: &WriteOptions) -> Result<()> {
    // The zone's voxel set is not written: it goes before the file is.
    let ZoneResult { level_set, kernel, set, .. } = z;
    drop(set);
    crate::memory::release_free();
    let transform = Transform::uniform(h);
    let view = |name, class, values| GridView { name, class, transform: &transform, values, metadata: meta };
    let mut views = vec![view("mz", GridClass::LevelSet, level_set.as_ref()), view("df", GridClass::LevelSet, df), view("ma", GridClass::Unknown, ma)];
    if let Some(k) = &kernel {
        views.push(view("mz_kernel", GridClass::FogVolume, k.as_ref()));
    }
    vdb::write_views(path, &views, opts).step(|| format!("writing {}", path.display()))
}
