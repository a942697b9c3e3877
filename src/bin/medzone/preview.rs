//! `medzone preview`: a PNG of a slice or a shaded surface of VDB files,
//! a contact sheet for several ([`medzone::preview::render_files`]).

use anyhow::{bail, Result};

use medzone::output::Planned;
use medzone::preview::shade::Camera;
use medzone::preview::slice::SliceSpec;
use medzone::preview::{sheet, PreviewJob, View};
use medzone::progress::Observer;

use crate::cli::PreviewArgs;
use crate::Ui;

/// The job the arguments describe (the files expanded, the options checked).
pub(crate) fn job(a: &PreviewArgs) -> Result<PreviewJob> {
    let view = if a.shade {
        let camera = Camera { azimuth: a.azimuth, elevation: a.elevation, size: a.size };
        camera.check()?;
        View::Shade(camera)
    } else {
        View::Slice(SliceSpec::parse(&a.slice, a.scale)?)
    };
    if a.columns == Some(0) {
        bail!("--columns must be at least 1");
    }
    Ok(PreviewJob { files: sheet::expand(&a.files)?, view, grid: a.grid.clone(), columns: a.columns })
}

/// Writes the picture and says what it shows.
pub(crate) fn preview(ui: &Ui, a: &PreviewArgs) -> Result<()> {
    let job = job(a)?;
    let inputs: Vec<&std::path::Path> = job.files.iter().map(|p| p.as_path()).collect();
    crate::writes_files();
    let planned = Planned { label: format!("-o {}", a.output.display()), path: a.output.clone() };
    for p in medzone::output::prepare(&[planned], &inputs)? {
        ui.say(&format!("removed {}, a temporary file left by a run that was killed", p.display()));
    }
    if !sheet::is_png(&a.output) {
        ui.warn(&format!("{} is written as PNG whatever its extension", a.output.display()));
    }
    let img = medzone::preview::render_files(&job)?;
    img.write_png(&a.output)?;
    let what = if job.files.len() > 1 { format!("a contact sheet of {} files", job.files.len()) } else { "a picture".into() };
    ui.say(&format!("wrote {}: {what}, {} × {} pixels", a.output.display(), img.width, img.height));
    Ok(())
}
