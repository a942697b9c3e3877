//! Bounded, deterministic fuzzing of every input parser: binary and ASCII
//! STL, OBJ, PLY (ASCII and both binary byte orders), OFF, glTF (`.glb`,
//! and `.gltf` with embedded buffers), and our VDB reader with what
//! `inspect`, `topology` and a level-set input do with a tree it returns
//! (the zero crossing's mesher, on trees of at most 64 leaves).
//!
//! Each parser gets [`CASES`] inputs, each made from one of a few real
//! files (written here by the project's own writers and generators, so
//! nothing is downloaded) by one to three seeded mutations: truncation,
//! byte flips, huge or negative values in binary count and index fields,
//! NaN and infinite floats, text tokens replaced by huge counts, bad
//! indices and non-numbers, deleted and repeated ranges. Case `i` of a
//! parser is drawn from its own ChaCha8 stream, so a failing case is
//! reproduced by its number alone (`FUZZ_CASE=i`).
//!
//! Every input must come back (as a mesh or an error) without a panic,
//! within [`TIME_LIMIT`] (a watchdog thread stops the whole test binary
//! naming the case if one does not), and with its peak heap growth under
//! [`memory_bound`] of its length: a count declared in a header never
//! allocates before the bytes it counts are there. The heap is measured
//! by a counting global allocator; the fuzz tests take a lock so that only
//! one runs at a time and the figures are its own.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Cursor;
use std::path::Path;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use medzone::mesh::{self, Mesh};
use medzone::tiles::Storage;
use medzone::vdb::{self, Codec, Grid, GridClass, Transform, WriteOptions};
use medzone::voxelset::VoxelSet;

/// Inputs per mesh parser.
const CASES: u64 = 20_000;

/// Inputs of the VDB reader (each also goes through the set conversion and,
/// when small enough, the topology passes).
const VDB_CASES: u64 = 10_000;

/// Longest time one input may take.
const TIME_LIMIT: Duration = Duration::from_secs(5);

/// Largest heap growth while one input of `len` bytes is read: a fixed
/// allowance (thread-pool and parser buffers) and 64 bytes per input byte
/// (a welded, indexed mesh with its edge lists takes at most about 30 per
/// byte of the densest format, binary STL; a VDB tree about 16).
fn memory_bound(len: usize) -> usize {
    (8 << 20) + 64 * len
}

// ------------------------------------------------------------ measuring

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(n: usize) {
    let now = CURRENT.fetch_add(n, Relaxed) + n;
    PEAK.fetch_max(now, Relaxed);
}

// SAFETY: every call is passed on to the system allocator unchanged; the
// counters only observe sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        CURRENT.fetch_sub(l.size(), Relaxed);
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            if new >= l.size() {
                grew(new - l.size());
            } else {
                CURRENT.fetch_sub(l.size() - new, Relaxed);
            }
        }
        q
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// One fuzz test at a time, so the heap figures are its own.
static SERIAL: Mutex<()> = Mutex::new(());

/// What is running now, for the watchdog: the case's start (ms since
/// [`epoch`], 0 when idle) and its number.
static STARTED_MS: AtomicU64 = AtomicU64::new(0);
static CASE: AtomicU64 = AtomicU64::new(0);
static PARSER: Mutex<&str> = Mutex::new("");

fn epoch() -> Instant {
    static E: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    *E.get_or_init(Instant::now)
}

fn now_ms() -> u64 {
    epoch().elapsed().as_millis() as u64 + 1
}

/// Starts (once) a thread that stops the process when a case runs over
/// [`TIME_LIMIT`]: a hang must fail the test, not stall it.
fn watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        std::thread::spawn(|| loop {
            std::thread::sleep(Duration::from_millis(100));
            let s = STARTED_MS.load(Relaxed);
            if s != 0 && now_ms().saturating_sub(s) > TIME_LIMIT.as_millis() as u64 {
                let parser = *PARSER.lock().unwrap_or_else(|e| e.into_inner());
                eprintln!("fuzz: {parser} case {} still running after {TIME_LIMIT:?} (a hang); rerun with FUZZ_CASE", CASE.load(Relaxed));
                std::process::exit(101);
            }
        });
    });
}

