//! The convex primitives of the builtin solids, with exact signed distances
//! and closest points, and the pieces (a primitive or its complement) they
//! are intersected from.

use super::*;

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
    /// Exact signed distance (formula in the variant's docs). Inlined:
    /// builtins evaluate it once per piece per voxel, and a call per piece
    /// costs as much as the formula.
    #[inline]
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
