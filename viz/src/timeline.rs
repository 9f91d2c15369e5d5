//! Rerun timelines of a dataset (DESIGN §9): the frames, the recorded actions, the policy's
//! output, the q-weights and flags of curation and the attention maps, on the timelines
//! `frame_index`, `timestamp` (seconds in the episode) and `log_time` (the source log's clock),
//! with a blueprint that lays them out on one screen.
//!
//! One recording per episode, as LeRobot's own viewer does: an episode's `frame_index` and
//! `timestamp` restart at 0, so episodes in one recording would overwrite each other. `--save`
//! writes every recording of the run into one `.rrd` (the viewer lists them side by side).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device};
use serde::Serialize;

use qbc_schemas::curation::{
    EpisodeScore, SampleScore, Segment, files, read_episode_scores, read_samples, read_segments,
};
use qbc_schemas::layout::col;
use qbc_schemas::{Dataset, EpisodeMeta, FrameRow, Progress, TempFile, write_atomic};
use qbc_train::{Frames, Run};

use crate::attention::{Backprojection, Map, Variant};
use crate::error::{Error, Result};

/// The application id of every recording.
pub const APPLICATION: &str = "qbc";

/// The gRPC URL of a viewer started with its defaults (`rerun`).
pub const DEFAULT_CONNECT_URL: &str = rerun::DEFAULT_CONNECT_URL;

/// Entity paths, named after the dataset's feature keys as LeRobot's viewer names them.
pub mod entity {
    /// The camera frame (an encoded PNG).
    pub const IMAGE: &str = "observation.image";
    /// The recorded action, series `forward` and `turn`.
    pub const ACTION: &str = "action";
    /// The policy's mean action.
    pub const POLICY_MEAN: &str = "policy/mean";
    /// The policy's standard deviation.
    pub const POLICY_STD: &str = "policy/std";
    /// The q-weight ρ of each frame.
    pub const RHO: &str = "curation/rho";
    /// ρ / mean ρ.
    pub const WEIGHT: &str = "curation/weight";
    /// 1 inside a flagged segment, else 0.
    pub const FLAGGED: &str = "curation/flagged";
    /// The policy's surprise at the recorded action, `½·Σ((a − μ)/σ)²` (nats).
    pub const SURPRISE: &str = "curation/surprise";
    /// How far the recorded action contradicts the other episodes' at the nearest images
    /// (nats).
    pub const CONTRADICTION: &str = "curation/contradiction";
    /// A text line at the start of each flagged episode and segment, with why it was flagged.
    pub const SEGMENTS: &str = "curation/segments";

    /// The attention overlay of a VisualBackProp variant, under the camera entity.
    pub fn attention(variant: crate::attention::Variant) -> String {
        format!("{IMAGE}/attention/{}", variant.name())
    }
}

/// Where the recordings go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sink {
    /// An `.rrd` file, written under a temporary name and renamed when complete.
    Save(PathBuf),
    /// A running viewer, at this gRPC URL.
    Connect(String),
    /// A viewer started for them (the `rerun` binary on `PATH`).
    Spawn,
}

/// What to show.
#[derive(Debug, Clone, PartialEq)]
pub struct VizOptions {
    /// Episodes to show (all when `None`).
    pub episodes: Option<Vec<u64>>,
    /// Attention variants to compute (needs a model).
    pub attention: Vec<Variant>,
    /// Frames per forward pass of the policy.
    pub batch_size: usize,
}

impl Default for VizOptions {
    fn default() -> Self {
        VizOptions {
            episodes: None,
            attention: vec![Variant::Original, Variant::Modified],
            batch_size: 64,
        }
    }
}

/// What was logged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VizSummary {
    /// Recordings (episodes) logged.
    pub recordings: usize,
    /// Frames logged.
    pub frames: u64,
    /// Attention maps logged.
    pub attention_maps: u64,
    /// The `.rrd` written, with its size in bytes.
    pub saved: Option<(String, u64)>,
}

