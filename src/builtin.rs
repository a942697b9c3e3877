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
#[derive(Clone, Copy, Debug, PartialEq)]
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
    BuiltinInfo {
        name: "lblock",
        description: "L-shaped block: box 2 × 2 × 1 minus the 1 × 1 corner quarter x > 0, y > 0",
        betti: [1, 0, 0],
    },
    BuiltinInfo { name: "cylinder", description: "cylinder radius 0.5, height 2 along z", betti: [1, 0, 0] },
    BuiltinInfo { name: "torus", description: "torus R = 1, r = 0.35, axis z", betti: [1, 1, 0] },
    BuiltinInfo {
        name: "hollow-sphere",
        description: "ball radius 1 with a concentric spherical cavity radius 0.5",
        betti: [1, 0, 1],
    },
    BuiltinInfo {
        name: "gear",
        description: "spur gear, 16 teeth, tip radius 1, root radius 0.82, thickness 0.4, bore radius 0.25",
        betti: [1, 1, 0],
    },
    BuiltinInfo {
        name: "gasket",
        description: "plate 3 × 2 × 0.2 with a central hole (radius 0.45) and four bolt holes (radius 0.2)",
        betti: [1, 5, 0],
    },
    BuiltinInfo {
        name: "soccer-ball",
        description: "truncated icosahedron (12 pentagons, 20 hexagons, equal edges), circumradius 1",
        betti: [1, 0, 0],
    },
    BuiltinInfo {
        name: "genus3",
        description: "plate 3 × 1.2 × 0.4 with three through holes radius 0.3",
        betti: [1, 3, 0],
    },
    BuiltinInfo {
        name: "fin",
        description: "block 2 × 1.2 × 0.6 carrying a plate 0.6 high, fin_thickness thick, full length in y",
        betti: [1, 0, 0],
    },
    BuiltinInfo {
        name: "capsule",
        description: "capsule: segment (0, 0, ±0.7) along z swept by a ball radius 0.3",
        betti: [1, 0, 0],
    },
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

/// Coordinate axis of a [`Primitive::Cylinder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// The x axis.
    X,
    /// The y axis.
    Y,
    /// The z axis.
    Z,
}

impl Axis {
    fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

fn unit(i: usize) -> DVec3 {
    let mut e = DVec3::ZERO;
    e[i] = 1.0;
    e
}

/// Sign with `sign(0) = +1`.
fn sgn(x: f64) -> f64 {
    if x < 0.0 {
        -1.0
    } else {
        1.0
    }
}

/// A convex polygon in the xy plane, counter-clockwise.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvexPolygon {
    vertices: Vec<DVec2>,
    normals: Vec<DVec2>,
}

impl ConvexPolygon {
    /// A polygon from counter-clockwise vertices.
    ///
    /// # Panics
    /// If there are fewer than 3 vertices or the polygon is not strictly
    /// convex and counter-clockwise.
    pub fn new(vertices: Vec<DVec2>) -> Self {
        let n = vertices.len();
        assert!(n >= 3, "a polygon needs 3 vertices");
        let mut normals = Vec::with_capacity(n);
        for i in 0..n {
            let a = vertices[i];
            let b = vertices[(i + 1) % n];
            let c = vertices[(i + 2) % n];
            let e = b - a;
            assert!(e.perp_dot(c - b) > 0.0, "polygon is not strictly convex and counter-clockwise");
            normals.push(DVec2::new(e.y, -e.x).normalize());
        }
        ConvexPolygon { vertices, normals }
    }

    /// The vertices, counter-clockwise.
    pub fn vertices(&self) -> &[DVec2] {
        &self.vertices
    }

    /// Exact 2-D signed distance, closest boundary point and gradient.
    /// Inside: `max_i n_i·(q − v_i)` (exact for a convex polygon); outside:
    /// the distance to the nearest edge segment.
    fn eval(&self, q: DVec2) -> (f64, DVec2, DVec2) {
        let n = self.vertices.len();
        let mut best_line = f64::NEG_INFINITY;
        let mut best_i = 0;
        for i in 0..n {
            let l = self.normals[i].dot(q - self.vertices[i]);
            if l > best_line {
                best_line = l;
                best_i = i;
            }
        }
        if best_line <= 0.0 {
            let nrm = self.normals[best_i];
            return (best_line, q - nrm * best_line, nrm);
        }
        let mut best_d2 = f64::INFINITY;
        let mut best_c = q;
        for i in 0..n {
            let a = self.vertices[i];
            let e = self.vertices[(i + 1) % n] - a;
            let t = ((q - a).dot(e) / e.length_squared()).clamp(0.0, 1.0);
            let c = a + e * t;
            let d2 = (q - c).length_squared();
            if d2 < best_d2 {
                best_d2 = d2;
                best_c = c;
            }
        }
        let d = best_d2.sqrt();
        (d, best_c, (q - best_c) / d)
    }
}

/// A primitive with an exact SDF, exact closest point and analytic gradient.
#[derive(Clone, Debug, PartialEq)]
pub enum Primitive {
    /// Half-space `n·p ≤ d` (`n` unit): `sdf = n·p − d`.
    HalfSpace {
        /// Outward unit normal `n`.
        normal: DVec3,
        /// Offset `d`.
        offset: f64,
    },
    /// Axis-aligned box: `q = |p − c| − h`,
    /// `sdf = |max(q, 0)| + min(max(qx, qy, qz), 0)`.
    Box {
        /// Centre `c`.
        center: DVec3,
        /// Half extents `h`.
        half: DVec3,
    },
    /// Ball: `sdf = |p − c| − r`.
    Ball {
        /// Centre `c`.
        center: DVec3,
        /// Radius `r`.
        radius: f64,
    },
    /// Spherical shell `inner ≤ |p − c| ≤ outer`:
    /// `sdf = ||p − c| − m| − t`, `m = (outer + inner)/2`, `t = (outer − inner)/2`.
    Shell {
        /// Centre `c`.
        center: DVec3,
        /// Outer radius.
        outer: f64,
        /// Inner (cavity) radius.
        inner: f64,
    },
    /// Capped cylinder: with `ρ` the distance to the axis and `a` the axial
    /// offset, `d = (ρ − r, |a| − h)`, `sdf = min(max(dx, dy), 0) + |max(d, 0)|`.
    Cylinder {
        /// Centre `c`.
        center: DVec3,
        /// Axis direction.
        axis: Axis,
        /// Radius `r`.
        radius: f64,
        /// Half height `h`.
        half_height: f64,
    },
    /// Torus around the z axis: `sdf = |(sqrt(x² + y²) − R, z)| − r` (local).
    Torus {
        /// Centre `c`.
        center: DVec3,
        /// Major radius `R`.
        major: f64,
        /// Minor (tube) radius `r`.
        minor: f64,
    },
    /// Capsule: the points within `r` of the segment `ab`. With `s` the
    /// closest point of the segment, `s = a + clamp((p − a)·(b − a)/|b − a|², 0, 1)·(b − a)`,
    /// `sdf = |p − s| − r`; the closest boundary point is `s + r·(p − s)/|p − s|`.
    Capsule {
        /// Segment start `a`.
        a: DVec3,
        /// Segment end `b` (≠ `a`).
        b: DVec3,
        /// Radius `r`.
        radius: f64,
    },
    /// Convex polygon extruded along z over `|z − zc| ≤ h`: with `d2` the
    /// exact 2-D polygon SDF, `w = (d2(x, y), |z − zc| − h)`,
    /// `sdf = min(max(wx, wy), 0) + |max(w, 0)|`.
    Prism {
        /// Cross-section.
        polygon: ConvexPolygon,
        /// Centre height `zc`.
        z_center: f64,
        /// Half height `h`.
        half_height: f64,
    },
}

