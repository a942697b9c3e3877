//! Triangle meshes: reading STL, OBJ, PLY, OFF and glTF files, writing
//! binary STL, checking edge topology, and polygonizing implicit functions
//! with marching tetrahedra.

use std::fmt;
use std::fs;
use std::io::{self, Cursor, Read, Write};
use std::path::{Path, PathBuf};

use glam::DVec3;
use ply_rs_bw::parser::{ParseError as PlyError, Parser, Reader};
use ply_rs_bw::ply::{Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};
use rayon::prelude::*;

use crate::geom::Aabb;

#[path = "gltf.rs"]
mod gltf_file;
pub use gltf_file::{external_files as gltf_external_files, MAX_TRIANGLES_PER_BYTE as GLTF_MAX_TRIANGLES_PER_BYTE};

/// An indexed triangle mesh. Every index in `triangles` is `< vertices.len()`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<DVec3>,
    /// Corner indices into `vertices`; counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// The volume the triangles enclose, signed: positive when they face
    /// outward (exact for a closed mesh).
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.triangle(i);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// The box around the triangles' corners (unused vertices are ignored).
    pub fn bounds(&self) -> Aabb {
        Aabb::from_points(self.triangles.iter().flatten().map(|&i| self.vertices[i as usize]))
    }

    /// The corners of triangle `i`.
    pub fn triangle(&self, i: usize) -> [DVec3; 3] {
        self.triangles[i].map(|v| self.vertices[v as usize])
    }
}

/// A mesh file format, chosen by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    /// STL, binary or ASCII (`.stl`).
    Stl,
    /// Wavefront OBJ (`.obj`).
    Obj,
    /// Stanford PLY, ASCII or binary (`.ply`).
    Ply,
    /// Object File Format (`.off`).
    Off,
    /// glTF 2.0 as JSON with its buffers (`.gltf`).
    Gltf,
    /// Binary glTF 2.0 (`.glb`).
    Glb,
    /// The zero crossing of an OpenVDB level set, meshed
    /// ([`crate::input`]; never chosen by extension here).
    LevelSet,
}

impl MeshFormat {
    /// The format named by `path`'s extension, ignoring case.
    fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "stl" => Some(Self::Stl),
            "obj" => Some(Self::Obj),
            "ply" => Some(Self::Ply),
            "off" => Some(Self::Off),
            "gltf" => Some(Self::Gltf),
            "glb" => Some(Self::Glb),
            _ => None,
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Stl => "stl",
            Self::Obj => "obj",
            Self::Ply => "ply",
            Self::Off => "off",
            Self::Gltf => "gltf",
            Self::Glb => "glb",
            Self::LevelSet => "level set",
        })
    }
}

/// A mesh read by [`load`], with what reading it found.
#[derive(Clone, Debug)]
pub struct LoadedMesh {
    /// The welded mesh, degenerate and duplicate triangles removed, closed
    /// components wound inward flipped.
    pub mesh: Mesh,
    /// The format it was read as.
    pub format: MeshFormat,
    /// How many degenerate triangles (and faces of fewer than 3 vertices) were dropped.
    pub dropped_degenerate: usize,
    /// How many triangles were dropped for having the same corners as an
    /// earlier one (in any order).
    pub dropped_duplicate: usize,
    /// How many closed components wound inward were flipped.
    pub flipped_components: usize,
    /// How the mesh's edges are shared.
    pub edges: EdgeReport,
    /// [`folded_edges`] of a closed, consistently oriented mesh; 0 for any
    /// other (its sign does not use pseudo-normals).
    pub folded_edges: usize,
    /// Human-readable notes on anything suspicious; empty for a clean closed mesh.
    pub warnings: Vec<String>,
}

