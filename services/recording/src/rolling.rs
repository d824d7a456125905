//! The recorder's files: one MCAP file at a time, its chunk closed and synced on a period (so a
//! crash loses at most that period), rotated to a new file by size and by age.
//!
//! Files in a directory are named `<robot>_<UTC start, YYYYMMDDTHHMMSSZ>_<sequence>.mcap`, e.g.
//! `auv1_20261214T001500Z_0003.mcap`; each starts with a `diverwatch.recording` metadata
//! record (robot, start, sequence, synthetic flag), written before any message so that it
//! survives a crash too. Time is passed in, so the rules are tested without waiting.

use crate::{RecordingError, RecordingWriter};
use diverwatch_proto::{KeyExpr, RECORDING_METADATA};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

type Result<T> = std::result::Result<T, RecordingError>;

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// One file, never rotated.
    File(PathBuf),
    /// Named files in a directory, rotated.
    Dir(PathBuf),
}

/// How the recorder writes.
#[derive(Debug, Clone, PartialEq)]
pub struct RollingConfig {
    pub target: Target,
    /// Robot in the file names and the metadata.
    pub robot: String,
    /// Close the chunk and sync at least this often: the most a crash can lose.
    pub flush_every: Duration,
    /// Start a new file once this one is at least this big (checked at each flush).
    pub rotate_bytes: Option<u64>,
    /// Start a new file once this one is this old.
    pub rotate_after: Option<Duration>,
    pub synthetic: bool,
    /// Write the Foxglove display channels too.
    pub display: bool,
    /// Channels per file at most (display channels count): a message on a new channel beyond
    /// is refused with [`RecordingError::ChannelLimit`] and the file goes on. A rotated file
    /// starts with none.
    pub max_channels: usize,
}

impl RollingConfig {
    /// Refuses settings that cannot work, naming the flag.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.flush_every.is_zero() || self.flush_every > Duration::from_secs(1) {
            return Err(format!("--flush-ms must be between 1 and 1000 (a crash loses at most that), got {:?}", self.flush_every));
        }
        if self.rotate_bytes == Some(0) {
            return Err("--rotate-mb must be positive".into());
        }
        if self.rotate_after.is_some_and(|d| d.is_zero()) {
            return Err("--rotate-s must be positive".into());
        }
        if matches!(self.target, Target::File(_)) && (self.rotate_bytes.is_some() || self.rotate_after.is_some()) {
            return Err("rotation needs a directory (--dir), not one file (--out)".into());
        }
        if self.robot.is_empty() {
            return Err("the robot name is empty".into());
        }
        if self.max_channels == 0 || self.max_channels > usize::from(u16::MAX) {
            return Err(format!("the channel limit must be between 1 and {} (MCAP's 16-bit channel ids), got {}", u16::MAX, self.max_channels));
        }
        Ok(())
    }
}

/// The civil UTC date and time of a Unix time: (year, month, day, hour, minute, second).
pub fn utc(secs: i64) -> (i64, u32, u32, u32, u32, u32) {
    // Howard Hinnant's days-to-civil algorithm.
    let days = secs.div_euclid(86_400);
    let tod = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d, (tod / 3600) as u32, (tod % 3600 / 60) as u32, (tod % 60) as u32)
}

/// `YYYYMMDDTHHMMSSZ` of a wall-clock time.
pub fn stamp(t: SystemTime) -> String {
    let secs = match t.duration_since(UNIX_EPOCH) {
        Ok(d) => d.as_secs() as i64,
        Err(e) => -(e.duration().as_secs() as i64),
    };
    let (y, mo, d, h, mi, s) = utc(secs);
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z")
}

/// A robot name made safe for a file name: letters, digits, `-` and `.` kept, the rest `-`.
pub fn file_safe(robot: &str) -> String {
    robot.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '-' }).collect()
}

/// The name of the `sequence`-th file of a run that started a file at `start`.
pub fn file_name(robot: &str, start: SystemTime, sequence: u32) -> String {
    format!("{}_{}_{sequence:04}.mcap", file_safe(robot), stamp(start))
}

struct Open {
    writer: RecordingWriter,
    opened: Instant,
    last_flush: Instant,
    messages: u64,
    /// The file's recording record as written, so that [`RollingWriter::mark_synthetic`] can
    /// write it again with the flag changed.
    meta: BTreeMap<String, String>,
}

/// Writes the recorder's files.
pub struct RollingWriter {
    cfg: RollingConfig,
    open: Option<Open>,
    sequence: u32,
    closed: Vec<PathBuf>,
}

