//! ROS 2 MCAP: indexed reading through the summary, a linear scan when the summary is missing
//! (a recorder that crashed), and per-chunk recovery: a chunk that fails its CRC or does not
//! decompress is reported and skipped, every other chunk is kept.
//!
//! Record parsing is the `mcap` crate's; the framing walk and chunk decompression are done here
//! so that every length is checked against the bytes present (`mcap`'s chunk reader sizes its
//! buffers from the chunk header) and so that the offset of a bad record can be reported.

use std::borrow::Cow;
use std::collections::HashMap;

use mcap::records::{ChunkHeader, Record, op};

use crate::container::{MCAP_MAGIC as MAGIC, Scan, Topic, Visit, inflate};
use crate::error::{Fault, FaultKind, Result};
use crate::msg::Wire;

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

/// A field of a record body, for [`claims_fit`].
#[derive(Clone, Copy)]
enum Field {
    /// So many bytes of fixed-size fields.
    Fixed(usize),
    /// A `u32`-length-prefixed string or byte array.
    Str,
    /// A `u32`-byte-length-prefixed run of entries of this many bytes (a map of `u16` to
    /// `u64` has 10-byte entries; the crate reads whole entries, so the length must be a
    /// multiple or it reads past the map).
    Entries(usize),
    /// A `u32`-byte-length-prefixed map of string to string.
    StrMap,
}