/// Why a mesh could not be read or written.
#[derive(thiserror::Error, Debug)]
pub enum MeshError {
    /// The file does not exist.
    #[error("{}: no such file", .path.display())]
    NotFound {
        /// The file.
        path: PathBuf,
    },
    /// The file exists but could not be read.
    #[error("cannot read {}: {source}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: io::Error,
    },
    /// The output file could not be written.
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: io::Error,
    },
    /// The extension names no supported format.
    #[error("{}: unknown mesh file extension (expected .stl, .obj, .ply, .off, .gltf or .glb; or .vdb for a level set)", .path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The content does not follow the format.
    #[error("{}: malformed {format} file: {detail}", .path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The format it was read as.
        format: MeshFormat,
        /// What was wrong, and where.
        detail: String,
    },
    /// The content stops before the end its header announced.
    #[error("{}: truncated {format} file: {detail}", .path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// The format it was read as.
        format: MeshFormat,
        /// How far it got.
        detail: String,
    },
    /// A coordinate is NaN or infinite.
    #[error("{}: {what} has a non-finite coordinate", .path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The offending vertex or triangle, in the file's own numbering.
        what: String,
    },
    /// No triangle is left once degenerate ones are dropped.
    #[error("{}: no triangles ({dropped} degenerate ones dropped)", .path.display())]
    NoTriangles {
        /// The file.
        path: PathBuf,
        /// How many degenerate triangles were dropped.
        dropped: usize,
    },
}

/// How a format reader failed, before the path and format are attached.
#[derive(Debug)]
enum Bad {
    Malformed(String),
    Truncated(String),
    NonFinite(String),
    /// Reading the file failed part way.
    Io(io::Error),
}

impl Bad {
    fn into_error(self, path: &Path, format: MeshFormat) -> MeshError {
        let path = path.to_owned();
        match self {
            Bad::Malformed(detail) => MeshError::Malformed { path, format, detail },
            Bad::Truncated(detail) => MeshError::Truncated { path, format, detail },
            Bad::NonFinite(what) => MeshError::NonFinite { path, what },
            Bad::Io(source) => MeshError::Read { path, source },
        }
    }
}

/// What a format reader produces: a mesh with checked indices.
#[derive(Default)]
struct Parsed {
    mesh: Mesh,
    /// Whether the reader welded the vertices already, as [`weld`] does.
    welded: bool,
    /// Faces of fewer than three vertices, already skipped.
    dropped: usize,
    warnings: Vec<String>,
}

/// Reads a mesh, choosing the format by extension (case-insensitive).
///
/// Vertices with identical coordinates are welded (STL stores none shared;
/// OBJ and PLY often split them at texture seams), polygons are
/// triangulated ([`triangulate_polygon`]), degenerate triangles and
/// duplicates (the same three corners in any order) are dropped and
/// counted, and closed components wound inward are flipped
/// ([`orient_closed_components`]). A mesh that is not a consistently
/// oriented closed manifold loads with a warning.
pub fn load(path: &Path) -> Result<LoadedMesh, MeshError> {
    let format = mesh_format(path)?;
    let read_error = |source: io::Error| match source.kind() {
        io::ErrorKind::NotFound => MeshError::NotFound { path: path.to_owned() },
        _ => MeshError::Read { path: path.to_owned(), source },
    };
    let parsed = if format == MeshFormat::Stl {
        stl::read_stl(&mut crate::infile::open(path).map_err(read_error)?)
    } else {
        parse_as(path, format, &crate::infile::read(path).map_err(read_error)?)
    };
    let parsed = parsed.map_err(|bad| match bad {
        Bad::Io(source) => read_error(source),
        bad => bad.into_error(path, format),
    })?;
    finish(path, format, parsed)
}

/// [`load`] of a file's content `bytes`; `path` gives the format (by its
/// extension) and names the file in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<LoadedMesh, MeshError> {
    let format = mesh_format(path)?;
    let parsed = parse_as(path, format, bytes).map_err(|bad| bad.into_error(path, format))?;
    finish(path, format, parsed)
}

/// The mesh format `path`'s extension names (a `.vdb` file is no mesh).
fn mesh_format(path: &Path) -> Result<MeshFormat, MeshError> {
    match MeshFormat::from_path(path) {
        Some(MeshFormat::LevelSet) | None => Err(MeshError::UnknownFormat { path: path.to_owned() }),
        Some(format) => Ok(format),
    }
}

fn parse_as(path: &Path, format: MeshFormat, bytes: &[u8]) -> Result<Parsed, Bad> {
    match format {
        MeshFormat::Stl => parse_stl(bytes),
        MeshFormat::Obj => parse_obj(bytes),
        MeshFormat::Ply => parse_ply(bytes),
        MeshFormat::Off => parse_off(bytes),
        MeshFormat::Gltf | MeshFormat::Glb => gltf_file::parse_gltf(path, bytes),
        MeshFormat::LevelSet => Err(Bad::Malformed("a .vdb file is read by the level-set input, not as a mesh".into())),
    }
}

