//! The archive reader. Every count and length is checked against the bytes
//! left in the input before anything is allocated or read.

use std::io::{BufReader, Read, Seek, SeekFrom};

use super::codec;
use super::write::NAME_SEP;
use super::*;
use crate::tree::{align, BitMask, Leaf, LowerNode, RootTile, UpperNode, LEAF_VOXELS, LOWER_SLOTS, UPPER_SLOTS, UPPER_SPAN};

fn corrupt(at: u64, what: impl std::fmt::Display) -> VdbError {
    VdbError::Corrupt(format!("{what} (at byte {at})"))
}

/// A bounds-checked little-endian source over a seekable stream.
struct Src<'a, R: Read + Seek> {
    r: BufReader<&'a mut R>,
    /// Absolute stream position.
    pos: u64,
    /// Absolute stream position of the end of the input.
    end: u64,
}

impl<R: Read + Seek> Src<'_, R> {
    fn remaining(&self) -> u64 {
        self.end.saturating_sub(self.pos)
    }
    fn need(&self, n: u64, what: &str) -> Result<(), VdbError> {
        if n > self.remaining() {
            return Err(corrupt(self.pos, format!("truncated: {what} needs {n} bytes, {} left", self.remaining())));
        }
        Ok(())
    }
    fn fill(&mut self, buf: &mut [u8], what: &str) -> Result<(), VdbError> {
        self.need(buf.len() as u64, what)?;
        self.r.read_exact(buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                corrupt(self.pos, format!("truncated while reading {what}"))
            } else {
                VdbError::Io(e)
            }
        })?;
        self.pos += buf.len() as u64;
        Ok(())
    }
    fn bytes(&mut self, n: u64, what: &str) -> Result<Vec<u8>, VdbError> {
        self.need(n, what)?;
        let mut v = vec![0u8; n as usize];
        self.fill(&mut v, what)?;
        Ok(v)
    }
    fn arr<const N: usize>(&mut self, what: &str) -> Result<[u8; N], VdbError> {
        let mut b = [0u8; N];
        self.fill(&mut b, what)?;
        Ok(b)
    }
    fn u8(&mut self, what: &str) -> Result<u8, VdbError> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, VdbError> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn i32(&mut self, what: &str) -> Result<i32, VdbError> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }
    fn i64(&mut self, what: &str) -> Result<i64, VdbError> {
        Ok(i64::from_le_bytes(self.arr(what)?))
    }
    fn f32(&mut self, what: &str) -> Result<f32, VdbError> {
        Ok(f32::from_le_bytes(self.arr(what)?))
    }
    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N], VdbError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = f64::from_le_bytes(self.arr(what)?);
        }
        Ok(out)
    }
    fn coord(&mut self, what: &str) -> Result<[i32; 3], VdbError> {
        Ok([self.i32(what)?, self.i32(what)?, self.i32(what)?])
    }
    fn string(&mut self, what: &str) -> Result<String, VdbError> {
        let at = self.pos;
        let n = self.u32(what)?;
        let b = self.bytes(n as u64, what)?;
        String::from_utf8(b).map_err(|_| corrupt(at, format!("{what} is not UTF-8")))
    }
    fn words<const W: usize>(&mut self, what: &str) -> Result<BitMask<W>, VdbError> {
        self.need(W as u64 * 8, what)?;
        let mut m = BitMask::<W>::new();
        let mut buf = [0u8; 512];
        for chunk in m.words.chunks_mut(64) {
            let b = &mut buf[..chunk.len() * 8];
            self.fill(b, what)?;
            for (i, w) in chunk.iter_mut().enumerate() {
                *w = u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
            }
        }
        Ok(m)
    }
    fn skip(&mut self, n: u64, what: &str) -> Result<(), VdbError> {
        self.need(n, what)?;
        self.r.seek_relative(n as i64)?;
        self.pos += n;
        Ok(())
    }
    fn seek_to(&mut self, abs: u64, what: &str) -> Result<(), VdbError> {
        if abs > self.end {
            return Err(corrupt(self.pos, format!("{what} offset {abs} is past the end ({})", self.end)));
        }
        self.r.seek(SeekFrom::Start(abs))?;
        self.pos = abs;
        Ok(())
    }
}

