//! A recording's labelled pseudo-IMU windows, per diver: what `features`, `dataset` and `demo`
//! read out of a recording, and how a set of them is written as a dataset file.
//!
//! The windows come from [`diverwatch_core::window::WindowBuilder`], the same code the
//! features service runs, so training and serving share one feature implementation.

use anyhow::{Result, bail};
use clap::ValueEnum;
use diverwatch_core::imu::channel_names;
use diverwatch_core::window::{Window, WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_pipeline::features::observation;
use diverwatch_proto::{DatasetInfo, DatasetWindow, GroundTruthLabel, KeyExpr, LifterIdentity, Pose3d, PoseSource, RECORDING_METADATA, Topic};
use diverwatch_recording::{RecordingReader, write_dataset};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::Path;

/// Which 3D poses the windows are computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PoseChoice {
    /// The pipeline's 3D poses (`.../pose3d`: lifted, or the simulator's observation model).
    Observed,
    /// The simulator's 3D ground truth (`.../truth/pose3d`).
    Truth,
}

/// Counts of what was read and skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExtractStats {
    pub poses: u64,
    /// Messages that did not decode or had the wrong number of joints.
    pub malformed: u64,
    pub resets: u64,
    /// Of the resets, those caused by one joint missing too long (the rest: the whole diver).
    pub joint_resets: u64,
    pub windows: u64,
    /// Windows dropped because no label covers them.
    pub unlabelled: u64,
    /// Joint values dropped for low confidence or non-finite coordinates.
    pub dropped_joints: u64,
    /// Windows dropped for a degenerate torso.
    pub degenerate: u64,
}

struct Track {
    builder: WindowBuilder,
    windows: Vec<Window>,
    labels: Vec<(i64, u8, String)>,
    first_ns: Option<i64>,
    last_ns: i64,
}

/// Writes a dataset file and prints what it holds.
pub fn save_dataset(
    out: &Path,
    cfg: WindowConfig,
    source: PoseSource,
    synthetic: bool,
    recordings: Vec<String>,
    windows: &[DatasetWindow],
    lifter: Option<LifterIdentity>,
) -> Result<DatasetInfo> {
    let info = DatasetInfo {
        layout: cfg.layout,
        n: cfg.n,
        dt: cfg.dt_s(),
        stride: cfg.stride,
        channels: channel_names(cfg.layout),
        source,
        synthetic,
        recordings,
        windows: windows.len() as u64,
        lifter,
    };
    write_dataset(out, &info, windows)?;
    let swimming = windows.iter().filter(|w| w.label == 1).count();
    println!(
        "wrote {}{}: {} windows of {} x {} from {} recordings ({} swimming, {} not swimming)",
        out.display(),
        if synthetic { " (SYNTHETIC)" } else { "" },
        windows.len(),
        cfg.n,
        cfg.layout.channels(),
        info.recordings.len(),
        swimming,
        windows.len() - swimming
    );
    Ok(info)
}

pub fn recording_name(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into())
}

