//! The driver of the container readers: finds logs, maps their files, checks the magic and
//! hands the bytes to the reader of the format (each a sans-io core over `&[u8]`, but `.db3`,
//! which SQLite reads from its file).

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use crate::container::{
    BAG_MAGIC, Compression, Format, LogFile, MCAP_MAGIC, Scan, Topic, Visit, detect,
};
use crate::error::{Error, Fault, FaultKind, Result};
use crate::{bag, db3, mcap, rosbag2};

/// Resolves a path the user named into a log: a file detected by magic, or a rosbag2 folder.
pub fn open(path: &Path) -> Result<LogFile> {
    if path.is_dir() {
        return rosbag2::open(path);
    }
    Ok(LogFile {
        path: path.into(),
        parts: vec![(path.into(), detect(path)?)],
        compression: Compression::None,
    })
}

/// File name extensions that say a file is a log: such a file is taken even when its magic
/// is wrong, so that a damaged recording fails by name instead of vanishing from the batch.
const LOG_EXTENSIONS: [&str; 3] = ["mcap", "bag", "db3"];

/// The logs [`discover`] found, the paths it did not take twice and the hidden ones it did not
/// search.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Discovered {
    /// Logs (files and rosbag2 folders), each once, in sorted order.
    pub logs: Vec<PathBuf>,
    /// Paths skipped because they lead to a file or folder already visited (a symbolic link,
    /// or an input named twice).
    pub skipped: Vec<Skipped>,
    /// Files and folders inside a searched folder whose names start with `.`, not searched:
    /// hidden by convention, and where tools keep what is not finished (`qbc sim`'s staging
    /// folder left by a kill holds half a set of drives). Named as an input, one is taken.
    pub hidden: Vec<PathBuf>,
}

/// A path [`discover`] skipped.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Skipped {
    /// The path as found.
    pub path: PathBuf,
    /// The real path it leads to, already visited.
    pub target: PathBuf,
}

/// Finds the logs under `paths`: files are taken as they are (detected by magic when read),
/// folders are rosbag2 bags if they hold `metadata.yaml`, else searched recursively for files
/// with a log magic or a log extension (`.mcap`, `.bag`, `.db3`), passing over hidden entries
/// (reported in [`Discovered::hidden`]). Every file and folder is
/// visited once by its real path, so a link to a folder already searched (even a loop) is
/// skipped and reported. Sorted, so runs are reproducible.
pub fn discover(paths: &[PathBuf]) -> Result<Discovered> {
    struct Walk {
        seen: HashSet<PathBuf>,
        found: Discovered,
    }
    impl Walk {
        /// Whether `p` is new; records it as skipped otherwise.
        fn first_visit(&mut self, p: &Path) -> Result<bool> {
            let real = std::fs::canonicalize(p).map_err(Error::io(p))?;
            if self.seen.insert(real.clone()) {
                return Ok(true);
            }
            self.found.skipped.push(Skipped {
                path: p.into(),
                target: real,
            });
            Ok(false)
        }

        fn dir(&mut self, dir: &Path) -> Result<()> {
            if !self.first_visit(dir)? {
                return Ok(());
            }
            if dir.join(rosbag2::METADATA).is_file() {
                self.found.logs.push(dir.into());
                return Ok(());
            }
            let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(Error::io(dir))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            entries.sort();
            for p in entries {
                if p.file_name()
                    .is_some_and(|n| n.as_encoded_bytes().starts_with(b"."))
                {
                    self.found.hidden.push(p);
                } else if p.is_dir() {
                    self.dir(&p)?;
                } else if (detect(&p).is_ok() || has_log_extension(&p)) && self.first_visit(&p)? {
                    self.found.logs.push(p);
                }
            }
            Ok(())
        }
    }
    let mut w = Walk {
        seen: HashSet::new(),
        found: Discovered::default(),
    };
    for p in paths {
        if p.is_dir() {
            w.dir(p)?
        } else if !p.exists() || w.first_visit(p)? {
            // A missing input stays in the list: it fails by name when it is opened.
            w.found.logs.push(p.clone())
        }
    }
    Ok(w.found)
}

fn has_log_extension(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| LOG_EXTENSIONS.iter().any(|l| e.eq_ignore_ascii_case(l)))
}

/// Reads every storage file of `log`, passing the wanted messages to `visit` in file order.
pub fn scan(log: &LogFile, wanted: &dyn Fn(&Topic) -> bool, visit: &mut Visit<'_>) -> Result<Scan> {
    Reader::new(log).scan(wanted, visit)
}

