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
//! **Method.** Everything works on the 8³ bit blocks of [`VoxelSet`]; no dense
//! voxel grid of the bounding box is ever allocated.
//!
//! - χ = V − E + F − C over the distinct cells of the complex. Index a cell by
//!   the voxel "above" its minimal corner: the faces with normal x are then
//!   exactly the lattice points of `X ⊕ {0, e_x}`, the edges along x those of
//!   `X ⊕ {0, e_y} ⊕ {0, e_z}`, the vertices those of `X ⊕ {0,1}³`, so
//!   χ = Σ_{S ⊆ {x,y,z}} (−1)^{|S|+1} |X ⊕ {0,1}^S|. Each dilation is computed
//!   per output block with bit shifts from its 8 lower neighbour blocks.
//! - `b0`: each block is split into its local 26-components by bit-parallel
//!   flood fill (a full block is one node); a union–find over these nodes
//!   joins components touching across the 13 forward block neighbours.
//! - `b2`: the same for the complement with 6-connectivity, over every block
//!   of the set's block-aligned bounding box (a block absent from the set is
//!   one node); anything reaching the outer faces of that box joins a single
//!   "outside" node. The block box contains the voxel bounding box padded by
//!   one, and every complement voxel outside the voxel box reaches the outer
//!   faces in a straight line, so the bounded classes are exactly the
//!   cavities of the padded-box definition.
//!
//! Work per block runs on rayon; results never depend on scheduling.

use std::fmt;

use rayon::prelude::*;

