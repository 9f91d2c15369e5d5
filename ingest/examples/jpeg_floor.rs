//! The JPEG decode floor of an ingest, and what scaled decoding does to the pixels
//! (bench/ingest.sh): `cargo run --release -p qbc-ingest --example jpeg_floor -- DATASET`.
//!
//! Reads back the JPEG frames a dataset kept from its source logs, then on one core
//! - times libjpeg-turbo decoding them alone, at full size and at the DCT scale
//!   `JpegDecode::Scaled` picks for the stored size (the best of 3 passes), on one core and on
//!   all cores at once: the floor of an ingest is the scaled one-core time divided by the cores
//!   (or, what the machine really gives, the all-cores time);
//! - times, on one core, each step qbc takes for a kept frame (the scaled decode with the area
//!   resize, the resize alone, the PNG encode and the histogram): what an ingest costs
//!   beyond the floor;
//! - compares each frame as `--full-jpeg-decode` stores it with the default (scaled) one:
//!   the mean absolute difference per image over all channels, and the largest single value.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::time::Instant;

use qbc_ingest::image::{JpegDecode, compressed_frame, compressed_to_rgb, jpeg_scale, resize_area};
use qbc_ingest::msg::{self, CompressedImageMsg};
use qbc_schemas::Dataset;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = std::env::args().nth(1).ok_or("usage: jpeg_floor DATASET")?;
    let ds = Dataset::open(Path::new(&root))?;
    let (h, w) = ds
        .info
        .image_size()
        .ok_or("the dataset has no image size")?;
    let size = (w, h);
    // The kept frames' log times, per source log and topic.
    let mut kept: BTreeMap<(String, String), HashSet<i64>> = BTreeMap::new();
    for (e, s) in ds.episodes.iter().zip(&ds.sources) {
        let times = kept
            .entry((s.file.clone(), s.image_topic.clone()))
            .or_default();
        times.extend(ds.frames(e.episode_index)?.iter().map(|r| r.log_time_ns));
    }
    let mut messages: Vec<(msg::Wire, Vec<u8>)> = Vec::new();
    for ((file, topic), times) in &kept {
        let log = qbc_ingest::open(Path::new(file))?;
        qbc_ingest::scan(&log, &|t| &t.name == topic, &mut |t, time, data| {
            if times.contains(&time) {
                messages.push((t.wire.unwrap_or(msg::Wire::Cdr), data.to_vec()));
            }
            Ok(())
        })?;
    }
    let jpegs = (messages.iter())
        .map(|(wire, data)| Ok(msg::compressed_image(data, *wire)?.data.to_vec()))
        .collect::<Result<Vec<_>, Box<dyn std::error::Error>>>()?;
    let first = jpegs.first().ok_or("no JPEG frame found in the sources")?;
    let header = turbojpeg::read_header(first)?;
    let (w, h) = (header.width as u32, header.height as u32);
    let scale = jpeg_scale(w, h, size, JpegDecode::Scaled);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "{} kept JPEG frames of {w}x{h}, stored at {}x{}; {cores} cores",
        jpegs.len(),
        size.0,
        size.1
    );
    for factor in [turbojpeg::ScalingFactor::ONE, scale] {
        let out = header.scaled(factor);
        let decode_all = |frames: &[Vec<u8>]| -> Result<(), turbojpeg::Error> {
            let mut tj = turbojpeg::Decompressor::new()?;
            tj.set_scaling_factor(factor)?;
            let mut pixels = vec![0u8; 3 * out.width * out.height];
            for j in frames {
                let image = turbojpeg::Image {
                    pixels: &mut pixels[..],
                    width: out.width,
                    pitch: 3 * out.width,
                    height: out.height,
                    format: turbojpeg::PixelFormat::RGB,
                };
                tj.decompress(j, image)?;
            }
            Ok(())
        };
        let (mut one, mut all) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..3 {
            let t0 = Instant::now();
            decode_all(&jpegs)?;
            one = one.min(t0.elapsed().as_secs_f64());
            // Every core at once, each on its own share: what the cores really give together
            // (two virtual cores need not be two physical ones).
            let t0 = Instant::now();
            let share = jpegs.len().div_ceil(cores);
            std::thread::scope(|s| {
                let workers: Vec<_> = (jpegs.chunks(share))
                    .map(|part| s.spawn(move || decode_all(part)))
                    .collect();
                workers
                    .into_iter()
                    .try_for_each(|w| w.join().expect("decoder thread"))
            })?;
            all = all.min(t0.elapsed().as_secs_f64());
        }
        println!(
            "libjpeg-turbo decode at {factor} ({}x{}): {:.3} ms per frame on one core, \
             {one:.3} s for all; / {cores} cores = {:.3} s; on {cores} cores at once {all:.3} s",
            out.width,
            out.height,
            1e3 * one / jpegs.len() as f64,
            one / cores as f64,
        );
    }
    let messages: Vec<CompressedImageMsg<'_>> = (jpegs.iter())
        .map(|j| CompressedImageMsg {
            stamp_ns: 0,
            format: "jpeg",
            data: j,
        })
        .collect();
    // Each step over every frame, the best of 3 passes; each step's input made before.
    let best_of_3 = |step: &mut dyn FnMut() -> Result<(), String>| -> Result<f64, String> {
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t0 = Instant::now();
            step()?;
            best = best.min(t0.elapsed().as_secs_f64());
        }
        Ok(best)
    };
    let mut frames = Vec::new();
    let decode_resize = best_of_3(&mut || {
        frames = (messages.iter())
            .map(|m| compressed_frame(m, size, JpegDecode::Scaled))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(())
    })?;
    // The resize alone, over a few frames again and again (their pixels stay in cache, as a
    // frame just decoded is).
    let decoded = (messages.iter().take(64))
        .map(|m| compressed_to_rgb(m, size, JpegDecode::Scaled))
        .collect::<Result<Vec<_>, _>>()?;
    let resize = best_of_3(&mut || {
        for rgb in decoded.iter().cycle().take(messages.len()) {
            std::hint::black_box(resize_area(rgb, size.0, size.1));
        }
        Ok(())
    })?;
    let png = best_of_3(&mut || {
        for f in &frames {
            qbc_schemas::encode_png(&f.data, f.width, f.height).map_err(|e| e.to_string())?;
        }
        Ok(())
    })?;
    let histogram = best_of_3(&mut || {
        for f in &frames {
            std::hint::black_box(qbc_schemas::stats::Histogram::of(&f.data));
        }
        Ok(())
    })?;
    let ms = |t: f64| 1e3 * t / jpegs.len() as f64;
    println!(
        "qbc's steps of a kept frame on one core, ms per frame: scaled decode and area resize \
         {:.4} (of which the resize {:.4}), PNG encode {:.4}, histogram {:.4}",
        ms(decode_resize),
        ms(resize),
        ms(png),
        ms(histogram)
    );

    let (mut means, mut worst) = (Vec::with_capacity(jpegs.len()), 0u8);
    for msg in &messages {
        let full = compressed_frame(msg, size, JpegDecode::Full)?;
        let scaled = compressed_frame(msg, size, JpegDecode::Scaled)?;
        let diffs = full
            .data
            .iter()
            .zip(&scaled.data)
            .map(|(a, b)| a.abs_diff(*b));
        let (sum, max) = diffs.fold((0u64, 0u8), |(s, m), d| (s + u64::from(d), m.max(d)));
        means.push(sum as f64 / full.data.len() as f64);
        worst = worst.max(max);
    }
    let mean = means.iter().sum::<f64>() / means.len() as f64;
    let max_mean = means.iter().copied().fold(0.0, f64::max);
    println!(
        "scaled ({scale}) vs full decode, both area-resized to {}x{}: mean |difference| \
         {mean:.3} levels, largest per-image mean {max_mean:.3}, largest single value {worst}",
        size.0, size.1
    );
    Ok(())
}
