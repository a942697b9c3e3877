//! The typed identities of cached work. [`StageKey`] names what the shared
//! stages' results depend on (a stage cache entry, its checkpoints and its
//! lock); [`ZoneKey`] what a family member depends on beyond that (its
//! record, its kernel search's checkpoint and its lock). Each is a struct
//! with a field per parameter, turned into a [`CacheKey`] field by field:
//! adding a parameter to [`ZoneConfig`] or to a key does not compile until
//! the key says how it is hashed, and a parameter that does not change the
//! results (such as the medial stage's refinement) is not in any key.

use std::path::Path;

use crate::cache::CacheKey;
use crate::distance::SignMode;
use crate::error::{Result, StepContext};
use crate::input::{InputOptions, BUILTIN_PREFIX};
use crate::lattice::GridSpec;
use crate::medial::rule::MaMethod;
use crate::medial::Thinning;
use crate::pipeline::ZoneConfig;
use crate::vdb::Codec;
use crate::zone::{DfkerMode, SigmaRule};

/// The input, as the shared stages see it.
#[derive(Clone, Debug, PartialEq)]
pub enum InputKey {
    /// A builtin solid: its name and parameters.
    Builtin {
        /// The name after `builtin:`.
        name: String,
        /// R-function parameter α.
        alpha: f64,
        /// Plate thickness of `builtin:fin`.
        fin_thickness: f64,
    },
    /// A mesh file: the xxh3-64 of its bytes, in hex.
    File {
        /// [`crate::input::content_hash`] of the file.
        xxh3: String,
    },
}

/// What the shared stages (distance, Ω's topology, medial axis, thinning)
/// depend on.
#[derive(Clone, Debug, PartialEq)]
pub struct StageKey {
    /// The input's content.
    pub input: InputKey,
    /// The lattice's voxel size.
    pub voxel_size: f64,
    /// The lattice's lowest voxel.
    pub grid_min: [i32; 3],
    /// The lattice's highest voxel.
    pub grid_max: [i32; 3],
    /// Narrow-band half-width, voxels.
    pub half_width: f64,
    /// Inside test for meshes.
    pub sign: SignMode,
    /// Medial-axis rule and its parameters.
    pub ma: MaMethod,
    /// Thinning mode.
    pub thinning: Thinning,
    /// Edge of thinning's shards, voxels (`None`: one global order).
    pub shard_size: Option<u32>,
}

impl StageKey {
    /// The key of a run of `input` (a mesh file path or `builtin:NAME`,
    /// opened with `opts`) on lattice `spec`.
    ///
    /// # Errors
    /// [`crate::error::Error::Step`] when a mesh file cannot be read to hash it.
    pub fn of(input: &str, opts: &InputOptions, spec: &GridSpec, half_width: f64, ma: MaMethod, thinning: Thinning, shard_size: Option<u32>) -> Result<Self> {
        let input = match input.strip_prefix(BUILTIN_PREFIX) {
            Some(name) => InputKey::Builtin { name: name.to_string(), alpha: opts.builtin.alpha, fin_thickness: opts.builtin.fin_thickness },
            None => InputKey::File { xxh3: crate::input::content_hash(Path::new(input), opts).step(|| format!("reading {input}"))? },
        };
        Ok(StageKey { input, voxel_size: spec.voxel_size, grid_min: spec.min, grid_max: spec.max, half_width, sign: opts.sign, ma, thinning, shard_size })
    }

    /// The cache key: the crate version, [`crate::cache::CACHE_FORMAT`]
    /// and every field.
    pub fn cache_key(&self) -> CacheKey {
        let StageKey { input, voxel_size, grid_min, grid_max, half_width, sign, ma, thinning, shard_size } = self;
        let mut k = CacheKey::new();
        match input {
            InputKey::Builtin { name, alpha, fin_thickness } => {
                k.push("input", format!("{BUILTIN_PREFIX}{name}"));
                k.push("alpha", *alpha);
                k.push("fin_thickness", *fin_thickness);
            }
            InputKey::File { xxh3 } => k.push("input_xxh3", xxh3.as_str()),
        }
        k.push("voxel_size", *voxel_size);
        k.push("grid_min", *grid_min);
        k.push("grid_max", *grid_max);
        k.push("half_width", *half_width);
        k.push(
            "sign",
            match sign {
                SignMode::Auto => "auto",
                SignMode::PseudoNormal => "pseudonormal",
                SignMode::Winding => "winding",
            },
        );
        match *ma {
            MaMethod::Feature { lambda, growth, noise } => {
                k.push("ma", "feature");
                k.push("ma.lambda", lambda);
                k.push("ma.growth", growth);
                k.push("ma.noise", noise);
            }
            MaMethod::Laplacian { threshold } => {
                k.push("ma", "laplacian");
                k.push("ma.threshold", threshold);
            }
        }
        k.push(
            "thinning",
            match thinning {
                Thinning::Off => "off",
                Thinning::Anchored => "anchored",
                Thinning::Full => "full",
            },
        );
        k.push("shard_size", shard_size.map_or(crate::cache::KeyValue::from("none"), crate::cache::KeyValue::from));
        k
    }
}

