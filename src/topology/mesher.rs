//! The topology of a voxel set as OpenVDB's mesher sees it.
//!
//! Blender's *Volume to Mesh* and Houdini's *Convert VDB* call OpenVDB's
//! `volumeToMesh`. At isovalue 0 and adaptivity 0 its mesh depends only on
//! which voxels are inside (value < 0). It is a dual mesh:
//! - in each *cell* (the eight voxel centres of a 2×2×2 group of voxels)
//!   with inside and outside corners, one vertex per *edge group*: the
//!   cell's edges whose ends differ, grouped as the surface pieces in the
//!   cell join them. On a face with two crossed edges the two are joined;
//!   on a face with four (an *ambiguous* face, whose inside corners are
//!   diagonal) the inside corners are joined, so each outside corner's two
//!   edges pair up. Two lone inside corners at opposite ends of the cell
//!   are two groups.
//! - one quad per lattice edge whose ends differ, through the vertices of
//!   the four cells around it.
//! - **the ambiguous-face correction.** A cell with exactly one ambiguous
//!   face and at most three inside corners, whose neighbour across that
//!   face is such a cell too, is grouped as its complement is: on that face
//!   its inside corners come apart. Both cells do so, so the mesh stays
//!   closed and manifold.
//!
//! This was measured with Debian's OpenVDB (pyopenvdb
//! `convertToPolygons(0, 0)`), and `tests/mesher_topology.rs` checks
//! [`mesh_topology`] against that mesher on random sets and on every zone
//! of its runs.
//!
//! The mesh follows the (26, 6) reading of the module docs — its shells
//! and Euler characteristic those of a closed surface around the set's
//! cubes, `b0 + b2` and `2(b0 − b1 + b2)` — except at **critical** cells,
//! where it may separate inside voxels that 26-connectivity joins:
//! - a cell with an ambiguous face (the correction above decides it);
//! - a cell whose only inside voxels are two opposite corners.
//!
//! A set without critical cells is *well-composed* in the sense the mesher
//! needs. Where critical cells are left, [`mesh_topology`] builds the
//! mesh's vertices, edges and faces as above and counts them, in time
//! proportional to the set's surface.

use rayon::prelude::*;

use super::{Bits, Columns, Skip};
use crate::tree::{leaf_offset, BitMask, Coord, LEAF_DIM};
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
    const CORNERS: [[i32; 3]; 8] = [corner(0), corner(1), corner(2), corner(3), corner(4), corner(5), corner(6), corner(7)];
    set.gather(c, &CORNERS) as u8
}

/// Calls `f(lowest voxel, configuration)` for every cell of `set` whose
/// configuration satisfies `want`, block by block in parallel; returns
/// what `f` gives, block after block (ascending block origin).
fn cells_where<T: Send>(set: &VoxelSet, want: &(dyn Fn(u8) -> bool + Sync), f: impl Fn(Coord, u8) -> T + Sync) -> Vec<T> {
    let per_block = cells_by_block(set, want, |_| Vec::new(), |out, c, cfg| out.push(f(c, cfg)));
    // Sized once: each block's list is freed as it is moved.
    let mut all = Vec::with_capacity(per_block.iter().map(Vec::len).sum());
    all.extend(per_block.into_iter().flatten());
    all
}

