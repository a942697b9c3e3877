//! Betti numbers of finite voxel sets, computed on the sparse block structure.
//!
//! **Convention.** A voxel set `X ⊂ Z³` is read as the union of the closed
//! unit cubes centred on its voxels (a cubical complex). Two voxels of `X` are
//! connected when their cubes touch at all — a face, an edge or a corner — so
//! `X` uses **26-connectivity**; the complement (the open space between the
//! cubes) only passes through shared faces, so it uses **6-connectivity**.
//! The Betti numbers are those of the cubical complex:
//!
//! - `b0`: 26-connected components of `X`;
//! - `b2`: cavities, the bounded 6-connected components of `Z³ \ X`;
//! - `b1`: independent tunnels, from `b1 = b0 + b2 − χ`.
//!
//! **Method.** Everything works on the set as [`VoxelSet`] stores it, by
//! columns of 8³ blocks along z: runs of full blocks (one entry each) and
//! single blocks of bits. No dense voxel grid of the bounding box is ever
//! allocated, and the work grows with the set's surface, not its volume.
//!
//! - χ = V − E + F − C over the distinct cells of the complex. Index a cell by
//!   the voxel "above" its minimal corner: the faces with normal x are then
//!   exactly the lattice points of `X ⊕ {0, e_x}`, the edges along x those of
//!   `X ⊕ {0, e_y} ⊕ {0, e_z}`, the vertices those of `X ⊕ {0,1}³`, so
//!   χ = Σ_{S ⊆ {x,y,z}} (−1)^{|S|+1} |X ⊕ {0,1}^S|. Each dilation is computed
//!   per output block with bit shifts from its 8 lower neighbour blocks. A
//!   full block of the set adds 0 (each of its points lies in every
//!   dilation) and is skipped.
//! - `b0`: each partial block is split into its local 26-components by
//!   bit-parallel flood fill, and a run of full blocks is one node; a
//!   union–find over these nodes joins those touching up their column and
//!   across the four forward columns, within one block along z.
//! - `b2`: the same for the complement with 6-connectivity. A column that
//!   holds a block of the set is cut into segments between its first and
//!   last entry: runs of full blocks (no complement), partial blocks (their
//!   local components) and gaps of absent blocks (one node each). Every
//!   other complement voxel (below a column's first entry, above its last,
//!   or in a column with no entry) reaches infinity in a straight line, so
//!   it belongs to a single "outside" node, and the bounded classes are
//!   exactly the cavities.
//!
//! Work per block runs on rayon; results never depend on scheduling.

use std::fmt;

use rayon::prelude::*;

use crate::tree::{BitMask, Coord, LEAF_DIM};
use crate::voxelset::{Entry, VoxelSet};

mod mesher;
pub use mesher::{cell_config, critical_cell_set, critical_cells, is_critical, mesh_of, mesh_topology, MeshTopology};

/// The Betti numbers of a voxel set (see the module docs for the convention).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Betti {
    /// Connected components (26-connectivity).
    pub b0: u64,
    /// Independent tunnels (the genus, for a solid bounded by closed surfaces).
    pub b1: u64,
    /// Cavities: bounded 6-connected components of the complement.
    pub b2: u64,
}

impl fmt::Display for Betti {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "({}, {}, {})", self.b0, self.b1, self.b2)
    }
}

/// Euler characteristic V − E + F − C of the union of the closed unit cubes
/// centred on the voxels of `set` (exact; 0 for the empty set).
pub fn euler_characteristic(set: &VoxelSet) -> i64 {
    let cols = Columns::of(set);
    // Every lattice point of a dilation lies in a block whose 2×2×2 lower
    // neighbourhood holds a block of the set. A full block of the set adds
    // 0: each of its points lies in every dilation, and Σ_S (−1)^{|S|+1} = 0.
    cols.near_columns(-1)
        .par_iter()
        .map(|&xy| {
            let ranges = cols.near_blocks(xy, -1, Skip::Full);
            ranges.into_iter().flat_map(|r| r.step_by(LEAF_DIM as usize)).map(|z| euler_block(&cols, [xy[0], xy[1], z as i32])).sum::<i64>()
        })
        .sum()
}

/// Number of 26-connected components of `set`.
pub fn components(set: &VoxelSet) -> u64 {
    let cols = Columns::of(set);
    // A full run is one node; a partial block, its local components.
    let locals: Vec<Local> = cols.runs.par_iter().map(|r| r.bits.map_or(Local::ONE, |m| Local::new(m, dilate26))).collect();
    let mut offset = Vec::with_capacity(locals.len());
    let mut total = 0u32;
    for l in &locals {
        offset.push(total);
        total = total.checked_add(l.n).expect("too many local components");
    }
    let mut uf = UnionFind::new(total as usize);
    for_pairs_in_chunks(cols.runs.len(), &mut uf, |i| {
        let mut out = Vec::new();
        let contact = |out: &mut Vec<(u32, u32)>, i: usize, j: usize, zi: i32, zj: i32, d: [i32; 2]| {
            let d = [d[0], d[1], (zj - zi) / LEAF_DIM];
            contacts26(cols.runs[i].block_bits(), cols.runs[j].block_bits(), d, &locals[i], &locals[j], |a, b| out.push((offset[i] + a, offset[j] + b)));
        };
        let col = cols.column_of(i);
        let r = cols.runs[i];
        // Up the column, to the next run if it starts where this one ends.
        if i + 1 < cols.start[col + 1] && cols.runs[i + 1].z as i64 == r.end() {
            contact(&mut out, i, i + 1, (r.end() - i64::from(LEAF_DIM)) as i32, cols.runs[i + 1].z, [0, 0]);
        }
        // To the runs of the four forward columns within one block along z.
        let [x, y] = cols.xy[col];
        for d in [[1, -1], [1, 0], [1, 1], [0, 1]] {
            let Some(n) = cols.find([x + LEAF_DIM * d[0], y + LEAF_DIM * d[1]]) else { continue };
            let l = i64::from(LEAF_DIM);
            for j in cols.meeting(n, i64::from(r.z) - l, r.end() + l) {
                let q = cols.runs[j];
                match (r.bits, q.bits) {
                    (None, None) => out.push((offset[i], offset[j])),
                    // One block on one side: the blocks within one block
                    // of it along z on the other.
                    (Some(_), _) => {
                        for zb in q.blocks_within(r.z - LEAF_DIM, r.z + LEAF_DIM) {
                            contact(&mut out, i, j, r.z, zb, d);
                        }
                    }
                    (None, Some(_)) => {
                        for zb in r.blocks_within(q.z - LEAF_DIM, q.z + LEAF_DIM) {
                            contact(&mut out, i, j, zb, q.z, d);
                        }
                    }
                }
            }
        }
        out
    });
    uf.classes() as u64
}

