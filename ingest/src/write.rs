//! A ROS 2 MCAP writer for the message types qbc reads: used by the example log, the tests and
//! (later) the simulator, so every log qbc writes goes through the `mcap` crate's writer.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use qbc_schemas::TempFile;

use crate::error::{Error, Result};
use crate::msg::CdrWriter;

/// `ros2msg` definitions written into the schemas, so other tools (Foxglove, rosbags) decode them.
const HEADER_DEF: &str = "================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

fn definition(msg_type: &str) -> String {
    let body = match msg_type {
        "sensor_msgs/msg/CompressedImage" => {
            "std_msgs/Header header\nstring format\nuint8[] data\n"
        }
        "sensor_msgs/msg/Image" => {
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"
        }
        "sensor_msgs/msg/Joy" => "std_msgs/Header header\nfloat32[] axes\nint32[] buttons\n",
        _ => "",
    };
    format!("{body}{HEADER_DEF}")
}

/// Writes a ROS 2 MCAP (zstd chunks, summary and indexes) under a temporary name; [`finish`]
/// renames it into place.
///
/// [`finish`]: Ros2McapWriter::finish
pub struct Ros2McapWriter {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, (u16, u32)>,
    /// The `*.mcap.partial` being written; a writer dropped before [`Ros2McapWriter::finish`]
    /// (an error, Ctrl-C) removes it.
    tmp: TempFile,
    path: PathBuf,
}

impl Ros2McapWriter {
    /// Starts a new MCAP at `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let tmp = path.with_extension("mcap.partial");
        let file = File::create(&tmp).map_err(Error::io(&tmp))?;
        let tmp = TempFile::new(tmp);
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))
            .map_err(|e| mcap_error(tmp.path(), e))?;
        Ok(Ros2McapWriter {
            writer,
            channels: BTreeMap::new(),
            tmp,
            path: path.into(),
        })
    }

    fn channel(&mut self, topic: &str, msg_type: &str) -> Result<(u16, u32)> {
        if let Some((id, seq)) = self.channels.get_mut(topic) {
            *seq += 1;
            return Ok((*id, *seq));
        }
        let schema = self
            .writer
            .add_schema(msg_type, "ros2msg", definition(msg_type).as_bytes())
            .map_err(|e| mcap_error(self.tmp.path(), e))?;
        let id = self
            .writer
            .add_channel(schema, topic, "cdr", &BTreeMap::new())
            .map_err(|e| mcap_error(self.tmp.path(), e))?;
        self.channels.insert(topic.into(), (id, 1));
        Ok((id, 1))
    }

    fn write(&mut self, topic: &str, msg_type: &str, log_time_ns: i64, data: &[u8]) -> Result<()> {
        let (channel_id, sequence) = self.channel(topic, msg_type)?;
        let t = log_time_ns.max(0) as u64;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_error(self.tmp.path(), e))
    }

    /// A `sensor_msgs/msg/CompressedImage`.
    pub fn compressed_image(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        stamp_ns: i64,
        format: &str,
        bytes: &[u8],
    ) -> Result<()> {
        let m = CdrWriter::new()
            .header(stamp_ns, "camera_color_optical_frame")
            .string(format)
            .bytes(bytes)
            .finish();
        self.write(topic, "sensor_msgs/msg/CompressedImage", log_time_ns, &m)
    }

    /// A `sensor_msgs/msg/Image` with `rgb8` pixels.
    pub fn rgb8_image(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        stamp_ns: i64,
        width: u32,
        height: u32,
        rgb: &[u8],
    ) -> Result<()> {
        let m = CdrWriter::new()
            .header(stamp_ns, "camera_color_optical_frame")
            .u32(height)
            .u32(width)
            .string("rgb8")
            .u8(0)
            .u32(width * 3)
            .bytes(rgb)
            .finish();
        self.write(topic, "sensor_msgs/msg/Image", log_time_ns, &m)
    }

    /// A `sensor_msgs/msg/Joy` with the given axes and no buttons.
    pub fn joy(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        stamp_ns: i64,
        axes: &[f32],
    ) -> Result<()> {
        let m = CdrWriter::new()
            .header(stamp_ns, "")
            .f32_seq(axes)
            .u32(0)
            .finish();
        self.write(topic, "sensor_msgs/msg/Joy", log_time_ns, &m)
    }

    /// A message of any type with an already-serialised CDR payload.
    pub fn raw(&mut self, topic: &str, msg_type: &str, log_time_ns: i64, cdr: &[u8]) -> Result<()> {
        self.write(topic, msg_type, log_time_ns, cdr)
    }

    /// Writes the summary and renames the file into place.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .map_err(|e| mcap_error(self.tmp.path(), e))?;
        drop(self.writer);
        Ok(self.tmp.persist(&self.path)?)
    }
}

fn mcap_error(path: &Path, e: mcap::McapError) -> Error {
    Error::Container {
        path: path.into(),
        offset: 0,
        message: format!("writing MCAP: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer that never finishes (an error or Ctrl-C in the program writing) leaves neither
    /// the log nor its temporary file; one that finishes leaves only the log.
    #[test]
    fn an_unfinished_log_leaves_no_file_behind() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("drive.mcap");
        let files = || std::fs::read_dir(dir.path()).expect("list").count();
        let mut w = Ros2McapWriter::create(&path).expect("create");
        w.joy("/joy", 1, 1, &[0.1, 0.5]).expect("joy");
        assert_eq!(files(), 1, "the temporary file while writing");
        drop(w);
        assert_eq!(files(), 0);
        let mut w = Ros2McapWriter::create(&path).expect("create");
        w.joy("/joy", 1, 1, &[0.1, 0.5]).expect("joy");
        w.finish().expect("finish");
        assert!(path.exists() && files() == 1);
    }
}
