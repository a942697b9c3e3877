//! A slice through a medzone file along x, y or z: the solid (`df` < 0),
//! the zone (`mz` < 0) and the medial axis (active `ma` voxels) in
//! distinct colours, the axis over the zone over the solid, one square of
//! pixels per voxel.
//!
//! The picture's axes: a z slice shows x to the right and y up, an x slice
//! y and z, a y slice x and z (world axes, never mirrored).

use std::path::Path;

use super::{float_grid, grid_names, is_in, Bounds, Image, PreviewError};
use crate::tree::Coord;
use crate::tree::Tree;
use crate::vdb::{ReadGrid, VdbFile};

/// Outside the solid.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// The solid outside the zone (`df` < 0).
pub const SOLID: [u8; 3] = [200, 200, 200];
/// The medial zone (`mz` < 0).
pub const ZONE: [u8; 3] = [70, 130, 180];
/// The medial axis (active `ma` voxels).
pub const AXIS: [u8; 3] = [140, 20, 20];

/// The grids a slice shows, bottom layer first, with their colours.
pub const LAYERS: [(&str, [u8; 3]); 3] = [("df", SOLID), ("mz", ZONE), ("ma", AXIS)];

/// The longest side a slice is scaled up to by default, pixels.
pub const DEFAULT_SIDE: u32 = 512;
/// The largest default number of pixels per voxel.
pub const MAX_DEFAULT_SCALE: u32 = 8;

/// A world axis.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Axis {
    /// x.
    X,
    /// y.
    Y,
    /// z.
    Z,
}

impl Axis {
    /// 0, 1 or 2.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }

    /// The picture's horizontal and vertical axes.
    pub fn plane(self) -> (usize, usize) {
        match self {
            Axis::X => (1, 2),
            Axis::Y => (0, 2),
            Axis::Z => (0, 1),
        }
    }

    /// `"x"`, `"y"` or `"z"`.
    pub fn name(self) -> &'static str {
        ["x", "y", "z"][self.index()]
    }
}

/// Where along its axis a slice lies.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum Position {
    /// The middle voxel of the framed box.
    Middle,
    /// A voxel index.
    Index(i32),
    /// A world coordinate, taken to the nearest voxel.
    World(f64),
}

/// Which slice, and how large.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct SliceSpec {
    /// The axis the slice is normal to.
    pub axis: Axis,
    /// Where along it.
    pub position: Position,
    /// Pixels per voxel; `None` for the most that keeps the longest side
    /// within [`DEFAULT_SIDE`] (at least 1, at most [`MAX_DEFAULT_SCALE`]).
    pub scale: Option<u32>,
}

impl SliceSpec {
    /// Parses `z`, `z=40` (a voxel index) or `z=0.25` (a world coordinate:
    /// any number written with a `.` or an exponent).
    ///
    /// # Errors
    /// [`PreviewError::Invalid`] naming `--slice`.
    pub fn parse(s: &str, scale: Option<u32>) -> Result<SliceSpec, PreviewError> {
        let bad = || PreviewError::Invalid(format!("--slice {s:?}: write x, y or z, optionally =INDEX (an integer) or =COORDINATE (e.g. 0.25)"));
        let (axis, pos) = match s.split_once('=') {
            Some((a, p)) => (a, Some(p.trim())),
            None => (s, None),
        };
        let axis = match axis.trim() {
            "x" | "X" => Axis::X,
            "y" | "Y" => Axis::Y,
            "z" | "Z" => Axis::Z,
            _ => return Err(bad()),
        };
        let position = match pos {
            None => Position::Middle,
            Some(p) if p.contains(['.', 'e', 'E']) => match p.parse::<f64>() {
                Ok(w) if w.is_finite() => Position::World(w),
                _ => return Err(bad()),
            },
            Some(p) => Position::Index(p.parse::<i32>().map_err(|_| bad())?),
        };
        if scale == Some(0) {
            return Err(PreviewError::Invalid("--scale must be at least 1 pixel per voxel".into()));
        }
        Ok(SliceSpec { axis, position, scale })
    }
}

/// How a slice's pixels map to voxels.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Frame {
    /// The slice's axis.
    pub axis: Axis,
    /// The voxel index along it.
    pub index: i32,
    /// The framed box.
    pub bounds: Bounds,
    /// Pixels per voxel.
    pub scale: u32,
}

impl Frame {
    /// Width and height in pixels.
    pub fn size(&self) -> (u32, u32) {
        let (u, v) = self.axis.plane();
        let n = |a: usize| (self.bounds.hi[a] - self.bounds.lo[a] + 1) as u32 * self.scale;
        (n(u), n(v))
    }

    /// The voxel pixel `(x, y)` shows.
    pub fn voxel_at(&self, x: u32, y: u32) -> Coord {
        let (u, v) = self.axis.plane();
        let mut c = [0; 3];
        c[self.axis.index()] = self.index;
        c[u] = self.bounds.lo[u] + (x / self.scale) as i32;
        c[v] = self.bounds.hi[v] - (y / self.scale) as i32;
        c
    }