/// [`load`]'s checks and repairs on a mesh made in memory (`format` says
/// what from): welded, degenerate and duplicate triangles dropped, closed
/// components wound inward flipped, warnings for the rest.
///
/// # Errors
/// [`MeshError::NoTriangles`] when no triangle is left.
pub fn from_mesh(path: &Path, format: MeshFormat, mesh: Mesh) -> Result<LoadedMesh, MeshError> {
    finish(path, format, Parsed { mesh, welded: false, dropped: 0, warnings: Vec::new() })
}

fn finish(path: &Path, format: MeshFormat, parsed: Parsed) -> Result<LoadedMesh, MeshError> {
    let Parsed { mesh, welded, mut dropped, mut warnings } = parsed;
    let mut mesh = if welded { mesh } else { weld(mesh) };
    let before = mesh.triangles.len();
    let vertices = &mesh.vertices;
    mesh.triangles.retain(|&[a, b, c]| {
        let [p, q, r] = [a, b, c].map(|i| vertices[i as usize]);
        a != b && b != c && c != a && (q - p).cross(r - p) != DVec3::ZERO
    });
    dropped += before - mesh.triangles.len();
    if mesh.triangles.is_empty() {
        return Err(MeshError::NoTriangles { path: path.to_owned(), dropped });
    }
    let mut incidence = EdgeIncidence::new(&mesh.triangles, mesh.vertices.len());
    let duplicate = incidence.later_duplicates(&mesh.triangles);
    if !duplicate.is_empty() {
        let mut t = 0;
        let mut next = duplicate.iter().peekable();
        mesh.triangles.retain(|_| {
            t += 1;
            let drop = next.next_if(|&&d| d as usize == t - 1).is_some();
            !drop
        });
        incidence = EdgeIncidence::new(&mesh.triangles, mesh.vertices.len());
    }
    let duplicate = duplicate.len();
    match (dropped, duplicate) {
        (0, 0) => {}
        (d, 0) => warnings.push(format!("dropped {d} degenerate triangles (zero area or a repeated vertex)")),
        (0, u) => warnings.push(format!("dropped {u} duplicate triangles (the same corners as an earlier one)")),
        (d, u) => {
            warnings.push(format!("dropped {d} degenerate and {u} duplicate triangles (zero area or a repeated vertex; the same corners as an earlier one)"))
        }
    }
    // Two triangles that share an edge are in one component and flip
    // together, so how edges are shared and folded does not depend on the
    // flips.
    let edges = incidence.report(&mesh.triangles);
    let flipped = orient_with(&mut mesh, &incidence);
    if flipped > 0 {
        warnings.push(format!("flipped {flipped} closed components wound inward (their triangles faced into the solid)"));
    }
    if edges.boundary_edges + edges.non_manifold_edges > 0 {
        warnings.push(format!(
            "mesh is not closed: {} boundary edges, {} non-manifold edges; the sign will use the magnitude of the generalized winding number, whatever the orientation",
            edges.boundary_edges, edges.non_manifold_edges
        ));
    }
    if edges.inconsistent_edges > 0 {
        warnings.push(format!(
            "mesh is not consistently oriented: {} edges join triangles of opposite orientation; the sign will use the magnitude of the generalized winding number",
            edges.inconsistent_edges
        ));
    }
    let folded = if edges.is_closed_manifold() { incidence.folded(&mesh) } else { 0 };
    Ok(LoadedMesh {
        mesh,
        format,
        dropped_degenerate: dropped,
        dropped_duplicate: duplicate,
        flipped_components: flipped,
        edges,
        folded_edges: folded,
        warnings,
    })
}

/// Solid angles summed past this many (triangles of a component times the
/// points they are evaluated at) make [`orient_closed_components`] decide
/// from the total volume instead of each component's nesting.
pub const NESTING_WORK: u64 = 50_000_000;

