//! Pictures of VDB files, for a look without Blender or Houdini: a slice
//! through a file's solid, zone and medial axis ([`mod@slice`]), a shaded view
//! of a level set's surface ([`shade`]), and a contact sheet of a family's
//! pictures ([`sheet`]), as 8-bit RGB [`Image`]s written as PNG.
//!
//! Everything here is deterministic: the same files and options give the
//! same pixels (the shaded view is computed per pixel, in parallel, with
//! no order-dependent step), and the PNG encoder's settings are fixed.
//! Grids are read with [`crate::vdb`], so half-float files and OpenVDB's
//! own files work as well as ours.

use std::path::Path;

use crate::tree::{align, leaf_offset, lower_slot, upper_slot, Coord, Tree, LEAF_DIM, UPPER_SPAN};
use crate::vdb::{GridClass, ReadGrid, VdbError, VdbFile};

pub mod shade;
pub mod sheet;
pub mod slice;

mod font;

/// An 8-bit RGB picture, rows from the top.
#[derive(Clone, PartialEq, Eq, Debug)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width · height` RGB triples, row by row from the top.
    pub rgb: Vec<u8>,
}

/// Why a picture could not be made.
#[derive(thiserror::Error, Debug)]
#[non_exhaustive]
pub enum PreviewError {
    /// A file could not be read as VDB.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The reader's error.
        source: VdbError,
    },
    /// A file lacks the grid the picture needs.
    #[error("{path}: no grid {wanted} (grids: {available})")]
    NoGrid {
        /// The file.
        path: String,
        /// The grid or grids looked for, e.g. `"mz"` or `"df, mz or ma"`.
        wanted: String,
        /// The grids the file has.
        available: String,
    },
    /// A grid is of a value type we do not decode.
    #[error("{path}: grid {name:?} is of type {type_name}, not a float grid")]
    NotFloat {
        /// The file.
        path: String,
        /// The grid.
        name: String,
        /// Its type.
        type_name: String,
    },
    /// The grids have no active voxel: there is nothing to frame.
    #[error("{path}: the grids shown have no active voxels")]
    Empty {
        /// The file (or files).
        path: String,
    },
    /// An option out of range (the message names it).
    #[error("{0}")]
    Invalid(String),
    /// Writing the PNG failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

impl Image {
    /// A picture of one colour.
    pub fn filled(width: u32, height: u32, colour: [u8; 3]) -> Image {
        let n = width as usize * height as usize;
        Image { width, height, rgb: colour.iter().copied().cycle().take(3 * n).collect() }
    }

    /// The colour at `(x, y)` (from the top left).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y as usize * self.width as usize + x as usize);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Sets the colour at `(x, y)`; outside the picture nothing happens.
    pub fn set(&mut self, x: u32, y: u32, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Copies `other` in with its top left corner at `(x, y)` (clipped).
    pub fn paste(&mut self, other: &Image, x: u32, y: u32) {
        for r in 0..other.height {
            for c in 0..other.width {
                self.set(x + c, y + r, other.pixel(c, r));
            }
        }
    }

    /// The picture as PNG bytes (8-bit RGB, fixed compression and filter,
    /// no time stamp: the same picture always gives the same bytes).
    pub fn png_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        enc.set_filter(png::FilterType::Paeth);
        // Writing to a Vec cannot fail, and the data has the size the
        // header says.
        let mut w = enc.write_header().expect("PNG header to a Vec");
        w.write_image_data(&self.rgb).expect("PNG data of the declared size");
        w.finish().expect("PNG end to a Vec");
        out
    }

    /// Writes the picture as a PNG file through a temporary file
    /// ([`crate::output::write_with`]).
    ///
    /// # Errors
    /// [`PreviewError::Write`] when the file cannot be written.
    pub fn write_png(&self, path: &Path) -> Result<(), PreviewError> {
        let bytes = self.png_bytes();
        crate::output::write_with(path, |f| std::io::Write::write_all(f, &bytes))
            .map_err(|source| PreviewError::Write { path: path.display().to_string(), source })
    }
}

/// The voxel box `[lo, hi]` (inclusive) a picture frames.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Bounds {
    /// Lowest voxel.
    pub lo: Coord,
    /// Highest voxel.
    pub hi: Coord,
}

impl Bounds {
    /// The smallest box holding both.
    pub fn union(self, o: Bounds) -> Bounds {
        Bounds { lo: std::array::from_fn(|a| self.lo[a].min(o.lo[a])), hi: std::array::from_fn(|a| self.hi[a].max(o.hi[a])) }
    }
}

/// Reads a VDB file for a picture.
///
/// # Errors
/// [`PreviewError::Read`] with the reader's message.
pub fn read(path: &Path) -> Result<VdbFile, PreviewError> {
    crate::vdb::read_file(path).map_err(|source| PreviewError::Read { path: path.display().to_string(), source })
}

/// The grid `name` of `file` with its decoded tree, `Ok(None)` when the
/// file has no such grid.
///
/// # Errors
/// [`PreviewError::NotFloat`] when the grid is not a float grid.
pub(crate) fn float_grid<'a>(file: &'a VdbFile, path: &Path, name: &str) -> Result<Option<(&'a ReadGrid, &'a Tree)>, PreviewError> {
    let Some(g) = file.grids.iter().find(|g| g.info.name == name) else { return Ok(None) };
    match &g.tree {
        Some(t) => Ok(Some((g, t))),
        None => Err(PreviewError::NotFloat { path: path.display().to_string(), name: name.into(), type_name: g.info.type_name.clone() }),
    }
}

