//! The soft loop of fbc: everything that needs judgement or a solver, so that the hard loop only multiplies.
//!
//! - [`role`]: system roles from TOML — the functions of each step with their coordinates, laws, gains and
//!   priorities (paper §II–III, Table I/II); dependent functions refused at load time.
//! - [`coordinate`]: the function-coordinate expressions role files use.
//! - [`plan`]: plan building — exact kinematics at the linearisation point, fT_r (eq. 7), its pseudo-inverse by
//!   SVD, K = M_n fT_r⁺ (eq. 8), the force map (eq. 4), the rank/condition certificate (condition (9)).
//! - [`limit`]: performance-limit variables, their values and function modes t_PL (eqs. 10–13).
//! - [`exceptions`]: function-mode substitution — the paper's rule, the rank-safe rule, Sherman–Morrison (docs/control.md §5).
//! - [`soft_loop`]: the active step, bumpless step switching, and the plan refreshed every soft-loop period.
//! - [`daemon`]: `supervisor run` — the soft loop over iceoryx2: plans published every period, the CLI served.
//! - [`linalg`]: faer's SVD behind a small interface.
//! - [`excitation`]: the identification's excitation — the role's first step on position laws, its references
//!   moved through poses and speeds, inside the role's limits.
//! - [`calibration`]: an excitation's recording fitted (fbc-identify) and the calibrated role written.

pub mod calibration;
pub mod coordinate;
pub mod daemon;
pub mod exceptions;
pub mod excitation;
pub mod layers;
pub mod limit;
pub mod linalg;
pub mod plan;
pub mod role;
pub mod soft_loop;

pub use plan::{PlanBuildError, PlanBuilder, PlanReport, References};
pub use role::{Function, Role, RoleError, Step};
