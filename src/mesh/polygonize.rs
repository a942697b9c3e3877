//! Marching tetrahedra: a closed, consistently oriented mesh of an
//! implicit function's zero set.

use super::*;
use std::collections::HashMap;

/// The six Kuhn tetrahedra of a cube around its diagonal 0–7, each listed in
/// positive orientation. Corner `c` of a cube sits at offset
/// `(c & 1, c >> 1 & 1, c >> 2 & 1)`.
pub(crate) const KUHN: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 3, 2, 7], [0, 5, 1, 7], [0, 6, 4, 7]];

/// For each corner of a positively oriented tetrahedron, the other three in
/// the order whose normal points away from it.
const OPPOSITE: [[usize; 3]; 4] = [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]];

/// Edge vertices stay this fraction of the edge away from its ends, so no
/// two vertices coincide and no triangle has zero area.
const EDGE_MARGIN: f64 = 1e-4;

/// Marching tetrahedra: a watertight, consistently oriented (outward
/// normals, `f < 0` inside) triangle mesh of the zero set of `f`.
///
/// `f` is sampled at the corners of cubes of side `cell` covering `bounds`
/// padded by one cell, in parallel over z-slabs; the output does not depend
/// on the thread count. Samples on the outer layer of that grid count as
/// outside (`f == 0` and NaN do too), so the mesh is closed even where the
/// solid reaches past `bounds`. Each cube is split into six Kuhn tetrahedra
/// and vertices on shared edges are shared, so the result is a closed
/// manifold. Edge vertices stay 1e-4 of an edge away from grid corners, so
/// none coincide and no triangle has zero area: none needs dropping.
///
/// # Panics
/// If `cell` is not positive and finite, `bounds` is not finite, or the
/// grid or mesh is too large to index.
pub fn polygonize(f: &(dyn Fn(DVec3) -> f64 + Sync), bounds: Aabb, cell: f64) -> Mesh {
    assert!(cell.is_finite() && cell > 0.0, "polygonize: cell must be positive and finite, not {cell}");
    if bounds.is_empty() {
        return Mesh::default();
    }
    assert!(bounds.min.is_finite() && bounds.max.is_finite(), "polygonize: bounds must be finite");
    let cells = (bounds.size() / cell).ceil() + 2.0;
    // Edge keys are corner ids times 8.
    assert!((cells + 1.0).element_product() * 8.0 < u64::MAX as f64, "polygonize: a {cells} cell grid is too large");
    let cells = cells.to_array().map(|n| n as usize);
    let [nx, ny, nz] = cells;
    let layer_len = (nx + 1) * (ny + 1);
    let grid = Grid { origin: bounds.min - DVec3::splat(cell), cell, cells };

    let sample_layer = |k: usize| -> Vec<f64> {
        let mut values = Vec::with_capacity(layer_len);
        for j in 0..=ny {
            for i in 0..=nx {
                let v = f(grid.corner([i, j, k]));
                let v = if v.is_nan() { f64::MAX } else { v.clamp(-f64::MAX, f64::MAX) };
                let outer = i == 0 || j == 0 || k == 0 || i == nx || j == ny || k == nz;
                values.push(if outer { v.abs() } else { v });
            }
        }
        values
    };

    let mut marcher = Marcher { grid, edges: HashMap::new(), mesh: Mesh::default() };
    let batch = 2 * rayon::current_num_threads().max(1);
    let mut lower = sample_layer(0);
    let mut k = 0;
    while k < nz {
        let end = (k + batch).min(nz);
        let uppers: Vec<Vec<f64>> = (k + 1..=end).into_par_iter().map(&sample_layer).collect();
        for upper in uppers {
            marcher.layer(k, &lower, &upper);
            lower = upper;
            k += 1;
        }
    }
    marcher.mesh
}

/// The sampling grid: `cells[a]` cubes of side `cell` along each axis.
#[derive(Clone, Copy)]
struct Grid {
    origin: DVec3,
    cell: f64,
    cells: [usize; 3],
}

impl Grid {
    fn corner(&self, [i, j, k]: [usize; 3]) -> DVec3 {
        self.origin + self.cell * DVec3::new(i as f64, j as f64, k as f64)
    }

    /// Corner `c` (0..8) of the cube whose lowest corner is `cube`.
    fn cube_corner(cube: [usize; 3], c: usize) -> [usize; 3] {
        [cube[0] + (c & 1), cube[1] + (c >> 1 & 1), cube[2] + (c >> 2 & 1)]
    }

    fn corner_id(&self, [i, j, k]: [usize; 3]) -> u64 {
        let [nx, ny, _] = self.cells;
        (i + (nx + 1) * (j + (ny + 1) * k)) as u64
    }
}

