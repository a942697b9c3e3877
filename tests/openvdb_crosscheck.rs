//! Cross-checks of medzone's VDB writer and reader against OpenVDB itself
//! (Debian's OpenVDB 10: `vdb_print`, `vdb_tool` and pyopenvdb under
//! `/usr/bin/python3`) and against vdb-rs 0.6.0.
//!
//! These tests need Debian's OpenVDB packages (`python3-openvdb`,
//! `libopenvdb-tools`); they FAIL, never skip, when it is missing.
//!
//! What is checked:
//! 1. `vdb_print -l -m` accepts every file we write (exit 0, nothing on
//!    stderr) and reports our grid names, active voxel counts and classes;
//! 2. pyopenvdb reads every value we write exactly: all active values and
//!    tiles with their coordinates, a large sample of inactive values
//!    (including ±background signs and −0.0), the background, the class,
//!    name and our custom metadata, the voxel size and translation, and
//!    file-level metadata;
//! 3. vdb-rs 0.6.0 reads our uncompressed files (it mishandles codecs and
//!    drops root tiles, see ANCHORS §D) with the same active values;
//! 4. our reader reads files written by pyopenvdb (Blosc + active mask,
//!    half floats) and re-encoded by `vdb_tool` (zip, none), and agrees with
//!    pyopenvdb's own reading of them.

use medzone::tree::{align, BitMask, Coord, Leaf, LowerNode, Probe, RootTile, Tree, LEAF_VOXELS, LOWER_SLOTS, LOWER_SPAN, UPPER_SPAN};
use medzone::vdb::{read_file, read_from, write_file, Codec, Grid, GridClass, MetaValue, Transform, VdbFile, WriteOptions, FLOAT_GRID_TYPE};

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

/// The only interpreter that has Debian's pyopenvdb.
pub const SYSTEM_PYTHON: &str = "/usr/bin/python3";

/// Panics unless `/usr/bin/python3` can import pyopenvdb.
pub fn require_pyopenvdb() {
    let out = Command::new(SYSTEM_PYTHON).args(["-c", "import pyopenvdb"]).output();
    match out {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!("{SYSTEM_PYTHON} cannot import pyopenvdb (install Debian's python3-openvdb): {}", String::from_utf8_lossy(&o.stderr)),
        Err(e) => panic!("cannot run {SYSTEM_PYTHON} (needed with pyopenvdb for OpenVDB cross-checks): {e}"),
    }
}

/// Runs `/usr/bin/python3 -c script args…`; panics with its stderr on failure.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(SYSTEM_PYTHON).arg("-c").arg(script).args(args).output().expect("run /usr/bin/python3");
    assert!(out.status.success(), "python failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("python output is UTF-8")
}

/// A metadata value as pyopenvdb hands it to Python.
#[derive(Clone, Debug, PartialEq)]
pub enum PyMeta {
    /// `str`.
    Str(String),
    /// `bool`.
    Bool(bool),
    /// `int`.
    Int(i64),
    /// `float` (a double).
    Float(f64),
    /// A tuple of ints (vec3i).
    IntVec(Vec<i64>),
    /// A tuple of floats (vec3s, vec3d).
    FloatVec(Vec<f64>),
    /// Anything else, as its Python `repr`.
    Other(String),
}

impl PyMeta {
    /// What pyopenvdb makes of one of our metadata values (`None` for
    /// [`MetaValue::Other`], which it shows differently per type).
    pub fn from_ours(v: &MetaValue) -> Option<PyMeta> {
        Some(match v {
            MetaValue::String(s) => PyMeta::Str(s.clone()),
            MetaValue::Bool(b) => PyMeta::Bool(*b),
            MetaValue::Int32(i) => PyMeta::Int(*i as i64),
            MetaValue::Int64(i) => PyMeta::Int(*i),
            MetaValue::Float(f) => PyMeta::Float(*f as f64),
            MetaValue::Double(f) => PyMeta::Float(*f),
            MetaValue::Vec3i(v) => PyMeta::IntVec(v.iter().map(|&x| x as i64).collect()),
            MetaValue::Vec3s(v) => PyMeta::FloatVec(v.iter().map(|&x| x as f64).collect()),
            MetaValue::Vec3d(v) => PyMeta::FloatVec(v.to_vec()),
            MetaValue::Other { .. } => return None,
        })
    }
}

/// One active value or tile as pyopenvdb's `iterOnValues` reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct PyActive {
    /// Inclusive index-space minimum.
    pub min: Coord,
    /// Inclusive index-space maximum.
    pub max: Coord,
    /// The value's f32 bits.
    pub bits: u32,
}

/// One grid as pyopenvdb reads it.
#[derive(Clone, Debug, Default)]
pub struct PyGrid {
    /// `grid.name`.
    pub name: String,
    /// `grid.gridClass` (e.g. `"level set"`).
    pub class: String,
    /// `grid.valueTypeName`.
    pub value_type: String,
    /// `grid.metadata`, sorted by key.
    pub metadata: BTreeMap<String, PyMeta>,
    /// `transform.voxelSize()`.
    pub voxel_size: [f64; 3],
    /// `transform.indexToWorld((0, 0, 0))`.
    pub origin: [f64; 3],
    /// Bits of `grid.background`.
    pub background: u32,
    /// `grid.activeVoxelCount()`.
    pub active_voxel_count: u64,
    /// Every item of `iterOnValues()`, sorted.
    pub active: Vec<PyActive>,
    /// `getConstAccessor().probeValue(c)` for each requested coordinate:
    /// `(c, value bits, active)`.
    pub probes: Vec<(Coord, u32, bool)>,
}

