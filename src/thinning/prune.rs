//! Pruning of a thinned axis: nested spurs ([`prune_spurs`]), shallow
//! rims under declared noise ([`erode_shallow`]) and curve ends nested
//! within ε ([`trim_nested_ends`]); only simple voxels are removed.

use rayon::prelude::*;

use crate::tree::Coord;
use crate::voxelset::VoxelSet;

use super::simple::{is_branch_end, is_simple, N26_STAR};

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
            shallow.iter().map(|&(_, c)| c).filter(|&c| out.contains(c) && !known.contains_key(&c) && is_simple(out.neighbourhood(c))).collect();
        known.extend(ask.par_iter().map(|&c| (c, depth(c))).collect::<Vec<_>>());
        let before = deleted;
        for &(d, c) in &shallow {
            if out.contains(c) && is_simple(out.neighbourhood(c)) && d < *known.entry(c).or_insert_with(|| depth(c)) {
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
        let ends: Vec<Coord> = out.iter().filter(|&c| is_branch_end(out.neighbourhood(c))).collect();
        let before = deleted;
        for e in ends {
            let n = out.neighbourhood(e);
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

/// Removes *nested spurs* of a thinned set: curve branches whose medial
/// balls all lie inside the union of the other medial balls, up to `slack`.
///
/// A branch starts at a curve end point `e` (one 26-neighbour, or two that
/// touch each other) and grows by geodesic layers (the unvisited neighbours
/// of the previous layer) while a layer is one voxel or two adjacent ones;
/// it stops at the first layer that is not (a junction, or a sheet). The
/// last curve-like layer touches the junction and stays, unless it is the
/// end itself (a twig of one voxel). The branch is
/// removed when every voxel `v` on it has
/// `df(v) ≤ max_m (df(m) − |v − m|) + slack` over the voxels `m` of the set
/// off the branch, that is when its
/// ball `B(v, df(v))` lies in the union of the other balls grown by `slack`:
/// the branch adds next to nothing to the shape the medial balls describe.
/// Such spurs are what a boundary bump grows (the ball of a bump's branch
/// slides inwards into the parent's balls); branches that carry shape (a
/// limb, a tapering fin, a tube of constant `df`) stick out at their far end
/// and stay. Free curves (no junction) always stay. Removal goes from the
/// end inwards and deletes simple points only, so the topology is kept.
/// Coordinates, `df` and `slack` are in voxels. One pass; callers repeat it
/// while it removes something.
pub fn prune_spurs(set: &VoxelSet, df: &(dyn Fn(Coord) -> f32 + Sync), slack: f64) -> (VoxelSet, PruneStats) {
    prune_spurs_indexed(set, df, slack, true)
}

/// [`prune_spurs`], its covering balls indexed over only the voxels that
/// can cover a branch (`near`) or over the whole set (the reference).
/// What reads `set` alone runs in parallel (the ends, their walks, the
/// covering tests), in the order the removals are then made one by one.
pub(super) fn prune_spurs_indexed(set: &VoxelSet, df: &(dyn Fn(Coord) -> f32 + Sync), slack: f64, near: bool) -> (VoxelSet, PruneStats) {
    let mut out = set.clone();
    let mut stats = PruneStats::default();
    let ends = set.par_filter(|c| is_branch_end(set.neighbourhood(c)));
    stats.ends = ends.len() as u64;
    let nbrs = |c: Coord| {
        let n = set.neighbourhood(c) & N26_STAR;
        (0..27u32).filter(move |j| n >> j & 1 == 1).map(move |j| [c[0] + (j / 9) as i32 - 1, c[1] + ((j / 3) % 3) as i32 - 1, c[2] + (j % 3) as i32 - 1])
    };
    let adjacent = |a: Coord, b: Coord| (0..3).all(|k| (a[k] - b[k]).abs() <= 1);
    // A layer continues a curve when it is one voxel or two adjacent ones.
    let curve_like = |l: &[Coord]| l.len() == 1 || (l.len() == 2 && adjacent(l[0], l[1]));
    let branch = |e: Coord| -> Option<Vec<Coord>> {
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
            return None;
        }
        // The last layer touches the junction and may be part of the curve
        // the branch hangs from: it stays, and covers (unless it is the end
        // itself, a twig of one voxel).
        if path.len() > layer.len() {
            path.truncate(path.len() - layer.len());
        }
        Some(path)
    };
    let branches: Vec<Vec<Coord>> = ends.par_iter().filter_map(|&e| branch(e)).collect();
    drop(ends);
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
        let coverers = set.par_filter(|m| !near || probe.max_reach(at(m)) >= -(df(m) as f64) - 1e-6);
        let weights = coverers.iter().map(|&c| df(c) as f64).collect();
        crate::spatial::BallTree::new(crate::spatial::Lattice::new(coverers, 1.0), weights)
    };
    let covered: Vec<bool> = branches
        .par_iter()
        .map(|path| {
            let on_path: std::collections::HashSet<Coord> = path.iter().copied().collect();
            let covered = |v: Coord| balls.reaching(at(v), df(v) as f64 - slack).iter().any(|(m, _)| !on_path.contains(&[m.x as i32, m.y as i32, m.z as i32]));
            path.iter().all(|&v| covered(v))
        })
        .collect();
    for (path, covered) in branches.iter().zip(covered) {
        if !covered {
            continue;
        }
        let mut removed = 0;
        for &v in path {
            if !out.contains(v) || !is_simple(out.neighbourhood(v)) {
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
