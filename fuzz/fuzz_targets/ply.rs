//! Fuzz target `ply`: see `fuzz/harness.rs` for what it feeds to meshlight.
#![no_main]

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = harness::ply(data);
});
