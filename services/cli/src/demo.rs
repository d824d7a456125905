//! `diverwatch demo`: a simulated dive (synthetic) in which diver 0 stops, through the whole
//! chain as services in one process over in-process Zenoh: a router, then the features,
//! classify and monitor stages as clients of it (the same loops `diverwatch imu | classify |
//! monitor` run), fed at `--speed` by a source, everything recorded to MCAP. It prints the
//! ground-truth timeline, the diver states and alerts as they come, with the seconds since the
//! true stop, and a verdict per stop (alerted / MISSED / FALSE ALARM).

use crate::recorded_windows::{PoseChoice, extract};
use crate::services::{play_recording, run_classify, run_features, run_monitor};
use crate::shared::{DEFAULT_MODEL, secs, state_name};
use crate::simulate::{dive_config, write_dive};
use crate::zoo::load_model;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_core::window::WindowConfig;
use diverwatch_models::LoadedModel;
use diverwatch_node::{Mode, Node, NodeConfig, NodeError, spawn_heartbeat};
use diverwatch_pipeline::{ClassifyStage, FeaturesStage, MonitorStage};
use diverwatch_proto::{Alert, AlertStatus, DatasetWindow, DiverState, GroundTruthLabel, Heartbeat, KeyExpr, Topic};
use diverwatch_recording::{RecordingReader, RecordingWriter};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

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
    /// Play the dive this many times faster than real time.
    #[arg(long, default_value_t = 5.0)]
    pub speed: f64,
    /// Serve the supervisor dashboard on this address (e.g. 127.0.0.1:8080) and keep serving
    /// after the dive until Ctrl-C (or --exit-after-s), so a browser can watch and acknowledge.
    #[arg(long)]
    pub http: Option<std::net::SocketAddr>,
    /// Tokens of the dashboard (as `diverwatch topside --tokens-file`); without it anyone on
    /// this machine may watch, and a supervisor token for this run is printed.
    #[arg(long, requires = "http")]
    pub tokens_file: Option<PathBuf>,
    /// With --http: stop this many seconds after the dive ends instead of at Ctrl-C.
    #[arg(long, requires = "http")]
    pub exit_after_s: Option<f64>,
    #[command(flatten)]
    pub rule: crate::arg_groups::RuleArgs,
}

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
    if !(args.speed.is_finite() && args.speed > 0.0) {
        return Err(anyhow!("--speed must be a positive number, got {}", args.speed));
    }
    // The rule's flags are checked before anything is simulated.
    let monitor_cfg = args.rule.apply(MonitorConfig::default())?;
    let model = load_model(&args.model)
        .with_context(|| format!("the demo's classifier (pass --model DIR, or run from the repository root so {DEFAULT_MODEL} is found)"))?;
    std::fs::create_dir_all(&args.out_dir).with_context(|| format!("cannot create {}", args.out_dir.display()))?;
    let dive = args.out_dir.join("dive.mcap");
    println!("SYNTHETIC DATA: simulated dive, seed {}, {} divers, {:.0} s", args.seed, args.divers, args.duration);
    let summary = write_dive(dive_config(args.seed, args.divers, args.duration, "dive")?, ROBOT, &dive)?;
    println!("recorded {} ({} frames, {} messages)", dive.display(), summary.frames, summary.messages);
    report(&dive)?;
    let plot = args.out_dir.join("dive.png");
    crate::plot::plot_diver(&dive, 0, PoseChoice::Observed, &plot)?;
    let recording = args.out_dir.join("demo-run.mcap");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("cannot start the async runtime")?;
    let alerts = rt.block_on(live(&args, model, monitor_cfg, &dive, &recording, &summary.stops))?;
    verdict(&alerts, &summary.stops);
    println!("\neverything the stages published is in {} (`diverwatch inspect`, or open it in Foxglove)", recording.display());
    Ok(())
}

const ROBOT: &str = "sim-auv";

/// A future that ends when the demo says stop.
fn stopped(rx: &watch::Receiver<bool>) -> impl std::future::Future<Output = Result<(), NodeError>> + use<> {
    let mut rx = rx.clone();
    async move {
        let _ = rx.wait_for(|stop| *stop).await;
        Ok(())
    }
}

