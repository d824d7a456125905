//! The HTTP accept loop: hyper's HTTP/1 connections under two bounds that `axum::serve` does
//! not set (issue 14). A client must send each request's headers within
//! [`Limits::header_read_timeout`] (hyper's header read timeout, from the connection's start or
//! its previous response), so a socket opened and left idle is closed instead of holding a file
//! descriptor for ever; and at most [`Limits::max_connections`] are open at once: a connection
//! beyond is closed at once and counted. A browser's event stream is not idle in that sense (its
//! request was read), so it lives as long as the browser keeps it.

use crate::AppState;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::future::Future;
use std::pin::pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};

/// The server's bounds on connections.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    pub max_connections: usize,
    pub header_read_timeout: Duration,
}

impl Default for Limits {
    /// 512 connections (each dashboard holds one event stream and a few requests); 10 s to
    /// send a request's headers.
    fn default() -> Self {
        Limits { max_connections: 512, header_read_timeout: Duration::from_secs(10) }
    }
}

/// Serves `app` on `listener` until `shutdown` resolves, then lets every open connection finish
/// its response (hyper's graceful shutdown) and returns once all are closed.
pub(crate) async fn serve(listener: TcpListener, app: axum::Router, state: Arc<AppState>, limits: Limits, shutdown: impl Future<Output = ()>) {
    let open = Arc::new(Semaphore::new(limits.max_connections));
    let (closing_tx, closing_rx) = watch::channel(false);
    let mut shutdown = pin!(shutdown);
    let mut refused = 0u64;
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                // Out of file descriptors or a connection reset before it was taken: the
                // listener itself is fine, so wait a moment and go on.
                Err(e) => {
                    eprintln!("topside: cannot accept a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let Ok(permit) = open.clone().try_acquire_owned() else {
            drop(stream);
            refused += 1;
            state.metrics.refuse("connection_limit");
            if refused.checked_ilog10().is_some_and(|k| 10u64.pow(k) == refused) {
                eprintln!("topside: {} connections open, the most allowed: new ones are closed and counted ({refused} so far)", limits.max_connections);
            }
            continue;
        };
        let service = TowerToHyperService::new(app.clone());
        let mut closing = closing_rx.clone();
        tokio::spawn(async move {
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder.timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
            let mut conn = pin!(builder.serve_connection(TokioIo::new(stream), service));
            let server_closing = async move {
                let _ = closing.wait_for(|c| *c).await;
            };
            // A connection's error (a reset, a header timeout) ends only that connection.
            let shut_down = tokio::select! {
                _ = conn.as_mut() => false,
                () = server_closing => true,
            };
            if shut_down {
                conn.as_mut().graceful_shutdown();
                let _ = conn.await;
            }
            drop(permit);
        });
    }
    closing_tx.send_replace(true);
    // Every permit back: every connection closed.
    let all = u32::try_from(limits.max_connections).unwrap_or(u32::MAX);
    let _ = open.acquire_many(all).await;
}
