//! Webhook payloads, pure: a queued [`Delivery`] and its receiver in, the HTTP body and headers
//! out. The body depends only on the delivery (identical on every retry); the generic
//! receiver's timestamp and signature headers are made at send time.
//!
//! Generic receivers: `X-Diverwatch-Timestamp: <unix seconds>` and
//! `X-Diverwatch-Signature: sha256=<hex>`, the HMAC-SHA256 with the receiver's secret of
//! `<timestamp>.<body>` (the timestamp is signed too, so a captured request cannot be replayed
//! later under a fresh timestamp; reject timestamps far from your clock).

use crate::config::{Receiver, ReceiverKind};
use crate::store::{AlertRecord, Delivery, WebhookEvent};
use diverwatch_proto::AlertKind;
use hmac::{Hmac, Mac};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

pub const SIGNATURE_HEADER: &str = "X-Diverwatch-Signature";
pub const TIMESTAMP_HEADER: &str = "X-Diverwatch-Timestamp";
pub const EVENT_HEADER: &str = "X-Diverwatch-Event";
pub const DELIVERY_HEADER: &str = "X-Diverwatch-Delivery";

/// Alertmanager's "no end time yet".
const ZERO_TIME: &str = "0001-01-01T00:00:00Z";

/// PagerDuty's limit on `payload.summary`, characters.
const PD_SUMMARY_MAX: usize = 1024;

/// What to POST.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub url: String,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

/// Settings shared by every payload.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Context {
    /// The dashboard's URL, if known: Alertmanager's `externalURL`, PagerDuty's `client_url`.
    pub external_url: Option<String>,
}

/// RFC 3339 UTC with nanoseconds, as Alertmanager writes times.
pub fn rfc3339(ns: i64) -> String {
    time::OffsetDateTime::from_unix_timestamp_nanos(i128::from(ns))
        .ok()
        .and_then(|t| t.format(&time::format_description::well_known::Rfc3339).ok())
        .unwrap_or_else(|| "1970-01-01T00:00:00Z".to_string())
}

fn what(kind: AlertKind) -> &'static str {
    match kind {
        AlertKind::Stopped => "stopped swimming",
        AlertKind::NeverSwimming => "not moving (never seen swimming)",
        AlertKind::Lost => "out of view",
        AlertKind::PipelineStale => "not watched (no predictions arrive)",
    }
}

fn alertname(kind: AlertKind) -> &'static str {
    match kind {
        AlertKind::Stopped => "DiverStopped",
        AlertKind::NeverSwimming => "DiverNeverSwimming",
        AlertKind::Lost => "DiverLost",
        AlertKind::PipelineStale => "DiverPipelineStale",
    }
}

fn kind_str(kind: AlertKind) -> String {
    match serde_json::to_value(kind) {
        Ok(Value::String(s)) => s,
        _ => format!("{kind:?}"),
    }
}

/// PagerDuty severity; Alertmanager's `severity` label.
pub fn severity(kind: AlertKind) -> &'static str {
    match kind {
        AlertKind::Stopped | AlertKind::NeverSwimming | AlertKind::Lost => "critical",
        AlertKind::PipelineStale => "error",
    }
}

/// One line a person reads first.
pub fn summary(a: &AlertRecord) -> String {
    format!("{} diver {}: {}", a.robot, a.track_id, what(a.kind))
}

fn description(a: &AlertRecord) -> String {
    if a.reason.is_empty() { summary(a) } else { format!("{}: {}", summary(a), a.reason) }
}

/// Our own payload.
pub fn generic_body(d: &Delivery) -> Value {
    json!({
        "version": 1,
        "event": d.event,
        "dedup_key": d.alert_id,
        "delivery_id": d.id,
        "event_at": rfc3339(d.event_ns),
        "summary": summary(&d.alert),
        "acknowledged_by": d.alert.acknowledged_by(),
        "alert": d.alert,
    })
}

fn labels(a: &AlertRecord) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert("alertname".into(), json!(alertname(a.kind)));
    m.insert("alert_id".into(), json!(a.alert_id));
    m.insert("robot".into(), json!(a.robot));
    m.insert("track".into(), json!(a.track_id.to_string()));
    m.insert("kind".into(), json!(kind_str(a.kind)));
    m.insert("severity".into(), json!(severity(a.kind)));
    m
}