/// The chain as services over Zenoh on loopback; returns every stop alert raised.
async fn live(args: &DemoArgs, model: LoadedModel, monitor_cfg: MonitorConfig, dive: &Path, recording: &Path, stops: &[(u32, i64)]) -> Result<Vec<Alert>> {
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).context("no free loopback port")?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = Node::open(&NodeConfig { mode: Mode::Router, listen: vec![endpoint.clone()], ..NodeConfig::default() }, ROBOT, "router").await?;
    let client = NodeConfig { mode: Mode::Client, connect: vec![endpoint.clone()], ..NodeConfig::default() };
    println!("\nZenoh router of the demo on {endpoint} (`diverwatch topside --connect {endpoint}` can join it)");
    println!(
        "chain: source -> features ({} layout, N = {}) -> classify ({}) -> monitor ({}), at {}x real time:",
        model.card.layout.name(),
        model.card.n,
        model.card.model,
        crate::arg_groups::RuleArgs::describe(&monitor_cfg)
            .unwrap_or_else(|| { format!("paper's consistency check, G = {}, delta = {}", monitor_cfg.consistency.g, monitor_cfg.consistency.delta) }),
        args.speed
    );
    let (tx, rx) = watch::channel(false);
    let features = FeaturesStage::new(model.card.layout, model.card.n)?;
    let monitor = MonitorStage::new(monitor_cfg)?;
    let classify = ClassifyStage::new(model);
    let mut stages = Vec::new();
    let mut nodes = Vec::new();
    for stage in ["features", "classify", "monitor"] {
        nodes.push(Arc::new(Node::open(&client, ROBOT, stage).await?));
    }
    // The stages subscribe first, then report in: a heartbeat means "ready".
    {
        let (n, down) = (nodes[0].clone(), stopped(&rx));
        stages.push(tokio::spawn(async move { run_features(&n, features, down).await }));
        let (n, down) = (nodes[1].clone(), stopped(&rx));
        stages.push(tokio::spawn(async move { run_classify(&n, classify, down).await }));
        let (n, down) = (nodes[2].clone(), stopped(&rx));
        stages.push(tokio::spawn(async move { run_monitor(&n, monitor, None, Duration::from_millis(1500), down).await }));
    }
    let console = Node::open(&client, ROBOT, "demo").await?;
    let topside = match args.http {
        Some(addr) => Some(crate::topside::demo_topside(addr, args.tokens_file.as_deref(), &args.out_dir, &client, ROBOT).await?),
        None => None,
    };
    let all = console.subscribe(&KeyExpr::all()).await?;
    let hbs: Vec<_> = nodes.iter().map(|n| spawn_heartbeat(n.clone())).collect();
    let mut writer = RecordingWriter::create(recording, true).with_context(|| format!("cannot record to {}", recording.display()))?;
    // From here on SIGTERM (`timeout`, systemd, container runtimes) ends the demo as Ctrl-C
    // does, with the recording finished: it used to kill it, leaving the file without a
    // footer (issue 14). The handler is installed now, so a signal during start-up waits.
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).context("cannot listen for SIGTERM")?;
    // Wait for the three stages' heartbeats, recording whatever comes.
    let mut ready = BTreeSet::new();
    let t0 = tokio::time::Instant::now();
    while ready.len() < 3 {
        let left = Duration::from_secs(20).checked_sub(t0.elapsed()).ok_or_else(|| anyhow!("the demo's stages did not start within 20 s (saw {ready:?})"))?;
        let Ok(Some(s)) = tokio::time::timeout(left, all.recv_raw()).await else { continue };
        if let Some(KeyExpr { topic: Topic::Health { stage }, .. }) = KeyExpr::parse(&s.key)
            && serde_json::from_slice::<Heartbeat>(&s.payload).is_ok()
        {
            ready.insert(stage);
        }
    }
    // Source: the dive's poses, labels and frames at --speed.
    let source = Node::open(&client, ROBOT, "source").await?;
    let reader = RecordingReader::open(dive)?;
    let speed = args.speed;
    let raised = {
        let play = play_recording(&source, &reader, Some(speed), None);
        tokio::pin!(play);
        let mut played = false;
        let mut drain_until: Option<tokio::time::Instant> = None;
        let mut last_state: BTreeMap<u32, String> = BTreeMap::new();
        let mut raised = Vec::new();
        loop {
            let deadline = drain_until.unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(3600));
            tokio::select! {
                r = &mut play, if !played => {
                    r?;
                    played = true;
                    // Let the last windows through the chain; with a dashboard, keep serving it.
                    let linger = match (&topside, args.exit_after_s) {
                        (None, _) => Duration::from_millis(1500),
                        (Some(_), Some(s)) => Duration::from_secs_f64(s.max(0.0)),
                        (Some(_), None) => Duration::from_secs(365 * 24 * 3600),
                    };
                    if topside.is_some() {
                        println!("the dive is over; the dashboard stays up {}", if args.exit_after_s.is_some() { format!("for {} s", linger.as_secs()) } else { "until Ctrl-C".into() });
                    }
                    drain_until = Some(tokio::time::Instant::now() + linger);
                }
                s = all.recv_raw() => {
                    let Some(s) = s else { break };
                    let Some(key) = KeyExpr::parse(&s.key) else { continue };
                    let Ok(value) = serde_json::from_slice::<serde_json::Value>(&s.payload) else { continue };
                    let log_ns = value.pointer("/header/capture_ns").and_then(serde_json::Value::as_i64).unwrap_or(0).max(0);
                    writer.write_key(&key, log_ns, &value)?;
                    match key.topic {
                        Topic::State { track } => {
                            let Ok(st) = serde_json::from_value::<DiverState>(value) else { continue };
                            let name = state_name(st.state).to_string();
                            if last_state.get(&track) != Some(&name) {
                                let from = last_state.insert(track, name.clone()).unwrap_or_else(|| "UNKNOWN".into());
                                println!("  t = {:6.1} s  diver {track}  {from} -> {name}  ({})", secs(st.since_ns), st.reason);
                            }
                        }
                        Topic::Alert => {
                            let Ok(a) = serde_json::from_value::<Alert>(value) else { continue };
                            if a.status == AlertStatus::Raised {
                                println!("  t = {:6.1} s  diver {}  ALERT {:?} raised{}  ({})", secs(a.raised_ns), a.track_id, a.kind, since_stop(stops, a.track_id, a.raised_ns), a.reason);
                                raised.push(a);
                            }
                        }
                        _ => {}
                    }
                }
                _ = tokio::time::sleep_until(deadline), if drain_until.is_some() => break,
                _ = tokio::signal::ctrl_c() => {
                    println!("interrupted: finishing {}", recording.display());
                    break;
                }
                _ = term.recv() => {
                    println!("terminated: finishing {}", recording.display());
                    break;
                }
            }
        }
        raised
    };
    let _ = tx.send(true);
    for h in hbs {
        h.abort();
    }
    for s in stages {
        s.await.context("a stage of the demo panicked")??;
    }
    writer.finish()?;
    if let Some(t) = topside {
        t.stop().await?;
    }
    drop(nodes);
    source.close().await;
    console.close().await;
    router.close().await;
    Ok(raised)
}

