//! Stage cache (`--cache DIR`): the results of the stages every γ shares —
//! the level set, Ω's Betti numbers and the thinned medial axis — kept in a
//! [`TileStore`] so that a second run with other γ values, or a run started
//! again after it was killed, skips the distance, medial-axis and thinning
//! stages.
//!
//! **Key.** An entry is named by the xxh3-64 of everything those stages
//! depend on, fed field by field (the caller's [`CacheKey`], built by
//! [`crate::pipeline::key::StageKey`]: input content hash, lattice,
//! half-width, α, sign mode, MA rule and its parameters, thinning mode, the
//! crate version and [`CACHE_FORMAT`]). Its description (`name = value`
//! lines) is stored in the entry and compared on load, so a hash collision
//! is a miss, never a wrong result. A family member's records and
//! checkpoints are named the same way from the key and the member's own
//! ([`crate::pipeline::key::ZoneKey`]).
//!
//! **Atomicity.** An entry is written into `DIR/<hash>.partial-<pid>`,
//! committed (the store fsyncs its segments and index), and only then
//! renamed to `DIR/<hash>`. A run killed at any point leaves either no
//! entry or a complete one (plus a partial directory the next save of that
//! key removes), so a restarted run either recomputes or reuses finished
//! work, and the output is byte-identical either way (every stage is
//! deterministic).
//!
//! **Integrity.** Every tile carries the store's xxh3 checksum. A tile that
//! fails it, or a payload of the wrong shape, makes [`StageCache::load`]
//! return [`Lookup::Corrupt`] with what failed; the caller reports it,
//! drops the entry and recomputes. Bad bytes are never used.
//!
//! **Layout.** The level set is stored node by node (one tile per upper
//! node, one per lower node with its leaves, one for root tiles) so that it
//! is rebuilt exactly, inactive tiles and values included. MA points are
//! stored in cells of [`MA_CELL`]³ voxels keyed by cell origin, ascending.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::distance::SdfStats;
use crate::medial::points::MaPoint;
use crate::store::LeafSource;
use crate::store::{io_err, StoreError, TileStore};
use crate::tiles::TileKind;
use crate::topology::Betti;
use crate::tree::{align, BitMask, Coord, LowerNode, RootTile, UpperNode, UPPER_SLOTS};

/// Version of the cache's tile layout (2: medial checkpoints hold
/// [`crate::medial::depth::DepthBlock`]s; 3: and their sheet voxels as bits per
/// block; 4: the sheet voxels inside the DF blocks); part of every key.
pub const CACHE_FORMAT: u32 = 5;
/// Edge of the cells MA points are stored in, voxels.
pub const MA_CELL: i32 = 64;

const KIND_META: u16 = 1;
const KIND_ROOT: u16 = 2;
const KIND_UPPER: u16 = 3;
const KIND_LOWER: u16 = 4;
const KIND_MA: u16 = 5;
const KIND_MEDIAL_TILE: u16 = 6;
const KIND_THIN: u16 = 7;
const KIND_DISTANCE_TILE: u16 = 8;
/// Finished tiles between two commits of a [`Checkpoint`] at most.
pub const COMMIT_EVERY: usize = 32;
/// Time after a commit of a [`Checkpoint`] from which the next saved tile
/// is committed at once: a run killed loses the tiles saved in at most this
/// time (and at most [`COMMIT_EVERY`] of them), however long a tile takes.
pub const COMMIT_INTERVAL: std::time::Duration = std::time::Duration::from_secs(10);

/// One value of a [`CacheKey`], fed to the hash with a tag of its kind.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyValue {
    /// A name or a content hash.
    Text(String),
    /// A real parameter, hashed by its bits (so `0.1` and
    /// `0.1000000000000001` differ).
    Float(f64),
    /// A count or a version.
    Int(i64),
    /// A switch.
    Flag(bool),
    /// A lattice corner.
    Coord([i32; 3]),
}

impl From<&str> for KeyValue {
    fn from(v: &str) -> Self {
        KeyValue::Text(v.to_string())
    }
}

impl From<String> for KeyValue {
    fn from(v: String) -> Self {
        KeyValue::Text(v)
    }
}

impl From<f64> for KeyValue {
    fn from(v: f64) -> Self {
        KeyValue::Float(v)
    }
}

impl From<u32> for KeyValue {
    fn from(v: u32) -> Self {
        KeyValue::Int(i64::from(v))
    }
}

impl From<i64> for KeyValue {
    fn from(v: i64) -> Self {
        KeyValue::Int(v)
    }
}

impl From<bool> for KeyValue {
    fn from(v: bool) -> Self {
        KeyValue::Flag(v)
    }
}

impl From<[i32; 3]> for KeyValue {
    fn from(v: [i32; 3]) -> Self {
        KeyValue::Coord(v)
    }
}

impl std::fmt::Display for KeyValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeyValue::Text(t) => f.write_str(t),
            // `{:?}` of an f64 reads back as the same bits.
            KeyValue::Float(x) => write!(f, "{x:?}"),
            KeyValue::Int(i) => write!(f, "{i}"),
            KeyValue::Flag(b) => write!(f, "{b}"),
            KeyValue::Coord([x, y, z]) => write!(f, "[{x}, {y}, {z}]"),
        }
    }
}

/// What a cache entry depends on: named, typed fields in a fixed order.
/// The entry's name is the xxh3-64 of the fields fed one by one (name,
/// then a tag of the value's kind and its bytes), and the `name = value`
/// lines ([`Self::description`]) are stored in the entry and compared on
/// load. [`Default`] is a key with no field; [`CacheKey::new`] starts with
/// the crate version and [`CACHE_FORMAT`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CacheKey {
    fields: Vec<(String, KeyValue)>,
}

impl CacheKey {
    /// A key holding the crate version and [`CACHE_FORMAT`].
    pub fn new() -> Self {
        let mut k = CacheKey::default();
        k.push("medzone", env!("CARGO_PKG_VERSION"));
        k.push("cache_format", CACHE_FORMAT);
        k
    }

    /// Adds one dependency.
    pub fn push(&mut self, name: &str, value: impl Into<KeyValue>) {
        self.fields.push((name.to_string(), value.into()));
    }

    /// The fields, in order.
    pub fn fields(&self) -> impl Iterator<Item = (&str, &KeyValue)> {
        self.fields.iter().map(|(n, v)| (n.as_str(), v))
    }

    /// This key's fields followed by `other`'s, each named `prefix.name`.
    pub fn joined(&self, prefix: &str, other: &CacheKey) -> CacheKey {
        let mut k = self.clone();
        k.fields.extend(other.fields.iter().map(|(n, v)| (format!("{prefix}.{n}"), v.clone())));
        k
    }

    /// The full description: one `name = value` line per field.
    pub fn description(&self) -> String {
        self.fields.iter().map(|(n, v)| format!("{n} = {v}")).collect::<Vec<_>>().join("\n")
    }

