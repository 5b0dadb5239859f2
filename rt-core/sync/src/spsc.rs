//! A bounded single-producer, single-consumer ring: the producer pushes without blocking or allocating, the consumer
//! pops; when the consumer has fallen `N` values behind, further pushes are counted as dropped instead.
//!
//! Slot `i mod N` is written only by the producer while `head − tail < N` says the consumer is not reading it, and
//! read only by the consumer while `tail < head`; Release/Acquire on `head` and `tail` order the accesses. That is
//! sound only with one producer and one consumer, which [`Ring::split`] makes the only way to reach the slots.

use crate::sync::{AtomicU64, Ordering, UnsafeCell};

/// The ring's shared state; [`Ring::split`] gives its two ends.
pub struct Ring<T, const N: usize> {
    slots: [UnsafeCell<Option<T>>; N],
    head: AtomicU64,
    tail: AtomicU64,
    dropped: AtomicU64,
}

// SAFETY: the slots are reached only through the one Producer and the one Consumer that `split(&mut self)` makes
// (see the module doc for why those two never touch a slot at once); through `&Ring` alone only the atomic counter
// of dropped values is readable. Values move from the producer's thread to the consumer's: T must be Send.
unsafe impl<T: Send, const N: usize> Sync for Ring<T, N> {}

impl<T, const N: usize> Default for Ring<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T, const N: usize> Ring<T, N> {
    /// An empty ring of `N` slots.
    pub fn new() -> Self {
        assert!(N > 0, "a ring needs a slot");
        Ring {
            slots: std::array::from_fn(|_| UnsafeCell::new(None)),
            head: AtomicU64::new(0),
            tail: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    /// The producer and the consumer. Borrowing the ring mutably makes them the only pair.
    pub fn split(&mut self) -> (Producer<'_, T, N>, Consumer<'_, T, N>) {
        (Producer { ring: self }, Consumer { ring: self })
    }

    /// Values pushed while the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The ring's one producer.
pub struct Producer<'a, T, const N: usize> {
    ring: &'a Ring<T, N>,
}

impl<T, const N: usize> Producer<'_, T, N> {
    /// Pushes `value`; false (the value counted as dropped) when the consumer is `N` values behind.
    pub fn push(&mut self, value: T) -> bool {
        let r = self.ring;
        let head = r.head.load(Ordering::Relaxed);
        if head - r.tail.load(Ordering::Acquire) >= N as u64 {
            r.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: the consumer is behind this slot (module doc), and this is the only producer.
        r.slots[(head % N as u64) as usize].with_mut(|p| unsafe { *p = Some(value) });
        r.head.store(head + 1, Ordering::Release);
        true
    }

    /// Values pushed while the ring was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped()
    }
}

/// The ring's one consumer.
pub struct Consumer<'a, T, const N: usize> {
    ring: &'a Ring<T, N>,
}

impl<T, const N: usize> Consumer<'_, T, N> {
    /// The oldest value not yet taken.
    pub fn pop(&mut self) -> Option<T> {
        let r = self.ring;
        let tail = r.tail.load(Ordering::Relaxed);
        if tail == r.head.load(Ordering::Acquire) {
            return None;
        }
        // SAFETY: the producer has published this slot and will not touch it until `tail` moves past it.
        let value = r.slots[(tail % N as u64) as usize].with_mut(|p| unsafe { (*p).take() });
        r.tail.store(tail + 1, Ordering::Release);
        value
    }

    /// Values pushed while the ring was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped()
    }
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::Ring;

    #[test]
    fn values_come_out_in_order_and_a_full_ring_counts_what_it_drops() {
        let mut ring = Ring::<u32, 4>::new();
        let (mut p, mut c) = ring.split();
        for v in 0..6 {
            p.push(v);
        }
        assert_eq!(p.dropped(), 2);
        assert_eq!(
            std::iter::from_fn(|| c.pop()).collect::<Vec<_>>(),
            [0, 1, 2, 3]
        );
        assert!(p.push(9));
        assert_eq!(c.pop(), Some(9));
        assert_eq!(c.pop(), None);
    }

    #[test]
    fn the_two_ends_run_on_two_threads() {
        let mut ring = Ring::<u64, 8>::new();
        let (mut p, mut c) = ring.split();
        std::thread::scope(|s| {
            s.spawn(move || {
                for v in 0..10_000u64 {
                    while !p.push(v) {
                        std::hint::spin_loop();
                    }
                }
            });
            let mut next = 0u64;
            while next < 10_000 {
                if let Some(v) = c.pop() {
                    assert_eq!(v, next);
                    next += 1;
                }
            }
        });
    }
}
