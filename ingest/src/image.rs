//! Camera images to RGB8 at the dataset size: decoding, colour conversion and area resizing.

use crate::msg::{CompressedImageMsg, ImageMsg};
use serde::{Deserialize, Serialize};

/// Largest width or height of a compressed camera frame accepted.
const MAX_SIDE: u32 = 8192;
/// Largest decoding allocation for one compressed frame.
const MAX_DECODED_BYTES: u64 = 256 << 20;

/// An RGB8 image, interleaved.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width * 3` bytes.
    pub data: Vec<u8>,
}

/// Converts a raw `sensor_msgs/Image` to RGB8. Rejects data shorter than `height * step`.
pub fn raw_to_rgb(msg: &ImageMsg<'_>) -> Result<Rgb, String> {
    let (w, h) = (msg.width as usize, msg.height as usize);
    let bpp = match msg.encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        other => return Err(format!("unsupported image encoding {other:?}")),
    };
    let step = msg.step as usize;
    if w == 0 || h == 0 {
        return Err(format!("empty image {w}x{h}"));
    }
    // As for JPEG and PNG: a frame past these sides would cost its resize plan ~50 bytes a
    // column and its RGB copy 3 a pixel, from a message that need not hold them all.
    if msg.width > MAX_SIDE || msg.height > MAX_SIDE {
        return Err(format!(
            "image of {w}x{h} pixels: each side must be 1 to {MAX_SIDE}"
        ));
    }
    if step < w * bpp {
        return Err(format!("step {step} is less than width {w} x {bpp} bytes"));
    }
    let need = h.checked_mul(step).ok_or("image size overflows")?;
    if msg.data.len() < need {
        return Err(format!(
            "image data is {} bytes, height x step needs {need}",
            msg.data.len()
        ));
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in msg.data[..need].chunks_exact(step) {
        let row = &row[..w * bpp];
        match msg.encoding {
            "rgb8" => out.extend_from_slice(row),
            "bgr8" => row
                .chunks_exact(3)
                .for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            "rgba8" => row
                .chunks_exact(4)
                .for_each(|p| out.extend_from_slice(&p[..3])),
            "bgra8" => row
                .chunks_exact(4)
                .for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            "mono8" | "8UC1" => row
                .iter()
                .for_each(|v| out.extend_from_slice(&[*v, *v, *v])),
            _ => row.chunks_exact(2).for_each(|p| {
                let v = if msg.is_bigendian { p[0] } else { p[1] };
                out.extend_from_slice(&[v, v, v]);
            }),
        }
    }
    Ok(Rgb {
        width: w as u32,
        height: h as u32,
        data: out,
    })
}

/// How a JPEG camera frame is decoded before the area resize to the stored size.
///
/// `Scaled` (the default) lets libjpeg-turbo scale in the DCT domain, so a 640x480 frame stored
/// at 96x96 is decoded straight to 160x120 and its inverse DCT and colour conversion do a
/// sixteenth of the work; the result differs from `Full` by a fraction of a grey level on
/// average (README, "Images"). `Full` decodes every pixel, as most other tools do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JpegDecode {
    /// The smallest of 1/8, 1/4, 1/2 and 1 that still covers the stored size, then area.
    #[default]
    Scaled,
    /// Full size, then area.
    Full,
}

/// Largest pixel buffer a thread keeps for its next decode (a 1080p RGB frame).
const SPARE_MAX_BYTES: usize = 1920 * 1080 * 3;

/// Progressive scans accepted in one JPEG: a real camera writes baseline frames and a
/// progressive file has about ten, while a crafted one can ask libjpeg for thousands.
const MAX_SCANS: u32 = 64;

thread_local! {
    /// One libjpeg-turbo decompressor per thread: creating one costs more than a small decode.
    static DECOMPRESSOR: std::cell::RefCell<Option<turbojpeg::Decompressor>> =
        const { std::cell::RefCell::new(None) };
    /// A decoded frame's pixel buffer, given back for the thread's next decode.
    static SPARE_PIXELS: std::cell::Cell<Vec<u8>> = const { std::cell::Cell::new(Vec::new()) };
}

