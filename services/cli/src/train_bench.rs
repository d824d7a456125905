//! `diverwatch bench-train`: seconds per training epoch of each network on each training backend.
//!
//! The inputs are SYNTHETIC random windows (`windows x n x channels`, labels alternating) and
//! clips (`clips x 27 x 12 x 2`, random 3D targets), the same for every backend (fixed seed): an
//! epoch's time does not depend on the values. What is timed is an epoch's training batches
//! (shuffled, forward, loss, backward, Adam step; `EpochReport::train_seconds`), not the
//! validation pass after it, which is given 64 windows only. The transformer's pre-training and
//! fine-tuning epochs are separate rows. `scripts/torch_epoch.py` times the same networks'
//! epochs in PyTorch on the same shapes.

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_lifter::Variant;
use diverwatch_lifter::clip::ClipSet;
use diverwatch_lifter::train::{LiftTrainOptions, parameters};
use diverwatch_models::{TrainOptions, WindowSet};
use diverwatch_nn::TrainBackend;
use diverwatch_nn::train::SplitMix64;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct BenchTrainArgs {
    /// Comma-separated networks: cnn, cnn_cw, cnn_lstm_dn, cnn_lstm_lw, transformer, and
    /// lifterC for the centred lifter of C channels (lifter128 is the shipped width, lifter1024
    /// VideoPose3D's). Default: the five classifiers and lifter128.
    #[arg(long, value_delimiter = ',')]
    pub models: Vec<String>,
    /// Comma-separated backends (default: every backend this binary holds whose device answers).
    #[arg(long, value_delimiter = ',')]
    pub backends: Vec<String>,
    /// Training windows of the classifiers.
    #[arg(long, default_value_t = 4096)]
    pub windows: usize,
    /// Window length in samples (the paper's 50: 5 s at 10 Hz).
    #[arg(long, default_value_t = 50)]
    pub n: usize,
    /// Channels per sample (33: the translational layout).
    #[arg(long, default_value_t = 33)]
    pub channels: usize,
    /// Training clips of the lifter.
    #[arg(long, default_value_t = 4096)]
    pub clips: usize,
    /// Epochs timed per network and backend; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub epochs: usize,
    /// Seed of the data and of training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write the rows as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One network on one backend.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub model: String,
    pub backend: String,
    /// `train`, or `pretrain` for the transformer's masked-value epochs.
    pub phase: &'static str,
    pub parameters: usize,
    /// Windows (classifiers) or clips (lifter) per epoch.
    pub items: usize,
    pub batch: usize,
    pub epoch_seconds: Vec<f64>,
    pub median_seconds: f64,
}

/// What the figures were measured on.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub synthetic: bool,
    /// Threads the CPU backends may use (RAYON_NUM_THREADS, else the machine's).
    pub threads: usize,
    pub release_build: bool,
    pub rows: Vec<Row>,
}

const CLASSIFIERS: [&str; 5] = diverwatch_nn::ARCHITECTURES;

/// `lifterC` -> C.
fn lifter_channels(name: &str) -> Option<usize> {
    name.strip_prefix("lifter").and_then(|c| c.parse().ok()).filter(|&c| c > 0)
}

fn random_windows(count: usize, n: usize, channels: usize, rng: &mut SplitMix64) -> WindowSet {
    let mut set = WindowSet::new(n, channels);
    let mut w = vec![0.0f32; n * channels];
    for i in 0..count {
        w.iter_mut().for_each(|v| *v = (rng.next_f64() * 2.0 - 1.0) as f32);
        set.push(&w, (i % 2) as u8);
    }
    set
}

fn random_clips(count: usize, rng: &mut SplitMix64) -> ClipSet {
    let frames = diverwatch_lifter::net::FRAMES;
    let mut set = ClipSet::new(frames);
    let mut input = vec![0.0f32; frames * diverwatch_lifter::JOINTS * 2];
    for _ in 0..count {
        input.iter_mut().for_each(|v| *v = (rng.next_f64() * 2.0 - 1.0) as f32);
        let target: [[f32; 3]; diverwatch_lifter::JOINTS] = std::array::from_fn(|_| std::array::from_fn(|_| (rng.next_f64() - 0.5) as f32));
        set.push(&input, 0.0, &target);
    }
    set
}

fn median(v: &[f64]) -> f64 {
    crate::shared::median(v).unwrap_or(f64::NAN)
}