/// Runs `read` on `bytes` as case `case` of `parser` and checks time and
/// memory; returns what `read` said (accepted or not).
fn check(parser: &'static str, case: u64, bytes: &[u8], read: &dyn Fn(&[u8]) -> bool) -> bool {
    *PARSER.lock().unwrap() = parser;
    CASE.store(case, Relaxed);
    let base = CURRENT.load(Relaxed);
    PEAK.store(base, Relaxed);
    let t = Instant::now();
    STARTED_MS.store(now_ms(), Relaxed);
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(bytes)));
    STARTED_MS.store(0, Relaxed);
    let took = t.elapsed();
    let peak = PEAK.load(Relaxed).saturating_sub(base);
    let Ok(accepted) = outcome else { panic!("{parser} case {case} ({} bytes): panicked", bytes.len()) };
    assert!(took <= TIME_LIMIT, "{parser} case {case}: took {took:?}");
    assert!(
        peak <= memory_bound(bytes.len()),
        "{parser} case {case}: the heap grew by {peak} bytes reading {} bytes (bound {})",
        bytes.len(),
        memory_bound(bytes.len())
    );
    accepted
}

// ------------------------------------------------------------ mutating

/// Values that make counts, sizes and indices absurd.
const HUGE: [u64; 10] = [u32::MAX as u64, i32::MAX as u64, 1 << 31, 1 << 30, 1 << 24, 0, u64::MAX, i64::MAX as u64, 1 << 40, 65_535];

/// Text that replaces a token of a text format.
const TOKENS: [&str; 16] = [
    "nan",
    "inf",
    "-inf",
    "1e999",
    "-1",
    "0",
    "4294967295",
    "4294967296",
    "99999999999999999999",
    "-2147483648",
    "2147483647",
    "3000000000",
    "",
    "x",
    "1.5",
    "1e-320",
];

fn mutate(rng: &mut ChaCha8Rng, seed: &[u8], text: bool) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..=3) {
        let len = b.len().max(1);
        match rng.random_range(0..8) {
            0 => b.truncate(rng.random_range(0..len)),
            1 => {
                for _ in 0..rng.random_range(1..=8) {
                    let at = rng.random_range(0..len);
                    if let Some(x) = b.get_mut(at) {
                        *x ^= rng.random_range(1..=255u8);
                    }
                }
            }
            2 => {
                // A huge value in a 4- or 8-byte field (counts, sizes, offsets).
                let v = HUGE[rng.random_range(0..HUGE.len())];
                let at = rng.random_range(0..len);
                let bytes: Vec<u8> = if rng.random_bool(0.5) { (v as u32).to_le_bytes().to_vec() } else { v.to_le_bytes().to_vec() };
                for (k, x) in bytes.into_iter().enumerate() {
                    if let Some(y) = b.get_mut(at + k) {
                        *y = x;
                    }
                }
            }
            3 => {
                // A non-finite float.
                let v = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -0.0][rng.random_range(0..5)];
                let at = rng.random_range(0..len) & !3;
                if rng.random_bool(0.5) {
                    for (k, x) in v.to_le_bytes().into_iter().enumerate() {
                        if let Some(y) = b.get_mut(at + k) {
                            *y = x;
                        }
                    }
                } else {
                    for (k, x) in f64::from(v).to_le_bytes().into_iter().enumerate() {
                        if let Some(y) = b.get_mut(at + k) {
                            *y = x;
                        }
                    }
                }
            }
            4 if text => {
                // A token (number, keyword) replaced.
                let starts: Vec<usize> = (0..b.len()).filter(|&i| !b[i].is_ascii_whitespace() && (i == 0 || b[i - 1].is_ascii_whitespace())).collect();
                if let Some(&s) = starts.get(rng.random_range(0..starts.len().max(1))) {
                    let e = (s..b.len()).find(|&i| b[i].is_ascii_whitespace()).unwrap_or(b.len());
                    let t = TOKENS[rng.random_range(0..TOKENS.len())];
                    b.splice(s..e, t.bytes());
                }
            }
            4 | 5 => {
                // A range deleted.
                let at = rng.random_range(0..len);
                let n = rng.random_range(1..=64).min(b.len().saturating_sub(at));
                b.drain(at..at + n);
            }
            6 => {
                // A range repeated (more elements than declared, or repeated faces).
                let at = rng.random_range(0..len);
                let n = rng.random_range(1..=256).min(b.len().saturating_sub(at));
                let chunk: Vec<u8> = b[at..at + n].to_vec();
                for _ in 0..rng.random_range(1..=4) {
                    b.splice(at..at, chunk.iter().copied());
                }
            }
            _ => {
                // A line (text) or a byte range moved elsewhere.
                let at = rng.random_range(0..len);
                let n = rng.random_range(1..=32).min(b.len().saturating_sub(at));
                let chunk: Vec<u8> = b.drain(at..at + n).collect();
                let to = rng.random_range(0..=b.len());
                b.splice(to..to, chunk);
            }
        }
    }
    b
}

