//! The shared-memory contract: every type that crosses a process boundary, and nothing else.
//!
//! All types are `#[repr(C)]`, fixed-size and `ZeroCopySend`, so iceoryx2 can place them in shared memory and the
//! receiver reads them in place. The motor count `M` is a const parameter: shapes are part of the type, a
//! subscriber of `Plan<18>` cannot open a service of `Plan<72>` (iceoryx2 checks type name, size and alignment),
//! and the kernel's loops have compile-time bounds. Matrices are stored column-major (`cols[j][i]` is element
//! (i, j)) because the kernel's axpy mat-vec reads them that way fastest (docs/design.md, "Numerics").
//!
//! There is no padding but that of [`Column`]s (at M = 18, 16 bytes after each one), the end of a [`Plan`] for an
//! odd number of arms, and the end of a [`Telemetry`] record: every struct is built of 8-byte fields, of columns,
//! or of `[u32; M]` arrays with `M = 6N` even. The checksum hashes each field's values explicitly, so it never
//! reads padding.
//!
//! The records the cycle reads and writes in place ([`MotorState`], [`TorqueCommand`], [`Telemetry`]) keep their
//! per-motor arrays in [`Column`]s after a header of a multiple of 32 bytes, so that none of the kernel's 256-bit
//! loads and stores of them crosses a cache line. iceoryx2 places a payload as its type's alignment asks: with
//! plain `[f64; M]` arrays (ABI 8, 8-byte-aligned records) its pool gave `Telemetry<18>::x_f` at 8, 24, 40 and 56
//! mod 64 in turn. With the records placed that way in `kernel_ratio`, 30 alternated pairs of runs at M = 18, the
//! cycle took a median of 4.59 bare mat-vecs with these records against 4.69 with ABI 8's, lower in 26 pairs; in
//! the 11 pairs on a quiet host, 4.56–4.62 against 4.66–4.93, and 0.979 of the time (median of the pairs).
//!
//! A [`Plan`] is 32-byte aligned, every f64 array in it starts on a 16-byte boundary (two fields exist only for
//! that: [`FunctionTable::reserved`] and [`Layers::reserved`], both zero), and every matrix column on a 32-byte
//! one. With the matrices 8 bytes off, as they were, a bare 18×18 mat-vec took 1.18× as long and the whole cycle
//! 1.05× (one interleaved run, the same plan placed 8 bytes over): more of the kernel's 32-byte loads crossed a
//! cache line.

mod layers;

pub use layers::{
    ARM_BLOCK, BlockColumn, Layers, MAX_CORRECTIONS, SPARSE_PER_ROW, Sparse, blocks_times,
};

use bytemuck::Zeroable;
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use xxhash_rust::xxh3::Xxh3;

/// Version of this contract; a plan from a build with another layout is refused.
pub const ABI_VERSION: u32 = 11;

/// [`PlanHeader::form`]: the dense form, T, K and F as M×M matrices.
pub const PLAN_DENSE: u32 = 0;
/// [`PlanHeader::form`]: the factored form, the paper's layers ([`Layers`], docs/plans.md).
pub const PLAN_FACTORED: u32 = 1;
/// [`PlanHeader::certificate`]: the certificate's singular values are T's own (an SVD of T).
pub const CERTIFICATE_EXACT: u32 = 0;
/// [`PlanHeader::certificate`]: σ_max is an upper bound, σ_min a lower bound and the condition an upper bound
/// (from the layers' singular values, or from norms after an update); rank M holds because σ_min's bound is
/// positive.
pub const CERTIFICATE_BOUND: u32 = 1;

/// Status bit in [`TorqueCommand::status`] and [`Telemetry::status`]: the cycle saw a non-finite motor state and
/// commanded zero torque without touching the observers.
pub const STATUS_SAFE_OUTPUT: u64 = 1 << 0;
/// Status bit: at least one torque was clipped to its limit in this cycle.
pub const STATUS_SATURATED: u64 = 1 << 1;
/// Status bit: the disturbance observer's estimate was not fed back (ablation, `dob_gain` = 0).
pub const STATUS_DOB_OFF: u64 = 1 << 2;

/// M values, 32-byte aligned: a column of a [`ColMajor`] matrix, or one of the records' and the observers' per-motor
/// arrays (see the module's doc). Each of the kernel's 256-bit loads and stores of it stays within one cache line.
/// At M = 18 that pads it from 144 to 160 bytes. Nothing reads the padding, and the checksum and validation go
/// through the M values.
///
/// Against plain `[f64; 18]` columns, as in plan ABI 7 (every second column 16 bytes off a 32-byte boundary), a
/// bare 18×18 mat-vec takes 0.84–0.85 of its time (`kernel_ratio` on a quiet host; up to 0.96 loaded) and the whole
/// cycle 0.92–0.97 (A/B in one process, each kernel in each slot, five of six rounds; the sixth read 1.04), with
/// the same bits.
#[repr(C)]
#[repr(align(32))]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Zeroable)]
pub struct Column<const M: usize>(pub [f64; M]);

impl<const M: usize> std::ops::Deref for Column<M> {
    type Target = [f64; M];
    #[inline(always)]
    fn deref(&self) -> &[f64; M] {
        &self.0
    }
}

impl<const M: usize> std::ops::DerefMut for Column<M> {
    #[inline(always)]
    fn deref_mut(&mut self) -> &mut [f64; M] {
        &mut self.0
    }
}

impl<const M: usize> std::borrow::Borrow<[f64; M]> for Column<M> {
    #[inline(always)]
    fn borrow(&self) -> &[f64; M] {
        &self.0
    }
}

impl<const M: usize> IntoIterator for Column<M> {
    type Item = f64;
    type IntoIter = std::array::IntoIter<f64, M>;
    #[inline(always)]
    fn into_iter(self) -> Self::IntoIter {
        self.0.into_iter()
    }
}

impl<'a, const M: usize> IntoIterator for &'a Column<M> {
    type Item = &'a f64;
    type IntoIter = std::slice::Iter<'a, f64>;
    #[inline(always)]
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

/// A column-major M×M matrix.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct ColMajor<const M: usize> {
    /// `cols[j]` is column j.
    pub cols: [Column<M>; M],
}

impl<const M: usize> ColMajor<M> {
    /// Element (i, j).
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.cols[j][i]
    }

    /// Sets element (i, j).
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        self.cols[j][i] = v;
    }

    /// All elements, column after column: element (i, j) is the (j M + i)-th.
    pub fn values(&self) -> impl Iterator<Item = f64> + '_ {
        self.cols.iter().flat_map(|c| c.0.iter().copied())
    }

    /// Fills the matrix from `f(i, j)`.
    pub fn fill_with(&mut self, mut f: impl FnMut(usize, usize) -> f64) {
        for (j, col) in self.cols.iter_mut().enumerate() {
            for (i, v) in col.iter_mut().enumerate() {
                *v = f(i, j);
            }
        }
    }
}

/// The drives' state at one tick, published by the hardware (hal-sim) and read by rt-core and the supervisor.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct MotorState<const M: usize> {
    /// Tick counter of the hardware clock.
    pub tick: u64,
    /// CLOCK_MONOTONIC time at which the state was sampled \[ns\]: the tick's instant on the hardware clock's grid
    /// (`tick` periods after the grid's origin), not the time it was published.
    pub stamp_ns: u64,
    /// [`DRIVES_ON`], or why the drives do not apply rt-core's commands: [`DRIVES_BRAKED`] before the first
    /// command, [`DRIVES_SAFE_STOP`]. While they do not, rt-core keeps its observers primed from the measured
    /// state: a DOB that took its commands for applied would read the missing torque as a disturbance, wind up
    /// to the torque limit, and kick the robot when the drives resume. In the safe stop the supervisor also
    /// holds its references where the robot is, so that the resume starts from there.
    pub drives_off: u64,
    /// Zero: makes the header 32 bytes.
    pub reserved: u64,
    /// Real motor angles x_r \[rad\].
    pub theta: Column<M>,
    /// Real motor speeds ẋ_r [rad/s].
    pub omega: Column<M>,
}

impl<const M: usize> MotorState<M> {
    /// All zeros.
    pub const fn zeroed() -> Self {
        MotorState {
            tick: 0,
            stamp_ns: 0,
            drives_off: 0,
            reserved: 0,
            theta: Column([0.0; M]),
            omega: Column([0.0; M]),
        }
    }
}

