//! The dashboard in a real browser: Debian's headless Chromium, driven through chromedriver
//! (WebDriver, fantoccini), against `diverwatch demo --http` (the whole chain over Zenoh, a
//! simulated dive, synthetic). The tile of diver 0 turns red after the simulated stop, the
//! alarm takes over the screen with its sound running, a supervisor's token and a click on
//! acknowledge clear it, and the acknowledgement is recorded (API and SQLite). Screenshots go
//! to `<CARGO_TARGET_TMPDIR>/dashboard/`; with `DIVERWATCH_UPDATE_DOCS=1` the last one is also
//! copied to docs/dashboard.png.

mod support;
use support::procs::*;
use support::*;

use fantoccini::{ClientBuilder, Locator};
use serde_json::{Value, json};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ALICE: &str = "alice-supervisor-secret-0001";

/// chromedriver in a process group of its own, the whole group killed on drop: Chromium is
/// chromedriver's child, and a failed test that killed only chromedriver left its browser
/// running (two such browsers once starved every later test on this 2-core machine).
struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = Command::new("kill").args(["-KILL", "--", &group]).status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn out_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard");
    std::fs::create_dir_all(&d).expect("cannot create the screenshot directory");
    d
}

async fn js(c: &fantoccini::Client, script: &str) -> Value {
    c.execute(script, vec![]).await.expect("the script failed in the browser")
}

