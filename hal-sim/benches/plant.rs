//! One control period of the simulated machine (RK4 over the plant file's substeps) for 3, 12 and 48 of the
//! paper's arms, with the object in the hands: what hal-sim must finish within a period to keep 10 kHz
//! (docs/timing.md).
//!
//! Run: `cargo bench -p hal-sim --bench plant`.

use divan::{Bencher, black_box};
use hal_sim::params::{DEFAULT_PLANT_TOML, PlantParams};
use hal_sim::world::World;

fn main() {
    divan::main();
}

fn world<const M: usize>() -> World<M> {
    let arms = M / 6;
    let text = DEFAULT_PLANT_TOML.replacen("arms = 3", &format!("arms = {arms}"), 1);
    let params = PlantParams::from_toml(&text, "the bench's plant").expect("the paper's plant");
    // the sum motors turn at the paper's velocity-control reference, as in its experiment
    let mut w = World::<M>::new(params, 1e-4, 200.0).expect("a world of the paper's arms");
    w.insert_object(0.05);
    // a few periods in, so that the tips and the object have met
    for _ in 0..50 {
        w.step(&[0.0; M]);
    }
    w
}

#[divan::bench(consts = [18, 72, 288])]
fn plant_step<const M: usize>(bencher: Bencher) {
    let mut w = world::<M>();
    let tau = [0.0; M];
    bencher.bench_local(|| w.step(black_box(&tau)));
}
