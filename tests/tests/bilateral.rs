//! The bilateral system (docs/robots.md): two arms from URDF under the paper's method. Its files load, its plans are
//! the derivative of its function coordinates, its run meets the targets and beats unilateral control, and
//! every bad entry of a role, plant or scenario of robots from URDF is refused in one line naming the file.

use fbc_tools::in_process::{RunError, RunSettings, run};
use fbc_tools::metrics::{add_bilateral, summarise};
use fbc_tools::scenario::Scenario;
use hal_sim::params::PlantParams;
use nalgebra::{DMatrix, DVector, Vector3};
use std::path::{Path, PathBuf};
use supervisor::plan::PlanBuilder;
use supervisor::role::Role;

fn file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn text(rel: &str) -> String {
    std::fs::read_to_string(file(rel)).unwrap()
}

/// `text` as if it were the file `rel`, so that its URDF paths resolve as the shipped file's do.
fn origin(rel: &str) -> String {
    file(rel).display().to_string()
}

fn role() -> Role {
    Role::load(&file("roles/bilateral.toml")).unwrap()
}

#[test]
fn the_bilateral_files_load_and_build_regular_plans() {
    let role = role();
    assert_eq!(role.motors(), 6);
    assert_eq!(role.machine.robot_names(), "M, S");
    let plant = PlantParams::load(&file("plants/bilateral.toml")).unwrap();
    assert_eq!(plant.machine.robot_names(), "M, S");
    let mut scenario = Scenario::load(&file("scenarios/bilateral.toml")).unwrap();
    scenario.check_against(&role).unwrap();
    // the slave's wall, for the slave only
    assert_eq!(scenario.walls.len(), 1);
    assert_eq!(scenario.walls[0].1, Some(1));
    assert_eq!(
        scenario
            .step_windows()
            .iter()
            .map(|w| w.0)
            .collect::<Vec<_>>(),
        vec![1, 2]
    );
    let builder = PlanBuilder::new(role, 1e-4).unwrap();
    for step in [1, 2] {
        let plan = builder.build_nominal::<6>(step).unwrap();
        assert_eq!(plan.certificate.rank, 6, "step {step}");
        plan.validate().unwrap();
    }
}

#[test]
fn the_cooperative_jacobian_is_the_derivative_of_the_function_coordinates_and_the_force_map_its_dual()
 {
    let role = role();
    let m = &role.machine;
    let builder = PlanBuilder::new(role.clone(), 1e-4).unwrap();
    let mut theta = m.nominal_motor_angles();
    for (k, t) in theta.iter_mut().enumerate() {
        *t += 0.05 * (k as f64 + 1.0).sin();
    }
    for step in &role.steps {
        let t = m.cooperative_jacobian(&step.function_matrix, &theta);
        for k in 0..6 {
            let h = 1e-6;
            let (mut p, mut n) = (theta.clone(), theta.clone());
            p[k] += h;
            n[k] -= h;
            let (xp, xn) = (
                builder.function_coordinates(step, &p),
                builder.function_coordinates(step, &n),
            );
            for i in 0..6 {
                let fd = (xp[i] - xn[i]) / (2.0 * h);
                assert!(
                    (fd - t[(i, k)]).abs() < 1e-7,
                    "step {} row {i} motor {k}: {fd} vs {}",
                    step.id,
                    t[(i, k)]
                );
            }
        }
        // A force F_R on each tip loads the motors τ = J_Rᵀ F_R, whose reaction is −τ: the force map must give
        // back the function forces fT_a F_a (eq. 4), F_a the tips' forces on x, y, z.
        let forces = [Vector3::new(1.5, -2.0, 0.7), Vector3::new(-0.4, 0.9, 3.1)];
        let mut reaction = DVector::zeros(6);
        let mut f_a = DVector::zeros(m.coordinates());
        for (r, f) in forces.iter().enumerate() {
            let (m0, n) = m.motor_block(r);
            let jac = m.urdf().unwrap()[r].arm_jacobian(&theta[m0..m0 + n]);
            let tau = jac.transpose() * f;
            reaction.rows_mut(m0, n).copy_from(&(-tau));
            m.tip_force_on_coordinates(r, f, &theta, f_a.as_mut_slice());
        }
        let map: DMatrix<f64> = m.reaction_force_map(&step.function_matrix, &theta).unwrap();
        let got = &map * reaction;
        let want = &step.function_matrix * f_a;
        assert!(
            (&got - &want).amax() < 1e-9,
            "step {}: {got} vs {want}",
            step.id
        );
    }
}

