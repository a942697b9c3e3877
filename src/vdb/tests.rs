//! Unit tests of the VDB writer and reader (round trips, determinism,
//! metadata, robustness). Cross-checks against OpenVDB itself live in
//! `tests/openvdb_crosscheck.rs`.

use super::*;
use crate::tree::*;
use std::io::Cursor;

/// A small deterministic generator (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A leaf with the given inactive pattern and some active voxels.
fn leaf(origin: Coord, bg: f32, pattern: u32, rng: &mut Rng) -> Leaf {
    let mut l = Leaf::filled(origin, bg);
    for n in 0..LEAF_VOXELS {
        l.values[n] = match pattern {
            0 => bg,
            1 => -bg,
            2 => 0.5,
            3 => {
                if n % 3 == 0 {
                    -bg
                } else {
                    bg
                }
            }
            4 => {
                if n % 5 == 0 {
                    0.25
                } else {
                    bg
                }
            }
            5 => {
                if n % 2 == 0 {
                    0.25
                } else {
                    -0.75
                }
            }
            _ => rng.unit() - 0.5, // many distinct inactive values
        };
    }
    let k = rng.below(200) as usize;
    for _ in 0..k {
        let n = rng.below(LEAF_VOXELS as u64) as usize;
        l.active.set(n, true);
        l.values[n] = (rng.unit() * 2.0 - 1.0) * bg;
    }
    if pattern == 3 && rng.below(2) == 0 {
        // A fully active leaf.
        for n in 0..LEAF_VOXELS {
            l.active.set(n, true);
        }
    }
    l
}

/// A tree exercising every node kind and mask-compression case: leaves of
/// each inactive pattern, −0.0 and NaN values, lower and upper tiles (active
/// and inactive, ±bg and other values), root tiles, negative coordinates.
fn sample_tree(bg: f32, seed: u64) -> Tree {
    let mut rng = Rng(seed | 1);
    let lower_origins: [Coord; 5] = [[0, 0, 0], [-128, 0, 128], [-4096, -4096, -128], [128, 4096 - 128, 0], [8192, -256, 384]];
    let mut lowers = Vec::new();
    for (li, &lo) in lower_origins.iter().enumerate() {
        let mut values = Box::new([bg; LOWER_SLOTS]);
        let mut vmask = BitMask::<64>::new();
        for s in 0..LOWER_SLOTS {
            values[s] = match (li + s) % 7 {
                0 | 1 => -bg,
                _ => bg,
            };
        }
        if li == 2 {
            // Three distinct inactive tile values: meta 6 for the node.
            values[17] = 0.125;
        }
        for _ in 0..5 {
            let s = rng.below(LOWER_SLOTS as u64) as usize;
            vmask.set(s, true);
            values[s] = rng.unit();
        }
        let mut leaves = Vec::new();
        for p in 0..8u32 {
            let s = (rng.below(LOWER_SLOTS as u64 / 8) as usize) * 8 + p as usize;
            let origin = [lo[0] + ((s >> 8) & 15) as i32 * 8, lo[1] + ((s >> 4) & 15) as i32 * 8, lo[2] + (s & 15) as i32 * 8];
            let mut l = leaf(origin, bg, p % 7, &mut rng);
            if p == 6 {
                l.values[3] = -0.0;
                l.values[4] = f32::NAN;
            }
            leaves.push(l);
        }
        lowers.push(LowerNode::from_parts(lo, values, vmask, leaves));
    }
    let tiles = [([128, 128, 128], -bg, false), ([256, 0, 0], 0.75, true), ([-256, -128, 0], -bg, false), ([8192, 0, 0], 2.0, false)];
    let mut tree = Tree::from_lowers(bg, lowers, &tiles);
    tree.root_tiles.push(RootTile { origin: [-8192, 0, 0], value: -bg, active: false });
    tree.root_tiles.push(RootTile { origin: [0, 4096 * 3, 0], value: 1.5, active: true });
    tree.root_tiles.sort_by_key(|t| t.origin);
    tree.validate().unwrap();
    tree
}

/// The tree as the reader returns it: child slots of internal nodes hold
/// the background (the writer stores 0 there; the value is meaningless).
fn normalized(t: &Tree) -> Tree {
    let mut t = t.clone();
    let bg = t.background;
    for u in &mut t.uppers {
        for s in u.child_mask.iter_ones() {
            u.values[s] = bg;
        }
        for l in &mut u.children {
            for s in l.child_mask.iter_ones() {
                l.values[s] = bg;
            }
        }
    }
    t
}

