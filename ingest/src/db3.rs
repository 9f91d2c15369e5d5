//! rosbag2 sqlite3 storage (`.db3`): the `topics` and `messages` tables. A `.db3` carries no
//! message definitions (bags recorded by Humble have no `message_definitions` table), so the
//! messages are decoded by the built-in CDR layouts of [`crate::msg`].

use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use crate::container::{Scan, Topic, TopicCount, Visit};
use crate::error::{Error, Fault, FaultKind, Result};
use crate::msg::Wire;

/// What a path in an SQLite URI carries escaped: all but the unreserved characters and `/`.
const URI_PATH: &percent_encoding::AsciiSet = &percent_encoding::NON_ALPHANUMERIC
    .remove(b'/')
    .remove(b'-')
    .remove(b'_')
    .remove(b'.')
    .remove(b'~');

fn open(path: &Path) -> Result<Connection> {
    let sql = |source| Error::Sqlite {
        path: path.into(),
        source,
    };
    // Read-only and immutable: never touch (or create journals beside) a user's recording.
    // Only a URI can say `immutable`, so the path is percent-encoded: a `?`, `#` or `%` in a
    // folder name would otherwise end or garble it.
    let uri = format!(
        "file:{}?immutable=1",
        percent_encoding::percent_encode(path.as_os_str().as_encoded_bytes(), URI_PATH)
    );
    let flags = OpenFlags::SQLITE_OPEN_READ_ONLY
        | OpenFlags::SQLITE_OPEN_URI
        | OpenFlags::SQLITE_OPEN_NO_MUTEX;
    Connection::open_with_flags(uri, flags).map_err(sql)
}

fn topic_rows(path: &Path, db: &Connection) -> Result<Vec<(i64, Topic)>> {
    let sql = |source| Error::Sqlite {
        path: path.into(),
        source,
    };
    let mut stmt = db
        .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
        .map_err(sql)?;
    let rows = stmt
        .query_map([], |r| {
            let format: String = r.get(3)?;
            let wire = (format == "cdr").then_some(Wire::Cdr);
            Ok((
                r.get::<_, i64>(0)?,
                Topic {
                    name: r.get(1)?,
                    msg_type: r.get(2)?,
                    wire,
                },
            ))
        })
        .map_err(sql)?;
    rows.collect::<std::result::Result<Vec<_>, _>>()
        .map_err(sql)
}

/// The topics of a `.db3`.
pub fn topics(path: &Path) -> Result<Vec<Topic>> {
    let db = open(path)?;
    Ok(topic_rows(path, &db)?.into_iter().map(|(_, t)| t).collect())
}

/// Reads the wanted topics' messages in log-time order; other topics are only counted.
pub fn scan(
    path: &Path,
    scan: &mut Scan,
    wanted: &dyn Fn(&Topic) -> bool,
    visit: &mut Visit<'_>,
) -> Result<()> {
    let sql = |source| Error::Sqlite {
        path: path.into(),
        source,
    };
    let db = open(path)?;
    let topics = topic_rows(path, &db)?;
    for (_, t) in &topics {
        scan.declare(t);
    }
    let mut counts = db
        .prepare("SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id")
        .map_err(sql)?;
    let rows = counts
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
            ))
        })
        .map_err(sql)?;
    for row in rows {
        let (id, count, first_ns, last_ns) = row.map_err(sql)?;
        if let Some((_, t)) = topics.iter().find(|(tid, t)| *tid == id && !wanted(t)) {
            scan.counted(
                t,
                TopicCount {
                    count: count.max(0) as u64,
                    first_ns,
                    last_ns,
                },
            );
        }
    }
    let ids: Vec<String> = topics
        .iter()
        .filter(|(_, t)| wanted(t))
        .map(|(id, _)| id.to_string())
        .collect();
    if ids.is_empty() {
        return Ok(());
    }
    let query = format!(
        "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({}) ORDER BY timestamp, id",
        ids.join(",")
    );
    let mut stmt = db.prepare(&query).map_err(sql)?;
    let mut rows = stmt.query([]).map_err(sql)?;
    while let Some(row) = rows.next().map_err(sql)? {
        let id: i64 = row.get(0).map_err(sql)?;
        // A row whose time or payload is NULL or text is a lost message, as a bad record in
        // MCAP or a bag: the rest of the log is read.
        let time = row.get::<_, i64>(1).ok();
        let data = row.get_ref(2).ok().and_then(|v| v.as_blob().ok());
        let topic = topics.iter().find(|(tid, _)| *tid == id).map(|(_, t)| t);
        match (topic, time, data) {
            (Some(t), Some(time), Some(data)) => scan.message(t, time, data, wanted, visit)?,
            (Some(t), ..) => scan.faults.push(
                Fault::new(
                    FaultKind::BadRecord,
                    "a messages row whose timestamp is not an integer or data not a blob",
                )
                .topic(&t.name)
                .lost(1),
            ),
            // The query asks for the wanted topics' ids only.
            (None, ..) => {}
        }
    }
    Ok(())
}
