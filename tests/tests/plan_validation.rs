//! A plan that fails validation never reaches the kernel: each defect is refused with its own error.

use fbc_contract::{Plan, PlanError};
use fbc_tests::*;

fn valid() -> Box<Plan<M>> {
    let p = nominal_plan(&paper_builder(), 1);
    p.validate().expect("the built plan is valid");
    p
}

#[test]
fn built_plans_pass_in_every_step() {
    let b = paper_builder();
    for step in 1..=4 {
        let p = nominal_plan(&b, step);
        p.validate().unwrap();
        assert_eq!(p.certificate.rank, 18);
        assert!(
            p.certificate.condition < 3e3,
            "cond {}",
            p.certificate.condition
        );
    }
}

#[test]
fn nan_refused() {
    let mut p = valid();
    p.gain.set(3, 4, f64::NAN);
    p.seal();
    assert!(
        matches!(p.validate(), Err(PlanError::NotFinite { field: "gain", index, .. }) if index == 4 * M + 3)
    );
    let mut p = valid();
    p.functions.x_ref[2] = f64::INFINITY;
    p.seal();
    assert!(matches!(
        p.validate(),
        Err(PlanError::NotFinite {
            field: "x_ref",
            index: 2,
            ..
        })
    ));
}

#[test]
fn wrong_checksum_refused() {
    let mut p = valid();
    p.jacobian
        .set(0, 0, p.jacobian.get(0, 0) * (1.0 + 1e-15) + 1e-300); // one changed bit, not resealed
    assert!(matches!(p.validate(), Err(PlanError::Checksum { .. })));
    let mut p = valid();
    p.header.checksum ^= 1;
    assert!(matches!(p.validate(), Err(PlanError::Checksum { .. })));
    let mut p = valid();
    p.functions.law[5] = 2; // a torn write that changes a law
    assert!(matches!(p.validate(), Err(PlanError::Checksum { .. })));
}

#[test]
fn wrong_size_and_version_refused() {
    let mut p = valid();
    p.header.motors = 72;
    p.seal();
    assert_eq!(
        p.validate(),
        Err(PlanError::MotorCount {
            found: 72,
            expected: 18
        })
    );
    let mut p = valid();
    p.header.abi_version = 99;
    p.seal();
    assert!(matches!(
        p.validate(),
        Err(PlanError::AbiVersion { found: 99, .. })
    ));
    let p = valid();
    assert_eq!(
        p.validate_successor(Some(1)),
        Err(PlanError::StaleVersion {
            version: 1,
            running: 1
        })
    );
    assert_eq!(p.validate_successor(Some(0)), Ok(()));
    assert_eq!(p.validate_successor(None), Ok(()));
}

#[test]
fn semantic_defects_refused() {
    let mut p = valid();
    p.certificate.rank = 17;
    p.seal();
    assert_eq!(
        p.validate(),
        Err(PlanError::RankDeficient {
            rank: 17,
            motors: 18
        })
    );
    let mut p = valid();
    p.functions.kv[9] = -70.0;
    p.seal();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "kv",
            index: 9,
            ..
        })
    ));
    let mut p = valid();
    p.motors.inertia[0] = 0.0;
    p.seal();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "inertia",
            index: 0,
            ..
        })
    ));
    // Derived fields are recomputed by seal(); a publisher that bypasses it and stamps only the checksum is caught.
    let mut p = valid();
    p.observer.dob_alpha *= 1.01;
    p.header.checksum = p.compute_checksum();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "observer.dob_alpha",
            ..
        })
    ));
    let mut p = valid();
    p.theta0[5] += 1e-3; // linearisation point moved, intercept not re-derived
    p.header.checksum = p.compute_checksum();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "x_f_intercept",
            ..
        })
    ));
    let mut p = valid();
    p.functions.x_ref[3] += 1e-3; // reference moved, constant term not re-derived
    p.header.checksum = p.compute_checksum();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "u_bias",
            index: 3,
            ..
        })
    ));
    let mut p = valid();
    p.motors.inertia[4] *= 1.3;
    p.header.checksum = p.compute_checksum();
    assert!(matches!(
        p.validate(),
        Err(PlanError::OutOfRange {
            field: "inertia_rate",
            index: 4,
            ..
        })
    ));
    let mut p = valid();
    p.functions.law[0] = 42;
    p.seal();
    assert_eq!(
        p.validate(),
        Err(PlanError::UnknownLaw { row: 0, code: 42 })
    );
    // K that is not M_n T⁺: a gain built for another pose
    let mut p = valid();
    let k_max = p.gain.values().fold(0.0f64, |a, b| a.max(b.abs()));
    p.gain.set(2, 7, p.gain.get(2, 7) + 1e-3 * k_max);
    p.seal();
    assert!(
        matches!(p.validate(), Err(PlanError::InconsistentGain { .. })),
        "{:?}",
        p.validate()
    );
}

