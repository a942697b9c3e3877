//! The zero crossing of a level set's tree as a closed, consistently
//! oriented triangle mesh in index space (voxel `(i, j, k)` at the point
//! `(i, j, k)`), so that a level set read from a file can be sampled by the
//! exact mesh distance like any mesh.
//!
//! Inside is `value ≤ 0`, as [`crate::voxelset::VoxelSet::inside_of`]
//! reads a level set. Each lattice cube with corners on both sides is cut
//! into the six Kuhn tetrahedra of [`crate::mesh::polygonize`], and the
//! surface crosses each lattice edge with one end inside and one outside
//! where the linear interpolation of its two values is 0 (as OpenVDB's own
//! mesher places its points), at least 10⁻⁶ of the edge from either end
//! ([`EDGE_MARGIN`]) so that no two vertices coincide. Vertices are shared
//! by edge, so the mesh is a closed manifold, and it separates the inside
//! lattice points from the outside ones exactly: sampled on the same
//! lattice, its inside is the level set's.
//!
//! Only cubes with a corner in a leaf are visited, so the work is in
//! proportion to the leaves. A cube whose corners all lie in tiles (or the
//! background) but on both sides is an error ([`CrossingError::NoBand`]):
//! such a file has inside and outside meeting with no narrow band, and its
//! surface could be far larger than the file.

use std::collections::HashMap;
use std::collections::HashSet;

use glam::DVec3;

use crate::mesh::{tetrahedron_surface, Mesh, KUHN};
use crate::tree::{align, leaf_offset, Coord, LowerNode, Probe, Tree, UpperNode, LEAF_DIM, LOWER_SLOTS, LOWER_SPAN, UPPER_SLOTS, UPPER_SPAN};

/// Edge vertices stay this fraction of an edge away from its ends.
pub const EDGE_MARGIN: f64 = 1e-6;

/// Why a level set's zero crossing cannot be meshed.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum CrossingError {
    /// The background is not a positive distance: everything outside the
    /// tree's nodes would be inside.
    #[error("the level set's background is {0}, not a positive distance: every voxel outside its nodes would be inside")]
    Background(f32),
    /// An inside 4096³ root tile.
    #[error("the 4096³ root tile at {0:?} is inside (value {1}); inside root tiles are not supported")]
    InsideRootTile(Coord, f32),
    /// A NaN or infinite value where the surface is.
    #[error("the level set holds the non-finite value {1} at voxel {0:?}")]
    NonFinite(Coord, f32),
    /// Inside and outside tiles meet with no leaf between them.
    #[error("inside and outside tiles meet at voxel {0:?} with no leaf voxels between them: not a narrow-band level set")]
    NoBand(Coord),
    /// No voxel is inside.
    #[error("no voxel of the level set is inside (≤ 0)")]
    Empty,
    /// The mesh would need more than 2³² vertices.
    #[error("the zero crossing has more than 2^32 vertices")]
    TooLarge,
}

/// Corner `c` (0..8) of the cube at `o`: offset `(c & 1, c >> 1 & 1, c >> 2 & 1)`.
fn corner(o: Coord, c: usize) -> Coord {
    [o[0] + (c & 1) as i32, o[1] + (c >> 1 & 1) as i32, o[2] + (c >> 2 & 1) as i32]
}

fn inside(v: f32) -> bool {
    v <= 0.0
}