pub(super) fn read_archive<R: Read + Seek>(r: &mut R) -> Result<VdbFile, VdbError> {
    let start = r.stream_position()?;
    let end = r.seek(SeekFrom::End(0))?;
    r.seek(SeekFrom::Start(start))?;
    let mut s = Src { r: BufReader::with_capacity(1 << 16, r), pos: start, end: end.max(start) };

    if s.remaining() < 8 {
        return Err(VdbError::NotVdb);
    }
    if i64::from_le_bytes(s.arr("magic")?) != MAGIC {
        return Err(VdbError::NotVdb);
    }
    let file_version = s.u32("file version")?;
    if file_version < MIN_READ_VERSION {
        return Err(VdbError::UnsupportedVersion(file_version));
    }
    let library_version = (s.u32("library major version")?, s.u32("library minor version")?);
    let has_offsets = s.u8("hasGridOffsets flag")? != 0;
    let uuid = String::from_utf8_lossy(&s.arr::<36>("UUID")?).into_owned();
    let metadata = read_meta(&mut s, "file metadata")?;
    let at = s.pos;
    let count = s.i32("grid count")?;
    if count < 0 {
        return Err(corrupt(at, format!("negative grid count {count}")));
    }
    // Each descriptor takes at least 3 strings and 3 offsets.
    if count as u64 * 36 > s.remaining() {
        return Err(corrupt(at, format!("grid count {count} does not fit in the file")));
    }
    let mut grids = Vec::with_capacity(count as usize);
    let mut names: Vec<(String, String)> = Vec::new(); // (unique name, instance parent)
    for gi in 0..count {
        let (g, unique, parent) = read_grid(&mut s, has_offsets, gi)?;
        grids.push(g);
        names.push((unique, parent));
    }
    // Instances share their parent's tree; we copy it, within a memory
    // budget so that a small file cannot demand unbounded copies.
    let mut budget = (16 * (end - start)).max(256 << 20);
    for i in 0..grids.len() {
        let parent = &names[i].1;
        if parent.is_empty() || grids[i].tree.is_some() {
            continue;
        }
        let Some(p) = names.iter().position(|(u, _)| u == parent) else {
            return Err(VdbError::Corrupt(format!("grid {:?} names a missing instance parent {parent:?}", grids[i].info.name)));
        };
        if grids[i].info.type_name != grids[p].info.type_name {
            continue;
        }
        if let Some(t) = &grids[p].tree {
            let cost = tree_bytes(t);
            if cost > budget {
                return Err(VdbError::Unsupported(format!("instance grid {:?} would need too much memory", grids[i].info.name)));
            }
            budget -= cost;
            grids[i].tree = Some(t.clone());
        }
    }
    Ok(VdbFile { file_version, library_version, uuid, metadata, grids })
}

/// Approximate heap size of a tree.
fn tree_bytes(t: &Tree) -> u64 {
    let lowers: usize = t.uppers.iter().map(|u| u.children.len()).sum();
    (t.uppers.len() * (UPPER_SLOTS * 4 + 8192) + lowers * (LOWER_SLOTS * 4 + 1024) + t.leaf_count() * (LEAF_VOXELS * 4 + 64)) as u64 + 64
}

fn read_meta<R: Read + Seek>(s: &mut Src<'_, R>, what: &str) -> Result<Vec<(String, MetaValue)>, VdbError> {
    let at = s.pos;
    let n = s.u32(&format!("{what} count"))?;
    if n as u64 * 12 > s.remaining() {
        return Err(corrupt(at, format!("{what} count {n} does not fit in the file")));
    }
    let mut out = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let name = s.string(&format!("{what} name"))?;
        let type_name = s.string(&format!("{what} {name:?} type"))?;
        let size = s.u32(&format!("{what} {name:?} size"))?;
        let bytes = s.bytes(size as u64, &format!("{what} {name:?} value"))?;
        out.push((name, decode_meta(type_name, bytes)));
    }
    Ok(out)
}

