//! Known medial axes: for the built-in solids whose medial axis (MA) is known
//! in closed form, dense samples of the true MA, and accuracy figures of an
//! extracted MA against them (DESIGN §2.2: "every MA voxel should lie within
//! one voxel of the true MA").
//!
//! The MA of a solid is the set of interior points with two or more nearest
//! boundary points (here: its closure, so sheet rims and curve ends are
//! included). Dimensions are those of [`crate::builtin`]:
//!
//! | solid | true MA | depth DF | nearest boundary points |
//! |---|---|---|---|
//! | `box` 3 × 2 × 1 | the points where the smallest of the six face distances is attained at least twice: the mid-plane sheet z = 0 (\|x\| ≤ 1, \|y\| ≤ 0.5) and twelve 45° sheets, one from each edge | the face distance | one per tying face |
//! | `cylinder` r = 0.5, height 2 | the axis segment \|z\| ≤ 0.5 and two cones \|z\| = 0.5 + ρ, ρ ≤ 0.5, from the axis ends to the rims (the mid-plane z = 0 is not medial: it would be only if the height were below the diameter) | 0.5 − ρ | side and cap (the whole circle on the axis) |
//! | `torus` R = 1, r = 0.35 | the core circle | 0.35 | a circle of radius 0.35 |
//! | `hollow-sphere` 1, 0.5 | the mid sphere \|p\| = 0.75 | 0.25 | two, 0.5 apart |
//! | `capsule` ±0.7, r = 0.3 | the segment | 0.3 | a circle of radius 0.3 (a hemisphere at the ends) |
//!
//! # Where λ-pruning removes the MA
//! The feature rule ([`crate::medial`]) marks a voxel only when a face
//! neighbour's closest point is more than λ·h away from its own. Across the
//! MA the two sides' closest points are the MA point's nearest boundary
//! points, so the rule may drop an MA point whose nearest boundary points all
//! lie within λ·h of each other (the diameter of its set of nearest boundary
//! points is < λ·h): such a point is **λ-pruned**. That happens only near
//! convex edges: where two faces with interior dihedral angle β meet, the
//! bisecting sheet's point at depth d has its two nearest points 2d·cos(β/2)
//! apart, so the sheet may lose the strip of width λ·h / sin β along the edge.
//! On the built-ins (β = 90°):
//! - `box`: each of the twelve 45° sheets may lose the strip of width λ·h
//!   along its edge (depth d < λ·h/√2; the two feet are √2·d apart). The
//!   mid-plane sheet (feet 2 · 0.5 = 1 apart) is never pruned.
//! - `cylinder`: each cone may lose the band of slant width λ·h along its
//!   rim circle (depth d = 0.5 − ρ < λ·h/√2; side and cap feet √2·d apart).
//!   The axis (feet: a circle of diameter 1) is never pruned.
//! - `torus`, `hollow-sphere`, `capsule`: nothing is pruned for λ·h below
//!   0.7, 0.5 and 0.6 (the feet: a circle of diameter 0.7; two points 0.5
//!   apart; a circle of diameter 0.6, at the segment's ends a hemisphere).
//!
//! [`accuracy`] leaves these samples out of `covered`, and also those within
//! one voxel of the boundary (depth < h), where a voxel MA cannot be
//! resolved (on the box and the cylinder these lie inside the strips when
//! λ ≥ √2).
//!
//! The strips are where the rule is *allowed* to drop the MA; on the lattice
//! it drops less. The two voxels of a pair straddling a sheet are half a
//! voxel off it, and their feet are farther apart than the MA point's own
//! (by about h/√2 at a right-angled edge), so at the default λ = 2 the
//! marked set (`Thinning::Off`) still comes within 1.5 voxels of every
//! sample of depth ≥ h, strips included (box and cylinder, 96³ and 192³).
//! It is `Thinning::Full` that then erodes a sheet's free rim by about one
//! voxel, which lands inside the strips on the box and partly just past them
//! on the cylinder's cones.

use std::collections::HashMap;
use std::f64::consts::{PI, SQRT_2, TAU};
use std::hash::BuildHasherDefault;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::spatial::BallTree;

/// A sample of a true MA: position, depth (distance to the boundary) and
/// the diameter of its set of nearest boundary points (the largest distance
/// between two of them).
#[derive(Clone, Copy, Debug)]
struct Sample {
    pos: DVec3,
    df: f64,
    spread: f64,
}

