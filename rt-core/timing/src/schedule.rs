//! When a timed event acts: the mid-period rule, timelines of events, and the soft loop's cadence.
//!
//! The plant is a sampled-data system: tick k is the instant k·T, and what is applied at tick k acts over
//! (kT, (k+1)T]. An event given at a simulated time t (a step change, an object insertion) acts on the first
//! tick whose period it falls in by its middle, t ≤ (k + ½)T. It is written once, here, so that the in-process
//! runner, hal-sim and the supervisor daemon (in realtime and in lockstep) put every event on the same tick.

use std::collections::VecDeque;

/// Whether an event at simulated time `at_s` has come by tick `tick` of period `period_s`: `at_s ≤ (tick + ½)·T`.
///
/// The arithmetic is `tick·T + ½T`, in that order, in every caller: a different rounding of the same rule could
/// put an event one tick apart in two modes.
pub fn is_due(at_s: f64, tick: u64, period_s: f64) -> bool {
    let t = tick as f64 * period_s;
    at_s <= t + 0.5 * period_s
}

/// The first tick on which an event at `at_s` is due ([`is_due`]); 0 for a time at or before the first half
/// period, and for a time that is not a number.
pub fn due_tick(at_s: f64, period_s: f64) -> u64 {
    if !(at_s.is_finite() && period_s > 0.0) {
        return 0;
    }
    let mut k = (at_s / period_s - 0.5).floor().max(0.0) as u64;
    while !is_due(at_s, k, period_s) {
        k += 1;
    }
    while k > 0 && is_due(at_s, k - 1, period_s) {
        k -= 1;
    }
    k
}

/// Events in the order they act: by time, and events at the same time in the order they were added.
#[derive(Debug, Clone, PartialEq)]
pub struct Timeline<T> {
    events: VecDeque<(f64, T)>,
}

impl<T> Default for Timeline<T> {
    fn default() -> Self {
        Timeline {
            events: VecDeque::new(),
        }
    }
}

impl<T> Timeline<T> {
    /// An empty timeline.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `event` at simulated time `at_s`, after every event already at or before that time.
    pub fn add(&mut self, at_s: f64, event: T) {
        let at = self
            .events
            .iter()
            .position(|(t, _)| *t > at_s)
            .unwrap_or(self.events.len());
        self.events.insert(at, (at_s, event));
    }

    /// The earliest event if it is due at `tick`, taken off the timeline; `None` once none is. Call it in a loop
    /// to take every event due.
    pub fn take_due(&mut self, tick: u64, period_s: f64) -> Option<T> {
        if self
            .events
            .front()
            .is_some_and(|(t, _)| is_due(*t, tick, period_s))
        {
            self.events.pop_front().map(|(_, e)| e)
        } else {
            None
        }
    }

    /// The tick at which the earliest event is due.
    pub fn next_due_tick(&self, period_s: f64) -> Option<u64> {
        self.events.front().map(|(t, _)| due_tick(*t, period_s))
    }

    /// The events with their times, earliest first.
    pub fn iter(&self) -> impl Iterator<Item = (f64, &T)> {
        self.events.iter().map(|(t, e)| (*t, e))
    }

    pub fn len(&self) -> usize {
        self.events.len()
    }

    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// Drops every event; returns how many there were.
    pub fn clear(&mut self) -> usize {
        let n = self.events.len();
        self.events.clear();
        n
    }
}

/// Why a soft-loop period cannot be run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CadenceError {
    #[error(
        "plan period {plan_period_s} s: must be at least one control period ({period_s} s) and at most 1 s"
    )]
    Period { plan_period_s: f64, period_s: f64 },
}

/// The soft loop's cadence on the tick clock: a new plan every `plan_ticks` ticks, linearised at the state of that
/// tick and used from that tick's cycle on. Tick 0 has the starting plan, and a tick at which a step switch built a
/// plan does not refresh it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanCadence {
    plan_ticks: u64,
}

impl PlanCadence {
    /// A plan every `plan_period_s`, at control period `period_s` (rounded to whole ticks).
    pub fn new(plan_period_s: f64, period_s: f64) -> Result<PlanCadence, CadenceError> {
        let ticks = (plan_period_s / period_s).round();
        if !(plan_period_s.is_finite() && ticks >= 1.0 && plan_period_s <= 1.0) {
            return Err(CadenceError::Period {
                plan_period_s,
                period_s,
            });
        }
        Ok(PlanCadence {
            plan_ticks: ticks as u64,
        })
    }

    /// Ticks between two plans.
    pub fn plan_ticks(&self) -> u64 {
        self.plan_ticks
    }

    /// Whether the soft loop refreshes its plan at `tick` (when no step switch built one there).
    pub fn refresh_due(&self, tick: u64) -> bool {
        tick > 0 && tick.is_multiple_of(self.plan_ticks)
    }

