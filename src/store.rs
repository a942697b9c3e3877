//! On-disk store of fixed-layout tiles: zstd-compressed, checksummed, indexed.
//!
//! A store is a directory. A tile is identified by its kind (`u16`: which
//! field, e.g. DF, closest point, flags) and its key (the tile origin, a
//! [`Coord`]); its payload is a slice of a [`Pod`] element type, cast with
//! bytemuck (never serialized).
//!
//! # Layout on disk
//!
//! * `seg-NNNNNN.mzs`: append-only data segments. Each is a sequence of tile
//!   records: a 64-byte little-endian record header followed by the zstd
//!   frame of the payload bytes. Every `TileStore` handle that writes starts
//!   a fresh segment (created with `create_new`, numbered after every segment
//!   already in the directory), so it never appends to another run's file.
//! * `index.mzi`: the commit marker, listing `(kind, key) → (segment, offset,
//!   length)` sorted by `(kind, key)`, with a format version and an xxh3-64
//!   checksum of the whole file. It is written to `index.mzi.tmp`, fsynced and
//!   renamed over the old index (after the segments are fsynced), then the
//!   directory is fsynced. [`TileStore::open`] sees only tiles listed in the
//!   committed index, so it never sees a half-written tile; tiles put after
//!   the last commit are simply unreferenced bytes.
//!
//! # Determinism
//!
//! The same puts in any order and from any number of threads give the same
//! [`TileStore::get`] results and the same [`TileStore::keys`]. The segment
//! bytes (record order and offsets) and so the index bytes depend on the
//! order in which puts arrive; the tile payloads never do. Putting the same
//! `(kind, key)` twice replaces it (last put wins), so callers that want
//! order-independent results put each tile once per run.
//!
//! # Contract
//!
//! One writing handle per store directory at a time (readers may share it).
//! Files of an open store must not be modified or truncated by anyone else:
//! segments are read through memory maps (see `SegmentMap`).

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};

use bytemuck::Pod;
use memmap2::Mmap;
use xxhash_rust::xxh3::xxh3_64;

use crate::tree::Coord;

pub mod scratch;
pub mod spill;
pub use scratch::{Scratch, ScratchView, ScratchWriter};
pub use spill::{scratch_file, HollowLower, LeafSource, Spill, SpillRef, SpilledTree, TreeData};

/// Record and index format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// zstd level for tile payloads (fast; tiles are intermediate data).
const ZSTD_LEVEL: i32 = 1;
const RECORD_MAGIC: [u8; 4] = *b"MZTL";
const INDEX_MAGIC: [u8; 4] = *b"MZIX";
/// A store's index file in its folder: what commits a store.
pub const INDEX_NAME: &str = "index.mzi";
const INDEX_TMP_NAME: &str = "index.mzi.tmp";
/// Bytes of one index entry: kind u16, reserved u16, key 3×i32, segment u32, offset u64, length u64.
const INDEX_ENTRY_LEN: usize = 36;
/// Bytes of the index header (magic, version u32, entry count u64).
const INDEX_HEAD_LEN: usize = 16;

/// Errors of the tile store; each names the file concerned.
#[derive(thiserror::Error, Debug)]
pub enum StoreError {
    /// An I/O operation failed (full disk, permissions, missing file, ...).
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// Stored bytes fail a check (checksum, magic, length, truncation).
    #[error("{} at byte {offset}: {what}", path.display())]
    Corrupt { what: String, path: PathBuf, offset: u64 },
    /// A record or index has a format version this build cannot read.
    #[error("{} at byte {offset}: format version {found}, this build reads version {supported}", path.display())]
    Version { path: PathBuf, offset: u64, found: u32, supported: u32 },
    /// The tile was stored with a different element size than requested.
    #[error("tile kind {kind} at {key:?}: stored elements are {stored} bytes, requested type has {requested} ({})", path.display())]
    TypeMismatch { kind: u16, key: Coord, stored: u32, requested: usize, path: PathBuf },
    /// `create` found a store (an index or data segments) in the directory.
    #[error("{}: a tile store already exists there", .0.display())]
    Exists(PathBuf),
    /// `open` found no committed index in the directory.
    #[error("{}: not a tile store (no {INDEX_NAME})", .0.display())]
    NotAStore(PathBuf),
    /// A tile is too large for the record header's fields.
    #[error("tile kind {kind} at {key:?}: {bytes} bytes in elements of {elem_size} bytes cannot be stored")]
    TooLarge { kind: u16, key: Coord, bytes: u64, elem_size: usize },
}

