//! The webhook outbox worker: one tokio task per receiver takes that receiver's oldest pending
//! delivery from the database, POSTs it, and marks it delivered on 2xx; otherwise it records
//! the error and waits out an exponential backoff (capped, jittered) before the next attempt.
//! Deliveries to one receiver go out in order, so a receiver that is down gets one request per
//! backoff period, not one per alert, and PagerDuty sees trigger before acknowledge before
//! resolve. A delivery is in the database before anything is sent, so a restart or an outage
//! loses nothing; it may send a delivery twice (at least once), so receivers deduplicate on
//! `X-Diverwatch-Delivery` or on the dedup key.

use crate::config::{Receiver, RetryPolicy, WebhookConfig};
use crate::payload::{self, Context};
use crate::store::{AckRequest, AlertStore, Delivery, ReceiverStatus, Recorded, StoreError, now_ns};
use diverwatch_proto::{Alert, DiverState};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;

#[derive(Debug, Error)]
pub enum OutboxError {
    #[error("webhook outbox: must be started inside a tokio runtime")]
    NoRuntime,
    #[error("webhook outbox: cannot build the HTTP client: {0}")]
    Client(String),
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Longest idle wait before a worker looks at the database again on its own.
const IDLE_POLL: Duration = Duration::from_secs(30);

/// Records alerts and sends their webhooks. Dropping it stops the workers at once (what is not
/// delivered stays pending in the database); [`Outbox::shutdown`] waits for them.
pub struct Outbox {
    store: AlertStore,
    config: Arc<WebhookConfig>,
    wake: Vec<Arc<Notify>>,
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox").field("store", &self.store).field("receivers", &self.config.receivers.len()).finish()
    }
}

/// Why one attempt failed.
#[derive(Debug)]
struct Failure {
    status: Option<u16>,
    error: String,
    /// Retrying cannot help (a 4xx other than 408 and 429).
    permanent: bool,
}

fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        cur = c.source();
    }
    s
}

async fn attempt(client: &reqwest::Client, receiver: &Receiver, d: &Delivery, ctx: &Context, policy: &RetryPolicy) -> Result<u16, Failure> {
    let req = payload::request(receiver, d, ctx, now_ns() / 1_000_000_000);
    let mut rb = client.post(&req.url).timeout(policy.timeout()).body(req.body);
    for (k, v) in &req.headers {
        rb = rb.header(k, v);
    }
    match rb.send().await {
        Ok(resp) => {
            let status = resp.status();
            if status.is_success() {
                return Ok(status.as_u16());
            }
            let text = resp.bytes().await.map(|b| String::from_utf8_lossy(&b[..b.len().min(300)]).into_owned()).unwrap_or_default();
            let code = status.as_u16();
            Err(Failure {
                status: Some(code),
                error: format!("HTTP {status}: {}", text.trim()),
                permanent: status.is_client_error() && code != 408 && code != 429,
            })
        }
        // Without the URL: its path may hold a token, and errors are shown on the dashboard.
        Err(e) => Err(Failure { status: None, error: error_chain(&e.without_url()), permanent: false }),
    }
}

/// A store call off the async threads (a commit waits for the disk).
async fn db<T: Send + 'static>(store: &AlertStore, f: impl FnOnce(&AlertStore) -> Result<T, StoreError> + Send + 'static) -> Result<T, StoreError> {
    let s = store.clone();
    match tokio::task::spawn_blocking(move || f(&s)).await {
        Ok(r) => r,
        Err(e) => Err(StoreError::Task(e.to_string())),
    }
}

