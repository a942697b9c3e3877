//! The archive writer. Topology and leaf buffers are two separate passes:
//! the topology pass needs only the tree's structure and leaf masks, the
//! buffer pass takes each lower node's leaves (in memory, or read back
//! from disk) in the same depth-first order, encodes them side by side and
//! writes them in that order.

use std::io::{BufWriter, Seek, SeekFrom, Write};

use super::codec::{self, MaskCompress};
use super::*;
use crate::tree::{BitMask, Leaf, LowerNode, UpperNode, LEAF_VOXELS, LOWER_SLOTS, UPPER_SLOTS};

/// OpenVDB's separator between a grid name and its uniqueness suffix.
pub(super) const NAME_SEP: char = '\u{1e}';

/// Byte offset of the UUID in the header (magic 8 + version 4 + library 8 + flag 1).
const UUID_OFFSET: u64 = 21;

/// A counting, hashing, buffered sink. Positions are relative to where the
/// archive starts; `start` converts them to absolute stream positions.
struct Sink<'a, W: Write + Seek> {
    w: BufWriter<&'a mut W>,
    start: u64,
    pos: u64,
    hash: ContentHash,
}

impl<W: Write + Seek> Sink<'_, W> {
    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.hash.update(b);
        self.pos += b.len() as u64;
        self.w.write_all(b)
    }
    fn u8(&mut self, v: u8) -> std::io::Result<()> {
        self.put(&[v])
    }
    fn u32(&mut self, v: u32) -> std::io::Result<()> {
        self.put(&v.to_le_bytes())
    }
    fn i32(&mut self, v: i32) -> std::io::Result<()> {
        self.put(&v.to_le_bytes())
    }
    fn f32(&mut self, v: f32) -> std::io::Result<()> {
        self.put(&v.to_le_bytes())
    }
    fn f64s(&mut self, v: &[f64]) -> std::io::Result<()> {
        for x in v {
            self.put(&x.to_le_bytes())?;
        }
        Ok(())
    }
    fn string(&mut self, s: &str) -> Result<(), VdbError> {
        let n = u32::try_from(s.len()).map_err(|_| VdbError::InvalidInput("string longer than 4 GiB".into()))?;
        self.u32(n)?;
        Ok(self.put(s.as_bytes())?)
    }
    fn words(&mut self, w: &[u64]) -> std::io::Result<()> {
        let mut buf = [0u8; 512];
        for chunk in w.chunks(64) {
            for (i, x) in chunk.iter().enumerate() {
                buf[i * 8..i * 8 + 8].copy_from_slice(&x.to_le_bytes());
            }
            self.put(&buf[..chunk.len() * 8])?;
        }
        Ok(())
    }
    fn abs(&self) -> u64 {
        self.start + self.pos
    }
    /// Overwrites bytes at relative position `at` (not hashed) and returns
    /// to the end.
    fn patch(&mut self, at: u64, b: &[u8]) -> std::io::Result<()> {
        self.w.seek(SeekFrom::Start(self.start + at))?;
        self.w.write_all(b)?;
        self.w.seek(SeekFrom::Start(self.start + self.pos))?;
        Ok(())
    }
}

/// A fast, deterministic 128-bit hash of the bytes written after the header
/// (not cryptographic): it names the file's contents in its UUID.
#[derive(Clone)]
struct ContentHash {
    a: u64,
    b: u64,
    tail: [u8; 8],
    tail_len: usize,
    total: u64,
}

