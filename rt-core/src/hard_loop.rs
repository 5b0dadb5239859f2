//! The rt-core process: the kernel's cycle in a loop over iceoryx2.
//!
//! Per tick: wait for the motor state (spin, hybrid or event), run [`cycle`], publish the command and a telemetry
//! record, and take the newest plan if one came (so plans change only between cycles). Everything that can
//! allocate, block or print — opening ports, the real-time set-up, waiting for the first plan, reporting — happens
//! before the loop, on the reporter thread, which reads the loop's atomics, or on the plan-intake thread, which
//! receives and validates the supervisor's plans and hands them over through a [`PlanSlots`] triple buffer.
//!
//! The loop never panics on input: a non-finite state gives the kernel's safe output, a refused plan leaves the
//! old plan in force, a failed publish is counted. What the state stream means — new, skipped, silent, restarted —
//! is [`fbc_timing::StateWatch`]'s to decide: a hal-sim silent for [`HardLoopSettings::stale_after_s`] is gone;
//! rt-core then stops answering, says so, and re-primes its observers from the first state of a hal-sim that
//! comes back.
//!
//! In lockstep ([`HardLoopSettings::lockstep`], `fbc_timing::lockstep`) the loop polls for each state, and at the
//! ticks the supervisor acts at it waits for the supervisor's word and the plan it names before the cycle, so
//! that every cycle runs the plan the in-process runner's would.

use crate::plan_intake::{PlanReader, PlanSlots, PlanWriter};
use crate::rt_alloc;
use fbc_contract::{MotorState, Plan, PlanError, Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use fbc_process::ipc::{Instance, IpcError};
use fbc_process::platform::{self, RealtimeGrant, RealtimeRequest, monotonic_ns};
use fbc_sync::spsc::{Consumer, Producer, Ring};
use fbc_timing::lockstep::Patience;
use fbc_timing::{StateWatch, WordGate};
use iceoryx2::port::update_connections::UpdateConnections;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// How the loop waits for the next motor state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStrategy {
    /// Poll the subscriber without pause: lowest latency, a whole CPU, and at SCHED_FIFO the kernel's RT throttling
    /// (50 ms in every second with the default `sched_rt_runtime_us`).
    Spin,
    /// Sleep (`clock_nanosleep`, absolute) until shortly before the next state is due, then poll: the latency of
    /// spinning for a fraction of the CPU.
    Hybrid,
    /// Block on hal-sim's per-tick event (a futex: `fbc_process::wake`): least CPU; where the two share a CPU, the
    /// handoff costs rt-core's response a context switch (4.8–6.4 µs p50 at 3 arms on the 2-vCPU KVM machines).
    Event,
}

impl WaitStrategy {
    /// The name the command line uses.
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Spin => "spin",
            WaitStrategy::Hybrid => "hybrid",
            WaitStrategy::Event => "event",
        }
    }
}

/// How rt-core runs.
#[derive(Debug, Clone)]
pub struct HardLoopSettings {
    pub wait: WaitStrategy,
    /// The hardware clock's rate \[Hz\]: the period the hybrid wait predicts the next state with, and the unit of the
    /// stale-state timeout.
    pub rate_hz: f64,
    /// Hybrid wait: start polling this long before the next state is due \[ns\].
    pub spin_margin_ns: u64,
    /// Time without a new state after which hal-sim counts as gone, and the gap between two states answered beyond
    /// which the states between are reported as skipped \[s\].
    pub stale_after_s: f64,
    /// Step with hal-sim and the supervisor in lockstep instead of answering states as they come.
    pub lockstep: bool,
    pub realtime: RealtimeRequest,
    /// Run even when the real-time request was not fully granted.
    pub allow_degraded: bool,
    /// Stop after this many cycles (tests and benchmarks); `None` runs until told to stop.
    pub max_cycles: Option<u64>,
    /// Hybrid wait: run the cycle once on copies 3 µs before each state is due (`WARM_LEAD_NS`). Off where
    /// hal-sim shares the loop's CPU: its step runs between the dry run and the state, evicting what the dry run
    /// brought in, or the state is there when the dry run starts and the dry run delays the answer.
    pub dry_run: bool,
}

impl HardLoopSettings {
    /// Whether the loop blocks on the state's wake-up (`fbc_process::wake`), which the intake thread then wakes.
    fn waits_on_wake(&self) -> bool {
        self.wait == WaitStrategy::Event && !self.lockstep
    }

    /// Whether the loop runs its dry run before each state (the hybrid and spin waits in real time).
    fn dry_runs_each_cycle(&self) -> bool {
        self.dry_run && self.wait != WaitStrategy::Event && !self.lockstep
    }
}

