//! Serial chains from URDF (docs/robots.md): `robots/arm3.urdf` against its closed-form kinematics; the tip
//! Jacobian, the gravity torques and the Coriolis terms against finite differences of the kinematics and the
//! energies; the energy of a free motion; and every bad file refused in one line.

use fbc_model::urdf::{JointKind, SerialChain, UrdfError};
use nalgebra::{DVector, Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;

const ARM3: &str = include_str!("../../../robots/arm3.urdf");
const G: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

fn arm3() -> SerialChain {
    SerialChain::from_urdf(ARM3, "robots/arm3.urdf", "stylus").unwrap()
}

/// A chain with every kind of joint fbc takes, off-axis inertials and a rotated, offset base: yaw, a pitch about
/// a tilted axis, a slide, a fixed elbow offset, a roll, a fixed tool.
fn mixed() -> SerialChain {
    let text = r#"<robot name="mixed">
      <link name="world"/>
      <link name="a"><inertial><origin xyz="0.01 0.02 0.05" rpy="0.1 0.2 0.3"/><mass value="0.7"/>
        <inertia ixx="3e-3" ixy="1e-4" ixz="-2e-4" iyy="2.5e-3" iyz="5e-5" izz="2e-3"/></inertial></link>
      <link name="b"><inertial><origin xyz="0.12 -0.01 0.0" rpy="0 0.4 0"/><mass value="0.4"/>
        <inertia ixx="2e-4" ixy="0" ixz="0" iyy="1.2e-3" iyz="0" izz="1.1e-3"/></inertial></link>
      <link name="c"><inertial><origin xyz="0.05 0 0.01" rpy="0 0 0"/><mass value="0.3"/>
        <inertia ixx="1e-4" ixy="0" ixz="0" iyy="3e-4" iyz="0" izz="3e-4"/></inertial></link>
      <link name="bracket"><inertial><origin xyz="0 0.02 0" rpy="0 0 0"/><mass value="0.05"/>
        <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
      <link name="d"><inertial><origin xyz="0.03 0 0" rpy="0 0 0"/><mass value="0.2"/>
        <inertia ixx="5e-5" ixy="0" ixz="0" iyy="8e-5" iyz="0" izz="8e-5"/></inertial></link>
      <link name="tool"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/>
        <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>
      <link name="camera"><inertial><origin xyz="0 0 0.02" rpy="0 0 0"/><mass value="0.08"/>
        <inertia ixx="2e-6" ixy="0" ixz="0" iyy="2e-6" iyz="0" izz="2e-6"/></inertial></link>
      <joint name="j1" type="continuous"><parent link="world"/><child link="a"/>
        <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/></joint>
      <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0 0.03 0.1" rpy="0.2 0 0"/><axis xyz="0 1 0.3"/>
        <limit lower="-2" upper="2" effort="5" velocity="3"/></joint>
      <joint name="j3" type="prismatic"><parent link="b"/><child link="c"/>
        <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
        <limit lower="-0.05" upper="0.1" effort="20" velocity="0.5"/></joint>
      <joint name="offset" type="fixed"><parent link="c"/><child link="bracket"/>
        <origin xyz="0.1 0 0.02" rpy="0 -0.5 0"/></joint>
      <joint name="j4" type="revolute"><parent link="bracket"/><child link="d"/>
        <origin xyz="0.02 0 0" rpy="0 0 0.3"/><axis xyz="1 0 0"/>
        <limit lower="-3" upper="3" effort="1" velocity="5"/></joint>
      <joint name="tool_mount" type="fixed"><parent link="d"/><child link="tool"/>
        <origin xyz="0.08 0.01 0" rpy="0 0 0"/></joint>
      <joint name="camera_mount" type="fixed"><parent link="b"/><child link="camera"/>
        <origin xyz="0.05 0 0.04" rpy="0 0 0"/></joint>
    </robot>"#;
    let mut c = SerialChain::from_urdf(text, "mixed.urdf", "tool").unwrap();
    c.base = Isometry3::from_parts(
        Translation3::new(0.3, -0.2, 0.05),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
    );
    c
}

/// Deterministic poses, speeds and accelerations (a small LCG; no test depends on a crate's generator).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn vector(&mut self, n: usize, scale: f64) -> DVector<f64> {
        DVector::from_fn(n, |_, _| scale * self.next())
    }
}

