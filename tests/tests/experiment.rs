//! docs/control.md §6 oracles 5–8 and the paper's experiment, run in-process with the real plant, kernel and supervisor.

use fbc_tests::M;
use fbc_tools::in_process::{RunOutput, RunSettings, run};
use fbc_tools::metrics::{Summary, summarise};
use fbc_tools::scenario::Scenario;
use hal_sim::params::{DEFAULT_PLANT_TOML, PlantParams};
use std::sync::OnceLock;
use supervisor::role::{PAPER_ROLE_TOML, Role};

fn run_paper(settings: &RunSettings) -> (RunOutput, Summary) {
    let (role, plant, scenario) = (Role::paper(), PlantParams::paper(), Scenario::paper());
    let out = run::<M>(
        role.clone(),
        plant,
        &scenario,
        settings,
        scenario.duration,
        |_| {},
    )
    .unwrap();
    let summary = summarise(
        &role,
        &scenario,
        settings,
        &out,
        scenario.duration,
        ["role", "plant", "scenario"],
    );
    (out, summary)
}

/// The default 13-s experiment, run once for all the tests that read it.
fn paper() -> &'static (RunOutput, Summary) {
    static RUN: OnceLock<(RunOutput, Summary)> = OnceLock::new();
    RUN.get_or_init(|| run_paper(&RunSettings::default()))
}

fn paper_without_dob() -> &'static (RunOutput, Summary) {
    static RUN: OnceLock<(RunOutput, Summary)> = OnceLock::new();
    RUN.get_or_init(|| {
        run_paper(&RunSettings {
            dob: false,
            ..RunSettings::default()
        })
    })
}

fn step(s: &Summary, id: u32) -> &fbc_tools::metrics::StepMetrics {
    s.steps.iter().find(|m| m.step == id).unwrap()
}

/// Issue "done when", Step 1: CCR ≤ 0.02, compliance 0.7–1.3, return within 1 mm.
/// §6.5: with an arbitrary force on A only the grasping mode moves.
#[test]
fn step_1_only_the_grasping_mode_moves() {
    let s = step(&paper().1, 1);
    assert_eq!(s.compliant, vec!["d1"]);
    let ccr = s.ccr.unwrap();
    assert!(ccr <= 0.02, "CCR {ccr}");
    let c = s.compliance_ratio.unwrap();
    assert!((0.7..=1.3).contains(&c), "compliance {c}");
    assert!(
        s.return_m.unwrap() <= 1e-3,
        "return {} m",
        s.return_m.unwrap()
    );
}

/// §6.6 and Step 2: the object's pose holds under the push (hold error ≤ 0.5 mm) and the grip settles at the
/// command: within 10 % on average over the second half, never below half of it from 0.5 s into the step.
#[test]
fn step_2_grasps_and_holds() {
    let s = step(&paper().1, 2);
    let hold = s.hold_error_m.unwrap();
    assert!(hold <= 0.5e-3, "hold error {hold} m");
    let (mean, min) = (s.grasp_force_mean_n.unwrap(), s.grasp_force_min_n.unwrap());
    assert!((mean - 9.0).abs() <= 0.9, "grip mean {mean} N");
    assert!(min >= 4.5, "grip min {min} N");
    assert!((s.grasp_force_rfob_mean_n.unwrap() - 9.0).abs() <= 0.9);
}

/// §6.7: only the pitching (Step 3) or the up-down mode (Step 4) moves, the grip stays at the command.
#[test]
fn steps_3_and_4_move_only_their_compliant_mode() {
    for (id, mode) in [(3, "z2"), (4, "z1")] {
        let s = step(&paper().1, id);
        assert_eq!(s.compliant, vec![mode]);
        let ccr = s.ccr.unwrap();
        assert!(ccr <= 0.05, "step {id}: CCR {ccr}");
        let c = s.compliance_ratio.unwrap();
        assert!((0.7..=1.3).contains(&c), "step {id}: compliance {c}");
        assert!(
            s.return_m.unwrap() <= 1e-3,
            "step {id}: return {}",
            s.return_m.unwrap()
        );
        let (mean, min) = (s.grasp_force_mean_n.unwrap(), s.grasp_force_min_n.unwrap());
        assert!(
            (mean - 9.0).abs() <= 0.9 && min >= 4.5,
            "step {id}: grip {mean} (min {min})"
        );
    }
}

/// §6.8 first half: VC keeps every motor turning.
#[test]
fn vc_keeps_every_motor_turning() {
    let (out, s) = paper();
    assert!(
        out.min_motor_speed > 10.0,
        "min |ω| = {}",
        out.min_motor_speed
    );
    assert_eq!(s.rank_min, 18);
    assert_eq!(s.plans_refused, 0);
}

