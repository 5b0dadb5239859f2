//! The plant as hardware: the hal-sim process's loop, on one of two clocks.
//!
//! - **Realtime** ([`Clock::Realtime`]): an absolute-time clock (`clock_nanosleep`, `TIMER_ABSTIME`) ticks at the
//!   control rate, as a drive's sampling clock does ([`fbc_timing::WallGrid`]). At tick k+1 it takes the command
//!   that answers the state of tick k, advances the plant one period under it, and publishes the state of tick k+1
//!   with its time stamp. With the step ahead ([`HardwareSettings::step_ahead`], where rt-core shares the CPU) the
//!   advance comes as soon as the command does, and tick k+1 only publishes.
//! - **Lockstep** ([`Clock::Lockstep`], PX4 SITL's model, `fbc_timing::lockstep`): hal-sim publishes state k and
//!   steps the plant only once the command answering it has arrived. Nothing can miss, and the run is the
//!   in-process runner's, tick for tick.
//!
//! Either way the plant is the sampled-data system of the in-process runner: the torque computed from state k acts
//! over (k, k+1], as on a drive that applies a command on arrival, and timed events (insertions) act on the tick
//! the mid-period rule gives ([`fbc_timing::schedule`]), so every mode simulates the same machine.
//!
//! The fault contract ([`fbc_timing::deadline`]) is a time: a command that is missing or answers an older state is
//! a miss, and the last torque is held; after [`FaultContract`]'s time without a fresh command (20 ms by default,
//! libfranka's) the drives go to a safe stop — zero torque and velocity damping — and stay there until told to
//! resume. A wake-up of hal-sim itself later than half a period is the simulator's stall, not the controller's
//! miss: the world stood still, and the controller gets its time again ([`fbc_timing::grid`]). Before the first
//! command the brakes are on (realtime): the plant stays at tick 0, whose state is republished every period, so a
//! system whose processes start in any order begins from the same instant.

use crate::operator::{Hand, Profile, Push, force_on, unit_direction};
use crate::params::PlantParams;
use crate::world::World;
use fbc_contract::{
    CLOCK_LOCKSTEP, CLOCK_REALTIME, DRIVES_BRAKED, DRIVES_ON, DRIVES_SAFE_STOP,
    HAL_OP_CLEAR_PUSHES, HAL_OP_HAND, HAL_OP_INSERT, HAL_OP_PUSH, HAL_OP_RESUME,
    HAL_OP_SENSOR_FAULT, HAL_OP_SHUTDOWN, HAL_OP_STATUS, HAL_OP_WALL, HAL_RUNNING, HAL_SAFE_STOP,
    HAL_WAITING, HalRequest, HalStatus, MotorState, SIGNAL_ANGLE, SIGNAL_SPEED, TextReply,
    TorqueCommand,
};
use fbc_process::ipc::{Instance, IpcError, Publisher, SampleMut, Server, Subscriber};
use fbc_process::platform::{self, RealtimeGrant, RealtimeRequest, monotonic_ns};
use fbc_timing::lockstep::Patience;
use fbc_timing::{
    DeadlineMonitor, Drives, FaultContract, GridCounts, Pace, RecorderWindow, StepAhead, StopAfter,
    Timeline, Verdict, Wake, WallGrid,
};
use std::sync::atomic::{AtomicBool, Ordering};

/// hal-sim's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Clock {
    /// Absolute wall-clock deadlines at the control rate.
    Realtime,
    /// Step when the command answering the last state has come.
    Lockstep {
        /// Real-time factor to hold to (1: real time); `None`: as fast as the processes go.
        pace: Option<f64>,
        /// Hold back to [`RECORDER_WINDOW`] ticks ahead of a recorder's mark (`fbc/recorder_mark`).
        recorder: bool,
    },
}

impl Clock {
    /// `realtime` or `lockstep`.
    pub fn name(&self) -> &'static str {
        match self {
            Clock::Realtime => "realtime",
            Clock::Lockstep { .. } => "lockstep",
        }
    }
}

/// How far hal-sim may run ahead of a recorder in lockstep: half the smallest recorder buffer (`ipc::RECORD_BUFFER`), so
/// that it never drops a sample.
pub const RECORDER_WINDOW: u64 = (fbc_process::ipc::RECORD_BUFFER / 2) as u64;

/// How hal-sim runs.
#[derive(Debug, Clone)]
pub struct HardwareSettings {
    /// Clock rate \[Hz\].
    pub rate_hz: f64,
    pub clock: Clock,
    /// The fault contract: how long without a fresh command before the safe stop.
    pub stop_after: StopAfter,
    /// Initial speed of every sum motor [rad/s] (the scenario's).
    pub sum_speed: f64,
    /// Safe-stop damping per motor [N·m·s/rad].
    pub damping: f64,
    pub realtime: RealtimeRequest,
    pub allow_degraded: bool,
    /// Stop after this much simulated time \[s\]; `None` runs until told to stop.
    pub duration: Option<f64>,
    /// Serve control requests every this many ticks.
    pub control_every: u64,
    /// Realtime: step the plant as soon as the command answering the last state comes, waiting for it at this
    /// SCHED_FIFO priority, below rt-core's on the CPU the two share, and publish the next state at its tick
    /// ([`StepAhead`]). rt-core must block between states (event wait): one that spins above the wait, as the
    /// spin and hybrid waits do, would starve hal-sim. `None`, or without SCHED_FIFO for hal-sim: the plant steps at
    /// the tick.
    pub step_ahead: Option<i32>,
}

