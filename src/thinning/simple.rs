//! **Simple points.** A voxel `p` of `X` is simple when deleting it changes
//! no topology. [`is_simple`] uses the local characterisation of Bertrand &
//! Malandain (1994, "A new characterization of three-dimensional simple
//! points", Pattern Recognition Letters 15): `p` is simple iff `T26 = 1` and
//! `T̄6 = 1`, where `T26` is the number of 26-components of `X ∩ N26*(p)` and
//! `T̄6` the number of 6-components of `X̄ ∩ N18*(p)` (connectivity inside
//! `N18*(p)`) that contain a 6-neighbour of `p`. Both are counted by
//! bit-parallel flood fill on the 27-bit neighbourhood mask (a handful of
//! shift/mask rounds; no table, no allocation).

// 27-bit neighbourhood masks: bit (dx+1)*9 + (dy+1)*3 + (dz+1).
/// All 27 bits.
pub(super) const FULL27: u32 = (1 << 27) - 1;
/// The centre voxel.
pub(super) const CENTRE: u32 = 1 << 13;

/// Positions whose base-3 digit at `stride` (1: z, 3: y, 9: x) equals `v`.
const fn digit_mask(stride: u32, v: u32) -> u32 {
    let mut m = 0;
    let mut i = 0;
    while i < 27 {
        if (i / stride) % 3 == v {
            m |= 1 << i;
        }
        i += 1;
    }
    m
}

const Z_LO: u32 = digit_mask(1, 0);
const Z_HI: u32 = digit_mask(1, 2);
const Y_LO: u32 = digit_mask(3, 0);
const Y_HI: u32 = digit_mask(3, 2);
const X_LO: u32 = digit_mask(9, 0);
const X_HI: u32 = digit_mask(9, 2);

/// The six face neighbours.
pub(super) const N6: u32 = (1 << 4) | (1 << 10) | (1 << 12) | (1 << 14) | (1 << 16) | (1 << 22);

/// The eight corner neighbours.
const CORNERS: u32 = (1 << 0) | (1 << 2) | (1 << 6) | (1 << 8) | (1 << 18) | (1 << 20) | (1 << 24) | (1 << 26);

/// `N18*(p)`: faces and edges.
pub(super) const N18_STAR: u32 = FULL27 & !CORNERS & !CENTRE;

/// `N26*(p)`.
pub(super) const N26_STAR: u32 = FULL27 & !CENTRE;

/// `m` grown by one step of 26-adjacency inside the 3×3×3 cube (separable:
/// z, then y, then x).
#[inline(always)]
pub(super) fn dilate26(m: u32) -> u32 {
    let m = m | ((m & !Z_HI) << 1) | ((m & !Z_LO) >> 1);
    let m = m | ((m & !Y_HI) << 3) | ((m & !Y_LO) >> 3);
    m | ((m & !X_HI) << 9) | ((m & !X_LO) >> 9)
}

/// `m` grown by one step of 6-adjacency inside the 3×3×3 cube.
#[inline(always)]
pub(super) fn dilate6(m: u32) -> u32 {
    m | ((m & !Z_HI) << 1) | ((m & !Z_LO) >> 1) | ((m & !Y_HI) << 3) | ((m & !Y_LO) >> 3) | ((m & !X_HI) << 9) | ((m & !X_LO) >> 9)
}

/// The component of `set` containing `seed` (a subset of `set`).
#[inline(always)]
fn grow(seed: u32, set: u32, dilate: fn(u32) -> u32) -> u32 {
    let mut c = seed;
    loop {
        let n = dilate(c) & set;
        if n == c {
            return c;
        }
        c = n;
    }
}

/// Number of components of `set` (under `dilate`) that meet `seeds`.
#[inline]
fn count_components(set: u32, seeds: u32, dilate: fn(u32) -> u32) -> u32 {
    let mut left = seeds & set;
    let mut n = 0;
    while left != 0 {
        let c = grow(left & left.wrapping_neg(), set, dilate);
        left &= !c;
        n += 1;
    }
    n
}

/// The topological numbers `(T26, T̄6)` of the centre of a 27-bit
/// neighbourhood (bit `(dx+1)*9 + (dy+1)*3 + (dz+1)`, centre bit ignored):
/// `T26` = 26-components of `X ∩ N26*`, `T̄6` = 6-components of `X̄ ∩ N18*`
/// (connectivity inside `N18*`) that contain a face neighbour.
pub fn topological_numbers(neighbourhood: u32) -> (u32, u32) {
    let x = neighbourhood & N26_STAR;
    let y = !neighbourhood & N18_STAR;
    (count_components(x, x, dilate26), count_components(y, N6, dilate6))
}

/// Whether the centre of a 27-bit neighbourhood (bit index
/// `(dx+1)*9 + (dy+1)*3 + (dz+1)`, centre bit 13 ignored) is a simple point
/// for (26, 6) topology: `T26 = 1` and `T̄6 = 1`.
#[inline]
pub fn is_simple(neighbourhood: u32) -> bool {
    // T̄6 first: it rejects interior points (no face neighbour outside) at once.
    let y = !neighbourhood & N18_STAR;
    let six = y & N6;
    if six == 0 {
        return false;
    }
    let c = grow(six & six.wrapping_neg(), y, dilate6);
    if six & !c != 0 {
        return false;
    }
    let x = neighbourhood & N26_STAR;
    if x == 0 {
        return false;
    }
    grow(x & x.wrapping_neg(), x, dilate26) == x
}

/// Whether the centre of a neighbourhood ends a branch: one 26-neighbour,
/// or two that touch each other (a curve's end turning a corner).
#[inline]
pub(super) fn is_branch_end(neighbourhood: u32) -> bool {
    let n = neighbourhood & N26_STAR;
    n.count_ones() == 1 || (n.count_ones() == 2 && grow(n & n.wrapping_neg(), n, dilate26) == n)
}

/// Whether the centre of a neighbourhood is a curve end point: exactly one
/// 26-neighbour in `X`.
#[inline]
pub fn is_end_point(neighbourhood: u32) -> bool {
    (neighbourhood & N26_STAR).count_ones() == 1
}
