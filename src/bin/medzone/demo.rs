//! `medzone demo`: the medial-zone family of the built-in soccer ball
//! (γ = 0.1 … 1.0) and how to open it in Blender and Houdini.

use std::path::Path;

use anyhow::Result;

use medzone::builtin::BuiltinParams;
use medzone::input::BUILTIN_PREFIX;
use medzone::medial::rule::MaMethod;
use medzone::pipeline::family::{member_paths, numbered};
use medzone::preview::slice::SliceSpec;
use medzone::preview::{PreviewJob, View};
use medzone::progress::Observer;

use crate::cli::{CodecArg, DfkerArg, MaArg, RunArgs, Sampling, SdfArgs, SigmaArg, SignArg, SolidArgs, ThinArg, ZoneArgs};
use crate::Ui;

/// Runs the demo family into `output`'s numbered files.
pub(crate) fn demo(ui: &Ui, output: &Path) -> Result<()> {
    let args = RunArgs {
        common: SdfArgs {
            input: format!("{BUILTIN_PREFIX}soccer-ball"),
            grid: None,
            output: output.to_path_buf(),
            sampling: Sampling { resolution: Some(96), voxel_size: None },
            half_width: 3.0,
            sign: SignArg::Auto,
            solid: SolidArgs { alpha: 1.0, fin_thickness: BuiltinParams::default().fin_thickness },
            codec: CodecArg::Blosc,
            half: false,
        },
        zone: ZoneArgs {
            ma: MaArg::Feature,
            lambda: MaMethod::DEFAULT_LAMBDA,
            lambda_growth: MaMethod::DEFAULT_LAMBDA_GROWTH,
            noise: 0.0,
            laplacian_threshold: MaMethod::DEFAULT_LAPLACIAN_THRESHOLD,
            thin: ThinArg::Full,
            dfker: DfkerArg::Mixed,
            k: 2.0,
            gamma: "0.1:1:0.1".into(),
            tau: 0.01,
            sigma_rule: SigmaArg::Exact,
            regularize: false,
            kernel_grid: false,
        },
        report: None,
        ma_points: None,
        cache: None,
        snapshot_interval: 300.0,
        shard_size: None,
        no_refine: false,
    };
    crate::run::run(ui, &args)?;
    // A contact sheet of the family's middle z slices, beside its files.
    let sheet = output.with_extension("png");
    let members = member_paths(output, crate::cli::parse_gammas(&args.zone.gamma)?.len());
    let job = PreviewJob { files: members, view: View::Slice(SliceSpec::parse("z", None)?), grid: None, columns: Some(5) };
    medzone::preview::render_files(&job)?.write_png(&sheet)?;
    let first = numbered(output, 1);
    let shown = std::fs::canonicalize(&first).unwrap_or(first);
    ui.say(&format!(
        "\nThe medial-zone family of builtin:soccer-ball, γ = 0.1 … 1.0, from medial axis to solid:\n  {}  (and _0002 … _0010)\n\n\
         Blender: File > Import > OpenVDB, pick the first file with 'Sequence' detection on (the default),\n\
         choose grid `mz`; add a Volume to Mesh modifier (threshold 0) and press play to step through γ.\n\
         Houdini: a File SOP on {}_$F4.vdb, then Convert VDB to polygons; scrub the timeline.\n\
         Grids in each file: mz (the zone), df (the solid), ma (the medial axis, value DF).\n\
         A contact sheet of their middle z slices: {} (grey the solid, blue the zone, red the medial axis).",
        shown.display(),
        output.with_extension("").display(),
        sheet.display()
    ));
    Ok(())
}
