//! STL, binary and ASCII: reading and writing.

use super::*;

pub(super) const STL_HEADER: usize = 84;
pub(super) const STL_RECORD: usize = 50;

/// Binary or ASCII STL. A file whose size matches its binary triangle count
/// is binary even if its header begins with `solid`.
pub(super) fn parse_stl(bytes: &[u8]) -> Result<Parsed, Bad> {
    let header = bytes.get(..STL_HEADER);
    let exact_binary = header.is_some_and(|h| binary_size(h) == bytes.len() as u64);
    if !exact_binary && looks_like_ascii_stl(bytes) {
        return parse_ascii_stl(bytes);
    }
    let Some(header) = header else {
        return Err(Bad::Truncated(format!("{} bytes is shorter than the {STL_HEADER}-byte binary STL header", bytes.len())));
    };
    read_binary_stl(header, &mut &bytes[STL_HEADER..], bytes.len() as u64)
}

/// [`parse_stl`] of an open file: a binary STL is read in chunks, never
/// whole, and welded as read; anything else is read whole and parsed.
pub(super) fn read_stl(file: &mut fs::File) -> Result<Parsed, Bad> {
    let size = file.metadata().map_err(Bad::Io)?.len();
    let whole = |file: &mut fs::File, start: &[u8]| {
        let mut bytes = start.to_vec();
        file.read_to_end(&mut bytes).map_err(Bad::Io)?;
        parse_stl(&bytes)
    };
    if size < STL_HEADER as u64 {
        return whole(file, &[]);
    }
    let mut header = [0u8; STL_HEADER];
    file.read_exact(&mut header).map_err(Bad::Io)?;
    if header.starts_with(b"solid") && binary_size(&header) != size {
        return whole(file, &header);
    }
    read_binary_stl(&header, file, size)
}

/// The size of a binary STL file with `header`'s triangle count.
fn binary_size(header: &[u8]) -> u64 {
    let n = u32::from_le_bytes([header[80], header[81], header[82], header[83]]);
    STL_HEADER as u64 + STL_RECORD as u64 * u64::from(n)
}

/// Records read per chunk of a binary STL.
pub(super) const CHUNK_RECORDS: usize = 4096;

/// A binary STL's triangles from `body`, which follows `header`; `size` is
/// the whole file's size.
fn read_binary_stl(header: &[u8], body: &mut impl Read, size: u64) -> Result<Parsed, Bad> {
    let declared = (binary_size(header) - STL_HEADER as u64) / STL_RECORD as u64;
    let complete = (size - STL_HEADER as u64) / STL_RECORD as u64;
    if complete < declared {
        return Err(Bad::Truncated(format!("file ends after {complete} of {declared} triangles")));
    }
    let count = declared as usize; // <= complete
    let mut parsed = Parsed::default();
    let extra = size - STL_HEADER as u64 - declared * STL_RECORD as u64;
    if extra > 0 {
        parsed.warnings.push(format!("ignored {extra} bytes after the last of {count} triangles"));
    }
    if u32::try_from(3 * count).is_err() {
        return Err(Bad::Malformed("more than 2^32 vertices".into()));
    }
    // Welded as read, numbered as `weld` numbers them (fewer than
    // 3 · count < 2^32 vertices). A closed mesh has about half as many
    // vertices as triangles.
    let mut welder = Welder::with_capacity(count / 2 + 4);
    let vertices = &mut parsed.mesh.vertices;
    vertices.reserve(count / 2 + 4);
    parsed.mesh.triangles.reserve(count);
    let mut chunk = vec![0u8; CHUNK_RECORDS.min(count) * STL_RECORD];
    for first in (0..count).step_by(CHUNK_RECORDS) {
        let records = &mut chunk[..(count - first).min(CHUNK_RECORDS) * STL_RECORD];
        body.read_exact(records).map_err(|e| match e.kind() {
            io::ErrorKind::UnexpectedEof => Bad::Truncated(format!("file ends during triangles {first}..{count}")),
            _ => Bad::Io(e),
        })?;
        for (i, record) in records.chunks_exact(STL_RECORD).enumerate() {
            let mut tri = [0u32; 3];
            for (c, corner) in tri.iter_mut().enumerate() {
                let at = 12 + 12 * c;
                let point = DVec3::new(f32_at(record, at), f32_at(record, at + 4), f32_at(record, at + 8));
                if !point.is_finite() {
                    return Err(Bad::NonFinite(format!("triangle {} corner {c} {point}", first + i)));
                }
                *corner = welder.index(vertices, point);
            }
            parsed.mesh.triangles.push(tri);
        }
    }
    parsed.welded = true;
    Ok(parsed)
}

/// The little-endian f32 at `record[at..at + 4]`, widened.
#[inline]
fn f32_at(record: &[u8], at: usize) -> f64 {
    f64::from(f32::from_le_bytes([record[at], record[at + 1], record[at + 2], record[at + 3]]))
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
                let result = triangle
                    .map_err(|e| ascii_stl_error(t, &e))
                    .and_then(|tri| push_stl_triangle(&mut parsed, tri.vertices.map(|v| DVec3::from(v.0.map(f64::from)))));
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

/// Writes `mesh` as binary STL through a temporary file renamed over
/// `path` when complete ([`crate::output`]: `path` must be a regular file
/// or a new name), so a failure leaves no partial file.
pub fn write_stl(mesh: &Mesh, path: &Path) -> Result<(), MeshError> {
    crate::output::write_with(path, |file| write_stl_to(mesh, file)).map_err(|source| MeshError::Write { path: path.to_owned(), source })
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
