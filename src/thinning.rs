//! Distance-ordered homotopic thinning (Pudney 1998, "Distance-ordered
//! homotopic thinning: a skeletonization algorithm for 3D digital images",
//! CVIU 72(3)) with anchors, under (26, 6) topology: the set uses
//! 26-adjacency, its complement 6-adjacency, as in [`crate::topology`].
//!
//! **Simple points.** A voxel `p` of `X` is simple when deleting it changes
//! no topology. [`is_simple`] uses the local characterisation of Bertrand &
//! Malandain (1994, "A new characterization of three-dimensional simple
//! points", Pattern Recognition Letters 15): `p` is simple iff `T26 = 1` and
//! `T̄6 = 1`, where `T26` is the number of 26-components of `X ∩ N26*(p)` and
//! `T̄6` the number of 6-components of `X̄ ∩ N18*(p)` (connectivity inside
//! `N18*(p)`) that contain a 6-neighbour of `p`. Both are counted by
//! bit-parallel flood fill on the 27-bit neighbourhood mask (a handful of
//! shift/mask rounds; no table, no allocation).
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
//!
//! **Memory.** The bits (in `X`, anchor, queued, frozen) live in pages of
//! 16³ voxels allocated on demand over the domain's bounding box padded by
//! one voxel: a page wholly inside the domain and free of anchors starts
//! unallocated, as a *full* page, and a page found empty after a round of
//! tiles is freed. Within a page only `X` is always there (512 bytes); the
//! other layers are allocated when a bit of them is set and freed when
//! found empty, and the anchor layer goes once the first phase is done. So
//! the bits cost about 1 KiB per page near the thinning front and per page
//! the result still crosses, not four bits per box voxel (a 256³ ball
//! peaks at under half of the pages it covers; tested).
//! Heaps hold 8-byte keys `(ordered df bits << 32) | index in the tile`,
//! in practice about the size of the front; the page directory is 9 bytes
//! per 16³ of the box. `df` is called once each time a voxel is queued.
//!
//! **Parallel schedule.** Deletions run per tile of 32³ voxels, in buckets
//! of distance one `step` wide (a quarter voxel), tiles of one of 8 colours (the parities of
//! the tile coordinates) at a time and in parallel; see `Grid::run`. Within
//! a bucket the order is by tile rather than strictly by distance, which is
//! the only difference from the sequential algorithm (with one tile they
//! coincide). The result depends on the schedule only, never on the rayon
//! pool's size or on hashing order (tested).

use std::collections::BinaryHeap;
use std::sync::atomic::Ordering::{AcqRel, Acquire, Relaxed};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize};
use std::sync::Mutex;

use rayon::prelude::*;

use crate::tiles::Snapshots;
use crate::tree::{BitMask, Coord, LEAF_DIM};
use crate::voxelset::VoxelSet;

// ---------------------------------------------------------------------------
// 27-bit neighbourhood masks: bit (dx+1)*9 + (dy+1)*3 + (dz+1).

/// All 27 bits.
const FULL27: u32 = (1 << 27) - 1;
/// The centre voxel.
const CENTRE: u32 = 1 << 13;

/// Positions whose base-3 digit at `stride` (1: z, 3: y, 9: x) equals `v`.
const fn digit_mask(stride: u32, v: u32) -> u32 {
    let mut m = 0;
    let mut i = 0;
    while i < 27 {
        if (i / stride) % 3 == v {
            m |= 1 << i;
        }
        i += 1;
    }
    m
}

const Z_LO: u32 = digit_mask(1, 0);
const Z_HI: u32 = digit_mask(1, 2);
const Y_LO: u32 = digit_mask(3, 0);
const Y_HI: u32 = digit_mask(3, 2);
const X_LO: u32 = digit_mask(9, 0);
const X_HI: u32 = digit_mask(9, 2);

/// The six face neighbours.
const N6: u32 = (1 << 4) | (1 << 10) | (1 << 12) | (1 << 14) | (1 << 16) | (1 << 22);

/// The eight corner neighbours.
const CORNERS: u32 = (1 << 0) | (1 << 2) | (1 << 6) | (1 << 8) | (1 << 18) | (1 << 20) | (1 << 24) | (1 << 26);

/// `N18*(p)`: faces and edges.
const N18_STAR: u32 = FULL27 & !CORNERS & !CENTRE;

/// `N26*(p)`.
const N26_STAR: u32 = FULL27 & !CENTRE;

/// `m` grown by one step of 26-adjacency inside the 3×3×3 cube (separable:
/// z, then y, then x).
#[inline(always)]
fn dilate26(m: u32) -> u32 {
    let m = m | ((m & !Z_HI) << 1) | ((m & !Z_LO) >> 1);
    let m = m | ((m & !Y_HI) << 3) | ((m & !Y_LO) >> 3);
    m | ((m & !X_HI) << 9) | ((m & !X_LO) >> 9)
}

/// `m` grown by one step of 6-adjacency inside the 3×3×3 cube.
#[inline(always)]
fn dilate6(m: u32) -> u32 {
    m | ((m & !Z_HI) << 1)
        | ((m & !Z_LO) >> 1)
        | ((m & !Y_HI) << 3)
        | ((m & !Y_LO) >> 3)
        | ((m & !X_HI) << 9)
        | ((m & !X_LO) >> 9)
}

/// The component of `set` containing `seed` (a subset of `set`).
#[inline(always)]
fn grow(seed: u32, set: u32, dilate: fn(u32) -> u32) -> u32 {
    let mut c = seed;
    loop {
        let n = dilate(c) & set;
        if n == c {
            return c;
        }
        c = n;
    }
}

/// Number of components of `set` (under `dilate`) that meet `seeds`.
#[inline]
fn count_components(set: u32, seeds: u32, dilate: fn(u32) -> u32) -> u32 {
    let mut left = seeds & set;
    let mut n = 0;
    while left != 0 {
        let c = grow(left & left.wrapping_neg(), set, dilate);
        left &= !c;
        n += 1;
    }
    n
}

/// The topological numbers `(T26, T̄6)` of the centre of a 27-bit
/// neighbourhood (bit `(dx+1)*9 + (dy+1)*3 + (dz+1)`, centre bit ignored):
/// `T26` = 26-components of `X ∩ N26*`, `T̄6` = 6-components of `X̄ ∩ N18*`
/// (connectivity inside `N18*`) that contain a face neighbour.
pub fn topological_numbers(neighbourhood: u32) -> (u32, u32) {
    let x = neighbourhood & N26_STAR;
    let y = !neighbourhood & N18_STAR;
    (count_components(x, x, dilate26), count_components(y, N6, dilate6))
}

/// Whether the centre of a 27-bit neighbourhood (bit index
/// `(dx+1)*9 + (dy+1)*3 + (dz+1)`, centre bit 13 ignored) is a simple point
/// for (26, 6) topology: `T26 = 1` and `T̄6 = 1`.
#[inline]
pub fn is_simple(neighbourhood: u32) -> bool {
    // T̄6 first: it rejects interior points (no face neighbour outside) at once.
    let y = !neighbourhood & N18_STAR;
    let six = y & N6;
    if six == 0 {
        return false;
    }
    let c = grow(six & six.wrapping_neg(), y, dilate6);
    if six & !c != 0 {
        return false;
    }
    let x = neighbourhood & N26_STAR;
    if x == 0 {
        return false;
    }
    grow(x & x.wrapping_neg(), x, dilate26) == x
}

/// Whether the centre of a neighbourhood ends a branch: one 26-neighbour,
/// or two that touch each other (a curve's end turning a corner).
#[inline]
fn is_branch_end(neighbourhood: u32) -> bool {
    let n = neighbourhood & N26_STAR;
    n.count_ones() == 1 || (n.count_ones() == 2 && grow(n & n.wrapping_neg(), n, dilate26) == n)
}

/// Whether the centre of a neighbourhood is a curve end point: exactly one
/// 26-neighbour in `X`.
#[inline]
pub fn is_end_point(neighbourhood: u32) -> bool {
    (neighbourhood & N26_STAR).count_ones() == 1
}

// ---------------------------------------------------------------------------
// Public API.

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

/// Counters from one [`thin_with_stats`] run.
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

/// The result of [`thin_with_stats`].
#[derive(Clone, Debug, PartialEq)]
pub struct Thinned {
    /// The remaining voxels.
    pub set: VoxelSet,
    /// Counters.
    pub stats: ThinStats,
}

/// Distance-ordered homotopic thinning of `domain`: deletes simple voxels in
/// order of increasing `df` (ties by coordinate), never an anchor (anchors
/// outside the domain are ignored); see [`Protect`] for the optional second
/// phase. The result has the Betti numbers of the domain.
pub fn thin(
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    protect: Protect,
) -> VoxelSet {
    thin_with_stats(domain, anchors, df, protect).set
}

/// [`thin`], with counters.
pub fn thin_with_stats(
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    protect: Protect,
) -> Thinned {
    thin_with_sheets(domain, anchors, df, protect, &|_| true, 0.25)
}

/// [`thin_with_stats`] where, under [`Protect::AnchorsEndsAndSurfaces`],
/// only voxels for which `sheet` holds may be frozen as surface points
/// (the caller knows from geometry where the axis is sheet-like; see
/// [`crate::medial::sheet::SheetTest`]). Elsewhere a surface-interior point is
/// thinned like any other voxel, which keeps the transient ribbons of a
/// thick tube from freezing. `step` is the width of the distance buckets
/// of the parallel schedule (units of `df`): the order of deletion is by
/// increasing `df` across buckets and by tile within one (see the module
/// docs). A quarter voxel: at one voxel, curve ends on the capsule's axis
/// at 192³ grew a 3-voxel diagonal twig that the sequential order does not
/// make; half a voxel was the widest bucket without it, and a quarter costs
/// 10 % more time on the soccer ball at 512³.
pub fn thin_with_sheets(
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    protect: Protect,
    sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
    step: f32,
) -> Thinned {
    thin_resumable(domain, anchors, df, protect, sheet, step, None)
}

/// [`thin_with_sheets`], snapshotting its state into `snapshots` between
/// distance buckets (every [`Snapshots::interval`]) and, when they hold
/// a snapshot of a run on the same domain box and bucket width, resuming
/// from it. The state at a bucket boundary is the whole state (bits,
/// heaps, counters), so the result is the one an uninterrupted run gives
/// (tested). The caller must pass the same inputs as the run that wrote
/// the snapshot (the stage cache keys them).
pub fn thin_resumable(
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    protect: Protect,
    sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
    step: f32,
    snapshots: Option<&dyn Snapshots>,
) -> Thinned {
    let Some((lo, hi)) = domain.bbox() else {
        return Thinned { set: VoxelSet::new(), stats: ThinStats::default() };
    };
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
        g.run(heap.take().expect("phase 1 heap"), df, sheet, Mode::Anchored, &mut stats, 1, snap.as_mut());
    }
    // Phase 2: thin the anchors too (the anchor bits are not read again).
    if protect != Protect::Anchors {
        let mode = if protect == Protect::AnchorsEndsAndSurfaces { Mode::EndsAndSurfaces } else { Mode::Ends };
        let heap = if let Some(heap) = heap.take() {
            heap
        } else {
            g.drop_layer(Layer::Anchor);
            let mut heap = g.tile_lists();
            for (o, b) in domain.blocks() {
                let left = g.read_block(o, b);
                for n in left.iter_ones() {
                    let c = crate::tree::leaf_voxel(o, n);
                    let i = g.index(c);
                    if mode == Mode::EndsAndSurfaces && topological_numbers(g.neighbourhood(i)).1 >= 2 && sheet(c) {
                        g.set(Layer::Frozen, i, true);
                        stats.frozen += 1;
                        continue;
                    }
                    if g.is_border(i) {
                        g.queue_initial(&mut heap, i, df(c));
                    }
                }
            }
            heap
        };
        g.run(heap, df, sheet, mode, &mut stats, 2, snap.as_mut());
    }

    // Read back, block by block of the domain.
    let mut set = VoxelSet::new();
    for (o, b) in domain.blocks() {
        let m = g.read_block(o, b);
        set.insert_block(o, &m);
        let a = anchors.block(o);
        for w in 0..8 {
            stats.kept += m.words[w].count_ones() as u64;
            stats.connectors += (m.words[w] & !a.words[w]).count_ones() as u64;
        }
    }
    stats.peak_pages = g.peak.load(Relaxed) as u64;
    stats.peak_page_bytes = g.peak_bytes.load(Relaxed) as u64;
    Thinned { set, stats }
}

