//! The kernel index of the medial axis (DESIGN §3): a k-d
//! tree over the MA points, built once per run, whose nodes carry their
//! points' box and largest and smallest DF. With a scratch folder the tree
//! and its points (in tree order, so a subtree's points are contiguous) go
//! to a file, and every piece of work maps the file on its own
//! ([`KernelIndex::view`]): a tile of the kernel search touches only the
//! nodes and points its best-first search reaches, and what it touched
//! leaves the resident set with its view. Without a folder the same bytes
//! live in memory.
//!
//! One γ's kernels ([`Kernels`]) add a radius per point (and σ for the
//! `mz_kernel` grid) and a radius bound per node, in a second file laid out
//! the same way. A node's bound is the radius of its largest DF: the rules
//! are non-decreasing in DF, and the 1-Lipschitz minorant of
//! `--regularize` never exceeds the width it starts from, so the bound holds
//! for every point below the node.
//!
//! File layout (little-endian, the layout of the `Pod` types here): a
//! 64-byte [`Header`], the nodes (44 bytes each), padding to 16 bytes, the
//! points ([`MaPoint`], 16 bytes each). A γ's file: the node bounds
//! (2 × f32 each: radius, σ), padding to 8 bytes, the radii (f64 each), then
//! σ (f64 each) when asked for.

use std::path::Path;

use glam::DVec3;
use rayon::prelude::*;

use super::{dfker, DfkerMode, SigmaRule};
use crate::geom::f32_up;
use crate::medial::points::{MaPoint, MaPoints};
use crate::spatial::{best_first, build_nodes, gauss, in_tree_order, Lattice, Node};
use crate::store::{Scratch, ScratchView, ScratchWriter, StoreError};

const MAGIC: [u8; 8] = *b"MZKINDEX";
const VERSION: u32 = 1;
/// Points per piece of work (and per view) of the passes over all points.
const CHUNK: usize = 1 << 16;

/// The index file's header.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Header {
    magic: [u8; 8],
    version: u32,
    node_bytes: u32,
    nodes: u64,
    points: u64,
    voxel_size: f64,
    max_df: f32,
    reserved: [u32; 5],
}

const HEADER_BYTES: usize = std::mem::size_of::<Header>();
const _: () = assert!(HEADER_BYTES == 64 && std::mem::size_of::<Node>() == 44 && std::mem::size_of::<MaPoint>() == 16);

fn align(n: usize, to: usize) -> usize {
    n.div_ceil(to) * to
}

/// The MA's kernel index, γ-independent; see the module doc.
pub struct KernelIndex {
    backing: Scratch,
    nodes: usize,
    points: usize,
    voxel_size: f64,
    max_df: f32,
}

impl KernelIndex {
    /// Builds the index over `points` (any order; the tree is that of a
    /// [`crate::spatial::BallTree`] over the same points in the same order), in a
    /// scratch file in `dir`, or in memory without one.
    pub fn build(points: &[MaPoint], voxel_size: f64, dir: Option<&Path>) -> Result<Self, StoreError> {
        Self::build_with(points.len(), |s, e| Ok(points[s..e].to_vec()), voxel_size, dir)
    }

    /// [`Self::build`] over the MA's points, read a chunk of `CHUNK` at a time, each
    /// chunk through a view of its own: the points' scratch file is never
    /// resident as a whole beside the copy the build makes (their voxels
    /// and DF, 16 bytes a point; 250 MiB for the soccer ball at 2048³).
    /// Fails when mapping the file, or writing the index's, does.
    pub fn build_from(points: &MaPoints, voxel_size: f64, dir: Option<&Path>) -> Result<Self, StoreError> {
        Self::build_with(points.len(), |s, e| Ok(points.view()?[s..e].to_vec()), voxel_size, dir)
    }

