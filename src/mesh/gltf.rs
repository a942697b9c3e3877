//! glTF 2.0 input (`.gltf` with its buffers, `.glb`), through the `gltf`
//! crate's validated document.
//!
//! What is read: every primitive of every mesh that the scene's nodes
//! place, with the nodes' transforms composed from the root down. The scene
//! is the default one (`scene`); a file without a default scene places the
//! meshes of every root node (a node no other node lists as a child), and
//! a file without nodes every mesh once, untransformed. Triangle lists are
//! read as they are, strips and fans are cut into their triangles; points
//! and lines are an error, as are sparse or quantized positions, an
//! accessor without a buffer view, a buffer that is not there and a node
//! reached twice (glTF's nodes form trees). A node whose transform has a
//! negative determinant mirrors its mesh, so its triangles are turned
//! round to keep facing outward.
//!
//! Every accessor is checked against its view and buffer before it is
//! read, and the instanced triangles may number at most
//! [`MAX_TRIANGLES_PER_BYTE`] per byte of the file and its buffers: a small
//! file cannot make a large mesh.

use std::path::Path;

use base64::Engine as _;
use glam::{DMat4, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;

use super::{next_index, Bad, Parsed};

/// At most this many triangles, counted over every node that places a
/// mesh, per byte of the file and its buffers.
pub const MAX_TRIANGLES_PER_BYTE: u64 = 64;

fn bad(msg: impl Into<String>) -> Bad {
    Bad::Malformed(msg.into())
}

/// The buffers' bytes: the GLB's binary chunk, `data:` URIs, or files
/// beside `path`.
fn buffers(doc: &gltf::Document, blob: Option<Vec<u8>>, path: &Path) -> Result<Vec<Vec<u8>>, Bad> {
    let mut blob = blob;
    let mut out = Vec::new();
    for b in doc.buffers() {
        let i = b.index();
        let mut data = match b.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or_else(|| bad(format!("buffer {i} is the binary chunk, which the file does not have")))?,
            gltf::buffer::Source::Uri(uri) => read_uri(uri, path).map_err(|e| bad(format!("buffer {i}: {e}")))?,
        };
        if data.len() < b.length() {
            return Err(Bad::Truncated(format!("buffer {i} declares {} bytes but holds {}", b.length(), data.len())));
        }
        data.truncate(b.length());
        out.push(data);
    }
    Ok(out)
}

/// The bytes a buffer's URI names: base64 after `data:…;base64,`, or a file
/// relative to the glTF file's folder (percent-escapes decoded).
fn read_uri(uri: &str, path: &Path) -> Result<Vec<u8>, String> {
    if let Some(rest) = uri.strip_prefix("data:") {
        let (head, payload) = rest.split_once(',').ok_or("its data URI has no comma")?;
        if !head.ends_with(";base64") {
            return Err("its data URI is not base64".into());
        }
        return base64::engine::general_purpose::STANDARD.decode(payload).map_err(|e| format!("its data URI is not valid base64 ({e})"));
    }
    if uri.contains("://") {
        return Err(format!("external URI {uri:?} is not a file beside the glTF file"));
    }
    let name = percent_decode(uri).ok_or_else(|| format!("URI {uri:?} has a bad percent-escape"))?;
    let file = path.parent().unwrap_or(Path::new(".")).join(&name);
    crate::infile::read(&file).map_err(|e| format!("external file {} cannot be read: {e}", file.display()))
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// The bytes of element `k` of an accessor, for each of its `count`
/// elements of `size` bytes, checked against its view and buffer.
struct Elements<'a> {
    data: &'a [u8],
    start: usize,
    stride: usize,
    size: usize,
    count: usize,
}

impl<'a> Elements<'a> {
    fn of(a: &gltf::Accessor<'_>, size: usize, buffers: &'a [Vec<u8>]) -> Result<Self, Bad> {
        let i = a.index();
        if a.sparse().is_some() {
            return Err(bad(format!("accessor {i} is sparse, which is not supported")));
        }
        let view = a.view().ok_or_else(|| bad(format!("accessor {i} has no buffer view")))?;
        let buffer = &buffers[view.buffer().index()];
        let view_end = view.offset().checked_add(view.length()).filter(|&e| e <= buffer.len());
        let Some(view_end) = view_end else {
            return Err(Bad::Truncated(format!("buffer view {} runs past the end of buffer {}", view.index(), view.buffer().index())));
        };
        let stride = view.stride().unwrap_or(size);
        if stride < size {
            return Err(bad(format!("buffer view {} has a stride of {stride} bytes, less than accessor {i}'s {size}-byte elements", view.index())));
        }
        let count = a.count();
        let start = view.offset().checked_add(a.offset());
        let end = match count {
            0 => start,
            n => start.and_then(|s| s.checked_add((n - 1).checked_mul(stride)?)?.checked_add(size)),
        };
        if end.is_none_or(|e| e > view_end) {
            return Err(Bad::Truncated(format!("accessor {i} ({count} elements) runs past the end of buffer view {}", view.index())));
        }
        Ok(Elements { data: buffer, start: start.unwrap_or(0), stride, size, count })
    }