/// The names of `file`'s grids, for messages.
pub(crate) fn grid_names(file: &VdbFile) -> String {
    let names: Vec<&str> = file.grids.iter().map(|g| g.info.name.as_str()).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// Whether a grid's voxel counts as "in" for a picture: a level set's
/// inside (value < 0), any other grid's active voxels.
pub(crate) fn is_in(g: &ReadGrid, tree: &Tree, c: Coord) -> bool {
    let p = tree.probe(c);
    if g.info.class == Some(GridClass::LevelSet) {
        p.value() < 0.0
    } else {
        p.active()
    }
}

/// A tree reader that remembers the last leaf it found, for the many
/// neighbouring look-ups of a ray or a slice (OpenVDB's `ValueAccessor`
/// in small).
pub(crate) struct Accessor<'a> {
    tree: &'a Tree,
    leaf: Option<(Coord, &'a [f32])>,
}

impl<'a> Accessor<'a> {
    pub(crate) fn new(tree: &'a Tree) -> Self {
        Accessor { tree, leaf: None }
    }

    /// The value at `c`.
    pub(crate) fn get(&mut self, c: Coord) -> f32 {
        let origin = c.map(|x| x & !(LEAF_DIM - 1));
        if let Some((o, values)) = self.leaf {
            if o == origin {
                return values[leaf_offset(c)];
            }
        }
        let up_origin = align(c, UPPER_SPAN);
        let leaf = match self.tree.uppers.binary_search_by(|u| u.origin.cmp(&up_origin)) {
            Ok(i) => self.tree.uppers[i].child(upper_slot(c)).and_then(|lo| lo.child(lower_slot(c))),
            Err(_) => None,
        };
        match leaf {
            Some(l) => {
                self.leaf = Some((l.origin, &l.values[..]));
                l.values[leaf_offset(c)]
            }
            None => self.tree.get(c),
        }
    }
}

/// What picture is made of each file.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum View {
    /// A slice ([`mod@slice`]).
    Slice(slice::SliceSpec),
    /// A shaded view of a level set's surface ([`shade`]).
    Shade(shade::Camera),
}

/// A picture of one file, or a contact sheet of several.
#[derive(Clone, PartialEq, Debug)]
pub struct PreviewJob {
    /// The files (see [`sheet::expand`] for a family's name).
    pub files: Vec<std::path::PathBuf>,
    /// The picture of each.
    pub view: View,
    /// The grid shown: for a slice, this one alone instead of `df`, `mz`
    /// and `ma`; for a shaded view, this level set instead of `mz` (or `df`
    /// in a file without `mz`).
    pub grid: Option<String>,
    /// Columns of a contact sheet (`None`: about 16:9).
    pub columns: Option<usize>,
}

/// The grid a shaded view of `file` shows, and its colour.
fn shaded_grid(file: &VdbFile, path: &Path, grid: Option<&str>) -> Result<(String, [u8; 3]), PreviewError> {
    let name = match grid {
        Some(g) => g.to_string(),
        None if file.grids.iter().any(|g| g.info.name == "mz") => "mz".into(),
        None if file.grids.iter().any(|g| g.info.name == "df") => "df".into(),
        None => {
            return Err(PreviewError::NoGrid {
                path: path.display().to_string(),
                wanted: "mz or df (--grid NAME picks another)".into(),
                available: grid_names(file),
            })
        }
    };
    let colour = if name == "mz" { shade::ZONE_COLOUR } else { shade::SURFACE_COLOUR };
    Ok((name, colour))
}

/// The box a picture of `file` frames.
fn frame_box(file: &VdbFile, path: &Path, job: &PreviewJob) -> Result<Bounds, PreviewError> {
    match job.view {
        View::Slice(_) => slice::bounds(file, path, job.grid.as_deref()),
        View::Shade(_) => {
            let (name, _) = shaded_grid(file, path, job.grid.as_deref())?;
            shade::level_set(file, path, &name).map(|(_, _, b)| b)
        }
    }
}

/// The picture of `file` framing `b`.
fn picture(file: &VdbFile, path: &Path, job: &PreviewJob, b: Bounds) -> Result<Image, PreviewError> {
    match &job.view {
        View::Slice(spec) => slice::render(file, path, spec, job.grid.as_deref(), Some(b)).map(|(img, _)| img),
        View::Shade(camera) => {
            let (name, colour) = shaded_grid(file, path, job.grid.as_deref())?;
            let (tree, transform, _) = shade::level_set(file, path, &name)?;
            shade::render(tree, transform, b, camera, colour)
        }
    }
}

/// The picture of `job`'s one file, or the contact sheet of its files (all
/// framed alike: the box holding every file's grids, each panel labelled
/// with its γ). Files are read one at a time, twice for a sheet (once for
/// the common frame), so a family never needs more memory than a member.
///
/// # Errors
/// Any [`PreviewError`] of reading or picturing a file.
pub fn render_files(job: &PreviewJob) -> Result<Image, PreviewError> {
    match job.files.as_slice() {
        [] => Err(PreviewError::Invalid("no file to picture".into())),
        [path] => {
            let file = read(path)?;
            let b = frame_box(&file, path, job)?;
            picture(&file, path, job, b)
        }
        files => {
            let mut common: Option<Bounds> = None;
            for path in files {
                let b = frame_box(&read(path)?, path, job)?;
                common = Some(common.map_or(b, |c| c.union(b)));
            }
            let common = common.expect("at least two files");
            let mut panels = Vec::with_capacity(files.len());
            for path in files {
                let file = read(path)?;
                panels.push((picture(&file, path, job, common)?, sheet::label(&file)));
            }
            let (w, h) = (panels[0].0.width, panels[0].0.height);
            sheet::contact_sheet(&panels, sheet::columns(panels.len(), w, h, job.columns))
        }
    }
}
