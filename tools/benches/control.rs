//! The hard loop's arithmetic and the soft loop's plan building, at 18, 72 and 288 motors (3, 12 and 48 arms).
//!
//! `kernel_cycle` is one whole control cycle; `bare_mat_vec` one M×M mat-vec with the same kernel on the plan's
//! K, measured in the same run so the two can be compared as a ratio (a cycle is four mat-vecs' worth, T for both
//! x_f and ẋ_f, then F and K, plus M observers; `kernel_ratio` is the ratio to quote).
//! `plan_build` is one full plan: kinematics, fT_r, SVD pseudo-inverse with faer, K, force map, certificate, seal.
//!
//! Run: `cargo bench -p fbc-tools --bench control`.

use divan::{Bencher, black_box};
use fbc_contract::{ColMajor, Plan, Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle, linalg::mat_vec};
use fbc_tools::fixtures::{paper_builder, running_state};
use supervisor::plan::{PlanRequest, References};

fn main() {
    divan::main();
}

const TS: f64 = 1e-4;

#[divan::bench(consts = [18, 72, 288])]
fn kernel_cycle<const M: usize>(bencher: Bencher) {
    let builder = paper_builder(M / 6, TS).unwrap();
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

#[divan::bench(consts = [18, 72, 288], sample_count = 30)]
fn plan_build<const M: usize>(bencher: Bencher) {
    let builder = paper_builder(M / 6, TS).unwrap();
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
