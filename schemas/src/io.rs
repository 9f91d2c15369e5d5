//! Parquet and JSON file helpers: atomic writes (temporary name, then rename) and reads.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::basic::Compression;
use parquet::file::metadata::{KeyValue, ParquetMetaData};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;

use crate::error::{Error, Result};
use crate::layout::col;

/// The temporary name a file is written under before it is renamed into place: unique to the
/// process and the call, so two writers of one path (two copies of a log converting at once)
/// never share a temporary file.
pub fn temporary(path: &Path) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".tmp-{}-{n}", std::process::id()));
    path.with_file_name(name)
}

/// A file being written under a temporary name, for writers that stream: [`TempFile::persist`]
/// renames it into place; dropped before that (an error, Ctrl-C), it removes the file, so
/// nothing half-written is left behind.
pub struct TempFile {
    tmp: PathBuf,
    armed: bool,
}

impl TempFile {
    /// Guards the temporary file `tmp` (created by the caller).
    pub fn new(tmp: PathBuf) -> TempFile {
        TempFile { tmp, armed: true }
    }

    /// The temporary name.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Renames the file to `path`; on failure the temporary file is removed.
    pub fn persist(mut self, path: &Path) -> Result<()> {
        fs::rename(&self.tmp, path).map_err(Error::io(path))?;
        self.armed = false;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Creates the parent folders of `path`.
pub fn create_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent() {
        fs::create_dir_all(parent).map_err(Error::io(parent))?;
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| fs::write(tmp, bytes).map_err(Error::io(tmp)))
}

/// Lets `write` create the file under its temporary name ([`temporary`]), then renames it to
/// `path`: for writers that want a path (safetensors), with any error type of their stage.
/// A failed `write` leaves no temporary file behind.
pub fn write_atomic_with<E: From<Error>>(
    path: &Path,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    create_parent(path)?;
    let tmp = temporary(path);
    if let Err(e) = write(&tmp) {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    fs::rename(&tmp, path).map_err(|e| E::from(Error::io(path)(e)))
}

/// Writes `value` as pretty JSON to `path` atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|source| Error::Json {
        path: path.into(),
        source,
    })?;
    write_atomic(path, &text)
}

/// Reads JSON from `path`.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read(path).map_err(Error::io(path))?;
    serde_json::from_slice(&text).map_err(|source| Error::Json {
        path: path.into(),
        source,
    })
}

/// A Parquet file being written under a temporary name; [`ParquetOut::finish`] renames it.
/// Dropped unfinished (an error midway), it removes its temporary file.
pub struct ParquetOut {
    /// `None` once closed.
    writer: Option<ArrowWriter<File>>,
    tmp: PathBuf,
    path: PathBuf,
}

impl ParquetOut {
    /// Starts `path` with `schema` and optional key-value metadata.
    pub fn create(
        path: &Path,
        schema: arrow::datatypes::SchemaRef,
        metadata: Vec<(String, String)>,
    ) -> Result<Self> {
        create_parent(path)?;
        let tmp = temporary(path);
        let file = File::create(&tmp).map_err(Error::io(&tmp))?;
        let kv: Vec<KeyValue> = metadata
            .into_iter()
            .map(|(k, v)| KeyValue::new(k, v))
            .collect();
        // One row group per episode (the readers find an episode by its row group): never
        // cut one at the writer's default of 2^20 rows.
        // PNG bytes are compressed already: Snappy would spend time on them for nothing.
        let png = ColumnPath::new(vec![col::IMAGE.into(), "bytes".into()]);
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_column_compression(png, Compression::UNCOMPRESSED)
            .set_max_row_group_row_count(None)
            .set_key_value_metadata((!kv.is_empty()).then_some(kv))
            .build();
        let writer = match ArrowWriter::try_new(file, schema, Some(props)) {
            Ok(w) => w,
            Err(e) => {
                let _ = fs::remove_file(&tmp);
                return Err(Error::parquet(&tmp)(e));
            }
        };
        Ok(ParquetOut {
            writer: Some(writer),
            tmp,
            path: path.into(),
        })
    }

