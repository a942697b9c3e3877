use super::shapes::truncated_icosahedron;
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
    let square = ConvexPolygon::new(vec![DVec2::new(-0.4, -0.3), DVec2::new(0.5, -0.2), DVec2::new(0.3, 0.6), DVec2::new(-0.5, 0.4)]);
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
        const MOVES: [(f64, f64); 8] = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)];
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
        i >= 0 && j >= 0 && k >= 0 && (i as usize) < nx && (j as usize) < ny && (k as usize) < nz && occ[idx(i as usize, j as usize, k as usize)]
    };
    // Cells of the cubical complex at corner lattice (i, j, k) ∈ [0, n]³;
    // a cell is present when a voxel containing it is occupied.
    let mut chi: i64 = 0;
    for k in 0..=nz as isize {
        for j in 0..=ny as isize {
            for i in 0..=nx as isize {
                let any = |di: &[isize], dj: &[isize], dk: &[isize]| di.iter().any(|&a| dj.iter().any(|&b2| dk.iter().any(|&c| get(i + a, j + b2, k + c))));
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
