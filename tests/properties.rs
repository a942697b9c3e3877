//! Property tests (proptest): the exact point–triangle kernel, and trees
//! through our VDB writer and reader.

use glam::DVec3;
use medzone::geom::closest_point_on_triangle;
use medzone::tree::Tree;
use medzone::vdb::{read_from, write_to, Codec, Grid, GridClass, Transform, WriteOptions};
use proptest::prelude::*;

fn point() -> impl Strategy<Value = DVec3> {
    (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0).prop_map(|(x, y, z)| DVec3::new(x, y, z))
}

proptest! {
    /// The closest point lies on the triangle and no point of the triangle is closer.
    #[test]
    fn closest_point_is_closest(p in point(), a in point(), b in point(), c in point(), u in 0.0f64..1.0, v in 0.0f64..1.0) {
        let (q, _) = closest_point_on_triangle(p, a, b, c);
        let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
        let other = a + (b - a) * u + (c - a) * v;
        let scale = 1.0 + p.length() + a.length() + b.length() + c.length();
        prop_assert!((p - q).length() <= (p - other).length() + 1e-9 * scale);
        // q is on the triangle's plane span: its barycentric residual is tiny.
        let n = (b - a).cross(c - a);
        if n.length() > 1e-6 {
            prop_assert!((q - a).dot(n.normalize()).abs() <= 1e-9 * scale);
        }
    }

    /// Any set of voxels with any values survives a write and a read, for every codec.
    #[test]
    fn vdb_round_trip(voxels in prop::collection::vec(((-300i32..300, -300i32..300, -300i32..300), -5.0f32..5.0, any::<bool>()), 1..200),
                      codec in prop_oneof![Just(Codec::None), Just(Codec::Zip), Just(Codec::Blosc)]) {
        let mut tree = Tree::new(0.5);
        for ((x, y, z), v, active) in &voxels {
            tree.set_voxel([*x, *y, *z], *v, *active);
        }
        let grid = Grid { name: "g".into(), class: GridClass::Unknown, transform: Transform::uniform(0.1), tree, metadata: vec![] };
        let mut bytes = std::io::Cursor::new(Vec::new());
        write_to(&mut bytes, &[&grid], &WriteOptions { codec, ..WriteOptions::default() }).unwrap();
        bytes.set_position(0);
        let back = read_from(&mut bytes).unwrap();
        let t = back.grids[0].tree.as_ref().unwrap();
        for ((x, y, z), _, _) in &voxels {
            let c = [*x, *y, *z];
            prop_assert_eq!(t.probe(c), grid.tree.probe(c));
        }
        prop_assert_eq!(t.active_voxel_count(), grid.tree.active_voxel_count());
    }
}