/// A whole file as pyopenvdb reads it (`readAll`).
#[derive(Clone, Debug, Default)]
pub struct PyDump {
    /// File-level metadata.
    pub file_metadata: BTreeMap<String, PyMeta>,
    /// Grids in file order.
    pub grids: Vec<PyGrid>,
}

impl PyDump {
    /// The grid named `name`.
    pub fn grid(&self, name: &str) -> &PyGrid {
        self.grids.iter().find(|g| g.name == name).unwrap_or_else(|| panic!("pyopenvdb found no grid {name:?}"))
    }
}

const DUMP_PY: &str = r#"
import sys, struct
import pyopenvdb as vdb
path, probe_path = sys.argv[1], sys.argv[2]
probes = []
with open(probe_path) as f:
    for line in f:
        if line.strip():
            probes.append(tuple(int(t) for t in line.split()))
out = []
def hx(s): return 'x' + s.encode('utf-8').hex()
def fb(v): return struct.pack('<f', v).hex()
def db(v): return struct.pack('<d', v).hex()
def meta(tag, k, v):
    if isinstance(v, bool): kind, pay = 'b', str(int(v))
    elif isinstance(v, int): kind, pay = 'i', str(v)
    elif isinstance(v, float): kind, pay = 'f', db(v)
    elif isinstance(v, str): kind, pay = 's', hx(v)
    elif isinstance(v, tuple) and all(isinstance(c, int) for c in v): kind, pay = 'vi', ','.join(str(c) for c in v)
    elif isinstance(v, tuple) and all(isinstance(c, float) for c in v): kind, pay = 'vf', ','.join(db(c) for c in v)
    else: kind, pay = 'o', hx(repr(v))
    out.append('%s %s %s %s' % (tag, hx(k), kind, pay))
grids, fmeta = vdb.readAll(path)
for k in sorted(fmeta): meta('FMETA', k, fmeta[k])
for g in grids:
    out.append('GRID ' + hx(g.name))
    out.append('CLASS ' + hx(str(g.gridClass)))
    out.append('TYPE ' + hx(g.valueTypeName))
    md = g.metadata
    for k in sorted(md): meta('META', k, md[k])
    out.append('VOXEL ' + ' '.join(db(c) for c in g.transform.voxelSize()))
    out.append('ORIGIN ' + ' '.join(db(c) for c in g.transform.indexToWorld((0, 0, 0))))
    out.append('BG ' + fb(g.background))
    out.append('COUNT %d' % g.activeVoxelCount())
    for it in g.iterOnValues():
        a, b = it.min, it.max
        out.append('ON %d %d %d %d %d %d %s' % (a[0], a[1], a[2], b[0], b[1], b[2], fb(it.value)))
    acc = g.getConstAccessor()
    for p in probes:
        v, on = acc.probeValue(p)
        out.append('PROBE %d %d %d %s %d' % (p[0], p[1], p[2], fb(v), int(on)))
out.append('END')
sys.stdout.write('\n'.join(out) + '\n')
"#;

fn unhex(t: &str) -> String {
    let t = t.strip_prefix('x').expect("hex token starts with x");
    let b: Vec<u8> = (0..t.len()).step_by(2).map(|i| u8::from_str_radix(&t[i..i + 2], 16).unwrap()).collect();
    String::from_utf8(b).unwrap()
}

fn hex_bytes<const N: usize>(t: &str) -> [u8; N] {
    let mut b = [0u8; N];
    for (i, x) in b.iter_mut().enumerate() {
        *x = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).unwrap();
    }
    b
}

fn f32_bits(t: &str) -> u32 {
    u32::from_le_bytes(hex_bytes::<4>(t))
}

fn f64_of(t: &str) -> f64 {
    f64::from_le_bytes(hex_bytes::<8>(t))
}

fn parse_meta(kind: &str, pay: &str) -> PyMeta {
    match kind {
        "b" => PyMeta::Bool(pay == "1"),
        "i" => PyMeta::Int(pay.parse().unwrap()),
        "f" => PyMeta::Float(f64_of(pay)),
        "s" => PyMeta::Str(unhex(pay)),
        "vi" => PyMeta::IntVec(pay.split(',').map(|x| x.parse().unwrap()).collect()),
        "vf" => PyMeta::FloatVec(pay.split(',').map(f64_of).collect()),
        _ => PyMeta::Other(unhex(pay)),
    }
}

