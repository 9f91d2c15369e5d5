//! Writes a folder of synthetic JPEG logs for the ingest benchmark (bench/ingest.sh):
//! `cargo run --release -p qbc-sim --example bench_logs -- DIR [LOGS] [WIDTHxHEIGHT] [DRIVES]`
//! (DRIVES per log, default 5: clean, zigzag, clean, no-stop, clean, repeated; many drives make
//! one long log, as for the memory measurement of bench/long_log.sh).

use std::path::PathBuf;

use qbc_sim::example::{Drive, ExampleOptions, write_example_with};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: bench_logs DIR [LOGS] [WIDTHxHEIGHT] [DRIVES]")?,
    );
    let logs: u64 = args.next().map_or(Ok(8), |s| s.parse())?;
    let size = args.next().unwrap_or_else(|| "320x240".into());
    let (w, h) = size.split_once('x').ok_or("size is WIDTHxHEIGHT")?;
    let size = (w.parse()?, h.parse()?);
    let per_log: usize = args.next().map_or(Ok(5), |s| s.parse())?;
    std::fs::create_dir_all(&dir)?;
    let pattern = [
        Drive::Clean,
        Drive::Zigzag,
        Drive::Clean,
        Drive::NoStop,
        Drive::Clean,
    ];
    let drives: Vec<Drive> = pattern.into_iter().cycle().take(per_log).collect();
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
