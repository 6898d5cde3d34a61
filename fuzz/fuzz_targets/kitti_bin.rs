#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| scancov::fuzzing::kitti_bin_scan(data));
