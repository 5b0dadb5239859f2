//! `rt-jitter run`: the baseline, then the system launched with the same settings and attached to, side by side
//! with their ratios.

use super::attach::{AttachData, Progress, attach};
use super::baseline::{self, Baseline, BaselineSettings};
use super::report::{self, BaselineReport, Machine, Pair, Ratios, RunReport, SystemReport};
use super::stats::Stats;
use super::system::{Launched, SystemSettings};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The report's settings of a launched system measured for `duration`.
pub fn settings_of(
    s: &SystemSettings,
    duration: Duration,
) -> Result<report::SystemSettings, String> {
    let period_ns = fbc_timing::period_ns(s.rate_hz);
    let contract = s
        .stop_after
        .contract(period_ns)
        .map_err(|e| e.to_string())?;
    Ok(report::SystemSettings {
        rate_hz: s.rate_hz,
        wait: s.wait.clone(),
        priorities: s.priorities.map(Pair::of),
        cpus: s.cpus.map(Pair::of),
        duration_s: duration.as_secs_f64(),
        step_every_s: None,
        stop_after_ms: contract.stop_after_ns() as f64 / 1e6,
        stop_after_periods: contract.periods(period_ns),
    })
}

fn ratio(a: Option<Stats>, b: Option<Stats>, f: impl Fn(&Stats) -> f64) -> Option<f64> {
    let (a, b) = (a?, b?);
    let d = f(&b);
    (d > 0.0).then(|| f(&a) / d)
}

/// Measures the baseline with the system's priorities and CPUs, then the system, for `duration` each.
pub fn run_and_compare(
    s: &SystemSettings,
    duration: Duration,
    pong_exe: &Path,
    stop: &'static AtomicBool,
    progress: Option<&dyn Fn(&Progress)>,
) -> Result<(RunReport, AttachData, Baseline), String> {
    let period_ns = fbc_timing::period_ns(s.rate_hz);
    crate::realtime::binaries(s.bin_dir.as_deref())?;
    let settings = settings_of(s, duration)?;
    let base = baseline::measure(
        &BaselineSettings {
            period_ns,
            duration,
            priority: s.priorities.map(|p| p.0),
            cpus: s.cpus,
            pong_exe,
            progress: progress.is_some(),
        },
        stop,
    )?;
    if stop.load(Ordering::Relaxed) {
        return Err("stopped during the baseline".into());
    }
    let system = Launched::start(s)?;
    if progress.is_some() {
        eprintln!(
            "rt-jitter: system ({} wait, {:.0} Hz) for {:.1} s …",
            s.wait,
            s.rate_hz,
            duration.as_secs_f64()
        );
    }
    let granted = report::granted(&system.instance);
    let measured = attach(&system.instance, duration, stop, |p| {
        if let Some(f) = progress {
            f(p)
        }
    });
    system.stop()?;
    let d = measured?;
    let (ts, rs) = (d.wake_late.stats(), d.response.stats());
    let (bt, bp) = (base.timer.stats(), base.ping_pong.stats());
    let report = RunReport {
        machine: Machine::this(),
        settings,
        granted,
        baseline: BaselineReport::of(&base),
        system: SystemReport::of(&d),
        ratios: Ratios {
            hal_wake_late_p99_over_timer_p99: ratio(ts, bt, |s| s.p99_us),
            rt_core_response_p50_over_ping_pong_p50: ratio(rs, bp, |s| s.p50_us),
        },
        miss_rate: d.misses as f64 / d.ticks.max(1) as f64,
        baseline_late_half_period_rate: base.timer.count_above(period_ns / 2) as f64
            / base.timer.len().max(1) as f64,
    };
    Ok((report, d, base))
}
