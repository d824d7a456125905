//! The downstream stages as plain state machines: message in, messages out, no transport, no
//! clock of their own. The Zenoh services (`crate::services`), `replay`, `eval`, the demo and
//! the per-frame benchmark all run these same objects, so what is measured offline is what
//! runs on the robot.
//!
//! Time is always the dive's: capture times carried in the messages. That is what makes a
//! replay give the same answer at any speed, run after run.

use crate::features::observation;
use crate::zoo::LoadedModel;
use anyhow::{Context, Result};
use diverwatch_core::monitor::{DiverMonitor, MonitorConfig, MonitorEvent};
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_proto::{
    Alert, AlertAck, AlertKind, AlertStatus, DiverState, FeatureLayout, Header, ImuWindow, KeyExpr, LedColor, LedCommand, Pose3d,
    Prediction, Topic,
};
use serde::Serialize;
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;

/// Numbers the headers a stage writes: one sequence per stage, so replays number alike.
#[derive(Debug, Default, Clone)]
pub struct Stamper {
    seq: u64,
}

impl Stamper {
    pub fn header(&mut self, robot: &str, capture_ns: i64) -> Header {
        self.seq += 1;
        Header { robot: robot.to_string(), seq: self.seq, capture_ns }
    }
}

/// One message a stage wants published.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    Imu(KeyExpr, ImuWindow),
    Prediction(KeyExpr, Prediction),
    State(KeyExpr, DiverState),
    Alert(KeyExpr, Alert),
    Led(KeyExpr, LedCommand),
}

impl Output {
    pub fn key(&self) -> &KeyExpr {
        match self {
            Output::Imu(k, _) | Output::Prediction(k, _) | Output::State(k, _) | Output::Alert(k, _) | Output::Led(k, _) => k,
        }
    }

    /// The message's capture time: the log time it is recorded under.
    pub fn capture_ns(&self) -> i64 {
        match self {
            Output::Imu(_, m) => m.header.capture_ns,
            Output::Prediction(_, m) => m.header.capture_ns,
            Output::State(_, m) => m.header.capture_ns,
            Output::Alert(_, m) => m.header.capture_ns,
            Output::Led(_, m) => m.header.capture_ns,
        }
    }

    /// The message as the JSON the services publish.
    pub fn to_json(&self) -> serde_json::Result<serde_json::Value> {
        fn v<T: Serialize>(m: &T) -> serde_json::Result<serde_json::Value> {
            serde_json::to_value(m)
        }
        match self {
            Output::Imu(_, m) => v(m),
            Output::Prediction(_, m) => v(m),
            Output::State(_, m) => v(m),
            Output::Alert(_, m) => v(m),
            Output::Led(_, m) => v(m),
        }
    }
}

/// Why a stage refused an input (the service drops and counts it).
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("{0} is not a key this stage reads")]
    WrongKey(String),
    #[error("pose on {0} has no usable joints (short, NaN or not the 12-joint layout)")]
    MalformedPose(String),
    #[error("pose on {key} claims a delay of {delay_ns} ns behind its newest frame (0 to 10 s accepted)")]
    Delay { key: String, delay_ns: i64 },
    #[error("window on {key}: {reason}")]
    Window { key: String, reason: String },
}

/// The longest `Pose3d::delay_ns` the monitor accepts (10 s: far above any lifter's).
pub const MAX_POSE_DELAY_NS: i64 = 10_000_000_000;

/// The features stage: 3D poses -> one window builder per (robot, track) -> `ImuWindow`s.
pub struct FeaturesStage {
    cfg: WindowConfig,
    builders: BTreeMap<(String, u32), WindowBuilder>,
    stamp: Stamper,
}

impl FeaturesStage {
    pub fn new(layout: FeatureLayout, n: usize) -> Result<Self> {
        let cfg = WindowConfig { layout, n, stride: 1, ..WindowConfig::default() };
        cfg.validate().context("window length")?;
        Ok(FeaturesStage { cfg, builders: BTreeMap::new(), stamp: Stamper::default() })
    }

    pub fn config(&self) -> &WindowConfig {
        &self.cfg
    }

