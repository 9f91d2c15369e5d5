//! A rosbag2 `.db3` (SQLite read through `qbc_ingest::scan`, as ingest reads it); the bytes
//! go to a temporary file, as SQLite reads only from files.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| qbc_fuzz::db3(data));
