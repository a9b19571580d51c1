//! rosbag2's `sqlite3` storage: the default of `ros2 bag record` up to Humble (MCAP became the
//! default in Iron), so most recordings made on Foxy, Galactic and Humble are `.db3` files. A `.db3`
//! holds a `topics` table (`id`, `name`, `type`, `serialization_format`, `offered_qos_profiles`)
//! and a `messages` table (`id`, `topic_id`, `timestamp` in ns, `data`: the CDR bytes). Read through
//! rusqlite (SQLite itself, bundled), read-only, messages in timestamp order as `ros2 bag play`
//! replays them (ties in insertion order). Recorders insert in receive order, so the rows are
//! nearly always in timestamp order already: a scan of the timestamps alone (which lie in the
//! table's leaf pages, before the data's overflow pages) checks that, and the messages are then
//! read in row order without sorting. Otherwise only the row ids are sorted by timestamp and the
//! messages read one by one: an `ORDER BY timestamp` over the messages would put every image of the
//! bag through SQLite's sorter, in temporary files as large as the bag.

use std::collections::HashMap;
use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use super::{Channel, MessageBytes, MessageVisitor};
use crate::error::{DemoError, Result};

/// The first bytes of every SQLite 3 database file.
pub(super) const MAGIC: &[u8] = b"SQLite format 3\0";

/// Visits every message of the `.db3` file at `path` in timestamp order.
pub(super) fn read(path: &Path, visit: &mut MessageVisitor<'_>) -> Result<()> {
    let err = |what: &str, e: rusqlite::Error| DemoError::Container {
        path: path.to_path_buf(),
        reason: format!("rosbag2 sqlite3 storage: {what}: {e}"),
    };
    let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX)
        .map_err(|e| err("cannot open the database", e))?;
    let channels = topics(&conn).map_err(|e| err("reading the topics table", e))?;
    let in_order = conn
        .query_row(
            "SELECT NOT EXISTS (SELECT 1 FROM (SELECT timestamp < LAG(timestamp) OVER (ORDER BY id) AS back \
             FROM messages) WHERE back)",
            [],
            |r| r.get::<_, bool>(0),
        )
        .map_err(|e| err("reading the messages table", e))?;
    let mut visit_row = |row: &rusqlite::Row<'_>| -> Result<()> {
        let (topic_id, t): (i64, i64) = (
            row.get(0).map_err(|e| err("a message's topic_id", e))?,
            row.get(1).map_err(|e| err("a message's timestamp", e))?,
        );
        let data = match row.get_ref(2).map_err(|e| err("a message's data", e))? {
            rusqlite::types::ValueRef::Blob(b) => b,
            rusqlite::types::ValueRef::Null => &[][..],
            other => {
                return Err(DemoError::Container {
                    path: path.to_path_buf(),
                    reason: format!(
                        "rosbag2 sqlite3 storage: a message's data is {:?}, not bytes (topic id {topic_id}, timestamp {t})",
                        other.data_type()
                    ),
                });
            }
        };
        let ch = channels.get(&topic_id).ok_or_else(|| DemoError::Container {
            path: path.to_path_buf(),
            reason: format!(
                "rosbag2 sqlite3 storage: a message at {t} ns names topic id {topic_id}, which the topics table lacks"
            ),
        })?;
        visit(ch, t, MessageBytes::borrowed(data))
    };
    const COLUMNS: &str = "SELECT topic_id, timestamp, data FROM messages";
    if in_order {
        let mut stmt =
            conn.prepare(&format!("{COLUMNS} ORDER BY id")).map_err(|e| err("reading the messages table", e))?;
        let mut rows = stmt.query([]).map_err(|e| err("reading the messages table", e))?;
        while let Some(row) = rows.next().map_err(|e| err("reading the messages table", e))? {
            visit_row(row)?;
        }
        return Ok(());
    }
    let ids: Vec<i64> = {
        let mut stmt = conn
            .prepare("SELECT id FROM messages ORDER BY timestamp, id")
            .map_err(|e| err("reading the messages table", e))?;
        let ids = stmt.query_map([], |r| r.get(0)).map_err(|e| err("reading the messages table", e))?;
        ids.collect::<rusqlite::Result<_>>().map_err(|e| err("reading the messages table", e))?
    };
    let mut stmt =
        conn.prepare(&format!("{COLUMNS} WHERE id = ?1")).map_err(|e| err("reading the messages table", e))?;
    for id in ids {
        let mut rows = stmt.query([id]).map_err(|e| err("reading the messages table", e))?;
        if let Some(row) = rows.next().map_err(|e| err("reading the messages table", e))? {
            visit_row(row)?;
        }
    }
    Ok(())
}

