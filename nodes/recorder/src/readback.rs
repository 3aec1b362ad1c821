//! Reading a recording back record by record, without crashing on a damaged file.
//!
//! The mcap crate's readers take the lengths inside a chunk on trust. If a
//! chunk's bytes are damaged but still decompress, a garbage length makes the
//! reader allocate whatever it says, and the process aborts. A single flipped
//! byte in an LZ4 chunk of a Table 5.1 recording asked for 2.5 EB. By default
//! those readers also check no chunk CRC, so other damage reads back as wrong
//! messages without a word.
//!
//! [`for_each_record`] checks each chunk's CRC before it parses the chunk's
//! records, and refuses any record longer than [`MAX_RECORD_BYTES`]. It stops
//! at the first damaged record and says why. `echelon report` and
//! `echelon replay` read through it.

use std::collections::BTreeMap;

use mcap::McapError;
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// The longest record (or decompressed chunk) a recording may hold. The
/// recorder writes chunks of a few MiB at most (`chunk_size_kib`) and messages
/// of at most a few tens of KiB.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// Why [`for_each_record`] stopped before the end of the file.
#[derive(Debug, thiserror::Error)]
#[error("{error} (in the first {bytes_read} bytes of the file)")]
pub struct ReadStop {
    pub error: McapError,
    /// How far into the file the reader had got: the damage is before it.
    pub bytes_read: usize,
    /// The file was never finished (no end magic): it stops at its cut, as
    /// after a SIGKILL. Otherwise a finished file is damaged.
    pub cut_short: bool,
}

/// The channels of a recording by id, as its schema and channel records
/// declare them: what names each message's topic and type.
#[derive(Debug, Default)]
pub struct Channels {
    schemas: BTreeMap<u16, String>,
    by_id: BTreeMap<u16, RecordedChannel>,
}

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedChannel {
    pub topic: String,
    /// The schema's name: the message type of a raw channel.
    pub schema: String,
    /// A raw channel ([`crate::RAW_ENCODING`]): its messages replay.
    pub raw: bool,
}

impl Channels {
    /// Takes note of a schema or channel record; other records are ignored.
    pub fn learn(&mut self, record: &Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(channel) => {
                let schema = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                self.by_id.insert(
                    channel.id,
                    RecordedChannel {
                        topic: channel.topic.clone(),
                        schema,
                        raw: channel.message_encoding == crate::RAW_ENCODING,
                    },
                );
            }
            _ => {}
        }
    }

    pub fn get(&self, id: u16) -> Option<&RecordedChannel> {
        self.by_id.get(&id)
    }
}

/// Calls `each` with every record of `bytes` in file order, chunks opened,
/// until the end of the file or the first record that cannot be read. Returns
/// why it stopped early, if it did. A file that was never finished
/// (its writer was killed) always stops early, at its cut. Errors of `each`
/// are passed on as they are.
pub fn for_each_record<E>(
    bytes: &[u8],
    mut each: impl FnMut(Record<'_>) -> Result<(), E>,
) -> Result<Option<ReadStop>, E> {
    let options = LinearReaderOptions::default()
        // An unfinished file (no summary, no end magic) reads up to its cut.
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    let stop = |error, rest: &[u8]| ReadStop {
        error,
        bytes_read: bytes.len() - rest.len(),
        cut_short: !bytes.ends_with(mcap::MAGIC),
    };
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => return Ok(Some(stop(e, rest))),
            Ok(LinearReadEvent::ReadRequest(want)) => {
                let n = want.min(rest.len());
                reader.insert(n)[..n].copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => each(record)?,
                    Err(e) => return Ok(Some(stop(e, rest))),
                }
            }
        }
    }
    Ok(None)
}