/// Tree equality with values compared by bits (NaN-safe).
fn assert_trees_equal(a: &Tree, b: &Tree) {
    let a = normalized(a);
    let b = normalized(b);
    assert_eq!(a.background.to_bits(), b.background.to_bits());
    assert_eq!(a.root_tiles.len(), b.root_tiles.len());
    for (x, y) in a.root_tiles.iter().zip(&b.root_tiles) {
        assert_eq!((x.origin, x.value.to_bits(), x.active), (y.origin, y.value.to_bits(), y.active));
    }
    assert_eq!(a.uppers.len(), b.uppers.len());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (u, v) in a.uppers.iter().zip(&b.uppers) {
        assert_eq!(u.origin, v.origin);
        assert_eq!(u.child_mask, v.child_mask);
        assert_eq!(u.value_mask, v.value_mask);
        assert!(bits(&u.values[..]) == bits(&v.values[..]), "upper {:?} tile values differ", u.origin);
        assert_eq!(u.children.len(), v.children.len());
        for (l, m) in u.children.iter().zip(&v.children) {
            assert_eq!(l.origin, m.origin);
            assert_eq!(l.child_mask, m.child_mask);
            assert_eq!(l.value_mask, m.value_mask);
            assert!(bits(&l.values[..]) == bits(&m.values[..]), "lower {:?} tile values differ", l.origin);
            assert_eq!(l.children.len(), m.children.len());
            for (p, q) in l.children.iter().zip(&m.children) {
                assert_eq!(p.origin, q.origin);
                assert_eq!(p.active, q.active, "leaf {:?} masks differ", p.origin);
                assert!(bits(&p.values[..]) == bits(&q.values[..]), "leaf {:?} values differ", p.origin);
            }
        }
    }
}

fn grid(name: &str, tree: Tree) -> Grid {
    Grid {
        name: name.into(),
        class: GridClass::LevelSet,
        transform: Transform::uniform(0.05),
        tree,
        metadata: vec![("medzone_param".into(), MetaValue::Double(1.25))],
    }
}

fn write_bytes(grids: &[&Grid], opts: &WriteOptions) -> Vec<u8> {
    let mut c = Cursor::new(Vec::new());
    write_to(&mut c, grids, opts).unwrap();
    c.into_inner()
}

fn all_options() -> Vec<WriteOptions> {
    let mut v = Vec::new();
    for codec in [Codec::None, Codec::Zip, Codec::Blosc] {
        for active_mask in [true, false] {
            v.push(WriteOptions { codec, active_mask, file_metadata: vec![], half_float: false });
        }
    }
    v
}

#[test]
fn round_trip_every_codec() {
    let t1 = sample_tree(0.15, 7);
    let t2 = sample_tree(2.0, 99);
    let g1 = grid("sdf", t1);
    let mut g2 = grid("density", t2);
    g2.class = GridClass::FogVolume;
    g2.transform = Transform { map: String::new(), scale: [0.5, 0.25, 2.0], translation: [1.0, -2.0, 3.5] };
    let empty = grid("empty", Tree::new(0.3));
    for opts in all_options() {
        let bytes = write_bytes(&[&g1, &g2, &empty], &opts);
        let f = read_from(&mut Cursor::new(&bytes)).unwrap();
        assert_eq!(f.file_version, FILE_VERSION);
        assert_eq!(f.library_version, LIBRARY_VERSION);
        assert_eq!(f.grids.len(), 3);
        for (g, r) in [&g1, &g2, &empty].into_iter().zip(&f.grids) {
            assert_eq!(r.info.name, g.name);
            assert_eq!(r.info.type_name, FLOAT_GRID_TYPE);
            assert_eq!(r.info.class, Some(g.class));
            assert_eq!(r.info.compression, opts.compression_flags());
            assert!(!r.info.half_float);
            assert_eq!(r.info.transform.scale, g.transform.scale);
            assert_eq!(r.info.transform.translation, g.transform.translation);
            let meta = |k: &str| r.info.metadata.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
            assert_eq!(meta("medzone_param"), Some(MetaValue::Double(1.25)));
            assert_eq!(meta("name"), Some(MetaValue::String(g.name.clone())));
            assert_eq!(meta("file_voxel_count"), Some(MetaValue::Int64(g.tree.active_voxel_count() as i64)));
            assert_trees_equal(&g.tree, r.tree.as_ref().unwrap());
        }
        assert_eq!(f.grids[1].info.transform.map, "ScaleTranslateMap");
        assert_eq!(f.grids[0].info.transform.map, "UniformScaleMap");
    }
}

