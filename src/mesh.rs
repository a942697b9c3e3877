//! Triangle meshes: reading STL, OBJ, PLY, OFF and glTF files, writing
//! binary STL, checking edge topology, and polygonizing implicit functions
//! with marching tetrahedra.

use std::collections::HashMap;
use std::fmt;
use std::fs;
use std::io::{self, Cursor, Write};
use std::path::{Path, PathBuf};

use glam::DVec3;
use ply_rs_bw::parser::{ParseError as PlyError, Parser, Reader};
use ply_rs_bw::ply::{Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};
use rayon::prelude::*;

use crate::geom::Aabb;

#[path = "mesh/gltf.rs"]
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
}

impl Bad {
    fn into_error(self, path: &Path, format: MeshFormat) -> MeshError {
        let path = path.to_owned();
        match self {
            Bad::Malformed(detail) => MeshError::Malformed { path, format, detail },
            Bad::Truncated(detail) => MeshError::Truncated { path, format, detail },
            Bad::NonFinite(what) => MeshError::NonFinite { path, what },
        }
    }
}

/// What a format reader produces: an unwelded mesh with checked indices.
#[derive(Default)]
struct Parsed {
    mesh: Mesh,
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
    if MeshFormat::from_path(path).is_none() {
        return Err(MeshError::UnknownFormat { path: path.to_owned() });
    }
    let bytes = fs::read(path).map_err(|source| match source.kind() {
        io::ErrorKind::NotFound => MeshError::NotFound { path: path.to_owned() },
        _ => MeshError::Read { path: path.to_owned(), source },
    })?;
    parse(path, &bytes)
}

/// [`load`] of a file's content `bytes`; `path` gives the format (by its
/// extension) and names the file in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<LoadedMesh, MeshError> {
    let format = MeshFormat::from_path(path).ok_or_else(|| MeshError::UnknownFormat { path: path.to_owned() })?;
    let parsed = match format {
        MeshFormat::Stl => parse_stl(bytes),
        MeshFormat::Obj => parse_obj(bytes),
        MeshFormat::Ply => parse_ply(bytes),
        MeshFormat::Off => parse_off(bytes),
        MeshFormat::Gltf | MeshFormat::Glb => gltf_file::parse_gltf(path, bytes),
        MeshFormat::LevelSet => return Err(MeshError::UnknownFormat { path: path.to_owned() }),
    }
    .map_err(|bad| bad.into_error(path, format))?;
    finish(path, format, parsed)
}

/// [`load`]'s checks and repairs on a mesh made in memory (`format` says
/// what from): welded, degenerate and duplicate triangles dropped, closed
/// components wound inward flipped, warnings for the rest.
///
/// # Errors
/// [`MeshError::NoTriangles`] when no triangle is left.
pub fn from_mesh(path: &Path, format: MeshFormat, mesh: Mesh) -> Result<LoadedMesh, MeshError> {
    finish(path, format, Parsed { mesh, dropped: 0, warnings: Vec::new() })
}

fn finish(path: &Path, format: MeshFormat, parsed: Parsed) -> Result<LoadedMesh, MeshError> {
    let Parsed { mesh, mut dropped, mut warnings } = parsed;
    let mut mesh = weld(mesh);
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
    let duplicate = drop_duplicates(&mut mesh);
    match (dropped, duplicate) {
        (0, 0) => {}
        (d, 0) => warnings.push(format!("dropped {d} degenerate triangles (zero area or a repeated vertex)")),
        (0, u) => warnings.push(format!("dropped {u} duplicate triangles (the same corners as an earlier one)")),
        (d, u) => warnings.push(format!(
            "dropped {d} degenerate and {u} duplicate triangles (zero area or a repeated vertex; the same corners as an earlier one)"
        )),
    }
    let flipped = orient_closed_components(&mut mesh);
    if flipped > 0 {
        warnings.push(format!("flipped {flipped} closed components wound inward (their triangles faced into the solid)"));
    }
    let report = edge_report(&mesh);
    if report.boundary_edges + report.non_manifold_edges > 0 {
        warnings.push(format!(
            "mesh is not closed: {} boundary edges, {} non-manifold edges; the sign will use the magnitude of the generalized winding number, whatever the orientation",
            report.boundary_edges, report.non_manifold_edges
        ));
    }
    if report.inconsistent_edges > 0 {
        warnings.push(format!(
            "mesh is not consistently oriented: {} edges join triangles of opposite orientation; the sign will use the magnitude of the generalized winding number",
            report.inconsistent_edges
        ));
    }
    Ok(LoadedMesh { mesh, format, dropped_degenerate: dropped, dropped_duplicate: duplicate, flipped_components: flipped, warnings })
}

/// Drops every triangle with the same three corners as an earlier one (in
/// any order: a copy, or the same triangle facing the other way); returns
/// how many. The first of each set of corners stays, in its place.
fn drop_duplicates(mesh: &mut Mesh) -> usize {
    let before = mesh.triangles.len();
    let mut seen: std::collections::HashSet<[u32; 3]> = std::collections::HashSet::with_capacity(before);
    mesh.triangles.retain(|t| {
        let mut k = *t;
        k.sort_unstable();
        seen.insert(k)
    });
    before - mesh.triangles.len()
}

/// Solid angles summed past this many (triangles of a component times the
/// points they are evaluated at) make [`orient_closed_components`] decide
/// from the total volume instead of each component's nesting.
const NESTING_WORK: u64 = 50_000_000;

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
    let mut half: Vec<(u64, bool, u32)> = mesh
        .triangles
        .iter()
        .enumerate()
        .flat_map(|(t, tri)| {
            (0..3).map(move |k| {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                ((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), a < b, t as u32)
            })
        })
        .collect();
    half.sort_unstable();
    let mut open_triangles = Vec::new();
    for group in half.chunk_by(|x, y| x.0 == y.0) {
        for w in group.windows(2) {
            let (a, b) = (root(&mut parent, w[0].2), root(&mut parent, w[1].2));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
        if !(group.len() == 2 && group[0].1 != group[1].1) {
            open_triangles.push(group[0].2);
        }
    }
    drop(half);
    let roots: Vec<u32> = (0..nt as u32).map(|t| root(&mut parent, t)).collect();
    drop(parent);
    let mut component_of_root: HashMap<u32, usize> = HashMap::new();
    let component: Vec<usize> = roots
        .iter()
        .map(|&r| {
            let n = component_of_root.len();
            *component_of_root.entry(r).or_insert(n)
        })
        .collect();
    let nc = component_of_root.len();
    let mut closed = vec![true; nc];
    for t in open_triangles {
        closed[component[t as usize]] = false;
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
        let c = component[t];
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
            if closed[c] {
                by_component[c].push(t);
            }
        }
        for &(i, j) in &pairs {
            let p = point[i].unwrap_or_default();
            let w: f64 = by_component[j].iter().map(|&t| crate::geom::solid_angle(mesh.triangle(t), p)).sum::<f64>()
                / (4.0 * std::f64::consts::PI);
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
        if flip[component[t]] {
            tri.swap(1, 2);
        }
    }
    flipped
}


