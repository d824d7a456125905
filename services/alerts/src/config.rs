//! Webhook configuration: the receivers and the retry policy, from a TOML or JSON file.
//!
//! ```toml
//! [retry]
//! initial_backoff_ms = 1000
//! max_backoff_ms = 300000
//!
//! [[receiver]]
//! name = "ops"
//! kind = "generic"
//! url = "https://ops.example.org/hooks/diverwatch"
//! secret = "at least 16 characters"
//!
//! [[receiver]]
//! name = "alertmanager"
//! kind = "alertmanager"
//! url = "http://alerts.example.org:9095/webhook"
//!
//! [[receiver]]
//! name = "pagerduty"
//! kind = "pagerduty"
//! routing_key = "0123456789abcdef0123456789abcdef"
//! ```

use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;
use thiserror::Error;

/// The PagerDuty Events API v2 endpoint, used when a `pagerduty` receiver names no `url`.
pub const PAGERDUTY_EVENTS_URL: &str = "https://events.pagerduty.com/v2/enqueue";

/// Shortest accepted HMAC secret of a generic receiver, bytes.
pub const MIN_SECRET_LEN: usize = 16;

/// Which payload a receiver gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReceiverKind {
    /// Our own JSON, signed with HMAC-SHA256 (`X-Diverwatch-Signature`).
    Generic,
    /// The body Prometheus Alertmanager's webhook receiver sends (version "4").
    Alertmanager,
    /// PagerDuty Events API v2.
    Pagerduty,
}

impl ReceiverKind {
    pub fn name(self) -> &'static str {
        match self {
            ReceiverKind::Generic => "generic",
            ReceiverKind::Alertmanager => "alertmanager",
            ReceiverKind::Pagerduty => "pagerduty",
        }
    }
}

/// One place alerts are sent to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Receiver {
    /// Unique name: deliveries are queued per receiver name, so keep it when the URL changes.
    pub name: String,
    pub kind: ReceiverKind,
    /// Where to POST. Optional only for `pagerduty` (defaults to the Events API v2 endpoint).
    #[serde(default)]
    pub url: Option<String>,
    /// HMAC-SHA256 key of a `generic` receiver (required there, refused elsewhere).
    #[serde(default, skip_serializing)]
    pub secret: Option<String>,
    /// Integration key of a `pagerduty` receiver (required there, refused elsewhere).
    #[serde(default, skip_serializing)]
    pub routing_key: Option<String>,
}

impl Receiver {
    /// The URL deliveries go to.
    pub fn endpoint(&self) -> &str {
        self.url.as_deref().unwrap_or(PAGERDUTY_EVENTS_URL)
    }

    /// Scheme, host and port of the endpoint only: safe to show (paths often carry tokens).
    pub fn endpoint_redacted(&self) -> String {
        match reqwest::Url::parse(self.endpoint()) {
            Ok(u) => match (u.host_str(), u.port()) {
                (Some(h), Some(p)) => format!("{}://{h}:{p}/…", u.scheme()),
                (Some(h), None) => format!("{}://{h}/…", u.scheme()),
                _ => format!("{}://…", u.scheme()),
            },
            Err(_) => "(invalid url)".to_string(),
        }
    }
}

/// Retries of one delivery: exponential backoff, capped, with jitter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RetryPolicy {
    /// Wait after the first failed attempt, ms; doubles after each further failure.
    #[serde(default = "default_initial_backoff_ms")]
    pub initial_backoff_ms: u64,
    /// Longest wait between attempts, ms.
    #[serde(default = "default_max_backoff_ms")]
    pub max_backoff_ms: u64,
    /// Time limit of one HTTP request (connect, send, response), ms.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// A delivery still failing this long after it was queued is marked failed, s; 0 = never.
    #[serde(default = "default_give_up_after_s")]
    pub give_up_after_s: u64,
}

fn default_initial_backoff_ms() -> u64 {
    1_000
}
fn default_max_backoff_ms() -> u64 {
    300_000
}
fn default_timeout_ms() -> u64 {
    10_000
}
fn default_give_up_after_s() -> u64 {
    86_400
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            initial_backoff_ms: default_initial_backoff_ms(),
            max_backoff_ms: default_max_backoff_ms(),
            timeout_ms: default_timeout_ms(),
            give_up_after_s: default_give_up_after_s(),
        }
    }
}

