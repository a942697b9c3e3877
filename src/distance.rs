//! Stage: the signed distance field (DF) on the sparse tree.
//!
//! Two sources feed it: a triangle mesh ([`MeshDistance`]) and an analytic
//! field (a builtin solid, [`field_sdf`]). Both produce an OpenVDB-style
//! narrow-band level set: voxels with |d| < W·h are active and hold the
//! signed distance (negative inside); every other voxel and tile holds
//! ±W·h, the sign telling inside from outside.
//!
//! Work is cut into lower-node tiles (128³ voxels), processed in parallel and
//! assembled in a fixed order, so the tree does not depend on the thread
//! count.
//!
//! **Mesh distance is exact.** Triangles are binned to tiles and then to
//! leaves by their bounding boxes grown by W·h, so every triangle within W·h
//! of a voxel is tested against it with the exact point–triangle distance
//! ([`crate::geom::closest_point_on_triangle`]); no per-voxel BVH walk is
//! needed in the band. The BVH (obvhs) serves point queries away from the
//! band (sign of empty regions) and exact closest-point queries for later
//! stages.
//!
//! **Sign.** For closed, consistently oriented manifold meshes: the
//! angle-weighted pseudo-normal of the closest feature (Bærentzen & Aanæs,
//! *Signed distance computation using the angle weighted pseudonormal*, IEEE
//! TVCG 11(3), 2005). For open or imperfect meshes: the generalized winding
//! number w(p) = Σ Ω_f(p) / 4π (Jacobson, Kavan, Sorkine-Hornung, SIGGRAPH
//! 2013), inside when |w| > ½ (the magnitude, so that orientation does not
//! matter), evaluated hierarchically over the BVH with a
//! dipole far field (Barill et al., *Fast Winding Numbers for Soups and
//! Clouds*, SIGGRAPH 2018).
//!
//! Sign away from the band needs one query per connected empty region of a
//! tile (always by winding number, the robust rule far from the surface): a segment between two voxels that are both farther than W·h ≥ h
//! from the surface cannot cross it, so the sign is constant over 6-connected
//! runs of such voxels.

use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::Duration;

use glam::{DVec3, Vec3, Vec3A};
use obvhs::bvh2::Bvh2;
use obvhs::BvhBuildParams;
use rayon::prelude::*;

use crate::geom::{closest_point_on_triangle, f32_down, f32_up, solid_angle, Aabb, Feature};
use crate::lattice::{index_range, GridSpec};
use crate::mesh::EdgeIncidence;
use crate::progress::Progress;
use crate::store::{StoreError, TreeData};
use crate::tiles::{self, InMemory, LowerSink, Storage, TileFormat, TileKind, TileSink, ToSpill};
use crate::tree::{align, leaf_offset, leaf_voxel, lower_slot, BitMask, Coord, Leaf, LowerNode, Tree, LEAF_DIM, LEAF_VOXELS, LOWER_SLOTS, LOWER_SPAN};
use crate::voxelset::VoxelSet;

/// How the inside of a mesh is decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SignMode {
    /// Pseudo-normals when the mesh is closed and manifold, winding numbers otherwise.
    Auto,
    /// Angle-weighted pseudo-normals (exact for closed, oriented manifolds).
    PseudoNormal,
    /// Generalized winding number (robust to holes and soups).
    Winding,
}

impl std::fmt::Display for SignMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SignMode::Auto => "auto",
            SignMode::PseudoNormal => "pseudonormal",
            SignMode::Winding => "winding",
        })
    }
}

/// Figures from one distance computation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SdfStats {
    /// Tiles (128³) processed.
    pub tiles: u64,
    /// Leaves created.
    pub leaves: u64,
    /// Active (band) voxels.
    pub active_voxels: u64,
    /// Exact point–triangle (or field) evaluations.
    pub evaluations: u64,
    /// Point queries for the sign of empty regions.
    pub sign_queries: u64,
}

impl std::ops::AddAssign for SdfStats {
    fn add_assign(&mut self, o: Self) {
        self.tiles += o.tiles;
        self.leaves += o.leaves;
        self.active_voxels += o.active_voxels;
        self.evaluations += o.evaluations;
        self.sign_queries += o.sign_queries;
    }
}

/// The closest point of a mesh to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Squared distance.
    pub distance2: f64,
    /// Closest point on the surface.
    pub point: DVec3,
    /// Index of the triangle it lies on.
    pub triangle: u32,
    /// Feature of that triangle it lies on.
    pub feature: Feature,
}

/// Per-node data for the hierarchical winding number.
#[derive(Clone, Copy, Debug)]
struct WindingNode {
    /// Σ area-weighted normals (½ (b−a)×(c−a)) of the node's triangles.
    normal: DVec3,
    /// Area-weighted centroid of the node's triangles.
    center: DVec3,
    /// Radius about `center` of a ball holding the node's triangles.
    radius: f64,
}

/// Far-field criterion of the winding-number tree: a node is approximated
/// by its dipole when the query is farther than `BETA` radii from it.
const BETA: f64 = 2.5;

/// A mesh prepared for exact distance and sign queries.
pub struct MeshDistance {
    tris: Vec<[DVec3; 3]>,
    face_normal: Vec<DVec3>,
    edge_normal: Vec<[DVec3; 3]>,
    /// Angle-weighted normal of each vertex, by vertex index.
    vertex_normal: Vec<DVec3>,
    /// Each triangle's vertex indices.
    corners: Vec<[u32; 3]>,
    bvh: Bvh2,
    node_box: Vec<Aabb>,
    winding: Vec<WindingNode>,
    sign: SignMode,
    bounds: Aabb,
}

impl MeshDistance {
    /// Prepares `triangles` over `vertices` (degenerate triangles should have
    /// been dropped by mesh input). `closed` says whether the mesh is a
    /// closed, consistently oriented manifold; it decides [`SignMode::Auto`].
    pub fn new(vertices: &[DVec3], triangles: &[[u32; 3]], sign: SignMode, closed: bool) -> Self {
        let tris: Vec<[DVec3; 3]> = triangles.par_iter().map(|t| [vertices[t[0] as usize], vertices[t[1] as usize], vertices[t[2] as usize]]).collect();
        // The BVH (a serial build) beside the normals (parallel).
        let ((bvh, node_box), (face_normal, edge_normal, vertex_normal)) = rayon::join(|| build_bvh(&tris), || pseudo_normals(vertices, triangles, &tris));
        let bounds = Aabb::from_points(vertices.iter().copied());
        let mut md = MeshDistance {
            tris,
            face_normal,
            edge_normal,
            vertex_normal,
            corners: triangles.to_vec(),
            bvh,
            node_box,
            winding: Vec::new(),
            sign: match sign {
                SignMode::Auto if closed => SignMode::PseudoNormal,
                SignMode::Auto => SignMode::Winding,
                s => s,
            },
            bounds,
        };
        md.winding = md.build_winding_nodes();
        md
    }

