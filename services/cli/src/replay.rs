//! `diverwatch replay <file.mcap>`: a recording's observed 3D poses and camera frames through
//! the downstream stages (features -> classify -> monitor: the objects the services run, from
//! `crate::stages`), in recorded order, as fast as possible or paced at `--speed`. Everything
//! the stages publish goes to an MCAP file and, with `--publish`, onto Zenoh for a dashboard.
//!
//! The stages run on the dive's clock (capture times), one message at a time, so two replays of
//! one file give the same messages, byte for byte, whatever the pacing.

use crate::demo::DEFAULT_MODEL;
use crate::services::NodeArgs;
use crate::stages::{Chain, Decision, Output};
use crate::zoo::LoadedModel;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::monitor::{MonitorConfig, MonitorEvent};
use diverwatch_node::Node;
use diverwatch_proto::{DiverStateKind, FrameMeta, KeyExpr, Pose3d, Topic};
use diverwatch_recording::{RecordingReader, RecordingWriter};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// Recording to replay (its `diver/<t>/pose3d` and `camera/<c>/frame` channels).
    pub recording: PathBuf,
    /// Classifier (a directory from `diverwatch train`).
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Where the stages' outputs (imu, prediction, state, alert, led) are recorded.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pace the replay at this many times the recorded speed (1 = as recorded). Without it,
    /// as fast as possible.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Also publish the outputs onto Zenoh (node options below), e.g. for `diverwatch topside`.
    #[arg(long)]
    pub publish: bool,
    #[command(flatten)]
    pub node: NodeArgs,
    /// Interval of the consistency check's votes, seconds (0: every prediction votes).
    #[arg(long)]
    pub vote_interval_s: Option<f64>,
    /// Print every state change and alert.
    #[arg(long)]
    pub verbose: bool,
}

/// What a replay decided, with the counts of what went in and came out.
#[derive(Debug, Default)]
pub struct ReplayOutcome {
    pub decisions: Vec<Decision>,
    pub poses: u64,
    pub outputs: u64,
    pub refused: u64,
    /// Newest capture time in the recording.
    pub end_ns: i64,
    /// (robot, track, window end ns, predicted label) of every prediction.
    pub predictions: Vec<(String, u32, i64, u8)>,
}

/// Feeds `reader` through `chain`, handing every output to `sink` in order. `pace` is called
/// with each input's capture time before it is fed (sleeping for `--speed`).
pub fn feed(
    reader: &RecordingReader,
    chain: &mut Chain,
    mut pace: impl FnMut(i64),
    mut sink: impl FnMut(&Output) -> Result<()>,
) -> Result<ReplayOutcome> {
    let mut out = ReplayOutcome::default();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        let outputs = match &key.topic {
            Topic::Pose3d { .. } => {
                let Ok(pose) = reader.decode::<Pose3d>(&m) else {
                    out.refused += 1;
                    continue;
                };
                pace(pose.header.capture_ns);
                out.poses += 1;
                out.end_ns = out.end_ns.max(pose.header.capture_ns);
                chain.on_pose(&key, &pose, &mut out.decisions)
            }
            // Frames keep the monitor's clock going when nobody is seen.
            Topic::Frame { .. } => {
                let Ok(meta) = reader.decode::<FrameMeta>(&m) else {
                    out.refused += 1;
                    continue;
                };
                pace(meta.header.capture_ns);
                out.end_ns = out.end_ns.max(meta.header.capture_ns);
                chain.on_frame(&key.robot, meta.header.capture_ns, &mut out.decisions)
            }
            _ => continue,
        };
        for o in &outputs {
            if let Output::Prediction(k, p) = o {
                out.predictions.push((k.robot.clone(), p.track_id, p.window_end_ns, p.label));
            }
            sink(o)?;
        }
        out.outputs += outputs.len() as u64;
    }
    out.refused += chain.refused;
    Ok(out)
}

/// Replays `recording` through a fresh chain with `model`, as fast as possible, recording the
/// outputs to `out` when given. What `eval` and the tests run.
pub fn replay_file(recording: &Path, model: LoadedModel, monitor: MonitorConfig, out: Option<&Path>) -> Result<ReplayOutcome> {
    let reader = RecordingReader::open(recording).with_context(|| format!("cannot replay {}", recording.display()))?;
    let mut chain = Chain::new(model, monitor)?;
    let mut writer = match out {
        Some(p) => Some(RecordingWriter::create(p, is_synthetic(&reader)).with_context(|| format!("--out {}", p.display()))?),
        None => None,
    };
    let outcome = feed(&reader, &mut chain, |_| {}, |o| {
        if let Some(w) = writer.as_mut() {
            w.write_key(o.key(), o.capture_ns().max(0), &o.to_json()?)?;
        }
        Ok(())
    })?;
    if let Some(w) = writer {
        w.finish()?;
    }
    Ok(outcome)
}