/// Polls `script` until it returns `want`; panics after `within` with what it returned last.
async fn wait_for(c: &fantoccini::Client, script: &str, want: Value, within: Duration, what: &str) {
    let t0 = Instant::now();
    loop {
        let got = js(c, script).await;
        if got == want {
            return;
        }
        assert!(t0.elapsed() < within, "{what}: still {got} after {within:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn screenshot(c: &fantoccini::Client, name: &str) -> PathBuf {
    let png = c.screenshot().await.expect("cannot take a screenshot");
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    let p = out_dir().join(name);
    std::fs::write(&p, png).expect("cannot write the screenshot");
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_turns_red_raises_the_alarm_and_a_supervisor_acknowledges_it() {
    assert!(
        Path::new("/usr/bin/chromium").exists() && Path::new("/usr/bin/chromedriver").exists(),
        "run scripts/setup.sh: it installs chromium and chromium-driver"
    );
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens.toml");
    std::fs::write(&tokens, format!("allow_anonymous_view = true\n[[tokens]]\nname = \"alice\"\nrole = \"supervisor\"\ntoken = \"{ALICE}\"\n")).unwrap();
    // The browser first: Chromium can take seconds to start on a loaded machine, and the
    // demo's dive (12 s at --speed 5) starts playing as soon as its stages are up, so a
    // browser started after the dashboard could open the page after diver 0 had stopped.
    let port = free_port();
    let log = std::fs::File::create(dir.path().join("chromedriver.log")).unwrap();
    let _driver =
        Driver(Command::new("/usr/bin/chromedriver").arg(format!("--port={port}")).process_group(0).stdout(Stdio::null()).stderr(log).spawn().unwrap());
    let profile = dir.path().join("chromium-profile");
    let caps = json!({
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic", "--window-size=1400,1300",
                     "--autoplay-policy=no-user-gesture-required", format!("--user-data-dir={}", profile.display())]
        }
    });
    let caps = match caps {
        Value::Object(m) => m,
        _ => unreachable!(),
    };
    let t0 = Instant::now();
    let c = loop {
        match ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps.clone())
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
        {
            Ok(c) => break c,
            Err(e) => {
                assert!(t0.elapsed() < Duration::from_secs(30), "cannot start Chromium through chromedriver: {e}");
                tokio::time::sleep(Duration::from_millis(300)).await;
            }
        }
    };
    let demo_out = dir.path().join("demo");
    let http = format!("127.0.0.1:{}", free_port());
    let model = repo("models/default/cnn_cw-trans");
    let mut children = Children::new(dir.path());
    children.spawn(
        "demo",
        &[
            "demo",
            "--duration",
            "60",
            "--speed",
            "5",
            "--model",
            path_str(&model),
            "--out-dir",
            path_str(&demo_out),
            "--http",
            &http,
            "--tokens-file",
            path_str(&tokens),
            "--exit-after-s",
            "120",
        ],
    );
    let base = format!("http://{http}");
    let t0 = Instant::now();
    while !reqwest::get(format!("{base}/healthz")).await.is_ok_and(|r| r.status().is_success()) {
        assert!(t0.elapsed() < Duration::from_secs(90), "the demo's dashboard did not come up on {base}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    c.goto(&base).await.unwrap();
    let tile = "return document.querySelector('#tile-sim-auv-0')?.dataset.state ?? null";
    // Diver 0's evidence meter, sampled in the page every 100 ms (each change kept), so that
    // the test sees it move however the dive's pace falls against the WebDriver calls.
    js(
        &c,
        "window.meterLog = []; setInterval(() => { const b = document.querySelector('#diver-sim-auv-0 .evidence'); \
         if (!b || b.hidden) return; const m = b.querySelector('meter'); \
         const e = { value: m.value, state: document.querySelector('#tile-sim-auv-0').dataset.state, rule: b.dataset.rule, \
         still: b.querySelector('.evidence-still').textContent, text: b.querySelector('.evidence-text').textContent, \
         label: m.getAttribute('aria-label'), valuetext: m.getAttribute('aria-valuetext') }; \
         const last = window.meterLog[window.meterLog.length - 1]; \
         if (!last || last.value !== e.value || last.still !== e.still || last.state !== e.state) window.meterLog.push(e); }, 100); return null",
    )
    .await;

    // Live data arrives and diver 0 swims first (every state the tile shows is kept in the
    // page, so a WebDriver call slowed by the machine's load cannot miss a short one).
    js(
        &c,
        "window.stateLog = []; setInterval(() => { const s = document.querySelector('#tile-sim-auv-0')?.dataset.state; \
         if (s && window.stateLog[window.stateLog.length - 1] !== s) window.stateLog.push(s); }, 50); return null",
    )
    .await;
    wait_for(&c, "return window.stateLog.includes('SWIMMING')", json!(true), Duration::from_secs(90), "diver 0's tile swimming").await;
    assert_eq!(js(&c, "return document.body.dataset.link").await, json!("live"));
    screenshot(&c, "1-swimming.png").await;

    // The simulated stop (from the dive's ground truth, which the demo wrote before serving):
    // the tile turns red for a state entered after it, and the alarm takes over, sounding.
    let stop_ns = {
        let r = diverwatch_recording::RecordingReader::open(&demo_out.join("dive.mcap")).unwrap();
        let mut stop = None;
        for m in r.messages().unwrap() {
            let m = m.unwrap();
            if let Some(diverwatch_proto::KeyExpr { topic: diverwatch_proto::Topic::Label { track: 0 }, .. }) = diverwatch_proto::KeyExpr::parse(&m.topic) {
                let l: diverwatch_proto::GroundTruthLabel = r.decode(&m).unwrap();
                if l.stop_ns.is_some() {
                    stop = l.stop_ns;
                    break;
                }
            }
        }
        stop.expect("diver 0 stops in the demo's dive")
    };
    let after_stop =
        format!("const t = document.querySelector('#tile-sim-auv-0'); return t.dataset.state === 'NOT_SWIMMING' && Number(t.dataset.sinceNs) >= {stop_ns}");
    wait_for(&c, &after_stop, json!(true), Duration::from_secs(90), "diver 0's tile red after the true stop").await;
    let red = js(&c, "return getComputedStyle(document.querySelector('#tile-sim-auv-0')).backgroundColor").await;
    assert_eq!(red, json!("rgb(215, 38, 61)"), "the NOT SWIMMING tile is red");
    wait_for(&c, "return document.querySelector('#alarm').hidden", json!(false), Duration::from_secs(30), "the alarm banner").await;
    wait_for(&c, "return !!document.querySelector('#ack-sim-auv-0')", json!(true), Duration::from_secs(10), "diver 0 in the alarm").await;
    assert_eq!(js(&c, "return document.body.dataset.audio").await, json!("alarm"), "the WebAudio alarm is sounding");
    screenshot(&c, "2-alarm.png").await;

    // The evidence meter of diver 0 was there while it swam, filled at the stop, and counted
    // the seconds it stayed still (the demo runs the paper's rule: votes, threshold 4 of 7).
    // Let it see a few more state messages (one a second) of the stop first.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let log = js(&c, "return window.meterLog").await;
    let log = log.as_array().expect("the meter log");
    let swimming: Vec<&Value> = log.iter().filter(|e| e["state"] == "SWIMMING").collect();
    let stopped: Vec<&Value> = log.iter().filter(|e| e["state"] == "NOT_SWIMMING").collect();
    assert!(!swimming.is_empty() && !stopped.is_empty(), "the meter shown while swimming and after the stop: {log:?}");
    assert!(log.iter().all(|e| e["rule"] == "paper" && e["text"].as_str().is_some_and(|t| t.contains("votes not swimming"))), "{log:?}");
    assert!(
        log.iter().all(|e| e["label"] == "diver 0: evidence of a stop" && e["valuetext"].as_str().is_some_and(|t| t.contains("% of the alarm threshold"))),
        "accessible text: {log:?}"
    );
    let value = |e: &Value| e["value"].as_f64().unwrap_or(f64::NAN);
    assert!(swimming.iter().any(|e| value(e) < 1.0), "not full while swimming: {swimming:?}");
    assert!(stopped.iter().any(|e| value(e) >= 1.0), "full once stopped: {stopped:?}");
    let still_s: Vec<&str> = stopped.iter().filter_map(|e| e["still"].as_str()).filter(|s| s.starts_with("still for ")).collect();
    assert!(still_s.iter().collect::<std::collections::BTreeSet<_>>().len() >= 2, "the seconds still counted on: {stopped:?}");

    // Without a token the acknowledgement is refused and the alarm stays.
    // Clicked in the page, not through a found element: the banner re-renders whenever another
    // alert arrives, which would leave a WebDriver element reference stale.
    js(&c, "document.querySelector('#ack-sim-auv-0').click(); return null").await;
    wait_for(&c, "return document.querySelector('#ack-error').hidden", json!(false), Duration::from_secs(5), "the missing-token message").await;
    assert_eq!(js(&c, "return document.querySelector('#alarm').hidden").await, json!(false));

    // The supervisor types the token and acknowledges every diver in the banner (the dive can
    // raise more than one alert) until the robot's monitor has confirmed them all.
    c.find(Locator::Css("#ack-token")).await.unwrap().send_keys(ALICE).await.unwrap();
    let t0 = Instant::now();
    loop {
        if js(&c, "return document.querySelector('#alarm').hidden").await == json!(true) {
            tokio::time::sleep(Duration::from_millis(1500)).await;
            if js(&c, "return document.querySelector('#alarm').hidden").await == json!(true) {
                break;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "the alarm did not clear after acknowledging");
        js(&c, "document.querySelectorAll('.ack-button:not([disabled])').forEach((b) => b.click()); return null").await;
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    assert_eq!(js(&c, "return document.querySelector('#who').textContent").await, json!("alice (supervisor)"));
    assert_ne!(js(&c, "return document.body.dataset.audio").await, json!("alarm"), "the alarm sound stopped");
    // The tile is still red: acknowledging silences the alarm, it does not change what the robot sees.
    assert_eq!(js(&c, tile).await, json!("NOT_SWIMMING"));
    wait_for(&c, "return document.querySelectorAll('#acks-table tbody tr').length > 0", json!(true), Duration::from_secs(10), "the acks table").await;
    let shot = screenshot(&c, "3-acknowledged.png").await;
    if std::env::var_os("DIVERWATCH_UPDATE_DOCS").is_some() {
        std::fs::copy(&shot, repo("docs/dashboard.png")).unwrap();
    }
    c.close().await.unwrap();

    // Recorded: by the API (who, when) and in the demo's SQLite alert store, with the robot's
    // confirmation.
    let acks: Value = reqwest::get(format!("{base}/api/acks")).await.unwrap().text().await.unwrap().parse::<serde_json::Value>().unwrap();
    let mine: Vec<&Value> = acks["acks"].as_array().unwrap().iter().filter(|a| a["track_id"] == 0 && a["robot"] == "sim-auv").collect();
    assert!(!mine.is_empty(), "{acks}");
    assert!(mine.iter().all(|a| a["by"] == "alice" && a["at_ms"].as_i64().unwrap() > 0), "{acks}");
    let store = diverwatch_alerts::AlertStore::open(demo_out.join("topside.db")).unwrap();
    let recorded = store.ack_requests(Some("sim-auv"), 100).unwrap();
    let d0: Vec<_> = recorded.iter().filter(|a| a.track_id == 0).collect();
    assert!(!d0.is_empty() && d0.iter().all(|a| a.by == "alice"), "{recorded:?}");
    assert!(d0.iter().any(|a| a.confirmed_ns.is_some()), "the monitor's acknowledged alert confirmed it: {recorded:?}");
}
