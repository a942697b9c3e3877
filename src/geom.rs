//! Small geometric kernels shared by the stages: boxes and the exact
//! point–triangle closest point (Ericson, *Real-Time Collision Detection*,
//! §5.1.5, Voronoi-region walk), all in `f64`.

use glam::DVec3;

/// An axis-aligned box in world units. `min > max` on any axis means empty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: DVec3,
    /// Upper corner.
    pub max: DVec3,
}

impl Aabb {
    /// The empty box (grows from nothing with [`Aabb::grow`]).
    pub const EMPTY: Aabb = Aabb { min: DVec3::splat(f64::INFINITY), max: DVec3::splat(f64::NEG_INFINITY) };

    /// A box from its two corners.
    pub fn new(min: DVec3, max: DVec3) -> Self {
        Aabb { min, max }
    }

    /// The smallest box holding every point.
    pub fn from_points(points: impl IntoIterator<Item = DVec3>) -> Self {
        points.into_iter().fold(Self::EMPTY, |b, p| b.grow(p))
    }

    /// This box grown to hold `p`.
    pub fn grow(self, p: DVec3) -> Self {
        Aabb { min: self.min.min(p), max: self.max.max(p) }
    }

    /// The union of two boxes.
    pub fn union(self, o: Aabb) -> Self {
        Aabb { min: self.min.min(o.min), max: self.max.max(o.max) }
    }

    /// This box padded by `d` on every side.
    pub fn expand(self, d: f64) -> Self {
        Aabb { min: self.min - DVec3::splat(d), max: self.max + DVec3::splat(d) }
    }

    /// True when the box holds no point.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Edge lengths.
    pub fn size(&self) -> DVec3 {
        self.max - self.min
    }

    /// Centre point.
    pub fn center(&self) -> DVec3 {
        (self.min + self.max) * 0.5
    }

    /// Whether `p` lies in the closed box.
    pub fn contains(&self, p: DVec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Squared distance from `p` to the box (0 inside).
    pub fn distance_squared(&self, p: DVec3) -> f64 {
        let d = (self.min - p).max(DVec3::ZERO).max(p - self.max);
        d.length_squared()
    }
}

/// Which part of a triangle a closest point lies on. Vertices and edges are
/// numbered by the triangle's own corner order: edge `i` joins corner `i`
/// and corner `(i + 1) % 3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Feature {
    /// The open face.
    Face,
    /// The open edge from corner `i` to corner `i + 1`.
    Edge(u8),
    /// Corner `i`.
    Vertex(u8),
}

/// Closest point on triangle `(a, b, c)` to `p`, and the feature it lies on.
///
/// Exact up to floating-point rounding in every Voronoi region, degenerate
/// (zero-area) triangles included: they reduce to their edges or vertices.
#[inline]
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, Feature) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Feature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, Feature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, Feature::Edge(1));
    }
    let denom = va + vb + vc;
    if denom <= 0.0 {
        // Degenerate triangle that slipped through the region tests: fall
        // back to the nearest of its three edges.
        return closest_on_edges(p, a, b, c);
    }
    let inv = 1.0 / denom;
    let v = vb * inv;
    let w = vc * inv;
    (a + ab * v + ac * w, Feature::Face)
}

fn closest_on_edges(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, Feature) {
    let seg = |s: DVec3, e: DVec3| {
        let d = e - s;
        let l2 = d.length_squared();
        let t = if l2 > 0.0 { ((p - s).dot(d) / l2).clamp(0.0, 1.0) } else { 0.0 };
        (s + d * t, t)
    };
    let mut best = (a, Feature::Vertex(0));
    let mut best_d = f64::INFINITY;
    for (i, (s, e)) in [(a, b), (b, c), (c, a)].into_iter().enumerate() {
        let (q, t) = seg(s, e);
        let d = (p - q).length_squared();
        if d < best_d {
            best_d = d;
            let f = if t <= 0.0 {
                Feature::Vertex(i as u8)
            } else if t >= 1.0 {
                Feature::Vertex(((i + 1) % 3) as u8)
            } else {
                Feature::Edge(i as u8)
            };
            best = (q, f);
        }
    }
    best
}

