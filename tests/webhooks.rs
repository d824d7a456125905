//! Webhooks through the real binary: `diverwatch topside --db --webhooks` behind a router of
//! ours, alerts published over Zenoh by a test client, receivers (axum) on ephemeral loopback
//! ports, a topside restart; and `diverwatch alerts` reading the database. (Outage, backoff and
//! PagerDuty sequences are tested in services/alerts/tests/webhooks.rs.)

mod support;
use support::procs::*;
use support::*;

use axum::body::Bytes;
use axum::extract::{Path as UrlPath, State};
use axum::http::{HeaderMap, StatusCode};
use diverwatch_alerts::{AckRequest, AlertStore};
use diverwatch_proto::{Alert, AlertKind, AlertStatus, Header, KeyExpr, Topic};
use hmac::{Hmac, Mac};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

const SECRET: &str = "e2e-secret-0123456789";

struct Hook {
    path: String,
    headers: HeaderMap,
    body: Bytes,
}

impl Hook {
    fn header(&self, name: &str) -> String {
        self.headers.get(name).unwrap_or_else(|| panic!("no {name} header")).to_str().expect("a header that is not ASCII").to_string()
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).expect("a webhook body that is not JSON")
    }
    /// HMAC-SHA256(secret, "<timestamp>.<body>"), computed here, not by the crate.
    fn signature_valid(&self) -> bool {
        let mut mac = Hmac::<sha2::Sha256>::new_from_slice(SECRET.as_bytes()).expect("HMAC takes a key of any length");
        mac.update(format!("{}.", self.header("x-diverwatch-timestamp")).as_bytes());
        mac.update(&self.body);
        self.header("x-diverwatch-signature") == format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
    }
}

async fn hook(State(tx): State<mpsc::UnboundedSender<Hook>>, UrlPath(path): UrlPath<String>, headers: HeaderMap, body: Bytes) -> StatusCode {
    let _ = tx.send(Hook { path, headers, body });
    StatusCode::OK
}

/// A webhook receiver on `port`; dropping (aborting) the task takes it down.
async fn receiver(port: u16) -> (mpsc::UnboundedReceiver<Hook>, tokio::task::JoinHandle<()>) {
    let l = tokio::net::TcpListener::bind(("127.0.0.1", port)).await.expect("cannot bind the webhook receiver");
    let (tx, rx) = mpsc::unbounded_channel();
    let app = axum::Router::new().route("/{*path}", axum::routing::post(hook)).with_state(tx);
    (rx, tokio::spawn(async move { axum::serve(l, app).await.expect("the webhook receiver failed") }))
}

/// The next webhooks until `n` have arrived, sorted by path; republishes `alert` meanwhile (the
/// topside's subscription may take a moment to reach the router; repeats are deduplicated).
async fn hooks(rx: &mut mpsc::UnboundedReceiver<Hook>, n: usize, node: &diverwatch_node::Node, alert: &Alert) -> Vec<Hook> {
    let mut got = Vec::new();
    let t0 = Instant::now();
    while got.len() < n {
        assert!(t0.elapsed() < Duration::from_secs(30), "only {} of {n} webhooks arrived", got.len());
        node.publish(&KeyExpr::new("auv1", Topic::Alert), alert).await.expect("cannot publish the alert");
        if let Ok(Some(h)) = tokio::time::timeout(Duration::from_millis(300), rx.recv()).await {
            got.push(h);
        }
    }
    got.sort_by(|a, b| a.path.cmp(&b.path));
    got
}

async fn get_json(url: &str) -> serde_json::Value {
    let body = reqwest::get(url).await.expect("cannot GET").error_for_status().expect("an HTTP error status").bytes().await.expect("cannot read the body");
    serde_json::from_slice(&body).expect("a body that is not JSON")
}

