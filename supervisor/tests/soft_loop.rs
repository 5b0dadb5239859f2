//! The soft loop: bumpless step switching, the GR ramp across steps, the SC force latch, refused plans.

use rt_core::abi::MotorState;
use rt_core::kernel::linalg::mat_vec;
use supervisor::plan::{PlanBuildError, PlanBuilder};
use supervisor::role::Role;
use supervisor::soft_loop::SoftLoop;

const M: usize = 18;

fn nominal_state() -> MotorState<M> {
    let mut s = MotorState::<M>::zeroed();
    s.theta
        .copy_from_slice(&Role::paper().robot.nominal_motor_angles());
    s
}

fn soft(step: u32) -> SoftLoop<M> {
    SoftLoop::<M>::start(
        PlanBuilder::new(Role::paper(), 1e-4).unwrap(),
        step,
        &nominal_state(),
        0.0,
    )
    .unwrap()
}

#[test]
fn grasp_command_ramps_and_continues_across_a_step_switch() {
    let mut s = soft(2);
    let state = nominal_state();
    assert_eq!(s.plan().functions.f_ref[0], 0.0); // d1 = GR starts its ramp at 0
    s.refresh(&state, &[0.0; M], 0.1).unwrap();
    assert!(
        (s.plan().functions.f_ref[0] - 4.5).abs() < 1e-12,
        "half way along the 0.2 s ramp to 9 N"
    );
    s.switch_step(3, &state, &[0.0; M], 0.15).unwrap();
    assert!(
        (s.plan().functions.f_ref[0] - 6.75).abs() < 1e-12,
        "the ramp goes on: {}",
        s.plan().functions.f_ref[0]
    );
    s.refresh(&state, &[0.0; M], 1.0).unwrap();
    assert_eq!(s.plan().functions.f_ref[0], 9.0);
}

#[test]
fn spring_coupling_latches_the_force_it_feels_at_activation() {
    let mut s = soft(2);
    let state = nominal_state();
    let mut tau_reac = [0.0; M];
    for (j, t) in tau_reac.iter_mut().enumerate() {
        *t = 1e-4 * (j as f64 - 8.0);
    }
    s.switch_step(4, &state, &tau_reac, 1.0).unwrap();
    let mut f_f = [0.0; M];
    mat_vec(&s.plan().force_map, &tau_reac, &mut f_f);
    assert_eq!(s.step(), 4);
    assert!(
        (s.plan().functions.f_ref[6] - f_f[6]).abs() < 1e-15,
        "z1 (SC in Step 4) latched F_0 = F τ̂_reac"
    );
    assert_ne!(f_f[6], 0.0);
    // position references latched at the exact coordinates
    let x_f = s
        .builder()
        .function_coordinates(Role::paper().step(4).unwrap(), &state.theta);
    assert_eq!(s.plan().functions.x_ref.to_vec(), x_f);
}

#[test]
fn refused_plans_leave_the_plan_in_force() {
    // without its limits: the paper role's elbow limits would engage at this pose instead
    let mut role = Role::paper();
    role.limits.clear();
    let mut s = SoftLoop::<M>::start(
        PlanBuilder::new(role, 1e-4).unwrap(),
        1,
        &nominal_state(),
        0.0,
    )
    .unwrap();
    let version = s.plan().header.version;
    let mut singular = nominal_state();
    for arm in 0..3 {
        singular.theta[6 * arm + 4] = 0.0; // q3 = 0: every arm stretched
        singular.theta[6 * arm + 5] = 0.0;
    }
    assert!(matches!(
        s.refresh(&singular, &[0.0; M], 0.5),
        Err(PlanBuildError::RankDeficient { .. })
    ));
    assert_eq!(s.plan().header.version, version);
    assert_eq!(s.stats().plans_refused, 1);
    s.plan().validate().unwrap();
    let before = s.plan().header.version;
    assert!(matches!(
        s.switch_step(9, &nominal_state(), &[0.0; M], 1.0),
        Err(PlanBuildError::UnknownStep(_))
    ));
    assert_eq!((s.step(), s.plan().header.version), (1, before));
    s.refresh(&nominal_state(), &[0.0; M], 1.0).unwrap();
    assert!(s.plan().header.version > before, "versions only increase");
}
