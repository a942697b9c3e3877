//! Repairs of a medial zone: voxels of Ω added to the union of kernel balls
//! so that the zone has Ω's topology, as our Betti numbers count it and as
//! OpenVDB's mesher (Blender, Houdini) sees it. Nothing is ever removed.
//!
//! In order:
//! 1. **Cavities.** A bounded component of the zone's complement lying
//!    wholly inside Ω is not one of Ω's cavities (those hold voxels outside
//!    Ω): it is filled.
//! 2. **Tunnels.** Where the zone's Betti numbers still differ from Ω's (the
//!    balls closed a loop Ω does not have, or missed a shallow bridge), a
//!    band `B` of Ω around the zone is thinned homotopically, anchored at
//!    the zone, deleting the voxels farthest from the zone first. The result
//!    `S` has `zone ⊆ S ⊆ B` and `S ≃ B`; `S ∖ zone` are thin patches across
//!    the spurious loops. The band is the zone grown by [`TUNNEL_REACH`]
//!    voxels within Ω; when `B` itself lacks Ω's Betti numbers (a hole wider
//!    than the band) the next reach is tried, and finally `B = Ω`, where
//!    `S ≃ Ω` always holds (the zone contains the medial axis, whose
//!    inclusion in Ω is a homotopy equivalence, so the zone only ever has
//!    extra classes, and the thinning removes exactly those).
//! 3. **Joints.** In a critical cell (zone voxels touching only at an edge
//!    or a corner, where the mesher may separate them:
//!    [`topology::is_critical`]) a voxel of Ω is added, one that is a simple
//!    point (so the Betti numbers stay) and, where one exists, one that
//!    leaves the cell uncritical at once; critical cells around the
//!    additions are visited next, until none is left or none can be fixed
//!    with voxels of Ω (then counted as left). The zone is then
//!    well-composed as the mesher needs it.
//!
//! Each step costs nothing when it has nothing to do beyond its check: the
//! cavity search and the Betti numbers (which the zone's report needs
//! anyway), and one scan for critical cells.

use std::collections::BTreeMap;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::thinning::{self, Protect, ThinOptions};
use crate::topology::{self, Betti, Z0, Z7};
use crate::tree::{BitMask, Coord, LEAF_DIM};
use crate::voxelset::VoxelSet;

/// Reaches (voxels) of the bands the tunnel repair thins, in order; after
/// the last, all of Ω.
pub const TUNNEL_REACH: [u32; 2] = [2, 6];

/// What the repairs of one zone added.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Repairs {
    /// Cavities filled.
    pub cavities: u64,
    /// Voxels they held.
    pub cavity_voxels: u64,
    /// Tunnels closed (b1 before the tunnel repair minus b1 after).
    pub tunnels: u64,
    /// Voxels the tunnel repair added.
    pub tunnel_voxels: u64,
    /// Reach of the band that gave Ω's Betti numbers (voxels; 0: no tunnel
    /// repair ran; `u32::MAX`: the whole of Ω).
    pub tunnel_reach: u32,
    /// Critical cells fixed (joints), counted as they were fixed.
    pub joints: u64,
    /// Voxels the joint repair added.
    pub joint_voxels: u64,
    /// Critical cells left that no voxel of Ω could fix.
    pub joints_left: u64,
    /// Wall time of the tunnel repair, seconds (0 when the Betti numbers
    /// already matched).
    pub tunnel_seconds: f64,
    /// Wall time of the joint repair, seconds.
    pub joint_seconds: f64,
    /// Wall time of all repairs, seconds (their checks included: the
    /// cavity search and the Betti numbers).
    pub seconds: f64,
}

impl Repairs {
    /// Voxels added in all.
    pub fn voxels(&self) -> u64 {
        self.cavity_voxels + self.tunnel_voxels + self.joint_voxels
    }
}

/// `axis` (a subset of `domain`) with the voxels of `domain` its joint
/// repair adds: the core every zone of a family contains ([`repair`]), so
/// that what makes a thin axis well-composed is the same for every γ and
/// the zones stay nested.
pub fn joined_axis(axis: &VoxelSet, domain: &VoxelSet) -> VoxelSet {
    let mut out = axis.clone();
    fix_joints(&mut out, domain, None);
    out
}

