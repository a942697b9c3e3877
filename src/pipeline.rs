//! The whole run, stage after stage: level set of the solid → domain Ω →
//! interior field → medial axis (computed once) → for every γ the kernel
//! widths, the exact kernel PMC, the topological repair and the checks of
//! DESIGN §5 (containment and Betti numbers).
//!
//! [`run_family`] runs a whole family the way the command line does: the
//! stage cache and its locks, the scratch files, the output files, the
//! grid metadata and the report ([`family`], [`key`], [`metadata`],
//! [`report`]); the functions here are its stages, for a caller that
//! wants them one by one.

pub mod family;
pub mod key;
pub mod metadata;
pub mod plan;
pub mod report;
pub mod sampling;
pub mod sdf;
mod stage;

pub use family::{run_family, FamilyError, FamilyJob};
pub use report::FamilyReport;
pub use sampling::Sampling;
pub use sdf::{run_sdf, SdfJob, SdfOutcome};
pub use stage::Stage;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use serde::Serialize;

use crate::distance::LevelSet;
use crate::distance::SdfStats;
use crate::input::Source;
use crate::lattice::GridSpec;
use crate::medial::depth::DepthField;
use crate::medial::points::MaPoints;
use crate::medial::rule::MaMethod;
use crate::medial::{self, Thinning};
use crate::progress::Progress;
use crate::repair::Repairs;
use crate::store::{Spill, StoreError, TreeData};
use crate::tiles::{InMemory, LowerSink, Storage, TileCheckpoint, ToSpill};
use crate::topology::{self, Betti, MeshTopology};
use crate::tree::{leaf_offset, Leaf, Tree, LEAF_VOXELS};
use crate::voxelset::VoxelSet;
use crate::zone::{self, DfkerMode, KernelIndex, KernelRule, Kernels, SigmaRule};

/// Parameters of the medial-axis and zone stages.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ZoneConfig {
    /// Medial-axis rule.
    pub ma: MaMethod,
    /// Thinning of the marked voxels.
    pub thinning: Thinning,
    /// Kernel width rule.
    pub dfker: DfkerMode,
    /// Membership threshold τ of the Gaussian kernels, in (0, 1).
    pub tau: f64,
    /// How σ follows from DFker.
    pub sigma_rule: SigmaRule,
    /// Replace DFker by its largest 1-Lipschitz minorant.
    pub regularize: bool,
    /// Also compute the `mz_kernel` fog volume.
    pub kernel_grid: bool,
}

impl ZoneConfig {
    /// The command line's defaults with the MA rule `ma`: full thinning,
    /// the mixed rule with k = 2, τ = 0.01, exact σ, DFker as it is, no
    /// `mz_kernel`.
    pub fn standard(ma: MaMethod) -> Self {
        ZoneConfig {
            ma,
            thinning: Thinning::Full,
            dfker: DfkerMode::Mixed { k: 2.0 },
            tau: 0.01,
            sigma_rule: SigmaRule::Exact,
            regularize: false,
            kernel_grid: false,
        }
    }

    /// The kernel rule for `gamma` on a lattice of spacing `voxel_size`.
    pub fn rule(&self, gamma: f64, voxel_size: f64) -> KernelRule {
        KernelRule {
            gamma,
            mode: self.dfker,
            sigma_rule: self.sigma_rule,
            tau: self.tau,
            margin: RADIUS_MARGIN_VOXELS * voxel_size,
            regularize: self.regularize,
            with_sigma: self.kernel_grid,
        }
    }
}

