//! The chain as Zenoh microservices: `diverwatch router | source | imu | classify | monitor |
//! recorder`, each one OS process joined through a Zenoh router (or as peers).
//!
//! Each service is a thin shell: subscribe, run the same pure core the offline chain
//! (`crate::chain`) runs, publish. Zenoh itself is behind `diverwatch_node`; this file never
//! names it. The features service is `diverwatch imu` because `diverwatch features` already
//! names the offline dataset extraction; its heartbeat stage is still `features`.

use crate::features::observation;
use crate::zoo::LoadedModel;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::monitor::{DiverMonitor, MonitorConfig, MonitorEvent};
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_node::{Mode, Node, NodeConfig, Subscription, shutdown_signal, spawn_heartbeat};
use diverwatch_proto::{
    Alert, AlertKind, AlertStatus, DiverState, FeatureLayout, ImuWindow, KeyExpr, LedColor, LedCommand, Pose3d, Prediction,
    Topic,
};
use diverwatch_recording::{RecordingReader, RecordingWriter};
use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// How every service joins the network, flattened into each subcommand.
#[derive(Debug, Clone, Args)]
pub struct NodeArgs {
    /// Zenoh mode: `peer`, `client` (through a router) or `router`.
    #[arg(long, default_value = "peer", value_parser = parse_mode)]
    pub mode: Mode,
    /// Endpoint to connect to, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Robot this process reports for (its heartbeat key `diverwatch/<robot>/health/<stage>`).
    #[arg(long, default_value = "sim-auv")]
    pub robot: String,
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    s.parse::<Mode>().map_err(|e| e.to_string())
}

impl NodeArgs {
    fn config(&self) -> NodeConfig {
        NodeConfig { mode: self.mode, connect: self.connect.clone(), listen: self.listen.clone() }
    }
}

#[derive(Debug, Clone, Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub node: NodeArgs,
}

#[derive(Debug, Clone, Args)]
pub struct SourceArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Recording to replay (its pose3d, label and camera frame messages).
    #[arg(long)]
    pub recording: PathBuf,
    /// Replay this many times faster than recorded.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Replay as fast as possible, ignoring recorded times.
    #[arg(long, conflicts_with = "speed")]
    pub fast: bool,
}

#[derive(Debug, Clone, Args)]
pub struct ImuArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Channels: `trans` (33), `rot` (3) or `both` (36); must match the classifier's card.
    #[arg(long, default_value = "trans")]
    pub layout: String,
    /// Steps per window; must match the classifier's card.
    #[arg(long, default_value_t = 50)]
    pub n: usize,
}

#[derive(Debug, Clone, Args)]
pub struct ClassifyArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Model directory written by `diverwatch train`.
    #[arg(long, default_value = "models/default/cnn_cw-trans")]
    pub model: PathBuf,
}

#[derive(Debug, Clone, Args)]
pub struct MonitorArgs {
    #[command(flatten)]
    pub node: NodeArgs,
}

#[derive(Debug, Clone, Args)]
pub struct RecorderArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// MCAP file to write; finished cleanly on Ctrl-C or SIGTERM.
    #[arg(long)]
    pub out: PathBuf,
    /// Mark every channel synthetic (recording a simulated dive).
    #[arg(long)]
    pub synthetic: bool,
}

/// Runs a service on a multi-threaded tokio runtime (Zenoh needs one).
fn block_on(f: impl Future<Output = Result<()>>) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("cannot start the async runtime")?;
    rt.block_on(f)
}

/// Opens a stage's node and starts its heartbeat.
async fn start(args: &NodeArgs, stage: &str) -> Result<(Arc<Node>, tokio::task::JoinHandle<()>)> {
    let node = Arc::new(Node::open(&args.config(), &args.robot, stage).await?);
    let hb = spawn_heartbeat(node.clone());
    Ok((node, hb))
}

/// Stops the heartbeat and closes the session.
async fn stop(node: Arc<Node>, hb: tokio::task::JoinHandle<()>) {
    hb.abort();
    let _ = hb.await; // cancelled: its clone of the node is dropped now
    if let Ok(node) = Arc::try_unwrap(node) {
        node.close().await;
    }
}

/// `diverwatch router`: a Zenoh router inside our binary, until Ctrl-C / SIGTERM.
pub fn router(a: RouterArgs) -> Result<()> {
    block_on(async move {
        let mut node = a.node.clone();
        node.mode = Mode::Router;
        let (n, hb) = start(&node, "router").await?;
        eprintln!("router: listening on {:?}", node.listen);
        let r = shutdown_signal("router").await;
        stop(n, hb).await;
        Ok(r?)
    })
}

