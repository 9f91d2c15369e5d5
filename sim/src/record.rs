//! Simulated drives written as the real chair writes them: one ROS 2 MCAP per drive with the
//! camera as JPEG `sensor_msgs/msg/CompressedImage` at 10 Hz and the joystick as
//! `sensor_msgs/msg/Joy` at 50 Hz (axes `[turn, forward]`, DESIGN §4), and its ground truth
//! beside it (`drive-007.truth.json`, [`qbc_schemas::truth`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use qbc_ingest::Ros2McapWriter;
use qbc_schemas::Progress;
use qbc_schemas::truth::{DriveKind, DriveTruth, FrameTruth, LogTruth};

use crate::chair::{Chair, Pose, RATE_HZ};
use crate::course::{Course, Pattern};
use crate::driver::{Driver, Style};
use crate::error::{Error, Result};
use crate::render::{Camera, render};

/// Image topic, as the chair's RealSense driver publishes it.
pub const IMAGE_TOPIC: &str = "/camera/camera/color/image_raw/compressed";
/// Joystick topic, as the WHILL driver publishes it.
pub const ACTION_TOPIC: &str = "/whill/states/joy";
/// Camera rate (Hz).
pub const CAMERA_HZ: u32 = 10;
/// JPEG quality of the camera frames.
pub const JPEG_QUALITY: u8 = 85;
/// A recorded action departs from the clean driver's when an axis differs by more than this
/// (gaps of less than [`DEPARTURE_WINDOW_S`] between departing moments count as departing).
pub const DEPARTURE: f64 = 0.1;
/// See [`DEPARTURE`]: the longest gap bridged, seconds (a zigzag's zero crossings).
pub const DEPARTURE_WINDOW_S: f64 = 0.5;
/// Log time of the first drive; each later drive starts 1 000 s after the one before.
const START_NS: i64 = 1_750_000_000_000_000_000;
/// Most drives one `qbc sim` writes: a log of about a megabyte each, and log times 1 000 s
/// apart from [`START_NS`] stay far inside `i64` nanoseconds.
pub const MAX_DRIVES: usize = 100_000;
/// Longest drive (s): a driver that has not finished by then stops recording.
const MAX_DRIVE_S: f64 = 120.0;

/// What to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    /// Number of drives (one log each).
    pub drives: usize,
    /// How many of them are which wrong operation; the rest are clean.
    pub bad: Vec<(DriveKind, usize)>,
    /// The start patterns, taken in turn (drive `i` starts from `patterns[i % len]`).
    pub patterns: Vec<Pattern>,
    /// Seed of the course's shelves, the bad drives' places, the noise and the light.
    pub seed: u64,
    /// The camera.
    pub camera: Camera,
    /// The driver.
    pub style: Style,
    /// The chair.
    pub chair: Chair,
}

impl Default for SimOptions {
    /// 24 drives (each of the 8 patterns three times), two zigzag and two no-stop among them.
    fn default() -> Self {
        SimOptions {
            drives: 24,
            bad: vec![(DriveKind::Zigzag, 2), (DriveKind::NoStop, 2)],
            patterns: Pattern::all(),
            seed: 0,
            camera: Camera::default(),
            style: Style::default(),
            chair: Chair::default(),
        }
    }
}

impl SimOptions {
    /// The kind of every drive: the bad ones at seeded places among the clean ones.
    pub fn kinds(&self) -> Result<Vec<DriveKind>> {
        if self.drives > MAX_DRIVES {
            return Err(Error::Options(format!(
                "{} drives asked for; at most {MAX_DRIVES} (one log each)",
                self.drives
            )));
        }
        let bad = (self.bad.iter()).fold(0usize, |sum, (_, n)| sum.saturating_add(*n));
        if bad > self.drives {
            return Err(Error::Options(format!(
                "{bad} bad drives asked for among {} drives",
                self.drives
            )));
        }
        let mut kinds = vec![DriveKind::Clean; self.drives];
        let mut places: Vec<usize> = (0..self.drives).collect();
        places.shuffle(&mut StdRng::seed_from_u64(self.seed ^ 0xbad));
        let mut next = places.into_iter();
        for (kind, n) in &self.bad {
            for place in next.by_ref().take(*n) {
                kinds[place] = *kind;
            }
        }
        Ok(kinds)
    }
}

/// One control tick of a drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The chair's pose when the command was given.
    pub pose: Pose,
    /// The recorded stick `[forward, turn]`.
    pub action: [f64; 2],
    /// The clean driver's stick at the same moment.
    pub clean: [f64; 2],
}

