//! OpenVDB `.vdb` files: our own writer and reader for float grids on the
//! standard `Tree4<float, 5, 4, 3>` ([`crate::tree::Tree`]).
//!
//! No Rust crate writes VDB, so this module implements the archive format
//! directly (OpenVDB `io/Archive.cc`, `io/Compression.{h,cc}`,
//! `tree/{RootNode,InternalNode,LeafNode}.h`, `math/Maps.h`; see
//! `ANCHORS.md` §B.2). Files we write carry file format
//! [`FILE_VERSION`] 224 and library version 10.0, so OpenVDB 10 and newer
//! (Debian's pyopenvdb, `vdb_print`, Blender, Houdini) read them without a
//! warning.
//!
//! Layout of what we write, in order:
//! 1. archive header (magic, versions, `hasGridOffsets = 1`, a UUID derived
//!    from a hash of the file's contents, file metadata, grid count);
//! 2. per grid: a descriptor (unique name, type, instance parent, grid /
//!    block / end offsets), the per-grid compression flags, grid metadata
//!    (sorted by name, as OpenVDB's `MetaMap` does), the transform, the
//!    topology (root tiles and children in ascending `(x, y, z)` order,
//!    internal nodes with their masks and mask-compressed tile values, leaf
//!    value masks), then the leaf buffers in the same depth-first order.
//!
//! With [`WriteOptions::half_float`] the values are stored as 16-bit
//! halves, as OpenVDB's `saveFloatAsHalf` stores them (grid type suffix
//! [`HALF_FLOAT_SUFFIX`], metadata `is_saved_as_half_float`).
//!
//! Output is deterministic: the same grids and options give the same bytes.
//!
//! The reader accepts what the writer writes and what OpenVDB 10 writes by
//! default (Blosc + active-mask compression, half-float grids, root tiles,
//! several grids, instanced grids, metadata of any type), for file versions
//! [`MIN_READ_VERSION`] and newer. Grids of value types other than float are
//! described ([`GridInfo`]) but not decoded. Bad input never panics: every
//! count and length is checked against the file size and every failure is a
//! [`VdbError`].

use std::io::{Read, Seek, Write};
use std::path::Path;

use crate::store::LeafSource;
use crate::tree::Tree;

#[path = "vdb/codec.rs"]
mod codec;
#[path = "vdb/read.rs"]
mod read;
#[path = "vdb/write.rs"]
mod write;

#[cfg(test)]
#[path = "vdb/tests.rs"]
mod tests;

/// The file format version we write (`OPENVDB_FILE_VERSION` of OpenVDB 4 to 12).
pub const FILE_VERSION: u32 = 224;
/// The oldest file format version the reader accepts
/// (`OPENVDB_FILE_VERSION_NODE_MASK_COMPRESSION`: per-grid compression flags
/// and per-node mask-compression bytes).
pub const MIN_READ_VERSION: u32 = 222;
/// The newest file format version known to have the layout we parse
/// (225 = OpenVDB 13's `HALF_GRID`; float grids are unchanged). Newer
/// versions are read as well, as OpenVDB does, on the same layout.
pub const MAX_KNOWN_VERSION: u32 = 225;
/// The library version `(major, minor)` we record in the header.
pub const LIBRARY_VERSION: (u32, u32) = (10, 0);
/// The magic number at byte 0, stored as a little-endian `i64`.
pub const MAGIC: i64 = 0x5644_4220;
/// Grid type name of a float grid on the 5-4-3 tree.
pub const FLOAT_GRID_TYPE: &str = "Tree_float_5_4_3";
/// Suffix OpenVDB appends to a grid type stored as 16-bit halves.
pub const HALF_FLOAT_SUFFIX: &str = "_HalfFloat";

/// Per-grid compression flag: no compression.
pub const COMPRESS_NONE: u32 = 0;
/// Per-grid compression flag: zlib-compressed value blocks.
pub const COMPRESS_ZIP: u32 = 0x1;
/// Per-grid compression flag: inactive values left out where they are
/// reconstructible (per-node metadata byte plus an optional selection mask).
pub const COMPRESS_ACTIVE_MASK: u32 = 0x2;
/// Per-grid compression flag: Blosc (LZ4, byte shuffle) value blocks.
pub const COMPRESS_BLOSC: u32 = 0x4;

