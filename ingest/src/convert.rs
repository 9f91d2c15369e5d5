//! One log to staged episodes: choose topics, read actions and image times (pass 1), plan the
//! episodes, then decode and resize only the frames that will be kept (pass 2, in parallel).

use std::collections::{BTreeMap, HashMap};

use rayon::prelude::*;
use serde::Serialize;

use qbc_schemas::{
    DatasetWriter, FrameImage, PartWriter, Progress, RawAction, Source, SplitReason,
};

use crate::container::{Format, LogFile, Topic};
use crate::episode::{self, ActionSample, Drops, ImageStamp, PlannedEpisode, Protocol};
use crate::error::{Error, Fault, FaultKind, Result};
use crate::image::{self, JpegDecode, Rgb};
use crate::log;
use crate::msg::{self, ActionMsg, MsgKind, Wire};
use crate::options::{IngestOptions, Stamp};
use crate::select::{self, Choice};

/// Faults kept verbatim per log (all are counted).
const FAULTS_KEPT: usize = 20;
/// Images decoded per parallel batch.
const BATCH: usize = 64;

/// What happened to one converted log.
#[derive(Debug, Clone, Serialize)]
pub struct LogReport {
    /// The log.
    pub file: String,
    /// Its storage formats.
    pub formats: Vec<Format>,
    /// The image topic read.
    pub image_topic: ChosenTopic,
    /// The action topic read.
    pub action_topic: ChosenTopic,
    /// Frame rate written (the camera's, or `--fps`).
    pub rate_hz: f64,
    /// Image messages read.
    pub image_messages: u64,
    /// Action messages read (and usable).
    pub action_messages: u64,
    /// Episodes staged.
    pub episodes: u64,
    /// Frames staged.
    pub frames: u64,
    /// Frames dropped while planning.
    pub drops: Drops,
    /// Faults and repairs, counted by kind.
    pub fault_counts: BTreeMap<String, u64>,
    /// The first faults in full.
    pub faults: Vec<Fault>,
}

/// A topic a conversion read, and why it was chosen.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChosenTopic {
    /// Topic name.
    pub name: String,
    /// Message type as recorded.
    pub msg_type: String,
    /// Why it was chosen (named by an option, the preferred name, the only one of its kind).
    pub reason: String,
}

impl From<&Choice> for ChosenTopic {
    fn from(c: &Choice) -> Self {
        ChosenTopic {
            name: c.topic.name.clone(),
            msg_type: c.topic.msg_type.clone(),
            reason: c.reason.clone(),
        }
    }
}

#[derive(Default)]
struct Faults {
    counts: BTreeMap<String, u64>,
    kept: Vec<Fault>,
}

impl Faults {
    fn push(&mut self, f: Fault) {
        *self.counts.entry(f.kind.name().to_string()).or_default() += 1;
        if self.kept.len() < FAULTS_KEPT {
            self.kept.push(f);
        }
    }
}

/// Maps an action message to `[forward, turn]` and the raw values it was scaled from;
/// `Err(kind)` drops it.
fn to_action(
    m: &ActionMsg,
    o: &IngestOptions,
    scale: [f64; 2],
    clamped: &mut u64,
) -> std::result::Result<([f32; 2], [f64; 2]), FaultKind> {
    let raw = match m {
        ActionMsg::Joy { axes, .. } => {
            let (Some(f), Some(t)) = (axes.get(o.action_axes[0]), axes.get(o.action_axes[1]))
            else {
                return Err(FaultKind::ShortJoyAxes);
            };
            [*f as f64, *t as f64]
        }
        ActionMsg::Twist {
            linear_x,
            angular_z,
            ..
        } => [*linear_x, *angular_z],
    };
    let scaled = [raw[0] / scale[0], raw[1] / scale[1]];
    if !scaled.iter().all(|v| v.is_finite()) {
        return Err(FaultKind::NonFiniteAction);
    }
    if scaled.iter().any(|v| v.abs() > 1.0) {
        *clamped += 1;
    }
    let action = scaled.map(|v| v.clamp(-1.0, 1.0) as f32);
    Ok((action, raw))
}

/// What one unit of action is in messages of `kind` ([`RawAction::scale`]).
fn action_scale(kind: MsgKind, o: &IngestOptions) -> [f64; 2] {
    match kind {
        MsgKind::Twist | MsgKind::TwistStamped => [o.max_linear, o.max_angular],
        _ => [1.0, 1.0],
    }
}

