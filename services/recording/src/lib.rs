//! MCAP recordings and datasets of diverwatch messages: one file format for live recordings,
//! simulated dives and training sets. Messages are JSON with a JSON Schema per channel, so
//! Foxglove, Lichtblick and the PyPI `mcap` reader open them without plugins.
//!
//! - [`RecordingWriter`]: one file; [`RecordingWriter::flush`] closes the open chunk and syncs it
//!   to disk, so a crash loses only what came after the last flush.
//! - [`rolling`]: the recorder's files, flushed on a period and rotated by size and time.
//! - [`recover`]: rebuilds a file that a crash left without its summary.
//! - [`foxglove`]: display channels (foxglove.SceneUpdate, ImageAnnotations, CompressedImage).
//! - [`rewrite`]: a time range and channel subset of a recording into a new file, in one
//!   streaming pass (the recovery of a torn file is the same pass, keeping everything).

pub mod foxglove;
pub mod recover;
pub mod rolling;

pub use recover::{MessageFilter, RecoveryReport, open_for_rewrite, recover_bytes, recover_file, rewrite};

use diverwatch_proto::{
    ChannelSpec, DATASET_METADATA, DATASET_TOPIC, DatasetInfo, DatasetWindow, KeyExpr, MESSAGE_ENCODING, SCHEMA_ENCODING, dataset_window_spec,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// MCAP's magic bytes, at both ends of a complete file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    Foreign { path: PathBuf },
    #[error("{path}: the MCAP file is truncated (no footer): it was not closed cleanly; `diverwatch recover {path}` rebuilds it")]
    Truncated { path: PathBuf },
    #[error("{path}: MCAP error: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{path}: message on `{topic}` at {log_ns} ns does not decode: {source}")]
    Decode { path: PathBuf, topic: String, log_ns: u64, source: serde_json::Error },
    #[error("{path}: negative timestamp {t} ns cannot be recorded")]
    NegativeTime { path: PathBuf, t: i64 },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    /// A new channel beyond the file's bound (issue 14: MCAP numbers channels with 16 bits, and
    /// 20 000 invented track keys made the recorder overflow them and die). The message is not
    /// written; the file goes on with the channels it has.
    #[error("{path}: channel `{topic}` refused: the file already has {limit} channels (the limit)")]
    ChannelLimit { path: PathBuf, topic: String, limit: usize },
}

type Result<T> = std::result::Result<T, RecordingError>;

/// The MCAP profile of every file we write.
pub const PROFILE: &str = "diverwatch";
/// The library string of every file we write.
pub const LIBRARY: &str = concat!("diverwatch ", env!("CARGO_PKG_VERSION"));

/// The write options of every file we write: chunked, zstd, indexed, with a summary.
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd)).profile(PROFILE).library(LIBRARY)
}

/// Writes messages to an MCAP file: chunked, zstd-compressed, indexed, with a summary.
pub struct RecordingWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// A second handle on the same open file, to sync it and read its size while `writer` owns
    /// the first.
    file: File,
    channels: HashMap<String, u16>,
    synthetic: bool,
    display: bool,
    sequence: HashMap<u16, u32>,
    /// Channels this file may have at most ([`diverwatch_core::limits::MAX_CHANNELS`]).
    max_channels: usize,
}

