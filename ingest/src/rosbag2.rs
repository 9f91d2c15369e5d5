//! rosbag2 folders: `metadata.yaml` names the storage files (sqlite3 `.db3` or `.mcap`).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::container::{Format, LogFile, detect};
use crate::error::{Error, Result};

/// The metadata file of a rosbag2 folder.
pub const METADATA: &str = "metadata.yaml";

#[derive(Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: BagInfo,
}

#[derive(Deserialize)]
struct BagInfo {
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_mode: String,
    #[serde(default)]
    compression_format: String,
}

/// Opens a rosbag2 folder. Without `metadata.yaml`, the folder's files are taken by magic.
pub fn open(dir: &Path) -> Result<LogFile> {
    let meta_path = dir.join(METADATA);
    let files: Vec<PathBuf> = if meta_path.is_file() {
        let text = std::fs::read_to_string(&meta_path).map_err(Error::io(&meta_path))?;
        let meta: MetadataFile = serde_norway::from_str(&text).map_err(|e| Error::Metadata {
            path: meta_path.clone(),
            message: e.to_string(),
        })?;
        let info = meta.rosbag2_bagfile_information;
        if !info.compression_mode.is_empty() && !info.compression_mode.eq_ignore_ascii_case("none")
        {
            return Err(Error::Metadata {
                path: meta_path,
                message: format!(
                    "{} compression of {} is not supported; run `ros2 bag decompress` first",
                    info.compression_format, info.compression_mode
                ),
            });
        }
        info.relative_file_paths
            .iter()
            .map(|p| dir.join(p))
            .collect()
    } else {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(Error::io(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && detect(p).is_ok())
            .collect();
        found.sort();
        found
    };
    if files.is_empty() {
        return Err(Error::Metadata {
            path: dir.into(),
            message: "no storage files in this rosbag2 folder".into(),
        });
    }
    let parts = files
        .into_iter()
        .map(|p| {
            let f = detect(&p)?;
            if f == Format::Bag {
                return Err(Error::Metadata {
                    path: p,
                    message: "a ROS 1 bag inside a rosbag2 folder".into(),
                });
            }
            Ok((p, f))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(LogFile {
        path: dir.into(),
        parts,
    })
}