impl Default for HardwareSettings {
    fn default() -> Self {
        HardwareSettings {
            rate_hz: 10_000.0,
            clock: Clock::Realtime,
            stop_after: StopAfter::Default,
            sum_speed: 0.0,
            damping: 0.05,
            realtime: RealtimeRequest::default(),
            allow_degraded: false,
            duration: None,
            control_every: 10,
            step_ahead: None,
        }
    }
}

/// Why hal-sim could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HardwareError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{0}")]
    Settings(String),
    #[error(
        "the real-time request was not granted ({0}); fix the permissions or limits, or run with --allow-degraded"
    )]
    Degraded(String),
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct HardwareSummary {
    pub ticks: u64,
    pub misses: u64,
    pub safe_stops: u64,
    /// The simulator's own stalls: wake-ups more than half a period late, ticks that overran a period.
    pub stalls: u64,
    /// Their total and longest length \[ns\].
    pub stalled_ns: u64,
    pub longest_stall_ns: u64,
    /// The times hal-sim held its clock for the controller, and how long the world waited in all \[ns\]
    /// ([`fbc_timing::WallGrid::holds`]).
    pub holds: u64,
    pub held_ns: u64,
    /// Mean and longest time of the plant's step \[ns\] (realtime; in lockstep, from the command's arrival to the
    /// next state's publication).
    pub work_mean_ns: u64,
    pub work_max_ns: u64,
    /// Ticks whose plant stepped as soon as their command came, before the tick ([`HardwareSettings::step_ahead`]).
    pub steps_ahead: u64,
    /// The steps the plant's integrator took (the paper's arms).
    pub integrator_steps: Option<crate::plant::IntegratorSteps>,
}

/// Something hal-sim tells the user about.
#[derive(Debug, Clone, PartialEq)]
pub enum HardwareEvent {
    Ready {
        grant: RealtimeGrant,
        contract: FaultContract,
        period_ns: u64,
    },
    /// The first command arrived: the brakes are off.
    Engaged {
        tick: u64,
    },
    /// No fresh command for the contract's time: the drives stopped.
    SafeStop {
        tick: u64,
        without_ns: u64,
        misses: u64,
    },
    /// hal-sim itself did not run for `ns` (the host took its CPU): the simulated world stood still; reported when
    /// it lasted at least [`STALL_REPORTED_NS`].
    Stalled {
        tick: u64,
        ns: u64,
    },
    /// Lockstep: `peer` has not answered state `tick` for a second of wall-clock time.
    Waiting {
        tick: u64,
        peer: &'static str,
    },
    Resumed {
        tick: u64,
    },
    /// The kernel refused to move hal-sim below rt-core (`priority`): the step ahead is off from `tick` on, and
    /// every tick steps and judges at its wake-up, as without it.
    StepAheadOff {
        tick: u64,
        priority: i32,
    },
    /// A control request was carried out or refused.
    Request {
        ok: bool,
        text: String,
    },
}

/// A corrupted measurement, published in place of the true one until `until_s` (simulated time).
#[derive(Debug, Clone, Copy)]
struct SensorFault {
    motor: usize,
    signal: u64,
    value: f64,
    until_s: f64,
}

impl SensorFault {
    fn apply<const M: usize>(&self, state: &mut MotorState<M>) {
        match self.signal {
            SIGNAL_ANGLE => state.theta[self.motor] = self.value,
            _ => state.omega[self.motor] = self.value,
        }
    }
}

/// A stall at least this long is reported as it happens; shorter ones are counted \[ns\].
pub const STALL_REPORTED_NS: u64 = 1_000_000;

struct Control<const M: usize> {
    pushes: Vec<Push>,
    /// Walls asked for since the last step, for the world to take.
    new_walls: Vec<(crate::chain::Wall, Option<usize>)>,
    /// Hands on URDF robots' tips, as their points came.
    hands: Vec<Hand>,
    /// Insertions, each with its release time.
    inserts: Timeline<f64>,
    sensor_faults: Vec<SensorFault>,
    monitor: DeadlineMonitor,
    period_ns: u64,
    status: HalStatus<M>,
    shutdown: bool,
}