    /// The centre pixel of voxel `c`'s square (its slice coordinate is
    /// ignored), `None` outside the frame.
    pub fn pixel_of(&self, c: Coord) -> Option<(u32, u32)> {
        let (u, v) = self.axis.plane();
        let b = self.bounds;
        if c[u] < b.lo[u] || c[u] > b.hi[u] || c[v] < b.lo[v] || c[v] > b.hi[v] {
            return None;
        }
        let x = (c[u] - b.lo[u]) as u32 * self.scale + self.scale / 2;
        let y = (b.hi[v] - c[v]) as u32 * self.scale + self.scale / 2;
        Some((x, y))
    }
}

/// The grids of `file` a slice shows: `df`, `mz`, `ma` (those present),
/// or the one grid `only` (drawn in the solid's colour).
///
/// # Errors
/// [`PreviewError::NoGrid`] when none is there, [`PreviewError::NotFloat`].
pub fn layers<'a>(file: &'a VdbFile, path: &Path, only: Option<&str>) -> Result<Vec<(&'a ReadGrid, &'a Tree, [u8; 3])>, PreviewError> {
    let wanted: Vec<(&str, [u8; 3])> = match only {
        Some(name) => vec![(name, SOLID)],
        None => LAYERS.to_vec(),
    };
    let mut out = Vec::new();
    for (name, colour) in &wanted {
        if let Some((g, t)) = float_grid(file, path, name)? {
            out.push((g, t, *colour));
        }
    }
    if out.is_empty() {
        let names: Vec<&str> = wanted.iter().map(|w| w.0).collect();
        return Err(PreviewError::NoGrid { path: path.display().to_string(), wanted: names.join(", "), available: grid_names(file) });
    }
    Ok(out)
}

/// The box of the active voxels of the grids a slice of `file` shows.
///
/// # Errors
/// As [`layers`]; [`PreviewError::Empty`] when they have no active voxel.
pub fn bounds(file: &VdbFile, path: &Path, only: Option<&str>) -> Result<Bounds, PreviewError> {
    layers(file, path, only)?
        .iter()
        .filter_map(|(_, t, _)| t.active_bbox().map(|(lo, hi)| Bounds { lo, hi }))
        .reduce(Bounds::union)
        .ok_or_else(|| PreviewError::Empty { path: path.display().to_string() })
}

/// The slice of `file` framed by `frame_box` (its own [`bounds`] when
/// `None`), and how its pixels map to voxels.
///
/// # Errors
/// As [`bounds`]; [`PreviewError::Invalid`] for a slice outside the box.
pub fn render(file: &VdbFile, path: &Path, spec: &SliceSpec, only: Option<&str>, frame_box: Option<Bounds>) -> Result<(Image, Frame), PreviewError> {
    let layers = layers(file, path, only)?;
    let b = match frame_box {
        Some(b) => b,
        None => bounds(file, path, only)?,
    };
    let a = spec.axis.index();
    let index = match spec.position {
        Position::Middle => b.lo[a] + (b.hi[a] - b.lo[a]) / 2,
        Position::Index(i) => i,
        Position::World(w) => {
            let t = &layers[0].0.info.transform;
            let i = ((w - t.translation[a]) / t.scale[a]).round();
            if !(i.abs() < i32::MAX as f64) {
                return Err(PreviewError::Invalid(format!("--slice {}={w}: beyond the voxel lattice", spec.axis.name())));
            }
            i as i32
        }
    };
    if index < b.lo[a] || index > b.hi[a] {
        return Err(PreviewError::Invalid(format!(
            "--slice {}: voxel {index} lies outside the grids' voxels {}..{} along {}",
            spec.axis.name(),
            b.lo[a],
            b.hi[a],
            spec.axis.name()
        )));
    }
    let (u, v) = spec.axis.plane();
    let side = |a: usize| (b.hi[a] as i64 - b.lo[a] as i64 + 1) as u64;
    let longest = side(u).max(side(v));
    let scale = spec.scale.unwrap_or_else(|| (DEFAULT_SIDE as u64 / longest).clamp(1, MAX_DEFAULT_SCALE as u64) as u32);
    let (w, h) = (side(u) * scale as u64, side(v) * scale as u64);
    if w * h > 1 << 28 {
        return Err(PreviewError::Invalid(format!("the slice would be {w} × {h} pixels; lower --scale")));
    }
    let frame = Frame { axis: spec.axis, index, bounds: b, scale };
    let (w, h) = frame.size();
    let mut img = Image::filled(w, h, BACKGROUND);
    for y in (0..h).step_by(scale as usize) {
        for x in (0..w).step_by(scale as usize) {
            let c = frame.voxel_at(x, y);
            let mut colour = BACKGROUND;
            for (g, t, col) in &layers {
                if is_in(g, t, c) {
                    colour = *col;
                }
            }
            if colour != BACKGROUND {
                for dy in 0..scale {
                    for dx in 0..scale {
                        img.set(x + dx, y + dy, colour);
                    }
                }
            }
        }
    }
    Ok((img, frame))
}
