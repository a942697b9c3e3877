//! Built-in analytic solids (`builtin:NAME` on the CLI) with a signed
//! distance built from Rvachev R-functions (DESIGN §2.1).
//!
//! Convention: `sdf < 0` inside, in world units.
//!
//! Every solid is an [`Intersection`] of [`Piece`]s. A piece is a convex
//! [`Primitive`] with an exact SDF, or the complement of a primitive with an
//! exact SDF (a hole, notch, gap, bore or cavity). No solid uses a union.
//! Pieces are combined by the R-function, on the functions `f = −sdf`
//! (positive inside):
//!
//! ```text
//! R_α(x1, x2) = (x1 + x2 − sqrt(x1² + x2² − 2α·x1·x2)) / (1 + α)     (intersection)
//! sdf = −R_α(−s1, −s2) = (s1 + s2 + sqrt(s1² + s2² − 2α·s1·s2)) / (1 + α)
//! ```
//!
//! folded left to right over the pieces. A complement negates a piece's SDF.
//!
//! # Exactness (α = 1)
//! At α = 1 the fold is exactly `max` of the piece SDFs. For `p` inside an
//! intersection of pieces with exact SDFs, the distance to the boundary is
//! exactly the smallest interior distance over the pieces: the open ball of
//! that radius lies in every piece, and its touching point is on the solid's
//! boundary. So **the interior distance is exact**, and the closest point of
//! the active piece (the one achieving the max) is the true nearest boundary
//! point. Outside, `max` is only a lower bound of the distance: it is too
//! small wherever the nearest point of the active piece is not on the solid,
//! e.g. off convex edges and corners formed by two pieces, or above a hole
//! (gasket, 0.4 above its centre: 0.45 against the true 0.602); there the
//! active piece's closest point lies off the solid. `box`, `cylinder`,
//! `torus`, `hollow-sphere` and `capsule` are single exact primitives, hence
//! exact everywhere (sdf and closest point), and α has no effect on them.
//!
//! # α < 1
//! For α in (0, 1) the fold is smooth away from points where two pieces'
//! SDFs both vanish (the primitives' own creases, such as a box's interior
//! ridges, stay). The zero set does not depend on α (`R_α = 0` exactly when
//! `min(x1, x2) = 0`, and the signs agree), so the solid and its bounds are the
//! same for every α; only the distance values change, and they are only
//! first-order normalised on the boundary. R_α is not idempotent
//! (`R_α(x, x) ≠ x`), so each extra piece changes the value: inside,
//! `|sdf_α| ≤ |sdf_1|` and the field gets shallower with every fold;
//! outside, a fold can scale the value by up to `(2 + sqrt(2(1 − α)))/(1 + α)`,
//! so the field is steeper than 1. With many pieces the effect is large
//! (soccer ball, 32 pieces, α = 0.5: `sdf(0) = −0.089` against the exact
//! −0.915, and slopes near 10⁴ just outside). [`Solid::lipschitz`] returns a
//! proven bound; since the zero set is the same, the α = 1 solid (L = 1) is
//! the efficient one for locating the boundary.

use crate::geom::Aabb;
use glam::{DVec2, DVec3};

/// An analytic solid: signed distance, closest boundary point, bounds.
pub trait Solid: Send + Sync {
    /// Short name (`"box"`, `"torus"`, …), without the `builtin:` prefix.
    fn name(&self) -> &str;

    /// Tight axis-aligned box of the solid (not padded).
    fn bounds(&self) -> Aabb;

    /// Signed distance, `< 0` inside: exact inside at α = 1, a lower bound
    /// outside, approximate for α < 1 (see the module docs).
    fn sdf(&self, p: DVec3) -> f64;

    /// Closest boundary point. For α = 1 the closest point on the boundary
    /// of the active piece (the piece achieving the max): for `p` inside it is
    /// the exact nearest point of the solid's boundary. For α < 1 it is
    /// `p − sdf·∇sdf/|∇sdf|` with the analytic gradient (chain rule through
    /// R_α), falling back to the α = 1 rule where `∇sdf` vanishes; a
    /// single-primitive solid keeps its exact closest point.
    fn closest(&self, p: DVec3) -> DVec3;

