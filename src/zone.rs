//! Stage: kernel width and medial zone (DESIGN §2.3–§2.4).
//!
//! Each MA point m carries a kernel width DFker(m) and is the centre of a
//! Gaussian G_m(p) = exp(−|p − m|² / 2σ_m²). A voxel p is in the medial zone
//! when max_m G_m(p) ≥ τ, i.e. when |p − m| ≤ R_m = σ_m·sqrt(−2 ln τ) for some
//! m: the zone is a union of balls. With the default σ rule
//! σ_m = DFker / sqrt(−2 ln τ), R_m = DFker exactly; the thesis rule
//! σ_m = DFker / 3 is kept as an option.
//!
//! **Exact search.** The zone's signed function F(p) = max_m (R_m − |p − m|)
//! (positive inside, and minus the exact distance to the union of balls
//! outside) is evaluated with a k-d tree over the kernel centres whose nodes
//! carry their largest radius, so a node is skipped only when
//! R_max(node) − dist(p, node) cannot beat what is already found: no kernel
//! that can contain p is ever skipped, however far its centre. F is
//! 1-Lipschitz, so tiles and leaves whose centre value is far enough from 0
//! are decided whole ([`crate::distance::field_sdf`]).

use glam::DVec3;

use std::sync::Arc;

use crate::distance::{field_sdf, field_sdf_spilled, Field, SdfStats};
use crate::lattice::GridSpec;
use crate::geom::{f32_down, f32_up};
use crate::store::{Spill, SpilledTree, StoreError};
use crate::voxelset::VoxelSet;
use crate::medial::MaPoint;
use crate::progress::Progress;
use crate::tree::{Coord, Tree, LEAF_VOXELS};

mod index;
pub use index::{IndexView, KernelIndex, KernelRule, KernelView, Kernels};

/// Kernel width rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DfkerMode {
    /// DFker = γ · DF.
    Linear,
    /// DFker = γ (γ^k DF + (1 − γ)^k DFexp), DFexp = β2 (exp(β1 DF) − 1),
    /// β1 = 2 / max DF, β2 = max DF / (e² − 1) (the thesis' default).
    Mixed {
        /// The exponent k ≥ 2.
        k: f64,
    },
}

impl DfkerMode {
    /// Name as on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            DfkerMode::Linear => "linear",
            DfkerMode::Mixed { .. } => "mixed",
        }
    }
}

/// How σ follows from DFker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SigmaRule {
    /// σ = DFker / sqrt(−2 ln τ): the ball radius is exactly DFker.
    Exact,
    /// σ = DFker / 3 (the thesis): radius ≈ 1.012·DFker at τ = 0.01.
    Thesis,
}

impl SigmaRule {
    /// Name as on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            SigmaRule::Exact => "exact",
            SigmaRule::Thesis => "thesis",
        }
    }

    /// σ for kernel width `dfker` and threshold `tau`.
    pub fn sigma(&self, dfker: f64, tau: f64) -> f64 {
        match self {
            SigmaRule::Exact => dfker / (-2.0 * tau.ln()).sqrt(),
            SigmaRule::Thesis => dfker / 3.0,
        }
    }

    /// Ball radius R = σ·sqrt(−2 ln τ) for kernel width `dfker`.
    pub fn radius(&self, dfker: f64, tau: f64) -> f64 {
        match self {
            SigmaRule::Exact => dfker,
            SigmaRule::Thesis => dfker / 3.0 * (-2.0 * tau.ln()).sqrt(),
        }
    }
}

/// DFker for one point, given the largest DF over the MA points.
pub fn dfker(df: f64, max_df: f64, gamma: f64, mode: DfkerMode) -> f64 {
    match mode {
        DfkerMode::Linear => gamma * df,
        DfkerMode::Mixed { k } => {
            if max_df <= 0.0 {
                return 0.0;
            }
            let beta1 = 2.0 / max_df;
            let beta2 = max_df / (std::f64::consts::E.powi(2) - 1.0);
            let dfexp = beta2 * ((beta1 * df).exp() - 1.0);
            gamma * (gamma.powf(k) * df + (1.0 - gamma).powf(k) * dfexp)
        }
    }
}

