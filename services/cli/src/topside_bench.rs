//! `diverwatch bench-topside`: the dashboard server's fan-out benchmark. A `diverwatch topside`
//! child process on loopback, one publisher node playing a simulated robot at --hz, and
//! --clients browsers on the event stream: latency from publication to each client, events
//! delivered, the server's CPU and memory.

use crate::service_node::block_on;
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_node::{Mode, Node, NodeConfig};
use diverwatch_pipeline::Stamper;
use diverwatch_proto::{
    DiverState, DiverStateKind, FeatureLayout, FrameMeta, ImuWindow, KeyExpr, Keypoint2d, Pose3d, PoseFrame, PoseSource, Prediction, Topic, TrackedPose2d,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Args)]
pub struct BenchTopsideArgs {
    /// Browsers to connect to the event stream (server-sent events on loopback).
    #[arg(long, default_value_t = 100)]
    pub clients: usize,
    /// Publishing rate: every tick, per diver a state, a prediction, a 3D and a 2D pose and a
    /// pseudo-IMU window (33 x 50), plus one camera frame.
    #[arg(long, default_value_t = 10.0)]
    pub hz: f64,
    /// Divers of the one simulated robot.
    #[arg(long, default_value_t = 2)]
    pub divers: u32,
    /// Measured seconds (after the warm-up).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seconds of publishing before measuring.
    #[arg(long, default_value_t = 3.0)]
    pub warmup_s: f64,
    /// Print the result as JSON too.
    #[arg(long)]
    pub json: bool,
}

fn wall_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as i64).unwrap_or(0)
}