    /// An upper bound `L` of `|∇sdf|` (1 for α = 1), so `|sdf(c)| > L·r`
    /// proves that the zero set does not come within `r` of `c`.
    fn lipschitz(&self) -> f64;

    /// The pieces (ascending) that alone give [`sdf`](Self::sdf) and
    /// [`closest`](Self::closest) at every point within `radius` of
    /// `centre`, into `out`, when there are at most `limit`: the medial
    /// stage's coarse cells use them. The default knows none (`false`).
    fn pieces_within(&self, centre: DVec3, radius: f64, limit: usize, out: &mut Vec<u32>) -> bool {
        let _ = (centre, radius, limit, out);
        false
    }

    /// `(|sdf|, closest)` at `p` from `pieces` alone: equal bit for bit to
    /// `(|sdf(p)|, closest(p))` where [`pieces_within`](Self::pieces_within)
    /// gave them for a ball holding `p`.
    fn closest_among(&self, pieces: &[u32], p: DVec3) -> (f64, DVec3) {
        let _ = pieces;
        (self.sdf(p).abs(), self.closest(p))
    }
}

/// Parameters of the built-in solids.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BuiltinParams {
    /// R-function parameter α in (0, 1]; 1 gives exact min/max.
    pub alpha: f64,
    /// Thickness of the `fin` solid's plate, world units, in (0, 2).
    pub fin_thickness: f64,
}

impl Default for BuiltinParams {
    /// α = 1, fin thickness 0.02.
    fn default() -> Self {
        BuiltinParams { alpha: 1.0, fin_thickness: 0.02 }
    }
}

/// A catalog entry: name, description and Betti numbers of a built-in solid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BuiltinInfo {
    /// Name as used in `builtin:NAME`.
    pub name: &'static str,
    /// One-line description with dimensions.
    pub description: &'static str,
    /// `[b0, b1, b2]`: components, tunnels (genus), cavities.
    pub betti: [u32; 3],
}

static CATALOG: [BuiltinInfo; 11] = [
    BuiltinInfo { name: "box", description: "box 3 × 2 × 1 (x, y, z)", betti: [1, 0, 0] },
    BuiltinInfo { name: "lblock", description: "L-shaped block: box 2 × 2 × 1 minus the 1 × 1 corner quarter x > 0, y > 0", betti: [1, 0, 0] },
    BuiltinInfo { name: "cylinder", description: "cylinder radius 0.5, height 2 along z", betti: [1, 0, 0] },
    BuiltinInfo { name: "torus", description: "torus R = 1, r = 0.35, axis z", betti: [1, 1, 0] },
    BuiltinInfo { name: "hollow-sphere", description: "ball radius 1 with a concentric spherical cavity radius 0.5", betti: [1, 0, 1] },
    BuiltinInfo { name: "gear", description: "spur gear, 16 teeth, tip radius 1, root radius 0.82, thickness 0.4, bore radius 0.25", betti: [1, 1, 0] },
    BuiltinInfo { name: "gasket", description: "plate 3 × 2 × 0.2 with a central hole (radius 0.45) and four bolt holes (radius 0.2)", betti: [1, 5, 0] },
    BuiltinInfo { name: "soccer-ball", description: "truncated icosahedron (12 pentagons, 20 hexagons, equal edges), circumradius 1", betti: [1, 0, 0] },
    BuiltinInfo { name: "genus3", description: "plate 3 × 1.2 × 0.4 with three through holes radius 0.3", betti: [1, 3, 0] },
    BuiltinInfo { name: "fin", description: "block 2 × 1.2 × 0.6 carrying a plate 0.6 high, fin_thickness thick, full length in y", betti: [1, 0, 0] },
    BuiltinInfo { name: "capsule", description: "capsule: segment (0, 0, ±0.7) along z swept by a ball radius 0.3", betti: [1, 0, 0] },
];