/// Everything computed once per (input, lattice, MA rule) and shared by
/// every γ.
pub struct Prepared {
    /// The lattice.
    pub spec: GridSpec,
    /// Narrow-band half-width in voxels.
    pub half_width: f64,
    /// Level set of the solid (`df` grid); its leaves go to the spill file
    /// after the medial stage when one is given ([`prepare`]).
    pub level_set: TreeData,
    /// Distance-stage figures.
    pub sdf_stats: SdfStats,
    /// Voxels of Ω.
    pub domain: VoxelSet,
    /// Betti numbers of Ω.
    pub domain_betti: Betti,
    /// OpenVDB's mesh of the `df` grid ([`topology::mesh_topology`] of Ω).
    pub domain_mesh: MeshTopology,
    /// DF on Ω, with the sheet test's voxels (`None` when the stages came
    /// from the cache or after [`Prepared::release_depth`]: the zones do not
    /// need it).
    pub depth: Option<DepthField>,
    /// Voxels the MA rule marked, before thinning.
    pub marked_voxels: usize,
    /// The medial axis, in a scratch file in [`Self::scratch`] when the run
    /// has a folder for them (each pass over it maps it on its own).
    pub ma: MaPoints,
    /// The medial axis as a voxel set.
    pub ma_set: VoxelSet,
    /// The medial axis with the voxels of Ω that make it well-composed
    /// ([`crate::repair::joined_axis`]): in every zone.
    pub ma_joined: VoxelSet,
    /// The MA's kernel index, in a scratch file when the run has a folder
    /// for them ([`Self::scratch`]); built by the first zone
    /// ([`Self::kernel_index`]), after the stage cache is saved.
    pub kernel_index: OnceLock<KernelIndex>,
    /// The folder of the run's scratch files, if any (the kernel index and
    /// each γ's kernels go there).
    pub scratch: Option<PathBuf>,
    /// Wall times of the stages, seconds.
    pub timings: Vec<(String, f64)>,
    /// Peak resident set size sampled during each stage, bytes
    /// ([`crate::memory::take_stage_peak`]).
    pub stage_peaks: Vec<(String, u64)>,
    /// Whether the shared stages were read from the stage cache.
    pub from_cache: bool,
    /// Medial-stage tiles taken from a checkpoint of an earlier, killed run.
    pub resumed_tiles: u64,
    /// What the medial stage's refinement searched, against a dense run
    /// (zero when the stages came from the cache).
    pub refinement: medial::closest::Refinement,
    /// Bytes of DF (and of the marked points parked while thinning ran)
    /// written to a scratch file (0 in memory).
    pub depth_scratch_bytes: u64,
    /// Edge of thinning's shards, if any ([`PrepareOptions::shard_size`]),
    /// which the zones' tunnel repair uses too.
    pub shard_size: Option<u32>,
}

impl Prepared {
    /// World positions of the MA voxels, in the order of [`Self::ma`].
    /// Fails only when mapping its scratch file does.
    pub fn ma_positions(&self) -> Result<Vec<glam::DVec3>, StoreError> {
        Ok(self.ma.view()?.iter().map(|m| m.pos(self.spec.voxel_size)).collect())
    }

    /// Drops the per-voxel DF once the MA is final (the zones do not read
    /// it): its scratch file, or about 1.3 bytes per Ω voxel in memory.
    pub fn release_depth(&mut self) {
        self.depth = None;
        crate::memory::release_free();
    }

    /// The shared stages' results read from the cache (`load_seconds`: the
    /// time reading them took). Ω and the MA voxel set are rebuilt from the
    /// level set and the MA points.
    /// The MA points and the kernel index go to `scratch` when given;
    /// fails only when writing there does.
    pub fn from_cached(
        c: crate::cache::Cached,
        spec: GridSpec,
        half_width: f64,
        load_seconds: f64,
        scratch: Option<&Path>,
        shard_size: Option<u32>,
    ) -> Result<Self, StoreError> {
        let domain = c.domain;
        let domain_mesh = topology::mesh_topology(&domain, c.domain_betti);
        let ma_set = medial::points::voxel_set(&c.ma);
        // The points leave memory before the joints are made, as in [`prepare`].
        let ma = MaPoints::new(c.ma, scratch)?;
        crate::memory::release_free();
        let ma_joined = crate::repair::joined_axis(&ma_set, &domain);
        Ok(Prepared {
            spec,
            half_width,
            level_set: c.level_set,
            sdf_stats: c.sdf_stats,
            domain,
            domain_betti: c.domain_betti,
            domain_mesh,
            depth: None,
            marked_voxels: c.marked_voxels,
            ma,
            ma_set,
            ma_joined,
            kernel_index: OnceLock::new(),
            scratch: scratch.map(Path::to_path_buf),
            timings: vec![(Stage::CacheLoad.key().to_string(), load_seconds)],
            stage_peaks: vec![(Stage::CacheLoad.key().to_string(), crate::memory::take_stage_peak())],
            from_cache: true,
            resumed_tiles: 0,
            refinement: medial::closest::Refinement::default(),
            depth_scratch_bytes: 0,
            shard_size,
        })
    }

