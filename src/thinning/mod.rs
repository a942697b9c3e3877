//! Distance-ordered homotopic thinning (Pudney 1998, "Distance-ordered
//! homotopic thinning: a skeletonization algorithm for 3D digital images",
//! CVIU 72(3)) with anchors, under (26, 6) topology: the set uses
//! 26-adjacency, its complement 6-adjacency, as in [`crate::topology`].
//!
//! **Thinning.** [`thin`] starts from `X = domain` and deletes simple voxels
//! in order of increasing distance value `df` (ties broken by coordinate,
//! lexicographic, so the output is deterministic), never deleting an anchor.
//! A voxel that is not simple when it is popped is queued again when one of
//! its 26-neighbours is deleted (only border voxels, with a 6-neighbour
//! outside `X`, are queued: a simple voxel always has one). Every deletion
//! is of a simple point, so the result is homotopy-equivalent to the domain:
//! same [`crate::topology::betti`], by construction. When the queue empties
//! every remaining voxel that is not an anchor is non-simple.
//!
//! **Shards.** With [`ThinOptions::shard`], a domain wider than one shard
//! along some axis runs the first phase shard by shard, on four grids
//! shifted by a quarter shard, each shard keeping its frozen border
//! (`shards`, DESIGN §2.2): the order of deletion is global only within a
//! shard, the result a fixed point of the whole set with the domain's
//! topology. The second phase then runs in one global order over the
//! first phase's result. A sharded run takes no snapshots.
//!
//! [`Protect`] selects what survives:
//! - [`Protect::Anchors`]: one phase; the result contains every anchor that
//!   lies in the domain (anchors outside the domain are ignored) plus the
//!   "connectors" needed to keep the topology.
//! - [`Protect::AnchorsAndEnds`]: after that phase a second one thins the
//!   result itself, anchors included, in the same distance order: any voxel
//!   may now be deleted when simple, except curve end points (voxels with
//!   exactly one 26-neighbour in `X`). This makes a thick anchor set (such as
//!   the tube that the feature criterion marks around a curve-like medial
//!   axis) one voxel thin and still keeps the topology (only simple points
//!   are deleted), but anchors are no longer guaranteed to survive. Only
//!   curve ends are protected: a sheet-like part with a free rim is simple
//!   along its rim and is eroded from it, so sheets shrink to curves or
//!   points. Use it where the axis is curve-like.
//! - [`Protect::AnchorsEndsAndSurfaces`] (an addition beyond Pudney's rules):
//!   the second phase also freezes, permanently, every voxel that is ever
//!   seen to be a surface-interior point (`T̄6 ≥ 2`, a "2-isthmus" in
//!   Bertrand & Couprie's terms: the complement is locally split into two
//!   sides) — at the start of the phase and whenever a 26-neighbour is
//!   deleted. Thick sheets thin to one-voxel sheets and a one-voxel sheet
//!   loses at most the one-voxel rim it had when the phase began; curves
//!   thin as with `AnchorsAndEnds`. Thin ribbons that form transiently while
//!   a thick tube is peeled may be frozen into small surface patches.

mod pages;
pub mod prune;
mod schedule;
mod shards;
pub mod simple;
mod snapshot;

#[cfg(test)]
mod tests;

use std::sync::atomic::Ordering::Relaxed;

use rayon::prelude::*;

use crate::tiles::Snapshots;
use crate::tree::{BitMask, LEAF_DIM};
use crate::voxelset::VoxelSet;

use self::pages::{Grid, Layer, PAGE};
use self::schedule::Mode;
use self::simple::topological_numbers;
use self::snapshot::{Snapshot, Snapshotter};

/// What thinning keeps (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Protect {
    /// Only anchors are kept: the anchored thinning of the domain.
    Anchors,
    /// Anchored thinning, then a second phase that thins the anchors too,
    /// keeping curve end points (one 26-neighbour) only.
    AnchorsAndEnds,
    /// As `AnchorsAndEnds`, and the second phase also freezes every voxel
    /// ever seen as a surface-interior point (`T̄6 ≥ 2`), so sheets survive.
    AnchorsEndsAndSurfaces,
}

