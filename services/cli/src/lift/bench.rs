//! `diverwatch lift bench`: cost per frame of lifters (clip normalisation plus ONNX Runtime,
//! batch 1, one thread), medians.

use super::recordings::read_tracks;
use crate::arg_groups::VariantArg;
use anyhow::{Result, anyhow, bail};
use clap::Args;
use diverwatch_lifter::{JOINTS, LifterCard, clip};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Lifters to time.
    #[arg(long, required = true, num_args = 1..)]
    pub model: Vec<PathBuf>,
    #[command(flatten)]
    pub variant: VariantArg,
    /// Frames timed per model (after 50 warm-up frames).
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Recording whose clips are timed (default: a fixed pseudo-random clip).
    #[arg(long)]
    pub data: Option<PathBuf>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub(super) fn bench(a: BenchArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    println!("| model | channels | parameters | median ms/frame | p90 ms/frame |");
    println!("|---|---|---|---|---|");
    for model in &a.model {
        let mut lifter = super::load(model, &a.variant)?;
        let frames = lifter.frames();
        // Raw 2D points of one clip: the cost timed includes the normalisation.
        let raw: Vec<[[f64; 2]; JOINTS]> = match &a.data {
            Some(p) => {
                let (tracks, _, _) = read_tracks(p)?;
                let obs = tracks.values().flat_map(|t| t.observations.iter()).take(frames).map(|o| o.points).collect::<Vec<_>>();
                if obs.len() < frames || obs.iter().flatten().flatten().any(|v| !v.is_finite()) {
                    bail!("--data {}: no {frames} consecutive complete 2D poses at its start", p.display());
                }
                obs
            }
            None => {
                let mut rng = diverwatch_nn::train::SplitMix64::new(5);
                (0..frames).map(|_| std::array::from_fn(|_| [rng.next_f64() - 0.5, rng.next_f64() - 0.5])).collect()
            }
        };
        let target = lifter.variant().target(frames);
        let mut times = Vec::with_capacity(a.frames);
        for i in 0..a.frames + 50 {
            let t0 = Instant::now();
            let (input, log_scale) = clip::normalise(&raw, target).ok_or_else(|| anyhow!("degenerate bench clip"))?;
            let pose = lifter.lift(&input, log_scale)?;
            std::hint::black_box(pose);
            if i >= 50 {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        let mut sorted = times.clone();
        let med = median(&mut sorted);
        let p90 = sorted[(sorted.len() * 9 / 10).min(sorted.len() - 1)];
        let channels = lifter.metadata(diverwatch_lifter::meta::CHANNELS).unwrap_or("?").to_string();
        let params = LifterCard::load(model).map(|c| c.parameters.to_string()).unwrap_or_else(|_| "?".into());
        println!("| {} | {channels} | {params} | {med:.4} | {p90:.4} |", model.display());
    }
    Ok(())
}