/// The DCT scale `decode` picks for a `width x height` JPEG stored at `cover`: the largest
/// reduction whose output still covers `cover` in both directions.
pub fn jpeg_scale(
    width: u32,
    height: u32,
    cover: (u32, u32),
    decode: JpegDecode,
) -> turbojpeg::ScalingFactor {
    use turbojpeg::ScalingFactor as F;
    let covers = |f: &F| {
        f.scale(width as usize) >= cover.0 as usize && f.scale(height as usize) >= cover.1 as usize
    };
    match decode {
        JpegDecode::Full => F::ONE,
        JpegDecode::Scaled => [F::ONE_EIGHTH, F::ONE_QUARTER, F::ONE_HALF]
            .into_iter()
            .find(covers)
            .unwrap_or(F::ONE),
    }
}

/// Bytes per pixel of a JPEG's frame that one decode may hold: the RGB output and, for a
/// multi-scan file (progressive, or sequential with one scan per component), every DCT
/// coefficient, two bytes per sample. The header does not say whether a sequential file has
/// several scans, so every JPEG is bounded as if it had.
const JPEG_BYTES_PER_PIXEL: u64 = 3 + 6;

/// Whether `data` holds a start-of-frame marker (SOF0-SOF15 but DHT, JPG and DAC). Without
/// one (tables only, or a stream cut inside its header) libjpeg's header call succeeds and
/// reports the previous frame's size. A marker cannot occur inside entropy-coded data (0xFF is
/// stuffed as FF 00 there), so scanning the bytes finds it; libjpeg-turbo has no call for it.
fn has_frame_header(data: &[u8]) -> bool {
    data.windows(2)
        .any(|w| w[0] == 0xFF && matches!(w[1], 0xC0..=0xCF) && !matches!(w[1], 0xC4 | 0xC8 | 0xCC))
}

/// Decodes a JPEG with libjpeg-turbo at the scale `decode` picks for `cover`. Bounded by the
/// header before anything is allocated: sides up to `MAX_SIDE`, `JPEG_BYTES_PER_PIXEL` per
/// pixel within `MAX_DECODED_BYTES`. A warning (a truncated or damaged stream) is an error.
fn decode_jpeg(data: &[u8], cover: (u32, u32), decode: JpegDecode) -> Result<Rgb, String> {
    if !has_frame_header(data) {
        return Err("JPEG without a frame header (SOF marker)".into());
    }
    DECOMPRESSOR.with(|cell| {
        let mut tj = match cell.borrow_mut().take() {
            Some(tj) => tj,
            None => turbojpeg::Decompressor::new().map_err(|e| e.to_string())?,
        };
        let decoded = decode_with(&mut tj, data, cover, decode);
        // After an error libjpeg may leave the handle inside the stream it gave up on (the
        // next frame's header would read as "two SOI markers"): only a handle that finished
        // a frame is kept for the next.
        if decoded.is_ok() {
            *cell.borrow_mut() = Some(tj);
        }
        decoded
    })
}

fn decode_with(
    tj: &mut turbojpeg::Decompressor,
    data: &[u8],
    cover: (u32, u32),
    decode: JpegDecode,
) -> Result<Rgb, String> {
    let header = tj.read_header(data).map_err(|e| e.to_string())?;
    let (w, h) = (header.width as u64, header.height as u64);
    if w == 0 || h == 0 || w > u64::from(MAX_SIDE) || h > u64::from(MAX_SIDE) {
        return Err(format!(
            "JPEG of {w}x{h} pixels: each side must be 1 to {MAX_SIDE}"
        ));
    }
    if w * h * JPEG_BYTES_PER_PIXEL > MAX_DECODED_BYTES {
        return Err(format!(
            "JPEG of {w}x{h} pixels may need {} MiB to decode, more than the {} MiB allowed",
            (w * h * JPEG_BYTES_PER_PIXEL) >> 20,
            MAX_DECODED_BYTES >> 20
        ));
    }
    if matches!(
        header.colorspace,
        turbojpeg::Colorspace::CMYK | turbojpeg::Colorspace::YCCK
    ) {
        return Err("CMYK JPEG frames are not supported".into());
    }
    // libjpeg scales lossless JPEGs only at 1/1.
    let decode = if header.is_lossless {
        JpegDecode::Full
    } else {
        decode
    };
    let scale = jpeg_scale(w as u32, h as u32, cover, decode);
    tj.set_scaling_factor(scale).map_err(|e| e.to_string())?;
    tj.set_scan_limit(MAX_SCANS).map_err(|e| e.to_string())?;
    let header = header.scaled(scale);
    // The buffer of a frame `compressed_frame` is done with: same-size frames then decode
    // without allocating or clearing one.
    let mut pixels = SPARE_PIXELS.take();
    pixels.resize(3 * header.width * header.height, 0);
    let mut image = turbojpeg::Image {
        pixels,
        width: header.width,
        pitch: 3 * header.width,
        height: header.height,
        format: turbojpeg::PixelFormat::RGB,
    };
    tj.decompress(data, image.as_deref_mut())
        .map_err(|e| e.to_string())?;
    Ok(Rgb {
        width: header.width as u32,
        height: header.height as u32,
        data: image.pixels,
    })
}