/// A simulated drive: every tick, and the course's light on it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimDrive {
    /// What it was.
    pub kind: DriveKind,
    /// Where it started.
    pub pattern: Pattern,
    /// Every control tick.
    pub ticks: Vec<Tick>,
    /// Light level of the drive (1 = nominal).
    pub light: f64,
}

impl SimDrive {
    /// Light at tick `k`: the drive's level, varying a little along the way.
    pub fn light_at(&self, k: usize) -> f64 {
        self.light * (1.0 + 0.03 * (k as f64 * 0.01).sin())
    }
}

/// Drives `pattern` as a `kind` driver from a slightly varied start.
pub fn simulate(
    course: &Course,
    pattern: Pattern,
    kind: DriveKind,
    o: &SimOptions,
    seed: u64,
) -> SimDrive {
    let mut rng = StdRng::seed_from_u64(seed);
    let route = course.route(pattern);
    let (start, heading) = route.start();
    // A driver never starts exactly on the centre line.
    let (left, dh) = (rng.random_range(-0.15..0.15), rng.random_range(-0.06..0.06));
    let mut pose = Pose {
        position: [
            start[0] - left * heading.sin(),
            start[1] + left * heading.cos(),
        ],
        heading: heading + dh,
    };
    let light = rng.random_range(0.9..1.1);
    let mut driver = Driver::new(route, kind, o.style, o.chair.v_max, rng.random());
    let mut ticks = Vec::new();
    for _ in 0..(MAX_DRIVE_S * f64::from(RATE_HZ)) as usize {
        let c = driver.command(pose);
        ticks.push(Tick {
            pose,
            action: c.action,
            clean: c.clean,
        });
        if c.done {
            break;
        }
        pose = o.chair.step(course, pose, c.action).pose;
    }
    SimDrive {
        kind,
        pattern,
        ticks,
        light,
    }
}

/// One log written.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimLog {
    /// The MCAP.
    pub path: PathBuf,
    /// Its truth file.
    pub truth: PathBuf,
    /// What the drive was.
    pub kind: DriveKind,
    /// Its start pattern.
    pub pattern: String,
    /// Camera frames written.
    pub frames: usize,
    /// Frames whose recorded action departs from the clean driver's.
    pub departing_frames: usize,
}

/// JPEG-codes a rendered frame as the camera driver does.
pub fn jpeg(rgb: &[u8], camera: &Camera) -> Result<Vec<u8>> {
    encode_jpeg(rgb, camera.width, camera.height, JPEG_QUALITY)
}

/// JPEG-codes an RGB8 image at `quality` with libjpeg-turbo (4:2:0, as a ROS camera driver's
/// libjpeg does), one compressor per thread. The `image` crate's encoder was half of the
/// simulator's and of closed-loop driving's time (16 drives: 11.9 s, now 6.3 s; BENCHMARKS).
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>> {
    // A compressor's set-up costs about as much as coding a small frame: keep one per thread.
    thread_local! {
        static COMPRESSOR: std::cell::RefCell<Option<turbojpeg::Compressor>> =
            const { std::cell::RefCell::new(None) };
    }
    let (w, h) = (width as usize, height as usize);
    // turbojpeg asserts on a short buffer: refuse it here.
    if Some(rgb.len()) != w.checked_mul(h).and_then(|n| n.checked_mul(3)) {
        return Err(Error::Image(format!(
            "{} bytes are not a {width}x{height} RGB image",
            rgb.len()
        )));
    }
    let image = turbojpeg::Image {
        pixels: rgb,
        width: w,
        pitch: 3 * w,
        height: h,
        format: turbojpeg::PixelFormat::RGB,
    };
    COMPRESSOR
        .with_borrow_mut(|slot| {
            let c = match slot {
                Some(c) => c,
                None => slot.insert(turbojpeg::Compressor::new()?),
            };
            let coded = c
                .set_quality(i32::from(quality))
                .and_then(|()| c.set_subsamp(turbojpeg::Subsamp::Sub2x2))
                .and_then(|()| c.compress_to_vec(image));
            // A compressor that failed may be left mid-frame: the next frame gets a new one.
            if coded.is_err() {
                *slot = None;
            }
            coded
        })
        .map_err(|e| Error::Image(e.to_string()))
}