/// Kernel widths of all MA points for one γ; with `regularize`, replaced by
/// their largest 1-Lipschitz minorant over the points,
/// r(m) = min over m' of (r(m') + |m − m'|) (the envelope condition |∇r| ≤ 1).
/// `voxel_size` places the points' voxels in the world.
pub fn kernel_widths(points: &[MaPoint], voxel_size: f64, gamma: f64, mode: DfkerMode, regularize: bool) -> Vec<f64> {
    let max_df = points.iter().map(|m| m.df as f64).fold(0.0, f64::max);
    let w: Vec<f64> = points.iter().map(|m| dfker(m.df as f64, max_df, gamma, mode)).collect();
    if !regularize {
        return w;
    }
    // min_m' (w' + |m − m'|) = −max_m' (−w' − |m − m'|).
    let neg: Vec<f64> = w.iter().map(|x| -x).collect();
    let tree = BallTree::new(Lattice::of(points, voxel_size), neg);
    points.iter().map(|m| -tree.max_reach(m.pos(voxel_size))).collect()
}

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
/// as [`GridSpec::world`] does, so a tree over a lattice answers exactly as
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

    /// The voxels of MA points.
    pub fn of(points: &[MaPoint], voxel_size: f64) -> Self {
        Self::new(points.iter().map(|m| m.coord).collect(), voxel_size)
    }
}

