//! The topology of a voxel set as OpenVDB's mesher sees it.
//!
//! Blender's *Volume to Mesh* and Houdini's *Convert VDB* call OpenVDB's
//! `volumeToMesh`. At isovalue 0 and adaptivity 0 its mesh depends only on
//! which voxels are inside (value < 0): a dual mesh, one quad per lattice
//! edge whose ends differ, and in each cell of eight voxel centres (a
//! 2×2×2 group of voxels) one vertex per surface piece. A cell's pieces
//! follow the (26, 6) reading of the module docs — its inside voxels one
//! region, its outside voxels split into face-connected groups — in every
//! configuration but the **critical** ones:
//! - a face whose two inside voxels are diagonal (and its two outside ones
//!   too): the mesher decides such a face from the cell's configuration and
//!   from the cell across it (OpenVDB's ambiguous-face correction), and it
//!   may separate the inside voxels;
//! - exactly two inside voxels at opposite corners: the mesher separates
//!   them.
//!
//! Two outside voxels at opposite corners, the other six inside, are read
//! as (26, 6) reads them. This was measured on all 256 configurations with
//! Debian's OpenVDB (pyopenvdb `convertToPolygons(0, 0)`), and
//! `tests/openvdb_mesher.rs` checks it on random sets.
//!
//! So a set without critical cells (a *well-composed* set in the sense the
//! mesher needs) meshes into a closed 2-manifold around the cubes of its
//! voxels: `b0 + b2` shells and Euler characteristic `2(b0 − b1 + b2)`.
//! Where critical cells are left, the mesh may have more shells (voxels
//! touching only at an edge or a corner come apart) and the figures are
//! those of the set's Betti numbers only where those cells do not matter.

use rayon::prelude::*;

use super::{Bits, Blocks};
use crate::tree::{Coord, LEAF_DIM};
use crate::voxelset::VoxelSet;

use super::Betti;

/// What OpenVDB's mesher makes of a voxel set: the shells and Euler
/// characteristic of its mesh of the set's inside, and the critical cells
/// where the mesher may read the set otherwise than its Betti numbers do.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct MeshTopology {
    /// Connected pieces of the mesh.
    pub shells: u64,
    /// Euler characteristic V − E + F of the mesh.
    pub euler: i64,
    /// Critical cells (see the module docs); with none, the figures are
    /// exact.
    pub critical_cells: u64,
}

impl MeshTopology {
    /// The figures a closed surface around a solid of Betti numbers `b` has.
    pub fn of_betti(b: Betti) -> Self {
        MeshTopology { shells: b.b0 + b.b2, euler: 2 * (b.b0 as i64 - b.b1 as i64 + b.b2 as i64), critical_cells: 0 }
    }
}

/// Corner `i` of a cell (bit `i` of its configuration) is the voxel at
/// offset `(i >> 2 & 1, i >> 1 & 1, i & 1)` from the cell's lowest voxel.
const fn corner(i: usize) -> [i32; 3] {
    [(i >> 2 & 1) as i32, (i >> 1 & 1) as i32, (i & 1) as i32]
}

/// The faces of a cell as corner indices in cyclic order.
const FACES: [[usize; 4]; 6] = [
    [0, 1, 3, 2], // x = 0
    [4, 5, 7, 6], // x = 1
    [0, 1, 5, 4], // y = 0
    [2, 3, 7, 6], // y = 1
    [0, 2, 6, 4], // z = 0
    [1, 3, 7, 5], // z = 1
];

/// Whether configuration `cfg` is critical (see the module docs).
const fn critical(cfg: u8) -> bool {
    let mut f = 0;
    while f < 6 {
        let [a, b, c, d] = FACES[f];
        let [a, b, c, d] = [cfg >> a & 1, cfg >> b & 1, cfg >> c & 1, cfg >> d & 1];
        if a == c && b == d && a != b {
            return true;
        }
        f += 1;
    }
    cfg.count_ones() == 2 && {
        let low = cfg.trailing_zeros() as usize;
        cfg == (1 << low) | (1 << (low ^ 7))
    }
}

const fn table() -> [bool; 256] {
    let mut t = [false; 256];
    let mut c = 0;
    while c < 256 {
        t[c] = critical(c as u8);
        c += 1;
    }
    t
}

/// The critical configurations.
const CRITICAL: [bool; 256] = table();

/// Whether the cell configuration `cfg` (bit `i`: corner
/// `(i >> 2 & 1, i >> 1 & 1, i & 1)`) is critical (see the module docs).
pub fn is_critical(cfg: u8) -> bool {
    CRITICAL[cfg as usize]
}

/// The configuration of the cell whose lowest voxel is `c`, in `set`.
pub fn cell_config(set: &VoxelSet, c: Coord) -> u8 {
    let mut cfg = 0u8;
    for i in 0..8 {
        let d = corner(i);
        if set.contains([c[0] + d[0], c[1] + d[1], c[2] + d[2]]) {
            cfg |= 1 << i;
        }
    }
    cfg
}

