//! rosbag2 folders: `metadata.yaml` names the storage files (sqlite3 `.db3` or `.mcap`).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::container::{Compression, Format, LogFile, detect};
use crate::error::{Error, Result};

/// The metadata file of a rosbag2 folder.
pub const METADATA: &str = "metadata.yaml";

#[derive(Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: BagInfo,
}

#[derive(Deserialize)]
struct BagInfo {
    /// The metadata version; absent read as a current one.
    #[serde(default = "current_version")]
    version: u32,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_mode: String,
    #[serde(default)]
    compression_format: String,
}

fn current_version() -> u32 {
    FOLDER_RELATIVE_SINCE
}

/// The metadata version from which `relative_file_paths` are relative to the bag folder;
/// before it (Dashing, Eloquent) they start with the folder's own name, relative to its
/// parent, as rosbag2's reader resolves them.
const FOLDER_RELATIVE_SINCE: u32 = 4;

/// The storage files a `metadata.yaml` of `version` in `dir` names, each once.
fn storage_paths(dir: &Path, version: u32, names: &[String]) -> Vec<PathBuf> {
    let base = match version < FOLDER_RELATIVE_SINCE {
        true => dir.parent().unwrap_or(dir),
        false => dir,
    };
    let mut out: Vec<PathBuf> = Vec::new();
    for p in names.iter().map(|n| base.join(n)) {
        if !out.contains(&p) {
            out.push(p);
        }
    }
    out
}

/// Opens a rosbag2 folder. Without `metadata.yaml`, the folder's files are taken by magic.
pub fn open(dir: &Path) -> Result<LogFile> {
    let meta_path = dir.join(METADATA);
    let (files, compression): (Vec<PathBuf>, Compression) = if meta_path.is_file() {
        let text = std::fs::read_to_string(&meta_path).map_err(Error::io(&meta_path))?;
        let (version, names, compression) = metadata(&meta_path, &text)?;
        (storage_paths(dir, version, &names), compression)
    } else {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(Error::io(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && detect(p).is_ok())
            .collect();
        found.sort();
        (found, Compression::None)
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
            let f = match compression {
                Compression::File => compressed_format(&p)?,
                Compression::None | Compression::Message => detect(&p)?,
            };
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
        compression,
    })
}

/// The metadata version, the storage files and the compression that the text of a
/// `metadata.yaml` at `meta_path` declares.
pub(crate) fn metadata(meta_path: &Path, text: &str) -> Result<(u32, Vec<String>, Compression)> {
    let meta: MetadataFile = serde_norway::from_str(text).map_err(|e| Error::Metadata {
        path: meta_path.into(),
        message: e.to_string(),
    })?;
    let info = meta.rosbag2_bagfile_information;
    let compression = compression(meta_path, &info)?;
    Ok((info.version, info.relative_file_paths, compression))
}

/// The compression `metadata.yaml` declares; zstd is the only format rosbag2 ships.
fn compression(meta_path: &Path, info: &BagInfo) -> Result<Compression> {
    let mode = info.compression_mode.to_ascii_lowercase();
    let mode = match mode.as_str() {
        "" | "none" => return Ok(Compression::None),
        "file" => Compression::File,
        "message" => Compression::Message,
        _ => {
            return Err(Error::Metadata {
                path: meta_path.into(),
                message: format!("unknown compression_mode {:?}", info.compression_mode),
            });
        }
    };
    if !info.compression_format.eq_ignore_ascii_case("zstd") {
        return Err(Error::Metadata {
            path: meta_path.into(),
            message: format!(
                "{} compression of {} is not supported (rosbag2 writes zstd); run `ros2 bag \
                 decompress` first",
                info.compression_format, info.compression_mode
            ),
        });
    }
    Ok(mode)
}

/// The storage format of a file compressed whole (`x_0.db3.zstd`, `x_0.mcap.zstd`): its name
/// says it, as its magic is zstd's.
fn compressed_format(p: &Path) -> Result<Format> {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let inner = name.strip_suffix(".zstd").unwrap_or(&name);
    match Path::new(inner).extension().and_then(|e| e.to_str()) {
        Some("db3") => Ok(Format::Db3),
        Some("mcap") => Ok(Format::Mcap),
        _ => Err(Error::Metadata {
            path: p.into(),
            message: "a FILE-compressed storage file should be named *.db3.zstd or *.mcap.zstd"
                .into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Version 4 on names files from the bag folder, older versions from its parent (their
    /// paths start with the folder's name); a file listed twice is read once.
    #[test]
    fn storage_paths_follow_the_metadata_version() {
        let dir = Path::new("/logs/bag");
        let names = |n: &[&str]| n.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            storage_paths(dir, 5, &names(&["bag_0.db3", "bag_1.db3", "bag_0.db3"])),
            [
                PathBuf::from("/logs/bag/bag_0.db3"),
                PathBuf::from("/logs/bag/bag_1.db3")
            ]
        );
        assert_eq!(
            storage_paths(dir, 3, &names(&["bag/bag_0.db3"])),
            [PathBuf::from("/logs/bag/bag_0.db3")]
        );
        let text = "rosbag2_bagfile_information:\n  relative_file_paths: [bag_0.db3]\n";
        let (version, _, _) = metadata(Path::new("metadata.yaml"), text).expect("metadata");
        assert_eq!(
            version, FOLDER_RELATIVE_SINCE,
            "no version: read as a current one"
        );
    }
}
