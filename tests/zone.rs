//! The medial-zone family end to end (DESIGN §5): containment, topology,
//! double convergence, and exactness of the indexed kernel search against
//! brute force. Builtins at 96³ and a mesh through the mesh path.

use medzone::builtin::{self, BuiltinParams};
use medzone::distance::SignMode;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial;
use medzone::medial::rule::MaMethod;
use medzone::mesh;
use medzone::pipeline::{self, Prepared, ZoneConfig};
use medzone::progress::NoProgress;
use medzone::tiles::Storage;
use medzone::voxelset::VoxelSet;
use medzone::zone;

const GAMMAS: [f64; 6] = [0.1, 0.3, 0.5, 0.7, 0.9, 1.0];

fn config() -> ZoneConfig {
    ZoneConfig::standard(MaMethod::feature(MaMethod::DEFAULT_LAMBDA))
}

fn open(spec: &str) -> Source {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams { alpha: 1.0, fin_thickness: 0.1 }, grid: None };
    Source::open(spec, &opts).unwrap()
}

fn prepare(source: &Source, resolution: u32, ma: MaMethod) -> Prepared {
    let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
    pipeline::prepare(source, spec, 3.0, ma, config().thinning, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap()
}

/// Voxels of Ω at depth ≥ `depth` voxels (exact DF).
fn deep(source: &Source, prep: &Prepared, depth: f64) -> VoxelSet {
    let h = prep.spec.voxel_size;
    prep.domain.iter().filter(|c| medial::closest::exact_df(source, &prep.spec, *c) as f64 >= depth * h).collect()
}

/// The family checks of DESIGN §5 on one prepared solid.
fn check_family(name: &str, source: &Source, prep: &Prepared) {
    assert!(!prep.ma.is_empty(), "{name}: empty medial axis");
    assert_eq!(medzone::topology::betti(&prep.ma_set), prep.domain_betti, "{name}: Betti of the thinned MA");
    let cfg = config();
    let mut last = 0;
    for g in GAMMAS {
        let z = pipeline::zone(prep, g, &cfg, &Storage::MEMORY, &NoProgress).unwrap();
        let s = &z.summary;
        assert_eq!(s.ma_outside_mz, 0, "{name} γ {g}: MA voxels outside the zone");
        assert_eq!(s.mz_outside_domain, 0, "{name} γ {g}: zone voxels outside Ω");
        assert_eq!(s.betti, prep.domain_betti, "{name} γ {g}: Betti of the zone differs from Ω's");
        assert!(s.inside_voxels >= last, "{name} γ {g}: volume decreased");
        last = s.inside_voxels;
        // The zone is the union of balls (the indexed search, equal to brute
        // force below) and exactly the voxels the repairs added: every other
        // voxel is in or out as the balls say.
        let balls = pipeline::kernels(prep, g, &cfg).unwrap();
        let (union, _) = zone::zone_level_set(&balls, &prep.spec, prep.half_width, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
        let union = VoxelSet::inside_of(&union);
        assert!(union.difference(&z.set).is_empty(), "{name} γ {g}: a voxel of the union of balls left the zone");
        assert_eq!(z.set.difference(&union).len(), s.repairs.voxels(), "{name} γ {g}: voxels beyond the balls but the repairs'");
        // As written, the zone's voxels are exactly those below 0, none at 0.
        let medzone::store::TreeData::Memory(tree) = &z.level_set else { panic!("a zone in memory") };
        assert_eq!(VoxelSet::inside_of(tree), z.set, "{name} γ {g}");
        let mut zeros = 0;
        tree.for_each_active(|_, _, v| zeros += (v == 0.0) as u64);
        assert_eq!(zeros, 0, "{name} γ {g}: inside voxels written as ±0");
        if g == 1.0 {
            let missing = deep(source, prep, 2.0).difference(&z.set).len();
            assert_eq!(missing, 0, "{name}: {missing} voxels of depth ≥ 2 outside the zone at γ = 1");
        }
    }
}

#[test]
fn every_builtin_family() {
    for b in builtin::catalog() {
        let source = open(&format!("builtin:{}", b.name));
        let prep = prepare(&source, 96, config().ma);
        assert_eq!([prep.domain_betti.b0, prep.domain_betti.b1, prep.domain_betti.b2], b.betti.map(u64::from), "{}: Betti numbers of Ω", b.name);
        check_family(b.name, &source, &prep);
    }
}

#[test]
fn mesh_fixture_family() {
    // builtin:gear through the mesh path: polygonized, written, read back.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gear.stl");
    let gear = builtin::builtin("gear", &BuiltinParams::default()).unwrap();
    let b = gear.bounds();
    let f = |p| gear.sdf(p);
    mesh::write_stl(&mesh::polygonize(&f, b, b.size().max_element() / 160.0), &path).unwrap();
    let source = open(path.to_str().unwrap());
    let prep = prepare(&source, 96, config().ma);
    assert_eq!((prep.domain_betti.b0, prep.domain_betti.b1, prep.domain_betti.b2), (1, 1, 0));
    check_family("gear mesh", &source, &prep);
}

#[test]
fn volume_ratio_grows_with_resolution() {
    for name in ["soccer-ball", "box"] {
        let source = open(&format!("builtin:{name}"));
        let ratio = |n| pipeline::zone(&prepare(&source, n, config().ma), 1.0, &config(), &Storage::MEMORY, &NoProgress).unwrap().summary.volume_ratio;
        let (a, b) = (ratio(48), ratio(96));
        assert!(b > a && b < 1.0 + 1e-12, "{name}: MZ/Ω {a} at 48³, {b} at 96³");
    }
}

/// The indexed zone equals a brute-force max over all kernels, voxel for
/// voxel, over the whole domain box.
fn check_exact(name: &str, prep: &Prepared, gamma: f64) {
    let cfg = config();
    let balls = pipeline::kernels(prep, gamma, &cfg).unwrap();
    let (tree, _) = zone::zone_level_set(&balls, &prep.spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    let indexed = VoxelSet::inside_of(&tree);
    let (radii, _) = pipeline::kernel_radii(prep, gamma, &cfg).unwrap();
    let ma = prep.ma.view().unwrap();
    let (lo, hi) = (prep.spec.min, prep.spec.max);
    let mut brute = VoxelSet::new();
    for x in lo[0]..=hi[0] {
        for y in lo[1]..=hi[1] {
            for z in lo[2]..=hi[2] {
                let p = prep.spec.world([x, y, z]);
                if ma.iter().zip(&radii).any(|(m, r)| (p - m.pos(prep.spec.voxel_size)).length() <= *r) {
                    brute.insert([x, y, z]);
                }
            }
        }
    }
    assert!(!brute.is_empty());
    assert_eq!(indexed, brute, "{name} γ {gamma}: indexed search differs from brute force");
}

#[test]
fn indexed_search_equals_brute_force() {
    for b in builtin::catalog() {
        let source = open(&format!("builtin:{}", b.name));
        let prep = prepare(&source, 40, config().ma);
        for g in [0.3, 1.0] {
            check_exact(b.name, &prep, g);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("torus.stl");
    let (v, t) = medzone::testmesh::torus(1.0, 0.35, 64, 32);
    mesh::write_stl(&mesh::Mesh { vertices: v, triangles: t }, &path).unwrap();
    let prep = prepare(&open(path.to_str().unwrap()), 40, config().ma);
    check_exact("torus mesh", &prep, 0.6);
}

#[test]
fn zone_shrinks_to_the_medial_axis() {
    let source = open("builtin:box");
    let prep = prepare(&source, 64, config().ma);
    let balls = pipeline::kernels(&prep, 0.0, &config()).unwrap();
    let (tree, _) = zone::zone_level_set(&balls, &prep.spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    assert_eq!(VoxelSet::inside_of(&tree), prep.ma_set, "γ = 0 must give exactly the MA voxels");
}

#[test]
fn laplacian_mode_runs() {
    // The thesis' rule is allowed to break topology; it must run and report.
    let source = open("builtin:torus");
    let prep = prepare(&source, 64, MaMethod::Laplacian { threshold: MaMethod::DEFAULT_LAPLACIAN_THRESHOLD });
    assert!(!prep.ma.is_empty());
    let z = pipeline::zone(&prep, 0.5, &config(), &Storage::MEMORY, &NoProgress).unwrap();
    assert_eq!(z.summary.mz_outside_domain, 0);
}

#[test]
fn spilled_zone_equals_the_zone_in_memory() {
    // The kernel search writes each lower node's leaves to disk as it is
    // done; the cavity repair then edits spilled nodes. Same set, same
    // figures, same tree as the zone computed in memory. (The soccer ball
    // at 80³ and γ = 0.25 has a one-off cavity to fill.) The spilled run
    // also maps its kernel index and its γ's kernels from scratch files,
    // tile by tile; the `mz_kernel` grid comes out the same too.
    let source = open("builtin:soccer-ball");
    let mut prep = prepare(&source, 80, config().ma);
    let cfg = ZoneConfig { kernel_grid: true, ..config() };
    let mem = pipeline::zone(&prep, 0.25, &cfg, &Storage::MEMORY, &NoProgress).unwrap();
    let dir = tempfile::tempdir().unwrap();
    prep.kernel_index = medzone::zone::KernelIndex::build(&prep.ma.view().unwrap(), prep.spec.voxel_size, Some(dir.path())).unwrap().into();
    prep.scratch = Some(dir.path().to_path_buf());
    assert!(prep.kernel_index().unwrap().scratch_bytes() > 16 * prep.ma.len() as u64);
    let spill = std::sync::Arc::new(medzone::store::Spill::create_in(dir.path()).unwrap());
    let disk = pipeline::zone(&prep, 0.25, &cfg, &Storage::spilled(&spill, None), &NoProgress).unwrap();
    assert!(mem.summary.repairs.cavity_voxels > 0, "the case should exercise the repair");
    assert_eq!(disk.set, mem.set);
    let (Some(medzone::store::TreeData::Memory(fog_mem)), Some(medzone::store::TreeData::Spilled(fog_disk))) = (&mem.kernel, &disk.kernel) else {
        panic!("expected the fog in memory, then spilled")
    };
    let fog_disk = &fog_disk.to_tree().unwrap();
    fog_disk.validate().unwrap();
    assert_eq!(fog_disk.uppers, fog_mem.uppers);
    assert!(fog_mem.active_voxel_count() > 0 && fog_mem.active_voxel_count() == fog_disk.active_voxel_count());
    for (p, q) in fog_mem.leaves().zip(fog_disk.leaves()) {
        assert!(p.origin == q.origin && p.active == q.active && p.values[..] == q.values[..], "fog leaf {:?} differs", p.origin);
    }
    assert_eq!(
        (disk.summary.inside_voxels, disk.summary.repairs.cavity_voxels, disk.summary.betti),
        (mem.summary.inside_voxels, mem.summary.repairs.cavity_voxels, mem.summary.betti)
    );
    let (medzone::store::TreeData::Memory(a), medzone::store::TreeData::Spilled(b)) = (&mem.level_set, &disk.level_set) else {
        panic!("expected one zone in memory and one spilled")
    };
    let b = b.to_tree().unwrap();
    b.validate().unwrap();
    assert_eq!((a.uppers.len(), a.leaf_count(), a.active_voxel_count()), (b.uppers.len(), b.leaf_count(), b.active_voxel_count()));
    for (p, q) in a.leaves().zip(b.leaves()) {
        assert!(p.origin == q.origin && p.active == q.active && p.values[..] == q.values[..], "leaf {:?} differs", p.origin);
    }
    for (p, q) in a.lowers().zip(b.lowers()) {
        assert!(p.values[..] == q.values[..] && p.value_mask == q.value_mask && p.child_mask == q.child_mask);
    }
}

#[test]
fn spilled_shared_stages_equal_the_ones_in_memory() {
    // With a scratch folder DF, the level set's leaves and the marked
    // points (parked while thinning runs) go through scratch files.
    for (name, n) in [("builtin:soccer-ball", 80), ("builtin:torus", 96)] {
        let source = open(name);
        let spec = GridSpec::with_resolution(source.bounds(), n, 4);
        let a = pipeline::prepare(&source, spec, 3.0, config().ma, config().thinning, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let b = pipeline::prepare(
            &source,
            spec,
            3.0,
            config().ma,
            config().thinning,
            &pipeline::PrepareOptions { scratch: Some(dir.path()), ..pipeline::PrepareOptions::IN_MEMORY },
            &NoProgress,
        )
        .unwrap();
        assert!(b.depth_scratch_bytes > 0, "{name}: nothing went to the scratch file");
        assert!(!a.ma.is_empty() && a.ma.len() < a.marked_voxels, "{name}: thinning removed nothing");
        assert!(b.ma.scratch_bytes() == 16 * b.ma.len() as u64 && a.ma.scratch_bytes() == 0, "{name}: the MA points not in a scratch file");
        let (ma_a, ma_b) = (a.ma.view().unwrap(), b.ma.view().unwrap());
        assert_eq!((&ma_b[..], b.marked_voxels, b.domain_betti), (&ma_a[..], a.marked_voxels, a.domain_betti), "{name}");
    }
}
