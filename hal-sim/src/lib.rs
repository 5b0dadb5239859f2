//! The simulated hardware of fbc: what the drives would be.
//!
//! - [`plant`]: the machine (docs/control.md §3–4) — motors with Coulomb, Stribeck and viscous friction; twin-drive joints;
//!   link dynamics with configuration-dependent inertia, Coriolis and gravity; the cylinder as a rigid body that
//!   translates and tilts; spring-damper tip contacts with Coulomb friction; the operator's force on a tip.
//! - [`chain`]: a serial chain from URDF as a plant (docs/robots.md): direct-drive joints, the tip against walls.
//! - [`operator`]: the operator's pushes on the tips, shared by the scenario runner and hal-sim.
//! - [`hardware`]: the plant as hardware — the hal-sim process's absolute-time clock, deadline accounting, safe
//!   stop and control service over iceoryx2.
//! - [`world`]: the plant of a plant file, either kind, as the runners drive it.
//! - [`params`]: the plant file (TOML, defaults compiled in, unknown keys refused).
//! - [`rotor`]: bare rotors, J ω̇ = τ − τ_dis per motor, exact under a zero-order hold — the nominal plant of
//!   docs/control.md §6.2 on which the DOB must decouple the functions to machine precision.

pub mod chain;
pub mod hardware;
mod lanes;
pub mod operator;
pub mod params;
pub mod plant;
pub mod rotor;
pub mod world;
