//! The hard loop's arithmetic and the soft loop's plan building, at 18, 72 and 288 motors (3, 12 and 48 arms).
//!
//! `kernel_cycle` is one whole control cycle; `bare_mat_vec` one M×M mat-vec with the same kernel on the plan's
//! K, measured in the same run so the two can be compared as a ratio (a cycle is four mat-vecs' worth, T for both
//! x_f and ẋ_f, then F and K, plus M observers; `kernel_ratio` is the ratio to quote).
//! `plan_build` is one full plan: kinematics, fT_r, SVD pseudo-inverse with faer, K, force map, certificate, seal.
//!
//! Each of `kernel_cycle`, `plan_build` and `substitution` runs both plan forms in the same run, the dense one and
//! the factored one (docs/plans.md), so that they compare as a ratio on the same host in the same minute.
//! `substitution` is one limit put in place of a task row at the plan in force's pose: for the dense form the soft
//! loop's decision (the rank-safe rule over T⁻¹) and its O(M²) Sherman–Morrison update with K rewritten and the
//! plan sealed; for the factored form the plan rebuilt with the row's Woodbury correction, certificate and seal.
//!
//! Run: `cargo bench -p fbc-tools --bench control`.

use divan::{Bencher, black_box};
use fbc_contract::{ColMajor, Plan, Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle, linalg::mat_vec};
use fbc_tools::fixtures::{paper_builder, running_state};
use supervisor::plan::{FormChoice, PlanBuilder, PlanRequest, References};

fn main() {
    divan::main();
}

const TS: f64 = 1e-4;

const FORMS: [&str; 2] = ["dense", "factored"];

fn builder(arms: usize, form: &str) -> PlanBuilder {
    let form = if form == "dense" {
        FormChoice::Dense
    } else {
        FormChoice::Factored
    };
    paper_builder(arms, TS).unwrap().with_form(form)
}

#[divan::bench(consts = [18, 72, 288], args = FORMS)]
fn kernel_cycle<const M: usize>(bencher: Bencher, form: &str) {
    let builder = builder(M / 6, form);
    let plan = builder.build_nominal::<M>(2).unwrap();
    let state = running_state::<M>(&builder);
    let mut obs = ObserverState::<M>::new();
    let mut cmd = Box::new(TorqueCommand::<M>::zeroed());
    let mut tel = Box::new(Telemetry::<M>::zeroed());
    bencher.bench_local(|| {
        cycle(
            black_box(&state),
            black_box(&plan),
            &mut obs,
            &mut cmd,
            &mut tel,
        )
    });
}

#[divan::bench(consts = [18, 72, 288])]
fn bare_mat_vec<const M: usize>(bencher: Bencher) {
    let builder = paper_builder(M / 6, TS).unwrap();
    let plan = builder.build_nominal::<M>(2).unwrap();
    let a: &ColMajor<M> = &plan.gain;
    let x = running_state::<M>(&builder).omega;
    let mut y = [0.0; M];
    bencher.bench_local(|| mat_vec_call(black_box(a), black_box(&x), &mut y));
}

/// The mat-vec as the cycle calls it, and as `kernel_ratio` times it: out of line. Inlined into divan's closure it
/// read 40.8 ns at M = 18 where `kernel_ratio`'s bare mat-vec read 25.8 ns on the same host the same hour; out of
/// line, 27.2 ns.
#[inline(never)]
fn mat_vec_call<const M: usize>(a: &ColMajor<M>, x: &[f64; M], y: &mut [f64; M]) {
    mat_vec(&a.cols, x, y)
}

#[divan::bench(consts = [18, 72, 288], args = FORMS, sample_count = 30)]
fn plan_build<const M: usize>(bencher: Bencher, form: &str) {
    let builder = builder(M / 6, form);
    let state = running_state::<M>(&builder);
    let step = builder.role().step(2).unwrap();
    let refs = References::latch(
        step,
        &builder.function_coordinates(step, &state.theta[..]),
        &[0.0; M],
    );
    let mut plan = Plan::<M>::boxed_zeroed();
    let mut version = 1;
    bencher.bench_local(|| {
        version += 1;
        let req = PlanRequest {
            step: 2,
            theta0: &state.theta[..],
            references: &refs,
            version,
            linearised_tick: 0,
            built_ns: 0,
            substitutions: &[],
        };
        builder.build(black_box(&req), &mut plan).unwrap()
    });
}

#[divan::bench(consts = [18, 72, 288])]
fn plan_validate<const M: usize>(bencher: Bencher) {
    let builder = paper_builder(M / 6, TS).unwrap();
    let plan = builder.build_nominal::<M>(2).unwrap();
    bencher.bench_local(|| black_box(&plan).validate().unwrap());
}

/// One elbow limit of arm A (q(A,3) ≤ −0.6 rad, as in roles/paper.toml) put in place of a task row of Step 2,
/// on the plan in force at the running state.
#[divan::bench(consts = [18, 72, 288], args = FORMS, sample_count = 30)]
fn substitution<const M: usize>(bencher: Bencher, form: &str) {
    use supervisor::exceptions::{Policy, substitute};
    let arms = M / 6;
    let mut toml = supervisor::role::paper_pattern_toml(arms);
    toml.push_str(
        "[[limit]]\nname = \"elbow-A\"\nvariable = \"q(A,3)\"\nmax = -0.6\nhysteresis = 0.02\n",
    );
    let role = supervisor::role::Role::from_toml(&toml, "bench role").unwrap();
    let f = if form == "dense" {
        FormChoice::Dense
    } else {
        FormChoice::Factored
    };
    let builder = PlanBuilder::new(role, TS).unwrap().with_form(f);
    let state = running_state::<M>(&builder);
    let step = builder.role().step(2).unwrap();
    let refs = References::latch(
        step,
        &builder.function_coordinates(step, &state.theta[..]),
        &[0.0; M],
    );
    let req = PlanRequest {
        step: 2,
        theta0: &state.theta[..],
        references: &refs,
        version: 1,
        linearised_tick: 0,
        built_ns: 0,
        substitutions: &[],
    };
    let mut plan = Plan::<M>::boxed_zeroed();
    let (_, products) = builder.build_with_products(&req, &mut plan).unwrap();
    let limit = &builder.role().limits[0];
    let policy = Policy::default();
    // the lowest-priority task rows first, as the soft loop orders them
    let mut candidates: Vec<usize> = (0..M).collect();
    candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
    let mut work = Plan::<M>::boxed_zeroed();
    if form == "dense" {
        let t = nalgebra::DMatrix::from_fn(M, M, |i, j| plan.jacobian.get(i, j));
        bencher.bench_local(|| {
            let t_pl = limit.variable.mode(&builder.role().machine, &plan.theta0);
            let (choice, inverse) = substitute(
                &policy,
                black_box(&t),
                &products.inverse,
                &t_pl,
                &candidates,
            )
            .unwrap();
            work.clone_from(&plan);
            for (c, &v) in t_pl.iter().enumerate() {
                work.jacobian.set(choice.row, c, v);
                work.force_map.set(choice.row, c, 0.0);
            }
            for i in 0..M {
                for j in 0..M {
                    work.gain
                        .set(i, j, work.motors.inertia[i] * inverse[(i, j)]);
                }
            }
            work.seal();
        });
    } else {
        bencher.bench_local(|| {
            let (row, _, _) = builder
                .substitute_factored(
                    black_box(&plan),
                    0,
                    1.0,
                    &candidates,
                    &policy,
                    &[],
                    products.block_sigma,
                    &mut work,
                )
                .unwrap();
            black_box(row);
        });
    }
}
