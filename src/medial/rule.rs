//! The MA rules: which voxels of Ω are medial ([`MaMethod`]), from the
//! closest points of a voxel and its face neighbours.

use glam::DVec3;

use crate::lattice::{lattice_point, GridSpec};
use crate::tree::{Coord, Tree};

/// How the medial axis is extracted.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum MaMethod {
    /// Closest-point divergence with pruning length λ (voxels).
    Feature {
        /// Pruning length in voxels.
        lambda: f64,
        /// Growth g of the pruning length with depth: λ·max(1, g·DF/h).
        growth: f64,
        /// Declared boundary noise amplitude ε in voxels (0: exact input).
        noise: f64,
    },
    /// 7-point Laplacian of DF (in voxel units) below `threshold`.
    Laplacian {
        /// Threshold, a small negative number.
        threshold: f64,
    },
}

impl MaMethod {
    /// Default λ of the feature rule, in voxels.
    pub const DEFAULT_LAMBDA: f64 = 2.0;
    /// Default growth of the pruning length with depth, per voxel: from a
    /// depth of 8 voxels on, the length is λ·DF/(8h).
    pub const DEFAULT_LAMBDA_GROWTH: f64 = 0.125;
    /// Default Laplacian threshold.
    pub const DEFAULT_LAPLACIAN_THRESHOLD: f64 = -0.3;

    /// Whether the rule reads the solid's level set (the Laplacian does,
    /// outside Ω); the feature rule needs only the closest points, so the
    /// pipeline sends the level set to disk before the medial stage.
    pub fn reads_level_set(&self) -> bool {
        matches!(self, MaMethod::Laplacian { .. })
    }

