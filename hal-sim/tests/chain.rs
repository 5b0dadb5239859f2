//! A URDF chain as a plant (docs/robots.md): `robots/arm3.urdf` with its motors, against the model's energy; held
//! still by its own gravity torques; pressed into a wall, where it comes to rest at the depth the wall's stiffness gives;
//! bouncing on a damped wall, losing energy and never gaining it; and bad walls and motors refused.

use fbc_model::urdf::SerialChain;
use hal_sim::chain::{ChainPlant, Wall, WallSection};
use hal_sim::params::MotorParams;
use nalgebra::{DVector, Vector3};

const ARM3: &str = include_str!("../../robots/arm3.urdf");
const G: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);
const DT: f64 = 1e-4;
const Q0: [f64; 3] = [0.3, 0.4, 1.2];

fn arm3() -> SerialChain {
    SerialChain::from_urdf(ARM3, "robots/arm3.urdf", "stylus").unwrap()
}

/// Direct-drive motors: a 2e-5 kg·m² rotor, friction as given.
fn motors(coulomb: f64, viscous: f64) -> Vec<MotorParams> {
    vec![
        MotorParams {
            inertia: 2e-5,
            coulomb,
            stribeck: coulomb,
            viscous,
            tau_max: 2.0,
            ..MotorParams::default()
        };
        3
    ]
}

#[test]
fn without_friction_the_plant_keeps_the_models_energy() {
    let mut p = ChainPlant::new(arm3(), motors(0.0, 0.0), G, vec![], &Q0, 4).unwrap();
    p.set_state(&Q0, &[1.0, -2.0, 3.0]);
    let e0 = p.energy();
    let mut swing = 0.0f64;
    for _ in 0..5000 {
        p.step(&[0.0; 3], DT);
        swing = swing.max((p.energy() - p.chain().potential_energy(p.q(), &G)).abs());
    }
    let drift = (p.energy() - e0).abs();
    assert!(swing > 0.01, "it moved: {swing} J");
    assert!(
        drift < 1e-9 * swing,
        "energy drifted {drift:e} J of {swing} J"
    );
}

#[test]
fn its_own_gravity_torques_hold_it_still() {
    let chain = arm3();
    let hold = chain.gravity_torques(&DVector::from_column_slice(&Q0), &G);
    assert!(hold.norm() > 0.1, "gravity loads the joints: {hold}");
    let mut p = ChainPlant::new(chain, motors(2e-3, 1e-4), G, vec![], &Q0, 4).unwrap();
    for _ in 0..10_000 {
        p.step(hold.as_slice(), DT);
    }
    let moved = (p.q() - DVector::from_column_slice(&Q0)).norm();
    assert!(moved < 1e-9, "moved {moved} rad in 1 s");
    // and without them it falls
    let mut f = ChainPlant::new(arm3(), motors(2e-3, 1e-4), G, vec![], &Q0, 4).unwrap();
    for _ in 0..1000 {
        f.step(&[0.0; 3], DT);
    }
    assert!((f.q() - DVector::from_column_slice(&Q0)).norm() > 1e-2);
}

/// Gravity off, the joints damped: torques J_tipᵀ F push the tip with F = 5 N into a wall of 2000 N/m in front of
/// it; the tip settles 2.5 mm deep and the wall pushes back with 5 N.
#[test]
fn pressed_into_a_wall_it_settles_at_the_depth_the_stiffness_gives() {
    let chain = arm3();
    let q0 = DVector::from_column_slice(&Q0);
    let x0 = chain.tip_position(&q0);
    let normal = Vector3::new(-1.0, -0.5, 0.2).normalize();
    // the wall's surface 1 mm ahead of the tip
    let wall = Wall::new(x0 - normal * 1e-3, normal, 2000.0, 5.0).unwrap();
    let push = -normal * 5.0;
    let mut p = ChainPlant::new(
        chain,
        motors(0.0, 5e-3),
        Vector3::zeros(),
        vec![wall],
        &Q0,
        4,
    )
    .unwrap();
    for _ in 0..30_000 {
        let tau = p.chain().tip_jacobian(p.q()).transpose() * push;
        p.step(tau.as_slice(), DT);
    }
    let depth = wall.depth(&p.tip_position());
    assert!((depth - 2.5e-3).abs() < 1e-6, "depth {depth} m");
    let f = p.contact_force();
    assert!((f - normal * 5.0).norm() < 1e-3, "the wall's force {f}");
    // still along the normal (across it nothing holds the tip but the joints' friction, and it may drift)
    let v_n = (p.chain().tip_jacobian(p.q()) * p.qd()).dot(&normal);
    assert!(v_n.abs() < 1e-6, "at rest against the wall: {v_n} m/s");
}

