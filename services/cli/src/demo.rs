//! `diverwatch demo`: a simulated dive in which a diver stops, through the parts of the chain
//! that exist so far: simulate -> record (MCAP) -> pseudo-IMU windows -> classifier ->
//! consistency check and diver state. It prints the ground-truth timeline, a summary of the
//! features either side of the stop, the diver states and the alert with the seconds since the
//! true stop.

use crate::chain;
use crate::features::{PoseChoice, extract};
use crate::zoo::LoadedModel;
use diverwatch_core::monitor::{MonitorConfig, MonitorEvent};
use crate::simulate::{SimulateArgs, write_dive};
use anyhow::{Context, Result};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::window::WindowConfig;
use diverwatch_proto::{DatasetWindow, GroundTruthLabel, KeyExpr, Topic};
use diverwatch_recording::RecordingReader;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    /// Seed of the simulated dive.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Divers in the water; diver 0 stops.
    #[arg(long, default_value_t = 2)]
    pub divers: usize,
    /// Length of the dive, seconds.
    #[arg(long, default_value_t = 120.0)]
    pub duration: f64,
    /// Where the recording and the plot go.
    #[arg(long, default_value = "out/demo")]
    pub out_dir: PathBuf,
    /// Classifier (a directory from `diverwatch train`); the default ships in the repository.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
}

/// The model shipped with the repository, relative to its root.
pub const DEFAULT_MODEL: &str = "models/default/cnn_cw-trans";

/// One stretch of constant ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub start_s: f64,
    pub end_s: f64,
    pub activity: String,
    pub swimming: bool,
    pub in_view: bool,
}

/// Per-diver ground-truth timelines of a recording.
pub fn timeline(reader: &RecordingReader) -> Result<BTreeMap<u32, Vec<Segment>>> {
    let mut out: BTreeMap<u32, Vec<Segment>> = BTreeMap::new();
    for m in reader.messages()? {
        let m = m?;
        let Some(KeyExpr { topic: Topic::Label { track }, .. }) = KeyExpr::parse(&m.topic) else { continue };
        let l: GroundTruthLabel = reader.decode(&m)?;
        let t = secs(l.header.capture_ns);
        let segs = out.entry(track).or_default();
        match segs.last_mut() {
            Some(s) if s.activity == l.activity && s.swimming == (l.swimming == 1) && s.in_view == l.in_view => s.end_s = t,
            _ => segs.push(Segment { start_s: t, end_s: t, activity: l.activity, swimming: l.swimming == 1, in_view: l.in_view }),
        }
    }
    Ok(out)
}

/// Root mean square of the channels in `channels` of 36-channel windows.
fn rms(windows: &[&DatasetWindow], channels: std::ops::Range<usize>) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for w in windows {
        for row in w.data.chunks_exact(36) {
            for &v in &row[channels.clone()] {
                sum += (v as f64).powi(2);
                n += 1;
            }
        }
    }
    if n == 0 { f64::NAN } else { (sum / n as f64).sqrt() }
}

pub fn run(args: DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out_dir).with_context(|| format!("cannot create {}", args.out_dir.display()))?;
    let dive = args.out_dir.join("dive.mcap");
    let sim = SimulateArgs {
        seed: args.seed,
        divers: args.divers,
        duration: args.duration,
        scenario: "dive".into(),
        stop_at: None,
        robot: "sim-auv".into(),
        out: dive.clone(),
    };
    println!("SYNTHETIC DATA: simulated dive, seed {}, {} divers, {:.0} s", args.seed, args.divers, args.duration);
    let summary = write_dive(sim.config()?, &sim.robot, &dive)?;
    println!("recorded {} ({} frames, {} messages)", dive.display(), summary.frames, summary.messages);
    report(&dive)?;
    monitor(&dive, &args.model, &summary.stops)?;
    let plot = args.out_dir.join("dive.png");
    crate::plot::run(crate::plot::PlotArgs { input: dive.clone(), track: 0, source: PoseChoice::Observed, out: plot })?;
    println!("\nThe same chain runs as Zenoh services (diverwatch router, source, imu, classify, monitor, recorder: see the README); the supervisor dashboard is next.");
    Ok(())
}

fn state_name(s: diverwatch_proto::DiverStateKind) -> &'static str {
    use diverwatch_proto::DiverStateKind::*;
    match s {
        Unknown => "UNKNOWN",
        Swimming => "SWIMMING",
        NotSwimming => "NOT_SWIMMING",
        Lost => "LOST",
        Stale => "STALE",
    }
}

