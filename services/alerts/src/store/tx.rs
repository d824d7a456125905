//! The transactions behind the store's writes: recording a message, resolving an alert,
//! recording an acknowledgement request, and queueing the deliveries each causes, all inside
//! the caller's transaction so that a crash keeps all of it or none.

use super::policy::receiver_wants;
use super::records::{ALERT_COLUMNS, AckRequest, AlertRecord, Recorded, WebhookEvent, alert_row, enum_str, kind_name};
use crate::config::Receiver;
use diverwatch_proto::{Alert, AlertStatus};
use rusqlite::{OptionalExtension, Transaction, params};

pub(super) fn load_alert(tx: &Transaction<'_>, alert_id: &str) -> rusqlite::Result<Option<AlertRecord>> {
    tx.query_row(&format!("SELECT {ALERT_COLUMNS} FROM alerts WHERE alert_id = ?1"), [alert_id], alert_row).optional()
}

#[allow(clippy::too_many_arguments)]
fn insert_event(
    tx: &Transaction<'_>,
    alert_id: &str,
    status: AlertStatus,
    source: &str,
    at_ns: i64,
    now: i64,
    by: Option<&str>,
    reason: &str,
    message: Option<&str>,
) -> rusqlite::Result<bool> {
    let n = tx.execute(
        "INSERT OR IGNORE INTO alert_events (alert_id, status, source, at_ns, received_ns, by, reason, message)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![alert_id, enum_str(&status), source, at_ns, now, by, reason, message],
    )?;
    Ok(n == 1)
}

/// Queues `event` of the alert (as it is now in the database) for every receiver that wants it.
fn enqueue(tx: &Transaction<'_>, alert_id: &str, event: WebhookEvent, now: i64, receivers: &[Receiver]) -> rusqlite::Result<Vec<i64>> {
    let Some(rec) = load_alert(tx, alert_id)? else { return Ok(Vec::new()) };
    let snapshot = serde_json::to_string(&rec).map_err(|e| rusqlite::Error::ToSqlConversionFailure(Box::new(e)))?;
    let mut ids = Vec::new();
    for r in receivers {
        if !receiver_wants(r.kind, event, rec.resolved.is_some()) {
            continue;
        }
        let n = tx.execute(
            "INSERT OR IGNORE INTO deliveries (receiver, alert_id, event, snapshot, event_ns, created_ns, state, next_attempt_ns)
             VALUES (?1, ?2, ?3, ?4, ?5, ?5, 'pending', ?5)",
            params![r.name, alert_id, enum_str(&event), snapshot, now],
        )?;
        if n == 1 {
            ids.push(tx.last_insert_rowid());
        }
    }
    Ok(ids)
}

fn set_status(tx: &Transaction<'_>, alert_id: &str, status: AlertStatus, now: i64) -> rusqlite::Result<()> {
    tx.execute("UPDATE alerts SET status = ?2, updated_ns = ?3 WHERE alert_id = ?1", params![alert_id, enum_str(&status), now])?;
    Ok(())
}

pub(super) fn record_tx(tx: &Transaction<'_>, a: &Alert, message: Option<&str>, now: i64, receivers: &[Receiver]) -> rusqlite::Result<Recorded> {
    let mut out = Recorded::default();
    let at_ns = a.header.capture_ns;
    if load_alert(tx, &a.alert_id)?.is_none() {
        // First word of this alert (possibly its acknowledgement or resolve, when the topside
        // started late): the trigger goes out first, so receivers see trigger -> ... in order.
        let reason = if a.status == AlertStatus::Raised { a.reason.as_str() } else { "" };
        tx.execute(
            "INSERT INTO alerts (alert_id, robot, track_id, kind, status, raised_ns, reason, first_seen_ns, updated_ns)
             VALUES (?1, ?2, ?3, ?4, 'raised', ?5, ?6, ?7, ?7)",
            params![a.alert_id, a.header.robot, a.track_id, kind_name(a.kind), a.raised_ns, reason, now],
        )?;
        out.new = true;
        out.queued.extend(enqueue(tx, &a.alert_id, WebhookEvent::Trigger, now, receivers)?);
    }
    match a.status {
        AlertStatus::Raised => {
            if insert_event(tx, &a.alert_id, AlertStatus::Raised, "monitor", at_ns, now, None, &a.reason, message)? {
                out.new = true;
                tx.execute("UPDATE alerts SET reason = ?2 WHERE alert_id = ?1 AND reason = ''", params![a.alert_id, a.reason])?;
            }
        }
        AlertStatus::Acknowledged => {
            let by = a.by.as_deref().unwrap_or("");
            if insert_event(tx, &a.alert_id, AlertStatus::Acknowledged, "monitor", at_ns, now, Some(by), &a.reason, message)? {
                out.new = true;
                tx.execute("UPDATE alerts SET ack_by = ?2, ack_at_ns = ?3, ack_received_ns = ?4 WHERE alert_id = ?1", params![a.alert_id, by, at_ns, now])?;
                set_status(tx, &a.alert_id, AlertStatus::Acknowledged, now)?;
                tx.execute(
                    "UPDATE ack_requests SET confirmed_ns = ?1 WHERE confirmed_ns IS NULL AND robot = ?2 AND track_id = ?3
                     AND (kind IS NULL OR kind = ?4) AND (alert_id IS NULL OR alert_id = ?5) AND by = ?6",
                    params![now, a.header.robot, a.track_id, kind_name(a.kind), a.alert_id, by],
                )?;
                out.queued.extend(enqueue(tx, &a.alert_id, WebhookEvent::Acknowledge, now, receivers)?);
            }
        }
        AlertStatus::Resolved => {
            let r = resolve_tx(tx, &a.alert_id, &a.reason, at_ns, now, "monitor", message, receivers)?;
            out.new |= r.new;
            out.queued.extend(r.queued);
        }
    }
    Ok(out)
}