fn decode_meta(type_name: String, b: Vec<u8>) -> MetaValue {
    let i32_at = |i: usize| i32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    let f32_at = |i: usize| f32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    let f64_at = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
    let v = match (type_name.as_str(), b.len()) {
        ("string", _) => match std::str::from_utf8(&b) {
            Ok(s) => Some(MetaValue::String(s.to_owned())),
            Err(_) => None,
        },
        ("bool", 1) => Some(MetaValue::Bool(b[0] != 0)),
        ("int32", 4) => Some(MetaValue::Int32(i32_at(0))),
        ("int64", 8) => Some(MetaValue::Int64(i64::from_le_bytes(b[..8].try_into().expect("8 bytes")))),
        ("float", 4) => Some(MetaValue::Float(f32_at(0))),
        ("double", 8) => Some(MetaValue::Double(f64_at(0))),
        ("vec3i", 12) => Some(MetaValue::Vec3i([i32_at(0), i32_at(4), i32_at(8)])),
        ("vec3s", 12) => Some(MetaValue::Vec3s([f32_at(0), f32_at(4), f32_at(8)])),
        ("vec3d", 24) => Some(MetaValue::Vec3d([f64_at(0), f64_at(8), f64_at(16)])),
        _ => None,
    };
    v.unwrap_or(MetaValue::Other { type_name, bytes: b })
}

/// A map's scale, translation and, for affine maps, the whole matrix.
type MapParts = ([f64; 3], [f64; 3], Option<[f64; 16]>);

/// Reads a map payload (`math/Maps.h`) into its [`MapParts`].
fn read_map<R: Read + Seek>(s: &mut Src<'_, R>, name: &str, depth: u32) -> Result<MapParts, VdbError> {
    let at = s.pos;
    let what = "transform";
    let scale5 = |s: &mut Src<'_, R>| -> Result<[f64; 3], VdbError> {
        let v = s.f64s::<15>(what)?;
        Ok([v[0], v[1], v[2]])
    };
    Ok(match name {
        "UniformScaleMap" | "ScaleMap" => (scale5(s)?, [0.0; 3], None),
        "UniformScaleTranslateMap" | "ScaleTranslateMap" => {
            let t = s.f64s::<3>(what)?;
            (scale5(s)?, t, None)
        }
        "TranslationMap" => ([1.0; 3], s.f64s::<3>(what)?, None),
        "AffineMap" | "UnitaryMap" => {
            let m = s.f64s::<16>(what)?;
            ([m[0], m[5], m[10]], [m[12], m[13], m[14]], Some(m))
        }
        "NonlinearFrustumMap" if depth == 0 => {
            s.f64s::<8>(what)?; // bbox (6), taper, depth
            let second = s.string("frustum's second map type")?;
            let (scale, translation, _) = read_map(s, &second, depth + 1)?;
            (scale, translation, None)
        }
        other => return Err(corrupt(at, format!("unknown transform map type {other:?}"))),
    })
}

