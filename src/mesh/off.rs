//! OFF reading.

use super::*;

/// OFF: an optional `OFF`/`COFF`/`NOFF`/… keyword (the counts may follow it
/// on the same line), `vertices faces [edges]`, one vertex per line (extra
/// values such as colours ignored), then faces `n i0 … i(n-1)`. `#` starts a
/// comment.
pub(super) fn parse_off(bytes: &[u8]) -> Result<Parsed, Bad> {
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
            (line_no, counts) = lines.next().ok_or_else(|| Bad::Truncated("file ends before the counts line".into()))?;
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
        let (line_no, line) = lines.next().ok_or_else(|| Bad::Truncated(format!("file ends after {v} of {vertex_count} vertices")))?;
        let mut p = [0.0; 3];
        let mut tokens = line.split_whitespace();
        for c in &mut p {
            let token = tokens.next().ok_or_else(|| Bad::Malformed(format!("line {line_no}: vertex {v} has fewer than 3 coordinates")))?;
            *c = token.parse().map_err(|_| Bad::Malformed(format!("line {line_no}: vertex {v}: '{token}' is not a number")))?;
        }
        let p = DVec3::from(p);
        if !p.is_finite() {
            return Err(Bad::NonFinite(format!("vertex {v} {p}")));
        }
        parsed.mesh.vertices.push(p);
    }

    let mut indices = Vec::new();
    for f in 0..face_count {
        let (line_no, line) = lines.next().ok_or_else(|| Bad::Truncated(format!("file ends after {f} of {face_count} faces")))?;
        let mut tokens = line.split_whitespace();
        let n: u64 =
            tokens.next().and_then(|t| t.parse().ok()).ok_or_else(|| Bad::Malformed(format!("line {line_no}: face {f} does not start with a vertex count")))?;
        indices.clear();
        for k in 0..n {
            let token = tokens.next().ok_or_else(|| Bad::Malformed(format!("line {line_no}: face {f} lists {k} of its {n} vertices")))?;
            let index = token.parse().map_err(|_| Bad::Malformed(format!("line {line_no}: face {f}: '{token}' is not a vertex index")))?;
            indices.push(index);
        }
        push_face(&mut parsed, f as usize, &indices)?;
    }
    Ok(parsed)
}
