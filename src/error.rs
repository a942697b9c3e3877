//! The library's error type: one variant per stage, each carrying the
//! stage's own specific error, plus the errors of a whole run
//! ([`crate::pipeline`]): parameters out of range, and a step of the run
//! that failed, named with its cause.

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
    /// A run's parameters are out of range, or its input leaves nothing to
    /// compute (a solid with no voxel inside); the message says which.
    #[error("{0}")]
    Invalid(String),
    /// A step of a run failed: what it was doing (`writing out.vdb`), with
    /// the cause as the error's source.
    #[error("{what}")]
    Step {
        /// What the run was doing.
        what: String,
        /// Why it failed.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// Any other failure, as its own error.
    #[error(transparent)]
    Other(Box<dyn std::error::Error + Send + Sync + 'static>),
}

/// Shorthand for results of medzone operations.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Names the step a fallible call belongs to ([`Error::Step`]).
pub(crate) trait StepContext<T> {
    /// The error, if any, as [`Error::Step`] with `what()` as its message.
    fn step(self, what: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: std::error::Error + Send + Sync + 'static> StepContext<T> for std::result::Result<T, E> {
    fn step(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| Error::Step { what: what(), source: Box::new(e) })
    }
}
