//! One conformance harness: every stage gives the same result whichever
//! storage it runs with.
//!
//! [`conform`] runs a stage four times: in memory, with a spill file, then
//! with a checkpoint (kept by a first run, dropped as if the run were
//! killed after the stage, reopened by a second run that also spills),
//! and asserts the four results equal and, for a tiled stage, that the
//! second run took every tile the first kept from the checkpoint. The
//! stages: distance (a mesh and a field), medial, thinning (snapshots
//! instead of tiles), zone (its level set, set, figures and `mz_kernel`
//! fog), the `ma` grid and the fog alone (neither is resumable).

use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::Arc;

use glam::DVec3;
use medzone::builtin::BuiltinParams;
use medzone::cache::{CacheKey, StageCache};
use medzone::distance::{field_sdf, mesh_sdf, FnField, LevelSet, MeshDistance, SdfStats, SignMode};
use medzone::geom::Aabb;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial::points::MaPoint;
use medzone::medial::rule::MaMethod;
use medzone::medial::{self, Thinning};
use medzone::pipeline::{self, Prepared, ZoneConfig};
use medzone::progress::NoProgress;
use medzone::store::{Spill, StoreError, TreeData};
use medzone::testmesh::torus;
use medzone::tiles::{Snapshots, Storage, TileCheckpoint, TileKind};
use medzone::tree::{Coord, Tree};
use medzone::voxelset::VoxelSet;

/// A checkpoint that counts the tiles kept in it and taken from it.
struct Counting<'a> {
    inner: &'a dyn TileCheckpoint,
    saved: AtomicU64,
    resumed: AtomicU64,
}

impl<'a> Counting<'a> {
    fn new(inner: &'a dyn TileCheckpoint) -> Self {
        Counting { inner, saved: AtomicU64::new(0), resumed: AtomicU64::new(0) }
    }
}

impl TileCheckpoint for Counting<'_> {
    fn load(&self, kind: TileKind, tile: Coord) -> Option<Vec<u32>> {
        self.inner.load(kind, tile)
    }
    fn save(&self, kind: TileKind, tile: Coord, words: &[u32]) {
        self.saved.fetch_add(1, Relaxed);
        self.inner.save(kind, tile, words)
    }
    fn snapshots(&self) -> Option<&dyn Snapshots> {
        self.inner.snapshots()
    }
    fn note_resumed(&self, kind: TileKind) {
        self.resumed.fetch_add(1, Relaxed);
        self.inner.note_resumed(kind)
    }
    fn note_unreadable(&self) {
        self.inner.note_unreadable()
    }
    fn flush(&self) {
        self.inner.flush()
    }
}

/// Runs `stage` in memory, spilled, and resumed from a checkpoint dropped
/// after a first run and reopened (when `resumable`), and asserts the same
/// result every way. A resumed run must take from the checkpoint every
/// tile the first run kept there (`tiled`).
fn conform<T: PartialEq + Debug>(name: &str, resumable: bool, tiled: bool, stage: impl Fn(&Storage<'_>) -> T) {
    let dir = tempfile::tempdir().unwrap();
    let spill = || Arc::new(Spill::create_in(dir.path()).unwrap());
    let memory = stage(&Storage::MEMORY);
    let s = spill();
    assert_eq!(stage(&Storage::spilled(&s, None)), memory, "{name}: spilled");
    assert!(!s.is_empty(), "{name}: nothing was spilled");
    if !resumable {
        return;
    }
    let mut key = CacheKey::new();
    key.push("conformance", name);
    let cache = StageCache::new(dir.path(), key);
    let open = || cache.checkpoint().unwrap().with_snapshot_interval(std::time::Duration::ZERO);
    let first = open();
    let counted = Counting::new(&first);
    assert_eq!(stage(&Storage::resumable(Some(&counted))), memory, "{name}: with a checkpoint");
    counted.flush();
    let saved = counted.saved.load(Relaxed);
    drop(counted);
    drop(first); // as if killed once the stage had committed its tiles
    let second = open();
    let counted = Counting::new(&second);
    let s = spill();
    assert_eq!(stage(&Storage::spilled(&s, Some(&counted))), memory, "{name}: resumed");
    if tiled {
        assert!(saved > 0 && counted.resumed.load(Relaxed) == saved, "{name}: {} of {saved} tiles resumed", counted.resumed.load(Relaxed));
        assert_eq!(counted.saved.load(Relaxed), 0, "{name}: a tile computed again");
    } else {
        assert!(second.resumed_thinning(), "{name}: not resumed from a snapshot");
    }
}

/// A tree with its leaves in memory.
fn whole(t: TreeData) -> Result<Tree, StoreError> {
    t.into_memory()
}

/// A level set as compared: the tree, the figures, Ω.
fn level_set(l: LevelSet) -> (Tree, SdfStats, VoxelSet) {
    let LevelSet { tree, stats, inside } = l;
    (whole(tree).unwrap(), stats, inside)
}

fn open(spec: &str) -> Source {
    let opts = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams { alpha: 1.0, fin_thickness: 0.1 }, grid: None };
    Source::open(spec, &opts).unwrap()
}