    fn get(&self, k: usize) -> &'a [u8] {
        let s = self.start + k * self.stride;
        &self.data[s..s + self.size]
    }
}

/// Vertex positions of a primitive, mapped by `m`.
fn positions(p: &gltf::Primitive<'_>, m: &DMat4, buffers: &[Vec<u8>], what: &str) -> Result<Vec<DVec3>, Bad> {
    let a = p.get(&gltf::Semantic::Positions).ok_or_else(|| bad(format!("{what} has no POSITION attribute")))?;
    if a.data_type() != DataType::F32 || a.dimensions() != Dimensions::Vec3 {
        return Err(bad(format!("{what}: POSITION accessor {} is not three floats (quantized positions are not supported)", a.index())));
    }
    let e = Elements::of(&a, 12, buffers)?;
    (0..e.count)
        .map(|k| {
            let b = e.get(k);
            let c = [0, 4, 8].map(|o| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]));
            if !c.iter().all(|x| x.is_finite()) {
                return Err(Bad::NonFinite(format!("{what}: vertex {k}")));
            }
            Ok(m.transform_point3(DVec3::new(c[0].into(), c[1].into(), c[2].into())))
        })
        .collect()
}

/// Corner indices of a primitive, checked against `vertices`; without an
/// index accessor, the vertices in order.
fn indices(p: &gltf::Primitive<'_>, vertices: usize, buffers: &[Vec<u8>], what: &str) -> Result<Vec<u32>, Bad> {
    let Some(a) = p.indices() else {
        return u32::try_from(vertices).map(|n| (0..n).collect()).map_err(|_| bad(format!("{what} has more than 2^32 vertices")));
    };
    let size = match (a.data_type(), a.dimensions()) {
        (DataType::U8, Dimensions::Scalar) => 1,
        (DataType::U16, Dimensions::Scalar) => 2,
        (DataType::U32, Dimensions::Scalar) => 4,
        _ => return Err(bad(format!("{what}: index accessor {} is not unsigned scalars", a.index()))),
    };
    let e = Elements::of(&a, size, buffers)?;
    (0..e.count)
        .map(|k| {
            let b = e.get(k);
            let i = match size {
                1 => u32::from(b[0]),
                2 => u32::from(u16::from_le_bytes([b[0], b[1]])),
                _ => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            };
            if i as usize >= vertices {
                return Err(bad(format!("{what}: index {k} is {i} but there are {vertices} vertices")));
            }
            Ok(i)
        })
        .collect()
}

/// The triangles of a primitive's corner list, by its mode.
fn triangles(mode: Mode, idx: &[u32], what: &str) -> Result<Vec<[u32; 3]>, Bad> {
    Ok(match mode {
        Mode::Triangles => idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        // Every other triangle of a strip runs the other way round.
        Mode::TriangleStrip => {
            (0..idx.len().saturating_sub(2)).map(|k| if k % 2 == 0 { [idx[k], idx[k + 1], idx[k + 2]] } else { [idx[k + 1], idx[k], idx[k + 2]] }).collect()
        }
        Mode::TriangleFan => (1..idx.len().saturating_sub(1)).map(|k| [idx[0], idx[k], idx[k + 1]]).collect(),
        Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip => {
            return Err(bad(format!("{what} is made of {}, not triangles", if mode == Mode::Points { "points" } else { "lines" })));
        }
    })
}

/// How many triangles a primitive holds, before any is read.
fn triangle_count(p: &gltf::Primitive<'_>) -> u64 {
    let n = match p.indices() {
        Some(a) => a.count(),
        None => p.get(&gltf::Semantic::Positions).map_or(0, |a| a.count()),
    } as u64;
    match p.mode() {
        Mode::Triangles => n / 3,
        _ => n.saturating_sub(2),
    }
}

fn node_matrix(n: &gltf::Node<'_>) -> Result<DMat4, Bad> {
    let m = n.transform().matrix();
    if !m.iter().flatten().all(|x| x.is_finite()) {
        return Err(Bad::NonFinite(format!("node {}'s transform", n.index())));
    }
    Ok(DMat4::from_cols_array_2d(&m.map(|c| c.map(f64::from))))
}