/// `diverwatch source`: replays a recording's poses, labels and frames onto Zenoh, then exits.
pub fn source(a: SourceArgs) -> Result<()> {
    if !(a.speed.is_finite() && a.speed > 0.0) {
        return Err(anyhow!("--speed must be a positive number, got {}", a.speed));
    }
    let reader = RecordingReader::open(&a.recording).with_context(|| format!("--recording {}", a.recording.display()))?;
    block_on(async move {
        let (node, hb) = start(&a.node, "source").await?;
        let replay = async {
            let t0 = tokio::time::Instant::now();
            let mut first: Option<u64> = None;
            let mut sent = 0u64;
            for m in reader.messages()? {
                let m = m?;
                let Some(key) = KeyExpr::parse(&m.topic) else { continue };
                if !matches!(key.topic, Topic::Pose3d { .. } | Topic::Label { .. } | Topic::Frame { .. }) {
                    continue;
                }
                if !a.fast {
                    let first = *first.get_or_insert(m.log_ns);
                    let due = Duration::from_secs_f64(m.log_ns.saturating_sub(first) as f64 * 1e-9 / a.speed);
                    tokio::time::sleep_until(t0 + due).await;
                }
                node.publish_raw(&m.topic, m.data.into_owned()).await?;
                sent += 1;
            }
            // Puts are queued: give the transmission queue time to drain before closing.
            tokio::time::sleep(Duration::from_millis(500)).await;
            eprintln!("source: replayed {sent} messages from {}", a.recording.display());
            anyhow::Ok(())
        };
        let r = tokio::select! {
            r = replay => r,
            r = shutdown_signal("source") => r.map_err(anyhow::Error::from),
        };
        stop(node, hb).await;
        r
    })
}

/// `diverwatch imu` (the features stage): poses -> one window builder per (robot, track) ->
/// `ImuWindow` on `.../imu`.
pub fn imu(a: ImuArgs) -> Result<()> {
    let layout: FeatureLayout = a.layout.parse().map_err(|e| anyhow!("--layout: {e}"))?;
    let cfg = WindowConfig { layout, n: a.n, stride: 1, ..WindowConfig::default() };
    cfg.validate().context("--n")?;
    block_on(async move {
        let (node, hb) = start(&a.node, "features").await?;
        let poses = node.subscribe(&KeyExpr::any_diver("pose3d")).await?;
        let mut builders: BTreeMap<(String, u32), WindowBuilder> = BTreeMap::new();
        let shutdown = shutdown_signal("features");
        tokio::pin!(shutdown);
        let r = loop {
            let m = tokio::select! {
                m = poses.recv::<Pose3d>() => m,
                r = &mut shutdown => break r.map_err(anyhow::Error::from),
            };
            let Some(m) = m else { break Ok(()) };
            let (Topic::Pose3d { track }, Some(obs)) = (&m.key.topic, observation(&m.msg)) else {
                poses.drop_one();
                continue;
            };
            let robot = m.key.robot.clone();
            let b = match builders.entry((robot.clone(), *track)) {
                std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::btree_map::Entry::Vacant(e) => e.insert(WindowBuilder::new(cfg)?),
            };
            for ev in b.push(&obs) {
                let WindowEvent::Window(w) = ev else { continue };
                let msg = ImuWindow {
                    header: node.header(&robot, w.newest_ns),
                    track_id: *track,
                    layout,
                    n: cfg.n,
                    dt: cfg.dt_s(),
                    start_ns: w.start_ns,
                    end_ns: w.end_ns,
                    data: w.data,
                };
                node.publish(&KeyExpr::new(robot.clone(), Topic::Imu { track: *track }), &msg).await?;
            }
        };
        stop(node, hb).await;
        r
    })
}

/// `diverwatch classify`: `ImuWindow` -> the model -> `Prediction` on `.../prediction`.
pub fn classify(a: ClassifyArgs) -> Result<()> {
    let mut model = LoadedModel::load(&a.model).with_context(|| format!("--model {}", a.model.display()))?;
    block_on(async move {
        let (node, hb) = start(&a.node, "classify").await?;
        let windows = node.subscribe(&KeyExpr::any_diver("imu")).await?;
        let shutdown = shutdown_signal("classify");
        tokio::pin!(shutdown);
        let r = loop {
            let m = tokio::select! {
                m = windows.recv::<ImuWindow>() => m,
                r = &mut shutdown => break r.map_err(anyhow::Error::from),
            };
            let Some(m) = m else { break Ok(()) };
            let Topic::Imu { track } = m.key.topic else {
                windows.drop_one();
                continue;
            };
            let w = m.msg;
            // A window of another layout or length (a misconfigured features stage) is refused
            // by the card check inside predict_raw: dropped and counted, not fatal.
            let p = match model.predict_raw(&w.data) {
                Ok(p) => p,
                Err(e) => {
                    windows.drop_one();
                    eprintln!("classify: window of diver {track} dropped: {e}");
                    continue;
                }
            };
            let msg = Prediction {
                header: node.header(&m.key.robot, w.header.capture_ns),
                track_id: track,
                model: model.card.model.clone(),
                label: diverwatch_models::label_of(&p),
                probabilities: p,
                window_end_ns: w.end_ns,
            };
            node.publish(&KeyExpr::new(m.key.robot, Topic::Prediction { track }), &msg).await?;
        };
        stop(node, hb).await;
        r
    })
}

