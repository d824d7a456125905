//! What the database holds, as Rust values, and how its rows read back into them.

use crate::config::ReceiverKind;
use diverwatch_proto::{AlertAck, AlertKind, AlertStatus, DiverStateKind};
use serde::{Deserialize, Serialize, de::DeserializeOwned};

/// What a webhook delivery tells its receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WebhookEvent {
    /// The alert was raised.
    Trigger,
    /// A person acknowledged it.
    Acknowledge,
    /// Its condition ended (the diver swims again, is back in view) or it was closed.
    Resolve,
}

/// How far a delivery got.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeliveryState {
    /// Not yet accepted by the receiver: retried.
    Pending,
    /// The receiver answered 2xx.
    Delivered,
    /// Given up: a 4xx that retrying cannot fix, or still failing after `give_up_after_s`.
    Failed,
}

/// Who acknowledged, as the monitor confirmed it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Acknowledgement {
    pub by: String,
    /// Robot's time base (the monitor's clock), ns.
    pub at_ns: i64,
    /// Topside wall clock when the confirmation arrived, ns.
    pub received_ns: i64,
}

/// An acknowledgement a person asked for on the dashboard (before the monitor confirms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AckRequested {
    pub request_id: i64,
    pub by: String,
    /// Topside wall clock, ns.
    pub requested_ns: i64,
}

/// How the alert's condition ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resolution {
    pub reason: String,
    /// Robot's time base, ns (the topside wall clock for a close).
    pub at_ns: i64,
    /// Topside wall clock, ns.
    pub received_ns: i64,
    /// `monitor` (its resolved alert), `state` (a diver state showing the condition over), or
    /// `closed` (a person closed it).
    pub source: String,
}

/// One alert with its whole life cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlertRecord {
    /// Insertion order in this database (newest = largest).
    pub seq: i64,
    /// `<robot>/<track>/<kind>/<raised_ns>`: also every webhook's dedup key.
    pub alert_id: String,
    pub robot: String,
    pub track_id: u32,
    pub kind: AlertKind,
    /// The latest life-cycle message recorded.
    pub status: AlertStatus,
    /// Robot's time base, ns.
    pub raised_ns: i64,
    pub reason: String,
    /// Topside wall clock when the topside first heard of the alert, ns.
    pub first_seen_ns: i64,
    pub acknowledged: Option<Acknowledgement>,
    pub ack_requested: Option<AckRequested>,
    pub resolved: Option<Resolution>,
}

impl AlertRecord {
    /// The person who acknowledged (confirmed, else requested).
    pub fn acknowledged_by(&self) -> Option<&str> {
        self.acknowledged.as_ref().map(|a| a.by.as_str()).or(self.ack_requested.as_ref().map(|a| a.by.as_str()))
    }
}

/// One life-cycle step of an alert as it was recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlertEvent {
    pub alert_id: String,
    pub status: AlertStatus,
    /// `monitor`, `state` or `closed`.
    pub source: String,
    pub at_ns: i64,
    pub received_ns: i64,
    pub by: Option<String>,
    pub reason: String,
}

/// A dashboard acknowledgement: acknowledges a diver's alerts (all, one kind, or one alert).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AckRequest {
    pub robot: String,
    pub track_id: u32,
    /// `None`: every unacknowledged alert of the diver.
    pub kind: Option<AlertKind>,
    /// Only this alert.
    pub alert_id: Option<String>,
    pub by: String,
    /// Topside wall clock, ns.
    pub requested_ns: i64,
}

impl AckRequest {
    /// The request behind an `AlertAck` the topside publishes, stamped now.
    pub fn from_ack(ack: &AlertAck) -> Self {
        AckRequest {
            robot: ack.header.robot.clone(),
            track_id: ack.track_id,
            kind: ack.kind,
            alert_id: None,
            by: ack.by.clone(),
            requested_ns: super::now_ns(),
        }
    }
}

/// A recorded acknowledgement request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AckRecord {
    pub id: i64,
    pub robot: String,
    pub track_id: u32,
    pub kind: Option<AlertKind>,
    pub alert_id: Option<String>,
    pub by: String,
    pub requested_ns: i64,
    /// The alerts it acknowledged at the time of the request.
    pub matched: Vec<String>,
    /// When the monitor's acknowledged alert arrived, ns (topside wall clock).
    pub confirmed_ns: Option<i64>,
}

/// One queued webhook delivery.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Delivery {
    pub id: i64,
    pub receiver: String,
    pub alert_id: String,
    pub event: WebhookEvent,
    /// The alert as it was when the event happened: what the payload is rendered from.
    pub alert: AlertRecord,
    /// Topside wall clock of the event, ns.
    pub event_ns: i64,
    pub created_ns: i64,
    pub state: DeliveryState,
    pub attempts: u32,
    pub next_attempt_ns: i64,
    pub last_attempt_ns: Option<i64>,
    pub delivered_ns: Option<i64>,
    pub last_status: Option<u16>,
    pub last_error: Option<String>,
}

