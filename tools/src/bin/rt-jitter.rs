//! `rt-jitter`: how close fbc's hard loop comes to what the machine allows, in one run — in the spirit of
//! `cyclictest`, for this system.
//!
//! - `attach`: measure a running system from its processes' own CLOCK_MONOTONIC stamps.
//! - `baseline`: the machine's limit at the same rate and priority: a bare `clock_nanosleep(TIMER_ABSTIME)` loop
//!   and a bare iceoryx2 two-process ping-pong.
//! - `run`: the baseline, then the system launched with the same settings and attached to, side by side.
//! - `suite`: the benchmark suite: the baseline, the system at 1, 10 and 20 kHz with each wait strategy, the
//!   kernel, plan-building and substitution benchmarks; one JSON file and one markdown table.

// clap shows these doc comments as `--help` verbatim, where a unit reads best in brackets ("[s]", "[Hz]"); rustdoc
// would take the brackets for links, and escaping them (`\[s\]`) shows the backslashes in `--help`.
#![allow(rustdoc::broken_intra_doc_links)]

use clap::{Args, Parser, Subcommand};
use fbc_process::ipc::Instance;
use fbc_process::platform::{self, RealtimeRequest};
use fbc_timing::StopAfter;
use fbc_tools::jitter::{self, AttachData, Histogram, Stats};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "rt-jitter",
    version,
    about = "Measure fbc's real-time loop against the machine's own limit (cyclictest-style)",
    long_about = "Measure fbc's real-time loop against the machine's own limit, cyclictest-style.\n\n\
        Every figure comes from the processes' own CLOCK_MONOTONIC stamps, not from when this tool saw them. \
        Each is printed as min / avg / max and p50 … p99.99 in µs. Long runs print a progress line every \
        second; Ctrl-C prints the report of what was measured so far.\n\n\
        Examples:\n  rt-jitter run --duration 30\n  rt-jitter attach --instance fbc --duration 10 --json j.json\n  \
        rt-jitter baseline --rate-hz 20000 --duration 5 --priority 85 --cpu 1\n  rt-jitter suite --out bench\n  \
        rt-jitter soak --duration 1800 --json soak.json"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Clone)]
struct Output {
    /// Write every figure as JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Write the histogram (1-µs bins, log counts, the baseline overlaid) to this PNG.
    #[arg(long, value_name = "FILE")]
    histogram: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Measure a running system (hal-sim and rt-core of an instance) for a while.
    Attach {
        /// Instance of the running system (`rt-launch --interactive --instance NAME`).
        #[arg(long, default_value = "fbc")]
        instance: String,
        /// How long to measure [s].
        #[arg(long, value_name = "S")]
        duration: f64,
        #[command(flatten)]
        output: Output,
    },
    /// The machine's limit: a bare clock_nanosleep loop and a bare iceoryx2 ping-pong.
    Baseline {
        #[command(flatten)]
        rate: Rate,
        /// How long to measure each [s].
        #[arg(long, value_name = "S")]
        duration: f64,
        /// SCHED_FIFO priority of the timer loop and the ping (the pong runs 5 below).
        #[arg(long, value_name = "P")]
        priority: Option<i32>,
        /// CPU of the timer loop and the ping; the pong runs on the next one.
        #[arg(long, value_name = "N")]
        cpu: Option<usize>,
        #[command(flatten)]
        output: Output,
    },
    /// Launch the system, take the baseline with the same settings, attach, and compare.
    Run {
        #[command(flatten)]
        system: SystemArgs,
        /// How long to measure [s] (the baseline takes as long again).
        #[arg(long, value_name = "S")]
        duration: f64,
        #[command(flatten)]
        output: Output,
    },
    /// The benchmark suite: one JSON file and one markdown table in --out.
    Suite {
        /// Length of each system run and of the baseline [s].
        #[arg(long, value_name = "S", default_value_t = 10.0)]
        duration: f64,
        /// Output folder for suite.json and suite.md.
        #[arg(long, value_name = "DIR", default_value = "bench")]
        out: PathBuf,
        /// Folder with the hal-sim, supervisor and rt-core binaries (default: beside rt-jitter).
        #[arg(long, value_name = "DIR")]
        bin_dir: Option<PathBuf>,
    },
    /// The soak: the system for a long time under a repeating task — Steps 1, 2, 3, 4 in a loop, a push on
    /// arm A in each Step 2 — measured as `attach` does, with each process's memory at the start and the end,
    /// plans refused, heap allocations, safe stops and step changes refused. The soak benchmark is
    /// `rt-jitter soak --duration 1800`; `cargo test` runs 60 s of it.
    Soak {
        #[command(flatten)]
        system: SystemArgs,
        /// How long [s].
        #[arg(long, value_name = "S")]
        duration: f64,
        /// Time in each step of the loop [s].
        #[arg(long, value_name = "S", default_value_t = 2.0)]
        step_every: f64,
        #[command(flatten)]
        output: Output,
    },
    /// (internal) the pong side of the ping-pong baseline.
    #[command(hide = true)]
    Pong {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        priority: Option<i32>,
        #[arg(long)]
        cpu: Option<usize>,
    },
}

#[derive(Args, Clone)]
struct Rate {
    /// Control rate [Hz].
    #[arg(long, value_name = "HZ", default_value_t = 10_000.0)]
    rate_hz: f64,
}

#[derive(Args, Clone)]
struct SystemArgs {
    #[command(flatten)]
    rate: Rate,
    /// How rt-core waits for each state.
    #[arg(long, default_value = "hybrid", value_parser = ["spin", "hybrid", "event"])]
    wait: String,
    /// SCHED_FIFO priority of rt-core; hal-sim's clock and the baseline timer run 5 above it.
    #[arg(long, value_name = "P", default_value_t = 80)]
    priority: i32,
    /// CPUs of hal-sim and rt-core (and of the baseline's timer/ping and pong). Default: the last two.
    #[arg(long, value_name = "H,R", value_parser = parse_cpus)]
    cpus: Option<(usize, usize)>,
    /// Run everything at normal priority, unpinned.
    #[arg(long)]
    normal_scheduling: bool,
    /// Folder with the hal-sim, supervisor and rt-core binaries (default: beside rt-jitter).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// hal-sim's fault contract: the safe stop after this long without a fresh command [s]. Default: `soak` the
    /// product's 0.02 (20 ms; a safe stop is reported, and the soak goes on in it), `run` 60 (a measurement is not
    /// cut short).
    #[arg(long, value_name = "S", conflicts_with = "max_misses")]
    stop_after: Option<f64>,
    /// The fault contract as N control periods without a fresh command (instead of --stop-after).
    #[arg(long, value_name = "N")]
    max_misses: Option<u32>,
}