/// Thrown at a damped wall with no friction: the energy (the links', the rotors', gravity's and the wall's spring)
/// never rises, and the wall's damping takes some of it.
#[test]
fn a_damped_wall_takes_energy_and_never_gives_it() {
    let chain = arm3();
    let x0 = chain.tip_position(&DVector::from_column_slice(&Q0));
    let wall = Wall::new(
        x0 + Vector3::new(0.0, 0.0, -0.02),
        Vector3::z(),
        2000.0,
        20.0,
    )
    .unwrap();
    let mut p = ChainPlant::new(chain, motors(0.0, 0.0), G, vec![wall], &Q0, 4).unwrap();
    let mut e = p.energy();
    let e0 = e;
    let mut touched = 0;
    for _ in 0..10_000 {
        p.step(&[0.0; 3], DT);
        let now = p.energy();
        assert!(
            now <= e + 1e-9 * e0.abs().max(1.0),
            "energy rose from {e} to {now}"
        );
        e = now;
        touched += (p.contact_force().norm() > 0.0) as usize;
    }
    assert!(
        touched > 100,
        "the tip reached the wall ({touched} ticks in contact)"
    );
    assert!(e < e0 - 1e-3, "the wall took energy: {e0} → {e}");
}

#[test]
fn bad_walls_and_motors_are_refused() {
    let z = Vector3::z();
    for (w, want) in [
        (
            Wall::new(Vector3::zeros(), Vector3::zeros(), 2000.0, 0.0),
            "normal is zero",
        ),
        (
            Wall::new(Vector3::new(f64::NAN, 0.0, 0.0), z, 2000.0, 0.0),
            "must be finite",
        ),
        (Wall::new(Vector3::zeros(), z, -1.0, 0.0), "stiffness -1"),
        (
            Wall::new(Vector3::zeros(), z, 2000.0, f64::INFINITY),
            "damping inf",
        ),
    ] {
        let e = w.unwrap_err().to_string();
        assert!(e.starts_with("wall: ") && e.contains(want), "{e}");
    }
    let e = ChainPlant::new(arm3(), motors(0.0, 0.0)[..2].to_vec(), G, vec![], &Q0, 4)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("has 3 joints: it needs 3 motors and 3 start angles, not 2 and 3"),
        "{e}"
    );
    let mut m = motors(0.0, 0.0);
    m[1].inertia = 0.0;
    let e = ChainPlant::new(arm3(), m, G, vec![], &Q0, 4)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("motor 1 of chain `arm3`: rotor inertia 0 must be positive"),
        "{e}"
    );
}

#[test]
fn a_wall_entry_reads_and_refuses_what_is_wrong() {
    let read = |t: &str| toml::from_str::<WallSection>(t).map_err(|e| e.message().to_string());
    let w = read("point = [0.3, 0, 0]\nnormal = [-2, 0, 0]\nstiffness = 2000.0\ndamping = 5.0")
        .unwrap()
        .into_wall()
        .unwrap();
    assert_eq!(w.normal.into_inner(), -Vector3::x());
    assert!(
        (w.depth(&Vector3::new(0.31, 0.0, 0.0)) - 0.01).abs() < 1e-15,
        "inside by 1 cm"
    );
    let e =
        read("point = [0, 0, 0]\nnormal = [0, 0, 1]\nstiffness = 1.0\nfriction = 0.3").unwrap_err();
    assert!(e.contains("unknown field `friction`"), "{e}");
    let e = read("point = [0, 0, 0]\nnormal = [0, 0, 1]").unwrap_err();
    assert!(e.contains("missing field `stiffness`"), "{e}");
    let e = read("point = [0, 0, 0]\nnormal = [0, 0, 0]\nstiffness = 1.0")
        .unwrap()
        .into_wall()
        .unwrap_err()
        .to_string();
    assert_eq!(e, "wall: the normal is zero");
}