/// The grid class, stored as the `"class"` metadata string.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum GridClass {
    /// `"level set"`: a narrow-band signed distance field.
    LevelSet,
    /// `"fog volume"`: a density field, background 0.
    FogVolume,
    /// `"unknown"` (also what other class strings, e.g. `"staggered"`, read as).
    Unknown,
}

impl GridClass {
    /// The metadata string OpenVDB uses for this class.
    pub fn as_str(self) -> &'static str {
        match self {
            GridClass::LevelSet => "level set",
            GridClass::FogVolume => "fog volume",
            GridClass::Unknown => "unknown",
        }
    }

    /// Parses a `"class"` metadata string; anything unrecognised is `Unknown`.
    pub fn from_name(s: &str) -> GridClass {
        match s {
            "level set" => GridClass::LevelSet,
            "fog volume" => GridClass::FogVolume,
            _ => GridClass::Unknown,
        }
    }
}

/// A metadata value (OpenVDB's `TypedMetadata` types we know, plus any other
/// type kept as raw bytes).
#[derive(Clone, PartialEq, Debug)]
pub enum MetaValue {
    /// `"string"`.
    String(String),
    /// `"bool"`.
    Bool(bool),
    /// `"int32"`.
    Int32(i32),
    /// `"int64"`.
    Int64(i64),
    /// `"float"`.
    Float(f32),
    /// `"double"`.
    Double(f64),
    /// `"vec3i"`.
    Vec3i([i32; 3]),
    /// `"vec3s"`.
    Vec3s([f32; 3]),
    /// `"vec3d"`.
    Vec3d([f64; 3]),
    /// Any other type (`"mat4d"`, `"__delayedload"`, …), or a known type
    /// whose stored size is wrong: its type name and the stored bytes.
    Other {
        /// The stored type name.
        type_name: String,
        /// The value's bytes as stored.
        bytes: Vec<u8>,
    },
}

impl MetaValue {
    /// The OpenVDB type name of this value.
    pub fn type_name(&self) -> &str {
        match self {
            MetaValue::String(_) => "string",
            MetaValue::Bool(_) => "bool",
            MetaValue::Int32(_) => "int32",
            MetaValue::Int64(_) => "int64",
            MetaValue::Float(_) => "float",
            MetaValue::Double(_) => "double",
            MetaValue::Vec3i(_) => "vec3i",
            MetaValue::Vec3s(_) => "vec3s",
            MetaValue::Vec3d(_) => "vec3d",
            MetaValue::Other { type_name, .. } => type_name,
        }
    }
}

/// A linear index-to-world transform: `world = index * scale + translation`
/// (voxel centres on the integer lattice).
#[derive(Clone, PartialEq, Debug)]
pub struct Transform {
    /// OpenVDB map type name. On write it is ignored and chosen from `scale`
    /// and `translation`: `UniformScaleMap` (uniform scale, no translation),
    /// `UniformScaleTranslateMap` (uniform scale), else `ScaleTranslateMap`.
    /// On read it is the stored name; for `AffineMap`, `UnitaryMap` and
    /// `NonlinearFrustumMap` the scale is the matrix diagonal and the
    /// translation its last row (a rotation is not represented).
    pub map: String,
    /// Index-to-world scale per axis (the voxel size when positive).
    pub scale: [f64; 3],
    /// World position of index `(0, 0, 0)`.
    pub translation: [f64; 3],
}

impl Transform {
    /// A uniform voxel size with no translation.
    pub fn uniform(voxel_size: f64) -> Self {
        Transform { map: "UniformScaleMap".into(), scale: [voxel_size; 3], translation: [0.0; 3] }
    }

    /// Voxel size per axis (`|scale|`).
    pub fn voxel_size(&self) -> [f64; 3] {
        self.scale.map(f64::abs)
    }
}

/// A float grid to write.
#[derive(Clone, PartialEq, Debug)]
pub struct Grid {
    /// Grid name (`"name"` metadata; also the descriptor name, made unique
    /// with OpenVDB's `"\x1e<n>"` suffix when names repeat or are empty).
    pub name: String,
    /// Grid class.
    pub class: GridClass,
    /// Index-to-world transform.
    pub transform: Transform,
    /// The values.
    pub tree: Tree,
    /// User metadata (e.g. our parameters). The writer adds `class`, `name`,
    /// `file_bbox_min`, `file_bbox_max`, `file_compression`, `file_mem_bytes`,
    /// `file_voxel_count` and, for half floats, `is_saved_as_half_float`
    /// itself; user entries with those keys are replaced.
    pub metadata: Vec<(String, MetaValue)>,
}

