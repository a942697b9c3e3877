//! MA points ([`MaPoint`]: a voxel and its DF), their lists in memory or
//! in a scratch file ([`MaPoints`]), and the PLY writer.

use glam::DVec3;

use crate::store::StoreError;
use crate::tree::Coord;
use crate::voxelset::VoxelSet;

/// A medial-axis point: a voxel centre and DF there (16 bytes: millions of
/// them live through every zone; `Pod`, the layout of the kernel index's file).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct MaPoint {
    /// The voxel.
    pub coord: Coord,
    /// DF (distance to the boundary) at the voxel, as the medial stage
    /// computes it (f32, like the `df` grid).
    pub df: f32,
}

impl MaPoint {
    /// Words of a point in [`MaPoint::to_words`].
    pub const WORDS: usize = 4;

    /// The point as words: its voxel (3) and the bits of its DF; the
    /// layout of checkpoints, scratch files and the stage cache.
    #[inline]
    pub fn to_words(&self) -> [u32; Self::WORDS] {
        [self.coord[0] as u32, self.coord[1] as u32, self.coord[2] as u32, self.df.to_bits()]
    }

    /// The inverse of [`MaPoint::to_words`] (`w` holds at least 4 words).
    #[inline]
    pub fn from_words(w: &[u32]) -> Self {
        MaPoint { coord: [w[0] as i32, w[1] as i32, w[2] as i32], df: f32::from_bits(w[3]) }
    }

    /// The voxel's world position on a lattice of spacing `voxel_size`
    /// (the same bits as [`crate::lattice::GridSpec::world`]).
    #[inline]
    pub fn pos(&self, voxel_size: f64) -> DVec3 {
        crate::lattice::lattice_point(self.coord, voxel_size)
    }
}

/// The medial axis's points, ascending by voxel, as a
/// [`crate::store::Scratch`]: in memory, or in a scratch file that each
/// pass over them maps on its own ([`MaPoints::view`]), so that between
/// passes (the zones' kernel search and topology passes) they take no
/// memory (16 bytes a point).
pub struct MaPoints(crate::store::Scratch);

impl MaPoints {
    /// `points`, written to a scratch file in `dir` (and freed) when given,
    /// else kept in memory. Fails when writing the file does.
    pub fn new(points: Vec<MaPoint>, dir: Option<&std::path::Path>) -> Result<Self, StoreError> {
        let dir = dir.filter(|_| !points.is_empty());
        let bytes = crate::store::Scratch::write(dir, "ma-points", std::mem::size_of_val(&points[..]), |w| w.write_all(bytemuck::cast_slice(&points)))?;
        Ok(MaPoints(bytes))
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.0.len() / std::mem::size_of::<MaPoint>()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of the scratch file (0 in memory).
    pub fn scratch_bytes(&self) -> u64 {
        self.0.scratch_bytes()
    }

    /// The points for one pass: borrowed, or mapped; what the pass touched
    /// leaves the resident set with the view. Fails only when mapping the
    /// file does.
    pub fn view(&self) -> Result<MaView<'_>, StoreError> {
        Ok(MaView(self.0.view()?))
    }
}

impl From<Vec<MaPoint>> for MaPoints {
    fn from(points: Vec<MaPoint>) -> Self {
        MaPoints::new(points, None).expect("in memory nothing is written")
    }
}

/// The points of a [`MaPoints`] for one pass (derefs to the slice).
pub struct MaView<'a>(crate::store::ScratchView<'a>);

impl std::ops::Deref for MaView<'_> {
    type Target = [MaPoint];
    fn deref(&self) -> &[MaPoint] {
        bytemuck::cast_slice(&self.0)
    }
}

/// The MA points as a voxel set.
pub fn voxel_set(points: &[MaPoint]) -> VoxelSet {
    points.iter().map(|m| m.coord).collect()
}

/// Writes MA points as a binary little-endian PLY point cloud: `x y z`,
/// `pscale` (= DF, the medial ball radius, which Houdini uses to instance
/// spheres), `df`, and one float property per entry of `extra` (e.g. DFker
/// for each γ), with `comments` in the header. Written to a temporary file
/// and renamed into place ([`crate::output`]).
pub fn write_ply(path: &std::path::Path, points: &[MaPoint], voxel_size: f64, extra: &[(String, Vec<f64>)], comments: &[String]) -> std::io::Result<()> {
    use std::io::Write;
    for (name, v) in extra {
        assert_eq!(v.len(), points.len(), "property {name} has the wrong length");
    }
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    for c in comments {
        header.push_str(&format!("comment {c}\n"));
    }
    header.push_str(&format!("element vertex {}\n", points.len()));
    for p in ["x", "y", "z", "pscale", "df"].iter().map(|s| s.to_string()).chain(extra.iter().map(|e| e.0.clone())) {
        header.push_str(&format!("property float {p}\n"));
    }
    header.push_str("end_header\n");
    crate::output::write_with(path, |file| {
        let mut w = std::io::BufWriter::new(file);
        w.write_all(header.as_bytes())?;
        for (i, m) in points.iter().enumerate() {
            let p = m.pos(voxel_size);
            let mut row = vec![p.x as f32, p.y as f32, p.z as f32, m.df, m.df];
            row.extend(extra.iter().map(|e| e.1[i] as f32));
            for v in row {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        w.flush()
    })
}