/// What recording one message changed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recorded {
    /// The message was new (not a repeat of one already recorded).
    pub new: bool,
    /// Deliveries queued because of it.
    pub queued: Vec<i64>,
}

/// Filter of [`AlertStore::history`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct HistoryQuery {
    pub robot: Option<String>,
    pub track_id: Option<u32>,
    /// Only alerts with `seq` below this (paging: pass the last `seq` you got).
    pub before_seq: Option<i64>,
    /// At most this many (default 100, at most 1000).
    pub limit: Option<u32>,
}

/// Delivery counts and the latest outcome of one receiver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReceiverStatus {
    pub name: String,
    pub kind: Option<ReceiverKind>,
    /// Scheme, host and port only.
    pub endpoint: Option<String>,
    /// False for a receiver that has deliveries in the database but is no longer configured.
    pub configured: bool,
    pub pending: u64,
    pub delivered: u64,
    pub failed: u64,
    /// Attempts of the oldest pending delivery (the one being retried).
    pub head_attempts: u32,
    pub oldest_pending_ns: Option<i64>,
    pub next_attempt_ns: Option<i64>,
    pub last_attempt_ns: Option<i64>,
    pub last_delivered_ns: Option<i64>,
    pub last_status: Option<u16>,
    /// Error of the most recent failed attempt, if the receiver has not succeeded since.
    pub last_error: Option<String>,
}

pub(super) fn enum_str<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        other => format!("{other:?}"),
    }
}

pub(super) fn parse_enum<T: DeserializeOwned>(col: usize, s: String) -> rusqlite::Result<T> {
    serde_json::from_value(serde_json::Value::String(s)).map_err(|e| rusqlite::Error::FromSqlConversionFailure(col, rusqlite::types::Type::Text, Box::new(e)))
}

pub(super) fn kind_name(kind: AlertKind) -> String {
    enum_str(&kind)
}

pub(super) const ALERT_COLUMNS: &str = "seq, alert_id, robot, track_id, kind, status, raised_ns, reason, first_seen_ns, \
     ack_by, ack_at_ns, ack_received_ns, ackreq_id, ackreq_by, ackreq_ns, \
     resolved_reason, resolved_at_ns, resolved_received_ns, resolved_source";

pub(super) fn alert_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<AlertRecord> {
    let acknowledged = match r.get::<_, Option<String>>(9)? {
        Some(by) => Some(Acknowledgement { by, at_ns: r.get(10)?, received_ns: r.get(11)? }),
        None => None,
    };
    let ack_requested = match r.get::<_, Option<i64>>(12)? {
        Some(request_id) => Some(AckRequested { request_id, by: r.get(13)?, requested_ns: r.get(14)? }),
        None => None,
    };
    let resolved = match r.get::<_, Option<String>>(15)? {
        Some(reason) => Some(Resolution { reason, at_ns: r.get(16)?, received_ns: r.get(17)?, source: r.get(18)? }),
        None => None,
    };
    Ok(AlertRecord {
        seq: r.get(0)?,
        alert_id: r.get(1)?,
        robot: r.get(2)?,
        track_id: r.get(3)?,
        kind: parse_enum(4, r.get(4)?)?,
        status: parse_enum(5, r.get(5)?)?,
        raised_ns: r.get(6)?,
        reason: r.get(7)?,
        first_seen_ns: r.get(8)?,
        acknowledged,
        ack_requested,
        resolved,
    })
}

pub(super) const DELIVERY_COLUMNS: &str = "id, receiver, alert_id, event, snapshot, event_ns, created_ns, state, attempts, \
     next_attempt_ns, last_attempt_ns, delivered_ns, last_status, last_error";

pub(super) fn delivery_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Delivery> {
    let snapshot: String = r.get(4)?;
    let alert: AlertRecord =
        serde_json::from_str(&snapshot).map_err(|e| rusqlite::Error::FromSqlConversionFailure(4, rusqlite::types::Type::Text, Box::new(e)))?;
    Ok(Delivery {
        id: r.get(0)?,
        receiver: r.get(1)?,
        alert_id: r.get(2)?,
        event: parse_enum(3, r.get(3)?)?,
        alert,
        event_ns: r.get(5)?,
        created_ns: r.get(6)?,
        state: parse_enum(7, r.get(7)?)?,
        attempts: r.get(8)?,
        next_attempt_ns: r.get(9)?,
        last_attempt_ns: r.get(10)?,
        delivered_ns: r.get(11)?,
        last_status: r.get(12)?,
        last_error: r.get(13)?,
    })
}

pub(super) fn state_name(s: DiverStateKind) -> String {
    enum_str(&s)
}
