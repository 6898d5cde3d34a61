//! ROS 2 bags: one `.mcap` file, or a rosbag2 directory whose storage is MCAP (`*.mcap`) or
//! SQLite3 (`*.db3`, tables `topics(id, name, type, serialization_format, …)` and
//! `messages(id, topic_id, timestamp, data)`). A directory's files are read in the order of the
//! number their names end with (`bag_0`, `bag_1`, … `bag_10`); `metadata.yaml` is not needed.
//!
//! Opening a bag reads it whole once (an MCAP file is held in memory), so a truncated or corrupt
//! file is refused before anything is imported. Messages must be CDR.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Why a bag cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: not a complete MCAP file (truncated or corrupt?): {error}", path.display())]
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
    #[error("{}: not a readable rosbag2 SQLite3 file (truncated or corrupt?): {error}", path.display())]
    Sqlite {
        path: PathBuf,
        error: rusqlite::Error,
    },
    #[error("{}: {reason}", path.display())]
    NotABag { path: PathBuf, reason: String },
    #[error("{}: topic `{topic}` is {encoding}, not CDR", path.display())]
    NotCdr {
        path: PathBuf,
        topic: String,
        encoding: String,
    },
    #[error("the bag has no topic `{topic}`; its topics: {available}")]
    UnknownTopic { topic: String, available: String },
    #[error("topic `{topic}` is {found}, not {expected}")]
    WrongType {
        topic: String,
        found: String,
        expected: String,
    },
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    pub name: String,
    /// As ROS 2 spells it, e.g. `sensor_msgs/msg/PointCloud2`.
    pub msg_type: String,
    pub messages: u64,
    encoding: String,
}

#[derive(Debug)]
enum Storage {
    /// Each file, mapped into memory (a bag may be larger than the machine's memory).
    Mcap(Vec<(PathBuf, memmap2::Mmap)>),
    Sqlite(Vec<(PathBuf, rusqlite::Connection)>),
}

/// An opened bag.
#[derive(Debug)]
pub struct Bag {
    path: PathBuf,
    storage: Storage,
    topics: Vec<Topic>,
}

/// `pkg/msg/Type` for `pkg/Type` or `pkg/msg/Type`.
pub fn full_type_name(t: &str) -> String {
    match t.split('/').collect::<Vec<_>>()[..] {
        [pkg, name] => format!("{pkg}/msg/{name}"),
        _ => t.to_owned(),
    }
}

