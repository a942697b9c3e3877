//! Stage: medial axis (MA).
//!
//! First the interior field: for every voxel of the domain Ω (the voxels
//! where the level set is negative) its distance to the boundary
//! DF = −sdf > 0 and its closest boundary point c(p). Then one of two
//! extraction rules (DESIGN §2.2). The pipeline runs both per 64³ tile
//! with a one-voxel halo ([`extract_tiled`]) and keeps only DF (4 bytes per
//! voxel) for thinning; [`InteriorField`] holds the whole field for tests
//! and benchmarks, and gives the same results.
//!
//! - **feature** (default): p is medial when a face neighbour q ∈ Ω has
//!   closest points farther apart than the pruning length,
//!   |c(p) − c(q)| > λ·h (the λ-medial-axis idea of Chazal & Lieutier,
//!   2005), keeping of the two the voxel nearer the bisector of c(p) and
//!   c(q), i.e. the one with the smaller | |x − c(p)| − |x − c(q)| |.
//!   The length grows with depth: λ·max(1, g·DF(p)/h)·h (growth g, default
//!   1/8 per voxel). A constant λ marks a tube of radius ≈ r/λ voxels around
//!   a curve-like axis of a tube of radius r (neighbours' feet part by
//!   ≈ r·h/ρ at distance ρ from the axis), which grows with the resolution
//!   and defeats thinning at 1024³; with the growth the tube's radius stays
//!   below 1/(g·λ) voxels. A bisector sheet of two faces whose normals
//!   differ by φ parts feet by 2·sin(φ/2)·DF, so deeper than 1/g voxels the
//!   growth also drops the sheets of edges flatter than φ = 2·asin(g·λ/2)
//!   (14° at the defaults), as the θ-medial axis does (Foskey, Lin &
//!   Manocha 2003).
//!   With a declared boundary noise ε (voxels, default 0) the length is at
//!   least 4·√(ε·DF(p))·h: on a surface moved by up to ε along its normal,
//!   a point at depth d can see its closest point anywhere within
//!   2·√(ε·d) of the clean one (a foot at lateral offset ρ is farther by
//!   ρ²/2d and can win only while that is ≤ 2ε), so two neighbours' feet can
//!   jump by up to 4·√(ε·d) without any ridge between them.
//! - **laplacian** (the thesis' rule, kept for comparison): the 7-point
//!   Laplacian l = (Σ₆ DF(q) − 6·DF(p)) / h is below a threshold.
//!
//! MA points are voxel centres carrying DF sampled there, in ascending
//! voxel order.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use glam::DVec3;
use rayon::prelude::*;

use crate::lattice::{lattice_point, GridSpec};
use crate::store::{Spill, StoreError};
use crate::tiles::{resume_or_compute, Snapshots, TileCheckpoint, TileKind};
use crate::tree::{leaf_offset, BitMask, Coord, Tree, LEAF_DIM, LEAF_VOXELS};
use crate::voxelset::VoxelSet;

/// Anything that gives the distance to the boundary and the closest
/// boundary point at interior points: meshes (exact, through the BVH) and
/// builtin solids.
pub trait ClosestPoint: Sync {
    /// Distance to the boundary and closest boundary point at `p`, a point
    /// of Ω. `bound` is an upper bound of that distance the caller knows
    /// (for pruning); implementations may ignore it.
    fn interior_closest(&self, p: DVec3, bound: f64) -> (f64, DVec3);

    /// Whether [`cell_features`](Self::cell_features) can ever succeed
    /// (the default: no, and every voxel is searched).
    fn refines(&self) -> bool {
        false
    }

    /// The coarse step of the medial stage's refinement: the features
    /// (triangles, pieces) among which the closest one lies at every point
    /// within `radius` of `centre`, into `out`, when there are at most
    /// `limit`; `false` when there are more or the source cannot tell (the
    /// default). The cell is then refined.
    fn cell_features(&self, centre: DVec3, radius: f64, limit: usize, out: &mut CellFeatures) -> bool {
        let _ = (centre, radius, limit, out);
        false
    }

    /// [`interior_closest`](Self::interior_closest) at `p` from `cell`'s
    /// features alone, as [`cell_features`](Self::cell_features) gave them
    /// for a ball holding `p`: equal to it bit for bit.
    fn closest_among(&self, p: DVec3, cell: &CellFeatures) -> (f64, DVec3) {
        let _ = cell;
        self.interior_closest(p, f64::INFINITY)
    }
}

/// A coarse cell's candidate features, as [`ClosestPoint::cell_features`]
/// finds them.
#[derive(Clone, Debug, Default)]
pub struct CellFeatures {
    /// The centre of the cell's ball.
    pub centre: DVec3,
    /// The features, in the order they are tried.
    pub ids: Vec<u32>,
    /// Each feature's distance from `centre`, ascending, when the source
    /// orders them so: a point `x` then stops once `near − |x − centre|`
    /// exceeds the best distance it has. Empty: every feature is tried.
    pub near: Vec<f64>,
}

/// A source searched at every voxel: the dense computation that the
/// medial stage's refinement must equal (`--no-refine`).
pub struct Dense<'a>(pub &'a dyn ClosestPoint);

impl ClosestPoint for Dense<'_> {
    fn interior_closest(&self, p: DVec3, bound: f64) -> (f64, DVec3) {
        self.0.interior_closest(p, bound)
    }
}

/// How much of the medial stage's interior the refinement searched.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Refinement {
    /// Voxels whose closest point was needed (Ω in each computed tile and
    /// its halo): what a dense run searches.
    pub voxels: u64,
    /// Full closest-feature searches made: one per coarse cell tested, and
    /// one per voxel of the cells that were refined.
    pub searches: u64,
    /// Cells tested, 8³ and 4³.
    pub cells: u64,
    /// Cells evaluated through their few features without a search.
    pub coherent_cells: u64,
}

impl std::ops::AddAssign for Refinement {
    fn add_assign(&mut self, o: Self) {
        self.voxels += o.voxels;
        self.searches += o.searches;
        self.cells += o.cells;
        self.coherent_cells += o.coherent_cells;
    }
}

/// When a tile's coarse cells keep failing their test (a finely
/// tessellated mesh, where a cell's ball reaches too many triangles), the
/// test is skipped for 1, 3, 7 … up to 63 cells after each failure, and
/// tried on every cell again after a success: a failed test costs a search
/// and more. Which cells are tested never changes a value, only the time.
#[derive(Debug, Default)]
struct Backoff {
    wait: u32,
    skip: u32,
}

impl Backoff {
    /// Whether to test this cell.
    fn test(&mut self) -> bool {
        if self.skip > 0 {
            self.skip -= 1;
            return false;
        }
        true
    }

    fn hit(&mut self) {
        self.wait = 0;
    }

    fn miss(&mut self) {
        self.wait = (self.wait * 2 + 1).min(63);
        self.skip = self.wait;
    }
}

/// The state [`LocalField::fill`] carries from cell to cell.
struct Fill {
    refines: bool,
    features: CellFeatures,
    voxels: Vec<usize>,
    backoff: Backoff,
    /// The last voxel evaluated and its distance.
    prev: Option<(DVec3, f64)>,
    stats: Refinement,
}

/// Most features a coarse cell may have and still be evaluated through
/// them without a search.
const CELL_FEATURES: usize = 16;

/// Interior distance and closest point of one 8³ block of Ω.
#[derive(Clone, Debug)]
pub struct FieldBlock {
    /// Block origin.
    pub origin: Coord,
    /// Voxels of the block that lie in Ω.
    pub inside: BitMask<8>,
    /// DF = distance to the boundary (world units) per voxel, 0 outside Ω.
    pub df: Box<[f32; LEAF_VOXELS]>,
    /// Closest boundary point per voxel (world units).
    pub closest: Box<[[f32; 3]; LEAF_VOXELS]>,
}

/// DF and closest points over every voxel of Ω, blocked by 8³.
pub struct InteriorField {
    /// The lattice.
    pub spec: GridSpec,
    /// Blocks ascending by origin.
    pub blocks: Vec<FieldBlock>,
    index: HashMap<Coord, usize>,
}

impl InteriorField {
    /// Samples `source` at every voxel of `domain` (in parallel over blocks).
    pub fn compute(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec) -> Self {
        let origins: Vec<(Coord, BitMask<8>)> = domain.blocks().map(|(o, b)| (o, b.clone())).collect();
        let blocks: Vec<FieldBlock> = origins
            .par_iter()
            .map(|(o, inside)| {
                let mut df = Box::new([0.0f32; LEAF_VOXELS]);
                let mut closest = Box::new([[0.0f32; 3]; LEAF_VOXELS]);
                // Walk the block in offset order; the previous voxel's
                // distance plus the step bounds this one's (1-Lipschitz).
                let mut prev: Option<(DVec3, f64)> = None;
                for n in inside.iter_ones() {
                    let c = crate::tree::leaf_voxel(*o, n);
                    let p = spec.world(c);
                    let bound = prev.map_or(f64::INFINITY, |(q, d)| d + (p - q).length() + 1e-9);
                    let (d, cp) = source.interior_closest(p, bound);
                    df[n] = d as f32;
                    closest[n] = cp.as_vec3().to_array();
                    prev = Some((p, d));
                }
                FieldBlock { origin: *o, inside: inside.clone(), df, closest }
            })
            .collect();
        let index = blocks.iter().enumerate().map(|(i, b)| (b.origin, i)).collect();
        InteriorField { spec: *spec, blocks, index }
    }

    /// `(DF, closest point)` at voxel `c` if it lies in Ω.
    #[inline]
    pub fn get(&self, c: Coord) -> Option<(f32, [f32; 3])> {
        let o = crate::tree::align(c, LEAF_DIM);
        let b = &self.blocks[*self.index.get(&o)?];
        let n = leaf_offset(c);
        b.inside.get(n).then(|| (b.df[n], b.closest[n]))
    }

    /// Number of voxels in Ω.
    pub fn voxel_count(&self) -> u64 {
        self.blocks.iter().map(|b| b.inside.count_ones() as u64).sum()
    }

    /// Largest DF.
    pub fn max_df(&self) -> f64 {
        self.blocks.iter().flat_map(|b| b.inside.iter_ones().map(|n| b.df[n] as f64)).fold(0.0, f64::max)
    }
}

