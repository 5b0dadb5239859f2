//! docs/control.md §6.2–6.4: the kernel's decoupling and its observers against their analytic responses, with the real
//! kernel, plans from the real supervisor code, and the rotor plant.

use fbc_tests::*;
use hal_sim::rotor::Rotors;
use nalgebra::{DMatrix, DVector};

fn jacobian(plan: &fbc_contract::Plan<M>) -> DMatrix<f64> {
    DMatrix::from_fn(M, M, |i, j| plan.jacobian.get(i, j))
}

/// A plan of Step 1 linearised at `theta` that commands u_f = `a_ff` open loop.
fn plan_at(
    builder: &supervisor::PlanBuilder,
    theta: &[f64],
    a_ff: [f64; M],
) -> Box<fbc_contract::Plan<M>> {
    let step = builder.role().step(1).unwrap();
    let refs =
        supervisor::References::latch(step, &builder.function_coordinates(step, theta), &[0.0; M]);
    let mut plan = fbc_contract::Plan::<M>::boxed_zeroed();
    let req = supervisor::plan::PlanRequest {
        step: 1,
        theta0: theta,
        references: &refs,
        version: 1,
        linearised_tick: 0,
        built_ns: 0,
        substitutions: &[],
    };
    builder.build(&req, &mut plan).unwrap();
    open_loop(&mut plan, a_ff);
    plan
}

fn unit(i: usize) -> [f64; M] {
    let mut e = [0.0; M];
    e[i] = 1.0;
    e
}

/// §6.2: with a nominal plant (J = J_n, no friction, no gravity) a unit u_f on one function accelerates that
/// function coordinate alone. The backward-Euler DOB sees exactly zero disturbance on a zero-order-hold plant, so
/// T ẍ_r = T M_n⁻¹ M_n T⁺ e_i = e_i to rounding; and through the exact kinematics the other coordinates stay still
/// to second order (CCR ≈ 0).
#[test]
fn ideal_dob_decouples_every_function_to_machine_precision() {
    let builder = paper_builder();
    let role = builder.role();
    let theta0 = role.machine.nominal_motor_angles();
    let step = role.step(1).unwrap();
    let xf0 = builder.function_coordinates(step, &theta0);
    let jn = role.motors.inertia[0];
    let ticks = 200; // 20 ms
    let t_end = ticks as f64 * TS;
    let mut worst_accel: f64 = 0.0;
    let mut worst_ccr: f64 = 0.0;
    for i in 0..M {
        let mut plan = nominal_plan(&builder, 1);
        open_loop(&mut plan, unit(i));
        let mut lp = Loop::new(Rotors::at_rest([jn; M], &theta0));
        for _ in 0..ticks / 10 {
            // The supervisor relinearises every 1 ms; each plan holds T fixed over its 10 ticks.
            plan = plan_at(&builder, &lp.rotors.theta, unit(i));
            let w0 = DVector::from_column_slice(&lp.rotors.omega);
            lp.run(&plan, 10, |_| [0.0; M]);
            let accel =
                jacobian(&plan) * (DVector::from_column_slice(&lp.rotors.omega) - w0) / (10.0 * TS);
            for k in 0..M {
                let expected = if k == i { 1.0 } else { 0.0 };
                worst_accel = worst_accel.max((accel[k] - expected).abs());
            }
        }
        assert!(
            lp.observers.tau_dis().iter().all(|d| d.abs() < 1e-15),
            "DOB must see no disturbance"
        );
        // Through the exact kinematics the remaining coupling is Ṫ ẋ_r, which the kernel does not compensate
        // (docs/control.md §2 leaves it optional): CCR over the tip modes.
        let xf = builder.function_coordinates(step, &lp.rotors.theta);
        let moved = (xf[i] - xf0[i]).abs();
        assert!(
            (moved / (0.5 * t_end * t_end) - 1.0).abs() < 5e-3,
            "function {i} moved {moved}"
        );
        let others = (0..9)
            .filter(|&k| k != i)
            .map(|k| (xf[k] - xf0[k]).abs())
            .fold(0.0, f64::max);
        worst_ccr = worst_ccr.max(others / moved);
    }
    eprintln!("max |T ẍ_r − e_i| = {worst_accel:e}, CCR through exact kinematics = {worst_ccr:e}");
    assert!(worst_accel < 1e-9, "max |T ẍ_r − e_i| = {worst_accel:e}");
    assert!(
        worst_ccr < 1e-3,
        "CCR through the exact kinematics = {worst_ccr:e}"
    );
}

