//! The rt-core process: fbc's hard loop over iceoryx2, and nothing else.
//!
//! - [`hard_loop`]: the process's loop — wait for the motor state, run the kernel's cycle, publish the command and
//!   the telemetry, take the newest plan — and the thread that receives and validates the plans.
//! - [`plan_intake`]: the triple buffer through which validated plans reach the loop.
//! - [`rt_alloc`]: the process's allocator (a lock-free block pool for iceoryx2's per-loan `Rc`).
//!
//! What it stands on, each a crate of its own under `rt-core/`: `fbc-contract` (the records and the plan),
//! `fbc-kernel` (one cycle), `fbc-process` (iceoryx2 services, the real-time set-up), `fbc-timing` (the state
//! watch, the lockstep gate) and `fbc-sync` (the lock-free primitives). Neither hal-sim nor the supervisor depends
//! on this crate.

pub mod hard_loop;
pub mod plan_intake;
pub mod rt_alloc;
