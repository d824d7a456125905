//! Issue 14, files: a symbolic link in the recordings directory is neither listed nor served
//! (over the topside's HTTP API and over the Zenoh `logs` queries), and torn, bit-flipped and
//! all-ones-length MCAP files give clear errors, never a panic or a huge allocation, in the
//! library readers, in `recover`, `features` and `replay`, and in the topside's listing. Real
//! files in a temporary directory, real processes, real HTTP and Zenoh on 127.0.0.1.

mod support;
use support::procs::*;
use support::*;

use diverwatch_recording::{RecordingReader, recover_file};
use reqwest::StatusCode;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const TOKEN: &str = "files-viewer-secret-000000001";
const SECRET: &str = "root:x:0:0:this-must-never-be-served";

/// Top-level records of an MCAP file: (offset, opcode, length), up to and with the footer.
fn records(bytes: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().expect("an 8-byte record length"));
        out.push((pos, op, len));
        if op == 0x02 {
            break;
        }
        pos = match usize::try_from(len).ok().and_then(|l| (pos + 9).checked_add(l)) {
            Some(p) => p,
            None => break,
        };
    }
    out
}

fn ones(bytes: &mut [u8], at: usize) {
    bytes[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
}

/// Damaged copies of the valid recording `good`, written next to it; their paths.
fn damaged(good: &[u8], dir: &Path) -> Vec<PathBuf> {
    let n = good.len();
    let recs = records(good);
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    // Torn where a crash would tear it, then bit-flipped too.
    let torn = good[..n * 2 / 3].to_vec();
    files.push(("torn.mcap".into(), torn.clone()));
    let mut torn_flipped = torn.clone();
    for k in 1..10 {
        let at = torn_flipped.len() * k / 10;
        torn_flipped[at] ^= 1 << (k % 8);
    }
    files.push(("torn-flipped.mcap".into(), torn_flipped));
    // Eight files with one flipped bit each (high bits of length fields among them), and one
    // with many.
    for k in 0..8 {
        let mut b = good.to_vec();
        let (pos, _, _) = recs[(k * recs.len() / 8).min(recs.len() - 1)];
        let at = if k % 2 == 0 { pos + 8 } else { (pos + 9 + 20 * k).min(n - 9) };
        b[at] ^= 0x80;
        files.push((format!("flipped-{k}.mcap"), b));
    }
    let mut many = good.to_vec();
    for k in 1..40 {
        let at = 8 + (n - 16) * k / 40;
        many[at] ^= 1 << (k % 8);
    }
    files.push(("flipped-many.mcap".into(), many));
    // A length field set to all ones: of the first record, the first chunk, the first record
    // of the summary, the footer; and a chunk's uncompressed size, whole and torn.
    let first_chunk = recs.iter().find(|r| r.1 == 0x06).expect("the recording has a chunk");
    let data_end = recs.iter().position(|r| r.1 == 0x0F).expect("a data end record");
    let footer = recs.iter().find(|r| r.1 == 0x02).expect("a footer");
    for (name, pos) in [("ones-header", recs[0].0), ("ones-chunk", first_chunk.0), ("ones-summary", recs[data_end + 1].0), ("ones-footer", footer.0)] {
        let mut b = good.to_vec();
        ones(&mut b, pos + 1);
        files.push((format!("{name}.mcap"), b.clone()));
        files.push((format!("{name}-torn.mcap"), b[..n * 2 / 3].to_vec()));
    }
    let mut b = good.to_vec();
    ones(&mut b, first_chunk.0 + 9 + 16); // start, end, then uncompressed_size
    files.push(("ones-uncompressed.mcap".into(), b.clone()));
    files.push(("ones-uncompressed-torn.mcap".into(), b[..n * 2 / 3].to_vec()));
    // A metadata index pointing past the end of the file, offset + length overflowing.
    if let Some(mi) = recs.iter().find(|r| r.1 == 0x0D) {
        let mut b = good.to_vec();
        ones(&mut b, mi.0 + 9);
        files.push(("ones-metadata-index.mcap".into(), b));
    }
    files.push(("overrun.mcap".into(), overrun()));
    files
        .into_iter()
        .map(|(name, bytes)| {
            let p = dir.join(name);
            std::fs::write(&p, bytes).expect("cannot write a damaged recording");
            p
        })
        .collect()
}

/// An uncompressed chunk whose first record claims to run past the end of the chunk (within
/// the file): the MCAP reader's own arithmetic on it underflows (a panic in debug builds).
fn overrun() -> Vec<u8> {
    let mut w = mcap::WriteOptions::new().compression(None).create(std::io::Cursor::new(Vec::new())).expect("cannot start an MCAP writer");
    let schema = w.add_schema("diverwatch.Test", "jsonschema", b"{}").expect("cannot add the schema");
    let ch = w.add_channel(schema, "diverwatch/r/diver/0/pose3d", "json", &Default::default()).expect("cannot add the channel");
    for i in 0..50u32 {
        let h = mcap::records::MessageHeader { channel_id: ch, sequence: i, log_time: u64::from(i) * 100_000_000, publish_time: 0 };
        w.write_to_known_channel(&h, br#"{"payload":"0123456789abcdef0123456789abcdef"}"#).expect("cannot write a message");
    }
    w.finish().expect("cannot finish the MCAP file");
    let mut b = w.into_inner().into_inner();
    let chunk = records(&b).into_iter().find(|r| r.1 == 0x06).expect("a chunk");
    // Chunk body: start, end, uncompressed size (8 each), crc (4), compression "" (4), records
    // length (8); then the first record's opcode and length.
    let records_len = u64::from_le_bytes(b[chunk.0 + 9 + 28..chunk.0 + 9 + 36].try_into().expect("an 8-byte records length"));
    b[chunk.0 + 9 + 20..chunk.0 + 9 + 24].copy_from_slice(&0u32.to_le_bytes()); // no crc to check
    let first = chunk.0 + 9 + 36;
    b[first + 1..first + 9].copy_from_slice(&(records_len + 64).to_le_bytes());
    b
}

/// Every library path that reads a recording, on one file: errors are fine, panics are not (a
/// huge allocation aborts the test process).
fn read_every_way(path: &Path, out: &Path) -> Vec<String> {
    let mut errors = Vec::new();
    let mut note = |what: &str, e: &dyn std::fmt::Display| errors.push(format!("{what}: {e}"));
    for (how, r) in [("open", RecordingReader::open(path)), ("open_recovering", RecordingReader::open_recovering(path))] {
        match r {
            Ok(r) => {
                if let Err(e) = r.channels() {
                    note(how, &e);
                }
                if let Err(e) = r.stats() {
                    note(how, &e);
                }
                if let Err(e) = r.all_metadata() {
                    note(how, &e);
                }
                match r.messages() {
                    Ok(it) => {
                        for m in it {
                            if let Err(e) = m {
                                note(how, &e);
                                break;
                            }
                        }
                    }
                    Err(e) => note(how, &e),
                }
            }
            Err(e) => note(how, &e),
        }
    }
    if let Err(e) = recover_file(path, out) {
        note("recover", &e);
    }
    if let Err(e) = diverwatch_logs::info(path) {
        note("info", &e);
    }
    errors
}

/// A run of the real binary that failed or succeeded, but neither panicked nor aborted.
fn runs_cleanly(args: &[&str]) -> (bool, String) {
    let out = diverwatch(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.code().is_some(), "diverwatch {args:?} was killed ({}): {err}", out.status);
    assert!(!err.contains("panicked") && !err.contains("memory allocation"), "diverwatch {args:?} panicked: {err}");
    (out.status.success(), err)
}

#[test]
fn damaged_recordings_give_errors_in_every_reader_and_command_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    diverwatch_ok(&["simulate", "--duration", "8", "--out", path_str(&good)]);
    let bytes = std::fs::read(&good).unwrap();
    let bad = damaged(&bytes, dir.path());
    let out = dir.path().join("out.mcap");
    let mut refused = 0;
    for p in &bad {
        let errors = read_every_way(p, &out);
        eprintln!("{}: {} errors, first: {:?}", p.display(), errors.len(), errors.first());
        refused += usize::from(!errors.is_empty());
    }
    // A flipped bit in a message's bytes or a statistic can go unnoticed; most cannot.
    assert!(refused * 2 >= bad.len(), "only {refused} of {} damaged files refused anywhere", bad.len());
    // The all-ones lengths in particular are clear errors where they are read.
    for name in ["ones-header.mcap", "ones-chunk.mcap", "ones-uncompressed.mcap", "overrun.mcap"] {
        let r = RecordingReader::open(&dir.path().join(name)).unwrap();
        let e = r.messages().unwrap().find_map(Result::err).unwrap_or_else(|| panic!("{name}: every message read"));
        assert!(e.to_string().contains(name), "the error names the file: {e}");
    }

    // The commands: `recover`, `features`, `replay` on each, exit codes and no panic.
    let model = repo("models/default/cnn_cw-trans");
    for p in &bad {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let rec_out = dir.path().join(format!("{name}.recovered"));
        let (ok, err) = runs_cleanly(&["recover", path_str(p), "--out", path_str(&rec_out)]);
        if ok {
            // What recover wrote is a complete file every reader opens.
            assert!(RecordingReader::open(&rec_out).is_ok(), "{name}: recover wrote an unreadable file");
        } else {
            assert!(err.contains(&name), "{name}: recover's error names the file: {err}");
        }
        let (ok, err) = runs_cleanly(&["features", "--in", path_str(p), "--out", path_str(&dir.path().join("ds.mcap"))]);
        assert!(ok || err.contains(&name), "{name}: features' error names the file: {err}");
        let (ok, err) = runs_cleanly(&["replay", path_str(p), "--model", path_str(&model), "--out", path_str(&dir.path().join("replayed.mcap"))]);
        assert!(ok || err.contains(&name), "{name}: replay's error names the file: {err}");
    }
}

fn tokens_file(dir: &Path) -> String {
    let p = dir.join("tokens.toml");
    std::fs::write(&p, format!("[[tokens]]\nname = \"vera\"\nrole = \"viewer\"\ntoken = \"{TOKEN}\"\n")).expect("cannot write the tokens file");
    path_str(&p).to_string()
}

/// The recordings directory of the two tests below: one good recording, damaged ones, and
/// symbolic links to a secret and to a valid recording, both outside the directory.
fn recordings_dir(root: &Path) -> PathBuf {
    let rec = root.join("recordings");
    let outside = root.join("outside");
    std::fs::create_dir_all(&rec).expect("cannot create the recordings directory");
    std::fs::create_dir_all(&outside).expect("cannot create the outside directory");
    let good = rec.join("good.mcap");
    diverwatch_ok(&["simulate", "--duration", "5", "--robot", "auv9", "--out", path_str(&good)]);
    let bytes = std::fs::read(&good).expect("cannot read the good recording");
    damaged(&bytes, &rec);
    std::fs::write(outside.join("passwd"), SECRET).expect("cannot write the secret");
    std::fs::copy(&good, outside.join("elsewhere.mcap")).expect("cannot copy the recording outside");
    std::os::unix::fs::symlink(outside.join("passwd"), rec.join("passwd.mcap")).expect("cannot link to the secret");
    std::os::unix::fs::symlink(outside.join("elsewhere.mcap"), rec.join("elsewhere.mcap")).expect("cannot link to the outside recording");
    // A relative link that climbs out, too.
    std::os::unix::fs::symlink("../outside/passwd", rec.join("climb.mcap")).expect("cannot make the climbing link");
    rec
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_topside_lists_and_serves_neither_links_nor_dies_on_damaged_files() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recordings_dir(dir.path());
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let http = format!("127.0.0.1:{}", free_port());
    let tokens = tokens_file(dir.path());
    children.spawn("topside", &["topside", "--mode", "client", "--connect", &ep, "--http", &http, "--tokens-file", &tokens, "--recordings", path_str(&rec)]);
    let base = format!("http://{http}");
    let t0 = Instant::now();
    while !reqwest::get(format!("{base}/healthz")).await.is_ok_and(|r| r.status() == StatusCode::OK) {
        assert!(t0.elapsed() < Duration::from_secs(30), "topside did not answer on {base}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let http_client = reqwest::Client::new();
    let get = |path: &str| http_client.get(format!("{base}{path}")).bearer_auth(TOKEN).send();

    let r = get("/api/recordings").await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let listed: serde_json::Value = serde_json::from_str(&r.text().await.unwrap()).unwrap();
    let names: Vec<&str> = listed.as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"good.mcap"), "{names:?}");
    for link in ["passwd.mcap", "elsewhere.mcap", "climb.mcap"] {
        assert!(!names.contains(&link), "the link {link} is listed: {names:?}");
        for path in [format!("/api/recordings/{link}"), format!("/api/recordings/{link}/slice?start_s=0")] {
            let r = get(&path).await.unwrap();
            let status = r.status();
            let body = r.text().await.unwrap_or_default();
            assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
            assert!(!body.contains(SECRET), "{path} served the secret");
        }
    }
    let r = get("/api/recordings/good.mcap").await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.bytes().await.unwrap().len() as u64, std::fs::metadata(rec.join("good.mcap")).unwrap().len());
    // Every damaged file can be asked for: an answer, never a dead server.
    for entry in std::fs::read_dir(&rec).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        let r = get(&format!("/api/recordings/{name}/slice?start_s=1&end_s=3")).await.unwrap_or_else(|e| panic!("{name}: no answer: {e}"));
        let status = r.status();
        let body = r.text().await.unwrap_or_default();
        assert!(status == StatusCode::OK || body.contains("\"error\""), "{name}: {status} without an error: {body:.200}");
        assert!(!body.contains(path_str(dir.path())), "{name}: the answer shows the server's paths: {body:.300}");
    }
    assert!(children.get("topside").try_wait().unwrap().is_none(), "the topside died");
    let r = reqwest::get(format!("{base}/healthz")).await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let r = get("/api/recordings").await.unwrap();
    assert_eq!(r.status(), StatusCode::OK, "the listing still answers");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_zenoh_links_are_neither_listed_nor_served() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recordings_dir(dir.path());
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let node = ["--mode", "client", "--connect", ep.as_str()];
    let with = |args: &[&str]| -> Vec<String> { args.iter().chain(node.iter()).map(|s| s.to_string()).collect() };
    let serve = with(&["logs", "serve", "--dir", path_str(&rec), "--robot", "auv9"]);
    children.spawn("logs", &serve.iter().map(String::as_str).collect::<Vec<_>>());
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/auv9/health/logs").await.unwrap();
    wait_for_stages(&health, &["logs"], Duration::from_secs(60)).await;

    let logs =
        |args: Vec<String>| tokio::task::spawn_blocking(move || Command::new(env!("CARGO_BIN_EXE_diverwatch")).arg("logs").args(&args).output().unwrap());
    let out = logs(with(&["list", "--from", "auv9", "--json", "--timeout-s", "20"])).await.unwrap();
    assert!(out.status.success(), "logs list: {}", String::from_utf8_lossy(&out.stderr));
    let listed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<&str> = listed.as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"good.mcap"), "{names:?}");
    for link in ["passwd.mcap", "elsewhere.mcap", "climb.mcap"] {
        assert!(!names.contains(&link), "the link {link} is listed: {names:?}");
        let got = dir.path().join(format!("got-{link}"));
        let out = logs(with(&["get", link, "--from", "auv9", "--timeout-s", "10", "--out", path_str(&got)])).await.unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "logs get {link} succeeded");
        assert!(err.contains(&format!("no recording `{link}`")), "{err}");
        assert!(std::fs::read(&got).map_or(true, |b| !String::from_utf8_lossy(&b).contains(SECRET)), "{link} served the secret");
    }
    let got = dir.path().join("got-good.mcap");
    let out = logs(with(&["get", "good.mcap", "--from", "auv9", "--timeout-s", "20", "--out", path_str(&got)])).await.unwrap();
    assert!(out.status.success(), "logs get good.mcap: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&got).unwrap(), std::fs::read(rec.join("good.mcap")).unwrap());
    assert!(children.get("logs").try_wait().unwrap().is_none(), "logs serve died");
    test.close().await;
}

