//! The monitor stage: predictions and sightings -> one `DiverMonitor` per (robot, track) ->
//! `DiverState` on a change, `Alert`s, and the robot's `LedCommand` when its colour changes.
//! What decides a diver's alarm is `diverwatch_core::monitor`; this stage keeps one per diver
//! and says what their events mean on the wire.

use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_core::limits::{TrackLimits, TrackSet};
use diverwatch_core::monitor::{DiverMonitor, MonitorConfig, MonitorEvent};
use diverwatch_core::stream_clock::{ClockEvent, MAX_AHEAD_NS, MAX_BEHIND_NS, RESYNC_AFTER, StreamClock, StreamClockConfig, StreamClockStats};
use diverwatch_proto::{
    Alert, AlertAck, AlertKind, AlertStatus, DiverState, DiverStateKind, KeyExpr, LedColor, LedCommand, Pose3d, Prediction, Topic, TrackedPose2d,
};
use std::collections::BTreeMap;

/// The longest `Pose3d::delay_ns` the monitor accepts (10 s: far above any lifter's).
pub const MAX_POSE_DELAY_NS: i64 = 10_000_000_000;

/// The confidence every joint of a 2D pose must have for the pose to count as a sighting
/// ([`MonitorStage::on_tracked`]): the whole body in the image. Chosen on the simulated tuning
/// dives (camera path, evidence rule, 160 dives): LOST alerts for swimmers 211 without 2D
/// sightings, 61 / 108 / 141 with a floor of 0 / 0.1 / 0.2, but the first alert of any kind for
/// stopped divers (a limp diver drifting half out of view is LOST sooner than judged) p95
/// 16.8 s without, 24.5 / 21.9 / 16.8 s with: 0.2 kept it there (on the report dives it cost
/// 0.3-0.8 s of it). The simulated detector scores a joint off the image at most 0.15.
pub const TRACKED_MIN_CONFIDENCE: f32 = 0.2;

/// How long past its lost alert's time a LOST diver with nothing latched is kept
/// ([`MonitorStage`] forgets it then).
pub const FORGET_LOST_AFTER_NS: i64 = 60_000_000_000;

/// What the monitor reads.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorInput {
    Prediction(Prediction),
    /// A 3D pose: the diver was seen.
    Seen(Pose3d),
    /// A 2D pose on the camera path: a diver already watched is still in view (see
    /// [`MonitorStage::on_tracked`]).
    Tracked(TrackedPose2d),
    Ack(AlertAck),
}

/// The robot clock's guard: room behind for predictions, which are as old as their window
/// (up to MAX_POSE_DELAY_NS behind the sightings).
pub(crate) const ROBOT_CLOCK: StreamClockConfig =
    StreamClockConfig { max_ahead_ns: MAX_AHEAD_NS, max_behind_ns: MAX_BEHIND_NS + MAX_POSE_DELAY_NS, resync_after: RESYNC_AFTER };

/// What the monitor keeps per robot.
struct Robot {
    divers: BTreeMap<u32, DiverMonitor>,
    /// The robot's capture times judged against its history (issue 14): one far-future stamp
    /// no longer becomes the monitor's clock.
    clock: StreamClock<()>,
    /// Newest capture time seen from this robot: the monitor's clock.
    newest_ns: i64,
    led: Option<(LedColor, bool)>,
    /// Why the robot's pipeline is down, while it is: a diver who first appears meanwhile is
    /// told at once.
    pipeline_down: Option<String>,
}

impl Default for Robot {
    fn default() -> Self {
        Robot { divers: BTreeMap::new(), clock: StreamClock::new(ROBOT_CLOCK).unwrap_or_default(), newest_ns: 0, led: None, pipeline_down: None }
    }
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
        self.divers.values().map(|d| d.led()).fold((LedColor::Off, false), |(c, b), (c2, b2)| (if rank(c2) > rank(c) { c2 } else { c }, b || b2))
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
    /// Which robots and divers may have state (issue 14: 20 000 invented track keys made the
    /// idle monitor republish 20 000 states every second).
    tracks: TrackSet,
    stamp: Stamper,
    /// What was decided since the last [`MonitorStage::clear_decisions`], for reports.
    decisions: Vec<Decision>,
}

/// One monitor decision with the diver it concerns, for reports (`replay`, `eval`, the demo).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub robot: String,
    pub track_id: u32,
    pub event: MonitorEvent,
}