/// How the medial axis is extracted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MaMethod {
    /// Closest-point divergence with pruning length λ (voxels).
    Feature {
        /// Pruning length in voxels.
        lambda: f64,
        /// Growth g of the pruning length with depth: λ·max(1, g·DF/h).
        growth: f64,
        /// Declared boundary noise amplitude ε in voxels (0: exact input).
        noise: f64,
    },
    /// 7-point Laplacian of DF (in voxel units) below `threshold`.
    Laplacian {
        /// Threshold, a small negative number.
        threshold: f64,
    },
}

impl MaMethod {
    /// Default λ of the feature rule, in voxels.
    pub const DEFAULT_LAMBDA: f64 = 2.0;
    /// Default growth of the pruning length with depth, per voxel: from a
    /// depth of 8 voxels on, the length is λ·DF/(8h).
    pub const DEFAULT_LAMBDA_GROWTH: f64 = 0.125;
    /// Default Laplacian threshold.
    pub const DEFAULT_LAPLACIAN_THRESHOLD: f64 = -0.3;

    /// Whether the rule reads the solid's level set (the Laplacian does,
    /// outside Ω); the feature rule needs only the closest points, so the
    /// pipeline sends the level set to disk before the medial stage.
    pub fn reads_level_set(&self) -> bool {
        matches!(self, MaMethod::Laplacian { .. })
    }

    /// Method name as on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            MaMethod::Feature { .. } => "feature",
            MaMethod::Laplacian { .. } => "laplacian",
        }
    }

    /// The method's parameter (λ or threshold).
    pub fn parameter(&self) -> f64 {
        match *self {
            MaMethod::Feature { lambda, .. } => lambda,
            MaMethod::Laplacian { threshold } => threshold,
        }
    }

    /// The declared boundary noise ε in voxels (0 for the Laplacian).
    pub fn noise(&self) -> f64 {
        match *self {
            MaMethod::Feature { noise, .. } => noise,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// The feature rule with λ, the default growth and no declared noise.
    pub fn feature(lambda: f64) -> Self {
        MaMethod::Feature { lambda, growth: Self::DEFAULT_LAMBDA_GROWTH, noise: 0.0 }
    }

    /// The growth of the pruning length with depth (0 for the Laplacian).
    pub fn growth(&self) -> f64 {
        match self {
            MaMethod::Feature { growth, .. } => *growth,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// Depth (voxels) above which [`Thinning::Full`] erodes the axis at a
    /// voxel when boundary noise ε is declared, `spread` the spread of the
    /// spokes there ([`spoke_spread`]): max(9ε, 20ε / max(spread, ½)²)
    /// (0 without noise, and for the Laplacian).
    ///
    /// With noise the rule keeps the sheet of a convex edge whose normals
    /// differ by φ from the depth d where its feet, 2·sin(φ/2)·d apart,
    /// clear the noise bound 4·√(ε·d): d = 16ε / s² with s = 2·sin(φ/2),
    /// the spread of the spokes on that sheet (8ε at a right angle, 31ε
    /// between the soccer ball's faces, 42° apart). Around that depth the
    /// rule's decision flips under any perturbation and the rim moves by
    /// voxels, the more the more obtuse the edge: the margin s·d − 4·√(εd)
    /// grows only at s/2 per voxel there. Deleting the simple voxels (curve
    /// ends and sheet rims, [`crate::thinning::erode_shallow`]) shallower
    /// than 1.25 times that depth removes that band and keeps the topology.
    /// Spreads under ½ (edges flatter than 29°, and the spurs noise grows on
    /// a face, whose spokes are all but parallel) count as ½: at most 80ε.
    /// The floor 9ε covers corners where three faces meet (the gear's tooth
    /// tips), whose sheets end near 8ε whatever the spread reads.
    ///
    /// Both constants are measured on meshes with 0.3-voxel noise
    /// (`tests/ma_stability.rs`): with the factor 1.25 the soccer ball's
    /// axis moved by 1.73 voxels, with 1.5 and 1.75 by 2.24, with 2 by 2.45,
    /// with no spread term (10ε alone) by 3.74. The gear moved by 2.45
    /// with a floor of 8ε and 1.73 with 9ε; the gasket, a plate whose
    /// mid-sheet lies 3.2 voxels deep, by 4.24 with 10ε (the erosion eats
    /// the sheet) and 1.41 with 9ε.
    pub fn rim_depth(&self, spread: f64) -> f64 {
        match self {
            MaMethod::Feature { noise, .. } => (9.0 * noise).max(20.0 * noise / spread.max(0.5).powi(2)),
            MaMethod::Laplacian { .. } => 0.0,
        }
    }

    /// The largest [`MaMethod::rim_depth`] at any spread.
    pub fn max_rim_depth(&self) -> f64 {
        self.rim_depth(0.0)
    }

    /// Tolerance (voxels) of the nested-spur pruning after full thinning
    /// ([`crate::thinning::prune_spurs`]): ¾λ for the feature rule (a branch
    /// whose balls stick out of the other medial balls by less than that
    /// goes; ¾ measured on noisy meshes: ½λ leaves noise spurs, λ gains
    /// nothing more), 0 for the Laplacian (only exactly nested spurs).
    pub fn spur_tolerance(&self) -> f64 {
        match *self {
            MaMethod::Feature { lambda, .. } => 0.75 * lambda,
            MaMethod::Laplacian { .. } => 0.0,
        }
    }
}

/// A medial-axis point: a voxel centre and DF there (16 bytes: millions of
/// them live through every zone; `Pod`, the layout of the kernel index's file).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct MaPoint {
    /// The voxel.
    pub coord: Coord,
    /// DF (distance to the boundary) at the voxel, as the medial stage
    /// computes it (f32, like the `df` grid).
    pub df: f32,
}

impl MaPoint {
    /// Words of a point in [`MaPoint::to_words`].
    pub const WORDS: usize = 4;

    /// The point as words: its voxel (3) and the bits of its DF; the
    /// layout of checkpoints, scratch files and the stage cache.
    #[inline]
    pub fn to_words(&self) -> [u32; Self::WORDS] {
        [self.coord[0] as u32, self.coord[1] as u32, self.coord[2] as u32, self.df.to_bits()]
    }

    /// The inverse of [`MaPoint::to_words`] (`w` holds at least 4 words).
    #[inline]
    pub fn from_words(w: &[u32]) -> Self {
        MaPoint { coord: [w[0] as i32, w[1] as i32, w[2] as i32], df: f32::from_bits(w[3]) }
    }

    /// The voxel's world position on a lattice of spacing `voxel_size`
    /// (the same bits as [`GridSpec::world`]).
    #[inline]
    pub fn pos(&self, voxel_size: f64) -> DVec3 {
        crate::lattice::lattice_point(self.coord, voxel_size)
    }
}

/// The medial axis's points, ascending by voxel: in memory, or in a
/// scratch file that each pass over them maps on its own
/// ([`MaPoints::view`]), so that between passes (the zones' kernel search
/// and topology passes) they take no memory: 16 bytes a point, 250 MiB for
/// the soccer ball at 2048³.
pub enum MaPoints {
    /// In memory.
    Memory(Vec<MaPoint>),
    /// In a scratch file ([`crate::store::Scratch`]), 16 bytes a point.
    Scratch(crate::store::Scratch),
}

impl MaPoints {
    /// `points`, written to a scratch file in `dir` (and freed) when given,
    /// else kept in memory. Fails when writing the file does.
    pub fn new(points: Vec<MaPoint>, dir: Option<&std::path::Path>) -> Result<Self, StoreError> {
        let Some(dir) = dir.filter(|_| !points.is_empty()) else {
            return Ok(MaPoints::Memory(points));
        };
        let bytes = crate::store::Scratch::write(Some(dir), "ma-points", std::mem::size_of_val(&points[..]), |w| {
            w.write_all(bytemuck::cast_slice(&points))
        })?;
        Ok(MaPoints::Scratch(bytes))
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        match self {
            MaPoints::Memory(v) => v.len(),
            MaPoints::Scratch(bytes) => bytes.scratch_bytes() as usize / std::mem::size_of::<MaPoint>(),
        }
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of the scratch file (0 in memory).
    pub fn scratch_bytes(&self) -> u64 {
        match self {
            MaPoints::Memory(_) => 0,
            MaPoints::Scratch(bytes) => bytes.scratch_bytes(),
        }
    }

    /// The points for one pass: borrowed, or mapped; what the pass touched
    /// leaves the resident set with the view. Fails only when mapping the
    /// file does.
    pub fn view(&self) -> Result<MaView<'_>, StoreError> {
        Ok(match self {
            MaPoints::Memory(v) => MaView::Memory(v),
            MaPoints::Scratch(bytes) => MaView::Mapped(bytes.view()?),
        })
    }
}

impl From<Vec<MaPoint>> for MaPoints {
    fn from(points: Vec<MaPoint>) -> Self {
        MaPoints::Memory(points)
    }
}

/// The points of a [`MaPoints`] for one pass (derefs to the slice).
pub enum MaView<'a> {
    /// Borrowed from memory.
    Memory(&'a [MaPoint]),
    /// A mapping of the scratch file (its points, nothing else).
    Mapped(crate::store::ScratchView<'a>),
}

impl std::ops::Deref for MaView<'_> {
    type Target = [MaPoint];
    fn deref(&self) -> &[MaPoint] {
        match self {
            MaView::Memory(v) => v,
            MaView::Mapped(bytes) => bytemuck::cast_slice(bytes),
        }
    }
}

const FACE: [Coord; 6] = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]];

