//! `rt-core`: fbc's hard-loop process. Waits for each motor state from the hardware, runs one control cycle with the
//! supervisor's current plan, publishes the torque command and a telemetry record.

use clap::{Parser, ValueEnum};
use fbc_process::ipc::{self, DEFAULT_INSTANCE, Instance, MOTORS};
use fbc_process::platform::{self, RealtimeRequest};
use rt_core::hard_loop::{
    self, EventReader, EventRings, HardLoopSettings, LoopEvent, LoopShared, WaitStrategy,
};
use rt_core::rt_alloc;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A plan older than this gets a warning: the supervisor refreshes it every millisecond.
const PLAN_STALE_AFTER: Duration = Duration::from_millis(500);

// iceoryx2 0.10 allocates on every publisher loan; the pool serves those from locked static memory (see rt_alloc).
#[global_allocator]
static ALLOCATOR: rt_alloc::RtAllocator = rt_alloc::RtAllocator;

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum ClockArg {
    /// Answer each state as it comes, on hal-sim's wall clock.
    Realtime,
    /// Step with hal-sim and the supervisor in lockstep (`hal-sim run --clock lockstep`, `supervisor run --clock
    /// lockstep`): wait for each state by polling, and at the supervisor's ticks for its word and plan.
    Lockstep,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Wait {
    /// Poll without pause (a whole CPU; throttled at SCHED_FIFO by sched_rt_runtime_us).
    Spin,
    /// Sleep until shortly before the next state is due, then poll.
    Hybrid,
    /// Block on hal-sim's per-tick event, a futex (least CPU; a context switch of latency).
    Event,
}

/// fbc's hard loop: DOB, RFOB and torque superposition from the supervisor's plans, over iceoryx2.
///
/// It starts once a supervisor has published a valid plan, and then answers every motor state hal-sim publishes.
/// Statistics (cycles, response time, plans, heap allocations and page faults of the loop) go to stderr every
/// --stats-every seconds.
#[derive(Parser, Debug)]
#[command(name = "rt-core", version, about, long_about)]
struct Cli {
    /// Instance (isolation domain) to join.
    #[arg(long, default_value = DEFAULT_INSTANCE, value_name = "NAME")]
    instance: String,
    /// How to wait for the next motor state.
    #[arg(long, value_enum, default_value = "hybrid")]
    wait: Wait,
    /// The hardware clock's rate [Hz], for the hybrid wait's prediction and the stale-state timeout.
    #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
    rate_hz: f64,
    /// Hybrid wait: start polling this long before the next state is due [µs].
    #[arg(long, default_value_t = 30, value_name = "US")]
    spin_margin_us: u64,
    /// Run the loop at SCHED_FIFO with this priority (1–99).
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
    priority: Option<i32>,
    /// Pin the loop to this CPU.
    #[arg(long, value_name = "N")]
    cpu: Option<usize>,
    /// Do not lock memory (mlockall); by default it is locked and the stack prefaulted.
    #[arg(long)]
    no_mlock: bool,
    /// With --priority, let the CPUs idle in their deep states: by default the process asks the kernel to keep
    /// them polling (/dev/cpu_dma_latency 0), which wakes the loop sooner and keeps idle CPUs busy.
    #[arg(long)]
    let_cpus_idle: bool,
    /// Hybrid wait: do not run the cycle once on copies shortly before each state is due. The dry run brings the
    /// plan and the code back into the caches after the sleep; on a CPU shared with hal-sim, hal-sim's step runs
    /// between it and the state, and it only delays the answer (rt-launch passes this flag there).
    #[arg(long)]
    no_dry_run: bool,
    /// Run even if the priority, pinning or memory lock asked for was refused.
    #[arg(long)]
    allow_degraded: bool,
    /// Time without a new state after which hal-sim counts as gone, and the gap between two states answered beyond
    /// which the states between are reported as skipped [s].
    #[arg(long, default_value_t = fbc_timing::StateWatch::DEFAULT_STALE_AFTER_S, value_name = "S")]
    stale_after: f64,
    /// The clock hal-sim runs on: realtime, or lockstep with hal-sim and the supervisor.
    #[arg(long, value_enum, default_value = "realtime")]
    clock: ClockArg,
    /// Seconds between statistics lines (0: only the final one).
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    stats_every: f64,
    /// Stop after this many cycles.
    #[arg(long, value_name = "N")]
    cycles: Option<u64>,
    /// The machine's motor count, which the plans, states and commands carry: 18 for the paper's three arms, 6
    /// for two 3-joint robots from URDF (rt-launch passes its role's).
    #[arg(long, default_value_t = MOTORS, value_name = "N")]
    motors: usize,
}

fn main() -> ExitCode {
    platform::single_malloc_arena();
    let cli = Cli::parse();
    platform::init_logging("rt-core");
    match platform::check_cpu().and_then(|()| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            log::error!("{message}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    if !(cli.stats_every.is_finite() && cli.stats_every >= 0.0) {
        return Err(format!("--stats-every {}: must be ≥ 0", cli.stats_every));
    }
    platform::terminate_with_parent(None);
    let stop = platform::install_stop_flag();
    let instance = Instance::new(&cli.instance).map_err(|e| e.to_string())?;
    let settings = HardLoopSettings {
        wait: match cli.wait {
            Wait::Spin => WaitStrategy::Spin,
            Wait::Hybrid => WaitStrategy::Hybrid,
            Wait::Event => WaitStrategy::Event,
        },
        rate_hz: cli.rate_hz,
        spin_margin_ns: cli.spin_margin_us * 1000,
        stale_after_s: cli.stale_after,
        lockstep: cli.clock == ClockArg::Lockstep,
        realtime: RealtimeRequest {
            priority: cli.priority,
            cpu: cli.cpu,
            lock_memory: !cli.no_mlock,
            prefault_stack: if cli.no_mlock { 0 } else { 512 * 1024 },
            hold_cpus_awake: cli.priority.is_some() && !cli.let_cpus_idle,
        },
        allow_degraded: cli.allow_degraded,
        max_cycles: cli.cycles,
        dry_run: !cli.no_dry_run,
    };
    let shared = LoopShared::default();
    let mut rings = EventRings::default();
    let (events, reader) = rings.split();
    let done = AtomicBool::new(false);
    if !ipc::MOTOR_COUNTS.contains(&cli.motors) {
        return Err(ipc::unsupported_motors(cli.motors));
    }
    log::info!(
        "instance {}, {} motors, wait {}, waiting for the supervisor's first plan",
        instance.name(),
        cli.motors,
        settings.wait.name()
    );
    let result = std::thread::scope(|scope| {
        let (shared, done) = (&shared, &done);
        scope.spawn(move || report(shared, reader, done, stop, cli.stats_every));
        let on_grant = |grant: &fbc_process::platform::RealtimeGrant| {
            log::info!("running: {}", grant.describe());
            for s in grant.shortfalls() {
                log::warn!("degraded: {s}");
            }
        };
        let r = match cli.motors {
            6 => hard_loop::run::<6>(&instance, &settings, shared, events, stop, on_grant),
            72 => hard_loop::run::<72>(&instance, &settings, shared, events, stop, on_grant),
            288 => hard_loop::run::<288>(&instance, &settings, shared, events, stop, on_grant),
            _ => hard_loop::run::<MOTORS>(&instance, &settings, shared, events, stop, on_grant),
        };
        done.store(true, Ordering::Relaxed);
        r
    });
    instance.leave();
    let summary = result.map_err(|e| e.to_string())?;
    log::info!(
        "stopped after {} cycles: {} plans accepted, {} refused, {} heap allocations in the loop after its first cycle",
        summary.cycles,
        summary.plans_accepted,
        summary.plans_refused,
        summary.heap_allocs
    );
    Ok(())
}

/// The reporter thread: events as they happen, statistics every `every` seconds.
fn report(
    shared: &LoopShared,
    mut events: EventReader<'_>,
    done: &AtomicBool,
    stop: &AtomicBool,
    every: f64,
) {
    let c = &shared.counters;
    let mut last = Instant::now();
    let mut last_cycles = 0u64;
    let mut last_sum = 0u64;
    let mut last_faults = platform::page_faults().0;
    let mut last_cpu = platform::cpu_time_s();
    let mut last_dropped = 0u64;
    // The plan's age as this thread sees it (10-ms resolution): a supervisor that died leaves rt-core on its last
    // plan, which is right, and this says so.
    let (mut seen_version, mut seen_at, mut stale_plan) = (0u64, Instant::now(), false);
    let mut last_safe = 0u64;
    while !done.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(10));
        let safe = c.safe_outputs.load(Ordering::Relaxed);
        if safe > last_safe {
            log::warn!(
                "{} cycles with a non-finite motor state or result: zero torque, observers held",
                safe - last_safe
            );
            last_safe = safe;
        }
        let version = c.plan_version.load(Ordering::Relaxed);
        if version != seen_version {
            if stale_plan {
                log::info!("plans arrive again: v{version}");
                stale_plan = false;
            }
            (seen_version, seen_at) = (version, Instant::now());
        } else if version > 0 && !stale_plan && seen_at.elapsed() > PLAN_STALE_AFTER {
            log::warn!(
                "no new plan for {:.1} s (is the supervisor running?): v{version} stays in force",
                seen_at.elapsed().as_secs_f64()
            );
            stale_plan = true;
        }
        while let Some(event) = events.take() {
            match event {
                LoopEvent::PlanRefused { version, error } => {
                    log::warn!("plan v{version} refused, the running plan stays: {error}")
                }
                LoopEvent::StateLost { last_tick } => log::warn!(
                    "no motor state since tick {last_tick}: hal-sim is gone; commands stop until it is back"
                ),
                LoopEvent::StatesSkipped { last_tick, tick } => log::warn!(
                    "{} states went by unanswered (ticks {} to {}): rt-core did not run for that long (the host \
                     took its CPU, or a task above its priority did); hal-sim counted them as misses",
                    tick - last_tick - 1,
                    last_tick + 1,
                    tick - 1
                ),
                LoopEvent::LockstepWaiting { tick, peer } => log::warn!(
                    "lockstep: {peer} has kept the cycle of tick {tick} waiting for a second; is it running?"
                ),
                LoopEvent::LockstepMismatch {
                    tick,
                    word_tick,
                    next_tick,
                } => log::warn!(
                    "lockstep: the supervisor's word is for tick {word_tick} (next {next_tick}) at tick {tick}; \
                     the plan in force stays"
                ),
                LoopEvent::StateResumed { tick, reprimed } => log::info!(
                    "motor state back at tick {tick}{}",
                    if reprimed {
                        " (a new hal-sim: observers re-primed from the measured state)"
                    } else {
                        ""
                    }
                ),
            }
        }
        let dropped = events.dropped();
        if dropped > last_dropped {
            log::warn!(
                "{} events not shown (the reporter fell behind); the counters include them",
                dropped - last_dropped
            );
            last_dropped = dropped;
        }
        let elapsed = last.elapsed().as_secs_f64();
        if every > 0.0 && elapsed >= every {
            let cycles = c.cycles.load(Ordering::Relaxed);
            let sum = c.response_ns_sum.load(Ordering::Relaxed);
            let faults = platform::page_faults().0;
            let cpu = platform::cpu_time_s();
            let n = cycles - last_cycles;
            let mean_us = if n > 0 {
                (sum - last_sum) as f64 / n as f64 / 1e3
            } else {
                0.0
            };
            log::info!(
                "{:.0} cycles/s, response mean {mean_us:.2} µs max {:.2} µs, plan v{} (age {:.0} ms), {} refused, \
                 heap allocs {}, page faults +{}, RSS {:.1} MiB, CPU {:.0} %",
                n as f64 / elapsed,
                c.max_response_ns.swap(0, Ordering::Relaxed) as f64 / 1e3,
                c.plan_version.load(Ordering::Relaxed),
                seen_at.elapsed().as_secs_f64() * 1e3,
                c.plans_refused.load(Ordering::Relaxed),
                c.heap_allocs.load(Ordering::Relaxed),
                faults - last_faults,
                platform::resident_bytes().unwrap_or(0) as f64 / (1024.0 * 1024.0),
                100.0 * (cpu - last_cpu) / elapsed,
            );
            last = Instant::now();
            last_cycles = cycles;
            last_sum = sum;
            last_faults = faults;
            last_cpu = cpu;
        }
    }
}
