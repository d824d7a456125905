//! `diverwatch topside` as a real server: its own OS process on an ephemeral loopback port,
//! joined to a Zenoh router of ours on 127.0.0.1, talked to over real HTTP. Who may do what
//! (no token, a viewer's token on a write, a forged token), the security headers, and a
//! supervisor's acknowledgement reaching Zenoh as an `AlertAck` and the alert database.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::{Alert, AlertAck, AlertKind, AlertStatus, DiverState, DiverStateKind, Header, KeyExpr, Topic};
use reqwest::StatusCode;
use std::path::Path;
use std::time::{Duration, Instant};

const ALICE: &str = "alice-supervisor-secret-0001";
const BOB: &str = "bob-viewer-secret-000000002";

fn tokens_file(dir: &Path) -> String {
    let p = dir.join("tokens.toml");
    std::fs::write(
        &p,
        format!(
            "[[tokens]]\nname = \"alice\"\nrole = \"supervisor\"\ntoken = \"{ALICE}\"\n\n[[tokens]]\nname = \"bob\"\nrole = \"viewer\"\ntoken = \"{BOB}\"\n"
        ),
    )
    .expect("cannot write the tokens file");
    path_str(&p).to_string()
}

/// Starts a router and `diverwatch topside` (with `extra` flags) on free ports; returns the
/// router endpoint and the topside's base URL once it answers.
async fn start_topside(children: &mut Children, dir: &Path, extra: &[&str]) -> (String, String) {
    let ep = start_router(children);
    let http = format!("127.0.0.1:{}", free_port());
    let tokens = tokens_file(dir);
    let mut args = vec!["topside", "--mode", "client", "--connect", &ep, "--http", &http, "--tokens-file", &tokens, "--robot", "topside-test"];
    args.extend_from_slice(extra);
    children.spawn("topside", &args);
    let base = format!("http://{http}");
    let t0 = Instant::now();
    while !reqwest::get(format!("{base}/healthz")).await.is_ok_and(|r| r.status() == StatusCode::OK) {
        assert!(t0.elapsed() < Duration::from_secs(30), "topside did not answer on {base}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (ep, base)
}

fn state(robot: &str, track: u32, kind: DiverStateKind, latched: bool) -> DiverState {
    DiverState {
        header: Header { robot: robot.into(), seq: 0, capture_ns: 50_000_000_000 },
        track_id: track,
        state: kind,
        since_ns: 45_000_000_000,
        reason: "test".into(),
        recent_predictions: vec![1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0],
        alert_latched: latched,
        evidence: None,
    }
}

/// Publishes `msg` on `key` until the topside's snapshot (read with `token`) shows `needle`.
async fn publish_until_seen<T: serde::Serialize>(node: &diverwatch_node::Node, key: &KeyExpr, msg: &T, base: &str, token: &str, needle: &str) {
    let http = reqwest::Client::new();
    let t0 = Instant::now();
    loop {
        node.publish(key, msg).await.expect("cannot publish");
        let snap = http
            .get(format!("{base}/api/snapshot"))
            .bearer_auth(token)
            .send()
            .await
            .expect("cannot get the snapshot")
            .text()
            .await
            .expect("the snapshot has a text body");
        if snap.contains(needle) {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "the topside never showed {needle}: {snap}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_without_a_token_with_a_viewer_token_on_a_write_or_forged_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let (ep, base) = start_topside(&mut children, dir.path(), &[]).await;
    let http = reqwest::Client::new();
    let ack_body = r#"{"robot":"auv-t","track_id":0}"#;
    let post = |token: Option<&str>| {
        let mut r = http.post(format!("{base}/api/ack")).header("content-type", "application/json").body(ack_body);
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        r.send()
    };

    // Writes: no token 401 (with a Bearer challenge), a viewer 403, forged or malformed 401.
    let r = post(None).await.unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers()["www-authenticate"], "Bearer");
    assert_eq!(post(Some(BOB)).await.unwrap().status(), StatusCode::FORBIDDEN);
    let forged = format!("{}x", &ALICE[..ALICE.len() - 1]);
    assert_eq!(post(Some(&forged)).await.unwrap().status(), StatusCode::UNAUTHORIZED);
    let basic = http.post(format!("{base}/api/ack")).header("authorization", format!("Basic {ALICE}")).body(ack_body).send().await.unwrap();
    assert_eq!(basic.status(), StatusCode::UNAUTHORIZED);
    // A token in the URL is refused even when it is a good one.
    let in_url = http.post(format!("{base}/api/ack?token={ALICE}")).body(ack_body).send().await.unwrap();
    assert_eq!(in_url.status(), StatusCode::BAD_REQUEST);

    // Reads: live data needs a token here (the file does not allow anonymous viewing).
    for path in ["/api/snapshot", "/api/events", "/api/acks"] {
        assert_eq!(http.get(format!("{base}{path}")).send().await.unwrap().status(), StatusCode::UNAUTHORIZED, "{path}");
        assert_eq!(http.get(format!("{base}{path}")).bearer_auth(&forged).send().await.unwrap().status(), StatusCode::UNAUTHORIZED, "{path}");
    }
    assert_eq!(http.get(format!("{base}/api/snapshot")).bearer_auth(BOB).send().await.unwrap().status(), StatusCode::OK);
    let who: serde_json::Value =
        http.get(format!("{base}/api/whoami")).bearer_auth(BOB).send().await.unwrap().text().await.unwrap().parse::<serde_json::Value>().unwrap();
    assert_eq!(who["name"], "bob");
    assert_eq!(who["role"], "viewer");

    // The dashboard itself is public, with the security headers.
    let page = http.get(format!("{base}/")).send().await.unwrap();
    assert_eq!(page.status(), StatusCode::OK);
    let h = page.headers().clone();
    let csp = h["content-security-policy"].to_str().unwrap();
    assert!(csp.contains("default-src 'self'") && csp.contains("script-src 'self'") && !csp.contains("unsafe-inline"), "{csp}");
    assert_eq!(h["x-content-type-options"], "nosniff");
    assert_eq!(h["x-frame-options"], "DENY");
    assert_eq!(h["referrer-policy"], "no-referrer");
    let html = page.text().await.unwrap();
    assert!(html.contains("<script src=\"/app.js\""), "{html}");
    assert!(!html.contains("http://") && !html.contains("https://"), "the page loads nothing from elsewhere");
    let js = http.get(format!("{base}/app.js")).send().await.unwrap();
    assert_eq!(js.headers()["content-type"], "text/javascript; charset=utf-8");

    // A viewer sees the live stream read-only: a state published on Zenoh arrives as an event.
    let node = client(&ep, "test").await;
    let key = KeyExpr::new("auv-t", Topic::State { track: 0 });
    publish_until_seen(&node, &key, &state("auv-t", 0, DiverStateKind::Swimming, false), &base, BOB, "\"robot\":\"auv-t\"").await;
    let mut events = http.get(format!("{base}/api/events")).bearer_auth(BOB).send().await.unwrap();
    assert_eq!(events.headers()["content-type"], "text/event-stream");
    let got = tokio::time::timeout(Duration::from_secs(10), async {
        let mut buf = String::new();
        loop {
            node.publish(&key, &state("auv-t", 0, DiverStateKind::NotSwimming, true)).await.unwrap();
            if let Ok(Some(c)) = tokio::time::timeout(Duration::from_millis(300), events.chunk()).await.unwrap() {
                buf.push_str(&String::from_utf8_lossy(&c));
                if buf.contains("NOT_SWIMMING") {
                    return buf;
                }
            }
        }
    })
    .await
    .expect("a state event within 10 s");
    assert!(got.contains("data: {") && got.contains("\"topic\":\"state\""), "{got}");

    // The refusals are counted; /healthz and /metrics need no token.
    let metrics = http.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    for reason in ["missing", "forbidden", "unknown", "malformed", "token_in_url"] {
        assert!(metrics.contains(&format!("diverwatch_topside_refused_requests_total{{reason=\"{reason}\"}}")), "{reason}: {metrics}");
    }
    assert!(metrics.contains("diverwatch_topside_clients 1"), "{metrics}");
    node.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_supervisor_ack_publishes_an_alert_ack_on_zenoh_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("topside.db");
    let mut children = Children::new(dir.path());
    let (ep, base) = start_topside(&mut children, dir.path(), &["--db", path_str(&db)]).await;
    let http = reqwest::Client::new();
    let node = client(&ep, "test").await;
    let acks = node.subscribe("diverwatch/*/ack").await.unwrap();

    // The robot raises an alert for diver 1; the topside hears it.
    let alert = Alert {
        header: Header { robot: "auv-t".into(), seq: 0, capture_ns: 50_000_000_000 },
        alert_id: "auv-t/1/stopped/49000000000".into(),
        track_id: 1,
        kind: AlertKind::Stopped,
        status: AlertStatus::Raised,
        raised_ns: 49_000_000_000,
        reason: "the diver stopped".into(),
        by: None,
        evidence: None,
    };
    publish_until_seen(&node, &KeyExpr::new("auv-t", Topic::Alert), &alert, &base, BOB, "auv-t/1/stopped/49000000000").await;

    // An ack for a robot nobody has heard of is refused: the server never invents keys.
    let r = http.post(format!("{base}/api/ack")).bearer_auth(ALICE).body(r#"{"robot":"ghost","track_id":1}"#).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    let r = http.post(format!("{base}/api/ack")).bearer_auth(ALICE).body(r#"{"robot":"auv-t"}"#).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);

    let r = http.post(format!("{base}/api/ack")).bearer_auth(ALICE).body(r#"{"robot":"auv-t","track_id":1}"#).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::ACCEPTED);
    let body: serde_json::Value = r.text().await.unwrap().parse::<serde_json::Value>().unwrap();
    assert_eq!(body["published_on"], "diverwatch/auv-t/ack");
    assert_eq!(body["ack"]["by"], "alice");
    assert_eq!(body["ack"]["alert_ids"][0], "auv-t/1/stopped/49000000000");

    let m = tokio::time::timeout(Duration::from_secs(10), acks.recv::<AlertAck>()).await.expect("an AlertAck within 10 s").unwrap();
    assert_eq!(m.key, KeyExpr::new("auv-t", Topic::Ack));
    let ack: AlertAck = m.msg;
    assert_eq!(ack.by, "alice");
    assert_eq!(ack.track_id, 1);
    assert_eq!(ack.kind, None);
    assert_eq!(ack.header.robot, "auv-t");
    assert_eq!(ack.header.capture_ns, 50_000_000_000, "stamped on the robot's clock");

    // Recorded: in the topside's list and in the SQLite alert store.
    let list: serde_json::Value =
        http.get(format!("{base}/api/acks")).bearer_auth(BOB).send().await.unwrap().text().await.unwrap().parse::<serde_json::Value>().unwrap();
    assert_eq!(list["acks"][0]["by"], "alice", "{list}");
    assert_eq!(list["acks"][0]["track_id"], 1);
    let store = diverwatch_alerts::AlertStore::open(&db).unwrap();
    let recorded = store.ack_requests(Some("auv-t"), 10).unwrap();
    assert_eq!(recorded.len(), 1, "{recorded:?}");
    assert_eq!(recorded[0].by, "alice");
    assert_eq!(recorded[0].matched, vec!["auv-t/1/stopped/49000000000".to_string()]);
    // The alert history came through the topside too, and is served behind the view check.
    let hist = http.get(format!("{base}/api/alerts")).send().await.unwrap();
    assert_eq!(hist.status(), StatusCode::UNAUTHORIZED);
    let hist: serde_json::Value =
        http.get(format!("{base}/api/alerts")).bearer_auth(BOB).send().await.unwrap().text().await.unwrap().parse::<serde_json::Value>().unwrap();
    assert_eq!(hist["alerts"][0]["alert_id"], "auv-t/1/stopped/49000000000", "{hist}");
    node.close().await;
}

/// Is the server's end of `s` closed (end of file or reset), without waiting?
fn closed_by_server(s: &std::net::TcpStream) -> bool {
    use std::io::Read;
    s.set_nonblocking(true).expect("cannot make a socket non-blocking");
    let mut b = [0u8; 64];
    let mut r = s;
    match r.read(&mut b) {
        Ok(0) => true,
        Ok(_) => false,
        Err(e) => e.kind() != std::io::ErrorKind::WouldBlock,
    }
}

/// Issue 14: a socket opened and left idle, or sending half a request's headers, is closed after
/// the header timeout; a connection beyond the cap is closed at once and counted; a browser's
/// event stream outlives the timeout; once the idle ones are gone the server answers again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_and_excess_connections_are_closed_and_counted_while_event_streams_live() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let (_ep, base) = start_topside(&mut children, dir.path(), &["--max-connections", "20", "--header-timeout-s", "4"]).await;
    let addr = base.trim_start_matches("http://").to_string();
    let mut events = reqwest::Client::new().get(format!("{base}/api/events")).bearer_auth(BOB).send().await.unwrap();
    assert_eq!(events.status(), StatusCode::OK);

    let mut idle: Vec<std::net::TcpStream> = (0..30).map(|_| std::net::TcpStream::connect(&addr).expect("cannot connect")).collect();
    for s in &mut idle[..5] {
        s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n").expect("cannot write half a request");
    }
    // Those beyond the cap are closed at once: well before the header timeout (4 s) closes the
    // others. Polled, so that a loaded machine only makes it slower.
    let t0 = Instant::now();
    let mut refused = 0;
    while t0.elapsed() < Duration::from_millis(2500) {
        tokio::time::sleep(Duration::from_millis(200)).await;
        refused = idle.iter().filter(|s| closed_by_server(s)).count();
        if refused >= 11 {
            break;
        }
    }
    // 20 places, one the event stream's: at least 11 of the 30 had none.
    assert!(refused >= 11, "only {refused} of 30 connections beyond a cap of 20 were closed at once");
    assert!(refused < 30, "every connection was closed at once");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(idle.iter().filter(|s| closed_by_server(s)).count(), refused, "more closed before the header timeout");

    let mut open: Vec<usize> = (0..idle.len()).collect();
    while !open.is_empty() && t0.elapsed() < Duration::from_secs(20) {
        tokio::time::sleep(Duration::from_millis(250)).await;
        open.retain(|&i| !closed_by_server(&idle[i]));
    }
    assert!(open.is_empty(), "idle connections still open 20 s after connecting with a 4 s header timeout: {open:?}");
    assert!(t0.elapsed() >= Duration::from_secs(3), "idle connections were closed before their header timeout");
    // The event stream lives on: its events (the greeting first) and then no end of its body.
    loop {
        match tokio::time::timeout(Duration::from_millis(300), events.chunk()).await {
            Err(_) => break,
            Ok(Ok(Some(_))) => {}
            Ok(end) => panic!("the event stream ended: {end:?}"),
        }
    }

    let text = reqwest::get(format!("{base}/metrics")).await.unwrap().text().await.unwrap();
    let counted = format!("diverwatch_topside_refused_requests_total{{reason=\"connection_limit\"}} {refused}");
    assert!(text.contains(&counted), "want `{counted}` in /metrics:\n{text}");
    assert!(text.contains("diverwatch_topside_clients 1"), "the event stream's browser is not counted as connected:\n{text}");
    let err = diverwatch_err(&["topside", "--max-connections", "0"]);
    assert!(err.contains("--max-connections"), "{err}");
    let err = diverwatch_err(&["topside", "--header-timeout-s=0"]);
    assert!(err.contains("--header-timeout-s"), "{err}");
}
