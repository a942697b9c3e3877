//! A `.vdb` file's level set as input: the grid chosen, its zero crossing
//! meshed in index space ([`crate::volume_to_mesh::zero_crossing`]) and
//! mapped to world space by the grid's transform, then read as a mesh.
//!
//! Which grid: `--grid NAME` names it (a float grid; a fog volume is
//! refused, a grid of unknown class is taken as a signed distance, negative
//! inside). Without it, the file's level sets (float grids of class
//! `level set`): the only one, or, when there are several, the first of
//! [`PREFERRED_NAMES`] among them; otherwise an error listing them. A file
//! with no level set is an error naming the grids it has.
//!
//! Transforms: any linear map (uniform or not, rotated, sheared, mirrored)
//! is applied to the mesh's vertices, so the solid is the level set's
//! inside wherever it lies; a mirroring map turns the triangles round. A
//! frustum map (not linear) is refused.

use std::path::Path;

use glam::{DMat4, DVec4};

use crate::error::{Error, Result};
use crate::mesh::{self, LoadedMesh, MeshFormat};
use crate::vdb::{self, GridClass, GridInfo, ReadGrid, FLOAT_GRID_TYPE};

/// The names a level set is chosen by when a file has several: Houdini's
/// VDB from Polygons writes `surface`, `sdf` is a common name for a signed
/// distance grid, and medzone's own files hold `df` (the solid) beside `mz`.
pub const PREFERRED_NAMES: [&str; 3] = ["surface", "sdf", "df"];

fn invalid(path: &Path, msg: String) -> Error {
    Error::Invalid(format!("{}: {msg}", path.display()))
}

/// A short description of a grid for the error messages: `name (class, type)`.
fn describe(g: &GridInfo) -> String {
    let class = match g.class {
        Some(c) => c.as_str(),
        None => "no class",
    };
    let ty = if g.type_name == FLOAT_GRID_TYPE { "float".to_string() } else { g.type_name.clone() };
    format!("{:?} ({class}, {ty}{})", g.name, if g.half_float { ", half" } else { "" })
}

fn is_level_set(g: &GridInfo) -> bool {
    g.type_name == FLOAT_GRID_TYPE && g.class == Some(GridClass::LevelSet)
}

/// The grid of `file` that `grid` names, or the one the default rule picks.
fn choose<'a>(path: &Path, grids: &'a [ReadGrid], grid: Option<&str>) -> Result<&'a ReadGrid> {
    let list = |gs: &mut dyn Iterator<Item = &ReadGrid>| gs.map(|g| describe(&g.info)).collect::<Vec<_>>().join(", ");
    let all = || if grids.is_empty() { "none".to_string() } else { list(&mut grids.iter()) };
    if let Some(name) = grid {
        let Some(g) = grids.iter().find(|g| g.info.name == name) else {
            return Err(invalid(path, format!("no grid named {name:?}; the grids are {}", all())));
        };
        if g.info.type_name != FLOAT_GRID_TYPE || g.info.class == Some(GridClass::FogVolume) {
            return Err(invalid(path, format!("grid {} is not a level set", describe(&g.info))));
        }
        return Ok(g);
    }
    let sets: Vec<&ReadGrid> = grids.iter().filter(|g| is_level_set(&g.info)).collect();
    match sets.len() {
        0 => Err(invalid(path, format!("no level set grid (a float grid of class \"level set\"); the grids are {}", all()))),
        1 => Ok(sets[0]),
        _ => PREFERRED_NAMES.iter().find_map(|n| sets.iter().find(|g| g.info.name == *n).copied()).ok_or_else(|| {
            invalid(
                path,
                format!(
                    "{} level sets ({}) and none named {}: choose one with --grid NAME",
                    sets.len(),
                    list(&mut sets.iter().copied()),
                    PREFERRED_NAMES.join(", ")
                ),
            )
        }),
    }
}

