//! ROS 1 bags (format 2.0) through the `rosbag` crate.

use super::{MessageSource, RawMessage};
use crate::error::{ImportError, Result};
use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

/// An opened ROS 1 bag.
pub(crate) struct Bag {
    path: PathBuf,
    bag: RosBag,
    /// Connection id → (topic, message type), from the index section.
    connections: BTreeMap<u32, (String, String)>,
}

/// Whether a file starts like a ROS 1 bag.
pub(crate) fn looks_like(head: &[u8]) -> bool {
    head.starts_with(MAGIC)
}

/// Reads `index_pos` from the bag header record: `rosbag` slices the file at it without a
/// check, so a truncated bag (whose index section is gone) must be refused before that.
fn index_pos(path: &Path, data: &[u8]) -> Result<u64> {
    let corrupt = |m: &str| ImportError::corrupt(path, m);
    let rest = data
        .strip_prefix(MAGIC)
        .ok_or_else(|| corrupt("not a ROS 1 bag (no '#ROSBAG V2.0' line)"))?;
    let len = rest
        .get(..4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        .ok_or_else(|| corrupt("truncated bag header"))?;
    let mut fields = rest
        .get(4..4 + len)
        .ok_or_else(|| corrupt("truncated bag header"))?;
    // Fields: u32 length, then `name=value`.
    while fields.len() >= 4 {
        let n = u32::from_le_bytes([fields[0], fields[1], fields[2], fields[3]]) as usize;
        let field = fields
            .get(4..4 + n)
            .ok_or_else(|| corrupt("corrupt bag header field"))?;
        if let Some(v) = field.strip_prefix(b"index_pos=") {
            let v: [u8; 8] = v
                .try_into()
                .map_err(|_| corrupt("bag header's index_pos is not 8 bytes"))?;
            return Ok(u64::from_le_bytes(v));
        }
        fields = &fields[4 + n..];
    }
    Err(corrupt("bag header has no index_pos"))
}

/// The first 64 KiB of a file (more than a bag header record needs) and the file's length.
fn read_head(path: &Path) -> Result<(Vec<u8>, u64)> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| ImportError::io(path, e))?;
    let len = file.metadata().map_err(|e| ImportError::io(path, e))?.len();
    let mut head = Vec::new();
    file.take(64 * 1024)
        .read_to_end(&mut head)
        .map_err(|e| ImportError::io(path, e))?;
    Ok((head, len))
}

impl Bag {
    pub fn open(path: &Path) -> Result<Self> {
        let (head, file_len) = read_head(path)?;
        let pos = index_pos(path, &head)?;
        let header_end = MAGIC.len() as u64 + 4;
        if pos == 0 || pos <= header_end {
            return Err(ImportError::corrupt(
                path,
                "the bag is not indexed (a recording that was cut short): run `rosbag reindex` on it first",
            ));
        }
        if pos > file_len {
            return Err(ImportError::corrupt(
                path,
                format!(
                    "truncated bag: its index starts at byte {pos} but the file has {} bytes",
                    file_len
                ),
            ));
        }
        let bag = RosBag::new(path).map_err(|e| ImportError::corrupt(path, e.to_string()))?;
        let mut connections = BTreeMap::new();
        for record in bag.index_records() {
            let record =
                record.map_err(|e| ImportError::corrupt(path, format!("index section: {e}")))?;
            if let IndexRecord::Connection(c) = record {
                connections.insert(c.id, (c.topic.to_string(), c.tp.to_string()));
            }
        }
        Ok(Self {
            path: path.to_owned(),
            bag,
            connections,
        })
    }
}

impl MessageSource for Bag {
    fn path(&self) -> &Path {
        &self.path
    }

    fn for_each(&mut self, f: &mut dyn FnMut(RawMessage<'_>) -> Result<()>) -> Result<()> {
        let corrupt =
            |e: rosbag::Error| ImportError::corrupt(&self.path, format!("chunk section: {e}"));
        let mut connections = self.connections.clone();
        for record in self.bag.chunk_records() {
            let ChunkRecord::Chunk(chunk) = record.map_err(corrupt)? else {
                continue;
            };
            for msg in chunk.messages() {
                match msg.map_err(corrupt)? {
                    MessageRecord::Connection(c) => {
                        connections
                            .entry(c.id)
                            .or_insert_with(|| (c.topic.to_string(), c.tp.to_string()));
                    }
                    MessageRecord::MessageData(m) => {
                        let (topic, message_type) =
                            connections.get(&m.conn_id).ok_or_else(|| {
                                ImportError::corrupt(
                                    &self.path,
                                    format!("message on unknown connection {}", m.conn_id),
                                )
                            })?;
                        f(RawMessage {
                            topic,
                            message_type,
                            encoding: super::ROS1_ENCODING,
                            log_time_ns: i64::try_from(m.time).unwrap_or(i64::MAX),
                            data: m.data,
                        })?;
                    }
                }
            }
        }
        Ok(())
    }
}
