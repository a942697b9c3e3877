//! The `medzone` command line: a thin layer over the library. Exit codes:
//! 0 success, 2 error (one `error:` line on stderr, argument errors too),
//! 3 over `--memory-limit`, [`EXIT_CLOSED_PIPE`] when a command writing
//! files found its standard output or error closed; SIGINT, SIGTERM and
//! SIGHUP end it by that signal once its temporary files are removed.

// `println!` and `eprintln!` in this file are these: a line to standard
// output or error whose failure ends the program cleanly (`print_line`)
// instead of panicking, e.g. when a pipe's reader (`| head`) has gone.
macro_rules! println {
    ($($arg:tt)*) => { crate::print_line(false, format_args!($($arg)*)) };
}
macro_rules! eprintln {
    ($($arg:tt)*) => { crate::print_line(true, format_args!($($arg)*)) };
}

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use medzone::builtin::{self, BuiltinParams};
use medzone::distance::SignMode;
use medzone::lattice::GridSpec;
use medzone::input::{InputOptions, Source, BUILTIN_PREFIX};
use medzone::medial::Thinning;
use medzone::medial::rule::MaMethod;
use medzone::tiles::TileCheckpoint;
use medzone::mesh;
use medzone::output::Planned;
use medzone::pipeline::{self, ZoneConfig, ZoneSummary};
use medzone::progress::{NoProgress, Progress};
use medzone::topology;
use medzone::store::{Spill, TreeData, TreeRef};
use medzone::vdb::{self, Codec, Grid, GridClass, GridView, MetaValue, Transform, WriteOptions};
use medzone::tree::Tree;
use medzone::voxelset::VoxelSet;
use medzone::zone::{DfkerMode, SigmaRule};

/// Medial axis and medial zones of 3-D solids on sparse voxel grids, written as OpenVDB.
#[derive(Parser)]
#[command(name = "medzone", version, about, propagate_version = true)]
struct Cli {
    /// Print only errors: no progress, no summary.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N", allow_negative_numbers = true)]
    threads: Option<usize>,
    /// Memory budget: `512MiB`, `2GiB`, `1.5GiB`, `3G` (K, M, G, T alone
    /// are binary units; KB, MB, GB decimal; a bare number is bytes). The
    /// block caches are sized from it, and a run whose resident memory goes
    /// over it stops at once with exit status 3, leaving no partial file
    /// (family members already written stay, and `--cache` resumes the
    /// rest). `0` for no limit.
    #[arg(long, global = true, value_name = "SIZE", default_value = "2GiB", value_parser = parse_memory)]
    memory_limit: u64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Signed distance of a solid as an OpenVDB level set (grid `df`).
    Sdf(SdfArgs),
    /// Medial axis and the medial-zone family of a solid, one VDB per γ.
    Run(RunArgs),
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

/// How the lattice is chosen: exactly one of the two.
#[derive(Args, Clone)]
#[group(required = true, multiple = false)]
struct Sampling {
    /// Voxels along the longest side of the input's bounding box.
    #[arg(long, short = 'r', value_name = "N", allow_negative_numbers = true)]
    resolution: Option<u32>,
    /// Voxel edge in world units.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    voxel_size: Option<f64>,
}

#[derive(Args, Clone)]
struct SolidArgs {
    /// R-function parameter α in (0, 1] for builtins: 1 = exact min/max, below 1 smooths creases.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    alpha: f64,
    /// Plate thickness of `builtin:fin`, world units.
    #[arg(long, default_value_t = BuiltinParams::default().fin_thickness, allow_negative_numbers = true)]
    fin_thickness: f64,
}

#[derive(Args)]
struct SdfArgs {
    /// A mesh file (.stl, .obj, .ply, .off) or `builtin:NAME`.
    input: String,
    /// Output .vdb file.
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    sampling: Sampling,
    /// Narrow-band half-width in voxels (≥ 1).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true)]
    half_width: f64,
    /// Inside test for meshes.
    #[arg(long, value_enum, default_value_t = SignArg::Auto)]
    sign: SignArg,
    #[command(flatten)]
    solid: SolidArgs,
    /// Compression of leaf buffers.
    #[arg(long, value_enum, default_value_t = CodecArg::Blosc)]
    codec: CodecArg,
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    common: SdfArgs,
    #[command(flatten)]
    zone: ZoneArgs,
    /// Write a JSON report (timings, peak memory, counts, Betti numbers, checks).
    #[arg(long, value_name = "R.json")]
    report: Option<PathBuf>,
    /// Also write the medial axis as a PLY point cloud: position, `pscale` and
    /// `df` (the medial ball radius DF) and `dfker_N` (DFker for the N-th γ).
    #[arg(long, value_name = "FILE.ply")]
    ma_points: Option<PathBuf>,
    /// Keep the results of the stages every γ shares (level set, Ω's
    /// topology, medial axis) in DIR, keyed by the input's content and every
    /// parameter they depend on. A later run with the same key and other γ
    /// values, or one started again after it was killed, reads them instead
    /// of recomputing (the report says so). Corrupt entries are reported and
    /// recomputed. Runs may share DIR: one of the same key waits for the
    /// other and then reads what it stored.
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
    /// With `--cache`: seconds of thinning between two snapshots of its
    /// state, from which a killed run resumes (0: between every two
    /// distance buckets, which slows thinning down)
    #[arg(long, value_name = "SECS", default_value_t = 300.0, allow_negative_numbers = true)]
    snapshot_interval: f64,
    /// Search the closest boundary feature at every interior voxel instead
    /// of refining coarse cells only where it is not known: the dense
    /// computation, for comparison (the output is the same, only slower).
    #[arg(long)]
    no_refine: bool,
}

#[derive(Args, Clone)]
struct ZoneArgs {
    /// Medial-axis rule.
    #[arg(long, value_enum, default_value_t = MaArg::Feature)]
    ma: MaArg,
    /// Pruning length λ of the feature rule, in voxels.
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAMBDA, allow_negative_numbers = true)]
    lambda: f64,
    /// Growth g of the pruning length with depth, per voxel: the length is
    /// λ·max(1, g·depth), which keeps the marked tube around a curve-like
    /// axis a few voxels thick at any resolution. 0 = constant λ.
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAMBDA_GROWTH, value_name = "G", allow_negative_numbers = true)]
    lambda_growth: f64,
    /// Boundary noise amplitude ε the input is known to carry, in voxels
    /// (e.g. scan noise): the feature rule then ignores closest-point jumps
    /// up to 4·√(ε·depth) that such noise causes, and full thinning erodes
    /// the curve ends and sheet rims shallower than where that decision is
    /// unstable (9ε, deeper at obtuse edges: up to 80ε) and the curve ends
    /// whose balls lie within ε of another. 0 = exact input.
    #[arg(long, default_value_t = 0.0, value_name = "EPS", allow_negative_numbers = true)]
    noise: f64,
    /// Threshold of the laplacian rule (voxel units; a small negative number).
    #[arg(long, default_value_t = MaMethod::DEFAULT_LAPLACIAN_THRESHOLD, allow_hyphen_values = true)]
    laplacian_threshold: f64,
    /// Thinning of the marked voxels: `full` (default) thins them in order of
    /// increasing DF, keeping curve ends and surfaces, after anchoring the
    /// solid's topology; `anchored` only adds the fewest connectors that give
    /// the axis the solid's topology; `off` (or `false`) keeps the raw set.
    #[arg(long, value_enum, default_value_t = ThinArg::Full)]
    thin: ThinArg,
    /// Kernel width rule.
    #[arg(long, value_enum, default_value_t = DfkerArg::Mixed)]
    dfker: DfkerArg,
    /// Exponent k of the mixed rule (≥ 2).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    k: f64,
    /// γ: one value `0.5`, a list `0.2,0.5,0.8` or a range `0:1:0.1` (start:stop:step).
    #[arg(long, default_value = "0.5")]
    gamma: String,
    /// Kernel membership threshold τ in (0, 1).
    #[arg(long, default_value_t = 0.01, allow_negative_numbers = true)]
    tau: f64,
    /// σ rule: `exact` makes the ball radius exactly DFker; `thesis` is σ = DFker/3.
    #[arg(long, value_enum, default_value_t = SigmaArg::Exact)]
    sigma_rule: SigmaArg,
    /// Replace DFker by its largest 1-Lipschitz minorant over the MA.
    #[arg(long)]
    regularize: bool,
    /// Also write the `mz_kernel` fog volume (max of the Gaussian kernels).
    #[arg(long)]
    kernel_grid: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum MaArg {
    /// Closest-point divergence with pruning length λ.
    Feature,
    /// The thesis' discrete Laplacian threshold.
    Laplacian,
}

