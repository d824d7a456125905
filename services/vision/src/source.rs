//! Where frames come from: a directory of images, a video file (decoded by the `ffmpeg` command
//! line tool from Debian, frames piped as raw RGB), an MCAP recording with
//! `foxglove.CompressedImage` or `foxglove.RawImage` channels, or a V4L2 camera (`/dev/videoN`,
//! read by the same `ffmpeg` through its `v4l2` input, stamped with the wall clock).
//!
//! [`open`] picks by the path: a directory, a `.mcap` file, `/dev/video*`, else a video file.
//! Every source is an iterator of [`Frame`]s with capture times; files without their own
//! timestamps get `index / fps`.

use crate::foxglove;
use image::RgbImage;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

/// One camera frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Index since the start of the source.
    pub index: u64,
    /// Capture time, ns (the source's own timestamps, else `index / fps`).
    pub capture_ns: i64,
    pub image: RgbImage,
    /// Where it came from (file name, `video@frame`, `topic@log_time`).
    pub origin: String,
}

/// Why a source failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("{0}")]
    Unsupported(String),
}

/// Settings common to every source.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceOptions {
    /// Frame rate for sources without timestamps (image directories), and the rate a video is
    /// resampled to when `resample` is set.
    pub fps: f64,
    /// Videos: resample to `fps` (ffmpeg's `fps` filter) instead of the file's own rate.
    pub resample: bool,
    /// MCAP: only this topic (else every image channel).
    pub topic: Option<String>,
}

impl Default for SourceOptions {
    fn default() -> Self {
        SourceOptions { fps: 10.0, resample: false, topic: None }
    }
}

/// An open frame source.
pub enum FrameSource {
    Images(ImageDir),
    Video(Video),
    Mcap(McapImages),
}

impl FrameSource {
    /// What this source reads, for progress lines.
    pub fn describe(&self) -> String {
        match self {
            FrameSource::Images(s) => format!("{} images in {}", s.files.len(), s.dir.display()),
            FrameSource::Video(v) => format!("video {} ({} x {}, {:.2} fps)", v.path.display(), v.width, v.height, v.fps),
            FrameSource::Mcap(m) => format!("{} image messages in {}", m.messages.len(), m.path.display()),
        }
    }

    /// Frames this source will give, when known.
    pub fn len_hint(&self) -> Option<u64> {
        match self {
            FrameSource::Images(s) => Some(s.files.len() as u64),
            FrameSource::Video(v) => v.frames,
            FrameSource::Mcap(m) => Some(m.messages.len() as u64),
        }
    }
}

impl Iterator for FrameSource {
    type Item = Result<Frame, SourceError>;
    fn next(&mut self) -> Option<Self::Item> {
        match self {
            FrameSource::Images(s) => s.next(),
            FrameSource::Video(v) => v.next(),
            FrameSource::Mcap(m) => m.next(),
        }
    }
}

/// Opens `path` as the right kind of source.
pub fn open(path: &Path, opts: &SourceOptions) -> Result<FrameSource, SourceError> {
    if !(opts.fps.is_finite() && opts.fps > 0.0) {
        return Err(SourceError::Invalid { path: path.into(), what: format!("frame rate {} must be a positive number", opts.fps) });
    }
    if path.starts_with("/dev") && path.file_name().is_some_and(|n| n.to_string_lossy().starts_with("video")) {
        return open_v4l2(path, opts);
    }
    if path.is_dir() {
        return ImageDir::open(path, opts.fps).map(FrameSource::Images);
    }
    if !path.exists() {
        return Err(SourceError::Io { path: path.into(), source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory") });
    }
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap")) {
        return McapImages::open(path, opts.topic.as_deref()).map(FrameSource::Mcap);
    }
    Video::open(path, opts).map(FrameSource::Video)
}

/// A V4L2 camera through ffmpeg's `v4l2` input: no native library to build against, the same
/// decoding path as video files; frames are stamped with the wall clock when read.
fn open_v4l2(path: &Path, opts: &SourceOptions) -> Result<FrameSource, SourceError> {
    if !path.exists() {
        return Err(SourceError::Invalid { path: path.into(), what: "no such V4L2 camera (is it plugged in, and is this user in the `video` group?)".into() });
    }
    Video::open_input(path, opts, Input::V4l2).map(FrameSource::Video)
}

fn frame_time(index: u64, fps: f64) -> i64 {
    (index as f64 * 1e9 / fps).round() as i64
}

/// The PNG and JPEG files of a directory, in file-name order.
pub struct ImageDir {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
}

impl ImageDir {
    pub fn open(dir: &Path, fps: f64) -> Result<ImageDir, SourceError> {
        let rd = std::fs::read_dir(dir).map_err(|source| SourceError::Io { path: dir.into(), source })?;
        let mut files = Vec::new();
        for e in rd {
            let p = e.map_err(|source| SourceError::Io { path: dir.into(), source })?.path();
            let ext = p.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
            if p.is_file() && matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
                files.push(p);
            }
        }
        if files.is_empty() {
            return Err(SourceError::Invalid { path: dir.into(), what: "no .png, .jpg or .jpeg files in this directory".into() });
        }
        files.sort();
        Ok(ImageDir { dir: dir.into(), files, next: 0, fps })
    }
}