    /// A pose arrived on `key`: the windows it completes (none until N + 2 poses without a gap).
    pub fn on_pose(&mut self, key: &KeyExpr, pose: &Pose3d) -> Result<Vec<Output>, Refused> {
        let Topic::Pose3d { track } = key.topic else { return Err(Refused::WrongKey(key.to_string())) };
        let obs = observation(pose).ok_or_else(|| Refused::MalformedPose(key.to_string()))?;
        let b = match self.builders.entry((key.robot.clone(), track)) {
            Entry::Occupied(e) => e.into_mut(),
            // The configuration was validated in `new`, so this cannot fail; refuse rather than panic.
            Entry::Vacant(e) => e.insert(
                WindowBuilder::new(self.cfg).map_err(|err| Refused::Window { key: key.to_string(), reason: err.to_string() })?,
            ),
        };
        let mut out = Vec::new();
        for ev in b.push(&obs) {
            let WindowEvent::Window(w) = ev else { continue };
            let msg = ImuWindow {
                header: self.stamp.header(&key.robot, w.newest_ns),
                track_id: track,
                layout: self.cfg.layout,
                n: self.cfg.n,
                dt: self.cfg.dt_s(),
                start_ns: w.start_ns,
                end_ns: w.end_ns,
                data: w.data,
            };
            out.push(Output::Imu(KeyExpr::new(key.robot.clone(), Topic::Imu { track }), msg));
        }
        Ok(out)
    }
}

/// The classify stage: `ImuWindow` -> the model -> `Prediction`.
pub struct ClassifyStage {
    model: LoadedModel,
    stamp: Stamper,
}

impl ClassifyStage {
    pub fn new(model: LoadedModel) -> Self {
        ClassifyStage { model, stamp: Stamper::default() }
    }

    pub fn model(&self) -> &LoadedModel {
        &self.model
    }

    pub fn on_window(&mut self, key: &KeyExpr, w: &ImuWindow) -> Result<Output, Refused> {
        let Topic::Imu { track } = key.topic else { return Err(Refused::WrongKey(key.to_string())) };
        // A window of another layout or length (a misconfigured features stage) is refused by
        // the card check inside predict_raw.
        let p = self.model.predict_raw(&w.data).map_err(|e| Refused::Window { key: key.to_string(), reason: format!("{e:#}") })?;
        let msg = Prediction {
            header: self.stamp.header(&key.robot, w.header.capture_ns),
            track_id: track,
            model: self.model.card.model.clone(),
            label: diverwatch_models::label_of(&p),
            probabilities: p,
            window_end_ns: w.end_ns,
        };
        Ok(Output::Prediction(KeyExpr::new(key.robot.clone(), Topic::Prediction { track }), msg))
    }
}

/// What the monitor keeps per robot.
#[derive(Default)]
struct Robot {
    divers: BTreeMap<u32, DiverMonitor>,
    /// Newest capture time seen from this robot: the monitor's clock.
    newest_ns: i64,
    led: Option<(LedColor, bool)>,
}

impl Robot {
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

/// The name an alert kind has on the wire (`stopped`, `lost`, ...).
pub fn kind_name(kind: AlertKind) -> String {
    serde_json::to_value(kind).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_else(|| format!("{kind:?}"))
}

/// The monitor stage: predictions and sightings -> one `DiverMonitor` per (robot, track) ->
/// `DiverState` on a change, `Alert`s, and the robot's `LedCommand` when its colour changes.
pub struct MonitorStage {
    cfg: MonitorConfig,
    robots: BTreeMap<String, Robot>,
    stamp: Stamper,
}

/// The monitor's settings, with the consistency check's vote interval overridden when given.
pub fn monitor_config(vote_interval_s: Option<f64>) -> Result<MonitorConfig> {
    let mut cfg = MonitorConfig::default();
    if let Some(v) = vote_interval_s {
        if !(v.is_finite() && v >= 0.0) {
            anyhow::bail!("--vote-interval-s must be a number of seconds >= 0, got {v}");
        }
        cfg.vote_interval_ns = (v * 1e9).round() as i64;
    }
    cfg.validate().context("monitor configuration")?;
    Ok(cfg)
}

/// One monitor decision with the diver it concerns, for reports (`replay`, `eval`, the demo).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub robot: String,
    pub track_id: u32,
    pub event: MonitorEvent,
}