/// Every built-in solid with its description and Betti numbers.
pub fn catalog() -> &'static [BuiltinInfo] {
    &CATALOG
}

/// Why a built-in solid could not be made.
#[derive(thiserror::Error, Debug)]
pub enum BuiltinError {
    /// No built-in solid has this name.
    #[error("unknown built-in solid `{name}` (known: {known})")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// A parameter is out of range.
    #[error("invalid built-in solid parameter: {0}")]
    BadParameter(String),
}

/// The built-in solid `name` (an optional `builtin:` prefix is accepted).
///
/// # Errors
/// [`BuiltinError::Unknown`] for a name not in [`catalog`];
/// [`BuiltinError::BadParameter`] unless α is in (0, 1] and `fin_thickness`
/// is finite and > 0 (and, for `fin`, < 2, the block width).
pub fn builtin(name: &str, params: &BuiltinParams) -> Result<Box<dyn Solid>, BuiltinError> {
    Ok(Box::new(build(name, params)?))
}

/// The R_α intersection in SDF form and its partial derivatives:
/// `M = (s1 + s2 + S)/(1 + α)`, `S = sqrt(s1² + s2² − 2α·s1·s2)`,
/// `∂M/∂s1 = (1 + (s1 − α·s2)/S)/(1 + α)` (and symmetrically).
#[inline]
fn r_intersect(s1: f64, s2: f64, alpha: f64) -> (f64, f64, f64) {
    let k = 1.0 / (1.0 + alpha);
    let ss = (s1 * s1 + s2 * s2 - 2.0 * alpha * s1 * s2).max(0.0).sqrt();
    let m = (s1 + s2 + ss) * k;
    if ss > 0.0 {
        (m, (1.0 + (s1 - alpha * s2) / ss) * k, (1.0 + (s2 - alpha * s1) / ss) * k)
    } else {
        (m, k, k)
    }
}

/// A proven bound of `|∇|` for the left fold of `n` 1-Lipschitz pieces.
///
/// One fold `M(g, s)` with `|∇g| ≤ L`, `|∇s| ≤ 1` has `|∇M| ≤ a·L + b`
/// (`a, b ≥ 0` the partials), whose supremum over `(s1, s2)` is
/// `(L + 1 + sqrt(wᵀQ⁻¹w))/(1 + α)` with `w = (L − α, 1 − αL)`,
/// `Q = [[1, −α], [−α, 1]]`, i.e. `wᵀQ⁻¹w = ((1 − α)(L + 1)² − 2(L − α)(1 − αL))/(1 + α)`.
fn fold_lipschitz(n: usize, alpha: f64) -> f64 {
    if alpha >= 1.0 {
        return 1.0;
    }
    let a = alpha;
    let mut l: f64 = 1.0;
    for _ in 1..n {
        let q = ((1.0 - a) * (l + 1.0) * (l + 1.0) - 2.0 * (l - a) * (1.0 - a * l)) / (1.0 + a);
        l = (l + 1.0 + q.max(0.0).sqrt()) / (1.0 + a);
    }
    l
}

/// An intersection of pieces folded left to right with R_α (at α = 1,
/// exactly `max` of the piece SDFs).
#[derive(Clone, Debug)]
pub struct Intersection {
    name: String,
    pieces: Vec<Piece>,
    alpha: f64,
    bounds: Aabb,
    lipschitz: f64,
}

impl Intersection {
    /// An intersection with the given tight `bounds` (not computed: the
    /// caller knows them).
    ///
    /// # Panics
    /// If `pieces` is empty or α is not in (0, 1].
    pub fn new(name: impl Into<String>, pieces: Vec<Piece>, bounds: Aabb, alpha: f64) -> Self {
        assert!(!pieces.is_empty(), "an intersection needs a piece");
        assert!(alpha > 0.0 && alpha <= 1.0, "alpha must be in (0, 1]");
        let lipschitz = fold_lipschitz(pieces.len(), alpha);
        Intersection { name: name.into(), pieces, alpha, bounds, lipschitz }
    }