/// Decodes a `sensor_msgs/CompressedImage` to cover `cover` (a JPEG at the scale `decode`
/// picks; a PNG at full size). The bytes are decoded as what they are (JPEG or PNG by magic):
/// RealSense writes the format `"rgb8; jpeg compressed bgr8"` for plain JPEG.
pub fn compressed_to_rgb(
    msg: &CompressedImageMsg<'_>,
    cover: (u32, u32),
    decode: JpegDecode,
) -> Result<Rgb, String> {
    let format = image::guess_format(msg.data)
        .map_err(|_| format!("format {:?}: bytes are neither JPEG nor PNG", msg.format))?;
    match format {
        image::ImageFormat::Jpeg => decode_jpeg(msg.data, cover, decode)
            .map_err(|e| format!("format {:?}: {e}", msg.format)),
        image::ImageFormat::Png => decode_png(msg),
        _ => Err(format!(
            "format {:?}: {format:?} images are not supported",
            msg.format
        )),
    }
}

/// A PNG camera frame through the `image` crate, bounded like a JPEG.
fn decode_png(msg: &CompressedImageMsg<'_>) -> Result<Rgb, String> {
    // A few header bytes can claim a gigapixel image: bound what one camera frame may allocate.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    let mut reader =
        image::ImageReader::with_format(std::io::Cursor::new(msg.data), image::ImageFormat::Png);
    reader.limits(limits);
    let img = reader
        .decode()
        .map_err(|e| format!("format {:?}: {e}", msg.format))?;
    let rgb = img.into_rgb8();
    let (width, height) = rgb.dimensions();
    Ok(Rgb {
        width,
        height,
        data: rgb.into_raw(),
    })
}

/// A compressed camera frame as the dataset stores it: decoded (`decode`) and area-resized to
/// `size`. Ingest and the simulator's closed loop both make frames with this one function.
pub fn compressed_frame(
    msg: &CompressedImageMsg<'_>,
    size: (u32, u32),
    decode: JpegDecode,
) -> Result<Rgb, String> {
    let rgb = compressed_to_rgb(msg, size, decode)?;
    let frame = resize_area(&rgb, size.0, size.1);
    // A rare huge frame's buffer is not kept for the rest of the log.
    if rgb.data.capacity() <= SPARE_MAX_BYTES {
        SPARE_PIXELS.set(rgb.data);
    }
    Ok(frame)
}

/// For each output pixel along one axis, the source pixels it covers and their weights: the
/// exact fractional overlap of the output pixel's footprint, so each output is the mean of the
/// source area it covers (OpenCV's `INTER_AREA`; the `image` crate has no area filter).
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut w = Vec::new();
            let mut i = lo.floor() as usize;
            while (i as f64) < hi && i < src {
                let overlap = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                if overlap > 0.0 {
                    w.push((i, (overlap / scale) as f32));
                }
                i += 1;
            }
            w
        })
        .collect()
}

/// `area_weights` laid out for a tight loop: output `o` is `Σ_t weights[o * taps + t] ·
/// source[first[o] + t]`, every output with the same number of taps (zero-padded, the window
/// moved inside the source at its far edge).
struct Taps {
    first: Vec<usize>,
    taps: usize,
    weights: Vec<f32>,
    /// The weights of outputs `2k` and `2k + 1` side by side for [`horizontal_pairs`]: at
    /// `(k * taps + t) * 8`, tap `t` of the first four times, then of the second four times.
    #[cfg(target_arch = "x86_64")]
    pair_weights: Vec<f32>,
}