/// Exact extrusion: combine a cross-section distance `a` (closest point
/// `ca`, unit gradient `ga`) with a slab distance `b` (`cb`, `gb`), whose
/// displacements are orthogonal.
#[inline]
fn extrude(p: DVec3, a: f64, ca: DVec3, ga: DVec3, b: f64, cb: DVec3, gb: DVec3) -> (f64, DVec3, DVec3) {
    let s = a.max(b).min(0.0) + DVec2::new(a.max(0.0), b.max(0.0)).length();
    if a > 0.0 && b > 0.0 {
        (s, ca + (cb - p), (ga * a + gb * b) / s)
    } else if a >= b {
        (s, ca, ga)
    } else {
        (s, cb, gb)
    }
}

/// Closest point of the segment `ab` to `p` (exact; `a` when `a = b`).
#[inline]
fn segment_closest(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let e = b - a;
    let l2 = e.length_squared();
    if l2 > 0.0 {
        a + e * ((p - a).dot(e) / l2).clamp(0.0, 1.0)
    } else {
        a
    }
}

/// Unit radial direction of `v` (a vector orthogonal to axis `k`), with a
/// fixed perpendicular fallback on the axis.
#[inline]
fn radial(v: DVec3, k: usize) -> (f64, DVec3) {
    let rho = v.length();
    if rho > 0.0 {
        (rho, v / rho)
    } else {
        (0.0, unit((k + 1) % 3))
    }
}

impl Primitive {
    /// Exact signed distance (formula in the variant's docs).
    pub fn sdf(&self, p: DVec3) -> f64 {
        match self {
            Primitive::HalfSpace { normal, offset } => normal.dot(p) - offset,
            Primitive::Box { center, half } => {
                let q = (p - *center).abs() - *half;
                q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
            }
            Primitive::Ball { center, radius } => (p - *center).length() - radius,
            Primitive::Shell { center, outer, inner } => {
                let m = 0.5 * (outer + inner);
                let t = 0.5 * (outer - inner);
                ((p - *center).length() - m).abs() - t
            }
            Primitive::Cylinder { center, axis, radius, half_height } => {
                let l = p - *center;
                let k = axis.index();
                let mut r = l;
                r[k] = 0.0;
                let d = DVec2::new(r.length() - radius, l[k].abs() - half_height);
                d.max_element().min(0.0) + d.max(DVec2::ZERO).length()
            }
            Primitive::Torus { center, major, minor } => {
                let l = p - *center;
                DVec2::new(l.truncate().length() - major, l.z).length() - minor
            }
            Primitive::Capsule { a, b, radius } => (p - segment_closest(p, *a, *b)).length() - radius,
            Primitive::Prism { polygon, z_center, half_height } => {
                let (d2, _, _) = polygon.eval(p.truncate());
                let w = DVec2::new(d2, (p.z - z_center).abs() - half_height);
                w.max_element().min(0.0) + w.max(DVec2::ZERO).length()
            }
        }
    }

    /// Exact closest point on the primitive's boundary.
    pub fn closest(&self, p: DVec3) -> DVec3 {
        self.eval(p).1
    }

    /// Gradient of the SDF (unit length; a one-sided choice on creases).
    pub fn gradient(&self, p: DVec3) -> DVec3 {
        self.eval(p).2
    }

    /// `(sdf, closest boundary point, gradient)` together.
    pub fn eval(&self, p: DVec3) -> (f64, DVec3, DVec3) {
        match self {
            Primitive::HalfSpace { normal, offset } => {
                let s = normal.dot(p) - offset;
                (s, p - *normal * s, *normal)
            }
            Primitive::Box { center, half } => {
                let l = p - *center;
                let q = l.abs() - *half;
                let sg = DVec3::new(sgn(l.x), sgn(l.y), sgn(l.z));
                let out = q.max(DVec3::ZERO);
                let s = out.length() + q.max_element().min(0.0);
                if out.length_squared() > 0.0 {
                    (s, *center + l.clamp(-*half, *half), out * sg / out.length())
                } else {
                    let mut i = 0;
                    for j in 1..3 {
                        if q[j] > q[i] {
                            i = j;
                        }
                    }
                    let mut c = l;
                    c[i] = sg[i] * half[i];
                    (s, *center + c, unit(i) * sg[i])
                }
            }
            Primitive::Ball { center, radius } => {
                let (rho, u) = radial(p - *center, 2);
                (rho - radius, *center + u * *radius, u)
            }
            Primitive::Shell { center, outer, inner } => {
                let (rho, u) = radial(p - *center, 2);
                let s = self.sdf(p);
                if rho >= 0.5 * (outer + inner) {
                    (s, *center + u * *outer, u)
                } else {
                    (s, *center + u * *inner, -u)
                }
            }
            Primitive::Cylinder { center, axis, radius, half_height } => {
                let l = p - *center;
                let k = axis.index();
                let z = l[k];
                let mut rv = l;
                rv[k] = 0.0;
                let (rho, u) = radial(rv, k);
                let ek = unit(k);
                let sz = sgn(z);
                let ca = *center + u * *radius + ek * z;
                let cb = *center + rv + ek * (sz * half_height);
                extrude(p, rho - radius, ca, u, z.abs() - half_height, cb, ek * sz)
            }
            Primitive::Torus { center, major, minor } => {
                let l = p - *center;
                let (_, u) = radial(DVec3::new(l.x, l.y, 0.0), 2);
                let ring = u * *major;
                let d = l - ring;
                let dl = d.length();
                let n = if dl > 0.0 { d / dl } else { u };
                (self.sdf(p), *center + ring + n * *minor, n)
            }
            Primitive::Capsule { a, b, radius } => {
                let s = segment_closest(p, *a, *b);
                let d = p - s;
                let rho = d.length();
                // On the segment every direction orthogonal to it is a
                // nearest one: a fixed perpendicular.
                let u = if rho > 0.0 { d / rho } else { (*b - *a).normalize_or(DVec3::Z).any_orthonormal_vector() };
                (rho - radius, s + u * *radius, u)
            }
            Primitive::Prism { polygon, z_center, half_height } => {
                let (d2, c2, g2) = polygon.eval(p.truncate());
                let z = p.z - z_center;
                let sz = sgn(z);
                let ca = DVec3::new(c2.x, c2.y, p.z);
                let cb = DVec3::new(p.x, p.y, z_center + sz * half_height);
                extrude(p, d2, ca, g2.extend(0.0), z.abs() - half_height, cb, DVec3::Z * sz)
            }
        }
    }
}