    /// The build over `n` points that `read(s, e)` gives in chunks.
    fn build_with(n: usize, read: impl Fn(usize, usize) -> Result<Vec<MaPoint>, StoreError>, voxel_size: f64, dir: Option<&Path>) -> Result<Self, StoreError> {
        let (mut coords, mut df) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for s in (0..n).step_by(CHUNK) {
            for m in read(s, (s + CHUNK).min(n))? {
                coords.push(m.coord);
                df.push(m.df);
            }
        }
        let lattice = Lattice::new(coords, voxel_size);
        let (nodes, order) = build_nodes(&lattice, |idx| {
            let (mut hi, mut lo) = (f32::NEG_INFINITY, f32::INFINITY);
            for &j in idx {
                hi = hi.max(df[j as usize]);
                lo = lo.min(df[j as usize]);
            }
            [hi, lo]
        });
        let max_df = df.iter().copied().fold(0.0, f32::max);
        let header = Header {
            magic: MAGIC,
            version: VERSION,
            node_bytes: std::mem::size_of::<Node>() as u32,
            nodes: nodes.len() as u64,
            points: n as u64,
            voxel_size,
            max_df,
            reserved: [0; 5],
        };
        let points_at = align(HEADER_BYTES + nodes.len() * std::mem::size_of::<Node>(), 16);
        let len = points_at + n * std::mem::size_of::<MaPoint>();
        let backing = Scratch::write(dir, "kernels", len, |w| {
            w.write_all(bytemuck::bytes_of(&header))?;
            w.write_all(bytemuck::cast_slice(&nodes))?;
            w.write_all(&[0u8; 16][..points_at - HEADER_BYTES - nodes.len() * std::mem::size_of::<Node>()])?;
            for chunk in order.chunks(CHUNK) {
                let part: Vec<MaPoint> = chunk.iter().map(|&j| MaPoint { coord: lattice.coords()[j as usize], df: df[j as usize] }).collect();
                w.write_all(bytemuck::cast_slice(&part))?;
            }
            Ok(())
        })?;
        Ok(KernelIndex { backing, nodes: nodes.len(), points: n, voxel_size, max_df })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.points == 0
    }

    /// The largest DF of the points (0 without points).
    pub fn max_df(&self) -> f32 {
        self.max_df
    }

    /// Bytes of the index's scratch file (0 in memory).
    pub fn scratch_bytes(&self) -> u64 {
        self.backing.scratch_bytes()
    }

    fn points_at(&self) -> usize {
        align(HEADER_BYTES + self.nodes * std::mem::size_of::<Node>(), 16)
    }

    /// The index mapped (or borrowed) for one piece of work.
    pub fn view(&self) -> Result<IndexView<'_>, StoreError> {
        let bytes = self.backing.view()?;
        let header: Header = bytemuck::pod_read_unaligned(&bytes[..HEADER_BYTES]);
        if header.magic != MAGIC || header.version != VERSION || header.nodes != self.nodes as u64 || header.points != self.points as u64 {
            return Err(StoreError::Corrupt { what: "kernel index header does not match".into(), path: self.backing.path(), offset: 0 });
        }
        Ok(IndexView { bytes, nodes: self.nodes, points_at: self.points_at(), points: self.points, voxel_size: self.voxel_size })
    }

    /// One γ's kernels under `rule`: radii (and σ when `rule.with_sigma`)
    /// per point and a bound per node, in a scratch file in `dir` or in
    /// memory. Computed in chunks of points, in parallel, each chunk with
    /// a view of its own.
    pub fn kernels(&self, rule: KernelRule, dir: Option<&Path>) -> Result<Kernels<'_>, StoreError> {
        let layout = GammaLayout::new(self.nodes, self.points, rule.with_sigma);
        let mut backing = Scratch::sized(dir, "gamma", layout.len)?;
        let max_radius = self.fill_gamma(&rule, layout, &backing.writer())?;
        Ok(Kernels { index: self, backing, layout, max_radius, with_sigma: rule.with_sigma })
    }

    /// Puts a γ's parts into `sink`; returns the largest radius.
    fn fill_gamma(&self, rule: &KernelRule, layout: GammaLayout, sink: &ScratchWriter<'_>) -> Result<f64, StoreError> {
        let max_df = self.max_df as f64;
        // Node bounds, from each node's largest DF.
        let node_chunks: Vec<usize> = (0..self.nodes).step_by(CHUNK).collect();
        node_chunks.par_iter().try_for_each(|&s| -> Result<(), StoreError> {
            let view = self.view()?;
            let nodes = &view.nodes()[s..(s + CHUNK).min(self.nodes)];
            let bounds: Vec<[f32; 2]> = nodes
                .iter()
                .map(|n| {
                    let w = dfker(n.bound[0] as f64, max_df, rule.gamma, rule.mode);
                    [up(rule.radius(w)), if rule.with_sigma { up(rule.sigma(w)) } else { 0.0 }]
                })
                .collect();
            sink.put(layout.bounds + s * 8, bytemuck::cast_slice(&bounds))
        })?;
        // Radii and σ, from the widths (regularized: their 1-Lipschitz
        // minorant over all points, r(m) = min_m' (w(m') + |m − m'|)).
        let point_chunks: Vec<usize> = (0..self.points).step_by(CHUNK).collect();
        point_chunks
            .par_iter()
            .map(|&s| -> Result<f64, StoreError> {
                let view = self.view()?;
                let pts = &view.points()[s..(s + CHUNK).min(self.points)];
                let widths: Vec<f64> = if rule.regularize {
                    pts.iter().map(|m| view.minorant(m.pos(self.voxel_size), rule, max_df)).collect()
                } else {
                    pts.iter().map(|m| dfker(m.df as f64, max_df, rule.gamma, rule.mode)).collect()
                };
                let radii: Vec<f64> = widths.iter().map(|&w| rule.radius(w)).collect();
                sink.put(layout.radii + s * 8, bytemuck::cast_slice(&radii))?;
                if rule.with_sigma {
                    let sigma: Vec<f64> = widths.iter().map(|&w| rule.sigma(w)).collect();
                    sink.put(layout.sigma + s * 8, bytemuck::cast_slice(&sigma))?;
                }
                Ok(radii.into_iter().fold(0.0, f64::max))
            })
            .try_reduce(|| 0.0, |a, b| Ok(a.max(b)))
    }
}

