//! Sparse voxel sets: 8³ blocks of bits keyed by block origin, in ascending
//! origin order. The medial axis, the medial zone and the domain are all
//! voxel sets; topology works on them without a dense grid.

use std::collections::BTreeMap;

use crate::tree::{align, leaf_offset, BitMask, Coord, Tree, LEAF_DIM, LEAF_VOXELS};

/// A set of voxels, stored as 8³ bit blocks (block origin → bits in
/// [`leaf_offset`] order). Empty blocks are never stored. Full blocks (most
/// of a solid) are kept as runs along z without bits: one map entry for a
/// row of full blocks, not one (of 28 bytes) per block.
///
/// The form is canonical: every run is maximal (no full block, stored
/// alone or in a run, sits right after a run on its row), so sets with the
/// same voxels are stored alike and compare equal however they were built.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct VoxelSet {
    blocks: BTreeMap<Coord, Block>,
}

/// One stored entry: `n` full blocks from its key along +z, or some of one
/// block's bits (never all, never none).
#[derive(Clone, Debug, PartialEq, Eq)]
enum Block {
    Full(u32),
    Bits(Box<BitMask<8>>),
}

impl Block {
    /// The blocks this entry stands for, and the bits each of them holds.
    #[inline]
    fn run(&self) -> (u32, &BitMask<8>) {
        match self {
            Block::Full(n) => (*n, &FULL),
            Block::Bits(b) => (1, b),
        }
    }
}

/// One entry of [`VoxelSet::entries`].
#[derive(Clone, Copy, Debug)]
pub enum Entry<'a> {
    /// This many full blocks from the entry's origin along +z.
    Full(u32),
    /// One block's bits: some set, not all.
    Bits(&'a BitMask<8>),
}

/// The bits of a full block, for [`VoxelSet::blocks`].
static FULL: BitMask<8> = BitMask { words: [u64::MAX; 8] };

/// The offsets of a 27-neighbourhood in [`VoxelSet::neighbourhood`]'s order.
const N27: [[i32; 3]; 27] = {
    let mut d = [[0; 3]; 27];
    let mut n = 0;
    while n < 27 {
        d[n] = [n as i32 / 9 - 1, n as i32 / 3 % 3 - 1, n as i32 % 3 - 1];
        n += 1;
    }
    d
};

/// Block `k` of the run from `o` along z.
#[inline]
fn along(o: Coord, k: u32) -> Coord {
    [o[0], o[1], o[2] + LEAF_DIM * k as i32]
}

/// Where block `o` is stored.
enum Place {
    /// Nowhere: the block is empty.
    Absent,
    /// In the run keyed `key`.
    Run { key: Coord, n: u32 },
    /// As bits under its own origin.
    Bits,
}

impl VoxelSet {
    /// The empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// The entry holding block `o` (aligned), if any. A run covering `o` is
    /// the last entry at or before it: entries never overlap.
    #[inline]
    fn entry(&self, o: Coord) -> Option<(&Coord, &Block)> {
        self.blocks.range(..=o).next_back().filter(|(k, b)| match b {
            Block::Bits(_) => **k == o,
            &&Block::Full(n) => k[0] == o[0] && k[1] == o[1] && i64::from(o[2]) < i64::from(k[2]) + i64::from(LEAF_DIM) * i64::from(n),
        })
    }

    /// Where block `o` (aligned) is stored.
    #[inline]
    fn place(&self, o: Coord) -> Place {
        match self.entry(o) {
            None => Place::Absent,
            Some((_, Block::Bits(_))) => Place::Bits,
            Some((k, &Block::Full(n))) => Place::Run { key: *k, n },
        }
    }

    /// The bits of block `o` as stored, when not empty.
    #[inline]
    fn find(&self, o: Coord) -> Option<&BitMask<8>> {
        self.entry(o).map(|(_, b)| match b {
            Block::Bits(b) => &**b,
            Block::Full(_) => &FULL,
        })
    }

    /// Stores block `o`, not stored before, as full: it joins the run
    /// ending just before it and the run starting just after it.
    fn insert_full(&mut self, o: Coord) {
        let mut key = o;
        let mut n = 1;
        if let Some((k, &Block::Full(m))) = self.blocks.range(..o).next_back() {
            if k[0] == o[0] && k[1] == o[1] && k[2] + LEAF_DIM * m as i32 == o[2] {
                key = *k;
                n += m;
            }
        }
        if o[2] <= i32::MAX - LEAF_DIM {
            let next = along(o, 1);
            if let Some(&Block::Full(m)) = self.blocks.get(&next) {
                self.blocks.remove(&next);
                n += m;
            }
        }
        self.blocks.insert(key, Block::Full(n));
    }

    /// Adds voxel `c`.
    pub fn insert(&mut self, c: Coord) {
        let mut one = BitMask::<8>::new();
        one.set(leaf_offset(c), true);
        self.insert_block(align(c, LEAF_DIM), &one);
    }

    /// Removes voxel `c`.
    pub fn remove(&mut self, c: Coord) {
        let o = align(c, LEAF_DIM);
        match self.place(o) {
            Place::Absent => {}
            Place::Bits => {
                let Some(Block::Bits(bits)) = self.blocks.get_mut(&o) else { unreachable!("a bits entry at its origin") };
                bits.set(leaf_offset(c), false);
                if bits.is_empty() {
                    self.blocks.remove(&o);
                }
            }
            Place::Run { key, n } => {
                // Split the run: the blocks before `o`, `o` as bits, the rest.
                let at = ((o[2] - key[2]) / LEAF_DIM) as u32;
                if at == 0 {
                    self.blocks.remove(&key);
                } else {
                    self.blocks.insert(key, Block::Full(at));
                }
                if at + 1 < n {
                    self.blocks.insert(along(key, at + 1), Block::Full(n - at - 1));
                }
                let mut bits = FULL.clone();
                bits.set(leaf_offset(c), false);
                self.blocks.insert(o, Block::Bits(Box::new(bits)));
            }
        }
    }

    /// Whether voxel `c` is in the set.
    #[inline]
    pub fn contains(&self, c: Coord) -> bool {
        self.find(align(c, LEAF_DIM)).is_some_and(|b| b.get(leaf_offset(c)))
    }