/// One piece of an [`Intersection`]: a primitive or its complement.
#[derive(Clone, Debug, PartialEq)]
pub struct Piece {
    /// The primitive.
    pub prim: Primitive,
    /// True for the complement (a hole, notch, gap, bore or cavity):
    /// `sdf = −prim.sdf`.
    pub complement: bool,
}

impl Piece {
    /// The primitive itself.
    pub fn solid(prim: Primitive) -> Self {
        Piece { prim, complement: false }
    }

    /// The complement of the primitive.
    pub fn hole(prim: Primitive) -> Self {
        Piece { prim, complement: true }
    }

    /// The piece's exact signed distance.
    #[inline]
    pub fn sdf(&self, p: DVec3) -> f64 {
        let s = self.prim.sdf(p);
        if self.complement {
            -s
        } else {
            s
        }
    }

    /// `(sdf, closest boundary point, gradient)` of the piece.
    #[inline]
    pub fn eval(&self, p: DVec3) -> (f64, DVec3, DVec3) {
        let (s, c, g) = self.prim.eval(p);
        if self.complement {
            (-s, c, -g)
        } else {
            (s, c, g)
        }
    }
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

// ---------------------------------------------------------------------------
// The shapes.

/// Half length of the cutters (holes, notches, gaps, bores) along z: well
/// beyond every plate, so holes go through, and long enough that outside
/// the solid but inside a hole, near the plate, the (lower-bound) distance
/// is the exact distance to the hole's wall.
const CUT: f64 = 2.0;

fn centered(half: DVec3) -> Aabb {
    Aabb::new(-half, half)
}

fn zbox(center: DVec3, half: DVec3) -> Primitive {
    Primitive::Box { center, half }
}

fn zcyl(x: f64, y: f64, radius: f64, half_height: f64) -> Primitive {
    Primitive::Cylinder { center: DVec3::new(x, y, 0.0), axis: Axis::Z, radius, half_height }
}

/// Builds the named solid as an [`Intersection`].
fn build(name: &str, params: &BuiltinParams) -> Result<Intersection, BuiltinError> {
    let name = name.strip_prefix("builtin:").unwrap_or(name);
    let Some(info) = CATALOG.iter().find(|i| i.name == name) else {
        let known = CATALOG.iter().map(|i| i.name).collect::<Vec<_>>().join(", ");
        return Err(BuiltinError::Unknown { name: name.to_string(), known });
    };
    let alpha = params.alpha;
    if !(alpha > 0.0 && alpha <= 1.0) {
        return Err(BuiltinError::BadParameter(format!("alpha must be in (0, 1], got {alpha}")));
    }
    let t = params.fin_thickness;
    if !(t.is_finite() && t > 0.0) {
        return Err(BuiltinError::BadParameter(format!("fin_thickness must be finite and > 0, got {t}")));
    }
    let (pieces, bounds) = match info.name {
        "box" => {
            let half = DVec3::new(1.5, 1.0, 0.5);
            (vec![Piece::solid(zbox(DVec3::ZERO, half))], centered(half))
        }
        "lblock" => {
            let half = DVec3::new(1.0, 1.0, 0.5);
            // The notch covers x ≥ 0, y ≥ 0 and overshoots the block.
            let notch = zbox(DVec3::new(0.75, 0.75, 0.0), DVec3::new(0.75, 0.75, CUT));
            (vec![Piece::solid(zbox(DVec3::ZERO, half)), Piece::hole(notch)], centered(half))
        }
        "cylinder" => (vec![Piece::solid(zcyl(0.0, 0.0, 0.5, 1.0))], centered(DVec3::new(0.5, 0.5, 1.0))),
        "torus" => {
            let prim = Primitive::Torus { center: DVec3::ZERO, major: 1.0, minor: 0.35 };
            (vec![Piece::solid(prim)], centered(DVec3::new(1.35, 1.35, 0.35)))
        }
        "hollow-sphere" => {
            let prim = Primitive::Shell { center: DVec3::ZERO, outer: 1.0, inner: 0.5 };
            (vec![Piece::solid(prim)], centered(DVec3::ONE))
        }
        "capsule" => {
            let prim = Primitive::Capsule { a: DVec3::new(0.0, 0.0, -0.7), b: DVec3::new(0.0, 0.0, 0.7), radius: 0.3 };
            (vec![Piece::solid(prim)], centered(DVec3::new(0.3, 0.3, 1.0)))
        }
        "gear" => gear(),
        "gasket" => {
            let mut pieces = vec![Piece::solid(zbox(DVec3::ZERO, DVec3::new(1.5, 1.0, 0.1)))];
            pieces.push(Piece::hole(zcyl(0.0, 0.0, 0.45, CUT)));
            for (x, y) in [(-1.1, -0.6), (1.1, -0.6), (-1.1, 0.6), (1.1, 0.6)] {
                pieces.push(Piece::hole(zcyl(x, y, 0.2, CUT)));
            }
            (pieces, centered(DVec3::new(1.5, 1.0, 0.1)))
        }
        "soccer-ball" => {
            let (planes, vertices) = truncated_icosahedron();
            (planes.into_iter().map(Piece::solid).collect(), Aabb::from_points(vertices))
        }
        "genus3" => {
            let half = DVec3::new(1.5, 0.6, 0.2);
            let mut pieces = vec![Piece::solid(zbox(DVec3::ZERO, half))];
            for x in [-1.0, 0.0, 1.0] {
                pieces.push(Piece::hole(zcyl(x, 0.0, 0.3, CUT)));
            }
            (pieces, centered(half))
        }
        "fin" => {
            if t >= 2.0 {
                return Err(BuiltinError::BadParameter(format!(
                    "fin_thickness must be < 2 (the block width), got {t}"
                )));
            }
            // Block z ∈ [−0.6, 0], plate |x| ≤ t/2, z ∈ [0, 0.6]; the notches
            // x ∈ [−1.5, −t/2] and [t/2, 1.5], |y| ≤ 1, z ∈ [0, CUT] overshoot
            // the block in x, y and above.
            let half = DVec3::new(1.0, 0.6, 0.6);
            let h = 0.5 * t;
            let nx = 0.5 * (1.5 + h);
            let nhalf = DVec3::new(0.5 * (1.5 - h), 1.0, 0.5 * CUT);
            (
                vec![
                    Piece::solid(zbox(DVec3::ZERO, half)),
                    Piece::hole(zbox(DVec3::new(-nx, 0.0, 0.5 * CUT), nhalf)),
                    Piece::hole(zbox(DVec3::new(nx, 0.0, 0.5 * CUT), nhalf)),
                ],
                centered(half),
            )
        }
        _ => unreachable!("every catalog name is built"),
    };
    Ok(Intersection::new(info.name, pieces, bounds, alpha))
}

/// Spur gear: tip cylinder (radius 1, |z| ≤ 0.2, slab and tip in one exact
/// primitive) ∩ ¬bore (radius 0.25) ∩ ¬16 trapezoidal tooth gaps. Teeth are
/// centred at angles k·22.5° (so the tips reach x = ±1 and y = ±1); a gap's
/// flat bottom is at distance 0.82 from the axis (the root), half-width 0.07
/// there, widening to 0.167 at distance 1.15, beyond the tip.
fn gear() -> (Vec<Piece>, Aabb) {
    const TEETH: usize = 16;
    let mut pieces = vec![Piece::solid(zcyl(0.0, 0.0, 1.0, 0.2)), Piece::hole(zcyl(0.0, 0.0, 0.25, CUT))];
    let local = [
        DVec2::new(0.82, -0.07),
        DVec2::new(1.15, -0.167),
        DVec2::new(1.15, 0.167),
        DVec2::new(0.82, 0.07),
    ];
    for k in 0..TEETH {
        let theta = (k as f64 + 0.5) * std::f64::consts::TAU / TEETH as f64;
        let rot = DVec2::from_angle(theta);
        let polygon = ConvexPolygon::new(local.iter().map(|v| rot.rotate(*v)).collect());
        pieces.push(Piece::hole(Primitive::Prism { polygon, z_center: 0.0, half_height: CUT }));
    }
    (pieces, centered(DVec3::new(1.0, 1.0, 0.2)))
}

/// The 32 face half-spaces of the Archimedean truncated icosahedron with
/// circumradius 1, and its 60 vertices.
///
/// From the icosahedron with vertices the cyclic permutations of
/// `(0, ±1, ±φ)` (edge 2): the truncated vertices are `(2vᵢ + vⱼ)/3` for each
/// edge `(i, j)` (cutting every edge at its thirds makes all edges 2/3 long).
/// Pentagon planes have normals `vᵢ/|vᵢ|` through the cut points around `vᵢ`;
/// hexagon planes are the icosahedron's own face planes. Everything is
/// scaled by the circumradius `|(2vᵢ + vⱼ)/3|`.
fn truncated_icosahedron() -> (Vec<Primitive>, Vec<DVec3>) {
    let phi = 0.5 * (1.0 + 5f64.sqrt());
    let mut ico = Vec::with_capacity(12);
    for s1 in [-1.0, 1.0] {
        for s2 in [-1.0, 1.0] {
            ico.push(DVec3::new(0.0, s1, s2 * phi));
            ico.push(DVec3::new(s1, s2 * phi, 0.0));
            ico.push(DVec3::new(s2 * phi, 0.0, s1));
        }
    }
    let adjacent = |i: usize, j: usize| i != j && ((ico[i] - ico[j]).length() - 2.0).abs() < 1e-9;
    let cut = |i: usize, j: usize| (ico[i] * 2.0 + ico[j]) / 3.0;
    let rc = cut(0, (1..12).find(|&j| adjacent(0, j)).unwrap_or(1)).length();
    let mut planes = Vec::with_capacity(32);
    let mut vertices = Vec::with_capacity(60);
    for (i, v) in ico.iter().enumerate() {
        let n = v.normalize();
        let mut offset = 0.0;
        for j in (0..12).filter(|&j| adjacent(i, j)) {
            vertices.push(cut(i, j) / rc);
            offset = n.dot(cut(i, j)) / rc;
        }
        planes.push(Primitive::HalfSpace { normal: n, offset });
    }
    for i in 0..12 {
        for j in (i + 1)..12 {
            for k in (j + 1)..12 {
                if adjacent(i, j) && adjacent(j, k) && adjacent(i, k) {
                    let n = (ico[i] + ico[j] + ico[k]).normalize();
                    planes.push(Primitive::HalfSpace { normal: n, offset: n.dot(ico[i]) / rc });
                }
            }
        }
    }
    (planes, vertices)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Rng;

    /// Test helpers on the shared generator.
    trait Draw {
        fn in_box(&mut self, b: Aabb) -> DVec3;
        fn dir(&mut self) -> DVec3;
    }

    impl Draw for Rng {
        fn in_box(&mut self, b: Aabb) -> DVec3 {
            DVec3::new(self.range(b.min.x, b.max.x), self.range(b.min.y, b.max.y), self.range(b.min.z, b.max.z))
        }
        fn dir(&mut self) -> DVec3 {
            loop {
                let v = DVec3::new(self.range(-1.0, 1.0), self.range(-1.0, 1.0), self.range(-1.0, 1.0));
                let l = v.length();
                if l > 1e-3 && l <= 1.0 {
                    return v / l;
                }
            }
        }
    }

    fn shape(name: &str, alpha: f64) -> Intersection {
        build(name, &BuiltinParams { alpha, ..Default::default() }).unwrap()
    }

    fn names() -> Vec<&'static str> {
        catalog().iter().map(|i| i.name).collect()
    }