/// The built-ins with a known medial axis, in catalog order.
pub const KNOWN: [&str; 5] = ["box", "cylinder", "torus", "hollow-sphere", "capsule"];

/// `n` steps of equal length ≤ `spacing` over `[a, b]`: the `n + 1` points.
fn steps(a: f64, b: f64, spacing: f64) -> impl Iterator<Item = f64> {
    let n = ((b - a) / spacing).ceil().max(1.0) as usize;
    (0..=n).map(move |i| if i == n { b } else { a + (b - a) * i as f64 / n as f64 })
}

/// Points on the circle of radius `rho` at height `z` around the z axis,
/// arc spacing ≤ `spacing` (one point when `rho = 0`).
fn circle(rho: f64, z: f64, spacing: f64, out: &mut impl FnMut(DVec3)) {
    if rho <= 0.0 {
        out(DVec3::new(0.0, 0.0, z));
        return;
    }
    let n = (TAU * rho / spacing).ceil().max(3.0) as usize;
    for i in 0..n {
        let t = TAU * i as f64 / n as f64;
        out(DVec3::new(rho * t.cos(), rho * t.sin(), z));
    }
}

/// Box with half extents `half`: every pair of faces, its bisector plane
/// sampled on a grid, points kept where the pair ties for the smallest face
/// distance inside the box.
fn box_samples(half: DVec3, spacing: f64, out: &mut impl FnMut(Sample)) {
    // Face k: axis k / 2, outward sign ±1; distance half[a] − sign·p[a].
    let dist = |p: DVec3, k: usize| {
        let (a, s) = (k / 2, if k.is_multiple_of(2) { 1.0 } else { -1.0 });
        half[a] - s * p[a]
    };
    let foot = |p: DVec3, k: usize| {
        let (a, s) = (k / 2, if k.is_multiple_of(2) { 1.0 } else { -1.0 });
        let mut f = p;
        f[a] = s * half[a];
        f
    };
    let mut keep = |p: DVec3, i: usize, j: usize| {
        let d: [f64; 6] = std::array::from_fn(|k| dist(p, k));
        let min = d.iter().copied().fold(f64::INFINITY, f64::min);
        let tol = 1e-12;
        if min < 0.0 || d[i] > min + tol || d[j] > min + tol {
            return;
        }
        // The pair (i, j) with i < j owns its sheet; where another face ties
        // too (sheet junctions), the lowest pair owns the point, so junction
        // lines are not sampled twice.
        let tie = |k: usize| d[k] <= min + tol;
        let mut first = (0..6).filter(|&k| tie(k));
        if (first.next(), first.next()) != (Some(i), Some(j)) {
            return;
        }
        let mut spread: f64 = 0.0;
        for a in (0..6).filter(|&k| tie(k)) {
            for b in (a + 1..6).filter(|&k| tie(k)) {
                spread = spread.max((foot(p, a) - foot(p, b)).length());
            }
        }
        out(Sample { pos: p, df: min, spread });
    };
    for i in 0..6 {
        for j in (i + 1)..6 {
            let (a, si) = (i / 2, if i % 2 == 0 { 1.0 } else { -1.0 });
            let (b, sj) = (j / 2, if j % 2 == 0 { 1.0 } else { -1.0 });
            if a == b {
                // Opposite faces: the plane p[a] = 0, over the other two axes.
                let (u, v) = ((a + 1) % 3, (a + 2) % 3);
                for x in steps(-half[u], half[u], spacing) {
                    for y in steps(-half[v], half[v], spacing) {
                        let mut p = DVec3::ZERO;
                        p[u] = x;
                        p[v] = y;
                        keep(p, i, j);
                    }
                }
            } else {
                // Adjacent faces: depth t and the third coordinate; a step dt
                // moves the point by √2·dt.
                let c = 3 - a - b;
                let tmax = half.min_element();
                for t in steps(0.0, tmax, spacing / SQRT_2) {
                    for z in steps(-half[c], half[c], spacing) {
                        let mut p = DVec3::ZERO;
                        p[a] = si * (half[a] - t);
                        p[b] = sj * (half[b] - t);
                        p[c] = z;
                        keep(p, i, j);
                    }
                }
            }
        }
    }
}