impl MonitorStage {
    pub fn new(cfg: MonitorConfig) -> Result<Self, StageError> {
        cfg.validate().map_err(|e| StageError::Config(format!("monitor configuration: {e}")))?;
        Ok(MonitorStage { cfg, robots: BTreeMap::new(), tracks: TrackSet::new(TrackLimits::default()), stamp: Stamper::default(), decisions: Vec::new() })
    }

    /// The stage with other bounds on robots and divers than [`TrackLimits::default`].
    pub fn with_limits(mut self, limits: TrackLimits) -> Self {
        self.tracks = TrackSet::new(limits);
        self
    }

    /// Divers the stage keeps a state machine for, over every robot.
    pub fn tracks_held(&self) -> usize {
        self.robots.values().map(|r| r.divers.len()).sum()
    }

    /// Robots the stage keeps a clock for.
    pub fn robots_held(&self) -> usize {
        self.robots.len()
    }

    /// Inputs refused because their robot or diver was beyond the limits.
    pub fn refused(&self) -> u64 {
        self.tracks.refused()
    }

    /// Refuses a diver beyond the limits before anything of it is kept.
    fn admit(&mut self, key: &KeyExpr, track: u32) -> Result<(), StageError> {
        self.tracks.admit(&key.robot, track).map_err(|why| StageError::limit("monitor", key, why, &self.tracks))
    }

    /// Every decision since the last [`MonitorStage::clear_decisions`], in order. The stage
    /// keeps them until told: a shell that does not report them clears them after each input.
    pub fn decisions(&self) -> &[Decision] {
        &self.decisions
    }

    pub fn clear_decisions(&mut self) {
        self.decisions.clear();
    }

    fn robot(&mut self, robot: &str, t_ns: i64) -> &mut Robot {
        let r = self.robots.entry(robot.to_string()).or_default();
        for ev in r.clock.push(t_ns, ()) {
            match ev {
                ClockEvent::Use { t_ns, .. } => r.newest_ns = r.newest_ns.max(t_ns),
                // A jump confirmed by RESYNC_AFTER stamps: follow it, backwards too (a Use
                // always follows).
                ClockEvent::Resync { .. } => r.newest_ns = i64::MIN,
                ClockEvent::Dropped(_) => {} // counted in r.clock.stats()
            }
        }
        r
    }

    /// The newest capture time of `robot` the monitor accepted (its clock), if it was seen.
    pub fn robot_clock(&self, robot: &str) -> Option<i64> {
        self.robots.get(robot).map(|r| r.newest_ns)
    }

    /// Capture times dropped as far from their stream, and clock jumps followed, over every
    /// robot and diver.
    pub fn clock_stats(&self) -> StreamClockStats {
        self.robots.values().fold(StreamClockStats::default(), |acc, r| r.divers.values().fold(acc + r.clock.stats(), |a, d| a + d.clock_stats()))
    }

    fn diver(cfg: MonitorConfig, r: &mut Robot, track: u32) -> &mut DiverMonitor {
        let (down, now) = (&r.pipeline_down, r.newest_ns);
        r.divers.entry(track).or_insert_with(|| {
            // Validated in `new`.
            let mut d = DiverMonitor::new(cfg).unwrap_or_else(|_| unreachable!("monitor configuration validated in MonitorStage::new"));
            // A diver never seen decides nothing on it: its first sighting turns it STALE.
            let _ = d.on_pipeline(down.as_deref(), now);
            d
        })
    }

