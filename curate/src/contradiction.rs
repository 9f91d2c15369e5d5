//! Contradiction: how far a frame's recorded action lies from what the *other* demonstrations
//! did where the camera saw nearly the same thing.
//!
//! Why beside the policy's surprise: a policy trained long at a small learning rate (the
//! paper's defaults) learns a wrong drive by heart, and then its surprise at that drive is a
//! fitted frame's (BENCHMARKS, "Curation against the simulator's truth"). The other episodes
//! are a judge that never saw the drive: from each of the `k` nearest, its frame whose image is
//! nearest. Where most drivers braked at an image and this one drove on, the action contradicts
//! their median whatever the policy learned. Where the drivers themselves differ at an image (a
//! start from rest, a corner taken early or late) their spread is wide and nothing is
//! contradicted.
//!
//! Why one frame per episode and a median: the judges must be many drivers and their majority.
//! Sixteen frames of one drive are one opinion, and the mean and variance of the neighbours let
//! two drives that stopped past the corner (two no-stop drives) vouch for each other; they went
//! unflagged at the paper's defaults until the rule became one frame each of 16 episodes, their
//! median and `1.4826 × MAD` (BENCHMARKS, "One frame per episode, the median").
//!
//! Images are compared as grey thumbnails ([`THUMBNAIL_SIDE`] squared block means): coarse
//! enough that a frame's noise and a few pixels of offset do not matter, fine enough that the
//! sign's size (its distance) does. The search is exhaustive (`O(frames²)` dot products
//! through candle's matrix product): about 3.7 s for 15 426 frames on two cores (BENCHMARKS), so ten
//! times the frames take about a hundred times as long. (An approximate index would be a
//! dependency of its own for a step that is seconds at the scale of a personal dataset.)

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use qbc_schemas::{Dataset, Progress};
use qbc_train::Frames;

use crate::error::{Error, Result};
use crate::score::robust_location_scale;

/// Side of the grey thumbnail a frame is compared by (pixels).
pub const THUMBNAIL_SIDE: usize = 24;

/// Red, green and blue weights of luma (ITU-R BT.601).
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// Distances computed at once: a block of rows against every frame, this many or one row
/// (held twice: candle's product and its copy out, 32 MB). `qbc score` searches after the
/// policy has run, whose freed buffers the allocator keeps: blocks of 2^24 took its peak from
/// 116 to 320 MB, these to 205 MB at the same speed (BENCHMARKS).
const BLOCK_DISTANCES: usize = 1 << 22;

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

/// Every frame's [`contradiction`] of the nearest frames of its `k` nearest other episodes
/// of `ds` ([`nearest_in_other_episodes`]), in dataset order; `progress` counts the frames
/// read, then the frames searched.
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
    contradictions_of(&thumbnails, k, floor, progress)
}

/// [`contradictions`] of frames already read as `thumbnails`; `progress` counts the frames
/// searched.
pub fn contradictions_of(
    thumbnails: &Thumbnails,
    k: usize,
    floor: f64,
    progress: &dyn Progress,
) -> Result<Vec<f64>> {
    progress.start("finding neighbours", thumbnails.len() as u64, "frames");
    let near = nearest_in_other_episodes(thumbnails, k, progress)?;
    progress.finish("");
    Ok(contradiction(&thumbnails.actions, &near, floor))
}

/// For every frame, the nearest frame of each of the `k` *other* episodes that come nearest
/// (squared Euclidean distance between thumbnails, ties to the lower index), nearest first;
/// fewer when there are fewer other episodes. One frame per episode: `k` drivers judge, so
/// two wrong drives alike (two drivers who drove on at the sign) cannot vouch for each other
/// with all their frames. `progress` advances by the frames done.
pub fn nearest_in_other_episodes(
    t: &Thumbnails,
    k: usize,
    progress: &dyn Progress,
) -> Result<Vec<Vec<u32>>> {
    let (n, d) = (t.len(), t.side * t.side);
    // Episodes as dense slots, so that a row keeps one best frame per episode in a vector.
    let mut slot_of = std::collections::HashMap::new();
    let slots: Vec<usize> = (t.episodes.iter())
        .map(|&e| {
            let next = slot_of.len();
            *slot_of.entry(e).or_insert(next)
        })
        .collect();
    let episodes = slot_of.len();
    let k = k.min(episodes.saturating_sub(1));
    if n == 0 || k == 0 {
        return Ok(vec![Vec::new(); n]);
    }
    let candle = Error::Neighbours;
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
                // Each episode's nearest frame so far: strictly nearer replaces, so ties keep
                // the lower index.
                let mut best = vec![(f32::INFINITY, u32::MAX); episodes];
                for j in (0..n).filter(|&j| slots[j] != slots[i]) {
                    let d = norms[i] + norms[j] - 2.0 * dot[j];
                    if d < best[slots[j]].0 {
                        best[slots[j]] = (d, j as u32);
                    }
                }
                best.retain(|&(_, j)| j != u32::MAX);
                let order =
                    |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
                let k = k.min(best.len());
                if k > 0 && k < best.len() {
                    best.select_nth_unstable_by(k - 1, order);
                }
                best[..k].sort_unstable_by(order);
                // A fresh row of k: `best` holds one entry per episode and is dropped here.
                best[..k].iter().map(|&(_, j)| j).collect()
            })
            .collect();
        out.extend(found);
        progress.advance(rows as u64);
    }
    Ok(out)
}

