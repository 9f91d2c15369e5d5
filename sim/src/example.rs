//! A small synthetic ROS 2 recording of wheelchair drives, written with [`Ros2McapWriter`]:
//! the logs the tests and the ingest benchmark generate for themselves, cheaper than the
//! course's ray-cast drives ([`crate::record`]) and with a camera of any size.
//!
//! Each drive approaches a stop sign along a corridor; the joystick (`/whill/states/joy`, 50 Hz,
//! axes `[turn, forward]`) steers back to the centre line and stops for 3 s in front of the sign.
//! The camera (`/camera/camera/color/image_raw/compressed`, JPEG) shows a dark stripe where the
//! corridor's vanishing point is and a red disk that grows as the sign comes closer.

use std::path::Path;

use qbc_ingest::Ros2McapWriter;

use crate::{Error, Result};

/// The kind of one drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Drive {
    /// Steers to the centre line and stops 3 s at the sign.
    Clean,
    /// Weaves from side to side (a wrong operation).
    Zigzag,
    /// Never stops at the sign (a wrong operation).
    NoStop,
}

/// Six drives for the curation tests: four clean drives with a zigzag and a no-stop drive
/// among them.
pub const DEMO_DRIVES: [Drive; 6] = [
    Drive::Clean,
    Drive::Clean,
    Drive::Zigzag,
    Drive::Clean,
    Drive::NoStop,
    Drive::Clean,
];

/// What the example log holds, for checks.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExampleLog {
    /// Each drive: kind and log time of its first and last action message.
    pub drives: Vec<(Drive, i64, i64)>,
    /// Each drive's wrong operation as a log-time span, the truth curation is checked
    /// against: a zigzag drive is wrong throughout, a no-stop drive from where a clean
    /// driver would have stopped; `None` for a clean drive.
    pub wrong: Vec<Option<(i64, i64)>>,
    /// Camera messages written.
    pub frames: u64,
    /// Joystick messages written.
    pub actions: u64,
}

/// Image topic of the example log.
pub const IMAGE_TOPIC: &str = "/camera/camera/color/image_raw/compressed";
/// Action topic of the example log.
pub const ACTION_TOPIC: &str = "/whill/states/joy";
const START_NS: i64 = 1_720_000_000_000_000_000;
const ACTION_HZ: i64 = 50;
const CAMERA_HZ: i64 = 10;
/// Distance to the sign (m) at which a clean driver stops.
const STOP_DISTANCE: f64 = 0.8;

/// How the example camera looks and how the drives vary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExampleOptions {
    /// Camera image `(width, height)`.
    pub size: (u32, u32),
    /// Varies start offsets and log-time jitter, so logs of the same drives differ.
    pub seed: u64,
}

impl Default for ExampleOptions {
    fn default() -> Self {
        ExampleOptions {
            size: (160, 120),
            seed: 0,
        }
    }
}

struct State {
    y: f64,
    h: f64,
    d: f64,
}

/// Renders what the camera sees in state `s` as JPEG.
fn render(s: &State, (w, h): (u32, u32)) -> Result<Vec<u8>> {
    // Geometry is drawn for 160 pixels across and scaled to the camera's width.
    let px_scale = w as f64 / 160.0;
    let stripe =
        (w as f64 / 2.0 + px_scale * (120.0 * s.h + 40.0 * s.y)).clamp(4.0, w as f64 - 4.0);
    let radius = px_scale
        * if s.d > 0.0 {
            (60.0 / (s.d + 1.0)).min(40.0)
        } else {
            40.0
        };
    let (cx, cy) = (w as f64 * 0.75, h as f64 * 0.35);
    let mut px = Vec::with_capacity(w as usize * h as usize * 3);
    for yy in 0..h {
        for xx in 0..w {
            let (x, y) = (xx as f64, yy as f64);
            // Brighter towards the chair; white from 165 rows below the middle on (cameras
            // over 330 rows high).
            let floor = if yy > h / 2 {
                90u8.saturating_add((yy - h / 2).min(255) as u8)
            } else {
                170
            };
            let mut c = [floor, floor, (floor as f64 * 0.9) as u8];
            if (x - stripe).abs() < 4.0 * px_scale {
                c = [30, 30, 40];
            }
            if (x - cx).powi(2) + (y - cy).powi(2) < radius * radius {
                c = [200, 20, 20];
            }
            px.extend_from_slice(&c);
        }
    }
    crate::record::encode_jpeg(&px, w, h, crate::record::JPEG_QUALITY)
}

/// Writes `drives` (2 s lead-in, 5 s still gaps, 2 s lead-out) to `path` with the default
/// camera. Deterministic.
pub fn write_example(path: &Path, drives: &[Drive]) -> Result<ExampleLog> {
    write_example_with(path, drives, ExampleOptions::default())
}

/// Camera sides [`write_example_with`] draws: the stripe keeps 4 pixels from either edge, and
/// a frame stays within a JPEG's and a test's means.
pub const EXAMPLE_SIDES: std::ops::RangeInclusive<u32> = 8..=8192;