impl Points for Lattice {
    fn len(&self) -> usize {
        self.coords.len()
    }
    #[inline]
    fn at(&self, j: usize) -> DVec3 {
        crate::lattice::lattice_point(self.coords[j], self.voxel_size)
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
/// themselves. A [`BallTree`]'s `bound` is (largest weight, largest σ); a
/// [`KernelIndex`]'s is (largest DF, smallest DF), exact.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    bound: [f32; 2],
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
    fn box_dist2(&self, p: DVec3) -> f64 {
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
        // One array at a time, each dropped once permuted: at 6·10⁶ points
        // all three copied at once would add 240 MB to the peak.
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
        let (v, j) = best_first(
            &self.nodes,
            f64::NEG_INFINITY,
            |_, n| n.bound[0] as f64 - n.box_dist2(p).sqrt(),
            |j| self.weight[j] - (p - self.pos.at(j)).length(),
        )?;
        Some((v, self.pos.at(j), self.weight[j]))
    }

    /// max_m exp(−|p − m|² / 2σ_m²) over the points (0 without points);
    /// points with σ = 0 count only at their own position.
    pub fn max_gaussian(&self, p: DVec3) -> f64 {
        assert!(self.is_empty() || !self.sigma.is_empty(), "max_gaussian on a tree built without Gaussian widths");
        best_first(
            &self.nodes,
            0.0,
            |_, n| gauss(n.box_dist2(p), n.bound[1] as f64),
            |j| gauss((p - self.pos.at(j)).length_squared(), self.sigma[j]),
        )
        .map_or(0.0, |(v, _)| v)
    }

    /// Every point with w_m − |p − m| ≥ `t`, as (position, weight), in tree order.
    pub fn reaching(&self, p: DVec3, t: f64) -> Vec<(DVec3, f64)> {
        let mut out = Vec::new();
        in_tree_order(&self.nodes, |_, n| (n.bound[0] as f64) - n.box_dist2(p).sqrt() >= t, |j| {
            let m = self.pos.at(j);
            if self.weight[j] - (p - m).length() >= t {
                out.push((m, self.weight[j]));
            }
        });
        out
    }

    /// Brute-force max_m (w_m − |p − m|), the reference for tests.
    pub fn max_reach_brute(&self, p: DVec3) -> f64 {
        self.weight.iter().enumerate().map(|(j, w)| w - (p - self.pos.at(j)).length()).fold(f64::NEG_INFINITY, f64::max)
    }
}

/// exp(−d² / 2σ²) for a squared distance `d2`; with σ = 0, 1 at the
/// centre and 0 elsewhere.
fn gauss(d2: f64, s: f64) -> f64 {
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
fn build_nodes<P: Points>(pos: &P, bound: impl Fn(&[u32]) -> [f32; 2]) -> (Vec<Node>, Vec<u32>) {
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
        let axis = if ext.x >= ext.y && ext.x >= ext.z { 0 } else if ext.y >= ext.z { 1 } else { 2 };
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
fn best_first(nodes: &[Node], floor: f64, bound: impl Fn(usize, &Node) -> f64, value: impl Fn(usize) -> f64) -> Option<(f64, usize)> {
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
fn in_tree_order(nodes: &[Node], keep: impl Fn(usize, &Node) -> bool, mut visit: impl FnMut(usize)) {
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

/// Narrow-band level set of the union of one γ's kernel balls: outside,
/// −F where F = max_m (R_m − |p − m|) is the exact distance to the union;
/// inside, the distance to its boundary from [`inside_distance`]. Voxels on
/// a ball's sphere (F = 0, G_m = τ) are in the zone: their value is −0,
/// inside under the closed-set convention of
/// [`crate::voxelset::VoxelSet::inside_of`]. Each tile of the search takes
/// its own view of the kernels; fails only when mapping one does.
pub fn zone_level_set(kernels: &Kernels, spec: &GridSpec, half_width: f64, progress: &dyn Progress) -> Result<(Tree, SdfStats), StoreError> {
    let field = ZoneField::new(kernels, half_width * spec.voxel_size);
    let out = field_sdf(&field, spec, half_width, progress);
    field.finish().map(|()| out)
}

/// [`zone_level_set`] with each lower node's leaves written to `spill` as
/// it is finished (the PMC per output tile, [`field_sdf_spilled`]); also
/// gives the zone's voxels (value ≤ 0). With a `checkpoint`, every
/// finished tile is kept there and a tile kept by an earlier, killed run is
/// taken from it instead of searched again (as the distance stage's are).
pub fn zone_level_set_spilled(
    kernels: &Kernels,
    spec: &GridSpec,
    half_width: f64,
    progress: &dyn Progress,
    spill: &Arc<Spill>,
    checkpoint: Option<&dyn crate::medial::TileCheckpoint>,
) -> Result<(SpilledTree, SdfStats, VoxelSet), StoreError> {
    let field = ZoneField::new(kernels, half_width * spec.voxel_size);
    let out = field_sdf_spilled(&field, spec, half_width, progress, spill, checkpoint);
    field.finish()?;
    out
}

/// Distance from `p`, inside the union of balls, to the union's boundary.
///
/// F(p) (the depth in the deepest ball) is a lower bound; it is exact when
/// the deepest ball's foot point x = m + R·(p − m)/|p − m| lies on the
/// boundary (no other ball covers it). Otherwise the nearest boundary point
/// is on another sphere, on the circle where two spheres meet, or at a point
/// where three meet: the balls covering rejected candidates are gathered (at
/// most [`MAX_SPHERES`]) and their feet, pairwise circles and triple points
/// tried, each candidate checked to lie outside every ball with one exact
/// query. The result is the nearest valid candidate (a point of the
/// boundary, so an upper bound, exact when the gathered balls include those
/// through the nearest boundary point) and never below F(p); without any
/// valid candidate it falls back to F(p).
pub fn inside_distance(kernels: &dyn BallSet, p: DVec3, tol: f64) -> f64 {
    let Some((f, m, r)) = kernels.argmax_reach(p) else { return 0.0 };
    let mut spheres: Vec<(DVec3, f64)> = vec![(m, r)];
    let mut tried: Vec<DVec3> = Vec::new();
    let mut best = f64::INFINITY;
    let mut check = |x: DVec3, spheres: &mut Vec<(DVec3, f64)>, best: &mut f64| {
        if tried.iter().any(|t| (*t - x).length_squared() <= tol * tol) {
            return;
        }
        tried.push(x);
        let d = (p - x).length();
        if d >= *best {
            return;
        }
        match kernels.argmax_reach(x) {
            Some((v, mc, rc)) if v > tol => {
                if spheres.len() < MAX_SPHERES && !spheres.iter().any(|s| s.0 == mc && s.1 == rc) {
                    spheres.push((mc, rc));
                }
            }
            _ => *best = d,
        }
    };
    let mut done = 0;
    while done < spheres.len() {
        let n = spheres.len();
        for i in done..n {
            let (mi, ri) = spheres[i];
            if let Some(x) = sphere_foot(p, mi, ri) {
                check(x, &mut spheres, &mut best);
            }
            for j in 0..i {
                if let Some(x) = circle_foot(p, spheres[j], (mi, ri)) {
                    check(x, &mut spheres, &mut best);
                }
                for k in 0..j {
                    for x in sphere_vertices(spheres[k], spheres[j], (mi, ri)).into_iter().flatten() {
                        check(x, &mut spheres, &mut best);
                    }
                }
            }
        }
        done = n;
    }
    if best.is_finite() { best.max(f) } else { f }
}

/// How many spheres [`inside_distance`] gathers at most.
pub const MAX_SPHERES: usize = 6;

/// Nearest point to `p` on the sphere (m, r); `None` when p is its centre.
fn sphere_foot(p: DVec3, m: DVec3, r: f64) -> Option<DVec3> {
    let d = p - m;
    let l = d.length();
    (l > 0.0).then(|| m + d * (r / l))
}

/// The (up to two) points where three spheres meet (trilateration).
fn sphere_vertices((m1, r1): (DVec3, f64), (m2, r2): (DVec3, f64), (m3, r3): (DVec3, f64)) -> [Option<DVec3>; 2] {
    let d = (m2 - m1).length();
    if d == 0.0 {
        return [None, None];
    }
    let ex = (m2 - m1) / d;
    let i = ex.dot(m3 - m1);
    let ey = m3 - m1 - ex * i;
    let j = ey.length();
    if j == 0.0 {
        return [None, None];
    }
    let ey = ey / j;
    let ez = ex.cross(ey);
    let x = (r1 * r1 - r2 * r2 + d * d) / (2.0 * d);
    let y = (r1 * r1 - r3 * r3 + i * i + j * j) / (2.0 * j) - i / j * x;
    let z2 = r1 * r1 - x * x - y * y;
    if z2 < 0.0 {
        return [None, None];
    }
    let base = m1 + ex * x + ey * y;
    let z = z2.sqrt();
    [Some(base + ez * z), Some(base - ez * z)]
}

/// Nearest point to `p` on the circle where spheres a and b meet.
fn circle_foot(p: DVec3, (m1, r1): (DVec3, f64), (m2, r2): (DVec3, f64)) -> Option<DVec3> {
    let axis = m2 - m1;
    let d = axis.length();
    if d == 0.0 {
        return None;
    }
    let u = axis / d;
    let a = (d * d + r1 * r1 - r2 * r2) / (2.0 * d);
    let rr = r1 * r1 - a * a;
    if rr <= 0.0 {
        return None;
    }
    let c = m1 + u * a;
    let w = (p - c) - u * (p - c).dot(u);
    let wl = w.length();
    let dir = if wl > 0.0 { w / wl } else { u.any_orthonormal_vector() };
    Some(c + dir * rr.sqrt())
}

/// A set of balls that answers the exact arg-max of R_m − |p − m|.
pub trait BallSet {
    /// `(value, centre, radius)` of the ball maximising R − |p − m|.
    fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)>;
}

impl<P: Points> BallSet for BallTree<P> {
    fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)> {
        BallTree::argmax_reach(self, p)
    }
}

/// A short list of balls, searched by brute force.
struct BallList<'a>(&'a [(DVec3, f64)]);

impl BallSet for BallList<'_> {
    fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)> {
        let mut best: Option<(f64, DVec3, f64)> = None;
        for &(m, r) in self.0 {
            let d2 = (p - m).length_squared();
            if best.is_some_and(|b| !may_exceed(r, d2, b.0)) {
                continue;
            }
            let v = r - d2.sqrt();
            if best.is_none_or(|b| v > b.0) {
                best = Some((v, m, r));
            }
        }
        best
    }
}