#[test]
fn the_bilateral_run_meets_its_targets_and_beats_unilateral_control() {
    let role = role();
    let plant = PlantParams::load(&file("plants/bilateral.toml")).unwrap();
    let scenario = Scenario::load(&file("scenarios/bilateral.toml")).unwrap();
    let walls: Vec<_> = scenario
        .walls
        .iter()
        .map(|(w, _)| (w.normal.into_inner(), w.stiffness))
        .collect();
    let settings = RunSettings::default();
    let out = run::<6>(
        role.clone(),
        plant,
        &scenario,
        &settings,
        scenario.duration,
        |_| {},
    )
    .unwrap();
    let mut summary = summarise(
        &role,
        &scenario,
        &settings,
        &out,
        scenario.duration,
        ["role", "plant", "scenario"],
    );
    add_bilateral(&mut summary, &role, &scenario, &settings, &out, &walls);
    let b = summary.bilateral.as_ref().expect("a bilateral summary");
    let (bi, uni) = (&b.steps[0], &b.steps[1]);
    assert_eq!((bi.kind, uni.kind), ("bilateral", "unilateral"));
    let free = bi.free_error_rms_mm.unwrap();
    let ar = bi.action_reaction_percent.unwrap();
    let felt = bi.felt_stiffness_n_per_m.unwrap() / b.wall_stiffness_n_per_m.unwrap();
    let better = b.action_reaction_improvement.unwrap();
    assert!(free <= 1.0, "free-motion error {free} mm RMS");
    assert!(ar <= 5.0, "action–reaction {ar} % of peak");
    assert!((0.8..=1.2).contains(&felt), "felt / wall stiffness {felt}");
    assert!(better >= 5.0, "unilateral / bilateral {better}");
    // the contact really happened, in both steps
    assert!(bi.contact_s > 1.0 && uni.contact_s > 1.0, "{bi:?} {uni:?}");
    assert!(summary.claims.len() == 4 && summary.claims.iter().all(|c| c.pass));
}

/// A URDF whose chain has two joints, written once to a temporary file.
fn two_joints() -> PathBuf {
    let path = std::env::temp_dir().join(format!("fbc-two-joints-{}.urdf", std::process::id()));
    let link = |n: &str| {
        format!(
            "<link name=\"{n}\"><inertial><mass value=\"0.1\"/><inertia ixx=\"1e-4\" ixy=\"0\" ixz=\"0\" \
             iyy=\"1e-4\" iyz=\"0\" izz=\"1e-4\"/></inertial></link>"
        )
    };
    let joint = |n: &str, p: &str, c: &str| {
        format!(
            "<joint name=\"{n}\" type=\"continuous\"><parent link=\"{p}\"/><child link=\"{c}\"/>\
             <origin xyz=\"0.1 0 0\"/><axis xyz=\"0 1 0\"/></joint>"
        )
    };
    let urdf = format!(
        "<robot name=\"two\"><link name=\"base\"/>{}{}{}{}</robot>",
        link("a"),
        link("stylus"),
        joint("j1", "base", "a"),
        joint("j2", "a", "stylus"),
    );
    std::fs::write(&path, urdf).unwrap();
    path
}

