//! Issue 14, over real Zenoh on loopback (a router of ours, multicast scouting off, every stage a
//! process of the real binary): heartbeats are judged per robot, so one robot's live features
//! stage no longer hides another robot's dead one; and a stage started before its router waits
//! for it instead of exiting; and on the shipped secure router file
//! (`deploy/zenoh/topside-router-secure.json5`: mutual TLS with certificates from the shipped
//! `make-certs.sh`, usrpwd authentication, access control by user name) a node without
//! credentials, with a wrong password, with a certificate of another CA or over plain TCP opens
//! no session, and a node holding another robot's credentials cannot publish this robot's
//! alerts, acknowledgements, states or heartbeats (the router drops them), while each node's own
//! messages still flow.

mod support;
use support::procs::*;
use support::*;

use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_proto::{Alert, AlertKind, AlertStatus, DiverState, DiverStateKind, Heartbeat, KeyExpr, Topic};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const A: &str = "auv-a";
const B: &str = "auv-b";

/// Waits until every (robot, stage) in `want` has sent a heartbeat.
async fn wait_for(sub: &diverwatch_node::Subscription, want: &[(&str, &str)], within: Duration) {
    let mut seen = BTreeSet::new();
    let t0 = Instant::now();
    while !want.iter().all(|(r, s)| seen.contains(&(r.to_string(), s.to_string()))) {
        let left = within.checked_sub(t0.elapsed()).unwrap_or_else(|| panic!("stages not up: saw {seen:?}, wanted {want:?}"));
        if let Ok(Some(m)) = tokio::time::timeout(left, sub.recv::<Heartbeat>()).await
            && let Topic::Health { stage } = m.key.topic
        {
            seen.insert((m.key.robot, stage));
        }
    }
}

