//! The sparse tree: OpenVDB's standard `Tree4<float, 5, 4, 3>` layout.
//!
//! A root holds upper internal nodes (32³ slots, each spanning 128³ voxels),
//! which hold lower internal nodes (16³ slots, each spanning 8³ voxels), which
//! hold leaves of 8³ voxels. Any slot without a child holds a constant tile
//! value, active or not. Index space is the integer voxel lattice; voxel
//! `(i, j, k)` sits at world point `(i, j, k) · voxel_size` (OpenVDB's
//! linear transform, voxel centres on the lattice).
//!
//! Invariants (checked by [`Tree::validate`]):
//! - node origins are multiples of their span (`coord & !(span − 1)`);
//! - children are stored in ascending slot order, one per set bit of the
//!   child mask, and root entries in ascending `(x, y, z)` order (OpenVDB's
//!   `Coord::operator<`, which is also the order its reader wants buffers in);
//! - a slot never has both a child and a tile.
//!
//! The tree is assembled from independently built [`LowerNode`]s, the unit
//! of parallel work, so construction order never changes the result.

/// An integer voxel coordinate `(x, y, z)`.
pub type Coord = [i32; 3];

/// log2 of the leaf edge (8 voxels).
pub const LEAF_LOG2: u32 = 3;
/// log2 of the lower internal node edge in children (16).
pub const LOWER_LOG2: u32 = 4;
/// log2 of the upper internal node edge in children (32).
pub const UPPER_LOG2: u32 = 5;
/// Leaf edge in voxels.
pub const LEAF_DIM: i32 = 1 << LEAF_LOG2;
/// Lower node edge in voxels (128).
pub const LOWER_SPAN: i32 = 1 << (LEAF_LOG2 + LOWER_LOG2);
/// Upper node edge in voxels (4096).
pub const UPPER_SPAN: i32 = 1 << (LEAF_LOG2 + LOWER_LOG2 + UPPER_LOG2);
/// Voxels in a leaf.
pub const LEAF_VOXELS: usize = 1 << (3 * LEAF_LOG2);
/// Slots in a lower node.
pub const LOWER_SLOTS: usize = 1 << (3 * LOWER_LOG2);
/// Slots in an upper node.
pub const UPPER_SLOTS: usize = 1 << (3 * UPPER_LOG2);

/// A fixed-size bit set of `W` 64-bit words; bit `n` is bit `n & 63` of word
/// `n >> 6` (OpenVDB's `NodeMask` layout).
#[derive(Clone, PartialEq, Eq, Debug)]
pub struct BitMask<const W: usize> {
    /// The words, least significant bit first.
    pub words: [u64; W],
}

impl<const W: usize> Default for BitMask<W> {
    fn default() -> Self {
        BitMask { words: [0; W] }
    }
}

impl<const W: usize> BitMask<W> {
    /// Number of bits.
    pub const BITS: usize = W * 64;

    /// The mask as `2·W` little-endian 32-bit words (for `u32` tile payloads).
    pub fn to_u32_words(&self) -> impl Iterator<Item = u32> + '_ {
        self.words.iter().flat_map(|w| [*w as u32, (*w >> 32) as u32])
    }

    /// The inverse of [`BitMask::to_u32_words`]; `words` holds at least `2·W`.
    pub fn from_u32_words(words: &[u32]) -> Self {
        let mut m = Self::new();
        for (i, w) in m.words.iter_mut().enumerate() {
            *w = words[2 * i] as u64 | (words[2 * i + 1] as u64) << 32;
        }
        m
    }

    /// All bits clear.
    pub fn new() -> Self {
        Self::default()
    }

    /// All bits set.
    pub fn full() -> Self {
        BitMask { words: [u64::MAX; W] }
    }

    /// Bit `n`.
    #[inline]
    pub fn get(&self, n: usize) -> bool {
        self.words[n >> 6] >> (n & 63) & 1 == 1
    }

    /// Sets bit `n` to `on`.
    #[inline]
    pub fn set(&mut self, n: usize, on: bool) {
        let bit = 1u64 << (n & 63);
        if on {
            self.words[n >> 6] |= bit;
        } else {
            self.words[n >> 6] &= !bit;
        }
    }

    /// Number of set bits.
    pub fn count_ones(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// True when no bit is set.
    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    /// True when every bit is set.
    pub fn is_full(&self) -> bool {
        self.words.iter().all(|&w| w == u64::MAX)
    }

    /// Indices of the set bits, ascending.
    pub fn iter_ones(&self) -> impl Iterator<Item = usize> + '_ {
        self.words.iter().enumerate().flat_map(|(wi, &w)| {
            let mut w = w;
            std::iter::from_fn(move || {
                if w == 0 {
                    return None;
                }
                let b = w.trailing_zeros() as usize;
                w &= w - 1;
                Some(wi * 64 + b)
            })
        })
    }

    /// Number of set bits strictly below `n`.
    pub fn rank(&self, n: usize) -> usize {
        let full = n >> 6;
        let mut r: usize = self.words[..full].iter().map(|w| w.count_ones() as usize).sum();
        if n & 63 != 0 {
            r += (self.words[full] & ((1u64 << (n & 63)) - 1)).count_ones() as usize;
        }
        r
    }
}

