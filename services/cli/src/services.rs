//! The chain as Zenoh microservices: `diverwatch router | source | imu | classify | monitor |
//! recorder`, each one OS process joined through a Zenoh router (or as peers).
//!
//! Each stage service is a thin shell: [`crate::stage_service`]'s one loop (subscribe, decode,
//! call, publish) around the same stage objects the offline chain (`diverwatch_pipeline::Chain`)
//! runs, with what the service adds (the monitor's [`Shell`]). Zenoh itself is behind
//! `diverwatch_node`; this file never names it. The features service is `diverwatch imu` because
//! `diverwatch features` already names the offline dataset extraction; its heartbeat stage is
//! still `features`.

use crate::service_node::{DEFAULT_ROBOT, NodeArgs, block_on, start, stop};
use crate::shared::DEFAULT_MODEL;
use crate::stage_service::{Feed, OneFeed, Route, Shell, run_stage, serve};
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_node::ack_auth::{AckBounds, AckKeys, AckRefused, AckVerifier};
use diverwatch_node::pipeline::PipelineWatch;
use diverwatch_node::{Delivery, Mode, Node, NodeError, delivery_of, shutdown_signal};
use diverwatch_pipeline::{ClassifyStage, FeaturesStage, MonitorInput, MonitorStage, Output, Pacing, Stage};
use diverwatch_proto::{AlertAck, FeatureLayout, Heartbeat, KeyExpr, Pose3d, Prediction, Topic, TrackedPose2d};
use diverwatch_recording::RecordingReader;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub node: NodeArgs,
}

#[derive(Debug, Clone, Args)]
pub struct SourceArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Recording to replay (its 2D and 3D poses, labels, camera info and frames); or `[source]
    /// recording` in the --config file.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Replay this many times faster than recorded (default 1).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Replay as fast as possible, ignoring recorded times: every sample is sent reliably, at the
    /// pace of the slowest subscriber, so a copy of a file loses nothing.
    #[arg(long, conflicts_with = "speed")]
    pub fast: bool,
    /// Re-key the recording under this robot name: keys `diverwatch/<NAME>/...` and every
    /// message header's robot (several sources from one recording act as several robots).
    #[arg(long)]
    pub as_robot: Option<String>,
}

/// A recorded payload re-keyed under robot `robot`: its key and its header's robot. `None`
/// for a payload that is not a JSON object with a header (sent as recorded).
fn rekey(key: &KeyExpr, payload: &[u8], robot: &str) -> (String, Option<Vec<u8>>) {
    let new_key = KeyExpr::new(robot, key.topic.clone()).to_string();
    let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(payload) else { return (new_key, None) };
    match v.pointer_mut("/header/robot") {
        Some(r) => *r = serde_json::Value::String(robot.to_string()),
        None => return (new_key, None),
    }
    (new_key, serde_json::to_vec(&v).ok())
}

#[derive(Debug, Clone, Args)]
pub struct ImuArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Channels: `trans` (33), `rot` (3), `both` (36), `cues` (69) or `limbs` (48); must match the
    /// classifier's card (default: `[imu] layout`, else `limbs`, the layout of the default
    /// classifier).
    #[arg(long)]
    pub layout: Option<String>,
    /// Steps per window; must match the classifier's card (default: `[imu] n`, else 50).
    #[arg(long)]
    pub n: Option<usize>,
}

#[derive(Debug, Clone, Args)]
pub struct ClassifyArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Model directory written by `diverwatch train` (default: `[classify] model`, else
    /// `models/default/cnn_cw-trans`).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct MonitorArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// With no heartbeat from a robot's features or classify stage for this long, seconds, that
    /// robot's divers in view are STALE (nobody is watching them) and an alert is raised.
    #[arg(long, default_value_t = 1.5)]
    pub stale_after_s: f64,
    /// Per-robot acknowledgement keys (TOML, deploy/ack-keys.example.toml; mode 600): only
    /// acknowledgements signed by the topside with the robot's key silence its alarms; unsigned,
    /// forged, stale and replayed ones are refused and counted. Without it every
    /// acknowledgement is believed (the old behaviour, with a warning).
    #[arg(long)]
    pub ack_keys: Option<PathBuf>,
    /// Heartbeats under this robot name count for every robot (repeatable): the name a
    /// topside features or classify stage serving the whole fleet was started with
    /// (`--robot NAME`). Any other heartbeat counts only for the robot in its key
    /// (`diverwatch/<robot>/health/<stage>`), so one robot's live stage never hides another
    /// robot's dead one.
    #[arg(long = "shared-robot", value_name = "NAME")]
    pub shared_robots: Vec<String>,
}

