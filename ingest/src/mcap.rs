//! ROS 2 MCAP: indexed reading through the summary, a linear scan when the summary is missing
//! (a recorder that crashed), and per-chunk recovery: a chunk that fails its CRC or does not
//! decompress is reported and skipped, every other chunk is kept.
//!
//! Record parsing is the `mcap` crate's; the framing walk and chunk decompression are done here
//! so that every length is checked against the bytes present (`mcap`'s chunk reader sizes its
//! buffers from the chunk header) and so that the offset of a bad record can be reported.

use std::borrow::Cow;
use std::collections::HashMap;
use std::io::Read;

use mcap::records::{ChunkHeader, Record, op};

use crate::container::{MCAP_MAGIC as MAGIC, Scan, Topic, Visit};
use crate::error::{Fault, FaultKind, Result};
use crate::msg::Wire;

/// Largest decompressed chunk accepted (the claimed size is otherwise untrusted).
const MAX_CHUNK: u64 = 1 << 32;

/// One framed record: opcode, body and the offset of its opcode byte.
struct Framed<'a> {
    op: u8,
    body: &'a [u8],
    offset: u64,
}

/// Walks `[opcode u8][length u64][body]` records from `pos`; stops at the first record that
/// does not fit in the bytes present and returns it as `Err((offset, claimed, present))`.
fn frames(
    data: &[u8],
    mut pos: usize,
) -> impl Iterator<Item = std::result::Result<Framed<'_>, (u64, u64, u64)>> {
    std::iter::from_fn(move || {
        if pos >= data.len() {
            return None;
        }
        let start = pos;
        let Some(head) = data.get(pos..pos + 9) else {
            pos = data.len();
            return Some(Err((start as u64, 9, (data.len() - start) as u64)));
        };
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(len_bytes);
        let present = (data.len() - start - 9) as u64;
        if len > present {
            pos = data.len();
            return Some(Err((start as u64, len, present)));
        }
        pos = start + 9 + len as usize;
        Some(Ok(Framed {
            op: head[0],
            body: &data[start + 9..pos],
            offset: start as u64,
        }))
    })
}

#[derive(Default)]
struct Channels {
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, (u16, String, String)>,
    topics: HashMap<u16, Topic>,
}

impl Channels {
    fn from_summary(summary: &mcap::Summary) -> Channels {
        let mut ch = Channels::default();
        for s in summary.schemas.values() {
            ch.schemas.insert(s.id, s.name.clone());
        }
        for c in summary.channels.values() {
            let schema = c.schema.as_ref().map_or(0, |s| s.id);
            ch.channels
                .insert(c.id, (schema, c.topic.clone(), c.message_encoding.clone()));
        }
        ch
    }

    /// Every declared channel's topic.
    fn all(&mut self) -> Vec<Topic> {
        let mut ids: Vec<u16> = self.channels.keys().copied().collect();
        ids.sort();
        ids.into_iter()
            .filter_map(|id| self.topic(id).cloned())
            .collect()
    }

    fn topic(&mut self, id: u16) -> Option<&Topic> {
        if !self.topics.contains_key(&id) {
            let (schema_id, name, encoding) = self.channels.get(&id)?;
            let msg_type = self.schemas.get(schema_id).cloned().unwrap_or_default();
            let wire = match encoding.as_str() {
                "cdr" => Some(Wire::Cdr),
                "ros1" => Some(Wire::Ros1),
                _ => None,
            };
            self.topics.insert(
                id,
                Topic {
                    name: name.clone(),
                    msg_type,
                    wire,
                },
            );
        }
        self.topics.get(&id)
    }

    /// Takes in a schema or channel record; returns whether it was one.
    fn learn(&mut self, record: &Record<'_>) -> bool {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                self.channels.insert(
                    c.id,
                    (c.schema_id, c.topic.clone(), c.message_encoding.clone()),
                );
                self.topics.remove(&c.id);
            }
            _ => return false,
        }
        true
    }
}