/// Wraps an I/O error with the path it concerns.
pub(crate) fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |source| StoreError::Io { path: path.to_path_buf(), source }
}

/// Where a tile record lives: segment id, byte offset, record length (header + frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Loc {
    seg: u32,
    offset: u64,
    len: u64,
}

/// The fixed 64-byte little-endian header in front of every tile record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct RecordHeader {
    version: u32,
    kind: u16,
    key: Coord,
    elem_size: u32,
    elem_count: u64,
    raw_len: u64,
    comp_len: u64,
    /// xxh3-64 of the uncompressed payload bytes.
    checksum: u64,
}

impl RecordHeader {
    const LEN: usize = 64;

    /// Layout: magic[4] version u16 kind u16 key 3×i32 elem_size u32 elem_count u64
    /// raw_len u64 comp_len u64 checksum u64, then xxh3-64 of those 56 bytes.
    fn encode(&self) -> [u8; Self::LEN] {
        let mut b = [0u8; Self::LEN];
        b[0..4].copy_from_slice(&RECORD_MAGIC);
        b[4..6].copy_from_slice(&(self.version as u16).to_le_bytes());
        b[6..8].copy_from_slice(&self.kind.to_le_bytes());
        for (i, c) in self.key.iter().enumerate() {
            b[8 + 4 * i..12 + 4 * i].copy_from_slice(&c.to_le_bytes());
        }
        b[20..24].copy_from_slice(&self.elem_size.to_le_bytes());
        b[24..32].copy_from_slice(&self.elem_count.to_le_bytes());
        b[32..40].copy_from_slice(&self.raw_len.to_le_bytes());
        b[40..48].copy_from_slice(&self.comp_len.to_le_bytes());
        b[48..56].copy_from_slice(&self.checksum.to_le_bytes());
        let h = xxh3_64(&b[..56]);
        b[56..64].copy_from_slice(&h.to_le_bytes());
        b
    }

    /// Parses and checks a header; `path`/`offset` name it in errors.
    fn decode(b: &[u8], path: &Path, offset: u64) -> Result<Self, StoreError> {
        let corrupt = |what: &str| StoreError::Corrupt { what: what.to_string(), path: path.to_path_buf(), offset };
        if b.len() < Self::LEN {
            return Err(corrupt("tile record header truncated"));
        }
        if b[0..4] != RECORD_MAGIC {
            return Err(corrupt("bad tile record magic"));
        }
        let version = u16::from_le_bytes([b[4], b[5]]) as u32;
        if version != FORMAT_VERSION {
            return Err(StoreError::Version { path: path.to_path_buf(), offset, found: version, supported: FORMAT_VERSION });
        }
        if xxh3_64(&b[..56]) != le_u64(&b[56..64]) {
            return Err(corrupt("tile record header checksum mismatch"));
        }
        let le_i32 = |o: usize| i32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        Ok(RecordHeader {
            version,
            kind: u16::from_le_bytes([b[6], b[7]]),
            key: [le_i32(8), le_i32(12), le_i32(16)],
            elem_size: u32::from_le_bytes(b[20..24].try_into().unwrap()),
            elem_count: le_u64(&b[24..32]),
            raw_len: le_u64(&b[32..40]),
            comp_len: le_u64(&b[40..48]),
            checksum: le_u64(&b[48..56]),
        })
    }
}

fn le_u64(b: &[u8]) -> u64 {
    u64::from_le_bytes(b[..8].try_into().unwrap())
}

/// A read-only memory map of one data segment: the only `unsafe` in this module.
///
/// Contract: a segment is only ever appended to, by the one writing handle of
/// its store; bytes that an index entry points at are never changed, and no
/// file of an open store is truncated or rewritten in place (committed state
/// is replaced only by renaming a new index over the old). A mapping is taken
/// after the record it serves was fully written, so it never covers bytes
/// still being written.
struct SegmentMap {
    map: Mmap,
}

impl SegmentMap {
    fn open(path: &Path) -> Result<Self, StoreError> {
        let file = File::open(path).map_err(io_err(path))?;
        // SAFETY: per the contract above, the mapped bytes of this segment are
        // never modified or truncated while the store is open (segments are
        // append-only; commits replace only the index, by rename), so the
        // `&[u8]` handed out stays valid and unchanged for the map's lifetime.
        let map = unsafe { Mmap::map(&file) }.map_err(io_err(path))?;
        Ok(SegmentMap { map })
    }

    fn bytes(&self) -> &[u8] {
        &self.map
    }
}

