//! A triple buffer: one writer and one reader, neither waits for the other, neither allocates, and the newest value
//! wins (a value the reader did not get to in time is overwritten by a newer one).
//!
//! Three slots, each owned at any instant by the writer (its back slot), by the reader (its front slot), or parked in
//! `latest` with a flag that says whether the reader has seen it. The writer fills its back slot and exchanges it
//! with `latest`; the reader, when the flag is set, exchanges its front slot with `latest`. Every slot index is held
//! by exactly one of the three and moves between them only by an exchange of `latest` (AcqRel), so the writer's
//! writes into a slot happen before the exchange that parks it, which happens before the reader's exchange that
//! takes it, and the reader's last reads of a slot happen before the exchange that gives it back: no slot is ever
//! read and written at once.

use crate::sync::{AtomicUsize, Ordering, UnsafeCell};

/// The flag in `latest`: the parked slot holds a value the reader has not taken yet.
const FRESH: usize = 4;
const INDEX: usize = 3;

/// The buffer's shared state; [`TripleBuffer::split`] gives its two ends.
pub struct TripleBuffer<T> {
    slots: [Box<UnsafeCell<T>>; 3],
    latest: AtomicUsize,
}

// SAFETY: the slots are reached only through the one Writer and the one Reader that `split(&mut self)` makes (see
// the module doc for why they never share a slot); values move from the writer's thread to the reader's.
unsafe impl<T: Send> Sync for TripleBuffer<T> {}

#[cfg(not(loom))]
fn cell<T>(b: Box<T>) -> Box<UnsafeCell<T>> {
    // SAFETY: UnsafeCell<T> is repr(transparent) over std's UnsafeCell<T>, which is repr(transparent) over T: the
    // same layout and the same allocation. (A large value — a plan is up to 2 MiB — is not moved through the stack.)
    unsafe { Box::from_raw(Box::into_raw(b) as *mut UnsafeCell<T>) }
}

#[cfg(loom)]
fn cell<T>(b: Box<T>) -> Box<UnsafeCell<T>> {
    Box::new(UnsafeCell::new(*b))
}

impl<T> TripleBuffer<T> {
    /// A buffer of the three values given (allocated by the caller, before any real-time constraint), none of them
    /// fresh. The reader's front slot starts as `a`.
    pub fn new(a: Box<T>, b: Box<T>, c: Box<T>) -> Self {
        TripleBuffer {
            slots: [cell(a), cell(b), cell(c)],
            latest: AtomicUsize::new(1),
        }
    }

    /// The writer and the reader. Borrowing the buffer mutably makes them the only pair.
    pub fn split(&mut self) -> (Writer<'_, T>, Reader<'_, T>) {
        let latest = self.latest.load(Ordering::Relaxed) & INDEX;
        // the two slots not parked: the lowest for the reader, the other for the writer
        let mut free = (0..3).filter(|&i| i != latest);
        let (front, back) = (free.next().unwrap_or(0), free.next().unwrap_or(2));
        self.latest.store(latest, Ordering::Relaxed);
        (Writer { buf: self, back }, Reader { buf: self, front })
    }
}

/// The buffer's one writer.
pub struct Writer<'a, T> {
    buf: &'a TripleBuffer<T>,
    back: usize,
}

impl<T> Writer<'_, T> {
    /// Calls `f` on the back slot, which the writer alone owns until [`Writer::publish`].
    pub fn write<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> R {
        // SAFETY: the back slot belongs to the writer alone (module doc), and `&mut self` keeps this the only access.
        self.buf.slots[self.back].with_mut(|p| f(unsafe { &mut *p }))
    }

    /// Parks the back slot as the newest value and takes whatever was parked as the next back slot.
    pub fn publish(&mut self) {
        let parked = self.buf.latest.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = parked & INDEX;
    }
}

/// The buffer's one reader.
pub struct Reader<'a, T> {
    buf: &'a TripleBuffer<T>,
    front: usize,
}

impl<T> Reader<'_, T> {
    /// Takes the newest value published since the last call; false (and nothing changes) when none came. One load,
    /// and an exchange when there is a value: no allocation, no lock, no system call.
    #[inline]
    pub fn take_newest(&mut self) -> bool {
        if self.buf.latest.load(Ordering::Relaxed) & FRESH == 0 {
            return false;
        }
        // Only this exchange clears FRESH, so what it returns is fresh: the newest value published.
        let parked = self.buf.latest.swap(self.front, Ordering::AcqRel);
        self.front = parked & INDEX;
        true
    }

    /// Calls `f` on the front slot: the value last taken.
    pub fn read<R>(&self, f: impl FnOnce(&T) -> R) -> R {
        // SAFETY: the front slot belongs to the reader alone until `take_newest` (which needs `&mut self`) gives it
        // back.
        self.buf.slots[self.front].with(|p| f(unsafe { &*p }))
    }

    /// The value last taken, for as long as the reader is not asked for a newer one.
    #[cfg(not(loom))]
    #[inline]
    pub fn get(&self) -> &T {
        // SAFETY: as in `read`: `take_newest` needs `&mut self`, so no reference from here outlives the front slot.
        self.buf.slots[self.front].with(|p| unsafe { &*p })
    }
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::TripleBuffer;

    #[test]
    fn the_reader_gets_the_newest_value_and_slots_are_never_shared() {
        let mut buf = TripleBuffer::new(Box::new(0u32), Box::new(0), Box::new(0));
        let (mut w, mut r) = buf.split();
        assert!(!r.take_newest());
        for round in 0..12u32 {
            let writes = round % 3;
            for k in 0..writes {
                w.write(|v| *v = round * 10 + k);
                w.publish();
            }
            assert_eq!(r.take_newest(), writes > 0, "round {round}");
            if writes > 0 {
                assert_eq!(*r.get(), round * 10 + writes - 1);
            }
            let parked = w.buf.latest.load(std::sync::atomic::Ordering::Relaxed) & super::INDEX;
            let mut held = [w.back, r.front, parked];
            held.sort_unstable();
            assert_eq!(held, [0, 1, 2], "round {round}");
        }
    }
}
