//! What a family run reports ([`FamilyReport`]): stage times and peaks,
//! counts, Betti numbers, checks, the cache's part and every zone's
//! figures; written as JSON by `--report`.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::pipeline::ZoneSummary;
use crate::reference::MaAccuracy;
use crate::topology::{Betti, MeshTopology};

/// One family member in the report.
#[derive(Clone, Debug, Serialize)]
pub struct ZoneReport {
    /// Its file.
    pub output: String,
    /// Its figures.
    #[serde(flatten)]
    pub summary: ZoneSummary,
}

/// The whole run.
#[derive(Clone, Debug, Serialize)]
pub struct FamilyReport {
    /// The crate version.
    pub medzone_version: &'static str,
    /// The input's label.
    pub input: String,
    /// The lattice's voxel size.
    pub voxel_size: f64,
    /// The lattice's lowest voxel.
    pub grid_min: [i32; 3],
    /// The lattice's highest voxel.
    pub grid_max: [i32; 3],
    /// Narrow-band half-width, voxels.
    pub half_width: f64,
    /// Medial-axis rule.
    pub ma_method: &'static str,
    /// Its parameter (λ or the Laplacian's threshold).
    pub ma_parameter: f64,
    /// Growth of the pruning length with depth.
    pub ma_lambda_growth: f64,
    /// Declared boundary noise ε of the feature rule, voxels.
    pub ma_noise: f64,
    /// Thinning mode.
    pub thinning: &'static str,
    /// Edge of thinning's shards, voxels (null: one global order).
    pub shard_size: Option<u32>,
    /// Voxels the MA rule marked, before thinning.
    pub marked_voxels: usize,
    /// Wall time of each stage that ran, seconds, by [`crate::pipeline::Stage::key`].
    pub stage_seconds: BTreeMap<String, f64>,
    /// Wall time of the run, seconds, up to the report (with
    /// [`Self::ma_accuracy`]'s check).
    pub total_seconds: f64,
    /// Peak resident set size of the process, bytes, up to the report
    /// (with [`Self::ma_accuracy`]'s check, which on a builtin of sheets,
    /// such as the box, takes more than the stages).
    pub peak_rss_bytes: Option<u64>,
    /// `--memory-limit` in bytes (`None` for no limit).
    pub memory_limit_bytes: Option<u64>,
    /// Peak resident set size sampled during each stage (every 20 ms).
    pub stage_peak_rss_bytes: BTreeMap<String, u64>,
    /// Bytes written to scratch files.
    pub scratch_bytes: ScratchReport,
    /// Active voxels of the `df` grid.
    pub df_active_voxels: u64,
    /// Voxels of Ω.
    pub domain_voxels: u64,
    /// Betti numbers of Ω.
    pub domain_betti: Betti,
    /// OpenVDB's mesh of the `df` grid: where it has critical cells the
    /// solid is thinner than the lattice shows, and a mesher may separate
    /// it there.
    pub domain_mesh: MeshTopology,
    /// Points of the medial axis.
    pub ma_points: usize,
    /// How many closest-feature searches the medial stage's refinement made
    /// against a dense run (`None` when the stages came from the cache).
    pub refinement: Option<RefinementReport>,
    /// Against the closed-form medial axis, for builtins that have one.
    pub ma_accuracy: Option<MaAccuracy>,
    /// The stage cache, when one was given.
    pub cache: Option<CacheReport>,
    /// Every family member, in γ order.
    pub zones: Vec<ZoneReport>,
    /// The run's phases ([`crate::pipeline::family::Phase`]) in order: the
    /// tasks of a plan, or the same parts of a run in one process.
    pub phases: Vec<PhaseReport>,
}

/// One phase of a run: its tasks, their time and the largest peak.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PhaseReport {
    /// The phase's name (`shared`, `zones`, `finish`).
    pub phase: String,
    /// Tasks in the phase.
    pub tasks: usize,
    /// The tasks' wall times added up, seconds.
    pub seconds: f64,
    /// The longest task's wall time, seconds.
    pub longest_task_seconds: f64,
    /// The largest resident set of a task, bytes: a task's process peak
    /// in a plan, the largest stage peak of the part in one process.
    pub largest_task_peak_rss_bytes: u64,
}