/// Runs `cases` cases of one parser: seed files `seeds`, `text` mutations
/// allowed, each input read by `read` (which says whether it was
/// accepted). Both outcomes must be common, or the mutations would test
/// only one path.
fn fuzz(parser: &'static str, stream: u64, cases: u64, seeds: &[Vec<u8>], text: bool, read: &dyn Fn(&[u8]) -> bool) {
    fuzz_reading(parser, stream, cases, seeds, text, 50, read);
}

/// [`fuzz`], where at least one case in `floor` must be read and one
/// refused (JSON survives a mutation far more rarely than binary formats).
fn fuzz_reading(parser: &'static str, stream: u64, cases: u64, seeds: &[Vec<u8>], text: bool, floor: u64, read: &dyn Fn(&[u8]) -> bool) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    watchdog();
    // Warm up the thread pool and lazy statics, which would count as growth.
    for s in seeds {
        assert!(read(s), "{parser}: a seed file is not read");
    }
    let one: Option<u64> = std::env::var("FUZZ_CASE").ok().and_then(|c| c.parse().ok());
    let t = Instant::now();
    let mut accepted = 0;
    for case in 0..cases {
        if one.is_some_and(|c| c != case) {
            continue;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(stream.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ case);
        let seed = &seeds[rng.random_range(0..seeds.len())];
        let bytes = mutate(&mut rng, seed, text);
        accepted += u64::from(check(parser, case, &bytes, read));
    }
    eprintln!("fuzz: {parser}: {cases} inputs in {:.1?}, {accepted} read, {} refused", t.elapsed(), cases - accepted);
    if one.is_none() {
        assert!(accepted >= cases / floor && cases - accepted >= cases / floor, "{parser}: {accepted} of {cases} read");
    }
}

/// The harness itself: a reader that allocates far more than its input
/// fails the memory check.
#[test]
#[should_panic(expected = "the heap grew")]
fn an_allocation_out_of_proportion_fails() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    check("greedy", 0, &[0; 16], &|b: &[u8]| std::hint::black_box(vec![1u8; 64 << 20]).len() > b.len());
}

// ------------------------------------------------------------ seed files

fn tetra_and_icosphere() -> Vec<Mesh> {
    let (v, t) = medzone::testmesh::icosphere(1);
    let (tv, tt) = medzone::testmesh::torus(1.0, 0.3, 8, 6);
    vec![
        Mesh { vertices: vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z], triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]] },
        Mesh { vertices: v, triangles: t },
        Mesh { vertices: tv, triangles: tt },
    ]
}

fn binary_stl(m: &Mesh) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.stl");
    mesh::write_stl(m, &p).unwrap();
    std::fs::read(p).unwrap()
}