/// Items per chunk of [`for_pairs_in_chunks`].
const PAIR_CHUNK: usize = 1 << 16;

/// Unites in `uf` the pairs `pairs(i)` gives for every `i < n`: computed in
/// parallel a chunk of items at a time, then united in item order, so only
/// one chunk's pairs are held at once (all of them would take about 100
/// bytes per block) and the result never depends on scheduling.
fn for_pairs_in_chunks(n: usize, uf: &mut UnionFind, pairs: impl Fn(usize) -> Vec<(u32, u32)> + Sync) {
    for start in (0..n).step_by(PAIR_CHUNK) {
        let chunk: Vec<(u32, u32)> = (start..(start + PAIR_CHUNK).min(n)).into_par_iter().flat_map_iter(&pairs).collect();
        for (a, b) in chunk {
            uf.union(a, b);
        }
    }
}

/// Number of cavities: bounded 6-connected components of the complement.
pub fn cavities(set: &VoxelSet) -> u64 {
    match Complement::new(set) {
        None => 0,
        Some(mut c) => c.uf.classes() as u64 - 1,
    }
}

/// Betti numbers `(b0, b1, b2)` of `set`. Panics if the computed `b1` is
/// negative (an internal consistency check; it cannot happen for a correct χ).
pub fn betti(set: &VoxelSet) -> Betti {
    // One after the other, not joined: each builds its own column index and
    // union–find, and only one of them is held at a time; each is parallel
    // inside.
    let b0 = components(set);
    let b2 = cavities(set);
    let chi = euler_characteristic(set);
    let b1 = b0 as i64 + b2 as i64 - chi;
    assert!(b1 >= 0, "topology bug: b1 = b0 + b2 - χ = {b0} + {b2} - {chi} is negative");
    Betti { b0, b1: b1 as u64, b2 }
}