/// [`write_example`] with a chosen camera size (each side in [`EXAMPLE_SIDES`]) and seed.
pub fn write_example_with(
    path: &Path,
    drives: &[Drive],
    opts: ExampleOptions,
) -> Result<ExampleLog> {
    let (w, h) = opts.size;
    if !EXAMPLE_SIDES.contains(&w) || !EXAMPLE_SIDES.contains(&h) {
        return Err(Error::Options(format!(
            "an example camera of {w}x{h}: each side must be {} to {} pixels",
            EXAMPLE_SIDES.start(),
            EXAMPLE_SIDES.end()
        )));
    }
    let mut out = Ros2McapWriter::create(path)?;
    let tick = 1_000_000_000 / ACTION_HZ;
    let mut k: i64 = 0;
    let mut log = ExampleLog {
        drives: Vec::new(),
        wrong: Vec::new(),
        frames: 0,
        actions: 0,
    };
    let mut state = State {
        y: 0.0,
        h: 0.0,
        d: 12.0,
    };
    // A deterministic jitter in [0, 3 ms) on log times, as real recorders have.
    let seed = (opts.seed % 1_000) as i64;
    let jitter = |k: i64| ((k + seed * 131) * 7_919 % 3_000) * 1_000;
    let emit = |out: &mut Ros2McapWriter,
                k: i64,
                action: [f32; 2],
                s: &State,
                log: &mut ExampleLog|
     -> Result<()> {
        let stamp = START_NS + k * tick;
        out.joy(
            ACTION_TOPIC,
            stamp + jitter(k),
            stamp,
            &[action[1], action[0]],
        )?;
        log.actions += 1;
        if k % (ACTION_HZ / CAMERA_HZ) == 0 {
            out.compressed_image(
                IMAGE_TOPIC,
                stamp + jitter(k + 1),
                stamp,
                "jpeg",
                &render(s, opts.size)?,
            )?;
            log.frames += 1;
        }
        Ok(())
    };
    let idle = |out: &mut Ros2McapWriter,
                k: &mut i64,
                secs: i64,
                s: &State,
                log: &mut ExampleLog|
     -> Result<()> {
        for _ in 0..secs * ACTION_HZ {
            emit(out, *k, [0.0, 0.0], s, log)?;
            *k += 1;
        }
        Ok(())
    };
    idle(&mut out, &mut k, 2, &state, &mut log)?;
    for (i, drive) in drives.iter().enumerate() {
        let offset = 0.3 + 0.01 * (seed % 10) as f64;
        state = State {
            y: offset * if i % 2 == 0 { 1.0 } else { -1.0 },
            h: 0.05,
            d: 12.0,
        };
        let first = k;
        let mut wrong_from = (*drive == Drive::Zigzag).then_some(k);
        let mut still_ticks = 0;
        let mut t = 0.0;
        loop {
            let dt = 1.0 / ACTION_HZ as f64;
            let pursuit = (-1.2 * state.y - 1.5 * state.h).clamp(-0.5, 0.5);
            let (forward, turn) = match drive {
                Drive::NoStop => (0.7, pursuit),
                Drive::Zigzag => (
                    if state.d > STOP_DISTANCE { 0.6 } else { 0.0 },
                    0.6 * (t * std::f64::consts::PI).sin(),
                ),
                Drive::Clean => (
                    if state.d > STOP_DISTANCE {
                        (0.6f64).min(0.3 + 0.3 * state.d)
                    } else {
                        0.0
                    },
                    pursuit,
                ),
            };
            // Small steering corrections while stopped: a still chair, not a still joystick.
            let turn = if forward == 0.0 {
                0.03 * (t * 3.0).sin()
            } else if turn == 0.0 {
                1e-3
            } else {
                turn
            };
            if *drive == Drive::NoStop && state.d <= STOP_DISTANCE && wrong_from.is_none() {
                wrong_from = Some(k);
            }
            emit(&mut out, k, [forward as f32, turn as f32], &state, &mut log)?;
            let v = 0.8 * forward;
            state.h += 1.0 * turn * dt;
            state.y += v * state.h.sin() * dt;
            state.d -= v * dt;
            k += 1;
            t += dt;
            if forward == 0.0 {
                still_ticks += 1;
            }
            let done = match drive {
                Drive::NoStop => state.d < -2.0,
                _ => still_ticks > 3 * ACTION_HZ,
            };
            if done {
                break;
            }
        }
        let stamp = |k: i64| START_NS + k * tick + jitter(k);
        log.drives.push((*drive, stamp(first), stamp(k - 1)));
        log.wrong.push(wrong_from.map(|w| (stamp(w), stamp(k - 1))));
        idle(
            &mut out,
            &mut k,
            if i + 1 == drives.len() { 2 } else { 5 },
            &state,
            &mut log,
        )?;
    }
    out.finish()?;
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera of any size it allows: the floor's shade once overflowed from 334 rows on (a
    /// panic in debug builds, wrapped colours in release); it now turns white towards the
    /// bottom. A side under 8 pixels (the stripe's margins once panicked there) is refused.
    #[test]
    fn frames_render_at_any_camera_size() {
        let s = State {
            y: 0.1,
            h: 0.0,
            d: 3.0,
        };
        for size in [(160, 120), (320, 240), (640, 480), (64, 1000), (8, 8)] {
            let jpeg = render(&s, size).expect("render");
            let header = turbojpeg::read_header(&jpeg).expect("a JPEG");
            assert_eq!((header.width as u32, header.height as u32), size);
        }
        let tmp = tempfile::tempdir().expect("tmp");
        for size in [(7, 120), (160, 0), (9000, 8)] {
            let path = tmp.path().join("x.mcap");
            let o = ExampleOptions { size, seed: 0 };
            let e = write_example_with(&path, &[Drive::Clean], o).err();
            assert!(
                e.as_ref()
                    .is_some_and(|e| e.to_string().contains("example camera")),
                "{e:?}"
            );
            assert!(!path.exists());
        }
    }
}
