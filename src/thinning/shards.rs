//! Thinning by shards on shifted grids with frozen borders (DESIGN §2.2),
//! for a domain wider than one shard along some axis.
//!
//! **Shards.** The lattice is cut into cubes of `S³` voxels laid from the
//! domain's lowest corner; pass `k` (0 … 3) shifts that decomposition by
//! `k·S/4` along all three axes. In a pass every shard meeting the set
//! runs the first phase (anchored thinning) on its own part, on a grid of
//! its own, with today's rule (anchors, increasing DF, the buckets and
//! tiles of [`super::schedule`]), and keeps its *frozen border* as anchors:
//! its voxels on a face across which the set has a voxel (the layer outside
//! the face, edges and corners included, meets the set when the pass
//! starts).
//!
//! **Why shards are independent.** A voxel a shard may delete is either
//! two voxels inside its faces or on a face with nothing of the set across
//! it; so its 26-neighbourhood is the shard's own, and no voxel another
//! shard deletes or reads changes under it (the set only shrinks). Each
//! shard's result is the one it gets alone: the shards of a pass run at
//! once, in any order, and every deletion is of a point simple in the whole
//! set, so the result keeps the domain's topology.
//!
//! **Rounds.** Every voxel is free in one of the four passes (each of its
//! coordinates lies on the seam of at most one, as `S/4` is at least two).
//! Passes cycle until none has work: after a pass, a shard of pass `j` runs
//! again only when a block within one voxel of its box lost a voxel since
//! pass `j` last ran it, other than by its own deletions; the others would
//! give the same result again. The result is a fixed point of the whole
//! set: every voxel left is an anchor or not simple.
//!
//! **The second phase** (the anchors thinned too) runs in one global order
//! over the first phase's result, the anchors and their connectors: its
//! work and memory follow the axis, not the volume, and a seam there would
//! move the curve it leaves inside a thick tube of anchors.

use std::collections::{BTreeMap, BTreeSet};

use rayon::prelude::*;

use crate::tree::{Coord, LEAF_DIM};
use crate::voxelset::VoxelSet;

use super::pages::Grid;
use super::schedule::Mode;
use super::{initial_state, load, read_back, second_phase_queue, ThinStats, Thinned};
use std::sync::atomic::Ordering::Relaxed;

/// Shard index along each axis (of one pass's decomposition).
type Shard = [i32; 3];

/// One pass's decomposition: shards of edge `size` from `origin`.
#[derive(Clone, Copy)]
struct Decomposition {
    origin: Coord,
    size: i32,
}

impl Decomposition {
    /// Pass `k` of the shards of edge `size` laid from `lo`.
    fn pass(lo: Coord, size: i32, k: usize) -> Self {
        Decomposition { origin: lo.map(|v| v + k as i32 * (size / 4)), size }
    }

    fn shard_of(&self, c: Coord) -> Shard {
        [0, 1, 2].map(|a| (c[a] - self.origin[a]).div_euclid(self.size))
    }

    /// The inclusive box of shard `s`.
    fn bounds(&self, s: Shard) -> (Coord, Coord) {
        let lo = [0, 1, 2].map(|a| self.origin[a] + s[a] * self.size);
        (lo, lo.map(|v| v + self.size - 1))
    }

    /// `set` cut into its shards.
    fn split(&self, set: &VoxelSet) -> BTreeMap<Shard, VoxelSet> {
        let mut parts: BTreeMap<Shard, VoxelSet> = BTreeMap::new();
        for (o, b) in set.blocks() {
            let (first, last) = (self.shard_of(o), self.shard_of(o.map(|v| v + LEAF_DIM - 1)));
            if first == last {
                parts.entry(first).or_default().insert_block(o, b);
                continue;
            }
            for sx in first[0]..=last[0] {
                for sy in first[1]..=last[1] {
                    for sz in first[2]..=last[2] {
                        let s = [sx, sy, sz];
                        let (lo, hi) = self.bounds(s);
                        let mut m = crate::voxelset::box_mask(o, lo, hi);
                        for w in 0..8 {
                            m.words[w] &= b.words[w];
                        }
                        if !m.is_empty() {
                            parts.entry(s).or_default().insert_block(o, &m);
                        }
                    }
                }
            }
        }
        parts
    }