impl MonitorStage {
    pub fn new(cfg: MonitorConfig) -> Result<Self> {
        cfg.validate().context("monitor configuration")?;
        Ok(MonitorStage { cfg, robots: BTreeMap::new(), stamp: Stamper::default() })
    }

    fn robot(&mut self, robot: &str, t_ns: i64) -> &mut Robot {
        let r = self.robots.entry(robot.to_string()).or_default();
        r.newest_ns = r.newest_ns.max(t_ns);
        r
    }

    fn diver<'a>(cfg: MonitorConfig, r: &'a mut Robot, track: u32) -> &'a mut DiverMonitor {
        r.divers.entry(track).or_insert_with(|| {
            // Validated in `new`.
            DiverMonitor::new(cfg).unwrap_or_else(|_| unreachable!("monitor configuration validated in MonitorStage::new"))
        })
    }

    pub fn on_prediction(&mut self, key: &KeyExpr, p: &Prediction, decisions: &mut Vec<Decision>) -> Result<Vec<Output>, Refused> {
        let Topic::Prediction { track } = key.topic else { return Err(Refused::WrongKey(key.to_string())) };
        let t = p.header.capture_ns;
        let cfg = self.cfg;
        let r = self.robot(&key.robot, t);
        let events = Self::diver(cfg, r, track).on_prediction(t, p.label);
        Ok(self.publish(&key.robot, track, events, decisions))
    }

    pub fn on_pose(&mut self, key: &KeyExpr, pose: &Pose3d, decisions: &mut Vec<Decision>) -> Result<Vec<Output>, Refused> {
        let Topic::Pose3d { track } = key.topic else { return Err(Refused::WrongKey(key.to_string())) };
        // A centred lifter's pose is 1.3 s older than the newest frame it was made from: the
        // diver was seen up to that frame. A delay outside 0..=MAX_POSE_DELAY_NS is refused.
        if !(0..=MAX_POSE_DELAY_NS).contains(&pose.delay_ns) {
            return Err(Refused::Delay { key: key.to_string(), delay_ns: pose.delay_ns });
        }
        let t = pose.header.capture_ns.saturating_add(pose.delay_ns);
        let cfg = self.cfg;
        let r = self.robot(&key.robot, t);
        let events = Self::diver(cfg, r, track).on_seen(t);
        Ok(self.publish(&key.robot, track, events, decisions))
    }

    /// A person acknowledged a diver's alerts (from the topside).
    pub fn on_ack(&mut self, key: &KeyExpr, ack: &AlertAck, decisions: &mut Vec<Decision>) -> Result<Vec<Output>, Refused> {
        let Topic::Ack = key.topic else { return Err(Refused::WrongKey(key.to_string())) };
        let Some(r) = self.robots.get_mut(&key.robot) else { return Ok(Vec::new()) };
        let now = r.newest_ns;
        let Some(d) = r.divers.get_mut(&ack.track_id) else { return Ok(Vec::new()) };
        let events = d.acknowledge(ack.kind, &ack.by, now);
        Ok(self.publish(&key.robot, ack.track_id, events, decisions))
    }

    /// Lets the robots' clocks act: LOST and stale-pipeline decisions, lost alerts.
    pub fn on_tick(&mut self, decisions: &mut Vec<Decision>) -> Vec<Output> {
        let mut out = Vec::new();
        let robots: Vec<String> = self.robots.keys().cloned().collect();
        for robot in robots {
            let Some(r) = self.robots.get_mut(&robot) else { continue };
            let now = r.newest_ns;
            let per_diver: Vec<(u32, Vec<MonitorEvent>)> = r.divers.iter_mut().map(|(&t, d)| (t, d.on_tick(now))).collect();
            for (track, events) in per_diver {
                if !events.is_empty() {
                    out.extend(self.publish(&robot, track, events, decisions));
                }
            }
        }
        out
    }

    /// The pipeline upstream went down (`Some(reason)`) or came back (`None`): every diver in
    /// view turns STALE meanwhile (see `DiverMonitor::on_pipeline`).
    pub fn on_pipeline(&mut self, down: Option<&str>, decisions: &mut Vec<Decision>) -> Vec<Output> {
        let mut out = Vec::new();
        let robots: Vec<String> = self.robots.keys().cloned().collect();
        for robot in robots {
            let Some(r) = self.robots.get_mut(&robot) else { continue };
            let now = r.newest_ns;
            let per_diver: Vec<(u32, Vec<MonitorEvent>)> = r.divers.iter_mut().map(|(&t, d)| (t, d.on_pipeline(down, now))).collect();
            for (track, events) in per_diver {
                if !events.is_empty() {
                    out.extend(self.publish(&robot, track, events, decisions));
                }
            }
        }
        out
    }

    /// Every diver's state and every robot's LED, for late joiners (a dashboard).
    pub fn snapshot(&mut self) -> Vec<Output> {
        let mut out = Vec::new();
        for (robot, r) in &self.robots {
            for (&track, d) in &r.divers {
                out.push(Output::State(KeyExpr::new(robot.clone(), Topic::State { track }), state_msg(&mut self.stamp, robot, r.newest_ns, track, d)));
            }
            let (color, blink) = r.led();
            out.push(Output::Led(KeyExpr::new(robot.clone(), Topic::Led), LedCommand { header: self.stamp.header(robot, r.newest_ns), color, blink }));
        }
        out
    }

    /// What one diver's events mean: alerts, its state on a change, and the LED if the robot's
    /// colour changed.
    fn publish(&mut self, robot: &str, track: u32, events: Vec<MonitorEvent>, decisions: &mut Vec<Decision>) -> Vec<Output> {
        let mut out = Vec::new();
        let Some(r) = self.robots.get_mut(robot) else { return out };
        let now = r.newest_ns;
        let mut changed = false;
        for ev in events {
            decisions.push(Decision { robot: robot.to_string(), track_id: track, event: ev.clone() });
            let stamp = &mut self.stamp;
            let mut alert = |kind: AlertKind, status: AlertStatus, raised_ns: i64, at_ns: i64, reason: String, by: Option<String>| Alert {
                header: stamp.header(robot, at_ns),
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
            out.push(Output::Alert(KeyExpr::new(robot, Topic::Alert), msg));
        }
        if changed && let Some(d) = r.divers.get(&track) {
            out.push(Output::State(KeyExpr::new(robot, Topic::State { track }), state_msg(&mut self.stamp, robot, now, track, d)));
        }
        let led = r.led();
        if r.led != Some(led) {
            r.led = Some(led);
            out.push(Output::Led(KeyExpr::new(robot, Topic::Led), LedCommand { header: self.stamp.header(robot, now), color: led.0, blink: led.1 }));
        }
        out
    }
}