fn config() -> ZoneConfig {
    ZoneConfig { kernel_grid: true, ..ZoneConfig::standard(MaMethod::feature(MaMethod::DEFAULT_LAMBDA)) }
}

/// The shared stages of the soccer ball at 80³ in memory: its axis crosses
/// x = 0 (two slabs of the `ma` grid) and its zone at γ = 0.25 has a cavity
/// to fill, which the spilled zone fills in spilled nodes.
fn soccer_ball() -> (Source, Prepared) {
    let source = open("builtin:soccer-ball");
    let spec = GridSpec::with_resolution(source.bounds(), 80, 4);
    let cfg = config();
    let prep = pipeline::prepare(&source, spec, 3.0, cfg.ma, cfg.thinning, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap();
    (source, prep)
}

#[test]
fn distance() {
    let mesh = torus(1.0, 0.35, 48, 24);
    let md = MeshDistance::new(&mesh.0, &mesh.1, SignMode::Auto, true);
    let spec = GridSpec::with_resolution(Aabb { min: DVec3::new(-1.4, -1.4, -0.4), max: DVec3::new(1.4, 1.4, 0.4) }, 300, 4);
    conform("mesh distance", true, true, |s| level_set(mesh_sdf(&md, &spec, 3.0, s, &NoProgress).unwrap()));
    // A ball big enough to hold whole 128³ tiles, which stay constant inside.
    let ball = FnField { f: |p: DVec3| p.length() - 0.9, lipschitz: 1.0 };
    let spec = GridSpec::with_resolution(Aabb { min: DVec3::splat(-1.0), max: DVec3::splat(1.0) }, 600, 4);
    let (tree, ..) = level_set(field_sdf(&ball, &spec, 3.0, &Storage::MEMORY, &NoProgress).unwrap());
    assert!(tree.uppers.iter().any(|u| u.values.iter().any(|v| *v < 0.0)), "no inside tile");
    conform("field distance", true, true, |s| level_set(field_sdf(&ball, &spec, 3.0, s, &NoProgress).unwrap()));
}

/// DF, the sheet test and the marked points of every Ω voxel, and the
/// thinned axis: the medial stage's tiles resumed, thinning from its
/// snapshots.
#[test]
fn medial_and_thinning() {
    let (source, prep) = soccer_ball();
    let cfg = config();
    let ls = prep.level_set.in_memory();
    let marks = |s: &Storage<'_>| medial::extract_tiled(&source, &prep.domain, &prep.spec, ls, cfg.ma, s, &NoProgress).unwrap();
    conform("medial", true, true, |s| {
        let m = marks(s);
        let depth: Vec<(Option<f32>, bool)> = prep.domain.iter().map(|c| (m.depth.get(c), m.depth.sheet(c))).collect();
        (m.marked, depth)
    });
    let thin = |s: &Storage<'_>| -> Vec<MaPoint> {
        let m = marks(&Storage { checkpoint: None, ..*s });
        let snapshots = s.checkpoint.and_then(|k| k.snapshots());
        medial::thin(&m.depth, &prep.domain, m.marked, Thinning::Full, cfg.ma, &prep.spec, &source, snapshots, None).unwrap()
    };
    conform("thinning", true, false, thin);
}

/// The zone's level set, its set and figures after the repairs, and its
/// `mz_kernel` fog; then the `ma` grid and the fog alone.
#[test]
fn zone_ma_grid_and_fog() {
    let (_, prep) = soccer_ball();
    let cfg = config();
    conform("zone", true, true, |s| {
        let z = pipeline::zone(&prep, 0.25, &cfg, s, &NoProgress).unwrap();
        assert!(z.summary.repairs.cavity_voxels > 0, "the case should exercise the repair");
        let fog = z.kernel.map(|k| whole(k).unwrap());
        let figures = (z.summary.inside_voxels, z.summary.betti, z.summary.repairs.cavity_voxels, z.summary.mesh);
        (whole(z.level_set).unwrap(), fog, z.set, format!("{figures:?}"))
    });
    let ma = prep.ma.view().unwrap();
    assert!(ma.first().unwrap().coord[0] < 0 && ma.last().unwrap().coord[0] >= 0, "one slab");
    conform("ma grid", false, true, |s| {
        let t = whole(pipeline::ma_tree(&prep, s.spill).unwrap()).unwrap();
        assert!(t.lowers().count() > 2 && t.active_voxel_count() == prep.ma.len() as u64);
        t
    });
    let balls = pipeline::kernels(&prep, 0.25, &cfg).unwrap();
    conform("kernel fog", false, true, |s| whole(pipeline::kernel_fog(&balls, &prep, s.spill).unwrap()).unwrap());
}
