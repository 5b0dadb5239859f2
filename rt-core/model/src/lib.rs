//! The robot description: N three-DOF arms around a common centre, each joint a twin drive.
//!
//! Coordinate spaces, from the motors outwards (paper Fig. 1, Fig. 7):
//! - **real motors** x_r ∈ R^M, M = 6N: arm i owns motors 6i..6i+6, joint k of an arm its motors 2k and 2k+1;
//! - **virtual motors** x_v (eqs. 23–26): per arm the three sums s_k = θ_2k + θ_2k+1 then the three differences
//!   d_k = θ_2k − θ_2k+1; the joint angle is q_k = d_k / (2 n_gear);
//! - **arm coordinates** x_a (eqs. 19–22): per arm the three sums, then the tip (d, θ, z) in cylindrical
//!   coordinates about the common centre;
//! - **function coordinates** x_f = fT_a x_a (eq. 1), defined by the role.
//!
//! Matrices here are `nalgebra` types: this crate runs in the supervisor and the plant, at plan rate, never in the
//! kernel's cycle. [`config`] is the `[robot]` section that role and plant files share. [`urdf`] is a serial chain
//! from a URDF file, for a robot that is not the paper's arm.

mod arm;
pub mod config;
mod dynamics;
pub mod machine;
mod robot;
mod transforms;
pub mod urdf;

pub use arm::{Arm, Facing, Pose, TipCoordinates};
pub use dynamics::{ArmDynamics, LinkMasses};
pub use machine::{Axis, Machine};
pub use robot::{ArmName, Robot, RobotError};
pub use transforms::{
    ARM_COORDINATES, ArmAxis, arm_coordinate_index, arm_to_motor_transform, arm_transform,
    cooperative_jacobian, function_permutation, paper_function_matrix, times_block_diagonal,
    twin_drive_transform,
};
