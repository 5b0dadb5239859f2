//! A running system measured from its own CLOCK_MONOTONIC stamps: hal-sim's wake-up lateness against its absolute
//! deadlines, rt-core's response (state published → command published) in its three parts, the plan intake, end to
//! end (hal-sim's wake-up → command published), deadline misses and what each is put down to, plan swaps, the
//! simulator's stalls. Every distribution in constant memory ([`Recorder`]).

use super::stats::Recorder;
use fbc_contract::{HalStatus, Telemetry};
use fbc_process::ipc::{Instance, MOTOR_COUNTS, record_buffer};
use iceoryx2::prelude::{Node, ipc};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the deadline misses happened. hal-sim misses at tick k+1 when rt-core's answer to state k is not there as
/// it wakes; each miss is put down to the side that used up the period, from the processes' own stamps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissCauses {
    /// hal-sim published state k late, and mostly because it woke late: the machine's timer.
    pub hal_woke_late: u64,
    /// hal-sim published state k late though it woke in time: its plant step took long (it lost the CPU while
    /// it worked).
    pub hal_slow_step: u64,
    /// State k was out in time, and rt-core's answer took longer than a tenth of a period.
    pub rt_core_slow: u64,
    /// State k was out in time, and rt-core never answered it (it was not running then, or answered a later one).
    pub rt_core_no_answer: u64,
    /// The observer lost hal-sim's record of the missed state, or rt-core's record of its answer, so the miss
    /// cannot be put down to either side.
    pub unknown: u64,
}

impl MissCauses {
    /// Every miss counted.
    pub fn total(&self) -> u64 {
        self.hal_woke_late
            + self.hal_slow_step
            + self.rt_core_slow
            + self.rt_core_no_answer
            + self.unknown
    }
}

/// One published state, as hal-sim's status reported it, and rt-core's answer to it.
#[derive(Debug, Clone, Copy)]
struct Published {
    tick: u64,
    deadline_ns: u64,
    wake_ns: u64,
    stamp_ns: u64,
    /// rt-core's command stamp for this state.
    answer_ns: Option<u64>,
    /// The observer lost telemetry records around this state: no answer seen does not mean none was given.
    answer_lost: bool,
    /// hal-sim counted a miss at the next tick: the answer to this state was not there.
    missed: bool,
}

/// Sorts deadline misses into [`MissCauses`] from hal-sim's status records and rt-core's answers, as they stream
/// in. It keeps the last [`MissClassifier::WINDOW`] states, so answers that arrive after the next state still
/// find theirs, and memory stays bounded on a long run.
#[derive(Debug, Default)]
pub struct MissClassifier {
    states: VecDeque<Published>,
    /// hal-sim's miss counter at the last record, and the misses it counted in all.
    last_misses: Option<u64>,
    counted: u64,
    causes: MissCauses,
}

impl MissClassifier {
    /// States kept for answers to arrive (0.8 s at 10 kHz).
    pub const WINDOW: usize = 8192;

    /// Takes hal-sim's status record of a tick (records of every mode; misses are counted only while running).
    pub fn hal<const M: usize>(&mut self, h: &HalStatus<M>, period_ns: u64) {
        if let Some(prev) = self.last_misses {
            let new = h.misses.saturating_sub(prev);
            self.counted += new;
            if new > 0
                && let Some(s) = self.states.back_mut()
                && s.tick + 1 == h.tick
            {
                s.missed = true;
            }
        }
        self.last_misses = Some(h.misses);
        self.states.push_back(Published {
            tick: h.tick,
            deadline_ns: h.deadline_ns,
            wake_ns: h.wake_ns,
            stamp_ns: h.stamp_ns,
            answer_ns: None,
            answer_lost: false,
            missed: false,
        });
        while self.states.len() > Self::WINDOW {
            if let Some(s) = self.states.pop_front() {
                self.classify(&s, period_ns);
            }
        }
    }

    /// Takes rt-core's answer to the state of `tick`.
    pub fn answer(&mut self, tick: u64, command_stamp_ns: u64) {
        // in tick order, with a gap wherever the observer lost a status record
        let i = self.states.partition_point(|s| s.tick < tick);
        if let Some(s) = self.states.get_mut(i)
            && s.tick == tick
        {
            s.answer_ns = Some(command_stamp_ns);
        }
    }

    /// Says that the observer lost the telemetry records of rt-core's answers to some of the states `ticks`.
    pub fn answers_lost(&mut self, ticks: std::ops::Range<u64>) {
        // the states are in tick order
        let start = self.states.partition_point(|s| s.tick < ticks.start);
        let end = self.states.partition_point(|s| s.tick < ticks.end);
        for s in self.states.range_mut(start..end.max(start)) {
            s.answer_lost = true;
        }
    }