/// `diverwatch router`: a Zenoh router inside our binary, until Ctrl-C / SIGTERM.
pub fn router(a: RouterArgs) -> Result<()> {
    block_on(async move {
        let mut node = a.node.clone();
        node.mode = Mode::Router;
        let (n, hb) = start(&node, "router").await?;
        eprintln!("router: listening on {:?}", node.resolve("router")?.config.listen);
        let refusals = tokio::spawn(count_access_control_refusals(n.clone()));
        let r = shutdown_signal("router").await;
        refusals.abort();
        let _ = refusals.await; // cancelled: its clone of the node is dropped now
        stop(n, hb).await;
        Ok(r?)
    })
}

/// Every second, what the router's access control refused since the last look (Zenoh drops
/// such a message silently): counted on the router's node, so it shows in its heartbeat's
/// `dropped` and its `--metrics` (`diverwatch_messages_refused_total{reason="access-control"}`),
/// and said on stderr, where a forged acknowledgement or a spoofed heartbeat is seen.
async fn count_access_control_refusals(node: Arc<Node>) {
    let mut seen = std::collections::BTreeMap::new();
    let mut every = tokio::time::interval(Duration::from_secs(1));
    let mut warned = false;
    loop {
        every.tick().await;
        match node.access_control_refusals().await {
            Ok(now) => {
                let new = diverwatch_node::new_refusals(&mut seen, &now);
                for (kind, n) in &new {
                    node.count_refused(kind, "access-control", *n);
                }
                if !new.is_empty() {
                    let what: Vec<String> = new.iter().map(|(k, n)| format!("{n} {k}")).collect();
                    eprintln!("router: access control refused {} (in all {})", what.join(", "), seen.values().sum::<u64>());
                }
            }
            Err(e) if !warned => {
                eprintln!("router: cannot read its access-control counts, refusals are not counted: {e}");
                warned = true;
            }
            Err(_) => {}
        }
    }
}