/// Fewer neighbours than this are no majority (the median of two is their mean): such a frame
/// contradicts nothing.
pub const MIN_NEIGHBOURS: usize = 3;

/// The contradiction `½·Σ((a − m)/s)²` of each frame's action `a` with its neighbours'
/// actions (nats, as the policy's surprise), per dimension `m` their median and
/// `s² = r² + floor²`, `r` their robust spread (`1.4826 × MAD`, [`robust_location_scale`]).
/// Median and MAD because the judges are the majority: one neighbour that also stopped where
/// the rest drove on barely moves `m` and does not widen `s` (with the mean and variance two such
/// neighbours of sixteen tripled `s²`). `floor` is the spread below which neighbours that agree
/// are not trusted further (the joystick's own noise); a frame with fewer than
/// [`MIN_NEIGHBOURS`] contradicts nothing (0).
pub fn contradiction(actions: &[[f32; 2]], neighbours: &[Vec<u32>], floor: f64) -> Vec<f64> {
    (actions.iter().zip(neighbours))
        .map(|(a, near)| {
            if near.len() < MIN_NEIGHBOURS {
                return 0.0;
            }
            (0..2)
                .map(|dim| {
                    let values: Vec<f64> = (near.iter())
                        .map(|&j| f64::from(actions[j as usize][dim]))
                        .collect();
                    let (median, spread) = robust_location_scale(&values);
                    0.5 * (f64::from(a[dim]) - median).powi(2) / (spread.powi(2) + floor * floor)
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
    fn the_nearest_frame_of_each_nearest_other_episode_nearest_first() -> Result<()> {
        let t = thumbs(
            &[0.0, 0.1, 0.5, 0.45, 0.95],
            &[0, 0, 1, 1, 2],
            &[[0.0; 2]; 5],
        );
        let near = nearest_in_other_episodes(&t, 2, &Silent)?;
        // Frame 0 (level 0): its own episode's 0.1 is skipped; episode 1's nearest is 0.45
        // (not 0.5 as well), then episode 2's 0.95.
        assert_eq!(near[0], vec![3, 4]);
        // Frame 2 (0.5): episode 0's 0.1 at 0.16, then episode 2's 0.95 at 0.2025.
        assert_eq!(near[2], vec![1, 4]);
        assert_eq!(near[4], vec![2, 1]);
        // Asking for more than there are other episodes gives one frame of each.
        let all = nearest_in_other_episodes(&t, usize::MAX, &Silent)?;
        assert_eq!((all[4].clone(), all[0].clone()), (vec![2, 1], vec![3, 4]));
        Ok(())
    }

    #[test]
    fn ties_go_to_the_lower_index_and_one_episode_has_no_neighbours() -> Result<()> {
        let t = thumbs(&[0.5; 5], &[0, 1, 1, 2, 2], &[[0.0; 2]; 5]);
        assert_eq!(nearest_in_other_episodes(&t, 2, &Silent)?[0], vec![1, 3]);
        assert_eq!(nearest_in_other_episodes(&t, 1, &Silent)?[4], vec![0]);
        let alone = thumbs(&[0.5; 2], &[3, 3], &[[0.0; 2]; 2]);
        assert_eq!(
            nearest_in_other_episodes(&alone, 2, &Silent)?,
            vec![Vec::<u32>::new(); 2]
        );
        Ok(())
    }

    #[test]
    fn contradiction_is_the_squared_distance_from_the_median_in_the_robust_spread() {
        // Frame 0 drives on (1, 0) where its neighbours 1-3 stopped or crept (0, 0.2 and 0.1
        // forward, no turn): median 0.1, MAD 0.1, so s² = 0.14826² + 0.1² forward; turning,
        // all agree with it and add nothing.
        let actions = [[1.0, 0.0], [0.0, 0.0], [0.2, 0.0], [0.1, 0.0]];
        let near = [vec![1, 2, 3], vec![2, 3], vec![], vec![0, 1, 2]];
        let c = contradiction(&actions, &near, 0.1);
        let expected = 0.5 * 0.81 / (0.14826f64.powi(2) + 0.01);
        assert!((c[0] - expected).abs() < 1e-4, "{c:?}");
        // Two neighbours or none are no majority.
        assert_eq!((c[1], c[2]), (0.0, 0.0));
        // Frame 3 (0.1) against 1, 0 and 0.2: median 0.2, MAD 0.2, ½·0.1² / (0.29652² + 0.01).
        let expected = 0.5 * 0.01 / (0.29652f64.powi(2) + 0.01);
        assert!((c[3] - expected).abs() < 1e-4, "{c:?}");
    }

    #[test]
    fn one_neighbour_that_also_stopped_does_not_excuse_a_stop() {
        // Frame 0 stopped where four of five neighbours drove on at 0.45-0.55 and one stopped
        // too: median 0.5, MAD 0.05, so s² = 0.07413² + 0.05². The mean (0.4) and variance
        // (0.041) would have made it 0.5·0.16/0.0435 ≈ 1.8 nats, nothing.
        let actions = [
            [0.0, 0.0],
            [0.5, 0.0],
            [0.55, 0.0],
            [0.45, 0.0],
            [0.0, 0.0],
            [0.5, 0.0],
        ];
        let c = contradiction(&actions, &[vec![1, 2, 3, 4, 5]], 0.05);
        let expected = 0.5 * 0.25 / (0.07413f64.powi(2) + 0.0025);
        assert!((c[0] - expected).abs() < 1e-3 && c[0] > 15.0, "{c:?}");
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
