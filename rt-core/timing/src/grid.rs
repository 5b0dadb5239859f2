//! hal-sim's clock in real time: absolute deadlines one period apart, as a drive's sampling clock has them, and the
//! simulator's own stalls told apart from the controller's misses.
//!
//! Hardware samples on a fixed grid and is never late; a simulator on a shared host is. When hal-sim wakes more
//! than half a period after its deadline, it was not running: the plant did not step, and the simulated world
//! stood still for as long. That is a *simulator stall*, counted and reported as such. If the command answering
//! the last state is not there either, hal-sim does not hold it against the controller — the host that stopped
//! hal-sim may have stopped rt-core too — but looks again half a period later, on a grid moved by the stall. The
//! same holds when hal-sim published that state late (it was preempted between its wake-up and its publication),
//! so that the controller has had less than half a period to answer it.
//!
//! So the controller always gets at least half a period of the simulated world's time per state, and a miss is
//! the controller's: a state it had that long to answer and did not.

/// What to do at a wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Judge the command now ([`crate::DeadlineMonitor::judge`]) and step.
    Judge,
    /// The simulator was late and the command is not there: the world stood still; sleep until `until_ns` and
    /// look again (the grid has moved there).
    Wait { until_ns: u64 },
}

/// What a grid has counted since start: the simulator's stalls and its holds for the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GridCounts {
    /// Wake-ups later than half a period, and ticks that overran by more than one.
    pub stalls: u64,
    /// Their total and longest length \[ns\].
    pub stalled_ns: u64,
    pub longest_stall_ns: u64,
    /// Wake-ups that gave the controller more time ([`Wake::Wait`]), and how far the grid moved for it beyond any
    /// stall \[ns\].
    pub holds: u64,
    pub held_ns: u64,
}

/// The realtime grid of one hal-sim.
#[derive(Debug, Clone, PartialEq)]
pub struct WallGrid {
    period_ns: u64,
    deadline_ns: u64,
    counts: GridCounts,
}

impl WallGrid {
    /// A grid whose first deadline is a period after `now_ns`.
    pub fn start(now_ns: u64, period_ns: u64) -> WallGrid {
        WallGrid {
            period_ns,
            deadline_ns: now_ns + period_ns,
            counts: GridCounts::default(),
        }
    }

    /// The deadline to sleep until [ns, the caller's clock].
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    fn stall(&mut self, ns: u64) {
        let c = &mut self.counts;
        c.stalls += 1;
        c.stalled_ns += ns;
        c.longest_stall_ns = c.longest_stall_ns.max(ns);
    }

    /// A wake-up at `wake_ns`, the last state having been published at `published_ns`; `answered` when the command
    /// answering it is there.
    pub fn on_wake(&mut self, wake_ns: u64, published_ns: u64, answered: bool) -> Wake {
        let half = self.period_ns / 2;
        let late = wake_ns.saturating_sub(self.deadline_ns);
        if late > half {
            self.stall(late);
        }
        if !answered
            && (late > half || !leaves_half_a_period(published_ns, wake_ns, self.period_ns))
        {
            let until = wake_ns.max(published_ns) + half;
            self.counts.holds += 1;
            // beyond the stall, if there was one: the grid moves from the deadline by `until − deadline`
            self.counts.held_ns += until
                - if late > half {
                    wake_ns
                } else {
                    self.deadline_ns
                };
            self.deadline_ns = until;
            return Wake::Wait {
                until_ns: self.deadline_ns,
            };
        }
        if late > half {
            // The grid moves by the stall, so that `advance` does not count the same gap a second time.
            self.deadline_ns = wake_ns;
        }
        Wake::Judge
    }

    /// After a tick's work, at `now_ns`: the next deadline, a period on. A deadline already passed by more than a
    /// period (hal-sim lost its CPU during the tick) is not caught up tick by tick: the grid moves on from now,
    /// and the gap is a stall.
    pub fn advance(&mut self, now_ns: u64) {
        self.deadline_ns += self.period_ns;
        if now_ns > self.deadline_ns + self.period_ns {
            self.stall(now_ns - self.deadline_ns);
            self.deadline_ns = now_ns + self.period_ns;
        }
    }

    /// Simulator stalls since start: wake-ups later than half a period, and ticks that overran by more than one.
    pub fn stalls(&self) -> u64 {
        self.counts.stalls
    }

    /// Their total and longest length \[ns\].
    pub fn stalled_ns(&self) -> u64 {
        self.counts.stalled_ns
    }

    pub fn longest_stall_ns(&self) -> u64 {
        self.counts.longest_stall_ns
    }

    /// Holds since start: wake-ups that gave the controller more time ([`Wake::Wait`]). The world waited for the
    /// controller, beyond any stall, for [`Self::held_ns`]: a run whose hal-sim takes most of the period itself
    /// (its plant step, on the CPU it shares with rt-core) holds often and runs slower than real time.
    pub fn holds(&self) -> u64 {
        self.counts.holds
    }

    /// Their total \[ns\]: how far the grid moved for the controller.
    pub fn held_ns(&self) -> u64 {
        self.counts.held_ns
    }

