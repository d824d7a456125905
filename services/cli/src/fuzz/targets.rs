//! The fuzzing targets: every decoder that takes bytes from outside the process, each with the
//! real code behind it (the stages that act on a decoded message, not only serde) and seeds
//! that are well-formed inputs of its kind, made here (a simulated dive, the chain's outputs,
//! the example files of `deploy/`).

use crate::config::Config;
use crate::shared::{DEFAULT_LIFTER, DEFAULT_MODEL};
use crate::simulate::{dive_config, write_dive};
use crate::zoo::load_model;
use anyhow::{Context, Result};
use diverwatch_alerts::config::WebhookConfig;
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_lifter::OnnxLifter;
use diverwatch_lifter::swap::SWAP_GUARD;
use diverwatch_node::ack_auth::{AckBounds, AckKey, AckKeys, AckVerifier, sign_with_nonce};
use diverwatch_pipeline::lift::SERVING_TIMEBASE;
use diverwatch_pipeline::{Chain, FeaturesStage, Input, LiftStage, MonitorInput, MonitorStage, Output, Stage};
use diverwatch_proto::{AlertAck, AlertKind, Header, Heartbeat, KeyExpr, Topic};
use diverwatch_recording::{RecordingReader, recover_bytes};
use diverwatch_topside::auth::TokenBook;
use diverwatch_topside::hub::Hub;
use diverwatch_vision::calib;
use std::path::Path;

/// One decoder of outside bytes, and what acts on what it decodes.
pub trait Target {
    fn name(&self) -> &'static str;
    /// Well-formed inputs to mutate.
    fn seeds(&self) -> &[Vec<u8>];
    /// One input. A refusal (an error) is the right answer to most; a panic never is.
    fn run(&mut self, input: &[u8]);
    /// How deep the inputs went, where the target can tell (messages the stages produced, by
    /// kind): a harness whose inputs never get past the decoder shows it here.
    fn reached(&self) -> std::collections::BTreeMap<String, u64> {
        Default::default()
    }
}

/// The names of every target, in the order `diverwatch fuzz` runs them.
pub const NAMES: &[&str] = &["stages", "topside", "acks", "mcap-read", "mcap-recover", "calibration", "config", "tokens", "webhooks", "ack-keys"];

/// The target called `name`; `dir` is scratch space for its seeds.
pub fn target(name: &str, dir: &Path) -> Result<Box<dyn Target>> {
    Ok(match name {
        "stages" => Box::new(Stages::new(messages(dir)?)?),
        "topside" => Box::new(Topside { seeds: messages(dir)?, hub: Hub::new(), n: 0 }),
        "acks" => Box::new(Acks::new()?),
        "mcap-read" => Box::new(Mcap { name: "mcap-read", seeds: vec![small_recording(dir)?], recover: false, file: Some(dir.join("fuzz-input.mcap")) }),
        "mcap-recover" => {
            let whole = small_recording(dir)?;
            // Torn files are what recovery is for: seeds cut at a quarter, a half, three quarters.
            let torn = (1..4).map(|q| whole[..whole.len() * q / 4].to_vec()).collect();
            Box::new(Mcap { name: "mcap-recover", seeds: torn, recover: true, file: None })
        }
        "calibration" => Box::new(Text::new("calibration", calibration_seeds(), |t| {
            for cam in [calib::kalibr_camchain(t, None, "fuzz"), calib::kalibr_camchain(t, Some("cam1"), "fuzz"), calib::ros_camera_info(t, "fuzz")]
                .into_iter()
                .flatten()
            {
                // What the stages do with a calibration: check it, announce it, undistort with it.
                if cam.validate().is_ok() {
                    let info = cam.to_info(Header { robot: "r".into(), seq: 0, capture_ns: 0 }, "front");
                    let _ = diverwatch_pipeline::lift::camera_of(&info);
                    let mut d = vec![diverwatch_proto::Detection2d {
                        bbox: [1.0, 2.0, 30.0, 40.0],
                        score: 0.9,
                        keypoints: vec![diverwatch_proto::Keypoint2d { x: 5.0, y: 6.0, confidence: 0.8 }; 17],
                    }];
                    calib::undistort_detections(&cam, &mut d);
                }
            }
        })),
        "config" => Box::new(Text::new("config", vec![read_repo("deploy/diverwatch.example.toml")?], |t| {
            let _ = Config::parse(t);
        })),
        "tokens" => Box::new(Text::new("tokens", vec![TOKENS.as_bytes().to_vec()], |t| {
            let _ = TokenBook::from_toml(t);
        })),
        "webhooks" => Box::new(Text::new("webhooks", vec![WEBHOOKS_TOML.as_bytes().to_vec(), WEBHOOKS_JSON.as_bytes().to_vec()], |t| {
            let _ = WebhookConfig::from_toml_str(t);
            let _ = WebhookConfig::from_json_str(t);
        })),
        "ack-keys" => Box::new(Text::new("ack-keys", vec![read_repo("deploy/ack-keys.example.toml")?], |t| {
            let _ = AckKeys::from_toml(t);
        })),
        other => anyhow::bail!("no fuzzing target {other:?} (targets: {})", NAMES.join(", ")),
    })
}