/// CPU seconds (user + system) of a process so far, from /proc/<pid>/stat. Linux reports
/// them in USER_HZ = 100 ticks per second on every architecture we run on.
fn cpu_seconds(pid: &str) -> Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).with_context(|| format!("cannot read /proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).ok_or_else(|| anyhow!("unexpected /proc/{pid}/stat"))?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| -> Result<f64> { Ok(f.get(i).ok_or_else(|| anyhow!("short /proc/{pid}/stat"))?.parse::<f64>()?) };
    // utime and stime are fields 14 and 15 of stat; `rest` starts at field 3.
    Ok((ticks(11)? + ticks(12)?) / 100.0)
}

fn rss_mib(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The capture time an event carries: the first `"capture_ns":` in its JSON (the message
/// header's, or the compact window's).
fn capture_ns_of(data: &str) -> Option<i64> {
    let i = data.find("\"capture_ns\":")? + "\"capture_ns\":".len();
    let digits: String = data[i..].chars().take_while(|c| c.is_ascii_digit() || *c == '-').collect();
    digits.parse().ok()
}

/// What one client saw while measuring.
#[derive(Default)]
struct ClientStats {
    latencies_ms: Vec<f64>,
    events: u64,
    lagged: u64,
}

async fn sse_client(url: String, window: Arc<std::sync::Mutex<(i64, i64)>>, stop: Arc<std::sync::atomic::AtomicBool>) -> Result<ClientStats> {
    use std::sync::atomic::Ordering;
    let client = reqwest::Client::builder().build()?;
    let mut res = client.get(&url).send().await?.error_for_status()?;
    let mut buf = String::new();
    let mut st = ClientStats::default();
    while !stop.load(Ordering::Relaxed) {
        let chunk = match tokio::time::timeout(Duration::from_millis(500), res.chunk()).await {
            Ok(c) => c?,
            Err(_) => continue,
        };
        let Some(chunk) = chunk else { break };
        let now = wall_ns();
        buf.push_str(&String::from_utf8_lossy(&chunk));
        let (from, to) = *window.lock().map_err(|_| anyhow!("poisoned"))?;
        while let Some(i) = buf.find("\n\n") {
            let frame: String = buf.drain(..i + 2).collect();
            if frame.starts_with("event: lagged") {
                st.lagged += 1;
                continue;
            }
            let Some(data) = frame.strip_prefix("data: ") else { continue };
            // The topside's own heartbeat carries the newest capture time it saw: not one of ours.
            if data.contains("\"topic\":\"health\"") {
                continue;
            }
            if let Some(t) = capture_ns_of(data)
                && t >= from
                && t < to
            {
                st.events += 1;
                st.latencies_ms.push((now - t) as f64 * 1e-6);
            }
        }
    }
    Ok(st)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// One tick's messages of the simulated robot `bench`.
async fn publish_tick(node: &Node, stamp: &mut Stamper, divers: u32, frame_index: u64) -> Result<u64> {
    let robot = "bench";
    let t = wall_ns();
    let mut h = || stamp.header(robot, t);
    let mut sent = 0u64;
    node.publish(
        &KeyExpr::new(robot, Topic::Frame { camera: "front".into() }),
        &FrameMeta { header: h(), camera: "front".into(), width: 640, height: 360, frame_index },
    )
    .await?;
    sent += 1;
    for track in 0..divers {
        let phase = frame_index as f64 * 0.1 + track as f64;
        let joints: Vec<[f64; 3]> = (0..12).map(|j| [0.1 * j as f64 + 0.05 * phase.sin(), 0.05 * j as f64, 4.0 + 0.1 * phase.cos()]).collect();
        node.publish(
            &KeyExpr::new(robot, Topic::Pose3d { track }),
            &Pose3d {
                header: h(),
                track_id: track,
                source: PoseSource::SimulatedObservation,
                frame: PoseFrame::Camera,
                joints: joints.clone(),
                confidence: vec![0.9; 12],
                delay_ns: 0,
            },
        )
        .await?;
        let kp: Vec<Keypoint2d> =
            joints.iter().map(|j| Keypoint2d { x: (320.0 + 100.0 * j[0]) as f32, y: (180.0 + 100.0 * j[1]) as f32, confidence: 0.9 }).collect();
        node.publish(
            &KeyExpr::new(robot, Topic::Pose2d { track }),
            &TrackedPose2d {
                header: h(),
                camera: "front".into(),
                track_id: track,
                layout: "canonical12".into(),
                bbox: [300.0, 160.0, 440.0, 260.0],
                score: 0.9,
                keypoints: kp,
            },
        )
        .await?;
        let n = 50usize;
        let data: Vec<f32> = (0..n * 33).map(|i| ((i as f64 * 0.37 + phase).sin() * 2.0) as f32).collect();
        node.publish(
            &KeyExpr::new(robot, Topic::Imu { track }),
            &ImuWindow { header: h(), track_id: track, layout: FeatureLayout::Trans, n, dt: 0.1, start_ns: t - 4_900_000_000, end_ns: t, data },
        )
        .await?;
        node.publish(
            &KeyExpr::new(robot, Topic::Prediction { track }),
            &Prediction { header: h(), track_id: track, model: "bench".into(), label: 1, probabilities: [0.1, 0.9], window_end_ns: t },
        )
        .await?;
        node.publish(
            &KeyExpr::new(robot, Topic::State { track }),
            &DiverState {
                header: h(),
                track_id: track,
                state: DiverStateKind::Swimming,
                since_ns: t - 10_000_000_000,
                reason: "bench".into(),
                recent_predictions: vec![1; 15],
                alert_latched: false,
                evidence: None,
            },
        )
        .await?;
        sent += 5;
    }
    Ok(sent)
}

/// `diverwatch bench-topside`: `diverwatch topside` as a child process, `--clients` event
/// streams on loopback, one simulated robot publishing at `--hz` over Zenoh; reports the
/// server's CPU and the delivery latency (publish to browser receipt, same wall clock).
pub fn bench(a: BenchTopsideArgs) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    if a.clients == 0 || !(a.hz > 0.0 && a.hz.is_finite()) || a.seconds.is_nan() || a.seconds <= 0.0 {
        bail!("--clients, --hz and --seconds must be positive");
    }
    let free = || -> Result<u16> { Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port()) };
    let (zport, hport) = (free()?, free()?);
    let ep = format!("tcp/127.0.0.1:{zport}");
    let http = format!("127.0.0.1:{hport}");
    let exe = std::env::current_exe().context("cannot find the diverwatch binary")?;
    // Room for every client, beyond the default connection cap if need be.
    let cap = (a.clients + 16).max(diverwatch_topside::serve::Limits::default().max_connections).to_string();
    let mut child = std::process::Command::new(exe)
        .args(["topside", "--listen", &ep, "--http", &http, "--anonymous-view", "--robot", "bench-topside", "--max-connections", &cap])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("cannot start diverwatch topside")?;
    let pid = child.id().to_string();
    let r = block_on(async {
        let node = Node::open(&NodeConfig { mode: Mode::Peer, connect: vec![ep.clone()], ..NodeConfig::default() }, "bench", "bench-publisher").await?;
        let base = format!("http://{http}");
        let probe = reqwest::Client::builder().build()?;
        let health = |probe: reqwest::Client, base: String| async move {
            let v: serde_json::Value = serde_json::from_str(&probe.get(format!("{base}/healthz")).send().await?.error_for_status()?.text().await?)?;
            anyhow::Ok(v)
        };
        let t0 = Instant::now();
        while health(probe.clone(), base.clone()).await.is_err() {
            if t0.elapsed() > Duration::from_secs(30) {
                bail!("the topside did not answer on {base} within 30 s");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let window = Arc::new(std::sync::Mutex::new((i64::MAX, i64::MAX)));
        let stop = Arc::new(AtomicBool::new(false));
        let clients: Vec<_> = (0..a.clients).map(|_| tokio::spawn(sse_client(format!("{base}/api/events"), window.clone(), stop.clone()))).collect();
        loop {
            let v = health(probe.clone(), base.clone()).await?;
            if v["clients"].as_u64().unwrap_or(0) as usize >= a.clients {
                break;
            }
            if t0.elapsed() > Duration::from_secs(60) {
                bail!("only {} of {} clients connected", v["clients"], a.clients);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let period = Duration::from_secs_f64(1.0 / a.hz);
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut frame = 0u64;
        // The bench robot's headers, one sequence from 0 over warm-up and measurement.
        let mut stamp = Stamper::starting_at(0);
        let warm_end = Instant::now() + Duration::from_secs_f64(a.warmup_s);
        while Instant::now() < warm_end {
            tick.tick().await;
            publish_tick(&node, &mut stamp, a.divers, frame).await?;
            frame += 1;
        }
        let streams = health(probe.clone(), base.clone()).await?["streams"].as_u64().unwrap_or(0);
        if streams == 0 {
            bail!("the topside received nothing over Zenoh during the warm-up");
        }
        let from = wall_ns();
        *window.lock().map_err(|_| anyhow!("poisoned"))? = (from, i64::MAX);
        let (cpu0, bench_cpu0, m0) = (cpu_seconds(&pid)?, cpu_seconds("self")?, Instant::now());
        let mut published = 0u64;
        let end = Instant::now() + Duration::from_secs_f64(a.seconds);
        while Instant::now() < end {
            tick.tick().await;
            published += publish_tick(&node, &mut stamp, a.divers, frame).await?;
            frame += 1;
        }
        let to = wall_ns();
        window.lock().map_err(|_| anyhow!("poisoned"))?.1 = to;
        let (cpu1, bench_cpu1, elapsed) = (cpu_seconds(&pid)?, cpu_seconds("self")?, m0.elapsed().as_secs_f64());
        let rss = rss_mib(&pid);
        // Let the last events arrive, then stop the clients.
        tokio::time::sleep(Duration::from_secs(1)).await;
        stop.store(true, Ordering::Relaxed);
        let mut lat = Vec::new();
        let (mut events, mut lagged, mut failed) = (0u64, 0u64, 0usize);
        for c in clients {
            match c.await {
                Ok(Ok(s)) => {
                    events += s.events;
                    lagged += s.lagged;
                    lat.extend(s.latencies_ms);
                }
                _ => failed += 1,
            }
        }
        node.close().await;
        lat.sort_by(|a, b| a.total_cmp(b));
        let expected = published * a.clients as u64;
        let server_cpu = 100.0 * (cpu1 - cpu0) / elapsed;
        let bench_cpu = 100.0 * (bench_cpu1 - bench_cpu0) / elapsed;
        let p50 = percentile(&lat, 0.5);
        let p99 = percentile(&lat, 0.99);
        let max = lat.last().copied().unwrap_or(f64::NAN);
        println!(
            "topside fan-out: {} clients, {} Hz, {} divers ({} messages/s published, {} events/s delivered in all)",
            a.clients,
            a.hz,
            a.divers,
            (published as f64 / elapsed).round(),
            (events as f64 / elapsed).round()
        );
        println!(
            "  measured {:.1} s; delivered {events} of {expected} events ({:.2} %), {lagged} lag notices, {failed} clients failed",
            elapsed,
            100.0 * events as f64 / expected.max(1) as f64
        );
        println!("  delivery latency (publish -> client receipt): p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.2} ms");
        println!(
            "  server CPU {server_cpu:.1} % of one core, RSS {:.0} MiB; benchmark process (publisher + clients) {bench_cpu:.1} %",
            rss.unwrap_or(f64::NAN)
        );
        if a.json {
            let j = serde_json::json!({
                "clients": a.clients, "hz": a.hz, "divers": a.divers, "seconds": elapsed,
                "published": published, "expected_deliveries": expected, "delivered": events, "lagged": lagged, "failed_clients": failed,
                "latency_ms": { "p50": p50, "p99": p99, "max": max },
                "server_cpu_percent": server_cpu, "server_rss_mib": rss, "bench_cpu_percent": bench_cpu,
            });
            println!("{j}");
        }
        anyhow::Ok(())
    });
    let _ = child.kill();
    let _ = child.wait();
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_capture_time_is_read_from_an_event() {
        assert_eq!(capture_ns_of(r#"{"msg":{"header":{"robot":"r","seq":1,"capture_ns":123456}},"topic":"state"}"#), Some(123456));
        assert_eq!(capture_ns_of(r#"{"msg":{"capture_ns":-5,"rows":[]}}"#), Some(-5));
        assert_eq!(capture_ns_of("{}"), None);
    }

    #[test]
    fn percentiles_of_sorted_values() {
        let v: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