fn classifier_rows(arch: &str, backend: TrainBackend, args: &BenchTrainArgs) -> Result<Vec<Row>> {
    let mut rng = SplitMix64::new(args.seed);
    let train = random_windows(args.windows, args.n, args.channels, &mut rng);
    let validation = random_windows(64, args.n, args.channels, &mut rng);
    let transformer = arch == "transformer";
    let opts = TrainOptions {
        seed: args.seed,
        epochs: args.epochs,
        pretrain_epochs: if transformer { args.epochs } else { 0 },
        patience: 0,
        backend,
        ..TrainOptions::default()
    };
    let net = diverwatch_nn::train(arch, &train, &validation, &opts, &mut |_| {}).map_err(|e| anyhow!("{arch} on {backend}: {e}"))?;
    let row = |phase: &'static str, pretraining: bool| {
        let seconds: Vec<f64> = net.history().iter().filter(|r| r.pretraining == pretraining).map(|r| r.train_seconds).collect();
        Row {
            model: arch.to_string(),
            backend: backend.to_string(),
            phase,
            parameters: net.parameters(),
            items: train.len(),
            batch: opts.batch_size,
            median_seconds: median(&seconds),
            epoch_seconds: seconds,
        }
    };
    Ok(if transformer { vec![row("pretrain", true), row("train", false)] } else { vec![row("train", false)] })
}

fn lifter_row(name: &str, channels: usize, backend: TrainBackend, args: &BenchTrainArgs) -> Result<Row> {
    let mut rng = SplitMix64::new(args.seed);
    let train = random_clips(args.clips, &mut rng);
    let validation = random_clips(64, &mut rng);
    let opts = LiftTrainOptions { seed: args.seed, epochs: args.epochs, channels, backend, ..LiftTrainOptions::default() };
    let dt_s = diverwatch_core::timebase::TimebaseConfig::default().dt_ns as f64 * 1e-9;
    let (net, epochs) =
        diverwatch_lifter::train::train(Variant::Centred, &train, &validation, &opts, dt_s, &mut |_| {}).map_err(|e| anyhow!("{name} on {backend}: {e}"))?;
    let seconds: Vec<f64> = epochs.iter().map(|e| e.train_seconds).collect();
    Ok(Row {
        model: name.to_string(),
        backend: backend.to_string(),
        phase: "train",
        parameters: parameters(&net),
        items: train.len(),
        batch: opts.batch_size,
        median_seconds: median(&seconds),
        epoch_seconds: seconds,
    })
}

pub fn run(args: BenchTrainArgs) -> Result<()> {
    let models: Vec<String> =
        if args.models.is_empty() { CLASSIFIERS.iter().map(|s| s.to_string()).chain(["lifter128".to_string()]).collect() } else { args.models.clone() };
    for m in &models {
        if !CLASSIFIERS.contains(&m.as_str()) && lifter_channels(m).is_none() {
            bail!("--models: unknown network '{m}' ({}, or lifterC for a lifter of C channels)", CLASSIFIERS.join(", "));
        }
    }
    let backends: Vec<TrainBackend> = if args.backends.is_empty() {
        diverwatch_nn::backend::usable()
    } else {
        args.backends.iter().map(|b| b.parse().map_err(|e: String| anyhow!("--backends: {e}"))).collect::<Result<_>>()?
    };
    for &b in &backends {
        diverwatch_nn::device(b).map_err(|e| anyhow!("--backends: {e}"))?;
    }
    if args.epochs == 0 || args.windows < 2 || args.clips < 2 || args.n < 4 || args.channels == 0 {
        bail!("--epochs must be at least 1, --windows and --clips at least 2, --n at least 4, --channels at least 1");
    }
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&t: &usize| t > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let release_build = !cfg!(debug_assertions);
    println!(
        "seconds per training epoch: {} windows of {} x {}, {} lifter clips, SYNTHETIC random values; median of {} epochs; {threads} threads; {} build",
        args.windows,
        args.n,
        args.channels,
        args.clips,
        args.epochs,
        if release_build { "release" } else { "debug (dependencies optimised)" }
    );
    println!("{:<14} {:<9} {:<9} {:>10} {:>7} {:>10}  epochs", "network", "backend", "phase", "parameters", "batch", "median s");
    let mut rows = Vec::new();
    for m in &models {
        for &b in &backends {
            let new = match lifter_channels(m) {
                Some(c) => vec![lifter_row(m, c, b, &args)?],
                None => classifier_rows(m, b, &args)?,
            };
            for r in new {
                let all: Vec<String> = r.epoch_seconds.iter().map(|s| format!("{s:.2}")).collect();
                println!(
                    "{:<14} {:<9} {:<9} {:>10} {:>7} {:>10.2}  [{}]",
                    r.model,
                    r.backend,
                    r.phase,
                    r.parameters,
                    r.batch,
                    r.median_seconds,
                    all.join(", ")
                );
                rows.push(r);
            }
        }
    }
    if let Some(path) = &args.json {
        let report = Report { synthetic: true, threads, release_build, rows };
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n").with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