fn add(a: Coord, b: Coord) -> Coord {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn v3(a: [f32; 3]) -> DVec3 {
    DVec3::new(a[0] as f64, a[1] as f64, a[2] as f64)
}

/// Extracts the medial voxels of `field` by `method`. `level_set` gives DF
/// outside Ω (as −sdf) for the Laplacian's neighbours.
pub fn extract(field: &InteriorField, level_set: &Tree, method: MaMethod) -> Vec<MaPoint> {
    let marked: Vec<Vec<Coord>> = field
        .blocks
        .par_iter()
        .map(|b| {
            let mut out = Vec::new();
            for n in b.inside.iter_ones() {
                let c = crate::tree::leaf_voxel(b.origin, n);
                let medial = is_medial(&|q| field.get(q), &field.spec, Some(level_set), method, c, b.df[n], b.closest[n]);
                if medial {
                    out.push(c);
                }
            }
            out
        })
        .collect();
    let mut pts: Vec<MaPoint> = marked
        .into_iter()
        .flatten()
        .map(|c| {
            let (df, _) = field.get(c).expect("marked voxel lies in the domain");
            MaPoint { coord: c, df }
        })
        .collect();
    pts.sort_by(|a, b| a.coord.cmp(&b.coord));
    pts
}

/// DF and closest point at a voxel of Ω (`None` outside Ω): the interior
/// field as the MA rules read it, from the whole field or from one tile.
type Feet<'a> = dyn Fn(Coord) -> Option<(f32, [f32; 3])> + 'a;

/// The feature rule at voxel `c` (closest point `cp`): medial when some face
/// neighbour pair diverges and `c` is the pair's voxel nearer the bisector.
/// `lambda` and `noise` in voxels, `growth` per voxel of depth.
#[allow(clippy::too_many_arguments)]
fn feature_medial(get: &Feet, spec: &GridSpec, c: Coord, cp: [f32; 3], lambda: f64, growth: f64, noise: f64) -> bool {
    let h = spec.voxel_size;
    // Under declared noise a one-voxel layer is within what the noise makes.
    if noise == 0.0 && in_layer(get, h, c, cp) {
        return true;
    }
    let p = spec.world(c);
    let cp = v3(cp);
    let depth = (p - cp).length() / h;
    let lambda_world = (lambda * (growth * depth).max(1.0)).max(4.0 * (noise * depth).sqrt()) * h;
    for d in FACE {
        let qc = add(c, d);
        let Some((_, cq)) = get(qc) else { continue };
        let cq = v3(cq);
        if (cp - cq).length() <= lambda_world {
            continue;
        }
        let q = spec.world(qc);
        let ep = ((p - cp).length() - (p - cq).length()).abs();
        let eq = ((q - cq).length() - (q - cp).length()).abs();
        if ep < eq || (ep == eq && c < qc) {
            return true;
        }
    }
    false
}

/// Whether `c` (closest point `cp`) lies in a layer of Ω one voxel thick:
/// both face neighbours along some axis are outside, and the spoke from the
/// foot to `c` runs along that axis (within 45°). No face-neighbour pair of
/// Ω straddles the medial sheet there (a plate one voxel thick), but the
/// sheet passes within half a voxel of `c`. Where a row of voxels just
/// grazes a curved surface it holds one voxel too, but there the spoke is
/// across the row: not a layer.
fn in_layer(get: &Feet, h: f64, c: Coord, cp: [f32; 3]) -> bool {
    let spoke = lattice_point(c, h) - v3(cp);
    let len = spoke.length();
    // A neighbour outside puts the boundary within a voxel: deeper voxels
    // (nearly all) are never in a layer.
    len > 0.0
        && len <= h * (1.0 + 1e-6)
        && (0..3).any(|a| {
            let (mut lo, mut hi) = (c, c);
            lo[a] -= 1;
            hi[a] += 1;
            spoke[a].abs() >= std::f64::consts::FRAC_1_SQRT_2 * len && get(lo).is_none() && get(hi).is_none()
        })
}

/// The Laplacian rule at voxel `c` (DF `f`): neighbours outside Ω read −sdf
/// from the level set.
fn laplacian_medial(get: &Feet, level_set: &Tree, h: f64, c: Coord, f: f32, threshold: f64) -> bool {
    let sum: f64 = FACE
        .iter()
        .map(|d| {
            let q = add(c, *d);
            get(q).map_or(-(level_set.get(q) as f64), |(df, _)| df as f64)
        })
        .sum();
    (sum - 6.0 * f as f64) / h < threshold
}

/// Whether voxel `c` is medial by `method`.
/// `level_set` may be `None` unless [`MaMethod::reads_level_set`].
fn is_medial(get: &Feet, spec: &GridSpec, level_set: Option<&Tree>, method: MaMethod, c: Coord, df: f32, cp: [f32; 3]) -> bool {
    match method {
        MaMethod::Feature { lambda, growth, noise } => feature_medial(get, spec, c, cp, lambda, growth, noise),
        MaMethod::Laplacian { threshold } => {
            let level_set = level_set.expect("the Laplacian rule is given the level set");
            laplacian_medial(get, level_set, spec.voxel_size, c, df, threshold)
        }
    }
}

/// Steps of DF per voxel in a [`DepthBlock`]: the resolution at which
/// thinning orders voxels (its buckets are 12 steps wide).
pub const DEPTH_STEPS_PER_VOXEL: f64 = 48.0;

/// DF of one 8³ block of Ω as thinning orders it, in about a byte per
/// voxel: per 4³ octant a base step count and a shift, per voxel a byte,
/// DF ≈ (base + (byte << shift)) · h / [`DEPTH_STEPS_PER_VOXEL`]. DF is
/// 1-Lipschitz, so an octant spans at most 3√3 voxels = 250 steps and the
/// shift is 0 (it grows only where a builtin's field at α < 1 is steeper).
/// The value is DF rounded to the nearest step; exact DF is kept only for
/// the voxels the MA keeps ([`thin`]). The block also carries the voxels
/// where [`SheetTest`] holds, which thinning reads beside DF (as a set of
/// their own they took a map entry and bits for 38 % of the soccer ball's
/// Ω blocks at 256³).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DepthBlock {
    /// Block origin.
    pub origin: Coord,
    /// Its Ω voxels.
    pub inside: BitMask<8>,
    /// Its voxels where the axis is sheet-like ([`SheetTest`]).
    pub sheet: BitMask<8>,
    base: [u32; 8],
    shift: [u8; 8],
    code: [u8; LEAF_VOXELS],
}

/// The 4³ octant of block offset `n` ([`leaf_offset`] order).
#[inline]
fn octant(n: usize) -> usize {
    ((n >> 8) & 1) << 2 | ((n >> 5) & 1) << 1 | ((n >> 2) & 1)
}

impl DepthBlock {
    /// Encodes DF (world units) of the `inside` voxels of block `origin`
    /// and their `sheet` voxels, `h` the voxel size.
    pub fn encode(origin: Coord, inside: BitMask<8>, sheet: BitMask<8>, df: &[f32; LEAF_VOXELS], h: f64) -> Self {
        let steps = |d: f32| (d as f64 * DEPTH_STEPS_PER_VOXEL / h).round().clamp(0.0, u32::MAX as f64) as u32;
        let mut lo = [u32::MAX; 8];
        let mut hi = [0u32; 8];
        for n in inside.iter_ones() {
            let (o, v) = (octant(n), steps(df[n]));
            lo[o] = lo[o].min(v);
            hi[o] = hi[o].max(v);
        }
        let mut shift = [0u8; 8];
        for o in 0..8 {
            if lo[o] == u32::MAX {
                lo[o] = 0;
                continue;
            }
            while (hi[o] - lo[o]) >> shift[o] > u8::MAX as u32 {
                shift[o] += 1;
            }
        }
        let mut code = [0u8; LEAF_VOXELS];
        for n in inside.iter_ones() {
            let o = octant(n);
            code[n] = ((steps(df[n]) - lo[o]) >> shift[o]) as u8;
        }
        DepthBlock { origin, inside, sheet, base: lo, shift, code }
    }

    /// The encoded DF at block offset `n` (world units), `h` the voxel size.
    #[inline]
    pub fn get(&self, n: usize, h: f64) -> f32 {
        let o = octant(n);
        let steps = self.base[o] as u64 + ((self.code[n] as u64) << self.shift[o]);
        (steps as f64 * h / DEPTH_STEPS_PER_VOXEL) as f32
    }

