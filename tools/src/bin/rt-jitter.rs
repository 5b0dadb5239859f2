//! `rt-jitter`: how close fbc's hard loop comes to what the machine allows, in one run — in the spirit of
//! `cyclictest`, for this system.
//!
//! - `attach`: measure a running system from its processes' own CLOCK_MONOTONIC stamps.
//! - `baseline`: the machine's limit at the same rate and priority: a bare `clock_nanosleep(TIMER_ABSTIME)` loop
//!   and a bare iceoryx2 two-process ping-pong.
//! - `run`: the baseline, then the system launched with the same settings and attached to, side by side.
//! - `suite`: the benchmark suite: the baseline and the system at 1, 10 and 20 kHz with each wait strategy; one JSON
//!   file and one markdown table (the kernel's figures are the divan benches').
//! - `soak`: the system for a long time under a repeating task, with a verdict.
//!
//! The binary parses and prints; the measurements are `fbc_tools::jitter`'s, one module a subcommand.

// clap shows these doc comments as `--help` verbatim, where a unit reads best in brackets ("[s]", "[Hz]"); rustdoc
// would take the brackets for links, and escaping them (`\[s\]`) shows the backslashes in `--help`.
#![allow(rustdoc::broken_intra_doc_links)]

use clap::{Args, Parser, Subcommand};
use fbc_process::ipc::Instance;
use fbc_process::platform::{self, RealtimeRequest};
use fbc_timing::StopAfter;
use fbc_tools::jitter::baseline::{self, BaselineSettings};
use fbc_tools::jitter::report::{
    self, AttachRun, BaselineReport, BaselineRun, Machine, SystemReport,
};
use fbc_tools::jitter::system::SystemSettings;
use fbc_tools::jitter::{self, Progress};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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
    /// How rt-core waits for each state. Default: event where rt-core shares hal-sim's CPU at SCHED_FIFO (hal-sim
    /// then steps the plant ahead below it), hybrid otherwise, as rt-launch chooses (docs/timing.md, "The plant
    /// steps ahead").
    #[arg(long, value_parser = ["spin", "hybrid", "event"])]
    wait: Option<String>,
    /// SCHED_FIFO priority of rt-core; hal-sim's clock and the baseline timer run 5 above it.
    #[arg(long, value_name = "P", default_value_t = fbc_tools::realtime::DEFAULT_PRIORITY)]
    priority: i32,
    /// CPUs of hal-sim and rt-core (and of the baseline's timer/ping and pong); H = R shares one. Default: both on
    /// the last CPU, as rt-launch places them.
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

/// The system's settings from the command line: FIFO priorities (hal-sim 5 above rt-core) and CPUs unless
/// `--normal-scheduling`, checked against this machine.
fn system_settings(sys: &SystemArgs, default_stop: StopAfter) -> Result<SystemSettings, String> {
    check_rate(sys.rate.rate_hz)?;
    if !(1..=94).contains(&sys.priority) {
        return Err(format!(
            "--priority {}: must be 1 to 94 (hal-sim runs 5 above)",
            sys.priority
        ));
    }
    let cpus = if sys.normal_scheduling {
        None
    } else {
        sys.cpus.or_else(fbc_tools::realtime::default_cpus)
    };
    if let Some((h, r)) = cpus {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if h >= n || r >= n {
            return Err(format!(
                "--cpus {h},{r}: this machine has CPUs 0 to {}",
                n - 1
            ));
        }
    }
    let stop_after = sys.stop_after(default_stop)?;
    stop_after
        .contract(fbc_timing::period_ns(sys.rate.rate_hz))
        .map_err(|e| e.to_string())?;
    let priorities =
        (!sys.normal_scheduling).then_some(fbc_tools::realtime::priorities(sys.priority));
    Ok(SystemSettings {
        rate_hz: sys.rate.rate_hz,
        wait: sys
            .wait
            .clone()
            .unwrap_or_else(|| fbc_tools::realtime::default_wait(cpus, priorities).to_string()),
        priorities,
        cpus,
        stop_after,
        bin_dir: sys.bin_dir.clone(),
    })
}