    /// The MA's kernel index, built on first use (in [`Self::scratch`] when
    /// given). Fails only when writing its file does.
    pub fn kernel_index(&self) -> Result<&KernelIndex, StoreError> {
        if let Some(index) = self.kernel_index.get() {
            return Ok(index);
        }
        let built = KernelIndex::build_from(&self.ma, self.spec.voxel_size, self.scratch.as_deref())?;
        Ok(self.kernel_index.get_or_init(|| built))
    }
}

/// Where [`prepare`] keeps what it computes, and how it searches.
#[derive(Clone, Copy)]
pub struct PrepareOptions<'a> {
    /// Search closest points only where a coarse cell's closest feature is
    /// not known (the result is the same either way; without it, every
    /// voxel is searched: [`medial::closest::Dense`]).
    pub refine: bool,
    /// Where the distance and medial stages keep their finished tiles and
    /// thinning its snapshots, and take those of an earlier, killed run.
    pub checkpoint: Option<&'a dyn TileCheckpoint>,
    /// The folder of the run's scratch files: DF, the level set's leaves
    /// and the MA points go there (else they stay in memory).
    pub scratch: Option<&'a Path>,
    /// Edge of thinning's shards, voxels, if any
    /// ([`crate::thinning::ThinOptions::shard`]): thinning and the zones'
    /// tunnel repair then order their deletions globally only within a
    /// shard. Unlike the other options this one
    /// changes the results (for a domain wider than a shard), so it is in
    /// the stage key.
    pub shard_size: Option<u32>,
}

impl PrepareOptions<'_> {
    /// Refined, in memory, nothing kept to resume, one global order of
    /// thinning.
    pub const IN_MEMORY: PrepareOptions<'static> = PrepareOptions { refine: true, checkpoint: None, scratch: None, shard_size: None };
}

