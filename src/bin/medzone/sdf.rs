//! `medzone sdf`: the signed distance of a solid as a VDB level set.

use anyhow::Result;

use medzone::progress::Observer;

use crate::cli::SdfArgs;
use crate::Ui;

/// Writes the level set and says what it took.
pub(crate) fn sdf(ui: &Ui, a: &SdfArgs) -> Result<()> {
    let job = a.job();
    crate::writes_files();
    let done = medzone::pipeline::run_sdf(&job, ui)?;
    let s = done.stats;
    ui.say(&format!(
        "wrote {}: grid df, voxel size {:.6}, {} active voxels in {} leaves; read {:.3}s, index {:.3}s, distance {:.2}s ({:.1} M active voxels/s), write {:.2}s",
        a.output.display(),
        done.voxel_size,
        s.active_voxels,
        s.leaves,
        done.read_seconds,
        done.index_seconds,
        done.distance_seconds,
        s.active_voxels as f64 / done.distance_seconds.max(1e-9) / 1e6,
        done.write_seconds,
    ));
    Ok(())
}