/// False only when `r − √d2`, as f64 computes it, is at most `b`: the ball
/// (radius `r`, squared distance `d2`) cannot beat `b`, and its square root
/// need not be taken. `r ≤ b` settles it (the length is never negative);
/// otherwise `t = r − b > 0` (a difference of distinct floats keeps its
/// sign, and is within 2⁻⁵³ of the exact r − b), and a rounded √d2 of at
/// least t(1 + 2⁻⁵²) makes the rounded `r − √d2` at most `b`, which
/// `d2 > t²(1 + 10⁻¹²)` guarantees with a wide margin for every rounding on
/// the way (not used for `t` so small that `t²` underflows).
#[inline]
fn may_exceed(r: f64, d2: f64, b: f64) -> bool {
    let t = r - b;
    t > 0.0 && (t < 1e-100 || d2 <= t * t * (1.0 + 1e-12))
}

/// −F as a [`Field`] over one γ's kernels; every tile gets a
/// [`TileZone`] with a view of its own. The first failure to map a view is
/// kept (the tile is then taken as outside) and returned by
/// [`ZoneField::finish`].
struct ZoneField<'a> {
    kernels: &'a Kernels<'a>,
    band: f64,
    error: std::sync::Mutex<Option<StoreError>>,
}

impl<'a> ZoneField<'a> {
    fn new(kernels: &'a Kernels<'a>, band: f64) -> Self {
        ZoneField { kernels, band, error: std::sync::Mutex::new(None) }
    }

