//! STL, binary and ASCII: reading and writing.

use super::*;

pub(super) const STL_HEADER: usize = 84;
pub(super) const STL_RECORD: usize = 50;

/// Binary or ASCII STL. A file whose size matches its binary triangle count
/// is binary even if its header begins with `solid`.
pub(super) fn parse_stl(bytes: &[u8]) -> Result<Parsed, Bad> {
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
    if u32::try_from(3 * count).is_err() {
        return Err(Bad::Malformed("more than 2^32 vertices".into()));
    }
    // Welded as read: corners with the same coordinates (the f32 bits,
    // -0.0 as 0.0) get one vertex, numbered in first-seen order, as
    // `weld` numbers them. A closed mesh has about half as many vertices
    // as triangles.
    let mut index: ahash::AHashMap<[u32; 3], u32> = ahash::AHashMap::with_capacity(count / 2 + 4);
    let vertices = &mut parsed.mesh.vertices;
    vertices.reserve(count / 2 + 4);
    parsed.mesh.triangles.reserve(count);
    for (t, record) in body[..count * STL_RECORD].chunks_exact(STL_RECORD).enumerate() {
        let mut tri = [0u32; 3];
        for (c, corner) in tri.iter_mut().enumerate() {
            let at = 12 + 12 * c;
            let bits: [u32; 3] =
                [0, 4, 8].map(|o| u32::from_le_bytes([record[at + o], record[at + o + 1], record[at + o + 2], record[at + o + 3]]));
            let point = DVec3::from(bits.map(|b| f64::from(f32::from_bits(b))));
            if !point.is_finite() {
                return Err(Bad::NonFinite(format!("triangle {t} corner {c} {point}")));
            }
            let key = bits.map(|b| if b == 0x8000_0000 { 0 } else { b });
            // Fits: fewer than 3 · count < 2^32 vertices.
            let next = vertices.len() as u32;
            *corner = *index.entry(key).or_insert_with(|| {
                vertices.push(point + DVec3::ZERO); // turns -0.0 into +0.0
                next
            });
        }
        parsed.mesh.triangles.push(tri);
    }
    parsed.welded = true;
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