impl SystemArgs {
    /// The fault contract asked for, or `default`.
    fn stop_after(&self, default: StopAfter) -> Result<StopAfter, String> {
        match StopAfter::from_options(self.stop_after, self.max_misses) {
            Ok(StopAfter::Default) => Ok(default),
            Ok(s) => Ok(s),
            Err(e) => Err(e.to_string()),
        }
    }
}

fn parse_cpus(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("\"{s}\": write two CPU numbers, H,R"))?;
    let n = |x: &str| {
        x.trim()
            .parse::<usize>()
            .map_err(|_| format!("\"{x}\" is not a CPU number"))
    };
    Ok((n(a)?, n(b)?))
}

fn check_duration(d: f64) -> Result<Duration, String> {
    if d.is_finite() && d > 0.0 && d <= 86_400.0 {
        Ok(Duration::from_secs_f64(d))
    } else {
        Err(format!("--duration {d}: must be > 0 and at most 86400 s"))
    }
}

fn check_rate(r: f64) -> Result<u64, String> {
    if r.is_finite() && (100.0..=100_000.0).contains(&r) {
        Ok((1e9 / r).round() as u64)
    } else {
        Err(format!("--rate-hz {r}: must be 100 to 100000"))
    }
}

fn last_two_cpus() -> Option<(usize, usize)> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    (n >= 2).then(|| (n - 2, n - 1))
}

fn machine() -> Value {
    json!({
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "kernel": platform::kernel_release(),
        "sched_rt_runtime_us": std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
            .ok().and_then(|s| s.trim().parse::<i64>().ok()),
    })
}

/// What the baseline measured.
struct Baseline {
    timer: Vec<u64>,
    ping_pong: Vec<u64>,
    timer_grant: String,
    pong_grant: String,
    period_ns: u64,
}