#[derive(Clone, Copy, ValueEnum)]
enum ThinArg {
    /// Homotopic thinning of the solid anchored at the marked voxels.
    Anchored,
    /// Anchored, then the marked voxels thinned too.
    Full,
    /// No thinning.
    #[value(alias = "false")]
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
enum DfkerArg {
    /// γ(γ^k DF + (1−γ)^k DFexp), the thesis' default.
    Mixed,
    /// γ·DF.
    Linear,
}

#[derive(Clone, Copy, ValueEnum)]
enum SigmaArg {
    /// σ = DFker / sqrt(−2 ln τ): radius = DFker.
    Exact,
    /// σ = DFker / 3.
    Thesis,
}

#[derive(Clone, Copy, ValueEnum)]
enum SignArg {
    /// Pseudo-normals for closed manifold meshes, winding numbers otherwise.
    Auto,
    /// Angle-weighted pseudo-normals.
    Pseudonormal,
    /// Generalized winding number.
    Winding,
}

#[derive(Clone, Copy, ValueEnum)]
enum CodecArg {
    /// Uncompressed.
    None,
    /// zlib.
    Zip,
    /// Blosc (LZ4, byte shuffle).
    Blosc,
}

fn main() -> ExitCode {
    // First, before any thread starts: the signal mask is inherited.
    if let Err(e) = medzone::output::end_on_signals(report_signal) {
        eprintln!("warning: SIGINT and SIGTERM will not remove temporary files: {e}");
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return argument_error(&e),
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {}{}", error_chain(&e), kept_checkpoints());
            ExitCode::from(2)
        }
    }
}

/// The resume checkpoints (`DIR/<key>.wip/`, `DIR/<key>.zones/<id>.wip/`)
/// this run opened and has not finished. A run that ends with an error
/// keeps them, so that a run started again takes their tiles, and says so
/// with their size, as they hold disk space (a full disk may be why the
/// run failed).
static OPEN_CHECKPOINTS: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Notes a checkpoint opened by this run.
fn opened(k: medzone::cache::Checkpoint) -> medzone::cache::Checkpoint {
    OPEN_CHECKPOINTS.lock().unwrap_or_else(|e| e.into_inner()).push(k.dir().to_path_buf());
    k
}

/// Deletes a checkpoint whose stage (or γ) is saved.
fn finished(k: medzone::cache::Checkpoint) {
    OPEN_CHECKPOINTS.lock().unwrap_or_else(|e| e.into_inner()).retain(|d| d != k.dir());
    k.finish();
}

/// What the error line adds about the checkpoints left on disk: `; kept N
/// bytes in DIR for resuming …`, or nothing.
fn kept_checkpoints() -> String {
    fn size(p: &Path) -> u64 {
        match std::fs::symlink_metadata(p) {
            Ok(m) if m.is_dir() => std::fs::read_dir(p).map_or(0, |d| d.filter_map(|e| e.ok()).map(|e| size(&e.path())).sum()),
            Ok(m) => m.len(),
            Err(_) => 0,
        }
    }
    let dirs = OPEN_CHECKPOINTS.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let kept: Vec<String> = dirs.iter().filter(|d| d.exists()).map(|d| format!("{} bytes in {}", size(d), d.display())).collect();
    if kept.is_empty() {
        return String::new();
    }
    format!("; kept {} for resuming (a run started again takes its finished tiles; removing it is safe)", kept.join(" and "))
}

/// Says why the run ends (called on SIGINT, SIGTERM or SIGHUP, once the
/// temporary files are gone).
fn report_signal(name: &str) {
    let _ = writeln!(std::io::stderr(), "\nerror: stopped by {name}; temporary files removed, no partial output left");
}

/// Exit status of a command that writes files when its standard output or
/// error was a pipe closed by its reader (128 + SIGPIPE, as a shell reports
/// a program that SIGPIPE ended): its files are not all written. A command
/// that only prints exits with 0 then, its reader having read what it
/// wanted.
const EXIT_CLOSED_PIPE: i32 = 141;

/// Whether this command writes files (set once its outputs are checked).
static WRITES_FILES: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Writes one line to standard output (or error). If that fails the
/// program ends: its temporary files are removed, and it exits quietly
/// when the stream was a closed pipe ([`EXIT_CLOSED_PIPE`] or 0), with an
/// error line and status 2 otherwise.
fn print_line(to_stderr: bool, args: std::fmt::Arguments<'_>) {
    let written = if to_stderr { writeln!(std::io::stderr().lock(), "{args}") } else { writeln!(std::io::stdout().lock(), "{args}") };
    let Err(e) = written else { return };
    medzone::output::abandon();
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(if WRITES_FILES.load(std::sync::atomic::Ordering::Relaxed) { EXIT_CLOSED_PIPE } else { 0 });
    }
    if !to_stderr {
        let _ = writeln!(std::io::stderr(), "error: writing to standard output: {e}");
    }
    std::process::exit(2);
}

/// Checks a command's outputs before any work ([`medzone::output::prepare`]:
/// regular files or new names, none the input, no two the same, names
/// that fit; their folders created) and says which stale temporaries of
/// killed runs it removed from their folders.
fn prepare_outputs(ui: &Ui, outputs: &[Planned], input: &str) -> Result<()> {
    WRITES_FILES.store(true, std::sync::atomic::Ordering::Relaxed);
    let inputs: Vec<&Path> = if input.starts_with(BUILTIN_PREFIX) { Vec::new() } else { vec![Path::new(input)] };
    for p in medzone::output::prepare(outputs, &inputs)? {
        ui.say(format!("removed {}, a temporary file left by a run that was killed", p.display()));
    }
    Ok(())
}

/// An output named in messages by its option: `-o out.vdb`.
fn planned(option: &str, path: &Path) -> Planned {
    Planned { label: format!("{option} {}", path.display()), path: path.to_path_buf() }
}

/// Reports a command-line error as one `error:` line with exit status 2;
/// `--help` and `--version` print in full (on stdout, status 0). clap's
/// usage and tips are left out: `--help` gives them.
fn argument_error(e: &clap::Error) -> ExitCode {
    use clap::error::{ContextKind, ContextValue, ErrorKind};
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            eprintln!("error: a command is needed: `medzone --help` lists them");
            return ExitCode::from(2);
        }
        _ => {}
    }
    let strings = |kind| match e.get(kind) {
        Some(ContextValue::Strings(v)) => v.join(", "),
        Some(ContextValue::String(v)) => v.clone(),
        _ => String::new(),
    };
    let rendered = e.render().to_string();
    let first = rendered.lines().next().unwrap_or("error: invalid arguments").trim_end();
    let line = match e.kind() {
        // The missing arguments are listed on the lines after the first.
        ErrorKind::MissingRequiredArgument => format!("{}: {}", first.trim_end_matches(':'), strings(ContextKind::InvalidArg)),
        ErrorKind::InvalidValue if e.get(ContextKind::ValidValue).is_some() => {
            format!("{first} (possible values: {})", strings(ContextKind::ValidValue))
        }
        _ => first.to_string(),
    };
    eprintln!("{line}");
    ExitCode::from(2)
}

