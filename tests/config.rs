//! The deployment files through the real binary: the shipped `deploy/diverwatch.example.toml`
//! (robot, mode and per-stage metrics from the file, flags over it), bad configuration files,
//! the Zenoh JSON5 files of `deploy/zenoh/` for a router and its clients and peers, and the
//! systemd units naming real subcommands.

mod support;
use support::procs::*;
use support::*;

use diverwatch_proto::Heartbeat;
use std::path::PathBuf;
use std::time::Duration;

/// The body of `GET /metrics` on `addr`, which must answer 200.
fn http_get_ok(addr: &str) -> String {
    let (status, _, body) = http_get(addr, "/metrics");
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_example_file_configures_a_stage_and_flags_override_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let example = deploy("diverwatch.example.toml");
    // The example's mode (client) and robot (auv-1) apply; its connect endpoint and the
    // monitor's fixed metrics port are replaced by flags, so the test runs anywhere.
    children.spawn("monitor", &["monitor", "--config", path_str(&example), "--connect", &ep, "--metrics", "127.0.0.1:0"]);

    // A file of our own: robot and the features stage's metrics port from it, robot
    // overridden by the flag.
    let port = free_port();
    let own = dir.path().join("own.toml");
    std::fs::write(&own, format!("[node]\nmode = \"client\"\nrobot = \"from-file\"\nconnect = [\"{ep}\"]\n\n[imu.node]\nmetrics = \"127.0.0.1:{port}\"\n"))
        .unwrap();
    children.spawn("features", &["imu", "--config", path_str(&own), "--robot", "from-flag"]);

    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let mut keys = std::collections::BTreeSet::new();
    let t0 = std::time::Instant::now();
    while !(keys.contains("diverwatch/auv-1/health/monitor") && keys.contains("diverwatch/from-flag/health/features")) {
        assert!(t0.elapsed() < Duration::from_secs(60), "heartbeats seen: {keys:?}");
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(1), health.recv::<Heartbeat>()).await {
            keys.insert(m.key.to_string());
        }
    }
    assert!(!keys.iter().any(|k| k.contains("from-file")), "the --robot flag must override the file: {keys:?}");
    let body = http_get_ok(&format!("127.0.0.1:{port}"));
    assert!(body.contains(r#"stage="features""#) && body.contains(r#"robot="from-flag""#), "{body}");
    test.close().await;
    for name in ["monitor", "features"] {
        let status = children.terminate(name, Duration::from_secs(20));
        assert!(status.success(), "{name} exited with {status}");
    }
}

#[test]
fn bad_configuration_files_are_errors_naming_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &[&str]); 6] = [
        ("unknown-key.toml", "[monitor]\nGG = 15\n", &["GG", "unknown-key.toml"]),
        ("unknown-section.toml", "[classifier]\nmodel = \"x\"\n", &["classifier"]),
        ("unknown-node-key.toml", "[imu.node]\nmetric = \"127.0.0.1:1\"\n", &["metric"]),
        ("bad-mode.toml", "[node]\nmode = \"broker\"\n", &["broker"]),
        ("bad-window.toml", "[monitor]\nG = 10\ndelta = 7\n", &["[monitor]"]),
        ("not-toml.toml", "[node\nmode = \n", &["not-toml.toml"]),
    ];
    for (name, text, wants) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        let err = diverwatch_err(&["router", "--config", path_str(&path), "--listen", "tcp/127.0.0.1:0"]);
        for w in wants {
            assert!(err.contains(w), "{name}: error does not name `{w}`:\n{err}");
        }
    }
    let err = diverwatch_err(&["monitor", "--config", path_str(&dir.path().join("missing.toml"))]);
    assert!(err.contains("missing.toml"), "{err}");
    let bad_zenoh = dir.path().join("bad.json5");
    std::fs::write(&bad_zenoh, "{ mode: ").unwrap();
    let err = diverwatch_err(&["monitor", "--zenoh-config", path_str(&bad_zenoh)]);
    assert!(err.contains("bad.json5"), "{err}");
    // The robot name from the flag is held to the file's rule (issue 14: `--robot ""` published
    // on `diverwatch//...`), before any session opens.
    for robot in ["", "auv 1", "a/b", "auv*"] {
        let err = diverwatch_err(&["imu", "--robot", robot, "--mode", "peer", "--listen", "tcp/127.0.0.1:0"]);
        assert!(err.contains("--robot") && err.contains("a robot name must be non-empty"), "{robot:?}: {err}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_zenoh_files_start_a_router_a_client_and_a_peer() {
    let dir = tempfile::tempdir().unwrap();
    let mut children = Children::new(dir.path());
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    // The router's file listens on 0.0.0.0:7447; a flag puts it on a free loopback port.
    children.spawn("router", &["router", "--zenoh-config", path_str(&deploy("zenoh/topside-router.json5")), "--listen", &ep]);
    let t0 = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "router from its Zenoh file did not listen on {ep}");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Mode from the files (client, peer); endpoints from flags.
    children.spawn("monitor", &["monitor", "--zenoh-config", path_str(&deploy("zenoh/robot-client.json5")), "--connect", &ep]);
    let peer_ep = format!("tcp/127.0.0.1:{}", free_port());
    children.spawn("features", &["imu", "--zenoh-config", path_str(&deploy("zenoh/robot-peer.json5")), "--connect", &ep, "--listen", &peer_ep]);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    wait_for_stages(&health, &["router", "monitor", "features"], Duration::from_secs(60)).await;
    test.close().await;
}

