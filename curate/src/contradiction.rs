//! Contradiction: how far a frame's recorded action lies from what the *other* demonstrations
//! did where the camera saw nearly the same thing.
//!
//! Why beside the policy's surprise: a policy trained long at a small learning rate (the
//! paper's defaults) learns a wrong drive by heart, and then its surprise at that drive is a
//! fitted frame's (BENCHMARKS, "Curation against the simulator's truth"). The frames of other
//! episodes whose images are nearest are a judge that never saw the drive: where most drivers
//! braked at an image and this one drove on, the action contradicts them whatever the policy
//! learned. Where the drivers themselves differ at an image (a start from rest, a corner
//! taken early or late) the neighbours' spread is wide and nothing is contradicted.
//!
//! Images are compared as grey thumbnails ([`THUMBNAIL_SIDE`] squared block means): coarse
//! enough that a frame's noise and a few pixels of offset do not matter, fine enough that the
//! sign's size (its distance) does. The search is exhaustive (`O(frames²)` dot products
//! through candle's matrix product): 8 s for 15 426 frames on two cores (BENCHMARKS), so ten
//! times the frames take about a hundred times as long. (An approximate index would be a
//! dependency of its own for a step that is seconds at the scale of a personal dataset.)

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use qbc_schemas::{Dataset, Progress};
use qbc_train::Frames;

use crate::error::{Error, Result};

/// Side of the grey thumbnail a frame is compared by (pixels).
pub const THUMBNAIL_SIDE: usize = 24;

/// Red, green and blue weights of luma (ITU-R BT.601).
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// Distances computed at once: a block of rows against every frame, this many or one row
/// (held twice: candle's product and its copy out).
const BLOCK_DISTANCES: usize = 1 << 24;

/// Every frame of a dataset as a thumbnail, with its recorded action and episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Thumbnails {
    /// Side of a thumbnail (at most [`THUMBNAIL_SIDE`], less for smaller images).
    pub side: usize,
    /// `side²` grey levels in `[0, 1]` per frame, row-major.
    pub pixels: Vec<f32>,
    /// The recorded action of each frame.
    pub actions: Vec<[f32; 2]>,
    /// The episode of each frame.
    pub episodes: Vec<u64>,
}

impl Thumbnails {
    /// The thumbnails of every frame of `ds`, in dataset order (`Frames::each_episode`: a few
    /// episodes decoded at a time). `progress` advances by the frames read.
    pub fn of(ds: &Dataset, progress: &dyn Progress) -> Result<Thumbnails> {
        let mut out = Thumbnails::default();
        Frames::each_episode(ds, |f| -> Result<()> {
            out.push(&f);
            progress.advance(f.len() as u64);
            Ok(())
        })?;
        Ok(out)
    }

    /// Appends the thumbnails of `frames` (CHW `u8` images): the mean luma (ITU-R BT.601,
    /// the weights of a PNG or JPEG grey conversion) over blocks of the image.
    pub fn push(&mut self, frames: &Frames) {
        if frames.is_empty() {
            return;
        }
        let (h, w) = frames.size;
        let side = THUMBNAIL_SIDE.min(h).min(w);
        self.side = side;
        let plane = h * w;
        for (i, image) in frames.images.chunks_exact(3 * plane).enumerate() {
            for r in 0..side {
                let rows = r * h / side..(r + 1) * h / side;
                for c in 0..side {
                    let cols = c * w / side..(c + 1) * w / side;
                    let mut sum = 0.0f32;
                    for y in rows.clone() {
                        for (ch, weight) in LUMA.iter().enumerate() {
                            let row = &image[ch * plane + y * w..][..w];
                            let channel: u32 =
                                row[cols.clone()].iter().map(|&p| u32::from(p)).sum();
                            sum += weight * channel as f32;
                        }
                    }
                    let count = rows.len() * cols.len();
                    self.pixels.push(sum / (255.0 * count as f32));
                }
            }
            self.actions
                .push([frames.actions[2 * i], frames.actions[2 * i + 1]]);
        }
        self.episodes.extend(&frames.episodes);
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }
}