/// A grid to write, borrowing its parts; see [`Grid`] for the fields.
#[derive(Clone, Copy)]
pub struct GridView<'a> {
    /// Grid name.
    pub name: &'a str,
    /// Grid class.
    pub class: GridClass,
    /// Index-to-world transform.
    pub transform: &'a Transform,
    /// The values.
    pub values: &'a dyn LeafSource,
    /// User metadata.
    pub metadata: &'a [(String, MetaValue)],
}

impl<'a> From<&'a Grid> for GridView<'a> {
    fn from(g: &'a Grid) -> Self {
        GridView { name: &g.name, class: g.class, transform: &g.transform, values: &g.tree, metadata: &g.metadata }
    }
}

/// The codec applied to value blocks.
#[derive(Clone, Copy, PartialEq, Eq, Debug, serde::Serialize, serde::Deserialize)]
pub enum Codec {
    /// Raw values.
    None,
    /// zlib (kept on level sets too, unlike OpenVDB's own writer; its
    /// reader honours the stored flag).
    Zip,
    /// Blosc 1 frames, LZ4 with byte shuffle (OpenVDB's default).
    Blosc,
}

/// Options for [`write_file`] / [`write_to`].
#[derive(Clone, PartialEq, Debug)]
pub struct WriteOptions {
    /// Value-block codec. Default [`Codec::Blosc`], as OpenVDB.
    pub codec: Codec,
    /// Leave out reconstructible inactive values (`COMPRESS_ACTIVE_MASK`).
    /// Default `true`.
    pub active_mask: bool,
    /// File-level metadata.
    pub file_metadata: Vec<(String, MetaValue)>,
    /// Store every grid's values as 16-bit halves, as OpenVDB's
    /// `saveFloatAsHalf` does: the grid type gets the `_HalfFloat` suffix
    /// and the metadata `is_saved_as_half_float = true`; leaf and tile
    /// values go to IEEE binary16 (rounded to nearest, ties to even), and
    /// the values stored as f32 beside them (background, a node's inactive
    /// values) are rounded to half precision too, except root tiles, which
    /// OpenVDB keeps in full. A negative value that would round to −0 is
    /// stored as the smallest negative half instead (a level set's inside
    /// stays negative), and a finite value beyond ±65504 is an error
    /// ([`VdbError::InvalidInput`]). Default `false`.
    pub half_float: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions { codec: Codec::Blosc, active_mask: true, file_metadata: Vec::new(), half_float: false }
    }
}

impl WriteOptions {
    /// The per-grid compression flags these options produce.
    pub fn compression_flags(&self) -> u32 {
        let codec = match self.codec {
            Codec::None => COMPRESS_NONE,
            Codec::Zip => COMPRESS_ZIP,
            Codec::Blosc => COMPRESS_BLOSC,
        };
        codec | if self.active_mask { COMPRESS_ACTIVE_MASK } else { 0 }
    }
}

/// What a file says about one grid, whatever its value type.
#[derive(Clone, PartialEq, Debug)]
pub struct GridInfo {
    /// Grid name (the descriptor name without OpenVDB's `"\x1e<n>"` suffix).
    pub name: String,
    /// Grid type without the half-float suffix, e.g. `"Tree_float_5_4_3"`.
    pub type_name: String,
    /// The `"class"` metadata, if present.
    pub class: Option<GridClass>,
    /// Index-to-world transform.
    pub transform: Transform,
    /// Per-grid compression flags (`COMPRESS_*`).
    pub compression: u32,
    /// All grid metadata as stored (including `class`, `name`, `file_*`).
    pub metadata: Vec<(String, MetaValue)>,
    /// Values are stored as 16-bit halves (type suffix `_HalfFloat`).
    pub half_float: bool,
    /// The whole stored matrix of an `AffineMap` or `UnitaryMap`
    /// (OpenVDB's `Mat4d`, row-major, acting on row vectors:
    /// `world = (i, j, k, 1)·M`), of which `transform` keeps only the
    /// diagonal and the translation; `None` for the other maps.
    pub matrix: Option<[f64; 16]>,
}