impl Taps {
    fn area(src: usize, dst: usize) -> Taps {
        let sparse = area_weights(src, dst);
        let taps = sparse.iter().map(Vec::len).max().unwrap_or(1).min(src);
        let mut first = Vec::with_capacity(dst);
        let mut weights = vec![0f32; dst * taps];
        for (o, w) in sparse.iter().enumerate() {
            let start = w.first().map_or(0, |(i, _)| *i).min(src - taps);
            for &(i, x) in w {
                weights[o * taps + i - start] = x;
            }
            first.push(start);
        }
        #[cfg(target_arch = "x86_64")]
        let pair_weights = (weights.chunks_exact(2 * taps))
            .flat_map(|pair| {
                let (a, b) = pair.split_at(taps);
                (0..taps).flat_map(move |t| [[a[t]; 4], [b[t]; 4]].into_iter().flatten())
            })
            .collect();
        Taps {
            first,
            taps,
            weights,
            #[cfg(target_arch = "x86_64")]
            pair_weights,
        }
    }
}

/// Resizes RGB8 to `width x height` by area averaging (upscaling repeats pixels).
///
/// Separable, vertical pass first: each output row is a weighted sum of whole source rows (a
/// contiguous loop the compiler vectorises), then each output pixel a weighted sum of a fixed
/// number of neighbouring pixels of that row. Both passes use the exact weights of
/// `area_weights`, so the result is the true area mean (to f32 rounding), as OpenCV's
/// `INTER_AREA` and unlike a box filter sampled at pixel centres (Pillow's `BOX`).
pub fn resize_area(img: &Rgb, width: u32, height: u32) -> Rgb {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        return unsafe { resize_area_avx2(img, width, height) };
    }
    resize_area_portable(img, width, height)
}

/// `resize_area` compiled for AVX2 + FMA: the vertical pass vectorised 8 wide (the release
/// build targets baseline x86-64, SSE2), the horizontal one two pixels a vector.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn resize_area_avx2(img: &Rgb, width: u32, height: u32) -> Rgb {
    resize_area_with(img, width, height, |acc, tx, out| match tx.taps {
        // Constant tap counts unroll the loop over taps; 160 -> 96 has 3.
        2 => horizontal_pairs::<2>(acc, tx, out),
        3 => horizontal_pairs::<3>(acc, tx, out),
        4 => horizontal_pairs::<4>(acc, tx, out),
        _ => horizontal(acc, &tx.first, &tx.weights, tx.taps, out),
    })
}

/// `resize_area` on any CPU.
fn resize_area_portable(img: &Rgb, width: u32, height: u32) -> Rgb {
    resize_area_with(img, width, height, |acc, tx, out| match tx.taps {
        2 => horizontal(acc, &tx.first, &tx.weights, 2, out),
        3 => horizontal(acc, &tx.first, &tx.weights, 3, out),
        taps => horizontal(acc, &tx.first, &tx.weights, taps, out),
    })
}

/// The resize, with `horizontal(acc, tx, out)` the horizontal pass of one row.
#[inline(always)]
fn resize_area_with(
    img: &Rgb,
    width: u32,
    height: u32,
    horizontal: impl Fn(&[f32], &Taps, &mut [f32]),
) -> Rgb {
    let (sw, sh, dw, dh) = (
        img.width as usize,
        img.height as usize,
        width as usize,
        height as usize,
    );
    if (sw, sh) == (dw, dh) {
        return img.clone();
    }
    if sw == 0 || sh == 0 || dw == 0 || dh == 0 {
        // Nothing to average from, or nothing to fill: an empty (or black) image.
        return Rgb {
            width,
            height,
            data: vec![0; dw * dh * 3],
        };
    }
    // The plan is taken out of the thread-local and put back after, so that the loops below
    // are compiled inside this (possibly AVX2) function, not in a closure of `LocalKey::with`.
    let sizes = (sw, sh, dw, dh);
    let mut p = (RESIZE_PLAN.take())
        .filter(|p| p.sizes == sizes)
        .unwrap_or_else(|| ResizePlan::new(sizes));
    let row_len = sw * 3;
    let mut out = Vec::with_capacity(dh * dw * 3);
    for weights in &p.wy {
        // The first source row sets the sums (no clearing pass), the others add to them;
        // every output row covers at least one source row.
        debug_assert!(!weights.is_empty());
        for (k, &(sy, w)) in weights.iter().enumerate() {
            let row = &img.data[sy * row_len..(sy + 1) * row_len];
            let sums = p.acc.iter_mut().zip(row);
            match k {
                0 => sums.for_each(|(a, &v)| *a = w * v as f32),
                _ => sums.for_each(|(a, &v)| *a += w * v as f32),
            }
        }
        horizontal(&p.acc, &p.tx, &mut p.sums);
        out.extend(p.sums[..dw * 3].iter().map(|v| to_u8(*v)));
    }
    RESIZE_PLAN.set(Some(p));
    Rgb {
        width,
        height,
        data: out,
    }
}

