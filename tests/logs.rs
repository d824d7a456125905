//! Remote log retrieval end to end: the recordings router served over real HTTP on an
//! ephemeral loopback port, driven by `diverwatch logs` and by raw HTTP/1.1 requests; and the
//! same over Zenoh from a running recorder (`--dir`) through a router. The slices are checked
//! by the PyPI `mcap` reader. Recordings are simulated dives (synthetic).

mod support;
use support::procs::*;
use support::*;

use diverwatch_recording::RecordingReader;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

/// `diverwatch logs ...` with a token in the environment.
fn logs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_diverwatch")).arg("logs").args(args).env("DIVERWATCH_TOKEN", "test-token").output().expect("cannot run diverwatch logs")
}

fn logs_ok(args: &[&str]) -> String {
    let out = logs(args);
    assert!(out.status.success(), "diverwatch logs {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Serves the router on 127.0.0.1:0 in this process; returns its address.
async fn serve(dir: &Path) -> SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("cannot bind the logs router");
    let addr = listener.local_addr().expect("a bound listener has an address");
    let app = diverwatch_logs::router(dir.to_path_buf());
    tokio::spawn(async move { axum::serve(listener, app).await.expect("the logs router failed") });
    addr
}

/// A raw HTTP/1.1 GET: status, headers (lower-case names) and body.
fn raw_get(addr: SocketAddr, path: &str, extra: &str) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let mut s = TcpStream::connect(addr).expect("cannot connect to the logs router");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("cannot set the read timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\n{extra}Connection: close\r\n\r\n").expect("cannot send the request");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).expect("cannot read the response");
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").expect("a header block");
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    let mut lines = head.lines();
    let status: u16 = lines.next().expect("an HTTP status line").split(' ').nth(1).expect("a status code").parse().expect("a numeric status code");
    let headers: Vec<(String, String)> = lines.filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string())).collect();
    (status, headers, buf[split + 4..].to_vec())
}

fn header<'a>(headers: &'a [(String, String)], name: &str) -> Option<&'a str> {
    headers.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
}