pub fn run(a: ReplayArgs) -> Result<()> {
    if let Some(s) = a.speed
        && !(s.is_finite() && s > 0.0)
    {
        return Err(anyhow!("--speed must be a positive number, got {s}"));
    }
    let model = LoadedModel::load(&a.model).with_context(|| format!("--model {}", a.model.display()))?;
    let reader = RecordingReader::open(&a.recording).with_context(|| format!("cannot replay {}", a.recording.display()))?;
    let monitor = crate::stages::monitor_config(a.vote_interval_s)?;
    let model_name = model.card.model.clone();
    let mut chain = Chain::new(model, monitor)?;
    let mut writer = match &a.out {
        Some(p) => Some(RecordingWriter::create(p, is_synthetic(&reader)).with_context(|| format!("--out {}", p.display()))?),
        None => None,
    };
    // Publishing needs the async runtime; the chain itself stays synchronous.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("cannot start the async runtime")?;
    let node = if a.publish {
        let r = a.node.resolve("replay")?;
        Some(rt.block_on(Node::open(&r.config, &r.robot, "replay"))?)
    } else {
        None
    };
    let t0 = Instant::now();
    let mut first: Option<i64> = None;
    let speed = a.speed;
    let outcome = feed(
        &reader,
        &mut chain,
        |t| {
            if let Some(s) = speed {
                let first = *first.get_or_insert(t);
                let due = Duration::from_secs_f64((t - first).max(0) as f64 * 1e-9 / s);
                if let Some(wait) = due.checked_sub(t0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
        },
        |o| {
            let value = o.to_json()?;
            if let Some(w) = writer.as_mut() {
                w.write_key(o.key(), o.capture_ns().max(0), &value)?;
            }
            if let Some(n) = &node {
                rt.block_on(n.publish(o.key(), &value))?;
            }
            Ok(())
        },
    )?;
    if let Some(w) = writer {
        w.finish()?;
    }
    if let Some(n) = node {
        rt.block_on(n.close());
    }
    println!(
        "replayed {}: {} poses through features -> {} -> monitor, {} messages out, {} inputs refused, in {:.1} s",
        a.recording.display(),
        outcome.poses,
        model_name,
        outcome.outputs,
        outcome.refused,
        t0.elapsed().as_secs_f64()
    );
    print_decisions(&outcome.decisions, &[], a.verbose);
    if let Some(p) = &a.out {
        println!("outputs recorded to {}", p.display());
    }
    Ok(())
}

/// Whether the recording says it is synthetic (its outputs are marked so too).
pub fn is_synthetic(reader: &RecordingReader) -> bool {
    reader
        .metadata(diverwatch_proto::RECORDING_METADATA)
        .ok()
        .flatten()
        .is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"))
}

pub fn state_name(s: DiverStateKind) -> &'static str {
    use DiverStateKind::*;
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

/// Prints state changes and alerts; with `stops` (track, true stop ns) each alert says how
/// long after the true stop it came, or that it is a false alarm. Without `verbose`, only the
/// alerts and the state changes into and out of NOT_SWIMMING, LOST and STALE.
pub fn print_decisions(decisions: &[Decision], stops: &[(u32, i64)], verbose: bool) {
    for d in decisions {
        let who = format!("{}/diver {}", d.robot, d.track_id);
        match &d.event {
            MonitorEvent::StateChanged { from, to, at_ns, reason } => {
                let notable = |s: &DiverStateKind| !matches!(s, DiverStateKind::Unknown | DiverStateKind::Swimming);
                if verbose || notable(from) || notable(to) {
                    println!("  t = {:6.1} s  {who}  {} -> {}  ({reason})", secs(*at_ns), state_name(*from), state_name(*to));
                }
            }
            MonitorEvent::AlertRaised { kind, at_ns, reason } => {
                let since = if stops.is_empty() {
                    String::new()
                } else {
                    stops
                        .iter()
                        .filter(|(t, s)| *t == d.track_id && s <= at_ns)
                        .map(|(_, s)| format!(", {:.1} s after the true stop at {:.1} s", secs(at_ns - s), secs(*s)))
                        .last()
                        .unwrap_or_else(|| ", no true stop before it: a FALSE ALARM".to_string())
                };
                println!("  t = {:6.1} s  {who}  ALERT {:?} raised{since}  ({reason})", secs(*at_ns), kind);
            }
            MonitorEvent::AlertResolved { kind, at_ns, .. } => {
                if verbose {
                    println!("  t = {:6.1} s  {who}  alert {:?} condition ended (latched until acknowledged)", secs(*at_ns), kind);
                }
            }
            MonitorEvent::AlertAcknowledged { kind, at_ns, by, .. } => {
                println!("  t = {:6.1} s  {who}  alert {:?} acknowledged by {by}", secs(*at_ns), kind);
            }
        }
    }
    for (track, stop) in stops {
        let raised = decisions
            .iter()
            .any(|d| d.track_id == *track && matches!(d.event, MonitorEvent::AlertRaised { at_ns, .. } if at_ns >= *stop));
        if !raised {
            println!("  diver {track}: the stop at {:.1} s was MISSED (no alert)", secs(*stop));
        }
    }
}
