//! Stage: input. Resolves what the user named — a mesh file, a `.vdb`
//! level set or `builtin:NAME` — into a [`Source`] that the distance stage
//! can sample. A level set is read as the mesh of its zero crossing
//! ([`level_set`]), so its distances are exact with respect to that
//! surface, as a mesh's are.

use std::path::PathBuf;

use crate::builtin::{self, BuiltinParams, Solid};
use crate::distance::{field_sdf, mesh_sdf, FnField, LevelSet, MeshDistance, SignMode};
use crate::error::Result;
use crate::geom::Aabb;
use crate::lattice::GridSpec;
use crate::medial::closest::{CellFeatures, ClosestPoint};
use crate::mesh::{self, LoadedMesh};
use crate::progress::Progress;
use crate::store::StoreError;
use crate::tiles::Storage;
use crate::vdb::MetaValue;
use glam::DVec3;

#[path = "input/level_set.rs"]
pub mod level_set;

/// A builtin's signed distance as the field the distance stage samples.
fn solid_field(solid: &dyn Solid) -> FnField<impl Fn(DVec3) -> f64 + Sync + '_> {
    FnField { f: move |p| solid.sdf(p), lipschitz: solid.lipschitz() }
}

/// Prefix that names a builtin solid instead of a file.
pub const BUILTIN_PREFIX: &str = "builtin:";

/// Options that shape how an input is read and signed.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct InputOptions {
    /// Sign rule for meshes.
    pub sign: SignMode,
    /// Parameters of builtin solids (R-function α, fin thickness).
    pub builtin: BuiltinParams,
    /// The grid of a `.vdb` input (`--grid`); `None` for the default rule
    /// of [`level_set`].
    pub grid: Option<String>,
}

/// The content an input file's cache key is made of, as hex: the xxh3 of
/// its bytes ([`crate::cache::file_hash`]); for a `.gltf` file, that of its
/// bytes and of the external buffers it names, in order; with `--grid`, the
/// grid's name appended.
///
/// # Errors
/// The file, or an external buffer it names, cannot be read.
pub fn content_hash(path: &std::path::Path, opts: &InputOptions) -> std::io::Result<String> {
    let mut h = crate::cache::file_hash(path)?;
    if path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("gltf")) {
        let bytes = crate::infile::read(path)?;
        let mut all = h.clone();
        for f in mesh::gltf_external_files(path, &bytes) {
            all.push('/');
            all.push_str(&crate::cache::file_hash(&f)?);
        }
        h = format!("{:016x}", xxhash_rust::xxh3::xxh3_64(all.as_bytes()));
    }
    if let Some(g) = &opts.grid {
        h = format!("{h}/grid={g}");
    }
    Ok(h)
}

/// Whether `path` names a `.vdb` file (by extension, ignoring case).
pub fn is_vdb(path: &std::path::Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("vdb"))
}

/// What opening a mesh input took, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OpenSeconds {
    /// Reading, welding and checking the mesh (for a `.vdb` input, also
    /// meshing its zero crossing).
    pub read: f64,
    /// Preparing its distance and sign queries (normals, BVH).
    pub index: f64,
}

/// A solid ready for distance queries.
pub enum Source {
    /// A triangle mesh read from a file, or the mesh of a level set's zero
    /// crossing.
    Mesh {
        /// The file it came from.
        path: PathBuf,
        /// The level set's grid, for a `.vdb` input.
        grid: Option<String>,
        /// The mesh and what loading it found.
        loaded: LoadedMesh,
        /// Exact distance and sign queries over it.
        distance: MeshDistance,
        /// What reading it and preparing the queries took.
        seconds: OpenSeconds,
    },
    /// An analytic builtin solid.
    Builtin {
        /// Builtin name (without the prefix).
        name: String,
        /// Its parameters.
        params: BuiltinParams,
        /// The solid.
        solid: Box<dyn Solid>,
    },
}

impl Source {
    /// Opens `spec`: `builtin:NAME`, a `.vdb` level set or a mesh file path.
    pub fn open(spec: &str, opts: &InputOptions) -> Result<Source> {
        if let Some(name) = spec.strip_prefix(BUILTIN_PREFIX) {
            if opts.grid.is_some() {
                return Err(crate::error::Error::Invalid("--grid picks a grid of a .vdb input, not of a builtin".into()));
            }
            let solid = builtin::builtin(name, &opts.builtin)?;
            return Ok(Source::Builtin { name: name.to_string(), params: opts.builtin, solid });
        }
        let path = PathBuf::from(spec);
        let start = std::time::Instant::now();
        let (mut loaded, grid) = if is_vdb(&path) {
            let (loaded, grid) = level_set::load(&path, opts.grid.as_deref())?;
            (loaded, Some(grid))
        } else if opts.grid.is_some() {
            return Err(crate::error::Error::Invalid(format!("--grid picks a grid of a .vdb input, and {spec} is a mesh file")));
        } else {
            (mesh::load(&path)?, None)
        };
        let closed = loaded.edges.is_closed_manifold() && loaded.folded_edges == 0;
        if loaded.folded_edges > 0 && opts.sign == SignMode::Auto {
            loaded.warnings.push(format!(
                "mesh folds back on itself at {} edges (adjacent triangles facing opposite ways); the sign will use the generalized winding number",
                loaded.folded_edges
            ));
        }
        let read = start.elapsed().as_secs_f64();
        let distance = MeshDistance::new(&loaded.mesh.vertices, &loaded.mesh.triangles, opts.sign, closed);
        let seconds = OpenSeconds { read, index: start.elapsed().as_secs_f64() - read };
        Ok(Source::Mesh { path, grid, loaded, distance, seconds })
    }