impl RecordingWriter {
    /// Creates `path`. A synthetic recording has every channel marked `synthetic: true`.
    pub fn create(path: &Path, synthetic: bool) -> Result<Self> {
        let file = File::create(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
        Self::from_file(path, file, synthetic)
    }

    /// Like [`create`](Self::create), but refuses to overwrite an existing file.
    pub fn create_new(path: &Path, synthetic: bool) -> Result<Self> {
        let file = File::options().write(true).create_new(true).open(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
        Self::from_file(path, file, synthetic)
    }

    fn from_file(path: &Path, file: File, synthetic: bool) -> Result<Self> {
        let io = |source| RecordingError::Io { path: path.into(), source };
        let handle = file.try_clone().map_err(io)?;
        let writer = write_options().create(BufWriter::new(file)).map_err(|source| RecordingError::Mcap { path: path.into(), source })?;
        Ok(RecordingWriter {
            path: path.into(),
            writer,
            file: handle,
            channels: HashMap::new(),
            synthetic,
            display: false,
            sequence: HashMap::new(),
            max_channels: diverwatch_core::limits::MAX_CHANNELS,
        })
    }

    /// Also writes a Foxglove display channel beside every message that has one
    /// ([`foxglove::display`]): skeletons, keypoints over the image, images.
    pub fn with_display(mut self, on: bool) -> Self {
        self.display = on;
        self
    }

    /// At most `n` channels in this file (display channels count), and at most what MCAP's
    /// 16-bit channel ids number; a message on a new channel beyond is refused with
    /// [`RecordingError::ChannelLimit`].
    pub fn with_max_channels(mut self, n: usize) -> Self {
        self.max_channels = n.min(usize::from(u16::MAX));
        self
    }

    /// Channels opened from now on are marked synthetic (see
    /// [`rolling::RollingWriter::mark_synthetic`]); those already open keep their flag.
    pub fn mark_synthetic(&mut self) {
        self.synthetic = true;
    }

    /// Channels in the file so far.
    pub fn channel_count(&self) -> usize {
        self.channels.len()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Refuses `new` more channels, the first of them `topic`, beyond the bound.
    fn room_for(&self, new: usize, topic: &str) -> Result<()> {
        if new > 0 && self.channels.len().saturating_add(new) > self.max_channels {
            return Err(RecordingError::ChannelLimit { path: self.path.clone(), topic: topic.to_string(), limit: self.max_channels });
        }
        Ok(())
    }

    /// Closes the open chunk (with its message index), hands everything to the OS and syncs
    /// the data to disk. After this returns, a crash (kill -9, power loss) keeps every message
    /// written so far: `recover` reads the file up to here.
    pub fn flush(&mut self) -> Result<()> {
        let r = self.writer.flush();
        r.map_err(self.mcap_err())?;
        self.file.sync_data().map_err(|source| RecordingError::Io { path: self.path.clone(), source })
    }

    /// Bytes of the file on disk (what the last flush left there, plus any chunk in progress).
    pub fn bytes_on_disk(&self) -> Result<u64> {
        Ok(self.file.metadata().map_err(|source| RecordingError::Io { path: self.path.clone(), source })?.len())
    }

    fn mcap_err(&self) -> impl Fn(mcap::McapError) -> RecordingError + '_ {
        move |source| RecordingError::Mcap { path: self.path.clone(), source }
    }

    fn channel(&mut self, topic: &str, spec: impl FnOnce() -> ChannelSpec) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        self.room_for(1, topic)?;
        let spec = spec();
        let path = self.path.clone();
        let err = |source| RecordingError::Mcap { path: path.clone(), source };
        let schema = self.writer.add_schema(spec.schema_name, SCHEMA_ENCODING, spec.schema_json.as_bytes()).map_err(err)?;
        let mut meta = BTreeMap::new();
        meta.insert("synthetic".to_string(), self.synthetic.to_string());
        let id = self.writer.add_channel(schema, topic, MESSAGE_ENCODING, &meta).map_err(err)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message on `topic` at `log_ns`.
    pub fn write<T: Serialize>(&mut self, topic: &str, spec: &ChannelSpec, log_ns: i64, msg: &T) -> Result<()> {
        let data = serde_json::to_vec(msg).map_err(|e| RecordingError::Invalid { path: self.path.clone(), what: e.to_string() })?;
        self.write_bytes(topic, spec, log_ns, &data)
    }

    /// Writes one already encoded (JSON) message on `topic` at `log_ns`.
    pub fn write_bytes(&mut self, topic: &str, spec: &ChannelSpec, log_ns: i64, data: &[u8]) -> Result<()> {
        self.write_bytes_with(topic, || spec.clone(), log_ns, data)
    }

    /// `spec` is only computed for a channel's first message.
    fn write_bytes_with(&mut self, topic: &str, spec: impl FnOnce() -> ChannelSpec, log_ns: i64, data: &[u8]) -> Result<()> {
        let t = u64::try_from(log_ns).map_err(|_| RecordingError::NegativeTime { path: self.path.clone(), t: log_ns })?;
        let id = self.channel(topic, spec)?;
        let seq = self.sequence.entry(id).or_insert(0);
        *seq += 1;
        let header = mcap::records::MessageHeader { channel_id: id, sequence: *seq, log_time: t, publish_time: t };
        let path = self.path.clone();
        self.writer.write_to_known_channel(&header, data).map_err(|source| RecordingError::Mcap { path, source })
    }

    /// Writes one message on the channel of a key expression (and its display channel, if on).
    pub fn write_key<T: Serialize>(&mut self, key: &KeyExpr, log_ns: i64, msg: &T) -> Result<()> {
        let data = serde_json::to_vec(msg).map_err(|e| RecordingError::Invalid { path: self.path.clone(), what: e.to_string() })?;
        self.write_key_bytes(key, log_ns, &data)
    }

    /// Writes one encoded message on the channel of a key expression (and its display channel,
    /// if on). A payload that does not decode as its topic's type gets no display message; it
    /// is still recorded as it came.
    /// A message whose channel, or display channel, would be beyond the bound is refused
    /// whole: neither is written.
    pub fn write_key_bytes(&mut self, key: &KeyExpr, log_ns: i64, data: &[u8]) -> Result<()> {
        let topic = key.to_string();
        let display = if self.display { foxglove::display(key, data).map(|d| (foxglove::display_topic(&topic), d)) } else { None };
        let new = usize::from(!self.channels.contains_key(&topic)) + usize::from(display.as_ref().is_some_and(|(t, _)| !self.channels.contains_key(t)));
        self.room_for(new, &topic)?;
        self.write_bytes_with(&topic, || key.topic.channel_spec(), log_ns, data)?;
        if let Some((display_topic, d)) = display {
            self.write_bytes_with(&display_topic, || d.kind.channel_spec(), log_ns, &d.json)?;
        }
        Ok(())
    }

    /// Writes a metadata record.
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        let m = mcap::records::Metadata { name: name.to_string(), metadata: entries };
        let r = self.writer.write_metadata(&m);
        r.map_err(self.mcap_err())
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<()> {
        let r = self.writer.finish();
        r.map_err(self.mcap_err())?;
        Ok(())
    }
}

/// A message read back.
#[derive(Debug, Clone)]
pub struct RawMessage<'a> {
    pub topic: String,
    pub schema_name: String,
    pub log_ns: u64,
    pub data: Cow<'a, [u8]>,
}

/// One channel's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema_name: String,
    pub messages: u64,
    pub metadata: BTreeMap<String, String>,
}

