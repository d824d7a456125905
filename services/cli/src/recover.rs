//! `diverwatch recover`: rebuilds an MCAP file that a crash left without its summary.

use anyhow::{Result, anyhow};
use clap::Args;
use diverwatch_recording::recover_file;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Args)]
pub struct RecoverArgs {
    /// The damaged (or complete) MCAP file; it is only read.
    pub input: PathBuf,
    /// Where to write the rebuilt file [default: `<input stem>.recovered.mcap` beside it].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The default output beside the input.
pub fn default_out(input: &std::path::Path) -> PathBuf {
    let stem = input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    input.with_file_name(format!("{stem}.recovered.mcap"))
}

pub fn run(a: RecoverArgs) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| default_out(&a.input));
    if !a.input.is_file() {
        return Err(anyhow!("{}: no such file", a.input.display()));
    }
    let t0 = Instant::now();
    let rep = recover_file(&a.input, &out)?;
    let took = t0.elapsed();
    let size_out = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    println!("{} -> {}", a.input.display(), out.display());
    println!(
        "  input {} bytes, {}; output {size_out} bytes",
        rep.bytes_in,
        if rep.complete { "complete (nothing lost)".to_string() } else { format!("truncated ({})", rep.stopped_by.as_deref().unwrap_or("?")) }
    );
    println!(
        "  {} messages on {} channels, {} metadata records, {} attachments; newest log time {}",
        rep.messages,
        rep.channels,
        rep.metadata,
        rep.attachments,
        rep.last_log_ns.map(|t| format!("{:.3} s", t as f64 * 1e-9)).unwrap_or_else(|| "-".into())
    );
    println!("  took {:.1} ms", took.as_secs_f64() * 1e3);
    Ok(())
}