/// Capped cylinder of radius `r` and half height `hh` around the z axis.
fn cylinder_samples(r: f64, hh: f64, spacing: f64, out: &mut impl FnMut(Sample)) {
    // Where the cones start: the axis end (hh > r) or the rim of the
    // mid-plane disc (hh < r).
    let rho0 = (r - hh).max(0.0);
    if hh > r {
        // The axis: the whole side circle is nearest (and at the ends a cap point).
        for z in steps(-(hh - r), hh - r, spacing) {
            out(Sample { pos: DVec3::new(0.0, 0.0, z), df: r, spread: 2.0 * r });
        }
    } else if hh < r {
        // The mid-plane disc ρ ≤ r − hh: both caps, 2·hh apart.
        for rho in steps(0.0, rho0, spacing) {
            circle(rho, 0.0, spacing, &mut |p| out(Sample { pos: p, df: hh, spread: 2.0 * hh }));
        }
    }
    // The cones |z| = hh − r + ρ: side point (r, z) and cap point (ρ, ±hh) at
    // depth d = r − ρ, √2·d apart; a step dρ moves the point by √2·dρ.
    for side in [-1.0, 1.0] {
        for rho in steps(rho0, r, spacing / SQRT_2) {
            let d = r - rho;
            let z = side * (hh - d);
            let spread = if rho == 0.0 { (2.0 * r).max(SQRT_2 * d) } else { SQRT_2 * d };
            // The cones' first circle is the axis end (hh > r) or the disc's
            // rim (hh < r), already sampled; for hh = r both apexes are the
            // centre, sampled once.
            if rho == rho0 && (hh != r || side > 0.0) {
                continue;
            }
            circle(rho, z, spacing, &mut |p| out(Sample { pos: p, df: d, spread }));
        }
    }
}

/// Whether built-in `name` (an optional `builtin:` prefix is accepted) has
/// a closed-form MA: one of [`KNOWN`].
fn known(name: &str) -> bool {
    KNOWN.contains(&name.strip_prefix("builtin:").unwrap_or(name))
}

/// Hands `out` the true MA samples of `name`, one at a time, in a fixed
/// order; false (and nothing handed) without a closed form.
fn each_sample(name: &str, spacing: f64, out: &mut impl FnMut(Sample)) -> bool {
    assert!(spacing > 0.0 && spacing.is_finite(), "spacing must be positive");
    match name.strip_prefix("builtin:").unwrap_or(name) {
        "box" => box_samples(DVec3::new(1.5, 1.0, 0.5), spacing, out),
        "cylinder" => cylinder_samples(0.5, 1.0, spacing, out),
        "torus" => {
            let (major, minor) = (1.0, 0.35);
            circle(major, 0.0, spacing, &mut |pos| out(Sample { pos, df: minor, spread: 2.0 * minor }));
        }
        "hollow-sphere" => {
            let (outer, inner) = (1.0, 0.5);
            let m = 0.5 * (outer + inner);
            let df = 0.5 * (outer - inner);
            let n = (PI * m / spacing).ceil() as usize;
            for i in 0..=n {
                let phi = PI * i as f64 / n as f64;
                circle(m * phi.sin(), m * phi.cos(), spacing, &mut |pos| out(Sample { pos, df, spread: outer - inner }));
            }
        }
        "capsule" => {
            let (half, r) = (0.7, 0.3);
            for z in steps(-half, half, spacing) {
                out(Sample { pos: DVec3::new(0.0, 0.0, z), df: r, spread: 2.0 * r });
            }
        }
        _ => return false,
    }
    true
}

/// [`each_sample`] in chunks of at most `chunk` samples, for `out` to
/// work on in parallel: a chunk is all the memory the samples take.
fn each_chunk(name: &str, spacing: f64, chunk: usize, out: &mut impl FnMut(&[Sample])) -> bool {
    let mut buf = Vec::with_capacity(chunk);
    let known = each_sample(name, spacing, &mut |s| {
        buf.push(s);
        if buf.len() == chunk {
            out(&buf);
            buf.clear();
        }
    });
    if !buf.is_empty() {
        out(&buf);
    }
    known
}

/// The true MA samples of `name` (None without a closed form).
fn samples(name: &str, spacing: f64) -> Option<Vec<Sample>> {
    let mut all = Vec::new();
    each_sample(name, spacing, &mut |s| all.push(s)).then_some(all)
}

/// Dense samples of the true medial axis of built-in `name` (an optional
/// `builtin:` prefix is accepted), with the distance to the boundary at
/// each sample; None for built-ins without a closed form (see [`KNOWN`]).
///
/// Samples lie on a grid of step ≤ `spacing` over each piece (sheet,
/// cone, sphere: a 2-D grid in the piece's own parameters, spaced by arc
/// length; circle and segment: a 1-D one), so every point of the true MA is
/// within `spacing` of a sample (within `spacing/√2` away from the pieces'
/// rims). Points where pieces meet are sampled once.
///
/// # Panics
/// If `spacing` is not finite and positive.
pub fn true_medial_axis(name: &str, spacing: f64) -> Option<Vec<(DVec3, f64)>> {
    Some(samples(name, spacing)?.into_iter().map(|s| (s.pos, s.df)).collect())
}

