//! What a run keeps so that, killed part-way, it resumes: the finished
//! tiles of its tiled stages ([`TileCheckpoint`], one [`TileKind`] per
//! stage) and numbered snapshots of a stage that is not tiled
//! ([`Snapshots`]). The stage cache implements both
//! ([`crate::cache::Checkpoint`]); a stage sees only these traits, and
//! [`resume_or_compute`] is the one place a tile is taken from a checkpoint
//! or computed and kept.

use crate::tree::Coord;

/// The stage a kept tile belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TileKind {
    /// A 128³ lower node of the level set ([`crate::distance`]).
    Distance,
    /// A 64³ tile of the medial stage ([`crate::medial`]).
    Medial,
    /// A 128³ lower node of one γ's zone level set, found by the kernel
    /// search ([`crate::zone`]).
    Zone,
}

impl TileKind {
    /// The stage's name on a progress bar.
    pub fn label(self) -> &'static str {
        match self {
            TileKind::Distance => "distance",
            TileKind::Medial => "medial axis",
            TileKind::Zone => "zone",
        }
    }
}

/// Where finished tiles are kept while a stage runs, so that a run killed
/// part-way resumes from them. A tile is a list of `u32` words, kept by
/// its kind and origin.
pub trait TileCheckpoint: Sync {
    /// The words of the finished tile of `kind` at `tile`, if kept and intact.
    fn load(&self, kind: TileKind, tile: Coord) -> Option<Vec<u32>>;
    /// Keeps a finished tile (best effort: a failure only loses the resume).
    fn save(&self, kind: TileKind, tile: Coord, words: &[u32]);
    /// Where a stage that is not tiled (thinning) keeps its snapshots, if
    /// anywhere.
    fn snapshots(&self) -> Option<&dyn Snapshots> {
        None
    }
    /// Counts a tile of `kind` taken from the checkpoint (its words read
    /// back into a tile).
    fn note_resumed(&self, kind: TileKind) {
        let _ = kind;
    }
    /// Counts a kept tile whose words passed their checksum but did not
    /// read back into a tile; it is computed again.
    fn note_unreadable(&self) {}
    /// Makes every tile kept so far survive a kill (best effort; called at
    /// the end of a stage).
    fn flush(&self) {}
}

/// Where a stage keeps snapshots of its state, so that a run killed
/// part-way resumes from the last one. A snapshot is a list of records of
/// `u32` words, numbered from 0; writing one is best effort (a failure only
/// loses the resume).
pub trait Snapshots: Sync {
    /// Stage time between two snapshots.
    fn interval(&self) -> std::time::Duration;
    /// Record `i` of the last complete snapshot, if there is one and the
    /// record is intact.
    fn record(&self, i: u32) -> Option<Vec<u32>>;
    /// Starts a new snapshot; the last complete one stays until
    /// [`Snapshots::finish`]. False when it cannot be written.
    fn begin(&self) -> bool;
    /// Writes record `i` of the snapshot begun.
    fn put(&self, i: u32, words: &[u32]) -> bool;
    /// Completes the snapshot begun: it replaces the last one.
    fn finish(&self) -> bool;
    /// Told that a run resumed from the last snapshot.
    fn resumed(&self);
}

/// The tile of `kind` at `tile`: the one `checkpoint` holds, when its words
/// `read` back into a tile (counted with [`TileCheckpoint::note_resumed`]),
/// or else `compute`'s, which is then kept there as its `words`. A kept
/// tile that does not read back is counted
/// ([`TileCheckpoint::note_unreadable`]) and computed again. Also tells
/// whether the tile was taken from the checkpoint.
pub fn resume_or_compute<T>(
    checkpoint: Option<&dyn TileCheckpoint>,
    kind: TileKind,
    tile: Coord,
    read: impl FnOnce(&[u32]) -> Option<T>,
    compute: impl FnOnce() -> T,
    words: impl FnOnce(&T) -> Vec<u32>,
) -> (T, bool) {
    let Some(k) = checkpoint else { return (compute(), false) };
    match k.load(kind, tile).map(|w| read(&w)) {
        Some(Some(kept)) => {
            k.note_resumed(kind);
            return (kept, true);
        }
        Some(None) => k.note_unreadable(),
        None => {}
    }
    let t = compute();
    k.save(kind, tile, &words(&t));
    (t, false)
}