/// The mesh of `tree`'s zero crossing, in index space; see the module
/// docs.
///
/// # Errors
/// A [`CrossingError`] for a level set whose crossing is not that of a
/// narrow band (or has none).
pub fn zero_crossing(tree: &Tree) -> Result<Mesh, CrossingError> {
    if !(tree.background > 0.0) {
        return Err(CrossingError::Background(tree.background));
    }
    if let Some(t) = tree.root_tiles.iter().find(|t| !(t.value > 0.0)) {
        return Err(CrossingError::InsideRootTile(t.origin, t.value));
    }
    let leaves: HashSet<Coord> = tree.leaves().map(|l| l.origin).collect();
    check_tiles(tree, &leaves)?;

    let mut m = Marcher { edges: HashMap::new(), mesh: Mesh::default(), any_inside: false };
    // Values of the box [o − 1, o + 8]³ around a leaf at o.
    const B: i32 = LEAF_DIM + 2;
    let mut vals = vec![0f32; (B * B * B) as usize];
    let at = |p: Coord, o: Coord| ((p[0] - o[0] + 1) + B * ((p[1] - o[1] + 1) + B * (p[2] - o[2] + 1))) as usize;
    for leaf in tree.leaves() {
        let o = leaf.origin;
        for z in -1..=LEAF_DIM {
            for y in -1..=LEAF_DIM {
                for x in -1..=LEAF_DIM {
                    let p = [o[0] + x, o[1] + y, o[2] + z];
                    let own = (0..LEAF_DIM).contains(&x) && (0..LEAF_DIM).contains(&y) && (0..LEAF_DIM).contains(&z);
                    let v = if own { leaf.values[leaf_offset(p)] } else { tree.get(p) };
                    vals[at(p, o)] = v;
                }
            }
        }
        for z in -1..LEAF_DIM {
            for y in -1..LEAF_DIM {
                for x in -1..LEAF_DIM {
                    let c = [o[0] + x, o[1] + y, o[2] + z];
                    if x < 0 || y < 0 || z < 0 {
                        // A cube reaching into this leaf from outside it goes
                        // to the leaf holding its lowest corner, or else to the
                        // lowest leaf among its corners'.
                        if leaves.contains(&align(c, LEAF_DIM)) {
                            continue;
                        }
                        let owner = (0..8).map(|k| align(corner(c, k), LEAF_DIM)).filter(|b| leaves.contains(b)).min();
                        if owner != Some(o) {
                            continue;
                        }
                    }
                    let v: [f32; 8] = std::array::from_fn(|k| vals[at(corner(c, k), o)]);
                    m.cube(c, &v)?;
                }
            }
        }
    }
    if !m.any_inside {
        return Err(CrossingError::Empty);
    }
    Ok(m.mesh)
}

struct Marcher {
    /// The vertex on each crossed lattice edge, keyed by its lower end and
    /// its direction bits.
    edges: HashMap<(Coord, u8), u32>,
    mesh: Mesh,
    any_inside: bool,
}

impl Marcher {
    fn cube(&mut self, c: Coord, v: &[f32; 8]) -> Result<(), CrossingError> {
        if let Some(k) = (0..8).find(|&k| !v[k].is_finite()) {
            return Err(CrossingError::NonFinite(corner(c, k), v[k]));
        }
        let n = v.iter().filter(|&&x| inside(x)).count();
        self.any_inside |= n > 0;
        if n == 0 || n == 8 {
            return Ok(());
        }
        for tet in &KUHN {
            let ins = tet.map(|k| inside(v[k]));
            let mut failed = false;
            let (tris, n) = tetrahedron_surface(ins, |a, b| {
                self.edge_vertex(c, tet[a], tet[b], v).unwrap_or_else(|| {
                    failed = true;
                    0
                })
            });
            if failed {
                return Err(CrossingError::TooLarge);
            }
            self.mesh.triangles.extend_from_slice(&tris[..n]);
        }
        Ok(())
    }

    fn edge_vertex(&mut self, c: Coord, ca: usize, cb: usize, v: &[f32; 8]) -> Option<u32> {
        // Kuhn edges join corners whose offsets are nested bit sets.
        let (lo, hi) = if ca & cb == ca { (ca, cb) } else { (cb, ca) };
        let key = (corner(c, lo), (hi ^ lo) as u8);
        if let Some(&i) = self.edges.get(&key) {
            return Some(i);
        }
        let (inner, outer) = if inside(v[ca]) { (ca, cb) } else { (cb, ca) };
        let (vi, vo) = (f64::from(v[inner]), f64::from(v[outer]));
        let t = (vi / (vi - vo)).clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN);
        let p = DVec3::from(corner(c, inner).map(f64::from));
        let q = DVec3::from(corner(c, outer).map(f64::from));
        let i = u32::try_from(self.mesh.vertices.len()).ok()?;
        self.mesh.vertices.push(p + (q - p) * t);
        self.edges.insert(key, i);
        Some(i)
    }
}