/// The error and its causes on one line, each cause left out when an outer
/// message already quotes it (library errors often include their source's
/// text, which `{:#}` would print twice).
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let t = cause.to_string();
        if !msg.contains(&t) {
            msg.push_str(": ");
            msg.push_str(&t);
        }
    }
    msg
}

/// `--threads` is capped at this many threads per core, and never below
/// [`MIN_THREAD_CAP`]: more only adds stacks and switching.
const THREADS_PER_CORE: usize = 4;
const MIN_THREAD_CAP: usize = 16;

/// The most members a family (`--gamma`) may have.
const MAX_GAMMAS: usize = 10_000;

/// The smallest voxel size: OpenVDB's scale maps need a determinant
/// h³ ≥ 3·10⁻¹⁵, about (1.443·10⁻⁵)³, and so does our writer.
const MIN_VOXEL_DETERMINANT: f64 = 3e-15;

/// Exit status of a run stopped by `--memory-limit`.
const EXIT_MEMORY_LIMIT: i32 = 3;

/// Smallest budget `--memory-limit` accepts (the process itself takes a few
/// MiB before any work).
const MIN_MEMORY_LIMIT: u64 = 16 << 20;

/// Parses `--memory-limit`.
fn parse_memory(s: &str) -> std::result::Result<u64, String> {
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
    let bytes = binary
        .as_deref()
        .unwrap_or(t)
        .parse::<bytesize::ByteSize>()
        .map_err(|_| format!("`{s}` is not a size: write e.g. 512MiB, 2GiB or 3G"))?
        .as_u64();
    if bytes < MIN_MEMORY_LIMIT {
        return Err(format!("`{s}` is below the smallest budget, 16 MiB (0 for no limit)"));
    }
    Ok(bytes)
}

/// Stops the run when its resident memory goes over `--memory-limit`
/// (called from the sampler thread): removes the temporary files, says
/// why, and exits with [`EXIT_MEMORY_LIMIT`]. Scratch files are unlinked
/// already; finished outputs stay.
fn stop_over_limit(o: medzone::memory::OverLimit) {
    medzone::output::abandon();
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    let _ = writeln!(
        std::io::stderr(),
        "\nerror: the run needed more memory than --memory-limit {:.0} MiB allows ({:.0} MiB resident during the {} stage) and stopped; \
         no partial output was left. Raise --memory-limit, or lower --resolution",
        mib(o.limit),
        mib(o.resident),
        o.stage
    );
    std::process::exit(EXIT_MEMORY_LIMIT);
}

fn run(cli: Cli) -> Result<()> {
    medzone::memory::set_limit(cli.memory_limit);
    medzone::memory::on_over_limit(stop_over_limit);
    medzone::memory::start_sampler();
    let ui = Ui { quiet: cli.quiet };
    if let Some(n) = cli.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let cap = (THREADS_PER_CORE * cores).max(MIN_THREAD_CAP);
        if n > cap {
            ui.warn(format!("--threads {n} is more than {THREADS_PER_CORE} per core ({cores} cores); using {cap}"));
        }
        rayon::ThreadPoolBuilder::new().num_threads(n.min(cap)).build_global().context("setting up the thread pool")?;
    }
    match cli.command {
        Command::Sdf(args) => sdf(&ui, &args),
        Command::Run(args) => run_family(&ui, &args),
        Command::Topology { file, grid } => print_topology(&file, &grid),
        Command::Inspect { file } => inspect(&file),
        Command::Mesh { input, output, resolution, noise, seed, solid } => {
            write_mesh(&ui, &input, &output, resolution, (noise, seed), &solid)
        }
        Command::Builtins => {
            for b in builtin::catalog() {
                println!("{:<14} betti {:?}  {}", b.name, b.betti, b.description);
            }
            Ok(())
        }
        Command::Demo { output } => demo(&ui, &output),
    }
}

/// Terminal output: progress bars and messages, silenced by `--quiet`.
struct Ui {
    quiet: bool,
}

impl Ui {
    fn say(&self, msg: impl AsRef<str>) {
        if !self.quiet {
            println!("{}", msg.as_ref());
        }
    }

    fn warn(&self, msg: impl AsRef<str>) {
        if !self.quiet {
            eprintln!("warning: {}", msg.as_ref());
        }
    }

    fn progress(&self) -> Box<dyn Progress> {
        if self.quiet {
            Box::new(NoProgress)
        } else {
            Box::new(Bar(ProgressBar::hidden()))
        }
    }
}

/// indicatif rendering of library progress (hidden when stderr is not a terminal).
struct Bar(ProgressBar);

