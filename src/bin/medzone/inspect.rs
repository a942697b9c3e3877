//! `medzone inspect` and `medzone topology`: what a VDB file holds, and
//! the Betti numbers of one of its grids.

use std::path::Path;

use anyhow::{bail, Context, Result};

use medzone::topology;
use medzone::vdb::{self, GridClass, MetaValue};
use medzone::voxelset::VoxelSet;

/// A metadata value as text, as `vdb_print -m` shows it.
fn meta_text(v: &MetaValue) -> String {
    match v {
        MetaValue::String(s) => s.clone(),
        MetaValue::Bool(b) => b.to_string(),
        MetaValue::Int32(i) => i.to_string(),
        MetaValue::Int64(i) => i.to_string(),
        MetaValue::Float(f) => f.to_string(),
        MetaValue::Double(d) => d.to_string(),
        MetaValue::Vec3i(a) => format!("{a:?}"),
        MetaValue::Vec3s(a) => format!("{a:?}"),
        MetaValue::Vec3d(a) => format!("{a:?}"),
        MetaValue::Other { bytes, .. } => format!("<{} bytes>", bytes.len()),
    }
}

pub(crate) fn inspect(file: &Path) -> Result<()> {
    let f = vdb::read_file(file).with_context(|| format!("reading {}", file.display()))?;
    println!("{}: VDB file format {}, library {}.{}, {} grid(s)", file.display(), f.file_version, f.library_version.0, f.library_version.1, f.grids.len());
    for (k, v) in &f.metadata {
        println!("  file metadata {k} ({}) = {}", v.type_name(), meta_text(v));
    }
    for g in &f.grids {
        let i = &g.info;
        let class = i.class.map_or("(none)", |c| c.as_str());
        println!("grid {:?}: {} class {}, {} map, voxel size {:?}", i.name, i.type_name, class, i.transform.map, i.transform.scale);
        match &g.tree {
            None => println!("  tree: value type not decoded"),
            Some(t) => {
                println!("  background {}, {} leaves, {} active voxels", t.background, t.leaf_count(), t.active_voxel_count());
                match (t.active_bbox(), t.active_value_range()) {
                    (Some((lo, hi)), Some((vmin, vmax))) => {
                        let w = |c: [i32; 3]| {
                            let s = i.transform.scale;
                            let o = i.transform.translation;
                            [c[0] as f64 * s[0] + o[0], c[1] as f64 * s[1] + o[1], c[2] as f64 * s[2] + o[2]]
                        };
                        println!("  index bbox {lo:?} .. {hi:?}, world bbox {:?} .. {:?}", w(lo), w(hi));
                        println!("  active values {vmin} .. {vmax}");
                    }
                    _ => println!("  no active values"),
                }
            }
        }
        for (k, v) in &i.metadata {
            println!("  {k} ({}) = {}", v.type_name(), meta_text(v));
        }
    }
    Ok(())
}

pub(crate) fn topology(file: &Path, grid: &str) -> Result<()> {
    let f = vdb::read_file(file).with_context(|| format!("reading {}", file.display()))?;
    let names: Vec<&str> = f.grids.iter().map(|g| g.info.name.as_str()).collect();
    let Some(g) = f.grids.iter().find(|g| g.info.name == grid) else {
        bail!("{}: no grid named {grid:?} (grids: {})", file.display(), names.join(", "));
    };
    let Some(tree) = &g.tree else {
        bail!("{}: grid {grid:?} has a value type medzone does not decode ({})", file.display(), g.info.type_name);
    };
    let limit = topology_block_limit();
    let (set, what) = if g.info.class == Some(GridClass::LevelSet) {
        (VoxelSet::inside_of_checked(tree, limit), "inside voxels")
    } else {
        (VoxelSet::active_of_checked(tree, limit), "active voxels")
    };
    let set = set.map_err(|e| anyhow::anyhow!("{}: grid {grid:?}: {e}", file.display()))?;
    let b = topology::betti(&set);
    println!("{grid}: {} {what}; Betti b0 = {} (components), b1 = {} (tunnels), b2 = {} (cavities)", set.len(), b.b0, b.b1, b.b2);
    println!("(26-connectivity for the set, 6-connectivity for its complement)");
    Ok(())
}

/// The most 8³ blocks the box of a set may hold for `topology`: its
/// cavity pass keeps about 16 bytes per block of the box, so as many as
/// the memory budget allows, and never more than its 32-bit indices reach.
fn topology_block_limit() -> u64 {
    let indexable = u64::from(u32::MAX / 2 - 1);
    medzone::memory::limit().map_or(indexable, |bytes| (bytes / 16).min(indexable))
}