/// Reads `vdb` with pyopenvdb (`readAll`) and returns everything it sees:
/// metadata, transforms, backgrounds, every active value/tile, and the value
/// and state at each of `probes` in every grid. Reusable for other
/// cross-checks.
pub fn pyopenvdb_dump(vdb: &Path, probes: &[Coord]) -> PyDump {
    require_pyopenvdb();
    let dir = tempfile::tempdir().unwrap();
    let probe_path = dir.path().join("probes.txt");
    let text: String = probes.iter().map(|c| format!("{} {} {}\n", c[0], c[1], c[2])).collect();
    std::fs::write(&probe_path, text).unwrap();
    let out = run_python(DUMP_PY, &[vdb.to_str().unwrap(), probe_path.to_str().unwrap()]);
    let mut dump = PyDump::default();
    let mut ended = false;
    for line in out.lines() {
        let t: Vec<&str> = line.split(' ').collect();
        let g = dump.grids.last_mut();
        match t[0] {
            "FMETA" => {
                dump.file_metadata.insert(unhex(t[1]), parse_meta(t[2], t[3]));
            }
            "GRID" => dump.grids.push(PyGrid { name: unhex(t[1]), ..Default::default() }),
            "CLASS" => g.unwrap().class = unhex(t[1]),
            "TYPE" => g.unwrap().value_type = unhex(t[1]),
            "META" => {
                g.unwrap().metadata.insert(unhex(t[1]), parse_meta(t[2], t[3]));
            }
            "VOXEL" => g.unwrap().voxel_size = [f64_of(t[1]), f64_of(t[2]), f64_of(t[3])],
            "ORIGIN" => g.unwrap().origin = [f64_of(t[1]), f64_of(t[2]), f64_of(t[3])],
            "BG" => g.unwrap().background = f32_bits(t[1]),
            "COUNT" => g.unwrap().active_voxel_count = t[1].parse().unwrap(),
            "ON" => {
                let n: Vec<i32> = t[1..7].iter().map(|x| x.parse().unwrap()).collect();
                g.unwrap().active.push(PyActive { min: [n[0], n[1], n[2]], max: [n[3], n[4], n[5]], bits: f32_bits(t[7]) });
            }
            "PROBE" => {
                let c = [t[1].parse().unwrap(), t[2].parse().unwrap(), t[3].parse().unwrap()];
                g.unwrap().probes.push((c, f32_bits(t[4]), t[5] == "1"));
            }
            "END" => ended = true,
            other => panic!("unexpected dump line {other:?}"),
        }
    }
    assert!(ended, "pyopenvdb dump did not finish");
    for g in &mut dump.grids {
        g.active.sort();
    }
    dump
}

// ------------------------------------------------------------ our side

/// Our active values and tiles in pyopenvdb's form, sorted.
pub fn active_items(tree: &Tree) -> Vec<PyActive> {
    let mut v = Vec::new();
    tree.for_each_active(|c, span, value| v.push(PyActive { min: c, max: [c[0] + span - 1, c[1] + span - 1, c[2] + span - 1], bits: value.to_bits() }));
    v.sort();
    v
}

/// Coordinates to probe: every voxel of a spread of leaves, slot origins of
/// some internal nodes (tiles), root tiles, and points outside everything.
pub fn probe_coords(tree: &Tree) -> Vec<Coord> {
    let mut v = Vec::new();
    let leaves: Vec<&Leaf> = tree.leaves().collect();
    let n = leaves.len();
    for (i, l) in leaves.iter().enumerate() {
        if i < 8 || i + 8 >= n || i % 97 == 0 {
            v.extend((0..LEAF_VOXELS).map(|k| l.coord(k)));
        }
    }
    for (i, lo) in tree.lowers().enumerate() {
        if i < 3 || i % 41 == 0 {
            v.extend((0..LOWER_SLOTS).map(|s| {
                let o = lo.slot_origin(s);
                [o[0] + 3, o[1] + 5, o[2] + 7]
            }));
        }
    }
    for up in &tree.uppers {
        v.extend((0..32768).step_by(13).map(|s| {
            let o = up.slot_origin(s);
            [o[0] + 64, o[1] + 1, o[2] + 127]
        }));
    }
    for t in &tree.root_tiles {
        v.push(t.origin);
        v.push([t.origin[0] + 4095, t.origin[1] + 100, t.origin[2] + 2000]);
    }
    v.extend([[0, 0, 0], [-1, -1, -1], [1 << 20, -(1 << 20), 5], [i32::MIN, i32::MAX, 0], [-100_000, 3, 3]]);
    v
}

fn probe_bits(p: Probe) -> (u32, bool) {
    (p.value().to_bits(), p.active())
}

/// Asserts that pyopenvdb's view of grid `name` equals our tree exactly.
fn assert_same_values(py: &PyGrid, tree: &Tree, probes: &[Coord], what: &str) {
    assert_eq!(py.value_type, "float", "{what}");
    assert_eq!(py.background, tree.background.to_bits(), "{what}: background");
    assert_eq!(py.active_voxel_count, tree.active_voxel_count(), "{what}: active voxel count");
    let ours = active_items(tree);
    assert_eq!(py.active.len(), ours.len(), "{what}: number of active items");
    if let Some(i) = (0..ours.len()).find(|&i| ours[i] != py.active[i]) {
        panic!("{what}: active item {i} differs: ours {:?}, pyopenvdb {:?}", ours[i], py.active[i]);
    }
    assert_eq!(py.probes.len(), probes.len(), "{what}: probes");
    for (&(c, bits, on), &q) in py.probes.iter().zip(probes) {
        assert_eq!(c, q);
        let (b, a) = probe_bits(tree.probe(c));
        assert!(
            (b, a) == (bits, on),
            "{what}: value at {c:?}: ours {} ({b:#x}, active {a}), pyopenvdb {} ({bits:#x}, active {on})",
            f32::from_bits(b),
            f32::from_bits(bits)
        );
    }
}

