//! Stage benchmarks (criterion): BVH build, narrow-band distance of a mesh
//! and of an analytic field, medial-axis extraction and thinning, the kernel
//! search per voxel against MA sets of several sizes, the topology of
//! thick shells of several sizes (Betti numbers and critical cells, whose
//! work follows the surface), and VDB writing. Throughput is in triangles,
//! voxels, queries or bytes.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use medzone::builtin::BuiltinParams;
use medzone::distance::{field_sdf, mesh_sdf, FnField, MeshDistance, SignMode};
use medzone::geom::Aabb;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial::closest::InteriorField;
use medzone::medial::rule::MaMethod;
use medzone::medial::{self, Thinning};
use medzone::progress::NoProgress;
use medzone::spatial::BallTree;
use medzone::testmesh::icosphere;
use medzone::tiles::Storage;
use medzone::topology;
use medzone::vdb::{self, Codec, Grid, GridClass, Transform, WriteOptions};
use medzone::voxelset::VoxelSet;
use rand::{Rng, SeedableRng};

fn bvh_build(c: &mut Criterion) {
    let mut g = c.benchmark_group("bvh_build");
    for level in [4u32, 6] {
        let (v, f) = icosphere(level);
        g.throughput(Throughput::Elements(f.len() as u64));
        g.bench_with_input(BenchmarkId::from_parameter(f.len()), &(v, f), |b, (v, f)| b.iter(|| MeshDistance::new(v, f, SignMode::PseudoNormal, true)));
    }
    g.finish();
}

fn band_distance(c: &mut Criterion) {
    let mut g = c.benchmark_group("mesh_band");
    g.sample_size(10);
    let (v, f) = icosphere(6);
    let md = MeshDistance::new(&v, &f, SignMode::PseudoNormal, true);
    for res in [128u32, 256] {
        let spec = GridSpec::with_resolution(Aabb::from_points(v.iter().copied()), res, 4);
        let active = mesh_sdf(&md, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap().1.active_voxels;
        g.throughput(Throughput::Elements(active));
        g.bench_with_input(BenchmarkId::new("icosphere6", res), &spec, |b, spec| {
            b.iter(|| mesh_sdf(&md, spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap())
        });
    }
    g.finish();
}

fn field_distance(c: &mut Criterion) {
    let mut g = c.benchmark_group("field_band");
    g.sample_size(10);
    let f = FnField { f: |p: glam::DVec3| p.length() - 1.0, lipschitz: 1.0 };
    let spec = GridSpec::with_resolution(Aabb::new(glam::DVec3::splat(-1.0), glam::DVec3::splat(1.0)), 256, 4);
    let active = field_sdf(&f, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap().1.active_voxels;
    g.throughput(Throughput::Elements(active));
    g.bench_function("sphere_256", |b| b.iter(|| field_sdf(&f, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap()));
    g.finish();
}

/// The torus builtin at 96³, prepared up to its interior field.
fn torus_field() -> (Source, medzone::tree::Tree, VoxelSet, InteriorField) {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    let source = Source::open("builtin:torus", &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), 96, 4);
    let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let domain = VoxelSet::inside_of(&tree);
    let field = InteriorField::compute(&source, &domain, &spec);
    (source, tree, domain, field)
}

fn medial_axis(c: &mut Criterion) {
    let mut g = c.benchmark_group("medial_axis");
    g.sample_size(10);
    let (source, tree, domain, field) = torus_field();
    g.throughput(Throughput::Elements(domain.len()));
    g.bench_function("extract_feature_torus_96", |b| b.iter(|| medial::extract(&field, &tree, MaMethod::feature(2.0))));
    let marked = medial::extract(&field, &tree, MaMethod::feature(2.0));
    let depth = medial::depth::DepthField::from_field(&field, 2.0, &medial::points::voxel_set(&marked));
    g.bench_function("thin_full_torus_96", |b| {
        b.iter(|| medial::thin(&depth, &domain, marked.clone(), Thinning::Full, MaMethod::feature(2.0), &field.spec, &source, None, None))
    });
    g.finish();
}

fn pmc(c: &mut Criterion) {
    let mut g = c.benchmark_group("pmc_per_voxel");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let queries: Vec<glam::DVec3> = (0..4096).map(|_| glam::DVec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - glam::DVec3::ONE).collect();
    g.throughput(Throughput::Elements(queries.len() as u64));
    for n in [1_000usize, 10_000, 100_000] {
        let pos: Vec<glam::DVec3> = (0..n).map(|_| glam::DVec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - glam::DVec3::ONE).collect();
        let radii: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 0.3).collect();
        let tree = BallTree::new(pos, radii);
        g.bench_with_input(BenchmarkId::new("max_reach", n), &tree, |b, t| {
            b.iter(|| queries.iter().map(|p| t.max_reach(*p)).fold(f64::NEG_INFINITY, f64::max))
        });
    }
    g.finish();
}

fn topology(c: &mut Criterion) {
    let mut g = c.benchmark_group("topology");
    g.sample_size(10);
    for r in [32i32, 64, 128] {
        // A ball of radius r with a cavity of radius r/2: b = (1, 0, 1).
        let shell = VoxelSet::from_fn([-r; 3], [r; 3], |p| {
            let d2 = p.iter().map(|&v| i64::from(v) * i64::from(v)).sum::<i64>();
            d2 <= i64::from(r * r) && d2 > i64::from(r * r / 4)
        });
        assert_eq!(topology::betti(&shell), topology::Betti { b0: 1, b1: 0, b2: 1 });
        g.throughput(Throughput::Elements(shell.len()));
        g.bench_with_input(BenchmarkId::new("betti_shell", r), &shell, |b, s| b.iter(|| topology::betti(s)));
        g.bench_with_input(BenchmarkId::new("critical_cells_shell", r), &shell, |b, s| b.iter(|| topology::critical_cells(s).len()));
    }
    g.finish();
}

fn vdb_write(c: &mut Criterion) {
    let mut g = c.benchmark_group("vdb_write");
    g.sample_size(10);
    let (_, tree, _, _) = torus_field();
    let grid = Grid { name: "df".into(), class: GridClass::LevelSet, transform: Transform::uniform(0.03), tree, metadata: vec![] };
    for (name, codec) in [("none", Codec::None), ("zip", Codec::Zip), ("blosc", Codec::Blosc)] {
        let opts = WriteOptions { codec, ..WriteOptions::default() };
        let mut probe = std::io::Cursor::new(Vec::new());
        vdb::write_to(&mut probe, &[&grid], &opts).unwrap();
        g.throughput(Throughput::Bytes(probe.into_inner().len() as u64));
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut w = std::io::Cursor::new(Vec::new());
                vdb::write_to(&mut w, &[&grid], &opts).unwrap();
                w
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bvh_build, band_distance, field_distance, medial_axis, pmc, topology, vdb_write);
criterion_main!(benches);