    fn writer(&mut self) -> &mut ArrowWriter<File> {
        self.writer
            .as_mut()
            .expect("ParquetOut is open until finish")
    }

    /// Writes `batch` as one row group of its own.
    pub fn write_row_group(&mut self, batch: &RecordBatch) -> Result<()> {
        self.write(batch)?;
        self.end_row_group()
    }

    /// Appends `batch` to the row group being written (held in memory until it ends).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let tmp = self.tmp.clone();
        self.writer().write(batch).map_err(Error::parquet(&tmp))
    }

    /// Ends the row group being written.
    pub fn end_row_group(&mut self) -> Result<()> {
        let tmp = self.tmp.clone();
        self.writer().flush().map_err(Error::parquet(&tmp))
    }

    /// Bytes written so far (for rollover).
    pub fn bytes_written(&self) -> usize {
        self.writer
            .as_ref()
            .map_or(0, |w| w.bytes_written() + w.in_progress_size())
    }

    /// Closes the file and renames it into place, with key-value metadata known only now.
    pub fn finish_with(mut self, metadata: Vec<(String, String)>) -> Result<()> {
        let mut writer = self.writer.take().expect("ParquetOut is open until finish");
        for (k, v) in metadata {
            writer.append_key_value_metadata(KeyValue::new(k, v));
        }
        if let Err(e) = writer.close() {
            let _ = fs::remove_file(&self.tmp);
            return Err(Error::parquet(&self.tmp)(e));
        }
        fs::rename(&self.tmp, &self.path).map_err(|e| {
            let _ = fs::remove_file(&self.tmp);
            Error::io(&self.path)(e)
        })
    }

    /// Closes the file and renames it into place.
    pub fn finish(self) -> Result<()> {
        self.finish_with(Vec::new())
    }
}