    /// The sign rule in use ([`SignMode::Auto`] resolved).
    pub fn sign_mode(&self) -> SignMode {
        self.sign
    }

    /// Box of the mesh vertices.
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    fn leaf_prims(&self, node: usize) -> impl Iterator<Item = usize> + '_ {
        let n = &self.bvh.nodes[node];
        let first = n.first_index as usize;
        self.bvh.primitive_indices[first..first + n.prim_count as usize].iter().map(|&i| i as usize)
    }

    fn build_winding_nodes(&self) -> Vec<WindingNode> {
        let nodes = &self.bvh.nodes;
        let mut out = vec![WindingNode { normal: DVec3::ZERO, center: DVec3::ZERO, radius: 0.0 }; nodes.len()];
        if nodes.is_empty() {
            return out;
        }
        // Pre-order, then fill in reverse so children come before parents.
        let mut order = Vec::with_capacity(nodes.len());
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            order.push(i);
            if nodes[i].prim_count == 0 {
                stack.push(nodes[i].first_index as usize);
                stack.push(nodes[i].first_index as usize + 1);
            }
        }
        let mut area = vec![0.0f64; nodes.len()];
        for &i in order.iter().rev() {
            let (normal, centroid_sum, a) = if nodes[i].prim_count > 0 {
                self.leaf_prims(i).fold((DVec3::ZERO, DVec3::ZERO, 0.0), |(n, c, a), t| {
                    let [p0, p1, p2] = self.tris[t];
                    let an = (p1 - p0).cross(p2 - p0) * 0.5;
                    let ar = an.length();
                    (n + an, c + (p0 + p1 + p2) / 3.0 * ar, a + ar)
                })
            } else {
                let (l, r) = (nodes[i].first_index as usize, nodes[i].first_index as usize + 1);
                (out[l].normal + out[r].normal, out[l].center * area[l] + out[r].center * area[r], area[l] + area[r])
            };
            let b = self.node_box[i];
            let center = if a > 0.0 { centroid_sum / a } else { b.center() };
            // The farthest box corner bounds every triangle point.
            let far = (center - b.min).abs().max((b.max - center).abs());
            out[i] = WindingNode { normal, center, radius: far.length() };
            area[i] = a;
        }
        out
    }

    /// Exact closest point of the mesh to `p` (best-first BVH descent).
    /// `None` only for an empty mesh. Among equidistant triangles the one
    /// with the lowest index wins, so the answer is the minimum of
    /// `(distance², triangle)` whatever the traversal and the bound.
    pub fn closest(&self, p: DVec3) -> Option<Hit> {
        self.closest_within(p, f64::INFINITY)
    }

    /// Exact closest point if it is no farther than `sqrt(max_d2)`.
    pub fn closest_within(&self, p: DVec3, max_d2: f64) -> Option<Hit> {
        self.closest_counted(p, max_d2, &mut 0)
    }

    /// [`closest_within`](Self::closest_within), adding the number of
    /// point–triangle evaluations to `tests`.
    fn closest_counted(&self, p: DVec3, max_d2: f64, tests: &mut u64) -> Option<Hit> {
        if self.bvh.nodes.is_empty() {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut best_d2 = max_d2;
        let mut stack: Vec<(usize, f64)> = Vec::with_capacity(64);
        stack.push((0, self.node_box[0].distance_squared(p)));
        while let Some((i, d2)) = stack.pop() {
            // A node as far as the best may still hold a tie of lower index.
            if d2 > best_d2 {
                continue;
            }
            let n = &self.bvh.nodes[i];
            if n.prim_count > 0 {
                *tests += u64::from(n.prim_count);
                for t in self.leaf_prims(i) {
                    if let Some(hit) = self.better_hit(p, t, best.as_ref(), best_d2) {
                        best_d2 = hit.distance2;
                        best = Some(hit);
                    }
                }
            } else {
                let l = n.first_index as usize;
                let (dl, dr) = (self.node_box[l].distance_squared(p), self.node_box[l + 1].distance_squared(p));
                // Push the farther child first so the nearer one is popped next.
                if dl < dr {
                    stack.push((l + 1, dr));
                    stack.push((l, dl));
                } else {
                    stack.push((l, dl));
                    stack.push((l + 1, dr));
                }
            }
        }
        best
    }

    /// Triangle `t`'s closest point to `p` if it beats `best` (or, with no
    /// best yet, lies within `sqrt(max_d2)`): nearer, or as near with a
    /// lower index.
    #[inline]
    fn better_hit(&self, p: DVec3, t: usize, best: Option<&Hit>, max_d2: f64) -> Option<Hit> {
        let [a, b, c] = self.tris[t];
        let (q, f) = closest_point_on_triangle(p, a, b, c);
        let dq = (p - q).length_squared();
        let better = match best {
            None => dq <= max_d2,
            Some(h) => dq < h.distance2 || (dq == h.distance2 && (t as u32) < h.triangle),
        };
        better.then_some(Hit { distance2: dq, point: q, triangle: t as u32, feature: f })
    }

    /// The triangles that lie within `sqrt(max_d2)` of `p`, as (squared
    /// distance, triangle) into `out` (cleared first, in no set order);
    /// `false`, with `out` unspecified, as soon as there are more than
    /// `limit`.
    pub fn triangles_within(&self, p: DVec3, max_d2: f64, limit: usize, out: &mut Vec<(f64, u32)>) -> bool {
        out.clear();
        if self.bvh.nodes.is_empty() {
            return true;
        }
        let mut stack: Vec<usize> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(i) = stack.pop() {
            if self.node_box[i].distance_squared(p) > max_d2 {
                continue;
            }
            let n = &self.bvh.nodes[i];
            if n.prim_count > 0 {
                for t in self.leaf_prims(i) {
                    let [a, b, c] = self.tris[t];
                    let (q, _) = closest_point_on_triangle(p, a, b, c);
                    let d2 = (p - q).length_squared();
                    if d2 <= max_d2 {
                        if out.len() == limit {
                            return false;
                        }
                        out.push((d2, t as u32));
                    }
                }
            } else {
                let l = n.first_index as usize;
                stack.push(l + 1);
                stack.push(l);
            }
        }
        true
    }

    /// The closest point of `p` among `triangles`: what
    /// [`closest`](Self::closest) gives wherever every triangle that can be
    /// nearest to `p` is in the list. `near[k]`, ascending, is triangle
    /// `k`'s distance from `centre`; the rest of the list is skipped once
    /// `near[k] − |p − centre|` (a lower bound of its distance from `p`)
    /// exceeds the best found, with a margin for round-off so that a tie
    /// of lower index is never skipped.
    pub fn closest_among(&self, p: DVec3, triangles: &[u32], near: &[f64], centre: DVec3) -> Option<Hit> {
        let offset = (p - centre).length();
        let mut best: Option<Hit> = None;
        for (k, &t) in triangles.iter().enumerate() {
            if let Some(b) = &best {
                let d = b.distance2.sqrt();
                if near[k] - offset > d + 1e-9 * (1.0 + d + offset + centre.abs().max_element()) {
                    break;
                }
            }
            if let Some(hit) = self.better_hit(p, t as usize, best.as_ref(), f64::INFINITY) {
                best = Some(hit);
            }
        }
        best
    }

    /// Pseudo-normal of the feature a hit lies on.
    fn pseudo_normal(&self, hit: &Hit) -> DVec3 {
        let t = hit.triangle as usize;
        match hit.feature {
            Feature::Face => self.face_normal[t],
            Feature::Edge(i) => self.edge_normal[t][i as usize],
            Feature::Vertex(i) => self.vertex_normal[self.corners[t][i as usize] as usize],
        }
    }

    /// Generalized winding number of the mesh at `p` (1 inside a closed,
    /// outward-oriented mesh, 0 outside), with far clusters approximated by
    /// their dipole.
    pub fn winding_number(&self, p: DVec3) -> f64 {
        if self.bvh.nodes.is_empty() {
            return 0.0;
        }
        let mut omega = 0.0;
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let w = &self.winding[i];
            let r = w.center - p;
            let d = r.length();
            if d > BETA * w.radius {
                omega += w.normal.dot(r) / (d * d * d);
                continue;
            }
            let n = &self.bvh.nodes[i];
            if n.prim_count > 0 {
                for t in self.leaf_prims(i) {
                    omega += solid_angle(self.tris[t], p);
                }
            } else {
                stack.push(n.first_index as usize);
                stack.push(n.first_index as usize + 1);
            }
        }
        omega / (4.0 * std::f64::consts::PI)
    }

    /// Whether the winding number says `p` is inside: its magnitude is
    /// over ½. The magnitude does not depend on the mesh's orientation, so
    /// an open mesh (whose components cannot be oriented by their volume)
    /// wound inward has the same inside as wound outward; a closed
    /// outward mesh has w = 1 inside and 0 outside either way.
    fn winding_inside(&self, p: DVec3) -> bool {
        self.winding_number(p).abs() > 0.5
    }

    /// Whether `p` is inside, given its closest hit (used by pseudo-normals).
    fn inside_with_hit(&self, p: DVec3, hit: &Hit) -> bool {
        match self.sign {
            SignMode::Winding => self.winding_inside(p),
            _ => (p - hit.point).dot(self.pseudo_normal(hit)) < 0.0,
        }
    }

    /// Whether `p`, a point farther than a voxel from the surface, is
    /// inside. Uses the winding number whatever the sign rule: away from the
    /// surface it is robust to self-intersections and stray orientation
    /// errors that pseudo-normals are not, and one wrong answer here would
    /// flip a whole region.
    pub fn inside_far(&self, p: DVec3) -> bool {
        self.winding_inside(p)
    }

    /// Whether `p` is inside the mesh under the current sign rule.
    pub fn inside(&self, p: DVec3) -> bool {
        match self.sign {
            SignMode::Winding => self.winding_inside(p),
            _ => self.closest(p).is_some_and(|h| self.inside_with_hit(p, &h)),
        }
    }

    /// Exact signed distance at `p` (negative inside).
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        match self.closest(p) {
            None => f64::INFINITY,
            Some(h) => {
                let d = h.distance2.sqrt();
                if self.inside_with_hit(p, &h) {
                    -d
                } else {
                    d
                }
            }
        }
    }
}