impl Iterator for ImageDir {
    type Item = Result<Frame, SourceError>;
    fn next(&mut self) -> Option<Self::Item> {
        let path = self.files.get(self.next)?.clone();
        let index = self.next as u64;
        self.next += 1;
        Some(
            image::open(&path)
                .map(|i| Frame { index, capture_ns: frame_time(index, self.fps), image: i.to_rgb8(), origin: path.display().to_string() })
                .map_err(|e| SourceError::Invalid { path, what: format!("cannot decode the image: {e}") }),
        )
    }
}

/// A video file decoded by `ffmpeg` into raw RGB frames on a pipe.
/// What ffmpeg reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    File,
    V4l2,
}

impl Input {
    /// ffmpeg's (and ffprobe's) arguments before the path.
    fn format_args(self) -> &'static [&'static str] {
        match self {
            Input::File => &[],
            Input::V4l2 => &["-f", "v4l2"],
        }
    }
}

pub struct Video {
    input: Input,
    path: PathBuf,
    width: u32,
    height: u32,
    fps: f64,
    frames: Option<u64>,
    child: Option<Child>,
    stdout: Option<ChildStdout>,
    next: u64,
}

#[derive(serde::Deserialize)]
struct Probe {
    streams: Vec<ProbeStream>,
}

#[derive(serde::Deserialize)]
struct ProbeStream {
    width: u32,
    height: u32,
    avg_frame_rate: String,
    #[serde(default)]
    nb_frames: Option<String>,
}

fn ratio(s: &str) -> Option<f64> {
    let (n, d) = s.split_once('/').unwrap_or((s, "1"));
    let (n, d): (f64, f64) = (n.parse().ok()?, d.parse().ok()?);
    (d > 0.0 && n > 0.0).then_some(n / d)
}

fn tool_error(path: &Path, tool: &str, e: std::io::Error) -> SourceError {
    if e.kind() == std::io::ErrorKind::NotFound {
        SourceError::Unsupported(format!(
            "{}: video files are decoded by `{tool}`, which is not installed (Debian package ffmpeg; scripts/setup.sh installs it)",
            path.display()
        ))
    } else {
        SourceError::Io { path: path.into(), source: e }
    }
}

impl Video {
    pub fn open(path: &Path, opts: &SourceOptions) -> Result<Video, SourceError> {
        Self::open_input(path, opts, Input::File)
    }

