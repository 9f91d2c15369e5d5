//! Closed loop (DESIGN §10): a controller drives the chair from each pattern's start. The
//! camera frame is rendered, JPEG-coded and decoded and resized exactly as `qbc ingest` does, at
//! the camera's 10 Hz; the chair moves at 50 Hz on the last command. A trial ends once the
//! chair has rested for 2 s after moving, has not moved for 10 s (stuck at a wall), has run
//! 3 m past the line, has turned back 2 m along its route, or is out of time.
//!
//! Metrics per trial: success (stopped within ±0.3 m of the line), the stop-distance error,
//! whether it crossed the line (more than 0.3 m past it at any time), wall contacts, lateral RMS
//! from the centre line, steering jitter (mean |Δturn| between frames), and, for a policy, the
//! share of VisualBackProp's mass on the stop sign while it is in view (original and
//! modified).

use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Tensor};
use rayon::prelude::*;
use serde::Serialize;

use qbc_ingest::image::{JpegDecode, compressed_frame};
use qbc_ingest::msg::CompressedImageMsg;
use qbc_schemas::trial::DriveFrame;
use qbc_schemas::{Progress, encode_png};
use qbc_train::attention::{Backprojection, Variant, attention_maps, attention_mass, box_mask};
use qbc_train::{Policy, Run, hwc_to_chw};

use crate::chair::{Chair, Pose, RATE_HZ};
use crate::course::{Course, Pattern, Route};
use crate::error::{Error, Result};
use crate::record::{CAMERA_HZ, jpeg};
use crate::render::{Camera, Frame, render};

/// Within this distance of the line (m) a stop is a success; farther past it is a crossing.
pub const STOP_TOLERANCE: f64 = 0.3;
/// Seconds at rest that end a trial.
const REST_S: f64 = 2.0;
/// Seconds without moving (resting or pinned against a wall) that end a trial.
const STUCK_S: f64 = 10.0;
/// How far past the line (m) a trial goes on before it ends.
const RUN_ON: f64 = 3.0;
/// How far back from its farthest point along the route (m) a chair may go before the trial
/// ends: it has turned round, and driven on the wrong way its position would project onto
/// other legs of the route (once as "crossed the line", lateral offsets of metres).
/// (A projection jumps by at most 2·(1 − r/√2) m on an inner corner's diagonal for a chair of
/// radius r: 1.5 m for the default 0.35 m, under this.)
const TURN_BACK: f64 = 2.0;

/// What a controller is shown each control tick.
pub struct Observation<'a> {
    /// The new camera frame as the dataset holds it (RGB at the policy's size), on camera ticks.
    pub image: Option<&'a [u8]>,
    /// The rendered frame itself (camera size), on camera ticks.
    pub frame: Option<&'a Frame>,
    /// The chair's true pose (for scripted controllers; a policy only sees the image).
    pub pose: Pose,
    /// The route being driven.
    pub route: &'a Route,
}

/// Anything that drives the chair: `[forward, turn]` for each tick.
pub trait Controller {
    /// The image size the controller takes (width, height).
    fn image_size(&self) -> (u32, u32);
    /// How its frames' JPEG is decoded: the way its dataset was ingested.
    fn jpeg_decode(&self) -> JpegDecode {
        JpegDecode::default()
    }
    /// The command for this tick.
    fn act(&mut self, obs: &Observation) -> Result<[f64; 2]>;
}

/// The attention on the sign for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SignAttention {
    /// Share of the original VisualBackProp's mass inside the sign's box.
    pub original: f64,
    /// The same for the paper's modified VisualBackProp.
    pub modified: f64,
}

/// The attention maps measured and recorded, in this order.
pub const VARIANTS: [Variant; 2] = [Variant::Original, Variant::Modified];

/// A trained policy's mean action as a controller, recomputed on each new frame.
pub struct PolicyController<'a> {
    policy: &'a Policy,
    /// The backprojection, for the measurement or the recording.
    attention: Option<Backprojection>,
    /// Whether the attention on the sign is measured (a recording alone does not ask for it).
    measure: bool,
    last: [f64; 2],
    jpeg_decode: JpegDecode,
    /// Attention on the sign for each frame it was in view (when asked for).
    pub on_sign: Vec<SignAttention>,
    /// Every frame with what the policy did and where it looked (when asked for).
    pub recording: Option<Vec<DriveFrame>>,
}

