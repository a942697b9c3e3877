//! Where the axis is sheet-like ([`SheetTest`]), and the spread of the
//! spokes around a voxel ([`spoke_spread`]).

use glam::DVec3;

use crate::lattice::{lattice_point, GridSpec};
use crate::tree::Coord;
use crate::voxelset::VoxelSet;

use super::closest::{ClosestPoint, InteriorField};
use super::rule::{add, in_layer, longer_than, v3, Feet, MaMethod};

/// The λ the sheet test uses for `method` (1 voxel for the Laplacian).
pub(super) fn sheet_lambda(method: MaMethod) -> f64 {
    match method {
        MaMethod::Feature { lambda, .. } => lambda,
        MaMethod::Laplacian { .. } => 1.0,
    }
}

/// Whether one-voxel layers count as sheets for `method`: on exact input
/// only, as they count as medial there.
pub(super) fn sheet_layers(method: MaMethod) -> bool {
    method.noise() == 0.0
}

/// `sheet_at` at voxel `c`, its feet searched in `source` voxel by voxel
/// (outside `domain` there are none): for a voxel whose medial tile is
/// gone. They are the feet the tile held, bit for bit, since the tile's
/// refinement gives what a search at every voxel gives.
pub fn sheet_from_source(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec, lambda: f64, layers: bool, c: Coord) -> bool {
    let feet = |q: Coord| {
        domain.contains(q).then(|| {
            let (d, foot) = source.interior_closest(spec.world(q), f64::INFINITY);
            (d as f32, foot.as_vec3().to_array())
        })
    };
    sheet_at(&feet, spec.voxel_size, lambda, layers, c)
}

/// Half the side of the box of voxels [`spoke_spread`] reads (7³ voxels).
pub const SPOKE_RADIUS: i32 = 3;

/// The spread of the spokes around voxel `c` of Ω: the spokes (unit
/// vectors from the closest boundary point to the voxel) of the Ω voxels
/// within [`SPOKE_RADIUS`] (Chebyshev) split into two sides by 2-means,
/// seeded with `c`'s own spoke and the one farthest from it; the spread is
/// the distance between the two sides' mean directions. On the sheet of a
/// convex edge whose faces' normals differ by φ it is 2·sin(φ/2), the rate
/// at which the two sides' feet part with depth; around a curve-like axis
/// (spokes all round) about 2; near one face only, the noise's spread.
/// Averaging some 170 spokes a side is what makes it stable under boundary
/// noise, where a single pair of feet is not. Reads exact closest points.
pub fn spoke_spread(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec, c: Coord) -> f64 {
    let r = SPOKE_RADIUS;
    let mut spokes = Vec::with_capacity(((2 * r + 1) as usize).pow(3));
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                let u = [c[0] + dx, c[1] + dy, c[2] + dz];
                if !domain.contains(u) {
                    continue;
                }
                let p = spec.world(u);
                let (_, foot) = source.interior_closest(p, f64::INFINITY);
                if let Some(w) = (p - foot).try_normalize() {
                    spokes.push(w);
                }
            }
        }
    }
    let p = spec.world(c);
    let Some(own) = (p - source.interior_closest(p, f64::INFINITY).1).try_normalize() else { return 0.0 };
    let far = spokes.iter().copied().max_by(|x, y| (*x - own).length_squared().total_cmp(&(*y - own).length_squared())).unwrap_or(own);
    let (mut a, mut b) = (own, far);
    for _ in 0..8 {
        let (mut sa, mut sb) = (DVec3::ZERO, DVec3::ZERO);
        for &w in &spokes {
            if (w - a).length_squared() <= (w - b).length_squared() {
                sa += w;
            } else {
                sb += w;
            }
        }
        let (na, nb) = (sa.try_normalize().unwrap_or(a), sb.try_normalize().unwrap_or(a));
        if na == a && nb == b {
            break;
        }
        (a, b) = (na, nb);
    }
    (a - b).length()
}