/// The per-frame curation of a scores folder (`qbc score`).
#[derive(Debug, Clone)]
pub struct Curation {
    /// Per frame, in dataset order.
    pub samples: Vec<SampleScore>,
    /// Flagged segments.
    pub segments: Vec<Segment>,
    /// Per episode, with why it was flagged.
    pub episodes: Vec<EpisodeScore>,
}

impl Curation {
    /// Reads `samples.parquet`, `segments.parquet` and `episodes.parquet` of a scores folder,
    /// checked against `ds`.
    pub fn read(dir: &Path, ds: &Dataset) -> Result<Curation> {
        let samples = read_samples(&dir.join(files::SAMPLES))?;
        if samples.len() as u64 != ds.info.total_frames {
            return Err(Error::Options(format!(
                "{} scores {} frames, {} has {}: score this dataset first",
                dir.display(),
                samples.len(),
                ds.root.display(),
                ds.info.total_frames
            )));
        }
        // In dataset order, as `qbc score` writes them.
        if let Some((i, s)) = (samples.iter().enumerate()).find(|(i, s)| s.index != *i as i64) {
            return Err(Error::Options(format!(
                "{}: row {i} scores dataset row {}, not {i}: score this dataset again",
                dir.join(files::SAMPLES).display(),
                s.index
            )));
        }
        let segments = read_segments(&dir.join(files::SEGMENTS))?;
        let episodes = read_episode_scores(&dir.join(files::EPISODES))?;
        Ok(Curation {
            samples,
            segments,
            episodes,
        })
    }
}

/// What a recording's blueprint shows besides the frame and its attention overlays.
pub(crate) struct Layout<'a> {
    /// Drawn over the frame in every image view (e.g. a box).
    pub on_frame: &'a [&'a str],
    /// The time-series views of the right-hand column: name and entities.
    pub series: &'a [(&'a str, &'a [&'a str])],
    /// A text view of the flagged segments below them.
    pub segments: bool,
}

/// A dataset's layout: the recorded against the policy's actions, the policy's spread, and ρ
/// and the weight with the flags.
const DATASET: Layout = Layout {
    on_frame: &[],
    series: &[
        (
            "actions: recorded and policy",
            &[entity::ACTION, entity::POLICY_MEAN],
        ),
        ("policy std", &[entity::POLICY_STD]),
        ("q-weight", &[entity::RHO, entity::WEIGHT, entity::FLAGGED]),
        // The two tests a frame is flagged by, beside each other: which one fired, and by how
        // far (`qbc score`'s thresholds, 20 nats each by default).
        (
            "why flagged: surprise and contradiction (nats)",
            &[entity::SURPRISE, entity::CONTRADICTION],
        ),
    ],
    segments: true,
};

/// The blueprint: the frame with each attention overlay beside it and `layout`'s series, on
/// one screen.
fn blueprint(attention: &[Variant], layout: &Layout) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, ContainerLike, Horizontal, Spatial2DView, TextLogView, TimeSeriesView, Vertical,
    };
    let image = format!("/{}", entity::IMAGE);
    let with_frame = |more: Option<String>| -> Vec<String> {
        let mut contents = vec![image.clone()];
        contents.extend(more);
        contents.extend(layout.on_frame.iter().map(|p| format!("/{p}")));
        contents
    };
    let mut frames: Vec<ContainerLike> = vec![
        Spatial2DView::new("frame")
            .with_origin(image.as_str())
            .with_contents(with_frame(None))
            .into(),
    ];
    for v in attention {
        let overlay = format!("/{}", entity::attention(*v));
        frames.push(
            Spatial2DView::new(format!("attention: {}", v.name()))
                .with_origin(image.as_str())
                .with_contents(with_frame(Some(overlay)))
                .into(),
        );
    }
    let mut column: Vec<ContainerLike> = (layout.series.iter())
        .map(|(name, paths)| {
            TimeSeriesView::new(*name)
                .with_origin("/")
                .with_contents(paths.iter().map(|p| format!("/{p}")))
                .into()
        })
        .collect();
    if layout.segments {
        column.push(
            TextLogView::new("flagged segments")
                .with_origin(format!("/{}", entity::SEGMENTS))
                .into(),
        );
    }
    Blueprint::new(Horizontal::new([
        Vertical::new(frames).into(),
        Vertical::new(column).into(),
    ]))
    .with_auto_views(false)
}

