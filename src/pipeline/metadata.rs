//! The grid metadata medzone writes into its files: the input's
//! ([`Source::metadata`]), the half-width, every parameter of a zone
//! (DESIGN §2.5), its repairs and checks, and the crate version.

use crate::input::Source;
use crate::medial::rule::MaMethod;
use crate::pipeline::{ZoneConfig, ZoneSummary};
use crate::tree::Tree;
use crate::vdb::{Grid, GridClass, MetaValue, Transform};
use crate::zone::DfkerMode;

/// One metadata entry of a grid.
pub type Meta = (String, MetaValue);

/// The crate version, the last entry of every grid's metadata.
pub fn version() -> Meta {
    ("medzone_version".to_string(), MetaValue::String(env!("CARGO_PKG_VERSION").into()))
}

/// What every grid of a run carries: the input's entries and the band's
/// half-width.
pub fn run_metadata(source: &Source, half_width: f64) -> Vec<Meta> {
    let mut m = source.metadata();
    m.push(("medzone_half_width".into(), MetaValue::Double(half_width)));
    m
}

/// Every parameter of a zone (DESIGN §2.5).
pub fn zone_parameters(cfg: &ZoneConfig, gamma: f64) -> Vec<Meta> {
    let mut m = vec![
        ("medzone_ma_method".to_string(), MetaValue::String(cfg.ma.name().into())),
        (
            match cfg.ma {
                MaMethod::Feature { .. } => "medzone_lambda".to_string(),
                MaMethod::Laplacian { .. } => "medzone_laplacian_threshold".to_string(),
            },
            MetaValue::Double(cfg.ma.parameter()),
        ),
        ("medzone_lambda_growth".into(), MetaValue::Double(cfg.ma.growth())),
        ("medzone_noise".into(), MetaValue::Double(cfg.ma.noise())),
        ("medzone_thin".into(), MetaValue::String(cfg.thinning.name().into())),
        ("medzone_dfker".into(), MetaValue::String(cfg.dfker.name().into())),
        ("medzone_gamma".into(), MetaValue::Double(gamma)),
        ("medzone_tau".into(), MetaValue::Double(cfg.tau)),
        ("medzone_sigma_rule".into(), MetaValue::String(cfg.sigma_rule.name().into())),
        ("medzone_regularize".into(), MetaValue::Bool(cfg.regularize)),
    ];
    if let DfkerMode::Mixed { k } = cfg.dfker {
        m.push(("medzone_k".into(), MetaValue::Double(k)));
    }
    m
}

/// A zone's repairs and topology checks.
pub fn zone_figures(s: &ZoneSummary) -> Vec<Meta> {
    let int = |v: u64| MetaValue::Int64(v.min(i64::MAX as u64) as i64);
    vec![
        ("medzone_repair_cavity_voxels".into(), int(s.repairs.cavity_voxels)),
        ("medzone_repair_tunnel_voxels".into(), int(s.repairs.tunnel_voxels)),
        ("medzone_repair_joint_voxels".into(), int(s.repairs.joint_voxels)),
        ("medzone_repair_joints_left".into(), int(s.repairs.joints_left)),
        ("medzone_betti_matches_domain".into(), MetaValue::Bool(s.betti_matches_domain)),
        ("medzone_mesh_shells".into(), int(s.mesh.shells)),
        ("medzone_mesh_euler".into(), MetaValue::Int64(s.mesh.euler)),
    ]
}

/// The metadata of a family member's grids: the run's, the zone's
/// parameters and figures, the version.
pub fn zone_metadata(run: &[Meta], cfg: &ZoneConfig, summary: &ZoneSummary) -> Vec<Meta> {
    let mut m = run.to_vec();
    m.extend(zone_parameters(cfg, summary.gamma));
    m.extend(zone_figures(summary));
    m.push(version());
    m
}

/// A grid with the uniform transform of voxel size `h` and `metadata`
/// followed by the version.
pub fn grid(name: &str, class: GridClass, tree: Tree, h: f64, mut metadata: Vec<Meta>) -> Grid {
    metadata.push(version());
    Grid { name: name.to_string(), class, transform: Transform::uniform(h), tree, metadata }
}