/// The paper's central claim: without the DOB the coupling grows. Step-1 CCR and Step-2 hold error at least 5×.
#[test]
fn without_dob_coupling_grows_fivefold() {
    let (with, without) = (&paper().1, &paper_without_dob().1);
    let ccr = (step(with, 1).ccr.unwrap(), step(without, 1).ccr.unwrap());
    assert!(
        ccr.1 >= 5.0 * ccr.0,
        "CCR {} with, {} without",
        ccr.0,
        ccr.1
    );
    let hold = (
        step(with, 2).hold_error_m.unwrap(),
        step(without, 2).hold_error_m.unwrap(),
    );
    assert!(
        hold.1 >= 5.0 * hold.0,
        "hold {} with, {} without",
        hold.0,
        hold.1
    );
}

/// A short scenario of the grasp held under a push, starting in Step 2 with the object in.
fn hold_scenario(sum_speed: f64) -> Scenario {
    Scenario::from_toml(
        &format!(
            "duration = 3.0\ninitial_step = 2\nsum_speed = {sum_speed}\n[[insert]]\nt = 0.0\nrelease_s = 0.5\n\
             [[push]]\narm = \"A\"\nstart = 1.5\nduration = 1.0\npeak = 2.0\ndirection = [0.5, -0.6, 0.6]\n"
        ),
        "hold scenario",
    )
    .unwrap()
}