/// Loads the domain and the anchors into a new grid and queues the first
/// phase's border voxels; returns their heap keys, one list per tile.
fn initial_state(
    g: &mut Grid,
    stats: &mut ThinStats,
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
) -> Vec<Vec<u64>> {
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
        stats.domain += if full_blocks[g.block_place(o).0] == per_page {
            b.count_ones() as u64
        } else {
            g.load_block(Layer::X, o, b) as u64
        };
    }
    drop(full_blocks);

    // Phase 1: anchored thinning. Keys go straight to their tile's heap
    // (one list of Ω's whole border at a time would be held twice). A full
    // block whose six face neighbours are full has no border voxel.
    let mut heap = g.tile_lists();
    for (o, b) in domain.blocks() {
        let d = LEAF_DIM;
        if b.is_full()
            && [[d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0], [0, 0, d], [0, 0, -d]]
                .iter()
                .all(|s| domain.block([o[0] + s[0], o[1] + s[1], o[2] + s[2]]).is_full())
        {
            continue;
        }
        for n in b.iter_ones() {
            let c = crate::tree::leaf_voxel(o, n);
            let i = g.index(c);
            if !g.get(Layer::Anchor, i) && g.is_border(i) {
                g.queue_initial(&mut heap, i, df(c));
            }
        }
    }
    heap
}

/// Deletes, in order of increasing `df` and until none is left, every simple
/// voxel `c` of `set` with `df(c)` below `depth(c)` (voxels): curve ends and
/// sheet rims shallower than their depth go, the topology stays. `depth` is
/// asked only of simple voxels shallower than `cap` (its upper bound), once
/// each and mostly in parallel, so it may be costly. Returns the set and the
/// number of voxels deleted.
pub fn erode_shallow(set: &VoxelSet, df: &dyn Fn(Coord) -> f32, cap: f32, depth: &(dyn Fn(Coord) -> f32 + Sync)) -> (VoxelSet, u64) {
    let mut out = set.clone();
    let mut shallow: Vec<(f32, Coord)> = set.iter().map(|c| (df(c), c)).filter(|(d, _)| *d < cap).collect();
    shallow.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut known: std::collections::HashMap<Coord, f32> = std::collections::HashMap::new();
    let mut deleted = 0;
    loop {
        // The depths a pass will ask for first, found in parallel: the
        // simple voxels now. Deletions during the pass expose a few more.
        let ask: Vec<Coord> =
            shallow.iter().map(|&(_, c)| c).filter(|&c| out.contains(c) && !known.contains_key(&c) && is_simple(set_neighbourhood(&out, c))).collect();
        known.extend(ask.par_iter().map(|&c| (c, depth(c))).collect::<Vec<_>>());
        let before = deleted;
        for &(d, c) in &shallow {
            if out.contains(c) && is_simple(set_neighbourhood(&out, c)) && d < *known.entry(c).or_insert_with(|| depth(c)) {
                out.remove(c);
                deleted += 1;
            }
        }
        if deleted == before {
            break;
        }
    }
    (out, deleted)
}

/// Half the side of the box in which [`trim_nested_ends`] looks for a ball
/// that holds an end's (13³ voxels).
pub const TRIM_REACH: i32 = 6;

/// Trims curve ends whose ball is nested, up to `slack`, in another ball of
/// the set: deletes, until none is left, every simple end `e` (one
/// 26-neighbour, or two that touch) with
/// `df(e) ≤ max_m (df(m) − |e − m|) + slack` over the other voxels `m` of
/// the set within [`TRIM_REACH`] (Chebyshev). Where
/// [`prune_spurs`] removes whole branches hanging from a junction, this
/// goes voxel by voxel and reaches the ends of free curves too. With a
/// slack under 1 a curve of constant depth keeps its length (its end sticks
/// out of its neighbour's ball by a voxel), while a chain of balls each
/// nested in the next (depth dropping by a voxel per voxel: where a bump on
/// the boundary pulls a curve's end) goes. Coordinates, `df` and `slack` in
/// voxels. Returns the set and the number of voxels deleted.
pub fn trim_nested_ends(set: &VoxelSet, df: &dyn Fn(Coord) -> f32, slack: f64) -> (VoxelSet, u64) {
    let mut out = set.clone();
    let mut deleted = 0;
    let nested = |out: &VoxelSet, e: Coord| {
        let r = TRIM_REACH;
        let need = df(e) as f64 - slack;
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    let m = [e[0] + dx, e[1] + dy, e[2] + dz];
                    if m == e || !out.contains(m) {
                        continue;
                    }
                    let dist = ((dx * dx + dy * dy + dz * dz) as f64).sqrt();
                    if df(m) as f64 - dist >= need {
                        return true;
                    }
                }
            }
        }
        false
    };
    loop {
        let ends: Vec<Coord> = out.iter().filter(|&c| is_branch_end(set_neighbourhood(&out, c))).collect();
        let before = deleted;
        for e in ends {
            let n = set_neighbourhood(&out, e);
            if is_branch_end(n) && is_simple(n) && nested(&out, e) {
                out.remove(e);
                deleted += 1;
            }
        }
        if deleted == before {
            break;
        }
    }
    (out, deleted)
}

/// Counters from [`prune_spurs`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PruneStats {
    /// Curve end points examined.
    pub ends: u64,
    /// Branches removed.
    pub branches: u64,
    /// Voxels removed.
    pub voxels: u64,
}

/// The 27-bit neighbourhood of `c` in `set` (bit `9·(dx+1) + 3·(dy+1) + (dz+1)`).
fn set_neighbourhood(set: &VoxelSet, c: Coord) -> u32 {
    let mut m = 0;
    for j in 0..27u32 {
        let d = [(j / 9) as i32 - 1, ((j / 3) % 3) as i32 - 1, (j % 3) as i32 - 1];
        if set.contains([c[0] + d[0], c[1] + d[1], c[2] + d[2]]) {
            m |= 1 << j;
        }
    }
    m
}

/// Removes *nested spurs* of a thinned set: curve branches whose medial
/// balls all lie inside the union of the other medial balls, up to `slack`.
///
/// A branch starts at a curve end point `e` (one 26-neighbour, or two that
/// touch each other) and grows by geodesic layers (the unvisited neighbours
/// of the previous layer) while a layer is one voxel or two adjacent ones;
/// it stops at the first layer that is not (a junction, or a sheet). The
/// last curve-like layer touches the junction and stays, unless it is the
/// end itself (a twig of one voxel). The branch is
/// removed when every voxel `v` on it has `df(v) ≤ max_m (df(m) − |v − m|)
/// + slack` over the voxels `m` of the set off the branch, that is when its
/// ball `B(v, df(v))` lies in the union of the other balls grown by `slack`:
/// the branch adds next to nothing to the shape the medial balls describe.
/// Such spurs are what a boundary bump grows (the ball of a bump's branch
/// slides inwards into the parent's balls); branches that carry shape (a
/// limb, a tapering fin, a tube of constant `df`) stick out at their far end
/// and stay. Free curves (no junction) always stay. Removal goes from the
/// end inwards and deletes simple points only, so the topology is kept.
/// Coordinates, `df` and `slack` are in voxels. One pass; callers repeat it
/// while it removes something.
pub fn prune_spurs(set: &VoxelSet, df: &dyn Fn(Coord) -> f32, slack: f64) -> (VoxelSet, PruneStats) {
    prune_spurs_indexed(set, df, slack, true)
}

/// [`prune_spurs`], its covering balls indexed over only the voxels that
/// can cover a branch (`near`) or over the whole set (the reference).
fn prune_spurs_indexed(set: &VoxelSet, df: &dyn Fn(Coord) -> f32, slack: f64, near: bool) -> (VoxelSet, PruneStats) {
    let mut out = set.clone();
    let mut stats = PruneStats::default();
    let ends: Vec<Coord> = set
        .iter()
        .filter(|&c| is_branch_end(set_neighbourhood(set, c)))
        .collect();
    let nbrs = |c: Coord| {
        let n = set_neighbourhood(set, c) & N26_STAR;
        (0..27u32).filter(move |j| n >> j & 1 == 1).map(move |j| [c[0] + (j / 9) as i32 - 1, c[1] + ((j / 3) % 3) as i32 - 1, c[2] + (j % 3) as i32 - 1])
    };
    let adjacent = |a: Coord, b: Coord| (0..3).all(|k| (a[k] - b[k]).abs() <= 1);
    // A layer continues a curve when it is one voxel or two adjacent ones.
    let curve_like = |l: &[Coord]| l.len() == 1 || (l.len() == 2 && adjacent(l[0], l[1]));
    let mut branches = Vec::new();
    for e in ends {
        stats.ends += 1;
        // Walk from the end by geodesic layers while they stay curve-like.
        let mut on_path: std::collections::HashSet<Coord> = std::collections::HashSet::from([e]);
        let mut path = vec![e];
        let mut layer = vec![e];
        let mut junction = false;
        while path.len() < 1 << 16 {
            let mut next: Vec<Coord> = layer.iter().flat_map(|&c| nbrs(c)).filter(|q| !on_path.contains(q)).collect();
            next.sort();
            next.dedup();
            if next.is_empty() {
                break;
            }
            if !curve_like(&next) {
                junction = true;
                break;
            }
            for &q in &next {
                on_path.insert(q);
                path.push(q);
            }
            layer = next;
        }
        if !junction {
            continue;
        }
        // The last layer touches the junction and may be part of the curve
        // the branch hangs from: it stays, and covers (unless it is the end
        // itself, a twig of one voxel).
        if path.len() > layer.len() {
            for q in layer.iter() {
                on_path.remove(q);
            }
            path.truncate(path.len() - layer.len());
        }
        branches.push(path);
    }
    // Only a voxel m whose ball reaches far enough can cover a branch voxel
    // v: w_m − |v − m| ≥ w_v − slack, that is max_v ((slack − w_v) − |m − v|)
    // ≥ −w_m. The index holds those voxels alone, not the whole set (a
    // tolerance far above rounding keeps every one of them), so covering
    // is decided as over the whole set.
    if branches.is_empty() {
        return (out, stats);
    }
    let at = |c: Coord| glam::DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
    let balls = {
        let on_branches: Vec<Coord> = branches.iter().flatten().copied().collect();
        let reach = on_branches.iter().map(|&v| slack - df(v) as f64).collect();
        // Coordinates in voxels: a lattice of spacing 1.
        let probe = crate::spatial::BallTree::new(crate::spatial::Lattice::new(on_branches, 1.0), reach);
        let coverers: Vec<Coord> = set.iter().filter(|&m| !near || probe.max_reach(at(m)) >= -(df(m) as f64) - 1e-6).collect();
        let weights = coverers.iter().map(|&c| df(c) as f64).collect();
        crate::spatial::BallTree::new(crate::spatial::Lattice::new(coverers, 1.0), weights)
    };
    for path in branches {
        let on_path: std::collections::HashSet<Coord> = path.iter().copied().collect();
        let covered = |v: Coord| {
            balls.reaching(at(v), df(v) as f64 - slack).iter().any(|(m, _)| !on_path.contains(&[m.x as i32, m.y as i32, m.z as i32]))
        };
        if !path.iter().all(|&v| covered(v)) {
            continue;
        }
        let mut removed = 0;
        for &v in &path {
            if !out.contains(v) || !is_simple(set_neighbourhood(&out, v)) {
                break;
            }
            out.remove(v);
            removed += 1;
        }
        if removed > 0 {
            stats.branches += 1;
            stats.voxels += removed;
        }
    }
    (out, stats)
}

// ---------------------------------------------------------------------------
// The paged engine.

/// Heap key: `df` as order-preserving bits, then the voxel's index in its
/// tile (x-major, z fastest, so within a tile index order is lexicographic
/// coordinate order; every tile has its own heap).
#[inline]
fn key(d: f32, i: usize) -> u64 {
    let b = d.to_bits();
    let ord = if b >> 31 == 1 { !b } else { b | 0x8000_0000 };
    ((ord as u64) << 32) | i as u64
}