fn read_repo(rel: &str) -> Result<Vec<u8>> {
    std::fs::read(rel).with_context(|| format!("cannot read the seed {rel} (run from the repository root)"))
}

/// A message as one input: its key, a newline, its payload (both come from outside).
fn keyed(key: &str, payload: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(key.len() + 1 + payload.len());
    v.extend_from_slice(key.as_bytes());
    v.push(b'\n');
    v.extend_from_slice(payload);
    v
}

fn split_keyed(input: &[u8]) -> Option<(&str, &[u8])> {
    let nl = input.iter().position(|&b| b == b'\n')?;
    Some((std::str::from_utf8(&input[..nl]).ok()?, &input[nl + 1..]))
}

/// A simulated dive (synthetic: 2 divers, 30 s, diver 0 stops) written to `dir`.
fn dive(dir: &Path) -> Result<std::path::PathBuf> {
    let p = dir.join("fuzz-seed-dive.mcap");
    if !p.exists() {
        write_dive(dive_config(424_242, 2, 30.0, "dive")?, "auv", &p)?;
    }
    Ok(p)
}

/// Every kind of message on the wire, well-formed: a simulated dive's (calibration, frames, 2D
/// and 3D poses), what the chain makes of it (windows, predictions, states, alerts, LED),
/// heartbeats and acknowledgements; single messages, and runs of one diver's consecutive
/// poses (what a window or a lifter clip needs, so that mutations reach the windows and the
/// networks, and a bad stamp is followed by good ones). Truth poses and labels, which no robot
/// publishes, left out.
fn messages(dir: &Path) -> Result<Vec<Vec<u8>>> {
    let reader = RecordingReader::open(&dive(dir)?)?;
    let mut seeds = Vec::new();
    let mut chain = Chain::new(load_model(Path::new(DEFAULT_MODEL))?, MonitorConfig::default())?;
    let mut out = Vec::new();
    let mut kinds = std::collections::BTreeMap::<String, usize>::new();
    let mut info = None;
    let mut poses3d: std::collections::BTreeMap<u32, Vec<Vec<u8>>> = Default::default();
    let mut poses2d: std::collections::BTreeMap<u32, Vec<Vec<u8>>> = Default::default();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        match key.topic {
            Topic::TruthPose3d { .. } | Topic::Label { .. } => continue,
            Topic::Pose3d { track } => {
                out.clear();
                chain.on_input(&Input::Pose3d(key.clone(), reader.decode(&m)?), &mut out)?;
                for o in &out {
                    push_kind(&mut seeds, &mut kinds, &o.key().to_string(), &o.to_json_bytes()?);
                }
                poses3d.entry(track).or_default().push(keyed(&m.topic, &m.data));
            }
            Topic::Pose2d { track } => poses2d.entry(track).or_default().push(keyed(&m.topic, &m.data)),
            Topic::CameraInfo { .. } => info = Some(keyed(&m.topic, &m.data)),
            _ => {}
        }
        push_kind(&mut seeds, &mut kinds, &m.topic, &m.data);
    }
    // Runs of 60 poses (a window of 50 needs 52) and of a calibration and 32 2D poses (a clip of
    // 27 lifts from the 27th), every 20 poses along each diver's dive.
    for run in poses3d.values() {
        for w in run.windows(60).step_by(20) {
            seeds.push(w.join(&RECORD));
        }
    }
    for run in poses2d.values() {
        for w in run.windows(32).step_by(20) {
            seeds.push(info.iter().chain(w).cloned().collect::<Vec<_>>().join(&RECORD));
        }
    }
    let beat = Heartbeat {
        header: Header { robot: "auv".into(), seq: 3, capture_ns: 2_000_000_000 },
        stage: "features".into(),
        uptime_s: 2.5,
        messages_in: 20,
        messages_out: 19,
        dropped: 1,
        latency_ms_p50: 0.4,
        latency_ms_p99: 1.5,
        latency_samples: 20,
        rate_in_hz: 10.0,
        rate_out_hz: 9.5,
    };
    seeds.push(keyed("diverwatch/auv/health/features", &serde_json::to_vec(&beat)?));
    for ack in Acks::signed() {
        seeds.push(keyed("diverwatch/auv/ack", &serde_json::to_vec(&ack)?));
    }
    Ok(seeds)
}