    /// Random points inside the solid (plus extra ones in the fin's plate).
    fn interior_points(s: &Intersection, n: usize, rng: &mut Rng) -> Vec<DVec3> {
        let b = s.bounds();
        let mut pts = Vec::new();
        while pts.len() < n {
            let p = rng.in_box(b);
            if s.sdf(p) < 0.0 {
                pts.push(p);
            }
        }
        if s.name() == "fin" {
            let t = BuiltinParams::default().fin_thickness;
            let plate = Aabb::new(DVec3::new(-t / 2.0, -0.6, 0.0), DVec3::new(t / 2.0, 0.6, 0.6));
            let mut extra = 0;
            while extra < n / 4 {
                let p = rng.in_box(plate);
                if s.sdf(p) < 0.0 {
                    pts.push(p);
                    extra += 1;
                }
            }
        }
        pts
    }

    #[test]
    fn single_primitives_match_independent_closed_forms() {
        let mut rng = Rng::new(1);
        type F = fn(DVec3) -> f64;
        let cases: [(&str, F); 5] = [
            ("box", |p| {
                let h = DVec3::new(1.5, 1.0, 0.5);
                if p.x.abs() <= h.x && p.y.abs() <= h.y && p.z.abs() <= h.z {
                    -(h.x - p.x.abs()).min(h.y - p.y.abs()).min(h.z - p.z.abs())
                } else {
                    (p - p.clamp(-h, h)).length()
                }
            }),
            ("cylinder", |p| {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                if rho <= 0.5 && p.z.abs() <= 1.0 {
                    -(0.5 - rho).min(1.0 - p.z.abs())
                } else {
                    let dr = rho - rho.min(0.5);
                    let dz = p.z.abs() - p.z.abs().min(1.0);
                    (dr * dr + dz * dz).sqrt()
                }
            }),
            ("torus", |p| {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                ((rho - 1.0).powi(2) + p.z * p.z).sqrt() - 0.35
            }),
            ("hollow-sphere", |p| {
                let n = p.length();
                if n >= 1.0 {
                    n - 1.0
                } else if n <= 0.5 {
                    0.5 - n
                } else {
                    -(1.0 - n).min(n - 0.5)
                }
            }),
            ("capsule", |p| {
                let z = p.z.clamp(-0.7, 0.7);
                (p - DVec3::new(0.0, 0.0, z)).length() - 0.3
            }),
        ];
        for (name, f) in cases {
            for alpha in [1.0, 0.5] {
                let s = shape(name, alpha);
                let b = s.bounds().expand(1.0);
                for _ in 0..20_000 {
                    let p = rng.in_box(b);
                    let (a, e) = (s.sdf(p), f(p));
                    assert!((a - e).abs() <= 1e-12, "{name} at {p}: {a} vs {e}");
                    // Exact everywhere: the closest point is at distance |sdf| and on the surface.
                    let c = s.closest(p);
                    assert!(((p - c).length() - a.abs()).abs() <= 1e-12, "{name} closest at {p}");
                    assert!(f(c).abs() <= 1e-12, "{name} closest off the surface at {p}");
                }
            }
        }
    }

