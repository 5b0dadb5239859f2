//! The supervisor daemon (`supervisor run`): the soft loop over iceoryx2.
//!
//! Every plan period it reads the latest motor state, rebuilds the plan at it ([`SoftLoop::refresh`]) and publishes
//! it on `fbc/plan` — history 1, so the latest wins and an rt-core that starts late or restarts gets the current
//! plan at once. It serves `supervisor/cli`: step changes (bumpless, at once or at a simulated time), status and
//! shutdown. A request it cannot carry out gets an error reply and changes nothing.
//!
//! A daemon that starts while an rt-core is running (the previous supervisor died) takes over: the step and the
//! plan version come from rt-core's telemetry, the references are latched at the measured state, and plan
//! numbering continues above the running version.
//!
//! In lockstep ([`DaemonSettings::lockstep`], `fbc_timing::lockstep`) the daemon acts at the ticks the in-process
//! runner's soft loop acts at — every plan period, and where a step change is due — on the state of that tick and
//! rt-core's telemetry of the tick before, and publishes after each plan its word for rt-core: the plan in force
//! from that tick, and the next tick it acts at. A request to switch "now" acts at that next tick.

use crate::excitation::Excitation;
use crate::plan::PlanBuilder;
use crate::soft_loop::SoftLoop;
use fbc_contract::{
    CLI_OP_SHUTDOWN, CLI_OP_STATUS, CLI_OP_STEP, CliRequest, HalStatus, LockstepWord, MotorState,
    Plan, Telemetry, TextReply,
};
use fbc_process::ipc::{Instance, IpcError, Publisher, Server, Subscriber};
use fbc_process::platform::{self, monotonic_ns};
use fbc_timing::lockstep::Patience;
use fbc_timing::{PlanCadence, Timeline};
use iceoryx2::port::update_connections::UpdateConnections;
use serde_json::json;
use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};

/// How the daemon runs.
#[derive(Debug, Clone)]
pub struct DaemonSettings {
    /// Step to start in, unless a running rt-core says otherwise.
    pub initial_step: u32,
    /// A new plan every this long \[s\].
    pub plan_period_s: f64,
    /// The control rate the plans are built for \[Hz\] (hal-sim's clock).
    pub rate_hz: f64,
    /// Act at the in-process runner's ticks, in lockstep with hal-sim and rt-core.
    pub lockstep: bool,
    /// The identification's excitation (docs/calibration.md), run from the start in its own step; the builder's
    /// role must be the one [`Excitation::for_role`] returned with it. A daemon that takes over a running rt-core
    /// does not excite.
    pub excitation: Option<Excitation>,
}

/// Why the daemon could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{0}")]
    Settings(String),
    #[error("cannot build the first plan: {0}")]
    FirstPlan(String),
}

/// Something the daemon tells the user about.
#[derive(Debug, Clone, PartialEq)]
pub enum DaemonEvent {
    WaitingForState,
    Started {
        step: u32,
        first_version: u64,
        took_over: bool,
    },
    Switched {
        step: u32,
        t: f64,
    },
    /// A request was refused or a scheduled switch failed.
    Refused(String),
    /// The first refused refresh after a run of good ones (a singular pose, say): the plan in force stays.
    RefreshRefused(String),
    /// Lockstep: `peer` has kept the supervisor waiting at tick `tick` for a second of wall-clock time.
    Waiting {
        tick: u64,
        peer: &'static str,
    },
}

struct Daemon<const M: usize> {
    builder: PlanBuilder,
    soft: Option<SoftLoop<M>>,
    state: Option<MotorState<M>>,
    tel: Option<Telemetry<M>>,
    hal: Option<HalStatus<M>>,
    /// Step switches to come, each at its simulated time.
    scheduled: Timeline<u32>,
    lockstep: bool,
    published_version: u64,
    published_ns: u64,
    publishes: u64,
    refresh_failing: bool,
    ts: f64,
}

impl<const M: usize> Daemon<M> {
    fn t(&self) -> f64 {
        self.state.map_or(0.0, |s| s.tick as f64 * self.ts)
    }