/// Accuracy of an extracted MA against the true one.
#[derive(Clone, Debug, Serialize)]
pub struct MaAccuracy {
    /// MA voxels assessed.
    pub ma_voxels: u64,
    /// Fraction of MA voxels whose centre lies within one voxel (≤ h) of a
    /// true-MA sample (1 for an empty MA).
    pub within_one_voxel: f64,
    /// Fraction of the considered true-MA samples within 1.5 voxels of an MA
    /// voxel centre (1 when none is considered).
    pub covered: f64,
    /// True-MA samples considered for `covered`.
    pub samples_considered: u64,
    /// True-MA samples left out of `covered`: λ-pruned (nearest boundary
    /// points less than λ·h apart) or within one voxel of the boundary.
    pub samples_pruned: u64,
    /// Largest distance of an MA voxel centre to the true MA (to its nearest
    /// sample), in voxels; 0 for an empty MA.
    pub max_distance: f64,
    /// Largest distance of a considered true-MA sample to the nearest MA
    /// voxel centre, in voxels; 0 when none is considered, infinite (null in
    /// JSON) for an empty MA.
    pub max_gap: f64,
}

/// True-MA samples per voxel length used by [`accuracy`].
pub const SAMPLES_PER_VOXEL: f64 = 4.0;

/// Samples [`accuracy`] holds at once.
const CHUNK: usize = 1 << 16;

/// Accuracy figures of the extracted MA of built-in `name` on a lattice of
/// voxel size `voxel_size`, extracted with pruning length `lambda_voxels`
/// (voxels); None for built-ins without a closed form, for which `ma` (the
/// MA voxels' centres) is never called: the positions take 24 bytes a
/// point, more than a run's peak on a large axis.
///
/// The true MA is sampled with spacing h/[`SAMPLES_PER_VOXEL`]. A voxel's
/// distance to the true MA is taken as its distance to the nearest sample,
/// which overestimates it by at most that spacing (`within_one_voxel` is
/// conservative). `covered` leaves out the samples where the feature rule
/// removes the MA by design (see the module docs: nearest boundary points
/// less than λ·h apart) and those within one voxel of the boundary.
///
/// The samples (16 per voxel of a sheet's area) are never all held: they
/// are made a chunk at a time and each chunk is checked against a grid of
/// the MA voxels, which also takes each sample's distance to the MA voxels
/// within a cell (1.5 voxels) of it. An MA voxel farther than that from
/// every sample gets its distance in further passes over the samples, with
/// the reach doubled each time.
pub fn accuracy<E>(name: &str, ma: impl FnOnce() -> Result<Vec<DVec3>, E>, voxel_size: f64, lambda_voxels: f64) -> Result<Option<MaAccuracy>, E> {
    accuracy_in_chunks(name, ma, voxel_size, lambda_voxels, CHUNK)
}

/// The figures of the considered samples, summed over chunks.
#[derive(Clone, Copy, Default)]
struct Tally {
    samples: u64,
    considered: u64,
    covered: u64,
    max_gap: f64,
}

impl Tally {
    fn add(self, o: Tally) -> Tally {
        Tally {
            samples: self.samples + o.samples,
            considered: self.considered + o.considered,
            covered: self.covered + o.covered,
            max_gap: self.max_gap.max(o.max_gap),
        }
    }
}

