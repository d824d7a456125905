//! `diverwatch analyse`: camera frames through the whole chain in one process, with the stage
//! objects the services run (`diverwatch_pipeline`'s chain, fed by its driver): source -> pose
//! network -> tracker -> lifter -> features -> classifier -> monitor. Prints the monitor's
//! state changes and alerts as they happen, then one line per track and what every stage cost
//! per frame (`--json` writes both); `--out` records every message for `replay`. `bench-video`
//! is the same run with only the costs.
//!
//! What a robotics engineer runs on their own footage before putting the services on a robot,
//! and what `tests/vision.rs` runs over the pedestrian video vtest.avi.

mod report;

pub use report::{AnalyseReport, CROSSING_SPEED, SpeedGroup, StageCost, TrackReport, speed_groups};
use report::{cost, image_speed};

use crate::arg_groups::{TimebaseArgs, VariantArg, VisionArgs, load_lifter};
use crate::pose::{self, FrameOutput, ImageStep};
use crate::replay::print_decisions;
use crate::shared::{DEFAULT_LIFTER, PAPER_LAYOUT_MODEL, WallClock, monitor_config, state_name};
use crate::zoo::load_model;
use anyhow::{Context, Result};
use clap::Args;
use diverwatch_core::monitor::MonitorEvent;
use diverwatch_pipeline::monitor::kind_name;
use diverwatch_pipeline::{Chain, Decision, Driver, Input, LiftStage, Output, Pacing, PoseStage, StageError, StageTimes, Step};
use diverwatch_proto::{DiverStateKind, RECORDING_METADATA};
use diverwatch_recording::RecordingWriter;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct AnalyseArgs {
    #[command(flatten)]
    pub vision: VisionArgs,
    /// Lifter: a model directory or an ONNX file with the lifter contract.
    #[arg(long, default_value = DEFAULT_LIFTER)]
    pub lifter: PathBuf,
    #[command(flatten)]
    pub variant: VariantArg,
    #[command(flatten)]
    pub timebase: TimebaseArgs,
    /// Classifier (a model directory with `card.json`). `--model` is the pose network's. The
    /// default is the paper's layout: the cues models, trained on simulated divers, call real
    /// walkers still (README); `models/default/cnn_cw-limbs-lifted` is the simulated camera path's.
    #[arg(long, default_value = PAPER_LAYOUT_MODEL)]
    pub classifier: PathBuf,
    /// Interval of the consistency check's votes, seconds (0: every prediction votes, the paper).
    #[arg(long)]
    pub vote_interval_s: Option<f64>,
    #[command(flatten)]
    pub rule: crate::arg_groups::RuleArgs,
    /// Robot name in the keys and the report.
    #[arg(long, default_value = "camera")]
    pub robot: String,
    /// Record every message (frames, detections, 2D and 3D poses, windows, predictions,
    /// states, alerts) into this MCAP file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the report (tracks and stage costs) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Print every state change (by default: alerts and changes into or out of NOT_SWIMMING,
    /// LOST and STALE).
    #[arg(long)]
    pub verbose: bool,
}

/// `bench-video`: the same run, reporting only what each stage cost.
#[derive(Debug, Clone, Args)]
pub struct BenchVideoArgs {
    #[command(flatten)]
    pub run: AnalyseArgs,
}

#[derive(Default)]
struct Costs {
    lift: Vec<Duration>,
    features: Vec<Duration>,
    classify: Vec<Duration>,
    monitor: Vec<Duration>,
}

/// The chain behind the camera, and what its last image came to.
struct Analysed {
    driver: Driver,
    decisions: Vec<Decision>,
    spent: StageTimes,
}

impl ImageStep for Analysed {
    fn pose_stage(&self) -> Option<&PoseStage> {
        self.driver.chain().pose.as_ref()
    }

