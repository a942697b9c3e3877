//! Deterministic triangle meshes for tests and benchmarks: subdivided
//! icospheres and a parametric torus, closed and outward oriented.

use std::collections::HashMap;

use glam::DVec3;

/// Vertices and triangles (indices into the vertices).
pub type TriMesh = (Vec<DVec3>, Vec<[u32; 3]>);

/// Unit icosphere: an icosahedron subdivided `level` times (20·4^level
/// triangles), vertices projected to the unit sphere.
pub fn icosphere(level: u32) -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<DVec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| DVec3::new(x, y, z).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        for [a, b, c] in f {
            let mut m = |i: u32, j: u32| {
                *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                    v.push(((v[i as usize] + v[j as usize]) * 0.5).normalize());
                    (v.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    (v, f)
}

/// Torus about the z axis with radii `big` and `small`, `nu × nv` quads
/// split into triangles.
pub fn torus(big: f64, small: f64, nu: u32, nv: u32) -> TriMesh {
    let mut v = Vec::with_capacity((nu * nv) as usize);
    for i in 0..nu {
        let u = i as f64 / nu as f64 * std::f64::consts::TAU;
        for j in 0..nv {
            let w = j as f64 / nv as f64 * std::f64::consts::TAU;
            let r = big + small * w.cos();
            v.push(DVec3::new(r * u.cos(), r * u.sin(), small * w.sin()));
        }
    }
    let id = |i: u32, j: u32| (i % nu) * nv + (j % nv);
    let mut f = Vec::with_capacity((2 * nu * nv) as usize);
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            f.push([a, b, c]);
            f.push([a, c, d]);
        }
    }
    (v, f)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume((v, f): &TriMesh) -> f64 {
        f.iter().map(|t| v[t[0] as usize].dot(v[t[1] as usize].cross(v[t[2] as usize])) / 6.0).sum()
    }

    #[test]
    fn outward_and_closed() {
        let s = icosphere(3);
        assert_eq!(s.1.len(), 1280);
        let vs = volume(&s);
        assert!(vs > 0.0 && (vs - 4.0 / 3.0 * std::f64::consts::PI).abs() < 0.05);
        let t = torus(1.0, 0.35, 64, 32);
        let vt = volume(&t);
        let exact = 2.0 * std::f64::consts::PI.powi(2) * 0.35 * 0.35;
        assert!(vt > 0.0 && (vt - exact).abs() / exact < 0.02, "{vt} vs {exact}");
    }
}
