//! Reading a recording back record by record, without crashing on a damaged
//! file and without passing on anything the file does not vouch for.
//!
//! The mcap crate's readers take the lengths inside a chunk on trust. If a
//! chunk's bytes are damaged but still decompress, a garbage length makes the
//! reader allocate whatever it says, and the process aborts. A single flipped
//! byte in an LZ4 chunk of a Table 5.1 recording asked for 2.5 EB. By default
//! those readers also check no CRC, so other damage reads back as wrong
//! messages without a word, and two whole chunks swapped read back as a
//! different run (every chunk's own CRC still holds).
//!
//! [`for_each_record`] reads in two passes. The first walks the file's
//! top-level records by their lengths alone: where each record is, the footer
//! and end magic, what follows them (`trailing_bytes`, not part of the
//! recording), and the summary's chunk index and statistics. The second reads
//! the records in file order and checks, before it passes on a chunk's
//! records, that
//!
//! - the chunk is the one the summary's chunk index lists next (offset,
//!   length, log times, sizes), when the file was finished;
//! - its CRC holds (checked on the whole chunk before any of its records);
//! - log times never go backwards, within a chunk or across chunks (the
//!   recorder writes them in order), and each message lies inside its chunk's
//!   log-time range;
//! - no record is longer than [`MAX_RECORD_BYTES`];
//!
//! and, once the data section has been read, that its CRC matches the DataEnd
//! record and the summary's statistics match what was read. It stops at the
//! first record that fails and says what and where ([`ReadStop`]); a file
//! whose writer was killed stops at its cut, and says so (`cut_short`).
//!
//! A restarted recorder writes the next *segment* of its run (see
//! [`crate::segment_path`]); [`RunReader`] reads a run's segments as one
//! recording: each segment must come from the same run (its `echelon`
//! metadata) and begin after the previous one ends, and the stretch between
//! two segments is a [`Gap`]. `echelon report` and `echelon replay` read
//! through it.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use mcap::McapError;
use mcap::records::{ChunkIndex, Record, Statistics, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// The longest record (or decompressed chunk) a recording may hold. The
/// recorder writes chunks of a few MiB at most (`chunk_size_kib`) and messages
/// of at most a few tens of KiB.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// Opcode (1 byte) and length (8 bytes) in front of every record.
const PREFIX: usize = 9;

/// What is wrong with the record where reading stopped.
#[derive(Debug, thiserror::Error)]
pub enum Problem {
    #[error("{0}")]
    Mcap(#[from] McapError),
    #[error("the file ends inside a record")]
    EndsInsideRecord,
    #[error("the file ends without a footer")]
    NoFooter,
    #[error("no end magic after the footer")]
    NoEndMagic,
    #[error("a record with opcode {0:#04x}, which no recording holds")]
    UnknownOpcode(u8),
    #[error("a record of {0} bytes, more than a recording holds ({MAX_RECORD_BYTES})")]
    TooLong(u64),
    #[error("a chunk header that does not fit its record")]
    BadChunkHeader,
    #[error("a record whose {0} does not fit inside it")]
    BadLength(&'static str),
    #[error(
        "a record with opcode {0:#04x} inside a chunk, which holds only schemas, channels and messages"
    )]
    NotInChunk(u8),
    #[error(
        "chunks out of order: this chunk's messages begin at log time {start} ns, before the previous chunk's end at {previous} ns"
    )]
    ChunkOutOfOrder { start: u64, previous: u64 },
    #[error("a chunk the summary's chunk index does not list here: {0}")]
    NotIndexed(String),
    #[error("a message logged at {log_time} ns, outside its chunk's log times {start}..={end} ns")]
    OutsideChunk { log_time: u64, start: u64, end: u64 },
    #[error("log times go backwards: a message logged at {log_time} ns after one at {previous} ns")]
    Backwards { log_time: u64, previous: u64 },
    #[error(
        "the data section's CRC is {calculated:08X}, its DataEnd record says {saved:08X}: a record no chunk CRC covers (metadata, a message index, a chunk header) is damaged"
    )]
    DataCrc { saved: u32, calculated: u32 },
    #[error("the summary section's CRC is {calculated:08X}, the footer says {saved:08X}")]
    SummaryCrc { saved: u32, calculated: u32 },
    #[error("the summary's {what} say {listed}, the file holds {found}")]
    Summary {
        what: &'static str,
        listed: String,
        found: String,
    },
    #[error("not a segment of this run: {0}")]
    ForeignSegment(String),
}

