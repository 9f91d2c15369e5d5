//! Per-frame policy outputs over a dataset (`qbc predict`), one episode in memory at a time.

use candle_core::{DType, Device};

use qbc_schemas::{Dataset, EpisodeMeta, Prediction, Progress};

use crate::checkpoint::Run;
use crate::data::Frames;
use crate::error::{Error, Result};

/// The policy of `run` on every frame of `ds`: mean, log-std and `log π` of the recorded
/// action, in dataset order. `progress` counts frames.
pub fn predict(
    ds: &Dataset,
    run: &Run,
    batch_size: usize,
    progress: &dyn Progress,
) -> Result<Vec<Prediction>> {
    predict_episodes(ds, &ds.episodes, run, batch_size, progress)
}

/// [`predict`] on `episodes` of `ds` only (e.g. a run's held-out ones), in their order.
pub fn predict_episodes(
    ds: &Dataset,
    episodes: &[EpisodeMeta],
    run: &Run,
    batch_size: usize,
    progress: &dyn Progress,
) -> Result<Vec<Prediction>> {
    predict_each(ds, episodes, run, batch_size, progress, |_| {})
}

/// [`predict_episodes`], also giving each episode's decoded frames to `also`: for a caller that
/// needs the frames for more than the policy (curation's thumbnails) and so decodes them once.
/// One episode is held at a time.
pub fn predict_each(
    ds: &Dataset,
    episodes: &[EpisodeMeta],
    run: &Run,
    batch_size: usize,
    progress: &dyn Progress,
    mut also: impl FnMut(&Frames),
) -> Result<Vec<Prediction>> {
    run.policy.config().check_dataset(ds)?;
    progress.start(
        "predicting",
        episodes.iter().map(|e| e.length).sum(),
        "frames",
    );
    // Capacity from the episodes actually read, not from a count in info.json.
    let mut out = Vec::new();
    for e in episodes {
        let frames = Frames::episode(ds, e)?;
        out.extend(predict_frames(run, e, &frames, batch_size)?);
        also(&frames);
        progress.advance(e.length);
    }
    progress.finish("");
    Ok(out)
}

/// The policy of `run` on the decoded `frames` of episode `e` (of a dataset
/// `run.policy.config().check_dataset` accepted), in frame order.
fn predict_frames(
    run: &Run,
    e: &EpisodeMeta,
    frames: &Frames,
    batch_size: usize,
) -> Result<Vec<Prediction>> {
    let dev = Device::Cpu;
    let mut out = Vec::with_capacity(frames.len());
    let idx: Vec<usize> = (0..frames.len()).collect();
    for chunk in idx.chunks(batch_size.max(1)) {
        let (x, a) = frames.batch(chunk, &dev)?;
        let g = run.policy.forward(&x)?;
        let logp: Vec<f32> = g.log_prob(&a)?.to_dtype(DType::F32)?.to_vec1()?;
        let mean: Vec<Vec<f32>> = g.mean.to_vec2()?;
        let log_std: Vec<Vec<f32>> = g.log_std.to_vec2()?;
        for (k, &i) in chunk.iter().enumerate() {
            let p = Prediction {
                episode_index: e.episode_index as i64,
                frame_index: i as i64,
                index: (e.dataset_from_index + i as u64) as i64,
                log_time_ns: frames.log_time_ns[i],
                mean: [mean[k][0], mean[k][1]],
                log_std: [log_std[k][0], log_std[k][1]],
                logp: logp[k],
            };
            // A NaN would rank its episode anywhere and weigh every frame 1 downstream.
            let numbers = p.mean.iter().chain(&p.log_std).chain([&p.logp]);
            if !numbers.into_iter().all(|v| v.is_finite()) {
                return Err(Error::Run {
                    path: run.dir.clone(),
                    message: format!(
                        "the policy's output for frame {i} of episode {} is not finite \
                         (mean {:?}, log std {:?}, logp {}): a diverged checkpoint",
                        e.episode_index, p.mean, p.log_std, p.logp
                    ),
                });
            }
            out.push(p);
        }
    }
    Ok(out)
}