/// What covers a region of span `s` at `o` (aligned to `s`): one value, or
/// finer nodes.
fn region(tree: &Tree, o: Coord, s: i32) -> Option<f32> {
    match tree.probe(o) {
        Probe::Voxel { .. } => None,
        Probe::Tile { value, level, .. } => {
            let span = match level {
                1 => LEAF_DIM,
                2 => LOWER_SPAN,
                _ => UPPER_SPAN,
            };
            (span >= s).then_some(value)
        }
    }
}

/// Fails when a cube whose corners all lie in tiles or the background has
/// corners on both sides. Every such cube has an inside corner in an inside
/// tile, next to (26-adjacent) an outside tile region: those pairs are
/// looked at, tile by tile, at the finer of the two granularities.
fn check_tiles(tree: &Tree, leaves: &HashSet<Coord>) -> Result<(), CrossingError> {
    let dirs = (0..27).filter(|&d| d != 13).map(|d| [d % 3 - 1, d / 3 % 3 - 1, d / 9 - 1]);
    let dirs: Vec<Coord> = dirs.collect();
    let off = |o: Coord, d: Coord, s: i32| [o[0] + d[0] * s, o[1] + d[1] * s, o[2] + d[2] * s];
    let check_lower_tiles = |lo: &LowerNode| -> Result<(), CrossingError> {
        for slot in 0..LOWER_SLOTS {
            if lo.child(slot).is_some() || !inside(lo.values[slot]) {
                continue;
            }
            let r = lo.slot_origin(slot);
            for &d in &dirs {
                let n = off(r, d, LEAF_DIM);
                if region(tree, n, LEAF_DIM).is_some_and(|v| !inside(v)) {
                    straddling(tree, leaves, r, LEAF_DIM, n, LEAF_DIM)?;
                }
            }
        }
        Ok(())
    };
    let check_upper_tiles = |up: &UpperNode| -> Result<(), CrossingError> {
        for slot in 0..UPPER_SLOTS {
            if up.child(slot).is_some() || !inside(up.values[slot]) {
                continue;
            }
            let r = up.slot_origin(slot);
            for &d in &dirs {
                let n = off(r, d, LOWER_SPAN);
                match region(tree, n, LOWER_SPAN) {
                    Some(v) if !inside(v) => straddling(tree, leaves, r, LOWER_SPAN, n, LOWER_SPAN)?,
                    Some(_) => {}
                    None => {
                        // A lower node: its 8³ blocks that touch the tile.
                        let range = |a: usize| -> Vec<i32> {
                            match d[a] {
                                1 => vec![n[a]],
                                -1 => vec![n[a] + LOWER_SPAN - LEAF_DIM],
                                _ => (0..LOWER_SPAN / LEAF_DIM).map(|k| n[a] + k * LEAF_DIM).collect(),
                            }
                        };
                        for &bz in &range(2) {
                            for &by in &range(1) {
                                for &bx in &range(0) {
                                    let b = [bx, by, bz];
                                    if region(tree, b, LEAF_DIM).is_some_and(|v| !inside(v)) {
                                        straddling(tree, leaves, r, LOWER_SPAN, b, LEAF_DIM)?;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    };
    for up in &tree.uppers {
        check_upper_tiles(up)?;
        for lo in &up.children {
            check_lower_tiles(lo)?;
        }
    }
    Ok(())
}

/// Fails at the first cube touching both the inside tile region at `r`
/// (span `sr`) and the outside one at `n` (span `sn`) that has no corner
/// in a leaf.
fn straddling(tree: &Tree, leaves: &HashSet<Coord>, r: Coord, sr: i32, n: Coord, sn: i32) -> Result<(), CrossingError> {
    let lo: Coord = std::array::from_fn(|a| (r[a] - 1).max(n[a] - 1));
    let hi: Coord = std::array::from_fn(|a| (r[a] + sr - 1).min(n[a] + sn - 1));
    for z in lo[2]..=hi[2] {
        for y in lo[1]..=hi[1] {
            for x in lo[0]..=hi[0] {
                let c = [x, y, z];
                if (0..8).any(|k| leaves.contains(&align(corner(c, k), LEAF_DIM))) {
                    continue;
                }
                let n_in = (0..8).filter(|&k| inside(tree.get(corner(c, k)))).count();
                if n_in != 0 && n_in != 8 {
                    return Err(CrossingError::NoBand(c));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::edge_report;
    use crate::tree::Leaf;

    /// A sphere of radius `r` voxels at `centre` as a level set with a band
    /// of `w` voxels, inside and outside beyond it as tiles of leaves.
    fn sphere(r: f64, centre: [f64; 3], w: f32) -> Tree {
        let mut leaves = Vec::new();
        let n = ((r + 3.0) / 8.0).ceil() as i32 + 1;
        for bz in -n..n {
            for by in -n..n {
                for bx in -n..n {
                    let o = [bx * 8, by * 8, bz * 8];
                    let mut leaf = Leaf::filled(o, w);
                    let mut band = false;
                    for i in 0..512 {
                        let p = leaf.coord(i);
                        let d = (DVec3::from(p.map(f64::from)) - DVec3::from(centre)).length() - r;
                        leaf.values[i] = (d as f32).clamp(-w, w);
                        band |= d.abs() < f64::from(w);
                    }
                    if band {
                        leaves.push(leaf);
                    }
                }
            }
        }
        Tree::from_leaves(w, leaves)
    }

    #[test]
    fn a_sphere_is_closed_outward_and_of_its_volume() {
        let t = sphere(10.3, [0.25, -0.5, 0.125], 3.0);
        let m = zero_crossing(&t).expect("a sphere meshes");
        let e = edge_report(&m);
        assert!(e.is_closed_manifold(), "{e:?}");
        let v = m.signed_volume();
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 10.3f64.powi(3);
        assert!((v - exact).abs() < 0.01 * exact, "volume {v} against {exact}");
        // Euler characteristic 2: one sphere.
        assert_eq!(m.vertices.len() as i64 - e.edges as i64 + m.triangles.len() as i64, 2);
    }

    #[test]
    fn zero_values_are_inside_and_make_no_coincident_vertices() {
        // Radius 8 about a lattice point: the voxels (±8, 0, 0), … are 0.
        let t = sphere(8.0, [0.0; 3], 2.0);
        assert_eq!(t.get([8, 0, 0]), 0.0);
        let m = zero_crossing(&t).unwrap();
        assert!(edge_report(&m).is_closed_manifold());
        let mut pts: Vec<[u64; 3]> = m.vertices.iter().map(|p| p.to_array().map(f64::to_bits)).collect();
        pts.sort_unstable();
        let n = pts.len();
        pts.dedup();
        assert_eq!(pts.len(), n, "two vertices coincide");
        // The zero voxel is strictly inside: every vertex on its edges lies outward of it.
        assert!(m.vertices.iter().all(|p| (*p - DVec3::new(8.0, 0.0, 0.0)).length() >= EDGE_MARGIN * 0.99));
    }

    #[test]
    fn tiles_meeting_without_a_band_are_refused() {
        // An inside lower-node tile with nothing around it (background outside).
        let mut t = Tree::new(3.0);
        t.set_voxel([100, 0, 0], 3.0, false);
        let up = &mut t.uppers[0];
        let lo = &mut up.children[0];
        lo.values[1] = -3.0;
        assert!(matches!(zero_crossing(&t), Err(CrossingError::NoBand(_))), "{:?}", zero_crossing(&t).map(|m| m.triangles.len()));
    }

    #[test]
    fn bad_backgrounds_and_values_are_refused() {
        assert_eq!(zero_crossing(&Tree::new(-1.0)), Err(CrossingError::Background(-1.0)));
        assert_eq!(zero_crossing(&Tree::new(1.0)), Err(CrossingError::Empty));
        let mut t = sphere(5.5, [0.0; 3], 2.0);
        t.set_voxel([5, 0, 0], f32::NAN, true);
        assert!(matches!(zero_crossing(&t), Err(CrossingError::NonFinite([5, 0, 0], _))));
    }
}