/// The zone `set` repaired in place (see the module docs) against the
/// domain `domain` of Betti numbers `domain_betti`, after `core` (the
/// medial axis with its joints, [`joined_axis`]) is added to it. Returns
/// what was done (the core's voxels count as joint voxels), the voxels
/// added (ascending) and the zone's Betti numbers afterwards. The tunnel
/// repair's thinning orders its deletions globally only within shards of
/// edge `shard_size`, when given ([`crate::thinning::ThinOptions::shard`]).
pub fn repair(set: &mut VoxelSet, domain: &VoxelSet, domain_betti: Betti, core: &VoxelSet, shard_size: Option<u32>) -> (Repairs, Vec<Coord>, Betti) {
    let t0 = Instant::now();
    let mut r = Repairs::default();
    let mut added = core.difference(set);
    r.joint_voxels = added.len();
    for (o, b) in added.blocks() {
        set.insert_block(o, b);
    }

    for cavity in topology::cavity_sets(set) {
        if cavity.difference(domain).is_empty() {
            r.cavities += 1;
            r.cavity_voxels += cavity.len();
            for (o, b) in cavity.blocks() {
                set.insert_block(o, b);
                added.insert_block(o, b);
            }
        }
    }

    let mut betti = topology::betti(set);
    if betti != domain_betti {
        let t = Instant::now();
        let before = betti;
        let (closed, reach) = close_tunnels(set, domain, domain_betti, shard_size);
        let new = closed.difference(set);
        r.tunnel_voxels = new.len();
        r.tunnel_reach = reach;
        for (o, b) in new.blocks() {
            added.insert_block(o, b);
        }
        *set = closed;
        betti = topology::betti(set);
        r.tunnels = before.b1.saturating_sub(betti.b1);
        r.tunnel_seconds = t.elapsed().as_secs_f64();
    }

    let t = Instant::now();
    let mut joint_voxels = Vec::new();
    let (joints, left) = fix_joints(set, domain, Some(&mut joint_voxels));
    r.joint_seconds = t.elapsed().as_secs_f64();
    r.joints = joints;
    r.joint_voxels += joint_voxels.len() as u64;
    r.joints_left = left;
    for c in joint_voxels {
        added.insert(c);
    }
    r.seconds = t0.elapsed().as_secs_f64();
    (r, added.iter().collect(), betti)
}

/// The zone `set` with patches of Ω across its extra loops: the thinning of
/// a band of Ω around it (see the module docs). Returns the result and the
/// reach of the band used.
fn close_tunnels(set: &VoxelSet, domain: &VoxelSet, domain_betti: Betti, shard_size: Option<u32>) -> (VoxelSet, u32) {
    // Layers of Ω around the zone: layers[k] holds the voxels first reached
    // by the (k + 1)-th growth (26-neighbours within Ω).
    let mut band = set.clone();
    let mut layers: Vec<VoxelSet> = Vec::new();
    for &reach in &TUNNEL_REACH {
        while (layers.len() as u32) < reach {
            let new = dilate26(&band).intersection(domain).difference(&band);
            if new.is_empty() {
                // Every voxel of Ω the zone can reach is in the band.
                return (thin_band(&band, set, &layers, shard_size), u32::MAX);
            }
            band = union(&band, &new);
            layers.push(new);
        }
        if topology::betti(&band) == domain_betti {
            return (thin_band(&band, set, &layers, shard_size), reach);
        }
    }
    // The whole of Ω: beyond the layers, voxels go first, in the thinning's
    // own order.
    (thin_band(&union(domain, set), set, &layers, shard_size), u32::MAX)
}

/// `band` thinned homotopically, anchored at `zone`, the voxels of later
/// `layers` (and those beyond them) first, by shards of `shard_size` when
/// given.
fn thin_band(band: &VoxelSet, zone: &VoxelSet, layers: &[VoxelSet], shard_size: Option<u32>) -> VoxelSet {
    let beyond = layers.len() as f32 + 1.0;
    let order = |c: Coord| -> f32 {
        match layers.iter().position(|l| l.contains(c)) {
            Some(k) => -(k as f32 + 1.0),
            None => -beyond,
        }
    };
    thinning::thin(band, zone, &order, &ThinOptions { shard: shard_size, ..ThinOptions::new(Protect::Anchors) }).set
}

/// The union of two sets.
fn union(a: &VoxelSet, b: &VoxelSet) -> VoxelSet {
    let mut out = a.clone();
    out.extend_from(b);
    out
}