/// Two robots, each with its own features stage, one classify stage serving both under a shared
/// name, one monitor. Robot B's features stage is killed while robot A's runs on: B's divers turn
/// STALE with a `pipeline_stale` alert naming B's stage; A's divers do not.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_features_stage_of_one_robot_makes_only_that_robots_divers_stale() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--divers", "2", "--duration", "120", "--out", path_str(&dive)]);
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let states = test.subscribe(&KeyExpr::any_diver("state")).await.unwrap();
    let alerts = test.subscribe("diverwatch/*/alert").await.unwrap();
    let model = repo("models/default/cnn_cw-trans");
    let c = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(c.iter()).map(|s| s.to_string()).collect() };
    for (name, args) in [
        ("monitor", with(&["monitor", "--robot", "topside", "--shared-robot", "topside"])),
        ("classify", with(&["classify", "--robot", "topside", "--model", path_str(&model)])),
        ("features-a", with(&["imu", "--robot", A, "--layout", "trans"])),
        ("features-b", with(&["imu", "--robot", B, "--layout", "trans"])),
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        children.spawn(name, &args);
    }
    wait_for(&health, &[("topside", "monitor"), ("topside", "classify"), (A, "features"), (B, "features")], Duration::from_secs(90)).await;
    // One recording, played in real time as two robots.
    for robot in [A, B] {
        let args = with(&["source", "--recording", path_str(&dive), "--as-robot", robot]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        children.spawn(&format!("source-{robot}"), &args);
    }

    // Both robots' divers are judged: predictions flow for both.
    let mut judged = BTreeSet::new();
    tokio::time::timeout(Duration::from_secs(60), async {
        while judged.len() < 2 {
            let m = states.recv::<DiverState>().await.expect("test session open");
            assert_ne!(m.msg.state, DiverStateKind::Stale, "STALE with every stage alive: {:?} {:?}", m.key, m.msg);
            if matches!(m.msg.state, DiverStateKind::Swimming | DiverStateKind::NotSwimming) {
                judged.insert(m.key.robot);
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("both robots' divers judged while the pipelines are whole; judged: {judged:?}"));

    let pid = children.get("features-b").id().to_string();
    assert!(Command::new("kill").args(["-KILL", &pid]).status().unwrap().success());
    let killed = Instant::now();

    // Watch for 4 s past B's stale (more than twice the 1.5 s silence the monitor allows).
    let mut stale: BTreeMap<(String, u32), String> = BTreeMap::new();
    let mut stale_alerts: BTreeMap<String, Vec<Alert>> = BTreeMap::new();
    let mut b_stale_at = None;
    let mut a_states = 0;
    while b_stale_at.is_none_or(|t: Instant| t.elapsed() < Duration::from_secs(4)) {
        assert!(killed.elapsed() < Duration::from_secs(20), "no STALE state of {B} within 20 s of killing its features stage");
        tokio::select! {
            Some(m) = states.recv::<DiverState>() => {
                if m.key.robot == A {
                    a_states += 1;
                }
                if m.msg.state == DiverStateKind::Stale {
                    let Topic::State { track } = m.key.topic else { unreachable!() };
                    stale.insert((m.key.robot.clone(), track), m.msg.reason.clone());
                    if m.key.robot == B && b_stale_at.is_none() {
                        b_stale_at = Some(Instant::now());
                    }
                }
            }
            Some(m) = alerts.recv::<Alert>() => {
                if m.msg.kind == AlertKind::PipelineStale && m.msg.status == AlertStatus::Raised {
                    stale_alerts.entry(m.key.robot.clone()).or_default().push(m.msg);
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
    let b_after = b_stale_at.map(|t| t.duration_since(killed));
    eprintln!("{B} STALE {b_after:?} after the kill; stale: {stale:?}; alerts: {stale_alerts:?}");
    assert!(b_after.is_some_and(|d| d <= Duration::from_secs(3)), "STALE only {b_after:?} after the kill");
    for ((robot, track), reason) in &stale {
        assert_eq!(robot, B, "diver {track} of {robot} turned STALE though only {B}'s features stage died: {reason}");
        assert!(reason.contains(&format!("features stage of {B}")), "the reason names the robot's stage: {reason}");
    }
    let b_alerts = stale_alerts.get(B).map_or(0, Vec::len);
    assert!(b_alerts >= 1, "no pipeline_stale alert for {B}: {stale_alerts:?}");
    assert!(!stale_alerts.contains_key(A), "pipeline_stale alert for {A}: {stale_alerts:?}");
    assert!(a_states > 0, "{A}'s divers still reported (states every second)");
    assert!(children.get("monitor").try_wait().unwrap().is_none(), "the monitor lives on");
    test.close().await;
}

/// A stage started before its router keeps trying (saying so) and works once the router is up,
/// 1.5 s later; with no router at all it gives up after its bound with the endpoint named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stage_started_before_its_router_joins_it_when_it_comes_up() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    children.spawn("features", &["imu", "--mode", "client", "--connect", &ep]);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(children.get("features").try_wait().unwrap().is_none(), "the stage exited before its router came up");
    children.spawn("router", &["router", "--listen", &ep]);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/features").await.unwrap();
    wait_for_stages(&health, &["features"], Duration::from_secs(30)).await;
    let status = children.terminate("features", Duration::from_secs(20));
    assert!(status.success(), "features exited with {status}");
    let log = std::fs::read_to_string(dir.path().join("features.log")).unwrap();
    assert!(log.contains(&format!("cannot join the zenoh network through {ep} yet")) && log.contains("retrying"), "each retry is said: {log}");
    test.close().await;

    // Nobody listens here: a clear error naming the endpoint, after the bound, not before.
    let nobody = format!("tcp/127.0.0.1:{}", free_port());
    let t0 = Instant::now();
    let err = diverwatch_err(&["imu", "--mode", "client", "--connect", &nobody, "--connect-retry-s", "2"]);
    let took = t0.elapsed();
    assert!(err.contains(&nobody) && err.contains("still failing after"), "{err}");
    assert!(took >= Duration::from_millis(1500) && took < Duration::from_secs(15), "gave up after {took:?}");
    let err = diverwatch_err(&["imu", "--mode", "client", "--connect", &nobody, "--connect-retry-s=-1"]);
    assert!(err.contains("--connect-retry-s"), "{err}");
}

/// `text` with `from` replaced by `to`, failing when the shipped file no longer holds `from`
/// (the test must not silently test another file than the one shipped).
fn patched(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "the shipped file no longer contains {from:?}");
    text.replace(from, to)
}

/// Certificates made by the shipped script into `dir/<name>`: a CA, the router's for 127.0.0.1,
/// and the three nodes'.
fn make_certs(dir: &Path, name: &str) -> PathBuf {
    let certs = dir.join(name);
    let ok = Command::new("bash")
        .arg(deploy("zenoh/make-certs.sh"))
        .args([path_str(&certs), "127.0.0.1", "auv-1", "auv-2", "topside"])
        .status()
        .expect("cannot run deploy/zenoh/make-certs.sh")
        .success();
    assert!(ok, "deploy/zenoh/make-certs.sh failed");
    certs
}

/// The shipped router file with its credentials file and certificates in `dir` (user:password
/// per line; `dir/certs` from the shipped script).
fn start_secure_router(children: &mut Children, dir: &Path) -> String {
    let creds = dir.join("credentials.txt");
    std::fs::write(&creds, "auv-1:pw-auv-1\nauv-2:pw-auv-2\ntopside:pw-topside\n").expect("cannot write the credentials file");
    let certs = make_certs(dir, "certs");
    let shipped = std::fs::read_to_string(deploy("zenoh/topside-router-secure.json5")).expect("the shipped secure router file");
    let text = patched(&shipped, "dictionary_file: \"credentials.txt\"", &format!("dictionary_file: {:?}", creds.display().to_string()));
    let text = patched(&text, "\"certs/", &format!("\"{}/", certs.display()));
    let file = dir.join("router.json5");
    std::fs::write(&file, text).expect("cannot write the router file");
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    children.spawn("router", &["router", "--zenoh-config", path_str(&file), "--listen", &ep]);
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "secure router did not listen on {ep}");
        std::thread::sleep(Duration::from_millis(50));
    }
    ep
}

/// The shipped robot client file with `user` and `password` in place of auv-1's, and `user`'s
/// certificate from `dir/certs`.
fn client_file(dir: &Path, user: &str, password: &str) -> PathBuf {
    client_file_with(dir, user, password, "certs", user)
}

/// The same with the certificate and key of node `cert` from `dir/<certs>` (the CA it trusts
/// stays the deployment's, `dir/certs/ca.crt`).
fn client_file_with(dir: &Path, user: &str, password: &str, certs: &str, cert: &str) -> PathBuf {
    let shipped = std::fs::read_to_string(deploy("zenoh/robot-client-secure.json5")).expect("the shipped secure client file");
    let text = patched(&shipped, "user: \"auv-1\", password: \"change-me-auv-1\"", &format!("user: {user:?}, password: {password:?}"));
    let text = patched(&text, "\"certs/ca.crt\"", &format!("{:?}", dir.join("certs/ca.crt").display().to_string()));
    let text = patched(&text, "certs/auv-1.", &format!("certs/{cert}."));
    let text = patched(&text, "\"certs/", &format!("\"{}/", dir.join(certs).display()));
    let file = dir.join(format!("client-{user}-{password}-{certs}-{cert}.json5"));
    std::fs::write(&file, text).expect("cannot write the client file");
    file
}

async fn open(ep: &str, file: Option<&Path>, robot: &str) -> Result<Node, String> {
    let cfg = NodeConfig { mode: Mode::Client, connect: vec![ep.to_string()], ..NodeConfig::default() };
    Node::open_from(&cfg, file, robot, "test").await.map_err(|e| e.to_string())
}

/// Opens a node with credentials, retried for a while: on a loaded machine the router may accept
/// TCP before its Zenoh transport answers.
async fn open_retrying(ep: &str, file: &Path, robot: &str) -> Node {
    let t0 = Instant::now();
    loop {
        match open(ep, Some(file), robot).await {
            Ok(n) => return n,
            Err(e) if t0.elapsed() < Duration::from_secs(20) => {
                eprintln!("{robot}: {e}; retrying");
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            Err(e) => panic!("{robot} cannot join the secure router at {ep}: {e}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_robots_own_credentials_publish_its_alerts_acks_and_heartbeats() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_secure_router(&mut children, dir.path());
    let topside = open_retrying(&ep, &client_file(dir.path(), "topside", "pw-topside"), "topside").await;
    let auv1 = open_retrying(&ep, &client_file(dir.path(), "auv-1", "pw-auv-1"), "auv-1").await;
    let auv2 = open_retrying(&ep, &client_file(dir.path(), "auv-2", "pw-auv-2"), "auv-2").await;
    // The robot's monitor: a session of its own with the robot's credentials (a session's own
    // publications reach its own subscribers without the router, so it cannot be `auv1`).
    let auv1_monitor = open_retrying(&ep, &client_file(dir.path(), "auv-1", "pw-auv-1"), "auv-1").await;

    // No credentials, or a wrong password: no session at all.
    let anonymous = open(&ep, None, "auv-1").await;
    assert!(anonymous.is_err(), "a node without credentials opened a session on the secure router");
    let wrong = open(&ep, Some(&client_file(dir.path(), "auv-1", "guessed")), "auv-1").await;
    assert!(wrong.is_err(), "a node with a wrong password opened a session on the secure router");
    // The right password with a certificate another CA signed (the node itself trusting the
    // router), or over plain TCP: none either.
    make_certs(dir.path(), "rogue");
    let rogue = open(&ep, Some(&client_file_with(dir.path(), "auv-1", "pw-auv-1", "rogue", "auv-1")), "auv-1").await;
    assert!(rogue.as_ref().is_err_and(|e| !e.contains("No such file")), "a node with a certificate of another CA opened a session: {:?}", rogue.map(|_| ()));
    let plain = open(&ep.replace("tls/", "tcp/"), Some(&client_file(dir.path(), "auv-1", "pw-auv-1")), "auv-1").await;
    assert!(plain.is_err(), "a node over plain TCP opened a session on the secure (TLS-only) router");

    // auv-1's password with auv-2's certificate (both genuine): a session, but no subject of the
    // access control matches it (user name and certificate name must both be auv-1's).
    let stolen = open_retrying(&ep, &client_file_with(dir.path(), "auv-1", "pw-auv-1", "certs", "auv-2"), "auv-1").await;

    let watch = topside.subscribe("diverwatch/**").await.unwrap();
    let router_health = topside.subscribe("diverwatch/*/health/router").await.unwrap();
    let robot_view = auv1_monitor.subscribe("diverwatch/*/ack").await.unwrap();
    // Subscriptions reach the router before anything is published.
    tokio::time::sleep(Duration::from_millis(500)).await;

    // (publisher, key): what each publishes, the forgeries and the controls that must pass.
    let sends: [(&Node, &str, &str); 10] = [
        (&auv2, "diverwatch/auv-1/alert", "forged alert"),
        (&stolen, "diverwatch/auv-1/alert", "alert with a stolen password"),
        (&auv2, "diverwatch/auv-1/ack", "forged ack"),
        (&auv2, "diverwatch/auv-1/health/features", "spoofed heartbeat"),
        (&auv2, "diverwatch/auv-1/diver/0/state", "forged state"),
        (&auv1, "diverwatch/auv-1/ack", "robot's own ack"),
        (&auv1, "diverwatch/auv-1/alert", "auv-1 alert"),
        (&auv1, "diverwatch/auv-1/health/features", "auv-1 heartbeat"),
        (&auv2, "diverwatch/auv-2/alert", "auv-2 alert"),
        (&topside, "diverwatch/auv-1/ack", "topside ack"),
    ];
    for (node, key, what) in sends {
        node.publish_raw(key, what.as_bytes().to_vec()).await.unwrap();
    }

    let collect = |sub: diverwatch_node::Subscription| async move {
        let mut got = BTreeSet::new();
        let until = Instant::now() + Duration::from_secs(3);
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            match tokio::time::timeout(left, sub.recv_raw()).await {
                Ok(Some(s)) => {
                    got.insert((s.key, String::from_utf8_lossy(&s.payload).into_owned()));
                }
                Ok(None) | Err(_) => break,
            }
        }
        got
    };
    let seen: BTreeSet<(String, String)> =
        collect(watch).await.into_iter().filter(|(k, _)| !k.contains("/health/") || k.starts_with("diverwatch/auv-1/health")).collect();
    let want: BTreeSet<(String, String)> = [
        ("diverwatch/auv-1/alert", "auv-1 alert"),
        ("diverwatch/auv-1/health/features", "auv-1 heartbeat"),
        ("diverwatch/auv-2/alert", "auv-2 alert"),
        ("diverwatch/auv-1/ack", "topside ack"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    assert_eq!(seen, want, "what the topside saw: forgeries must be dropped, each node's own messages delivered");
    // What the robot's monitor reads: only the topside's acknowledgement, not the other robot's
    // nor one from another stage of the same robot.
    let acks = collect(robot_view).await;
    assert_eq!(acks.into_iter().map(|(_, v)| v).collect::<Vec<_>>(), ["topside ack"]);

    // Refused, and counted: the router reads Zenoh's access-control drops and reports them in its
    // heartbeat (`dropped`), its metrics and its log. Six puts were refused: the five forgeries
    // and the robot's own acknowledgement.
    let t0 = Instant::now();
    let mut dropped = 0;
    while dropped < 6 && t0.elapsed() < Duration::from_secs(20) {
        if let Ok(Some(s)) = tokio::time::timeout(Duration::from_secs(2), router_health.recv_raw()).await {
            let hb: serde_json::Value = serde_json::from_slice(&s.payload).expect("the router's heartbeat is JSON");
            dropped = hb["dropped"].as_u64().expect("a heartbeat has `dropped`");
        }
    }
    let log = std::fs::read_to_string(dir.path().join("router.log")).unwrap_or_default();
    assert_eq!(dropped, 6, "refusals the router's heartbeat counts; its log:\n{log}");
    assert!(log.contains("router: access control refused") && log.contains("put"), "the router's log does not say what it refused:\n{log}");

    topside.close().await;
    auv1.close().await;
    auv1_monitor.close().await;
    auv2.close().await;
    stolen.close().await;
}