    /// Bit `n` set when `c + offsets[n]` is in the set (at most 32
    /// offsets, each coordinate within one block of `c`), each block
    /// looked up once: a voxel's 27-neighbourhood or a cell's corners
    /// cost one to eight lookups rather than one per voxel.
    #[inline]
    pub fn gather(&self, c: Coord, offsets: &[[i32; 3]]) -> u32 {
        debug_assert!(offsets.len() <= 32);
        let mut seen: [(Coord, Option<&BitMask<8>>); 8] = [([i32::MIN; 3], None); 8];
        let mut n_seen = 0;
        let mut m = 0u32;
        for (n, d) in offsets.iter().enumerate() {
            let p = [c[0] + d[0], c[1] + d[1], c[2] + d[2]];
            let o = align(p, LEAF_DIM);
            let block = match seen[..n_seen].iter().find(|(k, _)| *k == o) {
                Some(&(_, b)) => b,
                None => {
                    let b = self.find(o);
                    if n_seen < seen.len() {
                        seen[n_seen] = (o, b);
                        n_seen += 1;
                    }
                    b
                }
            };
            if block.is_some_and(|b| b.get(leaf_offset(p))) {
                m |= 1 << n;
            }
        }
        m
    }

    /// The 4³ voxels from `lo` up: bit `x·16 + y·4 + z` set when
    /// `lo + (x, y, z)` is in the set. One lookup per block the box meets
    /// (one to eight), and a row of four voxels along z at a time.
    #[inline]
    pub fn cube4(&self, lo: Coord) -> u64 {
        let o = align(lo, LEAF_DIM);
        let l = [0, 1, 2].map(|a| (lo[a] - o[a]) as usize);
        // A second block along an axis where the box crosses into it.
        let mut blocks: [[[Option<&BitMask<8>>; 2]; 2]; 2] = [[[None; 2]; 2]; 2];
        for (i, plane) in blocks.iter_mut().enumerate().take(1 + (l[0] > 4) as usize) {
            for (j, row) in plane.iter_mut().enumerate().take(1 + (l[1] > 4) as usize) {
                for (k, b) in row.iter_mut().enumerate().take(1 + (l[2] > 4) as usize) {
                    let d = LEAF_DIM;
                    *b = self.find([o[0] + d * i as i32, o[1] + d * j as i32, o[2] + d * k as i32]);
                }
            }
        }
        let mut m = 0u64;
        for x in 0..4 {
            let (i, wx) = ((l[0] + x) >> 3, (l[0] + x) & 7);
            for y in 0..4 {
                let (j, wy) = ((l[1] + y) >> 3, (l[1] + y) & 7);
                let byte = |k: usize| blocks[i][j][k].map_or(0, |b| b.words[wx] >> (wy * 8) & 0xFF);
                let row = if l[2] <= 4 { byte(0) >> l[2] } else { byte(0) >> l[2] | byte(1) << (8 - l[2]) };
                m |= (row & 0xF) << (x * 16 + y * 4);
            }
        }
        m
    }

    /// The 27-neighbourhood of `c`: bit `(dx+1)·9 + (dy+1)·3 + (dz+1)` set
    /// when `c + (dx, dy, dz)` is in the set (the layout of thinning's
    /// simple-point test).
    #[inline]
    pub fn neighbourhood(&self, c: Coord) -> u32 {
        self.gather(c, &N27)
    }

    /// Adds every voxel of block `origin` that is set in `bits`.
    pub fn insert_block(&mut self, origin: Coord, bits: &BitMask<8>) {
        debug_assert_eq!(align(origin, LEAF_DIM), origin);
        if bits.is_empty() {
            return;
        }
        match self.place(origin) {
            Place::Run { .. } => {}
            Place::Absent if bits.is_full() => self.insert_full(origin),
            Place::Absent => {
                self.blocks.insert(origin, Block::Bits(Box::new(bits.clone())));
            }
            Place::Bits => {
                let Some(Block::Bits(b)) = self.blocks.get_mut(&origin) else { unreachable!("a bits entry at its origin") };
                for (w, x) in b.words.iter_mut().zip(bits.words) {
                    *w |= x;
                }
                if b.is_full() {
                    self.blocks.remove(&origin);
                    self.insert_full(origin);
                }
            }
        }
    }

    /// The bits of block `origin` (all clear when absent).
    pub fn block(&self, origin: Coord) -> BitMask<8> {
        self.find(origin).cloned().unwrap_or_default()
    }

