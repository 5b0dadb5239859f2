//! The drives' fault contract: how long they may go without a fresh command before they stop the robot.
//!
//! The contract is a time, not a count of periods. libfranka's robot stops after 20 missed packets at 1 kHz,
//! 20 ms; the same count at 10 kHz is 2 ms, which a shared host takes from a vCPU several times a minute while
//! the controller itself rides such a gap out (its observers bridge it). So fbc's drives hold the last torque
//! over a missing command and go to the safe stop — zero torque, velocity damping — after
//! [`FaultContract::DEFAULT_S`] (20 ms) without a fresh one, at any rate: 200 periods at 10 kHz, 20 at 1 kHz.
//!
//! The time is the simulated world's: the instants the drives judge a command at, tick by tick. A stall of the
//! simulator itself (hal-sim woke late, [`crate::grid`]) is not in it, since the world stood still too.

/// Why a fault contract cannot be set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContractError {
    #[error("--stop-after {0} s: must be finite, at least one control period and at most 60 s")]
    Seconds(f64),
    #[error("--max-misses {0}: must be at least 1")]
    Periods(u32),
    #[error(
        "--stop-after and --max-misses both set the fault contract: give one (a time, or a count of periods)"
    )]
    Both,
}

/// The fault contract as a user gives it, before the control period is known.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum StopAfter {
    /// [`FaultContract::DEFAULT_S`].
    #[default]
    Default,
    /// `--stop-after S`.
    Seconds(f64),
    /// `--max-misses N`: N control periods.
    Periods(u32),
}

impl StopAfter {
    /// From the two command-line options, at most one of which may be given.
    pub fn from_options(
        seconds: Option<f64>,
        periods: Option<u32>,
    ) -> Result<StopAfter, ContractError> {
        match (seconds, periods) {
            (Some(_), Some(_)) => Err(ContractError::Both),
            (Some(s), None) => Ok(StopAfter::Seconds(s)),
            (None, Some(n)) => Ok(StopAfter::Periods(n)),
            (None, None) => Ok(StopAfter::Default),
        }
    }

    /// The contract at control period `period_ns`.
    pub fn contract(self, period_ns: u64) -> Result<FaultContract, ContractError> {
        match self {
            StopAfter::Default => Ok(FaultContract::default_for(period_ns)),
            StopAfter::Seconds(s) => FaultContract::after_seconds(s, period_ns),
            StopAfter::Periods(n) => FaultContract::after_periods(n, period_ns),
        }
    }

    /// The option that gives this contract to another process (`hal-sim run`), empty for the default.
    pub fn to_args(self) -> Vec<String> {
        match self {
            StopAfter::Default => Vec::new(),
            StopAfter::Seconds(s) => vec!["--stop-after".into(), s.to_string()],
            StopAfter::Periods(n) => vec!["--max-misses".into(), n.to_string()],
        }
    }
}

/// How long the drives may go without a fresh command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultContract {
    stop_after_ns: u64,
}

impl FaultContract {
    /// The default: 20 ms, libfranka's 20 packets at 1 kHz.
    pub const DEFAULT_S: f64 = 0.02;

    /// The safe stop after `seconds` without a fresh command, at control period `period_ns`.
    pub fn after_seconds(seconds: f64, period_ns: u64) -> Result<FaultContract, ContractError> {
        let ns = seconds * 1e9;
        if !(ns.is_finite() && ns >= period_ns as f64 - 0.5 && seconds <= 60.0) {
            return Err(ContractError::Seconds(seconds));
        }
        Ok(FaultContract {
            stop_after_ns: ns.round() as u64,
        })
    }

    /// The safe stop after `periods` control periods without a fresh command (`--max-misses N`).
    pub fn after_periods(periods: u32, period_ns: u64) -> Result<FaultContract, ContractError> {
        if periods == 0 {
            return Err(ContractError::Periods(periods));
        }
        Ok(FaultContract {
            stop_after_ns: u64::from(periods) * period_ns,
        })
    }

    /// The default contract, [`FaultContract::DEFAULT_S`].
    pub fn default_for(period_ns: u64) -> FaultContract {
        FaultContract {
            stop_after_ns: ((Self::DEFAULT_S * 1e9).round() as u64).max(period_ns),
        }
    }

    /// The time without a fresh command that stops the drives \[ns\].
    pub fn stop_after_ns(&self) -> u64 {
        self.stop_after_ns
    }

    /// The same in control periods of `period_ns`, rounded up: the consecutive misses that stop the drives.
    pub fn periods(&self, period_ns: u64) -> u64 {
        self.stop_after_ns.div_ceil(period_ns.max(1))
    }

