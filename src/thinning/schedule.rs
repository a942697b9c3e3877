//! **Parallel schedule.** Deletions run per tile of 32³ voxels, in buckets
//! of distance one `step` wide (a quarter voxel), tiles of one of 8 colours (the parities of
//! the tile coordinates) at a time and in parallel; see `Grid::run`. Within
//! a bucket the order is by tile rather than strictly by distance, which is
//! the only difference from the sequential algorithm (with one tile they
//! coincide). The result depends on the schedule only, never on the rayon
//! pool's size or on hashing order (tested).

use std::collections::BinaryHeap;
use std::sync::Mutex;

use rayon::prelude::*;

use super::pages::{Grid, Layer, AXIS_BITS, AXIS_MASK, SX, SY};
use super::simple::{is_end_point, is_simple, topological_numbers, N26_STAR, N6};
use super::snapshot::{Snapshot, Snapshotter};
use super::ThinStats;

/// Heap key: `df` as order-preserving bits, then the voxel's index in its
/// tile (x-major, z fastest, so within a tile index order is lexicographic
/// coordinate order; every tile has its own heap).
#[inline]
pub(super) fn key(d: f32, i: usize) -> u64 {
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
pub(super) enum Mode {
    /// Phase 1: delete simple non-anchors.
    Anchored,
    /// Phase 2: delete simple voxels that are not curve end points.
    Ends,
    /// Phase 2, freezing surface-interior points.
    EndsAndSurfaces,
}

/// Edge of the thinning tiles, voxels (see [`Grid::run`]).
pub(super) const TILE: usize = 32;

/// Distance buckets between two returns of freed memory to the system
/// ([`crate::memory::release_free`]).
const TRIM_EVERY: u64 = 32;

/// Per position `j` of a 27-bit neighbourhood, its face neighbours that
/// lie in the neighbourhood too, without the centre.
const INNER_FACES: [u32; 27] = {
    let mut m = [0u32; 27];
    let mut j = 0;
    while j < 27 {
        let d = [(j / 9) as i32 - 1, ((j / 3) % 3) as i32 - 1, (j % 3) as i32 - 1];
        let mut a = 0;
        while a < 3 {
            let mut s = -1;
            while s <= 1 {
                let mut e = d;
                e[a] += s;
                let inside = e[0].abs() <= 1 && e[1].abs() <= 1 && e[2].abs() <= 1;
                let k = ((e[0] + 1) * 9 + (e[1] + 1) * 3 + (e[2] + 1)) as u32;
                if inside && k != 13 {
                    m[j] |= 1 << k;
                }
                s += 2;
            }
            a += 1;
        }
        j += 1;
    }
    m
};

impl Grid {
    /// Whether the voxel `q` at position `j` (not a face) of the
    /// neighbourhood `nb` of a voxel borders: has a face neighbour outside
    /// `X` ([`Grid::is_border`]), its face neighbours inside `nb` read from
    /// it, the others, one per axis along which `q` is offset, from the
    /// grid.
    #[inline]
    pub(super) fn borders_beyond(&self, q: usize, j: u32, nb: u32) -> bool {
        let inner = INNER_FACES[j as usize];
        if nb & inner != inner {
            return true;
        }
        let d = [j / 9, (j / 3) % 3, j % 3];
        let step = [SX, SY, 1];
        (0..3).any(|a| match d[a] {
            0 => !self.get(Layer::X, q - step[a]),
            2 => !self.get(Layer::X, q + step[a]),
            _ => false,
        })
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

    /// Marks voxel `i` (with distance `d`) queued; returns its tile and the
    /// key for that tile's list.
    pub(super) fn queued_key(&self, i: usize, d: f32) -> (usize, u64) {
        self.set(Layer::Queued, i, true);
        let (t, local) = self.tile_of(i);
        (t, !key(d, local))
    }

    /// One empty key list per tile, for [`Grid::run`]'s `initial`.
    pub(super) fn tile_lists(&self) -> Vec<Vec<u64>> {
        vec![Vec::new(); self.tiles.iter().product::<usize>()]
    }

    /// Deletes per `mode` until no queued voxel is left, starting from the
    /// heap keys `initial` (one list per tile, [`Grid::tile_lists`]),
    /// counting into `stats` (deletions as those of `phase`, 1 or 2),
    /// snapshotting the state between buckets to `snap` when its interval
    /// has passed, and telling `front` the smallest queued distance every
    /// [`TRIM_EVERY`] buckets ([`super::ThinOptions::front`]).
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
    ///
    /// The whole loop runs on a worker of the pool (`rayon::scope`): a
    /// parallel loop started from a thread outside the pool hands its work
    /// over and sleeps until the workers are done, a pair of wake-ups that
    /// a loop per colour per bucket would pay thousands of times.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run(
        &mut self,
        initial: Vec<Vec<u64>>,
        df: &(dyn Fn([i32; 3]) -> f32 + Sync),
        sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
        mode: Mode,
        stats: &mut ThinStats,
        phase: u32,
        snap: Option<&mut Snapshotter>,
        front: Option<&(dyn Fn(f32) + Sync)>,
    ) {
        rayon::scope(|_| {
            let mut snap = snap;
            let ntiles = self.tiles.iter().product::<usize>();
            debug_assert_eq!(initial.len(), ntiles);
            let queues: Vec<Mutex<BinaryHeap<u64>>> = initial.into_iter().map(|h| Mutex::new(BinaryHeap::from(h))).collect();
            let top = |t: usize| queues[t].lock().expect("thinning heap").peek().map(|k| !k);
            let [_, n1, n2] = self.tiles;
            let colour = |t: usize| ((t / (n1 * n2)) & 1) << 2 | ((t / n2 % n1) & 1) << 1 | ((t % n2) & 1);
            // The tiles that may hold queued voxels, per colour: every tile
            // whose heap is not empty is among them, because a heap fills only
            // in a run of its own tile or of one of its 26 neighbours, whose
            // neighbours join the list after the run. Scanning these finds what
            // scanning every tile would, in work in proportion to the front.
            let mut live: Vec<Vec<usize>> = vec![Vec::new(); 8];
            let mut is_live = vec![false; ntiles];
            for t in (0..ntiles).filter(|&t| top(t).is_some()) {
                is_live[t] = true;
                live[colour(t)].push(t);
            }
            let mut buckets = 0u64;
            // Each bucket starts at the smallest queued distance; tiles found
            // empty leave the lists.
            loop {
                let mut first = None;
                for tiles in &mut live {
                    tiles.retain(|&t| match top(t) {
                        Some(k) => {
                            first = Some(first.map_or(k, |f: u64| f.min(k)));
                            true
                        }
                        None => {
                            is_live[t] = false;
                            false
                        }
                    });
                }
                let Some(first) = first else { break };
                // Pages, layers, heap capacity and cached DF blocks come and go
                // as the front moves; the allocator keeps what is freed unless
                // told.
                buckets += 1;
                if buckets.is_multiple_of(TRIM_EVERY) {
                    if let Some(front) = front {
                        front(key_distance(first));
                    }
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
                    for c in 0..8 {
                        live[c].sort_unstable();
                        let active: Vec<usize> = live[c].iter().copied().filter(|&t| top(t).is_some_and(|k| k <= bound)).collect();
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
                        for &t in &active {
                            for n in self.tile_neighbours(t) {
                                if !is_live[n] {
                                    is_live[n] = true;
                                    live[colour(n)].push(n);
                                }
                            }
                        }
                        self.free_empty(&active);
                    }
                    if !ran {
                        break;
                    }
                }
            }
        });
    }

    /// The tiles next to tile `t` (faces, edges and corners).
    fn tile_neighbours(&self, t: usize) -> impl Iterator<Item = usize> {
        let [n0, n1, n2] = self.tiles;
        let at = [t / (n1 * n2), t / n2 % n1, t % n2];
        (0..27).filter(|&j| j != 13).filter_map(move |j| {
            let d = [j / 9, j / 3 % 3, j % 3];
            let c: [usize; 3] = [0, 1, 2].map(|a| (at[a] + d[a]).wrapping_sub(1));
            (c[0] < n0 && c[1] < n1 && c[2] < n2).then(|| (c[0] * n1 + c[1]) * n2 + c[2])
        })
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
            // Neighbours that cannot be queued are passed over a layer's
            // neighbourhood at a time; the loop sets bits of `q` only.
            let mut rest = nb & N26_STAR;
            match mode {
                Mode::Anchored => rest &= !self.layer_neighbourhood(Layer::Anchor, i) & !self.layer_neighbourhood(Layer::Queued, i),
                Mode::Ends => rest &= !self.layer_neighbourhood(Layer::Queued, i),
                Mode::EndsAndSurfaces => rest &= !self.layer_neighbourhood(Layer::Frozen, i),
            }
            while rest != 0 {
                let j = rest.trailing_zeros();
                rest &= rest - 1;
                let q = (i as isize + self.offsets[j as usize]) as usize;
                // Persistence: a surface-interior point, queued or not, is
                // frozen the moment it appears.
                if mode == Mode::EndsAndSurfaces && topological_numbers(self.neighbourhood(q)).1 >= 2 && sheet(self.coord(q)) {
                    self.set(Layer::Frozen, q, true);
                    frozen += 1;
                    continue;
                }
                // A face neighbour of `i` borders it now that `i` is gone.
                if (mode != Mode::EndsAndSurfaces || !self.get(Layer::Queued, q)) && (N6 >> j & 1 == 1 || self.borders_beyond(q, j, nb)) {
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