    #[test]
    fn every_primitive_is_consistent() {
        let mut rng = Rng::new(7);
        let c = DVec3::new(0.1, -0.2, 0.3);
        let square = ConvexPolygon::new(vec![
            DVec2::new(-0.4, -0.3),
            DVec2::new(0.5, -0.2),
            DVec2::new(0.3, 0.6),
            DVec2::new(-0.5, 0.4),
        ]);
        let prims = [
            Primitive::HalfSpace { normal: DVec3::new(1.0, 2.0, -2.0) / 3.0, offset: 0.2 },
            Primitive::Box { center: c, half: DVec3::new(0.3, 0.5, 0.7) },
            Primitive::Ball { center: c, radius: 0.6 },
            Primitive::Shell { center: c, outer: 0.8, inner: 0.3 },
            Primitive::Cylinder { center: c, axis: Axis::X, radius: 0.4, half_height: 0.9 },
            Primitive::Cylinder { center: c, axis: Axis::Y, radius: 0.7, half_height: 0.2 },
            Primitive::Cylinder { center: c, axis: Axis::Z, radius: 0.3, half_height: 0.5 },
            Primitive::Torus { center: c, major: 0.7, minor: 0.2 },
            Primitive::Capsule { a: c, b: DVec3::new(-0.4, 0.5, 0.2), radius: 0.35 },
            Primitive::Prism { polygon: square, z_center: 0.1, half_height: 0.4 },
        ];
        let b = Aabb::new(DVec3::splat(-1.5), DVec3::splat(1.5));
        for prim in &prims {
            for _ in 0..20_000 {
                let p = rng.in_box(b);
                let (v, q, g) = prim.eval(p);
                assert_eq!(v, prim.sdf(p), "{prim:?}");
                assert!(((p - q).length() - v.abs()).abs() < 1e-12, "{prim:?} at {p}");
                assert!(prim.sdf(q).abs() < 1e-12, "{prim:?}: closest of {p} off the surface");
                assert!((g.length() - 1.0).abs() < 1e-12);
                if v.abs() > 1e-9 {
                    let want = (p - q) / v;
                    assert!((g - want).length() < 1e-9, "{prim:?} at {p}: gradient {g} vs {want}");
                }
                // 1-Lipschitz.
                let p2 = rng.in_box(b);
                assert!((prim.sdf(p2) - v).abs() <= (p2 - p).length() * (1.0 + 1e-12) + 1e-15);
            }
        }
    }

