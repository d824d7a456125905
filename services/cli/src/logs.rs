//! `diverwatch logs`: recordings from afar. Over HTTP, through the topside's API (a bearer
//! token from `DIVERWATCH_TOKEN` or `--token-file`, never on the command line), or over Zenoh,
//! from the queryable `diverwatch/<robot>/recordings/**` that the recorder (`--dir`) and
//! `diverwatch logs serve` declare.

use crate::service_node::{NodeArgs, block_on, start, stop};
use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use diverwatch_logs::RecordingInfo;
use diverwatch_node::{Query, shutdown_signal};
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Clone, Args)]
pub struct LogsArgs {
    #[command(subcommand)]
    pub command: LogsCommand,
}

/// Where the recordings are.
#[derive(Debug, Clone, Args)]
pub struct Remote {
    /// The topside's base URL, e.g. `http://topside:8080` (plain HTTP); without it, Zenoh.
    #[arg(long)]
    pub http: Option<String>,
    /// File holding the bearer token (else the `DIVERWATCH_TOKEN` environment variable).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// Over Zenoh: the robot whose recordings to ask for.
    #[arg(long = "from", default_value = "sim-auv")]
    pub from_robot: String,
    /// Over Zenoh: how long to wait for the answer, s.
    #[arg(long, default_value_t = 60.0)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub node: NodeArgs,
}

#[derive(Debug, Clone, Subcommand)]
pub enum LogsCommand {
    /// List the recordings: name, robot, time range, size, channels.
    List {
        #[command(flatten)]
        remote: Remote,
        /// Print the JSON list instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Download a recording, whole or cut to a time range and channel subset (a new MCAP).
    Get {
        /// Recording name, as listed.
        name: String,
        /// File to write.
        #[arg(long)]
        out: PathBuf,
        /// Keep messages from this log time on, s (as listed: start_s).
        #[arg(long)]
        start_s: Option<f64>,
        /// Keep messages up to this log time, s.
        #[arg(long)]
        end_s: Option<f64>,
        /// Keep only these channels (comma-separated topics, as listed).
        #[arg(long)]
        channels: Option<String>,
        #[command(flatten)]
        remote: Remote,
    },
    /// Answer `logs list|get` over Zenoh for the recordings in a directory (no HTTP here:
    /// HTTP goes through the topside, which checks tokens).
    Serve {
        /// The recordings' directory.
        #[arg(long)]
        dir: PathBuf,
        #[command(flatten)]
        node: NodeArgs,
    },
}

fn token(r: &Remote) -> Result<String> {
    let t = match &r.token_file {
        Some(f) => std::fs::read_to_string(f).with_context(|| format!("--token-file {}", f.display()))?,
        None => std::env::var("DIVERWATCH_TOKEN").map_err(|_| anyhow!("no token: set DIVERWATCH_TOKEN or pass --token-file"))?,
    };
    let t = t.trim().to_string();
    if t.is_empty() {
        bail!("the token is empty");
    }
    Ok(t)
}

fn query_string(start_s: Option<f64>, end_s: Option<f64>, channels: &Option<String>, sep: char) -> String {
    let mut parts = Vec::new();
    if let Some(s) = start_s {
        parts.push(format!("start_s={s}"));
    }
    if let Some(s) = end_s {
        parts.push(format!("end_s={s}"));
    }
    if let Some(c) = channels {
        parts.push(format!("channels={c}"));
    }
    parts.join(&sep.to_string())
}

/// Percent-encodes a query value (topics have `/`, lists have `,`).
fn encode(v: &str) -> String {
    v.bytes().map(|b| if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) { (b as char).to_string() } else { format!("%{b:02X}") }).collect()
}