/// A log read more than once (its topics, then two passes): the storage file inflated last
/// for rosbag2's FILE compression is kept for the next read. A log of one storage file, as
/// rosbag2 writes unless told to split, is so inflated once instead of three times; one of
/// several files is inflated once per read, but the temporary folder never holds more than one.
pub struct Reader<'a> {
    log: &'a LogFile,
    /// The last inflated file and its index in `log.parts`.
    kept: Option<(usize, Local)>,
}

impl<'a> Reader<'a> {
    /// A reader of `log` that has inflated nothing yet.
    pub fn new(log: &'a LogFile) -> Reader<'a> {
        Reader { log, kept: None }
    }

    /// Runs `read` on each storage file in order (its path on disk and its format), naming
    /// the user's file in errors.
    fn each_part(&mut self, mut read: impl FnMut(&Path, Format) -> Result<()>) -> Result<()> {
        for (i, (original, format)) in self.log.parts.iter().enumerate() {
            let local = match self.kept.take() {
                Some((k, local)) if k == i => local,
                other => {
                    // The other part's inflated file goes before this one is made (a
                    // temporary of the scrutinee would live until the end of the `let`).
                    drop(other);
                    Local::of(original, self.log.compression)?
                }
            };
            read(local.path(), *format).map_err(local.blame(original))?;
            if matches!(local, Local::Inflated(_)) {
                self.kept = Some((i, local));
            }
        }
        Ok(())
    }

    /// Reads every storage file, passing the wanted messages to `visit` in file order.
    pub fn scan(&mut self, wanted: &dyn Fn(&Topic) -> bool, visit: &mut Visit<'_>) -> Result<Scan> {
        let mut scan = Scan::default();
        // rosbag2's MESSAGE compression: each payload is inflated before it is decoded; one
        // that does not inflate is a lost message, not a lost log.
        let mut lost = Vec::new();
        let mut payload = Vec::new();
        let mut inflating =
            |t: &Topic, time: i64, data: &[u8]| match inflate_message(data, &mut payload) {
                Ok(()) => visit(t, time, &payload),
                Err(e) => {
                    let m = format!("message at log time {time} does not inflate: {e}");
                    lost.push(Fault::new(FaultKind::Decode, m).topic(&t.name).lost(1));
                    Ok(())
                }
            };
        let visit: &mut Visit<'_> = match self.log.compression {
            Compression::Message => &mut inflating,
            Compression::None | Compression::File => visit,
        };
        self.each_part(|path, format| match format {
            Format::Db3 => db3::scan(path, &mut scan, wanted, visit),
            _ => map_log(path, format)
                .and_then(|data| scan_mapped(&data, format, &mut scan, wanted, visit)),
        })?;
        scan.faults.append(&mut lost);
        Ok(scan)
    }

    /// The topics of the log, from its index where it has one (else by a scan that decodes
    /// nothing).
    pub fn topics(&mut self) -> Result<Vec<Topic>> {
        let mut out: BTreeMap<String, Topic> = BTreeMap::new();
        self.each_part(|path, format| {
            let found = if format == Format::Db3 {
                db3::topics(path)?
            } else {
                let data = map_log(path, format)?;
                let indexed = match format {
                    Format::Bag => bag::indexed_topics(&data),
                    _ => mcap::indexed_topics(&data),
                };
                match indexed {
                    Some(topics) => topics,
                    None => {
                        let mut s = Scan::default();
                        scan_mapped(&data, format, &mut s, &|_| false, &mut |_, _, _| Ok(()))?;
                        s.topics.into_values().map(|(t, _)| t).collect()
                    }
                }
            };
            for t in found {
                out.entry(t.name.clone()).or_insert(t);
            }
            Ok(())
        })?;
        Ok(out.into_values().collect())
    }
}

/// Maps an MCAP or a ROS 1 bag, checking its magic.
fn map_log(path: &Path, format: Format) -> Result<memmap2::Mmap> {
    match format {
        Format::Bag => map_checked(path, BAG_MAGIC, "ROS bag v2.0"),
        _ => map_checked(path, MCAP_MAGIC, "MCAP"),
    }
}

/// Walks a mapped MCAP or bag, dropping the pages behind the walk every [`RELEASE_EVERY`] bytes
/// of messages, wanted or not (so a walk after a small topic of a large log is bounded too).
fn scan_mapped(
    data: &memmap2::Mmap,
    format: Format,
    scan: &mut Scan,
    wanted: &dyn Fn(&Topic) -> bool,
    visit: &mut Visit<'_>,
) -> Result<()> {
    let mut seen = 0usize;
    let mut releasing = |t: &Topic, time: i64, payload: &[u8]| {
        seen += payload.len();
        if seen >= RELEASE_EVERY {
            seen = 0;
            release(data);
        }
        if wanted(t) {
            visit(t, time, payload)
        } else {
            Ok(())
        }
    };
    match format {
        Format::Bag => bag::scan(data, scan, &|_| true, &mut releasing),
        _ => mcap::scan(data, scan, &|_| true, &mut releasing),
    }
}