    fn switch(&mut self, step: u32) -> Result<String, String> {
        self.builder.role().step(step)?;
        let (Some(soft), Some(state)) = (self.soft.as_mut(), self.state) else {
            return Err("no motor state yet: hal-sim is not running".into());
        };
        let tau_reac = self.tel.map_or([0.0; M], |t| *t.tau_reac);
        let t = state.tick as f64 * self.ts;
        soft.switch_step(step, &state, &tau_reac, t)
            .map_err(|e| format!("step {step}: {e}"))?;
        Ok(format!("step {step} in force from t = {t:.4} s"))
    }

    fn handle(&mut self, req: &CliRequest, events: &mut impl FnMut(DaemonEvent)) -> (bool, String) {
        match req.op {
            CLI_OP_STEP => {
                let Ok(step) = u32::try_from(req.step) else {
                    return (false, format!("step {}: no such step", req.step));
                };
                if let Err(e) = self.builder.role().step(step) {
                    return (false, e);
                }
                if req.scheduled == 1 {
                    if !(req.at_s.is_finite() && req.at_s >= 0.0) {
                        return (
                            false,
                            format!("time {} s: must be finite and ≥ 0", req.at_s),
                        );
                    }
                    self.scheduled.add(req.at_s, step);
                    return (
                        true,
                        format!("step {step} scheduled for t = {:.4} s", req.at_s),
                    );
                }
                if self.lockstep {
                    // in lockstep the soft loop acts only at its ticks: "now" is the next of them
                    self.scheduled.add(self.t(), step);
                    return (
                        true,
                        format!(
                            "step {step} at the soft loop's next tick after t = {:.4} s (lockstep)",
                            self.t()
                        ),
                    );
                }
                match self.switch(step) {
                    Ok(text) => {
                        events(DaemonEvent::Switched { step, t: self.t() });
                        (true, text)
                    }
                    Err(e) => (false, e),
                }
            }
            CLI_OP_STATUS => (true, self.status_text()),
            CLI_OP_SHUTDOWN => (true, "shutting down".into()),
            op => (false, format!("unknown request code {op}")),
        }
    }

    /// The status as JSON that fits one reply: the newest events, as many as fit (the counters count them all);
    /// where even none do, the functions a limit displaces and not the others (at 288 motors the list of every
    /// function alone is twice a reply, and a cut reply is not JSON: `supervisor status` and rt-launch's
    /// summary lost the whole status).
    fn status_text(&self) -> String {
        let mut events = 64;
        loop {
            let text = self.status(events, true).to_string();
            if text.len() <= fbc_contract::REPLY_BYTES {
                return text;
            }
            if events == 0 {
                return self.status(0, false).to_string();
            }
            events /= 2;
        }
    }

