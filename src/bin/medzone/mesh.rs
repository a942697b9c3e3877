//! `medzone mesh`: a builtin solid as a watertight triangle mesh (binary STL).

use std::path::Path;

use anyhow::{bail, Result};

use medzone::input::BUILTIN_PREFIX;
use medzone::mesh;
use medzone::pipeline::family::{planned, prepare_outputs};
use medzone::progress::Observer;

use crate::cli::{builtin_params, SolidArgs};
use crate::Ui;

/// Polygonizes `input` with `resolution` cells along its longest side,
/// moves the vertices by up to `noise` (seeded), and writes `output`.
pub(crate) fn write_mesh(ui: &Ui, input: &str, output: &Path, resolution: u32, (noise, seed): (f64, u64), solid: &SolidArgs) -> Result<()> {
    if !(noise >= 0.0 && noise.is_finite()) {
        bail!("--noise must be a non-negative number, got {noise}");
    }
    let Some(name) = input.strip_prefix(BUILTIN_PREFIX) else {
        bail!("`medzone mesh` takes builtin:NAME, got {input:?}");
    };
    if resolution < 4 {
        bail!("--resolution must be at least 4");
    }
    crate::writes_files();
    prepare_outputs(ui, &[planned("-o", output)], input)?;
    let s = medzone::builtin::builtin(name, &builtin_params(solid))?;
    let b = s.bounds();
    let cell = b.size().max_element() / resolution as f64;
    let f = |p| s.sdf(p);
    let mut m = mesh::polygonize(&f, b, cell);
    if noise > 0.0 {
        mesh::perturb_along_normals(&mut m, noise, seed);
    }
    mesh::write_stl(&m, output)?;
    ui.say(&format!("wrote {}: {} triangles, {} vertices", output.display(), m.triangles.len(), m.vertices.len()));
    Ok(())
}
