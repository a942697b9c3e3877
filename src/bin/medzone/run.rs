//! `medzone run`: the medial axis and the medial-zone family of a solid,
//! one call to [`medzone::pipeline::run_family`].

use anyhow::Result;

use crate::cli::RunArgs;
use crate::Ui;

/// Runs the family the arguments describe.
pub(crate) fn run(ui: &Ui, a: &RunArgs) -> Result<()> {
    let job = a.job()?;
    crate::writes_files();
    medzone::pipeline::run_family(&job, ui)?;
    Ok(())
}