/// `t` with every node and leaf value and the background rounded to half
/// precision (root tiles stay full, as in a half file).
fn truncated(t: &Tree) -> Tree {
    let h = super::codec::truncate_to_half;
    let mut t = t.clone();
    t.background = h(t.background);
    for u in &mut t.uppers {
        u.values.iter_mut().for_each(|v| *v = h(*v));
        for l in &mut u.children {
            l.values.iter_mut().for_each(|v| *v = h(*v));
            for leaf in &mut l.children {
                leaf.values.iter_mut().for_each(|v| *v = h(*v));
            }
        }
    }
    t
}

#[test]
fn half_float_round_trip_every_codec() {
    // 0.15 is not a half: the background is rounded too.
    let g1 = grid("sdf", sample_tree(0.15, 7));
    let mut g2 = grid("density", sample_tree(2.0, 99));
    g2.class = GridClass::FogVolume;
    let empty = grid("empty", Tree::new(0.3));
    for opts in all_options().into_iter().map(|o| WriteOptions { half_float: true, ..o }) {
        let bytes = write_bytes(&[&g1, &g2, &empty], &opts);
        assert_eq!(bytes, write_bytes(&[&g1, &g2, &empty], &opts), "deterministic");
        let f = read_from(&mut Cursor::new(&bytes)).unwrap();
        for (g, r) in [&g1, &g2, &empty].into_iter().zip(&f.grids) {
            assert!(r.info.half_float);
            assert_eq!(r.info.type_name, FLOAT_GRID_TYPE);
            let meta = |k: &str| r.info.metadata.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
            assert_eq!(meta("is_saved_as_half_float"), Some(MetaValue::Bool(true)));
            assert_trees_equal(&truncated(&g.tree), r.tree.as_ref().unwrap());
        }
        // Halves take about half the bytes of the values.
        let full = write_bytes(&[&g1, &g2, &empty], &WriteOptions { half_float: false, ..opts.clone() });
        assert!(bytes.len() < full.len(), "{opts:?}: {} vs {}", bytes.len(), full.len());
    }
    // Without the option nothing says half.
    let f = read_from(&mut Cursor::new(write_bytes(&[&g1], &WriteOptions::default()))).unwrap();
    assert!(f.grids[0].info.metadata.iter().all(|(k, _)| k != "is_saved_as_half_float"));
}

#[test]
fn half_floats_keep_the_inside_negative_and_refuse_what_they_cannot_hold() {
    let opts = WriteOptions { half_float: true, codec: Codec::None, ..WriteOptions::default() };
    let mut t = Tree::new(0.5);
    // Below the smallest half: rounds to −0, stored as −2⁻²⁴ instead.
    t.set_voxel([0, 0, 0], -1e-9, true);
    t.set_voxel([1, 0, 0], 1e-9, true);
    let f = read_from(&mut Cursor::new(write_bytes(&[&grid("g", t.clone())], &opts))).unwrap();
    let r = f.grids[0].tree.as_ref().unwrap();
    assert_eq!(r.get([0, 0, 0]), -(2f32.powi(-24)));
    assert_eq!(r.get([1, 0, 0]).to_bits(), 0);
    t.set_voxel([2, 0, 0], 70000.0, true);
    let mut c = Cursor::new(Vec::new());
    let e = write_to(&mut c, &[&grid("g", t)], &opts).unwrap_err();
    assert!(matches!(e, VdbError::InvalidInput(ref m) if m.contains("70000")), "{e}");
}

#[test]
fn transforms_pick_the_simplest_map() {
    let mut g = grid("g", sample_tree(1.0, 3));
    for (scale, tr, map) in [
        ([0.1; 3], [0.0; 3], "UniformScaleMap"),
        ([0.1; 3], [0.0, 0.0, 1.0], "UniformScaleTranslateMap"),
        ([0.1, 0.2, 0.1], [0.0; 3], "ScaleTranslateMap"),
        ([-0.1, 0.2, 0.3], [4.0, 5.0, 6.0], "ScaleTranslateMap"),
    ] {
        g.transform = Transform { map: "ignored".into(), scale, translation: tr };
        let f = read_from(&mut Cursor::new(write_bytes(&[&g], &WriteOptions::default()))).unwrap();
        let t = &f.grids[0].info.transform;
        assert_eq!((t.map.as_str(), t.scale, t.translation), (map, scale, tr));
    }
    g.transform.scale = [0.0, 1.0, 1.0];
    assert!(matches!(write_to(&mut Cursor::new(Vec::new()), &[&g], &WriteOptions::default()), Err(VdbError::InvalidInput(_))));
}