impl RollingWriter {
    /// Opens the first file now.
    pub fn start(cfg: RollingConfig, now: Instant, wall: SystemTime) -> Result<Self> {
        cfg.validate().map_err(|what| RecordingError::Invalid { path: target_path(&cfg.target).into(), what })?;
        if let Target::Dir(d) = &cfg.target {
            std::fs::create_dir_all(d).map_err(|source| RecordingError::Io { path: d.clone(), source })?;
        }
        let mut w = RollingWriter { cfg, open: None, sequence: 0, closed: Vec::new() };
        w.open_next(now, wall)?;
        Ok(w)
    }

    fn open_next(&mut self, now: Instant, wall: SystemTime) -> Result<()> {
        let writer = match &self.cfg.target {
            Target::File(p) => RecordingWriter::create(p, self.cfg.synthetic)?,
            Target::Dir(d) => loop {
                // A name taken (a restart within the same second) moves on to the next sequence.
                let path = d.join(file_name(&self.cfg.robot, wall, self.sequence));
                match RecordingWriter::create_new(&path, self.cfg.synthetic) {
                    Ok(w) => break w,
                    Err(RecordingError::Io { source, .. }) if source.kind() == std::io::ErrorKind::AlreadyExists => {
                        self.sequence += 1;
                    }
                    Err(e) => return Err(e),
                }
            },
        };
        let mut writer = writer.with_display(self.cfg.display).with_max_channels(self.cfg.max_channels);
        let mut meta = BTreeMap::new();
        meta.insert("robot".to_string(), self.cfg.robot.clone());
        meta.insert("synthetic".to_string(), self.cfg.synthetic.to_string());
        meta.insert("generator".to_string(), concat!("diverwatch recorder ", env!("CARGO_PKG_VERSION")).to_string());
        meta.insert("started_utc".to_string(), stamp(wall));
        meta.insert("sequence".to_string(), self.sequence.to_string());
        if let Some(prev) = self.closed.last().and_then(|p| p.file_name()) {
            meta.insert("previous".to_string(), prev.to_string_lossy().into_owned());
        }
        writer.write_metadata(RECORDING_METADATA, meta.clone())?;
        writer.flush()?;
        self.sequence += 1;
        self.open = Some(Open { writer, opened: now, last_flush: now, messages: 0, meta });
        Ok(())
    }

    /// Whether the file being written (and every later one) is marked synthetic.
    pub fn synthetic(&self) -> bool {
        self.cfg.synthetic
    }

    /// Marks the recording synthetic from now on, for a recorder started without `--synthetic`
    /// that receives simulated data (issue 14: a replayed simulated dive must not be recorded as
    /// real). The open file gets its recording record again with `synthetic = true` (readers
    /// take the last record of a name) and the number of messages written before; channels it
    /// opens from now on and every later file are synthetic. Returns false if it already was.
    pub fn mark_synthetic(&mut self) -> Result<bool> {
        if self.cfg.synthetic {
            return Ok(false);
        }
        self.cfg.synthetic = true;
        let o = self.current()?;
        o.writer.mark_synthetic();
        o.meta.insert("synthetic".to_string(), "true".to_string());
        o.meta.insert("synthetic_after_messages".to_string(), o.messages.to_string());
        let meta = o.meta.clone();
        o.writer.write_metadata(RECORDING_METADATA, meta)?;
        Ok(true)
    }

    fn current(&mut self) -> Result<&mut Open> {
        self.open.as_mut().ok_or_else(|| RecordingError::Invalid { path: target_path(&self.cfg.target).into(), what: "the recorder is finished".into() })
    }

    /// The file being written.
    pub fn path(&self) -> Option<&Path> {
        self.open.as_ref().map(|o| o.writer.path())
    }

    /// Files finished so far (rotated away), oldest first.
    pub fn closed(&self) -> &[PathBuf] {
        &self.closed
    }

    /// Records one encoded message received on `key`, at log time `log_ns`.
    pub fn write(&mut self, key: &KeyExpr, log_ns: i64, payload: &[u8]) -> Result<()> {
        let o = self.current()?;
        o.writer.write_key_bytes(key, log_ns, payload)?;
        o.messages += 1;
        Ok(())
    }

    /// When the next [`tick`](Self::tick) is due.
    pub fn next_due(&self) -> Option<Instant> {
        self.open.as_ref().map(|o| o.last_flush + self.cfg.flush_every)
    }

