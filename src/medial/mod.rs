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

pub mod closest;
pub mod depth;
pub mod points;
pub mod rule;
pub mod sheet;

use std::sync::{Arc, Mutex};

use rayon::prelude::*;

use crate::lattice::GridSpec;
use crate::store::{Spill, StoreError};
use crate::tiles::{self, InMemory, Snapshots, Storage, TileFormat, TileKind, TileSink};
use crate::tree::{BitMask, Coord, Tree, LEAF_DIM, LEAF_VOXELS};
use crate::voxelset::VoxelSet;

use self::closest::{exact_df, ClosestPoint, InteriorField, LocalField, Refinement};
use self::depth::{DepthBlock, DepthField, SpilledTile, DEPTH_BLOCK_WORDS};
use self::points::{voxel_set, MaPoint};
use self::rule::{is_medial, MaMethod};
use self::sheet::{sheet_at, sheet_from_source, sheet_lambda, sheet_layers, spoke_spread};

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
                let medial = is_medial(&|q| field.get(q), &field.spec, Some(level_set), method, c, b.df[n], b.closest[n], false);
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
    pts.sort_by_key(|a| a.coord);
    pts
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

/// One tile's results: DF blocks (with their sheet voxels) and marked points.
type Part = (Vec<DepthBlock>, Vec<MaPoint>);

/// How a medial tile is kept in a checkpoint: block count, then the
/// blocks ([`DepthBlock::to_words`]); marked count, then per point coord
/// (3) and DF bits.
struct MedialFormat;

impl TileFormat<Part> for MedialFormat {
    fn kind(&self) -> TileKind {
        TileKind::Medial
    }

    fn words(&self, p: &Part) -> Vec<u32> {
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

    fn read(&self, _origin: Coord, w: &[u32]) -> Option<Part> {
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
}

/// A sink of the medial stage's tiles, and how what it kept merges into
/// the stage's result.
trait MedialSink: TileSink<Part> {
    /// DF blocks in memory, spilled tiles and marked points of `kept`,
    /// for sizing the merge once.
    fn sizes(kept: &Self::Kept) -> (usize, usize, usize);
    /// Moves `kept` into the merge. Fails only when reading the spill does.
    fn merge(&self, kept: Self::Kept, blocks: &mut Vec<DepthBlock>, tiles: &mut Vec<SpilledTile>, marked: &mut Vec<MaPoint>) -> Result<(), StoreError>;
    /// DF of the merged tiles on a lattice of spacing `h`.
    fn depth(&self, blocks: Vec<DepthBlock>, tiles: Vec<SpilledTile>, h: f64) -> DepthField;
}

impl MedialSink for InMemory {
    fn sizes((blocks, marked): &Part) -> (usize, usize, usize) {
        (blocks.len(), 0, marked.len())
    }
    fn merge(&self, (b, m): Part, blocks: &mut Vec<DepthBlock>, _: &mut Vec<SpilledTile>, marked: &mut Vec<MaPoint>) -> Result<(), StoreError> {
        blocks.extend(b);
        marked.extend(m);
        Ok(())
    }
    fn depth(&self, blocks: Vec<DepthBlock>, _: Vec<SpilledTile>, h: f64) -> DepthField {
        DepthField::new(blocks, h)
    }
}

/// Writes a finished medial tile's DF blocks and marked points to a spill
/// file, so that the merge holds one copy of them.
struct SpillParts<'a>(&'a Arc<Spill>);

/// A medial tile in the spill file: its DF (none for a tile without
/// blocks), and its marked points: how many, and where (four words a
/// point).
struct SpilledPart {
    depth: Option<SpilledTile>,
    marked: usize,
    at: crate::store::SpillRef,
}

impl TileSink<Part> for SpillParts<'_> {
    type Kept = SpilledPart;

    fn keep(&self, origin: Coord, (blocks, marked): Part) -> Result<SpilledPart, StoreError> {
        let depth = match blocks.is_empty() {
            true => None,
            false => Some(SpilledTile::write(origin, &blocks, self.0)?),
        };
        let words: Vec<u32> = marked.iter().flat_map(MaPoint::to_words).collect();
        Ok(SpilledPart { depth, marked: marked.len(), at: self.0.put(&words)? })
    }
}

