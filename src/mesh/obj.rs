//! Wavefront OBJ reading.

use super::*;

/// Wavefront OBJ through tobj; every object and group goes into one mesh.
/// Material libraries are not read.
pub(super) fn parse_obj(bytes: &[u8]) -> Result<Parsed, Bad> {
    let text = String::from_utf8_lossy(bytes);
    // Polygons come as they are and are triangulated here
    // (`triangulate_polygon`), in linear time.
    let options = tobj::LoadOptions { triangulate: false, ignore_points: true, ignore_lines: true, ..Default::default() };
    let (models, _materials) =
        guard(|| tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| Err(tobj::LoadError::OpenFileFailed)))?.map_err(|e| Bad::Malformed(e.to_string()))?;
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