async fn wait_http(base: &str) {
    let t0 = Instant::now();
    while reqwest::get(format!("{base}/healthz")).await.is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "topside did not answer on {base}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_topside_sends_a_stop_to_webhooks_and_what_is_pending_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let hport = free_port();
    let hooks_file = dir.path().join("hooks.toml");
    std::fs::write(
        &hooks_file,
        format!(
            "[retry]\ninitial_backoff_ms = 200\nmax_backoff_ms = 1000\n\n\
             [[receiver]]\nname = \"ops\"\nkind = \"generic\"\nurl = \"http://127.0.0.1:{hport}/generic\"\nsecret = \"{SECRET}\"\n\n\
             [[receiver]]\nname = \"am\"\nkind = \"alertmanager\"\nurl = \"http://127.0.0.1:{hport}/am\"\n"
        ),
    )
    .unwrap();
    let db = dir.path().join("topside.db");
    let http = format!("127.0.0.1:{}", free_port());
    let base = format!("http://{http}");
    let args =
        ["topside", "--mode", "client", "--connect", &ep, "--http", &http, "--anonymous-view", "--db", path_str(&db), "--webhooks", path_str(&hooks_file)];
    children.spawn("topside", &args);
    wait_http(&base).await;
    let node = client(&ep, "test-monitor").await;

    // The stop (synthetic): both receivers get it, the generic one signed.
    let (mut rx, server) = receiver(hport).await;
    let stop = alert(AlertStatus::Raised, 0, 74_100_000_000, 74_100_000_000);
    let t_stop = Instant::now();
    let got = hooks(&mut rx, 2, &node, &stop).await;
    println!("stop published -> both webhooks received: {:.2} s", t_stop.elapsed().as_secs_f64());
    assert_eq!((got[0].path.as_str(), got[1].path.as_str()), ("am", "generic"));
    let am = got[0].json();
    assert_eq!((am["version"].as_str(), am["status"].as_str()), (Some("4"), Some("firing")));
    assert_eq!(am["alerts"][0]["labels"]["alertname"], "DiverStopped");
    assert_eq!(am["alerts"][0]["labels"]["alert_id"], stop.alert_id);
    assert!(got[1].signature_valid(), "generic signature does not verify");
    assert_eq!(got[1].json()["event"], "trigger");
    assert_eq!(got[1].json()["dedup_key"], stop.alert_id);

    // The receiver goes down; the diver swims again; the resolve cannot be delivered.
    server.abort();
    let _ = server.await;
    let resolved = alert(AlertStatus::Resolved, 0, 74_100_000_000, 90_000_000_000);
    let t0 = Instant::now();
    let pending_ids: Vec<i64> = loop {
        assert!(t0.elapsed() < Duration::from_secs(30), "the resolve was never attempted");
        node.publish(&KeyExpr::new("auv1", Topic::Alert), &resolved).await.unwrap();
        let st = get_json(&format!("{base}/api/webhooks/status")).await;
        let recv = st["receivers"].as_array().unwrap();
        if recv.iter().all(|r| r["pending"] == 1 && r["head_attempts"].as_u64().unwrap_or(0) >= 1) {
            let recent = st["recent"].as_array().unwrap();
            break recent.iter().filter(|d| d["state"] == "pending").map(|d| d["id"].as_i64().unwrap()).collect();
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    assert_eq!(pending_ids.len(), 2);
    let status = children.terminate("topside", Duration::from_secs(15));
    assert!(status.success(), "topside exit: {status:?}");

    // Receiver back, topside restarted on the same database: the resolve goes out.
    let (mut rx, _server) = receiver(hport).await;
    let t_restart = Instant::now();
    children.spawn("topside-2", &args);
    let mut got = Vec::new();
    let t0 = Instant::now();
    while got.len() < 2 {
        let left = Duration::from_secs(30).checked_sub(t0.elapsed()).expect("pending deliveries did not go out after the restart");
        got.push(tokio::time::timeout(left, rx.recv()).await.expect("pending deliveries did not go out after the restart").unwrap());
    }
    println!("topside restarted -> pending resolves received: {:.2} s", t_restart.elapsed().as_secs_f64());
    got.sort_by(|a, b| a.path.cmp(&b.path));
    let mut ids: Vec<i64> = got.iter().map(|h| h.header("x-diverwatch-delivery").parse().unwrap()).collect();
    ids.sort();
    let mut want = pending_ids.clone();
    want.sort();
    assert_eq!(ids, want, "the deliveries queued before the restart");
    assert_eq!(got[0].json()["status"], "resolved");
    assert!(got[1].signature_valid());
    assert_eq!(got[1].json()["event"], "resolve");
    // History over the topside's API, after the restart.
    wait_http(&base).await;
    let h = get_json(&format!("{base}/api/alerts?robot=auv1")).await;
    assert_eq!(h["alerts"][0]["alert_id"], stop.alert_id);
    assert_eq!(h["alerts"][0]["status"], "resolved");
    node.close().await;
}

fn alert(status: AlertStatus, track: u32, raised_ns: i64, at_ns: i64) -> Alert {
    Alert {
        header: Header { robot: "auv1".into(), seq: 0, capture_ns: at_ns },
        alert_id: format!("auv1/{track}/stopped/{raised_ns}"),
        track_id: track,
        kind: AlertKind::Stopped,
        status,
        raised_ns,
        reason: "synthetic test alert".into(),
        by: None,
        evidence: None,
    }
}

#[test]
fn alerts_history_acks_and_deliveries_read_the_database() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("topside.db");
    let hooks = dir.path().join("hooks.toml");
    std::fs::write(&hooks, "[[receiver]]\nname = \"ops\"\nkind = \"generic\"\nurl = \"http://127.0.0.1:9/secret/path\"\nsecret = \"0123456789abcdef\"\n")
        .unwrap();
    let cfg = diverwatch_alerts::WebhookConfig::from_file(&hooks).unwrap();
    {
        let store = AlertStore::open(&db).unwrap();
        store.record_for(&alert(AlertStatus::Raised, 0, 74_100_000_000, 74_100_000_000), &cfg.receivers).unwrap();
        let req = AckRequest { robot: "auv1".into(), track_id: 0, kind: None, alert_id: None, by: "sam".into(), requested_ns: 1 };
        store.record_ack_request(&req, &cfg.receivers).unwrap();
    }
    let db_s = path_str(&db);
    let out = diverwatch_ok(&["alerts", "history", "--db", db_s]);
    assert!(out.contains("auv1/0/stopped/74100000000") && out.contains("sam") && out.contains("74.1"), "{out}");
    let out = diverwatch_ok(&["alerts", "history", "--db", db_s, "--json"]);
    let v: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    assert_eq!(v["ack_requested"]["by"], "sam");
    assert!(diverwatch_ok(&["alerts", "history", "--db", db_s, "--robot", "auv2"]).contains("0 alert(s)"));
    let out = diverwatch_ok(&["alerts", "acks", "--db", db_s]);
    assert!(out.contains("auv1/0/stopped/74100000000"), "{out}");
    let out = diverwatch_ok(&["alerts", "deliveries", "--db", db_s, "--webhooks", path_str(&hooks), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["receivers"][0]["name"], "ops");
    assert_eq!(v["receivers"][0]["pending"], 2, "trigger and acknowledge queued");
    assert!(!out.contains("secret/path") && !out.contains("0123456789abcdef"), "no secrets or URL paths: {out}");

    let err = diverwatch_err(&["alerts", "history", "--db", path_str(&dir.path().join("nope.db"))]);
    assert!(err.contains("nope.db") && err.contains("no such file"), "{err}");
}

#[test]
fn alerts_check_validates_a_webhook_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("hooks.toml");
    std::fs::write(&good, "[[receiver]]\nname = \"pd\"\nkind = \"pagerduty\"\nrouting_key = \"k\"\n").unwrap();
    let out = diverwatch_ok(&["alerts", "check", path_str(&good)]);
    assert!(out.contains("1 receiver(s)") && out.contains("https://events.pagerduty.com/"), "{out}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[[receiver]]\nname = \"ops\"\nkind = \"generic\"\nurl = \"http://x/\"\n").unwrap();
    let err = diverwatch_err(&["alerts", "check", path_str(&bad)]);
    assert!(err.contains("bad.toml") && err.contains("needs `secret`"), "{err}");
}
