//! The simulated hardware of fbc: what the drives would be.
//!
//! - [`rotor`]: the motors' rotors, J ω̇ = τ − τ_dis per motor, integrated exactly under a torque held over the
//!   sample interval (a zero-order hold, as a drive applies a command). With J = J_n and no disturbance this is the
//!   nominal plant of SPEC §6.2, on which the DOB must decouple the functions to machine precision.

pub mod rotor;