    /// Non-empty blocks, ascending by origin.
    pub fn blocks(&self) -> impl Iterator<Item = (Coord, &BitMask<8>)> + '_ {
        self.blocks.iter().flat_map(|(o, b)| {
            let (n, bits) = b.run();
            (0..n).map(move |k| (along(*o, k), bits))
        })
    }

    /// The set as stored, ascending by origin: runs of full blocks along
    /// +z (maximal) and single blocks that are neither empty nor full.
    /// Work over these grows with the set's surface, not its volume.
    pub fn entries(&self) -> impl Iterator<Item = (Coord, Entry<'_>)> + '_ {
        self.blocks.iter().map(|(o, b)| {
            let e = match b {
                Block::Full(n) => Entry::Full(*n),
                Block::Bits(b) => Entry::Bits(b),
            };
            (*o, e)
        })
    }

    /// Number of voxels.
    pub fn len(&self) -> u64 {
        self.blocks
            .values()
            .map(|b| match b {
                Block::Full(n) => *n as u64 * LEAF_VOXELS as u64,
                Block::Bits(b) => b.count_ones() as u64,
            })
            .sum()
    }

    /// True when the set has no voxel.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Every voxel, ascending by block then by offset.
    pub fn iter(&self) -> impl Iterator<Item = Coord> + '_ {
        self.blocks().flat_map(|(o, b)| b.iter_ones().map(move |n| crate::tree::leaf_voxel(o, n)))
    }

    /// The voxels for which `keep` holds, in [`VoxelSet::iter`]'s order,
    /// tested entry by entry in parallel (a run of full blocks is one
    /// entry, so what is held besides the result follows the surface).
    pub fn par_filter(&self, keep: impl Fn(Coord) -> bool + Sync) -> Vec<Coord> {
        use rayon::prelude::*;
        let entries: Vec<(Coord, &Block)> = self.blocks.iter().map(|(o, b)| (*o, b)).collect();
        let keep = &keep;
        entries
            .par_iter()
            .flat_map_iter(|&(o, b)| {
                let (n, bits) = b.run();
                (0..n).flat_map(move |k| bits.iter_ones().map(move |i| crate::tree::leaf_voxel(along(o, k), i))).filter(move |&c| keep(c))
            })
            .collect()
    }

    /// Inclusive bounding box, `None` when empty. Visits the voxels of
    /// partial blocks only; a full block is its corners.
    pub fn bbox(&self) -> Option<(Coord, Coord)> {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        let mut grow = |c: Coord| {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        };
        for (o, b) in &self.blocks {
            match b {
                &Block::Full(n) => {
                    grow(*o);
                    grow([o[0] + (LEAF_DIM - 1), o[1] + (LEAF_DIM - 1), o[2] + (LEAF_DIM * n as i32 - 1)]);
                }
                Block::Bits(bits) => bits.iter_ones().for_each(|n| grow(crate::tree::leaf_voxel(*o, n))),
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }

    /// Voxels in both sets.
    pub fn intersection(&self, o: &VoxelSet) -> VoxelSet {
        let mut r = VoxelSet::new();
        for (k, b) in self.blocks() {
            if let Some(c) = o.find(k) {
                let mut m = BitMask::<8>::new();
                for i in 0..8 {
                    m.words[i] = b.words[i] & c.words[i];
                }
                r.insert_block(k, &m);
            }
        }
        r
    }

    /// Voxels of `self` not in `o`.
    pub fn difference(&self, o: &VoxelSet) -> VoxelSet {
        let mut r = VoxelSet::new();
        for (k, b) in self.blocks() {
            let c = o.block(k);
            let mut m = BitMask::<8>::new();
            for i in 0..8 {
                m.words[i] = b.words[i] & !c.words[i];
            }
            r.insert_block(k, &m);
        }
        r
    }

    /// Adds every voxel of the cube of edge `span` (a multiple of 8) at
    /// `origin` (block-aligned): one run per row of blocks along z.
    pub fn insert_region(&mut self, origin: Coord, span: i32) {
        let n = (span / LEAF_DIM) as u32;
        for x in (0..span).step_by(LEAF_DIM as usize) {
            for y in (0..span).step_by(LEAF_DIM as usize) {
                self.insert_full_run([origin[0] + x, origin[1] + y, origin[2]], n);
            }
        }
    }

    /// Adds the `n` full blocks from `o` (aligned) along +z. When none of
    /// them is stored yet they go in as one run, joined to the runs that
    /// end right before and start right after it (the canonical form);
    /// otherwise block by block.
    fn insert_full_run(&mut self, o: Coord, n: u32) {
        if n == 0 {
            return;
        }
        let last = along(o, n - 1);
        let free = matches!(self.place(o), Place::Absent) && self.blocks.range(o..=last).next().is_none();
        if !free {
            for k in 0..n {
                self.insert_block(along(o, k), &BitMask::full());
            }
            return;
        }
        let (mut key, mut len) = (o, n);
        if let Some((k, &Block::Full(m))) = self.blocks.range(..o).next_back() {
            if k[0] == o[0] && k[1] == o[1] && k[2] + LEAF_DIM * m as i32 == o[2] {
                key = *k;
                len += m;
            }
        }
        if last[2] <= i32::MAX - LEAF_DIM {
            let next = along(last, 1);
            if let Some(&Block::Full(m)) = self.blocks.get(&next) {
                self.blocks.remove(&next);
                len += m;
            }
        }
        self.blocks.insert(key, Block::Full(len));
    }

    /// The 8³ blocks of a level set's lower node where it is ≤ 0 (leaves
    /// and tiles), appended to `out` as (origin, voxels); the part of
    /// [`VoxelSet::inside_of`] one lower node contributes.
    pub fn inside_blocks_of_lower(lo: &crate::tree::LowerNode, out: &mut Vec<(Coord, BitMask<8>)>) {
        for ls in 0..crate::tree::LOWER_SLOTS {
            match lo.child(ls) {
                None => {
                    if lo.values[ls] <= 0.0 {
                        out.push((lo.slot_origin(ls), BitMask::<8>::full()));
                    }
                }
                Some(leaf) => {
                    let mut m = BitMask::<8>::new();
                    for n in 0..LEAF_VOXELS {
                        m.set(n, leaf.values[n] <= 0.0);
                    }
                    if !m.is_empty() {
                        out.push((leaf.origin, m));
                    }
                }
            }
        }
    }

    /// The voxels where a level set is ≤ 0, tiles included: the solid is
    /// closed, so a voxel exactly on the surface (value 0) is inside.
    pub fn inside_of(tree: &Tree) -> VoxelSet {
        let mut s = VoxelSet::new();
        let mut blocks = Vec::new();
        for up in &tree.uppers {
            for slot in 0..crate::tree::UPPER_SLOTS {
                match up.child(slot) {
                    None => {
                        if up.values[slot] <= 0.0 {
                            s.insert_region(up.slot_origin(slot), crate::tree::LOWER_SPAN);
                        }
                    }
                    Some(lo) => {
                        blocks.clear();
                        Self::inside_blocks_of_lower(lo, &mut blocks);
                        for (o, m) in &blocks {
                            s.insert_block(*o, m);
                        }
                    }
                }
            }
        }
        assert!(tree.root_tiles.iter().all(|t| t.value > 0.0), "inside root tiles (4096³) are not supported");
        s
    }

    /// The active voxels of a tree (leaf voxels; active tiles expanded).
    pub fn active_of(tree: &Tree) -> VoxelSet {
        let mut s = VoxelSet::new();
        tree.for_each_active(|c, span, _| {
            if span == 1 {
                s.insert(c);
            } else {
                s.insert_region(c, span);
            }
        });
        s
    }

    /// Whether a level set has any voxel below `-floor` (in a leaf or a
    /// tile): a solid with volume, not only surface voxels (distance 0, as
    /// on a flat sheet, written as `-floor`: [`crate::distance::inside_floor`]).
    /// Visits the nodes, not the voxels of tiles.
    pub fn any_strictly_inside(tree: &Tree, floor: f32) -> bool {
        let deep = |v: f32| v < -floor;
        tree.root_tiles.iter().any(|t| deep(t.value))
            || tree.uppers.iter().any(|up| {
                (0..crate::tree::UPPER_SLOTS).any(|s| up.child(s).is_none() && deep(up.values[s]))
                    || up.children.iter().any(|lo| {
                        (0..crate::tree::LOWER_SLOTS).any(|s| lo.child(s).is_none() && deep(lo.values[s]))
                            || lo.children.iter().any(|l| l.values.iter().any(|&v| deep(v)))
                    })
            })
    }

    /// [`VoxelSet::inside_of`] for a tree read from a file, checked first:
    /// the background must be a positive distance (else every voxel beyond
    /// the tree's nodes would be inside), no 4096³ root tile may be inside,
    /// and the box of the blocks holding inside voxels may count at most
    /// `max_blocks` 8³ blocks (the topology passes take memory in
    /// proportion to it). The checks look at the tree's nodes only, before
    /// any set is built.
    pub fn inside_of_checked(tree: &Tree, max_blocks: u64) -> Result<VoxelSet, SetError> {
        let bg = tree.background;
        if !(bg > 0.0) {
            return Err(SetError::Background(bg));
        }
        if let Some(t) = tree.root_tiles.iter().find(|t| !(t.value > 0.0)) {
            return Err(SetError::InsideRootTile(t.origin, t.value));
        }
        let mut b = BlockBox::default();
        for up in &tree.uppers {
            for slot in 0..crate::tree::UPPER_SLOTS {
                match up.child(slot) {
                    None if up.values[slot] <= 0.0 => b.region(up.slot_origin(slot), crate::tree::LOWER_SPAN),
                    None => {}
                    Some(lo) => {
                        for ls in 0..crate::tree::LOWER_SLOTS {
                            match lo.child(ls) {
                                None if lo.values[ls] <= 0.0 => b.region(lo.slot_origin(ls), LEAF_DIM),
                                None => {}
                                Some(leaf) if leaf.values.iter().any(|&v| v <= 0.0) => b.region(leaf.origin, LEAF_DIM),
                                Some(_) => {}
                            }
                        }
                    }
                }
            }
        }
        b.check(max_blocks)?;
        Ok(Self::inside_of(tree))
    }

    /// [`VoxelSet::active_of`] with the box check of
    /// [`VoxelSet::inside_of_checked`] made first, on the tree's nodes.
    pub fn active_of_checked(tree: &Tree, max_blocks: u64) -> Result<VoxelSet, SetError> {
        let mut b = BlockBox::default();
        for l in tree.leaves().filter(|l| !l.active.is_empty()) {
            b.region(l.origin, LEAF_DIM);
        }
        tree.for_each_active(|c, span, _| {
            if span > 1 {
                b.region(c, span);
            }
        });
        b.check(max_blocks)?;
        Ok(Self::active_of(tree))
    }
}

/// Why the voxels of a tree read from a file cannot be taken as a set.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum SetError {
    /// A level set's background that is not a positive distance.
    #[error("the level set's background is {0}, not a positive distance: every voxel outside its nodes would be inside")]
    Background(f32),
    /// An inside 4096³ tile at the root.
    #[error("the 4096³ root tile at {0:?} is inside (value {1}); inside root tiles are not supported")]
    InsideRootTile(Coord, f32),
    /// The voxels' box is beyond the limit.
    #[error(
        "its voxels span a box of {} × {} × {} blocks of 8³ ({blocks} in all), too large for the topology passes (at most {limit} blocks)",
        dims[0], dims[1], dims[2]
    )]
    TooLarge {
        /// Blocks along each axis.
        dims: [u64; 3],
        /// Their product.
        blocks: u128,
        /// The largest product allowed.
        limit: u64,
    },
}

