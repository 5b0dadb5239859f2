//! One control period of the simulated machine (RK4 over the plant file's substeps) for 3, 12 and 48 of the
//! paper's arms: what hal-sim must finish within a period to keep 10 kHz (docs/timing.md, "The simulated plant").
//! Every tip is on the object: the hand holds it and each tip is pushed into it at 3 N, with gravity off so that
//! they stay there for the whole bench, every contact and anchor live. `grouped` is the plant as hal-sim runs it
//! (arms four at a time in AVX2 lanes, `hal-sim/src/lanes.rs`), `one_at_a_time` the exact arithmetic of every
//! arm alone (`Plant::one_arm_at_a_time`; the paper's three arms are always that).
//!
//! Run: `cargo bench -p hal-sim --bench plant`.

use divan::{Bencher, black_box};
use hal_sim::params::{DEFAULT_PLANT_TOML, PlantParams};
use hal_sim::plant::Plant;
use nalgebra::Vector3;

fn main() {
    divan::main();
}

const FORMS: &[&str] = &["grouped", "one_at_a_time", "grouped_dopri5"];

fn plant<const M: usize>(form: &str) -> Plant<M> {
    let arms = M / 6;
    let text = DEFAULT_PLANT_TOML
        .replacen("arms = 3", &format!("arms = {arms}"), 1)
        .replacen("gravity = 9.81", "gravity = 0.0", 1)
        .replacen(
            "substeps = 5 ",
            if form == "grouped_dopri5" {
                "method = \"dopri5\" "
            } else {
                "substeps = 5 "
            },
            1,
        );
    let params = PlantParams::from_toml(&text, "the bench's plant").expect("the paper's plant");
    // the sum motors turn at the paper's velocity-control reference, as in its experiment
    let mut p = Plant::<M>::new(params, 1e-4, 200.0);
    if form == "one_at_a_time" {
        p = p.one_arm_at_a_time();
    }
    p.insert_object(1e3);
    for i in 0..arms {
        let psi = std::f64::consts::TAU * i as f64 / arms as f64;
        p.set_operator_force(i, -3.0 * Vector3::new(psi.cos(), psi.sin(), 0.0));
    }
    // a few milliseconds in, so that the tips and the object have met
    for _ in 0..50 {
        p.step(&[0.0; M]);
    }
    let touching = p.truth().normal_force.iter().filter(|n| **n > 0.0).count();
    assert_eq!(touching, arms, "every tip on the object");
    p
}

#[divan::bench(consts = [18, 72, 288], args = FORMS)]
fn plant_step<const M: usize>(bencher: Bencher, form: &str) {
    let mut p = plant::<M>(form);
    let tau = [0.0; M];
    bencher.bench_local(|| p.step(black_box(&tau)));
}