/// The bounded 6-connected components of the complement, as voxel sets (used
/// to fill spurious cavities), ordered by the first block (ascending origin)
/// they occupy.
pub fn cavity_sets(set: &VoxelSet) -> Vec<VoxelSet> {
    let Some(mut c) = Complement::new(set) else { return Vec::new() };
    let outside = c.uf.find(c.outside);
    let mut index: Vec<u32> = vec![u32::MAX; c.outside as usize];
    let mut out: Vec<VoxelSet> = Vec::new();
    let full = BitMask::<8>::full();
    // The cavity holding `node`, created on first sight; `None` for the outside.
    let mut cavity = |node: u32, c: &mut Complement, out: &mut Vec<VoxelSet>| -> Option<usize> {
        let r = c.uf.find(node);
        if r == outside {
            return None;
        }
        if index[r as usize] == u32::MAX {
            index[r as usize] = out.len() as u32;
            out.push(VoxelSet::new());
        }
        Some(index[r as usize] as usize)
    };
    for col in 0..c.cols.len() {
        let [x, y] = c.cols[col];
        for i in c.col_start[col]..c.col_start[col + 1] {
            let s = c.segs[i];
            match s.kind {
                SOLID => {}
                GAP => {
                    let Some(k) = cavity(s.node, &mut c, &mut out) else { continue };
                    let end = c.seg_end(col, i);
                    let mut z = i64::from(s.z);
                    while z < end {
                        out[k].insert_block([x, y, z as i32], &full);
                        z += i64::from(LEAF_DIM);
                    }
                }
                b => {
                    let origin = [x, y, s.z];
                    let l = &c.locals[b as usize];
                    let mask = set.block(origin).words.map(|w| !w);
                    let comps: Vec<Bits> = (0..l.n).map(|k| l.component(k, &mask)).collect();
                    for (k, m) in comps.iter().enumerate() {
                        if let Some(j) = cavity(s.node + k as u32, &mut c, &mut out) {
                            out[j].insert_block(origin, &BitMask { words: *m });
                        }
                    }
                }
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------
// Block bits. A block is `[u64; 8]`: word x holds the yz slab, bit y·8 + z
// (the `leaf_offset` layout).

type Bits = [u64; 8];

/// Bits with z = 0 in a slab word.
pub(crate) const Z0: u64 = 0x0101_0101_0101_0101;
/// Bits with z = 7 in a slab word.
pub(crate) const Z7: u64 = Z0 << 7;

/// The bits of a full block.
const FULL_BITS: Bits = [u64::MAX; 8];

/// One entry of a column: `n` full blocks from block origin `z` along +z,
/// or (with `bits`) one block that is neither empty nor full.
#[derive(Clone, Copy)]
struct Run<'a> {
    z: i32,
    n: u32,
    bits: Option<&'a Bits>,
}

impl Run<'_> {
    /// Where the run ends (z, exclusive).
    fn end(&self) -> i64 {
        i64::from(self.z) + i64::from(self.n) * i64::from(LEAF_DIM)
    }

    /// The bits of each of its blocks.
    fn block_bits(&self) -> &Bits {
        self.bits.unwrap_or(&FULL_BITS)
    }

    /// The origins of its blocks from `lo` to `hi` (both included).
    fn blocks_within(&self, lo: i32, hi: i32) -> impl Iterator<Item = i32> {
        let (lo, hi) = (i64::from(lo).max(i64::from(self.z)), i64::from(hi).min(self.end() - 1));
        (lo..=hi).step_by(LEAF_DIM as usize).map(|z| z as i32)
    }
}

/// A set as stored, by columns of blocks along z: the (x, y) origins of
/// the columns that hold a block, ascending, and each column's runs,
/// ascending. A run of full blocks is one entry, so this grows with the
/// set's surface, not its volume.
struct Columns<'a> {
    xy: Vec<[i32; 2]>,
    /// Per column: its first run; one more at the end.
    start: Vec<usize>,
    runs: Vec<Run<'a>>,
}

impl<'a> Columns<'a> {
    fn of(set: &'a VoxelSet) -> Self {
        let mut c = Columns { xy: Vec::new(), start: Vec::new(), runs: Vec::new() };
        for (o, e) in set.entries() {
            if c.xy.last() != Some(&[o[0], o[1]]) {
                c.xy.push([o[0], o[1]]);
                c.start.push(c.runs.len());
            }
            c.runs.push(match e {
                Entry::Full(n) => Run { z: o[2], n, bits: None },
                Entry::Bits(b) => Run { z: o[2], n: 1, bits: Some(&b.words) },
            });
        }
        c.start.push(c.runs.len());
        c
    }

    fn is_empty(&self) -> bool {
        self.xy.is_empty()
    }

    /// The column at (x, y), if it holds a block of the set.
    fn find(&self, xy: [i32; 2]) -> Option<usize> {
        self.xy.binary_search(&xy).ok()
    }

    /// The column that run `i` belongs to.
    fn column_of(&self, i: usize) -> usize {
        self.start.partition_point(|&s| s <= i) - 1
    }

    /// The runs of column `col` that meet z in `lo..hi`.
    fn meeting(&self, col: usize, lo: i64, hi: i64) -> std::ops::Range<usize> {
        let (s, e) = (self.start[col], self.start[col + 1]);
        let runs = &self.runs[s..e];
        let a = runs.partition_point(|r| r.end() <= lo);
        let b = runs.partition_point(|r| i64::from(r.z) < hi).max(a);
        s + a..s + b
    }

    /// The run of column `col` holding the block at `z`.
    fn run_at(&self, col: usize, z: i32) -> Option<Run<'a>> {
        self.meeting(col, i64::from(z), i64::from(z) + 1).next().map(|i| self.runs[i])
    }

    /// The bits of the block at `o`.
    fn get(&self, o: Coord) -> Bits {
        self.find([o[0], o[1]]).and_then(|c| self.run_at(c, o[2])).map_or([0; 8], |r| *r.block_bits())
    }

    /// The columns of blocks whose 2×2×2 neighbourhood on `side` (−1: the
    /// block and its lower neighbours, +1: its upper ones) can hold a block
    /// of the set, ascending.
    fn near_columns(&self, side: i32) -> Vec<[i32; 2]> {
        let s = side * LEAF_DIM;
        let mut out: Vec<[i32; 2]> = self.xy.iter().flat_map(|&[x, y]| [[x, y], [x - s, y], [x, y - s], [x - s, y - s]]).collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The blocks of column `xy` whose 2×2×2 neighbourhood on `side` holds
    /// a block of the set, less those `skip` rules out, as ranges of block
    /// origins along z, ascending.
    fn near_blocks(&self, [x, y]: [i32; 2], side: i32, skip: Skip) -> Vec<std::ops::Range<i64>> {
        let l = i64::from(LEAF_DIM);
        let src = [[0, 0], [1, 0], [0, 1], [1, 1]].map(|[dx, dy]| self.find([x + side * LEAF_DIM * dx, y + side * LEAF_DIM * dy]));
        // What a block's neighbourhood holds changes only within a block of
        // a run's ends.
        let mut ends: Vec<i64> = Vec::new();
        for &c in src.iter().flatten() {
            for r in &self.runs[self.start[c]..self.start[c + 1]] {
                for e in [i64::from(r.z), r.end()] {
                    ends.extend([e - l, e, e + l]);
                }
            }
        }
        ends.sort_unstable();
        ends.dedup();
        let full = |c: Option<usize>, z: i64| c.and_then(|c| self.run_at(c, z as i32)).is_some_and(|r| r.bits.is_none());
        let other = i64::from(side) * l;
        let mut out: Vec<std::ops::Range<i64>> = Vec::new();
        for w in ends.windows(2) {
            let a = w[0];
            let present = src.iter().flatten().any(|&c| !self.meeting(c, a.min(a + other), a.max(a + other) + 1).is_empty());
            let skipped = match skip {
                Skip::Full => full(src[0], a),
                Skip::AllFull => src.iter().all(|&c| full(c, a) && full(c, a + other)),
            };
            if present && !skipped {
                match out.last_mut() {
                    Some(r) if r.end == a => r.end = w[1],
                    _ => out.push(a..w[1]),
                }
            }
        }
        out
    }
}

/// Which blocks [`Columns::near_blocks`] leaves out.
#[derive(Clone, Copy)]
enum Skip {
    /// The set's full blocks.
    Full,
    /// Blocks whose whole neighbourhood is full.
    AllFull,
}

#[inline]
fn bit(m: &Bits, x: usize, y: usize, z: usize) -> bool {
    m[x] >> (y * 8 + z) & 1 == 1
}

/// 3×3 dilation of an 8×8 slab word (bit u·8 + v), clipped to the slab.
#[inline]
fn dilate2(w: u64) -> u64 {
    let a = w | ((w << 1) & !Z0) | ((w >> 1) & !Z7);
    a | (a << 8) | (a >> 8)
}

/// 26-neighbourhood dilation inside one block.
fn dilate26(m: &Bits) -> Bits {
    let mut t = [0u64; 8];
    for x in 0..8 {
        t[x] = dilate2(m[x]);
    }
    let mut r = [0u64; 8];
    for x in 0..8 {
        r[x] = t[x] | if x > 0 { t[x - 1] } else { 0 } | if x < 7 { t[x + 1] } else { 0 };
    }
    r
}

/// 6-neighbourhood dilation inside one block.
fn dilate6(m: &Bits) -> Bits {
    let mut r = [0u64; 8];
    for x in 0..8 {
        let w = m[x];
        r[x] = w | ((w << 1) & !Z0) | ((w >> 1) & !Z7) | (w << 8) | (w >> 8) | if x > 0 { m[x - 1] } else { 0 } | if x < 7 { m[x + 1] } else { 0 };
    }
    r
}

/// The 8×8 slab of `m` at `axis` coordinate `c`, as bit u·8 + v over the two
/// other axes in order (x, y, z).
fn slab(m: &Bits, axis: usize, c: usize) -> u64 {
    let mut s = 0u64;
    match axis {
        0 => s = m[c],
        1 => {
            for (x, w) in m.iter().enumerate() {
                s |= ((w >> (8 * c)) & 0xff) << (8 * x);
            }
        }
        _ => {
            for (x, w) in m.iter().enumerate() {
                for y in 0..8 {
                    s |= ((w >> (8 * y + c)) & 1) << (8 * x + y);
                }
            }
        }
    }
    s
}

/// Block offset of slab bit (u, v) at `axis` coordinate `c`.
#[inline]
fn slab_offset(axis: usize, c: usize, u: usize, v: usize) -> usize {
    match axis {
        0 => c * 64 + u * 8 + v,
        1 => u * 64 + c * 8 + v,
        _ => u * 64 + v * 8 + c,
    }
}

fn ones(mut w: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (w != 0).then(|| {
            let b = w.trailing_zeros() as usize;
            w &= w - 1;
            b
        })
    })
}

// ---------------------------------------------------------------------------
// Euler characteristic.

