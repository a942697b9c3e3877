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

use crate::distance::{field_sdf, Field, GridSpec, SdfStats};
use crate::medial::MaPoint;
use crate::progress::Progress;
use crate::tree::{Coord, Tree, LEAF_VOXELS};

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
pub fn kernel_widths(points: &[MaPoint], gamma: f64, mode: DfkerMode, regularize: bool) -> Vec<f64> {
    let max_df = points.iter().map(|m| m.df).fold(0.0, f64::max);
    let w: Vec<f64> = points.iter().map(|m| dfker(m.df, max_df, gamma, mode)).collect();
    if !regularize {
        return w;
    }
    // min_m' (w' + |m − m'|) = −max_m' (−w' − |m − m'|).
    let neg: Vec<f64> = w.iter().map(|x| -x).collect();
    let tree = BallTree::new(points.iter().map(|m| m.pos).collect(), neg);
    points.iter().map(|m| -tree.max_reach(m.pos)).collect()
}

/// A k-d tree over weighted points answering max_m (w_m − |p − m|) exactly
/// (best-first, pruned by each node's largest weight).
pub struct BallTree {
    pos: Vec<DVec3>,
    weight: Vec<f64>,
    sigma: Vec<f64>,
    nodes: Vec<Node>,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    max_w: f64,
    max_sigma: f64,
    /// Leaf: points `start..end`; inner: children at `left`, `left + 1`.
    start: u32,
    end: u32,
    left: u32,
}

const LEAF_SIZE: usize = 8;

impl BallTree {
    /// Builds the tree over `pos` with weights `weight` (ball radii).
    pub fn new(pos: Vec<DVec3>, weight: Vec<f64>) -> Self {
        let n = pos.len();
        Self::with_sigma(pos, weight, vec![0.0; n])
    }

