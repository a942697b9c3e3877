//! The thinning's bits in 16³ pages allocated on demand ([`Grid`]), the
//! only code of thinning that uses `unsafe`.
//!
//! The bits (in `X`, anchor, queued, frozen) live in pages of
//! 16³ voxels allocated on demand over the domain's bounding box padded by
//! one voxel: a page wholly inside the domain and free of anchors starts
//! unallocated, as a *full* page, and a page found empty after a round of
//! tiles is freed. Within a page only `X` is always there (512 bytes); the
//! other layers are allocated when a bit of them is set and freed when
//! found empty, and the anchor layer goes once the first phase is done. So
//! the bits cost about 1 KiB per page near the thinning front and per page
//! the result still crosses, not four bits per box voxel (a 256³ ball
//! peaks at under half of the pages it covers; tested).
//! Heaps hold 8-byte keys `(ordered df bits << 32) | index in the tile`,
//! in practice about the size of the front; the page directory is 9 bytes
//! per 16³ of the box. `df` is called once each time a voxel is queued.
//!
//! # Safety
//!
//! Pages and their layers are boxes reached through `AtomicPtr` slots, and
//! every `unsafe` block here relies on three rules:
//!
//! 1. **Publication.** A box is made with `Box::into_raw` and published
//!    into its empty slot by one compare-and-swap (`AcqRel`); readers load
//!    the slot with `Acquire`, so they see the box initialised. A thread
//!    that loses the race frees its own box, which no one else has seen.
//! 2. **Lifetime.** A published box is taken out of its slot and freed only
//!    through `&mut self` (`trim`, `free_empty`, `drop_layer`, `Drop`), so
//!    every shared reference handed out through `&self` (`page`, `live`,
//!    `layer`, `live_layer`) is gone by then.
//! 3. **Ownership.** A box is freed once: after its slot is set to null, or
//!    when the grid or page is dropped.

use std::sync::atomic::Ordering::{AcqRel, Acquire, Relaxed};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize};

use crate::tree::{BitMask, Coord, LEAF_DIM};

use super::schedule::TILE;
use super::simple::FULL27;

#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Layer {
    X = 0,
    Anchor = 1,
    Queued = 2,
    Frozen = 3,
}

/// Edge of a bit page, voxels (a multiple of the 8³ blocks of a
/// [`crate::voxelset::VoxelSet`], so a block lies in one page).
pub(super) const PAGE: usize = 16;

/// Words of one layer of a page.
const PAGE_WORDS: usize = PAGE * PAGE * PAGE / 64;

/// Bits per coordinate in a packed voxel index (see [`Grid::index`]).
pub(super) const AXIS_BITS: u32 = 21;
pub(super) const AXIS_MASK: usize = (1 << AXIS_BITS) - 1;
/// Packed-index steps of one voxel along x and y.
pub(super) const SX: usize = 1 << (2 * AXIS_BITS);
pub(super) const SY: usize = 1 << AXIS_BITS;

/// One layer of a 16³ page: bit `(lx·16 + ly)·16 + lz`, so a z row is 16
/// consecutive bits, never split across words.
pub(super) type Bits = [AtomicU64; PAGE_WORDS];

/// Bytes of a page's `X` layer and layer table, and of each other layer.
pub(super) const PAGE_BYTES: usize = std::mem::size_of::<Page>();
pub(super) const LAYER_BYTES: usize = std::mem::size_of::<Bits>();

/// One 16³ page: its `X` bits, and the other layers (anchor, queued,
/// frozen), each allocated only once a bit of it is set. Most pages use
/// one other layer at a time: anchors behind the front, queued voxels on
/// it, frozen ones in the second phase.
pub(super) struct Page {
    pub(super) x: Bits,
    pub(super) layers: [AtomicPtr<Bits>; 3],
}

