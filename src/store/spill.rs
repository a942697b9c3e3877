//! Trees whose leaves wait on disk: a scratch file of compressed records
//! ([`Spill`]) and a tree that keeps only its upper levels and leaf masks
//! in memory ([`SpilledTree`]).
//!
//! A spill is written once and read back in tree order, lower node by lower
//! node, by the VDB writer and the cache. Reads are positioned reads
//! (`pread`), not a memory map, so what has been read does not stay
//! resident: a spilled tree costs the process its skeleton (node masks and
//! tile values, 16 KiB per 128³ lower node) and 64 bytes per leaf, where
//! the tree in memory costs 2.1 KiB per leaf.

use std::borrow::Cow;
use std::fs::{File, OpenOptions};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};

use xxhash_rust::xxh3::xxh3_64;

use super::{io_err, StoreError, ZSTD_LEVEL};
use crate::tree::{BitMask, Coord, Leaf, LowerNode, Tree, LEAF_VOXELS};

/// Where one record of a [`Spill`] lies, with the checksum of its bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpillRef {
    offset: u64,
    len: u64,
    raw_len: u64,
    checksum: u64,
}

/// A new, empty file in `dir` for this process alone, opened for reading
/// and writing and unlinked at once (`.medzone-{what}-{pid}-{n}.tmp`, the
/// name it had): its space goes back when the handle is dropped or the
/// process dies, even by SIGKILL, and nothing is left behind.
pub fn scratch_file(dir: &Path, what: &str) -> Result<(PathBuf, File), StoreError> {
    let n = SPILL_SERIAL.fetch_add(1, Relaxed);
    let path = dir.join(format!(".medzone-{what}-{}-{n}.tmp", std::process::id()));
    let file = OpenOptions::new().read(true).write(true).create_new(true).open(&path).map_err(io_err(&path))?;
    std::fs::remove_file(&path).map_err(io_err(&path))?;
    Ok((path, file))
}

/// A scratch file of compressed records (zstd; LZ4 for the small frames
/// of [`Spill::put_frames`]). Its name is unlinked as soon
/// as it is created, so the space goes back when the handle is dropped or
/// the process dies, even by SIGKILL, and nothing is left behind. Records
/// are appended from any thread and read back with positioned reads; each
/// is checked against an xxh3 checksum of its raw bytes.
pub struct Spill {
    path: PathBuf,
    file: File,
    end: Mutex<u64>,
}

static SPILL_SERIAL: AtomicU64 = AtomicU64::new(0);

impl Spill {
    /// A new, empty spill file in `dir` (a hidden name holding the process
    /// id, so runs sharing a folder never collide).
    pub fn create_in(dir: &Path) -> Result<Self, StoreError> {
        let (path, file) = scratch_file(dir, "spill")?;
        Ok(Spill { path, file, end: Mutex::new(0) })
    }