/// Contribution of output block `o` to χ = Σ_S (−1)^{|S|+1} |X ⊕ {0,1}^S|.
fn euler_block(cols: &Columns, o: Coord) -> i64 {
    // n[dx][dy][dz]: the block at o − 8·(dx, dy, dz).
    let mut n = [[[[0u64; 8]; 2]; 2]; 2];
    for (d, slot) in n.iter_mut().flatten().flatten().enumerate() {
        let (dx, dy, dz) = ((d >> 2 & 1) as i32, (d >> 1 & 1) as i32, (d & 1) as i32);
        *slot = cols.get([o[0] - LEAF_DIM * dx, o[1] - LEAF_DIM * dy, o[2] - LEAF_DIM * dz]);
    }
    let shz = |a: u64, lower: u64| ((a << 1) & !Z0) | ((lower >> 7) & Z0);
    let shy = |a: u64, lower: u64| (a << 8) | (lower >> 56);
    // Slabs x = −1 ..= 7 (index 0 is word 7 of the −x neighbours): the set,
    // and its dilations by {0,e_z}, {0,e_y} and {0,e_y}⊕{0,e_z}.
    let (mut s, mut dz, mut dy, mut dyz) = ([0u64; 9], [0u64; 9], [0u64; 9], [0u64; 9]);
    for i in 0..9 {
        let (bx, w) = if i == 0 { (1, 7) } else { (0, i - 1) };
        let (a, ay, az, ayz) = (n[bx][0][0][w], n[bx][1][0][w], n[bx][0][1][w], n[bx][1][1][w]);
        s[i] = a;
        dz[i] = a | shz(a, az);
        dy[i] = a | shy(a, ay);
        let dz_y = ay | shz(ay, ayz);
        dyz[i] = dz[i] | shy(dz[i], dz_y);
    }
    let pop = |w: u64| w.count_ones() as i64;
    let mut chi = 0i64;
    for i in 1..9 {
        let cubes = pop(s[i]);
        let faces = pop(s[i] | s[i - 1]) + pop(dy[i]) + pop(dz[i]);
        let edges = pop(dyz[i]) + pop(dz[i] | dz[i - 1]) + pop(dy[i] | dy[i - 1]);
        let verts = pop(dyz[i] | dyz[i - 1]);
        chi += verts - edges + faces - cubes;
    }
    chi
}

// ---------------------------------------------------------------------------
// Local components and union–find.

/// The connected components of one block's bits: their number and, when
/// there are several, a label per voxel. A block with one component (the
/// common case: full blocks deep in a solid) allocates nothing.
struct Local {
    /// Number of components.
    n: u32,
    /// Component index per voxel, in order of the components' lowest
    /// voxel; `None` when there is at most one component.
    labels: Option<Box<[u16; 512]>>,
}

impl Local {
    /// A single component (a full block or run) without a flood fill.
    const ONE: Local = Local { n: 1, labels: None };

    fn new(mask: &Bits, dilate: fn(&Bits) -> Bits) -> Self {
        if mask.iter().all(|&w| w == u64::MAX) {
            return Local { n: 1, labels: None };
        }
        let mut rest = *mask;
        let mut n = 0u32;
        let mut labels: Option<Box<[u16; 512]>> = None;
        while let Some(x) = rest.iter().position(|&w| w != 0) {
            let mut cur = [0u64; 8];
            cur[x] = rest[x] & rest[x].wrapping_neg();
            loop {
                let mut next = dilate(&cur);
                for (n, r) in next.iter_mut().zip(&rest) {
                    *n &= r;
                }
                if next == cur {
                    break;
                }
                cur = next;
            }
            for (r, c) in rest.iter_mut().zip(&cur) {
                *r &= !c;
            }
            if n == 0 && rest.iter().all(|&w| w == 0) {
                return Local { n: 1, labels: None };
            }
            let l = labels.get_or_insert_with(|| Box::new([0u16; 512]));
            for (x, &w) in cur.iter().enumerate() {
                for b in ones(w) {
                    l[x * 64 + b] = n as u16;
                }
            }
            n += 1;
        }
        Local { n, labels }
    }

    #[inline]
    fn label(&self, offset: usize) -> u32 {
        self.labels.as_ref().map_or(0, |l| l[offset] as u32)
    }

    fn single(&self) -> bool {
        self.n == 1
    }

    /// The bits of component `k` of `mask` (the bits this was built from).
    fn component(&self, k: u32, mask: &Bits) -> Bits {
        match &self.labels {
            None => *mask,
            Some(l) => {
                let mut out = [0u64; 8];
                for (x, (o, &w)) in out.iter_mut().zip(mask).enumerate() {
                    for b in ones(w) {
                        if l[x * 64 + b] as u32 == k {
                            *o |= 1 << b;
                        }
                    }
                }
                out
            }
        }
    }
}