    /// `every_function`: list every function of the step, or only those displaced (and how many are left out).
    fn status(&self, max_events: usize, every_function: bool) -> serde_json::Value {
        let role = self.builder.role();
        let now = monotonic_ns();
        let step = self.soft.as_ref().map(|s| s.step());
        let subs = self.soft.as_ref().map(|s| s.substitutions()).unwrap_or(&[]);
        let step_functions = step
            .and_then(|id| role.step(id).ok())
            .map(|s| s.functions.len());
        let functions = step
            .and_then(|id| role.step(id).ok())
            .map(|s| {
                s.functions
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| every_function || subs.iter().any(|sub| sub.row == *i))
                    .map(|(i, f)| {
                        let by = subs.iter().find(|sub| sub.row == i).map(|sub| {
                            let l = &role.limits[sub.limit];
                            json!({
                                    "limit": l.name,
                                    "variable": l.variable_text,
                                    "bound": l.bound_on(sub.side),
                            "unit": l.variable.unit(),
                                    "unit": l.variable.unit(),
                                    "law": if l.variable.is_speed() { "PLV" } else { "PLP" },
                                })
                        });
                        json!({
                            "name": f.name,
                            "coordinate": f.coordinate_text,
                            "law": f.law.abbreviation(),
                            "priority": f.priority,
                            "displaced_by": by,
                        })
                    })
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        let plan = self.soft.as_ref().map(|s| {
            let p = s.plan();
            json!({
                "version": p.header.version,
                "age_ms": (now.saturating_sub(self.published_ns)) as f64 / 1e6,
                "rank": p.certificate.rank,
                "functions": p.certificate.functions,
                "condition": p.certificate.condition,
                "sigma_min": p.certificate.sigma_min,
                "certificate": if p.header.certificate == fbc_contract::CERTIFICATE_BOUND { "bound" } else { "exact" },
                "form": if p.header.form == fbc_contract::PLAN_FACTORED { "factored" } else { "dense" },
                "build_us": s.build_times_us().last(),
                "linearised_tick": p.header.linearised_tick,
            })
        });
        let stats = self.soft.as_ref().map(|s| {
            let st = s.stats();
            json!({
                "plans_built": st.plans_built,
                "plans_refused": st.plans_refused,
                "rank_min": st.rank_min,
                "condition_min": st.condition_min,
                "condition_max": st.condition_max,
                "published": self.publishes,
                "substitutions": st.substitutions,
                "refusals": st.refusals,
                "releases": st.releases,
                "plan_build_us": crate::soft_loop::Quantiles::of(s.build_times_us()),
            })
        });
        let exceptions = self.soft.as_ref().map(|s| {
            let active: Vec<_> = s
                .substitutions()
                .iter()
                .map(|sub| {
                    let l = &role.limits[sub.limit];
                    json!({
                        "limit": l.name,
                        "variable": l.variable_text,
                        "bound": l.bound_on(sub.side),
                        "unit": l.variable.unit(),
                        "displaced": step
                            .and_then(|id| role.step(id).ok())
                            .map(|st| st.functions[sub.row].name.clone()),
                    })
                })
                .collect();
            let events = s.events();
            // the newest events; the counters above count them all
            let recent = &events[events.len().saturating_sub(max_events)..];
            json!({
                "rule": role.policy.rule.name(),
                "limits": role.limits.iter().map(|l| json!({
                    "name": l.name,
                    "variable": l.variable_text,
                    "bound": format!("{:?}", l.bound),
                    "unit": l.variable.unit(),
                    "hysteresis": l.hysteresis,
                })).collect::<Vec<_>>(),
                "active": active,
                "events": serde_json::to_value(recent).unwrap_or_default(),
            })
        });
        let rt = self.tel.map(|t| {
            json!({
                "plan_version": t.plan_version,
                "step": t.step,
                "tick": t.tick,
                "plans_refused": t.plans_refused,
                "heap_allocs": t.heap_allocs,
                "active_limits": t.active_limits,
                "age_ms": now.saturating_sub(t.command_stamp_ns) as f64 / 1e6,
            })
        });
        let hal = self.hal.map(|h| {
            json!({
                "mode": match h.mode {
                    fbc_contract::HAL_WAITING => "waiting",
                    fbc_contract::HAL_RUNNING => "running",
                    fbc_contract::HAL_SAFE_STOP => "safe-stop",
                    _ => "unknown",
                },
                "tick": h.tick,
                "time_s": h.time_s,
                "deadline_misses": h.misses,
                "safe_stops": h.safe_stops,
            })
        });
        json!({
            "role": role.name,
            "role_origin": role.origin,
            "steps": role.steps.iter().map(|s| s.id).collect::<Vec<_>>(),
            "step": step,
            "scheduled": self.scheduled.iter().map(|(at_s, step)| json!({"step": step, "at_s": at_s})).collect::<Vec<_>>(),
            "functions_omitted": step_functions.unwrap_or(0) - functions.len(),
            "functions": functions,
            "plan": plan,
            "soft_loop": stats,
            "exceptions": exceptions,
            "rt_core": rt,
            "hal_sim": hal,
        })
    }
}

/// How often the daemon looks for a CLI request between two plan periods [ns].
const CLI_POLL_NS: u64 = 200_000;

/// Sleeps until `deadline_ns` in slices of `slice_ns`, and returns early, with `true`, once `ready` says so.
fn sleep_until_or(deadline_ns: u64, slice_ns: u64, mut ready: impl FnMut() -> bool) -> bool {
    loop {
        if ready() {
            return true;
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            return false;
        }
        platform::sleep_until_ns(deadline_ns.min(now + slice_ns));
    }
}

/// The daemon's ports.
struct Ports<const M: usize> {
    state: Subscriber<MotorState<M>>,
    tel: Subscriber<Telemetry<M>>,
    hal: Subscriber<HalStatus<M>>,
    plan: PlanPublisher<M>,
    plan_event: iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>,
    server: Server<CliRequest>,
    word: Option<Publisher<LockstepWord>>,
}

impl<const M: usize> Daemon<M> {
    /// Takes the newest state, telemetry and hal-sim status that came.
    fn receive(&mut self, ports: &Ports<M>) {
        while let Ok(Some(s)) = ports.state.receive() {
            self.state = Some(*s);
        }
        while let Ok(Some(s)) = ports.tel.receive() {
            self.tel = Some(*s);
        }
        while let Ok(Some(s)) = ports.hal.receive() {
            self.hal = Some(*s);
        }
    }