use crate::tree::{BitMask, Coord, LEAF_DIM};
use crate::voxelset::VoxelSet;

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
    let blocks = Blocks::of(set);
    if blocks.is_empty() {
        return 0;
    }
    // Every lattice point of a dilation lies in a block whose 2×2×2 lower
    // neighbourhood holds a block of the set. The output blocks are taken
    // one x slab at a time (origins ascend x first): slab x gathers the
    // candidates of the set's slabs x and x − 8, so only one slab's list is
    // held (all at once: 96 bytes per block, 190 MB at 2·10⁶ blocks).
    let mut slabs: Vec<(i32, std::ops::Range<usize>)> = Vec::new();
    for (i, o) in blocks.origins.iter().enumerate() {
        match slabs.last_mut() {
            Some((x, r)) if *x == o[0] => r.end = i + 1,
            _ => slabs.push((o[0], i..i + 1)),
        }
    }
    let slab = |x: i32| slabs.binary_search_by_key(&x, |s| s.0).ok().map_or(0..0, |k| slabs[k].1.clone());
    let mut xs: Vec<i32> = slabs.iter().flat_map(|s| [s.0, s.0 + LEAF_DIM]).collect();
    xs.sort_unstable();
    xs.dedup();
    let mut chi = 0;
    for x in xs {
        let mut out: Vec<Coord> = Vec::new();
        for r in [slab(x), slab(x - LEAF_DIM)] {
            for o in &blocks.origins[r] {
                for d in 0..4 {
                    out.push([x, o[1] + LEAF_DIM * (d >> 1 & 1), o[2] + LEAF_DIM * (d & 1)]);
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        chi += out.par_iter().map(|&o| euler_block(&blocks, o)).sum::<i64>();
    }
    chi
}

/// Number of 26-connected components of `set`.
pub fn components(set: &VoxelSet) -> u64 {
    let blocks = Blocks::of(set);
    if blocks.is_empty() {
        return 0;
    }
    let locals: Vec<Local> = blocks.bits.par_iter().map(|m| Local::new(m, dilate26)).collect();
    let mut offset = Vec::with_capacity(locals.len());
    let mut total = 0u32;
    for l in &locals {
        offset.push(total);
        total = total.checked_add(l.n).expect("too many local components");
    }
    let mut uf = UnionFind::new(total as usize);
    for_pairs_in_chunks(blocks.len(), &mut uf, |i| {
        let mut out = Vec::new();
        for d in forward_dirs() {
            let o = blocks.origins[i];
            let n = [o[0] + LEAF_DIM * d[0], o[1] + LEAF_DIM * d[1], o[2] + LEAF_DIM * d[2]];
            if let Some(j) = blocks.find(n) {
                contacts26(blocks.bits[i], blocks.bits[j], d, &locals[i], &locals[j], |a, b| out.push((offset[i] + a, offset[j] + b)));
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
    // One after the other, not joined: each builds its own block index and
    // union–find, and at 10⁹ voxels the three together would take about
    // 1.6 GB at once; each is fast (seconds) and parallel inside.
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
    for cell in 0..c.cell_block.len() {
        let origin = c.cell_origin(cell);
        let first = c.node_offset[cell];
        let push = |node: u32, bits: &BitMask<8>, c: &mut Complement, out: &mut Vec<VoxelSet>, index: &mut Vec<u32>| {
            let r = c.uf.find(node);
            if r == outside {
                return;
            }
            if index[r as usize] == u32::MAX {
                index[r as usize] = out.len() as u32;
                out.push(VoxelSet::new());
            }
            out[index[r as usize] as usize].insert_block(origin, bits);
        };
        match c.cell_block[cell] {
            ABSENT => push(first, &full, &mut c, &mut out, &mut index),
            FULL_CELL => {}
            b => {
                let l = &c.locals[b as usize];
                let mask = set.block(origin).words.map(|w| !w);
                let comps: Vec<Bits> = (0..l.n).map(|k| l.component(k, &mask)).collect();
                for (k, m) in comps.iter().enumerate() {
                    push(first + k as u32, &BitMask { words: *m }, &mut c, &mut out, &mut index);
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
const Z0: u64 = 0x0101_0101_0101_0101;
/// Bits with z = 7 in a slab word.
const Z7: u64 = Z0 << 7;

/// The non-empty blocks of a set, ascending by origin: the origins, and the
/// bits borrowed from the set (20 bytes a block, not a 76-byte copy).
struct Blocks<'a> {
    origins: Vec<Coord>,
    bits: Vec<&'a Bits>,
}

impl<'a> Blocks<'a> {
    fn of(set: &'a VoxelSet) -> Self {
        let (origins, bits) = set.blocks().filter(|(_, b)| !b.is_empty()).map(|(o, b)| (o, &b.words)).unzip();
        Blocks { origins, bits }
    }

    fn len(&self) -> usize {
        self.origins.len()
    }

    fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }

    fn find(&self, o: Coord) -> Option<usize> {
        self.origins.binary_search(&o).ok()
    }

    fn get(&self, o: Coord) -> Bits {
        self.find(o).map_or([0; 8], |i| *self.bits[i])
    }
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

/// The 13 block offsets lexicographically greater than (0, 0, 0).
fn forward_dirs() -> impl Iterator<Item = [i32; 3]> {
    (0..27).map(|n| [n / 9 - 1, n / 3 % 3 - 1, n % 3 - 1]).filter(|d| *d > [0, 0, 0])
}

// ---------------------------------------------------------------------------
// Euler characteristic.

/// Contribution of output block `o` to χ = Σ_S (−1)^{|S|+1} |X ⊕ {0,1}^S|.
fn euler_block(blocks: &Blocks, o: Coord) -> i64 {
    // n[dx][dy][dz]: the block at o − 8·(dx, dy, dz).
    let mut n = [[[[0u64; 8]; 2]; 2]; 2];
    for (d, slot) in n.iter_mut().flatten().flatten().enumerate() {
        let (dx, dy, dz) = ((d >> 2 & 1) as i32, (d >> 1 & 1) as i32, (d & 1) as i32);
        *slot = blocks.get([o[0] - LEAF_DIM * dx, o[1] - LEAF_DIM * dy, o[2] - LEAF_DIM * dz]);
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
// The complement, 6-connected, over the block-aligned bounding box.

/// `cell_block` value of a block absent from the set.
const ABSENT: u32 = u32::MAX;
/// `cell_block` value of a full block (no complement voxel; most of a
/// solid's cells, which then cost nothing beyond their cell).
const FULL_CELL: u32 = u32::MAX - 1;

struct Complement<'a> {
    /// Origin of the first cell.
    base: Coord,
    /// Cells per axis.
    dims: [usize; 3],
    /// Per cell (x-major, z fastest): index into `bits` and `locals`, or
    /// [`ABSENT`] or [`FULL_CELL`].
    cell_block: Vec<u32>,
    /// Per cell: its first node.
    node_offset: Vec<u32>,
    /// The set's blocks that are neither empty nor full, ascending.
    bits: Vec<&'a Bits>,
    /// Per such block: the 6-components of its complement.
    locals: Vec<Local>,
    /// Classes over all nodes; node `outside` stands for everything beyond
    /// the box.
    uf: UnionFind,
    outside: u32,
}

impl<'a> Complement<'a> {
    fn new(set: &'a VoxelSet) -> Option<Self> {
        // The box of block origins (no voxel of a block needs visiting).
        let (lo, hi) = set.blocks().fold(None, |acc: Option<(Coord, Coord)>, (o, _)| {
            Some(acc.map_or((o, o), |(lo, hi)| ([0, 1, 2].map(|k| lo[k].min(o[k])), [0, 1, 2].map(|k| hi[k].max(o[k])))))
        })?;
        let dims = [0, 1, 2].map(|k| ((hi[k] as i64 - lo[k] as i64) / LEAF_DIM as i64 + 1) as usize);
        let cells = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).filter(|&n| n < u32::MAX as usize / 2);
        let cells = cells.unwrap_or_else(|| panic!("block bounding box {dims:?} too large for the cavity search"));
        let mut cell_block = vec![ABSENT; cells];
        let mut bits = Vec::new();
        for (o, b) in set.blocks() {
            let c = [0, 1, 2].map(|k| ((o[k] - lo[k]) / LEAF_DIM) as usize);
            let cell = &mut cell_block[(c[0] * dims[1] + c[1]) * dims[2] + c[2]];
            if b.is_full() {
                *cell = FULL_CELL;
            } else if !b.is_empty() {
                *cell = bits.len() as u32;
                bits.push(&b.words);
            }
        }
        let locals: Vec<Local> = bits.par_iter().map(|m| Local::new(&m.map(|w| !w), dilate6)).collect();
        let mut node_offset = Vec::with_capacity(cells);
        let mut total = 0u32;
        for &b in &cell_block {
            node_offset.push(total);
            let n = match b {
                ABSENT => 1,
                FULL_CELL => 0,
                b => locals[b as usize].n,
            };
            total = total.checked_add(n).expect("too many complement components");
        }
        let outside = total;
        let mut c = Complement { base: lo, dims, cell_block, node_offset, bits, locals, uf: UnionFind::new(total as usize + 1), outside };
        let mut uf = std::mem::replace(&mut c.uf, UnionFind::new(0));
        for_pairs_in_chunks(cells, &mut uf, |cell| c.cell_pairs(cell));
        c.uf = uf;
        Some(c)
    }

    fn cell_coord(&self, cell: usize) -> [usize; 3] {
        [cell / (self.dims[1] * self.dims[2]), cell / self.dims[2] % self.dims[1], cell % self.dims[2]]
    }

    fn cell_origin(&self, cell: usize) -> Coord {
        let c = self.cell_coord(cell);
        [0, 1, 2].map(|k| self.base[k] + LEAF_DIM * c[k] as i32)
    }

    /// Calls `f(node)` for each complement node of `cell` that has a voxel on
    /// the slab at `axis` coordinate `side` (0 or 7).
    fn touching(&self, cell: usize, axis: usize, side: usize, mut f: impl FnMut(u32)) {
        let first = self.node_offset[cell];
        match self.cell_block[cell] {
            ABSENT => f(first),
            FULL_CELL => {}
            b => {
                let l = &self.locals[b as usize];
                let s = !slab(self.bits[b as usize], axis, side);
                if s == 0 || l.n == 0 {
                    return;
                }
                if l.single() {
                    return f(first);
                }
                let mut last = u32::MAX;
                for p in ones(s) {
                    let k = l.label(slab_offset(axis, side, p >> 3, p & 7));
                    if k != last {
                        f(first + k);
                        last = k;
                    }
                }
            }
        }
    }

    /// Node pairs joined across the +x, +y, +z faces of `cell`, and to the
    /// outside across the faces of the box.
    fn cell_pairs(&self, cell: usize) -> Vec<(u32, u32)> {
        let mut out = Vec::new();
        let c = self.cell_coord(cell);
        let stride = [self.dims[1] * self.dims[2], self.dims[2], 1];
        for axis in 0..3 {
            if c[axis] == 0 {
                self.touching(cell, axis, 0, |n| out.push((n, self.outside)));
            }
            if c[axis] + 1 == self.dims[axis] {
                self.touching(cell, axis, 7, |n| out.push((n, self.outside)));
                continue;
            }
            let next = cell + stride[axis];
            let (ba, bb) = (self.cell_block[cell], self.cell_block[next]);
            let (na, nb) = (self.node_offset[cell], self.node_offset[next]);
            match (ba, bb) {
                (FULL_CELL, _) | (_, FULL_CELL) => {}
                (ABSENT, ABSENT) => out.push((na, nb)),
                (ABSENT, _) => self.touching(next, axis, 0, |n| out.push((na, n))),
                (_, ABSENT) => self.touching(cell, axis, 7, |n| out.push((n, nb))),
                _ => {
                    let (la, lb) = (&self.locals[ba as usize], &self.locals[bb as usize]);
                    let contact = !slab(self.bits[ba as usize], axis, 7) & !slab(self.bits[bb as usize], axis, 0);
                    if contact == 0 {
                        continue;
                    }
                    if la.single() && lb.single() {
                        out.push((na, nb));
                        continue;
                    }
                    for p in ones(contact) {
                        let (u, v) = (p >> 3, p & 7);
                        out.push((na + la.label(slab_offset(axis, 7, u, v)), nb + lb.label(slab_offset(axis, 0, u, v))));
                    }
                }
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
