//! Loom models of fbc's lock-free primitives: every interleaving (and every memory ordering loom can produce) of
//! their two sides, checked for races on the slots and for what each side sees.
//!
//! `RUSTFLAGS="--cfg loom" cargo test -p fbc-sync --test loom --release` (`.ci/run` runs it in its own target
//! folder). Without `--cfg loom` this file is empty.
#![cfg(loom)]

use fbc_sync::bitpool::BitPool;
use fbc_sync::spsc::Ring;
use fbc_sync::triple::TripleBuffer;
use loom::cell::UnsafeCell;
use loom::sync::Arc;
use loom::thread;

/// The event ring: the producer pushes three values into a ring of two slots while the consumer pops. The consumer
/// sees a prefix of them in order, never a value twice, and what it did not get was counted as dropped.
#[test]
fn the_event_ring_hands_over_in_order_and_counts_what_it_drops() {
    loom::model(|| {
        let ring: &'static mut Ring<u32, 2> = Box::leak(Box::new(Ring::new()));
        let (mut p, mut c) = ring.split();
        let producer = thread::spawn(move || {
            let mut pushed = 0;
            for v in 1..=3 {
                pushed += p.push(v) as u32;
            }
            (pushed, p.dropped())
        });
        // the consumer takes the first value while the producer may still be pushing (the first push always fits)
        let mut got = Vec::new();
        while got.is_empty() {
            match c.pop() {
                Some(v) => got.push(v),
                None => thread::yield_now(),
            }
        }
        if let Some(v) = c.pop() {
            got.push(v);
        }
        let (pushed, dropped) = producer.join().unwrap();
        while let Some(v) = c.pop() {
            got.push(v);
        }
        assert_eq!(pushed as u64 + dropped, 3);
        assert_eq!(got.len() as u32, pushed);
        assert!(got.windows(2).all(|w| w[0] < w[1]), "{got:?}");
    });
}

/// The plan buffer: the writer publishes two values, each written whole (both halves equal), while the reader takes
/// the newest and reads it. The reader never sees a torn value nor an older one after a newer.
#[test]
fn the_plan_buffer_never_shows_a_torn_or_older_value() {
    loom::model(|| {
        let buf: &'static mut TripleBuffer<(u32, u32)> = Box::leak(Box::new(TripleBuffer::new(
            Box::new((0, 0)),
            Box::new((0, 0)),
            Box::new((0, 0)),
        )));
        let (mut w, mut r) = buf.split();
        let writer = thread::spawn(move || {
            for v in 1..=2 {
                w.write(|slot| *slot = (v, v));
                w.publish();
            }
        });
        let mut last = 0;
        for _ in 0..3 {
            r.take_newest();
            let (a, b) = r.read(|v| *v);
            assert_eq!(a, b, "torn");
            assert!(a >= last, "{a} after {last}");
            last = a;
        }
        writer.join().unwrap();
        r.take_newest();
        assert_eq!(
            r.read(|v| *v),
            (2, 2),
            "the newest value reaches the reader"
        );
    });
}

/// The allocator's block claim: two threads claim a block each, write into it and release it. They never hold the
/// same block at once (loom's cells catch a shared write).
#[test]
fn two_threads_never_hold_the_same_block() {
    loom::model(|| {
        let pool = Arc::new(BitPool::new());
        let blocks: Arc<[UnsafeCell<u32>; 2]> = Arc::new([UnsafeCell::new(0), UnsafeCell::new(0)]);
        let worker = |id: u32| {
            let (pool, blocks) = (pool.clone(), blocks.clone());
            thread::spawn(move || {
                let i = pool.claim().expect("a free block");
                // only two threads: they get blocks 0 and 1
                blocks[i].with_mut(|p| unsafe { *p = id });
                let seen = blocks[i].with(|p| unsafe { *p });
                assert_eq!(seen, id);
                pool.release(i);
            })
        };
        let (a, b) = (worker(1), worker(2));
        a.join().unwrap();
        b.join().unwrap();
        assert_eq!(pool.in_use(), 0);
    });
}
