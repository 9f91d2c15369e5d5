//! Parquet and JSON file helpers: atomic writes (temporary name, then rename) and reads.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::error::{Error, Result};

/// The temporary name a file is written under before it is renamed into place.
pub fn temporary(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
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
pub struct ParquetOut {
    writer: ArrowWriter<File>,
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
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata((!kv.is_empty()).then_some(kv))
            .build();
        let writer =
            ArrowWriter::try_new(file, schema, Some(props)).map_err(Error::parquet(&tmp))?;
        Ok(ParquetOut {
            writer,
            tmp,
            path: path.into(),
        })
    }

    /// Writes `batch` as one row group of its own.
    pub fn write_row_group(&mut self, batch: &RecordBatch) -> Result<()> {
        self.writer
            .write(batch)
            .map_err(Error::parquet(&self.tmp))?;
        self.writer.flush().map_err(Error::parquet(&self.tmp))
    }

    /// Bytes written so far (for rollover).
    pub fn bytes_written(&self) -> usize {
        self.writer.bytes_written() + self.writer.in_progress_size()
    }

    /// Closes the file and renames it into place.
    pub fn finish(self) -> Result<()> {
        self.writer.close().map_err(Error::parquet(&self.tmp))?;
        fs::rename(&self.tmp, &self.path).map_err(Error::io(&self.path))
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

/// Reads the whole of `path` (or only `row_groups`) as batches.
pub fn read_parquet(path: &Path, row_groups: Option<Vec<usize>>) -> Result<Vec<RecordBatch>> {
    let file = File::open(path).map_err(Error::io(path))?;
    let mut builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(Error::parquet(path))?;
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

/// The value of key-value metadata `key` of a Parquet file, from its footer only.
pub fn parquet_key_value(path: &Path, key: &str) -> Result<Option<String>> {
    let file = File::open(path).map_err(Error::io(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(Error::parquet(path))?;
    let kv = builder.metadata().file_metadata().key_value_metadata();
    Ok(kv.and_then(|kv| {
        kv.iter()
            .find(|k| k.key == key)
            .and_then(|k| k.value.clone())
    }))
}

/// Row count and row-group count of a Parquet file, from its footer only.
pub fn parquet_shape(path: &Path) -> Result<(u64, usize)> {
    let file = File::open(path).map_err(Error::io(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(Error::parquet(path))?;
    let md = builder.metadata();
    Ok((
        md.file_metadata().num_rows().max(0) as u64,
        md.num_row_groups(),
    ))
}