/// The BVH over `tris` and its node boxes in f64. The boxes are f32,
/// rounded outwards so they contain the f64 triangles. obvhs's fast build
/// (less search and reinsertion than its medium one) takes half the time
/// and, for our closest-point queries, gave a quarter faster whole runs.
/// Closest points do not depend on the tree's shape (ties go to the lowest
/// triangle index); the winding number's far-field sums do, by round-off
/// far below its ½ threshold.
fn build_bvh(tris: &[[DVec3; 3]]) -> (Bvh2, Vec<Aabb>) {
    let boxes: Vec<obvhs::aabb::Aabb> = tris
        .iter()
        .map(|t| {
            let b = Aabb::from_points(t.iter().copied());
            obvhs::aabb::Aabb::new(round_down(b.min), round_up(b.max))
        })
        .collect();
    let mut build_time = Duration::ZERO;
    let bvh = if boxes.is_empty() { Bvh2::default() } else { obvhs::bvh2::builder::build_bvh2(&boxes, BvhBuildParams::fast_build(), &mut build_time) };
    let node_box = bvh.nodes.iter().map(|n| Aabb::new(Vec3::from(n.aabb.min).as_dvec3(), Vec3::from(n.aabb.max).as_dvec3())).collect();
    (bvh, node_box)
}

/// Face normals, edge normals (the sum of the normals of the edge's
/// triangles, in triangle order) by triangle and edge, and angle-weighted
/// vertex normals (summed in triangle order) by vertex.
fn pseudo_normals(vertices: &[DVec3], triangles: &[[u32; 3]], tris: &[[DVec3; 3]]) -> (Vec<DVec3>, Vec<[DVec3; 3]>, Vec<DVec3>) {
    let (face_normal, angles): (Vec<DVec3>, Vec<[f64; 3]>) = tris
        .par_iter()
        .map(|p| {
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
            let angle = std::array::from_fn(|i| {
                let a = p[i];
                let e1 = (p[(i + 1) % 3] - a).normalize_or_zero();
                let e2 = (p[(i + 2) % 3] - a).normalize_or_zero();
                e1.dot(e2).clamp(-1.0, 1.0).acos()
            });
            (n, angle)
        })
        .unzip();
    let mut vertex_normal = vec![DVec3::ZERO; vertices.len()];
    for ((ids, angle), &n) in triangles.iter().zip(&angles).zip(&face_normal) {
        for i in 0..3 {
            vertex_normal[ids[i] as usize] += n * angle[i];
        }
    }
    drop(angles);
    let incidence = EdgeIncidence::new(triangles, vertices.len());
    let edge_normal = triangles
        .par_iter()
        .map(|ids| std::array::from_fn(|i| incidence.triangles_of(ids[i], ids[(i + 1) % 3]).fold(DVec3::ZERO, |s, t| s + face_normal[t as usize])))
        .collect();
    (face_normal, edge_normal, vertex_normal)
}

fn round_down(v: DVec3) -> Vec3A {
    Vec3A::new(f32_down(v.x), f32_down(v.y), f32_down(v.z))
}

fn round_up(v: DVec3) -> Vec3A {
    Vec3A::new(f32_up(v.x), f32_up(v.y), f32_up(v.z))
}