/// Runs the two baselines: the timer loop and the ping on a thread of their own with `priority` on `cpus.0`, the
/// pong as a child process with `priority − 5` on `cpus.1`.
fn baseline(
    period_ns: u64,
    duration: Duration,
    priority: Option<i32>,
    cpus: Option<(usize, usize)>,
    stop: &'static AtomicBool,
    progress: bool,
) -> Result<Baseline, String> {
    let ticks = (duration.as_secs_f64() * 1e9 / period_ns as f64) as u64;
    let req = RealtimeRequest {
        priority,
        cpu: cpus.map(|c| c.0),
        lock_memory: priority.is_some(),
        prefault_stack: 0,
    };
    if progress {
        eprintln!(
            "rt-jitter: baseline timer loop, {:.0} Hz for {:.1} s …",
            1e9 / period_ns as f64,
            duration.as_secs_f64()
        );
    }
    let timer_req = req.clone();
    let (timer, timer_grant) = std::thread::spawn(move || {
        let g = platform::apply_realtime(&timer_req);
        (jitter::timer_loop(period_ns, ticks, stop), g.describe())
    })
    .join()
    .map_err(|_| "the timer loop thread failed".to_string())?;
    if stop.load(Ordering::Relaxed) {
        return Ok(Baseline {
            timer,
            ping_pong: Vec::new(),
            timer_grant,
            pong_grant: String::new(),
            period_ns,
        });
    }
    if progress {
        eprintln!(
            "rt-jitter: baseline ping-pong for {:.1} s …",
            duration.as_secs_f64()
        );
    }
    let name = format!("jitter-pp-{}", std::process::id());
    let instance = Instance::new(&name).map_err(|e| e.to_string())?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut pong = std::process::Command::new(exe);
    pong.args(["pong", "--instance", &name]);
    if let Some(p) = priority {
        pong.args(["--priority", &(p - 5).max(1).to_string()]);
    }
    if let Some((_, c)) = cpus {
        pong.args(["--cpu", &c.to_string()]);
    }
    let mut child = pong
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the pong process: {e}"))?;
    let inst = instance.clone();
    let result = std::thread::spawn(move || {
        platform::apply_realtime(&req);
        jitter::ping(&inst, period_ns, ticks, 2000, stop)
    })
    .join()
    .map_err(|_| "the ping thread failed".to_string())?;
    // The ping's last state tells the pong to stop, and it then drops its node itself. Killed while it did, it left
    // its node's monitor files in /tmp/iceoryx2/nodes in about one run of six, which the dead-node removal below
    // did not clear. A pong that has not exited after two seconds (the ping failed before its last state) is
    // killed.
    let waited = Instant::now();
    while waited.elapsed() < Duration::from_secs(2) && matches!(child.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let out = child.wait_with_output().ok();
    let pong_grant = out
        .map(|o| String::from_utf8_lossy(&o.stderr).trim().to_string())
        .unwrap_or_default();
    instance.remove_dead_nodes();
    instance.remove_management_segment();
    Ok(Baseline {
        timer,
        ping_pong: result?,
        timer_grant,
        pong_grant,
        period_ns,
    })
}

fn stats_json(ns: &[u64]) -> Value {
    Stats::from_ns(ns).map_or(Value::Null, |s| serde_json::to_value(s).unwrap_or_default())
}

fn baseline_json(b: &Baseline) -> Value {
    let half = b.period_ns / 2;
    json!({
        "timer_wake_late": stats_json(&b.timer),
        "timer_late_beyond_half_period": b.timer.iter().filter(|&&l| l > half).count(),
        "timer_ticks": b.timer.len(),
        "ping_pong": stats_json(&b.ping_pong),
        "granted": {"timer_and_ping": b.timer_grant, "pong": b.pong_grant},
    })
}

fn print_baseline(b: &Baseline) {
    println!("baseline ({})", b.timer_grant);
    if let Some(s) = Stats::from_ns(&b.timer) {
        println!("{}", s.line("  T: timer wake-up lateness"));
    }
    let half = b.period_ns / 2;
    println!(
        "  timer wake-ups later than half a period: {} of {}",
        b.timer.iter().filter(|&&l| l > half).count(),
        b.timer.len()
    );
    if let Some(s) = Stats::from_ns(&b.ping_pong) {
        println!("{}", s.line("  P: ping-pong (published → answer)"));
    }
}

/// What the attached processes run with, from /proc.
fn granted(instance: &Instance) -> Value {
    let mut out = serde_json::Map::new();
    for (name, pid) in instance.live_node_processes() {
        if !matches!(name.as_str(), "hal-sim" | "rt-core" | "supervisor") {
            continue;
        }
        let v = pid
            .and_then(platform::process_realtime)
            .map_or(Value::Null, |p| serde_json::to_value(p).unwrap_or_default());
        out.insert(name, v);
    }
    Value::Object(out)
}

fn attach_json(d: &AttachData) -> Value {
    json!({
        "hal_wake_late": stats_json(&d.wake_late),
        "rt_core_response": stats_json(&d.response),
        "rt_core_compute": stats_json(&d.compute),
        "rt_core_receive": stats_json(&d.receive),
        "rt_core_publish": stats_json(&d.publish),
        "rt_core_plan_intake": stats_json(&d.intake),
        "end_to_end": stats_json(&d.end_to_end),
        "ticks": d.ticks,
        "deadline_misses": d.misses,
        "worst_burst_misses": d.worst_burst_misses,
        "worst_burst_from_s": d.worst_burst_from_s,
        "miss_causes": d.miss_causes,
        "safe_stops": d.safe_stops,
        "simulator_stalls": d.simulator_stalls,
        "simulator_stalled_ms": d.simulator_stalled_ns as f64 / 1e6,
        "plan_swaps": d.plan_swaps,
        "telemetry_gaps": d.telemetry_gaps,
        "rate_hz": if d.period_ns > 0 { 1e9 / d.period_ns as f64 } else { f64::NAN },
    })
}

fn print_attach(d: &AttachData, granted: &Value) {
    println!(
        "system: {} ticks at {:.0} Hz, {} deadline misses{}, {} safe stops, {} simulator stalls ({:.1} ms: hal-sim \
         itself late, the world stood still, not misses), {} plan swaps{}",
        d.ticks,
        if d.period_ns > 0 {
            1e9 / d.period_ns as f64
        } else {
            f64::NAN
        },
        d.misses,
        match d.worst_burst_from_s {
            Some(from) => format!(
                " (at most {} in {:.0} ms, from hal-sim's t = {from:.3} s)",
                d.worst_burst_misses,
                fbc_tools::realtime::BURST_WINDOW_S * 1e3
            ),
            None => String::new(),
        },
        d.safe_stops,
        d.simulator_stalls,
        d.simulator_stalled_ns as f64 / 1e6,
        d.plan_swaps,
        if d.telemetry_gaps > 0 {
            format!(
                ", {} telemetry records lost by this observer",
                d.telemetry_gaps
            )
        } else {
            String::new()
        }
    );
    let c = &d.miss_causes;
    if c.total() > 0 {
        println!(
            "  misses put down to: hal-sim woke late {}, hal-sim's plant step slow {}, rt-core's answer slow {}, \
             rt-core did not answer {}, unknown (records lost) {}",
            c.hal_woke_late, c.hal_slow_step, c.rt_core_slow, c.rt_core_no_answer, c.unknown
        );
    }
    if let Some(o) = granted.as_object() {
        for (name, g) in o {
            if g.is_null() {
                continue;
            }
            println!(
                "  {name}: {} {}, CPUs {}, {} KiB locked",
                g["policy"].as_str().unwrap_or("?"),
                g["priority"],
                g["cpus"].as_str().unwrap_or("?"),
                g["locked_kib"]
            );
        }
    }
    for (label, v) in [
        ("  T: hal-sim wake-up lateness", &d.wake_late),
        ("  R: rt-core response", &d.response),
        ("  Rx: rt-core receive (state out → in hand)", &d.receive),
        ("  C: rt-core compute per cycle", &d.compute),
        ("  Tx: rt-core publish (computed → command out)", &d.publish),
        ("  I: rt-core plan intake (after the command)", &d.intake),
        ("  E: end to end (wake → command)", &d.end_to_end),
    ] {
        if let Some(s) = Stats::from_ns(v) {
            println!("{}", s.line(label));
        }
    }
}

fn write_outputs(
    output: &Output,
    report: &Value,
    system: Option<&AttachData>,
    base: Option<&Baseline>,
) -> Result<(), String> {
    if let Some(path) = &output.json {
        let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())? + "\n";
        std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("json      {}", path.display());
    }
    if let Some(path) = &output.histogram {
        use fbc_tools::figures::HistogramPanel;
        let bins = 1000;
        let h = |v: &[u64]| Histogram::from_ns(v, bins);
        let (wake, resp, e2e) = system.map_or((None, None, None), |d| {
            (
                Some(h(&d.wake_late)),
                Some(h(&d.response)),
                Some(h(&d.end_to_end)),
            )
        });
        let (timer, pp) = base.map_or((None, None), |b| (Some(h(&b.timer)), Some(h(&b.ping_pong))));
        let mut panels = Vec::new();
        fn base_of<'a>(label: &str, x: &'a Option<Histogram>) -> Option<(String, &'a Histogram)> {
            x.as_ref().map(|x| (label.to_string(), x))
        }
        match &wake {
            Some(w) => panels.push(HistogramPanel {
                title: "hal-sim wake-up lateness against its absolute deadlines".into(),
                measured: ("hal-sim".into(), w),
                baseline: base_of("baseline: bare clock_nanosleep loop", &timer),
            }),
            None => {
                if let Some(t) = &timer {
                    panels.push(HistogramPanel {
                        title: "bare clock_nanosleep loop: wake-up lateness".into(),
                        measured: ("timer loop".into(), t),
                        baseline: None,
                    })
                }
            }
        }
        match &resp {
            Some(r) => panels.push(HistogramPanel {
                title: "rt-core response: state published → command published".into(),
                measured: ("rt-core".into(), r),
                baseline: base_of("baseline: bare iceoryx2 ping-pong", &pp),
            }),
            None => {
                if let Some(p) = &pp {
                    panels.push(HistogramPanel {
                        title: "bare iceoryx2 ping-pong: published → answer published".into(),
                        measured: ("ping-pong".into(), p),
                        baseline: None,
                    })
                }
            }
        }
        if let Some(e) = &e2e {
            panels.push(HistogramPanel {
                title: "end to end: hal-sim wake-up → command published".into(),
                measured: ("end to end".into(), e),
                baseline: None,
            });
        }
        fbc_tools::figures::write_histogram(path, &panels)?;
        println!("histogram {}", path.display());
    }
    Ok(())
}