/// Separates the messages of one input (ASCII's record separator: never in JSON text).
const RECORD: u8 = 0x1e;

/// The messages of an input: each record's key and payload.
fn records(input: &[u8]) -> impl Iterator<Item = (&str, &[u8])> {
    input.split(|&b| b == RECORD).filter_map(split_keyed)
}

/// Keeps at most 20 messages of each kind of key: enough variety, a small seed set.
fn push_kind(seeds: &mut Vec<Vec<u8>>, kinds: &mut std::collections::BTreeMap<String, usize>, key: &str, payload: &[u8]) {
    let kind = diverwatch_node::metrics::kind_of(key).to_string();
    let n = kinds.entry(kind).or_insert(0);
    if *n < 20 {
        *n += 1;
        seeds.push(keyed(key, payload));
    }
}

/// The robot's stages, fed every decoded message of an input in order: what the chain reads
/// (calibrations, 2D and 3D poses, frames) through the [`Chain`] as the services pass it on, and
/// what only a service reads from the network (windows, predictions, acknowledgements) straight
/// to its stage. Each input starts from fresh stages (the lifter's network and the classifier
/// are loaded once; the lifter's buffers are cleared).
struct Stages {
    seeds: Vec<Vec<u8>>,
    chain: Chain,
    layout: diverwatch_proto::FeatureLayout,
    n: usize,
    out: Vec<Output>,
    reached: std::collections::BTreeMap<String, u64>,
}

impl Stages {
    fn new(seeds: Vec<Vec<u8>>) -> Result<Stages> {
        let model = load_model(Path::new(DEFAULT_MODEL))?;
        let (layout, n) = (model.card.layout, model.card.n);
        let lifter = OnnxLifter::load(Path::new(DEFAULT_LIFTER), None).map_err(|e| anyhow::anyhow!("{DEFAULT_LIFTER}: {e}"))?;
        let chain = Chain::new(model, MonitorConfig::default())?
            .with_lift(LiftStage::new(lifter, SERVING_TIMEBASE).with_swap_guard(Some(SWAP_GUARD)).with_edge_padding(true));
        Ok(Stages { seeds, chain, layout, n, out: Vec::new(), reached: Default::default() })
    }

    /// Fresh stage state for the next input.
    fn reset(&mut self) -> Result<()> {
        if let Some(lift) = &mut self.chain.lift {
            lift.clear();
        }
        self.chain.features = FeaturesStage::new(self.layout, self.n)?;
        self.chain.monitor = MonitorStage::new(MonitorConfig::default())?;
        Ok(())
    }
}

