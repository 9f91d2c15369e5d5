//! ROS 1 bag v2.0: records walked linearly (so a bag whose index was never written still
//! reads), chunks decompressed from none, bz2 or lz4 (the LZ4 *frame* format `roslz4` writes).
//!
//! Written by hand rather than with the `rosbag` crate: that crate slices the file by the
//! header's `index_pos` and preallocates chunks by their claimed size, which panics or
//! over-allocates on the truncated bags a crashed recorder leaves; the record format is small.

use std::collections::HashMap;

use crate::container::{BAG_MAGIC as MAGIC, Scan, Topic, Visit, inflate};
use crate::error::{Fault, FaultKind, Result};
use crate::msg::Wire;

const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;

/// One record: its header fields and data.
struct BagRecord<'a> {
    header: &'a [u8],
    data: &'a [u8],
    offset: u64,
}

impl<'a> BagRecord<'a> {
    /// The value of header field `name`.
    fn field(&self, name: &str) -> Option<&'a [u8]> {
        fields(self.header)
            .find(|(k, _)| *k == name.as_bytes())
            .map(|(_, v)| v)
    }
    fn op(&self) -> Option<u8> {
        self.field("op").and_then(|v| v.first().copied())
    }
    fn u32(&self, name: &str) -> Option<u32> {
        self.field(name)
            .and_then(|v| Some(u32::from_le_bytes(v.try_into().ok()?)))
    }
}

/// Iterates `[len u32]["name=value"]` fields; stops at the first malformed one.
fn fields(mut buf: &[u8]) -> impl Iterator<Item = (&[u8], &[u8])> {
    std::iter::from_fn(move || {
        let len = u32::from_le_bytes(buf.get(..4)?.try_into().ok()?) as usize;
        let field = buf.get(4..4 + len)?;
        buf = &buf[4 + len..];
        let eq = field.iter().position(|b| *b == b'=')?;
        Some((&field[..eq], &field[eq + 1..]))
    })
}

/// Walks records from `pos`; a record that does not fit is returned as `Err(offset)`.
fn records(
    data: &[u8],
    mut pos: usize,
) -> impl Iterator<Item = std::result::Result<BagRecord<'_>, u64>> {
    std::iter::from_fn(move || {
        if pos >= data.len() {
            return None;
        }
        let start = pos;
        let take_block = |at: usize| -> Option<(&[u8], usize)> {
            let len = u32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?) as usize;
            Some((data.get(at + 4..(at + 4).checked_add(len)?)?, at + 4 + len))
        };
        let parsed = take_block(start).and_then(|(header, next)| {
            let (body, end) = take_block(next)?;
            Some((header, body, end))
        });
        match parsed {
            Some((header, body, end)) => {
                pos = end;
                Some(Ok(BagRecord {
                    header,
                    data: body,
                    offset: start as u64,
                }))
            }
            None => {
                pos = data.len();
                Some(Err(start as u64))
            }
        }
    })
}

/// Decompresses a chunk's records, bounded by its declared size.
fn decompress<'a>(rec: &BagRecord<'a>) -> std::result::Result<std::borrow::Cow<'a, [u8]>, String> {
    let compression = rec
        .field("compression")
        .ok_or("chunk without compression field")?;
    let size = u64::from(rec.u32("size").ok_or("chunk without size field")?);
    let present = rec.data.len();
    match compression {
        b"none" if present as u64 == size => Ok(std::borrow::Cow::Borrowed(rec.data)),
        b"none" => Err(format!(
            "uncompressed chunk holds {present} bytes, header says {size}"
        )),
        b"bz2" => inflate(&mut bzip2::read::BzDecoder::new(rec.data), size, present)
            .map(std::borrow::Cow::Owned),
        b"lz4" => inflate(
            &mut lz4::Decoder::new(rec.data).map_err(|e| e.to_string())?,
            size,
            present,
        )
        .map(std::borrow::Cow::Owned),
        other => Err(format!(
            "unsupported chunk compression {:?}",
            String::from_utf8_lossy(other)
        )),
    }
}

#[derive(Default)]
struct Connections(HashMap<u32, Topic>);

