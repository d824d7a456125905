//! `diverwatch bench-pose`: our pre- and post-processing of the pose network against its raw
//! inference time, and the tracker's cost, per frame.

use crate::arg_groups::DetectorArgs;
use crate::shared::{median, ms};
use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_vision::source::{self, SourceOptions};
use diverwatch_vision::{PoseDetector, Tracker, TrackerConfig};
use std::path::PathBuf;
use std::time::Instant;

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
pub fn run(a: BenchPoseArgs) -> Result<()> {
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
    let m = |v: Vec<f64>| median(&v).unwrap_or(f64::NAN);
    let (mp, mi, mo, mt, ms_, mst) = (m(pre), m(inf), m(post), m(trk), m(share), m(share_trk));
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
