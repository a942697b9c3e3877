//! Fixtures shared by the unit tests: seeded random numbers (ChaCha8 from
//! `rand_chacha`, so every run draws the same values) and rasterized solids.

use rand::{Rng as _, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::tree::Coord;
use crate::voxelset::VoxelSet;

/// A reproducible generator.
pub(crate) struct Rng(ChaCha8Rng);

impl Rng {
    /// A generator seeded with `seed`.
    pub(crate) fn new(seed: u64) -> Self {
        Rng(ChaCha8Rng::seed_from_u64(seed))
    }

    /// A uniform `u64`.
    pub(crate) fn next(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// A uniform value in [0, 1).
    pub(crate) fn unit(&mut self) -> f64 {
        self.0.random::<f64>()
    }

    /// A uniform value in [a, b).
    pub(crate) fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
}

/// The voxels of the box `lo..=hi` where `f(x, y, z)` holds.
pub(crate) fn raster(lo: Coord, hi: Coord, mut f: impl FnMut(i32, i32, i32) -> bool) -> VoxelSet {
    VoxelSet::from_fn(lo, hi, |c| f(c[0], c[1], c[2]))
}

/// The voxels within distance `r` of the point `c` (voxel units).
pub(crate) fn ball(c: [f64; 3], r: f64) -> VoxelSet {
    let lo = c.map(|v| (v - r).floor() as i32 - 1);
    let hi = c.map(|v| (v + r).ceil() as i32 + 1);
    raster(lo, hi, |x, y, z| {
        let d = [x as f64 - c[0], y as f64 - c[1], z as f64 - c[2]];
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r * r
    })
}
