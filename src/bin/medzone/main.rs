//! The `medzone` command line: argument parsing, progress rendering and
//! exit codes over the library (each command in its own file; a family
//! run is one call, [`medzone::pipeline::run_family`]). Exit codes:
//! 0 success, 2 error (one `error:` line on stderr, argument errors too),
//! 3 over `--memory-limit`, [`EXIT_CLOSED_PIPE`] when a command writing
//! files found its standard output or error closed; SIGINT, SIGTERM and
//! SIGHUP end it by that signal once its temporary files are removed.

// `println!` and `eprintln!` in this binary are these: a line to standard
// output or error whose failure ends the program cleanly (`print_line`)
// instead of panicking, e.g. when a pipe's reader (`| head`) has gone.
macro_rules! println {
    ($($arg:tt)*) => { crate::print_line(false, format_args!($($arg)*)) };
}
macro_rules! eprintln {
    ($($arg:tt)*) => { crate::print_line(true, format_args!($($arg)*)) };
}

mod cli;
mod demo;
mod inspect;
mod mesh;
mod plan;
mod preview;
mod run;
mod sdf;

use std::io::Write;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

use medzone::pipeline::family::KeptCheckpoint;
use medzone::pipeline::FamilyError;
use medzone::progress::{NoProgress, Observer, Progress};

use cli::{Cli, Command};

fn main() -> ExitCode {
    // First, before any thread starts: the signal mask is inherited.
    if let Err(e) = medzone::output::end_on_signals(report_signal) {
        eprintln!("warning: SIGINT and SIGTERM will not remove temporary files: {e}");
    }
    // A third-party parser's panic is the input's error line, nothing more.
    let report_panic = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !medzone::mesh::in_guarded_parser() {
            report_panic(info);
        }
    }));
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            return match cli::StatusCli::try_parse() {
                Ok(cli::StatusCli { command: cli::StatusCommand::Plan { status }, .. }) => match plan::status(&status) {
                    Ok(()) => ExitCode::SUCCESS,
                    Err(e) => {
                        let _ = writeln!(std::io::stderr(), "error: {}", error_chain(&e));
                        ExitCode::from(2)
                    }
                },
                Err(_) => argument_error(&e),
            }
        }
    };
    let result = run(cli);
    // A stop signal that came as the work ended ends the process by it.
    medzone::output::hold_if_stopping();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let kept = e.downcast_ref::<FamilyError>().map_or_else(String::new, |f| kept_checkpoints(&f.kept));
            let _ = writeln!(std::io::stderr(), "error: {}{kept}", error_chain(&e));
            ExitCode::from(2)
        }
    }
}

/// What the error line adds about the resume checkpoints a failed run
/// left on disk: `; kept N bytes in DIR for resuming …`, or nothing.
fn kept_checkpoints(kept: &[KeptCheckpoint]) -> String {
    if kept.is_empty() {
        return String::new();
    }
    let each: Vec<String> = kept.iter().map(|k| format!("{} bytes in {}", k.bytes, k.dir.display())).collect();
    format!("; kept {} for resuming (a run started again takes its finished tiles; removing it is safe)", each.join(" and "))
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

/// Whether this command writes files (set before its outputs are checked).
static WRITES_FILES: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Notes that this command writes files (a closed pipe then exits with
/// [`EXIT_CLOSED_PIPE`]).
fn writes_files() {
    WRITES_FILES.store(true, std::sync::atomic::Ordering::Relaxed);
}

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

/// Exit status of a run stopped by `--memory-limit`.
const EXIT_MEMORY_LIMIT: i32 = 3;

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
    let ui = Ui::new(cli.quiet);
    if let Some(n) = cli.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let cap = (THREADS_PER_CORE * cores).max(MIN_THREAD_CAP);
        if n > cap {
            ui.warn(&format!("--threads {n} is more than {THREADS_PER_CORE} per core ({cores} cores); using {cap}"));
        }
        rayon::ThreadPoolBuilder::new().num_threads(n.min(cap)).build_global().context("setting up the thread pool")?;
    }
    match cli.command {
        Command::Sdf(args) => sdf::sdf(&ui, &args),
        Command::Run(args) => run::run(&ui, &args),
        Command::Plan(args) => plan::plan(&ui, &args),
        Command::Task { dir, phase, index } => plan::task(&ui, &dir, phase.phase(), index),
        Command::Slurm(args) => plan::slurm(&ui, &args),
        Command::K8s(args) => plan::k8s(&args),
        Command::Topology { file, grid } => inspect::topology(&file, &grid),
        Command::Inspect { file } => inspect::inspect(&file),
        Command::Mesh { input, output, resolution, noise, seed, solid } => mesh::write_mesh(&ui, &input, &output, resolution, (noise, seed), &solid),
        Command::Builtins => {
            for b in medzone::builtin::catalog() {
                println!("{:<14} betti {:?}  {}", b.name, b.betti, b.description);
            }
            Ok(())
        }
        Command::Preview(args) => preview::preview(&ui, &args),
        Command::Demo { output } => demo::demo(&ui, &output),
    }
}

/// Terminal output: progress bars and messages, silenced by `--quiet`.
struct Ui {
    quiet: bool,
    progress: Box<dyn Progress>,
}

impl Ui {
    fn new(quiet: bool) -> Self {
        let progress: Box<dyn Progress> = if quiet { Box::new(NoProgress) } else { Box::new(Bar(ProgressBar::hidden())) };
        Ui { quiet, progress }
    }
}

impl Observer for Ui {
    fn progress(&self) -> &dyn Progress {
        self.progress.as_ref()
    }

    fn say(&self, line: &str) {
        if !self.quiet {
            println!("{line}");
        }
    }

    fn warn(&self, line: &str) {
        if !self.quiet {
            eprintln!("warning: {line}");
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
            ProgressStyle::with_template("{prefix:>10} [{bar:40}] {pos}/{len} tiles, {elapsed} (ETA {eta})").expect("valid template").progress_chars("=> "),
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