/// Decompresses a chunk's records, bounded by its declared size and checked against its CRC.
fn decompress<'a>(
    header: &ChunkHeader,
    data: &'a [u8],
) -> std::result::Result<Cow<'a, [u8]>, String> {
    if header.uncompressed_size > MAX_CHUNK {
        return Err(format!(
            "chunk claims {} decompressed bytes (limit {MAX_CHUNK})",
            header.uncompressed_size
        ));
    }
    let want = header.uncompressed_size;
    let read_bounded = |mut r: Box<dyn Read + 'a>| -> std::result::Result<Vec<u8>, String> {
        // Grows with the bytes actually produced, never by the claimed size alone.
        let mut out = Vec::with_capacity(want.min(64 << 20) as usize);
        r.by_ref()
            .take(want + 1)
            .read_to_end(&mut out)
            .map_err(|e| format!("{} decompression failed: {e}", header.compression))?;
        Ok(out)
    };
    let out: Cow<'a, [u8]> = match header.compression.as_str() {
        "" => Cow::Borrowed(data),
        "zstd" => Cow::Owned(read_bounded(Box::new(
            zstd::stream::read::Decoder::with_buffer(data).map_err(|e| e.to_string())?,
        ))?),
        "lz4" => Cow::Owned(read_bounded(Box::new(
            lz4::Decoder::new(data).map_err(|e| e.to_string())?,
        ))?),
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    if out.len() as u64 != want {
        return Err(format!(
            "chunk decompressed to {} bytes, header says {want}",
            out.len()
        ));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "chunk CRC mismatch (stored {:08x}, computed {crc:08x})",
                header.uncompressed_crc
            ));
        }
    }
    Ok(out)
}

struct Walker<'s, 'v, 'w> {
    scan: &'s mut Scan,
    wanted: &'w dyn Fn(&Topic) -> bool,
    visit: &'s mut Visit<'v>,
    channels: Channels,
}

impl Walker<'_, '_, '_> {
    /// Handles one top-level or in-chunk record. Chunk failures become faults.
    fn record(&mut self, f: &Framed<'_>, base: u64) -> Result<()> {
        let offset = base + f.offset;
        let record = match mcap::parse_record(f.op, f.body) {
            Ok(r) => r,
            Err(e) => {
                self.scan.faults.push(
                    Fault::new(FaultKind::BadRecord, format!("record 0x{:02x}: {e}", f.op))
                        .at(offset),
                );
                return Ok(());
            }
        };
        if self.channels.learn(&record) {
            return Ok(());
        }
        match record {
            Record::Message { header, data } => {
                let Some(topic) = self.channels.topic(header.channel_id).cloned() else {
                    let fault = Fault::new(
                        FaultKind::UnknownChannel,
                        format!("message on undeclared channel {}", header.channel_id),
                    );
                    self.scan.faults.push(fault.at(offset).lost(1));
                    return Ok(());
                };
                let t = i64::try_from(header.log_time).unwrap_or(i64::MAX);
                self.scan.message(&topic, t, &data, self.wanted, self.visit)
            }
            Record::Chunk { header, data } => match decompress(&header, &data) {
                Ok(inner) => self.chunk(&inner, offset),
                Err(message) => {
                    let span = format!(
                        "log time {}..{}",
                        header.message_start_time, header.message_end_time
                    );
                    self.scan.faults.push(
                        Fault::new(
                            FaultKind::BadChunk,
                            format!("chunk skipped ({span}): {message}"),
                        )
                        .at(offset),
                    );
                    Ok(())
                }
            },
            _ => Ok(()),
        }
    }

    fn chunk(&mut self, inner: &[u8], offset: u64) -> Result<()> {
        for f in frames(inner, 0) {
            match f {
                Ok(f) => self.record(&f, offset)?,
                Err((at, claimed, present)) => {
                    let m = format!(
                        "record inside chunk at +{at} claims {claimed} bytes, {present} present; rest of chunk skipped"
                    );
                    self.scan
                        .faults
                        .push(Fault::new(FaultKind::BadChunk, m).at(offset));
                    break;
                }
            }
        }
        Ok(())
    }
}