    /// Boundary samples from projecting interior points with `closest` and
    /// from marching rays from inside to the first sign change (bisection).
    fn boundary_samples(s: &Intersection, n: usize, rng: &mut Rng) -> Vec<DVec3> {
        let b = s.bounds();
        let diag = b.size().length();
        let mut out = Vec::with_capacity(n);
        for p in interior_points(s, n / 2, rng) {
            out.push(s.closest(p));
        }
        let starts = interior_points(s, n / 2, rng);
        let step = 0.004;
        for p0 in starts {
            let d = rng.dir();
            let mut t = 0.0;
            while t < diag {
                let t1 = t + step;
                if s.sdf(p0 + d * t1) >= 0.0 {
                    let (mut lo, mut hi) = (t, t1);
                    for _ in 0..60 {
                        let mid = 0.5 * (lo + hi);
                        if s.sdf(p0 + d * mid) >= 0.0 {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    out.push(p0 + d * hi);
                    break;
                }
                t = t1;
            }
        }
        out
    }

    /// Every piece is 1-Lipschitz (what `pieces_within` relies on), and a
    /// ball's candidate pieces give `sdf` and `closest` bit for bit at
    /// points throughout it, at α = 1; at α < 1 there are none.
    #[test]
    fn candidate_pieces_give_the_same_bits() {
        let mut rng = Rng::new(11);
        for name in names() {
            let s = shape(name, 1.0);
            for _ in 0..2000 {
                let (p, q) = (rng.in_box(s.bounds()), rng.in_box(s.bounds()));
                for piece in s.pieces() {
                    assert!((piece.sdf(p) - piece.sdf(q)).abs() <= (p - q).length() * (1.0 + 1e-12) + 1e-12, "{name}: a piece is not 1-Lipschitz");
                }
            }
            let (mut out, mut tested, mut several) = (Vec::new(), 0, 0);
            for _ in 0..3000 {
                let centre = rng.in_box(s.bounds());
                let radius = rng.range(0.0, 0.15);
                if !s.pieces_within(centre, radius, 8, &mut out) {
                    continue;
                }
                tested += 1;
                several += (out.len() > 1) as usize;
                for _ in 0..20 {
                    // Points on and within the ball's surface.
                    let p = centre + rng.dir() * radius * rng.range(0.0, 1.0).sqrt().max(0.999 * (rng.next() % 2) as f64);
                    let (d, c) = s.closest_among(&out, p);
                    assert_eq!(d.to_bits(), s.sdf(p).abs().to_bits(), "{name}: DF at {p} from {out:?}");
                    assert_eq!(c.to_array().map(f64::to_bits), s.closest(p).to_array().map(f64::to_bits), "{name}: closest point at {p}");
                }
            }
            assert!(tested > 1000, "{name}: {tested} balls had few pieces");
            if s.pieces().len() > 1 {
                assert!(several > 10, "{name}: {several} balls had several pieces");
            }
        }
        let mut out = Vec::new();
        assert!(!shape("gear", 0.5).pieces_within(DVec3::ZERO, 0.01, 8, &mut out), "α < 1 blends every piece");
    }

    #[test]
    fn interior_distance_is_exact() {
        let mut rng = Rng::new(2);
        for name in names() {
            let s = shape(name, 1.0);
            let samples = boundary_samples(&s, 200_000, &mut rng);
            for q in &samples {
                assert!(s.sdf(*q).abs() <= 1e-9, "{name}: sample {q} off the boundary");
            }
            let mut worst_gap: f64 = 0.0;
            for p in interior_points(&s, 300, &mut rng) {
                let d = -s.sdf(p);
                let c = s.closest(p);
                assert!(((p - c).length() - d).abs() <= 1e-9, "{name}: |p − closest| ≠ |sdf| at {p}");
                assert!(s.sdf(c).abs() <= 1e-9, "{name}: closest({p}) = {c} is off the boundary");
                let brute = samples.iter().map(|q| (p - *q).length_squared()).fold(f64::INFINITY, f64::min).sqrt();
                assert!(brute >= d - 1e-9, "{name}: a boundary point at {brute} is nearer than |sdf| = {d} at {p}");
                worst_gap = worst_gap.max(brute - d);
            }
            // The samples are dense enough for the check above to mean something.
            assert!(worst_gap < 0.05, "{name}: samples too sparse ({worst_gap})");
            eprintln!("{name}: {} boundary samples, worst brute − exact = {worst_gap:.4}", samples.len());
        }
    }

    #[test]
    fn lipschitz_bound_holds() {
        let mut rng = Rng::new(3);
        for alpha in [1.0, 0.5] {
            for name in names() {
                let s = shape(name, alpha);
                let l = s.lipschitz();
                if alpha == 1.0 {
                    assert_eq!(l, 1.0);
                }
                let b = s.bounds().expand(0.5);
                let mut worst: f64 = 0.0;
                for i in 0..40_000 {
                    let p = rng.in_box(b);
                    let q = if i % 2 == 0 { rng.in_box(b) } else { p + rng.dir() * rng.range(1e-6, 1e-2) };
                    let ratio = (s.sdf(p) - s.sdf(q)).abs() / (p - q).length();
                    worst = worst.max(ratio);
                }
                assert!(worst <= l * (1.0 + 1e-9), "{name} α = {alpha}: ratio {worst} > bound {l}");
                eprintln!("{name} α = {alpha}: max |Δsdf|/|Δp| = {worst:.4}, bound {l:.4}");
            }
        }
    }

    #[test]
    fn alpha_one_is_exact_max_and_alpha_below_one_is_the_r_function() {
        let mut rng = Rng::new(4);
        let r = |x1: f64, x2: f64, a: f64| (x1 + x2 - (x1 * x1 + x2 * x2 - 2.0 * a * x1 * x2).sqrt()) / (1.0 + a);
        for name in names() {
            let s1 = shape(name, 1.0);
            let sa = shape(name, 0.5);
            let b = s1.bounds().expand(0.5);
            for _ in 0..5_000 {
                let p = rng.in_box(b);
                let max = s1.pieces().iter().map(|pc| pc.sdf(p)).fold(f64::NEG_INFINITY, f64::max);
                assert_eq!(s1.sdf(p), max, "{name}: α = 1 is not exactly max");
                let f = s1.pieces().iter().map(|pc| -pc.sdf(p)).reduce(|x1, x2| r(x1, x2, 0.5)).unwrap();
                let v = sa.sdf(p);
                assert!((v + f).abs() <= 1e-12 * (1.0 + f.abs()), "{name}: R-function {v} vs {}", -f);
                // The zero set (and so the solid) does not depend on α.
                if max.abs() > 1e-12 {
                    assert_eq!(v > 0.0, max > 0.0, "{name}: sign differs at {p}");
                }
                // Inside, |sdf_α| ≤ |sdf_1|.
                if max < 0.0 {
                    assert!(v >= max - 1e-12, "{name}: α sdf {v} deeper than exact {max}");
                }
            }
        }
    }

    fn fd_gradient(s: &Intersection, p: DVec3, h: f64) -> DVec3 {
        let g = |e: DVec3| (s.sdf(p + e * h) - s.sdf(p - e * h)) / (2.0 * h);
        DVec3::new(g(DVec3::X), g(DVec3::Y), g(DVec3::Z))
    }

    #[test]
    fn gradient_matches_finite_differences_for_alpha_below_one() {
        let mut rng = Rng::new(5);
        for name in names() {
            let s = shape(name, 0.5);
            let b = s.bounds().expand(0.3);
            let mut tested = 0;
            let n = 4_000;
            for _ in 0..n {
                let p = rng.in_box(b);
                let (_, g) = s.sdf_gradient(p);
                let f1 = fd_gradient(&s, p, 1e-5);
                let f2 = fd_gradient(&s, p, 5e-6);
                // Skip the few points within ~1e-5 of a primitive's own crease
                // (where the two step sizes disagree), then compare with the
                // Richardson extrapolation of the two.
                let scale = 1.0 + f1.length();
                if (f1 - f2).length() > 1e-6 * scale {
                    continue;
                }
                tested += 1;
                let fd = (f2 * 4.0 - f1) / 3.0;
                assert!((g - fd).length() <= 1e-6 * scale, "{name} at {p}: {g} vs {fd}");
            }
            assert!(tested > n * 9 / 10, "{name}: only {tested} smooth points");
            // Closest for α < 1 is the gradient step p − sdf·∇/|∇|.
            for _ in 0..200 {
                let p = rng.in_box(b);
                let (v, g) = s.sdf_gradient(p);
                if g.length() > 1e-9 {
                    let c = s.closest(p);
                    assert!((c - (p - g * (v / g.length()))).length() <= 1e-12);
                }
            }
        }
    }

    #[test]
    fn crease_is_smoothed_for_alpha_below_one() {
        // Inside the L-block, at y = 0.4, z = 0.3, the active piece switches at
        // x = −0.2 from the block's top face to the notch's wall x = 0.
        let jump = |alpha: f64| {
            let s = shape("lblock", alpha);
            let n = 2_000;
            let mut worst: f64 = 0.0;
            let mut prev = s.sdf_gradient(DVec3::new(-0.4, 0.4, 0.3)).1;
            for i in 1..=n {
                let x = -0.4 + 0.35 * i as f64 / n as f64;
                let g = s.sdf_gradient(DVec3::new(x, 0.4, 0.3)).1;
                worst = worst.max((g - prev).length());
                prev = g;
            }
            worst
        };
        assert!((jump(1.0) - 2f64.sqrt()).abs() < 1e-12);
        assert!(jump(0.5) < 0.01, "α = 0.5 gradient jumps by {}", jump(0.5));
    }

    #[test]
    fn names_and_parameters_are_checked() {
        let p = BuiltinParams::default();
        match builtin("nope", &p) {
            Err(BuiltinError::Unknown { name, known }) => {
                assert_eq!(name, "nope");
                for n in names() {
                    assert!(known.contains(n), "{known} lacks {n}");
                }
            }
            _ => panic!("expected Unknown"),
        }
        for alpha in [0.0, -0.5, 1.5, f64::NAN] {
            assert!(matches!(builtin("box", &BuiltinParams { alpha, ..p }), Err(BuiltinError::BadParameter(_))));
        }
        for fin_thickness in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let q = BuiltinParams { fin_thickness, ..p };
            assert!(matches!(builtin("box", &q), Err(BuiltinError::BadParameter(_))));
        }
        let q = BuiltinParams { fin_thickness: 2.5, ..p };
        assert!(matches!(builtin("fin", &q), Err(BuiltinError::BadParameter(_))));
        assert_eq!(builtin("builtin:torus", &p).unwrap().name(), "torus");
        assert_eq!(p, BuiltinParams { alpha: 1.0, fin_thickness: 0.02 });
        for n in names() {
            assert_eq!(builtin(n, &p).unwrap().name(), n);
        }
        assert!(builtin("box", &BuiltinParams { alpha: 0.3, ..p }).is_ok());
    }

    /// Minimum of the SDF over the bounds face `axis`/`side`: a grid then a
    /// shrinking pattern search.
    fn face_min(s: &Intersection, axis: usize, side: f64) -> f64 {
        let b = s.bounds();
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let plane = if side > 0.0 { b.max[axis] } else { b.min[axis] };
        let at = |a: f64, c: f64| {
            let mut p = DVec3::ZERO;
            p[axis] = plane;
            p[u] = a.clamp(b.min[u], b.max[u]);
            p[v] = c.clamp(b.min[v], b.max[v]);
            s.sdf(p)
        };
        let n = 101;
        let (mut best, mut ba, mut bc) = (f64::INFINITY, 0.0, 0.0);
        for i in 0..n {
            for j in 0..n {
                let a = b.min[u] + (b.max[u] - b.min[u]) * i as f64 / (n - 1) as f64;
                let c = b.min[v] + (b.max[v] - b.min[v]) * j as f64 / (n - 1) as f64;
                let f = at(a, c);
                if f < best {
                    (best, ba, bc) = (f, a, c);
                }
            }
        }
        let mut step = b.size().max_element() / (n - 1) as f64;
        while step > 1e-14 {
            let mut moved = false;
            const MOVES: [(f64, f64); 8] =
                [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)];
            for (da, dc) in MOVES {
                let (a, c) = (ba + da * step, bc + dc * step);
                let f = at(a, c);
                if f < best {
                    (best, ba, bc, moved) = (f, a, c, true);
                }
            }
            if !moved {
                step *= 0.5;
            }
        }
        best
    }

