//! Pairing frames with actions (as-of, bounded age) and splitting a log into episodes by the
//! paper's protocol: an episode runs from the first motion until the chair has stood still for
//! `split_on_stop` seconds, timed on the action stream. Pure functions over timestamps.

use serde::Serialize;

use qbc_schemas::SplitReason;

/// One decoded action message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionSample {
    /// Time on the chosen clock, ns.
    pub time_ns: i64,
    /// `[forward, turn]`.
    pub action: [f32; 2],
    /// The message's values before scaling and clamping ([`qbc_schemas::RawAction`]).
    pub raw: [f64; 2],
}

/// One camera message, before decoding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageStamp {
    /// Position among the image topic's messages, in file order.
    pub seq: usize,
    /// Time on the chosen clock, ns.
    pub time_ns: i64,
    /// Log time, ns (stored in the dataset).
    pub log_time_ns: i64,
}

/// A frame that will be written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedFrame {
    /// The image message.
    pub image: ImageStamp,
    /// Its as-of action.
    pub action: [f32; 2],
    /// That action's raw values.
    pub raw: [f64; 2],
}

/// An episode that will be written.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedEpisode {
    /// Its frames in time order.
    pub frames: Vec<PlannedFrame>,
    /// Why it ended.
    pub reason: SplitReason,
}

/// Frames dropped while planning, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Drops {
    /// No action message at or before the frame.
    pub no_action: u64,
    /// The latest action was older than `max_age`.
    pub stale_action: u64,
    /// Between episodes (standing still).
    pub idle: u64,
    /// Removed by `--fps` subsampling.
    pub subsampled: u64,
}

impl std::fmt::Display for Drops {
    /// The counts that are not 0, in words: "12 without an action, 40 standing still".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = [
            (self.no_action, "without an action"),
            (self.stale_action, "with an action older than --max-age"),
            (self.idle, "standing still"),
            (self.subsampled, "subsampled to --fps"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        match parts.is_empty() {
            true => write!(f, "none"),
            false => write!(f, "{}", parts.join(", ")),
        }
    }
}

/// The parameters of planning (a subset of the ingest options).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    /// Still thresholds `[forward, turn]`.
    pub still: [f32; 2],
    /// Seconds of stillness that end an episode.
    pub split_on_stop_s: f64,
    /// Oldest acceptable action, seconds.
    pub max_age_s: f64,
    /// Split at all.
    pub split: bool,
    /// Subsampling rate.
    pub fps: Option<u32>,
}

/// Motion intervals `[start, end]` in action time: from the first non-still action until the
/// action at which the chair has been still for `split_on_stop_s`.
pub fn motion_intervals(
    actions: &[ActionSample],
    still: [f32; 2],
    split_on_stop_s: f64,
) -> Vec<(i64, i64, SplitReason)> {
    let split_ns = (split_on_stop_s * 1e9).round() as i64;
    let is_still = |a: &[f32; 2]| a[0].abs() <= still[0] && a[1].abs() <= still[1];
    let mut out = Vec::new();
    let mut start: Option<i64> = None;
    let mut still_since: Option<i64> = None;
    for a in actions {
        match (start, is_still(&a.action)) {
            (None, false) => (start, still_since) = (Some(a.time_ns), None),
            (None, true) => {}
            (Some(_), false) => still_since = None,
            (Some(s), true) => {
                let since = *still_since.get_or_insert(a.time_ns);
                if a.time_ns.saturating_sub(since) >= split_ns {
                    out.push((s, a.time_ns, SplitReason::Stop));
                    (start, still_since) = (None, None);
                }
            }
        }
    }
    if let (Some(s), Some(last)) = (start, actions.last()) {
        out.push((s, last.time_ns, SplitReason::EndOfLog));
    }
    out
}

/// The median interval between consecutive images, ns (`None` with fewer than two).
pub fn median_interval(images: &[ImageStamp]) -> Option<i64> {
    let mut dts: Vec<i64> = images
        .windows(2)
        .map(|w| w[1].time_ns.saturating_sub(w[0].time_ns))
        .filter(|d| *d > 0)
        .collect();
    if dts.is_empty() {
        return None;
    }
    let mid = dts.len() / 2;
    Some(*dts.select_nth_unstable(mid).1)
}

