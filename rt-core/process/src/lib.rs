//! What every fbc process shares beside the contract.
//!
//! - [`ipc`]: the iceoryx2 instance (an isolation domain), every service with its QoS, the clean-up of what dead
//!   processes left behind, and the CLIs' request-response calls.
//! - [`platform`]: what the machine must offer (the build targets x86-64-v3), and the real-time set-up, clock,
//!   signals and logging of the process binaries.
//! - [`procinfo`]: everything read from `/proc`, in one place.

pub mod ipc;
pub mod platform;
pub mod procinfo;
pub mod wake;