impl RetryPolicy {
    /// Wait before the next attempt after `failures` failed ones (1 = the first failed):
    /// `min(max, initial * 2^(failures-1))`, then "equal jitter": half of it fixed, half
    /// scaled by `unit` in [0, 1), so that receivers coming back are not hit in lockstep.
    pub fn backoff(&self, failures: u32, unit: f64) -> Duration {
        let exp = failures.saturating_sub(1).min(40);
        let base = self.initial_backoff_ms.saturating_mul(1u64 << exp).min(self.max_backoff_ms);
        let unit = unit.clamp(0.0, 1.0);
        let ms = base / 2 + ((base - base / 2) as f64 * unit) as u64;
        Duration::from_millis(ms.max(1))
    }

    pub fn timeout(&self) -> Duration {
        Duration::from_millis(self.timeout_ms)
    }

    pub fn give_up_after(&self) -> Option<Duration> {
        (self.give_up_after_s > 0).then(|| Duration::from_secs(self.give_up_after_s))
    }
}

/// Every receiver and the retry policy.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebhookConfig {
    /// The dashboard's URL as receivers should link to it (Alertmanager `externalURL`,
    /// PagerDuty `client_url`).
    #[serde(default)]
    pub external_url: Option<String>,
    #[serde(default)]
    pub retry: RetryPolicy,
    #[serde(default, rename = "receiver")]
    pub receivers: Vec<Receiver>,
}

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("webhook configuration {path}: cannot read it: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("webhook configuration {path}: {message}")]
    Parse { path: String, message: String },
    #[error("webhook configuration: {0}")]
    Invalid(String),
}

