//! A claim of one of 64 blocks: one find-first-zero and one CAS on a bitmap, and a release of one `fetch_and`. Any
//! thread may claim and release; a claimed block is the claimer's alone until it releases it (Acquire on the claim,
//! Release on the release, so what a previous owner wrote is done before the next one writes).

use crate::sync::{AtomicU64, Ordering};

/// The bitmap of 64 blocks, bit i set while block i is claimed.
#[derive(Debug)]
pub struct BitPool {
    used: AtomicU64,
}

impl Default for BitPool {
    fn default() -> Self {
        Self::new()
    }
}

impl BitPool {
    /// Blocks of a pool.
    pub const BLOCKS: usize = 64;

    /// Every block free.
    #[cfg(not(loom))]
    pub const fn new() -> BitPool {
        BitPool {
            used: AtomicU64::new(0),
        }
    }

    /// Every block free.
    #[cfg(loom)]
    pub fn new() -> BitPool {
        BitPool {
            used: AtomicU64::new(0),
        }
    }

    /// Claims a free block; `None` when all 64 are taken.
    pub fn claim(&self) -> Option<usize> {
        let mut used = self.used.load(Ordering::Relaxed);
        loop {
            if used == u64::MAX {
                return None;
            }
            let bit = (!used).trailing_zeros() as usize;
            match self.used.compare_exchange_weak(
                used,
                used | (1 << bit),
                Ordering::Acquire,
                Ordering::Relaxed,
            ) {
                Ok(_) => return Some(bit),
                Err(now) => used = now,
            }
        }
    }

    /// Releases block `i`, which the caller claimed.
    pub fn release(&self, i: usize) {
        self.used.fetch_and(!(1u64 << i), Ordering::Release);
    }

    /// Blocks claimed now.
    pub fn in_use(&self) -> u32 {
        self.used.load(Ordering::Relaxed).count_ones()
    }
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::BitPool;

    #[test]
    fn blocks_are_claimed_once_and_released() {
        let pool = BitPool::new();
        let claimed: Vec<usize> = (0..64).map(|_| pool.claim().unwrap()).collect();
        let mut sorted = claimed.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 64);
        assert_eq!(pool.claim(), None, "all 64 taken");
        pool.release(17);
        assert_eq!(pool.claim(), Some(17));
        assert_eq!(pool.in_use(), 64);
    }
}
