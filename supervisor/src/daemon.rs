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

use crate::plan::PlanBuilder;
use crate::soft_loop::SoftLoop;
use iceoryx2::port::update_connections::UpdateConnections;
use rt_core::abi::{
    CLI_OP_SHUTDOWN, CLI_OP_STATUS, CLI_OP_STEP, CliRequest, HalStatus, MotorState, Telemetry,
    TextReply,
};
use rt_core::ipc::{Instance, IpcError};
use rt_core::platform::{self, monotonic_ns};
use serde_json::json;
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
}

struct Scheduled {
    step: u32,
    at_s: f64,
}

struct Daemon<const M: usize> {
    builder: PlanBuilder,
    soft: Option<SoftLoop<M>>,
    state: Option<MotorState<M>>,
    tel: Option<Telemetry<M>>,
    hal: Option<HalStatus<M>>,
    scheduled: Vec<Scheduled>,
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
                    self.scheduled.push(Scheduled {
                        step,
                        at_s: req.at_s,
                    });
                    return (
                        true,
                        format!("step {step} scheduled for t = {:.4} s", req.at_s),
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

    /// The status as JSON that fits one reply: the newest events, as many as fit (the counters count them all).
    fn status_text(&self) -> String {
        let mut events = 64;
        loop {
            let text = self.status(events).to_string();
            if text.len() <= rt_core::abi::REPLY_BYTES || events == 0 {
                return text;
            }
            events /= 2;
        }
    }

    fn status(&self, max_events: usize) -> serde_json::Value {
        let role = self.builder.role();
        let now = monotonic_ns();
        let step = self.soft.as_ref().map(|s| s.step());
        let functions = step
            .and_then(|id| role.step(id).ok())
            .map(|s| {
                let subs = self.soft.as_ref().map(|s| s.substitutions()).unwrap_or(&[]);
                s.functions
                    .iter()
                    .enumerate()
                    .map(|(i, f)| {
                        let by = subs.iter().find(|sub| sub.row == i).map(|sub| {
                            let l = &role.limits[sub.limit];
                            json!({
                                "limit": l.name,
                                "variable": l.variable_text,
                                "bound": l.bound_on(sub.side),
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
                    rt_core::abi::HAL_WAITING => "waiting",
                    rt_core::abi::HAL_RUNNING => "running",
                    rt_core::abi::HAL_SAFE_STOP => "safe-stop",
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
            "scheduled": self.scheduled.iter().map(|s| json!({"step": s.step, "at_s": s.at_s})).collect::<Vec<_>>(),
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
    let period_ns = period_ns as u64;
    let node = instance.node("supervisor")?;
    let state_sub = instance
        .motor_state::<M>(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| instance.port_error("motor-state subscriber", e))?;
    let tel_sub = instance
        .telemetry::<M>(&node)?
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| instance.port_error("telemetry subscriber", e))?;
    let hal_sub = instance
        .hal_status::<M>(&node)?
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| instance.port_error("hal-status subscriber", e))?;
    let plan_pub = instance
        .plan::<M>(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| instance.port_error("plan publisher", e))?;
    let plan_notifier = instance
        .plan_event(&node)?
        .notifier_builder()
        .create()
        .map_err(|e| instance.port_error("plan-event notifier", e))?;
    let server = instance
        .supervisor_cli(&node)?
        .server_builder()
        .create()
        .map_err(|e| instance.port_error("command server", e))?;

    let mut d = Daemon::<M> {
        ts: builder.sample_period_s(),
        builder,
        soft: None,
        state: None,
        tel: None,
        hal: None,
        scheduled: Vec::new(),
        published_version: 0,
        published_ns: 0,
        publishes: 0,
        refresh_failing: false,
    };
    on_event(DaemonEvent::WaitingForState);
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
            answer_early && server.has_requests().unwrap_or(false)
        });
        let now = monotonic_ns();
        if now > deadline + 10 * period_ns {
            deadline = now;
        }
        while let Ok(Some(s)) = state_sub.receive() {
            d.state = Some(*s);
        }
        while let Ok(Some(s)) = tel_sub.receive() {
            d.tel = Some(*s);
        }
        while let Ok(Some(s)) = hal_sub.receive() {
            d.hal = Some(*s);
        }
        let mut switched = false;
        // hal-sim running means an rt-core is answering it with a plan: take that rt-core over rather than start
        // afresh, so wait (a bounded time) for its telemetry, which may arrive a period after the state.
        let answered = d.hal.is_none_or(|h| h.mode == rt_core::abi::HAL_RUNNING);
        if d.soft.is_none() && d.state.is_some() && d.tel.is_none() && answered && waited < 200 {
            waited += 1;
            continue;
        }
        if let Some(state) = d.state {
            let t = state.tick as f64 * d.ts;
            if d.soft.is_none() {
                // Take over from a running rt-core: its step and plan version, if it reports them.
                let (step, first_version, took_over) = match d.tel {
                    Some(tel) if tel.plan_version > 0 => {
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
                    Some(tel) if took_over && tel.step as u32 == step => SoftLoop::<M>::take_over(
                        d.builder.clone(),
                        step,
                        &state,
                        &tel,
                        t,
                        first_version,
                    ),
                    _ => SoftLoop::<M>::start_at_version(
                        d.builder.clone(),
                        step,
                        &state,
                        t,
                        first_version,
                    ),
                }
                .map_err(|e| DaemonError::FirstPlan(e.to_string()))?;
                d.soft = Some(soft);
                switched = true;
                on_event(DaemonEvent::Started {
                    step,
                    first_version,
                    took_over,
                });
            }
            // Scheduled switches that are due, in time order.
            d.scheduled.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
            while d
                .scheduled
                .first()
                .is_some_and(|s| s.at_s <= t + 0.5 * d.ts)
            {
                let s = d.scheduled.remove(0);
                match d.switch(s.step) {
                    Ok(_) => {
                        switched = true;
                        on_event(DaemonEvent::Switched { step: s.step, t });
                    }
                    Err(e) => on_event(DaemonEvent::Refused(e)),
                }
            }
        }
        while let Ok(Some(active)) = server.receive() {
            let req = *active;
            let (ok, text) = d.handle(&req, &mut on_event);
            if req.op == CLI_OP_STEP && ok && req.scheduled == 0 {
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
        let Some(state) = d.state else { continue };
        let t = state.tick as f64 * d.ts;
        if let Some(soft) = d.soft.as_mut() {
            if !switched {
                let tau_reac = d.tel.map_or([0.0; M], |t| *t.tau_reac);
                match soft.refresh(&state, &tau_reac, t) {
                    Ok(_) => d.refresh_failing = false,
                    Err(e) => {
                        if !d.refresh_failing {
                            on_event(DaemonEvent::RefreshRefused(e.to_string()));
                        }
                        d.refresh_failing = true;
                    }
                }
            }
            let plan = soft.plan();
            if plan.header.version != d.published_version {
                if let Ok(s) = plan_pub.loan_uninit()
                    && s.write_payload(*plan).send().is_ok()
                {
                    d.published_version = plan.header.version;
                    d.published_ns = monotonic_ns();
                    d.publishes += 1;
                    // wakes rt-core's plan-intake thread; without it, the thread finds the plan within its
                    // fallback wait (a millisecond)
                    let _ = plan_notifier.notify();
                }
            } else {
                // Nothing new: still push the history to subscribers that joined since (NOTES-iceoryx2.md §1).
                let _ = plan_pub.update_connections();
            }
        }
    }
    Ok(())
}