/// Offset of voxel `c` inside its leaf: `(x&7)<<6 | (y&7)<<3 | (z&7)`.
#[inline]
pub fn leaf_offset(c: Coord) -> usize {
    (((c[0] & 7) << 6) | ((c[1] & 7) << 3) | (c[2] & 7)) as usize
}

/// The voxel at offset `n` of the leaf (or 8³ block) at `origin`: the
/// inverse of [`leaf_offset`].
#[inline]
pub fn leaf_voxel(origin: Coord, n: usize) -> Coord {
    slot_coord(origin, n, LEAF_LOG2, 1)
}

/// Slot of `c` inside its lower node: `((x&127)>>3)<<8 | ((y&127)>>3)<<4 | ((z&127)>>3)`.
#[inline]
pub fn lower_slot(c: Coord) -> usize {
    ((((c[0] & 127) >> 3) << 8) | (((c[1] & 127) >> 3) << 4) | ((c[2] & 127) >> 3)) as usize
}

/// Slot of `c` inside its upper node: `((x&4095)>>7)<<10 | ((y&4095)>>7)<<5 | ((z&4095)>>7)`.
#[inline]
pub fn upper_slot(c: Coord) -> usize {
    ((((c[0] & 4095) >> 7) << 10) | (((c[1] & 4095) >> 7) << 5) | ((c[2] & 4095) >> 7)) as usize
}

/// `c` rounded down to a multiple of `span` (a power of two) on each axis.
#[inline]
pub fn align(c: Coord, span: i32) -> Coord {
    let m = !(span - 1);
    [c[0] & m, c[1] & m, c[2] & m]
}

/// Local coordinate of slot `n` of a node with `log2` slots per edge, times `scale`.
#[inline]
fn slot_coord(origin: Coord, n: usize, log2: u32, scale: i32) -> Coord {
    let mask = (1usize << log2) - 1;
    let x = (n >> (2 * log2)) & mask;
    let y = (n >> log2) & mask;
    let z = n & mask;
    [origin[0] + x as i32 * scale, origin[1] + y as i32 * scale, origin[2] + z as i32 * scale]
}

/// An 8³ block of voxel values with an active mask.
#[derive(Clone, PartialEq, Debug)]
pub struct Leaf {
    /// Index of the voxel with the smallest coordinates (a multiple of 8).
    pub origin: Coord,
    /// Values in [`leaf_offset`] order (z fastest).
    pub values: Box<[f32; LEAF_VOXELS]>,
    /// Which voxels are active.
    pub active: BitMask<8>,
}

impl Leaf {
    /// A leaf with every voxel inactive at `value`.
    pub fn filled(origin: Coord, value: f32) -> Self {
        debug_assert_eq!(align(origin, LEAF_DIM), origin);
        Leaf { origin, values: Box::new([value; LEAF_VOXELS]), active: BitMask::new() }
    }

    /// Coordinate of voxel offset `n`.
    pub fn coord(&self, n: usize) -> Coord {
        leaf_voxel(self.origin, n)
    }
}

/// Lower internal node: 16³ slots, each a leaf or an 8³-voxel tile.
#[derive(Clone, PartialEq, Debug)]
pub struct LowerNode {
    /// Origin, a multiple of 128.
    pub origin: Coord,
    /// Slots holding a leaf.
    pub child_mask: BitMask<64>,
    /// Slots holding an active tile.
    pub value_mask: BitMask<64>,
    /// Tile values per slot (ignored where a child is).
    pub values: Box<[f32; LOWER_SLOTS]>,
    /// Leaves, in ascending slot order.
    pub children: Vec<Leaf>,
}

