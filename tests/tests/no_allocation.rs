//! The hard loop is sacred: one kernel cycle, and the plan validation that guards a swap, make zero heap
//! allocations. Counted with a global allocator that counts per thread (the test harness's own threads do not
//! disturb the count).

use fbc_contract::{Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use fbc_tests::*;
use hal_sim::rotor::Rotors;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn kernel_cycle_and_plan_validation_do_not_allocate() {
    let builder = paper_builder();
    let plan = nominal_plan(&builder, 2);
    let role = builder.role();
    let mut rotors = Rotors::<M>::at_rest(
        [role.motors.inertia[0]; M],
        &role.machine.nominal_motor_angles(),
    );
    let (mut obs, mut cmd, mut tel) = (
        ObserverState::<M>::new(),
        TorqueCommand::zeroed(),
        Telemetry::zeroed(),
    );
    let disturbance = [1e-4; M];

    // the counter works: a Vec allocates
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 16]);
    assert_eq!(allocations() - before, 1);
    drop(v);

    let before = allocations();
    for _ in 0..10_000 {
        let state = rotors.state();
        cycle(&state, &plan, &mut obs, &mut cmd, &mut tel);
        rotors.step(&cmd.tau, &disturbance, TS);
    }
    assert_eq!(allocations() - before, 0, "kernel cycles allocated");
    assert!(cmd.tau.iter().any(|&t| t != 0.0), "the loop did work");

    let before = allocations();
    for _ in 0..100 {
        plan.validate().unwrap();
    }
    assert_eq!(allocations() - before, 0, "plan validation allocated");
}