    /// Builds the tree with Gaussian widths `sigma` too (for [`Self::max_gaussian`]).
    pub fn with_sigma(pos: Vec<DVec3>, weight: Vec<f64>, sigma: Vec<f64>) -> Self {
        assert_eq!(pos.len(), weight.len());
        assert_eq!(pos.len(), sigma.len());
        let mut order: Vec<u32> = (0..pos.len() as u32).collect();
        let mut nodes = Vec::new();
        if !pos.is_empty() {
            nodes.push(Node { lo: DVec3::ZERO, hi: DVec3::ZERO, max_w: 0.0, max_sigma: 0.0, start: 0, end: pos.len() as u32, left: 0 });
            let mut stack = vec![0usize];
            while let Some(i) = stack.pop() {
                let (s, e) = (nodes[i].start as usize, nodes[i].end as usize);
                let idx = &mut order[s..e];
                let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
                let (mut mw, mut ms) = (f64::NEG_INFINITY, 0.0f64);
                for &j in idx.iter() {
                    lo = lo.min(pos[j as usize]);
                    hi = hi.max(pos[j as usize]);
                    mw = mw.max(weight[j as usize]);
                    ms = ms.max(sigma[j as usize]);
                }
                nodes[i].lo = lo;
                nodes[i].hi = hi;
                nodes[i].max_w = mw;
                nodes[i].max_sigma = ms;
                if e - s <= LEAF_SIZE {
                    continue;
                }
                let ext = hi - lo;
                let axis = if ext.x >= ext.y && ext.x >= ext.z { 0 } else if ext.y >= ext.z { 1 } else { 2 };
                let mid = (e - s) / 2;
                // Ties broken by index so the tree is deterministic.
                idx.select_nth_unstable_by(mid, |&a, &b| {
                    pos[a as usize][axis].total_cmp(&pos[b as usize][axis]).then(a.cmp(&b))
                });
                let left = nodes.len();
                nodes[i].left = left as u32;
                let m = (s + mid) as u32;
                nodes.push(Node { start: s as u32, end: m, ..nodes[i] });
                nodes.push(Node { start: m, end: e as u32, ..nodes[i] });
                stack.push(left);
                stack.push(left + 1);
            }
        }
        let pos = order.iter().map(|&j| pos[j as usize]).collect();
        let weight = order.iter().map(|&j| weight[j as usize]).collect();
        let sigma = order.iter().map(|&j| sigma[j as usize]).collect();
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

    fn box_dist2(n: &Node, p: DVec3) -> f64 {
        (n.lo - p).max(DVec3::ZERO).max(p - n.hi).length_squared()
    }

    /// max_m (w_m − |p − m|), or −∞ without points. Exact.
    pub fn max_reach(&self, p: DVec3) -> f64 {
        let mut best = f64::NEG_INFINITY;
        if self.nodes.is_empty() {
            return best;
        }
        let mut stack: Vec<(usize, f64)> = vec![(0, self.nodes[0].max_w - Self::box_dist2(&self.nodes[0], p).sqrt())];
        while let Some((i, bound)) = stack.pop() {
            if bound <= best {
                continue;
            }
            let n = &self.nodes[i];
            if n.end - n.start <= LEAF_SIZE as u32 || n.left == 0 {
                for j in n.start as usize..n.end as usize {
                    let v = self.weight[j] - (p - self.pos[j]).length();
                    if v > best {
                        best = v;
                    }
                }
                continue;
            }
            let (l, r) = (n.left as usize, n.left as usize + 1);
            let bl = self.nodes[l].max_w - Self::box_dist2(&self.nodes[l], p).sqrt();
            let br = self.nodes[r].max_w - Self::box_dist2(&self.nodes[r], p).sqrt();
            if bl > br {
                stack.push((r, br));
                stack.push((l, bl));
            } else {
                stack.push((l, bl));
                stack.push((r, br));
            }
        }
        best
    }

    /// max_m exp(−|p − m|² / 2σ_m²) over the points (0 without points);
    /// points with σ = 0 count only at their own position.
    pub fn max_gaussian(&self, p: DVec3) -> f64 {
        let mut best = 0.0f64;
        if self.nodes.is_empty() {
            return best;
        }
        let bound = |n: &Node| {
            let d2 = Self::box_dist2(n, p);
            if n.max_sigma > 0.0 { (-d2 / (2.0 * n.max_sigma * n.max_sigma)).exp() } else if d2 == 0.0 { 1.0 } else { 0.0 }
        };
        let mut stack = vec![(0usize, bound(&self.nodes[0]))];
        while let Some((i, b)) = stack.pop() {
            if b <= best {
                continue;
            }
            let n = &self.nodes[i];
            if n.end - n.start <= LEAF_SIZE as u32 || n.left == 0 {
                for j in n.start as usize..n.end as usize {
                    let d2 = (p - self.pos[j]).length_squared();
                    let s = self.sigma[j];
                    let g = if s > 0.0 { (-d2 / (2.0 * s * s)).exp() } else if d2 == 0.0 { 1.0 } else { 0.0 };
                    best = best.max(g);
                }
                continue;
            }
            let (l, r) = (n.left as usize, n.left as usize + 1);
            let (bl, br) = (bound(&self.nodes[l]), bound(&self.nodes[r]));
            if bl > br {
                stack.push((r, br));
                stack.push((l, bl));
            } else {
                stack.push((l, bl));
                stack.push((r, br));
            }
        }
        best
    }

    /// Every point with w_m − |p − m| ≥ `t`, as (position, weight), in tree order.
    pub fn reaching(&self, p: DVec3, t: f64) -> Vec<(DVec3, f64)> {
        let mut out = Vec::new();
        if self.nodes.is_empty() {
            return out;
        }
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i];
            if n.max_w - Self::box_dist2(n, p).sqrt() < t {
                continue;
            }
            if n.end - n.start <= LEAF_SIZE as u32 || n.left == 0 {
                for j in n.start as usize..n.end as usize {
                    if self.weight[j] - (p - self.pos[j]).length() >= t {
                        out.push((self.pos[j], self.weight[j]));
                    }
                }
            } else {
                stack.push(n.left as usize + 1);
                stack.push(n.left as usize);
            }
        }
        out
    }

    /// Brute-force max_m (w_m − |p − m|), the reference for tests.
    pub fn max_reach_brute(&self, p: DVec3) -> f64 {
        self.pos.iter().zip(&self.weight).map(|(m, w)| w - (p - *m).length()).fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Narrow-band level set of the union of balls held by `kernels` (weights =
/// radii): −F where F = max_m (R_m − |p − m|), so the band holds the exact
/// distance to the zone outside and a lower bound of it inside (the depth
/// in the deepest ball). Voxels on a ball's sphere (F = 0, G_m = τ) are in
/// the zone: their value is −0, inside under the closed-set convention of
/// [`crate::voxelset::VoxelSet::inside_of`].
pub fn zone_level_set(kernels: &BallTree, spec: &GridSpec, half_width: f64, progress: &dyn Progress) -> (Tree, SdfStats) {
    field_sdf(&ZoneField(kernels), spec, half_width, progress)
}

/// −F as a [`Field`], with a whole-leaf evaluation by sub-blocks: with F(c)
/// at a sub-block's centre and every voxel of it within ρ of c, only kernels with
/// R_m − |c − m| ≥ F(c) − 2ρ can attain the maximum at any voxel of the leaf
/// (F(v) ≥ F(c) − ρ and R_m − |v − m| ≤ R_m − |c − m| + ρ), so those are
/// gathered once and the sub-block's voxels are maximised over them alone.
struct ZoneField<'a>(&'a BallTree);

/// Edge of the sub-blocks a leaf is evaluated by (a divisor of 8).
const SUB_BLOCK: i32 = 4;

impl Field for ZoneField<'_> {
    fn value(&self, p: DVec3) -> f64 {
        -self.0.max_reach(p)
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
            let fc = self.0.max_reach(c);
            let cand = self.0.reaching(c, fc - 2.0 * rho - 1e-9 * h);
            for x in 0..S {
                for y in 0..S {
                    for z in 0..S {
                        let v = [o[0] + x, o[1] + y, o[2] + z];
                        let p = spec.world(v);
                        let best = cand.iter().map(|&(m, w)| w - (p - m).length()).fold(f64::NEG_INFINITY, f64::max);
                        out[crate::tree::leaf_offset(v)] = -best;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn sigma_rules() {
        let tau: f64 = 0.01;
        let r = SigmaRule::Exact.sigma(2.0, tau) * (-2.0 * tau.ln()).sqrt();
        assert!((r - 2.0).abs() < 1e-12);
        assert!((SigmaRule::Thesis.radius(1.0, tau) - 1.0116).abs() < 1e-3);
    }

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn ball_tree_matches_brute_force() {
        let mut s = 99u64;
        let pos: Vec<DVec3> = (0..3000).map(|_| DVec3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 10.0).collect();
        let w: Vec<f64> = (0..3000).map(|i| if i == 17 { 30.0 } else { lcg(&mut s) }).collect();
        let sig: Vec<f64> = w.iter().map(|x| x / 3.0).collect();
        let t = BallTree::with_sigma(pos.clone(), w.clone(), sig.clone());
        for _ in 0..500 {
            let p = DVec3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 40.0 - 15.0;
            assert_eq!(t.max_reach(p), t.max_reach_brute(p));
            let g = pos.iter().zip(&sig).map(|(m, s)| (-(p - *m).length_squared() / (2.0 * s * s)).exp()).fold(0.0, f64::max);
            assert!((t.max_gaussian(p) - g).abs() <= 1e-15 * g.max(1.0));
        }
    }

    #[test]
    fn lipschitz_minorant_matches_brute_force() {
        let mut s = 5u64;
        let points: Vec<MaPoint> = (0..400)
            .map(|i| {
                let pos = DVec3::new(lcg(&mut s), lcg(&mut s), 0.0) * 5.0;
                MaPoint { coord: [i, 0, 0], pos, df: lcg(&mut s) * 3.0 }
            })
            .collect();
        let raw = kernel_widths(&points, 0.8, DfkerMode::Linear, false);
        let reg = kernel_widths(&points, 0.8, DfkerMode::Linear, true);
        for (i, m) in points.iter().enumerate() {
            let brute = points.iter().zip(&raw).map(|(q, r)| r + (m.pos - q.pos).length()).fold(f64::INFINITY, f64::min);
            assert!((reg[i] - brute).abs() < 1e-12);
            assert!(reg[i] <= raw[i]);
        }
        for (i, a) in points.iter().enumerate() {
            for (j, b) in points.iter().enumerate() {
                assert!(reg[i] - reg[j] <= (a.pos - b.pos).length() + 1e-12, "not 1-Lipschitz");
            }
        }
    }
}
