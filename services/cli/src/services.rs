//! The chain as Zenoh microservices: `diverwatch router | source | imu | classify | monitor |
//! recorder`, each one OS process joined through a Zenoh router (or as peers).
//!
//! Each service is a thin shell: subscribe, run the same stage objects the offline chain
//! (`diverwatch_pipeline::Chain`) runs, publish. Zenoh itself is behind `diverwatch_node`; this
//! file never names it. The features service is `diverwatch imu` because `diverwatch features` already
//! names the offline dataset extraction; its heartbeat stage is still `features`.

use crate::service_node::{DEFAULT_ROBOT, NodeArgs, block_on, start, stop};
use crate::shared::DEFAULT_MODEL;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_node::ack_auth::{AckBounds, AckKeys, AckRefused, AckVerifier};
use diverwatch_node::pipeline::PipelineWatch;
use diverwatch_node::{Mode, Node, NodeError, Subscription, shutdown_signal};
use diverwatch_pipeline::{ClassifyStage, FeaturesStage, MonitorStage, Output, Pacing, Stage};
use diverwatch_proto::{AlertAck, FeatureLayout, Heartbeat, ImuWindow, KeyExpr, Pose3d, Prediction, Topic};
use diverwatch_recording::RecordingReader;
use std::future::Future;
use std::path::PathBuf;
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
    /// Replay as fast as possible, ignoring recorded times.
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
    /// Channels: `trans` (33), `rot` (3), `both` (36) or `cues` (69); must match the classifier's
    /// card (default: `[imu] layout`, else `cues`, the layout of the default classifier).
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
        let r = shutdown_signal("router").await;
        stop(n, hb).await;
        Ok(r?)
    })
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
        && (r.is_empty() || r.contains(['/', '*', '$', '#', '?']))
    {
        return Err(anyhow!("--as-robot `{r}`: a robot name must be non-empty, without / * $ # ?"));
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
/// re-keyed to `as_robot` when given; returns how many messages went out. The `source`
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
        match as_robot {
            Some(robot) => {
                let (k, payload) = rekey(&key, &m.data, robot);
                node.publish_raw(&k, payload.unwrap_or_else(|| m.data.into_owned())).await?;
            }
            None => node.publish_raw(&m.topic, m.data.into_owned()).await?,
        }
        sent += 1;
    }
    Ok(sent)
}

/// Publishes what a stage decided.
async fn publish_all(node: &Node, outputs: &[Output]) -> Result<()> {
    for o in outputs {
        node.publish(o.key(), &o.to_json()?).await?;
    }
    Ok(())
}

/// `diverwatch imu` (the features stage): poses -> `FeaturesStage` -> `ImuWindow` on `.../imu`.
pub fn imu(a: ImuArgs) -> Result<()> {
    let file = a.node.file()?.imu;
    let layout = a.layout.clone().or(file.layout).unwrap_or_else(|| "cues".to_string());
    let layout: FeatureLayout = layout.parse().map_err(|e| anyhow!("--layout (or [imu] layout): {e}"))?;
    let stage = FeaturesStage::new(layout, a.n.or(file.n).unwrap_or(50)).context("--n (or [imu] n)")?;
    block_on(async move {
        let (node, hb) = start(&a.node, "features").await?;
        let shutdown = shutdown_signal("features");
        let r = run_features(&node, stage, shutdown).await;
        stop(node, hb).await;
        r
    })
}

/// The features stage's loop on `node` until `shutdown` or the session closes.
pub async fn run_features(node: &Node, mut stage: FeaturesStage, shutdown: impl Future<Output = Result<(), NodeError>>) -> Result<()> {
    let poses = node.subscribe(&KeyExpr::any_diver("pose3d")).await?;
    let mut out = Vec::new();
    tokio::pin!(shutdown);
    loop {
        let m = tokio::select! {
            m = poses.recv::<Pose3d>() => m,
            r = &mut shutdown => return r.map_err(anyhow::Error::from),
        };
        let Some(m) = m else { return Ok(()) };
        out.clear();
        match stage.on_input(&m.key, &m.msg, &mut out) {
            Ok(()) => publish_all(node, &out).await?,
            Err(_) => poses.drop_one(),
        }
    }
}

/// `diverwatch classify`: `ImuWindow` -> `ClassifyStage` -> `Prediction` on `.../prediction`.
pub fn classify(a: ClassifyArgs) -> Result<()> {
    let dir = a.model.clone().or(a.node.file()?.classify.model).unwrap_or_else(|| PathBuf::from(DEFAULT_MODEL));
    let model = crate::zoo::load_model(&dir).with_context(|| format!("--model (or [classify] model) {}", dir.display()))?;
    block_on(async move {
        let (node, hb) = start(&a.node, "classify").await?;
        let r = run_classify(&node, ClassifyStage::new(model), shutdown_signal("classify")).await;
        stop(node, hb).await;
        r
    })
}