/// Why [`for_each_record`] stopped before the end of the file.
#[derive(Debug, thiserror::Error)]
#[error("{problem} at byte {at} of the file")]
pub struct ReadStop {
    pub problem: Problem,
    /// Where the record that could not be read begins: every record before it
    /// was read and passed on, nothing from it on.
    pub at: u64,
    /// The file was never finished (no footer, no end magic) and ends inside
    /// or right after a whole record, as when its writer was killed. Anything
    /// else is damage.
    pub cut_short: bool,
}

/// How reading one file ended.
#[derive(Debug, Default)]
pub struct ReadEnd {
    /// Why it stopped before the end of the recording, if it did.
    pub stop: Option<ReadStop>,
    /// Its writer finished it: the footer and end magic were read.
    pub finished: bool,
    /// Bytes after the end magic: not part of the recording, ignored.
    pub trailing_bytes: u64,
    /// Messages passed on (views included).
    pub messages: u64,
    /// Log times of the first and last message passed on.
    pub log_times: Option<(u64, u64)>,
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

/// Calls `each` with every record of `bytes` in file order, chunks opened
/// (message indexes left out: nothing needs them to read in order), until the
/// end of the recording or the first record that fails a check (see the
/// module docs). Errors of `each` are passed on as they are.
pub fn for_each_record<E>(
    bytes: &[u8],
    each: impl FnMut(Record<'_>) -> Result<(), E>,
) -> Result<ReadEnd, E> {
    walk(bytes, None, |_| None, each)
}

/// A top-level record: where it begins, its opcode, where its body is.
#[derive(Debug, Clone)]
struct Top {
    at: usize,
    opcode: u8,
    body: Range<usize>,
}

/// The fields of a chunk header.
#[derive(Debug, Clone, PartialEq)]
struct ChunkHead {
    start: u64,
    end: u64,
    uncompressed_size: u64,
    compression: String,
    compressed_size: u64,
}

/// What the first pass found.
#[derive(Debug, Default)]
struct Layout {
    records: Vec<Top>,
    /// Why the walk ended before a footer and end magic, and where.
    stop: Option<(usize, Problem)>,
    finished: bool,
    trailing_bytes: u64,
    /// The data section's CRC as the DataEnd record says and as computed.
    data_crc: Option<(u32, u32)>,
    chunk_index: Vec<ChunkIndex>,
    statistics: Option<Statistics>,
}

fn u64_at(bytes: &[u8], at: usize) -> Option<u64> {
    let b = bytes.get(at..at.checked_add(8)?)?;
    Some(u64::from_le_bytes(b.try_into().ok()?))
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(b.try_into().ok()?))
}

/// Parses a chunk header by hand (its compression name's length is checked
/// against the record before anything is read).
fn chunk_head(body: &[u8]) -> Option<ChunkHead> {
    let name_len = usize::try_from(u32_at(body, 28)?).ok()?;
    let name = body.get(32..32usize.checked_add(name_len)?)?;
    Some(ChunkHead {
        start: u64_at(body, 0)?,
        end: u64_at(body, 8)?,
        uncompressed_size: u64_at(body, 16)?,
        compression: String::from_utf8_lossy(name).into_owned(),
        compressed_size: u64_at(body, 32 + name_len)?,
    })
}

fn known(opcode: u8) -> bool {
    (op::HEADER..=op::DATA_END).contains(&opcode)
}

/// The fields of a record body, walked to check that every length inside
/// it fits before the mcap crate parses it: its parser reserves whatever a
/// string's length prefix says (4 GiB for a flipped high byte, found by the
/// fuzz target) and slices an attachment's CRC without a check.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], Problem> {
        if n > self.0.len() {
            return Err(Problem::BadLength(what));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn len32(&mut self, what: &'static str) -> Result<usize, Problem> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }

    fn string(&mut self, what: &'static str) -> Result<(), Problem> {
        let n = self.len32(what)?;
        self.take(n, what).map(|_| ())
    }

    /// A map: its length in bytes, then entries, each checked by `entry`.
    fn map(
        &mut self,
        what: &'static str,
        entry: impl Fn(&mut Fields<'a>) -> Result<(), Problem>,
    ) -> Result<(), Problem> {
        let n = self.len32(what)?;
        let mut inner = Fields(self.take(n, what)?);
        while !inner.0.is_empty() {
            entry(&mut inner)?;
        }
        Ok(())
    }
}

/// Checks the lengths inside a record body of `opcode` (see [`Fields`]).
fn check_lengths(opcode: u8, body: &[u8]) -> Result<(), Problem> {
    let mut f = Fields(body);
    let strings = |f: &mut Fields<'_>| {
        f.string("map key")?;
        f.string("map value")
    };
    let ints = |f: &mut Fields<'_>| f.take(2 + 8, "map entry").map(|_| ());
    match opcode {
        op::HEADER => {
            f.string("profile")?;
            f.string("library")?;
        }
        op::FOOTER => drop(f.take(20, "footer")?),
        op::SCHEMA => {
            f.take(2, "schema id")?;
            f.string("schema name")?;
            f.string("schema encoding")?;
            let n = f.len32("schema data")?;
            f.take(n, "schema data")?;
        }
        op::CHANNEL => {
            f.take(4, "channel ids")?;
            f.string("topic")?;
            f.string("message encoding")?;
            f.map("channel metadata", strings)?;
        }
        op::MESSAGE => drop(f.take(22, "message header")?),
        op::CHUNK_INDEX => {
            f.take(32, "chunk index")?;
            f.map("message index offsets", ints)?;
            f.take(8, "chunk index")?;
            f.string("compression")?;
            f.take(16, "chunk index sizes")?;
        }
        op::ATTACHMENT => {
            f.take(16, "attachment times")?;
            f.string("attachment name")?;
            f.string("media type")?;
            let b = f.take(8, "attachment data")?;
            let n = u64::from_le_bytes(
                b.try_into()
                    .map_err(|_| Problem::BadLength("attachment data"))?,
            );
            let n = usize::try_from(n).map_err(|_| Problem::BadLength("attachment data"))?;
            f.take(n, "attachment data")?;
            f.take(4, "attachment CRC")?;
        }
        op::ATTACHMENT_INDEX => {
            f.take(40, "attachment index")?;
            f.string("attachment name")?;
            f.string("media type")?;
        }
        op::STATISTICS => {
            f.take(42, "statistics")?;
            f.map("channel message counts", ints)?;
        }
        op::METADATA => {
            f.string("metadata name")?;
            f.map("metadata", strings)?;
        }
        op::METADATA_INDEX => {
            f.take(16, "metadata index")?;
            f.string("metadata name")?;
        }
        op::SUMMARY_OFFSET => drop(f.take(17, "summary offset")?),
        op::DATA_END => drop(f.take(4, "data end")?),
        // Chunks are read by hand, message indexes not at all.
        _ => {}
    }
    Ok(())
}

/// [`mcap::parse_record`], after [`check_lengths`].
fn parse(opcode: u8, body: &[u8]) -> Result<Record<'_>, Problem> {
    check_lengths(opcode, body)?;
    Ok(mcap::parse_record(opcode, body)?)
}

/// The first pass: the top-level records by their lengths, the end of the
/// file, and the summary.
fn layout(bytes: &[u8]) -> Layout {
    let mut out = Layout::default();
    let mut pos = mcap::MAGIC.len();
    let mut summary_from: Option<usize> = None;
    fn stop(out: &mut Layout, at: usize, problem: Problem) {
        out.stop = Some((at, problem));
    }
    loop {
        let left = bytes.len().saturating_sub(pos);
        if left == 0 {
            stop(&mut out, pos, Problem::NoFooter);
            return out;
        }
        let (Some(&opcode), Some(len)) = (bytes.get(pos), u64_at(bytes, pos + 1)) else {
            stop(&mut out, pos, Problem::EndsInsideRecord);
            return out;
        };
        let end = u64::try_from(pos + PREFIX)
            .ok()
            .and_then(|start| start.checked_add(len))
            .and_then(|end| usize::try_from(end).ok())
            .filter(|end| *end <= bytes.len());
        let Some(end) = end else {
            stop(&mut out, pos, Problem::EndsInsideRecord);
            return out;
        };
        if len > MAX_RECORD_BYTES as u64 {
            stop(&mut out, pos, Problem::TooLong(len));
            return out;
        }
        if !known(opcode) {
            stop(&mut out, pos, Problem::UnknownOpcode(opcode));
            return out;
        }
        let body = &bytes[pos + PREFIX..end];
        out.records.push(Top {
            at: pos,
            opcode,
            body: pos + PREFIX..end,
        });
        match opcode {
            op::DATA_END => {
                if let Some(saved) = u32_at(body, 0).filter(|crc| *crc != 0) {
                    out.data_crc = Some((saved, crc32fast::hash(&bytes[..pos])));
                }
                summary_from = Some(end);
            }
            op::CHUNK_INDEX | op::STATISTICS if summary_from.is_some() => {
                match parse(opcode, body) {
                    Ok(Record::ChunkIndex(index)) => out.chunk_index.push(index),
                    Ok(Record::Statistics(stats)) => out.statistics = Some(stats),
                    Ok(_) => {}
                    Err(problem) => {
                        out.records.pop();
                        stop(&mut out, pos, problem);
                        return out;
                    }
                }
            }
            op::FOOTER => {
                // summary_start, summary_offset_start, then the summary CRC,
                // which covers the summary section and the footer up to it.
                if let (Some(from), Some(saved)) = (summary_from, u32_at(body, 16))
                    && saved != 0
                {
                    let calculated = crc32fast::hash(&bytes[from..pos + PREFIX + 16]);
                    if calculated != saved {
                        out.records.pop();
                        stop(&mut out, pos, Problem::SummaryCrc { saved, calculated });
                        return out;
                    }
                }
                let rest = &bytes[end..];
                if rest.starts_with(mcap::MAGIC) {
                    out.finished = true;
                    out.trailing_bytes = (rest.len() - mcap::MAGIC.len()) as u64;
                } else {
                    // Cut inside the end magic, or something else after the footer.
                    let problem = if mcap::MAGIC.starts_with(rest) {
                        Problem::EndsInsideRecord
                    } else {
                        Problem::NoEndMagic
                    };
                    stop(&mut out, end, problem);
                }
                return out;
            }
            _ => {}
        }
        pos = end;
    }
}

/// What the second pass keeps between records.
struct Reading {
    read: ReadEnd,
    /// The log time no message may be earlier than.
    floor: Option<u64>,
    /// The end of the previous segment of the run, if this is a later one.
    segment_floor: Option<u64>,
    /// The previous chunk's log times end.
    previous_chunk_end: Option<u64>,
    chunks: usize,
}

impl Reading {
    /// Checks a message's log time against everything read before it (and
    /// its chunk's range), then counts it.
    fn message(&mut self, log_time: u64, chunk: Option<&ChunkHead>) -> Result<(), Problem> {
        if let Some(c) = chunk
            && !(c.start..=c.end).contains(&log_time)
        {
            return Err(Problem::OutsideChunk {
                log_time,
                start: c.start,
                end: c.end,
            });
        }
        if let Some(previous) = self.segment_floor
            && self.read.messages == 0
            && log_time < previous
        {
            return Err(Problem::ForeignSegment(format!(
                "it begins at log time {log_time} ns, before the previous segment ends ({previous} ns)"
            )));
        }
        if let Some(previous) = self.floor
            && log_time < previous
        {
            return Err(Problem::Backwards { log_time, previous });
        }
        self.floor = Some(log_time);
        self.read.messages += 1;
        self.read.log_times = Some(match self.read.log_times {
            None => (log_time, log_time),
            Some((first, _)) => (first, log_time),
        });
        Ok(())
    }