/// Most clusters of feet a sheet-like voxel sees: two on a sheet, three or
/// four where sheets meet.
pub const MAX_SHEET_CLUSTERS: usize = 4;

/// Whether the medial axis is sheet-like at a voxel, from the closest
/// points (feet) of its 26-neighbourhood. On a sheet the feet fall into two
/// tight clusters, one per side, and where sheets meet into three or four;
/// near a curve-like axis they run in a continuum around the tube. So:
/// sheet-like when farthest-point clustering (Gonzalez) seeded with the
/// voxel's own foot covers every foot with at most
/// [`MAX_SHEET_CLUSTERS`] balls of radius 3h, and some seed lies more than
/// λ from the first. Feet whose spokes (foot to voxel) point more than
/// 120° apart are never one cluster, so the two sides of a plate thinner
/// than the clusters' radius stay apart; a one-voxel layer (see
/// `in_layer`) is sheet-like too. Thinning freezes surface points only
/// where this holds ([`crate::thinning::ThinOptions::sheet`]), so the
/// transient ribbons that appear while a thick tube is peeled are not
/// frozen into patches.
pub struct SheetTest<'a> {
    /// The interior field.
    pub field: &'a InteriorField,
    /// The pruning length λ, voxels.
    pub lambda: f64,
}

impl SheetTest<'_> {
    /// The test at voxel `c` (false outside Ω).
    pub fn is_sheet(&self, c: Coord) -> bool {
        sheet_at(&|q| self.field.get(q), self.field.spec.voxel_size, self.lambda, true, c)
    }

    /// Every voxel of `domain` where the test holds.
    pub fn sheet_set(&self, domain: &VoxelSet) -> VoxelSet {
        domain.iter().filter(|&c| self.is_sheet(c)).collect()
    }
}