/// Rotor inertias alternately 30 % above and below `nominal`.
fn inertia_30_percent_off(nominal: f64) -> [f64; M] {
    std::array::from_fn(|j| nominal * if j % 2 == 0 { 1.3 } else { 0.7 })
}

/// The same experiment with the DOB switched off and inertias 30 % off nominal: the functions couple. This is
/// what the DOB removes, and what makes the test above able to fail.
#[test]
fn without_dob_mismatched_inertia_couples_the_functions() {
    let builder = paper_builder().with_dob(false);
    let role = builder.role();
    let theta0 = role.machine.nominal_motor_angles();
    let inertia = inertia_30_percent_off(role.motors.inertia[0]);
    let mut plan = nominal_plan(&builder, 1);
    open_loop(&mut plan, unit(1));
    let mut lp = Loop::new(Rotors::at_rest(inertia, &theta0));
    lp.run(&plan, 200, |_| [0.0; M]);
    let accel = jacobian(&plan) * DVector::from_column_slice(&lp.rotors.omega) / 0.02;
    let cross = (0..M)
        .filter(|&k| k != 1)
        .map(|k| accel[k].abs())
        .fold(0.0, f64::max);
    assert!(
        cross > 0.05,
        "expected coupling without the DOB, got {cross:e}"
    );
}

/// §6.3: "under ±30 % J error, the mode responses are unchanged below g". With the DOB on, the acceleration of a
/// mode under a constant u_f converges to u_f with the time constant J/(J_n g); after 0.5 s it is exact to 1e-3.
#[test]
fn dob_restores_nominal_response_under_inertia_error() {
    let builder = paper_builder();
    let role = builder.role();
    let theta0 = role.machine.nominal_motor_angles();
    let inertia = inertia_30_percent_off(role.motors.inertia[0]);
    let mut plan = nominal_plan(&builder, 1);
    open_loop(&mut plan, unit(6)); // the up-down mode z1
    let t = jacobian(&plan);
    let mut lp = Loop::new(Rotors::at_rest(inertia, &theta0));
    lp.run(&plan, 4900, |_| [0.0; M]);
    let w0 = DVector::from_column_slice(&lp.rotors.omega);
    lp.run(&plan, 100, |_| [0.0; M]);
    let accel = &t * (DVector::from_column_slice(&lp.rotors.omega) - w0) / 0.01;
    for k in 0..M {
        let expected = if k == 6 { 1.0 } else { 0.0 };
        assert!(
            (accel[k] - expected).abs() < 1e-3,
            "mode {k}: {} (expected {expected})",
            accel[k]
        );
    }
}

/// §6.3: a step disturbance d_0 on one motor, J = J_n, a_ref = 0: τ̂(t) = d_0 (1 − e^{−g t}) and the speed drifts
/// to −d_0 / (J_n g) = −1.667 rad/s for d_0 = 1 mN·m. The discrete estimate is d_0 (1 − (1 + g T_s)^{−k}), which
/// reaches 63 % at 33.4 ms (1/g = 33.3 ms).
#[test]
fn dob_step_response_matches_analytic_curve() {
    let builder = paper_builder();
    let role = builder.role();
    let (jn, g) = (role.motors.inertia[0], role.observer.dob_cutoff);
    let mut plan = nominal_plan(&builder, 1);
    open_loop(&mut plan, [0.0; M]);
    let d0 = 1e-3;
    let motor = 5;
    let mut disturbance = [0.0; M];
    disturbance[motor] = d0;
    let mut lp = Loop::new(Rotors::at_rest(
        [jn; M],
        &role.machine.nominal_motor_angles(),
    ));
    let mut t63 = None;
    let mut worst_continuous: f64 = 0.0;
    for k in 1..=10_000i32 {
        lp.run(&plan, 1, |_| disturbance);
        // The estimate of cycle k+1 sees the disturbance of the interval that just ended.
        let est = lp.observers.tau_dis()[motor];
        let t = (k - 1) as f64 * TS;
        let discrete = d0 * (1.0 - (1.0 + g * TS).powi(-(k - 1)));
        if k > 1 {
            assert!(
                (est - discrete).abs() < 1e-15,
                "tick {k}: {est} vs {discrete}"
            );
        }
        worst_continuous = worst_continuous.max((est - d0 * (1.0 - (-g * t).exp())).abs());
        if t63.is_none() && est >= d0 * (1.0 - (-1.0f64).exp()) {
            t63 = Some(t);
        }
    }
    let t63 = t63.unwrap();
    assert!((0.0333..=0.0335).contains(&t63), "63 % at {t63} s");
    assert!(
        worst_continuous < 0.003 * d0,
        "max deviation from d0(1 − e^(−gt)): {worst_continuous:e}"
    );
    // Σ_k (1 + gT_s)^{-k} = (1 + gT_s)/(gT_s): the discrete drift is the continuous one times (1 + gT_s) = 1.003.
    let drift = -d0 / (jn * g);
    let w = lp.rotors.omega[motor];
    assert!(
        (w - drift * (1.0 + g * TS)).abs() < 1e-9,
        "speed {w} vs discrete {}",
        drift * (1.0 + g * TS)
    );
    assert!(
        (w / drift - 1.0).abs() < 5e-3,
        "speed {w} vs continuous {drift}"
    );
    for j in (0..M).filter(|&j| j != motor) {
        assert_eq!(lp.observers.tau_dis()[j], 0.0);
    }
}