/// What one tile became: `N` is its lower node as computed, or as a sink
/// keeps it.
enum TileOut<N = LowerNode> {
    /// Nothing within the band: the whole tile is inside (true) or outside.
    Constant(bool),
    /// A lower node with leaves.
    Node(N),
}

/// A narrow-band level set as a stage gives it.
pub struct LevelSet {
    /// The tree: in memory, or its leaves in the spill file it was given.
    pub tree: TreeData,
    /// The stage's figures.
    pub stats: SdfStats,
    /// The voxels where it is ≤ 0 ([`VoxelSet::inside_of`]), taken from
    /// each tile as it was finished.
    pub inside: VoxelSet,
}

impl LevelSet {
    /// The tree in memory (a spilled one's leaves read back) and the
    /// figures. Fails only when reading the leaves back does.
    pub fn into_memory(self) -> Result<(Tree, SdfStats), StoreError> {
        Ok((self.tree.into_memory()?, self.stats))
    }
}

/// How a level-set tile is kept in a checkpoint: its kind (0 outside,
/// 1 inside, 2 a node), its figures (five u64, low word first), then for a
/// node [`LowerNode::words_with`] its own leaves; words that do not parse
/// read back as nothing, and the tile is computed again.
struct LevelSetFormat {
    kind: TileKind,
    background: f32,
}

impl TileFormat<(TileOut, SdfStats)> for LevelSetFormat {
    fn kind(&self) -> TileKind {
        self.kind
    }

    fn words(&self, (t, s): &(TileOut, SdfStats)) -> Vec<u32> {
        let stats = [s.tiles, s.leaves, s.active_voxels, s.evaluations, s.sign_queries];
        let mut w = vec![match t {
            TileOut::Constant(false) => 0,
            TileOut::Constant(true) => 1,
            TileOut::Node(_) => 2,
        }];
        w.extend(stats.iter().flat_map(|v| [*v as u32, (*v >> 32) as u32]));
        if let TileOut::Node(n) = t {
            w.extend(n.words_with(&n.children));
        }
        w
    }

    fn read(&self, origin: Coord, w: &[u32]) -> Option<(TileOut, SdfStats)> {
        if w.len() < 11 {
            return None;
        }
        let v = |i: usize| w[1 + 2 * i] as u64 | (w[2 + 2 * i] as u64) << 32;
        let s = SdfStats { tiles: v(0), leaves: v(1), active_voxels: v(2), evaluations: v(3), sign_queries: v(4) };
        let t = match (w[0], w.len()) {
            (0, 11) => TileOut::Constant(false),
            (1, 11) => TileOut::Constant(true),
            (2, _) => TileOut::Node(LowerNode::from_words(origin, self.background, &w[11..]).ok()?),
            _ => return None,
        };
        Some((t, s))
    }
}

/// The level-set stage's sink: takes each node's voxels ≤ 0 into the
/// inside set and counts its leaves and active voxels, then hands the node
/// to `nodes` (in memory or spilled).
struct LevelSetSink<S> {
    nodes: S,
    inside: Mutex<VoxelSet>,
}

impl<S: LowerSink> TileSink<(TileOut, SdfStats)> for LevelSetSink<S> {
    type Kept = (TileOut<S::Kept>, SdfStats);

    fn keep(&self, origin: Coord, (t, mut s): (TileOut, SdfStats)) -> Result<Self::Kept, StoreError> {
        let t = match t {
            TileOut::Constant(inside) => TileOut::Constant(inside),
            TileOut::Node(n) => {
                s.leaves += n.children.len() as u64;
                s.active_voxels +=
                    n.children.iter().map(|l| l.active.count_ones() as u64).sum::<u64>() + n.value_mask.count_ones() as u64 * (LEAF_DIM as u64).pow(3);
                // Each tile's inside blocks go into the set as soon as it is
                // done (a set does not depend on the order), not all into
                // one list first.
                let mut blocks = Vec::new();
                VoxelSet::inside_blocks_of_lower(&n, &mut blocks);
                let mut set = self.inside.lock().unwrap_or_else(|e| e.into_inner());
                for (b, m) in &blocks {
                    set.insert_block(*b, m);
                }
                drop(set);
                TileOut::Node(self.nodes.keep(origin, n)?)
            }
        };
        Ok((t, s))
    }
}

/// Runs `tile` over every tile of `spec` ([`tiles::run`]) and assembles
/// the level set, its nodes in memory or spilled as `storage` says.
fn assemble(
    spec: &GridSpec,
    background: f32,
    kind: TileKind,
    tile: impl Fn(Coord) -> (TileOut, SdfStats) + Sync,
    storage: &Storage<'_>,
    progress: &dyn Progress,
) -> Result<LevelSet, StoreError> {
    let format = LevelSetFormat { kind, background };
    match storage.spill {
        None => assemble_in(spec, &format, tile, InMemory, storage, progress),
        Some(spill) => assemble_in(spec, &format, tile, ToSpill(spill), storage, progress),
    }
}

/// [`assemble`] with the nodes going to `nodes`: the one fold of the
/// finished tiles into a tree, whichever sink kept them.
fn assemble_in<S: LowerSink>(
    spec: &GridSpec,
    format: &LevelSetFormat,
    tile: impl Fn(Coord) -> (TileOut, SdfStats) + Sync,
    nodes: S,
    storage: &Storage<'_>,
    progress: &dyn Progress,
) -> Result<LevelSet, StoreError> {
    let sink = LevelSetSink { nodes, inside: Mutex::new(VoxelSet::new()) };
    let ran = tiles::run(format, &spec.tiles(), tile, &sink, storage.checkpoint, progress)?;
    let mut inside = sink.inside.into_inner().unwrap_or_else(|e| e.into_inner());
    let background = format.background;
    let mut stats = SdfStats::default();
    let mut lowers = Vec::new();
    let mut inside_tiles = Vec::new();
    for (o, (t, s)) in ran.tiles {
        stats += s;
        stats.tiles += 1;
        match t {
            TileOut::Constant(true) => {
                inside_tiles.push((o, -background, false));
                inside.insert_region(o, LOWER_SPAN);
            }
            TileOut::Constant(false) => {}
            TileOut::Node(n) => lowers.push(n),
        }
    }
    let tree = sink.nodes.tree(background, lowers, &inside_tiles);
    debug_assert_eq!(stats.leaves, tree.as_ref().leaf_count() as u64);
    Ok(LevelSet { tree, stats, inside })
}

