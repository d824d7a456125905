//! `diverwatch simulate`: a simulated dive (synthetic) written to MCAP, with every channel a
//! real one would have plus the ground truth and labels only a simulation can give.

use anyhow::{Context, Result};
use clap::Args;
use diverwatch_pipeline::KeyedStamper;
use diverwatch_proto::{
    CameraInfo, Detection2d, Detections2d, FrameMeta, GroundTruthLabel, KeyExpr, Keypoint2d, Pose3d, PoseFrame, PoseSource, RECORDING_METADATA, Topic,
    TrackedPose2d,
};
use diverwatch_recording::RecordingWriter;
use diverwatch_sim::{Scenario, SimConfig, SimFrame, Simulator};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Name of the simulated camera.
pub const CAMERA: &str = "front";

// `diverwatch simulate` on the command line (a plain comment: clap would show a doc comment in
// --help). The flags are `Option`s so that a flag given explicitly can be told from a default
// and win over the --config file.
#[derive(Debug, Clone, Args)]
#[command(after_help = "With --config, a flag given on the command line overrides the file's \
value for that key (e.g. --seed to simulate another dive of the same scenario); the file's other \
keys stay. Without --config the defaults are seed 1, 1 diver, 120 s, dive. The file's [eval] \
table, if any, is only for `diverwatch eval` and is ignored here. See scenarios/ for examples.")]
pub struct SimulateCommand {
    /// Scenario file (TOML, see scenarios/): any field of the simulator's configuration
    /// (camera, bodies, motion and styles, robot, detector noise). Unknown keys and values out
    /// of range are refused, naming the key.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Seed of the simulation: the same seed gives the same file [default: 1, or the file's].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Divers in the water, 1 to 8 [default: 1, or the file's].
    #[arg(long)]
    pub divers: Option<usize>,
    /// Length of the dive, seconds [default: 120, or the file's `duration_s`].
    #[arg(long)]
    pub duration: Option<f64>,
    /// `dive`: diver 0 swims, then stops once and stays still; the others swim throughout.
    /// `trials`: every diver alternates swimming and stopping (training data)
    /// [default: dive, or the file's].
    #[arg(long)]
    pub scenario: Option<String>,
    /// Force diver 0's stop to this many seconds into a `dive` [default: random in the middle
    /// third, or the file's `stop_at_s`].
    #[arg(long)]
    pub stop_at: Option<f64>,
    /// Robot name used in the key expressions.
    #[arg(long, default_value = "sim-auv")]
    pub robot: String,
    /// Output MCAP file.
    #[arg(long)]
    pub out: PathBuf,
}

impl SimulateCommand {
    /// The configuration: the file's (or the command line's defaults), then the flags given.
    pub fn config(&self) -> Result<SimConfig> {
        let mut cfg = match &self.config {
            Some(p) => SimConfig::from_toml_file(p).context("--config")?,
            // The defaults `simulate` always had, not `SimConfig::default()` (a 300 s dive).
            None => SimConfig { seed: 1, divers: 1, duration_s: 120.0, scenario: Scenario::Dive, ..SimConfig::default() },
        };
        if let Some(v) = self.seed {
            cfg.seed = v;
        }
        if let Some(v) = self.divers {
            cfg.divers = v;
        }
        if let Some(v) = self.duration {
            cfg.duration_s = v;
        }
        if let Some(v) = &self.scenario {
            cfg.scenario = v.parse::<Scenario>().map_err(|e| anyhow::anyhow!("--scenario: {e}"))?;
        }
        if let Some(v) = self.stop_at {
            cfg.stop_at_s = Some(v);
        }
        cfg.validate().context("invalid simulation settings")?;
        Ok(cfg)
    }
}