impl Connections {
    fn learn(&mut self, rec: &BagRecord<'_>) {
        let (Some(id), Some(topic)) = (rec.u32("conn"), rec.field("topic")) else {
            return;
        };
        let msg_type = fields(rec.data)
            .find(|(k, _)| *k == b"type")
            .map(|(_, v)| String::from_utf8_lossy(v).into_owned())
            .unwrap_or_default();
        let topic = Topic {
            name: String::from_utf8_lossy(topic).into_owned(),
            msg_type,
            wire: Some(Wire::Ros1),
        };
        self.0.insert(id, topic);
    }
}

fn time_of(rec: &BagRecord<'_>) -> Option<i64> {
    let t = rec.field("time")?;
    let secs = u32::from_le_bytes(t.get(..4)?.try_into().ok()?) as i64;
    let nsecs = u32::from_le_bytes(t.get(4..8)?.try_into().ok()?) as i64;
    Some(secs * 1_000_000_000 + nsecs)
}

/// Reads every message of a bag's bytes (from its magic on) in file order.
pub fn scan(
    data: &[u8],
    scan: &mut Scan,
    wanted: &dyn Fn(&Topic) -> bool,
    visit: &mut Visit<'_>,
) -> Result<()> {
    let mut conns = Connections::default();
    // A record inside a chunk is placed by the chunk's offset in the file and its own offset in
    // the inflated bytes: their sum would point nowhere in the file.
    let mut message = |rec: &BagRecord<'_>,
                       conns: &Connections,
                       scan: &mut Scan,
                       chunk: Option<u64>|
     -> Result<()> {
        let (at, inside) = match chunk {
            None => (rec.offset, String::new()),
            Some(c) => (c, format!(" (at +{} inside the chunk)", rec.offset)),
        };
        let (Some(id), Some(t)) = (rec.u32("conn"), time_of(rec)) else {
            let m = format!("message without conn or time{inside}");
            scan.faults
                .push(Fault::new(FaultKind::BadRecord, m).at(at).lost(1));
            return Ok(());
        };
        match conns.0.get(&id) {
            Some(topic) => scan.message(topic, t, rec.data, wanted, visit),
            None => {
                let m = format!("message on undeclared connection {id}{inside}");
                scan.faults
                    .push(Fault::new(FaultKind::UnknownChannel, m).at(at).lost(1));
                Ok(())
            }
        }
    };
    for rec in records(data, MAGIC.len()) {
        let rec = match rec {
            Ok(r) => r,
            Err(at) => {
                let recovered: u64 = scan.topics.values().map(|(_, c)| c.count).sum();
                let m = format!(
                    "truncated: record at offset {at} runs past the end; {recovered} messages recovered before it"
                );
                scan.faults.push(Fault::new(FaultKind::Truncated, m).at(at));
                break;
            }
        };
        match rec.op() {
            Some(OP_CONNECTION) => conns.learn(&rec),
            Some(OP_MSG_DATA) => message(&rec, &conns, scan, None)?,
            Some(OP_CHUNK) => match decompress(&rec) {
                Ok(inner) => {
                    for inner_rec in records(&inner, 0) {
                        match inner_rec {
                            Ok(r) if r.op() == Some(OP_CONNECTION) => conns.learn(&r),
                            Ok(r) if r.op() == Some(OP_MSG_DATA) => {
                                message(&r, &conns, scan, Some(rec.offset))?
                            }
                            Ok(_) => {}
                            Err(at) => {
                                let m = format!(
                                    "record at +{at} inside chunk runs past its end; rest of chunk skipped"
                                );
                                scan.faults
                                    .push(Fault::new(FaultKind::BadChunk, m).at(rec.offset));
                                break;
                            }
                        }
                    }
                }
                Err(m) => scan.faults.push(
                    Fault::new(FaultKind::BadChunk, format!("chunk skipped: {m}")).at(rec.offset),
                ),
            },
            _ => {}
        }
    }
    for t in conns.0.values() {
        scan.declare(t);
    }
    Ok(())
}