    /// xxh3-64 of the fields, each fed as its name's length and bytes,
    /// then its kind's tag and its value's bytes (little-endian).
    pub fn digest(&self) -> u64 {
        let mut h = xxhash_rust::xxh3::Xxh3::new();
        let bytes = |h: &mut xxhash_rust::xxh3::Xxh3, b: &[u8]| {
            h.update(&(b.len() as u64).to_le_bytes());
            h.update(b);
        };
        for (name, value) in &self.fields {
            bytes(&mut h, name.as_bytes());
            match value {
                KeyValue::Text(t) => {
                    h.update(&[1]);
                    bytes(&mut h, t.as_bytes());
                }
                KeyValue::Float(x) => {
                    h.update(&[2]);
                    h.update(&x.to_bits().to_le_bytes());
                }
                KeyValue::Int(i) => {
                    h.update(&[3]);
                    h.update(&i.to_le_bytes());
                }
                KeyValue::Flag(b) => h.update(&[4, u8::from(*b)]),
                KeyValue::Coord(c) => {
                    h.update(&[5]);
                    for v in c {
                        h.update(&v.to_le_bytes());
                    }
                }
            }
        }
        h.digest()
    }

    /// The entry's name: [`Self::digest`] in hex.
    pub fn hash(&self) -> String {
        format!("{:016x}", self.digest())
    }
}

/// Finished family members of one key, in `DIR/<hash>.zones/`: per output
/// file a small JSON record holding the zone's summary and the xxh3 of the
/// file's bytes, written after the file is in place. A run started again
/// skips every γ whose record matches (same key, zone key — the zone
/// parameters and γ — and output path) and whose file is still there with
/// those bytes.
pub struct ZoneRecords {
    dir: PathBuf,
    stage: CacheKey,
}

/// What [`ZoneRecords::lookup`] found for one γ.
#[derive(Debug, PartialEq)]
pub enum ZoneLookup<T> {
    /// Recorded, and the output is there with the recorded bytes.
    Done(T),
    /// Not recorded, or its output is gone or altered.
    Missing,
    /// The record is there but cannot be read or parsed: why.
    Damaged(String),
}

#[derive(Serialize, Deserialize)]
struct ZoneRecord<T> {
    output_xxh3: String,
    summary: T,
}

impl StageCache {
    /// The zone records of this key.
    pub fn zone_records(&self) -> ZoneRecords {
        ZoneRecords { dir: self.root.join(format!("{}.zones", self.key.hash())), stage: self.key.clone() }
    }
}

impl ZoneRecords {
    fn path(&self, zone: &CacheKey, output: &Path) -> PathBuf {
        let output = std::fs::canonicalize(output.parent().unwrap_or(Path::new(".")))
            .map(|d| d.join(output.file_name().unwrap_or_default()))
            .unwrap_or_else(|_| output.to_path_buf());
        let mut id = self.stage.joined("zone", zone);
        id.push("output", output.display().to_string());
        self.dir.join(format!("{}.json", id.hash()))
    }

    /// Per-tile checkpoints of the kernel search of one γ (its zone key
    /// `zone`), in `DIR/<hash>.zones/<id>.wip/`: a killed run started
    /// again takes the zone's finished tiles from it
    /// ([`crate::tiles::TileKind::Zone`]; the zone's level
    /// set is computed tile by tile as the distance stage's is). Remove it
    /// with [`Checkpoint::finish`] once the γ's record is stored.
    pub fn checkpoint(&self, zone: &CacheKey) -> Result<Checkpoint, StoreError> {
        let search = self.search(zone)?;
        Checkpoint::open(self.dir.join(format!("{}.wip", search.hash())), search.description())
    }

    /// Removes what is left of one γ's checkpoint (a run killed after its
    /// record was stored, while it removed the checkpoint); best effort.
    pub fn discard_checkpoint(&self, zone: &CacheKey) {
        if let Ok(search) = self.search(zone) {
            let dir = self.dir.join(format!("{}.wip", search.hash()));
            if dir.exists() {
                let _ = std::fs::remove_dir_all(dir);
            }
        }
    }

    /// What one γ's kernel search depends on, whose hash names its
    /// checkpoint and lock; creates the records' folder.
    fn search(&self, zone: &CacheKey) -> Result<CacheKey, StoreError> {
        let mut search = self.stage.joined("zone", zone);
        search.push("purpose", "zone kernel search");
        std::fs::create_dir_all(&self.dir).map_err(io_err(&self.dir))?;
        Ok(search)
    }

    /// Locks one γ (its zone key `zone`) of this key against other
    /// runs while this one searches, writes and records it; see
    /// [`StageCache::lock`]. A run that waited finds the γ recorded when its
    /// output path is the same.
    pub fn lock(&self, zone: &CacheKey, on_wait: impl FnOnce()) -> Result<EntryLock, StoreError> {
        let search = self.search(zone)?;
        EntryLock::acquire(&self.dir.join(format!("{}.lock", search.hash())), on_wait)
    }

    /// The summary of a finished γ whose output is in place:
    /// [`ZoneLookup::Done`]; [`ZoneLookup::Missing`] when there is no
    /// record, or the output is gone or altered; [`ZoneLookup::Damaged`]
    /// when the record cannot be read or parsed (the γ is then computed
    /// again and its record rewritten).
    pub fn lookup<T: serde::de::DeserializeOwned>(&self, zone: &CacheKey, output: &Path) -> ZoneLookup<T> {
        let path = self.path(zone, output);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return ZoneLookup::Missing,
            Err(e) => return ZoneLookup::Damaged(format!("{}: {e}", path.display())),
        };
        let record: ZoneRecord<T> = match serde_json::from_slice(&bytes) {
            Ok(r) => r,
            Err(e) => return ZoneLookup::Damaged(format!("{}: {e}", path.display())),
        };
        match file_hash(output) {
            Ok(h) if h == record.output_xxh3 => ZoneLookup::Done(record.summary),
            _ => ZoneLookup::Missing,
        }
    }

    /// Records a finished γ (after its output file is in place).
    pub fn store<T: Serialize>(&self, zone: &CacheKey, output: &Path, summary: &T) -> Result<(), StoreError> {
        std::fs::create_dir_all(&self.dir).map_err(io_err(&self.dir))?;
        let record = ZoneRecord { output_xxh3: file_hash(output).map_err(io_err(output))?, summary };
        let bytes = serde_json::to_vec_pretty(&record).map_err(|e| corrupt(format!("zone record: {e}")))?;
        let path = self.path(zone, output);
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io_err(&path))
    }
}

/// The folder of the tile tasks' stores of plan `plan` under the cache
/// folder `root`, for the stage key of hash `key`:
/// `root/<key>.tasks/<plan>` (plans sharing a cache keep theirs apart).
pub fn tile_tasks_dir(root: &Path, key: &str, plan: u64) -> PathBuf {
    root.join(format!("{key}.tasks")).join(format!("{plan:016x}"))
}