fn ascii_stl(m: &Mesh) -> Vec<u8> {
    let mut s = String::from("solid fuzz\n");
    for t in &m.triangles {
        s += "facet normal 0 0 0\n outer loop\n";
        for &i in t {
            let v = m.vertices[i as usize];
            s += &format!("  vertex {} {} {}\n", v.x as f32, v.y as f32, v.z as f32);
        }
        s += " endloop\nendfacet\n";
    }
    (s + "endsolid fuzz\n").into_bytes()
}

/// OBJ with normals, texture coordinates, groups, quads, a polygon and
/// relative indices.
fn obj(m: &Mesh) -> Vec<u8> {
    let mut s = String::from("# fuzz\nmtllib none.mtl\no first\n");
    for v in &m.vertices {
        s += &format!("v {} {} {}\n", v.x, v.y, v.z);
    }
    s += "vt 0 0\nvt 1 0\nvn 0 0 1\ng half\nusemtl red\n";
    let n = m.triangles.len();
    for (k, t) in m.triangles.iter().enumerate() {
        if k == n / 2 {
            s += "g other\n";
        }
        match k % 3 {
            0 => s += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1),
            1 => s += &format!("f {}/1/1 {}/2/1 {}/1/1\n", t[0] + 1, t[1] + 1, t[2] + 1),
            _ => {
                let rel = |i: u32| i as i64 - m.vertices.len() as i64;
                s += &format!("f {}//1 {}//1 {}//1\n", rel(t[0]), rel(t[1]), rel(t[2]));
            }
        }
    }
    s += "f 1 2 3 4\nf 1 2 3 4 1 2 3 4 1 2 3 4 1 2 3 4 1 2 3\nl 1 2\np 3\n";
    s.into_bytes()
}

fn off(m: &Mesh) -> Vec<u8> {
    let mut s = format!("OFF\n# fuzz\n{} {} 0\n", m.vertices.len(), m.triangles.len() + 1);
    for v in &m.vertices {
        s += &format!("{} {} {}\n", v.x, v.y, v.z);
    }
    for t in &m.triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s += "4 0 1 2 3\n";
    s.into_bytes()
}

fn ply_ascii(m: &Mesh) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment fuzz\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nelement face {}\nproperty list uchar int vertex_indices\nelement edge 1\nproperty int vertex1\n\
         property int vertex2\nend_header\n",
        m.vertices.len(),
        m.triangles.len()
    );
    for v in &m.vertices {
        s += &format!("{} {} {} 200\n", v.x, v.y, v.z);
    }
    for t in &m.triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    (s + "0 1\n").into_bytes()
}

fn ply_binary(m: &Mesh, big: bool) -> Vec<u8> {
    let order = if big { "binary_big_endian" } else { "binary_little_endian" };
    let mut b = format!(
        "ply\nformat {order} 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n\
         element face {}\nproperty uchar flags\nproperty list uchar uint vertex_indices\nend_header\n",
        m.vertices.len(),
        m.triangles.len()
    )
    .into_bytes();
    for v in &m.vertices {
        for c in v.to_array() {
            b.extend(if big { c.to_be_bytes() } else { c.to_le_bytes() });
        }
    }
    for t in &m.triangles {
        b.push(1);
        b.push(3);
        for &i in t {
            b.extend(if big { i.to_be_bytes() } else { i.to_le_bytes() });
        }
    }
    b
}