/// `x` rounded up to f32, from a hair above it: the rules are evaluated in
/// f64 per point, so the bound stays above them even where a rounding of
/// `exp` were not monotone.
fn up(x: f64) -> f32 {
    f32_up(x + x.abs() * 1e-12)
}

/// One γ's kernel rule: DFker (with `mode`), σ and R from it (with
/// `sigma_rule`, τ), the radius margin, the regularization.
#[derive(Clone, Copy, Debug)]
pub struct KernelRule {
    /// γ.
    pub gamma: f64,
    /// The DFker rule.
    pub mode: DfkerMode,
    /// How σ follows from DFker.
    pub sigma_rule: SigmaRule,
    /// Membership threshold τ.
    pub tau: f64,
    /// Ball radii are shrunk by this much (world units).
    pub margin: f64,
    /// Replace the widths by their 1-Lipschitz minorant.
    pub regularize: bool,
    /// Also keep σ per point (for [`KernelView::max_gaussian`]).
    pub with_sigma: bool,
}

impl KernelRule {
    /// The ball radius R = σ·sqrt(−2 ln τ) − margin (at least 0) of width `w`.
    pub fn radius(&self, w: f64) -> f64 {
        (self.sigma_rule.radius(w, self.tau) - self.margin).max(0.0)
    }

    /// σ of width `w`.
    pub fn sigma(&self, w: f64) -> f64 {
        self.sigma_rule.sigma(w, self.tau)
    }
}

/// Where the parts of a γ's bytes lie.
#[derive(Clone, Copy, Debug)]
struct GammaLayout {
    bounds: usize,
    radii: usize,
    sigma: usize,
    len: usize,
}

impl GammaLayout {
    fn new(nodes: usize, points: usize, with_sigma: bool) -> Self {
        let radii = align(nodes * 8, 8);
        let sigma = radii + points * 8;
        let len = if with_sigma { sigma + points * 8 } else { sigma };
        GammaLayout { bounds: 0, radii, sigma, len }
    }
}

/// The index for one piece of work.
pub struct IndexView<'a> {
    bytes: ScratchView<'a>,
    nodes: usize,
    points_at: usize,
    points: usize,
    voxel_size: f64,
}