/// Marks the ticks between two marked ones that are at most `window` ticks apart: a gap
/// that short is part of the departure around it; longer gaps stay unmarked.
fn close_gaps(marked: &mut [bool], window: usize) {
    let mut last = None;
    for i in 0..marked.len() {
        if !marked[i] {
            continue;
        }
        if let Some(a) = last.filter(|a| i - a <= window) {
            marked[a + 1..i].iter_mut().for_each(|m| *m = true);
        }
        last = Some(i);
    }
}

/// Writes drive `index` as `dir/drive-NNN.mcap` with its truth beside it.
fn write_drive(
    dir: &Path,
    index: usize,
    course: &Course,
    drive: &SimDrive,
    o: &SimOptions,
) -> Result<SimLog> {
    let path = dir.join(format!("drive-{index:03}.mcap"));
    let start = START_NS + index as i64 * 1_000_000_000_000;
    let tick_ns = 1_000_000_000 / i64::from(RATE_HZ);
    let per_frame = (RATE_HZ / CAMERA_HZ) as usize;
    // Recorders stamp a message when it arrives: a few ms after the header stamp.
    let jitter =
        |k: usize, base: i64| base + ((k as i64 * 7_919 + index as i64 * 131) % 3_000) * 1_000;
    let window = (DEPARTURE_WINDOW_S * f64::from(RATE_HZ)) as usize;
    // A frame departs when its tick does, or when it lies in a gap shorter than the window
    // between departing ticks (a zigzag's zero crossings): gaps are closed, ends not widened.
    let mut departs: Vec<bool> = (drive.ticks.iter())
        .map(|t| {
            (t.action[0] - t.clean[0]).abs() > DEPARTURE
                || (t.action[1] - t.clean[1]).abs() > DEPARTURE
        })
        .collect();
    close_gaps(&mut departs, window);
    let mut out = Ros2McapWriter::create(&path)?;
    let mut frames = Vec::new();
    for (k, t) in drive.ticks.iter().enumerate() {
        let stamp = start + k as i64 * tick_ns;
        let axes = [t.action[1] as f32, t.action[0] as f32];
        out.joy(ACTION_TOPIC, jitter(k, stamp), stamp, &axes)?;
        if k % per_frame == 0 {
            let frame = render(
                course,
                &o.camera,
                t.pose.position,
                t.pose.heading,
                drive.light_at(k),
            );
            let log_time = jitter(k + 1, stamp + 5_000_000);
            out.compressed_image(
                IMAGE_TOPIC,
                log_time,
                stamp,
                "jpeg",
                &jpeg(&frame.rgb, &o.camera)?,
            )?;
            frames.push(FrameTruth {
                log_time_ns: log_time,
                departs: departs[k],
                sign_box: frame.sign_box,
            });
        }
    }
    out.finish()?;
    let last = drive.ticks.len().saturating_sub(1) as i64;
    let truth = LogTruth {
        log: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        image_size: (o.camera.width, o.camera.height),
        drives: vec![DriveTruth {
            kind: drive.kind,
            pattern: drive.pattern.name(),
            start_ns: jitter(0, start),
            end_ns: jitter(last as usize, start + last * tick_ns),
        }],
        frames,
    };
    truth.write_beside(&path)?;
    Ok(SimLog {
        truth: qbc_schemas::truth::truth_path(&path),
        path,
        kind: drive.kind,
        pattern: drive.pattern.name(),
        frames: truth.frames.len(),
        departing_frames: truth.frames.iter().filter(|f| f.departs).count(),
    })
}

