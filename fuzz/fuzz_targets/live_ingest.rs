#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| jointplan_fuzz::live_ingest(data));
