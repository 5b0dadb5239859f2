//! `[[robot]]` entries (docs/robots.md): a URDF robot placed in the world, its drive and its motors; and every
//! bad entry refused in one line naming the file and the robot.

use fbc_model::config::{Drive, UrdfRobotSection, load_urdf_robots};
use nalgebra::{DVector, Vector3};
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    robot: Vec<UrdfRobotSection>,
}

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn load(text: &str) -> Result<Vec<fbc_model::config::UrdfRobot>, String> {
    let f: File = toml::from_str(text).map_err(|e| e.message().to_string())?;
    load_urdf_robots(&f.robot, root(), "roles/x.toml").map_err(|e| e.to_string())
}

#[test]
fn two_arms_placed_facing_each_other() {
    let robots = load(
        r#"
        [[robot]]
        name = "M"
        urdf = "robots/arm3.urdf"
        tip = "stylus"

        [[robot]]
        name = "S"
        urdf = "robots/arm3.urdf"
        base = [0.6, 0.0, 0.0]
        yaw = 3.141592653589793
        tip = "stylus"
        drive = "twin"
        gear_ratio = 20.0
        "#,
    )
    .unwrap();
    assert_eq!(robots.len(), 2);
    assert_eq!((robots[0].drive, robots[0].motors()), (Drive::Direct, 3));
    assert_eq!(robots[1].drive, Drive::Twin { gear_ratio: 20.0 });
    assert_eq!(robots[1].motors(), 6);
    // at q = 0 both reach 0.4 m along their own x: M's tip at x = 0.4, S's (turned round, 0.6 m away) at 0.2
    let q = DVector::zeros(3);
    let m = robots[0].chain.tip_position(&q);
    let s = robots[1].chain.tip_position(&q);
    assert!((m - Vector3::new(0.4, 0.0, 0.06)).norm() < 1e-12, "{m}");
    assert!((s - Vector3::new(0.2, 0.0, 0.06)).norm() < 1e-12, "{s}");
}

#[test]
fn bad_entries_are_refused_in_one_line() {
    let entry = |extra: &str| {
        format!("[[robot]]\nname = \"M\"\nurdf = \"robots/arm3.urdf\"\ntip = \"stylus\"\n{extra}")
    };
    for (text, want) in [
        (entry("colour = \"red\""), "unknown field `colour`"),
        (entry("drive = \"belt\""), "unknown variant `belt`"),
        (
            entry("drive = \"twin\""),
            "robot `M`: drive = \"twin\" needs its gear_ratio",
        ),
        (
            entry("drive = \"twin\"\ngear_ratio = -5.0"),
            "gear_ratio = -5: must be a positive number",
        ),
        (
            entry("gear_ratio = 50.0"),
            "gear_ratio = 50 is for drive = \"twin\"",
        ),
        (
            entry("base = [0.0, nan, 0.0]"),
            "base = [0.0, NaN, 0.0], yaw = 0: must be finite",
        ),
        (entry("base = [0.0, 0.0]"), "expected an array of length 3"),
        (
            "[[robot]]\nname = \"2nd\"\nurdf = \"robots/arm3.urdf\"\ntip = \"stylus\"".into(),
            "robot `2nd`: a name is a letter",
        ),
        (
            "[[robot]]\nname = \"M\"\nurdf = \"robots/arm3.urdf\"\ntip = \"hand\"".into(),
            "roles/x.toml: robot `M`: ",
        ),
        (
            "[[robot]]\nname = \"M\"\nurdf = \"robots/arm9.urdf\"\ntip = \"stylus\"".into(),
            "robots/arm9.urdf: cannot read",
        ),
        (
            format!("{}\n{}", entry(""), entry("")),
            "robot `M`: a second robot with this name",
        ),
    ] {
        let e = load(&text).unwrap_err();
        assert!(e.contains(want), "{text}\n→ {e}");
        assert!(!e.contains('\n'), "one line: {e}");
    }
    // the URDF's own message names the URDF and what is wrong there
    let e =
        load("[[robot]]\nname = \"M\"\nurdf = \"robots/arm3.urdf\"\ntip = \"hand\"").unwrap_err();
    assert!(
        e.contains("robots/arm3.urdf: there is no link `hand`"),
        "{e}"
    );
}