fn secs(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

/// Runs the classifier and the monitor over the recording and prints what they decided.
fn monitor(dive: &Path, model_dir: &Path, stops: &[(u32, i64)]) -> Result<()> {
    let mut model = LoadedModel::load(model_dir)
        .with_context(|| format!("the demo's classifier (pass --model DIR, or run from the repository root so {DEFAULT_MODEL} is found)"))?;
    println!(
        "\nclassifier {} ({} layout, trained on {} data) -> consistency check (G = 15, delta = 7):",
        model.card.model,
        model.card.layout.name(),
        if model.card.training.synthetic { "SYNTHETIC" } else { "real" }
    );
    let reader = RecordingReader::open(dive)?;
    let out = chain::run(&reader, &mut model, MonitorConfig::default())?;
    for e in &out.events {
        match &e.event {
            MonitorEvent::StateChanged { from, to, at_ns, reason } => {
                println!("  t = {:6.1} s  diver {}  {} -> {}  ({reason})", secs(*at_ns), e.track_id, state_name(*from), state_name(*to));
            }
            MonitorEvent::AlertRaised { kind, at_ns, reason } => {
                let since = stops
                    .iter()
                    .filter(|(t, s)| *t == e.track_id && s <= at_ns)
                    .map(|(_, s)| format!(", {:.1} s after the true stop at {:.1} s", secs(at_ns - s), secs(*s)))
                    .last()
                    .unwrap_or_else(|| ", no true stop before it: a FALSE ALARM".to_string());
                println!("  t = {:6.1} s  diver {}  ALERT {:?} raised{since}  ({reason})", secs(*at_ns), e.track_id, kind);
            }
            MonitorEvent::AlertResolved { kind, at_ns, .. } => {
                println!("  t = {:6.1} s  diver {}  alert {:?} condition ended (still latched until acknowledged)", secs(*at_ns), e.track_id, kind);
            }
            MonitorEvent::AlertAcknowledged { .. } => {}
        }
    }
    for (track, stop) in stops {
        let raised = out.events.iter().any(|e| {
            e.track_id == *track && matches!(e.event, MonitorEvent::AlertRaised { at_ns, .. } if at_ns >= *stop)
        });
        if !raised {
            println!("  diver {track}: the stop at {:.1} s was MISSED (no alert)", secs(*stop));
        }
    }
    Ok(())
}

fn report(dive: &Path) -> Result<()> {
    let reader = RecordingReader::open(dive)?;
    println!("\nground truth timeline:");
    for (track, segs) in timeline(&reader)? {
        println!("  diver {track}:");
        for s in segs.iter().filter(|s| s.end_s - s.start_s >= 0.5 || !s.swimming) {
            println!(
                "    {:6.1} - {:6.1} s  {:<13} {}{}",
                s.start_s,
                s.end_s,
                s.activity,
                if s.swimming { "swimming" } else { "NOT SWIMMING" },
                if s.in_view { "" } else { "  (out of view)" }
            );
        }
    }
    let cfg = WindowConfig { layout: FeatureLayout::Both, ..WindowConfig::default() };
    let (windows, stats) = extract(&reader, cfg, PoseChoice::Observed)?;
    println!(
        "\npseudo-IMU: {} windows of {} x {} from {} observed poses ({} resets after long gaps, {} low-confidence or NaN joint values interpolated or dropped)",
        stats.windows,
        cfg.n,
        cfg.layout.channels(),
        stats.poses,
        stats.resets,
        stats.dropped_joints
    );
    let mut by_track: BTreeMap<u32, Vec<&DatasetWindow>> = BTreeMap::new();
    for w in &windows {
        by_track.entry(w.track_id).or_default().push(w);
    }
    println!("  RMS of the translational (m/s^2) and rotational (rad/s^2) channels by ground truth:");
    println!("  {:<6} {:>9} {:>9} {:>11} {:>11} {:>11} {:>11}", "diver", "swim win", "still win", "trans swim", "trans still", "rot swim", "rot still");
    for (track, ws) in by_track {
        let (swim, still): (Vec<&DatasetWindow>, Vec<&DatasetWindow>) = ws.into_iter().partition(|w| w.label == 1);
        println!(
            "  {:<6} {:>9} {:>9} {:>11.2} {:>11.2} {:>11.2} {:>11.2}",
            track,
            swim.len(),
            still.len(),
            rms(&swim, 0..33),
            rms(&still, 0..33),
            rms(&swim, 33..36),
            rms(&still, 33..36)
        );
    }
    Ok(())
}