/// Message count and time range of a recording, from its summary's statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stats {
    pub messages: u64,
    /// Log time of the first and the last message, ns (0 and 0 when there are none).
    pub start_ns: u64,
    pub end_ns: u64,
}

/// What a listing needs of a complete recording (its summary, channels and recording record),
/// read from the file's end: the footer, the summary section and each metadata record asked
/// for, never its data section (issue 14: listings of big files in parallel read them whole).
pub struct RecordingOutline {
    path: PathBuf,
    file: File,
    size: u64,
    summary: mcap::Summary,
}

impl RecordingOutline {
    /// The outline of `path`; `Ok(None)` when it has no readable summary (torn, or still being
    /// written): read it whole with [`RecordingReader::open_recovering`] then.
    pub fn open(path: &Path) -> Result<Option<Self>> {
        let file = File::open(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
        RecordingOutline::from_file(file, path)
    }

    /// The outline of an open file (an unnamed scratch file, say), read from its start; `path`
    /// names it in errors.
    pub fn from_file(mut file: File, path: &Path) -> Result<Option<Self>> {
        use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
        use std::io::Read;
        let io = |source| RecordingError::Io { path: path.into(), source };
        file.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        let mut magic = [0u8; 8];
        if file.read_exact(&mut magic).is_err() || magic[..] != MAGIC[..] {
            return Err(RecordingError::Foreign { path: path.into() });
        }
        let limit = record_length_limit(usize::try_from(size).unwrap_or(usize::MAX));
        let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size).with_record_length_limit(limit));
        let read = guarded(|| {
            while let Some(event) = reader.next_event() {
                match event? {
                    SummaryReadEvent::ReadRequest(n) => {
                        let got = file.read(reader.insert(n))?;
                        reader.notify_read(got);
                    }
                    SummaryReadEvent::SeekRequest(to) => {
                        let at = file.seek(to)?;
                        reader.notify_seeked(at);
                    }
                }
            }
            Ok(())
        });
        // No footer, a summary that does not parse: not a complete file.
        if read.is_err() {
            return Ok(None);
        }
        Ok(reader.finish().map(|summary| RecordingOutline { path: path.into(), file, size, summary }))
    }

    /// Message count and time range.
    pub fn stats(&self) -> Stats {
        stats_of(&self.summary)
    }

    /// Channels with their schema and message counts, sorted by topic.
    pub fn channels(&self) -> Vec<ChannelSummary> {
        channels_of(&self.summary)
    }

    /// The metadata record called `name`, if any (of several, the last), read at its index.
    pub fn metadata(&mut self, name: &str) -> Result<Option<BTreeMap<String, String>>> {
        use std::io::Read;
        let Some(index) = last_metadata_index(&self.summary, name).cloned() else { return Ok(None) };
        metadata_inside(&self.path, &index, self.size)?;
        if index.length > MAX_METADATA_RECORD {
            return Err(RecordingError::Invalid {
                path: self.path.clone(),
                what: format!("metadata `{name}` is {} bytes long, more than the {MAX_METADATA_RECORD} a recording record may be", index.length),
            });
        }
        let io = |source| RecordingError::Io { path: self.path.clone(), source };
        let mut record = vec![0u8; index.length as usize];
        self.file.seek(std::io::SeekFrom::Start(index.offset)).map_err(io)?;
        self.file.read_exact(&mut record).map_err(io)?;
        let here = mcap::records::MetadataIndex { offset: 0, ..index };
        let m = guarded(|| mcap::read::metadata(&record, &here)).map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?;
        Ok(Some(m.metadata))
    }
}