impl<'a> PolicyController<'a> {
    /// Drives with `run`'s policy on frames decoded by `jpeg_decode`; with `attention`, also
    /// measures where it looks; with `record`, keeps every frame for a Rerun recording.
    pub fn new(
        run: &'a Run,
        jpeg_decode: JpegDecode,
        attention: bool,
        record: bool,
    ) -> Result<PolicyController<'a>> {
        Ok(PolicyController {
            policy: &run.policy,
            attention: (attention || record)
                .then(|| Backprojection::of(&run.policy))
                .transpose()?,
            measure: attention,
            last: [0.0; 2],
            jpeg_decode,
            on_sign: Vec::new(),
            recording: record.then(Vec::new),
        })
    }
}

impl Controller for PolicyController<'_> {
    fn image_size(&self) -> (u32, u32) {
        let s = self.policy.config().image_size as u32;
        (s, s)
    }

    fn jpeg_decode(&self) -> JpegDecode {
        self.jpeg_decode
    }

    fn act(&mut self, obs: &Observation) -> Result<[f64; 2]> {
        let Some(image) = obs.image else {
            return Ok(self.last);
        };
        let (w, h) = self.image_size();
        let (w, h) = (w as usize, h as usize);
        // Planar bytes, as the dataset's frames are batched for the policy.
        let mut chw = vec![0u8; image.len()];
        hwc_to_chw(image, &mut chw);
        let x = Tensor::from_vec(chw, (1, 3, h, w), &Device::Cpu)?;
        let mean: Vec<f32> = self.policy.forward(&x)?.mean.flatten_all()?.to_vec1()?;
        let [forward, turn] = mean
            .get(..2)
            .and_then(|m| <[f32; 2]>::try_from(m).ok())
            .ok_or_else(|| {
                Error::Options(format!("the policy has {} actions, not 2", mean.len()))
            })?;
        self.last = [f64::from(forward), f64::from(turn)];
        let Some(frame) = obs.frame else {
            return Ok(self.last);
        };
        // The box in the camera's pixels, scaled to the policy's input as ingest resizes.
        let (sx, sy) = (
            w as f64 / f64::from(frame.width),
            h as f64 / f64::from(frame.height),
        );
        let sign = frame.sign_box.map(|b| {
            [
                f64::from(b[0]) * sx,
                f64::from(b[1]) * sy,
                f64::from(b[2]) * sx,
                f64::from(b[3]) * sy,
            ]
        });
        let measured = sign.filter(|_| self.measure);
        let wanted = self.recording.is_some() || measured.is_some();
        let maps = match (&self.attention, wanted) {
            (Some(net), true) => attention_maps(self.policy, net, &x, &VARIANTS)?
                .pop()
                .unwrap_or_default(),
            _ => Vec::new(),
        };
        if let (Some(b), [original, modified]) = (measured, maps.as_slice()) {
            let pixels = (
                b[0].floor() as usize,
                b[1].floor() as usize,
                b[2].ceil() as usize,
                b[3].ceil() as usize,
            );
            let mask = box_mask(w, h, pixels);
            self.on_sign.push(SignAttention {
                original: attention_mass(original, &mask),
                modified: attention_mass(modified, &mask),
            });
        }
        if let Some(recording) = &mut self.recording {
            let (s, lateral) = obs.route.project(obs.pose.position);
            recording.push(DriveFrame {
                png: encode_png(image, w as u32, h as u32)?,
                action: [forward, turn],
                maps,
                sign_box: sign.map(|b| b.map(|v| v as f32)),
                to_line: obs.route.line_s - s,
                lateral,
            });
        }
        Ok(self.last)
    }
}