/// xxh3-64 of a file's bytes, in hex (the input part of a key, and the
/// record of a finished output). Read in 1 MiB pieces: outputs at 2048³
/// are gigabytes.
pub fn file_hash(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut file = crate::infile::open(path)?;
    let mut hasher = xxhash_rust::xxh3::Xxh3::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => hasher.update(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(format!("{:016x}", hasher.digest()))
}

/// Figures of the cached stages, stored beside the tiles.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Meta {
    description: String,
    background: f32,
    sdf_stats: SdfStats,
    domain_betti: Betti,
    marked_voxels: usize,
    ma_points: usize,
    /// Wall times of the stages when they ran, seconds.
    timings: Vec<(String, f64)>,
}

/// The shared stages' results, as stored.
pub struct Cached {
    /// Level set of the solid, in memory or spilled as the load was asked.
    pub level_set: crate::store::TreeData,
    /// Ω: the level set's voxels ≤ 0.
    pub domain: crate::voxelset::VoxelSet,
    /// Distance-stage figures.
    pub sdf_stats: SdfStats,
    /// Betti numbers of Ω.
    pub domain_betti: Betti,
    /// Voxels the MA rule marked before thinning.
    pub marked_voxels: usize,
    /// The thinned medial axis, ascending by voxel.
    pub ma: Vec<MaPoint>,
    /// Wall times of the stages when they ran, seconds.
    pub timings: Vec<(String, f64)>,
}

/// What [`StageCache::load`] found.
pub enum Lookup {
    /// A complete entry for this key.
    Hit(Box<Cached>),
    /// No entry.
    Miss,
    /// An entry that fails a check (what failed); it must be recomputed.
    Corrupt(String),
}

/// An exclusive lock on a cache entry (or on one γ of it), held by one run
/// at a time so that two runs sharing a cache folder never write the same
/// checkpoint or entry at once; released when dropped, and by the system
/// when the process dies (an advisory `flock` on a small file beside the
/// entry, which stays).
#[derive(Debug)]
pub struct EntryLock {
    _file: std::fs::File,
}

/// How many more times [`EntryLock::acquire`] tries a lock it found taken
/// before it waits.
const PROBE_RETRIES: u32 = 5;

impl EntryLock {
    /// Whether a process holds the lock at `path` (a missing file is not
    /// held; nothing is created). The probe takes a shared lock for an
    /// instant, so probes at once from many processes never see each
    /// other as holders.
    pub fn is_held(path: &Path) -> bool {
        let Ok(file) = std::fs::OpenOptions::new().write(true).open(path) else { return false };
        matches!(file.try_lock_shared(), Err(std::fs::TryLockError::WouldBlock))
    }

    /// Locks `path` (created if missing), calling `on_wait` first when
    /// another process holds it, then waiting for it. A lock taken away
    /// only by a probe of [`EntryLock::is_held`] is tried again a few
    /// times over some milliseconds before that counts as waiting.
    pub fn acquire(path: &Path, on_wait: impl FnOnce()) -> Result<EntryLock, StoreError> {
        let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(path).map_err(io_err(path))?;
        for attempt in 0..=PROBE_RETRIES {
            match file.try_lock() {
                Ok(()) => return Ok(EntryLock { _file: file }),
                Err(std::fs::TryLockError::WouldBlock) if attempt < PROBE_RETRIES => std::thread::sleep(std::time::Duration::from_millis(2)),
                Err(std::fs::TryLockError::WouldBlock) => {}
                Err(std::fs::TryLockError::Error(e)) => return Err(io_err(path)(e)),
            }
        }
        on_wait();
        file.lock().map_err(io_err(path))?;
        Ok(EntryLock { _file: file })
    }
}

/// The cache entry of one key under a cache directory.
pub struct StageCache {
    root: PathBuf,
    key: CacheKey,
}

fn corrupt(what: impl Into<String>) -> StoreError {
    StoreError::Corrupt { what: what.into(), path: PathBuf::new(), offset: 0 }
}

impl StageCache {
    /// The entry of `key` under `root` (nothing is touched yet).
    pub fn new(root: &Path, key: CacheKey) -> Self {
        StageCache { root: root.to_path_buf(), key }
    }

    /// The entry's directory.
    pub fn dir(&self) -> PathBuf {
        self.root.join(self.key.hash())
    }

    /// The key.
    pub fn key(&self) -> &CacheKey {
        &self.key
    }

    /// Checks that the cache directory exists or can be created and that
    /// files can be written in it, before any work is done.
    pub fn check_writable(&self) -> Result<(), StoreError> {
        std::fs::create_dir_all(&self.root).map_err(io_err(&self.root))?;
        let probe = self.root.join(format!(".probe-{}", std::process::id()));
        std::fs::write(&probe, b"medzone").map_err(io_err(&probe))?;
        std::fs::remove_file(&probe).map_err(io_err(&probe))
    }

    /// Locks this key's entry and checkpoint against other runs, for as long
    /// as the result lives: call it before [`StageCache::load`] and keep it
    /// until the entry is saved. When another run holds it, `on_wait` is
    /// called and the call waits; that run's entry is then a hit.
    pub fn lock(&self, on_wait: impl FnOnce()) -> Result<EntryLock, StoreError> {
        std::fs::create_dir_all(&self.root).map_err(io_err(&self.root))?;
        EntryLock::acquire(&self.root.join(format!("{}.lock", self.key.hash())), on_wait)
    }

    /// Reads the entry, checking every tile.
    pub fn load(&self) -> Lookup {
        self.load_into(None)
    }

    /// [`Self::load`], with the level set's leaves written to `spill` one
    /// lower node at a time as they are read (never all in memory).
    pub fn load_into(&self, spill: Option<&std::sync::Arc<crate::store::Spill>>) -> Lookup {
        let dir = self.dir();
        if !dir.join(crate::store::INDEX_NAME).exists() {
            return Lookup::Miss;
        }
        match self.read(&dir, spill) {
            Ok(Some(c)) => Lookup::Hit(Box::new(c)),
            Ok(None) => Lookup::Miss,
            Err(e) => Lookup::Corrupt(e.to_string()),
        }
    }