    /// The first refresh tick after `tick`.
    pub fn next_refresh_after(&self, tick: u64) -> u64 {
        (tick / self.plan_ticks + 1) * self.plan_ticks
    }

    /// The first tick after `tick` at which the soft loop acts: its next refresh, or the tick an event of
    /// `timeline` is due if that comes first (an event already due acts at the next tick).
    pub fn next_action_after<T>(&self, tick: u64, timeline: &Timeline<T>, period_s: f64) -> u64 {
        let refresh = self.next_refresh_after(tick);
        match timeline.next_due_tick(period_s) {
            Some(k) => refresh.min(k.max(tick + 1)),
            None => refresh,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 1e-4;

    #[test]
    fn an_event_acts_on_the_tick_whose_period_it_falls_in_by_its_middle() {
        // 1.0 s is tick 10 000 at 10 kHz; a time just past the middle of a period goes to the next tick
        assert_eq!(due_tick(1.0, T), 10_000);
        assert_eq!(due_tick(1.0 + 0.49 * T, T), 10_000);
        assert_eq!(due_tick(1.0 + 0.51 * T, T), 10_001);
        assert_eq!(due_tick(0.0, T), 0);
        assert_eq!(due_tick(-3.0, T), 0);
        assert_eq!(due_tick(f64::NAN, T), 0);
        for k in [0u64, 1, 7, 9_999, 40_000, 129_999] {
            let t = k as f64 * T;
            assert_eq!(due_tick(t, T), k, "{t}");
            assert!(is_due(t, k, T));
            assert!(k == 0 || !is_due(t, k - 1, T));
        }
    }

    #[test]
    fn due_tick_agrees_with_is_due_at_every_boundary() {
        for r in [500.0, 1000.0, 2000.0, 3333.0, 10_000.0, 100_000.0] {
            let ts = 1.0 / r;
            for i in 0..2000u64 {
                let t = i as f64 * 0.000_731 + 1e-3;
                let k = due_tick(t, ts);
                assert!(is_due(t, k, ts), "{r} {t}");
                assert!(k == 0 || !is_due(t, k - 1, ts), "{r} {t}");
            }
        }
    }

    #[test]
    fn a_timeline_gives_events_in_time_order_and_keeps_ties_in_insertion_order() {
        let mut tl = Timeline::new();
        tl.add(4.0, "insert");
        tl.add(1.0, "step 1");
        tl.add(4.0, "step 2");
        tl.add(0.5, "early");
        assert_eq!(tl.next_due_tick(T), Some(5_000));
        assert_eq!(tl.take_due(4_999, T), None);
        assert_eq!(tl.take_due(5_000, T), Some("early"));
        assert_eq!(tl.take_due(5_000, T), None);
        assert_eq!(tl.take_due(40_000, T), Some("step 1"));
        assert_eq!(tl.take_due(40_000, T), Some("insert"));
        assert_eq!(tl.take_due(40_000, T), Some("step 2"));
        assert!(tl.is_empty());
        assert_eq!(tl.next_due_tick(T), None);
    }

    #[test]
    fn the_cadence_refreshes_every_plan_period_but_not_at_the_start() {
        let c = PlanCadence::new(1e-3, T).unwrap();
        assert_eq!(c.plan_ticks(), 10);
        assert!(!c.refresh_due(0));
        assert!(!c.refresh_due(9));
        assert!(c.refresh_due(10));
        assert!(c.refresh_due(130_000));
        assert_eq!(c.next_refresh_after(0), 10);
        assert_eq!(c.next_refresh_after(10), 20);
        assert_eq!(c.next_refresh_after(19), 20);
        assert!(PlanCadence::new(1e-5, T).is_err());
        assert!(PlanCadence::new(f64::NAN, T).is_err());
        assert!(PlanCadence::new(2.0, T).is_err());
        assert_eq!(PlanCadence::new(1e-4, T).unwrap().plan_ticks(), 1);
    }

    #[test]
    fn the_next_action_is_the_next_refresh_or_an_earlier_event() {
        let c = PlanCadence::new(1e-3, T).unwrap();
        let mut tl = Timeline::new();
        assert_eq!(c.next_action_after(0, &tl, T), 10);
        tl.add(0.00043, 2u32); // tick 4
        assert_eq!(c.next_action_after(0, &tl, T), 4);
        assert_eq!(c.next_action_after(3, &tl, T), 4);
        // an event already due (a request for "now" that came late) acts at the next tick
        assert_eq!(c.next_action_after(6, &tl, T), 7);
        tl.add(5.0, 3);
        assert_eq!(tl.take_due(7, T), Some(2));
        assert_eq!(c.next_action_after(7, &tl, T), 10);
    }
}