/// Resolves an alert once: the first of the monitor's resolve, a diver state, or a close.
#[allow(clippy::too_many_arguments)]
pub(super) fn resolve_tx(
    tx: &Transaction<'_>,
    alert_id: &str,
    reason: &str,
    at_ns: i64,
    now: i64,
    source: &str,
    by_or_message: Option<&str>,
    receivers: &[Receiver],
) -> rusqlite::Result<Recorded> {
    let mut out = Recorded::default();
    let (by, message) = if source == "closed" { (by_or_message, None) } else { (None, by_or_message) };
    if !insert_event(tx, alert_id, AlertStatus::Resolved, source, at_ns, now, by, reason, message)? {
        return Ok(out);
    }
    out.new = true;
    let n = tx.execute(
        "UPDATE alerts SET resolved_reason = ?2, resolved_at_ns = ?3, resolved_received_ns = ?4, resolved_source = ?5
         WHERE alert_id = ?1 AND resolved_at_ns IS NULL",
        params![alert_id, reason, at_ns, now, source],
    )?;
    if n == 1 {
        set_status(tx, alert_id, AlertStatus::Resolved, now)?;
        out.queued.extend(enqueue(tx, alert_id, WebhookEvent::Resolve, now, receivers)?);
    }
    Ok(out)
}

pub(super) fn ack_request_tx(tx: &Transaction<'_>, req: &AckRequest, receivers: &[Receiver]) -> rusqlite::Result<(i64, Recorded, Vec<String>)> {
    let kind = req.kind.map(kind_name);
    let mut stmt = tx.prepare(
        "SELECT alert_id FROM alerts WHERE robot = ?1 AND track_id = ?2 AND (?3 IS NULL OR kind = ?3)
         AND (?4 IS NULL OR alert_id = ?4) AND ack_by IS NULL ORDER BY seq",
    )?;
    let matched: Vec<String> = stmt.query_map(params![req.robot, req.track_id, kind, req.alert_id], |r| r.get(0))?.collect::<Result<_, _>>()?;
    drop(stmt);
    let matched_json = serde_json::to_string(&matched).map_err(|e| rusqlite::Error::ToSqlConversionFailure(Box::new(e)))?;
    tx.execute(
        "INSERT INTO ack_requests (robot, track_id, kind, alert_id, by, requested_ns, matched) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        params![req.robot, req.track_id, kind, req.alert_id, req.by, req.requested_ns, matched_json],
    )?;
    let id = tx.last_insert_rowid();
    let mut out = Recorded { new: true, queued: Vec::new() };
    for alert_id in &matched {
        tx.execute(
            "UPDATE alerts SET ackreq_id = ?2, ackreq_by = ?3, ackreq_ns = ?4 WHERE alert_id = ?1 AND ackreq_id IS NULL",
            params![alert_id, id, req.by, req.requested_ns],
        )?;
        out.queued.extend(enqueue(tx, alert_id, WebhookEvent::Acknowledge, req.requested_ns, receivers)?);
    }
    Ok((id, out, matched))
}
