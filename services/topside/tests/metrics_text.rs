//! The topside's whole `GET /metrics`, parsed by a Prometheus text-format parser nobody here
//! wrote: `text_string_to_metric_families` of the PyPI `prometheus-client` package (issue 14:
//! the node's and the server's texts were joined on one line, `... 269.78# HELP ...`, and
//! every scrape failed).

use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_proto::{DiverState, DiverStateKind, Header, KeyExpr, Topic};
use diverwatch_topside::auth::TokenBook;
use diverwatch_topside::{Topside, TopsideConfig};
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

/// Parses stdin, prints one line per family (`name type samples`); a traceback and a non-zero
/// exit on anything it cannot parse.
const PARSE: &str = r#"
import sys
from prometheus_client.parser import text_string_to_metric_families
for f in text_string_to_metric_families(sys.stdin.read()):
    print(f.name, f.type, len(f.samples))
"#;

fn python() -> PathBuf {
    let p = std::env::var_os("DIVERWATCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/diverwatch/venv/bin/python"));
    assert!(p.exists(), "{} is missing: run scripts/setup.sh (or scripts/test.sh) first", p.display());
    p
}

/// `GET path` over plain HTTP/1.1: (head, body).
fn get(addr: std::net::SocketAddr, path: &str) -> (String, String) {
    let mut s = std::net::TcpStream::connect(addr).expect("cannot connect to the topside");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("cannot set the read timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n").expect("cannot send the request");
    let mut raw = String::new();
    s.read_to_string(&mut raw).expect("cannot read the response");
    let (head, body) = raw.split_once("\r\n\r\n").expect("an HTTP response");
    (head.to_string(), body.to_string())
}

/// What the PyPI parser makes of `text`: (`name type samples` lines, or its error).
fn parse(text: &str) -> Result<String, String> {
    let mut py = Command::new(python()).args(["-c", PARSE]).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("python runs");
    py.stdin.take().expect("python has a piped stdin").write_all(text.as_bytes()).expect("cannot write to python");
    let out = py.wait_with_output().expect("python did not finish");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if out.status.success() { Ok(stdout) } else { Err(String::from_utf8_lossy(&out.stderr).into_owned()) }
}

#[test]
fn the_parser_refuses_the_joined_line_of_issue_14() {
    // The test below can fail: the parser is strict about a value followed by text.
    let joined = "# TYPE diverwatch_uptime_seconds gauge\ndiverwatch_uptime_seconds 269.78# HELP diverwatch_topside_clients x\n";
    assert!(parse(joined).is_err());
    assert!(parse("# TYPE diverwatch_uptime_seconds gauge\ndiverwatch_uptime_seconds 269.78\n").is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_whole_metrics_text_parses_with_the_pypi_prometheus_parser() {
    let node = Arc::new(Node::open(&NodeConfig { mode: Mode::Peer, ..NodeConfig::default() }, "topside", "topside").await.unwrap());
    let cfg = TopsideConfig { http: "127.0.0.1:0".parse().unwrap(), tokens: TokenBook::empty(true) };
    let running = Topside::new(cfg, node.clone()).spawn().await.unwrap();
    let addr = running.addr;

    // Samples of two outcomes through the node's own session (delivered locally), so that both
    // halves of the text have labelled series, the latency histogram included.
    let key = KeyExpr::new("auv-m", Topic::State { track: 0 });
    let state = DiverState {
        header: Header { robot: "auv-m".into(), seq: 0, capture_ns: 1_000_000_000 },
        track_id: 0,
        state: DiverStateKind::Swimming,
        since_ns: 0,
        reason: "test".into(),
        recent_predictions: vec![1],
        alert_latched: false,
        evidence: None,
    };
    let scraped = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            node.publish(&key, &state).await.unwrap();
            node.publish_raw(&key.to_string(), b"garbage".to_vec()).await.unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
            let (head, body) = tokio::task::spawn_blocking(move || get(addr, "/metrics")).await.unwrap();
            if body.contains("outcome=\"dropped\"") && body.contains("outcome=\"forwarded\"") && body.contains("hop_latency_seconds_bucket") {
                return (head, body);
            }
        }
    })
    .await;
    let (head, body) = scraped.expect("forwarded and dropped samples counted within 20 s");
    running.stop().await.unwrap();
    if let Ok(node) = Arc::try_unwrap(node) {
        node.close().await;
    }

    assert!(head.to_ascii_lowercase().contains("content-type: text/plain; version=0.0.4"), "{head}");
    let families = parse(&body).unwrap_or_else(|e| panic!("the PyPI parser refused /metrics: {e}\n{body}"));
    for (name, kind) in [
        ("diverwatch_uptime_seconds", "gauge"),
        ("diverwatch_messages_in", "counter"),
        ("diverwatch_messages_dropped", "counter"),
        ("diverwatch_hop_latency_seconds", "histogram"),
        ("diverwatch_topside_samples", "counter"),
        ("diverwatch_topside_clients", "gauge"),
    ] {
        assert!(families.lines().any(|l| l.starts_with(&format!("{name} {kind} "))), "no {kind} {name} in:\n{families}\nfrom:\n{body}");
    }
    // Every sample line of our text became a sample of some family: nothing was swallowed.
    let samples: usize = families.lines().filter_map(|l| l.rsplit(' ').next()?.parse::<usize>().ok()).sum();
    let lines = body.lines().filter(|l| !l.is_empty() && !l.starts_with('#')).count();
    assert_eq!(samples, lines, "{families}\n{body}");
}