/// Alertmanager's fingerprint is 16 hex digits of a hash of the labels; ours hashes the alert id
/// (which the labels contain).
pub fn fingerprint(alert_id: &str) -> String {
    hex::encode(&Sha256::digest(alert_id.as_bytes())[..8])
}

/// The body Prometheus Alertmanager's webhook receiver sends (version "4"), one alert per
/// group: the group is the alert (`groupLabels` hold its `alert_id`).
pub fn alertmanager_body(d: &Delivery, receiver: &str, ctx: &Context) -> Value {
    let a = &d.alert;
    let resolved = d.event == WebhookEvent::Resolve;
    let status = if resolved { "resolved" } else { "firing" };
    let labels = labels(a);
    let mut annotations = serde_json::Map::new();
    annotations.insert("summary".into(), json!(summary(a)));
    annotations.insert("description".into(), json!(description(a)));
    if let Some(by) = a.acknowledged_by() {
        annotations.insert("acknowledged_by".into(), json!(by));
    }
    if let Some(r) = &a.resolved {
        annotations.insert("resolution".into(), json!(r.reason));
    }
    let mut group = serde_json::Map::new();
    for k in ["alert_id", "alertname", "robot", "track"] {
        if let Some(v) = labels.get(k) {
            group.insert(k.into(), v.clone());
        }
    }
    // Alertmanager writes the group key as `{}:{name="value", ...}` with names sorted.
    let group_key =
        format!("{{}}:{{{}}}", group.iter().map(|(k, v)| format!("{k}={}", serde_json::to_string(v).unwrap_or_default())).collect::<Vec<_>>().join(", "));
    let ends_at = match (&a.resolved, resolved) {
        (Some(r), true) => rfc3339(r.received_ns),
        (None, true) => rfc3339(d.event_ns),
        _ => ZERO_TIME.to_string(),
    };
    let external = ctx.external_url.clone().unwrap_or_default();
    json!({
        "version": "4",
        "groupKey": group_key,
        "truncatedAlerts": 0,
        "status": status,
        "receiver": receiver,
        "groupLabels": group,
        "commonLabels": labels,
        "commonAnnotations": annotations,
        "externalURL": external,
        "alerts": [{
            "status": status,
            "labels": labels,
            "annotations": annotations,
            "startsAt": rfc3339(a.first_seen_ns),
            "endsAt": ends_at,
            "generatorURL": external,
            "fingerprint": fingerprint(&a.alert_id),
        }],
    })
}

/// PagerDuty Events API v2: `trigger` with the full payload, `acknowledge` and `resolve` with
/// the dedup key only (the alert id, so all three land on one PagerDuty alert).
pub fn pagerduty_body(d: &Delivery, routing_key: &str, ctx: &Context) -> Value {
    let a = &d.alert;
    let action = match d.event {
        WebhookEvent::Trigger => "trigger",
        WebhookEvent::Acknowledge => "acknowledge",
        WebhookEvent::Resolve => "resolve",
    };
    let mut body = json!({
        "routing_key": routing_key,
        "event_action": action,
        "dedup_key": a.alert_id,
    });
    if d.event == WebhookEvent::Trigger {
        let summary: String = description(a).chars().take(PD_SUMMARY_MAX).collect();
        body["client"] = json!("diverwatch");
        if let Some(u) = &ctx.external_url {
            body["client_url"] = json!(u);
        }
        body["payload"] = json!({
            "summary": summary,
            "source": a.robot,
            "severity": severity(a.kind),
            "timestamp": rfc3339(a.first_seen_ns),
            "component": format!("diver/{}", a.track_id),
            "group": a.robot,
            "class": kind_str(a.kind),
            "custom_details": {
                "alert_id": a.alert_id,
                "robot": a.robot,
                "track_id": a.track_id,
                "kind": kind_str(a.kind),
                "reason": a.reason,
                "raised_ns": a.raised_ns,
            },
        });
    }
    body
}

