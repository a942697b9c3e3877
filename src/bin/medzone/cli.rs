//! The command line's arguments (clap derive; the doc comments are the
//! help text) and their conversion into the library's parameters, with
//! the checks that name an option (`--tau must lie in (0, 1)`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};

use medzone::builtin::BuiltinParams;
use medzone::distance::SignMode;
use medzone::input::InputOptions;
use medzone::medial::rule::MaMethod;
use medzone::medial::Thinning;
use medzone::pipeline::family::FamilyJob;
use medzone::pipeline::sampling::check_half_width;
use medzone::pipeline::{Sampling as Lattice, SdfJob, ZoneConfig};
use medzone::vdb::Codec;
use medzone::zone::{DfkerMode, SigmaRule};

/// Medial axis and medial zones of 3-D solids on sparse voxel grids, written as OpenVDB.
#[derive(Parser)]
#[command(name = "medzone", version, about, propagate_version = true)]
pub(crate) struct Cli {
    /// Print only errors: no progress, no summary.
    #[arg(long, short, global = true)]
    pub(crate) quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N", allow_negative_numbers = true)]
    pub(crate) threads: Option<usize>,
    /// Memory budget: `512MiB`, `2GiB`, `1.5GiB`, `3G` (K, M, G, T alone
    /// are binary units; KB, MB, GB decimal; a bare number is bytes). The
    /// block caches are sized from it, and a run whose resident memory goes
    /// over it stops at once with exit status 3, leaving no partial file
    /// (family members already written stay, and `--cache` resumes the
    /// rest). `0` for no limit.
    #[arg(long, global = true, value_name = "SIZE", default_value = "2GiB", value_parser = parse_memory)]
    pub(crate) memory_limit: u64,
    #[command(subcommand)]
    pub(crate) command: Command,
}

/// `medzone [--quiet] plan --status DIR` alone: [`Cli`] would ask for the
/// run's arguments a plan needs, which `--status` does not take, so `main`
/// tries this when [`Cli`] refuses the command line.
#[derive(Parser)]
#[command(name = "medzone")]
pub(crate) struct StatusCli {
    #[arg(long, short, global = true)]
    pub(crate) quiet: bool,
    #[command(subcommand)]
    pub(crate) command: StatusCommand,
}

#[derive(Subcommand)]
pub(crate) enum StatusCommand {
    Plan {
        #[arg(long, value_name = "DIR")]
        status: PathBuf,
    },
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Signed distance of a solid as an OpenVDB level set (grid `df`).
    Sdf(SdfArgs),
    /// Medial axis and the medial-zone family of a solid, one VDB per γ.
    Run(RunArgs),
    /// Write a run as a plan of tasks in a work folder every worker can
    /// reach (`task`, `slurm` and `k8s` run it); with `--status DIR`, say
    /// which tasks of the plan in DIR are done, running, missing or damaged.
    Plan(PlanArgs),
    /// Run one task of a plan (again, safely: a finished task does nothing,
    /// an interrupted one resumes and writes the same bytes).
    Task {
        /// The work folder of the plan.
        dir: PathBuf,
        /// The phase: distance, medial, shared, zones or finish.
        #[arg(long, value_enum)]
        phase: PhaseArg,
        /// The task's index in its phase, from 0.
        #[arg(long)]
        index: usize,
    },
    /// Submit a plan to Slurm: one job array per phase, each after the one
    /// before ended well (`--dependency=afterok`).
    Slurm(SlurmArgs),
    /// Print a plan as Kubernetes Indexed Jobs (YAML), one per phase.
    K8s(K8sArgs),
    /// Betti numbers (components, tunnels, cavities) of a grid's inside
    /// (level sets) or active voxels (other grids).
    Topology {
        /// The .vdb file.
        file: PathBuf,
        /// Grid name.
        #[arg(long, default_value = "mz")]
        grid: String,
    },
    /// Describe any VDB file: grids, classes, voxel counts, bounds, values, metadata.
    Inspect {
        /// The .vdb file.
        file: PathBuf,
    },
    /// Write a builtin solid as a watertight triangle mesh (binary STL).
    Mesh {
        /// `builtin:NAME` (see `medzone builtins`).
        input: String,
        /// Output .stl file.
        #[arg(short, long)]
        output: PathBuf,
        /// Marching-tetrahedra cells along the longest side.
        #[arg(long, default_value_t = 128, allow_negative_numbers = true)]
        resolution: u32,
        /// Move each vertex along its normal by up to this much (world units).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        noise: f64,
        /// Seed of the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        solid: SolidArgs,
    },
    /// Pictures of VDB files as PNG: a slice through the solid (`df` < 0),
    /// zone (`mz` < 0) and medial axis (active `ma`), or with `--shade` a
    /// shaded view of a level set's surface; several files, or a family's
    /// name (NAME.vdb for NAME_0001.vdb, NAME_0002.vdb, …), make one
    /// contact sheet.
    Preview(PreviewArgs),
    /// List the builtin solids.
    Builtins,
    /// The built-in default: the medial-zone family of a builtin (γ = 0.1 … 1.0)
    /// as a numbered VDB sequence in the current folder.
    Demo {
        /// Output name; files are NAME_0001.vdb, NAME_0002.vdb, ...
        #[arg(short, long, default_value = "medzone_demo/soccer_ball.vdb")]
        output: PathBuf,
    },
}

