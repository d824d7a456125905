//! The fan-out state, as pure code: every `diverwatch/**` sample the topside receives goes
//! through [`Hub::apply`], which checks it against its `proto` type, turns it into the one JSON
//! event every browser gets (encoded once, shared by all connections), and keeps the newest
//! event of each stream so that a browser joining late starts from [`Hub::snapshot`].
//!
//! The alert book lives here too: an alert is *latched* from `raised` until `acknowledged`
//! (a `resolved` alert whose diver swims again stays latched until a person acknowledges it,
//! as the monitor does).

use diverwatch_proto::{
    Alert, AlertAck, AlertStatus, DiverState, FrameMeta, Heartbeat, ImuWindow, KeyExpr, LedCommand, Pose3d, Prediction, Topic, TrackedPose2d,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

/// Streams kept for the snapshot, at most: bounds memory against a publisher inventing robots.
pub const MAX_SLOTS: usize = 4096;
/// Alerts no longer latched that the snapshot still shows (newest first).
pub const KEEP_CLEARED_ALERTS: usize = 50;

/// What became of one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Applied {
    /// Send this event to every browser.
    Forward(Arc<str>),
    /// A stream the dashboard does not show (ground truth, labels, calibration).
    Ignored,
    /// A foreign key, a payload that is not its key's message, or one slot too many.
    Dropped(&'static str),
}

#[derive(Debug, Clone)]
struct AlertEntry {
    latched: bool,
    /// Order of the last update, for trimming cleared alerts.
    order: u64,
    event: Arc<str>,
}

/// The topside's view of every robot.
#[derive(Debug, Default)]
pub struct Hub {
    /// Newest event per key expression.
    slots: BTreeMap<String, Arc<str>>,
    alerts: BTreeMap<String, AlertEntry>,
    robots: BTreeSet<String>,
    /// Newest capture time per robot (its clock: acknowledgements are stamped with it).
    newest_ns: BTreeMap<String, i64>,
    /// End of the last window forwarded per (robot, track).
    imu_end: BTreeMap<(String, u32), i64>,
    /// Latest state per (robot, track): whether its alert is latched, and why.
    latched_divers: BTreeMap<(String, u32), bool>,
    order: u64,
}

fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, Applied> {
    serde_json::from_slice(payload).map_err(|_| Applied::Dropped("payload is not the key's message"))
}

fn event(topic: &str, key: &KeyExpr, rx_ms: i64, msg: impl Serialize, extra: Value) -> Arc<str> {
    let mut v = json!({ "topic": topic, "robot": key.robot, "rx_ms": rx_ms, "msg": msg });
    if let (Value::Object(o), Value::Object(e)) = (&mut v, extra) {
        o.extend(e);
    }
    Arc::from(v.to_string())
}

/// The rows of a window the browser has not seen yet: all of them for the first window of a
/// diver (or after the stream went back in time), else those after the previous window's end.
/// Every field comes from outside: the gap is taken in f64 (`end_ns - prev` overflows i64 for
/// stamps far apart) and the float-to-int cast saturates, so no window can panic this.
pub fn new_rows(w: &ImuWindow, previous_end_ns: Option<i64>) -> usize {
    let step_ns = w.dt * 1e9;
    match previous_end_ns {
        Some(prev) if w.end_ns > prev && step_ns > 0.0 && w.n > 0 => (((w.end_ns as f64 - prev as f64) / step_ns).round() as usize).clamp(1, w.n),
        _ => w.n,
    }
}

/// A window in the browser's compact form: the last `rows` steps, each a list of channels.
fn imu_compact(w: &ImuWindow, rows: usize) -> Value {
    let c = w.layout.channels();
    let rows = rows.min(w.n);
    let data: Vec<&[f32]> = w.data.chunks_exact(c).skip(w.n - rows).collect();
    json!({
        "track_id": w.track_id,
        "layout": w.layout,
        "channels": c,
        "n": w.n,
        "dt": w.dt,
        "end_ns": w.end_ns,
        "capture_ns": w.header.capture_ns,
        "rows": data,
    })
}

impl Hub {
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one sample received at wall-clock time `rx_ms` (ms since the Unix epoch).
    pub fn apply(&mut self, key: &str, payload: &[u8], rx_ms: i64) -> Applied {
        match self.apply_inner(key, payload, rx_ms) {
            Ok(a) | Err(a) => a,
        }
    }

    fn apply_inner(&mut self, key_str: &str, payload: &[u8], rx_ms: i64) -> Result<Applied, Applied> {
        let key = KeyExpr::parse(key_str).ok_or(Applied::Dropped("key outside the diverwatch scheme"))?;
        let r = key.robot.clone();
        let (slot_key, ev): (String, Arc<str>) = match &key.topic {
            Topic::State { track } => {
                let m: DiverState = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                self.latched_divers.insert((r.clone(), *track), m.alert_latched);
                (key_str.to_string(), event("state", &key, rx_ms, &m, json!({ "track": track })))
            }
            Topic::Prediction { track } => {
                let m: Prediction = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                (key_str.to_string(), event("prediction", &key, rx_ms, &m, json!({ "track": track })))
            }
            Topic::Pose3d { track } => {
                let m: Pose3d = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                (key_str.to_string(), event("pose3d", &key, rx_ms, &m, json!({ "track": track })))
            }
            Topic::Pose2d { track } => {
                let m: TrackedPose2d = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                (key_str.to_string(), event("pose2d", &key, rx_ms, &m, json!({ "track": track })))
            }
            Topic::Imu { track } => {
                let m: ImuWindow = decode(payload)?;
                // Checked: `n` is a number from outside (issue 14: n = 2^63 overflowed the
                // product and panicked this loop).
                if m.n == 0 || m.n.checked_mul(m.layout.channels()) != Some(m.data.len()) {
                    return Err(Applied::Dropped("window size does not match its layout"));
                }
                self.saw(&r, m.header.capture_ns);
                let k = (r.clone(), *track);
                let rows = new_rows(&m, self.imu_end.get(&k).copied());
                self.imu_end.insert(k, m.end_ns);
                // The snapshot keeps the whole window; live browsers get only the new rows.
                let full = event("imu", &key, rx_ms, imu_compact(&m, m.n), json!({ "track": track }));
                let live = event("imu", &key, rx_ms, imu_compact(&m, rows), json!({ "track": track }));
                self.store(key_str.to_string(), full)?;
                self.robots.insert(r);
                return Ok(Applied::Forward(live));
            }
            Topic::Frame { camera } => {
                let m: FrameMeta = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                (key_str.to_string(), event("frame", &key, rx_ms, &m, json!({ "camera": camera })))
            }
            Topic::Led => {
                let m: LedCommand = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                (key_str.to_string(), event("led", &key, rx_ms, &m, json!({})))
            }
            Topic::Health { stage } => {
                let m: Heartbeat = decode(payload)?;
                (key_str.to_string(), event("health", &key, rx_ms, &m, json!({ "stage": stage })))
            }
            Topic::Alert => {
                let m: Alert = decode(payload)?;
                self.saw(&r, m.header.capture_ns);
                let prev = self.alerts.get(&m.alert_id).map(|e| e.latched);
                let latched = match m.status {
                    AlertStatus::Raised => true,
                    AlertStatus::Acknowledged => false,
                    AlertStatus::Resolved => prev.unwrap_or(true),
                };
                let ev = event("alert", &key, rx_ms, &m, json!({ "track": m.track_id, "latched": latched }));
                if !self.alerts.contains_key(&m.alert_id) && self.slots.len() + self.alerts.len() >= MAX_SLOTS {
                    return Err(Applied::Dropped("too many streams"));
                }
                self.order += 1;
                self.alerts.insert(m.alert_id.clone(), AlertEntry { latched, order: self.order, event: ev.clone() });
                self.trim_alerts();
                self.robots.insert(r);
                return Ok(Applied::Forward(ev));
            }
            Topic::Ack => {
                let m: AlertAck = decode(payload)?;
                // Shown as it passes; the monitor's `acknowledged` alert is what clears a banner.
                return Ok(Applied::Forward(event("ack", &key, rx_ms, &m, json!({ "track": m.track_id }))));
            }
            Topic::CameraInfo { .. } | Topic::Detections { .. } | Topic::TruthPose3d { .. } | Topic::Label { .. } => {
                return Ok(Applied::Ignored);
            }
        };
        self.store(slot_key, ev.clone())?;
        self.robots.insert(r);
        Ok(Applied::Forward(ev))
    }

    fn saw(&mut self, robot: &str, capture_ns: i64) {
        let e = self.newest_ns.entry(robot.to_string()).or_insert(capture_ns);
        *e = (*e).max(capture_ns);
    }

    fn store(&mut self, slot: String, ev: Arc<str>) -> Result<(), Applied> {
        if !self.slots.contains_key(&slot) && self.slots.len() + self.alerts.len() >= MAX_SLOTS {
            return Err(Applied::Dropped("too many streams"));
        }
        self.slots.insert(slot, ev);
        Ok(())
    }

    fn trim_alerts(&mut self) {
        let mut cleared: Vec<(u64, String)> = self.alerts.iter().filter(|(_, e)| !e.latched).map(|(id, e)| (e.order, id.clone())).collect();
        if cleared.len() > KEEP_CLEARED_ALERTS {
            cleared.sort();
            for (_, id) in &cleared[..cleared.len() - KEEP_CLEARED_ALERTS] {
                self.alerts.remove(id);
            }
        }
    }

    /// Whether any stream of `robot` has arrived (acknowledgements go only to known robots, so
    /// a request cannot make the server publish on a key it invents).
    pub fn knows_robot(&self, robot: &str) -> bool {
        self.robots.contains(robot)
    }

    /// Newest capture time seen from `robot`, ns.
    pub fn newest_capture_ns(&self, robot: &str) -> Option<i64> {
        self.newest_ns.get(robot).copied()
    }

    /// Ids of the latched alerts of one diver.
    pub fn latched_alerts(&self, robot: &str, track: u32) -> Vec<String> {
        let prefix = format!("{robot}/{track}/");
        self.alerts.iter().filter(|(id, e)| e.latched && id.starts_with(&prefix)).map(|(id, _)| id.clone()).collect()
    }

    /// Whether a diver needs a person: a latched alert in the book, or its latest state says so
    /// (a topside started after the alert was raised learns it from the state).
    pub fn diver_latched(&self, robot: &str, track: u32) -> bool {
        !self.latched_alerts(robot, track).is_empty() || self.latched_divers.get(&(robot.to_string(), track)).copied().unwrap_or(false)
    }

    /// Every alert's latest event, latched ones first.
    pub fn alerts(&self) -> Vec<Arc<str>> {
        let mut v: Vec<&AlertEntry> = self.alerts.values().collect();
        v.sort_by_key(|e| (!e.latched, std::cmp::Reverse(e.order)));
        v.into_iter().map(|e| e.event.clone()).collect()
    }

    /// The newest event of every stream and every kept alert, as one JSON document:
    /// `{"server_ms": .., "events": [..]}`. A browser applies the events in order, exactly
    /// as if they had arrived live.
    pub fn snapshot(&self, server_ms: i64) -> String {
        let mut out = format!("{{\"server_ms\":{server_ms},\"events\":[");
        let mut first = true;
        for ev in self.slots.values().chain(self.alerts.values().map(|e| &e.event)) {
            if !first {
                out.push(',');
            }
            first = false;
            out.push_str(ev);
        }
        out.push_str("]}");
        out
    }

    /// Streams held for the snapshot.
    pub fn streams(&self) -> usize {
        self.slots.len() + self.alerts.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::{AlertKind, DiverStateKind, FeatureLayout, Header};

    fn header(seq: u64, t: i64) -> Header {
        Header { robot: "auv1".into(), seq, capture_ns: t }
    }

    fn alert(status: AlertStatus, t: i64) -> Vec<u8> {
        serde_json::to_vec(&Alert {
            header: header(0, t),
            alert_id: "auv1/0/stopped/100".into(),
            track_id: 0,
            kind: AlertKind::Stopped,
            status,
            raised_ns: 100,
            reason: "stopped".into(),
            by: None,
            evidence: None,
        })
        .unwrap()
    }

    fn window(end_s: f64, n: usize) -> ImuWindow {
        let c = FeatureLayout::Trans.channels();
        ImuWindow {
            header: header(0, (end_s * 1e9) as i64),
            track_id: 1,
            layout: FeatureLayout::Trans,
            n,
            dt: 0.1,
            start_ns: ((end_s - 0.1 * (n - 1) as f64) * 1e9) as i64,
            end_ns: (end_s * 1e9) as i64,
            data: (0..n * c).map(|i| (i / c) as f32).collect(),
        }
    }

    fn forwarded(a: Applied) -> Value {
        match a {
            Applied::Forward(ev) => serde_json::from_str(&ev).unwrap(),
            other => panic!("not forwarded: {other:?}"),
        }
    }

    #[test]
    fn a_state_is_forwarded_once_encoded_and_kept_for_the_snapshot() {
        let mut hub = Hub::new();
        let st = DiverState {
            header: header(3, 5_000_000_000),
            track_id: 0,
            state: DiverStateKind::NotSwimming,
            since_ns: 4_000_000_000,
            reason: "stopped".into(),
            recent_predictions: vec![1; 15],
            alert_latched: true,
            evidence: Some(diverwatch_proto::EvidenceReport {
                rule: diverwatch_proto::EvidenceRule::Paper,
                statistic: 5.0,
                threshold: 4.0,
                seconds_since_moving: Some(3.5),
            }),
        };
        let v = forwarded(hub.apply("diverwatch/auv1/diver/0/state", &serde_json::to_vec(&st).unwrap(), 42));
        assert_eq!(v["topic"], "state");
        assert_eq!(v["robot"], "auv1");
        assert_eq!(v["track"], 0);
        assert_eq!(v["rx_ms"], 42);
        assert_eq!(v["msg"]["state"], "NOT_SWIMMING");
        // The dashboard's meter reads the evidence block as the monitor wrote it.
        assert_eq!(v["msg"]["evidence"], json!({ "rule": "paper", "statistic": 5.0, "threshold": 4.0, "seconds_since_moving": 3.5 }));
        assert!(hub.knows_robot("auv1") && !hub.knows_robot("auv2"));
        assert_eq!(hub.newest_capture_ns("auv1"), Some(5_000_000_000));
        assert!(hub.diver_latched("auv1", 0), "a latched state alone makes the diver need a person");
        let snap: Value = serde_json::from_str(&hub.snapshot(7)).unwrap();
        assert_eq!(snap["server_ms"], 7);
        assert_eq!(snap["events"].as_array().unwrap().len(), 1);
        assert_eq!(snap["events"][0]["msg"]["since_ns"], 4_000_000_000i64);
    }

    #[test]
    fn garbage_and_foreign_keys_are_dropped_and_change_nothing() {
        let mut hub = Hub::new();
        assert_eq!(hub.apply("diverwatch/auv1/diver/0/state", b"garbage", 0), Applied::Dropped("payload is not the key's message"));
        assert_eq!(hub.apply("diverwatch/auv1/diver/0/state", b"{\"header\":1}", 0), Applied::Dropped("payload is not the key's message"));
        assert_eq!(hub.apply("elsewhere/auv1/alert", &alert(AlertStatus::Raised, 1), 0), Applied::Dropped("key outside the diverwatch scheme"));
        // A heartbeat on a state key is the wrong message.
        assert!(matches!(hub.apply("diverwatch/auv1/diver/0/state", &heartbeat(1.0), 0), Applied::Dropped(_)));
        assert_eq!(hub.streams(), 0);
        assert!(!hub.knows_robot("auv1"));
        assert_eq!(hub.apply("diverwatch/auv1/diver/0/label", b"{}", 0), Applied::Ignored);
    }

    #[test]
    fn an_alert_stays_latched_through_resolved_until_acknowledged() {
        let mut hub = Hub::new();
        let key = "diverwatch/auv1/alert";
        assert_eq!(forwarded(hub.apply(key, &alert(AlertStatus::Raised, 100), 0))["latched"], true);
        assert_eq!(hub.latched_alerts("auv1", 0), vec!["auv1/0/stopped/100".to_string()]);
        assert!(hub.latched_alerts("auv1", 1).is_empty());
        assert_eq!(forwarded(hub.apply(key, &alert(AlertStatus::Resolved, 200), 0))["latched"], true);
        assert!(hub.diver_latched("auv1", 0));
        assert_eq!(forwarded(hub.apply(key, &alert(AlertStatus::Acknowledged, 300), 0))["latched"], false);
        assert!(hub.latched_alerts("auv1", 0).is_empty());
        // The snapshot holds the alert's latest event, once.
        let snap: Value = serde_json::from_str(&hub.snapshot(0)).unwrap();
        let alerts: Vec<&Value> = snap["events"].as_array().unwrap().iter().filter(|e| e["topic"] == "alert").collect();
        assert_eq!(alerts.len(), 1);
        assert_eq!(alerts[0]["msg"]["status"], "acknowledged");
    }

    #[test]
    fn cleared_alerts_are_trimmed_latched_ones_never() {
        let mut hub = Hub::new();
        for i in 0..(KEEP_CLEARED_ALERTS as i64 + 20) {
            for status in [AlertStatus::Raised, AlertStatus::Acknowledged] {
                let mut a: Alert = serde_json::from_slice(&alert(status, i)).unwrap();
                a.alert_id = format!("auv1/0/stopped/{i}");
                hub.apply("diverwatch/auv1/alert", &serde_json::to_vec(&a).unwrap(), 0);
            }
        }
        let mut a: Alert = serde_json::from_slice(&alert(AlertStatus::Raised, 0)).unwrap();
        a.alert_id = "auv1/1/lost/5".into();
        a.track_id = 1;
        hub.apply("diverwatch/auv1/alert", &serde_json::to_vec(&a).unwrap(), 0);
        assert_eq!(hub.alerts().len(), KEEP_CLEARED_ALERTS + 1);
        let first: Value = serde_json::from_str(&hub.alerts()[0]).unwrap();
        assert_eq!(first["msg"]["alert_id"], "auv1/1/lost/5", "latched alerts come first");
    }

    #[test]
    fn live_windows_carry_only_the_new_rows_the_snapshot_the_whole_window() {
        assert_eq!(new_rows(&window(10.0, 50), None), 50);
        assert_eq!(new_rows(&window(10.1, 50), Some(10_000_000_000)), 1);
        assert_eq!(new_rows(&window(10.5, 50), Some(10_000_000_000)), 5);
        assert_eq!(new_rows(&window(30.0, 50), Some(10_000_000_000)), 50, "a long gap: the whole window");
        assert_eq!(new_rows(&window(9.0, 50), Some(10_000_000_000)), 50, "back in time (a replay restarted)");

        let mut hub = Hub::new();
        let key = "diverwatch/auv1/diver/1/imu";
        let first = forwarded(hub.apply(key, &serde_json::to_vec(&window(10.0, 50)).unwrap(), 0));
        assert_eq!(first["msg"]["rows"].as_array().unwrap().len(), 50);
        let next = forwarded(hub.apply(key, &serde_json::to_vec(&window(10.1, 50)).unwrap(), 0));
        let rows = next["msg"]["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].as_array().unwrap().len(), 33);
        assert_eq!(rows[0][0], 49.0, "the newest row is the window's last");
        let snap: Value = serde_json::from_str(&hub.snapshot(0)).unwrap();
        assert_eq!(snap["events"][0]["msg"]["rows"].as_array().unwrap().len(), 50);
        // A window whose data does not match its layout is dropped.
        let mut bad = window(10.2, 50);
        bad.data.pop();
        assert!(matches!(hub.apply(key, &serde_json::to_vec(&bad).unwrap(), 0), Applied::Dropped(_)));
    }

    #[test]
    fn hostile_window_sizes_and_times_are_dropped_or_bounded_never_a_panic() {
        let mut hub = Hub::new();
        let key = "diverwatch/auv1/diver/1/imu";
        // n = 2^63: n x 33 overflows usize.
        let mut huge = window(10.0, 2);
        huge.n = 1 << 63;
        assert_eq!(hub.apply(key, &serde_json::to_vec(&huge).unwrap(), 0), Applied::Dropped("window size does not match its layout"));
        huge.n = usize::MAX;
        assert!(matches!(hub.apply(key, &serde_json::to_vec(&huge).unwrap(), 0), Applied::Dropped(_)));
        let mut empty = window(10.0, 1);
        empty.n = 0;
        empty.data.clear();
        assert!(matches!(hub.apply(key, &serde_json::to_vec(&empty).unwrap(), 0), Applied::Dropped(_)));
        // Stamps at both ends of i64, one after the other: the gap overflows i64.
        let mut past = window(10.0, 2);
        (past.start_ns, past.end_ns, past.header.capture_ns) = (i64::MIN, i64::MIN, i64::MIN);
        let mut future = window(10.0, 2);
        (future.start_ns, future.end_ns, future.header.capture_ns) = (i64::MAX, i64::MAX, i64::MAX);
        forwarded(hub.apply(key, &serde_json::to_vec(&past).unwrap(), 0));
        let v = forwarded(hub.apply(key, &serde_json::to_vec(&future).unwrap(), 0));
        assert_eq!(v["msg"]["rows"].as_array().unwrap().len(), 2, "a gap wider than the window: the whole window");
        // A tiny, huge or negative dt.
        for dt in [f64::MIN_POSITIVE, 1e300, -1.0, 0.0] {
            let mut w = window(10.0, 2);
            w.dt = dt;
            assert!((1..=2).contains(&new_rows(&w, Some(i64::MIN))), "dt {dt}");
        }
        // new_rows is public: a window nobody checked (n = 0) does not panic it either.
        assert_eq!(new_rows(&empty, Some(0)), 0);
        let snap: Value = serde_json::from_str(&hub.snapshot(0)).unwrap();
        assert_eq!(snap["events"].as_array().unwrap().len(), 1);
    }

    /// A heartbeat as a stage sends it (only the fields every version has).
    fn heartbeat(uptime_s: f64) -> Vec<u8> {
        let v = json!({ "header": header(0, 0), "stage": "features", "uptime_s": uptime_s, "messages_in": 10,
                        "messages_out": 5, "dropped": 1, "latency_ms_p50": 1.5 });
        serde_json::to_vec(&v).unwrap()
    }

    #[test]
    fn heartbeats_are_forwarded_with_their_stage_and_kept_one_per_stage() {
        let mut hub = Hub::new();
        let key = "diverwatch/auv1/health/features";
        forwarded(hub.apply(key, &heartbeat(1.0), 0));
        let v = forwarded(hub.apply(key, &heartbeat(2.0), 0));
        assert_eq!(v["stage"], "features");
        assert_eq!(v["msg"]["dropped"], 1);
        assert_eq!(v["msg"]["latency_ms_p50"], 1.5);
        assert_eq!(hub.streams(), 1);
        assert_eq!(forwarded(hub.apply("diverwatch/auv1/health/classify", &heartbeat(1.0), 0))["stage"], "classify");
        assert_eq!(hub.streams(), 2);
    }

    #[test]
    fn the_number_of_streams_is_bounded() {
        let mut hub = Hub::new();
        let led = serde_json::to_vec(&LedCommand { header: header(0, 0), color: diverwatch_proto::LedColor::Green, blink: false }).unwrap();
        for i in 0..MAX_SLOTS {
            assert!(matches!(hub.apply(&format!("diverwatch/r{i}/led"), &led, 0), Applied::Forward(_)));
        }
        assert_eq!(hub.apply("diverwatch/one-more/led", &led, 0), Applied::Dropped("too many streams"));
        assert!(matches!(hub.apply("diverwatch/r0/led", &led, 0), Applied::Forward(_)), "known streams still update");
    }
}