/// Calls `f(lowest voxel, configuration)` for every cell of `set` whose
/// configuration satisfies `want`, block by block in parallel; returns
/// what `f` gives, block after block (ascending block origin).
fn cells_where<T: Send>(set: &VoxelSet, want: &(dyn Fn(u8) -> bool + Sync), f: impl Fn(Coord, u8) -> T + Sync) -> Vec<T> {
    let blocks = Blocks::of(set);
    // A cell lies in the block of its lowest voxel, which is a block of the
    // set or a lower neighbour of one.
    let mut out_blocks: Vec<Coord> = blocks
        .origins
        .iter()
        .flat_map(|o| (0..8).map(move |i| {
            let d = corner(i);
            [o[0] - LEAF_DIM * d[0], o[1] - LEAF_DIM * d[1], o[2] - LEAF_DIM * d[2]]
        }))
        .collect();
    out_blocks.sort_unstable();
    out_blocks.dedup();
    out_blocks
        .par_iter()
        .map(|&o| {
            let rows = padded_rows(&blocks, o);
            let mut out = Vec::new();
            for x in 0..8 {
                for y in 0..8 {
                    let r = [rows[x][y], rows[x][y + 1], rows[x + 1][y], rows[x + 1][y + 1]];
                    // Cells with an inside and an outside corner.
                    let any = r.iter().fold(0u16, |a, &w| a | w | w >> 1);
                    let all = r.iter().fold(0xffffu16, |a, &w| a & w & w >> 1);
                    let mut mixed = any & !all & 0xff;
                    while mixed != 0 {
                        let z = mixed.trailing_zeros() as usize;
                        mixed &= mixed - 1;
                        let mut cfg = 0u8;
                        for i in 0..8 {
                            let d = corner(i);
                            let row = r[(d[0] * 2 + d[1]) as usize];
                            cfg |= ((row >> (z + d[2] as usize) & 1) as u8) << i;
                        }
                        if want(cfg) {
                            out.push(f([o[0] + x as i32, o[1] + y as i32, o[2] + z as i32], cfg));
                        }
                    }
                }
            }
            out
        })
        .flatten_iter()
        .collect()
}

/// The voxels `o + (x, y, z)` for x, y, z in 0..=8, as rows over z (bit z).
fn padded_rows(blocks: &Blocks, o: Coord) -> [[u16; 9]; 9] {
    let nb = |dx: i32, dy: i32, dz: i32| blocks.get([o[0] + LEAF_DIM * dx, o[1] + LEAF_DIM * dy, o[2] + LEAF_DIM * dz]);
    let b: [[[Bits; 2]; 2]; 2] = [0, 1].map(|dx| [0, 1].map(|dy| [0, 1].map(|dz| nb(dx, dy, dz))));
    let mut rows = [[0u16; 9]; 9];
    for (x, row) in rows.iter_mut().enumerate() {
        let (bx, wx) = (x / 8, x % 8);
        for (y, r) in row.iter_mut().enumerate() {
            let (by, wy) = (y / 8, y % 8);
            let low = (b[bx][by][0][wx] >> (wy * 8)) & 0xff;
            let high = (b[bx][by][1][wx] >> (wy * 8)) & 1;
            *r = (low | high << 8) as u16;
        }
    }
    rows
}

/// The critical cells of `set`: their lowest voxels, ascending.
pub fn critical_cells(set: &VoxelSet) -> Vec<Coord> {
    let mut cells = cells_where(set, &is_critical, |c, _| c);
    cells.sort_unstable();
    cells
}

/// The shells and Euler characteristic of OpenVDB's mesh of `set`, given
/// its Betti numbers `betti`, and its critical cells (see the module docs).
pub fn mesh_topology(set: &VoxelSet, betti: Betti) -> MeshTopology {
    let critical = cells_where(set, &is_critical, |_, _| ()).len() as u64;
    MeshTopology { critical_cells: critical, ..MeshTopology::of_betti(betti) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{raster, Rng};

    #[test]
    fn the_critical_configurations() {
        // 120 configurations with a face whose diagonals differ (measured
        // by brute force over the faces), and the four body diagonals.
        assert_eq!((0..=255u8).filter(|&c| is_critical(c)).count(), 124);
        assert!(is_critical(0b1000_0001)); // body diagonal
        assert!(is_critical(0b0000_1001)); // face diagonal in x = 0
        assert!(is_critical(0b1111_0110)); // the outside's face diagonal
        assert!(!is_critical(0b0111_1110)); // the outside's body diagonal
        assert!(!is_critical(0b0000_0011) && !is_critical(0) && !is_critical(255));
    }

    fn dense_critical(set: &VoxelSet) -> Vec<Coord> {
        let Some((lo, hi)) = set.bbox() else { return vec![] };
        let mut out = vec![];
        for x in lo[0] - 1..=hi[0] {
            for y in lo[1] - 1..=hi[1] {
                for z in lo[2] - 1..=hi[2] {
                    if is_critical(cell_config(set, [x, y, z])) {
                        out.push([x, y, z]);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn critical_cells_equal_a_dense_scan() {
        let mut rng = Rng::new(5);
        for trial in 0..60 {
            let p = [0.05, 0.3, 0.6, 0.9][trial % 4];
            // Straddling block faces, edges and corners.
            let set = raster([-5, 3, -12], [10, 17, 2], |_, _, _| rng.unit() < p);
            assert_eq!(critical_cells(&set), dense_critical(&set), "trial {trial}");
        }
        let full = raster([0, 0, 0], [15, 15, 15], |_, _, _| true);
        assert!(critical_cells(&full).is_empty());
    }

    #[test]
    fn a_diagonal_pair_is_critical_and_a_face_joined_chain_is_not() {
        let set: VoxelSet = [[7, 7, 7], [8, 8, 8]].into_iter().collect();
        assert_eq!(critical_cells(&set), vec![[7, 7, 7]]);
        let set: VoxelSet = [[7, 7, 7], [8, 7, 7], [8, 8, 7], [8, 8, 8]].into_iter().collect();
        assert!(critical_cells(&set).is_empty());
        let b = super::super::betti(&set);
        assert_eq!(mesh_topology(&set, b), MeshTopology { shells: 1, euler: 2, critical_cells: 0 });
    }
}