    /// Flushes if the period is up, then rotates if the file is big or old enough. Returns the
    /// file it closed, if it rotated.
    pub fn tick(&mut self, now: Instant, wall: SystemTime) -> Result<Option<PathBuf>> {
        let every = self.cfg.flush_every;
        let (rotate_bytes, rotate_after) = (self.cfg.rotate_bytes, self.cfg.rotate_after);
        let o = self.current()?;
        if now < o.last_flush + every {
            return Ok(None);
        }
        o.writer.flush()?;
        o.last_flush = now;
        let big = rotate_bytes.is_some_and(|b| o.writer.bytes_on_disk().is_ok_and(|n| n >= b));
        let old = rotate_after.is_some_and(|d| now.duration_since(o.opened) >= d);
        if !(big || old) {
            return Ok(None);
        }
        let closed = self.close_current()?;
        self.open_next(now, wall)?;
        Ok(closed)
    }

    fn close_current(&mut self) -> Result<Option<PathBuf>> {
        let Some(o) = self.open.take() else { return Ok(None) };
        let path = o.writer.path().to_path_buf();
        o.writer.finish()?;
        // The summary on disk too, before anyone is told the file is complete.
        if let Ok(f) = std::fs::File::open(&path) {
            let _ = f.sync_all();
        }
        self.closed.push(path.clone());
        Ok(Some(path))
    }

    /// Finishes the current file with its summary; returns every file written, oldest first.
    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        self.close_current()?;
        Ok(self.closed)
    }
}

