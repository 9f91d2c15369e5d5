//! A rosbag2 `metadata.yaml`: storage files and compression.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        qbc_ingest::fuzzing::rosbag2_metadata(text);
    }
});