    /// As words: origin (3), mask (16), sheet voxels (16), bases (8),
    /// shifts (2), codes (128).
    fn to_words(&self, w: &mut Vec<u32>) {
        w.extend(self.origin.iter().map(|v| *v as u32));
        w.extend(self.inside.to_u32_words());
        w.extend(self.sheet.to_u32_words());
        w.extend(self.base);
        w.extend(self.shift.chunks(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        w.extend(self.code.chunks(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    }

    /// The inverse of [`DepthBlock::to_words`] over exactly its
    /// [`DEPTH_BLOCK_WORDS`] words.
    fn from_words(w: &[u32]) -> Self {
        let mut b = DepthBlock {
            origin: [w[0] as i32, w[1] as i32, w[2] as i32],
            inside: BitMask::<8>::from_u32_words(&w[3..19]),
            sheet: BitMask::<8>::from_u32_words(&w[19..35]),
            base: w[35..43].try_into().expect("8 bases"),
            shift: [0; 8],
            code: [0; LEAF_VOXELS],
        };
        for (c, v) in b.shift.chunks_mut(4).zip(&w[43..45]) {
            c.copy_from_slice(&v.to_le_bytes());
        }
        for (c, v) in b.code.chunks_mut(4).zip(&w[45..DEPTH_BLOCK_WORDS]) {
            c.copy_from_slice(&v.to_le_bytes());
        }
        b
    }
}

/// Words of a [`DepthBlock`] in a checkpointed tile.
const DEPTH_BLOCK_WORDS: usize = 3 + 16 + 16 + 8 + 2 + LEAF_VOXELS / 4;

/// DF per voxel of Ω as thinning orders it ([`DepthBlock`]s, about 1.2
/// bytes per voxel), with an index by block origin.
pub struct DepthField {
    voxel_size: f64,
    blocks: DepthBlocks,
}

/// Where a [`DepthField`]'s blocks are.
enum DepthBlocks {
    /// In memory, ascending by origin, with an index.
    Memory { blocks: Vec<DepthBlock>, index: BlockIndex },
    /// In a scratch file, one record per medial tile, ascending by tile
    /// origin with an index, read block by block through a cache.
    Spilled { spill: Arc<Spill>, tiles: Vec<SpilledTile>, index: BlockIndex, cache: BlockCache, error: Mutex<Option<StoreError>> },
}

/// Blocks along a [`MEDIAL_TILE`] edge.
const TILE_BLOCKS: usize = (MEDIAL_TILE / LEAF_DIM) as usize;

/// Where one medial tile's DF blocks are in a spill: one record of frames
/// ([`Spill::put_frames`]), a frame per block in slot order. 2 bytes per
/// block slot of the tile stay in memory (1 KiB a tile, 32³ of them at
/// 2048³), where a directory entry per block took 44.
#[derive(Clone)]
pub struct SpilledTile {
    origin: Coord,
    offset: u64,
    /// Compressed length of the frame of each block slot
    /// (`(x·8 + y)·8 + z` in blocks from the tile's origin); 0 when the
    /// tile has no block there.
    lens: Box<[u16]>,
}

impl SpilledTile {
    /// Writes `blocks` (one tile's, ascending by origin) to `spill`.
    fn write(tile: Coord, blocks: &[DepthBlock], spill: &Spill) -> Result<Self, StoreError> {
        let words: Vec<Vec<u32>> = blocks
            .iter()
            .map(|b| {
                let mut w = Vec::with_capacity(DEPTH_BLOCK_WORDS);
                b.to_words(&mut w);
                w
            })
            .collect();
        let (offset, frame_lens) = spill.put_frames(words.iter().map(|w| w.as_slice()))?;
        let mut lens = vec![0u16; TILE_BLOCKS.pow(3)].into_boxed_slice();
        let mut last = None;
        for (b, len) in blocks.iter().zip(frame_lens) {
            let s = Self::slot(tile, b.origin);
            debug_assert!(last < Some(s), "blocks of a tile ascending");
            last = Some(s);
            // A frame of 636 raw bytes compresses to well under 64 KiB.
            lens[s] = u16::try_from(len).expect("a DF block's frame fits 16 bits");
        }
        Ok(SpilledTile { origin: tile, offset, lens })
    }

    /// The slot of block `o` in tile `tile`.
    #[inline]
    fn slot(tile: Coord, o: Coord) -> usize {
        let d = [0, 1, 2].map(|k| ((o[k] - tile[k]) / LEAF_DIM) as usize);
        (d[0] * TILE_BLOCKS + d[1]) * TILE_BLOCKS + d[2]
    }

    /// The offset and length of slot `s`'s frame, if the tile has one.
    #[inline]
    fn frame(&self, s: usize) -> Option<(u64, u32)> {
        let len = self.lens[s];
        (len != 0).then(|| (self.offset + self.lens[..s].iter().map(|&l| l as u64).sum::<u64>(), len as u32))
    }
}

/// Cell origin → position in a list of cells of edge `step` (8³ blocks or
/// medial tiles): a dense directory over the cells' bounding box (4 bytes
/// per cell of the box, and a lookup is index arithmetic, not a hash:
/// thinning looks DF up once per queued voxel), or a hash map when the
/// cells fill less than an eighth of their box.
enum BlockIndex {
    Dense { lo: Coord, n: [usize; 3], step: i32, slot: Vec<u32> },
    Sparse(HashMap<Coord, usize>),
}

impl BlockIndex {
    fn new(origins: &[Coord], step: i32) -> Self {
        let b = step;
        let (Some(lo), Some(hi)) = (
            origins.iter().copied().reduce(|a, c| [0, 1, 2].map(|k| a[k].min(c[k]))),
            origins.iter().copied().reduce(|a, c| [0, 1, 2].map(|k| a[k].max(c[k]))),
        ) else {
            return BlockIndex::Sparse(HashMap::new());
        };
        let n = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / b) as usize + 1);
        let cells = n.iter().try_fold(1usize, |a, &v| a.checked_mul(v));
        match cells {
            Some(cells) if cells / 8 <= origins.len() && origins.len() < u32::MAX as usize => {
                let mut slot = vec![u32::MAX; cells];
                for (i, o) in origins.iter().enumerate() {
                    let d = [0, 1, 2].map(|k| ((o[k] - lo[k]) / b) as usize);
                    slot[(d[0] * n[1] + d[1]) * n[2] + d[2]] = i as u32;
                }
                BlockIndex::Dense { lo, n, step, slot }
            }
            _ => BlockIndex::Sparse(origins.iter().enumerate().map(|(i, o)| (*o, i)).collect()),
        }
    }

    /// Position of the block at origin `o`.
    #[inline]
    fn get(&self, o: Coord) -> Option<usize> {
        match self {
            BlockIndex::Dense { lo, n, step, slot } => {
                let mut at = 0;
                for k in 0..3 {
                    let d = o[k].checked_sub(lo[k])? / step;
                    if d < 0 || d as usize >= n[k] {
                        return None;
                    }
                    at = at * n[k] + d as usize;
                }
                let s = slot[at];
                (s != u32::MAX).then_some(s as usize)
            }
            BlockIndex::Sparse(map) => map.get(&o).copied(),
        }
    }
}

/// Slots of the direct-mapped block cache of a spilled [`DepthField`]: at
/// most 2¹⁷ decoded blocks (82 MiB). Thinning's front at depth d holds the
/// blocks around one level surface of DF, about area/64 of them: at 2048³
/// that is of the order of the cache, so misses (a positioned read and a
/// zstd frame each) stay a fraction of the lookups.
const CACHE_SLOTS: usize = 1 << 17;

/// A direct-mapped cache of decoded blocks, shared by thinning's threads.
struct BlockCache {
    slots: Vec<Mutex<Option<Box<DepthBlock>>>>,
}

/// Bytes a cached block takes: the boxed block and its slot.
const CACHED_BLOCK_BYTES: u64 = (std::mem::size_of::<DepthBlock>() + 24) as u64;

impl BlockCache {
    /// [`CACHE_SLOTS`] slots, fewer (a power of two, at least 2¹⁰) when they
    /// would take more than a sixteenth of the memory budget.
    fn new() -> Self {
        let fit = crate::memory::budget_share(16).map_or(CACHE_SLOTS, |b| (b / CACHED_BLOCK_BYTES) as usize);
        let n = if fit >= CACHE_SLOTS { CACHE_SLOTS } else { (fit + 1).next_power_of_two() / 2 }.max(1 << 10);
        BlockCache { slots: (0..n).map(|_| Mutex::new(None)).collect() }
    }

    /// The slot block `o` maps to.
    #[inline]
    fn slot(&self, o: Coord) -> &Mutex<Option<Box<DepthBlock>>> {
        &self.slots[Self::hash(o) % self.slots.len()]
    }

    #[inline]
    fn hash(o: Coord) -> usize {
        let h = ((o[0] >> 3) as u32 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ ((o[1] >> 3) as u32 as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ ((o[2] >> 3) as u32 as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
        (h >> 40) as usize
    }
}

impl DepthField {
    fn new(mut blocks: Vec<DepthBlock>, voxel_size: f64) -> Self {
        blocks.sort_by_key(|b| b.origin);
        let index = BlockIndex::new(&blocks.iter().map(|b| b.origin).collect::<Vec<_>>(), LEAF_DIM);
        DepthField { voxel_size, blocks: DepthBlocks::Memory { blocks, index } }
    }

    /// The field of spilled `tiles` (any order).
    fn spilled(mut tiles: Vec<SpilledTile>, spill: Arc<Spill>, voxel_size: f64) -> Self {
        tiles.sort_by_key(|t| t.origin);
        let index = BlockIndex::new(&tiles.iter().map(|t| t.origin).collect::<Vec<_>>(), MEDIAL_TILE);
        DepthField { voxel_size, blocks: DepthBlocks::Spilled { spill, tiles, index, cache: BlockCache::new(), error: Mutex::new(None) } }
    }

    /// The DF of a whole interior field, with the sheet test at pruning
    /// length `lambda` (voxels).
    pub fn from_field(field: &InteriorField, lambda: f64) -> Self {
        let h = field.spec.voxel_size;
        let test = SheetTest { field, lambda };
        let blocks = field
            .blocks
            .iter()
            .map(|b| {
                let mut sheet = BitMask::<8>::new();
                for n in b.inside.iter_ones() {
                    sheet.set(n, test.is_sheet(crate::tree::leaf_voxel(b.origin, n)));
                }
                DepthBlock::encode(b.origin, b.inside.clone(), sheet, &b.df, h)
            })
            .collect();
        DepthField::new(blocks, h)
    }

    /// The blocks ascending by origin, when they are in memory.
    pub fn blocks(&self) -> Option<&[DepthBlock]> {
        match &self.blocks {
            DepthBlocks::Memory { blocks, .. } => Some(blocks),
            DepthBlocks::Spilled { .. } => None,
        }
    }

    /// DF at voxel `c`, rounded to a [`DepthBlock`] step, if `c` lies in Ω.
    /// A spilled block that cannot be read back gives `None` and is
    /// recorded for [`DepthField::take_error`].
    #[inline]
    pub fn get(&self, c: Coord) -> Option<f32> {
        let h = self.voxel_size;
        self.with_block(c, |b, n| b.inside.get(n).then(|| b.get(n, h))).flatten()
    }

    /// Whether the axis is sheet-like at voxel `c` ([`SheetTest`]; false
    /// outside Ω, and for a spilled block that cannot be read back).
    #[inline]
    pub fn sheet(&self, c: Coord) -> bool {
        self.with_block(c, |b, n| b.sheet.get(n)).unwrap_or(false)
    }

    /// `f(block, offset)` for the block holding `c`, if there is one.
    #[inline]
    fn with_block<T>(&self, c: Coord, f: impl FnOnce(&DepthBlock, usize) -> T) -> Option<T> {
        let o = crate::tree::align(c, LEAF_DIM);
        let n = leaf_offset(c);
        match &self.blocks {
            DepthBlocks::Memory { blocks, index } => Some(f(&blocks[index.get(o)?], n)),
            DepthBlocks::Spilled { spill, tiles, index, cache, error } => {
                let t = crate::tree::align(c, MEDIAL_TILE);
                let tile = &tiles[index.get(t)?];
                let s = SpilledTile::slot(t, o);
                if tile.lens[s] == 0 {
                    return None;
                }
                let mut slot = cache.slot(o).lock().unwrap_or_else(|e| e.into_inner());
                if slot.as_ref().is_none_or(|b| b.origin != o) {
                    let (at, len) = tile.frame(s).expect("slot has a frame");
                    match spill.get_frame(at, len, DEPTH_BLOCK_WORDS) {
                        Ok(w) => *slot = Some(Box::new(DepthBlock::from_words(&w))),
                        Err(e) => {
                            error.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(e);
                            return None;
                        }
                    }
                }
                Some(f(slot.as_ref().expect("slot just filled"), n))
            }
        }
    }

    /// Empties the block cache of a spilled field (its memory goes back;
    /// later reads fill it again).
    pub fn drop_cache(&self) {
        if let DepthBlocks::Spilled { cache, .. } = &self.blocks {
            for s in &cache.slots {
                *s.lock().unwrap_or_else(|e| e.into_inner()) = None;
            }
        }
    }

    /// The first error reading a spilled block back, if any.
    pub fn take_error(&self) -> Option<StoreError> {
        match &self.blocks {
            DepthBlocks::Memory { .. } => None,
            DepthBlocks::Spilled { error, .. } => error.lock().unwrap_or_else(|e| e.into_inner()).take(),
        }
    }

    /// Puts `points` aside while they are not needed: into this field's
    /// scratch file, in records of [`PARK_POINTS`], when it has one (the
    /// memory goes back at once), else kept as they are.
    fn park(&self, points: Vec<MaPoint>) -> Result<Parked, StoreError> {
        let DepthBlocks::Spilled { spill, .. } = &self.blocks else {
            return Ok(Parked::Memory(points));
        };
        let records = points
            .chunks(PARK_POINTS)
            .map(|c| spill.put(&c.iter().flat_map(MaPoint::to_words).collect::<Vec<u32>>()))
            .collect::<Result<_, _>>()?;
        Ok(Parked::Spilled { n: points.len(), records })
    }

    /// The points [`DepthField::park`] put aside, in their order.
    fn unpark(&self, parked: Parked) -> Result<Vec<MaPoint>, StoreError> {
        let (n, records) = match parked {
            Parked::Memory(points) => return Ok(points),
            Parked::Spilled { n, records } => (n, records),
        };
        let DepthBlocks::Spilled { spill, .. } = &self.blocks else {
            unreachable!("points are parked in a spill only by a spilled field");
        };
        let mut points = Vec::with_capacity(n);
        for r in &records {
            let w = spill.get(r)?;
            if w.len() % MaPoint::WORDS != 0 {
                return Err(StoreError::Corrupt { what: "parked MA points of the wrong size".into(), path: spill.path().to_path_buf(), offset: 0 });
            }
            points.extend(w.chunks_exact(MaPoint::WORDS).map(MaPoint::from_words));
        }
        if points.len() != n {
            return Err(StoreError::Corrupt { what: "parked MA points of the wrong count".into(), path: spill.path().to_path_buf(), offset: 0 });
        }
        Ok(points)
    }
}

/// Points per scratch record of [`DepthField::park`] (16 MiB of words).
const PARK_POINTS: usize = 1 << 20;

/// MA points put aside by [`DepthField::park`].
enum Parked {
    Memory(Vec<MaPoint>),
    Spilled { n: usize, records: Vec<crate::store::SpillRef> },
}

/// What the medial stage hands to thinning.
pub struct Marks {
    /// DF of every Ω voxel, as thinning orders them.
    pub depth: DepthField,
    /// The voxels the MA rule marked, ascending.
    pub marked: Vec<MaPoint>,
    /// Tiles taken from a checkpoint instead of computed.
    pub resumed_tiles: u64,
    /// What the refinement searched in the tiles computed.
    pub refinement: Refinement,
}

/// Edge of the medial stage's tiles, voxels: each is computed with a
/// one-voxel halo (9.6 % more closest-point queries at 64).
pub const MEDIAL_TILE: i32 = 64;

/// The medial stage tile by tile: for every [`MEDIAL_TILE`]³ tile of Ω the
/// closest points of its voxels and of a one-voxel halo, from which the MA
/// rule, the sheet test and DF are evaluated; the closest points are then
/// dropped. Only DF of Ω (4 bytes per voxel) outlives a tile. Gives exactly
/// what [`InteriorField::compute`], [`extract`] and [`SheetTest`] give on
/// the whole field (tested). Ticks `progress` once per tile.
pub fn extract_tiled(
    source: &dyn ClosestPoint,
    domain: &VoxelSet,
    spec: &GridSpec,
    level_set: &Tree,
    method: MaMethod,
    progress: &dyn crate::progress::Progress,
) -> Marks {
    extract_tiled_resumable(source, domain, spec, level_set, method, progress, None)
}

/// One tile's results: DF blocks (with their sheet voxels) and marked points.
type Part = (Vec<DepthBlock>, Vec<MaPoint>);

/// A part as words: block count, then the blocks
/// ([`DepthBlock::to_words`]); marked count, then per point coord (3) and DF bits.
fn part_words(p: &Part) -> Vec<u32> {
    let mut w = vec![p.0.len() as u32];
    for b in &p.0 {
        b.to_words(&mut w);
    }
    w.push(p.1.len() as u32);
    for m in &p.1 {
        w.extend(m.to_words());
    }
    w
}

/// The inverse of [`part_words`]; `None` when the words do not parse.
fn words_part(w: &[u32]) -> Option<Part> {
    let mut i = 0;
    let mut take = |n: usize| -> Option<&[u32]> {
        let s = w.get(i..i + n)?;
        i += n;
        Some(s)
    };
    let nb = take(1)?[0] as usize;
    let mut blocks = Vec::with_capacity(nb.min(4096));
    for _ in 0..nb {
        blocks.push(DepthBlock::from_words(take(DEPTH_BLOCK_WORDS)?));
    }
    let nm = take(1)?[0] as usize;
    let mut marked = Vec::with_capacity(nm.min(1 << 20));
    for _ in 0..nm {
        marked.push(MaPoint::from_words(take(MaPoint::WORDS)?));
    }
    (i == w.len()).then_some((blocks, marked))
}

/// [`extract_tiled`], keeping every finished tile in `checkpoint` and taking
/// the tiles it already holds from there instead of computing them.
/// [`Marks::resumed_tiles`] counts those.
pub fn extract_tiled_resumable(
    source: &dyn ClosestPoint,
    domain: &VoxelSet,
    spec: &GridSpec,
    level_set: &Tree,
    method: MaMethod,
    progress: &dyn crate::progress::Progress,
    checkpoint: Option<&dyn TileCheckpoint>,
) -> Marks {
    extract_tiled_spilled(source, domain, spec, Some(level_set), method, progress, checkpoint, None)
        .expect("without a spill file the medial stage does no I/O")
}

/// [`extract_tiled_resumable`], writing each tile's DF blocks to `spill`
/// as the tile is finished, when given: DF then never sits in memory whole,
/// and [`Marks::depth`] reads it back through a cache. `level_set` may be
/// `None` unless [`MaMethod::reads_level_set`]. Fails only when the spill
/// does.
#[allow(clippy::too_many_arguments)]
pub fn extract_tiled_spilled(
    source: &dyn ClosestPoint,
    domain: &VoxelSet,
    spec: &GridSpec,
    level_set: Option<&Tree>,
    method: MaMethod,
    progress: &dyn crate::progress::Progress,
    checkpoint: Option<&dyn TileCheckpoint>,
    spill: Option<&Arc<Spill>>,
) -> Result<Marks, StoreError> {
    let tiles: Vec<Coord> = domain
        .blocks()
        .map(|(o, _)| crate::tree::align(o, MEDIAL_TILE))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let lambda = sheet_lambda(method);
    // One-voxel layers count as sheets on exact input only, as they count
    // as medial (`feature_medial`).
    let layers = method.noise() == 0.0;
    progress.start(TileKind::Medial.label(), tiles.len() as u64);
    let resumed = std::sync::atomic::AtomicU64::new(0);
    let refinement = Mutex::new(Refinement::default());
    // A finished tile's DF and marked points: in memory, or where they
    // went in the spill (so that the merge below holds one copy of them).
    let keep = |part: Part| -> Result<(Depths, Marked), StoreError> {
        let (blocks, marked) = part;
        let (depths, marked) = match spill {
            None => (Depths::Blocks(blocks), Marked::Points(marked)),
            Some(spill) => {
                let depths = match blocks.first() {
                    None => Depths::Blocks(blocks),
                    Some(b) => Depths::Tile(SpilledTile::write(crate::tree::align(b.origin, MEDIAL_TILE), &blocks, spill)?),
                };
                let words: Vec<u32> = marked.iter().flat_map(MaPoint::to_words).collect();
                (depths, Marked::Spilled(marked.len(), spill.put(&words)?))
            }
        };
        Ok((depths, marked))
    };
    let parts: Vec<(Depths, Marked)> = tiles
        .par_iter()
        .map(|&t| {
            let compute = || {
                let (local, searched) = LocalField::compute(source, domain, spec, t);
                *refinement.lock().unwrap_or_else(|e| e.into_inner()) += searched;
                let get = |c: Coord| local.get(c);
                let (mut blocks, mut marked) = (Vec::new(), Vec::new());
                let step = LEAF_DIM as usize;
                for bx in (0..MEDIAL_TILE).step_by(step) {
                    for by in (0..MEDIAL_TILE).step_by(step) {
                        for bz in (0..MEDIAL_TILE).step_by(step) {
                            let o = [t[0] + bx, t[1] + by, t[2] + bz];
                            let inside = domain.block(o);
                            if inside.is_empty() {
                                continue;
                            }
                            let mut df = [0.0f32; LEAF_VOXELS];
                            let mut sheet_bits = BitMask::<8>::new();
                            for n in inside.iter_ones() {
                                let c = crate::tree::leaf_voxel(o, n);
                                let (d, cp) = local.get(c).expect("tile voxel of Ω");
                                df[n] = d;
                                if is_medial(&get, spec, level_set, method, c, d, cp) {
                                    marked.push(MaPoint { coord: c, df: d });
                                }
                                if sheet_at(&get, spec.voxel_size, lambda, layers, c) {
                                    sheet_bits.set(n, true);
                                }
                            }
                            blocks.push(DepthBlock::encode(o, inside, sheet_bits, &df, spec.voxel_size));
                        }
                    }
                }
                (blocks, marked)
            };
            let (part, kept) = resume_or_compute(checkpoint, TileKind::Medial, t, words_part, compute, part_words);
            if kept {
                resumed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            progress.inc(1);
            keep(part)
        })
        .collect::<Result<_, _>>()?;
    progress.finish();
    // Sized once: growing by doubling would hold up to three copies of
    // DF at the last reallocation.
    let (total, spilled) = parts.iter().fold((0, 0), |(b, t), p| match &p.0 {
        Depths::Blocks(v) => (b + v.len(), t),
        Depths::Tile(_) => (b, t + 1),
    });
    let mut all_blocks = Vec::with_capacity(total);
    let mut all_tiles = Vec::with_capacity(spilled);
    let mut marked = Vec::with_capacity(parts.iter().map(|p| p.1.len()).sum());
    for (d, m) in parts {
        match d {
            Depths::Blocks(b) => all_blocks.extend(b),
            Depths::Tile(t) => all_tiles.push(t),
        }
        match m {
            Marked::Points(m) => marked.extend(m),
            Marked::Spilled(n, r) => {
                let spill = spill.expect("spilled points come from a spill");
                let w = spill.get(&r)?;
                if w.len() != MaPoint::WORDS * n {
                    return Err(StoreError::Corrupt { what: "spilled MA points of the wrong size".into(), path: spill.path().to_path_buf(), offset: 0 });
                }
                marked.extend(w.chunks_exact(MaPoint::WORDS).map(MaPoint::from_words));
            }
        }
    }
    marked.sort_by_key(|m| m.coord);
    let depth = match spill {
        None => DepthField::new(all_blocks, spec.voxel_size),
        Some(spill) => DepthField::spilled(all_tiles, spill.clone(), spec.voxel_size),
    };
    let refinement = refinement.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(Marks { depth, marked, resumed_tiles: resumed.into_inner(), refinement })
}

/// One finished tile's marked points, in memory or spilled (how many, and
/// where: four words a point).
enum Marked {
    Points(Vec<MaPoint>),
    Spilled(usize, crate::store::SpillRef),
}

impl Marked {
    fn len(&self) -> usize {
        match self {
            Marked::Points(m) => m.len(),
            Marked::Spilled(n, _) => *n,
        }
    }
}

/// One finished tile's DF, in memory or spilled.
enum Depths {
    Blocks(Vec<DepthBlock>),
    Tile(SpilledTile),
}

/// DF and closest points of one medial tile and its one-voxel halo.
struct LocalField {
    lo: Coord,
    inside: Vec<bool>,
    df: Vec<f32>,
    closest: Vec<[f32; 3]>,
}

const LOCAL_SPAN: usize = MEDIAL_TILE as usize + 2;

impl LocalField {
    fn compute(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec, tile: Coord) -> (Self, Refinement) {
        let lo = tile.map(|v| v - 1);
        let n = LOCAL_SPAN * LOCAL_SPAN * LOCAL_SPAN;
        let mut f = LocalField { lo, inside: vec![false; n], df: vec![0.0; n], closest: vec![[0.0; 3]; n] };
        // Ω's voxels in the box, from the blocks that overlap it.
        let step = LEAF_DIM as usize;
        let b0 = crate::tree::align(lo, LEAF_DIM);
        for bx in (b0[0]..lo[0] + LOCAL_SPAN as i32).step_by(step) {
            for by in (b0[1]..lo[1] + LOCAL_SPAN as i32).step_by(step) {
                for bz in (b0[2]..lo[2] + LOCAL_SPAN as i32).step_by(step) {
                    let o = [bx, by, bz];
                    for k in domain.block(o).iter_ones() {
                        let c = crate::tree::leaf_voxel(o, k);
                        if let Some(i) = f.index(c) {
                            f.inside[i] = true;
                        }
                    }
                }
            }
        }
        let refinement = f.fill(source, spec);
        (f, refinement)
    }

    /// Closest points of every Ω voxel of the box, coarse first: an 8³ cell
    /// of the lattice whose closest features are few (`cell_features` over
    /// the ball holding its voxel centres) is evaluated through them alone;
    /// any other is split into 4³ cells, tested the same way, and what is
    /// left is searched voxel by voxel. A voxel's closest feature lies among
    /// a cell's candidates, so the values are those of a search at every
    /// voxel, bit for bit (tested against [`Dense`]).
    fn fill(&mut self, source: &dyn ClosestPoint, spec: &GridSpec) -> Refinement {
        let (lo, span) = (self.lo, LOCAL_SPAN as i32);
        let mut st = Fill {
            refines: source.refines(),
            features: CellFeatures::default(),
            voxels: Vec::with_capacity(LEAF_VOXELS),
            backoff: Backoff::default(),
            prev: None,
            stats: Refinement::default(),
        };
        let step = LEAF_DIM;
        let b0 = crate::tree::align(lo, step);
        for bx in (b0[0]..lo[0] + span).step_by(step as usize) {
            for by in (b0[1]..lo[1] + span).step_by(step as usize) {
                for bz in (b0[2]..lo[2] + span).step_by(step as usize) {
                    self.fill_cell(source, spec, [bx, by, bz], LEAF_DIM, &mut st);
                }
            }
        }
        st.stats
    }

    /// [`fill`](Self::fill) for the cell of edge `edge` at `o`.
    fn fill_cell(&mut self, source: &dyn ClosestPoint, spec: &GridSpec, o: Coord, edge: i32, st: &mut Fill) {
        let h = spec.voxel_size;
        st.voxels.clear();
        for x in o[0]..o[0] + edge {
            for y in o[1]..o[1] + edge {
                for z in o[2]..o[2] + edge {
                    if let Some(i) = self.index([x, y, z]).filter(|&i| self.inside[i]) {
                        st.voxels.push(i);
                    }
                }
            }
        }
        if st.voxels.is_empty() {
            return;
        }
        if edge == LEAF_DIM {
            st.stats.voxels += st.voxels.len() as u64;
        }
        let lo = self.lo;
        let world = |i: usize| {
            let span = LOCAL_SPAN;
            let (x, y, z) = (i / (span * span), i / span % span, i % span);
            spec.world([lo[0] + x as i32, lo[1] + y as i32, lo[2] + z as i32])
        };
        let test = st.refines && st.backoff.test();
        if test {
            // The ball around the cell's voxel centres, a hair generous.
            let half = (edge - 1) as f64 * 0.5;
            let centre = spec.world(o) + DVec3::splat(half * h);
            let radius = half * 3f64.sqrt() * h * (1.0 + 1e-9) + 1e-12 * h;
            st.stats.cells += 1;
            st.stats.searches += 1;
            if source.cell_features(centre, radius, CELL_FEATURES, &mut st.features) && !st.features.ids.is_empty() {
                st.stats.coherent_cells += 1;
                st.backoff.hit();
                for &i in st.voxels.iter() {
                    let p = world(i);
                    let (d, cp) = source.closest_among(p, &st.features);
                    self.df[i] = d as f32;
                    self.closest[i] = cp.as_vec3().to_array();
                    st.prev = Some((p, d));
                }
                return;
            }
            st.backoff.miss();
            if edge > LEAF_DIM / 2 {
                // Refined: the eight sub-cells in turn (each gathers its own voxels).
                let e = edge / 2;
                for (dx, dy, dz) in (0..8).map(|k| (k >> 2 & 1, k >> 1 & 1, k & 1)) {
                    self.fill_cell(source, spec, [o[0] + dx * e, o[1] + dy * e, o[2] + dz * e], e, st);
                }
                return;
            }
        }
        // Searched voxel by voxel; the last voxel's distance plus the step
        // bounds this one's (1-Lipschitz).
        st.stats.searches += st.voxels.len() as u64;
        for &i in st.voxels.iter() {
            let p = world(i);
            let bound = st.prev.map_or(f64::INFINITY, |(q, d)| d + (p - q).length() + 1e-9);
            let (d, cp) = source.interior_closest(p, bound);
            self.df[i] = d as f32;
            self.closest[i] = cp.as_vec3().to_array();
            st.prev = Some((p, d));
        }
    }

    #[inline]
    fn index(&self, c: Coord) -> Option<usize> {
        let d = [c[0] - self.lo[0], c[1] - self.lo[1], c[2] - self.lo[2]];
        let span = LOCAL_SPAN as i32;
        (d.iter().all(|v| (0..span).contains(v))).then(|| ((d[0] * span + d[1]) * span + d[2]) as usize)
    }

    #[inline]
    fn get(&self, c: Coord) -> Option<(f32, [f32; 3])> {
        let i = self.index(c)?;
        self.inside[i].then(|| (self.df[i], self.closest[i]))
    }
}

/// The λ the sheet test uses for `method` (1 voxel for the Laplacian).
fn sheet_lambda(method: MaMethod) -> f64 {
    match method {
        MaMethod::Feature { lambda, .. } => lambda,
        MaMethod::Laplacian { .. } => 1.0,
    }
}

/// How the marked medial voxels are thinned (DESIGN §2.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Thinning {
    /// The marked set as it is (may have holes and cavities that break topology).
    Off,
    /// Distance-ordered homotopic thinning of Ω with the marked voxels as
    /// anchors: the MA is the marked set plus the fewest connectors that give
    /// it Ω's topology (Betti numbers equal by construction).
    Anchored,
    /// `Anchored`, then the marked voxels are thinned too, keeping curve end
    /// points and surface points, and nested spurs are pruned
    /// ([`crate::thinning::prune_spurs`]): a thinner axis with the same
    /// topology.
    Full,
}

impl Thinning {
    /// Name as on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Thinning::Off => "off",
            Thinning::Anchored => "anchored",
            Thinning::Full => "full",
        }
    }
}

/// Applies `thinning` to the marked points: the MA points of the result,
/// in the distance order of `depth` (DF rounded to a step,
/// [`DepthBlock`]), carrying exact DF: the marked points' own, and for the
/// few connectors thinning adds, `exact(c)` (the closest-point query the
/// medial stage made, repeated).
/// [`Thinning::Full`] freezes surface points only where
/// [`SheetTest`], with the λ of `ma`, 1 voxel for the Laplacian, finds the
/// axis sheet-like: [`DepthField::sheet`]), and ends with the nested-spur pruning at the slack
/// [`MaMethod::spur_tolerance`], repeated until no spur is left, and, when
/// noise is declared, the erosion of the rims shallower than
/// [`MaMethod::rim_depth`] of their [`spoke_spread`] and the trimming of
/// curve ends nested within ε; these read exact DF (and the spread exact
/// closest points from `source`). While thinning runs the
/// marked points wait in `depth`'s scratch file, when it has one; thinning
/// snapshots its state into `snapshots` and resumes from the last one
/// there ([`crate::thinning::thin_resumable`]). Fails
/// only when that file does.
#[allow(clippy::too_many_arguments)]
pub fn thin(
    depth: &DepthField,
    domain: &VoxelSet,
    marked: Vec<MaPoint>,
    thinning: Thinning,
    ma: MaMethod,
    spec: &GridSpec,
    source: &dyn ClosestPoint,
    snapshots: Option<&dyn Snapshots>,
) -> Result<Vec<MaPoint>, StoreError> {
    let exact = |c| exact_df(source, spec, c);
    let spur_tolerance = ma.spur_tolerance();
    let protect = match thinning {
        Thinning::Off => return Ok(marked),
        Thinning::Anchored => crate::thinning::Protect::Anchors,
        Thinning::Full => crate::thinning::Protect::AnchorsEndsAndSurfaces,
    };
    let anchors = voxel_set(&marked);
    debug_assert!(marked.windows(2).all(|w| w[0].coord < w[1].coord), "marked points ascend by voxel");
    // Thinning reads DF from `depth` and the marks from `anchors`: the
    // points wait in the scratch file meanwhile.
    let parked = depth.park(marked)?;
    let order = |c: Coord| depth.get(c).unwrap_or(0.0);
    let step = 0.25 * spec.voxel_size as f32;
    let mut set = crate::thinning::thin_resumable(domain, &anchors, &order, protect, &|c| depth.sheet(c), step, snapshots).set;
    drop(anchors);
    // The rounded DF has served: the rest reads exact values.
    depth.drop_cache();
    crate::memory::release_free();
    let marked = depth.unpark(parked)?;
    // Exact DF of the survivors, ascending by voxel (16 bytes a point, where
    // a hash map took 20–40): the marked points carry theirs, the few
    // connectors thinning kept get theirs computed.
    let marked_at = |c: Coord| marked.binary_search_by_key(&c, |m| m.coord).is_ok();
    let connectors: Vec<Coord> = set.iter().filter(|&c| !marked_at(c)).collect();
    let mut extra: Vec<MaPoint> = connectors.par_iter().map(|&c| MaPoint { coord: c, df: exact(c) }).collect();
    drop(connectors);
    extra.sort_by_key(|m| m.coord);
    let known = merge_sorted(marked, extra);
    let df = |c: Coord| known[known.binary_search_by_key(&c, |m| m.coord).expect("thinned voxel has an exact DF")].df;
    if thinning == Thinning::Full {
        let h = spec.voxel_size as f32;
        loop {
            let (pruned, stats) = crate::thinning::prune_spurs(&set, &|c| df(c) / h, spur_tolerance);
            set = pruned;
            if stats.voxels == 0 {
                break;
            }
        }
        let cap = ma.max_rim_depth();
        if cap > 0.0 {
            let depth_at = |c| ma.rim_depth(spoke_spread(source, domain, spec, c)) as f32;
            set = crate::thinning::erode_shallow(&set, &|c| df(c) / h, cap as f32, &depth_at).0;
            // DF is uncertain by ε under the noise: an end whose ball sticks
            // out of another by less is not shape (the erosion can expose
            // such an end, so this comes after it).
            set = crate::thinning::trim_nested_ends(&set, &|c| df(c) / h, ma.noise()).0;
        }
    }
    // The survivors, compacted in place (a second list beside `known` held
    // the MA twice: 250 MiB more for the soccer ball at 2048³) and trimmed
    // to size: these points live through every zone. Ascending by voxel, as
    // `extract` gives them.
    let mut points = known;
    points.retain(|m| set.contains(m.coord));
    points.shrink_to_fit();
    Ok(points)
}

/// The union of two lists ascending by voxel with no voxel in both,
/// ascending, merged in `a`'s allocation from the back: `a` grows by
/// `b.len()` and no second copy of it is made (a copy of the soccer ball's
/// 16·10⁶ marked points at 2048³ is 250 MiB).
fn merge_sorted(mut a: Vec<MaPoint>, b: Vec<MaPoint>) -> Vec<MaPoint> {
    if b.is_empty() {
        return a;
    }
    let (n, m) = (a.len(), b.len());
    a.reserve_exact(m);
    a.resize(n + m, MaPoint { coord: [0; 3], df: 0.0 });
    // Fill slot `k` from the larger of the two tails; `i` and `j` count
    // what is left of `a` and `b`. Slots above `i + j` are free, so the
    // writes never overtake the unread part of `a`.
    let (mut i, mut j) = (n, m);
    while j > 0 {
        let k = i + j - 1;
        if i > 0 && a[i - 1].coord > b[j - 1].coord {
            a[k] = a[i - 1];
            i -= 1;
        } else {
            a[k] = b[j - 1];
            j -= 1;
        }
    }
    a
}

/// Exact DF at voxel `c` of Ω, as the medial stage computes it (for
/// [`thin`]'s connectors).
pub fn exact_df(source: &dyn ClosestPoint, spec: &GridSpec, c: Coord) -> f32 {
    source.interior_closest(spec.world(c), f64::INFINITY).0 as f32
}

/// Half the side of the box of voxels [`spoke_spread`] reads (7³ voxels).
pub const SPOKE_RADIUS: i32 = 3;

/// The spread of the spokes around voxel `c` of Ω: the spokes (unit
/// vectors from the closest boundary point to the voxel) of the Ω voxels
/// within [`SPOKE_RADIUS`] (Chebyshev) split into two sides by 2-means,
/// seeded with `c`'s own spoke and the one farthest from it; the spread is
/// the distance between the two sides' mean directions. On the sheet of a
/// convex edge whose faces' normals differ by φ it is 2·sin(φ/2), the rate
/// at which the two sides' feet part with depth; around a curve-like axis
/// (spokes all round) about 2; near one face only, the noise's spread.
/// Averaging some 170 spokes a side is what makes it stable under boundary
/// noise, where a single pair of feet is not. Reads exact closest points.
pub fn spoke_spread(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec, c: Coord) -> f64 {
    let r = SPOKE_RADIUS;
    let mut spokes = Vec::with_capacity(((2 * r + 1) as usize).pow(3));
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                let u = [c[0] + dx, c[1] + dy, c[2] + dz];
                if !domain.contains(u) {
                    continue;
                }
                let p = spec.world(u);
                let (_, foot) = source.interior_closest(p, f64::INFINITY);
                if let Some(w) = (p - foot).try_normalize() {
                    spokes.push(w);
                }
            }
        }
    }
    let p = spec.world(c);
    let Some(own) = (p - source.interior_closest(p, f64::INFINITY).1).try_normalize() else { return 0.0 };
    let far = spokes.iter().copied().max_by(|x, y| (*x - own).length_squared().total_cmp(&(*y - own).length_squared())).unwrap_or(own);
    let (mut a, mut b) = (own, far);
    for _ in 0..8 {
        let (mut sa, mut sb) = (DVec3::ZERO, DVec3::ZERO);
        for &w in &spokes {
            if (w - a).length_squared() <= (w - b).length_squared() {
                sa += w;
            } else {
                sb += w;
            }
        }
        let (na, nb) = (sa.try_normalize().unwrap_or(a), sb.try_normalize().unwrap_or(a));
        if na == a && nb == b {
            break;
        }
        (a, b) = (na, nb);
    }
    (a - b).length()
}