/// The box of some block origins, in block units.
#[derive(Default)]
struct BlockBox {
    range: Option<(Coord, Coord)>,
}

impl BlockBox {
    fn grow(&mut self, o: Coord) {
        self.range = Some(match self.range {
            None => (o, o),
            Some((lo, hi)) => ([0, 1, 2].map(|k| lo[k].min(o[k])), [0, 1, 2].map(|k| hi[k].max(o[k]))),
        });
    }

    /// The blocks of the cube of edge `span` (a multiple of 8) at `origin`.
    fn region(&mut self, origin: Coord, span: i32) {
        self.grow(origin);
        self.grow(origin.map(|c| c + (span - LEAF_DIM)));
    }

    fn dims(&self) -> [u64; 3] {
        match self.range {
            None => [0; 3],
            Some((lo, hi)) => [0, 1, 2].map(|k| ((hi[k] as i64 - lo[k] as i64) / LEAF_DIM as i64 + 1) as u64),
        }
    }

    fn blocks(&self) -> u128 {
        self.dims().iter().map(|&d| d as u128).product()
    }

    fn check(&self, limit: u64) -> Result<(), SetError> {
        let blocks = self.blocks();
        if blocks > limit as u128 {
            return Err(SetError::TooLarge { dims: self.dims(), blocks, limit });
        }
        Ok(())
    }
}

impl VoxelSet {
    /// The voxels `c` of the box `lo..=hi` where `f(c)` holds (a rasterizer
    /// for analytic shapes), built block by block.
    pub fn from_fn(lo: Coord, hi: Coord, mut f: impl FnMut(Coord) -> bool) -> VoxelSet {
        let mut s = VoxelSet::new();
        let (blo, bhi) = (align(lo, LEAF_DIM), align(hi, LEAF_DIM));
        for bx in (blo[0]..=bhi[0]).step_by(LEAF_DIM as usize) {
            for by in (blo[1]..=bhi[1]).step_by(LEAF_DIM as usize) {
                for bz in (blo[2]..=bhi[2]).step_by(LEAF_DIM as usize) {
                    let mut m = BitMask::<8>::new();
                    for n in 0..LEAF_VOXELS {
                        let c = [bx + (n >> 6) as i32, by + ((n >> 3) & 7) as i32, bz + (n & 7) as i32];
                        if (0..3).all(|a| c[a] >= lo[a] && c[a] <= hi[a]) && f(c) {
                            m.set(n, true);
                        }
                    }
                    s.insert_block([bx, by, bz], &m);
                }
            }
        }
        s
    }
}