impl IndexView<'_> {
    fn nodes(&self) -> &[Node] {
        bytemuck::cast_slice(&self.bytes[HEADER_BYTES..HEADER_BYTES + self.nodes * std::mem::size_of::<Node>()])
    }

    /// The points, in tree order.
    pub fn points(&self) -> &[MaPoint] {
        bytemuck::cast_slice(&self.bytes[self.points_at..self.points_at + self.points * std::mem::size_of::<MaPoint>()])
    }

    /// min_m' (w(m') + |p − m'|) over the points, w the raw width of `rule`.
    fn minorant(&self, p: DVec3, rule: &KernelRule, max_df: f64) -> f64 {
        let (nodes, points) = (self.nodes(), self.points());
        let w = |df: f32| dfker(df as f64, max_df, rule.gamma, rule.mode);
        // max_m' (−w' − |p − m'|); a node's bound from its smallest DF.
        let best = best_first(
            nodes,
            f64::NEG_INFINITY,
            |_, n| up(-w(n.bound[1])) as f64 - n.box_dist2(p).sqrt(),
            |j| -w(points[j].df) - (p - points[j].pos(self.voxel_size)).length(),
        );
        best.map_or(f64::INFINITY, |(v, _)| -v)
    }
}

/// One γ's kernels over a [`KernelIndex`].
pub struct Kernels<'a> {
    index: &'a KernelIndex,
    backing: Scratch,
    layout: GammaLayout,
    max_radius: f64,
    with_sigma: bool,
}

impl Kernels<'_> {
    /// The largest ball radius (0 without points).
    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    /// Number of kernels.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// True without kernels.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Bytes of this γ's scratch file (0 in memory).
    pub fn scratch_bytes(&self) -> u64 {
        self.backing.scratch_bytes()
    }

    /// The kernels mapped (or borrowed) for one piece of work: what it
    /// touches leaves the resident set with the view.
    pub fn view(&self) -> Result<KernelView<'_>, StoreError> {
        Ok(KernelView { index: self.index.view()?, gamma: self.backing.view()?, layout: self.layout, with_sigma: self.with_sigma })
    }
}

/// One γ's kernels for one piece of work; answers as a
/// [`crate::spatial::BallTree`] over the same balls does, exactly.
pub struct KernelView<'a> {
    index: IndexView<'a>,
    gamma: ScratchView<'a>,
    layout: GammaLayout,
    with_sigma: bool,
}