/// Runs the stages shared by all γ. With a checkpoint (`options`), the
/// distance and medial stages keep their finished tiles there and resume
/// from those it holds, and thinning its snapshots. With a scratch folder,
/// DF goes to a scratch file there tile by tile as the medial stage
/// finishes it (thinning reads it back through a cache; the file goes with
/// [`Prepared::release_depth`]) and the level set's leaves to another tile
/// by tile as the distance stage finishes them (or, for a rule that reads
/// the level set, once the medial stage is done): so neither is ever whole
/// in memory for thinning and the zones. Fails only when creating,
/// writing or reading a scratch file fails.
pub fn prepare(
    source: &Source,
    spec: GridSpec,
    half_width: f64,
    ma: MaMethod,
    thinning: Thinning,
    options: &PrepareOptions<'_>,
    progress: &dyn Progress,
) -> Result<Prepared, StoreError> {
    let PrepareOptions { refine, checkpoint, scratch, shard_size } = *options;
    let df_spill = scratch.map(Spill::create_in).transpose()?.map(Arc::new);
    let ls_spill = scratch.map(Spill::create_in).transpose()?.map(Arc::new);
    let mut timings = Vec::new();
    let mut stage_peaks = Vec::new();
    let mut t = Instant::now();
    crate::memory::take_stage_peak();
    // Ends `stage` (its time and peak) and names the next one.
    let mut lap = |stage: Stage, next: Stage, t: &mut Instant| {
        timings.push((stage.key().to_string(), t.elapsed().as_secs_f64()));
        stage_peaks.push((stage.key().to_string(), crate::memory::take_stage_peak()));
        next.enter();
        *t = Instant::now();
    };
    Stage::Distance.enter();
    // With a scratch file the level set's leaves go to disk as soon as the
    // last stage that reads them is done: as each tile is computed (Ω is
    // taken from it first), or after the medial stage for a rule that reads
    // the level set.
    let storage = Storage { spill: ls_spill.as_ref().filter(|_| !ma.reads_level_set()), checkpoint };
    let LevelSet { tree: mut level_set, stats: sdf_stats, inside: domain } = source.level_set(&spec, half_width, &storage, progress)?;
    if let Some(k) = checkpoint {
        k.flush();
    }
    lap(Stage::Distance, Stage::DomainTopology, &mut t);
    let spill_level_set = |level_set: &mut TreeData| -> Result<(), StoreError> {
        if let Some(spill) = &ls_spill {
            level_set.spill(spill)?;
            crate::memory::release_free();
        }
        Ok(())
    };
    let domain_betti = topology::betti(&domain);
    let domain_mesh = topology::mesh_topology(&domain, domain_betti);
    lap(Stage::DomainTopology, Stage::MedialAxis, &mut t);
    let dense = medial::closest::Dense(source);
    let closest: &dyn medial::closest::ClosestPoint = if refine { source } else { &dense };
    let storage = Storage { spill: df_spill.as_ref(), checkpoint };
    let marks = medial::extract_tiled(closest, &domain, &spec, level_set.in_memory(), ma, &storage, progress)?;
    if let Some(k) = checkpoint {
        k.flush();
    }
    let resumed_tiles = marks.resumed_tiles;
    let refinement = marks.refinement;
    let marked_voxels = marks.marked.len();
    spill_level_set(&mut level_set)?;
    lap(Stage::MedialAxis, Stage::Thinning, &mut t);
    let ma_points = medial::thin(&marks.depth, &domain, marks.marked, thinning, ma, &spec, source, checkpoint.and_then(|k| k.snapshots()), shard_size);
    if let Some(e) = marks.depth.take_error() {
        return Err(e);
    }
    let ma_points = ma_points?;
    let depth_scratch_bytes = df_spill.as_ref().map_or(0, |s| s.len());
    let ma_set = medial::points::voxel_set(&ma_points);
    // The points go to a scratch file (when there is a folder for them)
    // for the zones, which read them only in a few passes: before the
    // joints are made, whose cells are the thinning stage's peak.
    let ma = MaPoints::new(ma_points, scratch)?;
    crate::memory::release_free();
    let ma_joined = crate::repair::joined_axis(&ma_set, &domain);
    lap(Stage::Thinning, Stage::Zones, &mut t);
    Ok(Prepared {
        spec,
        half_width,
        level_set,
        sdf_stats,
        domain,
        domain_betti,
        domain_mesh,
        depth: Some(marks.depth),
        marked_voxels,
        ma,
        ma_set,
        ma_joined,
        kernel_index: OnceLock::new(),
        scratch: scratch.map(Path::to_path_buf),
        timings,
        stage_peaks,
        from_cache: false,
        resumed_tiles,
        refinement,
        depth_scratch_bytes,
        shard_size,
    })
}

/// The tiles of the distance stage, or those of the medial stage (the
/// distance stage's then all from `options.checkpoint`), that
/// `options.checkpoint` computes ([`TileCheckpoint::computes`]), kept there:
/// a plan's tile task. Nothing is assembled beyond what the stage needs.
///
/// # Errors
/// A scratch file that fails.
///
/// # Panics
/// For a stage other than [`Stage::Distance`] and [`Stage::MedialAxis`].
pub fn prepare_tiles(
    source: &Source,
    spec: GridSpec,
    half_width: f64,
    ma: MaMethod,
    options: &PrepareOptions<'_>,
    stage: Stage,
    progress: &dyn Progress,
) -> Result<(), StoreError> {
    assert!(matches!(stage, Stage::Distance | Stage::MedialAxis), "{stage:?} is not a tiled shared stage");
    let PrepareOptions { refine, checkpoint, scratch, .. } = *options;
    let ls_spill = scratch.map(Spill::create_in).transpose()?.map(Arc::new);
    stage.enter();
    let storage = Storage { spill: ls_spill.as_ref().filter(|_| !ma.reads_level_set() && stage == Stage::MedialAxis), checkpoint };
    let level_set = source.level_set(&spec, half_width, &storage, progress)?;
    if stage == Stage::MedialAxis {
        let df_spill = scratch.map(Spill::create_in).transpose()?.map(Arc::new);
        let dense = medial::closest::Dense(source);
        let closest: &dyn medial::closest::ClosestPoint = if refine { source } else { &dense };
        let storage = Storage { spill: df_spill.as_ref(), checkpoint };
        medial::extract_tiled(closest, &level_set.inside, &spec, level_set.tree.in_memory(), ma, &storage, progress)?;
    }
    if let Some(k) = checkpoint {
        k.flush();
    }
    Ok(())
}