    fn open_input(path: &Path, opts: &SourceOptions, input: Input) -> Result<Video, SourceError> {
        let out = Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height,avg_frame_rate,nb_frames", "-of", "json"])
            .args(input.format_args())
            .arg(path)
            .stdin(Stdio::null())
            .output()
            .map_err(|e| tool_error(path, "ffprobe", e))?;
        let invalid = |what: String| SourceError::Invalid { path: path.into(), what };
        if !out.status.success() {
            return Err(invalid(format!("not a video ffmpeg can read: {}", String::from_utf8_lossy(&out.stderr).trim())));
        }
        let probe: Probe = serde_json::from_slice(&out.stdout).map_err(|e| invalid(format!("unexpected ffprobe output: {e}")))?;
        let s = probe.streams.first().ok_or_else(|| invalid("no video stream".into()))?;
        if s.width == 0 || s.height == 0 {
            return Err(invalid(format!("video stream of size {} x {}", s.width, s.height)));
        }
        let native = ratio(&s.avg_frame_rate).ok_or_else(|| invalid(format!("unknown frame rate `{}`", s.avg_frame_rate)))?;
        let fps = if opts.resample { opts.fps } else { native };
        let frames = if opts.resample { None } else { s.nb_frames.as_deref().and_then(|n| n.parse().ok()) };
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-v", "error", "-nostdin"]).args(input.format_args()).arg("-i").arg(path);
        if opts.resample {
            cmd.args(["-vf", &format!("fps={fps}")]);
        }
        cmd.args(["-an", "-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"]);
        let mut child = cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().map_err(|e| tool_error(path, "ffmpeg", e))?;
        let stdout = child.stdout.take();
        Ok(Video { input, path: path.into(), width: s.width, height: s.height, fps, frames, child: Some(child), stdout, next: 0 })
    }

    /// Frames per second of the frames given.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    fn finish(&mut self) -> Option<Result<Frame, SourceError>> {
        self.stdout = None;
        let mut child = self.child.take()?;
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        match child.wait() {
            Ok(s) if s.success() => None,
            Ok(s) => {
                Some(Err(SourceError::Invalid { path: self.path.clone(), what: format!("ffmpeg failed ({s}) after {} frames: {}", self.next, err.trim()) }))
            }
            Err(e) => Some(Err(SourceError::Io { path: self.path.clone(), source: e })),
        }
    }
}

impl Iterator for Video {
    type Item = Result<Frame, SourceError>;
    fn next(&mut self) -> Option<Self::Item> {
        let stdout = self.stdout.as_mut()?;
        let mut buf = vec![0u8; self.width as usize * self.height as usize * 3];
        let mut filled = 0;
        while filled < buf.len() {
            match stdout.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Some(Err(SourceError::Io { path: self.path.clone(), source: e })),
            }
        }
        if filled < buf.len() {
            // End of stream (a partial frame means ffmpeg stopped mid-frame: reported by finish).
            return self.finish();
        }
        let index = self.next;
        self.next += 1;
        let image = RgbImage::from_raw(self.width, self.height, buf)?;
        let capture_ns = match self.input {
            Input::File => frame_time(index, self.fps),
            // A live camera: when the frame arrived (frames the camera dropped leave gaps).
            Input::V4l2 => std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64),
        };
        Some(Ok(Frame { index, capture_ns, image, origin: format!("{}@{index}", self.path.display()) }))
    }
}