/// The summary, if the file has a readable one with chunk indexes.
fn summary(data: &[u8]) -> Option<mcap::Summary> {
    mcap::Summary::read(data)
        .ok()
        .flatten()
        .filter(|s| !s.chunk_indexes.is_empty())
}

/// Reads the bytes of an MCAP file (from its magic on), indexed if it can, linearly if it
/// must.
pub fn scan(
    data: &[u8],
    scan: &mut Scan,
    wanted: &dyn Fn(&Topic) -> bool,
    visit: &mut Visit<'_>,
) -> Result<()> {
    let mut w = Walker {
        scan,
        wanted,
        visit,
        channels: Channels::default(),
    };
    if let Some(summary) = summary(data) {
        w.channels = Channels::from_summary(&summary);
        for t in w.channels.all() {
            w.scan.declare(&t);
        }
        let mut chunks = summary.chunk_indexes.clone();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        for index in &chunks {
            let framed = usize::try_from(index.chunk_start_offset)
                .ok()
                .and_then(|start| frames(data, start).next())
                .and_then(|f| f.ok())
                .filter(|f| f.op == op::CHUNK && f.offset == index.chunk_start_offset);
            match framed {
                Some(f) => w.record(&f, 0)?,
                None => {
                    let m = format!(
                        "chunk index points at offset {} where no chunk is",
                        index.chunk_start_offset
                    );
                    w.scan
                        .faults
                        .push(Fault::new(FaultKind::BadChunk, m).at(index.chunk_start_offset));
                }
            }
        }
        // Messages written outside chunks are only found by a linear walk; indexed files have none.
        return Ok(());
    }
    w.scan.faults.push(Fault::new(
        FaultKind::NoSummary,
        "no readable summary (recording cut short?); scanning linearly",
    ));
    for f in frames(data, MAGIC.len()) {
        match f {
            Ok(f) if f.op == op::FOOTER => return Ok(()),
            Ok(f) => w.record(&f, 0)?,
            Err((at, claimed, present)) => {
                let recovered: u64 = w.scan.topics.values().map(|(_, c)| c.count).sum();
                let m = format!(
                    "truncated: record at offset {at} claims {claimed} bytes, {present} present; {recovered} messages recovered before it"
                );
                w.scan
                    .faults
                    .push(Fault::new(FaultKind::Truncated, m).at(at));
                return Ok(());
            }
        }
    }
    let recovered: u64 = w.scan.topics.values().map(|(_, c)| c.count).sum();
    let m = format!(
        "truncated: no footer after {} bytes; {recovered} messages recovered",
        data.len()
    );
    w.scan
        .faults
        .push(Fault::new(FaultKind::Truncated, m).at(data.len() as u64));
    Ok(())
}

/// The topics of an MCAP file's bytes: from the summary, or by a linear scan.
pub fn topics(data: &[u8]) -> Result<Vec<Topic>> {
    if let Some(s) = summary(data) {
        return Ok(Channels::from_summary(&s).all());
    }
    let mut s = Scan::default();
    scan(data, &mut s, &|_| false, &mut |_, _, _| Ok(()))?;
    Ok(s.topics.into_values().map(|(t, _)| t).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example::{Drive, write_example};

    /// Mutation fuzzing on stable Rust: random byte flips and cuts of a real MCAP must give a
    /// result or an error, never a panic or an unbounded allocation.
    #[test]
    fn mutated_mcaps_never_panic() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("x.mcap");
        write_example(&path, &[Drive::Clean]).expect("example");
        let good = std::fs::read(&path).expect("read");
        for b in crate::testutil::mutants(&good, 200, MAGIC.len(), 0x2545_f491_4f6c_dd1d) {
            let mut s = Scan::default();
            let _ = scan(&b, &mut s, &|_| true, &mut |_, _, _| Ok(()));
            let _ = topics(&b);
        }
    }
}