/// What one family member depends on beyond its [`StageKey`]: the zone
/// parameters, the codec and value precision of its file, and γ.
#[derive(Clone, Debug, PartialEq)]
pub struct ZoneKey {
    /// Kernel width rule.
    pub dfker: DfkerMode,
    /// Membership threshold τ.
    pub tau: f64,
    /// How σ follows from DFker.
    pub sigma_rule: SigmaRule,
    /// Whether DFker is replaced by its 1-Lipschitz minorant.
    pub regularize: bool,
    /// Whether the file holds the `mz_kernel` grid.
    pub kernel_grid: bool,
    /// Compression of the file's leaf buffers.
    pub codec: Codec,
    /// Whether the file stores its values as 16-bit halves.
    pub half_float: bool,
    /// The γ.
    pub gamma: f64,
}

impl ZoneKey {
    /// The key of the member `gamma` of a family run with `cfg`, written
    /// with `codec`, in halves when `half_float`.
    pub fn new(cfg: &ZoneConfig, codec: Codec, half_float: bool, gamma: f64) -> Self {
        // The MA rule and thinning are the stage key's.
        let ZoneConfig { ma: _, thinning: _, dfker, tau, sigma_rule, regularize, kernel_grid } = *cfg;
        ZoneKey { dfker, tau, sigma_rule, regularize, kernel_grid, codec, half_float, gamma }
    }