    /// The voxels of `part` (shard `s`'s share of `set`) on its frozen
    /// border: on a face across which `set` has a voxel.
    fn frozen_border(&self, s: Shard, part: &VoxelSet, set: &VoxelSet) -> VoxelSet {
        let (lo, hi) = self.bounds(s);
        let mut out = VoxelSet::new();
        for a in 0..3 {
            for (face, across) in [(lo[a], lo[a] - 1), (hi[a], hi[a] + 1)] {
                // The layer outside the face, one voxel wider on each side.
                let (mut slo, mut shi) = (lo.map(|v| v - 1), hi.map(|v| v + 1));
                slo[a] = across;
                shi[a] = across;
                if !set.meets_box(slo, shi) {
                    continue;
                }
                let (mut flo, mut fhi) = (lo, hi);
                flo[a] = face;
                fhi[a] = face;
                out.extend_from(&part.within(flo, fhi));
            }
        }
        out
    }

    /// The shards whose box, grown by one voxel, meets block `o`.
    fn shards_near_block(&self, o: Coord) -> impl Iterator<Item = Shard> {
        let (first, last) = (self.shard_of(o.map(|v| v - 1)), self.shard_of(o.map(|v| v + LEAF_DIM)));
        (first[0]..=last[0]).flat_map(move |x| (first[1]..=last[1]).flat_map(move |y| (first[2]..=last[2]).map(move |z| [x, y, z])))
    }
}

/// The shards of a pass that must run when it comes round again: those
/// near a block that lost a voxel since the pass last ran, other than by
/// their own deletions; `None` for every shard (the pass has not run
/// yet). Its size follows the shards, not the blocks.
type Dirty = Option<BTreeSet<Shard>>;

/// One shard's work in one pass.
struct Outcome {
    set: VoxelSet,
    stats: ThinStats,
    /// Per pass, the shards near a block that lost a voxel (see [`Dirty`]).
    due: [BTreeSet<Shard>; 4],
}

/// The thinning of `domain` by shards of edge `size` (see the module
/// docs), in the phases `protect` asks for.
pub(super) fn thin_sharded(
    domain: &VoxelSet,
    anchors: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    sheet: &(dyn Fn([i32; 3]) -> bool + Sync),
    protect: super::Protect,
    step: f32,
    size: i32,
) -> Thinned {
    let Some((lo, _)) = domain.bbox() else {
        return Thinned { set: VoxelSet::new(), stats: ThinStats::default() };
    };
    let anchors = anchors.intersection(domain);
    let mut stats = ThinStats { domain: domain.len(), anchors: anchors.len(), ..ThinStats::default() };
    let mut set = domain.clone();
    let mut dirty: [Dirty; 4] = [None, None, None, None];
    let passes = [0, 1, 2, 3].map(|j| Decomposition::pass(lo, size, j));
    let mut k = 0;
    while dirty.iter().any(|d| d.as_ref().is_none_or(|d| !d.is_empty())) {
        let d = passes[k];
        let mut parts = d.split(&set);
        let run: Vec<Shard> = match dirty[k].take() {
            None => parts.keys().copied().collect(),
            Some(due) => due.into_iter().filter(|s| parts.contains_key(s)).collect(),
        };
        let anchor_parts = d.split(&anchors);
        let empty = VoxelSet::new();
        let outcomes: Vec<(Shard, Outcome)> = run
            .par_iter()
            .map(|&s| {
                let part = &parts[&s];
                let mut keep = d.frozen_border(s, part, &set);
                keep.extend_from(anchor_parts.get(&s).unwrap_or(&empty));
                (s, thin_shard(part, &keep, df, step, &passes, (k, s)))
            })
            .collect();
        drop(anchor_parts);
        dirty[k] = Some(BTreeSet::new());
        for (s, o) in outcomes {
            stats.deleted += o.stats.deleted;
            stats.pops += o.stats.pops;
            stats.peak_pages = stats.peak_pages.max(o.stats.peak_pages);
            stats.peak_page_bytes = stats.peak_page_bytes.max(o.stats.peak_page_bytes);
            for (due, more) in dirty.iter_mut().zip(o.due) {
                if let Some(due) = due {
                    due.extend(more);
                }
            }
            parts.insert(s, o.set);
        }
        set = VoxelSet::new();
        for p in parts.into_values() {
            set.extend_from(&p);
        }
        k = (k + 1) % 4;
    }
    if let (Some(mode), Some((lo, hi))) = (protect.second_phase(), set.bbox()) {
        let mut g = Grid::new(lo, hi, step);
        let mut second = ThinStats::default();
        load(&mut g, &mut second, &set, &VoxelSet::new());
        let heap = second_phase_queue(&g, &mut second, df, sheet, mode);
        g.run(heap, df, sheet, mode, &mut second, 2, None, None);
        set = read_back(&g, &set);
        stats.deleted_second = second.deleted_second;
        stats.frozen = second.frozen;
        stats.pops += second.pops;
        stats.peak_pages = stats.peak_pages.max(g.peak.load(Relaxed) as u64);
        stats.peak_page_bytes = stats.peak_page_bytes.max(g.peak_bytes.load(Relaxed) as u64);
    }
    stats.kept = set.len();
    stats.connectors = set.difference(&anchors).len();
    Thinned { set, stats }
}

