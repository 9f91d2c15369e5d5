//! An episode being assembled in memory: PNG-encoded frames, actions and image statistics.

use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};

use crate::error::{Error, Result};
use crate::meta::Source;
use crate::stats::{FeatureStats, Histogram, ImageStats};

/// One frame as stored: PNG bytes, the action `[forward, turn]` and the source log time.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedFrame {
    /// PNG-encoded RGB8 image.
    pub png: Vec<u8>,
    /// `[forward, turn]`.
    pub action: [f32; 2],
    /// Log time of the image message.
    pub log_time_ns: i64,
    /// The frame's weight, for datasets with a `weight` column.
    pub weight: Option<f32>,
}

/// A finished episode: its frames, provenance and image statistics.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Where it came from.
    pub source: Source,
    /// Its frames in time order (of a streamed episode, those not yet written).
    pub frames: Vec<EncodedFrame>,
    /// Statistics of its images (computed from the pixels before encoding).
    pub image_stats: FeatureStats,
}

/// Collects the frames of one episode; images go in as raw RGB8 and are PNG-encoded here, so
/// the dataset's image format is decided in one place.
#[derive(Debug)]
pub struct EpisodeBuilder {
    size: (u32, u32),
    /// Frames not yet taken by [`EpisodeBuilder::take_frames`].
    frames: Vec<EncodedFrame>,
    /// Frames taken, still counted by `len` and the statistics.
    taken: usize,
    /// Log times of the first and the last frame pushed.
    time_range: Option<(i64, i64)>,
    image_stats: ImageStats,
}

impl EpisodeBuilder {
    /// An empty episode of `size = (height, width)` images.
    pub fn new(size: (u32, u32)) -> Self {
        EpisodeBuilder {
            size,
            frames: Vec::new(),
            taken: 0,
            time_range: None,
            image_stats: ImageStats::default(),
        }
    }

    /// Frames so far.
    pub fn len(&self) -> usize {
        self.taken + self.frames.len()
    }

    /// No frames yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Hands over the frames pushed since the last call, for a writer that streams an episode
    /// in pieces; they still count in `len`, `time_range` and the statistics.
    pub(crate) fn take_frames(&mut self) -> Vec<EncodedFrame> {
        self.taken += self.frames.len();
        std::mem::take(&mut self.frames)
    }

    /// Appends a frame; `rgb` is interleaved RGB8 of the builder's size.
    pub fn push(&mut self, rgb: &[u8], action: [f32; 2], log_time_ns: i64) -> Result<()> {
        let image = FrameImage::encode(rgb, self.size)?;
        self.push_image(image, action, log_time_ns, None)
    }

    /// Appends a frame whose image was encoded already ([`FrameImage::encode`], on any
    /// thread), with a weight for the `weight` column of a weighted dataset.
    pub fn push_image(
        &mut self,
        image: FrameImage,
        action: [f32; 2],
        log_time_ns: i64,
        weight: Option<f32>,
    ) -> Result<()> {
        if image.size != self.size {
            return Err(Error::Incompatible(format!(
                "a {:?} frame in an episode of {:?} frames",
                image.size, self.size
            )));
        }
        self.image_stats.add(&image.histogram);
        let first = self.time_range.map_or(log_time_ns, |(first, _)| first);
        self.time_range = Some((first, log_time_ns));
        self.frames.push(EncodedFrame {
            png: image.png,
            action,
            log_time_ns,
            weight,
        });
        Ok(())
    }

    /// Log time of the first and last frame.
    pub fn time_range(&self) -> Option<(i64, i64)> {
        self.time_range
    }

    /// Finishes the episode with its provenance (its `frames` are those not taken).
    pub fn finish(self, source: Source) -> Episode {
        Episode {
            source,
            frames: self.frames,
            image_stats: self.image_stats.finish(),
        }
    }
}

/// A frame's image as it is stored, PNG bytes and pixel histogram: the costly part of adding
/// a frame, made where the image is decoded so that it runs in parallel, while frames are
/// pushed in order on one thread.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameImage {
    /// `(height, width)`.
    size: (u32, u32),
    png: Vec<u8>,
    histogram: Histogram,
}

impl FrameImage {
    /// Encodes interleaved RGB8 of `size = (height, width)`.
    pub fn encode(rgb: &[u8], size: (u32, u32)) -> Result<FrameImage> {
        let (h, w) = size;
        let expected = h as usize * w as usize * 3;
        if rgb.len() != expected {
            return Err(Error::Incompatible(format!(
                "frame of {} bytes where {h}x{w} RGB8 needs {expected}",
                rgb.len()
            )));
        }
        Ok(FrameImage {
            size,
            png: encode_png(rgb, w, h)?,
            histogram: Histogram::of(rgb),
        })
    }

    /// Bytes it holds in memory: the PNG's buffer, the histogram's counts and itself.
    pub fn stored_bytes(&self) -> usize {
        self.png.capacity() + self.histogram.heap_bytes() + std::mem::size_of::<Self>()
    }
}

/// PNG-encodes an RGB8 image. Fast deflate with the Sub filter: camera frames barely compress
/// further at higher levels, and encoding is the hot path of ingest.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(rgb.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub).write_image(
        rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}

/// Decodes a stored PNG to interleaved RGB8 and its `(width, height)`.
pub fn decode_png(png: &[u8]) -> Result<(Vec<u8>, (u32, u32))> {
    let img = image::load_from_memory_with_format(png, image::ImageFormat::Png)?.into_rgb8();
    let dims = img.dimensions();
    Ok((img.into_raw(), dims))
}

/// Decodes a stored frame of a dataset whose frames are `image_size` `(height, width)` to
/// interleaved RGB8. The size in the PNG header is checked before any pixel buffer is
/// allocated, so a forged header (or `info.json`) cannot make a reader reserve gigabytes.
pub fn decode_frame(png: &[u8], image_size: (u32, u32)) -> Result<Vec<u8>> {
    let reader =
        image::ImageReader::with_format(std::io::Cursor::new(png), image::ImageFormat::Png);
    let (w, h) = reader.into_dimensions()?;
    if (h, w) != image_size {
        return Err(Error::FrameSize {
            found: (h, w),
            declared: image_size,
        });
    }
    Ok(decode_png(png)?.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_is_lossless() {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let png = encode_png(&rgb, 4, 3).expect("encode");
        let (back, dims) = decode_png(&png).expect("decode");
        assert_eq!(dims, (4, 3));
        assert_eq!(back, rgb);
    }

    #[test]
    fn a_frame_is_checked_against_the_declared_size_before_decoding() {
        let png = encode_png(&[7; 4 * 3 * 3], 4, 3).expect("encode");
        assert_eq!(decode_frame(&png, (3, 4)).expect("decode"), vec![7; 36]);
        let e = decode_frame(&png, (40_000, 40_000)).expect_err("wrong size");
        assert!(matches!(e, Error::FrameSize { found: (3, 4), .. }), "{e}");
        assert_eq!(
            e.to_string(),
            "frame is 4x3 pixels, the dataset declares 40000x40000"
        );
    }

    #[test]
    fn wrong_frame_size_is_an_error() {
        let mut b = EpisodeBuilder::new((2, 2));
        assert!(b.push(&[0; 5], [0.0, 0.0], 0).is_err());
        assert!(b.push(&[0; 12], [0.5, 0.0], 1).is_ok());
        assert_eq!(b.len(), 1);
    }
}