/// For every block holding a cell of `set` whose configuration satisfies
/// `want` (a cell lies in the block of its lowest voxel), in parallel:
/// `start(block origin)`, then `add` with each such cell and its
/// configuration in ascending order. Returns what `start` made for the
/// blocks that hold such a cell, ascending by block origin (nothing for
/// the others: a solid's full blocks, most of its blocks, cost nothing).
fn cells_by_block<B: Send>(
    set: &VoxelSet,
    want: &(dyn Fn(u8) -> bool + Sync),
    start: impl Fn(Coord) -> B + Sync,
    add: impl Fn(&mut B, Coord, u8) + Sync,
) -> Vec<B> {
    let cols = Columns::of(set);
    // A cell lies in the block of its lowest voxel, a block whose upper
    // 2×2×2 neighbourhood holds the cell's voxels; where that neighbourhood
    // is all full, every cell is inside (most of a solid's blocks).
    let near: Vec<Coord> = cols
        .near_columns(1)
        .par_iter()
        .flat_map_iter(|&[x, y]| {
            cols.near_blocks([x, y], 1, Skip::AllFull).into_iter().flat_map(|r| r.step_by(LEAF_DIM as usize)).map(move |z| [x, y, z as i32])
        })
        .collect();
    near.par_iter()
        .map(|&o| {
            let rows = padded_rows(&cols, o);
            let mut out: Option<B> = None;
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
                            add(out.get_or_insert_with(|| start(o)), [o[0] + x as i32, o[1] + y as i32, o[2] + z as i32], cfg);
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
fn padded_rows(cols: &Columns, o: Coord) -> [[u16; 9]; 9] {
    let nb = |dx: i32, dy: i32, dz: i32| cols.get([o[0] + LEAF_DIM * dx, o[1] + LEAF_DIM * dy, o[2] + LEAF_DIM * dz]);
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

/// The critical cells of `set` as a set of their lowest voxels: about a
/// bit a cell where [`critical_cells`] takes twelve bytes.
pub fn critical_cell_set(set: &VoxelSet) -> VoxelSet {
    let masks = cells_by_block(set, &is_critical, |o| (o, BitMask::<8>::new()), |(_, m), c, _| m.set(leaf_offset(c), true));
    let mut out = VoxelSet::new();
    for (o, m) in &masks {
        out.insert_block(*o, m);
    }
    out
}

/// The shells and Euler characteristic of OpenVDB's mesh of `set`, whose
/// Betti numbers are `betti`, and its critical cells (see the module docs).
/// Without critical cells the figures follow from `betti`; with some, from
/// the mesh itself ([`mesh_of`]).
pub fn mesh_topology(set: &VoxelSet, betti: Betti) -> MeshTopology {
    let critical = cells_where(set, &is_critical, |_, _| ()).len() as u64;
    if critical == 0 {
        return MeshTopology::of_betti(betti);
    }
    MeshTopology { critical_cells: critical, ..mesh_of(set) }
}

/// The cell edges as corner pairs `(a, a | bit)`: four along x (bit 4),
/// four along y (bit 2), four along z (bit 1).
const EDGES: [(usize, usize); 12] = {
    let mut e = [(0, 0); 12];
    let (mut n, mut axis) = (0, 0);
    while axis < 3 {
        let bit = 4 >> axis;
        let mut a = 0;
        while a < 8 {
            if a & bit == 0 {
                e[n] = (a, a | bit);
                n += 1;
            }
            a += 1;
        }
        axis += 1;
    }
    e
};

/// The edge joining corners `a` and `b` (adjacent).
const fn edge_of(a: usize, b: usize) -> usize {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    let mut e = 0;
    while e < 12 {
        if EDGES[e].0 == lo && EDGES[e].1 == hi {
            return e;
        }
        e += 1;
    }
    panic!("corners not adjacent")
}

/// The edges of face `f` of [`FACES`], edge `i` joining its corners `i` and
/// `i + 1`.
const fn face_edges(f: usize) -> [usize; 4] {
    let c = FACES[f];
    [edge_of(c[0], c[1]), edge_of(c[1], c[2]), edge_of(c[2], c[3]), edge_of(c[3], c[0])]
}

const fn root(parent: &[usize; 12], mut e: usize) -> usize {
    while parent[e] != e {
        e = parent[e];
    }
    e
}

const fn inside(cfg: u8, c: usize) -> bool {
    cfg >> c & 1 == 1
}

const fn crossed(cfg: u8, e: usize) -> bool {
    inside(cfg, EDGES[e].0) != inside(cfg, EDGES[e].1)
}

/// The edge groups of configuration `cfg` (see the module docs): for each
/// edge, its group (`0..count`, numbered by lowest edge) or `NONE` for an
/// edge whose ends agree; and the count.
const fn edge_groups(cfg: u8) -> ([u8; 12], u8) {
    let mut parent = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
    let mut f = 0;
    while f < 6 {
        let fe = face_edges(f);
        let c = FACES[f];
        let n = crossed(cfg, fe[0]) as u32 + crossed(cfg, fe[1]) as u32 + crossed(cfg, fe[2]) as u32 + crossed(cfg, fe[3]) as u32;
        let mut pairs = [(0, 0); 2];
        let mut p = 0;
        let mut i = 0;
        while i < 4 {
            if n == 2 && crossed(cfg, fe[i]) {
                // The face's two crossed edges, as one pair.
                if p == 0 {
                    pairs[0].0 = fe[i];
                } else {
                    pairs[0].1 = fe[i];
                }
                p = 1;
            } else if n == 4 && !inside(cfg, c[i]) {
                // Around an outside corner, between face edges i − 1 and i.
                pairs[p] = (fe[(i + 3) % 4], fe[i]);
                p += 1;
            }
            i += 1;
        }
        let mut k = 0;
        while k < p {
            let (ra, rb) = (root(&parent, pairs[k].0), root(&parent, pairs[k].1));
            parent[ra] = rb;
            k += 1;
        }
        f += 1;
    }
    let mut group = [NONE; 12];
    let mut count = 0u8;
    let mut e = 0;
    while e < 12 {
        if crossed(cfg, e) {
            let r = root(&parent, e);
            if group[r] == NONE {
                group[r] = count;
                count += 1;
            }
            group[e] = group[r];
        }
        e += 1;
    }
    (group, count)
}

const NONE: u8 = u8::MAX;

/// [`edge_groups`] of every configuration.
const GROUPS: [([u8; 12], u8); 256] = {
    let mut t = [([NONE; 12], 0); 256];
    let mut c = 0;
    while c < 256 {
        t[c] = edge_groups(c as u8);
        c += 1;
    }
    t
};

/// The ambiguous faces of `cfg`: a bit per face of [`FACES`].
const fn ambiguous_faces(cfg: u8) -> u8 {
    let mut out = 0;
    let mut f = 0;
    while f < 6 {
        let [a, b, c, d] = FACES[f];
        let [a, b, c, d] = [cfg >> a & 1, cfg >> b & 1, cfg >> c & 1, cfg >> d & 1];
        if a == c && b == d && a != b {
            out |= 1 << f;
        }
        f += 1;
    }
    out
}

/// The face the ambiguous-face correction looks across in `cfg`, if any:
/// its one ambiguous face when it has at most three inside corners.
fn corrected_face(cfg: u8) -> Option<usize> {
    let faces = ambiguous_faces(cfg);
    (faces.count_ones() == 1 && cfg.count_ones() <= 3).then(|| faces.trailing_zeros() as usize)
}

/// Unit offset along the axis of face `f` of [`FACES`] (x, y, z), towards
/// its side.
fn face_step(f: usize) -> Coord {
    let mut d = [0; 3];
    d[f / 2] = if f % 2 == 1 { 1 } else { -1 };
    d
}

/// The key cells are sorted by in [`cells_where`]'s output: block, then
/// voxel.
fn cell_key(c: Coord) -> (Coord, Coord) {
    (crate::tree::align(c, LEAF_DIM), c)
}

/// Shells and Euler characteristic of OpenVDB's mesh of `set`, counted on
/// the mesh itself (see the module docs); `critical_cells` is left 0.
pub fn mesh_of(set: &VoxelSet) -> MeshTopology {
    // Every cell with inside and outside corners, in `cell_key` order.
    let cells: Vec<(Coord, u8)> = cells_where(set, &|_| true, |c, cfg| (c, cfg));
    let find = |c: Coord| cells.binary_search_by_key(&cell_key(c), |&(d, _)| cell_key(d)).ok();
    let shifted = |c: Coord, d: Coord| [c[0] + d[0], c[1] + d[1], c[2] + d[2]];
    // Each cell's groups after the correction, and its first vertex.
    let groups: Vec<&[u8; 12]> = cells
        .par_iter()
        .map(|&(c, cfg)| {
            let flip = corrected_face(cfg).is_some_and(|f| {
                let other = find(shifted(c, face_step(f))).map(|i| cells[i].1);
                other.and_then(corrected_face) == Some(f ^ 1)
            });
            &GROUPS[if flip { !cfg } else { cfg } as usize].0
        })
        .collect();
    let mut first = Vec::with_capacity(cells.len() + 1);
    let mut vertices = 0u64;
    for g in &groups {
        first.push(vertices as u32);
        vertices += g.iter().filter(|&&x| x != NONE).map(|&x| x as u64 + 1).max().unwrap_or(0);
    }
    assert!(vertices < u32::MAX as u64, "mesh of more than 2³² vertices");
    // Per cell: its lattice edges at corner 0 that are crossed (one quad
    // each), and for its three upper faces the distinct vertex pairs the
    // quads of the face's crossed edges join (one mesh edge each; at most
    // four a face), listed flat in cell order.
    let faces: u64 = cells.par_iter().map(|&(_, cfg)| [4, 2, 1].iter().filter(|&&bit| (cfg & 1) != (cfg >> bit & 1)).count() as u64).sum();
    let pairs: Vec<(u32, u32)> = (0..cells.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let c = cells[i].0;
            let mut pairs = [(0u32, 0u32); 12];
            let mut n = 0;
            for f in [1, 3, 5] {
                let fe = face_edges(f);
                if !fe.iter().any(|&e| groups[i][e] != NONE) {
                    continue;
                }
                let bit = 4 >> (f / 2);
                let j = find(shifted(c, face_step(f))).expect("the cell across a crossed face has a crossing");
                let start = n;
                for &e in &fe {
                    let ga = groups[i][e];
                    if ga == NONE {
                        continue;
                    }
                    let (a, b) = EDGES[e];
                    let gb = groups[j][edge_of(a ^ bit, b ^ bit)];
                    let pair = (first[i] + ga as u32, first[j] + gb as u32);
                    if !pairs[start..n].contains(&pair) {
                        pairs[n] = pair;
                        n += 1;
                    }
                }
            }
            pairs.into_iter().take(n)
        })
        .collect();
    let edges = pairs.len() as u64;
    drop((groups, first, cells));
    let mut parent: Vec<u32> = (0..vertices as u32).collect();
    fn top(parent: &mut [u32], mut v: u32) -> u32 {
        while parent[v as usize] != v {
            parent[v as usize] = parent[parent[v as usize] as usize];
            v = parent[v as usize];
        }
        v
    }
    let mut shells = vertices;
    for &(a, b) in &pairs {
        let (ra, rb) = (top(&mut parent, a), top(&mut parent, b));
        if ra != rb {
            parent[ra as usize] = rb;
            shells -= 1;
        }
    }
    MeshTopology { shells, euler: vertices as i64 - edges as i64 + faces as i64, critical_cells: 0 }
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
            let dense = dense_critical(&set);
            assert_eq!(critical_cells(&set), dense, "trial {trial}");
            let mut as_set: Vec<Coord> = critical_cell_set(&set).iter().collect();
            as_set.sort_unstable();
            assert_eq!(as_set, dense, "trial {trial}, as a set");
        }
        let full = raster([0, 0, 0], [15, 15, 15], |_, _, _| true);
        assert!(critical_cells(&full).is_empty() && critical_cell_set(&full).is_empty());
    }

    #[test]
    fn edge_groups_of_some_configurations() {
        let count = |cfg: u8| GROUPS[cfg as usize].1;
        assert_eq!((count(0), count(255)), (0, 0));
        assert_eq!(count(0b0000_0001), 1); // a corner
        assert_eq!(count(0b1000_0001), 2); // a body diagonal: apart
        assert_eq!(count(0b0000_0110), 1); // a face diagonal: joined
        assert_eq!(count(!0b0000_0110), 2); // its complement: the outside corners apart
        assert_eq!(count(0b0111_1110), 2); // two outside corners, opposite
        assert_eq!(count(0b0000_1111), 1); // a half
                                           // Each crossed edge in one group, each group with at least three.
        for cfg in 0..=255u8 {
            let (g, n) = GROUPS[cfg as usize];
            for e in 0..12 {
                let (a, b) = EDGES[e];
                assert_eq!(g[e] != NONE, (cfg >> a & 1) != (cfg >> b & 1), "{cfg:#010b}");
            }
            for k in 0..n {
                assert!(g.iter().filter(|&&x| x == k).count() >= 3, "{cfg:#010b}");
            }
        }
        // The correction's configurations: one ambiguous face, two or three
        // inside corners.
        assert_eq!((0..=255u8).filter(|&c| corrected_face(c).is_some()).count(), 36);
    }

    #[test]
    fn the_mesh_counted_equals_the_betti_figures_without_critical_cells() {
        let mut rng = Rng::new(11);
        let mut checked = 0;
        for trial in 0..300 {
            // Unions of balls, which seldom touch only at an edge or a corner.
            let balls: Vec<([f64; 3], f64)> = (0..1 + trial % 7).map(|_| ([0, 1, 2].map(|_| -6.0 + 20.0 * rng.unit()), 1.2 + 3.0 * rng.unit())).collect();
            let set = raster([-8, -8, -8], [16, 16, 16], |x, y, z| {
                balls.iter().any(|(c, r)| (x as f64 - c[0]).powi(2) + (y as f64 - c[1]).powi(2) + (z as f64 - c[2]).powi(2) <= r * r)
            });
            if set.is_empty() || !critical_cells(&set).is_empty() {
                continue;
            }
            let b = super::super::betti(&set);
            assert_eq!(mesh_of(&set), MeshTopology::of_betti(b), "trial {trial}");
            checked += 1;
        }
        assert!(checked >= 40, "{checked} well-composed sets");
        // A full block and a box straddling blocks.
        let set = raster([-4, -4, -4], [12, 3, 9], |_, _, _| true);
        assert_eq!(mesh_of(&set), MeshTopology { shells: 1, euler: 2, critical_cells: 0 });
    }

    #[test]
    fn voxels_touching_at_an_edge_or_a_corner_come_apart() {
        let apart = MeshTopology { shells: 2, euler: 4, critical_cells: 0 };
        let corner: VoxelSet = [[7, 7, 7], [8, 8, 8]].into_iter().collect();
        assert_eq!(mesh_of(&corner), apart);
        let edge: VoxelSet = [[7, 7, 7], [8, 8, 7]].into_iter().collect();
        assert_eq!(mesh_of(&edge), apart);
        let b = super::super::betti(&edge);
        assert_eq!(mesh_topology(&edge, b), MeshTopology { critical_cells: 2, ..apart });
        // Joined through a third voxel's faces, one shell again.
        let joined: VoxelSet = [[7, 7, 7], [8, 8, 7], [8, 7, 7]].into_iter().collect();
        assert_eq!(mesh_of(&joined), MeshTopology { shells: 1, euler: 2, critical_cells: 0 });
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