impl ContentHash {
    fn new() -> Self {
        ContentHash { a: 0x243f_6a88_85a3_08d3, b: 0x1319_8a2e_0370_7344, tail: [0; 8], tail_len: 0, total: 0 }
    }
    #[inline]
    fn mix(&mut self, w: u64) {
        self.a = (self.a ^ w).wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(29);
        self.b = (self.b ^ w.rotate_left(32) ^ self.a).wrapping_mul(0xc2b2_ae3d_27d4_eb4f).rotate_left(31);
    }
    fn update(&mut self, mut data: &[u8]) {
        self.total += data.len() as u64;
        if self.tail_len > 0 {
            let k = (8 - self.tail_len).min(data.len());
            self.tail[self.tail_len..self.tail_len + k].copy_from_slice(&data[..k]);
            self.tail_len += k;
            data = &data[k..];
            if self.tail_len < 8 {
                return;
            }
            self.mix(u64::from_le_bytes(self.tail));
            self.tail_len = 0;
        }
        let mut chunks = data.chunks_exact(8);
        for c in &mut chunks {
            self.mix(u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        let r = chunks.remainder();
        self.tail[..r.len()].copy_from_slice(r);
        self.tail_len = r.len();
    }
    fn finish(mut self) -> [u8; 16] {
        let mut t = [0u8; 8];
        t[..self.tail_len].copy_from_slice(&self.tail[..self.tail_len]);
        let total = self.total;
        self.mix(u64::from_le_bytes(t));
        self.mix(total);
        let fin = |mut z: u64| {
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        };
        let mut out = [0u8; 16];
        out[..8].copy_from_slice(&fin(self.a ^ self.b.rotate_left(17)).to_be_bytes());
        out[8..].copy_from_slice(&fin(self.b ^ self.a.rotate_left(41)).to_be_bytes());
        out
    }
}

/// Formats 16 bytes as an RFC 9562 version-8 (vendor-specific) UUID string.
fn uuid_string(mut b: [u8; 16]) -> String {
    b[6] = (b[6] & 0x0f) | 0x80;
    b[8] = (b[8] & 0x3f) | 0x80;
    let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
    format!("{}-{}-{}-{}-{}", &hex[0..8], &hex[8..12], &hex[12..16], &hex[16..20], &hex[20..32])
}

/// Scratch buffers for encoding value blocks.
#[derive(Default)]
struct Encoder {
    flags: u32,
    /// Values go out as 16-bit halves ([`WriteOptions::half_float`]).
    half: bool,
    vals: Vec<f32>,
    sel: Vec<u64>,
    raw: Vec<u8>,
    out: Vec<u8>,
    shuffled: Vec<u8>,
}

impl Encoder {
    /// Encodes one node's value table as `io::writeCompressedValues` does:
    /// the metadata byte, inactive values, selection mask, then the (active)
    /// values through the codec. `values` has child slots already set to 0.
    fn encode(&mut self, values: &[f32], value_mask: &[u64], child_mask: Option<&[u64]>, background: f32) -> Result<&[u8], VdbError> {
        self.out.clear();
        self.vals.clear();
        let all = if self.flags & COMPRESS_ACTIVE_MASK == 0 {
            self.out.push(codec::NO_MASK_AND_ALL_VALS);
            true
        } else {
            let MaskCompress { meta, inactive } = codec::mask_compress(values, value_mask, child_mask, background);
            self.out.push(meta);
            if matches!(meta, codec::NO_MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_TWO_INACTIVE_VALS) {
                // Stored as f32 also in half files, rounded to half precision.
                let stored = |v: f32| if self.half { half_bits(v).map(codec::half_to_f32) } else { Ok(v) };
                self.out.extend_from_slice(&stored(inactive[0])?.to_le_bytes());
                if meta == codec::MASK_AND_TWO_INACTIVE_VALS {
                    self.out.extend_from_slice(&stored(inactive[1])?.to_le_bytes());
                }
            }
            if matches!(meta, codec::MASK_AND_NO_INACTIVE_VALS | codec::MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_TWO_INACTIVE_VALS) {
                codec::selection_mask(values, value_mask, inactive[1], &mut self.sel);
                for w in &self.sel {
                    self.out.extend_from_slice(&w.to_le_bytes());
                }
            }
            if meta == codec::NO_MASK_AND_ALL_VALS {
                true
            } else {
                for (wi, &w) in value_mask.iter().enumerate() {
                    let mut w = w;
                    while w != 0 {
                        let b = w.trailing_zeros() as usize;
                        w &= w - 1;
                        self.vals.push(values[wi * 64 + b]);
                    }
                }
                false
            }
        };
        let src: &[f32] = if all { values } else { &self.vals };
        self.raw.clear();
        if self.half {
            // OpenVDB's `HalfWriter` writes nothing at all for no values.
            if src.is_empty() {
                return Ok(&self.out);
            }
            self.raw.reserve(src.len() * 2);
            for &v in src {
                self.raw.extend_from_slice(&half_bits(v)?.to_le_bytes());
            }
            encode_data(&mut self.out, &self.raw, 2, self.flags, &mut self.shuffled);
        } else {
            self.raw.reserve(src.len() * 4);
            for v in src {
                self.raw.extend_from_slice(&v.to_le_bytes());
            }
            encode_data(&mut self.out, &self.raw, 4, self.flags, &mut self.shuffled);
        }
        Ok(&self.out)
    }
}

/// The largest finite half.
const HALF_MAX: f32 = 65504.0;

/// `v` as half bits, rounded to nearest (ties to even), except that a
/// negative value never becomes −0: it keeps the smallest negative half,
/// so a level set's inside stays below zero (`< 0`, as meshers read it).
///
/// # Errors
/// [`VdbError::InvalidInput`] for a finite value beyond ±65504, which a
/// half cannot hold.
fn half_bits(v: f32) -> Result<u16, VdbError> {
    if v.is_finite() && v.abs() > HALF_MAX {
        return Err(VdbError::InvalidInput(format!("value {v} does not fit in a half float (at most {HALF_MAX} in magnitude); write it without --half")));
    }
    let h = codec::f32_to_half(v);
    Ok(if v < 0.0 && h == 0x8000 { 0x8001 } else { h })
}

/// `io::writeData`: raw bytes, or an `i64` size and a zlib stream / Blosc
/// frame (negative size: raw bytes follow, when zlib does not shrink them).
/// `typesize` is the size of one value (4 for f32, 2 for halves), Blosc's
/// shuffle unit.
fn encode_data(out: &mut Vec<u8>, raw: &[u8], typesize: usize, flags: u32, shuffled: &mut Vec<u8>) {
    if flags & COMPRESS_BLOSC != 0 {
        let frame = codec::blosc_compress(raw, typesize, shuffled);
        out.extend_from_slice(&(frame.len() as i64).to_le_bytes());
        out.extend_from_slice(&frame);
    } else if flags & COMPRESS_ZIP != 0 {
        let z = codec::zlib_compress(raw);
        if z.len() < raw.len() {
            out.extend_from_slice(&(z.len() as i64).to_le_bytes());
            out.extend_from_slice(&z);
        } else {
            out.extend_from_slice(&(-(raw.len() as i64)).to_le_bytes());
            out.extend_from_slice(raw);
        }
    } else {
        out.extend_from_slice(raw);
    }
}

fn meta_value_bytes(v: &MetaValue) -> Vec<u8> {
    let mut b = Vec::new();
    match v {
        MetaValue::String(s) => b.extend_from_slice(s.as_bytes()),
        MetaValue::Bool(x) => b.push(*x as u8),
        MetaValue::Int32(x) => b.extend_from_slice(&x.to_le_bytes()),
        MetaValue::Int64(x) => b.extend_from_slice(&x.to_le_bytes()),
        MetaValue::Float(x) => b.extend_from_slice(&x.to_le_bytes()),
        MetaValue::Double(x) => b.extend_from_slice(&x.to_le_bytes()),
        MetaValue::Vec3i(x) => x.iter().for_each(|c| b.extend_from_slice(&c.to_le_bytes())),
        MetaValue::Vec3s(x) => x.iter().for_each(|c| b.extend_from_slice(&c.to_le_bytes())),
        MetaValue::Vec3d(x) => x.iter().for_each(|c| b.extend_from_slice(&c.to_le_bytes())),
        MetaValue::Other { bytes, .. } => b.extend_from_slice(bytes),
    }
    b
}

/// Writes a MetaMap: entries sorted by name (OpenVDB keeps a `std::map`);
/// for repeated names the last entry wins.
fn write_meta<W: Write + Seek>(s: &mut Sink<'_, W>, entries: &[(String, MetaValue)]) -> Result<(), VdbError> {
    let mut sorted: std::collections::BTreeMap<&str, &MetaValue> = Default::default();
    for (k, v) in entries {
        if k.is_empty() {
            return Err(VdbError::InvalidInput("metadata name is empty".into()));
        }
        sorted.insert(k, v);
    }
    s.u32(sorted.len() as u32)?;
    for (k, v) in sorted {
        s.string(k)?;
        s.string(v.type_name())?;
        let b = meta_value_bytes(v);
        s.u32(u32::try_from(b.len()).map_err(|_| VdbError::InvalidInput(format!("metadata {k:?} is too large")))?)?;
        s.put(&b)?;
    }
    Ok(())
}

fn write_transform<W: Write + Seek>(s: &mut Sink<'_, W>, t: &Transform) -> Result<(), VdbError> {
    let sc = t.scale;
    let tr = t.translation;
    if sc.iter().chain(tr.iter()).any(|x| !x.is_finite()) {
        return Err(VdbError::InvalidInput(format!("transform is not finite: {t:?}")));
    }
    // OpenVDB's ScaleMap constructor rejects |det| < 3·1e-15.
    if (sc[0] * sc[1] * sc[2]).abs() < 3e-15 {
        return Err(VdbError::InvalidInput(format!("transform scale {sc:?} is (nearly) singular")));
    }
    let uniform = sc[0] == sc[1] && sc[1] == sc[2];
    let no_translation = tr.iter().all(|&x| x == 0.0);
    let name = match (uniform, no_translation) {
        (true, true) => "UniformScaleMap",
        (true, false) => "UniformScaleTranslateMap",
        (false, _) => "ScaleTranslateMap",
    };
    s.string(name)?;
    if name != "UniformScaleMap" {
        s.f64s(&tr)?;
    }
    // The derived vectors, computed as ScaleMap's constructor does.
    let inv = sc.map(|x| 1.0 / x);
    s.f64s(&sc)?;
    s.f64s(&sc.map(f64::abs))?;
    s.f64s(&inv)?;
    s.f64s(&inv.map(|x| x * x))?;
    s.f64s(&inv.map(|x| x / 2.0))?;
    Ok(())
}

/// An estimate of OpenVDB's in-memory size of the tree (`file_mem_bytes`,
/// informational only).
fn mem_bytes_estimate(tree: &Tree, leaves: usize) -> i64 {
    const LEAF: u64 = 96 + 16 + 4 * LEAF_VOXELS as u64;
    const LOWER: u64 = 8 * LOWER_SLOTS as u64 + 2 * 512 + 16;
    const UPPER: u64 = 8 * UPPER_SLOTS as u64 + 2 * 4096 + 16;
    const ROOT_ENTRY: u64 = 64;
    let lowers: u64 = tree.uppers.iter().map(|u| u.children.len() as u64).sum();
    let total = 64 + ROOT_ENTRY * (tree.uppers.len() + tree.root_tiles.len()) as u64 + UPPER * tree.uppers.len() as u64 + LOWER * lowers + LEAF * leaves as u64;
    total as i64
}

pub(super) fn compression_string(flags: u32) -> String {
    if flags == COMPRESS_NONE {
        return "none".into();
    }
    let mut parts = Vec::new();
    if flags & COMPRESS_ZIP != 0 {
        parts.push("zip");
    }
    if flags & COMPRESS_BLOSC != 0 {
        parts.push("blosc");
    }
    if flags & COMPRESS_ACTIVE_MASK != 0 {
        parts.push("active values");
    }
    parts.join(" + ")
}

/// Unique descriptor names, as `io::Archive::write` makes them.
fn unique_names(grids: &[GridView<'_>]) -> Vec<String> {
    let mut count: std::collections::HashMap<&str, usize> = Default::default();
    for g in grids {
        *count.entry(g.name).or_default() += 1;
    }
    let mut used = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(grids.len());
    for g in grids {
        let mut name = g.name.to_string();
        if name.is_empty() || count[g.name] > 1 {
            name = format!("{}{NAME_SEP}0", g.name);
        }
        let mut n = 1;
        while used.contains(&name) {
            name = format!("{}{NAME_SEP}{n}", g.name);
            n += 1;
        }
        used.insert(name.clone());
        out.push(name);
    }
    out
}

pub(super) fn write_archive<W: Write + Seek>(w: &mut W, grids: &[GridView<'_>], opts: &WriteOptions) -> Result<(), VdbError> {
    for g in grids {
        // A spilled tree was assembled by `Tree::from_lowers`, which
        // asserts its structure; its skeleton has no leaves to check.
        if let Some(t) = g.values.in_memory() {
            t.validate().map_err(|e| VdbError::InvalidInput(format!("grid {:?}: {e}", g.name)))?;
        }
    }
    let start = w.stream_position()?;
    let mut s = Sink { w: BufWriter::with_capacity(1 << 20, w), start, pos: 0, hash: ContentHash::new() };
    let flags = opts.compression_flags();

    // Header. The UUID is patched in at the end, from the content hash.
    s.put(&MAGIC.to_le_bytes())?;
    s.u32(FILE_VERSION)?;
    s.u32(LIBRARY_VERSION.0)?;
    s.u32(LIBRARY_VERSION.1)?;
    s.u8(1)?; // hasGridOffsets
    debug_assert_eq!(s.pos, UUID_OFFSET);
    s.put(&[b'0'; 36])?;
    write_meta(&mut s, &opts.file_metadata)?;
    s.i32(i32::try_from(grids.len()).map_err(|_| VdbError::InvalidInput("too many grids".into()))?)?;

    let half = opts.half_float;
    let grid_type = if half { format!("{FLOAT_GRID_TYPE}{HALF_FLOAT_SUFFIX}") } else { FLOAT_GRID_TYPE.to_string() };
    let mut enc = Encoder { flags, half, ..Default::default() };
    for (g, uname) in grids.iter().zip(unique_names(grids)) {
        // Descriptor.
        s.string(&uname)?;
        s.string(&grid_type)?;
        s.string("")?;
        let offsets_at = s.pos;
        s.put(&[0u8; 24])?;
        let grid_pos = s.abs();
        s.u32(flags)?;

        // Grid metadata: the user's, then ours (which win).
        let mut meta = g.metadata.to_vec();
        let (bbox, voxels, leaves) = (g.values.active_bbox(), g.values.active_voxel_count(), g.values.leaf_count());
        let skeleton = g.values.skeleton();
        let (bmin, bmax) = bbox.unwrap_or(([i32::MAX; 3], [i32::MIN; 3]));
        meta.push(("class".into(), MetaValue::String(g.class.as_str().into())));
        meta.push(("name".into(), MetaValue::String(g.name.to_string())));
        meta.push(("file_bbox_min".into(), MetaValue::Vec3i(bmin)));
        meta.push(("file_bbox_max".into(), MetaValue::Vec3i(bmax)));
        meta.push(("file_compression".into(), MetaValue::String(compression_string(flags))));
        meta.push(("file_mem_bytes".into(), MetaValue::Int64(mem_bytes_estimate(skeleton, leaves))));
        meta.push(("file_voxel_count".into(), MetaValue::Int64(voxels.min(i64::MAX as u64) as i64)));
        if half {
            meta.push(("is_saved_as_half_float".into(), MetaValue::Bool(true)));
        }
        write_meta(&mut s, &meta)?;
        write_transform(&mut s, g.transform)?;

        if write_topology(&mut s, g.values, &mut enc)? {
            let block_pos = s.abs();
            let lowers: Vec<&LowerNode> = skeleton.lowers().collect();
            let mut at = 0;
            while at < lowers.len() {
                // Whole nodes while they fit, and at least one.
                let (mut end, mut leaves) = (at, 0);
                while let Some(node) = lowers.get(end) {
                    let n = node.child_mask.count_ones();
                    if end > at && leaves + n > WRITE_BATCH_LEAVES {
                        break;
                    }
                    leaves += n;
                    end += 1;
                }
                write_leaf_buffers(&mut s, g.values, &lowers, at..end, skeleton.background, &enc)?;
                at = end;
            }
            let end_pos = s.abs();
            let mut off = [0u8; 24];
            off[0..8].copy_from_slice(&(grid_pos as i64).to_le_bytes());
            off[8..16].copy_from_slice(&(block_pos as i64).to_le_bytes());
            off[16..24].copy_from_slice(&(end_pos as i64).to_le_bytes());
            s.patch(offsets_at, &off)?;
        } else {
            let end_pos = s.abs() as i64;
            let mut off = [0u8; 24];
            off[0..8].copy_from_slice(&(grid_pos as i64).to_le_bytes());
            off[8..16].copy_from_slice(&end_pos.to_le_bytes());
            off[16..24].copy_from_slice(&end_pos.to_le_bytes());
            s.patch(offsets_at, &off)?;
        }
    }
    let uuid = uuid_string(s.hash.clone().finish());
    s.patch(UUID_OFFSET, uuid.as_bytes())?;
    s.w.flush()?;
    Ok(())
}

/// Topology pass (`Tree::writeTopology`). Returns `false` for an empty root
/// (no tiles, no children), after which OpenVDB writes no buffers.
fn write_topology<W: Write + Seek>(s: &mut Sink<'_, W>, values: &dyn LeafSource, enc: &mut Encoder) -> Result<bool, VdbError> {
    let tree = values.skeleton();
    s.i32(1)?; // buffer count
    let bg = tree.background;
    // A half file stores the background rounded to half precision; mask
    // compression still compares with the full value, as OpenVDB's does.
    s.f32(if enc.half { codec::half_to_f32(half_bits(bg)?) } else { bg })?;
    s.u32(tree.root_tiles.len() as u32)?;
    s.u32(tree.uppers.len() as u32)?;
    if tree.root_tiles.is_empty() && tree.uppers.is_empty() {
        return Ok(false);
    }
    for t in &tree.root_tiles {
        for c in t.origin {
            s.i32(c)?;
        }
        s.f32(t.value)?;
        s.u8(t.active as u8)?;
    }
    let mut table: Vec<f32> = Vec::new();
    let mut lower = 0;
    for up in &tree.uppers {
        for c in up.origin {
            s.i32(c)?;
        }
        write_upper(s, up, values, &mut lower, bg, enc, &mut table)?;
    }
    Ok(true)
}

/// Copies a node's tile table with child slots set to 0, as
/// `InternalNode::writeTopology` does.
fn tile_table(values: &[f32], child_mask: &[u64], out: &mut Vec<f32>) {
    out.clear();
    out.extend_from_slice(values);
    for (wi, &w) in child_mask.iter().enumerate() {
        let mut w = w;
        while w != 0 {
            let b = w.trailing_zeros() as usize;
            w &= w - 1;
            out[wi * 64 + b] = 0.0;
        }
    }
}

/// `lower` counts the lower nodes written so far (file order), which
/// indexes a spilled tree's leaf masks.
#[allow(clippy::too_many_arguments)]
fn write_upper<W: Write + Seek>(
    s: &mut Sink<'_, W>,
    up: &UpperNode,
    values: &dyn LeafSource,
    lower: &mut usize,
    bg: f32,
    enc: &mut Encoder,
    table: &mut Vec<f32>,
) -> Result<(), VdbError> {
    s.words(&up.child_mask.words)?;
    s.words(&up.value_mask.words)?;
    tile_table(&up.values[..], &up.child_mask.words, table);
    let bytes = enc.encode(table, &up.value_mask.words, Some(&up.child_mask.words), bg)?;
    s.put(bytes)?;
    for lo in &up.children {
        let masks = values.leaf_masks(*lower);
        *lower += 1;
        write_lower(s, lo, masks, bg, enc, table)?;
    }
    Ok(())
}

/// `masks`: the leaves' active masks when they are not in `lo` (spilled).
fn write_lower<W: Write + Seek>(
    s: &mut Sink<'_, W>,
    lo: &LowerNode,
    masks: Option<&[BitMask<8>]>,
    bg: f32,
    enc: &mut Encoder,
    table: &mut Vec<f32>,
) -> Result<(), VdbError> {
    s.words(&lo.child_mask.words)?;
    s.words(&lo.value_mask.words)?;
    tile_table(&lo.values[..], &lo.child_mask.words, table);
    let bytes = enc.encode(table, &lo.value_mask.words, Some(&lo.child_mask.words), bg)?;
    s.put(bytes)?;
    match masks {
        None => {
            for leaf in &lo.children {
                s.words(&leaf.active.words)?;
            }
        }
        Some(masks) => {
            for m in masks {
                s.words(&m.words)?;
            }
        }
    }
    Ok(())
}

/// Leaves read back and encoded at once, at most (but for a lower node
/// that holds more): about 2 KiB each in memory, 8.5 MiB in all.
pub(super) const WRITE_BATCH_LEAVES: usize = 4096;

/// Buffer pass (`LeafNode::writeBuffers` in depth-first order) over the
/// lower nodes `range` of `lowers` (tree order): for each leaf its value
/// mask again, then its compressed values. The nodes' leaves are read back
/// side by side, then encoded side by side, each thread with an encoder of
/// its own, and written in order: the bytes do not depend on the thread
/// count, and the first failure in the file's order is the one reported.
fn write_leaf_buffers<W: Write + Seek>(
    s: &mut Sink<'_, W>,
    values: &dyn LeafSource,
    lowers: &[&LowerNode],
    range: std::ops::Range<usize>,
    bg: f32,
    enc: &Encoder,
) -> Result<(), VdbError> {
    use rayon::prelude::*;
    let read: Vec<_> = range.into_par_iter().map(|i| values.leaves(lowers[i], i)).collect();
    // The leaves before the first node that could not be read.
    let failed = read.iter().position(Result::is_err);
    let leaves: Vec<&Leaf> = read.iter().take(failed.unwrap_or(read.len())).flat_map(|r| r.as_deref().expect("read before the failure").iter()).collect();
    let fresh = || Encoder { flags: enc.flags, half: enc.half, ..Default::default() };
    let encoded: Vec<Result<Vec<u8>, VdbError>> =
        leaves.par_iter().with_min_len(64).map_init(fresh, |e, leaf| e.encode(&leaf.values[..], &leaf.active.words, None, bg).map(<[u8]>::to_vec)).collect();
    for (leaf, bytes) in leaves.iter().zip(encoded) {
        s.words(&leaf.active.words)?;
        s.put(&bytes?)?;
    }
    match failed {
        Some(k) => Err(VdbError::Spill(read.into_iter().nth(k).expect("the failed node").expect_err("a failure").to_string())),
        None => Ok(()),
    }
}
