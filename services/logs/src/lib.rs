//! Remote log retrieval: the recordings of a directory listed (robot, time range, size,
//! channels, from each file's MCAP summary), downloaded whole (HTTP range requests), or cut to
//! a time range and channel subset as a new, valid, indexed MCAP file made on the fly.
//!
//! - Pure functions: [`list`], [`info`], [`resolve`] (which refuses path traversal) and
//!   [`slice`].
//! - [`router`]: the HTTP API, `GET /api/recordings`, `GET /api/recordings/{name}` and
//!   `GET /api/recordings/{name}/slice?start_s=&end_s=&channels=a,b`; [`routes`] is the same
//!   relative to its mount point, for nesting at `/api/recordings`.
//! - [`zenoh_request`] / [`answer`] / [`chunks`]: the same list, files and slices over a Zenoh
//!   queryable on `diverwatch/<robot>/recordings/**`, answered in numbered chunks that the
//!   asker puts back together ([`Reassembly`]) (the shell that declares it is `diverwatch logs
//!   serve` and the recorder).
//!
//! Nothing here holds a recording in memory: listings read each file's summary, slices are cut
//! in one pass into a scratch file, and files and slices are sent as they are read.
//!
//! **No authentication here.** [`router`] and [`routes`] serve whatever they are given to
//! whoever asks: they are meant to be nested by the topside server (`diverwatch topside`) behind
//! its token middleware (every recording download requires a token, sent as
//! `Authorization: Bearer <token>`, which `diverwatch logs` does). Never serve them on their own
//! on a network.
//!
//! Times are seconds on the recording's log-time clock (the capture time of each message: Unix
//! time for live recordings, seconds since the start of the dive for simulated ones), the same
//! numbers the listing shows as `start_s` and `end_s`. A file still being written (or left
//! without its summary by a crash) is read up to its last complete record and listed with
//! `complete: false`.

use axum::Json;
use axum::body::Body;
use axum::extract::{Path as UrlPath, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use diverwatch_recording::{MessageFilter, RecordingError, open_for_rewrite, rewrite};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

mod chunks;
pub use chunks::{CHUNK_BYTES, CHUNK_HEADER, Reassembly, chunks};

/// Name of the metadata record a slice carries: where it was cut from.
pub const SLICE_METADATA: &str = "diverwatch.slice";

#[derive(Debug, Error)]
pub enum LogsError {
    #[error("bad recording name `{0}`: a plain file name ending in .mcap (letters, digits, `-`, `_`, `.`), no path")]
    BadName(String),
    #[error("no recording `{0}`")]
    NotFound(String),
    #[error("{0}")]
    BadRequest(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// An answer over Zenoh that did not arrive whole ([`Reassembly`]).
    #[error("{0}")]
    Transfer(String),
    /// An error as answered to a remote client ([`LogsError::for_client`]).
    #[error("{message}")]
    Answer { status: StatusCode, message: String },
}

impl LogsError {
    /// The HTTP status this error answers with.
    pub fn status(&self) -> StatusCode {
        match self {
            LogsError::BadName(_) | LogsError::BadRequest(_) => StatusCode::BAD_REQUEST,
            LogsError::NotFound(_) => StatusCode::NOT_FOUND,
            // A file that is not a readable recording (not MCAP, torn, damaged) is what was
            // asked for, not a fault of the server (issue 14: a slice of one answered 500).
            LogsError::Recording(RecordingError::Io { .. }) => StatusCode::INTERNAL_SERVER_ERROR,
            LogsError::Recording(_) => StatusCode::UNPROCESSABLE_ENTITY,
            LogsError::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
            LogsError::Transfer(_) => StatusCode::BAD_GATEWAY,
            LogsError::Answer { status, .. } => *status,
        }
    }

    /// The error as told to a remote client: the same words and status, without where the
    /// recordings lie on the server (issue 14: a slice of a damaged file answered with the
    /// server's absolute path). Recordings are named by their file name.
    pub fn for_client(self, dir: &Path) -> LogsError {
        let status = self.status();
        let mut message = self.to_string();
        let dirs = [Some(dir.to_path_buf()), std::fs::canonicalize(dir).ok()];
        for d in dirs.into_iter().flatten() {
            let d = d.display().to_string();
            if !d.is_empty() {
                message = message.replace(&format!("{}/", d.trim_end_matches('/')), "").replace(&d, "<recordings>");
            }
        }
        LogsError::Answer { status, message }
    }
}

impl IntoResponse for LogsError {
    fn into_response(self) -> Response {
        (self.status(), Json(serde_json::json!({ "error": self.to_string() }))).into_response()
    }
}

type Result<T> = std::result::Result<T, LogsError>;

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
}

/// One recording, as listed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingInfo {
    /// File name, the key of every other request.
    pub name: String,
    /// From the `diverwatch.recording` metadata, else the robot of the most messages' keys.
    pub robot: Option<String>,
    pub size_bytes: u64,
    pub messages: u64,
    /// Log time of the first and last message, ns and s (0 when empty).
    pub start_ns: u64,
    pub end_ns: u64,
    pub start_s: f64,
    pub end_s: f64,
    pub duration_s: f64,
    /// False for a file still being written or cut by a crash (listed up to its last complete
    /// record).
    pub complete: bool,
    pub synthetic: bool,
    pub channels: Vec<ChannelInfo>,
}

