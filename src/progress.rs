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
