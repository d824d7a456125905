//! `diverwatch pose`: camera frames -> 2D pose network (ONNX Runtime) -> diver tracks, published
//! on Zenoh or written to an MCAP file; `diverwatch bench-pose`: our pre- and post-processing
//! against the raw inference time.
//!
//! Per frame: `camera/<cam>/frame` (FrameMeta), `camera/<cam>/detections` (Detections2d, every
//! person), `diver/<track>/pose2d` (TrackedPose2d, one per confirmed track), and once at the
//! start `camera/<cam>/info` (the calibration the lifter undistorts with).

use crate::arg_groups::{DetectorArgs, VisionArgs};
use crate::service_node::{NodeArgs, block_on, start, stop};
use crate::shared::WallClock;
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_node::shutdown_signal;
use diverwatch_pipeline::{Calibration, CameraFrame, Output, PoseStage, Stage, StageError};
use diverwatch_proto::{CameraInfo, Detections2d, FrameMeta, KeyExpr, RECORDING_METADATA, Topic, TrackedPose2d};
use diverwatch_recording::RecordingWriter;
use diverwatch_vision::source::{self, Frame, SourceOptions};
use diverwatch_vision::{PoseDetector, Timings, Tracker, TrackerConfig, calib, draw};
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

/// What one frame produced.
pub struct FrameOutput {
    pub capture_ns: i64,
    pub frame: FrameMeta,
    pub detections: Detections2d,
    pub poses: Vec<TrackedPose2d>,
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

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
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

/// Runs source -> pose stage (detector + tracker), handing every frame's output to `emit` (the
/// camera info first). Stops when the source ends, at --max-frames, or when `emit` says so
/// (returns false).
pub fn run_frames(
    a: &VisionArgs,
    robot: &str,
    mut emit_info: impl FnMut(CameraInfo) -> Result<bool>,
    mut emit: impl FnMut(FrameOutput) -> Result<bool>,
) -> Result<Summary> {
    let (dcfg, model) = a.detector.config()?;
    let tcfg = a.tracker.config()?;
    let calibration = calibration(a)?;
    let mut stage = PoseStage::new(PoseDetector::load(&model, dcfg)?, Tracker::new(tcfg), calibration).with_clock(WallClock::boxed());
    let mut frames = a.source.open()?;
    if let Some(dir) = &a.draw {
        std::fs::create_dir_all(dir).with_context(|| format!("--draw {}", dir.display()))?;
    }
    eprintln!("pose: {} through {} ({})", frames.describe(), model.display(), a.detector.detector);
    let total = match (frames.len_hint(), a.source.max_frames) {
        (Some(n), Some(m)) => Some(n.min(m)),
        (n, m) => n.or(m),
    };
    let bar = ProgressBar::new(total.unwrap_or(0))
        .with_style(ProgressStyle::with_template("pose {bar:30} {pos}/{len} frames {per_sec} {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let mut s = Summary::default();
    let key = KeyExpr::new(robot, Topic::Frame { camera: a.camera.clone() });
    let mut outputs = Vec::new();
    loop {
        if a.source.max_frames.is_some_and(|m| s.frames >= m) {
            break;
        }
        let t_read = Instant::now();
        let Some(frame) = frames.next() else { break };
        let Frame { index, capture_ns, image, origin } = frame?;
        s.source.push(t_read.elapsed());
        let frame = CameraFrame { index, capture_ns, image };
        outputs.clear();
        stage.on_input(&key, &frame, &mut outputs).map_err(|e| match e {
            StageError::Calibration { info } => anyhow!("--calibration {} {info}", a.calibration.as_deref().unwrap_or(Path::new("")).display()),
            StageError::Detector { reason, .. } => anyhow!("frame {origin}: {reason}"),
            e => anyhow!("frame {origin}: {e}"),
        })?;
        let (mut meta, mut detections, mut poses) = (None, None, Vec::new());
        for o in outputs.drain(..) {
            match o {
                Output::CameraInfo(_, info) => {
                    if !emit_info(info)? {
                        bar.finish_and_clear();
                        return Ok(finish(s, &stage));
                    }
                }
                Output::Frame(_, m) => meta = Some(m),
                Output::Detections(_, d) => detections = Some(d),
                Output::Pose2d(_, p) => poses.push(p),
                other => bail!("the pose stage wrote a {} message", other.key()),
            }
        }
        let (Some(frame_meta), Some(detections)) = (meta, detections) else { bail!("the pose stage wrote no frame for frame {origin}") };
        let costs = stage.last_costs();
        s.tracking.push(costs.tracking);
        s.timings.push(costs.detector);
        s.frames += 1;
        s.detections += detections.detections.len() as u64;
        s.poses += poses.len() as u64;
        if let Some(dir) = &a.draw {
            let assigned = stage.last_assignments();
            let colours: Vec<usize> =
                (0..detections.detections.len()).map(|i| assigned.iter().find(|x| x.detection == i).map_or(i, |x| x.track_id as usize)).collect();
            let mut image = frame.image;
            draw::draw_detections(&mut image, &detections.detections, Some(&colours), 0.3).map_err(|e| anyhow!("{e}"))?;
            let p = dir.join(format!("frame_{index:06}.png"));
            image.save(&p).with_context(|| format!("cannot write {}", p.display()))?;
        }
        let out = FrameOutput { capture_ns, frame: frame_meta, detections, poses };
        bar.inc(1);
        bar.set_message(format!("{} people, {} tracks alive", out.detections.detections.len(), stage.live_tracks()));
        if !emit(out)? {
            break;
        }
    }
    bar.finish_and_clear();
    Ok(finish(s, &stage))
}

/// The run's closing line, and its summary.
fn finish(mut s: Summary, stage: &PoseStage) -> Summary {
    let pre = median(s.timings.iter().map(|t| ms(t.preprocess)).collect());
    let inf = median(s.timings.iter().map(|t| ms(t.inference)).collect());
    let post = median(s.timings.iter().map(|t| ms(t.decode)).collect());
    let trk = median(s.tracking.iter().map(|&d| ms(d)).collect());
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
    let w = std::cell::RefCell::new(RecordingWriter::create(out, false).with_context(|| format!("--out {}", out.display()))?);
    let robot = a.node.resolve("pose")?.robot;
    let key = |t: Topic| KeyExpr::new(robot.clone(), t);
    let cam = || a.vision.camera.clone();
    let summary = run_frames(
        &a.vision,
        &robot,
        |i| {
            w.borrow_mut().write_key(&key(Topic::CameraInfo { camera: cam() }), i.header.capture_ns.max(0), &i)?;
            Ok(true)
        },
        |o| {
            let t = o.capture_ns.max(0);
            let mut w = w.borrow_mut();
            w.write_key(&key(Topic::Frame { camera: cam() }), t, &o.frame)?;
            w.write_key(&key(Topic::Detections { camera: cam() }), t, &o.detections)?;
            for p in &o.poses {
                w.write_key(&key(Topic::Pose2d { track: p.track_id }), t, p)?;
            }
            Ok(true)
        },
    )?;
    let mut w = w.into_inner();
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

enum Message {
    Info(CameraInfo),
    Frame(FrameOutput),
}

fn run_to_zenoh(a: PoseArgs) -> Result<()> {
    let robot = a.node.resolve("pose")?.robot;
    block_on(async move {
        let (node, hb) = start(&a.node, "pose").await?;
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Message>(4);
        let args = a.clone();
        let worker_robot = robot.clone();
        // Inference is CPU work: it runs on its own thread and hands frames over.
        let worker = std::thread::spawn(move || {
            let info_tx = tx.clone();
            run_frames(
                &args.vision,
                &worker_robot,
                move |i| Ok(info_tx.blocking_send(Message::Info(i)).is_ok()),
                move |o| Ok(tx.blocking_send(Message::Frame(o)).is_ok()),
            )
            .map(|_| ())
        });
        let key = |t: Topic| KeyExpr::new(robot.clone(), t);
        let publish = async {
            let t0 = tokio::time::Instant::now();
            let mut first_ns: Option<i64> = None;
            while let Some(m) = rx.recv().await {
                match m {
                    Message::Info(i) => node.publish(&key(Topic::CameraInfo { camera: a.vision.camera.clone() }), &i).await?,
                    Message::Frame(o) => {
                        if a.realtime {
                            let first = *first_ns.get_or_insert(o.capture_ns);
                            let due = Duration::from_nanos(o.capture_ns.saturating_sub(first).max(0) as u64);
                            tokio::time::sleep_until(t0 + due).await;
                        }
                        node.publish(&key(Topic::Frame { camera: a.vision.camera.clone() }), &o.frame).await?;
                        node.publish(&key(Topic::Detections { camera: a.vision.camera.clone() }), &o.detections).await?;
                        for p in &o.poses {
                            node.publish(&key(Topic::Pose2d { track: p.track_id }), p).await?;
                        }
                        // The heartbeat's clock: the newest capture time this stage produced.
                        node.produced(o.capture_ns);
                    }
                }
            }
            // Puts are queued: let them drain before the session closes.
            tokio::time::sleep(Duration::from_millis(500)).await;
            anyhow::Ok(())
        };
        let r = tokio::select! {
            r = publish => r,
            r = shutdown_signal("pose") => r.map_err(anyhow::Error::from),
        };
        // Closing the channel stops the worker at its next frame.
        drop(rx);
        let w = tokio::task::spawn_blocking(move || worker.join()).await;
        stop(node, hb).await;
        r?;
        match w {
            Ok(Ok(r)) => r,
            Ok(Err(_)) => Err(anyhow!("the pose worker panicked")),
            Err(e) => Err(anyhow!("the pose worker could not be joined: {e}")),
        }
    })
}

#[derive(Debug, Clone, Args)]
pub struct BenchPoseArgs {
    /// Frames to time (any source `diverwatch pose` reads; default: Debian opencv-doc's
    /// pedestrian video vtest.avi).
    #[arg(long, default_value = "/usr/share/doc/opencv-doc/examples/data/vtest.avi")]
    pub source: PathBuf,
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Frames timed (after --warmup untimed ones).
    #[arg(long, default_value_t = 200)]
    pub frames: u64,
    /// Untimed frames first (ONNX Runtime's first runs allocate).
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `diverwatch bench-pose`: median letterbox, inference, decode and tracking time per frame and
/// the share of our pre + post-processing in the raw inference time.
pub fn bench(a: BenchPoseArgs) -> Result<()> {
    let (cfg, model) = a.detector.config()?;
    let mut detector = PoseDetector::load(&model, cfg.clone())?;
    let mut tracker = Tracker::new(TrackerConfig::default());
    let src = source::open(&a.source, &SourceOptions::default()).with_context(|| format!("--source {}", a.source.display()))?;
    let mut pre = Vec::new();
    let mut inf = Vec::new();
    let mut post = Vec::new();
    let mut trk = Vec::new();
    let mut size = (0, 0);
    for (i, f) in src.enumerate() {
        let f = f?;
        if i as u64 >= a.warmup + a.frames {
            break;
        }
        let (d, t) = detector.detect(&f.image)?;
        let t0 = Instant::now();
        tracker.update(&d);
        let tt = t0.elapsed();
        if (i as u64) < a.warmup {
            continue;
        }
        size = f.image.dimensions();
        pre.push(ms(t.preprocess));
        inf.push(ms(t.inference));
        post.push(ms(t.decode));
        trk.push(ms(tt));
    }
    if pre.is_empty() {
        bail!("--source {} gave no frames after {} warm-up frames", a.source.display(), a.warmup);
    }
    let n = pre.len();
    // Share per frame, then the median, so one slow inference does not hide a slow decode.
    let share: Vec<f64> = (0..n).map(|i| 100.0 * (pre[i] + post[i]) / inf[i]).collect();
    let share_trk: Vec<f64> = (0..n).map(|i| 100.0 * (pre[i] + post[i] + trk[i]) / inf[i]).collect();
    let lb = detector.letterbox_for(size.0, size.1);
    let (mp, mi, mo, mt, ms_, mst) = (median(pre), median(inf), median(post), median(trk), median(share), median(share_trk));
    println!(
        "bench-pose: {} ({} x {} frames -> {} x {} input), {n} frames, {} ONNX Runtime threads",
        model.display(),
        size.0,
        size.1,
        lb.width,
        lb.height,
        cfg.threads
    );
    println!("| step | median ms per frame |");
    println!("|---|---|");
    println!("| letterbox + tensor fill (ours) | {mp:.3} |");
    println!("| ONNX Runtime inference | {mi:.2} |");
    println!("| decode + NMS (ours) | {mo:.3} |");
    println!("| tracking (ours) | {mt:.3} |");
    println!("pre + post-processing = {ms_:.2} % of inference (median of per-frame ratios); with tracking {mst:.2} %");
    if let Some(p) = &a.json {
        let v = serde_json::json!({
            "model": model.display().to_string(), "detector": a.detector.detector, "frames": n,
            "frame_size": [size.0, size.1], "input_size": [lb.width, lb.height], "threads": cfg.threads,
            "median_ms": {"preprocess": mp, "inference": mi, "decode": mo, "tracking": mt},
            "pre_post_percent_of_inference": ms_, "with_tracking_percent": mst,
        });
        std::fs::write(p, serde_json::to_string_pretty(&v)?).with_context(|| format!("--json {}", p.display()))?;
    }
    Ok(())
}