#[test]
fn plan_building_refuses_singular_pose_and_bad_input() {
    use supervisor::plan::{PlanBuildError, PlanRequest, References};
    let b = paper_builder();
    let role = b.role();
    let step = role.step(1).unwrap();
    // every arm stretched: q3 = 0 makes J_q singular, so fT_r loses rank
    let mut theta = role.machine.nominal_motor_angles();
    for arm in 0..3 {
        theta[6 * arm + 4] = 0.0;
        theta[6 * arm + 5] = 0.0;
    }
    let refs = References::latch(step, &b.function_coordinates(step, &theta), &[0.0; M]);
    let mut p = Plan::<M>::boxed_zeroed();
    let req = PlanRequest {
        step: 1,
        theta0: &theta,
        references: &refs,
        version: 2,
        linearised_tick: 0,
        built_ns: 0,
        substitutions: &[],
    };
    assert!(
        matches!(
            b.build(&req, &mut p),
            Err(PlanBuildError::RankDeficient { step: 1, .. })
        ),
        "{:?}",
        b.build(&req, &mut p)
    );
    let good = role.machine.nominal_motor_angles();
    let req = PlanRequest {
        step: 9,
        theta0: &good,
        ..req
    };
    assert!(matches!(
        b.build(&req, &mut p),
        Err(PlanBuildError::UnknownStep(_))
    ));
    let mut nan = good.clone();
    nan[3] = f64::NAN;
    let req = PlanRequest {
        step: 1,
        theta0: &nan,
        ..req
    };
    assert!(matches!(
        b.build(&req, &mut p),
        Err(PlanBuildError::NonFiniteState { index: 3, .. })
    ));
    let mut big = Plan::<72>::boxed_zeroed();
    let req = PlanRequest {
        theta0: &good,
        ..req
    };
    assert!(matches!(
        b.build(&req, &mut big),
        Err(PlanBuildError::MotorCount {
            role_motors: 18,
            plan_motors: 72,
            ..
        })
    ));
}

/// The checksum covers every field: changing any one array element (not resealed) is caught.
#[test]
fn checksum_covers_every_field() {
    type Poke = fn(&mut Plan<M>);
    let pokes: [(&str, Poke); 25] = [
        ("theta0", |p| p.theta0[3] += 1e-9),
        ("x_f0", |p| p.x_f0[3] += 1e-9),
        ("x_f_intercept", |p| p.x_f_intercept[3] += 1e-9),
        ("jacobian", |p| p.jacobian.cols[5][2] += 1e-12),
        ("gain", |p| p.gain.cols[5][2] += 1e-12),
        ("force_map", |p| p.force_map.cols[5][2] += 1e-12),
        ("law", |p| p.functions.law[4] = 2),
        ("priority", |p| p.functions.priority[4] += 1),
        ("a_ff", |p| p.functions.a_ff[4] += 1e-9),
        ("kp", |p| p.functions.kp[4] += 1e-9),
        ("kv", |p| p.functions.kv[4] += 1e-9),
        ("kf", |p| p.functions.kf[4] += 1e-9),
        ("x_ref", |p| p.functions.x_ref[4] += 1e-9),
        ("v_ref", |p| p.functions.v_ref[4] += 1e-9),
        ("f_ref", |p| p.functions.f_ref[4] += 1e-9),
        ("u_bias", |p| p.functions.u_bias[4] += 1e-9),
        ("inertia", |p| p.motors.inertia[7] *= 1.0 + 1e-12),
        ("tau_max", |p| p.motors.tau_max[7] *= 1.0 + 1e-12),
        ("coulomb", |p| p.motors.coulomb[7] *= 1.0 + 1e-12),
        ("viscous", |p| p.motors.viscous[7] *= 1.0 + 1e-12),
        ("known_bias", |p| p.motors.known_bias[7] += 1e-12),
        ("inertia_rate", |p| p.motors.inertia_rate[7] *= 1.0 + 1e-12),
        ("rfob_inertia", |p| p.motors.rfob_inertia[7] *= 1.0 + 1e-12),
        ("rfob_inertia_rate", |p| {
            p.motors.rfob_inertia_rate[7] *= 1.0 + 1e-12
        }),
        ("observer", |p| p.observer.dob_gain = 0.0),
    ];
    for (name, poke) in pokes {
        let mut p = valid();
        poke(&mut p);
        assert!(
            matches!(p.validate(), Err(PlanError::Checksum { .. })),
            "{name}: {:?}",
            p.validate()
        );
    }
}