/// The first phase of thinning of one shard's `part`, on a grid of its
/// own, never deleting a voxel of `keep` (its anchors and frozen border);
/// `(k, s)` names the shard, its pass among `passes`.
fn thin_shard(
    part: &VoxelSet,
    keep: &VoxelSet,
    df: &(dyn Fn([i32; 3]) -> f32 + Sync),
    step: f32,
    passes: &[Decomposition; 4],
    (k, s): (usize, Shard),
) -> Outcome {
    let (lo, hi) = part.bbox().expect("a shard that meets the set");
    let mut g = Grid::new(lo, hi, step);
    let mut stats = ThinStats::default();
    let heap = initial_state(&mut g, &mut stats, part, keep, df);
    g.run(heap, df, &|_| true, Mode::Anchored, &mut stats, 1, None, None);
    let set = read_back(&g, part);
    // What the shard deleted is due again in every pass near it: in its
    // own for the shards around it (a block two shards changed makes both
    // due), in the others for all of them.
    let mut due: [BTreeSet<Shard>; 4] = Default::default();
    for (o, b) in part.blocks() {
        if set.block(o) != *b {
            for (j, d) in passes.iter().enumerate() {
                due[j].extend(d.shards_near_block(o).filter(|&t| j != k || t != s));
            }
        }
    }
    stats.peak_pages = g.peak.load(Relaxed) as u64;
    stats.peak_page_bytes = g.peak_bytes.load(Relaxed) as u64;
    Outcome { set, stats, due }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_parts_are_disjoint_and_cover_the_set() {
        let set = VoxelSet::from_fn([-13, -5, 2], [40, 21, 37], |c| (c[0] * 7 + c[1] * 3 + c[2]) % 5 != 0);
        let d = Decomposition { origin: [-13, -5, 2], size: 16 };
        let parts = d.split(&set);
        assert!(parts.len() > 8);
        let mut total = 0;
        for (s, p) in &parts {
            let (lo, hi) = d.bounds(*s);
            assert!(p.iter().all(|c| (0..3).all(|a| c[a] >= lo[a] && c[a] <= hi[a])), "shard {s:?} holds a voxel outside");
            total += p.len();
        }
        assert_eq!(total, set.len());
        let mut union = VoxelSet::new();
        parts.values().for_each(|p| union.extend_from(p));
        assert_eq!(union, set);
    }

    #[test]
    fn box_masks_match_voxel_tests() {
        let o = [8, -16, 0];
        for (lo, hi) in [([9, -14, 3], [20, -9, 5]), ([0, 0, 0], [3, 3, 3]), ([10, -16, 7], [10, -9, 7])] {
            let m = crate::voxelset::box_mask(o, lo, hi);
            for n in 0..crate::tree::LEAF_VOXELS {
                let c = crate::tree::leaf_voxel(o, n);
                assert_eq!(m.get(n), (0..3).all(|a| c[a] >= lo[a] && c[a] <= hi[a]), "{c:?} in {lo:?}..={hi:?}");
            }
        }
    }

    #[test]
    fn a_frozen_border_only_faces_the_set() {
        let set = VoxelSet::from_fn([0, 0, 0], [40, 9, 9], |_| true);
        let d = Decomposition { origin: [0, 0, 0], size: 16 };
        let parts = d.split(&set);
        // The middle shard has the set across both x faces only.
        let border = d.frozen_border([1, 0, 0], &parts[&[1, 0, 0]], &set);
        let want = VoxelSet::from_fn([16, 0, 0], [31, 9, 9], |c| c[0] == 16 || c[0] == 31);
        assert_eq!(border, want);
    }
}
