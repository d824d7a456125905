//! Read-only HTTP API over the store: alert history, acknowledgement requests, webhook
//! delivery status. No authentication here: the topside nests it behind its token layer.

use crate::config::Receiver;
use crate::outbox::Outbox;
use crate::store::{AlertStore, Delivery, DeliveryState, HistoryQuery, StoreError, WebhookEvent};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;

/// What the handlers read.
#[derive(Clone, Debug)]
pub struct ApiState {
    store: AlertStore,
    receivers: Arc<Vec<Receiver>>,
}

impl ApiState {
    /// History only, no webhooks configured.
    pub fn new(store: AlertStore) -> Self {
        ApiState { store, receivers: Arc::new(Vec::new()) }
    }

    pub fn with_receivers(mut self, receivers: Vec<Receiver>) -> Self {
        self.receivers = Arc::new(receivers);
        self
    }
}

impl From<&Outbox> for ApiState {
    fn from(o: &Outbox) -> Self {
        ApiState::new(o.store().clone()).with_receivers(o.receivers().to_vec())
    }
}

struct AppError(String);

impl From<StoreError> for AppError {
    fn from(e: StoreError) -> Self {
        AppError(e.to_string())
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        (StatusCode::INTERNAL_SERVER_ERROR, Json(json!({ "error": self.0 }))).into_response()
    }
}

/// Runs a store call off the async threads (SQLite commits wait for the disk).
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T, StoreError> + Send + 'static) -> Result<T, AppError> {
    tokio::task::spawn_blocking(f).await.map_err(|e| AppError(format!("store task failed: {e}")))?.map_err(AppError::from)
}

/// `GET /api/alerts` parameters.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlertsParams {
    pub robot: Option<String>,
    pub track: Option<u32>,
    /// Page: alerts with `seq` below this.
    pub before: Option<i64>,
    pub limit: Option<u32>,
}

async fn alerts(State(s): State<ApiState>, Query(p): Query<AlertsParams>) -> Result<Json<serde_json::Value>, AppError> {
    let q = HistoryQuery { robot: p.robot, track_id: p.track, before_seq: p.before, limit: p.limit };
    let list = blocking(move || s.store.history(&q)).await?;
    Ok(Json(json!({ "alerts": list })))
}

/// `GET /api/alerts/events` parameters.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventsParams {
    pub alert_id: String,
}

async fn events(State(s): State<ApiState>, Query(p): Query<EventsParams>) -> Result<Json<serde_json::Value>, AppError> {
    let list = blocking(move || s.store.events(&p.alert_id)).await?;
    Ok(Json(json!({ "events": list })))
}

/// `GET /api/alerts/acks` parameters.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcksParams {
    pub robot: Option<String>,
    pub limit: Option<u32>,
}

async fn acks(State(s): State<ApiState>, Query(p): Query<AcksParams>) -> Result<Json<serde_json::Value>, AppError> {
    let list = blocking(move || s.store.ack_requests(p.robot.as_deref(), p.limit.unwrap_or(100))).await?;
    Ok(Json(json!({ "acks": list })))
}

/// One delivery as the dashboard lists it (without the alert snapshot).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeliverySummary {
    pub id: i64,
    pub receiver: String,
    pub alert_id: String,
    pub event: WebhookEvent,
    pub state: DeliveryState,
    pub attempts: u32,
    pub created_ns: i64,
    pub next_attempt_ns: i64,
    pub last_attempt_ns: Option<i64>,
    pub delivered_ns: Option<i64>,
    pub last_status: Option<u16>,
    pub last_error: Option<String>,
}

impl From<Delivery> for DeliverySummary {
    fn from(d: Delivery) -> Self {
        DeliverySummary {
            id: d.id,
            receiver: d.receiver,
            alert_id: d.alert_id,
            event: d.event,
            state: d.state,
            attempts: d.attempts,
            created_ns: d.created_ns,
            next_attempt_ns: d.next_attempt_ns,
            last_attempt_ns: d.last_attempt_ns,
            delivered_ns: d.delivered_ns,
            last_status: d.last_status,
            last_error: d.last_error,
        }
    }
}

/// `GET /api/webhooks/status` parameters.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusParams {
    /// How many recent deliveries to list (default 50).
    pub recent: Option<u32>,
}

async fn webhook_status(State(s): State<ApiState>, Query(p): Query<StatusParams>) -> Result<Json<serde_json::Value>, AppError> {
    let (receivers, recent) = blocking(move || {
        let st = s.store.delivery_status(&s.receivers)?;
        let recent: Vec<DeliverySummary> = match p.recent.unwrap_or(50) {
            0 => Vec::new(),
            n => s.store.deliveries(None, None, n)?.into_iter().map(DeliverySummary::from).collect(),
        };
        Ok((st, recent))
    })
    .await?;
    Ok(Json(json!({ "receivers": receivers, "recent": recent })))
}

/// `GET /api/alerts` (`?robot=&track=&before=&limit=`, newest first),
/// `GET /api/alerts/events?alert_id=`, `GET /api/alerts/acks` (`?robot=&limit=`),
/// `GET /api/webhooks/status` (`?recent=`).
pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/api/alerts", get(alerts))
        .route("/api/alerts/events", get(events))
        .route("/api/alerts/acks", get(acks))
        .route("/api/webhooks/status", get(webhook_status))
        .with_state(state)
}
