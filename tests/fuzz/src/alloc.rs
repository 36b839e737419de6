//! A global allocator that refuses, per thread, any single allocation above a limit, and
//! remembers the largest request. A refused allocation makes Rust's `handle_alloc_error` abort
//! with "memory allocation of N bytes failed": a crash for libFuzzer and a failed test binary,
//! never a silent pass. Only binaries that install it are checked:
//! ```ignore
//! #[global_allocator]
//! static A: invs_fuzz::alloc::BoundedAlloc = invs_fuzz::alloc::BoundedAlloc;
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // `const` init without a destructor: reading them never allocates.
    static LIMIT: Cell<usize> = const { Cell::new(usize::MAX) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

#[inline]
fn admit(size: usize) -> bool {
    // `try_with`: no check (rather than a panic) while the thread is being torn down.
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
    LIMIT.try_with(|l| size <= l.get()).unwrap_or(true)
}

/// Forwards to the system allocator; refuses requests above the calling thread's limit.
#[derive(Debug, Clone, Copy, Default)]
pub struct BoundedAlloc;

// SAFETY: forwards every admitted call to the system allocator unchanged; a refused one
// returns null, which `GlobalAlloc` allows for any failure.
unsafe impl GlobalAlloc for BoundedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !admit(new_size) {
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Runs `f` with every single allocation of this thread limited to `limit` bytes; returns `f`'s
/// result and the largest allocation it asked for.
pub fn with_limit<R>(limit: usize, f: impl FnOnce() -> R) -> (R, usize) {
    // The panic hook lifts the limit first: a harness that panics under a limit must report
    // its message (formatting and backtraces allocate), not abort on the report.
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let _ = LIMIT.try_with(|l| l.set(usize::MAX));
            previous(info);
        }));
    });
    let old_limit = LIMIT.with(|l| l.replace(limit));
    let old_largest = LARGEST.with(|l| l.replace(0));
    let r = f();
    LIMIT.with(|l| l.set(old_limit));
    let largest = LARGEST.with(|l| l.replace(old_largest.max(l.get())));
    (r, largest)
}

/// Whether this binary's global allocator is [`BoundedAlloc`] (otherwise limits check nothing).
pub fn installed() -> bool {
    let (_, largest) = with_limit(usize::MAX, || std::hint::black_box(vec![0u8; 4096]));
    largest >= 4096
}