/// The segment this handle appends to.
struct ActiveSegment {
    id: u32,
    path: PathBuf,
    file: File,
    /// Bytes written so far (the next record's offset).
    len: u64,
    /// Bytes known to be on stable storage.
    synced: u64,
}

/// Append state, behind one mutex so that appends and commits are serialized.
struct Writer {
    active: Option<ActiveSegment>,
    next_seg: u32,
}

/// An on-disk store of tiles keyed by `(kind, key)`. Thread-safe: `put`,
/// `get` and `commit` take `&self` and may be called from rayon workers.
pub struct TileStore {
    dir: PathBuf,
    /// Every tile visible to this handle: the committed index plus puts since.
    entries: RwLock<BTreeMap<(u16, Coord), Loc>>,
    writer: Mutex<Writer>,
    maps: RwLock<HashMap<u32, Arc<SegmentMap>>>,
}

fn seg_name(id: u32) -> String {
    format!("seg-{id:06}.mzs")
}

fn parse_seg_name(name: &str) -> Option<u32> {
    name.strip_prefix("seg-")?.strip_suffix(".mzs")?.parse().ok()
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Nothing panics while holding these locks; recover rather than cascade.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Largest segment id present in `dir`, if any.
fn max_segment(dir: &Path) -> Result<Option<u32>, StoreError> {
    let mut max = None;
    for e in fs::read_dir(dir).map_err(io_err(dir))? {
        let e = e.map_err(io_err(dir))?;
        if let Some(id) = e.file_name().to_str().and_then(parse_seg_name) {
            max = max.max(Some(id));
        }
    }
    Ok(max)
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_err(dir))
}

impl TileStore {
    /// Creates a new empty store in `dir` (created if missing) and commits
    /// its empty index. Fails with [`StoreError::Exists`] if `dir` already
    /// holds an index or data segments.
    pub fn create(dir: &Path) -> Result<Self, StoreError> {
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        if dir.join(INDEX_NAME).exists() || max_segment(dir)?.is_some() {
            return Err(StoreError::Exists(dir.to_path_buf()));
        }
        let store = Self::with_entries(dir, BTreeMap::new(), 1);
        store.commit()?;
        Ok(store)
    }

