//! Closest boundary points of the interior: the [`ClosestPoint`] source,
//! the coarse-to-fine refinement that evaluates a tile through few
//! features (`LocalField`), and the whole field ([`InteriorField`]).

use std::collections::HashMap;

use glam::DVec3;
use rayon::prelude::*;

use crate::lattice::GridSpec;
use crate::tree::{leaf_offset, BitMask, Coord, LEAF_DIM, LEAF_VOXELS};
use crate::voxelset::VoxelSet;

use super::MEDIAL_TILE;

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

/// DF and closest points of one medial tile and its one-voxel halo.
pub(super) struct LocalField {
    lo: Coord,
    inside: Vec<bool>,
    df: Vec<f32>,
    closest: Vec<[f32; 3]>,
}

const LOCAL_SPAN: usize = MEDIAL_TILE as usize + 2;

impl LocalField {
    pub(super) fn compute(source: &dyn ClosestPoint, domain: &VoxelSet, spec: &GridSpec, tile: Coord) -> (Self, Refinement) {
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

    /// Whether every pair of face neighbours of Ω with a voxel in the 8³
    /// block at `o` (a block of the tile) has closest points at a squared
    /// distance below `limit`, in f64 from the f32 feet as the rules read
    /// them ([`super::rule::near_feet_limit`]). Each pair is looked at once:
    /// every voxel with its neighbours above it, and those on the block's
    /// low faces with the one below.
    pub(super) fn feet_closer_than(&self, o: Coord, limit: f64) -> bool {
        let span = LOCAL_SPAN;
        let base = self.index(o).expect("a block of the tile");
        let foot = |i: usize| super::rule::v3(self.closest[i]);
        let apart = |i: usize, j: usize| self.inside[j] && (foot(i) - foot(j)).length_squared() >= limit;
        let steps = [span * span, span, 1];
        let d = LEAF_DIM as usize;
        for x in 0..d {
            for y in 0..d {
                for z in 0..d {
                    let i = base + x * steps[0] + y * steps[1] + z;
                    if !self.inside[i] {
                        continue;
                    }
                    let low = [x == 0, y == 0, z == 0];
                    if (0..3).any(|a| apart(i, i + steps[a]) || (low[a] && apart(i, i - steps[a]))) {
                        return false;
                    }
                }
            }
        }
        true
    }

    #[inline]
    fn index(&self, c: Coord) -> Option<usize> {
        let d = [c[0] - self.lo[0], c[1] - self.lo[1], c[2] - self.lo[2]];
        let span = LOCAL_SPAN as i32;
        (d.iter().all(|v| (0..span).contains(v))).then(|| ((d[0] * span + d[1]) * span + d[2]) as usize)
    }

    #[inline]
    pub(super) fn get(&self, c: Coord) -> Option<(f32, [f32; 3])> {
        let i = self.index(c)?;
        self.inside[i].then(|| (self.df[i], self.closest[i]))
    }
}

/// Exact DF at voxel `c` of Ω, as the medial stage computes it (for
/// [`super::thin`]'s connectors).
pub fn exact_df(source: &dyn ClosestPoint, spec: &GridSpec, c: Coord) -> f32 {
    source.interior_closest(spec.world(c), f64::INFINITY).0 as f32
}
