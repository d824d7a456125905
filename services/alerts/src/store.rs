//! The SQLite database: alert history, acknowledgements, and the webhook outbox.
//!
//! One file, WAL journal, `synchronous = FULL` (an alert written is on disk before `record`
//! returns), schema versioned through `PRAGMA user_version`. Recording an alert and queueing its
//! webhook deliveries happen in one transaction, so a crash cannot keep one without the other.

mod policy;
mod records;
mod schema;
mod tx;

pub use policy::{receiver_wants, state_ends};
pub use records::{
    AckRecord, AckRequest, AckRequested, Acknowledgement, AlertEvent, AlertRecord, Delivery, DeliveryState, HistoryQuery, ReceiverStatus, Recorded, Resolution,
    WebhookEvent,
};
pub use schema::SCHEMA_VERSION;

use crate::config::Receiver;
use diverwatch_proto::{Alert, DiverState};
use records::{ALERT_COLUMNS, DELIVERY_COLUMNS, alert_row, delivery_row, parse_enum, state_name};
use rusqlite::{Connection, OptionalExtension, Transaction, params};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use thiserror::Error;
use tx::{ack_request_tx, load_alert, record_tx, resolve_tx};

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("alert database {path}: {source}")]
    Sqlite { path: String, source: rusqlite::Error },
    #[error("alert database {path}: schema version {found} is newer than this diverwatch knows ({known}); use a newer diverwatch or another --db file")]
    TooNew { path: String, found: i64, known: i64 },
    #[error("alert database {path}: a thread panicked while holding it")]
    Poisoned { path: String },
    #[error("alert database {path}: stored JSON unreadable: {source}")]
    Json { path: String, source: serde_json::Error },
    #[error("alert database: a store task failed: {0}")]
    Task(String),
    #[error("alert {0}: not in the database")]
    UnknownAlert(String),
}

/// Wall clock, ns since the Unix epoch.
pub fn now_ns() -> i64 {
    let d = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    i64::try_from(d.as_nanos()).unwrap_or(i64::MAX)
}

/// The alert history, acknowledgements and webhook outbox in one SQLite file. Cheap to clone
/// (one connection behind a mutex; every call is a short transaction).
#[derive(Clone)]
pub struct AlertStore {
    conn: Arc<Mutex<Connection>>,
    path: Arc<PathBuf>,
}

impl std::fmt::Debug for AlertStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AlertStore").field("path", &self.path).finish()
    }
}