/// Most clusters of feet a sheet-like voxel sees: two on a sheet, three or
/// four where sheets meet.
const MAX_SHEET_CLUSTERS: usize = 4;

/// Whether the medial axis is sheet-like at a voxel, from the closest
/// points (feet) of its 26-neighbourhood. On a sheet the feet fall into two
/// tight clusters, one per side, and where sheets meet into three or four;
/// near a curve-like axis they run in a continuum around the tube. So:
/// sheet-like when farthest-point clustering (Gonzalez) seeded with the
/// voxel's own foot covers every foot with at most
/// [`MAX_SHEET_CLUSTERS`] balls of radius 3h, and some seed lies more than
/// λ from the first. Feet whose spokes (foot to voxel) point more than
/// 120° apart are never one cluster, so the two sides of a plate thinner
/// than the clusters' radius stay apart; a one-voxel layer (see
/// `in_layer`) is sheet-like too. Thinning freezes surface points only
/// where this holds ([`crate::thinning::thin_with_sheets`]), so the
/// transient ribbons that appear while a thick tube is peeled are not
/// frozen into patches.
pub struct SheetTest<'a> {
    /// The interior field.
    pub field: &'a InteriorField,
    /// The pruning length λ, voxels.
    pub lambda: f64,
}

impl SheetTest<'_> {
    /// The test at voxel `c` (false outside Ω).
    pub fn is_sheet(&self, c: Coord) -> bool {
        sheet_at(&|q| self.field.get(q), self.field.spec.voxel_size, self.lambda, true, c)
    }

    /// Every voxel of `domain` where the test holds.
    pub fn sheet_set(&self, domain: &VoxelSet) -> VoxelSet {
        domain.iter().filter(|&c| self.is_sheet(c)).collect()
    }
}

