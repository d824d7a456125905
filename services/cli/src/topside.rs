//! `diverwatch topside`: the supervisor's dashboard server (`diverwatch-topside`) on a Zenoh
//! node, with the alert database and webhooks of `diverwatch-alerts` and the recordings API of
//! `diverwatch-logs` plugged in (its fan-out benchmark is `crate::topside_bench`).

use crate::service_node::{NodeArgs, block_on, start, stop};
use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_node::{Node, NodeConfig, shutdown_signal};
use diverwatch_proto::{Alert, DiverState};
use diverwatch_topside::acks::{AckRecord, AlertLog};
use diverwatch_topside::auth::TokenBook;
use diverwatch_topside::{Topside, TopsideConfig};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Debug, Clone, Args)]
pub struct TopsideArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Address of the dashboard and its API.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// Tokens and roles (TOML, see the README: `[[tokens]] name, role = "viewer" |
    /// "supervisor", token or sha256`). Without it nobody can acknowledge, and watching needs
    /// --anonymous-view. Tokens are never accepted in URLs.
    #[arg(long)]
    pub tokens_file: Option<PathBuf>,
    /// Anyone who can reach the server may watch live data without a token (writes and
    /// recording downloads still need one).
    #[arg(long)]
    pub anonymous_view: bool,
    /// SQLite database of the alert history and acknowledgements (created if missing);
    /// without it acknowledgements are kept in memory only.
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Webhook receivers (TOML, see the README); needs --db (the outbox lives there).
    #[arg(long, requires = "db")]
    pub webhooks: Option<PathBuf>,
    /// Directory of MCAP recordings served under /api/recordings (a token of any role).
    #[arg(long)]
    pub recordings: Option<PathBuf>,
    /// Per-robot acknowledgement keys (TOML, deploy/ack-keys.example.toml; mode 600): each
    /// acknowledgement is signed for its robot's monitor (started with the same file).
    #[arg(long)]
    pub ack_keys: Option<PathBuf>,
    /// Connections open at once, at most (each dashboard holds one event stream and a few
    /// requests); one beyond is closed at once and counted
    /// (`diverwatch_topside_refused_requests_total{reason="connection_limit"}`).
    #[arg(long, default_value_t = diverwatch_topside::serve::Limits::default().max_connections)]
    pub max_connections: usize,
    /// Seconds a client has to send a request's headers, from connecting or from its previous
    /// response: a socket left idle is closed then.
    #[arg(long, default_value_t = diverwatch_topside::serve::Limits::default().header_read_timeout.as_secs_f64())]
    pub header_timeout_s: f64,
}

impl TopsideArgs {
    /// The server's connection bounds from the flags.
    pub fn limits(&self) -> Result<diverwatch_topside::serve::Limits> {
        if self.max_connections == 0 || self.max_connections > 1 << 20 {
            anyhow::bail!("--max-connections must be between 1 and 1048576, got {}", self.max_connections);
        }
        let timeout = std::time::Duration::try_from_secs_f64(self.header_timeout_s)
            .ok()
            .filter(|d| !d.is_zero() && d.as_secs() <= 3600)
            .ok_or_else(|| anyhow::anyhow!("--header-timeout-s must be a number of seconds above 0 and at most 3600, got {}", self.header_timeout_s))?;
        Ok(diverwatch_topside::serve::Limits { max_connections: self.max_connections, header_read_timeout: timeout })
    }
}

/// The alert database of `diverwatch-alerts` behind the topside's [`AlertLog`] seam.
pub struct OutboxLog(pub Arc<diverwatch_alerts::Outbox>);

fn ns_to_ms(ns: i64) -> i64 {
    ns / 1_000_000
}

impl AlertLog for OutboxLog {
    fn on_alert(&self, alert: &Alert) -> Result<(), String> {
        self.0.on_alert(alert).map(|_| ()).map_err(|e| e.to_string())
    }

    fn on_state(&self, state: &DiverState) -> Result<(), String> {
        self.0.on_state(state).map(|_| ()).map_err(|e| e.to_string())
    }

    fn on_ack(&self, ack: &AckRecord) -> Result<Option<Vec<String>>, String> {
        let req = diverwatch_alerts::store::AckRequest {
            robot: ack.robot.clone(),
            track_id: ack.track_id,
            kind: ack.kind,
            alert_id: None,
            by: ack.by.clone(),
            requested_ns: ack.at_ms.saturating_mul(1_000_000),
        };
        self.0.on_ack_request(&req).map(|(_, matched)| Some(matched)).map_err(|e| e.to_string())
    }

    fn recent_acks(&self, limit: usize) -> Result<Vec<AckRecord>, String> {
        let acks = self.0.store().ack_requests(None, limit.min(u32::MAX as usize) as u32).map_err(|e| e.to_string())?;
        Ok(acks
            .into_iter()
            .map(|a| AckRecord {
                robot: a.robot,
                track_id: a.track_id,
                kind: a.kind,
                by: a.by,
                at_ms: ns_to_ms(a.requested_ns),
                alert_ids: a.matched,
                confirmed_ms: a.confirmed_ns.map(ns_to_ms),
            })
            .collect())
    }
}