impl<const M: usize> Control<M> {
    /// Carries out one request; `now` is the simulated time of the current tick.
    fn handle(
        &mut self,
        req: &HalRequest,
        now: f64,
        machine: &fbc_model::Machine,
    ) -> Result<String, String> {
        let arms = machine.robots();
        let at = |r: &HalRequest| {
            if r.scheduled == 1 {
                if r.at_s.is_finite() && r.at_s >= 0.0 {
                    Ok(r.at_s.max(now))
                } else {
                    Err(format!("time {} s: must be finite and ≥ 0", r.at_s))
                }
            } else {
                Ok(now)
            }
        };
        match req.op {
            HAL_OP_PUSH => {
                let arm = req.arm as usize;
                if arm >= arms {
                    return Err(match machine.arms() {
                        Some(_) => format!(
                            "arm {}: the robot has {arms} arms ({})",
                            fbc_model::ArmName(arm),
                            machine.robot_names()
                        ),
                        None => format!(
                            "robot {arm}: the machine has {arms} (0 to {}: {})",
                            arms - 1,
                            machine.robot_names()
                        ),
                    });
                }
                let Some(direction) = unit_direction(req.direction) else {
                    return Err("push direction: must be a finite, non-zero vector".into());
                };
                if !(req.peak.is_finite() && req.peak.abs() <= 1e4) {
                    return Err(format!(
                        "push force {} N: must be finite, |F| ≤ 10 kN",
                        req.peak
                    ));
                }
                if !(req.duration_s.is_finite() && req.duration_s > 0.0 && req.duration_s <= 3600.0)
                {
                    return Err(format!(
                        "push duration {} s: must be in (0, 3600]",
                        req.duration_s
                    ));
                }
                let profile = match req.profile {
                    0 => Profile::RaisedCosine,
                    1 => Profile::Constant,
                    p => return Err(format!("push profile code {p}: 0 or 1")),
                };
                let start = at(req)?;
                let push = Push {
                    arm,
                    start,
                    duration: req.duration_s,
                    peak: req.peak,
                    direction,
                    profile,
                };
                self.pushes.push(push);
                Ok(format!(
                    "push on {}{}: {} N for {} s from t = {start:.4} s",
                    if machine.arms().is_some() { "arm " } else { "" },
                    machine.robot_name(arm),
                    req.peak,
                    req.duration_s
                ))
            }
            HAL_OP_CLEAR_PUSHES => {
                let n = self.pushes.len();
                self.pushes.clear();
                Ok(format!("{n} pushes cleared"))
            }
            HAL_OP_WALL => {
                let robot = (req.arm != u64::MAX).then_some(req.arm as usize);
                if machine.urdf().is_none() || robot.is_some_and(|r| r >= arms) {
                    return Err(format!(
                        "wall for robot {}: walls are for URDF robots' tips; this machine's robots are {}",
                        req.arm,
                        machine.robot_names()
                    ));
                }
                let wall = crate::chain::Wall::new(
                    req.position.into(),
                    req.direction.into(),
                    req.stiffness,
                    req.damping,
                )
                .map_err(|e| e.to_string())?;
                self.new_walls.push((wall, robot));
                Ok(format!(
                    "wall through {:?} m, normal {:?}, {} N/m, for {}",
                    req.position,
                    req.direction,
                    req.stiffness,
                    robot.map_or("every robot".to_string(), |r| machine.robot_name(r))
                ))
            }
            HAL_OP_HAND => {
                let robot = req.arm as usize;
                if machine.urdf().is_none() || robot >= arms {
                    return Err(format!(
                        "hand on robot {robot}: hands hold a URDF robot's tip; this machine's robots are {}",
                        machine.robot_names()
                    ));
                }
                let finite = req.position.iter().all(|v| v.is_finite() && v.abs() <= 1.0);
                let spring = [req.stiffness, req.damping]
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0);
                if !(finite && spring && req.at_s.is_finite() && req.at_s > 0.0) {
                    return Err(format!(
                        "hand point at t = {} s, offset {:?} m, {} N/m, {} N·s/m: the time must be finite and > 0, \
                         the offset at most 1 m along each axis, the spring and damping finite and ≥ 0",
                        req.at_s, req.position, req.stiffness, req.damping
                    ));
                }
                let point = (req.at_s, req.position);
                match self.hands.last_mut() {
                    Some(h)
                        if h.robot == robot
                            && h.stiffness == req.stiffness
                            && h.damping == req.damping
                            && h.path.last().is_some_and(|p| p.0 < req.at_s) =>
                    {
                        h.path.push(point)
                    }
                    _ => self.hands.push(Hand {
                        robot,
                        stiffness: req.stiffness,
                        damping: req.damping,
                        path: vec![point],
                    }),
                }
                Ok(format!(
                    "hand on {}: at t = {:.4} s at {:?} m from the tip's start",
                    machine.robot_name(robot),
                    req.at_s,
                    req.position
                ))
            }
            HAL_OP_INSERT => {
                if !(req.release_s.is_finite() && (0.0..=60.0).contains(&req.release_s)) {
                    return Err(format!(
                        "release time {} s: must be in [0, 60]",
                        req.release_s
                    ));
                }
                let t = at(req)?;
                self.inserts.add(t, req.release_s);
                Ok(format!(
                    "object inserted at t = {t:.4} s, released over {} s",
                    req.release_s
                ))
            }
            HAL_OP_RESUME => {
                // the time without a command counts afresh from the tick the drives resume at
                let now_ns = (self.status.tick + 1) * self.period_ns;
                self.monitor
                    .resume(now_ns)
                    .map(|()| "resumed from the safe stop".to_string())
                    .map_err(|e| e.to_string())
            }
            HAL_OP_SENSOR_FAULT => {
                let motor = req.motor as usize;
                if motor >= M {
                    return Err(format!(
                        "motor {motor}: the robot has {M} motors (0 to {})",
                        M - 1
                    ));
                }
                let signal = match req.signal {
                    SIGNAL_ANGLE => "angle",
                    SIGNAL_SPEED => "speed",
                    s => return Err(format!("signal code {s}: 0 (angle) or 1 (speed)")),
                };
                if !(req.duration_s.is_finite() && req.duration_s > 0.0 && req.duration_s <= 3600.0)
                {
                    return Err(format!(
                        "fault duration {} s: must be in (0, 3600]",
                        req.duration_s
                    ));
                }
                let start = at(req)?;
                self.sensor_faults.push(SensorFault {
                    motor,
                    signal: req.signal,
                    value: req.value,
                    until_s: start + req.duration_s,
                });
                Ok(format!(
                    "sensor fault on motor {motor}: its {signal} reads {} until t = {:.4} s",
                    req.value,
                    start + req.duration_s
                ))
            }
            HAL_OP_SHUTDOWN => {
                self.shutdown = true;
                Ok("shutting down".into())
            }
            HAL_OP_STATUS => {
                let s = &self.status;
                Ok(serde_json::json!({
                    "mode": mode_name(mode_code(self.monitor.mode())),
                    "clock": if s.clock == CLOCK_LOCKSTEP { "lockstep" } else { "realtime" },
                    "tick": s.tick,
                    "time_s": s.time_s,
                    "misses": self.monitor.misses(),
                    "consecutive_misses": self.monitor.consecutive(),
                    "safe_stops": self.monitor.safe_stops(),
                    "stop_after_ms": self.monitor.contract().stop_after_ns() as f64 / 1e6,
                    "simulator_stalls": s.stalls,
                    "simulator_stalled_ms": s.stalled_ns as f64 / 1e6,
                    "controller_holds": s.holds,
                    "controller_held_ms": s.held_ns as f64 / 1e6,
                    "object_present": s.object_present == 1,
                    "pushes_scheduled": self.pushes.len(),
                    "inserts_scheduled": self.inserts.len(),
                    "sensor_faults": self.sensor_faults.len(),
                })
                .to_string())
            }
            op => Err(format!("unknown request code {op}")),
        }
    }
}

