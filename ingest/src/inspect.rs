//! `qbc inspect`: what a log holds and which topics ingest would choose.

use std::path::Path;

use serde::Serialize;

use crate::container::{Format, Topic};
use crate::error::{Fault, Result};
use crate::log;
use crate::options::IngestOptions;
use crate::select;

/// One topic of an inspected log.
#[derive(Debug, Clone, Serialize)]
pub struct TopicInfo {
    /// Name.
    pub name: String,
    /// Message type.
    pub msg_type: String,
    /// qbc can decode it.
    pub supported: bool,
    /// Messages.
    pub count: u64,
    /// First log time, ns.
    pub first_ns: i64,
    /// Last log time, ns.
    pub last_ns: i64,
    /// Mean rate, Hz.
    pub rate_hz: f64,
}

/// What `qbc inspect` reports for one log.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    /// The log.
    pub file: String,
    /// Storage formats of its files.
    pub formats: Vec<Format>,
    /// Its topics, by name.
    pub topics: Vec<TopicInfo>,
    /// First and last log time over all topics, ns.
    pub time_range_ns: Option<(i64, i64)>,
    /// The image topic ingest would use and why, or why none.
    pub image_topic: std::result::Result<(String, String), String>,
    /// The action topic ingest would use and why, or why none.
    pub action_topic: std::result::Result<(String, String), String>,
    /// Soft faults met while reading.
    pub faults: Vec<Fault>,
}

/// Reads every message of `path` (decoding none) and reports topics, counts and rates.
pub fn inspect(path: &Path, o: &IngestOptions) -> Result<Inspection> {
    let log = log::open(path)?;
    let scan = log::scan(&log, &|_| false, &mut |_, _, _| Ok(()))?;
    let topics: Vec<TopicInfo> = scan
        .topics
        .values()
        .map(|(t, c)| {
            let span = c.last_ns.saturating_sub(c.first_ns) as f64 / 1e9;
            TopicInfo {
                name: t.name.clone(),
                msg_type: t.msg_type.clone(),
                supported: t.kind().is_some(),
                count: c.count,
                first_ns: c.first_ns,
                last_ns: c.last_ns,
                rate_hz: if c.count > 1 && span > 0.0 {
                    (c.count - 1) as f64 / span
                } else {
                    0.0
                },
            }
        })
        .collect();
    let counted = topics.iter().filter(|t| t.count > 0);
    let time_range_ns = counted
        .clone()
        .map(|t| t.first_ns)
        .min()
        .zip(counted.map(|t| t.last_ns).max());
    let plain: Vec<Topic> = scan.topics.values().map(|(t, _)| t.clone()).collect();
    let show = |c: crate::error::Result<select::Choice>| {
        c.map(|c| (c.topic.name, c.reason))
            .map_err(|e| e.to_string())
    };
    Ok(Inspection {
        file: path.display().to_string(),
        formats: log.parts.iter().map(|(_, f)| *f).collect(),
        image_topic: show(select::image(path, &plain, o.image_topic.as_deref())),
        action_topic: show(select::action(path, &plain, o.action_topic.as_deref())),
        topics,
        time_range_ns,
        faults: scan.faults,
    })
}
