//! The voxel lattice: voxel `(i, j, k)` is the world point `(i, j, k)·h`
//! (OpenVDB's linear transform, voxel centres on the lattice), and the
//! index box a field is sampled over.

use glam::DVec3;

use crate::geom::Aabb;
use crate::tree::{align, Coord, LOWER_SPAN};

/// The voxel lattice a field is sampled on: voxel `(i, j, k)` is the world
/// point `(i, j, k) · voxel_size`; `min..=max` is the index box of the domain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Voxel edge in world units.
    pub voxel_size: f64,
    /// Smallest index of the domain (inclusive).
    pub min: Coord,
    /// Largest index of the domain (inclusive).
    pub max: Coord,
}

impl GridSpec {
    /// The lattice covering `bounds` padded by `pad` voxels, with voxel size `h`.
    pub fn with_voxel_size(bounds: Aabb, h: f64, pad: i32) -> Self {
        let lo = (bounds.min / h).floor();
        let hi = (bounds.max / h).ceil();
        GridSpec {
            voxel_size: h,
            min: [lo.x as i32 - pad, lo.y as i32 - pad, lo.z as i32 - pad],
            max: [hi.x as i32 + pad, hi.y as i32 + pad, hi.z as i32 + pad],
        }
    }

    /// The lattice with `n` voxels along the longest side of `bounds`.
    pub fn with_resolution(bounds: Aabb, n: u32, pad: i32) -> Self {
        let longest = bounds.size().max_element();
        Self::with_voxel_size(bounds, longest / n as f64, pad)
    }

    /// World position of voxel `c`.
    #[inline]
    pub fn world(&self, c: Coord) -> DVec3 {
        lattice_point(c, self.voxel_size)
    }

    /// Origins of the lower-node tiles (128³) that overlap the domain, in
    /// ascending order.
    pub fn tiles(&self) -> Vec<Coord> {
        let lo = align(self.min, LOWER_SPAN);
        let hi = align(self.max, LOWER_SPAN);
        let mut v = Vec::new();
        for x in (lo[0]..=hi[0]).step_by(LOWER_SPAN as usize) {
            for y in (lo[1]..=hi[1]).step_by(LOWER_SPAN as usize) {
                for z in (lo[2]..=hi[2]).step_by(LOWER_SPAN as usize) {
                    v.push([x, y, z]);
                }
            }
        }
        v
    }

    /// Number of voxels in the domain box.
    pub fn voxel_count(&self) -> u64 {
        (0..3).map(|a| (self.max[a] - self.min[a] + 1) as u64).product()
    }
}

/// Voxel `c` of a lattice with spacing `h` in world coordinates, `c · h`:
/// the one place this is computed, so every stage gets the same bits.
#[inline]
pub fn lattice_point(c: Coord, h: f64) -> DVec3 {
    DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64) * h
}

/// Index range `[lo, hi]` of lattice points inside world box `b`.
pub(crate) fn index_range(b: &Aabb, h: f64) -> ([i32; 3], [i32; 3]) {
    let lo = (b.min / h).ceil();
    let hi = (b.max / h).floor();
    ([lo.x as i32, lo.y as i32, lo.z as i32], [hi.x as i32, hi.y as i32, hi.z as i32])
}
