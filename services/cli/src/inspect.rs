//! `diverwatch inspect`: what is inside an MCAP file.

use anyhow::Result;
use clap::Args;
use diverwatch_proto::{DATASET_METADATA, RECORDING_METADATA};
use diverwatch_recording::RecordingReader;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The MCAP file.
    pub file: PathBuf,
}

pub fn run(args: InspectArgs) -> Result<()> {
    let r = RecordingReader::open(&args.file)?;
    println!("{}", args.file.display());
    for name in [RECORDING_METADATA, DATASET_METADATA] {
        if let Some(meta) = r.metadata(name)? {
            println!("metadata {name}:");
            for (k, v) in meta {
                println!("  {k} = {v}");
            }
        }
    }
    println!("{:<48} {:<30} {:>9}  synthetic", "topic", "schema", "messages");
    for c in r.channels()? {
        let synthetic = c.metadata.get("synthetic").map(String::as_str).unwrap_or("?");
        println!("{:<48} {:<30} {:>9}  {synthetic}", c.topic, c.schema_name, c.messages);
    }
    Ok(())
}