/// The name of a `HAL_*` mode.
pub fn mode_name(mode: u64) -> &'static str {
    match mode {
        HAL_WAITING => "waiting",
        HAL_RUNNING => "running",
        HAL_SAFE_STOP => "safe-stop",
        _ => "unknown",
    }
}

/// The `HAL_*` code of what the drives do.
fn mode_code(drives: Drives) -> u64 {
    match drives {
        Drives::Braked => HAL_WAITING,
        Drives::Running => HAL_RUNNING,
        Drives::SafeStop => HAL_SAFE_STOP,
    }
}

/// hal-sim's ports.
struct Ports<const M: usize> {
    state: Publisher<MotorState<M>>,
    status: Publisher<HalStatus<M>>,
    torque: Subscriber<TorqueCommand<M>>,
    /// The state's wake-up for rt-core (fbc_process::wake), on a node of its own service type.
    notifier: iceoryx2::port::notifier::Notifier<fbc_process::wake::Service>,
    _wake_node: iceoryx2::node::Node<fbc_process::wake::Service>,
    server: Server<HalRequest>,
    recorder: Option<Subscriber<fbc_contract::RecorderMark>>,
}

impl<const M: usize> Ports<M> {
    /// The newest command received, if any came since the last look.
    fn newest_command(&self) -> Option<TorqueCommand<M>> {
        let mut command = None;
        while let Ok(Some(c)) = self.torque.receive() {
            command = Some(*c);
        }
        command
    }

    /// Publishes the state of this tick (as measured: with any sensor fault applied), notifies, and returns the
    /// publication's stamp.
    fn publish_state(&self, measured: MotorState<M>) -> u64 {
        // The publish stamp is taken just before the send, as the bare ping-pong baseline stamps its ping, so that
        // rt-core's response (this stamp → its command's) and the baseline measure the same interval. Stamped after
        // the send, a spinning rt-core could answer before hal-sim's send returned: a response of "0".
        let mut stamp = monotonic_ns();
        if let Ok(s) = self.state.loan_uninit() {
            let s = s.write_payload(measured);
            stamp = monotonic_ns();
            let _ = s.send();
        }
        let _ = self.notifier.notify();
        stamp
    }
}

/// The simulated machine: the plant, what acts on it, and the drives' contract.
struct Machine<const M: usize> {
    plant: World<M>,
    ctl: Control<M>,
    tau: [f64; M],
    ts: f64,
    tau_max: f64,
    damping: f64,
    clock: u64,
}

impl<const M: usize> Machine<M> {
    /// The torque the drives apply: the command's, or in the safe stop zero torque with velocity damping.
    fn drive_torque(&mut self) {
        if self.ctl.monitor.mode() == Drives::SafeStop {
            let omega = self.plant.state().omega;
            for (o, w) in self.tau.iter_mut().zip(omega) {
                *o = (-self.damping * w).clamp(-self.tau_max, self.tau_max);
            }
        }
    }

    /// Acts on the verdict on the command answering the state of `tick` (`on_time`: that command, if it came);
    /// returns whether the plant steps.
    fn take(
        &mut self,
        verdict: Verdict,
        on_time: Option<TorqueCommand<M>>,
        tick: u64,
        on_event: &mut impl FnMut(HardwareEvent),
    ) -> bool {
        match (verdict, on_time) {
            (Verdict::Braked, _) => return false,
            (Verdict::Engaged, Some(c)) => {
                self.tau = *c.tau;
                self.ctl.status.command_tick = tick;
                on_event(HardwareEvent::Engaged { tick });
            }
            (Verdict::Apply, Some(c)) => {
                self.tau = *c.tau;
                self.ctl.status.command_tick = tick;
            }
            (Verdict::SafeStop { without_ns }, _) => on_event(HardwareEvent::SafeStop {
                tick,
                without_ns,
                misses: self.ctl.monitor.consecutive(),
            }),
            // held, stopped, or (never: the monitor engages and applies only a fresh command) a verdict without
            // its command: the torque in force stays
            _ => {}
        }
        self.drive_torque();
        true
    }

    /// Carries out the insertions due at `tick` (the mid-period rule). Called when the state of `tick` is about
    /// to be published, so that its status shows the object as the in-process runner's record of that tick does,
    /// and again before the step from it, for a request served after that publication.
    fn insert_due(&mut self, tick: u64) {
        while let Some(release_s) = self.ctl.inserts.take_due(tick, self.ts) {
            self.plant.insert_object(release_s);
        }
    }

    /// Advances the world one period from tick `tick` under the torque in force: the insertions due by the middle
    /// of the coming period and the operator's forces at the tick act on it, as in the in-process runner.
    fn step(&mut self, tick: u64) {
        let t = tick as f64 * self.ts;
        self.insert_due(tick);
        for arm in 0..self.plant.machine().robots() {
            let f = force_on(self.plant.machine(), &self.ctl.pushes, arm, t);
            self.plant.set_operator_force(arm, f);
        }
        self.ctl.pushes.retain(|p| !p.is_over(t));
        self.plant.step(&self.tau);
    }