/// [`accuracy`] with `chunk` samples held at once.
fn accuracy_in_chunks<E>(
    name: &str,
    ma: impl FnOnce() -> Result<Vec<DVec3>, E>,
    voxel_size: f64,
    lambda_voxels: f64,
    chunk: usize,
) -> Result<Option<MaAccuracy>, E> {
    let h = voxel_size;
    assert!(h > 0.0 && h.is_finite(), "voxel size must be positive");
    if !known(name) {
        return Ok(None);
    }
    let spacing = h / SAMPLES_PER_VOXEL;
    let grid = PointGrid::new(ma()?, 1.5 * h);
    let ma_voxels = grid.points.len() as u64;
    // Each MA voxel's distance to its nearest sample, as the bits of an
    // f64: non-negative floats order as their bits, so `fetch_min` takes
    // the least whatever the order of the updates.
    let unset = f64::INFINITY.to_bits();
    let nearest: Vec<AtomicU64> = grid.points.iter().map(|_| AtomicU64::new(unset)).collect();
    // The exact nearest MA voxel of a sample with none within two cells.
    let tree = OnceLock::new();
    let lambda = lambda_voxels * h;
    let mut tally = Tally::default();
    each_chunk(name, spacing, chunk, &mut |samples| {
        let t = samples
            .par_iter()
            .map(|s| {
                let c = grid.key(s.pos);
                let mut best = f64::INFINITY;
                grid.near_cells(s.pos, c, &mut |i, d| {
                    best = best.min(d);
                    if d <= grid.cell {
                        nearest[i as usize].fetch_min(d.to_bits(), Ordering::Relaxed);
                    }
                });
                let mut t = Tally { samples: 1, ..Tally::default() };
                if s.df >= h && s.spread >= lambda {
                    if best > grid.cell {
                        grid.shell(s.pos, c, 2, &mut |_, d| best = best.min(d));
                        if best > 2.0 * grid.cell && !grid.points.is_empty() {
                            let tree = tree.get_or_init(|| BallTree::new(grid.points.clone(), vec![0.0; grid.points.len()]));
                            best = -tree.max_reach(s.pos);
                        }
                    }
                    t.considered = 1;
                    t.covered = (best <= 1.5 * h) as u64;
                    t.max_gap = best;
                }
                t
            })
            .reduce(Tally::default, Tally::add);
        tally = tally.add(t);
    });
    let mut dist: Vec<f64> = nearest.into_iter().map(|x| f64::from_bits(x.into_inner())).collect();
    let mut reach = grid.cell;
    let mut left: Vec<u32> = (0..dist.len() as u32).filter(|&i| dist[i as usize] == f64::INFINITY).collect();
    while !left.is_empty() && tally.samples > 0 {
        reach *= 2.0;
        let far = PointGrid::new(left.iter().map(|&i| grid.points[i as usize]).collect(), reach);
        let found: Vec<AtomicU64> = left.iter().map(|_| AtomicU64::new(unset)).collect();
        each_chunk(name, spacing, chunk, &mut |samples| {
            samples.par_iter().for_each(|s| {
                far.near_cells(s.pos, far.key(s.pos), &mut |j, d| {
                    if d <= reach {
                        found[j as usize].fetch_min(d.to_bits(), Ordering::Relaxed);
                    }
                });
            })
        });
        for (&i, d) in left.iter().zip(found) {
            dist[i as usize] = f64::from_bits(d.into_inner());
        }
        left.retain(|&i| dist[i as usize] == f64::INFINITY);
    }
    let within = dist.iter().filter(|&&d| d <= h).count() as u64;
    let frac = |a: u64, b: u64| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    Ok(Some(MaAccuracy {
        ma_voxels,
        within_one_voxel: frac(within, ma_voxels),
        covered: frac(tally.covered, tally.considered),
        samples_considered: tally.considered,
        samples_pruned: tally.samples - tally.considered,
        max_distance: dist.iter().copied().fold(0.0, f64::max) / h,
        max_gap: tally.max_gap / h,
    }))
}

/// A cheap multiplicative hasher for cell keys (FxHash's mixing step).
#[derive(Default)]
struct CellHasher(u64);

impl std::hash::Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut w = [0u8; 8];
            w[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(w));
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_i64(&mut self, x: i64) {
        self.write_u64(x as u64);
    }
    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }
}

/// A uniform hash grid of points, for nearest-point queries.
struct PointGrid {
    cell: f64,
    points: Vec<DVec3>,
    /// Cell → range of `order`.
    cells: HashMap<[i64; 3], (u32, u32), BuildHasherDefault<CellHasher>>,
    /// Point indices sorted by cell.
    order: Vec<u32>,
}

impl PointGrid {
    fn key(&self, p: DVec3) -> [i64; 3] {
        let c = (p / self.cell).floor();
        [c.x as i64, c.y as i64, c.z as i64]
    }

    fn new(points: Vec<DVec3>, cell: f64) -> Self {
        let mut g = PointGrid { cell, points, cells: HashMap::default(), order: Vec::new() };
        let mut keyed: Vec<([i64; 3], u32)> = g.points.iter().enumerate().map(|(i, p)| (g.key(*p), i as u32)).collect();
        keyed.sort_unstable();
        let mut start = 0;
        while start < keyed.len() {
            let k = keyed[start].0;
            let mut end = start;
            while end < keyed.len() && keyed[end].0 == k {
                end += 1;
            }
            g.cells.insert(k, (start as u32, end as u32));
            start = end;
        }
        g.order = keyed.into_iter().map(|(_, i)| i).collect();
        g
    }