    /// Checks a chunk against the summary's index (if the file has one) and
    /// the chunk before it.
    fn chunk(&mut self, top: &Top, head: &ChunkHead, index: &[ChunkIndex]) -> Result<(), Problem> {
        let i = self.chunks;
        self.chunks += 1;
        if !index.is_empty() {
            let Some(listed) = index.get(i) else {
                return Err(Problem::NotIndexed(format!(
                    "the index lists {} chunks, this is chunk {}",
                    index.len(),
                    i + 1
                )));
            };
            let length = (top.body.end - top.at) as u64;
            let found = (
                top.at as u64,
                length,
                head.start,
                head.end,
                head.compressed_size,
                head.uncompressed_size,
            );
            let expected = (
                listed.chunk_start_offset,
                listed.chunk_length,
                listed.message_start_time,
                listed.message_end_time,
                listed.compressed_size,
                listed.uncompressed_size,
            );
            if found != expected || head.compression != listed.compression {
                return Err(Problem::NotIndexed(format!(
                    "chunk {} of the index is at byte {}, {} bytes, log times {}..={} ns; this one is {} bytes, log times {}..={} ns",
                    i + 1,
                    listed.chunk_start_offset,
                    listed.chunk_length,
                    listed.message_start_time,
                    listed.message_end_time,
                    length,
                    head.start,
                    head.end
                )));
            }
        }
        if head.end < head.start {
            return Err(McapError::EndBeforeStart.into());
        }
        // A chunk of schemas and channels alone has no log times (0..=0).
        let empty = head.start == 0 && head.end == 0;
        if !empty {
            if let Some(previous) = self.previous_chunk_end
                && head.start < previous
            {
                return Err(Problem::ChunkOutOfOrder {
                    start: head.start,
                    previous,
                });
            }
            self.previous_chunk_end = Some(head.end);
        }
        Ok(())
    }