/// Assigns ±background to the slots without a leaf, one sign query per
/// 6-connected run of empty slots (see the module docs for why this is exact).
fn fill_empty_slots(origin: Coord, leaves: Vec<Leaf>, background: f32, mut inside_at: impl FnMut(Coord) -> bool, stats: &mut SdfStats) -> TileOut {
    let mut occupied = BitMask::<64>::new();
    for l in &leaves {
        occupied.set(lower_slot(l.origin), true);
    }
    let mut values = Box::new([0.0f32; LOWER_SLOTS]);
    let mut seen = occupied.clone();
    let mut queue = VecDeque::new();
    let mut any_inside = false;
    let mut any_outside = false;
    for start in 0..LOWER_SLOTS {
        if seen.get(start) {
            continue;
        }
        let c = slot_origin(origin, start);
        stats.sign_queries += 1;
        let inside = inside_at([c[0] + LEAF_DIM / 2, c[1] + LEAF_DIM / 2, c[2] + LEAF_DIM / 2]);
        any_inside |= inside;
        any_outside |= !inside;
        let v = if inside { -background } else { background };
        seen.set(start, true);
        queue.push_back(start);
        while let Some(s) = queue.pop_front() {
            values[s] = v;
            for nb in face_neighbours(s, 4) {
                if !seen.get(nb) {
                    seen.set(nb, true);
                    queue.push_back(nb);
                }
            }
        }
    }
    if leaves.is_empty() && !(any_inside && any_outside) {
        return TileOut::Constant(any_inside);
    }
    TileOut::Node(LowerNode::from_parts(origin, values, BitMask::new(), leaves))
}

fn slot_origin(origin: Coord, s: usize) -> Coord {
    [origin[0] + ((s >> 8) & 15) as i32 * LEAF_DIM, origin[1] + ((s >> 4) & 15) as i32 * LEAF_DIM, origin[2] + (s & 15) as i32 * LEAF_DIM]
}

/// Face neighbours of index `i` inside a cube of `1 << bits` cells a side,
/// indexed x-major (`x << 2·bits | y << bits | z`): a lower node's slots
/// (`bits` 4) or a leaf's voxels (`bits` 3).
fn face_neighbours(i: usize, bits: u32) -> impl Iterator<Item = usize> {
    let last = (1 << bits) - 1;
    let mut v = [usize::MAX; 6];
    for (axis, shift) in [2 * bits, bits, 0].into_iter().enumerate() {
        let c = (i >> shift) & last;
        if c > 0 {
            v[2 * axis] = i - (1 << shift);
        }
        if c < last {
            v[2 * axis + 1] = i + (1 << shift);
        }
    }
    v.into_iter().filter(|&n| n != usize::MAX)
}

/// Gives the inactive voxels of a leaf ±background with the sign of the
/// active voxel they connect to (exact for W ≥ 1, see module docs).
fn propagate_leaf_sign(leaf: &mut Leaf, background: f32) {
    let mut seen = leaf.active.clone();
    let mut queue: VecDeque<usize> = leaf.active.iter_ones().collect();
    while let Some(n) = queue.pop_front() {
        let v = if leaf.values[n] < 0.0 { -background } else { background };
        for m in face_neighbours(n, 3) {
            if !seen.get(m) {
                seen.set(m, true);
                leaf.values[m] = v;
                queue.push_back(m);
            }
        }
    }
}

/// The smallest magnitude of an inside value on a lattice of spacing `h`:
/// 2⁻¹⁰ voxel (at least the smallest normal f32).
pub fn inside_floor(h: f64) -> f32 {
    ((h / 1024.0) as f32).max(f32::MIN_POSITIVE)
}

/// The value a level set stores for the distance `v` of a voxel: a voxel
/// counts as inside when `v ≤ 0` (the solid is closed, so a voxel exactly
/// on its surface is in it), and it is written strictly below zero, at
/// least `floor` ([`inside_floor`]) below, because OpenVDB's mesher reads
/// inside as `< 0`.
#[inline]
pub fn strictly_inside(v: f32, floor: f32) -> f32 {
    if v <= 0.0 {
        v.min(-floor)
    } else {
        v
    }
}

/// Narrow-band level set of a mesh with half-width `half_width` voxels
/// (≥ 1), stored as `storage` says: each lower node's leaves written to
/// its spill file as soon as the node is computed, when it has one, and
/// every finished tile kept in its checkpoint (a tile the checkpoint
/// already holds is taken from it instead of computed). Fails only when
/// the spill does.
pub fn mesh_sdf(md: &MeshDistance, spec: &GridSpec, half_width: f64, storage: &Storage<'_>, progress: &dyn Progress) -> Result<LevelSet, StoreError> {
    let background = (half_width * spec.voxel_size) as f32;
    with_mesh_tiles(md, spec, half_width, |tile| assemble(spec, background, TileKind::Distance, tile, storage, progress))
}

/// Point–triangle tests that one voxel's search of the whole mesh
/// ([`MeshDistance::closest_within`]) is taken to cost, traversal
/// included: a leaf whose candidates would test more pairs than this per
/// voxel is searched voxel by voxel instead.
const SEARCH_COST: u64 = 64;