// ------------------------------------------------------------ test trees

/// Builds a level set of a shape from its exact signed distance (in voxels)
/// and an "inside with margin" test for boxes: leaves in the band
/// |d| < `hw` (active, value d·dx) with inactive ±bg elsewhere, lower tiles
/// (8³) and upper tiles (128³) of −bg where a whole block is inside.
fn level_set(sdf: &dyn Fn([f64; 3]) -> f64, lo: Coord, hi: Coord, hw: f64, dx: f64) -> Tree {
    let bg = (hw * dx) as f32;
    let block_inside = |o: Coord, span: i32, margin: f64| {
        let h = (span - 1) as f64 / 2.0;
        let c = [o[0] as f64 + h, o[1] as f64 + h, o[2] as f64 + h];
        sdf(c) < -(h * 3f64.sqrt() + margin)
    };
    let block_outside = |o: Coord, span: i32, margin: f64| {
        let h = (span - 1) as f64 / 2.0;
        let c = [o[0] as f64 + h, o[1] as f64 + h, o[2] as f64 + h];
        sdf(c) > h * 3f64.sqrt() + margin
    };
    let mut lowers = Vec::new();
    let mut tiles = Vec::new();
    let (a, b) = (align(lo, LOWER_SPAN), align(hi, LOWER_SPAN));
    for x in (a[0]..=b[0]).step_by(LOWER_SPAN as usize) {
        for y in (a[1]..=b[1]).step_by(LOWER_SPAN as usize) {
            for z in (a[2]..=b[2]).step_by(LOWER_SPAN as usize) {
                let o = [x, y, z];
                if block_inside(o, LOWER_SPAN, hw) {
                    tiles.push((o, -bg, false));
                    continue;
                }
                if block_outside(o, LOWER_SPAN, hw) {
                    continue;
                }
                let mut values = Box::new([bg; LOWER_SLOTS]);
                let mut leaves = Vec::new();
                let node = LowerNode::filled(o, bg);
                for s in 0..LOWER_SLOTS {
                    let lo8 = node.slot_origin(s);
                    if block_inside(lo8, 8, hw) {
                        values[s] = -bg;
                        continue;
                    }
                    if block_outside(lo8, 8, hw) {
                        continue;
                    }
                    let mut leaf = Leaf::filled(lo8, bg);
                    for n in 0..LEAF_VOXELS {
                        let c = leaf.coord(n);
                        let d = sdf([c[0] as f64, c[1] as f64, c[2] as f64]);
                        if d.abs() < hw {
                            leaf.values[n] = (d * dx) as f32;
                            leaf.active.set(n, true);
                        } else {
                            leaf.values[n] = if d < 0.0 { -bg } else { bg };
                        }
                    }
                    if leaf.active.is_empty() {
                        values[s] = leaf.values[0];
                    } else {
                        leaves.push(leaf);
                    }
                }
                lowers.push(LowerNode::from_parts(o, values, BitMask::new(), leaves));
            }
        }
    }
    let t = Tree::from_lowers(bg, lowers, &tiles);
    t.validate().unwrap();
    t
}

/// A sphere of radius 116 voxels centred on the 128³ block [-128, 0)³, so
/// that block is an upper tile of −bg; the band crosses the origin, so
/// coordinates are negative and positive.
fn sphere_tree() -> Tree {
    let c = [-64.5, -64.5, -64.5];
    let r = 116.0;
    let sdf = move |p: [f64; 3]| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt() - r;
    let t = level_set(&sdf, [-190, -190, -190], [60, 60, 60], 1.0, 0.01);
    // The construction above must have produced every kind of inside tile.
    let upper_tiles = t.uppers.iter().map(|u| (0..32768).filter(|&s| !u.child_mask.get(s) && u.values[s] == -t.background).count()).sum::<usize>();
    let lower_tiles = t.lowers().map(|l| (0..LOWER_SLOTS).filter(|&s| !l.child_mask.get(s) && l.values[s] == -t.background).count()).sum::<usize>();
    assert!(upper_tiles >= 1 && lower_tiles >= 1, "sphere has {upper_tiles} upper and {lower_tiles} lower inside tiles");
    t
}

/// A fog volume: background 0, active lower and upper tiles, an active root
/// tile, leaves with a density ramp, negative coordinates.
fn fog_tree() -> Tree {
    let mut lowers = Vec::new();
    for (k, o) in [[-128, -128, 0], [0, 128, -256], [4096, 0, -4096]].into_iter().enumerate() {
        let mut values = Box::new([0.0f32; LOWER_SLOTS]);
        let mut vmask = BitMask::<64>::new();
        for s in (k..LOWER_SLOTS).step_by(37) {
            values[s] = 1.0;
            vmask.set(s, true);
        }
        let mut leaves = Vec::new();
        for s in (3 + k..LOWER_SLOTS).step_by(301) {
            let node = LowerNode::filled(o, 0.0);
            let mut leaf = Leaf::filled(node.slot_origin(s), 0.0);
            for n in 0..LEAF_VOXELS {
                if (n + s) % 3 != 0 {
                    leaf.values[n] = (n as f32 + 1.0) / 512.0;
                    leaf.active.set(n, true);
                }
            }
            leaves.push(leaf);
        }
        lowers.push(LowerNode::from_parts(o, values, vmask, leaves));
    }
    let tiles = [([256, 256, 256], 0.5, true), ([-256, 0, 0], 0.75, true), ([384, 0, 0], 0.0, false)];
    let mut t = Tree::from_lowers(0.0, lowers, &tiles);
    t.root_tiles.push(RootTile { origin: [-8192, 4096, 0], value: 0.125, active: true });
    t.validate().unwrap();
    t
}