/// One grid read from a file.
#[derive(Clone, PartialEq, Debug)]
pub struct ReadGrid {
    /// Descriptor, metadata and transform.
    pub info: GridInfo,
    /// The values, for float 5-4-3 grids (full or half); `None` for value
    /// types we do not decode (vec3s, bool, double, points, …).
    pub tree: Option<Tree>,
}

/// A whole `.vdb` file.
#[derive(Clone, PartialEq, Debug)]
pub struct VdbFile {
    /// File format version.
    pub file_version: u32,
    /// Library version `(major, minor)` of the writer.
    pub library_version: (u32, u32),
    /// The 36-character UUID string.
    pub uuid: String,
    /// File-level metadata.
    pub metadata: Vec<(String, MetaValue)>,
    /// The grids, in file order.
    pub grids: Vec<ReadGrid>,
}

/// Errors of the VDB reader and writer.
#[derive(thiserror::Error, Debug)]
#[non_exhaustive]
pub enum VdbError {
    /// An I/O error of the underlying file or stream.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The input does not start with the VDB magic number.
    #[error("not a VDB file (bad magic number)")]
    NotVdb,
    /// The file format version is older than [`MIN_READ_VERSION`].
    #[error("unsupported VDB file format version {0} (need {MIN_READ_VERSION} or newer)")]
    UnsupportedVersion(u32),
    /// The input is damaged or inconsistent; the message says what and at
    /// which byte offset.
    #[error("corrupt VDB data: {0}")]
    Corrupt(String),
    /// A valid file uses a feature this reader does not implement.
    #[error("unsupported VDB feature: {0}")]
    Unsupported(String),
    /// The writer was given something it cannot write (invalid tree, zero
    /// scale, empty metadata name, …).
    #[error("cannot write VDB: {0}")]
    InvalidInput(String),
    /// The leaves of a spilled tree could not be read back.
    #[error("reading spilled leaves back: {0}")]
    Spill(String),
}

/// Writes `grids` to `path`, atomically: the data goes to a new temporary
/// file beside it, is fsynced and then renamed over `path`, so `path` never
/// holds a partial file ([`crate::output`]: `path` must be a regular file
/// or a new name). On error the temporary file is removed.
///
/// # Errors
/// [`VdbError::InvalidInput`] for unwritable grids, [`VdbError::Io`] for
/// file system errors and refused targets.
pub fn write_file(path: &Path, grids: &[&Grid], opts: &WriteOptions) -> Result<(), VdbError> {
    let views: Vec<GridView<'_>> = grids.iter().map(|g| GridView::from(*g)).collect();
    write_views(path, &views, opts)
}

/// [`write_file`] for grids given as views (some with spilled trees).
pub fn write_views(path: &Path, grids: &[GridView<'_>], opts: &WriteOptions) -> Result<(), VdbError> {
    crate::output::write_with(path, |f| write::write_archive(f, grids, opts))
}

/// Writes `grids` as a complete `.vdb` archive to `w`, starting at its
/// current position (offsets in the file are absolute stream positions, as
/// OpenVDB's).
///
/// # Errors
/// [`VdbError::InvalidInput`] for unwritable grids, [`VdbError::Io`] for
/// stream errors.
pub fn write_to<W: Write + Seek>(w: &mut W, grids: &[&Grid], opts: &WriteOptions) -> Result<(), VdbError> {
    let views: Vec<GridView<'_>> = grids.iter().map(|g| GridView::from(*g)).collect();
    write::write_archive(w, &views, opts)
}

/// [`write_to`] for grids given as views (some with spilled trees).
pub fn write_views_to<W: Write + Seek>(w: &mut W, grids: &[GridView<'_>], opts: &WriteOptions) -> Result<(), VdbError> {
    write::write_archive(w, grids, opts)
}

/// Reads a whole `.vdb` file.
///
/// # Errors
/// [`VdbError::NotVdb`], [`VdbError::UnsupportedVersion`],
/// [`VdbError::Corrupt`] (with what and where), [`VdbError::Unsupported`],
/// [`VdbError::Io`].
pub fn read_file(path: &Path) -> Result<VdbFile, VdbError> {
    let mut f = crate::infile::open(path)?;
    read_from(&mut f)
}

/// Reads a whole `.vdb` archive from `r`, starting at its current position.
///
/// # Errors
/// As [`read_file`].
pub fn read_from<R: Read + Seek>(r: &mut R) -> Result<VdbFile, VdbError> {
    read::read_archive(r)
}