#[test]
fn every_systemd_unit_restarts_always_and_runs_a_real_subcommand_with_the_config() {
    let units: Vec<PathBuf> = std::fs::read_dir(deploy("systemd")).unwrap().map(|e| e.unwrap().path()).collect();
    let mut stages = Vec::new();
    for unit in &units {
        let text = std::fs::read_to_string(unit).unwrap();
        assert!(text.lines().any(|l| l == "Restart=always"), "{}: no Restart=always", unit.display());
        let exec = text.lines().find_map(|l| l.strip_prefix("ExecStart=")).unwrap_or_else(|| panic!("{}: no ExecStart", unit.display()));
        let args: Vec<&str> = exec.split_whitespace().collect();
        assert!(args[0].ends_with("/diverwatch") && args[2] == "--config", "{}: {exec}", unit.display());
        // The subcommand exists and takes --config.
        let help = diverwatch_ok(&[args[1], "--help"]);
        assert!(help.contains("--config"), "`diverwatch {} --help` has no --config:\n{help}", args[1]);
        stages.push(args[1].to_string());
    }
    stages.sort();
    assert_eq!(stages, ["classify", "imu", "monitor", "recorder", "router", "source", "topside"]);
}

#[test]
fn stage_keys_of_the_file_reach_the_stages_and_flags_win() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, body: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    // Each stage reads its own section: a bad value there is its error, naming the key.
    let imu = write("imu.toml", "[imu]\nlayout = \"sideways\"\n");
    let e = diverwatch_err(&["imu", "--config", path_str(&imu)]);
    assert!(e.contains("[imu] layout") && e.contains("sideways"), "{e}");
    let n = write("n.toml", "[imu]\nn = 0\n");
    let e = diverwatch_err(&["imu", "--config", path_str(&n)]);
    assert!(e.contains("[imu] n"), "{e}");
    let classify = write("classify.toml", "[classify]\nmodel = \"/nonexistent/model-from-file\"\n");
    let e = diverwatch_err(&["classify", "--config", path_str(&classify)]);
    assert!(e.contains("/nonexistent/model-from-file"), "{e}");
    // The flag wins over the file: the model named on the command line is the one refused.
    let e = diverwatch_err(&["classify", "--config", path_str(&classify), "--model", "/nonexistent/model-from-flag"]);
    assert!(e.contains("/nonexistent/model-from-flag") && !e.contains("model-from-file"), "{e}");
    let monitor = write("monitor.toml", "[monitor]\nG = 14\ndelta = 7\n");
    let e = diverwatch_err(&["monitor", "--config", path_str(&monitor)]);
    assert!(e.contains("[monitor]") && e.contains("G = 14"), "{e}");
}
