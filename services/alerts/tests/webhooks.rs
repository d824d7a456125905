//! Webhooks end to end: a real SQLite file in a temporary directory, the outbox worker, and
//! real HTTP receivers (axum) on ephemeral loopback ports.
#![allow(clippy::unwrap_used)] // tests

use axum::Router;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::routing::post;
use diverwatch_alerts::{AckRequest, AlertStore, ApiState, DeliveryState, HistoryQuery, Outbox, ReceiverStatus, WebhookConfig, router};
use diverwatch_proto::{Alert, AlertKind, AlertStatus, DiverState, DiverStateKind, Header};
use hmac::{Hmac, Mac};
use serde_json::Value;
use sha2::Sha256;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::mpsc;

const SECRET: &str = "test-secret-0123456789";

#[derive(Debug, Clone)]
struct Received {
    path: String,
    headers: HeaderMap,
    body: Bytes,
}

impl Received {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap()
    }
    fn header(&self, name: &str) -> String {
        self.headers.get(name).unwrap_or_else(|| panic!("no {name} header")).to_str().unwrap().to_string()
    }
}

#[derive(Clone)]
struct Sink {
    tx: mpsc::UnboundedSender<Received>,
    /// Statuses to answer with, in order; then 200 (202 on /pd, as PagerDuty answers).
    plan: Arc<Mutex<VecDeque<u16>>>,
}

async fn hook(State(s): State<Sink>, Path(path): Path<String>, headers: HeaderMap, body: Bytes) -> StatusCode {
    let _ = s.tx.send(Received { path: path.clone(), headers, body });
    let planned = s.plan.lock().unwrap().pop_front();
    let code = planned.unwrap_or(if path == "pd" { 202 } else { 200 });
    StatusCode::from_u16(code).unwrap()
}

/// A receiver on `listener` that records every POST; answers with `plan`, then 2xx.
fn serve(listener: TcpListener, plan: Vec<u16>) -> (mpsc::UnboundedReceiver<Received>, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::unbounded_channel();
    let sink = Sink { tx, plan: Arc::new(Mutex::new(plan.into())) };
    let app = Router::new().route("/{*path}", post(hook)).with_state(sink);
    let task = tokio::spawn(async move {
        axum::serve(listener, app).await.unwrap();
    });
    (rx, task)
}

async fn listener() -> (TcpListener, u16) {
    let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = l.local_addr().unwrap().port();
    (l, port)
}

/// A loopback port with nothing listening (connections are refused).
async fn closed_port() -> u16 {
    listener().await.1
}

async fn next(rx: &mut mpsc::UnboundedReceiver<Received>, within: Duration) -> Received {
    tokio::time::timeout(within, rx.recv()).await.expect("no webhook arrived in time").expect("receiver closed")
}

/// The next two webhooks, ordered by path.
async fn two(rx: &mut mpsc::UnboundedReceiver<Received>) -> [Received; 2] {
    let mut got = [next(rx, Duration::from_secs(10)).await, next(rx, Duration::from_secs(10)).await];
    got.sort_by(|a, b| a.path.cmp(&b.path));
    got
}

fn config(port: u16, backoff_ms: (u64, u64), receivers: &str) -> WebhookConfig {
    let text = format!(
        "[retry]\ninitial_backoff_ms = {}\nmax_backoff_ms = {}\ntimeout_ms = 2000\n{}",
        backoff_ms.0,
        backoff_ms.1,
        receivers.replace("PORT", &port.to_string())
    );
    WebhookConfig::from_toml_str(&text).unwrap()
}

const GENERIC_AND_AM: &str = r#"
[[receiver]]
name = "ops"
kind = "generic"
url = "http://127.0.0.1:PORT/generic"
secret = "test-secret-0123456789"

[[receiver]]
name = "am"
kind = "alertmanager"
url = "http://127.0.0.1:PORT/am"
"#;

