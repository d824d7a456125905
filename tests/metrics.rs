//! Prometheus metrics and per-hop latency of a real stage: `diverwatch imu --metrics` on an
//! ephemeral port behind a router of ours on loopback, garbage published on its input key by a
//! test Zenoh client, `/metrics` scraped over real HTTP.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::{Heartbeat, KeyExpr, Topic};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_raises_the_dropped_counter_on_metrics_and_hops_are_timed() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    children.spawn("features", &["imu", "--mode", "client", "--connect", &ep, "--metrics", "127.0.0.1:0"]);
    let addr = metrics_addr(&dir.path().join("features.log"), Duration::from_secs(60));

    let (status, headers, body) = http_get(&addr, "/metrics");
    assert!(status.contains("200"), "{status}");
    assert!(headers.contains("content-type: text/plain; version=0.0.4"), "{headers}");
    let uptime_series = r#"diverwatch_uptime_seconds{robot="sim-auv",stage="features"}"#;
    assert!(body.lines().any(|l| l.starts_with(uptime_series)), "{body}");
    let (status, _, _) = http_get(&addr, "/nothing");
    assert!(status.contains("404"), "{status}");

    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/features").await.unwrap();
    wait_for_stages(&health, &["features"], Duration::from_secs(60)).await;

    let key = KeyExpr::new("sim-auv", Topic::Pose3d { track: 0 }).to_string();
    let dropped_series = r#"diverwatch_messages_dropped_total{robot="sim-auv",stage="features",kind="pose3d"}"#;
    let in_series = r#"diverwatch_messages_in_total{robot="sim-auv",stage="features",kind="pose3d"}"#;
    let t0 = Instant::now();
    let body = loop {
        for g in [&b"\xff\xfe not json"[..], b"{\"header\": 1}", b"[]"] {
            test.publish_raw(&key, g.to_vec()).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        let (_, _, body) = http_get(&addr, "/metrics");
        if sample(&body, dropped_series) >= 3.0 {
            break body;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "dropped never reached 3:\n{body}");
    };
    assert!(sample(&body, in_series) >= sample(&body, dropped_series), "{body}");
    assert_eq!(sample(&body, r#"diverwatch_messages_out_total{robot="sim-auv",stage="features",kind="imu"}"#), 0.0, "garbage made windows");
    // Every garbage sample was timestamped by the test client: its hop is in the histogram.
    let hop_count = sample(&body, r#"diverwatch_hop_latency_seconds_count{robot="sim-auv",stage="features",kind="pose3d"}"#);
    assert!(hop_count >= 3.0, "{body}");
    let uptime = sample(&body, uptime_series);
    assert!(uptime > 0.0, "{body}");

    // The heartbeat carries the same hops: a period with samples has 0 < p50 <= p99, loopback
    // well under a second, and a rate in.
    let t0 = Instant::now();
    let hb: Heartbeat = loop {
        test.publish_raw(&key, b"garbage".to_vec()).await.unwrap();
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(1500), health.recv::<Heartbeat>()).await
            && m.msg.latency_samples > 0
        {
            break m.msg;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no heartbeat with timed hops");
    };
    assert!(hb.latency_ms_p50 > 0.0 && hb.latency_ms_p50 <= hb.latency_ms_p99 && hb.latency_ms_p99 < 1000.0, "{hb:?}");
    assert!(hb.rate_in_hz > 0.0 && hb.dropped >= 3, "{hb:?}");

    assert!(children.get("features").try_wait().unwrap().is_none(), "the features stage died on garbage");
    let (status, _, later) = http_get(&addr, "/metrics");
    assert!(status.contains("200") && sample(&later, uptime_series) > uptime, "uptime moves on");
    test.close().await;
    let status = children.terminate("features", Duration::from_secs(20));
    assert!(status.success(), "features exited with {status}");
}

#[test]
fn a_metrics_address_in_use_is_a_clear_error() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let err = diverwatch_err(&["monitor", "--metrics", &addr]);
    assert!(err.contains(&addr) && err.contains("metrics"), "{err}");
    let err = diverwatch_err(&["monitor", "--metrics", "not-an-address"]);
    assert!(err.contains("--metrics"), "{err}");
}