    fn step(&mut self, image: &Input, out: &mut Vec<Output>) -> Result<(), StageError> {
        let (decisions, spent) = (&mut self.decisions, &mut self.spent);
        decisions.clear();
        self.driver.feed(image, &mut |_| {}, &mut |step: Step<'_>| {
            out.extend_from_slice(step.outputs);
            decisions.extend_from_slice(step.decisions);
            *spent = step.spent;
            Ok::<(), StageError>(())
        })
    }
}

/// Runs the chain; returns the report (and prints the decisions unless `quiet`).
pub fn analyse(a: &AnalyseArgs, quiet: bool) -> Result<AnalyseReport> {
    let timebase = a.timebase.config()?;
    let pose = pose::pose_stage(&a.vision)?;
    let lift = LiftStage::new(load_lifter("--lifter", &a.lifter, &a.variant)?, timebase)
        .with_swap_guard(a.timebase.swap.config())
        .with_edge_padding(a.timebase.edge_padding());
    let variant = lift.lifter().variant();
    let model = load_model(&a.classifier).with_context(|| format!("--classifier {}", a.classifier.display()))?;
    let model_name = model.card.model.clone();
    if !quiet {
        crate::shared::warn_pose_source(&model, Some(&lift.identity(&a.lifter.display().to_string())));
    }
    let chain = Chain::new(model, a.rule.apply(monitor_config(a.vote_interval_s)?)?)?.with_pose(pose).with_lift(lift).with_clock(WallClock::boxed());
    let mut analysed = Analysed { driver: Driver::new(chain, Pacing::as_fast_as_possible()), decisions: Vec::new(), spent: StageTimes::default() };
    let mut writer = match &a.out {
        Some(p) => Some(RecordingWriter::create(p, false).with_context(|| format!("--out {}", p.display()))?),
        None => None,
    };
    let mut tracks: BTreeMap<u32, TrackReport> = BTreeMap::new();
    let mut boxes: BTreeMap<u32, Vec<(i64, [f32; 4])>> = BTreeMap::new();
    let mut decisions: Vec<Decision> = Vec::new();
    let mut costs = Costs::default();
    let (mut lifted_poses, mut windows, mut predictions) = (0u64, 0u64, 0u64);
    let mut end_ns = 0i64;
    let started = Instant::now();
    let summary = pose::run_frames(&a.vision, &a.robot, &mut analysed, |step, o: FrameOutput| {
        end_ns = end_ns.max(o.capture_ns);
        let t = o.capture_ns.max(0);
        // What the camera made (calibration, frame, detections, tracked people) is recorded
        // first, then the frame's lifted poses, then what the stages made of them.
        let from_camera = |o: &Output| matches!(o, Output::CameraInfo(..) | Output::Frame(..) | Output::Detections(..) | Output::Pose2d(..));
        for out in o.outputs.iter().filter(|o| from_camera(o)) {
            if let Some(w) = writer.as_mut() {
                w.write_key_bytes(out.key(), t, &out.to_json_bytes()?)?;
            }
            let Output::Pose2d(_, p) = out else { continue };
            let track =
                tracks.entry(p.track_id).or_insert_with(|| TrackReport { track: p.track_id, first_s: o.capture_ns as f64 * 1e-9, ..TrackReport::default() });
            track.poses_2d += 1;
            track.last_s = o.capture_ns as f64 * 1e-9;
            boxes.entry(p.track_id).or_default().push((p.header.capture_ns, p.bbox));
        }
        costs.lift.push(step.spent.lift);
        costs.features.push(step.spent.features);
        costs.classify.push(step.spent.classify);
        costs.monitor.push(step.spent.monitor);
        for out in &o.outputs {
            let Output::Pose3d(k, msg) = out else { continue };
            if let Some(w) = writer.as_mut() {
                w.write_key_bytes(k, msg.header.capture_ns.max(0), &out.to_json_bytes()?)?;
            }
            lifted_poses += 1;
            if let Some(t) = tracks.get_mut(&msg.track_id) {
                t.lifted += 1;
            }
        }
        for out in o.outputs.iter().filter(|o| !from_camera(o)) {
            match out {
                Output::Pose3d(..) => continue,
                Output::Imu(..) => windows += 1,
                Output::Prediction(_, p) => {
                    predictions += 1;
                    if let Some(t) = tracks.get_mut(&p.track_id) {
                        t.predictions += 1;
                        t.moving_predictions += u64::from(p.label == 1);
                    }
                }
                _ => {}
            }
            if let Some(w) = writer.as_mut() {
                w.write_key(out.key(), out.capture_ns().max(0), &out.to_json()?)?;
            }
        }
        if !quiet {
            print_decisions(&step.decisions, &[], a.verbose);
        }
        decisions.extend_from_slice(&step.decisions);
        Ok(true)
    })?;
    let refused = analysed.driver.chain().refused;
    // Seconds in each state while in view: from the first 2D pose to the last lifted one
    // (LOST and what follows is the person having left).
    for (id, t) in tracks.iter_mut() {
        t.image_speed = boxes.get(id).map_or(f64::NAN, |b| image_speed(b));
        let first = (t.first_s * 1e9) as i64;
        let mut state = (first, DiverStateKind::Unknown);
        let add = |s: DiverStateKind, from: i64, to: i64, seconds: &mut BTreeMap<String, f64>| {
            if to > from {
                *seconds.entry(state_name(s).to_string()).or_insert(0.0) += (to - from) as f64 * 1e-9;
            }
        };
        let mut in_view_until = (t.last_s * 1e9) as i64;
        for d in decisions.iter().filter(|d| d.track_id == *id) {
            match &d.event {
                MonitorEvent::StateChanged { to, at_ns, .. } => {
                    if *to == DiverStateKind::Lost {
                        t.lost_in_view += u64::from(*at_ns < (t.last_s * 1e9) as i64);
                        in_view_until = in_view_until.min(*at_ns);
                    }
                    add(state.1, state.0, (*at_ns).min(in_view_until), &mut t.seconds);
                    state = (*at_ns, *to);
                }
                MonitorEvent::AlertRaised { kind, .. } => *t.alerts.entry(kind_name(*kind)).or_insert(0) += 1,
                _ => {}
            }
        }
        add(state.1, state.0, in_view_until.min(end_ns), &mut t.seconds);
    }
    if let Some(mut w) = writer {
        let mut meta = BTreeMap::new();
        meta.insert("synthetic".into(), "false".into());
        meta.insert("generator".into(), concat!("diverwatch analyse ", env!("CARGO_PKG_VERSION")).into());
        meta.insert("source".into(), a.vision.source.source.display().to_string());
        meta.insert("lifter".into(), a.lifter.display().to_string());
        meta.insert("classifier".into(), a.classifier.display().to_string());
        w.write_metadata(RECORDING_METADATA, meta)?;
        w.finish()?;
    }
    let per_frame = |f: &dyn Fn(&diverwatch_vision::detector::Timings) -> Duration| summary.timings.iter().map(f).collect::<Vec<_>>();
    let mut stages = vec![
        cost("source (read + decode frame)", &summary.source),
        cost("letterbox (ours)", &per_frame(&|t| t.preprocess)),
        cost("pose inference (ONNX Runtime)", &per_frame(&|t| t.inference)),
        cost("pose decode (ours)", &per_frame(&|t| t.decode)),
        cost("tracking", &summary.tracking),
        cost("lift (time base + ONNX Runtime)", &costs.lift),
        cost("features (pseudo-IMU)", &costs.features),
        cost("classify", &costs.classify),
        cost("monitor", &costs.monitor),
    ];
    let n = summary.timings.len().min(costs.lift.len()).min(summary.source.len());
    let totals: Vec<Duration> = (0..n)
        .map(|i| {
            let t = &summary.timings[i];
            summary.source[i]
                + t.preprocess
                + t.inference
                + t.decode
                + summary.tracking[i]
                + costs.lift[i]
                + costs.features[i]
                + costs.classify[i]
                + costs.monitor[i]
        })
        .collect();
    stages.push(cost("total", &totals));
    let tracks: Vec<TrackReport> = tracks.into_values().collect();
    Ok(AnalyseReport {
        source: a.vision.source.source.display().to_string(),
        detector: a.vision.detector.detector.clone(),
        lifter: a.lifter.display().to_string(),
        lifter_variant: variant.name().to_string(),
        model: model_name,
        frames: summary.frames,
        detections: summary.detections,
        tracked_poses: summary.poses,
        identities: summary.identities,
        lifted_poses,
        windows,
        predictions,
        refused,
        by_image_speed: speed_groups(&tracks),
        tracks,
        stages,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn print_costs(r: &AnalyseReport) {
    println!("{:<36} {:>10} {:>10} {:>9}", "stage, per frame", "median ms", "p95 ms", "total s");
    for s in &r.stages {
        println!("{:<36} {:>10.3} {:>10.3} {:>9.2}", s.stage, s.median_ms, s.p95_ms, s.total_s);
    }
}

fn write_json(a: &AnalyseArgs, r: &AnalyseReport) -> Result<()> {
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(r)?).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

pub fn run(a: AnalyseArgs) -> Result<()> {
    let r = analyse(&a, false)?;
    println!(
        "{}: {} frames, {} tracked poses in {} tracks, {} lifted ({} variant), {} windows, {} predictions by {}, {} inputs refused, {:.1} s",
        r.source, r.frames, r.tracked_poses, r.identities, r.lifted_poses, r.lifter_variant, r.windows, r.predictions, r.model, r.refused, r.wall_s
    );
    println!("{:>5} {:>13} {:>6} {:>6} {:>12} {:>10}  seconds in view by state; alerts", "track", "in view s", "lifted", "preds", "moving preds", "img speed");
    for t in &r.tracks {
        if t.lifted == 0 {
            continue;
        }
        let states: Vec<String> = t.seconds.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
        let alerts: Vec<String> = t.alerts.iter().map(|(k, v)| format!("{k} x{v}")).collect();
        println!(
            "{:>5} {:>6.1}-{:<6.1} {:>6} {:>6} {:>11.0}% {:>10.2}  {}; {}",
            t.track,
            t.first_s,
            t.last_s,
            t.lifted,
            t.predictions,
            if t.predictions > 0 { 100.0 * t.moving_predictions as f64 / t.predictions as f64 } else { f64::NAN },
            t.image_speed,
            states.join(", "),
            if alerts.is_empty() { "none".to_string() } else { alerts.join(", ") }
        );
    }
    for g in &r.by_image_speed {
        let alerts: Vec<String> = g.alerts.iter().map(|(k, v)| format!("{k} x{v}")).collect();
        let pct = |a: f64, b: f64| if b > 0.0 { format!("{:.0} %", 100.0 * a / b) } else { "-".into() };
        println!(
            "{} tracks ({} {CROSSING_SPEED} box heights/s): {}, moving predictions {} of {} ({}), SWIMMING {} of the decided time; alerts: {}",
            g.group,
            if g.group == "crossing" { ">=" } else { "<" },
            g.tracks,
            g.moving_predictions,
            g.predictions,
            pct(g.moving_predictions as f64, g.predictions as f64),
            pct(g.seconds_swimming, g.seconds_swimming + g.seconds_not_swimming),
            if alerts.is_empty() { "none".to_string() } else { alerts.join(", ") }
        );
    }
    print_costs(&r);
    write_json(&a, &r)
}

pub fn bench(a: BenchVideoArgs) -> Result<()> {
    let r = analyse(&a.run, true)?;
    println!(
        "bench-video: {} ({} frames, {} tracked poses, {} lifted) through {} -> tracker -> {} ({}) -> features -> {} -> monitor, one process",
        r.source, r.frames, r.tracked_poses, r.lifted_poses, r.detector, r.lifter, r.lifter_variant, r.model
    );
    print_costs(&r);
    write_json(&a.run, &r)
}