/// Calls `f(label in a, label in b)` for 26-adjacent voxel pairs between
/// block `a` and its neighbour `b` at block offset `d` (only once when both
/// blocks are a single component).
fn contacts26(a: &Bits, b: &Bits, d: [i32; 3], la: &Local, lb: &Local, mut f: impl FnMut(u32, u32)) {
    let single = la.single() && lb.single();
    let moving: Vec<usize> = (0..3).filter(|&k| d[k] != 0).collect();
    if let [axis] = moving[..] {
        // Face neighbour (d = +e_axis): slab 7 of a against slab 0 of b.
        let (sa, sb) = (slab(a, axis, 7), slab(b, axis, 0));
        let touching = sa & dilate2(sb);
        if touching == 0 {
            return;
        }
        if single {
            return f(0, 0);
        }
        for p in ones(touching) {
            let (u, v) = (p >> 3, p & 7);
            let ta = la.label(slab_offset(axis, 7, u, v));
            for u2 in u.saturating_sub(1)..=(u + 1).min(7) {
                for v2 in v.saturating_sub(1)..=(v + 1).min(7) {
                    if sb >> (u2 * 8 + v2) & 1 == 1 {
                        f(ta, lb.label(slab_offset(axis, 0, u2, v2)));
                    }
                }
            }
        }
        return;
    }
    // Edge or corner neighbour: the coordinate ranges on each axis.
    let range_a = |k: usize| match d[k] {
        1 => 7..=7,
        -1 => 0..=0,
        _ => 0..=7,
    };
    let range_b = |k: usize, t: usize| match d[k] {
        1 => 0..=0,
        -1 => 7..=7,
        _ => t.saturating_sub(1)..=(t + 1).min(7),
    };
    for x in range_a(0) {
        for y in range_a(1) {
            for z in range_a(2) {
                if !bit(a, x, y, z) {
                    continue;
                }
                for x2 in range_b(0, x) {
                    for y2 in range_b(1, y) {
                        for z2 in range_b(2, z) {
                            if bit(b, x2, y2, z2) {
                                f(la.label(x * 64 + y * 8 + z), lb.label(x2 * 64 + y2 * 8 + z2));
                                if single {
                                    return;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Union–find with path halving; the smaller index becomes the root.
struct UnionFind {
    parent: Vec<u32>,
    classes: usize,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind { parent: (0..n as u32).collect(), classes: n }
    }

    fn find(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let g = self.parent[self.parent[a as usize] as usize];
            self.parent[a as usize] = g;
            a = g;
        }
        a
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.parent[hi as usize] = lo;
            self.classes -= 1;
        }
    }

    fn classes(&mut self) -> usize {
        self.classes
    }
}

// ---------------------------------------------------------------------------
// The complement, 6-connected, over the set's columns of blocks.

/// `kind` of a segment of absent blocks between two entries of a column
/// (all complement: one node).
const GAP: u32 = u32::MAX;
/// `kind` of a segment of full blocks (no complement voxel, no node: most
/// of a solid, which then costs one segment per run).
const SOLID: u32 = u32::MAX - 1;

/// A stretch of one column of blocks along z, from block origin `z` to the
/// next segment's `z` (or the column's end): a gap, a run of full blocks,
/// or one partial block (`kind` indexes `bits` and `locals`).
#[derive(Clone, Copy, Debug)]
struct Seg {
    z: i32,
    kind: u32,
    /// The segment's first node (none for [`SOLID`]).
    node: u32,
}

/// The complement of a set as segments of its columns: only the columns
/// of blocks (along z) that hold a block of the set, and in each only the
/// stretch from its first entry to its last. Everything else is
/// complement that reaches infinity in a straight line (along z, or along
/// z from an empty column), so it is node `outside`: the structure grows
/// with the set's entries (its surface), not with its bounding box.
struct Complement<'a> {
    /// The (x, y) block origins of the columns, ascending ([`Columns`]'s).
    cols: Vec<[i32; 2]>,
    /// Per column: its first segment; one more at the end.
    col_start: Vec<usize>,
    /// Per column: where its last segment ends (z, exclusive).
    col_end: Vec<i64>,
    segs: Vec<Seg>,
    /// The set's partial blocks, in segment order.
    bits: Vec<&'a Bits>,
    /// Per partial block: the 6-components of its complement.
    locals: Vec<Local>,
    /// Classes over all nodes; node `outside` stands for the unbounded
    /// complement.
    uf: UnionFind,
    outside: u32,
}

impl<'a> Complement<'a> {
    fn new(set: &'a VoxelSet) -> Option<Self> {
        let columns = Columns::of(set);
        if columns.is_empty() {
            return None;
        }
        let mut c = Complement {
            cols: Vec::new(),
            col_start: Vec::new(),
            col_end: Vec::new(),
            segs: Vec::new(),
            bits: Vec::new(),
            locals: Vec::new(),
            uf: UnionFind::new(0),
            outside: 0,
        };
        for col in 0..columns.xy.len() {
            let runs = &columns.runs[columns.start[col]..columns.start[col + 1]];
            c.col_start.push(c.segs.len());
            for (k, r) in runs.iter().enumerate() {
                if k > 0 && runs[k - 1].end() < i64::from(r.z) {
                    c.segs.push(Seg { z: runs[k - 1].end() as i32, kind: GAP, node: 0 });
                }
                let kind = r.bits.map_or(SOLID, |b| {
                    c.bits.push(b);
                    (c.bits.len() - 1) as u32
                });
                c.segs.push(Seg { z: r.z, kind, node: 0 });
            }
            c.col_end.push(runs[runs.len() - 1].end());
        }
        c.col_start.push(c.segs.len());
        c.cols = columns.xy;
        c.locals = c.bits.par_iter().map(|m| Local::new(&m.map(|w| !w), dilate6)).collect();
        let mut total = 0u32;
        for s in &mut c.segs {
            s.node = total;
            let n = match s.kind {
                GAP => 1,
                SOLID => 0,
                b => c.locals[b as usize].n,
            };
            total = total.checked_add(n).expect("too many complement components");
        }
        c.outside = total;
        let mut uf = UnionFind::new(total as usize + 1);
        for_pairs_in_chunks(c.segs.len(), &mut uf, |i| c.seg_pairs(i));
        c.uf = uf;
        Some(c)
    }

    /// The column at block origin (x, y), if it holds a block of the set.
    fn column(&self, xy: [i32; 2]) -> Option<usize> {
        self.cols.binary_search(&xy).ok()
    }

    /// Where segment `i` of column `col` ends (z, exclusive).
    fn seg_end(&self, col: usize, i: usize) -> i64 {
        if i + 1 < self.col_start[col + 1] {
            i64::from(self.segs[i + 1].z)
        } else {
            self.col_end[col]
        }
    }

    /// What column `col` holds over z in `lo..hi`, ascending: its segments
    /// there, and `None` for any part beyond its first or last entry (or
    /// for all of it when there is no such column).
    fn pieces(&self, col: Option<usize>, lo: i64, hi: i64, out: &mut Vec<Option<usize>>) {
        out.clear();
        let Some(col) = col else { return out.push(None) };
        let segs = &self.segs[self.col_start[col]..self.col_start[col + 1]];
        let (first, end) = (i64::from(segs[0].z), self.col_end[col]);
        if lo < first {
            out.push(None);
        }
        let (from, to) = (lo.max(first), hi.min(end));
        let mut i = segs.partition_point(|s| i64::from(s.z) <= from).saturating_sub(1);
        while from < to && i < segs.len() && i64::from(segs[i].z) < to {
            out.push(Some(self.col_start[col] + i));
            i += 1;
        }
        if hi > end {
            out.push(None);
        }
    }

    /// Calls `f(node)` for each complement node of segment `i` that has a
    /// voxel on its slab at `axis` coordinate `side` (0 or 7).
    fn touching(&self, i: usize, axis: usize, side: usize, mut f: impl FnMut(u32)) {
        let s = self.segs[i];
        match s.kind {
            GAP => f(s.node),
            SOLID => {}
            b => {
                let l = &self.locals[b as usize];
                let m = !slab(self.bits[b as usize], axis, side);
                if m == 0 || l.n == 0 {
                    return;
                }
                if l.single() {
                    return f(s.node);
                }
                let mut last = u32::MAX;
                for p in ones(m) {
                    let k = l.label(slab_offset(axis, side, p >> 3, p & 7));
                    if k != last {
                        f(s.node + k);
                        last = k;
                    }
                }
            }
        }
    }

    /// Node pairs joined across the faces where segment `a` (its side 7
    /// along `axis`) meets segment `b` (its side 0).
    fn face_pairs(&self, a: usize, b: usize, axis: usize, out: &mut Vec<(u32, u32)>) {
        let (sa, sb) = (self.segs[a], self.segs[b]);
        match (sa.kind, sb.kind) {
            (SOLID, _) | (_, SOLID) => {}
            (GAP, GAP) => out.push((sa.node, sb.node)),
            (GAP, _) => self.touching(b, axis, 0, |n| out.push((sa.node, n))),
            (_, GAP) => self.touching(a, axis, 7, |n| out.push((n, sb.node))),
            (ka, kb) => {
                let (la, lb) = (&self.locals[ka as usize], &self.locals[kb as usize]);
                let contact = !slab(self.bits[ka as usize], axis, 7) & !slab(self.bits[kb as usize], axis, 0);
                if contact == 0 {
                    return;
                }
                if la.single() && lb.single() {
                    return out.push((sa.node, sb.node));
                }
                for p in ones(contact) {
                    let (u, v) = (p >> 3, p & 7);
                    out.push((sa.node + la.label(slab_offset(axis, 7, u, v)), sb.node + lb.label(slab_offset(axis, 0, u, v))));
                }
            }
        }
    }

    /// Node pairs of segment `i`: along z to the next segment of its
    /// column, or to the outside beyond the column's ends; across its +x
    /// and +y faces to the next columns; and to the outside wherever a
    /// neighbouring column (either side) has no entry.
    fn seg_pairs(&self, i: usize) -> Vec<(u32, u32)> {
        let mut out = Vec::new();
        let outside = self.outside;
        let col = self.col_start.partition_point(|&s| s <= i) - 1;
        let segs = self.col_start[col]..self.col_start[col + 1];
        if i == segs.start {
            self.touching(i, 2, 0, |n| out.push((n, outside)));
        }
        if i + 1 == segs.end {
            self.touching(i, 2, 7, |n| out.push((n, outside)));
        } else {
            self.face_pairs(i, i + 1, 2, &mut out);
        }
        if self.segs[i].kind == SOLID {
            return out;
        }
        let [x, y] = self.cols[col];
        let (lo, hi) = (i64::from(self.segs[i].z), self.seg_end(col, i));
        let mut pieces = Vec::new();
        for axis in 0..2 {
            let step = |d: i32| if axis == 0 { [x + d, y] } else { [x, y + d] };
            self.pieces(self.column(step(LEAF_DIM)), lo, hi, &mut pieces);
            for &p in &pieces {
                match p {
                    None => self.touching(i, axis, 7, |n| out.push((n, outside))),
                    Some(j) => self.face_pairs(i, j, axis, &mut out),
                }
            }
            // The faces towards the previous column: its segments are
            // joined from there; only the outside is left.
            self.pieces(self.column(step(-LEAF_DIM)), lo, hi, &mut pieces);
            if pieces.contains(&None) {
                self.touching(i, axis, 0, |n| out.push((n, outside)));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{ball, raster, Rng};
    use std::collections::{HashSet, VecDeque};

    // --- fixtures -----------------------------------------------------------

    fn shifted(s: &VoxelSet, t: Coord) -> VoxelSet {
        s.iter().map(|c| [c[0] + t[0], c[1] + t[1], c[2] + t[2]]).collect()
    }

    fn b(b0: u64, b1: u64, b2: u64) -> Betti {
        Betti { b0, b1, b2 }
    }

    /// A 3×3×3 cube at `o` minus its centre.
    fn cube_minus_centre(o: Coord) -> VoxelSet {
        raster(o, [o[0] + 2, o[1] + 2, o[2] + 2], |x, y, z| [x - o[0], y - o[1], z - o[2]] != [1, 1, 1])
    }

    // --- dense references -----------------------------------------------------

    fn dense_components(s: &VoxelSet) -> u64 {
        let all: HashSet<Coord> = s.iter().collect();
        let mut seen = HashSet::new();
        let mut n = 0;
        for &c in &all {
            if !seen.insert(c) {
                continue;
            }
            n += 1;
            let mut q = VecDeque::from([c]);
            while let Some(p) = q.pop_front() {
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        for dz in -1..=1 {
                            let m = [p[0] + dx, p[1] + dy, p[2] + dz];
                            if all.contains(&m) && seen.insert(m) {
                                q.push_back(m);
                            }
                        }
                    }
                }
            }
        }
        n
    }

    /// Bounded 6-components of the complement in the padded bbox, each as a
    /// sorted voxel list, sorted.
    fn dense_cavities(s: &VoxelSet) -> Vec<Vec<Coord>> {
        let Some((lo, hi)) = s.bbox() else { return vec![] };
        let lo = lo.map(|v| v - 1);
        let hi = hi.map(|v| v + 1);
        let inside = |c: Coord| (0..3).all(|k| c[k] >= lo[k] && c[k] <= hi[k]);
        let mut seen = HashSet::new();
        let mut out = vec![];
        for c in raster(lo, hi, |_, _, _| true).iter() {
            if s.contains(c) || !seen.insert(c) {
                continue;
            }
            let mut comp = vec![c];
            let mut q = VecDeque::from([c]);
            let mut touches = false;
            while let Some(p) = q.pop_front() {
                touches |= (0..3).any(|k| p[k] == lo[k] || p[k] == hi[k]);
                for k in 0..3 {
                    for d in [-1, 1] {
                        let mut m = p;
                        m[k] += d;
                        if inside(m) && !s.contains(m) && seen.insert(m) {
                            q.push_back(m);
                            comp.push(m);
                        }
                    }
                }
            }
            if !touches {
                comp.sort();
                out.push(comp);
            }
        }
        out.sort();
        out
    }

    /// χ from the distinct cells, in doubled coordinates (voxel centre 2c,
    /// cell dimension = number of even coordinates).
    fn brute_euler(s: &VoxelSet) -> i64 {
        let mut cells = HashSet::new();
        for c in s.iter() {
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        cells.insert([2 * c[0] + dx, 2 * c[1] + dy, 2 * c[2] + dz]);
                    }
                }
            }
        }
        cells.iter().map(|p| if p.iter().filter(|v| *v % 2 == 0).count() % 2 == 0 { 1 } else { -1 }).sum()
    }

    fn sorted_sets(v: &[VoxelSet]) -> Vec<Vec<Coord>> {
        let mut r: Vec<Vec<Coord>> = v
            .iter()
            .map(|s| {
                let mut c: Vec<Coord> = s.iter().collect();
                c.sort();
                c
            })
            .collect();
        r.sort();
        r
    }

    fn check_all(s: &VoxelSet) -> Betti {
        assert_eq!(euler_characteristic(s), brute_euler(s), "χ");
        assert_eq!(components(s), dense_components(s), "b0");
        let cav = dense_cavities(s);
        assert_eq!(cavities(s), cav.len() as u64, "b2");
        assert_eq!(sorted_sets(&cavity_sets(s)), cav, "cavity sets");
        betti(s)
    }

    // --- tests -----------------------------------------------------------------

    #[test]
    fn empty_and_single() {
        let e = VoxelSet::new();
        assert_eq!(betti(&e), b(0, 0, 0));
        assert_eq!(euler_characteristic(&e), 0);
        assert!(cavity_sets(&e).is_empty());
        let s: VoxelSet = [[1, 0, 0]].into_iter().collect();
        assert_eq!(check_all(&s), b(1, 0, 0));
        assert_eq!(format!("{}", betti(&s)), "(1, 0, 0)");
        // Voxels whose x slabs are apart, adjacent, and on either side of a
        // block face (the Euler pass goes one x slab at a time).
        let s: VoxelSet = [[-1, 3, 3], [0, 3, 3], [7, 0, 0], [8, 0, 0], [40, 5, 5], [-30, 0, 9]].into_iter().collect();
        assert_eq!(check_all(&s), b(4, 0, 0));
        assert_eq!(euler_characteristic(&s), 4);
    }

    #[test]
    fn corner_touching_voxels_are_one_component() {
        for t in [[0, 0, 0], [7, 7, 7], [-1, -1, -1], [7, -1, 15]] {
            let s: VoxelSet = [t, [t[0] + 1, t[1] + 1, t[2] + 1]].into_iter().collect();
            assert_eq!(check_all(&s), b(1, 0, 0), "at {t:?}");
            let s: VoxelSet = [t, [t[0] + 1, t[1] - 1, t[2] + 1]].into_iter().collect();
            assert_eq!(check_all(&s), b(1, 0, 0), "at {t:?}");
            let s: VoxelSet = [t, [t[0] + 2, t[1], t[2]]].into_iter().collect();
            assert_eq!(check_all(&s), b(2, 0, 0), "at {t:?}");
        }
    }

    #[test]
    fn cube_minus_centre_has_a_cavity() {
        for o in [[0, 0, 0], [6, 6, 6], [-2, -9, 7], [-1, -1, -1]] {
            let s = cube_minus_centre(o);
            assert_eq!(check_all(&s), b(1, 0, 1), "at {o:?}");
            let cav = cavity_sets(&s);
            assert_eq!(cav.len(), 1);
            assert_eq!(cav[0].iter().collect::<Vec<_>>(), vec![[o[0] + 1, o[1] + 1, o[2] + 1]]);
        }
    }

    #[test]
    fn balls() {
        let s = ball([0.0; 3], 20.0);
        assert_eq!(check_all(&s), b(1, 0, 0));
        let s = ball([3.5, -7.0, 100.25], 20.0);
        assert_eq!(betti(&s), b(1, 0, 0));
        let two = {
            let mut t = ball([0.0; 3], 9.0);
            for c in ball([25.0, 3.0, -4.0], 11.0).iter() {
                t.insert(c);
            }
            t
        };
        assert_eq!(check_all(&two), b(2, 0, 0));
    }

    #[test]
    fn hollow_sphere() {
        let s = raster([-21; 3], [21; 3], |x, y, z| {
            let r2 = x * x + y * y + z * z;
            (100..=400).contains(&r2)
        });
        assert_eq!(check_all(&s), b(1, 0, 1));
        let cav = cavity_sets(&s);
        assert_eq!(cav.len(), 1);
        assert_eq!(cav[0].len(), raster([-10; 3], [10; 3], |x, y, z| x * x + y * y + z * z < 100).len());
        assert_eq!(betti(&shifted(&s, [-5, 13, -30])), b(1, 0, 1));
    }

    #[test]
    fn solid_torus() {
        let torus = |c: [f64; 3]| {
            raster([-29 + c[0] as i32, -29 + c[1] as i32, -9 + c[2] as i32], [29 + c[0] as i32, 29 + c[1] as i32, 9 + c[2] as i32], |x, y, z| {
                let (x, y, z) = (x as f64 - c[0], y as f64 - c[1], z as f64 - c[2]);
                let q = (x * x + y * y).sqrt() - 20.0;
                q * q + z * z <= 49.0
            })
        };
        assert_eq!(check_all(&torus([0.0; 3])), b(1, 1, 0));
        assert_eq!(betti(&torus([-3.0, 11.0, -17.0])), b(1, 1, 0));
    }

    #[test]
    fn genus_three_plate() {
        // A 40×14×6 plate with three 4×4 square holes through z.
        let plate = raster([0, 0, 0], [39, 13, 5], |x, y, _| {
            let hole = (5..9).contains(&y) && [(5, 9), (18, 22), (31, 35)].iter().any(|&(a, b)| (a..b).contains(&x));
            !hole
        });
        assert_eq!(check_all(&plate), b(1, 3, 0));
        assert_eq!(betti(&shifted(&plate, [-20, -3, -1])), b(1, 3, 0));
    }

    #[test]
    fn thin_rings() {
        // A square loop of one-voxel thickness, 6-connected.
        let ring = raster([0, 0, 0], [6, 6, 0], |x, y, _| x == 0 || x == 6 || y == 0 || y == 6);
        assert_eq!(check_all(&ring), b(1, 1, 0));
        // A diamond loop |x| + |y| = 5: consecutive voxels share only an edge.
        let diamond = raster([-5, -5, 3], [5, 5, 3], |x, y, _| x.abs() + y.abs() == 5);
        assert_eq!(diamond.len(), 20);
        assert_eq!(check_all(&diamond), b(1, 1, 0));
        // A tilted loop whose consecutive voxels touch only at corners.
        let corner_ring: VoxelSet = [[0, 0, 0], [1, 1, 1], [2, 2, 0], [1, 3, -1], [0, 2, -2], [-1, 1, -1]].into_iter().collect();
        assert_eq!(check_all(&corner_ring), b(1, 1, 0));
    }

    #[test]
    fn diagonal_hole_is_still_a_cavity() {
        // 3×3×3 cube minus its centre and one corner: the centre is only
        // corner-adjacent to the removed corner, so under 6-connectivity for
        // the complement it stays a cavity.
        let mut s = cube_minus_centre([0, 0, 0]);
        s.remove([2, 2, 2]);
        assert_eq!(check_all(&s), b(1, 0, 1));
        assert_eq!(cavity_sets(&s)[0].iter().collect::<Vec<_>>(), vec![[1, 1, 1]]);
        // Same with an edge-adjacent opening.
        let mut s = cube_minus_centre([0, 0, 0]);
        s.remove([2, 2, 1]);
        assert_eq!(check_all(&s), b(1, 0, 1));
        // A face opening connects the centre to the outside.
        let mut s = cube_minus_centre([0, 0, 0]);
        s.remove([2, 1, 1]);
        assert_eq!(check_all(&s), b(1, 0, 0));
    }

    #[test]
    fn full_blocks_and_block_sized_cavities() {
        // A 24³ block-aligned cube (27 full blocks) minus its central block:
        // the cavity is one absent block.
        let s = raster([0; 3], [23; 3], |x, y, z| !((8..16).contains(&x) && (8..16).contains(&y) && (8..16).contains(&z)));
        assert_eq!(check_all(&s), b(1, 0, 1));
        let cav = cavity_sets(&s);
        assert_eq!(cav.len(), 1);
        assert_eq!(cav[0].len(), 512);
        // A 40³ shell of thickness 8 around a 24³ void of absent blocks, plus
        // a solid full-block cube floating in the void.
        let s = raster([-16; 3], [23; 3], |x, y, z| {
            let shell = [x, y, z].iter().any(|&v| !(-8..16).contains(&v));
            let core = [x, y, z].iter().all(|&v| (0..8).contains(&v));
            shell || core
        });
        assert_eq!(check_all(&s), b(2, 0, 1));
        assert_eq!(cavity_sets(&s)[0].len(), 24 * 24 * 24 - 512);
        // Full blocks joined by a single voxel line along a block edge.
        let mut s = raster([0; 3], [7; 3], |_, _, _| true);
        for c in raster([16, 16, 16], [23, 23, 23], |_, _, _| true).iter() {
            s.insert(c);
        }
        assert_eq!(check_all(&s), b(2, 0, 0));
        for i in 8..16 {
            s.insert([i, i, i]);
        }
        assert_eq!(check_all(&s), b(1, 0, 0));
    }

    #[test]
    fn ragged_columns_match_dense_references() {
        // Hollow and solid boxes at random heights, so neighbouring columns
        // of blocks start, end and break at different z: runs and segments
        // meet partly, or only past another column's last entry.
        let mut rng = Rng::new(777);
        let (mut seen, mut runs) = (HashSet::new(), 0);
        for case in 0..40 {
            let mut s = VoxelSet::new();
            for _ in 0..1 + rng.next() % 4 {
                let o = [0; 3].map(|_: i32| (rng.next() % 40) as i32 - 20);
                let big = rng.unit() < 0.3;
                let n = [0; 3].map(|_: i32| 3 + (rng.next() % if big { 28 } else { 14 }) as i32);
                let wall = 1 + (rng.next() % 3) as i32;
                let hollow = rng.unit() < 0.7;
                let part = raster(o, [o[0] + n[0] - 1, o[1] + n[1] - 1, o[2] + n[2] - 1], |x, y, z| {
                    let d = [x - o[0], y - o[1], z - o[2]];
                    !hollow || (0..3).any(|k| d[k] < wall || d[k] >= n[k] - wall)
                });
                for c in part.iter() {
                    s.insert(c);
                }
            }
            let bt = check_all(&s);
            seen.insert(bt.b2);
            runs += s.entries().filter(|(_, e)| matches!(e, Entry::Full(n) if *n > 1)).count();
            assert_eq!(betti(&shifted(&s, [3, -8, 13])), bt, "case {case}");
        }
        assert!(seen.iter().any(|&b2| b2 > 1), "no sample with several cavities");
        assert!(runs > 5, "only {runs} runs of full blocks in the sample");
    }

    #[test]
    fn far_apart_parts_cost_their_own_size() {
        // Two hollow cubes 2³¹ voxels apart along every axis: a box over
        // both would hold ~10²⁵ blocks; the columns hold a few dozen.
        let shell = |o: Coord| raster(o, [o[0] + 11, o[1] + 11, o[2] + 11], |x, y, z| [x - o[0], y - o[1], z - o[2]].iter().any(|&v| !(2..=9).contains(&v)));
        let mut s = shell([-1 << 30; 3]);
        for c in shell([(1 << 30) - 16; 3]).iter() {
            s.insert(c);
        }
        assert_eq!(betti(&s), b(2, 0, 2));
        let cav = cavity_sets(&s);
        assert_eq!(cav.iter().map(VoxelSet::len).collect::<Vec<_>>(), vec![512, 512]);
    }

    #[test]
    fn random_sets_match_dense_references() {
        let mut rng = Rng::new(12345);
        let mut seen = HashSet::new();
        for case in 0..60 {
            let density = 0.2 + 0.55 * rng.unit();
            let n = [10, 10, 10].map(|v: i32| v + (rng.next() % 4) as i32);
            let o = [0; 3].map(|_: i32| (rng.next() % 24) as i32 - 12);
            let s = raster(o, [o[0] + n[0] - 1, o[1] + n[1] - 1, o[2] + n[2] - 1], |_, _, _| rng.unit() < density);
            let bt = check_all(&s);
            seen.insert((bt.b0, bt.b1, bt.b2));
            // The result does not depend on where the set sits.
            assert_eq!(betti(&shifted(&s, [5, -3, 8])), bt, "case {case}");
        }
        // The sample exercises several components, tunnels and cavities.
        assert!(seen.iter().any(|bt| bt.0 > 1) && seen.iter().any(|bt| bt.1 > 1) && seen.iter().any(|bt| bt.2 > 1));
    }

    #[test]
    fn sparse_random_sets_match_dense_references() {
        // Low densities: many components per block, labels in play.
        let mut rng = Rng::new(999);
        for _ in 0..20 {
            let density = 0.05 + 0.15 * rng.unit();
            let s = raster([-9, -4, 3], [9, 11, 20], |_, _, _| rng.unit() < density);
            check_all(&s);
        }
        // High densities: few cavities of odd shapes.
        for _ in 0..20 {
            let density = 0.75 + 0.2 * rng.unit();
            let s = raster([-9, -4, 3], [9, 11, 20], |_, _, _| rng.unit() < density);
            check_all(&s);
        }
    }

    /// A 256³ ball, solid and then hollow (sizes as the pipeline meets them).
    #[test]
    fn ball_256() {
        let r2 = 128.0f64 * 128.0;
        let mut s = VoxelSet::from_fn([0; 3], [255; 3], |c| {
            let d = c.map(|v| v as f64 - 127.5);
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2
        });
        assert_eq!(euler_characteristic(&s), 1);
        assert_eq!(components(&s), 1);
        assert_eq!(cavities(&s), 0);
        assert_eq!(betti(&s), b(1, 0, 0));
        // The same ball with a concentric cavity of radius 60.
        for c in raster([68; 3], [187; 3], |x, y, z| {
            let d = [x, y, z].map(|v| v as f64 - 127.5);
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= 3600.0
        })
        .iter()
        {
            s.remove(c);
        }
        let bt = betti(&s);
        assert_eq!(bt, b(1, 0, 1));
    }
}
