//! A counting global allocator for the "allocates nothing after warm-up" tests.
//!
//! Each such test is its own test binary and installs it:
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;
//! let (_, n) = invs_alloc_count::counted(|| hot_path());
//! assert_eq!(n, 0);
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // Per thread: the test harness's own threads allocate while a test runs (output capture,
    // the "running for over 60 s" timer), which a process-wide count would blame on the hot
    // path. `const` init without a destructor: using it never allocates.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: no count (rather than a panic) while the thread is being torn down.
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

/// Forwards to the system allocator and counts every `alloc` and `realloc` of the calling
/// thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

// SAFETY: forwards every call to the system allocator unchanged; only counts them.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations (including reallocations) of the calling thread since it started.
pub fn allocations() -> usize {
    ALLOCS.with(|c| c.get())
}

/// Runs `f` and returns its result with the number of allocations it made on this thread
/// (the hot paths under test are single-threaded).
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = allocations();
    let r = f();
    (r, allocations() - before)
}