    fn classify(&mut self, s: &Published, period_ns: u64) {
        if !s.missed {
            return;
        }
        let c = &mut self.causes;
        let hal_late = |c: &mut MissCauses| {
            if s.wake_ns.saturating_sub(s.deadline_ns) >= s.stamp_ns.saturating_sub(s.wake_ns) {
                c.hal_woke_late += 1;
            } else {
                c.hal_slow_step += 1;
            }
        };
        match s.answer_ns {
            // an ordinary answer that still came too late: the state was out too late
            Some(a) if a.saturating_sub(s.stamp_ns) <= period_ns / 10 => hal_late(c),
            Some(_) => c.rt_core_slow += 1,
            None if s.stamp_ns.saturating_sub(s.deadline_ns) > period_ns / 2 => hal_late(c),
            None if s.answer_lost => c.unknown += 1,
            None => c.rt_core_no_answer += 1,
        }
    }

    /// The causes of every miss counted, those still in the window included.
    pub fn finish(mut self, period_ns: u64) -> MissCauses {
        while let Some(s) = self.states.pop_front() {
            self.classify(&s, period_ns);
        }
        // misses whose state record the observer lost
        self.causes.unknown += self.counted.saturating_sub(self.causes.total());
        self.causes
    }
}

/// What [`attach`] measured.
#[derive(Debug, Clone, Default)]
pub struct AttachData {
    /// Motors of the system attached to.
    pub motors: usize,
    /// hal-sim's wake-up lateness against its absolute deadline, per tick.
    pub wake_late: Recorder,
    /// rt-core: state published → command published.
    pub response: Recorder,
    /// rt-core's arithmetic per cycle.
    pub compute: Recorder,
    /// The first part of `response`: state published → rt-core has it (detected and copied).
    pub receive: Recorder,
    /// The last part of `response`: cycle done → command published (loan and write). The three parts sum to the
    /// response, record by record.
    pub publish: Recorder,
    /// Plan intake after a command, per cycle that took a plan in: the exchange in rt-core's plan buffer.
    pub intake: Recorder,
    /// hal-sim's wake-up → rt-core's command published.
    pub end_to_end: Recorder,
    /// Ticks hal-sim ran while attached.
    pub ticks: u64,
    /// Deadline misses hal-sim counted while attached.
    pub misses: u64,
    /// The most of them in any 100 ms ([`crate::realtime::BURST_WINDOW_S`]) of hal-sim's time.
    pub worst_burst_misses: u64,
    /// hal-sim's time at which that window starts \[s\].
    pub worst_burst_from_s: Option<f64>,
    /// Safe stops while attached.
    pub safe_stops: u64,
    /// The simulator's own stalls while attached (hal-sim woke more than half a period late: the world stood still,
    /// not a miss), and their total length \[ns\].
    pub simulator_stalls: u64,
    pub simulator_stalled_ns: u64,
    /// hal-sim's holds for rt-core while attached (the world waited for an answer rt-core had had less than half a
    /// period for: `fbc_timing::WallGrid::holds`), and their total \[ns\].
    pub controller_holds: u64,
    pub controller_held_ns: u64,
    /// hal-sim's simulated time over its wall time while attached, from its own stamps: below 1 the world ran
    /// slower than real time.
    pub real_time_factor: Option<f64>,
    /// Plan versions rt-core changed to while attached.
    pub plan_swaps: u64,
    /// Control period, from hal-sim's deadlines \[ns\].
    pub period_ns: u64,
    /// Telemetry records lost in the observer's buffer (the figures then cover fewer ticks).
    pub telemetry_gaps: u64,
    /// Why the misses happened.
    pub miss_causes: MissCauses,
}

/// Once-a-second progress of [`attach`].
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub elapsed_s: f64,
    pub ticks: u64,
    pub misses: u64,
    pub response_p50_us: f64,
    pub wake_late_max_us: f64,
    /// Safe stops hal-sim has gone into since the attach; while it is in one, its ticks are not counted.
    pub safe_stops: u64,
}