    /// Everything counted so far, as hal-sim's status and summary carry it.
    pub fn counts(&self) -> GridCounts {
        self.counts
    }
}

/// Whether a state published at `published_ns` had half a period for its answer by `at_ns`: the one rule by which
/// both the grid holds for the controller and the step ahead waits.
fn leaves_half_a_period(published_ns: u64, at_ns: u64, period_ns: u64) -> bool {
    at_ns.saturating_sub(published_ns) >= period_ns / 2
}

/// How long hal-sim waits for the command to step the plant ahead of the tick (docs/timing.md, "The plant steps
/// ahead").
///
/// A drive applies a command on arrival, and its sampling clock is never late. A simulator that steps the plant at
/// the tick puts the whole step between the tick and the state, and on a CPU it shares with rt-core that step is
/// taken out of rt-core's period. Stepped as soon as the command is there, the step runs while rt-core waits for
/// the next state, and the state goes out at its tick. The world is the same: the step integrates the same torque
/// over the same (k, k+1] from the same state; only when the CPU does the work changes.
///
/// hal-sim waits until a tenth of a period before the deadline; after that, the wake-up at the deadline takes the
/// command as it would without the step ahead, so that a command that comes late is judged on the same rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepAhead {
    period_ns: u64,
}

impl StepAhead {
    pub fn for_period(period_ns: u64) -> StepAhead {
        StepAhead { period_ns }
    }

    /// Whether to wait for the command answering the state published at `published_ns` ahead of the deadline
    /// `deadline_ns`: only if that state came at least half a period before it. A state published later (the
    /// first after the brakes come off, stepped at its tick; a stall of hal-sim's own) is judged at the
    /// wake-up, where [`WallGrid::on_wake`] gives the controller its half period, as without the step ahead.
    pub fn may_wait(&self, published_ns: u64, deadline_ns: u64) -> bool {
        leaves_half_a_period(published_ns, deadline_ns, self.period_ns)
    }

    /// How long before the tick hal-sim wakes once it has stepped ahead, to publish at the tick itself: its timer
    /// wakes 16–29 µs late at the median on the 2-vCPU EPYC VM. A quarter of the period, at most 30 µs (25 µs at
    /// 10 kHz).
    pub fn lead_ns(&self) -> u64 {
        (self.period_ns / 4).min(30_000)
    }

    /// Whether to go on waiting for the command at `now_ns`, the next deadline being `deadline_ns`.
    pub fn keep_waiting(&self, now_ns: u64, deadline_ns: u64) -> bool {
        now_ns + self.period_ns / 10 < deadline_ns
    }