    fn read(&self, dir: &Path, spill: Option<&std::sync::Arc<crate::store::Spill>>) -> Result<Option<Cached>, StoreError> {
        let store = TileStore::open(dir)?;
        let Some(meta) = store.get::<u8>(KIND_META, [0; 3])? else {
            return Err(corrupt("cache entry without its figures"));
        };
        let meta: Meta = serde_json::from_slice(&meta).map_err(|e| corrupt(format!("cache figures: {e}")))?;
        if meta.description != self.key.description() {
            return Ok(None);
        }
        let (level_set, domain) = match spill {
            Some(spill) => read_level_set(&store, meta.background, &crate::tiles::ToSpill(spill))?,
            None => read_level_set(&store, meta.background, &crate::tiles::InMemory)?,
        };
        let mut ma = Vec::with_capacity(meta.ma_points);
        for cell in store.keys(KIND_MA) {
            let words = store.get::<u32>(KIND_MA, cell)?.ok_or_else(|| corrupt("MA cell vanished"))?;
            if words.len() % MaPoint::WORDS != 0 {
                return Err(corrupt(format!("MA cell {cell:?}: {} words", words.len())));
            }
            for p in words.chunks_exact(MaPoint::WORDS) {
                let m = MaPoint::from_words(p);
                if align(m.coord, MA_CELL) != cell {
                    return Err(corrupt(format!("MA cell {cell:?} holds voxel {:?}", m.coord)));
                }
                ma.push(m);
            }
        }
        if ma.len() != meta.ma_points {
            return Err(corrupt(format!("{} MA points stored, {} expected", ma.len(), meta.ma_points)));
        }
        ma.sort_unstable_by_key(|m| m.coord);
        Ok(Some(Cached {
            level_set,
            domain,
            sdf_stats: meta.sdf_stats,
            domain_betti: meta.domain_betti,
            marked_voxels: meta.marked_voxels,
            ma,
            timings: meta.timings,
        }))
    }

    /// Writes the entry (replacing any old one) atomically: into a partial
    /// directory, committed, then renamed into place.
    #[allow(clippy::too_many_arguments)]
    pub fn save(
        &self,
        level_set: &dyn LeafSource,
        sdf_stats: SdfStats,
        domain_betti: Betti,
        marked_voxels: usize,
        ma: &[MaPoint],
        timings: &[(String, f64)],
    ) -> Result<(), StoreError> {
        let dir = self.dir();
        let hash = self.key.hash();
        // Leftovers of killed runs of this key.
        if let Ok(entries) = std::fs::read_dir(&self.root) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(&format!("{hash}.partial-")) {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let partial = self.root.join(format!("{hash}.partial-{}", std::process::id()));
        let result = (|| {
            let store = TileStore::create(&partial)?;
            write_tree(&store, level_set)?;
            let mut cells: std::collections::BTreeMap<Coord, Vec<u32>> = Default::default();
            for m in ma {
                let w = cells.entry(align(m.coord, MA_CELL)).or_default();
                w.extend(m.to_words());
            }
            for (cell, words) in &cells {
                store.put(KIND_MA, *cell, words)?;
            }
            let meta = Meta {
                description: self.key.description(),
                background: level_set.skeleton().background,
                sdf_stats,
                domain_betti,
                marked_voxels,
                ma_points: ma.len(),
                timings: timings.to_vec(),
            };
            let bytes = serde_json::to_vec(&meta).map_err(|e| corrupt(format!("cache figures: {e}")))?;
            store.put(KIND_META, [0; 3], &bytes)?;
            store.commit()?;
            drop(store);
            if dir.exists() {
                std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
            }
            std::fs::rename(&partial, &dir).map_err(io_err(&dir))?;
            std::fs::File::open(&self.root).and_then(|d| d.sync_all()).map_err(io_err(&self.root))
        })();
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&partial);
        }
        result
    }

    /// Deletes the entry (after [`Lookup::Corrupt`]).
    pub fn remove(&self) -> Result<(), StoreError> {
        let dir = self.dir();
        match std::fs::remove_dir_all(&dir) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(StoreError::Io { path: dir, source: e }),
            _ => Ok(()),
        }
    }
}

/// Per-tile checkpoints of the distance, medial and thinning stages for one
/// key, in `DIR/<hash>.wip/` (a tile store holding the key's description),
/// or of one γ's kernel search ([`ZoneRecords::checkpoint`]). Tiles
/// are committed every [`COMMIT_EVERY`] tiles or [`COMMIT_INTERVAL`],
/// whichever comes first; those finished after the last commit before a
/// kill are computed again. A tile that fails its checksum
/// is computed again too (and counted). Removed once the entry is saved.
pub struct Checkpoint {
    store: TileStore,
    dir: PathBuf,
    /// Tiles saved since the last commit, and when that commit was.
    since_commit: std::sync::Mutex<(usize, std::time::Instant)>,
    /// A save this long after the last commit commits.
    commit_interval: std::time::Duration,
    failed: std::sync::atomic::AtomicBool,
    rejected: std::sync::atomic::AtomicU64,
    /// Thinning time between two snapshots.
    snapshot_interval: std::time::Duration,
    /// The last complete thinning snapshot (`thin/`, or `thin.new/` when a
    /// run was killed between finishing one and renaming it), once opened.
    snapshot: std::sync::Mutex<Option<Option<TileStore>>>,
    /// The snapshot being written, in `thin.new/`.
    writing: std::sync::Mutex<Option<TileStore>>,
    resumed_thinning: std::sync::atomic::AtomicBool,
    resumed_distance: std::sync::atomic::AtomicU64,
    resumed_zone: std::sync::atomic::AtomicU64,
    /// Finished stores of a plan's tile tasks, read when this one does not
    /// hold a tile.
    shared_from: Vec<TileStore>,
    /// This process's share of one tiled stage: (stage, index, of).
    share: Option<(TileKind, usize, usize)>,
}

impl StageCache {
    /// Opens this key's checkpoint (resuming a killed run's finished
    /// tiles) or starts an empty one.
    pub fn checkpoint(&self) -> Result<Checkpoint, StoreError> {
        Checkpoint::open(self.root.join(format!("{}.wip", self.key.hash())), self.key.description())
    }

    /// Removes what is left of this key's checkpoint (a run killed after
    /// the entry was saved, while it removed the checkpoint); best effort.
    pub fn discard_checkpoint(&self) {
        let dir = self.root.join(format!("{}.wip", self.key.hash()));
        if dir.exists() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }

    /// The folder of plan `plan`'s tile tasks' stores ([`tile_tasks_dir`]).
    pub fn tile_tasks_dir(&self, plan: u64) -> PathBuf {
        tile_tasks_dir(&self.root, &self.key.hash(), plan)
    }

    /// The store of tile task `index` of the phase `phase` of plan `plan`
    /// (`DIR/<key>.tasks/<plan>/<phase>-<index>`).
    pub fn tile_task_dir(&self, plan: u64, phase: &str, index: usize) -> PathBuf {
        self.tile_tasks_dir(plan).join(format!("{phase}-{index}"))
    }

    /// Opens the store of a plan's tile task as a checkpoint (resuming
    /// what a killed try of it finished).
    pub fn tile_task(&self, plan: u64, phase: &str, index: usize) -> Result<Checkpoint, StoreError> {
        let dir = self.tile_tasks_dir(plan);
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        Checkpoint::open(self.tile_task_dir(plan, phase, index), self.key.description())
    }
}