/// Words of a lower node's head in [`LowerNode::words_with`].
const LOWER_HEAD_WORDS: usize = LOWER_SLOTS + 2 * 2 * 64;
/// Words of one leaf in [`LowerNode::words_with`].
const LEAF_RECORD_WORDS: usize = LEAF_VOXELS + 2 * 8;

impl LowerNode {
    /// A node whose every slot is an inactive tile of `value`.
    pub fn filled(origin: Coord, value: f32) -> Self {
        debug_assert_eq!(align(origin, LOWER_SPAN), origin);
        LowerNode { origin, child_mask: BitMask::new(), value_mask: BitMask::new(), values: Box::new([value; LOWER_SLOTS]), children: Vec::new() }
    }

    /// Builds a node from tile values and leaves (any order; they are sorted
    /// by slot; a leaf outside the node or two leaves in one slot panic).
    pub fn from_parts(origin: Coord, values: Box<[f32; LOWER_SLOTS]>, value_mask: BitMask<64>, mut leaves: Vec<Leaf>) -> Self {
        leaves.sort_by_key(|l| lower_slot(l.origin));
        let mut child_mask = BitMask::new();
        for l in &leaves {
            assert_eq!(align(l.origin, LOWER_SPAN), origin, "leaf outside its lower node");
            let s = lower_slot(l.origin);
            assert!(!child_mask.get(s), "two leaves in one slot");
            child_mask.set(s, true);
        }
        let mut value_mask = value_mask;
        for s in child_mask.iter_ones() {
            value_mask.set(s, false);
        }
        LowerNode { origin, child_mask, value_mask, values, children: leaves }
    }

    /// Origin of slot `n`.
    pub fn slot_origin(&self, n: usize) -> Coord {
        slot_coord(self.origin, n, LOWER_LOG2, LEAF_DIM)
    }

    /// The node as words, with `leaves` for its children (its own, or ones
    /// read back from a spill): tile values (4096), value mask (128), child
    /// mask (128), then per leaf its values (512) and active mask (16). The
    /// layout of the stage cache and the distance checkpoints.
    pub fn words_with(&self, leaves: &[Leaf]) -> Vec<u32> {
        let mut w = Vec::with_capacity(LOWER_HEAD_WORDS + leaves.len() * LEAF_RECORD_WORDS);
        w.extend(self.values.iter().map(|v| v.to_bits()));
        w.extend(self.value_mask.to_u32_words());
        w.extend(self.child_mask.to_u32_words());
        for leaf in leaves {
            w.extend(leaf.values.iter().map(|v| v.to_bits()));
            w.extend(leaf.active.to_u32_words());
        }
        w
    }

    /// The inverse of [`LowerNode::words_with`] for the node at `origin`
    /// (leaves not in slot order, a child count that does not match, or
    /// the wrong length are an error naming what is wrong).
    pub fn from_words(origin: Coord, background: f32, w: &[u32]) -> Result<Self, String> {
        if w.len() < LOWER_HEAD_WORDS {
            return Err(format!("{} words", w.len()));
        }
        let mut low = LowerNode::filled(origin, background);
        for (v, b) in low.values.iter_mut().zip(&w[..LOWER_SLOTS]) {
            *v = f32::from_bits(*b);
        }
        low.value_mask = BitMask::from_u32_words(&w[LOWER_SLOTS..LOWER_SLOTS + 128]);
        low.child_mask = BitMask::from_u32_words(&w[LOWER_SLOTS + 128..LOWER_HEAD_WORDS]);
        let slots: Vec<usize> = low.child_mask.iter_ones().collect();
        if w.len() != LOWER_HEAD_WORDS + slots.len() * LEAF_RECORD_WORDS {
            return Err(format!("{} words for {} leaves", w.len(), slots.len()));
        }
        for (k, s) in slots.into_iter().enumerate() {
            let lw = &w[LOWER_HEAD_WORDS + k * LEAF_RECORD_WORDS..LOWER_HEAD_WORDS + (k + 1) * LEAF_RECORD_WORDS];
            let mut leaf = Leaf::filled(low.slot_origin(s), background);
            for (v, b) in leaf.values.iter_mut().zip(&lw[..LEAF_VOXELS]) {
                *v = f32::from_bits(*b);
            }
            leaf.active = BitMask::from_u32_words(&lw[LEAF_VOXELS..]);
            low.children.push(leaf);
        }
        Ok(low)
    }