    /// A prediction for a diver: a vote in its consistency check.
    pub fn on_prediction(&mut self, key: &KeyExpr, p: &Prediction, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Prediction { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        self.admit(key, track)?;
        let t = p.header.capture_ns;
        let cfg = self.cfg;
        let r = self.robot(&key.robot, t);
        // The evidence rule reads p(not swimming); the paper's rule only the label.
        let events = Self::diver(cfg, r, track).on_prediction_p(t, p.label, p.probabilities[0]);
        self.publish(&key.robot, track, events, out);
        Ok(())
    }

    /// A 3D pose of a diver: the diver was seen.
    pub fn on_pose(&mut self, key: &KeyExpr, pose: &Pose3d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Pose3d { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        // A centred lifter's pose is 1.3 s older than the newest frame it was made from: the
        // diver was seen up to that frame. A delay outside 0..=MAX_POSE_DELAY_NS is refused.
        if !(0..=MAX_POSE_DELAY_NS).contains(&pose.delay_ns) {
            return Err(StageError::Delay { key: key.to_string(), delay_ns: pose.delay_ns });
        }
        self.admit(key, track)?;
        let t = pose.header.capture_ns.saturating_add(pose.delay_ns);
        let cfg = self.cfg;
        let r = self.robot(&key.robot, t);
        let events = Self::diver(cfg, r, track).on_seen(t);
        self.publish(&key.robot, track, events, out);
        Ok(())
    }

    /// A 2D pose of a diver: a diver the monitor already watches (one it has had a 3D pose of)
    /// was seen, if every joint is at least [`TRACKED_MIN_CONFIDENCE`] sure. After a gap the
    /// lift stage gives no 3D pose until it holds a whole clip again (27 frames, 2.7 s), so a
    /// swimmer back in view looked unseen that much longer: on the simulated report dives that
    /// made a third of the camera path's LOST alerts for swimmers (README, "LOST alerts for
    /// swimmers"). A track never
    /// lifted creates nothing: a detection that lives a few frames (a fish, a reflection) is not
    /// a diver to lose.
    pub fn on_tracked(&mut self, key: &KeyExpr, pose: &TrackedPose2d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Pose2d { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        let joints = crate::stage::canonical(pose).map_err(|reason| StageError::MalformedPose2d { track, reason })?;
        if !self.robots.get(&key.robot).is_some_and(|r| r.divers.contains_key(&track)) || !joints.iter().all(|k| k.confidence >= TRACKED_MIN_CONFIDENCE) {
            return Ok(());
        }
        let t = pose.header.capture_ns;
        let cfg = self.cfg;
        let r = self.robot(&key.robot, t);
        let events = Self::diver(cfg, r, track).on_seen(t);
        self.publish(&key.robot, track, events, out);
        Ok(())
    }

    /// A person acknowledged a diver's alerts (from the topside). Checks of who may
    /// acknowledge belong before the diver is looked up, refusing with a [`StageError`].
    pub fn on_ack(&mut self, key: &KeyExpr, ack: &AlertAck, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Ack = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        let Some(r) = self.robots.get_mut(&key.robot) else { return Ok(()) };
        let now = r.newest_ns;
        let Some(d) = r.divers.get_mut(&ack.track_id) else { return Ok(()) };
        let events = d.acknowledge(ack.kind, &ack.by, now);
        self.publish(&key.robot, ack.track_id, events, out);
        Ok(())
    }

    /// Time passes on `robot` (a camera frame in which nobody may be seen): its clock moves
    /// to `capture_ns`, then the stage ticks. A robot beyond the limits gets no clock (it is
    /// counted in [`MonitorStage::refused`]; only the offline chain calls this).
    pub fn on_frame(&mut self, robot: &str, capture_ns: i64, out: &mut Vec<Output>) {
        if self.tracks.admit_robot(robot).is_ok() {
            self.robot(robot, capture_ns);
        }
        self.tick(out);
    }

    /// Lets the robots' clocks act: LOST and stale-pipeline decisions, lost alerts, and the
    /// divers long gone forgotten.
    fn tick(&mut self, out: &mut Vec<Output>) {
        let robots: Vec<String> = self.robots.keys().cloned().collect();
        for robot in robots {
            let Some(r) = self.robots.get_mut(&robot) else { continue };
            let now = r.newest_ns;
            let per_diver: Vec<(u32, Vec<MonitorEvent>)> = r.divers.iter_mut().map(|(&t, d)| (t, d.on_tick(now))).collect();
            for (track, events) in per_diver {
                if !events.is_empty() {
                    self.publish(&robot, track, events, out);
                }
            }
            self.forget_gone(&robot, out);
        }
    }

    /// Forgets `robot`'s divers LOST for [`FORGET_LOST_AFTER_NS`] past the time their lost alert
    /// was due, with no alert latched (the supervisor acknowledged it, or none was raised): their
    /// state machines go and their places under the limits are free (issue 14: a tracker that
    /// hands out new identities over a long dive filled the places, and the next real diver was
    /// refused). A diver with an alert nobody acknowledged is never forgotten. The dashboard keeps
    /// the last state it was sent (LOST); a diver seen again under the same identity starts
    /// afresh, as on first sight.
    fn forget_gone(&mut self, robot: &str, out: &mut Vec<Output>) {
        let Some(r) = self.robots.get_mut(robot) else { return };
        let now = r.newest_ns;
        let after = self.cfg.lost_alert_after_ns.saturating_add(FORGET_LOST_AFTER_NS);
        let gone: Vec<u32> = r
            .divers
            .iter()
            .filter(|(_, d)| d.state() == DiverStateKind::Lost && d.latched_alerts().is_empty() && now.saturating_sub(d.since_ns()) >= after)
            .map(|(&t, _)| t)
            .collect();
        if gone.is_empty() {
            return;
        }
        for track in gone {
            r.divers.remove(&track);
            self.tracks.release(robot, track);
        }
        let led = r.led();
        if r.led != Some(led) {
            r.led = Some(led);
            out.push(Output::Led(KeyExpr::new(robot, Topic::Led), LedCommand { header: self.stamp.header(robot, now), color: led.0, blink: led.1 }));
        }
    }

    /// The pipeline upstream went down (`Some(reason)`) or came back (`None`): every diver in
    /// view turns STALE meanwhile (see `DiverMonitor::on_pipeline`).
    pub fn on_pipeline(&mut self, down: Option<&str>, out: &mut Vec<Output>) {
        let robots: Vec<String> = self.robots.keys().cloned().collect();
        for robot in robots {
            self.on_robot_pipeline(&robot, down, out);
        }
    }

    /// The pipeline of one robot went down (`Some(reason)`) or came back (`None`): only that
    /// robot's divers in view turn STALE (issue 14: heartbeats are judged per robot).
    pub fn on_robot_pipeline(&mut self, robot: &str, down: Option<&str>, out: &mut Vec<Output>) {
        let Some(r) = self.robots.get_mut(robot) else { return };
        r.pipeline_down = down.map(str::to_string);
        let now = r.newest_ns;
        let per_diver: Vec<(u32, Vec<MonitorEvent>)> = r.divers.iter_mut().map(|(&t, d)| (t, d.on_pipeline(down, now))).collect();
        for (track, events) in per_diver {
            if !events.is_empty() {
                self.publish(robot, track, events, out);
            }
        }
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
    fn publish(&mut self, robot: &str, track: u32, events: Vec<MonitorEvent>, out: &mut Vec<Output>) {
        let Some(r) = self.robots.get_mut(robot) else { return };
        let now = r.newest_ns;
        let mut changed = false;
        // The diver's evidence after its events (the evidence rule's meter is not emptied by
        // its own decision, so a raised alert carries what crossed the threshold).
        let diver = r.divers.get(&track);
        for ev in events {
            self.decisions.push(Decision { robot: robot.to_string(), track_id: track, event: ev.clone() });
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
                evidence: diver.map(|d| d.evidence_report(at_ns)),
            };
            let msg = match ev {
                MonitorEvent::StateChanged { .. } => {
                    changed = true;
                    continue;
                }
                MonitorEvent::AlertRaised { kind, at_ns, reason } => alert(kind, AlertStatus::Raised, at_ns, at_ns, reason, None),
                MonitorEvent::AlertResolved { kind, raised_ns, at_ns, reason } => alert(kind, AlertStatus::Resolved, raised_ns, at_ns, reason, None),
                MonitorEvent::AlertAcknowledged { kind, raised_ns, at_ns, by } => {
                    alert(kind, AlertStatus::Acknowledged, raised_ns, at_ns, String::new(), Some(by))
                }
            };
            changed = true;
            out.push(Output::Alert(KeyExpr::new(robot, Topic::Alert), msg));
        }
        if changed && let Some(d) = diver {
            out.push(Output::State(KeyExpr::new(robot, Topic::State { track }), state_msg(&mut self.stamp, robot, now, track, d)));
        }
        let led = r.led();
        if r.led != Some(led) {
            r.led = Some(led);
            out.push(Output::Led(KeyExpr::new(robot, Topic::Led), LedCommand { header: self.stamp.header(robot, now), color: led.0, blink: led.1 }));
        }
    }
}

impl Stage for MonitorStage {
    type Input = MonitorInput;

    fn name(&self) -> &'static str {
        "monitor"
    }

    fn on_input(&mut self, key: &KeyExpr, input: &MonitorInput, out: &mut Vec<Output>) -> Result<(), StageError> {
        match input {
            MonitorInput::Prediction(p) => self.on_prediction(key, p, out),
            MonitorInput::Seen(pose) => self.on_pose(key, pose, out),
            MonitorInput::Tracked(pose) => self.on_tracked(key, pose, out),
            MonitorInput::Ack(ack) => self.on_ack(key, ack, out),
        }
    }

    fn on_tick(&mut self, out: &mut Vec<Output>) {
        self.tick(out);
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
        evidence: Some(d.evidence_report(now_ns)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_core::evidence::EvidenceConfig;
    use diverwatch_core::monitor::DecisionRule;
    use diverwatch_proto::{DiverStateKind, EvidenceRule, Header, Keypoint2d, PoseFrame, PoseSource};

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
        let mut out = Vec::new();
        for k in 0..50i64 {
            let t = k * 100_000_000;
            m.on_frame("r", t, &mut out);
            if t >= lag_ns {
                m.on_pose(&key, &pose(t - lag_ns, delay_ns), &mut out).unwrap();
            }
        }
        m.decisions().iter().any(|d| matches!(d.event, MonitorEvent::StateChanged { to: DiverStateKind::Lost, .. }))
    }

    #[test]
    fn a_diver_long_lost_is_forgotten_once_nothing_is_latched_and_frees_its_place() {
        let limits = TrackLimits { robots: 1, tracks_per_robot: 2, tracks: 2 };
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap().with_limits(limits);
        let mut out = Vec::new();
        let see = |m: &mut MonitorStage, track: u32, t: i64, out: &mut Vec<Output>| {
            m.on_pose(&KeyExpr::new("r", Topic::Pose3d { track }), &Pose3d { track_id: track, ..pose(t, 0) }, out)
        };
        // Divers 0 and 1 in view for 1 s, then gone: LOST at 2 s, a lost alert each at 11 s.
        for k in 0..10i64 {
            see(&mut m, 0, k * 100_000_000, &mut out).unwrap();
            see(&mut m, 1, k * 100_000_000, &mut out).unwrap();
        }
        for k in 10..2000i64 {
            m.on_frame("r", k * 100_000_000, &mut out);
        }
        // 200 s later both alerts are latched: both divers are kept, a third is refused.
        assert_eq!(m.tracks_held(), 2);
        assert!(see(&mut m, 2, 200_000_000_000, &mut out).is_err());
        // The supervisor acknowledges diver 0: nothing latched, LOST long enough, forgotten at
        // the next tick; diver 1, unacknowledged, stays.
        let ack =
            AlertAck { header: Header { robot: "r".into(), seq: 0, capture_ns: 200_000_000_000 }, track_id: 0, kind: None, by: "sup".into(), signature: None };
        m.on_ack(&KeyExpr::new("r", Topic::Ack), &ack, &mut out).unwrap();
        m.on_frame("r", 200_100_000_000, &mut out);
        assert_eq!(m.tracks_held(), 1);
        assert!(see(&mut m, 2, 200_200_000_000, &mut out).is_ok(), "the freed place takes a new diver");
        assert_eq!(m.tracks_held(), 2);
        assert!(m.robots.get("r").is_some_and(|r| r.divers.contains_key(&1) && !r.divers.contains_key(&0)));
    }

    #[test]
    fn a_lost_diver_is_kept_until_well_after_its_lost_alert_was_due() {
        // With no alert latched (the ack came before the lost alert was due), the diver is
        // still kept for FORGET_LOST_AFTER_NS past that time.
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
        let mut out = Vec::new();
        let key = KeyExpr::new("r", Topic::Pose3d { track: 1 });
        for k in 0..10i64 {
            m.on_pose(&key, &pose(k * 100_000_000, 0), &mut out).unwrap();
        }
        // Last seen at 0.9 s, LOST at 2.0 s (unseen for more than 1 s); forgotten when LOST for
        // the lost alert's 10 s and FORGET_LOST_AFTER_NS more: at 72.0 s.
        let mut forgotten_at = None;
        for k in 10..1000i64 {
            m.on_frame("r", k * 100_000_000, &mut out);
            if let Some(r) = m.robots.get("r")
                && r.divers.get(&1).is_some_and(|d| !d.latched_alerts().is_empty())
            {
                let ack = AlertAck {
                    header: Header { robot: "r".into(), seq: 0, capture_ns: k * 100_000_000 },
                    track_id: 1,
                    kind: None,
                    by: "sup".into(),
                    signature: None,
                };
                m.on_ack(&KeyExpr::new("r", Topic::Ack), &ack, &mut out).unwrap();
            }
            if forgotten_at.is_none() && m.tracks_held() == 0 {
                forgotten_at = Some(k);
            }
        }
        let at = forgotten_at.expect("the diver was never forgotten") as f64 / 10.0;
        assert!((71.95..72.15).contains(&at), "forgotten at {at} s");
    }

    fn tracked(track: u32, capture_ns: i64) -> TrackedPose2d {
        TrackedPose2d {
            header: Header { robot: "r".into(), seq: 0, capture_ns },
            camera: "cam0".into(),
            track_id: track,
            layout: "canonical12".into(),
            bbox: [0.0, 0.0, 10.0, 10.0],
            score: 0.9,
            keypoints: vec![Keypoint2d { x: 5.0, y: 5.0, confidence: 0.9 }; 12],
        }
    }

    fn went_lost(m: &MonitorStage, track: u32) -> bool {
        m.decisions().iter().any(|d| d.track_id == track && matches!(d.event, MonitorEvent::StateChanged { to: DiverStateKind::Lost, .. }))
    }

    #[test]
    fn a_watched_diver_tracked_in_2d_stays_in_view_and_an_unlifted_track_is_not_watched() {
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
        let mut out = Vec::new();
        let (seen3d, seen2d) = (KeyExpr::new("r", Topic::Pose3d { track: 1 }), |track| KeyExpr::new("r", Topic::Pose2d { track }));
        // Diver 1 lifted for 1 s, then only tracked in 2D for 5 s (the lift buffer refilling):
        // never LOST. Track 7 only ever in 2D: nothing is kept for it.
        for k in 0..60i64 {
            let t = k * 100_000_000;
            m.on_frame("r", t, &mut out);
            if k < 10 {
                m.on_pose(&seen3d, &pose(t, 0), &mut out).unwrap();
            }
            m.on_tracked(&seen2d(1), &tracked(1, t), &mut out).unwrap();
            m.on_input(&seen2d(7), &MonitorInput::Tracked(tracked(7, t)), &mut out).unwrap();
        }
        assert!(!went_lost(&m, 1), "tracked in 2D, diver 1 was in view");
        assert_eq!(m.tracks_held(), 1, "the 2D-only track is not watched");
        // The 2D track ends too: LOST 1 s later, as from the last 3D pose.
        for k in 60..90i64 {
            m.on_frame("r", k * 100_000_000, &mut out);
        }
        let lost_at = m.decisions().iter().find_map(|d| match d.event {
            MonitorEvent::StateChanged { to: DiverStateKind::Lost, at_ns, .. } if d.track_id == 1 => Some(at_ns),
            _ => None,
        });
        assert_eq!(lost_at, Some(7_000_000_000), "last seen at 5.9 s, lost after more than 1 s unseen");
        assert!(!went_lost(&m, 7) && m.tracks_held() == 1);
        // A 2D pose on a key that is not a 2D track, or in a layout nobody knows, is refused.
        assert!(matches!(m.on_tracked(&seen3d, &tracked(1, 9_000_000_000), &mut out), Err(StageError::WrongKey(_))));
        let unknown = TrackedPose2d { layout: "no-such-layout".into(), ..tracked(1, 9_000_000_000) };
        assert!(matches!(m.on_tracked(&seen2d(1), &unknown, &mut out), Err(StageError::MalformedPose2d { track: 1, .. })));
    }

    #[test]
    fn a_2d_pose_with_a_joint_under_the_floor_is_no_sighting() {
        // Lifted for 1 s, then tracked in 2D with one joint barely sure (off the image): LOST
        // after 1 s, as with no 2D pose at all; the same poses sure enough keep the diver in view.
        for (confidence, lost) in [(TRACKED_MIN_CONFIDENCE - 0.01, true), (TRACKED_MIN_CONFIDENCE, false)] {
            let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
            let mut out = Vec::new();
            for k in 0..40i64 {
                let t = k * 100_000_000;
                m.on_frame("r", t, &mut out);
                if k < 10 {
                    m.on_pose(&KeyExpr::new("r", Topic::Pose3d { track: 1 }), &pose(t, 0), &mut out).unwrap();
                }
                let mut p = tracked(1, t);
                p.keypoints[11].confidence = confidence;
                m.on_tracked(&KeyExpr::new("r", Topic::Pose2d { track: 1 }), &p, &mut out).unwrap();
            }
            assert_eq!(went_lost(&m, 1), lost, "a joint {confidence} sure");
        }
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
        let mut out = Vec::new();
        for bad in [-1, MAX_POSE_DELAY_NS + 1] {
            let err = m.on_pose(&key, &pose(0, bad), &mut out).unwrap_err();
            assert!(err.to_string().contains("delay"), "{err}");
        }
        assert!(m.on_pose(&key, &pose(0, MAX_POSE_DELAY_NS), &mut out).is_ok());
    }

    fn prediction(capture_ns: i64, p_not: f32) -> Prediction {
        Prediction {
            header: Header { robot: "r".into(), seq: 0, capture_ns },
            track_id: 1,
            model: "test".into(),
            label: u8::from(p_not < 0.5),
            probabilities: [p_not, 1.0 - p_not],
            window_end_ns: capture_ns,
        }
    }

    /// 10 s swimming, then still: every state and alert the stage emits carries the evidence;
    /// the raised alert's statistic has reached its threshold, and the snapshots during the
    /// stop show the seconds since moving growing.
    fn every_message_carries_the_evidence(cfg: MonitorConfig, rule: EvidenceRule) {
        let mut m = MonitorStage::new(cfg).unwrap();
        let key = KeyExpr::new("r", Topic::Prediction { track: 1 });
        let mut out = Vec::new();
        let mut still = Vec::new();
        for k in 0..300i64 {
            let t = k * 100_000_000;
            m.on_prediction(&key, &prediction(t, if k < 100 { 0.1 } else { 0.9 }), &mut out).unwrap();
            if k >= 100 && k % 10 == 0 {
                for o in m.snapshot() {
                    if let Output::State(_, s) = o {
                        still.push(s.evidence.expect("a snapshot state carries the evidence"));
                    }
                }
            }
        }
        let (mut states, mut raised) = (0, Vec::new());
        for o in &out {
            match o {
                Output::State(_, s) => {
                    states += 1;
                    assert_eq!(s.evidence.as_ref().map(|e| e.rule), Some(rule), "{s:?}");
                }
                Output::Alert(_, a) => {
                    let e = a.evidence.as_ref().unwrap_or_else(|| panic!("an alert without evidence: {a:?}"));
                    if a.status == AlertStatus::Raised {
                        raised.push((a.kind, e.clone()));
                    }
                }
                _ => {}
            }
        }
        assert!(states >= 2, "swimming, then not swimming");
        assert!(matches!(&raised[..], [(AlertKind::Stopped, _)]), "{raised:?}");
        let e = &raised[0].1;
        assert!(e.statistic >= e.threshold && e.seconds_since_moving.is_some_and(|s| s > 0.0), "{e:?}");
        assert_eq!(still.len(), 20);
        for w in still.windows(2) {
            let (a, b) = (w[0].seconds_since_moving.unwrap(), w[1].seconds_since_moving.unwrap());
            assert!((b - a - 1.0).abs() < 1e-6, "1 s of stop between snapshots: {a} -> {b}");
            assert!(w[1].statistic >= w[0].statistic, "{w:?}");
        }
        assert!(still[19].statistic >= still[19].threshold, "{:?}", still[19]);
    }

    #[test]
    fn states_and_alerts_carry_the_evidence_under_both_rules() {
        every_message_carries_the_evidence(MonitorConfig::default(), EvidenceRule::Paper);
        let rule = DecisionRule::Evidence(EvidenceConfig::default());
        every_message_carries_the_evidence(MonitorConfig { rule, ..Default::default() }, EvidenceRule::Evidence);
    }

    #[test]
    fn divers_and_robots_beyond_the_limits_are_refused_and_the_snapshot_stays_bounded() {
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap().with_limits(TrackLimits { robots: 2, tracks_per_robot: 10, tracks: 100 });
        let mut out = Vec::new();
        for track in 0..20_000 {
            let key = KeyExpr::new("r", Topic::Pose3d { track });
            let r = m.on_pose(&key, &Pose3d { track_id: track, ..pose(0, 0) }, &mut out);
            assert_eq!(r.is_ok(), track < 10, "diver {track}: {r:?}");
        }
        let key = KeyExpr::new("r", Topic::Prediction { track: 10_000 });
        let err = m.on_prediction(&key, &prediction(0, 0.9), &mut out).unwrap_err();
        assert!(err.to_string().contains("diver 10000 of robot `r` refused"), "{err}");
        m.on_frame("second", 0, &mut out);
        m.on_frame("third", 0, &mut out);
        let key = KeyExpr::new("third", Topic::Pose3d { track: 0 });
        assert!(m.on_pose(&key, &pose(0, 0), &mut out).is_err());
        assert_eq!((m.tracks_held(), m.robots_held(), m.refused()), (10, 2, 20_000 - 10 + 3));
        let states = m.snapshot().iter().filter(|o| matches!(o, Output::State(..))).count();
        assert_eq!(states, 10, "a snapshot of the divers held only");
        // A held diver is still judged.
        let key = KeyExpr::new("r", Topic::Prediction { track: 3 });
        assert!(m.on_prediction(&key, &prediction(100_000_000, 0.1), &mut out).is_ok());
    }

    #[test]
    fn a_diver_who_first_appears_while_the_pipeline_is_down_is_stale_at_once() {
        let mut m = MonitorStage::new(MonitorConfig::default()).unwrap();
        let mut out = Vec::new();
        let seen = |track: u32, t: i64| (KeyExpr::new("r", Topic::Pose3d { track }), Pose3d { track_id: track, ..pose(t, 0) });
        let (k, p) = seen(1, 0);
        m.on_pose(&k, &p, &mut out).unwrap();
        m.on_robot_pipeline("r", Some("no heartbeat from the features stage of r for 2.0 s"), &mut out);
        // Diver 2 appears after the pipeline went down, and diver 1 leaves and comes back.
        out.clear();
        for k in 1..40i64 {
            let t = k * 100_000_000;
            let (key, p) = seen(2, t);
            m.on_pose(&key, &p, &mut out).unwrap();
            if !(5..30).contains(&k) {
                let (key, p) = seen(1, t);
                m.on_pose(&key, &p, &mut out).unwrap();
            }
            m.on_tick(&mut out);
        }
        let stale = |track: u32| {
            out.iter().any(
                |o| matches!(o, Output::State(_, s) if s.track_id == track && s.state == DiverStateKind::Stale && s.reason.contains("features stage of r")),
            )
        };
        let alerted = |track: u32| {
            out.iter().any(|o| matches!(o, Output::Alert(_, a) if a.track_id == track && a.kind == AlertKind::PipelineStale && a.status == AlertStatus::Raised))
        };
        assert!(stale(2) && alerted(2), "the new diver is STALE, with an alert: {out:?}");
        let lost = out.iter().any(|o| matches!(o, Output::State(_, s) if s.track_id == 1 && s.state == DiverStateKind::Lost));
        assert!(lost, "diver 1 left view");
        let last1 = out.iter().rev().find_map(|o| match o {
            Output::State(_, s) if s.track_id == 1 => Some(s.state),
            _ => None,
        });
        assert_eq!(last1, Some(DiverStateKind::Stale), "diver 1, back in view while the pipeline is down");
        // The pipeline comes back: both leave STALE.
        out.clear();
        m.on_robot_pipeline("r", None, &mut out);
        for track in [1, 2] {
            assert!(out.iter().any(|o| matches!(o, Output::State(_, s) if s.track_id == track && s.state == DiverStateKind::Unknown)), "{out:?}");
        }
    }

    #[test]
    fn the_stage_contract_reaches_the_same_methods() {
        // Through `Stage::on_input` a sighting is what `on_pose` makes of it, and a key of
        // another topic is refused with nothing published.
        let (mut a, mut b) = (MonitorStage::new(MonitorConfig::default()).unwrap(), MonitorStage::new(MonitorConfig::default()).unwrap());
        let key = KeyExpr::new("r", Topic::Pose3d { track: 1 });
        let (mut out_a, mut out_b) = (Vec::new(), Vec::new());
        a.on_pose(&key, &pose(0, 0), &mut out_a).unwrap();
        b.on_input(&key, &MonitorInput::Seen(pose(0, 0)), &mut out_b).unwrap();
        assert_eq!(out_a, out_b);
        assert_eq!(a.decisions(), b.decisions());
        let wrong = KeyExpr::new("r", Topic::Led);
        let before = out_b.len();
        assert!(matches!(b.on_input(&wrong, &MonitorInput::Seen(pose(0, 0)), &mut out_b), Err(StageError::WrongKey(_))));
        assert_eq!(out_b.len(), before);
    }
}