/// The distance of a heap key (inverse of [`key`]'s first half).
#[inline]
fn key_distance(k: u64) -> f32 {
    let ord = (k >> 32) as u32;
    f32::from_bits(if ord >> 31 == 1 { ord & 0x7FFF_FFFF } else { !ord })
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Layer {
    X = 0,
    Anchor = 1,
    Queued = 2,
    Frozen = 3,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Phase 1: delete simple non-anchors.
    Anchored,
    /// Phase 2: delete simple voxels that are not curve end points.
    Ends,
    /// Phase 2, freezing surface-interior points.
    EndsAndSurfaces,
}

/// Edge of the thinning tiles, voxels (see [`Grid::run`]).
const TILE: usize = 32;

/// Distance buckets between two returns of freed memory to the system
/// ([`crate::memory::release_free`]).
const TRIM_EVERY: u64 = 32;

/// Edge of a bit page, voxels (a multiple of the 8³ blocks of a
/// [`VoxelSet`], so a block lies in one page).
const PAGE: usize = 16;

/// Words of one layer of a page.
const PAGE_WORDS: usize = PAGE * PAGE * PAGE / 64;

/// Bits per coordinate in a packed voxel index (see [`Grid::index`]).
const AXIS_BITS: u32 = 21;
const AXIS_MASK: usize = (1 << AXIS_BITS) - 1;
/// Packed-index steps of one voxel along x and y.
const SX: usize = 1 << (2 * AXIS_BITS);
const SY: usize = 1 << AXIS_BITS;

/// One layer of a 16³ page: bit `(lx·16 + ly)·16 + lz`, so a z row is 16
/// consecutive bits, never split across words.
type Bits = [AtomicU64; PAGE_WORDS];

/// Bytes of a page's `X` layer and layer table, and of each other layer.
const PAGE_BYTES: usize = std::mem::size_of::<Page>();
const LAYER_BYTES: usize = std::mem::size_of::<Bits>();

/// One 16³ page: its `X` bits, and the other layers (anchor, queued,
/// frozen), each allocated only once a bit of it is set. Most pages use
/// one other layer at a time: anchors behind the front, queued voxels on
/// it, frozen ones in the second phase.
struct Page {
    x: Bits,
    layers: [AtomicPtr<Bits>; 3],
}

impl Page {
    /// A page with no bits set, or with all of `X` set.
    fn new(full: bool) -> Box<Page> {
        let fill = if full { u64::MAX } else { 0 };
        Box::new(Page {
            x: std::array::from_fn(|_| AtomicU64::new(fill)),
            layers: std::array::from_fn(|_| AtomicPtr::new(std::ptr::null_mut())),
        })
    }

    /// Layer `l`, when it has been allocated (`X` always is).
    #[inline]
    fn layer(&self, l: Layer) -> Option<&Bits> {
        if l == Layer::X {
            return Some(&self.x);
        }
        let ptr = self.layers[l as usize - 1].load(Acquire);
        // SAFETY: a published layer lives until `trim` or `drop`, both of
        // which take `&mut self`, so it outlives this borrow.
        (!ptr.is_null()).then(|| unsafe { &*ptr })
    }

    /// Layer `l`, allocated (zeroed) if it was not; the bytes allocated.
    fn live_layer(&self, l: Layer) -> (&Bits, usize) {
        if let Some(bits) = self.layer(l) {
            return (bits, 0);
        }
        let new = Box::into_raw(Box::new(std::array::from_fn::<AtomicU64, PAGE_WORDS, _>(|_| AtomicU64::new(0))));
        match self.layers[l as usize - 1].compare_exchange(std::ptr::null_mut(), new, AcqRel, Acquire) {
            // SAFETY: just published; see `layer`.
            Ok(_) => (unsafe { &*new }, LAYER_BYTES),
            Err(current) => {
                // SAFETY: `new` was never published; `current` was, by
                // the thread that won (see `layer`).
                drop(unsafe { Box::from_raw(new) });
                (unsafe { &*current }, 0)
            }
        }
    }

    /// Frees the layers other than `X` that hold no bit, and layer `drop`
    /// whatever it holds; returns the bytes freed and whether the page is
    /// now empty.
    fn trim(&mut self, drop_layer: Option<Layer>) -> (usize, bool) {
        let mut freed = 0;
        for (j, slot) in self.layers.iter_mut().enumerate() {
            let ptr = *slot.get_mut();
            if ptr.is_null() {
                continue;
            }
            // SAFETY: `&mut self`: no borrow of the layer is alive.
            let zero = unsafe { (*ptr).iter().all(|w| w.load(Relaxed) == 0) };
            if zero || drop_layer.is_some_and(|l| l as usize == j + 1) {
                *slot.get_mut() = std::ptr::null_mut();
                // SAFETY: allocated by `live_layer`, unpublished above.
                drop(unsafe { Box::from_raw(ptr) });
                freed += LAYER_BYTES;
            }
        }
        let empty = self.x.iter_mut().all(|w| *w.get_mut() == 0) && self.layers.iter_mut().all(|s| s.get_mut().is_null());
        (freed, empty)
    }
}

impl Drop for Page {
    fn drop(&mut self) {
        for slot in &mut self.layers {
            let ptr = *slot.get_mut();
            if !ptr.is_null() {
                // SAFETY: allocated by `live_layer`, freed once.
                drop(unsafe { Box::from_raw(ptr) });
            }
        }
    }
}

/// The thinning's bits, in 16³ pages allocated on demand: a page not
/// allocated is either empty or *full* (all of it in `X`, no anchor, nothing
/// queued or frozen), so the interior of the domain ahead of the thinning
/// front, and everything behind it but the medial axis, takes no memory
/// (pages found empty are freed after each round of tiles). Words are
/// atomics so that tiles can be thinned in parallel ([`Grid::run`]); bit
/// accesses are `Relaxed`, the tile schedule alone orders the writes that
/// matter; a page is published with a compare-and-swap and freed only
/// through `&mut self`.
struct Grid {
    /// Low corner of the page lattice: packed indices are relative to it.
    base: Coord,
    /// The tile lattice's low corner (the domain's box, padded by one),
    /// relative to `base` (0..16 along each axis).
    tile_shift: [usize; 3],
    /// Pages along x, y, z.
    pages_n: [usize; 3],
    /// Tiles along x, y, z.
    tiles: [usize; 3],
    /// Width of the distance buckets (units of `df`).
    step: f32,
    /// The domain's box the grid was made for.
    domain_box: (Coord, Coord),
    /// Packed-index offsets of the 27 neighbourhood positions (centre
    /// included).
    offsets: [isize; 27],
    pages: Vec<AtomicPtr<Page>>,
    /// Whether a page not allocated is full rather than empty.
    full: Vec<AtomicBool>,
    allocated: AtomicUsize,
    peak: AtomicUsize,
    /// Bytes of the pages and layers allocated, and their most at once.
    bytes: AtomicUsize,
    peak_bytes: AtomicUsize,
}

impl Drop for Grid {
    fn drop(&mut self) {
        for p in &mut self.pages {
            let ptr = *p.get_mut();
            if !ptr.is_null() {
                // SAFETY: allocated by `Box::into_raw` in `live`, freed once.
                drop(unsafe { Box::from_raw(ptr) });
            }
        }
    }
}

impl Grid {
    /// An empty grid for a domain inside `lo..=hi`.
    fn new(lo: Coord, hi: Coord, step: f32) -> Self {
        let tile_lo = lo.map(|v| v - 1);
        let base = tile_lo.map(|v| v.div_euclid(PAGE as i32) * PAGE as i32);
        // Extents from `base` to the padded box's high side, inclusive.
        let n = [0, 1, 2].map(|a| (hi[a] as i64 + 2 - base[a] as i64) as usize);
        assert!(n.iter().all(|&v| v < 1 << AXIS_BITS), "thinning box {n:?} is 2^{AXIS_BITS} voxels wide or more");
        let pages_n = n.map(|v| v.div_ceil(PAGE));
        let npages = pages_n.iter().product::<usize>();
        let mut offsets = [0isize; 27];
        for (j, o) in offsets.iter_mut().enumerate() {
            let (a, b, c) = (j as isize / 9 - 1, (j as isize / 3) % 3 - 1, j as isize % 3 - 1);
            *o = a * SX as isize + b * SY as isize + c;
        }
        Grid {
            base,
            tile_shift: [0, 1, 2].map(|a| (tile_lo[a] - base[a]) as usize),
            pages_n,
            tiles: [0, 1, 2].map(|a| (hi[a] as i64 + 2 - tile_lo[a] as i64) as usize).map(|v| v.div_ceil(TILE)),
            step,
            domain_box: (lo, hi),
            offsets,
            pages: (0..npages).map(|_| AtomicPtr::new(std::ptr::null_mut())).collect(),
            full: (0..npages).map(|_| AtomicBool::new(false)).collect(),
            allocated: AtomicUsize::new(0),
            peak: AtomicUsize::new(0),
            bytes: AtomicUsize::new(0),
            peak_bytes: AtomicUsize::new(0),
        }
    }

    /// Packed index of `c`: its offsets from `base` in three 21-bit fields
    /// (x highest). Every voxel used has a neighbour on each side inside
    /// the lattice, so adding a neighbour offset never carries between
    /// fields.
    #[inline]
    fn index(&self, c: Coord) -> usize {
        let d = [0, 1, 2].map(|a| (c[a] - self.base[a]) as usize);
        debug_assert!(d.iter().all(|&v| v <= AXIS_MASK), "voxel {c:?} outside the thinning box");
        d[0] * SX + d[1] * SY + d[2]
    }

    #[inline]
    fn coord(&self, i: usize) -> Coord {
        let (x, y, z) = (i >> (2 * AXIS_BITS), (i >> AXIS_BITS) & AXIS_MASK, i & AXIS_MASK);
        [self.base[0] + x as i32, self.base[1] + y as i32, self.base[2] + z as i32]
    }

    /// The page holding packed index `i`, and the bit's place in it.
    #[inline]
    fn page_of(&self, i: usize) -> (usize, usize) {
        let (x, y, z) = (i >> (2 * AXIS_BITS), (i >> AXIS_BITS) & AXIS_MASK, i & AXIS_MASK);
        let p = ((x / PAGE) * self.pages_n[1] + y / PAGE) * self.pages_n[2] + z / PAGE;
        (p, ((x % PAGE) * PAGE + y % PAGE) * PAGE + z % PAGE)
    }

    /// Page `p`, when allocated.
    #[inline]
    fn page(&self, p: usize) -> Option<&Page> {
        let ptr = self.pages[p].load(Acquire);
        // SAFETY: a published page lives until `free_empty` or `drop`, both
        // of which take `&mut self`, so it outlives this borrow.
        (!ptr.is_null()).then(|| unsafe { &*ptr })
    }

    /// Page `p`, allocated (empty or full, as it stood) if it was not.
    fn live(&self, p: usize) -> &Page {
        if let Some(page) = self.page(p) {
            return page;
        }
        let new = Box::into_raw(Page::new(self.full[p].load(Relaxed)));
        match self.pages[p].compare_exchange(std::ptr::null_mut(), new, AcqRel, Acquire) {
            Ok(_) => {
                let n = self.allocated.fetch_add(1, Relaxed) + 1;
                self.peak.fetch_max(n, Relaxed);
                self.count_bytes(PAGE_BYTES);
                // SAFETY: just published; see `page`.
                unsafe { &*new }
            }
            Err(current) => {
                // SAFETY: `new` was never published.
                drop(unsafe { Box::from_raw(new) });
                // SAFETY: published by the thread that won; see `page`.
                unsafe { &*current }
            }
        }
    }

    /// Counts `n` bytes more allocated.
    #[inline]
    fn count_bytes(&self, n: usize) {
        if n > 0 {
            let b = self.bytes.fetch_add(n, Relaxed) + n;
            self.peak_bytes.fetch_max(b, Relaxed);
        }
    }

    /// Layer `l` of page `p`, allocated if it was not.
    #[inline]
    fn live_layer(&self, l: Layer, p: usize) -> &Bits {
        let (bits, n) = self.live(p).live_layer(l);
        self.count_bytes(n);
        bits
    }

    /// Word `w` of layer `l` of page `p`.
    #[inline]
    fn word(&self, l: Layer, p: usize, w: usize) -> u64 {
        match self.page(p) {
            Some(page) => page.layer(l).map_or(0, |bits| bits[w].load(Relaxed)),
            None if l == Layer::X && self.full[p].load(Relaxed) => u64::MAX,
            None => 0,
        }
    }

    #[inline]
    fn get(&self, l: Layer, i: usize) -> bool {
        let (p, b) = self.page_of(i);
        self.word(l, p, b / 64) >> (b % 64) & 1 == 1
    }

    #[inline]
    fn set(&self, l: Layer, i: usize, on: bool) {
        let (p, b) = self.page_of(i);
        let bits = match self.page(p).map(|page| page.layer(l)) {
            Some(Some(bits)) => bits,
            // An unallocated layer reads zeros (or all ones in the `X` of a
            // full page).
            Some(None) if !on => return,
            None if (l == Layer::X && self.full[p].load(Relaxed)) == on => return,
            _ => self.live_layer(l, p),
        };
        let w = &bits[b / 64];
        if on {
            w.fetch_or(1 << (b % 64), Relaxed);
        } else {
            w.fetch_and(!(1 << (b % 64)), Relaxed);
        }
    }

    /// The page and first bit of 8³ block `o` (a block lies in one page).
    #[inline]
    fn block_place(&self, o: Coord) -> (usize, usize) {
        self.page_of(self.index(o))
    }

    /// Sets the voxels of block `o` given by `b`; returns how many.
    fn load_block(&self, l: Layer, o: Coord, b: &BitMask<8>) -> u32 {
        let (p, b0) = self.block_place(o);
        let bits = self.live_layer(l, p);
        let mut n = 0;
        for (lx, &word) in b.words.iter().enumerate() {
            for ly in 0..8 {
                let byte = (word >> (ly * 8)) & 0xFF;
                if byte != 0 {
                    let bit = b0 + (lx * PAGE + ly) * PAGE;
                    bits[bit / 64].fetch_or(byte << (bit % 64), Relaxed);
                    n += byte.count_ones();
                }
            }
        }
        n
    }

    /// The `X` bits of block `o`, restricted to `b`.
    fn read_block(&self, o: Coord, b: &BitMask<8>) -> BitMask<8> {
        let (p, b0) = self.block_place(o);
        let mut m = BitMask::<8>::new();
        for (lx, &word) in b.words.iter().enumerate() {
            for ly in 0..8 {
                let byte = (word >> (ly * 8)) & 0xFF;
                if byte != 0 {
                    let bit = b0 + (lx * PAGE + ly) * PAGE;
                    let v = self.word(Layer::X, p, bit / 64) >> (bit % 64);
                    m.words[lx] |= (v & byte) << (ly * 8);
                }
            }
        }
        m
    }

    /// `X` bits at `i - 1, i, i + 1` as bits 0, 1, 2.
    #[inline(always)]
    fn x3(&self, i: usize) -> u32 {
        let z = i % PAGE;
        if z != 0 && z != PAGE - 1 {
            let (p, b) = self.page_of(i);
            (self.word(Layer::X, p, b / 64) >> (b % 64 - 1)) as u32 & 7
        } else {
            self.get(Layer::X, i - 1) as u32 | (self.get(Layer::X, i) as u32) << 1 | (self.get(Layer::X, i + 1) as u32) << 2
        }
    }

    /// The 27-bit neighbourhood of voxel `i` in `X`.
    #[inline]
    fn neighbourhood(&self, i: usize) -> u32 {
        let inner = |v: usize| v % PAGE != 0 && v % PAGE != PAGE - 1;
        if inner(i >> (2 * AXIS_BITS)) && inner(i >> AXIS_BITS) && inner(i) {
            // All 27 voxels in one page.
            let (p, b) = self.page_of(i);
            let Some(page) = self.page(p) else {
                return if self.full[p].load(Relaxed) { FULL27 } else { 0 };
            };
            let x = &page.x;
            let mut m = 0;
            for a in 0..3 {
                for c in 0..3 {
                    let bit = b + a * PAGE * PAGE + c * PAGE - PAGE * PAGE - PAGE - 1;
                    m |= ((x[bit / 64].load(Relaxed) >> (bit % 64)) as u32 & 7) << (a * 9 + c * 3);
                }
            }
            return m;
        }
        let base = i - SX - SY;
        let mut m = 0;
        for a in 0..3 {
            for b in 0..3 {
                m |= self.x3(base + a * SX + b * SY) << (a * 9 + b * 3);
            }
        }
        m
    }

    /// Whether voxel `i` (in `X`) has a face neighbour outside `X`.
    #[inline]
    fn is_border(&self, i: usize) -> bool {
        self.x3(i) != 7
            || !self.get(Layer::X, i - SY)
            || !self.get(Layer::X, i + SY)
            || !self.get(Layer::X, i - SX)
            || !self.get(Layer::X, i + SX)
    }

    /// Coordinates of packed index `i` relative to the tile lattice.
    #[inline]
    fn tile_coords(&self, i: usize) -> [usize; 3] {
        let s = self.tile_shift;
        [(i >> (2 * AXIS_BITS)) - s[0], ((i >> AXIS_BITS) & AXIS_MASK) - s[1], (i & AXIS_MASK) - s[2]]
    }

    /// The tile holding packed index `i`, and `i`'s index inside it.
    #[inline]
    fn tile_of(&self, i: usize) -> (usize, usize) {
        let [x, y, z] = self.tile_coords(i);
        let t = ((x / TILE) * self.tiles[1] + y / TILE) * self.tiles[2] + z / TILE;
        (t, ((x % TILE) * TILE + y % TILE) * TILE + z % TILE)
    }

    /// Inverse of [`Grid::tile_of`].
    #[inline]
    fn tile_voxel(&self, t: usize, local: usize) -> usize {
        let (tz, r) = (t % self.tiles[2], t / self.tiles[2]);
        let (ty, tx) = (r % self.tiles[1], r / self.tiles[1]);
        let x = tx * TILE + local / (TILE * TILE) + self.tile_shift[0];
        let y = ty * TILE + (local / TILE) % TILE + self.tile_shift[1];
        let z = tz * TILE + local % TILE + self.tile_shift[2];
        x * SX + y * SY + z
    }

    /// Queues voxel `i` (with distance `d`) on its tile's list.
    fn queue_initial(&self, lists: &mut [Vec<u64>], i: usize, d: f32) {
        self.set(Layer::Queued, i, true);
        let (t, local) = self.tile_of(i);
        lists[t].push(!key(d, local));
    }

    /// One empty key list per tile, for [`Grid::run`]'s `initial`.
    fn tile_lists(&self) -> Vec<Vec<u64>> {
        vec![Vec::new(); self.tiles.iter().product::<usize>()]
    }

    /// Frees the layers of page `p` that hold no bit (and layer `drop`, if
    /// given), and the page itself once it holds none.
    fn trim(&mut self, p: usize, drop_layer: Option<Layer>) {
        let ptr = *self.pages[p].get_mut();
        if ptr.is_null() {
            return;
        }
        // SAFETY: `&mut self`: no page borrow is alive.
        let (mut freed, empty) = unsafe { (*ptr).trim(drop_layer) };
        if empty {
            *self.pages[p].get_mut() = std::ptr::null_mut();
            *self.full[p].get_mut() = false;
            *self.allocated.get_mut() -= 1;
            freed += PAGE_BYTES;
            // SAFETY: allocated by `live`, unpublished above.
            drop(unsafe { Box::from_raw(ptr) });
        }
        *self.bytes.get_mut() -= freed;
    }

    /// [`Grid::trim`]s the pages that overlap tiles `ts`.
    fn free_empty(&mut self, ts: &[usize]) {
        for &t in ts {
            let (tz, r) = (t % self.tiles[2], t / self.tiles[2]);
            let (ty, tx) = (r % self.tiles[1], r / self.tiles[1]);
            let range = |tc: usize, a: usize| {
                let lo = tc * TILE + self.tile_shift[a];
                (lo / PAGE)..((lo + TILE - 1) / PAGE + 1).min(self.pages_n[a])
            };
            let (rx, ry, rz) = (range(tx, 0), range(ty, 1), range(tz, 2));
            for px in rx {
                for py in ry.clone() {
                    for pz in rz.clone() {
                        self.trim((px * self.pages_n[1] + py) * self.pages_n[2] + pz, None);
                    }
                }
            }
        }
    }

    /// Frees layer `l` of every page (and the pages left empty).
    fn drop_layer(&mut self, l: Layer) {
        debug_assert!(l != Layer::X);
        for p in 0..self.pages.len() {
            self.trim(p, Some(l));
        }
    }

    /// Deletes per `mode` until no queued voxel is left, starting from the
    /// heap keys `initial` (one list per tile, [`Grid::tile_lists`]),
    /// counting into `stats` (deletions as those of `phase`, 1 or 2), and
    /// snapshotting the state between buckets to `snap` when its interval
    /// has passed.
    ///
    /// **Schedule.** The box is cut into tiles of [`TILE`]³ voxels, each with
    /// its own heap, and coloured by the parities of its tile coordinates
    /// (8 colours). Distances are processed in buckets `[d, d + step]`, `d`
    /// the smallest queued distance. Within a bucket, the tiles of one
    /// colour that have queued voxels in it run in parallel, then the next
    /// colour, and round again until the bucket is empty. A running tile
    /// deletes only its own voxels, in heap order, and reads one voxel
    /// beyond; two tiles of one colour are a whole tile apart, so no voxel
    /// one tile deletes lies in the neighbourhood of another's. Every
    /// deletion is therefore of a point simple in the current set, as in
    /// the sequential algorithm, and the result depends on the schedule
    /// only, never on the thread count. A deletion queues neighbours in
    /// other tiles on those tiles' heaps. With one tile this is exactly the
    /// sequential distance order. After each round the pages of the tiles
    /// that ran are freed if they hold nothing.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        initial: Vec<Vec<u64>>,
        df: &(dyn Fn([i32; 3]) -> f32 + Sync),
        sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
        mode: Mode,
        stats: &mut ThinStats,
        phase: u32,
        mut snap: Option<&mut Snapshotter>,
    ) {
        let ntiles = self.tiles.iter().product::<usize>();
        debug_assert_eq!(initial.len(), ntiles);
        let queues: Vec<Mutex<BinaryHeap<u64>>> = initial.into_iter().map(|h| Mutex::new(BinaryHeap::from(h))).collect();
        let mut colours: Vec<Vec<usize>> = vec![Vec::new(); 8];
        for tx in 0..self.tiles[0] {
            for ty in 0..self.tiles[1] {
                for tz in 0..self.tiles[2] {
                    let t = (tx * self.tiles[1] + ty) * self.tiles[2] + tz;
                    colours[(tx & 1) << 2 | (ty & 1) << 1 | (tz & 1)].push(t);
                }
            }
        }
        let top = |t: usize| queues[t].lock().expect("thinning heap").peek().map(|k| !k);
        let mut buckets = 0u64;
        // Each bucket starts at the smallest queued distance.
        while let Some(first) = (0..ntiles).filter_map(top).min() {
            // Pages, layers, heap capacity and cached DF blocks come and go
            // as the front moves; the allocator keeps what is freed unless
            // told (at 1024³ a third of the resident set was such memory).
            buckets += 1;
            if buckets % TRIM_EVERY == 0 {
                crate::memory::release_free();
            }
            if let Some(s) = snap.as_deref_mut() {
                if s.last.elapsed() >= s.to.interval() {
                    Snapshot::save(self, s.to, stats, phase, &queues);
                    s.last = std::time::Instant::now();
                }
            }
            let bound = key(key_distance(first) + self.step, u32::MAX as usize);
            loop {
                let mut ran = false;
                for tiles in &colours {
                    let active: Vec<usize> = tiles.iter().copied().filter(|&t| top(t).is_some_and(|k| k <= bound)).collect();
                    if active.is_empty() {
                        continue;
                    }
                    ran = true;
                    let grid: &Grid = self;
                    let (d, p, f) = active
                        .par_iter()
                        .map(|&t| grid.run_tile(t, &queues, bound, df, sheet, mode))
                        .reduce(|| (0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
                    *if phase == 1 { &mut stats.deleted } else { &mut stats.deleted_second } += d;
                    stats.pops += p;
                    stats.frozen += f;
                    self.free_empty(&active);
                }
                if !ran {
                    break;
                }
            }
        }
    }

    /// Pops tile `t`'s heap while its keys are at most `bound`, deleting
    /// per `mode`; returns (deleted, pops, frozen).
    fn run_tile(
        &self,
        t: usize,
        queues: &[Mutex<BinaryHeap<u64>>],
        bound: u64,
        df: &(dyn Fn([i32; 3]) -> f32 + Sync),
        sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
        mode: Mode,
    ) -> (u64, u64, u64) {
        let (mut deleted, mut pops, mut frozen) = (0, 0, 0);
        let mut heap = queues[t].lock().expect("thinning heap");
        while let Some(&k) = heap.peek() {
            if !k > bound {
                break;
            }
            heap.pop();
            let i = self.tile_voxel(t, (!k & 0xFFFF_FFFF) as usize);
            pops += 1;
            self.set(Layer::Queued, i, false);
            if mode == Mode::EndsAndSurfaces && self.get(Layer::Frozen, i) {
                continue;
            }
            let nb = self.neighbourhood(i);
            if mode == Mode::EndsAndSurfaces && topological_numbers(nb).1 >= 2 && sheet(self.coord(i)) {
                self.set(Layer::Frozen, i, true);
                frozen += 1;
                continue;
            }
            if !is_simple(nb) || (mode != Mode::Anchored && is_end_point(nb)) {
                continue;
            }
            self.set(Layer::X, i, false);
            deleted += 1;
            let mut rest = nb & N26_STAR;
            while rest != 0 {
                let j = rest.trailing_zeros();
                rest &= rest - 1;
                let q = (i as isize + self.offsets[j as usize]) as usize;
                match mode {
                    Mode::Anchored if self.get(Layer::Anchor, q) => continue,
                    // Persistence: a surface-interior point, queued or not,
                    // is frozen the moment it appears.
                    Mode::EndsAndSurfaces => {
                        if self.get(Layer::Frozen, q) {
                            continue;
                        }
                        if topological_numbers(self.neighbourhood(q)).1 >= 2 && sheet(self.coord(q)) {
                            self.set(Layer::Frozen, q, true);
                            frozen += 1;
                            continue;
                        }
                    }
                    _ => {}
                }
                if !self.get(Layer::Queued, q) && self.is_border(q) {
                    self.set(Layer::Queued, q, true);
                    let (tq, local) = self.tile_of(q);
                    let kq = !key(df(self.coord(q)), local);
                    if tq == t {
                        heap.push(kq);
                    } else {
                        queues[tq].lock().expect("thinning heap").push(kq);
                    }
                }
            }
        }
        // A heap keeps its largest size otherwise, and the front passes
        // every tile once: the capacities left behind would add up to the
        // whole front's history rather than the front.
        if heap.capacity() > 2 * heap.len() + 64 {
            heap.shrink_to_fit();
        }
        (deleted, pops, frozen)
    }
}

/// A [`Snapshots`] and when it last took a snapshot.
struct Snapshotter<'a> {
    to: &'a dyn Snapshots,
    last: std::time::Instant,
}

/// The layout of a thinning snapshot: record 0 a header (written last, so
/// a snapshot without one is incomplete), record 1 the full-page flags,
/// then the allocated pages and the heaps in chunks.
struct Snapshot;

const SNAPSHOT_MAGIC: u32 = u32::from_le_bytes(*b"MZTH");
const SNAPSHOT_VERSION: u32 = 1;
/// Words of the header: magic, version, phase, the domain box (6), the
/// bucket width, then as u64: pages, tiles, the end of the page records,
/// the end of all records, the two peaks and six counters.
const SNAPSHOT_HEADER_WORDS: usize = 10 + 2 * 12;
/// Pages per snapshot record (about 2 MiB), and heap keys (8 MiB).
const SNAPSHOT_PAGES: usize = 2048;
const SNAPSHOT_KEYS: usize = 1 << 20;

fn push64(w: &mut Vec<u32>, v: u64) {
    w.extend([v as u32, (v >> 32) as u32]);
}

fn take64(w: &[u32], at: &mut usize) -> Option<u64> {
    let v = *w.get(*at)? as u64 | (*w.get(*at + 1)? as u64) << 32;
    *at += 2;
    Some(v)
}

impl Snapshot {
    /// Writes the state of `g` between two buckets of phase `phase`.
    fn save(g: &Grid, to: &dyn Snapshots, stats: &ThinStats, phase: u32, queues: &[Mutex<BinaryHeap<u64>>]) {
        let write = || -> bool {
            if !to.begin() {
                return false;
            }
            let mut full = vec![0u32; g.pages.len().div_ceil(32)];
            for (p, f) in g.full.iter().enumerate() {
                full[p / 32] |= (f.load(Relaxed) as u32) << (p % 32);
            }
            if !to.put(1, &full) {
                return false;
            }
            drop(full);
            let mut next = 2;
            let mut w = vec![0];
            let mut flush = |w: &mut Vec<u32>, last: bool| -> bool {
                if w[0] == 0 || (!last && w[0] < SNAPSHOT_PAGES as u32) {
                    return true;
                }
                let ok = to.put(next, w);
                next += 1;
                w.clear();
                w.push(0);
                ok
            };
            for p in 0..g.pages.len() {
                let Some(page) = g.page(p) else { continue };
                push64(&mut w, p as u64);
                let mask = (1..4).filter(|&l| page.layer(LAYERS[l]).is_some()).fold(0, |m, l| m | 1 << l);
                w.push(mask);
                for l in (0..4).filter(|&l| l == 0 || mask >> l & 1 == 1) {
                    for word in page.layer(LAYERS[l]).expect("layer in the mask") {
                        push64(&mut w, word.load(Relaxed));
                    }
                }
                w[0] += 1;
                if !flush(&mut w, false) {
                    return false;
                }
            }
            if !flush(&mut w, true) {
                return false;
            }
            let pages_end = next;
            let mut keys = 0;
            for (t, q) in queues.iter().enumerate() {
                let heap = q.lock().expect("thinning heap");
                if heap.is_empty() {
                    continue;
                }
                push64(&mut w, t as u64);
                w.push(heap.len() as u32);
                for &k in heap.iter() {
                    push64(&mut w, k);
                }
                w[0] += 1;
                keys += heap.len();
                if keys >= SNAPSHOT_KEYS {
                    keys = 0;
                    if !to.put(next, &w) {
                        return false;
                    }
                    next += 1;
                    w.clear();
                    w.push(0);
                }
            }
            if w[0] > 0 {
                if !to.put(next, &w) {
                    return false;
                }
                next += 1;
            }
            let mut h = vec![SNAPSHOT_MAGIC, SNAPSHOT_VERSION, phase];
            let (lo, hi) = g.domain_box;
            h.extend(lo.iter().chain(&hi).map(|&v| v as u32));
            h.push(g.step.to_bits());
            for v in [g.pages.len(), queues.len(), pages_end as usize, next as usize] {
                push64(&mut h, v as u64);
            }
            for v in [g.peak.load(Relaxed), g.peak_bytes.load(Relaxed)] {
                push64(&mut h, v as u64);
            }
            for v in [stats.domain, stats.anchors, stats.deleted, stats.deleted_second, stats.frozen, stats.pops] {
                push64(&mut h, v);
            }
            to.put(0, &h) && to.finish()
        };
        // Best effort: a snapshot that could not be written is skipped.
        let _ = write();
    }

    /// The state of the last complete snapshot in `from`, if it is of a
    /// run on the domain box `lo..=hi` with buckets `step` wide: the grid,
    /// the counters, the phase and its heap keys (one list per tile).
    fn load(from: &dyn Snapshots, lo: Coord, hi: Coord, step: f32) -> Option<(Grid, ThinStats, u32, Vec<Vec<u64>>)> {
        let h = from.record(0)?;
        if h.len() != SNAPSHOT_HEADER_WORDS || h[0] != SNAPSHOT_MAGIC || h[1] != SNAPSHOT_VERSION || !(1..=2).contains(&h[2]) {
            return None;
        }
        let phase = h[2];
        let boxed: Vec<i32> = lo.iter().chain(&hi).copied().collect();
        if h[3..9].iter().map(|&v| v as i32).ne(boxed) || h[9] != step.to_bits() {
            return None;
        }
        let mut at = 10;
        let mut next = || take64(&h, &mut at);
        let (npages, ntiles, pages_end, end) = (next()? as usize, next()? as usize, next()? as u32, next()? as u32);
        let (peak, peak_bytes) = (next()? as usize, next()? as usize);
        let mut stats = ThinStats::default();
        for v in [&mut stats.domain, &mut stats.anchors, &mut stats.deleted, &mut stats.deleted_second, &mut stats.frozen, &mut stats.pops] {
            *v = next()?;
        }
        let mut g = Grid::new(lo, hi, step);
        if g.pages.len() != npages || g.tiles.iter().product::<usize>() != ntiles {
            return None;
        }
        let full = from.record(1)?;
        if full.len() != npages.div_ceil(32) {
            return None;
        }
        for (p, f) in g.full.iter_mut().enumerate() {
            *f.get_mut() = full[p / 32] >> (p % 32) & 1 == 1;
        }
        drop(full);
        let words64 = |w: &[u32], at: &mut usize, bits: &Bits| -> Option<()> {
            for word in bits {
                word.store(take64(w, at)?, Relaxed);
            }
            Some(())
        };
        for r in 2..pages_end {
            let w = from.record(r)?;
            let mut at = 1;
            for _ in 0..*w.first()? {
                let p = take64(&w, &mut at)? as usize;
                let mask = *w.get(at)?;
                at += 1;
                if p >= npages || mask & !0b1110 != 0 || g.page(p).is_some() {
                    return None;
                }
                let page = g.live(p);
                words64(&w, &mut at, &page.x)?;
                for l in (1..4).filter(|&l| mask >> l & 1 == 1) {
                    let (bits, n) = page.live_layer(LAYERS[l]);
                    g.count_bytes(n);
                    words64(&w, &mut at, bits)?;
                }
            }
            if at != w.len() {
                return None;
            }
        }
        let mut heaps = g.tile_lists();
        for r in pages_end..end {
            let w = from.record(r)?;
            let mut at = 1;
            for _ in 0..*w.first()? {
                let t = take64(&w, &mut at)? as usize;
                let n = *w.get(at)? as usize;
                at += 1;
                let list = heaps.get_mut(t)?;
                list.reserve_exact(n);
                for _ in 0..n {
                    list.push(take64(&w, &mut at)?);
                }
            }
            if at != w.len() {
                return None;
            }
        }
        g.peak.fetch_max(peak, Relaxed);
        g.peak_bytes.fetch_max(peak_bytes, Relaxed);
        Some((g, stats, phase, heaps))
    }
}

/// The layers by number.
const LAYERS: [Layer; 4] = [Layer::X, Layer::Anchor, Layer::Queued, Layer::Frozen];

// Block layout sanity: the loader relies on 8-voxel z rows, and a block
// must lie in one page and a page row in one word.
const _: () = assert!(LEAF_DIM == 8 && PAGE % LEAF_DIM as usize == 0 && 64 % PAGE == 0 && TILE % PAGE == 0);

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::test_util::{ball, raster, Rng};
    use crate::topology::{betti, Betti};



    fn b(b0: u64, b1: u64, b2: u64) -> Betti {
        Betti { b0, b1, b2 }
    }


    fn bit(d: [i32; 3]) -> u32 {
        1 << ((d[0] + 1) * 9 + (d[1] + 1) * 3 + (d[2] + 1))
    }

    fn mask_of(f: impl Fn([i32; 3]) -> bool) -> u32 {
        let mut m = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if f([dx, dy, dz]) {
                        m |= bit([dx, dy, dz]);
                    }
                }
            }
        }
        m
    }

    fn cube_offsets() -> Vec<[i32; 3]> {
        let mut v = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    v.push([dx, dy, dz]);
                }
            }
        }
        v
    }

    /// Components (plain BFS over coordinates) of `cells`, with adjacency
    /// `adj`, that contain a cell satisfying `seed`.
    fn bfs_count(cells: &[[i32; 3]], adj: impl Fn([i32; 3], [i32; 3]) -> bool, seed: impl Fn([i32; 3]) -> bool) -> u32 {
        let mut seen = vec![false; cells.len()];
        let mut n = 0;
        for s in 0..cells.len() {
            if seen[s] || !seed(cells[s]) {
                continue;
            }
            n += 1;
            seen[s] = true;
            let mut q = VecDeque::from([s]);
            while let Some(a) = q.pop_front() {
                for t in 0..cells.len() {
                    if !seen[t] && adj(cells[a], cells[t]) {
                        seen[t] = true;
                        q.push_back(t);
                    }
                }
            }
        }
        n
    }

    fn adj26(a: [i32; 3], b: [i32; 3]) -> bool {
        a != b && (0..3).all(|k| (a[k] - b[k]).abs() <= 1)
    }

    fn adj6(a: [i32; 3], b: [i32; 3]) -> bool {
        (0..3).map(|k| (a[k] - b[k]).abs()).sum::<i32>() == 1
    }

    fn l1(d: [i32; 3]) -> i32 {
        d[0].abs() + d[1].abs() + d[2].abs()
    }

    /// Brute-force (T26, T̄6) by BFS over coordinates. `complement_in_n26`
    /// takes the complement's 6-components inside N26* instead of N18*.
    fn brute_numbers(nb: u32, complement_in_n26: bool) -> (u32, u32) {
        let inx = |d: [i32; 3]| nb & bit(d) != 0;
        let xs: Vec<_> = cube_offsets().into_iter().filter(|&d| d != [0, 0, 0] && inx(d)).collect();
        let ys: Vec<_> = cube_offsets()
            .into_iter()
            .filter(|&d| d != [0, 0, 0] && !inx(d) && (complement_in_n26 || l1(d) <= 2))
            .collect();
        (bfs_count(&xs, adj26, |_| true), bfs_count(&ys, adj6, |d| l1(d) == 1))
    }

    fn brute_simple(nb: u32) -> bool {
        brute_numbers(nb, false) == (1, 1)
    }

    /// The configuration as a voxel set at `at`, centre forced to `centre`.
    fn config(nb: u32, at: Coord, centre: bool) -> VoxelSet {
        cube_offsets()
            .into_iter()
            .filter(|&d| if d == [0, 0, 0] { centre } else { nb & bit(d) != 0 })
            .map(|d| [at[0] + d[0], at[1] + d[1], at[2] + d[2]])
            .collect()
    }

    fn random_nb(rng: &mut Rng) -> u32 {
        let density = rng.unit();
        let mut m = 0;
        for i in 0..27 {
            if rng.unit() < density {
                m |= 1 << i;
            }
        }
        m
    }

    #[test]
    fn masks() {
        assert_eq!(N6.count_ones(), 6);
        assert_eq!(N18_STAR.count_ones(), 18);
        for d in cube_offsets() {
            let one = bit(d);
            // A single bit dilates to its closed 26 / 6 neighbourhood.
            assert_eq!(dilate26(one), mask_of(|e| (0..3).all(|k| (e[k] - d[k]).abs() <= 1)));
            assert_eq!(dilate6(one), mask_of(|e| l1([e[0] - d[0], e[1] - d[1], e[2] - d[2]]) <= 1));
        }
    }

    #[test]
    fn simple_hand_cases() {
        // Isolated voxel.
        assert!(!is_simple(0));
        assert!(!is_simple(CENTRE));
        // Interior voxel.
        assert!(!is_simple(FULL27));
        assert!(!is_simple(N26_STAR));
        // On a flat face: the half space z ≤ 0.
        assert!(is_simple(mask_of(|d| d[2] <= 0)));
        assert!(is_simple(mask_of(|d| d[0] >= 0)));
        // Middle of a straight line, of a diagonal line; end of a line.
        assert!(!is_simple(bit([0, 0, -1]) | bit([0, 0, 1])));
        assert!(!is_simple(bit([-1, -1, -1]) | bit([1, 1, 1])));
        assert!(!is_simple(bit([-1, 0, 0]) | bit([1, 1, 0])));
        assert!(is_simple(bit([0, 0, 1])));
        assert!(is_simple(bit([1, -1, 1])));
        assert!(is_end_point(bit([1, -1, 1]) | CENTRE));
        // Inside a one-voxel sheet: the two sides are separate.
        assert!(!is_simple(mask_of(|d| d[1] == 0)));
        assert_eq!(topological_numbers(mask_of(|d| d[1] == 0)), (1, 2));
        // The rim of a sheet, and a corner of a cube.
        assert!(is_simple(mask_of(|d| d[1] == 0 && d[0] <= 0)));
        assert!(is_simple(mask_of(|d| d.iter().all(|&v| v >= 0))));
        // Cube minus centre: deleting the centre would open a cavity.
        assert_eq!(topological_numbers(N26_STAR), (1, 0));
        // Two opposite faces only: deleting would split.
        assert_eq!(topological_numbers(bit([0, 0, -1]) | bit([0, 0, 1])), (2, 1));
    }

    #[test]
    fn simple_matches_brute_force_on_random_neighbourhoods() {
        let mut rng = Rng::new(7);
        let mut simple = 0;
        for n in 0..200_000 {
            let nb = random_nb(&mut rng);
            let want = brute_numbers(nb, false);
            assert_eq!(topological_numbers(nb), want, "numbers of {nb:#x}");
            assert_eq!(is_simple(nb), brute_simple(nb), "case {n}: {nb:#x}");
            // The centre bit is ignored.
            assert_eq!(is_simple(nb ^ CENTRE), is_simple(nb));
            simple += is_simple(nb) as u32;
        }
        // Both outcomes are well represented.
        assert!(simple > 20_000 && simple < 180_000, "{simple}");
    }

    /// Simple points must keep the Betti numbers of the configuration; a
    /// non-simple one must change them in all but rare configurations. And
    /// counting the complement in N26* rather than N18* is a different (and
    /// wrong) criterion.
    #[test]
    fn simple_agrees_with_betti_numbers() {
        let mut rng = Rng::new(99);
        let (mut differ_n26, mut n26_wrong, mut equal_betti_nonsimple) = (0u32, 0u32, 0u32);
        for n in 0..20_000 {
            let nb = random_nb(&mut rng);
            let at = [n % 17 - 8, 7, -1];
            let with = betti(&config(nb, at, true));
            let without = betti(&config(nb, at, false));
            let s = is_simple(nb);
            if s {
                assert_eq!(with, without, "simple {nb:#x} changes topology");
            } else if with == without {
                equal_betti_nonsimple += 1;
            }
            let n26 = brute_numbers(nb, true) == (1, 1);
            if n26 != s {
                differ_n26 += 1;
                if n26 && with != without {
                    n26_wrong += 1;
                }
            }
        }
        assert!(equal_betti_nonsimple < 20, "{equal_betti_nonsimple}");
        eprintln!("N26-complement variant differs on {differ_n26}, of which {n26_wrong} change Betti numbers");
        // Every disagreement is the N26* variant calling a point simple whose
        // deletion changes the Betti numbers.
        assert!(differ_n26 > 0 && n26_wrong == differ_n26);
        // A hand-built case where the two criteria differ: the loop of X
        // voxels around the +y face encloses it (T̄6 = 2 in N18*), but the
        // corner (1, 1, 1) joins both sides in N26*.
        let nb =
            [[1, 0, 0], [0, 1, 1], [-1, 1, 0], [0, 1, -1], [-1, 0, 1], [0, -1, 1]].iter().fold(0, |m, &d| m | bit(d));
        assert_eq!(topological_numbers(nb), (1, 3));
        assert_eq!(brute_numbers(nb, true), (1, 1));
        assert!(!is_simple(nb));
        assert_ne!(betti(&config(nb, [0; 3], true)), betti(&config(nb, [0; 3], false)));
    }

    // --- thinning ---------------------------------------------------------

    fn nb_in(s: &VoxelSet, c: Coord) -> u32 {
        mask_of(|d| s.contains([c[0] + d[0], c[1] + d[1], c[2] + d[2]]))
    }

    /// Exact squared-Euclidean distance to the nearest voxel outside `s`
    /// (brute force over the padded box's complement), square-rooted.
    fn brute_df(s: &VoxelSet) -> impl Fn([i32; 3]) -> f32 + Sync {
        let (lo, hi) = s.bbox().unwrap();
        let out: Vec<Coord> =
            raster(lo.map(|v| v - 1), hi.map(|v| v + 1), |x, y, z| !s.contains([x, y, z])).iter().collect();
        let vals: std::collections::HashMap<Coord, f32> = s
            .iter()
            .map(|c| {
                let d2 = out.iter().map(|o| (0..3).map(|k| ((o[k] - c[k]) as i64).pow(2)).sum::<i64>()).min().unwrap();
                (c, (d2 as f32).sqrt())
            })
            .collect();
        move |c| vals.get(&c).copied().unwrap_or(0.0)
    }

    /// Checks the invariants of an anchored thinning.
    fn check(
        domain: &VoxelSet,
        anchors: &VoxelSet,
        df: &(dyn Fn([i32; 3]) -> f32 + Sync),
        protect: Protect,
    ) -> Thinned {
        let t = thin_with_stats(domain, anchors, df, protect);
        let r = &t.set;
        assert_eq!(betti(r), betti(domain), "topology");
        assert!(r.difference(domain).is_empty(), "result within domain");
        for c in r.iter() {
            let nb = nb_in(r, c);
            match protect {
                Protect::Anchors => assert!(anchors.contains(c) || !is_simple(nb), "simple connector at {c:?}"),
                _ => assert!(!is_simple(nb) || is_end_point(nb | CENTRE) || protect == Protect::AnchorsEndsAndSurfaces),
            }
        }
        if protect == Protect::Anchors {
            assert!(anchors.intersection(domain).difference(r).is_empty(), "anchors kept");
        }
        let s = t.stats;
        assert_eq!(s.domain, domain.len());
        assert_eq!(s.anchors, anchors.intersection(domain).len());
        assert_eq!(s.kept, r.len());
        assert_eq!(s.kept + s.deleted + s.deleted_second, s.domain);
        assert_eq!(s.connectors, r.difference(anchors).len());
        t
    }


    fn random_solid(rng: &mut Rng, kind: u64) -> VoxelSet {
        let o = [0; 3].map(|_: i32| (rng.next() % 20) as i32 - 10);
        let n = 12;
        match kind {
            // A union of random balls.
            0 => {
                let balls: Vec<([f64; 3], f64)> = (0..(2 + rng.next() % 4))
                    .map(|_| ([0; 3].map(|_: i32| 2.0 + rng.unit() * 8.0), 1.5 + rng.unit() * 3.0))
                    .collect();
                raster(o, o.map(|v| v + n - 1), |x, y, z| {
                    let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64);
                    balls.iter().any(|(c, r)| (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>() <= r * r)
                })
            }
            // A solid torus, tilted or not.
            1 => {
                let (big, small) = (3.0 + rng.unit() * 1.5, 1.0 + rng.unit() * 1.2);
                let tilt = rng.unit();
                raster(o, o.map(|v| v + n - 1), |x, y, z| {
                    let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64 - 5.5);
                    let (py, pz) = (p[1] * tilt.cos() - p[2] * tilt.sin(), p[1] * tilt.sin() + p[2] * tilt.cos());
                    let q = (p[0] * p[0] + py * py).sqrt() - big;
                    q * q + pz * pz <= small * small
                })
            }
            // A ball with cavities.
            2 => {
                let holes: Vec<[f64; 3]> =
                    (0..(1 + rng.next() % 3)).map(|_| [0; 3].map(|_: i32| 3.5 + rng.unit() * 4.0)).collect();
                raster(o, o.map(|v| v + n - 1), |x, y, z| {
                    let p = [x - o[0], y - o[1], z - o[2]].map(|v| v as f64);
                    let d2 = |c: [f64; 3]| (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>();
                    d2([5.5; 3]) <= 30.0 && holes.iter().all(|&h| d2(h) > 1.1)
                })
            }
            // Random noise, smoothed by a majority vote.
            _ => {
                let density = 0.35 + 0.3 * rng.unit();
                let noise = raster(o, o.map(|v| v + n - 1), |_, _, _| rng.unit() < density);
                raster(o, o.map(|v| v + n - 1), |x, y, z| {
                    let k = cube_offsets().iter().filter(|d| noise.contains([x + d[0], y + d[1], z + d[2]])).count();
                    k >= 13
                })
            }
        }
    }

    #[test]
    fn random_solids_keep_topology_and_anchors() {
        let mut rng = Rng::new(2024);
        let mut seen = std::collections::HashSet::new();
        for case in 0..64 {
            let domain = random_solid(&mut rng, case % 4);
            if domain.is_empty() {
                continue;
            }
            let df = brute_df(&domain);
            // A few random anchors, some outside the domain.
            let (lo, hi) = domain.bbox().unwrap();
            let nanchors = rng.next() % 6;
            let mut anchors: VoxelSet = (0..nanchors)
                .map(|_| [0, 1, 2].map(|k| lo[k] - 1 + (rng.next() % (hi[k] - lo[k] + 3) as u64) as i32))
                .collect();
            if case % 3 == 2 {
                // Many anchors: every k-th voxel of the domain.
                for c in domain.iter().step_by(5 + (rng.next() % 20) as usize) {
                    anchors.insert(c);
                }
            }
            let bt = betti(&domain);
            seen.insert((bt.b0, bt.b1, bt.b2));
            for protect in [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces] {
                let t = check(&domain, &anchors, &df, protect);
                assert!(t.set.len() < domain.len() || domain.len() <= 1, "case {case}");
            }
            // Phase 2 only ever removes voxels from the phase-1 result.
            let one = thin(&domain, &anchors, &df, Protect::Anchors);
            assert!(thin(&domain, &anchors, &df, Protect::AnchorsAndEnds).difference(&one).is_empty());
        }
        assert!(
            seen.iter().any(|s| s.0 > 1) && seen.iter().any(|s| s.1 > 0) && seen.iter().any(|s| s.2 > 0),
            "{seen:?}"
        );
    }

    #[test]
    fn ball_thins_to_its_centre() {
        let domain = ball([0.0; 3], 15.0);
        let anchors: VoxelSet = [[0, 0, 0]].into_iter().collect();
        let df = |c: [i32; 3]| 15.0 - ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
        for protect in [Protect::Anchors, Protect::AnchorsAndEnds] {
            let t = check(&domain, &anchors, &df, protect);
            assert_eq!(t.set.iter().collect::<Vec<_>>(), vec![[0, 0, 0]]);
            assert_eq!(t.stats.connectors, 0);
        }
        // Without anchors a ball still thins to one voxel.
        let t = check(&domain, &VoxelSet::new(), &df, Protect::Anchors);
        assert_eq!(t.set.len(), 1);
    }

    /// A solid torus about the z axis (radii `big`, `small`, voxels) and
    /// its exact depth.
    fn torus(big: f32, small: f32) -> (VoxelSet, impl Fn([i32; 3]) -> f32 + Sync) {
        let (r, h) = ((big + small) as i32 + 1, small as i32 + 1);
        let domain = raster([-r, -r, -h], [r, r, h], |x, y, z| {
            let q = ((x * x + y * y) as f32).sqrt() - big;
            q * q + (z * z) as f32 <= small * small
        });
        let df = move |c: [i32; 3]| {
            let q = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() - big;
            small - (q * q + (c[2] * c[2]) as f32).sqrt()
        };
        (domain, df)
    }

    #[test]
    fn torus_thins_to_a_closed_curve() {
        let big = 16.0f32;
        let (domain, df) = torus(big, 5.0);
        assert_eq!(betti(&domain), b(1, 1, 0));
        let t = check(&domain, &VoxelSet::new(), &df, Protect::Anchors);
        assert_eq!(betti(&t.set), b(1, 1, 0));
        // A thin closed curve near the core circle: every voxel has two or
        // three 26-neighbours, none is simple, and it lies near radius 16.
        for c in t.set.iter() {
            let k = (nb_in(&t.set, c) & N26_STAR).count_ones();
            assert!((2..=3).contains(&k), "{c:?} has {k} neighbours");
            let r = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt();
            assert!((r - big).abs() <= 1.5 && c[2].abs() <= 1, "{c:?}");
        }
        let len = t.set.len() as f32;
        assert!(len > 2.0 * std::f32::consts::PI * big * 0.7 && len < 2.0 * std::f32::consts::PI * big * 1.3, "{len}");
    }

    /// A torus spanning 4 × 4 × 1 tiles: the tiled schedule keeps the
    /// topology, gives a thin closed curve near the core circle, and the
    /// same voxels on one thread as on two.
    #[test]
    fn tiled_schedule_is_thread_count_invariant() {
        let (big, small) = (44.0f32, 12.0f32);
        let n = (big + small) as i32 + 1;
        let domain = raster([-n, -n, -13], [n, n, 13], |x, y, z| {
            let q = ((x * x + y * y) as f32).sqrt() - big;
            q * q + (z * z) as f32 <= small * small
        });
        let df = |c: [i32; 3]| {
            let q = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() - big;
            small - (q * q + (c[2] * c[2]) as f32).sqrt()
        };
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| check(&domain, &VoxelSet::new(), &df, Protect::AnchorsAndEnds))
        };
        let (one, two) = (on(1), on(2));
        assert_eq!(one, two);
        assert_eq!(betti(&one.set), b(1, 1, 0));
        for c in one.set.iter() {
            let r = ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt();
            assert!((r - big).abs() <= 1.5 && c[2].abs() <= 1, "{c:?}");
        }
        let len = one.set.len() as f32;
        assert!(len < 2.0 * std::f32::consts::PI * big * 1.3, "{len}");
    }

    #[test]
    fn hollow_sphere_thins_to_a_closed_surface() {
        let (r1, r2) = (8.0f32, 14.0f32);
        let domain = raster([-15; 3], [15; 3], |x, y, z| {
            let r = ((x * x + y * y + z * z) as f32).sqrt();
            r >= r1 && r <= r2
        });
        assert_eq!(betti(&domain), b(1, 0, 1));
        let df = |c: [i32; 3]| {
            let r = ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
            (r - r1).min(r2 - r) + 1.0
        };
        for protect in [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces] {
            let t = check(&domain, &VoxelSet::new(), &df, protect);
            assert_eq!(betti(&t.set), b(1, 0, 1));
            // Near the mid sphere, and thin: far fewer voxels than the shell.
            for c in t.set.iter() {
                let r = ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
                assert!((r - 11.0).abs() <= 1.8, "{protect:?}: {c:?} at radius {r}");
            }
            let area = 4.0 * std::f32::consts::PI * 11.0 * 11.0;
            assert!((t.set.len() as f32) < 2.0 * area, "{protect:?}: {}", t.set.len());
        }
    }

    /// Box [-12, 12] × [-8, 8] × [-4, 4] with its mid-plane z = 0 marked.
    fn box_and_midplane(thick: i32) -> (VoxelSet, VoxelSet, impl Fn([i32; 3]) -> f32 + Sync) {
        let domain = raster([-12, -8, -4], [12, 8, 4], |_, _, _| true);
        let anchors = raster([-12, -8, -thick], [12, 8, thick], |_, _, _| true);
        let df = |c: [i32; 3]| (12 - c[0].abs()).min(8 - c[1].abs()).min(4 - c[2].abs()) as f32 + 1.0;
        (domain, anchors, df)
    }

    #[test]
    fn box_keeps_its_anchored_mid_plane() {
        let (domain, mid, df) = box_and_midplane(0);
        let t = check(&domain, &mid, &df, Protect::Anchors);
        assert_eq!(t.set, mid, "exactly the mid-plane (a disc needs no connector)");
        // Curve ends only: the sheet erodes from its rim.
        let ends = check(&domain, &mid, &df, Protect::AnchorsAndEnds);
        assert!(ends.set.len() < mid.len() / 4, "{}", ends.set.len());
        // With surfaces frozen the sheet loses at most its rim.
        let surf = check(&domain, &mid, &df, Protect::AnchorsEndsAndSurfaces);
        let inner = raster([-11, -7, 0], [11, 7, 0], |_, _, _| true);
        assert!(surf.set.difference(&mid).is_empty() && inner.difference(&surf.set).is_empty());
        // A three-voxel-thick anchor slab thins to a one-voxel sheet.
        let (domain, slab, df) = box_and_midplane(1);
        let t = check(&domain, &slab, &df, Protect::Anchors);
        assert_eq!(t.set, slab);
        let surf = check(&domain, &slab, &df, Protect::AnchorsEndsAndSurfaces);
        // Near the box's sides the distance order peels the slab before it is
        // thin (the true MA leaves the mid-plane there); inside it is a sheet.
        let core = raster([-7, -3, 0], [7, 3, 0], |_, _, _| true);
        assert!(core.difference(&surf.set).is_empty(), "{}", surf.set.len());
        let ends = check(&domain, &slab, &df, Protect::AnchorsAndEnds);
        assert!(ends.set.len() < core.len() / 2, "{}", ends.set.len());
        for c in surf.set.iter() {
            assert!(
                !(surf.set.contains([c[0], c[1], c[2] + 1]) && surf.set.contains([c[0], c[1], c[2] - 1])),
                "thick at {c:?}"
            );
        }
    }

    #[test]
    fn thick_anchor_tube_thins_to_a_curve() {
        // A cylinder along x of radius 6; anchors: everything within 2 of the axis.
        let domain = raster([-20, -7, -7], [20, 7, 7], |_, y, z| y * y + z * z <= 36);
        let anchors = raster([-18, -2, -2], [18, 2, 2], |_, y, z| y * y + z * z <= 4);
        let df = |c: [i32; 3]| (6.0 - ((c[1] * c[1] + c[2] * c[2]) as f32).sqrt()).min((20 - c[0].abs()) as f32 + 1.0);
        let one = check(&domain, &anchors, &df, Protect::Anchors);
        assert_eq!(one.set, anchors);
        let t = check(&domain, &anchors, &df, Protect::AnchorsAndEnds);
        assert_eq!(betti(&t.set), b(1, 0, 0));
        // A simple curve along the axis: two ends, every other voxel has two neighbours.
        let counts: Vec<u32> = t.set.iter().map(|c| (nb_in(&t.set, c) & N26_STAR).count_ones()).collect();
        assert_eq!(counts.iter().filter(|&&k| k == 1).count(), 2, "{counts:?}");
        assert!(counts.iter().all(|&k| k <= 2), "{counts:?}");
        assert!(t.set.len() >= 28 && t.set.len() <= 40, "{}", t.set.len());
        assert!(t.set.iter().all(|c| c[1].abs() <= 1 && c[2].abs() <= 1));
    }

    #[test]
    fn empty_and_tiny_inputs() {
        let df = |_: [i32; 3]| 0.0f32;
        assert!(thin(&VoxelSet::new(), &VoxelSet::new(), &df, Protect::AnchorsAndEnds).is_empty());
        let one: VoxelSet = [[-8, 0, 7]].into_iter().collect();
        assert_eq!(thin(&one, &VoxelSet::new(), &df, Protect::Anchors), one);
        let two: VoxelSet = [[-8, 0, 7], [-7, 1, 8]].into_iter().collect();
        assert_eq!(thin(&two, &VoxelSet::new(), &df, Protect::Anchors).len(), 1);
        // Ties by coordinate: the first voxel in lexicographic order goes first.
        assert_eq!(thin(&two, &VoxelSet::new(), &df, Protect::Anchors).iter().collect::<Vec<_>>(), vec![[-7, 1, 8]]);
        // Anchors outside the domain are ignored.
        let far: VoxelSet = [[100, 100, 100]].into_iter().collect();
        let t = thin_with_stats(&two, &far, &df, Protect::Anchors);
        assert_eq!((t.stats.anchors, t.set.len()), (0, 1));
        // Negative and equal distances order correctly.
        assert!(key(-1.0, 5) < key(-0.5, 0) && key(-0.0, 9) < key(0.0, 0) && key(0.0, 1) < key(0.0, 2));
        assert!(key(1.0, 0) < key(2.0, 0) && key(f32::INFINITY, 0) > key(1e30, 7));
    }

    #[test]
    fn deterministic_across_thread_pools() {
        let mut rng = Rng::new(5);
        let domain = random_solid(&mut rng, 3);
        let df = brute_df(&domain);
        let anchors: VoxelSet = domain.iter().step_by(37).collect();
        let run = |n: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(|| {
                [Protect::Anchors, Protect::AnchorsAndEnds, Protect::AnchorsEndsAndSurfaces]
                    .map(|p| thin_with_stats(&domain, &anchors, &df, p))
            })
        };
        assert_eq!(run(1), run(2));
    }

    /// Snapshots in memory: every complete one is kept, and the one
    /// [`Snapshots::record`] reads is chosen by the test.
    #[derive(Default)]
    struct Memory {
        every: bool,
        pending: Mutex<std::collections::HashMap<u32, Vec<u32>>>,
        history: Mutex<Vec<std::collections::HashMap<u32, Vec<u32>>>>,
        chosen: Option<std::collections::HashMap<u32, Vec<u32>>>,
        resumed: AtomicBool,
    }

    impl Snapshots for Memory {
        fn interval(&self) -> std::time::Duration {
            if self.every { std::time::Duration::ZERO } else { std::time::Duration::MAX }
        }
        fn record(&self, i: u32) -> Option<Vec<u32>> {
            self.chosen.as_ref()?.get(&i).cloned()
        }
        fn begin(&self) -> bool {
            self.pending.lock().unwrap().clear();
            true
        }
        fn put(&self, i: u32, words: &[u32]) -> bool {
            self.pending.lock().unwrap().insert(i, words.to_vec());
            true
        }
        fn finish(&self) -> bool {
            let done = std::mem::take(&mut *self.pending.lock().unwrap());
            self.history.lock().unwrap().push(done);
            true
        }
        fn resumed(&self) {
            self.resumed.store(true, Relaxed);
        }
    }

    #[test]
    fn resumes_from_any_snapshot_to_the_same_result() {
        // A thick torus over several thinning tiles, anchors scattered in
        // it, both phases.
        let (domain, df) = torus(30.0, 9.0);
        let anchors: VoxelSet = domain.iter().step_by(97).collect();
        let sheet = |c: [i32; 3]| c[0] > 0;
        for protect in [Protect::Anchors, Protect::AnchorsEndsAndSurfaces] {
            let want = thin_resumable(&domain, &anchors, &df, protect, &sheet, 0.25, None);
            let every = Memory { every: true, ..Memory::default() };
            let got = thin_resumable(&domain, &anchors, &df, protect, &sheet, 0.25, Some(&every));
            assert_eq!(got, want, "snapshotting changed the result");
            assert!(!every.resumed.load(Relaxed));
            let history = every.history.into_inner().unwrap();
            assert!(history.len() > 20, "{} snapshots", history.len());
            let phases: std::collections::BTreeSet<u32> = history.iter().map(|h| h[&0][2]).collect();
            let want_phases = if protect == Protect::Anchors { vec![1] } else { vec![1, 2] };
            assert_eq!(phases.into_iter().collect::<Vec<_>>(), want_phases);
            for k in [0, 1, history.len() / 3, history.len() / 2, history.len() - 1] {
                let from = Memory { chosen: Some(history[k].clone()), ..Memory::default() };
                let got = thin_resumable(&domain, &anchors, &df, protect, &sheet, 0.25, Some(&from));
                assert!(from.resumed.load(Relaxed), "snapshot {k} not used");
                assert_eq!(got, want, "resumed from snapshot {k} of {}", history.len());
            }
            // A snapshot of another box, or one without its header (not
            // finished), or with a damaged record, is not used.
            let mut other = history[history.len() / 2].clone();
            other.get_mut(&0).unwrap()[3] += 1;
            let mut headless = history[history.len() / 2].clone();
            headless.remove(&0);
            let mut damaged = history[history.len() / 2].clone();
            damaged.get_mut(&2).unwrap().pop();
            for bad in [other, headless, damaged] {
                let from = Memory { chosen: Some(bad), ..Memory::default() };
                assert_eq!(thin_resumable(&domain, &anchors, &df, protect, &sheet, 0.25, Some(&from)), want);
                assert!(!from.resumed.load(Relaxed));
            }
        }
    }

    /// A 256³ ball with its centre voxel as the only anchor.
    #[test]
    fn ball_256() {
        let r2 = 128.0f64 * 128.0;
        let s = VoxelSet::from_fn([0; 3], [255; 3], |c| {
            let d = c.map(|v| v as f64 - 127.5);
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2
        });
        let anchors: VoxelSet = [[128, 128, 128]].into_iter().collect();
        let df = |c: [i32; 3]| {
            let d = c.map(|v| v as f32 - 127.5);
            128.0 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        };
        let t0 = std::time::Instant::now();
        let t = thin_with_stats(&s, &anchors, &df, Protect::Anchors);
        let dt = t0.elapsed();
        eprintln!("256³ ball: {} voxels thinned in {dt:?}; {:?}", s.len(), t.stats);
        assert_eq!(t.set, anchors);
        assert_eq!(t.stats.deleted, s.len() - 1);
        // The bits live in pages near the thinning front only: the interior
        // starts unallocated (full) and pages behind the front are freed.
        let touched: std::collections::HashSet<Coord> = s.iter().map(|c| c.map(|v| v.div_euclid(PAGE as i32))).collect();
        eprintln!("pages: {} touched by the ball, at most {} allocated", touched.len(), t.stats.peak_pages);
        assert!(t.stats.peak_pages > 0 && t.stats.peak_pages * 2 < touched.len() as u64, "{} of {} pages", t.stats.peak_pages, touched.len());
        // Layers other than `X` only where used: here the queued bits, and
        // the anchor layer of one page (nothing is frozen in this mode).
        let most = t.stats.peak_pages as usize * (PAGE_BYTES + LAYER_BYTES) + LAYER_BYTES;
        assert!(t.stats.peak_page_bytes > 0 && t.stats.peak_page_bytes as usize <= most, "{} bytes, {most} at most", t.stats.peak_page_bytes);
    }

    /// A sheet (z = 0, df 10) with a spur along +z from its centre.
    fn sheet_with_spur(spur_df: impl Fn(i32) -> f32) -> (VoxelSet, impl Fn(Coord) -> f32) {
        let mut set = VoxelSet::new();
        for x in -5..=5 {
            for y in -5..=5 {
                set.insert([x, y, 0]);
            }
        }
        for z in 1..=6 {
            set.insert([0, 0, z]);
        }
        let df = move |c: Coord| if c[2] == 0 { 10.0 } else { spur_df(c[2]) };
        (set, df)
    }

    #[test]
    fn nested_spur_is_pruned_and_topology_kept() {
        // df falls by one per step up the spur: every ball lies in the
        // sheet's centre ball (|v − j| + df(v) = 10).
        let (set, df) = sheet_with_spur(|z| 10.0 - z as f32);
        let (out, stats) = prune_spurs(&set, &df, 0.0);
        assert_eq!(stats.branches, 1);
        // The spur goes but for the voxel that touches the sheet.
        assert_eq!(stats.voxels, 5);
        assert!(out.contains([0, 0, 1]) && !out.contains([0, 0, 2]));
        assert_eq!(betti(&out), betti(&set));
    }

    #[test]
    fn pruning_indexes_only_the_balls_that_can_cover() {
        // A plate (df 10 at its centre, falling outwards) with random spurs
        // going up from it, their df falling at random rates: some are
        // nested in the plate's balls and go, some stick out and stay. At
        // every slack the result is that of the index over the whole set.
        let mut rng = Rng::new(77);
        let (mut pruned, mut kept) = (0, 0);
        for case in 0..16 {
            let mut set = VoxelSet::new();
            let mut spur = std::collections::HashMap::new();
            for x in -10..=10 {
                for y in -10..=10 {
                    set.insert([x, y, 0]);
                }
            }
            for _ in 0..6 {
                let (x, y) = ((rng.next() % 17) as i32 - 8, (rng.next() % 17) as i32 - 8);
                let rate = (rng.next() % 5) as f32 * 0.5;
                for z in 1..=(2 + (rng.next() % 6) as i32) {
                    set.insert([x, y, z]);
                    spur.insert([x, y, z], rate);
                }
            }
            let df = |c: Coord| {
                let plate = 10.0 - ((c[0] * c[0] + c[1] * c[1]) as f32).sqrt() * 0.5;
                spur.get(&[c[0], c[1], c[2]]).map_or(plate, |&r| plate + 1.0 - r * c[2] as f32)
            };
            for slack in [0.0, 0.5, 2.0] {
                let (out, stats) = prune_spurs(&set, &df, slack);
                pruned += stats.branches;
                kept += stats.ends - stats.branches;
                assert_eq!((out.clone(), stats), prune_spurs_indexed(&set, &df, slack, false), "case {case}, slack {slack}");
                assert_eq!(betti(&out), betti(&set));
            }
        }
        assert!(pruned > 10 && kept > 10, "{pruned} branches pruned, {kept} ends kept");
    }

    /// A one-voxel sheet (a 21 × 13 plate) with a curve hanging off it and
    /// a closed loop: erosion removes the shallow rim band and the shallow
    /// tail, keeps the deep core, and keeps the topology (the loop stays).
    #[test]
    fn shallow_rims_erode_and_topology_stays() {
        let plate = raster([-10, -6, 0], [10, 6, 0], |_, _, _| true);
        let tail = raster([11, 0, 0], [16, 0, 0], |_, _, _| true);
        let ring = raster([-3, -3, 5], [3, 3, 5], |x, y, _| x.abs() == 3 || y.abs() == 3);
        let stem = raster([3, 0, 1], [3, 0, 4], |_, _, _| true);
        let set: VoxelSet = plate.iter().chain(tail.iter()).chain(ring.iter()).chain(stem.iter()).collect();
        // Depth grows away from the plate's rim; the tail and the ring are shallow.
        let df = |c: Coord| if c[2] == 0 && c[0] <= 10 { (10 - c[0].abs()).min(6 - c[1].abs()) as f32 + 1.0 } else { 1.0 };
        let (out, deleted) = erode_shallow(&set, &df, 3.0, &|_| 3.0);
        assert_eq!(betti(&out), betti(&set));
        assert_eq!(betti(&out), b(1, 1, 0));
        assert!(tail.iter().all(|c| !out.contains(c)), "the shallow tail goes");
        let core = raster([-8, -4, 0], [8, 4, 0], |_, _, _| true);
        assert!(core.iter().all(|c| out.contains(c)), "the deep core stays");
        assert!(raster([-10, -6, 0], [10, 6, 0], |x, y, _| x.abs() == 10 || y.abs() == 6).iter().all(|c| !out.contains(c)));
        assert_eq!(deleted, set.len() - out.len());
        // Nothing is shallower than 0: nothing goes.
        assert_eq!(erode_shallow(&set, &df, 0.0, &|_| 0.0).0, set);
    }

    /// A free curve of constant depth keeps its length; a chain of balls
    /// each nested in the next, bent off its end, goes; a loop stays.
    #[test]
    fn nested_ends_of_free_curves_are_trimmed() {
        let line = raster([0, 0, 0], [20, 0, 0], |_, _, _| true);
        let chain = raster([20, 1, 0], [20, 4, 0], |_, _, _| true);
        // Out of the line's balls (whose corners, nested, would go).
        let ring = raster([-3, -3, 20], [3, 3, 20], |x, y, _| x.abs() == 3 || y.abs() == 3);
        let set: VoxelSet = line.iter().chain(chain.iter()).chain(ring.iter()).collect();
        let df = |c: Coord| if c[2] == 0 { 10.0 - c[1] as f32 } else { 2.0 };
        let (out, deleted) = trim_nested_ends(&set, &df, 0.3);
        let want: VoxelSet = line.iter().chain(ring.iter()).collect();
        assert_eq!(out, want);
        assert_eq!(deleted, chain.len());
        // Depth falling by less than 1 − slack a voxel: the end stays.
        let slope = |c: Coord| if c[2] == 0 { 10.0 - 0.6 * c[1] as f32 } else { 2.0 };
        assert_eq!(trim_nested_ends(&set, &slope, 0.3).0, set);
    }

    /// A depth of its own per voxel: the plate's right half erodes to depth
    /// 5, its left half to 3, and each voxel is asked once.
    #[test]
    fn shallow_rims_erode_to_each_voxels_depth() {
        let plate = raster([-10, -6, 0], [10, 6, 0], |_, _, _| true);
        let df = |c: Coord| (10 - c[0].abs()).min(6 - c[1].abs()) as f32 + 1.0;
        let asked = std::sync::Mutex::new(Vec::new());
        let depth = |c: Coord| {
            asked.lock().unwrap().push(c);
            if c[0] >= 0 { 5.0 } else { 3.0 }
        };
        let (out, deleted) = erode_shallow(&plate, &df, 5.0, &depth);
        assert_eq!(betti(&out), b(1, 0, 0));
        assert_eq!(deleted, plate.len() - out.len());
        for c in plate.iter() {
            let keep = df(c) >= if c[0] >= 0 { 5.0 } else { 3.0 };
            assert_eq!(out.contains(c), keep, "{c:?} (df {})", df(c));
        }
        let mut asked = asked.into_inner().unwrap();
        let n = asked.len();
        asked.sort();
        asked.dedup();
        assert_eq!(asked.len(), n, "each voxel's depth is asked once");
        assert!(asked.iter().all(|&c| df(c) < 5.0), "only voxels shallower than the cap are asked");
    }

    #[test]
    fn branches_that_carry_shape_stay() {
        // Constant df: the spur is a tube sticking out of the sheet's balls.
        let (set, df) = sheet_with_spur(|_| 10.0);
        let (out, stats) = prune_spurs(&set, &df, 1.5);
        assert_eq!((stats.branches, stats.voxels), (0, 0));
        assert_eq!(out, set);
        // Nested up to a protrusion of 1 voxel above z = 1 (whose voxel
        // stays, touching the sheet): kept at slack 0.5, pruned at 1.5.
        let (set, df) = sheet_with_spur(|z| if z == 1 { 9.0 } else { 11.0 - z as f32 });
        assert_eq!(prune_spurs(&set, &df, 0.5).1.voxels, 0);
        assert_eq!(prune_spurs(&set, &df, 1.5).1.voxels, 5);
        // A free curve (no junction) stays whatever its balls.
        let line: VoxelSet = (0..10).map(|x| [x, 0, 0]).collect();
        let (out, _) = prune_spurs(&line, &|_| 1.0, 100.0);
        assert_eq!(out, line);
    }
}
