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
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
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
}

/// Reads the complete records of `bytes` (an MCAP file, complete or cut anywhere after its
/// magic) and writes them as a new, finished MCAP file to `out`.
pub fn recover_bytes<W: Write + Seek>(bytes: &[u8], out: W) -> Result<(RecoveryReport, W), McapError> {
    if !bytes.starts_with(MAGIC) {
        return Err(McapError::BadMagic);
    }
    let mut report = RecoveryReport { bytes_in: bytes.len() as u64, ..Default::default() };
    let mut w = write_options().create(out)?;
    // Input ids -> output ids: the writer deduplicates identical schemas and channels.
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    for r in bounded_records(bytes) {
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
                if channels.contains_key(&c.id) {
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
                channels.insert(c.id, w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?);
                report.channels += 1;
            }
            Record::Message { header, data } => {
                let Some(&channel_id) = channels.get(&header.channel_id) else { continue };
                w.write_to_known_channel(&mcap::records::MessageHeader { channel_id, ..header }, &data)?;
                report.messages += 1;
                report.last_log_ns = Some(report.last_log_ns.map_or(header.log_time, |t| t.max(header.log_time)));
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
                report.complete = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
                break;
            }
            // The summary, indexes and chunk framing are rebuilt by the writer.
            _ => {}
        }
    }
    if !report.complete && report.stopped_by.is_none() {
        report.stopped_by = Some("end of file before the data end record".to_string());
    }
    w.finish()?;
    Ok((report, w.into_inner()))
}

/// The records of `bytes` in file order, the records inside chunks too (chunk CRCs checked),
/// ending at the data end record or the end of the input, with every length bounded by
/// [`crate::record_length_limit`] before it is allocated and a panic of the MCAP reader turned
/// into an error. After an error nothing more is yielded.
fn bounded_records(bytes: &[u8]) -> impl Iterator<Item = Result<Record<'static>, McapError>> + '_ {
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_emit_chunks(false)
        .with_record_length_limit(crate::record_length_limit(bytes.len()));
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        let next = crate::guarded(|| {
            while let Some(event) = reader.next_event() {
                match event? {
                    LinearReadEvent::ReadRequest(need) => {
                        let n = need.min(rest.len());
                        reader.insert(n).copy_from_slice(&rest[..n]);
                        reader.notify_read(n);
                        rest = &rest[n..];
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
    let bytes = std::fs::read(input).map_err(io(input))?;
    if !bytes.starts_with(MAGIC) {
        return Err(RecordingError::Foreign { path: input.into() });
    }
    let file = File::create(output).map_err(io(output))?;
    let (report, out) = recover_bytes(&bytes, BufWriter::new(file)).map_err(|source| RecordingError::Mcap { path: input.into(), source })?;
    let file = out.into_inner().map_err(|e| RecordingError::Io { path: output.into(), source: e.into_error() })?;
    file.sync_all().map_err(io(output))?;
    Ok(report)
}
