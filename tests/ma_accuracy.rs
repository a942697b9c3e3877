//! Accuracy of the extracted medial axis against the known medial axes of
//! the analytic built-ins (`medzone::reference`): MA voxels within one voxel
//! of the true MA, and true-MA samples within 1.5 voxels of an MA voxel
//! except where λ-pruning removes the MA by design (see `reference`).
//!
//! Each shape is prepared once per resolution (distance, interior field and
//! the feature rule's marked voxels, λ = `MaMethod::DEFAULT_LAMBDA`); the
//! `Off`, `Anchored` and `Full` thinnings are applied to that same marked
//! set. Assertions are on `Thinning::Full` (the mode that gives a thin MA:
//! `Off` and `Anchored` leave the tube of radius ≈ ρ/λ around curve-like axes
//! that DESIGN §2.2 describes, so their within-one-voxel figure is far below
//! 1 on the cylinder, torus and capsule). The table printed to stderr (run
//! with `--nocapture`) gives per mode: MA voxels, the within-one-voxel and
//! covered fractions, the largest distances both ways (voxels), and the
//! MZ/Ω volume ratio at γ = 0.1 (mixed DFker, k = 2, τ = 0.01, exact σ).
//! The thinning modes also run in shards of [`SMALL_SHARD`] voxels, which
//! put seams through every shape (DESIGN §2.2), and must meet the same
//! figures.

use std::time::Instant;

use medzone::builtin::BuiltinParams;
use medzone::distance::SignMode;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial::rule::MaMethod;
use medzone::medial::{self, Thinning};
use medzone::pipeline::{self, ZoneConfig};
use medzone::progress::NoProgress;
use medzone::reference::{self, MaAccuracy};
use medzone::tiles::Storage;
use medzone::zone::{DfkerMode, SigmaRule};

const LAMBDA: f64 = MaMethod::DEFAULT_LAMBDA;
const GAMMA: f64 = 0.1;
const RESOLUTIONS: [u32; 2] = [96, 192];
const MODES: [Thinning; 3] = [Thinning::Off, Thinning::Anchored, Thinning::Full];
/// Shards small enough for seams through every shape at both resolutions.
const SMALL_SHARD: u32 = 64;
const SHARDS: [Option<u32>; 2] = [None, Some(SMALL_SHARD)];

fn config(thinning: Thinning) -> ZoneConfig {
    ZoneConfig {
        ma: MaMethod::feature(LAMBDA),
        thinning,
        dfker: DfkerMode::Mixed { k: 2.0 },
        tau: 0.01,
        sigma_rule: SigmaRule::Exact,
        regularize: false,
        kernel_grid: false,
    }
}

/// Figures of one (shape, resolution, thinning mode).
struct Row {
    thinning: Thinning,
    shard: Option<u32>,
    acc: MaAccuracy,
    volume_ratio: f64,
}

