//! `diverwatch pose`: camera frames -> 2D pose network (ONNX Runtime) -> diver tracks, published
//! on Zenoh (the pose stage in the one service loop, a thread reading the camera) or written to
//! an MCAP file.
//!
//! Per frame: `camera/<cam>/frame` (FrameMeta), `camera/<cam>/detections` (Detections2d, every
//! person), `diver/<track>/pose2d` (TrackedPose2d, one per confirmed track), and once at the
//! start `camera/<cam>/info` (the calibration the lifter undistorts with).

use crate::arg_groups::VisionArgs;
use crate::service_node::{NodeArgs, block_on, start, stop};
use crate::shared::{WallClock, median, ms};
use crate::stage_service::{Feed, Route, Shell, run_stage};
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_node::shutdown_signal;
use diverwatch_pipeline::{Calibration, CameraFrame, Input, Output, Pacing, PoseStage, Stage, StageError};
use diverwatch_proto::{KeyExpr, RECORDING_METADATA, Topic};
use diverwatch_recording::RecordingWriter;
use diverwatch_vision::source::{Frame, FrameSource};
use diverwatch_vision::{PoseDetector, Timings, Tracker, calib, draw};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct PoseArgs {
    #[command(flatten)]
    pub vision: VisionArgs,
    /// Write to this MCAP file instead of publishing on Zenoh.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Zenoh: publish at the pace of the capture times instead of as fast as frames are processed.
    #[arg(long)]
    pub realtime: bool,
    #[command(flatten)]
    pub node: NodeArgs,
}

/// What one frame came to: every message, in publishing order (the pose stage's, then, where
/// a chain stands behind it, the rest's).
pub struct FrameOutput {
    pub capture_ns: i64,
    pub outputs: Vec<Output>,
}

/// What turns a camera image into messages: the pose stage alone (`pose --out`), or a chain
/// with the pose stage in front (`analyse`).
pub trait ImageStep {
    /// The pose stage (its costs, its tracks, what it assigned last).
    fn pose_stage(&self) -> Option<&PoseStage>;
    /// One image ([`Input::Camera`]): what it came to, appended to `out` in publishing order.
    fn step(&mut self, image: &Input, out: &mut Vec<Output>) -> Result<(), StageError>;
}

impl ImageStep for PoseStage {
    fn pose_stage(&self) -> Option<&PoseStage> {
        Some(self)
    }

    fn step(&mut self, image: &Input, out: &mut Vec<Output>) -> Result<(), StageError> {
        match image {
            Input::Camera(key, frame) => self.on_input(key, frame, out),
            other => Err(StageError::WrongKey(other.key().to_string())),
        }
    }
}

/// Counts and timings of a run (one entry per frame in each vector).
#[derive(Default)]
pub struct Summary {
    pub frames: u64,
    pub detections: u64,
    pub poses: u64,
    /// Track identities given out.
    pub identities: u64,
    /// Reading and decoding the frame (image file, ffmpeg pipe, MCAP image).
    pub source: Vec<Duration>,
    pub timings: Vec<Timings>,
    pub tracking: Vec<Duration>,
}

/// The calibration the stage announces: `--calibration`'s camera, or one sized by the first frame.
fn calibration(a: &VisionArgs) -> Result<Calibration> {
    match &a.calibration {
        Some(p) => {
            let cam = calib::read_calibration(p, a.calibration_camera.as_deref()).with_context(|| format!("--calibration {}", p.display()))?;
            Ok(Calibration::Given(cam))
        }
        None => Ok(Calibration::FromFirstFrame),
    }
}

/// The pose stage `a` asks for (detector, tracker, calibration), its tracker timed by the wall
/// clock. Checked and loaded before any frame is read.
pub fn pose_stage(a: &VisionArgs) -> Result<PoseStage> {
    let (dcfg, model) = a.detector.config()?;
    let tcfg = a.tracker.config()?;
    let calibration = calibration(a)?;
    Ok(PoseStage::new(PoseDetector::load(&model, dcfg)?, Tracker::new(tcfg), calibration).with_clock(WallClock::boxed()))
}