/// How one trial went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trial {
    /// The start pattern.
    pub pattern: String,
    /// Stopped within ±[`STOP_TOLERANCE`] of the line.
    pub success: bool,
    /// Where it came to rest relative to the line along the route (m, past positive); `None`
    /// when it never came to rest before the trial ended.
    pub stop_error: Option<f64>,
    /// More than [`STOP_TOLERANCE`] past the line at some moment.
    pub crossed: bool,
    /// Turned round: [`TURN_BACK`] back along the route from the farthest point it reached.
    pub turned_back: bool,
    /// Times it ran into a wall.
    pub contacts: u32,
    /// RMS distance from the centre line (m).
    pub lateral_rms: f64,
    /// Mean |Δturn| between consecutive camera frames.
    pub jitter: f64,
    /// Seconds driven.
    pub seconds: f64,
    /// Frames with the sign in view.
    pub sign_frames: usize,
    /// Mean attention on the sign over those frames (policies with attention only).
    pub attention_on_sign: Option<SignAttention>,
}

/// Drives `controller` from `pattern`'s start on `course` until the trial ends.
pub fn run_trial(
    course: &Course,
    camera: &Camera,
    chair: &Chair,
    pattern: Pattern,
    controller: &mut dyn Controller,
) -> Result<Trial> {
    let route = course.route(pattern);
    let (start, heading) = route.start();
    let mut pose = Pose {
        position: start,
        heading,
    };
    let per_frame = (RATE_HZ / CAMERA_HZ) as usize;
    let max_ticks = max_ticks(&route);
    let (w, h) = controller.image_size();
    let decode = controller.jpeg_decode();
    let (mut rest_ticks, mut moved, mut in_contact) = (0usize, false, false);
    let mut stuck_ticks = 0usize;
    let (mut contacts, mut lateral_sq, mut max_s, mut sign_frames) = (0u32, 0.0, 0.0f64, 0usize);
    let mut turns = Vec::new();
    let mut ticks = 0;
    let mut turned_back = false;
    while ticks < max_ticks {
        let (s, lateral) = route.project(pose.position);
        max_s = max_s.max(s);
        if s > route.line_s + RUN_ON {
            break;
        }
        if s < max_s - TURN_BACK {
            turned_back = true;
            break;
        }
        lateral_sq += lateral * lateral;
        let frame;
        let image;
        let obs = if ticks % per_frame == 0 {
            frame = render(course, camera, pose.position, pose.heading, 1.0);
            sign_frames += usize::from(frame.sign_box.is_some());
            image = as_ingested(&frame, camera, (w, h), decode)?;
            Observation {
                image: Some(&image),
                frame: Some(&frame),
                pose,
                route: &route,
            }
        } else {
            Observation {
                image: None,
                frame: None,
                pose,
                route: &route,
            }
        };
        let camera_tick = obs.image.is_some();
        let command = controller.act(&obs)?;
        // A NaN stick would pass the wall check and project to the route's start: a drive
        // judged on numbers that mean nothing.
        if !command.iter().all(|c| c.is_finite()) {
            return Err(Error::Command(format!(
                "the driver's command at tick {ticks} ({:.1} s) is not finite: {command:?}",
                ticks as f64 / f64::from(RATE_HZ)
            )));
        }
        if camera_tick {
            turns.push(command[1]);
        }
        let step = chair.step(course, pose, command);
        contacts += u32::from(step.contact && !in_contact);
        in_contact = step.contact;
        let turning = step.pose.heading != pose.heading;
        pose = step.pose;
        ticks += 1;
        // At rest means stopped by the stick: a chair pinned against a wall is not resting,
        // only stuck (which ends the trial after `STUCK_S`), and one turning on the spot is
        // not resting either.
        stuck_ticks = if step.speed.abs() > 0.0 {
            0
        } else {
            stuck_ticks + 1
        };
        if stuck_ticks as f64 >= STUCK_S * f64::from(RATE_HZ) {
            break;
        }
        if step.speed.abs() > 0.0 || step.contact || turning {
            moved |= step.speed.abs() > 0.0;
            rest_ticks = 0;
        } else if moved {
            rest_ticks += 1;
            if rest_ticks as f64 >= REST_S * f64::from(RATE_HZ) {
                break;
            }
        }
    }
    let (s, _) = route.project(pose.position);
    max_s = max_s.max(s);
    let rested = moved && rest_ticks as f64 >= REST_S * f64::from(RATE_HZ);
    let stop_error = rested.then_some(s - route.line_s);
    let jitter = turns.windows(2).map(|t| (t[1] - t[0]).abs()).sum::<f64>()
        / turns.len().saturating_sub(1).max(1) as f64;
    Ok(Trial {
        pattern: pattern.name(),
        success: stop_error.is_some_and(|e| e.abs() <= STOP_TOLERANCE),
        stop_error,
        crossed: max_s > route.line_s + STOP_TOLERANCE,
        turned_back,
        contacts,
        lateral_rms: (lateral_sq / ticks.max(1) as f64).sqrt(),
        jitter,
        seconds: ticks as f64 / f64::from(RATE_HZ),
        sign_frames,
        attention_on_sign: None,
    })
}

