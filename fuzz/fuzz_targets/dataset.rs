//! The dataset reader: a small valid dataset with one of its files (selected by the first
//! byte: `info.json`, `meta/episodes`, a data file, `stats.json`) replaced by the input, then
//! opened, validated and every frame decoded.
#![no_main]

libfuzzer_sys::fuzz_target!(|input: &[u8]| qbc_fuzz::dataset(input));