fn state_msg(stamp: &mut Stamper, robot: &str, now_ns: i64, track: u32, d: &DiverMonitor) -> DiverState {
    DiverState {
        header: stamp.header(robot, now_ns),
        track_id: track,
        state: d.state(),
        since_ns: d.since_ns(),
        reason: d.reason().to_string(),
        recent_predictions: d.recent_predictions(),
        alert_latched: !d.latched_alerts().is_empty(),
    }
}

/// Time each downstream stage spent, summed since the last [`Chain::take_spent`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub features: std::time::Duration,
    pub classify: std::time::Duration,
    pub monitor: std::time::Duration,
}

/// The three downstream stages in one process, fed in recorded order: what `replay`, `eval`,
/// `analyse` and the demo's report run.
pub struct Chain {
    pub features: FeaturesStage,
    pub classify: ClassifyStage,
    pub monitor: MonitorStage,
    /// Inputs refused by a stage (malformed poses, windows the model refuses).
    pub refused: u64,
    spent: StageTimes,
}

impl Chain {
    pub fn new(model: LoadedModel, monitor: MonitorConfig) -> Result<Self> {
        let features = FeaturesStage::new(model.card.layout, model.card.n)?;
        Ok(Chain { features, classify: ClassifyStage::new(model), monitor: MonitorStage::new(monitor)?, refused: 0, spent: StageTimes::default() })
    }

    /// What each stage cost since the last call.
    pub fn take_spent(&mut self) -> StageTimes {
        std::mem::take(&mut self.spent)
    }