    /// The leaf in slot `n`, if any.
    pub fn child(&self, n: usize) -> Option<&Leaf> {
        self.child_mask.get(n).then(|| &self.children[self.child_mask.rank(n)])
    }
}

/// Upper internal node: 32³ slots, each a lower node or a 128³-voxel tile.
#[derive(Clone, PartialEq, Debug)]
pub struct UpperNode {
    /// Origin, a multiple of 4096.
    pub origin: Coord,
    /// Slots holding a lower node.
    pub child_mask: BitMask<512>,
    /// Slots holding an active tile.
    pub value_mask: BitMask<512>,
    /// Tile values per slot (ignored where a child is).
    pub values: Box<[f32; UPPER_SLOTS]>,
    /// Lower nodes, in ascending slot order.
    pub children: Vec<LowerNode>,
}

impl UpperNode {
    /// A node whose every slot is an inactive tile of `value`.
    pub fn filled(origin: Coord, value: f32) -> Self {
        debug_assert_eq!(align(origin, UPPER_SPAN), origin);
        UpperNode {
            origin,
            child_mask: BitMask::new(),
            value_mask: BitMask::new(),
            values: vec![value; UPPER_SLOTS].into_boxed_slice().try_into().expect("slot count"),
            children: Vec::new(),
        }
    }

    /// Origin of slot `n`.
    pub fn slot_origin(&self, n: usize) -> Coord {
        slot_coord(self.origin, n, UPPER_LOG2, LOWER_SPAN)
    }

    /// The lower node in slot `n`, if any.
    pub fn child(&self, n: usize) -> Option<&LowerNode> {
        self.child_mask.get(n).then(|| &self.children[self.child_mask.rank(n)])
    }
}

/// A constant 4096³ tile at the root.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct RootTile {
    /// Origin, a multiple of 4096.
    pub origin: Coord,
    /// The tile's value.
    pub value: f32,
    /// Whether the tile is active.
    pub active: bool,
}

/// Where a coordinate's value comes from.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum Probe {
    /// A leaf voxel.
    Voxel {
        /// The value.
        value: f32,
        /// Whether the voxel is active.
        active: bool,
    },
    /// A tile of an internal node or of the root, or the background.
    Tile {
        /// The value.
        value: f32,
        /// Whether the tile is active (the background never is).
        active: bool,
        /// 1 = lower node slot (8³), 2 = upper node slot (128³), 3 = root
        /// tile (4096³), 4 = background.
        level: u8,
    },
}

impl Probe {
    /// The value at the probed coordinate.
    pub fn value(&self) -> f32 {
        match *self {
            Probe::Voxel { value, .. } | Probe::Tile { value, .. } => value,
        }
    }

    /// Whether the probed coordinate is active.
    pub fn active(&self) -> bool {
        match *self {
            Probe::Voxel { active, .. } | Probe::Tile { active, .. } => active,
        }
    }
}

/// The sparse float tree.
#[derive(Clone, PartialEq, Debug)]
pub struct Tree {
    /// Value of everything not stored (inactive).
    pub background: f32,
    /// Root tiles, ascending by origin.
    pub root_tiles: Vec<RootTile>,
    /// Upper nodes, ascending by origin.
    pub uppers: Vec<UpperNode>,
}

impl Tree {
    /// An empty tree.
    pub fn new(background: f32) -> Self {
        Tree { background, root_tiles: Vec::new(), uppers: Vec::new() }
    }

