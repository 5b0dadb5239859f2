//! The plant as hardware: the hal-sim process's loop.
//!
//! An absolute-time clock (`clock_nanosleep`, `TIMER_ABSTIME`) ticks at the control rate. At tick k+1 it takes the
//! command that answers the state of tick k, advances the plant one period under it, and publishes the state of
//! tick k+1 with its time stamp. The plant is thereby the sampled-data system of the in-process runner: the torque
//! computed from state k acts over (k, k+1], as on a drive that applies a command on arrival, so both modes simulate
//! the same machine.
//!
//! Deadline accounting follows libfranka's contract: a command that is missing or answers an older state is a miss;
//! the last torque is held. After `max_misses` consecutive misses the drives go to a safe stop — zero torque and
//! velocity damping — and stay there until told to resume. Before the first command the brakes are on: the plant
//! stays at tick 0, whose state is republished every period, so a system whose processes start in any order begins
//! from the same instant.

use crate::operator::{Profile, Push, force_on};
use crate::params::PlantParams;
use crate::plant::Plant;
use iceoryx2::port::update_connections::UpdateConnections;
use rt_core::abi::{
    DRIVES_BRAKED, DRIVES_ON, DRIVES_SAFE_STOP, HAL_OP_CLEAR_PUSHES, HAL_OP_INSERT, HAL_OP_PUSH,
    HAL_OP_RESUME, HAL_OP_SENSOR_FAULT, HAL_OP_SHUTDOWN, HAL_OP_STATUS, HAL_RUNNING, HAL_SAFE_STOP,
    HAL_WAITING, HalRequest, HalStatus, MotorState, SIGNAL_ANGLE, SIGNAL_SPEED, TextReply,
};
use rt_core::ipc::{Instance, IpcError};
use rt_core::model::ArmName;
use rt_core::platform::{self, RealtimeGrant, RealtimeRequest, monotonic_ns};
use std::sync::atomic::{AtomicBool, Ordering};

/// How hal-sim runs.
#[derive(Debug, Clone)]
pub struct HardwareSettings {
    /// Clock rate \[Hz\].
    pub rate_hz: f64,
    /// Consecutive misses that trigger the safe stop.
    pub max_misses: u32,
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
}

