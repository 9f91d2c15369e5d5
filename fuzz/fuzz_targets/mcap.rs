//! The MCAP walk (indexed, linear, chunks) from bytes to messages.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| qbc_ingest::fuzzing::mcap(data));