    /// Assembles a tree from lower nodes (any order; they are sorted) and
    /// 128³ tiles `(origin, value, active)` for upper-node slots without a
    /// lower node (e.g. −background where a whole region lies inside a level
    /// set). Upper-node slots named by neither stay inactive background.
    pub fn from_lowers(background: f32, lowers: Vec<LowerNode>, tiles: &[(Coord, f32, bool)]) -> Self {
        let mut uppers: Vec<UpperNode> = Vec::new();
        // Lexicographic origin order does not group by upper node, so group
        // through an ordered map.
        let mut by_upper: std::collections::BTreeMap<Coord, (Vec<LowerNode>, Vec<(Coord, f32, bool)>)> = Default::default();
        for l in lowers {
            by_upper.entry(align(l.origin, UPPER_SPAN)).or_default().0.push(l);
        }
        for &t in tiles {
            assert_eq!(align(t.0, LOWER_SPAN), t.0, "tile origin must be a multiple of 128");
            by_upper.entry(align(t.0, UPPER_SPAN)).or_default().1.push(t);
        }
        for (origin, (mut ls, ts)) in by_upper {
            let mut up = UpperNode::filled(origin, background);
            for (c, v, a) in ts {
                let s = upper_slot(c);
                up.values[s] = v;
                up.value_mask.set(s, a);
            }
            ls.sort_by_key(|l| upper_slot(l.origin));
            for l in &ls {
                let s = upper_slot(l.origin);
                assert!(!up.child_mask.get(s), "two lower nodes in one slot");
                up.child_mask.set(s, true);
                up.value_mask.set(s, false);
            }
            up.children = ls;
            uppers.push(up);
        }
        Tree { background, root_tiles: Vec::new(), uppers }
    }

    /// Assembles a tree from leaves alone (any order): every other slot is
    /// inactive background.
    pub fn from_leaves(background: f32, leaves: Vec<Leaf>) -> Self {
        let mut by_lower: std::collections::BTreeMap<Coord, Vec<Leaf>> = Default::default();
        for l in leaves {
            by_lower.entry(align(l.origin, LOWER_SPAN)).or_default().push(l);
        }
        let lowers = by_lower.into_iter().map(|(o, ls)| LowerNode::from_parts(o, Box::new([background; LOWER_SLOTS]), BitMask::new(), ls)).collect();
        Tree::from_lowers(background, lowers, &[])
    }

    /// The leaf holding `c`, created (from the tile or background value
    /// that covered it, keeping its active state) when absent.
    pub fn leaf_mut(&mut self, c: Coord) -> &mut Leaf {
        let uo = align(c, UPPER_SPAN);
        assert!(self.root_tiles.binary_search_by(|t| t.origin.cmp(&uo)).is_err(), "densifying a root tile is not supported");
        let ui = match self.uppers.binary_search_by(|u| u.origin.cmp(&uo)) {
            Ok(i) => i,
            Err(i) => {
                self.uppers.insert(i, UpperNode::filled(uo, self.background));
                i
            }
        };
        let up = &mut self.uppers[ui];
        let us = upper_slot(c);
        let rank = up.child_mask.rank(us);
        if !up.child_mask.get(us) {
            let mut lo = LowerNode::filled(up.slot_origin(us), up.values[us]);
            if up.value_mask.get(us) {
                lo.value_mask = BitMask::full();
            }
            up.children.insert(rank, lo);
            up.child_mask.set(us, true);
            up.value_mask.set(us, false);
        }
        let lo = &mut up.children[rank];
        let ls = lower_slot(c);
        let rank = lo.child_mask.rank(ls);
        if !lo.child_mask.get(ls) {
            let mut leaf = Leaf::filled(lo.slot_origin(ls), lo.values[ls]);
            if lo.value_mask.get(ls) {
                leaf.active = BitMask::full();
            }
            lo.children.insert(rank, leaf);
            lo.child_mask.set(ls, true);
            lo.value_mask.set(ls, false);
        }
        &mut lo.children[rank]
    }

    /// Sets voxel `c` to `value` with the given active state.
    pub fn set_voxel(&mut self, c: Coord, value: f32, active: bool) {
        let leaf = self.leaf_mut(c);
        let n = leaf_offset(c);
        leaf.values[n] = value;
        leaf.active.set(n, active);
    }

    fn upper(&self, c: Coord) -> Option<&UpperNode> {
        let o = align(c, UPPER_SPAN);
        self.uppers.binary_search_by(|u| u.origin.cmp(&o)).ok().map(|i| &self.uppers[i])
    }

