//! `diverwatch bench-scale`: N robots into one topside. For each N, one router, N `diverwatch
//! source` processes replaying simulated dives (synthetic, 2 divers each, at recorded speed)
//! under distinct robot names, and one features (`imu`) + `classify` + `monitor` on the
//! topside side, all separate OS processes on loopback. It reports each stage's per-hop latency
//! (from the stages' own heartbeats) and CPU (from /proc/<pid>/stat over the replay).

use crate::shared::median;
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_proto::Heartbeat;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct BenchScaleArgs {
    /// Robot counts to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    pub robots: Vec<usize>,
    /// Seconds of dive each source replays, in real time (10 frames/s x 2 divers per robot);
    /// the first 6 s (first windows filling) are left out of the figures.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Model the classify stage serves.
    #[arg(long, default_value = "models/default/cnn_cw-trans")]
    pub model: PathBuf,
    /// Directory for the simulated recordings and the processes' logs (default: a temporary one).
    #[arg(long)]
    pub work: Option<PathBuf>,
}

/// The figures of one stage in one run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StageFigures {
    pub stage: String,
    /// Processes of this stage (N for the sources).
    pub processes: usize,
    /// CPU over the replay, percent of one core, all processes of the stage together.
    pub cpu_percent: f64,
    /// Median over the replay's heartbeat periods of the messages received per second.
    pub rate_in_hz: Option<f64>,
    /// Median over the replay's heartbeat periods of each period's per-hop latency p50, ms.
    pub latency_ms_p50: Option<f64>,
    /// Median over the periods of each period's p99, ms.
    pub latency_ms_p99: Option<f64>,
    /// Worst period's p99, ms.
    pub latency_ms_p99_max: Option<f64>,
    /// Heartbeat periods these figures come from.
    pub periods: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunFigures {
    pub robots: usize,
    pub divers_per_robot: usize,
    pub seconds: f64,
    pub stages: Vec<StageFigures>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScaleReport {
    pub synthetic: bool,
    pub machine: String,
    pub runs: Vec<RunFigures>,
}

/// A stage's figures from its heartbeats of the measured span and its CPU time.
pub fn stage_figures(stage: &str, processes: usize, cpu_percent: f64, beats: &[Heartbeat]) -> StageFigures {
    let timed: Vec<&Heartbeat> = beats.iter().filter(|h| h.latency_samples > 0).collect();
    let p50: Vec<f64> = timed.iter().map(|h| h.latency_ms_p50).collect();
    let p99: Vec<f64> = timed.iter().map(|h| h.latency_ms_p99).collect();
    let rates: Vec<f64> = beats.iter().map(|h| h.rate_in_hz).collect();
    StageFigures {
        stage: stage.to_string(),
        processes,
        cpu_percent,
        rate_in_hz: median(&rates),
        latency_ms_p50: median(&p50),
        latency_ms_p99: median(&p99),
        latency_ms_p99_max: p99.iter().copied().reduce(f64::max),
        periods: beats.len(),
    }
}

/// utime + stime of a process, in clock ticks, from /proc/<pid>/stat.
fn cpu_ticks(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count from after it.
    let rest = &text[text.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 of the whole line are the 12th and 13th after the name.
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

fn clock_ticks_per_second() -> f64 {
    Command::new("getconf").arg("CLK_TCK").output().ok().and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse::<f64>().ok()).unwrap_or(100.0)
}

/// One spawned process of the run, its CPU ticks at the start of the replay and the newest read.
struct Proc {
    stage: &'static str,
    child: Child,
    start_ticks: u64,
    last_ticks: u64,
}

impl Proc {
    fn sample(&mut self) {
        if let Some(t) = cpu_ticks(self.child.id()) {
            self.last_ticks = t;
        }
    }
}

/// Every process of one run; all killed on drop, whatever happened.
struct Procs {
    exe: PathBuf,
    logs: PathBuf,
    list: Vec<Proc>,
}

impl Procs {
    fn spawn(&mut self, stage: &'static str, name: &str, args: &[String]) -> Result<()> {
        let log = File::create(self.logs.join(format!("{name}.log"))).with_context(|| format!("log of {name}"))?;
        let child = Command::new(&self.exe).args(args).stdout(Stdio::null()).stderr(log).spawn().with_context(|| format!("cannot start diverwatch {name}"))?;
        self.list.push(Proc { stage, child, start_ticks: 0, last_ticks: 0 });
        Ok(())
    }

    fn sample(&mut self) {
        for p in &mut self.list {
            p.sample();
        }
    }

    /// Fails if a long-running stage exited (a source may finish).
    fn check_alive(&mut self) -> Result<()> {
        for p in &mut self.list {
            if p.stage != "source"
                && let Some(status) = p.child.try_wait()?
            {
                bail!("stage {} exited early with {status}; see its log in {}", p.stage, self.logs.display());
            }
        }
        Ok(())
    }

    /// SIGTERM to every process still running, then a kill after a grace period.
    fn terminate(&mut self) {
        for p in &mut self.list {
            if matches!(p.child.try_wait(), Ok(None)) {
                let _ = Command::new("kill").args(["-TERM", &p.child.id().to_string()]).status();
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) && self.list.iter_mut().any(|p| matches!(p.child.try_wait(), Ok(None))) {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for p in &mut self.list {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

const DIVERS: usize = 2;
/// The start of the replay left out of every figure: sources connecting and the first window
/// of each diver filling (N + 2 = 52 poses at 10 Hz).
const WARMUP: Duration = Duration::from_secs(6);

/// One run with `n` robots.
async fn run_one(exe: &Path, work: &Path, recordings: &[PathBuf], n: usize, seconds: f64, model: &Path) -> Result<RunFigures> {
    let logs = work.join(format!("logs-{n}"));
    std::fs::create_dir_all(&logs)?;
    let mut procs = Procs { exe: exe.to_path_buf(), logs: logs.clone(), list: Vec::new() };
    let port = free_port()?;
    let ep = format!("tcp/127.0.0.1:{port}");
    procs.spawn("router", "router", &strings(&["router", "--listen", &ep, "--robot", "topside"]))?;
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if t0.elapsed() > Duration::from_secs(30) {
            bail!("the router did not listen on {ep} within 30 s; see {}", logs.display());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let client = ["--mode", "client", "--connect", ep.as_str(), "--robot", "topside"];
    let model_s = model.to_str().ok_or_else(|| anyhow!("--model path is not UTF-8"))?;
    let with = |a: &[&str]| strings(&[a, &client[..]].concat());
    procs.spawn("features", "features", &with(&["imu", "--layout", "trans", "--n", "50"]))?;
    procs.spawn("classify", "classify", &with(&["classify", "--model", model_s]))?;
    // The features and classify stages serve every robot under the name `topside`.
    procs.spawn("monitor", "monitor", &with(&["monitor", "--shared-robot", "topside"]))?;

    let observer = Node::open(&NodeConfig { mode: Mode::Client, connect: vec![ep.clone()], ..NodeConfig::default() }, "bench", "bench")
        .await
        .context("the benchmark's own Zenoh client")?;
    let health = observer.subscribe("diverwatch/*/health/*").await?;
    let up = Instant::now();
    let mut seen = std::collections::BTreeSet::new();
    while !["features", "classify", "monitor", "router"].iter().all(|s| seen.contains(*s)) {
        if up.elapsed() > Duration::from_secs(60) {
            bail!("stages not up after 60 s (saw {seen:?}); see {}", logs.display());
        }
        procs.check_alive()?;
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(500), health.recv::<Heartbeat>()).await {
            seen.insert(m.msg.stage);
        }
    }

    procs.sample();
    for (i, rec) in recordings.iter().take(n).enumerate() {
        let robot = format!("auv-{}", i + 1);
        let rec_s = rec.to_str().ok_or_else(|| anyhow!("recording path is not UTF-8"))?;
        let args = strings(&["source", "--recording", rec_s, "--as-robot", &robot, "--speed", "1", "--mode", "client", "--connect", &ep]);
        procs.spawn("source", &format!("source-{robot}"), &args)?;
    }
    let replay_start = Instant::now();
    let measure_from = replay_start + WARMUP;
    let replay_for = Duration::from_secs_f64(seconds);
    let mut beats: BTreeMap<String, Vec<Heartbeat>> = BTreeMap::new();
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    let mut measuring: Option<Instant> = None;
    while replay_start.elapsed() < replay_for {
        tokio::select! {
            m = health.recv::<Heartbeat>() => {
                let Some(m) = m else { bail!("the benchmark's Zenoh session closed") };
                if measuring.is_some() && m.key.robot == "topside" {
                    beats.entry(m.msg.stage.clone()).or_default().push(m.msg);
                }
            }
            _ = tick.tick() => {
                procs.sample();
                procs.check_alive()?;
                if measuring.is_none() && Instant::now() >= measure_from {
                    for p in &mut procs.list {
                        p.start_ticks = p.last_ticks;
                    }
                    measuring = Some(Instant::now());
                }
            }
        }
    }
    procs.sample();
    let wall = measuring.map_or(0.0, |t| t.elapsed().as_secs_f64()).max(1e-3);
    let hz = clock_ticks_per_second();
    let mut cpu: BTreeMap<&'static str, (usize, f64)> = BTreeMap::new();
    for p in &procs.list {
        let e = cpu.entry(p.stage).or_default();
        e.0 += 1;
        e.1 += p.last_ticks.saturating_sub(p.start_ticks) as f64 / hz / wall * 100.0;
    }
    observer.close().await;
    procs.terminate();

    let mut stages = Vec::new();
    for stage in ["router", "source", "features", "classify", "monitor"] {
        let (k, c) = cpu.get(stage).copied().unwrap_or_default();
        let b = beats.get(stage).map(Vec::as_slice).unwrap_or(&[]);
        stages.push(stage_figures(stage, k, c, b));
    }
    Ok(RunFigures { robots: n, divers_per_robot: DIVERS, seconds, stages })
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| t.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|s| s.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".to_string());
    format!("{cores} cores, {cpu}")
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

/// The report as a table.
pub fn table(r: &ScaleReport) -> String {
    let mut out = format!("bench-scale (synthetic dives, {DIVERS} divers per robot; {})\n", r.machine);
    out += "robots  stage     procs  cpu %   in/s    hop p50 ms  hop p99 ms  worst p99 ms  periods\n";
    for run in &r.runs {
        for s in &run.stages {
            out += &format!(
                "{:<7} {:<9} {:<6} {:<7.1} {:<7} {:<11} {:<11} {:<13} {}\n",
                run.robots,
                s.stage,
                s.processes,
                s.cpu_percent,
                opt(s.rate_in_hz, 1),
                opt(s.latency_ms_p50, 2),
                opt(s.latency_ms_p99, 2),
                opt(s.latency_ms_p99_max, 2),
                s.periods
            );
        }
    }
    out
}

pub fn run(a: BenchScaleArgs) -> Result<()> {
    if a.robots.is_empty() || a.robots.contains(&0) {
        bail!("--robots must list positive robot counts, e.g. 1,4,8");
    }
    if !(a.seconds.is_finite() && a.seconds >= 10.0) {
        bail!("--seconds must be at least 10 (the first {} s are warm-up), got {}", WARMUP.as_secs(), a.seconds);
    }
    if !a.model.join("card.json").exists() {
        bail!("--model {}: no card.json there (a directory written by `diverwatch train`)", a.model.display());
    }
    let exe = std::env::current_exe().context("cannot find the diverwatch binary")?;
    let tmp;
    let work = match &a.work {
        Some(w) => {
            std::fs::create_dir_all(w).with_context(|| format!("--work {}", w.display()))?;
            w.clone()
        }
        None => {
            tmp = tempfile::tempdir()?;
            tmp.path().to_path_buf()
        }
    };
    let max_n = a.robots.iter().copied().max().unwrap_or(1);
    let mut recordings = Vec::new();
    for i in 0..max_n {
        let out = work.join(format!("dive-{i}.mcap"));
        let st = Command::new(&exe)
            .args(["simulate", "--seed", &(500 + i).to_string(), "--divers", &DIVERS.to_string()])
            .args(["--duration", &format!("{}", a.seconds + 3.0)])
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .status()
            .context("diverwatch simulate")?;
        if !st.success() {
            bail!("diverwatch simulate for robot {} failed", i + 1);
        }
        recordings.push(out);
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let mut runs = Vec::new();
    for &n in &a.robots {
        eprintln!("bench-scale: {n} robot(s), {} s ...", a.seconds);
        runs.push(rt.block_on(run_one(&exe, &work, &recordings, n, a.seconds, &a.model))?);
    }
    let report = ScaleReport { synthetic: true, machine: machine(), runs };
    print!("{}", table(&report));
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?).with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Header;

    fn beat(p50: f64, p99: f64, samples: u64, rate: f64) -> Heartbeat {
        Heartbeat {
            header: Header { robot: "topside".into(), seq: 0, capture_ns: 0 },
            stage: "features".into(),
            uptime_s: 1.0,
            messages_in: 0,
            messages_out: 0,
            dropped: 0,
            latency_ms_p50: p50,
            latency_ms_p99: p99,
            latency_samples: samples,
            rate_in_hz: rate,
            rate_out_hz: 0.0,
        }
    }

    #[test]
    fn periods_without_timestamped_messages_do_not_count_as_zero_latency() {
        let f = stage_figures("features", 1, 12.5, &[beat(1.0, 5.0, 20, 20.0), beat(0.0, 0.0, 0, 0.0), beat(3.0, 9.0, 20, 20.0)]);
        assert_eq!(f.latency_ms_p50, Some(2.0));
        assert_eq!(f.latency_ms_p99, Some(7.0));
        assert_eq!(f.latency_ms_p99_max, Some(9.0));
        assert_eq!(f.rate_in_hz, Some(20.0));
        assert_eq!(f.periods, 3);
    }

    #[test]
    fn cpu_ticks_of_this_process_are_read() {
        assert!(cpu_ticks(std::process::id()).is_some());
        assert_eq!(cpu_ticks(u32::MAX), None);
    }
}