fn since_stop(stops: &[(u32, i64)], track: u32, at_ns: i64) -> String {
    stops
        .iter()
        .filter(|(t, s)| *t == track && *s <= at_ns)
        .map(|(_, s)| format!(", {:.1} s after the true stop at {:.1} s", secs(at_ns - s), secs(*s)))
        .next_back()
        .unwrap_or_else(|| ", no true stop before it: a FALSE ALARM".to_string())
}

/// One line per true stop: alerted after how long, or MISSED.
fn verdict(alerts: &[Alert], stops: &[(u32, i64)]) {
    use diverwatch_proto::AlertKind::{NeverSwimming, Stopped};
    println!("\nverdict:");
    for (track, stop) in stops {
        match alerts.iter().filter(|a| a.track_id == *track && matches!(a.kind, Stopped | NeverSwimming) && a.raised_ns >= *stop).map(|a| a.raised_ns).min() {
            Some(at) => println!("  diver {track}: stopped at {:.1} s, alert {:.1} s later", secs(*stop), secs(at - stop)),
            None => println!("  diver {track}: the stop at {:.1} s was MISSED (no alert)", secs(*stop)),
        }
    }
    let false_alarms =
        alerts.iter().filter(|a| matches!(a.kind, Stopped | NeverSwimming) && !stops.iter().any(|(t, s)| *t == a.track_id && *s <= a.raised_ns)).count();
    println!("  false alarms: {false_alarms}");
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