impl MedialSink for SpillParts<'_> {
    fn sizes(kept: &SpilledPart) -> (usize, usize, usize) {
        (0, kept.depth.is_some() as usize, kept.marked)
    }
    fn merge(&self, kept: SpilledPart, _: &mut Vec<DepthBlock>, tiles: &mut Vec<SpilledTile>, marked: &mut Vec<MaPoint>) -> Result<(), StoreError> {
        tiles.extend(kept.depth);
        let w = self.0.get(&kept.at)?;
        if w.len() != MaPoint::WORDS * kept.marked {
            return Err(StoreError::Corrupt { what: "spilled MA points of the wrong size".into(), path: self.0.path().to_path_buf(), offset: 0 });
        }
        marked.extend(w.chunks_exact(MaPoint::WORDS).map(MaPoint::from_words));
        Ok(())
    }
    fn depth(&self, _: Vec<DepthBlock>, tiles: Vec<SpilledTile>, h: f64) -> DepthField {
        DepthField::spilled(tiles, self.0.clone(), h)
    }
}

/// Runs the medial tiles ([`tiles::run`]) into `sink` and merges them:
/// DF, the marked points ascending, and the tiles resumed.
fn run_into<S: MedialSink>(
    tiles: &[Coord],
    compute: impl Fn(Coord) -> Part + Sync,
    sink: S,
    storage: &Storage<'_>,
    progress: &dyn crate::progress::Progress,
    h: f64,
) -> Result<(DepthField, Vec<MaPoint>, u64), StoreError> {
    let ran = tiles::run(&MedialFormat, tiles, compute, &sink, storage.checkpoint, progress)?;
    // Sized once: growing by doubling would hold up to three copies of
    // DF at the last reallocation.
    let (nb, nt, nm) = ran.tiles.iter().map(|(_, k)| S::sizes(k)).fold((0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    let (mut blocks, mut spilled, mut marked) = (Vec::with_capacity(nb), Vec::with_capacity(nt), Vec::with_capacity(nm));
    for (_, kept) in ran.tiles {
        sink.merge(kept, &mut blocks, &mut spilled, &mut marked)?;
    }
    // Every voxel is marked by one tile at most: no two keys are equal, and
    // an unstable sort needs no buffer of half the points.
    marked.sort_unstable_by_key(|m| m.coord);
    Ok((sink.depth(blocks, spilled, h), marked, ran.resumed))
}

/// The medial stage tile by tile: for every [`MEDIAL_TILE`]³ tile of Ω the
/// closest points of its voxels and of a one-voxel halo, from which the MA
/// rule, DF and, at the marked voxels, the sheet test are evaluated (the
/// sheet test is read nowhere else but at thinning's connectors, which
/// [`thin`] tests on demand); the closest points are then
/// dropped. Only DF of Ω (4 bytes per voxel) outlives a tile. Gives exactly
/// what [`InteriorField::compute`], [`extract`] and [`sheet::SheetTest`] give on
/// the whole field (tested). Ticks `progress` once per tile.
///
/// Stored as `storage` says: with a spill file, each tile's DF blocks and
/// marked points are written there as the tile is finished (DF then never
/// sits in memory whole, and [`Marks::depth`] reads it back through a
/// cache); with a checkpoint, every finished tile is kept there and the
/// tiles it already holds are taken from it ([`Marks::resumed_tiles`]).
/// `level_set` may be `None` unless [`MaMethod::reads_level_set`]. Fails
/// only when the spill does.
pub fn extract_tiled(
    source: &dyn ClosestPoint,
    domain: &VoxelSet,
    spec: &GridSpec,
    level_set: Option<&Tree>,
    method: MaMethod,
    storage: &Storage<'_>,
    progress: &dyn crate::progress::Progress,
) -> Result<Marks, StoreError> {
    let tiles: Vec<Coord> = domain.blocks().map(|(o, _)| crate::tree::align(o, MEDIAL_TILE)).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let (lambda, layers) = (sheet_lambda(method), sheet_layers(method));
    let refinement = Mutex::new(Refinement::default());
    let compute = |t: Coord| {
        let (local, searched) = LocalField::compute(source, domain, spec, t);
        *refinement.lock().unwrap_or_else(|e| e.into_inner()) += searched;
        let get = |c: Coord| local.get(c);
        let (mut blocks, mut marked) = (Vec::new(), Vec::new());
        let step = LEAF_DIM as usize;
        let near_limit = rule::near_feet_limit(method, spec.voxel_size);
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
                    // Away from the axis no neighbours' feet are a pruning
                    // length apart: one pass over the block's pairs answers
                    // the rule's length test for all of its voxels.
                    let near_feet = near_limit.is_some_and(|l| local.feet_closer_than(o, l));
                    for n in inside.iter_ones() {
                        let c = crate::tree::leaf_voxel(o, n);
                        let (d, cp) = local.get(c).expect("tile voxel of Ω");
                        df[n] = d;
                        // The sheet test at the marked voxels only (above).
                        if is_medial(&get, spec, level_set, method, c, d, cp, near_feet) {
                            marked.push(MaPoint { coord: c, df: d });
                            if sheet_at(&get, spec.voxel_size, lambda, layers, c) {
                                sheet_bits.set(n, true);
                            }
                        }
                    }
                    blocks.push(DepthBlock::encode(o, inside, sheet_bits, &df, spec.voxel_size));
                }
            }
        }
        (blocks, marked)
    };
    let h = spec.voxel_size;
    let (depth, marked, resumed_tiles) = match storage.spill {
        None => run_into(&tiles, compute, InMemory, storage, progress, h)?,
        Some(spill) => run_into(&tiles, compute, SpillParts(spill), storage, progress, h)?,
    };
    let refinement = refinement.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(Marks { depth, marked, resumed_tiles, refinement })
}