    /// Value and state at `c`.
    pub fn probe(&self, c: Coord) -> Probe {
        if let Some(up) = self.upper(c) {
            let s = upper_slot(c);
            match up.child(s) {
                None => Probe::Tile { value: up.values[s], active: up.value_mask.get(s), level: 2 },
                Some(lo) => {
                    let s = lower_slot(c);
                    match lo.child(s) {
                        None => Probe::Tile { value: lo.values[s], active: lo.value_mask.get(s), level: 1 },
                        Some(leaf) => {
                            let n = leaf_offset(c);
                            Probe::Voxel { value: leaf.values[n], active: leaf.active.get(n) }
                        }
                    }
                }
            }
        } else {
            let o = align(c, UPPER_SPAN);
            match self.root_tiles.binary_search_by(|t| t.origin.cmp(&o)) {
                Ok(i) => Probe::Tile { value: self.root_tiles[i].value, active: self.root_tiles[i].active, level: 3 },
                Err(_) => Probe::Tile { value: self.background, active: false, level: 4 },
            }
        }
    }

    /// Value at `c`.
    pub fn get(&self, c: Coord) -> f32 {
        self.probe(c).value()
    }

    /// All leaves, in file order (root order, then slot order).
    pub fn leaves(&self) -> impl Iterator<Item = &Leaf> + '_ {
        self.uppers.iter().flat_map(|u| u.children.iter().flat_map(|l| l.children.iter()))
    }

    /// All lower nodes, in file order.
    pub fn lowers(&self) -> impl Iterator<Item = &LowerNode> + '_ {
        self.uppers.iter().flat_map(|u| u.children.iter())
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.lowers().map(|l| l.children.len()).sum()
    }

    /// Active voxels, counting active tiles by the voxels they cover.
    pub fn active_voxel_count(&self) -> u64 {
        let mut n: u64 = self.leaves().map(|l| l.active.count_ones() as u64).sum();
        for u in &self.uppers {
            n += u.value_mask.count_ones() as u64 * (LOWER_SPAN as u64).pow(3);
            for l in &u.children {
                n += l.value_mask.count_ones() as u64 * (LEAF_DIM as u64).pow(3);
            }
        }
        n += self.root_tiles.iter().filter(|t| t.active).count() as u64 * (UPPER_SPAN as u64).pow(3);
        n
    }

    /// Visits every active value: `(min corner, edge length in voxels, value)`;
    /// leaves yield single voxels, tiles their whole region.
    pub fn for_each_active(&self, mut f: impl FnMut(Coord, i32, f32)) {
        for t in self.root_tiles.iter().filter(|t| t.active) {
            f(t.origin, UPPER_SPAN, t.value);
        }
        for u in &self.uppers {
            for s in u.value_mask.iter_ones() {
                f(u.slot_origin(s), LOWER_SPAN, u.values[s]);
            }
            for lo in &u.children {
                for s in lo.value_mask.iter_ones() {
                    f(lo.slot_origin(s), LEAF_DIM, lo.values[s]);
                }
                for leaf in &lo.children {
                    for n in leaf.active.iter_ones() {
                        f(leaf.coord(n), 1, leaf.values[n]);
                    }
                }
            }
        }
    }

    /// Index-space bounding box `(min, max)` (inclusive) of the active
    /// values, or `None` when nothing is active.
    pub fn active_bbox(&self) -> Option<(Coord, Coord)> {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        self.for_each_active(|c, span, _| {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a] + (span - 1));
            }
        });
        (lo[0] <= hi[0]).then_some((lo, hi))
    }

    /// Smallest and largest active value, or `None` when nothing is active.
    pub fn active_value_range(&self) -> Option<(f32, f32)> {
        let mut r: Option<(f32, f32)> = None;
        self.for_each_active(|_, _, v| {
            r = Some(match r {
                None => (v, v),
                Some((a, b)) => (a.min(v), b.max(v)),
            })
        });
        r
    }

    /// Checks the structural invariants listed in the module docs.
    pub fn validate(&self) -> Result<(), String> {
        let sorted = |v: &[Coord]| v.windows(2).all(|w| w[0] < w[1]);
        let uo: Vec<Coord> = self.uppers.iter().map(|u| u.origin).collect();
        let to: Vec<Coord> = self.root_tiles.iter().map(|t| t.origin).collect();
        if !sorted(&uo) || !sorted(&to) {
            return Err("root entries are not in ascending order".into());
        }
        if uo.iter().any(|o| to.binary_search(o).is_ok()) {
            return Err("a root key holds both a tile and a child".into());
        }
        for u in &self.uppers {
            if align(u.origin, UPPER_SPAN) != u.origin {
                return Err(format!("upper node origin {:?} is not aligned", u.origin));
            }
            let slots: Vec<usize> = u.child_mask.iter_ones().collect();
            if slots.len() != u.children.len() {
                return Err(format!("upper node {:?}: child mask and children disagree", u.origin));
            }
            for (s, lo) in slots.iter().zip(&u.children) {
                if u.slot_origin(*s) != lo.origin {
                    return Err(format!("lower node {:?} is not in slot {s}", lo.origin));
                }
                if u.value_mask.get(*s) {
                    return Err(format!("slot {s} of {:?} has a child and an active tile", u.origin));
                }
                let ls: Vec<usize> = lo.child_mask.iter_ones().collect();
                if ls.len() != lo.children.len() {
                    return Err(format!("lower node {:?}: child mask and children disagree", lo.origin));
                }
                for (t, leaf) in ls.iter().zip(&lo.children) {
                    if lo.slot_origin(*t) != leaf.origin {
                        return Err(format!("leaf {:?} is not in slot {t}", leaf.origin));
                    }
                    if lo.value_mask.get(*t) {
                        return Err(format!("slot {t} of {:?} has a child and an active tile", lo.origin));
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_match_openvdb() {
        assert_eq!(leaf_offset([1, 2, 3]), (1 << 6) | (2 << 3) | 3);
        assert_eq!(leaf_offset([-1, -1, -1]), 511);
        assert_eq!(lower_slot([8, 16, 24]), (1 << 8) | (2 << 4) | 3);
        assert_eq!(upper_slot([128, 0, -128]), (1 << 10) | 31);
        assert_eq!(align([-1, 4095, 4096], UPPER_SPAN), [-4096, 0, 4096]);
    }

    #[test]
    fn mask_rank_and_iteration() {
        let mut m = BitMask::<8>::new();
        for n in [0, 5, 63, 64, 200, 511] {
            m.set(n, true);
        }
        assert_eq!(m.iter_ones().collect::<Vec<_>>(), vec![0, 5, 63, 64, 200, 511]);
        assert_eq!(m.rank(64), 3);
        assert_eq!(m.rank(201), 5);
        assert_eq!(m.count_ones(), 6);
    }

    #[test]
    fn assemble_and_probe() {
        let mut leaf = Leaf::filled([-8, 0, 128], 1.0);
        leaf.values[leaf_offset([-3, 2, 129])] = 0.25;
        leaf.active.set(leaf_offset([-3, 2, 129]), true);
        let lo = LowerNode::from_parts([-128, 0, 128], Box::new([-1.0; LOWER_SLOTS]), BitMask::new(), vec![leaf]);
        let tree = Tree::from_lowers(1.0, vec![lo], &[([0, 0, 0], -1.0, false)]);
        tree.validate().unwrap();
        assert_eq!(tree.probe([-3, 2, 129]), Probe::Voxel { value: 0.25, active: true });
        assert_eq!(tree.get([-4, 2, 129]), 1.0);
        assert_eq!(tree.probe([-100, 5, 200]), Probe::Tile { value: -1.0, active: false, level: 1 });
        assert_eq!(tree.probe([5, 5, 5]), Probe::Tile { value: -1.0, active: false, level: 2 });
        assert_eq!(tree.probe([5000, 5, 5]).value(), 1.0);
        assert_eq!(tree.active_voxel_count(), 1);
        assert_eq!(tree.active_bbox(), Some(([-3, 2, 129], [-3, 2, 129])));
        assert_eq!(tree.uppers.len(), 2);

        let mut t2 = tree.clone();
        t2.set_voxel([5, 5, 5], -0.5, true);
        t2.set_voxel([9000, -3, 2], 0.5, true);
        t2.validate().unwrap();
        assert_eq!(t2.probe([5, 5, 5]), Probe::Voxel { value: -0.5, active: true });
        assert_eq!(t2.probe([5, 5, 6]), Probe::Voxel { value: -1.0, active: false });
        assert_eq!(t2.get([9000, -3, 2]), 0.5);
        assert_eq!(t2.active_voxel_count(), 3);
        let t3 = Tree::from_leaves(0.0, t2.leaves().cloned().collect());
        t3.validate().unwrap();
        assert_eq!(t3.active_voxel_count(), 3);
    }
}