impl Page {
    /// A page with no bits set, or with all of `X` set.
    pub(super) fn new(full: bool) -> Box<Page> {
        let fill = if full { u64::MAX } else { 0 };
        Box::new(Page { x: std::array::from_fn(|_| AtomicU64::new(fill)), layers: std::array::from_fn(|_| AtomicPtr::new(std::ptr::null_mut())) })
    }

    /// Layer `l`, when it has been allocated (`X` always is).
    #[inline]
    pub(super) fn layer(&self, l: Layer) -> Option<&Bits> {
        if l == Layer::X {
            return Some(&self.x);
        }
        let ptr = self.layers[l as usize - 1].load(Acquire);
        // SAFETY: rules 1 and 2 (module docs): published, and freed only
        // through `&mut self`.
        (!ptr.is_null()).then(|| unsafe { &*ptr })
    }

    /// Layer `l`, allocated (zeroed) if it was not; the bytes allocated.
    pub(super) fn live_layer(&self, l: Layer) -> (&Bits, usize) {
        if let Some(bits) = self.layer(l) {
            return (bits, 0);
        }
        let new = Box::into_raw(Box::new(std::array::from_fn::<AtomicU64, PAGE_WORDS, _>(|_| AtomicU64::new(0))));
        match self.layers[l as usize - 1].compare_exchange(std::ptr::null_mut(), new, AcqRel, Acquire) {
            // SAFETY: rule 1: just published by this thread.
            Ok(_) => (unsafe { &*new }, LAYER_BYTES),
            Err(current) => {
                // SAFETY: rule 1: `new` was never published; `current` was,
                // by the thread that won.
                drop(unsafe { Box::from_raw(new) });
                (unsafe { &*current }, 0)
            }
        }
    }

    /// Frees the layers other than `X` that hold no bit, and layer `drop`
    /// whatever it holds; returns the bytes freed and whether the page is
    /// now empty.
    fn trim(&mut self, drop_layer: Option<Layer>) -> (usize, bool) {
        let mut freed = 0;
        for (j, slot) in self.layers.iter_mut().enumerate() {
            let ptr = *slot.get_mut();
            if ptr.is_null() {
                continue;
            }
            // SAFETY: rule 2: `&mut self`, no borrow of the layer is alive.
            let zero = unsafe { (*ptr).iter().all(|w| w.load(Relaxed) == 0) };
            if zero || drop_layer.is_some_and(|l| l as usize == j + 1) {
                *slot.get_mut() = std::ptr::null_mut();
                // SAFETY: rule 3: unpublished above.
                drop(unsafe { Box::from_raw(ptr) });
                freed += LAYER_BYTES;
            }
        }
        let empty = self.x.iter_mut().all(|w| *w.get_mut() == 0) && self.layers.iter_mut().all(|s| s.get_mut().is_null());
        (freed, empty)
    }
}

impl Drop for Page {
    fn drop(&mut self) {
        for slot in &mut self.layers {
            let ptr = *slot.get_mut();
            if !ptr.is_null() {
                // SAFETY: rule 3: the page is dropped.
                drop(unsafe { Box::from_raw(ptr) });
            }
        }
    }
}