/// A class-"unknown" grid whose inactive values need every mask-compression
/// case: one other value, background plus one value, two values, many
/// values, and ±0.0 (background 0).
fn misc_tree() -> Tree {
    let mut leaves = Vec::new();
    let node = LowerNode::filled([-128, -128, -128], 0.0);
    for p in 0..6 {
        let mut leaf = Leaf::filled(node.slot_origin(p * 17), 0.0);
        for n in 0..LEAF_VOXELS {
            leaf.values[n] = match p {
                0 => 0.3,
                1 => {
                    if n % 4 == 0 {
                        0.3
                    } else {
                        0.0
                    }
                }
                2 => {
                    if n % 2 == 0 {
                        0.3
                    } else {
                        -0.6
                    }
                }
                3 => (n % 5) as f32 * 0.1,
                4 => {
                    if n % 3 == 0 {
                        -0.0
                    } else {
                        0.0
                    }
                }
                _ => -0.0,
            };
        }
        for n in (p..LEAF_VOXELS).step_by(7) {
            leaf.active.set(n, true);
            leaf.values[n] = n as f32 - 200.0;
        }
        leaves.push(leaf);
    }
    let mut values = Box::new([0.0f32; LOWER_SLOTS]);
    values[1000] = -0.0;
    values[1001] = 2.5;
    let lo = LowerNode::from_parts([-128, -128, -128], values, BitMask::new(), leaves);
    let t = Tree::from_lowers(0.0, vec![lo], &[([0, 0, 0], -3.0, false)]);
    t.validate().unwrap();
    t
}

fn user_metadata() -> Vec<(String, MetaValue)> {
    vec![
        ("medzone_version".into(), MetaValue::String("0.1.0".into())),
        ("mz_band".into(), MetaValue::Double(0.125)),
        ("mz_iters".into(), MetaValue::Int32(-12)),
        ("mz_big".into(), MetaValue::Int64(1 << 41)),
        ("mz_flag".into(), MetaValue::Bool(true)),
        ("mz_sigma".into(), MetaValue::Float(0.1)),
        ("mz_dims".into(), MetaValue::Vec3i([256, -3, 7])),
        ("mz_dir".into(), MetaValue::Vec3s([0.5, -1.0, 0.1])),
        ("mz_origin".into(), MetaValue::Vec3d([-1.5, 2.25, 1e-3])),
    ]
}

/// The grids written to every test file: a sphere level set, a fog volume
/// with a translated, non-uniform transform, a class-"unknown" grid and an
/// empty level set.
fn test_grids() -> &'static [Grid] {
    static GRIDS: OnceLock<Vec<Grid>> = OnceLock::new();
    GRIDS.get_or_init(|| {
        vec![
            Grid { name: "sphere".into(), class: GridClass::LevelSet, transform: Transform::uniform(0.01), tree: sphere_tree(), metadata: user_metadata() },
            Grid {
                name: "density".into(),
                class: GridClass::FogVolume,
                transform: Transform { map: String::new(), scale: [0.5, 0.25, 0.125], translation: [1.0, -2.0, 0.5] },
                tree: fog_tree(),
                metadata: vec![("mz_note".into(), MetaValue::String("fog".into()))],
            },
            Grid {
                name: "misc".into(),
                class: GridClass::Unknown,
                transform: Transform { map: String::new(), scale: [0.2; 3], translation: [0.0, 0.0, -4.0] },
                tree: misc_tree(),
                metadata: vec![],
            },
            Grid { name: "empty".into(), class: GridClass::LevelSet, transform: Transform::uniform(0.5), tree: Tree::new(1.5), metadata: vec![] },
        ]
    })
}

fn file_metadata() -> Vec<(String, MetaValue)> {
    vec![("creator".into(), MetaValue::String("medzone test".into())), ("mz_run".into(), MetaValue::Int32(42))]
}

fn codec_cases() -> Vec<(&'static str, WriteOptions)> {
    let o = |codec, active_mask| WriteOptions { codec, active_mask, file_metadata: file_metadata(), half_float: false };
    vec![
        ("none_mask", o(Codec::None, true)),
        ("zip_mask", o(Codec::Zip, true)),
        ("blosc_mask", o(Codec::Blosc, true)),
        ("none_all", o(Codec::None, false)),
        ("blosc_all", o(Codec::Blosc, false)),
    ]
}

fn write_test_file(dir: &Path, tag: &str, opts: &WriteOptions) -> std::path::PathBuf {
    let path = dir.join(format!("medzone_{tag}.vdb"));
    let grids: Vec<&Grid> = test_grids().iter().collect();
    write_file(&path, &grids, opts).unwrap();
    path
}

// ------------------------------------------------------------ tests