/// The longest metadata record [`RecordingOutline::metadata`] reads, bytes (ours are a few
/// hundred).
const MAX_METADATA_RECORD: u64 = 1 << 20;

/// The last metadata index called `name`: a recorder that learns its data is synthetic writes
/// its recording record again (`RollingWriter::mark_synthetic`), and the last one holds.
fn last_metadata_index<'a>(summary: &'a mcap::Summary, name: &str) -> Option<&'a mcap::records::MetadataIndex> {
    summary.metadata_indexes.iter().rev().find(|i| i.name == name)
}

/// Refuses a metadata index whose record lies outside a `file_len`-byte file
/// (`mcap::read::metadata` adds offset and length unchecked).
fn metadata_inside(path: &Path, index: &mcap::records::MetadataIndex, file_len: u64) -> Result<()> {
    if index.offset.checked_add(index.length).is_some_and(|end| end <= file_len) {
        return Ok(());
    }
    Err(RecordingError::Invalid {
        path: path.into(),
        what: format!(
            "corrupt MCAP summary: metadata `{}` at offset {} with length {} lies outside the {file_len}-byte file",
            index.name, index.offset, index.length
        ),
    })
}

fn stats_of(summary: &mcap::Summary) -> Stats {
    let s = summary.stats.clone().unwrap_or_default();
    Stats { messages: s.message_count, start_ns: s.message_start_time, end_ns: s.message_end_time }
}