/// VDB files from our writer: a builtin's level set (leaves and tiles)
/// with a fog grid beside it, in each codec, with and without the
/// active-mask compression.
fn vdb_files() -> Vec<Vec<u8>> {
    use medzone::input::{InputOptions, Source};
    let opts = InputOptions { sign: medzone::distance::SignMode::Auto, builtin: medzone::builtin::BuiltinParams::default(), grid: None };
    let source = Source::open("builtin:torus", &opts).unwrap();
    let spec = medzone::lattice::GridSpec::with_resolution(source.bounds(), 12, 4);
    let (tree, _) = source.level_set(&spec, 3.0, &Storage::MEMORY, &medzone::progress::NoProgress).unwrap().into_memory().unwrap();
    let mut fog = medzone::tree::Tree::new(0.0);
    for c in [[0, 0, 0], [5, -9, 3], [-130, 2, 7], [4000, 0, -4100]] {
        fog.set_voxel(c, 0.5, true);
    }
    let grids = [
        Grid { name: "df".into(), class: GridClass::LevelSet, transform: Transform::uniform(spec.voxel_size), tree, metadata: Vec::new() },
        Grid { name: "fog".into(), class: GridClass::FogVolume, transform: Transform::uniform(0.5), tree: fog, metadata: Vec::new() },
    ];
    let mut out = Vec::new();
    for (codec, mask) in [(Codec::None, false), (Codec::Zip, true), (Codec::Blosc, true), (Codec::Blosc, false)] {
        let mut c = Cursor::new(Vec::new());
        vdb::write_to(&mut c, &[&grids[0], &grids[1]], &WriteOptions { codec, active_mask: mask, ..WriteOptions::default() }).unwrap();
        out.push(c.into_inner());
    }
    out
}

/// glTF seeds: the `.glb` fixture (strips under nested node transforms)
/// and the seed meshes as binary glTF.
fn glb_files() -> Vec<Vec<u8>> {
    let mut out = vec![std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/gltf/torus.glb")).unwrap()];
    for m in tetra_and_icosphere() {
        let (json, bin) = gltf_parts(&m, None);
        let json = pad4(json, b' ');
        let bin = pad4(bin, 0);
        let mut b = Vec::new();
        b.extend(b"glTF");
        b.extend(2u32.to_le_bytes());
        b.extend(((12 + 8 + json.len() + 8 + bin.len()) as u32).to_le_bytes());
        b.extend((json.len() as u32).to_le_bytes());
        b.extend(b"JSON");
        b.extend(json);
        b.extend((bin.len() as u32).to_le_bytes());
        b.extend(b"BIN\0");
        b.extend(bin);
        out.push(b);
    }
    out
}

/// `.gltf` seeds: the cube fixture (six fans under a mirroring node) with
/// its external buffer, named from the crate's folder (the tests' working
/// folder), and the tetrahedron with its buffer as a `data:` URI.
fn gltf_texts() -> Vec<Vec<u8>> {
    use base64::Engine as _;
    let cube = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/gltf/cube.gltf")).unwrap();
    let tetra = &tetra_and_icosphere()[0];
    let bin = gltf_parts(tetra, None).1;
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&bin));
    vec![cube.replace("\"cube.bin\"", "\"fixtures/gltf/cube.bin\"").into_bytes(), gltf_parts(tetra, Some(&uri)).0]
}

fn pad4(mut b: Vec<u8>, fill: u8) -> Vec<u8> {
    while !b.len().is_multiple_of(4) {
        b.push(fill);
    }
    b
}

/// A glTF document of one mesh under a translated node, and its buffer
/// (f32 positions, u32 indices); the buffer is the GLB chunk unless `uri`.
fn gltf_parts(m: &Mesh, uri: Option<&str>) -> (Vec<u8>, Vec<u8>) {
    let mut bin: Vec<u8> = m.vertices.iter().flat_map(|v| v.to_array()).flat_map(|x| (x as f32).to_le_bytes()).collect();
    let pos_len = bin.len();
    bin.extend(m.triangles.iter().flatten().flat_map(|i| i.to_le_bytes()));
    let f = |v: DVec3| v.to_array().map(|x| x as f32);
    let lo = m.vertices.iter().map(|&v| f(v)).fold([f32::INFINITY; 3], |a, b| [0, 1, 2].map(|k| a[k].min(b[k])));
    let hi = m.vertices.iter().map(|&v| f(v)).fold([f32::NEG_INFINITY; 3], |a, b| [0, 1, 2].map(|k| a[k].max(b[k])));
    let mut buffer = serde_json::json!({"byteLength": bin.len()});
    if let Some(u) = uri {
        buffer["uri"] = u.into();
    }
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": [0.5, 0, -1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": m.vertices.len(), "type": "VEC3", "min": lo, "max": hi},
            {"bufferView": 1, "componentType": 5125, "count": m.triangles.len() * 3, "type": "SCALAR"}
        ],
        "bufferViews": [{"buffer": 0, "byteLength": pos_len}, {"buffer": 0, "byteOffset": pos_len, "byteLength": bin.len() - pos_len}],
        "buffers": [buffer]
    });
    (serde_json::to_vec(&doc).unwrap(), bin)
}