/// Simulates `o.drives` drives on the course of `o.seed` (the patterns in turn) and
/// writes each as a log with its truth into `dir`, in parallel. `progress` counts drives;
/// `stop` (Ctrl-C) ends it with [`Error::Interrupted`] before the next drive, and `dir` is
/// then not made.
pub fn write_logs(
    dir: &Path,
    o: &SimOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<Vec<SimLog>> {
    let kinds = o.kinds()?;
    if o.patterns.is_empty() {
        return Err(Error::Options("no start pattern to drive from".into()));
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    // Never overwrite logs, nor leave an earlier run's drives beside this run's.
    if dir.exists() {
        let entries: Vec<String> = (std::fs::read_dir(dir).map_err(io(dir))?)
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect();
        if !entries.is_empty() {
            let why = match entries.iter().all(|e| e.starts_with(STAGING)) {
                true => format!(
                    "holds only {}, the drives of a qbc sim that was killed: remove it",
                    entries.join(", ")
                ),
                false => "is not empty".into(),
            };
            return Err(Error::Options(format!(
                "{} {why}: simulated logs go into a new or empty folder",
                dir.display()
            )));
        }
    }
    // The drives go into a hidden folder inside `dir` (the same file system, whatever `dir`
    // is: a mount point, a link, `.`) and are moved up when all are written: an error or a
    // Ctrl-C leaves `dir` as it was (a rerun would find it not empty): the folders made for
    // it (`dir` and its missing parents, innermost first) and the drives already moved up
    // are removed again.
    let made: Vec<PathBuf> = (dir.ancestors())
        .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
        .map(Path::to_path_buf)
        .collect();
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let staging = tempfile::Builder::new()
        .prefix(STAGING)
        .tempdir_in(dir)
        .map_err(io(dir));
    let unmade = || {
        for d in &made {
            let _ = std::fs::remove_dir(d);
        }
    };
    let staging = staging.inspect_err(|_| unmade())?;
    let written = simulate_into(dir, staging.path(), o, &kinds, progress, stop);
    let mut moved = Vec::new();
    let logs = written.and_then(|logs| {
        for log in &logs {
            for path in [&log.path, &log.truth] {
                let from = staging.path().join(path.file_name().unwrap_or_default());
                std::fs::rename(&from, path).map_err(io(path))?;
                moved.push(path.clone());
            }
        }
        Ok(logs)
    });
    drop(staging);
    let logs = logs.inspect_err(|_| {
        for p in &moved {
            let _ = std::fs::remove_file(p);
        }
        unmade()
    })?;
    progress.finish(&format!("{} drives in {}", logs.len(), dir.display()));
    Ok(logs)
}

/// Name prefix of the hidden folder a simulation writes its drives into.
const STAGING: &str = ".qbc-sim-";

/// Simulates the drives of `o` (of `kinds`) into `staging`; the logs returned name their
/// place in `dir`.
fn simulate_into(
    dir: &Path,
    staging: &Path,
    o: &SimOptions,
    kinds: &[DriveKind],
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<Vec<SimLog>> {
    let course = Course::new(o.seed);
    progress.start("simulating", o.drives as u64, "drives");
    (0..o.drives)
        .into_par_iter()
        .map(|i| {
            if stop.load(Ordering::Relaxed) {
                return Err(Error::Interrupted(format!(
                    "while simulating: nothing written to {}",
                    dir.display()
                )));
            }
            let seed = o.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
            let pattern = o.patterns[i % o.patterns.len()];
            let drive = simulate(&course, pattern, kinds[i], o, seed);
            let log = write_drive(staging, i, &course, &drive, o)?;
            progress.advance(1);
            let moved = |p: &Path| dir.join(p.file_name().unwrap_or_default());
            Ok(SimLog {
                path: moved(&log.path),
                truth: moved(&log.truth),
                ..log
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drives appear in their folder when all are written: a set stopped by Ctrl-C leaves
    /// the folder as it was (absent with its parents, or empty) without its hidden staging
    /// folder, so the same command can run again; a finished set is where its logs say.
    #[test]
    fn a_stopped_simulation_leaves_nothing_and_a_finished_one_everything() {
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path().join("logs");
        let o = SimOptions {
            drives: 2,
            bad: Vec::new(),
            ..SimOptions::default()
        };
        let stop = AtomicBool::new(true);
        let entries = || std::fs::read_dir(tmp.path()).expect("list").count();
        // The parents it made go too.
        let nested = tmp.path().join("new").join("logs");
        let e = write_logs(&nested, &o, &qbc_schemas::Silent, &stop);
        assert!(matches!(e, Err(Error::Interrupted(_))), "{:?}", e.err());
        assert_eq!(entries(), 0);
        let e = write_logs(&dir, &o, &qbc_schemas::Silent, &stop);
        assert!(matches!(e, Err(Error::Interrupted(_))), "{:?}", e.err());
        assert_eq!(entries(), 0);
        // A folder that was there (empty) stays, empty.
        std::fs::create_dir(&dir).expect("mkdir");
        let e = write_logs(&dir, &o, &qbc_schemas::Silent, &stop);
        assert!(matches!(e, Err(Error::Interrupted(_))), "{:?}", e.err());
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 0);
        // What a killed run leaves is named as such.
        std::fs::create_dir(dir.join(".qbc-sim-x")).expect("mkdir");
        let e = write_logs(&dir, &o, &qbc_schemas::Silent, &stop).err();
        assert!(
            e.as_ref()
                .is_some_and(|e| e.to_string().contains("a qbc sim that was killed")),
            "{e:?}"
        );
        std::fs::remove_dir(dir.join(".qbc-sim-x")).expect("rm");
        stop.store(false, Ordering::Relaxed);
        let logs = write_logs(&dir, &o, &qbc_schemas::Silent, &stop).expect("simulate");
        assert_eq!(entries(), 1, "only the folder itself");
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 4);
        assert!(logs.iter().all(|l| l.path.is_file() && l.truth.is_file()));
    }

    /// Gaps up to the window are closed whole; a longer gap stays open everywhere, its middle
    /// too; the ends of a departure are not widened.
    #[test]
    fn gaps_shorter_than_the_window_are_closed_and_longer_ones_left_open() {
        let marks = |at: &[usize], n: usize, window: usize| {
            let mut m = vec![false; n];
            at.iter().for_each(|&i| m[i] = true);
            close_gaps(&mut m, window);
            (0..n).filter(|&i| m[i]).collect::<Vec<_>>()
        };
        assert_eq!(marks(&[2, 5], 10, 3), vec![2, 3, 4, 5]);
        assert_eq!(marks(&[2, 6], 10, 3), vec![2, 6]);
        // 0.5-1 s apart at 50 Hz: once the middle of such a gap was marked.
        assert_eq!(marks(&[0, 40], 60, 25), vec![0, 40]);
        assert_eq!(
            marks(&[0, 10, 30, 55], 60, 25),
            (0..=55).collect::<Vec<_>>()
        );
        assert_eq!(marks(&[], 5, 3), Vec::<usize>::new());
    }

    /// Where a drive ended up, along its route, relative to the stop line.
    fn past_line(course: &Course, d: &SimDrive) -> f64 {
        let route = course.route(d.pattern);
        let last = d.ticks.last().expect("ticks").pose.position;
        route.project(last).0 - route.line_s
    }

    fn drive(kind: DriveKind, pattern: usize, seed: u64) -> (Course, SimDrive) {
        let course = Course::new(0);
        let d = simulate(
            &course,
            Pattern::all()[pattern],
            kind,
            &SimOptions::default(),
            seed,
        );
        (course, d)
    }

    #[test]
    fn a_clean_driver_stops_on_the_line_from_every_pattern_and_departs_nowhere() {
        for p in 0..8 {
            let (course, d) = drive(DriveKind::Clean, p, p as u64);
            let error = past_line(&course, &d);
            assert!(
                error.abs() < 0.2,
                "pattern {p}: stopped {error:+.3} m from the line"
            );
            // The last 3.5 s are still, the stop ingest ends an episode on.
            let still = d
                .ticks
                .iter()
                .rev()
                .take_while(|t| t.action == [0.0, 0.0])
                .count();
            assert!(
                still >= 3 * RATE_HZ as usize,
                "pattern {p}: {still} still ticks"
            );
            assert!(d.ticks.iter().all(|t| t.action == t.clean), "pattern {p}");
            // The hand's noise stays the size of its σ: it must not compound through the
            // rate limit (it did, and the forward wandered up to full deflection).
            let style = SimOptions::default().style;
            let fastest = d.ticks.iter().map(|t| t.action[0]).fold(0.0, f64::max);
            assert!(
                fastest < style.cruise + 5.0 * style.noise[0],
                "pattern {p}: forward up to {fastest:.2}"
            );
        }
    }

    #[test]
    fn bad_drives_differ_only_where_their_fault_lies() {
        let (course, clean) = drive(DriveKind::Clean, 1, 7);
        let (_, no_stop) = drive(DriveKind::NoStop, 1, 7);
        let (_, zigzag) = drive(DriveKind::Zigzag, 1, 7);
        let route = course.route(Pattern::all()[1]);
        // A no-stop drive passes the line at the clean cruising speed and stops well past it.
        assert!(past_line(&course, &no_stop) > 1.5);
        let at_line = no_stop
            .ticks
            .iter()
            .find(|t| route.project(t.pose.position).0 >= route.line_s)
            .expect("reaches the line");
        assert!(at_line.action[0] > 0.5, "{:?}", at_line.action);
        // Until the clean driver starts braking both drive the same.
        let same = clean
            .ticks
            .iter()
            .zip(&no_stop.ticks)
            .take_while(|(a, b)| a.action == b.action)
            .count();
        assert!(
            same as f64 > 0.6 * clean.ticks.len() as f64,
            "{same} of {}",
            clean.ticks.len()
        );
        // A zigzag keeps the clean speed and weaves: mean |turn| far above the clean one's.
        let mean = |d: &SimDrive, f: &dyn Fn(&[Tick]) -> f64| {
            d.ticks.windows(2).map(f).sum::<f64>() / d.ticks.len() as f64
        };
        let speed = |w: &[Tick]| w[0].action[0];
        let steering = |w: &[Tick]| w[0].action[1].abs();
        assert!((mean(&zigzag, &speed) - mean(&clean, &speed)).abs() < 0.05);
        assert!(mean(&zigzag, &steering) > 2.0 * mean(&clean, &steering));
        assert!(past_line(&course, &zigzag).abs() < 0.2);
    }

    #[test]
    fn a_no_stop_drive_departs_from_the_clean_braking_and_where_it_stops_late() {
        let (course, clean) = drive(DriveKind::Clean, 1, 7);
        let (_, no_stop) = drive(DriveKind::NoStop, 1, 7);
        let route = course.route(Pattern::all()[1]);
        let s = |t: &Tick| route.project(t.pose.position).0;
        let departs = |t: &Tick| (t.action[0] - t.clean[0]).abs() > DEPARTURE;
        // The clean driver, with its own hand, is braking before the line: departing there.
        // The clean driver's last descent below 0.5 of forward is its braking for the line.
        let braking = (clean.ticks.iter().rposition(|t| t.action[0] > 0.5))
            .expect("the clean driver drives at more than half speed");
        let first = (no_stop.ticks.iter().position(departs)).expect("the no-stop drive departs");
        assert!(
            s(&no_stop.ticks[first]) < route.line_s,
            "departs at the line at the latest"
        );
        assert!(
            first.abs_diff(braking) < RATE_HZ as usize / 2,
            "departs at tick {first}, the clean driver brakes at {braking}"
        );
        // Past the line it drives on as the clean drives through a corridor do, then stops
        // where no clean driver stops: that stop departs throughout.
        let past: Vec<&Tick> = (no_stop.ticks.iter())
            .filter(|t| s(t) > route.line_s + 1.0)
            .collect();
        assert!(past.iter().any(|t| t.action[0] > 0.5 && !departs(t)));
        let held: Vec<&&Tick> = past.iter().filter(|t| t.action == [0.0, 0.0]).collect();
        assert!(
            held.len() >= 3 * RATE_HZ as usize,
            "{} ticks held",
            held.len()
        );
        assert!(held.iter().all(|t| departs(t)));
    }

    #[test]
    fn frames_are_jpeg_coded_close_to_the_render_and_bad_sizes_refused() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i / 3 % w * 3) as u8).collect();
        let jpeg = encode_jpeg(&rgb, w, h, JPEG_QUALITY).expect("coded");
        let msg = qbc_ingest::msg::CompressedImageMsg {
            stamp_ns: 0,
            format: "jpeg",
            data: &jpeg,
        };
        let back =
            qbc_ingest::image::compressed_frame(&msg, (w, h), qbc_ingest::image::JpegDecode::Full)
                .expect("decoded");
        let error: f64 = (rgb.iter().zip(&back.data))
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(error < 2.0, "mean error {error}");
        assert!(encode_jpeg(&rgb[1..], w, h, JPEG_QUALITY).is_err());
        assert!(encode_jpeg(&rgb, u32::MAX, u32::MAX, JPEG_QUALITY).is_err());
    }

    #[test]
    fn bad_drives_are_placed_by_the_seed_and_never_more_than_the_drives() {
        let o = SimOptions::default();
        let kinds = o.kinds().expect("kinds");
        assert_eq!(kinds.iter().filter(|k| **k == DriveKind::NoStop).count(), 2);
        assert_eq!(kinds.iter().filter(|k| **k == DriveKind::Zigzag).count(), 2);
        assert_eq!(kinds, o.kinds().expect("again"));
        let too_many = SimOptions {
            drives: 3,
            ..SimOptions::default()
        };
        assert!(too_many.kinds().is_err());
        // Counts from the command line that would overflow or exhaust memory are refused.
        let huge = SimOptions {
            bad: vec![(DriveKind::Zigzag, usize::MAX), (DriveKind::NoStop, 1)],
            ..SimOptions::default()
        };
        assert!(huge.kinds().is_err());
        let endless = SimOptions {
            drives: usize::MAX,
            ..SimOptions::default()
        };
        assert!(
            endless
                .kinds()
                .is_err_and(|e| e.to_string().contains("at most"))
        );
    }
}