fn channels_of(summary: &mcap::Summary) -> Vec<ChannelSummary> {
    let counts = summary.stats.as_ref().map(|s| s.channel_message_counts.clone()).unwrap_or_default();
    let mut out: Vec<ChannelSummary> = summary
        .channels
        .values()
        .map(|c| ChannelSummary {
            topic: c.topic.clone(),
            schema_name: c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
            messages: counts.get(&c.id).copied().unwrap_or(0),
            metadata: c.metadata.clone(),
        })
        .collect();
    out.sort_by(|a, b| a.topic.cmp(&b.topic));
    out
}

/// An MCAP file held in memory.
pub struct RecordingReader {
    path: PathBuf,
    bytes: Vec<u8>,
    recovered: Option<RecoveryReport>,
}

impl RecordingReader {
    /// Reads `path`, refusing foreign and truncated files with an error naming the problem
    /// (a truncated file: run `diverwatch recover`, or use [`open_recovering`](Self::open_recovering)).
    pub fn open(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
        RecordingReader::from_bytes(path, bytes)
    }

    /// The bytes of an MCAP file, refused as [`open`](Self::open) refuses them; `path` names
    /// it in errors (the fuzzing harness feeds files this way, without the disk).
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Self> {
        if !bytes.starts_with(MAGIC) {
            return Err(RecordingError::Foreign { path: path.into() });
        }
        if bytes.len() < 2 * MAGIC.len() || !bytes.ends_with(MAGIC) {
            return Err(RecordingError::Truncated { path: path.into() });
        }
        Ok(RecordingReader { path: path.into(), bytes, recovered: None })
    }

    /// Reads `path` like [`open`](Self::open), but a truncated file (a recorder that crashed,
    /// or one still writing) is recovered in memory up to its last complete record; the file
    /// on disk is left alone. [`recovered`](Self::recovered) says whether that happened.
    pub fn open_recovering(path: &Path) -> Result<Self> {
        let bytes = read_mcap(path)?;
        if bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC) {
            return Ok(RecordingReader { path: path.into(), bytes, recovered: None });
        }
        let (report, out) = recover_bytes(&bytes, std::io::Cursor::new(Vec::new())).map_err(|source| RecordingError::Mcap { path: path.into(), source })?;
        Ok(RecordingReader { path: path.into(), bytes: out.into_inner(), recovered: Some(report) })
    }

    /// What recovery found, when [`open_recovering`](Self::open_recovering) had to recover.
    pub fn recovered(&self) -> Option<&RecoveryReport> {
        self.recovered.as_ref()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The whole (possibly recovered) file.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Message count and time range, from the summary.
    pub fn stats(&self) -> Result<Stats> {
        Ok(stats_of(&self.summary()?))
    }

    /// Every metadata record, by name (of a name written twice, the last record, as
    /// [`metadata`](Self::metadata) reads it).
    pub fn all_metadata(&self) -> Result<BTreeMap<String, BTreeMap<String, String>>> {
        let summary = self.summary()?;
        let mut out = BTreeMap::new();
        for index in &summary.metadata_indexes {
            let m = self.read_metadata(index)?;
            out.insert(m.name, m.metadata);
        }
        Ok(out)
    }

    /// Every message, in file order. Every length in the file is bounded before anything is
    /// allocated for it (see [`record_length_limit`]): a corrupt or hostile file gives an error,
    /// never a huge allocation or a panic.
    pub fn messages(&self) -> Result<impl Iterator<Item = Result<RawMessage<'_>>> + '_> {
        Ok(bounded_messages(&self.bytes).map(move |m| {
            let m = m.map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?;
            Ok(RawMessage {
                topic: m.channel.topic.clone(),
                schema_name: m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                log_ns: m.log_time,
                data: m.data,
            })
        }))
    }

    /// Decodes a message's JSON payload.
    pub fn decode<T: DeserializeOwned>(&self, m: &RawMessage<'_>) -> Result<T> {
        serde_json::from_slice(&m.data).map_err(|source| RecordingError::Decode { path: self.path.clone(), topic: m.topic.clone(), log_ns: m.log_ns, source })
    }

    fn summary(&self) -> Result<mcap::Summary> {
        guarded(|| mcap::Summary::read(&self.bytes))
            .map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?
            .ok_or_else(|| RecordingError::Truncated { path: self.path.clone() })
    }

    /// Channels with their schema and message counts, sorted by topic.
    pub fn channels(&self) -> Result<Vec<ChannelSummary>> {
        Ok(channels_of(&self.summary()?))
    }

    /// The metadata record called `name`, if any (of several, the last).
    pub fn metadata(&self, name: &str) -> Result<Option<BTreeMap<String, String>>> {
        let summary = self.summary()?;
        let Some(index) = last_metadata_index(&summary, name) else { return Ok(None) };
        Ok(Some(self.read_metadata(index)?.metadata))
    }

    /// One metadata record by its index, the index's offset and length checked against the
    /// file first (`mcap::read::metadata` adds them unchecked).
    fn read_metadata(&self, index: &mcap::records::MetadataIndex) -> Result<mcap::records::Metadata> {
        metadata_inside(&self.path, index, self.bytes.len() as u64)?;
        guarded(|| mcap::read::metadata(&self.bytes, index)).map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })
    }
}