    /// Answers the CLI requests waiting; returns (a step was switched at once, shutdown was asked for).
    fn serve(&mut self, ports: &Ports<M>, on_event: &mut impl FnMut(DaemonEvent)) -> (bool, bool) {
        let (mut switched, mut shutdown) = (false, false);
        while let Ok(Some(active)) = ports.server.receive() {
            let req = *active;
            let (ok, text) = self.handle(&req, on_event);
            if req.op == CLI_OP_STEP && ok && req.scheduled == 0 && !self.lockstep {
                switched = true;
            }
            if !ok {
                on_event(DaemonEvent::Refused(text.clone()));
            }
            if req.op == CLI_OP_SHUTDOWN {
                shutdown = true;
            }
            if let Ok(r) = active.loan_uninit() {
                let _ = r.write_payload(TextReply::new(ok, &text)).send();
            }
        }
        (switched, shutdown)
    }

    /// The scheduled switches due at `tick`, in time order; whether one was made.
    fn switch_due(&mut self, tick: u64, on_event: &mut impl FnMut(DaemonEvent)) -> bool {
        let mut switched = false;
        while let Some(step) = self.scheduled.take_due(tick, self.ts) {
            let t = tick as f64 * self.ts;
            match self.switch(step) {
                Ok(_) => {
                    switched = true;
                    on_event(DaemonEvent::Switched { step, t });
                }
                Err(e) => on_event(DaemonEvent::Refused(e)),
            }
        }
        switched
    }

    /// Rebuilds the plan at the newest state (unless a switch just built one).
    fn refresh(&mut self, on_event: &mut impl FnMut(DaemonEvent)) {
        let (Some(soft), Some(state)) = (self.soft.as_mut(), self.state) else {
            return;
        };
        let t = state.tick as f64 * self.ts;
        let tau_reac = self.tel.map_or([0.0; M], |t| *t.tau_reac);
        match soft.refresh(&state, &tau_reac, t) {
            Ok(_) => self.refresh_failing = false,
            Err(e) => {
                if !self.refresh_failing {
                    on_event(DaemonEvent::RefreshRefused(e.to_string()));
                }
                self.refresh_failing = true;
            }
        }
    }