/// How the marked medial voxels are thinned (DESIGN §2.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Thinning {
    /// The marked set as it is (may have holes and cavities that break topology).
    Off,
    /// Distance-ordered homotopic thinning of Ω with the marked voxels as
    /// anchors: the MA is the marked set plus the fewest connectors that give
    /// it Ω's topology (Betti numbers equal by construction).
    Anchored,
    /// `Anchored`, then the marked voxels are thinned too, keeping curve end
    /// points and surface points, and nested spurs are pruned
    /// ([`crate::thinning::prune::prune_spurs`]): a thinner axis with the same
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
/// [`sheet::SheetTest`], with the λ of `ma`, 1 voxel for the Laplacian, finds the
/// axis sheet-like ([`DepthField::sheet`] at the marked voxels, the feet
/// searched in `source` at a connector), and ends with the nested-spur pruning at the slack
/// [`MaMethod::spur_tolerance`], repeated until no spur is left, and, when
/// noise is declared, the erosion of the rims shallower than
/// [`MaMethod::rim_depth`] of their [`spoke_spread`] and the trimming of
/// curve ends nested within ε; these read exact DF (and the spread exact
/// closest points from `source`). While thinning runs the
/// marked points wait in `depth`'s scratch file, when it has one; thinning
/// snapshots its state into `snapshots` and resumes from the last one
/// there ([`crate::thinning::ThinOptions::snapshots`]); with a
/// `shard_size`, a domain wider than it is thinned by shards
/// ([`crate::thinning::ThinOptions::shard`]). Fails only when that file
/// does.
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
    shard_size: Option<u32>,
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
    // The tiles took the sheet test at the marked voxels; a connector
    // thinning keeps is tested from the source when the second phase asks.
    let (lambda, layers) = (sheet_lambda(ma), sheet_layers(ma));
    let sheet = |c| if anchors.contains(c) { depth.sheet(c) } else { sheet_from_source(source, domain, spec, lambda, layers, c) };
    // Blocks the front has passed leave the cache of a spilled field.
    let two_voxels = 2.0 * spec.voxel_size as f32;
    let front = |d: f32| depth.forget_shallower_than(d - two_voxels);
    let options = crate::thinning::ThinOptions { protect, sheet: Some(&sheet), step, snapshots, shard: shard_size, front: Some(&front) };
    let mut set = crate::thinning::thin(domain, &anchors, &order, &options).set;
    drop(anchors);
    // The rounded DF has served: the rest reads exact values.
    depth.drop_cache();
    crate::memory::release_free();
    let marked = depth.unpark(parked)?;
    // Exact DF of the survivors, ascending by voxel (16 bytes a point): the
    // marked points carry theirs, the few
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
            let (pruned, stats) = crate::thinning::prune::prune_spurs(&set, &|c| df(c) / h, spur_tolerance);
            set = pruned;
            if stats.voxels == 0 {
                break;
            }
        }
        let cap = ma.max_rim_depth();
        if cap > 0.0 {
            let depth_at = |c| ma.rim_depth(spoke_spread(source, domain, spec, c)) as f32;
            set = crate::thinning::prune::erode_shallow(&set, &|c| df(c) / h, cap as f32, &depth_at).0;
            // DF is uncertain by ε under the noise: an end whose ball sticks
            // out of another by less is not shape (the erosion can expose
            // such an end, so this comes after it).
            set = crate::thinning::prune::trim_nested_ends(&set, &|c| df(c) / h, ma.noise()).0;
        }
    }
    // The survivors, compacted in place (the MA is never held twice) and
    // trimmed to size: these points live through every zone. Ascending by voxel, as
    // `extract` gives them.
    let mut points = known;
    points.retain(|m| set.contains(m.coord));
    points.shrink_to_fit();
    Ok(points)
}