/// The longest record a reader of `file_len` bytes accepts, checked before anything is
/// allocated for it: a record outside a chunk cannot be longer than the file; one inside a
/// zstd chunk is at most [`MAX_INFLATION`] times the file (our JSON compresses about 5x), and
/// never over [`MAX_RECORD`]. A corrupt length (all ones, a flipped high bit) is an error, not
/// an allocation of exabytes.
pub fn record_length_limit(file_len: usize) -> usize {
    file_len.saturating_mul(MAX_INFLATION).clamp(4096, MAX_RECORD)
}

/// How much larger than the file one decompressed record may be ([`record_length_limit`]).
pub const MAX_INFLATION: usize = 64;
/// The longest record any reader accepts, bytes (1 GiB).
pub const MAX_RECORD: usize = 1 << 30;

/// The messages of an MCAP file held in memory, like `mcap::MessageStream` but with every
/// length bounded by [`record_length_limit`] and a panic inside the MCAP reader (its
/// arithmetic on lengths it did not check) turned into an error that ends the stream.
pub fn bounded_messages(bytes: &[u8]) -> impl Iterator<Item = std::result::Result<mcap::Message<'static>, mcap::McapError>> + '_ {
    let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(record_length_limit(bytes.len()));
    let mut reader = mcap::io::MessageReader::new_with_options(std::io::Cursor::new(bytes), options);
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        let next = guarded(|| reader.next().transpose()).transpose();
        if !matches!(next, Some(Ok(_))) {
            done = true;
        }
        next
    })
}

/// Runs an MCAP reader call, turning a panic inside it (arithmetic on a corrupt length the
/// crate does not check first) into an error; the panic message is not printed, the error says
/// what happened. Allocation is bounded separately, by [`record_length_limit`].
pub(crate) fn guarded<T>(f: impl FnOnce() -> std::result::Result<T, mcap::McapError>) -> std::result::Result<T, mcap::McapError> {
    quiet_panics::install();
    quiet_panics::QUIET.with(|q| q.set(q.get() + 1));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    quiet_panics::QUIET.with(|q| q.set(q.get().saturating_sub(1)));
    match r {
        Ok(r) => r,
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown failure".to_string());
            Err(mcap::McapError::Io(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("corrupt MCAP data: the reader failed on a malformed record ({what})"),
            )))
        }
    }
}

/// A panic hook that stays silent for panics inside [`guarded`] (on this thread) and hands
/// every other panic to the hook that was there before.
mod quiet_panics {
    use std::cell::Cell;
    use std::sync::Once;

    thread_local! {
        pub(crate) static QUIET: Cell<u32> = const { Cell::new(0) };
    }

    pub(crate) fn install() {
        static ONCE: Once = Once::new();
        ONCE.call_once(|| {
            let previous = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                if QUIET.with(|q| q.get()) == 0 {
                    previous(info);
                }
            }));
        });
    }
}