/// One medial zone and its checks.
pub struct ZoneResult {
    /// The γ.
    pub gamma: f64,
    /// Level set of the zone (`mz` grid), in memory or spilled.
    pub level_set: TreeData,
    /// Fog volume max_m G_m (`mz_kernel` grid), when asked for; spilled
    /// with the level set when that is.
    pub kernel: Option<TreeData>,
    /// The zone's voxels (after repair).
    pub set: VoxelSet,
    /// Summary figures.
    pub summary: ZoneSummary,
}

/// Figures of one zone, as they go into the run report.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct ZoneSummary {
    /// The γ.
    pub gamma: f64,
    /// Largest ball radius (world units).
    pub max_radius: f64,
    /// Voxels inside the zone.
    pub inside_voxels: u64,
    /// Betti numbers of the zone.
    pub betti: Betti,
    /// Whether they equal the domain's.
    pub betti_matches_domain: bool,
    /// MA voxels outside the zone.
    pub ma_outside_mz: u64,
    /// Zone voxels outside Ω.
    pub mz_outside_domain: u64,
    /// What the repairs added: cavities, tunnels, joints ([`crate::repair`]).
    pub repairs: Repairs,
    /// OpenVDB's mesh of the `mz` grid as written: shells, Euler
    /// characteristic and the critical cells left ([`topology::mesh_topology`]).
    pub mesh: MeshTopology,
    /// Inside voxels of the zone over those of Ω.
    pub volume_ratio: f64,
    /// Wall time of the kernel search (PMC), seconds.
    pub pmc_seconds: f64,
    /// Wall time of the repairs and the checks (topology, the mesh's
    /// figures, containment), seconds.
    pub check_seconds: f64,
    /// Wall time of this γ, seconds.
    pub seconds: f64,
}

/// Balls are shrunk by this many voxels: DF is stored as f32 (relative
/// error 6·10⁻⁸), and without the margin its round-off could put a voxel
/// lying exactly on ∂Ω into a ball of radius DF at γ = 1.
pub const RADIUS_MARGIN_VOXELS: f64 = 1e-5;

/// Ball radii R_m and Gaussian widths σ_m of the MA kernels for one γ, in
/// the order of [`Prepared::ma`], from [`zone::kernel_widths`] (the
/// reference the kernel index is tested against); the widths only when the
/// `mz_kernel` grid is asked for (`cfg.kernel_grid`), else an empty list.
/// Fails only when mapping the points' scratch file does.
pub fn kernel_radii(prep: &Prepared, gamma: f64, cfg: &ZoneConfig) -> Result<(Vec<f64>, Vec<f64>), StoreError> {
    let rule = cfg.rule(gamma, prep.spec.voxel_size);
    let mut widths = zone::kernel_widths(&prep.ma.view()?, prep.spec.voxel_size, gamma, cfg.dfker, cfg.regularize);
    let sigma = if cfg.kernel_grid { widths.iter().map(|w| rule.sigma(*w)).collect() } else { Vec::new() };
    // The radii replace the widths in place: one array of 8 bytes a point.
    for w in &mut widths {
        *w = rule.radius(*w);
    }
    Ok((widths, sigma))
}

/// The MA's kernels for one γ over [`Prepared::kernel_index`], in a scratch
/// file when the run has a folder for them. Fails only when writing it (or
/// the index) does.
pub fn kernels<'a>(prep: &'a Prepared, gamma: f64, cfg: &ZoneConfig) -> Result<Kernels<'a>, StoreError> {
    prep.kernel_index()?.kernels(cfg.rule(gamma, prep.spec.voxel_size), prep.scratch.as_deref())
}