/// Flips the closed components of `mesh` that are wound inward; returns
/// how many.
///
/// A component here is a set of triangles joined through shared edges; it
/// is closed when each of its edges joins exactly two of its triangles
/// running along it in opposite directions. A closed component bounds a
/// volume V (signed: positive when its triangles face outward). Nested
/// shells alternate: a component inside an even number of others (0, 2,
/// …) bounds the solid from outside and must have V > 0; one inside an odd
/// number is a cavity's wall and must have V < 0. Nesting is counted with
/// the winding numbers of the other closed components (oriented by their
/// own V) at a point of the component, for the components whose box holds
/// it. When that would take more than [`NESTING_WORK`] solid angles, all
/// closed components are flipped if their total volume is negative, and
/// none otherwise. Open or inconsistently oriented components are left as
/// they are (their sign does not depend on orientation).
pub fn orient_closed_components(mesh: &mut Mesh) -> usize {
    let incidence = EdgeIncidence::new(&mesh.triangles, mesh.vertices.len());
    orient_with(mesh, &incidence)
}

/// [`orient_closed_components`] with the mesh's edges already sorted.
fn orient_with(mesh: &mut Mesh, incidence: &EdgeIncidence) -> usize {
    let nt = mesh.triangles.len();
    if nt == 0 {
        return 0;
    }
    // Union–find over triangles through shared edges.
    let mut parent: Vec<u32> = (0..nt as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let p = parent[parent[i as usize] as usize];
            parent[i as usize] = p;
            i = p;
        }
        i
    }
    let mut open_triangles = Vec::new();
    for (key, group) in incidence.groups() {
        for w in group.windows(2) {
            let (a, b) = (root(&mut parent, w[0].1), root(&mut parent, w[1].1));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
        if !(group.len() == 2 && runs_up(&mesh.triangles, key, group[0].1) != runs_up(&mesh.triangles, key, group[1].1)) {
            open_triangles.push(group[0].1);
        }
    }
    // Components numbered in the order of their first triangle, in place:
    // every link points to a lower triangle of the same component (a root
    // is its component's first triangle), whose number is known by then.
    let mut component = parent;
    let mut nc = 0;
    for t in 0..nt {
        let p = component[t] as usize;
        component[t] = if p == t {
            nc += 1;
            (nc - 1) as u32
        } else {
            component[p]
        };
    }
    let mut closed = vec![true; nc];
    for t in open_triangles {
        closed[component[t as usize] as usize] = false;
    }
    // Signed volumes about the mesh's centre and in units of its size
    // (smaller round-off than about the origin, and no overflow for huge
    // coordinates), boxes and a point on each closed component.
    let bounds = mesh.bounds();
    let (centre, scale) = (bounds.center(), bounds.size().max_element());
    if !(scale > 0.0 && scale.is_finite()) {
        return 0;
    }
    let mut volume = vec![0.0f64; nc];
    let mut boxes = vec![Aabb::EMPTY; nc];
    let mut size = vec![0u64; nc];
    let mut point: Vec<Option<DVec3>> = vec![None; nc];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let c = component[t] as usize;
        if !closed[c] {
            continue;
        }
        let corners = tri.map(|i| mesh.vertices[i as usize]);
        let [a, b, d] = corners.map(|p| (p - centre) / scale);
        volume[c] += a.dot(b.cross(d)) / 6.0;
        boxes[c] = boxes[c].union(Aabb::from_points(corners));
        size[c] += 1;
        point[c].get_or_insert((corners[0] + corners[1] + corners[2]) / 3.0);
    }
    let shells: Vec<usize> = (0..nc).filter(|&c| closed[c] && volume[c] != 0.0 && volume[c].is_finite()).collect();
    if shells.is_empty() {
        return 0;
    }
    // Pairs (shell, other shell whose box holds its point) and their cost.
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    let mut work = 0u64;
    for &i in &shells {
        let p = point[i].unwrap_or_default();
        for &j in &shells {
            if i != j && boxes[j].contains(p) {
                pairs.push((i, j));
                work = work.saturating_add(size[j]);
            }
        }
        if work > NESTING_WORK {
            break;
        }
    }
    let mut flip = vec![false; nc];
    if work > NESTING_WORK {
        let total: f64 = shells.iter().map(|&c| volume[c]).sum();
        for &c in &shells {
            flip[c] = total < 0.0;
        }
    } else {
        let mut depth = vec![0i64; nc];
        let mut by_component: Vec<Vec<usize>> = vec![Vec::new(); nc];
        for (t, &c) in component.iter().enumerate() {
            if closed[c as usize] {
                by_component[c as usize].push(t);
            }
        }
        for &(i, j) in &pairs {
            let p = point[i].unwrap_or_default();
            let w: f64 = by_component[j].iter().map(|&t| crate::geom::solid_angle(mesh.triangle(t), p)).sum::<f64>() / (4.0 * std::f64::consts::PI);
            depth[i] += (w * volume[j].signum()).round() as i64;
        }
        for &c in &shells {
            let outward = depth[c].rem_euclid(2) == 0;
            flip[c] = (volume[c] > 0.0) != outward;
        }
    }
    let mut flipped = 0;
    for (c, &f) in flip.iter().enumerate() {
        if f && closed[c] {
            flipped += 1;
        }
    }
    for (t, tri) in mesh.triangles.iter_mut().enumerate() {
        if flip[component[t] as usize] {
            tri.swap(1, 2);
        }
    }
    flipped
}

