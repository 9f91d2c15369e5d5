//! The audit report: what was down-weighted and why. One [`Report`] renders twice: as
//! `report.md` with its plots and thumbnails as PNG files beside it, and as a self-contained
//! `report.html` with the same images inlined as data URIs.

use base64::Engine;

use candle_core::Device;
use qbc_schemas::curation::SampleScore;
use qbc_schemas::{Dataset, FrameRow, decode_png, encode_png};
use qbc_train::attention::{Backprojection, Variant, attention_maps};
use qbc_train::plot::{self, BarChart, Chart, LineChart, Series};
use qbc_train::{Frames, Policy};

use crate::contradiction::MIN_NEIGHBOURS;
use crate::error::Result;
use crate::score::{MIN_EPISODES_FOR_Z, ScoreOptions, Scores};

/// A PNG image of the report, with the file name it gets beside `report.md`.
#[derive(Debug, Clone)]
pub struct Picture {
    /// Path relative to the report.
    pub file: String,
    /// Caption.
    pub caption: String,
    /// PNG bytes.
    pub png: Vec<u8>,
}

/// One block of the report.
#[derive(Debug, Clone)]
pub enum Block {
    /// A section heading.
    Heading(String),
    /// A paragraph of plain text.
    Paragraph(String),
    /// A table.
    Table {
        /// Column names.
        header: Vec<String>,
        /// Cells.
        rows: Vec<Vec<String>>,
    },
    /// Pictures side by side (plots, frame thumbnails).
    Pictures(Vec<Picture>),
}

/// The report's content, renderable as Markdown or HTML.
#[derive(Debug, Clone)]
pub struct Report {
    /// Title.
    pub title: String,
    /// Content in order.
    pub blocks: Vec<Block>,
}

/// A weight, in scientific notation when it is tiny (the frames q-BC ignored).
fn weight(w: f32) -> String {
    if w != 0.0 && w.abs() < 1e-3 {
        format!("{w:.2e}")
    } else {
        format!("{w:.3}")
    }
}

fn seconds(ns: i64) -> String {
    format!("{:.3}", ns as f64 / 1e9)
}

impl Report {
    /// Every picture, to be written beside `report.md`.
    pub fn pictures(&self) -> impl Iterator<Item = &Picture> {
        self.blocks.iter().flat_map(|b| match b {
            Block::Pictures(p) => p.as_slice(),
            _ => &[],
        })
    }

    /// The report as Markdown; pictures are linked by their file names. Every text is plain
    /// (a source log's path may hold any character): escaped as such.
    pub fn markdown(&self) -> String {
        let cell = md_escape;
        let mut md = format!("# {}\n\n", md_escape(&self.title));
        for b in &self.blocks {
            match b {
                Block::Heading(h) => md.push_str(&format!("## {}\n\n", md_escape(h))),
                Block::Paragraph(p) => md.push_str(&format!("{}\n\n", md_escape(p))),
                Block::Table { header, rows } => {
                    let line = |cells: &[String]| {
                        let cells: Vec<String> = cells.iter().map(|c| cell(c)).collect();
                        format!("| {} |\n", cells.join(" | "))
                    };
                    md.push_str(&line(header));
                    md.push_str(&format!("|{}\n", "---|".repeat(header.len())));
                    rows.iter().for_each(|r| md.push_str(&line(r)));
                    md.push('\n');
                }
                Block::Pictures(pictures) => {
                    for p in pictures {
                        md.push_str(&format!("![{}]({})\n", cell(&p.caption), p.file));
                    }
                    md.push('\n');
                }
            }
        }
        md
    }