#[derive(Args)]
pub(crate) struct PreviewArgs {
    /// The .vdb files, or a family's name.
    #[arg(required = true, value_name = "FILE")]
    pub(crate) files: Vec<PathBuf>,
    /// Output .png file.
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    /// The slice: `x`, `y` or `z` (the middle voxel), `z=40` (voxel index
    /// 40), or `z=0.25` (the voxel nearest world z = 0.25: a number with a
    /// `.` or an exponent).
    #[arg(long, default_value = "z", conflicts_with = "shade")]
    pub(crate) slice: String,
    /// Pixels per voxel of a slice (default: up to 8, the longest side
    /// within 512 pixels).
    #[arg(long, value_name = "N", conflicts_with = "shade")]
    pub(crate) scale: Option<u32>,
    /// A shaded view of a level set's surface instead of a slice (grid `mz`,
    /// or `df` in a file without one).
    #[arg(long)]
    pub(crate) shade: bool,
    /// The grid shown: the level set shaded, or the one grid of a slice
    /// (drawn as the solid: a level set's inside, another grid's active voxels).
    #[arg(long, value_name = "NAME")]
    pub(crate) grid: Option<String>,
    /// Camera angle around z from +x towards +y, degrees (`--shade`).
    #[arg(long, default_value_t = medzone::preview::shade::Camera::DEFAULT.azimuth, allow_negative_numbers = true)]
    pub(crate) azimuth: f64,
    /// Camera angle above the xy plane, degrees (`--shade`).
    #[arg(long, default_value_t = medzone::preview::shade::Camera::DEFAULT.elevation, allow_negative_numbers = true)]
    pub(crate) elevation: f64,
    /// Side of a shaded picture, pixels (`--shade`).
    #[arg(long, default_value_t = medzone::preview::shade::Camera::DEFAULT.size, value_name = "PX")]
    pub(crate) size: u32,
    /// Columns of a contact sheet (default: about 16:9).
    #[arg(long, value_name = "N")]
    pub(crate) columns: Option<usize>,
}

/// How the lattice is chosen: exactly one of the two.
#[derive(Args, Clone)]
#[group(required = true, multiple = false)]
pub(crate) struct Sampling {
    /// Voxels along the longest side of the input's bounding box.
    #[arg(long, short = 'r', value_name = "N", allow_negative_numbers = true)]
    pub(crate) resolution: Option<u32>,
    /// Voxel edge in world units.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub(crate) voxel_size: Option<f64>,
}