impl WebhookConfig {
    /// Reads a `.json` file as JSON, anything else as TOML, and validates it.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: p.clone(), source })?;
        let cfg = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) { Self::from_json_str(&text) } else { Self::from_toml_str(&text) };
        cfg.map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse { path: p, message },
            ConfigError::Invalid(message) => ConfigError::Parse { path: p, message },
            other => other,
        })
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: WebhookConfig = toml::from_str(text).map_err(|e| ConfigError::Parse { path: "(toml)".into(), message: e.to_string() })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_json_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: WebhookConfig = serde_json::from_str(text).map_err(|e| ConfigError::Parse { path: "(json)".into(), message: e.to_string() })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Names unique and non-empty, URLs http(s), each kind with exactly the credentials it uses.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let r = &self.retry;
        if r.initial_backoff_ms == 0 || r.max_backoff_ms < r.initial_backoff_ms {
            return bad(format!("retry: initial_backoff_ms ({}) must be positive and not above max_backoff_ms ({})", r.initial_backoff_ms, r.max_backoff_ms));
        }
        if r.timeout_ms == 0 {
            return bad("retry: timeout_ms must be positive".into());
        }
        let mut seen = std::collections::HashSet::new();
        for (i, rc) in self.receivers.iter().enumerate() {
            let who = format!("receiver {} (`{}`)", i + 1, rc.name);
            if rc.name.trim().is_empty() {
                return bad(format!("receiver {}: `name` must not be empty", i + 1));
            }
            if !seen.insert(rc.name.as_str()) {
                return bad(format!("{who}: the name is used twice; receiver names must be unique"));
            }
            if rc.url.is_none() && rc.kind != ReceiverKind::Pagerduty {
                return bad(format!("{who}: `url` is required for kind {}", rc.kind.name()));
            }
            match reqwest::Url::parse(rc.endpoint()) {
                Ok(u) if matches!(u.scheme(), "http" | "https") && u.host_str().is_some() => {}
                Ok(u) => return bad(format!("{who}: url must be http:// or https:// with a host, got scheme `{}`", u.scheme())),
                Err(e) => return bad(format!("{who}: url is not a valid URL: {e}")),
            }
            let has = |o: &Option<String>| o.as_deref().is_some_and(|s| !s.is_empty());
            match rc.kind {
                ReceiverKind::Generic => {
                    if !has(&rc.secret) {
                        return bad(format!("{who}: a generic receiver needs `secret` (the HMAC-SHA256 key)"));
                    }
                    if rc.secret.as_deref().is_some_and(|s| s.len() < MIN_SECRET_LEN) {
                        return bad(format!("{who}: `secret` must be at least {MIN_SECRET_LEN} bytes"));
                    }
                }
                ReceiverKind::Pagerduty => {
                    if !has(&rc.routing_key) {
                        return bad(format!("{who}: a pagerduty receiver needs `routing_key` (the integration key)"));
                    }
                }
                ReceiverKind::Alertmanager => {}
            }
            if rc.kind != ReceiverKind::Generic && rc.secret.is_some() {
                return bad(format!("{who}: `secret` is only used by generic receivers"));
            }
            if rc.kind != ReceiverKind::Pagerduty && rc.routing_key.is_some() {
                return bad(format!("{who}: `routing_key` is only used by pagerduty receivers"));
            }
        }
        Ok(())
    }

    pub fn receiver(&self, name: &str) -> Option<&Receiver> {
        self.receivers.iter().find(|r| r.name == name)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        [retry]
        initial_backoff_ms = 200
        max_backoff_ms = 2000

        [[receiver]]
        name = "ops"
        kind = "generic"
        url = "http://127.0.0.1:9/hook"
        secret = "0123456789abcdef"

        [[receiver]]
        name = "am"
        kind = "alertmanager"
        url = "http://127.0.0.1:9/am"

        [[receiver]]
        name = "pd"
        kind = "pagerduty"
        routing_key = "R0UT1NGKEY"
    "#;

    #[test]
    fn parses_toml_with_defaults() {
        let c = WebhookConfig::from_toml_str(GOOD).unwrap();
        assert_eq!(c.receivers.len(), 3);
        assert_eq!(c.retry.timeout_ms, 10_000);
        assert_eq!(c.receiver("pd").unwrap().endpoint(), PAGERDUTY_EVENTS_URL);
        assert_eq!(c.receiver("ops").unwrap().endpoint_redacted(), "http://127.0.0.1:9/…");
    }

    #[test]
    fn json_is_the_same_config() {
        let c = WebhookConfig::from_json_str(r#"{"receiver":[{"name":"pd","kind":"pagerduty","routing_key":"k"}],"retry":{"initial_backoff_ms":5}}"#).unwrap();
        assert_eq!(c.receivers[0].kind, ReceiverKind::Pagerduty);
        assert_eq!(c.retry.initial_backoff_ms, 5);
        assert_eq!(c.retry.max_backoff_ms, 300_000);
    }

    fn err(text: &str) -> String {
        WebhookConfig::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn bad_configs_say_what_is_wrong() {
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"generic\"\nurl = \"http://x/\"\n");
        assert!(e.contains("needs `secret`"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"generic\"\nurl = \"http://x/\"\nsecret = \"short\"\n");
        assert!(e.contains("at least 16"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"slack\"\nurl = \"http://x/\"\n");
        assert!(e.contains("slack"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\nurl = \"ftp://x/\"\n");
        assert!(e.contains("http:// or https://"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\n");
        assert!(e.contains("`url` is required"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"pagerduty\"\n");
        assert!(e.contains("routing_key"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\nurl = \"http://x/\"\nsecret = \"0123456789abcdef\"\n");
        assert!(e.contains("only used by generic"), "{e}");
        let e = err(
            "[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\nurl = \"http://x/\"\n[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\nurl = \"http://y/\"\n",
        );
        assert!(e.contains("used twice"), "{e}");
        let e = err("[[receiver]]\nname = \"a\"\nkind = \"alertmanager\"\nurl = \"http://x/\"\ncolour = 1\n");
        assert!(e.contains("colour"), "{e}");
        let e = err("[retry]\ninitial_backoff_ms = 0\n");
        assert!(e.contains("initial_backoff_ms"), "{e}");
    }

    #[test]
    fn file_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("hooks.toml");
        std::fs::write(&p, "[[receiver]]\nname = \"\"\nkind = \"generic\"\n").unwrap();
        let e = WebhookConfig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("hooks.toml") && e.contains("must not be empty"), "{e}");
        let e = WebhookConfig::from_file(&dir.path().join("missing.toml")).unwrap_err().to_string();
        assert!(e.contains("missing.toml") && e.contains("cannot read"), "{e}");
    }

    #[test]
    fn backoff_doubles_caps_and_jitters() {
        let p = RetryPolicy { initial_backoff_ms: 100, max_backoff_ms: 1000, ..RetryPolicy::default() };
        assert_eq!(p.backoff(1, 0.0), Duration::from_millis(50));
        assert_eq!(p.backoff(1, 1.0), Duration::from_millis(100));
        assert_eq!(p.backoff(2, 1.0), Duration::from_millis(200));
        assert_eq!(p.backoff(3, 0.5), Duration::from_millis(300));
        assert_eq!(p.backoff(10, 1.0), Duration::from_millis(1000));
        assert_eq!(p.backoff(u32::MAX, 0.0), Duration::from_millis(500));
        for f in 1..20 {
            let lo = p.backoff(f, 0.0);
            let hi = p.backoff(f, 1.0);
            assert!(lo <= hi && hi <= Duration::from_millis(1000) && lo * 2 >= hi - Duration::from_millis(1));
        }
    }
}
