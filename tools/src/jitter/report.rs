//! Every report rt-jitter writes, as serde structs: what `--json` writes is what these say, and what a reader gets
//! back (a soak's verdict is taken from the report itself, field by field, never by a key that could be renamed).

use super::attach::{AttachData, MissCauses};
use super::baseline::Baseline;
use super::stats::Stats;
use fbc_process::ipc::Instance;
use fbc_process::platform::ProcessRealtime;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The machine a report was measured on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    pub cpus: usize,
    pub kernel: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us`: how long a FIFO thread may run in every second.
    pub sched_rt_runtime_us: Option<i64>,
}

impl Machine {
    /// This machine.
    pub fn this() -> Machine {
        Machine {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            kernel: fbc_process::procinfo::kernel_release(),
            sched_rt_runtime_us: fbc_process::procinfo::sched_rt_runtime_us(),
        }
    }
}

/// hal-sim's and rt-core's values of one setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pair<T> {
    pub hal_sim: T,
    pub rt_core: T,
}

impl<T> Pair<T> {
    pub fn of((hal_sim, rt_core): (T, T)) -> Pair<T> {
        Pair { hal_sim, rt_core }
    }
}

/// What each process of the system runs with, from `/proc`: by node name.
pub type Granted = BTreeMap<String, Option<ProcessRealtime>>;

/// What the attached processes run with.
pub fn granted(instance: &Instance) -> Granted {
    instance
        .live_node_processes()
        .into_iter()
        .filter(|(name, _)| matches!(name.as_str(), "hal-sim" | "rt-core" | "supervisor"))
        .map(|(name, pid)| (name, pid.and_then(fbc_process::procinfo::process_realtime)))
        .collect()
}

/// The baseline's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineReport {
    pub timer_wake_late: Option<Stats>,
    pub timer_late_beyond_half_period: u64,
    pub timer_ticks: u64,
    pub ping_pong: Option<Stats>,
    pub granted: BaselineGrants,
}

/// What the baseline's two sides were granted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineGrants {
    pub timer_and_ping: String,
    pub pong: String,
}

impl BaselineReport {
    pub fn of(b: &Baseline) -> BaselineReport {
        BaselineReport {
            timer_wake_late: b.timer.stats(),
            timer_late_beyond_half_period: b.timer.count_above(b.period_ns / 2),
            timer_ticks: b.timer.len(),
            ping_pong: b.ping_pong.stats(),
            granted: BaselineGrants {
                timer_and_ping: b.timer_grant.clone(),
                pong: b.pong_grant.clone(),
            },
        }
    }
}

/// The system's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemReport {
    /// Motors of the system measured (absent from reports written before rt-jitter measured more than 18).
    #[serde(default)]
    pub motors: usize,
    pub hal_wake_late: Option<Stats>,
    pub rt_core_response: Option<Stats>,
    pub rt_core_compute: Option<Stats>,
    pub rt_core_receive: Option<Stats>,
    pub rt_core_publish: Option<Stats>,
    pub rt_core_plan_intake: Option<Stats>,
    pub end_to_end: Option<Stats>,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub worst_burst_misses: u64,
    pub worst_burst_from_s: Option<f64>,
    pub miss_causes: MissCauses,
    pub safe_stops: u64,
    pub simulator_stalls: u64,
    pub simulator_stalled_ms: f64,
    /// hal-sim's holds for rt-core and the world's real-time factor (reports written before they were counted
    /// read 0 and none).
    #[serde(default)]
    pub controller_holds: u64,
    #[serde(default)]
    pub controller_held_ms: f64,
    #[serde(default)]
    pub real_time_factor: Option<f64>,
    pub plan_swaps: u64,
    pub telemetry_gaps: u64,
    pub rate_hz: Option<f64>,
}

impl SystemReport {
    pub fn of(d: &AttachData) -> SystemReport {
        SystemReport {
            motors: d.motors,
            hal_wake_late: d.wake_late.stats(),
            rt_core_response: d.response.stats(),
            rt_core_compute: d.compute.stats(),
            rt_core_receive: d.receive.stats(),
            rt_core_publish: d.publish.stats(),
            rt_core_plan_intake: d.intake.stats(),
            end_to_end: d.end_to_end.stats(),
            ticks: d.ticks,
            deadline_misses: d.misses,
            worst_burst_misses: d.worst_burst_misses,
            worst_burst_from_s: d.worst_burst_from_s,
            miss_causes: d.miss_causes,
            safe_stops: d.safe_stops,
            simulator_stalls: d.simulator_stalls,
            simulator_stalled_ms: d.simulator_stalled_ns as f64 / 1e6,
            controller_holds: d.controller_holds,
            controller_held_ms: d.controller_held_ns as f64 / 1e6,
            real_time_factor: d.real_time_factor,
            plan_swaps: d.plan_swaps,
            telemetry_gaps: d.telemetry_gaps,
            rate_hz: (d.period_ns > 0).then(|| 1e9 / d.period_ns as f64),
        }
    }
}

/// `rt-jitter baseline`'s report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineRun {
    pub machine: Machine,
    pub settings: BaselineRunSettings,
    pub baseline: BaselineReport,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineRunSettings {
    pub rate_hz: f64,
    pub priority: Option<i32>,
    pub cpu: Option<usize>,
    pub duration_s: f64,
}

/// `rt-jitter attach`'s report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttachRun {
    pub machine: Machine,
    pub instance: String,
    pub granted: Granted,
    pub system: SystemReport,
}

/// How a launched system ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemSettings {
    pub rate_hz: f64,
    pub wait: String,
    pub priorities: Option<Pair<i32>>,
    pub cpus: Option<Pair<usize>>,
    pub duration_s: f64,
    /// The soak's time in each step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_every_s: Option<f64>,
    /// hal-sim's fault contract.
    pub stop_after_ms: f64,
    pub stop_after_periods: u64,
}

/// The system against the baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ratios {
    pub hal_wake_late_p99_over_timer_p99: Option<f64>,
    pub rt_core_response_p50_over_ping_pong_p50: Option<f64>,
}

/// `rt-jitter run`'s report, and each run of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub machine: Machine,
    pub settings: SystemSettings,
    pub granted: Granted,
    pub baseline: BaselineReport,
    pub system: SystemReport,
    pub ratios: Ratios,
    pub miss_rate: f64,
    pub baseline_late_half_period_rate: f64,
}

/// One run of the suite: its report, or why it failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SuiteRun {
    Done(Box<RunReport>),
    Failed {
        rate_hz: f64,
        wait: String,
        error: String,
    },
}

/// `rt-jitter suite`'s report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteReport {
    pub machine: Machine,
    pub duration_s: f64,
    pub runs: Vec<SuiteRun>,
}

/// One process's resident memory at the start and the end of a soak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Growth {
    pub start_bytes: u64,
    pub end_bytes: u64,
    pub growth_bytes: i64,
}

/// What a soak's task loop did, and what the system counted meanwhile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakCounts {
    pub steps: u64,
    pub steps_refused: u64,
    pub pushes: u64,
    pub task_errors: Vec<String>,
    pub plans_refused_by_rt_core: u64,
    pub rt_core_heap_allocs: u64,
    pub plans_built: u64,
    pub substitutions: u64,
    pub releases: u64,
    pub refusals: u64,
    pub resident_memory: BTreeMap<String, Growth>,
}

/// Whether a soak passed, and on what it failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub pass: bool,
    pub failures: Vec<String>,
}

/// `rt-jitter soak`'s report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakReport {
    pub machine: Machine,
    pub settings: SystemSettings,
    pub granted: Granted,
    pub system: SystemReport,
    pub soak: SoakCounts,
    pub verdict: Verdict,
}

/// Prints the baseline.
pub fn print_baseline(b: &Baseline) {
    println!("baseline ({})", b.timer_grant);
    if let Some(s) = b.timer.stats() {
        println!("{}", s.line("  T: timer wake-up lateness"));
    }
    println!(
        "  timer wake-ups later than half a period: {} of {}",
        b.timer.count_above(b.period_ns / 2),
        b.timer.len()
    );
    if let Some(s) = b.ping_pong.stats() {
        println!("{}", s.line("  P: ping-pong (published → answer)"));
    }
}

/// Prints the system's figures.
pub fn print_attach(d: &AttachData, granted: &Granted) {
    println!(
        "system: {} motors, {} ticks at {:.0} Hz{}, {} deadline misses{}, {} safe stops, {} simulator stalls ({:.1} \
         ms: hal-sim itself late, the world stood still, not misses), {} holds for rt-core ({:.1} ms: the world \
         waited for an answer rt-core had had less than half a period for), {} plan swaps{}",
        d.motors,
        d.ticks,
        if d.period_ns > 0 {
            1e9 / d.period_ns as f64
        } else {
            f64::NAN
        },
        d.real_time_factor
            .map_or(String::new(), |f| format!(" ({f:.2}× real time)")),
        d.misses,
        match d.worst_burst_from_s {
            Some(from) => format!(
                " (at most {} in {:.0} ms, from hal-sim's t = {from:.3} s)",
                d.worst_burst_misses,
                crate::realtime::BURST_WINDOW_S * 1e3
            ),
            None => String::new(),
        },
        d.safe_stops,
        d.simulator_stalls,
        d.simulator_stalled_ns as f64 / 1e6,
        d.controller_holds,
        d.controller_held_ns as f64 / 1e6,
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
    for (name, g) in granted {
        if let Some(g) = g {
            println!(
                "  {name}: {} {}, CPUs {}, {} KiB locked",
                g.policy, g.priority, g.cpus, g.locked_kib
            );
        }
    }
    for (label, r) in [
        ("  T: hal-sim wake-up lateness", &d.wake_late),
        ("  R: rt-core response", &d.response),
        ("  Rx: rt-core receive (state out → in hand)", &d.receive),
        ("  C: rt-core compute per cycle", &d.compute),
        ("  Tx: rt-core publish (computed → command out)", &d.publish),
        ("  I: rt-core plan intake (after the command)", &d.intake),
        ("  E: end to end (wake → command)", &d.end_to_end),
    ] {
        if let Some(s) = r.stats() {
            println!("{}", s.line(label));
        }
    }
}

/// Prints the system against the baseline.
pub fn print_comparison(r: &RunReport) {
    let f = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.2}×"));
    println!(
        "ratios: hal-sim wake-up lateness p99 / timer p99 = {} (target ≤ 1.2×); rt-core response p50 / ping-pong \
         p50 = {} (target ≤ 1.5×)",
        f(r.ratios.hal_wake_late_p99_over_timer_p99),
        f(r.ratios.rt_core_response_p50_over_ping_pong_p50)
    );
    println!(
        "deadline misses {:.4} % of ticks; baseline wake-ups later than half a period {:.4} %",
        100.0 * r.miss_rate,
        100.0 * r.baseline_late_half_period_rate
    );
}

/// The suite as a markdown table.
pub fn suite_markdown(r: &SuiteReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let m = &r.machine;
    let _ = writeln!(
        s,
        "Machine: {} CPUs, kernel {}, sched_rt_runtime_us {}; {} s per run.\n",
        m.cpus,
        m.kernel,
        m.sched_rt_runtime_us.map_or("?".into(), |v| v.to_string()),
        r.duration_s
    );
    let _ = writeln!(
        s,
        "| rate | wait | timer p99 (baseline) | hal-sim wake-up p99 | ratio | ping-pong p50 | rt-core response p50 / p99 | ratio | compute p50 | misses | baseline > T/2 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    let us = |v: Option<f64>| v.map_or("—".into(), |x| format!("{x:.2} µs"));
    let x = |v: Option<f64>| v.map_or("—".into(), |x| format!("{x:.2}×"));
    let pct = |v: f64| format!("{:.3} %", 100.0 * v);
    for run in &r.runs {
        match run {
            SuiteRun::Failed {
                rate_hz,
                wait,
                error,
            } => {
                let _ = writeln!(s, "| {rate_hz} Hz | {wait} | failed: {error} |||||||||");
            }
            SuiteRun::Done(run) => {
                let (b, y) = (&run.baseline, &run.system);
                let _ = writeln!(
                    s,
                    "| {} Hz | {} | {} | {} | {} | {} | {} / {} | {} | {} | {} | {} |",
                    run.settings.rate_hz,
                    run.settings.wait,
                    us(b.timer_wake_late.map(|s| s.p99_us)),
                    us(y.hal_wake_late.map(|s| s.p99_us)),
                    x(run.ratios.hal_wake_late_p99_over_timer_p99),
                    us(b.ping_pong.map(|s| s.p50_us)),
                    us(y.rt_core_response.map(|s| s.p50_us)),
                    us(y.rt_core_response.map(|s| s.p99_us)),
                    x(run.ratios.rt_core_response_p50_over_ping_pong_p50),
                    us(y.rt_core_compute.map(|s| s.p50_us)),
                    pct(run.miss_rate),
                    pct(run.baseline_late_half_period_rate),
                );
            }
        }
    }
    let _ = writeln!(
        s,
        "\nThe kernel, plan building and substitution: `cargo bench -p fbc-tools --bench control`, `--bench \
         kernel_ratio` and `--bench exceptions` (docs/timing.md)."
    );
    s
}