    fn fail(&self, e: StoreError) {
        self.error.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(e);
    }

    fn finish(self) -> Result<(), StoreError> {
        self.error.into_inner().unwrap_or_else(|e| e.into_inner()).map_or(Ok(()), Err)
    }
}

impl Field for ZoneField<'_> {
    fn value(&self, p: DVec3) -> f64 {
        match self.kernels.view() {
            Ok(view) => -view.max_reach(p),
            Err(e) => {
                self.fail(e);
                f64::INFINITY
            }
        }
    }

    fn lipschitz(&self) -> f64 {
        1.0
    }

    fn for_tile(&self, _origin: Coord) -> Option<Box<dyn Field + '_>> {
        match self.kernels.view() {
            Ok(view) => Some(Box::new(TileZone { kernels: view, band: self.band })),
            Err(e) => {
                self.fail(e);
                Some(Box::new(crate::distance::FnField { f: |_| f64::INFINITY, lipschitz: 1.0 }))
            }
        }
    }
}

/// −F for one tile, with a whole-leaf evaluation by sub-blocks: with F(c)
/// at a sub-block's centre and every voxel of it within ρ of c, only kernels with
/// R_m − |c − m| ≥ F(c) − 2ρ can attain the maximum at any voxel of the leaf
/// (F(v) ≥ F(c) − ρ and R_m − |v − m| ≤ R_m − |c − m| + ρ), so those are
/// gathered once and the sub-block's voxels are maximised over them alone.
///
/// Inside band voxels then get [`inside_distance`] from a local list: every
/// ball that can cover a point within the band of the sub-block satisfies
/// R_m − |c − m| > −(ρ + band), so that list answers all its queries exactly.
struct TileZone<'a> {
    kernels: KernelView<'a>,
    band: f64,
}