/// Logs the static parts of a recording: the blueprint and the series styles.
fn start(rec: &rerun::RecordingStream, attention: &[Variant], layout: &Layout) -> Result<()> {
    blueprint(attention, layout).send(rec, rerun::blueprint::BlueprintActivation::default())?;
    let lines = |names: [&str; 2]| rerun::SeriesLines::new().with_names(names);
    rec.log_static(entity::ACTION, &lines(col::ACTION_NAMES))?;
    rec.log_static(
        entity::POLICY_MEAN,
        &lines(["policy forward", "policy turn"]),
    )?;
    rec.log_static(entity::POLICY_STD, &lines(["std forward", "std turn"]))?;
    for (path, name) in [
        (entity::RHO, "rho"),
        (entity::WEIGHT, "weight"),
        (entity::FLAGGED, "flagged"),
        (entity::SURPRISE, "surprise"),
        (entity::CONTRADICTION, "contradiction"),
    ] {
        rec.log_static(path, &rerun::SeriesLines::new().with_names([name]))?;
    }
    Ok(())
}

/// The policy's outputs and attention maps for a batch of frames.
struct PolicyFrames {
    mean: Vec<[f32; 2]>,
    std: Vec<[f32; 2]>,
    maps: Vec<Vec<Map>>,
}

/// A trained policy with what VisualBackProp reads of its weights, made once per run.
struct Model<'a> {
    run: &'a Run,
    /// Only when attention maps are asked for: it needs a last convolution that acts as a
    /// fully connected layer, and sorts every weight.
    net: Option<Backprojection>,
}

/// The policy on `rows`, a batch of episode `e`'s frames.
fn run_policy(
    ds: &Dataset,
    e: &EpisodeMeta,
    rows: &[FrameRow],
    model: &Model,
    o: &VizOptions,
) -> Result<PolicyFrames> {
    let run = model.run;
    let frames = Frames::from_rows(ds, e, rows)?;
    let idx: Vec<usize> = (0..frames.len()).collect();
    let (x, _) = frames.batch(&idx, &Device::Cpu)?;
    let g = run.policy.forward(&x)?;
    let mean: Vec<Vec<f32>> = g.mean.to_dtype(DType::F32)?.to_vec2()?;
    let std: Vec<Vec<f32>> = g.log_std.exp()?.to_vec2()?;
    let maps = match &model.net {
        Some(net) => crate::attention_maps(&run.policy, net, &x, &o.attention)?,
        None => Vec::new(),
    };
    Ok(PolicyFrames {
        mean: mean.iter().map(|m| [m[0], m[1]]).collect(),
        std: std.iter().map(|s| [s[0], s[1]]).collect(),
        maps,
    })
}

/// Logs a frame (PNG) and its attention overlays at the stream's current time; returns the
/// overlays logged.
pub(crate) fn log_frame<'m>(
    rec: &rerun::RecordingStream,
    png: &[u8],
    overlays: impl Iterator<Item = (&'m Map, &'m Variant)>,
) -> Result<u64> {
    rec.log(
        entity::IMAGE,
        &rerun::EncodedImage::from_file_contents(png.to_vec())
            .with_media_type(rerun::MediaType::PNG)
            .with_draw_order(0.0),
    )?;
    let mut n = 0;
    for (map, variant) in overlays {
        let size = [map.width as u32, map.height as u32];
        rec.log(
            entity::attention(*variant),
            &rerun::Image::from_rgba32(map.heat_rgba(), size)
                .with_opacity(0.7)
                .with_draw_order(1.0),
        )?;
        n += 1;
    }
    Ok(n)
}

