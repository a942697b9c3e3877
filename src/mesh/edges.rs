//! Which triangles meet at each edge: one counting sort of the
//! (edge, triangle) pairs that the checks of [`super::load`], component
//! orientation and the distance stage's edge normals all read.

use super::*;

/// Every (undirected edge, triangle) pair of a mesh, bucketed by the
/// edge's lower vertex and sorted within, so the triangles of one edge are
/// adjacent and in increasing order, and edges come in increasing key order.
pub struct EdgeIncidence {
    /// Where each lower vertex's entries begin in `entries` (one more
    /// than there are vertices).
    starts: Vec<u32>,
    /// (higher vertex, triangle), sorted within each bucket.
    entries: Vec<(u32, u32)>,
}

impl EdgeIncidence {
    /// Buckets the edges of `triangles` (corners `< vertices`, distinct)
    /// with a counting sort: linear in the number of triangles.
    pub fn new(triangles: &[[u32; 3]], vertices: usize) -> Self {
        let edge = |tri: &[u32; 3], k: usize| {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            (a.min(b), a.max(b))
        };
        let mut starts = vec![0u32; vertices + 1];
        for tri in triangles {
            for k in 0..3 {
                starts[edge(tri, k).0 as usize + 1] += 1;
            }
        }
        for v in 0..vertices {
            starts[v + 1] += starts[v];
        }
        let mut fill = starts.clone();
        let mut entries = vec![(0u32, 0u32); 3 * triangles.len()];
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (lo, hi) = edge(tri, k);
                entries[fill[lo as usize] as usize] = (hi, t as u32);
                fill[lo as usize] += 1;
            }
        }
        drop(fill);
        // Buckets hold a handful of entries each (a vertex's edges): sorted
        // in runs of whole buckets, one task a run.
        const RUN: usize = 4096;
        let mut runs: Vec<(usize, &mut [(u32, u32)])> = Vec::with_capacity(vertices / RUN + 1);
        let mut rest = &mut entries[..];
        for first in (0..vertices).step_by(RUN) {
            let last = (first + RUN).min(vertices);
            let (run, tail) = rest.split_at_mut((starts[last] - starts[first]) as usize);
            runs.push((first, run));
            rest = tail;
        }
        runs.into_par_iter().for_each(|(first, run)| {
            let base = starts[first];
            for v in first..(first + RUN).min(vertices) {
                run[(starts[v] - base) as usize..(starts[v + 1] - base) as usize].sort_unstable();
            }
        });
        EdgeIncidence { starts, entries }
    }

    /// The (higher vertex, triangle) entries of the edges whose lower
    /// vertex is `lo`.
    fn bucket(&self, lo: usize) -> &[(u32, u32)] {
        &self.entries[self.starts[lo] as usize..self.starts[lo + 1] as usize]
    }

    /// The triangles of each edge, in increasing key order: the edge's key
    /// and its (higher vertex, triangle) entries, triangles increasing.
    pub fn groups(&self) -> impl Iterator<Item = (u64, &[(u32, u32)])> + '_ {
        (0..self.starts.len() - 1).flat_map(move |lo| self.bucket(lo).chunk_by(|x, y| x.0 == y.0).map(move |g| ((lo as u64) << 32 | u64::from(g[0].0), g)))
    }

    /// The triangles of edge `{a, b}`, in increasing order.
    pub fn triangles_of(&self, a: u32, b: u32) -> impl Iterator<Item = u32> + '_ {
        let (lo, hi) = (a.min(b) as usize, a.max(b));
        let bucket = self.bucket(lo);
        let from = bucket.partition_point(|e| e.0 < hi);
        bucket[from..].iter().take_while(move |e| e.0 == hi).map(|e| e.1)
    }

    /// How the edges are shared, with `triangles` giving the directions
    /// (the triangles the incidence was made of, possibly reoriented).
    pub fn report(&self, triangles: &[[u32; 3]]) -> EdgeReport {
        let mut report = EdgeReport::default();
        for (key, group) in self.groups() {
            report.edges += 1;
            match group.len() {
                1 => report.boundary_edges += 1,
                2 if runs_up(triangles, key, group[0].1) == runs_up(triangles, key, group[1].1) => {
                    report.inconsistent_edges += 1;
                }
                2 => {}
                _ => report.non_manifold_edges += 1,
            }
        }
        report
    }

    /// The triangles with the same three corners (in any order: a copy, or
    /// the same triangle facing the other way) as one of lower index, in
    /// increasing order. Two triangles of an edge are such a pair when
    /// their third corners agree; each pair is compared at one edge only,
    /// the one joining its two lowest corners.
    pub fn later_duplicates(&self, triangles: &[[u32; 3]]) -> Vec<u32> {
        let third = |lo: u32, hi: u32, t: u32| {
            let [a, b, c] = triangles[t as usize];
            (u64::from(a) + u64::from(b) + u64::from(c) - u64::from(lo) - u64::from(hi)) as u32
        };
        let mut later: Vec<u32> = (0..self.starts.len() - 1)
            .into_par_iter()
            .with_min_len(1024)
            .flat_map_iter(|lo| {
                let mut found = Vec::new();
                for group in self.bucket(lo).chunk_by(|x, y| x.0 == y.0).filter(|g| g.len() > 1) {
                    let hi = group[0].0;
                    let lowest = |&(_, t): &(u32, u32)| Some((third(lo as u32, hi, t), t)).filter(|&(z, _)| z > hi);
                    if let [x, y] = group {
                        // Increasing triangles: `y` is the later one.
                        if let (Some((zx, _)), Some((zy, ty))) = (lowest(x), lowest(y)) {
                            if zx == zy {
                                found.push(ty);
                            }
                        }
                        continue;
                    }
                    let mut keyed: Vec<(u32, u32)> = group.iter().filter_map(lowest).collect();
                    keyed.sort_unstable();
                    found.extend(keyed.windows(2).filter(|w| w[0].0 == w[1].0).map(|w| w[1].1));
                }
                found
            })
            .collect();
        later.par_sort_unstable();
        later
    }

    /// [`folded_edges`] of the mesh the incidence was made of.
    pub fn folded(&self, mesh: &Mesh) -> usize {
        let normal = |t: u32| {
            let [a, b, c] = mesh.triangle(t as usize);
            (b - a).cross(c - a).normalize_or_zero()
        };
        (0..self.starts.len() - 1)
            .into_par_iter()
            .with_min_len(1024)
            .map(|lo| {
                let two = self.bucket(lo).chunk_by(|x, y| x.0 == y.0).filter_map(|g| match g {
                    [x, y] => Some((x.1, y.1)),
                    _ => None,
                });
                two.filter(|&(s, t)| normal(s).dot(normal(t)) < -0.95).count()
            })
            .sum()
    }
}