impl Bag {
    /// Opens a `.mcap` or `.db3` file or a rosbag2 directory.
    pub fn open(path: &Path) -> Result<Bag, BagError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |error| BagError::Io { path: p, error }
        };
        let files = if path.is_dir() {
            let mut files: Vec<PathBuf> = fs::read_dir(path)
                .map_err(io(path))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| matches!(extension(p).as_deref(), Some("mcap" | "db3")))
                .collect();
            files.sort_by_key(|p| split_number(p));
            files
        } else if path.exists() {
            vec![path.to_path_buf()]
        } else {
            return Err(BagError::Io {
                path: path.to_path_buf(),
                error: std::io::ErrorKind::NotFound.into(),
            });
        };
        let not_a_bag = |reason: &str| BagError::NotABag {
            path: path.to_path_buf(),
            reason: reason.to_owned(),
        };
        let kinds: Vec<String> = files.iter().filter_map(|p| extension(p)).collect();
        let storage = if kinds.is_empty() {
            return Err(not_a_bag(
                "no .mcap or .db3 file (a rosbag2 directory with compressed files, \
                 *.mcap.zstd or *.db3.zstd, must be decompressed first)",
            ));
        } else if kinds.iter().all(|k| k == "mcap") {
            let mut read = Vec::new();
            for f in files {
                let file = fs::File::open(&f).map_err(io(&f))?;
                // SAFETY: the map is read-only and lives as long as the Bag. A bag that another
                // process truncates while it is being imported may end the process (SIGBUS), as
                // with any tool that maps its input; rosbag2 writers append, never shrink.
                let bytes = unsafe { memmap2::Mmap::map(&file) }.map_err(io(&f))?;
                read.push((f, bytes));
            }
            Storage::Mcap(read)
        } else if kinds.iter().all(|k| k == "db3") {
            let mut open = Vec::new();
            for f in files {
                let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY
                    | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX;
                let c = rusqlite::Connection::open_with_flags(&f, flags).map_err(|error| {
                    BagError::Sqlite {
                        path: f.clone(),
                        error,
                    }
                })?;
                open.push((f, c));
            }
            Storage::Sqlite(open)
        } else {
            return Err(not_a_bag(
                "holds both .mcap and .db3 files, or a file that is neither",
            ));
        };
        let topics = match &storage {
            Storage::Mcap(files) => mcap_topics(files)?,
            Storage::Sqlite(files) => sqlite_topics(files)?,
        };
        Ok(Bag {
            path: path.to_path_buf(),
            storage,
            topics,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every topic, sorted by name.
    pub fn topics(&self) -> &[Topic] {
        &self.topics
    }

    /// `name`, checked to be CDR of one of `types` (`pkg/msg/Type`); the error for a missing
    /// topic lists those that exist, with their types.
    pub fn topic(&self, name: &str, types: &[&str]) -> Result<&Topic, BagError> {
        let Some(topic) = self.topics.iter().find(|t| t.name == name) else {
            let available: Vec<String> = self
                .topics
                .iter()
                .map(|t| {
                    let plural = if t.messages == 1 { "" } else { "s" };
                    format!(
                        "{} ({}, {} message{plural})",
                        t.name, t.msg_type, t.messages
                    )
                })
                .collect();
            return Err(BagError::UnknownTopic {
                topic: name.to_owned(),
                available: if available.is_empty() {
                    "none".into()
                } else {
                    available.join(", ")
                },
            });
        };
        if !types.is_empty() && !types.contains(&topic.msg_type.as_str()) {
            return Err(BagError::WrongType {
                topic: name.to_owned(),
                found: topic.msg_type.clone(),
                expected: types.join(" or "),
            });
        }
        if topic.encoding != "cdr" {
            return Err(BagError::NotCdr {
                path: self.path.clone(),
                topic: name.to_owned(),
                encoding: topic.encoding.clone(),
            });
        }
        Ok(topic)
    }

    /// Whether the bag has a topic called `name`.
    pub fn has_topic(&self, name: &str) -> bool {
        self.topics.iter().any(|t| t.name == name)
    }

    /// Calls `f(topic, message)` for every message on `topics`, file by file, in the order of
    /// each file (SQLite: by receive timestamp).
    pub fn for_each<E: From<BagError>>(
        &self,
        topics: &[&str],
        mut f: impl FnMut(&str, &[u8]) -> Result<(), E>,
    ) -> Result<(), E> {
        match &self.storage {
            Storage::Mcap(files) => {
                for (path, bytes) in files {
                    for m in mcap_stream(path, bytes)? {
                        let m = m.map_err(|error| mcap_error(path, error))?;
                        if topics.contains(&m.channel.topic.as_str()) {
                            f(&m.channel.topic, &m.data)?;
                        }
                    }
                }
            }
            Storage::Sqlite(files) => {
                for (path, c) in files {
                    sqlite_messages(path, c, topics, &mut f)?;
                }
            }
        }
        Ok(())
    }
}

fn extension(p: &Path) -> Option<String> {
    p.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

/// `(name without its trailing number, the number)`, so that `bag_10` sorts after `bag_9`.
fn split_number(p: &Path) -> (String, u64, String) {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let digits = stem.len() - stem.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    let (head, tail) = stem.split_at(stem.len() - digits);
    let name = p.to_string_lossy().into_owned();
    (head.to_owned(), tail.parse().unwrap_or(0), name)
}

fn mcap_error(path: &Path, error: mcap::McapError) -> BagError {
    BagError::Mcap {
        path: path.to_path_buf(),
        error,
    }
}

fn mcap_stream<'a>(path: &Path, bytes: &'a [u8]) -> Result<mcap::MessageStream<'a>, BagError> {
    mcap::MessageStream::new(bytes).map_err(|e| mcap_error(path, e))
}

fn merge_topic(
    topics: &mut BTreeMap<String, Topic>,
    name: &str,
    msg_type: &str,
    encoding: &str,
    messages: u64,
) {
    let t = topics.entry(name.to_owned()).or_insert_with(|| Topic {
        name: name.to_owned(),
        msg_type: full_type_name(msg_type),
        messages: 0,
        encoding: encoding.to_ascii_lowercase(),
    });
    t.messages += messages;
}