/// Logs one episode into `rec`, a batch of `o.batch_size` frames at a time (the policy's
/// outputs and maps are held for one batch); `progress` advances by each batch, and
/// `between` runs before each (Ctrl-C, and a file's recording written out so far). Returns
/// the frames and attention maps logged.
#[allow(clippy::too_many_arguments)]
fn log_episode(
    rec: &rerun::RecordingStream,
    ds: &Dataset,
    e: &EpisodeMeta,
    model: Option<&Model>,
    curation: Option<&Curation>,
    o: &VizOptions,
    progress: &dyn Progress,
    between: &mut dyn FnMut() -> Result<()>,
) -> Result<(u64, u64)> {
    let rows = ds.frames(e.episode_index)?;
    let scores = curation.map(|c| {
        let range = e.dataset_from_index as usize..e.dataset_to_index as usize;
        c.samples.get(range).unwrap_or_default()
    });
    // Scores of another dataset with as many frames would put ρ on the wrong frames.
    if let Some((k, (s, row))) = (scores.iter().flat_map(|s| s.iter()).zip(&rows).enumerate())
        .find(|(_, (s, row))| s.log_time_ns != row.log_time_ns)
    {
        return Err(Error::Options(format!(
            "the scores of episode {} frame {k} are of another frame (log time {} against \
             the dataset's {}): score this dataset first",
            e.episode_index, s.log_time_ns, row.log_time_ns
        )));
    }
    let mut maps = 0;
    let batch = o.batch_size.max(1);
    for (b, chunk) in rows.chunks(batch).enumerate() {
        between()?;
        let policy = model.map(|m| run_policy(ds, e, chunk, m, o)).transpose()?;
        for (i, row) in chunk.iter().enumerate() {
            rec.set_time_sequence("frame_index", row.frame_index);
            rec.set_duration_secs("timestamp", row.timestamp as f64);
            rec.set_timestamp_nanos_since_epoch("log_time", row.log_time_ns);
            let overlays = policy.as_ref().and_then(|p| p.maps.get(i));
            maps += log_frame(
                rec,
                &row.png,
                overlays.into_iter().flatten().zip(&o.attention),
            )?;
            rec.log(
                entity::ACTION,
                &rerun::Scalars::new(row.action.map(f64::from)),
            )?;
            if let Some(p) = &policy {
                rec.log(
                    entity::POLICY_MEAN,
                    &rerun::Scalars::new(p.mean[i].map(f64::from)),
                )?;
                rec.log(
                    entity::POLICY_STD,
                    &rerun::Scalars::new(p.std[i].map(f64::from)),
                )?;
            }
            if let Some(s) = scores.and_then(|s| s.get(b * batch + i)) {
                rec.log(entity::RHO, &rerun::Scalars::single(s.rho as f64))?;
                rec.log(entity::WEIGHT, &rerun::Scalars::single(s.weight as f64))?;
                rec.log(
                    entity::FLAGGED,
                    &rerun::Scalars::single(f64::from(u8::from(s.flagged))),
                )?;
                rec.log(entity::SURPRISE, &rerun::Scalars::single(s.surprise as f64))?;
                rec.log(
                    entity::CONTRADICTION,
                    &rerun::Scalars::single(s.contradiction as f64),
                )?;
            }
        }
        progress.advance(chunk.len() as u64);
    }
    // A flagged episode says why at its first frame: one flagged by its mean logp alone has
    // no segment to show it.
    for s in (curation.iter().flat_map(|c| &c.episodes))
        .filter(|s| s.episode_index as u64 == e.episode_index && s.flagged)
    {
        rec.set_time_sequence("frame_index", 0);
        rec.set_duration_secs("timestamp", 0.0);
        rec.set_timestamp_nanos_since_epoch("log_time", s.start_log_time_ns);
        let text = format!("episode {} flagged: {}", s.episode_index, s.reason);
        rec.log(
            entity::SEGMENTS,
            &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::WARN),
        )?;
    }
    for s in curation
        .iter()
        .flat_map(|c| &c.segments)
        .filter(|s| s.episode_index as u64 == e.episode_index)
    {
        let fps = ds.info.fps.max(1) as f64;
        rec.set_time_sequence("frame_index", s.start_frame);
        rec.set_duration_secs("timestamp", s.start_frame as f64 / fps);
        rec.set_timestamp_nanos_since_epoch("log_time", s.start_log_time_ns);
        let text = format!(
            "segment {}: frames {}..{} ({:.1}-{:.1} s of {}), mean surprise {:.1}, mean \
             contradiction of the other drives {:.1}, mean weight {:.3}, mean logp {:.2} (min \
             {:.2}): the policy or the other drives' actions at these images say otherwise",
            s.segment_index,
            s.start_frame,
            s.end_frame,
            s.start_frame as f64 / fps,
            s.end_frame as f64 / fps,
            s.source_file,
            s.mean_surprise,
            s.mean_contradiction,
            s.mean_weight,
            s.mean_logp,
            s.min_logp
        );
        rec.log(
            entity::SEGMENTS,
            &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::WARN),
        )?;
    }
    Ok((rows.len() as u64, maps))
}