    /// Whether a command answering the state published at `published_ns` came by `deadline_ns`: the instant its
    /// sender says it sent it (`sent_ns`), if that lies between the state's publication and `seen_ns`, when
    /// hal-sim found it; otherwise (a sender that does not stamp, or a stamp that cannot be true) `seen_ns`.
    ///
    /// Below rt-core on the CPU they share, hal-sim finds the command only once rt-core blocks, after its
    /// telemetry and its next loan; a drive would have sampled it at the deadline if it was out by then.
    pub fn on_time(sent_ns: u64, seen_ns: u64, published_ns: u64, deadline_ns: u64) -> bool {
        let sent = match (published_ns..=seen_ns).contains(&sent_ns) {
            true => sent_ns,
            false => seen_ns,
        };
        sent <= deadline_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 100_000;

    #[test]
    fn on_time_wake_ups_judge_and_the_grid_keeps_its_period() {
        let mut g = WallGrid::start(0, T);
        for k in 1..=100u64 {
            assert_eq!(g.deadline_ns(), k * T);
            // published 15 µs after the previous deadline, woke 8 µs late
            let published = (k - 1) * T + 15_000;
            assert_eq!(g.on_wake(k * T + 8_000, published, false), Wake::Judge);
            g.advance(k * T + 20_000);
        }
        assert_eq!((g.stalls(), g.holds()), (0, 0));
    }

    #[test]
    fn a_late_wake_up_is_the_simulator_s_stall_and_gives_the_controller_more_time() {
        let mut g = WallGrid::start(0, T);
        // woke 5 ms late with no command: not judged; the grid moves to half a period after the wake-up
        let wake = T + 5_000_000;
        assert_eq!(
            g.on_wake(wake, 15_000, false),
            Wake::Wait {
                until_ns: wake + T / 2
            }
        );
        assert_eq!((g.stalls(), g.stalled_ns()), (1, 5_000_000));
        // the stall is the world standing still; the half period after it, a hold for the controller
        assert_eq!((g.holds(), g.held_ns()), (1, T / 2));
        // on time at the new deadline: judged (a miss now is the controller's)
        assert_eq!(g.on_wake(wake + T / 2 + 3_000, 15_000, false), Wake::Judge);
        g.advance(wake + T / 2 + 10_000);
        assert_eq!(g.deadline_ns(), wake + T / 2 + T);
        assert_eq!(g.stalls(), 1);
    }

    #[test]
    fn a_late_wake_up_with_the_command_there_is_judged_and_still_a_stall() {
        let mut g = WallGrid::start(0, T);
        assert_eq!(g.on_wake(T + 3_000_000, 15_000, true), Wake::Judge);
        assert_eq!((g.stalls(), g.longest_stall_ns()), (1, 3_000_000));
    }

    #[test]
    fn a_late_wake_up_judged_and_stepped_is_one_stall() {
        let mut g = WallGrid::start(0, T);
        // woke 3 ms late, the command there: judged, stepped, published 70 µs later
        let wake = T + 3_000_000;
        assert_eq!(g.on_wake(wake, 15_000, true), Wake::Judge);
        g.advance(wake + 70_000);
        assert_eq!(g.stalls(), 1);
        assert_eq!(g.stalled_ns(), 3_000_000);
        // and the grid goes on a period after the wake-up
        assert_eq!(g.deadline_ns(), wake + T);
    }

    #[test]
    fn a_state_published_late_gets_half_a_period_before_it_is_judged() {
        let mut g = WallGrid::start(0, T);
        // woke on time, but the state was published only 20 µs ago (hal-sim preempted before publishing it)
        let published = T - 20_000;
        assert_eq!(
            g.on_wake(T + 1_000, published, false),
            Wake::Wait {
                until_ns: T + 1_000 + T / 2
            }
        );
        // the late publication itself is no stall: hal-sim woke on time; the grid held 51 µs for the controller
        assert_eq!(g.stalls(), 0);
        assert_eq!((g.holds(), g.held_ns()), (1, 1_000 + T / 2));
        assert_eq!(g.on_wake(T + 1_000 + T / 2, published, false), Wake::Judge);
    }

    #[test]
    fn a_tick_that_overran_by_more_than_a_period_moves_the_grid_on_from_now() {
        let mut g = WallGrid::start(0, T);
        assert_eq!(g.on_wake(T, 10_000, true), Wake::Judge);
        // the tick's work ended 3 ms after its deadline
        g.advance(T + 3_000_000);
        assert_eq!(g.deadline_ns(), T + 3_000_000 + T);
        assert_eq!(g.stalls(), 1);
    }

    #[test]
    fn the_step_ahead_waits_until_a_tenth_of_a_period_before_the_deadline() {
        let a = StepAhead::for_period(T);
        assert!(a.keep_waiting(5_000, T));
        assert!(a.keep_waiting(T - T / 10 - 1, T));
        // from there the deadline's wake-up takes the command, on time or not
        assert!(!a.keep_waiting(T - T / 10, T));
        assert!(!a.keep_waiting(T + 3_000, T));
    }

    #[test]
    fn a_state_published_less_than_half_a_period_before_the_deadline_is_judged_at_the_tick() {
        let a = StepAhead::for_period(T);
        assert!(a.may_wait(0, T));
        assert!(a.may_wait(T / 2, T));
        assert!(!a.may_wait(T / 2 + 1, T));
        // The same boundary as the grid's hold: a state it waits for ahead would not have been held for at an
        // on-time wake-up, and one it leaves to the wake-up would be (`a_state_published_late_gets_half_a_period…`).
        for (published, waits) in [(T / 2, true), (T / 2 + 1, false)] {
            assert_eq!(a.may_wait(published, T), waits);
            let mut g = WallGrid::start(0, T);
            let holds = matches!(g.on_wake(T, published, false), Wake::Wait { .. });
            assert_eq!(holds, !waits, "published at {published}");
        }
    }

    #[test]
    fn a_command_counts_by_when_it_was_sent_if_the_stamp_can_be_true() {
        let (published, deadline) = (5_000, T);
        // sent before the deadline, found after it (rt-core's telemetry came first): on time
        assert!(StepAhead::on_time(
            T - 2_000,
            T + 4_000,
            published,
            deadline
        ));
        assert!(StepAhead::on_time(T, T + 4_000, published, deadline));
        // sent after it: late, however soon it was found
        assert!(!StepAhead::on_time(T + 1, T + 2, published, deadline));
        // no stamp, or one before the state it answers or after it was found: the finding counts
        assert!(!StepAhead::on_time(0, T + 4_000, published, deadline));
        assert!(StepAhead::on_time(0, T - 1_000, published, deadline));
        assert!(!StepAhead::on_time(
            published - 1,
            T + 4_000,
            published,
            deadline
        ));
        assert!(!StepAhead::on_time(
            T + 9_000,
            T + 4_000,
            published,
            deadline
        ));
        assert!(StepAhead::on_time(
            T + 9_000,
            T - 4_000,
            published,
            deadline
        ));
    }

    #[test]
    fn a_plant_stepped_ahead_wakes_a_quarter_period_before_the_tick_at_most_30_us() {
        assert_eq!(StepAhead::for_period(T).lead_ns(), 25_000);
        assert_eq!(StepAhead::for_period(1_000_000).lead_ns(), 30_000);
        assert_eq!(StepAhead::for_period(50_000).lead_ns(), 12_500);
    }
}
