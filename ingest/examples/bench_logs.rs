//! Writes a folder of synthetic JPEG logs for the ingest benchmark (bench/ingest.sh):
//! `cargo run --release -p qbc-ingest --example bench_logs -- DIR [LOGS] [WIDTHxHEIGHT]`.

use std::path::PathBuf;

use qbc_ingest::example::{Drive, ExampleOptions, write_example_with};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: bench_logs DIR [LOGS] [WIDTHxHEIGHT]")?,
    );
    let logs: u64 = args.next().map_or(Ok(8), |s| s.parse())?;
    let size = args.next().unwrap_or_else(|| "320x240".into());
    let (w, h) = size.split_once('x').ok_or("size is WIDTHxHEIGHT")?;
    let size = (w.parse()?, h.parse()?);
    std::fs::create_dir_all(&dir)?;
    let drives = [
        Drive::Clean,
        Drive::Zigzag,
        Drive::Clean,
        Drive::NoStop,
        Drive::Clean,
    ];
    for seed in 0..logs {
        let path = dir.join(format!("drive_{seed:03}.mcap"));
        let log = write_example_with(&path, &drives, ExampleOptions { size, seed })?;
        println!(
            "{}: {} camera frames, {} joystick messages",
            path.display(),
            log.frames,
            log.actions
        );
    }
    Ok(())
}
