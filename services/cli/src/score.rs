//! `diverwatch score`: a saved model on a dataset, through the serving path: the metrics an ML
//! researcher checks on held-out divers.

use crate::zoo::load_model;
use anyhow::{Result, bail};
use clap::Args;
use diverwatch_models::Metrics;
use diverwatch_recording::read_dataset;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct ScoreArgs {
    /// Model directory written by `diverwatch train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset files (their layout and N must match the model's card).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
}

pub fn run(args: ScoreArgs) -> Result<()> {
    let mut model = load_model(&args.model)?;
    let (mut truth, mut predicted) = (Vec::new(), Vec::new());
    for path in &args.data {
        let (info, windows) = read_dataset(path)?;
        let width = info.layout.channels();
        // A `both` or `cues` dataset serves the layouts it contains too: pick their channels out.
        let range = match model.card.layout.range_in(info.layout) {
            Some(r) => r,
            None => {
                model.card.check_input(info.layout, info.n)?;
                0..width
            }
        };
        model.card.check_input(model.card.layout, info.n)?;
        for w in &windows {
            let x: Vec<f32> = w.data.chunks_exact(width).flat_map(|r| r[range.clone()].iter().copied()).collect();
            let p = model.predict_raw(&x)?;
            truth.push(w.label);
            predicted.push(diverwatch_models::label_of(&p));
        }
    }
    if truth.is_empty() {
        bail!("the datasets hold no windows");
    }
    let m = Metrics::compute(&truth, &predicted);
    println!(
        "{} ({} layout) on {} windows: accuracy {:.2} %, balanced accuracy {:.2} %, not-swimming recall {:.2} %, swimming recall {:.2} %",
        model.card.model,
        model.card.layout.name(),
        m.n,
        m.accuracy * 100.0,
        m.balanced_accuracy * 100.0,
        m.recall_not_swimming * 100.0,
        m.recall_swimming * 100.0
    );
    Ok(())
}