#[derive(Args, Clone)]
pub(crate) struct SolidArgs {
    /// R-function parameter α in (0, 1] for builtins: 1 = exact min/max, below 1 smooths creases.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub(crate) alpha: f64,
    /// Plate thickness of `builtin:fin`, world units.
    #[arg(long, default_value_t = BuiltinParams::default().fin_thickness, allow_negative_numbers = true)]
    pub(crate) fin_thickness: f64,
}

#[derive(Args)]
pub(crate) struct SdfArgs {
    /// A mesh file (.stl, .obj, .ply, .off, .gltf, .glb), an OpenVDB
    /// level set (.vdb) or `builtin:NAME`.
    pub(crate) input: String,
    /// The grid of a .vdb input (default: its only level set, or the one
    /// named surface, sdf or df).
    #[arg(long, value_name = "NAME")]
    pub(crate) grid: Option<String>,
    /// Output .vdb file.
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    #[command(flatten)]
    pub(crate) sampling: Sampling,
    /// Narrow-band half-width in voxels (≥ 1).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    pub(crate) half_width: f64,
    /// Inside test for meshes.
    #[arg(long, value_enum, default_value_t = SignArg::Auto)]
    pub(crate) sign: SignArg,
    #[command(flatten)]
    pub(crate) solid: SolidArgs,
    /// Compression of leaf buffers.
    #[arg(long, value_enum, default_value_t = CodecArg::Blosc)]
    pub(crate) codec: CodecArg,
    /// Store every grid's values as 16-bit half floats, as OpenVDB's
    /// `saveFloatAsHalf` does: 2 bytes a value instead of 4 (files of 60 to
    /// 85 % the size), at a relative error of at most 2⁻¹¹ per value.
    #[arg(long)]
    pub(crate) half: bool,
}

#[derive(Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    pub(crate) common: SdfArgs,
    #[command(flatten)]
    pub(crate) zone: ZoneArgs,
    /// Write a JSON report (timings, peak memory, counts, Betti numbers, checks).
    #[arg(long, value_name = "R.json")]
    pub(crate) report: Option<PathBuf>,
    /// Also write the medial axis as a PLY point cloud: position, `pscale` and
    /// `df` (the medial ball radius DF) and `dfker_N` (DFker for the N-th γ).
    #[arg(long, value_name = "FILE.ply")]
    pub(crate) ma_points: Option<PathBuf>,
    /// Keep the results of the stages every γ shares (level set, Ω's
    /// topology, medial axis) in DIR, keyed by the input's content and every
    /// parameter they depend on. A later run with the same key and other γ
    /// values, or one started again after it was killed, reads them instead
    /// of recomputing (the report says so). Corrupt entries are reported and
    /// recomputed. Runs may share DIR: one of the same key waits for the
    /// other and then reads what it stored.
    #[arg(long, value_name = "DIR")]
    pub(crate) cache: Option<PathBuf>,
    /// With `--cache`: seconds of thinning between two snapshots of its
    /// state, from which a killed run resumes (0: between every two
    /// distance buckets, which slows thinning down)
    #[arg(long, value_name = "SECS", default_value_t = 300.0, allow_negative_numbers = true)]
    pub(crate) snapshot_interval: f64,
    /// Thin in shards of VOXELS³ (a multiple of 64): a solid wider than
    /// this along some axis is thinned shard by shard, on four grids
    /// shifted by a quarter shard, so the order of deletion is global only
    /// within a shard and the connectors near the seams can differ from
    /// one global order (on noisy meshes they can make spurs along the
    /// seams). Without it, and for a solid that fits in one shard, thinning
    /// runs in one global order.
    #[arg(long, value_name = "VOXELS")]
    pub(crate) shard_size: Option<u32>,
    /// Search the closest boundary feature at every interior voxel instead
    /// of refining coarse cells only where it is not known: the dense
    /// computation, for comparison (the output is the same, only slower).
    #[arg(long)]
    pub(crate) no_refine: bool,
}