#[test]
fn arm3_is_three_revolute_joints_and_its_tip_is_the_closed_form() {
    let c = arm3();
    assert_eq!(c.name, "arm3");
    assert_eq!((c.root.as_str(), c.tip.as_str()), ("base", "stylus"));
    let names: Vec<&str> = c.joints().iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["yaw", "shoulder", "elbow"]);
    assert!(c.joints().iter().all(|j| j.kind == JointKind::Revolute));
    // the stylus rides on the forearm's joint: its 0.05 kg is lumped into the elbow's body
    let masses: Vec<f64> = c.bodies().iter().map(|b| b.mass).collect();
    assert_eq!(masses, [0.3, 0.15, 0.1 + 0.05]);
    assert!((c.bodies()[2].com.x - (0.1 * 0.1 + 0.05 * 0.2) / 0.15).abs() < 1e-15);
    let mut rng = Lcg(1);
    for _ in 0..50 {
        let q = rng.vector(3, 2.0);
        let (q1, q2, q3) = (q[0], q[1], q[2]);
        // positive pitch about +y turns x toward −z
        let reach = 0.2 * q2.cos() + 0.2 * (q2 + q3).cos();
        let want = Vector3::new(
            reach * q1.cos(),
            reach * q1.sin(),
            0.06 - 0.2 * q2.sin() - 0.2 * (q2 + q3).sin(),
        );
        assert!((c.tip_position(&q) - want).norm() < 1e-14, "{q}");
    }
}

#[test]
fn the_tip_jacobian_is_the_derivative_of_the_tip_position() {
    for c in [arm3(), mixed()] {
        let mut rng = Lcg(2);
        let n = c.dof();
        for _ in 0..20 {
            let q = rng.vector(n, 1.0);
            let jac = c.tip_jacobian(&q);
            let h = 1e-6;
            for k in 0..n {
                let mut a = q.clone();
                let mut b = q.clone();
                a[k] += h;
                b[k] -= h;
                let fd = (c.tip_position(&a) - c.tip_position(&b)) / (2.0 * h);
                let err = (fd - jac.column(k)).norm();
                assert!(err < 1e-8, "{}: column {k} off by {err:e}", c.name);
            }
        }
    }
}

#[test]
fn the_gravity_torques_are_the_gradient_of_the_potential_energy() {
    for c in [arm3(), mixed()] {
        let mut rng = Lcg(3);
        let n = c.dof();
        for _ in 0..20 {
            let q = rng.vector(n, 1.5);
            let g = c.gravity_torques(&q, &G);
            let h = 1e-6;
            for k in 0..n {
                let mut a = q.clone();
                let mut b = q.clone();
                a[k] += h;
                b[k] -= h;
                let fd = (c.potential_energy(&a, &G) - c.potential_energy(&b, &G)) / (2.0 * h);
                assert!(
                    (fd - g[k]).abs() < 1e-7,
                    "{}: joint {k}: {fd} against {}",
                    c.name,
                    g[k]
                );
            }
        }
    }
}

