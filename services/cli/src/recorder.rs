//! `diverwatch recorder`: every message under `diverwatch/**` into MCAP, crash-safe.
//!
//! The open chunk is closed and the file synced every `--flush-ms` (500 ms by default), so a
//! `kill -9` or a power loss loses at most that much; `diverwatch recover` rebuilds the summary
//! of a file left without one. With `--dir`, files are named `<robot>_<UTC start>_<seq>.mcap`,
//! rotated by `--rotate-mb` and `--rotate-s`, and served over Zenoh on
//! `diverwatch/<robot>/recordings/**` (list and slices, see `diverwatch logs`). Beside each
//! pose, keypoint and image message goes its Foxglove display message (`<topic>/foxglove`).

use crate::service_node::{NodeArgs, block_on, start, stop};
use anyhow::{Context, Result, anyhow};
use clap::Args;
use diverwatch_node::shutdown_signal;
use diverwatch_proto::{KeyExpr, Topic};
use diverwatch_recording::RecordingError;
use diverwatch_recording::rolling::{RollingConfig, RollingWriter, Target};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

#[derive(Debug, Clone, Args)]
pub struct RecorderArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// One MCAP file to write (never rotated); finished cleanly on Ctrl-C or SIGTERM.
    #[arg(long, required_unless_present = "dir", conflicts_with = "dir")]
    pub out: Option<PathBuf>,
    /// Directory of rotated files `<robot>_<YYYYMMDDTHHMMSSZ>_<seq>.mcap`, also served over
    /// Zenoh on `diverwatch/<robot>/recordings/**`.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Start a new file once the current one reaches this many MB (needs --dir).
    #[arg(long, requires = "dir")]
    pub rotate_mb: Option<f64>,
    /// Start a new file once the current one is this many seconds old (needs --dir).
    #[arg(long, requires = "dir")]
    pub rotate_s: Option<f64>,
    /// Close the chunk and sync the file this often, ms (1 to 1000): the most a crash loses.
    #[arg(long, default_value_t = 500)]
    pub flush_ms: u64,
    /// Mark every channel synthetic (recording a simulated dive).
    #[arg(long)]
    pub synthetic: bool,
    /// Leave out the Foxglove display channels (`<topic>/foxglove`).
    #[arg(long)]
    pub no_display: bool,
    /// With --dir: do not answer recording queries over Zenoh.
    #[arg(long)]
    pub no_serve: bool,
}

fn positive(flag: &str, v: Option<f64>) -> Result<Option<f64>> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => Err(anyhow!("{flag} must be a positive number, got {x}")),
        v => Ok(v),
    }
}

/// The writer's settings from the flags.
pub fn rolling_config(a: &RecorderArgs, robot: &str) -> Result<RollingConfig> {
    let target = match (&a.out, &a.dir) {
        (Some(f), None) => Target::File(f.clone()),
        (None, Some(d)) => Target::Dir(d.clone()),
        _ => return Err(anyhow!("give one of --out FILE or --dir DIR")),
    };
    let cfg = RollingConfig {
        target,
        robot: robot.to_string(),
        flush_every: Duration::from_millis(a.flush_ms),
        rotate_bytes: positive("--rotate-mb", a.rotate_mb)?.map(|mb| (mb * 1e6) as u64),
        rotate_after: positive("--rotate-s", a.rotate_s)?.map(Duration::from_secs_f64),
        synthetic: a.synthetic,
        display: !a.no_display,
        max_channels: diverwatch_core::limits::MAX_CHANNELS,
    };
    cfg.validate().map_err(|e| anyhow!(e))?;
    Ok(cfg)
}

/// Whether a message is simulated data, which a recorder started without `--synthetic` (a
/// replayed simulated dive) must still record as synthetic: the ground truth of a simulated
/// dive, or a 3D pose whose source is the simulator.
pub fn is_simulated(key: &KeyExpr, value: &serde_json::Value) -> bool {
    match key.topic {
        Topic::TruthPose3d { .. } => true,
        Topic::Pose3d { .. } => matches!(value.get("source").and_then(serde_json::Value::as_str), Some("truth" | "simulated_observation")),
        _ => false,
    }
}