    /// "20 ms (200 periods at 10000 Hz)".
    pub fn describe(&self, period_ns: u64) -> String {
        format!(
            "{} ms ({} periods at {} Hz)",
            self.stop_after_ns as f64 / 1e6,
            self.periods(period_ns),
            (1e9 / period_ns as f64).round()
        )
    }
}

/// What the drives are doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drives {
    /// Brakes on until the first command: the plant does not move.
    Braked,
    /// Commands arrive and are applied.
    Running,
    /// Zero torque and damping, until told to resume.
    SafeStop,
}

/// The verdict on one tick's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Brakes on and no command yet: the plant stays where it is.
    Braked,
    /// The first command: the brakes come off; apply it.
    Engaged,
    /// A fresh command: apply it.
    Apply,
    /// No fresh command: hold the last torque. `without_ns` is the time since the last fresh one.
    Hold { without_ns: u64 },
    /// No fresh command for the contract's time: the safe stop starts now.
    SafeStop { without_ns: u64 },
    /// In the safe stop.
    Stopped,
}

/// The drives' side of the fault contract, judged once a tick.
#[derive(Debug, Clone, PartialEq)]
pub struct DeadlineMonitor {
    contract: FaultContract,
    mode: Drives,
    last_fresh_ns: u64,
    misses: u64,
    consecutive: u64,
    safe_stops: u64,
}

/// A resume when the drives were not in their safe stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("not in the safe stop: nothing to resume")]
pub struct NotStopped;

impl DeadlineMonitor {
    /// Drives with their brakes on.
    pub fn new(contract: FaultContract) -> DeadlineMonitor {
        DeadlineMonitor {
            contract,
            mode: Drives::Braked,
            last_fresh_ns: 0,
            misses: 0,
            consecutive: 0,
            safe_stops: 0,
        }
    }

    /// Judges the command at simulated time `now_ns` (the instant the drives apply it): `fresh` when it answers
    /// the state published last.
    pub fn judge(&mut self, now_ns: u64, fresh: bool) -> Verdict {
        match self.mode {
            Drives::Braked if fresh => {
                self.mode = Drives::Running;
                self.last_fresh_ns = now_ns;
                Verdict::Engaged
            }
            Drives::Braked => Verdict::Braked,
            Drives::Running if fresh => {
                self.consecutive = 0;
                self.last_fresh_ns = now_ns;
                Verdict::Apply
            }
            Drives::Running => {
                self.misses += 1;
                self.consecutive += 1;
                let without_ns = now_ns.saturating_sub(self.last_fresh_ns);
                if without_ns >= self.contract.stop_after_ns {
                    self.mode = Drives::SafeStop;
                    self.safe_stops += 1;
                    Verdict::SafeStop { without_ns }
                } else {
                    Verdict::Hold { without_ns }
                }
            }
            Drives::SafeStop => Verdict::Stopped,
        }
    }

    /// Leaves the safe stop at simulated time `now_ns`: the time without a command counts from here.
    pub fn resume(&mut self, now_ns: u64) -> Result<(), NotStopped> {
        if self.mode != Drives::SafeStop {
            return Err(NotStopped);
        }
        self.mode = Drives::Running;
        self.consecutive = 0;
        self.last_fresh_ns = now_ns;
        Ok(())
    }

    pub fn mode(&self) -> Drives {
        self.mode
    }

    pub fn contract(&self) -> FaultContract {
        self.contract
    }

    /// Ticks whose command was missing or late, since start.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// The current run of misses.
    pub fn consecutive(&self) -> u64 {
        self.consecutive
    }