type Words = [u64; 8];

/// `set` grown by one step of 26-adjacency (separably: along z, y, then x,
/// each from the block's two neighbours on that axis). Only the set's rim
/// is grown; its interior blocks are full in the result as they are.
fn dilate26(set: &VoxelSet) -> VoxelSet {
    let (rim, interior) = set.rim_and_interior();
    let mut cur: BTreeMap<Coord, Words> = rim.blocks().map(|(o, b)| (o, b.words)).collect();
    drop(rim);
    for axis in [2usize, 1, 0] {
        let mut keys: Vec<Coord> = cur
            .keys()
            .flat_map(|&o| {
                [-1, 0, 1].map(|d| {
                    let mut n = o;
                    n[axis] += d * LEAF_DIM;
                    n
                })
            })
            .collect();
        keys.sort_unstable();
        keys.dedup();
        let get = |o: Coord, d: i32| -> Words {
            let mut n = o;
            n[axis] += d * LEAF_DIM;
            cur.get(&n).copied().unwrap_or([0; 8])
        };
        let mut next = BTreeMap::new();
        for o in keys {
            let (m, lo, hi) = (get(o, 0), get(o, -1), get(o, 1));
            let mut out = [0u64; 8];
            for x in 0..8 {
                out[x] = match axis {
                    2 => m[x] | ((m[x] << 1) & !Z0) | ((m[x] >> 1) & !Z7) | ((lo[x] >> 7) & Z0) | ((hi[x] << 7) & Z7),
                    1 => m[x] | (m[x] << 8) | (m[x] >> 8) | (lo[x] >> 56) | (hi[x] << 56),
                    _ => {
                        let below = if x == 0 { lo[7] } else { m[x - 1] };
                        let above = if x == 7 { hi[0] } else { m[x + 1] };
                        m[x] | below | above
                    }
                };
            }
            if out.iter().any(|&w| w != 0) {
                next.insert(o, out);
            }
        }
        cur = next;
    }
    let mut out = VoxelSet::new();
    for (o, words) in cur {
        if !interior.contains(o) {
            out.insert_block(o, &BitMask { words });
        }
    }
    out.extend_from(&interior);
    out
}

/// Whether the cell whose lowest voxel is `c` is critical in `set`.
fn critical(set: &VoxelSet, c: Coord) -> bool {
    topology::is_critical(topology::cell_config(set, c))
}

/// The cells of `cells` that are critical in `set`.
fn still_critical(set: &VoxelSet, cells: &VoxelSet) -> VoxelSet {
    cells.par_filter(|c| critical(set, c)).into_iter().collect()
}

/// The 4³ voxels of a set around a cell, from one below its lowest voxel to
/// one above its highest: the cell's configuration and each corner's
/// 27-neighbourhood, read from one gather. Bit `x·16 + y·4 + z` is the
/// voxel at the cell's lowest voxel plus `(x − 1, y − 1, z − 1)`.
#[derive(Clone, Copy)]
struct Surroundings(u64);

impl Surroundings {
    fn of(set: &VoxelSet, cell: Coord) -> Self {
        Surroundings(set.cube4([cell[0] - 1, cell[1] - 1, cell[2] - 1]))
    }

    /// The cell's configuration, as [`topology::cell_config`] gives it.
    fn config(self) -> u8 {
        (0..8).fold(0, |cfg, i| cfg | (((self.0 >> (((i >> 2 & 1) + 1) * 16 + ((i >> 1 & 1) + 1) * 4 + (i & 1) + 1)) & 1) as u8) << i)
    }

    /// The 27-neighbourhood of corner `i` of the cell, as
    /// [`VoxelSet::neighbourhood`] gives it.
    fn corner_neighbourhood(self, i: usize) -> u32 {
        let (a, b, c) = (i >> 2 & 1, i >> 1 & 1, i & 1);
        let mut nb = 0u32;
        for x in 0..3 {
            for y in 0..3 {
                let row = (self.0 >> ((a + x) * 16 + (b + y) * 4 + c)) & 7;
                nb |= (row as u32) << (x * 9 + y * 3);
            }
        }
        nb
    }
}

/// Additions whose cells [`fix_joints`] gathers at a time.
const TOUCHED_CHUNK: usize = 1 << 16;