    /// [`Self::shell`] 0 and 1: among the points it hands `f`, every point
    /// within one cell of `p`.
    fn near_cells(&self, p: DVec3, c: [i64; 3], f: &mut impl FnMut(u32, f64)) {
        self.shell(p, c, 0, f);
        self.shell(p, c, 1, f);
    }

    /// Calls `f(i, |points[i] − p|)` for every point i in the cells at
    /// Chebyshev distance `k` from cell `c` (`p`'s).
    fn shell(&self, p: DVec3, c: [i64; 3], k: i64, f: &mut impl FnMut(u32, f64)) {
        let mut scan = |x: i64, y: i64, z: i64| {
            if let Some(&(a, b)) = self.cells.get(&[x, y, z]) {
                for &i in &self.order[a as usize..b as usize] {
                    f(i, (self.points[i as usize] - p).length());
                }
            }
        };
        for x in c[0] - k..=c[0] + k {
            for y in c[1] - k..=c[1] + k {
                if (x - c[0]).abs() == k || (y - c[1]).abs() == k {
                    for z in c[2] - k..=c[2] + k {
                        scan(x, y, z);
                    }
                } else {
                    scan(x, y, c[2] - k);
                    if k > 0 {
                        scan(x, y, c[2] + k);
                    }
                }
            }
        }
    }

