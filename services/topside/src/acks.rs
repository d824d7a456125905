//! Where alerts and acknowledgements are recorded. [`AlertLog`] is the seam: the binary plugs
//! in the alert store of `diverwatch-alerts` (SQLite, webhooks); the crate ships an in-memory
//! log ([`MemoryLog`]) for tests and for a topside run without a database.

use diverwatch_proto::{Alert, AlertKind, DiverState};
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

/// One acknowledgement, as the topside received and forwarded it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AckRecord {
    pub robot: String,
    pub track_id: u32,
    /// `None`: every latched alert of the diver.
    pub kind: Option<AlertKind>,
    /// The name of the token's owner.
    pub by: String,
    /// Wall-clock time of the request, ms since the Unix epoch.
    pub at_ms: i64,
    /// The alerts the acknowledgement covers, as the log (or the topside) knew them.
    pub alert_ids: Vec<String>,
    /// When the robot's monitor confirmed it (an `acknowledged` alert), ms, where the log
    /// tracks that.
    #[serde(default)]
    pub confirmed_ms: Option<i64>,
}

/// A place alerts and acknowledgements are kept. Calls are synchronous (a database commit);
/// the server makes them off its async threads, in the order the messages arrived.
pub trait AlertLog: Send + Sync {
    /// Every alert message received from a robot.
    fn on_alert(&self, _alert: &Alert) -> Result<(), String> {
        Ok(())
    }
    /// Every diver state received (a log can resolve alerts whose condition ended).
    fn on_state(&self, _state: &DiverState) -> Result<(), String> {
        Ok(())
    }
    /// Records one acknowledgement, before it is published to the robot. Returns the alert
    /// ids it covers where the log knows them better than `ack.alert_ids`.
    fn on_ack(&self, ack: &AckRecord) -> Result<Option<Vec<String>>, String>;
    /// The newest `limit` acknowledgements, newest first.
    fn recent_acks(&self, limit: usize) -> Result<Vec<AckRecord>, String>;
}

/// Acknowledgements in memory: lost on restart.
#[derive(Debug, Default)]
pub struct MemoryLog {
    acks: Mutex<Vec<AckRecord>>,
}

impl AlertLog for MemoryLog {
    fn on_ack(&self, ack: &AckRecord) -> Result<Option<Vec<String>>, String> {
        self.acks.lock().map_err(|_| "ack log poisoned".to_string())?.push(ack.clone());
        Ok(None)
    }

    fn recent_acks(&self, limit: usize) -> Result<Vec<AckRecord>, String> {
        let acks = self.acks.lock().map_err(|_| "ack log poisoned".to_string())?;
        Ok(acks.iter().rev().take(limit).cloned().collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_memory_log_returns_the_newest_first() {
        let log = MemoryLog::default();
        for i in 0..3 {
            let a = AckRecord { robot: "r".into(), track_id: i, kind: None, by: "alice".into(), at_ms: i as i64, alert_ids: vec![], confirmed_ms: None };
            assert_eq!(log.on_ack(&a).unwrap(), None);
        }
        let got: Vec<u32> = log.recent_acks(2).unwrap().iter().map(|a| a.track_id).collect();
        assert_eq!(got, vec![2, 1]);
    }
}
