//! One message payload of every decoded type (CDR and ROS 1): actions to values, raw and
//! compressed images (JPEG, PNG) to RGB and resized, as ingest decodes them. The first byte
//! selects the type and wire.
#![no_main]

libfuzzer_sys::fuzz_target!(|input: &[u8]| {
    if let Some((&select, data)) = input.split_first() {
        let (kind, wire) = qbc_fuzz::kind_and_wire(select);
        qbc_ingest::fuzzing::message(kind, wire, data);
    }
});
