//! Plant and scenario files: unknown keys and impossible values refused with a message that names them.

use fbc_tools::scenario::{DEFAULT_SCENARIO_TOML, Scenario};
use hal_sim::params::{DEFAULT_PLANT_TOML, PlantParams};
use supervisor::role::Role;

#[test]
fn shipped_files_load() {
    PlantParams::paper();
    let mut s = Scenario::paper();
    s.check_against(&Role::paper()).unwrap();
    assert_eq!(
        s.step_windows().iter().map(|w| w.0).collect::<Vec<_>>(),
        vec![1, 2, 3, 4]
    );
    PlantParams::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../plants/mismatch-30.toml"
    )))
    .unwrap();
}

#[test]
fn bad_plant_files_refused_naming_the_problem() {
    for (text, needle) in [
        (
            DEFAULT_PLANT_TOML.replacen("[motors]", "[motors]\nbacklash = 1.0", 1),
            "backlash",
        ),
        (
            DEFAULT_PLANT_TOML.replacen("inertia = 2e-5 ", "inertia = -2e-5 ", 1),
            "motors.inertia",
        ),
        (
            DEFAULT_PLANT_TOML.replacen("friction = 0.8 ", "friction = nan ", 1),
            "object.friction",
        ),
        (
            DEFAULT_PLANT_TOML.replacen("substeps = 5 ", "substeps = 0 ", 1),
            "integrator.substeps",
        ),
        (
            DEFAULT_PLANT_TOML.replacen("mass = 0.2 ", "mass = \"heavy\" ", 1),
            "invalid type",
        ),
    ] {
        let e = PlantParams::from_toml(&text, "p.toml")
            .expect_err(needle)
            .to_string();
        assert!(
            e.contains(needle) && e.starts_with("p.toml") && !e.contains('\n'),
            "{needle}: {e}"
        );
    }
}

#[test]
fn bad_scenarios_refused_naming_the_problem() {
    let role = Role::paper();
    for (text, needle) in [
        (
            DEFAULT_SCENARIO_TOML.replacen("duration = 13.0", "duration = 13.0\nspeed = 2", 1),
            "speed",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen("start = 1.1", "start = 99.0", 1),
            "push[0].start = 99",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen("peak = 2.0", "peak = -2.0", 1),
            "push[0].peak",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen(
                "direction = [0.8, 0.4, 0.45]",
                "direction = [0.0, 0.0, 0.0]",
                1,
            ),
            "push[0].direction",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen("arm = \"A\"", "arm = \"1a\"", 1),
            "push[0].arm",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen("release_s = 0.5", "release_s = inf", 1),
            "insert[0].release_s",
        ),
    ] {
        let e = Scenario::from_toml(&text, "s.toml")
            .expect_err(needle)
            .to_string();
        assert!(e.contains(needle) && !e.contains('\n'), "{needle}: {e}");
    }
    // valid on its own, impossible for this role and robot
    for (text, needle) in [
        (
            DEFAULT_SCENARIO_TOML.replacen("step = 2", "step = 9", 1),
            "step[0].step = 9: role \"paper\" has no step 9",
        ),
        (
            DEFAULT_SCENARIO_TOML.replacen("arm = \"A\"", "arm = \"D\"", 1),
            "the robot has 3 arms",
        ),
        (
            // a lower-case name could be a URDF robot's; the paper's arms are A, B, C
            DEFAULT_SCENARIO_TOML.replacen("arm = \"A\"", "arm = \"a\"", 1),
            "the robot has 3 arms",
        ),
    ] {
        let mut s = Scenario::from_toml(&text, "s.toml").unwrap();
        let e = s.check_against(&role).expect_err(needle).to_string();
        assert!(e.contains(needle), "{needle}: {e}");
    }
}
