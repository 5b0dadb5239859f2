//! The lockstep protocol: the three processes step the simulated machine together, so that over the same
//! iceoryx2 services they compute exactly what the in-process runner computes.
//!
//! PX4's SITL lockstep is the model: the simulator advances only when the controller has answered. Per tick k:
//!
//! 1. hal-sim publishes state k, then waits for the command answering it (no clock, nothing can miss);
//! 2. at the ticks where the in-process runner's soft loop acts — every plan period, and where a step change is
//!    due ([`crate::PlanCadence::next_action_after`]) — the supervisor takes state k and rt-core's telemetry of
//!    tick k − 1, builds and publishes the plan as the in-process runner would, and then its *word* for tick k:
//!    the plan version in force from tick k on, and the next tick it acts at;
//! 3. rt-core waits for that word at those ticks only ([`WordGate`]), takes the plan the word names, runs the
//!    cycle on state k and publishes command k;
//! 4. hal-sim applies command k, steps the plant and publishes state k + 1.
//!
//! A recorder that must see every tick holds hal-sim back to a window ahead of what it has read
//! ([`RecorderWindow`]), and `--pace R` holds it to R× real time ([`Pace`]). Every wait has a wall-clock
//! [`Patience`]: a peer that does not answer within it is reported, so a dead process is never waited on silently.

/// rt-core's side: which ticks wait for the supervisor's word.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WordGate {
    next_tick: u64,
}

/// A word that does not fit the tick it was waited for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "the supervisor's word is for tick {word_tick} (next {next_tick}), rt-core is at tick {tick}"
)]
pub struct WordMismatch {
    pub tick: u64,
    pub word_tick: u64,
    pub next_tick: u64,
}

impl WordGate {
    /// A gate whose first wait is at tick 0 (the starting plan).
    pub fn new() -> WordGate {
        WordGate { next_tick: 0 }
    }

    /// Whether the cycle of `tick` must wait for the supervisor's word first.
    pub fn must_wait(&self, tick: u64) -> bool {
        tick >= self.next_tick
    }

    /// Whether a word for `word_tick` is the one the cycle of `tick` waits for.
    pub fn answers(&self, tick: u64, word_tick: u64) -> bool {
        word_tick == tick
    }

    /// Takes the word for `tick` that names `next_tick` as the supervisor's next.
    pub fn accept(
        &mut self,
        tick: u64,
        word_tick: u64,
        next_tick: u64,
    ) -> Result<(), WordMismatch> {
        if word_tick != tick || next_tick <= tick {
            return Err(WordMismatch {
                tick,
                word_tick,
                next_tick,
            });
        }
        self.next_tick = next_tick;
        Ok(())
    }

    /// The next tick that waits.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }
}

/// hal-sim's pace in lockstep: tick k not before `start + k·T/R`, or as fast as the processes go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pace {
    start_ns: u64,
    tick_ns: Option<f64>,
}

/// A pace that cannot be kept.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("--pace {0}: must be finite and > 0 (1 is real time, 2 twice as fast)")]
pub struct PaceError(pub f64);

impl Pace {
    /// `pace` times real time for ticks of `period_ns`, from `start_ns`; `None`: as fast as possible.
    pub fn new(pace: Option<f64>, period_ns: u64, start_ns: u64) -> Result<Pace, PaceError> {
        if let Some(r) = pace
            && !(r.is_finite() && r > 0.0)
        {
            return Err(PaceError(r));
        }
        Ok(Pace {
            start_ns,
            tick_ns: pace.map(|r| period_ns as f64 / r),
        })
    }

    /// The earliest wall-clock instant at which state `tick` may be published, if the pace sets one.
    pub fn not_before_ns(&self, tick: u64) -> Option<u64> {
        self.tick_ns
            .map(|t| self.start_ns + (tick as f64 * t).round() as u64)
    }
}

/// hal-sim's bound on a recorder in lockstep: it publishes state k only while the recorder has read every tick up
/// to k − `window`, so the recorder's buffers (safe overflow: the oldest sample would be dropped) never overflow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderWindow {
    window: u64,
}

impl RecorderWindow {
    /// At most `window` ticks ahead of the recorder.
    pub fn new(window: u64) -> RecorderWindow {
        RecorderWindow {
            window: window.max(1),
        }
    }

    /// Whether state `tick` may be published, the recorder having read every tick before `read_up_to` (`None`:
    /// it has read nothing yet).
    pub fn allows(&self, tick: u64, read_up_to: Option<u64>) -> bool {
        tick < read_up_to.unwrap_or(0) + self.window
    }
}

/// How long a lockstep wait may last before its peer is reported: a second of wall-clock time, reported once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Patience {
    since_ns: u64,
    limit_ns: u64,
    reported: bool,
}

impl Patience {
    /// The wall-clock time a peer has to answer before it is reported.
    pub const LIMIT_NS: u64 = 1_000_000_000;

    /// A wait that started at `now_ns`.
    pub fn start(now_ns: u64) -> Patience {
        Patience {
            since_ns: now_ns,
            limit_ns: Self::LIMIT_NS,
            reported: false,
        }
    }

    /// `true` once, at the first call after the limit: the moment to report the peer.
    pub fn run_out(&mut self, now_ns: u64) -> bool {
        if !self.reported && now_ns.saturating_sub(self.since_ns) >= self.limit_ns {
            self.reported = true;
            return true;
        }
        false
    }

    /// How long the wait has lasted \[ns\].
    pub fn waited_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.since_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rt_core_waits_for_the_word_only_at_the_supervisor_s_ticks() {
        let mut g = WordGate::new();
        assert!(g.must_wait(0));
        assert!(g.accept(0, 0, 10).is_ok());
        for k in 1..10 {
            assert!(!g.must_wait(k), "{k}");
        }
        assert!(g.must_wait(10));
        assert!(!g.answers(10, 0));
        assert!(g.answers(10, 10));
        assert!(g.accept(10, 10, 14).is_ok());
        assert_eq!(g.next_tick(), 14);
        // a stale word, or one that promises no later tick, is refused and changes nothing
        assert!(g.accept(14, 10, 20).is_err());
        assert!(g.accept(14, 14, 14).is_err());
        assert_eq!(g.next_tick(), 14);
    }

    #[test]
    fn the_pace_holds_tick_k_to_k_periods_over_r() {
        let p = Pace::new(Some(2.0), 100_000, 1_000).unwrap();
        assert_eq!(p.not_before_ns(0), Some(1_000));
        assert_eq!(p.not_before_ns(10), Some(501_000));
        assert_eq!(Pace::new(None, 100_000, 0).unwrap().not_before_ns(10), None);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Pace::new(Some(bad), 100_000, 0).is_err());
        }
    }

    #[test]
    fn the_recorder_window_holds_hal_sim_back() {
        let w = RecorderWindow::new(512);
        assert!(w.allows(0, None));
        assert!(w.allows(511, None));
        assert!(!w.allows(512, None));
        assert!(w.allows(1000, Some(489)));
        assert!(!w.allows(1001, Some(489)));
    }

    #[test]
    fn patience_runs_out_once_after_a_second() {
        let mut p = Patience::start(5);
        assert!(!p.run_out(999_999_999));
        assert!(p.run_out(1_000_000_005));
        assert!(!p.run_out(3_000_000_000));
        assert_eq!(p.waited_ns(2_000_000_005), 2_000_000_000);
    }
}