thread_local! {
    /// The last resize's weights and buffers: a camera's frames all have one size.
    static RESIZE_PLAN: std::cell::Cell<Option<ResizePlan>> = const { std::cell::Cell::new(None) };
}

/// The weights of an `sw x sh -> dw x dh` area resize and its row buffers.
struct ResizePlan {
    sizes: (usize, usize, usize, usize),
    tx: Taps,
    wy: Vec<Vec<(usize, f32)>>,
    /// One output row's vertical sums over the source width (`sw * 3`, and one of padding).
    acc: Vec<f32>,
    /// One output row before rounding (`dw * 3`, and one of padding).
    sums: Vec<f32>,
}

impl ResizePlan {
    fn new(sizes: (usize, usize, usize, usize)) -> ResizePlan {
        let (sw, sh, dw, dh) = sizes;
        ResizePlan {
            sizes,
            tx: Taps::area(sw, dw),
            wy: area_weights(sh, dh),
            // One more than a row: the horizontal pass reads pixels four values at a time.
            acc: vec![0.0; sw * 3 + 1],
            sums: vec![0.0; dw * 3 + 1],
        }
    }
}

/// The horizontal pass of one row: each output pixel a weighted sum of `taps` neighbouring
/// pixels of `acc`. A pixel is read and written as four values, its three and the next one's
/// first (ignored on reading; on writing, overwritten by the next pixel; both `acc` and `out`
/// have one value of padding at their end), so that each tap is one 4-wide multiply and add
/// that stays in a register: written as three values, the sums were kept apart, lane by lane.
/// Inlined with a constant `taps`, the tap loop unrolls.
#[inline(always)]
fn horizontal(acc: &[f32], first: &[usize], weights: &[f32], taps: usize, out: &mut [f32]) {
    let columns = first.iter().zip(weights.chunks_exact(taps));
    for (o, (&first, weights)) in columns.enumerate() {
        // One bounds check a pixel: with `taps` constant the window's length is known, and
        // so are the reads inside it.
        let window = &acc[first * 3..first * 3 + taps * 3 + 1];
        let mut sum = [0f32; 4];
        for (t, &w) in weights.iter().enumerate().take(taps) {
            let s = &window[t * 3..t * 3 + 4];
            for c in 0..4 {
                sum[c] += w * s[c];
            }
        }
        out[o * 3..o * 3 + 4].copy_from_slice(&sum);
    }
}

/// [`horizontal`] two output pixels at a time, one in each half of an AVX vector: the same
/// multiplies and adds in the same order, so the same bytes (a test compares the two). Written
/// with intrinsics because the compiler keeps each pixel in a vector of its own: this takes
/// 155 000 fewer instructions of the 438 000 that a 160x120 -> 96x96 frame took (callgrind).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn horizontal_pairs<const TAPS: usize>(acc: &[f32], tx: &Taps, out: &mut [f32]) {
    use std::arch::x86_64::{
        _mm_storeu_ps, _mm256_add_ps, _mm256_castps256_ps128, _mm256_extractf128_ps,
        _mm256_loadu_ps, _mm256_loadu2_m128, _mm256_mul_ps, _mm256_setzero_ps,
    };
    let taps = TAPS;
    let pairs = tx.first.len() / 2;
    let columns = (tx.first.chunks_exact(2)).zip(tx.pair_weights.chunks_exact(8 * taps));
    for (k, (first, weights)) in columns.enumerate() {
        // Each window as long as its reads: with `taps` constant, no bounds check inside.
        let a = &acc[first[0] * 3..first[0] * 3 + taps * 3 + 1];
        let b = &acc[first[1] * 3..first[1] * 3 + taps * 3 + 1];
        let mut sum = _mm256_setzero_ps();
        for t in 0..taps {
            let (sa, sb, w) = (
                &a[t * 3..t * 3 + 4],
                &b[t * 3..t * 3 + 4],
                &weights[t * 8..t * 8 + 8],
            );
            // SAFETY: `sa` and `sb` hold four f32 and `w` eight, all that the loads read.
            let (v, w) = unsafe {
                (
                    _mm256_loadu2_m128(sb.as_ptr(), sa.as_ptr()),
                    _mm256_loadu_ps(w.as_ptr()),
                )
            };
            sum = _mm256_add_ps(sum, _mm256_mul_ps(w, v));
        }
        // The first pixel's fourth value is overwritten by the second pixel's first.
        let o = out[k * 6..k * 6 + 7].as_mut_ptr();
        // SAFETY: `o` points at seven f32: the stores write four from the first and four
        // from the fourth.
        unsafe {
            _mm_storeu_ps(o, _mm256_castps256_ps128(sum));
            _mm_storeu_ps(o.add(3), _mm256_extractf128_ps::<1>(sum));
        }
    }
    // An odd last pixel, alone.
    let (first, weights) = (&tx.first[2 * pairs..], &tx.weights[2 * pairs * taps..]);
    horizontal(acc, first, weights, taps, &mut out[6 * pairs..]);
}