    /// Method name as on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            MaMethod::Feature { .. } => "feature",
            MaMethod::Laplacian { .. } => "laplacian",
        }
    }

    /// The method's parameter (λ or threshold).
    pub fn parameter(&self) -> f64 {
        match *self {
            MaMethod::Feature { lambda, .. } => lambda,
            MaMethod::Laplacian { threshold } => threshold,
        }
    }

    /// The declared boundary noise ε in voxels (0 for the Laplacian).
    pub fn noise(&self) -> f64 {
        match *self {
            MaMethod::Feature { noise, .. } => noise,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// The feature rule with λ, the default growth and no declared noise.
    pub fn feature(lambda: f64) -> Self {
        MaMethod::Feature { lambda, growth: Self::DEFAULT_LAMBDA_GROWTH, noise: 0.0 }
    }

    /// The growth of the pruning length with depth (0 for the Laplacian).
    pub fn growth(&self) -> f64 {
        match self {
            MaMethod::Feature { growth, .. } => *growth,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// Depth (voxels) above which [`super::Thinning::Full`] erodes the axis at a
    /// voxel when boundary noise ε is declared, `spread` the spread of the
    /// spokes there ([`super::sheet::spoke_spread`]): max(9ε, 20ε / max(spread, ½)²)
    /// (0 without noise, and for the Laplacian).
    ///
    /// With noise the rule keeps the sheet of a convex edge whose normals
    /// differ by φ from the depth d where its feet, 2·sin(φ/2)·d apart,
    /// clear the noise bound 4·√(ε·d): d = 16ε / s² with s = 2·sin(φ/2),
    /// the spread of the spokes on that sheet (8ε at a right angle, 31ε
    /// between the soccer ball's faces, 42° apart). Around that depth the
    /// rule's decision flips under any perturbation and the rim moves by
    /// voxels, the more the more obtuse the edge: the margin s·d − 4·√(εd)
    /// grows only at s/2 per voxel there. Deleting the simple voxels (curve
    /// ends and sheet rims, [`crate::thinning::prune::erode_shallow`]) shallower
    /// than 1.25 times that depth removes that band and keeps the topology.
    /// Spreads under ½ (edges flatter than 29°, and the spurs noise grows on
    /// a face, whose spokes are all but parallel) count as ½: at most 80ε.
    /// The floor 9ε covers corners where three faces meet (the gear's tooth
    /// tips), whose sheets end near 8ε whatever the spread reads.
    ///
    /// Both constants are calibrated on meshes with 0.3-voxel noise
    /// (`tests/ma_stability.rs`; the figures are in the README's
    /// "Stability under boundary noise").
    pub fn rim_depth(&self, spread: f64) -> f64 {
        match self {
            MaMethod::Feature { noise, .. } => (9.0 * noise).max(20.0 * noise / spread.max(0.5).powi(2)),
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// The largest [`MaMethod::rim_depth`] at any spread.
    pub fn max_rim_depth(&self) -> f64 {
        self.rim_depth(0.0)
    }

    /// Tolerance (voxels) of the nested-spur pruning after full thinning
    /// ([`crate::thinning::prune::prune_spurs`]): ¾λ for the feature rule (a branch
    /// whose balls stick out of the other medial balls by less than that
    /// goes; ¾ measured on noisy meshes: ½λ leaves noise spurs, λ gains
    /// nothing more), 0 for the Laplacian (only exactly nested spurs).
    pub fn spur_tolerance(&self) -> f64 {
        match *self {
            MaMethod::Feature { lambda, .. } => 0.75 * lambda,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }
}

pub(super) const FACE: [Coord; 6] = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]];

pub(super) fn add(a: Coord, b: Coord) -> Coord {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub(super) fn v3(a: [f32; 3]) -> DVec3 {
    DVec3::new(a[0] as f64, a[1] as f64, a[2] as f64)
}

/// DF and closest point at a voxel of Ω (`None` outside Ω): the interior
/// field as the MA rules read it, from the whole field or from one tile.
/// The rules are generic over it, so that a tile's lookup is inlined.
pub(super) trait Feet: Fn(Coord) -> Option<(f32, [f32; 3])> {}

impl<T: Fn(Coord) -> Option<(f32, [f32; 3])> + ?Sized> Feet for T {}

/// `v.length() > r`, the same answer bit for bit, with the square root
/// taken only when |v|² lies within a relative 10⁻⁹ of r² (`r` ≥ 0 and
/// finite). Outside that margin the rounding of |v|² and r² (a few ulps)
/// cannot change the comparison.
#[inline]
pub(super) fn longer_than(v: DVec3, r: f64) -> bool {
    let (d2, r2) = (v.length_squared(), r * r);
    if d2 < r2 * (1.0 - 1e-9) {
        false
    } else if d2 > r2 * (1.0 + 1e-9) {
        true
    } else {
        v.length() > r
    }
}

/// The squared distance (world units²) below which two feet cannot pass
/// the feature rule's length test at any voxel, for [`is_medial`]'s
/// `near_feet`: the length at depth d is λ·h·max(1, g·d) or more, so
/// (λ·h)² less a relative margin of 10⁻⁶, far above rounding (`None` for
/// the Laplacian, which compares no feet).
pub(super) fn near_feet_limit(method: MaMethod, h: f64) -> Option<f64> {
    match method {
        MaMethod::Feature { lambda, .. } => Some((lambda * h) * (lambda * h) * (1.0 - 1e-6)),
        MaMethod::Laplacian { .. } => None,
    }
}

/// The feature rule at voxel `c` (closest point `cp`): medial when some face
/// neighbour pair diverges and `c` is the pair's voxel nearer the bisector.
/// `lambda` and `noise` in voxels, `growth` per voxel of depth. With
/// `near_feet` no pair can diverge, and only the one-voxel layer is tested.
#[allow(clippy::too_many_arguments)]
fn feature_medial(get: &(impl Feet + ?Sized), spec: &GridSpec, c: Coord, cp: [f32; 3], lambda: f64, growth: f64, noise: f64, near_feet: bool) -> bool {
    let h = spec.voxel_size;
    // Under declared noise a one-voxel layer is within what the noise makes.
    if noise == 0.0 && in_layer(get, h, c, cp) {
        return true;
    }
    if near_feet {
        return false;
    }
    let p = spec.world(c);
    let cp = v3(cp);
    let depth = (p - cp).length() / h;
    let lambda_world = (lambda * (growth * depth).max(1.0)).max(4.0 * (noise * depth).sqrt()) * h;
    for d in FACE {
        let qc = add(c, d);
        let Some((_, cq)) = get(qc) else { continue };
        let cq = v3(cq);
        if !longer_than(cp - cq, lambda_world) {
            continue;
        }
        let q = spec.world(qc);
        let ep = ((p - cp).length() - (p - cq).length()).abs();
        let eq = ((q - cq).length() - (q - cp).length()).abs();
        if ep < eq || (ep == eq && c < qc) {
            return true;
        }
    }
    false
}

/// Whether `c` (closest point `cp`) lies in a layer of Ω one voxel thick:
/// both face neighbours along some axis are outside, and the spoke from the
/// foot to `c` runs along that axis (within 45°). No face-neighbour pair of
/// Ω straddles the medial sheet there (a plate one voxel thick), but the
/// sheet passes within half a voxel of `c`. Where a row of voxels just
/// grazes a curved surface it holds one voxel too, but there the spoke is
/// across the row: not a layer.
pub(super) fn in_layer(get: &(impl Feet + ?Sized), h: f64, c: Coord, cp: [f32; 3]) -> bool {
    let spoke = lattice_point(c, h) - v3(cp);
    // A neighbour outside puts the boundary within a voxel: deeper voxels
    // (nearly all) are never in a layer.
    if longer_than(spoke, h * (1.0 + 1e-6)) {
        return false;
    }
    let len = spoke.length();
    len > 0.0
        && (0..3).any(|a| {
            let (mut lo, mut hi) = (c, c);
            lo[a] -= 1;
            hi[a] += 1;
            spoke[a].abs() >= std::f64::consts::FRAC_1_SQRT_2 * len && get(lo).is_none() && get(hi).is_none()
        })
}

/// The Laplacian rule at voxel `c` (DF `f`): neighbours outside Ω read −sdf
/// from the level set.
fn laplacian_medial(get: &(impl Feet + ?Sized), level_set: &Tree, h: f64, c: Coord, f: f32, threshold: f64) -> bool {
    let sum: f64 = FACE
        .iter()
        .map(|d| {
            let q = add(c, *d);
            get(q).map_or(-(level_set.get(q) as f64), |(df, _)| df as f64)
        })
        .sum();
    (sum - 6.0 * f as f64) / h < threshold
}

/// Whether voxel `c` is medial by `method`.
/// `level_set` may be `None` unless [`MaMethod::reads_level_set`].
/// `near_feet`: the caller knows that every face neighbour of `c` in Ω has
/// its closest point within [`near_feet_limit`] (squared) of `c`'s, so that
/// no pair passes the feature rule's length test; the answer is the same
/// either way.
#[allow(clippy::too_many_arguments)]
pub(super) fn is_medial(
    get: &(impl Feet + ?Sized),
    spec: &GridSpec,
    level_set: Option<&Tree>,
    method: MaMethod,
    c: Coord,
    df: f32,
    cp: [f32; 3],
    near_feet: bool,
) -> bool {
    match method {
        MaMethod::Feature { lambda, growth, noise } => feature_medial(get, spec, c, cp, lambda, growth, noise, near_feet),
        MaMethod::Laplacian { threshold } => {
            let level_set = level_set.expect("the Laplacian rule is given the level set");
            laplacian_medial(get, level_set, spec.voxel_size, c, df, threshold)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `longer_than` answers as `length() > r` does, also for lengths a
    /// few ulps either side of `r`, where comparing squares alone would
    /// not (a length one ulp above `r` can square to exactly `r²`'s
    /// neighbour and round back to `r`).
    #[test]
    fn longer_than_is_the_length_comparison() {
        let mut rng = crate::test_util::Rng::new(5);
        let mut near = 0;
        for _ in 0..200_000 {
            let r = 10f64.powf(rng.range(-4.0, 3.0));
            let dir = DVec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)).normalize_or(DVec3::X);
            let mut v = dir * r;
            // Walk the length by a few ulps either way.
            for _ in 0..(rng.next() % 5) {
                v = if rng.next() & 1 == 0 { v.map(f64::next_up) } else { v.map(f64::next_down) };
            }
            near += (v.length() == r) as u32;
            assert_eq!(longer_than(v, r), v.length() > r, "v = {v:?}, r = {r}");
            let far = v * rng.range(0.5, 1.5);
            assert_eq!(longer_than(far, r), far.length() > r, "v = {far:?}, r = {r}");
        }
        assert!(near > 1000, "only {near} lengths landed on r: the boundary is not exercised");
        for (v, r) in [(DVec3::ZERO, 0.0), (DVec3::X, 0.0), (DVec3::X * 1e-300, 0.0), (DVec3::Y * 1e-300, 1e-300)] {
            assert_eq!(longer_than(v, r), v.length() > r, "v = {v:?}, r = {r}");
        }
    }
}