/// The thinning's bits, in 16³ pages allocated on demand: a page not
/// allocated is either empty or *full* (all of it in `X`, no anchor, nothing
/// queued or frozen), so the interior of the domain ahead of the thinning
/// front, and everything behind it but the medial axis, takes no memory
/// (pages found empty are freed after each round of tiles). Words are
/// atomics so that tiles can be thinned in parallel ([`Grid::run`]); bit
/// accesses are `Relaxed`, the tile schedule alone orders the writes that
/// matter; a page is published with a compare-and-swap and freed only
/// through `&mut self`.
pub(super) struct Grid {
    /// Low corner of the page lattice: packed indices are relative to it.
    pub(super) base: Coord,
    /// The tile lattice's low corner (the domain's box, padded by one),
    /// relative to `base` (0..16 along each axis).
    pub(super) tile_shift: [usize; 3],
    /// Pages along x, y, z.
    pages_n: [usize; 3],
    /// Tiles along x, y, z.
    pub(super) tiles: [usize; 3],
    /// Width of the distance buckets (units of `df`).
    pub(super) step: f32,
    /// The domain's box the grid was made for.
    pub(super) domain_box: (Coord, Coord),
    /// Packed-index offsets of the 27 neighbourhood positions (centre
    /// included).
    pub(super) offsets: [isize; 27],
    pub(super) pages: Vec<AtomicPtr<Page>>,
    /// Whether a page not allocated is full rather than empty.
    pub(super) full: Vec<AtomicBool>,
    pub(super) allocated: AtomicUsize,
    pub(super) peak: AtomicUsize,
    /// Bytes of the pages and layers allocated, and their most at once.
    pub(super) bytes: AtomicUsize,
    pub(super) peak_bytes: AtomicUsize,
}

impl Drop for Grid {
    fn drop(&mut self) {
        for p in &mut self.pages {
            let ptr = *p.get_mut();
            if !ptr.is_null() {
                // SAFETY: rule 3: the grid is dropped.
                drop(unsafe { Box::from_raw(ptr) });
            }
        }
    }
}

impl Grid {
    /// An empty grid for a domain inside `lo..=hi`.
    pub(super) fn new(lo: Coord, hi: Coord, step: f32) -> Self {
        let tile_lo = lo.map(|v| v - 1);
        let base = tile_lo.map(|v| v.div_euclid(PAGE as i32) * PAGE as i32);
        // Extents from `base` to the padded box's high side, inclusive.
        let n = [0, 1, 2].map(|a| (hi[a] as i64 + 2 - base[a] as i64) as usize);
        assert!(n.iter().all(|&v| v < 1 << AXIS_BITS), "thinning box {n:?} is 2^{AXIS_BITS} voxels wide or more");
        let pages_n = n.map(|v| v.div_ceil(PAGE));
        let npages = pages_n.iter().product::<usize>();
        let mut offsets = [0isize; 27];
        for (j, o) in offsets.iter_mut().enumerate() {
            let (a, b, c) = (j as isize / 9 - 1, (j as isize / 3) % 3 - 1, j as isize % 3 - 1);
            *o = a * SX as isize + b * SY as isize + c;
        }
        Grid {
            base,
            tile_shift: [0, 1, 2].map(|a| (tile_lo[a] - base[a]) as usize),
            pages_n,
            tiles: [0, 1, 2].map(|a| (hi[a] as i64 + 2 - tile_lo[a] as i64) as usize).map(|v| v.div_ceil(TILE)),
            step,
            domain_box: (lo, hi),
            offsets,
            pages: (0..npages).map(|_| AtomicPtr::new(std::ptr::null_mut())).collect(),
            full: (0..npages).map(|_| AtomicBool::new(false)).collect(),
            allocated: AtomicUsize::new(0),
            peak: AtomicUsize::new(0),
            bytes: AtomicUsize::new(0),
            peak_bytes: AtomicUsize::new(0),
        }
    }

    /// Packed index of `c`: its offsets from `base` in three 21-bit fields
    /// (x highest). Every voxel used has a neighbour on each side inside
    /// the lattice, so adding a neighbour offset never carries between
    /// fields.
    #[inline]
    pub(super) fn index(&self, c: Coord) -> usize {
        let d = [0, 1, 2].map(|a| (c[a] - self.base[a]) as usize);
        debug_assert!(d.iter().all(|&v| v <= AXIS_MASK), "voxel {c:?} outside the thinning box");
        d[0] * SX + d[1] * SY + d[2]
    }

    #[inline]
    pub(super) fn coord(&self, i: usize) -> Coord {
        let (x, y, z) = (i >> (2 * AXIS_BITS), (i >> AXIS_BITS) & AXIS_MASK, i & AXIS_MASK);
        [self.base[0] + x as i32, self.base[1] + y as i32, self.base[2] + z as i32]
    }