    /// Publishes the plan in force if it is new; otherwise pushes the history to subscribers that joined since
    /// (docs/design.md, "iceoryx2").
    fn publish(&mut self, ports: &Ports<M>) {
        let Some(soft) = self.soft.as_ref() else {
            return;
        };
        let plan = soft.plan();
        if plan.header.version != self.published_version {
            if ports.plan.send(plan) {
                self.published_version = plan.header.version;
                self.published_ns = monotonic_ns();
                self.publishes += 1;
                // wakes rt-core's plan-intake thread; without it, the thread finds the plan within its fallback
                // wait (a millisecond)
                let _ = ports.plan_event.notify();
            }
        } else {
            let _ = ports.plan.publisher.update_connections();
        }
    }
}

/// The plan publisher, with the shared-memory samples it has written a whole plan into (by address).
///
/// A `Plan<288>` is 2.2 MB, of which a factored plan uses about 250 KB (its dense matrices carry nothing:
/// [`Plan::assign_active`]). Written whole at the soft loop's 1 kHz, the copy was a quarter of the supervisor's CPU
/// time at 48 arms, on a machine whose other CPU runs the hard loop (docs/timing.md). iceoryx2 hands out a sample's
/// memory as uninitialised, as it must for a first use; a sample this publisher has written a whole plan into
/// before holds one still (subscribers only read), so the next plan need only replace its active fields. The
/// addresses are this publisher's samples, so they live beside it.
struct PlanPublisher<const M: usize> {
    publisher: Publisher<Plan<M>>,
    written: RefCell<Vec<usize>>,
}

impl<const M: usize> PlanPublisher<M> {
    /// Beyond this many samples (the service has a few: its history, buffers and loans), plans are written whole.
    const LIMIT: usize = 64;

    fn new(publisher: Publisher<Plan<M>>) -> Self {
        PlanPublisher {
            publisher,
            written: RefCell::new(Vec::new()),
        }
    }

    /// Sends `plan`: its active fields into a sample that holds a whole plan already, else the whole plan. False
    /// if no sample could be loaned or the send failed.
    fn send(&self, plan: &Plan<M>) -> bool {
        let Ok(mut sample) = self.publisher.loan_uninit() else {
            return false;
        };
        let address = sample.payload().as_ptr() as usize;
        let mut written = self.written.borrow_mut();
        let sample = if written.contains(&address) {
            // SAFETY: this publisher wrote a whole `Plan<M>` into this sample before (below), and since then only
            // this publisher has written to it (subscribers only read): it holds a valid plan.
            let mut sample = unsafe { sample.assume_init() };
            sample.payload_mut().assign_active(plan);
            sample
        } else {
            // SAFETY: `plan` is a valid plan and the sample's memory is its own, as large and aligned as a plan:
            // copied in place, not through a 2-MB temporary on the stack.
            unsafe { std::ptr::copy_nonoverlapping(plan, sample.payload_mut().as_mut_ptr(), 1) };
            if written.len() < Self::LIMIT {
                written.push(address);
            }
            // SAFETY: written whole just above.
            unsafe { sample.assume_init() }
        };
        sample.send().is_ok()
    }
}

/// Runs the daemon until `stop` is set or a shutdown request.
pub fn run<const M: usize>(
    instance: &Instance,
    builder: PlanBuilder,
    settings: &DaemonSettings,
    stop: &AtomicBool,
    mut on_event: impl FnMut(DaemonEvent),
) -> Result<(), DaemonError> {
    let period_ns = (settings.plan_period_s * 1e9).round();
    if !(period_ns.is_finite() && (1e5..=1e9).contains(&period_ns)) {
        return Err(DaemonError::Settings(format!(
            "plan period {} s: must be 0.1 ms to 1 s",
            settings.plan_period_s
        )));
    }
    if builder.role().motors() != M {
        return Err(DaemonError::Settings(format!(
            "the role has {} motors; this supervisor is built for {M}",
            builder.role().motors()
        )));
    }
    builder
        .role()
        .step(settings.initial_step)
        .map_err(DaemonError::Settings)?;
    let cadence = PlanCadence::new(settings.plan_period_s, builder.sample_period_s())
        .map_err(|e| DaemonError::Settings(e.to_string()))?;
    let period_ns = period_ns as u64;
    let node = instance.node("supervisor")?;
    let ports = Ports::<M> {
        state: instance
            .motor_state::<M>(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| instance.port_error("motor-state subscriber", e))?,
        tel: instance
            .telemetry::<M>(&node)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| instance.port_error("telemetry subscriber", e))?,
        hal: instance
            .hal_status::<M>(&node)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| instance.port_error("hal-status subscriber", e))?,
        plan: PlanPublisher::new(
            instance
                .plan::<M>(&node)?
                .publisher_builder()
                .create()
                .map_err(|e| instance.port_error("plan publisher", e))?,
        ),
        plan_event: instance
            .plan_event(&node)?
            .notifier_builder()
            .create()
            .map_err(|e| instance.port_error("plan-event notifier", e))?,
        server: instance
            .supervisor_cli(&node)?
            .server_builder()
            .create()
            .map_err(|e| instance.port_error("command server", e))?,
        word: match settings.lockstep {
            true => Some(
                instance
                    .lockstep_word(&node)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| instance.port_error("lockstep-word publisher", e))?,
            ),
            false => None,
        },
    };

    let mut d = Daemon::<M> {
        ts: builder.sample_period_s(),
        builder,
        soft: None,
        state: None,
        tel: None,
        hal: None,
        scheduled: Timeline::new(),
        lockstep: settings.lockstep,
        published_version: 0,
        published_ns: 0,
        publishes: 0,
        refresh_failing: false,
    };
    on_event(DaemonEvent::WaitingForState);
    if settings.lockstep {
        lockstep(&mut d, &ports, settings, cadence, stop, &mut on_event)
    } else {
        realtime(&mut d, &ports, settings, period_ns, stop, &mut on_event)
    }
}