impl Target for Stages {
    fn name(&self) -> &'static str {
        "stages"
    }

    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }

    fn reached(&self) -> std::collections::BTreeMap<String, u64> {
        self.reached.clone()
    }

    fn run(&mut self, input: &[u8]) {
        if self.reset().is_err() {
            return;
        }
        fn json<T: serde::de::DeserializeOwned>(p: &[u8]) -> Option<T> {
            serde_json::from_slice(p).ok()
        }
        for (k, payload) in records(input) {
            let Some(key) = KeyExpr::parse(k) else { continue };
            let (chain, out) = (&mut self.chain, &mut self.out);
            out.clear();
            let chained = match &key.topic {
                Topic::Pose2d { .. } => json(payload).map(|p| Input::Pose2d(key.clone(), p)),
                Topic::CameraInfo { .. } => json(payload).map(|i| Input::CameraInfo(key.clone(), i)),
                Topic::Pose3d { .. } => json(payload).map(|p| Input::Pose3d(key.clone(), p)),
                Topic::Frame { .. } => json(payload).map(|f| Input::Frame(key.clone(), f)),
                _ => None,
            };
            match (chained, &key.topic) {
                // A refusal is counted by the chain; an error (the lifter failed) is an answer too.
                (Some(i), _) => {
                    let _ = chain.on_input(&i, out);
                }
                (None, Topic::Imu { .. }) => {
                    if let Some(w) = json(payload) {
                        let mut predictions = Vec::new();
                        let _ = chain.classify.on_input(&key, &w, &mut predictions);
                        for p in &predictions {
                            if let Output::Prediction(k, p) = p {
                                let _ = chain.monitor.on_input(k, &MonitorInput::Prediction(p.clone()), out);
                            }
                        }
                        out.extend(predictions);
                    }
                }
                (None, Topic::Prediction { .. }) => {
                    if let Some(p) = json(payload) {
                        let _ = chain.monitor.on_input(&key, &MonitorInput::Prediction(p), out);
                    }
                }
                (None, Topic::Ack) => {
                    if let Some(a) = json(payload) {
                        let _ = chain.monitor.on_input(&key, &MonitorInput::Ack(a), out);
                    }
                }
                _ => {}
            }
            chain.monitor.on_tick(out);
            for o in out.iter() {
                // What the stages publish must encode.
                let _ = o.to_json_bytes();
                *self.reached.entry(diverwatch_node::metrics::kind_of(&o.key().to_string()).to_string()).or_insert(0) += 1;
            }
        }
    }
}

/// The topside's message hub, which takes every message of every robot, and the snapshot a
/// browser loads from it.
struct Topside {
    seeds: Vec<Vec<u8>>,
    hub: Hub,
    n: u64,
}

impl Target for Topside {
    fn name(&self) -> &'static str {
        "topside"
    }

    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }

    fn run(&mut self, input: &[u8]) {
        self.n += 1;
        if self.n.is_multiple_of(20_000) {
            self.hub = Hub::new();
        }
        for (key, payload) in records(input) {
            let _ = self.hub.apply(key, payload, 1_700_000_000_000);
        }
        if self.n.is_multiple_of(64) {
            let _ = self.hub.snapshot(1_700_000_000_000);
        }
    }
}

/// The robot's check of a signed acknowledgement (keys from `deploy/ack-keys.example.toml`'s
/// format, a key made here).
struct Acks {
    seeds: Vec<Vec<u8>>,
    verifier: AckVerifier,
}

const ACK_KEY: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";

impl Acks {
    fn new() -> Result<Acks> {
        let seeds = Acks::signed().iter().map(serde_json::to_vec).collect::<Result<_, _>>()?;
        Ok(Acks { seeds, verifier: Acks::verifier()? })
    }

    fn verifier() -> Result<AckVerifier> {
        let keys = AckKeys::from_toml(&format!("[robots.auv]\nkey = \"{ACK_KEY}\"\n"))?;
        Ok(AckVerifier::new(keys, AckBounds::default()))
    }

    /// Acknowledgements as the topside signs them.
    fn signed() -> Vec<AlertAck> {
        let Ok(key) = AckKey::from_hex(ACK_KEY) else { return Vec::new() };
        [(None, 1u8), (Some(AlertKind::Stopped), 2), (Some(AlertKind::Lost), 3)]
            .into_iter()
            .map(|(kind, nonce)| {
                let mut ack = AlertAck {
                    header: Header { robot: "auv".into(), seq: 0, capture_ns: 5_000_000_000 },
                    track_id: 1,
                    kind,
                    by: "supervisor".into(),
                    signature: None,
                };
                sign_with_nonce(&key, &mut ack, [nonce; diverwatch_node::ack_auth::NONCE_LEN]);
                ack
            })
            .collect()
    }
}

impl Target for Acks {
    fn name(&self) -> &'static str {
        "acks"
    }

    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }

    fn run(&mut self, input: &[u8]) {
        let Ok(ack) = serde_json::from_slice::<AlertAck>(input) else { return };
        let _ = self.verifier.verify("auv", &ack, 5_000_000_000);
    }
}