fn ratio(a: Option<Stats>, b: Option<Stats>, f: impl Fn(&Stats) -> f64) -> Option<f64> {
    let (a, b) = (a?, b?);
    let d = f(&b);
    (d > 0.0).then(|| f(&a) / d)
}

/// The baseline and the system measured with the same settings, their ratios and the targets of issue 6.
/// The system launched by rt-jitter (`run`, `soak`) under a fresh instance, running interactively.
struct Launched {
    instance: Instance,
    runner: std::thread::JoinHandle<Result<(), String>>,
    system_stop: &'static AtomicBool,
    log_dir: PathBuf,
    priorities: Option<(i32, i32)>,
    cpus: Option<(usize, usize)>,
}

impl Launched {
    /// Stops the system and waits for the launcher; its error, if it failed.
    fn stop(self) -> Result<(), String> {
        self.system_stop.store(true, Ordering::Relaxed);
        match self.runner.join() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(format!("the system failed: {e}")),
            Err(_) => Err("the launcher thread failed".into()),
        }
    }
}

/// SCHED_FIFO priorities (hal-sim, rt-core) and CPUs (hal-sim, rt-core), each `None` where not asked for.
type Scheduling = (Option<(i32, i32)>, Option<(usize, usize)>);

fn scheduling(sys: &SystemArgs) -> Result<Scheduling, String> {
    let cpus = if sys.normal_scheduling {
        None
    } else {
        sys.cpus.or_else(last_two_cpus)
    };
    let priorities = (!sys.normal_scheduling).then_some((sys.priority + 5, sys.priority));
    if let Some((h, r)) = cpus {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if h >= n || r >= n {
            return Err(format!(
                "--cpus {h},{r}: this machine has CPUs 0 to {}",
                n - 1
            ));
        }
    }
    Ok((priorities, cpus))
}