const PAGERDUTY: &str = r#"
[[receiver]]
name = "pd"
kind = "pagerduty"
url = "http://127.0.0.1:PORT/pd"
routing_key = "R0UTINGKEY0123456789"
"#;

/// An alert message as the monitor publishes it (synthetic).
fn alert(status: AlertStatus, kind: AlertKind, track: u32, raised_ns: i64, at_ns: i64) -> Alert {
    let k = serde_json::to_value(kind).unwrap().as_str().unwrap().to_string();
    Alert {
        header: Header { robot: "auv1".into(), seq: 0, capture_ns: at_ns },
        alert_id: format!("auv1/{track}/{k}/{raised_ns}"),
        track_id: track,
        kind,
        status,
        raised_ns,
        reason: match status {
            AlertStatus::Raised => "consistency check: swimming for 7 predictions, then not swimming for 7".into(),
            AlertStatus::Resolved => "consistency check: not swimming for 7 predictions, then swimming for 7".into(),
            AlertStatus::Acknowledged => String::new(),
        },
        by: (status == AlertStatus::Acknowledged).then(|| "sam".to_string()),
        evidence: None,
    }
}

/// Our own check of the generic signature, written from the documented scheme (not the crate's
/// `verify`): HMAC-SHA256(secret, "<timestamp>.<body>") as lowercase hex.
fn signature_valid(r: &Received) -> bool {
    let ts = r.header("x-diverwatch-timestamp");
    let sig = r.header("x-diverwatch-signature");
    let mut mac = Hmac::<Sha256>::new_from_slice(SECRET.as_bytes()).unwrap();
    mac.update(format!("{ts}.").as_bytes());
    mac.update(&r.body);
    sig == format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
}

fn status_of(outbox: &Outbox, name: &str) -> ReceiverStatus {
    outbox.status().unwrap().into_iter().find(|s| s.name == name).unwrap()
}