impl Default for HardLoopSettings {
    fn default() -> Self {
        HardLoopSettings {
            wait: WaitStrategy::Hybrid,
            rate_hz: 10_000.0,
            spin_margin_ns: 30_000,
            stale_after_s: StateWatch::DEFAULT_STALE_AFTER_S,
            lockstep: false,
            realtime: RealtimeRequest::default(),
            allow_degraded: false,
            max_cycles: None,
            dry_run: true,
        }
    }
}

/// Why rt-core could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HardLoopError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{0}")]
    Settings(String),
    #[error(
        "the real-time request was not granted ({0}); fix the permissions or limits, or run with --allow-degraded"
    )]
    Degraded(String),
    #[error("could not start the plan-intake thread: {0}")]
    Thread(String),
}

/// Something the reporter thread tells the user about.
#[derive(Debug, Clone, PartialEq)]
pub enum LoopEvent {
    /// A plan failed validation and was not used.
    PlanRefused { version: u64, error: PlanError },
    /// No new state for the stale timeout: hal-sim is gone; rt-core stopped answering.
    StateLost { last_tick: u64 },
    /// States arrive again (a new hal-sim, or the old one back); the observers were re-primed if the tick restarted.
    StateResumed { tick: u64, reprimed: bool },
    /// The state taken in is more than the stale timeout's worth of ticks past the last one answered: this thread
    /// did not run while hal-sim published the ones between (the host took its CPU, or a task above its priority
    /// did), and hal-sim counted each as a miss. rt-core cannot see such a gap while it lasts, only after. It is
    /// reported after a [`LoopEvent::StateLost`] too, before the [`LoopEvent::StateResumed`]: hal-sim does not make
    /// up the ticks of its own silences, so a jump that large still means states went by while rt-core was stopped.
    StatesSkipped { last_tick: u64, tick: u64 },
    /// Lockstep: `peer` has kept the cycle of `tick` waiting for a second of wall-clock time.
    LockstepWaiting { tick: u64, peer: &'static str },
    /// Lockstep: the supervisor's word did not fit the tick (the plan in force stays).
    LockstepMismatch {
        tick: u64,
        word_tick: u64,
        next_tick: u64,
    },
}

/// Events the reporter may fall behind by, per ring.
pub const EVENT_RING: usize = 32;

/// The rings that carry the loop's and the plan-intake thread's events to the reporter: one ring for each producer
/// (`fbc_sync::spsc`), so that neither waits for the other or for the reporter, and a full ring counts what it
/// drops. [`EventRings::split`] gives the producers to [`run`] and the consumer to the reporter; no other pair can
/// be made while they live.
pub struct EventRings {
    hard_loop: Ring<LoopEvent, EVENT_RING>,
    intake: Ring<LoopEvent, EVENT_RING>,
}

impl Default for EventRings {
    fn default() -> Self {
        EventRings {
            hard_loop: Ring::new(),
            intake: Ring::new(),
        }
    }
}

impl EventRings {
    /// The producers (for [`run`]) and the reader (for the reporter).
    pub fn split(&mut self) -> (LoopEvents<'_>, EventReader<'_>) {
        let (hp, hc) = self.hard_loop.split();
        let (ip, ic) = self.intake.split();
        (
            LoopEvents {
                hard_loop: hp,
                intake: ip,
            },
            EventReader {
                hard_loop: hc,
                intake: ic,
            },
        )
    }
}

/// The loop's and the intake thread's ends of the event rings.
pub struct LoopEvents<'a> {
    hard_loop: Producer<'a, LoopEvent, EVENT_RING>,
    intake: Producer<'a, LoopEvent, EVENT_RING>,
}

/// The reporter's end of the event rings.
pub struct EventReader<'a> {
    hard_loop: Consumer<'a, LoopEvent, EVENT_RING>,
    intake: Consumer<'a, LoopEvent, EVENT_RING>,
}

impl EventReader<'_> {
    /// The next event, if one is pending.
    pub fn take(&mut self) -> Option<LoopEvent> {
        self.hard_loop.pop().or_else(|| self.intake.pop())
    }

    /// Events lost because the reporter fell behind.
    pub fn dropped(&self) -> u64 {
        self.hard_loop.dropped() + self.intake.dropped()
    }
}