#[derive(Args)]
pub(crate) struct PlanArgs {
    /// Say where the tasks of the plan in DIR stand instead of planning
    /// (alone: `medzone plan --status DIR`).
    #[arg(long, value_name = "DIR", exclusive = true)]
    pub(crate) status: Option<PathBuf>,
    /// The work folder: the plan, the tasks' records and (unless `--cache`
    /// names another) the stage cache. Every worker must reach it, the
    /// input and the outputs at the same paths.
    #[arg(long, value_name = "DIR", required = true)]
    pub(crate) work: Option<PathBuf>,
    /// Tasks of each tiled phase (the distance and the medial stages'
    /// tiles, in shares), 1 to 4096: about the number of workers.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub(crate) tile_tasks: usize,
    #[command(flatten)]
    pub(crate) run: RunArgs,
}

/// A plan's phase on the command line.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum PhaseArg {
    Distance,
    Medial,
    Shared,
    Zones,
    Finish,
}

impl PhaseArg {
    pub(crate) fn phase(self) -> medzone::pipeline::family::Phase {
        use medzone::pipeline::family::Phase;
        match self {
            PhaseArg::Distance => Phase::Distance,
            PhaseArg::Medial => Phase::Medial,
            PhaseArg::Shared => Phase::Shared,
            PhaseArg::Zones => Phase::Zones,
            PhaseArg::Finish => Phase::Finish,
        }
    }
}

#[derive(Args)]
pub(crate) struct SlurmArgs {
    /// The work folder of the plan (`medzone plan --work DIR`).
    pub(crate) dir: PathBuf,
    /// Slurm partition.
    #[arg(long)]
    pub(crate) partition: Option<String>,
    /// CPUs per task (also each task's `--threads`).
    #[arg(long, value_name = "N")]
    pub(crate) cpus_per_task: Option<u32>,
    /// Memory per task, as `--memory-limit` (also each task's budget; `0`:
    /// the whole node to Slurm, no budget).
    #[arg(long, value_name = "SIZE", value_parser = parse_memory)]
    pub(crate) mem: Option<u64>,
    /// Time limit per task, in Slurm's notation (`30`, `2:00:00`).
    #[arg(long, value_name = "TIME")]
    pub(crate) time: Option<String>,
    /// Return when the last phase has ended; exit non-zero if a task failed.
    #[arg(long, conflicts_with = "dry_run")]
    pub(crate) wait: bool,
    /// Print the scripts instead of writing and submitting them.
    #[arg(long)]
    pub(crate) dry_run: bool,
}

#[derive(Args)]
pub(crate) struct K8sArgs {
    /// The work folder of the plan (`medzone plan --work DIR`).
    pub(crate) dir: PathBuf,
    /// Container image with `medzone` on its PATH.
    #[arg(long)]
    pub(crate) image: String,
    /// PersistentVolumeClaim of the shared file system.
    #[arg(long, value_name = "NAME")]
    pub(crate) claim: String,
    /// Where the claim is mounted (default: the work folder). The plan's
    /// paths must be valid in the container as they are.
    #[arg(long, value_name = "PATH")]
    pub(crate) mount: Option<PathBuf>,
    /// CPUs per task (requests, limits and `--threads`).
    #[arg(long, value_name = "N")]
    pub(crate) cpus: Option<u32>,
    /// Memory per task (requests, limits and `--memory-limit`).
    #[arg(long, value_name = "SIZE", value_parser = parse_memory)]
    pub(crate) memory: Option<u64>,
    /// Tasks of a phase at once, at most (default: all).
    #[arg(long, value_name = "N")]
    pub(crate) parallelism: Option<u32>,
    /// Print only this phase's Job (default: all, in order).
    #[arg(long, value_enum)]
    pub(crate) phase: Option<PhaseArg>,
}