/// `diverwatch source`: replays a recording's poses, labels and frames onto Zenoh, then exits.
pub fn source(a: SourceArgs) -> Result<()> {
    let file = a.node.file()?.source;
    let speed = a.speed.or(file.speed).unwrap_or(1.0);
    let fast = a.fast || (a.speed.is_none() && file.fast.unwrap_or(false));
    let as_robot = a.as_robot.clone().or(file.as_robot);
    if !(speed.is_finite() && speed > 0.0) {
        return Err(anyhow!("--speed must be a positive number, got {speed}"));
    }
    if let Some(r) = &as_robot
        && let Err(why) = crate::config::check_robot_name(r)
    {
        return Err(anyhow!("--as-robot `{r}`: {why}"));
    }
    let recording = a.recording.clone().or(file.recording).ok_or_else(|| anyhow!("--recording is required (or `[source] recording` in --config)"))?;
    let reader = RecordingReader::open(&recording).with_context(|| format!("--recording {}", recording.display()))?;
    let mut node_args = a.node.clone();
    if let Some(r) = &as_robot
        && node_args.robot == DEFAULT_ROBOT
    {
        // A source playing robot NAME reports its heartbeat as NAME too, unless told otherwise.
        node_args.robot = r.clone();
    }
    block_on(async move {
        let (node, hb) = start(&node_args, "source").await?;
        let replay = async {
            let sent = play_recording(&node, &reader, (!fast).then_some(speed), as_robot.as_deref()).await?;
            // Puts are queued: give the transmission queue time to drain before closing.
            tokio::time::sleep(Duration::from_millis(500)).await;
            eprintln!("source: replayed {sent} messages from {}", recording.display());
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

/// Puts a recording's camera info and frames, 2D and 3D poses and labels onto Zenoh in
/// recorded order, paced at `speed` times the recorded rate (`None`: as fast as possible),
/// re-keyed to `as_robot` when given (as fast as possible, every sample goes reliably);
/// returns how many messages went out. The `source`
/// service and the demo play dives through this.
pub async fn play_recording(node: &Node, reader: &RecordingReader, speed: Option<f64>, as_robot: Option<&str>) -> Result<u64> {
    let t0 = tokio::time::Instant::now();
    let mut pacing = Pacing::new(speed);
    let mut sent = 0u64;
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        if !matches!(key.topic, Topic::Pose3d { .. } | Topic::Pose2d { .. } | Topic::Label { .. } | Topic::Frame { .. } | Topic::CameraInfo { .. }) {
            continue;
        }
        if let Some(due) = pacing.due(i64::try_from(m.log_ns).unwrap_or(i64::MAX)) {
            tokio::time::sleep_until(t0 + due).await;
        }
        let (k, payload) = match as_robot {
            Some(robot) => {
                let (k, payload) = rekey(&key, &m.data, robot);
                (k, payload.unwrap_or_else(|| m.data.into_owned()))
            }
            None => (m.topic.clone(), m.data.into_owned()),
        };
        // Paced, the replay is a live robot and keeps each topic's delivery; as fast as
        // possible, it is a file being copied and must lose nothing.
        let delivery = if speed.is_some() { delivery_of(&k) } else { Delivery::Reliable };
        node.publish_raw_as(&k, payload, delivery).await?;
        sent += 1;
    }
    Ok(sent)
}

/// `diverwatch imu` (the features stage): poses -> `FeaturesStage` -> `ImuWindow` on `.../imu`.
pub fn imu(a: ImuArgs) -> Result<()> {
    let file = a.node.file()?.imu;
    let layout = a.layout.clone().or(file.layout).unwrap_or_else(|| crate::shared::DEFAULT_LAYOUT.to_string());
    let layout: FeatureLayout = layout.parse().map_err(|e| anyhow!("--layout (or [imu] layout): {e}"))?;
    let stage = FeaturesStage::new(layout, a.n.or(file.n).unwrap_or(50)).context("--n (or [imu] n)")?;
    serve(&a.node, stage, features_shell())
}

/// The features stage reads every diver's 3D pose; a malformed one is dropped silently (a
/// flood of them would flood the log).
fn features_shell() -> OneFeed {
    OneFeed { key_expr: KeyExpr::any_diver("pose3d"), say_refusals: false }
}

/// The features stage's loop on `node` until `shutdown` or the session closes.
pub async fn run_features(node: &Node, stage: FeaturesStage, shutdown: impl Future<Output = Result<(), NodeError>>) -> Result<()> {
    run_stage(node, stage, features_shell(), shutdown).await
}

/// `diverwatch classify`: `ImuWindow` -> `ClassifyStage` -> `Prediction` on `.../prediction`.
pub fn classify(a: ClassifyArgs) -> Result<()> {
    let dir = a.model.clone().or(a.node.file()?.classify.model).unwrap_or_else(|| PathBuf::from(DEFAULT_MODEL));
    let model = crate::zoo::load_model(&dir).with_context(|| format!("--model (or [classify] model) {}", dir.display()))?;
    serve(&a.node, ClassifyStage::new(model), classify_shell())
}

/// The classify stage reads every diver's windows and says why it drops one (a window of the
/// wrong layout or length means a misconfigured features stage).
fn classify_shell() -> OneFeed {
    OneFeed { key_expr: KeyExpr::any_diver("imu"), say_refusals: true }
}

/// The classify stage's loop on `node` until `shutdown` or the session closes.
pub async fn run_classify(node: &Node, stage: ClassifyStage, shutdown: impl Future<Output = Result<(), NodeError>>) -> Result<()> {
    run_stage(node, stage, classify_shell(), shutdown).await
}

/// `diverwatch monitor`: predictions, sightings and acknowledgements -> `MonitorStage` ->
/// `DiverState`, `Alert` and `LedCommand`.
pub fn monitor(a: MonitorArgs) -> Result<()> {
    if !(a.stale_after_s.is_finite() && a.stale_after_s > 0.0) {
        return Err(anyhow!("--stale-after-s must be a positive number of seconds, got {}", a.stale_after_s));
    }
    let stage = MonitorStage::new(a.node.file()?.monitor.apply(MonitorConfig::default())?)?;
    let stale_after = Duration::from_secs_f64(a.stale_after_s);
    let verifier = match &a.ack_keys {
        Some(p) => Some(AckVerifier::new(AckKeys::load(p).with_context(|| format!("--ack-keys {}", p.display()))?, AckBounds::default())),
        None => {
            eprintln!("monitor: no --ack-keys: any acknowledgement on the network silences an alarm");
            None
        }
    };
    let watch = PipelineWatch::new(&PIPELINE_STAGES, stale_after).shared(a.shared_robots.iter().cloned());
    serve(&a.node, stage, MonitorShell { verifier, watch })
}

/// The monitor stage's loop on `node` until `shutdown` or the session closes. Its clock is the
/// newest capture time seen from each robot, ticked every 100 ms of wall time; the features and
/// classify stages' heartbeats tell it whether predictions can come at all.
pub async fn run_monitor(
    node: &Node,
    stage: MonitorStage,
    verifier: Option<AckVerifier>,
    stale_after: Duration,
    shutdown: impl Future<Output = Result<(), NodeError>>,
) -> Result<()> {
    run_monitor_with(node, stage, verifier, PipelineWatch::new(&PIPELINE_STAGES, stale_after), shutdown).await
}

/// The upstream stages whose heartbeats say whether a robot's predictions can come at all.
pub const PIPELINE_STAGES: [&str; 2] = ["features", "classify"];

/// [`run_monitor`] with the pipeline watch given: heartbeats count for the robot in their key
/// (`diverwatch/<robot>/health/<stage>`), or for every robot under a name the watch lists as
/// shared, and each robot's divers turn STALE only when that robot's pipeline is down.
pub async fn run_monitor_with(
    node: &Node,
    stage: MonitorStage,
    verifier: Option<AckVerifier>,
    watch: PipelineWatch,
    shutdown: impl Future<Output = Result<(), NodeError>>,
) -> Result<()> {
    run_stage(node, stage, MonitorShell { verifier, watch }, shutdown).await
}

/// What the monitor service adds around its stage: who may acknowledge, how many robots it
/// watches, and whether each robot's pipeline is alive.
struct MonitorShell {
    verifier: Option<AckVerifier>,
    watch: PipelineWatch,
}

/// What the monitor service reads: the stage's inputs, and the upstream stages' heartbeats.
enum MonitorFeed {
    Input(MonitorInput),
    Health(Heartbeat),
}

/// The monitor's timers: its clock's tick, and the snapshot for late joiners.
const MONITOR_TICK: usize = 0;
const MONITOR_SNAPSHOT: usize = 1;

impl Shell<MonitorStage> for MonitorShell {
    type Event = MonitorFeed;

    fn feeds(&self) -> Vec<Feed<MonitorFeed>> {
        let root = diverwatch_proto::keys::ROOT;
        vec![
            Feed::json(KeyExpr::any_diver("prediction"), |p: Prediction| MonitorFeed::Input(MonitorInput::Prediction(p))),
            Feed::json(KeyExpr::any_diver("pose3d"), |p: Pose3d| MonitorFeed::Input(MonitorInput::Seen(p))),
            Feed::json(KeyExpr::any_diver("pose2d"), |p: TrackedPose2d| MonitorFeed::Input(MonitorInput::Tracked(p))),
            Feed::json(format!("{root}/*/ack"), |a: AlertAck| MonitorFeed::Input(MonitorInput::Ack(a))),
            Feed::json(format!("{root}/*/health/*"), MonitorFeed::Health),
        ]
    }

    fn route(&mut self, stage: &MonitorStage, key: &KeyExpr, event: MonitorFeed) -> Route<MonitorInput> {
        match event {
            MonitorFeed::Input(MonitorInput::Ack(ack)) => {
                // With keys, only an ack the topside signed with this robot's key, fresh and not
                // seen before, on the robot's own clock, may silence its alarms.
                let checked = match (&mut self.verifier, stage.robot_clock(&key.robot)) {
                    (Some(v), Some(now)) => v.verify(&key.robot, &ack, now),
                    (Some(_), None) => Err(AckRefused::UnknownRobot(key.robot.clone())),
                    (None, _) => Ok(()),
                };
                match checked {
                    Ok(()) => {
                        eprintln!("monitor: acknowledgement by {} for {} diver {}", ack.by, key.robot, ack.track_id);
                        Route::Stage(MonitorInput::Ack(ack))
                    }
                    Err(e) => {
                        eprintln!("monitor: acknowledgement for {} diver {} refused: {e}", key.robot, ack.track_id);
                        Route::Refuse(e.reason())
                    }
                }
            }
            MonitorFeed::Input(input) => {
                if self.watch.robot_seen(&key.robot, Instant::now()) {
                    Route::Stage(input)
                } else {
                    Route::Refuse("robot_limit")
                }
            }
            // The key says whose stage it is; a payload naming another stage is not believed.
            MonitorFeed::Health(hb) => match &key.topic {
                Topic::Health { stage } if *stage == hb.stage => {
                    self.watch.heartbeat(&key.robot, stage, Instant::now());
                    Route::Done
                }
                _ => Route::Refuse("stage_mismatch"),
            },
        }
    }

    fn timers(&self) -> Vec<Duration> {
        vec![Duration::from_millis(100), Duration::from_secs(1)]
    }

    fn on_timer(&mut self, stage: &mut MonitorStage, timer: usize, out: &mut Vec<Output>) {
        match timer {
            MONITOR_TICK => {
                stage.on_tick(out);
                for (robot, change) in self.watch.check(Instant::now()) {
                    match &change {
                        Some(reason) => eprintln!("monitor: pipeline of {robot} down: {reason}"),
                        None => eprintln!("monitor: pipeline of {robot} back"),
                    }
                    stage.on_robot_pipeline(&robot, change.as_deref(), out);
                }
            }
            // Late joiners (a dashboard) learn every diver's state within a second.
            MONITOR_SNAPSHOT => out.extend(stage.snapshot()),
            _ => {}
        }
    }

    fn after(&mut self, stage: &mut MonitorStage) {
        // Nobody here reports the decisions: drop them so they do not pile up.
        stage.clear_decisions();
    }
}
