#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| scancov::fuzzing::predict_request(data));