/// [`MotorState::drives_off`]: the drives apply the commands.
pub const DRIVES_ON: u64 = 0;
/// [`MotorState::drives_off`]: brakes on until the first command.
pub const DRIVES_BRAKED: u64 = 1;
/// [`MotorState::drives_off`]: the safe stop after too many deadline misses (zero torque and damping).
pub const DRIVES_SAFE_STOP: u64 = 2;

/// Motor torques for one tick, published by rt-core and applied by the hardware at the next tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct TorqueCommand<const M: usize> {
    /// The tick of the state this command answers.
    pub tick: u64,
    /// Version of the plan that produced it.
    pub plan_version: u64,
    /// `STATUS_*` bits.
    pub status: u64,
    /// When the sender issued its send \[ns, `CLOCK_MONOTONIC`\], read just before it as hal-sim stamps its
    /// state; 0 if the sender does not say. A drive samples the command at its deadline, so what counts is whether
    /// the command was out by then, not when a simulator sharing the sender's CPU got to look (docs/faults.md).
    pub sent_ns: u64,
    /// Reference torque per real motor [N·m], already saturated.
    pub tau: Column<M>,
}

impl<const M: usize> TorqueCommand<M> {
    /// All zeros: no torque.
    pub const fn zeroed() -> Self {
        TorqueCommand {
            tick: 0,
            plan_version: 0,
            status: 0,
            sent_ns: 0,
            tau: Column([0.0; M]),
        }
    }
}

/// Everything one cycle computed, for recording, plotting and the supervisor's force latches.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Telemetry<const M: usize> {
    /// The tick of the state the cycle used.
    pub tick: u64,
    /// Version of the plan the cycle used.
    pub plan_version: u64,
    /// `STATUS_*` bits.
    pub status: u64,
    /// Time stamp of the state [ns, CLOCK_MONOTONIC].
    pub state_stamp_ns: u64,
    /// When the command was published [ns, CLOCK_MONOTONIC]; 0 in the in-process runner.
    pub command_stamp_ns: u64,
    /// Time the cycle's arithmetic took \[ns\]; 0 where not measured.
    pub compute_ns: u64,
    /// When rt-core saw the state [ns, CLOCK_MONOTONIC]; 0 in the in-process runner.
    pub received_ns: u64,
    /// Role step of the plan the cycle used.
    pub step: u64,
    /// Plans refused by validation since rt-core started.
    pub plans_refused: u64,
    /// Heap allocations the hard-loop thread made since its first cycle (0 is the contract).
    pub heap_allocs: u64,
    /// rt-core's count of the cycles before this one: consecutive records differ by 1, so an observer can tell a
    /// record it lost (a gap here) from a state rt-core never answered (a gap in `tick` only). 0 in the
    /// in-process runner.
    pub cycle: u64,
    /// How long the loop spent, after the previous cycle's command was out, taking in the newest plan \[ns\]: the
    /// exchange in the plan buffer, the validation being the plan-intake thread's; 0 when none came. This is the
    /// only time a plan costs the hard loop.
    pub intake_ns: u64,
    /// Bit l set: the role's limit l was substituted in the plan the cycle used (the plan header's mask).
    pub active_limits: u64,
    /// Zero: makes the header 128 bytes, so that the arrays start on 32-byte boundaries.
    pub reserved: [u64; 3],
    /// Function positions x_f = x_f0 + T(θ − θ0).
    pub x_f: Column<M>,
    /// Function velocities ẋ_f = T ω (eq. 5).
    pub v_f: Column<M>,
    /// Function forces f_f from the RFOB through the plan's force map (eq. 4).
    pub f_f: Column<M>,
    /// Function accelerations u_f from the laws.
    pub u_f: Column<M>,
    /// Commanded torques τ.
    pub tau: Column<M>,
    /// Disturbance estimates τ̂_dis.
    pub tau_dis: Column<M>,
    /// Reaction-torque estimates τ̂_reac.
    pub tau_reac: Column<M>,
    /// Per row, the plan's [`FunctionTable::limit`]: 0 for a task function, l + 1 for the role's limit l. With
    /// the rows' laws this is what a supervisor that takes over a running rt-core needs to rebuild the plan in
    /// force: which rows the limits displaced, and (from u_f, x_f, ẋ_f, f_f) every task law's constant term.
    pub row_limit: [u32; M],
}

impl<const M: usize> Telemetry<M> {
    /// All zeros.
    pub const fn zeroed() -> Self {
        Telemetry {
            tick: 0,
            plan_version: 0,
            status: 0,
            state_stamp_ns: 0,
            command_stamp_ns: 0,
            compute_ns: 0,
            received_ns: 0,
            step: 0,
            plans_refused: 0,
            heap_allocs: 0,
            cycle: 0,
            intake_ns: 0,
            active_limits: 0,
            reserved: [0; 3],
            x_f: Column([0.0; M]),
            v_f: Column([0.0; M]),
            f_f: Column([0.0; M]),
            u_f: Column([0.0; M]),
            tau: Column([0.0; M]),
            tau_dis: Column([0.0; M]),
            tau_reac: Column([0.0; M]),
            row_limit: [0; M],
        }
    }
}

/// [`HalStatus::mode`]: brakes on, the plant frozen at tick 0 until the first command answers it.
pub const HAL_WAITING: u64 = 0;
/// [`HalStatus::mode`]: commands arrive and are applied.
pub const HAL_RUNNING: u64 = 1;
/// [`HalStatus::mode`]: too many consecutive misses; zero torque and damping until told to resume.
pub const HAL_SAFE_STOP: u64 = 2;

/// [`HalStatus::clock`]: hal-sim keeps absolute wall-clock deadlines, as a drive's sampling clock does.
pub const CLOCK_REALTIME: u64 = 0;
/// [`HalStatus::clock`]: hal-sim steps only when the command answering its last state has arrived (PX4 SITL's
/// lockstep); nothing can miss.
pub const CLOCK_LOCKSTEP: u64 = 1;

/// The supervisor's word to rt-core in lockstep (`fbc_timing::lockstep`): from tick `tick` on, the plan in force is
/// `plan_version`, and the supervisor acts next at `next_tick`. rt-core waits for it at those ticks only.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct LockstepWord {
    pub tick: u64,
    pub plan_version: u64,
    pub next_tick: u64,
    /// Zero.
    pub reserved: u64,
}

/// A recorder's progress in lockstep: it has read every tick before `read_up_to`, and hal-sim stays within a
/// window of that (`fbc_timing::RecorderWindow`), so the recorder's buffers never drop a sample. hal-sim publishes
/// no state after `last_tick`: a run of N ticks computes ticks 0 to N − 1 and nothing more, as the in-process
/// runner does, so that the supervisor's counters at the end are the run's.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct RecorderMark {
    pub read_up_to: u64,
    pub last_tick: u64,
}