/// Whether triangle `t` runs along edge `key` from the lower vertex index
/// to the higher.
#[inline]
pub(crate) fn runs_up(triangles: &[[u32; 3]], key: u64, t: u32) -> bool {
    let lo = (key >> 32) as u32;
    let tri = triangles[t as usize];
    let k = tri.iter().position(|&v| v == lo).unwrap_or(0);
    u64::from(tri[(k + 1) % 3]) == key & 0xffff_ffff
}

/// Edge topology of a triangle mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EdgeReport {
    /// Distinct undirected edges.
    pub edges: usize,
    /// Edges of exactly one triangle.
    pub boundary_edges: usize,
    /// Edges of three or more triangles.
    pub non_manifold_edges: usize,
    /// Edges of two triangles that run along them in the same direction.
    pub inconsistent_edges: usize,
}

impl EdgeReport {
    /// Every edge is shared by exactly two triangles with opposite
    /// orientation (vacuously true for an empty mesh).
    pub fn is_closed_manifold(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.inconsistent_edges == 0
    }
}

/// Counts edges by how many triangles share them and how those run along
/// them (triangles with a repeated corner are not expected).
pub fn edge_report(mesh: &Mesh) -> EdgeReport {
    EdgeIncidence::new(&mesh.triangles, mesh.vertices.len()).report(&mesh.triangles)
}

/// Edges where the two triangles fold back onto each other (their normals
/// nearly opposite, dihedral angle under about 18°): the sign of such a
/// closed mesh is not safe with pseudo-normals, as happens when noise flips
/// small triangles.
pub fn folded_edges(mesh: &Mesh) -> usize {
    EdgeIncidence::new(&mesh.triangles, mesh.vertices.len()).folded(mesh)
}