/// §6.4: a constant load τ_e gives τ̂_reac = τ_e (1 − e^{−g_f t}), 63 % at 66.7 ms (discrete: 66.7–66.8 ms).
#[test]
fn rfob_step_response_matches_analytic_curve() {
    let builder = paper_builder();
    let role = builder.role();
    let (jn, gf) = (role.motors.inertia[0], role.observer.rfob_cutoff);
    let mut plan = nominal_plan(&builder, 1);
    open_loop(&mut plan, [0.0; M]);
    // The friction and gravity models are removed from τ̂_reac; the rotor plant has neither.
    plan.motors.coulomb = [0.0; M];
    plan.motors.viscous = [0.0; M];
    plan.motors.known_bias = [0.0; M];
    plan.seal();
    let tau_e = 2e-3;
    let motor = 7;
    let mut load = [0.0; M];
    load[motor] = tau_e;
    let mut lp = Loop::new(Rotors::at_rest(
        [jn; M],
        &role.machine.nominal_motor_angles(),
    ));
    let mut t63 = None;
    let mut worst: f64 = 0.0;
    for k in 1..=5000 {
        lp.run(&plan, 1, |_| load);
        let t = (k - 1) as f64 * TS;
        let est = lp.observers.tau_reac()[motor];
        worst = worst.max((est - tau_e * (1.0 - (-gf * t).exp())).abs());
        if t63.is_none() && est >= tau_e * (1.0 - (-1.0f64).exp()) {
            t63 = Some(t);
        }
    }
    let t63 = t63.unwrap();
    assert!((0.0666..=0.0669).contains(&t63), "63 % at {t63} s");
    assert!(worst < 0.003 * tau_e, "max deviation {worst:e}");
}

/// §6.4, static part: a force on arm A's tip, held by RC on every tip mode: the function forces from the RFOB
/// through the plan's force map approach fT_a f_ext (eq. 4), the force acting on the robot.
#[test]
fn rfob_recovers_tip_force_through_the_force_map() {
    use fbc_model::arm_to_motor_transform;
    let builder = paper_builder();
    let role = builder.role();
    let theta0 = role.machine.nominal_motor_angles();
    let mut plan = nominal_plan(&builder, 2); // RC on every tip mode except GR on d1
    plan.functions.kf = [0.0; M]; // hold position only
    plan.functions.kp[0] = 600.0;
    plan.functions.v_ref = [0.0; M]; // sums held still: no friction model error
    plan.motors.coulomb = [0.0; M];
    plan.motors.viscous = [0.0; M];
    plan.motors.known_bias = [0.0; M]; // the rotor plant has no gravity to remove
    plan.seal();
    plan.validate().unwrap();
    // f_ext on A's tip in (d, θ, z): 1 N outwards, 0.02 N·m about the axis, 0.5 N down; on the robot.
    let mut f_a = DVector::zeros(M);
    f_a[3] = 1.0;
    f_a[4] = 0.02;
    f_a[5] = -0.5;
    // Virtual work: the motor load is −aT_rᵀ f_ext, the disturbance that opposes the torque.
    let blocks = arm_to_motor_transform(role.machine.arms().unwrap(), &theta0);
    let mut load = [0.0; M];
    for (arm, b) in blocks.iter().enumerate() {
        let fa = f_a.rows(6 * arm, 6).clone_owned();
        let tau = -(b.transpose() * fa);
        load[6 * arm..6 * arm + 6].copy_from_slice(tau.as_slice());
    }
    let mut lp = Loop::new(Rotors::at_rest([role.motors.inertia[0]; M], &theta0));
    lp.run(&plan, 20_000, |_| load); // 2 s ≫ 1/g_f
    let expected = &role.step(2).unwrap().function_matrix * &f_a;
    for k in 0..M {
        assert!(
            (lp.telemetry.f_f[k] - expected[k]).abs() < 1e-6,
            "f_f[{k}] = {} vs {}",
            lp.telemetry.f_f[k],
            expected[k]
        );
    }
    // and the position held: the DOB cancelled the load
    let xf = builder.function_coordinates(role.step(2).unwrap(), &lp.rotors.theta);
    let xf0 = builder.function_coordinates(role.step(2).unwrap(), &theta0);
    for k in 0..9 {
        assert!(
            (xf[k] - xf0[k]).abs() < 1e-6,
            "mode {k} moved {}",
            xf[k] - xf0[k]
        );
    }
}

