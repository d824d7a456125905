//! Alerts that outlive the screen: the alert history and acknowledgements in SQLite, and
//! webhooks (generic signed JSON, Prometheus Alertmanager, PagerDuty Events v2) sent through a
//! persisted outbox, so nothing is lost across a topside restart or a receiver outage.
//!
//! # How the topside uses it
//!
//! ```no_run
//! # async fn topside(alert: diverwatch_proto::Alert, state: diverwatch_proto::DiverState,
//! #                  ack: diverwatch_proto::AlertAck) -> Result<(), Box<dyn std::error::Error>> {
//! use diverwatch_alerts::{AckRequest, AlertStore, ApiState, Outbox, WebhookConfig};
//!
//! // Once, at start-up (inside the tokio runtime):
//! let store = AlertStore::open("topside.db")?;                       // --db
//! let config = WebhookConfig::from_file("webhooks.toml".as_ref())?;  // --webhooks (or Default)
//! let outbox = Outbox::spawn(store, config)?;
//! let api = diverwatch_alerts::router(ApiState::from(&outbox));       // nest behind the token layer
//!
//! // For every `Alert` from `diverwatch/*/alert`:
//! outbox.on_alert(&alert)?;
//! // For every `DiverState` (resolves alerts acknowledged before the diver swam again):
//! outbox.on_state(&state)?;
//! // When a supervisor acknowledges on the dashboard, before publishing the `AlertAck`:
//! let (request_id, alert_ids) = outbox.on_ack_request(&AckRequest::from_ack(&ack))?;
//! // Delivery status for the dashboard: `outbox.status()?` or GET /api/webhooks/status.
//! # let _ = (api, request_id, alert_ids); Ok(()) }
//! ```
//!
//! Without webhooks, `AlertStore::record(&alert)`, `store.resolve_by_state(&state, &[])` and
//! `store.record_ack_request(&req, &[])` keep the history alone, and
//! `router(ApiState::new(store))` serves it. Every store call is a short synchronous SQLite
//! transaction (it waits for the disk: `synchronous = FULL`); call it from
//! `spawn_blocking` where that matters.
//!
//! # Life cycle and webhooks
//!
//! Every raised alert has one id, `<robot>/<track>/<kind>/<raised_ns>`, which is every
//! webhook's dedup key. Each receiver gets at most one `trigger`, one `acknowledge` and one
//! `resolve` per alert, in that order: `trigger` when it is raised (or first heard of),
//! `acknowledge` on the first of the dashboard's request and the monitor's confirmation
//! (Alertmanager has no acknowledgement: it gets none; PagerDuty gets none after the resolve),
//! `resolve` on the first of the monitor's resolved alert, a diver state showing the condition
//! over (swimming again, back in view), or a person closing it.
//!
//! # HTTP API ([`router`])
//!
//! - `GET /api/alerts?robot=&track=&before=&limit=`: `{"alerts": [AlertRecord]}`, newest
//!   first; page with `before` = the last `seq` received.
//! - `GET /api/alerts/events?alert_id=`: `{"events": [AlertEvent]}`, oldest first.
//! - `GET /api/alerts/acks?robot=&limit=`: `{"acks": [AckRecord]}`, newest first.
//! - `GET /api/webhooks/status?recent=`: `{"receivers": [ReceiverStatus], "recent":
//!   [DeliverySummary]}`: per receiver pending / delivered / failed counts, attempts of the
//!   delivery being retried, last status and error.

pub mod api;
pub mod config;
pub mod outbox;
pub mod payload;
pub mod store;

pub use api::{ApiState, DeliverySummary, router};
pub use config::{ConfigError, Receiver, ReceiverKind, RetryPolicy, WebhookConfig};
pub use outbox::{Outbox, OutboxError};
pub use store::{
    AckRecord, AckRequest, AckRequested, Acknowledgement, AlertEvent, AlertRecord, AlertStore, Delivery, DeliveryState, HistoryQuery, ReceiverStatus, Recorded,
    Resolution, SCHEMA_VERSION, StoreError, WebhookEvent,
};