/// What the simulated hardware did at one tick: its timing, its deadline accounting and the plant's ground truth.
/// Published every tick next to [`MotorState`], for the launcher's recording, the supervisor and rt-jitter.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct HalStatus<const M: usize> {
    pub tick: u64,
    /// Absolute deadline of this tick [ns, CLOCK_MONOTONIC].
    pub deadline_ns: u64,
    /// When the clock thread actually woke \[ns\]; `wake_ns − deadline_ns` is the wake-up lateness.
    pub wake_ns: u64,
    /// When the motor state of this tick was published \[ns\].
    pub stamp_ns: u64,
    /// `HAL_WAITING`, `HAL_RUNNING` or `HAL_SAFE_STOP`.
    pub mode: u64,
    /// Ticks whose command was missing or late, since start.
    pub misses: u64,
    /// Current run of consecutive misses.
    pub consecutive_misses: u64,
    /// Safe stops entered since start.
    pub safe_stops: u64,
    /// Tick of the state the applied command answered (`tick − 1` when on time).
    pub command_tick: u64,
    /// 1 while the object is in the hand or the grasp.
    pub object_present: u64,
    /// Simulated time of this tick, `tick · T_s` \[s\].
    pub time_s: f64,
    /// The simulator's own stalls since start (hal-sim woke more than half a period late, or a tick overran a
    /// period): the simulated world stood still for each; they are not deadline misses.
    pub stalls: u64,
    /// Their total length \[ns\].
    pub stalled_ns: u64,
    /// Times hal-sim held its clock for the controller since start: the command was not there at the deadline,
    /// and the controller had had less than half a period (hal-sim published the state late, its own plant step
    /// taking the rest, or woke late); the world waited for the answer. Not misses and not stalls.
    pub holds: u64,
    /// How long the world waited for the controller in all \[ns\].
    pub held_ns: u64,
    /// The fault contract: the time without a fresh command that stops the drives \[ns\].
    pub stop_after_ns: u64,
    /// [`CLOCK_REALTIME`] or [`CLOCK_LOCKSTEP`].
    pub clock: u64,
    pub theta: [f64; M],
    pub omega: [f64; M],
    /// Torque the drives applied over the last period [N·m].
    pub tau_applied: [f64; M],
    /// The plant's normal contact force per tip (entries past the arm count are zero) \[N\].
    pub normal: [f64; M],
    /// Robots from URDF: the operator's force on robot i's tip, x, y, z at entries 3i..3i+3, in the world \[N\]
    /// (zero for the paper's arms).
    pub tip_operator: [f64; M],
    /// Robots from URDF: the walls' force on robot i's tip, as `tip_operator` \[N\].
    pub tip_contact: [f64; M],
}

impl<const M: usize> HalStatus<M> {
    /// All zeros.
    pub const fn zeroed() -> Self {
        HalStatus {
            tick: 0,
            deadline_ns: 0,
            wake_ns: 0,
            stamp_ns: 0,
            mode: HAL_WAITING,
            misses: 0,
            consecutive_misses: 0,
            safe_stops: 0,
            command_tick: 0,
            object_present: 0,
            time_s: 0.0,
            stalls: 0,
            stalled_ns: 0,
            holds: 0,
            held_ns: 0,
            stop_after_ns: 0,
            clock: CLOCK_REALTIME,
            theta: [0.0; M],
            omega: [0.0; M],
            tau_applied: [0.0; M],
            normal: [0.0; M],
            tip_operator: [0.0; M],
            tip_contact: [0.0; M],
        }
    }
}

/// [`HalRequest::op`]: schedule an operator push.
pub const HAL_OP_PUSH: u64 = 1;
/// [`HalRequest::op`]: insert the object.
pub const HAL_OP_INSERT: u64 = 2;
/// [`HalRequest::op`]: leave the safe stop.
pub const HAL_OP_RESUME: u64 = 3;
/// [`HalRequest::op`]: stop the process.
pub const HAL_OP_SHUTDOWN: u64 = 4;
/// [`HalRequest::op`]: drop every scheduled or active push.
pub const HAL_OP_CLEAR_PUSHES: u64 = 5;
/// [`HalRequest::op`]: report the status as JSON.
pub const HAL_OP_STATUS: u64 = 6;
/// [`HalRequest::op`]: a sensor fault. For `duration_s` the published state carries `value` in place of one
/// motor's measurement (`motor`; `signal` 0 for the angle, 1 for the speed), as a failing encoder would; the plant
/// itself, and the ground truth in `hal/status`, are unaffected.
pub const HAL_OP_SENSOR_FAULT: u64 = 7;
/// [`HalRequest::op`]: one point of a hand's path on a URDF robot's tip (robot `arm`): at `at_s` the hand is at
/// `position` (an offset from the tip's start \[m\]), on a spring of `stiffness` \[N/m\] and `damping` \[N·s/m\].
/// Points of one hand come in time order; a point for another stiffness or damping starts another hand.
pub const HAL_OP_HAND: u64 = 8;
/// [`HalRequest::op`]: a wall for the URDF robots' tips: through `position` \[m\], its outward normal `direction`,
/// `stiffness` \[N/m\] and `damping` \[N·s/m\]; for robot `arm` only, or every robot's when `arm` is `u64::MAX`.
pub const HAL_OP_WALL: u64 = 9;
/// [`HalRequest::signal`]: the motor angle θ.
pub const SIGNAL_ANGLE: u64 = 0;
/// [`HalRequest::signal`]: the motor speed ω.
pub const SIGNAL_SPEED: u64 = 1;

/// A request to hal-sim's control service (`hal/control`).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct HalRequest {
    /// `HAL_OP_*`.
    pub op: u64,
    /// Arm index for a push.
    pub arm: u64,
    /// 1: `at_s` is an absolute simulated time; 0: as soon as received.
    pub scheduled: u64,
    /// Push profile: 0 raised cosine, 1 constant.
    pub profile: u64,
    /// Simulated time at which the push or insertion takes effect \[s\].
    pub at_s: f64,
    /// Push duration \[s\].
    pub duration_s: f64,
    /// Push peak force \[N\].
    pub peak: f64,
    /// Push direction in the arm's (r, θ, z) frame (normalised by hal-sim).
    pub direction: [f64; 3],
    /// Time over which the hand releases the inserted object \[s\].
    pub release_s: f64,
    /// Motor index for a sensor fault.
    pub motor: u64,
    /// `SIGNAL_*`: which measurement a sensor fault corrupts.
    pub signal: u64,
    /// The value a sensor fault publishes (NaN and ±∞ included).
    pub value: f64,
    /// A hand's point: its offset from the tip's start \[m\].
    pub position: [f64; 3],
    /// A hand's spring \[N/m\] and damping \[N·s/m\].
    pub stiffness: f64,
    pub damping: f64,
}

impl HalRequest {
    /// A request for `op` with every other field zero; set the ones `op` reads with struct-update syntax.
    pub const fn new(op: u64) -> HalRequest {
        HalRequest {
            op,
            arm: 0,
            scheduled: 0,
            profile: 0,
            at_s: 0.0,
            duration_s: 0.0,
            peak: 0.0,
            direction: [0.0; 3],
            release_s: 0.0,
            motor: 0,
            signal: 0,
            value: 0.0,
            position: [0.0; 3],
            stiffness: 0.0,
            damping: 0.0,
        }
    }
}

/// [`CliRequest::op`]: switch to `step`.
pub const CLI_OP_STEP: u64 = 1;
/// [`CliRequest::op`]: report the status as JSON.
pub const CLI_OP_STATUS: u64 = 2;
/// [`CliRequest::op`]: stop the daemon.
pub const CLI_OP_SHUTDOWN: u64 = 3;

/// A request to the supervisor daemon (`supervisor/cli`).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct CliRequest {
    /// `CLI_OP_*`.
    pub op: u64,
    /// Target step of `CLI_OP_STEP`.
    pub step: u64,
    /// 1: switch at simulated time `at_s` (the state's tick time); 0: at once.
    pub scheduled: u64,
    pub at_s: f64,
}

impl CliRequest {
    /// A request for `op`; `at` schedules it at that simulated time, `None` means at once.
    pub fn new(op: u64, step: u64, at: Option<f64>) -> CliRequest {
        CliRequest {
            op,
            step,
            scheduled: at.is_some() as u64,
            at_s: at.unwrap_or(0.0),
        }
    }
}

/// Longest reply text.
pub const REPLY_BYTES: usize = 16 * 1024;

/// A reply of either control service: success or failure with one line of text, or a JSON document.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct TextReply {
    /// 1 when the request was carried out.
    pub ok: u64,
    /// Bytes of `text` in use.
    pub len: u64,
    pub text: [u8; REPLY_BYTES],
}

impl TextReply {
    /// A reply carrying `text`, cut at [`REPLY_BYTES`] on a character boundary.
    pub fn new(ok: bool, text: &str) -> TextReply {
        let mut end = text.len().min(REPLY_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut r = TextReply {
            ok: ok as u64,
            len: end as u64,
            text: [0; REPLY_BYTES],
        };
        r.text[..end].copy_from_slice(&text.as_bytes()[..end]);
        r
    }

    /// The text, or a placeholder when it is not UTF-8.
    pub fn text(&self) -> &str {
        let n = (self.len as usize).min(REPLY_BYTES);
        std::str::from_utf8(&self.text[..n]).unwrap_or("(reply is not UTF-8)")
    }
}

/// The function law of a row, as the supervisor reports it. The kernel does not branch on it: every law is the
/// affine form of [`FunctionTable`] with its own gains.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Law {
    /// RC: u = K_p (x_ref − x) − K_v ẋ, x_ref latched at activation.
    RigidCoupling = 1,
    /// SC: u = K_f (F − F_0) − K_s (x − x_0) − K_v ẋ, x_0 and F_0 latched at activation.
    SpringCoupling = 2,
    /// GR: u = K_f (F − F_cmd) − K_v ẋ.
    Grasp = 3,
    /// VC: u = K_v (ω_ref − ṡ).
    VelocityControl = 4,
    /// Performance limit on a position: u = K_p (x_lim − x) − K_v ẋ.
    PositionLimit = 5,
    /// Performance limit on a velocity: u = K_v (±v_max − ẋ).
    VelocityLimit = 6,
}

