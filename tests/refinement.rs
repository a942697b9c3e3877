//! The medial stage's adaptive refinement against the
//! dense computation, which searches the closest boundary feature at every
//! interior voxel (`medial::closest::Dense`, `--no-refine`): on every builtin, on
//! `fin` with a plate one voxel thick, on a coarse mesh (a rotated box of
//! twelve triangles, whose coplanar pairs tie along their diagonals) and on
//! a finely tessellated one, DF of every Ω voxel, the sheet test, the
//! marked voxels and the thinned medial axis are identical, and the
//! refinement searched only a small part of what the dense run did where
//! a cell's closest features are few.

use glam::DVec3;
use medzone::builtin::{self, BuiltinParams};
use medzone::distance::SignMode;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial::rule::MaMethod;
use medzone::medial::Thinning;
use medzone::mesh::Mesh;
use medzone::pipeline::{self, Prepared};
use medzone::progress::NoProgress;
use medzone::tiles::Storage;

fn prepare(source: &Source, spec: GridSpec, refine: bool) -> Prepared {
    let options = pipeline::PrepareOptions { refine, ..pipeline::PrepareOptions::IN_MEMORY };
    pipeline::prepare(source, spec, 3.0, MaMethod::feature(MaMethod::DEFAULT_LAMBDA), Thinning::Full, &options, &NoProgress)
        .expect("in memory the shared stages do no I/O")
}

/// Runs the shared stages refined and dense and asserts they agree; returns
/// the refined run's fraction of the dense run's searches.
fn check(label: &str, source: &Source, resolution: u32) -> f64 {
    let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
    let refined = prepare(source, spec, true);
    let dense = prepare(source, spec, false);
    let (r, d) = (refined.refinement, dense.refinement);
    assert_eq!(d.searches, d.voxels, "{label}: the dense run searches every voxel");
    assert_eq!((d.cells, d.coherent_cells), (0, 0), "{label}: the dense run tests no cell");
    assert_eq!(r.voxels, d.voxels, "{label}: both runs need the same voxels");
    assert!(r.voxels >= refined.domain.len(), "{label}: every Ω voxel is evaluated");
    let (rd, dd) = (refined.depth.as_ref().unwrap(), dense.depth.as_ref().unwrap());
    for c in refined.domain.iter() {
        assert_eq!(rd.get(c).map(f32::to_bits), dd.get(c).map(f32::to_bits), "{label} at {c:?}: DF");
        assert_eq!(rd.sheet(c), dd.sheet(c), "{label} at {c:?}: sheet test");
    }
    assert_eq!(refined.marked_voxels, dense.marked_voxels, "{label}: marked voxels");
    assert!(!refined.ma.is_empty(), "{label}: an MA");
    assert!(refined.ma.view().unwrap()[..] == dense.ma.view().unwrap()[..], "{label}: the thinned MA differs from the dense run's");
    let fraction = r.searches as f64 / r.voxels as f64;
    eprintln!(
        "{label:>16}: {} Ω voxels, refined searches {:.2} % of dense ({} of {} cells coherent)",
        refined.domain.len(),
        100.0 * fraction,
        r.coherent_cells,
        r.cells
    );
    fraction
}

fn builtin_source(name: &str, params: BuiltinParams) -> Source {
    let opts = InputOptions { sign: SignMode::Auto, builtin: params, grid: None };
    Source::open(&format!("builtin:{name}"), &opts).unwrap()
}

/// Every builtin at α = 1, where a coarse cell's closest pieces are known
/// from its centre, and one at α < 1, where every piece blends in and each
/// voxel is searched.
#[test]
fn refined_medial_axis_equals_dense_on_every_builtin() {
    for info in builtin::catalog() {
        let fraction = check(info.name, &builtin_source(info.name, BuiltinParams::default()), 80);
        assert!(fraction < 0.05, "{}: the refinement searched {:.1} % of the dense run", info.name, 100.0 * fraction);
    }
    let smooth = BuiltinParams { alpha: 0.6, ..BuiltinParams::default() };
    let fraction = check("gear α = 0.6", &builtin_source("gear", smooth), 64);
    assert!(fraction >= 1.0, "α < 1: no cell is coherent");
}

/// `fin` with a plate `voxels` voxels thick at `resolution` (the plate does
/// not change the bounds, so the voxel is the default fin's).
fn fin_source(voxels: f64, resolution: u32) -> Source {
    let h = builtin_source("fin", BuiltinParams::default()).bounds().size().max_element() / resolution as f64;
    builtin_source("fin", BuiltinParams { fin_thickness: voxels * h, ..BuiltinParams::default() })
}

