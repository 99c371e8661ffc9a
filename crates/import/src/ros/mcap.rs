//! MCAP files (what ROS 2 records by default) through the `mcap` crate, read as a stream so
//! memory grows with the largest chunk, not the file.

use super::{MessageSource, RawMessage};
use crate::error::{ImportError, Result};
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// Whether a file starts like an MCAP file.
pub(crate) fn looks_like(head: &[u8]) -> bool {
    head.starts_with(mcap::MAGIC)
}

/// An MCAP file to read.
pub(crate) struct Mcap {
    path: PathBuf,
}

impl Mcap {
    pub fn open(path: &Path) -> Result<Self> {
        let mut head = [0u8; 8];
        let n = {
            use std::io::Read;
            let mut f = std::fs::File::open(path).map_err(|e| ImportError::io(path, e))?;
            f.read(&mut head).map_err(|e| ImportError::io(path, e))?
        };
        if !looks_like(&head[..n]) {
            return Err(ImportError::corrupt(
                path,
                "not an MCAP file (no MCAP magic)",
            ));
        }
        Ok(Self {
            path: path.to_owned(),
        })
    }
}

/// The largest record or chunk read: far above any one RGB-D message (a 4K 32-bit depth frame
/// is 33 MB) and the chunks recorders write, far below what the machine can allocate.
const RECORD_LENGTH_LIMIT: usize = 512 << 20;

impl MessageSource for Mcap {
    fn path(&self) -> &Path {
        &self.path
    }

    fn for_each(&mut self, f: &mut dyn FnMut(RawMessage<'_>) -> Result<()>) -> Result<()> {
        let file = std::fs::File::open(&self.path).map_err(|e| ImportError::io(&self.path, e))?;
        // A damaged length field must be an error, not an allocation of gigabytes: records
        // (and, with chunk CRCs checked first, chunks compressed or not) above the limit are
        // refused by the reader.
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LENGTH_LIMIT)
            .with_prevalidate_chunk_crcs(true);
        for message in mcap::io::MessageReader::new_with_options(BufReader::new(file), options) {
            let message = message.map_err(|e| ImportError::corrupt(&self.path, e.to_string()))?;
            let channel = &message.channel;
            let message_type = channel
                .schema
                .as_ref()
                .map(|s| s.name.as_str())
                .unwrap_or("");
            f(RawMessage {
                topic: &channel.topic,
                message_type,
                encoding: &channel.message_encoding,
                log_time_ns: i64::try_from(message.log_time).unwrap_or(i64::MAX),
                data: &message.data,
            })?;
        }
        Ok(())
    }
}
