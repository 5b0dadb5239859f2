//! Function-mode substitution (docs/control.md §5) at 18, 72 and 288 motors (3, 12 and 48 arms), against a full faer
//! recompute of the substituted matrix measured in the same run.
//!
//! - `decision_and_update`: the rank-safe rule's decision for arm A's elbow limit at the nominal pose —
//!   c = T⁻ᵀ t_PL, the coefficient test from the lowest priority up, the Sherman–Morrison update of T⁻¹ and the
//!   ‖·‖_F condition bound of the result. O(M²).
//! - `full_recompute`: what the update saves — faer's SVD of T′ and its pseudo-inverse. O(M³).
//! - `soft_loop_engagement`: the whole supervisor path at 18 motors, from a state past the elbow limit to a sealed,
//!   validated plan in force: detection of every limit, the decision and update, the plan's rows, K = M_n T′⁻¹,
//!   the seal (checksum) and the validation rt-core will repeat.
//!
//! Run: `cargo bench -p fbc-tools --bench exceptions`.

use divan::{Bencher, black_box};
use fbc_contract::MotorState;
use fbc_tools::fixtures::paper_builder;
use nalgebra::DMatrix;
use supervisor::exceptions::{Policy, substitute};
use supervisor::limit::LimitVariable;
use supervisor::linalg::svd;
use supervisor::role::Role;
use supervisor::soft_loop::SoftLoop;

fn main() {
    divan::main();
}

const TS: f64 = 1e-4;

struct Case {
    t: DMatrix<f64>,
    inverse: DMatrix<f64>,
    t_pl: Vec<f64>,
    candidates: Vec<usize>,
}

fn case(m: usize) -> Case {
    let builder = paper_builder(m / 6, TS).unwrap();
    let role = builder.role();
    let step = role.step(1).unwrap();
    let theta = role.machine.nominal_motor_angles();
    let t = role
        .machine
        .cooperative_jacobian(&step.function_matrix, &theta);
    let inverse = svd(&t).pseudoinverse();
    let t_pl = LimitVariable::Joint { arm: 0, joint: 2 }.mode(&role.machine, &theta);
    let mut candidates: Vec<usize> = (0..m).collect();
    candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
    Case {
        t,
        inverse,
        t_pl,
        candidates,
    }
}

#[divan::bench(consts = [18, 72, 288], sample_count = 50)]
fn decision_and_update<const M: usize>(bencher: Bencher) {
    let c = case(M);
    let policy = Policy::default();
    bencher.bench_local(|| {
        substitute(
            &policy,
            black_box(&c.t),
            black_box(&c.inverse),
            &c.t_pl,
            &c.candidates,
        )
        .unwrap()
    });
}

#[divan::bench(consts = [18, 72, 288], sample_count = 20)]
fn full_recompute<const M: usize>(bencher: Bencher) {
    let c = case(M);
    let (choice, _) =
        substitute(&Policy::default(), &c.t, &c.inverse, &c.t_pl, &c.candidates).unwrap();
    let mut t2 = c.t.clone();
    t2.row_mut(choice.row).copy_from_slice(&c.t_pl);
    bencher.bench_local(|| svd(black_box(&t2)).pseudoinverse());
}

#[divan::bench(sample_count = 50)]
fn soft_loop_engagement(bencher: Bencher) {
    const M: usize = 18;
    let role = Role::paper();
    let mut start = MotorState::<M>::zeroed();
    start
        .theta
        .copy_from_slice(&role.machine.nominal_motor_angles());
    // arm A's elbow past its bound with its tip at the base height (only that limit crosses)
    let mut crossed = start;
    for (k, q) in [(1usize, 0.295), (2, -0.59)] {
        let half = role.machine.arms().unwrap().gear_ratio * q;
        crossed.theta[2 * k] = half;
        crossed.theta[2 * k + 1] = -half;
    }
    crossed.tick = 10;
    let builder = supervisor::plan::PlanBuilder::new(role, TS).unwrap();
    bencher
        .with_inputs(|| SoftLoop::<M>::start(builder.clone(), 1, &start, 0.0).unwrap())
        .bench_local_values(|mut soft| {
            let outcome = soft.refresh(black_box(&crossed), &[0.0; M], 0.001).unwrap();
            assert_eq!(outcome, supervisor::soft_loop::RefreshOutcome::Exception);
            soft
        });
}

/// `decision_and_update` with κ_max high enough that the ‖·‖_F bound settles the cap without an SVD: the O(M²)
/// path alone. (With the default κ_max = 1e5 the bound at 288 motors exceeds the cap, and the decision confirms
/// κ₂ with an SVD before it accepts.)
#[divan::bench(consts = [18, 72, 288], sample_count = 50)]
fn decision_and_update_bound_only<const M: usize>(bencher: Bencher) {
    let c = case(M);
    let policy = Policy {
        condition_max: 1e12,
        ..Policy::default()
    };
    let (choice, _) = substitute(&policy, &c.t, &c.inverse, &c.t_pl, &c.candidates).unwrap();
    let mut t2 = c.t.clone();
    t2.row_mut(choice.row).copy_from_slice(&c.t_pl);
    let d = svd(&t2);
    eprintln!(
        "M = {M}: displaced row {}, c = {:.3e}, F-norm bound {:.3e}, κ₂ {:.3e}",
        choice.row,
        choice.coefficient,
        choice.condition_bound,
        d.sigma_max() / d.sigma_min()
    );
    bencher.bench_local(|| {
        substitute(
            &policy,
            black_box(&c.t),
            black_box(&c.inverse),
            &c.t_pl,
            &c.candidates,
        )
        .unwrap()
    });
}