/// Merges vertices with identical coordinates (`-0.0` equals `0.0`), in
/// first-seen order.
fn weld(mesh: Mesh) -> Mesh {
    let mut first: HashMap<[u64; 3], u32> = HashMap::with_capacity(mesh.vertices.len());
    let mut vertices = Vec::new();
    let remap: Vec<u32> = mesh
        .vertices
        .iter()
        .map(|&v| {
            let v = v + DVec3::ZERO; // turns -0.0 into +0.0
            *first.entry(v.to_array().map(f64::to_bits)).or_insert_with(|| {
                vertices.push(v);
                // Fits: there are no more welded vertices than input vertices.
                (vertices.len() - 1) as u32
            })
        })
        .collect();
    let triangles = mesh.triangles.iter().map(|t| t.map(|i| remap[i as usize])).collect();
    Mesh { vertices, triangles }
}

/// Runs a third-party parser, turning a panic inside it into an error.
fn guard<T>(parse: impl FnOnce() -> T) -> Result<T, Bad> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse))
        .map_err(|_| Bad::Malformed("the parser failed on this content".into()))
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

// ---------------------------------------------------------------- STL

const STL_HEADER: usize = 84;
const STL_RECORD: usize = 50;

/// Binary or ASCII STL. A file whose size matches its binary triangle count
/// is binary even if its header begins with `solid`.
fn parse_stl(bytes: &[u8]) -> Result<Parsed, Bad> {
    let declared = bytes.get(80..STL_HEADER).map(|c| u64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    let exact_binary = declared.is_some_and(|n| (STL_HEADER as u64) + (STL_RECORD as u64) * n == bytes.len() as u64);
    if !exact_binary && looks_like_ascii_stl(bytes) {
        return parse_ascii_stl(bytes);
    }
    let Some(declared) = declared else {
        return Err(Bad::Truncated(format!(
            "{} bytes is shorter than the {STL_HEADER}-byte binary STL header",
            bytes.len()
        )));
    };
    let body = &bytes[STL_HEADER..];
    let complete = body.len() / STL_RECORD;
    if (complete as u64) < declared {
        return Err(Bad::Truncated(format!("file ends after {complete} of {declared} triangles")));
    }
    let count = declared as usize; // <= complete
    let mut parsed = Parsed::default();
    let extra = body.len() - count * STL_RECORD;
    if extra > 0 {
        parsed.warnings.push(format!("ignored {extra} bytes after the last of {count} triangles"));
    }
    for (t, record) in body.chunks_exact(STL_RECORD).take(count).enumerate() {
        let f = |at: usize| f64::from(f32::from_le_bytes([record[at], record[at + 1], record[at + 2], record[at + 3]]));
        let corners = [12, 24, 36].map(|at| DVec3::new(f(at), f(at + 4), f(at + 8)));
        if let Some(c) = corners.iter().position(|p| !p.is_finite()) {
            return Err(Bad::NonFinite(format!("triangle {t} corner {c} {}", corners[c])));
        }
        push_stl_triangle(&mut parsed, corners)?;
    }
    Ok(parsed)
}

fn push_stl_triangle(parsed: &mut Parsed, corners: [DVec3; 3]) -> Result<(), Bad> {
    let base = next_index(&parsed.mesh)?;
    let last = base.checked_add(2).ok_or_else(|| Bad::Malformed("more than 2^32 vertices".into()))?;
    parsed.mesh.vertices.extend(corners);
    parsed.mesh.triangles.push([base, base + 1, last]);
    Ok(())
}

/// `solid` followed, after its line, by `facet`, `endsolid` or nothing.
fn looks_like_ascii_stl(bytes: &[u8]) -> bool {
    let Some(rest) = bytes.strip_prefix(b"solid") else { return false };
    let next = rest.iter().position(|&b| b == b'\n').map_or(&[][..], |i| &rest[i + 1..]).trim_ascii_start();
    next.is_empty() || next.starts_with(b"facet") || next.starts_with(b"endsolid")
}

fn parse_ascii_stl(bytes: &[u8]) -> Result<Parsed, Bad> {
    // stl_io wants the first line to be UTF-8 and to start with "solid ".
    let line_end = bytes.iter().position(|&b| b == b'\n').unwrap_or(bytes.len());
    let first = &bytes[..line_end];
    let fixed;
    let bytes = if first.starts_with(b"solid ") && std::str::from_utf8(first).is_ok() {
        bytes
    } else {
        fixed = [&b"solid "[..], &bytes[line_end..]].concat();
        &fixed[..]
    };
    let mut cursor = Cursor::new(bytes);
    let mut parsed = Parsed::default();
    let mut failure = None;
    guard(|| match stl_io::create_stl_reader(&mut cursor) {
        Err(e) => failure = Some(Bad::Malformed(e.to_string())),
        Ok(reader) => {
            for (t, triangle) in reader.enumerate() {
                let result = triangle.map_err(|e| ascii_stl_error(t, &e)).and_then(|tri| {
                    push_stl_triangle(&mut parsed, tri.vertices.map(|v| DVec3::from(v.0.map(f64::from))))
                });
                if let Err(bad) = result {
                    failure = Some(bad);
                    break;
                }
            }
        }
    })?;
    failure.map_or(Ok(parsed), Err)
}

/// Classifies an stl_io error met after `t` complete triangles.
fn ascii_stl_error(t: usize, e: &io::Error) -> Bad {
    let message = e.to_string();
    if e.kind() == io::ErrorKind::UnexpectedEof {
        Bad::Truncated(format!("file ends after {t} triangles ({message})"))
    } else if message.contains("finite") {
        Bad::NonFinite(format!("triangle {t}"))
    } else {
        Bad::Malformed(format!("triangle {t}: {message}"))
    }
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

/// Writes `mesh` as binary STL through a temporary file renamed over
/// `path` when complete ([`crate::output`]: `path` must be a regular file
/// or a new name), so a failure leaves no partial file.
pub fn write_stl(mesh: &Mesh, path: &Path) -> Result<(), MeshError> {
    crate::output::write_with(path, |file| write_stl_to(mesh, file))
        .map_err(|source| MeshError::Write { path: path.to_owned(), source })
}

fn write_stl_to(mesh: &Mesh, file: &mut fs::File) -> io::Result<()> {
    if u32::try_from(mesh.triangles.len()).is_err() {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, "binary STL holds at most 2^32 - 1 triangles"));
    }
    let triangles = (0..mesh.triangles.len()).map(|i| {
        let [a, b, c] = mesh.triangle(i);
        let normal = (b - a).cross(c - a).normalize_or_zero();
        let f32x3 = |v: DVec3| stl_io::Vector::new(v.as_vec3().to_array());
        stl_io::Triangle { normal: f32x3(normal), vertices: [f32x3(a), f32x3(b), f32x3(c)] }
    });
    stl_io::write_stl(file, triangles)?;
    file.flush()
}

