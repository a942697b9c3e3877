//! Exact k-d trees over weighted points ([`BallTree`]): max_m (w_m − |p − m|)
//! and max_m exp(−|p − m|² / 2σ_m²), best first, pruned by bounds that are
//! never below the values they bound, so no point that can win is skipped.
//! The points are any [`Points`]: f64 positions, or voxel centres kept as
//! their lattice coordinates ([`Lattice`]).

use glam::DVec3;

use crate::geom::{f32_down, f32_up};
use crate::lattice::lattice_point;
use crate::tree::Coord;

/// `v` in the order `order` (consumed, so it is freed on return).
fn permuted<T: Copy>(v: Vec<T>, order: &[u32]) -> Vec<T> {
    order.iter().map(|&j| v[j as usize]).collect()
}

/// The centres a [`BallTree`] is built over: any points, or voxel centres
/// stored as their lattice coordinates (12 bytes a point instead of 24).
pub trait Points: Sync + Send {
    /// Number of points.
    fn len(&self) -> usize;
    /// True when there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Point `j` in world coordinates.
    fn at(&self, j: usize) -> DVec3;
    /// The points in the order `order`.
    fn permute(self, order: &[u32]) -> Self;
}

impl Points for Vec<DVec3> {
    fn len(&self) -> usize {
        Vec::len(self)
    }
    #[inline]
    fn at(&self, j: usize) -> DVec3 {
        self[j]
    }
    fn permute(self, order: &[u32]) -> Self {
        permuted(self, order)
    }
}

/// Voxel centres: voxel `c` is the world point `c · voxel_size`, computed
/// as [`crate::lattice::GridSpec::world`] does, so a tree over a lattice answers exactly as
/// one over the same points in f64.
pub struct Lattice {
    coords: Vec<Coord>,
    voxel_size: f64,
}

impl Lattice {
    /// The voxels `coords` of a lattice with spacing `voxel_size`.
    pub fn new(coords: Vec<Coord>, voxel_size: f64) -> Self {
        Lattice { coords, voxel_size }
    }

    /// The voxels, in the lattice's order.
    pub fn coords(&self) -> &[Coord] {
        &self.coords
    }
}

impl Points for Lattice {
    fn len(&self) -> usize {
        self.coords.len()
    }
    #[inline]
    fn at(&self, j: usize) -> DVec3 {
        lattice_point(self.coords[j], self.voxel_size)
    }
    fn permute(self, order: &[u32]) -> Self {
        Lattice { coords: permuted(self.coords, order), voxel_size: self.voxel_size }
    }
}

/// A k-d tree over weighted points answering max_m (w_m − |p − m|) exactly
/// (best-first, pruned by each node's largest weight).
pub struct BallTree<P: Points = Vec<DVec3>> {
    pos: P,
    weight: Vec<f64>,
    /// Empty when the tree was built without Gaussian widths.
    sigma: Vec<f64>,
    nodes: Vec<Node>,
}

/// A node: its points' box and two bounds over them, in f32 rounded
/// outwards (44 bytes, not 80): the bounds stay bounds, so no point that can
/// win is skipped, and every value is computed in f64 from the points
/// themselves. A [`BallTree`]'s `bound` is (largest weight, largest σ);
/// an index that keeps its own values per point chooses its own two.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    pub(crate) bound: [f32; 2],
    /// Leaf: points `start..end`; inner: children at `left`, `left + 1`.
    start: u32,
    end: u32,
    left: u32,
}

impl Node {
    fn is_leaf(&self) -> bool {
        self.end - self.start <= LEAF_SIZE as u32 || self.left == 0
    }

    /// Squared distance from `p` to the node's box.
    pub(crate) fn box_dist2(&self, p: DVec3) -> f64 {
        let (lo, hi) = (DVec3::from(self.lo.map(f64::from)), DVec3::from(self.hi.map(f64::from)));
        (lo - p).max(DVec3::ZERO).max(p - hi).length_squared()
    }
}

const LEAF_SIZE: usize = 8;

/// Nodes of a [`BallTree`] over `n` points: nodes of more than
/// [`LEAF_SIZE`] points split at `n / 2`. Only O(log n) sizes occur, each
/// at most two per level.
fn node_count(n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    // (size, how many nodes of that size) on the current level.
    let mut level: Vec<(usize, usize)> = vec![(n, 1)];
    let mut total = 0;
    while !level.is_empty() {
        let mut next: Vec<(usize, usize)> = Vec::new();
        for &(size, count) in &level {
            total += count;
            if size > LEAF_SIZE {
                for half in [size / 2, size - size / 2] {
                    match next.iter_mut().find(|(s, _)| *s == half) {
                        Some(e) => e.1 += count,
                        None => next.push((half, count)),
                    }
                }
            }
        }
        level = next;
    }
    total
}