#[test]
fn a_role_of_robots_from_urdf_refuses_bad_entries_in_one_line() {
    let base = text("roles/bilateral.toml");
    let at = origin("roles/bilateral.toml");
    let step1_cz =
        "{ name = \"cz\", coordinate = \"z(M) + z(S)\", law = \"GR\", kv = 30.0, priority = 6 }";
    for (edit, needle) in [
        (
            base.replacen("tip = \"stylus\"", "tip = \"stylus\"\ncolour = 1", 1),
            "colour",
        ),
        (
            base.replacen("../robots/arm3.urdf", "../robots/none.urdf", 1),
            "none.urdf",
        ),
        (
            base.replacen("tip = \"stylus\"", "tip = \"nose\"", 1),
            "nose",
        ),
        (
            base.replacen("tip = \"stylus\"", "tip = \"upper_arm\"", 1),
            "not on the chain",
        ),
        (
            base.replacen(
                "../robots/arm3.urdf",
                &two_joints().display().to_string(),
                1,
            ),
            "has 2 movable joints",
        ),
        (
            base.replacen("q0 = [0.0, -0.6, 1.4]", "q0 = [0.0, -0.6]", 1),
            "q0 has 2 angles",
        ),
        (
            base.replacen("tip = \"stylus\"", "tip = \"stylus\"\ndrive = \"belt\"", 1),
            "belt",
        ),
        (
            base.replacen("name = \"S\"", "name = \"M\"", 1),
            "a second robot",
        ),
        (
            base.replacen(step1_cz, &step1_cz.replace("z(M) + z(S)", "x(M) + x(S)"), 1),
            "dependent",
        ),
        (
            // independent over x_a, dependent through aT_r: four functions of M's three motors
            base.replacen(step1_cz, &step1_cz.replace("z(M) + z(S)", "q(M,1)"), 1)
                .replacen("\"y(M) + y(S)\"", "\"y(M)\"", 1)
                .replacen("\"x(M) + x(S)\"", "\"x(M)\"", 1)
                .replacen("\"z(M) - z(S)\"", "\"z(M)\"", 1),
            "dependent",
        ),
        (
            base.replacen("\"x(M) - x(S)\"", "\"x(M) - x(Q)\"", 1),
            "no robot \"Q\"",
        ),
        (
            base.replacen("\"x(M) - x(S)\"", "\"d(M) - x(S)\"", 1),
            "unknown variable \"d\"",
        ),
        (
            base.replacen("\"x(M) - x(S)\"", "\"q(M,4) - x(S)\"", 1),
            "must be 1, 2 or 3",
        ),
        (
            base.replacen("variable = \"q(M,3)\"", "variable = \"q(Q,3)\"", 1),
            "no robot \"Q\"",
        ),
        (
            base.replacen("variable = \"q(M,3)\"", "variable = \"d(M)\"", 1),
            "unknown variable",
        ),
        (
            "[robot]\nurdf = \"x\"\n[[step]]\nstep = 1\nfunctions = []\n".into(),
            "[robot]: unknown field `urdf`",
        ),
        (
            "robot = 3\n[[step]]\nstep = 1\nfunctions = []\n".into(),
            "`robot` is a integer",
        ),
        (
            "robot = []\n[[step]]\nstep = 1\nfunctions = []\n".into(),
            "empty list",
        ),
    ] {
        let e = Role::from_toml(&edit, &at).expect_err(needle).to_string();
        assert!(
            e.contains(needle) && e.starts_with(&at) && !e.contains('\n'),
            "{needle}: {e}"
        );
    }
}

#[test]
fn a_plant_of_robots_from_urdf_refuses_bad_entries_in_one_line() {
    let wall = "\n[[wall]]\npoint = [0.3344, 0.8, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nrobot = \"S\" \nstiffness = \
                2000.0\ndamping = 2.0\n";
    let base = text("plants/bilateral.toml") + wall;
    let at = origin("plants/bilateral.toml");
    let p = PlantParams::from_toml(&base, &at).unwrap();
    assert_eq!((p.walls.len(), p.walls[0].1), (1, Some(1)));
    for (edit, needle) in [
        (
            base.replacen("robot = \"S\" ", "robot = \"Q\" ", 1),
            "no such robot",
        ),
        (
            base.replacen("normal = [-1.0, 0.0, 0.0]", "normal = [0.0, 0.0, 0.0]", 1),
            "[[wall]] number 1",
        ),
        (
            base.replacen("stiffness = 2000.0", "stiffness = 0.0", 1),
            "[[wall]] number 1",
        ),
        (
            base.replacen("damping = 2.0", "damping = 2.0\nfriction = 1.0", 1),
            "friction",
        ),
        (
            base.replacen(
                "tip = \"stylus\"",
                "tip = \"stylus\"\ndrive = \"twin\"\ngear_ratio = 20.0",
                1,
            ),
            "direct drives",
        ),
        (
            base.replacen("../robots/arm3.urdf", "../plants/bilateral.toml", 1),
            "robot `M`",
        ),
    ] {
        let e = PlantParams::from_toml(&edit, &at)
            .expect_err(needle)
            .to_string();
        assert!(
            e.contains(needle) && e.starts_with(&at) && !e.contains('\n'),
            "{needle}: {e}"
        );
    }
    // walls are for robots from URDF
    let paper = format!(
        "{}\n[[wall]]\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\nstiffness = 100.0\n",
        hal_sim::params::DEFAULT_PLANT_TOML
    );
    let e = PlantParams::from_toml(&paper, "p.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("walls are for robots from URDF"), "{e}");
}

#[test]
fn a_scenario_for_robots_from_urdf_refuses_what_they_cannot_do() {
    let base = text("scenarios/bilateral.toml");
    let role = role();
    // refused on its own
    for (edit, needle) in [
        (
            base.replacen("[0.8, 0.0, 0.03, 0.01]", "[0.4, 0.0, 0.03, 0.01]", 1),
            "hand[0].path[1]",
        ),
        (
            base.replacen("[0.8, 0.0, 0.03, 0.01]", "[0.8, 2.0, 0.03, 0.01]", 1),
            "at most 1 m",
        ),
        (
            base.replacen("stiffness = 300.0", "stiffness = -300.0", 1),
            "hand[0].stiffness",
        ),
        (
            base.replacen("damping = 10.0", "damping = 10.0\ngrip = 1", 1),
            "grip",
        ),
    ] {
        let e = Scenario::from_toml(&edit, "s.toml")
            .expect_err(needle)
            .to_string();
        assert!(e.contains(needle) && !e.contains('\n'), "{needle}: {e}");
    }
    // refused against the role
    for (edit, needle) in [
        (
            base.replacen("robot = \"M\"", "robot = \"Q\"", 1),
            "no robot \"Q\"",
        ),
        (
            format!("{base}\n[[insert]]\nt = 1.0\nrelease_s = 0.5\n"),
            "[[insert]]",
        ),
        (
            format!(
                "{base}\n[[push]]\nrobot = \"Q\"\nstart = 1.0\nduration = 1.0\npeak = 1.0\ndirection = [1.0, 0.0, 0.0]\n"
            ),
            "push[0].arm = \"Q\"",
        ),
    ] {
        let mut s = Scenario::from_toml(&edit, "s.toml").unwrap();
        let e = s.check_against(&role).expect_err(needle).to_string();
        assert!(e.contains(needle) && !e.contains('\n'), "{needle}: {e}");
    }
    // a hand on the paper's arms
    let mut s = Scenario::from_toml(
        &base.replacen("robot = \"M\"", "robot = \"A\"", 1),
        "s.toml",
    )
    .unwrap();
    let e = s.check_against(&Role::paper()).unwrap_err().to_string();
    assert!(e.contains("[[hand]]"), "{e}");
}

#[test]
fn a_role_and_a_plant_of_different_machines_do_not_run() {
    let scenario = Scenario::load(&file("scenarios/bilateral.toml")).unwrap();
    let e = run::<6>(
        role(),
        PlantParams::paper(),
        &scenario,
        &RunSettings::default(),
        0.01,
        |_| {},
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Machine { .. }), "{e}");
    assert!(e.to_string().contains("robots M, S from URDF"), "{e}");
}