    /// The report as one self-contained HTML page.
    pub fn html(&self) -> String {
        let b64 = base64::engine::general_purpose::STANDARD;
        let mut html = format!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
             <title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
            escape(&self.title),
            escape(&self.title)
        );
        for b in &self.blocks {
            match b {
                Block::Heading(h) => html.push_str(&format!("<h2>{}</h2>\n", escape(h))),
                Block::Paragraph(p) => html.push_str(&format!("<p>{}</p>\n", escape(p))),
                Block::Table { header, rows } => {
                    html.push_str("<table><thead><tr>");
                    for h in header {
                        html.push_str(&format!("<th>{}</th>", escape(h)));
                    }
                    html.push_str("</tr></thead><tbody>\n");
                    for r in rows {
                        html.push_str("<tr>");
                        for c in r {
                            html.push_str(&format!("<td>{}</td>", escape(c)));
                        }
                        html.push_str("</tr>\n");
                    }
                    html.push_str("</tbody></table>\n");
                }
                Block::Pictures(pictures) => {
                    html.push_str("<div class=\"pictures\">\n");
                    for p in pictures {
                        // Frames are 96×96: shown enlarged, with their pixels kept sharp.
                        let class = if p.file.starts_with(THUMBNAILS) {
                            " class=\"thumb\""
                        } else {
                            ""
                        };
                        html.push_str(&format!(
                            "<figure><img{class} src=\"data:image/png;base64,{}\" alt=\"{}\">\
                             <figcaption>{}</figcaption></figure>\n",
                            b64.encode(&p.png),
                            escape(&p.caption),
                            escape(&p.caption)
                        ));
                    }
                    html.push_str("</div>\n");
                }
            }
        }
        html.push_str("</body></html>\n");
        html
    }
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1200px;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:14px}\
th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}\
.pictures{display:flex;flex-wrap:wrap;gap:12px}figure{margin:0}\
figure img{max-width:100%}figcaption{font-size:12px;color:#555;max-width:300px}\
img.thumb{width:192px;image-rendering:pixelated}";

const THUMBNAILS: &str = "thumbnails/";

/// Plain text as Markdown: a backslash before every character Markdown (or the HTML it may
/// hold) would read as markup, and line breaks as spaces, so a table row stays one row.
fn md_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' | '`' | '*' | '_' | '[' | ']' | '<' | '>' | '#' | '|' | '!' => {
                out.push('\\');
                out.push(c);
            }
            '\n' | '\r' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The frames at the worst moments: flagged frames first, then by how far past its threshold
/// the surprise or the contradiction lies (`o`), at most one per `spacing` frames of an
/// episode and first one per episode.
fn worst_moments(
    samples: &[SampleScore],
    o: &ScoreOptions,
    n: usize,
    spacing: i64,
) -> Vec<SampleScore> {
    let strength = |s: &SampleScore| o.strength(s.surprise, s.contradiction);
    let mut order: Vec<&SampleScore> = samples.iter().collect();
    order.sort_by(|a, b| (b.flagged.cmp(&a.flagged)).then(strength(b).total_cmp(&strength(a))));
    let mut picked: Vec<SampleScore> = Vec::new();
    // First the worst frame of each episode, then more of the same episodes.
    for one_per_episode in [true, false] {
        for s in &order {
            if picked.len() >= n {
                return picked;
            }
            let near = picked.iter().any(|p| {
                p.episode_index == s.episode_index
                    && (one_per_episode || (p.frame_index - s.frame_index).abs() < spacing)
            });
            if !near {
                picked.push(**s);
            }
        }
    }
    picked
}

/// The attention maps shown beside each worst moment (the paper's Fig. 10 a and d).
const SHOWN: [Variant; 2] = [Variant::Original, Variant::Modified];

/// Builds the report of `scores` on `ds` (reads the frames of the worst moments); with the
/// `policy` that was scored, each worst moment also shows where it looked.
pub fn build(scores: &Scores, ds: &Dataset, policy: Option<&Policy>) -> Result<Report> {
    let s = &scores.summary;
    let o = &s.options;
    let fps = s.fps.max(1) as f64;
    let mut blocks = Vec::new();
    let flagged_eps = if s.flagged_episodes.is_empty() {
        "none".to_string()
    } else {
        format!("{:?}", s.flagged_episodes)
    };
    blocks.push(Block::Paragraph(format!(
        "Dataset {} ({} frames, {} episodes at {} fps) scored with the policy of {} at q = {}. \
         {} frames in {} segments are flagged; flagged episodes (worst first): {flagged_eps}.",
        s.dataset, s.frames, s.episodes, s.fps, s.run, s.q, s.flagged_frames, s.segments
    )));
    blocks.push(Block::Heading(
        "How frames and episodes were flagged".into(),
    ));
    blocks.push(Block::Paragraph(format!(
        "Each frame's weight is ρ = π(a|s)^(1−q) = exp((1−q)·logp) with q = {q}, and weight = \
         ρ / mean ρ (mean ρ = {mean_rho:.4}): a weight of 1 is an average frame, and q-BC \
         gave each frame that share of an average frame's gradient. A flag means the frame \
         contradicts the other demonstrations, not that it is hard: a frame is surprising \
         when the surprise of its recorded action, ½·Σ((a − μ)/σ)² under the policy's mean μ \
         and spread σ, exceeds {fs} nats (--flag-surprise; a policy that fits a frame goes \
         that far out with odds e^−{fs}; the median frame's surprise here is {med:.2}). \
         {neighbours} After the starts, {n} frames are surprising. A driver's timing alone surprises \
         the policy for a moment: setting off from rest (a still image does not say when), so \
         nothing in the first {skip} s of an episode is flagged (--skip-start), and the last metre of braking, so \
         only runs of at least {min} s (--min-segment), with gaps of at most {gap} s merged \
         (--merge-gap), become flagged segments: a contradiction is kept up. Episodes are \
         ranked by mean logp (rank 1 = lowest; {why_logp}). An episode is flagged when it holds a flagged segment, or when the policy \
         trained on it and its mean logp still lies more than {ez} robust SDs below the \
         trained episodes' median (--flag-episode-z; with at least {min_z} trained episodes): \
         it contradicts the others as a whole. {held}",
        why_logp = if s.q < 1.0 {
            "at q < 1 this is the order of their mean ln ρ = (1−q)·logp, which a few sharply \
             fitted frames cannot lift as they lift the mean of ρ"
        } else {
            "at q = 1 every weight is exactly 1, so the policy's log-likelihood of the \
             recorded actions ranks them"
        },
        ez = o.flag_episode_z,
        min_z = MIN_EPISODES_FOR_Z,
        held = if s.held_out.is_empty() {
            "Every episode was trained on.".to_string()
        } else {
            format!(
                "Episodes {:?} were not trained on (held out, or ingested since): unfamiliar is \
                 not wrong, so only their segments flag them.",
                s.held_out
            )
        },
        q = s.q,
        mean_rho = s.mean_rho,
        neighbours = if o.neighbours > 0 && s.episodes > MIN_NEIGHBOURS {
            format!(
                "A policy trained long learns a wrong drive by heart and is no longer \
                 surprised by it, so each frame is also compared with what {k} other drivers \
                 did: the frame of each of the {k} other episodes whose image is nearest \
                 ({side}x{side} grey thumbnails; --neighbours). It is surprising, too, when \
                 ½·Σ((a − m)/s)² of its action against their median m and robust spread s \
                 (1.4826 × MAD, at least {floor} per dimension, --neighbour-floor) exceeds {fc} \
                 nats (--flag-contradiction; {c} frames after the starts): one frame per episode \
                 and the median, so that two wrong drives alike cannot vouch for each other. \
                 Where the drivers themselves differ at an image, the spread is wide and nothing \
                 is contradicted.",
                k = o.neighbours.min(s.episodes - 1),
                side = crate::contradiction::THUMBNAIL_SIDE,
                floor = o.neighbour_floor,
                fc = o.flag_contradiction,
                c = s.contradicting_frames,
            )
        } else if o.neighbours > 0 {
            format!(
                "Frames were not compared with other episodes': {} episodes leave each frame \
                 fewer than {MIN_NEIGHBOURS} others to judge it, no majority.",
                s.episodes
            )
        } else {
            "Frames were not compared with other episodes' (--neighbours 0).".to_string()
        },
        fs = o.flag_surprise,
        med = s.surprise_median,
        n = s.surprising_frames,
        skip = o.skip_start_s,
        gap = o.merge_gap_s,
        min = o.min_segment_s,
    )));

    if let Some(t) = &s.truth {
        blocks.push(Block::Heading("Against the ground truth".into()));
        blocks.push(Block::Paragraph(format!(
            "Precision: of what was flagged, the share that was really wrong; recall: of what \
             was really wrong, the share that was flagged. A bad episode is a drive the truth \
             names zigzag or no-stop; a bad frame one whose recorded action departs from what \
             the clean driver would have done; a segment counts when it holds a bad frame. \
             Judged over {} of the {} episodes.",
            t.judged_episodes, s.episodes
        )));
        let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
        let row = |name: &str, c: &crate::truth::Counts| {
            vec![
                name.to_string(),
                c.flagged.to_string(),
                c.wrong.to_string(),
                c.both.to_string(),
                f(c.precision()),
                f(c.recall()),
            ]
        };
        blocks.push(Block::Table {
            header: ["", "flagged", "wrong", "both", "precision", "recall"]
                .map(String::from)
                .to_vec(),
            rows: vec![
                row("episodes", &t.episodes),
                row("frames", &t.frames),
                row("segments", &t.segments),
            ],
        });
    }

    // Episodes, worst first.
    let mut ranked = scores.episodes.clone();
    ranked.sort_by_key(|e| e.rank);
    let by = "mean logp";
    blocks.push(Block::Heading(format!("Episodes by {by}")));
    let bars = BarChart {
        title: format!("Episodes sorted by {by}, labelled with their number (red: flagged)"),
        x_label: format!("rank (1 = lowest {by})"),
        y_label: by.into(),
        bars: ranked
            .iter()
            .map(|e| {
                let x = e.rank as f64;
                (x - 0.9, x - 0.1, e.mean_logp as f64, e.flagged)
            })
            .collect(),
        labels: ranked.iter().map(|e| e.episode_index.to_string()).collect(),
        integer_x: true,
    };
    blocks.push(Block::Pictures(vec![Picture {
        file: "plots/episodes.png".into(),
        caption: format!("{by} per episode, lowest first; flagged episodes in red"),
        png: plot::png(900, 360, &[Chart::Bar(bars)])?,
    }]));
    blocks.push(Block::Table {
        header: [
            "rank",
            "episode",
            "source",
            "log time (s)",
            "frames",
            "mean logp",
            "mean ρ",
            "mean weight",
            "flagged frames",
            "flagged",
            "why",
        ]
        .map(String::from)
        .to_vec(),
        rows: ranked
            .iter()
            .map(|e| {
                vec![
                    e.rank.to_string(),
                    e.episode_index.to_string(),
                    e.source_file.clone(),
                    format!(
                        "{} – {}",
                        seconds(e.start_log_time_ns),
                        seconds(e.end_log_time_ns)
                    ),
                    format!(
                        "{} (rows {}–{})",
                        e.frames,
                        e.dataset_from_index,
                        e.dataset_to_index - 1
                    ),
                    format!("{:.3}", e.mean_logp),
                    format!("{:.4}", e.mean_rho),
                    weight(e.mean_weight),
                    format!("{:.1} %", 100.0 * e.flagged_fraction),
                    if e.flagged { "yes" } else { "" }.into(),
                    if e.flagged || !s.held_out.contains(&e.episode_index) {
                        e.reason.clone()
                    } else if !s.judged_by_z {
                        "not trained on (too few trained episodes to compare it with)".into()
                    } else {
                        format!(
                            "not trained on: {:.1} robust SDs from the trained episodes' \
                             median, not judged by it",
                            e.robust_z
                        )
                    },
                ]
            })
            .collect(),
    });

    // Segments, worst first.
    blocks.push(Block::Heading("Flagged segments".into()));
    let mut segments = scores.segments.clone();
    let strength =
        |g: &qbc_schemas::curation::Segment| o.strength(g.mean_surprise, g.mean_contradiction);
    segments.sort_by(|a, b| strength(b).total_cmp(&strength(a)));
    const MAX_ROWS: usize = 100;
    if segments.len() > MAX_ROWS {
        blocks.push(Block::Paragraph(format!(
            "The {MAX_ROWS} segments farthest past a threshold (surprise or contradiction) of \
             {}; all are in segments.parquet.",
            segments.len()
        )));
    }
    blocks.push(Block::Table {
        header: [
            "segment",
            "episode",
            "source",
            "frames",
            "seconds in episode",
            "log time (s)",
            "mean surprise",
            "mean contradiction",
            "mean logp",
            "min logp",
            "mean weight",
        ]
        .map(String::from)
        .to_vec(),
        rows: segments
            .iter()
            .take(MAX_ROWS)
            .map(|g| {
                vec![
                    g.segment_index.to_string(),
                    g.episode_index.to_string(),
                    g.source_file.clone(),
                    format!("{}–{}", g.start_frame, g.end_frame - 1),
                    format!(
                        "{:.1} – {:.1}",
                        g.start_frame as f64 / fps,
                        g.end_frame as f64 / fps
                    ),
                    format!(
                        "{} – {}",
                        seconds(g.start_log_time_ns),
                        seconds(g.end_log_time_ns)
                    ),
                    format!("{:.1}", g.mean_surprise),
                    format!("{:.1}", g.mean_contradiction),
                    format!("{:.3}", g.mean_logp),
                    format!("{:.3}", g.min_logp),
                    weight(g.mean_weight),
                ]
            })
            .collect(),
    });

    // The worst moments, read one episode at a time: the frame, and with the policy where
    // it looked (the original and the modified VisualBackProp).
    let worst = worst_moments(&scores.samples, o, o.thumbnails, (2.0 * fps) as i64);
    if !worst.is_empty() {
        blocks.push(Block::Heading("Worst moments".into()));
        if policy.is_some() {
            blocks.push(Block::Paragraph(
                "Each moment: the frame, then where the policy looked, by the original \
                 VisualBackProp (Bojarski et al.) and by the paper's modified form (every \
                 map normalised, the fully connected layers back-projected); bright is \
                 where the mean action depends on the pixels."
                    .into(),
            ));
        }
        let attention = match policy {
            Some(p) => Some((p, Backprojection::of(p).map_err(qbc_train::Error::from)?)),
            None => None,
        };
        let mut episodes: Vec<i64> = worst.iter().map(|w| w.episode_index).collect();
        episodes.sort_unstable();
        episodes.dedup();
        let mut moments = std::collections::HashMap::new();
        for e in episodes {
            let rows = ds.frames(e as u64)?;
            let picked: Vec<(i64, FrameRow)> = worst
                .iter()
                .filter(|w| w.episode_index == e)
                .filter_map(|w| Some((w.frame_index, rows.get(w.frame_index as usize)?.clone())))
                .collect();
            let maps = match &attention {
                Some((policy, net)) => {
                    let meta = &ds.episodes[e as usize];
                    let only: Vec<FrameRow> = picked.iter().map(|(_, r)| r.clone()).collect();
                    let frames = Frames::from_rows(ds, meta, &only)?;
                    let all: Vec<usize> = (0..frames.len()).collect();
                    let (x, _) = frames.batch(&all, &Device::Cpu)?;
                    attention_maps(policy, net, &x, &SHOWN)?
                }
                None => Vec::new(),
            };
            for (k, (f, row)) in picked.into_iter().enumerate() {
                moments.insert((e, f), (row, maps.get(k).cloned().unwrap_or_default()));
            }
        }
        for (k, w) in worst.iter().enumerate() {
            let Some((row, maps)) = moments.remove(&(w.episode_index, w.frame_index)) else {
                continue;
            };
            let file = |what: &str| {
                format!(
                    "{THUMBNAILS}worst-{k}-episode{}-frame{}{what}.png",
                    w.episode_index, w.frame_index
                )
            };
            let mut pictures = vec![Picture {
                file: file(""),
                caption: format!(
                    "episode {} frame {} ({:.1} s; log time {} s): recorded [{:.2}, {:.2}], \
                     surprise {:.1}, contradiction {:.1}, logp {:.2}, weight {}",
                    w.episode_index,
                    w.frame_index,
                    w.frame_index as f64 / fps,
                    seconds(w.log_time_ns),
                    row.action[0],
                    row.action[1],
                    w.surprise,
                    w.contradiction,
                    w.logp,
                    weight(w.weight)
                ),
                png: row.png.clone(),
            }];
            if !maps.is_empty() {
                let (rgb, (width, height)) = decode_png(&row.png)?;
                for (variant, map) in SHOWN.iter().zip(&maps) {
                    let Some(blend) = map.over(&rgb) else {
                        continue;
                    };
                    pictures.push(Picture {
                        file: file(&format!("-{}", variant.name())),
                        caption: format!("{} VisualBackProp", variant.name()),
                        png: encode_png(&blend, width, height)?,
                    });
                }
            }
            blocks.push(Block::Pictures(pictures));
        }
    }

    // The surprise histogram; the far tail is gathered into the last bin.
    blocks.push(Block::Heading("Distribution of the surprise".into()));
    if !scores.samples.is_empty() {
        // Ignored frames can lie hundreds of nats out: the axis shows the threshold's
        // neighbourhood, three times its width.
        let thr = o.flag_surprise;
        let hi = 3.0 * thr.max(1.0);
        const BINS: usize = 45;
        let width = hi / BINS as f64;
        let mut counts = [0u64; BINS];
        for x in &scores.samples {
            let bin = (x.surprise as f64 / width).max(0.0) as usize;
            counts[bin.min(BINS - 1)] += 1;
        }
        let bars = BarChart {
            title: format!("surprise of every frame (red: above the threshold {thr})"),
            x_label: format!("surprise, nats (last bin holds everything above {hi:.0})"),
            y_label: "frames".into(),
            bars: (counts.iter().enumerate())
                .map(|(i, &c)| {
                    let a = i as f64 * width;
                    (a, a + width, c as f64, a + width / 2.0 > thr)
                })
                .collect(),
            ..BarChart::default()
        };
        blocks.push(Block::Pictures(vec![Picture {
            file: "plots/surprise_histogram.png".into(),
            caption: "Histogram of the surprise".into(),
            png: plot::png(900, 360, &[Chart::Bar(bars)])?,
        }]));
    }

    // ρ over time per episode, worst first, flagged segments shaded.
    blocks.push(Block::Heading("ρ over time".into()));
    let mut pictures = Vec::new();
    for e in &ranked {
        // Samples are in dataset order: the episode is its row range.
        let rows = e.dataset_from_index as usize..e.dataset_to_index as usize;
        let frames = scores.samples.get(rows).unwrap_or_default();
        let chart = LineChart {
            title: format!(
                "episode {} (rank {}){}",
                e.episode_index,
                e.rank,
                if e.flagged { ", flagged" } else { "" }
            ),
            x_label: "seconds in episode".into(),
            y_label: "ρ".into(),
            series: vec![Series {
                name: String::new(),
                points: frames
                    .iter()
                    .map(|x| (x.frame_index as f64 / fps, x.rho as f64))
                    .collect(),
                color: plot::PALETTE[0],
            }],
            spans: scores
                .segments
                .iter()
                .filter(|g| g.episode_index == e.episode_index)
                .map(|g| (g.start_frame as f64 / fps, g.end_frame as f64 / fps))
                .collect(),
            ..Default::default()
        };
        pictures.push(Picture {
            file: format!("plots/rho-episode-{}.png", e.episode_index),
            caption: format!(
                "ρ of episode {} over time; flagged segments shaded",
                e.episode_index
            ),
            png: plot::png(560, 240, &[Chart::Line(chart)])?,
        });
    }
    blocks.push(Block::Pictures(pictures));
    Ok(Report {
        title: "qbc curation report".into(),
        blocks,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(e: i64, f: i64, logp: f32) -> SampleScore {
        SampleScore {
            episode_index: e,
            frame_index: f,
            index: f,
            log_time_ns: 0,
            logp,
            rho: 1.0,
            weight: 1.0,
            surprise: -logp,
            contradiction: 0.0,
            flagged: false,
        }
    }

    #[test]
    fn worst_moments_are_spread_out() {
        let s = vec![
            sample(0, 0, -9.0),
            sample(0, 1, -8.0),
            sample(0, 30, -7.0),
            sample(1, 1, -6.0),
            sample(1, 2, 1.0),
        ];
        let w: Vec<(i64, i64)> = worst_moments(&s, &ScoreOptions::default(), 3, 20)
            .iter()
            .map(|s| (s.episode_index, s.frame_index))
            .collect();
        assert_eq!(w, vec![(0, 0), (1, 1), (0, 30)]);
    }

    #[test]
    fn renders_escape_their_text() {
        let r = Report {
            title: "t".into(),
            blocks: vec![
                Block::Paragraph("a < b & c".into()),
                Block::Table {
                    header: vec!["x|y".into()],
                    rows: vec![vec!["<1>".into()]],
                },
                Block::Pictures(vec![Picture {
                    file: "plots/p.png".into(),
                    caption: "cap".into(),
                    png: vec![1, 2, 3],
                }]),
            ],
        };
        let html = r.html();
        assert!(html.contains("a &lt; b &amp; c") && html.contains("&lt;1&gt;"));
        assert!(html.contains("data:image/png;base64,AQID"));
        let md = r.markdown();
        assert!(md.contains("| x\\|y |") && md.contains("![cap](plots/p.png)"));
        assert!(md.contains("| \\<1\\> |"), "{md}");
        // A source path with a line break and markup stays one cell of plain text.
        let cell = md_escape("/logs/a\n# <script>x_y</script>.mcap");
        assert_eq!(cell, "/logs/a \\# \\<script\\>x\\_y\\</script\\>.mcap");
    }
}