    /// Whether some point lies within distance `r` of `p` (inclusive).
    #[cfg(test)]
    fn any_within(&self, p: DVec3, r: f64) -> bool {
        let lo = self.key(p - DVec3::splat(r));
        let hi = self.key(p + DVec3::splat(r));
        let r2 = r * r;
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    if let Some(&(a, b)) = self.cells.get(&[x, y, z]) {
                        if self.order[a as usize..b as usize].iter().any(|&i| (self.points[i as usize] - p).length_squared() <= r2) {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::{builtin, BuiltinParams};

    /// Largest distance from a point of `probe` to the nearest sample.
    fn max_gap(samples: &[Sample], probe: &[DVec3]) -> f64 {
        probe.iter().map(|p| samples.iter().map(|s| (s.pos - *p).length()).fold(f64::INFINITY, f64::min)).fold(0.0, f64::max)
    }

    #[test]
    fn samples_are_on_the_medial_axis_at_the_right_depth() {
        let s = 0.02;
        for name in KNOWN {
            let solid = builtin(name, &BuiltinParams::default()).unwrap();
            let samples = samples(name, s).unwrap();
            assert!(samples.len() > 50, "{name}: {} samples", samples.len());
            for x in &samples {
                let depth = -solid.sdf(x.pos);
                assert!((depth - x.df).abs() < 1e-12, "{name} at {}: depth {depth}, sample says {}", x.pos, x.df);
                assert!((x.spread > 0.0 || x.df < 1e-9) && x.spread <= 2.0 * x.df + 1e-12, "{name}: spread {}", x.spread);
                // Medial: off the MA, stepping ε along ± a direction, the
                // closest points of the two sides differ by much more than ε.
                let eps = 1e-7;
                let moved = [DVec3::X, DVec3::Y, DVec3::Z, DVec3::new(1.0, 1.0, 1.0).normalize()]
                    .iter()
                    .map(|&e| (solid.closest(x.pos + e * eps) - solid.closest(x.pos - e * eps)).length())
                    .fold(0.0, f64::max);
                assert!(moved > 1e3 * eps || x.df < 1e-9, "{name} at {}: not a ridge point", x.pos);
            }
            let pairs = true_medial_axis(name, s).unwrap();
            assert_eq!(pairs.len(), samples.len());
        }
        assert!(true_medial_axis("gear", 0.1).is_none());
        assert!(true_medial_axis("builtin:torus", 0.1).is_some());
    }

    #[test]
    fn grid_queries_match_brute_force() {
        let mut x = 12345u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let pts: Vec<DVec3> = (0..500).map(|_| DVec3::new(next(), next(), 0.1 * next())).collect();
        let g = PointGrid::new(pts.clone(), 0.05);
        let queries: Vec<DVec3> = (0..2_000).map(|_| DVec3::new(1.5 * next(), 1.5 * next(), 1.5 * next())).collect();
        for p in &queries {
            // Shells 0 ..= k visit each point within k cells once, and hand
            // it its exact distance.
            let c = g.key(*p);
            let mut seen = vec![0u32; pts.len()];
            for k in 0..=2 {
                g.shell(*p, c, k, &mut |i, d| {
                    seen[i as usize] += 1;
                    assert_eq!(d, (pts[i as usize] - *p).length());
                });
                for (q, n) in pts.iter().zip(&seen) {
                    assert!(*n <= 1);
                    if (*q - *p).length() <= k as f64 * g.cell {
                        assert_eq!(*n, 1, "a point within {k} cells not visited");
                    }
                }
            }
            for r in [0.01, 0.05, 0.07] {
                let brute = pts.iter().any(|q| (*q - *p).length() <= r);
                assert_eq!(g.any_within(*p, r), brute);
            }
        }
    }

    /// The figures of [`accuracy`] by brute force over every sample and
    /// every MA voxel.
    fn brute_accuracy(name: &str, ma: &[DVec3], h: f64, lambda_voxels: f64) -> MaAccuracy {
        let samples = samples(name, h / SAMPLES_PER_VOXEL).unwrap();
        let nearest = |p: DVec3, to: &mut dyn Iterator<Item = DVec3>| to.map(|q| (q - p).length()).fold(f64::INFINITY, f64::min);
        let dist: Vec<f64> = ma.iter().map(|m| nearest(*m, &mut samples.iter().map(|s| s.pos))).collect();
        let considered: Vec<&Sample> = samples.iter().filter(|s| s.df >= h && s.spread >= lambda_voxels * h).collect();
        let gap: Vec<f64> = considered.iter().map(|s| nearest(s.pos, &mut ma.iter().copied())).collect();
        let frac = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
        MaAccuracy {
            ma_voxels: ma.len() as u64,
            within_one_voxel: frac(dist.iter().filter(|&&d| d <= h).count(), ma.len()),
            covered: frac(gap.iter().filter(|&&d| d <= 1.5 * h).count(), considered.len()),
            samples_considered: considered.len() as u64,
            samples_pruned: (samples.len() - considered.len()) as u64,
            max_distance: dist.iter().copied().fold(0.0, f64::max) / h,
            max_gap: gap.iter().copied().fold(0.0, f64::max) / h,
        }
    }

    #[test]
    fn accuracy_in_chunks_is_the_brute_force_one() {
        let h = 0.1;
        let mut rng = crate::test_util::Rng::new(99);
        let mut next = || rng.range(-1.0, 1.0);
        for name in KNOWN {
            let axis: Vec<DVec3> = samples(name, h).unwrap().iter().map(|s| s.pos).collect();
            // The axis jittered by up to a voxel, a few points far off it
            // (the passes of doubled reach), and the axis minus a half
            // (samples with no MA voxel near: the tree's fallback).
            let mut ma: Vec<DVec3> = axis.iter().map(|m| *m + DVec3::new(next(), next(), next()) * h).collect();
            ma.extend([DVec3::new(3.0, 0.1, -0.2), DVec3::new(0.2, 2.5, 0.0), DVec3::new(-0.3, 0.3, 9.0)]);
            let half: Vec<DVec3> = axis.iter().copied().filter(|m| m.x + m.y > 0.0).collect();
            for set in [&axis, &ma, &half, &Vec::new()] {
                let want = brute_accuracy(name, set, h, 2.0);
                for chunk in [7, 1000, CHUNK] {
                    let got = accuracy_in_chunks(name, || Ok::<_, ()>(set.clone()), h, 2.0, chunk).unwrap().unwrap();
                    assert_eq!(format!("{got:?}"), format!("{want:?}"), "{name}, {} voxels, chunks of {chunk}", set.len());
                }
            }
        }
    }

    #[test]
    fn box_sheets_are_complete_and_spaced() {
        let s = 0.05;
        let b = samples("box", s).unwrap();
        // Mid-plane sheet z = 0, |x| ≤ 1, |y| ≤ 0.5, and the 45° sheet from the
        // edge x = 1.5, y = 1: points (1.5 − t, 1 − t, z), |z| ≤ 0.5 − t.
        let mut probe = Vec::new();
        for i in 0..=40 {
            for j in 0..=20 {
                probe.push(DVec3::new(-1.0 + 2.0 * i as f64 / 40.0, -0.5 + j as f64 / 20.0, 0.0));
                let t = 0.5 * j as f64 / 20.0;
                let z = (0.5 - t) * (2.0 * i as f64 / 40.0 - 1.0);
                probe.push(DVec3::new(1.5 - t, 1.0 - t, z));
            }
        }
        assert!(max_gap(&b, &probe) <= s + 1e-12);
        // No sample twice.
        let g = PointGrid::new(b.iter().map(|x| x.pos).collect(), s);
        for (i, x) in b.iter().enumerate() {
            let dup = g.cells[&g.key(x.pos)];
            let n = g.order[dup.0 as usize..dup.1 as usize].iter().filter(|&&k| k as usize != i && (b[k as usize].pos - x.pos).length() < 1e-12).count();
            assert_eq!(n, 0, "box sample {} repeated", x.pos);
        }
        // Pruning spread: √2·d on the edge sheets, 1 on the mid-plane.
        for x in &b {
            if x.pos.z.abs() < 1e-12 && x.pos.x.abs() < 1.0 - 1e-9 && x.pos.y.abs() < 0.5 - 1e-9 {
                assert!((x.spread - 1.0).abs() < 1e-12);
            } else if x.df < 0.5 - 1e-9 {
                assert!((x.spread - SQRT_2 * x.df).abs() < 1e-12, "box at {}: spread {}", x.pos, x.spread);
            }
        }
    }

    #[test]
    fn cylinder_is_axis_and_cones() {
        let s = 0.02;
        let c = samples("cylinder", s).unwrap();
        // No mid-plane (height 2 > diameter 1).
        assert!(!c.iter().any(|x| x.pos.z.abs() < 1e-9 && x.pos.truncate().length() > 1e-9));
        let mut probe = Vec::new();
        for i in 0..=50 {
            probe.push(DVec3::new(0.0, 0.0, -0.5 + i as f64 / 50.0));
            let rho = 0.5 * i as f64 / 50.0;
            for k in 0..12 {
                let t = TAU * k as f64 / 12.0;
                probe.push(DVec3::new(rho * t.cos(), rho * t.sin(), 0.5 + rho));
                probe.push(DVec3::new(rho * t.cos(), rho * t.sin(), -0.5 - rho));
            }
        }
        assert!(max_gap(&c, &probe) <= s);
        // A flat cylinder has its mid-plane disc instead of the axis.
        let mut flat = Vec::new();
        cylinder_samples(1.0, 0.25, s, &mut |x| flat.push(x));
        assert!(flat.iter().any(|x| x.pos.z == 0.0 && x.pos.truncate().length() > 0.5 && x.df == 0.25));
        assert!(!flat.iter().any(|x| x.pos.truncate().length() < 0.7 && x.pos.z != 0.0));
    }

    #[test]
    fn accuracy_of_the_true_axis_is_perfect_and_of_a_shifted_one_is_not() {
        let h = 0.02;
        for name in KNOWN {
            let ma: Vec<DVec3> = samples(name, h).unwrap().iter().map(|s| s.pos).collect();
            let ok = |v: &Vec<DVec3>| Ok::<_, ()>(v.clone());
            let a = accuracy(name, || ok(&ma), h, 2.0).unwrap().unwrap();
            assert_eq!(a.within_one_voxel, 1.0, "{name}");
            assert_eq!(a.covered, 1.0, "{name}");
            assert!(a.max_distance <= 1.0 / SAMPLES_PER_VOXEL + 1e-9, "{name}: {a:?}");
            assert!(a.max_gap <= 1.0, "{name}: {a:?}");
            assert_eq!(a.samples_considered + a.samples_pruned, samples(name, h / SAMPLES_PER_VOXEL).unwrap().len() as u64);
            let shifted: Vec<DVec3> = ma.iter().map(|m| *m + DVec3::splat(2.0 * h)).collect();
            let b = accuracy(name, || ok(&shifted), h, 2.0).unwrap().unwrap();
            assert!(b.within_one_voxel < 1.0 && b.covered < 1.0, "{name}: {b:?}");
            if matches!(name, "torus" | "hollow-sphere" | "capsule") {
                assert_eq!(a.samples_pruned, 0, "{name}");
            } else {
                assert!(a.samples_pruned > 0, "{name}");
            }
        }
        // No closed form: the positions are not even asked for.
        let never = || -> Result<Vec<DVec3>, ()> { panic!("positions asked for without a closed form") };
        assert!(matches!(accuracy("soccer-ball", never, 0.1, 2.0), Ok(None)));
    }
}