impl KernelView<'_> {
    fn bounds(&self) -> &[[f32; 2]] {
        bytemuck::cast_slice(&self.gamma[self.layout.bounds..self.layout.bounds + self.index.nodes * 8])
    }

    fn radii(&self) -> &[f64] {
        bytemuck::cast_slice(&self.gamma[self.layout.radii..self.layout.radii + self.index.points * 8])
    }

    fn sigma(&self) -> &[f64] {
        assert!(self.with_sigma, "σ asked of kernels built without it");
        bytemuck::cast_slice(&self.gamma[self.layout.sigma..self.layout.sigma + self.index.points * 8])
    }

    /// max_m (R_m − |p − m|), or −∞ without points. Exact.
    pub fn max_reach(&self, p: DVec3) -> f64 {
        let (nodes, points, bounds, radii, h) = (self.index.nodes(), self.index.points(), self.bounds(), self.radii(), self.index.voxel_size);
        best_first(nodes, f64::NEG_INFINITY, |i, n| bounds[i][0] as f64 - n.box_dist2(p).sqrt(), |j| radii[j] - (p - points[j].pos(h)).length())
            .map_or(f64::NEG_INFINITY, |(v, _)| v)
    }

    /// Every kernel with R_m − |p − m| ≥ `t`, as (centre, radius), in tree order.
    pub fn reaching(&self, p: DVec3, t: f64) -> Vec<(DVec3, f64)> {
        let (nodes, points, bounds, radii, h) = (self.index.nodes(), self.index.points(), self.bounds(), self.radii(), self.index.voxel_size);
        let mut out = Vec::new();
        in_tree_order(
            nodes,
            |i, n| bounds[i][0] as f64 - n.box_dist2(p).sqrt() >= t,
            |j| {
                let m = points[j].pos(h);
                if radii[j] - (p - m).length() >= t {
                    out.push((m, radii[j]));
                }
            },
        );
        out
    }

    /// max_m exp(−|p − m|² / 2σ_m²) (0 without points); kernels with σ = 0
    /// count only at their own centre. Panics without σ.
    pub fn max_gaussian(&self, p: DVec3) -> f64 {
        let (nodes, points, bounds, sigma, h) = (self.index.nodes(), self.index.points(), self.bounds(), self.sigma(), self.index.voxel_size);
        best_first(nodes, 0.0, |i, n| gauss(n.box_dist2(p), bounds[i][1] as f64), |j| gauss((p - points[j].pos(h)).length_squared(), sigma[j]))
            .map_or(0.0, |(v, _)| v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::BallTree;
    use crate::test_util::Rng;

    fn rule(regularize: bool, mode: DfkerMode) -> KernelRule {
        KernelRule { gamma: 0.6, mode, sigma_rule: SigmaRule::Thesis, tau: 0.01, margin: 1e-5, regularize, with_sigma: true }
    }

    fn cloud(n: usize, seed: u64) -> Vec<MaPoint> {
        let mut rng = Rng::new(seed);
        let mut pts: Vec<MaPoint> =
            (0..n).map(|_| MaPoint { coord: [0, 1, 2].map(|_| (rng.unit() * 40.0) as i32 - 20), df: (rng.unit() * 9.0) as f32 }).collect();
        pts.sort_by_key(|m| m.coord);
        pts.dedup_by_key(|m| m.coord);
        pts
    }

    /// The index answers as a ball tree over the same balls, in memory and
    /// from a file alike: the same maxima, the same kernels in the same
    /// order, the same Gaussian maxima; regularized widths as
    /// [`crate::zone::kernel_widths`] gives them.
    #[test]
    fn kernels_answer_as_a_ball_tree() {
        let dir = tempfile::tempdir().unwrap();
        let h = 0.25;
        for (seed, regularize, mode) in [(1, false, DfkerMode::Mixed { k: 2.0 }), (2, true, DfkerMode::Linear), (3, true, DfkerMode::Mixed { k: 3.0 })] {
            let pts = cloud(3000, seed);
            let r = rule(regularize, mode);
            let widths = crate::zone::kernel_widths(&pts, h, r.gamma, r.mode, r.regularize);
            let radii: Vec<f64> = widths.iter().map(|&w| r.radius(w)).collect();
            let sigma: Vec<f64> = widths.iter().map(|&w| r.sigma(w)).collect();
            let tree = BallTree::with_sigma(Lattice::new(pts.iter().map(|m| m.coord).collect(), h), radii.clone(), sigma);
            let expect_max = radii.iter().copied().fold(0.0, f64::max);
            for in_dir in [None, Some(dir.path())] {
                let index = KernelIndex::build(&pts, h, in_dir).unwrap();
                assert_eq!(index.scratch_bytes() > 0, in_dir.is_some());
                let kernels = index.kernels(r, in_dir).unwrap();
                assert_eq!(kernels.max_radius(), expect_max);
                let view = kernels.view().unwrap();
                let mut rng = Rng::new(seed + 10);
                for _ in 0..300 {
                    let p = DVec3::new(rng.unit() * 14.0 - 7.0, rng.unit() * 14.0 - 7.0, rng.unit() * 14.0 - 7.0);
                    assert_eq!(view.max_reach(p), tree.max_reach_brute(p), "max at {p}");
                    let t = view.max_reach(p) - 1.5;
                    assert_eq!(view.reaching(p, t), tree.reaching(p, t), "reaching at {p}");
                    assert_eq!(view.max_gaussian(p), tree.max_gaussian(p), "Gaussian at {p}");
                }
            }
        }
    }

    #[test]
    fn empty_index() {
        let dir = tempfile::tempdir().unwrap();
        for in_dir in [None, Some(dir.path())] {
            let index = KernelIndex::build(&[], 1.0, in_dir).unwrap();
            let kernels = index.kernels(rule(true, DfkerMode::Linear), in_dir).unwrap();
            let view = kernels.view().unwrap();
            assert_eq!(view.max_reach(DVec3::ZERO), f64::NEG_INFINITY);
            assert!(view.reaching(DVec3::ZERO, -1e9).is_empty());
            assert_eq!(view.max_gaussian(DVec3::ZERO), 0.0);
            assert_eq!(kernels.max_radius(), 0.0);
        }
    }
}