/// Largest message payload rosbag2's MESSAGE compression may inflate to (a raw 4K RGB frame
/// is 25 MB); a forged zstd frame cannot make the reader hold more.
const MAX_MESSAGE: u64 = 1 << 28;

/// Inflates one zstd-compressed payload into `out`.
fn inflate_message(data: &[u8], out: &mut Vec<u8>) -> std::result::Result<(), String> {
    use std::io::Read;
    out.clear();
    let decoder = zstd::stream::read::Decoder::with_buffer(data).map_err(|e| e.to_string())?;
    decoder
        .take(MAX_MESSAGE + 1)
        .read_to_end(out)
        .map_err(|e| e.to_string())?;
    if out.len() as u64 > MAX_MESSAGE {
        return Err(format!("inflates to more than {MAX_MESSAGE} bytes"));
    }
    Ok(())
}

/// A storage file ready to read: the file itself, or, for rosbag2's FILE compression, its
/// zstd stream inflated into a temporary file (removed on drop). A file, not memory: the
/// readers map it, and SQLite can only read a `.db3` from disk.
enum Local {
    Plain(PathBuf),
    Inflated(tempfile::NamedTempFile),
}

impl Local {
    fn of(path: &Path, compression: Compression) -> Result<Local> {
        if compression != Compression::File {
            return Ok(Local::Plain(path.into()));
        }
        let compressed = std::fs::metadata(path).map_err(Error::io(path))?.len();
        let limit = compressed
            .saturating_mul(MAX_INFLATION)
            .max(MIN_INFLATED_LIMIT);
        Self::inflated(path, limit)
    }

    /// `path`'s zstd stream inflated into a temporary file, refused past `limit` bytes.
    fn inflated(path: &Path, limit: u64) -> Result<Local> {
        let zstd_error = |e: std::io::Error| Error::Container {
            path: path.into(),
            offset: 0,
            message: format!("zstd: {e}"),
        };
        let file = std::fs::File::open(path).map_err(Error::io(path))?;
        let decoder = zstd::stream::read::Decoder::new(file).map_err(zstd_error)?;
        let mut tmp = tempfile::Builder::new()
            .prefix("qbc-inflated-")
            .tempfile()
            .map_err(Error::io(std::env::temp_dir()))?;
        let inflated = std::io::copy(
            &mut std::io::Read::take(decoder, limit + 1),
            tmp.as_file_mut(),
        )
        .map_err(zstd_error)?;
        if inflated > limit {
            return Err(Error::Container {
                path: path.into(),
                offset: 0,
                message: format!(
                    "zstd: inflates to more than {limit} bytes (at most {MAX_INFLATION} times \
                     its size, or {MIN_INFLATED_LIMIT}): not read"
                ),
            });
        }
        Ok(Local::Inflated(tmp))
    }

    fn path(&self) -> &Path {
        match self {
            Local::Plain(p) => p,
            Local::Inflated(t) => t.path(),
        }
    }

    /// An error naming this file as an error of `original`, the file the user named: the
    /// inflated copy is a temporary file gone by the time the error is read. Others (from the
    /// visitor) pass unchanged.
    fn blame(&self, original: &Path) -> impl FnOnce(Error) -> Error + '_ {
        let original = original.to_path_buf();
        move |e| match self {
            Local::Inflated(t) if e.to_string().contains(&t.path().display().to_string()) => {
                Error::Container {
                    path: original,
                    offset: 0,
                    message: e
                        .to_string()
                        .replace(&t.path().display().to_string(), "its zstd-inflated content"),
                }
            }
            _ => e,
        }
    }
}

/// How many times its size a FILE-compressed storage file may inflate to (images barely
/// compress; a zstd bomb of RLE blocks would fill the temporary folder).
const MAX_INFLATION: u64 = 64;
/// Below this an inflated file is never refused, whatever its compressed size.
const MIN_INFLATED_LIMIT: u64 = 1 << 30;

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

/// Bytes of messages a scan passes on between two [`release`]s of the log's pages.
const RELEASE_EVERY: usize = 64 << 20;

