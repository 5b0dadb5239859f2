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

use fbc_contract::{Plan, PlanError};
use fbc_sync::triple::{Reader, TripleBuffer, Writer};

/// Three plan slots shared by one [`PlanWriter`] and one [`PlanReader`] (see the module doc).
pub struct PlanSlots<const M: usize> {
    buffer: TripleBuffer<Plan<M>>,
}

impl<const M: usize> Default for PlanSlots<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const M: usize> PlanSlots<M> {
    /// Three zeroed slots, allocated here (2 MiB each at 288 motors), none of them fresh.
    pub fn new() -> Self {
        PlanSlots {
            buffer: TripleBuffer::new(
                Plan::<M>::boxed_zeroed(),
                Plan::<M>::boxed_zeroed(),
                Plan::<M>::boxed_zeroed(),
            ),
        }
    }

    /// The writer and the reader. Borrowing the slots mutably makes them the only pair.
    pub fn split(&mut self) -> (PlanWriter<'_, M>, PlanReader<'_, M>) {
        let (writer, reader) = self.buffer.split();
        (
            PlanWriter {
                writer,
                version: None,
            },
            PlanReader { reader },
        )
    }
}

/// The intake thread's end: validates plans into its back slot and hands them over.
pub struct PlanWriter<'a, const M: usize> {
    writer: Writer<'a, Plan<M>>,
    /// Version of the last plan handed over: a successor must be newer.
    version: Option<u64>,
}

impl<const M: usize> PlanWriter<'_, M> {
    /// Copies `plan` into the back slot, validates the copy ([`Plan::validate_successor`] against the last plan
    /// handed over) and, if it passes, hands it over as the newest. A refused plan changes nothing.
    pub fn offer(&mut self, plan: &Plan<M>) -> Result<u64, PlanError> {
        let last = self.version;
        let version = self.writer.write(|slot| {
            // A plan is up to 2.2 MB, but only its form's fields are copied: a factored plan's dense matrices
            // carry nothing (nothing reads or hashes them), and copying them whole at the soft loop's 1 kHz was a
            // sixth of a CPU at 48 arms, on the CPU the soft side has to itself (docs/timing.md).
            slot.assign_active(plan);
            slot.validate_successor(last).map(|()| slot.header.version)
        })?;
        self.version = Some(version);
        self.writer.publish();
        Ok(version)
    }
}

/// The hard loop's end: the plan in force, and the newest one taken in with an atomic exchange.
pub struct PlanReader<'a, const M: usize> {
    reader: Reader<'a, Plan<M>>,
}

impl<const M: usize> PlanReader<'_, M> {
    /// Takes the newest plan handed over since the last call; false (and nothing changes) when none came. No
    /// allocation, no lock, no system call: one load, and an exchange when there is a plan.
    #[inline]
    pub fn take_newest(&mut self) -> bool {
        self.reader.take_newest()
    }

    /// The plan in force: the last one taken. Before the first [`take_newest`](Self::take_newest) that returned
    /// true, a zeroed slot (which no validation passes): the hard loop does not start until a plan came.
    #[inline]
    pub fn plan(&self) -> &Plan<M> {
        self.reader.get()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 3;

    fn plan(version: u64) -> Box<Plan<N>> {
        let mut p = Plan::<N>::boxed_zeroed();
        p.header.abi_version = fbc_contract::ABI_VERSION;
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
        // (the slots' rotation is fbc-sync's triple buffer, tested and model-checked there)
    }
}
