//! The number of arms is a parameter: the 12-arm machine (72 motors) is built, certified and decoupled by the same
//! code as the paper's three arms.

use fbc_contract::{Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use hal_sim::rotor::Rotors;
use supervisor::plan::PlanBuilder;
use supervisor::role::{Role, paper_pattern_toml};

const M: usize = 72;
const TS: f64 = 1e-4;

#[test]
fn twelve_arms_decouple_like_three() {
    let role = Role::from_toml(&paper_pattern_toml(12), "12 arms").unwrap();
    assert_eq!(role.motors(), M);
    let builder = PlanBuilder::new(role, TS).unwrap();
    let theta0 = builder.role().machine.nominal_motor_angles();
    let jn = builder.role().motors.inertia[0];
    for i in [0, 5, 13, 30, 50, 71] {
        let mut plan = builder.build_nominal::<M>(3).unwrap();
        plan.validate().unwrap();
        assert_eq!(plan.certificate.rank as usize, M);
        let f = &mut plan.functions;
        f.kp = [0.0; M];
        f.kv = [0.0; M];
        f.kf = [0.0; M];
        f.a_ff = [0.0; M];
        f.a_ff[i] = 1.0;
        plan.seal();
        let mut rotors = Rotors::<M>::at_rest([jn; M], &theta0);
        let (mut obs, mut cmd, mut tel) = (
            ObserverState::<M>::new(),
            TorqueCommand::zeroed(),
            Telemetry::zeroed(),
        );
        for _ in 0..10 {
            cycle(&rotors.state(), &plan, &mut obs, &mut cmd, &mut tel);
            rotors.step(&cmd.tau, &[0.0; M], TS);
        }
        // T ω through the plan, in whichever form it has (72 motors: factored, docs/plans.md)
        let omega: [f64; M] = std::array::from_fn(|j| rotors.omega[j]);
        let accel = fbc_kernel::plan_speeds(&plan, &omega).map(|v| v / (10.0 * TS));
        for (k, a) in accel.iter().enumerate() {
            let expected = if k == i { 1.0 } else { 0.0 };
            assert!(
                (a - expected).abs() < 1e-9,
                "function {i}: mode {k} accelerates at {a}"
            );
        }
    }
}
