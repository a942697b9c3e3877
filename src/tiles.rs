//! How a tiled stage runs, and what a run keeps so that, killed part-way,
//! it resumes.
//!
//! [`run`] is the one tile driver: it computes a stage's tiles in
//! parallel (or takes them from a checkpoint), hands each finished tile to
//! a [`TileSink`] and ticks the progress once per tile. A sink decides
//! where the tiles wait until the stage assembles them: [`InMemory`] keeps
//! them as they are, [`ToSpill`] writes a lower node's leaves to a spill
//! file ([`crate::store::Spill`]) as soon as it is finished; a
//! [`LowerSink`] also assembles its nodes into the one tree type
//! [`TreeData`]. [`Storage`] is what a stage's caller chooses: a spill
//! file, a checkpoint, both or neither.
//!
//! A checkpoint keeps the finished tiles of the tiled stages
//! ([`TileCheckpoint`], one [`TileKind`] per stage, a tile's words given by
//! the stage's [`TileFormat`]) and numbered snapshots of a stage that is
//! not tiled ([`Snapshots`]). The stage cache implements both
//! ([`crate::cache::Checkpoint`]); a stage sees only these traits, and
//! [`resume_or_compute`] is the one place a tile is taken from a checkpoint
//! or computed and kept.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use rayon::prelude::*;

use crate::progress::Progress;
use crate::store::{HollowLower, Spill, SpilledTree, StoreError, TreeData};
use crate::tree::{Coord, LowerNode, Tree};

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
    /// Whether this process computes the tile of `kind` at `position` in
    /// its stage's list; one that does not is left out of the stage's
    /// result (a task of a plan computing its share of the tiles, whose
    /// stage then ends there).
    fn computes(&self, kind: TileKind, position: usize) -> bool {
        let _ = (kind, position);
        true
    }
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

/// Where a stage keeps what it computes: its lower nodes' leaves in a
/// `spill` file as each tile is finished (else in memory), and its
/// finished tiles in a `checkpoint` (and the tiles kept there by an
/// earlier, killed run taken from it).
#[derive(Clone, Copy, Default)]
pub struct Storage<'a> {
    /// The spill file of the stage's output, if any.
    pub spill: Option<&'a Arc<Spill>>,
    /// The checkpoint of the stage's tiles, if any.
    pub checkpoint: Option<&'a dyn TileCheckpoint>,
}

impl<'a> Storage<'a> {
    /// Everything in memory, nothing kept to resume.
    pub const MEMORY: Storage<'static> = Storage { spill: None, checkpoint: None };

    /// In memory, finished tiles kept in `checkpoint`.
    pub fn resumable(checkpoint: Option<&'a dyn TileCheckpoint>) -> Self {
        Storage { spill: None, checkpoint }
    }

    /// Leaves written to `spill`, finished tiles kept in `checkpoint`.
    pub fn spilled(spill: &'a Arc<Spill>, checkpoint: Option<&'a dyn TileCheckpoint>) -> Self {
        Storage { spill: Some(spill), checkpoint }
    }
}

/// How a stage's tiles are kept in a checkpoint: the stage's kind, a
/// tile's words, and the tile those words read back into (`None` when they
/// do not).
pub trait TileFormat<T>: Sync {
    /// The stage, on the progress bar and in the checkpoint.
    fn kind(&self) -> TileKind;
    /// The words a checkpoint keeps for `tile`.
    fn words(&self, tile: &T) -> Vec<u32>;
    /// The inverse of [`TileFormat::words`] for the tile at `origin`.
    fn read(&self, origin: Coord, words: &[u32]) -> Option<T>;
}

/// Where a stage's finished tiles wait until it assembles them. `keep` is
/// called once per tile, from the thread that finished it.
pub trait TileSink<T>: Sync {
    /// What a tile becomes in the sink.
    type Kept: Send;
    /// Takes the finished tile at `origin`. Fails only when writing it does.
    fn keep(&self, origin: Coord, tile: T) -> Result<Self::Kept, StoreError>;
}

/// A sink of lower nodes that assembles what it kept into a tree.
pub trait LowerSink: TileSink<LowerNode> {
    /// The tree of `lowers` and the root tiles `tiles` (origin, value,
    /// active), as [`Tree::from_lowers`].
    fn tree(&self, background: f32, lowers: Vec<Self::Kept>, tiles: &[(Coord, f32, bool)]) -> TreeData;
}

/// Keeps every tile in memory as it is.
pub struct InMemory;

impl<T: Send> TileSink<T> for InMemory {
    type Kept = T;
    fn keep(&self, _origin: Coord, tile: T) -> Result<T, StoreError> {
        Ok(tile)
    }
}

impl LowerSink for InMemory {
    fn tree(&self, background: f32, lowers: Vec<LowerNode>, tiles: &[(Coord, f32, bool)]) -> TreeData {
        TreeData::Memory(Tree::from_lowers(background, lowers, tiles))
    }
}

/// Writes every lower node's leaves to a spill file as soon as the node is
/// finished ([`HollowLower`]); the tree it assembles is a [`SpilledTree`].
pub struct ToSpill<'a>(pub &'a Arc<Spill>);

impl TileSink<LowerNode> for ToSpill<'_> {
    type Kept = HollowLower;
    fn keep(&self, _origin: Coord, node: LowerNode) -> Result<HollowLower, StoreError> {
        HollowLower::new(node, self.0)
    }
}

impl LowerSink for ToSpill<'_> {
    fn tree(&self, background: f32, lowers: Vec<HollowLower>, tiles: &[(Coord, f32, bool)]) -> TreeData {
        TreeData::Spilled(SpilledTree::from_hollow(background, lowers, tiles, self.0.clone()))
    }
}

/// What [`run`] gives: every tile as its sink kept it, in the order of the
/// tiles given, and how many were taken from the checkpoint.
pub struct Ran<K> {
    /// The tiles' origins and what the sink made of them.
    pub tiles: Vec<(Coord, K)>,
    /// Tiles taken from the checkpoint instead of computed.
    pub resumed: u64,
}

/// Runs a tiled stage: every tile of `tiles` (those of this process's
/// share, [`TileCheckpoint::computes`]), in parallel, is taken from
/// `resume` when it holds it in `format`, or else computed by `compute`
/// (and kept there), then handed to `sink`; `progress` shows the stage by
/// [`TileKind::label`] and ticks once per tile. Fails when the sink does.
pub fn run<T: Send, S: TileSink<T>>(
    format: &dyn TileFormat<T>,
    tiles: &[Coord],
    compute: impl Fn(Coord) -> T + Sync,
    sink: &S,
    resume: Option<&dyn TileCheckpoint>,
    progress: &dyn Progress,
) -> Result<Ran<S::Kept>, StoreError> {
    let kind = format.kind();
    let share: Vec<Coord> = match resume {
        Some(k) => tiles.iter().enumerate().filter(|&(i, _)| k.computes(kind, i)).map(|(_, &o)| o).collect(),
        None => tiles.to_vec(),
    };
    progress.start(kind.label(), share.len() as u64);
    let resumed = AtomicU64::new(0);
    let tiles = share
        .par_iter()
        .map(|&o| {
            let read = |w: &[u32]| format.read(o, w);
            let (tile, kept) = resume_or_compute(resume, kind, o, read, || compute(o), |t| format.words(t));
            if kept {
                resumed.fetch_add(1, Ordering::Relaxed);
            }
            let kept = sink.keep(o, tile)?;
            progress.inc(1);
            Ok((o, kept))
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    progress.finish();
    Ok(Ran { tiles, resumed: resumed.into_inner() })
}