/// Adds simple voxels of `domain` to `set` until it has no critical cell, or
/// none of those left can be fixed. Returns the joints fixed and the
/// critical cells left; the voxels added go to `added` (in the order
/// added) when it is given (the medial axis's joints, about one voxel per
/// axis voxel, are not listed).
fn fix_joints(set: &mut VoxelSet, domain: &VoxelSet, mut added: Option<&mut Vec<Coord>>) -> (u64, u64) {
    // A round's cells, the cells it could not fix at once and its additions
    // are sets (about a bit a voxel: a thin axis has about one critical
    // cell and one addition per voxel), visited in ascending order where
    // the order decides what is added.
    let mut cells = topology::critical_cell_set(set);
    let mut fixed = 0u64;
    let mut left = 0u64;
    let mut copied = std::collections::HashSet::new();
    while !cells.is_empty() {
        let mut round = VoxelSet::new();
        let mut stuck = VoxelSet::new();
        cells.for_each_ascending(|cell| {
            let around = Surroundings::of(set, cell);
            let cfg = around.config();
            if !topology::is_critical(cfg) {
                return;
            }
            // The outside corners that are simple voxels of Ω; one that
            // makes the cell uncritical at once first, then the lowest corner.
            let in_domain = topology::cell_config(domain, cell);
            let mut best: Option<(bool, Coord)> = None;
            for i in 0..8 {
                if cfg >> i & 1 == 1 || in_domain >> i & 1 == 0 || !thinning::simple::is_simple(around.corner_neighbourhood(i as usize)) {
                    continue;
                }
                let v = [cell[0] + (i >> 2 & 1), cell[1] + (i >> 1 & 1), cell[2] + (i & 1)];
                let at_once = !topology::is_critical(cfg | 1 << i);
                if best.is_none_or(|(b, _)| at_once && !b) {
                    best = Some((at_once, v));
                }
            }
            match best {
                Some((at_once, v)) => {
                    set.insert(v);
                    if let Some(a) = added.as_deref_mut() {
                        a.push(v);
                    }
                    round.insert(v);
                    if at_once {
                        fixed += 1;
                    } else {
                        stuck.insert(cell);
                    }
                }
                None => stuck.insert(cell),
            }
        });
        // This round's cells are done with; the next round's are gathered
        // without them.
        drop(std::mem::take(&mut cells));
        let mut next = still_critical(set, &stuck);
        drop(stuck);
        if round.is_empty() {
            // Where Ω itself forces the contact, the mesher decides it from
            // the cells around it: make those look like Ω's (once per
            // cell), so that the zone comes apart there only where the
            // solid does; what that adds is visited like any addition.
            let mut fresh = Vec::new();
            next.for_each_ascending(|c| {
                if copied.insert(c) {
                    fresh.push(c);
                }
            });
            let copies = copy_domain_around(set, domain, &fresh);
            if copies.is_empty() {
                left = next.len();
                break;
            }
            if let Some(a) = added.as_deref_mut() {
                a.extend(&copies);
            }
            round = copies.into_iter().collect();
            // The copies may have made cells uncritical.
            next = still_critical(set, &next);
        }
        // Next: those still critical, and the cells an addition touched
        // that are. The touched cells are gathered a chunk of additions at
        // a time, so that eight cells per addition are never held at once.
        let mut touched = Vec::with_capacity(8 * TOUCHED_CHUNK);
        let mut additions = round.iter();
        loop {
            touched.clear();
            for v in additions.by_ref().take(TOUCHED_CHUNK) {
                for i in 0..8 {
                    touched.push([v[0] - (i >> 2 & 1), v[1] - (i >> 1 & 1), v[2] - (i & 1)]);
                }
            }
            if touched.is_empty() {
                break;
            }
            touched.par_sort_unstable();
            touched.dedup();
            let set: &VoxelSet = set;
            for c in touched.par_iter().copied().filter(|&c| critical(set, c)).collect::<Vec<_>>() {
                next.insert(c);
            }
        }
        cells = next;
    }
    (fixed, left)
}