/// Logs the episodes of `ds` (with the policy's outputs and attention maps when `run` is given,
/// and the q-weights and flags when `curation` is) to `sink`. `progress` counts frames;
/// `stop` (Ctrl-C) ends it before the next batch with [`Error::Interrupted`], and a file
/// being saved is then not written.
pub fn log_dataset(
    ds: &Dataset,
    run: Option<&Run>,
    curation: Option<&Curation>,
    o: &VizOptions,
    sink: &Sink,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<VizSummary> {
    if let Some(run) = run {
        run.policy.config().check_dataset(ds)?;
    }
    let model = run
        .map(|run| -> Result<Model> {
            let net = (!o.attention.is_empty())
                .then(|| Backprojection::of(&run.policy))
                .transpose()?;
            Ok(Model { run, net })
        })
        .transpose()?;
    let attention = match run {
        Some(_) => o.attention.clone(),
        None => Vec::new(),
    };
    let o = VizOptions {
        attention,
        ..o.clone()
    };
    let episodes: Vec<&EpisodeMeta> = match &o.episodes {
        None => ds.episodes.iter().collect(),
        Some(wanted) => wanted
            .iter()
            .map(|i| {
                ds.episodes.get(*i as usize).ok_or_else(|| {
                    Error::Options(format!(
                        "--episodes names episode {i}, the dataset has {}",
                        ds.episodes.len()
                    ))
                })
            })
            .collect::<Result<_>>()?,
    };
    progress.start("logging", episodes.iter().map(|e| e.length).sum(), "frames");
    let mut recordings = Recordings::new(sink);
    let mut summary = VizSummary {
        recordings: episodes.len(),
        frames: 0,
        attention_maps: 0,
        saved: None,
    };
    for e in &episodes {
        recordings.check(stop)?;
        let rec = recordings.open(
            &format!("episode {}", e.episode_index),
            &o.attention,
            &DATASET,
        )?;
        let mut between = || {
            recordings.check(stop)?;
            recordings.spill()
        };
        let (frames, maps) = log_episode(
            &rec,
            ds,
            e,
            model.as_ref(),
            curation,
            &o,
            progress,
            &mut between,
        )?;
        rec.flush_blocking()?;
        summary.frames += frames;
        summary.attention_maps += maps;
    }
    summary.saved = recordings.finish()?;
    progress.finish("");
    Ok(summary)
}

/// Several recordings on their way to one sink. For a file, a recording is held in memory
/// only until it is appended to the `.rrd` under its temporary name, as one more stream
/// (Rerun's decoder reads concatenated streams and merges those of one recording): at each
/// [`Recordings::spill`] (every batch of an episode), when the next opens, and at
/// [`Recordings::finish`]. So a save of any length holds one batch (a trial of `qbc drive`)
/// at a time. Dropped unfinished (an error, Ctrl-C), it removes the temporary file.
pub(crate) struct Recordings<'a> {
    sink: &'a Sink,
    /// The recording being logged to a file.
    current: Option<rerun::sink::MemorySinkStorage>,
    /// The `.rrd` being written: the file, its temporary name and the bytes written.
    file: Option<(std::io::BufWriter<std::fs::File>, TempFile, u64)>,
}