/// What a frame's failure says: the flag at fault, or the frame.
fn frame_error(a: &VisionArgs, origin: &str, e: &StageError) -> anyhow::Error {
    match e {
        StageError::Calibration { info } => anyhow!("--calibration {} {info}", a.calibration.as_deref().unwrap_or(Path::new("")).display()),
        StageError::Detector { reason, .. } => anyhow!("frame {origin}: {reason}"),
        e => anyhow!("frame {origin}: {e}"),
    }
}

/// What the shells of the pose stage keep of each frame: the progress bar, the drawings
/// (`--draw`), the run's counts and timings.
struct FrameLog {
    bar: ProgressBar,
    draw: Option<PathBuf>,
    summary: Summary,
}

impl FrameLog {
    /// Says what runs through what, and starts the progress bar.
    fn start(a: &VisionArgs, frames: &FrameSource) -> Result<FrameLog> {
        if let Some(dir) = &a.draw {
            std::fs::create_dir_all(dir).with_context(|| format!("--draw {}", dir.display()))?;
        }
        let (_, model) = a.detector.config()?;
        eprintln!("pose: {} through {} ({})", frames.describe(), model.display(), a.detector.detector);
        let total = match (frames.len_hint(), a.source.max_frames) {
            (Some(n), Some(m)) => Some(n.min(m)),
            (n, m) => n.or(m),
        };
        let bar = ProgressBar::new(total.unwrap_or(0))
            .with_style(ProgressStyle::with_template("pose {bar:30} {pos}/{len} frames {per_sec} {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
        Ok(FrameLog { bar, draw: a.draw.clone(), summary: Summary::default() })
    }

    /// `frame`, read in `read`, came to `outputs` through `stage`.
    fn frame(&mut self, stage: &PoseStage, frame: &CameraFrame, outputs: &[Output], read: Duration) -> Result<()> {
        let s = &mut self.summary;
        s.source.push(read);
        let costs = stage.last_costs();
        s.tracking.push(costs.tracking);
        s.timings.push(costs.detector);
        s.frames += 1;
        let detections = outputs.iter().find_map(|o| match o {
            Output::Detections(_, d) => Some(&d.detections),
            _ => None,
        });
        let people = detections.map_or(0, Vec::len);
        s.detections += people as u64;
        s.poses += outputs.iter().filter(|o| matches!(o, Output::Pose2d(..))).count() as u64;
        if let (Some(dir), Some(detections)) = (&self.draw, detections) {
            let assigned = stage.last_assignments();
            let colours: Vec<usize> = (0..detections.len()).map(|i| assigned.iter().find(|x| x.detection == i).map_or(i, |x| x.track_id as usize)).collect();
            let mut image = frame.image.clone();
            draw::draw_detections(&mut image, detections, Some(&colours), 0.3).map_err(|e| anyhow!("{e}"))?;
            let p = dir.join(format!("frame_{:06}.png", frame.index));
            image.save(&p).with_context(|| format!("cannot write {}", p.display()))?;
        }
        self.bar.inc(1);
        self.bar.set_message(format!("{people} people, {} tracks alive", stage.live_tracks()));
        Ok(())
    }

    fn finish(self, stage: &PoseStage) -> Summary {
        self.bar.finish_and_clear();
        finish(self.summary, stage)
    }
}

/// Runs the source's frames through `step` (the pose stage, or a chain in front of which it
/// stands), handing each frame's messages to `emit`. Stops when the source ends, at
/// --max-frames, or when `emit` says so (returns false).
pub fn run_frames<S: ImageStep>(a: &VisionArgs, robot: &str, step: &mut S, mut emit: impl FnMut(&mut S, FrameOutput) -> Result<bool>) -> Result<Summary> {
    let mut frames = a.source.open()?;
    let mut log = FrameLog::start(a, &frames)?;
    let key = KeyExpr::new(robot, Topic::Frame { camera: a.camera.clone() });
    let no_stage = || anyhow!("the chain has no pose stage to read the camera with");
    loop {
        if a.source.max_frames.is_some_and(|m| log.summary.frames >= m) {
            break;
        }
        let t_read = Instant::now();
        let Some(frame) = frames.next() else { break };
        let Frame { index, capture_ns, image, origin } = frame?;
        let read = t_read.elapsed();
        let input = Input::Camera(key.clone(), CameraFrame { index, capture_ns, image });
        let mut outputs = Vec::new();
        step.step(&input, &mut outputs).map_err(|e| frame_error(a, &origin, &e))?;
        if let Input::Camera(_, frame) = &input {
            log.frame(step.pose_stage().ok_or_else(no_stage)?, frame, &outputs, read)?;
        }
        if !emit(step, FrameOutput { capture_ns, outputs })? {
            break;
        }
    }
    Ok(log.finish(step.pose_stage().ok_or_else(no_stage)?))
}

/// The run's closing line, and its summary.
fn finish(mut s: Summary, stage: &PoseStage) -> Summary {
    let median_ms = |v: Vec<Duration>| median(&v.into_iter().map(ms).collect::<Vec<_>>()).unwrap_or(f64::NAN);
    let pre = median_ms(s.timings.iter().map(|t| t.preprocess).collect());
    let inf = median_ms(s.timings.iter().map(|t| t.inference).collect());
    let post = median_ms(s.timings.iter().map(|t| t.decode).collect());
    let trk = median_ms(s.tracking.clone());
    eprintln!(
        "pose: {} frames, {} detections, {} tracked poses, {} track identities; median ms per frame: letterbox {pre:.3}, inference {inf:.2}, decode {post:.3}, tracking {trk:.3}",
        s.frames,
        s.detections,
        s.poses,
        stage.identities()
    );
    s.identities = u64::from(stage.identities());
    s
}

/// `diverwatch pose`.
pub fn run(a: PoseArgs) -> Result<()> {
    // Fail on bad settings before anything is opened or created.
    a.vision.detector.config()?;
    a.vision.tracker.config()?;
    match a.out.clone() {
        Some(out) => run_to_mcap(&a, &out),
        None => run_to_zenoh(a),
    }
}

fn run_to_mcap(a: &PoseArgs, out: &Path) -> Result<()> {
    let mut stage = pose_stage(&a.vision)?;
    let mut w = RecordingWriter::create(out, false).with_context(|| format!("--out {}", out.display()))?;
    let robot = a.node.resolve("pose")?.robot;
    let summary = run_frames(&a.vision, &robot, &mut stage, |_, frame| {
        for o in &frame.outputs {
            w.write_key_bytes(o.key(), frame.capture_ns.max(0), &o.to_json_bytes()?)?;
        }
        Ok(true)
    })?;
    let mut meta = BTreeMap::new();
    meta.insert("synthetic".into(), "false".into());
    meta.insert("generator".into(), concat!("diverwatch pose ", env!("CARGO_PKG_VERSION")).into());
    meta.insert("robot".into(), robot.clone());
    meta.insert("source".into(), a.vision.source.source.display().to_string());
    meta.insert("detector".into(), a.vision.detector.detector.clone());
    meta.insert("frames".into(), summary.frames.to_string());
    w.write_metadata(RECORDING_METADATA, meta)?;
    w.finish().with_context(|| format!("cannot finish {}", out.display()))?;
    eprintln!("pose: wrote {}", out.display());
    Ok(())
}

/// A frame the camera thread read: the frame, where it came from, and how long reading took.
struct ReadFrame {
    frame: CameraFrame,
    origin: String,
    read: Duration,
}

/// The pose service's shell. Its input is the camera the process reads, not a subscription: a
/// thread reads the frames (at the recorded pace with --realtime) and hands them over; the
/// shell counts, draws and reports what each came to, and stops the service on a frame no
/// later one can be better than (a calibration that does not fit, a detector that fails).
struct PoseShell {
    vision: VisionArgs,
    frames: Option<tokio::sync::mpsc::Receiver<(KeyExpr, ReadFrame)>>,
    log: Option<FrameLog>,
    /// Where the frame the stage has now came from, and how long reading it took.
    current: (String, Duration),
}

impl Shell<PoseStage> for PoseShell {
    type Event = ReadFrame;

    fn feeds(&self) -> Vec<Feed<ReadFrame>> {
        Vec::new()
    }

    fn local(&mut self) -> Option<tokio::sync::mpsc::Receiver<(KeyExpr, ReadFrame)>> {
        self.frames.take()
    }

    fn cpu_bound(&self) -> bool {
        true
    }

    fn route(&mut self, _: &PoseStage, _: &KeyExpr, read: ReadFrame) -> Route<CameraFrame> {
        self.current = (read.origin, read.read);
        Route::Stage(read.frame)
    }

    fn handled(&mut self, stage: &PoseStage, frame: &CameraFrame, out: &[Output]) -> Result<()> {
        match &mut self.log {
            Some(log) => log.frame(stage, frame, out, self.current.1),
            None => Ok(()),
        }
    }

    fn refused(&mut self, _: &PoseStage, _: &KeyExpr, e: &StageError) -> Result<()> {
        Err(frame_error(&self.vision, &self.current.0, e))
    }

    fn closing(&mut self, stage: &PoseStage) {
        if let Some(log) = self.log.take() {
            log.finish(stage);
        }
    }
}

/// Reads `frames` until they end, --max-frames, or the service stops taking them; paced by
/// the capture times with `realtime`.
fn read_frames(
    mut frames: FrameSource,
    key: KeyExpr,
    max_frames: Option<u64>,
    realtime: bool,
    tx: tokio::sync::mpsc::Sender<(KeyExpr, ReadFrame)>,
) -> Result<()> {
    let mut pacing = Pacing::new(realtime.then_some(1.0));
    let started = Instant::now();
    let mut read = 0;
    while max_frames.is_none_or(|m| read < m) {
        let t_read = Instant::now();
        let Some(frame) = frames.next() else { break };
        let Frame { index, capture_ns, image, origin } = frame?;
        let took = t_read.elapsed();
        if let Some(due) = pacing.due(capture_ns) {
            std::thread::sleep(due.saturating_sub(started.elapsed()));
        }
        read += 1;
        if tx.blocking_send((key.clone(), ReadFrame { frame: CameraFrame { index, capture_ns, image }, origin, read: took })).is_err() {
            break;
        }
    }
    Ok(())
}

/// `diverwatch pose` on Zenoh: the camera thread, and the pose stage in [`run_stage`]'s loop.
fn run_to_zenoh(a: PoseArgs) -> Result<()> {
    let stage = pose_stage(&a.vision)?;
    let frames = a.vision.source.open()?;
    let log = FrameLog::start(&a.vision, &frames)?;
    let robot = a.node.resolve("pose")?.robot;
    let key = KeyExpr::new(robot, Topic::Frame { camera: a.vision.camera.clone() });
    block_on(async move {
        let (node, hb) = start(&a.node, "pose").await?;
        // Two frames in hand at most: a slow network holds the camera back, not memory.
        let (tx, rx) = tokio::sync::mpsc::channel(2);
        let (max_frames, realtime) = (a.vision.source.max_frames, a.realtime);
        let camera = std::thread::spawn(move || read_frames(frames, key, max_frames, realtime, tx));
        let shell = PoseShell { vision: a.vision.clone(), frames: Some(rx), log: Some(log), current: (String::new(), Duration::ZERO) };
        let r = run_stage(&node, stage, shell, shutdown_signal("pose")).await;
        // The receiver is gone with the loop: the camera thread stops at its next frame.
        let read = tokio::task::spawn_blocking(move || camera.join()).await;
        stop(node, hb).await;
        r?;
        match read {
            Ok(Ok(r)) => r,
            Ok(Err(_)) => Err(anyhow!("the camera thread panicked")),
            Err(e) => Err(anyhow!("the camera thread could not be joined: {e}")),
        }
    })
}