impl Default for HardwareSettings {
    fn default() -> Self {
        HardwareSettings {
            rate_hz: 10_000.0,
            max_misses: 20,
            sum_speed: 0.0,
            damping: 0.05,
            realtime: RealtimeRequest::default(),
            allow_degraded: false,
            duration: None,
            control_every: 10,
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
    /// Wake-ups more than half a period late.
    pub late_wakeups: u64,
    /// Mean and longest time from wake-up to the state's publication (the plant's step) \[ns\].
    pub work_mean_ns: u64,
    pub work_max_ns: u64,
}

/// Something hal-sim tells the user about.
#[derive(Debug, Clone, PartialEq)]
pub enum HardwareEvent {
    Ready(RealtimeGrant),
    /// The first command arrived: the brakes are off.
    Engaged {
        tick: u64,
    },
    SafeStop {
        tick: u64,
        misses: u32,
    },
    Resumed {
        tick: u64,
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

struct Control<const M: usize> {
    pushes: Vec<Push>,
    inserts: Vec<(f64, f64)>,
    sensor_faults: Vec<SensorFault>,
    mode: u64,
    status: HalStatus<M>,
    shutdown: bool,
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

impl<const M: usize> Control<M> {
    /// Carries out one request; `now` is the simulated time of the current tick.
    fn handle(&mut self, req: &HalRequest, now: f64, arms: usize) -> Result<String, String> {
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
                    return Err(format!(
                        "arm {}: the robot has {arms} arms (A to {})",
                        ArmName(arm),
                        ArmName(arms - 1)
                    ));
                }
                let norm = req.direction.iter().map(|d| d * d).sum::<f64>().sqrt();
                if !(finite(&req.direction) && norm > 1e-9) {
                    return Err("push direction: must be a finite, non-zero vector".into());
                }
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
                    direction: req.direction.map(|d| d / norm),
                    profile,
                };
                self.pushes.push(push);
                Ok(format!(
                    "push on arm {}: {} N for {} s from t = {start:.4} s",
                    ArmName(arm),
                    req.peak,
                    req.duration_s
                ))
            }
            HAL_OP_CLEAR_PUSHES => {
                let n = self.pushes.len();
                self.pushes.clear();
                Ok(format!("{n} pushes cleared"))
            }
            HAL_OP_INSERT => {
                if !(req.release_s.is_finite() && (0.0..=60.0).contains(&req.release_s)) {
                    return Err(format!(
                        "release time {} s: must be in [0, 60]",
                        req.release_s
                    ));
                }
                let t = at(req)?;
                self.inserts.push((t, req.release_s));
                Ok(format!(
                    "object inserted at t = {t:.4} s, released over {} s",
                    req.release_s
                ))
            }
            HAL_OP_RESUME => {
                if self.mode == HAL_SAFE_STOP {
                    self.mode = HAL_RUNNING;
                    self.status.consecutive_misses = 0;
                    Ok("resumed from the safe stop".into())
                } else {
                    Err("not in the safe stop: nothing to resume".into())
                }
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
                    "mode": mode_name(self.mode),
                    "tick": s.tick,
                    "time_s": s.time_s,
                    "misses": s.misses,
                    "consecutive_misses": s.consecutive_misses,
                    "safe_stops": s.safe_stops,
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
    if settings.max_misses == 0 {
        return Err(HardwareError::Settings(
            "--max-misses must be at least 1".into(),
        ));
    }
    if !(settings.damping.is_finite() && settings.damping >= 0.0) {
        return Err(HardwareError::Settings(format!(
            "damping {}: must be finite and ≥ 0",
            settings.damping
        )));
    }
    if params.robot.arms * 6 != M {
        return Err(HardwareError::Settings(format!(
            "the plant has {} arms ({} motors); this hal-sim is built for {M} motors",
            params.robot.arms,
            params.robot.arms * 6
        )));
    }
    let ts = 1.0 / settings.rate_hz;
    let period_ns = (1e9 / settings.rate_hz).round() as u64;
    let robot = params.robot.clone();
    let arms = robot.arms;
    let tau_max = params.motors.tau_max;
    let node = instance.node("hal-sim")?;
    let state_pub = instance
        .motor_state::<M>(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| instance.port_error("motor-state publisher", e))?;
    let status_pub = instance
        .hal_status::<M>(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| instance.port_error("status publisher", e))?;
    let torque_sub = instance
        .torque::<M>(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| instance.port_error("torque subscriber", e))?;
    let notifier = instance
        .state_event(&node)?
        .notifier_builder()
        .create()
        .map_err(|e| instance.port_error("state-event notifier", e))?;
    let server = instance
        .hal_control(&node)?
        .server_builder()
        .create()
        .map_err(|e| instance.port_error("control server", e))?;

    let mut plant = Plant::<M>::new(params, ts, settings.sum_speed);
    let grant = platform::apply_realtime(&settings.realtime);
    let shortfalls = grant.shortfalls();
    if !shortfalls.is_empty() && !settings.allow_degraded {
        return Err(HardwareError::Degraded(shortfalls.join("; ")));
    }
    on_event(HardwareEvent::Ready(grant));

    let mut ctl = Control::<M> {
        pushes: Vec::new(),
        inserts: Vec::new(),
        sensor_faults: Vec::new(),
        mode: HAL_WAITING,
        status: HalStatus::zeroed(),
        shutdown: false,
    };
    let mut tau = [0.0; M];
    let mut late_wakeups = 0u64;
    let mut published_tick = 0u64;
    let mut deadline = monotonic_ns() + period_ns;
    let mut iteration = 0u64;
    let (mut work_sum, mut work_max) = (0u64, 0u64);
    loop {
        platform::sleep_until_ns(deadline);
        let wake = monotonic_ns();
        if wake > deadline + period_ns / 2 {
            late_wakeups += 1;
        }
        let mut command = None;
        while let Ok(Some(c)) = torque_sub.receive() {
            command = Some(*c);
        }
        let on_time = command.filter(|c| c.tick == published_tick);
        let t = published_tick as f64 * ts;
        let mut advance = true;
        match ctl.mode {
            HAL_WAITING => match on_time {
                Some(c) => {
                    tau = *c.tau;
                    ctl.mode = HAL_RUNNING;
                    on_event(HardwareEvent::Engaged {
                        tick: published_tick,
                    });
                }
                None => advance = false,
            },
            HAL_RUNNING => match on_time {
                Some(c) => {
                    tau = *c.tau;
                    ctl.status.consecutive_misses = 0;
                    ctl.status.command_tick = c.tick;
                }
                None => {
                    ctl.status.misses += 1;
                    ctl.status.consecutive_misses += 1;
                    if ctl.status.consecutive_misses >= settings.max_misses as u64 {
                        ctl.mode = HAL_SAFE_STOP;
                        ctl.status.safe_stops += 1;
                        on_event(HardwareEvent::SafeStop {
                            tick: published_tick,
                            misses: settings.max_misses,
                        });
                    }
                }
            },
            _ => {}
        }
        if ctl.mode == HAL_SAFE_STOP {
            let omega = plant.state().omega;
            for (o, w) in tau.iter_mut().zip(omega) {
                *o = (-settings.damping * w).clamp(-tau_max, tau_max);
            }
        }
        if advance {
            // Events due by the middle of the coming period act on it, as in the in-process runner.
            let mut k = 0;
            while k < ctl.inserts.len() {
                if ctl.inserts[k].0 <= t + 0.5 * ts {
                    let (_, release) = ctl.inserts.swap_remove(k);
                    plant.insert_object(release);
                } else {
                    k += 1;
                }
            }
            for arm in 0..arms {
                plant.set_operator_force(arm, force_on(&robot, &ctl.pushes, arm, t));
            }
            ctl.pushes.retain(|p| !p.is_over(t));
            plant.step(&tau);
        }
        let mut state = plant.state();
        published_tick = state.tick;
        // The state's stamp is its sampling instant on the clock's grid, so a reader can predict the next one
        // (rt-core's hybrid wait) however late this one was published; the publish time goes into the status.
        state.stamp_ns = deadline;
        state.drives_off = match ctl.mode {
            HAL_RUNNING => DRIVES_ON,
            HAL_SAFE_STOP => DRIVES_SAFE_STOP,
            _ => DRIVES_BRAKED,
        };
        // The publish stamp is taken just before the send, as the bare ping-pong baseline stamps its ping, so that
        // rt-core's response (this stamp → its command's) and the baseline measure the same interval. Stamped after
        // the send, a spinning rt-core could answer before hal-sim's send returned: a response of "0".
        let mut measured = state;
        let now_s = state.tick as f64 * ts;
        ctl.sensor_faults.retain(|f| f.until_s > now_s);
        for f in &ctl.sensor_faults {
            f.apply(&mut measured);
        }
        let mut stamp = monotonic_ns();
        if let Ok(s) = state_pub.loan_uninit() {
            let s = s.write_payload(measured);
            stamp = monotonic_ns();
            let _ = s.send();
        }
        work_sum += stamp - wake;
        work_max = work_max.max(stamp - wake);
        let _ = notifier.notify();
        let truth = plant.truth();
        let st = &mut ctl.status;
        st.tick = state.tick;
        st.deadline_ns = deadline;
        st.wake_ns = wake;
        st.stamp_ns = stamp;
        st.mode = ctl.mode;
        st.object_present = truth.object_position.is_some() as u64;
        st.time_s = state.tick as f64 * ts;
        st.theta = *state.theta;
        st.omega = *state.omega;
        st.tau_applied = tau;
        st.normal = [0.0; M];
        for (o, n) in st.normal.iter_mut().zip(&truth.normal_force) {
            *o = *n;
        }
        if let Ok(s) = status_pub.loan_uninit() {
            let _ = s.write_payload(*st).send();
        }

        iteration += 1;
        if iteration.is_multiple_of(settings.control_every.max(1)) {
            let _ = state_pub.update_connections();
            while let Ok(Some(active)) = server.receive() {
                let request = *active;
                let was_safe = ctl.mode == HAL_SAFE_STOP;
                let result = ctl.handle(&request, ctl.status.time_s, arms);
                let (ok, text) = match result {
                    Ok(t) => (true, t),
                    Err(t) => (false, t),
                };
                if let Ok(r) = active.loan_uninit() {
                    let _ = r.write_payload(TextReply::new(ok, &text)).send();
                }
                if request.op != HAL_OP_STATUS {
                    on_event(HardwareEvent::Request {
                        ok,
                        text: text.clone(),
                    });
                }
                if was_safe && ctl.mode == HAL_RUNNING {
                    on_event(HardwareEvent::Resumed {
                        tick: published_tick,
                    });
                }
            }
        }
        let over = settings
            .duration
            .is_some_and(|d| published_tick as f64 * ts >= d - 0.5 * ts);
        if stop.load(Ordering::Relaxed) || ctl.shutdown || over {
            break;
        }
        deadline += period_ns;
        // A deadline already passed by more than a period (the VM was descheduled) is not caught up tick by tick:
        // the clock moves on from now, and the gap shows as wake-up lateness and misses.
        let now = monotonic_ns();
        if now > deadline + period_ns {
            deadline = now + period_ns;
        }
    }
    Ok(HardwareSummary {
        ticks: published_tick,
        misses: ctl.status.misses,
        safe_stops: ctl.status.safe_stops,
        late_wakeups,
        work_mean_ns: work_sum / iteration.max(1),
        work_max_ns: work_max,
    })
}