/// The loop of one receiver.
async fn run_receiver(
    store: AlertStore,
    receiver: Receiver,
    ctx: Context,
    policy: RetryPolicy,
    client: reqwest::Client,
    wake: Arc<Notify>,
    mut stop: watch::Receiver<bool>,
) {
    let name = receiver.name.clone();
    loop {
        if *stop.borrow() {
            return;
        }
        let n = name.clone();
        let next = match db(&store, move |s| s.next_pending(&n)).await {
            Ok(n) => n,
            Err(e) => {
                eprintln!("webhook {name}: {e}");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                    _ = stop.changed() => return,
                }
                continue;
            }
        };
        let Some(d) = next else {
            tokio::select! {
                _ = wake.notified() => {}
                _ = tokio::time::sleep(IDLE_POLL) => {}
                _ = stop.changed() => return,
            }
            continue;
        };
        let now = now_ns();
        if d.next_attempt_ns > now {
            let wait = Duration::from_nanos(u64::try_from(d.next_attempt_ns - now).unwrap_or(0));
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = stop.changed() => return,
            }
            continue;
        }
        let result = tokio::select! {
            r = attempt(&client, &receiver, &d, &ctx, &policy) => r,
            _ = stop.changed() => return,
        };
        let marked = match result {
            Ok(status) => db(&store, move |s| s.mark_delivered(d.id, status)).await,
            Err(f) => {
                let failures = d.attempts.saturating_add(1);
                let now = now_ns();
                let age = Duration::from_nanos(u64::try_from(now - d.created_ns).unwrap_or(0));
                let expired = policy.give_up_after().is_some_and(|g| age >= g);
                let give_up = f.permanent || expired;
                let error = match (f.permanent, expired) {
                    (true, _) => format!("{} (not retried: the receiver refused the request)", f.error),
                    (false, true) => format!("{} (gave up after {failures} attempts over {} s)", f.error, age.as_secs()),
                    _ => f.error,
                };
                let wait = policy.backoff(failures, rand::random::<f64>());
                let next_ns = now.saturating_add(i64::try_from(wait.as_nanos()).unwrap_or(i64::MAX));
                db(&store, move |s| s.mark_attempt_failed(d.id, f.status, &error, next_ns, give_up)).await
            }
        };
        if let Err(e) = marked {
            eprintln!("webhook {name}: delivery {}: {e}", d.id);
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                _ = stop.changed() => return,
            }
        }
    }
}

impl Outbox {
    /// Starts one worker per receiver on the current tokio runtime. Pending deliveries left by
    /// an earlier process are tried at once.
    pub fn spawn(store: AlertStore, config: WebhookConfig) -> Result<Outbox, OutboxError> {
        let handle = tokio::runtime::Handle::try_current().map_err(|_| OutboxError::NoRuntime)?;
        let client = reqwest::Client::builder()
            .redirect(reqwest::redirect::Policy::none())
            .connect_timeout(config.retry.timeout())
            .build()
            .map_err(|e| OutboxError::Client(error_chain(&e)))?;
        store.retry_pending_now()?;
        let (stop, stop_rx) = watch::channel(false);
        let ctx = Context { external_url: config.external_url.clone() };
        let mut wake = Vec::new();
        let mut tasks = Vec::new();
        for r in &config.receivers {
            let n = Arc::new(Notify::new());
            wake.push(n.clone());
            tasks.push(handle.spawn(run_receiver(store.clone(), r.clone(), ctx.clone(), config.retry.clone(), client.clone(), n, stop_rx.clone())));
        }
        Ok(Outbox { store, config: Arc::new(config), wake, stop, tasks })
    }

    fn woke(&self, r: Recorded) -> Recorded {
        if !r.queued.is_empty() {
            for n in &self.wake {
                n.notify_one();
            }
        }
        r
    }

    /// Records an alert message and queues its webhooks (trigger on raised, acknowledge on
    /// acknowledged, resolve on resolved).
    pub fn on_alert(&self, alert: &Alert) -> Result<Recorded, StoreError> {
        Ok(self.woke(self.store.record_for(alert, &self.config.receivers)?))
    }

    /// Records a dashboard acknowledgement and queues `acknowledge` for the alerts it matches.
    pub fn on_ack_request(&self, req: &AckRequest) -> Result<(i64, Vec<String>), StoreError> {
        let (id, rec, matched) = self.store.record_ack_request(req, &self.config.receivers)?;
        self.woke(rec);
        Ok((id, matched))
    }

    /// A diver state: resolves (and queues `resolve` for) the diver's alerts it shows over.
    pub fn on_state(&self, state: &DiverState) -> Result<Recorded, StoreError> {
        Ok(self.woke(self.store.resolve_by_state(state, &self.config.receivers)?))
    }

    /// A person closes an alert: resolved, `resolve` queued.
    pub fn close(&self, alert_id: &str, by: &str) -> Result<Recorded, StoreError> {
        Ok(self.woke(self.store.close(alert_id, by, &self.config.receivers)?))
    }

    /// Delivery status per receiver.
    pub fn status(&self) -> Result<Vec<ReceiverStatus>, StoreError> {
        self.store.delivery_status(&self.config.receivers)
    }

    pub fn store(&self) -> &AlertStore {
        &self.store
    }

    pub fn receivers(&self) -> &[Receiver] {
        &self.config.receivers
    }

    /// Stops the workers and waits for them (an attempt in flight is abandoned and stays
    /// pending).
    pub async fn shutdown(mut self) {
        let _ = self.stop.send(true);
        for t in std::mem::take(&mut self.tasks) {
            let _ = t.await;
        }
    }
}

impl Drop for Outbox {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        for t in &self.tasks {
            t.abort();
        }
    }
}
