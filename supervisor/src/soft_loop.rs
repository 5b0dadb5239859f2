//! The supervisor's soft loop: the active step, its latched references, and the plan refreshed at the latest motor
//! angles. The in-process runner and the supervisor daemon both drive this.

use crate::plan::{PlanBuildError, PlanBuilder, PlanRequest, References};
use rt_core::abi::{MotorState, Plan};
use rt_core::kernel::linalg::mat_vec;

/// Sets every GR row's force reference to its command at time `t`, its ramp having started at `since`.
fn set_grasp_commands(
    step: &crate::role::Step,
    since: &[Option<f64>],
    t: f64,
    refs: &mut References,
) {
    for (i, f) in step.functions.iter().enumerate() {
        if let (Some(g), Some(t0)) = (f.grasp, since[i]) {
            refs.f_ref[i] = g.at(t - t0);
        }
    }
}

/// Counters and extremes over the plans built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLoopStats {
    pub plans_built: u64,
    pub plans_refused: u64,
    pub rank_min: u32,
    pub condition_min: f64,
    pub condition_max: f64,
}

/// The soft loop of one supervisor.
pub struct SoftLoop<const M: usize> {
    builder: PlanBuilder,
    step: u32,
    references: References,
    /// Per function row: since when its GR law has been in force (None for other laws). A GR function that stays
    /// GR across a step switch keeps its time, so its force command does not restart its ramp.
    grasp_since: Vec<Option<f64>>,
    next_version: u64,
    plan: Box<Plan<M>>,
    stats: SoftLoopStats,
}

impl<const M: usize> SoftLoop<M> {
    /// Starts in `step` at `state` (time `t`), with references latched there and no force yet.
    pub fn start(
        builder: PlanBuilder,
        step: u32,
        state: &MotorState<M>,
        t: f64,
    ) -> Result<Self, PlanBuildError> {
        Self::start_at_version(builder, step, state, t, 1)
    }

    /// Like [`SoftLoop::start`], numbering plans from `first_version`: a supervisor that takes over from one that
    /// died continues above the version rt-core runs, which rt-core would otherwise refuse as stale.
    pub fn start_at_version(
        builder: PlanBuilder,
        step: u32,
        state: &MotorState<M>,
        t: f64,
        first_version: u64,
    ) -> Result<Self, PlanBuildError> {
        let mut s = SoftLoop {
            builder,
            step,
            references: References {
                x_ref: vec![0.0; M],
                f_ref: vec![0.0; M],
            },
            grasp_since: vec![None; M],
            next_version: first_version.max(1),
            plan: Plan::<M>::boxed_zeroed(),
            stats: SoftLoopStats {
                plans_built: 0,
                plans_refused: 0,
                rank_min: u32::MAX,
                condition_min: f64::INFINITY,
                condition_max: 0.0,
            },
        };
        s.switch_step(step, state, &[0.0; M], t)?;
        Ok(s)
    }

    pub fn builder(&self) -> &PlanBuilder {
        &self.builder
    }

    /// The plan in force.
    pub fn plan(&self) -> &Plan<M> {
        &self.plan
    }

    pub fn step(&self) -> u32 {
        self.step
    }

    pub fn stats(&self) -> SoftLoopStats {
        self.stats
    }

    /// Switches to `step` with bumpless transfer (SPEC §2): every position reference is the exact function
    /// coordinate now, every SC force reference the force the RFOB measures now in the new step's coordinates
    /// (F τ̂_reac through the new plan's force map), and a GR function that was GR in the old step keeps its
    /// command where it was. On error nothing changes.
    pub fn switch_step(
        &mut self,
        step: u32,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
    ) -> Result<(), PlanBuildError> {
        let s = self
            .builder
            .role()
            .step(step)
            .map_err(PlanBuildError::UnknownStep)?
            .clone();
        let x_f = self.builder.function_coordinates(&s, &state.theta);
        let mut refs = References::latch(&s, &x_f, &[0.0; M]);
        let mut plan = Plan::<M>::boxed_zeroed();
        self.build_into(step, state, &refs, &mut plan)?;
        let mut f_f = [0.0; M];
        mat_vec(&plan.force_map, tau_reac, &mut f_f);
        refs = References::latch(&s, &x_f, &f_f);
        let old = self.builder.role().step(self.step).ok();
        let since: Vec<Option<f64>> = s
            .functions
            .iter()
            .map(|f| {
                f.grasp?;
                let kept = old.and_then(|o| {
                    o.functions
                        .iter()
                        .position(|g| g.name == f.name && g.grasp.is_some())
                });
                Some(kept.and_then(|k| self.grasp_since[k]).unwrap_or(t))
            })
            .collect();
        set_grasp_commands(&s, &since, t, &mut refs);
        self.build_into(step, state, &refs, &mut plan)?;
        self.step = step;
        self.references = refs;
        self.grasp_since = since;
        self.plan = plan;
        Ok(())
    }

    /// Rebuilds the plan at `state` (time `t`): new linearisation point, the GR command advanced along its ramp.
    /// On error the plan in force stays and the refusal is counted.
    pub fn refresh(&mut self, state: &MotorState<M>, t: f64) -> Result<(), PlanBuildError> {
        let s = self
            .builder
            .role()
            .step(self.step)
            .map_err(PlanBuildError::UnknownStep)?;
        set_grasp_commands(s, &self.grasp_since, t, &mut self.references);
        let refs = self.references.clone();
        let mut plan = std::mem::replace(&mut self.plan, Plan::<M>::boxed_zeroed());
        let result = self.build_into(self.step, state, &refs, &mut plan);
        if result.is_err() {
            // a refused build leaves `plan` untouched: the plan in force stays
            self.stats.plans_refused += 1;
        }
        self.plan = plan;
        result
    }

    fn build_into(
        &mut self,
        step: u32,
        state: &MotorState<M>,
        refs: &References,
        plan: &mut Plan<M>,
    ) -> Result<(), PlanBuildError> {
        let req = PlanRequest {
            step,
            theta0: &state.theta,
            references: refs,
            version: self.next_version,
            linearised_tick: state.tick,
            built_ns: 0,
        };
        let report = self.builder.build(&req, plan)?;
        // The soft loop publishes only what rt-core would accept: a defect in plan building stops here.
        plan.validate().map_err(PlanBuildError::Invalid)?;
        self.next_version += 1;
        let st = &mut self.stats;
        st.plans_built += 1;
        st.rank_min = st.rank_min.min(report.rank as u32);
        st.condition_min = st.condition_min.min(report.condition);
        st.condition_max = st.condition_max.max(report.condition);
        Ok(())
    }
}
