//! Progress reporting, defined by the library and rendered by the binary
//! (with indicatif) or ignored ([`NoProgress`]). Stages report per tile,
//! never per voxel.

/// Receives progress of long-running stages.
pub trait Progress: Sync {
    /// A stage starts with `total` units of work (tiles, grids, ...).
    fn start(&self, stage: &str, total: u64);
    /// `n` more units are done.
    fn inc(&self, n: u64);
    /// The current stage is finished.
    fn finish(&self);
}

/// Discards all progress.
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&self, _: &str, _: u64) {}
    fn inc(&self, _: u64) {}
    fn finish(&self) {}
}

/// Receives what a whole run ([`crate::pipeline::run_family`]) has to say:
/// the progress of its stages, the lines of its account (what it wrote,
/// what it resumed or found in the cache) and its warnings. The binary
/// prints the lines on standard output, the warnings on standard error.
pub trait Observer: Sync {
    /// Where the stages report their progress.
    fn progress(&self) -> &dyn Progress;
    /// One line of the run's account.
    fn say(&self, line: &str);
    /// One warning (without a `warning:` prefix).
    fn warn(&self, line: &str);
}

/// Discards all progress and every line.
impl Observer for NoProgress {
    fn progress(&self) -> &dyn Progress {
        self
    }
    fn say(&self, _: &str) {}
    fn warn(&self, _: &str) {}
}