/// The union of two lists ascending by voxel with no voxel in both,
/// ascending, merged in `a`'s allocation from the back: `a` grows by
/// `b.len()` and no second copy of it is made.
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `LocalField::feet_closer_than` is the all-pairs answer (every face
    /// neighbour pair of Ω with a voxel in the block, through the rule's own
    /// lookups), and where it holds the feature rule
    /// answers the same with `near_feet` as without, with and without
    /// declared noise. (The one-voxel layer, which the shortcut still tests,
    /// is in the golden test's `fin` case, a one-voxel plate.)
    #[test]
    fn near_feet_blocks_answer_the_rule_as_the_full_test() {
        use crate::input::{InputOptions, Source};
        let opts = InputOptions { sign: crate::distance::SignMode::Auto, builtin: Default::default(), grid: None };
        for (input, res) in [("builtin:soccer-ball", 96), ("builtin:gear", 100)] {
            let source = Source::open(input, &opts).unwrap();
            let spec = GridSpec::with_resolution(source.bounds(), res, 4);
            let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &crate::progress::NoProgress).unwrap().into_memory().unwrap();
            let domain = VoxelSet::inside_of(&tree);
            let h = spec.voxel_size;
            let exact = MaMethod::feature(MaMethod::DEFAULT_LAMBDA);
            let noisy = MaMethod::Feature { lambda: MaMethod::DEFAULT_LAMBDA, growth: MaMethod::DEFAULT_LAMBDA_GROWTH, noise: 0.3 };
            let limit = rule::near_feet_limit(exact, h).unwrap();
            let tiles: std::collections::BTreeSet<Coord> = domain.blocks().map(|(o, _)| crate::tree::align(o, MEDIAL_TILE)).collect();
            let (mut near, mut far) = (0, 0);
            for t in tiles {
                let (local, _) = LocalField::compute(&source, &domain, &spec, t);
                let get = |c: Coord| local.get(c);
                for (o, b) in domain.blocks().filter(|(o, _)| crate::tree::align(*o, MEDIAL_TILE) == t) {
                    let all_pairs = b.iter_ones().all(|n| {
                        let c = crate::tree::leaf_voxel(o, n);
                        let cp = rule::v3(local.get(c).unwrap().1);
                        rule::FACE.iter().all(|&d| get(rule::add(c, d)).is_none_or(|(_, cq)| (cp - rule::v3(cq)).length_squared() < limit))
                    });
                    let quick = local.feet_closer_than(o, limit);
                    assert_eq!(quick, all_pairs, "{input}: block {o:?}");
                    if !quick {
                        far += 1;
                        continue;
                    }
                    near += 1;
                    for n in b.iter_ones() {
                        let c = crate::tree::leaf_voxel(o, n);
                        let (d, cp) = local.get(c).unwrap();
                        for method in [exact, noisy] {
                            let full = is_medial(&get, &spec, None, method, c, d, cp, false);
                            assert_eq!(is_medial(&get, &spec, None, method, c, d, cp, true), full, "{input} at {c:?}: {method:?}");
                        }
                    }
                }
            }
            // At this size the axis crosses most blocks: both kinds are many.
            assert!(near > 50 && far > 50, "{input}: {near} blocks with near feet, {far} without");
        }
    }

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
}
