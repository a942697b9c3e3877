//! Stability of the medial axis under boundary noise.
//!
//! Each builtin is polygonized (cell = one voxel) and the mesh's vertices
//! are moved along their normals by up to 0.3 voxel. With the default λ,
//! the noise declared (`--noise 0.3`) and full thinning (which ends with
//! the nested-spur pruning and, with the noise declared, the erosion of the
//! rims shallower than where the rule's decision is unstable, 9ε and deeper
//! at obtuse edges: `MaMethod::rim_depth`, then the trimming of ends nested
//! within ε), the medial axis of the noisy mesh lies within 2 voxels
//! (symmetric Hausdorff distance) of the clean solid's (the builtin itself,
//! exact distances, same parameters and lattice). Without any pruning
//! (λ = 0, no declared noise, so no spur tolerance either) the noisy axis
//! grows spurious branches out to the surface: more than 2 voxels, far more
//! on most shapes. Both figures are printed (and quoted in the README,
//! whose table `MEDZONE_ALL_FIGURES=1 cargo test --test ma_stability --
//! --nocapture` prints whole). Every builtin is checked. Thinned in shards
//! of [`SMALL_SHARD`] voxels, whose seams cut every shape (DESIGN §2.2),
//! the clean solid's pruned axis must lie within 2 voxels of the one of a
//! single global order; the noisy mesh's sharded axis is measured and
//! printed only: its connectors can run along the seams (the README gives
//! the figures).

use medzone::builtin::{builtin, BuiltinParams};
use medzone::distance::SignMode;
use medzone::input::{InputOptions, Source};
use medzone::lattice::GridSpec;
use medzone::medial::points::MaPoint;
use medzone::medial::rule::MaMethod;
use medzone::medial::{self, Thinning};
use medzone::mesh;
use medzone::pipeline;
use medzone::progress::NoProgress;
use medzone::spatial::BallTree;

const RESOLUTION: u32 = 96;
/// Vertex perturbation amplitude, voxels.
const NOISE: f64 = 0.3;
/// Shards of a third of the lattice: seams through every shape, as shards
/// of 64 put them at 192³.
const SMALL_SHARD: u32 = 32;

/// The medial axis of builtin `name` on a `RESOLUTION` lattice: of the solid
/// itself (exact distances) when `noise` is `None`, else of its mesh with
/// vertices moved by up to `noise` voxels; thinned in shards of the default
/// edge.
fn medial_axis(dir: &std::path::Path, name: &str, noise: Option<f64>, ma: MaMethod) -> (Vec<MaPoint>, f64) {
    let (axes, h) = medial_axes(dir, name, noise, ma, &[None]);
    (axes.into_iter().next().unwrap(), h)
}

/// As [`medial_axis`], thinned in shards of each edge of `shards` from the
/// same marked voxels.
fn medial_axes(dir: &std::path::Path, name: &str, noise: Option<f64>, ma: MaMethod, shards: &[Option<u32>]) -> (Vec<Vec<MaPoint>>, f64) {
    let solid = builtin(name, &BuiltinParams::default()).unwrap();
    let b = solid.bounds();
    let h = b.size().max_element() / RESOLUTION as f64;
    let options = InputOptions { sign: SignMode::Auto, builtin: BuiltinParams::default(), grid: None };
    let input = match noise {
        None => format!("builtin:{name}"),
        Some(a) => {
            let f = |p| solid.sdf(p);
            let mut m = mesh::polygonize(&f, b, h);
            mesh::perturb_along_normals(&mut m, a * h, 7);
            let path = dir.join(format!("{name}_{a}.stl"));
            mesh::write_stl(&m, &path).unwrap();
            path.to_str().unwrap().to_string()
        }
    };
    let source = Source::open(&input, &options).unwrap();
    let spec = GridSpec::with_voxel_size(b, h, 4);
    let prep = pipeline::prepare(&source, spec, 3.0, ma, Thinning::Off, &pipeline::PrepareOptions::IN_MEMORY, &NoProgress).unwrap();
    assert_eq!(prep.domain_betti, builtin_betti(name), "{name} (noise {noise:?}): the voxel domain has the wrong topology");
    let marked = prep.ma.view().unwrap().to_vec();
    let depth = prep.depth.as_ref().unwrap();
    let axes = shards.iter().map(|&s| medial::thin(depth, &prep.domain, marked.clone(), Thinning::Full, ma, &prep.spec, &source, None, s).unwrap()).collect();
    (axes, h)
}

fn builtin_betti(name: &str) -> medzone::topology::Betti {
    let info = medzone::builtin::catalog().iter().find(|i| i.name == name).unwrap();
    medzone::topology::Betti { b0: info.betti[0] as u64, b1: info.betti[1] as u64, b2: info.betti[2] as u64 }
}

/// max over `from` of the distance to the nearest point of `to`, in voxels.
fn one_way(from: &[MaPoint], to: &[MaPoint], h: f64) -> f64 {
    // Zero-weight balls: max_reach = −(distance to the nearest centre).
    let tree = BallTree::new(to.iter().map(|m| m.pos(h)).collect::<Vec<_>>(), vec![0.0; to.len()]);
    from.iter().map(|m| -tree.max_reach(m.pos(h))).fold(0.0, f64::max) / h
}