/// Topics, per-topic counts, the log-time range and the summary's message count, as the PyPI
/// `mcap` reader sees them.
fn python_view(path: &Path) -> serde_json::Value {
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    s = r.get_summary()
    counts, lo, hi = {}, None, None
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        lo = message.log_time if lo is None else min(lo, message.log_time)
        hi = message.log_time if hi is None else max(hi, message.log_time)
    print(json.dumps({"counts": counts, "lo": lo, "hi": hi,
                      "summary_messages": s.statistics.message_count if s and s.statistics else None,
                      "channels_in_summary": sorted(c.topic for c in s.channels.values()) if s else None}))
"#;
    let out = Command::new(python()).args(["-c", script, path_str(path)]).output().expect("cannot run python");
    assert!(out.status.success(), "python mcap reader failed on {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the python mcap reader prints JSON")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_http_a_time_slice_holds_only_the_requested_channels_and_times() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    std::fs::create_dir(&rec).unwrap();
    let dive = rec.join("dive.mcap");
    diverwatch_ok(&["simulate", "--seed", "11", "--duration", "20", "--robot", "auv7", "--out", path_str(&dive)]);
    let addr = serve(&rec).await;
    let base = format!("http://{addr}");

    let listed: serde_json::Value = serde_json::from_str(&logs_ok(&["list", "--http", &base, "--json"])).unwrap();
    let d = &listed[0];
    assert_eq!(d["name"], "dive.mcap", "{listed}");
    assert_eq!(d["robot"], "auv7");
    assert_eq!(d["complete"], true);
    assert_eq!(d["size_bytes"].as_u64(), Some(std::fs::metadata(&dive).unwrap().len()));
    let (start_s, end_s) = (d["start_s"].as_f64().unwrap(), d["end_s"].as_f64().unwrap());
    assert!(end_s - start_s > 19.0, "{d}");
    let topics: Vec<String> = d["channels"].as_array().unwrap().iter().map(|c| c["topic"].as_str().unwrap().to_string()).collect();
    let want: Vec<String> = ["diverwatch/auv7/diver/0/pose3d", "diverwatch/auv7/diver/0/label"].iter().map(|s| s.to_string()).collect();
    for w in &want {
        assert!(topics.contains(w), "{w} not in {topics:?}");
    }
    let table = logs_ok(&["list", "--http", &base]);
    assert!(table.contains("dive.mcap") && table.contains("auv7"), "{table}");

    // Seconds 5 to 8 of the dive, two channels.
    let (a, b) = (start_s + 5.0, start_s + 8.0);
    let slice = dir.path().join("slice.mcap");
    let out = logs_ok(&[
        "get",
        "dive.mcap",
        "--http",
        &base,
        "--start-s",
        &a.to_string(),
        "--end-s",
        &b.to_string(),
        "--channels",
        &want.join(","),
        "--out",
        path_str(&slice),
    ]);
    assert!(out.contains("slice.mcap"), "{out}");
    let py = python_view(&slice);
    let mut got: Vec<String> = py["counts"].as_object().unwrap().keys().cloned().collect();
    got.sort();
    let mut want_sorted = want.clone();
    want_sorted.sort();
    assert_eq!(got, want_sorted, "{py}");
    assert_eq!(py["channels_in_summary"], serde_json::json!(want_sorted), "{py}");
    let (lo, hi) = (py["lo"].as_u64().unwrap() as f64 * 1e-9, py["hi"].as_u64().unwrap() as f64 * 1e-9);
    assert!(lo >= a - 1e-6 && hi <= b + 1e-6, "slice spans {lo}..{hi}, asked {a}..{b}");
    assert!(hi - lo > 2.5, "slice spans only {lo}..{hi}");
    let n: u64 = py["counts"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(py["summary_messages"].as_u64(), Some(n), "{py}");
    // The same count the full file has in that range and on those channels.
    let full = RecordingReader::open(&dive).unwrap();
    let expected = full
        .messages()
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| want.contains(&m.topic) && (m.log_ns as f64 * 1e-9) >= a - 1e-9 && (m.log_ns as f64 * 1e-9) <= b + 1e-9)
        .count() as u64;
    assert!(n.abs_diff(expected) <= 2, "slice has {n} messages, the range holds {expected}");

    // Whole download equals the file; a Range request gets 206 and exactly those bytes.
    let whole = dir.path().join("whole.mcap");
    logs_ok(&["get", "dive.mcap", "--http", &base, "--out", path_str(&whole)]);
    let bytes = std::fs::read(&dive).unwrap();
    assert_eq!(std::fs::read(&whole).unwrap(), bytes);
    let (status, headers, body) = raw_get(addr, "/api/recordings/dive.mcap", "Range: bytes=100-1099\r\n");
    assert_eq!(status, 206);
    assert_eq!(body, bytes[100..1100].to_vec());
    assert_eq!(header(&headers, "content-range"), Some(format!("bytes 100-1099/{}", bytes.len()).as_str()));
    let (status, _, body) = raw_get(addr, "/api/recordings/dive.mcap", "Range: bytes=-16\r\n");
    assert_eq!((status, body), (206, bytes[bytes.len() - 16..].to_vec()));
    let (status, _, _) = raw_get(addr, "/api/recordings/dive.mcap", &format!("Range: bytes={}-\r\n", bytes.len() + 10));
    assert_eq!(status, 416);

    // Bad names, missing files, bad slices.
    for (path, want_status) in [
        ("/api/recordings/..%2F..%2Fetc%2Fpasswd", 400),
        ("/api/recordings/..%2Frecordings%2Fdive.mcap", 400),
        ("/api/recordings/.hidden.mcap", 400),
        ("/api/recordings/dive.txt", 400),
        ("/api/recordings/nope.mcap", 404),
        ("/api/recordings/nope.mcap/slice?start_s=1", 404),
        ("/api/recordings/dive.mcap/slice?channels=diverwatch%2Fnope", 400),
        ("/api/recordings/dive.mcap/slice?start_s=9&end_s=1", 400),
        ("/api/recordings/dive.mcap/slice?start_s=soon", 400),
    ] {
        let (status, _, body) = raw_get(addr, path, "");
        assert_eq!(status, want_status, "{path}: {}", String::from_utf8_lossy(&body));
    }
    let out = logs(&["get", "nope.mcap", "--http", &base, "--out", path_str(&dir.path().join("x.mcap"))]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("404") && e.contains("no recording `nope.mcap`"), "{e}");
    let out = logs(&["get", "../dive.mcap", "--http", &base, "--out", path_str(&dir.path().join("x.mcap"))]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad recording name"), "{out:?}");
    // No token, no request.
    let out = Command::new(env!("CARGO_BIN_EXE_diverwatch")).args(["logs", "list", "--http", &base]).env_remove("DIVERWATCH_TOKEN").output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("DIVERWATCH_TOKEN"), "{out:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_zenoh_the_recorder_lists_and_slices_its_own_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    let dive = dir.path().join("dive.mcap");
    diverwatch_ok(&["simulate", "--seed", "12", "--duration", "20", "--out", path_str(&dive)]);
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let node = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(node.iter()).map(|s| s.to_string()).collect() };
    let a = with(&["recorder", "--dir", path_str(&rec), "--synthetic", "--robot", "auv2"]);
    children.spawn("recorder", &a.iter().map(String::as_str).collect::<Vec<_>>());
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/recorder").await.unwrap();
    wait_for_stages(&health, &["recorder"], Duration::from_secs(60)).await;
    let src = with(&["source", "--recording", path_str(&dive), "--fast"]);
    let out = tokio::task::spawn_blocking(move || Command::new(env!("CARGO_BIN_EXE_diverwatch")).args(&src).output().unwrap()).await.unwrap();
    assert!(out.status.success(), "source: {}", String::from_utf8_lossy(&out.stderr));
    // Past one flush period, so the replayed poses are in the file being written.
    tokio::time::sleep(Duration::from_millis(1200)).await;

    let list = with(&["list", "--from", "auv2", "--json"]);
    let listed = tokio::task::spawn_blocking(move || logs_ok(&list.iter().map(String::as_str).collect::<Vec<_>>())).await.unwrap();
    let listed: serde_json::Value = serde_json::from_str(&listed).unwrap();
    let r = &listed[0];
    let name = r["name"].as_str().unwrap().to_string();
    assert!(name.starts_with("auv2_"), "{listed}");
    assert_eq!(r["complete"], false, "the file being written is listed as such: {r}");
    let pose = "diverwatch/sim-auv/diver/0/pose3d";
    assert!(r["channels"].as_array().unwrap().iter().any(|c| c["topic"] == pose), "{r}");

    let slice = dir.path().join("slice.mcap");
    // A loaded machine's recorder may still be writing the replayed poses: slice again until the
    // file being written holds the whole 2-6 s (or give up after 60 s and show what came back).
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let py = loop {
        let get = with(&["get", &name, "--from", "auv2", "--start-s", "2", "--end-s", "6", "--channels", pose, "--out", path_str(&slice)]);
        tokio::task::spawn_blocking(move || logs_ok(&get.iter().map(String::as_str).collect::<Vec<_>>())).await.unwrap();
        let py = python_view(&slice);
        let span = py["hi"].as_u64().unwrap_or(0).saturating_sub(py["lo"].as_u64().unwrap_or(0));
        if span > 3_000_000_000 || std::time::Instant::now() > deadline {
            break py;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert_eq!(py["counts"].as_object().unwrap().keys().collect::<Vec<_>>(), vec![pose], "{py}");
    let (lo, hi) = (py["lo"].as_u64().unwrap(), py["hi"].as_u64().unwrap());
    assert!(lo >= 2_000_000_000 && hi <= 6_000_000_000 && hi - lo > 3_000_000_000, "{py}");
    // A bad name comes back as the queryable's error.
    let bad = with(&["get", "nope.mcap", "--from", "auv2", "--timeout-s", "5", "--out", path_str(&dir.path().join("x.mcap"))]);
    let out = tokio::task::spawn_blocking(move || logs(&bad.iter().map(String::as_str).collect::<Vec<_>>())).await.unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no recording `nope.mcap`"), "{out:?}");
    test.close().await;
}

/// Peak resident memory of a process so far, kB (Linux `VmHWM`).
fn peak_rss_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok()).unwrap_or(0)
}