    pub fn safe_stops(&self) -> u64 {
        self.safe_stops
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 100_000; // 10 kHz

    fn running(contract: FaultContract) -> DeadlineMonitor {
        let mut m = DeadlineMonitor::new(contract);
        assert_eq!(m.judge(0, false), Verdict::Braked);
        assert_eq!(m.judge(0, false), Verdict::Braked);
        assert_eq!(m.judge(T, true), Verdict::Engaged);
        m
    }

    #[test]
    fn the_default_contract_is_20_ms_whatever_the_rate() {
        assert_eq!(FaultContract::default_for(T).stop_after_ns(), 20_000_000);
        assert_eq!(FaultContract::default_for(T).periods(T), 200);
        assert_eq!(FaultContract::default_for(1_000_000).periods(1_000_000), 20);
        assert_eq!(
            FaultContract::default_for(T).describe(T),
            "20 ms (200 periods at 10000 Hz)"
        );
        assert_eq!(
            FaultContract::after_periods(20, T).unwrap().stop_after_ns(),
            2_000_000
        );
        assert!(FaultContract::after_periods(0, T).is_err());
        for bad in [0.0, 1e-5, -1.0, f64::NAN, f64::INFINITY, 61.0] {
            assert!(FaultContract::after_seconds(bad, T).is_err(), "{bad}");
        }
        assert_eq!(FaultContract::after_seconds(1e-4, T).unwrap().periods(T), 1);
    }

    #[test]
    fn the_contract_is_a_time_or_a_count_never_both() {
        assert_eq!(StopAfter::from_options(None, None), Ok(StopAfter::Default));
        assert_eq!(
            StopAfter::from_options(Some(0.05), None),
            Ok(StopAfter::Seconds(0.05))
        );
        assert_eq!(
            StopAfter::from_options(None, Some(20)),
            Ok(StopAfter::Periods(20))
        );
        assert_eq!(
            StopAfter::from_options(Some(0.05), Some(20)),
            Err(ContractError::Both)
        );
        assert_eq!(
            StopAfter::Periods(20)
                .contract(1_000_000)
                .unwrap()
                .stop_after_ns(),
            20_000_000
        );
        assert_eq!(
            StopAfter::Seconds(0.05).to_args(),
            vec!["--stop-after".to_string(), "0.05".into()]
        );
        assert!(StopAfter::Default.to_args().is_empty());
    }

    #[test]
    fn the_safe_stop_comes_after_exactly_the_contract_s_time() {
        let mut m = running(FaultContract::after_seconds(0.02, T).unwrap());
        let t0 = T;
        for n in 1..200u64 {
            assert_eq!(
                m.judge(t0 + n * T, false),
                Verdict::Hold { without_ns: n * T },
                "miss {n}"
            );
            assert_eq!(m.mode(), Drives::Running);
        }
        assert_eq!(
            m.judge(t0 + 200 * T, false),
            Verdict::SafeStop {
                without_ns: 20_000_000
            }
        );
        assert_eq!(m.mode(), Drives::SafeStop);
        assert_eq!((m.misses(), m.consecutive(), m.safe_stops()), (200, 200, 1));
        // stopped: commands do not resume the drives, nothing more is counted
        assert_eq!(m.judge(t0 + 201 * T, true), Verdict::Stopped);
        assert_eq!(m.judge(t0 + 202 * T, false), Verdict::Stopped);
        assert_eq!(m.misses(), 200);
    }

    #[test]
    fn a_fresh_command_before_the_time_is_up_clears_the_run_of_misses() {
        let mut m = running(FaultContract::after_seconds(0.02, T).unwrap());
        let mut now = T;
        for _ in 0..3 {
            for _ in 0..199 {
                now += T;
                assert!(matches!(m.judge(now, false), Verdict::Hold { .. }));
            }
            now += T;
            assert_eq!(m.judge(now, true), Verdict::Apply);
            assert_eq!(m.consecutive(), 0);
        }
        assert_eq!((m.misses(), m.safe_stops()), (597, 0));
    }

    #[test]
    fn max_misses_n_stops_at_the_nth_consecutive_miss() {
        let mut m = running(FaultContract::after_periods(20, T).unwrap());
        for n in 1..20u64 {
            assert!(matches!(m.judge(T + n * T, false), Verdict::Hold { .. }));
        }
        assert!(matches!(
            m.judge(T + 20 * T, false),
            Verdict::SafeStop { .. }
        ));
    }

    #[test]
    fn the_resume_counts_time_afresh_and_only_from_the_safe_stop() {
        let mut m = running(FaultContract::after_periods(2, T).unwrap());
        assert_eq!(m.resume(2 * T), Err(NotStopped));
        assert!(matches!(m.judge(2 * T, false), Verdict::Hold { .. }));
        assert!(matches!(m.judge(3 * T, false), Verdict::SafeStop { .. }));
        assert_eq!(m.resume(100 * T), Ok(()));
        assert_eq!(m.mode(), Drives::Running);
        assert_eq!(m.consecutive(), 0);
        // a miss right after the resume is one period without a command, not 97
        assert_eq!(m.judge(101 * T, false), Verdict::Hold { without_ns: T });
        assert_eq!(m.judge(102 * T, true), Verdict::Apply);
        assert_eq!(m.safe_stops(), 1);
    }

    #[test]
    fn brakes_stay_on_until_the_first_command_however_long_it_takes() {
        let mut m = DeadlineMonitor::new(FaultContract::after_periods(1, T).unwrap());
        for k in 0..10_000 {
            assert_eq!(m.judge(k * T, false), Verdict::Braked);
        }
        assert_eq!(m.misses(), 0);
        assert_eq!(m.judge(0, true), Verdict::Engaged);
    }
}