    /// After the data section: the summary's statistics against what was read.
    fn statistics(&self, stats: &Statistics) -> Result<(), Problem> {
        let listed = (
            stats.message_count,
            stats.chunk_count as usize,
            (stats.message_start_time, stats.message_end_time),
        );
        let found = (
            self.read.messages,
            self.chunks,
            self.read.log_times.unwrap_or((0, 0)),
        );
        if listed != found {
            let show = |(m, c, (a, b)): (u64, usize, (u64, u64))| {
                format!("{m} messages in {c} chunks, log times {a}..={b} ns")
            };
            return Err(Problem::Summary {
                what: "statistics",
                listed: show(listed),
                found: show(found),
            });
        }
        Ok(())
    }
}

/// The records of one chunk, its CRC checked first.
fn open_chunk<E>(
    chunk: &[u8],
    head: &ChunkHead,
    reading: &mut Reading,
    veto: &mut impl FnMut(&Record<'_>) -> Option<Problem>,
    each: &mut impl FnMut(Record<'_>) -> Result<(), E>,
) -> Result<Result<(), Problem>, E> {
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = chunk;
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => return Ok(Err(e.into())),
            Ok(LinearReadEvent::ReadRequest(want)) => {
                let n = want.min(rest.len());
                reader.insert(n)[..n].copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                    return Ok(Err(Problem::NotInChunk(opcode)));
                }
                let record = match parse(opcode, data) {
                    Ok(record) => record,
                    Err(problem) => return Ok(Err(problem)),
                };
                if let Record::Message { header, .. } = &record
                    && let Err(problem) = reading.message(header.log_time, Some(head))
                {
                    return Ok(Err(problem));
                }
                if let Some(problem) = veto(&record) {
                    return Ok(Err(problem));
                }
                each(record)?;
            }
        }
    }
    Ok(Ok(()))
}