/// [`SheetTest`] at voxel `c` over `get` (`h` the voxel size).
fn sheet_at(get: &Feet, h: f64, lambda: f64, layers: bool, c: Coord) -> bool {
    let Some((df, a)) = get(c) else { return false };
    // A one-voxel layer is a sheet whose two sides' feet are within a voxel.
    if layers && in_layer(get, h, c, a) {
        return true;
    }
    // Two neighbours q₁, q₂ whose feet are within 3h with spokes more than
    // 120° apart have |d₁u₁ − d₂u₂| ≤ |q₁ − q₂| + 3h ≤ (2√3 + 3)h, so
    // d₁² + d₂² + d₁d₂ ≤ 41.8h², both DF ≤ 6.5h and DF(c) ≤ 8.2h: deeper,
    // the spokes change nothing and are not computed (left zero).
    let spokes = df as f64 <= 9.0 * h;
    let spoke = |q: Coord, f: DVec3| if spokes { (lattice_point(q, h) - f).normalize_or_zero() } else { DVec3::ZERO };
    let a = v3(a);
    // The answer needs a cluster seed, which is a neighbour's foot, farther
    // than `reach` from the voxel's own: without such a foot it is no
    // (most of Ω, where the feet lie on one patch), and the spokes and the
    // clustering are skipped.
    let reach = lambda.max(1.0) * h;
    let mut voxels = [[0i32; 3]; 27];
    let mut feet = [(DVec3::ZERO, DVec3::ZERO); 27];
    let mut n = 0;
    let mut beyond = false;
    for dx in -1..=1 {
        for dy in -1..=1 {
            for dz in -1..=1 {
                let q = add(c, [dx, dy, dz]);
                if let Some((_, f)) = get(q) {
                    let f = v3(f);
                    beyond |= (f - a).length() > reach;
                    voxels[n] = q;
                    feet[n].0 = f;
                    n += 1;
                }
            }
        }
    }
    if !beyond {
        return false;
    }
    // Each foot with its spoke (unit, foot to voxel; zero on the boundary).
    let own = spoke(c, a);
    for (f, &q) in feet[..n].iter_mut().zip(&voxels) {
        f.1 = spoke(q, f.0);
    }
    let feet = &feet[..n];
    // Farthest-point clustering (Gonzalez) from the voxel's own foot. Feet
    // whose spokes point more than 120° apart are never one cluster (they
    // lie on the two sides of a plate thinner than the clusters' radius):
    // within the radius they count as just beyond it.
    let tol = 3.0 * h;
    let apart = |f: &(DVec3, DVec3), s: &(DVec3, DVec3)| {
        let d = (f.0 - s.0).length();
        if d <= tol && f.1.dot(s.1) < -0.5 {
            tol.next_up()
        } else {
            d
        }
    };
    let mut seeds = [(a, own); MAX_SHEET_CLUSTERS];
    let mut k = 1;
    loop {
        let (far, dist) = feet
            .iter()
            .map(|f| (*f, seeds[..k].iter().map(|s| apart(f, s)).fold(f64::INFINITY, f64::min)))
            .fold(((a, own), 0.0), |m, x| if x.1 > m.1 { x } else { m });
        if dist <= tol {
            break;
        }
        if k == MAX_SHEET_CLUSTERS {
            return false;
        }
        seeds[k] = far;
        k += 1;
    }
    k >= 2 && seeds[1..k].iter().any(|s| (s.0 - a).length() > reach)
}

