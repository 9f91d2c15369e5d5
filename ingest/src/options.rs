//! Conversion options, with the defaults of DESIGN.md §4 (the paper's protocol).

use serde::Serialize;

use crate::image::JpegDecode;

/// Which clock times a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stamp {
    /// The recorder's log time (default).
    Log,
    /// The message's `header.stamp`.
    Header,
}

/// How logs become episodes. Built like `mcap::WriteOptions`: `IngestOptions::default()`
/// then chained setters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IngestOptions {
    /// Image topic, or automatic choice.
    pub image_topic: Option<String>,
    /// Action topic, or automatic choice.
    pub action_topic: Option<String>,
    /// Joy axes read as `[forward, turn]` (WHILL: `[1, 0]`).
    pub action_axes: [usize; 2],
    /// Twist `linear.x` giving `forward = 1`.
    pub max_linear: f64,
    /// Twist `angular.z` giving `turn = 1`.
    pub max_angular: f64,
    /// Clock for pairing and episodes.
    pub stamp: Stamp,
    /// Subsample the camera to this rate.
    pub fps: Option<u32>,
    /// Oldest action accepted for a frame, seconds.
    pub max_age_s: f64,
    /// The chair is still while `|forward| <= still[0]` and `|turn| <= still[1]`.
    pub still: [f32; 2],
    /// Seconds of standing still that end an episode.
    pub split_on_stop_s: f64,
    /// Split logs into episodes (false: one episode per log).
    pub split: bool,
    /// Stored image `(width, height)`.
    pub size: (u32, u32),
    /// How JPEG frames are decoded before the resize.
    pub jpeg_decode: JpegDecode,
    /// Task string of every episode.
    pub task: String,
    /// Data files roll over at this size, MB (LeRobot's default 100).
    pub data_file_mb: u64,
    /// Encoded frames a log may hold while one earlier by its time is still to come, MB (per
    /// log converted at once; 0 refuses any frame waiting past a batch of 64). It bounds
    /// memory, not the output, so it is not part of the recorded options.
    #[serde(skip)]
    pub max_reorder_mb: u64,
}

impl Default for IngestOptions {
    fn default() -> Self {
        IngestOptions {
            image_topic: None,
            action_topic: None,
            action_axes: [1, 0],
            max_linear: 1.0,
            max_angular: 1.0,
            stamp: Stamp::Log,
            fps: None,
            max_age_s: 0.2,
            still: [0.02, 0.1],
            split_on_stop_s: 3.0,
            split: true,
            size: (96, 96),
            jpeg_decode: JpegDecode::default(),
            task: qbc_schemas::layout::DEFAULT_TASK.into(),
            data_file_mb: qbc_schemas::layout::DATA_FILE_SIZE_MB,
            max_reorder_mb: 256,
        }
    }
}

impl IngestOptions {
    /// Sets the image topic.
    pub fn image_topic(mut self, t: Option<String>) -> Self {
        self.image_topic = t;
        self
    }
    /// Sets the action topic.
    pub fn action_topic(mut self, t: Option<String>) -> Self {
        self.action_topic = t;
        self
    }
    /// Sets the Twist scales.
    pub fn twist_scale(mut self, max_linear: f64, max_angular: f64) -> Self {
        (self.max_linear, self.max_angular) = (max_linear, max_angular);
        self
    }
    /// Sets the clock.
    pub fn stamp(mut self, s: Stamp) -> Self {
        self.stamp = s;
        self
    }
    /// Sets the subsampling rate.
    pub fn fps(mut self, f: Option<u32>) -> Self {
        self.fps = f;
        self
    }
    /// Turns episode splitting on or off.
    pub fn split(mut self, on: bool) -> Self {
        self.split = on;
        self
    }
    /// Sets the stored image size `(width, height)`.
    pub fn size(mut self, size: (u32, u32)) -> Self {
        self.size = size;
        self
    }
    /// Sets how JPEG frames are decoded.
    pub fn jpeg_decode(mut self, decode: JpegDecode) -> Self {
        self.jpeg_decode = decode;
        self
    }

    /// Checks the values; returns a message naming the bad option.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("--{name} must be positive, got {v}"))
            }
        };
        positive("max-linear", self.max_linear)?;
        positive("max-angular", self.max_angular)?;
        positive("max-age", self.max_age_s)?;
        positive("split-on-stop", self.split_on_stop_s)?;
        if self.size.0 == 0 || self.size.1 == 0 || self.size.0 > 4096 || self.size.1 > 4096 {
            return Err(format!(
                "--size {}x{} is out of range",
                self.size.0, self.size.1
            ));
        }
        // Past 2^44 MB the size in bytes (`<< 20`) would wrap.
        if self.data_file_mb == 0 || self.data_file_mb.checked_mul(1 << 20).is_none() {
            return Err(format!(
                "--data-file-mb must be 1 to {}, got {}",
                u64::MAX >> 20,
                self.data_file_mb
            ));
        }
        // Still means both sticks within these (1 or more: that axis never counts as moving);
        // a negative or NaN bound would call no command still, and nothing would split.
        if !self.still.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(format!(
                "--still takes two values of 0 or more, got {},{}",
                self.still[0], self.still[1]
            ));
        }
        if self.fps == Some(0) {
            return Err("--fps must be at least 1".into());
        }
        if self.action_axes[0] == self.action_axes[1] {
            return Err("--action-axes needs two different axes".into());
        }
        Ok(())
    }

    /// The options as JSON, recorded in every episode's provenance and hashed into the resume key.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The JPEG decoding recorded in `options_json` (a source's provenance, [`Self::to_json`]);
    /// `None` when it records none (a dataset ingested before the option existed).
    pub fn recorded_jpeg_decode(options_json: &str) -> Option<JpegDecode> {
        let options: serde_json::Value = serde_json::from_str(options_json).ok()?;
        serde_json::from_value(options.get("jpeg_decode")?.clone()).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorded_jpeg_decode_reads_back_from_the_provenance() {
        let full = IngestOptions::default().jpeg_decode(JpegDecode::Full);
        assert_eq!(
            IngestOptions::recorded_jpeg_decode(&full.to_json()),
            Some(JpegDecode::Full)
        );
        let scaled = IngestOptions::default().to_json();
        assert_eq!(
            IngestOptions::recorded_jpeg_decode(&scaled),
            Some(JpegDecode::Scaled)
        );
        // A dataset ingested before the option existed.
        assert_eq!(IngestOptions::recorded_jpeg_decode(r#"{"fps":null}"#), None);
    }
}