    #[test]
    fn bounds_are_tight() {
        for alpha in [1.0, 0.5] {
            for name in names() {
                let s = shape(name, alpha);
                let b = s.bounds();
                let pb = b.expand(0.01);
                for i in 0..8 {
                    let c = DVec3::new(
                        if i & 1 == 0 { pb.min.x } else { pb.max.x },
                        if i & 2 == 0 { pb.min.y } else { pb.max.y },
                        if i & 4 == 0 { pb.min.z } else { pb.max.z },
                    );
                    assert!(s.sdf(c) > 0.0, "{name}: padded corner {c} inside");
                }
                let tb = b.expand(1e-9);
                let mut rng = Rng::new(6);
                for axis in 0..3 {
                    for side in [-1.0, 1.0] {
                        // Nothing beyond the face …
                        for _ in 0..2_000 {
                            let mut p = rng.in_box(tb);
                            p[axis] = if side > 0.0 { tb.max[axis] } else { tb.min[axis] };
                            assert!(s.sdf(p) > 0.0, "{name}: {p} beyond the bounds is inside");
                        }
                        // … and the solid touches it.
                        let m = face_min(&s, axis, side);
                        assert!(m <= 1e-9, "{name}: face {axis}/{side} is {m} away from the solid");
                    }
                }
            }
        }
    }

    #[test]
    fn landmarks_are_where_expected() {
        let t = BuiltinParams::default().fin_thickness;
        let checks: &[(&str, DVec3, f64)] = &[
            ("box", DVec3::ZERO, -0.5),
            ("lblock", DVec3::new(-0.5, -0.5, 0.0), -0.5),
            ("lblock", DVec3::new(0.5, 0.5, 0.0), 0.5),
            ("cylinder", DVec3::ZERO, -0.5),
            ("torus", DVec3::ZERO, 0.65),
            ("torus", DVec3::new(1.0, 0.0, 0.0), -0.35),
            ("hollow-sphere", DVec3::ZERO, 0.5),
            ("hollow-sphere", DVec3::new(0.0, 0.75, 0.0), -0.25),
            ("gear", DVec3::ZERO, 0.25),
            ("gear", DVec3::new(0.5, 0.0, 0.0), -0.2),
            ("gasket", DVec3::ZERO, 0.45),
            ("gasket", DVec3::new(1.1, 0.6, 0.0), 0.2),
            // Above the hole: the lower bound max(0.4, 0.45); the true distance is 0.602.
            ("gasket", DVec3::new(0.0, 0.0, 0.5), 0.45),
            ("genus3", DVec3::new(1.0, 0.0, 0.0), 0.3),
            ("genus3", DVec3::new(0.5, 0.0, 0.0), -0.2),
            ("fin", DVec3::new(0.0, 0.0, 0.3), -t / 2.0),
            ("fin", DVec3::new(0.5, 0.0, -0.3), -0.3),
            ("capsule", DVec3::ZERO, -0.3),
            ("capsule", DVec3::new(0.0, 0.0, 0.9), -0.1),
            ("capsule", DVec3::new(0.0, 0.4, 0.0), 0.1),
            ("capsule", DVec3::new(0.0, 0.0, 1.3), 0.3),
        ];
        for &(name, p, want) in checks {
            let got = shape(name, 1.0).sdf(p);
            assert!((got - want).abs() < 1e-12, "{name} at {p}: {got}, want {want}");
        }
        // Outside: the fin's notch, a tooth gap.
        assert!(shape("fin", 1.0).sdf(DVec3::new(0.5, 0.0, 0.3)) > 0.0);
        let gap = DVec2::from_angle(std::f64::consts::TAU / 32.0) * 0.95;
        assert!(shape("gear", 1.0).sdf(gap.extend(0.0)) > 0.0);
        let tooth = DVec2::from_angle(std::f64::consts::TAU / 16.0) * 0.95;
        assert!(shape("gear", 1.0).sdf(tooth.extend(0.0)) < 0.0);
        let ball = shape("soccer-ball", 1.0);
        let inradius = ball
            .pieces()
            .iter()
            .map(|pc| match pc.prim {
                Primitive::HalfSpace { offset, .. } => offset,
                _ => unreachable!(),
            })
            .fold(f64::INFINITY, f64::min);
        assert!((ball.sdf(DVec3::ZERO) + inradius).abs() < 1e-12);
    }