impl Law {
    /// The law for an ABI code, if it is one.
    pub fn from_code(code: u32) -> Option<Law> {
        Some(match code {
            1 => Law::RigidCoupling,
            2 => Law::SpringCoupling,
            3 => Law::Grasp,
            4 => Law::VelocityControl,
            5 => Law::PositionLimit,
            6 => Law::VelocityLimit,
            _ => return None,
        })
    }

    /// The paper's abbreviation (Table I), PLP/PLV for the performance limits.
    pub fn abbreviation(self) -> &'static str {
        match self {
            Law::RigidCoupling => "RC",
            Law::SpringCoupling => "SC",
            Law::Grasp => "GR",
            Law::VelocityControl => "VC",
            Law::PositionLimit => "PLP",
            Law::VelocityLimit => "PLV",
        }
    }
}

/// Plan identity and provenance.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct PlanHeader {
    /// [`ABI_VERSION`] of the build that wrote it.
    pub abi_version: u32,
    /// Number of motors M the plan was built for (equal to the type's `M`).
    pub motors: u32,
    /// Strictly increasing per supervisor instance; rt-core refuses a version that is not newer.
    pub version: u64,
    /// xxh3-64 of every other field ([`Plan::compute_checksum`]).
    pub checksum: u64,
    /// Role step the plan implements.
    pub step: u32,
    /// Number of performance-limit functions substituted in.
    pub substitutions: u32,
    /// Bit l set: the role's limit l is substituted in (so telemetry can say which limits were in force).
    pub active_limits: u64,
    /// Tick of the motor state at which the plan was linearised.
    pub linearised_tick: u64,
    /// CLOCK_MONOTONIC time when the plan was built \[ns\]; 0 in the in-process runner.
    pub built_ns: u64,
    /// [`PLAN_DENSE`] or [`PLAN_FACTORED`]: which of the plan's two forms the kernel runs. The other form's fields
    /// are neither hashed, checked nor read.
    pub form: u32,
    /// [`CERTIFICATE_EXACT`] or [`CERTIFICATE_BOUND`]: what the certificate's figures are.
    pub certificate: u32,
}

/// The rank and conditioning certificate of condition (9), from the singular values of T.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct Certificate {
    /// Numerical rank of T (singular values above eps · M · σ_max).
    pub rank: u32,
    /// Number of functions (rows of T).
    pub functions: u32,
    /// Largest singular value σ_max.
    pub sigma_max: f64,
    /// Smallest singular value σ_min.
    pub sigma_min: f64,
    /// σ_max / σ_min.
    pub condition: f64,
}

/// Discrete-time observer parameters. The derived coefficients are computed by [`Plan::seal`] and checked against
/// their sources by validation, so the cycle does no division.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct ObserverParams {
    /// Control period T_s \[s\].
    pub sample_period_s: f64,
    /// 1 / T_s.
    pub inv_sample_period: f64,
    /// DOB cutoff g_dis [rad/s].
    pub dob_cutoff: f64,
    /// RFOB cutoff g_f [rad/s].
    pub rfob_cutoff: f64,
    /// g_dis T_s / (1 + g_dis T_s): the backward-Euler low-pass coefficient.
    pub dob_alpha: f64,
    /// g_f T_s / (1 + g_f T_s).
    pub rfob_alpha: f64,
    /// 1 to feed τ̂_dis back, 0 for the DOB-off ablation.
    pub dob_gain: f64,
    /// 1 / ε of the friction model's sign saturation [s/rad].
    pub friction_inv_epsilon: f64,
}

/// Per-function law parameters. Every law is u_i = a_ff + K_p (x_ref − x) + K_v (v_ref − ẋ) + K_f (f − f_ref),
/// so the cycle has no branch on the law.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct FunctionTable<const M: usize> {
    /// [`Law`] code per row (for reporting; the kernel ignores it).
    pub law: [u32; M],
    /// Priority per row, 1 the highest.
    pub priority: [u32; M],
    /// 0 for a task function's row, l + 1 for the row of the role's limit l (a zeroed table is all tasks).
    /// Validation holds it to the header: the limit rows are exactly the bits of `active_limits`, once each.
    pub limit: [u32; M],
    /// Zero. A fourth u32 array keeps the f64 arrays after these 16-byte aligned for every M = 6N (three leave
    /// them 8 bytes off when N is odd).
    pub reserved: [u32; M],
    /// Feed-forward acceleration a_ff.
    pub a_ff: [f64; M],
    /// Position gain K_p (K_s for SC) [1/s²].
    pub kp: [f64; M],
    /// Velocity gain K_v [1/s].
    pub kv: [f64; M],
    /// Force gain K_f.
    pub kf: [f64; M],
    /// Position reference.
    pub x_ref: [f64; M],
    /// Velocity reference.
    pub v_ref: [f64; M],
    /// Force reference.
    pub f_ref: [f64; M],
    /// Derived by [`Plan::seal`]: b = a_ff + K_p x_ref + K_v v_ref − K_f f_ref, so the cycle evaluates
    /// u = b − K_p x − K_v ẋ + K_f f with three fewer loads per function.
    pub u_bias: [f64; M],
}

/// Per-motor nominal parameters.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct MotorParams<const M: usize> {
    /// Nominal inertia J_n, the diagonal of M_n [kg·m²].
    pub inertia: [f64; M],
    /// Torque limit |τ| ≤ τ_max [N·m].
    pub tau_max: [f64; M],
    /// Modelled Coulomb friction F̂_c [N·m], removed from the RFOB.
    pub coulomb: [f64; M],
    /// Modelled viscous friction B̂ [N·m·s/rad], removed from the RFOB.
    pub viscous: [f64; M],
    /// Known configuration-dependent torque at the linearisation point (gravity mapped to the motors) [N·m],
    /// removed from the RFOB.
    pub known_bias: [f64; M],
    /// Derived by [`Plan::seal`]: J_n / T_s, the factor of the speed difference in the DOB.
    pub inertia_rate: [f64; M],
    /// The inertia J_f the RFOB removes [kg·m²]. At or below the true inertia, the RFOB's inertial error
    /// (J − J_f) ẍ adds virtual mass to the force-controlled modes; above it, it subtracts, and once it exceeds
    /// 1/K_f they become unstable.
    pub rfob_inertia: [f64; M],
    /// Derived by [`Plan::seal`]: J_f / T_s.
    pub rfob_inertia_rate: [f64; M],
}

/// A plan: everything the hard loop needs to run the current system role, built and certified by the supervisor.
///
/// 32-byte aligned (its matrix columns are), every part a multiple of 16 bytes, so that each of its arrays is
/// 16-byte aligned and each column 32-byte aligned. The only padding is the columns' and, for an odd number of
/// arms, 16 bytes at the end; nothing reads either.
#[repr(C)]
#[repr(align(32))]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct Plan<const M: usize> {
    pub header: PlanHeader,
    pub certificate: Certificate,
    pub observer: ObserverParams,
    /// Linearisation point θ0 (real motor angles).
    pub theta0: [f64; M],
    /// Exact function coordinates at θ0: x_f0 = fT_a x_a(θ0).
    pub x_f0: [f64; M],
    /// The cooperative Jacobian T = fT_r at θ0 (eq. 7).
    pub jacobian: ColMajor<M>,
    /// K = M_n T⁺ (eq. 8).
    pub gain: ColMajor<M>,
    /// Force map: function forces f_f = F τ̂_reac (eq. 4 with the RFOB's tip forces, docs/control.md §1).
    pub force_map: ColMajor<M>,
    /// The factored form's T, K and F ([`PLAN_FACTORED`]).
    pub layers: Layers<M>,
    /// Derived by [`Plan::seal`]: x_f0 − T θ0, so that the cycle evaluates x_f = x_f0 + T(θ − θ0) as this + T θ and
    /// reads θ alone. The rounding of T θ0 grows with |θ0| (the sum motors turn without end): at 1e7 rad, about a
    /// day at 200 rad/s, it is 1e-16 · Σ|T_ij θ0_j|, some 1e-10 m on a tip coordinate.
    pub x_f_intercept: [f64; M],
    pub functions: FunctionTable<M>,
    pub motors: MotorParams<M>,
}

