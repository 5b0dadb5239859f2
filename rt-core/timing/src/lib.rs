//! The runtime's decisions, as plain state machines driven by a clock value that the caller passes in.
//!
//! None of these types reads a clock, sleeps, allocates in steady state or does I/O: the processes (hal-sim,
//! rt-core, the supervisor daemon) and the in-process runner feed them the time they run on — the wall clock in
//! real time, the simulated clock in lockstep and in process — and act on the verdicts. So every transition can
//! be unit-tested on a fake clock, and every mode takes the same decisions.
//!
//! - [`schedule`]: when a timed event acts (the mid-period rule), timelines of such events, the soft loop's cadence.
//! - [`deadline`]: the fault contract of the drives — a fresh command, a held torque, the safe stop, the resume.
//! - [`grid`]: hal-sim's realtime clock — absolute deadlines, the simulator's own stalls told apart from the
//!   controller's misses, and how long to wait for a command to step the plant ahead.
//! - [`state_watch`]: rt-core's view of the state stream — new, skipped, silent, restarted, re-primed.
//! - [`lockstep`]: the lockstep protocol — which ticks wait for whom.
//!
//! Times are in nanoseconds (`u64`) where they come from a clock, and in seconds (`f64`) where they are simulated
//! times given by a user (a scenario's event times).

pub mod deadline;
pub mod grid;
pub mod lockstep;
pub mod schedule;
pub mod state_watch;

pub use deadline::{DeadlineMonitor, Drives, FaultContract, StopAfter, Verdict};
pub use grid::{GridCounts, StepAhead, Wake, WallGrid};
pub use lockstep::{Pace, Patience, RecorderWindow, WordGate};
pub use schedule::{PlanCadence, Timeline, due_tick, is_due};
pub use state_watch::{Arrival, StateWatch};

/// A control period in nanoseconds, from a rate in hertz (rounded to the nanosecond).
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}