/// The tokens of `--tokens-file` (or none), with `--anonymous-view` on top.
pub fn token_book(file: Option<&std::path::Path>, anonymous_view: bool) -> Result<TokenBook> {
    let mut book = match file {
        Some(p) => TokenBook::load(p).with_context(|| format!("--tokens-file {}", p.display()))?,
        None => TokenBook::empty(false),
    };
    if anonymous_view {
        book.set_allow_anonymous_view(true);
    }
    Ok(book)
}

/// A topside built from the flags: tokens, the alert database and webhooks, recordings.
/// Must be called inside the tokio runtime (the webhook outbox starts its workers).
pub fn build(a: &TopsideArgs, node: Arc<Node>) -> Result<(Topside, Option<Arc<diverwatch_alerts::Outbox>>)> {
    let tokens = token_book(a.tokens_file.as_deref(), a.anonymous_view)?;
    if tokens.is_empty() {
        eprintln!("topside: no tokens (--tokens-file): nobody can acknowledge alerts");
    }
    let mut t = Topside::new(TopsideConfig { http: a.http, tokens }, node).limits(a.limits()?);
    if let Some(p) = &a.ack_keys {
        t = t.ack_keys(diverwatch_node::ack_auth::AckKeys::load(p).with_context(|| format!("--ack-keys {}", p.display()))?);
    }
    let mut outbox_handle = None;
    if let Some(db) = &a.db {
        let store = diverwatch_alerts::AlertStore::open(db).with_context(|| format!("--db {}", db.display()))?;
        let config = match &a.webhooks {
            Some(p) => diverwatch_alerts::WebhookConfig::from_file(p).with_context(|| format!("--webhooks {}", p.display()))?,
            None => diverwatch_alerts::WebhookConfig::default(),
        };
        let outbox = Arc::new(diverwatch_alerts::Outbox::spawn(store, config).context("cannot start the webhook outbox")?);
        t = t.view_api(diverwatch_alerts::router(diverwatch_alerts::ApiState::from(&*outbox)));
        t = t.alert_log(Arc::new(OutboxLog(outbox.clone())));
        outbox_handle = Some(outbox);
    }
    if let Some(dir) = &a.recordings {
        if !dir.is_dir() {
            bail!("--recordings {}: not a directory", dir.display());
        }
        t = t.recordings(diverwatch_logs::routes(dir.clone()));
    }
    Ok((t, outbox_handle))
}

/// `diverwatch topside`.
pub fn run(a: TopsideArgs) -> Result<()> {
    a.limits()?; // a bad bound is refused before any session opens
    block_on(async move {
        let (node, hb) = start(&a.node, "topside").await?;
        let (topside, outbox) = build(&a, node.clone())?;
        let bound = topside.bind().await?;
        eprintln!("topside: dashboard on http://{}/", bound.addr);
        let r = bound
            .run(async {
                let _ = shutdown_signal("topside").await;
            })
            .await;
        // The server's handle is gone with the server: shut the workers down cleanly (a
        // delivery in flight stays pending for the next start).
        if let Some(o) = outbox.and_then(|o| Arc::try_unwrap(o).ok()) {
            o.shutdown().await;
        }
        stop(node, hb).await;
        Ok(r?)
    })
}

/// A random token: 24 bytes of the system's randomness, hex.
fn random_token() -> Result<String> {
    use std::io::Read;
    let mut b = [0u8; 24];
    std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b)).context("cannot read /dev/urandom for a token")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// The dashboard of `diverwatch demo --http`: a topside on its own client node of the demo's
/// router, alert history in `<out_dir>/topside.db`. Without a tokens file anyone on the
/// machine may watch and a fresh supervisor token is printed.
pub async fn demo_topside(
    http: SocketAddr,
    tokens_file: Option<&std::path::Path>,
    out_dir: &std::path::Path,
    client: &NodeConfig,
    robot: &str,
) -> Result<DemoTopside> {
    let mut tokens = token_book(tokens_file, tokens_file.is_none())?;
    if tokens_file.is_none() {
        let t = random_token()?;
        tokens.insert("demo-supervisor", diverwatch_topside::auth::Role::Supervisor, &t);
        println!("dashboard supervisor token (this run only; type it to acknowledge): {t}");
    }
    let node = Arc::new(Node::open(client, robot, "topside").await?);
    let hb = diverwatch_node::spawn_heartbeat(node.clone());
    let db = out_dir.join("topside.db");
    let store = diverwatch_alerts::AlertStore::open(&db).with_context(|| format!("cannot open {}", db.display()))?;
    let outbox = Arc::new(diverwatch_alerts::Outbox::spawn(store, diverwatch_alerts::WebhookConfig::default()).context("cannot start the alert store")?);
    let running = Topside::new(TopsideConfig { http, tokens }, node)
        .view_api(diverwatch_alerts::router(diverwatch_alerts::ApiState::from(&*outbox)))
        .alert_log(Arc::new(OutboxLog(outbox)))
        .spawn()
        .await?;
    println!("dashboard on http://{}/ (alert history in {})", running.addr, db.display());
    Ok(DemoTopside { running, hb })
}

/// The demo's dashboard while it runs.
pub struct DemoTopside {
    pub running: diverwatch_topside::Running,
    hb: tokio::task::JoinHandle<()>,
}

impl DemoTopside {
    pub async fn stop(self) -> Result<()> {
        self.hb.abort();
        self.running.stop().await?;
        Ok(())
    }
}