/// The voxels of block `o` (aligned) inside the box `lo..=hi`.
pub fn box_mask(o: Coord, lo: Coord, hi: Coord) -> BitMask<8> {
    // Offsets of the box along each axis within the block, as 0..=7.
    let span = |a: usize| -> Option<(i32, i32)> {
        let (a0, a1) = ((lo[a] - o[a]).max(0), (hi[a] - o[a]).min(LEAF_DIM - 1));
        (a0 <= a1).then_some((a0, a1))
    };
    let mut m = BitMask::<8>::new();
    let (Some(x), Some(y), Some(z)) = (span(0), span(1), span(2)) else { return m };
    // A z row is one byte; a word is one x.
    let row = ((0xFFu64 >> (7 - (z.1 - z.0))) << z.0) & 0xFF;
    let mut word = 0u64;
    for ly in y.0..=y.1 {
        word |= row << (ly * 8);
    }
    for lx in x.0..=x.1 {
        m.words[lx as usize] = word;
    }
    m
}

impl VoxelSet {
    /// Calls `f` with every non-empty block of the set that meets the box
    /// `lo..=hi`, its bits restricted to the box; stops at the first
    /// `false`. One lookup per block of the box: meant for boxes thin
    /// along an axis (the faces of a shard).
    fn each_in_box(&self, lo: Coord, hi: Coord, mut f: impl FnMut(Coord, BitMask<8>) -> bool) {
        let (blo, bhi) = (align(lo, LEAF_DIM), align(hi, LEAF_DIM));
        for bx in (blo[0]..=bhi[0]).step_by(LEAF_DIM as usize) {
            for by in (blo[1]..=bhi[1]).step_by(LEAF_DIM as usize) {
                for bz in (blo[2]..=bhi[2]).step_by(LEAF_DIM as usize) {
                    let o = [bx, by, bz];
                    let Some(b) = self.find(o) else { continue };
                    let mut m = box_mask(o, lo, hi);
                    for w in 0..8 {
                        m.words[w] &= b.words[w];
                    }
                    if !m.is_empty() && !f(o, m) {
                        return;
                    }
                }
            }
        }
    }

    /// Whether any voxel of the set lies in the box `lo..=hi`.
    pub fn meets_box(&self, lo: Coord, hi: Coord) -> bool {
        let mut any = false;
        self.each_in_box(lo, hi, |_, _| {
            any = true;
            false
        });
        any
    }

    /// The voxels of the set in the box `lo..=hi`.
    pub fn within(&self, lo: Coord, hi: Coord) -> VoxelSet {
        let mut out = VoxelSet::new();
        self.each_in_box(lo, hi, |o, m| {
            out.insert_block(o, &m);
            true
        });
        out
    }