/// Control ticks a trial on `route` may last: the route at 0.2 m/s, and 20 s more.
fn max_ticks(route: &Route) -> usize {
    ((route.length() / 0.2 + 20.0) * f64::from(RATE_HZ)) as usize
}

/// Camera frames a trial on `route` may last (the ticks that render one).
fn max_frames(route: &Route) -> u64 {
    max_ticks(route).div_ceil((RATE_HZ / CAMERA_HZ) as usize) as u64
}

/// A controller whose camera frames move a progress bar, and which ends its trial with
/// [`Error::Interrupted`] once `stop` is set (Ctrl-C): a trial drives up to a minute.
struct Watched<'a, C> {
    inner: C,
    progress: &'a dyn Progress,
    stop: &'a AtomicBool,
    /// Camera frames seen.
    frames: u64,
}

impl<C: Controller> Controller for Watched<'_, C> {
    fn image_size(&self) -> (u32, u32) {
        self.inner.image_size()
    }

    fn jpeg_decode(&self) -> JpegDecode {
        self.inner.jpeg_decode()
    }

    fn act(&mut self, obs: &Observation) -> Result<[f64; 2]> {
        if obs.image.is_some() {
            if self.stop.load(Ordering::Relaxed) {
                return Err(Error::Interrupted("while driving in closed loop".into()));
            }
            self.frames += 1;
            self.progress.advance(1);
        }
        self.inner.act(obs)
    }
}

/// The frame as the dataset would hold it: JPEG-coded as the camera driver does, decoded and
/// area-resized by ingest's own function.
pub fn as_ingested(
    frame: &Frame,
    camera: &Camera,
    size: (u32, u32),
    decode: JpegDecode,
) -> Result<Vec<u8>> {
    let bytes = jpeg(&frame.rgb, camera)?;
    let msg = CompressedImageMsg {
        stamp_ns: 0,
        format: "jpeg",
        data: &bytes,
    };
    Ok(compressed_frame(&msg, size, decode)
        .map_err(Error::Image)?
        .data)
}

/// Every trial of one policy and their totals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveSummary {
    /// The run driven.
    pub run: String,
    /// One per pattern.
    pub trials: Vec<Trial>,
    /// Trials that stopped on the line.
    pub successes: usize,
    /// Trials that crossed the line.
    pub crossed: usize,
    /// Trials that turned back along their route.
    pub turned_back: usize,
    /// Mean |stop error| over the trials that came to rest (m).
    pub mean_abs_stop_error: Option<f64>,
    /// Wall contacts over all trials.
    pub contacts: u32,
    /// Mean lateral RMS (m).
    pub lateral_rms: f64,
    /// Mean steering jitter.
    pub jitter: f64,
    /// Mean attention on the sign over all trials' frames with it in view.
    pub attention_on_sign: Option<SignAttention>,
    /// Per trial (named by its pattern), every frame, when [`DriveOptions::record`] asked.
    #[serde(skip)]
    pub recordings: Vec<(String, Vec<DriveFrame>)>,
}

