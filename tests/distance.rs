//! Mesh distance against brute force over all triangles, and the sign
//! against an exact (brute-force) winding number.

use glam::DVec3;
use medzone::distance::{mesh_sdf, MeshDistance, SignMode};
use medzone::geom::{closest_point_on_triangle, Aabb};
use medzone::lattice::GridSpec;
use medzone::progress::NoProgress;
use medzone::testmesh::{icosphere, torus, TriMesh};
use medzone::tiles::Storage;
use medzone::tree::{Probe, Tree};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn brute_distance((v, f): &TriMesh, p: DVec3) -> f64 {
    f.iter()
        .map(|t| {
            let (q, _) = closest_point_on_triangle(p, v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
            (p - q).length()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Exact winding number by summing every triangle's solid angle.
fn brute_inside((v, f): &TriMesh, p: DVec3) -> bool {
    let mut omega = 0.0;
    for t in f {
        let a = v[t[0] as usize] - p;
        let b = v[t[1] as usize] - p;
        let c = v[t[2] as usize] - p;
        let (la, lb, lc) = (a.length(), b.length(), c.length());
        omega += 2.0 * a.dot(b.cross(c)).atan2(la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb);
    }
    omega / (4.0 * std::f64::consts::PI) > 0.5
}

fn bounds((v, _): &TriMesh) -> Aabb {
    Aabb::from_points(v.iter().copied())
}

fn random_coord(rng: &mut ChaCha8Rng, spec: &GridSpec) -> [i32; 3] {
    std::array::from_fn(|a| rng.random_range(spec.min[a]..=spec.max[a]))
}

/// Active voxels of the band: value equals the brute-force signed distance.
fn check_band(mesh: &TriMesh, tree: &Tree, spec: &GridSpec, samples: usize) {
    let diag = bounds(mesh).size().length();
    let active: Vec<[i32; 3]> = {
        let mut v = Vec::new();
        tree.for_each_active(|c, span, _| {
            assert_eq!(span, 1);
            v.push(c)
        });
        v
    };
    assert!(!active.is_empty());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut worst = 0.0f64;
    for _ in 0..samples {
        let c = active[rng.random_range(0..active.len())];
        let p = spec.world(c);
        let mut d = brute_distance(mesh, p);
        if brute_inside(mesh, p) {
            d = -d;
        }
        let got = tree.get(c) as f64;
        worst = worst.max((got - d).abs());
    }
    assert!(worst <= 1e-5 * diag, "band error {worst} > 1e-5 of diagonal {diag}");
}

#[test]
fn band_and_interior_match_brute_force() {
    for mesh in [icosphere(3), torus(1.0, 0.35, 48, 24)] {
        let md = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
        let spec = GridSpec::with_resolution(bounds(&mesh), 96, 4);
        let (tree, stats) = mesh_sdf(&md, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
        tree.validate().unwrap();
        assert!(stats.active_voxels > 1000);
        check_band(&mesh, &tree, &spec, 3000);

        // Deep inside and far outside: the BVH query is exact too.
        let diag = bounds(&mesh).size().length();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..2000 {
            let p = spec.world(random_coord(&mut rng, &spec));
            let mut d = brute_distance(&mesh, p);
            if brute_inside(&mesh, p) {
                d = -d;
            }
            let got = md.signed_distance(p);
            assert!((got - d).abs() <= 1e-5 * diag, "{p}: {got} vs {d}");
        }
    }
}

/// Fraction of random domain voxels whose tree sign equals `truth`'s.
fn sign_agreement(tree: &Tree, spec: &GridSpec, truth: &TriMesh, samples: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut ok = 0usize;
    for _ in 0..samples {
        let c = random_coord(&mut rng, spec);
        let inside = match tree.probe(c) {
            Probe::Voxel { value, .. } | Probe::Tile { value, .. } => value < 0.0,
        };
        if inside == brute_inside(truth, spec.world(c)) {
            ok += 1;
        }
    }
    ok as f64 / samples as f64
}

#[test]
fn sign_closed_and_with_holes() {
    let mesh = icosphere(4);
    let spec = GridSpec::with_resolution(bounds(&mesh), 80, 4);
    let closed = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
    assert_eq!(closed.sign_mode(), SignMode::PseudoNormal);
    let (tree, _) = mesh_sdf(&closed, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let a = sign_agreement(&tree, &spec, &mesh, 20_000);
    assert!(a >= 0.9999, "closed mesh sign agreement {a}");

    // Remove 2 % of the triangles, spread evenly: open mesh, winding number.
    let holed: Vec<[u32; 3]> = mesh.1.iter().enumerate().filter(|(i, _)| i % 50 != 7).map(|(_, t)| *t).collect();
    assert!(holed.len() < mesh.1.len());
    let open = MeshDistance::new(&mesh.0, &holed, SignMode::Auto, false);
    assert_eq!(open.sign_mode(), SignMode::Winding);
    let (tree, _) = mesh_sdf(&open, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let a = sign_agreement(&tree, &spec, &mesh, 20_000);
    assert!(a >= 0.9999, "open mesh sign agreement {a}");
}

#[test]
fn thread_count_does_not_change_the_tree() {
    let mesh = torus(1.0, 0.35, 40, 20);
    let md = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
    let spec = GridSpec::with_resolution(bounds(&mesh), 300, 4);
    let run = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| mesh_sdf(&md, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap().0)
    };
    assert_eq!(run(1), run(2));
}

/// The `df` level set of analytic builtins equals their closed-form signed
/// distance at every active voxel, and its inside/outside at every voxel.
#[test]
fn builtin_level_sets_match_closed_forms() {
    use medzone::builtin::{builtin, BuiltinParams};
    use medzone::distance::{field_sdf, FnField};
    let closed: [(&str, fn(DVec3) -> f64); 3] = [
        ("torus", |p| (DVec3::new(p.x, p.y, 0.0).length() - 1.0).hypot(p.z) - 0.35),
        ("hollow-sphere", |p| (p.length() - 0.75).abs() - 0.25),
        ("box", |p| {
            let q = p.abs() - DVec3::new(1.5, 1.0, 0.5);
            q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
        }),
    ];
    for (name, exact) in closed {
        let solid = builtin(name, &BuiltinParams::default()).unwrap();
        let spec = GridSpec::with_resolution(solid.bounds(), 64, 4);
        let field = FnField { f: |p| solid.sdf(p), lipschitz: solid.lipschitz() };
        let (tree, _) = field_sdf(&field, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
        let h = spec.voxel_size;
        let mut n = 0;
        for x in spec.min[0]..=spec.max[0] {
            for y in spec.min[1]..=spec.max[1] {
                for z in spec.min[2]..=spec.max[2] {
                    let c = [x, y, z];
                    let d = exact(spec.world(c));
                    let p = tree.probe(c);
                    if p.active() {
                        // Inside voxels are stored at least 2⁻¹⁰ voxel below zero.
                        let want = medzone::distance::strictly_inside(d as f32, medzone::distance::inside_floor(h)) as f64;
                        assert!((p.value() as f64 - want).abs() < 1e-6 * h, "{name} at {c:?}: {} vs {want}", p.value());
                        n += 1;
                    } else {
                        assert!(d.abs() >= 3.0 * h - 1e-9 && (p.value() < 0.0) == (d < 0.0), "{name} at {c:?}: inactive {} vs {d}", p.value());
                    }
                }
            }
        }
        assert!(n > 1000, "{name}: {n} active voxels");
    }
}