/// The soft loop on the wall clock: a plan every period from the newest state.
fn realtime<const M: usize>(
    d: &mut Daemon<M>,
    ports: &Ports<M>,
    settings: &DaemonSettings,
    period_ns: u64,
    stop: &AtomicBool,
    on_event: &mut impl FnMut(DaemonEvent),
) -> Result<(), DaemonError> {
    let mut deadline = monotonic_ns();
    let mut shutdown = false;
    let mut waited = 0u32;
    let mut woke_early = false;
    while !stop.load(Ordering::Relaxed) && !shutdown {
        if !woke_early {
            deadline += period_ns;
        }
        // A CLI request is answered at once, not at the next period: a step change then reaches rt-core within a
        // poll slice plus one build, rather than within up to a whole plan period (which made `supervisor step`
        // take 1.65 ms at the median and up to 10.6 ms on a noisy host, against the 2 ms it is allowed).
        // Until the soft loop runs (the first state, the bounded wait for a running rt-core's telemetry), requests
        // wait for the period as before: that phase does not take them, and would otherwise spin on them.
        let answer_early = d.soft.is_some();
        woke_early = sleep_until_or(deadline, CLI_POLL_NS.min(period_ns), || {
            answer_early && ports.server.has_requests().unwrap_or(false)
        });
        let now = monotonic_ns();
        if now > deadline + 10 * period_ns {
            deadline = now;
        }
        d.receive(ports);
        let mut switched = false;
        // hal-sim running means an rt-core is answering it with a plan: take that rt-core over rather than start
        // afresh, so wait (a bounded time) for its telemetry, which may arrive a period after the state.
        let answered = d.hal.is_none_or(|h| h.mode == fbc_contract::HAL_RUNNING);
        if d.soft.is_none() && d.state.is_some() && d.tel.is_none() && answered && waited < 200 {
            waited += 1;
            continue;
        }
        if let Some(state) = d.state {
            if d.soft.is_none() {
                start(d, settings, &state, on_event)?;
                switched = true;
            }
            switched |= d.switch_due(state.tick, on_event);
        }
        let (now_switched, asked_shutdown) = d.serve(ports, on_event);
        switched |= now_switched;
        shutdown |= asked_shutdown;
        if d.state.is_none() {
            continue;
        }
        if !switched {
            d.refresh(on_event);
        }
        d.publish(ports);
    }
    Ok(())
}