impl Progress for Bar {
    fn start(&self, stage: &str, total: u64) {
        self.0.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        self.0.reset();
        self.0.set_length(total);
        self.0.set_style(
            ProgressStyle::with_template("{prefix:>10} [{bar:40}] {pos}/{len} tiles, {elapsed} (ETA {eta})")
                .expect("valid template")
                .progress_chars("=> "),
        );
        self.0.set_prefix(stage.to_string());
    }
    fn inc(&self, n: u64) {
        self.0.inc(n);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

fn sign_mode(s: SignArg) -> SignMode {
    match s {
        SignArg::Auto => SignMode::Auto,
        SignArg::Pseudonormal => SignMode::PseudoNormal,
        SignArg::Winding => SignMode::Winding,
    }
}

fn codec(c: CodecArg) -> Codec {
    match c {
        CodecArg::None => Codec::None,
        CodecArg::Zip => Codec::Zip,
        CodecArg::Blosc => Codec::Blosc,
    }
}

fn builtin_params(s: &SolidArgs) -> BuiltinParams {
    BuiltinParams { alpha: s.alpha, fin_thickness: s.fin_thickness }
}

/// Picks the lattice for `source`, padded so the band fits.
fn grid_spec(source: &Source, sampling: &Sampling, half_width: f64) -> Result<GridSpec> {
    let b = source.bounds();
    let pad = half_width.ceil() as i32 + 1;
    let longest = b.size().max_element();
    if !(longest > 0.0 && longest.is_finite()) {
        bail!("the input has an empty or infinite bounding box");
    }
    // The voxel size is checked before the lattice is made from it.
    let h = match (sampling.resolution, sampling.voxel_size) {
        (Some(n), None) => {
            if n < 2 {
                bail!("--resolution must be at least 2");
            }
            longest / n as f64
        }
        (None, Some(h)) => {
            if !(h > 0.0 && h.is_finite()) {
                bail!("--voxel-size must be a positive, finite voxel size, got {h}");
            }
            if longest / h < 2.0 {
                bail!("--voxel-size {h} gives fewer than 2 voxels along the input's longest side ({longest})");
            }
            h
        }
        _ => unreachable!("clap enforces exactly one of --resolution and --voxel-size"),
    };
    // Every value is an f32 (distances up to the half-width, and world
    // positions in the files' metadata and the MA points).
    let reach = b.min.abs().max(b.max.abs()).max_element() + f64::from(pad) * h;
    if !(reach < f64::from(f32::MAX) / 4.0 && longest < f64::from(f32::MAX) / 4.0) {
        bail!("the input's coordinates (up to {reach:e}) are too large for the f32 values of a VDB grid");
    }
    if !(h * h * h >= MIN_VOXEL_DETERMINANT) {
        bail!(
            "voxel size {h:e} is below {:.4e}, the smallest a VDB transform holds (h³ must be at least {MIN_VOXEL_DETERMINANT:e}): scale the input up",
            MIN_VOXEL_DETERMINANT.cbrt()
        );
    }
    // Index coordinates must stay well inside i32 (tile arithmetic adds spans).
    let limit = (1i64 << 30) as f64;
    if (b.min.abs().max(b.max.abs()).max_element() / h) > limit {
        bail!("voxel size {h} is too small for this input: index coordinates overflow");
    }
    let spec = match sampling.resolution {
        Some(n) => GridSpec::with_resolution(b, n, pad),
        None => GridSpec::with_voxel_size(b, h, pad),
    };
    Ok(spec)
}

/// A grid with the uniform transform of voxel size `h` and our version in its metadata.
fn grid(name: &str, class: GridClass, tree: Tree, h: f64, mut metadata: Vec<(String, MetaValue)>) -> Grid {
    metadata.push(("medzone_version".into(), MetaValue::String(env!("CARGO_PKG_VERSION").into())));
    Grid { name: name.to_string(), class, transform: Transform::uniform(h), tree, metadata }
}

fn sdf(ui: &Ui, a: &SdfArgs) -> Result<()> {
    if !(a.half_width >= 1.0 && a.half_width <= 64.0) {
        bail!("--half-width must be between 1 and 64 voxels, got {}", a.half_width);
    }
    prepare_outputs(ui, &[planned("-o", &a.output)], &a.input)?;
    let t0 = Instant::now();
    let opts = InputOptions { sign: sign_mode(a.sign), builtin: builtin_params(&a.solid) };
    let source = Source::open(&a.input, &opts)?;
    for w in source.warnings() {
        ui.warn(w);
    }
    let spec = grid_spec(&source, &a.sampling, a.half_width)?;
    let t1 = Instant::now();
    let progress = ui.progress();
    let (tree, stats) = source.level_set(&spec, a.half_width, progress.as_ref());
    if !VoxelSet::any_strictly_inside(&tree, medzone::distance::inside_floor(spec.voxel_size)) {
        return Err(empty_solid(&source, &spec));
    }
    let t2 = Instant::now();
    let mut meta = source.metadata();
    meta.push(("medzone_half_width".into(), MetaValue::Double(a.half_width)));
    let grid = grid("df", GridClass::LevelSet, tree, spec.voxel_size, meta);
    vdb::write_file(&a.output, &[&grid], &WriteOptions { codec: codec(a.codec), ..WriteOptions::default() })
        .with_context(|| format!("writing {}", a.output.display()))?;
    let t3 = Instant::now();
    let secs = (t2 - t1).as_secs_f64();
    ui.say(format!(
        "wrote {}: grid df, voxel size {:.6}, {} active voxels in {} leaves; read {:.2}s, distance {:.2}s ({:.1} M active voxels/s), write {:.2}s",
        a.output.display(),
        spec.voxel_size,
        stats.active_voxels,
        stats.leaves,
        (t1 - t0).as_secs_f64(),
        secs,
        stats.active_voxels as f64 / secs.max(1e-9) / 1e6,
        (t3 - t2).as_secs_f64(),
    ));
    Ok(())
}

fn write_mesh(ui: &Ui, input: &str, output: &Path, resolution: u32, (noise, seed): (f64, u64), solid: &SolidArgs) -> Result<()> {
    if !(noise >= 0.0 && noise.is_finite()) {
        bail!("--noise must be a non-negative number, got {noise}");
    }
    let Some(name) = input.strip_prefix(BUILTIN_PREFIX) else {
        bail!("`medzone mesh` takes builtin:NAME, got {input:?}");
    };
    if resolution < 4 {
        bail!("--resolution must be at least 4");
    }
    prepare_outputs(ui, &[planned("-o", output)], input)?;
    let s = builtin::builtin(name, &builtin_params(solid))?;
    let b = s.bounds();
    let cell = b.size().max_element() / resolution as f64;
    let f = |p| s.sdf(p);
    let mut m = mesh::polygonize(&f, b, cell);
    if noise > 0.0 {
        mesh::perturb_along_normals(&mut m, noise, seed);
    }
    mesh::write_stl(&m, output)?;
    ui.say(format!("wrote {}: {} triangles, {} vertices", output.display(), m.triangles.len(), m.vertices.len()));
    Ok(())
}

/// A metadata value as text, as `vdb_print -m` shows it.
fn meta_text(v: &MetaValue) -> String {
    match v {
        MetaValue::String(s) => s.clone(),
        MetaValue::Bool(b) => b.to_string(),
        MetaValue::Int32(i) => i.to_string(),
        MetaValue::Int64(i) => i.to_string(),
        MetaValue::Float(f) => f.to_string(),
        MetaValue::Double(d) => d.to_string(),
        MetaValue::Vec3i(a) => format!("{a:?}"),
        MetaValue::Vec3s(a) => format!("{a:?}"),
        MetaValue::Vec3d(a) => format!("{a:?}"),
        MetaValue::Other { bytes, .. } => format!("<{} bytes>", bytes.len()),
    }
}

fn inspect(file: &Path) -> Result<()> {
    let f = vdb::read_file(file).with_context(|| format!("reading {}", file.display()))?;
    println!(
        "{}: VDB file format {}, library {}.{}, {} grid(s)",
        file.display(),
        f.file_version,
        f.library_version.0,
        f.library_version.1,
        f.grids.len()
    );
    for (k, v) in &f.metadata {
        println!("  file metadata {k} ({}) = {}", v.type_name(), meta_text(v));
    }
    for g in &f.grids {
        let i = &g.info;
        let class = i.class.map_or("(none)", |c| c.as_str());
        println!("grid {:?}: {} class {}, {} map, voxel size {:?}", i.name, i.type_name, class, i.transform.map, i.transform.scale);
        match &g.tree {
            None => println!("  tree: value type not decoded"),
            Some(t) => {
                println!("  background {}, {} leaves, {} active voxels", t.background, t.leaf_count(), t.active_voxel_count());
                match (t.active_bbox(), t.active_value_range()) {
                    (Some((lo, hi)), Some((vmin, vmax))) => {
                        let w = |c: [i32; 3]| {
                            let s = i.transform.scale;
                            let o = i.transform.translation;
                            [c[0] as f64 * s[0] + o[0], c[1] as f64 * s[1] + o[1], c[2] as f64 * s[2] + o[2]]
                        };
                        println!("  index bbox {lo:?} .. {hi:?}, world bbox {:?} .. {:?}", w(lo), w(hi));
                        println!("  active values {vmin} .. {vmax}");
                    }
                    _ => println!("  no active values"),
                }
            }
        }
        for (k, v) in &i.metadata {
            println!("  {k} ({}) = {}", v.type_name(), meta_text(v));
        }
    }
    Ok(())
}

/// Parses `0.5`, `0.2,0.5,0.8` or `start:stop:step` into ascending, distinct γ in [0, 1].
fn parse_gammas(spec: &str) -> Result<Vec<f64>> {
    let num = |t: &str| -> Result<f64> {
        t.trim().parse::<f64>().with_context(|| format!("--gamma: {t:?} is not a number"))
    };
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

/// `dir/name.vdb` → `dir/name_0001.vdb` for the i-th (1-based) file of a family.
fn numbered(output: &Path, i: usize) -> PathBuf {
    let stem = output.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = output.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "vdb".into());
    output.with_file_name(format!("{stem}_{i:04}.{ext}"))
}

fn zone_config(z: &ZoneArgs) -> Result<ZoneConfig> {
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

/// Every parameter of DESIGN §2.5, for the grid metadata.
fn zone_metadata(cfg: &ZoneConfig, gamma: f64) -> Vec<(String, MetaValue)> {
    let mut m = vec![
        ("medzone_ma_method".to_string(), MetaValue::String(cfg.ma.name().into())),
        (
            match cfg.ma {
                MaMethod::Feature { .. } => "medzone_lambda".to_string(),
                MaMethod::Laplacian { .. } => "medzone_laplacian_threshold".to_string(),
            },
            MetaValue::Double(cfg.ma.parameter()),
        ),
        ("medzone_lambda_growth".into(), MetaValue::Double(cfg.ma.growth())),
        ("medzone_noise".into(), MetaValue::Double(cfg.ma.noise())),
        ("medzone_thin".into(), MetaValue::String(cfg.thinning.name().into())),
        ("medzone_dfker".into(), MetaValue::String(cfg.dfker.name().into())),
        ("medzone_gamma".into(), MetaValue::Double(gamma)),
        ("medzone_tau".into(), MetaValue::Double(cfg.tau)),
        ("medzone_sigma_rule".into(), MetaValue::String(cfg.sigma_rule.name().into())),
        ("medzone_regularize".into(), MetaValue::Bool(cfg.regularize)),
    ];
    if let DfkerMode::Mixed { k } = cfg.dfker {
        m.push(("medzone_k".into(), MetaValue::Double(k)));
    }
    m
}

/// A zone's repairs and topology checks, for the grid metadata.
fn zone_figures(s: &ZoneSummary) -> Vec<(String, MetaValue)> {
    let int = |v: u64| MetaValue::Int64(v.min(i64::MAX as u64) as i64);
    vec![
        ("medzone_repair_cavity_voxels".into(), int(s.repairs.cavity_voxels)),
        ("medzone_repair_tunnel_voxels".into(), int(s.repairs.tunnel_voxels)),
        ("medzone_repair_joint_voxels".into(), int(s.repairs.joint_voxels)),
        ("medzone_repair_joints_left".into(), int(s.repairs.joints_left)),
        ("medzone_betti_matches_domain".into(), MetaValue::Bool(s.betti_matches_domain)),
        ("medzone_mesh_shells".into(), int(s.mesh.shells)),
        ("medzone_mesh_euler".into(), MetaValue::Int64(s.mesh.euler)),
    ]
}

#[derive(serde::Serialize)]
struct ZoneReport {
    output: String,
    #[serde(flatten)]
    summary: ZoneSummary,
}

#[derive(serde::Serialize)]
struct RunReport {
    medzone_version: &'static str,
    input: String,
    voxel_size: f64,
    grid_min: [i32; 3],
    grid_max: [i32; 3],
    half_width: f64,
    ma_method: &'static str,
    ma_parameter: f64,
    /// Declared boundary noise ε of the feature rule, voxels.
    ma_lambda_growth: f64,
    ma_noise: f64,
    thinning: &'static str,
    marked_voxels: usize,
    stage_seconds: std::collections::BTreeMap<String, f64>,
    total_seconds: f64,
    peak_rss_bytes: Option<u64>,
    /// `--memory-limit` in bytes (`None` for no limit).
    memory_limit_bytes: Option<u64>,
    /// Peak resident set size sampled during each stage (every 20 ms).
    stage_peak_rss_bytes: std::collections::BTreeMap<String, u64>,
    /// Bytes written to scratch files.
    scratch_bytes: ScratchReport,
    df_active_voxels: u64,
    domain_voxels: u64,
    domain_betti: topology::Betti,
    /// OpenVDB's mesh of the `df` grid: where it has critical cells the
    /// solid is thinner than the lattice shows, and a mesher may separate
    /// it there.
    domain_mesh: topology::MeshTopology,
    ma_points: usize,
    /// How many closest-feature searches the medial stage's refinement made
    /// against a dense run (`None` when the stages came from the cache).
    refinement: Option<RefinementReport>,
    /// Against the closed-form medial axis, for builtins that have one.
    ma_accuracy: Option<medzone::reference::MaAccuracy>,
    /// The stage cache, when `--cache` was given.
    cache: Option<CacheReport>,
    zones: Vec<ZoneReport>,
}

/// The medial stage's refinement against a dense computation.
#[derive(serde::Serialize)]
struct RefinementReport {
    /// Closest-feature searches a dense run makes: every Ω voxel of each
    /// computed medial tile and its one-voxel halo.
    dense_searches: u64,
    /// Searches this run made: one per coarse cell tested, one per voxel
    /// of the cells refined to single voxels.
    searches: u64,
    /// `searches / dense_searches`.
    fraction: f64,
    /// Coarse cells tested (8³, and the 4³ cells of those refined).
    cells: u64,
    /// Cells evaluated through their few closest features, not searched.
    coherent_cells: u64,
}

/// Bytes a run wrote to its scratch files.
#[derive(serde::Serialize)]
struct ScratchReport {
    /// DF of Ω for thinning (gone after it).
    depth: u64,
    /// The solid's level set (kept to the end, written into every file).
    level_set: u64,
    /// The largest zone's level set (each goes when its file is written).
    largest_zone: u64,
    /// The `ma` grid (kept to the end, written into every file).
    ma: u64,
    /// The MA's points (kept to the end, for the `ma` grid, the kernel
    /// index, `--ma-points` and the report).
    ma_points: u64,
    /// The MA's kernel index (kept to the end; each γ's kernels, 8 bytes a
    /// node and 8 a point more, 16 with `--kernel-grid`, go with the zone).
    kernel_index: u64,
}

/// What the stage cache did in a run.
#[derive(serde::Serialize)]
struct CacheReport {
    /// The entry's directory.
    entry: String,
    /// Whether the shared stages were read from it.
    hit: bool,
    /// The stages skipped because of the hit.
    skipped_stages: Vec<String>,
    /// Why an entry found was not used (failed check), if so.
    rejected: Option<String>,
    /// Distance-stage tiles (128³) resumed from a killed run's checkpoint.
    resumed_distance_tiles: u64,
    /// Medial-stage tiles resumed from a killed run's checkpoint.
    resumed_medial_tiles: u64,
    /// Checkpointed tiles (and thinning snapshot records) that failed their
    /// check and were computed again.
    rejected_medial_tiles: u64,
    /// Whether thinning resumed from a killed run's snapshot.
    resumed_thinning: bool,
    /// γ values whose output an earlier run had finished (kept, not recomputed).
    resumed_zones: u64,
    /// Tiles of the zones' kernel search taken from the checkpoints of an
    /// earlier, killed run.
    resumed_zone_tiles: u64,
}

/// The error for a solid with no voxel inside: there is nothing to write.
fn empty_solid(source: &Source, spec: &GridSpec) -> anyhow::Error {
    anyhow::anyhow!(
        "the solid is empty: no voxel of the lattice (voxel size {}) lies inside {}; a mesh that encloses no volume (open or flat) has none, \
         and a part thinner than a voxel needs a finer --resolution",
        spec.voxel_size,
        source.label()
    )
}

/// The cache key of a run: the input's content and every parameter the
/// shared stages depend on.
fn cache_key(c: &SdfArgs, spec: &GridSpec, cfg: &ZoneConfig) -> Result<medzone::cache::CacheKey> {
    let mut k = medzone::cache::CacheKey::new();
    if let Some(name) = c.input.strip_prefix("builtin:") {
        k.push("input", format!("builtin:{name}"));
        k.push("alpha", c.solid.alpha);
        k.push("fin_thickness", c.solid.fin_thickness);
    } else {
        let hash = medzone::cache::file_hash(Path::new(&c.input)).with_context(|| format!("reading {}", c.input))?;
        k.push("input_xxh3", hash);
    }
    k.push("voxel_size", format!("{:?}", spec.voxel_size));
    k.push("grid", format!("{:?}..{:?}", spec.min, spec.max));
    k.push("half_width", c.half_width);
    k.push("sign", format!("{:?}", sign_mode(c.sign)));
    k.push("ma", cfg.ma.name());
    k.push("ma_parameter", cfg.ma.parameter());
    k.push("ma_lambda_growth", cfg.ma.growth());
    k.push("ma_noise", cfg.ma.noise());
    k.push("thinning", cfg.thinning.name());
    Ok(k)
}

/// The lock, or a warning that this run goes on without one (a file system
/// without `flock`): runs sharing the entry are then not kept apart.
fn lock_or_warn(
    ui: &Ui,
    what: &str,
    lock: Result<medzone::cache::EntryLock, medzone::store::StoreError>,
) -> Option<medzone::cache::EntryLock> {
    lock.map_err(|e| ui.warn(format!("could not lock {what} ({e}); runs sharing it are not kept apart"))).ok()
}

/// The shared stages: from the cache when it holds them, else computed
/// (and stored when a cache is given).
fn prepare_cached(
    ui: &Ui,
    a: &RunArgs,
    source: &Source,
    spec: GridSpec,
    cfg: &ZoneConfig,
    progress: &dyn Progress,
    cache: Option<&medzone::cache::StageCache>,
    scratch: &Path,
) -> Result<(pipeline::Prepared, Option<CacheReport>)> {
    let c = &a.common;
    let spill_context = || format!("using a scratch file in {}", scratch.display());
    let Some(cache) = cache else {
        let mut prep = pipeline::prepare_resumable(source, spec, c.half_width, cfg.ma, cfg.thinning, !a.no_refine, progress, None, Some(scratch))
            .with_context(spill_context)?;
        prep.release_depth();
        return Ok((prep, None));
    };
    let entry = cache.dir().display().to_string();
    let t = Instant::now();
    let rejected = match cache.load() {
        medzone::cache::Lookup::Hit(cached) => {
            let mut prep = pipeline::Prepared::from_cached(*cached, spec, c.half_width, t.elapsed().as_secs_f64(), Some(scratch))
                .with_context(spill_context)?;
            let spill = Arc::new(Spill::create_in(scratch).with_context(spill_context)?);
            prep.level_set.spill(&spill).with_context(spill_context)?;
            medzone::memory::release_free();
            let skipped: Vec<String> = ["distance", "domain_topology", "medial_axis", "thinning"].map(String::from).to_vec();
            ui.say(format!("cache hit: {entry} (skipped {})", skipped.join(", ")));
            let report = CacheReport {
                entry,
                hit: true,
                skipped_stages: skipped,
                rejected: None,
                resumed_distance_tiles: 0,
                resumed_medial_tiles: 0,
                rejected_medial_tiles: 0,
                resumed_thinning: false,
                resumed_zones: 0,
                resumed_zone_tiles: 0,
            };
            return Ok((prep, Some(report)));
        }
        medzone::cache::Lookup::Miss => None,
        medzone::cache::Lookup::Corrupt(why) => {
            ui.warn(format!("cache entry {entry} is damaged and will be recomputed: {why}"));
            cache.remove().with_context(|| format!("removing the damaged cache entry {entry}"))?;
            Some(why)
        }
    };
    let checkpoint = match cache.checkpoint() {
        Ok(k) => Some(opened(k).with_snapshot_interval(std::time::Duration::from_secs_f64(a.snapshot_interval))),
        Err(e) => {
            ui.warn(format!("no resume checkpoints for this run: {e}"));
            None
        }
    };
    let k = checkpoint.as_ref().map(|k| k as &dyn TileCheckpoint);
    let mut prep = pipeline::prepare_resumable(source, spec, c.half_width, cfg.ma, cfg.thinning, !a.no_refine, progress, k, Some(scratch))
        .with_context(spill_context)?;
    prep.release_depth();
    if prep.resumed_tiles > 0 {
        ui.say(format!("resumed {} medial-axis tiles of an earlier run", prep.resumed_tiles));
    }
    let resumed_distance_tiles = checkpoint.as_ref().map_or(0, |k| k.resumed_distance_tiles());
    if resumed_distance_tiles > 0 {
        ui.say(format!("resumed {resumed_distance_tiles} distance tiles of an earlier run"));
    }
    let resumed_thinning = checkpoint.as_ref().is_some_and(|k| k.resumed_thinning());
    if resumed_thinning {
        ui.say("resumed thinning from a snapshot of an earlier run");
    }
    let rejected_tiles = checkpoint.as_ref().map_or(0, |k| k.rejected());
    if rejected_tiles > 0 {
        ui.warn(format!("{rejected_tiles} checkpointed tiles were damaged and were computed again"));
    }
    cache
        .save(
            prep.level_set.as_ref(),
            prep.sdf_stats,
            prep.domain_betti,
            prep.marked_voxels,
            &prep.ma.view().with_context(spill_context)?,
            &prep.timings,
        )
        .with_context(|| format!("writing the cache entry {entry}"))?;
    if let Some(k) = checkpoint {
        finished(k);
    }
    let report = CacheReport {
        entry,
        hit: false,
        skipped_stages: Vec::new(),
        rejected,
        resumed_distance_tiles,
        resumed_medial_tiles: prep.resumed_tiles,
        rejected_medial_tiles: rejected_tiles,
        resumed_thinning,
        resumed_zones: 0,
        resumed_zone_tiles: 0,
    };
    Ok((prep, Some(report)))
}

/// Writes one family member: `mz` (and `mz_kernel`) of this γ beside the
/// shared `df` grid (the level set, its leaves streamed back from the
/// spill) and `ma` grid, which are built once per run and only get this
/// γ's metadata.
fn write_zone_file(
    path: &Path,
    h: f64,
    z: pipeline::ZoneResult,
    df: TreeRef<'_>,
    ma: TreeRef<'_>,
    meta: Vec<(String, MetaValue)>,
    codec_: Codec,
) -> Result<()> {
    // The zone's voxel set is not written: it goes before the file is.
    let pipeline::ZoneResult { level_set, kernel, set, .. } = z;
    drop(set);
    medzone::memory::release_free();
    let mut meta = meta;
    meta.push(("medzone_version".to_string(), MetaValue::String(env!("CARGO_PKG_VERSION").into())));
    let transform = Transform::uniform(h);
    let view = |name, class, values| GridView { name, class, transform: &transform, values, metadata: &meta };
    let mut views = vec![
        view("mz", GridClass::LevelSet, level_set.as_ref()),
        view("df", GridClass::LevelSet, df),
        view("ma", GridClass::Unknown, ma),
    ];
    if let Some(k) = &kernel {
        views.push(view("mz_kernel", GridClass::FogVolume, k.as_ref()));
    }
    vdb::write_views(path, &views, &WriteOptions { codec: codec_, ..WriteOptions::default() })
        .with_context(|| format!("writing {}", path.display()))
}

fn run_family(ui: &Ui, a: &RunArgs) -> Result<()> {
    let t0 = Instant::now();
    let c = &a.common;
    if !(c.half_width >= 1.0 && c.half_width <= 64.0) {
        bail!("--half-width must be between 1 and 64 voxels, got {}", c.half_width);
    }
    if !(a.snapshot_interval >= 0.0 && a.snapshot_interval <= 1e9) {
        bail!("--snapshot-interval must be a number of seconds ≥ 0, got {}", a.snapshot_interval);
    }
    let gammas = parse_gammas(&a.zone.gamma)?;
    let cfg = zone_config(&a.zone)?;
    let paths: Vec<PathBuf> = (0..gammas.len()).map(|i| if gammas.len() == 1 { c.output.clone() } else { numbered(&c.output, i + 1) }).collect();
    let mut outputs: Vec<Planned> = if gammas.len() == 1 {
        vec![planned("-o", &c.output)]
    } else {
        paths.iter().zip(&gammas).map(|(p, g)| Planned { label: format!("{} (the file of γ {g})", p.display()), path: p.clone() }).collect()
    };
    outputs.extend(a.report.iter().map(|r| planned("--report", r)));
    outputs.extend(a.ma_points.iter().map(|m| planned("--ma-points", m)));
    prepare_outputs(ui, &outputs, &c.input)?;
    let opts = InputOptions { sign: sign_mode(c.sign), builtin: builtin_params(&c.solid) };
    let source = Source::open(&c.input, &opts)?;
    for w in source.warnings() {
        ui.warn(w);
    }
    let spec = grid_spec(&source, &c.sampling, c.half_width)?;
    let progress = ui.progress();
    // Scratch file for the level set's leaves, beside the output (a disk
    // the output must fit on anyway; unlinked at once, so nothing is left
    // behind even by a killed run).
    let out_dir = medzone::output::folder_of(&c.output).to_path_buf();
    let stage_cache = match &a.cache {
        Some(root) => {
            let cache = medzone::cache::StageCache::new(root, cache_key(c, &spec, &cfg)?);
            cache.check_writable().with_context(|| format!("the cache folder {} is not writable", root.display()))?;
            Some(cache)
        }
        None => None,
    };
    // Another run sharing the cache entry finishes its shared stages (and
    // stores them) before this one reads the entry.
    let entry_lock = stage_cache.as_ref().and_then(|k| {
        let entry = k.dir().display().to_string();
        lock_or_warn(ui, &entry, k.lock(|| ui.say(format!("waiting for another run using the cache entry {entry}"))))
    });
    let (prep, mut cache_report) =
        prepare_cached(ui, a, &source, spec, &cfg, progress.as_ref(), stage_cache.as_ref(), &out_dir)?;
    drop(entry_lock);
    // Ω holds the voxels ≤ 0; a solid with volume has some strictly inside,
    // and so an MA point of positive DF.
    let has_volume = !prep.domain.is_empty() && prep.ma.view().with_context(|| format!("reading the medial axis from its scratch file in {}", out_dir.display()))?.iter().any(|p| p.df > 0.0);
    if !has_volume {
        return Err(empty_solid(&source, &spec));
    }
    let zone_records = stage_cache.as_ref().map(|k| k.zone_records());
    // Everything besides the shared stages' key that a family member's bytes depend on.
    let zone_params = format!("{cfg:?}\ncodec = {:?}", codec(c.codec));
    ui.say(format!(
        "{}: {} voxels in Ω, Betti {}, {} medial-axis points ({} rule)",
        source.label(),
        prep.domain.len(),
        prep.domain_betti,
        prep.ma.len(),
        cfg.ma.name()
    ));
    if prep.domain_mesh.critical_cells > 0 {
        ui.warn(format!(
            "the solid is thinner than the lattice shows in {} cells (voxels touching only at an edge or a corner): a mesher (Blender, Houdini) may separate it there",
            prep.domain_mesh.critical_cells
        ));
    }
    let mut base_meta = source.metadata();
    base_meta.push(("medzone_half_width".into(), MetaValue::Double(c.half_width)));
    let h = spec.voxel_size;
    // The `ma` grid goes to its own scratch file: its leaves (8³ each,
    // mostly empty around a thin axis) would sit in memory through every
    // zone.
    let ma_spill = Arc::new(Spill::create_in(&out_dir).with_context(|| format!("creating a scratch file in {}", out_dir.display()))?);
    let ma_grid = TreeData::Spilled(
        pipeline::ma_tree_spilled(&prep, &ma_spill)
            .with_context(|| format!("writing the medial axis to the scratch file {}", ma_spill.path().display()))?,
    );
    medzone::memory::release_free();
    let mut zones = Vec::new();
    let mut stage_seconds: std::collections::BTreeMap<String, f64> = prep.timings.iter().cloned().collect();
    let mut stage_peak_rss_bytes: std::collections::BTreeMap<String, u64> = prep.stage_peaks.iter().cloned().collect();
    let mut zone_secs = 0.0;
    let mut write_secs = 0.0;
    let (mut zone_peak, mut write_peak) = (0, medzone::memory::take_stage_peak());
    let mut zone_scratch = 0;
    for (i, &g) in gammas.iter().enumerate() {
        let path = paths[i].clone();
        // Held until this γ is written and recorded: a run computing the
        // same γ of the same entry waits, then finds it recorded when it
        // writes the same file.
        let _gamma_lock = zone_records.as_ref().and_then(|r| {
            let what = format!("γ {g:.3} of the cache entry");
            lock_or_warn(ui, &what, r.lock(g, &zone_params, || ui.say(format!("γ {g:.3}: waiting for another run computing it"))))
        });
        let recorded = match zone_records.as_ref().map(|r| r.lookup::<ZoneSummary>(g, &zone_params, &path)) {
            Some(medzone::cache::ZoneLookup::Done(summary)) => Some(summary),
            Some(medzone::cache::ZoneLookup::Damaged(why)) => {
                ui.warn(format!("γ {g}: the cache's record of {} is damaged and the γ will be recomputed: {why}", path.display()));
                None
            }
            _ => None,
        };
        if let Some(summary) = recorded {
            ui.say(format!("γ {g:.3}: {} (finished by an earlier run, kept)", path.display()));
            if let Some(r) = cache_report.as_mut() {
                r.resumed_zones += 1;
            }
            zones.push(ZoneReport { output: path.display().to_string(), summary });
            continue;
        }
        let tz = Instant::now();
        medzone::memory::set_stage("zones");
        // A scratch file per zone, gone with it once its file is written.
        let zone_spill = Arc::new(Spill::create_in(&out_dir).with_context(|| format!("creating a scratch file in {}", out_dir.display()))?);
        // With a cache the kernel search keeps its finished tiles, so a
        // killed run started again takes them instead of searching again.
        let checkpoint = zone_records.as_ref().and_then(|r| match r.checkpoint(g, &zone_params) {
            Ok(k) => Some(opened(k)),
            Err(e) => {
                ui.warn(format!("γ {g}: no resume checkpoints for its kernel search: {e}"));
                None
            }
        });
        let z = pipeline::zone_spilled(&prep, g, &cfg, progress.as_ref(), Some(&zone_spill), checkpoint.as_ref().map(|k| k as &dyn TileCheckpoint))
            .with_context(|| format!("writing the zone's leaves to the scratch file {}", zone_spill.path().display()))?;
        if let Some(k) = &checkpoint {
            k.flush();
            let (resumed, rejected) = (k.resumed_zone_tiles(), k.rejected());
            if resumed > 0 {
                ui.say(format!("γ {g:.3}: resumed {resumed} kernel-search tiles of an earlier run"));
            }
            if rejected > 0 {
                ui.warn(format!("γ {g}: {rejected} checkpointed kernel-search tiles were damaged and were computed again"));
            }
            if let Some(r) = cache_report.as_mut() {
                r.resumed_zone_tiles += resumed;
            }
        }
        zone_scratch = zone_scratch.max(zone_spill.len());
        zone_secs += tz.elapsed().as_secs_f64();
        zone_peak = zone_peak.max(medzone::memory::take_stage_peak());
        let summary = z.summary.clone();
        let tw = Instant::now();
        let mut meta = base_meta.clone();
        meta.extend(zone_metadata(&cfg, g));
        meta.extend(zone_figures(&summary));
        medzone::memory::set_stage("writing");
        write_zone_file(&path, h, z, prep.level_set.as_ref(), ma_grid.as_ref(), meta, codec(c.codec))?;
        medzone::memory::release_free();
        if let Some(r) = &zone_records {
            r.store(g, &zone_params, &path, &summary).with_context(|| format!("recording {} in the cache", path.display()))?;
        }
        if let Some(k) = checkpoint {
            finished(k);
        }
        write_secs += tw.elapsed().as_secs_f64();
        write_peak = write_peak.max(medzone::memory::take_stage_peak());
        let flag = if summary.betti_matches_domain { "" } else { "  <-- Betti differs from the domain" };
        let r = &summary.repairs;
        ui.say(format!(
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
            ui.warn(format!(
                "γ {g}: {} cells where zone voxels touch only at an edge or a corner could not be joined with voxels of Ω; a mesher may separate them there",
                r.joints_left
            ));
        }
        if summary.ma_outside_mz > 0 || summary.mz_outside_domain > 0 {
            ui.warn(format!(
                "γ {g}: containment violated: {} MA voxels outside the zone, {} zone voxels outside Ω",
                summary.ma_outside_mz, summary.mz_outside_domain
            ));
        }
        zones.push(ZoneReport { output: path.display().to_string(), summary });
    }
    let ma_context = || format!("reading the medial axis from its scratch file in {}", out_dir.display());
    if let Some(ply) = &a.ma_points {
        let ma = prep.ma.view().with_context(ma_context)?;
        let extra: Vec<(String, Vec<f64>)> = gammas
            .iter()
            .enumerate()
            .map(|(i, &g)| (format!("dfker_{}", i + 1), medzone::zone::kernel_widths(&ma, prep.spec.voxel_size, g, cfg.dfker, cfg.regularize)))
            .collect();
        let mut comments = vec![format!("medzone {} medial axis of {}", env!("CARGO_PKG_VERSION"), source.label())];
        comments.push(format!("voxel_size {}", spec.voxel_size));
        comments.extend(gammas.iter().enumerate().map(|(i, g)| format!("dfker_{} gamma {g}", i + 1)));
        medzone::medial::points::write_ply(ply, &ma, prep.spec.voxel_size, &extra, &comments).with_context(|| format!("writing {}", ply.display()))?;
        ui.say(format!("wrote {}: {} medial-axis points", ply.display(), prep.ma.len()));
    }
    stage_seconds.insert("zones".into(), zone_secs);
    stage_seconds.insert("write".into(), write_secs);
    stage_peak_rss_bytes.insert("zones".into(), zone_peak);
    stage_peak_rss_bytes.insert("write".into(), write_peak.max(medzone::memory::take_stage_peak()));
    if let Some(r) = &a.report {
        let report = RunReport {
            medzone_version: env!("CARGO_PKG_VERSION"),
            input: source.label(),
            voxel_size: spec.voxel_size,
            grid_min: spec.min,
            grid_max: spec.max,
            half_width: c.half_width,
            ma_method: cfg.ma.name(),
            ma_parameter: cfg.ma.parameter(),
            ma_lambda_growth: cfg.ma.growth(),
            ma_noise: cfg.ma.noise(),
            thinning: cfg.thinning.name(),
            marked_voxels: prep.marked_voxels,
            stage_seconds,
            total_seconds: t0.elapsed().as_secs_f64(),
            peak_rss_bytes: medzone::memory::peak_rss(),
            memory_limit_bytes: medzone::memory::limit(),
            stage_peak_rss_bytes,
            scratch_bytes: ScratchReport {
                depth: prep.depth_scratch_bytes,
                level_set: match &prep.level_set {
                    TreeData::Spilled(t) => t.spilled_bytes(),
                    TreeData::Memory(_) => 0,
                },
                largest_zone: zone_scratch,
                ma: ma_spill.len(),
                ma_points: prep.ma.scratch_bytes(),
                kernel_index: prep.kernel_index.get().map_or(0, |i| i.scratch_bytes()),
            },
            df_active_voxels: prep.sdf_stats.active_voxels,
            domain_voxels: prep.domain.len(),
            domain_betti: prep.domain_betti,
            domain_mesh: prep.domain_mesh,
            ma_points: prep.ma.len(),
            refinement: (!prep.from_cache).then(|| {
                let r = prep.refinement;
                RefinementReport {
                    dense_searches: r.voxels,
                    searches: r.searches,
                    fraction: if r.voxels > 0 { r.searches as f64 / r.voxels as f64 } else { 0.0 },
                    cells: r.cells,
                    coherent_cells: r.coherent_cells,
                }
            }),
            ma_accuracy: match (&source, cfg.ma) {
                (Source::Builtin { name, .. }, MaMethod::Feature { lambda, .. }) => {
                    let positions = prep.ma_positions().with_context(ma_context)?;
                    medzone::reference::accuracy(name, &positions, spec.voxel_size, lambda)
                }
                _ => None,
            },
            cache: cache_report,
            zones,
        };
        let text = serde_json::to_string_pretty(&report)?;
        write_atomic(r, text.as_bytes())?;
    }
    Ok(())
}

/// Writes `bytes` to `path` through a temporary file and a rename.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    medzone::output::write_with(path, |f| f.write_all(bytes)).with_context(|| format!("writing {}", path.display()))
}

fn print_topology(file: &Path, grid: &str) -> Result<()> {
    let f = vdb::read_file(file).with_context(|| format!("reading {}", file.display()))?;
    let names: Vec<&str> = f.grids.iter().map(|g| g.info.name.as_str()).collect();
    let Some(g) = f.grids.iter().find(|g| g.info.name == grid) else {
        bail!("{}: no grid named {grid:?} (grids: {})", file.display(), names.join(", "));
    };
    let Some(tree) = &g.tree else {
        bail!("{}: grid {grid:?} has a value type medzone does not decode ({})", file.display(), g.info.type_name);
    };
    let limit = topology_block_limit();
    let (set, what) = if g.info.class == Some(GridClass::LevelSet) {
        (VoxelSet::inside_of_checked(tree, limit), "inside voxels")
    } else {
        (VoxelSet::active_of_checked(tree, limit), "active voxels")
    };
    let set = set.map_err(|e| anyhow::anyhow!("{}: grid {grid:?}: {e}", file.display()))?;
    let b = topology::betti(&set);
    println!("{grid}: {} {what}; Betti b0 = {} (components), b1 = {} (tunnels), b2 = {} (cavities)", set.len(), b.b0, b.b1, b.b2);
    println!("(26-connectivity for the set, 6-connectivity for its complement)");
    Ok(())
}

/// The most 8³ blocks the box of a set may hold for `topology`: its
/// cavity pass keeps about 16 bytes per block of the box, so as many as
/// the memory budget allows, and never more than its 32-bit indices reach.
fn topology_block_limit() -> u64 {
    let indexable = u64::from(u32::MAX / 2 - 1);
    medzone::memory::limit().map_or(indexable, |bytes| (bytes / 16).min(indexable))
}

fn demo(ui: &Ui, output: &Path) -> Result<()> {
    let args = RunArgs {
        common: SdfArgs {
            input: format!("{BUILTIN_PREFIX}soccer-ball"),
            output: output.to_path_buf(),
            sampling: Sampling { resolution: Some(96), voxel_size: None },
            half_width: 3.0,
            sign: SignArg::Auto,
            solid: SolidArgs { alpha: 1.0, fin_thickness: BuiltinParams::default().fin_thickness },
            codec: CodecArg::Blosc,
        },
        zone: ZoneArgs {
            ma: MaArg::Feature,
            lambda: MaMethod::DEFAULT_LAMBDA,
            lambda_growth: MaMethod::DEFAULT_LAMBDA_GROWTH,
            noise: 0.0,
            laplacian_threshold: MaMethod::DEFAULT_LAPLACIAN_THRESHOLD,
            thin: ThinArg::Full,
            dfker: DfkerArg::Mixed,
            k: 2.0,
            gamma: "0.1:1:0.1".into(),
            tau: 0.01,
            sigma_rule: SigmaArg::Exact,
            regularize: false,
            kernel_grid: false,
        },
        report: None,
        ma_points: None,
        cache: None,
        snapshot_interval: 300.0,
        no_refine: false,
    };
    run_family(ui, &args)?;
    let first = numbered(output, 1);
    let shown = std::fs::canonicalize(&first).unwrap_or(first);
    ui.say(format!(
        "\nThe medial-zone family of builtin:soccer-ball, γ = 0.1 … 1.0, from medial axis to solid:\n  {}  (and _0002 … _0010)\n\n\
         Blender: File > Import > OpenVDB, pick the first file with 'Sequence' detection on (the default),\n\
         choose grid `mz`; add a Volume to Mesh modifier (threshold 0) and press play to step through γ.\n\
         Houdini: a File SOP on {}_$F4.vdb, then Convert VDB to polygons; scrub the timeline.\n\
         Grids in each file: mz (the zone), df (the solid), ma (the medial axis, value DF).",
        shown.display(),
        output.with_extension("").display()
    ));
    Ok(())
}