async fn wait_for(what: &str, within: Duration, mut ok: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ok() {
        assert!(t0.elapsed() < within, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_reaches_alertmanager_and_the_signed_generic_receiver() {
    let dir = tempfile::tempdir().unwrap();
    let (l, port) = listener().await;
    let (mut rx, _srv) = serve(l, vec![]);
    let store = AlertStore::open(dir.path().join("topside.db")).unwrap();
    let outbox = Outbox::spawn(store, config(port, (50, 500), GENERIC_AND_AM)).unwrap();

    let raised = alert(AlertStatus::Raised, AlertKind::Stopped, 0, 74_100_000_000, 74_100_000_000);
    let rec = outbox.on_alert(&raised).unwrap();
    assert_eq!(rec.queued.len(), 2);
    let got = two(&mut rx).await;

    let (am, generic) = (&got[0], &got[1]);
    assert_eq!((am.path.as_str(), generic.path.as_str()), ("am", "generic"));

    // Generic: signed, our JSON.
    assert!(signature_valid(generic), "signature does not verify");
    let ts: i64 = generic.header("x-diverwatch-timestamp").parse().unwrap();
    let now_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs() as i64;
    assert!((now_s - ts).abs() < 60);
    let g = generic.json();
    assert_eq!(g["event"], "trigger");
    assert_eq!(g["dedup_key"], raised.alert_id);
    assert_eq!(g["alert"]["kind"], "stopped");
    assert_eq!(g["alert"]["robot"], "auv1");
    assert_eq!(g["alert"]["raised_ns"], 74_100_000_000i64);
    // A tampered body no longer verifies.
    let mut forged = generic.clone();
    forged.body = Bytes::from(String::from_utf8(generic.body.to_vec()).unwrap().replace("auv1", "auv2"));
    assert!(!signature_valid(&forged));
    // Alertmanager receivers get no signature headers.
    assert!(am.headers.get("x-diverwatch-signature").is_none());

    // Alertmanager v4 shape.
    let a = am.json();
    assert_eq!(a["version"], "4");
    assert_eq!(a["status"], "firing");
    assert_eq!(a["receiver"], "am");
    assert_eq!(a["truncatedAlerts"], 0);
    assert!(a["groupKey"].as_str().unwrap().starts_with("{}:{alert_id=\"auv1/0/stopped/74100000000\""));
    for k in ["groupLabels", "commonLabels", "commonAnnotations"] {
        assert!(a[k].is_object(), "{k}");
    }
    assert!(a["externalURL"].is_string());
    let al = &a["alerts"][0];
    assert_eq!(al["status"], "firing");
    assert_eq!(al["labels"]["alertname"], "DiverStopped");
    assert_eq!(al["labels"]["robot"], "auv1");
    assert_eq!(al["labels"]["track"], "0");
    assert_eq!(al["labels"]["severity"], "critical");
    assert!(al["annotations"]["description"].as_str().unwrap().contains("consistency check"));
    assert!(al["startsAt"].as_str().unwrap().ends_with('Z'));
    assert_eq!(al["endsAt"], "0001-01-01T00:00:00Z");
    assert_eq!(al["fingerprint"].as_str().unwrap().len(), 16);

    // The diver swims again: both hear the resolve; Alertmanager with the same fingerprint.
    outbox.on_alert(&alert(AlertStatus::Resolved, AlertKind::Stopped, 0, 74_100_000_000, 80_000_000_000)).unwrap();
    let got2 = two(&mut rx).await;

    let r = got2[0].json();
    assert_eq!(r["status"], "resolved");
    assert_eq!(r["alerts"][0]["fingerprint"], al["fingerprint"]);
    assert_ne!(r["alerts"][0]["endsAt"], "0001-01-01T00:00:00Z");
    assert!(signature_valid(&got2[1]));
    assert_eq!(got2[1].json()["event"], "resolve");

    // The receiver saw the requests before the worker read the answers: wait for both marks.
    wait_for("delivered counts", Duration::from_secs(5), || status_of(&outbox, "am").delivered == 2 && status_of(&outbox, "ops").delivered == 2).await;
    let s = status_of(&outbox, "ops");
    assert_eq!((s.pending, s.delivered, s.failed), (0, 2, 0));
    assert_eq!(s.last_status, Some(200));
    assert!(s.last_error.is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_alert_sent_while_the_receiver_is_down_for_30_s_arrives_when_it_is_back() {
    let dir = tempfile::tempdir().unwrap();
    let port = closed_port().await;
    let store = AlertStore::open(dir.path().join("topside.db")).unwrap();
    let outbox = Outbox::spawn(store, config(port, (200, 2000), GENERIC_AND_AM)).unwrap();
    let raised = alert(AlertStatus::Raised, AlertKind::Stopped, 0, 74_100_000_000, 74_100_000_000);
    outbox.on_alert(&raised).unwrap();

    let down = Instant::now();
    tokio::time::sleep(Duration::from_secs(30)).await;
    let s = status_of(&outbox, "ops");
    assert_eq!((s.pending, s.delivered), (1, 0));
    // 200 ms doubling to the 2 s cap, jittered by up to half: at least 13 attempts in 30 s.
    assert!(s.head_attempts >= 10, "only {} attempts in 30 s", s.head_attempts);
    assert!(s.head_attempts <= 60, "{} attempts in 30 s: backoff not applied", s.head_attempts);
    let err = s.last_error.clone().unwrap();
    assert!(err.to_lowercase().contains("connect"), "{err}");
    assert!(!err.contains("/generic"), "the URL path stays out of errors: {err}");

    let l = TcpListener::bind(("127.0.0.1", port)).await.unwrap();
    let back = Instant::now();
    let (mut rx, _srv) = serve(l, vec![]);
    let got = two(&mut rx).await;
    let arrived_after = back.elapsed();
    assert_eq!(got[0].json()["alerts"][0]["labels"]["alert_id"], raised.alert_id);
    assert!(signature_valid(&got[1]));
    assert_eq!(got[1].json()["dedup_key"], raised.alert_id);
    println!("receiver down {:.1} s; alert arrived {:.2} s after it came back", back.duration_since(down).as_secs_f64(), arrived_after.as_secs_f64());
    assert!(arrived_after < Duration::from_secs(5));
    wait_for("delivered", Duration::from_secs(5), || status_of(&outbox, "ops").delivered == 1).await;
    assert_eq!(status_of(&outbox, "ops").last_error, None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pending_deliveries_go_out_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("topside.db");
    let port = closed_port().await;
    let raised = alert(AlertStatus::Raised, AlertKind::Lost, 1, 60_000_000_000, 60_000_000_000);
    let queued = {
        let store = AlertStore::open(&db).unwrap();
        // A long backoff: the next attempt of this process would be a minute away.
        let outbox = Outbox::spawn(store, config(port, (60_000, 120_000), GENERIC_AND_AM)).unwrap();
        let rec = outbox.on_alert(&raised).unwrap();
        wait_for("a failed attempt", Duration::from_secs(10), || status_of(&outbox, "ops").head_attempts >= 1 && status_of(&outbox, "am").head_attempts >= 1)
            .await;
        outbox.shutdown().await;
        rec.queued
    };
    // Store and worker are gone; the receiver comes up; the topside starts again on the same file.
    let l = TcpListener::bind(("127.0.0.1", port)).await.unwrap();
    let (mut rx, _srv) = serve(l, vec![]);
    let store = AlertStore::open(&db).unwrap();
    let outbox = Outbox::spawn(store, config(port, (60_000, 120_000), GENERIC_AND_AM)).unwrap();
    let got = two(&mut rx).await;

    let mut ids: Vec<i64> = got.iter().map(|r| r.header("x-diverwatch-delivery").parse().unwrap()).collect();
    ids.sort();
    let mut queued = queued;
    queued.sort();
    assert_eq!(ids, queued, "the deliveries queued before the restart, not new ones");
    assert!(signature_valid(&got[1]));
    assert_eq!(got[1].json()["alert"]["kind"], "lost");
    wait_for("delivered", Duration::from_secs(5), || status_of(&outbox, "am").delivered == 1 && status_of(&outbox, "ops").delivered == 1).await;
    let s = status_of(&outbox, "ops");
    assert_eq!((s.pending, s.delivered), (0, 1));
    // The history survived too.
    let h = outbox.store().history(&HistoryQuery::default()).unwrap();
    assert_eq!(h.len(), 1);
    assert_eq!(h[0].alert_id, raised.alert_id);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pagerduty_gets_trigger_acknowledge_resolve_with_one_dedup_key() {
    let dir = tempfile::tempdir().unwrap();
    let (l, port) = listener().await;
    let (mut rx, _srv) = serve(l, vec![]);
    let store = AlertStore::open(dir.path().join("topside.db")).unwrap();
    let outbox = Outbox::spawn(store, config(port, (50, 500), PAGERDUTY)).unwrap();
    let raised = alert(AlertStatus::Raised, AlertKind::Stopped, 0, 74_100_000_000, 74_100_000_000);
    outbox.on_alert(&raised).unwrap();
    // The supervisor acknowledges on the dashboard; then the monitor confirms (no second
    // acknowledge); the monitor sends no resolve for an acknowledged alert, the diver state does.
    let req = AckRequest { robot: "auv1".into(), track_id: 0, kind: None, alert_id: None, by: "sam".into(), requested_ns: 1 };
    let (_, matched) = outbox.on_ack_request(&req).unwrap();
    assert_eq!(matched, vec![raised.alert_id.clone()]);
    assert!(outbox.on_alert(&alert(AlertStatus::Acknowledged, AlertKind::Stopped, 0, 74_100_000_000, 75_000_000_000)).unwrap().queued.is_empty());
    let swimming = DiverState {
        header: Header { robot: "auv1".into(), seq: 9, capture_ns: 90_000_000_000 },
        track_id: 0,
        state: DiverStateKind::Swimming,
        since_ns: 89_000_000_000,
        reason: "consistency check: not swimming for 7 predictions, then swimming for 7".into(),
        recent_predictions: vec![1; 15],
        alert_latched: false,
        evidence: None,
    };
    assert_eq!(outbox.on_state(&swimming).unwrap().queued.len(), 1);
    assert!(outbox.on_state(&swimming).unwrap().queued.is_empty(), "resolved once");

    let mut actions = Vec::new();
    for _ in 0..3 {
        let r = next(&mut rx, Duration::from_secs(10)).await;
        let v = r.json();
        assert_eq!(v["routing_key"], "R0UTINGKEY0123456789");
        assert_eq!(v["dedup_key"], raised.alert_id);
        if v["event_action"] == "trigger" {
            assert_eq!(v["payload"]["source"], "auv1");
            assert_eq!(v["payload"]["severity"], "critical");
            assert!(v["payload"]["summary"].as_str().unwrap().contains("diver 0: stopped swimming"));
            assert!(v["payload"]["timestamp"].as_str().unwrap().ends_with('Z'));
            assert_eq!(v["payload"]["custom_details"]["alert_id"], raised.alert_id);
        }
        actions.push(v["event_action"].as_str().unwrap().to_string());
    }
    assert_eq!(actions, ["trigger", "acknowledge", "resolve"]);
    wait_for("delivered", Duration::from_secs(5), || status_of(&outbox, "pd").delivered == 3).await;
    let s = status_of(&outbox, "pd");
    assert_eq!((s.pending, s.failed, s.last_status), (0, 0, Some(202)));
    let a = outbox.store().alert(&raised.alert_id).unwrap().unwrap();
    assert_eq!(a.acknowledged.unwrap().by, "sam");
    assert_eq!(a.resolved.unwrap().source, "state");
    assert!(outbox.store().ack_requests(None, 10).unwrap()[0].confirmed_ns.is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_errors_are_retried_and_refusals_are_not() {
    let dir = tempfile::tempdir().unwrap();
    let (l, port) = listener().await;
    // Two 503s, then 200 for the generic receiver; /reject is answered 400 (see below).
    let (mut rx, _srv) = serve(l, vec![503, 503]);
    let store = AlertStore::open(dir.path().join("topside.db")).unwrap();
    let outbox =
        Outbox::spawn(store, config(port, (50, 200), GENERIC_AND_AM.split("[[receiver]]").nth(1).map(|r| format!("[[receiver]]{r}")).unwrap().as_str()))
            .unwrap();
    outbox.on_alert(&alert(AlertStatus::Raised, AlertKind::NeverSwimming, 3, 5_000_000_000, 5_000_000_000)).unwrap();
    for _ in 0..3 {
        next(&mut rx, Duration::from_secs(10)).await;
    }
    wait_for("delivered", Duration::from_secs(5), || status_of(&outbox, "ops").delivered == 1).await;
    let d = &outbox.store().deliveries(Some("ops"), None, 10).unwrap()[0];
    assert_eq!((d.state, d.attempts, d.last_status), (DeliveryState::Delivered, 3, Some(200)));
    drop(outbox);

    // A receiver that refuses (400): marked failed after one attempt, and the queue moves on.
    let (l, port) = listener().await;
    let (mut rx, _srv) = serve(l, vec![400]);
    let store = AlertStore::open(dir.path().join("other.db")).unwrap();
    let outbox = Outbox::spawn(store, config(port, (50, 200), PAGERDUTY)).unwrap();
    outbox.on_alert(&alert(AlertStatus::Raised, AlertKind::Stopped, 0, 1, 1)).unwrap();
    outbox.on_alert(&alert(AlertStatus::Raised, AlertKind::Stopped, 1, 2, 2)).unwrap();
    next(&mut rx, Duration::from_secs(10)).await;
    next(&mut rx, Duration::from_secs(10)).await;
    wait_for("one failed, one delivered", Duration::from_secs(5), || {
        let s = status_of(&outbox, "pd");
        s.failed == 1 && s.delivered == 1
    })
    .await;
    let failed = outbox.store().deliveries(Some("pd"), None, 10).unwrap().into_iter().find(|d| d.state == DeliveryState::Failed).unwrap();
    assert_eq!((failed.attempts, failed.last_status), (1, Some(400)));
    assert!(failed.last_error.unwrap().contains("not retried"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_and_acknowledgements_survive_reopen_and_are_served() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("topside.db");
    {
        let store = AlertStore::open(&db).unwrap();
        store.record(&alert(AlertStatus::Raised, AlertKind::Stopped, 0, 10, 10)).unwrap();
        store.record(&alert(AlertStatus::Raised, AlertKind::Lost, 1, 20, 20)).unwrap();
        let req = AckRequest { robot: "auv1".into(), track_id: 1, kind: Some(AlertKind::Lost), alert_id: None, by: "kim".into(), requested_ns: 21 };
        store.record_ack_request(&req, &[]).unwrap();
        store.record(&alert(AlertStatus::Resolved, AlertKind::Stopped, 0, 10, 30)).unwrap();
        let mut other = alert(AlertStatus::Raised, AlertKind::Stopped, 0, 40, 40);
        other.header.robot = "auv2".into();
        other.alert_id = "auv2/0/stopped/40".into();
        store.record(&other).unwrap();
    }
    let store = AlertStore::open(&db).unwrap();
    let h = store.history(&HistoryQuery { robot: Some("auv1".into()), ..Default::default() }).unwrap();
    assert_eq!(h.iter().map(|a| a.alert_id.as_str()).collect::<Vec<_>>(), ["auv1/1/lost/20", "auv1/0/stopped/10"]);
    assert_eq!(h[0].ack_requested.as_ref().unwrap().by, "kim");
    assert_eq!(h[1].status, AlertStatus::Resolved);

    // The same through the HTTP API.
    let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", l.local_addr().unwrap());
    let app = router(ApiState::new(store));
    tokio::spawn(async move { axum::serve(l, app).await.unwrap() });
    let c = reqwest::Client::new();
    let get = |path: &str| {
        let c = c.clone();
        let url = format!("{base}{path}");
        async move {
            let r = c.get(url).send().await.unwrap();
            let status = r.status().as_u16();
            (status, r.bytes().await.unwrap())
        }
    };
    let (st, body) = get("/api/alerts").await;
    assert_eq!(st, 200);
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["alerts"].as_array().unwrap().len(), 3);
    assert_eq!(v["alerts"][0]["alert_id"], "auv2/0/stopped/40");
    let (_, body) = get("/api/alerts?robot=auv1&limit=1").await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["alerts"].as_array().unwrap().len(), 1);
    assert_eq!(v["alerts"][0]["alert_id"], "auv1/1/lost/20");
    let (_, body) = get("/api/alerts/acks").await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["acks"][0]["by"], "kim");
    assert_eq!(v["acks"][0]["matched"][0], "auv1/1/lost/20");
    let (_, body) = get("/api/alerts/events?alert_id=auv1/0/stopped/10").await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["events"].as_array().unwrap().len(), 2);
    let (st, body) = get("/api/webhooks/status").await;
    assert_eq!(st, 200);
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["receivers"].as_array().unwrap().len(), 0);
    let (_, body) = get("/api/webhooks/status?recent=0").await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["recent"].as_array().unwrap().len(), 0);
    let (st, _) = get("/api/alerts?limit=lots").await;
    assert_eq!(st, 400);
    let (st, _) = get("/api/alerts?colour=red").await;
    assert_eq!(st, 400);
}