/// Why a plan was refused. The running plan stays in force.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("plan ABI version {found}, this build speaks {expected}")]
    AbiVersion { found: u32, expected: u32 },
    #[error("plan is for {found} motors, this system has {expected}")]
    MotorCount { found: u32, expected: u32 },
    #[error(
        "plan checksum {stored:#018x} does not match its contents ({computed:#018x}): torn or corrupted"
    )]
    Checksum { stored: u64, computed: u64 },
    #[error("plan field {field}[{index}] is not finite ({value})")]
    NotFinite {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("plan field {field}[{index}] = {value} is out of range ({expected})")]
    OutOfRange {
        field: &'static str,
        index: usize,
        value: f64,
        expected: &'static str,
    },
    #[error("plan row {row} has unknown law code {code}")]
    UnknownLaw { row: usize, code: u32 },
    #[error(
        "plan rows name the limits {rows:#x} ({count} rows) but its header says {header:#x}: the substitutions do not add up"
    )]
    LimitRows { rows: u64, count: u32, header: u64 },
    #[error("plan certificate says rank {rank} for {motors} motors: condition (9) does not hold")]
    RankDeficient { rank: u32, motors: u32 },
    #[error("plan certificate has {functions} functions for {motors} motors")]
    FunctionCount { functions: u32, motors: u32 },
    #[error("plan gain K does not match M_n T⁺: |T M_n⁻¹ K y − y| / |y| = {residual:.3e}")]
    InconsistentGain { residual: f64 },
    #[error("plan field {field} is reserved and must be zero")]
    Reserved { field: &'static str },
    #[error("plan form {form} is neither dense (0) nor factored (1)")]
    UnknownForm { form: u32 },
    #[error("plan certificate kind {certificate} is neither exact (0) nor a bound (1)")]
    UnknownCertificate { certificate: u32 },
    #[error("factored plan's {field}: {problem}")]
    Layers {
        field: &'static str,
        problem: &'static str,
        index: usize,
    },
    #[error("plan version {version} is not newer than the running plan's {running}")]
    StaleVersion { version: u64, running: u64 },
}

/// Largest relative residual of T M_n⁻¹ K y against y that validation accepts. With condition numbers up to 1e6
/// the honest residual is below 1e-9; garbage is of order one.
pub const GAIN_RESIDUAL_TOLERANCE: f64 = 1e-6;

/// g T_s / (1 + g T_s): the backward-Euler first-order low-pass coefficient.
pub fn low_pass_alpha(cutoff: f64, sample_period: f64) -> f64 {
    cutoff * sample_period / (1.0 + cutoff * sample_period)
}

fn law_bias<const M: usize>(f: &FunctionTable<M>, i: usize) -> f64 {
    f.a_ff[i] + f.kp[i] * f.x_ref[i] + f.kv[i] * f.v_ref[i] - f.kf[i] * f.f_ref[i]
}

fn hash_f64s(h: &mut Xxh3, v: &[f64]) {
    h.update(bytemuck::cast_slice(v));
}

fn hash_u32s(h: &mut Xxh3, v: &[u32]) {
    h.update(bytemuck::cast_slice(v));
}

/// The layers' entries in use: the blocks, the corrections in use, each sparse matrix's entries, the pivots and
/// orders. Destructured exhaustively, as [`Plan::compute_checksum`] is.
fn hash_layers<const M: usize>(h: &mut Xxh3, layers: &Layers<M>) {
    let Layers {
        arm_jacobian,
        arm_gain,
        arm_force,
        correction_rows,
        correction_cols,
        functions,
        forces,
        lower,
        upper,
        inv_pivot,
        row_order,
        col_position,
        corrections,
        reserved,
    } = layers;
    for b in [arm_jacobian, arm_gain, arm_force] {
        for c in b {
            hash_f64s(h, &c.0);
        }
    }
    h.update(&corrections.to_le_bytes());
    for r in reserved {
        h.update(&r.to_le_bytes());
    }
    let k = layers.correction_count();
    for c in correction_rows[..k].iter().chain(&correction_cols[..k]) {
        hash_f64s(h, &c.0);
    }
    for s in [functions, forces, lower, upper] {
        h.update(&s.entries.to_le_bytes());
        h.update(&s.reserved.to_le_bytes());
        let (rows, cols, values) = s.used();
        hash_u32s(h, rows);
        hash_u32s(h, cols);
        hash_f64s(h, values);
    }
    hash_f64s(h, inv_pivot);
    hash_u32s(h, row_order);
    hash_u32s(h, col_position);
}

impl<const M: usize> Plan<M> {
    /// A plan of all zeros, on the heap (a `Plan<288>` is about 2 MB: never build one on the stack).
    pub fn boxed_zeroed() -> Box<Self> {
        // Zeroable is derived for the plan and every part of it: the all-zero bit pattern is a valid value of each
        // field, checked by the derive, not asserted by hand. zeroed_box allocates the zeroed memory in place.
        bytemuck::zeroed_box()
    }

    /// Copies `other` into this plan, the other form's fields excepted (a factored plan's dense matrices are 2 MB
    /// at 288 motors, and carry nothing).
    pub fn assign_active(&mut self, other: &Plan<M>) {
        self.header = other.header;
        self.certificate = other.certificate;
        self.observer = other.observer;
        self.theta0 = other.theta0;
        self.x_f0 = other.x_f0;
        if other.header.form == PLAN_FACTORED {
            self.layers = other.layers;
        } else {
            self.jacobian = other.jacobian;
            self.gain = other.gain;
            self.force_map = other.force_map;
        }
        self.x_f_intercept = other.x_f_intercept;
        self.functions = other.functions;
        self.motors = other.motors;
    }

    /// xxh3-64 over every field except `header.checksum`, in declaration order. Every struct is destructured
    /// exhaustively, so a field added to the contract and not hashed here does not compile.
    pub fn compute_checksum(&self) -> u64 {
        let mut h = Xxh3::new();
        let Plan {
            header,
            certificate,
            observer,
            theta0,
            x_f0,
            jacobian,
            gain,
            force_map,
            layers,
            x_f_intercept,
            functions,
            motors,
        } = self;
        let PlanHeader {
            abi_version,
            motors: n,
            version,
            checksum: _,
            step,
            substitutions,
            active_limits,
            linearised_tick,
            built_ns,
            form,
            certificate: certificate_kind,
        } = header;
        for w in [
            *abi_version as u64,
            *n as u64,
            *version,
            *step as u64,
            *substitutions as u64,
            *active_limits,
            *linearised_tick,
            *built_ns,
            *form as u64 | (*certificate_kind as u64) << 32,
        ] {
            h.update(&w.to_le_bytes());
        }
        let Certificate {
            rank,
            functions: rows,
            sigma_max,
            sigma_min,
            condition,
        } = certificate;
        h.update(&(*rank as u64 | (*rows as u64) << 32).to_le_bytes());
        hash_f64s(&mut h, &[*sigma_max, *sigma_min, *condition]);
        let ObserverParams {
            sample_period_s,
            inv_sample_period,
            dob_cutoff,
            rfob_cutoff,
            dob_alpha,
            rfob_alpha,
            dob_gain,
            friction_inv_epsilon,
        } = observer;
        hash_f64s(
            &mut h,
            &[
                *sample_period_s,
                *inv_sample_period,
                *dob_cutoff,
                *rfob_cutoff,
                *dob_alpha,
                *rfob_alpha,
                *dob_gain,
                *friction_inv_epsilon,
            ],
        );
        hash_f64s(&mut h, theta0);
        hash_f64s(&mut h, x_f0);
        if *form == PLAN_FACTORED {
            hash_layers(&mut h, layers);
        } else {
            for m in [jacobian, gain, force_map] {
                for c in &m.cols {
                    hash_f64s(&mut h, &c.0);
                }
            }
        }
        hash_f64s(&mut h, x_f_intercept);
        let FunctionTable {
            law,
            priority,
            limit,
            reserved: functions_reserved,
            a_ff,
            kp,
            kv,
            kf,
            x_ref,
            v_ref,
            f_ref,
            u_bias,
        } = functions;
        hash_u32s(&mut h, law);
        hash_u32s(&mut h, priority);
        hash_u32s(&mut h, limit);
        hash_u32s(&mut h, functions_reserved);
        for a in [a_ff, kp, kv, kf, x_ref, v_ref, f_ref, u_bias] {
            hash_f64s(&mut h, a);
        }
        let MotorParams {
            inertia,
            tau_max,
            coulomb,
            viscous,
            known_bias,
            inertia_rate,
            rfob_inertia,
            rfob_inertia_rate,
        } = motors;
        for a in [
            inertia,
            tau_max,
            coulomb,
            viscous,
            known_bias,
            inertia_rate,
            rfob_inertia,
            rfob_inertia_rate,
        ] {
            hash_f64s(&mut h, a);
        }
        h.digest()
    }