/// Calls `run` with the per-tile work of [`mesh_sdf`]: the lower node at an
/// origin, from the triangles binned to that tile.
fn with_mesh_tiles<R>(md: &MeshDistance, spec: &GridSpec, half_width: f64, run: impl FnOnce(&(dyn Fn(Coord) -> (TileOut, SdfStats) + Sync)) -> R) -> R {
    assert!(half_width >= 1.0, "half-width below one voxel");
    let h = spec.voxel_size;
    let band = half_width * h;
    let band2 = band * band;
    let background = band as f32;
    let floor = inside_floor(h);
    // Grown triangle boxes and their tile ranges. The slack keeps every
    // voxel whose computed distance is under the band inside its
    // triangle's box despite round-off, so the per-voxel search below
    // (over all triangles) and the per-triangle one agree.
    let slack = 1e-9 * (band + md.bounds.min.abs().max(md.bounds.max.abs()).max_element());
    let grown: Vec<Aabb> = md.tris.par_iter().map(|t| Aabb::from_points(t.iter().copied()).expand(band + slack)).collect();
    let mut per_tile: ahash::AHashMap<Coord, Vec<u32>> = ahash::AHashMap::new();
    for (t, b) in grown.iter().enumerate() {
        let (lo, hi) = index_range(b, h);
        if (0..3).any(|a| lo[a] > hi[a]) {
            continue;
        }
        let (tl, th) = (align(lo, LOWER_SPAN), align(hi, LOWER_SPAN));
        for x in (tl[0]..=th[0]).step_by(LOWER_SPAN as usize) {
            for y in (tl[1]..=th[1]).step_by(LOWER_SPAN as usize) {
                for z in (tl[2]..=th[2]).step_by(LOWER_SPAN as usize) {
                    per_tile.entry([x, y, z]).or_default().push(t as u32);
                }
            }
        }
    }
    // Largest distance from a leaf's centre to one of its voxels.
    let leaf_reach = 3.5 * 3f64.sqrt() * h;
    let inside_far = |c: Coord| md.inside_far(spec.world(c));

    run(&|origin| {
        let mut stats = SdfStats::default();
        let Some(list) = per_tile.get(&origin) else {
            stats.sign_queries += 1;
            let c = [origin[0] + LOWER_SPAN / 2, origin[1] + LOWER_SPAN / 2, origin[2] + LOWER_SPAN / 2];
            return (TileOut::Constant(inside_far(c)), stats);
        };
        // Bin the tile's triangles to its leaf slots.
        let mut slots: Vec<Vec<u32>> = vec![Vec::new(); LOWER_SLOTS];
        let tile_hi = [origin[0] + LOWER_SPAN - 1, origin[1] + LOWER_SPAN - 1, origin[2] + LOWER_SPAN - 1];
        for &t in list {
            let (mut lo, mut hi) = index_range(&grown[t as usize], h);
            for a in 0..3 {
                lo[a] = lo[a].max(origin[a]);
                hi[a] = hi[a].min(tile_hi[a]);
            }
            if (0..3).any(|a| lo[a] > hi[a]) {
                continue;
            }
            let [p0, p1, p2] = md.tris[t as usize];
            let (sl, sh) = (align(lo, LEAF_DIM), align(hi, LEAF_DIM));
            for x in (sl[0]..=sh[0]).step_by(LEAF_DIM as usize) {
                for y in (sl[1]..=sh[1]).step_by(LEAF_DIM as usize) {
                    for z in (sl[2]..=sh[2]).step_by(LEAF_DIM as usize) {
                        let centre = spec.world([x, y, z]) + DVec3::splat(3.5 * h);
                        let (q, _) = closest_point_on_triangle(centre, p0, p1, p2);
                        stats.evaluations += 1;
                        if (centre - q).length() <= band + leaf_reach + slack {
                            slots[lower_slot([x, y, z])].push(t);
                        }
                    }
                }
            }
        }
        // The tile's leaves in parallel too: a coarse lattice has one tile.
        let leaf_at = |s: usize, cand: &[u32]| -> (Option<Leaf>, u64) {
            let mut evaluations = 0;
            let lo_leaf = slot_origin(origin, s);
            let mut best_d2 = [band2; LEAF_VOXELS];
            let mut best_t = [u32::MAX; LEAF_VOXELS];
            // Each candidate over the voxels of its grown box in the leaf;
            // or, when that would test more pairs than a search per voxel
            // costs (coarse lattices, where many small triangles share a
            // voxel), a search of the whole mesh per voxel. Both give each
            // voxel the least (distance², triangle) under the band.
            let clipped = |t: u32| {
                let (mut lo, mut hi) = index_range(&grown[t as usize], h);
                for a in 0..3 {
                    lo[a] = lo[a].max(lo_leaf[a]);
                    hi[a] = hi[a].min(lo_leaf[a] + LEAF_DIM - 1);
                }
                (lo, hi)
            };
            let volume = |(lo, hi): ([i32; 3], [i32; 3])| -> u64 { (0..3).map(|a| (hi[a] - lo[a] + 1).max(0) as u64).product() };
            let pairs: u64 = cand.iter().map(|&t| volume(clipped(t))).sum();
            if pairs > SEARCH_COST * LEAF_VOXELS as u64 {
                for n in 0..LEAF_VOXELS {
                    let p = spec.world(leaf_voxel(lo_leaf, n));
                    if let Some(hit) = md.closest_counted(p, band2, &mut evaluations) {
                        if hit.distance2 < band2 {
                            best_d2[n] = hit.distance2;
                            best_t[n] = hit.triangle;
                        }
                    }
                }
            } else {
                for &t in cand {
                    let (lo, hi) = clipped(t);
                    let [p0, p1, p2] = md.tris[t as usize];
                    let bound = DistanceBound::new([p0, p1, p2], h);
                    for x in lo[0]..=hi[0] {
                        for y in lo[1]..=hi[1] {
                            for z in lo[2]..=hi[2] {
                                let p = spec.world([x, y, z]);
                                let n = leaf_offset([x, y, z]);
                                if bound.exceeds(p, best_d2[n]) {
                                    continue;
                                }
                                let (q, _) = closest_point_on_triangle(p, p0, p1, p2);
                                let d2 = (p - q).length_squared();
                                // In the band strictly (|d| < W·h, OpenVDB's
                                // convention); ties go to the lower triangle
                                // index, so the result does not depend on
                                // candidate order.
                                if d2 < band2 && (d2 < best_d2[n] || (d2 == best_d2[n] && t < best_t[n])) {
                                    best_d2[n] = d2;
                                    best_t[n] = t;
                                }
                            }
                        }
                    }
                }
                evaluations += pairs;
            }
            let mut leaf = Leaf::filled(lo_leaf, background);
            for n in 0..LEAF_VOXELS {
                let t = best_t[n];
                if t == u32::MAX {
                    continue;
                }
                let p = spec.world(leaf.coord(n));
                let [p0, p1, p2] = md.tris[t as usize];
                let (q, f) = closest_point_on_triangle(p, p0, p1, p2);
                let hit = Hit { distance2: best_d2[n], point: q, triangle: t, feature: f };
                let d = best_d2[n].sqrt();
                leaf.values[n] = strictly_inside(if md.inside_with_hit(p, &hit) { -d as f32 } else { d as f32 }, floor);
                leaf.active.set(n, true);
            }
            if leaf.active.is_empty() {
                return (None, evaluations);
            }
            propagate_leaf_sign(&mut leaf, background);
            (Some(leaf), evaluations)
        };
        let done: Vec<(Option<Leaf>, u64)> = slots.par_iter().enumerate().filter(|(_, c)| !c.is_empty()).map(|(s, c)| leaf_at(s, c)).collect();
        stats.evaluations += done.iter().map(|d| d.1).sum::<u64>();
        let leaves = done.into_iter().filter_map(|d| d.0).collect();
        (fill_empty_slots(origin, leaves, background, inside_far, &mut stats), stats)
    })
}

/// A lower bound of the distance from a point to a well-shaped triangle:
/// the larger of its distances to the triangle's plane and to its bounding
/// box, less a margin far above the rounding of either side (the closest
/// point [`closest_point_on_triangle`] computes lies in both, up to that
/// rounding). A sliver (its smallest angle's sine below 10⁻³, where the
/// computed normal and closest point lose accuracy) gets no bound.
struct DistanceBound {
    lo: DVec3,
    hi: DVec3,
    /// Unit normal and its offset n·a; `None` for a sliver.
    plane: Option<(DVec3, f64)>,
    margin: f64,
}