impl Protect {
    /// The mode of the second phase, if there is one.
    fn second_phase(self) -> Option<Mode> {
        match self {
            Protect::Anchors => None,
            Protect::AnchorsAndEnds => Some(Mode::Ends),
            Protect::AnchorsEndsAndSurfaces => Some(Mode::EndsAndSurfaces),
        }
    }
}

/// The voxels of `domain` left in `g`'s set, block by block.
fn read_back(g: &Grid, domain: &VoxelSet) -> VoxelSet {
    let mut set = VoxelSet::new();
    for (o, b) in domain.blocks() {
        set.insert_block(o, &g.read_block(o, b));
    }
    set
}

/// Counters from one [`thin`] run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ThinStats {
    /// Voxels of the domain.
    pub domain: u64,
    /// Anchors inside the domain.
    pub anchors: u64,
    /// Voxels deleted in the first phase (never anchors).
    pub deleted: u64,
    /// Voxels deleted in the second phase (anchors or connectors).
    pub deleted_second: u64,
    /// Voxels frozen as surface points in the second phase
    /// ([`Protect::AnchorsEndsAndSurfaces`] only).
    pub frozen: u64,
    /// Voxels in the result.
    pub kept: u64,
    /// Voxels in the result that are not anchors.
    pub connectors: u64,
    /// Heap pops (simple-point tests on popped voxels), both phases.
    pub pops: u64,
    /// Most bit pages (16³ voxels) allocated at once.
    pub peak_pages: u64,
    /// Most bytes of bit pages and their layers allocated at once.
    pub peak_page_bytes: u64,
}

/// The result of [`thin`].
#[derive(Clone, Debug, PartialEq)]
pub struct Thinned {
    /// The remaining voxels.
    pub set: VoxelSet,
    /// Counters.
    pub stats: ThinStats,
}

/// How [`thin`] runs: what it keeps, where it may freeze surface points,
/// its distance buckets and its snapshots.
#[derive(Clone, Copy)]
pub struct ThinOptions<'a> {
    /// What is kept (see [`Protect`] for the optional second phase).
    pub protect: Protect,
    /// Under [`Protect::AnchorsEndsAndSurfaces`], only voxels for which
    /// this holds may be frozen as surface points (the caller knows from
    /// geometry where the axis is sheet-like; see
    /// [`crate::medial::sheet::SheetTest`]); elsewhere a surface-interior
    /// point is thinned like any other voxel, which keeps the transient
    /// ribbons of a thick tube from freezing. `None`: everywhere.
    pub sheet: Option<&'a (dyn Fn([i32; 3]) -> bool + Sync)>,
    /// Width of the distance buckets of the parallel schedule (units of
    /// `df`): the order of deletion is by increasing `df` across buckets
    /// and by tile within one (see the module docs). The pipeline uses a
    /// quarter voxel: wider buckets depart further from the sequential
    /// order, and can grow twigs on curve ends that it does not make.
    pub step: f32,
    /// Where the state is snapshotted between distance buckets (every
    /// [`Snapshots::interval`]) and, when they hold a snapshot of a run on
    /// the same domain box and bucket width, resumed from. The state at a
    /// bucket boundary is the whole state (bits, heaps, counters), so the
    /// result is the one an uninterrupted run gives (tested). The caller
    /// must pass the same inputs as the run that wrote the snapshot (the
    /// stage cache keys them).
    pub snapshots: Option<&'a dyn Snapshots>,
    /// Edge of the shards (voxels, a multiple of 4 from 8 up, so that the
    /// seams of the four passes never meet): a domain wider than
    /// this along some axis is thinned by shards on four shifted grids with
    /// frozen borders (`shards`, DESIGN §2.2), the order of deletion global
    /// only within a shard; a narrower one (and every domain with `None`)
    /// in one global order. Only a run in one global order takes or
    /// resumes from snapshots.
    pub shard: Option<u32>,
    /// Told the smallest queued distance `d` every few distance buckets
    /// of a run in one global order. The phase then reads `df` only at
    /// neighbours of voxels it deletes, at `d` or deeper, so a 1-Lipschitz
    /// `df` is not read below `d` less two voxels again in that phase: a
    /// reader that caches `df` may let those values go. A hint only: what
    /// it does never changes the result.
    pub front: Option<&'a (dyn Fn(f32) + Sync)>,
}