/// Plans the episodes of one log. `images` and `actions` must be sorted by time.
pub fn plan(
    images: &[ImageStamp],
    actions: &[ActionSample],
    p: &Protocol,
) -> (Vec<PlannedEpisode>, Drops) {
    let mut drops = Drops::default();
    let median = median_interval(images).unwrap_or(1_000_000_000);
    // Subsample to a grid of 1/fps: keep the first frame in each slot. The grid is laid on
    // the clock, not on the log's first frame, so a log cut in two keeps the same frames.
    let mut kept = Vec::with_capacity(images.len());
    let mut last_slot = None;
    for im in images {
        if let Some(fps) = p.fps {
            let slot = (im.time_ns as i128 * fps as i128).div_euclid(1_000_000_000) as i64;
            if last_slot == Some(slot) {
                drops.subsampled += 1;
                continue;
            }
            last_slot = Some(slot);
        }
        kept.push(*im);
    }
    // The interval the kept frames should have: subsampling to a slower grid widens it, and
    // without this every slot boundary that lands between two camera frames would look like a
    // camera gap.
    let expected = p
        .fps
        .map_or(median, |fps| median.max(1_000_000_000 / fps.max(1) as i64));
    let max_age = (p.max_age_s * 1e9).round() as i64;
    let intervals = if p.split {
        motion_intervals(actions, p.still, p.split_on_stop_s)
    } else {
        vec![(i64::MIN, i64::MAX, SplitReason::EndOfLog)]
    };
    let mut episodes: Vec<PlannedEpisode> = Vec::new();
    let mut current: Option<usize> = None; // the interval of the episode being filled
    // Gaps are measured on the camera stream itself, from the previous frame of the grid
    // whether it was kept or not; a frame of the grid dropped inside a drive (no fresh
    // action) ends the episode there, so its timestamps (frame index / fps) stay true.
    let mut previous_frame: Option<i64> = None;
    let mut lost = false;
    for im in kept {
        let gap = previous_frame.is_some_and(|prev| {
            p.split && im.time_ns.saturating_sub(prev) as f64 > 2.5 * expected as f64
        });
        previous_frame = Some(im.time_ns);
        let i = actions.partition_point(|a| a.time_ns <= im.time_ns);
        let Some(a) = i.checked_sub(1).map(|i| actions[i]) else {
            drops.no_action += 1;
            lost = true;
            continue;
        };
        // Times are any i64 in a .db3: a difference past i64 saturates, and so is stale.
        if im.time_ns.saturating_sub(a.time_ns) > max_age {
            drops.stale_action += 1;
            lost = true;
            continue;
        }
        let Some(k) = intervals
            .iter()
            .position(|(s, e, _)| *s <= a.time_ns && a.time_ns <= *e)
        else {
            drops.idle += 1;
            continue;
        };
        let broken = p.split && (gap || lost);
        lost = false;
        if current != Some(k) || broken {
            if let Some(last) = episodes.last_mut().filter(|_| current == Some(k)) {
                last.reason = if gap {
                    SplitReason::CameraGap
                } else {
                    SplitReason::LostFrames
                };
            }
            episodes.push(PlannedEpisode {
                frames: Vec::new(),
                reason: intervals[k].2,
            });
        }
        if let Some(e) = episodes.last_mut() {
            e.frames.push(PlannedFrame {
                image: im,
                action: a.action,
                raw: a.raw,
            });
        }
        current = Some(k);
    }
    (episodes, drops)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn actions(pattern: &[(i64, [f32; 2])]) -> Vec<ActionSample> {
        // (duration ms, action) runs at 50 Hz.
        let mut out = Vec::new();
        let mut t = 0;
        for (ms, a) in pattern {
            for _ in 0..ms / 20 {
                out.push(ActionSample {
                    time_ns: t,
                    action: *a,
                    raw: a.map(f64::from),
                });
                t += 20 * MS;
            }
        }
        out
    }

    fn camera(until_ms: i64, every_ms: i64) -> Vec<ImageStamp> {
        (0..until_ms / every_ms)
            .map(|k| ImageStamp {
                seq: k as usize,
                time_ns: k * every_ms * MS,
                log_time_ns: k * every_ms * MS,
            })
            .collect()
    }

    const P: Protocol = Protocol {
        still: [0.02, 0.1],
        split_on_stop_s: 3.0,
        max_age_s: 0.2,
        split: true,
        fps: None,
    };

    #[test]
    fn a_drive_ends_three_seconds_into_its_stop() {
        let a = actions(&[
            (1000, [0.0, 0.0]),
            (2000, [0.5, 0.2]),
            (4000, [0.0, 0.05]),
            (1000, [0.6, 0.0]),
            (500, [0.0, 0.0]),
        ]);
        let iv = motion_intervals(&a, P.still, P.split_on_stop_s);
        assert_eq!(iv.len(), 2);
        assert_eq!(
            (iv[0].0, iv[0].1, iv[0].2),
            (1000 * MS, 6000 * MS, SplitReason::Stop)
        );
        assert_eq!(iv[1].2, SplitReason::EndOfLog);
        let (eps, drops) = plan(&camera(8500, 100), &a, &P);
        assert_eq!(eps.len(), 2);
        // Frames at 1.0 .. 6.0 s (the stop's first three seconds kept), then 7.0 .. 8.4 s.
        assert_eq!(eps[0].frames.len(), 51);
        assert_eq!(eps[0].frames[0].image.time_ns, 1000 * MS);
        assert_eq!(drops.idle, 10 + 9);
        assert_eq!(eps[1].frames.len(), 15);
    }

    #[test]
    fn as_of_pairing_never_uses_a_later_action_and_bounds_its_age() {
        let a = vec![
            ActionSample {
                time_ns: 100 * MS,
                action: [0.5, 0.0],
                raw: [0.5, 0.0],
            },
            ActionSample {
                time_ns: 500 * MS,
                action: [0.7, 0.0],
                raw: [0.7, 0.0],
            },
        ];
        let images = camera(800, 50);
        let (eps, drops) = plan(&images, &a, &Protocol { split: false, ..P });
        assert_eq!(drops.no_action, 2); // 0 and 50 ms
        // 350..450 ms are more than 200 ms after the 100 ms action, 750 ms after the 500 ms one.
        assert_eq!(drops.stale_action, 4);
        for f in &eps[0].frames {
            let expected = if f.image.time_ns >= 500 * MS {
                0.7
            } else {
                0.5
            };
            assert_eq!(f.action[0], expected);
        }
    }

    #[test]
    fn frames_lost_for_a_stale_action_split_the_drive_without_a_camera_gap() {
        // A joystick silent from 0.98 to 1.6 s of a 3 s drive: the camera frames from 1.2 s
        // (their action older than --max-age 0.2 s) to 1.5 s are lost; the drive splits there.
        let mut a = actions(&[(3000, [0.5, 0.0])]);
        a.retain(|s| !(1000 * MS..1600 * MS).contains(&s.time_ns));
        let (eps, drops) = plan(&camera(3000, 100), &a, &P);
        assert_eq!(drops.stale_action, 4);
        assert_eq!(eps.len(), 2);
        assert_eq!(eps[0].reason, SplitReason::LostFrames);
        assert_eq!(eps[0].frames.len(), 12);
        assert_eq!(eps[1].frames[0].image.time_ns, 1600 * MS);
        // Without splitting they stay one episode.
        let (eps, _) = plan(&camera(3000, 100), &a, &Protocol { split: false, ..P });
        assert_eq!(eps.len(), 1);
    }

    /// A `.db3`'s timestamps are any i64: an action centuries before the frames is stale, not
    /// a difference that wraps round to "fresh".
    #[test]
    fn an_action_centuries_before_the_frames_is_stale() {
        let late = 1_700_000_000_000_000_000;
        let images: Vec<ImageStamp> = (camera(500, 100).into_iter())
            .map(|i| ImageStamp {
                time_ns: i.time_ns + late,
                ..i
            })
            .collect();
        let a = vec![ActionSample {
            time_ns: -9_000_000_000_000_000_000,
            action: [0.5, 0.0],
            raw: [0.5, 0.0],
        }];
        let (eps, drops) = plan(&images, &a, &Protocol { split: false, ..P });
        assert!(eps.is_empty(), "{eps:?}");
        assert_eq!(drops.stale_action, 5);
    }

    #[test]
    fn camera_gap_and_subsampling() {
        let a = actions(&[(10_000, [0.5, 0.0])]);
        let mut images = camera(10_000, 100);
        images.retain(|i| !(4000 * MS..5000 * MS).contains(&i.time_ns));
        let (eps, _) = plan(&images, &a, &P);
        assert_eq!(eps.len(), 2);
        assert_eq!(eps[0].reason, SplitReason::CameraGap);
        let (eps, drops) = plan(&camera(2000, 100), &a, &Protocol { fps: Some(5), ..P });
        assert_eq!(eps[0].frames.len(), 10);
        assert_eq!(drops.subsampled, 10);
        // A camera whose frames straddle the slot grid (jittered 10 Hz subsampled to 4 fps,
        // kept intervals of 0.2 and 0.3 s) is one episode, not one per slot boundary.
        let jittered: Vec<ImageStamp> = camera(10_000, 100)
            .into_iter()
            .enumerate()
            .map(|(k, mut im)| {
                im.time_ns += (k as i64 * 7_919 % 3) * MS;
                im
            })
            .collect();
        let (eps, _) = plan(&jittered, &a, &Protocol { fps: Some(4), ..P });
        assert_eq!(
            eps.len(),
            1,
            "{:?}",
            eps.iter().map(|e| e.frames.len()).collect::<Vec<_>>()
        );
        assert_eq!(eps[0].frames.len(), 40);
    }

    /// A log of actions (with still stretches) and a jittery camera.
    fn log() -> impl proptest::strategy::Strategy<Value = (Vec<ActionSample>, Vec<ImageStamp>)> {
        use proptest::prelude::*;
        let action = prop_oneof![
            Just([0.0f32, 0.0]),
            (-1.0f32..1.0, -1.0f32..1.0).prop_map(|(f, t)| [f, t])
        ];
        (
            proptest::collection::vec((1i64..300, action, 1usize..40), 1..40),
            proptest::collection::vec(1i64..500, 1..300),
        )
            .prop_map(|(runs, gaps)| {
                let mut actions = Vec::new();
                let mut t = 0;
                for (dt, a, n) in runs {
                    for _ in 0..n {
                        t += dt * MS;
                        actions.push(ActionSample {
                            time_ns: t,
                            action: a,
                            raw: a.map(f64::from),
                        });
                    }
                }
                let mut images = Vec::new();
                let mut t = 0;
                for (seq, dt) in gaps.into_iter().enumerate() {
                    t += dt * MS;
                    images.push(ImageStamp {
                        seq,
                        time_ns: t,
                        log_time_ns: t,
                    });
                }
                (actions, images)
            })
    }

    proptest::proptest! {
        /// Pairing and splitting, on any log: no frame takes a later action or one older than
        /// `max_age`; every kept frame lies in a motion interval; episodes never overlap and
        /// are in time order; every camera frame is kept or counted as dropped, once.
        #[test]
        fn pairing_and_episodes_keep_their_invariants(
            (actions, images) in log(),
            fps in proptest::option::of(1u32..30),
            split in proptest::bool::ANY,
        ) {
            let p = Protocol { fps, split, ..P };
            let (eps, drops) = plan(&images, &actions, &p);
            let max_age = (p.max_age_s * 1e9).round() as i64;
            let intervals = motion_intervals(&actions, p.still, p.split_on_stop_s);
            let mut last = i64::MIN;
            let mut kept = 0u64;
            for e in &eps {
                proptest::prop_assert!(!e.frames.is_empty());
                for f in &e.frames {
                    let t = f.image.time_ns;
                    proptest::prop_assert!(t > last, "frames in time order, episodes apart");
                    last = t;
                    let i = actions.partition_point(|a| a.time_ns <= t);
                    proptest::prop_assert!(i > 0);
                    let a = actions[i - 1];
                    proptest::prop_assert_eq!(f.action, a.action);
                    proptest::prop_assert!(t - a.time_ns <= max_age);
                    if split {
                        proptest::prop_assert!(intervals.iter().any(|(s, e, _)| *s <= a.time_ns && a.time_ns <= *e));
                    }
                    kept += 1;
                }
            }
            let dropped = drops.no_action + drops.stale_action + drops.idle + drops.subsampled;
            proptest::prop_assert_eq!(kept + dropped, images.len() as u64);
        }

        /// A log cut in two at any message: the first half keeps exactly the frames the whole
        /// log keeps before the cut, with the same actions; the second half keeps the whole's
        /// frames after it but for those in the first moments after the cut, where it cannot
        /// know the action or the stop that came before (at most `split_on_stop + max_age`
        /// and one action interval).
        #[test]
        fn a_log_cut_in_two_keeps_the_same_frames(
            (actions, images) in log(),
            cut in 0.0f64..1.0,
            fps in proptest::option::of(1u32..30),
            split in proptest::bool::ANY,
        ) {
            let p = Protocol { fps, split, ..P };
            let mut sorted: Vec<i64> = actions.iter().map(|a| a.time_ns)
                .chain(images.iter().map(|i| i.time_ns)).collect();
            sorted.sort_unstable();
            let t_cut = sorted[((sorted.len() - 1) as f64 * cut) as usize];
            let frames = |images: &[ImageStamp], actions: &[ActionSample]| -> Vec<(i64, [f32; 2])> {
                plan(images, actions, &p).0.iter()
                    .flat_map(|e| e.frames.iter().map(|f| (f.image.time_ns, f.action)))
                    .collect()
            };
            let (a_first, a_second): (Vec<ActionSample>, Vec<ActionSample>) =
                actions.iter().partition(|a| a.time_ns < t_cut);
            let (i_first, i_second): (Vec<ImageStamp>, Vec<ImageStamp>) =
                images.iter().partition(|i| i.time_ns < t_cut);
            let whole = frames(&images, &actions);
            let first = frames(&i_first, &a_first);
            let second = frames(&i_second, &a_second);
            let before: Vec<_> = whole.iter().copied().filter(|f| f.0 < t_cut).collect();
            proptest::prop_assert_eq!(&first, &before);
            // A stop that began before the cut is known to the whole log from its start and
            // ends at the first action `split_on_stop` into it; its frames take that action
            // for up to `max_age`.
            let action_gap = actions.windows(2).map(|w| w[1].time_ns - w[0].time_ns).max().unwrap_or(0);
            let blind = ((p.split_on_stop_s + p.max_age_s) * 1e9).round() as i64 + action_gap;
            let after: std::collections::BTreeMap<i64, [f32; 2]> =
                whole.iter().copied().filter(|f| f.0 >= t_cut).collect();
            // With `--fps`, the second half may keep a frame of the grid slot the cut falls in
            // whose first frame the whole log kept before the cut.
            let slot = |t: i64| fps.map(|f| (t as i128 * f as i128).div_euclid(1_000_000_000));
            for f in &second {
                if after.get(&f.0) != Some(&f.1) {
                    proptest::prop_assert!(
                        slot(f.0).is_some() && slot(f.0) == slot(t_cut - 1),
                        "{:?} is not a frame of the whole log", f
                    );
                }
            }
            let kept: std::collections::BTreeSet<i64> = second.iter().map(|f| f.0).collect();
            for (t, _) in after.iter().filter(|(t, _)| !kept.contains(t)) {
                proptest::prop_assert!(t - t_cut <= blind, "frame at {} lost {} ns after the cut", t, t - t_cut);
            }
        }
    }
}
