#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| pushq_fuzz::npy_file(data));
