//! `[[robot]]` entries (docs/robots.md): a URDF robot placed in the world, its drive and its motors; and every
//! bad entry refused in one line naming the file and the robot.

use fbc_model::config::{UrdfRobotSection, load_urdf_robots};
use fbc_model::urdf::{Drive, UrdfRobot};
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

fn load(text: &str) -> Result<Vec<UrdfRobot>, String> {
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

fn pair() -> Vec<UrdfRobot> {
    load(
        r#"
        [[robot]]
        name = "M"
        urdf = "robots/arm3.urdf"
        base = [0.0, 0.1, 0.0]
        yaw = 0.3
        tip = "stylus"

        [[robot]]
        name = "S"
        urdf = "robots/arm3.urdf"
        tip = "stylus"
        drive = "twin"
        gear_ratio = 20.0
        "#,
    )
    .unwrap()
}

/// aT_r is ∂x_a/∂θ, for either drive; the motors' gravity is ∂(potential energy)/∂θ (virtual work: a torque
/// that holds the robot does so through whichever drive); joint and motor angles convert both ways.
#[test]
fn the_arm_block_is_the_derivative_of_the_arm_coordinates() {
    let g = Vector3::new(0.0, 0.0, -9.81);
    for r in pair() {
        let n = r.motors();
        let q = [0.2, 0.5, 1.1];
        let mut theta = r.motor_angles(&q);
        assert!((r.joint_angles(&theta) - DVector::from_column_slice(&q)).norm() < 1e-15);
        // the sums off zero too (they do not move the tip)
        if n == 6 {
            theta[0] += 3.0;
            theta[1] += 3.0;
        }
        let x = r.arm_coordinates(&theta);
        assert_eq!(x.len(), n, "{}: as many arm coordinates as motors", r.name);
        let t = r.arm_jacobian(&theta);
        assert_eq!(t.shape(), (n, n));
        let gm = r.motor_gravity(&theta, &g);
        let pe = |th: &[f64]| r.chain.potential_energy(&r.joint_angles(th), &g);
        let h = 1e-6;
        for j in 0..n {
            let (mut a, mut b) = (theta.clone(), theta.clone());
            a[j] += h;
            b[j] -= h;
            let (xa, xb) = (r.arm_coordinates(&a), r.arm_coordinates(&b));
            for i in 0..n {
                let fd = (xa[i] - xb[i]) / (2.0 * h);
                assert!(
                    (fd - t[(i, j)]).abs() < 1e-8,
                    "{}: aT_r[{i},{j}] {} against {fd}",
                    r.name,
                    t[(i, j)]
                );
            }
            let fd = (pe(&a) - pe(&b)) / (2.0 * h);
            assert!(
                (fd - gm[j]).abs() < 1e-8,
                "{}: motor {j} gravity {} against {fd}",
                r.name,
                gm[j]
            );
        }
        assert!(
            t.clone().try_inverse().is_some(),
            "{}: regular at this pose",
            r.name
        );
    }
}

#[test]
fn a_chain_without_three_joints_is_refused() {
    let dir = std::env::temp_dir().join(format!("fbc-urdf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let two = std::fs::read_to_string(root().join("robots/arm3.urdf"))
        .unwrap()
        .replace(
            "type=\"revolute\">\n    <parent link=\"base\"",
            "type=\"fixed\">\n    <parent link=\"base\"",
        );
    std::fs::write(dir.join("arm2.urdf"), two).unwrap();
    let f: File =
        toml::from_str("[[robot]]\nname = \"M\"\nurdf = \"arm2.urdf\"\ntip = \"stylus\"").unwrap();
    let e = load_urdf_robots(&f.robot, &dir, "roles/x.toml")
        .unwrap_err()
        .to_string();
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        e.contains("robot `M`: arm2.urdf has 2 movable joints from `base` to `stylus`")
            && e.contains("take 3"),
        "{e}"
    );
}
