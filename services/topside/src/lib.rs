//! The topside server of diverwatch: it subscribes over Zenoh (through `diverwatch_node`) to
//! every robot's `diverwatch/**` streams and serves the supervisor's dashboard (`web/`, built
//! into the binary) with the live streams as server-sent events, a snapshot for late joiners,
//! acknowledgements (published to the robot as `AlertAck`), `/healthz` and `/metrics`.
//!
//! The pure parts are beside their tests: [`hub`] (fan-out state, snapshot, alert book),
//! [`auth`] (tokens, roles, constant-time comparison). [`http`] is the thin axum shell.
//!
//! ```no_run
//! # async fn f(node: std::sync::Arc<diverwatch_node::Node>) -> Result<(), diverwatch_topside::TopsideError> {
//! use diverwatch_topside::{Topside, TopsideConfig, auth::TokenBook};
//! let cfg = TopsideConfig { http: "127.0.0.1:8080".parse().unwrap(), tokens: TokenBook::empty(true) };
//! let running = Topside::new(cfg, node).spawn().await?;
//! println!("dashboard on http://{}", running.addr);
//! running.stop().await?;
//! # Ok(()) }
//! ```

pub mod acks;
mod assets;
pub mod auth;
pub mod http;
pub mod hub;
pub mod metrics;
pub mod serve;

use acks::{AlertLog, MemoryLog};
use auth::TokenBook;
use diverwatch_node::ack_auth::AckKeys;
use diverwatch_node::{Node, NodeError};
use diverwatch_proto::{Alert, DiverState, KeyExpr, Topic};
use hub::{Applied, Hub};
use metrics::Metrics;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use thiserror::Error;
use tokio::sync::broadcast;

/// Events a browser may fall behind by before it is told to re-read the snapshot.
pub const CHANNEL_CAPACITY: usize = 4096;

/// How the topside serves.
#[derive(Debug, Clone)]
pub struct TopsideConfig {
    /// Address the HTTP server binds, e.g. `127.0.0.1:8080` (port 0: any free port).
    pub http: SocketAddr,
    /// Who may view and who may write.
    pub tokens: TokenBook,
}

/// Errors of the topside server.
#[derive(Debug, Error)]
pub enum TopsideError {
    #[error("topside: cannot listen on http://{addr}: {what}")]
    Bind { addr: SocketAddr, what: std::io::Error },
    #[error("topside: {0}")]
    Node(#[from] NodeError),
    #[error("topside: server task failed: {0}")]
    Join(String),
}

/// Shared by every request handler and the Zenoh loop.
pub struct AppState {
    pub(crate) node: Arc<Node>,
    pub(crate) hub: Mutex<Hub>,
    pub(crate) tx: broadcast::Sender<axum::body::Bytes>,
    pub(crate) tokens: TokenBook,
    pub(crate) log: Arc<dyn AlertLog>,
    /// The robots' acknowledgement keys: an ack for a robot listed here is signed.
    pub(crate) ack_keys: AckKeys,
    /// Alerts and states for the log, in arrival order, to its own thread.
    pub(crate) log_tx: std::sync::mpsc::Sender<LogItem>,
    pub(crate) metrics: Metrics,
    /// Set when the server stops: event streams never end by themselves.
    pub(crate) closing: tokio::sync::watch::Sender<bool>,
}

/// Milliseconds since the Unix epoch, for receipt stamps.
pub(crate) fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// A topside server before it binds.
pub struct Topside {
    cfg: TopsideConfig,
    node: Arc<Node>,
    log: Arc<dyn AlertLog>,
    recordings: Option<axum::Router>,
    views: Vec<axum::Router>,
    ack_keys: AckKeys,
    limits: serve::Limits,
}

/// What the log thread is given.
pub(crate) enum LogItem {
    Alert(Alert),
    State(DiverState),
    /// An acknowledgement, after every alert and state received before it (so the log can
    /// match it to them); the answer goes back to the request.
    Ack(acks::AckRecord, tokio::sync::oneshot::Sender<Result<Option<Vec<String>>, String>>),
}

impl Topside {
    /// A server on `node`'s session, keeping acknowledgements in memory until
    /// [`Topside::alert_log`] names a store.
    pub fn new(cfg: TopsideConfig, node: Arc<Node>) -> Self {
        Topside {
            cfg,
            node,
            log: Arc::new(MemoryLog::default()),
            recordings: None,
            views: Vec::new(),
            ack_keys: AckKeys::default(),
            limits: serve::Limits::default(),
        }
    }

    /// Bounds on the server's connections (default [`serve::Limits::default`]).
    pub fn limits(mut self, limits: serve::Limits) -> Self {
        self.limits = limits;
        self
    }

    /// The robots' acknowledgement keys ([`diverwatch_node::ack_auth`], a key file): each
    /// acknowledgement for a robot listed is signed for the supervisor who sent it. Without a
    /// key for the robot it goes unsigned (counted), and a monitor holding a key refuses it.
    pub fn ack_keys(mut self, keys: AckKeys) -> Self {
        self.ack_keys = keys;
        self
    }

    /// Where alerts and acknowledgements are recorded.
    pub fn alert_log(mut self, log: Arc<dyn AlertLog>) -> Self {
        self.log = log;
        self
    }

    /// A read-only API (its own absolute routes, e.g. the alert history) merged in behind the
    /// same check as live data.
    pub fn view_api(mut self, router: axum::Router) -> Self {
        self.views.push(router);
        self
    }

    /// The recordings API, nested under `/api/recordings` behind a token check (any role).
    pub fn recordings(mut self, router: axum::Router) -> Self {
        self.recordings = Some(router);
        self
    }