fn image_stamp(kind: MsgKind, wire: Wire, data: &[u8]) -> std::result::Result<i64, String> {
    match kind {
        MsgKind::Image => msg::image(data, wire)
            .map(|m| m.stamp_ns)
            .map_err(|e| e.to_string()),
        _ => msg::compressed_image(data, wire)
            .map(|m| m.stamp_ns)
            .map_err(|e| e.to_string()),
    }
}

/// Decodes one image message and resizes it to the dataset size.
pub(crate) fn render(
    kind: MsgKind,
    wire: Wire,
    data: &[u8],
    size: (u32, u32),
    decode: JpegDecode,
) -> std::result::Result<Rgb, String> {
    match kind {
        MsgKind::Image => {
            let rgb = image::raw_to_rgb(&msg::image(data, wire).map_err(|e| e.to_string())?)?;
            Ok(image::resize_area(&rgb, size.0, size.1))
        }
        _ => image::compressed_frame(
            &msg::compressed_image(data, wire).map_err(|e| e.to_string())?,
            size,
            decode,
        ),
    }
}

fn wire_of(c: &Choice) -> Wire {
    c.topic.wire.unwrap_or(Wire::Cdr)
}

/// Converts one log into a part staged by `writer`. `key` is its resume key; `progress`
/// grows by the frames planned and advances as they are staged.
pub fn convert(
    log: &LogFile,
    key: &str,
    o: &IngestOptions,
    writer: &DatasetWriter,
    progress: &dyn Progress,
) -> Result<LogReport> {
    progress.status(&format!("reading {}", log.name()));
    let mut reader = log::Reader::new(log);
    let topics = reader.topics()?;
    let img = select::image(&log.path, &topics, o.image_topic.as_deref())?;
    let act = select::action(&log.path, &topics, o.action_topic.as_deref())?;
    if o.stamp == Stamp::Header && act.kind == MsgKind::Twist {
        return Err(Error::BadTopic {
            path: log.path.clone(),
            topic: act.topic.name.clone(),
            message: "geometry_msgs/Twist has no header stamp; use --stamp log".into(),
        });
    }
    let (img_wire, act_wire) = (wire_of(&img), wire_of(&act));
    let mut faults = Faults::default();
    let mut actions: Vec<ActionSample> = Vec::new();
    let mut images: Vec<ImageStamp> = Vec::new();
    let mut clamped = 0;
    let scale = action_scale(act.kind, o);
    let mut seq = 0usize;
    let wanted = |t: &Topic| t.name == img.topic.name || t.name == act.topic.name;

    // Pass 1: every action, and the time of every image.
    let scan = reader.scan(&wanted, &mut |t, log_time, data| {
        if t.name == act.topic.name {
            match msg::action(data, act_wire, act.kind) {
                Ok(m) => match to_action(&m, o, scale, &mut clamped) {
                    Ok((a, raw)) => {
                        let time_ns = match (&m, o.stamp) {
                            (ActionMsg::Joy { stamp_ns, .. }, Stamp::Header) => *stamp_ns,
                            (
                                ActionMsg::Twist {
                                    stamp_ns: Some(s), ..
                                },
                                Stamp::Header,
                            ) => *s,
                            _ => log_time,
                        };
                        actions.push(ActionSample {
                            time_ns,
                            action: a,
                            raw,
                        });
                    }
                    Err(kind) => faults.push(
                        Fault::new(kind, format!("action at log time {log_time} dropped"))
                            .topic(&t.name),
                    ),
                },
                Err(e) => faults.push(
                    Fault::new(
                        FaultKind::Decode,
                        format!("action at log time {log_time}: {e}"),
                    )
                    .topic(&t.name),
                ),
            }
        } else {
            let time_ns = match o.stamp {
                Stamp::Log => Ok(log_time),
                Stamp::Header => image_stamp(img.kind, img_wire, data),
            };
            match time_ns {
                Ok(time_ns) => images.push(ImageStamp {
                    seq,
                    time_ns,
                    log_time_ns: log_time,
                }),
                Err(e) => faults.push(
                    Fault::new(
                        FaultKind::Decode,
                        format!("image at log time {log_time}: {e}"),
                    )
                    .topic(&t.name),
                ),
            }
            seq += 1;
        }
        Ok(())
    })?;
    for f in scan.faults {
        faults.push(f);
    }
    if clamped > 0 {
        faults.counts.insert("clamped_action".into(), clamped);
    }
    actions.sort_by_key(|a| a.time_ns);
    images.sort_by_key(|i| i.time_ns);
    let image_messages = seq as u64;
    // `None` with fewer than two frames at distinct times: no rate to measure.
    let measured_hz = episode::median_interval(&images).map(|dt| 1e9 / dt as f64);
    let protocol = Protocol {
        still: o.still,
        split_on_stop_s: o.split_on_stop_s,
        max_age_s: o.max_age_s,
        split: o.split,
        fps: o.fps,
    };
    let (planned, drops) = episode::plan(&images, &actions, &protocol);
    if planned.is_empty() {
        let message = format!(
            "{} image and {} action messages, but no frame is inside a drive (frames dropped: {drops})",
            image_messages,
            actions.len()
        );
        return Err(Error::NoFrames {
            path: log.path.clone(),
            message,
        });
    }

    // Pass 2: decode and resize the kept frames, a batch at a time in parallel, and stage them
    // in time order as they come: a log of any length holds about a batch of frames.
    let mut needed = vec![false; seq];
    for f in planned.iter().flat_map(|e| &e.frames) {
        needed[f.image.seq] = true;
    }
    // A log without a rate of its own takes the one asked for; without one it cannot be told
    // apart from a camera at another rate than the other logs', which would fail them all.
    let rate_hz = match (measured_hz, o.fps) {
        (Some(r), Some(f)) => r.min(f as f64),
        (Some(r), None) => r,
        (None, Some(f)) => f as f64,
        (None, None) => {
            return Err(Error::NoFrames {
                path: log.path.clone(),
                message: format!(
                    "{image_messages} image message(s) at no more than one time: no camera \
                     rate to measure (give one with --fps)"
                ),
            });
        }
    };
    let file = log.path.display().to_string();
    let options_json = o.to_json();
    // Provenance names the log from anywhere; the report keeps the path as the user gave it.
    let absolute = std::path::absolute(&log.path).unwrap_or_else(|_| log.path.clone());
    let absolute = absolute.display().to_string();
    let source = |range: Option<(i64, i64)>, split_reason: SplitReason, raw: Vec<[f64; 2]>| {
        let (start, end) = range.unwrap_or_default();
        Source {
            file: absolute.clone(),
            key: key.into(),
            image_topic: img.topic.name.clone(),
            image_type: img.topic.msg_type.clone(),
            action_topic: act.topic.name.clone(),
            action_type: act.topic.msg_type.clone(),
            start_log_time_ns: start,
            end_log_time_ns: end,
            split_reason,
            options_json: options_json.clone(),
            raw_action: Some(RawAction { scale, values: raw }),
        }
    };
    let mut stager = Stager {
        planned: &planned,
        next: (0, 0),
        decoded: HashMap::new(),
        waiting_bytes: 0,
        part: writer.stage_part(key, &file, rate_hz)?,
        raw: Vec::new(),
        split: o.split,
        source: &source,
        progress,
    };
    progress.grow(planned.iter().map(|e| e.frames.len() as u64).sum());
    let mut batch: Vec<(usize, Vec<u8>)> = Vec::with_capacity(BATCH);
    let mut first_error: Option<String> = None;
    let mut flush = |batch: &mut Vec<(usize, Vec<u8>)>,
                     stager: &mut Stager<'_, _>,
                     faults: &mut Faults|
     -> Result<()> {
        // Decoding, resizing and encoding for storage run in parallel; frames are staged in
        // order after.
        let (w, h) = o.size;
        // An image that does not decode is a lost frame; one that cannot be encoded is a
        // fault of this program and stops the log.
        type Stored = qbc_schemas::Result<std::result::Result<FrameImage, String>>;
        let out: Vec<(usize, Stored)> = batch
            .par_drain(..)
            .map(|(s, data)| {
                let stored = match render(img.kind, img_wire, &data, o.size, o.jpeg_decode) {
                    Ok(rgb) => FrameImage::encode(&rgb.data, (h, w)).map(Ok),
                    Err(e) => Ok(Err(e)),
                };
                (s, stored)
            })
            .collect();
        for (s, r) in out {
            let r = r?;
            if let Err(e) = &r {
                first_error.get_or_insert_with(|| e.clone());
                faults.push(
                    Fault::new(FaultKind::BadImage, format!("image #{s}: {e}"))
                        .topic(&img.topic.name),
                );
            }
            stager.hold(s, r.ok());
        }
        stager.stage_ready()
    };
    // Frames decoded ahead of their turn wait; stamps put a frame out of file order by a few
    // messages, not by gigabytes. (Checked while reading: at the end, the frames still waiting
    // are staged with the missing ones lost.)
    let max_waiting = o.max_reorder_mb.saturating_mul(1 << 20);
    let out_of_order = |waiting: usize| -> Result<()> {
        if waiting as u64 <= max_waiting {
            return Ok(());
        }
        let why = match o.stamp {
            Stamp::Header => "header stamps far from the recording order; ingest with --stamp log",
            Stamp::Log => "files or chunks far out of time order; raise --max-reorder-mb",
        };
        Err(Error::Image {
            path: log.path.clone(),
            topic: img.topic.name.clone(),
            message: format!(
                "over {} MB of frames wait for one earlier by its time but later in the file \
                 (--max-reorder-mb): {why}",
                o.max_reorder_mb
            ),
        })
    };
    progress.status(&format!("decoding {}", log.name()));
    let mut k = 0usize;
    reader.scan(&|t| t.name == img.topic.name, &mut |_, _, data| {
        if needed.get(k).copied().unwrap_or(false) {
            batch.push((k, data.to_vec()));
            if batch.len() == BATCH {
                flush(&mut batch, &mut stager, &mut faults)?;
                out_of_order(stager.waiting_bytes)?;
            }
        }
        k += 1;
        Ok(())
    })?;
    flush(&mut batch, &mut stager, &mut faults)?;
    // A frame pass 2 never reached (the log changed under us) is a lost frame like a bad image.
    for s in (k..seq).filter(|s| needed[*s]) {
        stager.hold(s, None);
    }
    stager.stage_ready()?;
    let (episodes, frames) = (stager.part.episodes(), stager.part.frames());
    if episodes == 0 {
        return Err(Error::Image {
            path: log.path.clone(),
            topic: img.topic.name.clone(),
            message: first_error.unwrap_or_else(|| "no image could be decoded".into()),
        });
    }
    stager.part.finish()?;
    Ok(LogReport {
        file,
        formats: log.parts.iter().map(|(_, f)| *f).collect(),
        image_topic: (&img).into(),
        action_topic: (&act).into(),
        rate_hz,
        image_messages,
        action_messages: actions.len() as u64,
        episodes: episodes as u64,
        frames,
        drops,
        fault_counts: faults.counts,
        faults: faults.kept,
    })
}