/// Starts the soft loop at `state`: afresh in the initial step, or taking over from a running rt-core (its step and
/// plan version, if its telemetry reports them).
fn start<const M: usize>(
    d: &mut Daemon<M>,
    settings: &DaemonSettings,
    state: &MotorState<M>,
    on_event: &mut impl FnMut(DaemonEvent),
) -> Result<(), DaemonError> {
    let t = state.tick as f64 * d.ts;
    let (step, first_version, took_over) = match d.tel {
        Some(tel) if tel.plan_version > 0 && !settings.lockstep => {
            (tel.step as u32, tel.plan_version + 1, true)
        }
        _ => (settings.initial_step, 1, false),
    };
    let step = if d.builder.role().step(step).is_ok() {
        step
    } else {
        settings.initial_step
    };
    let soft = match d.tel {
        Some(tel) if took_over && tel.step as u32 == step => {
            SoftLoop::<M>::take_over(d.builder.clone(), step, state, &tel, t, first_version)
        }
        _ => SoftLoop::<M>::start_at_version(d.builder.clone(), step, state, t, first_version),
    }
    .map_err(|e| DaemonError::FirstPlan(e.to_string()))?;
    let mut soft = soft;
    if let Some(ex) = settings.excitation.as_ref().filter(|_| !took_over) {
        soft.set_excitation(ex.clone());
    }
    d.soft = Some(soft);
    on_event(DaemonEvent::Started {
        step,
        first_version,
        took_over,
    });
    Ok(())
}

/// How often a lockstep wait answers CLI requests \[ns\].
const LOCKSTEP_SERVE_NS: u64 = 1_000_000;