impl ThinOptions<'static> {
    /// `protect`, surface points frozen anywhere, buckets of 0.25, no
    /// snapshots.
    pub fn new(protect: Protect) -> Self {
        ThinOptions { protect, sheet: None, step: 0.25, snapshots: None, shard: None, front: None }
    }
}

/// Distance-ordered homotopic thinning of `domain`: deletes simple voxels in
/// order of increasing `df` (ties by coordinate), never an anchor (anchors
/// outside the domain are ignored), as `options` says. The result has the
/// Betti numbers of the domain.
pub fn thin(domain: &VoxelSet, anchors: &VoxelSet, df: &(dyn Fn([i32; 3]) -> f32 + Sync), options: &ThinOptions<'_>) -> Thinned {
    let ThinOptions { protect, sheet, step, snapshots, shard, front } = *options;
    let everywhere = |_: [i32; 3]| true;
    let sheet: &(dyn Fn([i32; 3]) -> bool + Sync) = sheet.unwrap_or(&everywhere);
    let Some((lo, hi)) = domain.bbox() else {
        return Thinned { set: VoxelSet::new(), stats: ThinStats::default() };
    };
    if let Some(size) = shard.filter(|&s| (0..3).any(|a| (hi[a] as i64 - lo[a] as i64) >= s as i64)) {
        assert!(size >= 8 && size % 4 == 0 && size <= 1 << 30, "shard edge {size} is not a multiple of 4 from 8 up");
        return shards::thin_sharded(domain, anchors, df, sheet, protect, step, size as i32);
    }
    let mut snap = snapshots.map(|s| Snapshotter { to: s, last: std::time::Instant::now() });
    let (mut g, mut stats, phase, heap) = match snapshots.and_then(|s| Snapshot::load(s, lo, hi, step)) {
        Some(r) => {
            snapshots.expect("loaded from it").resumed();
            r
        }
        None => {
            let mut g = Grid::new(lo, hi, step);
            let mut stats = ThinStats::default();
            let heap = initial_state(&mut g, &mut stats, domain, anchors, df);
            (g, stats, 1, heap)
        }
    };
    // The heap of the phase a snapshot was taken in.
    let mut heap = Some(heap);
    if phase == 1 {
        g.run(heap.take().expect("phase 1 heap"), df, sheet, Mode::Anchored, &mut stats, 1, snap.as_mut(), front);
    }
    // Phase 2: thin the anchors too (the anchor bits are not read again).
    if let Some(mode) = protect.second_phase() {
        let heap = if let Some(heap) = heap.take() {
            heap
        } else {
            g.drop_layer(Layer::Anchor);
            second_phase_queue(&g, &mut stats, df, sheet, mode)
        };
        g.run(heap, df, sheet, mode, &mut stats, 2, snap.as_mut(), front);
    }

    let set = read_back(&g, domain);
    stats.kept = set.len();
    stats.connectors = set.difference(anchors).len();
    stats.peak_pages = g.peak.load(Relaxed) as u64;
    stats.peak_page_bytes = g.peak_bytes.load(Relaxed) as u64;
    Thinned { set, stats }
}