/// Edge of the sub-blocks a leaf is evaluated by (a divisor of 8).
const SUB_BLOCK: i32 = 4;

impl Field for TileZone<'_> {
    fn value(&self, p: DVec3) -> f64 {
        -self.kernels.max_reach(p)
    }

    fn lipschitz(&self) -> f64 {
        1.0
    }

    fn leaf_values(&self, spec: &GridSpec, origin: Coord, _centre_value: f64, _reach: f64, out: &mut [f64; LEAF_VOXELS]) {
        // Sub-blocks of S³ voxels: a smaller ρ gathers far fewer candidates.
        const S: i32 = SUB_BLOCK;
        let h = spec.voxel_size;
        let half = (S - 1) as f64 / 2.0;
        let rho = half * 3f64.sqrt() * h;
        let per = 8 / S;
        for sub in 0..per * per * per {
            let o = [origin[0] + S * (sub / (per * per)), origin[1] + S * (sub / per % per), origin[2] + S * (sub % per)];
            let c = spec.world(o) + DVec3::splat(half * h);
            let fc = self.kernels.max_reach(c);
            let cand = self.kernels.reaching(c, fc - 2.0 * rho - 1e-9 * h);
            let mut near: Option<Vec<(DVec3, f64)>> = None;
            for x in 0..S {
                for y in 0..S {
                    for z in 0..S {
                        let v = [o[0] + x, o[1] + y, o[2] + z];
                        let p = spec.world(v);
                        let best = cand.iter().map(|&(m, w)| w - (p - m).length()).fold(f64::NEG_INFINITY, f64::max);
                        let value = if best > 0.0 && best < self.band {
                            let list = near.get_or_insert_with(|| self.kernels.reaching(c, -(rho + self.band) - 1e-9 * h));
                            -inside_distance(&BallList(list), p, 1e-7 * h)
                        } else {
                            -best
                        };
                        out[crate::tree::leaf_offset(v)] = value;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Rng;

    #[test]
    fn dfker_hand_values() {
        // Linear.
        assert_eq!(dfker(2.0, 4.0, 0.5, DfkerMode::Linear), 1.0);
        // Mixed, max DF 4, DF 2, γ 0.5, k 2: β1 = 0.5, β2 = 4/(e²−1),
        // DFexp = β2 (e − 1), DFker = 0.5 (0.25·2 + 0.25·DFexp).
        let e = std::f64::consts::E;
        let dfexp = 4.0 / (e * e - 1.0) * (e - 1.0);
        let want = 0.5 * (0.25 * 2.0 + 0.25 * dfexp);
        assert!((dfker(2.0, 4.0, 0.5, DfkerMode::Mixed { k: 2.0 }) - want).abs() < 1e-15);
        // At the maximum DFexp = max DF, so γ = 1 or any γ gives γ(γ^k+(1−γ)^k)·max.
        let g = 0.3;
        let at_max = dfker(4.0, 4.0, g, DfkerMode::Mixed { k: 2.0 });
        assert!((at_max - g * (g * g + 0.49) * 4.0).abs() < 1e-12);
        assert_eq!(dfker(1.7, 4.0, 1.0, DfkerMode::Mixed { k: 2.0 }), 1.7);
    }

    #[test]
    fn a_skipped_ball_never_beats_the_best() {
        // Around the boundary d2 = (r − b)², where the skip is decided, and
        // at random: whenever `may_exceed` says no, the rounded r − √d2 is
        // at most b.
        let mut s = Rng::new(11);
        for i in 0..200_000 {
            let r = s.range(0.0, 2.0) * 10f64.powi((i % 7) as i32 - 3);
            let b = if i % 3 == 0 { r - s.unit() * 1e-9 } else { s.range(-1.0, 1.0) * r };
            let t = r - b;
            let d2 = match i % 4 {
                0 => t * t,
                1 => f64::from_bits((t * t).to_bits().wrapping_add(s.next() % 9).wrapping_sub(4)),
                2 => t * t * (1.0 + s.range(-1e-11, 1e-11)),
                _ => s.range(0.0, 4.0) * t * t,
            };
            if !may_exceed(r, d2, b) {
                assert!(r - d2.sqrt() <= b, "r {r:e}, b {b:e}, d2 {d2:e}");
            }
        }
    }

    #[test]
    fn sigma_rules() {
        let tau: f64 = 0.01;
        let r = SigmaRule::Exact.sigma(2.0, tau) * (-2.0 * tau.ln()).sqrt();
        assert!((r - 2.0).abs() < 1e-12);
        assert!((SigmaRule::Thesis.radius(1.0, tau) - 1.0116).abs() < 1e-3);
    }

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

    #[test]
    fn inside_distance_matches_sampled_boundary() {
        let mut s = Rng::new(21);
        let mut exact = 0;
        let mut total = 0;
        for _ in 0..20 {
            let pos: Vec<DVec3> = (0..3).map(|_| DVec3::new(s.unit(), s.unit(), s.unit()) * 1.5).collect();
            let w: Vec<f64> = (0..3).map(|_| 0.6 + s.unit() * 0.6).collect();
            let t = BallTree::new(pos.clone(), w.clone());
            // Dense samples of the union's boundary: sphere points covered by no other ball.
            let mut boundary = Vec::new();
            let n = 20_000;
            for (m, r) in pos.iter().zip(&w) {
                for k in 0..n {
                    let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
                    let phi = k as f64 * 2.399963229728653;
                    let q = *m + DVec3::new((1.0 - z * z).sqrt() * phi.cos(), (1.0 - z * z).sqrt() * phi.sin(), z) * *r;
                    if t.max_reach(q) <= 1e-12 {
                        boundary.push(q);
                    }
                }
            }
            for _ in 0..100 {
                let p = DVec3::new(s.unit(), s.unit(), s.unit()) * 2.5 - DVec3::splat(0.5);
                let f = t.max_reach(p);
                if f <= 0.0 {
                    continue;
                }
                let d = inside_distance(&t, p, 1e-12);
                let brute = boundary.iter().map(|q| (p - *q).length()).fold(f64::INFINITY, f64::min);
                assert!(d >= f - 1e-12, "below the lower bound");
                total += 1;
                if d <= brute + 1e-9 && d >= brute - 0.03 {
                    exact += 1;
                } else {
                    }
            }
        }
        assert!(total > 300);
        assert_eq!(exact, total, "inside distances off the sampled boundary distance");
    }

    #[test]
    fn lipschitz_minorant_matches_brute_force() {
        let mut s = Rng::new(5);
        // Voxels of a fine lattice spread over a 5 × 5 square.
        let h = 1e-3;
        let points: Vec<MaPoint> = (0..400)
            .map(|_| {
                let c = [(s.unit() * 5000.0) as i32, (s.unit() * 5000.0) as i32, 0];
                MaPoint { coord: c, df: (s.unit() * 3.0) as f32 }
            })
            .collect();
        let raw = kernel_widths(&points, h, 0.8, DfkerMode::Linear, false);
        let reg = kernel_widths(&points, h, 0.8, DfkerMode::Linear, true);
        for (i, m) in points.iter().enumerate() {
            let brute =
                points.iter().zip(&raw).map(|(q, r)| r + (m.pos(h) - q.pos(h)).length()).fold(f64::INFINITY, f64::min);
            assert!((reg[i] - brute).abs() < 1e-12);
            assert!(reg[i] <= raw[i]);
        }
        for (i, a) in points.iter().enumerate() {
            for (j, b) in points.iter().enumerate() {
                assert!(reg[i] - reg[j] <= (a.pos(h) - b.pos(h)).length() + 1e-12, "not 1-Lipschitz");
            }
        }
    }
}