/// Subscribes to the running system of `instance` for `duration` (or until `stop`) and measures it from the
/// processes' own stamps, whichever of the motor counts it runs.
pub fn attach(
    instance: &Instance,
    duration: Duration,
    stop: &AtomicBool,
    progress: impl FnMut(&Progress),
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
    // The services are typed by the motor count, so only the running system's own opens: try each the processes
    // are built for (both hal-sim and rt-core run, so the service exists and none is created by the probe).
    const _: () = assert!(
        MOTOR_COUNTS.len() == 4
            && MOTOR_COUNTS[0] == 6
            && MOTOR_COUNTS[1] == 18
            && MOTOR_COUNTS[2] == 72
            && MOTOR_COUNTS[3] == 288
    );
    if instance.hal_status::<6>(&node).is_ok() {
        attach_motors::<6>(instance, &node, duration, stop, progress)
    } else if instance.hal_status::<72>(&node).is_ok() {
        attach_motors::<72>(instance, &node, duration, stop, progress)
    } else if instance.hal_status::<288>(&node).is_ok() {
        attach_motors::<288>(instance, &node, duration, stop, progress)
    } else {
        // the paper's 18, and its error where nothing opens
        attach_motors::<18>(instance, &node, duration, stop, progress)
    }
}

/// [`attach`] to a system of M motors.
fn attach_motors<const M: usize>(
    instance: &Instance,
    node: &Node<ipc::Service>,
    duration: Duration,
    stop: &AtomicBool,
    mut progress: impl FnMut(&Progress),
) -> Result<AttachData, String> {
    let hal_sub = instance
        .hal_status::<M>(node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(record_buffer::<HalStatus<M>>())
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let tel_sub = instance
        .telemetry::<M>(node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(record_buffer::<Telemetry<M>>())
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let mut d = AttachData {
        motors: M,
        ..AttachData::default()
    };
    let mut causes = MissClassifier::default();
    let mut bursts = crate::realtime::MissBursts::default();
    // hal-sim's (tick, wake, publish) waiting for rt-core's telemetry of the same tick
    let mut published: VecDeque<(u64, u64, u64)> = VecDeque::new();
    let mut first_hal: Option<HalStatus<M>> = None;
    let mut last_hal: Option<HalStatus<M>> = None;
    let mut last_version: Option<u64> = None;
    let mut last_tel: Option<(u64, u64)> = None;
    // rt-core's response over the last second, for the progress line
    let mut recent = Recorder::new();
    let t0 = Instant::now();
    let mut next_progress = 1.0;
    let mut last_seen = Instant::now();
    while t0.elapsed() < duration && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(1));
        let mut got = false;
        while let Ok(Some(h)) = hal_sub.receive() {
            let h: HalStatus<M> = *h;
            got = true;
            causes.hal(&h, d.period_ns);
            if h.mode != fbc_contract::HAL_RUNNING {
                last_hal = Some(h);
                continue;
            }
            first_hal.get_or_insert(h);
            bursts.observe(h.time_s, h.misses);
            d.wake_late.record(h.wake_ns.saturating_sub(h.deadline_ns));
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
            let t: Telemetry<M> = *t;
            got = true;
            // rt-core numbers its records: a gap in the numbers is records this observer lost (a gap in the ticks
            // alone is states rt-core did not answer)
            if let Some((prev_cycle, prev_tick)) = last_tel
                && t.cycle > prev_cycle + 1
            {
                d.telemetry_gaps += t.cycle - prev_cycle - 1;
                causes.answers_lost(prev_tick + 1..t.tick);
            }
            last_tel = Some((t.cycle, t.tick));
            if last_version.is_some_and(|v| v != t.plan_version) {
                d.plan_swaps += 1;
            }
            last_version = Some(t.plan_version);
            d.compute.record(t.compute_ns);
            if t.intake_ns > 0 {
                d.intake.record(t.intake_ns);
            }
            causes.answer(t.tick, t.command_stamp_ns);
            while published.front().is_some_and(|&(k, _, _)| k < t.tick) {
                published.pop_front();
            }
            if let Some(&(k, wake, stamp)) = published.front()
                && k == t.tick
            {
                d.response.record(t.command_stamp_ns.saturating_sub(stamp));
                recent.record(t.command_stamp_ns.saturating_sub(stamp));
                d.receive.record(t.received_ns.saturating_sub(stamp));
                d.publish.record(
                    t.command_stamp_ns
                        .saturating_sub(t.received_ns)
                        .saturating_sub(t.compute_ns),
                );
                d.end_to_end.record(t.command_stamp_ns.saturating_sub(wake));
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
            progress(&Progress {
                elapsed_s: elapsed,
                ticks: d.wake_late.len(),
                misses: match (first_hal, last_hal) {
                    (Some(a), Some(b)) => b.misses.saturating_sub(a.misses),
                    _ => 0,
                },
                response_p50_us: recent.stats().map_or(f64::NAN, |s| s.p50_us),
                wake_late_max_us: d.wake_late.max_ns() as f64 / 1e3,
                safe_stops: match (first_hal, last_hal) {
                    (Some(a), Some(b)) => b.safe_stops.saturating_sub(a.safe_stops),
                    _ => 0,
                },
            });
            recent.reset();
        }
    }
    if let (Some(a), Some(b)) = (first_hal, last_hal) {
        d.ticks = b.tick.saturating_sub(a.tick) + 1;
        d.misses = b.misses.saturating_sub(a.misses);
        d.safe_stops = b.safe_stops.saturating_sub(a.safe_stops);
        d.simulator_stalls = b.stalls.saturating_sub(a.stalls);
        d.simulator_stalled_ns = b.stalled_ns.saturating_sub(a.stalled_ns);
        d.controller_holds = b.holds.saturating_sub(a.holds);
        d.controller_held_ns = b.held_ns.saturating_sub(a.held_ns);
        let wall_s = b.stamp_ns.saturating_sub(a.stamp_ns) as f64 / 1e9;
        d.real_time_factor = (wall_s > 0.0).then(|| (b.time_s - a.time_s) / wall_s);
    }
    d.miss_causes = causes.finish(d.period_ns);
    d.worst_burst_misses = bursts.worst();
    d.worst_burst_from_s = bursts.worst_from_s();
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each cause from known stamps: a 100-µs period, states due every 100 µs, hal-sim's miss counter going up at
    /// the tick after each missed state.
    #[test]
    fn misses_are_put_down_to_the_side_that_used_up_the_period() {
        const T: u64 = 100_000;
        let mut c = MissClassifier::default();
        let mut misses = 0;
        // (wake lateness, plant step, answer after the stamp or none, missed)
        let ticks: [(u64, u64, Option<u64>, bool); 8] = [
            (5_000, 40_000, Some(2_000), false), // on time
            (70_000, 20_000, Some(2_000), true), // woke 70 µs late: the timer
            (5_000, 40_000, Some(2_000), false),
            (10_000, 85_000, Some(3_000), true), // woke in time, plant step 85 µs
            (5_000, 40_000, Some(60_000), true), // answer 60 µs after an in-time state
            (5_000, 40_000, None, true),         // no answer to an in-time state
            (40_000, 30_000, None, true), // no answer to a state 70 µs late, mostly from the wake
            (5_000, 40_000, Some(2_000), false),
        ];
        for (k, &(late, work, answer, missed)) in ticks.iter().enumerate() {
            let mut h = HalStatus::<18>::zeroed();
            h.tick = 10 + k as u64;
            h.deadline_ns = 1_000_000 + k as u64 * T;
            h.wake_ns = h.deadline_ns + late;
            h.stamp_ns = h.wake_ns + work;
            h.misses = misses;
            c.hal(&h, T);
            if let Some(a) = answer {
                c.answer(h.tick, h.stamp_ns + a);
            }
            // hal-sim counts the miss of state k at tick k+1
            if missed {
                misses += 1;
            }
        }
        let mut h = HalStatus::<18>::zeroed();
        h.tick = 10 + ticks.len() as u64;
        h.misses = misses;
        c.hal(&h, T);
        // an answer to a tick the classifier never saw changes nothing
        c.answer(3, 0);
        let causes = c.finish(T);
        assert_eq!(
            causes,
            MissCauses {
                hal_woke_late: 2,
                hal_slow_step: 1,
                rt_core_slow: 1,
                rt_core_no_answer: 1,
                unknown: 0,
            }
        );
        assert_eq!(causes.total(), 5);

        // a miss whose state record the observer lost
        let mut c = MissClassifier::default();
        for (tick, m) in [(1u64, 0u64), (3, 1)] {
            let mut h = HalStatus::<18>::zeroed();
            (h.tick, h.misses) = (tick, m);
            c.hal(&h, T);
        }
        assert_eq!(c.finish(T).unknown, 1);

        // no answer seen to an in-time state, but the observer lost telemetry there: unknown, not "no answer"
        let mut c = MissClassifier::default();
        for (tick, m) in [(1u64, 0u64), (2, 1), (3, 1)] {
            let mut h = HalStatus::<18>::zeroed();
            (h.tick, h.misses) = (tick, m);
            (h.deadline_ns, h.wake_ns, h.stamp_ns) =
                (tick * T, tick * T + 5_000, tick * T + 40_000);
            c.hal(&h, T);
        }
        c.answers_lost(1..2);
        let causes = c.finish(T);
        assert_eq!((causes.unknown, causes.rt_core_no_answer), (1, 0));
    }
}