/// A recording of 1.5 s of a simulated dive (small: each input is a whole file).
fn small_recording(dir: &Path) -> Result<Vec<u8>> {
    let p = dir.join("fuzz-seed-small.mcap");
    if !p.exists() {
        write_dive(dive_config(424_243, 1, 1.5, "dive")?, "auv", &p)?;
    }
    Ok(std::fs::read(&p)?)
}

/// An MCAP file: every reading a command does of one (summary, channels, metadata, every
/// message decoded), after recovery where the file is torn; with `file`, also the listing's
/// outline read from the file's end ([`diverwatch_recording::RecordingOutline`]).
struct Mcap {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    recover: bool,
    file: Option<std::path::PathBuf>,
}

impl Target for Mcap {
    fn name(&self) -> &'static str {
        self.name
    }

    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }

    fn run(&mut self, input: &[u8]) {
        let bytes = if self.recover {
            match recover_bytes(input, std::io::Cursor::new(Vec::new())) {
                Ok((_, out)) => out.into_inner(),
                Err(_) => return,
            }
        } else {
            input.to_vec()
        };
        if let Some(f) = &self.file
            && std::fs::write(f, &bytes).is_ok()
            && let Ok(Some(mut o)) = diverwatch_recording::RecordingOutline::open(f)
        {
            let _ = (o.stats(), o.channels());
            let _ = o.metadata(diverwatch_proto::RECORDING_METADATA);
        }
        let Ok(r) = RecordingReader::from_bytes(Path::new("fuzz.mcap"), bytes) else { return };
        let _ = r.stats();
        let _ = r.channels();
        let _ = r.all_metadata();
        if let Ok(messages) = r.messages() {
            for m in messages.flatten() {
                let _ = r.decode::<serde_json::Value>(&m);
            }
        }
    }
}

/// A text file's parser (configuration, tokens, webhooks, keys, calibrations): non-UTF-8 bytes
/// are refused when the file is read, so only text reaches the parser.
struct Text {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    parse: fn(&str),
}

impl Text {
    fn new(name: &'static str, seeds: Vec<Vec<u8>>, parse: fn(&str)) -> Text {
        Text { name, seeds, parse }
    }
}

impl Target for Text {
    fn name(&self) -> &'static str {
        self.name
    }

    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }

    fn run(&mut self, input: &[u8]) {
        if let Ok(t) = std::str::from_utf8(input) {
            (self.parse)(t);
        }
    }
}

fn calibration_seeds() -> Vec<Vec<u8>> {
    [
        "cam0:\n  camera_model: pinhole\n  intrinsics: [500, 500, 320, 240]\n  distortion_model: radtan\n  distortion_coeffs: [-0.1, 0.01, 0.001, 0.002]\n  resolution: [640, 480]\ncam1:\n  camera_model: pinhole\n  intrinsics: [600, 600, 640, 360]\n  distortion_model: equidistant\n  distortion_coeffs: [0.1, 0.01, 0.0, 0.0]\n  resolution: [1280, 720]\n",
        "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.01, 0, 0, 0.001]\n",
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect()
}

const TOKENS: &str = r#"allow_anonymous_view = false

[[tokens]]
name = "supervisor"
role = "supervisor"
token = "correct-horse-battery-staple-0001"

[[tokens]]
name = "viewer"
role = "viewer"
sha256 = "9f86d081884c7d659a2feaa0c55ad015a3bf4f1b2b0b822cd15d6c15b0f00a08"
"#;

const WEBHOOKS_TOML: &str = r#"
[retry]
initial_backoff_ms = 200
max_backoff_ms = 2000

[[receiver]]
name = "ops"
kind = "generic"
url = "http://127.0.0.1:9/hook"
secret = "0123456789abcdef"

[[receiver]]
name = "am"
kind = "alertmanager"
url = "http://127.0.0.1:9/am"

[[receiver]]
name = "pd"
kind = "pagerduty"
routing_key = "R0UT1NGKEY"
"#;

const WEBHOOKS_JSON: &str = r#"{"receiver":[{"name":"pd","kind":"pagerduty","routing_key":"k"}],"retry":{"initial_backoff_ms":5}}"#;