impl Drop for Video {
    fn drop(&mut self) {
        self.stdout = None;
        if let Some(mut c) = self.child.take() {
            // Stopped early (e.g. --max-frames): ffmpeg would block on the closed pipe.
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct McapMessage {
    schema: String,
    encoding: String,
    topic: String,
    log_ns: u64,
    data: Vec<u8>,
}

/// The image messages of an MCAP file, in log-time order.
pub struct McapImages {
    path: PathBuf,
    messages: Vec<McapMessage>,
    next: usize,
}

impl McapImages {
    pub fn open(path: &Path, topic: Option<&str>) -> Result<McapImages, SourceError> {
        let bytes = std::fs::read(path).map_err(|source| SourceError::Io { path: path.into(), source })?;
        let invalid = |what: String| SourceError::Invalid { path: path.into(), what };
        let mut messages = Vec::new();
        let mut topics = std::collections::BTreeSet::new();
        // Every record length bounded by the file's size (issue 14: `mcap::MessageStream`
        // allocated what a corrupt length field said, and panicked on some).
        for m in diverwatch_recording::bounded_messages(&bytes) {
            let m = m.map_err(|e| invalid(format!("not a readable MCAP file: {e}")))?;
            let schema = m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
            if schema != foxglove::COMPRESSED_IMAGE && schema != foxglove::RAW_IMAGE {
                continue;
            }
            topics.insert(m.channel.topic.clone());
            if topic.is_some_and(|t| t != m.channel.topic) {
                continue;
            }
            messages.push(McapMessage {
                schema,
                encoding: m.channel.message_encoding.clone(),
                topic: m.channel.topic.clone(),
                log_ns: m.log_time,
                data: m.data.into_owned(),
            });
        }
        if messages.is_empty() {
            return Err(invalid(match topic {
                Some(t) => format!("no image messages on topic `{t}` (image topics: {topics:?})"),
                None => format!("no {} or {} channels", foxglove::COMPRESSED_IMAGE, foxglove::RAW_IMAGE),
            }));
        }
        messages.sort_by_key(|m| m.log_ns);
        Ok(McapImages { path: path.into(), messages, next: 0 })
    }
}

impl Iterator for McapImages {
    type Item = Result<Frame, SourceError>;
    fn next(&mut self) -> Option<Self::Item> {
        let m = self.messages.get(self.next)?;
        let index = self.next as u64;
        self.next += 1;
        let origin = format!("{}@{}", m.topic, m.log_ns);
        Some(
            foxglove::decode_image_message(&m.schema, &m.encoding, &m.data)
                .map(|im| Frame { index, capture_ns: im.stamp_ns.unwrap_or(m.log_ns as i64), image: im.image, origin: origin.clone() })
                .map_err(|what| SourceError::Invalid { path: self.path.clone(), what: format!("{origin}: {what}") }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(dir: &Path, name: &str, w: u32, h: u32, v: u8) {
        RgbImage::from_pixel(w, h, image::Rgb([v, v, v])).save(dir.join(name)).unwrap();
    }

    #[test]
    fn image_directory_in_name_order_with_frame_times() {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "b.png", 4, 3, 20);
        png(dir.path(), "a.png", 5, 2, 10);
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        let s = open(dir.path(), &SourceOptions { fps: 4.0, ..SourceOptions::default() }).unwrap();
        assert_eq!(s.len_hint(), Some(2));
        let frames: Vec<Frame> = s.map(Result::unwrap).collect();
        assert_eq!(frames.iter().map(|f| (f.index, f.capture_ns, f.image.width())).collect::<Vec<_>>(), vec![(0, 0, 5), (1, 250_000_000, 4)]);
        assert!(frames[0].origin.ends_with("a.png"));
    }

    #[test]
    fn bad_sources_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = open(dir.path(), &SourceOptions::default()).err().unwrap().to_string();
        assert!(e.contains("no .png"), "{e}");
        let e = open(&dir.path().join("nope.avi"), &SourceOptions::default()).err().unwrap().to_string();
        assert!(e.contains("no such file"), "{e}");
        let e = open(dir.path(), &SourceOptions { fps: 0.0, ..SourceOptions::default() }).err().unwrap().to_string();
        assert!(e.contains("frame rate"), "{e}");
        // No camera on this machine: the V4L2 path names the device and what to check.
        let e = open(Path::new("/dev/video97"), &SourceOptions::default()).err().unwrap().to_string();
        assert!(e.contains("/dev/video97") && e.contains("no such V4L2 camera"), "{e}");
        assert_eq!(Input::V4l2.format_args(), ["-f", "v4l2"]);
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let mut s = open(dir.path(), &SourceOptions::default()).unwrap();
        assert!(s.next().unwrap().unwrap_err().to_string().contains("cannot decode"));
    }

    #[test]
    fn an_mcap_with_a_hostile_length_is_a_clear_error_not_an_allocation() {
        // The magic, then a record (opcode 0x01, the header) claiming u64::MAX bytes.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ones.mcap");
        let mut b = b"\x89MCAP0\r\n".to_vec();
        b.push(0x01);
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        b.extend_from_slice(&[0; 64]);
        std::fs::write(&path, &b).unwrap();
        let e = McapImages::open(&path, None).err().expect("refused").to_string();
        assert!(e.contains("ones.mcap") && e.contains("not a readable MCAP file"), "{e}");
        std::fs::write(&path, b"not mcap at all").unwrap();
        let e = McapImages::open(&path, None).err().expect("refused").to_string();
        assert!(e.contains("not a readable MCAP file"), "{e}");
    }
}