/// §6.8 second half: with VC off (ω_ref = 0, the sums at rest) the motors sit at zero speed in Stribeck friction.
/// The position hold drifts where VC held it still (measured in the quiet half-second before the push, when nothing
/// else disturbs it), and the grip strays from the command (the RFOB's friction model has no Stribeck peak).
#[test]
fn without_vc_stribeck_friction_worsens_the_hold() {
    let settings = RunSettings::default();
    let measure = |role: Role, sum_speed: f64| {
        let sc = hold_scenario(sum_speed);
        let out = run::<M>(
            role,
            PlantParams::paper(),
            &sc,
            &settings,
            sc.duration,
            |_| {},
        )
        .unwrap();
        let quiet: Vec<_> = out
            .records
            .iter()
            .filter(|r| (1.0..1.5).contains(&r.t))
            .collect();
        let held = [1, 2, 4, 5, 6, 7, 8]; // d2, d3, th2, th3, z1, z2, z3 (th1 in rad, left out)
        let drift = held
            .iter()
            .map(|&k| {
                quiet
                    .iter()
                    .map(|r| (r.x_f[k] - quiet[0].x_f[k]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        let grip: f64 = quiet
            .iter()
            .map(|r| r.normal.iter().sum::<f64>())
            .sum::<f64>()
            / quiet.len() as f64;
        (drift, (grip - 9.0).abs(), out.min_motor_speed)
    };
    let (drift_vc, grip_vc, speed) = measure(Role::paper(), 200.0);
    let no_vc = Role::from_toml(
        &PAPER_ROLE_TOML.replace("omega_ref = 200.0", "omega_ref = 0.0"),
        "no VC",
    )
    .unwrap();
    let (drift_off, grip_off, speed_off) = measure(no_vc, 0.0);
    assert!(
        speed > 10.0 && speed_off < 1.0,
        "speeds {speed}, {speed_off}"
    );
    assert!(
        drift_off > 10.0 * drift_vc,
        "quiet drift {drift_vc} m with VC, {drift_off} m without"
    );
    assert!(
        grip_off > 2.0 * grip_vc,
        "grip error {grip_vc} N with VC, {grip_off} N without"
    );
}

/// §6.5's analytic curve: with an ideal plant (no friction, no gravity, no link masses, J = J_n) and a step force
/// f on A's tip, the grasping mode follows x_1(t)/x_ss = 1 − 3.6 e^{−10t} + 2.667 e^{−15t} − 0.0667 e^{−60t},
/// x_ss = (K_f/K_p) f, with each arm's Δd equal.
#[test]
fn step_1_grasp_mode_follows_analytic_curve_on_an_ideal_plant() {
    let ideal_role = PAPER_ROLE_TOML
        .replace("coulomb = 2e-3 ", "coulomb = 0.0 ")
        .replace("viscous = 1e-5 ", "viscous = 0.0 ")
        .replace("gravity = 9.81 ", "gravity = 0.0 ");
    let role = Role::from_toml(&ideal_role, "ideal role").unwrap();
    let mut plant = DEFAULT_PLANT_TOML.to_string();
    for (a, b) in [
        ("link1_mass = 0.3 ", "link1_mass = 0.0 "),
        ("link2_mass = 0.2 ", "link2_mass = 0.0 "),
        ("tip_mass = 0.05 ", "tip_mass = 0.0 "),
        ("yaw_inertia = 1e-3 ", "yaw_inertia = 0.0 "),
        ("gravity = 9.81 ", "gravity = 0.0 "),
        ("coulomb = 2e-3 ", "coulomb = 0.0 "),
        ("stribeck = 3e-3 ", "stribeck = 0.0 "),
        ("viscous = 1e-5 ", "viscous = 0.0 "),
    ] {
        assert!(plant.contains(a), "{a}");
        plant = plant.replace(a, b);
    }
    let plant = PlantParams::from_toml(&plant, "ideal plant").unwrap();
    let f = 1.0;
    let sc = Scenario::from_toml(
        &format!(
            "duration = 1.6\nsum_speed = 200.0\n[[push]]\narm = \"A\"\nstart = 0.5\nduration = 1.0\npeak = {f}\n\
             direction = [1.0, 0.0, 0.0]\nprofile = \"constant\"\n"
        ),
        "step force",
    )
    .unwrap();
    let settings = RunSettings {
        record_every: 1,
        ..RunSettings::default()
    };
    let out = run::<M>(role, plant, &sc, &settings, sc.duration, |_| {}).unwrap();
    let x_ss = 8.0 / 600.0 * f;
    let start = out.records.iter().find(|r| r.t >= 0.5 - 1e-9).unwrap();
    let mut worst: f64 = 0.0;
    for r in out.records.iter().filter(|r| r.t >= 0.5 && r.t < 1.5) {
        let t = r.t - 0.5;
        let analytic =
            1.0 - 3.6 * (-10.0 * t).exp() + 2.667 * (-15.0 * t).exp() - 0.0667 * (-60.0 * t).exp();
        worst = worst.max(((r.x_f[0] - start.x_f[0]) / x_ss - analytic).abs());
    }
    assert!(
        worst < 0.02,
        "max deviation from the analytic curve: {worst} of x_ss"
    );
    // each arm's Δd equal: the difference modes stay put
    let end = out.records.iter().rev().find(|r| r.t < 1.5).unwrap();
    for k in [1, 2] {
        assert!(
            (end.x_f[k] - start.x_f[k]).abs() < 0.01 * x_ss,
            "mode d{} moved {}",
            k + 1,
            end.x_f[k] - start.x_f[k]
        );
    }
}

/// The integrator: halving its step changes the Step-1 responses by less than 1 %.
#[test]
fn halving_the_integration_step_changes_step_1_by_under_one_percent() {
    let sc = Scenario::from_toml(
        "duration = 2.2\nsum_speed = 200.0\n[[push]]\narm = \"A\"\nstart = 1.1\nduration = 1.0\npeak = 2.0\n\
         direction = [0.8, 0.4, 0.45]\n",
        "step 1 push",
    )
    .unwrap();
    let response = |substeps: usize| {
        let text = DEFAULT_PLANT_TOML.replace("substeps = 5 ", &format!("substeps = {substeps} "));
        let plant = PlantParams::from_toml(&text, "plant").unwrap();
        run::<M>(
            Role::paper(),
            plant,
            &sc,
            &RunSettings::default(),
            sc.duration,
            |_| {},
        )
        .unwrap()
        .records
    };
    let (a, b) = (response(5), response(10));
    let x0 = a[0].x_f.clone();
    for k in 0..9 {
        let scale = a
            .iter()
            .map(|r| (r.x_f[k] - x0[k]).abs())
            .fold(0.0, f64::max)
            .max(1e-9);
        let diff = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (p.x_f[k] - q.x_f[k]).abs())
            .fold(0.0, f64::max);
        if k == 0 {
            assert!(
                diff / scale < 0.01,
                "grasping mode changes by {:.3} %",
                100.0 * diff / scale
            );
        } else {
            assert!(
                diff < 0.01
                    * a.iter()
                        .map(|r| (r.x_f[0] - x0[0]).abs())
                        .fold(0.0, f64::max),
                "mode {k}: {diff}"
            );
        }
    }
}

/// Determinism: two runs give identical recordings and summaries (but for the wall time).
#[test]
fn two_runs_are_identical() {
    let sc = hold_scenario(200.0);
    let settings = RunSettings::default();
    let go = || {
        run::<M>(
            Role::paper(),
            PlantParams::paper(),
            &sc,
            &settings,
            2.0,
            |_| {},
        )
        .unwrap()
    };
    let (a, b) = (go(), go());
    assert_eq!(a.records, b.records);
    assert_eq!(a.plans, b.plans);
    assert_eq!(a.min_motor_speed.to_bits(), b.min_motor_speed.to_bits());
}

fn run_files(role: Role, plant: PlantParams) -> Summary {
    let (scenario, settings) = (Scenario::paper(), RunSettings::default());
    let out = run::<M>(
        role.clone(),
        plant,
        &scenario,
        &settings,
        scenario.duration,
        |_| {},
    )
    .unwrap();
    summarise(
        &role,
        &scenario,
        &settings,
        &out,
        scenario.duration,
        ["", "", ""],
    )
}

/// The CCR, hold-error and grasp-force targets of the experiment.
fn assert_targets(s: &Summary, case: &str) {
    for (id, limit) in [(1, 0.02), (3, 0.05), (4, 0.05)] {
        let ccr = step(s, id).ccr.unwrap();
        assert!(ccr <= limit, "{case}: step {id} CCR {ccr}");
    }
    let hold = step(s, 2).hold_error_m.unwrap();
    assert!(hold <= 0.5e-3, "{case}: hold {hold}");
    for id in 2..=4 {
        let st = step(s, id);
        let (mean, min) = (
            st.grasp_force_mean_n.unwrap(),
            st.grasp_force_min_n.unwrap(),
        );
        assert!(
            (mean - 9.0).abs() <= 0.9 && min >= 4.5,
            "{case}: step {id} grip {mean} (min {min})"
        );
    }
}

/// The targets hold with motors whose inertia and friction are 30 % above the nominal model (J_n ≤ J: the safer
/// side, docs/control.md §1).
#[test]
fn targets_hold_with_motor_inertia_and_friction_30_percent_off() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../plants/mismatch-motors-30.toml"
    );
    let plant = PlantParams::load(std::path::Path::new(path)).unwrap();
    assert_eq!(plant.motors.inertia, 2.6e-5);
    assert_targets(&run_files(Role::paper(), plant), "motors +30 %");
}

/// The targets hold with both observer cutoffs multiplied by 2π.
#[test]
fn targets_hold_with_cutoffs_times_two_pi() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../roles/paper-cutoffs-2pi.toml"
    );
    let role = Role::load(std::path::Path::new(path)).unwrap();
    assert_targets(&run_files(role, PlantParams::paper()), "cutoffs × 2π");
}