/// One simulated dive as the other commands (`eval`, `demo`, `dataset`, `bench-chain`) ask for
/// it: `scenario` (`dive`: diver 0 swims, then stops once; `trials`: every diver alternates),
/// the simulator's other settings at their defaults, validated.
pub fn dive_config(seed: u64, divers: usize, duration_s: f64, scenario: &str) -> Result<SimConfig> {
    let scenario: Scenario = scenario.parse().map_err(|e| anyhow::anyhow!("--scenario: {e}"))?;
    let cfg = SimConfig { seed, divers, duration_s, scenario, ..SimConfig::default() };
    cfg.validate().context("invalid simulation settings")?;
    Ok(cfg)
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct DiveSummary {
    pub frames: u64,
    pub messages: u64,
    /// (track, stop onset ns) of every stop.
    pub stops: Vec<(u32, i64)>,
}

pub fn run(args: SimulateCommand) -> Result<()> {
    let cfg = args.config()?;
    let s = write_dive(cfg, &args.robot, &args.out)?;
    println!(
        "wrote {} (synthetic): {} frames, {} messages, stops: {}",
        args.out.display(),
        s.frames,
        s.messages,
        if s.stops.is_empty() {
            "none".to_string()
        } else {
            s.stops.iter().map(|(t, ns)| format!("diver {t} at {:.1} s", *ns as f64 * 1e-9)).collect::<Vec<_>>().join(", ")
        }
    );
    Ok(())
}

fn bbox(points: &[Keypoint2d]) -> [f32; 4] {
    let visible = points.iter().filter(|k| k.confidence > 0.0);
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for k in visible {
        x0 = x0.min(k.x);
        y0 = y0.min(k.y);
        x1 = x1.max(k.x);
        y1 = y1.max(k.y);
    }
    if x0 > x1 { [0.0; 4] } else { [x0, y0, x1, y1] }
}

/// Simulates and writes one dive; the simulator streams, so long dives need little memory.
pub fn write_dive(cfg: SimConfig, robot: &str, out: &Path) -> Result<DiveSummary> {
    let sim = Simulator::new(cfg.clone()).context("cannot start the simulator")?;
    let camera = sim.camera().clone();
    let profiles = sim.divers().to_vec();
    let mut w = RecordingWriter::create(out, true)?;
    // Per-topic sequence numbers, as recordings have them.
    let mut seqs = KeyedStamper::default();
    let key = |topic| KeyExpr::new(robot, topic);
    let mut messages = 0u64;
    let mut frames = 0u64;
    let info_every = (10.0 * cfg.fps).round().max(1.0) as u64;

    for frame in sim {
        let SimFrame { frame_index, capture_ns, divers } = frame;
        frames += 1;
        if frame_index % info_every == 0 {
            let k = key(Topic::CameraInfo { camera: CAMERA.into() });
            let info: CameraInfo = camera.to_info(seqs.header(&k, capture_ns), CAMERA);
            w.write_key(&k, capture_ns, &info)?;
            messages += 1;
        }
        let k = key(Topic::Frame { camera: CAMERA.into() });
        let meta = FrameMeta { header: seqs.header(&k, capture_ns), camera: CAMERA.into(), width: camera.width, height: camera.height, frame_index };
        w.write_key(&k, capture_ns, &meta)?;
        messages += 1;

        let mut detections = Vec::new();
        for d in &divers {
            let track = d.track_id;
            let k = key(Topic::TruthPose3d { track });
            let truth = Pose3d {
                header: seqs.header(&k, capture_ns),
                track_id: track,
                source: PoseSource::Truth,
                frame: PoseFrame::Camera,
                joints: d.truth_camera.to_vec(),
                confidence: vec![1.0; d.truth_camera.len()],
                delay_ns: 0,
            };
            w.write_key(&k, capture_ns, &truth)?;
            if let Some(kp) = &d.observed_2d {
                let k = key(Topic::Pose2d { track });
                let b = bbox(kp);
                let score = kp.iter().map(|k| k.confidence).sum::<f32>() / kp.len().max(1) as f32;
                let pose2d = TrackedPose2d {
                    header: seqs.header(&k, capture_ns),
                    camera: CAMERA.into(),
                    track_id: track,
                    layout: "canonical12".into(),
                    bbox: b,
                    score,
                    keypoints: kp.clone(),
                };
                w.write_key(&k, capture_ns, &pose2d)?;
                detections.push(Detection2d { bbox: b, score, keypoints: kp.clone() });
                messages += 1;
            }
            if let Some((joints, conf)) = &d.observed_3d {
                let k = key(Topic::Pose3d { track });
                let obs = Pose3d {
                    header: seqs.header(&k, capture_ns),
                    track_id: track,
                    source: PoseSource::SimulatedObservation,
                    frame: PoseFrame::Camera,
                    joints: joints.to_vec(),
                    confidence: conf.to_vec(),
                    delay_ns: 0,
                };
                w.write_key(&k, capture_ns, &obs)?;
                messages += 1;
            }
            let k = key(Topic::Label { track });
            let label = GroundTruthLabel {
                header: seqs.header(&k, capture_ns),
                track_id: track,
                swimming: u8::from(d.swimming),
                activity: d.activity.to_string(),
                posture: d.posture.to_string(),
                in_view: d.in_view,
                stop_ns: d.stop_ns,
            };
            w.write_key(&k, capture_ns, &label)?;
            messages += 2;
        }
        let k = key(Topic::Detections { camera: CAMERA.into() });
        let det = Detections2d { header: seqs.header(&k, capture_ns), camera: CAMERA.into(), layout: "canonical12".into(), detections };
        w.write_key(&k, capture_ns, &det)?;
        messages += 1;
    }

    let stops: Vec<(u32, i64)> = profiles.iter().flat_map(|p| p.stop_ns.iter().map(move |&s| (p.track_id, s))).collect();
    let mut meta = BTreeMap::new();
    meta.insert("synthetic".into(), "true".into());
    meta.insert("generator".into(), concat!("diverwatch simulate ", env!("CARGO_PKG_VERSION")).into());
    meta.insert("robot".into(), robot.into());
    meta.insert("seed".into(), cfg.seed.to_string());
    meta.insert("scenario".into(), cfg.scenario.name().into());
    meta.insert("divers".into(), cfg.divers.to_string());
    meta.insert("duration_s".into(), cfg.duration_s.to_string());
    for p in &profiles {
        // Diver identity across recordings: the simulator draws each diver from seed and track.
        meta.insert(format!("diver.{}", p.track_id), format!("sim-seed{}-diver{}", cfg.seed, p.track_id));
        meta.insert(format!("diver.{}.height_m", p.track_id), format!("{:.3}", p.height_m));
        meta.insert(format!("diver.{}.stops_ns", p.track_id), p.stop_ns.iter().map(i64::to_string).collect::<Vec<_>>().join(","));
    }
    w.write_metadata(RECORDING_METADATA, meta)?;
    w.finish()?;
    Ok(DiveSummary { frames, messages, stops })
}