/// Merges vertices with identical coordinates (`-0.0` equals `0.0`), in
/// first-seen order.
fn weld(mesh: Mesh) -> Mesh {
    let mut welder = Welder::with_capacity(mesh.vertices.len() / 4);
    let mut vertices = Vec::new();
    let remap: Vec<u32> = mesh.vertices.iter().map(|&v| welder.index(&mut vertices, v)).collect();
    let triangles = mesh.triangles.par_iter().map(|t| t.map(|i| remap[i as usize])).collect();
    Mesh { vertices, triangles }
}

/// Vertices welded as they come: each distinct point (`-0.0` as `0.0`) is
/// numbered in first-seen order. The table holds indices into the
/// vertices themselves, 4 bytes a slot. In front of it, a small
/// direct-mapped memo of recent points answers most lookups from cache:
/// a file lists a mesh's triangles mostly in surface order, so a vertex's
/// corners come close together.
pub(super) struct Welder {
    table: hashbrown::HashTable<u32>,
    state: ahash::RandomState,
    /// A vertex index per slot (`u32::MAX`: none), the slot taken from
    /// the point's hash.
    recent: Vec<u32>,
}

/// Slots of [`Welder`]'s memo (a power of two; 16 KiB).
const RECENT: usize = 4096;

impl Welder {
    pub(super) fn with_capacity(n: usize) -> Self {
        // Fixed seeds: the numbering does not depend on them, and a run
        // needs no entropy.
        Welder { table: hashbrown::HashTable::with_capacity(n), state: ahash::RandomState::with_seeds(1, 2, 3, 4), recent: vec![u32::MAX; RECENT] }
    }

    fn hash(state: &ahash::RandomState, p: DVec3) -> u64 {
        state.hash_one((p.x.to_bits(), p.y.to_bits(), p.z.to_bits()))
    }

    /// The index of `p` (finite) in `vertices`, which it is pushed onto if
    /// it is new. The caller keeps `vertices` under 2^32 long.
    pub(super) fn index(&mut self, vertices: &mut Vec<DVec3>, p: DVec3) -> u32 {
        let p = p + DVec3::ZERO; // turns -0.0 into +0.0
        let state = &self.state;
        let hash = Self::hash(state, p);
        // The top bits: hashbrown takes the bucket from the low ones.
        let slot = (hash >> 52) as usize % RECENT;
        let seen = self.recent[slot];
        if seen != u32::MAX && vertices[seen as usize] == p {
            return seen;
        }
        let rehash = |&i: &u32| Self::hash(state, vertices[i as usize]);
        let i = match self.table.entry(hash, |&i| vertices[i as usize] == p, rehash) {
            hashbrown::hash_table::Entry::Occupied(e) => *e.get(),
            hashbrown::hash_table::Entry::Vacant(e) => {
                let next = vertices.len() as u32;
                e.insert(next);
                vertices.push(p);
                next
            }
        };
        self.recent[slot] = i;
        i
    }
}

thread_local! {
    /// How many [`guard`]s this thread is inside.
    static GUARDED: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}

/// Whether this thread runs a third-party parser under `guard`, whose
/// panic becomes an input error: a panic hook stays quiet then, so the
/// error's one line is all a user sees.
pub fn in_guarded_parser() -> bool {
    GUARDED.with(|g| g.get() > 0)
}