#[test]
fn output_is_deterministic() {
    let g = grid("sdf", sample_tree(0.15, 11));
    for opts in all_options() {
        let a = write_bytes(&[&g], &opts);
        let b = write_bytes(&[&g], &opts);
        assert!(a == b, "{opts:?}: two writes differ");
    }
    let a = read_from(&mut Cursor::new(write_bytes(&[&g], &WriteOptions::default()))).unwrap();
    let mut g2 = g.clone();
    g2.tree.uppers[0].children[0].children[0].values[0] += 1.0;
    let b = read_from(&mut Cursor::new(write_bytes(&[&g2], &WriteOptions::default()))).unwrap();
    assert_ne!(a.uuid, b.uuid, "different contents must give different UUIDs");
    assert_eq!(a.uuid.len(), 36);
    assert_eq!(a.uuid.as_bytes()[14], b'8', "UUID version 8");
}

#[test]
fn metadata_of_every_type_round_trips() {
    let entries = vec![
        ("a_string".to_string(), MetaValue::String("héllo world".into())),
        ("b_bool".into(), MetaValue::Bool(true)),
        ("c_bool".into(), MetaValue::Bool(false)),
        ("d_int32".into(), MetaValue::Int32(-7)),
        ("e_int64".into(), MetaValue::Int64(1 << 40)),
        ("f_float".into(), MetaValue::Float(0.1)),
        ("g_double".into(), MetaValue::Double(-1e300)),
        ("h_vec3i".into(), MetaValue::Vec3i([1, -2, 3])),
        ("i_vec3s".into(), MetaValue::Vec3s([0.5, -0.25, 8.0])),
        ("j_vec3d".into(), MetaValue::Vec3d([1e-9, 2.0, -3.0])),
        ("k_mat4d".into(), MetaValue::Other { type_name: "mat4d".into(), bytes: (0..128).collect() }),
        ("l_empty".into(), MetaValue::String(String::new())),
    ];
    let mut g = grid("g", sample_tree(1.0, 5));
    g.metadata = entries.clone();
    g.metadata.push(("class".into(), MetaValue::Int32(3))); // replaced by the writer's
    let opts = WriteOptions { file_metadata: entries.clone(), ..Default::default() };
    let f = read_from(&mut Cursor::new(write_bytes(&[&g], &opts))).unwrap();
    assert_eq!(f.metadata, entries, "file metadata");
    let gm = &f.grids[0].info.metadata;
    for e in &entries {
        assert!(gm.contains(e), "grid metadata lacks {e:?}");
    }
    assert!(gm.contains(&("class".into(), MetaValue::String("level set".into()))));
    let names: Vec<&str> = gm.iter().map(|(k, _)| k.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(names, sorted, "metadata is written sorted by name");
    assert!(names.contains(&"file_bbox_min") && names.contains(&"file_compression") && names.contains(&"file_mem_bytes"));
    // An empty name cannot be written.
    g.metadata.push((String::new(), MetaValue::Bool(true)));
    assert!(write_to(&mut Cursor::new(Vec::new()), &[&g], &opts).is_err());
}

#[test]
fn repeated_and_empty_names_get_unique_descriptors() {
    let t = sample_tree(1.0, 2);
    let a = grid("x", t.clone());
    let b = grid("x", Tree::new(1.0));
    let c = grid("", t);
    let bytes = write_bytes(&[&a, &b, &c], &WriteOptions::default());
    let needle = |s: &str| bytes.windows(s.len()).any(|w| w == s.as_bytes());
    assert!(needle("x\u{1e}0") && needle("x\u{1e}1") && needle("\u{1e}0"));
    let f = read_from(&mut Cursor::new(&bytes)).unwrap();
    let names: Vec<&str> = f.grids.iter().map(|g| g.info.name.as_str()).collect();
    assert_eq!(names, ["x", "x", ""]);
    assert_trees_equal(&c.tree, f.grids[2].tree.as_ref().unwrap());
}

#[test]
fn write_file_is_atomic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.vdb");
    let g = grid("g", sample_tree(1.0, 8));
    write_file(&path, &[&g], &WriteOptions::default()).unwrap();
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "only the file, no temporary");
    let f = read_file(&path).unwrap();
    assert_trees_equal(&g.tree, f.grids[0].tree.as_ref().unwrap());
    // A failed write leaves neither the file nor its temporary.
    let bad = dir.path().join("missing_dir").join("x.vdb");
    assert!(write_file(&bad, &[&g], &WriteOptions::default()).is_err());
    let mut broken = g.clone();
    broken.transform.scale = [f64::NAN; 3];
    let p2 = dir.path().join("broken.vdb");
    assert!(write_file(&p2, &[&broken], &WriteOptions::default()).is_err());
    assert!(!p2.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary left");
}