    /// Computes the derived fields (1/T_s, the observers' low-pass coefficients, J_n/T_s, the laws' constant
    /// term b, the intercept x_f0 − T θ0) from their sources and stamps the checksum: the last thing a publisher
    /// does.
    pub fn seal(&mut self) {
        let o = &mut self.observer;
        let ts = o.sample_period_s;
        o.inv_sample_period = 1.0 / ts;
        o.dob_alpha = low_pass_alpha(o.dob_cutoff, ts);
        o.rfob_alpha = low_pass_alpha(o.rfob_cutoff, ts);
        let inv_ts = o.inv_sample_period;
        let m = &mut self.motors;
        for j in 0..M {
            m.inertia_rate[j] = m.inertia[j] * inv_ts;
            m.rfob_inertia_rate[j] = m.rfob_inertia[j] * inv_ts;
        }
        let f = &mut self.functions;
        for i in 0..M {
            f.u_bias[i] = law_bias(f, i);
        }
        self.x_f_intercept = self.intercepts().0;
        self.header.checksum = self.compute_checksum();
    }

    /// x_f0 − T θ0, and per row the sum of its terms' magnitudes (what its rounding scales with). Column by
    /// column, the order T is stored in.
    fn intercepts(&self) -> ([f64; M], [f64; M]) {
        let (mut sum, mut scale) = (self.x_f0, self.x_f0.map(f64::abs));
        if self.header.form == PLAN_FACTORED {
            // A′ (B θ0), with |A′| (|B| |θ0|) for the scale
            let l = &self.layers;
            let y = blocks_times(&l.arm_jacobian, &self.theta0);
            let mut abs_blocks = l.arm_jacobian;
            for c in abs_blocks.iter_mut() {
                c.0 = c.0.map(f64::abs);
            }
            let y_abs = blocks_times(&abs_blocks, &self.theta0.map(f64::abs));
            let (rows, cols, values) = l.functions.used();
            for ((&i, &j), &a) in rows.iter().zip(cols).zip(values) {
                let (i, j) = ((i as usize).min(M - 1), (j as usize).min(M - 1));
                sum[i] -= a * y[j];
                scale[i] += (a * y_abs[j]).abs();
            }
            return (sum, scale);
        }
        for (col, &t0) in self.jacobian.cols.iter().zip(&self.theta0) {
            for ((s, a), &t) in sum.iter_mut().zip(scale.iter_mut()).zip(col.iter()) {
                let term = t * t0;
                *s -= term;
                *a += term.abs();
            }
        }
        (sum, scale)
    }

    /// Everything a plan must satisfy before the kernel may run it: layout, checksum, finite values, parameter
    /// ranges, the rank certificate, and K consistent with T (a probe T M_n⁻¹ K y = y, O(M²)). Does not allocate.
    pub fn validate(&self) -> Result<(), PlanError> {
        let hd = &self.header;
        if hd.abi_version != ABI_VERSION {
            return Err(PlanError::AbiVersion {
                found: hd.abi_version,
                expected: ABI_VERSION,
            });
        }
        if hd.motors as usize != M {
            return Err(PlanError::MotorCount {
                found: hd.motors,
                expected: M as u32,
            });
        }
        let computed = self.compute_checksum();
        if computed != hd.checksum {
            return Err(PlanError::Checksum {
                stored: hd.checksum,
                computed,
            });
        }
        if hd.form > PLAN_FACTORED {
            return Err(PlanError::UnknownForm { form: hd.form });
        }
        if hd.certificate > CERTIFICATE_BOUND {
            return Err(PlanError::UnknownCertificate {
                certificate: hd.certificate,
            });
        }
        if hd.form == PLAN_FACTORED {
            self.check_layers()?;
        }
        if self.functions.reserved.iter().any(|&r| r != 0) {
            return Err(PlanError::Reserved {
                field: "functions.reserved",
            });
        }
        self.check_finite()?;
        self.check_ranges()?;
        self.check_limit_rows()?;
        let c = &self.certificate;
        if c.functions as usize != M {
            return Err(PlanError::FunctionCount {
                functions: c.functions,
                motors: M as u32,
            });
        }
        if c.rank as usize != M {
            return Err(PlanError::RankDeficient {
                rank: c.rank,
                motors: M as u32,
            });
        }
        let residual = self.gain_residual();
        if residual.is_nan() || residual > GAIN_RESIDUAL_TOLERANCE {
            return Err(PlanError::InconsistentGain { residual });
        }
        Ok(())
    }

    /// [`validate`](Self::validate), and the version must be newer than the running plan's.
    pub fn validate_successor(&self, running_version: Option<u64>) -> Result<(), PlanError> {
        self.validate()?;
        match running_version {
            Some(running) if self.header.version <= running => Err(PlanError::StaleVersion {
                version: self.header.version,
                running,
            }),
            _ => Ok(()),
        }
    }

    /// Every limit row names a limit of the header's mask and each of them once; `substitutions` counts them.
    fn check_limit_rows(&self) -> Result<(), PlanError> {
        let mut rows = 0u64;
        let mut count = 0u32;
        let mut valid = true;
        for &l in &self.functions.limit {
            if l == 0 {
                continue;
            }
            count += 1;
            match 1u64.checked_shl(l - 1) {
                Some(bit) if l <= 64 && rows & bit == 0 => rows |= bit,
                _ => valid = false,
            }
        }
        let hd = &self.header;
        if !valid || rows != hd.active_limits || count != hd.substitutions {
            return Err(PlanError::LimitRows {
                rows,
                count,
                header: hd.active_limits,
            });
        }
        Ok(())
    }

