//! fbc's lock-free primitives, each with the handles that make its contract a matter of types.
//!
//! - [`spsc`]: a bounded single-producer, single-consumer ring of values (the hard loop's events to its reporter).
//! - [`triple`]: a triple buffer, one writer and one reader, newest wins (validated plans to the hard loop).
//! - [`bitpool`]: a claim of one of 64 blocks with one CAS, and its release (the hard loop's allocator).
//!
//! The ring and the buffer are split into a producer (writer) and a consumer (reader) by `split(&mut self)`: the
//! handles borrow the shared state, are neither `Clone` nor `Copy`, and their operations take `&mut self`, so safe
//! code cannot make a second producer or consumer of the same ring, and a handle cannot be used from two threads at
//! once. That is what the `unsafe impl Sync`s below rely on, and what the loom models (`tests/loom.rs`, run by
//! `.ci/run` with `--cfg loom`) check every interleaving of.

pub mod bitpool;
pub mod spsc;
pub mod triple;

/// The atomics and the cell, from loom under `--cfg loom`, from std otherwise.
mod sync {
    #[cfg(loom)]
    pub use loom::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
    #[cfg(not(loom))]
    pub use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

    /// An `UnsafeCell` with loom's access API, so that loom can check each access against the others.
    #[cfg(loom)]
    pub use loom::cell::UnsafeCell;

    #[cfg(not(loom))]
    #[derive(Debug)]
    pub struct UnsafeCell<T>(std::cell::UnsafeCell<T>);

    #[cfg(not(loom))]
    impl<T> UnsafeCell<T> {
        pub const fn new(v: T) -> Self {
            UnsafeCell(std::cell::UnsafeCell::new(v))
        }

        /// Calls `f` with a pointer to read through.
        #[inline(always)]
        pub fn with<R>(&self, f: impl FnOnce(*const T) -> R) -> R {
            f(self.0.get())
        }

        /// Calls `f` with a pointer to write through.
        #[inline(always)]
        pub fn with_mut<R>(&self, f: impl FnOnce(*mut T) -> R) -> R {
            f(self.0.get())
        }
    }
}