/// `vdb_print -l -m` output, split per grid: name → (active voxels, class).
fn vdb_print_summary(path: &Path) -> BTreeMap<String, (u64, Option<String>)> {
    let out = Command::new("vdb_print").args(["-l", "-m"]).arg(path).output().expect("run vdb_print (Debian's libopenvdb-tools)");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "vdb_print failed on {}: {stderr}", path.display());
    assert!(stderr.trim().is_empty(), "vdb_print warned on {}: {stderr}", path.display());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("VDB version: 10.0/224"), "{text}");
    let mut m = BTreeMap::new();
    let mut cur: Option<String> = None;
    for line in text.lines() {
        let l = line.trim();
        if let Some(n) = l.strip_prefix("Name: ") {
            cur = Some(n.to_string());
            m.insert(n.to_string(), (u64::MAX, None));
        } else if let Some(v) = l.strip_prefix("Number of active voxels:") {
            let n: u64 = v.trim().replace(',', "").parse().unwrap();
            m.get_mut(cur.as_ref().unwrap()).unwrap().0 = n;
        } else if let Some(c) = l.strip_prefix("class: ") {
            m.get_mut(cur.as_ref().unwrap()).unwrap().1 = Some(c.to_string());
        }
    }
    m
}

#[test]
fn vdb_print_reports_our_grids() {
    let dir = tempfile::tempdir().unwrap();
    for (tag, opts) in codec_cases() {
        let path = write_test_file(dir.path(), tag, &opts);
        let summary = vdb_print_summary(&path);
        assert_eq!(summary.len(), test_grids().len(), "{tag}: {summary:?}");
        for g in test_grids() {
            let (count, class) = &summary[&g.name];
            assert_eq!(*count, g.tree.active_voxel_count(), "{tag}: {} active voxels", g.name);
            assert_eq!(class.as_deref(), Some(g.class.as_str()), "{tag}: {} class", g.name);
        }
    }
}

#[test]
fn pyopenvdb_reads_our_files_exactly() {
    require_pyopenvdb();
    let dir = tempfile::tempdir().unwrap();
    let mut probes = Vec::new();
    for g in test_grids() {
        probes.extend(probe_coords(&g.tree));
    }
    for (tag, opts) in codec_cases() {
        let path = write_test_file(dir.path(), tag, &opts);
        let dump = pyopenvdb_dump(&path, &probes);
        assert_eq!(dump.grids.len(), test_grids().len());
        for (k, v) in file_metadata() {
            assert_eq!(dump.file_metadata.get(&k), PyMeta::from_ours(&v).as_ref(), "{tag}: file metadata {k}");
        }
        for g in test_grids() {
            let what = format!("{tag}/{}", g.name);
            let py = dump.grid(&g.name);
            assert_eq!(py.class, g.class.as_str(), "{what}");
            assert_eq!(py.metadata.get("name"), Some(&PyMeta::Str(g.name.clone())), "{what}");
            assert_eq!(py.metadata.get("class"), Some(&PyMeta::Str(g.class.as_str().into())), "{what}");
            for (k, v) in &g.metadata {
                assert_eq!(py.metadata.get(k), PyMeta::from_ours(v).as_ref(), "{what}: metadata {k}");
            }
            assert_eq!(py.voxel_size, g.transform.voxel_size(), "{what}: voxel size");
            assert_eq!(py.origin, g.transform.translation, "{what}: translation");
            assert_same_values(py, &g.tree, &probes, &what);
        }
    }
}

#[test]
fn vdb_rs_reads_our_uncompressed_files() {
    let dir = tempfile::tempdir().unwrap();
    for active_mask in [true, false] {
        let opts = WriteOptions { codec: Codec::None, active_mask, file_metadata: vec![], half_float: false };
        let path = write_test_file(dir.path(), &format!("vdbrs_{active_mask}"), &opts);
        let mut reader = vdb_rs::VdbReader::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap())).unwrap();
        for g in test_grids() {
            let grid = reader.read_grid::<f32>(&g.name).unwrap_or_else(|e| panic!("vdb-rs cannot read {}: {e:?}", g.name));
            let mut theirs: Vec<PyActive> = grid
                .iter()
                .map(|(c, v, level)| {
                    let span = level.scale() as i32;
                    let min = [c.x as i32, c.y as i32, c.z as i32];
                    PyActive { min, max: [min[0] + span - 1, min[1] + span - 1, min[2] + span - 1], bits: v.to_bits() }
                })
                .collect();
            theirs.sort();
            // vdb-rs drops root tiles (4096³).
            let ours: Vec<PyActive> = active_items(&g.tree).into_iter().filter(|a| a.max[0] - a.min[0] + 1 < UPPER_SPAN).collect();
            assert_eq!(theirs.len(), ours.len(), "{}: active items", g.name);
            assert!(theirs == ours, "{}: vdb-rs sees different active values", g.name);
            let vs = match &grid.transform {
                vdb_rs::Map::UniformScaleMap { voxel_size, .. } => [voxel_size.x, voxel_size.y, voxel_size.z],
                vdb_rs::Map::ScaleTranslateMap { voxel_size, translation, .. } => {
                    assert_eq!([translation.x, translation.y, translation.z], g.transform.translation);
                    [voxel_size.x, voxel_size.y, voxel_size.z]
                }
            };
            assert_eq!(vs, g.transform.voxel_size(), "{}: voxel size", g.name);
        }
    }
}