/// What the monitor stage keeps per robot.
#[derive(Default)]
struct Robot {
    divers: BTreeMap<u32, DiverMonitor>,
    /// Newest capture time seen from this robot: the monitor's clock, so replays at any speed
    /// decide the same.
    newest_ns: i64,
    led: Option<(LedColor, bool)>,
}

impl Robot {
    fn diver(&mut self, track: u32) -> Result<&mut DiverMonitor> {
        Ok(match self.divers.entry(track) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(e) => e.insert(DiverMonitor::new(MonitorConfig::default())?),
        })
    }

    /// The robot's one LED: the most urgent of its divers' colours, blinking if any blinks.
    fn led(&self) -> (LedColor, bool) {
        let rank = |c: LedColor| match c {
            LedColor::Red => 3,
            LedColor::Amber => 2,
            LedColor::Green => 1,
            LedColor::Off => 0,
        };
        self.divers.values().map(|d| d.led()).fold((LedColor::Off, false), |(c, b), (c2, b2)| {
            (if rank(c2) > rank(c) { c2 } else { c }, b || b2)
        })
    }
}

fn kind_name(kind: AlertKind) -> String {
    serde_json::to_value(kind).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_else(|| format!("{kind:?}"))
}

fn state_msg(node: &Node, robot: &str, now_ns: i64, track: u32, d: &DiverMonitor) -> DiverState {
    DiverState {
        header: node.header(robot, now_ns),
        track_id: track,
        state: d.state(),
        since_ns: d.since_ns(),
        reason: d.reason().to_string(),
        recent_predictions: d.recent_predictions(),
        alert_latched: !d.latched_alerts().is_empty(),
    }
}

/// Publishes what one diver's events mean: its state on a change, alerts, and the LED if the
/// robot's colour changed.
async fn publish_events(node: &Node, robot: &str, r: &mut Robot, track: u32, events: Vec<MonitorEvent>) -> Result<()> {
    let now = r.newest_ns;
    let mut changed = false;
    for ev in events {
        let alert = |kind: AlertKind, status: AlertStatus, raised_ns: i64, at_ns: i64, reason: String, by: Option<String>| Alert {
            header: node.header(robot, at_ns),
            alert_id: format!("{robot}/{track}/{}/{raised_ns}", kind_name(kind)),
            track_id: track,
            kind,
            status,
            raised_ns,
            reason,
            by,
        };
        let msg = match ev {
            MonitorEvent::StateChanged { .. } => {
                changed = true;
                continue;
            }
            MonitorEvent::AlertRaised { kind, at_ns, reason } => alert(kind, AlertStatus::Raised, at_ns, at_ns, reason, None),
            MonitorEvent::AlertResolved { kind, raised_ns, at_ns, reason } => {
                alert(kind, AlertStatus::Resolved, raised_ns, at_ns, reason, None)
            }
            MonitorEvent::AlertAcknowledged { kind, raised_ns, at_ns, by } => {
                alert(kind, AlertStatus::Acknowledged, raised_ns, at_ns, String::new(), Some(by))
            }
        };
        changed = true;
        node.publish(&KeyExpr::new(robot, Topic::Alert), &msg).await?;
    }
    if changed && let Some(d) = r.divers.get(&track) {
        let msg = state_msg(node, robot, now, track, d);
        node.publish(&KeyExpr::new(robot, Topic::State { track }), &msg).await?;
    }
    let led = r.led();
    if r.led != Some(led) {
        r.led = Some(led);
        let msg = LedCommand { header: node.header(robot, now), color: led.0, blink: led.1 };
        node.publish(&KeyExpr::new(robot, Topic::Led), &msg).await?;
    }
    Ok(())
}

