//! Fuzzes model file bytes, as `shapemend_model_load_from_memory` gets them (also with the checksum resealed).
#![no_main]

use shapemend_fuzz::Target;

libfuzzer_sys::fuzz_target!(|data: &[u8]| Target::Model.run(data));