    /// The factored form's structure: M a whole number of arms, the corrections within their room, every sparse
    /// matrix's rows in order and within its room, every index below M (and below, or above, the diagonal in the
    /// LU's factors), the orders permutations, the blocks' padding rows zero, and every value in use finite.
    fn check_layers(&self) -> Result<(), PlanError> {
        let l = &self.layers;
        let err = |field: &'static str, problem: &'static str, index: usize| PlanError::Layers {
            field,
            problem,
            index,
        };
        if !M.is_multiple_of(ARM_BLOCK) {
            return Err(err(
                "layers",
                "the motors are not a whole number of arms",
                M,
            ));
        }
        if l.corrections as usize > MAX_CORRECTIONS {
            return Err(err(
                "corrections",
                "more than MAX_CORRECTIONS",
                l.corrections as usize,
            ));
        }
        if l.reserved.iter().any(|&r| r != 0) {
            return Err(PlanError::Reserved {
                field: "layers.reserved",
            });
        }
        // 0: any entries; −1: L's, below the diagonal, rows ascending; 1: U's, above it, rows descending
        for (field, s, side) in [
            ("functions", &l.functions, 0i8),
            ("forces", &l.forces, 0),
            ("lower", &l.lower, -1),
            ("upper", &l.upper, 1),
        ] {
            if s.entries as usize > Sparse::<M>::CAPACITY {
                return Err(err(field, "more entries than its room", s.entries as usize));
            }
            if s.reserved != 0 {
                return Err(PlanError::Reserved {
                    field: "layers' sparse reserved",
                });
            }
            let (rows, cols, values) = s.used();
            let mut previous: Option<usize> = None;
            for (k, ((&i, &j), &v)) in rows.iter().zip(cols).zip(values).enumerate() {
                let (i, j) = (i as usize, j as usize);
                let placed = i < M
                    && j < M
                    && match side {
                        -1 => j < i && previous.is_none_or(|p| p <= i),
                        1 => j > i && previous.is_none_or(|p| p >= i),
                        _ => true,
                    };
                if !placed {
                    return Err(err(
                        field,
                        "an entry out of range, on the wrong side of the diagonal, or out of order",
                        k,
                    ));
                }
                if !v.is_finite() {
                    return Err(PlanError::NotFinite {
                        field,
                        index: k,
                        value: v,
                    });
                }
                previous = Some(i);
            }
        }
        for (field, order) in [
            ("row_order", &l.row_order),
            ("col_position", &l.col_position),
        ] {
            let mut seen = [false; M];
            for (i, &p) in order.iter().enumerate() {
                let p = p as usize;
                if p >= M || seen[p] {
                    return Err(err(field, "not a permutation of the rows", i));
                }
                seen[p] = true;
            }
        }
        for (field, blocks) in [
            ("arm_jacobian", &l.arm_jacobian),
            ("arm_gain", &l.arm_gain),
            ("arm_force", &l.arm_force),
        ] {
            for (j, c) in blocks.iter().enumerate() {
                if c.0[ARM_BLOCK..].iter().any(|&v| v != 0.0) {
                    return Err(err(field, "a block's padding rows are not zero", j));
                }
                if let Some(r) = c.0.iter().position(|v| !v.is_finite()) {
                    return Err(PlanError::NotFinite {
                        field,
                        index: 8 * j + r,
                        value: c.0[r],
                    });
                }
            }
        }
        let k = l.correction_count();
        for (field, cols) in [
            ("correction_rows", &l.correction_rows[..k]),
            ("correction_cols", &l.correction_cols[..k]),
        ] {
            for (c, col) in cols.iter().enumerate() {
                if let Some(r) = col.iter().position(|v| !v.is_finite()) {
                    return Err(PlanError::NotFinite {
                        field,
                        index: c * M + r,
                        value: col[r],
                    });
                }
            }
        }
        if let Some(i) = l.inv_pivot.iter().position(|v| !v.is_finite() || *v == 0.0) {
            return Err(PlanError::NotFinite {
                field: "inv_pivot",
                index: i,
                value: l.inv_pivot[i],
            });
        }
        Ok(())
    }

    fn check_finite(&self) -> Result<(), PlanError> {
        fn finite(field: &'static str, v: &[f64]) -> Result<(), PlanError> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(index) => Err(PlanError::NotFinite {
                    field,
                    index,
                    value: v[index],
                }),
                None => Ok(()),
            }
        }
        let c = &self.certificate;
        finite("certificate", &[c.sigma_max, c.sigma_min, c.condition])?;
        let o = &self.observer;
        finite(
            "observer",
            &[
                o.sample_period_s,
                o.inv_sample_period,
                o.dob_cutoff,
                o.rfob_cutoff,
                o.dob_alpha,
                o.rfob_alpha,
                o.dob_gain,
                o.friction_inv_epsilon,
            ],
        )?;
        finite("theta0", &self.theta0)?;
        finite("x_f0", &self.x_f0)?;
        finite("x_f_intercept", &self.x_f_intercept)?;
        let dense = [
            ("jacobian", &self.jacobian),
            ("gain", &self.gain),
            ("force_map", &self.force_map),
        ];
        let dense = if self.header.form == PLAN_FACTORED {
            &dense[..0]
        } else {
            &dense[..]
        };
        for &(field, m) in dense {
            if let Some((index, value)) = m.values().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(PlanError::NotFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        let f = &self.functions;
        for (name, a) in [
            ("a_ff", &f.a_ff),
            ("kp", &f.kp),
            ("kv", &f.kv),
            ("kf", &f.kf),
            ("x_ref", &f.x_ref),
            ("v_ref", &f.v_ref),
            ("f_ref", &f.f_ref),
            ("u_bias", &f.u_bias),
        ] {
            finite(name, a)?;
        }
        let m = &self.motors;
        for (name, a) in [
            ("inertia", &m.inertia),
            ("tau_max", &m.tau_max),
            ("coulomb", &m.coulomb),
            ("viscous", &m.viscous),
            ("known_bias", &m.known_bias),
            ("inertia_rate", &m.inertia_rate),
            ("rfob_inertia", &m.rfob_inertia),
            ("rfob_inertia_rate", &m.rfob_inertia_rate),
        ] {
            finite(name, a)?;
        }
        Ok(())
    }

    fn check_ranges(&self) -> Result<(), PlanError> {
        fn each(
            field: &'static str,
            v: &[f64],
            expected: &'static str,
            ok: impl Fn(f64) -> bool,
        ) -> Result<(), PlanError> {
            match v.iter().position(|&x| !ok(x)) {
                Some(index) => Err(PlanError::OutOfRange {
                    field,
                    index,
                    value: v[index],
                    expected,
                }),
                None => Ok(()),
            }
        }
        let o = &self.observer;
        each(
            "observer.sample_period_s",
            &[o.sample_period_s],
            "> 0",
            |x| x > 0.0,
        )?;
        each(
            "observer.inv_sample_period",
            &[o.inv_sample_period],
            "1 / sample_period_s",
            |x| (x * o.sample_period_s - 1.0).abs() < 1e-12,
        )?;
        each(
            "observer.dob_cutoff",
            &[o.dob_cutoff, o.rfob_cutoff],
            "> 0",
            |x| x > 0.0,
        )?;
        let alpha = |g: f64| low_pass_alpha(g, o.sample_period_s);
        let derived =
            |stored: f64, source: f64| (stored - source).abs() <= 1e-12 * (1.0 + source.abs());
        each(
            "observer.dob_alpha",
            &[o.dob_alpha],
            "g_dis T_s / (1 + g_dis T_s)",
            |x| (x - alpha(o.dob_cutoff)).abs() < 1e-12,
        )?;
        each(
            "observer.rfob_alpha",
            &[o.rfob_alpha],
            "g_f T_s / (1 + g_f T_s)",
            |x| (x - alpha(o.rfob_cutoff)).abs() < 1e-12,
        )?;
        each("observer.dob_gain", &[o.dob_gain], "0 or 1", |x| {
            x == 0.0 || x == 1.0
        })?;
        each(
            "observer.friction_inv_epsilon",
            &[o.friction_inv_epsilon],
            ">= 0",
            |x| x >= 0.0,
        )?;
        let f = &self.functions;
        each("kp", &f.kp, ">= 0", |x| x >= 0.0)?;
        each("kv", &f.kv, ">= 0", |x| x >= 0.0)?;
        each("kf", &f.kf, ">= 0", |x| x >= 0.0)?;
        if let Some(row) = f.law.iter().position(|&c| Law::from_code(c).is_none()) {
            return Err(PlanError::UnknownLaw {
                row,
                code: f.law[row],
            });
        }
        let (intercept, scale) = self.intercepts();
        for i in 0..M {
            if (self.x_f_intercept[i] - intercept[i]).abs() > 1e-12 * (1.0 + scale[i]) {
                return Err(PlanError::OutOfRange {
                    field: "x_f_intercept",
                    index: i,
                    value: self.x_f_intercept[i],
                    expected: "x_f0 - T theta0",
                });
            }
        }
        for i in 0..M {
            if !derived(f.u_bias[i], law_bias(f, i)) {
                let expected = "a_ff + kp x_ref + kv v_ref - kf f_ref";
                return Err(PlanError::OutOfRange {
                    field: "u_bias",
                    index: i,
                    value: f.u_bias[i],
                    expected,
                });
            }
        }
        let m = &self.motors;
        for (field, stored, source, expected) in [
            (
                "inertia_rate",
                &m.inertia_rate,
                &m.inertia,
                "inertia / sample_period_s",
            ),
            (
                "rfob_inertia_rate",
                &m.rfob_inertia_rate,
                &m.rfob_inertia,
                "rfob_inertia / sample_period_s",
            ),
        ] {
            if let Some(index) =
                (0..M).find(|&i| !derived(stored[i], source[i] * o.inv_sample_period))
            {
                return Err(PlanError::OutOfRange {
                    field,
                    index,
                    value: stored[index],
                    expected,
                });
            }
        }
        each("inertia", &m.inertia, "> 0", |x| x > 0.0)?;
        each("rfob_inertia", &m.rfob_inertia, ">= 0", |x| x >= 0.0)?;
        each("tau_max", &m.tau_max, "> 0", |x| x > 0.0)?;
        each("coulomb", &m.coulomb, ">= 0", |x| x >= 0.0)?;
        each("viscous", &m.viscous, ">= 0", |x| x >= 0.0)?;
        Ok(())
    }

    /// |T M_n⁻¹ K y − y|∞ / |y|∞ for a fixed pseudo-random probe y in function space. For K = M_n T⁻¹ this is
    /// rounding. The probe has no structure: a periodic one can be orthogonal to whole families of modes (the arms'
    /// difference modes are zero for any probe with the arms' symmetry), and a defect there would pass unseen.
    fn gain_residual(&self) -> f64 {
        let mut y = [0.0; M];
        let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
        for v in y.iter_mut() {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let unit = (seed >> 11) as f64 / (1u64 << 53) as f64; // [0, 1)
            *v = if seed & 1 == 0 {
                0.5 + unit
            } else {
                -0.5 - unit
            };
        }
        let factored = self.header.form == PLAN_FACTORED;
        let mut ky = if factored {
            self.layers.gain_times(&y)
        } else {
            column_product(&self.gain, &y)
        };
        for (v, &j) in ky.iter_mut().zip(&self.motors.inertia) {
            *v /= j;
        }
        let tky = if factored {
            self.layers.jacobian_times(&ky)
        } else {
            column_product(&self.jacobian, &ky)
        };
        let mut num = 0.0f64;
        let mut den = 0.0f64;
        for (&a, &b) in tky.iter().zip(&y) {
            num = num.max((a - b).abs());
            den = den.max(b.abs());
        }
        num / den
    }
}