/// Issue 14, item 5, over real HTTP: a slice of a file that is not MCAP is the asker's error
/// (422 naming the file, no server path; it was a 500 with the absolute path), and a token
/// smuggled in a percent-escaped query name (`?%74oken=`) is refused like a plain one. Tokens
/// files with a token that could never match (surrounding whitespace) or a `sha256` that only
/// `from_str_radix` took for hex are refused at start, naming the entry.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slice_of_a_foreign_file_is_a_client_error_and_escaped_token_names_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    std::fs::create_dir_all(&rec).unwrap();
    std::fs::write(rec.join("notes.mcap"), "shopping list, not a recording\n").unwrap();
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let http = format!("127.0.0.1:{}", free_port());
    let tokens = tokens_file(dir.path());
    let node = ["--mode", "client", "--connect", ep.as_str()];
    let args: Vec<&str> =
        ["topside", "--http", http.as_str(), "--tokens-file", tokens.as_str(), "--recordings", path_str(&rec)].into_iter().chain(node).collect();
    children.spawn("topside", &args);
    let base = format!("http://{http}");
    let t0 = Instant::now();
    while !reqwest::get(format!("{base}/healthz")).await.is_ok_and(|r| r.status() == StatusCode::OK) {
        assert!(t0.elapsed() < Duration::from_secs(30), "topside did not answer on {base}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let http_client = reqwest::Client::new();
    let get = |path: &str| http_client.get(format!("{base}{path}")).bearer_auth(TOKEN).send();

    let r = get("/api/recordings/notes.mcap/slice?start_s=0&end_s=1").await.unwrap();
    let status = r.status();
    let body = r.text().await.unwrap();
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert!(body.contains("notes.mcap") && body.contains("not an MCAP file"), "{body}");
    assert!(!body.contains(path_str(dir.path())), "the answer shows the server's paths: {body}");

    for q in ["token=x", "%74oken=x", "%54OKEN=x", "since=1&access%5Ftoken=x", "to%6Ben=x"] {
        let r = get(&format!("/api/snapshot?{q}")).await.unwrap();
        assert_eq!(r.status(), StatusCode::BAD_REQUEST, "?{q} was not refused");
    }
    let r = get("/api/snapshot?since=%74okenize").await.unwrap();
    assert_eq!(r.status(), StatusCode::OK, "a value that merely decodes to a word is no token");

    let bad = [
        ("spaced.toml", format!("[[tokens]]\nname = \"vera\"\nrole = \"viewer\"\ntoken = \"{TOKEN}  \"\n"), "whitespace"),
        ("signed.toml", format!("[[tokens]]\nname = \"vera\"\nrole = \"viewer\"\nsha256 = \"{}\"\n", "+f".repeat(32)), "64 hex"),
    ];
    for (name, text, why) in bad {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        let args: Vec<&str> = ["topside", "--http", "127.0.0.1:0", "--tokens-file", path_str(&p)].into_iter().chain(node).collect();
        let err = diverwatch_err(&args);
        assert!(err.contains(name) && err.contains("entry 0 (vera)") && err.contains(why), "{name}: {err}");
    }
    assert!(children.get("topside").try_wait().unwrap().is_none(), "the topside died");
}

/// Issue 14, item 5: settings that aborted, panicked or silently disabled alerting are refused
/// at start with an error naming the key: `[imu] n = 1000000000` (a 296 GB allocation),
/// `n = i64::MAX` (an overflow), a G the monitor's history never fills, `robot = ""`.
#[test]
fn settings_that_aborted_or_disabled_alerting_are_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &[&str]); 5] = [
        ("imu", "[imu]\nn = 1000000000\n", &["[imu] n", "10000"]),
        ("imu", "[imu]\nn = 9223372036854775807\n", &["[imu] n", "10000"]),
        ("monitor", "[monitor]\nG = 1000000\n", &["[monitor]", "G = 1000000", "600"]),
        ("monitor", "[monitor]\nG = 601\ndelta = 7\n", &["[monitor]", "G = 601"]),
        ("imu", "[node]\nrobot = \"\"\n", &["[node] robot"]),
    ];
    for (i, (command, text, needles)) in cases.into_iter().enumerate() {
        let p = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&p, text).unwrap();
        let err = diverwatch_err(&[command, "--config", path_str(&p), "--mode", "client", "--connect", "tcp/127.0.0.1:9", "--connect-retry-s", "0"]);
        assert!(needles.iter().all(|n| err.contains(n)), "{text}: {err}");
    }
}