/// Loads the domain and the anchors into a new grid and queues the first
/// phase's border voxels; returns their heap keys, one list per tile.
fn initial_state(g: &mut Grid, stats: &mut ThinStats, domain: &VoxelSet, anchors: &VoxelSet, df: &(dyn Fn([i32; 3]) -> f32 + Sync)) -> Vec<Vec<u64>> {
    load(g, stats, domain, anchors);
    // Phase 1: anchored thinning. Keys go straight to their tile's heap
    // (one list of Ω's whole border at a time would be held twice). A full
    // block whose six face neighbours are full has no border voxel. The
    // blocks are looked at in parallel, a chunk at a time in block order,
    // and their keys pushed in that order: the lists do not depend on the
    // threads.
    let mut heap = g.tile_lists();
    let g: &Grid = g;
    let mut blocks = domain.blocks().peekable();
    let mut chunk = Vec::with_capacity(QUEUE_CHUNK);
    while blocks.peek().is_some() {
        chunk.clear();
        chunk.extend(blocks.by_ref().take(QUEUE_CHUNK));
        let keys: Vec<Vec<(usize, u64)>> = chunk
            .par_iter()
            .map(|&(o, b)| {
                let d = LEAF_DIM;
                if b.is_full()
                    && [[d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0], [0, 0, d], [0, 0, -d]]
                        .iter()
                        .all(|s| domain.block([o[0] + s[0], o[1] + s[1], o[2] + s[2]]).is_full())
                {
                    return Vec::new();
                }
                b.iter_ones()
                    .filter_map(|n| {
                        let c = crate::tree::leaf_voxel(o, n);
                        let i = g.index(c);
                        (!g.get(Layer::Anchor, i) && g.is_border(i)).then(|| g.queued_key(i, df(c)))
                    })
                    .collect()
            })
            .collect();
        for (t, k) in keys.into_iter().flatten() {
            heap[t].push(k);
        }
    }
    heap
}

/// Blocks of Ω looked at together for the first phase's queue.
const QUEUE_CHUNK: usize = 4096;

/// The start of the second phase on a grid holding its set: under
/// [`Mode::EndsAndSurfaces`] every surface-interior point (where `sheet`
/// allows) is frozen; the other border voxels are queued.
/// Returns their heap keys, one list per tile.
///
/// The pages that still hold voxels are visited in parallel: whether a
/// voxel is frozen or queued reads `X` only, which nothing here changes,
/// and each list is in page order, so the lists are the same whatever the
/// threads.
fn second_phase_queue(
    g: &Grid,
    stats: &mut ThinStats,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
    mode: Mode,
) -> Vec<Vec<u64>> {
    let per_page: Vec<(Vec<(usize, u64)>, u64)> = g
        .pages_with_x()
        .par_iter()
        .map_init(Vec::new, |voxels, &p| {
            g.x_in_page(p, voxels);
            let (mut keys, mut frozen) = (Vec::new(), 0);
            for &i in voxels.iter() {
                let c = g.coord(i);
                if mode == Mode::EndsAndSurfaces && topological_numbers(g.neighbourhood(i)).1 >= 2 && sheet(c) {
                    g.set(Layer::Frozen, i, true);
                    frozen += 1;
                } else if g.is_border(i) {
                    keys.push(g.queued_key(i, df(c)));
                }
            }
            (keys, frozen)
        })
        .collect();
    let mut heap = g.tile_lists();
    for (keys, frozen) in per_page {
        stats.frozen += frozen;
        for (t, k) in keys {
            heap[t].push(k);
        }
    }
    heap
}

/// Loads the domain and the anchors (those in the domain) into a new grid,
/// counting both into `stats`.
fn load(g: &mut Grid, stats: &mut ThinStats, domain: &VoxelSet, anchors: &VoxelSet) {
    // Pages wholly in the domain and free of anchors stay unallocated, as
    // full pages.
    let mut full_blocks = vec![0u8; g.pages.len()];
    for (o, b) in domain.blocks() {
        full_blocks[g.block_place(o).0] += b.is_full() as u8;
    }
    for (o, b) in anchors.blocks() {
        let d = domain.block(o);
        let mut m = BitMask::<8>::new();
        for w in 0..8 {
            m.words[w] = b.words[w] & d.words[w];
        }
        if m.is_empty() {
            continue;
        }
        full_blocks[g.block_place(o).0] = 0;
        stats.anchors += g.load_block(Layer::Anchor, o, &m) as u64;
    }
    let per_page = (PAGE / LEAF_DIM as usize).pow(3) as u8;
    for (f, &n) in g.full.iter_mut().zip(&full_blocks) {
        *f.get_mut() = n == per_page;
    }
    for (o, b) in domain.blocks() {
        stats.domain += if full_blocks[g.block_place(o).0] == per_page { b.count_ones() as u64 } else { g.load_block(Layer::X, o, b) as u64 };
    }
    drop(full_blocks);
}