    /// The path the file was created at (already unlinked).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes written so far.
    pub fn len(&self) -> u64 {
        *self.end.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends `bytes` at the end (the place is taken under the lock, the
    /// write done outside it); returns where they start.
    fn append(&self, bytes: &[u8]) -> Result<u64, StoreError> {
        let offset = {
            let mut end = self.end.lock().unwrap_or_else(|e| e.into_inner());
            let at = *end;
            *end += bytes.len() as u64;
            at
        };
        self.file.write_all_at(bytes, offset).map_err(io_err(&self.path))?;
        Ok(offset)
    }

    /// Appends the words `data`, compressed.
    pub fn put(&self, data: &[u32]) -> Result<SpillRef, StoreError> {
        let raw: &[u8] = bytemuck::cast_slice(data);
        let frame = with_codec(|c| c.compress.compress(raw)).map_err(io_err(&self.path))?;
        let offset = self.append(&frame)?;
        Ok(SpillRef { offset, len: frame.len() as u64, raw_len: raw.len() as u64, checksum: xxh3_64(raw) })
    }

    /// Appends `frames` as one record of separately compressed frames, each
    /// carrying the xxh3 of its words, so that one frame can be read back
    /// alone ([`Spill::get_frame`]) while the caller keeps only the record's
    /// offset and the frames' lengths (frame `i` starts at the offset plus
    /// the lengths before it). Frames are LZ4 blocks, not zstd: they are
    /// small and read back one at a time in an inner loop (thinning's DF
    /// blocks), where zstd's per-frame set-up costs more than the decoding.
    pub fn put_frames<'a>(&self, frames: impl IntoIterator<Item = &'a [u32]>) -> Result<(u64, Vec<u32>), StoreError> {
        let mut record = Vec::new();
        let mut lens = Vec::new();
        let mut raw = Vec::new();
        for words in frames {
            raw.clear();
            raw.extend_from_slice(bytemuck::cast_slice(words));
            let sum = xxh3_64(&raw);
            raw.extend_from_slice(&sum.to_le_bytes());
            let frame = lz4_flex::block::compress(&raw);
            lens.push(frame.len() as u32);
            record.extend_from_slice(&frame);
        }
        Ok((self.append(&record)?, lens))
    }

    /// Fills `out` with the words of the frame of `len` bytes at `offset`
    /// written by [`Spill::put_frames`] (as many as `out` holds), checked
    /// against its checksum. Reads through buffers of this thread's, so a
    /// frame costs one positioned read and no allocation.
    pub fn get_frame(&self, offset: u64, len: u32, out: &mut [u32]) -> Result<(), StoreError> {
        thread_local! {
            static BUFFERS: std::cell::RefCell<(Vec<u8>, Vec<u8>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
        }
        let corrupt = |what: &str| StoreError::Corrupt { what: what.into(), path: self.path.clone(), offset };
        BUFFERS.with(|cell| {
            let (frame, raw) = &mut *cell.borrow_mut();
            frame.resize(len as usize, 0);
            self.file.read_exact_at(frame, offset).map_err(io_err(&self.path))?;
            let raw_len = 4 * out.len() + 8;
            raw.resize(raw_len, 0);
            match lz4_flex::block::decompress_into(frame, raw) {
                Ok(n) if n == raw_len => {}
                Ok(_) => return Err(corrupt("spill frame has the wrong size")),
                Err(_) => return Err(corrupt("spill frame does not decompress")),
            }
            let (data, sum) = raw.split_at(4 * out.len());
            if xxh3_64(data).to_le_bytes() != sum {
                return Err(corrupt("spill frame fails its checksum"));
            }
            fill_le_words(out, data);
            Ok(())
        })
    }

    /// Flips bits of byte `at` of the file (tests of damaged spills).
    #[cfg(test)]
    pub(crate) fn damage(&self, at: u64) {
        let mut b = [0u8];
        self.file.read_exact_at(&mut b, at).unwrap();
        self.file.write_all_at(&[b[0] ^ 0x40], at).unwrap();
    }

    /// The words of record `r`, checked.
    pub fn get(&self, r: &SpillRef) -> Result<Vec<u32>, StoreError> {
        let corrupt = |what: &str| StoreError::Corrupt { what: what.into(), path: self.path.clone(), offset: r.offset };
        let mut frame = vec![0u8; r.len as usize];
        self.file.read_exact_at(&mut frame, r.offset).map_err(io_err(&self.path))?;
        let raw = with_codec(|c| c.decompress.decompress(&frame, r.raw_len as usize)).map_err(|_| corrupt("spill record does not decompress"))?;
        if raw.len() as u64 != r.raw_len || raw.len() % 4 != 0 || xxh3_64(&raw) != r.checksum {
            return Err(corrupt("spill record fails its checksum"));
        }
        Ok(le_words(&raw))
    }
}

/// Little-endian `u32` words of `bytes` (a multiple of 4 long).
fn le_words(bytes: &[u8]) -> Vec<u32> {
    let mut out = vec![0; bytes.len() / 4];
    fill_le_words(&mut out, bytes);
    out
}

/// Fills `out` with the little-endian `u32` words of `bytes` (4 bytes a word).
fn fill_le_words(out: &mut [u32], bytes: &[u8]) {
    for (w, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *w = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
}

/// A thread's zstd contexts: creating one per record costs more than
/// decoding a small one.
struct Codec {
    compress: zstd::bulk::Compressor<'static>,
    decompress: zstd::bulk::Decompressor<'static>,
}

/// Runs `f` with this thread's [`Codec`].
fn with_codec<T>(f: impl FnOnce(&mut Codec) -> std::io::Result<T>) -> std::io::Result<T> {
    thread_local! {
        static CODEC: std::cell::RefCell<Option<Codec>> = const { std::cell::RefCell::new(None) };
    }
    CODEC.with(|cell| {
        let mut slot = cell.borrow_mut();
        if slot.is_none() {
            *slot = Some(Codec { compress: zstd::bulk::Compressor::new(ZSTD_LEVEL)?, decompress: zstd::bulk::Decompressor::new()? });
        }
        f(slot.as_mut().expect("codec just made"))
    })
}

/// Words of one spilled leaf: its values (the mask stays in memory).
const LEAF_WORDS: usize = LEAF_VOXELS;

/// One lower node's leaves on disk.
struct SpilledLower {
    /// Active masks of its leaves, in slot order.
    masks: Vec<BitMask<8>>,
    /// Their values, `None` when the node has no leaves.
    values: Option<SpillRef>,
}

/// A lower node with its leaves taken out and written to `spill`: the
/// hollow node (no children, masks unchanged) and what [`SpilledTree`]
/// needs to bring the leaves back.
pub struct HollowLower {
    node: LowerNode,
    leaves: SpilledLower,
}

impl HollowLower {
    /// Writes the leaves of `node` to `spill` and drops them from memory.
    pub fn new(mut node: LowerNode, spill: &Spill) -> Result<Self, StoreError> {
        let children = std::mem::take(&mut node.children);
        let masks = children.iter().map(|l| l.active.clone()).collect();
        let values = if children.is_empty() {
            None
        } else {
            let mut w = Vec::with_capacity(children.len() * LEAF_WORDS);
            for leaf in &children {
                w.extend(leaf.values.iter().map(|v| v.to_bits()));
            }
            Some(spill.put(&w)?)
        };
        Ok(HollowLower { node, leaves: SpilledLower { masks, values } })
    }

    /// The node's origin.
    pub fn origin(&self) -> Coord {
        self.node.origin
    }
}

/// A tree whose leaves live in a [`Spill`]: the root, upper and lower
/// nodes (masks and tile values) stay in memory, with each leaf's active
/// mask; leaf values are read back one lower node at a time. The figures
/// the VDB writer asks for (active voxels, bounding box, leaves) are kept.
pub struct SpilledTree {
    skeleton: Tree,
    lowers: Vec<SpilledLower>,
    spill: Arc<Spill>,
    active_voxels: u64,
    active_bbox: Option<(Coord, Coord)>,
    leaves: usize,
}

impl SpilledTree {
    /// Spills every leaf of `tree` to `spill`.
    pub fn new(tree: Tree, spill: Arc<Spill>) -> Result<Self, StoreError> {
        let (active_voxels, active_bbox) = (tree.active_voxel_count(), tree.active_bbox());
        let mut skeleton = tree;
        let mut lowers = Vec::new();
        for up in &mut skeleton.uppers {
            for low in &mut up.children {
                let hollow = HollowLower::new(std::mem::replace(low, LowerNode::filled(low.origin, 0.0)), &spill)?;
                *low = hollow.node;
                lowers.push(hollow.leaves);
            }
        }
        let leaves = lowers.iter().map(|l| l.masks.len()).sum();
        Ok(SpilledTree { skeleton, lowers, spill, active_voxels, active_bbox, leaves })
    }

    /// Assembles a spilled tree from hollow lower nodes (any order) and
    /// 128³ tiles, as [`Tree::from_lowers`] does.
    pub fn from_hollow(background: f32, lowers: Vec<HollowLower>, tiles: &[(Coord, f32, bool)], spill: Arc<Spill>) -> Self {
        let mut by_origin: std::collections::HashMap<Coord, SpilledLower> = Default::default();
        let mut nodes = Vec::with_capacity(lowers.len());
        for h in lowers {
            by_origin.insert(h.node.origin, h.leaves);
            nodes.push(h.node);
        }
        let skeleton = Tree::from_lowers(background, nodes, tiles);
        let lowers: Vec<SpilledLower> = skeleton.lowers().map(|l| by_origin.remove(&l.origin).expect("every hollow node is in the tree")).collect();
        let leaves = lowers.iter().map(|l| l.masks.len()).sum();
        let mut t = SpilledTree { skeleton, lowers, spill, active_voxels: 0, active_bbox: None, leaves };
        t.active_voxels = t.count_active();
        t.active_bbox = t.bbox();
        t
    }

    fn count_active(&self) -> u64 {
        let leaf: u64 = self.lowers.iter().flat_map(|l| &l.masks).map(|m| m.count_ones() as u64).sum();
        leaf + self.skeleton.active_voxel_count()
    }

    fn bbox(&self) -> Option<(Coord, Coord)> {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        let mut grow = |c: Coord, span: i32| {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a] + (span - 1));
            }
        };
        if let Some((a, b)) = self.skeleton.active_bbox() {
            grow(a, 1);
            grow(b, 1);
        }
        for (node, l) in self.skeleton.lowers().zip(&self.lowers) {
            for (slot, m) in node.child_mask.iter_ones().zip(&l.masks) {
                let o = node.slot_origin(slot);
                for n in m.iter_ones() {
                    grow(crate::tree::leaf_voxel(o, n), 1);
                }
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }

    /// The tree without its leaves (lower nodes have no children; their
    /// child masks still name the leaves).
    pub fn skeleton(&self) -> &Tree {
        &self.skeleton
    }

    /// The active masks of the leaves of the `i`-th lower node (file order).
    pub fn leaf_masks(&self, i: usize) -> &[BitMask<8>] {
        &self.lowers[i].masks
    }

    /// The leaves of the `i`-th lower node (file order), read back.
    pub fn load_leaves(&self, i: usize) -> Result<Vec<Leaf>, StoreError> {
        let node = self.skeleton.lowers().nth(i).expect("lower node index in range");
        self.leaves_of(node, &self.lowers[i])
    }

    fn leaves_of(&self, node: &LowerNode, l: &SpilledLower) -> Result<Vec<Leaf>, StoreError> {
        let Some(r) = &l.values else { return Ok(Vec::new()) };
        let words = self.spill.get(r)?;
        if words.len() != l.masks.len() * LEAF_WORDS {
            return Err(StoreError::Corrupt { what: "spilled lower node of the wrong size".into(), path: self.spill.path.clone(), offset: r.offset });
        }
        Ok(node
            .child_mask
            .iter_ones()
            .zip(&l.masks)
            .zip(words.chunks_exact(LEAF_WORDS))
            .map(|((slot, m), w)| {
                let mut leaf = Leaf::filled(node.slot_origin(slot), 0.0);
                for (v, b) in leaf.values.iter_mut().zip(w) {
                    *v = f32::from_bits(*b);
                }
                leaf.active = m.clone();
                leaf
            })
            .collect())
    }

    /// Visits the lower nodes in file order with their leaves read back.
    pub fn for_each_lower(&self, mut f: impl FnMut(&LowerNode, Vec<Leaf>) -> Result<(), StoreError>) -> Result<(), StoreError> {
        for (node, l) in self.skeleton.lowers().zip(&self.lowers) {
            f(node, self.leaves_of(node, l)?)?;
        }
        Ok(())
    }

    /// The whole tree back in memory.
    pub fn to_tree(&self) -> Result<Tree, StoreError> {
        let mut t = Tree { background: self.skeleton.background, root_tiles: self.skeleton.root_tiles.clone(), uppers: Vec::new() };
        let mut lowers = self.lowers.iter();
        for up in &self.skeleton.uppers {
            let mut u = crate::tree::UpperNode::filled(up.origin, t.background);
            u.child_mask = up.child_mask.clone();
            u.value_mask = up.value_mask.clone();
            u.values = up.values.clone();
            for node in &up.children {
                let l = lowers.next().expect("one spilled entry per lower node");
                let children = self.leaves_of(node, l)?;
                u.children.push(LowerNode {
                    origin: node.origin,
                    child_mask: node.child_mask.clone(),
                    value_mask: node.value_mask.clone(),
                    values: node.values.clone(),
                    children,
                });
            }
            t.uppers.push(u);
        }
        Ok(t)
    }

    /// Sets voxels `cs` to `value` (active or not), as [`Tree::set_voxel`]
    /// does: the lower nodes holding them are read back, changed (leaves
    /// are created from tile values where needed) and written again.
    pub fn set_voxels(&mut self, cs: &[Coord], value: f32, active: bool) -> Result<(), StoreError> {
        if cs.is_empty() {
            return Ok(());
        }
        let mut by_lower: std::collections::BTreeMap<Coord, Vec<Coord>> = Default::default();
        for &c in cs {
            by_lower.entry(crate::tree::align(c, crate::tree::LOWER_SPAN)).or_default().push(c);
        }
        let bg = self.skeleton.background;
        let root_tiles = std::mem::take(&mut self.skeleton.root_tiles);
        // Take the tree apart: hollow nodes by origin, and the 128³ tiles.
        let mut tiles = Vec::new();
        let mut hollow: std::collections::BTreeMap<Coord, HollowLower> = Default::default();
        let mut spilled = std::mem::take(&mut self.lowers).into_iter();
        for up in std::mem::take(&mut self.skeleton.uppers) {
            for slot in 0..crate::tree::UPPER_SLOTS {
                if !up.child_mask.get(slot) && (up.values[slot] != bg || up.value_mask.get(slot)) {
                    tiles.push((up.slot_origin(slot), up.values[slot], up.value_mask.get(slot)));
                }
            }
            for node in up.children {
                let leaves = spilled.next().expect("one spilled entry per lower node");
                hollow.insert(node.origin, HollowLower { node, leaves });
            }
        }
        for (o, cs) in by_lower {
            let node = match hollow.remove(&o) {
                Some(h) => {
                    let mut node = h.node;
                    node.children = self.leaves_of(&node, &h.leaves)?;
                    node
                }
                None => {
                    let tile = tiles.iter().position(|t| t.0 == o).map(|i| tiles.remove(i));
                    let (v, a) = tile.map_or((bg, false), |t| (t.1, t.2));
                    let mut node = LowerNode::filled(o, v);
                    if a {
                        node.value_mask = BitMask::full();
                    }
                    node
                }
            };
            let mut one = Tree::from_lowers(bg, vec![node], &[]);
            for c in cs {
                one.set_voxel(c, value, active);
            }
            let node = one.uppers.pop().and_then(|mut u| u.children.pop()).expect("the node just built");
            hollow.insert(o, HollowLower::new(node, &self.spill)?);
        }
        let mut rebuilt = SpilledTree::from_hollow(bg, hollow.into_values().collect(), &tiles, self.spill.clone());
        rebuilt.skeleton.root_tiles = root_tiles;
        rebuilt.active_voxels = rebuilt.count_active();
        rebuilt.active_bbox = rebuilt.bbox();
        *self = rebuilt;
        Ok(())
    }

    /// Active voxels (leaves and tiles).
    pub fn active_voxel_count(&self) -> u64 {
        self.active_voxels
    }

    /// Bounding box of the active values, inclusive.
    pub fn active_bbox(&self) -> Option<(Coord, Coord)> {
        self.active_bbox
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.leaves
    }

    /// Bytes on disk.
    pub fn spilled_bytes(&self) -> u64 {
        self.spill.len()
    }
}

/// A tree to read, whole in memory or spilled, as the VDB writer and the
/// stage cache read it: the nodes above the leaves, then the leaves one
/// lower node at a time (tree order), borrowed when they are in memory
/// and read back when they wait on disk.
pub trait LeafSource: Sync {
    /// The nodes above the leaves (a spilled tree's lower nodes have no
    /// children).
    fn skeleton(&self) -> &Tree;
    /// The whole tree, when it is in memory.
    fn in_memory(&self) -> Option<&Tree>;
    /// The leaves' active masks of lower node `i` (tree order) when they
    /// are not in its node of the skeleton.
    fn leaf_masks(&self, i: usize) -> Option<&[BitMask<8>]>;
    /// The leaves of `lower`, the skeleton's lower node `i` (tree order).
    /// Fails only when reading them back does.
    fn leaves<'a>(&'a self, lower: &'a LowerNode, i: usize) -> Result<Cow<'a, [Leaf]>, StoreError>;
    /// Bounding box of the active values, inclusive.
    fn active_bbox(&self) -> Option<(Coord, Coord)>;
    /// Number of active voxels.
    fn active_voxel_count(&self) -> u64;
    /// Number of leaves.
    fn leaf_count(&self) -> usize;
}

impl LeafSource for Tree {
    fn skeleton(&self) -> &Tree {
        self
    }
    fn in_memory(&self) -> Option<&Tree> {
        Some(self)
    }
    fn leaf_masks(&self, _i: usize) -> Option<&[BitMask<8>]> {
        None
    }
    fn leaves<'a>(&'a self, lower: &'a LowerNode, _i: usize) -> Result<Cow<'a, [Leaf]>, StoreError> {
        Ok(Cow::Borrowed(&lower.children))
    }
    fn active_bbox(&self) -> Option<(Coord, Coord)> {
        Tree::active_bbox(self)
    }
    fn active_voxel_count(&self) -> u64 {
        Tree::active_voxel_count(self)
    }
    fn leaf_count(&self) -> usize {
        Tree::leaf_count(self)
    }
}

impl LeafSource for SpilledTree {
    fn skeleton(&self) -> &Tree {
        SpilledTree::skeleton(self)
    }
    fn in_memory(&self) -> Option<&Tree> {
        None
    }
    fn leaf_masks(&self, i: usize) -> Option<&[BitMask<8>]> {
        Some(SpilledTree::leaf_masks(self, i))
    }
    fn leaves<'a>(&'a self, _lower: &'a LowerNode, i: usize) -> Result<Cow<'a, [Leaf]>, StoreError> {
        self.load_leaves(i).map(Cow::Owned)
    }
    fn active_bbox(&self) -> Option<(Coord, Coord)> {
        SpilledTree::active_bbox(self)
    }
    fn active_voxel_count(&self) -> u64 {
        SpilledTree::active_voxel_count(self)
    }
    fn leaf_count(&self) -> usize {
        SpilledTree::leaf_count(self)
    }
}

/// A tree owned whole in memory, or spilled.
pub enum TreeData {
    /// The whole tree in memory.
    Memory(Tree),
    /// Upper levels and leaf masks in memory, leaf values on disk.
    Spilled(SpilledTree),
}

impl TreeData {
    /// The tree to read, wherever its leaves are.
    pub fn as_ref(&self) -> &dyn LeafSource {
        match self {
            TreeData::Memory(t) => t,
            TreeData::Spilled(t) => t,
        }
    }

    /// The tree in memory, if it is there.
    pub fn in_memory(&self) -> Option<&Tree> {
        match self {
            TreeData::Memory(t) => Some(t),
            TreeData::Spilled(_) => None,
        }
    }

    /// Sets voxels `cs` to `value` ([`Tree::set_voxel`] /
    /// [`SpilledTree::set_voxels`]).
    pub fn set_voxels(&mut self, cs: &[Coord], value: f32, active: bool) -> Result<(), StoreError> {
        match self {
            TreeData::Memory(t) => {
                for &c in cs {
                    t.set_voxel(c, value, active);
                }
                Ok(())
            }
            TreeData::Spilled(t) => t.set_voxels(cs, value, active),
        }
    }

    /// The whole tree in memory: this one, or a spilled one's leaves read
    /// back. Fails only when reading them does.
    pub fn into_memory(self) -> Result<Tree, StoreError> {
        match self {
            TreeData::Memory(t) => Ok(t),
            TreeData::Spilled(t) => t.to_tree(),
        }
    }

    /// Moves the leaves to `spill` (no-op when already spilled).
    pub fn spill(&mut self, spill: &Arc<Spill>) -> Result<(), StoreError> {
        if let TreeData::Memory(t) = self {
            let tree = std::mem::replace(t, Tree::new(t.background));
            *self = TreeData::Spilled(SpilledTree::new(tree, spill.clone())?);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_tree() -> Tree {
        let mut t = Tree::new(3.0);
        for (i, c) in [[0, 0, 0], [5, 9, -3], [130, 2, 7], [-200, 40, 900], [4100, 0, 0]].into_iter().enumerate() {
            t.set_voxel(c, i as f32 - 2.0, true);
            t.set_voxel([c[0] + 1, c[1], c[2]], -(i as f32), false);
        }
        t
    }

    #[test]
    fn spilled_trees_come_back_whole() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Arc::new(Spill::create_in(dir.path()).unwrap());
        let tree = sample_tree();
        let (count, bbox, leaves) = (tree.active_voxel_count(), tree.active_bbox(), tree.leaf_count());
        let s = SpilledTree::new(tree.clone(), spill.clone()).unwrap();
        assert_eq!((s.active_voxel_count(), s.active_bbox(), s.leaf_count()), (count, bbox, leaves));
        assert_eq!(s.skeleton().leaf_count(), 0);
        assert!(s.spilled_bytes() > 0);
        let back = s.to_tree().unwrap();
        assert_eq!(back.leaves().count(), leaves);
        for (a, b) in back.leaves().zip(tree.leaves()) {
            assert_eq!((a.origin, &a.active, &a.values[..]), (b.origin, &b.active, &b.values[..]));
        }
        // Hollow nodes assembled in any order give the same tree.
        let hollow: Vec<HollowLower> = tree.uppers.iter().flat_map(|u| u.children.iter()).rev().map(|l| HollowLower::new(l.clone(), &spill).unwrap()).collect();
        let t2 = SpilledTree::from_hollow(3.0, hollow, &[], spill.clone());
        assert_eq!((t2.active_voxel_count(), t2.active_bbox()), (count, bbox));
        let back2 = t2.to_tree().unwrap();
        assert!(back2.leaves().zip(tree.leaves()).all(|(a, b)| a.origin == b.origin && a.values[..] == b.values[..]));
        assert!(!spill.path().exists(), "the spill file has no name");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn voxels_set_in_a_spilled_tree_match_the_tree_in_memory() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Arc::new(Spill::create_in(dir.path()).unwrap());
        let mut tree = sample_tree();
        // Upper- and lower-level tiles, inside (−) and active.
        tree.uppers[0].values[5] = -3.0;
        let mut s = SpilledTree::new(tree.clone(), spill).unwrap();
        // In an existing leaf, a new leaf of an existing lower node, a lower
        // node that does not exist yet (in a tile), and a new upper node.
        let cs = [[1, 0, 0], [9, 9, 9], [0, 0, 5 * 128], [300, 300, 300], [-5000, 7, 7], [130, 2, 7]];
        for &c in &cs {
            tree.set_voxel(c, -0.5, true);
        }
        s.set_voxels(&cs, -0.5, true).unwrap();
        assert_eq!((s.active_voxel_count(), s.active_bbox(), s.leaf_count()), (tree.active_voxel_count(), tree.active_bbox(), tree.leaf_count()));
        let back = s.to_tree().unwrap();
        back.validate().unwrap();
        for c in cs.iter().chain(&[[0, 0, 0], [5, 9, -3], [0, 0, 5 * 128 + 1], [4100, 0, 0]]) {
            assert_eq!(back.probe(*c), tree.probe(*c), "at {c:?}");
        }
        assert_eq!(back.uppers.len(), tree.uppers.len());
        for (a, b) in back.leaves().zip(tree.leaves()) {
            assert_eq!((a.origin, &a.active, &a.values[..]), (b.origin, &b.active, &b.values[..]));
        }
    }

    #[test]
    fn frames_read_back_alone_and_damage_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Spill::create_in(dir.path()).unwrap();
        spill.put(&[7, 8, 9]).unwrap();
        let frames: Vec<Vec<u32>> = (0..5u32).map(|k| (0..100).map(|v| v * k + 3).collect()).collect();
        let (offset, lens) = spill.put_frames(frames.iter().map(|f| f.as_slice())).unwrap();
        assert_eq!(lens.len(), 5);
        let mut at = offset;
        let get = |at: u64, len: u32, words: usize| {
            let mut out = vec![0u32; words];
            spill.get_frame(at, len, &mut out).map(|_| out)
        };
        for (f, &len) in frames.iter().zip(&lens) {
            assert_eq!(&get(at, len, 100).unwrap(), f);
            at += len as u64;
        }
        assert_eq!(at, spill.len());
        // A wrong length, a wrong word count and a flipped byte are errors.
        assert!(get(offset, lens[0], 99).is_err());
        assert!(get(offset, lens[0], 101).is_err());
        assert!(get(offset + 1, lens[1], 100).is_err());
        spill.damage(offset + lens[0] as u64 / 2);
        assert!(matches!(get(offset, lens[0], 100), Err(StoreError::Corrupt { .. })));
        assert_eq!(get(offset + lens[0] as u64, lens[1], 100).unwrap(), frames[1]);
    }

    #[test]
    fn a_damaged_spill_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Arc::new(Spill::create_in(dir.path()).unwrap());
        let s = SpilledTree::new(sample_tree(), spill.clone()).unwrap();
        spill.damage(spill.len() / 2);
        assert!(matches!(s.to_tree(), Err(StoreError::Corrupt { .. })));
    }
}