impl PhaseReport {
    /// A phase of tasks that took `(seconds, peak bytes)` each.
    pub fn of(phase: &str, tasks: impl IntoIterator<Item = (f64, u64)>) -> Self {
        let mut r = PhaseReport { phase: phase.into(), tasks: 0, seconds: 0.0, longest_task_seconds: 0.0, largest_task_peak_rss_bytes: 0 };
        for (s, peak) in tasks {
            r.tasks += 1;
            r.seconds += s;
            r.longest_task_seconds = r.longest_task_seconds.max(s);
            r.largest_task_peak_rss_bytes = r.largest_task_peak_rss_bytes.max(peak);
        }
        r
    }
}

/// The medial stage's refinement against a dense computation.
#[derive(Clone, Debug, Serialize)]
pub struct RefinementReport {
    /// Closest-feature searches a dense run makes: every Ω voxel of each
    /// computed medial tile and its one-voxel halo.
    pub dense_searches: u64,
    /// Searches this run made: one per coarse cell tested, one per voxel
    /// of the cells refined to single voxels.
    pub searches: u64,
    /// `searches / dense_searches`.
    pub fraction: f64,
    /// Coarse cells tested (8³, and the 4³ cells of those refined).
    pub cells: u64,
    /// Cells evaluated through their few closest features, not searched.
    pub coherent_cells: u64,
}

impl RefinementReport {
    /// The report of what the medial stage's refinement searched.
    pub fn of(r: &crate::medial::closest::Refinement) -> Self {
        RefinementReport {
            dense_searches: r.voxels,
            searches: r.searches,
            fraction: if r.voxels > 0 { r.searches as f64 / r.voxels as f64 } else { 0.0 },
            cells: r.cells,
            coherent_cells: r.coherent_cells,
        }
    }
}

/// Bytes a run wrote to its scratch files.
#[derive(Clone, Debug, Serialize)]
pub struct ScratchReport {
    /// DF of Ω for thinning (gone after it).
    pub depth: u64,
    /// The solid's level set (kept to the end, written into every file).
    pub level_set: u64,
    /// The largest zone's level set (each goes when its file is written).
    pub largest_zone: u64,
    /// The `ma` grid (kept to the end, written into every file).
    pub ma: u64,
    /// The MA's points (kept to the end, for the `ma` grid, the kernel
    /// index, `--ma-points` and the report).
    pub ma_points: u64,
    /// The MA's kernel index (kept to the end; each γ's kernels, 8 bytes a
    /// node and 8 a point more, 16 with `--kernel-grid`, go with the zone).
    pub kernel_index: u64,
}

/// What the stage cache did in a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CacheReport {
    /// The entry's directory.
    pub entry: String,
    /// Whether the shared stages were read from it.
    pub hit: bool,
    /// The stages skipped because of the hit.
    pub skipped_stages: Vec<String>,
    /// Why an entry found was not used (failed check), if so.
    pub rejected: Option<String>,
    /// Distance-stage tiles (128³) resumed from a killed run's checkpoint.
    pub resumed_distance_tiles: u64,
    /// Medial-stage tiles resumed from a killed run's checkpoint.
    pub resumed_medial_tiles: u64,
    /// Checkpointed tiles (and thinning snapshot records) that failed their
    /// check and were computed again.
    pub rejected_medial_tiles: u64,
    /// Whether thinning resumed from a killed run's snapshot.
    pub resumed_thinning: bool,
    /// γ values whose output an earlier run had finished (kept, not recomputed).
    pub resumed_zones: u64,
    /// Tiles of the zones' kernel search taken from the checkpoints of an
    /// earlier, killed run.
    pub resumed_zone_tiles: u64,
}