/// Reads a `.gltf` or `.glb` file's content; `path` locates its external
/// buffers.
pub(super) fn parse_gltf(path: &Path, bytes: &[u8]) -> Result<Parsed, Bad> {
    // The gltf crate subtracts the header's size from its stated length
    // before comparing them.
    if bytes.starts_with(b"glTF") {
        let Some(len) = bytes.get(8..12).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])) else {
            return Err(Bad::Truncated(format!("the GLB header needs 12 bytes, the file has {}", bytes.len())));
        };
        if !(20..=bytes.len() as u64).contains(&u64::from(len)) {
            return Err(Bad::Truncated(format!("the GLB header states a length of {len} bytes, the file has {}", bytes.len())));
        }
    }
    // gltf-json's validation indexes the POSITION accessor before checking
    // it exists: check that first on the unvalidated document.
    let raw = super::guard(|| gltf::Gltf::from_slice_without_validation(bytes))?.map_err(|e| bad(e.to_string()))?;
    let accessors = raw.as_json().accessors.len();
    for (mi, m) in raw.as_json().meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            if let Some(i) = p.attributes.values().map(|a| a.value()).find(|&i| i >= accessors) {
                return Err(bad(format!("mesh {mi} primitive {pi} names accessor {i}, but there are {accessors}")));
            }
        }
    }
    drop(raw);
    let gltf = super::guard(|| gltf::Gltf::from_slice(bytes))?.map_err(|e| bad(e.to_string()))?;
    let doc = &gltf.document;
    let buffers = buffers(doc, gltf.blob.clone(), path)?;
    let input_bytes = buffers.iter().map(|b| b.len() as u64).sum::<u64>() + bytes.len() as u64;

    // The placed meshes: (mesh, its node's world matrix), in scene order.
    let mut placed: Vec<(gltf::Mesh<'_>, DMat4)> = Vec::new();
    if doc.nodes().len() == 0 {
        placed.extend(doc.meshes().map(|m| (m, DMat4::IDENTITY)));
    } else {
        let roots: Vec<gltf::Node<'_>> = match doc.default_scene() {
            Some(s) => s.nodes().collect(),
            None => {
                let mut child = vec![false; doc.nodes().len()];
                for n in doc.nodes() {
                    for c in n.children() {
                        child[c.index()] = true;
                    }
                }
                doc.nodes().filter(|n| !child[n.index()]).collect()
            }
        };
        let mut seen = vec![false; doc.nodes().len()];
        let mut stack: Vec<(gltf::Node<'_>, DMat4)> = roots.into_iter().rev().map(|n| (n, DMat4::IDENTITY)).collect();
        while let Some((n, parent)) = stack.pop() {
            if std::mem::replace(&mut seen[n.index()], true) {
                return Err(bad(format!("node {} is reached twice (glTF's nodes must form trees)", n.index())));
            }
            let m = parent * node_matrix(&n)?;
            if let Some(mesh) = n.mesh() {
                placed.push((mesh, m));
            }
            let children: Vec<_> = n.children().collect();
            stack.extend(children.into_iter().rev().map(|c| (c, m)));
        }
    }

    let total: u64 = placed.iter().map(|(mesh, _)| mesh.primitives().map(|p| triangle_count(&p)).sum::<u64>()).sum();
    if total > MAX_TRIANGLES_PER_BYTE.saturating_mul(input_bytes) {
        return Err(bad(format!(
            "the scene places {total} triangles, more than {MAX_TRIANGLES_PER_BYTE} per byte of the file and its buffers ({input_bytes} bytes)"
        )));
    }

    let mut parsed = Parsed::default();
    for (mesh, m) in &placed {
        let mirrored = m.determinant() < 0.0;
        for p in mesh.primitives() {
            let what = format!("mesh {} primitive {}", mesh.index(), p.index());
            let mode = p.mode();
            // The mode is checked first: a points primitive has no triangles to read.
            triangles(mode, &[], &what)?;
            let vertices = positions(&p, m, &buffers, &what)?;
            let idx = indices(&p, vertices.len(), &buffers, &what)?;
            let base = next_index(&parsed.mesh)?;
            if u32::try_from(parsed.mesh.vertices.len() + vertices.len()).is_err() {
                return Err(bad("more than 2^32 vertices"));
            }
            parsed.mesh.vertices.extend(vertices);
            for t in triangles(mode, &idx, &what)? {
                let t = t.map(|i| base + i);
                parsed.mesh.triangles.push(if mirrored { [t[0], t[2], t[1]] } else { t });
            }
        }
    }
    if placed.is_empty() {
        return Err(bad("the scene places no mesh"));
    }
    Ok(parsed)
}

/// The external files a `.gltf` file's buffers name (not `data:` URIs),
/// for hashing an input's whole content; unreadable content gives none.
pub fn external_files(path: &Path, bytes: &[u8]) -> Vec<std::path::PathBuf> {
    let Ok(Ok(g)) = super::guard(|| gltf::Gltf::from_slice(bytes)) else { return Vec::new() };
    g.document
        .buffers()
        .filter_map(|b| match b.source() {
            gltf::buffer::Source::Uri(u) if !u.starts_with("data:") && !u.contains("://") => percent_decode(u),
            _ => None,
        })
        .map(|n| path.parent().unwrap_or(Path::new(".")).join(n))
        .collect()
}