impl DistanceBound {
    fn new([a, b, c]: [DVec3; 3], h: f64) -> Self {
        let (lo, hi) = (a.min(b).min(c), a.max(b).max(c));
        let cross = (b - a).cross(c - a);
        let mut edges = [(b - a).length(), (c - b).length(), (a - c).length()];
        edges.sort_by(f64::total_cmp);
        let [_, e1, longest] = edges;
        // |cross| = 2·area = the product of the two longest edges times the
        // sine of the angle between them (the smallest angle's sine is no
        // larger).
        let plane = (cross.length() >= 1e-3 * e1 * longest && e1 > 0.0).then(|| {
            let n = cross.normalize();
            (n, n.dot(a))
        });
        let scale = lo.abs().max(hi.abs()).max_element();
        DistanceBound { lo, hi, plane, margin: 1e-6 * h + 1e-9 * longest + 1e-12 * scale }
    }

    /// True when the computed squared distance from `p` to the triangle
    /// is certainly above `d2` (so it cannot win against it, nor tie).
    #[inline]
    fn exceeds(&self, p: DVec3, d2: f64) -> bool {
        let Some((n, offset)) = self.plane else { return false };
        let outside = (self.lo - p).max(p - self.hi).max(DVec3::ZERO);
        let bound = outside.length().max((n.dot(p) - offset).abs()) - self.margin - 1e-12 * p.abs().max_element();
        bound > 0.0 && bound * bound > d2
    }
}

/// A scalar field that [`field_sdf`] samples: a signed distance (negative
/// inside) or any function with a known Lipschitz bound.
pub trait Field: Sync {
    /// Value at `p`.
    fn value(&self, p: DVec3) -> f64;

    /// An upper bound of |∇f|, used to rule out the band from one sample.
    fn lipschitz(&self) -> f64;

    /// Values at the 512 voxels of the leaf at `origin` (offset order).
    /// `centre_value` is the value at the leaf's centre and `reach` the
    /// largest centre-to-voxel distance; fields with a faster whole-leaf
    /// evaluation override this. The default samples voxel by voxel.
    /// [`field_sdf`] reads a value at least its band (half-width times the
    /// voxel size) from 0 only for its sign, so a field may give any value
    /// of that sign and magnitude there.
    fn leaf_values(&self, spec: &GridSpec, origin: Coord, centre_value: f64, reach: f64, out: &mut [f64; LEAF_VOXELS]) {
        let _ = (centre_value, reach);
        for (n, v) in out.iter_mut().enumerate() {
            let c = crate::tree::leaf_voxel(origin, n);
            *v = self.value(spec.world(c));
        }
    }

    /// The same field for the work on the lower node at `origin` alone,
    /// when the field has one of its own there (the medial zone maps its
    /// kernels per tile); `None`: this one.
    fn for_tile(&self, origin: Coord) -> Option<Box<dyn Field + '_>> {
        let _ = origin;
        None
    }

    /// The stage whose result is this field's level set: its tiles are
    /// kept and counted as that stage's, and its progress bears that
    /// stage's name (the distance stage unless overridden; the zone's
    /// field is [`TileKind::Zone`]).
    fn stage(&self) -> TileKind {
        TileKind::Distance
    }
}

/// A [`Field`] from a closure and its Lipschitz bound.
pub struct FnField<F> {
    /// The function.
    pub f: F,
    /// Upper bound of its gradient norm.
    pub lipschitz: f64,
}

impl<F: Fn(DVec3) -> f64 + Sync> Field for FnField<F> {
    fn value(&self, p: DVec3) -> f64 {
        (self.f)(p)
    }
    fn lipschitz(&self) -> f64 {
        self.lipschitz
    }
}

/// Narrow-band level set of a field (negative inside), stored as
/// `storage` says (as [`mesh_sdf`]); its tiles are [`Field::stage`]'s.
/// Tiles and leaves are skipped where |f(centre)| rules the band out
/// (|f(v)| ≥ |f(c)| − L·|v − c|). Fails only when the spill does.
pub fn field_sdf(field: &dyn Field, spec: &GridSpec, half_width: f64, storage: &Storage<'_>, progress: &dyn Progress) -> Result<LevelSet, StoreError> {
    assert!(half_width >= 1.0, "half-width below one voxel");
    let background = (half_width * spec.voxel_size) as f32;
    assemble(spec, background, field.stage(), field_tile(field, spec, half_width), storage, progress)
}