/// The topics of a bag's bytes from the connection records of its index section, when the
/// header points at one; `None` otherwise (then a [`scan`] finds them).
pub fn indexed_topics(data: &[u8]) -> Option<Vec<Topic>> {
    let index_pos = records(data, MAGIC.len())
        .next()
        .and_then(|r| r.ok())
        .filter(|r| r.op() == Some(OP_BAG_HEADER))
        .and_then(|r| {
            r.field("index_pos")
                .and_then(|v| Some(u64::from_le_bytes(v.try_into().ok()?)))
        })
        .and_then(|p| usize::try_from(p).ok())
        .filter(|p| *p > MAGIC.len() && *p < data.len());
    if let Some(pos) = index_pos {
        let mut conns = Connections::default();
        for rec in records(data, pos).map_while(|r| r.ok()) {
            if rec.op() == Some(OP_CONNECTION) {
                conns.learn(&rec);
            }
        }
        if !conns.0.is_empty() {
            let mut out: Vec<Topic> = conns.0.into_values().collect();
            out.sort_by(|a, b| a.name.cmp(&b.name));
            return Some(out);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn field(name: &str, value: &[u8]) -> Vec<u8> {
        let mut f = ((name.len() + 1 + value.len()) as u32)
            .to_le_bytes()
            .to_vec();
        f.extend_from_slice(name.as_bytes());
        f.push(b'=');
        f.extend_from_slice(value);
        f
    }

    fn record(header: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
        let h: Vec<u8> = header.concat();
        let mut r = (h.len() as u32).to_le_bytes().to_vec();
        r.extend_from_slice(&h);
        r.extend_from_slice(&(data.len() as u32).to_le_bytes());
        r.extend_from_slice(data);
        r
    }

    /// An unindexed bag (as a recorder that crashed leaves it) with one chunk per compression.
    fn bag(compressions: &[&str]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend(record(
            &[
                field("op", &[OP_BAG_HEADER]),
                field("index_pos", &0u64.to_le_bytes()),
            ],
            &[b' '; 16],
        ));
        for (i, c) in compressions.iter().enumerate() {
            let conn_data = [field("type", b"sensor_msgs/Joy"), field("md5sum", b"x")].concat();
            let mut inner = record(
                &[
                    field("op", &[OP_CONNECTION]),
                    field("conn", &0u32.to_le_bytes()),
                    field("topic", b"/joy"),
                ],
                &conn_data,
            );
            let mut time = (i as u32 + 1).to_le_bytes().to_vec();
            time.extend_from_slice(&5u32.to_le_bytes());
            inner.extend(record(
                &[
                    field("op", &[OP_MSG_DATA]),
                    field("conn", &0u32.to_le_bytes()),
                    field("time", &time),
                ],
                b"payload",
            ));
            let body = match *c {
                "bz2" => {
                    let mut e =
                        bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::fast());
                    e.write_all(&inner).expect("bz2");
                    e.finish().expect("bz2")
                }
                "lz4" => {
                    let mut e = lz4::EncoderBuilder::new().build(Vec::new()).expect("lz4");
                    e.write_all(&inner).expect("lz4");
                    e.finish().0
                }
                _ => inner.clone(),
            };
            let size = (inner.len() as u32).to_le_bytes();
            out.extend(record(
                &[
                    field("op", &[OP_CHUNK]),
                    field("compression", c.as_bytes()),
                    field("size", &size),
                ],
                &body,
            ));
        }
        out
    }

    fn scan_bytes(bytes: &[u8]) -> Result<Scan> {
        let mut s = Scan::default();
        scan(bytes, &mut s, &|_| true, &mut |_, _, _| Ok(()))?;
        Ok(s)
    }

    #[test]
    fn unindexed_bag_with_none_bz2_and_lz4_chunks_reads_every_message() {
        let s = scan_bytes(&bag(&["none", "bz2", "lz4"])).expect("scan");
        let (topic, count) = &s.topics["/joy"];
        assert_eq!(
            (topic.msg_type.as_str(), count.count),
            ("sensor_msgs/Joy", 3)
        );
        assert_eq!(
            (count.first_ns, count.last_ns),
            (1_000_000_005, 3_000_000_005)
        );
        assert!(s.faults.is_empty(), "{:?}", s.faults);
    }

    #[test]
    fn mutated_bags_never_panic() {
        let good = bag(&["none", "bz2", "lz4"]);
        for b in crate::testutil::mutants(&good, 300, MAGIC.len(), 0x9e37_79b9_7f4a_7c15) {
            let _ = scan_bytes(&b);
        }
    }
}