    /// The page holding packed index `i`, and the bit's place in it.
    #[inline]
    fn page_of(&self, i: usize) -> (usize, usize) {
        let (x, y, z) = (i >> (2 * AXIS_BITS), (i >> AXIS_BITS) & AXIS_MASK, i & AXIS_MASK);
        let p = ((x / PAGE) * self.pages_n[1] + y / PAGE) * self.pages_n[2] + z / PAGE;
        (p, ((x % PAGE) * PAGE + y % PAGE) * PAGE + z % PAGE)
    }

    /// Page `p`, when allocated.
    #[inline]
    pub(super) fn page(&self, p: usize) -> Option<&Page> {
        let ptr = self.pages[p].load(Acquire);
        // SAFETY: rules 1 and 2: published, and freed only through
        // `&mut self`.
        (!ptr.is_null()).then(|| unsafe { &*ptr })
    }

    /// Page `p`, allocated (empty or full, as it stood) if it was not.
    pub(super) fn live(&self, p: usize) -> &Page {
        if let Some(page) = self.page(p) {
            return page;
        }
        let new = Box::into_raw(Page::new(self.full[p].load(Relaxed)));
        match self.pages[p].compare_exchange(std::ptr::null_mut(), new, AcqRel, Acquire) {
            Ok(_) => {
                let n = self.allocated.fetch_add(1, Relaxed) + 1;
                self.peak.fetch_max(n, Relaxed);
                self.count_bytes(PAGE_BYTES);
                // SAFETY: rule 1: just published by this thread.
                unsafe { &*new }
            }
            Err(current) => {
                // SAFETY: rule 1: `new` was never published.
                drop(unsafe { Box::from_raw(new) });
                // SAFETY: rule 1: published by the thread that won.
                unsafe { &*current }
            }
        }
    }

    /// Counts `n` bytes more allocated.
    #[inline]
    pub(super) fn count_bytes(&self, n: usize) {
        if n > 0 {
            let b = self.bytes.fetch_add(n, Relaxed) + n;
            self.peak_bytes.fetch_max(b, Relaxed);
        }
    }

    /// Layer `l` of page `p`, allocated if it was not.
    #[inline]
    pub(super) fn live_layer(&self, l: Layer, p: usize) -> &Bits {
        let (bits, n) = self.live(p).live_layer(l);
        self.count_bytes(n);
        bits
    }

    /// Word `w` of layer `l` of page `p`.
    #[inline]
    pub(super) fn word(&self, l: Layer, p: usize, w: usize) -> u64 {
        match self.page(p) {
            Some(page) => page.layer(l).map_or(0, |bits| bits[w].load(Relaxed)),
            None if l == Layer::X && self.full[p].load(Relaxed) => u64::MAX,
            None => 0,
        }
    }

    #[inline]
    pub(super) fn get(&self, l: Layer, i: usize) -> bool {
        let (p, b) = self.page_of(i);
        self.word(l, p, b / 64) >> (b % 64) & 1 == 1
    }

    #[inline]
    pub(super) fn set(&self, l: Layer, i: usize, on: bool) {
        let (p, b) = self.page_of(i);
        let bits = match self.page(p).map(|page| page.layer(l)) {
            Some(Some(bits)) => bits,
            // An unallocated layer reads zeros (or all ones in the `X` of a
            // full page).
            Some(None) if !on => return,
            None if (l == Layer::X && self.full[p].load(Relaxed)) == on => return,
            _ => self.live_layer(l, p),
        };
        let w = &bits[b / 64];
        if on {
            w.fetch_or(1 << (b % 64), Relaxed);
        } else {
            w.fetch_and(!(1 << (b % 64)), Relaxed);
        }
    }