    /// The state of the current tick as published (sampled at `stamp_ns` on the grid) and hal-sim's status beside
    /// it; returns the state's tick and its publication stamp.
    ///
    /// `below_rt_core`: hal-sim runs below rt-core on the CPU they share (the step ahead), so the state's notify
    /// hands the CPU to rt-core at once and what follows it is off the answer's path; the state then goes out
    /// first and the status is built after it. Otherwise whatever hal-sim does between the state's publication
    /// and its sleep delays rt-core's answer on a shared CPU, so the status (14 KB at 48 arms) is written into its
    /// sample before the state goes out and only sent after it.
    fn publish(
        &mut self,
        ports: &Ports<M>,
        grid_ns: u64,
        wake_ns: u64,
        counts: GridCounts,
        below_rt_core: bool,
    ) -> (u64, u64) {
        // what is due at this tick is in its state (requests served since the last publication included)
        self.insert_due(self.plant.state().tick);
        let mut state = self.plant.state();
        state.stamp_ns = grid_ns;
        let drives = self.ctl.monitor.mode();
        state.drives_off = match drives {
            Drives::Running => DRIVES_ON,
            Drives::SafeStop => DRIVES_SAFE_STOP,
            // in lockstep the drives are on from tick 0: hal-sim does not step without the command anyway
            Drives::Braked if self.clock == CLOCK_LOCKSTEP => DRIVES_ON,
            Drives::Braked => DRIVES_BRAKED,
        };
        let mut measured = state;
        let now_s = state.tick as f64 * self.ts;
        self.ctl.sensor_faults.retain(|f| f.until_s > now_s);
        for f in &self.ctl.sensor_faults {
            f.apply(&mut measured);
        }
        let status = match below_rt_core {
            true => None,
            false => self.status_sample(ports, &state, grid_ns, wake_ns, counts),
        };
        let stamp = ports.publish_state(measured);
        let status = match below_rt_core {
            true => self.status_sample(ports, &state, grid_ns, wake_ns, counts),
            false => status,
        };
        self.ctl.status.stamp_ns = stamp;
        if let Some(mut s) = status {
            s.payload_mut().stamp_ns = stamp;
            let _ = s.send();
        }
        (state.tick, stamp)
    }

    /// hal-sim's status at the state `state` (the true one, before any sensor fault), written into a loaned
    /// sample; `None` if no sample could be loaned.
    fn status_sample(
        &mut self,
        ports: &Ports<M>,
        state: &MotorState<M>,
        grid_ns: u64,
        wake_ns: u64,
        counts: GridCounts,
    ) -> Option<SampleMut<HalStatus<M>>> {
        let object_present = self
            .plant
            .arms()
            .is_some_and(|p| p.truth().object_position.is_some());
        let drives = self.ctl.monitor.mode();
        let monitor = &self.ctl.monitor;
        let st = &mut self.ctl.status;
        st.tick = state.tick;
        st.deadline_ns = grid_ns;
        st.wake_ns = wake_ns;
        st.mode = match drives {
            Drives::Braked if self.clock == CLOCK_LOCKSTEP => HAL_RUNNING,
            d => mode_code(d),
        };
        st.misses = monitor.misses();
        st.consecutive_misses = monitor.consecutive();
        st.safe_stops = monitor.safe_stops();
        st.stop_after_ns = monitor.contract().stop_after_ns();
        st.clock = self.clock;
        st.stalls = counts.stalls;
        st.stalled_ns = counts.stalled_ns;
        st.holds = counts.holds;
        st.held_ns = counts.held_ns;
        st.object_present = object_present as u64;
        st.time_s = state.tick as f64 * self.ts;
        st.theta = *state.theta;
        st.omega = *state.omega;
        st.tau_applied = self.tau;
        st.normal = [0.0; M];
        for (o, n) in st.normal.iter_mut().zip(self.plant.normal_forces()) {
            *o = *n;
        }
        st.tip_operator = [0.0; M];
        st.tip_contact = [0.0; M];
        if let Some(c) = self.plant.chains() {
            for i in 0..c.robots().len().min(M / 3) {
                let (f, w) = (c.operator_force(i), c.contact_force(i));
                st.tip_operator[3 * i..3 * i + 3].copy_from_slice(f.as_slice());
                st.tip_contact[3 * i..3 * i + 3].copy_from_slice(w.as_slice());
            }
        }
        ports
            .status
            .loan_uninit()
            .ok()
            .map(|s| s.write_payload(*st))
    }

    /// Serves the control requests waiting.
    fn serve(&mut self, ports: &Ports<M>, on_event: &mut impl FnMut(HardwareEvent)) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = ports.state.update_connections();
        while let Ok(Some(active)) = ports.server.receive() {
            let request = *active;
            let was_safe = self.ctl.monitor.mode() == Drives::SafeStop;
            let result = self
                .ctl
                .handle(&request, self.ctl.status.time_s, self.plant.machine());
            let (ok, text) = match result {
                Ok(t) => (true, t),
                Err(t) => (false, t),
            };
            if ok && request.op == HAL_OP_HAND {
                self.plant.set_hands(self.ctl.hands.clone());
            }
            for (wall, robot) in self.ctl.new_walls.drain(..) {
                self.plant.add_wall(wall, robot);
            }
            if let Ok(r) = active.loan_uninit() {
                let _ = r.write_payload(TextReply::new(ok, &text)).send();
            }
            if request.op != HAL_OP_STATUS {
                on_event(HardwareEvent::Request {
                    ok,
                    text: text.clone(),
                });
            }
            if was_safe && self.ctl.monitor.mode() == Drives::Running {
                on_event(HardwareEvent::Resumed {
                    tick: self.ctl.status.tick,
                });
            }
        }
    }

    fn over(&self, duration: Option<f64>) -> bool {
        let tick = self.ctl.status.tick;
        duration.is_some_and(|d| tick as f64 * self.ts >= d - 0.5 * self.ts)
    }
}

