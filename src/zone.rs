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

use crate::distance::{field_sdf, Field, LevelSet};
use crate::lattice::GridSpec;
use crate::medial::points::MaPoint;
use crate::progress::Progress;
use crate::spatial::{BallTree, Lattice, Points};
use crate::store::StoreError;
use crate::tiles::{Storage, TileKind};
use crate::tree::{Coord, LEAF_VOXELS};

mod index;
pub use index::{IndexView, KernelIndex, KernelRule, KernelView, Kernels};

/// Kernel width rule.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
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
    let tree = BallTree::new(Lattice::new(points.iter().map(|m| m.coord).collect(), voxel_size), neg);
    points.iter().map(|m| -tree.max_reach(m.pos(voxel_size))).collect()
}

/// Narrow-band level set of the union of one γ's kernel balls: outside,
/// −F where F = max_m (R_m − |p − m|) is the exact distance to the union;
/// inside, the distance to its boundary from [`inside_distance`]. Voxels on
/// a ball's sphere (F = 0, G_m = τ) are in the zone: their value is −0,
/// inside under the closed-set convention of
/// [`crate::voxelset::VoxelSet::inside_of`]. Each tile of the search takes
/// its own view of the kernels. Stored as `storage` says
/// ([`crate::distance::field_sdf`]): each lower node's leaves written to
/// the spill file as it is finished (the PMC per output tile), every
/// finished tile kept in the checkpoint as [`TileKind::Zone`] and a tile
/// kept by an earlier, killed run taken from it instead of searched again.
/// Fails only when mapping a view of the kernels or the spill does.
pub fn zone_level_set(kernels: &Kernels, spec: &GridSpec, half_width: f64, storage: &Storage<'_>, progress: &dyn Progress) -> Result<LevelSet, StoreError> {
    let field = ZoneField::new(kernels, half_width * spec.voxel_size);
    let out = field_sdf(&field, spec, half_width, storage, progress);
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
        if spheres.len() >= MAX_SPHERES {
            // Only whether x is covered matters now.
            if !kernels.covers(x, tol) {
                *best = d;
            }
            return;
        }
        match kernels.argmax_reach(x) {
            Some((v, mc, rc)) if v > tol => {
                if !spheres.iter().any(|s| s.0 == mc && s.1 == rc) {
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
    if best.is_finite() {
        best.max(f)
    } else {
        f
    }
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

    /// Whether some ball has R − |p − m| > `tol`: the same answer as
    /// [`BallSet::argmax_reach`]'s value, sooner where a set can tell.
    fn covers(&self, p: DVec3, tol: f64) -> bool {
        self.argmax_reach(p).is_some_and(|(v, _, _)| v > tol)
    }
}

impl<P: Points> BallSet for BallTree<P> {
    fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)> {
        BallTree::argmax_reach(self, p)
    }
}

/// A short list of balls, searched by brute force in list order: the
/// reference [`SortedBalls`] is tested against.
#[cfg(test)]
struct BallList<'a>(&'a [(DVec3, f64)]);

#[cfg(test)]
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

/// The balls of a [`BallList`] grouped by their reach at a centre c,
/// u = R − |c − m|, deepest group first, each ball with its place in the
/// list; within a group, the balls are split by the side of c they lie on
/// (the largest component of e = (m − c)/|m − c|, and its sign), each part
/// with the box of its directions e.
///
/// A ball's reach at x is at most u + |x − c|, and also at most u + (x − c)·e
/// (|x − m| ≥ (m − x)·e = |m − c| − (x − c)·e), which the box bounds over a
/// part. So a search stops at the first group whose deepest ball falls
/// short of the best found even by the first bound, passes over a part
/// whose deepest ball does by the second, and a ball that does by the
/// first (each with a margin far above the rounding of either side). Ties
/// in value go to the ball earliest in the list, so the answer is the
/// [`BallList`]'s, ball for ball, in whatever order the balls are visited.
struct SortedBalls {
    centre: DVec3,
    margin: f64,
    balls: Vec<Ball>,
    /// `groups[g]` = (end of group g in `balls`, the largest u in it).
    groups: [(u32, f64); GROUPS],
    /// Group g's part s is `parts[g * sides + s]`, in that order in `balls`.
    parts: Vec<Part>,
    /// Parts per group: [`SIDES`] for a list of at least [`SPLIT_FROM`]
    /// balls, else 1 (the whole group, with the box of all directions).
    sides: usize,
}

/// The balls of one group on one side of a [`SortedBalls`]' centre.
#[derive(Clone, Copy)]
struct Part {
    /// End in `balls`.
    end: u32,
    /// The largest u.
    top: f64,
    /// The box of the balls' directions e from the centre.
    lo: DVec3,
    hi: DVec3,
}

/// Sides of a centre a [`SortedBalls`] group is split by: ±x, ±y, ±z.
const SIDES: usize = 6;

/// The fewest balls for which a [`SortedBalls`] splits its groups by
/// side: below, the parts cost more than they save.
const SPLIT_FROM: usize = 1024;

#[derive(Clone, Copy)]
struct Ball {
    m: DVec3,
    r: f64,
    u: f64,
    index: u32,
}

/// How many groups of equal width in u a [`SortedBalls`] splits its range into.
const GROUPS: usize = 32;

/// The side of the centre a direction `e` points to: its largest
/// component's axis and sign.
#[inline]
fn side(e: DVec3) -> usize {
    let a = e.abs();
    let axis = if a.x >= a.y && a.x >= a.z {
        0
    } else if a.y >= a.z {
        1
    } else {
        2
    };
    2 * axis + (e[axis] < 0.0) as usize
}

impl SortedBalls {
    fn new(list: &[(DVec3, f64)], centre: DVec3, margin: f64) -> Self {
        let us: Vec<f64> = list.iter().map(|&(m, r)| r - (centre - m).length()).collect();
        let top = us.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let low = us.iter().copied().fold(f64::INFINITY, f64::min);
        let width = (top - low) / GROUPS as f64;
        let group = |u: f64| if width > 0.0 { (((top - u) / width) as usize).min(GROUPS - 1) } else { 0 };
        let sides = if list.len() >= SPLIT_FROM { SIDES } else { 1 };
        // Each ball's part and direction from the centre.
        let placed: Vec<(usize, DVec3)> = list
            .iter()
            .zip(&us)
            .map(|(&(m, _), &u)| {
                let e = (m - centre).normalize_or_zero();
                (group(u) * sides + if sides > 1 { side(e) } else { 0 }, e)
            })
            .collect();
        let mut counts = vec![0u32; GROUPS * sides + 1];
        for &(k, _) in &placed {
            counts[k + 1] += 1;
        }
        for k in 0..GROUPS * sides {
            counts[k + 1] += counts[k];
        }
        let mut next = counts.clone();
        let mut parts: Vec<Part> =
            (0..GROUPS * sides).map(|k| Part { end: counts[k + 1], top: f64::NEG_INFINITY, lo: DVec3::INFINITY, hi: DVec3::NEG_INFINITY }).collect();
        let mut groups: [(u32, f64); GROUPS] = std::array::from_fn(|g| (counts[(g + 1) * sides], f64::NEG_INFINITY));
        let mut balls = vec![Ball { m: DVec3::ZERO, r: 0.0, u: 0.0, index: 0 }; list.len()];
        for (i, ((&(m, r), &u), &(k, e))) in list.iter().zip(&us).zip(&placed).enumerate() {
            balls[next[k] as usize] = Ball { m, r, u, index: i as u32 };
            next[k] += 1;
            let p = &mut parts[k];
            p.top = p.top.max(u);
            p.lo = p.lo.min(e);
            p.hi = p.hi.max(e);
            groups[k / sides].1 = groups[k / sides].1.max(u);
        }
        SortedBalls { centre, margin, balls, groups, parts, sides }
    }

    /// The balls that may reach `p` above the bar, group by group, deepest
    /// first, each passed to `visit` unless a bound of its reach at `p`
    /// falls short of the bar: `floor` at first, then what `visit` last
    /// returned. The search ends at the first group whose deepest ball
    /// falls short.
    #[inline]
    fn search(&self, p: DVec3, floor: f64, mut visit: impl FnMut(&Ball) -> f64) {
        let d = p - self.centre;
        let reach = d.length() + self.margin;
        let mut start = 0;
        let mut bar = floor;
        for (g, &(end, top)) in self.groups.iter().enumerate() {
            if end == start {
                continue;
            }
            if top + reach < bar {
                break;
            }
            for part in &self.parts[g * self.sides..(g + 1) * self.sides] {
                let from = start;
                start = part.end;
                if part.end == from {
                    continue;
                }
                // max over the box of d·e, taken per axis.
                let toward = (d * part.lo).max(d * part.hi);
                if part.top + toward.x + toward.y + toward.z + self.margin < bar {
                    continue;
                }
                for ball in &self.balls[from as usize..part.end as usize] {
                    if ball.u + reach >= bar {
                        bar = visit(ball);
                    }
                }
            }
        }
    }
}

impl BallSet for SortedBalls {
    fn argmax_reach(&self, p: DVec3) -> Option<(f64, DVec3, f64)> {
        let mut best: Option<(f64, Ball)> = None;
        self.search(p, f64::NEG_INFINITY, |ball| {
            let d2 = (p - ball.m).length_squared();
            if let Some((b, held)) = best {
                // An earlier ball must fall strictly short to be passed
                // over; a later one may tie.
                let bar = if ball.index < held.index { b.next_down() } else { b };
                if !may_exceed(ball.r, d2, bar) {
                    return b;
                }
            }
            let v = ball.r - d2.sqrt();
            if best.is_none_or(|(b, held)| v > b || (v == b && ball.index < held.index)) {
                best = Some((v, *ball));
            }
            best.map_or(f64::NEG_INFINITY, |(b, _)| b)
        });
        best.map(|(v, b)| (v, b.m, b.r))
    }

    fn covers(&self, p: DVec3, tol: f64) -> bool {
        let mut found = false;
        self.search(p, tol, |ball| {
            let d2 = (p - ball.m).length_squared();
            found = may_exceed(ball.r, d2, tol) && ball.r - d2.sqrt() > tol;
            if found {
                f64::INFINITY
            } else {
                tol
            }
        });
        found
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

    fn stage(&self) -> TileKind {
        TileKind::Zone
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
/// gathered once and the sub-block's voxels are maximised over them alone,
/// deepest first ([`SortedBalls`]). A voxel beyond the band, and a whole
/// sub-block with F(c) more than ρ beyond it, gets a value on its side of
/// the band but not F itself: [`field_sdf`] reads only the side there.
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

/// The margin, in voxels, by which a [`SortedBalls`] bound must fall short
/// before a search stops: far above the rounding of world coordinates, far
/// below a voxel.
const MARGIN: f64 = 1e-9;

/// max over `list` of R − |p − m| at `p`, as the plain fold over `list`
/// gives it, where it lies within `band` of 0; beyond, some value beyond
/// `band` on the same side (−∞ when no ball comes within `band`). It is
/// searched through `sorted` (the same balls, deepest at its centre
/// first). A zero is taken from the fold itself, since the fold's ±0 may
/// depend on the order.
fn max_reach_in(sorted: &SortedBalls, list: &[(DVec3, f64)], p: DVec3, band: f64) -> f64 {
    let mut best = f64::NEG_INFINITY;
    sorted.search(p, -band, |ball| {
        let d2 = (p - ball.m).length_squared();
        if may_exceed(ball.r, d2, best.max(-band)) {
            best = best.max(ball.r - d2.sqrt());
        }
        if best >= band {
            f64::INFINITY
        } else {
            best.max(-band)
        }
    });
    if best == 0.0 {
        return list.iter().map(|&(m, w)| w - (p - m).length()).fold(f64::NEG_INFINITY, f64::max);
    }
    best
}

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
            // F is 1-Lipschitz: a sub-block whose centre is more than ρ
            // beyond the band lies beyond it whole, where only the side is
            // read.
            let whole = rho + MARGIN * h;
            if fc - whole >= self.band || fc + whole <= -self.band {
                for n in 0..S * S * S {
                    out[crate::tree::leaf_offset([o[0] + n / (S * S), o[1] + n / S % S, o[2] + n % S])] = -fc;
                }
                continue;
            }
            let cand = self.kernels.reaching(c, fc - 2.0 * rho - 1e-9 * h);
            let sorted = SortedBalls::new(&cand, c, MARGIN * h);
            let mut near: Option<SortedBalls> = None;
            for x in 0..S {
                for y in 0..S {
                    for z in 0..S {
                        let v = [o[0] + x, o[1] + y, o[2] + z];
                        let p = spec.world(v);
                        let best = max_reach_in(&sorted, &cand, p, self.band);
                        let value = if best > 0.0 && best < self.band {
                            let list = near.get_or_insert_with(|| SortedBalls::new(&self.kernels.reaching(c, -(rho + self.band) - 1e-9 * h), c, MARGIN * h));
                            -inside_distance(list, p, 1e-7 * h)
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
            let r = s.range(0.0, 2.0) * 10f64.powi((i % 7) - 3);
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
    fn sorted_balls_answer_as_the_list_does() {
        // Balls on a coarse lattice with few distinct radii, and queries on
        // a finer one, so that exact ties in value are common: the grouped
        // search must return the list's first ball attaining the maximum,
        // and the plain fold's value, bit for bit.
        let mut s = Rng::new(31);
        let h = 0.25;
        let mut ties = 0;
        let mut split = 0;
        for trial in 0..300 {
            // Every fifth list is long enough to be split by sides.
            let n = if trial % 5 == 4 { SPLIT_FROM + (s.next() % 1000) as usize } else { 1 + (s.next() % 200) as usize };
            let lattice = |s: &mut Rng, k: u64| (s.next() % k) as f64 * h - 2.0;
            let list: Vec<(DVec3, f64)> = (0..n)
                .map(|_| {
                    let k = if trial % 2 == 0 { 8 } else { 16 };
                    let m = DVec3::new(lattice(&mut s, k), lattice(&mut s, k), lattice(&mut s, k));
                    let r = if trial % 2 == 0 { ((s.next() % 2) as f64 + 1.0) * h } else { s.range(0.0, 1.5) };
                    (m, r)
                })
                .collect();
            let centre = DVec3::new(s.range(-1.0, 1.0), s.range(-1.0, 1.0), s.range(-1.0, 1.0));
            let sorted = SortedBalls::new(&list, centre, MARGIN * h);
            split += (sorted.sides == SIDES) as usize;
            for q in 0..100 {
                let p = if q % 2 == 0 {
                    DVec3::new(lattice(&mut s, 32) / 2.0, lattice(&mut s, 32) / 2.0, lattice(&mut s, 32) / 2.0)
                } else {
                    centre + DVec3::new(s.range(-1.0, 1.0), s.range(-1.0, 1.0), s.range(-1.0, 1.0)) * 3.0
                };
                let want = BallList(&list).argmax_reach(p).unwrap();
                let got = sorted.argmax_reach(p).unwrap();
                assert_eq!(want.0.to_bits(), got.0.to_bits());
                assert_eq!((want.1, want.2), (got.1, got.2), "another ball of the same value");
                ties += list.iter().filter(|&&(m, r)| r - (p - m).length() == want.0 && (m, r) != (want.1, want.2)).count();
                for tol in [0.0, want.0, want.0.next_down(), s.range(-0.5, 0.5)] {
                    assert_eq!(sorted.covers(p, tol), want.0 > tol, "covers({tol}) with the best at {}", want.0);
                }
                let fold = list.iter().map(|&(m, w)| w - (p - m).length()).fold(f64::NEG_INFINITY, f64::max);
                assert_eq!(max_reach_in(&sorted, &list, p, f64::INFINITY).to_bits(), fold.to_bits());
                // Within a band the value is exact; beyond, on the same side.
                let band = s.range(0.1, 1.0);
                let got = max_reach_in(&sorted, &list, p, band);
                if fold.abs() < band {
                    assert_eq!(got.to_bits(), fold.to_bits());
                } else {
                    assert!(got.abs() >= band && (got < 0.0) == (fold < 0.0), "{got} for {fold} beyond {band}");
                }
            }
        }
        assert!(ties > 300, "too few ties to test their order: {ties}");
        assert_eq!(split, 60);
        let empty = SortedBalls::new(&[], DVec3::ZERO, 0.0);
        assert_eq!(empty.argmax_reach(DVec3::ONE), None);
        assert_eq!(max_reach_in(&empty, &[], DVec3::ONE, 1.0), f64::NEG_INFINITY);
    }

    #[test]
    fn sigma_rules() {
        let tau: f64 = 0.01;
        let r = SigmaRule::Exact.sigma(2.0, tau) * (-2.0 * tau.ln()).sqrt();
        assert!((r - 2.0).abs() < 1e-12);
        assert!((SigmaRule::Thesis.radius(1.0, tau) - 1.0116).abs() < 1e-3);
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
            let brute = points.iter().zip(&raw).map(|(q, r)| r + (m.pos(h) - q.pos(h)).length()).fold(f64::INFINITY, f64::min);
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