/// A · x for a column-major matrix, column by column: the validation's own product, so that the contract calls no
/// kernel code (it validates what the kernel will compute with; it need not compute it the kernel's way, only to
/// within the tolerance it checks).
fn column_product<const M: usize>(a: &ColMajor<M>, x: &[f64; M]) -> [f64; M] {
    let mut y = [0.0; M];
    for (col, &xj) in a.cols.iter().zip(x) {
        for (yi, &aij) in y.iter_mut().zip(col.iter()) {
            // fused: one instruction with the build's FMA, and vectorised over the column
            *yi = aij.mul_add(xj, *yi);
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    /// Every f64 array of a plan starts 16-byte aligned and every matrix column 32-byte aligned, and the plan has
    /// no padding but the columns' (a flipped padding bit would pass the checksum, so nothing else may have any),
    /// for odd and even N.
    fn layout<const M: usize>() {
        assert_eq!(align_of::<Plan<M>>(), 32);
        assert_eq!(size_of::<Column<M>>(), 8 * M.next_multiple_of(4));
        assert_eq!(size_of::<ColMajor<M>>(), M * size_of::<Column<M>>());
        for m in [
            offset_of!(Plan<M>, jacobian),
            offset_of!(Plan<M>, gain),
            offset_of!(Plan<M>, force_map),
            offset_of!(Plan<M>, layers),
            offset_of!(Plan<M>, layers.correction_rows),
            offset_of!(Plan<M>, layers.correction_cols),
        ] {
            assert_eq!(m % 32, 0, "M = {M}: matrix at offset {m}");
        }
        let arrays = [
            offset_of!(Plan<M>, theta0),
            offset_of!(Plan<M>, x_f0),
            offset_of!(Plan<M>, jacobian),
            offset_of!(Plan<M>, gain),
            offset_of!(Plan<M>, force_map),
            offset_of!(Plan<M>, x_f_intercept),
            offset_of!(Plan<M>, functions.a_ff),
            offset_of!(Plan<M>, functions.kp),
            offset_of!(Plan<M>, functions.kv),
            offset_of!(Plan<M>, functions.kf),
            offset_of!(Plan<M>, functions.u_bias),
            offset_of!(Plan<M>, motors.inertia),
            offset_of!(Plan<M>, motors.tau_max),
            offset_of!(Plan<M>, motors.coulomb),
            offset_of!(Plan<M>, motors.viscous),
            offset_of!(Plan<M>, motors.known_bias),
            offset_of!(Plan<M>, motors.inertia_rate),
            offset_of!(Plan<M>, motors.rfob_inertia_rate),
        ];
        for (k, off) in arrays.into_iter().enumerate() {
            assert_eq!(off % 16, 0, "M = {M}: array {k} at offset {off}");
        }
        let parts = size_of::<PlanHeader>()
            + size_of::<Certificate>()
            + size_of::<ObserverParams>()
            + 3 * size_of::<[f64; M]>()
            + 3 * size_of::<ColMajor<M>>()
            + size_of::<Layers<M>>()
            + size_of::<FunctionTable<M>>()
            + size_of::<MotorParams<M>>();
        assert_eq!(
            size_of::<Plan<M>>(),
            parts.next_multiple_of(32),
            "M = {M}: padding between the parts of Plan"
        );
        assert_eq!(parts % 16, 0);
        assert_eq!(size_of::<FunctionTable<M>>(), 4 * 4 * M + 8 * 8 * M);
        // the layers have no padding but the columns'
        assert_eq!(
            size_of::<Layers<M>>(),
            3 * 64 * M
                + 2 * MAX_CORRECTIONS * size_of::<Column<M>>()
                + 4 * (16 + 2 * 4 * SPARSE_PER_ROW * M + 8 * SPARSE_PER_ROW * M)
                + 8 * M
                + 2 * 4 * M
                + 32
        );
    }

    fn record_layout<const M: usize>() {
        assert_eq!(align_of::<MotorState<M>>(), 32);
        assert_eq!(align_of::<TorqueCommand<M>>(), 32);
        assert_eq!(align_of::<Telemetry<M>>(), 32);
        let arrays = [
            offset_of!(MotorState<M>, theta),
            offset_of!(MotorState<M>, omega),
            offset_of!(TorqueCommand<M>, tau),
            offset_of!(Telemetry<M>, x_f),
            offset_of!(Telemetry<M>, v_f),
            offset_of!(Telemetry<M>, f_f),
            offset_of!(Telemetry<M>, u_f),
            offset_of!(Telemetry<M>, tau),
            offset_of!(Telemetry<M>, tau_dis),
            offset_of!(Telemetry<M>, tau_reac),
        ];
        for (k, off) in arrays.into_iter().enumerate() {
            assert_eq!(off % 32, 0, "M = {M}: record array {k} at offset {off}");
        }
        // no padding but the columns' and the telemetry's tail
        assert_eq!(size_of::<MotorState<M>>(), 32 + 2 * size_of::<Column<M>>());
        assert_eq!(size_of::<TorqueCommand<M>>(), 32 + size_of::<Column<M>>());
        assert_eq!(
            size_of::<Telemetry<M>>(),
            (128 + 7 * size_of::<Column<M>>() + 4 * M).next_multiple_of(32)
        );
    }

    #[test]
    fn record_arrays_start_on_32_byte_boundaries() {
        record_layout::<6>();
        record_layout::<18>();
        record_layout::<72>();
        record_layout::<288>();
    }

    #[test]
    fn plan_arrays_are_aligned_and_only_columns_are_padded() {
        layout::<6>();
        layout::<12>();
        layout::<18>();
        layout::<72>();
        layout::<288>();
    }

    #[test]
    fn reserved_fields_must_be_zero() {
        let mut p = Plan::<6>::boxed_zeroed();
        p.header.abi_version = ABI_VERSION;
        p.header.motors = 6;
        p.header.form = 7;
        p.seal();
        assert_eq!(p.validate(), Err(PlanError::UnknownForm { form: 7 }));
        p.header.form = PLAN_DENSE;
        p.functions.reserved[5] = 1;
        p.seal();
        assert_eq!(
            p.validate(),
            Err(PlanError::Reserved {
                field: "functions.reserved"
            })
        );
    }
}