/// Counters the loop keeps and the reporter reads, all updated with relaxed stores (no fence in the cycle).
#[derive(Default)]
pub struct LoopCounters {
    pub cycles: AtomicU64,
    /// Plans that passed the intake thread's validation and were handed over (under a flood, the loop takes only
    /// the newest of those that came within a cycle).
    pub plans_accepted: AtomicU64,
    pub plans_refused: AtomicU64,
    /// The highest version the intake thread refused (lockstep: a word naming a refused plan does not wait for it).
    pub last_refused_version: AtomicU64,
    /// Version of the plan in force in the loop.
    pub plan_version: AtomicU64,
    pub publish_errors: AtomicU64,
    pub safe_outputs: AtomicU64,
    /// Heap allocations of the loop thread after its first cycle.
    pub heap_allocs: AtomicU64,
    /// Longest cycle (state seen → command published) since the last report \[ns\].
    pub max_response_ns: AtomicU64,
    /// Sum of the cycles' response times since start \[ns\], for the mean.
    pub response_ns_sum: AtomicU64,
    /// 1 while no state arrives.
    pub stale: AtomicU64,
}

/// The loop's shared state with the reporter thread: counters only (the events go through [`EventRings`]).
#[derive(Default)]
pub struct LoopShared {
    pub counters: LoopCounters,
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct HardLoopSummary {
    pub grant: RealtimeGrant,
    pub cycles: u64,
    pub plans_accepted: u64,
    pub plans_refused: u64,
    pub heap_allocs: u64,
}

/// The shortest delay from a state's sampling instant to its arrival, over windows of [`PublishDelay::WINDOW`]
/// states: the last complete window's minimum is the estimate, so a slow spell ages out.
#[derive(Default)]
struct PublishDelay {
    estimate: u64,
    current: Option<u64>,
    seen: u32,
}

impl PublishDelay {
    const WINDOW: u32 = 1000;

    fn observe(&mut self, delay_ns: u64, period_ns: u64) {
        // A delay over a period is a state that waited for us (we were late), not hal-sim's publish delay.
        if delay_ns < period_ns {
            self.current = Some(self.current.map_or(delay_ns, |c| c.min(delay_ns)));
        }
        self.seen += 1;
        if self.seen >= Self::WINDOW {
            self.estimate = self.current.unwrap_or(0);
            self.current = None;
            self.seen = 0;
        }
    }

    fn earliest(&self) -> u64 {
        self.estimate
    }
}

/// How long before a state is due the loop runs the cycle once on copies (a dry run) [ns].
///
/// A cycle that follows 100 µs of waiting runs 2–3× slower than one run back to back (`tools/benches/cold_cycle.rs`):
/// the vector units' upper lanes have powered down (which `platform::keep_vector_units_warm`, called in every spin
/// iteration, prevents), and in the real processes, where the physical core is shared and other work runs
/// during the hybrid sleep, the plan and the cycle's code have left the caches. The dry run brings them back.
/// rt-core's compute time per cycle, p50 in `rt-jitter run` at 10 kHz with hybrid wait: 0.40–0.52 µs before,
/// 0.34 µs with the spin's vector operation alone, 0.19–0.23 µs with both (0.37 on a noisy host). 3 µs: late
/// enough that nothing evicts them again, early enough that the state rarely arrives while the dry run is still
/// going (it lasts a cycle).
const WARM_LEAD_NS: u64 = 3_000;

/// When the plan-intake thread wakes the loop blocked on the state's wake-up: once a millisecond while the loop
/// answers no state (hal-sim silent, or not started), and while the loop is to stop. A loop that answers states
/// is left alone.
struct NudgeWatch {
    since_ns: u64,
    cycles: u64,
}

impl NudgeWatch {
    /// How long the loop may answer nothing before it is woken: the timeout its wait had before.
    const AFTER_NS: u64 = 1_000_000;

    fn new(now_ns: u64) -> NudgeWatch {
        NudgeWatch {
            since_ns: now_ns,
            cycles: u64::MAX,
        }
    }