// ---------------------------------------------------------------- OBJ

/// Wavefront OBJ through tobj; every object and group goes into one mesh.
/// Material libraries are not read.
fn parse_obj(bytes: &[u8]) -> Result<Parsed, Bad> {
    let text = String::from_utf8_lossy(bytes);
    // Polygons come as they are and are triangulated here
    // (`triangulate_polygon`), in linear time.
    let options =
        tobj::LoadOptions { triangulate: false, ignore_points: true, ignore_lines: true, ..Default::default() };
    let (models, _materials) =
        guard(|| tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| Err(tobj::LoadError::OpenFileFailed)))?
            .map_err(|e| Bad::Malformed(e.to_string()))?;
    let mut parsed = Parsed::default();
    let mut face = 0;
    for model in &models {
        let base = parsed.mesh.vertices.len() as i64;
        let positions = model.mesh.positions.chunks_exact(3);
        parsed.mesh.vertices.extend(positions.map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into())));
        next_index(&parsed.mesh)?;
        let indices = &model.mesh.indices;
        // No arities: every face is a triangle.
        let arities: Box<dyn Iterator<Item = usize>> = if model.mesh.face_arities.is_empty() {
            Box::new(std::iter::repeat_n(3, indices.len() / 3))
        } else {
            Box::new(model.mesh.face_arities.iter().map(|&a| a as usize))
        };
        let mut at = 0usize;
        let mut ring = Vec::new();
        for arity in arities {
            let Some(corners) = indices.get(at..at.saturating_add(arity)) else {
                return Err(Bad::Malformed(format!("face {face} lists more vertices than the file holds")));
            };
            at += arity;
            ring.clear();
            ring.extend(corners.iter().map(|&i| base + i64::from(i)));
            push_face(&mut parsed, face, &ring)?;
            face += 1;
        }
    }
    if let Some(v) = parsed.mesh.vertices.iter().find(|v| !v.is_finite()) {
        return Err(Bad::NonFinite(obj_nonfinite_vertex(&text).unwrap_or_else(|| format!("a vertex at {v}"))));
    }
    Ok(parsed)
}

/// The first `v` line with a non-finite coordinate, as "vertex N (line L)".
fn obj_nonfinite_vertex(text: &str) -> Option<String> {
    let v_lines = text.lines().enumerate().filter(|(_, line)| line.split_whitespace().next() == Some("v"));
    v_lines.enumerate().find_map(|(v, (l, line))| {
        let bad = line.split_whitespace().skip(1).take(3).any(|t| t.parse::<f32>().is_ok_and(|x| !x.is_finite()));
        bad.then(|| format!("vertex {} (line {})", v + 1, l + 1))
    })
}

// ---------------------------------------------------------------- PLY

/// A PLY `vertex` element: its `x`, `y`, `z`.
struct PlyVertex(DVec3);

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex(DVec3::ZERO)
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        let value = match property {
            Property::Char(v) => v.into(),
            Property::UChar(v) => v.into(),
            Property::Short(v) => v.into(),
            Property::UShort(v) => v.into(),
            Property::Int(v) => v.into(),
            Property::UInt(v) => v.into(),
            Property::Float(v) => v.into(),
            Property::Double(v) => v,
            _ => return PropertyAccessResult::UnsupportedType,
        };
        self.0[axis] = value;
        PropertyAccessResult::Set
    }
}

/// A PLY `face` element: its `vertex_indices` (or `vertex_index`) list.
struct PlyFace(Vec<i64>);

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace(Vec::new())
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if !is_face_list(name) {
            return PropertyAccessResult::Ignored;
        }
        self.0 = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => return PropertyAccessResult::UnsupportedType,
        };
        PropertyAccessResult::Set
    }
}

/// Any other PLY element, read past and dropped.
struct PlySkip;

impl PropertyAccess for PlySkip {
    fn new() -> Self {
        PlySkip
    }
}

fn is_face_list(name: &str) -> bool {
    name == "vertex_indices" || name == "vertex_index"
}

fn ply_error(e: PlyError) -> Bad {
    let message = e.to_string().split_whitespace().collect::<Vec<_>>().join(" ");
    if e.kind() == io::ErrorKind::UnexpectedEof {
        Bad::Truncated(message)
    } else {
        Bad::Malformed(message)
    }
}

/// ASCII or binary PLY through ply-rs-bw: `vertex` x/y/z of any scalar type
/// and `face` index lists of any integer type.
fn parse_ply(bytes: &[u8]) -> Result<Parsed, Bad> {
    let mut reader = Reader::new(Cursor::new(bytes));
    let header = guard(|| Parser::<PlySkip>::new().read_header(&mut reader))?.map_err(ply_error)?;
    let Some(vertex) = header.elements.get("vertex") else {
        return Err(Bad::Malformed("no 'vertex' element".into()));
    };
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(_)) => {}
            Some(PropertyType::List(..)) => return Err(Bad::Malformed(format!("vertex property '{axis}' is a list"))),
            None => return Err(Bad::Malformed(format!("the 'vertex' element has no property '{axis}'"))),
        }
    }
    if u32::try_from(vertex.count).is_err() {
        return Err(Bad::Malformed(format!("{} vertices are more than 2^32", vertex.count)));
    }
    if let Some(face) = header.elements.get("face") {
        let list = face.properties.values().find(|p| is_face_list(&p.name));
        match list.map(|p| &p.data_type) {
            Some(PropertyType::List(_, item)) if !matches!(item, ScalarType::Float | ScalarType::Double) => {}
            Some(_) => return Err(Bad::Malformed("face vertex indices are not a list of integers".into())),
            None => return Err(Bad::Malformed("the 'face' element has no 'vertex_indices' list".into())),
        }
    }

    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    for (name, element) in &header.elements {
        match name.as_str() {
            "vertex" => {
                vertices =
                    guard(|| Parser::<PlyVertex>::new().read_payload_for_element(&mut reader, element, &header))?
                        .map_err(ply_error)?;
            }
            "face" => {
                faces = guard(|| Parser::<PlyFace>::new().read_payload_for_element(&mut reader, element, &header))?
                    .map_err(ply_error)?;
            }
            // Takes no bytes; reading it would only spin through its count.
            _ if header.encoding != Encoding::Ascii && element.properties.is_empty() => {}
            _ => {
                guard(|| Parser::<PlySkip>::new().read_payload_for_element(&mut reader, element, &header))?
                    .map_err(ply_error)?;
            }
        }
    }
    if let Some((i, v)) = vertices.iter().enumerate().find(|(_, v)| !v.0.is_finite()) {
        return Err(Bad::NonFinite(format!("vertex {i} {}", v.0)));
    }
    let mut parsed = Parsed::default();
    parsed.mesh.vertices = vertices.into_iter().map(|v| v.0).collect();
    for (f, face) in faces.iter().enumerate() {
        push_face(&mut parsed, f, &face.0)?;
    }
    Ok(parsed)
}