impl<P: Points> BallTree<P> {
    /// Builds the tree over `pos` with weights `weight` (ball radii), without
    /// Gaussian widths ([`Self::max_gaussian`] then panics).
    pub fn new(pos: P, weight: Vec<f64>) -> Self {
        Self::with_sigma(pos, weight, Vec::new())
    }

    /// Builds the tree with Gaussian widths `sigma` too (for
    /// [`Self::max_gaussian`]); `sigma` may be empty, as for [`Self::new`].
    pub fn with_sigma(pos: P, weight: Vec<f64>, sigma: Vec<f64>) -> Self {
        assert_eq!(pos.len(), weight.len());
        assert!(sigma.is_empty() || pos.len() == sigma.len());
        let (nodes, order) = build_nodes(&pos, |idx| {
            let (mut mw, mut ms) = (f64::NEG_INFINITY, 0.0f64);
            for &j in idx {
                mw = mw.max(weight[j as usize]);
                if let Some(&sj) = sigma.get(j as usize) {
                    ms = ms.max(sj);
                }
            }
            [f32_up(mw), f32_up(ms)]
        });
        // One array at a time, each dropped once permuted, so that the three
        // are never copied at once.
        let pos = pos.permute(&order);
        let weight = permuted(weight, &order);
        let sigma = if sigma.is_empty() { sigma } else { permuted(sigma, &order) };
        BallTree { pos, weight, sigma, nodes }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// max_m (w_m − |p − m|), or −∞ without points. Exact.
    pub fn max_reach(&self, p: DVec3) -> f64 {
        self.argmax_reach(p).map_or(f64::NEG_INFINITY, |(v, _, _)| v)
    }

    /// The maximum of w_m − |p − m| with the point attaining it:
    /// `(value, m, w_m)`; `None` without points. Ties go to the point the
    /// (deterministic) traversal meets first.
    pub fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)> {
        let (v, j) =
            best_first(&self.nodes, f64::NEG_INFINITY, |_, n| n.bound[0] as f64 - n.box_dist2(p).sqrt(), |j| self.weight[j] - (p - self.pos.at(j)).length())?;
        Some((v, self.pos.at(j), self.weight[j]))
    }

    /// max_m exp(−|p − m|² / 2σ_m²) over the points (0 without points);
    /// points with σ = 0 count only at their own position.
    pub fn max_gaussian(&self, p: DVec3) -> f64 {
        assert!(self.is_empty() || !self.sigma.is_empty(), "max_gaussian on a tree built without Gaussian widths");
        best_first(&self.nodes, 0.0, |_, n| gauss(n.box_dist2(p), n.bound[1] as f64), |j| gauss((p - self.pos.at(j)).length_squared(), self.sigma[j]))
            .map_or(0.0, |(v, _)| v)
    }

    /// Every point with w_m − |p − m| ≥ `t`, as (position, weight), in tree order.
    pub fn reaching(&self, p: DVec3, t: f64) -> Vec<(DVec3, f64)> {
        let mut out = Vec::new();
        in_tree_order(
            &self.nodes,
            |_, n| (n.bound[0] as f64) - n.box_dist2(p).sqrt() >= t,
            |j| {
                let m = self.pos.at(j);
                if self.weight[j] - (p - m).length() >= t {
                    out.push((m, self.weight[j]));
                }
            },
        );
        out
    }

    /// Brute-force max_m (w_m − |p − m|), the reference for tests.
    pub fn max_reach_brute(&self, p: DVec3) -> f64 {
        self.weight.iter().enumerate().map(|(j, w)| w - (p - self.pos.at(j)).length()).fold(f64::NEG_INFINITY, f64::max)
    }
}

/// exp(−d² / 2σ²) for a squared distance `d2`; with σ = 0, 1 at the
/// centre and 0 elsewhere.
pub(crate) fn gauss(d2: f64, s: f64) -> f64 {
    if s > 0.0 {
        (-d2 / (2.0 * s * s)).exp()
    } else if d2 == 0.0 {
        1.0
    } else {
        0.0
    }
}