/// The `topics` table as channels by id. The schema encoding is not stored: ROS 2 types are
/// `ros2msg` (empty here, which [`Channel::check_ros`] accepts with `cdr`).
fn topics(conn: &Connection) -> rusqlite::Result<HashMap<i64, Channel>> {
    let mut stmt = conn.prepare("SELECT id, name, type, serialization_format FROM topics")?;
    let rows = stmt.query_map([], |r| {
        Ok((
            r.get::<_, i64>(0)?,
            Channel {
                topic: r.get(1)?,
                msg_type: r.get(2)?,
                message_encoding: r.get(3)?,
                schema_encoding: String::new(),
            },
        ))
    })?;
    rows.collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn db3(path: &Path, rows: &[(i64, i64, &[u8])]) {
        let c = Connection::open(path).unwrap();
        c.execute_batch(
            "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                 serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
             CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                 timestamp INTEGER NOT NULL, data BLOB NOT NULL);
             INSERT INTO topics VALUES (1, '/a', 'std_msgs/msg/Bool', 'cdr', '');
             INSERT INTO topics VALUES (2, '/b', 'std_msgs/msg/Float32', 'cdr', '');",
        )
        .unwrap();
        for (topic, t, data) in rows {
            c.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?1, ?2, ?3)", (topic, t, data)).unwrap();
        }
    }

    fn collect(path: &Path) -> Result<Vec<(String, String, i64, Vec<u8>)>> {
        let mut seen = Vec::new();
        read(path, &mut |ch, t, b| {
            seen.push((ch.topic.clone(), ch.msg_type.clone(), t, b.as_slice().to_vec()));
            Ok(())
        })?;
        Ok(seen)
    }

    #[test]
    fn messages_come_in_timestamp_order_with_their_topics() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bag_0.db3");
        db3(&p, &[(2, 30, b"c"), (1, 10, b"a"), (2, 10, b"b"), (1, 20, b"")]);
        assert_eq!(std::fs::read(&p).unwrap()[..16], *MAGIC);
        let seen = collect(&p).unwrap();
        let order: Vec<(&str, i64, &[u8])> = seen.iter().map(|(t, _, ts, d)| (t.as_str(), *ts, d.as_slice())).collect();
        assert_eq!(order, vec![("/a", 10, &b"a"[..]), ("/b", 10, b"b"), ("/a", 20, b""), ("/b", 30, b"c")]);
        assert_eq!(seen[1].1, "std_msgs/msg/Float32");
        // Rows already in timestamp order (the common case, read without sorting), ties by row.
        let q = dir.path().join("in_order.db3");
        db3(&q, &[(1, 10, b"a"), (2, 10, b"b"), (2, 20, b"c"), (1, 30, b"d")]);
        let order: Vec<(String, i64)> = collect(&q).unwrap().into_iter().map(|(t, _, ts, _)| (t, ts)).collect();
        assert_eq!(order, vec![("/a".into(), 10), ("/b".into(), 10), ("/b".into(), 20), ("/a".into(), 30)]);
    }

    #[test]
    fn broken_databases_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let unknown = dir.path().join("unknown.db3");
        db3(&unknown, &[(7, 10, b"x")]);
        let e = collect(&unknown).unwrap_err().to_string();
        assert!(e.contains("unknown.db3") && e.contains("topic id 7"), "{e}");

        let garbage = dir.path().join("garbage.db3");
        std::fs::write(&garbage, b"SQLite format 3\0 but then nothing a database holds").unwrap();
        let e = collect(&garbage).unwrap_err().to_string();
        assert!(e.contains("garbage.db3") && e.contains("sqlite3"), "{e}");

        let empty = dir.path().join("empty.db3");
        Connection::open(&empty).unwrap().execute_batch("CREATE TABLE other(x);").unwrap();
        let e = collect(&empty).unwrap_err().to_string();
        assert!(e.contains("empty.db3") && e.contains("topics"), "{e}");

        // A cut file: the first page only.
        let cut = dir.path().join("cut.db3");
        db3(&cut, &[(1, 10, &[7u8; 20_000])]);
        let bytes = std::fs::read(&cut).unwrap();
        std::fs::write(&cut, &bytes[..4096.min(bytes.len() / 2)]).unwrap();
        let e = collect(&cut).unwrap_err().to_string();
        assert!(e.contains("cut.db3"), "{e}");
    }
}