/// Reads one grid descriptor and grid; returns it with its unique name and
/// instance parent.
fn read_grid<R: Read + Seek>(s: &mut Src<'_, R>, has_offsets: bool, gi: i32) -> Result<(ReadGrid, String, String), VdbError> {
    let unique = s.string(&format!("grid {gi} name"))?;
    let stored_type = s.string(&format!("grid {gi} type"))?;
    let parent = s.string(&format!("grid {gi} instance parent"))?;
    let at = s.pos;
    let grid_pos = s.i64("grid position")?;
    let block_pos = s.i64("block position")?;
    let end_pos = s.i64("end position")?;
    let name = match unique.find(NAME_SEP) {
        Some(i) => unique[..i].to_owned(),
        None => unique.clone(),
    };
    let (type_name, half_float) = match stored_type.strip_suffix(HALF_FLOAT_SUFFIX) {
        Some(t) => (t.to_owned(), true),
        None => (stored_type.clone(), false),
    };
    if has_offsets {
        let after = s.pos as i64;
        // blockPos is informational (OpenVDB reads buffers right after the
        // topology) and is 0 for instances, so only gridPos/endPos matter.
        let _ = block_pos;
        if grid_pos < after || end_pos < grid_pos || end_pos as u64 > s.end {
            return Err(corrupt(at, format!("grid {name:?} has inconsistent offsets {grid_pos}/{block_pos}/{end_pos}")));
        }
        s.seek_to(grid_pos as u64, "grid")?;
    }
    let compression = s.u32("grid compression flags")?;
    let metadata = read_meta(s, &format!("grid {name:?} metadata"))?;
    let map_name = s.string("transform map type")?;
    let (scale, translation, matrix) = read_map(s, &map_name, 0)?;
    let class = metadata.iter().find(|(k, _)| k == "class").and_then(|(_, v)| match v {
        MetaValue::String(c) => Some(GridClass::from_name(c)),
        _ => None,
    });
    let info = GridInfo { name, type_name, class, transform: Transform { map: map_name, scale, translation }, compression, metadata, half_float, matrix };
    let decodable = info.type_name == FLOAT_GRID_TYPE;
    let tree = if !parent.is_empty() {
        None // an instance: no tree of its own
    } else if decodable {
        Some(read_tree(s, compression, half_float).map_err(|e| match e {
            VdbError::Corrupt(m) => VdbError::Corrupt(format!("grid {:?}: {m}", info.name)),
            e => e,
        })?)
    } else if has_offsets {
        None
    } else {
        return Err(VdbError::Unsupported(format!("cannot skip grid {:?} of type {stored_type:?} in a stream without grid offsets", info.name)));
    };
    if has_offsets {
        if s.pos > end_pos as u64 {
            return Err(corrupt(s.pos, format!("grid {:?} runs past its end position {end_pos}", info.name)));
        }
        s.seek_to(end_pos as u64, "grid end")?;
    }
    Ok((ReadGrid { info, tree }, unique, parent))
}

/// Decoder settings for one grid's value blocks.
struct Dec {
    flags: u32,
    half: bool,
    bg: f32,
    raw: Vec<u8>,
    tmp: Vec<f32>,
}

