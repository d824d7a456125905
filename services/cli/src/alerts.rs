//! `diverwatch alerts`: the topside's alert database from the command line: history,
//! acknowledgements, webhook delivery status, and a check of a webhook configuration.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use diverwatch_alerts::{AlertStore, HistoryQuery, WebhookConfig};
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct AlertsArgs {
    #[command(subcommand)]
    pub command: AlertsCommand,
}

#[derive(Debug, Subcommand)]
pub enum AlertsCommand {
    /// Alerts newest first, with who acknowledged and how each ended.
    History {
        /// The topside's database (`diverwatch topside --db`).
        #[arg(long)]
        db: PathBuf,
        /// Only this robot.
        #[arg(long)]
        robot: Option<String>,
        /// Only this diver (track id).
        #[arg(long)]
        track: Option<u32>,
        #[arg(long, default_value_t = 50)]
        limit: u32,
        /// JSON lines instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Acknowledgements requested on the dashboard, newest first, and whether the robot's
    /// monitor confirmed them.
    Acks {
        #[arg(long)]
        db: PathBuf,
        #[arg(long)]
        robot: Option<String>,
        #[arg(long, default_value_t = 50)]
        limit: u32,
        #[arg(long)]
        json: bool,
    },
    /// Webhook delivery status per receiver (pending, delivered, failed, last error) and the
    /// most recent deliveries.
    Deliveries {
        #[arg(long)]
        db: PathBuf,
        /// The webhook configuration, to list receivers with nothing queued yet.
        #[arg(long)]
        webhooks: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        limit: u32,
        #[arg(long)]
        json: bool,
    },
    /// Read and validate a webhook configuration; print its receivers (secrets and URL paths
    /// left out).
    Check {
        /// TOML, or JSON for a `.json` file.
        webhooks: PathBuf,
    },
}

fn open_existing(db: &Path) -> Result<AlertStore> {
    // Reading a database that is not there is a typo, not a wish for an empty one.
    if !db.exists() {
        anyhow::bail!("alert database {}: no such file (the topside creates it with --db)", db.display());
    }
    Ok(AlertStore::open(db)?)
}

fn secs(ns: i64) -> String {
    format!("{:.1}", ns as f64 * 1e-9)
}

fn wall(ns: Option<i64>) -> String {
    ns.map(diverwatch_alerts::payload::rfc3339).unwrap_or_else(|| "-".into())
}

pub fn run(a: AlertsArgs) -> Result<()> {
    match a.command {
        AlertsCommand::History { db, robot, track, limit, json } => {
            let store = open_existing(&db)?;
            let list = store.history(&HistoryQuery { robot, track_id: track, before_seq: None, limit: Some(limit) })?;
            if json {
                for r in &list {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!("{:<36} {:<14} {:>10}  {:<10} {:<12} resolved", "alert", "kind", "raised_s", "status", "acked_by");
            for r in &list {
                let kind = serde_json::to_value(r.kind)?.as_str().unwrap_or("?").to_string();
                let status = serde_json::to_value(r.status)?.as_str().unwrap_or("?").to_string();
                let resolved = r.resolved.as_ref().map_or("-".to_string(), |x| format!("{} ({})", x.reason, x.source));
                println!("{:<36} {:<14} {:>10}  {:<10} {:<12} {resolved}", r.alert_id, kind, secs(r.raised_ns), status, r.acknowledged_by().unwrap_or("-"));
            }
            println!("{} alert(s) in {}", list.len(), db.display());
        }
        AlertsCommand::Acks { db, robot, limit, json } => {
            let store = open_existing(&db)?;
            let list = store.ack_requests(robot.as_deref(), limit)?;
            if json {
                for r in &list {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!("{:<32} {:<10} {:>5} {:<12} {:<32} confirmed", "requested", "robot", "track", "by", "alerts");
            for r in &list {
                println!(
                    "{:<32} {:<10} {:>5} {:<12} {:<32} {}",
                    wall(Some(r.requested_ns)),
                    r.robot,
                    r.track_id,
                    r.by,
                    r.matched.join(","),
                    wall(r.confirmed_ns)
                );
            }
        }
        AlertsCommand::Deliveries { db, webhooks, limit, json } => {
            let store = open_existing(&db)?;
            let cfg = match &webhooks {
                Some(p) => WebhookConfig::from_file(p)?,
                None => WebhookConfig::default(),
            };
            let status = store.delivery_status(&cfg.receivers)?;
            let recent = store.deliveries(None, None, limit)?;
            if json {
                let recent: Vec<diverwatch_alerts::DeliverySummary> = recent.into_iter().map(Into::into).collect();
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "receivers": status, "recent": recent }))?);
                return Ok(());
            }
            println!("{:<16} {:<13} {:>8} {:>10} {:>7} {:>9}  last error", "receiver", "kind", "pending", "delivered", "failed", "attempts");
            for s in &status {
                let kind = s.kind.map_or("(removed)", |k| k.name());
                println!(
                    "{:<16} {:<13} {:>8} {:>10} {:>7} {:>9}  {}",
                    s.name,
                    kind,
                    s.pending,
                    s.delivered,
                    s.failed,
                    s.head_attempts,
                    s.last_error.as_deref().unwrap_or("-")
                );
            }
            println!();
            println!("{:>6} {:<16} {:<36} {:<12} {:<10} {:>8}", "id", "receiver", "alert", "event", "state", "attempts");
            for d in &recent {
                let event = serde_json::to_value(d.event)?.as_str().unwrap_or("?").to_string();
                let state = serde_json::to_value(d.state)?.as_str().unwrap_or("?").to_string();
                println!("{:>6} {:<16} {:<36} {:<12} {:<10} {:>8}", d.id, d.receiver, d.alert_id, event, state, d.attempts);
            }
        }
        AlertsCommand::Check { webhooks } => {
            let cfg = WebhookConfig::from_file(&webhooks).with_context(|| format!("checking {}", webhooks.display()))?;
            let r = &cfg.retry;
            println!(
                "{}: {} receiver(s); backoff {} ms doubling to {} ms, timeout {} ms, give up after {} s",
                webhooks.display(),
                cfg.receivers.len(),
                r.initial_backoff_ms,
                r.max_backoff_ms,
                r.timeout_ms,
                r.give_up_after_s
            );
            for rc in &cfg.receivers {
                println!("  {:<16} {:<13} {}", rc.name, rc.kind.name(), rc.endpoint_redacted());
            }
        }
    }
    Ok(())
}