/// A recording name is a plain file name: no separators, no `..`, not hidden, `.mcap`.
pub fn check_name(name: &str) -> Result<()> {
    let ok = name.len() <= 255
        && name.ends_with(".mcap")
        && name.len() > ".mcap".len()
        && !name.starts_with('.')
        && !name.contains("..")
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok { Ok(()) } else { Err(LogsError::BadName(name.to_string())) }
}

/// The path of recording `name` in `dir`: refuses bad names, and names that are not a regular
/// file directly in `dir`. A symbolic link is refused even when it points at a recording (issue
/// 14: a link to `/etc/passwd` in the recordings directory served it), and so is any path that
/// does not resolve inside the directory. Refusals answer "no recording", as for a missing
/// file, so nothing is said about what lies outside.
pub fn resolve(dir: &Path, name: &str) -> Result<PathBuf> {
    check_name(name)?;
    let path = dir.join(name);
    let not_found = || LogsError::NotFound(name.to_string());
    // Not followed: the entry itself must be a regular file.
    let meta = std::fs::symlink_metadata(&path).map_err(|_| not_found())?;
    if !meta.file_type().is_file() {
        return Err(not_found());
    }
    // And it must resolve inside the directory (the directory itself may be a link).
    let (Ok(real_dir), Ok(real)) = (std::fs::canonicalize(dir), std::fs::canonicalize(&path)) else { return Err(not_found()) };
    if real.parent() != Some(real_dir.as_path()) {
        return Err(not_found());
    }
    Ok(path)
}

fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// What the listing says about one file.
pub fn info(path: &Path) -> Result<RecordingInfo> {
    let size_bytes = std::fs::metadata(path).map_err(|source| LogsError::Io { path: path.into(), source })?.len();
    // A complete file from its summary alone (not read whole: listings of big files in
    // parallel must not hold them all in memory); one without a summary (torn, or still being
    // written) is read and recovered.
    let (stats, channels, meta, complete) = match diverwatch_recording::RecordingOutline::open(path)? {
        Some(mut o) => (o.stats(), o.channels(), o.metadata(diverwatch_proto::RECORDING_METADATA)?, true),
        None => {
            let mut o = recovered_outline(path)?;
            (o.stats(), o.channels(), o.metadata(diverwatch_proto::RECORDING_METADATA)?, false)
        }
    };
    let channels: Vec<ChannelInfo> = channels.into_iter().map(|c| ChannelInfo { topic: c.topic, schema: c.schema_name, messages: c.messages }).collect();
    let meta = meta.unwrap_or_default();
    let robot = meta.get("robot").cloned().or_else(|| {
        let mut by_robot: BTreeMap<String, u64> = BTreeMap::new();
        for c in &channels {
            if let Some(k) = diverwatch_proto::KeyExpr::parse(&c.topic) {
                *by_robot.entry(k.robot).or_default() += c.messages;
            }
        }
        by_robot.into_iter().max_by_key(|(_, n)| *n).map(|(r, _)| r)
    });
    let synthetic = meta.get("synthetic").is_some_and(|v| v == "true");
    Ok(RecordingInfo {
        name: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        robot,
        size_bytes,
        messages: stats.messages,
        start_ns: stats.start_ns,
        end_ns: stats.end_ns,
        start_s: seconds(stats.start_ns),
        end_s: seconds(stats.end_ns),
        duration_s: seconds(stats.end_ns.saturating_sub(stats.start_ns)),
        complete,
        synthetic,
        channels,
    })
}