// ---------------------------------------------------------------- OFF

/// OFF: an optional `OFF`/`COFF`/`NOFF`/… keyword (the counts may follow it
/// on the same line), `vertices faces [edges]`, one vertex per line (extra
/// values such as colours ignored), then faces `n i0 … i(n-1)`. `#` starts a
/// comment.
fn parse_off(bytes: &[u8]) -> Result<Parsed, Bad> {
    let text = String::from_utf8_lossy(bytes);
    let mut lines = text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.split('#').next().unwrap_or_default().trim();
        (!line.is_empty()).then_some((i + 1, line))
    });

    let (mut line_no, first) = lines.next().ok_or_else(|| Bad::Truncated("file is empty".into()))?;
    let mut counts = first;
    if let Some(keyword) = first.split_whitespace().next().filter(|k| k.ends_with("OFF")) {
        if keyword.contains('4') || keyword.starts_with('n') {
            return Err(Bad::Malformed(format!("line {line_no}: {keyword}: only 3-D OFF is supported")));
        }
        counts = first[keyword.len()..].trim_start();
        if counts.starts_with("BINARY") {
            return Err(Bad::Malformed(format!("line {line_no}: binary OFF is not supported")));
        }
        if counts.is_empty() {
            (line_no, counts) =
                lines.next().ok_or_else(|| Bad::Truncated("file ends before the counts line".into()))?;
        }
    }
    let numbers: Vec<Option<u64>> = counts.split_whitespace().map(|t| t.parse().ok()).collect();
    let (Some(&Some(vertex_count)), Some(&Some(face_count))) = (numbers.first(), numbers.get(1)) else {
        return Err(Bad::Malformed(format!("line {line_no}: expected 'vertices faces edges', found '{counts}'")));
    };
    if u32::try_from(vertex_count).is_err() {
        return Err(Bad::Malformed(format!("line {line_no}: {vertex_count} vertices are more than 2^32")));
    }

    let mut parsed = Parsed::default();
    for v in 0..vertex_count {
        let (line_no, line) =
            lines.next().ok_or_else(|| Bad::Truncated(format!("file ends after {v} of {vertex_count} vertices")))?;
        let mut p = [0.0; 3];
        let mut tokens = line.split_whitespace();
        for c in &mut p {
            let token = tokens
                .next()
                .ok_or_else(|| Bad::Malformed(format!("line {line_no}: vertex {v} has fewer than 3 coordinates")))?;
            *c = token
                .parse()
                .map_err(|_| Bad::Malformed(format!("line {line_no}: vertex {v}: '{token}' is not a number")))?;
        }
        let p = DVec3::from(p);
        if !p.is_finite() {
            return Err(Bad::NonFinite(format!("vertex {v} {p}")));
        }
        parsed.mesh.vertices.push(p);
    }

    let mut indices = Vec::new();
    for f in 0..face_count {
        let (line_no, line) =
            lines.next().ok_or_else(|| Bad::Truncated(format!("file ends after {f} of {face_count} faces")))?;
        let mut tokens = line.split_whitespace();
        let n: u64 = tokens
            .next()
            .and_then(|t| t.parse().ok())
            .ok_or_else(|| Bad::Malformed(format!("line {line_no}: face {f} does not start with a vertex count")))?;
        indices.clear();
        for k in 0..n {
            let token = tokens
                .next()
                .ok_or_else(|| Bad::Malformed(format!("line {line_no}: face {f} lists {k} of its {n} vertices")))?;
            let index = token
                .parse()
                .map_err(|_| Bad::Malformed(format!("line {line_no}: face {f}: '{token}' is not a vertex index")))?;
            indices.push(index);
        }
        push_face(&mut parsed, f as usize, &indices)?;
    }
    Ok(parsed)
}

// ---------------------------------------------------------------- topology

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

/// Counts edges by how many triangles share them and how those run along them.
pub fn edge_report(mesh: &Mesh) -> EdgeReport {
    // (undirected edge, whether this triangle runs low → high index).
    let mut half: Vec<(u64, bool)> = mesh
        .triangles
        .par_iter()
        .flat_map_iter(|t| {
            (0..3).map(move |k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                ((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), a < b)
            })
        })
        .collect();
    half.par_sort_unstable();
    let mut report = EdgeReport::default();
    for group in half.chunk_by(|x, y| x.0 == y.0) {
        report.edges += 1;
        match group.len() {
            1 => report.boundary_edges += 1,
            2 if group[0].1 == group[1].1 => report.inconsistent_edges += 1,
            2 => {}
            _ => report.non_manifold_edges += 1,
        }
    }
    report
}

/// Edges where the two triangles fold back onto each other (their normals
/// nearly opposite, dihedral angle under about 18°): the sign of such a
/// closed mesh is not safe with pseudo-normals, as happens when noise flips
/// small triangles.
pub fn folded_edges(mesh: &Mesh) -> usize {
    let mut by_edge: std::collections::HashMap<(u32, u32), Vec<usize>> = std::collections::HashMap::new();
    for (i, t) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let normal = |i: usize| {
        let [a, b, c] = mesh.triangle(i);
        (b - a).cross(c - a).normalize_or_zero()
    };
    by_edge.values().filter(|f| f.len() == 2 && normal(f[0]).dot(normal(f[1])) < -0.95).count()
}