/// What closed-loop driving needs besides the policy.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveOptions {
    /// The starts to drive from.
    pub patterns: Vec<Pattern>,
    /// Seed of the course (the shelves): the training logs' seed.
    pub course_seed: u64,
    /// The camera.
    pub camera: Camera,
    /// The chair.
    pub chair: Chair,
    /// Measure the attention on the sign (costs a VisualBackProp per frame with it in view).
    pub attention: bool,
    /// Keep every frame of every trial for a Rerun recording ([`DriveSummary::recordings`]).
    pub record: bool,
    /// How frames are decoded: as the policy's dataset was ingested.
    pub jpeg_decode: JpegDecode,
}

impl Default for DriveOptions {
    /// All 8 patterns on the course of seed 0, the default camera and chair, attention
    /// measured, nothing recorded.
    fn default() -> Self {
        DriveOptions {
            patterns: Pattern::all(),
            course_seed: 0,
            camera: Camera::default(),
            chair: Chair::default(),
            attention: true,
            record: false,
            jpeg_decode: JpegDecode::default(),
        }
    }
}

/// The JPEG decoding `run`'s dataset was ingested with, when the dataset is still where the
/// run says and its provenance records it: a policy should see frames made as its data was.
pub fn dataset_decode(run: &Run) -> Option<JpegDecode> {
    let ds = qbc_schemas::Dataset::open(std::path::Path::new(&run.config.dataset)).ok()?;
    qbc_ingest::IngestOptions::recorded_jpeg_decode(&ds.sources.first()?.options_json)
}

