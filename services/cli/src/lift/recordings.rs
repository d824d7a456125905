//! Reading recordings into the lifter's clips: undistorted 2D observations and camera-frame
//! truth per diver track (`lift train`, `lift eval`, `lift bench`).

use anyhow::{Context, Result, bail};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_core::timebase::TimebaseConfig;
use diverwatch_lifter::clip::{self, ClipSet, TrackData};
use diverwatch_lifter::swap::SwapGuardConfig;
use diverwatch_lifter::{JOINTS, Variant};
use diverwatch_pipeline::lift::camera_of;
use diverwatch_pipeline::stage::canonical;
use diverwatch_proto::{CameraInfo, KeyExpr, Pose3d, PoseFrame, RECORDING_METADATA, Topic, TrackedPose2d};
use diverwatch_recording::RecordingReader;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Counted skips while reading a recording.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ReadStats {
    poses_2d: u64,
    truth: u64,
    /// 2D poses of a camera whose calibration had not been seen yet.
    uncalibrated: u64,
    malformed: u64,
}

/// Every diver track of one recording: undistorted 2D observations and camera-frame truth.
pub(super) fn read_tracks(path: &Path) -> Result<(BTreeMap<u32, TrackData>, ReadStats, bool)> {
    let reader = RecordingReader::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let synthetic = reader.metadata(RECORDING_METADATA)?.is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"));
    let mut cameras: HashMap<String, PinholeCamera> = HashMap::new();
    let mut tracks: BTreeMap<u32, TrackData> = BTreeMap::new();
    let mut stats = ReadStats::default();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        match key.topic {
            Topic::CameraInfo { camera } => match reader.decode::<CameraInfo>(&m).ok().as_ref().and_then(camera_of) {
                Some(c) => {
                    cameras.insert(camera, c);
                }
                None => stats.malformed += 1,
            },
            Topic::Pose2d { track } => {
                let Ok(p) = reader.decode::<TrackedPose2d>(&m) else {
                    stats.malformed += 1;
                    continue;
                };
                let Some(cam) = cameras.get(&p.camera) else {
                    stats.uncalibrated += 1;
                    continue;
                };
                let Ok(kp) = canonical(&p) else {
                    stats.malformed += 1;
                    continue;
                };
                stats.poses_2d += 1;
                tracks.entry(track).or_default().observations.push(clip::undistorted(cam, p.header.capture_ns, &kp));
            }
            Topic::TruthPose3d { track } => {
                let Ok(p) = reader.decode::<Pose3d>(&m) else {
                    stats.malformed += 1;
                    continue;
                };
                if p.frame != PoseFrame::Camera || p.joints.len() != JOINTS {
                    stats.malformed += 1;
                    continue;
                }
                stats.truth += 1;
                let joints = std::array::from_fn(|j| p.joints[j]);
                tracks.entry(track).or_default().truth.push((p.header.capture_ns, joints));
            }
            _ => {}
        }
    }
    Ok((tracks, stats, synthetic))
}

/// Which clips [`clips_of`] takes from each track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Clips {
    /// Every stride-th clip of each continuous run.
    Single { stride: usize },
    /// Every stride-th clip with its two grid neighbours, in triples
    /// ([`clip::track_motion_clips`]).
    Triples { stride: usize },
}

/// The clips of every track of every recording (2D poses through `guard`, if any), with a line
/// per recording.
pub(super) fn clips_of(
    paths: &[PathBuf],
    variant: Variant,
    frames: usize,
    which: Clips,
    guard: Option<SwapGuardConfig>,
) -> Result<(ClipSet, Vec<String>, bool)> {
    let mut all = ClipSet::new(frames);
    let mut names = Vec::new();
    let mut synthetic = false;
    for p in paths {
        let (tracks, stats, syn) = read_tracks(p)?;
        synthetic |= syn;
        let before = all.len();
        for t in tracks.values() {
            all.extend(&match which {
                Clips::Single { stride } => clip::track_clips(t, variant, frames, stride, TimebaseConfig::default(), guard),
                Clips::Triples { stride } => clip::track_motion_clips(t, variant, frames, stride, TimebaseConfig::default(), guard),
            });
        }
        if stats.poses_2d == 0 || stats.truth == 0 {
            bail!(
                "{}: {} usable 2D poses and {} ground-truth poses ({} before any camera calibration, {} malformed); lifting needs `.../pose2d`, `.../truth/pose3d` (camera frame) and `camera/<cam>/info` channels",
                p.display(),
                stats.poses_2d,
                stats.truth,
                stats.uncalibrated,
                stats.malformed
            );
        }
        eprintln!(
            "{}: {} clips from {} tracks ({} 2D poses, {} before calibration, {} malformed)",
            p.display(),
            all.len() - before,
            tracks.len(),
            stats.poses_2d,
            stats.uncalibrated,
            stats.malformed
        );
        names.push(p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned()));
    }
    Ok((all, names, synthetic))
}