/// Every frame's [`contradiction`] of its `k` nearest frames in other episodes of `ds`, in
/// dataset order; `progress` counts the frames read, then the frames searched.
pub fn contradictions(
    ds: &Dataset,
    k: usize,
    floor: f64,
    progress: &dyn Progress,
) -> Result<Vec<f64>> {
    progress.start(
        "comparing frames",
        ds.episodes.iter().map(|e| e.length).sum(),
        "frames",
    );
    let thumbnails = Thumbnails::of(ds, progress)?;
    progress.finish("");
    progress.start("finding neighbours", thumbnails.len() as u64, "frames");
    let near = nearest_in_other_episodes(&thumbnails, k, progress)?;
    progress.finish("");
    Ok(contradiction(&thumbnails.actions, &near, floor))
}

/// For every frame, the `k` frames of *other* episodes with the nearest thumbnails (squared
/// Euclidean distance, ties to the lower index), nearest first; fewer when the other episodes
/// hold fewer frames. `progress` advances by the frames done.
pub fn nearest_in_other_episodes(
    t: &Thumbnails,
    k: usize,
    progress: &dyn Progress,
) -> Result<Vec<Vec<u32>>> {
    let (n, d) = (t.len(), t.side * t.side);
    // No frame has more neighbours than there are frames: a huge `k` reserves nothing.
    let k = k.min(n);
    if n == 0 || k == 0 {
        return Ok(vec![Vec::new(); n]);
    }
    let candle = |e: candle_core::Error| Error::Train(e.into());
    let x = Tensor::from_slice(&t.pixels, (n, d), &Device::Cpu).map_err(candle)?;
    let xt = x.t().map_err(candle)?;
    let norms: Vec<f32> = (t.pixels.chunks_exact(d))
        .map(|p| p.iter().map(|v| v * v).sum())
        .collect();
    let block = (BLOCK_DISTANCES / n).clamp(1, n);
    let mut out = Vec::with_capacity(n);
    for start in (0..n).step_by(block) {
        let rows = block.min(n - start);
        let dots: Vec<f32> = (x.narrow(0, start, rows).and_then(|b| b.matmul(&xt)))
            .and_then(|m| m.flatten_all())
            .and_then(|m| m.to_vec1())
            .map_err(candle)?;
        let found: Vec<Vec<u32>> = (dots.par_chunks_exact(n).enumerate())
            .map(|(r, dot)| {
                let i = start + r;
                // The k nearest so far, nearest first: a frame enters only when it is nearer
                // than the last, so a row costs one pass over the frames and no buffer of them.
                let mut nearest: Vec<(f32, u32)> = Vec::with_capacity(k + 1);
                for j in (0..n).filter(|&j| t.episodes[j] != t.episodes[i]) {
                    let d = norms[i] + norms[j] - 2.0 * dot[j];
                    if nearest.len() == k && nearest[k - 1].0 <= d {
                        continue;
                    }
                    // After the equal ones: j grows, so ties keep the lower index first.
                    let at = nearest.partition_point(|&(e, _)| e <= d);
                    nearest.insert(at, (d, j as u32));
                    nearest.truncate(k);
                }
                nearest.into_iter().map(|(_, j)| j).collect()
            })
            .collect();
        out.extend(found);
        progress.advance(rows as u64);
    }
    Ok(out)
}