/// Issue 14, item 5: `demo` stopped by SIGTERM (as `timeout`, systemd and container runtimes
/// stop it) finishes its recording as Ctrl-C does; it was killed, the file left without a
/// footer.
#[test]
fn the_demo_stopped_by_sigterm_leaves_a_finished_recording() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = dir.path().join("demo.out");
    let mut demo = Command::new(env!("CARGO_BIN_EXE_diverwatch"))
        .args(["demo", "--out-dir", path_str(dir.path()), "--speed", "1"])
        .stdout(std::fs::File::create(&stdout).unwrap())
        .stderr(std::fs::File::create(dir.path().join("demo.err")).unwrap())
        .spawn()
        .unwrap();
    // Stopped once the chain has judged a diver: the recording has messages by then.
    let t0 = Instant::now();
    while !std::fs::read_to_string(&stdout).unwrap_or_default().contains("UNKNOWN -> SWIMMING") {
        if t0.elapsed() > Duration::from_secs(120) || demo.try_wait().unwrap().is_some() {
            let _ = demo.kill();
            panic!("the demo judged no diver: {}", std::fs::read_to_string(&stdout).unwrap_or_default());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(Command::new("kill").args(["-TERM", &demo.id().to_string()]).status().unwrap().success());
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = demo.try_wait().unwrap() {
            break s;
        }
        if t1.elapsed() > Duration::from_secs(60) {
            let _ = demo.kill();
            panic!("the demo did not stop within 60 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = std::fs::read_to_string(&stdout).unwrap_or_default();
    assert!(status.success(), "the demo exited with {status}: {out}");
    let path = dir.path().join("demo-run.mcap");
    let r = RecordingReader::open(&path).unwrap_or_else(|e| panic!("{e}"));
    let states = r.channels().unwrap().into_iter().filter(|c| c.topic.ends_with("/state")).map(|c| c.messages).sum::<u64>();
    assert!(states >= 1, "the states before the signal are in the recording");
    assert!(out.contains("terminated: finishing"), "{out}");
}