/// Reads a file, refusing anything that does not start with the MCAP magic.
fn read_mcap(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
    if !bytes.starts_with(MAGIC) {
        return Err(RecordingError::Foreign { path: path.into() });
    }
    Ok(bytes)
}

/// Writes a dataset file: the windows on [`DATASET_TOPIC`] and `info` as metadata.
pub fn write_dataset<'a>(path: &Path, info: &DatasetInfo, windows: impl IntoIterator<Item = &'a DatasetWindow>) -> Result<()> {
    let mut w = RecordingWriter::create(path, info.synthetic)?;
    let spec = dataset_window_spec();
    for (i, win) in windows.into_iter().enumerate() {
        // Log time = index: windows of many recordings share one file, in order.
        w.write(DATASET_TOPIC, &spec, i as i64, win)?;
    }
    let json = serde_json::to_string(info).map_err(|e| RecordingError::Invalid { path: path.into(), what: e.to_string() })?;
    let mut meta = BTreeMap::new();
    meta.insert("info".to_string(), json);
    meta.insert("synthetic".to_string(), info.synthetic.to_string());
    w.write_metadata(DATASET_METADATA, meta)?;
    w.finish()
}

/// Reads a dataset file written by [`write_dataset`], checking every window's size.
pub fn read_dataset(path: &Path) -> Result<(DatasetInfo, Vec<DatasetWindow>)> {
    let r = RecordingReader::open(path)?;
    let invalid = |what: String| RecordingError::Invalid { path: path.into(), what };
    let meta = r
        .metadata(DATASET_METADATA)?
        .ok_or_else(|| invalid(format!("not a dataset: no `{DATASET_METADATA}` metadata (is it a recording? run `diverwatch features` on it)")))?;
    let info: DatasetInfo =
        serde_json::from_str(meta.get("info").map(String::as_str).unwrap_or("")).map_err(|e| invalid(format!("dataset metadata does not decode: {e}")))?;
    let expected = info.n * info.layout.channels();
    let mut windows = Vec::new();
    for m in r.messages()? {
        let m = m?;
        if m.topic != DATASET_TOPIC {
            continue;
        }
        let w: DatasetWindow = r.decode(&m)?;
        if w.data.len() != expected {
            return Err(invalid(format!(
                "window {} has {} values, the dataset's layout {} x {} needs {expected}",
                windows.len(),
                w.data.len(),
                info.n,
                info.layout.channels()
            )));
        }
        windows.push(w);
    }
    Ok((info, windows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::{FeatureLayout, PoseSource};

    fn info() -> DatasetInfo {
        DatasetInfo {
            layout: FeatureLayout::Rot,
            n: 2,
            dt: 0.1,
            stride: 1,
            channels: vec!["rot.x".into(), "rot.y".into(), "rot.z".into()],
            source: PoseSource::Truth,
            synthetic: true,
            recordings: vec!["a".into()],
            windows: 1,
            lifter: None,
        }
    }

    fn window(values: usize) -> DatasetWindow {
        DatasetWindow {
            recording: "a".into(),
            diver: "a/0".into(),
            track_id: 0,
            start_ns: 0,
            end_ns: 100,
            label: 1,
            swimming_fraction: 1.0,
            activity: "flutter_kick".into(),
            data: vec![0.5; values],
        }
    }

    #[test]
    fn datasets_round_trip_and_wrong_sizes_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.mcap");
        write_dataset(&path, &info(), &[window(6)]).unwrap();
        let (i, w) = read_dataset(&path).unwrap();
        assert_eq!((i, w), (info(), vec![window(6)]));
        write_dataset(&path, &info(), &[window(5)]).unwrap();
        let err = read_dataset(&path).unwrap_err().to_string();
        assert!(err.contains("window 0 has 5 values"), "{err}");
    }

    #[test]
    fn foreign_truncated_and_missing_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let foreign = dir.path().join("f.mcap");
        std::fs::write(&foreign, b"PK\x03\x04 this is a zip file").unwrap();
        assert!(matches!(RecordingReader::open(&foreign), Err(RecordingError::Foreign { .. })));
        let good = dir.path().join("g.mcap");
        write_dataset(&good, &info(), &[window(6)]).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("t.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = RecordingReader::open(&cut).err().unwrap();
        assert!(err.to_string().contains("truncated"), "{err}");
        assert!(matches!(RecordingReader::open(&dir.path().join("none.mcap")), Err(RecordingError::Io { .. })));
        // A recording is not a dataset.
        let mut w = RecordingWriter::create(&good, false).unwrap();
        w.write("x", &dataset_window_spec(), 0, &window(1)).unwrap();
        w.finish().unwrap();
        let err = read_dataset(&good).unwrap_err().to_string();
        assert!(err.contains("not a dataset"), "{err}");
    }

    #[test]
    fn channels_carry_their_schema_counts_and_synthetic_flag() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut w = RecordingWriter::create(&path, true).unwrap();
        for i in 0..3 {
            w.write("a/b", &dataset_window_spec(), i, &window(1)).unwrap();
        }
        w.finish().unwrap();
        let r = RecordingReader::open(&path).unwrap();
        let ch = r.channels().unwrap();
        assert_eq!(ch.len(), 1);
        assert_eq!((ch[0].topic.as_str(), ch[0].schema_name.as_str(), ch[0].messages), ("a/b", "diverwatch.DatasetWindow", 3));
        assert_eq!(ch[0].metadata.get("synthetic").map(String::as_str), Some("true"));
        let first = r.messages().unwrap().next().unwrap().unwrap();
        assert_eq!(r.decode::<DatasetWindow>(&first).unwrap(), window(1));
        assert!(r.decode::<diverwatch_proto::Alert>(&first).is_err());
    }

    #[test]
    fn channels_beyond_the_bound_are_refused_and_the_file_goes_on() {
        use diverwatch_proto::{Header, Pose3d, PoseFrame, PoseSource, Topic};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        // Poses have a display channel each: 2 channels a diver, 3 divers in 7 channels.
        let mut w = RecordingWriter::create(&path, false).unwrap().with_display(true).with_max_channels(7);
        let pose = |track: u32, t: i64| {
            let p = Pose3d {
                header: Header { robot: "r".into(), seq: 0, capture_ns: t },
                track_id: track,
                source: PoseSource::Lifted,
                frame: PoseFrame::Camera,
                joints: vec![[0.0, 0.0, 2.0]; 12],
                confidence: vec![0.9; 12],
                delay_ns: 0,
            };
            serde_json::to_vec(&p).unwrap()
        };
        let (mut ok, mut refused) = (0, 0);
        for track in 0..20_000 {
            match w.write_key_bytes(&KeyExpr::new("r", Topic::Pose3d { track }), 0, &pose(track, 0)) {
                Ok(()) => ok += 1,
                Err(RecordingError::ChannelLimit { topic, limit, .. }) => {
                    assert_eq!((topic, limit), (format!("diverwatch/r/diver/{track}/pose3d"), 7));
                    refused += 1;
                }
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!((ok, refused, w.channel_count()), (3, 20_000 - 3, 6));
        // The one channel left takes a message without display; the accepted divers go on.
        w.write_key_bytes(&KeyExpr::new("r", Topic::Alert), 1, b"{}").unwrap();
        w.write_key_bytes(&KeyExpr::new("r", Topic::Pose3d { track: 1 }), 2, &pose(1, 2)).unwrap();
        assert!(matches!(w.write_bytes("x", &dataset_window_spec(), 3, b"{}"), Err(RecordingError::ChannelLimit { .. })));
        w.finish().unwrap();
        let ch = RecordingReader::open(&path).unwrap().channels().unwrap();
        assert_eq!(ch.len(), 7);
        let diver1 = ch.iter().find(|c| c.topic == "diverwatch/r/diver/1/pose3d").map(|c| c.messages);
        assert_eq!(diver1, Some(2));
    }
}