/// A recording of `mib` MiB that does not compress (pseudo-random text), 10 messages a
/// second on two topics; SYNTHETIC test data, nothing simulated.
fn big_recording(path: &Path, mib: usize) {
    let mut w = diverwatch_recording::RecordingWriter::create(path, true).expect("cannot create the big recording");
    let spec = diverwatch_proto::ChannelSpec { schema_name: "test.Blob", schema_json: r#"{"type":"object"}"#.into() };
    let alphabet = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let per_message = 96 * 1024;
    for i in 0..(mib * 1024 * 1024 * 4 / 3 / per_message) {
        let mut text = Vec::with_capacity(per_message + 16);
        text.extend_from_slice(br#"{"blob":""#);
        for _ in 0..per_message {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            text.push(alphabet[(state >> 58) as usize]);
        }
        text.extend_from_slice(br#""}"#);
        let topic = if i % 2 == 0 { "diverwatch/auv7/test/a" } else { "diverwatch/auv7/test/b" };
        w.write_bytes(topic, &spec, 1_000_000_000 + i as i64 * 100_000_000, &text).expect("cannot write the big recording");
    }
    w.finish().expect("cannot finish the big recording");
}

/// Issue 14 ("listings and slices streamed, not read whole"): a recording of 96 MiB, larger
/// than a Zenoh message and than what a serving process should hold, asked for whole and as a
/// time slice over Zenoh from `logs serve`, and as a slice over HTTP from the topside. The
/// whole file comes back byte for byte, each slice with exactly the messages of its range, and
/// neither server's peak resident memory grows by as much as half the file (both read the whole
/// file into memory before, and built the whole slice there too).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_larger_than_memory_should_hold_is_served_whole_and_sliced_in_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    std::fs::create_dir_all(&rec).unwrap();
    let big = rec.join("big.mcap");
    big_recording(&big, 96);
    let size = std::fs::metadata(&big).unwrap().len();
    assert!(size > 90 << 20, "the test file should not compress: {size} bytes");
    let (a, b) = (20.0, 60.0);
    let expected =
        RecordingReader::open(&big).unwrap().messages().unwrap().filter(|m| m.as_ref().is_ok_and(|m| (a * 1e9..=b * 1e9).contains(&(m.log_ns as f64)))).count()
            as u64;
    assert!(expected > 300, "{expected}");

    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let node = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(node.iter()).map(|s| s.to_string()).collect() };
    let serve = with(&["logs", "serve", "--dir", path_str(&rec), "--robot", "auv7"]);
    let serve_pid = children.spawn("logs", &serve.iter().map(String::as_str).collect::<Vec<_>>());
    let tokens = dir.path().join("tokens.toml");
    std::fs::write(&tokens, "[[tokens]]\nname = \"vera\"\nrole = \"viewer\"\ntoken = \"big-recording-viewer-token\"\n").unwrap();
    let http = format!("127.0.0.1:{}", free_port());
    let topside = with(&["topside", "--http", &http, "--tokens-file", path_str(&tokens), "--recordings", path_str(&rec)]);
    let topside_pid = children.spawn("topside", &topside.iter().map(String::as_str).collect::<Vec<_>>());
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/auv7/health/logs").await.unwrap();
    wait_for_stages(&health, &["logs"], Duration::from_secs(60)).await;
    let t0 = std::time::Instant::now();
    while !reqwest::get(format!("http://{http}/healthz")).await.is_ok_and(|r| r.status().is_success()) {
        assert!(t0.elapsed() < Duration::from_secs(60), "the topside did not answer");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (serve_before, topside_before) = (peak_rss_kb(serve_pid), peak_rss_kb(topside_pid));

    let run = |args: Vec<String>| tokio::task::spawn_blocking(move || logs_ok(&args.iter().map(String::as_str).collect::<Vec<_>>()));
    let whole = dir.path().join("whole.mcap");
    run(with(&["get", "big.mcap", "--from", "auv7", "--timeout-s", "300", "--out", path_str(&whole)])).await.unwrap();
    assert!(std::fs::read(&whole).unwrap() == std::fs::read(&big).unwrap(), "the whole file came back changed");
    let (sa, sb) = (a.to_string(), b.to_string());
    let over_zenoh = dir.path().join("zenoh-slice.mcap");
    run(with(&["get", "big.mcap", "--from", "auv7", "--timeout-s", "300", "--start-s", &sa, "--end-s", &sb, "--out", path_str(&over_zenoh)])).await.unwrap();
    let over_http = dir.path().join("http-slice.mcap");
    let base = format!("http://{http}");
    let args = ["get", "big.mcap", "--http", &base, "--start-s", &sa, "--end-s", &sb, "--out", path_str(&over_http)].map(String::from);
    tokio::task::spawn_blocking(move || {
        let out =
            Command::new(env!("CARGO_BIN_EXE_diverwatch")).arg("logs").args(&args).env("DIVERWATCH_TOKEN", "big-recording-viewer-token").output().unwrap();
        assert!(out.status.success(), "logs get --http: {}", String::from_utf8_lossy(&out.stderr));
    })
    .await
    .unwrap();
    for slice in [&over_zenoh, &over_http] {
        let r = RecordingReader::open(slice).unwrap();
        assert_eq!(r.stats().unwrap().messages, expected, "{}", slice.display());
        assert!(r.messages().unwrap().all(|m| m.is_ok_and(|m| (a * 1e9..=b * 1e9).contains(&(m.log_ns as f64)))), "{}", slice.display());
    }
    let (serve_peak, topside_peak) = (peak_rss_kb(serve_pid), peak_rss_kb(topside_pid));
    eprintln!("file {} kB; peak resident kB: logs serve {serve_before} -> {serve_peak}, topside {topside_before} -> {topside_peak}", size / 1024);
    assert!(serve_before > 0 && topside_before > 0, "no /proc/<pid>/status");
    assert!(serve_peak - serve_before < size / 1024 / 2, "logs serve held the file: {serve_before} -> {serve_peak} kB for {} kB", size / 1024);
    assert!(topside_peak - topside_before < size / 1024 / 2, "the topside held the slice: {topside_before} -> {topside_peak} kB for {} kB", size / 1024);
    test.close().await;
}