impl<'a> Recordings<'a> {
    pub(crate) fn new(sink: &'a Sink) -> Recordings<'a> {
        Recordings {
            sink,
            current: None,
            file: None,
        }
    }

    /// [`Error::Interrupted`] once `stop` is set (Ctrl-C), saying what is not written.
    pub(crate) fn check(&self, stop: &AtomicBool) -> Result<()> {
        if !stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        Err(Error::Interrupted(match self.sink {
            Sink::Save(path) => format!("{} not written", path.display()),
            Sink::Connect(_) | Sink::Spawn => "the viewer keeps what was sent".into(),
        }))
    }

    /// A new recording named `name`, with the blueprint of `layout` and the series styles sent.
    pub(crate) fn open(
        &mut self,
        name: &str,
        attention: &[Variant],
        layout: &Layout,
    ) -> Result<rerun::RecordingStream> {
        let builder = rerun::RecordingStreamBuilder::new(APPLICATION).recording_name(name);
        let rec = match self.sink {
            Sink::Save(path) => {
                self.append_current(path)?;
                let (rec, storage) = builder.memory()?;
                self.current = Some(storage);
                rec
            }
            Sink::Connect(url) => builder.connect_grpc_opts(url.clone())?,
            Sink::Spawn => builder.spawn()?,
        };
        // The SDK stamps every row with a `log_time` of its own, the wall clock when it was
        // logged, over the source log's clock that this timeline holds (DESIGN §9). So a
        // closed-loop trial, with no source log, has `frame_index` and `timestamp` only.
        rec.set_log_time_enabled(false);
        start(&rec, attention, layout)?;
        Ok(rec)
    }

    /// Appends what the recording being logged to a file holds so far to the temporary `.rrd`,
    /// as one more stream, and goes on logging it: a long episode is held a batch at a time.
    pub(crate) fn spill(&mut self) -> Result<()> {
        match self.sink {
            Sink::Save(path) => self.write_current(path),
            Sink::Connect(_) | Sink::Spawn => Ok(()),
        }
    }

    /// Appends the recording being logged (if any) to the temporary `.rrd` of `path`, and
    /// ends it.
    fn append_current(&mut self, path: &Path) -> Result<()> {
        self.write_current(path)?;
        self.current = None;
        Ok(())
    }

    /// Drains the recording being logged (if any) into the temporary `.rrd` of `path`.
    fn write_current(&mut self, path: &Path) -> Result<()> {
        use std::io::Write;
        let Some(storage) = &self.current else {
            return Ok(());
        };
        let bytes = (storage.drain_as_bytes())
            .map_err(|e| Error::Rerun(format!("{}: {e}", path.display())))?;
        let (file, tmp, written) = match &mut self.file {
            Some(open) => open,
            None => {
                qbc_schemas::create_parent(path)?;
                let tmp = qbc_schemas::temporary(path);
                let file = std::fs::File::create(&tmp).map_err(qbc_schemas::Error::io(&tmp))?;
                (self.file).insert((std::io::BufWriter::new(file), TempFile::new(tmp), 0))
            }
        };
        file.write_all(&bytes)
            .map_err(qbc_schemas::Error::io(tmp.path()))?;
        *written += bytes.len() as u64;
        Ok(())
    }

    /// Writes the `.rrd` of a file sink into place: its path and size.
    pub(crate) fn finish(mut self) -> Result<Option<(String, u64)>> {
        let Sink::Save(path) = self.sink else {
            return Ok(None);
        };
        self.append_current(path)?;
        let Some((file, tmp, written)) = self.file.take() else {
            // No recording at all: an empty stream.
            let bytes = rerun::sink::MemorySinkStorage::concat_memory_sinks_as_bytes(&[])
                .map_err(|e| Error::Rerun(format!("{}: {e}", path.display())))?;
            write_atomic(path, &bytes)?;
            return Ok(Some((path.display().to_string(), bytes.len() as u64)));
        };
        (file.into_inner().map_err(|e| e.into_error()))
            .and_then(|f| f.sync_all())
            .map_err(qbc_schemas::Error::io(tmp.path()))?;
        tmp.persist(path)?;
        Ok(Some((path.display().to_string(), written)))
    }
}