/// The index-to-world map of a grid as a column-vector matrix.
///
/// # Errors
/// A frustum or unknown map, or one that is singular or not finite.
pub fn index_to_world(info: &GridInfo) -> std::result::Result<DMat4, String> {
    let t = &info.transform;
    let m = match (t.map.as_str(), info.matrix) {
        ("AffineMap" | "UnitaryMap", Some(m)) => DMat4::from_cols_array(&m),
        ("UniformScaleMap" | "ScaleMap" | "UniformScaleTranslateMap" | "ScaleTranslateMap" | "TranslationMap", _) => {
            let ([sx, sy, sz], [tx, ty, tz]) = (t.scale, t.translation);
            DMat4::from_cols(DVec4::new(sx, 0.0, 0.0, 0.0), DVec4::new(0.0, sy, 0.0, 0.0), DVec4::new(0.0, 0.0, sz, 0.0), DVec4::new(tx, ty, tz, 1.0))
        }
        (name, _) => return Err(format!("grid {:?} has a {name} transform, which is not a linear map: not supported", info.name)),
    };
    // OpenVDB's Mat4d acts on row vectors; stored row-major, it reads as
    // the column-major matrix acting on column vectors.
    if !m.to_cols_array().iter().all(|x| x.is_finite()) || !(m.determinant().abs() > 0.0) {
        return Err(format!("grid {:?} has a singular or non-finite transform", info.name));
    }
    Ok(m)
}

/// Reads `path`'s level set (the one `grid` names, or the default one) as
/// a mesh of its zero crossing in world space, and the chosen grid's name.
///
/// # Errors
/// The file cannot be read as VDB, no grid fits, the transform is not
/// linear, or the zero crossing cannot be meshed.
pub fn load(path: &Path, grid: Option<&str>) -> Result<(LoadedMesh, String)> {
    let file = vdb::read_file(path).map_err(|e| match e {
        vdb::VdbError::Io(io) if io.kind() == std::io::ErrorKind::NotFound => invalid(path, "no such file".into()),
        e => invalid(path, e.to_string()),
    })?;
    let g = choose(path, &file.grids, grid)?;
    let m = index_to_world(&g.info).map_err(|e| invalid(path, e))?;
    let tree = g.tree.as_ref().ok_or_else(|| invalid(path, format!("grid {} has no values of its own", describe(&g.info))))?;
    let mut crossing = crate::volume_to_mesh::zero_crossing(tree).map_err(|e| invalid(path, format!("grid {:?}: {e}", g.info.name)))?;
    for v in &mut crossing.vertices {
        *v = m.transform_point3(*v);
    }
    if m.determinant() < 0.0 {
        for t in &mut crossing.triangles {
            t.swap(1, 2);
        }
    }
    let loaded = mesh::from_mesh(path, MeshFormat::LevelSet, crossing)?;
    Ok((loaded, g.info.name.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vdb::Transform;

    fn info(map: &str, matrix: Option<[f64; 16]>) -> GridInfo {
        GridInfo {
            name: "g".into(),
            type_name: FLOAT_GRID_TYPE.into(),
            class: Some(GridClass::LevelSet),
            transform: Transform { map: map.into(), scale: [0.5, 0.25, 2.0], translation: [1.0, -2.0, 3.0] },
            compression: 0,
            metadata: Vec::new(),
            half_float: false,
            matrix,
        }
    }

    #[test]
    fn maps_act_as_openvdb_reads_them() {
        let m = index_to_world(&info("ScaleTranslateMap", None)).unwrap();
        assert_eq!(m.transform_point3(glam::DVec3::new(2.0, 4.0, 1.0)), glam::DVec3::new(2.0, -1.0, 5.0));
        // Row vectors: (i, j, k, 1)·M, with a quarter turn about z (x → y).
        let rot = [0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 10.0, 20.0, 30.0, 1.0];
        let m = index_to_world(&info("AffineMap", Some(rot))).unwrap();
        assert_eq!(m.transform_point3(glam::DVec3::new(1.0, 0.0, 0.0)), glam::DVec3::new(10.0, 21.0, 30.0));
        let err = index_to_world(&info("NonlinearFrustumMap", None)).unwrap_err();
        assert!(err.contains("not a linear map"), "{err}");
        let flat = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(index_to_world(&info("AffineMap", Some(flat))).unwrap_err().contains("singular"));
    }
}