    /// One pose through features -> classify -> monitor, then a monitor tick; every message
    /// the stages publish, in order.
    pub fn on_pose(&mut self, key: &KeyExpr, pose: &Pose3d, decisions: &mut Vec<Decision>) -> Vec<Output> {
        use std::time::Instant;
        let mut out = Vec::new();
        let t = Instant::now();
        match self.monitor.on_pose(key, pose, decisions) {
            Ok(o) => out.extend(o),
            Err(_) => self.refused += 1,
        }
        self.spent.monitor += t.elapsed();
        let t = Instant::now();
        let windows = match self.features.on_pose(key, pose) {
            Ok(w) => w,
            Err(_) => {
                self.refused += 1;
                Vec::new()
            }
        };
        self.spent.features += t.elapsed();
        for w in windows {
            let t = Instant::now();
            let prediction = match &w {
                Output::Imu(k, msg) => self.classify.on_window(k, msg),
                _ => continue,
            };
            self.spent.classify += t.elapsed();
            out.push(w);
            let p = match prediction {
                Ok(p) => p,
                Err(_) => {
                    self.refused += 1;
                    continue;
                }
            };
            let t = Instant::now();
            let decided = match &p {
                Output::Prediction(k, msg) => self.monitor.on_prediction(k, msg, decisions),
                _ => continue,
            };
            self.spent.monitor += t.elapsed();
            out.push(p);
            match decided {
                Ok(o) => out.extend(o),
                Err(_) => self.refused += 1,
            }
        }
        let t = Instant::now();
        out.extend(self.monitor.on_tick(decisions));
        self.spent.monitor += t.elapsed();
        out
    }

    /// Time passes on `robot` (a camera frame in which nobody may be seen).
    pub fn on_frame(&mut self, robot: &str, capture_ns: i64, decisions: &mut Vec<Decision>) -> Vec<Output> {
        let t = std::time::Instant::now();
        self.monitor.robot(robot, capture_ns);
        let out = self.monitor.on_tick(decisions);
        self.spent.monitor += t.elapsed();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::{DiverStateKind, PoseFrame, PoseSource};

    fn pose(capture_ns: i64, delay_ns: i64) -> Pose3d {
        Pose3d {
            header: Header { robot: "r".into(), seq: 0, capture_ns },
            track_id: 1,
            source: PoseSource::Lifted,
            frame: PoseFrame::Camera,
            joints: vec![[0.0, 0.0, 2.0]; 12],
            confidence: vec![0.9; 12],
            delay_ns,
        }
    }

    /// Frames every 0.1 s for 5 s; the diver's poses come `lag` behind the frames, claiming
    /// `delay`. Whether the monitor ever turned the diver LOST.
    fn lost_with(lag_ns: i64, delay_ns: i64) -> bool {
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
        let key = KeyExpr::new("r", Topic::Pose3d { track: 1 });
        let mut decisions = Vec::new();
        for k in 0..50i64 {
            let t = k * 100_000_000;
            m.robot("r", t);
            m.on_tick(&mut decisions);
            if t >= lag_ns {
                m.on_pose(&key, &pose(t - lag_ns, delay_ns), &mut decisions).unwrap();
            }
        }
        decisions.iter().any(|d| matches!(d.event, MonitorEvent::StateChanged { to: DiverStateKind::Lost, .. }))
    }

    #[test]
    fn a_centred_lifters_delay_is_not_taken_for_a_diver_leaving_view() {
        // The centred lifter's poses are 1.3 s behind the frames: told so, the monitor keeps
        // the diver in view; not told, it turns them LOST (lost after 1 s) at every frame.
        assert!(!lost_with(1_300_000_000, 1_300_000_000));
        assert!(lost_with(1_300_000_000, 0));
        assert!(!lost_with(0, 0));
    }

    #[test]
    fn a_pose_claiming_a_negative_or_huge_delay_is_refused() {
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
        let key = KeyExpr::new("r", Topic::Pose3d { track: 1 });
        let mut decisions = Vec::new();
        for bad in [-1, MAX_POSE_DELAY_NS + 1] {
            let err = m.on_pose(&key, &pose(0, bad), &mut decisions).unwrap_err();
            assert!(err.to_string().contains("delay"), "{err}");
        }
        assert!(m.on_pose(&key, &pose(0, MAX_POSE_DELAY_NS), &mut decisions).is_ok());
    }
}