impl Checkpoint {
    /// The checkpoint in `dir` if it was made for `description` (else it is
    /// removed), or a new one there.
    fn open(dir: PathBuf, description: String) -> Result<Self, StoreError> {
        let reusable = TileStore::open(&dir).ok().filter(|st| st.get::<u8>(KIND_META, [0; 3]).ok().flatten().is_some_and(|d| d == description.as_bytes()));
        let store = match reusable {
            Some(st) => st,
            None => {
                if dir.exists() {
                    std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
                }
                let st = TileStore::create(&dir)?;
                st.put(KIND_META, [0; 3], description.as_bytes())?;
                st.commit()?;
                st
            }
        };
        Ok(Checkpoint {
            store,
            dir,
            since_commit: std::sync::Mutex::new((0, std::time::Instant::now())),
            commit_interval: COMMIT_INTERVAL,
            failed: Default::default(),
            rejected: Default::default(),
            snapshot_interval: std::time::Duration::from_secs(300),
            snapshot: Default::default(),
            writing: Default::default(),
            resumed_thinning: Default::default(),
            resumed_distance: Default::default(),
            resumed_zone: Default::default(),
            shared_from: Vec::new(),
            share: None,
        })
    }

    /// Also reads the tiles of the finished stores in `dirs` (a plan's
    /// tile tasks) when this one does not hold them.
    ///
    /// # Errors
    /// A store that cannot be opened.
    pub fn reading(mut self, dirs: &[PathBuf]) -> Result<Self, StoreError> {
        for d in dirs {
            self.shared_from.push(TileStore::open(d)?);
        }
        Ok(self)
    }

    /// Computes only share `index` of `of` of `kind`'s tiles: those at
    /// positions `index`, `index + of`, … of the stage's list.
    pub fn sharing(mut self, kind: TileKind, index: usize, of: usize) -> Self {
        self.share = Some((kind, index, of.max(1)));
        self
    }

    /// Sets the thinning time between two snapshots (default 5 minutes).
    pub fn with_snapshot_interval(mut self, interval: std::time::Duration) -> Self {
        self.snapshot_interval = interval;
        self
    }

    /// Sets the time after a commit from which the next save commits
    /// (default [`COMMIT_INTERVAL`]; zero commits every tile).
    pub fn with_commit_interval(mut self, interval: std::time::Duration) -> Self {
        self.commit_interval = interval;
        self
    }