/// The contradiction `½·Σ((a − m)/s)²` of each frame's action `a` with its neighbours'
/// actions (nats, as the policy's surprise): `m` their mean and `s² = v + floor²`, `v` their
/// variance per dimension. `floor` is the spread below which neighbours that agree are not
/// trusted further (the joystick's own noise); a frame without neighbours contradicts
/// nothing (0).
pub fn contradiction(actions: &[[f32; 2]], neighbours: &[Vec<u32>], floor: f64) -> Vec<f64> {
    (actions.iter().zip(neighbours))
        .map(|(a, near)| {
            if near.is_empty() {
                return 0.0;
            }
            let k = near.len() as f64;
            (0..2)
                .map(|dim| {
                    let values = near.iter().map(|&j| f64::from(actions[j as usize][dim]));
                    let mean = values.clone().sum::<f64>() / k;
                    let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / k;
                    0.5 * (f64::from(a[dim]) - mean).powi(2) / (var + floor * floor)
                })
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use qbc_schemas::Silent;

    use super::*;

    /// Thumbnails of side 1 with the given grey levels, episodes and actions.
    fn thumbs(levels: &[f32], episodes: &[u64], actions: &[[f32; 2]]) -> Thumbnails {
        Thumbnails {
            side: 1,
            pixels: levels.to_vec(),
            actions: actions.to_vec(),
            episodes: episodes.to_vec(),
        }
    }

    #[test]
    fn neighbours_come_from_other_episodes_nearest_first() -> Result<()> {
        let t = thumbs(
            &[0.0, 0.1, 0.5, 0.45, 0.95],
            &[0, 0, 1, 1, 2],
            &[[0.0; 2]; 5],
        );
        let near = nearest_in_other_episodes(&t, 2, &Silent)?;
        // Frame 0 (level 0): its own episode's 0.1 is skipped; 0.45 then 0.5.
        assert_eq!(near[0], vec![3, 2]);
        // Frame 2 (0.5): 0.1 at 0.16, then 0.95 at 0.2025.
        assert_eq!(near[2], vec![1, 4]);
        assert_eq!(near[4], vec![2, 3]);
        // Asking for more than the other episodes hold gives them all (and reserves no more).
        assert_eq!(
            nearest_in_other_episodes(&t, usize::MAX, &Silent)?[4],
            vec![2, 3, 1, 0]
        );
        Ok(())
    }

    #[test]
    fn ties_go_to_the_lower_index_and_one_episode_has_no_neighbours() -> Result<()> {
        let t = thumbs(&[0.5; 4], &[0, 1, 1, 1], &[[0.0; 2]; 4]);
        assert_eq!(nearest_in_other_episodes(&t, 2, &Silent)?[0], vec![1, 2]);
        let alone = thumbs(&[0.5; 2], &[3, 3], &[[0.0; 2]; 2]);
        assert_eq!(
            nearest_in_other_episodes(&alone, 2, &Silent)?,
            vec![Vec::<u32>::new(); 2]
        );
        Ok(())
    }

    #[test]
    fn contradiction_is_the_squared_distance_in_the_neighbours_spread() {
        // Frame 0 drives on (1, 0) where its neighbours 1 and 2 stopped (0 and 0.2 forward,
        // no turn): mean 0.1, variance 0.01, floor 0.1 → s² = 0.02 forward, 0.01 turning.
        let actions = [[1.0, 0.0], [0.0, 0.0], [0.2, 0.0]];
        let c = contradiction(&actions, &[vec![1, 2], vec![2], vec![]], 0.1);
        assert!((c[0] - 0.5 * 0.81 / 0.02).abs() < 1e-5, "{c:?}");
        // One neighbour: no spread, only the floor: ½·0.04 / 0.01.
        assert!((c[1] - 2.0).abs() < 1e-5, "{c:?}");
        assert_eq!(c[2], 0.0);
    }

    #[test]
    fn a_thumbnail_is_the_grey_block_mean() {
        // One 2x2 frame (side 2): channel planes R, G, B of 4 pixels each.
        let frames = Frames {
            images: vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0],
            actions: vec![0.5, -0.5],
            episodes: vec![7],
            log_time_ns: vec![0],
            size: (2, 2),
        };
        let mut t = Thumbnails::default();
        t.push(&frames);
        assert_eq!(t.side, 2);
        // Pixel 0 is (255, 255, 255): 1; the others black.
        assert!((t.pixels[0] - 1.0).abs() < 1e-6, "{:?}", t.pixels);
        assert_eq!(t.pixels[1..], [0.0; 3]);
        assert_eq!((t.actions, t.episodes), (vec![[0.5, -0.5]], vec![7]));
    }
}
