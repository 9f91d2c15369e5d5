//! Camera images to RGB8 at the dataset size: decoding, colour conversion and area resizing.

use crate::msg::{CompressedImageMsg, ImageMsg};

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

/// Decodes a `sensor_msgs/CompressedImage`. The bytes are decoded as what they are (JPEG or
/// PNG by magic): RealSense writes the format `"rgb8; jpeg compressed bgr8"` for plain JPEG.
pub fn compressed_to_rgb(msg: &CompressedImageMsg<'_>) -> Result<Rgb, String> {
    let format = image::guess_format(msg.data)
        .map_err(|_| format!("format {:?}: bytes are neither JPEG nor PNG", msg.format))?;
    if !matches!(format, image::ImageFormat::Jpeg | image::ImageFormat::Png) {
        return Err(format!(
            "format {:?}: {format:?} images are not supported",
            msg.format
        ));
    }
    // A few header bytes can claim a gigapixel image: bound what one camera frame may allocate.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(msg.data), format);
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

/// Resizes RGB8 to `width x height` by area averaging (upscaling repeats pixels).
///
/// Separable, vertical pass first: each output row is a weighted sum of whole source rows (a
/// contiguous loop the compiler vectorises), then each output pixel a weighted sum of a few
/// columns of that row. Both passes use the exact weights of `area_weights`.
pub fn resize_area(img: &Rgb, width: u32, height: u32) -> Rgb {
    let (sw, sh, dw, dh) = (
        img.width as usize,
        img.height as usize,
        width as usize,
        height as usize,
    );
    if (sw, sh) == (dw, dh) {
        return img.clone();
    }
    let (wx, wy) = (area_weights(sw, dw), area_weights(sh, dh));
    let row_len = sw * 3;
    let mut acc = vec![0f32; row_len];
    let mut out = Vec::with_capacity(dh * dw * 3);
    for weights in &wy {
        acc.fill(0.0);
        for &(sy, w) in weights {
            let row = &img.data[sy * row_len..(sy + 1) * row_len];
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += w * v as f32;
            }
        }
        for weights in &wx {
            let mut px = [0f32; 3];
            for &(sx, w) in weights {
                let src = &acc[sx * 3..sx * 3 + 3];
                px[0] += w * src[0];
                px[1] += w * src[1];
                px[2] += w * src[2];
            }
            // A convex combination of bytes: within [0, 255], so `as` only rounds.
            out.extend(px.map(|v| (v + 0.5) as u8));
        }
    }
    Rgb {
        width,
        height,
        data: out,
    }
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
    fn fractional_weights_sum_to_one() {
        for (s, d) in [(320, 96), (160, 96), (240, 96), (7, 3)] {
            for w in area_weights(s, d) {
                let sum: f32 = w.iter().map(|(_, x)| x).sum();
                assert!((sum - 1.0).abs() < 1e-5, "{s}->{d}: {sum}");
            }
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
            if let Ok(rgb) = compressed_to_rgb(&msg) {
                assert_eq!(rgb.data.len(), (rgb.width * rgb.height * 3) as usize);
            }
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
            ..msg
        };
        assert!(raw_to_rgb(&odd).expect_err("yuv").contains("yuv422"));
    }
}