/// Both passes; `floor` is the log time no message may be earlier than (the
/// end of the previous segment), `veto` may refuse a record with a problem.
fn walk<E>(
    bytes: &[u8],
    floor: Option<u64>,
    mut veto: impl FnMut(&Record<'_>) -> Option<Problem>,
    mut each: impl FnMut(Record<'_>) -> Result<(), E>,
) -> Result<ReadEnd, E> {
    let mut reading = Reading {
        read: ReadEnd::default(),
        floor,
        segment_floor: floor,
        previous_chunk_end: None,
        chunks: 0,
    };
    let stop = |at: usize, problem: Problem, cut_short: bool| ReadStop {
        problem,
        at: at as u64,
        cut_short,
    };
    if !bytes.starts_with(mcap::MAGIC) {
        reading.read.stop = Some(stop(0, McapError::BadMagic.into(), false));
        return Ok(reading.read);
    }
    let layout = layout(bytes);
    reading.read.finished = layout.finished;
    reading.read.trailing_bytes = layout.trailing_bytes;
    for top in &layout.records {
        let body = &bytes[top.body.clone()];
        let outcome: Result<(), Problem> = match top.opcode {
            op::MESSAGE_INDEX => Ok(()),
            op::CHUNK => match chunk_head(body) {
                None => Err(Problem::BadChunkHeader),
                Some(head) => match reading.chunk(top, &head, &layout.chunk_index) {
                    Err(problem) => Err(problem),
                    Ok(()) => open_chunk(
                        &bytes[top.at..top.body.end],
                        &head,
                        &mut reading,
                        &mut veto,
                        &mut each,
                    )?,
                },
            },
            op::DATA_END => match layout.data_crc {
                Some((saved, calculated)) if saved != calculated => {
                    Err(Problem::DataCrc { saved, calculated })
                }
                _ => Ok(()),
            },
            opcode => match parse(opcode, body) {
                Err(problem) => Err(problem),
                Ok(record) => {
                    let checked = match &record {
                        Record::Message { header, .. } => reading.message(header.log_time, None),
                        Record::Statistics(stats) => reading.statistics(stats),
                        // Every chunk the index lists was met on the way.
                        Record::Footer(_)
                            if !layout.chunk_index.is_empty()
                                && reading.chunks != layout.chunk_index.len() =>
                        {
                            Err(Problem::Summary {
                                what: "chunk index",
                                listed: format!("{} chunks", layout.chunk_index.len()),
                                found: format!("{} chunks", reading.chunks),
                            })
                        }
                        _ => Ok(()),
                    };
                    match checked.and_then(|()| veto(&record).map_or(Ok(()), Err)) {
                        Err(problem) => Err(problem),
                        Ok(()) => {
                            each(record)?;
                            Ok(())
                        }
                    }
                }
            },
        };
        if let Err(problem) = outcome {
            reading.read.stop = Some(stop(top.at, problem, false));
            return Ok(reading.read);
        }
    }
    if let Some((at, problem)) = layout.stop {
        // A writer killed mid-file leaves it ending inside (or right after)
        // a record, and never writes the end magic.
        let cut_short = matches!(problem, Problem::EndsInsideRecord | Problem::NoFooter)
            && !bytes.ends_with(mcap::MAGIC);
        reading.read.stop = Some(stop(at, problem, cut_short));
    }
    Ok(reading.read)
}

// ---------------------------------------------------------------------------------------
// A run's segments
// ---------------------------------------------------------------------------------------

/// The name of the metadata key that says which segment of its run a file is.
pub const SEGMENT_KEY: &str = "segment";

/// A stretch of a run that no segment holds: between the last message of one
/// segment and the first of the next (log times, ns). Nothing logged strictly
/// between the two is in the recording.
///
/// Log times are when the recorder wrote a message, not when it was valid: in
/// real time a message is logged some time after its stamp (milliseconds, or
/// a third of a second for a recorder starved of CPU), and a killed recorder
/// loses what it had received and not yet written. Which of a topic's
/// messages are missing is said by its stamps: [`Gap::stamps`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gap {
    /// The segment before the gap (index into [`RunEnd::segments`]).
    pub after_segment: usize,
    pub from_ns: u64,
    pub to_ns: u64,
    /// Per topic recorded both before and after the gap: its newest stamp
    /// (publish time, ns) in the segments before and its oldest in the one
    /// after. Every message of the topic stamped strictly between the two is
    /// missing; none outside is missing for this gap.
    pub stamps: BTreeMap<String, (u64, u64)>,
}

impl Gap {
    /// The gap on the stamp axis of `topic`, if the topic was recorded on
    /// both sides of it.
    pub fn stamps_of(&self, topic: &str) -> Option<(u64, u64)> {
        self.stamps.get(topic).copied()
    }
}

/// How one segment of a run was read.
#[derive(Debug)]
pub struct SegmentEnd {
    /// As the caller named it (its path).
    pub name: String,
    pub end: ReadEnd,
}

/// How a run's segments were read.
#[derive(Debug, Default)]
pub struct RunEnd {
    pub segments: Vec<SegmentEnd>,
    pub gaps: Vec<Gap>,
    /// The segment number the first file read says it has (its metadata):
    /// above 0, the run's earlier segments were not read.
    pub first_segment: Option<u32>,
}

impl RunEnd {
    /// The first segment that stopped on damage, and why.
    pub fn damage(&self) -> Option<(&SegmentEnd, &ReadStop)> {
        self.segments.iter().find_map(|s| {
            s.end
                .stop
                .as_ref()
                .filter(|stop| !stop.cut_short)
                .map(|stop| (s, stop))
        })
    }

    /// The run's end is missing: its last segment was cut short or damaged.
    pub fn truncated(&self) -> bool {
        self.segments.last().is_some_and(|s| s.end.stop.is_some())
    }

    /// Bytes after the end of every segment, together.
    pub fn trailing_bytes(&self) -> u64 {
        self.segments.iter().map(|s| s.end.trailing_bytes).sum()
    }
}

/// Reads the segments of one run in order, as one recording (see the module
/// docs): feed it each segment's bytes, then [`RunReader::finish`].
#[derive(Debug, Default)]
pub struct RunReader {
    run: RunEnd,
    /// The first segment's `echelon` metadata, but for its segment number.
    identity: Option<BTreeMap<String, String>>,
    /// The segment number of the first file read.
    first_segment: Option<u32>,
    /// The last log time of the segments read so far, and which segment.
    last: Option<(usize, u64)>,
    /// Per topic, the newest stamp (publish time) of the segments read so far.
    newest_stamps: BTreeMap<String, u64>,
}

impl RunReader {
    pub fn new() -> Self {
        RunReader::default()
    }

    /// Calls `each` with every record of the next segment (as
    /// [`for_each_record`]) and the channels the segment has declared so far
    /// (channel ids are per file), after checking that it is the next segment of
    /// the same run: its metadata names the place after the one before (the
    /// first file read may be any segment) and otherwise matches the first
    /// file's, and it begins after the segment before it ends.
    pub fn read<E>(
        &mut self,
        name: &str,
        bytes: &[u8],
        mut each: impl FnMut(&Channels, Record<'_>) -> Result<(), E>,
    ) -> Result<&SegmentEnd, E> {
        let index = self.run.segments.len();
        let identity = &mut self.identity;
        let first_segment = &mut self.first_segment;
        let veto = |record: &Record<'_>| -> Option<Problem> {
            let Record::Metadata(meta) = record else {
                return None;
            };
            if meta.name != crate::METADATA_NAME {
                return None;
            }
            let mut fields = meta.metadata.clone();
            let said = fields
                .remove(SEGMENT_KEY)
                .and_then(|n| n.parse::<u32>().ok());
            if index == 0 {
                *first_segment = said;
            } else if let Some(said) = said {
                let expected = u64::from(first_segment.unwrap_or(0)) + index as u64;
                if u64::from(said) != expected {
                    return Some(Problem::ForeignSegment(format!(
                        "its metadata says it is segment {said}, it follows segment {}",
                        expected - 1
                    )));
                }
            }
            match identity {
                None => {
                    *identity = Some(fields);
                    None
                }
                Some(first) if *first != fields => Some(Problem::ForeignSegment(
                    "its manifest, seed or versions differ from the first segment's".to_owned(),
                )),
                Some(_) => None,
            }
        };
        // This segment's stamps per topic: (oldest, newest).
        let mut channels = Channels::default();
        let mut stamps: BTreeMap<String, (u64, u64)> = BTreeMap::new();
        let end = walk(bytes, self.last.map(|(_, t)| t), veto, |record| {
            channels.learn(&record);
            if let Record::Message { header, .. } = &record
                && let Some(channel) = channels.get(header.channel_id)
            {
                let t = header.publish_time;
                match stamps.get_mut(&channel.topic) {
                    Some((oldest, newest)) => {
                        *oldest = (*oldest).min(t);
                        *newest = (*newest).max(t);
                    }
                    None => {
                        stamps.insert(channel.topic.clone(), (t, t));
                    }
                }
            }
            each(&channels, record)
        })?;
        if let Some((first, last)) = end.log_times {
            if let Some((before, from_ns)) = self.last {
                let across = stamps
                    .iter()
                    .filter_map(|(topic, &(oldest, _))| {
                        let newest_before = *self.newest_stamps.get(topic)?;
                        Some((topic.clone(), (newest_before, oldest)))
                    })
                    .collect();
                self.run.gaps.push(Gap {
                    after_segment: before,
                    from_ns,
                    to_ns: first,
                    stamps: across,
                });
            }
            self.last = Some((index, last));
        }
        for (topic, (_, newest)) in stamps {
            let kept = self.newest_stamps.entry(topic).or_insert(newest);
            *kept = (*kept).max(newest);
        }
        self.run.segments.push(SegmentEnd {
            name: name.to_owned(),
            end,
        });
        Ok(&self.run.segments[index])
    }

    pub fn finish(mut self) -> RunEnd {
        self.run.first_segment = self.first_segment;
        self.run
    }
}

/// Why [`read_run`] could not read a run at all.
#[derive(Debug, thiserror::Error)]
pub enum RunError<E> {
    #[error("read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0} is empty")]
    Empty(PathBuf),
    #[error("{0} is not an MCAP file (no MCAP magic at the start)")]
    NotMcap(PathBuf),
    /// What the caller's `each` returned.
    #[error(transparent)]
    Each(E),
}

/// Reads the run recorded at `first`: that file and its later segments on
/// disk ([`crate::existing_segments`]), one file in memory at a time, through
/// a [`RunReader`]. `each` gets every record with the channels its file has
/// declared so far (channel ids are per file). Fails only if a file cannot
/// be read or the first is empty or not MCAP; damage is in the [`RunEnd`].
pub fn read_run<E>(
    first: &Path,
    mut each: impl FnMut(&Channels, Record<'_>) -> Result<(), E>,
) -> Result<RunEnd, RunError<E>> {
    let mut paths = crate::existing_segments(first);
    if paths.is_empty() {
        // Not there, or not readable: the read says which.
        paths.push(first.to_path_buf());
    }
    let mut run = RunReader::new();
    for (i, path) in paths.iter().enumerate() {
        let bytes = std::fs::read(path).map_err(|source| RunError::Io {
            path: path.clone(),
            source,
        })?;
        if i == 0 && bytes.is_empty() {
            return Err(RunError::Empty(path.clone()));
        }
        if i == 0 && !bytes.starts_with(mcap::MAGIC) {
            return Err(RunError::NotMcap(path.clone()));
        }
        run.read(&path.display().to_string(), &bytes, &mut each)
            .map_err(RunError::Each)?;
    }
    Ok(run.finish())
}