const PY_WRITE: &str = r#"
import sys
import pyopenvdb as vdb
out = sys.argv[1]
ls = vdb.createLevelSetSphere(radius=8.0, center=(-3.0, 2.0, 1.5), voxelSize=0.25, halfWidth=3.0)
ls.name = 'sphere'
ls['mz_custom'] = 5
fog = vdb.FloatGrid(0.0)
fog.name = 'fog'
fog.gridClass = vdb.GridClass.FOG_VOLUME
fog.transform = vdb.createLinearTransform([[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, 0], [1, 2, 3, 1]])
fog.fill((8192, 0, 0), (8192 + 4095, 4095, 4095), 0.125, True)
fog.fill((-256, -128, 0), (-1, -1, 127), 0.5, True)
fog.fill((0, 0, 0), (7, 7, 7), 1.0, True)
fog.fill((16, 0, 0), (23, 7, 7), 0.25, False)
acc = fog.getAccessor()
for i in range(40):
    acc.setValueOn((-3 + i, 5, 9 - 2 * i), 0.01 * i)
acc.setValueOff((30, 30, 30), 0.75)
acc.setValueOff((31, 30, 30), -0.5)
fog['mz_label'] = 'pyfog'
plain = fog.deepCopy()
plain.name = 'plain'
plain.gridClass = vdb.GridClass.UNKNOWN
plain.transform = vdb.createLinearTransform([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 1]])
inst = fog.copy()
inst.name = 'fog_instance'
rotated = ls.deepCopy()
rotated.name = 'rotated'
rotated.transform = vdb.createLinearTransform([[0, 0.5, 0, 0], [-0.5, 0, 0, 0], [0, 0, 0.5, 0], [1, 2, 3, 1]])
vdb.write(out + '/py_blosc.vdb', grids=[ls, fog, plain, inst, rotated], metadata={'note': 'written by pyopenvdb', 'n': 3})
for g in (ls, fog, plain):
    g.saveFloatAsHalf = True
vdb.write(out + '/py_half.vdb', grids=[ls, fog, plain])
"#;

/// Compares our reading of a foreign file with pyopenvdb's reading of it.
fn check_foreign_file(path: &Path, expect_half: bool) -> VdbFile {
    let ours = read_file(path).unwrap_or_else(|e| panic!("we cannot read {}: {e}", path.display()));
    let mut probes = Vec::new();
    for g in &ours.grids {
        probes.extend(probe_coords(g.tree.as_ref().expect("float grid decoded")));
    }
    let dump = pyopenvdb_dump(path, &probes);
    assert_eq!(ours.grids.len(), dump.grids.len());
    for (k, v) in &ours.metadata {
        if let Some(p) = PyMeta::from_ours(v) {
            assert_eq!(dump.file_metadata.get(k), Some(&p), "file metadata {k}");
        }
    }
    for g in &ours.grids {
        let what = format!("{}/{}", path.display(), g.info.name);
        let py = dump.grid(&g.info.name);
        assert_eq!(g.info.type_name, FLOAT_GRID_TYPE, "{what}");
        assert_eq!(g.info.half_float, expect_half, "{what}");
        assert_eq!(g.info.class.map(|c| c.as_str().to_string()).unwrap_or_else(|| "unknown".into()), py.class, "{what}");
        for (k, v) in &g.info.metadata {
            if let Some(p) = PyMeta::from_ours(v) {
                assert_eq!(py.metadata.get(k), Some(&p), "{what}: metadata {k}");
            }
        }
        if g.info.transform.map.contains("Scale") {
            assert_eq!(g.info.transform.voxel_size(), py.voxel_size, "{what}: voxel size");
        }
        assert_eq!(g.info.transform.translation, py.origin, "{what}: translation");
        assert_same_values(py, g.tree.as_ref().unwrap(), &probes, &what);
    }
    ours
}