impl Drop for ParquetOut {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `batches` to `path` atomically, one row group each.
pub fn write_parquet(path: &Path, batches: &[RecordBatch]) -> Result<()> {
    let Some(first) = batches.first() else {
        return Err(Error::layout(path, "nothing to write"));
    };
    let mut out = ParquetOut::create(path, first.schema(), Vec::new())?;
    for b in batches {
        out.write_row_group(b)?;
    }
    out.finish()
}

/// Checks that every column chunk the footer of `path` describes lies inside the file: the
/// `parquet` crate asserts on a negative offset or length (a panic, found by the `dataset`
/// fuzz target) and trusts the rest, so a damaged footer is refused here first.
fn check_chunks(path: &Path, md: &ParquetMetaData, file_len: u64) -> Result<()> {
    for (g, group) in md.row_groups().iter().enumerate() {
        for (c, col) in group.columns().iter().enumerate() {
            let start = col
                .dictionary_page_offset()
                .unwrap_or(col.data_page_offset());
            let len = col.compressed_size();
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(len).ok())
                .and_then(|(s, l)| s.checked_add(l))
                .is_some_and(|end| end <= file_len);
            if !inside {
                return Err(Error::layout(
                    path,
                    format!(
                        "row group {g} column {c} claims bytes {start}+{len} of a {file_len}-byte file"
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The footer of the Parquet file `path` (open as `file`) with its Arrow schema: the one the
/// writer embedded (`ARROW:schema`, which keeps types Parquet cannot say, such as fixed-size
/// lists) once it is known to decode.
///
/// arrow-ipc 58 panics on some malformed embedded schemas instead of returning an error
/// (apache/arrow-rs#10437, fixed in a later arrow than the one rerun 0.36 builds with), so a
/// damaged footer would end the process: the footer is parsed without it first, then the
/// embedded schema is decoded where its panic is caught and turned into an error naming the
/// file, and only a schema that decoded there is decoded again by the reader (the same bytes,
/// the same result).
fn footer(path: &Path, file: &File) -> Result<ArrowReaderMetadata> {
    let plain = ArrowReaderOptions::new().with_skip_arrow_metadata(true);
    let bare = ArrowReaderMetadata::load(file, plain).map_err(Error::parquet(path))?;
    let metadata = bare.metadata().clone();
    let fm = metadata.file_metadata();
    let embeds = (fm.key_value_metadata().into_iter().flatten())
        .any(|kv| kv.key == parquet::arrow::ARROW_SCHEMA_META_KEY);
    if embeds {
        let decoded = quiet_catch_unwind(|| {
            parquet::arrow::parquet_to_arrow_schema(fm.schema_descr(), fm.key_value_metadata())
        });
        match decoded {
            Some(Ok(_)) => {}
            Some(Err(e)) => return Err(Error::parquet(path)(e)),
            None => {
                return Err(Error::layout(
                    path,
                    "its embedded Arrow schema (ARROW:schema) is damaged",
                ));
            }
        }
    }
    ArrowReaderMetadata::try_new(metadata, ArrowReaderOptions::new()).map_err(Error::parquet(path))
}

/// `f()`, or `None` if it panicked, without the panic's message on stderr (the caller turns
/// it into an error). The panic hook is process-wide: while `f` runs, a panic on another
/// thread (a rayon worker, a loader) still reaches the hook that was there, and a lock keeps
/// two such calls from restoring each other's hook.
fn quiet_catch_unwind<T>(f: impl FnOnce() -> T) -> Option<T> {
    type Hook = Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Sync + Send + 'static>;
    static HOOK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = HOOK.lock().unwrap_or_else(|p| p.into_inner());
    let previous: std::sync::Arc<Hook> = std::sync::Arc::new(std::panic::take_hook());
    let forward = std::sync::Arc::clone(&previous);
    let quiet = std::thread::current().id();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().id() != quiet {
            forward(info)
        }
    }));
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok();
    // Taking the hook waits for any panic still running it, so the copy it held is dropped.
    drop(std::panic::take_hook());
    std::panic::set_hook(match std::sync::Arc::try_unwrap(previous) {
        Ok(hook) => hook,
        Err(shared) => Box::new(move |info| shared(info)),
    });
    out
}

/// Reads the whole of `path` (or only `row_groups`) as batches.
pub fn read_parquet(path: &Path, row_groups: Option<Vec<usize>>) -> Result<Vec<RecordBatch>> {
    let file = File::open(path).map_err(Error::io(path))?;
    let file_len = file.metadata().map_err(Error::io(path))?.len();
    let metadata = footer(path, &file)?;
    let mut builder = ParquetRecordBatchReaderBuilder::new_with_metadata(file, metadata);
    check_chunks(path, builder.metadata(), file_len)?;
    if let Some(groups) = row_groups {
        let n = builder.metadata().num_row_groups();
        if let Some(bad) = groups.iter().find(|g| **g >= n) {
            return Err(Error::layout(
                path,
                format!("row group {bad} of {n} requested"),
            ));
        }
        builder = builder.with_row_groups(groups);
    }
    let reader = builder
        .with_batch_size(1 << 16)
        .build()
        .map_err(Error::parquet(path))?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(Error::Arrow)?;
    Ok(batches)
}

/// A Parquet file read one row group at a time, its footer parsed once.
pub struct RowGroups {
    file: File,
    path: PathBuf,
    metadata: ArrowReaderMetadata,
}

impl RowGroups {
    /// Opens `path` and reads its footer.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(Error::io(path))?;
        let file_len = file.metadata().map_err(Error::io(path))?.len();
        let metadata = footer(path, &file)?;
        check_chunks(path, metadata.metadata(), file_len)?;
        Ok(RowGroups {
            file,
            path: path.into(),
            metadata,
        })
    }

    /// Row count and row-group count, from the footer.
    pub fn shape(&self) -> (u64, usize) {
        let md = self.metadata.metadata();
        (
            md.file_metadata().num_rows().max(0) as u64,
            md.num_row_groups(),
        )
    }

    /// The rows of row group `group`.
    pub fn read(&self, group: usize) -> Result<Vec<RecordBatch>> {
        let n = self.shape().1;
        if group >= n {
            return Err(Error::layout(
                &self.path,
                format!("row group {group} of {n} requested"),
            ));
        }
        let file = self.file.try_clone().map_err(Error::io(&self.path))?;
        ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.metadata.clone())
            .with_row_groups(vec![group])
            .with_batch_size(1 << 16)
            .build()
            .map_err(Error::parquet(&self.path))?
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(Error::Arrow)
    }
}

/// The value of key-value metadata `key` of a Parquet file, from its footer only.
pub fn parquet_key_value(path: &Path, key: &str) -> Result<Option<String>> {
    let file = File::open(path).map_err(Error::io(path))?;
    let footer = footer(path, &file)?;
    let kv = footer.metadata().file_metadata().key_value_metadata();
    Ok(kv.and_then(|kv| {
        kv.iter()
            .find(|k| k.key == key)
            .and_then(|k| k.value.clone())
    }))
}

/// Row count and row-group count of a Parquet file, from its footer only.
pub fn parquet_shape(path: &Path) -> Result<(u64, usize)> {
    let file = File::open(path).map_err(Error::io(path))?;
    let footer = footer(path, &file)?;
    let md = footer.metadata();
    Ok((
        md.file_metadata().num_rows().max(0) as u64,
        md.num_row_groups(),
    ))
}

/// Where [`replace_dir`]'s fallback parks the old tree for a moment.
pub fn displaced(root: &Path) -> PathBuf {
    let mut name = root
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".qbc-old");
    root.with_file_name(name)
}

/// Puts the complete tree at `new_root` in the place of the one at `root` (a dataset, a score
/// folder), so a reader sees the old or the new one, never a mixture. Both are exchanged in
/// one `renameat2(RENAME_EXCHANGE)`, so a process killed at any moment leaves a complete tree
/// at `root`; where the file system cannot exchange, the old one is moved aside first and
/// [`recover_replaced`] puts it back if the process dies before the new one is in.
pub fn replace_dir(new_root: &Path, root: &Path) -> Result<()> {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    if root.exists() {
        match renameat_with(CWD, new_root, CWD, root, RenameFlags::EXCHANGE) {
            Ok(()) => {
                // `new_root` now holds the old tree.
                return fs::remove_dir_all(new_root).map_err(Error::io(new_root));
            }
            Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS => {}
            Err(e) => return Err(Error::io(root)(e.into())),
        }
    }
    let old = displaced(root);
    if root.exists() {
        if old.exists() {
            fs::remove_dir_all(&old).map_err(Error::io(&old))?;
        }
        fs::rename(root, &old).map_err(Error::io(root))?;
    }
    fs::rename(new_root, root).map_err(Error::io(root))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(Error::io(&old))?;
    }
    Ok(())
}