/// Symmetric Hausdorff distance, in voxels.
fn hausdorff(a: &[MaPoint], b: &[MaPoint], h: f64) -> f64 {
    one_way(a, b, h).max(one_way(b, a, h))
}

/// The pruned axis may move by at most 2 voxels (Hausdorff). When
/// `spurs_without_pruning`, the unpruned one must move by more. The figures
/// nothing asserts (the default rule without the noise declared, and the
/// unpruned axis where it is not asserted) are measured and printed only
/// with `MEDZONE_ALL_FIGURES` set, as for the README's table.
fn check(name: &str, spurs_without_pruning: bool) {
    let bound = 2.0;
    let all_figures = std::env::var_os("MEDZONE_ALL_FIGURES").is_some();
    let dir = tempfile::tempdir().unwrap();
    let pruned = MaMethod::Feature { lambda: MaMethod::DEFAULT_LAMBDA, growth: MaMethod::DEFAULT_LAMBDA_GROWTH, noise: NOISE };
    let unpruned = MaMethod::Feature { lambda: 0.0, growth: 0.0, noise: 0.0 };
    let shards = [None, Some(SMALL_SHARD)];
    let (clean_axes, h) = medial_axes(dir.path(), name, None, pruned, &shards);
    let (noisy_axes, _) = medial_axes(dir.path(), name, Some(NOISE), pruned, &shards);
    let (clean, noisy) = (&clean_axes[0], &noisy_axes[0]);
    let d = hausdorff(clean, noisy, h);
    eprintln!("{name}: pruned (λ = {}, ε = {NOISE}) Hausdorff {d:.2} voxels ({} → {} points)", MaMethod::DEFAULT_LAMBDA, clean.len(), noisy.len());
    // In small shards: stable under the noise, and near the axis of one
    // global order.
    let (clean_s, noisy_s) = (&clean_axes[1], &noisy_axes[1]);
    let ds = hausdorff(clean_s, noisy_s, h);
    let seams = hausdorff(clean, clean_s, h);
    eprintln!("{name}: in shards of {SMALL_SHARD}: Hausdorff {ds:.2} voxels under the noise, {seams:.2} from one global order");
    if spurs_without_pruning || all_figures {
        let (clean0, _) = medial_axis(dir.path(), name, None, unpruned);
        let (noisy0, _) = medial_axis(dir.path(), name, Some(NOISE), unpruned);
        let d0 = hausdorff(&clean0, &noisy0, h);
        eprintln!("{name}: unpruned (λ = 0) {d0:.2} voxels ({} → {} points)", clean0.len(), noisy0.len());
        if spurs_without_pruning {
            assert!(d0 > 2.0, "{name}: the unpruned axis moved only {d0:.2} voxels: no spurious branches?");
        }
    }
    if all_figures {
        let (undeclared, _) = medial_axis(dir.path(), name, Some(NOISE), MaMethod::feature(MaMethod::DEFAULT_LAMBDA));
        let du = hausdorff(clean, &undeclared, h);
        eprintln!("{name}: noise not declared {du:.2} voxels ({} points)", undeclared.len());
    }
    assert!(d <= bound + 1e-9, "{name}: the pruned axis moved {d:.2} voxels under {NOISE}-voxel noise (bound {bound})");
    assert!(seams <= bound + 1e-9, "{name}: shards of {SMALL_SHARD} moved the axis {seams:.2} voxels from one global order");
}

#[test]
fn box_axis_is_stable_under_noise() {
    check("box", true);
}

#[test]
fn torus_axis_is_stable_under_noise() {
    check("torus", true);
}

#[test]
fn gear_axis_is_stable_under_noise() {
    check("gear", true);
}

/// The soccer ball's sheets come from obtuse edges (normals 42° apart), the
/// hard case of the noise-declared rule: their rims lie about 9 voxels deep,
/// where the decision flips (`MaMethod::rim_depth`). Without pruning
/// (λ = 0) thinning collapses the clean ball's axis to 2 voxels, and the
/// noisy one's too with this seed (seeds 1 and 3 grow 41–53-voxel axes 36–46
/// voxels away): the unpruned figure is printed, not asserted.
#[test]
fn soccer_ball_axis_is_stable_under_noise() {
    check("soccer-ball", false);
}

/// A plate whose mid-sheet lies 3.2 voxels deep: the rim erosion's floor
/// must stay under that (with 10ε it ate the sheet: 4.24 voxels).
#[test]
fn gasket_axis_is_stable_under_noise() {
    check("gasket", true);
}

#[test]
fn genus3_axis_is_stable_under_noise() {
    check("genus3", true);
}

#[test]
fn lblock_axis_is_stable_under_noise() {
    check("lblock", true);
}

#[test]
fn cylinder_axis_is_stable_under_noise() {
    check("cylinder", true);
}

#[test]
fn hollow_sphere_axis_is_stable_under_noise() {
    check("hollow-sphere", true);
}

#[test]
fn fin_axis_is_stable_under_noise() {
    check("fin", true);
}

/// The capsule's axis is a free curve (no junction), which the nested-spur
/// pruning leaves alone; under noise its end bent off towards a bump for
/// 4 voxels until ends nested within ε were trimmed. Without pruning its
/// axis does not move (the segment is all there is): not asserted.
#[test]
fn capsule_axis_is_stable_under_noise() {
    check("capsule", false);
}