    /// Box of the solid.
    pub fn bounds(&self) -> Aabb {
        match self {
            Source::Mesh { loaded, .. } => loaded.mesh.bounds(),
            Source::Builtin { solid, .. } => solid.bounds(),
        }
    }

    /// What opening a mesh input took; zero for a builtin.
    pub fn open_seconds(&self) -> OpenSeconds {
        match self {
            Source::Mesh { seconds, .. } => *seconds,
            Source::Builtin { .. } => OpenSeconds::default(),
        }
    }

    /// Warnings found while reading the input.
    pub fn warnings(&self) -> &[String] {
        match self {
            Source::Mesh { loaded, .. } => &loaded.warnings,
            Source::Builtin { .. } => &[],
        }
    }

    /// The same input, named `path` in its [`Self::label`] (a mesh read
    /// through an absolute path, shown as the user named it).
    pub fn shown_as(mut self, shown: &std::path::Path) -> Self {
        if let Source::Mesh { path, .. } = &mut self {
            *path = shown.to_path_buf();
        }
        self
    }

    /// A short human description.
    pub fn label(&self) -> String {
        match self {
            Source::Mesh { path, grid: Some(grid), loaded, .. } => {
                format!("{} (level set {grid:?}, its zero crossing meshed in {} triangles)", path.display(), loaded.mesh.triangles.len())
            }
            Source::Mesh { path, loaded, .. } => {
                format!("{} ({} mesh, {} triangles)", path.display(), loaded.format, loaded.mesh.triangles.len())
            }
            Source::Builtin { name, .. } => format!("{BUILTIN_PREFIX}{name}"),
        }
    }

    /// Narrow-band level set with half-width `half_width` voxels on `spec`,
    /// stored as `storage` says ([`mesh_sdf`], [`field_sdf`]): its leaves
    /// written to a spill file tile by tile, its finished tiles kept in a
    /// checkpoint, and the tiles it holds taken from it. Fails only when
    /// the spill does.
    pub fn level_set(&self, spec: &GridSpec, half_width: f64, storage: &Storage<'_>, progress: &dyn Progress) -> std::result::Result<LevelSet, StoreError> {
        match self {
            Source::Mesh { distance, .. } => mesh_sdf(distance, spec, half_width, storage, progress),
            Source::Builtin { solid, .. } => field_sdf(&solid_field(solid.as_ref()), spec, half_width, storage, progress),
        }
    }

    /// Metadata describing the input, for the output grids.
    pub fn metadata(&self) -> Vec<(String, MetaValue)> {
        let mut m = vec![("medzone_input".to_string(), MetaValue::String(self.label()))];
        match self {
            Source::Mesh { distance, loaded, .. } => {
                m.push(("medzone_sign".into(), MetaValue::String(distance.sign_mode().to_string())));
                m.push(("medzone_triangles".into(), MetaValue::Int64(loaded.mesh.triangles.len() as i64)));
            }
            Source::Builtin { params, .. } => {
                m.push(("medzone_alpha".into(), MetaValue::Double(params.alpha)));
                m.push(("medzone_fin_thickness".into(), MetaValue::Double(params.fin_thickness)));
            }
        }
        m
    }
}

impl ClosestPoint for Source {
    fn interior_closest(&self, p: DVec3, bound: f64) -> (f64, DVec3) {
        match self {
            Source::Mesh { distance, .. } => {
                // The bound may be a hair short after rounding: fall back to
                // an unbounded query when nothing is found within it.
                let hit = distance.closest_within(p, bound * bound * (1.0 + 1e-9) + 1e-300).or_else(|| distance.closest(p)).expect("a mesh with triangles");
                (hit.distance2.sqrt(), hit.point)
            }
            Source::Builtin { solid, .. } => (solid.sdf(p).abs(), solid.closest(p)),
        }
    }

    fn refines(&self) -> bool {
        true
    }

    /// A mesh: the triangles within `d + 2·radius` of `centre` (`d` its
    /// distance), where every point of the ball finds its closest triangle
    /// (`|x − c| ≤ r` gives `dist(t*, c) ≤ d(x) + r ≤ d + 2r`). A builtin:
    /// the pieces that alone give the SDF over the ball
    /// ([`crate::builtin::Solid::pieces_within`]).
    fn cell_features(&self, centre: DVec3, radius: f64, limit: usize, out: &mut CellFeatures) -> bool {
        out.centre = centre;
        out.ids.clear();
        out.near.clear();
        match self {
            Source::Mesh { distance, .. } => {
                let Some(hit) = distance.closest(centre) else { return false };
                let reach = hit.distance2.sqrt() + 2.0 * radius;
                let mut found = Vec::new();
                if !distance.triangles_within(centre, reach * reach * (1.0 + 1e-9) + 1e-300, limit, &mut found) {
                    return false;
                }
                // Nearest first, so that a point stops early.
                found.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                out.ids.extend(found.iter().map(|f| f.1));
                out.near.extend(found.iter().map(|f| f.0.sqrt()));
                !out.ids.is_empty()
            }
            Source::Builtin { solid, .. } => solid.pieces_within(centre, radius, limit, &mut out.ids) && !out.ids.is_empty(),
        }
    }

    fn closest_among(&self, p: DVec3, cell: &CellFeatures) -> (f64, DVec3) {
        match self {
            Source::Mesh { distance, .. } => {
                let hit = distance.closest_among(p, &cell.ids, &cell.near, cell.centre).expect("a cell has a candidate triangle");
                (hit.distance2.sqrt(), hit.point)
            }
            Source::Builtin { solid, .. } => solid.closest_among(&cell.ids, p),
        }
    }
}