    /// Whether to wake the loop now, at `now_ns`, the loop having answered `cycles` states so far.
    fn due(&mut self, now_ns: u64, cycles: u64, stopping: bool) -> bool {
        if stopping {
            return true;
        }
        if cycles != self.cycles {
            self.cycles = cycles;
            self.since_ns = now_ns;
            return false;
        }
        if now_ns.saturating_sub(self.since_ns) >= Self::AFTER_NS {
            self.since_ns = now_ns;
            return true;
        }
        false
    }
}

/// The cycle on copies of the loop's state, its results thrown away: it brings the plan and the cycle's code into
/// this CPU's caches, and changes nothing the next cycle sees.
#[inline(always)]
fn dry_cycle<const M: usize>(
    state: &MotorState<M>,
    plan: &Plan<M>,
    obs: &ObserverState<M>,
    cmd: &TorqueCommand<M>,
    tel: &Telemetry<M>,
) {
    let (mut o, mut c, mut t) = (*obs, *cmd, *tel);
    cycle(state, plan, &mut o, &mut c, &mut t);
    std::hint::black_box((&o, &c, &t));
}

/// A command sample loaned and written with a zeroed command, ready for the next cycle's torques.
fn fresh_command<const M: usize>(
    publisher: &fbc_process::ipc::Publisher<TorqueCommand<M>>,
) -> Result<fbc_process::ipc::SampleMut<TorqueCommand<M>>, iceoryx2::port::LoanError> {
    publisher
        .loan_uninit()
        .map(|s| s.write_payload(TorqueCommand::zeroed()))
}

fn new_state<const M: usize>(
    sub: &fbc_process::ipc::Subscriber<MotorState<M>>,
    watch: &StateWatch,
) -> Option<MotorState<M>> {
    // The service keeps one sample per subscriber with safe overflow (ipc::motor_state): one receive returns the
    // newest, and a second, to drain, would only add its cost to every response.
    let newest = match sub.receive() {
        Ok(Some(s)) => Some(*s),
        _ => None,
    };
    newest.filter(|s: &MotorState<M>| watch.is_new(s.tick, s.stamp_ns))
}

/// The longest the plan-intake thread waits for the supervisor's plan event before it looks for a plan anyway: for
/// a publisher that does not notify (a test's), and to see the stop flag. The supervisor notifies after every plan,
/// so the thread wakes once a plan (1 kHz), not on a timer; polling every 100 µs instead had it wake 10 000 times a
/// second on hal-sim's CPU and added up to 0.15 ms between a plan's publication and its first cycle.
const INTAKE_WAIT: Duration = Duration::from_millis(1);

/// Runs rt-core until `stop` is set (or `max_cycles`): opens the ports, starts the plan-intake thread, waits for the
/// first valid plan, applies the real-time request, and loops. `on_ready` is called once with the grant, before the
/// first cycle.
pub fn run<const M: usize>(
    instance: &Instance,
    settings: &HardLoopSettings,
    shared: &LoopShared,
    events: LoopEvents<'_>,
    stop: &AtomicBool,
    on_ready: impl FnOnce(&RealtimeGrant),
) -> Result<HardLoopSummary, HardLoopError> {
    if !(settings.rate_hz.is_finite() && (100.0..=100_000.0).contains(&settings.rate_hz)) {
        return Err(HardLoopError::Settings(format!(
            "rate {} Hz: must be 100 to 100000",
            settings.rate_hz
        )));
    }
    if !(settings.stale_after_s.is_finite() && (0.0..=60.0).contains(&settings.stale_after_s)) {
        return Err(HardLoopError::Settings(format!(
            "--stale-after {} s: must be 0 to 60",
            settings.stale_after_s
        )));
    }
    // Allocated here, before the memory is locked and the loop starts.
    let mut slots = PlanSlots::<M>::new();
    let (writer, reader) = slots.split();
    let LoopEvents {
        hard_loop: mut loop_events,
        intake: intake_events,
    } = events;
    let intake_stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let (opened_tx, opened) = std::sync::mpsc::channel();
        let intake_stop = &intake_stop;
        let avoid_cpu = settings.realtime.cpu;
        // The loop blocks on the state's wake-up without a timeout: the intake thread wakes it when no state came
        // for a millisecond, or to stop (fbc_process::wake).
        let nudge = settings.waits_on_wake().then_some(stop);
        std::thread::Builder::new()
            .name("rt-core-plans".into())
            .spawn_scoped(scope, move || {
                intake(
                    instance,
                    writer,
                    shared,
                    intake_events,
                    intake_stop,
                    IntakeSettings { nudge, avoid_cpu },
                    opened_tx,
                )
            })
            .map_err(|e| HardLoopError::Thread(e.to_string()))?;
        let result = match opened.recv() {
            Ok(Ok(())) => hard_loop(
                instance,
                settings,
                shared,
                &mut loop_events,
                stop,
                on_ready,
                reader,
            ),
            Ok(Err(e)) => Err(e.into()),
            Err(_) => Err(HardLoopError::Thread(
                "it stopped before opening its port".into(),
            )),
        };
        intake_stop.store(true, Ordering::Relaxed);
        result
    })
}

