//! The library's error type: one variant per stage, each carrying the
//! stage's own specific error.

use crate::builtin::BuiltinError;
use crate::mesh::MeshError;
use crate::vdb::VdbError;

/// Any failure of a medzone operation.
#[derive(thiserror::Error, Debug)]
pub enum Error {
    /// Reading or validating a mesh failed.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// An unknown builtin or a bad builtin parameter.
    #[error(transparent)]
    Builtin(#[from] BuiltinError),
    /// Writing or reading a VDB file failed.
    #[error(transparent)]
    Vdb(#[from] VdbError),
}

/// Shorthand for results of medzone operations.
pub type Result<T, E = Error> = std::result::Result<T, E>;