/// Prepares `name` at `resolution` and measures every thinning mode.
fn measure(name: &str, resolution: u32) -> Vec<Row> {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    let source = Source::open(&format!("builtin:{name}"), &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
    let h = spec.voxel_size;
    let mut prep = pipeline::prepare(&source, spec, 3.0, config(Thinning::Off).ma, Thinning::Off, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap();
    let marked = prep.ma.view().unwrap().to_vec();
    let mut rows: Vec<Row> = Vec::new();
    let runs = SHARDS.iter().flat_map(|&s| MODES.iter().filter(move |&&m| s == SHARDS[0] || m != Thinning::Off).map(move |&m| (m, s)));
    for (thinning, shard) in runs {
        let ma = medial::thin(prep.depth.as_ref().unwrap(), &prep.domain, marked.clone(), thinning, config(thinning).ma, &prep.spec, &source, None, shard)
            .expect("in-memory thinning does no I/O");
        let same = ma[..] == prep.ma.view().unwrap()[..];
        prep.ma_set = medial::points::voxel_set(&ma);
        prep.ma = ma.into();
        let acc = reference::accuracy(name, || prep.ma_positions(), h, LAMBDA).unwrap().unwrap();
        // The zone depends on the MA only: reuse it when thinning changed nothing.
        let volume_ratio = match rows.last() {
            Some(last) if same => last.volume_ratio,
            _ => pipeline::zone(&prep, GAMMA, &config(thinning), &Storage::MEMORY, &NoProgress).unwrap().summary.volume_ratio,
        };
        rows.push(Row { thinning, shard, acc, volume_ratio });
    }
    rows
}

/// Measures `name` at every resolution, prints its table rows, and returns
/// the `Full` figures per resolution and shard edge.
fn run(name: &str) -> Vec<(u32, Option<u32>, MaAccuracy)> {
    let mut table = String::new();
    let mut full = Vec::new();
    for resolution in RESOLUTIONS {
        let t = Instant::now();
        let rows = measure(name, resolution);
        let secs = t.elapsed().as_secs_f64();
        for r in rows {
            let a = &r.acc;
            table += &format!(
                "{name:<14} {resolution:>4} {:>5} {:<9} {:>8} {:>8.4} {:>8.4} {:>8.2} {:>8.2} {:>10.4}   {} considered, {} pruned; {secs:.1} s\n",
                r.shard.map_or("-".to_string(), |s| s.to_string()),
                r.thinning.name(),
                a.ma_voxels,
                a.within_one_voxel,
                a.covered,
                a.max_distance,
                a.max_gap,
                r.volume_ratio,
                a.samples_considered,
                a.samples_pruned,
            );
            if r.thinning == Thinning::Full {
                full.push((resolution, r.shard, r.acc));
            }
        }
    }
    eprint!("shape           res shard thinning    MA vox   within  covered  maxdist   maxgap  MZ/Ω γ=0.1   true-MA samples\n{table}");
    full
}

/// The figures every shape meets (the 99 %), and the strict ones.
fn check(name: &str, a: &MaAccuracy, resolution: u32, shard: Option<u32>, strict: bool) {
    let at = format!("{name} at {resolution}³ in shards of {shard:?}: {a:?}");
    assert!(a.ma_voxels > 0, "{at}");
    assert!(a.samples_considered > 0, "{at}");
    assert!(a.within_one_voxel >= 0.99, "{at}");
    assert!(a.covered >= 0.99, "{at}");
    if strict {
        assert_eq!(a.within_one_voxel, 1.0, "{at}");
        assert_eq!(a.covered, 1.0, "{at}");
    }
}

#[test]
fn box_ma_is_accurate() {
    for (res, shard, a) in run("box") {
        check("box", &a, res, shard, true);
        assert!(a.samples_pruned > 0);
    }
}

/// Not strict: `Full` thinning leaves a few voxels off the lower cone (and
/// the matching cone samples uncovered) near where it meets the axis, and
/// erodes each cone's rim by about a voxel just past the λ-pruned band;
/// the nested-spur pruning then removes 16 voxels at 96³ whose balls lie
/// inside the other medial balls (they add nothing to the shape).
/// Measured: within one voxel 1.0000 at 96³ and 0.9948 at 192³ (70 voxels,
/// at most 1.64 voxels off, all of them marked by the feature rule);
/// covered 0.9953 and 0.9997 (largest gap 2.07 and 1.68 voxels; without
/// the spur pruning 0.9993 at 96³, gap 1.63). `Anchored` covers
/// everything but keeps the thick tube around the axis (within one voxel
/// 0.18 and 0.09), so it is no alternative. Asserted: the 99 % figures,
/// coverage ≥ 99.5 %, no MA voxel farther than 2 voxels from the true MA
/// and no considered sample farther than 2.1 voxels from an MA voxel.
#[test]
fn cylinder_ma_is_accurate() {
    for (res, shard, a) in run("cylinder") {
        check("cylinder", &a, res, shard, false);
        assert!(a.covered >= 0.995, "cylinder at {res}³: {a:?}");
        assert!(a.max_distance <= 2.0 && a.max_gap <= 2.1, "cylinder at {res}³: {a:?}");
        assert!(a.samples_pruned > 0);
    }
}

#[test]
fn torus_ma_is_accurate() {
    for (res, shard, a) in run("torus") {
        check("torus", &a, res, shard, true);
        assert_eq!(a.samples_pruned, 0);
    }
}

#[test]
fn hollow_sphere_ma_is_accurate() {
    for (res, shard, a) in run("hollow-sphere") {
        check("hollow-sphere", &a, res, shard, true);
        assert_eq!(a.samples_pruned, 0);
    }
}

#[test]
fn capsule_ma_is_accurate() {
    for (res, shard, a) in run("capsule") {
        check("capsule", &a, res, shard, true);
        assert_eq!(a.samples_pruned, 0);
    }
}

/// Prepares `builtin:name` at `resolution` with the default feature rule
/// and `thinning`.
fn prepared(name: &str, resolution: u32, thinning: Thinning) -> pipeline::Prepared {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    let source = Source::open(&format!("builtin:{name}"), &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
    pipeline::prepare(&source, spec, 3.0, config(thinning).ma, thinning, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap()
}

/// The curve-like axis stays thin at high resolution. With a constant λ
/// the feature rule marked a tube of radius ≈ r/λ around the core circle
/// (3.1 M voxels at 512³) and the thinning froze ribbons of it into
/// patches: 90.7 % within one voxel at 512³, 0.9 % at 1024³. The pruning
/// length growing with depth and the sheet test fixed both (1024³ is
/// measured in the README: 100 %).
#[test]
fn torus_ma_stays_thin_at_512() {
    let prep = prepared("torus", 512, Thinning::Full);
    let acc = reference::accuracy("torus", || prep.ma_positions(), prep.spec.voxel_size, LAMBDA).unwrap().unwrap();
    eprintln!("torus at 512³: {} marked, {acc:?}", prep.marked_voxels);
    check("torus", &acc, 512, None, true);
    assert!(prep.marked_voxels < 100_000, "{} marked", prep.marked_voxels);
}

/// The sheet test that decides where thinning may freeze surface points:
/// true on the box's mid-plane (feet on the top and bottom faces), false
/// on the capsule's axis (feet all around) and away from the axis.
#[test]
fn sheet_test_tells_sheets_from_tubes() {
    let boxed = field("box", 96);
    let sheets = medial::sheet::SheetTest { field: &boxed, lambda: LAMBDA };
    assert!(sheets.is_sheet([0, 0, 0]) && sheets.is_sheet([10, 5, 0]));
    assert!(!sheets.is_sheet([0, 0, 8]), "off the MA: one cluster of feet");
    let capsule = field("capsule", 96);
    let tubes = medial::sheet::SheetTest { field: &capsule, lambda: LAMBDA };
    for z in [-20, 0, 20] {
        assert!(!tubes.is_sheet([0, 0, z]) && !tubes.is_sheet([1, 0, z]), "capsule axis at z = {z}");
    }
}

/// The whole interior field of `builtin:name` at `resolution`.
fn field(name: &str, resolution: u32) -> medial::closest::InteriorField {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    let source = Source::open(&format!("builtin:{name}"), &opts).unwrap();
    let spec = GridSpec::with_resolution(source.bounds(), resolution, 4);
    let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
    medial::closest::InteriorField::compute(&source, &medzone::voxelset::VoxelSet::inside_of(&tree), &spec)
}

/// The tiled medial stage (64³ tiles, one-voxel halo, closest points
/// dropped per tile) gives exactly what the whole interior field gives:
/// the marked voxels of both rules, DF of every Ω voxel and the sheet
/// test, on shapes spanning several tiles and on a mesh.
#[test]
fn tiled_medial_stage_matches_the_whole_field() {
    let dir = tempfile::tempdir().unwrap();
    let stl = dir.path().join("gear.stl");
    let solid = medzone::builtin::builtin("gear", &BuiltinParams::default()).unwrap();
    let f = |p| solid.sdf(p);
    let m = medzone::mesh::polygonize(&f, solid.bounds(), solid.bounds().size().max_element() / 80.0);
    medzone::mesh::write_stl(&m, &stl).unwrap();
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    for (input, res) in [("builtin:soccer-ball", 150), ("builtin:torus", 140), (stl.to_str().unwrap(), 100)] {
        let source = Source::open(input, &opts).unwrap();
        let spec = GridSpec::with_resolution(source.bounds(), res, 4);
        let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap().into_memory().unwrap();
        let domain = medzone::voxelset::VoxelSet::inside_of(&tree);
        let whole = medial::closest::InteriorField::compute(&source, &domain, &spec);
        for method in [MaMethod::feature(LAMBDA), MaMethod::Laplacian { threshold: MaMethod::DEFAULT_LAPLACIAN_THRESHOLD }] {
            let tiled = medial::extract_tiled(&source, &domain, &spec, Some(&tree), method, &Storage::MEMORY, &NoProgress).unwrap();
            assert_eq!(tiled.marked, medial::extract(&whole, &tree, method), "{input}: {method:?}");
            if let MaMethod::Feature { lambda, .. } = method {
                // The tiles take the sheet test at the marked voxels only.
                let marked = medial::points::voxel_set(&tiled.marked);
                let sheets = medial::sheet::SheetTest { field: &whole, lambda }.sheet_set(&marked);
                assert!(!sheets.is_empty());
                for c in domain.iter() {
                    assert_eq!(tiled.depth.sheet(c), sheets.contains(c), "{input} at {c:?}: sheet test");
                }
            }
            // DF and the marked points written to a scratch file tile by
            // tile read back the same.
            let dir = tempfile::tempdir().unwrap();
            let spill = std::sync::Arc::new(medzone::store::Spill::create_in(dir.path()).unwrap());
            let spilled = medial::extract_tiled(&source, &domain, &spec, Some(&tree), method, &Storage::spilled(&spill, None), &NoProgress).unwrap();
            assert!(spilled.depth.blocks().is_none() && !spill.is_empty());
            assert_eq!(&spilled.marked, &tiled.marked, "{input}: spilled marks");
            for c in domain.iter() {
                assert_eq!(spilled.depth.get(c), tiled.depth.get(c), "{input} at {c:?}: spilled DF");
                assert_eq!(spilled.depth.sheet(c), tiled.depth.sheet(c), "{input} at {c:?}: spilled sheet test");
            }
            assert!(spilled.depth.take_error().is_none());
            // The sheet test runs at the rule's λ, one voxel for the Laplacian.
            let lambda = match method {
                MaMethod::Feature { lambda, .. } => lambda,
                MaMethod::Laplacian { .. } => 1.0,
            };
            let whole_depth = medial::depth::DepthField::from_field(&whole, lambda, &medial::points::voxel_set(&tiled.marked));
            assert!(tiled.depth.blocks() == whole_depth.blocks(), "{input}: DF blocks differ");
            for c in domain.iter() {
                let (exact, approx) = (whole.get(c).unwrap().0, tiled.depth.get(c).unwrap());
                assert!((exact - approx).abs() <= 0.5 / 48.0 * spec.voxel_size as f32 * 1.0001, "{input} at {c:?}: {exact} vs {approx}");
            }
        }
    }
}