/// The rows a plan says its limits hold must add up to its header: each limit of `active_limits` in exactly one
/// row, `substitutions` of them. A supervisor taking over a running rt-core rebuilds the plan from those rows.
#[test]
fn limit_rows_that_do_not_match_the_header_refused() {
    let refused = |p: &Plan<M>| matches!(p.validate(), Err(PlanError::LimitRows { .. }));
    // a row names limit 0 the header does not have
    let mut p = valid();
    p.functions.limit[4] = 1;
    p.seal();
    assert!(refused(&p));
    // the header names it, and counts it
    p.header.active_limits = 1;
    p.header.substitutions = 1;
    p.seal();
    assert_eq!(p.validate(), Ok(()));
    // the count is off
    p.header.substitutions = 2;
    p.seal();
    assert!(refused(&p));
    // two rows hold the same limit
    p.functions.limit[5] = 1;
    p.seal();
    assert!(refused(&p));
    // a limit index beyond the 64 the mask can hold
    let mut p = valid();
    p.functions.limit[0] = 65;
    p.header.substitutions = 1;
    p.seal();
    assert!(refused(&p));
    // the header names a limit no row holds
    let mut p = valid();
    p.header.active_limits = 0b10;
    p.seal();
    assert!(refused(&p));
}

/// The hand-over from rt-core's plan-intake thread to its hard loop, both ends at full speed on two threads: the
/// writer offers plans with rising versions (every seventh defective: a NaN, a bad checksum or an old version), the
/// reader takes whatever is newest as fast as it can. Every plan the reader gets passes validation (so none is a
/// mix of two), carries the fields of its own version, and is newer than the one before; no defective plan gets
/// through; and the reader sees plans throughout, not only the last.
#[test]
fn the_triple_buffer_hands_over_whole_validated_plans_only() {
    use rt_core::plan_intake::PlanSlots;
    use std::sync::atomic::{AtomicBool, Ordering};
    const OFFERS: u64 = 20_000;
    let base = valid();
    let marker = |v: u64| v.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    let mut slots = PlanSlots::<M>::new();
    let (mut writer, mut reader) = slots.split();
    let done = AtomicBool::new(false);
    let (taken, refused) = std::thread::scope(|s| {
        let w = s.spawn(|| {
            let mut p = base.clone();
            let mut refused = 0u64;
            for v in 1..=OFFERS {
                p.header.version = v;
                p.header.built_ns = marker(v);
                p.seal();
                let mut offer = p.clone();
                if v % 7 == 0 {
                    match v / 7 % 3 {
                        0 => {
                            offer.gain.cols[5][1] = f64::NAN;
                            offer.seal();
                        }
                        1 => offer.header.checksum ^= 1 << (v % 64),
                        _ => {
                            offer.header.version = v / 2;
                            offer.seal();
                        }
                    }
                }
                if writer.offer(&offer).is_err() {
                    refused += 1;
                }
            }
            done.store(true, Ordering::Release);
            refused
        });
        let mut taken = Vec::new();
        loop {
            // Read before the take: once set, every offer is in, and the take that follows sees the last.
            let finished = done.load(Ordering::Acquire);
            if reader.take_newest() {
                let p = reader.plan();
                assert_eq!(
                    p.validate(),
                    Ok(()),
                    "a plan handed over is whole and valid"
                );
                assert_eq!(p.header.built_ns, marker(p.header.version));
                assert_ne!(p.header.version % 7, 0, "a defective plan got through");
                if let Some(&last) = taken.last() {
                    assert!(p.header.version > last, "versions only increase");
                }
                taken.push(p.header.version);
            }
            if finished {
                break;
            }
        }
        (taken, w.join().unwrap())
    });
    assert_eq!(
        refused,
        OFFERS / 7,
        "the defective ones are refused, no other"
    );
    assert_eq!(
        taken.last().copied(),
        (1..=OFFERS).rev().find(|v| v % 7 != 0),
        "the newest valid plan is the last one taken"
    );
    assert!(taken.len() > 100, "plans taken throughout: {}", taken.len());
    eprintln!("{} of {OFFERS} plans taken by the reader", taken.len());
}
