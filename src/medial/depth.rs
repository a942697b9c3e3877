//! DF of Ω as thinning reads it ([`DepthField`]): per 8³ block rounded to
//! 1/48 voxel with the block's sheet bits ([`DepthBlock`]), in memory or
//! spilled tile by tile to a scratch file and read back through a
//! direct-mapped block cache.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::store::{Spill, StoreError};
use crate::tree::{leaf_offset, BitMask, Coord, LEAF_DIM, LEAF_VOXELS};
use crate::voxelset::VoxelSet;

use super::closest::InteriorField;
use super::points::MaPoint;
use super::sheet::SheetTest;
use super::MEDIAL_TILE;

/// Steps of DF per voxel in a [`DepthBlock`]: the resolution at which
/// thinning orders voxels (its buckets are 12 steps wide).
pub const DEPTH_STEPS_PER_VOXEL: f64 = 48.0;

/// DF of one 8³ block of Ω as thinning orders it, in about a byte per
/// voxel: per 4³ octant a base step count and a shift, per voxel a byte,
/// DF ≈ (base + (byte << shift)) · h / [`DEPTH_STEPS_PER_VOXEL`]. DF is
/// 1-Lipschitz, so an octant spans at most 3√3 voxels = 250 steps and the
/// shift is 0 (it grows only where a builtin's field at α < 1 is steeper).
/// The value is DF rounded to the nearest step; exact DF is kept only for
/// the voxels the MA keeps ([`super::thin`]). The block also carries the voxels
/// where [`SheetTest`] holds, which thinning reads beside DF.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DepthBlock {
    /// Block origin.
    pub origin: Coord,
    /// Its Ω voxels.
    pub inside: BitMask<8>,
    /// Its marked voxels where the axis is sheet-like ([`SheetTest`]); the
    /// test is taken nowhere else.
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

    /// The largest encoded DF of its Ω voxels (world units; 0 when it has
    /// none), `h` the voxel size.
    pub fn deepest(&self, h: f64) -> f32 {
        // Voxels outside Ω have code 0, and an octant without any, base 0.
        // Four consecutive offsets share a z half, so an octant.
        let mut top = [0u8; 8];
        for (q, c) in self.code.chunks_exact(4).enumerate() {
            let o = octant(4 * q);
            top[o] = top[o].max(c[0].max(c[1]).max(c[2].max(c[3])));
        }
        let steps = (0..8).map(|o| self.base[o] as u64 + ((top[o] as u64) << self.shift[o])).max().unwrap_or(0);
        (steps as f64 * h / DEPTH_STEPS_PER_VOXEL) as f32
    }

    /// As words: origin (3), mask (16), sheet voxels (16), bases (8),
    /// shifts (2), codes (128).
    pub(super) fn to_words(&self, w: &mut Vec<u32>) {
        w.extend(self.origin.iter().map(|v| *v as u32));
        w.extend(self.inside.to_u32_words());
        w.extend(self.sheet.to_u32_words());
        w.extend(self.base);
        w.extend(self.shift.chunks(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        w.extend(self.code.chunks(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    }

    /// The inverse of [`DepthBlock::to_words`] over exactly its
    /// [`DEPTH_BLOCK_WORDS`] words.
    pub(super) fn from_words(w: &[u32]) -> Self {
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
pub(super) const DEPTH_BLOCK_WORDS: usize = 3 + 16 + 16 + 8 + 2 + LEAF_VOXELS / 4;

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
/// block slot of the tile stay in memory (1 KiB a tile).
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
    pub(super) fn write(tile: Coord, blocks: &[DepthBlock], spill: &Spill) -> Result<Self, StoreError> {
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
/// blocks around one level surface of DF, about area/64 of them, and a
/// tile's run in a bucket reads each of its blocks many times: a block
/// misses at most about once per bucket while the front crosses it (a
/// positioned read and an LZ4 frame, [`Spill::get_frame`]), which at 2048³,
/// where the front is about 1.5 times the cache, it mostly does.
const CACHE_SLOTS: usize = 1 << 17;

/// A direct-mapped cache of decoded blocks, shared by thinning's threads.
struct BlockCache {
    slots: Vec<Mutex<Option<Cached>>>,
}

/// A decoded block in the cache, with the DF of its deepest voxel (world
/// units) for [`DepthField::forget_shallower_than`].
struct Cached {
    block: Box<DepthBlock>,
    deepest: f32,
}

/// Bytes a cached block takes: the boxed block and its slot.
const CACHED_BLOCK_BYTES: u64 = (std::mem::size_of::<DepthBlock>() + std::mem::size_of::<Mutex<Option<Cached>>>()) as u64;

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
    fn slot(&self, o: Coord) -> &Mutex<Option<Cached>> {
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
    pub(super) fn new(mut blocks: Vec<DepthBlock>, voxel_size: f64) -> Self {
        blocks.sort_by_key(|b| b.origin);
        let index = BlockIndex::new(&blocks.iter().map(|b| b.origin).collect::<Vec<_>>(), LEAF_DIM);
        DepthField { voxel_size, blocks: DepthBlocks::Memory { blocks, index } }
    }

    /// The field of spilled `tiles` (any order).
    pub(super) fn spilled(mut tiles: Vec<SpilledTile>, spill: Arc<Spill>, voxel_size: f64) -> Self {
        tiles.sort_by_key(|t| t.origin);
        let index = BlockIndex::new(&tiles.iter().map(|t| t.origin).collect::<Vec<_>>(), MEDIAL_TILE);
        DepthField { voxel_size, blocks: DepthBlocks::Spilled { spill, tiles, index, cache: BlockCache::new(), error: Mutex::new(None) } }
    }

    /// The DF of a whole interior field, with the sheet test at pruning
    /// length `lambda` (voxels) at the `marked` voxels.
    pub fn from_field(field: &InteriorField, lambda: f64, marked: &VoxelSet) -> Self {
        let h = field.spec.voxel_size;
        let test = SheetTest { field, lambda };
        let blocks = field
            .blocks
            .iter()
            .map(|b| {
                let mut sheet = BitMask::<8>::new();
                for n in b.inside.iter_ones() {
                    let c = crate::tree::leaf_voxel(b.origin, n);
                    sheet.set(n, marked.contains(c) && test.is_sheet(c));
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

    /// Whether the axis is sheet-like at marked voxel `c` ([`SheetTest`];
    /// false at any other voxel, and for a spilled block that cannot be
    /// read back).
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
                if slot.as_ref().is_none_or(|c| c.block.origin != o) {
                    let (at, len) = tile.frame(s).expect("slot has a frame");
                    let mut words = [0u32; DEPTH_BLOCK_WORDS];
                    if let Err(e) = spill.get_frame(at, len, &mut words) {
                        error.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(e);
                        return None;
                    }
                    // The block a slot held gives its allocation to the
                    // newcomer.
                    let block = DepthBlock::from_words(&words);
                    let deepest = block.deepest(self.voxel_size);
                    match slot.as_mut() {
                        Some(c) => {
                            *c.block = block;
                            c.deepest = deepest;
                        }
                        None => *slot = Some(Cached { block: Box::new(block), deepest }),
                    }
                }
                Some(f(&slot.as_ref().expect("slot just filled").block, n))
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

    /// Lets the cached blocks of a spilled field whose every voxel is
    /// shallower than `d` (world units) go: thinning's front has passed
    /// them ([`crate::thinning::ThinOptions::front`]). Later reads of them
    /// read them back.
    pub fn forget_shallower_than(&self, d: f32) {
        if let DepthBlocks::Spilled { cache, .. } = &self.blocks {
            for s in &cache.slots {
                let mut slot = s.lock().unwrap_or_else(|e| e.into_inner());
                if slot.as_ref().is_some_and(|c| c.deepest < d) {
                    *slot = None;
                }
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
    pub(super) fn park(&self, points: Vec<MaPoint>) -> Result<Parked, StoreError> {
        let DepthBlocks::Spilled { spill, .. } = &self.blocks else {
            return Ok(Parked::Memory(points));
        };
        let records = points.chunks(PARK_POINTS).map(|c| spill.put(&c.iter().flat_map(MaPoint::to_words).collect::<Vec<u32>>())).collect::<Result<_, _>>()?;
        Ok(Parked::Spilled { n: points.len(), records })
    }

    /// The points [`DepthField::park`] put aside, in their order.
    pub(super) fn unpark(&self, parked: Parked) -> Result<Vec<MaPoint>, StoreError> {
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
pub(super) enum Parked {
    Memory(Vec<MaPoint>),
    Spilled { n: usize, records: Vec<crate::store::SpillRef> },
}

#[cfg(test)]
mod tests {
    use super::*;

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
            let deepest = inside.iter_ones().map(|n| b.get(n, h)).fold(f32::MIN, f32::max);
            assert_eq!(b.deepest(h), deepest, "slope {slope}");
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
            let (inside, mut df) = block(|c| (c[0] + 2 * c[1] + c[2] + 300) as f32 * 0.1);
            // Deeper block by block.
            df.iter_mut().for_each(|d| *d += k as f32);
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
        let tiles: Vec<SpilledTile> = by_tile.iter().rev().map(|(t, bs)| SpilledTile::write(*t, bs, &spill).unwrap()).collect();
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
        // The front passes the shallower half of the blocks: they leave the
        // cache, the others stay.
        let mut depths: Vec<f32> = mem.blocks().unwrap().iter().map(|b| b.deepest(h)).collect();
        depths.sort_by(f32::total_cmp);
        let cut = depths[20];
        assert!(depths[19] < cut);
        disk.forget_shallower_than(cut);
        // Damage every record; blocks still cached read fine, the others fail.
        for at in (0..spill.len()).step_by(7) {
            spill.damage(at);
        }
        for b in mem.blocks().unwrap() {
            let c = crate::tree::leaf_voxel(b.origin, 0);
            if b.deepest(h) < cut {
                assert_eq!(disk.get(c), None, "a block the front passed is read back");
            } else {
                assert_eq!(disk.get(c), mem.get(c), "a block the front has not passed stays");
            }
        }
        assert!(disk.take_error().is_some());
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