/// Runs hal-sim until `stop` is set, a shutdown request, or `duration`.
pub fn run<const M: usize>(
    instance: &Instance,
    params: PlantParams,
    settings: &HardwareSettings,
    stop: &AtomicBool,
    mut on_event: impl FnMut(HardwareEvent),
) -> Result<HardwareSummary, HardwareError> {
    if !(settings.rate_hz.is_finite() && (100.0..=100_000.0).contains(&settings.rate_hz)) {
        return Err(HardwareError::Settings(format!(
            "rate {} Hz: must be 100 to 100000",
            settings.rate_hz
        )));
    }
    let period_ns = fbc_timing::period_ns(settings.rate_hz);
    let contract = settings
        .stop_after
        .contract(period_ns)
        .map_err(|e| HardwareError::Settings(e.to_string()))?;
    if !(settings.damping.is_finite() && settings.damping >= 0.0) {
        return Err(HardwareError::Settings(format!(
            "damping {}: must be finite and ≥ 0",
            settings.damping
        )));
    }
    if params.machine.motors() != M {
        return Err(HardwareError::Settings(format!(
            "the plant has {} motors; this hal-sim is built for {M}",
            params.machine.motors()
        )));
    }
    if let Clock::Lockstep { pace, .. } = settings.clock {
        Pace::new(pace, period_ns, 0).map_err(|e| HardwareError::Settings(e.to_string()))?;
    }
    let ts = 1.0 / settings.rate_hz;
    let node = instance.node("hal-sim")?;
    let wake_node = instance.wake_node("hal-sim-wake")?;
    let recorder = match settings.clock {
        Clock::Lockstep { recorder: true, .. } => Some(
            instance
                .recorder_mark(&node)?
                .subscriber_builder()
                .create()
                .map_err(|e| instance.port_error("recorder-mark subscriber", e))?,
        ),
        _ => None,
    };
    let ports = Ports::<M> {
        state: instance
            .motor_state::<M>(&node)?
            .publisher_builder()
            .create()
            .map_err(|e| instance.port_error("motor-state publisher", e))?,
        status: instance
            .hal_status::<M>(&node)?
            .publisher_builder()
            .create()
            .map_err(|e| instance.port_error("status publisher", e))?,
        torque: instance
            .torque::<M>(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| instance.port_error("torque subscriber", e))?,
        notifier: instance
            .state_wake(&wake_node)?
            .notifier_builder()
            .create()
            .map_err(|e| instance.port_error("state-wake notifier", e))?,
        _wake_node: wake_node,
        server: instance
            .hal_control(&node)?
            .server_builder()
            .create()
            .map_err(|e| instance.port_error("control server", e))?,
        recorder,
    };

    let tau_max = params.motors.tau_max;
    let plant = World::<M>::new(params, ts, settings.sum_speed)
        .map_err(|e| HardwareError::Settings(e.to_string()))?;
    let grant = platform::apply_realtime(&settings.realtime);
    // The step ahead needs hal-sim at SCHED_FIFO, above the priority it waits at.
    let ahead_at = match (settings.step_ahead, &grant.priority) {
        (Some(wait), Some(Ok(own))) if wait < *own => Some(AheadPriorities { own: *own, wait }),
        _ => None,
    };
    let shortfalls = grant.shortfalls();
    if !shortfalls.is_empty() && !settings.allow_degraded {
        return Err(HardwareError::Degraded(shortfalls.join("; ")));
    }
    on_event(HardwareEvent::Ready {
        grant,
        contract,
        period_ns,
    });
    let clock = match settings.clock {
        Clock::Realtime => CLOCK_REALTIME,
        Clock::Lockstep { .. } => CLOCK_LOCKSTEP,
    };
    let mut machine = Machine {
        plant,
        ctl: Control::<M> {
            pushes: Vec::new(),
            new_walls: Vec::new(),
            hands: Vec::new(),
            inserts: Timeline::new(),
            sensor_faults: Vec::new(),
            monitor: DeadlineMonitor::new(contract),
            period_ns,
            status: HalStatus::zeroed(),
            shutdown: false,
        },
        tau: [0.0; M],
        ts,
        tau_max,
        damping: settings.damping,
        clock,
    };
    let LoopCounts {
        iterations,
        work_sum,
        work_max,
        grid: counts,
        steps_ahead,
    } = match settings.clock {
        Clock::Realtime => realtime(
            &mut machine,
            &ports,
            settings,
            ahead_at,
            stop,
            &mut on_event,
        ),
        Clock::Lockstep { pace, .. } => {
            lockstep(&mut machine, &ports, settings, pace, stop, &mut on_event)
        }
    };
    let monitor = &machine.ctl.monitor;
    Ok(HardwareSummary {
        ticks: machine.ctl.status.tick,
        misses: monitor.misses(),
        safe_stops: monitor.safe_stops(),
        stalls: counts.stalls,
        stalled_ns: counts.stalled_ns,
        longest_stall_ns: counts.longest_stall_ns,
        holds: counts.holds,
        held_ns: counts.held_ns,
        work_mean_ns: work_sum / iterations.max(1),
        work_max_ns: work_max,
        steps_ahead,
        integrator_steps: machine.plant.integrator_steps(),
    })
}

/// What a loop counted: its iterations, the sum and maximum of the plant's steps, the grid's counts, and the ticks
/// stepped ahead.
struct LoopCounts {
    iterations: u64,
    work_sum: u64,
    work_max: u64,
    grid: GridCounts,
    steps_ahead: u64,
}