/// The outline of a recording without a readable summary (torn by a crash, or still being
/// written): its complete records recovered in one pass into a [`scratch_file`] beside it, and
/// that file outlined. One that ends as a complete file does is refused: its summary is damaged.
fn recovered_outline(path: &Path) -> Result<diverwatch_recording::RecordingOutline> {
    let (src, len, ends_with_magic) = open_for_rewrite(path)?;
    if ends_with_magic {
        return Err(LogsError::Recording(RecordingError::Invalid { path: path.into(), what: "damaged MCAP file: its summary does not read".into() }));
    }
    let scratch = scratch_file(path.parent().unwrap_or(Path::new(".")))?;
    let mcap_err = |source| LogsError::Recording(RecordingError::Mcap { path: path.into(), source });
    let (_, out) = rewrite(src, len, false, BufWriter::new(scratch), &MessageFilter::all(), &[]).map_err(mcap_err)?;
    let file = out.into_inner().map_err(|e| LogsError::Io { path: path.into(), source: e.into_error() })?;
    diverwatch_recording::RecordingOutline::from_file(file, path)?
        .ok_or_else(|| LogsError::Recording(RecordingError::Invalid { path: path.into(), what: "its recovered copy has no summary".into() }))
}

/// Every `.mcap` recording directly in `dir`, sorted by name. Files that cannot be read are
/// left out of the list with a line on stderr, so one bad file does not hide the others.
pub fn list(dir: &Path) -> Result<Vec<RecordingInfo>> {
    let entries = std::fs::read_dir(dir).map_err(|source| LogsError::Io { path: dir.into(), source })?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|n| check_name(n).is_ok())
        .collect();
    names.sort();
    let mut out = Vec::new();
    for n in names {
        // What is listed is exactly what can be fetched: the same checks as a download.
        let Ok(path) = resolve(dir, &n) else { continue };
        match info(&path) {
            Ok(i) => out.push(i),
            Err(e) => eprintln!("logs: {n} left out of the listing: {e}"),
        }
    }
    Ok(out)
}

/// A time range and channel subset; `None` means unbounded / every channel.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SliceRequest {
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    /// Comma-separated exact topic names.
    pub channels: Option<String>,
}

impl SliceRequest {
    pub fn is_whole(&self) -> bool {
        self.start_s.is_none() && self.end_s.is_none() && self.channels.as_deref().is_none_or(|c| c.trim().is_empty())
    }

    fn channel_set(&self) -> Option<BTreeSet<String>> {
        let c = self.channels.as_deref()?;
        let set: BTreeSet<String> = c.split(',').map(str::trim).filter(|s| !s.is_empty()).map(str::to_string).collect();
        if set.is_empty() { None } else { Some(set) }
    }

    /// The range in ns, inclusive at both ends; refuses non-finite, negative or reversed times.
    fn range_ns(&self) -> Result<(u64, u64)> {
        let ns = |what: &str, v: Option<f64>, default: u64| -> Result<u64> {
            match v {
                None => Ok(default),
                Some(s) if s.is_finite() && s >= 0.0 => Ok((s * 1e9).round() as u64),
                Some(s) => Err(LogsError::BadRequest(format!("{what} must be a non-negative number of seconds, got {s}"))),
            }
        };
        let (a, b) = (ns("start_s", self.start_s, 0)?, ns("end_s", self.end_s, u64::MAX)?);
        if a > b {
            return Err(LogsError::BadRequest(format!("start_s {} is after end_s {}", a as f64 * 1e-9, b as f64 * 1e-9)));
        }
        Ok((a, b))
    }
}

/// What a slice holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SliceReport {
    pub messages: u64,
    pub channels: Vec<String>,
    pub bytes: u64,
}