/// Where the plan-intake thread runs, and whether it wakes the loop.
struct IntakeSettings<'a> {
    /// The loop's stop flag, if the loop blocks on the state's wake-up without a timeout ([`NudgeWatch`]).
    nudge: Option<&'a AtomicBool>,
    /// The hard loop's CPU, to keep off.
    avoid_cpu: Option<usize>,
}

/// The plan-intake thread: receives the supervisor's plans, validates each (a copy, in the writer's slot) and hands
/// the valid ones to the loop; counts and reports the refused. An ordinary thread, kept off the hard loop's CPU when
/// that one is pinned, so that neither its work nor its timer interrupts land there.
fn intake<const M: usize>(
    instance: &Instance,
    mut writer: PlanWriter<'_, M>,
    shared: &LoopShared,
    mut events: Producer<'_, LoopEvent, EVENT_RING>,
    stop: &AtomicBool,
    IntakeSettings { nudge, avoid_cpu }: IntakeSettings<'_>,
    opened: std::sync::mpsc::Sender<Result<(), IpcError>>,
) {
    if let Some(cpu) = avoid_cpu
        && let Err(e) = platform::avoid_cpu(cpu)
    {
        log::warn!("the plan-intake thread stays on every CPU: {e}");
    }
    let ports = instance.node("rt-core-plans").and_then(|node| {
        let sub = instance
            .plan::<M>(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| instance.port_error("plan subscriber", e))?;
        let listener = instance
            .plan_event(&node)?
            .listener_builder()
            .create()
            .map_err(|e| instance.port_error("plan-event listener", e))?;
        let waker = match nudge {
            Some(_) => {
                let node = instance.wake_node("rt-core-nudge")?;
                let notifier = instance
                    .state_wake(&node)?
                    .notifier_builder()
                    .create()
                    .map_err(|e| instance.port_error("state-wake notifier", e))?;
                Some((notifier, node))
            }
            None => None,
        };
        Ok((node, sub, listener, waker))
    });
    let (_node, plan_sub, listener, waker) = match ports {
        Ok(p) => {
            let _ = opened.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = opened.send(Err(e));
            return;
        }
    };
    let counters = &shared.counters;
    let mut receive_failed = false;
    let mut watch = NudgeWatch::new(monotonic_ns());
    while !stop.load(Ordering::Relaxed) {
        if let (Some((notifier, _)), Some(loop_stop)) = (&waker, nudge)
            && watch.due(
                monotonic_ns(),
                counters.cycles.load(Ordering::Relaxed),
                loop_stop.load(Ordering::Relaxed),
            )
        {
            let _ = notifier.notify();
        }
        match plan_sub.receive() {
            Ok(Some(p)) => match writer.offer(&p) {
                Ok(_) => {
                    counters.plans_accepted.fetch_add(1, Ordering::Relaxed);
                }
                Err(error) => {
                    counters.plans_refused.fetch_add(1, Ordering::Relaxed);
                    counters
                        .last_refused_version
                        .fetch_max(p.header.version, Ordering::Relaxed);
                    events.push(LoopEvent::PlanRefused {
                        version: p.header.version,
                        error,
                    });
                }
            },
            // Nothing waiting: sleep until the next plan's event (an event that came since the receive is kept
            // for this wait, so none is missed).
            Ok(None) => {
                if listener.timed_wait(|_| {}, INTAKE_WAIT).is_err() {
                    std::thread::sleep(INTAKE_WAIT);
                }
            }
            Err(e) => {
                if !receive_failed {
                    log::warn!("receiving plans failed ({e:?}); the plan in force stays, retrying");
                    receive_failed = true;
                }
                std::thread::sleep(INTAKE_WAIT);
            }
        }
    }
}

