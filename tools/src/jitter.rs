//! `rt-jitter`'s measurements: how close the hard loop comes to what the machine allows, in the spirit of
//! `cyclictest` but for this system.
//!
//! - [`Stats`] and [`Histogram`]: min / avg / max, p50 … p99.99 and 1-µs bins of a set of durations.
//! - [`timer_loop`]: the machine's limit for a periodic task, a bare `clock_nanosleep(TIMER_ABSTIME)` loop.
//! - [`ping`] / [`pong`]: the limit for a shared-memory round trip, a bare iceoryx2 ping-pong of the system's own
//!   message types between two processes.
//! - [`attach`]: a running system, from its own CLOCK_MONOTONIC stamps: hal-sim's wake-up lateness against its
//!   absolute deadlines, rt-core's response (state published → command published), compute time per cycle,
//!   end-to-end (hal-sim wake-up → command published), deadline misses and plan swaps.

use rt_core::abi::{HalStatus, MotorState, Telemetry, TorqueCommand};
use rt_core::ipc::{Instance, MOTORS, RECORD_BUFFER};
use rt_core::platform::{monotonic_ns, sleep_until_ns};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Summary statistics of durations, in µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub count: usize,
    pub min_us: f64,
    pub avg_us: f64,
    pub max_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p99_9_us: f64,
    pub p99_99_us: f64,
}

/// The q-quantile of sorted values by the nearest-rank rule: the smallest value with at least q·n values at or
/// below it.
pub fn nearest_rank(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl Stats {
    /// Statistics of `ns` (nanoseconds); `None` for no samples.
    pub fn from_ns(ns: &[u64]) -> Option<Stats> {
        if ns.is_empty() {
            return None;
        }
        let mut v = ns.to_vec();
        v.sort_unstable();
        let us = |x: u64| x as f64 / 1e3;
        let sum: u128 = v.iter().map(|&x| x as u128).sum();
        Some(Stats {
            count: v.len(),
            min_us: us(v[0]),
            avg_us: sum as f64 / v.len() as f64 / 1e3,
            max_us: us(v[v.len() - 1]),
            p50_us: us(nearest_rank(&v, 0.5)),
            p90_us: us(nearest_rank(&v, 0.9)),
            p99_us: us(nearest_rank(&v, 0.99)),
            p99_9_us: us(nearest_rank(&v, 0.999)),
            p99_99_us: us(nearest_rank(&v, 0.9999)),
        })
    }

    /// A cyclictest-style line: `label  Min  Avg  Max | p50 p90 p99 p99.9 p99.99` (µs).
    pub fn line(&self, label: &str) -> String {
        format!(
            "{label:<34} Min {:>8.2} Avg {:>8.2} Max {:>9.2} µs | p50 {:>7.2} p90 {:>7.2} p99 {:>8.2} \
             p99.9 {:>8.2} p99.99 {:>8.2}  ({} samples)",
            self.min_us,
            self.avg_us,
            self.max_us,
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p99_9_us,
            self.p99_99_us,
            self.count
        )
    }
}

/// Counts in 1-µs bins: bin k holds the values in [k, k+1) µs; values from `bins` µs up go to `overflow`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Histogram {
    pub bin_us: f64,
    pub counts: Vec<u64>,
    pub overflow: u64,
}

impl Histogram {
    pub fn from_ns(ns: &[u64], bins: usize) -> Histogram {
        let mut counts = vec![0u64; bins];
        let mut overflow = 0;
        for &x in ns {
            match counts.get_mut((x / 1000) as usize) {
                Some(c) => *c += 1,
                None => overflow += 1,
            }
        }
        Histogram {
            bin_us: 1.0,
            counts,
            overflow,
        }
    }
}

/// A bare periodic loop at `period_ns` on the calling thread (whose scheduling the caller has set): per tick,
/// how late `clock_nanosleep(TIMER_ABSTIME)` woke it [ns]. Runs `ticks` ticks or until `stop`.
pub fn timer_loop(period_ns: u64, ticks: u64, stop: &AtomicBool) -> Vec<u64> {
    let mut out = Vec::with_capacity(ticks as usize);
    let mut deadline = monotonic_ns() + period_ns;
    for _ in 0..ticks {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_ns(deadline);
        out.push(monotonic_ns().saturating_sub(deadline));
        deadline += period_ns;
    }
    out
}

/// The pong side of [`ping`]: answers every state on `instance` with a command stamped when it was published,
/// busy-polling as rt-core's spin wait does, until the ping says stop (tick `u64::MAX`) or `limit` has passed.
pub fn pong(instance: &Instance, limit: Duration) -> Result<(), String> {
    let node = instance.node("pong").map_err(|e| e.to_string())?;
    let sub = instance
        .motor_state::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let publ = instance
        .torque::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Ok(Some(s)) = sub.receive() {
            if s.tick == u64::MAX {
                return Ok(());
            }
            let mut c = TorqueCommand::<MOTORS>::zeroed();
            c.tick = s.tick;
            if let Ok(l) = publ.loan_uninit() {
                // the stamp travels in `status`: this is a measurement, not a command
                c.status = monotonic_ns();
                let _ = l.write_payload(c).send();
            }
        }
        std::hint::spin_loop();
    }
    Ok(())
}