    #[test]
    fn soccer_ball_is_the_archimedean_truncated_icosahedron() {
        let s = shape("soccer-ball", 1.0);
        let planes: Vec<(DVec3, f64)> = s
            .pieces()
            .iter()
            .map(|pc| match pc.prim {
                Primitive::HalfSpace { normal, offset } => (normal, offset),
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(planes.len(), 32);
        // Reference vertices: even permutations of (0, ±1, ±3φ),
        // (±1, ±(2 + φ), ±2φ), (±φ, ±2, ±φ³), edge 2, circumradius √(9φ + 10).
        let phi = 0.5 * (1.0 + 5f64.sqrt());
        let scale = 1.0 / (9.0 * phi + 10.0).sqrt();
        let mut refs = Vec::new();
        for base in [[0.0, 1.0, 3.0 * phi], [1.0, 2.0 + phi, 2.0 * phi], [phi, 2.0, phi.powi(3)]] {
            for signs in 0..8 {
                let v: Vec<f64> = (0..3).map(|i| if signs & (1 << i) != 0 { -base[i] } else { base[i] }).collect();
                for r in 0..3 {
                    let p = DVec3::new(v[r % 3], v[(r + 1) % 3], v[(r + 2) % 3]) * scale;
                    if !refs.iter().any(|q: &DVec3| (*q - p).length() < 1e-9) {
                        refs.push(p);
                    }
                }
            }
        }
        assert_eq!(refs.len(), 60);
        for v in &refs {
            assert!((v.length() - 1.0).abs() < 1e-12);
            assert!(s.sdf(*v).abs() < 1e-12, "vertex {v} not on the surface");
            let on: Vec<usize> = (0..32).filter(|&i| (planes[i].0.dot(*v) - planes[i].1).abs() < 1e-12).collect();
            assert_eq!(on.len(), 3, "vertex {v} lies on {} planes", on.len());
            assert_eq!(on.iter().filter(|&&i| i < 12).count(), 1, "one pentagon and two hexagons");
            // Its three nearest vertices are all one edge length away.
            let mut d: Vec<f64> = refs.iter().map(|q| (*q - *v).length()).filter(|&x| x > 1e-9).collect();
            d.sort_by(f64::total_cmp);
            for e in &d[..3] {
                assert!((e - 2.0 * scale).abs() < 1e-12, "edge {e}, want {}", 2.0 * scale);
            }
            assert!(d[3] > 2.0 * scale + 0.1);
        }
        // The plane triples meeting on the surface are exactly these vertices.
        let (_, ours) = truncated_icosahedron();
        assert_eq!(ours.len(), 60);
        for v in &ours {
            assert!(refs.iter().any(|q| (*q - *v).length() < 1e-12));
        }
        for (i, (n, d)) in planes.iter().enumerate() {
            let count = refs.iter().filter(|v| (n.dot(**v) - d).abs() < 1e-12).count();
            assert_eq!(count, if i < 12 { 5 } else { 6 });
        }
    }

    /// Betti numbers of the voxelised solid (closed cubes at lattice points
    /// `i·h + o`): b0 by 26-connected fill, b2 by 6-connected fill of the
    /// padded complement, b1 from the Euler characteristic χ = V − E + F − C.
    fn voxel_betti(s: &Intersection, h: f64) -> [i64; 3] {
        let b = s.bounds().expand(2.0 * h);
        let o = 0.0013;
        let lo = ((b.min - DVec3::splat(o)) / h).floor();
        let n = (((b.max - DVec3::splat(o)) / h).ceil() - lo).as_ivec3() + 1;
        let (nx, ny, nz) = (n.x as usize, n.y as usize, n.z as usize);
        let idx = |i: usize, j: usize, k: usize| (k * ny + j) * nx + i;
        let mut occ = vec![false; nx * ny * nz];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let p = (lo + DVec3::new(i as f64, j as f64, k as f64)) * h + DVec3::splat(o);
                    occ[idx(i, j, k)] = s.sdf(p) < 0.0;
                }
            }
        }
        let get = |i: isize, j: isize, k: isize| {
            i >= 0
                && j >= 0
                && k >= 0
                && (i as usize) < nx
                && (j as usize) < ny
                && (k as usize) < nz
                && occ[idx(i as usize, j as usize, k as usize)]
        };
        // Cells of the cubical complex at corner lattice (i, j, k) ∈ [0, n]³;
        // a cell is present when a voxel containing it is occupied.
        let mut chi: i64 = 0;
        for k in 0..=nz as isize {
            for j in 0..=ny as isize {
                for i in 0..=nx as isize {
                    let any = |di: &[isize], dj: &[isize], dk: &[isize]| {
                        di.iter().any(|&a| dj.iter().any(|&b2| dk.iter().any(|&c| get(i + a, j + b2, k + c))))
                    };
                    let (m, z) = (&[-1isize, 0][..], &[0isize][..]);
                    chi += any(m, m, m) as i64; // vertex
                    chi -= any(z, m, m) as i64 + any(m, z, m) as i64 + any(m, m, z) as i64; // edges
                    chi += any(m, z, z) as i64 + any(z, m, z) as i64 + any(z, z, m) as i64; // faces
                    chi -= get(i, j, k) as i64; // cube
                }
            }
        }
        let fill = |fg: bool, conn26: bool| -> i64 {
            let mut seen = vec![false; occ.len()];
            let mut comps = 0;
            let mut stack = Vec::new();
            for start in 0..occ.len() {
                if occ[start] != fg || seen[start] {
                    continue;
                }
                comps += 1;
                seen[start] = true;
                stack.push(start);
                while let Some(c) = stack.pop() {
                    let (i, j, k) = ((c % nx) as isize, ((c / nx) % ny) as isize, (c / (nx * ny)) as isize);
                    for dk in -1..=1isize {
                        for dj in -1..=1isize {
                            for di in -1..=1isize {
                                let l1 = di.abs() + dj.abs() + dk.abs();
                                if l1 == 0 || (!conn26 && l1 > 1) {
                                    continue;
                                }
                                let (a, b2, c2) = (i + di, j + dj, k + dk);
                                let outside = a < 0 || b2 < 0 || c2 < 0;
                                if outside || a >= nx as isize || b2 >= ny as isize || c2 >= nz as isize {
                                    continue;
                                }
                                let q = idx(a as usize, b2 as usize, c2 as usize);
                                if occ[q] == fg && !seen[q] {
                                    seen[q] = true;
                                    stack.push(q);
                                }
                            }
                        }
                    }
                }
            }
            comps
        };
        let b0 = fill(true, true);
        let b2 = fill(false, false) - 1;
        [b0, b0 + b2 - chi, b2]
    }

    #[test]
    fn betti_numbers_match_the_catalog() {
        for info in catalog() {
            let s = shape(info.name, 1.0);
            let got = voxel_betti(&s, 0.02);
            let want = info.betti.map(i64::from);
            assert_eq!(got, want, "{}: voxel Betti numbers", info.name);
        }
    }
}