/// The priorities of the step ahead ([`HardwareSettings::step_ahead`]): hal-sim's own, and the one it waits for the
/// command at.
#[derive(Debug, Clone, Copy)]
struct AheadPriorities {
    own: i32,
    wait: i32,
}

/// The realtime clock's loop.
///
/// With the step ahead ([`HardwareSettings::step_ahead`]), hal-sim waits for the command answering the state it
/// has just published below rt-core's priority, so that rt-core, above it on the CPU they share, answers first;
/// with the command there it goes back to its own priority, steps the plant, and sleeps until the tick, where the
/// next state is ready. Without a command by [`StepAhead`]'s time, with the drives not running, or for a state
/// published less than half a period before its deadline ([`StepAhead::may_wait`]), the tick does as it always did:
/// it judges the command at the wake-up (holding for the controller if it must), steps, and publishes. Either way
/// the plant steps the same (k, k+1] under the torque the contract gives, and a command counts only if it came by
/// the deadline.
fn realtime<const M: usize>(
    m: &mut Machine<M>,
    ports: &Ports<M>,
    settings: &HardwareSettings,
    mut ahead_at: Option<AheadPriorities>,
    stop: &AtomicBool,
    on_event: &mut impl FnMut(HardwareEvent),
) -> LoopCounts {
    let period_ns = m.ctl.period_ns;
    let mut grid = WallGrid::start(monotonic_ns(), period_ns);
    let ahead = StepAhead::for_period(period_ns);
    let mut published_tick = 0u64;
    let mut published_ns = 0u64;
    let (mut iteration, mut steps_ahead) = (0u64, 0u64);
    // whether hal-sim runs at the step ahead's wait priority, below rt-core
    let mut below = false;
    let (mut work_sum, mut work_max) = (0u64, 0u64);
    let mut timed_step = |m: &mut Machine<M>, tick: u64| {
        let t0 = monotonic_ns();
        m.step(tick);
        let ns = monotonic_ns() - t0;
        work_sum += ns;
        work_max = work_max.max(ns);
    };
    loop {
        let mut stepped = false;
        if let Some(p) = ahead_at
            && m.ctl.monitor.mode() == Drives::Running
            && ahead.may_wait(published_ns, grid.deadline_ns())
        {
            // normally hal-sim came to the tick below rt-core already (below)
            if !below && !lower(p, published_tick, &mut ahead_at, on_event) {
                continue;
            }
            let command = loop {
                if let Some(c) = ports.newest_command().filter(|c| c.tick == published_tick) {
                    break Some((c, monotonic_ns()));
                }
                if !ahead.keep_waiting(monotonic_ns(), grid.deadline_ns()) {
                    break None;
                }
                std::hint::spin_loop();
            };
            // the step at hal-sim's own priority: rt-core, waking for the next state, must not preempt it
            platform::set_fifo_priority(p.own);
            below = false;
            if let Some((c, seen_ns)) = command {
                // Below rt-core, hal-sim sees the command only once rt-core leaves the CPU, after its telemetry;
                // the drive samples at the deadline, so the command's own send stamp decides. One sent after the
                // deadline is a miss, stricter than at the wake-up (which comes after the deadline by hal-sim's
                // own lateness).
                let fresh =
                    StepAhead::on_time(c.sent_ns, seen_ns, published_ns, grid.deadline_ns());
                // judged at the instant the drives apply it, as at the tick
                let verdict = m.ctl.monitor.judge((published_tick + 1) * period_ns, fresh);
                if m.take(verdict, fresh.then_some(c), published_tick, on_event) {
                    timed_step(m, published_tick);
                }
                stepped = true;
                steps_ahead += 1;
            }
        }
        // Requests are served after the step ahead, off the answer's path: one served here acts from the next
        // step, as one served just after the publication did before the step ahead.
        if iteration.is_multiple_of(settings.control_every.max(1)) {
            m.serve(ports, on_event);
        }
        if let Some(p) = ahead_at
            && stepped
        {
            // The next state is ready, and rt-core blocks until it comes: hal-sim can wait for the tick below
            // rt-core already, so that the state's notify hands the CPU straight to rt-core, and no priority
            // change lies between the tick and the answer. It wakes a little before the tick and publishes at it,
            // so that its own timer lateness is not taken out of rt-core's period either.
            below = lower(p, published_tick + 1, &mut ahead_at, on_event);
            platform::sleep_until_ns(grid.deadline_ns().saturating_sub(ahead.lead_ns()));
            while monotonic_ns() < grid.deadline_ns() {
                std::hint::spin_loop();
            }
        } else {
            platform::sleep_until_ns(grid.deadline_ns());
        }
        let wake = monotonic_ns();
        let before = grid.stalled_ns();
        if stepped {
            // judged already: the grid only counts a stall
            grid.on_wake(wake, published_ns, true);
            report_stall(&grid, before, published_tick, on_event);
        } else {
            let command = ports.newest_command();
            let on_time = command.filter(|c| c.tick == published_tick);
            // Only a running drive judges a command; braked or stopped, there is nothing to wait for.
            let judged = m.ctl.monitor.mode() != Drives::Running || on_time.is_some();
            let wake_verdict = grid.on_wake(wake, published_ns, judged);
            report_stall(&grid, before, published_tick, on_event);
            if let Wake::Wait { .. } = wake_verdict {
                continue;
            }
            // the instant the command is applied at, on the simulated world's clock
            let now_ns = (published_tick + 1) * period_ns;
            let verdict = m.ctl.monitor.judge(now_ns, on_time.is_some());
            if m.take(verdict, on_time, published_tick, on_event) {
                timed_step(m, published_tick);
            }
        }
        (published_tick, published_ns) =
            m.publish(ports, grid.deadline_ns(), wake, grid.counts(), below);
        iteration += 1;
        if stop.load(Ordering::Relaxed) || m.ctl.shutdown || m.over(settings.duration) {
            break;
        }
        let before = grid.stalled_ns();
        grid.advance(monotonic_ns());
        report_stall(&grid, before, published_tick, on_event);
    }
    LoopCounts {
        iterations: iteration,
        work_sum,
        work_max,
        grid: grid.counts(),
        steps_ahead,
    }
}