/// A state with a NaN or an infinity gives zero torque and the safe-output flag; the observers keep their memory.
#[test]
fn non_finite_state_gives_safe_output() {
    use fbc_contract::{STATUS_SAFE_OUTPUT, Telemetry, TorqueCommand};
    use fbc_kernel::{ObserverState, cycle};
    let builder = paper_builder();
    let plan = nominal_plan(&builder, 1);
    let role = builder.role();
    let mut rotors = Rotors::<M>::at_rest(
        [role.motors.inertia[0]; M],
        &role.machine.nominal_motor_angles(),
    );
    rotors.omega = [60.0; M]; // sums at 120 rad/s, below the VC reference: the laws act
    let (mut obs, mut cmd, mut tel) = (
        ObserverState::<M>::new(),
        TorqueCommand::zeroed(),
        Telemetry::zeroed(),
    );
    for _ in 0..10 {
        cycle(&rotors.state(), &plan, &mut obs, &mut cmd, &mut tel);
    }
    assert_eq!(cmd.status & STATUS_SAFE_OUTPUT, 0);
    assert!(cmd.tau.iter().any(|&t| t != 0.0));
    let before = (*obs.tau_dis(), *obs.last_torque());
    // The kernel finds a bad state only through the torque it produces, so every entry is tried, with the DOB on
    // and off (off, the estimates no longer carry ω into τ).
    let mut no_dob = plan.clone();
    no_dob.observer.dob_gain = 0.0;
    no_dob.seal();
    no_dob.validate().unwrap();
    for plan in [&plan, &no_dob] {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for j in 0..M {
                let mut s = rotors.state();
                s.omega[j] = bad;
                cycle(&s, plan, &mut obs, &mut cmd, &mut tel);
                assert_eq!(cmd.status, STATUS_SAFE_OUTPUT, "ω[{j}] = {bad}");
                assert!(cmd.tau.iter().all(|&t| t == 0.0));
                let mut s = rotors.state();
                s.theta[j] = bad;
                cycle(&s, plan, &mut obs, &mut cmd, &mut tel);
                assert_eq!(cmd.status, STATUS_SAFE_OUTPUT, "θ[{j}] = {bad}");
                assert_eq!((*obs.tau_dis(), *obs.last_torque()), before);
            }
        }
    }
    // The first good state after them: the estimates are held exactly (the drives were commanded zero over the
    // gap, which the observers cannot see), and the torque is computed from them.
    let mut s = rotors.state();
    s.tick += 50;
    cycle(&s, &plan, &mut obs, &mut cmd, &mut tel);
    assert_eq!(cmd.status & STATUS_SAFE_OUTPUT, 0);
    assert_eq!(*tel.tau_dis, before.0);
    assert!(cmd.tau.iter().all(|t| t.is_finite()) && cmd.tau.iter().any(|&t| t != 0.0));
    // and the one after estimates again
    s.tick += 1;
    cycle(&s, &plan, &mut obs, &mut cmd, &mut tel);
    assert_ne!(*tel.tau_dis, before.0);
}
