//! A global allocator for the hard-loop process: an O(1), lock-free block pool for the thread that runs the loop,
//! the system allocator for everything else, and counters that prove the loop's steady state allocates nothing.
//!
//! Why it exists: iceoryx2 0.10 allocates once on the heap for every publisher loan (`SampleMutUninit::new` →
//! `ChunkMutSharedState::new` → `Rc::new`; docs/design.md, "iceoryx2"), and rt-core loans twice a cycle (torque and
//! telemetry). glibc's fast path would usually serve that from a thread cache, but "usually" is not a bound: a
//! trim, a consolidation or a fresh arena can take a lock or an `mmap`. The alternatives were weighed:
//! - pinning iceoryx2 0.9.3 (no allocation per loan) would tie the project to an old release and its event costs;
//! - a blackboard for the command does not allocate, but a writer that died can never write again (#2008), and
//!   restarting rt-core is a fault the system must survive;
//! - so the allocation stays, and is served from here: a loan's `Rc` is a few dozen bytes, allocated and freed
//!   within the same cycle on the same thread, so a pool of [`BLOCKS`] fixed blocks in static memory (locked by
//!   `mlockall` with the rest) serves it in a handful of instructions with one CAS, without a syscall or a lock.
//!
//! Only threads that call [`enter_hard_loop`] use the pool; a request that does not fit a block, or arrives when
//! every block is taken, falls through to the system allocator and is counted in [`hard_loop_heap_allocations`], which
//! rt-core reports in its telemetry and statistics (the contract is that it stays at 0 after start-up).

use fbc_sync::bitpool::BitPool;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicU64, Ordering};

/// Size of one pool block \[bytes\]; the largest request the pool serves.
pub const BLOCK: usize = 256;
/// Number of blocks: one bit of a `u64` each, so claiming is one find-first-zero and one CAS.
pub const BLOCKS: usize = BitPool::BLOCKS;
/// Largest alignment the pool serves.
pub const BLOCK_ALIGN: usize = 64;

#[repr(C, align(64))]
struct Arena(UnsafeCell<[[u8; BLOCK]; BLOCKS]>);

// SAFETY: blocks are handed out exclusively through the `USED` bitmap; the arena itself is never read here.
unsafe impl Sync for Arena {}

static ARENA: Arena = Arena(UnsafeCell::new([[0; BLOCK]; BLOCKS]));
/// Which blocks are claimed: `fbc_sync::bitpool`, one CAS a claim (model-checked there with loom).
static USED: BitPool = BitPool::new();
static POOL_ALLOCS: AtomicU64 = AtomicU64::new(0);
static HARD_LOOP_HEAP_ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // const-initialised and without Drop: reading it never allocates or registers a destructor.
    static HARD_LOOP: Cell<bool> = const { Cell::new(false) };
}

/// Marks the calling thread as the hard loop: from now on its small allocations come from the pool and any other
/// allocation is counted.
pub fn enter_hard_loop() {
    HARD_LOOP.with(|c| c.set(true));
}

/// Heap (system) allocations made by hard-loop threads since start.
pub fn hard_loop_heap_allocations() -> u64 {
    HARD_LOOP_HEAP_ALLOCS.load(Ordering::Relaxed)
}

/// Allocations served from the pool since start.
pub fn pool_allocations() -> u64 {
    POOL_ALLOCS.load(Ordering::Relaxed)
}

/// Pool blocks in use now.
pub fn pool_blocks_in_use() -> u32 {
    USED.in_use()
}

fn on_hard_loop() -> bool {
    HARD_LOOP.try_with(Cell::get).unwrap_or(false)
}

fn arena_index(ptr: *mut u8) -> Option<usize> {
    let base = ARENA.0.get() as usize;
    let p = ptr as usize;
    (p >= base && p < base + BLOCK * BLOCKS).then(|| (p - base) / BLOCK)
}

/// The allocator; install with `#[global_allocator] static A: RtAllocator = RtAllocator;`.
pub struct RtAllocator;

// SAFETY: pool blocks are BLOCK bytes at BLOCK-multiple offsets of a 64-aligned arena, so they satisfy any layout
// with size ≤ BLOCK and align ≤ BLOCK_ALIGN; each is owned by exactly one allocation between claim and release.
// Everything else is delegated to `System` unchanged.
unsafe impl GlobalAlloc for RtAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if on_hard_loop() {
            if layout.size() <= BLOCK
                && layout.align() <= BLOCK_ALIGN
                && let Some(i) = USED.claim()
            {
                POOL_ALLOCS.fetch_add(1, Ordering::Relaxed);
                // SAFETY: i < BLOCKS, so the offset stays inside the arena.
                return unsafe { (ARENA.0.get() as *mut u8).add(i * BLOCK) };
            }
            HARD_LOOP_HEAP_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match arena_index(ptr) {
            Some(i) => USED.release(i),
            // SAFETY: not a pool block, so `System` allocated it with this layout.
            None => unsafe { System.dealloc(ptr, layout) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_are_claimed_once_and_released() {
        let a = USED.claim().unwrap();
        let b = USED.claim().unwrap();
        assert_ne!(a, b);
        USED.release(a);
        USED.release(b);
    }

    #[test]
    fn arena_addresses_are_recognised() {
        let base = ARENA.0.get() as *mut u8;
        assert_eq!(arena_index(base), Some(0));
        // SAFETY: pointer arithmetic inside the arena, not dereferenced.
        assert_eq!(arena_index(unsafe { base.add(BLOCK * 3 + 5) }), Some(3));
        let outside = Box::new(0u64);
        assert_eq!(arena_index(&*outside as *const u64 as *mut u8), None);
    }
}
