//! The hard-loop side of fbc: the shared-memory contract, the robot model, and the control kernel.
//!
//! - [`abi`]: the `#[repr(C)]` types that cross process boundaries (motor state, torque command, plan, telemetry)
//!   and the validation a plan must pass before the kernel may use it.
//! - [`model`]: the robot description — kinematics of N cylindrical-coordinate arms with twin-drive joints, and the
//!   transformation chain fT_r = fT_a aT_v vT_r of the paper (eqs. 7, 15–26). Used by the supervisor and the plant;
//!   never called from the cycle.
//! - [`kernel`]: one control cycle — disturbance and reaction-force observers, function laws, torque superposition
//!   (eq. 8). No allocation, no solver, no panic path.
//! - [`config`]: the `[robot]` section that role and plant files share, and TOML error positions.
//! - [`platform`]: what the machine must offer (the build targets x86-64-v3), and the real-time set-up, clock and
//!   signals of the process binaries.
//! - [`ipc`]: the iceoryx2 instance, the services and their QoS, clean-up after dead processes.
//! - [`rt_alloc`]: the hard-loop process's allocator (a lock-free block pool for iceoryx2's per-loan `Rc`).
//! - [`plan_intake`]: the triple buffer through which validated plans reach the hard loop.
//! - [`hard_loop`]: the rt-core process's loop: wait for the state, take the newest plan, run the cycle, publish;
//!   and the thread that receives and validates the plans.
//!
//! This crate depends on neither the plant nor the supervisor; both depend on it.

pub mod abi;
pub mod config;
pub mod hard_loop;
pub mod ipc;
pub mod kernel;
pub mod model;
pub mod plan_intake;
pub mod platform;
pub mod rt_alloc;