/// `diverwatch monitor`: predictions and sightings -> one `DiverMonitor` per (robot, track) ->
/// `DiverState`, `Alert` and `LedCommand`.
pub fn monitor(a: MonitorArgs) -> Result<()> {
    block_on(async move {
        let (node, hb) = start(&a.node, "monitor").await?;
        let preds: Subscription = node.subscribe(&KeyExpr::any_diver("prediction")).await?;
        let poses: Subscription = node.subscribe(&KeyExpr::any_diver("pose3d")).await?;
        let mut robots: BTreeMap<String, Robot> = BTreeMap::new();
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        let mut every_second = tokio::time::interval(Duration::from_secs(1));
        let shutdown = shutdown_signal("monitor");
        tokio::pin!(shutdown);
        let r: Result<()> = loop {
            tokio::select! {
                m = preds.recv::<Prediction>() => {
                    let Some(m) = m else { break Ok(()) };
                    let Topic::Prediction { track } = m.key.topic else { preds.drop_one(); continue };
                    let robot = m.key.robot;
                    let r = robots.entry(robot.clone()).or_default();
                    let t = m.msg.header.capture_ns;
                    r.newest_ns = r.newest_ns.max(t);
                    let events = r.diver(track)?.on_prediction(t, m.msg.label);
                    publish_events(&node, &robot, r, track, events).await?;
                }
                m = poses.recv::<Pose3d>() => {
                    let Some(m) = m else { break Ok(()) };
                    let Topic::Pose3d { track } = m.key.topic else { poses.drop_one(); continue };
                    let robot = m.key.robot;
                    let r = robots.entry(robot.clone()).or_default();
                    let t = m.msg.header.capture_ns;
                    r.newest_ns = r.newest_ns.max(t);
                    let events = r.diver(track)?.on_seen(t);
                    publish_events(&node, &robot, r, track, events).await?;
                }
                _ = tick.tick() => {
                    for (robot, r) in robots.iter_mut() {
                        let tracks: Vec<u32> = r.divers.keys().copied().collect();
                        for track in tracks {
                            let now = r.newest_ns;
                            let events = r.diver(track)?.on_tick(now);
                            publish_events(&node, robot, r, track, events).await?;
                        }
                    }
                }
                _ = every_second.tick() => {
                    // Late joiners (a dashboard) learn every diver's state within a second.
                    for (robot, r) in robots.iter() {
                        for (&track, d) in &r.divers {
                            let msg = state_msg(&node, robot, r.newest_ns, track, d);
                            node.publish(&KeyExpr::new(robot.clone(), Topic::State { track }), &msg).await?;
                        }
                        let (color, blink) = r.led();
                        let msg = LedCommand { header: node.header(robot, r.newest_ns), color, blink };
                        node.publish(&KeyExpr::new(robot.clone(), Topic::Led), &msg).await?;
                    }
                }
                r = &mut shutdown => break r.map_err(anyhow::Error::from),
            }
        };
        stop(node, hb).await;
        r
    })
}

/// `diverwatch recorder`: every message under `diverwatch/**` into one MCAP file, finished
/// cleanly on Ctrl-C / SIGTERM.
pub fn recorder(a: RecorderArgs) -> Result<()> {
    let mut writer = RecordingWriter::create(&a.out, a.synthetic).with_context(|| format!("--out {}", a.out.display()))?;
    block_on(async move {
        let (node, hb) = start(&a.node, "recorder").await?;
        let all = node.subscribe(&KeyExpr::all()).await?;
        let shutdown = shutdown_signal("recorder");
        tokio::pin!(shutdown);
        let mut written = 0u64;
        let r: Result<()> = loop {
            let s = tokio::select! {
                s = all.recv_raw() => s,
                r = &mut shutdown => break r.map_err(anyhow::Error::from),
            };
            let Some(s) = s else { break Ok(()) };
            // Keys outside the scheme or payloads that are not JSON would make a file no
            // reader can decode: dropped and counted instead.
            let (Some(key), Ok(value)) = (KeyExpr::parse(&s.key), serde_json::from_slice::<serde_json::Value>(&s.payload)) else {
                all.drop_one();
                continue;
            };
            // Log time is the capture time, so the recording of a replay keeps the dive's clock.
            let log_ns = value.pointer("/header/capture_ns").and_then(serde_json::Value::as_i64).unwrap_or(0).max(0);
            if let Err(e) = writer.write_key(&key, log_ns, &value) {
                break Err(e.into());
            }
            written += 1;
        };
        stop(node, hb).await;
        writer.finish().with_context(|| format!("cannot finish {}", a.out.display()))?;
        eprintln!("recorder: wrote {written} messages to {}", a.out.display());
        r
    })
}