/// Drops the pages of a memory-mapped log from this process. A scan reads a log once from
/// front to back; without this every page it touched stays mapped (and counted in the
/// process's resident memory) until the map is dropped, so a 2 GB log would look like 2 GB of
/// memory. The page cache keeps them: a page read again is mapped again, from memory.
fn release(map: &memmap2::Mmap) {
    // SAFETY: the map is read-only and shared (`Mmap::map`): MADV_DONTNEED only unmaps its
    // pages, which read the same file bytes when touched again; no data can be lost, and the
    // slices the walk holds stay valid addresses. Failure only means the pages stay.
    let _ = unsafe { map.unchecked_advise(memmap2::UncheckedAdvice::DontNeed) };
}

/// Memory-maps a log file read-only.
fn map(path: &Path) -> Result<memmap2::Mmap> {
    let file = std::fs::File::open(path).map_err(Error::io(path))?;
    // SAFETY: the map is read-only, and every decoder treats its bytes as untrusted and
    // checks each index against the slice. A log changed in place while qbc reads it breaks
    // Rust's promise that the slice does not change (in practice it yields garbage bytes), and
    // one truncated meanwhile ends qbc with SIGBUS at the next page touched; README says not
    // to change logs while they are ingested (a recorder writes a new file, then renames).
    // Reading instead of mapping would copy every log through memory once more.
    unsafe { memmap2::Mmap::map(&file) }.map_err(Error::io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A zstd stream inflating past its limit is refused, naming the file, without writing
    /// more than the limit; one within it reads back whole.
    #[test]
    fn a_file_inflating_past_its_limit_is_refused() {
        let tmp = tempfile::tempdir().expect("tmp");
        let path = tmp.path().join("x_0.db3.zstd");
        std::fs::write(
            &path,
            zstd::bulk::compress(&[0u8; 10_000], 3).expect("zstd"),
        )
        .expect("write");
        let e = Local::inflated(&path, 1000).err().map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("x_0.db3.zstd") && e.contains("more than 1000")),
            "{e:?}"
        );
        let whole = Local::inflated(&path, 10_000).expect("within the limit");
        assert_eq!(std::fs::read(whole.path()).expect("read").len(), 10_000);
    }

    /// Hidden entries of a searched folder are reported, not searched (a killed `qbc sim`'s
    /// staging folder is not ingested as drives); named as an input, a hidden folder is.
    #[test]
    fn hidden_entries_are_reported_not_searched() {
        let tmp = tempfile::tempdir().expect("tmp");
        let staging = tmp.path().join(".qbc-sim-1");
        std::fs::create_dir(&staging).expect("mkdir");
        for p in [
            tmp.path().join("a.mcap"),
            tmp.path().join(".b.mcap"),
            staging.join("c.mcap"),
        ] {
            std::fs::write(p, b"not yet a log").expect("write");
        }
        let found = discover(&[tmp.path().into()]).expect("discover");
        assert_eq!(found.logs, [tmp.path().join("a.mcap")]);
        assert_eq!(found.hidden, [tmp.path().join(".b.mcap"), staging.clone()]);
        let named = discover(std::slice::from_ref(&staging)).expect("discover");
        assert_eq!(named.logs, [staging.join("c.mcap")]);
        assert!(named.hidden.is_empty());
    }

    /// A FILE-compressed log of one storage file is inflated once for all of a reader's
    /// reads: with the compressed file gone after the topics, both passes still read it whole.
    #[test]
    fn one_reader_inflates_a_single_file_log_once() {
        let tmp = tempfile::tempdir().expect("tmp");
        let mcap = tmp.path().join("drive_0.mcap");
        let mut w = crate::write::Ros2McapWriter::create(&mcap).expect("create");
        for i in 0..5 {
            w.joy("/joy", i * 20_000_000, i * 20_000_000, &[0.5, 0.1])
                .expect("joy");
        }
        w.finish().expect("finish");
        let packed = tmp.path().join("drive_0.mcap.zstd");
        let plain = std::fs::File::open(&mcap).expect("open");
        let out = std::fs::File::create(&packed).expect("create");
        zstd::stream::copy_encode(plain, out, 3).expect("compress");
        let log = LogFile {
            path: tmp.path().into(),
            parts: vec![(packed.clone(), Format::Mcap)],
            compression: Compression::File,
        };
        let mut reader = Reader::new(&log);
        assert_eq!(reader.topics().expect("topics").len(), 1);
        std::fs::remove_file(&packed).expect("rm");
        for _ in 0..2 {
            let mut seen = 0;
            reader
                .scan(&|_| true, &mut |_, _, _| {
                    seen += 1;
                    Ok(())
                })
                .expect("scan");
            assert_eq!(seen, 5);
        }
        // A new reader inflates again, and finds the file gone.
        assert!(Reader::new(&log).topics().is_err());
    }
}
