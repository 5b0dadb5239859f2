//! A supervisor runs for days: what it keeps in memory stops growing once its event history is full. Counted
//! with a global allocator that tracks the bytes in use per thread (the soft loop runs on the test's thread, and
//! the harness's own threads do not disturb the count).

use fbc_tests::ElbowPoses;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use supervisor::soft_loop::EVENT_HISTORY;

struct LiveBytes;

thread_local! {
    static LIVE: Cell<i64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for LiveBytes {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.with(|b| b.set(b.get() + layout.size() as i64));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.with(|b| b.set(b.get() - layout.size() as i64));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.with(|b| b.set(b.get() + new_size as i64 - layout.size() as i64));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: LiveBytes = LiveBytes;

fn live() -> i64 {
    LIVE.with(|b| b.get())
}

/// The soak's loop in miniature: an elbow limit crossed and left again, one substitution and one release a round,
/// for four times the event history. The memory in use grows while the history fills, then returns to the same
/// figure at the same point of every trim (the oldest quarter is dropped each time the history is full); a leak
/// of a byte an event would show as 1024 bytes a trim.
#[test]
fn the_soft_loop_memory_stops_growing_once_the_event_history_is_full() {
    let poses = ElbowPoses::new();
    let base = live();
    let mut s = poses.soft_loop();
    let after_start = live() - base;
    // Two events a round; the history trims a quarter (1024 events, 512 rounds) each time it is full.
    let trim_rounds = EVENT_HISTORY / 4 / 2;
    let rounds = 2 * EVENT_HISTORY;
    let mut t = 0.0;
    let mut at_phase = Vec::new();
    for k in 0..rounds {
        poses.round(&mut s, &mut t, k);
        if (k + 1) % trim_rounds == 0 {
            at_phase.push(live() - base);
        }
    }
    assert_eq!(s.stats().substitutions, rounds as u64);
    // Full after EVENT_HISTORY / 2 rounds (sample 4); the first trims settle the vector's capacity.
    let full = &at_phase[6..];
    let per_event = (at_phase[3] - at_phase[1]) as f64 / (2 * 2 * trim_rounds) as f64;
    eprintln!(
        "soft loop in use: {} KiB after start, {} KiB with the history full ({EVENT_HISTORY} events, {per_event:.0} B each), per trim: {:?} KiB",
        after_start / 1024,
        full[0] / 1024,
        full.iter().map(|b| b / 1024).collect::<Vec<_>>()
    );
    assert!(
        full.windows(2).all(|w| (w[1] - w[0]).abs() < 1024),
        "the memory in use grows by more than a byte an event once the history is full: {full:?}"
    );
    assert!(
        at_phase[2] > at_phase[1] + (trim_rounds as i64) * 2 * 64,
        "the count works: the history filling shows ({at_phase:?})"
    );
}