#[test]
fn rejects_non_vdb_and_old_versions() {
    assert!(matches!(read_from(&mut Cursor::new(b"hello".to_vec())), Err(VdbError::NotVdb)));
    assert!(matches!(read_from(&mut Cursor::new(vec![0u8; 300])), Err(VdbError::NotVdb)));
    let mut bytes = write_bytes(&[&grid("g", sample_tree(1.0, 1))], &WriteOptions::default());
    bytes[8..12].copy_from_slice(&221u32.to_le_bytes());
    assert!(matches!(read_from(&mut Cursor::new(&bytes)), Err(VdbError::UnsupportedVersion(221))));
    for v in [222u32, 223, 225] {
        bytes[8..12].copy_from_slice(&v.to_le_bytes());
        assert!(read_from(&mut Cursor::new(&bytes)).is_ok(), "version {v}");
    }
}

#[test]
fn unknown_grid_types_are_skipped() {
    let g = grid("g", sample_tree(1.0, 4));
    let h = grid("h", sample_tree(1.0, 6));
    let mut bytes = write_bytes(&[&g, &h], &WriteOptions::default());
    // Rename the first grid's type to another 16-character type name.
    let pos = bytes.windows(16).position(|w| w == FLOAT_GRID_TYPE.as_bytes()).unwrap();
    bytes[pos..pos + 16].copy_from_slice(b"Tree_vec3s_5_4_3");
    let f = read_from(&mut Cursor::new(&bytes)).unwrap();
    assert_eq!(f.grids[0].info.type_name, "Tree_vec3s_5_4_3");
    assert!(f.grids[0].tree.is_none());
    assert_eq!(f.grids[0].info.class, Some(GridClass::LevelSet));
    assert_trees_equal(&h.tree, f.grids[1].tree.as_ref().unwrap());
}

#[test]
fn damaged_input_never_panics() {
    let g = grid("g", sample_tree(0.5, 21));
    let mut rng = Rng(12345);
    for opts in all_options() {
        let bytes = write_bytes(&[&g, &grid("h", sample_tree(0.5, 22))], &opts);
        // Truncations: every length near the start, then a spread.
        let mut lens: Vec<usize> = (0..400.min(bytes.len())).collect();
        for _ in 0..300 {
            lens.push(rng.below(bytes.len() as u64) as usize);
        }
        for n in lens {
            let r = read_from(&mut Cursor::new(&bytes[..n]));
            assert!(r.is_err(), "truncated to {n} bytes but read fine");
        }
        // Byte flips and overwrites: any result but a panic.
        for i in 0..600 {
            let mut b = bytes.clone();
            let k = 1 + rng.below(4) as usize;
            for _ in 0..k {
                let at = if i % 2 == 0 { rng.below(bytes.len().min(20_000) as u64) } else { rng.below(bytes.len() as u64) } as usize;
                b[at] = match rng.below(3) {
                    0 => b[at] ^ (1 << rng.below(8)),
                    1 => 0xff,
                    _ => rng.next() as u8,
                };
            }
            let _ = read_from(&mut Cursor::new(&b));
        }
    }
}

#[test]
fn streams_without_grid_offsets_are_read_sequentially() {
    let g = grid("g", sample_tree(1.0, 31));
    let h = grid("h", sample_tree(0.5, 32));
    let mut bytes = write_bytes(&[&g, &h], &WriteOptions::default());
    assert_eq!(bytes[20], 1, "hasGridOffsets");
    bytes[20] = 0;
    let f = read_from(&mut Cursor::new(&bytes)).unwrap();
    assert_trees_equal(&g.tree, f.grids[0].tree.as_ref().unwrap());
    assert_trees_equal(&h.tree, f.grids[1].tree.as_ref().unwrap());
    // Without offsets a grid we cannot decode cannot be skipped.
    let pos = bytes.windows(16).position(|w| w == FLOAT_GRID_TYPE.as_bytes()).unwrap();
    bytes[pos..pos + 16].copy_from_slice(b"Tree_bool_5_4_3x");
    assert!(matches!(read_from(&mut Cursor::new(&bytes)), Err(VdbError::Unsupported(_))));
}

