//! PLY reading, ASCII and binary (the `ply-rs-bw` crate).

use super::*;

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
pub(super) fn parse_ply(bytes: &[u8]) -> Result<Parsed, Bad> {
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
                vertices = guard(|| Parser::<PlyVertex>::new().read_payload_for_element(&mut reader, element, &header))?.map_err(ply_error)?;
            }
            "face" => {
                faces = guard(|| Parser::<PlyFace>::new().read_payload_for_element(&mut reader, element, &header))?.map_err(ply_error)?;
            }
            // Takes no bytes; reading it would only spin through its count.
            _ if header.encoding != Encoding::Ascii && element.properties.is_empty() => {}
            _ => {
                guard(|| Parser::<PlySkip>::new().read_payload_for_element(&mut reader, element, &header))?.map_err(ply_error)?;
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