/// The soft loop in lockstep: at each of the in-process runner's soft-loop ticks, the plan it would build, and the
/// word for rt-core.
fn lockstep<const M: usize>(
    d: &mut Daemon<M>,
    ports: &Ports<M>,
    settings: &DaemonSettings,
    cadence: PlanCadence,
    stop: &AtomicBool,
    on_event: &mut impl FnMut(DaemonEvent),
) -> Result<(), DaemonError> {
    let mut action = 0u64;
    loop {
        // The state of the action tick, and (after tick 0) rt-core's telemetry of the tick before: the RFOB's
        // estimate the in-process runner's soft loop has when it acts at that tick.
        let mut patience = Patience::start(monotonic_ns());
        let mut served = 0u64;
        loop {
            d.receive(ports);
            let state_ok = d.state.is_some_and(|s| s.tick == action);
            let tel_ok = action == 0 || d.tel.is_some_and(|t| t.tick + 1 == action);
            if state_ok && tel_ok {
                break;
            }
            if let Some(s) = d.state
                && s.tick > action
            {
                return Err(DaemonError::Settings(format!(
                    "lockstep: hal-sim published tick {} while the supervisor was to act at tick {action}: is \
                     hal-sim in lockstep too (hal-sim run --clock lockstep)?",
                    s.tick
                )));
            }
            let now = monotonic_ns();
            if now - served >= LOCKSTEP_SERVE_NS {
                served = now;
                if d.serve(ports, on_event).1 || stop.load(Ordering::Relaxed) {
                    return Ok(());
                }
                // the plan and the word to an rt-core that joined since (history 1, docs/design.md, "iceoryx2")
                let _ = ports.plan.publisher.update_connections();
                if let Some(w) = &ports.word {
                    let _ = w.update_connections();
                }
            }
            if patience.run_out(now) {
                let peer = if state_ok {
                    "rt-core's telemetry"
                } else {
                    "hal-sim"
                };
                on_event(DaemonEvent::Waiting { tick: action, peer });
            }
            std::thread::yield_now();
        }
        let state = d.state.expect("waited for");
        let mut switched = false;
        if d.soft.is_none() {
            start(d, settings, &state, on_event)?;
        }
        switched |= d.switch_due(action, on_event);
        if !switched && cadence.refresh_due(action) {
            d.refresh(on_event);
        }
        d.publish(ports);
        let next = cadence.next_action_after(action, &d.scheduled, d.ts);
        let version = d.soft.as_ref().map_or(0, |s| s.plan().header.version);
        if let Some(word) = &ports.word
            && let Ok(s) = word.loan_uninit()
        {
            let _ = s
                .write_payload(LockstepWord {
                    tick: action,
                    plan_version: version,
                    next_tick: next,
                    reserved: 0,
                })
                .send();
        }
        action = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::role::{Role, paper_pattern_toml};

    /// The plan builder of the paper's role for `arms` arms, at 10 kHz.
    fn paper_builder(arms: usize) -> PlanBuilder {
        let role =
            Role::from_toml(&paper_pattern_toml(arms), "the paper's role for N arms").unwrap();
        PlanBuilder::new(role, 1e-4).unwrap()
    }

    /// Plans of both forms, in turns, through the plan service's few samples: each arrives whole (it validates
    /// and hashes as sent), though after a sample's first plan only the active form is written into it.
    #[test]
    fn plans_written_by_their_active_form_arrive_whole() {
        const M: usize = 72;
        let builder = paper_builder(12);
        let plans = [
            crate::plan::FormChoice::Dense,
            crate::plan::FormChoice::Factored,
        ]
        .map(|f| builder.clone().with_form(f).build_nominal::<M>(1).unwrap());
        assert_eq!(plans[0].header.form, fbc_contract::PLAN_DENSE);
        assert_eq!(plans[1].header.form, fbc_contract::PLAN_FACTORED);
        let instance = Instance::new(&format!("t{}-written", std::process::id())).unwrap();
        let node = instance.node("test").unwrap();
        let service = instance.plan::<M>(&node).unwrap();
        let publisher = PlanPublisher::new(service.publisher_builder().create().unwrap());
        let subscriber = service.subscriber_builder().create().unwrap();
        // dense, factored, factored, dense, ...: every sample sees both forms in turn, each over the other
        for version in 1..=24u64 {
            let mut plan = plans[(version % 4 / 2) as usize].clone();
            plan.header.version = version;
            plan.seal();
            assert!(publisher.send(&plan), "version {version} sent");
            let got = subscriber.receive().unwrap().expect("the plan sent");
            assert_eq!(got.validate(), Ok(()), "version {version}");
            assert_eq!(
                got.header.checksum, plan.header.checksum,
                "version {version}"
            );
            assert_eq!(got.compute_checksum(), plan.compute_checksum());
        }
        let seen = publisher.written.borrow().len();
        drop((subscriber, publisher, service, node));
        instance.remove_management_segment();
        assert!(seen < 24, "samples are reused: {seen} seen");
        assert_eq!(instance.leftover_files(), Vec::<std::path::PathBuf>::new());
    }

    /// At 288 motors the status with every function does not fit one reply; the one sent is whole JSON, with
    /// the soft loop's counters, and says how many functions it left out.
    #[test]
    fn a_288_motor_status_is_whole_json() {
        const M: usize = 288;
        let builder = paper_builder(48);
        let mut state = MotorState::<M>::zeroed();
        state
            .theta
            .copy_from_slice(&builder.role().machine.nominal_motor_angles());
        let soft = SoftLoop::<M>::start(builder.clone(), 1, &state, 0.0).unwrap();
        let d = Daemon::<M> {
            builder,
            soft: Some(soft),
            state: Some(state),
            tel: None,
            hal: None,
            scheduled: Timeline::default(),
            lockstep: false,
            published_version: 0,
            published_ns: 0,
            publishes: 0,
            refresh_failing: false,
            ts: 1e-4,
        };
        assert!(d.status(0, true).to_string().len() > fbc_contract::REPLY_BYTES);
        let text = d.status_text();
        assert!(
            text.len() <= fbc_contract::REPLY_BYTES,
            "{} bytes",
            text.len()
        );
        let v: serde_json::Value = serde_json::from_str(&text).expect("whole JSON");
        assert_eq!(v["functions_omitted"], 288);
        assert!(v["soft_loop"]["plans_built"].as_u64().unwrap() >= 1);
        assert_eq!(v["plan"]["form"], "factored");
    }
}