// ------------------------------------------------------------ readers

fn read_mesh(name: &'static str) -> impl Fn(&[u8]) -> bool {
    move |b: &[u8]| {
        let Ok(m) = mesh::parse(Path::new(name), b) else { return false };
        // What the input stage relies on: indices in range, triangles left.
        assert!(!m.mesh.triangles.is_empty());
        let n = m.mesh.vertices.len() as u32;
        assert!(m.mesh.triangles.iter().flatten().all(|&i| i < n));
        assert!(m.mesh.vertices.iter().all(|v| v.is_finite()));
        true
    }
}

/// Most 8³ blocks a set's box may hold here (the binary's limit comes from
/// the memory budget; this keeps each case quick).
const FUZZ_BLOCKS: u64 = 1 << 12;

/// The VDB reader, then what `inspect`, `topology` and a level-set input
/// do with each tree.
fn read_vdb(b: &[u8]) -> bool {
    let Ok(f) = vdb::read_from(&mut Cursor::new(b)) else { return false };
    for g in &f.grids {
        let _ = medzone::input::level_set::index_to_world(&g.info);
        let Some(t) = &g.tree else { continue };
        let _ = (t.leaf_count(), t.active_voxel_count(), t.active_bbox(), t.active_value_range());
        if t.leaf_count() <= 64 {
            if let Ok(m) = medzone::volume_to_mesh::zero_crossing(t) {
                assert!(mesh::edge_report(&m).is_closed_manifold(), "a zero crossing's mesh is not closed");
            }
        }
        let set =
            if g.info.class == Some(GridClass::LevelSet) { VoxelSet::inside_of_checked(t, FUZZ_BLOCKS) } else { VoxelSet::active_of_checked(t, FUZZ_BLOCKS) };
        if let Ok(set) = set {
            let _ = medzone::topology::betti(&set);
        }
    }
    true
}

// ------------------------------------------------------------ the runs

#[test]
fn fuzz_binary_stl() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().map(binary_stl).collect();
    fuzz("binary STL", 1, CASES, &seeds, false, &read_mesh("f.stl"));
}

#[test]
fn fuzz_ascii_stl() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().map(ascii_stl).collect();
    fuzz("ASCII STL", 2, CASES, &seeds, true, &read_mesh("f.stl"));
}

#[test]
fn fuzz_obj() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().map(obj).collect();
    fuzz("OBJ", 3, CASES, &seeds, true, &read_mesh("f.obj"));
}

#[test]
fn fuzz_ascii_ply() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().map(ply_ascii).collect();
    fuzz("ASCII PLY", 4, CASES, &seeds, true, &read_mesh("f.ply"));
}

#[test]
fn fuzz_binary_ply() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().flat_map(|m| [ply_binary(m, false), ply_binary(m, true)]).collect();
    fuzz("binary PLY", 5, CASES, &seeds, false, &read_mesh("f.ply"));
}

#[test]
fn fuzz_off() {
    let seeds: Vec<Vec<u8>> = tetra_and_icosphere().iter().map(off).collect();
    fuzz("OFF", 6, CASES, &seeds, true, &read_mesh("f.off"));
}

#[test]
fn fuzz_vdb() {
    fuzz("VDB", 7, VDB_CASES, &vdb_files(), false, &read_vdb);
}

#[test]
fn fuzz_glb() {
    fuzz("glTF binary", 8, CASES, &glb_files(), false, &read_mesh("f.glb"));
}

#[test]
fn fuzz_gltf_text() {
    fuzz_reading("glTF text", 9, CASES, &gltf_texts(), true, 1000, &read_mesh("f.gltf"));
}