/// The medial zone for `gamma`, repaired and checked, stored as
/// `storage` says: the level set's leaves (and the `mz_kernel` fog's)
/// written to its spill file tile by tile as the kernel search finishes
/// them, and the search's tiles kept in its checkpoint (or taken from
/// those an earlier, killed run kept) ([`zone::zone_level_set`]). Fails
/// only when mapping the kernels or the spill does.
pub fn zone(prep: &Prepared, gamma: f64, cfg: &ZoneConfig, storage: &Storage<'_>, progress: &dyn Progress) -> Result<ZoneResult, StoreError> {
    let t0 = Instant::now();
    let balls = kernels(prep, gamma, cfg)?;
    let max_radius = balls.max_radius();
    let LevelSet { tree: mut level_set, inside: mut set, .. } = zone::zone_level_set(&balls, &prep.spec, prep.half_width, storage, progress)?;
    // The γ's kernels go before the topology passes, which need none of
    // them (24 bytes a point, 8 a node in memory without a scratch folder).
    let kernel = if cfg.kernel_grid { Some(kernel_fog(&balls, prep, storage.spill)?) } else { None };
    drop(balls);
    crate::memory::release_free();
    let pmc_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();

    // Repairs: voxels of Ω added until the zone has Ω's topology, also as
    // OpenVDB's mesher reads it; each is written strictly inside.
    let (repairs, added, betti) = crate::repair::repair(&mut set, &prep.domain, prep.domain_betti, &prep.ma_joined, prep.shard_size);
    level_set.set_voxels(&added, -(prep.spec.voxel_size as f32) * 0.5, true)?;
    // The repairs left exactly `joints_left` critical cells (tested): with
    // none, the mesh's figures are the Betti numbers'; with some, they are
    // counted on the mesh.
    let mesh = match repairs.joints_left {
        0 => MeshTopology::of_betti(betti),
        left => MeshTopology { critical_cells: left, ..topology::mesh_of(&set) },
    };
    let check_seconds = t1.elapsed().as_secs_f64();
    let inside = set.len();
    let summary = ZoneSummary {
        gamma,
        max_radius,
        inside_voxels: inside,
        betti,
        betti_matches_domain: betti == prep.domain_betti,
        ma_outside_mz: prep.ma_set.difference(&set).len(),
        mz_outside_domain: set.difference(&prep.domain).len(),
        repairs,
        mesh,
        volume_ratio: inside as f64 / prep.domain.len().max(1) as f64,
        pmc_seconds,
        check_seconds,
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok(ZoneResult { gamma, level_set, kernel, set, summary })
}

/// `ma` grid: active voxels on the MA, value DF there (background 0),
/// built one 128-voxel slab of x at a time, its leaves written to `spill`
/// slab by slab when given: a thin axis touches many mostly empty 8³
/// leaves (2.1 KiB each; 200 MB for the soccer ball at 1024³), and only
/// one slab's are held. Fails only when mapping the points' scratch file
/// or the spill does.
pub fn ma_tree(prep: &Prepared, spill: Option<&Arc<Spill>>) -> Result<TreeData, StoreError> {
    match spill {
        None => ma_tree_in(prep, InMemory),
        Some(spill) => ma_tree_in(prep, ToSpill(spill)),
    }
}

/// [`ma_tree`] with its lower nodes going to `sink`.
fn ma_tree_in<S: LowerSink>(prep: &Prepared, sink: S) -> Result<TreeData, StoreError> {
    use crate::tree::{align, LOWER_SPAN};
    let ma = prep.ma.view()?;
    debug_assert!(ma.windows(2).all(|w| w[0].coord < w[1].coord), "MA ascending by voxel");
    let mut kept = Vec::new();
    for slab in ma.chunk_by(|a, b| align(a.coord, LOWER_SPAN)[0] == align(b.coord, LOWER_SPAN)[0]) {
        let part = leaves_from(slab.iter().map(|m| (m.coord, m.df)));
        for low in part.uppers.into_iter().flat_map(|u| u.children) {
            kept.push(sink.keep(low.origin, low)?);
        }
    }
    Ok(sink.tree(0.0, kept, &[]))
}

/// `mz_kernel` grid: max_m G_m(p) on the voxels of Ω (fog volume, active
/// where it is above 10⁻⁶), one lower node (128³) at a time, each run with
/// a view of the kernels of its own, its leaves written to `spill` as they
/// are computed when given: the fog covers nearly all of Ω (a leaf of
/// 2 KiB per 8³ block of it, 17 GB for the soccer ball at 2048³), and only
/// a 128-voxel slab of x's block origins and the lower nodes in progress
/// are held, besides the spilled tree's leaf masks (64 bytes a leaf).
/// Fails only when mapping a view or the spill does.
pub fn kernel_fog(balls: &Kernels, prep: &Prepared, spill: Option<&Arc<Spill>>) -> Result<TreeData, StoreError> {
    match spill {
        None => kernel_fog_in(balls, prep, InMemory),
        Some(spill) => kernel_fog_in(balls, prep, ToSpill(spill)),
    }
}

/// [`kernel_fog`] with its lower nodes going to `sink`.
fn kernel_fog_in<S: LowerSink>(balls: &Kernels, prep: &Prepared, sink: S) -> Result<TreeData, StoreError>
where
    S::Kept: Send,
{
    use crate::tree::{align, LOWER_SPAN};
    use rayon::prelude::*;
    let mut kept = Vec::new();
    let mut blocks = prep.domain.blocks().map(|(o, _)| o).peekable();
    while let Some(&first) = blocks.peek() {
        let x = align(first, LOWER_SPAN)[0];
        let mut by_lower: std::collections::BTreeMap<crate::tree::Coord, Vec<crate::tree::Coord>> = Default::default();
        while let Some(o) = blocks.next_if(|o| align(*o, LOWER_SPAN)[0] == x) {
            by_lower.entry(align(o, LOWER_SPAN)).or_default().push(o);
        }
        let nodes: Vec<Option<S::Kept>> = by_lower
            .into_par_iter()
            .map(|(_, origins)| {
                let leaves = fog_leaves(&balls.view()?, prep, &origins);
                let tree = Tree::from_leaves(0.0, leaves);
                tree.uppers.into_iter().flat_map(|u| u.children).next().map(|low| sink.keep(low.origin, low)).transpose()
            })
            .collect::<Result<_, StoreError>>()?;
        kept.extend(nodes.into_iter().flatten());
    }
    Ok(sink.tree(0.0, kept, &[]))
}

/// The fog's leaves over the Ω blocks at `origins` (those with a voxel
/// above 10⁻⁶).
fn fog_leaves(view: &zone::KernelView<'_>, prep: &Prepared, origins: &[crate::tree::Coord]) -> Vec<Leaf> {
    let mut out = Vec::new();
    for &o in origins {
        let mut leaf = Leaf::filled(o, 0.0);
        for n in prep.domain.block(o).iter_ones() {
            let g = view.max_gaussian(prep.spec.world(leaf.coord(n)));
            if g > 1e-6 {
                leaf.values[n] = g as f32;
                leaf.active.set(n, true);
            }
        }
        if !leaf.active.is_empty() {
            out.push(leaf);
        }
    }
    out
}

/// A tree whose active voxels are `values` (background 0).
fn leaves_from(values: impl Iterator<Item = ([i32; 3], f32)>) -> Tree {
    let mut by_leaf: std::collections::BTreeMap<[i32; 3], Leaf> = Default::default();
    for (c, v) in values {
        let o = crate::tree::align(c, crate::tree::LEAF_DIM);
        let leaf = by_leaf.entry(o).or_insert_with(|| Leaf::filled(o, 0.0));
        let n = leaf_offset(c);
        debug_assert!(n < LEAF_VOXELS);
        leaf.values[n] = v;
        leaf.active.set(n, true);
    }
    Tree::from_leaves(0.0, by_leaf.into_values().collect())
}
