//! Plans reach the hard loop already validated, through a triple buffer, so that taking one costs the loop an
//! atomic swap and nothing else.
//!
//! An ordinary thread of rt-core (`rt-core-plans`, off the hard loop's CPU when that one is pinned) receives each
//! plan from the supervisor, copies it into a slot of its own, validates the copy, and hands it over: the loop
//! reads exactly the bytes that were validated, so a sample changed in shared memory after validation (which
//! iceoryx2's API does not allow, but a process with write access to the segment could do) cannot reach the
//! kernel. Before, the loop validated each plan itself between cycles: 4–6 µs at 18 motors, and the whole period
//! at 288 (a 2-MiB plan to checksum).
//!
//! The buffer: three slots, each owned at any instant by the writer (its back slot), by the reader (the plan in
//! force), or parked in `latest` with a flag that says whether the reader has seen it. The writer fills its back
//! slot and exchanges it with `latest`; the reader, when the flag is set, exchanges the plan in force with
//! `latest`. Neither waits for the other, neither allocates, and a plan the reader did not get to in time is
//! overwritten by a newer one (the plan service keeps only the newest too).

use crate::abi::{Plan, PlanError};
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The flag in `latest`: the parked slot holds a plan the reader has not taken yet.
const FRESH: usize = 4;
const INDEX: usize = 3;

/// Three plan slots shared by one [`PlanWriter`] and one [`PlanReader`] (see the module doc).
pub struct PlanSlots<const M: usize> {
    slots: [Box<UnsafeCell<Plan<M>>>; 3],
    latest: AtomicUsize,
}

// SAFETY: every slot index is held by exactly one of the writer (`back`), the reader (`front`) and `latest`, and
// moves between them only by an exchange of `latest` (AcqRel). The writer's writes into a slot happen before the
// exchange that parks it, which happens before the reader's exchange that takes it; the reader's last reads of a
// slot happen before the exchange that gives it back, which happens before the writer's exchange that takes it.
// So no slot is ever read and written at once.
unsafe impl<const M: usize> Sync for PlanSlots<M> {}

impl<const M: usize> Default for PlanSlots<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const M: usize> PlanSlots<M> {
    /// Three zeroed slots, allocated here (2 MiB each at 288 motors), none of them fresh.
    pub fn new() -> Self {
        let slot = || {
            let b = Plan::<M>::boxed_zeroed();
            // SAFETY: UnsafeCell<T> is repr(transparent) over T: same layout, same allocation.
            unsafe { Box::from_raw(Box::into_raw(b) as *mut UnsafeCell<Plan<M>>) }
        };
        PlanSlots {
            slots: [slot(), slot(), slot()],
            latest: AtomicUsize::new(1),
        }
    }

    /// The writer and the reader. Borrowing the slots mutably makes them the only pair.
    pub fn split(&mut self) -> (PlanWriter<'_, M>, PlanReader<'_, M>) {
        *self.latest.get_mut() = 1;
        (
            PlanWriter {
                slots: self,
                back: 2,
                version: None,
            },
            PlanReader {
                slots: self,
                front: 0,
            },
        )
    }
}

/// The intake thread's end: validates plans into its back slot and hands them over.
pub struct PlanWriter<'a, const M: usize> {
    slots: &'a PlanSlots<M>,
    back: usize,
    /// Version of the last plan handed over: a successor must be newer.
    version: Option<u64>,
}

impl<const M: usize> PlanWriter<'_, M> {
    /// Copies `plan` into the back slot, validates the copy ([`Plan::validate_successor`] against the last plan
    /// handed over) and, if it passes, hands it over as the newest. A refused plan changes nothing.
    pub fn offer(&mut self, plan: &Plan<M>) -> Result<u64, PlanError> {
        // SAFETY: the back slot belongs to the writer alone (see the Sync impl). A plan is up to 2 MiB: copied in
        // place, not through a temporary on the stack.
        let slot = unsafe {
            let slot = self.slots.slots[self.back].get();
            std::ptr::copy_nonoverlapping(plan, slot, 1);
            &*slot
        };
        slot.validate_successor(self.version)?;
        let version = slot.header.version;
        self.version = Some(version);
        self.park();
        Ok(version)
    }

    /// Parks the back slot as the newest and takes whatever was parked as the next back slot.
    fn park(&mut self) {
        let parked = self.slots.latest.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = parked & INDEX;
    }
}

/// The hard loop's end: the plan in force, and the newest one taken in with an atomic exchange.
pub struct PlanReader<'a, const M: usize> {
    slots: &'a PlanSlots<M>,
    front: usize,
}

impl<const M: usize> PlanReader<'_, M> {
    /// Takes the newest plan handed over since the last call; false (and nothing changes) when none came. No
    /// allocation, no lock, no system call: one load, and an exchange when there is a plan.
    #[inline]
    pub fn take_newest(&mut self) -> bool {
        if self.slots.latest.load(Ordering::Relaxed) & FRESH == 0 {
            return false;
        }
        // Only this exchange clears FRESH, so what it returns is fresh: the newest plan handed over.
        let parked = self.slots.latest.swap(self.front, Ordering::AcqRel);
        self.front = parked & INDEX;
        true
    }

    /// The plan in force: the last one taken. Before the first [`take_newest`](Self::take_newest) that returned
    /// true, a zeroed slot (which no validation passes): the hard loop does not start until a plan came.
    #[inline]
    pub fn plan(&self) -> &Plan<M> {
        // SAFETY: the front slot belongs to the reader alone until it gives it back in `take_newest`, which needs
        // `&mut self`, so no reference from here outlives it.
        unsafe { &*self.slots.slots[self.front].get() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 3;

    fn plan(version: u64) -> Box<Plan<N>> {
        let mut p = Plan::<N>::boxed_zeroed();
        p.header.abi_version = crate::abi::ABI_VERSION;
        p.header.motors = N as u32;
        p.header.version = version;
        p
    }

    #[test]
    fn a_refused_plan_is_not_handed_over() {
        // Valid plans are built by the supervisor (fbc-tests drives both ends with them); here, one refused.
        let mut slots = PlanSlots::<N>::new();
        let (mut w, mut r) = slots.split();
        assert!(!r.take_newest());
        assert!(
            r.plan().validate().is_err(),
            "before the first plan: a zeroed slot"
        );
        let bad = plan(1);
        assert!(w.offer(&bad).is_err(), "a zeroed plan does not validate");
        assert!(!r.take_newest(), "a refused plan is not handed over");
        assert_eq!(
            w.version, None,
            "a refused plan does not become the version to beat"
        );
    }

    #[test]
    fn slots_rotate_without_ever_sharing_one() {
        // The index protocol alone, driven by hand: writer parks, reader takes, in every interleaving of two
        // writes per read; the three indices stay distinct.
        let mut slots = PlanSlots::<N>::new();
        let (mut w, mut r) = slots.split();
        for round in 0..12 {
            let writes = round % 3;
            for _ in 0..writes {
                w.park();
            }
            let took = r.take_newest();
            assert_eq!(took, writes > 0, "round {round}");
            let parked = w.slots.latest.load(Ordering::Relaxed) & INDEX;
            let mut held = [w.back, r.front, parked];
            held.sort_unstable();
            assert_eq!(held, [0, 1, 2], "round {round}");
        }
    }
}