/// The per-tile work of [`field_sdf`]: the lower node at `origin`.
fn field_tile<'a>(field: &'a dyn Field, spec: &'a GridSpec, half_width: f64) -> impl Fn(Coord) -> (TileOut, SdfStats) + Sync + 'a {
    let h = spec.voxel_size;
    let band = half_width * h;
    let background = band as f32;
    let floor = inside_floor(h);
    let lipschitz = field.lipschitz();
    let leaf_reach = 3.5 * 3f64.sqrt() * h;
    let block_reach = 12.0 * 3f64.sqrt() * h;
    let tile_reach = 63.5 * 3f64.sqrt() * h;
    move |origin| {
        let local = field.for_tile(origin);
        let field = local.as_deref().unwrap_or(field);
        let mut stats = SdfStats::default();
        let centre = spec.world(origin) + DVec3::splat(63.5 * h);
        let fc = field.value(centre);
        stats.evaluations += 1;
        if fc.abs() > band + lipschitz * tile_reach {
            return (TileOut::Constant(fc < 0.0), stats);
        }
        // Blocks of 4³ leaves first: a block whose centre value rules the
        // band out for every leaf centre in it (those lie within
        // `block_reach` of it) decides its leaves whole, with its sign.
        let mut blocks = [None; 64];
        for (b, decided) in blocks.iter_mut().enumerate() {
            let lo = [origin[0] + 32 * (b >> 4) as i32, origin[1] + 32 * ((b >> 2) & 3) as i32, origin[2] + 32 * (b & 3) as i32];
            let fb = field.value(spec.world(lo) + DVec3::splat(15.5 * h));
            stats.evaluations += 1;
            if fb.abs() > band + lipschitz * (leaf_reach + block_reach) + 1e-9 * h {
                *decided = Some(fb < 0.0);
            }
        }
        let mut leaves = Vec::new();
        let mut slot_sign = vec![false; LOWER_SLOTS];
        let mut values = [0.0f64; LEAF_VOXELS];
        for (s, inside) in slot_sign.iter_mut().enumerate() {
            if let Some(sign) = blocks[(s >> 10 & 3) << 4 | (s >> 6 & 3) << 2 | (s >> 2 & 3)] {
                *inside = sign;
                continue;
            }
            let lo = slot_origin(origin, s);
            let c = spec.world(lo) + DVec3::splat(3.5 * h);
            let fc = field.value(c);
            stats.evaluations += 1;
            *inside = fc < 0.0;
            if fc.abs() > band + lipschitz * leaf_reach {
                continue;
            }
            field.leaf_values(spec, lo, fc, leaf_reach, &mut values);
            let mut leaf = Leaf::filled(lo, background);
            for (n, &d) in values.iter().enumerate() {
                if d.abs() < band {
                    leaf.values[n] = strictly_inside(d as f32, floor);
                    leaf.active.set(n, true);
                } else {
                    leaf.values[n] = if d < 0.0 { -background } else { background };
                }
            }
            stats.evaluations += LEAF_VOXELS as u64;
            if !leaf.active.is_empty() {
                leaves.push(leaf);
            }
        }
        let out = fill_empty_slots(origin, leaves, background, |c| slot_sign[lower_slot(c)], &mut stats);
        stats.sign_queries = 0;
        (out, stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_distance_bound_never_passes_over_the_computed_distance() {
        // Triangles of every shape (slivers and needles included), near
        // and far from the origin, and points near their planes, edges and
        // corners: the bound may pass over a triangle for a squared
        // distance d2 only when the computed one is above d2, so never for
        // the computed one itself.
        let mut s = crate::test_util::Rng::new(17);
        let mut bounded = 0;
        for i in 0..20_000 {
            let offset = DVec3::splat([0.0, 1.0, 1e3, 1e6][i % 4]);
            let scale = [1e-3, 1.0, 1e2][i % 3];
            let pt = |s: &mut crate::test_util::Rng| DVec3::new(s.range(-1.0, 1.0), s.range(-1.0, 1.0), s.range(-1.0, 1.0));
            let a = pt(&mut s) * scale;
            let b = a + pt(&mut s) * scale;
            let thin = [1.0, 1e-2, 1e-4, 1e-8][i / 4 % 4];
            let c = a + (b - a) * s.unit() + pt(&mut s) * scale * thin;
            let [a, b, c] = [a + offset, b + offset, c + offset];
            let h = scale * [1e-3, 1e-2, 0.1][i % 3];
            let bound = DistanceBound::new([a, b, c], h);
            for k in 0..20 {
                let on = a + (b - a) * s.unit() + (c - a) * s.unit() * 0.5;
                let p = on + pt(&mut s) * scale * [1e-9, 1e-6, 1e-3, 0.1, 1.0][k % 5];
                let (q, _) = crate::geom::closest_point_on_triangle(p, a, b, c);
                let d2 = (p - q).length_squared();
                assert!(!bound.exceeds(p, d2), "passed over its own distance: {a} {b} {c} at {p}");
                if bound.exceeds(p, d2 * 0.5) {
                    bounded += 1;
                }
            }
        }
        // The bound must do its work: most far points are passed over.
        assert!(bounded > 50_000, "only {bounded} points bounded");
    }

    /// An octahedron |x|+|y|+|z| = 1, closed and outward oriented.
    fn octahedron() -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let v = vec![DVec3::X, -DVec3::X, DVec3::Y, -DVec3::Y, DVec3::Z, -DVec3::Z];
        let mut t = Vec::new();
        for (x, y, z) in [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)] {
            t.push([x, y, z]);
        }
        (v, t)
    }

    #[test]
    fn octahedron_distance_and_sign() {
        let (v, t) = octahedron();
        for mode in [SignMode::PseudoNormal, SignMode::Winding] {
            let md = MeshDistance::new(&v, &t, mode, true);
            for p in [DVec3::ZERO, DVec3::new(0.1, 0.2, -0.3), DVec3::new(2.0, 0.0, 0.0), DVec3::new(0.5, 0.5, 0.5)] {
                let exact = (p.x.abs() + p.y.abs() + p.z.abs() - 1.0) / 3f64.sqrt();
                let sd = md.signed_distance(p);
                if exact.abs() > 1e-9 && p.abs().min_element() > 0.0 {
                    assert!((sd - exact).abs() < 1e-12, "{mode}: {p} {sd} vs {exact}");
                }
                assert_eq!(sd < 0.0, exact < 0.0, "{mode}: sign at {p}");
            }
            assert!((md.winding_number(DVec3::new(0.1, 0.1, 0.1)) - 1.0).abs() < 1e-9);
            assert!(md.winding_number(DVec3::new(3.0, 1.0, 0.0)).abs() < 1e-2);
        }
    }

    /// Equidistant triangles go to the lowest index whatever the bound and
    /// the traversal; a cell's candidate list (`triangles_within`, nearest
    /// first) gives the same hit as the full search at points in its ball.
    #[test]
    fn ties_go_to_the_lowest_index_and_candidates_agree() {
        let (v, t) = octahedron();
        // Every triangle twice: each point ties between a triangle and its copy.
        let doubled: Vec<[u32; 3]> = t.iter().chain(t.iter()).copied().collect();
        let md = MeshDistance::new(&v, &doubled, SignMode::Winding, false);
        let mut rng = crate::test_util::Rng::new(5);
        let mut found = Vec::new();
        for _ in 0..500 {
            let p = DVec3::new(rng.range(-1.5, 1.5), rng.range(-1.5, 1.5), rng.range(-1.5, 1.5));
            let hit = md.closest(p).unwrap();
            assert!(hit.triangle < 8, "the original, not its copy, at {p}");
            // The octahedron's centre ties between all eight faces.
            assert_eq!(md.closest(DVec3::ZERO).unwrap().triangle, 0);
            let bounded = md.closest_within(p, hit.distance2 * (1.0 + 1e-9)).unwrap();
            assert_eq!((bounded.triangle, bounded.point), (hit.triangle, hit.point), "bounded search at {p}");
            // Candidates of a ball around p, as the medial stage finds them.
            let radius = rng.range(0.0, 0.3);
            let reach = hit.distance2.sqrt() + 2.0 * radius;
            assert!(md.triangles_within(p, reach * reach * (1.0 + 1e-9), 16, &mut found));
            let brute: Vec<u32> = (0..16)
                .filter(|&i| {
                    let [a, b, c] = md.tris[i as usize];
                    (p - closest_point_on_triangle(p, a, b, c).0).length_squared() <= reach * reach * (1.0 + 1e-9)
                })
                .collect();
            let mut ids: Vec<u32> = found.iter().map(|f| f.1).collect();
            ids.sort_unstable();
            assert_eq!(ids, brute, "triangles within reach of {p}");
            found.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let ids: Vec<u32> = found.iter().map(|f| f.1).collect();
            let near: Vec<f64> = found.iter().map(|f| f.0.sqrt()).collect();
            for _ in 0..10 {
                let x = p + DVec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)).clamp_length_max(1.0) * radius;
                let (full, among) = (md.closest(x).unwrap(), md.closest_among(x, &ids, &near, p).unwrap());
                assert_eq!((among.triangle, among.point, among.distance2), (full.triangle, full.point, full.distance2), "at {x}");
            }
        }
        // Too many: the list gives up.
        assert!(!md.triangles_within(DVec3::ZERO, 4.0, 15, &mut found));
    }

    #[test]
    fn tiles_cover_domain() {
        let spec = GridSpec { voxel_size: 1.0, min: [-3, 0, 0], max: [130, 5, 5] };
        assert_eq!(spec.tiles(), vec![[-128, 0, 0], [0, 0, 0], [128, 0, 0]]);
    }
}
