#![no_main]
//! `cargo +nightly fuzz run msg_fl_upload`: see docs/fuzzing.md.

#[global_allocator]
static A: invs_fuzz::alloc::BoundedAlloc = invs_fuzz::alloc::BoundedAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    invs_fuzz::msg_fl_upload(data);
});