impl AlertStore {
    /// Opens (creating if needed) the database at `path` and brings its schema up to date.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, StoreError> {
        let path = path.as_ref().to_path_buf();
        let p = path.display().to_string();
        let sql = |source| StoreError::Sqlite { path: p.clone(), source };
        let mut conn = Connection::open(&path).map_err(sql)?;
        conn.busy_timeout(std::time::Duration::from_secs(5)).map_err(sql)?;
        let mode: String = conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)).map_err(sql)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::Sqlite {
                path: p.clone(),
                source: rusqlite::Error::InvalidParameterName(format!("journal_mode WAL refused (got {mode})")),
            });
        }
        conn.pragma_update(None, "synchronous", "FULL").map_err(sql)?;
        schema::migrate(&mut conn, &p)?;
        Ok(AlertStore { conn: Arc::new(Mutex::new(conn)), path: Arc::new(path) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sql(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Sqlite { path: self.path.display().to_string(), source }
    }

    fn with_tx<T>(&self, f: impl FnOnce(&Transaction<'_>) -> rusqlite::Result<T>) -> Result<T, StoreError> {
        let mut conn = self.conn.lock().map_err(|_| StoreError::Poisoned { path: self.path.display().to_string() })?;
        let tx = conn.transaction().map_err(|e| self.sql(e))?;
        let out = f(&tx).map_err(|e| self.sql(e))?;
        tx.commit().map_err(|e| self.sql(e))?;
        Ok(out)
    }

    /// Schema version of the open database.
    pub fn schema_version(&self) -> Result<i64, StoreError> {
        self.with_tx(|tx| tx.query_row("PRAGMA user_version", [], |r| r.get(0)))
    }

    /// Records an alert message (any status) into the history; queues no webhook.
    pub fn record(&self, alert: &Alert) -> Result<Recorded, StoreError> {
        self.record_for(alert, &[])
    }

    /// Records an alert message and, in the same transaction, queues the deliveries it causes
    /// for `receivers`. Repeats of a message already recorded change nothing.
    pub fn record_for(&self, alert: &Alert, receivers: &[Receiver]) -> Result<Recorded, StoreError> {
        let now = now_ns();
        let message = serde_json::to_string(alert).ok();
        self.with_tx(|tx| record_tx(tx, alert, message.as_deref(), now, receivers))
    }

    /// Records a dashboard acknowledgement, marks the diver's matching unacknowledged alerts
    /// as requested, and queues `acknowledge` deliveries for them. Returns the request id and
    /// the alerts it matched.
    pub fn record_ack_request(&self, req: &AckRequest, receivers: &[Receiver]) -> Result<(i64, Recorded, Vec<String>), StoreError> {
        self.with_tx(|tx| ack_request_tx(tx, req, receivers))
    }

    /// A diver state from the monitor: open alerts of that diver whose condition it shows over
    /// (swimming again, back in view) are resolved, and `resolve` deliveries queued. The monitor
    /// itself sends no resolve for an alert acknowledged before its condition ended.
    pub fn resolve_by_state(&self, state: &DiverState, receivers: &[Receiver]) -> Result<Recorded, StoreError> {
        let now = now_ns();
        self.with_tx(|tx| {
            let robot = &state.header.robot;
            let mut stmt = tx.prepare(&format!("SELECT {ALERT_COLUMNS} FROM alerts WHERE robot = ?1 AND track_id = ?2 AND resolved_at_ns IS NULL"))?;
            let open: Vec<AlertRecord> = stmt.query_map(params![robot, state.track_id], alert_row)?.collect::<Result<_, _>>()?;
            let mut out = Recorded::default();
            for a in open {
                if !state_ends(a.kind, state.state) || state.since_ns <= a.raised_ns {
                    continue;
                }
                let reason = format!("diver {} since {} ns: {}", state_name(state.state), state.since_ns, state.reason);
                let r = resolve_tx(tx, &a.alert_id, &reason, state.since_ns, now, "state", None, receivers)?;
                out.new |= r.new;
                out.queued.extend(r.queued);
            }
            Ok(out)
        })
    }

    /// A person closes an alert: it is resolved (if not already) and `resolve` deliveries queued.
    pub fn close(&self, alert_id: &str, by: &str, receivers: &[Receiver]) -> Result<Recorded, StoreError> {
        let now = now_ns();
        let known = self.alert(alert_id)?.is_some();
        if !known {
            return Err(StoreError::UnknownAlert(alert_id.to_string()));
        }
        self.with_tx(|tx| resolve_tx(tx, alert_id, &format!("closed by {by}"), now, now, "closed", Some(by), receivers))
    }

    /// One alert by id.
    pub fn alert(&self, alert_id: &str) -> Result<Option<AlertRecord>, StoreError> {
        self.with_tx(|tx| load_alert(tx, alert_id))
    }

    /// Alerts, newest first.
    pub fn history(&self, q: &HistoryQuery) -> Result<Vec<AlertRecord>, StoreError> {
        let limit = q.limit.unwrap_or(100).clamp(1, 1000);
        self.with_tx(|tx| {
            let mut stmt = tx.prepare(&format!(
                "SELECT {ALERT_COLUMNS} FROM alerts
                 WHERE (?1 IS NULL OR robot = ?1) AND (?2 IS NULL OR track_id = ?2) AND (?3 IS NULL OR seq < ?3)
                 ORDER BY seq DESC LIMIT ?4"
            ))?;
            stmt.query_map(params![q.robot, q.track_id, q.before_seq, limit], alert_row)?.collect()
        })
    }

    /// The recorded life-cycle steps of one alert, oldest first.
    pub fn events(&self, alert_id: &str) -> Result<Vec<AlertEvent>, StoreError> {
        self.with_tx(|tx| {
            let mut stmt = tx.prepare("SELECT alert_id, status, source, at_ns, received_ns, by, reason FROM alert_events WHERE alert_id = ?1 ORDER BY id")?;
            stmt.query_map([alert_id], |r| {
                Ok(AlertEvent {
                    alert_id: r.get(0)?,
                    status: parse_enum(1, r.get(1)?)?,
                    source: r.get(2)?,
                    at_ns: r.get(3)?,
                    received_ns: r.get(4)?,
                    by: r.get(5)?,
                    reason: r.get(6)?,
                })
            })?
            .collect()
        })
    }

    /// Acknowledgement requests, newest first.
    pub fn ack_requests(&self, robot: Option<&str>, limit: u32) -> Result<Vec<AckRecord>, StoreError> {
        let limit = limit.clamp(1, 1000);
        let rows: Vec<(AckRecord, String)> = self.with_tx(|tx| {
            let mut stmt = tx.prepare(
                "SELECT id, robot, track_id, kind, alert_id, by, requested_ns, matched, confirmed_ns FROM ack_requests
                 WHERE (?1 IS NULL OR robot = ?1) ORDER BY id DESC LIMIT ?2",
            )?;
            stmt.query_map(params![robot, limit], |r| {
                let kind: Option<String> = r.get(3)?;
                Ok((
                    AckRecord {
                        id: r.get(0)?,
                        robot: r.get(1)?,
                        track_id: r.get(2)?,
                        kind: kind.map(|k| parse_enum(3, k)).transpose()?,
                        alert_id: r.get(4)?,
                        by: r.get(5)?,
                        requested_ns: r.get(6)?,
                        matched: Vec::new(),
                        confirmed_ns: r.get(8)?,
                    },
                    r.get::<_, String>(7)?,
                ))
            })?
            .collect()
        })?;
        rows.into_iter()
            .map(|(mut a, m)| {
                a.matched = serde_json::from_str(&m).map_err(|source| StoreError::Json { path: self.path.display().to_string(), source })?;
                Ok(a)
            })
            .collect()
    }

    /// Deliveries, newest first, optionally of one receiver and/or one alert.
    pub fn deliveries(&self, receiver: Option<&str>, alert_id: Option<&str>, limit: u32) -> Result<Vec<Delivery>, StoreError> {
        let limit = limit.clamp(1, 1000);
        self.with_tx(|tx| {
            let mut stmt = tx.prepare(&format!(
                "SELECT {DELIVERY_COLUMNS} FROM deliveries WHERE (?1 IS NULL OR receiver = ?1) AND (?2 IS NULL OR alert_id = ?2)
                 ORDER BY id DESC LIMIT ?3"
            ))?;
            stmt.query_map(params![receiver, alert_id, limit], delivery_row)?.collect()
        })
    }

    /// The oldest pending delivery of a receiver: deliveries to one receiver go out in order
    /// (a PagerDuty trigger before its acknowledge and resolve).
    pub fn next_pending(&self, receiver: &str) -> Result<Option<Delivery>, StoreError> {
        self.with_tx(|tx| {
            tx.query_row(
                &format!("SELECT {DELIVERY_COLUMNS} FROM deliveries WHERE receiver = ?1 AND state = 'pending' ORDER BY id LIMIT 1"),
                [receiver],
                delivery_row,
            )
            .optional()
        })
    }

    /// A started outbox tries every pending delivery at once instead of waiting out the
    /// backoff of the process before it.
    pub fn retry_pending_now(&self) -> Result<usize, StoreError> {
        let now = now_ns();
        self.with_tx(|tx| tx.execute("UPDATE deliveries SET next_attempt_ns = ?1 WHERE state = 'pending'", [now]))
    }

    pub fn mark_delivered(&self, id: i64, status: u16) -> Result<(), StoreError> {
        let now = now_ns();
        self.with_tx(|tx| {
            tx.execute(
                "UPDATE deliveries SET state = 'delivered', attempts = attempts + 1, last_attempt_ns = ?2, delivered_ns = ?2,
                 last_status = ?3, last_error = NULL WHERE id = ?1",
                params![id, now, status],
            )
        })?;
        Ok(())
    }

    /// A failed attempt: retried at `next_attempt_ns`, or marked failed when `give_up`.
    pub fn mark_attempt_failed(&self, id: i64, status: Option<u16>, error: &str, next_attempt_ns: i64, give_up: bool) -> Result<(), StoreError> {
        let now = now_ns();
        let state = if give_up { "failed" } else { "pending" };
        self.with_tx(|tx| {
            tx.execute(
                "UPDATE deliveries SET state = ?2, attempts = attempts + 1, last_attempt_ns = ?3, next_attempt_ns = ?4,
                 last_status = ?5, last_error = ?6 WHERE id = ?1",
                params![id, state, now, next_attempt_ns, status, error],
            )
        })?;
        Ok(())
    }

    /// Per receiver: counts, the head of the queue and the latest outcome. Lists every
    /// configured receiver, then any others that still have deliveries in the database.
    pub fn delivery_status(&self, receivers: &[Receiver]) -> Result<Vec<ReceiverStatus>, StoreError> {
        self.with_tx(|tx| {
            let mut names: Vec<String> = receivers.iter().map(|r| r.name.clone()).collect();
            let mut stmt = tx.prepare("SELECT DISTINCT receiver FROM deliveries ORDER BY receiver")?;
            for n in stmt.query_map([], |r| r.get::<_, String>(0))? {
                let n = n?;
                if !names.contains(&n) {
                    names.push(n);
                }
            }
            names
                .into_iter()
                .map(|name| {
                    let rc = receivers.iter().find(|r| r.name == name);
                    let count = |state: &str| -> rusqlite::Result<u64> {
                        let n: i64 = tx.query_row("SELECT COUNT(*) FROM deliveries WHERE receiver = ?1 AND state = ?2", params![name, state], |r| r.get(0))?;
                        Ok(u64::try_from(n).unwrap_or(0))
                    };
                    let head: Option<(u32, i64, i64)> = tx
                        .query_row(
                            "SELECT attempts, created_ns, next_attempt_ns FROM deliveries WHERE receiver = ?1 AND state = 'pending' ORDER BY id LIMIT 1",
                            [&name],
                            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
                        )
                        .optional()?;
                    let last: Option<(Option<i64>, Option<u16>, Option<String>)> = tx
                        .query_row(
                            "SELECT last_attempt_ns, last_status, last_error FROM deliveries WHERE receiver = ?1 AND last_attempt_ns IS NOT NULL
                             ORDER BY last_attempt_ns DESC, id DESC LIMIT 1",
                            [&name],
                            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
                        )
                        .optional()?;
                    let last_delivered_ns: Option<i64> = tx.query_row("SELECT MAX(delivered_ns) FROM deliveries WHERE receiver = ?1", [&name], |r| r.get(0))?;
                    let (last_attempt_ns, last_status, last_error) = last.unwrap_or((None, None, None));
                    Ok(ReceiverStatus {
                        kind: rc.map(|r| r.kind),
                        endpoint: rc.map(Receiver::endpoint_redacted),
                        configured: rc.is_some(),
                        pending: count("pending")?,
                        delivered: count("delivered")?,
                        failed: count("failed")?,
                        head_attempts: head.map_or(0, |h| h.0),
                        oldest_pending_ns: head.map(|h| h.1),
                        next_attempt_ns: head.map(|h| h.2),
                        last_attempt_ns,
                        last_delivered_ns,
                        last_status,
                        last_error,
                        name,
                    })
                })
                .collect()
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::records::kind_name;
    use super::*;
    use crate::config::ReceiverKind;
    use diverwatch_proto::{AlertKind, AlertStatus, DiverStateKind, Header};

    pub(crate) fn alert(robot: &str, track: u32, kind: AlertKind, status: AlertStatus, raised_ns: i64, at_ns: i64) -> Alert {
        Alert {
            header: Header { robot: robot.into(), seq: 0, capture_ns: at_ns },
            alert_id: format!("{robot}/{track}/{}/{raised_ns}", kind_name(kind)),
            track_id: track,
            kind,
            status,
            raised_ns,
            reason: format!("{status:?} reason"),
            by: (status == AlertStatus::Acknowledged).then(|| "sam".to_string()),
            evidence: None,
        }
    }

    fn receivers() -> Vec<Receiver> {
        crate::config::WebhookConfig::from_toml_str(
            r#"
            [[receiver]]
            name = "g"
            kind = "generic"
            url = "http://127.0.0.1:9/"
            secret = "0123456789abcdef"
            [[receiver]]
            name = "am"
            kind = "alertmanager"
            url = "http://127.0.0.1:9/"
            [[receiver]]
            name = "pd"
            kind = "pagerduty"
            url = "http://127.0.0.1:9/"
            routing_key = "k"
            "#,
        )
        .unwrap()
        .receivers
    }

    fn events_of(s: &AlertStore, receiver: &str) -> Vec<(String, WebhookEvent)> {
        let mut d = s.deliveries(Some(receiver), None, 100).unwrap();
        d.reverse();
        d.into_iter().map(|d| (d.alert_id, d.event)).collect()
    }

    #[test]
    fn life_cycle_and_deliveries_per_receiver_kind() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        assert_eq!(s.schema_version().unwrap(), SCHEMA_VERSION);
        let rc = receivers();
        let raised = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Raised, 74, 74);
        let r = s.record_for(&raised, &rc).unwrap();
        assert!(r.new);
        assert_eq!(r.queued.len(), 3);
        // A repeat changes nothing.
        assert_eq!(s.record_for(&raised, &rc).unwrap(), Recorded::default());
        let ack = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Acknowledged, 74, 80);
        assert_eq!(s.record_for(&ack, &rc).unwrap().queued.len(), 2, "generic and pagerduty, not alertmanager");
        let res = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Resolved, 74, 90);
        assert_eq!(s.record_for(&res, &rc).unwrap().queued.len(), 3);
        let id = raised.alert_id.clone();
        let t = WebhookEvent::Trigger;
        let a = WebhookEvent::Acknowledge;
        let z = WebhookEvent::Resolve;
        assert_eq!(events_of(&s, "g"), vec![(id.clone(), t), (id.clone(), a), (id.clone(), z)]);
        assert_eq!(events_of(&s, "pd"), vec![(id.clone(), t), (id.clone(), a), (id.clone(), z)]);
        assert_eq!(events_of(&s, "am"), vec![(id.clone(), t), (id.clone(), z)]);
        let rec = s.alert(&id).unwrap().unwrap();
        assert_eq!(rec.status, AlertStatus::Resolved);
        assert_eq!(rec.reason, "Raised reason");
        assert_eq!(rec.acknowledged.as_ref().unwrap().by, "sam");
        assert_eq!(rec.resolved.as_ref().unwrap().at_ns, 90);
        assert_eq!(s.events(&id).unwrap().len(), 3);
    }

    #[test]
    fn late_first_message_still_triggers_first() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        let rc = receivers();
        let res = alert("auv1", 2, AlertKind::Lost, AlertStatus::Resolved, 5, 9);
        s.record_for(&res, &rc).unwrap();
        let id = res.alert_id.clone();
        assert_eq!(events_of(&s, "pd"), vec![(id.clone(), WebhookEvent::Trigger), (id.clone(), WebhookEvent::Resolve)]);
        // The late raise fills in the reason and queues nothing more.
        let raised = alert("auv1", 2, AlertKind::Lost, AlertStatus::Raised, 5, 5);
        let r = s.record_for(&raised, &rc).unwrap();
        assert!(r.new && r.queued.is_empty());
        assert_eq!(s.alert(&id).unwrap().unwrap().reason, "Raised reason");
        // Acknowledged after the resolve: generic hears it, PagerDuty does not.
        let ack = alert("auv1", 2, AlertKind::Lost, AlertStatus::Acknowledged, 5, 10);
        assert_eq!(s.record_for(&ack, &rc).unwrap().queued.len(), 1);
    }

    #[test]
    fn ack_request_before_confirmation() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        let rc = receivers();
        let stop = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Raised, 74, 74);
        let lost = alert("auv1", 1, AlertKind::Lost, AlertStatus::Raised, 60, 60);
        s.record_for(&stop, &rc).unwrap();
        s.record_for(&lost, &rc).unwrap();
        let req = AckRequest { robot: "auv1".into(), track_id: 0, kind: None, alert_id: None, by: "sam".into(), requested_ns: 123 };
        let (id, rec, matched) = s.record_ack_request(&req, &rc).unwrap();
        assert_eq!(matched, vec![stop.alert_id.clone()]);
        assert_eq!(rec.queued.len(), 2);
        let a = s.alert(&stop.alert_id).unwrap().unwrap();
        assert_eq!(a.ack_requested, Some(AckRequested { request_id: id, by: "sam".into(), requested_ns: 123 }));
        assert!(a.acknowledged.is_none());
        assert_eq!(a.acknowledged_by(), Some("sam"));
        assert_eq!(s.ack_requests(None, 10).unwrap()[0].confirmed_ns, None);
        // The monitor confirms: the request is confirmed, no second acknowledge delivery.
        let ack = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Acknowledged, 74, 80);
        assert!(s.record_for(&ack, &rc).unwrap().queued.is_empty());
        let reqs = s.ack_requests(Some("auv1"), 10).unwrap();
        assert!(reqs[0].confirmed_ns.is_some());
        assert_eq!(reqs[0].matched, vec![stop.alert_id.clone()]);
        // The other diver's alert was not touched.
        assert!(s.alert(&lost.alert_id).unwrap().unwrap().ack_requested.is_none());
    }

    #[test]
    fn diver_state_resolves_an_acknowledged_alert() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        let rc = receivers();
        let stop = alert("auv1", 0, AlertKind::Stopped, AlertStatus::Raised, 74, 74);
        s.record_for(&stop, &rc).unwrap();
        s.record_for(&alert("auv1", 0, AlertKind::Stopped, AlertStatus::Acknowledged, 74, 80), &rc).unwrap();
        let state = |kind: DiverStateKind, since_ns: i64| DiverState {
            header: diverwatch_proto::Header { robot: "auv1".into(), seq: 1, capture_ns: since_ns },
            track_id: 0,
            state: kind,
            since_ns,
            reason: "r".into(),
            recent_predictions: vec![],
            alert_latched: false,
            evidence: None,
        };
        // Still not swimming, or swimming from before the stop: no resolve.
        assert!(s.resolve_by_state(&state(DiverStateKind::NotSwimming, 74), &rc).unwrap().queued.is_empty());
        assert!(s.resolve_by_state(&state(DiverStateKind::Swimming, 50), &rc).unwrap().queued.is_empty());
        let r = s.resolve_by_state(&state(DiverStateKind::Swimming, 100), &rc).unwrap();
        assert_eq!(r.queued.len(), 3);
        let a = s.alert(&stop.alert_id).unwrap().unwrap();
        assert_eq!(a.resolved.as_ref().unwrap().source, "state");
        // Once only.
        assert!(s.resolve_by_state(&state(DiverStateKind::Swimming, 100), &rc).unwrap().queued.is_empty());
        assert!(s.record_for(&alert("auv1", 0, AlertKind::Stopped, AlertStatus::Resolved, 74, 101), &rc).unwrap().queued.is_empty());
    }

    #[test]
    fn close_resolves_and_unknown_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        let rc = receivers();
        let stop = alert("auv1", 0, AlertKind::NeverSwimming, AlertStatus::Raised, 7, 7);
        s.record_for(&stop, &rc).unwrap();
        assert_eq!(s.close(&stop.alert_id, "sam", &rc).unwrap().queued.len(), 3);
        let a = s.alert(&stop.alert_id).unwrap().unwrap();
        assert_eq!(a.resolved.unwrap().reason, "closed by sam");
        assert!(s.close("auv1/9/lost/1", "sam", &rc).unwrap_err().to_string().contains("not in the database"));
    }

    #[test]
    fn history_is_newest_first_filtered_and_paged() {
        let dir = tempfile::tempdir().unwrap();
        let s = AlertStore::open(dir.path().join("a.db")).unwrap();
        for i in 0..5 {
            s.record(&alert(if i % 2 == 0 { "auv1" } else { "auv2" }, i, AlertKind::Stopped, AlertStatus::Raised, i as i64, i as i64)).unwrap();
        }
        let all = s.history(&HistoryQuery::default()).unwrap();
        assert_eq!(all.iter().map(|a| a.track_id).collect::<Vec<_>>(), vec![4, 3, 2, 1, 0]);
        let q = HistoryQuery { robot: Some("auv1".into()), limit: Some(2), ..Default::default() };
        let page = s.history(&q).unwrap();
        assert_eq!(page.iter().map(|a| a.track_id).collect::<Vec<_>>(), vec![4, 2]);
        let q = HistoryQuery { before_seq: Some(page[1].seq), ..q };
        assert_eq!(s.history(&q).unwrap().iter().map(|a| a.track_id).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn refuses_a_newer_schema() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.db");
        drop(AlertStore::open(&p).unwrap());
        Connection::open(&p).unwrap().pragma_update(None, "user_version", SCHEMA_VERSION + 1).unwrap();
        let e = AlertStore::open(&p).unwrap_err().to_string();
        assert!(e.contains("newer than this diverwatch"), "{e}");
    }

    #[test]
    fn unopenable_path_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no/such/dir/a.db");
        let e = AlertStore::open(&p).unwrap_err().to_string();
        assert!(e.contains("no/such/dir/a.db"), "{e}");
    }

    #[test]
    fn kinds_and_states() {
        assert!(state_ends(AlertKind::Stopped, DiverStateKind::Swimming));
        assert!(!state_ends(AlertKind::Stopped, DiverStateKind::Unknown));
        assert!(state_ends(AlertKind::Lost, DiverStateKind::Unknown));
        assert!(!state_ends(AlertKind::Lost, DiverStateKind::Lost));
        assert!(!state_ends(AlertKind::PipelineStale, DiverStateKind::Stale));
        assert!(state_ends(AlertKind::PipelineStale, DiverStateKind::NotSwimming));
        assert!(!receiver_wants(ReceiverKind::Alertmanager, WebhookEvent::Acknowledge, false));
        assert!(!receiver_wants(ReceiverKind::Pagerduty, WebhookEvent::Acknowledge, true));
        assert!(receiver_wants(ReceiverKind::Pagerduty, WebhookEvent::Acknowledge, false));
        assert!(receiver_wants(ReceiverKind::Generic, WebhookEvent::Acknowledge, true));
    }
}