/// With the motors' inertia 30 % below the nominal model, the RFOB's inertial error takes virtual mass away from
/// the force-controlled modes, and with J_f = J_n they run away. An RFOB inertia at or below the true one
/// (rfob_inertia_scale = 0.7) restores every target.
#[test]
fn targets_hold_with_lighter_motors_when_the_rfob_inertia_is_conservative() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../plants/mismatch-motors-minus-30.toml"
    );
    let plant = PlantParams::load(std::path::Path::new(path)).unwrap();
    assert_eq!(plant.motors.inertia, 1.4e-5);
    let text = PAPER_ROLE_TOML.replace("rfob_inertia_scale = 1.0 ", "rfob_inertia_scale = 0.7 ");
    let role = Role::from_toml(&text, "conservative RFOB inertia").unwrap();
    assert_eq!(role.observer.rfob_inertia_scale, 0.7);
    assert_targets(&run_files(role, plant), "motors −30 %, J_f = 0.7 J_n");
}

/// docs/calibration.md, "Before calibrating": the default role (roles/uncalibrated.toml, compiled in) meets every
/// target on the model's own plant and keeps the object (grip at least 4.5 N in Steps 2–4, hold error at most
/// 1 mm) at the eight corners of the calibration's ranges (J ×0.8 to ×1.35, friction ×0.6 to ×1.4, masses ×0.8 to
/// ×1.25), where the paper's values lose it. A sweep of 24 plants over the faces and edges as well found the
/// corners the worst (docs/calibration.md: 4.95 N at the least).
#[test]
fn the_default_role_keeps_the_object_across_the_ranges() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../roles/uncalibrated.toml");
    let role = Role::default_role();
    assert_eq!(
        Role::load(std::path::Path::new(path)).unwrap().steps,
        role.steps,
        "the compiled-in default is the shipped file"
    );
    assert_eq!(role.observer.rfob_inertia_scale, 0.75);
    assert_targets(
        &run_files(role.clone(), PlantParams::paper()),
        "default role, the model's plant",
    );
    let mut corners = Vec::new();
    for j in [0.8, 1.35] {
        for f in [0.6, 1.4] {
            for m in [0.8, 1.25] {
                corners.push((format!("J ×{j}, friction ×{f}, masses ×{m}"), j, f, m));
            }
        }
    }
    for (case, j, f, m) in corners {
        let mut p = PlantParams::paper();
        p.motors.inertia *= j;
        p.motors.coulomb *= f;
        p.motors.stribeck *= f;
        p.motors.viscous *= f;
        p.masses.link1 *= m;
        p.masses.link2 *= m;
        p.masses.tip *= m;
        let s = run_files(role.clone(), p);
        let hold = step(&s, 2).hold_error_m.unwrap();
        assert!(hold <= 1e-3, "{case}: hold error {hold} m");
        for id in 2..=4 {
            let min = step(&s, id).grasp_force_min_n.unwrap();
            assert!(min >= 4.5, "{case}: step {id} grip minimum {min} N");
        }
    }
}
