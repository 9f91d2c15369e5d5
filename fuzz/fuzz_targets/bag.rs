//! The ROS 1 bag record and connection-header walk from bytes to messages.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| qbc_ingest::fuzzing::bag(data));
