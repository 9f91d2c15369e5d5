//! Writes one long ROS 2 MCAP for the memory measurement of bench/long_log.sh:
//! `cargo run --release -p qbc-ingest --example long_log -- FILE [MEGABYTES] [WIDTHxHEIGHT]`.
//!
//! A raw camera (`sensor_msgs/msg/Image`, rgb8, default 640x480, as a RealSense records it) at
//! 10 Hz and the joystick at 50 Hz: drives of 20 s, each followed by 5 s standing still, until
//! the file holds about MEGABYTES (default 2048). The pixels are a gradient under seeded noise,
//! so zstd cannot shrink the chunks and the file is as large as the frames it holds.

use std::path::PathBuf;

use qbc_ingest::Ros2McapWriter;

const T0: i64 = 1_720_000_000_000_000_000;
const TICK_NS: i64 = 20_000_000;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(
        args.next()
            .ok_or("usage: long_log FILE [MEGABYTES] [WIDTHxHEIGHT]")?,
    );
    let megabytes: u64 = args.next().map_or(Ok(2048), |s| s.parse())?;
    let size = args.next().unwrap_or_else(|| "640x480".into());
    let (w, h) = size.split_once('x').ok_or("size is WIDTHxHEIGHT")?;
    let (w, h): (u32, u32) = (w.parse()?, h.parse()?);
    let frame_bytes = w as u64 * h as u64 * 3;
    let frames = (megabytes << 20) / frame_bytes;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut out = Ros2McapWriter::create(&path)?;
    let mut rgb = vec![0u8; frame_bytes as usize];
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let (mut k, mut written) = (0i64, 0u64);
    while written < frames {
        let t = T0 + k * TICK_NS;
        // 25 s cycles: 20 s of driving, then 5 s still (the drive ends 3 s into the stop).
        let driving = (k % 1250) < 1000;
        let forward = if driving { 0.5 } else { 0.0 };
        let turn = if driving {
            0.2 * ((k as f64) * 0.01).sin() as f32
        } else {
            0.0
        };
        out.joy("/whill/states/joy", t, t, &[turn, forward])?;
        if k % 5 == 0 {
            for (i, px) in rgb.iter_mut().enumerate() {
                // xorshift64: fast, seeded noise over a horizontal gradient.
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let x = (i / 3) as u32 % w;
                *px = ((x * 255 / w) as u8).wrapping_add((state >> 56) as u8);
            }
            out.rgb8_image(
                "/camera/camera/color/image_raw",
                t + 1_000_000,
                t,
                w,
                h,
                &rgb,
            )?;
            written += 1;
        }
        k += 1;
    }
    out.finish()?;
    println!(
        "{}: {written} frames of {w}x{h} rgb8, {:.1} s",
        path.display(),
        k as f64 * TICK_NS as f64 / 1e9
    );
    Ok(())
}
