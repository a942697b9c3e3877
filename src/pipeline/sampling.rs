//! How a run's lattice is chosen from its input: voxels along the longest
//! side, or a voxel size; checked against what a VDB file and our index
//! arithmetic hold before the lattice is made. The messages name the
//! command line's options (`--resolution`, `--voxel-size`).

use crate::error::{Error, Result};
use crate::input::Source;
use crate::lattice::GridSpec;

/// The smallest voxel size: OpenVDB's scale maps need a determinant
/// h³ ≥ 3·10⁻¹⁵, about (1.443·10⁻⁵)³, and so does our writer.
pub const MIN_VOXEL_DETERMINANT: f64 = 3e-15;

/// How the lattice is chosen.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Sampling {
    /// Voxels along the longest side of the input's bounding box (≥ 2).
    Resolution(u32),
    /// Voxel edge in world units.
    VoxelSize(f64),
}

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

impl Sampling {
    /// The lattice for `source`, padded so a band of `half_width` voxels
    /// fits.
    ///
    /// # Errors
    /// [`Error::Invalid`] when the input's box is empty or infinite, the
    /// resolution or voxel size is out of range, or the coordinates do not
    /// fit the f32 values and i32 indices of a grid.
    pub fn lattice(self, source: &Source, half_width: f64) -> Result<GridSpec> {
        let b = source.bounds();
        let pad = half_width.ceil() as i32 + 1;
        let longest = b.size().max_element();
        if !(longest > 0.0 && longest.is_finite()) {
            return Err(invalid("the input has an empty or infinite bounding box".into()));
        }
        // The voxel size is checked before the lattice is made from it.
        let h = match self {
            Sampling::Resolution(n) => {
                if n < 2 {
                    return Err(invalid("--resolution must be at least 2".into()));
                }
                longest / n as f64
            }
            Sampling::VoxelSize(h) => {
                if !(h > 0.0 && h.is_finite()) {
                    return Err(invalid(format!("--voxel-size must be a positive, finite voxel size, got {h}")));
                }
                if longest / h < 2.0 {
                    return Err(invalid(format!("--voxel-size {h} gives fewer than 2 voxels along the input's longest side ({longest})")));
                }
                h
            }
        };
        // Every value is an f32 (distances up to the half-width, and world
        // positions in the files' metadata and the MA points).
        let reach = b.min.abs().max(b.max.abs()).max_element() + f64::from(pad) * h;
        if !(reach < f64::from(f32::MAX) / 4.0 && longest < f64::from(f32::MAX) / 4.0) {
            return Err(invalid(format!("the input's coordinates (up to {reach:e}) are too large for the f32 values of a VDB grid")));
        }
        if !(h * h * h >= MIN_VOXEL_DETERMINANT) {
            return Err(invalid(format!(
                "voxel size {h:e} is below {:.4e}, the smallest a VDB transform holds (h³ must be at least {MIN_VOXEL_DETERMINANT:e}): scale the input up",
                MIN_VOXEL_DETERMINANT.cbrt()
            )));
        }
        // Index coordinates must stay well inside i32 (tile arithmetic adds spans).
        let limit = (1i64 << 30) as f64;
        if (b.min.abs().max(b.max.abs()).max_element() / h) > limit {
            return Err(invalid(format!("voxel size {h} is too small for this input: index coordinates overflow")));
        }
        Ok(match self {
            Sampling::Resolution(n) => GridSpec::with_resolution(b, n, pad),
            Sampling::VoxelSize(_) => GridSpec::with_voxel_size(b, h, pad),
        })
    }
}

/// Checks a narrow band's half-width: 1 to 64 voxels.
///
/// # Errors
/// [`Error::Invalid`] naming `--half-width` when it is outside.
pub fn check_half_width(half_width: f64) -> Result<()> {
    if !(1.0..=64.0).contains(&half_width) {
        return Err(invalid(format!("--half-width must be between 1 and 64 voxels, got {half_width}")));
    }
    Ok(())
}
