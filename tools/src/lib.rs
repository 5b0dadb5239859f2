//! fbc's tools and the pieces they share.
//!
//! - [`scenario`]: scenario files — timelines of step changes, operator pushes and object insertion.
//! - [`in_process`]: the in-process runner, plant → kernel → supervisor in one thread.
//! - [`realtime`]: the real-time mode — hal-sim, supervisor and rt-core as processes over iceoryx2, the scenario
//!   played into them, the run recorded from their telemetry.
//! - [`metrics`]: the metrics contract of docs/control.md §8, `summary.json`.
//! - [`claims`]: the paper's claims as a table of targets, values and verdicts.
//! - [`bilateral`]: the bilateral system's metrics and claims (robots from URDF).
//! - [`recording`]: the run's recording (MCAP and CSV).
//! - [`outputs`]: the folder a run writes to, never an earlier run's.
//! - [`jitter`]: `rt-jitter`'s measurements — statistics, the machine's baselines, attaching to a running system.
//! - [`figures`]: PNG figures in the manner of the paper's Figs. 9 and 10.
//! - [`identify`]: `rt-launch identify` — the excitation run and recorded, then fitted (docs/calibration.md).
//! - [`fixtures`]: the paper's system at any number of arms in a known state, for benchmarks.

pub mod bilateral;
pub mod claims;
pub mod figures;
pub mod identify;
pub mod in_process;
pub mod jitter;
pub mod metrics;
pub mod outputs;
pub mod realtime;
pub mod recording;
pub mod scenario;

pub mod fixtures {
    use fbc_contract::MotorState;
    use supervisor::plan::PlanBuilder;
    use supervisor::role::{Role, paper_pattern_toml};

    /// A plan builder for the paper's role generalised to `arms` arms (3 gives the paper's own role) at
    /// `sample_period_s`.
    pub fn paper_builder(arms: usize, sample_period_s: f64) -> Result<PlanBuilder, String> {
        let role = if arms == 3 {
            Role::paper()
        } else {
            Role::from_toml(
                &paper_pattern_toml(arms),
                &format!("paper role for {arms} arms"),
            )
            .map_err(|e| e.to_string())?
        };
        PlanBuilder::new(role, sample_period_s).map_err(|e| e.to_string())
    }

    /// The machine at its nominal pose with every motor turning as VC keeps it (both motors of a pair at half the
    /// sum reference) and the joints moving slightly: a state in which every term of the cycle does work.
    pub fn running_state<const M: usize>(builder: &PlanBuilder) -> MotorState<M> {
        let mut s = MotorState::<M>::zeroed();
        s.theta
            .copy_from_slice(&builder.role().machine.nominal_motor_angles());
        for (j, w) in s.omega.iter_mut().enumerate() {
            *w = 100.0 + if j % 2 == 0 { 0.3 } else { -0.2 } * (j % 5) as f64;
            s.theta[j] += 1e-3 * (j % 7) as f64;
        }
        s
    }
}