/// The MA points as a voxel set.
pub fn voxel_set(points: &[MaPoint]) -> VoxelSet {
    points.iter().map(|m| m.coord).collect()
}

/// Writes MA points as a binary little-endian PLY point cloud: `x y z`,
/// `pscale` (= DF, the medial ball radius, which Houdini uses to instance
/// spheres), `df`, and one float property per entry of `extra` (e.g. DFker
/// for each γ), with `comments` in the header. Written to a temporary file
/// and renamed into place ([`crate::output`]).
pub fn write_ply(
    path: &std::path::Path,
    points: &[MaPoint],
    voxel_size: f64,
    extra: &[(String, Vec<f64>)],
    comments: &[String],
) -> std::io::Result<()> {
    use std::io::Write;
    for (name, v) in extra {
        assert_eq!(v.len(), points.len(), "property {name} has the wrong length");
    }
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    for c in comments {
        header.push_str(&format!("comment {c}\n"));
    }
    header.push_str(&format!("element vertex {}\n", points.len()));
    for p in ["x", "y", "z", "pscale", "df"].iter().map(|s| s.to_string()).chain(extra.iter().map(|e| e.0.clone())) {
        header.push_str(&format!("property float {p}\n"));
    }
    header.push_str("end_header\n");
    crate::output::write_with(path, |file| {
        let mut w = std::io::BufWriter::new(file);
        w.write_all(header.as_bytes())?;
        for (i, m) in points.iter().enumerate() {
            let p = m.pos(voxel_size);
            let mut row = vec![p.x as f32, p.y as f32, p.z as f32, m.df, m.df];
            row.extend(extra.iter().map(|e| e.1[i] as f32));
            for v in row {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        w.flush()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_in_place_equals_sorting_the_union() {
        let mut rng = crate::test_util::Rng::new(17);
        for (n, m) in [(0, 0), (5, 0), (0, 5), (1, 1), (40, 3), (3, 40), (200, 200)] {
            // Distinct voxels, split at random between the two lists.
            let mut all: Vec<MaPoint> = Vec::new();
            while all.len() < n + m {
                let c = [0, 1, 2].map(|_| (rng.next() % 16) as i32);
                if !all.iter().any(|p| p.coord == c) {
                    all.push(MaPoint { coord: c, df: all.len() as f32 });
                }
            }
            let (mut a, mut b) = (all[..n].to_vec(), all[n..].to_vec());
            a.sort_by_key(|p| p.coord);
            b.sort_by_key(|p| p.coord);
            all.sort_by_key(|p| p.coord);
            assert_eq!(merge_sorted(a, b), all, "{n} + {m}");
        }
    }

    /// A convex wedge along z (outward normals `n1`, `n2`, `phi` apart,
    /// interior towards −x): its closest boundary point is the foot on the
    /// nearer face.
    struct Wedge {
        n1: DVec3,
        n2: DVec3,
    }

    impl Wedge {
        fn new(phi: f64) -> Self {
            let (s, c) = (phi / 2.0).sin_cos();
            Wedge { n1: DVec3::new(c, s, 0.0), n2: DVec3::new(c, -s, 0.0) }
        }

        fn inside(&self, p: DVec3) -> bool {
            self.n1.dot(p) < 0.0 && self.n2.dot(p) < 0.0
        }
    }

    impl ClosestPoint for Wedge {
        fn interior_closest(&self, p: DVec3, _: f64) -> (f64, DVec3) {
            let (d1, d2) = (-self.n1.dot(p), -self.n2.dot(p));
            if d1 <= d2 { (d1, p + d1 * self.n1) } else { (d2, p + d2 * self.n2) }
        }
    }

    /// On the sheet of a convex edge the spread of the spokes is
    /// 2·sin(φ/2), whatever the depth; beside one face only, 0.
    #[test]
    fn spoke_spread_is_the_edge_angle() {
        let spec = GridSpec { voxel_size: 0.5, min: [-60, -40, -8], max: [0, 40, 8] };
        for phi in [30f64, 42.0, 90.0, 150.0] {
            let wedge = Wedge::new(phi.to_radians());
            let mut domain = VoxelSet::new();
            for x in spec.min[0]..=spec.max[0] {
                for y in spec.min[1]..=spec.max[1] {
                    for z in spec.min[2]..=spec.max[2] {
                        if wedge.inside(spec.world([x, y, z])) {
                            domain.insert([x, y, z]);
                        }
                    }
                }
            }
            let want = 2.0 * (phi.to_radians() / 2.0).sin();
            for x in [-12, -30] {
                let s = spoke_spread(&wedge, &domain, &spec, [x, 0, 0]);
                assert!((s - want).abs() < 1e-9, "φ = {phi}°, x = {x}: spread {s}, want {want}");
            }
            // Far from the bisector every spoke in the box points off face 2.
            let s = spoke_spread(&wedge, &domain, &spec, [-50, -10, 0]);
            assert!(s < 1e-9, "φ = {phi}°: spread {s} beside one face");
        }
    }

    /// DF of a block from `f`, over every voxel but a few.
    fn block(f: impl Fn(Coord) -> f32) -> (BitMask<8>, [f32; LEAF_VOXELS]) {
        let mut inside = BitMask::<8>::new();
        let mut df = [0.0f32; LEAF_VOXELS];
        for n in (0..LEAF_VOXELS).filter(|n| n % 7 != 3) {
            inside.set(n, true);
            df[n] = f(crate::tree::leaf_voxel([8, 16, -8], n));
        }
        (inside, df)
    }

    #[test]
    fn depth_blocks_round_to_a_step_and_survive_words() {
        let h = 0.01;
        // A 1-Lipschitz field (distance to a plane) and one 40× steeper.
        for (slope, tol_steps) in [(1.0f64, 0.5), (40.0, 64.0)] {
            let f = |c: Coord| ((3.0 + slope * (c[0] as f64 + 0.3 * c[1] as f64 + 0.1 * c[2] as f64)) * h) as f32;
            let (inside, df) = block(f);
            // Some sheet voxels, to see them survive the words.
            let mut sheet = BitMask::<8>::new();
            for n in inside.iter_ones().filter(|n| n % 7 == 3) {
                sheet.set(n, true);
            }
            let b = DepthBlock::encode([8, 16, -8], inside.clone(), sheet, &df, h);
            for n in inside.iter_ones() {
                let err = (b.get(n, h) - df[n]).abs() as f64 / (h / DEPTH_STEPS_PER_VOXEL);
                assert!(err <= tol_steps * 1.001, "slope {slope}: {err} steps off at {n}");
            }
            if slope == 1.0 {
                assert!(b.shift.iter().all(|s| *s == 0), "a 1-Lipschitz field needs no shift");
            } else {
                assert!(b.shift.iter().any(|s| *s > 0));
            }
            let mut w = Vec::new();
            b.to_words(&mut w);
            assert_eq!(w.len(), DEPTH_BLOCK_WORDS);
            assert_eq!(DepthBlock::from_words(&w), b);
        }
    }

    #[test]
    fn spilled_depth_reads_back_and_reports_damage() {
        let h = 0.5;
        let dir = tempfile::tempdir().unwrap();
        let spill = Arc::new(Spill::create_in(dir.path()).unwrap());
        let mut blocks = Vec::new();
        for k in 0..40 {
            let o = [8 * k, -16, 8 * (k % 3)];
            let (inside, df) = block(|c| (c[0] + 2 * c[1] + c[2] + 300) as f32 * 0.1);
            let mut sheet = BitMask::<8>::new();
            for n in inside.iter_ones().filter(|n| n % (k as usize + 2) == 0) {
                sheet.set(n, true);
            }
            blocks.push(DepthBlock::encode(o, inside, sheet, &df, h));
        }
        blocks.sort_by_key(|b| b.origin);
        // One record per medial tile, the tiles written out of order.
        let mut by_tile: std::collections::BTreeMap<Coord, Vec<DepthBlock>> = Default::default();
        for b in &blocks {
            by_tile.entry(crate::tree::align(b.origin, MEDIAL_TILE)).or_default().push(b.clone());
        }
        assert!(by_tile.len() >= 5);
        let tiles: Vec<SpilledTile> =
            by_tile.iter().rev().map(|(t, bs)| SpilledTile::write(*t, bs, &spill).unwrap()).collect();
        let mem = DepthField::new(blocks, h);
        let disk = DepthField::spilled(tiles, spill.clone(), h);
        for k in 0..40 {
            for n in (0..LEAF_VOXELS).step_by(5) {
                let c = crate::tree::leaf_voxel([8 * k, -16, 8 * (k % 3)], n);
                assert_eq!(disk.get(c), mem.get(c));
                assert_eq!(disk.sheet(c), mem.sheet(c));
            }
        }
        assert!(mem.sheet(crate::tree::leaf_voxel([0, -16, 0], 0)) && !mem.sheet(crate::tree::leaf_voxel([0, -16, 0], 1)));
        assert_eq!(disk.get([1000, 1000, 1000]), None);
        // A block missing from a tile that is there.
        assert_eq!(disk.get([8, -16, 16]), None);
        assert_eq!(mem.get([8, -16, 16]), None);
        assert!(disk.take_error().is_none());
        // Damage every record; blocks still cached read fine, the others fail.
        for at in (0..spill.len()).step_by(7) {
            spill.damage(at);
        }
        let fresh = DepthField::spilled(
            match &disk.blocks {
                DepthBlocks::Spilled { tiles, .. } => tiles.clone(),
                DepthBlocks::Memory { .. } => unreachable!(),
            },
            spill,
            h,
        );
        assert_eq!(fresh.get([0, -16, 0]), None);
        assert!(matches!(fresh.take_error(), Some(StoreError::Corrupt { .. })));
    }

    #[test]
    fn depth_order_follows_df() {
        // Values a step or more apart keep their order; rounding is monotone.
        let h = 1.0;
        let f = |c: Coord| (c[0] as f32 * 1.1 + c[1] as f32 * 0.25 + c[2] as f32 / 48.0).abs();
        let (inside, df) = block(f);
        let b = DepthBlock::encode([8, 16, -8], inside.clone(), BitMask::new(), &df, h);
        let ones: Vec<usize> = inside.iter_ones().collect();
        for &i in &ones {
            for &j in &ones {
                if df[i] < df[j] {
                    assert!(b.get(i, h) <= b.get(j, h), "order of {i} and {j} reversed");
                }
            }
        }
    }
}