/// [`SheetTest`] at voxel `c` over `get` (`h` the voxel size).
pub(super) fn sheet_at(get: &(impl Feet + ?Sized), h: f64, lambda: f64, layers: bool, c: Coord) -> bool {
    let Some((df, a)) = get(c) else { return false };
    // A one-voxel layer is a sheet whose two sides' feet are within a voxel.
    if layers && in_layer(get, h, c, a) {
        return true;
    }
    // Two neighbours q₁, q₂ whose feet are within 3h with spokes more than
    // 120° apart have |d₁u₁ − d₂u₂| ≤ |q₁ − q₂| + 3h ≤ (2√3 + 3)h, so
    // d₁² + d₂² + d₁d₂ ≤ 41.8h², both DF ≤ 6.5h and DF(c) ≤ 8.2h: deeper,
    // the spokes change nothing and are not computed (left zero).
    let spokes = df as f64 <= 9.0 * h;
    let spoke = |q: Coord, f: DVec3| if spokes { (lattice_point(q, h) - f).normalize_or_zero() } else { DVec3::ZERO };
    let a = v3(a);
    // The answer needs a cluster seed, which is a neighbour's foot, farther
    // than `reach` from the voxel's own: without such a foot it is no
    // (most of Ω, where the feet lie on one patch), and the spokes and the
    // clustering are skipped.
    let reach = lambda.max(1.0) * h;
    let mut voxels = [[0i32; 3]; 27];
    let mut feet = [(DVec3::ZERO, DVec3::ZERO); 27];
    let mut n = 0;
    let mut beyond = false;
    for dx in -1..=1 {
        for dy in -1..=1 {
            for dz in -1..=1 {
                let q = add(c, [dx, dy, dz]);
                if let Some((_, f)) = get(q) {
                    let f = v3(f);
                    beyond |= longer_than(f - a, reach);
                    voxels[n] = q;
                    feet[n].0 = f;
                    n += 1;
                }
            }
        }
    }
    if !beyond {
        return false;
    }
    // Each foot with its spoke (unit, foot to voxel; zero on the boundary).
    let own = spoke(c, a);
    for (f, &q) in feet[..n].iter_mut().zip(&voxels) {
        f.1 = spoke(q, f.0);
    }
    let feet = &feet[..n];
    // Farthest-point clustering (Gonzalez) from the voxel's own foot. Feet
    // whose spokes point more than 120° apart are never one cluster (they
    // lie on the two sides of a plate thinner than the clusters' radius):
    // within the radius they count as just beyond it.
    let tol = 3.0 * h;
    let apart = |f: &(DVec3, DVec3), s: &(DVec3, DVec3)| {
        let d = (f.0 - s.0).length();
        if d <= tol && f.1.dot(s.1) < -0.5 {
            tol.next_up()
        } else {
            d
        }
    };
    let mut seeds = [(a, own); MAX_SHEET_CLUSTERS];
    let mut k = 1;
    loop {
        let (far, dist) = feet.iter().map(|f| (*f, seeds[..k].iter().map(|s| apart(f, s)).fold(f64::INFINITY, f64::min))).fold(((a, own), 0.0), |m, x| {
            if x.1 > m.1 {
                x
            } else {
                m
            }
        });
        if dist <= tol {
            break;
        }
        if k == MAX_SHEET_CLUSTERS {
            return false;
        }
        seeds[k] = far;
        k += 1;
    }
    k >= 2 && seeds[1..k].iter().any(|s| (s.0 - a).length() > reach)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A convex wedge along z (outward normals `n1`, `n2`, `phi` apart,
    /// interior towards −x): its closest boundary point is the foot on the
    /// nearer face.
    struct Wedge {
        n1: DVec3,
        n2: DVec3,
    }

    impl Wedge {
        fn new(phi: f64) -> Self {
            let (s, c) = (phi / 2.0).sin_cos();
            Wedge { n1: DVec3::new(c, s, 0.0), n2: DVec3::new(c, -s, 0.0) }
        }

        fn inside(&self, p: DVec3) -> bool {
            self.n1.dot(p) < 0.0 && self.n2.dot(p) < 0.0
        }
    }

    impl ClosestPoint for Wedge {
        fn interior_closest(&self, p: DVec3, _: f64) -> (f64, DVec3) {
            let (d1, d2) = (-self.n1.dot(p), -self.n2.dot(p));
            if d1 <= d2 {
                (d1, p + d1 * self.n1)
            } else {
                (d2, p + d2 * self.n2)
            }
        }
    }

    /// On the sheet of a convex edge the spread of the spokes is
    /// 2·sin(φ/2), whatever the depth; beside one face only, 0.
    #[test]
    fn spoke_spread_is_the_edge_angle() {
        let spec = GridSpec { voxel_size: 0.5, min: [-60, -40, -8], max: [0, 40, 8] };
        for phi in [30f64, 42.0, 90.0, 150.0] {
            let wedge = Wedge::new(phi.to_radians());
            let mut domain = VoxelSet::new();
            for x in spec.min[0]..=spec.max[0] {
                for y in spec.min[1]..=spec.max[1] {
                    for z in spec.min[2]..=spec.max[2] {
                        if wedge.inside(spec.world([x, y, z])) {
                            domain.insert([x, y, z]);
                        }
                    }
                }
            }
            let want = 2.0 * (phi.to_radians() / 2.0).sin();
            for x in [-12, -30] {
                let s = spoke_spread(&wedge, &domain, &spec, [x, 0, 0]);
                assert!((s - want).abs() < 1e-9, "φ = {phi}°, x = {x}: spread {s}, want {want}");
            }
            // Far from the bisector every spoke in the box points off face 2.
            let s = spoke_spread(&wedge, &domain, &spec, [-50, -10, 0]);
            assert!(s < 1e-9, "φ = {phi}°: spread {s} beside one face");
        }
    }
}
