//! rt-core's view of the state stream: which state is new, when hal-sim has gone silent, when states went by
//! unanswered, and when the observers must start again from the measured state.
//!
//! All of it in time: a silence longer than `stale_after` is a lost hal-sim (rt-core then stops commanding and
//! says so), and a jump of more than `stale_after` worth of ticks between two states answered means rt-core did not
//! run while hal-sim published the ones between — the host took its CPU. A tick that goes backwards is a new
//! hal-sim, whose motors are where they are, not where the old one left them.

/// States went by unanswered: rt-core answered `last_tick` and then `tick`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Skipped {
    pub last_tick: u64,
    pub tick: u64,
}

/// What the arrival of a new state means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Arrival {
    /// The tick went backwards: a new hal-sim.
    pub restarted: bool,
    /// States went by unanswered (reported also after a silence: hal-sim does not make up its silences' ticks,
    /// so a jump that large still means states went by while rt-core was not running).
    pub skipped: Option<Skipped>,
    /// States arrive again after hal-sim was found silent.
    pub resumed: bool,
    /// Start the observers again from this state: a new hal-sim, or drives that do not apply the commands (a DOB
    /// that took its commands for applied would wind up on the missing torque and kick the robot at the resume).
    pub reprime: bool,
}

/// rt-core's state watch.
#[derive(Debug, Clone, PartialEq)]
pub struct StateWatch {
    period_ns: u64,
    stale_after_ns: u64,
    last: Option<(u64, u64)>,
    last_seen_ns: u64,
    lost: bool,
}

impl StateWatch {
    /// rt-core's default: hal-sim counts as gone after 5 ms without a state (50 periods at 10 kHz).
    pub const DEFAULT_STALE_AFTER_S: f64 = 0.005;

    /// A watch over states of period `period_ns`, stale after `stale_after_ns`, started at `now_ns`.
    pub fn new(period_ns: u64, stale_after_ns: u64, now_ns: u64) -> StateWatch {
        StateWatch {
            period_ns: period_ns.max(1),
            stale_after_ns: stale_after_ns.max(2 * period_ns),
            last: None,
            last_seen_ns: now_ns,
            lost: false,
        }
    }

    /// Whether a state of `tick` and `stamp_ns` is one not answered yet: its tick or its stamp differs from the
    /// last one's (a restarted hal-sim starts at tick 0 again, which is new too).
    pub fn is_new(&self, tick: u64, stamp_ns: u64) -> bool {
        self.last != Some((tick, stamp_ns))
    }

    /// Takes a new state at `now_ns`; `drives_off` when the drives do not apply the commands.
    pub fn on_state(&mut self, tick: u64, stamp_ns: u64, drives_off: bool, now_ns: u64) -> Arrival {
        let mut a = Arrival::default();
        if let Some((last_tick, _)) = self.last {
            a.restarted = tick < last_tick;
            if tick > last_tick
                && (tick - last_tick).saturating_mul(self.period_ns) > self.stale_after_ns
            {
                a.skipped = Some(Skipped { last_tick, tick });
            }
        }
        a.reprime = a.restarted || drives_off;
        a.resumed = self.lost;
        self.lost = false;
        self.last = Some((tick, stamp_ns));
        self.last_seen_ns = now_ns;
        a
    }

    /// Whether hal-sim has been silent for longer than the timeout at `now_ns` (and is not known lost yet). The
    /// caller looks for a state once more before it calls [`StateWatch::lose`]: if its thread lost the CPU
    /// between its last look and its clock, states kept coming and hal-sim is not gone.
    pub fn silent_too_long(&self, now_ns: u64) -> bool {
        !self.lost && now_ns.saturating_sub(self.last_seen_ns) > self.stale_after_ns
    }

    /// Marks hal-sim lost; returns the last tick answered (0 if none).
    pub fn lose(&mut self) -> u64 {
        self.lost = true;
        self.last.map_or(0, |(t, _)| t)
    }

    /// Whether hal-sim is lost (silent since [`StateWatch::lose`]).
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// The tick and stamp of the last state taken.
    pub fn last(&self) -> Option<(u64, u64)> {
        self.last
    }

    pub fn stale_after_ns(&self) -> u64 {
        self.stale_after_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 100_000;

    fn watch() -> StateWatch {
        StateWatch::new(T, 5_000_000, 0)
    }

    #[test]
    fn a_state_is_new_when_its_tick_or_stamp_differs() {
        let mut w = watch();
        assert!(w.is_new(0, 0));
        w.on_state(0, 0, true, 10);
        assert!(!w.is_new(0, 0));
        assert!(w.is_new(0, 5));
        assert!(w.is_new(1, 0));
    }

    #[test]
    fn k_skipped_states_are_reported_once_and_only_beyond_the_timeout() {
        let mut w = watch();
        w.on_state(100, 1, false, 0);
        // 50 periods = 5 ms: not beyond
        assert_eq!(w.on_state(150, 2, false, 5_000_000).skipped, None);
        let a = w.on_state(201, 3, false, 10_100_000);
        assert_eq!(
            a.skipped,
            Some(Skipped {
                last_tick: 150,
                tick: 201
            })
        );
        assert!(!a.restarted && !a.resumed && !a.reprime);
        // the next one in sequence reports nothing more
        assert_eq!(w.on_state(202, 4, false, 10_200_000), Arrival::default());
    }

    #[test]
    fn a_silence_beyond_the_timeout_is_a_lost_hal_sim_reported_once_and_the_return_once() {
        let mut w = watch();
        w.on_state(7, 1, false, 1_000_000);
        assert!(!w.silent_too_long(6_000_000));
        assert!(w.silent_too_long(6_000_001));
        assert_eq!(w.lose(), 7);
        assert!(w.is_lost());
        assert!(!w.silent_too_long(60_000_000), "reported once");
        let a = w.on_state(8, 2, false, 70_000_000);
        assert!(a.resumed && !a.restarted && a.skipped.is_none());
        assert!(!w.is_lost());
        assert!(!w.on_state(9, 3, false, 70_100_000).resumed);
    }

    #[test]
    fn a_restarted_hal_sim_at_tick_0_reprimes_the_observers() {
        let mut w = watch();
        w.on_state(5_000, 1, false, 0);
        w.lose();
        let a = w.on_state(0, 99, true, 50_000_000);
        assert!(a.restarted && a.resumed && a.reprime);
        assert_eq!(a.skipped, None);
        // braked drives keep the observers primed, tick after tick
        assert!(w.on_state(0, 100, true, 50_100_000).reprime);
        assert!(!w.on_state(1, 101, false, 50_200_000).reprime);
    }

    #[test]
    fn the_timeout_is_never_shorter_than_two_periods() {
        let w = StateWatch::new(T, 1, 0);
        assert_eq!(w.stale_after_ns(), 2 * T);
    }
}
