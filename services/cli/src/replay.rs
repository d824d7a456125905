//! `diverwatch replay <file.mcap>`: a recording's observed 3D poses and camera frames through
//! the downstream stages (features -> classify -> monitor: the objects the services run, from
//! `diverwatch_pipeline`, fed by its driver), in recorded order, as fast as possible or paced
//! at `--speed`. Everything the stages publish goes to an MCAP file and, with `--publish`, onto
//! Zenoh for a dashboard.
//!
//! The stages run on the dive's clock (capture times), one message at a time, so two replays of
//! one file give the same messages, byte for byte, whatever the pacing.

use crate::service_node::NodeArgs;
use crate::shared::{DEFAULT_MODEL, is_synthetic, monitor_config, secs, state_name};
use crate::zoo::load_model;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::monitor::{MonitorConfig, MonitorEvent};
use diverwatch_models::LoadedModel;
use diverwatch_node::Node;
use diverwatch_pipeline::{Chain, Decision, Driver, Input, Output, Pacing, Step};
use diverwatch_proto::{DiverStateKind, FrameMeta, KeyExpr, Pose3d, Topic, TrackedPose2d};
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
    #[command(flatten)]
    pub rule: crate::arg_groups::RuleArgs,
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

/// What `replay` reads of a recording, in recorded order: 3D poses, the 2D tracks (sightings,
/// see `MonitorStage::on_tracked`), and camera frames (they keep the monitor's clock going when
/// nobody is seen). A message that does not decode
/// is counted in `undecodable` and skipped.
pub fn recorded_inputs<'a>(reader: &'a RecordingReader, undecodable: &'a mut u64) -> Result<impl Iterator<Item = Result<Input>> + 'a> {
    Ok(reader.messages()?.filter_map(move |m| {
        let m = match m {
            Ok(m) => m,
            Err(e) => return Some(Err(e.into())),
        };
        let key = KeyExpr::parse(&m.topic)?;
        let input = match &key.topic {
            Topic::Pose3d { .. } => reader.decode::<Pose3d>(&m).ok().map(|p| Input::Pose3d(key, p)),
            Topic::Frame { .. } => reader.decode::<FrameMeta>(&m).ok().map(|f| Input::Frame(key, f)),
            Topic::Pose2d { .. } => reader.decode::<TrackedPose2d>(&m).ok().map(|p| Input::Pose2d(key, p)),
            _ => return None,
        };
        if input.is_none() {
            *undecodable += 1;
        }
        input.map(Ok)
    }))
}

/// Feeds `reader` through `chain` at `pacing` (`wait` sleeps until an input is due), handing
/// every output to `sink` in order.
pub fn feed(
    reader: &RecordingReader,
    chain: Chain,
    pacing: Pacing,
    wait: &mut dyn FnMut(Duration),
    mut sink: impl FnMut(&Output) -> Result<()>,
) -> Result<ReplayOutcome> {
    let mut out = ReplayOutcome::default();
    let mut undecodable = 0;
    let mut driver = Driver::new(chain, pacing);
    driver.run(recorded_inputs(reader, &mut undecodable)?, wait, &mut |step: Step<'_>| {
        if let Input::Pose3d(..) = step.input {
            out.poses += 1;
        }
        out.end_ns = out.end_ns.max(step.input.capture_ns());
        out.decisions.extend_from_slice(step.decisions);
        for o in step.outputs {
            if let Output::Prediction(k, p) = o {
                out.predictions.push((k.robot.clone(), p.track_id, p.window_end_ns, p.label));
            }
            sink(o)?;
        }
        out.outputs += step.outputs.len() as u64;
        Ok(())
    })?;
    out.refused += undecodable + driver.chain().refused;
    Ok(out)
}

/// Replays `recording` through a fresh chain with `model`, as fast as possible, recording the
/// outputs to `out` when given. What `eval` and the tests run.
pub fn replay_file(recording: &Path, model: LoadedModel, monitor: MonitorConfig, out: Option<&Path>) -> Result<ReplayOutcome> {
    let reader = RecordingReader::open(recording).with_context(|| format!("cannot replay {}", recording.display()))?;
    let chain = Chain::new(model, monitor)?;
    let mut writer = match out {
        Some(p) => Some(RecordingWriter::create(p, is_synthetic(&reader)).with_context(|| format!("--out {}", p.display()))?),
        None => None,
    };
    let outcome = feed(&reader, chain, Pacing::as_fast_as_possible(), &mut |_| {}, |o| {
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
    let model = load_model(&a.model).with_context(|| format!("--model {}", a.model.display()))?;
    let reader = RecordingReader::open(&a.recording).with_context(|| format!("cannot replay {}", a.recording.display()))?;
    let monitor = a.rule.apply(monitor_config(a.vote_interval_s)?)?;
    let model_name = model.card.model.clone();
    let chain = Chain::new(model, monitor)?;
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
    let outcome = feed(
        &reader,
        chain,
        Pacing::new(a.speed),
        &mut |due| {
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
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
                        .next_back()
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
        let raised = decisions.iter().any(|d| d.track_id == *track && matches!(d.event, MonitorEvent::AlertRaised { at_ns, .. } if at_ns >= *stop));
        if !raised {
            println!("  diver {track}: the stop at {:.1} s was MISSED (no alert)", secs(*stop));
        }
    }
}