fn target_path(t: &Target) -> &Path {
    match t {
        Target::File(p) | Target::Dir(p) => p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RecordingReader;
    use diverwatch_proto::Topic;

    fn cfg(dir: &Path) -> RollingConfig {
        RollingConfig {
            target: Target::Dir(dir.to_path_buf()),
            robot: "auv 1".into(),
            flush_every: Duration::from_millis(500),
            rotate_bytes: None,
            rotate_after: None,
            synthetic: true,
            display: true,
            max_channels: diverwatch_core::limits::MAX_CHANNELS,
        }
    }

    fn payload(t: i64) -> Vec<u8> {
        format!(r#"{{"header":{{"robot":"auv1","seq":0,"capture_ns":{t}}},"stage":"x","uptime_s":0,"messages_in":0,"messages_out":0,"dropped":0,"latency_ms_p50":0}}"#).into_bytes()
    }

    #[test]
    fn utc_dates_are_civil_dates() {
        assert_eq!(utc(0), (1970, 1, 1, 0, 0, 0));
        assert_eq!(utc(951_782_400), (2000, 2, 29, 0, 0, 0));
        assert_eq!(utc(1_797_207_300), (2026, 12, 14, 0, 15, 0));
        assert_eq!(utc(-1), (1969, 12, 31, 23, 59, 59));
        let t = UNIX_EPOCH + Duration::from_secs(1_797_207_300);
        assert_eq!(file_name("auv/1", t, 3), "auv-1_20261214T001500Z_0003.mcap");
    }

    #[test]
    fn a_recording_marked_synthetic_midway_reads_synthetic_and_so_do_later_files() {
        let d = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        let wall = UNIX_EPOCH + Duration::from_secs(1_797_207_300);
        let mut c = cfg(d.path());
        c.synthetic = false;
        c.rotate_after = Some(Duration::from_secs(1));
        let mut w = RollingWriter::start(c, t0, wall).unwrap();
        let before = KeyExpr::new("auv1", Topic::Health { stage: "x".into() });
        let after = KeyExpr::new("auv1", Topic::Health { stage: "y".into() });
        w.write(&before, 0, &payload(0)).unwrap();
        assert!(w.mark_synthetic().unwrap());
        assert!(!w.mark_synthetic().unwrap(), "marked twice");
        w.write(&after, 1, &payload(1)).unwrap();
        w.tick(t0 + Duration::from_secs(2), wall + Duration::from_secs(2)).unwrap();
        w.write(&before, 2, &payload(2)).unwrap();
        let files = w.finish().unwrap();
        assert_eq!(files.len(), 2);
        let first = RecordingReader::open(&files[0]).unwrap();
        let meta = first.metadata(RECORDING_METADATA).unwrap().unwrap();
        assert_eq!((meta["synthetic"].as_str(), meta["synthetic_after_messages"].as_str()), ("true", "1"));
        let flags: Vec<(String, String)> = first.channels().unwrap().into_iter().map(|c| (c.topic, c.metadata["synthetic"].clone())).collect();
        assert!(flags.contains(&(before.to_string(), "false".into())) && flags.contains(&(after.to_string(), "true".into())), "{flags:?}");
        let second = RecordingReader::open(&files[1]).unwrap();
        assert_eq!(second.metadata(RECORDING_METADATA).unwrap().unwrap()["synthetic"], "true");
    }

    #[test]
    fn bad_settings_are_refused_by_flag() {
        let d = tempfile::tempdir().unwrap();
        let mut c = cfg(d.path());
        c.flush_every = Duration::from_secs(2);
        assert!(c.validate().unwrap_err().contains("--flush-ms"));
        let mut c = cfg(d.path());
        c.rotate_bytes = Some(0);
        assert!(c.validate().unwrap_err().contains("--rotate-mb"));
        let mut c = cfg(d.path());
        c.target = Target::File(d.path().join("x.mcap"));
        c.rotate_after = Some(Duration::from_secs(5));
        assert!(c.validate().unwrap_err().contains("--dir"));
    }

    #[test]
    fn flushes_on_the_period_and_rotates_by_age_and_by_size() {
        let d = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        let wall = UNIX_EPOCH + Duration::from_secs(1_797_207_300);
        let mut c = cfg(d.path());
        c.rotate_after = Some(Duration::from_secs(10));
        let mut w = RollingWriter::start(c, t0, wall).unwrap();
        let key = KeyExpr::new("auv1", Topic::Health { stage: "x".into() });
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        for i in 0..40 {
            let s = i as f64 * 0.5;
            w.write(&key, (s * 1e9) as i64, &payload((s * 1e9) as i64)).unwrap();
            w.tick(at(s), wall + Duration::from_secs_f64(s)).unwrap();
        }
        let files = w.finish().unwrap();
        // 0..19.5 s: rotated at 10 s, so two files.
        assert_eq!(files.len(), 2, "{files:?}");
        assert!(files[0].ends_with("auv-1_20261214T001500Z_0000.mcap"), "{files:?}");
        assert!(files[1].ends_with("auv-1_20261214T001510Z_0001.mcap"), "{files:?}");
        let counts: Vec<u64> = files.iter().map(|f| RecordingReader::open(f).unwrap().stats().unwrap().messages).collect();
        assert_eq!(counts.iter().sum::<u64>(), 40);
        let r = RecordingReader::open(&files[1]).unwrap();
        let meta = r.metadata(RECORDING_METADATA).unwrap().unwrap();
        assert_eq!(meta["previous"], "auv-1_20261214T001500Z_0000.mcap");
        assert_eq!(meta["sequence"], "1");

        // By size: 1 byte forces a new file at every flush.
        let d2 = tempfile::tempdir().unwrap();
        let mut c = cfg(d2.path());
        c.rotate_bytes = Some(1);
        let mut w = RollingWriter::start(c, t0, wall).unwrap();
        for i in 0..4 {
            w.write(&key, i, &payload(i)).unwrap();
            assert!(w.tick(at(0.6 * (i + 1) as f64), wall).unwrap().is_some());
        }
        assert_eq!(w.finish().unwrap().len(), 5);
    }

    #[test]
    fn what_a_kill_leaves_after_a_flush_recovers_to_every_flushed_message() {
        let d = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        let mut w = RollingWriter::start(cfg(d.path()), t0, SystemTime::now()).unwrap();
        let key = KeyExpr::new("auv1", Topic::Health { stage: "x".into() });
        for i in 0..100 {
            w.write(&key, i * 10_000_000, &payload(i * 10_000_000)).unwrap();
        }
        assert!(w.tick(t0 + Duration::from_millis(400), SystemTime::now()).unwrap().is_none());
        w.tick(t0 + Duration::from_millis(500), SystemTime::now()).unwrap();
        // Written after the flush: what a kill -9 now would lose.
        for i in 100..110 {
            w.write(&key, i * 10_000_000, &payload(i * 10_000_000)).unwrap();
        }
        let path = w.path().unwrap().to_path_buf();
        // The bytes on disk now are what a kill -9 would leave behind.
        let left = std::fs::read(&path).unwrap();
        let cut = d.path().join("cut.mcap");
        std::fs::write(&cut, &left).unwrap();
        assert!(matches!(RecordingReader::open(&cut), Err(RecordingError::Truncated { .. })));
        let r = RecordingReader::open_recovering(&cut).unwrap();
        let rep = r.recovered().unwrap().clone();
        assert!(!rep.complete);
        assert_eq!(rep.messages, 100);
        assert_eq!(rep.last_log_ns, Some(990_000_000));
        assert!(r.metadata(RECORDING_METADATA).unwrap().is_some());
        drop(w);
    }
}
