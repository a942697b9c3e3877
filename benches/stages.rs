//! Stage benchmarks (criterion): BVH build, narrow-band distance of a mesh
//! and of an analytic field. Throughput is in triangles or active voxels.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use medzone::distance::{field_sdf, mesh_sdf, FnField, GridSpec, MeshDistance, SignMode};
use medzone::geom::Aabb;
use medzone::progress::NoProgress;
use medzone::testmesh::icosphere;

fn bvh_build(c: &mut Criterion) {
    let mut g = c.benchmark_group("bvh_build");
    for level in [4u32, 6] {
        let (v, f) = icosphere(level);
        g.throughput(Throughput::Elements(f.len() as u64));
        g.bench_with_input(BenchmarkId::from_parameter(f.len()), &(v, f), |b, (v, f)| {
            b.iter(|| MeshDistance::new(v, f, SignMode::PseudoNormal, true))
        });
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
        let active = mesh_sdf(&md, &spec, 3.0, &NoProgress).1.active_voxels;
        g.throughput(Throughput::Elements(active));
        g.bench_with_input(BenchmarkId::new("icosphere6", res), &spec, |b, spec| {
            b.iter(|| mesh_sdf(&md, spec, 3.0, &NoProgress))
        });
    }
    g.finish();
}

fn field_distance(c: &mut Criterion) {
    let mut g = c.benchmark_group("field_band");
    g.sample_size(10);
    let f = FnField { f: |p: glam::DVec3| p.length() - 1.0, lipschitz: 1.0 };
    let spec = GridSpec::with_resolution(Aabb::new(glam::DVec3::splat(-1.0), glam::DVec3::splat(1.0)), 256, 4);
    let active = field_sdf(&f, &spec, 3.0, &NoProgress).1.active_voxels;
    g.throughput(Throughput::Elements(active));
    g.bench_function("sphere_256", |b| b.iter(|| field_sdf(&f, &spec, 3.0, &NoProgress)));
    g.finish();
}

criterion_group!(benches, bvh_build, band_distance, field_distance);
criterion_main!(benches);