/// Whether every length prefix in the body of a record with opcode `op` fits in the bytes
/// present. The `mcap` crate reserves a string's or map's claimed length before it reads it
/// (cargo-fuzz found records of a few hundred bytes making it ask for 4 GiB), so a record whose claims do not
/// fit never reaches it. Records without such fields pass.
fn claims_fit(op: u8, body: &[u8]) -> bool {
    use Field::{Entries, Fixed, Str, StrMap};
    const INT_MAP: Field = Entries(10);
    let layout: &[Field] = match op {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[Fixed(2), Str, Str, Str],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::CHUNK => &[Fixed(28), Str],
        op::MESSAGE_INDEX => &[Fixed(2), Entries(16)],
        op::CHUNK_INDEX => &[Fixed(32), INT_MAP, Fixed(8), Str],
        op::ATTACHMENT => &[Fixed(16), Str, Str],
        op::ATTACHMENT_INDEX => &[Fixed(40), Str, Str],
        op::STATISTICS => &[Fixed(42), INT_MAP],
        op::METADATA => &[Str, StrMap],
        op::METADATA_INDEX => &[Fixed(16), Str],
        _ => &[],
    };
    /// The `u32` length at the front of `rest` and what follows it, if it fits.
    fn prefixed(rest: &[u8]) -> Option<(&[u8], &[u8])> {
        let len = u32::from_le_bytes(rest.get(..4)?.try_into().ok()?) as usize;
        let rest = &rest[4..];
        (len <= rest.len()).then(|| rest.split_at(len))
    }
    let mut rest = body;
    for field in layout {
        rest = match field {
            Fixed(n) => match rest.get(*n..) {
                Some(r) => r,
                None => return false,
            },
            Str => match prefixed(rest) {
                Some((_, r)) => r,
                None => return false,
            },
            Entries(size) => match prefixed(rest) {
                Some((entries, r)) if entries.len() % size == 0 => r,
                _ => return false,
            },
            StrMap => {
                let Some((mut map, r)) = prefixed(rest) else {
                    return false;
                };
                while !map.is_empty() {
                    match prefixed(map).and_then(|(_, m)| prefixed(m)) {
                        Some((_, m)) => map = m,
                        None => return false,
                    }
                }
                r
            }
        };
    }
    true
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
    let (want, present) = (header.uncompressed_size, data.len());
    let out: Cow<'a, [u8]> = match header.compression.as_str() {
        "" if present as u64 == want => Cow::Borrowed(data),
        "" => {
            return Err(format!(
                "uncompressed chunk holds {present} bytes, header says {want}"
            ));
        }
        "zstd" => Cow::Owned(inflate(
            &mut zstd::stream::read::Decoder::with_buffer(data).map_err(|e| e.to_string())?,
            want,
            present,
        )?),
        "lz4" => Cow::Owned(inflate(
            &mut lz4::Decoder::new(data).map_err(|e| e.to_string())?,
            want,
            present,
        )?),
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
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
    /// Handles one top-level record, or one inside the chunk at `chunk` (its file offset).
    /// Chunk failures become faults.
    fn record(&mut self, f: &Framed<'_>, chunk: Option<u64>) -> Result<()> {
        let offset = chunk.unwrap_or(0) + f.offset;
        // Only these records carry what ingest reads; the rest are never parsed.
        if ![op::SCHEMA, op::CHANNEL, op::MESSAGE, op::CHUNK].contains(&f.op) {
            return Ok(());
        }
        if !claims_fit(f.op, f.body) {
            self.scan.faults.push(
                Fault::new(
                    FaultKind::BadRecord,
                    format!("record 0x{:02x}: a length runs past its end", f.op),
                )
                .at(offset),
            );
            return Ok(());
        }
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
            // The spec allows only schemas, channels and messages inside a chunk; refusing a
            // nested chunk keeps the walk flat, so no file can make it recurse.
            Record::Chunk { .. } if chunk.is_some() => {
                self.scan.faults.push(
                    Fault::new(FaultKind::BadChunk, "chunk inside a chunk skipped").at(offset),
                );
                Ok(())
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
                Ok(f) => self.record(&f, Some(offset))?,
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

/// The summary, if the file has one with chunk indexes that reads on its own. Its records'
/// kinds and length prefixes are checked first ([`claims_fit`]); a summary that fails is not
/// used (the linear walk reads the file instead).
fn summary(data: &[u8]) -> Option<mcap::Summary> {
    // The footer: opcode, length, summary_start u64, summary_offset_start u64, crc u32; magic.
    let footer = data.len().checked_sub(MAGIC.len() + 29)?;
    let start = usize::try_from(u64::from_le_bytes(
        data.get(footer + 9..footer + 17)?.try_into().ok()?,
    ))
    .ok()?;
    // Only the summary's own record kinds (a chunk there would be read as one, records and
    // all), each with its claims inside the record.
    const SUMMARY: [u8; 7] = [
        op::SCHEMA,
        op::CHANNEL,
        op::CHUNK_INDEX,
        op::ATTACHMENT_INDEX,
        op::METADATA_INDEX,
        op::STATISTICS,
        op::SUMMARY_OFFSET,
    ];
    if start != 0 {
        for f in frames(data.get(..footer)?, start) {
            match f {
                Ok(f) if SUMMARY.contains(&f.op) && claims_fit(f.op, f.body) => {}
                _ => return None,
            }
        }
    }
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
                Some(f) => w.record(&f, None)?,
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
    // No usable summary: a valid file may have none (the spec makes it optional) or one that
    // refers back to the data section (channels repeated without their schemas), and a file
    // cut short has none. The linear walk reads all of them; only a walk that finds no footer
    // is a fault (truncation), so a valid file gets no warning.
    for f in frames(data, MAGIC.len()) {
        match f {
            Ok(f) if f.op == op::FOOTER => return Ok(()),
            Ok(f) => w.record(&f, None)?,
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

/// The topics of an MCAP file's bytes from its summary; `None` without a usable one (then a
/// [`scan`] finds them).
pub fn indexed_topics(data: &[u8]) -> Option<Vec<Topic>> {
    summary(data).map(|s| Channels::from_summary(&s).all())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::write::Ros2McapWriter;

    /// Mutation fuzzing on stable Rust: random byte flips and cuts of a real MCAP must give a
    /// result or an error, never a panic or an unbounded allocation.
    #[test]
    fn mutated_mcaps_never_panic() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("x.mcap");
        let mut w = Ros2McapWriter::create(&path).expect("create");
        for k in 0..100i64 {
            let t = k * 20_000_000;
            w.joy("/joy", t, t, &[0.1, 0.5]).expect("joy");
            if k % 5 == 0 {
                w.rgb8_image("/image", t, t, 8, 6, &[k as u8; 8 * 6 * 3])
                    .expect("image");
            }
        }
        w.finish().expect("finish");
        let good = std::fs::read(&path).expect("read");
        for b in crate::testutil::mutants(&good, 200, MAGIC.len(), 0x2545_f491_4f6c_dd1d) {
            let mut s = Scan::default();
            let _ = scan(&b, &mut s, &|_| true, &mut |_, _, _| Ok(()));
            let _ = indexed_topics(&b);
        }
    }

    /// 60 000 uncompressed chunks, each holding the next: the file that once overflowed the
    /// stack. Each level is a chunk header whose records are the next level (built outside
    /// in, so the 2.9 MB file is written once).
    fn nested_chunks(depth: usize) -> Vec<u8> {
        const HEADER: u64 = 8 + 8 + 8 + 4 + 4 + 8;
        let mut out = MAGIC.to_vec();
        for level in 0..depth {
            let inner = (depth - level - 1) as u64 * (9 + HEADER);
            out.push(op::CHUNK);
            out.extend((HEADER + inner).to_le_bytes());
            out.extend([0u8; 16]); // message start and end time
            out.extend(inner.to_le_bytes()); // uncompressed size
            out.extend([0u8; 8]); // no CRC, empty compression string
            out.extend(inner.to_le_bytes());
        }
        out
    }

    #[test]
    fn a_chunk_inside_a_chunk_is_skipped_without_recursing() {
        let data = nested_chunks(60_000);
        assert_eq!(data.len(), 8 + 60_000 * 49);
        let mut s = Scan::default();
        scan(&data, &mut s, &|_| true, &mut |_, _, _| Ok(())).expect("scan");
        let nested: Vec<_> = s
            .faults
            .iter()
            .filter(|f| f.message.contains("chunk inside a chunk"))
            .collect();
        assert_eq!(nested.len(), 1, "{:?}", s.faults);
        assert_eq!(nested[0].kind, FaultKind::BadChunk);
        assert_eq!(
            nested[0].offset,
            Some(8),
            "reported at the chunk holding it"
        );
    }

    /// Inputs cargo-fuzz found (`fuzz/artifacts`): a schema or string that claims 4 GiB made
    /// the `mcap` crate ask for 4 GiB. They now read with a fault and no such allocation.
    #[test]
    fn fuzz_findings_claim_no_memory_they_do_not_hold() {
        for input in [
            &include_bytes!("../testdata/fuzz/mcap-oom-903fc72c.mcap")[..],
            &include_bytes!("../testdata/fuzz/db3-oom-b790d04f.mcap")[..],
            &include_bytes!("../testdata/fuzz/mcap-oom-a879db2e.mcap")[..],
            &include_bytes!("../testdata/fuzz/mcap-oom-2f4ebb37.mcap")[..],
        ] {
            let mut s = Scan::default();
            scan(input, &mut s, &|_| true, &mut |_, _, _| Ok(())).expect("scan");
            let _ = indexed_topics(input);
        }
        let mut schema = 1u16.to_le_bytes().to_vec();
        schema.extend(u32::MAX.to_le_bytes());
        schema.extend(b"abc");
        assert!(!claims_fit(op::SCHEMA, &schema));
        let mut channel = vec![1, 0, 1, 0];
        for s in [&b"/t"[..], b"cdr"] {
            channel.extend((s.len() as u32).to_le_bytes());
            channel.extend(s);
        }
        let map = [&4u32.to_le_bytes()[..], &u32::MAX.to_le_bytes()].concat();
        assert!(!claims_fit(
            op::CHANNEL,
            &[&channel[..], &(map.len() as u32).to_le_bytes(), &map].concat()
        ));
        let ok_map = [&1u32.to_le_bytes()[..], b"k", &1u32.to_le_bytes(), b"v"].concat();
        assert!(claims_fit(
            op::CHANNEL,
            &[&channel[..], &(ok_map.len() as u32).to_le_bytes(), &ok_map].concat()
        ));
    }

    #[test]
    fn a_chunk_claiming_more_than_the_limit_is_refused_before_decoding() {
        let header = ChunkHeader {
            message_start_time: 0,
            message_end_time: 0,
            uncompressed_size: crate::container::MAX_CHUNK + 1,
            uncompressed_crc: 0,
            compression: "zstd".into(),
            compressed_size: 4,
        };
        let e = decompress(&header, &[0; 4]).expect_err("over the limit");
        assert!(e.contains("limit"), "{e}");
    }
}