/// Cuts the messages of recording `path` with log time in [start_s, end_s] on the requested
/// channels into a new MCAP file written to `out` (schemas, channel metadata and metadata
/// records kept, plus a `diverwatch.slice` record saying where it came from), in one pass over
/// the file that holds one chunk at a time (issue 14: a slice read the whole recording and
/// built the whole answer in memory). A file still being written (or torn by a crash) is cut
/// up to its last complete record; a complete file that does not read to its end is refused as
/// damaged. Unknown channels are refused with the list of the recording's own.
pub fn slice<W: Write + Seek>(path: &Path, req: &SliceRequest, out: W) -> Result<(SliceReport, W)> {
    let (start, end) = req.range_ns()?;
    let wanted = req.channel_set();
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), file_name.clone());
    meta.insert("start_s".to_string(), req.start_s.map(|s| s.to_string()).unwrap_or_default());
    meta.insert("end_s".to_string(), req.end_s.map(|s| s.to_string()).unwrap_or_default());
    meta.insert("channels".to_string(), req.channels.clone().unwrap_or_default());
    let filter = MessageFilter { topics: wanted.clone(), log_ns: start..=end };
    let (src, len, ends_with_magic) = open_for_rewrite(path)?;
    let mcap_err = |source| LogsError::Recording(RecordingError::Mcap { path: path.into(), source });
    let (report, mut out) = rewrite(src, len, ends_with_magic, out, &filter, &[(SLICE_METADATA.to_string(), meta)]).map_err(mcap_err)?;
    if ends_with_magic && !report.complete {
        return Err(LogsError::Recording(RecordingError::Invalid {
            path: path.into(),
            what: format!("damaged MCAP file: {}", report.stopped_by.unwrap_or_default()),
        }));
    }
    if let Some(w) = &wanted {
        let unknown: Vec<&String> = w.iter().filter(|c| report.topics.binary_search(c).is_err()).collect();
        if !unknown.is_empty() {
            return Err(LogsError::BadRequest(format!("no channel {unknown:?} in {file_name}; it has: {}", report.topics.join(", "))));
        }
    }
    let bytes = out.seek(SeekFrom::End(0)).map_err(|source| LogsError::Io { path: path.into(), source })?;
    Ok((SliceReport { messages: report.messages, channels: report.topics_with_messages, bytes }, out))
}

/// A scratch file for a slice being made: unnamed (never listed, gone when closed), in the
/// recordings directory, which is where the disk space for recordings is (a robot's `/tmp` may
/// be memory), else in the system's temporary directory.
pub fn scratch_file(dir: &Path) -> Result<File> {
    tempfile::tempfile_in(dir).or_else(|_| tempfile::tempfile()).map_err(|source| LogsError::Io { path: dir.into(), source })
}

/// A slice made into a [`scratch_file`], rewound for reading: the file and its length.
pub fn slice_to_scratch(dir: &Path, path: &Path, req: &SliceRequest) -> Result<(File, SliceReport)> {
    let (rep, out) = slice(path, req, BufWriter::new(scratch_file(dir)?))?;
    let mut file = out.into_inner().map_err(|e| LogsError::Io { path: path.into(), source: e.into_error() })?;
    file.seek(SeekFrom::Start(0)).map_err(|source| LogsError::Io { path: path.into(), source })?;
    Ok((file, rep))
}

/// A request over Zenoh, from the part of the key after `diverwatch/<robot>/recordings/` and
/// the selector's parameters (`start_s=1.5;end_s=9;channels=a,b`).
#[derive(Debug, Clone, PartialEq)]
pub enum ZenohRequest {
    List,
    Get { name: String, slice: SliceRequest },
}

/// Parses a query on the recordings queryable.
pub fn zenoh_request(suffix: &str, params: &str) -> Result<ZenohRequest> {
    if suffix == "list" || suffix.is_empty() {
        return Ok(ZenohRequest::List);
    }
    check_name(suffix)?;
    let mut slice = SliceRequest::default();
    for kv in params.split([';', '&']).filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        let num = |v: &str| v.parse::<f64>().map_err(|_| LogsError::BadRequest(format!("{k}={v} is not a number")));
        match k {
            "start_s" => slice.start_s = Some(num(v)?),
            "end_s" => slice.end_s = Some(num(v)?),
            "channels" => slice.channels = Some(v.to_string()),
            other => return Err(LogsError::BadRequest(format!("unknown parameter `{other}` (start_s, end_s, channels)"))),
        }
    }
    Ok(ZenohRequest::Get { name: suffix.to_string(), slice })
}

/// The answer to a Zenoh request, to be sent in [`chunks`]: the JSON list, or an open file
/// (the recording itself, or a slice of it made into a [`scratch_file`]) and its length, read
/// as it is sent.
pub enum Answer {
    List(Vec<u8>),
    File { file: File, len: u64 },
}

