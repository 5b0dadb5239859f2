//! Identification of the controller's nominal model from the machine (docs/calibration.md).
//!
//! An excitation run with the hand empty is recorded cycle by cycle ([`recording`]); the fit ([`fit`]) explains
//! the disturbance observers' own estimates by the motors' inertia, Coulomb and viscous friction and the arms'
//! masses ([`model`]), says what the excitation could not separate, and the result is written back into a role
//! file ([`role_file`]) and drawn ([`figure`]).
//!
//! Nothing here runs in the hard loop, and nothing depends on the supervisor: the supervisor and the launcher
//! build the [`model::NominalModel`] from their role and call in.

pub mod figure;
pub mod fit;
pub mod model;
pub mod recording;
pub mod role_file;

pub use fit::{FitSettings, Identification, Status, identify};
pub use model::{NominalModel, Parameter};

/// Why an identification could not be made. One line, naming the file where there is one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("{origin}: {reason}")]
    Io { origin: String, reason: String },
    #[error("{origin}: {problem}")]
    Recording { origin: String, problem: String },
    #[error("{0}")]
    Mismatch(String),
    #[error(
        "the recording gives {rows} rows and the fit needs at least {needed}: record a longer excitation"
    )]
    TooShort { rows: usize, needed: usize },
    #[error("{0}")]
    Numerics(String),
    #[error("{0}")]
    RoleFile(String),
}