/// The once-a-second progress line of a measurement.
fn print_progress(p: &Progress) {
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

fn print_said(said: Vec<String>) {
    for line in said {
        println!("{line}");
    }
}

fn this_exe() -> Result<PathBuf, String> {
    std::env::current_exe().map_err(|e| format!("cannot locate rt-jitter itself: {e}"))
}

fn main() {
    platform::init_logging("rt-jitter");
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("rt-jitter: {e}");
        std::process::exit(2);
    }
}

fn stopped_note(stop: &AtomicBool) {
    if stop.load(Ordering::Relaxed) {
        println!("stopped: the report covers what was measured until then");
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
                hold_cpus_awake: priority.is_some(),
            });
            eprintln!("{}", g.describe());
            let inst = Instance::new(&instance).map_err(|e| e.to_string())?;
            baseline::pong(&inst, Duration::from_secs(86_400), stop)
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
            let exe = this_exe()?;
            let b = baseline::measure(
                &BaselineSettings {
                    period_ns,
                    duration: d,
                    priority,
                    cpus: cpu.map(|c| (c, (c + 1) % n)),
                    pong_exe: &exe,
                    progress: true,
                },
                stop,
            )?;
            stopped_note(stop);
            report::print_baseline(&b);
            let r = BaselineRun {
                machine: Machine::this(),
                settings: report::BaselineRunSettings {
                    rate_hz: rate.rate_hz,
                    priority,
                    cpu,
                    duration_s: duration,
                },
                baseline: BaselineReport::of(&b),
            };
            print_said(jitter::write_outputs(
                output.json.as_deref(),
                output.histogram.as_deref(),
                &r,
                None,
                Some(&b),
            )?);
            Ok(())
        }
        Command::Attach {
            instance,
            duration,
            output,
        } => {
            let d = check_duration(duration)?;
            let inst = Instance::new(&instance).map_err(|e| e.to_string())?;
            let granted = report::granted(&inst);
            let data = jitter::attach::attach(&inst, d, stop, print_progress)?;
            stopped_note(stop);
            report::print_attach(&data, &granted);
            let r = AttachRun {
                machine: Machine::this(),
                instance,
                granted,
                system: SystemReport::of(&data),
            };
            print_said(jitter::write_outputs(
                output.json.as_deref(),
                output.histogram.as_deref(),
                &r,
                Some(&data),
                None,
            )?);
            Ok(())
        }
        Command::Run {
            system,
            duration,
            output,
        } => {
            let d = check_duration(duration)?;
            // a measurement is not cut short by a safe stop, unless the contract is asked for
            let s = system_settings(&system, StopAfter::Seconds(60.0))?;
            let exe = this_exe()?;
            let (r, data, base) =
                jitter::run::run_and_compare(&s, d, &exe, stop, Some(&print_progress))?;
            stopped_note(stop);
            report::print_baseline(&base);
            report::print_attach(&data, &r.granted);
            report::print_comparison(&r);
            print_said(jitter::write_outputs(
                output.json.as_deref(),
                output.histogram.as_deref(),
                &r,
                Some(&data),
                Some(&base),
            )?);
            Ok(())
        }
        Command::Suite {
            duration,
            out,
            bin_dir,
        } => {
            let d = check_duration(duration)?;
            let exe = this_exe()?;
            print!("{}", jitter::suite::run(d, &out, bin_dir, &exe, stop)?);
            Ok(())
        }
        Command::Soak {
            system,
            duration,
            step_every,
            output,
        } => {
            let d = check_duration(duration)?;
            if !(step_every.is_finite() && (0.1..=600.0).contains(&step_every)) {
                return Err(format!("--step-every {step_every}: must be 0.1 to 600 s"));
            }
            let s = system_settings(&system, StopAfter::Default)?;
            let (r, data) = jitter::soak::run(
                &s,
                d,
                Duration::from_secs_f64(step_every),
                stop,
                &print_progress,
            )?;
            stopped_note(stop);
            report::print_attach(&data, &r.granted);
            jitter::soak::print(&r);
            print_said(jitter::write_outputs(
                output.json.as_deref(),
                output.histogram.as_deref(),
                &r,
                Some(&data),
                None,
            )?);
            if r.verdict.pass {
                println!("soak: PASS");
                Ok(())
            } else {
                Err(format!("soak FAILED: {}", r.verdict.failures.join("; ")))
            }
        }
    }
}