    /// The pages that may hold voxels of `X` (allocated, or full), ascending:
    /// a scan of the page directory, 9 bytes per page of the box.
    pub(super) fn pages_with_x(&self) -> Vec<usize> {
        (0..self.pages.len()).filter(|&p| self.page(p).is_some() || self.full[p].load(Relaxed)).collect()
    }

    /// The packed indices of the voxels of `X` in page `p`, ascending by
    /// bit (the page's x-major order), into `out` (cleared first).
    pub(super) fn x_in_page(&self, p: usize, out: &mut Vec<usize>) {
        out.clear();
        let [_, n1, n2] = self.pages_n;
        let at = [p / (n1 * n2), p / n2 % n1, p % n2].map(|v| v * PAGE);
        let origin = at[0] * SX + at[1] * SY + at[2];
        for w in 0..PAGE_WORDS {
            let mut bits = self.word(Layer::X, p, w);
            while bits != 0 {
                let b = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let (x, y, z) = (b / (PAGE * PAGE), b / PAGE % PAGE, b % PAGE);
                out.push(origin + x * SX + y * SY + z);
            }
        }
    }

    /// The page and first bit of 8³ block `o` (a block lies in one page).
    #[inline]
    pub(super) fn block_place(&self, o: Coord) -> (usize, usize) {
        self.page_of(self.index(o))
    }

    /// Sets the voxels of block `o` given by `b`; returns how many.
    pub(super) fn load_block(&self, l: Layer, o: Coord, b: &BitMask<8>) -> u32 {
        let (p, b0) = self.block_place(o);
        let bits = self.live_layer(l, p);
        let mut n = 0;
        for (lx, &word) in b.words.iter().enumerate() {
            for ly in 0..8 {
                let byte = (word >> (ly * 8)) & 0xFF;
                if byte != 0 {
                    let bit = b0 + (lx * PAGE + ly) * PAGE;
                    bits[bit / 64].fetch_or(byte << (bit % 64), Relaxed);
                    n += byte.count_ones();
                }
            }
        }
        n
    }

    /// The `X` bits of block `o`, restricted to `b`.
    pub(super) fn read_block(&self, o: Coord, b: &BitMask<8>) -> BitMask<8> {
        let (p, b0) = self.block_place(o);
        let mut m = BitMask::<8>::new();
        for (lx, &word) in b.words.iter().enumerate() {
            for ly in 0..8 {
                let byte = (word >> (ly * 8)) & 0xFF;
                if byte != 0 {
                    let bit = b0 + (lx * PAGE + ly) * PAGE;
                    let v = self.word(Layer::X, p, bit / 64) >> (bit % 64);
                    m.words[lx] |= (v & byte) << (ly * 8);
                }
            }
        }
        m
    }

    /// Layer `l`'s bits at `i - 1, i, i + 1` as bits 0, 1, 2.
    #[inline(always)]
    fn row3(&self, l: Layer, i: usize) -> u32 {
        let z = i % PAGE;
        if z != 0 && z != PAGE - 1 {
            let (p, b) = self.page_of(i);
            (self.word(l, p, b / 64) >> (b % 64 - 1)) as u32 & 7
        } else {
            self.get(l, i - 1) as u32 | (self.get(l, i) as u32) << 1 | (self.get(l, i + 1) as u32) << 2
        }
    }

    /// The 27-bit neighbourhood of voxel `i` in `X`.
    #[inline]
    pub(super) fn neighbourhood(&self, i: usize) -> u32 {
        self.layer_neighbourhood(Layer::X, i)
    }

