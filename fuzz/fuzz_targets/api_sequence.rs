//! Fuzzes sequences of C API calls on a small pool of handles, checking every status against
//! the contract for the state the call was made in.
#![no_main]

use shapemend_fuzz::Target;

libfuzzer_sys::fuzz_target!(|data: &[u8]| Target::ApiSequence.run(data));