#[derive(Args, Clone)]
pub(crate) struct ZoneArgs {
    /// Medial-axis rule.
    #[arg(long, value_enum, default_value_t = MaArg::Feature)]
    pub(crate) ma: MaArg,
    /// Pruning length λ of the feature rule, in voxels.
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAMBDA, allow_negative_numbers = true)]
    pub(crate) lambda: f64,
    /// Growth g of the pruning length with depth, per voxel: the length is
    /// λ·max(1, g·depth), which keeps the marked tube around a curve-like
    /// axis a few voxels thick at any resolution. 0 = constant λ.
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAMBDA_GROWTH, value_name = "G", allow_negative_numbers = true)]
    pub(crate) lambda_growth: f64,
    /// Boundary noise amplitude ε the input is known to carry, in voxels
    /// (e.g. scan noise): the feature rule then ignores closest-point jumps
    /// up to 4·√(ε·depth) that such noise causes, and full thinning erodes
    /// the curve ends and sheet rims shallower than where that decision is
    /// unstable (9ε, deeper at obtuse edges: up to 80ε) and the curve ends
    /// whose balls lie within ε of another. 0 = exact input.
    #[arg(long, default_value_t = 0.0, value_name = "EPS", allow_negative_numbers = true)]
    pub(crate) noise: f64,
    /// Threshold of the laplacian rule (voxel units; a small negative number).
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAPLACIAN_THRESHOLD, allow_hyphen_values = true)]
    pub(crate) laplacian_threshold: f64,
    /// Thinning of the marked voxels: `full` (default) thins them in order of
    /// increasing DF, keeping curve ends and surfaces, after anchoring the
    /// solid's topology; `anchored` only adds the fewest connectors that give
    /// the axis the solid's topology; `off` (or `false`) keeps the raw set.
    #[arg(long, value_enum, default_value_t = ThinArg::Full)]
    pub(crate) thin: ThinArg,
    /// Kernel width rule.
    #[arg(long, value_enum, default_value_t = DfkerArg::Mixed)]
    pub(crate) dfker: DfkerArg,
    /// Exponent k of the mixed rule (≥ 2).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub(crate) k: f64,
    /// γ: one value `0.5`, a list `0.2,0.5,0.8` or a range `0:1:0.1` (start:stop:step).
    #[arg(long, default_value = "0.5")]
    pub(crate) gamma: String,
    /// Kernel membership threshold τ in (0, 1).
    #[arg(long, default_value_t = 0.01, allow_negative_numbers = true)]
    pub(crate) tau: f64,
    /// σ rule: `exact` makes the ball radius exactly DFker; `thesis` is σ = DFker/3.
    #[arg(long, value_enum, default_value_t = SigmaArg::Exact)]
    pub(crate) sigma_rule: SigmaArg,
    /// Replace DFker by its largest 1-Lipschitz minorant over the MA.
    #[arg(long)]
    pub(crate) regularize: bool,
    /// Also write the `mz_kernel` fog volume (max of the Gaussian kernels).
    #[arg(long)]
    pub(crate) kernel_grid: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum MaArg {
    /// Closest-point divergence with pruning length λ.
    Feature,
    /// The thesis' discrete Laplacian threshold.
    Laplacian,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum ThinArg {
    /// Homotopic thinning of the solid anchored at the marked voxels.
    Anchored,
    /// Anchored, then the marked voxels thinned too.
    Full,
    /// No thinning.
    #[value(alias = "false")]
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum DfkerArg {
    /// γ(γ^k DF + (1−γ)^k DFexp), the thesis' default.
    Mixed,
    /// γ·DF.
    Linear,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum SigmaArg {
    /// σ = DFker / sqrt(−2 ln τ): radius = DFker.
    Exact,
    /// σ = DFker / 3.
    Thesis,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum SignArg {
    /// Pseudo-normals for closed manifold meshes, winding numbers otherwise.
    Auto,
    /// Angle-weighted pseudo-normals.
    Pseudonormal,
    /// Generalized winding number.
    Winding,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum CodecArg {
    /// Uncompressed.
    None,
    /// zlib.
    Zip,
    /// Blosc (LZ4, byte shuffle).
    Blosc,
}

/// The most members a family (`--gamma`) may have.
const MAX_GAMMAS: usize = 10_000;

/// Smallest budget `--memory-limit` accepts (the process itself takes a few
/// MiB before any work).
const MIN_MEMORY_LIMIT: u64 = 16 << 20;

/// Parses `--memory-limit`.
pub(crate) fn parse_memory(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    if t == "0" {
        return Ok(0);
    }
    // K, M, G, T alone mean KiB … TiB, as memory limits usually do
    // (bytesize reads them as decimal units).
    let binary = match t.chars().last() {
        Some(u @ ('k' | 'K' | 'm' | 'M' | 'g' | 'G' | 't' | 'T')) => Some(format!("{}{}iB", &t[..t.len() - 1], u.to_ascii_uppercase())),
        _ => None,
    };
    let bytes =
        binary.as_deref().unwrap_or(t).parse::<bytesize::ByteSize>().map_err(|_| format!("`{s}` is not a size: write e.g. 512MiB, 2GiB or 3G"))?.as_u64();
    if bytes < MIN_MEMORY_LIMIT {
        return Err(format!("`{s}` is below the smallest budget, 16 MiB (0 for no limit)"));
    }
    Ok(bytes)
}

pub(crate) fn sign_mode(s: SignArg) -> SignMode {
    match s {
        SignArg::Auto => SignMode::Auto,
        SignArg::Pseudonormal => SignMode::PseudoNormal,
        SignArg::Winding => SignMode::Winding,
    }
}

pub(crate) fn codec(c: CodecArg) -> Codec {
    match c {
        CodecArg::None => Codec::None,
        CodecArg::Zip => Codec::Zip,
        CodecArg::Blosc => Codec::Blosc,
    }
}

pub(crate) fn builtin_params(s: &SolidArgs) -> BuiltinParams {
    BuiltinParams { alpha: s.alpha, fin_thickness: s.fin_thickness }
}

/// Parses `0.5`, `0.2,0.5,0.8` or `start:stop:step` into ascending, distinct γ in [0, 1].
pub(crate) fn parse_gammas(spec: &str) -> Result<Vec<f64>> {
    let num = |t: &str| -> Result<f64> { t.trim().parse::<f64>().with_context(|| format!("--gamma: {t:?} is not a number")) };
    let mut v: Vec<f64> = if spec.contains(':') {
        let parts: Vec<&str> = spec.split(':').collect();
        if parts.len() != 3 {
            bail!("--gamma range must be start:stop:step, got {spec:?}");
        }
        let (a, b, st) = (num(parts[0])?, num(parts[1])?, num(parts[2])?);
        if !(st > 0.0) || b < a {
            bail!("--gamma range {spec:?} needs start ≤ stop and a positive step");
        }
        let n = ((b - a) / st + 1e-9).floor();
        if !(n < MAX_GAMMAS as f64) {
            bail!("--gamma range {spec:?} gives {} values, more than the {MAX_GAMMAS} a family may have", n + 1.0);
        }
        let n = n as usize;
        // Round to 12 digits so 0:1:0.1 gives 0.3, not 0.30000000000000004.
        (0..=n).map(|i| ((a + i as f64 * st) * 1e12).round() / 1e12).collect()
    } else {
        let n = spec.split(',').count();
        if n > MAX_GAMMAS {
            bail!("--gamma lists {n} values, more than the {MAX_GAMMAS} a family may have");
        }
        spec.split(',').map(num).collect::<Result<_>>()?
    };
    if let Some(g) = v.iter().find(|g| !(0.0..=1.0).contains(*g)) {
        bail!("--gamma values must lie in [0, 1], got {g}");
    }
    v.sort_by(f64::total_cmp);
    v.dedup();
    Ok(v)
}

pub(crate) fn zone_config(z: &ZoneArgs) -> Result<ZoneConfig> {
    let ma = match z.ma {
        MaArg::Feature => {
            if !(z.lambda >= 0.0 && z.lambda.is_finite()) {
                bail!("--lambda must be a non-negative number of voxels");
            }
            if !(z.noise >= 0.0 && z.noise.is_finite()) {
                bail!("--noise must be a non-negative number of voxels");
            }
            if !(z.lambda_growth >= 0.0 && z.lambda_growth.is_finite()) {
                bail!("--lambda-growth must be a non-negative number (per voxel of depth)");
            }
            MaMethod::Feature { lambda: z.lambda, growth: z.lambda_growth, noise: z.noise }
        }
        MaArg::Laplacian => MaMethod::Laplacian { threshold: z.laplacian_threshold },
    };
    let dfker = match z.dfker {
        DfkerArg::Linear => DfkerMode::Linear,
        DfkerArg::Mixed => {
            if !(z.k >= 2.0 && z.k.is_finite()) {
                bail!("--k must be at least 2, got {}", z.k);
            }
            DfkerMode::Mixed { k: z.k }
        }
    };
    if !(z.tau > 0.0 && z.tau < 1.0) {
        bail!("--tau must lie in (0, 1), got {}", z.tau);
    }
    Ok(ZoneConfig {
        ma,
        thinning: match z.thin {
            ThinArg::Anchored => Thinning::Anchored,
            ThinArg::Full => Thinning::Full,
            ThinArg::Off => Thinning::Off,
        },
        dfker,
        tau: z.tau,
        sigma_rule: match z.sigma_rule {
            SigmaArg::Exact => SigmaRule::Exact,
            SigmaArg::Thesis => SigmaRule::Thesis,
        },
        regularize: z.regularize,
        kernel_grid: z.kernel_grid,
    })
}

impl Sampling {
    /// The library's lattice choice (clap lets exactly one through).
    pub(crate) fn lattice(&self) -> Lattice {
        match (self.resolution, self.voxel_size) {
            (Some(n), None) => Lattice::Resolution(n),
            (None, Some(h)) => Lattice::VoxelSize(h),
            _ => unreachable!("clap enforces exactly one of --resolution and --voxel-size"),
        }
    }
}

impl SdfArgs {
    /// How the input is read.
    pub(crate) fn input_options(&self) -> InputOptions {
        InputOptions { sign: sign_mode(self.sign), builtin: builtin_params(&self.solid), grid: self.grid.clone() }
    }

    /// The `sdf` command's job.
    pub(crate) fn job(&self) -> SdfJob {
        SdfJob {
            input: self.input.clone(),
            input_options: self.input_options(),
            sampling: self.sampling.lattice(),
            half_width: self.half_width,
            output: self.output.clone(),
            codec: codec(self.codec),
            half_float: self.half,
        }
    }
}

impl RunArgs {
    /// The `run` command's job, its arguments checked in the order they
    /// always were: half-width, snapshot interval, γ values, zone
    /// parameters.
    pub(crate) fn job(&self) -> Result<FamilyJob> {
        let c = &self.common;
        check_half_width(c.half_width)?;
        if !(self.snapshot_interval >= 0.0 && self.snapshot_interval <= 1e9) {
            bail!("--snapshot-interval must be a number of seconds ≥ 0, got {}", self.snapshot_interval);
        }
        if let Some(s) = self.shard_size.filter(|&s| s < 64 || s % 64 != 0 || s > 1 << 20) {
            bail!("--shard-size must be a multiple of 64 voxels from 64 to 1048576, got {s}");
        }
        let gammas = parse_gammas(&self.zone.gamma)?;
        let config = zone_config(&self.zone)?;
        Ok(FamilyJob {
            input: c.input.clone(),
            input_options: c.input_options(),
            sampling: c.sampling.lattice(),
            half_width: c.half_width,
            config,
            gammas,
            output: c.output.clone(),
            codec: codec(c.codec),
            half_float: c.half,
            report: self.report.clone(),
            ma_points: self.ma_points.clone(),
            cache: self.cache.clone(),
            snapshot_interval: Duration::from_secs_f64(self.snapshot_interval),
            refine: !self.no_refine,
            shard_size: self.shard_size,
        })
    }
}