/// GET `url` with the bearer token; the body, or an error with the server's message.
fn http_get(url: &str, token: &str, out: Option<&std::path::Path>) -> Result<Vec<u8>> {
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).timeout_global(Some(Duration::from_secs(600))).build().into();
    let resp = agent.get(url).header("Authorization", &format!("Bearer {token}")).call().with_context(|| format!("GET {url}"))?;
    let status = resp.status();
    let mut body = resp.into_body().into_with_config().limit(u64::MAX).reader();
    if !status.is_success() {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut body, &mut text);
        bail!("GET {url}: {status}: {}", text.trim());
    }
    match out {
        Some(path) => {
            let mut f = std::fs::File::create(path).with_context(|| format!("--out {}", path.display()))?;
            std::io::copy(&mut body, &mut f).with_context(|| format!("GET {url}: writing {}", path.display()))?;
            f.flush()?;
            Ok(Vec::new())
        }
        None => {
            let mut v = Vec::new();
            std::io::Read::read_to_end(&mut body, &mut v).with_context(|| format!("GET {url}"))?;
            Ok(v)
        }
    }
}

/// One query over Zenoh, its answer written to `out` as its chunks arrive
/// ([`diverwatch_logs::Reassembly`]); the queryable's error if it answers with one.
fn zenoh_get<W: Write>(r: &Remote, selector: String, out: W) -> Result<W> {
    let node = r.node.clone();
    let timeout = Duration::from_secs_f64(r.timeout_s.max(0.1));
    let mut result: Option<Result<W>> = None;
    block_on(async {
        let (n, hb) = start(&node, "logs").await?;
        let res: Result<W> = async {
            let mut back = diverwatch_logs::Reassembly::new(out);
            // The route to the queryable is declared asynchronously: ask again until it answers.
            let t0 = std::time::Instant::now();
            loop {
                let replies = n.get_replies(&selector, timeout).await?;
                let mut answered = false;
                while let Some(reply) = replies.recv().await {
                    answered = true;
                    let sample = reply.map_err(|e| anyhow!("{selector}: {e}"))?;
                    back.accept(&sample.payload).map_err(|e| anyhow!("{selector}: {e}"))?;
                }
                if answered {
                    let got = back.received();
                    return back.finish().map_err(|e| anyhow!("{selector}: {e} (received {got} bytes within --timeout-s {})", r.timeout_s));
                }
                if t0.elapsed() >= timeout {
                    bail!("{selector}: no answer within {timeout:?} (is the robot's recorder or `logs serve` up?)");
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
        .await;
        stop(n, hb).await;
        result = Some(res);
        Ok(())
    })?;
    result.unwrap_or_else(|| Err(anyhow!("no answer")))
}

fn print_table(list: &[RecordingInfo]) {
    println!("{:<40} {:<12} {:>14} {:>14} {:>9} {:>12}  channels", "name", "robot", "start_s", "end_s", "messages", "bytes");
    for r in list {
        println!(
            "{:<40} {:<12} {:>14.3} {:>14.3} {:>9} {:>12}  {}{}",
            r.name,
            r.robot.as_deref().unwrap_or("?"),
            r.start_s,
            r.end_s,
            r.messages,
            r.size_bytes,
            r.channels.len(),
            if r.complete { "" } else { "  (being written or cut short)" }
        );
    }
}

/// Answers one query on `<prefix>**` from the recordings in `dir`: the answer made off the
/// async workers, then sent in chunks read one at a time (a few in flight), never held whole.
pub(crate) fn answer_query(dir: PathBuf, prefix: String, q: Query) {
    tokio::spawn(async move {
        let suffix = q.key().strip_prefix(&prefix).unwrap_or("").to_string();
        let params = q.parameters().to_string();
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Result<Vec<u8>, String>>(2);
        let reader = tokio::task::spawn_blocking(move || {
            let answer = diverwatch_logs::zenoh_request(&suffix, &params).and_then(|req| diverwatch_logs::answer(&dir, &req));
            let (src, len) = match answer {
                Ok(a) => a.into_reader(),
                Err(e) => {
                    let _ = tx.blocking_send(Err(e.to_string()));
                    return;
                }
            };
            for chunk in diverwatch_logs::chunks(src, len, diverwatch_logs::CHUNK_BYTES) {
                // A closed channel: the reply could not be sent, the asker is gone.
                if tx.blocking_send(chunk.map_err(|e| format!("recordings: {e}"))).is_err() {
                    return;
                }
            }
        });
        while let Some(part) = rx.recv().await {
            let sent = match part {
                Ok(bytes) => q.reply(bytes).await,
                Err(e) => q.reply_err(e).await,
            };
            if let Err(e) = sent {
                eprintln!("recordings: cannot answer the query on {}: {e}", q.key());
                break;
            }
        }
        drop(rx);
        if let Err(e) = reader.await {
            eprintln!("recordings: answering the query failed: {e}");
        }
    });
}

pub fn run(a: LogsArgs) -> Result<()> {
    match a.command {
        LogsCommand::List { remote, json } => {
            let bytes = match &remote.http {
                Some(base) => http_get(&format!("{}/api/recordings", base.trim_end_matches('/')), &token(&remote)?, None)?,
                None => zenoh_get(&remote, format!("diverwatch/{}/recordings/list", remote.from_robot), Vec::new())?,
            };
            let list: Vec<RecordingInfo> = serde_json::from_slice(&bytes).context("the recordings list does not decode")?;
            if json {
                println!("{}", serde_json::to_string_pretty(&list)?);
            } else {
                print_table(&list);
            }
            Ok(())
        }
        LogsCommand::Get { name, out, start_s, end_s, channels, remote } => {
            diverwatch_logs::check_name(&name)?;
            let whole = start_s.is_none() && end_s.is_none() && channels.is_none();
            match &remote.http {
                Some(base) => {
                    let base = base.trim_end_matches('/');
                    let url = if whole {
                        format!("{base}/api/recordings/{name}")
                    } else {
                        let q = query_string(start_s, end_s, &channels.as_deref().map(encode), '&');
                        format!("{base}/api/recordings/{name}/slice?{q}")
                    };
                    http_get(&url, &token(&remote)?, Some(&out))?;
                }
                None => {
                    let q = query_string(start_s, end_s, &channels, ';');
                    let sel = format!("diverwatch/{}/recordings/{name}{}", remote.from_robot, if q.is_empty() { String::new() } else { format!("?{q}") });
                    // Written beside --out and moved there whole: a failed transfer leaves
                    // neither a torn file nor an earlier --out damaged.
                    let part = out.with_file_name(format!(".{}.part", out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()));
                    let file = std::fs::File::create(&part).with_context(|| format!("--out {}: cannot write {}", out.display(), part.display()))?;
                    let got = zenoh_get(&remote, sel, std::io::BufWriter::new(file))
                        .and_then(|w| w.into_inner().map_err(|e| anyhow!("writing {}: {}", part.display(), e.error())));
                    let moved = got.and_then(|f| {
                        f.sync_all().with_context(|| format!("writing {}", part.display()))?;
                        std::fs::rename(&part, &out).with_context(|| format!("--out {}", out.display()))
                    });
                    if let Err(e) = moved {
                        let _ = std::fs::remove_file(&part);
                        return Err(e);
                    }
                }
            }
            let size = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            println!("{} ({size} bytes)", out.display());
            Ok(())
        }
        LogsCommand::Serve { dir, node } => {
            if !dir.is_dir() {
                bail!("--dir {}: not a directory", dir.display());
            }
            block_on(async move {
                let robot = node.resolve("logs")?.robot;
                let (n, hb) = start(&node, "logs").await?;
                let prefix = format!("diverwatch/{robot}/recordings/");
                let q = n.queryable(&format!("{prefix}**")).await?;
                eprintln!("logs: serving {} on {prefix}**", dir.display());
                let shutdown = shutdown_signal("logs");
                tokio::pin!(shutdown);
                let r = loop {
                    tokio::select! {
                        query = q.recv() => {
                            let Some(query) = query else { break Ok(()) };
                            answer_query(dir.clone(), prefix.clone(), query);
                        }
                        r = &mut shutdown => break r.map_err(anyhow::Error::from),
                    }
                };
                stop(n, hb).await;
                r
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_values_are_percent_encoded() {
        assert_eq!(encode("diverwatch/a/x,b"), "diverwatch%2Fa%2Fx%2Cb");
        assert_eq!(query_string(Some(1.5), None, &Some("a".into()), '&'), "start_s=1.5&channels=a");
    }
}