/// The largest f32 not above `x` (for conservative f32 bounds of f64 values).
#[inline]
pub fn f32_down(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) > x {
        y.next_down()
    } else {
        y
    }
}

/// The smallest f32 not below `x`.
#[inline]
pub fn f32_up(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) < x {
        y.next_up()
    } else {
        y
    }
}

/// Solid angle of triangle `t` seen from `p` (Van Oosterom & Strackee 1983),
/// positive when `p` is behind the triangle's front face.
pub fn solid_angle(t: [DVec3; 3], p: DVec3) -> f64 {
    let a = t[0] - p;
    let b = t[1] - p;
    let c = t[2] - p;
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let det = a.dot(b.cross(c));
    let div = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * det.atan2(div)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_bounds_round_outwards() {
        let mut s = crate::test_util::Rng::new(11);
        for _ in 0..10_000 {
            let x = (s.unit() - 0.5) * 10f64.powi((s.unit() * 12.0) as i32 - 6);
            let (d, u) = (f32_down(x), f32_up(x));
            assert!((d as f64) <= x && (u as f64) >= x, "{x}: {d} {u}");
            assert!(u == d || d.next_up() == u, "{x}: not adjacent");
        }
        for x in [0.0, 1.0, -1.0, 0.1, -0.1, 1e-300, -1e-300] {
            assert!((f32_down(x) as f64) <= x && (f32_up(x) as f64) >= x, "{x}");
        }
    }

    fn brute(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
        // Dense barycentric sampling; good to ~1e-3 of the edge length.
        let n = 400;
        let mut best = f64::INFINITY;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let u = i as f64 / n as f64;
                let v = j as f64 / n as f64;
                let q = a + (b - a) * u + (c - a) * v;
                best = best.min((p - q).length());
            }
        }
        best
    }

    #[test]
    fn closest_point_matches_sampling() {
        let a = DVec3::new(0.0, 0.0, 0.0);
        let b = DVec3::new(1.0, 0.1, 0.0);
        let c = DVec3::new(0.2, 0.9, 0.3);
        let mut s = 12345u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 10_000) as f64 / 10_000.0 * 3.0 - 1.0
        };
        for _ in 0..200 {
            let p = DVec3::new(rnd(), rnd(), rnd());
            let (q, _) = closest_point_on_triangle(p, a, b, c);
            let d = (p - q).length();
            let r = brute(p, a, b, c);
            assert!(d <= r + 1e-12, "closest point is not closest");
            assert!(r - d < 5e-3, "exact {d} vs sampled {r}");
        }
    }

    #[test]
    fn features_are_classified() {
        let a = DVec3::ZERO;
        let b = DVec3::X;
        let c = DVec3::Y;
        assert_eq!(closest_point_on_triangle(DVec3::new(0.2, 0.2, 1.0), a, b, c).1, Feature::Face);
        assert_eq!(closest_point_on_triangle(DVec3::new(-1.0, -1.0, 0.0), a, b, c).1, Feature::Vertex(0));
        assert_eq!(closest_point_on_triangle(DVec3::new(0.5, -1.0, 0.0), a, b, c).1, Feature::Edge(0));
        assert_eq!(closest_point_on_triangle(DVec3::new(1.0, 1.0, 0.0), a, b, c).1, Feature::Edge(1));
        assert_eq!(closest_point_on_triangle(DVec3::new(-1.0, 0.5, 0.0), a, b, c).1, Feature::Edge(2));
        // Degenerate: all three corners on a line.
        let (q, _) = closest_point_on_triangle(DVec3::new(0.5, 1.0, 0.0), a, b, DVec3::new(2.0, 0.0, 0.0));
        assert!((q - DVec3::new(0.5, 0.0, 0.0)).length() < 1e-12);
    }
}