    /// Calls `f` with every voxel in ascending coordinate order (x, then
    /// y, then z: the order of a sorted `Vec<Coord>`, which [`VoxelSet::iter`]'s
    /// block-by-block order is not), reading the set a plane of blocks at a
    /// time.
    pub fn for_each_ascending(&self, mut f: impl FnMut(Coord)) {
        let mut blocks = self.blocks().peekable();
        let mut plane: Vec<(Coord, &BitMask<8>)> = Vec::new();
        while let Some(&(first, _)) = blocks.peek() {
            // The blocks of one x, ascending by (y, z), then each run of
            // one y among them.
            plane.clear();
            while let Some(b) = blocks.next_if(|(o, _)| o[0] == first[0]) {
                plane.push(b);
            }
            let rows: Vec<&[(Coord, &BitMask<8>)]> = plane.chunk_by(|a, b| a.0[1] == b.0[1]).collect();
            for lx in 0..LEAF_DIM as usize {
                for row in &rows {
                    for ly in 0..LEAF_DIM as usize {
                        for &(o, b) in row.iter() {
                            let mut zs = (b.words[lx] >> (ly * 8)) & 0xFF;
                            while zs != 0 {
                                let lz = zs.trailing_zeros() as i32;
                                zs &= zs - 1;
                                f([o[0] + lx as i32, o[1] + ly as i32, o[2] + lz]);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Adds every voxel of `o`: its runs of full blocks as runs where none
    /// of their blocks is stored yet.
    pub fn extend_from(&mut self, o: &VoxelSet) {
        for (k, b) in &o.blocks {
            match b {
                Block::Full(n) => self.insert_full_run(*k, *n),
                Block::Bits(b) => self.insert_block(*k, b),
            }
        }
    }

    /// The set split into its rim and its interior: the interior is its
    /// full blocks whose 26 neighbour blocks are all full, the rim all the
    /// rest. Anything within a voxel of the interior lies in the set, so a
    /// one-voxel dilation of the set is that of the rim with the interior
    /// blocks full. The rim grows with the surface; the interior is kept as
    /// runs.
    pub fn rim_and_interior(&self) -> (VoxelSet, VoxelSet) {
        let l = i64::from(LEAF_DIM);
        let (mut rim, mut interior) = (VoxelSet::new(), VoxelSet::new());
        for (o, b) in &self.blocks {
            let &Block::Full(n) = b else {
                rim.blocks.insert(*o, b.clone());
                continue;
            };
            let (lo, hi) = (i64::from(o[2]), i64::from(o[2]) + l * i64::from(n));
            // Where all three blocks at z − 8, z, z + 8 are full: in this
            // column, the run less a block at either end; in each of the 8
            // columns around, its full runs less a block at either end.
            let mut inner = vec![(lo + l, hi - l)];
            for d in 0..9 {
                let (dx, dy) = (d / 3 - 1, d % 3 - 1);
                if (dx, dy) == (0, 0) || inner.is_empty() {
                    continue;
                }
                let (x, y) = (i64::from(o[0]) + l * dx, i64::from(o[1]) + l * dy);
                let (Ok(x), Ok(y)) = (i32::try_from(x), i32::try_from(y)) else {
                    inner.clear();
                    continue;
                };
                let runs = self.full_runs_meeting([x, y], lo - l, hi + l);
                inner = intersect(&inner, &runs.iter().map(|&(a, b)| (a + l, b - l)).collect::<Vec<_>>());
            }
            // The rest of the run is rim.
            let mut z = lo;
            for (a, b) in inner.into_iter().filter(|(a, b)| a < b) {
                put_run(&mut rim, [o[0], o[1]], z, a);
                put_run(&mut interior, [o[0], o[1]], a, b);
                z = b;
            }
            put_run(&mut rim, [o[0], o[1]], z, hi);
        }
        (rim, interior)
    }

    /// The runs of full blocks of column `xy` that meet z in `lo..hi`, as
    /// (start, end) along z, ascending.
    fn full_runs_meeting(&self, xy: [i32; 2], lo: i64, hi: i64) -> Vec<(i64, i64)> {
        let clamp = |z: i64| z.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
        let (from, to) = ([xy[0], xy[1], clamp(lo)], [xy[0], xy[1], clamp(hi)]);
        let before = self.blocks.range(..from).next_back().filter(|(k, _)| k[0] == xy[0] && k[1] == xy[1]);
        before
            .into_iter()
            .chain(self.blocks.range(from..to))
            .filter_map(|(k, b)| match b {
                &Block::Full(n) => Some((i64::from(k[2]), i64::from(k[2]) + i64::from(LEAF_DIM) * i64::from(n))),
                Block::Bits(_) => None,
            })
            .filter(|&(a, b)| b > lo && a < hi)
            .collect()
    }
}

/// The intersection of two ascending lists of disjoint intervals.
fn intersect(a: &[(i64, i64)], b: &[(i64, i64)]) -> Vec<(i64, i64)> {
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() && j < b.len() {
        let (lo, hi) = (a[i].0.max(b[j].0), a[i].1.min(b[j].1));
        if lo < hi {
            out.push((lo, hi));
        }
        if a[i].1 < b[j].1 {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// Stores the full blocks of column `xy` from `lo` to `hi` (aligned,
/// exclusive) in `set` as one run, where nothing of that column is stored
/// next to them.
fn put_run(set: &mut VoxelSet, xy: [i32; 2], lo: i64, hi: i64) {
    if lo < hi {
        set.blocks.insert([xy[0], xy[1], lo as i32], Block::Full(((hi - lo) / i64::from(LEAF_DIM)) as u32));
    }
}

impl FromIterator<Coord> for VoxelSet {
    fn from_iter<I: IntoIterator<Item = Coord>>(it: I) -> Self {
        let mut s = VoxelSet::new();
        for c in it {
            s.insert(c);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rim_and_interior_split_the_set_at_full_neighbourhoods() {
        let (mut rng, mut inner) = (crate::test_util::Rng::new(9), 0);
        for case in 0..12 {
            // Solid boxes of random size and place (some of several blocks
            // a side), with a few scattered holes, terraces and a stray
            // voxel.
            let mut s = VoxelSet::new();
            for _ in 0..3 {
                let o = [0; 3].map(|_: i32| (rng.next() % 48) as i32 - 24);
                let n = [0; 3].map(|_: i32| 8 + (rng.next() % 40) as i32);
                s.extend_from(&VoxelSet::from_fn(o, [o[0] + n[0] - 1, o[1] + n[1] - 1, o[2] + n[2] - 1], |_| rng.unit() > 0.00003));
            }
            // Terraces: neighbouring columns of blocks end at other heights.
            let step = [0; 2].map(|_: i32| 4 + (rng.next() % 12) as i32);
            s.extend_from(&VoxelSet::from_fn([40, 40, -30], [80, 80, 40], |p| p[2] < (p[0] / 8) * step[0] - (p[1] / 8) * step[1]));
            s.insert([90, 0, -90]);
            let (rim, interior) = s.rim_and_interior();
            let mut both = rim.clone();
            both.extend_from(&interior);
            assert_eq!(both, s, "case {case}");
            assert!(rim.intersection(&interior).is_empty());
            // Block by block: interior exactly where the block and its 26
            // neighbours are full.
            for (o, b) in s.blocks() {
                let all_full = (0..27).all(|d| {
                    let n = [o[0] + LEAF_DIM * (d / 9 - 1), o[1] + LEAF_DIM * (d / 3 % 3 - 1), o[2] + LEAF_DIM * (d % 3 - 1)];
                    s.block(n).is_full()
                });
                assert_eq!(interior.block(o).is_full(), all_full, "case {case}, block {o:?}");
                assert_eq!(rim.block(o), if all_full { BitMask::new() } else { b.clone() });
            }
            assert!(interior.blocks().all(|(o, b)| b.is_full() && s.block(o).is_full()));
            inner += interior.len();
        }
        assert!(inner > 0, "no interior blocks in the sample");
    }

    #[test]
    fn a_cube_of_four_holds_the_voxels_it_covers() {
        // Random voxels, a full run of blocks and negative coordinates, so
        // that boxes meet one to eight blocks, full and partial.
        let mut rng = crate::test_util::Rng::new(4);
        let mut s = VoxelSet::from_fn([-20, -20, -20], [19, 19, 19], |_| rng.unit() < 0.3);
        s.extend_from(&VoxelSet::from_fn([0, 0, -16], [7, 7, 15], |_| true));
        let mut seen = 0;
        for x in -22..20 {
            for y in -22..20 {
                for z in (-22..20).step_by(3) {
                    let m = s.cube4([x, y, z]);
                    for n in 0..64 {
                        let p = [x + n / 16, y + n / 4 % 4, z + n % 4];
                        assert_eq!(m >> n & 1 == 1, s.contains(p), "box at {:?}, voxel {p:?}", [x, y, z]);
                    }
                    seen += m.count_ones();
                }
            }
        }
        assert!(seen > 0);
    }

    #[test]
    fn a_parallel_filter_keeps_the_order_of_iter() {
        let mut rng = crate::test_util::Rng::new(5);
        let mut s = VoxelSet::from_fn([-30, -9, -30], [29, 9, 29], |_| rng.unit() < 0.2);
        s.extend_from(&VoxelSet::from_fn([0, 0, 0], [15, 15, 31], |_| true));
        assert!(s.entries().any(|(_, e)| matches!(e, Entry::Full(n) if n > 1)), "no run of full blocks in the sample");
        let keep = |c: Coord| (c[0] * 7 + c[1] * 3 - c[2]).rem_euclid(5) == 0;
        let want: Vec<Coord> = s.iter().filter(|&c| keep(c)).collect();
        assert!(want.len() > 1000);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        assert_eq!(pool.install(|| s.par_filter(keep)), want);
    }

    #[test]
    fn ascending_order_is_the_sorted_order_of_the_voxels() {
        let mut rng = crate::test_util::Rng::new(5);
        let mut s = VoxelSet::new();
        // Scattered voxels over several blocks along every axis, negative
        // coordinates, and a run of full blocks.
        for _ in 0..3000 {
            s.insert([0, 1, 2].map(|_| (rng.next() % 40) as i32 - 20));
        }
        s.insert_region([8, -16, 0], 16);
        let mut sorted: Vec<Coord> = s.iter().collect();
        sorted.sort_unstable();
        let mut seen = Vec::new();
        s.for_each_ascending(|c| seen.push(c));
        assert_eq!(seen, sorted);
        let mut none = Vec::new();
        VoxelSet::new().for_each_ascending(|c| none.push(c));
        assert!(none.is_empty());
    }

    #[test]
    fn a_gathered_neighbourhood_is_membership_voxel_by_voxel() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Bits blocks, full runs along z and empty blocks side by side.
        let mut s = VoxelSet::new();
        for x in -9..9 {
            for y in -9..9 {
                for z in -20..20 {
                    if (z > 0 && z < 16) || rng.random_bool(0.4) {
                        s.insert([x, y, z]);
                    }
                }
            }
        }
        let cell: Vec<[i32; 3]> = (0..8).map(|i| [i >> 2 & 1, i >> 1 & 1, i & 1]).collect();
        for x in -10..10 {
            for y in -10..10 {
                for z in -21..21 {
                    let c = [x, y, z];
                    let one_by_one =
                        |ds: &[[i32; 3]]| ds.iter().enumerate().map(|(n, d)| u32::from(s.contains([x + d[0], y + d[1], z + d[2]])) << n).sum::<u32>();
                    assert_eq!(s.neighbourhood(c), one_by_one(&N27), "{c:?}");
                    assert_eq!(s.gather(c, &cell), one_by_one(&cell), "{c:?}");
                }
            }
        }
    }

    #[test]
    fn insert_remove_iterate() {
        let mut s: VoxelSet = [[0, 0, 0], [-1, 7, 8], [3, 3, 3]].into_iter().collect();
        assert_eq!(s.len(), 3);
        assert!(s.contains([-1, 7, 8]) && !s.contains([-1, 7, 9]));
        s.remove([3, 3, 3]);
        assert_eq!(s.iter().collect::<Vec<_>>(), vec![[-1, 7, 8], [0, 0, 0]]);
        assert_eq!(s.bbox(), Some(([-1, 0, 0], [0, 7, 8])));
        let t: VoxelSet = [[0, 0, 0]].into_iter().collect();
        assert_eq!(s.difference(&t).len(), 1);
        assert_eq!(s.intersection(&t).len(), 1);
    }

    #[test]
    fn regions_go_in_as_runs() {
        // The same set as block by block, merged with the runs around it.
        let mut by_block = VoxelSet::new();
        let mut by_run = VoxelSet::new();
        for (o, span) in [([0, 0, 0], 16), ([0, 0, 16], 8), ([0, 0, -8], 8), ([8, 8, 8], 32)] {
            for x in (0..span).step_by(8) {
                for y in (0..span).step_by(8) {
                    for z in (0..span).step_by(8) {
                        by_block.insert_block([o[0] + x, o[1] + y, o[2] + z], &BitMask::full());
                    }
                }
            }
            by_run.insert_region(o, span);
        }
        assert_canonical(&by_run);
        assert_eq!(by_run, by_block);
        // Over blocks already there, and at the top of the coordinate range.
        let mut s: VoxelSet = [[1, 2, 3], [9, 9, 20]].into_iter().collect();
        s.insert_region([0, 0, 0], 32);
        assert_canonical(&s);
        assert_eq!(s.len(), 32 * 32 * 32);
        let top = i32::MAX - 7;
        let mut s = VoxelSet::new();
        s.insert_region([0, 0, top], 8);
        s.insert_region([0, 0, top - 8], 8);
        assert_canonical(&s);
        assert_eq!((s.len(), s.bbox()), (1024, Some(([0, 0, top - 8], [7, 7, i32::MAX]))));
    }

    #[test]
    fn trees_from_files_are_checked_before_any_set_is_built() {
        let limit = 1 << 20;
        let mut t = Tree::new(0.5);
        t.set_voxel([3, 4, 5], -0.25, true);
        t.set_voxel([100, -60, 9], 0.25, true);
        assert_eq!(VoxelSet::inside_of_checked(&t, limit).unwrap(), VoxelSet::inside_of(&t));
        assert_eq!(VoxelSet::active_of_checked(&t, limit).unwrap(), VoxelSet::active_of(&t));
        // The box of the blocks is what is limited: 13 × 9 × 2 blocks here.
        assert_eq!(VoxelSet::active_of_checked(&t, 234).map(|s| s.len()), Ok(2));
        let e = VoxelSet::active_of_checked(&t, 233).unwrap_err();
        assert_eq!(e, SetError::TooLarge { dims: [13, 9, 2], blocks: 234, limit: 233 });
        // Voxels at both ends of the range: a box of 2^29 blocks a side.
        let mut far = Tree::new(0.5);
        far.set_voxel([i32::MIN; 3], -0.25, true);
        far.set_voxel([i32::MAX; 3], -0.25, true);
        let e = VoxelSet::inside_of_checked(&far, limit).unwrap_err();
        assert!(matches!(e, SetError::TooLarge { dims: [d, _, _], .. } if d == 1 << 29), "{e:?}");
        assert!(e.to_string().contains("too large"), "{e}");
        assert!(VoxelSet::active_of_checked(&far, limit).is_err());
        // A level set's background must be a positive distance.
        for bg in [0.0, -0.5, f32::NAN] {
            let mut t = Tree::new(bg);
            t.set_voxel([0, 0, 0], -0.25, true);
            assert!(matches!(VoxelSet::inside_of_checked(&t, limit), Err(SetError::Background(_))), "{bg}");
        }
        // Inside tiles count by the blocks they cover.
        let lower = crate::tree::LowerNode::filled([0, 0, 0], -0.5);
        let tiles = Tree::from_lowers(0.5, vec![lower], &[]);
        assert_eq!(VoxelSet::inside_of_checked(&tiles, 4096).map(|s| s.len()), Ok(128 * 128 * 128));
        assert!(VoxelSet::inside_of_checked(&tiles, 4095).is_err());
        assert!(VoxelSet::any_strictly_inside(&tiles, 1e-3) && VoxelSet::any_strictly_inside(&t, 1e-3));
        let mut surface = Tree::new(0.5);
        surface.set_voxel([0, 0, 0], -1e-3, true);
        assert!(!VoxelSet::any_strictly_inside(&surface, 1e-3) && !VoxelSet::any_strictly_inside(&Tree::new(0.5), 1e-3));
    }

    /// Runs stay maximal whatever the order of the edits.
    fn assert_canonical(s: &VoxelSet) {
        let mut last_run_end: Option<[i64; 3]> = None;
        for (k, b) in &s.blocks {
            if let Block::Full(n) = b {
                assert!(*n >= 1);
                assert_ne!(last_run_end, Some(k.map(i64::from)), "run at {k:?} continues the one before");
            }
            if let Block::Bits(bits) = b {
                assert!(!bits.is_empty() && !bits.is_full(), "bits entry at {k:?} empty or full");
            }
            last_run_end = match b {
                Block::Full(n) => Some([k[0].into(), k[1].into(), i64::from(k[2]) + i64::from(LEAF_DIM) * i64::from(*n)]),
                Block::Bits(_) => None,
            };
        }
        // A full bits block right after a run would also be a missed merge;
        // none exists since bits are never full.
    }

    proptest::proptest! {
        /// Random block and voxel edits on a few rows of blocks, in any
        /// order, against a brute-force set: same voxels, same block
        /// queries, and the canonical form (so equal sets compare equal).
        #[test]
        fn runs_match_a_brute_force_set(ops in proptest::collection::vec((0u8..4, 0i32..3, 0i32..2, 0i32..12, 0usize..512), 1..120)) {
            let mut s = VoxelSet::new();
            let mut brute = std::collections::BTreeSet::new();
            for &(op, x, y, z, n) in &ops {
                let o = [8 * x - 8, 8 * y, 8 * z - 40];
                let c = crate::tree::leaf_voxel(o, n);
                match op {
                    0 => {
                        s.insert_block(o, &BitMask::full());
                        brute.extend((0..512).map(|m| crate::tree::leaf_voxel(o, m)));
                    }
                    1 => {
                        s.insert(c);
                        brute.insert(c);
                    }
                    2 => {
                        s.remove(c);
                        brute.remove(&c);
                    }
                    _ => {
                        // Fill the block's other voxels one by one: it must
                        // turn into (part of) a run.
                        for m in 0..512 {
                            s.insert(crate::tree::leaf_voxel(o, m));
                            brute.insert(crate::tree::leaf_voxel(o, m));
                        }
                    }
                }
                assert_canonical(&s);
            }
            proptest::prop_assert_eq!(s.len(), brute.len() as u64);
            // Ascending by block, then by offset: sorted, it is the brute set.
            let mut voxels: Vec<Coord> = s.iter().collect();
            voxels.sort();
            proptest::prop_assert!(voxels == brute.iter().copied().collect::<Vec<_>>(), "voxels differ");
            let rebuilt: VoxelSet = brute.iter().rev().copied().collect();
            proptest::prop_assert_eq!(&rebuilt, &s);
            for x in -2..4 {
                for z in -7..8 {
                    let o = [8 * x - 8, 0, 8 * z - 40];
                    let mut m = BitMask::<8>::new();
                    for k in 0..512 {
                        m.set(k, brute.contains(&crate::tree::leaf_voxel(o, k)));
                    }
                    proptest::prop_assert_eq!(s.block(o), m.clone());
                    proptest::prop_assert_eq!(s.contains(crate::tree::leaf_voxel(o, 77)), m.get(77));
                }
            }
            let blocks: Vec<Coord> = s.blocks().map(|(o, _)| o).collect();
            proptest::prop_assert!(blocks.windows(2).all(|w| w[0] < w[1]), "blocks ascending");
        }
    }

    /// Full blocks are stored as a tag: filling a block bit by bit, or whole,
    /// or by two halves gives equal sets, and removing a voxel of a full block
    /// keeps the other 511.
    #[test]
    fn full_blocks_are_tags() {
        let by_voxel: VoxelSet = (0..512).map(|n| crate::tree::leaf_voxel([8, -8, 0], n)).collect();
        let mut whole = VoxelSet::new();
        whole.insert_block([8, -8, 0], &BitMask::full());
        let mut halves = VoxelSet::new();
        let (mut a, mut b) = (BitMask::<8>::new(), BitMask::<8>::new());
        for n in 0..512 {
            if n % 2 == 0 {
                a.set(n, true)
            } else {
                b.set(n, true)
            }
        }
        halves.insert_block([8, -8, 0], &a);
        halves.insert_block([8, -8, 0], &b);
        assert_eq!(by_voxel, whole);
        assert_eq!(halves, whole);
        assert!(matches!(whole.blocks.get(&[8, -8, 0]), Some(Block::Full(1))));
        assert_eq!(whole.len(), 512);
        // The box of full and partial blocks, against the voxels'.
        let mut mixed = whole.clone();
        mixed.insert([-3, 20, 5]);
        mixed.insert([30, -9, -1]);
        let brute = mixed.iter().fold(([i32::MAX; 3], [i32::MIN; 3]), |(lo, hi), c| ([0, 1, 2].map(|a| lo[a].min(c[a])), [0, 1, 2].map(|a| hi[a].max(c[a]))));
        assert_eq!(mixed.bbox(), Some(brute));
        assert_eq!(whole.bbox(), Some(([8, -8, 0], [15, -1, 7])));
        whole.remove([9, -3, 7]);
        assert_eq!(whole.len(), 511);
        assert!(!whole.contains([9, -3, 7]) && whole.contains([9, -3, 6]));
        whole.insert([9, -3, 7]);
        assert_eq!(whole, by_voxel);
        assert_eq!(whole.difference(&halves).len(), 0);
        assert_eq!(whole.intersection(&halves).len(), 512);
        assert_eq!(whole.block([8, -8, 0]), BitMask::full());
    }
}