/// The ping side: publishes a state every `period_ns` on `instance` (whose pong runs in another process) and
/// returns, per answered tick, "state published → answer published" [ns] from the two processes' stamps. The
/// first `warmup` ticks are not counted.
pub fn ping(
    instance: &Instance,
    period_ns: u64,
    ticks: u64,
    warmup: u64,
    stop: &AtomicBool,
) -> Result<Vec<u64>, String> {
    let node = instance.node("ping").map_err(|e| e.to_string())?;
    let publ = instance
        .motor_state::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let sub = instance
        .torque::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    // wait for the pong to connect
    let t0 = Instant::now();
    while !instance.live_nodes().iter().any(|n| n == "pong") {
        if t0.elapsed() > Duration::from_secs(5) || stop.load(Ordering::Relaxed) {
            return Err("the ping-pong partner process did not start".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(100));
    let mut out = Vec::with_capacity(ticks as usize);
    let mut deadline = monotonic_ns() + period_ns;
    for k in 1..=ticks + warmup {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_ns(deadline);
        deadline += period_ns;
        let mut s = MotorState::<MOTORS>::zeroed();
        s.tick = k;
        let Ok(l) = publ.loan_uninit() else { continue };
        let sent = monotonic_ns();
        let _ = l.write_payload(s).send();
        let start = monotonic_ns();
        loop {
            if let Ok(Some(c)) = sub.receive()
                && c.tick == k
            {
                if k > warmup {
                    out.push(c.status.saturating_sub(sent));
                }
                break;
            }
            if monotonic_ns() - start > 50 * period_ns {
                break;
            }
        }
    }
    let mut s = MotorState::<MOTORS>::zeroed();
    s.tick = u64::MAX;
    if let Ok(l) = publ.loan_uninit() {
        let _ = l.write_payload(s).send();
    }
    Ok(out)
}

/// What [`attach`] measured.
#[derive(Debug, Clone, Default)]
pub struct AttachData {
    /// hal-sim's wake-up lateness against its absolute deadline, per tick [ns].
    pub wake_late: Vec<u64>,
    /// rt-core: state published → command published [ns].
    pub response: Vec<u64>,
    /// rt-core's arithmetic per cycle [ns].
    pub compute: Vec<u64>,
    /// hal-sim's wake-up → rt-core's command published [ns].
    pub end_to_end: Vec<u64>,
    /// Ticks hal-sim ran while attached.
    pub ticks: u64,
    /// Deadline misses hal-sim counted while attached.
    pub misses: u64,
    /// Safe stops while attached.
    pub safe_stops: u64,
    /// Plan versions rt-core changed to while attached.
    pub plan_swaps: u64,
    /// Control period, from hal-sim's deadlines [ns].
    pub period_ns: u64,
    /// Telemetry records lost in the observer's buffer (the figures then cover fewer ticks).
    pub telemetry_gaps: u64,
}

/// Once-a-second progress of [`attach`].
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub elapsed_s: f64,
    pub ticks: u64,
    pub misses: u64,
    pub response_p50_us: f64,
    pub wake_late_max_us: f64,
}

/// Subscribes to the running system of `instance` for `duration` (or until `stop`) and measures it from the
/// processes' own stamps.
pub fn attach(
    instance: &Instance,
    duration: Duration,
    stop: &AtomicBool,
    mut progress: impl FnMut(&Progress),
) -> Result<AttachData, String> {
    for peer in ["hal-sim", "rt-core"] {
        if !instance.live_nodes().iter().any(|n| n == peer) {
            if let Some(e) = instance.access_error() {
                return Err(e.to_string());
            }
            return Err(format!(
                "instance \"{}\": no running {peer} to attach to",
                instance.name()
            ));
        }
    }
    let node = instance.node("rt-jitter").map_err(|e| e.to_string())?;
    let hal_sub = instance
        .hal_status::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(RECORD_BUFFER)
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let tel_sub = instance
        .telemetry::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(RECORD_BUFFER)
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let mut d = AttachData::default();
    // hal-sim's (tick, wake, publish) waiting for rt-core's telemetry of the same tick
    let mut published: VecDeque<(u64, u64, u64)> = VecDeque::new();
    let mut first_hal: Option<HalStatus<MOTORS>> = None;
    let mut last_hal: Option<HalStatus<MOTORS>> = None;
    let mut last_version: Option<u64> = None;
    let mut last_tel_tick: Option<u64> = None;
    let t0 = Instant::now();
    let mut next_progress = 1.0;
    let mut last_seen = Instant::now();
    while t0.elapsed() < duration && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(1));
        let mut got = false;
        while let Ok(Some(h)) = hal_sub.receive() {
            let h: HalStatus<MOTORS> = *h;
            got = true;
            if h.mode != rt_core::abi::HAL_RUNNING {
                last_hal = Some(h);
                continue;
            }
            first_hal.get_or_insert(h);
            d.wake_late.push(h.wake_ns.saturating_sub(h.deadline_ns));
            published.push_back((h.tick, h.wake_ns, h.stamp_ns));
            // the smallest step between consecutive ticks' deadlines: hal-sim moves its deadline on after a stall,
            // so one pair may be longer than a period, never shorter
            if let Some(p) = last_hal
                && h.tick == p.tick + 1
            {
                let step = h.deadline_ns.saturating_sub(p.deadline_ns);
                if step > 0 && (d.period_ns == 0 || step < d.period_ns) {
                    d.period_ns = step;
                }
            }
            last_hal = Some(h);
        }
        while let Ok(Some(t)) = tel_sub.receive() {
            let t: Telemetry<MOTORS> = *t;
            got = true;
            if let Some(prev) = last_tel_tick
                && t.tick > prev + 1
            {
                d.telemetry_gaps += t.tick - prev - 1;
            }
            last_tel_tick = Some(t.tick);
            if last_version.is_some_and(|v| v != t.plan_version) {
                d.plan_swaps += 1;
            }
            last_version = Some(t.plan_version);
            d.compute.push(t.compute_ns);
            while published.front().is_some_and(|&(k, _, _)| k < t.tick) {
                published.pop_front();
            }
            if let Some(&(k, wake, stamp)) = published.front()
                && k == t.tick
            {
                d.response.push(t.command_stamp_ns.saturating_sub(stamp));
                d.end_to_end.push(t.command_stamp_ns.saturating_sub(wake));
            }
        }
        if got {
            last_seen = Instant::now();
        } else if last_seen.elapsed() > Duration::from_secs(2) {
            return Err(format!(
                "instance \"{}\": no state or telemetry for 2 s (hal-sim or rt-core stopped?)",
                instance.name()
            ));
        }
        let elapsed = t0.elapsed().as_secs_f64();
        if elapsed >= next_progress {
            next_progress += 1.0;
            let tail = &d.response[d.response.len().saturating_sub(10_000)..];
            progress(&Progress {
                elapsed_s: elapsed,
                ticks: d.wake_late.len() as u64,
                misses: match (first_hal, last_hal) {
                    (Some(a), Some(b)) => b.misses - a.misses,
                    _ => 0,
                },
                response_p50_us: Stats::from_ns(tail).map_or(f64::NAN, |s| s.p50_us),
                wake_late_max_us: d.wake_late.iter().max().map_or(0.0, |&x| x as f64 / 1e3),
            });
        }
    }
    if let (Some(a), Some(b)) = (first_hal, last_hal) {
        d.ticks = b.tick.saturating_sub(a.tick) + 1;
        d.misses = b.misses.saturating_sub(a.misses);
        d.safe_stops = b.safe_stops.saturating_sub(a.safe_stops);
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_known_inputs() {
        // 1 … 10000 µs
        let v: Vec<u64> = (1..=10_000u64).rev().map(|k| k * 1000).collect();
        let s = Stats::from_ns(&v).unwrap();
        assert_eq!(s.count, 10_000);
        assert_eq!((s.min_us, s.max_us), (1.0, 10_000.0));
        assert!((s.avg_us - 5000.5).abs() < 1e-9);
        assert_eq!(s.p50_us, 5000.0);
        assert_eq!(s.p90_us, 9000.0);
        assert_eq!(s.p99_us, 9900.0);
        assert_eq!(s.p99_9_us, 9990.0);
        assert_eq!(s.p99_99_us, 9999.0);
        let one = Stats::from_ns(&[2500]).unwrap();
        assert_eq!((one.p50_us, one.p99_99_us, one.avg_us), (2.5, 2.5, 2.5));
        assert!(Stats::from_ns(&[]).is_none());
        assert_eq!(nearest_rank(&[1, 2, 3, 4], 0.5), 2);
        assert_eq!(nearest_rank(&[1, 2, 3, 4], 0.51), 3);
    }

    #[test]
    fn histogram_bins_by_microsecond() {
        let h = Histogram::from_ns(&[0, 999, 1000, 1999, 2000, 5_000, 9_999_999], 5);
        assert_eq!(h.counts, vec![2, 2, 1, 0, 0]);
        assert_eq!(h.overflow, 2);
        assert_eq!(h.counts.iter().sum::<u64>() + h.overflow, 7);
    }
}