    /// The 27-bit neighbourhood of voxel `i` in layer `l` (bit
    /// `(dx+1)*9 + (dy+1)*3 + (dz+1)`, as [`super::simple`] reads it).
    #[inline]
    pub(super) fn layer_neighbourhood(&self, l: Layer, i: usize) -> u32 {
        let inner = |v: usize| !v.is_multiple_of(PAGE) && v % PAGE != PAGE - 1;
        if inner(i >> (2 * AXIS_BITS)) && inner(i >> AXIS_BITS) && inner(i) {
            // All 27 voxels in one page.
            let (p, b) = self.page_of(i);
            let Some(page) = self.page(p) else {
                return if l == Layer::X && self.full[p].load(Relaxed) { FULL27 } else { 0 };
            };
            let Some(bits) = page.layer(l) else { return 0 };
            let mut m = 0;
            for a in 0..3 {
                for c in 0..3 {
                    let bit = b + a * PAGE * PAGE + c * PAGE - PAGE * PAGE - PAGE - 1;
                    m |= ((bits[bit / 64].load(Relaxed) >> (bit % 64)) as u32 & 7) << (a * 9 + c * 3);
                }
            }
            return m;
        }
        let base = i - SX - SY;
        let mut m = 0;
        for a in 0..3 {
            for b in 0..3 {
                m |= self.row3(l, base + a * SX + b * SY) << (a * 9 + b * 3);
            }
        }
        m
    }

    /// Whether voxel `i` (in `X`) has a face neighbour outside `X`.
    #[inline]
    pub(super) fn is_border(&self, i: usize) -> bool {
        self.row3(Layer::X, i) != 7 || !self.get(Layer::X, i - SY) || !self.get(Layer::X, i + SY) || !self.get(Layer::X, i - SX) || !self.get(Layer::X, i + SX)
    }
}

impl Grid {
    /// Frees the layers of page `p` that hold no bit (and layer `drop`, if
    /// given), and the page itself once it holds none.
    fn trim(&mut self, p: usize, drop_layer: Option<Layer>) {
        let ptr = *self.pages[p].get_mut();
        if ptr.is_null() {
            return;
        }
        // SAFETY: rule 2: `&mut self`, no page borrow is alive.
        let (mut freed, empty) = unsafe { (*ptr).trim(drop_layer) };
        if empty {
            *self.pages[p].get_mut() = std::ptr::null_mut();
            *self.full[p].get_mut() = false;
            *self.allocated.get_mut() -= 1;
            freed += PAGE_BYTES;
            // SAFETY: rule 3: unpublished above.
            drop(unsafe { Box::from_raw(ptr) });
        }
        *self.bytes.get_mut() -= freed;
    }

    /// [`Grid::trim`]s the pages that overlap tiles `ts`.
    pub(super) fn free_empty(&mut self, ts: &[usize]) {
        for &t in ts {
            let (tz, r) = (t % self.tiles[2], t / self.tiles[2]);
            let (ty, tx) = (r % self.tiles[1], r / self.tiles[1]);
            let range = |tc: usize, a: usize| {
                let lo = tc * TILE + self.tile_shift[a];
                (lo / PAGE)..((lo + TILE - 1) / PAGE + 1).min(self.pages_n[a])
            };
            let (rx, ry, rz) = (range(tx, 0), range(ty, 1), range(tz, 2));
            for px in rx {
                for py in ry.clone() {
                    for pz in rz.clone() {
                        self.trim((px * self.pages_n[1] + py) * self.pages_n[2] + pz, None);
                    }
                }
            }
        }
    }

    /// Frees layer `l` of every page (and the pages left empty).
    pub(super) fn drop_layer(&mut self, l: Layer) {
        debug_assert!(l != Layer::X);
        for p in 0..self.pages.len() {
            self.trim(p, Some(l));
        }
    }
}

/// The layers by number.
pub(super) const LAYERS: [Layer; 4] = [Layer::X, Layer::Anchor, Layer::Queued, Layer::Frozen];

// Block layout sanity: the loader relies on 8-voxel z rows, and a block
// must lie in one page and a page row in one word.
const _: () = assert!(LEAF_DIM == 8 && PAGE.is_multiple_of(LEAF_DIM as usize) && 64 % PAGE == 0 && TILE.is_multiple_of(PAGE));