/// The Lagrangian's velocity terms: C(q, q̇) q̇ = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q, with Ṁ and the gradient by central
/// differences of M(q); and M q̈ is what the dynamics give for q̈ alone.
#[test]
fn the_velocity_and_inertia_terms_are_the_lagrangians() {
    for c in [arm3(), mixed()] {
        let mut rng = Lcg(4);
        let n = c.dof();
        let zero = DVector::zeros(n);
        let none = Vector3::zeros();
        for _ in 0..20 {
            let q = rng.vector(n, 1.5);
            let qd = rng.vector(n, 3.0);
            let qdd = rng.vector(n, 10.0);
            let m = c.mass_matrix(&q);
            assert!(
                m.clone().cholesky().is_some(),
                "{}: M(q) positive definite",
                c.name
            );
            let iq = c.inverse_dynamics(&q, &zero, &qdd, &none);
            assert!((iq - &m * &qdd).norm() < 1e-12, "{}", c.name);
            let h = 1e-6;
            let mdot =
                (c.mass_matrix(&(&q + &qd * h)) - c.mass_matrix(&(&q - &qd * h))) / (2.0 * h);
            let mut grad = DVector::zeros(n);
            for k in 0..n {
                let mut a = q.clone();
                let mut b = q.clone();
                a[k] += h;
                b[k] -= h;
                grad[k] = (c.kinetic_energy(&a, &qd) - c.kinetic_energy(&b, &qd)) / (2.0 * h);
            }
            let want = &mdot * &qd - grad;
            let got = c.inverse_dynamics(&q, &qd, &zero, &none);
            let err = (&got - &want).norm() / want.norm().max(1e-9);
            assert!(
                err < 1e-6,
                "{}: C q̇ off by {err:e} (relative): {got} against {want}",
                c.name
            );
        }
    }
}

/// With no torque the chain falls and swings; its kinetic plus potential energy stays what it was (RK4 at 0.1 ms,
/// 0.5 s of motion).
#[test]
fn a_free_motion_keeps_its_energy() {
    for c in [arm3(), mixed()] {
        let n = c.dof();
        let accel = |q: &DVector<f64>, qd: &DVector<f64>| {
            let bias = c.inverse_dynamics(q, qd, &DVector::zeros(n), &G);
            c.mass_matrix(q).cholesky().unwrap().solve(&(-bias))
        };
        let mut rng = Lcg(5);
        let mut q = rng.vector(n, 0.5);
        let mut qd = rng.vector(n, 1.0);
        let energy = |q: &DVector<f64>, qd: &DVector<f64>| {
            c.kinetic_energy(q, qd) + c.potential_energy(q, &G)
        };
        let e0 = energy(&q, &qd);
        let dt = 1e-4;
        let mut swing = 0.0f64;
        for _ in 0..5000 {
            let k1v = accel(&q, &qd);
            let k1x = qd.clone();
            let k2v = accel(&(&q + &k1x * (dt / 2.0)), &(&qd + &k1v * (dt / 2.0)));
            let k2x = &qd + &k1v * (dt / 2.0);
            let k3v = accel(&(&q + &k2x * (dt / 2.0)), &(&qd + &k2v * (dt / 2.0)));
            let k3x = &qd + &k2v * (dt / 2.0);
            let k4v = accel(&(&q + &k3x * dt), &(&qd + &k3v * dt));
            let k4x = &qd + &k3v * dt;
            q += (k1x + &k2x * 2.0 + &k3x * 2.0 + k4x) * (dt / 6.0);
            qd += (k1v + &k2v * 2.0 + &k3v * 2.0 + k4v) * (dt / 6.0);
            swing = swing.max(c.kinetic_energy(&q, &qd));
        }
        let drift = (energy(&q, &qd) - e0).abs();
        assert!(
            swing > 0.05,
            "{}: the chain moved ({swing} J of kinetic energy)",
            c.name
        );
        assert!(
            drift < 1e-8 * swing,
            "{}: energy drifted {drift:e} J of {swing} J",
            c.name
        );
    }
}

fn refused(text: &str, tip: &str) -> String {
    let e: UrdfError = SerialChain::from_urdf(text, "bad.urdf", tip).unwrap_err();
    let m = e.to_string();
    assert!(m.starts_with("bad.urdf: "), "{m}");
    assert!(!m.contains('\n'), "one line: {m}");
    m
}

