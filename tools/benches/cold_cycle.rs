//! One kernel cycle timed after what a hard loop does between two cycles: nothing (back to back), a 70 µs sleep,
//! 100 µs of spinning, and the remedies rt-core uses (one 256-bit operation per spin iteration, a dry run of the
//! cycle just before). Medians of 20 000 cycles each, stamped with CLOCK_MONOTONIC (which adds its own ~30 ns).
//!
//! On the 2-vCPU Xeon VM the cycle took 150–230 ns back to back, 480–500 ns after spinning or sleeping, and
//! 200–240 ns when the spin ran a `vmulpd` each iteration; reading the plan into the cache during the spin, or
//! running 128-bit operations, did not help. Run pinned at a real-time priority for figures that mean anything:
//! `cargo build --release -p fbc-tools --bench cold_cycle && chrt -f 80 taskset -c 1 target/release/deps/cold_cycle-*`
//! (or `cargo bench -p fbc-tools --bench cold_cycle`).

use fbc_contract::{Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use fbc_process::platform::{keep_vector_units_warm, monotonic_ns, sleep_until_ns};
use fbc_tools::fixtures::{paper_builder, running_state};
use std::hint::black_box;

/// What runs before the timed cycle, given the observers in force.
type Before<'a> = dyn Fn(&ObserverState<18>) + 'a;

fn spin_for(ns: u64, each: impl Fn()) {
    let t = monotonic_ns();
    while monotonic_ns() - t < ns {
        each();
        std::hint::spin_loop();
    }
}

fn main() {
    let builder = paper_builder(3, 1e-4).unwrap();
    let plan = builder.build_nominal::<18>(2).unwrap();
    let state = running_state::<18>(&builder);
    let mut obs = ObserverState::<18>::new();
    let mut cmd = Box::new(TorqueCommand::<18>::zeroed());
    let mut tel = Box::new(Telemetry::<18>::zeroed());
    // One byte of each of the plan's cache lines, read as `MaybeUninit` since some fall in a column's padding.
    let plan_lines = {
        let p: *const std::mem::MaybeUninit<u8> = (&*plan as *const fbc_contract::Plan<18>).cast();
        // SAFETY: the plan is alive for the run, and MaybeUninit<u8> may hold any byte, padding included.
        unsafe { std::slice::from_raw_parts(p, std::mem::size_of_val(&*plan)) }
    };
    let modes: [(&str, &Before); 7] = [
        ("back to back", &|_| {}),
        ("after a 70 µs sleep", &|_| {
            sleep_until_ns(monotonic_ns() + 70_000)
        }),
        ("after 100 µs spinning", &|_| spin_for(100_000, || {})),
        ("spinning, plan read each turn", &|_| {
            spin_for(100_000, || {
                for b in plan_lines.iter().step_by(64) {
                    black_box(*b);
                }
            })
        }),
        ("spinning, one vmulpd each turn", &|_| {
            spin_for(100_000, keep_vector_units_warm)
        }),
        ("sleep, then 3 µs of vmulpd", &|_| {
            sleep_until_ns(monotonic_ns() + 70_000);
            spin_for(3_000, keep_vector_units_warm);
        }),
        ("sleep, vmulpd spin, dry run", &|o: &ObserverState<18>| {
            sleep_until_ns(monotonic_ns() + 70_000);
            spin_for(20_000, keep_vector_units_warm);
            let (mut o, mut c, mut t) = (*o, TorqueCommand::zeroed(), Telemetry::zeroed());
            cycle(&state, &plan, &mut o, &mut c, &mut t);
            black_box((&o, &c, &t));
            spin_for(3_000, keep_vector_units_warm);
        }),
    ];
    for (name, before) in modes {
        let mut v = Vec::with_capacity(20_000);
        for _ in 0..20_000 {
            before(&obs);
            let t0 = monotonic_ns();
            cycle(
                black_box(&state),
                black_box(&plan),
                &mut obs,
                &mut cmd,
                &mut tel,
            );
            black_box(&cmd);
            v.push(monotonic_ns() - t0);
        }
        v.sort_unstable();
        println!(
            "{name:>32}: p10 {:>4} ns  p50 {:>4} ns  p90 {:>4} ns",
            v[v.len() / 10],
            v[v.len() / 2],
            v[v.len() * 9 / 10]
        );
    }
}