/// Adds to `set` the voxels of `domain` around each of `cells` (the 4³
/// voxels of the cell and its neighbours) that are simple points, in
/// passes until none is added. Returns them in the order added.
const AROUND: i32 = 6;
fn copy_domain_around(set: &mut VoxelSet, domain: &VoxelSet, cells: &[Coord]) -> Vec<Coord> {
    let mut added = Vec::new();
    for &cell in cells {
        loop {
            let mut any = false;
            for n in 0..AROUND * AROUND * AROUND {
                let r = (AROUND - 2) / 2;
                let v = [cell[0] - r + n / (AROUND * AROUND), cell[1] - r + n / AROUND % AROUND, cell[2] - r + n % AROUND];
                if !set.contains(v) && domain.contains(v) && thinning::simple::is_simple(set.neighbourhood(v)) {
                    set.insert(v);
                    added.push(v);
                    any = true;
                }
            }
            if !any {
                break;
            }
        }
    }
    added
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{ball, raster, Rng};

    #[test]
    fn a_cells_surroundings_give_its_configuration_and_its_corners_neighbourhoods() {
        let mut rng = Rng::new(12);
        let set = VoxelSet::from_fn([-12, -12, -12], [11, 11, 11], |_| rng.unit() < 0.5);
        for x in -13..12 {
            for y in -13..12 {
                for z in -13..12 {
                    let cell = [x, y, z];
                    let around = Surroundings::of(&set, cell);
                    assert_eq!(around.config(), topology::cell_config(&set, cell), "cell {cell:?}");
                    for i in 0..8 {
                        let v = [x + (i >> 2 & 1) as i32, y + (i >> 1 & 1) as i32, z + (i & 1) as i32];
                        assert_eq!(around.corner_neighbourhood(i), set.neighbourhood(v), "cell {cell:?}, corner {i}");
                    }
                }
            }
        }
    }

    fn dense_dilate(s: &VoxelSet) -> VoxelSet {
        let mut out = VoxelSet::new();
        for c in s.iter() {
            for n in 0..27 {
                out.insert([c[0] + n / 9 - 1, c[1] + n / 3 % 3 - 1, c[2] + n % 3 - 1]);
            }
        }
        out
    }

    #[test]
    fn dilation_equals_the_dense_one() {
        let mut rng = Rng::new(3);
        for _ in 0..20 {
            let s = raster([-9, -3, 5], [9, 12, 20], |_, _, _| rng.unit() < 0.05);
            assert_eq!(dilate26(&s), dense_dilate(&s));
        }
        let full = raster([0, 0, 0], [23, 15, 15], |_, _, _| true);
        assert_eq!(dilate26(&full), dense_dilate(&full));
        // Interior blocks: a solid box off the block grid, with a hollow
        // and a tunnel, and a second box touching it.
        let mut solid =
            raster([-5, -3, -9], [36, 30, 44], |x, y, z| !((10..14).contains(&x) && (6..20).contains(&y)) && (x - 16) * (x - 16) + (z - 20) * (z - 20) > 16);
        solid.extend_from(&raster([37, 0, 0], [60, 23, 31], |_, _, _| true));
        assert!(!solid.rim_and_interior().1.is_empty());
        assert_eq!(dilate26(&solid), dense_dilate(&solid));
    }

    /// Ω a box and the zone a ring of balls inside it: the ring has a tunnel Ω has not; the repair closes it with a
    /// patch of Ω and keeps every zone voxel.
    #[test]
    fn a_ring_of_balls_in_a_box_gets_its_tunnel_closed() {
        let domain = raster([-14, -14, -6], [14, 14, 6], |_, _, _| true);
        let mut zone = VoxelSet::new();
        for k in 0..24 {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            let b = ball([9.0 * a.cos(), 9.0 * a.sin(), 0.0], 2.6);
            zone = union(&zone, &b);
        }
        let domain_betti = topology::betti(&domain);
        assert_eq!(topology::betti(&zone).b1, 1);
        let before = zone.clone();
        let (r, added, betti) = repair(&mut zone, &domain, domain_betti, &VoxelSet::new(), None);
        assert_eq!(betti, domain_betti);
        assert_eq!(topology::betti(&zone), domain_betti);
        assert_eq!(r.tunnels, 1);
        assert!(before.difference(&zone).is_empty(), "no zone voxel removed");
        assert!(zone.difference(&domain).is_empty(), "only voxels of Ω added");
        assert_eq!(added.len() as u64, r.voxels());
        assert_eq!(zone.difference(&before).len(), r.voxels());
        // The patch is thin: far fewer voxels than the disc inside the ring.
        assert!(r.tunnel_voxels < 600, "{r:?}");
        assert!(topology::critical_cells(&zone).is_empty());
    }

    #[test]
    fn a_diagonal_contact_is_joined_through_a_simple_voxel() {
        let domain = raster([0, 0, 0], [7, 7, 7], |_, _, _| true);
        // Two blobs touching along an edge only.
        let mut zone = raster([1, 1, 1], [3, 3, 5], |_, _, _| true);
        zone = union(&zone, &raster([4, 4, 1], [6, 6, 5], |_, _, _| true));
        let b = topology::betti(&zone);
        assert!(!topology::critical_cells(&zone).is_empty());
        let (r, _, betti) = repair(&mut zone, &domain, topology::betti(&domain), &VoxelSet::new(), None);
        assert_eq!(betti, b);
        assert_eq!(r.joints_left, 0);
        assert!(r.joint_voxels > 0);
        assert!(topology::critical_cells(&zone).is_empty());
        assert_eq!(topology::mesh_topology(&zone, betti), topology::MeshTopology::of_betti(betti));
    }

    #[test]
    fn a_joint_outside_the_domain_is_left_and_counted() {
        // Ω is the two blobs themselves: nothing can join them.
        let mut zone = raster([1, 1, 1], [3, 3, 3], |_, _, _| true);
        zone = union(&zone, &raster([4, 4, 4], [6, 6, 6], |_, _, _| true));
        let domain = zone.clone();
        let (r, added, _) = repair(&mut zone, &domain, topology::betti(&domain), &VoxelSet::new(), None);
        assert!(added.is_empty());
        assert_eq!(r.joints_left, 1);
    }

    /// Random unions of balls inside random solids (the property the zone
    /// stage relies on): after repair the zone keeps every ball voxel, stays
    /// in Ω, has Ω's Betti numbers, and has no critical cell unless Ω's own
    /// voxels force it.
    #[test]
    fn random_unions_of_balls_get_the_domains_topology() {
        let mut rng = Rng::new(11);
        let mut total = Repairs::default();
        for trial in 0..40 {
            // Ω: a box minus a few balls (cavities or dents), or plus a handle.
            let n = 12 + (rng.next() % 8) as i32;
            let mut holes = Vec::new();
            for _ in 0..(rng.next() % 4) {
                holes.push(([rng.range(-6.0, 6.0), rng.range(-6.0, 6.0), rng.range(-6.0, 6.0)], rng.range(1.0, 3.5)));
            }
            let domain = raster([-n, -n, -n / 2], [n, n, n / 2], |x, y, z| {
                holes.iter().all(|(c, r)| {
                    let d = [x as f64 - c[0], y as f64 - c[1], z as f64 - c[2]];
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > r * r
                })
            });
            let domain_betti = topology::betti(&domain);
            // A medial-axis stand-in that carries Ω's topology: Ω thinned.
            let df = |c: Coord| (n - c[0].abs()).min(n - c[1].abs()).min(n / 2 - c[2].abs()) as f32;
            let axis = thinning::thin(&domain, &VoxelSet::new(), &df, &ThinOptions::new(Protect::AnchorsAndEnds)).set;
            assert_eq!(topology::betti(&axis), domain_betti);
            let mut zone = axis.clone();
            for c in axis.iter().step_by(3 + (rng.next() % 5) as usize) {
                let r = rng.range(0.5, 4.5);
                let b = ball([c[0] as f64, c[1] as f64, c[2] as f64], r).intersection(&domain);
                zone = union(&zone, &b);
            }
            let before = zone.clone();
            // Every other trial with shards that cut its domain.
            let shard = (trial % 2 == 0).then_some(12);
            let (r, _, betti) = repair(&mut zone, &domain, domain_betti, &VoxelSet::new(), shard);
            assert_eq!(betti, domain_betti, "trial {trial}: {r:?}");
            assert_eq!(topology::betti(&zone), domain_betti);
            assert!(before.difference(&zone).is_empty());
            assert!(zone.difference(&domain).is_empty());
            let critical = topology::critical_cells(&zone).len() as u64;
            assert_eq!(critical, r.joints_left, "trial {trial}");
            total.tunnels += r.tunnels;
            total.joints += r.joints;
        }
        // The trials exercise the tunnel and joint repairs (cavities: tests/zone.rs).
        assert!(total.tunnels > 0 && total.joints > 0, "{total:?}");
    }
}