/// Undoes a fallback [`replace_dir`] killed between its two renames: the old tree, recognised
/// by its `marker` file, is moved back to `root` (the new one is made again by the next run).
pub fn recover_replaced(root: &Path, marker: &str) -> Result<()> {
    let old = displaced(root);
    if !root.exists() && old.join(marker).exists() {
        fs::rename(&old, root).map_err(Error::io(&old))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A quiet call hides its own panic only: one on another thread meanwhile still reaches
    /// the hook that was installed, and that hook is back afterwards.
    #[test]
    fn a_quiet_call_silences_only_its_own_thread() {
        static HEARD: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
        let heard = || HEARD.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let before = std::panic::take_hook();
        std::panic::set_hook(Box::new(|info| {
            if let Some(m) = info.payload().downcast_ref::<&str>() {
                HEARD
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push(m.to_string());
            }
        }));
        let out: Option<()> = quiet_catch_unwind(|| {
            let other = std::thread::spawn(|| panic!("another thread's panic")).join();
            assert!(other.is_err());
            panic!("the quiet call's panic")
        });
        let during = heard();
        let after = std::thread::spawn(|| panic!("a later panic")).join();
        std::panic::set_hook(before);
        assert!(out.is_none() && after.is_err());
        assert!(
            during.iter().any(|m| m == "another thread's panic"),
            "{during:?}"
        );
        assert!(
            !during.iter().any(|m| m == "the quiet call's panic"),
            "{during:?}"
        );
        assert!(
            heard().iter().any(|m| m == "a later panic"),
            "{:?}",
            heard()
        );
    }
}
