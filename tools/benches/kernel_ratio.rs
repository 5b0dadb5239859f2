//! The kernel-cycle target as a ratio that a shared, noisy machine cannot distort: one control cycle against one
//! bare M×M mat-vec, measured in interleaved batches (a batch of mat-vecs, then a batch of cycles, 301 rounds), and
//! the median of the per-round ratios reported. Load that comes and goes slows both sides of a round alike.
//!
//! Run: `cargo bench -p fbc-tools --bench kernel_ratio`.

use fbc_tools::fixtures::{paper_builder, running_state};
use rt_core::abi::{Telemetry, TorqueCommand};
use rt_core::kernel::{ObserverState, cycle, linalg::mat_vec};
use std::hint::black_box;
use std::time::Instant;

const ROUNDS: usize = 301;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn measure<const M: usize>() {
    let builder = paper_builder(M / 6, 1e-4).unwrap();
    let plan = builder.build_nominal::<M>(2).unwrap();
    let state = running_state::<M>(&builder);
    let mut obs = ObserverState::<M>::new();
    let mut cmd = Box::new(TorqueCommand::<M>::zeroed());
    let mut tel = Box::new(Telemetry::<M>::zeroed());
    let x = state.omega;
    let mut y = [0.0; M];
    let batch = (200_000 / (M * M)).max(4);
    let (mut ratios, mut cycles, mut matvecs) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..ROUNDS + 10 {
        let t = Instant::now();
        for _ in 0..batch {
            mat_vec(black_box(&plan.gain), black_box(&x), &mut y);
            black_box(&y);
        }
        let mv = t.elapsed().as_nanos() as f64 / batch as f64;
        let t = Instant::now();
        for _ in 0..batch {
            cycle(
                black_box(&state),
                black_box(&plan),
                &mut obs,
                &mut cmd,
                &mut tel,
            );
            black_box(&cmd);
        }
        let cy = t.elapsed().as_nanos() as f64 / batch as f64;
        if round >= 10 {
            ratios.push(cy / mv);
            cycles.push(cy);
            matvecs.push(mv);
        }
    }
    println!(
        "M = {M:>3}: cycle {:>9.1} ns, bare mat-vec {:>9.1} ns, cycle / mat-vec {:.2} (median of {ROUNDS} interleaved rounds)",
        median(&mut cycles),
        median(&mut matvecs),
        median(&mut ratios)
    );
}

fn main() {
    measure::<18>();
    measure::<72>();
    measure::<288>();
}