    /// Subscribes to `diverwatch/**`, binds the HTTP listener; serving starts with
    /// [`Bound::run`].
    pub async fn bind(self) -> Result<Bound, TopsideError> {
        let sub = self.node.subscribe(&KeyExpr::all()).await?;
        let (tx, _) = broadcast::channel(CHANNEL_CAPACITY);
        let (log_tx, log_rx) = std::sync::mpsc::channel();
        spawn_log_thread(self.log.clone(), log_rx);
        let state = Arc::new(AppState {
            node: self.node,
            hub: Mutex::new(Hub::new()),
            tx,
            tokens: self.cfg.tokens,
            log: self.log,
            ack_keys: self.ack_keys,
            log_tx,
            metrics: Metrics::default(),
            closing: tokio::sync::watch::channel(false).0,
        });
        let listener = tokio::net::TcpListener::bind(self.cfg.http).await.map_err(|what| TopsideError::Bind { addr: self.cfg.http, what })?;
        let addr = listener.local_addr().map_err(|what| TopsideError::Bind { addr: self.cfg.http, what })?;
        let app = http::app(state.clone(), self.recordings, self.views);
        Ok(Bound { addr, listener, app, state, sub, limits: self.limits })
    }

    /// Binds and serves in a task of its own; stop it with [`Running::stop`].
    pub async fn spawn(self) -> Result<Running, TopsideError> {
        let bound = self.bind().await?;
        let addr = bound.addr;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(bound.run(async move {
            let _ = stop_rx.await;
        }));
        Ok(Running { addr, stop: stop_tx, task })
    }
}

/// A bound server, not yet serving.
pub struct Bound {
    /// The address actually bound (the port chosen when 0 was asked for).
    pub addr: SocketAddr,
    listener: tokio::net::TcpListener,
    app: axum::Router,
    state: Arc<AppState>,
    sub: diverwatch_node::Subscription,
    limits: serve::Limits,
}

impl Bound {
    /// Serves until `shutdown` resolves, then closes every connection (event streams too).
    pub async fn run(self, shutdown: impl Future<Output = ()> + Send + 'static) -> Result<(), TopsideError> {
        let Bound { listener, app, state, sub, limits, .. } = self;
        let pump = tokio::spawn(pump(state.clone(), sub));
        let closing = state.clone();
        serve::serve(listener, app, state.clone(), limits, async move {
            shutdown.await;
            closing.closing.send_replace(true);
        })
        .await;
        pump.abort();
        Ok(())
    }
}

/// Feeds the alert log, one message at a time in arrival order, until the server is gone.
fn spawn_log_thread(log: Arc<dyn AlertLog>, rx: std::sync::mpsc::Receiver<LogItem>) {
    std::thread::spawn(move || {
        for item in rx {
            let r = match item {
                LogItem::Alert(a) => log.on_alert(&a),
                LogItem::State(s) => log.on_state(&s),
                LogItem::Ack(a, answer) => {
                    let _ = answer.send(log.on_ack(&a));
                    Ok(())
                }
            };
            if let Err(e) = r {
                eprintln!("topside: alert log: {e}");
            }
        }
    });
}

/// Zenoh -> hub -> every browser (and alerts and states -> the alert log).
async fn pump(state: Arc<AppState>, sub: diverwatch_node::Subscription) {
    while let Some(s) = sub.recv_raw().await {
        let applied = {
            // A poisoned hub (a panic while applying) keeps serving: it holds only the newest
            // event of each stream, and a loop that stops leaves every dashboard frozen while
            // `/healthz` says ok (issue 14).
            let mut hub = state.hub.lock().unwrap_or_else(|poisoned| {
                state.hub.clear_poison();
                poisoned.into_inner()
            });
            // The hub decodes outside input: whatever bug is left in it costs one sample,
            // counted, not the loop.
            let rx_ms = now_ms();
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| hub.apply(&s.key, &s.payload, rx_ms)))
                .unwrap_or(Applied::Dropped("the hub panicked on this sample"))
        };
        match applied {
            Applied::Forward(ev) => {
                state.metrics.sample("forwarded");
                // The hub has checked the payload: these decode.
                match KeyExpr::parse(&s.key).map(|k| k.topic) {
                    Some(Topic::Alert) => {
                        if let Ok(a) = serde_json::from_slice::<Alert>(&s.payload) {
                            let _ = state.log_tx.send(LogItem::Alert(a));
                        }
                    }
                    Some(Topic::State { .. }) => {
                        if let Ok(st) = serde_json::from_slice::<DiverState>(&s.payload) {
                            let _ = state.log_tx.send(LogItem::State(st));
                        }
                    }
                    _ => {}
                }
                // No receiver is fine: nobody is watching right now.
                let _ = state.tx.send(http::sse_frame(&ev));
            }
            Applied::Ignored => state.metrics.sample("ignored"),
            Applied::Dropped(_) => {
                sub.drop_one();
                state.metrics.sample("dropped");
            }
        }
    }
}

/// A server serving in its own task.
pub struct Running {
    pub addr: SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), TopsideError>>,
}

impl Running {
    /// Stops serving and waits for the server to finish.
    pub async fn stop(self) -> Result<(), TopsideError> {
        let _ = self.stop.send(());
        self.task.await.map_err(|e| TopsideError::Join(e.to_string()))?
    }
}

/// Serves the topside on `node` until `shutdown` resolves.
pub async fn serve(cfg: TopsideConfig, node: Arc<Node>, shutdown: impl Future<Output = ()> + Send + 'static) -> Result<(), TopsideError> {
    Topside::new(cfg, node).bind().await?.run(shutdown).await
}
