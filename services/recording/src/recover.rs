//! Recovery of an MCAP file that a crash left without its summary and footer.
//!
//! The recorder closes a chunk and syncs the file at least every second, so a file cut by
//! `kill -9` or a power loss is a run of complete records followed by at most one torn one
//! (a chunk whose header still holds the writer's placeholder length). Recovery reads the
//! records in order, inside the chunks too, up to the first one that is incomplete or does
//! not parse, and writes what it read into a new file with chunks, indexes and a summary.

use crate::{MAGIC, write_options};
use mcap::McapError;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::ops::RangeInclusive;
use std::path::Path;

/// What recovery found and wrote.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecoveryReport {
    /// The input ended with its summary and footer: nothing was lost.
    pub complete: bool,
    /// Size of the input, bytes.
    pub bytes_in: u64,
    /// Messages written to the output.
    pub messages: u64,
    pub channels: usize,
    pub metadata: usize,
    pub attachments: usize,
    /// Log time of the newest message kept, ns.
    pub last_log_ns: Option<u64>,
    /// Why reading stopped before the data end, for a truncated input.
    pub stopped_by: Option<String>,
    /// Every topic the input's channel records name, sorted (kept or not).
    pub topics: Vec<String>,
    /// The topics of the messages written, sorted.
    pub topics_with_messages: Vec<String>,
}

/// Which messages a rewrite ([`rewrite`]) keeps: those on the listed topics (every topic when
/// `None`) with log time in `log_ns` (inclusive).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageFilter {
    pub topics: Option<BTreeSet<String>>,
    pub log_ns: RangeInclusive<u64>,
}

impl MessageFilter {
    /// Every message.
    pub fn all() -> Self {
        MessageFilter { topics: None, log_ns: 0..=u64::MAX }
    }

    fn keeps_topic(&self, topic: &str) -> bool {
        self.topics.as_ref().is_none_or(|t| t.contains(topic))
    }
}

/// Reads the complete records of `bytes` (an MCAP file, complete or cut anywhere after its
/// magic) and writes them as a new, finished MCAP file to `out`.
pub fn recover_bytes<W: Write + Seek>(bytes: &[u8], out: W) -> Result<(RecoveryReport, W), McapError> {
    if !bytes.starts_with(MAGIC) {
        return Err(McapError::BadMagic);
    }
    let ends_with_magic = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
    rewrite(bytes, bytes.len() as u64, ends_with_magic, out, &MessageFilter::all(), &[])
}

/// Reads the records of the MCAP file `src` (`len` bytes; `ends_with_magic` when its last
/// bytes are the magic, i.e. it claims to be complete) in one pass, never holding more than
/// one record or chunk, and writes those `filter` keeps into a new, finished MCAP file:
/// schemas and channels of the kept topics, every metadata record and attachment, then the
/// `extra` metadata records. Reading stops at the first record that is incomplete or does not
/// parse ([`RecoveryReport::stopped_by`]): for a torn file that is where the crash cut it, for
/// one that claims to be complete it is damage, which the caller should refuse.
pub fn rewrite<R: Read, W: Write + Seek>(
    src: R,
    len: u64,
    ends_with_magic: bool,
    out: W,
    filter: &MessageFilter,
    extra: &[(String, BTreeMap<String, String>)],
) -> Result<(RecoveryReport, W), McapError> {
    let mut report = RecoveryReport { bytes_in: len, ..Default::default() };
    let mut w = write_options().create(out)?;
    // Input ids -> output ids: the writer deduplicates identical schemas and channels.
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, (u16, String)> = HashMap::new();
    let mut topics = BTreeSet::new();
    let mut with_messages = BTreeSet::new();
    for r in bounded_records(src, len) {
        let r = match r {
            Ok(r) => r,
            Err(e) => {
                report.stopped_by = Some(e.to_string());
                break;
            }
        };
        match r {
            Record::Schema { header, data } => {
                if let std::collections::hash_map::Entry::Vacant(e) = schemas.entry(header.id) {
                    e.insert(w.add_schema(&header.name, &header.encoding, &data)?);
                }
            }
            Record::Channel(c) => {
                topics.insert(c.topic.clone());
                if channels.contains_key(&c.id) || !filter.keeps_topic(&c.topic) {
                    continue;
                }
                // Schema id 0 means "no schema"; an unknown one makes the channel unreadable.
                let schema = if c.schema_id == 0 {
                    0
                } else {
                    match schemas.get(&c.schema_id) {
                        Some(&s) => s,
                        None => continue,
                    }
                };
                channels.insert(c.id, (w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?, c.topic.clone()));
                report.channels += 1;
            }
            Record::Message { header, data } => {
                let Some((channel_id, topic)) = channels.get(&header.channel_id) else { continue };
                if !filter.log_ns.contains(&header.log_time) {
                    continue;
                }
                w.write_to_known_channel(&mcap::records::MessageHeader { channel_id: *channel_id, ..header }, &data)?;
                report.messages += 1;
                report.last_log_ns = Some(report.last_log_ns.map_or(header.log_time, |t| t.max(header.log_time)));
                if !with_messages.contains(topic) {
                    with_messages.insert(topic.clone());
                }
            }
            Record::Metadata(m) => {
                w.write_metadata(&m)?;
                report.metadata += 1;
            }
            Record::Attachment { header, data, .. } => {
                w.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })?;
                report.attachments += 1;
            }
            Record::DataEnd(_) => {
                report.complete = ends_with_magic;
                break;
            }
            // The summary, indexes and chunk framing are rebuilt by the writer.
            _ => {}
        }
    }
    if !report.complete && report.stopped_by.is_none() {
        report.stopped_by = Some("end of file before the data end record".to_string());
    }
    for (name, metadata) in extra {
        w.write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: metadata.clone() })?;
    }
    w.finish()?;
    report.topics = topics.into_iter().collect();
    report.topics_with_messages = with_messages.into_iter().collect();
    Ok((report, w.into_inner()))
}

