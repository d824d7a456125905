//! The database's schema: the migrations in order, and bringing an open connection up to date.

use super::StoreError;
use rusqlite::Connection;

/// Schema migrations, in order; `PRAGMA user_version` counts how many ran.
const MIGRATIONS: &[&str] = &[
    // 1: alerts, their life-cycle events, acknowledgement requests, the outbox.
    r#"
    CREATE TABLE alerts (
        seq                  INTEGER PRIMARY KEY AUTOINCREMENT,
        alert_id             TEXT NOT NULL UNIQUE,
        robot                TEXT NOT NULL,
        track_id             INTEGER NOT NULL,
        kind                 TEXT NOT NULL,
        status               TEXT NOT NULL,
        raised_ns            INTEGER NOT NULL,
        reason               TEXT NOT NULL,
        first_seen_ns        INTEGER NOT NULL,
        updated_ns           INTEGER NOT NULL,
        ack_by               TEXT,
        ack_at_ns            INTEGER,
        ack_received_ns      INTEGER,
        ackreq_id            INTEGER,
        ackreq_by            TEXT,
        ackreq_ns            INTEGER,
        resolved_reason      TEXT,
        resolved_at_ns       INTEGER,
        resolved_received_ns INTEGER,
        resolved_source      TEXT
    );
    CREATE INDEX alerts_robot ON alerts (robot, seq);
    CREATE INDEX alerts_open ON alerts (robot, track_id) WHERE resolved_at_ns IS NULL;
    CREATE TABLE alert_events (
        id          INTEGER PRIMARY KEY AUTOINCREMENT,
        alert_id    TEXT NOT NULL,
        status      TEXT NOT NULL,
        source      TEXT NOT NULL,
        at_ns       INTEGER NOT NULL,
        received_ns INTEGER NOT NULL,
        by          TEXT,
        reason      TEXT NOT NULL,
        message     TEXT,
        UNIQUE (alert_id, status)
    );
    CREATE TABLE ack_requests (
        id           INTEGER PRIMARY KEY AUTOINCREMENT,
        robot        TEXT NOT NULL,
        track_id     INTEGER NOT NULL,
        kind         TEXT,
        alert_id     TEXT,
        by           TEXT NOT NULL,
        requested_ns INTEGER NOT NULL,
        matched      TEXT NOT NULL,
        confirmed_ns INTEGER
    );
    CREATE TABLE deliveries (
        id              INTEGER PRIMARY KEY AUTOINCREMENT,
        receiver        TEXT NOT NULL,
        alert_id        TEXT NOT NULL,
        event           TEXT NOT NULL,
        snapshot        TEXT NOT NULL,
        event_ns        INTEGER NOT NULL,
        created_ns      INTEGER NOT NULL,
        state           TEXT NOT NULL,
        attempts        INTEGER NOT NULL DEFAULT 0,
        next_attempt_ns INTEGER NOT NULL,
        last_attempt_ns INTEGER,
        delivered_ns    INTEGER,
        last_status     INTEGER,
        last_error      TEXT,
        UNIQUE (receiver, alert_id, event)
    );
    CREATE INDEX deliveries_pending ON deliveries (receiver, id) WHERE state = 'pending';
    "#,
];

/// Version of the newest schema this build knows.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// Applies the migrations `conn` has not had yet, each in its own transaction; refuses a
/// database newer than this build (`path` names it in errors).
pub(super) fn migrate(conn: &mut Connection, path: &str) -> Result<(), StoreError> {
    let sql = |source| StoreError::Sqlite { path: path.to_string(), source };
    let found: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(sql)?;
    if found > SCHEMA_VERSION {
        return Err(StoreError::TooNew { path: path.to_string(), found, known: SCHEMA_VERSION });
    }
    for (i, m) in MIGRATIONS.iter().enumerate().skip(usize::try_from(found).unwrap_or(0)) {
        let tx = conn.transaction().map_err(sql)?;
        tx.execute_batch(m).map_err(sql)?;
        tx.pragma_update(None, "user_version", (i + 1) as i64).map_err(sql)?;
        tx.commit().map_err(sql)?;
    }
    Ok(())
}