    /// The cache key: every field (joined to the stage key's by
    /// [`crate::cache::ZoneRecords`]).
    pub fn cache_key(&self) -> CacheKey {
        let ZoneKey { dfker, tau, sigma_rule, regularize, kernel_grid, codec, half_float, gamma } = self;
        let mut k = CacheKey::default();
        match *dfker {
            DfkerMode::Linear => k.push("dfker", "linear"),
            DfkerMode::Mixed { k: exponent } => {
                k.push("dfker", "mixed");
                k.push("dfker.k", exponent);
            }
        }
        k.push("tau", *tau);
        k.push(
            "sigma_rule",
            match sigma_rule {
                SigmaRule::Exact => "exact",
                SigmaRule::Thesis => "thesis",
            },
        );
        k.push("regularize", *regularize);
        k.push("kernel_grid", *kernel_grid);
        k.push(
            "codec",
            match codec {
                Codec::None => "none",
                Codec::Zip => "zip",
                Codec::Blosc => "blosc",
            },
        );
        k.push("half_float", *half_float);
        k.push("gamma", *gamma);
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    /// Checks that each variant differs from `base` in exactly one field
    /// of its key and hashes differently, and that together they change
    /// every field of `base`'s key but those in `fixed`.
    fn every_field_changes_the_key(base: &CacheKey, variants: &[CacheKey], fixed: &[&str]) {
        let names = |k: &CacheKey| k.fields().map(|(n, _)| n.to_string()).collect::<BTreeSet<_>>();
        let mut changed = BTreeSet::new();
        for v in variants {
            assert_ne!(v.hash(), base.hash(), "{}", v.description());
            let differing: Vec<String> = base.fields().zip(v.fields()).filter(|(a, b)| a != b).map(|(a, _)| a.0.to_string()).collect();
            assert_eq!(names(v), names(base), "a variant with other fields: {}", v.description());
            assert_eq!(differing.len(), 1, "{differing:?}");
            changed.extend(differing);
        }
        let expected: BTreeSet<String> = names(base).into_iter().filter(|n| !fixed.contains(&n.as_str())).collect();
        assert_eq!(changed, expected, "fields no variant changes");
    }

    fn builtin_feature() -> StageKey {
        StageKey {
            input: InputKey::Builtin { name: "gear".into(), alpha: 1.0, fin_thickness: 0.1 },
            voxel_size: 0.01,
            grid_min: [-4, -4, -4],
            grid_max: [100, 100, 50],
            half_width: 3.0,
            sign: SignMode::Auto,
            ma: MaMethod::Feature { lambda: 2.0, growth: 0.125, noise: 0.0 },
            thinning: Thinning::Full,
            shard_size: None,
        }
    }

    #[test]
    fn changing_any_stage_parameter_changes_the_key() {
        let base = builtin_feature();
        let with = |f: fn(&mut StageKey)| {
            let mut k = base.clone();
            f(&mut k);
            k.cache_key()
        };
        let variants = [
            with(|k| k.input = InputKey::Builtin { name: "torus".into(), alpha: 1.0, fin_thickness: 0.1 }),
            with(|k| k.input = InputKey::Builtin { name: "gear".into(), alpha: 0.9, fin_thickness: 0.1 }),
            with(|k| k.input = InputKey::Builtin { name: "gear".into(), alpha: 1.0, fin_thickness: 0.2 }),
            with(|k| k.voxel_size = 0.010000000000000002),
            with(|k| k.grid_min[2] = -5),
            with(|k| k.grid_max[0] = 101),
            with(|k| k.half_width = 4.0),
            with(|k| k.sign = SignMode::Winding),
            with(|k| k.ma = MaMethod::Feature { lambda: 3.0, growth: 0.125, noise: 0.0 }),
            with(|k| k.ma = MaMethod::Feature { lambda: 2.0, growth: 0.0, noise: 0.0 }),
            with(|k| k.ma = MaMethod::Feature { lambda: 2.0, growth: 0.125, noise: 0.3 }),
            with(|k| k.thinning = Thinning::Anchored),
            with(|k| k.shard_size = Some(128)),
        ];
        // `ma`, the rule's name, changes only with the rule's own fields:
        // the other shapes of the enums (a mesh file, the Laplacian rule)
        // are another base, checked the same way.
        every_field_changes_the_key(&base.cache_key(), &variants, &["medzone", "cache_format", "ma"]);
        let file = StageKey { input: InputKey::File { xxh3: "00112233aabbccdd".into() }, ma: MaMethod::Laplacian { threshold: -0.3 }, ..builtin_feature() };
        let with = |f: fn(&mut StageKey)| {
            let mut k = file.clone();
            f(&mut k);
            k.cache_key()
        };
        let variants = [with(|k| k.input = InputKey::File { xxh3: "00112233aabbccde".into() }), with(|k| k.ma = MaMethod::Laplacian { threshold: -0.2 })];
        let fixed = ["medzone", "cache_format", "voxel_size", "grid_min", "grid_max", "half_width", "sign", "ma", "thinning", "shard_size"];
        every_field_changes_the_key(&file.cache_key(), &variants, &fixed);
        assert_ne!(file.cache_key().hash(), base.cache_key().hash());
    }

    #[test]
    fn changing_any_zone_parameter_changes_the_key() {
        let base = ZoneKey {
            dfker: DfkerMode::Mixed { k: 2.0 },
            tau: 0.01,
            sigma_rule: SigmaRule::Exact,
            regularize: false,
            kernel_grid: false,
            codec: Codec::Blosc,
            half_float: false,
            gamma: 0.5,
        };
        let with = |f: fn(&mut ZoneKey)| {
            let mut k = base.clone();
            f(&mut k);
            k.cache_key()
        };
        let variants = [
            with(|k| k.dfker = DfkerMode::Mixed { k: 3.0 }),
            with(|k| k.tau = 0.02),
            with(|k| k.sigma_rule = SigmaRule::Thesis),
            with(|k| k.regularize = true),
            with(|k| k.kernel_grid = true),
            with(|k| k.codec = Codec::Zip),
            with(|k| k.half_float = true),
            with(|k| k.gamma = 0.5000000000000001),
        ];
        // `dfker`, the rule's name, changes only with its exponent: the
        // linear rule is checked on its own.
        every_field_changes_the_key(&base.cache_key(), &variants, &["dfker"]);
        let linear = ZoneKey { dfker: DfkerMode::Linear, ..base.clone() };
        assert_ne!(linear.cache_key().hash(), base.cache_key().hash());
        // A member's key holds what its config holds beyond the stage key.
        let cfg = ZoneConfig {
            ma: MaMethod::feature(2.0),
            thinning: Thinning::Full,
            dfker: base.dfker,
            tau: base.tau,
            sigma_rule: base.sigma_rule,
            regularize: base.regularize,
            kernel_grid: base.kernel_grid,
        };
        assert_eq!(ZoneKey::new(&cfg, Codec::Blosc, false, 0.5), base);
    }
}