/// `fin` with its plate one voxel thick at the test resolution, and 2.5
/// voxels thick: refined and dense agree, the plate is in Ω (one voxel
/// plane x = 0 above the block, or three), and its mid-plane is on the MA:
/// the one-voxel plate through the feature rule's one-voxel layers (no
/// face-neighbour pair of Ω straddles its mid-plane), the thicker one
/// through the sheet test, whose clusters never join feet on the plate's
/// two sides, though they are closer than the clusters' radius.
#[test]
fn refined_medial_axis_keeps_a_one_voxel_fin() {
    let resolution = 100;
    let h = builtin_source("fin", BuiltinParams::default()).bounds().size().max_element() / resolution as f64;
    for (voxels, planes) in [(1.0, 1), (2.5, 3)] {
        let source = fin_source(voxels, resolution);
        assert!((source.bounds().size().max_element() / resolution as f64 - h).abs() < 1e-12, "the plate does not change the bounds");
        let fraction = check(&format!("fin, {voxels}-voxel plate"), &source, resolution);
        assert!(fraction < 0.05);
        let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
        let prep = prepare(&source, spec, true);
        let in_plate = |c: [i32; 3]| c[2] > 2;
        let omega: Vec<_> = prep.domain.iter().filter(|&c| in_plate(c)).collect();
        let half = planes / 2;
        assert!(omega.len() > 1000 * planes as usize && omega.iter().all(|c| c[0].abs() <= half), "{} plate voxels of Ω", omega.len());
        let mid = omega.iter().filter(|c| c[0] == 0).count();
        let ma = prep.ma.view().unwrap();
        let on_ma = ma.iter().filter(|m| in_plate(m.coord)).count();
        eprintln!("{voxels}-voxel plate: {} voxels of Ω, {mid} at x = 0, {on_ma} on the MA", omega.len());
        assert!(mid * planes as usize == omega.len());
        let mid_on_ma = ma.iter().filter(|m| in_plate(m.coord) && m.coord[0] == 0).count();
        assert!(mid_on_ma * 100 >= mid * 85, "{mid_on_ma} of the {voxels}-voxel plate's {mid} mid-plane voxels on the MA");
    }
}

/// A box of twelve triangles, rotated off the axes.
fn rotated_box() -> Mesh {
    let (ca, sa, cb, sb) = (0.3f64.cos(), 0.3f64.sin(), 0.2f64.cos(), 0.2f64.sin());
    let rotate = |p: DVec3| {
        let (x, y) = (ca * p.x - sa * p.y, sa * p.x + ca * p.y);
        DVec3::new(x, cb * y - sb * p.z, sb * y + cb * p.z)
    };
    let mut vertices = Vec::new();
    for x in [-1.0, 1.0] {
        for y in [-0.7, 0.7] {
            for z in [-0.5, 0.5] {
                vertices.push(rotate(DVec3::new(x, y, z)));
            }
        }
    }
    let quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]];
    let mut triangles = Vec::new();
    for q in quads {
        for t in [[q[0], q[1], q[2]], [q[0], q[2], q[3]]] {
            let [a, b, c] = t.map(|i: u32| vertices[i as usize]);
            // Outward: the normal points away from the centre.
            let outward = (b - a).cross(c - a).dot(a + b + c) > 0.0;
            triangles.push(if outward { t } else { [t[0], t[2], t[1]] });
        }
    }
    Mesh { vertices, triangles }
}

fn mesh_source(mesh: &Mesh, dir: &std::path::Path, name: &str) -> Source {
    let path = dir.join(name);
    medzone::mesh::write_stl(mesh, &path).unwrap();
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    Source::open(path.to_str().unwrap(), &opts).unwrap()
}

#[test]
fn refined_medial_axis_equals_dense_on_meshes() {
    let dir = tempfile::tempdir().unwrap();
    let coarse = mesh_source(&rotated_box(), dir.path(), "box.stl");
    let fraction = check("box mesh", &coarse, 96);
    assert!(fraction < 0.05, "twelve triangles: the refinement searched {:.1} %", 100.0 * fraction);
    // Finely tessellated: few cells have few triangles; same result anyway.
    let solid = builtin::builtin("gear", &BuiltinParams::default()).unwrap();
    let f = |p| solid.sdf(p);
    let fine = medzone::mesh::polygonize(&f, solid.bounds(), solid.bounds().size().max_element() / 60.0);
    check("gear mesh", &mesh_source(&fine, dir.path(), "gear.stl"), 96);
}

/// At a voxel whose medial tile is gone (a connector of thinning), the
/// sheet test searches its feet in the source voxel by voxel. On every
/// builtin, on `fin` with a one-voxel plate (the layers), on the rotated
/// box (whose coplanar pairs tie) and on a tessellated gear, that is the
/// whole field's sheet test at every voxel of Ω, and it holds somewhere.
#[test]
fn sheet_test_from_the_source_is_the_fields() {
    let dir = tempfile::tempdir().unwrap();
    let mut sources: Vec<(String, Source, u32)> =
        builtin::catalog().iter().map(|info| (info.name.to_string(), builtin_source(info.name, BuiltinParams::default()), 48)).collect();
    sources.push(("fin, 1-voxel plate".into(), fin_source(1.0, 100), 100));
    sources.push(("box mesh".into(), mesh_source(&rotated_box(), dir.path(), "box.stl"), 64));
    let solid = builtin::builtin("gear", &BuiltinParams::default()).unwrap();
    let f = |p| solid.sdf(p);
    let fine = medzone::mesh::polygonize(&f, solid.bounds(), solid.bounds().size().max_element() / 60.0);
    sources.push(("gear mesh".into(), mesh_source(&fine, dir.path(), "gear.stl"), 64));
    let lambda = MaMethod::DEFAULT_LAMBDA;
    for (label, source, resolution) in &sources {
        let spec = GridSpec::with_resolution(source.bounds(), *resolution, 4);
        let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
        let domain = medzone::voxelset::VoxelSet::inside_of(&tree);
        let field = medzone::medial::closest::InteriorField::compute(source, &domain, &spec);
        let test = medzone::medial::sheet::SheetTest { field: &field, lambda };
        let mut sheets = 0;
        for c in domain.iter() {
            let from_source = medzone::medial::sheet::sheet_from_source(source, &domain, &spec, lambda, true, c);
            assert_eq!(from_source, test.is_sheet(c), "{label} at {c:?}");
            sheets += from_source as usize;
        }
        assert!(sheets > 0, "{label}: no sheet voxel");
    }
}