#[test]
fn we_read_files_written_by_openvdb() {
    require_pyopenvdb();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    run_python(PY_WRITE, &[d]);
    let blosc = check_foreign_file(&dir.path().join("py_blosc.vdb"), false);
    assert_eq!(blosc.file_version, 224);
    assert_eq!(blosc.grids[0].info.compression, 0x6, "pyopenvdb writes Blosc + active mask");
    assert_eq!(blosc.grids[0].info.class, Some(GridClass::LevelSet));
    assert_eq!(blosc.grids[1].info.class, Some(GridClass::FogVolume));
    let fog = blosc.grids[1].tree.as_ref().unwrap();
    assert_eq!(fog.root_tiles.len(), 1, "fill of a whole 4096³ block makes a root tile");
    let maps: Vec<&str> = blosc.grids.iter().map(|g| g.info.transform.map.as_str()).collect();
    assert_eq!(maps, ["UniformScaleMap", "UniformScaleTranslateMap", "ScaleMap", "UniformScaleTranslateMap", "AffineMap"]);
    assert_eq!(blosc.grids[2].info.transform.scale, [2.0, 1.0, 0.5]);
    assert_eq!(blosc.grids[4].info.transform.scale, [0.0, 0.0, 0.5], "AffineMap: the matrix diagonal");
    assert_eq!(blosc.grids[3].info.name, "fog_instance");
    assert_eq!(blosc.grids[3].tree.as_ref(), Some(fog), "an instance shares its parent's tree");
    assert!(blosc.grids[1]
        .info
        .metadata
        .iter()
        .any(|(k, v)| k == "file_delayed_load" && matches!(v, MetaValue::Other { type_name, .. } if type_name == "__delayedload")));

    let half = check_foreign_file(&dir.path().join("py_half.vdb"), true);
    assert_eq!(half.grids[0].info.compression, 0x6);

    // Damaged copies of OpenVDB's own files (c-blosc frames, halves) give
    // an error or a result, never a panic.
    for name in ["py_blosc.vdb", "py_half.vdb"] {
        let bytes = std::fs::read(dir.path().join(name)).unwrap();
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = |n: usize| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % n as u64) as usize
        };
        for _ in 0..300 {
            let n = rnd(bytes.len());
            assert!(read_from(&mut std::io::Cursor::new(&bytes[..n])).is_err());
            let mut b = bytes.clone();
            for _ in 0..3 {
                let at = rnd(b.len());
                b[at] ^= 1 << rnd(8);
            }
            let _ = read_from(&mut std::io::Cursor::new(&b));
        }
    }

    // vdb_tool re-encodes pyopenvdb's file with OpenVDB's other codecs.
    for codec in ["zip", "none", "active"] {
        let out = dir.path().join(format!("tool_{codec}.vdb"));
        let st = Command::new("vdb_tool")
            .args(["-read", dir.path().join("py_blosc.vdb").to_str().unwrap(), "-write", &format!("codec={codec}"), out.to_str().unwrap()])
            .output()
            .expect("run vdb_tool (Debian's libopenvdb-tools)");
        assert!(st.status.success(), "vdb_tool: {}", String::from_utf8_lossy(&st.stderr));
        let f = check_foreign_file(&out, false);
        let flags = |name: &str| f.grids.iter().find(|g| g.info.name == name).unwrap().info.compression;
        let flags = [flags("sphere"), flags("fog"), flags("plain")];
        match codec {
            // OpenVDB strips zip on level sets and fog volumes only.
            "zip" => assert_eq!(flags, [0x2, 0x2, 0x3]),
            "none" => assert_eq!(flags, [0x0, 0x0, 0x0]),
            _ => assert_eq!(flags, [0x2, 0x2, 0x2]),
        }
    }
}

/// Topology and buffers of a single-grid file: everything after the
/// transform (map name plus its 120- or 144-byte payload).
fn grid_body(bytes: &[u8]) -> &[u8] {
    for (map, payload) in [("UniformScaleTranslateMap", 144), ("ScaleTranslateMap", 144), ("UniformScaleMap", 120)] {
        let mut tagged = (map.len() as u32).to_le_bytes().to_vec();
        tagged.extend_from_slice(map.as_bytes());
        if let Some(i) = bytes.windows(tagged.len()).position(|w| w == tagged) {
            return &bytes[i + tagged.len() + payload..];
        }
    }
    panic!("no transform found");
}

#[test]
fn mask_compression_matches_openvdb_bytes() {
    // OpenVDB re-encoding our uncompressed active-mask file must give the
    // same topology and buffer bytes: the same per-node metadata bytes,
    // inactive values, selection masks and active values, and, saved as
    // halves (`bits=16`, OpenVDB's saveFloatAsHalf), the same bytes as our
    // half file. (The "misc" grid is left out: OpenVDB compares with ==,
    // so it folds −0.0 into +0.0 where we keep the sign.)
    let dir = tempfile::tempdir().unwrap();
    for g in &test_grids()[..2] {
        let full = dir.path().join(format!("{}.vdb", g.name));
        write_file(&full, &[g], &WriteOptions { codec: Codec::None, active_mask: true, file_metadata: vec![], half_float: false }).unwrap();
        for half in [false, true] {
            let ours = dir.path().join(format!("{}_{half}.vdb", g.name));
            write_file(&ours, &[g], &WriteOptions { codec: Codec::None, active_mask: true, file_metadata: vec![], half_float: half }).unwrap();
            let theirs = dir.path().join(format!("{}_{half}_tool.vdb", g.name));
            let bits = if half { "bits=16" } else { "bits=32" };
            let st = Command::new("vdb_tool")
                .args(["-read", full.to_str().unwrap(), "-write", "codec=active", bits, theirs.to_str().unwrap()])
                .output()
                .expect("run vdb_tool (Debian's libopenvdb-tools)");
            assert!(st.status.success(), "vdb_tool: {}", String::from_utf8_lossy(&st.stderr));
            let (a, b) = (std::fs::read(&ours).unwrap(), std::fs::read(&theirs).unwrap());
            let (a, b) = (grid_body(&a), grid_body(&b));
            assert_eq!(a.len(), b.len(), "{} (half {half}): body sizes differ", g.name);
            assert!(a == b, "{} (half {half}): bodies differ from byte {:?}", g.name, a.iter().zip(b).position(|(x, y)| x != y));
            if half {
                assert!(a.len() < grid_body(&std::fs::read(&full).unwrap()).len(), "{}: the half body is no shorter", g.name);
            }
        }
    }
}