/// The classify stage's loop on `node` until `shutdown` or the session closes.
pub async fn run_classify(node: &Node, mut stage: ClassifyStage, shutdown: impl Future<Output = Result<(), NodeError>>) -> Result<()> {
    let windows = node.subscribe(&KeyExpr::any_diver("imu")).await?;
    let mut out = Vec::new();
    tokio::pin!(shutdown);
    loop {
        let m = tokio::select! {
            m = windows.recv::<ImuWindow>() => m,
            r = &mut shutdown => return r.map_err(anyhow::Error::from),
        };
        let Some(m) = m else { return Ok(()) };
        out.clear();
        match stage.on_input(&m.key, &m.msg, &mut out) {
            Ok(()) => publish_all(node, &out).await?,
            Err(e) => {
                windows.drop_one();
                eprintln!("classify: dropped: {e}");
            }
        }
    }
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
    block_on(async move {
        let (node, hb) = start(&a.node, "monitor").await?;
        let watch = PipelineWatch::new(&PIPELINE_STAGES, stale_after).shared(a.shared_robots.iter().cloned());
        let r = run_monitor_with(&node, stage, verifier, watch, shutdown_signal("monitor")).await;
        stop(node, hb).await;
        r
    })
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
    mut stage: MonitorStage,
    mut verifier: Option<AckVerifier>,
    mut watch: PipelineWatch,
    shutdown: impl Future<Output = Result<(), NodeError>>,
) -> Result<()> {
    let preds: Subscription = node.subscribe(&KeyExpr::any_diver("prediction")).await?;
    let poses: Subscription = node.subscribe(&KeyExpr::any_diver("pose3d")).await?;
    let acks: Subscription = node.subscribe(&format!("{}/*/ack", diverwatch_proto::keys::ROOT)).await?;
    let health: Subscription = node.subscribe(&format!("{}/*/health/*", diverwatch_proto::keys::ROOT)).await?;
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut every_second = tokio::time::interval(Duration::from_secs(1));
    let mut out = Vec::new();
    tokio::pin!(shutdown);
    loop {
        out.clear();
        tokio::select! {
            m = preds.recv::<Prediction>() => {
                let Some(m) = m else { return Ok(()) };
                if !watch.robot_seen(&m.key.robot, Instant::now()) {
                    preds.refuse("robot_limit");
                } else if stage.on_prediction(&m.key, &m.msg, &mut out).is_err() {
                    preds.drop_one();
                }
            }
            m = poses.recv::<Pose3d>() => {
                let Some(m) = m else { return Ok(()) };
                if !watch.robot_seen(&m.key.robot, Instant::now()) {
                    poses.refuse("robot_limit");
                } else if stage.on_pose(&m.key, &m.msg, &mut out).is_err() {
                    poses.drop_one();
                }
            }
            m = acks.recv::<AlertAck>() => {
                let Some(m) = m else { return Ok(()) };
                // With keys, only an ack the topside signed with this robot's key, fresh and not
                // seen before, on the robot's own clock, may silence its alarms.
                let checked = match (&mut verifier, stage.robot_clock(&m.key.robot)) {
                    (Some(v), Some(now)) => v.verify(&m.key.robot, &m.msg, now),
                    (Some(_), None) => Err(AckRefused::UnknownRobot(m.key.robot.clone())),
                    (None, _) => Ok(()),
                };
                match checked {
                    Ok(()) => {
                        eprintln!("monitor: acknowledgement by {} for {} diver {}", m.msg.by, m.key.robot, m.msg.track_id);
                        if stage.on_ack(&m.key, &m.msg, &mut out).is_err() {
                            acks.drop_one();
                        }
                    }
                    Err(e) => {
                        eprintln!("monitor: acknowledgement for {} diver {} refused: {e}", m.key.robot, m.msg.track_id);
                        acks.refuse(e.reason());
                    }
                }
            }
            m = health.recv::<Heartbeat>() => {
                let Some(m) = m else { return Ok(()) };
                // The key says whose stage it is; a payload naming another stage is not believed.
                match &m.key.topic {
                    Topic::Health { stage } if *stage == m.msg.stage => {
                        watch.heartbeat(&m.key.robot, stage, Instant::now());
                    }
                    _ => health.refuse("stage_mismatch"),
                }
            }
            _ = tick.tick() => {
                stage.on_tick(&mut out);
                for (robot, change) in watch.check(Instant::now()) {
                    match &change {
                        Some(reason) => eprintln!("monitor: pipeline of {robot} down: {reason}"),
                        None => eprintln!("monitor: pipeline of {robot} back"),
                    }
                    stage.on_robot_pipeline(&robot, change.as_deref(), &mut out);
                }
            }
            // Late joiners (a dashboard) learn every diver's state within a second.
            _ = every_second.tick() => out = stage.snapshot(),
            r = &mut shutdown => return r.map_err(anyhow::Error::from),
        };
        // Nobody here reports the decisions: drop them so they do not pile up.
        stage.clear_decisions();
        publish_all(node, &out).await?;
    }
}
