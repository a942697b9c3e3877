//! medzone: medial axis and medial zones of 3-D solids on sparse voxel grids.
//!
//! A whole family run, as `medzone run` makes it (stage cache, scratch
//! files, VDB outputs, report), is one call: [`pipeline::run_family`];
//! the stages are in [`pipeline`] one by one.
pub mod builtin;
pub mod cache;
pub mod cluster;
pub mod distance;
pub mod error;
pub mod geom;
pub mod infile;
pub mod input;
pub mod lattice;
pub mod medial;
pub mod memory;
pub mod mesh;
pub mod output;
pub mod pipeline;
pub mod preview;
pub mod progress;
pub mod reference;
pub mod repair;
pub mod spatial;
pub mod store;
#[cfg(test)]
mod test_util;
pub mod testmesh;
pub mod thinning;
pub mod tiles;
pub mod topology;
pub mod tree;
pub mod vdb;
pub mod volume_to_mesh;
pub mod voxelset;
pub mod zone;
