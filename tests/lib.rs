//! Fixtures for fbc's end-to-end tests: plans built by the real supervisor code for the paper's role, and a
//! closed loop of the real kernel with the real plant.

use fbc_contract::{MotorState, Plan, Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use hal_sim::rotor::Rotors;
use supervisor::plan::PlanBuilder;
use supervisor::role::Role;
use supervisor::soft_loop::{RefreshOutcome, SoftLoop};

/// Motors of the paper's machine.
pub const M: usize = 18;
/// The control period of docs/control.md §1: 0.1 ms.
pub const TS: f64 = 1e-4;

/// A builder for the paper's role at 10 kHz.
pub fn paper_builder() -> PlanBuilder {
    PlanBuilder::new(Role::paper(), TS).expect("valid sample period")
}

/// A sealed plan of `step` at the nominal pose, references latched there.
pub fn nominal_plan(builder: &PlanBuilder, step: u32) -> Box<Plan<M>> {
    builder
        .build_nominal::<M>(step)
        .expect("the nominal plan builds")
}

/// Turns every law off and commands the feed-forward acceleration `a_ff` instead (u_f = a_ff), then reseals.
pub fn open_loop(plan: &mut Plan<M>, a_ff: [f64; M]) {
    let f = &mut plan.functions;
    f.kp = [0.0; M];
    f.kv = [0.0; M];
    f.kf = [0.0; M];
    f.a_ff = a_ff;
    plan.seal();
}

/// The kernel driving the rotors: one cycle, then the rotors advance one period under the command.
pub struct Loop {
    pub rotors: Rotors<M>,
    pub observers: ObserverState<M>,
    pub command: TorqueCommand<M>,
    pub telemetry: Telemetry<M>,
}

impl Loop {
    pub fn new(rotors: Rotors<M>) -> Self {
        Loop {
            rotors,
            observers: ObserverState::new(),
            command: TorqueCommand::zeroed(),
            telemetry: Telemetry::zeroed(),
        }
    }

    /// Runs `ticks` periods with the disturbance torque `disturbance(t)` on the motors.
    pub fn run(
        &mut self,
        plan: &Plan<M>,
        ticks: usize,
        mut disturbance: impl FnMut(f64) -> [f64; M],
    ) {
        for _ in 0..ticks {
            let state = self.rotors.state();
            cycle(
                &state,
                plan,
                &mut self.observers,
                &mut self.command,
                &mut self.telemetry,
            );
            let d = disturbance(self.rotors.time);
            self.rotors.step(&self.command.tau, &d, TS);
        }
    }
}

/// The paper's nominal pose with arm A's elbow (joint 3) at `q3` \[rad\] and joint 2 at −q3/2, at tick 100: the
/// elbow limit's test pose.
pub fn state_with_elbow(q3: f64) -> MotorState<M> {
    let role = Role::paper();
    let mut s = MotorState::<M>::zeroed();
    s.theta
        .copy_from_slice(&role.machine.nominal_motor_angles());
    // q = (θ1 − θ2)/(2N): arm A's joint 3, and joint 2 at −q3/2, which keeps the tip at the base height (the
    // symmetric pose z = h0 of docs/control.md §5 case (a)) so that no other limit is involved
    for (k, q) in [(1, -0.5 * q3), (2, q3)] {
        let half = role.machine.arms().unwrap().gear_ratio * q;
        s.theta[2 * k] = half;
        s.theta[2 * k + 1] = -half;
    }
    s.tick = 100;
    s
}

/// The elbow limit's poses: at rest (where a soft loop starts), past the limit, and back inside it.
pub struct ElbowPoses {
    pub start: MotorState<M>,
    pub crossed: MotorState<M>,
    pub inside: MotorState<M>,
}

impl ElbowPoses {
    pub fn new() -> Self {
        ElbowPoses {
            start: state_with_elbow(-0.902_053_623_592_524_7),
            crossed: state_with_elbow(-0.59),
            inside: state_with_elbow(-0.63),
        }
    }

    /// A soft loop of the paper's role in Step 1, started at rest.
    pub fn soft_loop(&self) -> SoftLoop<M> {
        SoftLoop::<M>::start(
            PlanBuilder::new(Role::paper(), TS).unwrap(),
            1,
            &self.start,
            0.0,
        )
        .unwrap()
    }

    /// One round through the limit, as a daemon meeting it all day makes them: crossed (a substitution), then
    /// inside again (a release), each a millisecond after the last refresh at `t`; both must be exceptions.
    pub fn round(&self, s: &mut SoftLoop<M>, t: &mut f64, round: usize) {
        for state in [&self.crossed, &self.inside] {
            *t += 1e-3;
            assert_eq!(
                s.refresh(state, &[0.0; M], *t).unwrap(),
                RefreshOutcome::Exception,
                "round {round}"
            );
        }
    }
}

impl Default for ElbowPoses {
    fn default() -> Self {
        Self::new()
    }
}
