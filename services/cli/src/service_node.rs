//! How a service joins the network and runs: the node options every service flattens into its
//! subcommand ([`NodeArgs`]), the runtime, and a stage's start (node, metrics, heartbeat) and
//! stop; the stage services' loop is [`crate::stage_service`]'s. Zenoh itself is behind
//! `diverwatch_node`; this file never names it.

use crate::config::{self, Config};
use anyhow::{Context, Result};
use clap::Args;
use diverwatch_node::{ConnectRetry, Mode, Node, NodeConfig, heartbeat_loop};
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// How every service joins the network, flattened into each subcommand. Each option falls
/// back to the `--config` file (`[<stage>.node]`, then `[node]`), then to the `--zenoh-config`
/// file, then to the default shown. `mode` and `robot` keep their field types for the callers
/// that read them directly; [`NodeArgs::resolve`] is what merges the sources.
#[derive(Debug, Clone, Args)]
pub struct NodeArgs {
    /// Configuration file (TOML, see deploy/diverwatch.example.toml); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Zenoh mode: `peer`, `client` (through a router) or `router`. The default does not
    /// override the --config or --zenoh-config file; any other value does.
    #[arg(long, default_value = "peer", value_parser = parse_mode)]
    pub mode: Mode,
    /// Endpoint to connect to, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Robot this process reports for (its heartbeat key `diverwatch/<robot>/health/<stage>`).
    /// The default does not override the --config file; any other name does.
    #[arg(long, default_value = DEFAULT_ROBOT)]
    pub robot: String,
    /// Serve Prometheus metrics on `GET http://<addr>/metrics`, e.g. `127.0.0.1:9464`.
    #[arg(long)]
    pub metrics: Option<SocketAddr>,
    /// Zenoh configuration file (JSON5, e.g. deploy/zenoh/robot-client.json5) to start from;
    /// scouting stays off and timestamping on unless it sets them.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// At start, keep trying to join the Zenoh network for up to this many seconds (with
    /// backoff, each retry on stderr) before failing with the endpoints named: the router may
    /// come up after the stage, or accept TCP before its transport answers. 0: one try.
    #[arg(long, default_value_t = diverwatch_node::ConnectRetry::DEFAULT_WITHIN.as_secs_f64())]
    pub connect_retry_s: f64,
}

/// The robot name a process reports for when nothing names one.
pub const DEFAULT_ROBOT: &str = "sim-auv";

fn parse_mode(s: &str) -> Result<Mode, String> {
    s.parse::<Mode>().map_err(|e| e.to_string())
}

/// What a stage's node options come to, all sources merged.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedNode {
    pub config: NodeConfig,
    pub zenoh_file: Option<PathBuf>,
    pub robot: String,
    pub metrics: Option<SocketAddr>,
}

impl NodeArgs {
    /// The `--config` file, or the empty configuration without one.
    pub fn file(&self) -> Result<Config> {
        config::load_opt(self.config.as_deref())
    }

    /// The bound of the first connect, from `--connect-retry-s`.
    pub fn connect_retry(&self) -> Result<ConnectRetry> {
        let s = self.connect_retry_s;
        if !(s.is_finite() && (0.0..=3600.0).contains(&s)) {
            anyhow::bail!("--connect-retry-s must be a number of seconds from 0 to 3600, got {s}");
        }
        Ok(ConnectRetry::within(Duration::from_secs_f64(s)))
    }

    /// Flags over the file's `[<stage>.node]` and `[node]` over the Zenoh file over defaults.
    pub fn resolve(&self, stage: &str) -> Result<ResolvedNode> {
        let file = self.file()?.node_for(stage);
        let zenoh_file = self.zenoh_config.clone().or(file.zenoh_config.clone());
        let file_mode = file.mode().with_context(|| format!("--config: [{stage}.node] or [node]"))?;
        let zenoh_mode = match &zenoh_file {
            Some(p) => diverwatch_node::zenoh_file_mode(p)?,
            None => None,
        };
        let pick = |flag: &[String], file: &Option<Vec<String>>| if flag.is_empty() { file.clone().unwrap_or_default() } else { flag.to_vec() };
        let mode = if self.mode != Mode::default() { self.mode } else { file_mode.or(zenoh_mode).unwrap_or_default() };
        let robot = if self.robot != DEFAULT_ROBOT { self.robot.clone() } else { file.robot.clone().unwrap_or_else(|| DEFAULT_ROBOT.to_string()) };
        config::check_robot_name(&robot).map_err(|why| anyhow::anyhow!("--robot {robot:?}: {why}"))?;
        Ok(ResolvedNode {
            config: NodeConfig { mode, connect: pick(&self.connect, &file.connect), listen: pick(&self.listen, &file.listen) },
            zenoh_file,
            robot,
            metrics: self.metrics.or(file.metrics),
        })
    }
}

/// Runs a service on a multi-threaded tokio runtime (Zenoh needs one).
pub fn block_on(f: impl Future<Output = Result<()>>) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("cannot start the async runtime")?;
    rt.block_on(f)
}

/// Opens a stage's node, serves its metrics if asked, and starts its heartbeat. Aborting the
/// returned task (see [`stop`]) also stops the metrics server.
pub async fn start(args: &NodeArgs, stage: &str) -> Result<(Arc<Node>, tokio::task::JoinHandle<()>)> {
    let (node, server) = open(args, stage).await?;
    let hb = heartbeat(node.clone(), server);
    Ok((node, hb))
}

/// The metrics server of a node opened by [`open`], while it runs.
pub struct MetricsServer(Option<tokio::task::JoinHandle<()>>);

/// Opens a stage's node (its first connect retried) and serves its metrics if asked; the
/// heartbeat is [`heartbeat`]'s, started once the stage is ready (a stage service: once it has
/// subscribed).
pub async fn open(args: &NodeArgs, stage: &str) -> Result<(Arc<Node>, MetricsServer)> {
    let r = args.resolve(stage)?;
    let retry = args.connect_retry()?;
    let node = Arc::new(Node::open_retrying(&r.config, r.zenoh_file.as_deref(), &r.robot, stage, retry).await?);
    let server = match r.metrics {
        Some(addr) => {
            let (bound, task) = diverwatch_node::metrics::serve(addr, node.metrics().clone())
                .await
                .with_context(|| format!("{stage}: cannot serve metrics on --metrics {addr}"))?;
            eprintln!("{stage}: metrics on http://{bound}/metrics");
            Some(task)
        }
        None => None,
    };
    Ok((node, MetricsServer(server)))
}

/// Starts the node's heartbeat, every second; the task owns the metrics server, so aborting
/// it (see [`stop`]) stops both.
pub fn heartbeat(node: Arc<Node>, server: MetricsServer) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let _server = server.0.map(AbortOnDrop);
        heartbeat_loop(node).await;
    })
}

/// Aborts a task when dropped: the metrics server ends with the heartbeat task that owns it.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Stops the heartbeat and closes the session.
pub async fn stop(node: Arc<Node>, hb: tokio::task::JoinHandle<()>) {
    hb.abort();
    let _ = hb.await; // cancelled: its clone of the node is dropped now
    if let Ok(node) = Arc::try_unwrap(node) {
        node.close().await;
    }
}