/// Every labelled window of every diver in one recording.
pub fn extract(reader: &RecordingReader, cfg: WindowConfig, source: PoseChoice) -> Result<(Vec<DatasetWindow>, ExtractStats)> {
    let mut stats = ExtractStats::default();
    let mut tracks: BTreeMap<u32, Track> = BTreeMap::new();
    let total: u64 = reader.channels()?.iter().map(|c| c.messages).sum();
    let bar = ProgressBar::new(total)
        .with_style(ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} messages ({eta})").unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar.set_message(format!("features {}", reader.path().display()));
    let new_track =
        || -> Result<Track> { Ok(Track { builder: WindowBuilder::new(cfg)?, windows: Vec::new(), labels: Vec::new(), first_ns: None, last_ns: 0 }) };
    for (i, m) in reader.messages()?.enumerate() {
        if i % 4096 == 0 {
            bar.set_position(i as u64);
        }
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        let track = match key.topic {
            Topic::Pose3d { track } if source == PoseChoice::Observed => track,
            Topic::TruthPose3d { track } if source == PoseChoice::Truth => track,
            Topic::Label { track } => {
                match reader.decode::<GroundTruthLabel>(&m) {
                    Ok(l) => {
                        let t = track_entry(&mut tracks, track, &new_track)?;
                        t.labels.push((l.header.capture_ns, l.swimming, l.activity));
                    }
                    Err(_) => stats.malformed += 1,
                }
                continue;
            }
            _ => continue,
        };
        let Some(obs) = reader.decode::<Pose3d>(&m).ok().as_ref().and_then(observation) else {
            stats.malformed += 1;
            continue;
        };
        stats.poses += 1;
        let t = track_entry(&mut tracks, track, &new_track)?;
        t.first_ns.get_or_insert(obs.t_ns);
        t.last_ns = t.last_ns.max(obs.t_ns);
        for ev in t.builder.push(&obs) {
            match ev {
                WindowEvent::Window(w) => t.windows.push(w),
                WindowEvent::Reset { reason, .. } => {
                    stats.resets += 1;
                    if matches!(reason, diverwatch_core::timebase::ResetReason::JointGap { .. }) {
                        stats.joint_resets += 1;
                    }
                }
            }
        }
    }
    bar.finish_and_clear();

    let recording = recording_name(reader.path());
    let meta = reader.metadata(RECORDING_METADATA)?.unwrap_or_default();
    let mut out = Vec::new();
    let mut longest_s = 0.0f64;
    for (track_id, t) in &mut tracks {
        let tb = t.builder.timebase_stats();
        stats.dropped_joints += tb.low_confidence + tb.non_finite;
        stats.degenerate += t.builder.stats().degenerate;
        if let Some(first) = t.first_ns {
            longest_s = longest_s.max((t.last_ns - first) as f64 * 1e-9);
        }
        t.labels.sort_by_key(|l| l.0);
        let diver = meta.get(&format!("diver.{track_id}")).cloned().unwrap_or_else(|| format!("{recording}/{track_id}"));
        for w in t.windows.drain(..) {
            match label_window(&t.labels, &w, cfg) {
                Some((label, fraction, activity)) => out.push(DatasetWindow {
                    recording: recording.clone(),
                    diver: diver.clone(),
                    track_id: *track_id,
                    start_ns: w.start_ns,
                    end_ns: w.end_ns,
                    label,
                    swimming_fraction: fraction,
                    activity,
                    data: w.data,
                }),
                None => stats.unlabelled += 1,
            }
        }
    }
    stats.windows = out.len() as u64;
    if stats.poses == 0 {
        bail!(
            "{}: no {} poses in the recording (channels `diverwatch/<robot>/diver/<track>/{}`)",
            reader.path().display(),
            match source {
                PoseChoice::Observed => "observed",
                PoseChoice::Truth => "ground-truth",
            },
            match source {
                PoseChoice::Observed => "pose3d",
                PoseChoice::Truth => "truth/pose3d",
            }
        );
    }
    if out.is_empty() && stats.unlabelled == 0 {
        bail!(
            "{}: no window fits: a window of N = {} needs {} uniformly spaced poses ({:.1} s) without a long gap, and the longest diver track spans {:.1} s",
            reader.path().display(),
            cfg.n,
            cfg.poses_per_window(),
            (cfg.poses_per_window() - 1) as f64 * cfg.dt_s(),
            longest_s
        );
    }
    Ok((out, stats))
}

fn track_entry<'a>(tracks: &'a mut BTreeMap<u32, Track>, id: u32, new: &dyn Fn() -> Result<Track>) -> Result<&'a mut Track> {
    match tracks.entry(id) {
        std::collections::btree_map::Entry::Occupied(e) => Ok(e.into_mut()),
        std::collections::btree_map::Entry::Vacant(e) => Ok(e.insert(new()?)),
    }
}

/// The label of a window: majority of its steps' labels (see [`swimming_steps`]); `None` when
/// no label covers the window.
fn label_window(labels: &[(i64, u8, String)], w: &Window, cfg: WindowConfig) -> Option<(u8, f32, String)> {
    let dt = cfg.timebase.dt_ns;
    let swimming = swimming_steps(labels, |l| l.0, |l| l.1 != 0, w.start_ns, cfg.n, dt)?;
    let fraction = swimming as f32 / cfg.n as f32;
    let activity = latest(labels, |l| l.0, w.end_ns, dt / 2)?.2.clone();
    Some((u8::from(is_swimming_window(swimming, cfg.n)), fraction, activity))
}

/// The latest of `labels` (sorted by `time`) at or before `t`, within `half` a step after it.
fn latest<T>(labels: &[T], time: impl Fn(&T) -> i64, t: i64, half: i64) -> Option<&T> {
    let i = labels.partition_point(|l| time(l) <= t.saturating_add(half));
    i.checked_sub(1).map(|i| &labels[i])
}

/// Of the `n` steps of `dt_ns` from `start_ns`, how many are labelled swimming, each step taking
/// the latest label at or before it (within half a step); `None` when a step has no label.
/// The one definition of a window's label: the training set's windows and `eval`'s scoring.
pub(crate) fn swimming_steps<T>(labels: &[T], time: impl Fn(&T) -> i64, swimming: impl Fn(&T) -> bool, start_ns: i64, n: usize, dt_ns: i64) -> Option<usize> {
    let mut count = 0usize;
    for k in 0..n {
        let t = start_ns.checked_add(dt_ns.checked_mul(i64::try_from(k).ok()?)?)?;
        count += usize::from(swimming(latest(labels, &time, t, dt_ns / 2)?));
    }
    Some(count)
}

/// A window is swimming when more than half of its steps are (a tie is not swimming).
pub(crate) fn is_swimming_window(swimming_steps: usize, n: usize) -> bool {
    2 * swimming_steps > n
}