/// Moves hal-sim below rt-core for the step ahead; whether the kernel took it. If it did not, the step ahead is
/// off for good (`ahead_at` emptied): above a blocked-out rt-core, hal-sim's poll would take the answer's time.
fn lower(
    p: AheadPriorities,
    tick: u64,
    ahead_at: &mut Option<AheadPriorities>,
    on_event: &mut impl FnMut(HardwareEvent),
) -> bool {
    if platform::set_fifo_priority(p.wait) {
        return true;
    }
    *ahead_at = None;
    on_event(HardwareEvent::StepAheadOff {
        tick,
        priority: p.wait,
    });
    false
}

/// Reports the stall the last grid call found, if it lasted [`STALL_REPORTED_NS`] or more (`before`: the grid's
/// stalled time before the call).
fn report_stall(grid: &WallGrid, before: u64, tick: u64, on_event: &mut impl FnMut(HardwareEvent)) {
    let ns = grid.stalled_ns() - before;
    if ns >= STALL_REPORTED_NS {
        on_event(HardwareEvent::Stalled { tick, ns });
    }
}

/// How often a lockstep wait serves control requests and looks at the stop flag \[ns\].
const LOCKSTEP_SERVE_NS: u64 = 1_000_000;

/// The lockstep clock's loop (`fbc_timing::lockstep`).
fn lockstep<const M: usize>(
    m: &mut Machine<M>,
    ports: &Ports<M>,
    settings: &HardwareSettings,
    pace: Option<f64>,
    stop: &AtomicBool,
    on_event: &mut impl FnMut(HardwareEvent),
) -> LoopCounts {
    let period_ns = m.ctl.period_ns;
    let window = RecorderWindow::new(RECORDER_WINDOW);
    // checked in `run`
    let pace = Pace::new(pace, period_ns, monotonic_ns())
        .unwrap_or_else(|_| Pace::new(None, period_ns, 0).expect("no pace is always a pace"));
    let mut mark: Option<fbc_contract::RecorderMark> = None;
    let mut iteration = 0u64;
    let (mut work_sum, mut work_max) = (0u64, 0u64);
    let now = monotonic_ns();
    let (mut published_tick, _) = m.publish(ports, now, now, GridCounts::default(), false);
    m.serve(ports, on_event);
    'ticks: loop {
        // 1. The command answering the state published.
        let mut patience = Patience::start(monotonic_ns());
        let mut served = monotonic_ns();
        let command = loop {
            if let Some(c) = ports.newest_command().filter(|c| c.tick == published_tick) {
                break c;
            }
            let now = monotonic_ns();
            if now - served >= LOCKSTEP_SERVE_NS {
                served = now;
                m.serve(ports, on_event);
                if stop.load(Ordering::Relaxed) || m.ctl.shutdown {
                    break 'ticks;
                }
            }
            if patience.run_out(now) {
                on_event(HardwareEvent::Waiting {
                    tick: published_tick,
                    peer: "rt-core",
                });
            }
            std::thread::yield_now();
        };
        let wake = monotonic_ns();
        // Always fresh: the world waited for it. So the drives engage or apply it, and never brake (a braked
        // drive engages on a fresh command); in a safe stop they keep damping, as in real time.
        let verdict = m.ctl.monitor.judge((published_tick + 1) * period_ns, true);
        if m.take(verdict, Some(command), published_tick, on_event) {
            m.step(published_tick);
        }
        // 2. The pace, and the recorder's window, before the next state goes out.
        let next = published_tick + 1;
        if let Some(at) = pace.not_before_ns(next) {
            platform::sleep_until_ns(at);
        }
        if let Some(sub) = &ports.recorder {
            let mut patience = Patience::start(monotonic_ns());
            loop {
                while let Ok(Some(m)) = sub.receive() {
                    mark = Some(*m);
                }
                if window.allows(next, mark.map(|m| m.read_up_to))
                    && mark.is_none_or(|m| next <= m.last_tick)
                {
                    break;
                }
                let now = monotonic_ns();
                if patience.run_out(now) {
                    on_event(HardwareEvent::Waiting {
                        tick: next,
                        peer: "the recorder",
                    });
                }
                if stop.load(Ordering::Relaxed) {
                    break 'ticks;
                }
                std::thread::yield_now();
            }
        }
        let grid_ns = monotonic_ns();
        let stamp;
        (published_tick, stamp) = m.publish(ports, grid_ns, wake, GridCounts::default(), false);
        work_sum += stamp - wake;
        work_max = work_max.max(stamp - wake);
        iteration += 1;
        if iteration.is_multiple_of(settings.control_every.max(1)) {
            m.serve(ports, on_event);
        }
        if stop.load(Ordering::Relaxed) || m.ctl.shutdown || m.over(settings.duration) {
            break;
        }
    }
    // lockstep has no grid: nothing stalls or holds, and nothing steps ahead of a tick it waits for anyway
    LoopCounts {
        iterations: iteration,
        work_sum,
        work_max,
        grid: GridCounts::default(),
        steps_ahead: 0,
    }
}