/// Stages the planned frames in their time order as their images are decoded (pass 2 decodes
/// in file order, which header stamps may make differ a little).
struct Stager<'a, S: Fn(Option<(i64, i64)>, SplitReason, Vec<[f64; 2]>) -> Source> {
    planned: &'a [PlannedEpisode],
    /// The next planned frame to stage: (episode, frame).
    next: (usize, usize),
    /// Encoded images by message number, waiting for their turn; `None` did not decode.
    decoded: HashMap<usize, Option<FrameImage>>,
    /// What `decoded` holds, in bytes.
    waiting_bytes: usize,
    part: PartWriter,
    /// The raw actions of the open episode's frames.
    raw: Vec<[f64; 2]>,
    split: bool,
    /// The provenance of an episode with this time range, end and raw actions.
    source: &'a S,
    /// Advanced by every planned frame staged (or lost).
    progress: &'a dyn Progress,
}

impl<S: Fn(Option<(i64, i64)>, SplitReason, Vec<[f64; 2]>) -> Source> Stager<'_, S> {
    /// Keeps message `seq`'s frame (`None`: lost) until its turn.
    fn hold(&mut self, seq: usize, image: Option<FrameImage>) {
        self.waiting_bytes += image.as_ref().map_or(0, FrameImage::stored_bytes);
        self.decoded.insert(seq, image);
    }

    /// Stages every planned frame whose image is decoded, up to the first still missing.
    fn stage_ready(&mut self) -> Result<()> {
        while let Some(p) = self.planned.get(self.next.0) {
            let Some(f) = p.frames.get(self.next.1) else {
                self.end_episode(p.reason)?;
                self.next = (self.next.0 + 1, 0);
                continue;
            };
            let Some(image) = self.decoded.remove(&f.image.seq) else {
                return Ok(());
            };
            self.waiting_bytes -= image.as_ref().map_or(0, FrameImage::stored_bytes);
            match image {
                Some(image) => {
                    (self.part).push_image(image, f.action, f.image.log_time_ns, None)?;
                    self.raw.push(f.raw);
                }
                // An image that did not decode is a lost frame: the episode ends before it,
                // as in `episode::plan`, so the later frames keep their true timestamps.
                None if self.split => self.end_episode(SplitReason::LostFrames)?,
                None => {}
            }
            self.progress.advance(1);
            self.next.1 += 1;
        }
        Ok(())
    }

    fn end_episode(&mut self, reason: SplitReason) -> Result<()> {
        let raw = std::mem::take(&mut self.raw);
        let source = (self.source)(self.part.open_time_range(), reason, raw);
        Ok(self.part.end_episode(source)?)
    }
}