/// The same exception handling on robots from URDF: the operator's hand pulls the master out toward its stretched
/// singularity, the elbow limits engage (the slave's elbow follows the master's), each displaces a task function
/// at rank 6, holds its elbow off the bound, and gives the function back when the hand lets go.
#[test]
fn the_elbow_limits_take_a_function_s_place_on_the_urdf_arms_and_give_it_back() {
    let role = role();
    let plant = PlantParams::load(&file("plants/bilateral.toml")).unwrap();
    let scenario = Scenario::from_toml(
        "duration = 4.0\nsettle = 0.3\n[[hand]]\nrobot = \"M\"\nstiffness = 300.0\ndamping = 10.0\n\
         path = [[0.5, 0.0, 0.0, 0.0], [1.5, 0.12, 0.0, 0.0], [2.5, 0.12, 0.0, 0.0], [3.5, 0.0, 0.0, 0.0]]\n",
        "stretch.toml",
    )
    .unwrap();
    let out = run::<6>(
        role.clone(),
        plant,
        &scenario,
        &RunSettings::default(),
        scenario.duration,
        |_| {},
    )
    .unwrap();
    use supervisor::exceptions::EventKind;
    let substituted: Vec<_> = out
        .exceptions
        .iter()
        .filter(|e| e.kind == EventKind::Substituted)
        .collect();
    let released = out
        .exceptions
        .iter()
        .filter(|e| e.kind == EventKind::Released)
        .count();
    assert!(!substituted.is_empty(), "{:?}", out.exceptions);
    assert!(
        substituted.iter().all(|e| e.rank_after == 6),
        "{substituted:?}"
    );
    assert_eq!(released, substituted.len(), "{:?}", out.exceptions);
    // the elbows stay bent: at most the hysteresis past the bound, however hard the hand pulls
    let (elbow_m, elbow_s) = (
        role.limit("elbow-M").unwrap().0,
        role.limit("elbow-S").unwrap().0,
    );
    let lowest = out
        .records
        .iter()
        .map(|r| r.limits[elbow_m].min(r.limits[elbow_s]))
        .fold(f64::INFINITY, f64::min);
    assert!(lowest > 0.25, "an elbow reached {lowest} rad (bound 0.3)");
}