/// The records of the MCAP file `src` (`len` bytes) in file order, the records inside chunks
/// too (chunk CRCs checked), ending at the data end record or the end of the input, with every
/// length bounded by [`crate::record_length_limit`] before it is allocated and a panic of the
/// MCAP reader turned into an error. After an error nothing more is yielded.
fn bounded_records<R: Read>(mut src: R, len: u64) -> impl Iterator<Item = Result<Record<'static>, McapError>> {
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_emit_chunks(false)
        .with_record_length_limit(crate::record_length_limit(usize::try_from(len).unwrap_or(usize::MAX)));
    let mut reader = LinearReader::new_with_options(options);
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        let next = crate::guarded(|| {
            while let Some(event) = reader.next_event() {
                match event? {
                    // A short read is fine: the reader asks again; 0 is the end.
                    LinearReadEvent::ReadRequest(need) => {
                        let got = src.read(reader.insert(need))?;
                        reader.notify_read(got);
                    }
                    LinearReadEvent::Record { opcode, data } => return mcap::parse_record(opcode, data).map(|r| Some(r.into_owned())),
                }
            }
            Ok(None)
        })
        .transpose();
        if !matches!(next, Some(Ok(_))) {
            done = true;
        }
        next
    })
}

/// An MCAP file opened for one streaming pass: refused unless it starts with the magic; its
/// length and whether it ends with the magic read from its two ends.
pub fn open_for_rewrite(path: &Path) -> Result<(std::io::BufReader<File>, u64, bool), crate::RecordingError> {
    use crate::RecordingError;
    let io = |source| RecordingError::Io { path: path.into(), source };
    let mut file = File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let mut head = [0u8; 8];
    if file.read_exact(&mut head).is_err() || head[..] != MAGIC[..] {
        return Err(RecordingError::Foreign { path: path.into() });
    }
    let mut tail = [0u8; 8];
    let ends_with_magic = len >= 2 * MAGIC.len() as u64 && {
        file.seek(SeekFrom::End(-(MAGIC.len() as i64))).map_err(io)?;
        file.read_exact(&mut tail).map_err(io)?;
        tail[..] == MAGIC[..]
    };
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    Ok((std::io::BufReader::with_capacity(1 << 16, file), len, ends_with_magic))
}

/// Recovers `input` into a new file `output` (which must not be `input`), synced to disk.
pub fn recover_file(input: &Path, output: &Path) -> Result<RecoveryReport, crate::RecordingError> {
    use crate::RecordingError;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RecordingError::Io { path: path.clone(), source }
    };
    let same = match (std::fs::canonicalize(input), std::fs::canonicalize(output)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        return Err(RecordingError::Invalid { path: output.into(), what: "the output must be another file than the input".into() });
    }
    // Streamed, record by record: a recording of any size is recovered in the memory of one chunk.
    let (src, len, ends_with_magic) = open_for_rewrite(input)?;
    let file = File::create(output).map_err(io(output))?;
    let (report, out) = rewrite(src, len, ends_with_magic, BufWriter::new(file), &MessageFilter::all(), &[])
        .map_err(|source| RecordingError::Mcap { path: input.into(), source })?;
    let file = out.into_inner().map_err(|e| RecordingError::Io { path: output.into(), source: e.into_error() })?;
    file.sync_all().map_err(io(output))?;
    Ok(report)
}