/// The topics of MCAP files, reading every message (which checks every chunk and the end).
fn mcap_topics(files: &[(PathBuf, memmap2::Mmap)]) -> Result<Vec<Topic>, BagError> {
    let mut topics = BTreeMap::new();
    for (path, bytes) in files {
        // Channels without messages are listed in the summary only.
        if let Ok(Some(summary)) = mcap::Summary::read(bytes) {
            for c in summary.channels.values() {
                let t = c.schema.as_ref().map_or("", |s| s.name.as_str());
                merge_topic(&mut topics, &c.topic, t, &c.message_encoding, 0);
            }
        }
        for m in mcap_stream(path, bytes)? {
            let m = m.map_err(|e| mcap_error(path, e))?;
            let c = &m.channel;
            let t = c.schema.as_ref().map_or("", |s| s.name.as_str());
            merge_topic(&mut topics, &c.topic, t, &c.message_encoding, 1);
        }
    }
    Ok(topics.into_values().collect())
}

fn sqlite_error(path: &Path) -> impl Fn(rusqlite::Error) -> BagError {
    let path = path.to_path_buf();
    move |error| BagError::Sqlite {
        path: path.clone(),
        error,
    }
}

/// The topics of SQLite3 bags, with their message counts.
fn sqlite_topics(files: &[(PathBuf, rusqlite::Connection)]) -> Result<Vec<Topic>, BagError> {
    let mut topics = BTreeMap::new();
    for (path, c) in files {
        let sql = "SELECT t.name, t.type, t.serialization_format, \
                   (SELECT COUNT(*) FROM messages m WHERE m.topic_id = t.id) FROM topics t";
        let mut statement = c.prepare(sql).map_err(sqlite_error(path))?;
        let rows = statement
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, i64>(3)?,
                ))
            })
            .map_err(sqlite_error(path))?;
        for row in rows {
            let (name, msg_type, format, count) = row.map_err(sqlite_error(path))?;
            merge_topic(&mut topics, &name, &msg_type, &format, count as u64);
        }
    }
    Ok(topics.into_values().collect())
}

fn sqlite_messages<E: From<BagError>>(
    path: &Path,
    c: &rusqlite::Connection,
    topics: &[&str],
    f: &mut impl FnMut(&str, &[u8]) -> Result<(), E>,
) -> Result<(), E> {
    let err = sqlite_error(path);
    let mut ids = BTreeMap::new();
    {
        let mut statement = c.prepare("SELECT id, name FROM topics").map_err(&err)?;
        let rows = statement
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)))
            .map_err(&err)?;
        for row in rows {
            let (id, name) = row.map_err(&err)?;
            if topics.contains(&name.as_str()) {
                ids.insert(id, name);
            }
        }
    }
    if ids.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = ids.keys().map(i64::to_string).collect();
    let sql = format!(
        "SELECT topic_id, data FROM messages WHERE topic_id IN ({}) ORDER BY timestamp, id",
        list.join(",")
    );
    let mut statement = c.prepare(&sql).map_err(&err)?;
    let mut rows = statement.query([]).map_err(&err)?;
    while let Some(row) = rows.next().map_err(&err)? {
        let id: i64 = row.get(0).map_err(&err)?;
        let data = row.get_ref(1).map_err(&err)?;
        let bytes = data.as_blob().map_err(|e| err(e.into()))?;
        f(&ids[&id], bytes)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_types_in_full_and_orders_split_files_by_number() {
        assert_eq!(
            full_type_name("sensor_msgs/PointCloud2"),
            "sensor_msgs/msg/PointCloud2"
        );
        assert_eq!(
            full_type_name("nav_msgs/msg/Odometry"),
            "nav_msgs/msg/Odometry"
        );
        let mut files: Vec<PathBuf> = ["b/bag_10.db3", "b/bag_9.db3", "b/bag_0.db3"]
            .iter()
            .map(PathBuf::from)
            .collect();
        files.sort_by_key(|p| split_number(p));
        assert_eq!(files[0], PathBuf::from("b/bag_0.db3"));
        assert_eq!(files[2], PathBuf::from("b/bag_10.db3"));
    }
}