impl Answer {
    /// The answer as bytes to read and their number, for [`chunks`].
    pub fn into_reader(self) -> (Box<dyn std::io::Read + Send>, u64) {
        match self {
            Answer::List(bytes) => {
                let len = bytes.len() as u64;
                (Box::new(std::io::Cursor::new(bytes)), len)
            }
            Answer::File { file, len } => (Box::new(file), len),
        }
    }
}

/// The answer to a Zenoh request; an error as told to the client ([`LogsError::for_client`]).
pub fn answer(dir: &Path, req: &ZenohRequest) -> Result<Answer> {
    answer_inner(dir, req).map_err(|e| e.for_client(dir))
}

fn answer_inner(dir: &Path, req: &ZenohRequest) -> Result<Answer> {
    match req {
        ZenohRequest::List => {
            let l = list(dir)?;
            serde_json::to_vec(&l).map(Answer::List).map_err(|e| LogsError::BadRequest(e.to_string()))
        }
        ZenohRequest::Get { name, slice: s } => {
            let path = resolve(dir, name)?;
            if s.is_whole() {
                let io = |source| LogsError::Io { path: path.clone(), source };
                let file = File::open(&path).map_err(io)?;
                let len = file.metadata().map_err(io)?.len();
                Ok(Answer::File { file, len })
            } else {
                let (file, rep) = slice_to_scratch(dir, &path, s)?;
                Ok(Answer::File { file, len: rep.bytes })
            }
        }
    }
}

/// Where [`router`] puts the API, and where [`routes`] is meant to be nested.
pub const API_PREFIX: &str = "/api/recordings";

/// The HTTP API over the recordings in `dir`, at [`API_PREFIX`]: `GET /api/recordings`,
/// `GET /api/recordings/{name}`, `GET /api/recordings/{name}/slice`. No authentication (see
/// the crate docs).
pub fn router(dir: PathBuf) -> axum::Router {
    axum::Router::new().nest(API_PREFIX, routes(dir))
}

/// The same API relative to where it is nested (`/`, `/{name}`, `/{name}/slice`): the topside
/// nests it with `Router::nest("/api/recordings", routes(dir))` behind its token middleware.
pub fn routes(dir: PathBuf) -> axum::Router {
    axum::Router::new()
        .route("/", get(list_handler))
        .route("/{name}", get(download_handler))
        .route("/{name}/slice", get(slice_handler))
        .with_state(Arc::new(dir))
}

/// Runs blocking file work off the async workers.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T> + Send + 'static) -> Result<T> {
    tokio::task::spawn_blocking(f).await.map_err(|e| LogsError::BadRequest(format!("worker failed: {e}")))?
}

async fn list_handler(State(dir): State<Arc<PathBuf>>) -> Result<Json<Vec<RecordingInfo>>> {
    let d = dir.clone();
    blocking(move || list(&d)).await.map(Json).map_err(|e| e.for_client(&dir))
}

fn disposition(name: &str) -> String {
    // Names passed check_name: no quotes or control characters to escape.
    format!("attachment; filename=\"{name}\"")
}

async fn download_handler(State(dir): State<Arc<PathBuf>>, UrlPath(name): UrlPath<String>, req: Request) -> Result<Response> {
    use tower::ServiceExt;
    let path = resolve(&dir, &name)?;
    // ServeFile answers Range requests (206 with the bytes, 416 out of range) and HEAD.
    let res = match tower_http::services::ServeFile::new(&path).oneshot(req).await {
        Ok(res) => res,
        Err(never) => match never {},
    };
    let mut res = res.map(Body::new);
    if let Ok(v) = disposition(&name).parse() {
        res.headers_mut().insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(res)
}

async fn slice_handler(State(dir): State<Arc<PathBuf>>, UrlPath(name): UrlPath<String>, Query(q): Query<SliceRequest>) -> Result<Response> {
    let path = resolve(&dir, &name)?;
    let d = dir.clone();
    let (file, rep) = blocking(move || slice_to_scratch(&d, &path, &q)).await.map_err(|e| e.for_client(&dir))?;
    let out_name = format!("{}_slice.mcap", name.trim_end_matches(".mcap"));
    // Sent as it is read from the scratch file, which is gone once the answer is.
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(tokio::fs::File::from_std(file)));
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (header::CONTENT_LENGTH, rep.bytes.to_string()),
            (header::CONTENT_DISPOSITION, disposition(&out_name)),
            (header::HeaderName::from_static("x-diverwatch-messages"), rep.messages.to_string()),
        ],
        body,
    )
        .into_response())
}

#[cfg(test)]
mod tests;