/// Drives `run`'s policy from every start of `o`, the trials in parallel; `progress` counts
/// camera frames (a trial that ends early counts the frames it had left), and `stop` (Ctrl-C)
/// ends every trial at its next frame with [`Error::Interrupted`].
pub fn drive_policy(
    run: &Run,
    o: &DriveOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<DriveSummary> {
    let course = Course::new(o.course_seed);
    let budgets: Vec<u64> = (o.patterns.iter())
        .map(|p| max_frames(&course.route(*p)))
        .collect();
    progress.start("driving", budgets.iter().sum(), "frames");
    let trials = (o.patterns.par_iter().zip(&budgets))
        .map(|(p, budget)| {
            let inner = PolicyController::new(run, o.jpeg_decode, o.attention, o.record)?;
            let mut c = Watched {
                inner,
                progress,
                stop,
                frames: 0,
            };
            let mut t = run_trial(&course, &o.camera, &o.chair, *p, &mut c)?;
            progress.advance(budget.saturating_sub(c.frames));
            let c = c.inner;
            t.attention_on_sign = mean_attention(&c.on_sign);
            Ok((t, c.on_sign, c.recording))
        })
        .collect::<Result<Vec<_>>>()?;
    progress.finish("");
    let all: Vec<SignAttention> = (trials.iter())
        .flat_map(|(_, a, _)| a.iter().copied())
        .collect();
    let mut recordings = Vec::new();
    let mut done = Vec::new();
    for (t, _, recording) in trials {
        if let Some(frames) = recording {
            recordings.push((t.pattern.clone(), frames));
        }
        done.push(t);
    }
    let mut summary = summarise(run.dir.display().to_string(), done, mean_attention(&all));
    summary.recordings = recordings;
    Ok(summary)
}

fn mean_attention(a: &[SignAttention]) -> Option<SignAttention> {
    (!a.is_empty()).then(|| SignAttention {
        original: a.iter().map(|x| x.original).sum::<f64>() / a.len() as f64,
        modified: a.iter().map(|x| x.modified).sum::<f64>() / a.len() as f64,
    })
}

/// Totals of `trials`.
pub fn summarise(
    run: String,
    trials: Vec<Trial>,
    attention_on_sign: Option<SignAttention>,
) -> DriveSummary {
    let n = trials.len().max(1) as f64;
    let stops: Vec<f64> = trials.iter().filter_map(|t| t.stop_error).collect();
    DriveSummary {
        run,
        successes: trials.iter().filter(|t| t.success).count(),
        crossed: trials.iter().filter(|t| t.crossed).count(),
        turned_back: trials.iter().filter(|t| t.turned_back).count(),
        mean_abs_stop_error: (!stops.is_empty())
            .then(|| stops.iter().map(|e| e.abs()).sum::<f64>() / stops.len() as f64),
        contacts: trials.iter().map(|t| t.contacts).sum(),
        lateral_rms: trials.iter().map(|t| t.lateral_rms).sum::<f64>() / n,
        jitter: trials.iter().map(|t| t.jitter).sum::<f64>() / n,
        attention_on_sign,
        trials,
        recordings: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::{Driver, Style};
    use qbc_schemas::truth::DriveKind;

    /// The simulator's own driver without noise or delay: it sees the true pose.
    struct Scripted {
        driver: Driver,
        never_brakes: bool,
    }

    impl Controller for Scripted {
        fn image_size(&self) -> (u32, u32) {
            (96, 96)
        }
        fn act(&mut self, obs: &Observation) -> Result<[f64; 2]> {
            let a = self.driver.command(obs.pose).action;
            Ok(if self.never_brakes { [0.5, a[1]] } else { a })
        }
    }

    fn scripted(course: &Course, p: Pattern, never_brakes: bool) -> Scripted {
        let style = Style {
            noise: [0.0, 0.0],
            delay: 0.0,
            rest: 0.0,
            ..Style::default()
        };
        let driver = Driver::new(course.route(p), DriveKind::Clean, style, 1.0, 0);
        Scripted {
            driver,
            never_brakes,
        }
    }

    #[test]
    fn a_perfect_controller_stops_on_the_line_from_every_start() {
        let course = Course::new(0);
        let (camera, chair) = (Camera::default(), Chair::default());
        let trials: Vec<Trial> = Pattern::all()
            .into_iter()
            .map(|p| {
                run_trial(
                    &course,
                    &camera,
                    &chair,
                    p,
                    &mut scripted(&course, p, false),
                )
                .expect("trial")
            })
            .collect();
        for t in &trials {
            assert!(t.success && !t.crossed, "{t:?}");
            assert_eq!(t.contacts, 0, "{t:?}");
            assert!(t.lateral_rms < 0.3 && t.sign_frames > 20, "{t:?}");
        }
        let s = summarise("scripted".into(), trials, None);
        assert_eq!((s.successes, s.crossed), (8, 0));
    }

    #[test]
    fn a_controller_that_never_brakes_crosses_the_line() {
        let course = Course::new(0);
        let p = Pattern::all()[5];
        let t = run_trial(
            &course,
            &Camera::default(),
            &Chair::default(),
            p,
            &mut scripted(&course, p, true),
        )
        .expect("trial");
        // It drives on past the line, round the corner or into a wall.
        assert!(t.crossed && !t.success, "{t:?}");
        assert!(t.stop_error.is_none_or(|e| e > STOP_TOLERANCE), "{t:?}");
    }

    /// A scripted stick: each command held until its time (s) since the start.
    struct Timed {
        script: Vec<(f64, [f64; 2])>,
        t: f64,
    }

    impl Timed {
        fn new(script: Vec<(f64, [f64; 2])>) -> Timed {
            Timed { script, t: 0.0 }
        }
    }

    impl Controller for Timed {
        fn image_size(&self) -> (u32, u32) {
            (96, 96)
        }
        fn act(&mut self, _: &Observation) -> Result<[f64; 2]> {
            self.t += 1.0 / f64::from(RATE_HZ);
            let t = self.t;
            Ok((self.script.iter())
                .find(|(until, _)| t < *until)
                .map_or([0.0, 0.0], |(_, stick)| *stick))
        }
    }

    #[test]
    fn turning_on_the_spot_is_not_resting() {
        let course = Course::new(0);
        let p = Pattern::all()[0];
        // Drives on for 3 s, turns on the spot for 3 s, then lets go of the stick.
        let mut c = Timed::new(vec![(3.0, [0.6, 0.0]), (6.0, [0.0, 0.5])]);
        let t =
            run_trial(&course, &Camera::default(), &Chair::default(), p, &mut c).expect("trial");
        // Rested for 2 s once the turning stopped, not 2 s into it.
        assert!(t.stop_error.is_some() && t.seconds > 7.5, "{t:?}");
    }

    #[test]
    fn a_command_that_is_not_a_number_ends_the_trial_with_an_error() {
        let course = Course::new(0);
        let p = Pattern::all()[0];
        let mut c = Timed::new(vec![(1.0, [0.6, 0.0]), (f64::INFINITY, [f64::NAN, 0.0])]);
        let e = run_trial(&course, &Camera::default(), &Chair::default(), p, &mut c)
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("not finite") && e.contains("1.0 s")),
            "{e:?}"
        );
    }

    /// Counts what a progress bar is told.
    #[derive(Default)]
    struct Counted(std::sync::atomic::AtomicU64);

    impl Progress for Counted {
        fn advance(&self, n: u64) {
            self.0.fetch_add(n, Ordering::Relaxed);
        }
    }

    #[test]
    fn a_watched_trial_counts_its_camera_frames_and_stops_on_ctrl_c() {
        let course = Course::new(0);
        let p = Pattern::all()[0];
        let (progress, stop) = (Counted::default(), AtomicBool::new(false));
        let mut c = Watched {
            inner: scripted(&course, p, false),
            progress: &progress,
            stop: &stop,
            frames: 0,
        };
        let t =
            run_trial(&course, &Camera::default(), &Chair::default(), p, &mut c).expect("trial");
        // One frame every fifth tick from the first, within the trial's budget.
        let ticks = (t.seconds * f64::from(RATE_HZ)).round() as u64;
        assert_eq!(c.frames, ticks.div_ceil(5), "{t:?}");
        assert_eq!(progress.0.load(Ordering::Relaxed), c.frames);
        assert!(c.frames < max_frames(&course.route(p)));
        stop.store(true, Ordering::Relaxed);
        let e = run_trial(&course, &Camera::default(), &Chair::default(), p, &mut c);
        assert!(matches!(e, Err(Error::Interrupted(_))), "{:?}", e.err());
    }

    #[test]
    fn a_chair_that_turns_round_ends_its_trial_without_crossing() {
        let course = Course::new(0);
        let p = Pattern::all()[1];
        // Drives on for 6 s, turns round on a tight arc, then drives back.
        let pi = std::f64::consts::PI;
        let mut c = Timed::new(vec![
            (6.0, [0.6, 0.0]),
            (6.0 + pi, [0.3, 1.0]),
            (f64::INFINITY, [0.6, 0.0]),
        ]);
        let t =
            run_trial(&course, &Camera::default(), &Chair::default(), p, &mut c).expect("trial");
        assert!(t.turned_back && !t.crossed && !t.success, "{t:?}");
        // Ended on its own leg of the route: the offset stays within the corridor.
        assert!(t.lateral_rms < 1.0, "{t:?}");
        assert!(t.seconds < 6.0 + std::f64::consts::PI + 6.0, "{t:?}");
    }

    #[test]
    fn frames_reach_the_controller_as_ingest_makes_them() {
        let course = Course::new(0);
        let camera = Camera::default();
        let frame = render(&course, &camera, [5.0, 1.0], 0.0, 1.0);
        // Area resizing of the JPEG-coded frame: close to the plain area mean of the render,
        // whichever way the JPEG is decoded.
        let plain = qbc_ingest::image::resize_area(
            &qbc_ingest::image::Rgb {
                width: 320,
                height: 240,
                data: frame.rgb.clone(),
            },
            96,
            96,
        );
        for decode in [JpegDecode::Full, JpegDecode::Scaled] {
            let image = as_ingested(&frame, &camera, (96, 96), decode).expect("ingested");
            assert_eq!(image.len(), 96 * 96 * 3);
            let worst = image
                .iter()
                .zip(&plain.data)
                .map(|(a, b)| (i16::from(*a) - i16::from(*b)).abs())
                .max();
            assert!(worst.is_some_and(|w| w < 40), "{decode:?}: {worst:?}");
        }
    }
}