    /// Distance-stage tiles taken from the checkpoint of an earlier run.
    pub fn resumed_distance_tiles(&self) -> u64 {
        self.resumed_distance.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Tiles of a zone's kernel search taken from the checkpoint of an
    /// earlier run (a γ's checkpoint, [`ZoneRecords::checkpoint`]).
    pub fn resumed_zone_tiles(&self) -> u64 {
        self.resumed_zone.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether thinning resumed from a snapshot of an earlier run.
    pub fn resumed_thinning(&self) -> bool {
        self.resumed_thinning.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Tiles (and thinning snapshot records) that failed their check and
    /// were computed again.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Commits the tiles saved so far (also done every [`COMMIT_EVERY`]
    /// tiles or [`COMMIT_INTERVAL`]).
    pub fn commit(&self) -> Result<(), StoreError> {
        self.store.commit()
    }

    /// The checkpoint's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The tiles of `kind` this checkpoint's own store holds.
    pub fn tiles(&self, kind: TileKind) -> usize {
        self.store.keys(store_kind(kind)).len()
    }

    /// Whether every tile saved was kept (a failed write stops keeping).
    pub fn kept_all(&self) -> bool {
        !self.failed.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Deletes the checkpoint (the entry it led to is saved).
    pub fn finish(self) {
        let dir = self.dir.clone();
        drop(self);
        let _ = std::fs::remove_dir_all(dir);
    }
}

impl Checkpoint {
    /// Tile `tile` of `kind`, if kept and intact (a damaged one counts as
    /// rejected).
    fn load_kind(&self, kind: u16, tile: Coord) -> Option<Vec<u32>> {
        std::iter::once(&self.store).chain(&self.shared_from).find_map(|st| match st.get::<u32>(kind, tile) {
            Ok(w) => w,
            Err(_) => {
                self.rejected.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                None
            }
        })
    }

    /// Keeps tile `tile` of `kind`, committing every [`COMMIT_EVERY`] tiles
    /// and at the first save once the commit interval has passed since the
    /// last commit;
    /// after a failure nothing more is kept (only the resume is lost).
    fn save_kind(&self, kind: u16, tile: Coord, words: &[u32]) {
        use std::sync::atomic::Ordering::Relaxed;
        if self.failed.load(Relaxed) {
            return;
        }
        if self.store.put(kind, tile, words).is_err() {
            self.failed.store(true, Relaxed);
            return;
        }
        let mut since = self.since_commit.lock().unwrap_or_else(|e| e.into_inner());
        let (n, last) = &mut *since;
        *n += 1;
        if *n >= COMMIT_EVERY || last.elapsed() >= self.commit_interval {
            *n = 0;
            *last = std::time::Instant::now();
            if self.store.commit().is_err() {
                self.failed.store(true, Relaxed);
            }
        }
    }
}

/// The store kind a tile of `kind` is kept under. A zone's tiles are
/// lower nodes as the distance stage's are, kept in the γ's own checkpoint.
fn store_kind(kind: TileKind) -> u16 {
    match kind {
        TileKind::Medial => KIND_MEDIAL_TILE,
        TileKind::Distance | TileKind::Zone => KIND_DISTANCE_TILE,
    }
}

impl crate::tiles::TileCheckpoint for Checkpoint {
    fn load(&self, kind: TileKind, tile: Coord) -> Option<Vec<u32>> {
        self.load_kind(store_kind(kind), tile)
    }

    fn save(&self, kind: TileKind, tile: Coord, words: &[u32]) {
        self.save_kind(store_kind(kind), tile, words)
    }

    fn snapshots(&self) -> Option<&dyn crate::tiles::Snapshots> {
        Some(self)
    }

    fn note_resumed(&self, kind: TileKind) {
        let counter = match kind {
            TileKind::Distance => &self.resumed_distance,
            TileKind::Zone => &self.resumed_zone,
            // The medial stage counts its own (`Marks::resumed_tiles`).
            TileKind::Medial => return,
        };
        counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    fn note_unreadable(&self) {
        self.rejected.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    fn flush(&self) {
        use std::sync::atomic::Ordering::Relaxed;
        if !self.failed.load(Relaxed) && self.store.commit().is_err() {
            self.failed.store(true, Relaxed);
        }
    }

    fn computes(&self, kind: TileKind, position: usize) -> bool {
        self.share.is_none_or(|(k, index, of)| k != kind || position % of == index)
    }
}

/// Thinning snapshots live in `thin/` inside the checkpoint; one is
/// written into `thin.new/`, committed, and renamed over the last.
impl crate::tiles::Snapshots for Checkpoint {
    fn interval(&self) -> std::time::Duration {
        self.snapshot_interval
    }

    fn record(&self, i: u32) -> Option<Vec<u32>> {
        let mut snapshot = self.snapshot.lock().unwrap_or_else(|e| e.into_inner());
        let store = snapshot.get_or_insert_with(|| {
            ["thin", "thin.new"].iter().find_map(|d| TileStore::open(&self.dir.join(d)).ok().filter(|st| st.contains(KIND_THIN, [0; 3])))
        });
        match store.as_ref()?.get::<u32>(KIND_THIN, [i as i32, 0, 0]) {
            Ok(w) => w,
            Err(_) => {
                self.rejected.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                None
            }
        }
    }

    fn begin(&self) -> bool {
        // The last snapshot is not read again once a new one is written.
        *self.snapshot.lock().unwrap_or_else(|e| e.into_inner()) = Some(None);
        let new = self.dir.join("thin.new");
        if new.exists() && std::fs::remove_dir_all(&new).is_err() {
            return false;
        }
        let st = TileStore::create(&new).ok();
        let ok = st.is_some();
        *self.writing.lock().unwrap_or_else(|e| e.into_inner()) = st;
        ok
    }

    fn put(&self, i: u32, words: &[u32]) -> bool {
        let writing = self.writing.lock().unwrap_or_else(|e| e.into_inner());
        writing.as_ref().is_some_and(|st| st.put(KIND_THIN, [i as i32, 0, 0], words).is_ok())
    }

    fn finish(&self) -> bool {
        let Some(st) = self.writing.lock().unwrap_or_else(|e| e.into_inner()).take() else {
            return false;
        };
        if st.commit().is_err() {
            return false;
        }
        drop(st);
        let (last, new) = (self.dir.join("thin"), self.dir.join("thin.new"));
        (!last.exists() || std::fs::remove_dir_all(&last).is_ok()) && std::fs::rename(&new, &last).is_ok()
    }

    fn resumed(&self) {
        self.resumed_thinning.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

const UPPER_WORDS: usize = UPPER_SLOTS + 2 * 2 * 512;

/// Stores every node of `values` (see the module docs); a spilled tree's
/// leaves are read back one lower node at a time.
fn write_tree(store: &TileStore, values: &dyn LeafSource) -> Result<(), StoreError> {
    let tree = values.skeleton();
    let roots: Vec<u32> =
        tree.root_tiles.iter().flat_map(|t| [t.origin[0] as u32, t.origin[1] as u32, t.origin[2] as u32, t.value.to_bits(), t.active as u32]).collect();
    store.put(KIND_ROOT, [0; 3], &roots)?;
    let mut lower = 0;
    for up in &tree.uppers {
        let mut w = Vec::with_capacity(UPPER_WORDS);
        w.extend(up.values.iter().map(|v| v.to_bits()));
        w.extend(up.value_mask.to_u32_words());
        w.extend(up.child_mask.to_u32_words());
        store.put(KIND_UPPER, up.origin, &w)?;
        for low in &up.children {
            let leaves = values.leaves(low, lower)?;
            lower += 1;
            store.put(KIND_LOWER, low.origin, &low.words_with(&leaves))?;
        }
    }
    Ok(())
}

/// Rebuilds the tree [`write_tree`] stored, checking every shape, each
/// lower node handed to `sink` as it is read (a spill writes its leaves
/// out at once), and Ω from it on the way ([`VoxelSet::inside_of`]'s
/// rule). A tree with root tiles (the distance stage makes none) is read
/// into memory.
fn read_level_set<S: crate::tiles::LowerSink>(
    store: &TileStore,
    background: f32,
    sink: &S,
) -> Result<(crate::store::TreeData, crate::voxelset::VoxelSet), StoreError> {
    let roots = store.get::<u32>(KIND_ROOT, [0; 3])?.ok_or_else(|| corrupt("level set without its root"))?;
    if roots.len() % 5 != 0 {
        return Err(corrupt("root tiles of the wrong size"));
    }
    if roots.is_empty() {
        return read_uppers(store, background, sink);
    }
    let (mut tree, domain) = read_uppers(store, background, &crate::tiles::InMemory)?;
    if let crate::store::TreeData::Memory(t) = &mut tree {
        t.root_tiles = roots
            .chunks_exact(5)
            .map(|t| RootTile { origin: [t[0] as i32, t[1] as i32, t[2] as i32], value: f32::from_bits(t[3]), active: t[4] != 0 })
            .collect();
    }
    Ok((tree, domain))
}

/// The upper nodes of a stored tree and their lower nodes ([`read_level_set`]).
fn read_uppers<S: crate::tiles::LowerSink>(
    store: &TileStore,
    background: f32,
    sink: &S,
) -> Result<(crate::store::TreeData, crate::voxelset::VoxelSet), StoreError> {
    use crate::voxelset::VoxelSet;
    let mut domain = VoxelSet::new();
    let (mut lowers, mut tiles, mut blocks) = (Vec::new(), Vec::new(), Vec::new());
    let mut read_lowers = 0;
    for uo in store.keys(KIND_UPPER) {
        let w = store.get::<u32>(KIND_UPPER, uo)?.ok_or_else(|| corrupt("upper node vanished"))?;
        if w.len() != UPPER_WORDS {
            return Err(corrupt(format!("upper node {uo:?}: {} words", w.len())));
        }
        // The node's masks; its tiles and children go to the sink's tree.
        let mut up = UpperNode::filled(uo, background);
        up.value_mask = BitMask::from_u32_words(&w[UPPER_SLOTS..UPPER_SLOTS + 1024]);
        up.child_mask = BitMask::from_u32_words(&w[UPPER_SLOTS + 1024..]);
        for (slot, &bits) in w[..UPPER_SLOTS].iter().enumerate() {
            let o = up.slot_origin(slot);
            if up.child_mask.get(slot) {
                let lw = store.get::<u32>(KIND_LOWER, o)?.ok_or_else(|| corrupt(format!("lower node {o:?} missing")))?;
                let low = LowerNode::from_words(o, background, &lw).map_err(|e| corrupt(format!("lower node {o:?}: {e}")))?;
                blocks.clear();
                VoxelSet::inside_blocks_of_lower(&low, &mut blocks);
                for (b, m) in &blocks {
                    domain.insert_block(*b, m);
                }
                lowers.push(sink.keep(o, low)?);
                read_lowers += 1;
                continue;
            }
            let (value, active) = (f32::from_bits(bits), up.value_mask.get(slot));
            if value.to_bits() != background.to_bits() || active {
                tiles.push((o, value, active));
            }
            if value <= 0.0 {
                domain.insert_region(o, crate::tree::LOWER_SPAN);
            }
        }
    }
    if store.keys(KIND_LOWER).len() != read_lowers {
        return Err(corrupt("lower nodes outside every upper node"));
    }
    Ok((sink.tree(background, lowers, &tiles), domain))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tree::{Leaf, Tree};
    use crate::tree::{LEAF_VOXELS, LOWER_SLOTS};
    use xxhash_rust::xxh3::xxh3_64;

    /// A γ's zone key in these tests: γ and a parameter text.
    fn zone(gamma: f64, params: &str) -> CacheKey {
        let mut k = CacheKey::default();
        k.push("gamma", gamma);
        k.push("params", params);
        k
    }

    #[test]
    fn a_key_hashes_every_field_and_its_kind() {
        let mut base = CacheKey::new();
        base.push("a", 1.0);
        base.push("b", "x");
        let mut other_value = CacheKey::new();
        other_value.push("a", 1.0 + f64::EPSILON);
        other_value.push("b", "x");
        let mut other_kind = CacheKey::new();
        other_kind.push("a", 1i64);
        other_kind.push("b", "x");
        let mut other_name = CacheKey::new();
        other_name.push("a", 1.0);
        other_name.push("c", "x");
        // A name and a value are not confused across their boundary.
        let mut shifted = CacheKey::new();
        shifted.push("a", 1.0);
        shifted.push("bx", "");
        for k in [&other_value, &other_kind, &other_name, &shifted] {
            assert_ne!(k.hash(), base.hash(), "{}", k.description());
        }
        assert_eq!(base.clone().hash(), base.hash());
        assert_eq!(base.description().lines().last(), Some("b = x"));
    }

    #[test]
    fn zone_records_tell_damage_from_absence() {
        let dir = tempfile::tempdir().unwrap();
        let mut key = CacheKey::new();
        key.push("input", "x");
        let records = StageCache::new(&dir.path().join("c"), key).zone_records();
        let out = dir.path().join("z.vdb");
        std::fs::write(&out, b"zone bytes").unwrap();
        assert_eq!(records.lookup::<u32>(&zone(0.5, "p"), &out), ZoneLookup::Missing);
        records.store(&zone(0.5, "p"), &out, &7u32).unwrap();
        assert_eq!(records.lookup::<u32>(&zone(0.5, "p"), &out), ZoneLookup::Done(7));
        assert_eq!(records.lookup::<u32>(&zone(0.6, "p"), &out), ZoneLookup::Missing);
        // A cut record, and one that is not the right shape, are damage.
        let path = records.path(&zone(0.5, "p"), &out);
        let text = std::fs::read(&path).unwrap();
        std::fs::write(&path, &text[..text.len() - 3]).unwrap();
        assert!(matches!(records.lookup::<u32>(&zone(0.5, "p"), &out), ZoneLookup::Damaged(why) if why.contains("EOF")));
        std::fs::write(&path, b"{\"output_xxh3\": 3}").unwrap();
        assert!(matches!(records.lookup::<u32>(&zone(0.5, "p"), &out), ZoneLookup::Damaged(_)));
        // An output that changed after its record is not damage: it is gone.
        records.store(&zone(0.5, "p"), &out, &7u32).unwrap();
        std::fs::write(&out, b"other bytes").unwrap();
        assert_eq!(records.lookup::<u32>(&zone(0.5, "p"), &out), ZoneLookup::Missing);
    }

    #[test]
    fn tile_tasks_split_a_stage_and_their_stores_are_read_back() {
        use crate::tiles::TileCheckpoint;
        let dir = tempfile::tempdir().unwrap();
        let mut key = CacheKey::new();
        key.push("input", "x");
        let cache = StageCache::new(&dir.path().join("c"), key);
        let of = 3;
        let tasks: Vec<Checkpoint> = (0..of).map(|i| cache.tile_task(7, "distance", i).unwrap().sharing(TileKind::Distance, i, of)).collect();
        // Every position of the stage's list falls to exactly one share;
        // another kind is computed whole.
        for position in 0..20 {
            assert_eq!(tasks.iter().filter(|k| k.computes(TileKind::Distance, position)).count(), 1);
            assert!(tasks.iter().all(|k| k.computes(TileKind::Medial, position)));
        }
        for (i, k) in tasks.iter().enumerate() {
            k.save(TileKind::Distance, [i as i32 * 128, 0, 0], &[i as u32, 7]);
            k.flush();
            assert!(k.kept_all() && k.tiles(TileKind::Distance) == 1);
        }
        drop(tasks);
        // The shared task's checkpoint reads each task's tile from its store.
        let stores: Vec<PathBuf> = (0..of).map(|i| cache.tile_task_dir(7, "distance", i)).collect();
        let shared = cache.checkpoint().unwrap().reading(&stores).unwrap();
        for i in 0..of {
            assert_eq!(shared.load(TileKind::Distance, [i as i32 * 128, 0, 0]), Some(vec![i as u32, 7]));
        }
        assert_eq!(shared.load(TileKind::Distance, [999, 0, 0]), None);
        assert!(shared.computes(TileKind::Distance, 5));
        // A missing store is an error, not an empty one.
        assert!(cache.checkpoint().unwrap().reading(&[cache.tile_task_dir(7, "medial", 0)]).is_err());
    }

    fn sample_tree() -> Tree {
        let mut leaves = Vec::new();
        for (i, o) in [[0, 0, 0], [8, 0, 0], [-8, 16, 120], [128, 0, -8]].into_iter().enumerate() {
            let mut l = Leaf::filled(o, 0.3);
            for n in (i..LEAF_VOXELS).step_by(7) {
                l.values[n] = n as f32 * 0.01 - 1.0;
                l.active.set(n, true);
            }
            leaves.push(l);
        }
        let mut by_lower: std::collections::BTreeMap<Coord, Vec<Leaf>> = Default::default();
        for l in leaves {
            by_lower.entry(align(l.origin, 128)).or_default().push(l);
        }
        let lowers = by_lower
            .into_iter()
            .map(|(o, ls)| {
                let mut values = Box::new([0.3f32; LOWER_SLOTS]);
                values[5] = -0.3;
                let mut mask = BitMask::new();
                mask.set(9, true);
                LowerNode::from_parts(o, values, mask, ls)
            })
            .collect();
        Tree::from_lowers(0.3, lowers, &[([256, 0, 0], -0.3, false), ([0, 256, 0], 0.7, true)])
    }

    fn ma() -> Vec<MaPoint> {
        [[0, 0, 0], [70, -3, 2], [-65, 1, 1], [1, 2, 3]].into_iter().map(|c| MaPoint { coord: c, df: c[0] as f32 * 0.125 + 2.0 }).collect()
    }

    fn key(extra: &str) -> CacheKey {
        let mut k = CacheKey::new();
        k.push("test", extra);
        k
    }

    #[test]
    fn file_hash_is_the_xxh3_of_the_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        for len in [0usize, 5, (1 << 20) - 1, 1 << 20, (1 << 20) + 7, 3 << 20] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 31 % 251) as u8).collect();
            let p = dir.path().join(format!("f{len}"));
            std::fs::write(&p, &bytes).unwrap();
            assert_eq!(file_hash(&p).unwrap(), format!("{:016x}", xxh3_64(&bytes)), "{len} bytes");
        }
        assert!(file_hash(&dir.path().join("missing")).is_err());
    }

    #[test]
    fn entry_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), key("a"));
        assert!(matches!(cache.load(), Lookup::Miss));
        let tree = sample_tree();
        let betti = Betti { b0: 1, b1: 2, b2: 0 };
        let stats = SdfStats { tiles: 3, leaves: 4, active_voxels: 5, evaluations: 6, sign_queries: 7 };
        let mut points = ma();
        cache.save(&tree, stats, betti, 42, &points, &[("distance".into(), 1.5)]).unwrap();
        let Lookup::Hit(c) = cache.load() else { panic!("no hit") };
        let read = c.level_set.in_memory().expect("loaded in memory");
        assert_eq!(read.uppers, tree.uppers);
        assert_eq!(read.root_tiles, tree.root_tiles);
        assert_eq!(read.background, tree.background);
        assert_eq!(c.domain, crate::voxelset::VoxelSet::inside_of(&tree));
        // Loaded into a spill, the same tree and Ω.
        let spill = std::sync::Arc::new(crate::store::Spill::create_in(dir.path()).unwrap());
        let Lookup::Hit(s) = cache.load_into(Some(&spill)) else { panic!("no hit") };
        assert!(s.level_set.in_memory().is_none());
        assert_eq!(s.level_set.into_memory().unwrap().uppers, tree.uppers);
        assert_eq!(s.domain, c.domain);
        points.sort_by_key(|m| m.coord);
        assert_eq!(c.ma, points);
        assert_eq!((c.sdf_stats, c.domain_betti, c.marked_voxels), (stats, betti, 42));
        assert_eq!(c.timings, vec![("distance".to_string(), 1.5)]);
        // Another key is another entry.
        assert!(matches!(StageCache::new(dir.path(), key("b")).load(), Lookup::Miss));
    }

    #[test]
    fn flipped_byte_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), key("a"));
        cache.save(&sample_tree(), SdfStats::default(), Betti { b0: 1, b1: 0, b2: 0 }, 1, &ma(), &[]).unwrap();
        // Flip one byte in the middle of every data segment, one at a time.
        let segs: Vec<PathBuf> =
            std::fs::read_dir(cache.dir()).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "mzs")).collect();
        assert!(!segs.is_empty());
        for seg in segs {
            let good = std::fs::read(&seg).unwrap();
            for at in [good.len() / 3, good.len() / 2, good.len() - 3] {
                let mut bad = good.clone();
                bad[at] ^= 0x10;
                std::fs::write(&seg, &bad).unwrap();
                assert!(matches!(cache.load(), Lookup::Corrupt(_)), "byte {at} of {}", seg.display());
            }
            std::fs::write(&seg, &good).unwrap();
        }
        assert!(matches!(cache.load(), Lookup::Hit(_)));
        cache.remove().unwrap();
        assert!(matches!(cache.load(), Lookup::Miss));
    }

    #[test]
    fn partial_entries_are_ignored_and_cleaned() {
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), key("a"));
        let partial = dir.path().join(format!("{}.partial-1", cache.key().hash()));
        std::fs::create_dir_all(&partial).unwrap();
        std::fs::write(partial.join("seg-000001.mzs"), b"half a tile").unwrap();
        assert!(matches!(cache.load(), Lookup::Miss));
        cache.save(&sample_tree(), SdfStats::default(), Betti { b0: 1, b1: 0, b2: 0 }, 1, &ma(), &[]).unwrap();
        assert!(!partial.exists());
        assert!(matches!(cache.load(), Lookup::Hit(_)));
    }

    #[test]
    fn a_save_after_the_commit_interval_is_committed_at_once() {
        use crate::tiles::{TileCheckpoint, TileKind};
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), key("a"));
        let visible = |interval: std::time::Duration, tile: Coord| {
            let writer = cache.checkpoint().unwrap().with_commit_interval(interval);
            writer.save(TileKind::Medial, tile, &[7, 8, 9]);
            // Another process's view: only what is committed.
            let reader = TileStore::open(&dir.path().join(format!("{}.wip", cache.key().hash()))).unwrap();
            let seen = reader.get::<u32>(KIND_MEDIAL_TILE, tile).unwrap();
            drop(writer);
            seen
        };
        // One tile, far from COMMIT_EVERY: kept back by a long interval ...
        assert_eq!(visible(std::time::Duration::from_secs(3600), [0, 0, 0]), None);
        // ... and committed with its save once the interval has passed.
        assert_eq!(visible(std::time::Duration::ZERO, [64, 0, 0]), Some(vec![7, 8, 9]));
    }

    #[test]
    fn probes_of_a_lock_never_see_each_other_as_its_holder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.lock");
        assert!(!EntryLock::is_held(&path), "a missing lock is not held");
        assert!(!path.exists(), "a probe creates nothing");
        let held = EntryLock::acquire(&path, || panic!("nobody holds it yet")).unwrap();
        assert!(EntryLock::is_held(&path));
        drop(held);
        assert!(!EntryLock::is_held(&path));
        // Another process's probe in progress (a shared lock held on its own
        // open file) is not a holder to this probe ...
        let probe = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        probe.lock_shared().unwrap();
        assert!(!EntryLock::is_held(&path), "a probe took another probe for the lock's holder");
        // ... and a taker held off by a probe gets the lock once it ends.
        let mut probe = Some(probe);
        drop(EntryLock::acquire(&path, || drop(probe.take())).unwrap());
    }

    #[test]
    fn a_locked_entry_waits_for_its_holder() {
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), key("a"));
        let held = cache.lock(|| panic!("nobody holds it yet")).unwrap();
        // Other keys and other γ are not held.
        let _other = StageCache::new(dir.path(), key("b")).lock(|| panic!("another key waited")).unwrap();
        let records = cache.zone_records();
        let gamma = records.lock(&zone(0.5, "p"), || panic!("a γ waited")).unwrap();
        let _other_gamma = records.lock(&zone(0.25, "p"), || panic!("another γ waited")).unwrap();
        let _other_params = records.lock(&zone(0.5, "q"), || panic!("other parameters waited")).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::scope(|s| {
            let waiter = s.spawn(|| {
                let tx2 = tx.clone();
                let l = cache.lock(move || tx2.send("waiting").unwrap()).unwrap();
                tx.send("locked").unwrap();
                l
            });
            assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(30)), Ok("waiting"));
            assert!(rx.recv_timeout(std::time::Duration::from_millis(300)).is_err(), "took a held lock");
            drop(held);
            assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(30)), Ok("locked"));
            drop(waiter.join().unwrap());
        });
        // The same γ waits as well.
        std::thread::scope(|s| {
            let waiter = s.spawn(|| records.lock(&zone(0.5, "p"), || tx.send("waiting").unwrap()).unwrap());
            assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(30)), Ok("waiting"));
            drop(gamma);
            drop(waiter.join().unwrap());
        });
    }
}