#[test]
fn bad_urdf_is_refused_in_one_line_naming_the_file() {
    assert!(refused("<robot name=\"x\"><link name=\"a\">", "a").contains("not a URDF robot"));
    assert!(refused("not xml at all", "a").contains("not a URDF robot"));
    let m = refused(ARM3, "hand");
    assert!(m.contains("no link `hand`") && m.contains("stylus"), "{m}");
    // arm3 with one thing broken: (what is replaced, by what, the tip asked for, what the message says)
    for (from, to, tip, want) in [
        (
            "type=\"revolute\">\n    <parent link=\"upper_arm\"",
            "type=\"floating\">\n    <parent link=\"upper_arm\"",
            "stylus",
            "joint `elbow` is floating",
        ),
        (
            "<mass value=\"0.15\"/>",
            "<mass value=\"-0.15\"/>",
            "stylus",
            "link `upper_arm`: mass -0.15 is negative",
        ),
        (
            "<mass value=\"0.15\"/>",
            "<mass value=\"NaN\"/>",
            "stylus",
            "link `upper_arm`: mass is NaN, not a finite number",
        ),
        (
            "iyy=\"5.1e-4\" iyz=\"0\" izz=\"5.1e-4\"",
            "iyy=\"5.1e-4\" iyz=\"0\" izz=\"5.1e-3\"",
            "stylus",
            "triangle inequality",
        ),
        (
            "<axis xyz=\"0 1 0\"/>\n    <limit lower=\"0.2\"",
            "<axis xyz=\"0 0 0\"/>\n    <limit lower=\"0.2\"",
            "stylus",
            "joint `elbow`: its axis is zero",
        ),
        // the chain's tip above the elbow: the elbow moves a link off the chain
        (
            "",
            "",
            "upper_arm",
            "joint `elbow` moves link `forearm`, which is not on the chain",
        ),
        (
            "<child link=\"stylus\"/>",
            "<child link=\"upper_arm\"/>",
            "stylus",
            "child of two joints",
        ),
        (
            "<parent link=\"forearm\"/>",
            "<parent link=\"wrist\"/>",
            "stylus",
            "joint `stylus_mount` names link `wrist`, which does not exist",
        ),
    ] {
        let text = if from.is_empty() {
            ARM3.to_string()
        } else {
            ARM3.replace(from, to)
        };
        assert!(
            from.is_empty() || text != ARM3,
            "the test's edit applies: {from}"
        );
        let m = refused(&text, tip);
        assert!(m.contains(want), "{m}");
    }
    let m = refused(
        r#"<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/>
           <child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#,
        "b",
    );
    assert!(m.contains("joint `j`: it moves no mass or inertia"), "{m}");
    let e = SerialChain::load(Path::new("robots/none.urdf"), "x")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("robots/none.urdf: cannot read"), "{e}");
}

mod mangled {
    //! A URDF mangled at random never panics the loader: it loads (a chain whose M(q) is positive definite), or it
    //! is refused in one line naming the file. In one run of the 400 cases, 56 loaded and 344 were refused.
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]
        #[test]
        fn a_mangled_urdf_loads_or_is_refused_in_one_line(
            cuts in proptest::collection::vec((0usize..4000, 0usize..40, 0u8..6), 1..4),
        ) {
            let mut text = ARM3.as_bytes().to_vec();
            for (at, len, how) in cuts {
                let at = at % text.len();
                let end = (at + len).min(text.len());
                match how {
                    // delete a run
                    0 => { text.drain(at..end); }
                    // a digit, a minus, a letter or a quote in place of a run
                    1 => { text.splice(at..end, *b"7"); }
                    2 => { text.splice(at..end, *b"-"); }
                    3 => { text.splice(at..end, *b"e"); }
                    4 => { text.splice(at..end, *b"\""); }
                    // the run twice
                    _ => { let run: Vec<u8> = text[at..end].to_vec(); text.splice(at..at, run); }
                }
            }
            let text = String::from_utf8(text).expect("arm3.urdf is ASCII, and so is every edit");
            match SerialChain::from_urdf(&text, "bad.urdf", "stylus") {
                Ok(c) => {
                    let q = DVector::zeros(c.dof());
                    prop_assert!(c.mass_matrix(&q).cholesky().is_some());
                }
                Err(e) => {
                    let m = e.to_string();
                    prop_assert!(m.starts_with("bad.urdf: ") && !m.contains('\n'), "{}", m);
                }
            }
        }
    }
}
