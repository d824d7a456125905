//! Child processes of the real binary for the end-to-end tests: spawn, SIGTERM, kill on drop,
//! a router on a free port, waiting for stages' heartbeats, and scraping a stage's metrics.

use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_proto::Heartbeat;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Every child process of a test; killed on drop, even when the test fails. On failure their
/// stderr is printed, which is what one needs to see then.
pub struct Children {
    pub dir: PathBuf,
    pub procs: Vec<(String, Child)>,
}

impl Children {
    pub fn new(dir: &Path) -> Self {
        Children { dir: dir.to_path_buf(), procs: Vec::new() }
    }

    pub fn spawn(&mut self, name: &str, args: &[&str]) -> u32 {
        let log = File::create(self.dir.join(format!("{name}.log"))).expect("cannot create the child log file");
        let child = Command::new(env!("CARGO_BIN_EXE_diverwatch"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start diverwatch {name}: {e}"));
        let pid = child.id();
        self.procs.push((name.to_string(), child));
        pid
    }

    pub fn get(&mut self, name: &str) -> &mut Child {
        &mut self.procs.iter_mut().find(|(n, _)| n == name).expect("no child process of that name").1
    }

    /// SIGTERM, as systemd would, then waits for a clean exit.
    pub fn terminate(&mut self, name: &str, within: Duration) -> std::process::ExitStatus {
        let child = self.get(name);
        let ok = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("cannot run kill").success();
        assert!(ok, "kill -TERM {name}");
        let t0 = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("cannot poll the child process") {
                return status;
            }
            assert!(t0.elapsed() < within, "{name} did not exit within {within:?} of SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.procs {
            let _ = c.kill();
            let _ = c.wait();
        }
        if std::thread::panicking() {
            for (name, _) in &self.procs {
                let log = std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default();
                let tail: String = log.lines().rev().take(20).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n");
                eprintln!("--- {name} stderr (tail) ---\n{tail}");
            }
        }
    }
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("cannot bind a free port").local_addr().expect("a bound listener has an address").port()
}

/// Starts `diverwatch router` on a free port; returns its endpoint once it accepts.
pub fn start_router(children: &mut Children) -> String {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    children.spawn("router", &["router", "--listen", &ep]);
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "router did not listen on {ep}");
        std::thread::sleep(Duration::from_millis(50));
    }
    ep
}

/// Waits until every stage in `stages` has sent a heartbeat: it is connected and its
/// subscriptions are declared (each stage subscribes before its first heartbeat).
pub async fn wait_for_stages(sub: &diverwatch_node::Subscription, stages: &[&str], within: Duration) -> BTreeMap<String, Heartbeat> {
    let mut seen = BTreeMap::new();
    let t0 = Instant::now();
    while !stages.iter().all(|s| seen.contains_key(*s)) {
        let left = within.checked_sub(t0.elapsed()).unwrap_or_else(|| panic!("stages not up: saw {:?}, wanted {stages:?}", seen.keys()));
        if let Ok(Some(m)) = tokio::time::timeout(left, sub.recv::<Heartbeat>()).await {
            seen.insert(m.msg.stage.clone(), m.msg);
        }
    }
    seen
}

/// A test client of the router at `ep`. Retried for up to 20 s: on a loaded machine the router
/// may accept TCP before its Zenoh transport answers, and a first connect then times out.
pub async fn client(ep: &str, stage: &str) -> Node {
    let cfg = NodeConfig { mode: Mode::Client, connect: vec![ep.to_string()], ..NodeConfig::default() };
    let t0 = Instant::now();
    loop {
        match Node::open(&cfg, "test", stage).await {
            Ok(n) => return n,
            Err(e) if t0.elapsed() < Duration::from_secs(20) => {
                eprintln!("test client: {e}; retrying");
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            Err(e) => panic!("test client cannot join the router at {ep}: {e}"),
        }
    }
}

/// `GET path` over HTTP/1.1 on `addr`; returns the status line, the headers and the body.
pub fn http_get(addr: &str, path: &str) -> (String, String, String) {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("cannot set the read timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").expect("cannot send the request");
    let mut raw = String::new();
    s.read_to_string(&mut raw).expect("cannot read the response");
    let (head, body) = raw.split_once("\r\n\r\n").unwrap_or((&raw, ""));
    let (status, headers) = head.split_once("\r\n").unwrap_or((head, ""));
    (status.to_string(), headers.to_lowercase(), body.to_string())
}

/// The value of the sample `name{labels}` in Prometheus text, 0 if absent.
pub fn sample(text: &str, series: &str) -> f64 {
    text.lines().find_map(|l| l.strip_prefix(series).and_then(|v| v.trim().parse::<f64>().ok())).unwrap_or(0.0)
}

/// The address a stage printed for its metrics ("<stage>: metrics on http://ADDR/metrics").
pub fn metrics_addr(log: &Path, within: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(rest) = text.lines().find_map(|l| l.split_once("metrics on http://").map(|(_, r)| r.to_string())) {
            return rest.trim_end_matches("/metrics").to_string();
        }
        assert!(t0.elapsed() < within, "no metrics address in {}:\n{text}", log.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}
