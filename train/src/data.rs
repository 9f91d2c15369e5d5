//! The dataset in memory for training: every frame decoded once, in parallel, into one compact
//! `u8` buffer (channels first), plus actions and episode indices.

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use qbc_schemas::{Dataset, FrameRow, decode_frame};

use crate::error::{Error, Result};

/// Interleaved RGB (`h × w × 3`, as a PNG decodes) to planar CHW (`3 × h × w`), the layout
/// the convolutions take; `chw` has the same length as `rgb`.
pub fn hwc_to_chw(rgb: &[u8], chw: &mut [u8]) {
    let plane = rgb.len() / 3;
    for (p, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            chw[c * plane + p] = px[c];
        }
    }
}

/// Decoded frames of a dataset.
#[derive(Debug)]
pub struct Frames {
    /// `[n, 3, h, w]` pixels, row-major.
    pub images: Vec<u8>,
    /// `[n, 2]` actions.
    pub actions: Vec<f32>,
    /// Episode of each frame.
    pub episodes: Vec<u64>,
    /// Log time of each frame in its source log.
    pub log_time_ns: Vec<i64>,
    /// `(height, width)`.
    pub size: (usize, usize),
}

impl Frames {
    /// Bytes the decoded frames of `ds` take (`u64::MAX` when `info.json` claims more than
    /// that, so the memory check refuses it instead of wrapping).
    pub fn bytes_needed(ds: &Dataset) -> u64 {
        let (h, w) = ds.info.image_size().unwrap_or((0, 0));
        [3, u64::from(h), u64::from(w)]
            .iter()
            .try_fold(ds.info.total_frames, |n, k| n.checked_mul(*k))
            .unwrap_or(u64::MAX)
    }

    /// Decodes every frame of `ds`; refuses when they would take more than `max_bytes`.
    pub fn load(ds: &Dataset, max_bytes: u64) -> Result<Frames> {
        let need = Self::bytes_needed(ds);
        if need > max_bytes {
            return Err(Error::TooLarge {
                need,
                limit: max_bytes,
            });
        }
        let (h, w) = ds.info.image_size().ok_or_else(|| {
            Error::Dataset(qbc_schemas::Error::layout(&ds.root, "no image feature"))
        })?;
        // The frames are held once: a few episodes at a time decode in parallel and move into
        // one buffer of the size checked above, each episode's own dropped once moved
        // (decoding every episode first held every frame twice).
        let mut out = Frames {
            images: Vec::with_capacity(need as usize),
            actions: Vec::new(),
            episodes: Vec::new(),
            log_time_ns: Vec::new(),
            size: (h as usize, w as usize),
        };
        Self::each_episode(ds, |f| -> Result<()> {
            out.images.extend(f.images);
            out.actions.extend(f.actions);
            out.episodes.extend(f.episodes);
            out.log_time_ns.extend(f.log_time_ns);
            Ok(())
        })?;
        Ok(out)
    }

    /// Decodes every episode of `ds` and gives each to `visit`, in episode order: a few
    /// episodes at a time decode in parallel, so memory holds a few episodes, not the dataset.
    pub fn each_episode<E: From<Error>>(
        ds: &Dataset,
        mut visit: impl FnMut(Frames) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        let group = 2 * rayon::current_num_threads().max(1);
        for episodes in ds.episodes.chunks(group) {
            let decoded: Vec<Frames> = (episodes.par_iter())
                .map(|e| Self::episode(ds, e))
                .collect::<Result<_>>()?;
            for f in decoded {
                visit(f)?;
            }
        }
        Ok(())
    }

    /// Decodes the frames of one episode.
    pub fn episode(ds: &Dataset, e: &qbc_schemas::EpisodeMeta) -> Result<Frames> {
        Self::from_rows(ds, e, &ds.frames(e.episode_index)?)
    }

    /// Decodes rows of one episode (as `Dataset::frames` reads them, or a run of them), for a
    /// caller that also needs the rows themselves (their PNG bytes) and so reads them once.
    pub fn from_rows(
        ds: &Dataset,
        e: &qbc_schemas::EpisodeMeta,
        rows: &[FrameRow],
    ) -> Result<Frames> {
        let (h, w) = ds.info.image_size().ok_or_else(|| {
            Error::Dataset(qbc_schemas::Error::layout(&ds.root, "no image feature"))
        })?;
        // Grown frame by frame, each after its PNG header matched the declared size: the
        // buffer is bounded by the frames really stored, not by `info.json`.
        let mut images: Vec<u8> = Vec::new();
        let mut actions = Vec::with_capacity(rows.len() * 2);
        for row in rows {
            let rgb = decode_frame(&row.png, (h, w)).map_err(|err| {
                Error::Dataset(qbc_schemas::Error::layout(
                    ds.data_path(e),
                    format!(
                        "frame {} of episode {}: {err}",
                        row.frame_index, e.episode_index
                    ),
                ))
            })?;
            let at = images.len();
            images.resize(at + rgb.len(), 0);
            hwc_to_chw(&rgb, &mut images[at..]);
            actions.extend(row.action);
        }
        Ok(Frames {
            images,
            actions,
            episodes: vec![e.episode_index; rows.len()],
            log_time_ns: rows.iter().map(|r| r.log_time_ns).collect(),
            size: (h as usize, w as usize),
        })
    }

    /// Frames.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Images as `[b, 3, h, w]` bytes (the policy scales them) and actions `[b, 2]` for the
    /// frames `idx`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> Result<(Tensor, Tensor)> {
        let (h, w) = self.size;
        let px = 3 * h * w;
        let mut images = Vec::with_capacity(idx.len() * px);
        let mut actions = Vec::with_capacity(idx.len() * 2);
        for &i in idx {
            images.extend_from_slice(&self.images[i * px..(i + 1) * px]);
            actions.extend_from_slice(&self.actions[i * 2..i * 2 + 2]);
        }
        let images = Tensor::from_vec(images, (idx.len(), 3, h, w), device)?;
        let actions = Tensor::from_vec(actions, (idx.len(), 2), device)?;
        Ok((images, actions))
    }
}