/// The loop itself, on the calling thread, with plans from `plans`.
fn hard_loop<const M: usize>(
    instance: &Instance,
    settings: &HardLoopSettings,
    shared: &LoopShared,
    events: &mut Producer<'_, LoopEvent, EVENT_RING>,
    stop: &AtomicBool,
    on_ready: impl FnOnce(&RealtimeGrant),
    mut plans: PlanReader<'_, M>,
) -> Result<HardLoopSummary, HardLoopError> {
    let period_ns = fbc_timing::period_ns(settings.rate_hz);
    let node = instance.node("rt-core")?;
    let state_sub = instance
        .motor_state::<M>(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| instance.port_error("motor-state subscriber", e))?;
    let torque_pub = instance
        .torque::<M>(&node)?
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|e| instance.port_error("torque publisher", e))?;
    let tel_pub = instance
        .telemetry::<M>(&node)?
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|e| instance.port_error("telemetry publisher", e))?;
    let wake_node = match settings.waits_on_wake() {
        true => Some(instance.wake_node("rt-core")?),
        false => None,
    };
    let listener = match &wake_node {
        Some(n) => Some(
            instance
                .state_wake(n)?
                .listener_builder()
                .create()
                .map_err(|e| instance.port_error("state-wake listener", e))?,
        ),
        None => None,
    };
    let word_sub = match settings.lockstep {
        true => Some(
            instance
                .lockstep_word(&node)?
                .subscriber_builder()
                .create()
                .map_err(|e| instance.port_error("lockstep-word subscriber", e))?,
        ),
        false => None,
    };
    let counters = &shared.counters;

    // The first plan, waited for without any real-time constraint.
    while !plans.take_newest() {
        if stop.load(Ordering::Relaxed) {
            return Ok(HardLoopSummary {
                grant: platform::apply_realtime(&RealtimeRequest::default()),
                cycles: 0,
                plans_accepted: 0,
                plans_refused: counters.plans_refused.load(Ordering::Relaxed),
                heap_allocs: 0,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    counters
        .plan_version
        .store(plans.plan().header.version, Ordering::Relaxed);

    let grant = platform::apply_realtime(&settings.realtime);
    let shortfalls = grant.shortfalls();
    if !shortfalls.is_empty() && !settings.allow_degraded {
        return Err(HardLoopError::Degraded(shortfalls.join("; ")));
    }
    // Connections are made now, not on the first send (which would mmap in the cycle).
    let _ = torque_pub.update_connections();
    let _ = tel_pub.update_connections();
    on_ready(&grant);

    let mut obs = ObserverState::<M>::new();
    let mut cmd = TorqueCommand::<M>::zeroed();
    let mut tel = Telemetry::<M>::zeroed();
    // The last state answered: when the next one is due, and what the dry run works on.
    let mut last: Option<MotorState<M>> = None;
    let mut next_command = fresh_command(&torque_pub).ok();
    let mut intake_ns = 0u64;
    // In lockstep hal-sim waits for us and the supervisor for hal-sim: a silence is reported after the lockstep's
    // patience (a second), not as a lost hal-sim.
    let stale_after_ns = if settings.lockstep {
        Patience::LIMIT_NS
    } else {
        (settings.stale_after_s * 1e9).round() as u64
    };
    let mut watch = StateWatch::new(period_ns, stale_after_ns, monotonic_ns());
    let mut gate = WordGate::new();
    let mut cycles = 0u64;
    let mut delay = PublishDelay::default();
    let mut heap_baseline: Option<u64> = None;
    rt_alloc::enter_hard_loop();

    while !stop.load(Ordering::Relaxed) && settings.max_cycles.is_none_or(|m| cycles < m) {
        // 1. Wait for the next state.
        // The next state is sampled one period after this one and arrives after hal-sim's own delay, of which the
        // shortest seen over the last window is the earliest it is likely to be.
        let stale = watch.is_lost();
        let due = last.map_or(0, |l| l.stamp_ns + period_ns + delay.earliest());
        let warm_at = due.saturating_sub(WARM_LEAD_NS);
        let mut warmed = !settings.dry_runs_each_cycle() || stale;
        if settings.wait == WaitStrategy::Hybrid && !stale && !settings.lockstep {
            // Wake `margin` before the state is due.
            let wake = due.saturating_sub(settings.spin_margin_ns);
            if wake > monotonic_ns() {
                platform::sleep_until_ns(wake);
            }
        }
        let state = loop {
            if let Some(s) = new_state(&state_sub, &watch) {
                break Some(s);
            }
            if settings.lockstep {
                // the other processes of the lockstep share our CPUs: give them this one
                std::thread::yield_now();
            } else if let Some(l) = &listener {
                // No timeout: a timer per period costs more than the wait itself on the KVM machines
                // (fbc_process::wake); the intake thread wakes the loop when hal-sim falls silent.
                let _ = l.blocking_wait(|_| {});
            } else if watch.is_lost() {
                // Nobody to answer: do not burn the CPU at real-time priority.
                platform::sleep_until_ns(monotonic_ns() + 200_000);
            } else {
                platform::keep_vector_units_warm();
                std::hint::spin_loop();
            }
            if stop.load(Ordering::Relaxed) {
                break None;
            }
            let now = monotonic_ns();
            // The dry run works on copies: nothing it computes goes anywhere.
            if !warmed && now >= warm_at {
                warmed = true;
                // Looked for first: on a CPU shared with hal-sim this thread is preempted in the spin above by
                // hal-sim's step, and resumes with the state there; a dry run then would only delay the answer.
                if let Some(s) = new_state(&state_sub, &watch) {
                    break Some(s);
                }
                if let Some(prev) = &last {
                    dry_cycle(prev, plans.plan(), &obs, &cmd, &tel);
                }
            }
            if watch.silent_too_long(now) {
                // Looked for once more after reading the clock: if this thread lost its CPU between the receive
                // above and the clock, the states kept coming and hal-sim is not gone (the gap is reported as
                // skipped states instead). Without this, a 5-ms stall of rt-core read "hal-sim is gone" and "back"
                // one tick later.
                if let Some(s) = new_state(&state_sub, &watch) {
                    break Some(s);
                }
                let last_tick = watch.lose();
                counters.stale.store(1, Ordering::Relaxed);
                events.push(if settings.lockstep {
                    LoopEvent::LockstepWaiting {
                        tick: last_tick + 1,
                        peer: "hal-sim",
                    }
                } else {
                    LoopEvent::StateLost { last_tick }
                });
            }
        };
        let Some(state) = state else { break };
        let received = monotonic_ns();
        delay.observe(received.saturating_sub(state.stamp_ns), period_ns);
        let arrival = watch.on_state(state.tick, state.stamp_ns, state.drives_off != 0, received);
        if let Some(skipped) = arrival.skipped {
            events.push(LoopEvent::StatesSkipped {
                last_tick: skipped.last_tick,
                tick: skipped.tick,
            });
        }
        // A restarted hal-sim's motors are where they are, not where the old one left them; drives that do not
        // apply the commands (see `MotorState::drives_off`) must not wind the observers up: either way the
        // observers start again from the measured state, so that the first command the drives apply comes from
        // observers primed on the robot as it is.
        if arrival.reprime {
            obs = ObserverState::new();
        }
        if arrival.resumed {
            counters.stale.store(0, Ordering::Relaxed);
            if !settings.lockstep {
                events.push(LoopEvent::StateResumed {
                    tick: state.tick,
                    reprimed: arrival.restarted,
                });
            }
        }
        last = Some(state);

        // 1b. Lockstep: at the supervisor's ticks, its word and the plan it names, before the cycle.
        if let Some(words) = &word_sub
            && gate.must_wait(state.tick)
        {
            let mut patience = Patience::start(monotonic_ns());
            let word = loop {
                let mut newest = None;
                while let Ok(Some(w)) = words.receive() {
                    newest = Some(*w);
                }
                if let Some(w) = newest.filter(|w| gate.answers(state.tick, w.tick)) {
                    break Some(w);
                }
                if stop.load(Ordering::Relaxed) {
                    break None;
                }
                if patience.run_out(monotonic_ns()) {
                    events.push(LoopEvent::LockstepWaiting {
                        tick: state.tick,
                        peer: "the supervisor",
                    });
                }
                std::thread::yield_now();
            };
            let Some(word) = word else { break };
            if gate.accept(state.tick, word.tick, word.next_tick).is_err() {
                events.push(LoopEvent::LockstepMismatch {
                    tick: state.tick,
                    word_tick: word.tick,
                    next_tick: word.next_tick,
                });
            }
            // The plan the word names, once the intake thread has validated it (or refused it: then the plan in
            // force stays, as in real time).
            let mut patience = Patience::start(monotonic_ns());
            while plans.plan().header.version < word.plan_version
                && counters.last_refused_version.load(Ordering::Relaxed) < word.plan_version
            {
                if plans.take_newest() {
                    counters
                        .plan_version
                        .store(plans.plan().header.version, Ordering::Relaxed);
                    continue;
                }
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                if patience.run_out(monotonic_ns()) {
                    events.push(LoopEvent::LockstepWaiting {
                        tick: state.tick,
                        peer: "the plan-intake thread",
                    });
                }
                std::thread::yield_now();
            }
        }

        // 2. The cycle.
        cycle(&state, plans.plan(), &mut obs, &mut cmd, &mut tel);
        let computed = monotonic_ns();
        if tel.status & fbc_contract::STATUS_SAFE_OUTPUT != 0 {
            counters.safe_outputs.fetch_add(1, Ordering::Relaxed);
        }

        // 3. Publish. The loans' Rc comes from rt_alloc's pool (see there). "Published" is the instant the send is
        // issued, as hal-sim stamps its state and the bare ping-pong its messages: rt-core's response and the
        // baseline then measure the same interval.
        //
        // The command's sample was loaned, and written once, after the last cycle (below): a loan took about as
        // long as the cycle itself (Tx in `rt-jitter`: 0.72 µs p50 with the loan here, against a compute of 0.26),
        // and the first write into shared memory that hal-sim last read pulls its cache lines over from hal-sim's CPU.
        let mut published = monotonic_ns();
        match next_command
            .take()
            .map_or_else(|| fresh_command(&torque_pub), Ok)
        {
            Ok(mut s) => {
                *s.payload_mut() = cmd;
                published = monotonic_ns();
                s.payload_mut().sent_ns = published;
                if s.send().is_err() {
                    counters.publish_errors.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(_) => {
                counters.publish_errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Counted from the end of the first cycle: what start-up allocates lazily is not the steady state.
        let heap = rt_alloc::hard_loop_heap_allocations();
        let baseline = heap_baseline.unwrap_or(heap);
        tel.received_ns = received;
        tel.compute_ns = computed - received;
        tel.command_stamp_ns = published;
        tel.plans_refused = counters.plans_refused.load(Ordering::Relaxed);
        tel.heap_allocs = heap - baseline;
        tel.cycle = cycles;
        tel.intake_ns = intake_ns;
        match tel_pub.loan_uninit() {
            Ok(s) => {
                if s.write_payload(tel).send().is_err() {
                    counters.publish_errors.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(_) => {
                counters.publish_errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        // 4. The newest plan, if one came, is taken here, between cycles and after the command is out: one atomic
        // exchange, since the intake thread validated it already. When the loop validated plans itself, here,
        // that took 4–6 µs at 18 motors, and under a flood of plans (190 000 a second) up to 124–138 µs.
        // Reported in the next cycle's record; 0 when no plan came (and at least 1 ns when one did).
        let intake_start = monotonic_ns();
        intake_ns = 0;
        if plans.take_newest() {
            counters
                .plan_version
                .store(plans.plan().header.version, Ordering::Relaxed);
            intake_ns = (monotonic_ns() - intake_start).max(1);
            // The new plan was written and validated on the intake thread's CPU, so the first cycle through it
            // would pull every line it reads from there, on the response path. At 48 arms the supervisor's plan
            // every millisecond made one cycle in ten take 11.5 µs instead of 3.7 (p50, cycles after a swap
            // against the others, one run). A dry run on copies pulls those lines now, after the command is out.
            // (The hybrid wait's dry run before each state does this already; lockstep has no deadline.)
            if let Some(prev) = &last
                && !settings.dry_runs_each_cycle()
                && !settings.lockstep
            {
                dry_cycle(prev, plans.plan(), &obs, &cmd, &tel);
            }
        }

        // The next command's sample, off the response path.
        next_command = fresh_command(&torque_pub).ok();
        if heap_baseline.is_none() {
            heap_baseline = Some(rt_alloc::hard_loop_heap_allocations());
        }
        cycles += 1;
        let response = published - received;
        counters.cycles.store(cycles, Ordering::Relaxed);
        counters
            .heap_allocs
            .store(heap - baseline, Ordering::Relaxed);
        counters
            .response_ns_sum
            .fetch_add(response, Ordering::Relaxed);
        counters
            .max_response_ns
            .fetch_max(response, Ordering::Relaxed);
    }
    Ok(HardLoopSummary {
        grant,
        cycles,
        plans_accepted: counters.plans_accepted.load(Ordering::Relaxed),
        plans_refused: counters.plans_refused.load(Ordering::Relaxed),
        heap_allocs: counters.heap_allocs.load(Ordering::Relaxed),
    })
}

#[cfg(test)]
mod tests {
    use super::NudgeWatch;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_loop_is_woken_once_a_millisecond_while_it_answers_nothing_and_always_to_stop() {
        let mut w = NudgeWatch::new(0);
        // the first look takes the count in: no wake
        assert!(!w.due(100_000, 0, false));
        // answering states: never woken, however long
        for k in 1..100u64 {
            assert!(!w.due(k * MS, k * 10, false));
        }
        // silent from 99 ms: woken a millisecond later, then once a millisecond
        assert!(!w.due(99 * MS + MS / 2, 990, false));
        assert!(w.due(100 * MS, 990, false));
        assert!(!w.due(100 * MS + MS / 2, 990, false));
        assert!(w.due(101 * MS, 990, false));
        // states again: left alone
        assert!(!w.due(101 * MS + 1, 991, false));
        assert!(!w.due(102 * MS, 1000, false));
        // to stop: at every look
        assert!(w.due(102 * MS + 1, 1001, true));
        assert!(w.due(102 * MS + 2, 1002, true));
    }
}
