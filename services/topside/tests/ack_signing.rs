//! A supervisor's acknowledgement leaves the topside signed with the robot's key, and the
//! robot-side verifier (`diverwatch_node::ack_auth::AckVerifier`) accepts it once; the same
//! bytes replayed, an unsigned ack and one from a topside without the key are refused. A
//! request without a supervisor's token is refused before its body is read.

use diverwatch_node::ack_auth::{AckBounds, AckKeys, AckVerifier};
use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_proto::{AlertAck, DiverState, DiverStateKind, Header, KeyExpr, Topic};
use diverwatch_topside::auth::{Role, TokenBook};
use diverwatch_topside::{Topside, TopsideConfig};
use std::io::{Read, Write};
use std::sync::Arc;
use std::time::Duration;

const ALICE: &str = "alice-supervisor-token-0123456789";
const KEYS: &str = "[robots.auv-s]\nkey = \"5e1f0a3b7c9d2e4f60718293a4b5c6d7e8f90a1b2c3d4e5f60718293a4b5c6d7\"\n";

fn post_ack(addr: std::net::SocketAddr, body: &str) -> (String, String) {
    let mut s = std::net::TcpStream::connect(addr).expect("cannot connect to the topside");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("cannot set the read timeout");
    write!(
        s,
        "POST /api/ack HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {ALICE}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .expect("cannot send the ack");
    let mut raw = String::new();
    s.read_to_string(&mut raw).expect("cannot read the response");
    let (head, body) = raw.split_once("\r\n\r\n").expect("an HTTP response");
    (head.to_string(), body.to_string())
}

async fn topside(keys: Option<AckKeys>) -> (Arc<Node>, diverwatch_topside::Running) {
    let node =
        Arc::new(Node::open(&NodeConfig { mode: Mode::Peer, ..NodeConfig::default() }, "topside", "topside").await.expect("cannot open the topside node"));
    let mut tokens = TokenBook::empty(false);
    tokens.insert("alice", Role::Supervisor, ALICE);
    let mut t = Topside::new(TopsideConfig { http: "127.0.0.1:0".parse().expect("a socket address"), tokens }, node.clone());
    if let Some(k) = keys {
        t = t.ack_keys(k);
    }
    (node.clone(), t.spawn().await.expect("cannot start the topside"))
}

/// Makes the robot known to the topside (its state arrives), then acknowledges diver 2 and
/// returns the `AlertAck` that went out on Zenoh, with the HTTP answer.
async fn acknowledge(node: &Node, addr: std::net::SocketAddr) -> (AlertAck, String) {
    let acks = node.subscribe("diverwatch/*/ack").await.expect("cannot subscribe to acks");
    let state = DiverState {
        header: Header { robot: "auv-s".into(), seq: 0, capture_ns: 70_000_000_000 },
        track_id: 2,
        state: DiverStateKind::NotSwimming,
        since_ns: 60_000_000_000,
        reason: "stopped".into(),
        recent_predictions: vec![0],
        alert_latched: true,
        evidence: None,
    };
    let body = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            node.publish(&KeyExpr::new("auv-s", Topic::State { track: 2 }), &state).await.expect("cannot publish the state");
            tokio::time::sleep(Duration::from_millis(100)).await;
            let (head, body) =
                tokio::task::spawn_blocking(move || post_ack(addr, r#"{"robot":"auv-s","track_id":2}"#)).await.expect("the ack request panicked");
            if head.starts_with("HTTP/1.1 202") {
                return body;
            }
        }
    })
    .await
    .expect("the topside accepts the ack once it knows the robot");
    let m = tokio::time::timeout(Duration::from_secs(10), acks.recv::<AlertAck>()).await.expect("an AlertAck on Zenoh").expect("the ack subscription ended");
    (m.msg, body)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_topside_signs_acks_the_robot_verifies_once() {
    let keys = AckKeys::from_toml(KEYS).unwrap();
    let (node, running) = topside(Some(keys.clone())).await;
    let (ack, body) = acknowledge(&node, running.addr).await;
    assert!(body.contains("\"signed\":true"), "{body}");
    assert_eq!(ack.by, "alice");
    assert!(ack.signature.is_some(), "{ack:?}");
    let mut v = AckVerifier::new(keys.clone(), AckBounds::default());
    let now = ack.header.capture_ns;
    assert_eq!(v.verify("auv-s", &ack, now), Ok(()));
    assert_eq!(v.verify("auv-s", &ack, now).map_err(|e| e.reason()), Err("replayed"));
    let mut forged = ack.clone();
    forged.by = "mallory".into();
    assert_eq!(v.verify("auv-s", &forged, now).map_err(|e| e.reason()), Err("bad_signature"));
    forged.signature = None;
    assert_eq!(v.verify("auv-s", &forged, now).map_err(|e| e.reason()), Err("unsigned"));
    running.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_topside_without_the_key_sends_unsigned_acks_that_the_robot_refuses() {
    let (node, running) = topside(None).await;
    let (ack, body) = acknowledge(&node, running.addr).await;
    assert!(body.contains("\"signed\":false"), "{body}");
    assert_eq!(ack.signature, None);
    let mut v = AckVerifier::new(AckKeys::from_toml(KEYS).unwrap(), AckBounds::default());
    assert_eq!(v.verify("auv-s", &ack, ack.header.capture_ns).map_err(|e| e.reason()), Err("unsigned"));
    running.stop().await.unwrap();
}

/// Issue 14: the body was read before the token was checked, so a stranger could hold a
/// connection (and a body's worth of memory) by announcing a body and never sending it. Now the
/// refusal comes at once, with the body still unsent.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_ack_without_a_token_is_refused_before_its_body_is_read() {
    let (node, running) = topside(None).await;
    let addr = running.addr;
    let answer = tokio::task::spawn_blocking(move || {
        let mut s = std::net::TcpStream::connect(addr).expect("cannot connect to the topside");
        s.set_read_timeout(Some(Duration::from_secs(10))).expect("cannot set the read timeout");
        // Headers only: 9000 bytes announced, none sent, the connection left open.
        write!(s, "POST /api/ack HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\nContent-Length: 9000\r\n\r\n").expect("cannot send the headers");
        let mut buf = [0u8; 512];
        let n = s.read(&mut buf).expect("no answer within 10 s while the body was unsent: the body is read before the token is checked");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    })
    .await
    .expect("the client thread");
    assert!(answer.starts_with("HTTP/1.1 401"), "{answer}");
    running.stop().await.expect("the topside stops");
    if let Ok(node) = Arc::try_unwrap(node) {
        node.close().await;
    }
}