    /// The pieces, in fold order.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// The R-function parameter α.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The SDF and its analytic gradient (chain rule through R_α:
    /// `∇M = ∂M/∂s1·∇s1 + ∂M/∂s2·∇s2` at each fold).
    pub fn sdf_gradient(&self, p: DVec3) -> (f64, DVec3) {
        let (mut s, _, mut g) = self.pieces[0].eval(p);
        for piece in &self.pieces[1..] {
            let (si, _, gi) = piece.eval(p);
            if self.alpha == 1.0 {
                if si > s {
                    s = si;
                    g = gi;
                }
            } else {
                let (m, a, b) = r_intersect(s, si, self.alpha);
                s = m;
                g = g * a + gi * b;
            }
        }
        (s, g)
    }

    /// Index of the active piece: the first one achieving the max SDF.
    fn active(&self, p: DVec3) -> usize {
        let mut best = f64::NEG_INFINITY;
        let mut best_i = 0;
        for (i, piece) in self.pieces.iter().enumerate() {
            let s = piece.sdf(p);
            if s > best {
                best = s;
                best_i = i;
            }
        }
        best_i
    }
}

impl Solid for Intersection {
    fn name(&self) -> &str {
        &self.name
    }

    fn bounds(&self) -> Aabb {
        self.bounds
    }

    fn sdf(&self, p: DVec3) -> f64 {
        let mut s = self.pieces[0].sdf(p);
        if self.alpha == 1.0 {
            for piece in &self.pieces[1..] {
                s = s.max(piece.sdf(p));
            }
        } else {
            for piece in &self.pieces[1..] {
                s = r_intersect(s, piece.sdf(p), self.alpha).0;
            }
        }
        s
    }

    fn closest(&self, p: DVec3) -> DVec3 {
        if self.alpha < 1.0 && self.pieces.len() > 1 {
            let (s, g) = self.sdf_gradient(p);
            let n = g.length();
            if n > 1e-12 {
                return p - g * (s / n);
            }
        }
        self.pieces[self.active(p)].eval(p).1
    }

    fn lipschitz(&self) -> f64 {
        self.lipschitz
    }

    /// A lone piece always; at α = 1, the pieces within `2·radius` of the
    /// largest SDF at `centre`. All pieces are 1-Lipschitz, so any other
    /// stays strictly below one of these over the ball: `max` of these is
    /// `max` of all (the same f64), and the first of them reaching it is the
    /// first of all. Below α = 1 every piece blends in: `false`.
    fn pieces_within(&self, centre: DVec3, radius: f64, limit: usize, out: &mut Vec<u32>) -> bool {
        out.clear();
        if self.pieces.len() == 1 {
            out.push(0);
            return true;
        }
        if self.alpha < 1.0 {
            return false;
        }
        let s: Vec<f64> = self.pieces.iter().map(|piece| piece.sdf(centre)).collect();
        let lead = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Round-off of the piece SDFs is far below this slack.
        let floor = lead - 2.0 * radius - 1e-9 * (1.0 + radius + centre.abs().max_element());
        for (i, &si) in s.iter().enumerate() {
            if si >= floor {
                if out.len() == limit {
                    return false;
                }
                out.push(i as u32);
            }
        }
        true
    }

    fn closest_among(&self, pieces: &[u32], p: DVec3) -> (f64, DVec3) {
        // `sdf` and `active` over the candidates, in the same order: the
        // largest value is the active piece's own SDF.
        let (mut best, mut active) = (f64::NEG_INFINITY, pieces[0] as usize);
        for &i in pieces {
            let s = self.pieces[i as usize].sdf(p);
            if s > best {
                (best, active) = (s, i as usize);
            }
        }
        (best.abs(), self.pieces[active].eval(p).1)
    }
}

mod primitive;
mod shapes;
#[cfg(test)]
mod tests;

pub use primitive::{Axis, ConvexPolygon, Piece, Primitive};
use shapes::build;