/// `diverwatch recorder`.
pub fn recorder(a: RecorderArgs) -> Result<()> {
    let robot = a.node.resolve("recorder")?.robot;
    let cfg = rolling_config(&a, &robot)?;
    let what = match &cfg.target {
        Target::File(f) => format!("--out {}", f.display()),
        Target::Dir(d) => format!("--dir {}", d.display()),
    };
    // The first file is open (and its metadata on disk) before the stage says it is up.
    let mut w = RollingWriter::start(cfg.clone(), Instant::now(), SystemTime::now()).with_context(|| what.clone())?;
    block_on(async move {
        let (node, hb) = start(&a.node, "recorder").await?;
        let all = node.subscribe(&KeyExpr::all()).await?;
        let prefix = format!("diverwatch/{robot}/recordings/");
        let serving = match (&cfg.target, a.no_serve) {
            (Target::Dir(d), false) => Some((d.clone(), node.queryable(&format!("{prefix}**")).await?)),
            _ => None,
        };
        let next_query = async || match &serving {
            Some((_, q)) => q.recv().await,
            None => std::future::pending().await,
        };
        let shutdown = shutdown_signal("recorder");
        tokio::pin!(shutdown);
        let mut written = 0u64;
        let mut refused = 0u64;
        let r: Result<()> = loop {
            let due = w.next_due().map(tokio::time::Instant::from_std).unwrap_or_else(tokio::time::Instant::now);
            tokio::select! {
                s = all.recv_raw() => {
                    let Some(s) = s else { break Ok(()) };
                    // Keys outside the scheme or payloads that are not JSON would make a file no
                    // reader can decode: dropped and counted instead.
                    let (Some(key), Ok(value)) = (KeyExpr::parse(&s.key), serde_json::from_slice::<serde_json::Value>(&s.payload)) else {
                        all.drop_one();
                        continue;
                    };
                    // Log time is the capture time, so the recording of a replay keeps the dive's clock.
                    let log_ns = value.pointer("/header/capture_ns").and_then(serde_json::Value::as_i64).unwrap_or(0).max(0);
                    if !w.synthetic() && is_simulated(&key, &value) {
                        match w.mark_synthetic() {
                            Ok(_) => eprintln!("recorder: {key} is simulated data: the recording is marked synthetic from here on"),
                            Err(e) => break Err(e.into()),
                        }
                    }
                    match w.write(&key, log_ns, &s.payload) {
                        Ok(()) => written += 1,
                        // A flood of new keys (issue 14): the file keeps the channels it has.
                        Err(e @ RecordingError::ChannelLimit { .. }) => {
                            all.refuse("channel_limit");
                            refused += 1;
                            if refused.checked_ilog10().is_some_and(|k| 10u64.pow(k) == refused) {
                                eprintln!("recorder: {e}; messages on new channels are dropped and counted until the next file ({refused} so far)");
                            }
                        }
                        Err(e) => break Err(e.into()),
                    }
                }
                _ = tokio::time::sleep_until(due) => {}
                q = next_query() => {
                    if let (Some(q), Some((dir, _))) = (q, &serving) {
                        crate::logs::answer_query(dir.clone(), prefix.clone(), q);
                    }
                }
                r = &mut shutdown => break r.map_err(anyhow::Error::from),
            }
            // Due whether messages flow or not: a busy stream must not starve the flush.
            match w.tick(Instant::now(), SystemTime::now()) {
                Ok(Some(closed)) => eprintln!("recorder: rotated, finished {}", closed.display()),
                Ok(None) => {}
                Err(e) => break Err(e.into()),
            }
        };
        stop(node, hb).await;
        let files = w.finish().with_context(|| format!("cannot finish the recording ({what})"))?;
        let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
        eprintln!("recorder: wrote {written} messages to {}", names.join(", "));
        if refused > 0 {
            eprintln!("recorder: refused {refused} messages on channels beyond the limit of {} per file", diverwatch_core::limits::MAX_CHANNELS);
        }
        r
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_data_is_told_from_real_by_its_topic_and_pose_source() {
        let key = |topic| KeyExpr::new("auv1", topic);
        let pose = |source: &str| serde_json::json!({ "header": {}, "source": source });
        assert!(is_simulated(&key(Topic::TruthPose3d { track: 0 }), &serde_json::json!({})));
        assert!(is_simulated(&key(Topic::Pose3d { track: 0 }), &pose("simulated_observation")));
        assert!(is_simulated(&key(Topic::Pose3d { track: 0 }), &pose("truth")));
        assert!(!is_simulated(&key(Topic::Pose3d { track: 0 }), &pose("lifted")));
        assert!(!is_simulated(&key(Topic::Alert), &pose("truth")));
    }
}