/// Runs a third-party parser, turning a panic inside it into an error.
fn guard<T>(parse: impl FnOnce() -> T) -> Result<T, Bad> {
    struct Inside;
    impl Drop for Inside {
        fn drop(&mut self) {
            GUARDED.with(|g| g.set(g.get() - 1));
        }
    }
    GUARDED.with(|g| g.set(g.get() + 1));
    let _inside = Inside;
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse)).map_err(|_| Bad::Malformed("the parser failed on this content".into()))
}

/// The next vertex index, if the mesh can still be indexed with `u32`.
fn next_index(mesh: &Mesh) -> Result<u32, Bad> {
    u32::try_from(mesh.vertices.len()).map_err(|_| Bad::Malformed("more than 2^32 vertices".into()))
}

/// Triangulates face number `face` (indices as read) into `parsed`,
/// checking each index; faces of fewer than three vertices are counted as
/// dropped.
fn push_face(parsed: &mut Parsed, face: usize, indices: &[i64]) -> Result<(), Bad> {
    let n = parsed.mesh.vertices.len();
    if let Some(&bad) = indices.iter().find(|&&i| usize::try_from(i).map_or(true, |i| i >= n)) {
        return Err(Bad::Malformed(format!("face {face} refers to vertex {bad} but there are {n} vertices")));
    }
    if indices.len() < 3 {
        parsed.dropped += 1;
        return Ok(());
    }
    // In range, and callers keep the vertex count within u32.
    let ring: Vec<u32> = indices.iter().map(|&i| i as u32).collect();
    triangulate_polygon(&ring, &mut parsed.mesh.triangles);
    Ok(())
}

/// Polygons of up to this many corners are fan-triangulated.
pub const FAN_MAX: usize = 16;

/// Appends the `ring.len() − 2` triangles of polygon `ring` (corner
/// indices in order, at least 3), with the polygon's orientation.
///
/// Up to [`FAN_MAX`] corners: a fan from the first corner, as other tools
/// triangulate polygons. Larger polygons are cut by decimation instead, in
/// linear time: the triangles of every other corner and its two
/// neighbours go first, then the polygon of the corners left is cut the
/// same way, until a triangle is left. A fan of n corners makes n − 2
/// slivers reaching across the polygon, so every distance and winding
/// query near it visits all of them and costs grow as n²; decimation's
/// triangles are as small as the polygon's edges except for a few, the
/// polygon's sides halving at each pass. Both are the polygon's own
/// surface when it is planar and convex.
pub fn triangulate_polygon(ring: &[u32], out: &mut Vec<[u32; 3]>) {
    let n = ring.len();
    if n < 3 {
        return;
    }
    if n <= FAN_MAX {
        out.extend((1..n - 1).map(|k| [ring[0], ring[k], ring[k + 1]]));
        return;
    }
    out.reserve(n - 2);
    let mut ring = ring.to_vec();
    let mut next = Vec::with_capacity(n / 2 + 2);
    while ring.len() > 3 {
        next.clear();
        let m = ring.len();
        let mut i = 0;
        while i + 2 < m {
            out.push([ring[i], ring[i + 1], ring[i + 2]]);
            next.push(ring[i]);
            i += 2;
        }
        next.extend_from_slice(&ring[i..]);
        std::mem::swap(&mut ring, &mut next);
    }
    out.push([ring[0], ring[1], ring[2]]);
}

/// Moves every vertex along its normal (the area-weighted mean of its
/// triangles' normals) by an amount drawn uniformly from [−amplitude,
/// amplitude], reproducibly from `seed` (ChaCha8). For robustness studies:
/// boundary noise of known size.
pub fn perturb_along_normals(mesh: &mut Mesh, amplitude: f64, seed: u64) {
    use rand::{Rng, SeedableRng};
    let mut normals = vec![DVec3::ZERO; mesh.vertices.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in t {
            normals[i as usize] += n;
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for (v, n) in mesh.vertices.iter_mut().zip(normals) {
        let t: f64 = rng.random_range(-1.0..=1.0);
        *v += n.normalize_or_zero() * (t * amplitude);
    }
}

mod edges;
mod obj;
mod off;
mod ply;
mod polygonize;
mod stl;
#[cfg(test)]
mod tests;

use edges::runs_up;
pub use edges::{edge_report, folded_edges, EdgeIncidence, EdgeReport};
use obj::parse_obj;
use off::parse_off;
use ply::parse_ply;
pub use polygonize::*;
use stl::parse_stl;
pub use stl::write_stl;
