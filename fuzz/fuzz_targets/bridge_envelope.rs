#![no_main]
//! `cargo +nightly fuzz run bridge_envelope`: see docs/fuzzing.md.

#[global_allocator]
static A: invs_fuzz::alloc::BoundedAlloc = invs_fuzz::alloc::BoundedAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    invs_fuzz::bridge_envelope(data);
});