#[test]
fn archive_may_start_mid_stream() {
    let g = grid("g", sample_tree(1.0, 41));
    let mut c = Cursor::new(vec![0xAAu8; 100]);
    c.set_position(100);
    write_to(&mut c, &[&g], &WriteOptions::default()).unwrap();
    c.set_position(100);
    let f = read_from(&mut c).unwrap();
    assert_trees_equal(&g.tree, f.grids[0].tree.as_ref().unwrap());
}

#[test]
fn spilled_trees_write_the_same_bytes() {
    // The buffer pass streams a spilled tree's leaves back from disk: the
    // file is byte for byte the one written from memory, for every codec.
    let dir = tempfile::tempdir().unwrap();
    let spill = std::sync::Arc::new(crate::store::Spill::create_in(dir.path()).unwrap());
    let (a, b) = (grid("mz", sample_tree(0.15, 7)), grid("df", sample_tree(2.0, 99)));
    let spilled = crate::store::SpilledTree::new(b.tree.clone(), spill).unwrap();
    for opts in all_options() {
        let want = write_bytes(&[&a, &b], &opts);
        let mut views = [GridView::from(&a), GridView::from(&b)];
        views[1].values = &spilled;
        let mut c = Cursor::new(Vec::new());
        write_views_to(&mut c, &views, &opts).unwrap();
        assert!(c.into_inner() == want, "{opts:?}: spilled and in-memory files differ");
    }
}

#[test]
fn leaves_written_in_batches_keep_their_order_and_a_damaged_spill_is_an_error() {
    // Three lower nodes of 2,000 leaves each: more than one batch of the
    // buffer pass, the first of two nodes, the second of one.
    let bg = 0.5;
    let mut rng = Rng(11);
    let lowers: Vec<LowerNode> = [[0, 0, 0], [128, 0, 0], [0, 0, -128]]
        .iter()
        .enumerate()
        .map(|(li, &lo)| {
            let leaves: Vec<Leaf> = (0..2000usize)
                .map(|s| {
                    let s = s * 2 + li % 2;
                    leaf([lo[0] + ((s >> 8) & 15) as i32 * 8, lo[1] + ((s >> 4) & 15) as i32 * 8, lo[2] + (s & 15) as i32 * 8], bg, (s % 7) as u32, &mut rng)
                })
                .collect();
            LowerNode::from_parts(lo, Box::new([bg; LOWER_SLOTS]), BitMask::<64>::new(), leaves)
        })
        .collect();
    let tree = Tree::from_lowers(bg, lowers, &[]);
    tree.validate().unwrap();
    assert!(tree.leaf_count() > super::write::WRITE_BATCH_LEAVES && 2 * 2000 <= super::write::WRITE_BATCH_LEAVES);
    let g = grid("df", tree);
    let dir = tempfile::tempdir().unwrap();
    let spill = std::sync::Arc::new(crate::store::Spill::create_in(dir.path()).unwrap());
    let spilled = crate::store::SpilledTree::new(g.tree.clone(), spill.clone()).unwrap();
    let opts = WriteOptions { codec: Codec::Zip, active_mask: true, file_metadata: vec![], half_float: false };
    let bytes = write_bytes(&[&g], &opts);
    let mut view = GridView::from(&g);
    view.values = &spilled;
    let mut c = Cursor::new(Vec::new());
    write_views_to(&mut c, &[view], &opts).unwrap();
    assert!(c.into_inner() == bytes, "spilled and in-memory files differ");
    assert_trees_equal(read_from(&mut Cursor::new(&bytes)).unwrap().grids[0].tree.as_ref().unwrap(), &g.tree);
    // Every record damaged: the write fails with the spill's error.
    for at in (0..spill.len()).step_by(4096) {
        spill.damage(at);
    }
    let mut view = GridView::from(&g);
    view.values = &spilled;
    assert!(matches!(write_views_to(&mut Cursor::new(Vec::new()), &[view], &opts), Err(VdbError::Spill(_))));
}