impl Dec {
    /// `io::readCompressedValues` into `out` (the node's full table).
    fn values<R: Read + Seek>(&mut self, s: &mut Src<'_, R>, out: &mut [f32], value_mask: &[u64], what: &str) -> Result<(), VdbError> {
        let n = out.len();
        let at = s.pos;
        let meta = s.u8(what)?;
        if meta > codec::NO_MASK_AND_ALL_VALS {
            return Err(corrupt(at, format!("{what}: invalid mask-compression byte {meta}")));
        }
        let bg = self.bg;
        let mut v1 = bg;
        let mut v0 = if meta == codec::NO_MASK_OR_INACTIVE_VALS { bg } else { -bg };
        if matches!(meta, codec::NO_MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_TWO_INACTIVE_VALS) {
            v0 = s.f32(what)?;
            if meta == codec::MASK_AND_TWO_INACTIVE_VALS {
                v1 = s.f32(what)?;
            }
        }
        let sel: Option<Vec<u8>> = if matches!(meta, codec::MASK_AND_NO_INACTIVE_VALS | codec::MASK_AND_ONE_INACTIVE_VAL | codec::MASK_AND_TWO_INACTIVE_VALS) {
            Some(s.bytes(n as u64 / 8, what)?)
        } else {
            None
        };
        let mask_compressed = self.flags & COMPRESS_ACTIVE_MASK != 0 && meta != codec::NO_MASK_AND_ALL_VALS;
        let count = if mask_compressed { value_mask.iter().map(|w| w.count_ones() as usize).sum() } else { n };
        let elem = if self.half { 2 } else { 4 };
        self.raw.clear();
        self.raw.resize(count * elem, 0);
        // HalfReader reads nothing at all for an empty array.
        if !(self.half && count == 0) {
            read_data(s, &mut self.raw, self.flags, what)?;
        }
        self.tmp.clear();
        if self.half {
            self.tmp.extend(self.raw.chunks_exact(2).map(|c| codec::half_to_f32(u16::from_le_bytes([c[0], c[1]]))));
        } else {
            self.tmp.extend(self.raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        }
        if count == n {
            out.copy_from_slice(&self.tmp);
        } else {
            let mut k = 0;
            for (i, o) in out.iter_mut().enumerate() {
                if value_mask[i >> 6] >> (i & 63) & 1 == 1 {
                    *o = self.tmp[k];
                    k += 1;
                } else {
                    let on = sel.as_ref().is_some_and(|m| m[i >> 3] >> (i & 7) & 1 == 1);
                    *o = if on { v1 } else { v0 };
                }
            }
        }
        Ok(())
    }
}

/// `io::readData`: raw bytes, or a size-prefixed zlib stream / Blosc frame
/// (Blosc wins when both flags are set, as in OpenVDB).
fn read_data<R: Read + Seek>(s: &mut Src<'_, R>, out: &mut [u8], flags: u32, what: &str) -> Result<(), VdbError> {
    if flags & (COMPRESS_BLOSC | COMPRESS_ZIP) == 0 {
        return s.fill(out, what);
    }
    let at = s.pos;
    let size = s.i64(what)?;
    if size <= 0 {
        if size.unsigned_abs() != out.len() as u64 {
            return Err(corrupt(at, format!("{what}: expected a {}-byte uncompressed chunk, found {}", out.len(), size.unsigned_abs())));
        }
        return s.fill(out, what);
    }
    let data = s.bytes(size as u64, what)?;
    let r = if flags & COMPRESS_BLOSC != 0 { codec::blosc_decompress(&data, out) } else { codec::zlib_decompress(&data, out) };
    r.map_err(|e| corrupt(at, format!("{what}: {e}")))
}

fn boxed<const N: usize>(v: f32) -> Box<[f32; N]> {
    vec![v; N].into_boxed_slice().try_into().expect("length N")
}

/// Sets child slots of a tile table to the background (our convention for
/// the ignored entries) and clears value bits under children.
fn tidy<const W: usize>(values: &mut [f32], child_mask: &BitMask<W>, value_mask: &mut BitMask<W>, bg: f32) {
    for s in child_mask.iter_ones() {
        values[s] = bg;
        value_mask.set(s, false);
    }
}

fn read_tree<R: Read + Seek>(s: &mut Src<'_, R>, flags: u32, half: bool) -> Result<Tree, VdbError> {
    let _buffer_count = s.i32("buffer count")?;
    let bg = s.f32("background")?;
    let at = s.pos;
    let num_tiles = s.u32("root tile count")?;
    let num_children = s.u32("root child count")?;
    if num_tiles == 0 && num_children == 0 {
        return Ok(Tree::new(bg));
    }
    const MIN_UPPER_BYTES: u64 = 12 + 2 * 4096 + 1;
    if num_tiles as u64 * 17 + num_children as u64 * MIN_UPPER_BYTES > s.remaining() {
        return Err(corrupt(at, format!("{num_tiles} root tiles and {num_children} children do not fit in the file")));
    }
    let mut dec = Dec { flags, half, bg, raw: Vec::new(), tmp: Vec::new() };
    let mut root_tiles = Vec::with_capacity(num_tiles as usize);
    for _ in 0..num_tiles {
        let at = s.pos;
        let origin = s.coord("root tile")?;
        if align(origin, UPPER_SPAN) != origin {
            return Err(corrupt(at, format!("root tile origin {origin:?} is not a multiple of {UPPER_SPAN}")));
        }
        let value = s.f32("root tile")?;
        let active = s.u8("root tile")? != 0;
        root_tiles.push(RootTile { origin, value, active });
    }
    let mut uppers = Vec::with_capacity(num_children as usize);
    for _ in 0..num_children {
        let at = s.pos;
        let origin = s.coord("root child origin")?;
        if align(origin, UPPER_SPAN) != origin {
            return Err(corrupt(at, format!("root child origin {origin:?} is not a multiple of {UPPER_SPAN}")));
        }
        uppers.push(read_upper(s, origin, &mut dec)?);
    }
    // OpenVDB keeps root entries in a std::map and reads buffers in its order.
    root_tiles.sort_by_key(|t| t.origin);
    uppers.sort_by_key(|u| u.origin);
    if root_tiles.windows(2).any(|w| w[0].origin == w[1].origin) || uppers.windows(2).any(|w| w[0].origin == w[1].origin) {
        return Err(corrupt(at, "two root entries share an origin"));
    }
    if uppers.iter().any(|u| root_tiles.binary_search_by_key(&u.origin, |t| t.origin).is_ok()) {
        return Err(corrupt(at, "a root origin holds both a tile and a child"));
    }
    // Buffer pass.
    for up in &mut uppers {
        for lo in &mut up.children {
            for leaf in &mut lo.children {
                s.skip(64, "leaf buffer value mask")?;
                dec.values(s, &mut leaf.values[..], &leaf.active.words, "leaf values")?;
            }
        }
    }
    let tree = Tree { background: bg, root_tiles, uppers };
    debug_assert!(tree.validate().is_ok());
    Ok(tree)
}

fn read_upper<R: Read + Seek>(s: &mut Src<'_, R>, origin: [i32; 3], dec: &mut Dec) -> Result<UpperNode, VdbError> {
    let child_mask = s.words::<512>("upper node child mask")?;
    let mut value_mask = s.words::<512>("upper node value mask")?;
    let mut values = boxed::<UPPER_SLOTS>(0.0);
    dec.values(s, &mut values[..], &value_mask.words, "upper node tile values")?;
    // Each lower node takes at least its two masks and a byte.
    if child_mask.count_ones() as u64 * (2 * 512 + 1) > s.remaining() {
        return Err(corrupt(s.pos, "upper node's children do not fit in the file"));
    }
    tidy(&mut values[..], &child_mask, &mut value_mask, dec.bg);
    let mut up = UpperNode { origin, child_mask, value_mask, values, children: Vec::new() };
    let slots: Vec<usize> = up.child_mask.iter_ones().collect();
    up.children.reserve(slots.len());
    for slot in slots {
        let lo = read_lower(s, up.slot_origin(slot), dec)?;
        up.children.push(lo);
    }
    Ok(up)
}

fn read_lower<R: Read + Seek>(s: &mut Src<'_, R>, origin: [i32; 3], dec: &mut Dec) -> Result<LowerNode, VdbError> {
    let child_mask = s.words::<64>("lower node child mask")?;
    let mut value_mask = s.words::<64>("lower node value mask")?;
    let mut values = boxed::<LOWER_SLOTS>(0.0);
    dec.values(s, &mut values[..], &value_mask.words, "lower node tile values")?;
    let nleaves = child_mask.count_ones();
    // Each leaf takes its topology mask here and at least 65 buffer bytes.
    if nleaves as u64 * (64 + 65) > s.remaining() {
        return Err(corrupt(s.pos, "lower node's leaves do not fit in the file"));
    }
    tidy(&mut values[..], &child_mask, &mut value_mask, dec.bg);
    let mut lo = LowerNode { origin, child_mask, value_mask, values, children: Vec::with_capacity(nleaves) };
    let slots: Vec<usize> = lo.child_mask.iter_ones().collect();
    for slot in slots {
        let active = s.words::<8>("leaf value mask")?;
        let o = lo.slot_origin(slot);
        lo.children.push(Leaf { origin: o, values: boxed::<LEAF_VOXELS>(dec.bg), active });
    }
    Ok(lo)
}
