//! The driver of the container readers: finds logs, maps their files, checks the magic and
//! hands the bytes to the reader of the format (each a sans-io core over `&[u8]`, but `.db3`,
//! which SQLite reads from its file).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::container::{BAG_MAGIC, Format, LogFile, MCAP_MAGIC, Scan, Topic, Visit, detect};
use crate::error::{Error, Result};
use crate::{bag, db3, mcap, rosbag2};

/// Resolves a path the user named into a log: a file detected by magic, or a rosbag2 folder.
pub fn open(path: &Path) -> Result<LogFile> {
    if path.is_dir() {
        return rosbag2::open(path);
    }
    Ok(LogFile {
        path: path.into(),
        parts: vec![(path.into(), detect(path)?)],
    })
}

/// Finds the logs under `paths`: files are taken as they are (detected by magic when read),
/// folders are rosbag2 bags if they hold `metadata.yaml`, else searched recursively for files
/// with a log magic. Sorted, so runs are reproducible.
pub fn discover(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        if dir.join(rosbag2::METADATA).is_file() {
            out.push(dir.into());
            return Ok(());
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(Error::io(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out)?;
            } else if detect(&p).is_ok() {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            walk(p, &mut out)?
        } else {
            out.push(p.clone())
        }
    }
    Ok(out)
}

/// Reads every storage file of `log`, passing the wanted messages to `visit` in file order.
pub fn scan(log: &LogFile, wanted: &dyn Fn(&Topic) -> bool, visit: &mut Visit<'_>) -> Result<Scan> {
    let mut scan = Scan::default();
    for (path, format) in &log.parts {
        match format {
            Format::Mcap => {
                let data = map_checked(path, MCAP_MAGIC, "MCAP")?;
                mcap::scan(&data, &mut scan, wanted, visit)?
            }
            Format::Db3 => db3::scan(path, &mut scan, wanted, visit)?,
            Format::Bag => {
                let data = map_checked(path, BAG_MAGIC, "ROS bag v2.0")?;
                bag::scan(&data, &mut scan, wanted, visit)?
            }
        }
    }
    Ok(scan)
}

/// The topics of `log`, from its index where it has one (else by a scan that decodes nothing).
pub fn topics(log: &LogFile) -> Result<Vec<Topic>> {
    let mut out: BTreeMap<String, Topic> = BTreeMap::new();
    for (path, format) in &log.parts {
        let found = match format {
            Format::Mcap => mcap::topics(&map_checked(path, MCAP_MAGIC, "MCAP")?)?,
            Format::Db3 => db3::topics(path)?,
            Format::Bag => bag::topics(&map_checked(path, BAG_MAGIC, "ROS bag v2.0")?)?,
        };
        for t in found {
            out.entry(t.name.clone()).or_insert(t);
        }
    }
    Ok(out.into_values().collect())
}

/// Memory-maps a log file read-only and checks that it starts with `magic` (a file can change
/// between detection and reading).
fn map_checked(path: &Path, magic: &[u8], what: &str) -> Result<memmap2::Mmap> {
    let data = map(path)?;
    if !data.starts_with(magic) {
        return Err(Error::Container {
            path: path.into(),
            offset: 0,
            message: format!("missing {what} magic"),
        });
    }
    Ok(data)
}

/// Memory-maps a log file read-only.
pub(crate) fn map(path: &Path) -> Result<memmap2::Mmap> {
    let file = std::fs::File::open(path).map_err(Error::io(path))?;
    // SAFETY: the map is read-only; a log rewritten while qbc reads it can yield garbage bytes,
    // which every decoder treats as untrusted input anyway.
    unsafe { memmap2::Mmap::map(&file) }.map_err(Error::io(path))
}