/// The surface inside one positively oriented tetrahedron whose corners
/// are `inside` or not: `n` triangles (0, 1 or 2), facing outward, on the
/// vertices `edge(a, b)` gives for its crossed edges (corner `a` to corner
/// `b`), asked for in a fixed order.
pub(crate) fn tetrahedron_surface(inside: [bool; 4], mut edge: impl FnMut(usize, usize) -> u32) -> ([[u32; 3]; 2], usize) {
    let count = inside.iter().filter(|&&b| b).count();
    match count {
        1 | 3 => {
            // The lone corner; the triangle faces away from it if it is inside.
            let Some(lone) = inside.iter().position(|&b| b == (count == 1)) else { return ([[0; 3]; 2], 0) };
            let [a, b, c] = OPPOSITE[lone];
            let (p, q, r) = (edge(lone, a), edge(lone, b), edge(lone, c));
            let triangle = if count == 1 { [p, q, r] } else { [p, r, q] };
            ([triangle, [0; 3]], 1)
        }
        2 => {
            // (a, b) inside and (c, d) outside, as an even permutation of
            // the corners; the quad ac–ad–bd–bc then faces outward.
            let mut order = (0..4).filter(|&c| inside[c]).chain((0..4).filter(|&c| !inside[c]));
            let mut next = || order.next().unwrap_or_default();
            let (a, b, mut c, mut d) = (next(), next(), next(), next());
            if ((a > c) as u8 + (a > d) as u8 + (b > c) as u8 + (b > d) as u8) % 2 == 1 {
                std::mem::swap(&mut c, &mut d);
            }
            let (ac, ad, bd, bc) = (edge(a, c), edge(a, d), edge(b, d), edge(b, c));
            ([[ac, ad, bd], [ac, bd, bc]], 2)
        }
        _ => ([[0; 3]; 2], 0),
    }
}

/// Sequential marching state: edge-keyed vertex sharing and the output.
struct Marcher {
    grid: Grid,
    /// Vertex on each crossed edge whose lower end is in the current or next
    /// corner layer, keyed by `lower corner id * 8 + direction bits`.
    edges: HashMap<u64, u32>,
    mesh: Mesh,
}

impl Marcher {
    /// Polygonizes the cubes between corner layers `k` and `k + 1`.
    fn layer(&mut self, k: usize, lower: &[f64], upper: &[f64]) {
        let [nx, ny, _] = self.grid.cells;
        for j in 0..ny {
            for i in 0..nx {
                let v: [f64; 8] = std::array::from_fn(|c| {
                    let layer = if c & 4 == 0 { lower } else { upper };
                    layer[i + (c & 1) + (j + (c >> 1 & 1)) * (nx + 1)]
                });
                let inside = v.iter().filter(|&&x| x < 0.0).count();
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tet in &KUHN {
                    self.tetrahedron([i, j, k], tet, &v);
                }
            }
        }
        // Edges of later cubes all start in layer k + 1 or above.
        let layer_len = ((nx + 1) * (ny + 1)) as u64;
        self.edges.retain(|&key, _| (key >> 3) / layer_len > k as u64);
    }

    /// Emits the surface inside one tetrahedron (cube corners `tet`).
    fn tetrahedron(&mut self, cube: [usize; 3], tet: &[usize; 4], v: &[f64; 8]) {
        let inside = tet.map(|c| v[c] < 0.0);
        let (triangles, n) = tetrahedron_surface(inside, |a, b| self.edge_vertex(cube, tet[a], tet[b], v));
        self.mesh.triangles.extend_from_slice(&triangles[..n]);
    }

    /// The shared vertex where the edge between cube corners `ca` and `cb`
    /// (one inside, one outside) crosses zero.
    fn edge_vertex(&mut self, cube: [usize; 3], ca: usize, cb: usize, v: &[f64; 8]) -> u32 {
        // Kuhn edges join corners whose offsets are nested bit sets.
        let (lo, hi) = if ca & cb == ca { (ca, cb) } else { (cb, ca) };
        let key = (self.grid.corner_id(Grid::cube_corner(cube, lo)) << 3) | (hi ^ lo) as u64;
        if let Some(&index) = self.edges.get(&key) {
            return index;
        }
        let (inner, outer) = if v[ca] < 0.0 { (ca, cb) } else { (cb, ca) };
        let t = (v[inner] / (v[inner] - v[outer])).clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN);
        let p = self.grid.corner(Grid::cube_corner(cube, inner));
        let q = self.grid.corner(Grid::cube_corner(cube, outer));
        let index = u32::try_from(self.mesh.vertices.len()).expect("polygonize: more than 2^32 vertices");
        self.mesh.vertices.push(p + (q - p) * t);
        self.edges.insert(key, index);
        index
    }
}