// ---------------------------------------------------------------- polygonize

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

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Unit cube, quads counter-clockwise from outside.
    const CUBE_V: [[f64; 3]; 8] = [
        [0., 0., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [0., 1., 0.],
        [0., 0., 1.],
        [1., 0., 1.],
        [1., 1., 1.],
        [0., 1., 1.],
    ];
    const CUBE_F: [[u32; 4]; 6] = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [3, 7, 6, 2], [0, 4, 7, 3], [1, 2, 6, 5]];

    fn cube_mesh() -> Mesh {
        Mesh {
            vertices: CUBE_V.iter().map(|&p| DVec3::from(p)).collect(),
            triangles: CUBE_F.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect(),
        }
    }

    fn volume(m: &Mesh) -> f64 {
        (0..m.triangles.len())
            .map(|i| {
                let [a, b, c] = m.triangle(i);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    fn euler(m: &Mesh) -> i64 {
        m.vertices.len() as i64 - edge_report(m).edges as i64 + m.triangles.len() as i64
    }

    fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
        let path = dir.path().join(name);
        fs::write(&path, bytes).unwrap();
        path
    }

    fn load_bytes(name: &str, bytes: &[u8]) -> Result<LoadedMesh, MeshError> {
        let dir = tempfile::tempdir().unwrap();
        load(&write(&dir, name, bytes))
    }

    fn assert_cube(loaded: &LoadedMesh, format: MeshFormat) {
        assert_eq!(loaded.format, format);
        assert_eq!(loaded.mesh.vertices.len(), 8);
        assert_eq!(loaded.mesh.triangles.len(), 12);
        assert!(edge_report(&loaded.mesh).is_closed_manifold());
        assert!((volume(&loaded.mesh) - 1.0).abs() < 1e-12);
        assert_eq!(loaded.dropped_degenerate, 0);
        assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
    }

    fn cube_stl() -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.stl");
        write_stl(&cube_mesh(), &path).unwrap();
        fs::read(path).unwrap()
    }

    fn cube_off() -> String {
        let mut s = String::from("OFF\n# a unit cube\n8 6 12\n");
        for p in CUBE_V {
            s += &format!("{} {} {}\n", p[0], p[1], p[2]);
        }
        for q in CUBE_F {
            s += &format!("4 {} {} {} {}  # quad\n", q[0], q[1], q[2], q[3]);
        }
        s
    }

    fn cube_obj() -> String {
        // Two objects sharing vertices; the second uses relative indices.
        let mut s = String::from("mtllib missing.mtl\n");
        for p in CUBE_V {
            s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
        }
        s += "vn 0 0 1\no first\nusemtl red\n";
        for q in &CUBE_F[..3] {
            s += &format!("f {}//1 {}//1 {}//1 {}//1\n", q[0] + 1, q[1] + 1, q[2] + 1, q[3] + 1);
        }
        s += "o second\n";
        for q in &CUBE_F[3..] {
            s += &format!("f {} {} {} {}\n", q[0] as i64 - 8, q[1] as i64 - 8, q[2] as i64 - 8, q[3] as i64 - 8);
        }
        s
    }

    fn cube_ply_ascii() -> String {
        let mut s = String::from(
            "ply\nformat ascii 1.0\ncomment unit cube\nelement vertex 8\nproperty float x\nproperty float y\n\
             property float z\nproperty uchar red\nelement face 6\nproperty list uchar int vertex_indices\n\
             element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n",
        );
        for p in CUBE_V {
            s += &format!("{} {} {} 255\n", p[0], p[1], p[2]);
        }
        for q in CUBE_F {
            s += &format!("4 {} {} {} {}\n", q[0], q[1], q[2], q[3]);
        }
        s + "0 1\n"
    }

    /// Binary PLY with double coordinates and a `vertex_index` uint list.
    fn cube_ply_binary(big_endian: bool) -> Vec<u8> {
        let order = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
        let mut b = format!(
            "ply\nformat {order} 1.0\nelement vertex 8\nproperty double x\nproperty double y\nproperty double z\n\
             element face 6\nproperty uchar flags\nproperty list ushort uint vertex_index\nend_header\n"
        )
        .into_bytes();
        for p in CUBE_V {
            for c in p {
                b.extend(if big_endian { c.to_be_bytes() } else { c.to_le_bytes() });
            }
        }
        for q in CUBE_F {
            b.push(7);
            b.extend(if big_endian { 4u16.to_be_bytes() } else { 4u16.to_le_bytes() });
            for i in q {
                b.extend(if big_endian { i.to_be_bytes() } else { i.to_le_bytes() });
            }
        }
        b
    }

    const TETRA_ASCII_STL: &str = "solid tetra\n\
        facet normal 0 0 0\n outer loop\n  vertex 1 0 0\n  vertex 0 1 0\n  vertex 0 0 1\n endloop\nendfacet\n\
        facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 0 0 1\n  vertex 0 1 0\n endloop\nendfacet\n\
        facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 0 1\n endloop\nendfacet\n\
        facet normal 0 0 0\n outer loop\n  vertex 0 0 0\n  vertex 0 1 0\n  vertex 1 0 0\n endloop\nendfacet\n\
        endsolid tetra\n";

    #[test]
    fn folds_are_found() {
        // A closed tetrahedron has none; pushing one vertex through the
        // opposite face folds the three triangles around it back.
        let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z];
        let t = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let mut m = Mesh { vertices: v, triangles: t };
        assert_eq!(folded_edges(&m), 0);
        let sphere = polygonize(&|p: DVec3| p.length() - 1.0, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.1);
        assert_eq!(folded_edges(&sphere), 0);
        m.vertices[3] = DVec3::new(0.25, 0.25, -0.001);
        assert!(folded_edges(&m) >= 1);
    }

    #[test]
    fn stl_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cube.stl");
        write_stl(&cube_mesh(), &path).unwrap();
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1, "only the STL, no temporary");
        let loaded = load(&path).unwrap();
        assert_cube(&loaded, MeshFormat::Stl);
        let corners = |m: &Mesh| (0..m.triangles.len()).map(|i| m.triangle(i)).collect::<Vec<_>>();
        assert_eq!(corners(&loaded.mesh), corners(&cube_mesh()));
        // A loaded mesh (vertices in first-use order) survives exactly.
        write_stl(&loaded.mesh, &path).unwrap();
        assert_eq!(load(&path).unwrap().mesh, loaded.mesh);
    }

    #[test]
    fn ascii_stl_is_welded() {
        let loaded = load_bytes("t.STL", TETRA_ASCII_STL.as_bytes()).unwrap();
        assert_eq!(loaded.mesh.vertices.len(), 4);
        assert_eq!(loaded.mesh.triangles.len(), 4);
        assert!(edge_report(&loaded.mesh).is_closed_manifold());
        assert!((volume(&loaded.mesh) - 1.0 / 6.0).abs() < 1e-12);
        assert!(loaded.warnings.is_empty());
        // A bare "solid" line and -0.0 coordinates (welded with 0.0) also work.
        let text = TETRA_ASCII_STL.replacen("solid tetra", "solid", 1).replacen("vertex 0 0 0", "vertex -0 0 -0", 2);
        let loaded = load_bytes("t.stl", text.as_bytes()).unwrap();
        assert_eq!(loaded.mesh.vertices.len(), 4);
        assert!(edge_report(&loaded.mesh).is_closed_manifold());
    }

    #[test]
    fn binary_stl_with_solid_header() {
        let mut bytes = cube_stl();
        bytes[..12].copy_from_slice(b"solid cube\n ");
        assert_cube(&load_bytes("c.stl", &bytes).unwrap(), MeshFormat::Stl);
        // Trailing bytes are ignored with a warning.
        bytes.extend([0; 7]);
        let loaded = load_bytes("c.stl", &bytes).unwrap();
        assert_eq!(loaded.mesh.triangles.len(), 12);
        assert_eq!(loaded.warnings, ["ignored 7 bytes after the last of 12 triangles"]);
    }

    #[test]
    fn obj_objects_are_merged() {
        assert_cube(&load_bytes("c.Obj", cube_obj().as_bytes()).unwrap(), MeshFormat::Obj);
    }

    #[test]
    fn ply_ascii_and_binary() {
        assert_cube(&load_bytes("c.ply", cube_ply_ascii().as_bytes()).unwrap(), MeshFormat::Ply);
        assert_cube(&load_bytes("c.ply", &cube_ply_binary(false)).unwrap(), MeshFormat::Ply);
        assert_cube(&load_bytes("c.PLY", &cube_ply_binary(true)).unwrap(), MeshFormat::Ply);
    }

    #[test]
    fn off_variants() {
        assert_cube(&load_bytes("c.off", cube_off().as_bytes()).unwrap(), MeshFormat::Off);
        let headerless = cube_off().replacen("OFF\n", "", 1);
        assert_cube(&load_bytes("c.off", headerless.as_bytes()).unwrap(), MeshFormat::Off);
        let one_line =
            cube_off().replacen("OFF\n# a unit cube\n8 6 12", "COFF 8 6 0", 1).replace(" 0\n", " 0 1 0 0 1\n");
        assert_cube(&load_bytes("c.off", one_line.as_bytes()).unwrap(), MeshFormat::Off);
    }

    #[test]
    fn degenerate_and_open_meshes_warn() {
        let text = "OFF\n5 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n2 0 0\n\
                    3 1 2 3\n3 0 3 2\n3 0 1 3\n3 0 2 1\n3 0 1 4\n";
        let loaded = load_bytes("d.off", text.as_bytes()).unwrap();
        assert_eq!(loaded.dropped_degenerate, 1);
        assert_eq!(loaded.mesh.triangles.len(), 4);
        assert_eq!(loaded.warnings, ["dropped 1 degenerate triangles (zero area or a repeated vertex)"]);

        let text = "OFF\n4 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 0 3\n2 0 1\n";
        let loaded = load_bytes("o.off", text.as_bytes()).unwrap();
        assert_eq!(loaded.dropped_degenerate, 2);
        assert_eq!(
            loaded.warnings[1],
            "mesh is not closed: 3 boundary edges, 0 non-manifold edges; the sign will use the magnitude of the generalized winding number, whatever the orientation"
        );
    }

    #[test]
    fn duplicates_are_dropped_and_counted_with_degenerate_ones() {
        let tetra = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
        let once = load_bytes("t.off", tetra.as_bytes()).unwrap();
        // Copies in the same order, rotated and reversed, and a degenerate one.
        let faces = "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n3 2 1 0\n3 3 0 1\n3 3 2 1\n3 1 1 2\n";
        let text = format!("OFF\n4 15 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n{faces}{}", &faces[..faces.len() - 8]);
        let loaded = load_bytes("d.off", text.as_bytes()).unwrap();
        assert_eq!(loaded.mesh, once.mesh, "the first of each set of corners stays, in its place");
        assert_eq!((loaded.dropped_degenerate, loaded.dropped_duplicate), (1, 10));
        assert_eq!(
            loaded.warnings,
            ["dropped 1 degenerate and 10 duplicate triangles (zero area or a repeated vertex; the same corners as an earlier one)"]
        );
        let only = format!("OFF\n4 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n{}3 1 3 2\n", &faces[..32]);
        let loaded = load_bytes("d.off", only.as_bytes()).unwrap();
        assert_eq!(loaded.warnings, ["dropped 1 duplicate triangles (the same corners as an earlier one)"]);
    }

    #[test]
    fn large_polygons_are_triangulated_in_linear_time() {
        // Small polygons: the fan, as before and as other tools cut them.
        let mut out = Vec::new();
        triangulate_polygon(&[0, 1, 2, 3, 4], &mut out);
        assert_eq!(out, [[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
        // A regular polygon of n corners: n − 2 triangles, all facing the
        // polygon's way, covering its area once, and (unlike a fan, whose
        // slivers reach across it: n·2 in total) of total perimeter
        // O(log n) times the polygon's.
        for n in [17usize, 18, 100, 1001, 65_536] {
            let ring: Vec<u32> = (0..n as u32).collect();
            let at = |i: u32| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                DVec3::new(a.cos(), a.sin(), 0.0)
            };
            out.clear();
            triangulate_polygon(&ring, &mut out);
            assert_eq!(out.len(), n - 2);
            let mut used = vec![0usize; n];
            let (mut area, mut perimeter) = (0.0, 0.0);
            for t in &out {
                let [a, b, c] = t.map(at);
                let z = (b - a).cross(c - a).z;
                assert!(z > 0.0, "{n}: {t:?} faces the other way");
                area += z / 2.0;
                perimeter += (b - a).length() + (c - b).length() + (a - c).length();
                t.iter().for_each(|&i| used[i as usize] += 1);
            }
            assert!(used.iter().all(|&u| u > 0));
            let polygon_area = n as f64 / 2.0 * (std::f64::consts::TAU / n as f64).sin();
            assert!((area - polygon_area).abs() < 1e-9, "{n}: area {area} against {polygon_area}");
            let bound = 3.0 * std::f64::consts::TAU * ((n as f64).log2() + 2.0);
            assert!(perimeter < bound, "{n}: total perimeter {perimeter}, more than {bound}");
        }
        // Through a file: an OBJ polygon of 65,536 corners (tobj triangulated
        // it as a fan before).
        let n = 65_536;
        let mut obj = String::new();
        for i in 0..n {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            obj += &format!("v {} {} 0\n", a.cos(), a.sin());
        }
        obj += "f";
        for i in 1..=n {
            obj += &format!(" {i}");
        }
        let loaded = load_bytes("p.obj", (obj + "\n").as_bytes()).unwrap();
        // Corners next to each other on the circle are collinear in f32.
        assert_eq!(loaded.mesh.triangles.len() + loaded.dropped_degenerate, n - 2);
        let longest = (0..loaded.mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = loaded.mesh.triangle(i);
                (b - a).length().max((c - b).length()).max((a - c).length())
            })
            .filter(|&l| l > 0.5)
            .count();
        assert!(longest < 64, "{longest} triangles with an edge longer than half the radius");
    }

    #[test]
    fn orientation_survives_huge_coordinates() {
        let s = 1e300;
        let v = vec![DVec3::ZERO, DVec3::X * s, DVec3::Y * s, DVec3::Z * s];
        let mut m = Mesh { vertices: v, triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]] };
        assert_eq!(orient_closed_components(&mut m), 0, "an outward tetrahedron is not flipped");
        m.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        assert_eq!(orient_closed_components(&mut m), 1);
    }

    #[test]
    fn closed_components_wound_inward_are_flipped() {
        let sphere = |r: f64, c: DVec3, inward: bool| {
            let (v, t) = crate::testmesh::icosphere(2);
            let t = t.into_iter().map(|f| if inward { [f[0], f[2], f[1]] } else { f }).collect::<Vec<_>>();
            (v.into_iter().map(|p| p * r + c).collect::<Vec<_>>(), t)
        };
        let join = |parts: &[(Vec<DVec3>, Vec<[u32; 3]>)]| {
            let mut m = Mesh::default();
            for (v, t) in parts {
                let base = m.vertices.len() as u32;
                m.vertices.extend(v);
                m.triangles.extend(t.iter().map(|f| f.map(|i| i + base)));
            }
            m
        };
        let far = DVec3::new(5.0, 0.0, 0.0);
        // A hollow sphere (the inner wall faces inward, into the cavity) and
        // a separate ball: already right.
        let right = join(&[sphere(2.0, DVec3::ZERO, false), sphere(1.0, DVec3::ZERO, true), sphere(0.5, far, false)]);
        let mut m = right.clone();
        assert_eq!(orient_closed_components(&mut m), 0);
        assert_eq!(m, right);
        // Every shell the wrong way round: all three flipped.
        let wrong = join(&[sphere(2.0, DVec3::ZERO, true), sphere(1.0, DVec3::ZERO, false), sphere(0.5, far, true)]);
        let mut m = wrong.clone();
        assert_eq!(orient_closed_components(&mut m), 3);
        assert_eq!(m, right);
        // Only the cavity's wall wrong (it would fill the cavity twice).
        let mut m = join(&[sphere(2.0, DVec3::ZERO, false), sphere(1.0, DVec3::ZERO, false), sphere(0.5, far, false)]);
        assert_eq!(orient_closed_components(&mut m), 1);
        assert_eq!(m, right);
        // An open component is left as it is.
        let (v, t) = sphere(1.0, DVec3::ZERO, true);
        let mut open = Mesh { vertices: v, triangles: t[1..].to_vec() };
        let before = open.clone();
        assert_eq!(orient_closed_components(&mut open), 0);
        assert_eq!(open, before);
        // Through a file: the warning, and the outward mesh.
        let (v, t) = sphere(1.0, DVec3::ZERO, true);
        let mut text = format!("OFF\n{} {} 0\n", v.len(), t.len());
        v.iter().for_each(|p| text += &format!("{:?} {:?} {:?}\n", p.x, p.y, p.z));
        t.iter().for_each(|f| text += &format!("3 {} {} {}\n", f[0], f[1], f[2]));
        let loaded = load_bytes("in.off", text.as_bytes()).unwrap();
        assert_eq!(loaded.flipped_components, 1);
        assert_eq!(loaded.warnings, ["flipped 1 closed components wound inward (their triangles faced into the solid)"]);
        assert!(volume(&loaded.mesh) > 0.0 && edge_report(&loaded.mesh).is_closed_manifold());
    }

    #[test]
    fn errors() {
        let dir = tempfile::tempdir().unwrap();
        let err = |name: &str, bytes: &[u8]| load(&write(&dir, name, bytes)).unwrap_err();

        let e = load(&dir.path().join("absent.stl")).unwrap_err();
        assert!(matches!(e, MeshError::NotFound { .. }) && e.to_string().contains("absent.stl"), "{e}");
        fs::create_dir(dir.path().join("folder.obj")).unwrap();
        let e = load(&dir.path().join("folder.obj")).unwrap_err();
        assert!(matches!(e, MeshError::Read { .. }), "{e}");
        assert!(matches!(err("m.xyz", b""), MeshError::UnknownFormat { .. }));
        assert!(matches!(err("noext", b""), MeshError::UnknownFormat { .. }));

        let mut stl = cube_stl();
        stl.truncate(STL_HEADER + 3 * STL_RECORD + 20);
        let e = err("cut.stl", &stl);
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        assert!(e.to_string().contains("cut.stl: truncated stl file: file ends after 3 of 12 triangles"), "{e}");
        assert!(matches!(err("short.stl", b"abc"), MeshError::Truncated { .. }));
        let cut: String = TETRA_ASCII_STL.lines().take(12).map(|l| format!("{l}\n")).collect();
        let e = err("cut.stl", cut.as_bytes());
        assert!(matches!(e, MeshError::Truncated { .. }) && e.to_string().contains("after 1 triangles"), "{e}");
        let e = err("bad.stl", TETRA_ASCII_STL.replacen("outer loop", "outer lop", 1).as_bytes());
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

        let ply = cube_ply_binary(false);
        let e = err("cut.ply", &ply[..ply.len() - 10]);
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let ply: String = cube_ply_ascii().lines().take(20).map(|l| format!("{l}\n")).collect();
        let e = err("cut.ply", ply.as_bytes());
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let e = err("noz.ply", cube_ply_ascii().replace("property float z\n", "").as_bytes());
        assert!(e.to_string().contains("no property 'z'"), "{e}");
        let e = err(
            "float.ply",
            cube_ply_ascii().replace("uchar int vertex_indices", "uchar float vertex_indices").as_bytes(),
        );
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

        let off = cube_off();
        let cut: String = off.lines().take(6).map(|l| format!("{l}\n")).collect();
        let e = err("cut.off", cut.as_bytes());
        assert!(e.to_string().contains("file ends after 3 of 8 vertices"), "{e}");
        let e = err("cut.off", off.replace("4 1 2 6 5  # quad\n", "").as_bytes());
        assert!(e.to_string().contains("file ends after 5 of 6 faces"), "{e}");
        let e = err("far.off", off.replace("4 1 2 6 5", "4 1 2 6 99").as_bytes());
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
        assert!(e.to_string().contains("face 5 refers to vertex 99 but there are 8 vertices"), "{e}");
        let e = err("short.off", off.replace("4 1 2 6 5", "4 1 2 6").as_bytes());
        assert!(e.to_string().contains("face 5 lists 3 of its 4 vertices"), "{e}");
        assert!(matches!(err("empty.off", b"# nothing\n"), MeshError::Truncated { .. }));
        assert!(matches!(err("words.off", b"OFF\nmany few\n"), MeshError::Malformed { .. }));

        let e = err("bad.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
        // Would overflow inside tobj (debug builds) without the panic guard.
        let e = err("huge.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/-9223372036854775807 2/1 3/1\n");
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");

        let e = err("nan.off", off.replacen("1 1 0", "1 nan 0", 1).as_bytes());
        assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("vertex 2"), "{e}");
        let e = err("nan.obj", cube_obj().replacen("v 1 1 0", "v 1 inf 0", 1).as_bytes());
        assert!(e.to_string().contains("vertex 3 (line 4)"), "{e}");
        let mut stl = cube_stl();
        stl[STL_HEADER + STL_RECORD + 28..][..4].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = err("nan.stl", &stl);
        assert!(e.to_string().contains("triangle 1 corner 1"), "{e}");
        let e = err("inf.stl", TETRA_ASCII_STL.replacen("vertex 0 1 0", "vertex 0 1e99 0", 1).as_bytes());
        assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("triangle 0"), "{e}");
        let mut ply = cube_ply_binary(true);
        let at = ply.len() - 6 * 19 - 8 * 24 + 24 + 8;
        ply[at..at + 8].copy_from_slice(&f64::INFINITY.to_be_bytes());
        let e = err("inf.ply", &ply);
        assert!(matches!(e, MeshError::NonFinite { .. }) && e.to_string().contains("vertex 1"), "{e}");

        let e = err("flat.off", b"OFF\n3 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n3 0 0 1\n");
        assert!(matches!(e, MeshError::NoTriangles { dropped: 2, .. }), "{e}");
        let e = err("empty.stl", b"solid empty\nendsolid empty\n");
        assert!(matches!(e, MeshError::NoTriangles { dropped: 0, .. }), "{e}");

        let e = write_stl(&cube_mesh(), &dir.path().join("no/such/dir/x.stl")).unwrap_err();
        assert!(matches!(e, MeshError::Write { .. }), "{e}");
        assert!(!dir.path().join("no").exists());
    }

    #[test]
    fn mutated_files_never_panic() {
        let seeds: Vec<(&str, Vec<u8>)> = vec![
            ("f.stl", cube_stl()),
            ("f.stl", TETRA_ASCII_STL.as_bytes().to_vec()),
            ("f.obj", cube_obj().into_bytes()),
            ("f.ply", cube_ply_ascii().into_bytes()),
            ("f.ply", cube_ply_binary(false)),
            ("f.ply", cube_ply_binary(true)),
            ("f.off", cube_off().into_bytes()),
        ];
        let dir = tempfile::tempdir().unwrap();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = |n: usize| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % n.max(1) as u64) as usize
        };
        for (name, seed) in &seeds {
            for round in 0..300 {
                let mut bytes = seed.clone();
                if round % 3 != 1 {
                    bytes.truncate(rnd(seed.len()));
                }
                if round % 3 != 0 {
                    for _ in 0..1 + rnd(4) {
                        let at = rnd(bytes.len());
                        if let Some(b) = bytes.get_mut(at) {
                            *b ^= 1 + rnd(255) as u8;
                        }
                    }
                }
                if let Err(e) = load(&write(&dir, name, &bytes)) {
                    assert!(!e.to_string().contains("parser failed"), "{name}: {e}");
                }
            }
        }
    }

    #[test]
    fn edge_reports() {
        let tetra = Mesh {
            vertices: vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z],
            triangles: vec![[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]],
        };
        let r = edge_report(&tetra);
        assert_eq!(r, EdgeReport { edges: 6, ..Default::default() });
        assert!(r.is_closed_manifold());
        let mut flipped = tetra.clone();
        flipped.triangles[0] = [1, 3, 2];
        assert_eq!(edge_report(&flipped).inconsistent_edges, 3);
        let mut fin = tetra.clone();
        fin.vertices.push(DVec3::ONE);
        fin.triangles.push([1, 2, 4]);
        let r = edge_report(&fin);
        assert_eq!((r.non_manifold_edges, r.boundary_edges, r.edges), (1, 2, 8));
        assert!(!r.is_closed_manifold());
        assert_eq!(tetra.bounds(), Aabb::new(DVec3::ZERO, DVec3::ONE));
        assert_eq!(tetra.triangle(3), [DVec3::ZERO, DVec3::Y, DVec3::X]);
        assert_eq!(MeshFormat::Ply.to_string(), "ply");
    }

    #[test]
    fn kuhn_tetrahedra_are_positive_and_tile_the_cube() {
        let corner = |c: usize| DVec3::new((c & 1) as f64, (c >> 1 & 1) as f64, (c >> 2 & 1) as f64);
        let mut total = 0.0;
        for t in KUHN {
            let [a, b, c, d] = t.map(corner);
            let det = (b - a).cross(c - a).dot(d - a);
            assert!(det > 0.0, "{t:?}");
            total += det / 6.0;
        }
        assert!((total - 1.0).abs() < 1e-15);
    }

    fn check_closed(m: &Mesh) {
        assert!(edge_report(m).is_closed_manifold(), "{:?}", edge_report(m));
        for i in 0..m.triangles.len() {
            let [a, b, c] = m.triangle(i);
            assert!((b - a).cross(c - a) != DVec3::ZERO, "zero-area triangle {i}");
        }
    }

    #[test]
    fn polygonize_sphere() {
        let f = |p: DVec3| p.length() - 1.0;
        let m = polygonize(&f, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.05);
        check_closed(&m);
        assert_eq!(euler(&m), 2);
        let v = volume(&m);
        let exact = 4.0 / 3.0 * PI;
        assert!(v > 0.0 && (v - exact).abs() < 0.01 * exact, "volume {v} vs {exact}");
        for p in &m.vertices {
            assert!((p.length() - 1.0).abs() < 0.01);
        }
    }

    #[test]
    fn polygonize_torus() {
        let f = |p: DVec3| DVec3::new(p.x.hypot(p.y) - 1.0, 0.0, p.z).length() - 0.35;
        let m = polygonize(&f, Aabb::new(DVec3::new(-1.4, -1.4, -0.4), DVec3::new(1.4, 1.4, 0.4)), 0.05);
        check_closed(&m);
        assert_eq!(euler(&m), 0);
        let exact = 2.0 * PI * PI * 0.35 * 0.35;
        assert!((volume(&m) - exact).abs() < 0.02 * exact);
    }

    #[test]
    fn polygonize_exact_zeros_and_clipping() {
        // A box whose faces pass exactly through grid corners.
        let f = |p: DVec3| p.abs().max_element() - 0.5;
        let m = polygonize(&f, Aabb::new(DVec3::splat(-0.5), DVec3::splat(0.5)), 0.125);
        check_closed(&m);
        assert_eq!(euler(&m), 2);
        // Vertices sit on the faces (within the edge margin); the box's
        // sharp edges are chamfered, as sampling must.
        assert!(m.vertices.iter().all(|p| (p.abs().max_element() - 0.5).abs() < 2e-5));
        assert!((volume(&m) - 1.0).abs() < 0.05, "{}", volume(&m));
        // A solid larger than the bounds is clipped to a closed mesh.
        let g = |p: DVec3| p.length() - 10.0;
        let m = polygonize(&g, Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0)), 0.25);
        check_closed(&m);
        assert_eq!(euler(&m), 2);
        // NaN counts as outside; no crossing gives an empty mesh.
        let m = polygonize(
            &|p: DVec3| if p.x > 0.0 { f64::NAN } else { p.length() - 0.5 },
            Aabb::new(-DVec3::ONE, DVec3::ONE),
            0.1,
        );
        check_closed(&m);
        assert!(polygonize(&|_| 1.0, Aabb::new(-DVec3::ONE, DVec3::ONE), 0.1).triangles.is_empty());
        assert!(polygonize(&|_| 1.0, Aabb::EMPTY, 0.1).triangles.is_empty());
    }

    #[test]
    fn polygonize_is_deterministic() {
        let f = |p: DVec3| (p - DVec3::new(0.1, 0.2, 0.3)).length() - 0.7 + 0.1 * (5.0 * p.x).sin();
        let b = Aabb::new(DVec3::splat(-1.0), DVec3::splat(1.0));
        let run = |threads| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| polygonize(&f, b, 0.07))
        };
        let one = run(1);
        check_closed(&one);
        assert_eq!(one, run(2));
        assert_eq!(one, run(5));
    }
}