    /// Opens an existing store, seeing exactly the tiles of its committed index.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let path = dir.join(INDEX_NAME);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Err(StoreError::NotAStore(dir.to_path_buf())),
            Err(e) => return Err(StoreError::Io { path, source: e }),
        };
        let entries = decode_index(&bytes, &path)?;
        let max_indexed = entries.values().map(|l| l.seg).max().unwrap_or(0);
        let next = max_segment(dir)?.unwrap_or(0).max(max_indexed) + 1;
        Ok(Self::with_entries(dir, entries, next))
    }

    fn with_entries(dir: &Path, entries: BTreeMap<(u16, Coord), Loc>, next_seg: u32) -> Self {
        TileStore {
            dir: dir.to_path_buf(),
            entries: RwLock::new(entries),
            writer: Mutex::new(Writer { active: None, next_seg }),
            maps: RwLock::new(HashMap::new()),
        }
    }

    /// The store's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Stores a tile, replacing any earlier tile of the same `(kind, key)`.
    /// Visible to this handle's `get` at once, and to `open` after `commit`.
    /// On an I/O error (e.g. full disk) nothing changes: the partial record
    /// is abandoned with its segment and later puts start a new segment.
    pub fn put<T: Pod>(&self, kind: u16, key: Coord, data: &[T]) -> Result<(), StoreError> {
        let raw: &[u8] = bytemuck::cast_slice(data);
        let elem_size = std::mem::size_of::<T>();
        let elem_size_u32 = u32::try_from(elem_size).map_err(|_| StoreError::TooLarge { kind, key, bytes: raw.len() as u64, elem_size })?;
        let frame = zstd::bulk::compress(raw, ZSTD_LEVEL).map_err(|e| StoreError::Io { path: self.dir.clone(), source: e })?;
        let header = RecordHeader {
            version: FORMAT_VERSION,
            kind,
            key,
            elem_size: elem_size_u32,
            elem_count: data.len() as u64,
            raw_len: raw.len() as u64,
            comp_len: frame.len() as u64,
            checksum: xxh3_64(raw),
        };
        let mut record = Vec::with_capacity(RecordHeader::LEN + frame.len());
        record.extend_from_slice(&header.encode());
        record.extend_from_slice(&frame);

        let mut w = lock(&self.writer);
        let seg = self.active_segment(&mut w)?;
        let offset = seg.len;
        if let Err(source) = seg.file.write_all(&record) {
            let path = seg.path.clone();
            w.active = None; // abandon the segment: its tail may be partial
            return Err(StoreError::Io { path, source });
        }
        seg.len += record.len() as u64;
        let loc = Loc { seg: seg.id, offset, len: record.len() as u64 };
        self.entries.write().unwrap_or_else(|e| e.into_inner()).insert((kind, key), loc);
        Ok(())
    }

    fn active_segment<'w>(&self, w: &'w mut Writer) -> Result<&'w mut ActiveSegment, StoreError> {
        if w.active.is_none() {
            let id = w.next_seg;
            let path = self.dir.join(seg_name(id));
            let file = OpenOptions::new().write(true).create_new(true).open(&path).map_err(io_err(&path))?;
            w.next_seg += 1;
            w.active = Some(ActiveSegment { id, path, file, len: 0, synced: 0 });
        }
        Ok(w.active.as_mut().expect("active segment just set"))
    }

    /// Makes every tile put so far visible to [`TileStore::open`]: fsyncs the
    /// data, then writes the index atomically (temp file, fsync, rename, fsync
    /// of the directory). On error the previously committed index is intact.
    pub fn commit(&self) -> Result<(), StoreError> {
        let mut w = lock(&self.writer);
        if let Some(seg) = w.active.as_mut() {
            if seg.synced < seg.len {
                if let Err(source) = seg.file.sync_data() {
                    // Unsynced records may be lost: forget them so they are recomputed.
                    let (id, synced, path) = (seg.id, seg.synced, seg.path.clone());
                    w.active = None;
                    self.entries.write().unwrap_or_else(|e| e.into_inner()).retain(|_, l| !(l.seg == id && l.offset >= synced));
                    return Err(StoreError::Io { path, source });
                }
                seg.synced = seg.len;
            }
        }
        let bytes = encode_index(&self.entries.read().unwrap_or_else(|e| e.into_inner()));
        let tmp = self.dir.join(INDEX_TMP_NAME);
        let dst = self.dir.join(INDEX_NAME);
        let written = File::create(&tmp).and_then(|mut f| {
            f.write_all(&bytes)?;
            f.sync_all()
        });
        if let Err(source) = written {
            let _ = fs::remove_file(&tmp);
            return Err(StoreError::Io { path: tmp, source });
        }
        fs::rename(&tmp, &dst).map_err(io_err(&dst))?;
        sync_dir(&self.dir)
    }

    /// Reads a tile, checking its header, length and payload checksum.
    /// `Ok(None)` if this handle sees no such tile; never returns bad data.
    pub fn get<T: Pod>(&self, kind: u16, key: Coord) -> Result<Option<Vec<T>>, StoreError> {
        let Some(loc) = self.entries.read().unwrap_or_else(|e| e.into_inner()).get(&(kind, key)).copied() else {
            return Ok(None);
        };
        let path = self.dir.join(seg_name(loc.seg));
        let tile = || format!("tile kind {kind} at {key:?}");
        let corrupt = |what: String, offset: u64| StoreError::Corrupt { what, path: path.clone(), offset };
        let end = loc.offset.checked_add(loc.len).ok_or_else(|| corrupt(format!("{}: bad index entry", tile()), loc.offset))?;
        let map = self.segment_map(loc.seg, &path, end).map_err(|e| match e {
            StoreError::Corrupt { what, path, offset } => StoreError::Corrupt { what: format!("{}: {what}", tile()), path, offset },
            e => e,
        })?;
        let rec = &map.bytes()[loc.offset as usize..end as usize];
        let h = RecordHeader::decode(rec, &path, loc.offset).map_err(|e| match e {
            StoreError::Corrupt { what, path, offset } => StoreError::Corrupt { what: format!("{}: {what}", tile()), path, offset },
            e => e,
        })?;
        if h.kind != kind || h.key != key {
            return Err(corrupt(format!("{}: index points at tile kind {} at {:?}", tile(), h.kind, h.key), loc.offset));
        }
        let elem_size = std::mem::size_of::<T>();
        if h.elem_size as usize != elem_size {
            return Err(StoreError::TypeMismatch { kind, key, stored: h.elem_size, requested: elem_size, path });
        }
        if h.comp_len != loc.len - RecordHeader::LEN as u64 || Some(h.raw_len) != h.elem_count.checked_mul(h.elem_size as u64) {
            return Err(corrupt(format!("{}: inconsistent record lengths", tile()), loc.offset));
        }
        let count = usize::try_from(h.elem_count).map_err(|_| corrupt(format!("{}: element count too large", tile()), loc.offset))?;
        let mut out = vec![T::zeroed(); count];
        let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut out);
        let frame = &rec[RecordHeader::LEN..];
        let n =
            zstd::bulk::decompress_to_buffer(frame, dst).map_err(|e| corrupt(format!("{}: zstd frame: {e}", tile()), loc.offset + RecordHeader::LEN as u64))?;
        if n as u64 != h.raw_len || xxh3_64(dst) != h.checksum {
            return Err(corrupt(format!("{}: payload checksum mismatch", tile()), loc.offset + RecordHeader::LEN as u64));
        }
        Ok(Some(out))
    }

    /// A map of segment `id` covering at least `end` bytes (remapped if the segment grew).
    fn segment_map(&self, id: u32, path: &Path, end: u64) -> Result<Arc<SegmentMap>, StoreError> {
        if let Some(m) = self.maps.read().unwrap_or_else(|e| e.into_inner()).get(&id) {
            if m.bytes().len() as u64 >= end {
                return Ok(Arc::clone(m));
            }
        }
        let len = fs::metadata(path).map_err(io_err(path))?.len();
        if len < end {
            return Err(StoreError::Corrupt { what: format!("segment truncated: {len} bytes, record ends at {end}"), path: path.to_path_buf(), offset: len });
        }
        let m = Arc::new(SegmentMap::open(path)?);
        if (m.bytes().len() as u64) < end {
            return Err(StoreError::Corrupt { what: "segment truncated".into(), path: path.to_path_buf(), offset: m.bytes().len() as u64 });
        }
        self.maps.write().unwrap_or_else(|e| e.into_inner()).insert(id, Arc::clone(&m));
        Ok(m)
    }

    /// Whether this handle sees a tile `(kind, key)` (without reading it).
    pub fn contains(&self, kind: u16, key: Coord) -> bool {
        self.entries.read().unwrap_or_else(|e| e.into_inner()).contains_key(&(kind, key))
    }

    /// Keys of all tiles of `kind`, ascending by `(x, y, z)`.
    pub fn keys(&self, kind: u16) -> Vec<Coord> {
        let lo = (kind, [i32::MIN; 3]);
        let hi = (kind, [i32::MAX; 3]);
        self.entries.read().unwrap_or_else(|e| e.into_inner()).range(lo..=hi).map(|(k, _)| k.1).collect()
    }

    /// Drops a tile (e.g. one that failed with [`StoreError::Corrupt`], so it
    /// is recomputed). Takes effect on disk at the next `commit`; returns
    /// whether the tile was present.
    pub fn remove(&self, kind: u16, key: Coord) -> bool {
        self.entries.write().unwrap_or_else(|e| e.into_inner()).remove(&(kind, key)).is_some()
    }
}