/// Launches hal-sim, supervisor and rt-core with no scenario and waits until they run, then 1 s more for their
/// caches and observers to settle.
fn launch(sys: &SystemArgs, stop_after: StopAfter) -> Result<Launched, String> {
    stop_after
        .contract(fbc_timing::period_ns(sys.rate.rate_hz))
        .map_err(|e| e.to_string())?;
    let (priorities, cpus) = scheduling(sys)?;
    let name = fbc_tools::realtime::fresh_instance_name();
    let log_dir = std::env::temp_dir().join(format!("{name}-logs"));
    std::fs::create_dir_all(&log_dir).map_err(|e| e.to_string())?;
    let settings = fbc_tools::realtime::RealtimeSettings {
        rate_hz: sys.rate.rate_hz,
        wait: sys.wait.clone(),
        stop_after,
        priorities,
        cpus,
        bin_dir: sys.bin_dir.clone(),
        log_dir: log_dir.clone(),
        instance: Some(name.clone()),
        interactive: true,
        ..fbc_tools::realtime::RealtimeSettings::default()
    };
    let system_stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    let role = supervisor::role::Role::paper();
    let runner = std::thread::spawn(move || {
        fbc_tools::realtime::run(
            &role,
            &fbc_tools::realtime::Sources::default(),
            &fbc_tools::scenario::Scenario::paper(),
            &settings,
            1.0,
            system_stop,
            |_| {},
            |_| {},
        )
        .map(|_| ())
    });
    let instance = Instance::new(&name).map_err(|e| e.to_string())?;
    let t0 = std::time::Instant::now();
    while !["hal-sim", "rt-core", "supervisor"]
        .iter()
        .all(|p| instance.live_nodes().iter().any(|n| n == p))
    {
        if runner.is_finished() || t0.elapsed() > Duration::from_secs(20) {
            system_stop.store(true, Ordering::Relaxed);
            let e = runner.join().ok().and_then(|r| r.err()).unwrap_or_default();
            return Err(format!(
                "the system did not start (logs in {}): {e}",
                log_dir.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
    Ok(Launched {
        instance,
        runner,
        system_stop,
        log_dir,
        priorities,
        cpus,
    })
}

/// The once-a-second progress line of a measurement.
fn print_progress(p: &jitter::Progress) {
    eprintln!(
        "rt-jitter: {:>5.0} s  {} ticks  {} misses  response p50 {:.2} µs  wake-up lateness max {:.1} µs{}",
        p.elapsed_s,
        p.ticks,
        p.misses,
        p.response_p50_us,
        p.wake_late_max_us,
        match p.safe_stops {
            0 => String::new(),
            n =>
                format!("  SAFE STOPS: {n} (hal-sim's log says when; ticks in one are not counted)"),
        }
    );
}

fn run_and_compare(
    sys: &SystemArgs,
    duration: Duration,
    stop: &'static AtomicBool,
    progress: bool,
) -> Result<(Value, AttachData, Baseline), String> {
    let period_ns = check_rate(sys.rate.rate_hz)?;
    let (priorities, cpus) = scheduling(sys)?;
    fbc_tools::realtime::binaries(sys.bin_dir.as_deref())?;
    let base = baseline(
        period_ns,
        duration,
        priorities.map(|p| p.0),
        cpus,
        stop,
        progress,
    )?;
    if stop.load(Ordering::Relaxed) {
        return Err("stopped during the baseline".into());
    }
    let sys_run = launch(sys, sys.stop_after(StopAfter::Seconds(60.0))?)?;
    if progress {
        eprintln!(
            "rt-jitter: system ({} wait, {:.0} Hz) for {:.1} s …",
            sys.wait,
            sys.rate.rate_hz,
            duration.as_secs_f64()
        );
    }
    let granted = granted(&sys_run.instance);
    let measured = jitter::attach(&sys_run.instance, duration, stop, |p| {
        if progress {
            print_progress(p);
        }
    });
    sys_run.stop()?;
    let d = measured?;
    let ts = Stats::from_ns(&d.wake_late);
    let rs = Stats::from_ns(&d.response);
    let bt = Stats::from_ns(&base.timer);
    let bp = Stats::from_ns(&base.ping_pong);
    let half = period_ns / 2;
    let late_half =
        base.timer.iter().filter(|&&l| l > half).count() as f64 / base.timer.len().max(1) as f64;
    let miss_rate = d.misses as f64 / d.ticks.max(1) as f64;
    let report = json!({
        "machine": machine(),
        "settings": {
            "rate_hz": sys.rate.rate_hz,
            "wait": sys.wait,
            "priorities": priorities.map(|(h, r)| json!({"hal_sim": h, "rt_core": r})),
            "cpus": cpus.map(|(h, r)| json!({"hal_sim": h, "rt_core": r})),
            "duration_s": duration.as_secs_f64(),
        },
        "granted": granted,
        "baseline": baseline_json(&base),
        "system": attach_json(&d),
        "ratios": {
            "hal_wake_late_p99_over_timer_p99": ratio(ts, bt, |s| s.p99_us),
            "rt_core_response_p50_over_ping_pong_p50": ratio(rs, bp, |s| s.p50_us),
        },
        "miss_rate": miss_rate,
        "baseline_late_half_period_rate": late_half,
    });
    Ok((report, d, base))
}

fn print_comparison(report: &Value) {
    let r = &report["ratios"];
    let f = |v: &Value| v.as_f64().map_or("—".to_string(), |x| format!("{x:.2}×"));
    println!(
        "ratios: hal-sim wake-up lateness p99 / timer p99 = {} (target ≤ 1.2×); rt-core response p50 / ping-pong \
         p50 = {} (target ≤ 1.5×)",
        f(&r["hal_wake_late_p99_over_timer_p99"]),
        f(&r["rt_core_response_p50_over_ping_pong_p50"])
    );
    println!(
        "deadline misses {:.4} % of ticks; baseline wake-ups later than half a period {:.4} %",
        100.0 * report["miss_rate"].as_f64().unwrap_or(f64::NAN),
        100.0
            * report["baseline_late_half_period_rate"]
                .as_f64()
                .unwrap_or(f64::NAN)
    );
}

/// Median of `rounds` timings of `f` [ns per call], each round `iters` calls.
fn time_median(rounds: usize, iters: u32, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..rounds)
        .map(|_| {
            let t = std::time::Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_nanos() as f64 / iters as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn compute_benchmarks() -> Result<Value, String> {
    use fbc_contract::{Telemetry, TorqueCommand};
    use fbc_kernel::{ObserverState, cycle, linalg::mat_vec};
    use fbc_tools::fixtures::{paper_builder, running_state};
    use std::hint::black_box;
    fn one<const M: usize>() -> Result<Value, String> {
        let b = paper_builder(M / 6, 1e-4)?;
        let plan = b.build_nominal::<M>(2).map_err(|e| e.to_string())?;
        let state = running_state::<M>(&b);
        let mut obs = ObserverState::<M>::new();
        let mut cmd = Box::new(TorqueCommand::<M>::zeroed());
        let mut tel = Box::new(Telemetry::<M>::zeroed());
        let cycle_ns = time_median(31, 2000, || {
            cycle(
                black_box(&state),
                black_box(&plan),
                &mut obs,
                &mut cmd,
                &mut tel,
            )
        });
        let x = state.omega;
        let mut y = [0.0; M];
        let mv_ns = time_median(31, 2000, || {
            mat_vec(black_box(&plan.gain.cols), black_box(&x), &mut y)
        });
        let step = b.role().step(1).map_err(|e| e.to_string())?;
        let theta = b.role().robot.nominal_motor_angles();
        let refs = supervisor::plan::References::latch(
            step,
            &b.function_coordinates(step, &theta),
            &vec![0.0; M],
        );
        let mut p = fbc_contract::Plan::<M>::boxed_zeroed();
        let mut version = 1;
        let iters = if M > 100 { 1 } else { 10 };
        let build_ns = time_median(9, iters, || {
            version += 1;
            let req = supervisor::plan::PlanRequest {
                step: 1,
                theta0: &theta,
                references: &refs,
                version,
                linearised_tick: 0,
                built_ns: 0,
                substitutions: &[],
            };
            let _ = b.build(&req, &mut p);
        });
        let t = fbc_model::cooperative_jacobian(&step.function_matrix, &b.role().robot, &theta);
        let inv = supervisor::linalg::svd(&t).pseudoinverse();
        let t_pl = supervisor::limit::LimitVariable::Joint { arm: 0, joint: 2 }
            .mode(&b.role().robot, &theta);
        let mut cand: Vec<usize> = (0..M).collect();
        cand.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
        let policy = supervisor::exceptions::Policy {
            condition_max: 1e12,
            ..Default::default()
        };
        let sub_ns = time_median(9, iters, || {
            let _ = supervisor::exceptions::substitute(&policy, &t, &inv, &t_pl, &cand);
        });
        Ok(json!({
            "motors": M,
            "kernel_cycle_ns": cycle_ns,
            "mat_vec_ns": mv_ns,
            "cycle_over_mat_vec": cycle_ns / mv_ns,
            "plan_build_us": build_ns / 1e3,
            "substitution_us": sub_ns / 1e3,
        }))
    }
    Ok(json!([one::<18>()?, one::<72>()?, one::<288>()?]))
}

fn suite(
    duration: f64,
    out: &PathBuf,
    bin_dir: Option<PathBuf>,
    stop: &'static AtomicBool,
) -> Result<(), String> {
    let d = check_duration(duration)?;
    fbc_tools::realtime::binaries(bin_dir.as_deref())?;
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let mut runs = Vec::new();
    let configs: Vec<(f64, &str)> = [1_000.0, 10_000.0, 20_000.0]
        .iter()
        .flat_map(|&r| ["hybrid", "spin", "event"].map(|w| (r, w)))
        .collect();
    for (k, (rate, wait)) in configs.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        eprintln!(
            "rt-jitter suite: [{}/{}] {rate:.0} Hz, {wait} wait",
            k + 1,
            configs.len()
        );
        let sys = SystemArgs {
            rate: Rate { rate_hz: *rate },
            wait: wait.to_string(),
            priority: 80,
            cpus: None,
            normal_scheduling: false,
            bin_dir: bin_dir.clone(),
            stop_after: None,
            max_misses: None,
        };
        match run_and_compare(&sys, d, stop, false) {
            Ok((r, _, _)) => runs.push(r),
            Err(e) => runs.push(json!({"settings": {"rate_hz": rate, "wait": wait}, "error": e})),
        }
    }
    eprintln!("rt-jitter suite: kernel, plan-building and substitution benchmarks …");
    let compute = compute_benchmarks()?;
    let report =
        json!({"machine": machine(), "duration_s": duration, "runs": runs, "compute": compute});
    let json_path = out.join("suite.json");
    std::fs::write(
        &json_path,
        serde_json::to_string_pretty(&report).map_err(|e| e.to_string())? + "\n",
    )
    .map_err(|e| format!("cannot write {}: {e}", json_path.display()))?;
    let md = suite_markdown(&report);
    let md_path = out.join("suite.md");
    std::fs::write(&md_path, &md)
        .map_err(|e| format!("cannot write {}: {e}", md_path.display()))?;
    print!("{md}");
    println!(
        "json      {}\nmarkdown  {}",
        json_path.display(),
        md_path.display()
    );
    Ok(())
}

fn suite_markdown(r: &Value) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let m = &r["machine"];
    let _ = writeln!(
        s,
        "Machine: {} CPUs, kernel {}, sched_rt_runtime_us {}; {} s per run.\n",
        m["cpus"],
        m["kernel"].as_str().unwrap_or("?"),
        m["sched_rt_runtime_us"],
        r["duration_s"]
    );
    let _ = writeln!(
        s,
        "| rate | wait | timer p99 (baseline) | hal-sim wake-up p99 | ratio | ping-pong p50 | rt-core response p50 / p99 | ratio | compute p50 | misses | baseline > T/2 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    let us = |v: &Value| v.as_f64().map_or("—".into(), |x| format!("{x:.2} µs"));
    let x = |v: &Value| v.as_f64().map_or("—".into(), |x| format!("{x:.2}×"));
    let pct = |v: &Value| {
        v.as_f64()
            .map_or("—".into(), |x| format!("{:.3} %", 100.0 * x))
    };
    for run in r["runs"].as_array().into_iter().flatten() {
        let st = &run["settings"];
        if let Some(e) = run["error"].as_str() {
            let _ = writeln!(
                s,
                "| {} Hz | {} | failed: {e} |||||||||",
                st["rate_hz"],
                st["wait"].as_str().unwrap_or("?")
            );
            continue;
        }
        let b = &run["baseline"];
        let y = &run["system"];
        let _ = writeln!(
            s,
            "| {} Hz | {} | {} | {} | {} | {} | {} / {} | {} | {} | {} | {} |",
            st["rate_hz"],
            st["wait"].as_str().unwrap_or("?"),
            us(&b["timer_wake_late"]["p99_us"]),
            us(&y["hal_wake_late"]["p99_us"]),
            x(&run["ratios"]["hal_wake_late_p99_over_timer_p99"]),
            us(&b["ping_pong"]["p50_us"]),
            us(&y["rt_core_response"]["p50_us"]),
            us(&y["rt_core_response"]["p99_us"]),
            x(&run["ratios"]["rt_core_response_p50_over_ping_pong_p50"]),
            us(&y["rt_core_compute"]["p50_us"]),
            pct(&run["miss_rate"]),
            pct(&run["baseline_late_half_period_rate"]),
        );
    }
    let _ = writeln!(
        s,
        "\n| motors | kernel cycle | bare mat-vec | cycle / mat-vec | plan build (faer SVD) | substitution (decision + update) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for c in r["compute"].as_array().into_iter().flatten() {
        let _ = writeln!(
            s,
            "| {} | {:.0} ns | {:.1} ns | {:.2} | {:.1} µs | {:.2} µs |",
            c["motors"],
            c["kernel_cycle_ns"].as_f64().unwrap_or(f64::NAN),
            c["mat_vec_ns"].as_f64().unwrap_or(f64::NAN),
            c["cycle_over_mat_vec"].as_f64().unwrap_or(f64::NAN),
            c["plan_build_us"].as_f64().unwrap_or(f64::NAN),
            c["substitution_us"].as_f64().unwrap_or(f64::NAN),
        );
    }
    s
}

fn main() {
    platform::init_logging("rt-jitter");
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("rt-jitter: {e}");
        std::process::exit(2);
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let stop = platform::install_stop_flag();
    match cli.command {
        Command::Pong {
            instance,
            priority,
            cpu,
        } => {
            let g = platform::apply_realtime(&RealtimeRequest {
                priority,
                cpu,
                lock_memory: priority.is_some(),
                prefault_stack: 0,
            });
            eprintln!("{}", g.describe());
            let inst = Instance::new(&instance).map_err(|e| e.to_string())?;
            jitter::pong(&inst, Duration::from_secs(86_400), stop)
        }
        Command::Baseline {
            rate,
            duration,
            priority,
            cpu,
            output,
        } => {
            let period_ns = check_rate(rate.rate_hz)?;
            let d = check_duration(duration)?;
            let n = std::thread::available_parallelism().map_or(1, |n| n.get());
            if let Some(c) = cpu
                && c >= n
            {
                return Err(format!("--cpu {c}: this machine has CPUs 0 to {}", n - 1));
            }
            if let Some(p) = priority
                && !(1..=99).contains(&p)
            {
                return Err(format!("--priority {p}: SCHED_FIFO priorities are 1 to 99"));
            }
            let cpus = cpu.map(|c| (c, (c + 1) % n));
            let b = baseline(period_ns, d, priority, cpus, stop, true)?;
            if stop.load(Ordering::Relaxed) {
                println!("stopped: the report covers what was measured until then");
            }
            print_baseline(&b);
            let report = json!({
                "machine": machine(),
                "settings": {"rate_hz": rate.rate_hz, "priority": priority, "cpu": cpu, "duration_s": duration},
                "baseline": baseline_json(&b),
            });
            write_outputs(&output, &report, None, Some(&b))
        }
        Command::Attach {
            instance,
            duration,
            output,
        } => {
            let d = check_duration(duration)?;
            let inst = Instance::new(&instance).map_err(|e| e.to_string())?;
            let granted = granted(&inst);
            let data = jitter::attach(&inst, d, stop, |p| {
                print_progress(p);
            })?;
            if stop.load(Ordering::Relaxed) {
                println!("stopped: the report covers what was measured until then");
            }
            print_attach(&data, &granted);
            let report = json!({
                "machine": machine(),
                "instance": instance,
                "granted": granted,
                "system": attach_json(&data),
            });
            write_outputs(&output, &report, Some(&data), None)
        }
        Command::Run {
            system,
            duration,
            output,
        } => {
            let d = check_duration(duration)?;
            if !(1..=94).contains(&system.priority) {
                return Err(format!(
                    "--priority {}: must be 1 to 94 (hal-sim runs 5 above)",
                    system.priority
                ));
            }
            let (report, data, base) = run_and_compare(&system, d, stop, true)?;
            if stop.load(Ordering::Relaxed) {
                println!("stopped: the report covers what was measured until then");
            }
            print_baseline(&base);
            print_attach(&data, &report["granted"]);
            print_comparison(&report);
            write_outputs(&output, &report, Some(&data), Some(&base))
        }
        Command::Suite {
            duration,
            out,
            bin_dir,
        } => suite(duration, &out, bin_dir, stop),
        Command::Soak {
            system,
            duration,
            step_every,
            output,
        } => soak(&system, duration, step_every, &output, stop),
    }
}

/// Resident memory of each live process of the instance \[bytes\], by node name; not this process's own (the
/// launcher's thread and the observer, whose figures grow with the run by design).
fn resident(instance: &Instance) -> std::collections::BTreeMap<String, u64> {
    let mut out = std::collections::BTreeMap::new();
    let me = std::process::id() as i32;
    // A process can have several nodes (rt-core's loop and its plan-intake thread): one entry a process, under
    // its shortest node name, which is the process's.
    let mut by_pid = std::collections::BTreeMap::<i32, String>::new();
    for (name, pid) in instance.live_node_processes() {
        if let Some(pid) = pid.filter(|&p| p != me) {
            let e = by_pid.entry(pid).or_insert_with(|| name.clone());
            if name.len() < e.len() {
                *e = name;
            }
        }
    }
    for (pid, name) in by_pid {
        let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
            continue;
        };
        if let Some(kb) = text
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        {
            out.insert(name, kb * 1024);
        }
    }
    out
}

fn supervisor_status(instance: &Instance) -> Result<Value, String> {
    use fbc_contract::{CLI_OP_STATUS, CliRequest};
    let node = instance
        .node("rt-jitter-status")
        .map_err(|e| e.to_string())?;
    let factory = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;
    let reply = fbc_process::ipc::call(
        instance,
        &factory,
        "supervisor",
        CliRequest::new(CLI_OP_STATUS, 0, None),
        Duration::from_secs(2),
    )
    .map_err(|e| e.to_string())?;
    serde_json::from_str(reply.text()).map_err(|e| format!("malformed status reply: {e}"))
}

/// What the soak's task loop did.
#[derive(Default)]
struct TaskLoop {
    steps: u64,
    steps_refused: u64,
    pushes: u64,
    errors: Vec<String>,
}

/// Steps 1 → 4 in a loop, `every` apart, with a push on arm A in each Step 2, until `done`.
fn task_loop(name: &str, every: Duration, done: &AtomicBool) -> TaskLoop {
    use fbc_contract::{CLI_OP_STEP, CliRequest, HAL_OP_PUSH, HalRequest};
    let mut r = TaskLoop::default();
    let setup = || -> Result<_, String> {
        let instance = Instance::new(name).map_err(|e| e.to_string())?;
        let node = instance.node("rt-jitter-task").map_err(|e| e.to_string())?;
        let sup = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;
        let hal = instance.hal_control(&node).map_err(|e| e.to_string())?;
        Ok((instance, node, sup, hal))
    };
    let (instance, _node, sup, hal) = match setup() {
        Ok(x) => x,
        Err(e) => {
            r.errors.push(e);
            return r;
        }
    };
    let timeout = Duration::from_secs(2);
    let mut k = 0u64;
    while !done.load(Ordering::Relaxed) {
        let step = 1 + k % 4;
        k += 1;
        match fbc_process::ipc::call(
            &instance,
            &sup,
            "supervisor",
            CliRequest::new(CLI_OP_STEP, step, None),
            timeout,
        ) {
            Ok(reply) if reply.ok == 1 => r.steps += 1,
            Ok(reply) => {
                r.steps_refused += 1;
                r.errors.push(format!("step {step}: {}", reply.text()));
            }
            Err(e) => r.errors.push(format!("step {step}: {e}")),
        }
        if step == 2 {
            let push = HalRequest {
                arm: 0,
                duration_s: 0.5 * every.as_secs_f64(),
                peak: 1.0,
                direction: [0.0, 1.0, 0.0],
                ..HalRequest::new(HAL_OP_PUSH)
            };
            match fbc_process::ipc::call(&instance, &hal, "hal-sim", push, timeout) {
                Ok(reply) if reply.ok == 1 => r.pushes += 1,
                Ok(reply) => r.errors.push(format!("push: {}", reply.text())),
                Err(e) => r.errors.push(format!("push: {e}")),
            }
        }
        let t0 = std::time::Instant::now();
        while t0.elapsed() < every && !done.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    r.errors.truncate(20);
    r
}

fn soak(
    sys: &SystemArgs,
    duration: f64,
    step_every: f64,
    output: &Output,
    stop: &'static AtomicBool,
) -> Result<(), String> {
    let d = check_duration(duration)?;
    check_rate(sys.rate.rate_hz)?;
    if !(step_every.is_finite() && (0.1..=600.0).contains(&step_every)) {
        return Err(format!("--step-every {step_every}: must be 0.1 to 600 s"));
    }
    if !(1..=94).contains(&sys.priority) {
        return Err(format!(
            "--priority {}: must be 1 to 94 (hal-sim runs 5 above)",
            sys.priority
        ));
    }
    let stop_after = sys.stop_after(StopAfter::Default)?;
    let contract = stop_after
        .contract(fbc_timing::period_ns(sys.rate.rate_hz))
        .map_err(|e| e.to_string())?;
    fbc_tools::realtime::binaries(sys.bin_dir.as_deref())?;
    let l = launch(sys, stop_after)?;
    let granted = granted(&l.instance);
    let (rss_0, status_0) = (resident(&l.instance), supervisor_status(&l.instance)?);
    let done: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    let name = l.instance.name().to_string();
    let every = Duration::from_secs_f64(step_every);
    let task = std::thread::spawn(move || task_loop(&name, every, done));
    eprintln!(
        "rt-jitter: soak for {:.0} s ({} wait, {:.0} Hz, a step every {step_every} s); logs in {}",
        duration,
        sys.wait,
        sys.rate.rate_hz,
        l.log_dir.display()
    );
    let measured = jitter::attach(&l.instance, d, stop, |p| {
        print_progress(p);
    });
    done.store(true, Ordering::Relaxed);
    let task = task
        .join()
        .map_err(|_| "the task loop failed".to_string())?;
    let (rss_1, status_1) = (resident(&l.instance), supervisor_status(&l.instance));
    let (priorities, cpus) = (l.priorities, l.cpus);
    l.stop()?;
    let data = measured?;
    let status_1 = status_1?;
    let counter = |s: &Value, k: &str| s["rt_core"][k].as_u64().unwrap_or(0);
    let soft = |s: &Value, k: &str| s["soft_loop"][k].as_u64().unwrap_or(0);
    let growth: serde_json::Map<String, Value> = rss_0
        .iter()
        .map(|(name, &a)| {
            let b = rss_1.get(name).copied().unwrap_or(a);
            (
                name.clone(),
                json!({"start_bytes": a, "end_bytes": b, "growth_bytes": b as i64 - a as i64}),
            )
        })
        .collect();
    let report = json!({
        "machine": machine(),
        "settings": {
            "rate_hz": sys.rate.rate_hz,
            "wait": sys.wait,
            "priorities": priorities.map(|(h, r)| json!({"hal_sim": h, "rt_core": r})),
            "cpus": cpus.map(|(h, r)| json!({"hal_sim": h, "rt_core": r})),
            "duration_s": duration,
            "step_every_s": step_every,
            "stop_after_ms": contract.stop_after_ns() as f64 / 1e6,
            "stop_after_periods": contract.periods(fbc_timing::period_ns(sys.rate.rate_hz)),
        },
        "granted": granted,
        "system": attach_json(&data),
        "soak": {
            "steps": task.steps,
            "steps_refused": task.steps_refused,
            "pushes": task.pushes,
            "task_errors": task.errors,
            "plans_refused_by_rt_core": counter(&status_1, "plans_refused") - counter(&status_0, "plans_refused"),
            "rt_core_heap_allocs": counter(&status_1, "heap_allocs"),
            "plans_built": soft(&status_1, "plans_built") - soft(&status_0, "plans_built"),
            "substitutions": soft(&status_1, "substitutions") - soft(&status_0, "substitutions"),
            "releases": soft(&status_1, "releases") - soft(&status_0, "releases"),
            "refusals": soft(&status_1, "refusals") - soft(&status_0, "refusals"),
            "resident_memory": growth,
        },
    });
    let failures = soak_failures(&report);
    let mut report = report;
    report["verdict"] = json!({"pass": failures.is_empty(), "failures": failures});
    if stop.load(Ordering::Relaxed) {
        println!("stopped: the report covers what was measured until then");
    }
    print_attach(&data, &granted);
    let sk = &report["soak"];
    println!(
        "soak: {} step changes ({} refused), {} pushes, {} plans built, {} refused by rt-core, {} heap allocations in the loop",
        sk["steps"],
        sk["steps_refused"],
        sk["pushes"],
        sk["plans_built"],
        sk["plans_refused_by_rt_core"],
        sk["rt_core_heap_allocs"]
    );
    println!(
        "limits: {} substitutions, {} releases, {} refused",
        sk["substitutions"], sk["releases"], sk["refusals"]
    );
    for (name, g) in sk["resident_memory"].as_object().into_iter().flatten() {
        println!(
            "memory {name:<10} {:.1} MiB → {:.1} MiB ({:+} KiB)",
            g["start_bytes"].as_f64().unwrap_or(0.0) / 1048576.0,
            g["end_bytes"].as_f64().unwrap_or(0.0) / 1048576.0,
            g["growth_bytes"].as_i64().unwrap_or(0) / 1024
        );
    }
    for e in &task.errors {
        println!("task: {e}");
    }
    write_outputs(output, &report, Some(&data), None)?;
    if failures.is_empty() {
        println!("soak: PASS");
        Ok(())
    } else {
        Err(format!("soak FAILED: {}", failures.join("; ")))
    }
}

/// Most that hal-sim's and rt-core's resident memory may grow over a soak: their memory is locked and preallocated,
/// so any growth is a leak; 64 KiB leaves room for the kernel's own accounting.
const SOAK_RT_GROWTH: i64 = 64 << 10;
/// Most that the supervisor's may grow: it keeps the newest 4096 exception events, about 1 MiB, plus the allocator's.
const SOAK_SUPERVISOR_GROWTH: i64 = 4 << 20;

/// What a soak failed on, from its report: a safe stop, a refused step, an error of the task loop, a plan refused
/// by rt-core, a heap allocation in the loop, or memory growth past the bounds above.
fn soak_failures(report: &Value) -> Vec<String> {
    let (sys, sk) = (&report["system"], &report["soak"]);
    let n = |v: &Value| v.as_u64().unwrap_or(0);
    let mut f = Vec::new();
    for (count, what) in [
        (n(&sys["safe_stops"]), "safe stops"),
        (n(&sk["steps_refused"]), "step changes refused"),
        (
            sk["task_errors"].as_array().map_or(0, |e| e.len() as u64),
            "task-loop errors",
        ),
        (
            n(&sk["plans_refused_by_rt_core"]),
            "plans refused by rt-core",
        ),
        (
            n(&sk["rt_core_heap_allocs"]),
            "heap allocations in rt-core's loop",
        ),
    ] {
        if count > 0 {
            f.push(format!("{count} {what}"));
        }
    }
    for (name, g) in sk["resident_memory"].as_object().into_iter().flatten() {
        let growth = g["growth_bytes"].as_i64().unwrap_or(0);
        let bound = if name == "supervisor" {
            SOAK_SUPERVISOR_GROWTH
        } else {
            SOAK_RT_GROWTH
        };
        if growth > bound {
            f.push(format!(
                "{name} grew by {} KiB (at most {} KiB)",
                growth >> 10,
                bound >> 10
            ));
        }
    }
    f
}
