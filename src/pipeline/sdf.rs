//! The signed distance of a solid alone (`medzone sdf`): its level set
//! written as the `df` grid of a VDB file.

use std::path::PathBuf;
use std::time::Instant;

use crate::distance::{inside_floor, SdfStats};
use crate::error::{Result, StepContext};
use crate::input::{InputOptions, Source};
use crate::pipeline::family::{empty_solid, planned, prepare_outputs};
use crate::pipeline::metadata;
use crate::pipeline::sampling::{check_half_width, Sampling};
use crate::progress::Observer;
use crate::tiles::Storage;
use crate::vdb::{self, Codec, GridClass, WriteOptions};
use crate::voxelset::VoxelSet;

/// A level set to compute and write.
#[derive(Clone, Debug)]
pub struct SdfJob {
    /// A mesh file (.stl, .obj, .ply, .off) or `builtin:NAME`.
    pub input: String,
    /// How the input is read (sign rule, builtin parameters).
    pub input_options: InputOptions,
    /// How the lattice is chosen.
    pub sampling: Sampling,
    /// Narrow-band half-width in voxels, 1 to 64.
    pub half_width: f64,
    /// The VDB file.
    pub output: PathBuf,
    /// Compression of its leaf buffers.
    pub codec: Codec,
    /// Store the values as 16-bit halves ([`WriteOptions::half_float`]).
    pub half_float: bool,
}

/// What writing a level set took.
#[derive(Clone, Copy, Debug)]
pub struct SdfOutcome {
    /// The lattice's voxel size.
    pub voxel_size: f64,
    /// The distance stage's figures.
    pub stats: SdfStats,
    /// Reading and checking the input, seconds.
    pub read_seconds: f64,
    /// Preparing the input's distance queries and choosing the lattice,
    /// seconds.
    pub index_seconds: f64,
    /// The distance stage, seconds.
    pub distance_seconds: f64,
    /// Writing the file, seconds.
    pub write_seconds: f64,
}

/// Computes the level set of `job`'s input and writes it (grid `df`, with
/// the input's metadata) through a temporary file.
///
/// # Errors
/// A half-width out of range, an output refused, an input that cannot be
/// read, a lattice out of range, an empty solid, or a failed write.
pub fn run_sdf(job: &SdfJob, observer: &dyn Observer) -> Result<SdfOutcome> {
    check_half_width(job.half_width)?;
    prepare_outputs(observer, &[planned("-o", &job.output)], &job.input)?;
    let t0 = Instant::now();
    let source = Source::open(&job.input, &job.input_options)?;
    for w in source.warnings() {
        observer.warn(w);
    }
    let spec = job.sampling.lattice(&source, job.half_width)?;
    let t1 = Instant::now();
    let level_set = source.level_set(&spec, job.half_width, &Storage::MEMORY, observer.progress()).step(|| "computing the level set".to_string())?;
    let (tree, stats) = (level_set.tree.into_memory().step(|| "reading the level set back".to_string())?, level_set.stats);
    if !VoxelSet::any_strictly_inside(&tree, inside_floor(spec.voxel_size)) {
        return Err(empty_solid(&source, &spec));
    }
    let t2 = Instant::now();
    let grid = metadata::grid("df", GridClass::LevelSet, tree, spec.voxel_size, metadata::run_metadata(&source, job.half_width));
    vdb::write_file(&job.output, &[&grid], &WriteOptions { codec: job.codec, half_float: job.half_float, ..WriteOptions::default() })
        .step(|| format!("writing {}", job.output.display()))?;
    let t3 = Instant::now();
    Ok(SdfOutcome {
        voxel_size: spec.voxel_size,
        stats,
        read_seconds: source.open_seconds().read,
        index_seconds: (t1 - t0).as_secs_f64() - source.open_seconds().read,
        distance_seconds: (t2 - t1).as_secs_f64(),
        write_seconds: (t3 - t2).as_secs_f64(),
    })
}