/// The nodes of a k-d tree over `pos` and the points' order in it: a node
/// of more than [`LEAF_SIZE`] points splits at the median of its box's
/// longest axis (ties by index, so the tree is deterministic); `bound`
/// gives a node's two bounds from its points' indices.
pub(crate) fn build_nodes<P: Points>(pos: &P, bound: impl Fn(&[u32]) -> [f32; 2]) -> (Vec<Node>, Vec<u32>) {
    let mut order: Vec<u32> = (0..pos.len() as u32).collect();
    // Sized once: grown by doubling, the node list (44 bytes a node, a
    // node per three points or so) could hold twice its size.
    let mut nodes = Vec::with_capacity(node_count(pos.len()));
    if pos.is_empty() {
        return (nodes, order);
    }
    nodes.push(Node { lo: [0.0; 3], hi: [0.0; 3], bound: [0.0; 2], start: 0, end: pos.len() as u32, left: 0 });
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let (s, e) = (nodes[i].start as usize, nodes[i].end as usize);
        let idx = &mut order[s..e];
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for &j in idx.iter() {
            let q = pos.at(j as usize);
            lo = lo.min(q);
            hi = hi.max(q);
        }
        nodes[i].lo = lo.to_array().map(f32_down);
        nodes[i].hi = hi.to_array().map(f32_up);
        nodes[i].bound = bound(idx);
        if e - s <= LEAF_SIZE {
            continue;
        }
        let ext = hi - lo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = (e - s) / 2;
        idx.select_nth_unstable_by(mid, |&a, &b| pos.at(a as usize)[axis].total_cmp(&pos.at(b as usize)[axis]).then(a.cmp(&b)));
        let left = nodes.len();
        nodes[i].left = left as u32;
        let m = (s + mid) as u32;
        nodes.push(Node { start: s as u32, end: m, ..nodes[i] });
        nodes.push(Node { start: m, end: e as u32, ..nodes[i] });
        stack.push(left);
        stack.push(left + 1);
    }
    (nodes, order)
}

/// Exact maximum of `value` over the points of `nodes`, best first: a node
/// is skipped when its `bound` (an upper bound of `value` over the node)
/// cannot beat the best found so far, starting from `floor`. Returns
/// (max, index), or `None` when nothing exceeds `floor`. Ties go to the
/// point met first.
pub(crate) fn best_first(nodes: &[Node], floor: f64, bound: impl Fn(usize, &Node) -> f64, value: impl Fn(usize) -> f64) -> Option<(f64, usize)> {
    if nodes.is_empty() {
        return None;
    }
    let mut best = floor;
    let mut arg = None;
    let mut stack: Vec<(usize, f64)> = vec![(0, bound(0, &nodes[0]))];
    while let Some((i, b)) = stack.pop() {
        if b <= best {
            continue;
        }
        let n = &nodes[i];
        if n.is_leaf() {
            for j in n.start as usize..n.end as usize {
                let v = value(j);
                if v > best {
                    best = v;
                    arg = Some(j);
                }
            }
            continue;
        }
        let (l, r) = (n.left as usize, n.left as usize + 1);
        let (bl, br) = (bound(l, &nodes[l]), bound(r, &nodes[r]));
        // Push the weaker child first so the stronger is popped next.
        if bl > br {
            stack.push((r, br));
            stack.push((l, bl));
        } else {
            stack.push((l, bl));
            stack.push((r, br));
        }
    }
    arg.map(|j| (best, j))
}

/// Calls `visit` with every point of the leaves that `keep` lets through,
/// descending only into kept nodes, in tree order (left before right).
pub(crate) fn in_tree_order(nodes: &[Node], keep: impl Fn(usize, &Node) -> bool, mut visit: impl FnMut(usize)) {
    if nodes.is_empty() {
        return;
    }
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = &nodes[i];
        if !keep(i, n) {
            continue;
        }
        if n.is_leaf() {
            (n.start as usize..n.end as usize).for_each(&mut visit);
        } else {
            stack.push(n.left as usize + 1);
            stack.push(n.left as usize);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Rng;

    #[test]
    fn node_count_is_the_tree_size() {
        let mut s = Rng::new(3);
        for n in [0usize, 1, 8, 9, 17, 100, 1000, 4097] {
            let pos: Vec<DVec3> = (0..n).map(|_| DVec3::new(s.unit(), s.unit(), s.unit())).collect();
            let t = BallTree::new(pos, vec![1.0; n]);
            assert_eq!(t.nodes.len(), node_count(n), "{n} points");
            assert_eq!(t.nodes.capacity(), t.nodes.len(), "{n} points");
        }
    }

    #[test]
    fn ball_tree_matches_brute_force() {
        let mut s = Rng::new(99);
        let pos: Vec<DVec3> = (0..3000).map(|_| DVec3::new(s.unit(), s.unit(), s.unit()) * 10.0).collect();
        let w: Vec<f64> = (0..3000).map(|i| if i == 17 { 30.0 } else { s.unit() }).collect();
        let sig: Vec<f64> = w.iter().map(|x| x / 3.0).collect();
        let t = BallTree::with_sigma(pos.clone(), w.clone(), sig.clone());
        for _ in 0..500 {
            let p = DVec3::new(s.unit(), s.unit(), s.unit()) * 40.0 - 15.0;
            assert_eq!(t.max_reach(p), t.max_reach_brute(p));
            let g = pos.iter().zip(&sig).map(|(m, s)| (-(p - *m).length_squared() / (2.0 * s * s)).exp()).fold(0.0, f64::max);
            assert!((t.max_gaussian(p) - g).abs() <= 1e-15 * g.max(1.0));
        }
    }
}
