//! The soft loop: bumpless step switching, the GR ramp across steps, the GR tare, the SC force latch, refused plans.

use fbc_contract::MotorState;
use fbc_kernel::linalg::mat_vec;
use supervisor::plan::{PlanBuildError, PlanBuilder};
use supervisor::role::Role;
use supervisor::soft_loop::SoftLoop;

const M: usize = 18;

fn nominal_state() -> MotorState<M> {
    let mut s = MotorState::<M>::zeroed();
    s.theta
        .copy_from_slice(&Role::paper().machine.nominal_motor_angles());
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
    mat_vec(&s.plan().force_map.cols, &tau_reac, &mut f_f);
    assert_eq!(s.step(), 4);
    assert!(
        (s.plan().functions.f_ref[6] - f_f[6]).abs() < 1e-15,
        "z1 (SC in Step 4) latched F_0 = F τ̂_reac"
    );
    assert_ne!(f_f[6], 0.0);
    // position references latched at the exact coordinates
    let x_f = s
        .builder()
        .function_coordinates(Role::paper().step(4).unwrap(), &state.theta[..]);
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

/// A step switch while the VC speed references are on their way back after a safe stop: they go on from where
/// they are (no jump to the new step's speed), reach it one `resume_ramp_s` after the switch, and no other row's
/// speed reference is touched.
#[test]
fn a_speed_reference_returning_after_a_safe_stop_goes_on_across_a_step_switch() {
    use fbc_contract::{DRIVES_ON, DRIVES_SAFE_STOP, Law};
    let role = Role::paper();
    let ramp_s = role.resume_ramp_s;
    let mut s = soft(1);
    let mut state = nominal_state();
    *state.omega = [10.0; M];
    state.drives_off = DRIVES_SAFE_STOP;
    s.refresh(&state, &[0.0; M], 0.0).unwrap();
    state.drives_off = DRIVES_ON;
    s.refresh(&state, &[0.0; M], 0.1).unwrap(); // the return starts here
    let vc = |step: u32| -> Vec<usize> {
        let st = Role::paper().step(step).unwrap().clone();
        (0..M)
            .filter(|&i| st.functions[i].law == Law::VelocityControl)
            .collect()
    };
    let (vc1, vc2) = (vc(1), vc(2));
    assert!(!vc1.is_empty() && !vc2.is_empty());
    let target = |step: u32, i: usize| Role::paper().step(step).unwrap().functions[i].v_ref;
    let from = s.plan().functions.v_ref[vc1[0]];
    assert!(
        (from - target(1, vc1[0])).abs() > 1.0,
        "the reference followed the measured speed during the stop: {from}"
    );
    s.refresh(&state, &[0.0; M], 0.1 + ramp_s / 2.0).unwrap();
    let before: Vec<f64> = vc1.iter().map(|&i| s.plan().functions.v_ref[i]).collect();
    assert!(
        before
            .iter()
            .zip(&vc1)
            .all(|(v, &i)| (v - (from + target(1, i)) / 2.0).abs()
                < 1e-9 * target(1, i).abs().max(1.0)),
        "half way back: {before:?}"
    );
    let t_switch = 0.1 + ramp_s / 2.0;
    s.switch_step(2, &state, &[0.0; M], t_switch).unwrap();
    let names1: Vec<String> = vc1
        .iter()
        .map(|&i| Role::paper().step(1).unwrap().functions[i].name.clone())
        .collect();
    for &i in &vc2 {
        let name = Role::paper().step(2).unwrap().functions[i].name.clone();
        let k = names1
            .iter()
            .position(|n| *n == name)
            .expect("same VC functions in both steps");
        assert_eq!(
            s.plan().functions.v_ref[i],
            before[k],
            "{name}: no jump at the switch"
        );
    }
    for i in (0..M).filter(|i| !vc2.contains(i)) {
        assert_eq!(s.plan().functions.v_ref[i], 0.0, "row {i} is not VC");
    }
    s.refresh(&state, &[0.0; M], t_switch + ramp_s).unwrap();
    for &i in &vc2 {
        assert_eq!(
            s.plan().functions.v_ref[i],
            target(2, i),
            "back at the step's speed"
        );
    }
}

/// `grasp_tare` (docs/control.md §2): a fresh GR law regulates the RFOB's reading above what it read when it took
/// over, ramp and all; a GR function that stays GR across a step switch keeps its tare, as it keeps its ramp; and
/// without the key the command is the plain ramp.
#[test]
fn a_tared_grasp_adds_the_reading_it_took_over_at_and_keeps_it_across_steps() {
    let text = supervisor::role::PAPER_ROLE_TOML.replace(
        "grasp_ramp_s = 0.2 ",
        "grasp_tare = true\ngrasp_ramp_s = 0.2 ",
    );
    let role = Role::from_toml(&text, "tared").unwrap();
    let state = nominal_state();
    let mut tau_reac = [0.0; M];
    for (j, t) in tau_reac.iter_mut().enumerate() {
        *t = 1e-3 * (j as f64 - 5.0);
    }
    let mut s =
        SoftLoop::<M>::start(PlanBuilder::new(role, 1e-4).unwrap(), 1, &state, 0.0).unwrap();
    s.switch_step(2, &state, &tau_reac, 1.0).unwrap();
    let mut f_f = [0.0; M];
    mat_vec(&s.plan().force_map.cols, &tau_reac, &mut f_f);
    let tare = f_f[0];
    assert!(tare.abs() > 1e-3, "the test's reading moves d1: {tare}");
    assert!(
        (s.plan().functions.f_ref[0] - tare).abs() < 1e-12,
        "the ramp starts from the tare"
    );
    s.refresh(&state, &[0.0; M], 1.1).unwrap();
    assert!((s.plan().functions.f_ref[0] - (4.5 + tare)).abs() < 1e-12);
    // Step 3 keeps d1 under GR: the tare and the ramp go on, whatever the RFOB reads at the switch
    s.switch_step(3, &state, &[0.0; M], 1.15).unwrap();
    assert!((s.plan().functions.f_ref[0] - (6.75 + tare)).abs() < 1e-12);
    s.refresh(&state, &[0.0; M], 2.0).unwrap();
    assert!((s.plan().functions.f_ref[0] - (9.0 + tare)).abs() < 1e-12);

    // the paper's role has no tare: the same switch gives the plain ramp
    let mut plain = soft(1);
    plain.switch_step(2, &state, &tau_reac, 1.0).unwrap();
    assert_eq!(plain.plan().functions.f_ref[0], 0.0);
}

#[test]
fn tare_is_refused_on_a_law_other_than_gr() {
    let text = supervisor::role::PAPER_ROLE_TOML.replacen(
        r#"law = "SC", priority = 1 }"#,
        r#"law = "SC", priority = 1, tare = true }"#,
        1,
    );
    let e = Role::from_toml(&text, "x.toml").unwrap_err().to_string();
    assert!(e.contains("`tare` does not apply to law SC"), "{e}");
}

/// At the start the observers have read nothing yet, and a latch taken then holds zero: SC's F₀ and a tared GR's
/// tare are taken again once they have converged (docs/control.md §2, "The start"), once. A step switch before
/// then latches as every switch does, and the start's latch is not taken after it.
#[test]
fn the_start_takes_its_force_latches_again_once_the_observers_have_converged() {
    let text = supervisor::role::PAPER_ROLE_TOML.replace(
        "grasp_ramp_s = 0.2 ",
        "grasp_tare = true\ngrasp_ramp_s = 0.2 ",
    );
    let role = Role::from_toml(&text, "tared").unwrap();
    let settle = role.observer.settle_s();
    assert!(
        (settle - 5.0 / 15.0).abs() < 1e-12,
        "five time constants of g_f = 15: {settle}"
    );
    let state = nominal_state();
    let mut tau_reac = [0.0; M];
    for (j, t) in tau_reac.iter_mut().enumerate() {
        *t = 1e-3 * (j as f64 - 5.0);
    }
    let reading = |s: &SoftLoop<M>| {
        let mut f_f = [0.0; M];
        mat_vec(&s.plan().force_map.cols, &tau_reac, &mut f_f);
        f_f[0]
    };
    let start = |step| {
        SoftLoop::<M>::start(
            PlanBuilder::new(role.clone(), 1e-4).unwrap(),
            step,
            &state,
            0.0,
        )
        .unwrap()
    };

    // Step 1: d1 under SC
    let mut s = start(1);
    s.refresh(&state, &tau_reac, 0.5 * settle).unwrap();
    assert_eq!(
        s.plan().functions.f_ref[0],
        0.0,
        "not before the observers converged"
    );
    s.refresh(&state, &tau_reac, settle).unwrap();
    let f0 = reading(&s);
    assert!(f0.abs() > 1e-3, "the test's reading moves d1: {f0}");
    assert!((s.plan().functions.f_ref[0] - f0).abs() < 1e-12);
    s.refresh(&state, &[0.0; M], 2.0 * settle).unwrap();
    assert!(
        (s.plan().functions.f_ref[0] - f0).abs() < 1e-12,
        "taken once: a later reading does not move F₀"
    );

    // Step 2 from the start: the tared grasp takes its tare then, under its ramp (done by then)
    let mut g = start(2);
    g.refresh(&state, &tau_reac, settle).unwrap();
    let tare = reading(&g);
    assert!((g.plan().functions.f_ref[0] - (9.0 + tare)).abs() < 1e-12);

    // a switch before the observers converged latches what they read then, and the start's latch is dropped
    let mut w = start(1);
    w.switch_step(2, &state, &[0.0; M], 0.1).unwrap();
    w.refresh(&state, &tau_reac, settle).unwrap();
    assert_eq!(w.plan().functions.f_ref[0], 9.0);
}

/// A supervisor that takes over a tared grasp (its own supervisor died) continues it: the command it solves from
/// rt-core's telemetry is the dead one's, ramp and tare together (docs/control.md §2), and the start's latch is not
/// taken again over the running plan.
#[test]
fn a_takeover_of_a_tared_grasp_continues_its_command() {
    use fbc_contract::{Telemetry, TorqueCommand};
    use fbc_kernel::{ObserverState, cycle};
    let text = supervisor::role::PAPER_ROLE_TOML.replace(
        "grasp_ramp_s = 0.2 ",
        "grasp_tare = true\ngrasp_ramp_s = 0.2 ",
    );
    let role = Role::from_toml(&text, "tared").unwrap();
    let settle = role.observer.settle_s();
    let builder = PlanBuilder::new(role, 1e-4).unwrap();
    let mut state = nominal_state();
    let mut tau_reac = [0.0; M];
    for (j, t) in tau_reac.iter_mut().enumerate() {
        *t = 1e-3 * (j as f64 - 5.0);
    }
    let mut s = SoftLoop::<M>::start(builder.clone(), 2, &state, 0.0).unwrap();
    s.refresh(&state, &tau_reac, settle).unwrap();
    s.refresh(&state, &tau_reac, 1.0).unwrap();
    let command = s.plan().functions.f_ref[0];
    assert!(
        (command - 9.0).abs() > 1e-3,
        "the tare moves the command: {command}"
    );
    // rt-core runs the plan: its telemetry carries u_f and the RFOB's reading of that state
    let plan = *s.plan();
    let (mut obs, mut cmd, mut tel) = (
        ObserverState::<M>::new(),
        TorqueCommand::<M>::zeroed(),
        Telemetry::<M>::zeroed(),
    );
    for j in 0..M {
        state.omega[j] = 0.2 * (j as f64 - 8.0);
    }
    for _ in 0..20 {
        state.tick += 1;
        cycle(&state, &plan, &mut obs, &mut cmd, &mut tel);
    }
    let next =
        SoftLoop::<M>::take_over(builder, 2, &state, &tel, 1.0, plan.header.version + 1).unwrap();
    let continued = next.plan().functions.f_ref[0];
    assert!(
        (continued - command).abs() < 1e-9 * command.abs(),
        "the grasp's command {command} went on as {continued}"
    );
    // a reading well off the tare's, after the start's latch time: the running grasp keeps its command
    let mut next = next;
    next.refresh(&state, &[5e-3; M], 1.0 + 2.0 * settle)
        .unwrap();
    assert!((next.plan().functions.f_ref[0] - command).abs() < 1e-9 * command.abs());
}