/// `sha256=<hex>` of HMAC-SHA256(secret, `<timestamp>.<body>`).
pub fn sign(secret: &[u8], timestamp: i64, body: &[u8]) -> String {
    // An HMAC key may have any length: new_from_slice cannot fail for Hmac<Sha256>.
    let mut mac = match Hmac::<Sha256>::new_from_slice(secret) {
        Ok(m) => m,
        Err(_) => return String::new(),
    };
    mac.update(timestamp.to_string().as_bytes());
    mac.update(b".");
    mac.update(body);
    format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
}

/// Checks a generic delivery's signature in constant time (for receivers written in Rust).
pub fn verify(secret: &[u8], timestamp: &str, body: &[u8], signature: &str) -> bool {
    let Some(hex_sig) = signature.strip_prefix("sha256=") else { return false };
    let Ok(sig) = hex::decode(hex_sig) else { return false };
    let Ok(mut mac) = Hmac::<Sha256>::new_from_slice(secret) else { return false };
    mac.update(timestamp.as_bytes());
    mac.update(b".");
    mac.update(body);
    mac.verify_slice(&sig).is_ok()
}

/// The request for one attempt of a delivery, sent at `now_s` (Unix seconds).
pub fn request(receiver: &Receiver, d: &Delivery, ctx: &Context, now_s: i64) -> Request {
    let body = match receiver.kind {
        ReceiverKind::Generic => generic_body(d),
        ReceiverKind::Alertmanager => alertmanager_body(d, &receiver.name, ctx),
        ReceiverKind::Pagerduty => pagerduty_body(d, receiver.routing_key.as_deref().unwrap_or(""), ctx),
    };
    let body = serde_json::to_vec(&body).unwrap_or_default();
    let event = match d.event {
        WebhookEvent::Trigger => "trigger",
        WebhookEvent::Acknowledge => "acknowledge",
        WebhookEvent::Resolve => "resolve",
    };
    let mut headers = vec![
        ("Content-Type".to_string(), "application/json".to_string()),
        ("User-Agent".to_string(), concat!("diverwatch/", env!("CARGO_PKG_VERSION")).to_string()),
        (EVENT_HEADER.to_string(), event.to_string()),
        (DELIVERY_HEADER.to_string(), d.id.to_string()),
    ];
    if receiver.kind == ReceiverKind::Generic
        && let Some(secret) = &receiver.secret
    {
        headers.push((TIMESTAMP_HEADER.to_string(), now_s.to_string()));
        headers.push((SIGNATURE_HEADER.to_string(), sign(secret.as_bytes(), now_s, &body)));
    }
    Request { url: receiver.endpoint().to_string(), headers, body }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::store::{DeliveryState, Resolution};
    use diverwatch_proto::AlertStatus;

    fn delivery(event: WebhookEvent) -> Delivery {
        let alert = AlertRecord {
            seq: 1,
            alert_id: "auv1/0/stopped/74100000000".into(),
            robot: "auv1".into(),
            track_id: 0,
            kind: AlertKind::Stopped,
            status: AlertStatus::Raised,
            raised_ns: 74_100_000_000,
            reason: "consistency check".into(),
            first_seen_ns: 1_700_000_000_123_456_789,
            acknowledged: None,
            ack_requested: None,
            resolved: (event == WebhookEvent::Resolve).then(|| Resolution {
                reason: "swimming".into(),
                at_ns: 80_000_000_000,
                received_ns: 1_700_000_060_000_000_000,
                source: "monitor".into(),
            }),
        };
        Delivery {
            id: 7,
            receiver: "r".into(),
            alert_id: alert.alert_id.clone(),
            event,
            alert,
            event_ns: 1_700_000_000_200_000_000,
            created_ns: 0,
            state: DeliveryState::Pending,
            attempts: 0,
            next_attempt_ns: 0,
            last_attempt_ns: None,
            delivered_ns: None,
            last_status: None,
            last_error: None,
        }
    }

    #[test]
    fn timestamps_are_rfc3339() {
        assert_eq!(rfc3339(1_700_000_000_123_456_789), "2023-11-14T22:13:20.123456789Z");
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
    }

    #[test]
    fn alertmanager_shape() {
        let ctx = Context { external_url: Some("http://topside:8080".into()) };
        let v = alertmanager_body(&delivery(WebhookEvent::Trigger), "am", &ctx);
        assert_eq!(v["version"], "4");
        assert_eq!(v["status"], "firing");
        assert_eq!(v["receiver"], "am");
        assert_eq!(v["externalURL"], "http://topside:8080");
        assert_eq!(v["groupKey"], r#"{}:{alert_id="auv1/0/stopped/74100000000", alertname="DiverStopped", robot="auv1", track="0"}"#);
        let a = &v["alerts"][0];
        assert_eq!(a["labels"]["alertname"], "DiverStopped");
        assert_eq!(a["labels"]["severity"], "critical");
        assert_eq!(a["startsAt"], "2023-11-14T22:13:20.123456789Z");
        assert_eq!(a["endsAt"], ZERO_TIME);
        assert_eq!(a["fingerprint"].as_str().unwrap().len(), 16);
        assert_eq!(v["commonLabels"], a["labels"]);
        let r = alertmanager_body(&delivery(WebhookEvent::Resolve), "am", &ctx);
        assert_eq!(r["status"], "resolved");
        assert_eq!(r["alerts"][0]["endsAt"], "2023-11-14T22:14:20Z");
        assert_eq!(r["alerts"][0]["fingerprint"], a["fingerprint"]);
    }

    #[test]
    fn pagerduty_shape() {
        let ctx = Context::default();
        let t = pagerduty_body(&delivery(WebhookEvent::Trigger), "KEY", &ctx);
        assert_eq!(t["routing_key"], "KEY");
        assert_eq!(t["event_action"], "trigger");
        assert_eq!(t["dedup_key"], "auv1/0/stopped/74100000000");
        assert_eq!(t["payload"]["source"], "auv1");
        assert_eq!(t["payload"]["severity"], "critical");
        assert_eq!(t["payload"]["summary"], "auv1 diver 0: stopped swimming: consistency check");
        assert_eq!(t["payload"]["custom_details"]["track_id"], 0);
        let r = pagerduty_body(&delivery(WebhookEvent::Resolve), "KEY", &ctx);
        assert_eq!(r, json!({"routing_key": "KEY", "event_action": "resolve", "dedup_key": "auv1/0/stopped/74100000000"}));
    }

    #[test]
    fn signature_covers_timestamp_and_body() {
        let s = sign(b"0123456789abcdef", 1700000000, b"{}");
        assert!(s.starts_with("sha256=") && s.len() == 7 + 64);
        assert!(verify(b"0123456789abcdef", "1700000000", b"{}", &s));
        assert!(!verify(b"0123456789abcdef", "1700000001", b"{}", &s));
        assert!(!verify(b"0123456789abcdef", "1700000000", b"{ }", &s));
        assert!(!verify(b"another secret!!", "1700000000", b"{}", &s));
        assert!(!verify(b"0123456789abcdef", "1700000000", b"{}", "sha1=00"));
    }

    #[test]
    fn generic_request_is_signed_and_stable() {
        let rc = Receiver {
            name: "g".into(),
            kind: ReceiverKind::Generic,
            url: Some("http://127.0.0.1:1/h".into()),
            secret: Some("0123456789abcdef".into()),
            routing_key: None,
        };
        let d = delivery(WebhookEvent::Trigger);
        let a = request(&rc, &d, &Context::default(), 100);
        let b = request(&rc, &d, &Context::default(), 200);
        assert_eq!(a.body, b.body, "the body does not change between retries");
        let h = |r: &Request, k: &str| r.headers.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone()).unwrap();
        assert_eq!(h(&a, TIMESTAMP_HEADER), "100");
        assert!(verify(b"0123456789abcdef", "100", &a.body, &h(&a, SIGNATURE_HEADER)));
        assert_ne!(h(&a, SIGNATURE_HEADER), h(&b, SIGNATURE_HEADER));
        let v: Value = serde_json::from_slice(&a.body).unwrap();
        assert_eq!(v["event"], "trigger");
        assert_eq!(v["alert"]["kind"], "stopped");
    }
}