/// Rounds a convex combination of bytes (within [0, 255]) to the nearest byte, ties to even.
/// Adding 2^23 leaves the rounded integer in the low mantissa bits, so no float-to-int cast
/// (which Rust saturates and checks for NaN, at several times the cost) is needed.
#[inline(always)]
fn to_u8(v: f32) -> u8 {
    debug_assert!((-0.5..255.5).contains(&v), "{v} is not a mean of bytes");
    (v + 8_388_608.0).to_bits() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resize_averages_blocks_exactly() {
        // 4x2 -> 2x1: each output is the mean of a 2x2 block.
        let data = vec![
            0, 0, 0, 10, 10, 10, 100, 100, 100, 200, 200, 200, //
            20, 20, 20, 30, 30, 30, 50, 50, 50, 250, 250, 250,
        ];
        let out = resize_area(
            &Rgb {
                width: 4,
                height: 2,
                data,
            },
            2,
            1,
        );
        assert_eq!(out.data, vec![15, 15, 15, 150, 150, 150]);
    }

    #[test]
    fn area_resize_is_the_area_mean_at_any_size() {
        for (sw, sh, dw, dh) in [
            (7, 5, 3, 2),
            (160, 120, 96, 96),
            (5, 3, 11, 7),
            (1, 1, 4, 4),
        ] {
            let img = Rgb {
                width: sw,
                height: sh,
                data: (0..sw * sh * 3).map(|i| (i * 37 % 253) as u8).collect(),
            };
            let out = resize_area(&img, dw, dh);
            // The definition: a double sum over the two axes' weights.
            let (wx, wy) = (
                area_weights(sw as usize, dw as usize),
                area_weights(sh as usize, dh as usize),
            );
            for (y, ry) in wy.iter().enumerate() {
                for (x, rx) in wx.iter().enumerate() {
                    for c in 0..3 {
                        let mut v = 0f64;
                        for &(sy, a) in ry {
                            for &(sx, b) in rx {
                                let i = (sy * sw as usize + sx) * 3 + c;
                                v += f64::from(a) * f64::from(b) * f64::from(img.data[i]);
                            }
                        }
                        let got = out.data[(y * dw as usize + x) * 3 + c];
                        assert!(
                            (f64::from(got) - v).abs() <= 0.51,
                            "{sw}x{sh}->{dw}x{dh} at {x},{y}: {got} vs {v}"
                        );
                    }
                }
            }
        }
    }

    /// White stays white and black black (the rounding has no headroom past 255), and a
    /// thread's kept resize plan serves the next frame of the size and is replaced for another.
    #[test]
    fn flat_frames_stay_flat_through_a_reused_plan() {
        for (sw, sh, dw, dh) in [(160, 120, 96, 96), (160, 120, 96, 96), (7, 5, 3, 2)] {
            for v in [0u8, 255, 128] {
                let img = Rgb {
                    width: sw,
                    height: sh,
                    data: vec![v; (sw * sh * 3) as usize],
                };
                let out = resize_area(&img, dw, dh);
                assert!(out.data.iter().all(|p| *p == v), "{sw}x{sh} of {v}");
            }
        }
    }

    /// The AVX2 resize and the portable one give the same bytes, for every tap count from 1 to
    /// 8 (in brackets: horizontal, vertical) and odd and even widths.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_resize_is_the_portable_one_to_the_byte() {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return;
        }
        for (sw, sh, dw, dh) in [
            (160, 120, 96, 96), // (3, 2)
            (320, 240, 96, 96), // (4, 3)
            (640, 480, 96, 96), // (8, 5)
            (97, 31, 33, 17),   // (4, 3)
            (160, 120, 95, 96), // (3, 2), odd
            (12, 4, 10, 3),     // (2, 2)
            (12, 4, 11, 3),     // (2, 2), odd
            (480, 13, 96, 2),   // (5, 7)
            (400, 8, 96, 8),    // (6, 1)
            (4, 4, 8, 9),       // (1, 2)
            (3, 3, 1, 1),       // (3, 3), one pixel
        ] {
            let img = Rgb {
                width: sw,
                height: sh,
                data: (0..sw * sh * 3)
                    .map(|i| (u64::from(i) * 7919 % 251) as u8)
                    .collect(),
            };
            // SAFETY: the CPU has AVX2 and FMA, checked above.
            let avx2 = unsafe { resize_area_avx2(&img, dw, dh) };
            let portable = resize_area_portable(&img, dw, dh);
            assert!(avx2.data == portable.data, "{sw}x{sh} -> {dw}x{dh}");
        }
    }

    #[test]
    fn fractional_weights_sum_to_one() {
        for (s, d) in [(320, 96), (160, 96), (240, 96), (7, 3)] {
            for w in area_weights(s, d) {
                let sum: f32 = w.iter().map(|(_, x)| x).sum();
                assert!((sum - 1.0).abs() < 1e-5, "{s}->{d}: {sum}");
            }
        }
    }

    #[test]
    fn the_scaled_decode_takes_the_smallest_dct_scale_covering_the_stored_size() {
        use turbojpeg::ScalingFactor as F;
        let scaled = |w, h, cover| jpeg_scale(w, h, cover, JpegDecode::Scaled);
        assert_eq!(scaled(320, 240, (96, 96)), F::ONE_HALF);
        assert_eq!(scaled(640, 480, (96, 96)), F::ONE_QUARTER);
        assert_eq!(scaled(1280, 960, (96, 96)), F::ONE_EIGHTH);
        // 720 / 8 = 90 rows would not cover 96.
        assert_eq!(scaled(1280, 720, (96, 96)), F::ONE_QUARTER);
        assert_eq!(scaled(96, 96, (96, 96)), F::ONE);
        assert_eq!(scaled(64, 48, (96, 96)), F::ONE);
        assert_eq!(jpeg_scale(640, 480, (96, 96), JpegDecode::Full), F::ONE);
    }

    /// A smooth 640x480 test card, JPEG-coded.
    fn test_jpeg(quality: i32) -> Vec<u8> {
        let (w, h) = (640usize, 480usize);
        let px: Vec<u8> = (0..w * h * 3)
            .map(|i| {
                let (x, y, c) = ((i / 3) % w, (i / 3) / w, i % 3);
                ((x * (c + 1) + y * (3 - c)) / 5 % 256) as u8
            })
            .collect();
        let mut c = turbojpeg::Compressor::new().expect("compressor");
        c.set_quality(quality).expect("quality");
        let image = turbojpeg::Image {
            pixels: &px[..],
            width: w,
            pitch: 3 * w,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        c.compress_to_vec(image).expect("compress")
    }

    #[test]
    fn scaled_and_full_decodes_agree_after_the_area_resize() {
        let jpeg = test_jpeg(90);
        let msg = CompressedImageMsg {
            stamp_ns: 0,
            format: "jpeg",
            data: &jpeg,
        };
        let scaled = compressed_to_rgb(&msg, (96, 96), JpegDecode::Scaled).expect("scaled");
        assert_eq!((scaled.width, scaled.height), (160, 120));
        let full = compressed_to_rgb(&msg, (96, 96), JpegDecode::Full).expect("full");
        assert_eq!((full.width, full.height), (640, 480));
        let a = compressed_frame(&msg, (96, 96), JpegDecode::Scaled).expect("scaled frame");
        let b = compressed_frame(&msg, (96, 96), JpegDecode::Full).expect("full frame");
        assert_eq!(a.data.len(), 96 * 96 * 3);
        let mean = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| f64::from(x.abs_diff(*y)))
            .sum::<f64>()
            / a.data.len() as f64;
        assert!(mean < 1.0, "{mean}");
    }

    #[test]
    fn a_truncated_jpeg_is_an_error() {
        let jpeg = test_jpeg(90);
        for cut in [jpeg.len() / 2, 600, 10] {
            let msg = CompressedImageMsg {
                stamp_ns: 0,
                format: "jpeg",
                data: &jpeg[..cut],
            };
            for decode in [JpegDecode::Scaled, JpegDecode::Full] {
                let e = compressed_to_rgb(&msg, (96, 96), decode).expect_err("truncated");
                // libjpeg's refusal (premature end, missing SOS, ...), or ours for a stream
                // cut before its frame header.
                assert!(
                    e.contains("TurboJPEG error") || e.contains("frame header"),
                    "{e}"
                );
            }
        }
    }

    #[test]
    fn a_frame_after_a_broken_header_still_decodes() {
        let jpeg = test_jpeg(90);
        let msg = |data| CompressedImageMsg {
            stamp_ns: 0,
            format: "jpeg",
            data,
        };
        // The frame's header cut inside its Huffman tables, after its SOF: libjpeg gives up on
        // it mid-header. The next good frame on this thread must not inherit that state.
        let sof = jpeg
            .windows(2)
            .position(|w| w == [0xFF, 0xC0])
            .expect("SOF0");
        let dht = jpeg
            .windows(2)
            .rposition(|w| w == [0xFF, 0xC4])
            .expect("DHT");
        let broken = &jpeg[..dht.max(sof) + 6];
        for decode in [JpegDecode::Scaled, JpegDecode::Full] {
            assert!(compressed_to_rgb(&msg(broken), (96, 96), decode).is_err());
            let good = compressed_to_rgb(&msg(&jpeg), (96, 96), decode);
            assert!(good.is_ok(), "{decode:?}: {good:?}");
        }
    }

    #[test]
    fn mutated_jpegs_decode_or_fail_cleanly() {
        let mut jpeg = Vec::new();
        let px: Vec<u8> = (0..32 * 24 * 3).map(|i| (i * 13 % 251) as u8).collect();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
            .encode(&px, 32, 24, image::ExtendedColorType::Rgb8)
            .expect("encode");
        for b in crate::testutil::mutants(&jpeg, 500, 2, 0x1234_5678_9abc_def1) {
            let msg = CompressedImageMsg {
                stamp_ns: 0,
                format: "jpeg",
                data: &b,
            };
            for decode in [JpegDecode::Scaled, JpegDecode::Full] {
                if let Ok(rgb) = compressed_to_rgb(&msg, (8, 8), decode) {
                    assert_eq!(rgb.data.len(), (rgb.width * rgb.height * 3) as usize);
                }
            }
            // Whatever the mutant did to this thread's decoder, the original still decodes.
            let original = CompressedImageMsg {
                stamp_ns: 0,
                format: "jpeg",
                data: &jpeg,
            };
            assert!(compressed_to_rgb(&original, (8, 8), JpegDecode::Scaled).is_ok());
        }
    }

    #[test]
    fn bgr_is_swapped_and_short_data_rejected() {
        let msg = ImageMsg {
            stamp_ns: 0,
            height: 1,
            width: 2,
            encoding: "bgr8",
            is_bigendian: false,
            step: 6,
            data: &[1, 2, 3, 4, 5, 6],
        };
        assert_eq!(raw_to_rgb(&msg).expect("bgr").data, vec![3, 2, 1, 6, 5, 4]);
        let short = ImageMsg {
            data: &[1, 2, 3],
            ..msg.clone()
        };
        assert!(raw_to_rgb(&short).is_err());
        let odd = ImageMsg {
            encoding: "yuv422",
            ..msg.clone()
        };
        assert!(raw_to_rgb(&odd).expect_err("yuv").contains("yuv422"));
        // A row of 2^26 pixels: refused by its side before anything is allocated for it.
        let row = vec![0u8; 1 << 26];
        let wide = ImageMsg {
            width: 1 << 26,
            step: 1 << 26,
            encoding: "mono8",
            data: &row,
            ..msg
        };
        assert!(raw_to_rgb(&wide).expect_err("wide").contains("each side"));
    }
}