/// Index layout: magic[4] version u32 count u64, `count` entries of
/// kind u16 reserved u16 key 3×i32 segment u32 offset u64 length u64
/// (ascending by kind, key), then xxh3-64 of all preceding bytes.
fn encode_index(entries: &BTreeMap<(u16, Coord), Loc>) -> Vec<u8> {
    let mut b = Vec::with_capacity(INDEX_HEAD_LEN + entries.len() * INDEX_ENTRY_LEN + 8);
    b.extend_from_slice(&INDEX_MAGIC);
    b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    b.extend_from_slice(&(entries.len() as u64).to_le_bytes());
    for (&(kind, key), loc) in entries {
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&0u16.to_le_bytes());
        for c in key {
            b.extend_from_slice(&c.to_le_bytes());
        }
        b.extend_from_slice(&loc.seg.to_le_bytes());
        b.extend_from_slice(&loc.offset.to_le_bytes());
        b.extend_from_slice(&loc.len.to_le_bytes());
    }
    let h = xxh3_64(&b);
    b.extend_from_slice(&h.to_le_bytes());
    b
}

fn decode_index(b: &[u8], path: &Path) -> Result<BTreeMap<(u16, Coord), Loc>, StoreError> {
    let corrupt = |what: &str, offset: usize| StoreError::Corrupt { what: what.to_string(), path: path.to_path_buf(), offset: offset as u64 };
    if b.len() < INDEX_HEAD_LEN + 8 {
        return Err(corrupt("index truncated", b.len()));
    }
    if b[0..4] != INDEX_MAGIC {
        return Err(corrupt("bad index magic", 0));
    }
    let version = u32::from_le_bytes(b[4..8].try_into().unwrap());
    if version != FORMAT_VERSION {
        return Err(StoreError::Version { path: path.to_path_buf(), offset: 4, found: version, supported: FORMAT_VERSION });
    }
    let count = le_u64(&b[8..16]);
    let expected = count.checked_mul(INDEX_ENTRY_LEN as u64).and_then(|n| n.checked_add((INDEX_HEAD_LEN + 8) as u64));
    if expected != Some(b.len() as u64) {
        return Err(corrupt("index length does not match its entry count", 8));
    }
    let body = b.len() - 8;
    if xxh3_64(&b[..body]) != le_u64(&b[body..]) {
        return Err(corrupt("index checksum mismatch", body));
    }
    let mut entries = BTreeMap::new();
    for e in b[INDEX_HEAD_LEN..body].chunks_exact(INDEX_ENTRY_LEN) {
        let i32_at = |o: usize| i32::from_le_bytes(e[o..o + 4].try_into().unwrap());
        let kind = u16::from_le_bytes([e[0], e[1]]);
        let key = [i32_at(4), i32_at(8), i32_at(12)];
        let loc = Loc { seg: u32::from_le_bytes(e[16..20].try_into().unwrap()), offset: le_u64(&e[20..28]), len: le_u64(&e[28..36]) };
        if loc.len < RecordHeader::LEN as u64 {
            return Err(corrupt("index entry shorter than a record header", INDEX_HEAD_LEN + entries.len() * INDEX_ENTRY_LEN));
        }
        entries.insert((kind, key), loc);
    }
    Ok(entries)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    const DF: u16 = 1;
    const CP: u16 = 2;
    const FLAGS: u16 = 3;

    fn df_tile(key: Coord) -> Vec<f32> {
        (0..4096).map(|i| (i as f32) * 0.25 + key[0] as f32 - 2.0 * key[1] as f32 + 0.5 * key[2] as f32).collect()
    }

    fn cp_tile(key: Coord) -> Vec<[f32; 3]> {
        (0..512).map(|i| [i as f32 + key[0] as f32, -(i as f32), key[2] as f32 * 0.1]).collect()
    }

    fn mask_tile(key: Coord) -> Vec<u8> {
        (0..512u32).map(|i| ((i.wrapping_mul(2654435761) >> 7) as u8) ^ (key[1] as u8)).collect()
    }

    fn keys(n: i32) -> Vec<Coord> {
        let mut v = Vec::new();
        for x in -n..n {
            for y in 0..n {
                v.push([x * 64, y * 64, (x + y) * 64]);
            }
        }
        v
    }

    fn put_all(store: &TileStore, ks: &[Coord]) {
        ks.par_iter().for_each(|&k| {
            store.put(DF, k, &df_tile(k)).unwrap();
            store.put(CP, k, &cp_tile(k)).unwrap();
            store.put(FLAGS, k, &mask_tile(k)).unwrap();
        });
    }

    fn check_all(store: &TileStore, ks: &[Coord]) {
        for &k in ks {
            assert_eq!(store.get::<f32>(DF, k).unwrap().unwrap(), df_tile(k));
            assert_eq!(store.get::<[f32; 3]>(CP, k).unwrap().unwrap(), cp_tile(k));
            assert_eq!(store.get::<u8>(FLAGS, k).unwrap().unwrap(), mask_tile(k));
        }
        let mut sorted = ks.to_vec();
        sorted.sort();
        for kind in [DF, CP, FLAGS] {
            assert_eq!(store.keys(kind), sorted);
        }
    }

    #[test]
    fn round_trip_parallel_and_reopen() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let ks = keys(6);
        let store = TileStore::create(&dir).unwrap();
        put_all(&store, &ks);
        check_all(&store, &ks); // visible to the writing handle before commit
        assert!(store.contains(DF, ks[0]) && !store.contains(DF, [1, 2, 3]));
        assert_eq!(store.get::<f32>(DF, [1, 2, 3]).unwrap(), None);
        assert_eq!(store.get::<f32>(7, ks[0]).unwrap(), None);
        store.put::<f32>(DF, [9, 9, 9], &[]).unwrap();
        assert_eq!(store.get::<f32>(DF, [9, 9, 9]).unwrap().unwrap(), Vec::<f32>::new());
        assert!(store.remove(DF, [9, 9, 9]));
        store.commit().unwrap();
        drop(store);
        let reopened = TileStore::open(&dir).unwrap();
        check_all(&reopened, &ks);
    }

    #[test]
    fn same_content_any_order_and_threads() {
        let tmp = tempfile::tempdir().unwrap();
        let ks = keys(4);
        let a = TileStore::create(&tmp.path().join("a")).unwrap();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        pool.install(|| put_all(&a, &ks));
        let b = TileStore::create(&tmp.path().join("b")).unwrap();
        let mut rev = ks.clone();
        rev.reverse();
        put_all(&b, &rev);
        for kind in [DF, CP, FLAGS] {
            assert_eq!(a.keys(kind), b.keys(kind));
        }
        for &k in &ks {
            assert_eq!(a.get::<f32>(DF, k).unwrap(), b.get::<f32>(DF, k).unwrap());
            assert_eq!(a.get::<u8>(FLAGS, k).unwrap(), b.get::<u8>(FLAGS, k).unwrap());
        }
    }

    #[test]
    fn uncommitted_puts_invisible_after_reopen() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let store = TileStore::create(&dir).unwrap();
        store.put(DF, [0, 0, 0], &df_tile([0, 0, 0])).unwrap();
        store.commit().unwrap();
        store.put(DF, [64, 0, 0], &df_tile([64, 0, 0])).unwrap();
        store.put(DF, [0, 0, 0], &df_tile([5, 5, 5])).unwrap(); // uncommitted replacement
        drop(store); // "crash": no commit
        let r = TileStore::open(&dir).unwrap();
        assert_eq!(r.keys(DF), vec![[0, 0, 0]]);
        assert_eq!(r.get::<f32>(DF, [0, 0, 0]).unwrap().unwrap(), df_tile([0, 0, 0]));
        assert!(!r.contains(DF, [64, 0, 0]));
        // A new writer never appends to the old run's segment.
        r.put(DF, [128, 0, 0], &df_tile([128, 0, 0])).unwrap();
        r.commit().unwrap();
        assert!(dir.join(seg_name(2)).exists());
        let r2 = TileStore::open(&dir).unwrap();
        assert_eq!(r2.keys(DF), vec![[0, 0, 0], [128, 0, 0]]);
    }

    /// A committed store with two DF tiles; returns the first tile's location.
    fn two_tiles(dir: &Path) -> (Loc, Loc) {
        let store = TileStore::create(dir).unwrap();
        store.put(DF, [0, 0, 0], &df_tile([0, 0, 0])).unwrap();
        store.put(DF, [0, 0, 64], &df_tile([0, 0, 64])).unwrap();
        store.commit().unwrap();
        let e = store.entries.read().unwrap();
        (e[&(DF, [0, 0, 0])], e[&(DF, [0, 0, 64])])
    }

    fn patch(path: &Path, at: u64, f: impl FnOnce(&mut u8)) {
        let mut b = fs::read(path).unwrap();
        f(&mut b[at as usize]);
        fs::write(path, b).unwrap();
    }

    #[test]
    fn flipped_byte_is_corrupt_and_names_tile() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let (a, b) = two_tiles(&dir);
        let seg = dir.join(seg_name(a.seg));
        patch(&seg, a.offset + a.len / 2 + 10, |x| *x ^= 0x40); // in the zstd frame
        patch(&seg, b.offset + 30, |x| *x ^= 0x01); // in the header
        let r = TileStore::open(&dir).unwrap();
        for (key, what) in [([0, 0, 0], ""), ([0, 0, 64], "header checksum")] {
            match r.get::<f32>(DF, key) {
                Err(StoreError::Corrupt { what: w, path, .. }) => {
                    assert!(w.contains(&format!("{key:?}")) && w.contains(what), "{w}");
                    assert_eq!(path, seg);
                }
                other => panic!("expected Corrupt, got {other:?}"),
            }
        }
        assert!(r.remove(DF, [0, 0, 0]));
        assert_eq!(r.get::<f32>(DF, [0, 0, 0]).unwrap(), None);
    }

    #[test]
    fn truncated_segment_is_corrupt() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let (a, b) = two_tiles(&dir);
        let seg = dir.join(seg_name(a.seg));
        OpenOptions::new().write(true).open(&seg).unwrap().set_len(b.offset + b.len - 1).unwrap();
        let r = TileStore::open(&dir).unwrap();
        assert_eq!(r.get::<f32>(DF, [0, 0, 0]).unwrap().unwrap(), df_tile([0, 0, 0]));
        let e = r.get::<f32>(DF, [0, 0, 64]).unwrap_err();
        assert!(matches!(&e, StoreError::Corrupt { what, .. } if what.contains("truncated") && what.contains("[0, 0, 64]")), "{e}");
    }

    #[test]
    fn version_mismatch_reported() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let (a, _) = two_tiles(&dir);
        patch(&dir.join(seg_name(a.seg)), a.offset + 4, |x| *x = 9);
        let r = TileStore::open(&dir).unwrap();
        assert!(matches!(r.get::<f32>(DF, [0, 0, 0]), Err(StoreError::Version { found: 9, supported: FORMAT_VERSION, .. })));
        patch(&dir.join(INDEX_NAME), 4, |x| *x = 7);
        assert!(matches!(TileStore::open(&dir), Err(StoreError::Version { found: 7, .. })));
    }

    #[test]
    fn corrupt_index_detected() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        two_tiles(&dir);
        patch(&dir.join(INDEX_NAME), 20, |x| *x ^= 1);
        assert!(matches!(TileStore::open(&dir), Err(StoreError::Corrupt { what, .. }) if what.contains("index checksum")));
        assert!(matches!(TileStore::open(&tmp.path().join("none")), Err(StoreError::NotAStore(_)) | Err(StoreError::Io { .. })));
    }

    #[test]
    fn type_size_mismatch() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        two_tiles(&dir);
        let r = TileStore::open(&dir).unwrap();
        match r.get::<[f32; 3]>(DF, [0, 0, 0]) {
            Err(StoreError::TypeMismatch { stored: 4, requested: 12, kind: DF, .. }) => {}
            other => panic!("expected TypeMismatch, got {other:?}"),
        }
    }

    #[test]
    fn create_over_existing_store_fails() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        TileStore::create(&dir).unwrap();
        assert!(matches!(TileStore::create(&dir), Err(StoreError::Exists(p)) if p == dir));
        // Orphan segments of a run that never committed count too.
        let d2 = tmp.path().join("t");
        fs::create_dir(&d2).unwrap();
        fs::write(d2.join(seg_name(1)), b"x").unwrap();
        assert!(matches!(TileStore::create(&d2), Err(StoreError::Exists(_))));
    }

    #[test]
    fn unwritable_locations_give_io() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("plain-file");
        fs::write(&file, b"").unwrap();
        let e = TileStore::create(&file.join("s")).err().expect("store under a file must fail");
        assert!(matches!(&e, StoreError::Io { path, .. } if path.starts_with(&file)), "{e}");
    }

    #[test]
    fn commit_failure_keeps_committed_state() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let store = TileStore::create(&dir).unwrap();
        store.put(DF, [0, 0, 0], &df_tile([0, 0, 0])).unwrap();
        store.commit().unwrap();
        store.put(DF, [64, 0, 0], &df_tile([64, 0, 0])).unwrap();
        fs::create_dir(dir.join(INDEX_TMP_NAME)).unwrap(); // the temp index cannot be written
        let e = store.commit().unwrap_err();
        assert!(matches!(&e, StoreError::Io { path, .. } if path.ends_with(INDEX_TMP_NAME)), "{e}");
        assert_eq!(TileStore::open(&dir).unwrap().keys(DF), vec![[0, 0, 0]]);
        fs::remove_dir(dir.join(INDEX_TMP_NAME)).unwrap();
        store.commit().unwrap();
        assert_eq!(TileStore::open(&dir).unwrap().keys(DF), vec![[0, 0, 0], [64, 0, 0]]);
    }

    #[test]
    fn full_disk_on_put_is_io_and_recoverable() {
        let full = OpenOptions::new().write(true).open("/dev/full").expect("/dev/full (Linux)");
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("s");
        let store = TileStore::create(&dir).unwrap();
        store.put(DF, [0, 0, 0], &df_tile([0, 0, 0])).unwrap();
        store.commit().unwrap();
        {
            let mut w = store.writer.lock().unwrap();
            w.active = Some(ActiveSegment { id: 99, path: PathBuf::from("/dev/full"), file: full, len: 0, synced: 0 });
        }
        let e = store.put(DF, [64, 0, 0], &df_tile([64, 0, 0])).unwrap_err();
        assert!(matches!(&e, StoreError::Io { path, source } if path == Path::new("/dev/full") && source.raw_os_error() == Some(28)), "{e}");
        assert!(!store.contains(DF, [64, 0, 0]));
        // The failed segment is abandoned; the next put starts a new one.
        store.put(DF, [64, 0, 0], &df_tile([64, 0, 0])).unwrap();
        store.commit().unwrap();
        let r = TileStore::open(&dir).unwrap();
        assert_eq!(r.get::<f32>(DF, [64, 0, 0]).unwrap().unwrap(), df_tile([64, 0, 0]));
    }
}
