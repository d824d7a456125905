//! `diverwatch bench`: the paper's Table 1 protocol, every classifier on every layout, split by
//! diver, with balanced accuracy, not-swimming recall, training time and inference time per
//! window through each model's serving path. `--uea` runs the real-data comparison instead.

use crate::arg_groups::{BackendArgs, ScheduleArgs};
use crate::train::{EpochsRun, predict_all, prepare};
use crate::zoo;
use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_models::{EpochReport, Metrics, TrainOptions};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Dataset files (from `diverwatch dataset`, layout `both` to bench every layout).
    #[arg(long, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Comma-separated classifiers (default: all seven).
    #[arg(long, value_delimiter = ',')]
    pub models: Vec<String>,
    /// Comma-separated layouts (default: trans, rot, both).
    #[arg(long, value_delimiter = ',')]
    pub layouts: Vec<String>,
    /// A small run: few epochs, trees and features, a subsample of the training windows.
    #[arg(long)]
    pub quick: bool,
    /// Seed of the split and of training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub schedule: ScheduleArgs,
    /// Also write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Run the UEA BasicMotions comparison on the .ts files in this directory instead
    /// (scripts/uea_compare.sh fetches them and runs aeon beside us).
    #[arg(long)]
    pub uea: Option<PathBuf>,
    /// With --uea: the problem whose `<PROBLEM>_TRAIN.ts` and `<PROBLEM>_TEST.ts` to compare on.
    #[arg(long, default_value = "BasicMotions", requires = "uea")]
    pub problem: String,
    /// Write each layout's training and test windows of the split (normalised, as the models
    /// see them) as `.ts` files here, `DiverSim<Layout>_TRAIN.ts` and `_TEST.ts`, and train
    /// nothing: the same windows for aeon (scripts/sim_compare.sh) and for `--uea`.
    #[arg(long, conflicts_with = "uea")]
    pub export_ts: Option<PathBuf>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// The `.ts` problem name of a layout's exported split.
pub fn export_problem(layout: FeatureLayout) -> String {
    let name = layout.name();
    let mut chars = name.chars();
    let cap: String = chars.next().map(|c| c.to_ascii_uppercase()).into_iter().chain(chars).collect();
    format!("DiverSim{cap}")
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub model: String,
    pub layout: String,
    pub accuracy: f64,
    pub balanced_accuracy: f64,
    pub recall_not_swimming: f64,
    pub train_seconds: f64,
    /// Median inference time per window, batch 1, serving path.
    pub inference_ms_median: f64,
    pub test_windows: usize,
    /// The paper's Table 1 accuracy for this cell, for comparison.
    pub paper_accuracy: Option<f64>,
    /// A network's epochs: how many ran and which were kept (absent for TSF and MiniRocket).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<EpochsRun>,
}

/// Paper Table 1 (accuracy %), N = 50.
fn paper(model: &str, layout: FeatureLayout) -> Option<f64> {
    let row = match model {
        "tsf" => [90.13, 71.63, 90.83],
        "cnn" => [89.32, 76.71, 89.84],
        "cnn_cw" => [91.30, 85.99, 90.37],
        "cnn_lstm_dn" => [82.60, 52.95, 82.95],
        "cnn_lstm_lw" => [89.20, 79.92, 85.93],
        "transformer" => [90.83, 65.38, 84.18],
        _ => return None,
    };
    Some(match layout {
        FeatureLayout::Trans => row[0],
        FeatureLayout::Rot => row[1],
        FeatureLayout::Both => row[2],
        // Beyond the paper: no published figure.
        FeatureLayout::Cues | FeatureLayout::Limbs | FeatureLayout::LimbsSpan => return None,
    })
}

pub fn run(args: BenchArgs) -> Result<()> {
    if let Some(dir) = &args.uea {
        let json = diverwatch_models::uea::compare_problem(dir, &args.problem)?;
        println!("{json}");
        return Ok(());
    }
    if args.data.is_empty() {
        bail!("--data is required (or --uea)");
    }
    let models: Vec<String> = if args.models.is_empty() { zoo::MODELS.iter().map(|s| s.to_string()).collect() } else { args.models.clone() };
    for m in &models {
        zoo::check_name(m)?;
    }
    let backend = args.backend.backend()?;
    // The schedule is checked before any data is read; each row applies it after its defaults.
    args.schedule.apply(&mut TrainOptions::default())?;
    let layouts: Vec<FeatureLayout> = if args.layouts.is_empty() {
        vec![FeatureLayout::Trans, FeatureLayout::Rot, FeatureLayout::Both]
    } else {
        args.layouts.iter().map(|l| l.parse().map_err(|e: String| anyhow::anyhow!("--layouts: {e}"))).collect::<Result<_>>()?
    };
    if let Some(dir) = &args.export_ts {
        std::fs::create_dir_all(dir).with_context(|| format!("--export-ts {}", dir.display()))?;
        for &layout in &layouts {
            let prepared = prepare(&args.data, layout, 0.15, 0.15, args.seed)?;
            let problem = export_problem(layout);
            for (part, set) in [("TRAIN", &prepared.train), ("TEST", &prepared.test)] {
                let path = dir.join(format!("{problem}_{part}.ts"));
                diverwatch_models::uea::write_ts(&path, &problem, &diverwatch_models::uea::MultiSet::from_window_set(set))?;
                println!("{}: {} windows of {} x {} (SYNTHETIC)", path.display(), set.len(), set.n, set.channels);
            }
        }
        return Ok(());
    }
    let machine = format!("{} cores, {}", std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1), std::env::consts::ARCH);
    let mut rows = Vec::new();
    println!(
        "{:<12} {:<6} {:>8} {:>8} {:>8} {:>8} {:>9} {:>10}   (SYNTHETIC data, test divers unseen in training)",
        "model", "layout", "acc %", "bal %", "rec0 %", "paper %", "train s", "infer ms"
    );
    for &layout in &layouts {
        let mut prepared = prepare(&args.data, layout, 0.15, 0.15, args.seed)?;
        if args.quick {
            // Every 4th training window: a quick run, still split by diver.
            let size = prepared.train.n * prepared.train.channels;
            let mut small = diverwatch_models::WindowSet::new(prepared.train.n, prepared.train.channels);
            for i in (0..prepared.train.len()).step_by(4) {
                small.push(&prepared.train.data[i * size..(i + 1) * size], prepared.train.labels[i]);
            }
            prepared.train = small;
        }
        if prepared.test.is_empty() {
            bail!("no test divers: the datasets need at least three divers");
        }
        for name in &models {
            let mut opts = TrainOptions { seed: args.seed, class_weights: prepared.train.class_weights(), backend, ..TrainOptions::default() };
            if args.quick {
                opts.epochs = 5;
                opts.pretrain_epochs = 3;
                opts.patience = 3;
                opts.trees = 50;
                opts.minirocket_features = 2000;
            }
            args.schedule.apply(&mut opts)?;
            let started = Instant::now();
            let mut history = Vec::new();
            // One line per epoch on stderr: a full schedule runs for hours.
            let layout_name = layout.name();
            let mut on_epoch = |r: EpochReport| {
                if r.pretraining {
                    eprintln!(
                        "{name} {layout_name}: pre-training epoch {}/{}, loss {:.4}, validation masked MSE {:.4} ({:.1} s)",
                        r.epoch, r.epochs, r.train_loss, r.validation_loss, r.train_seconds
                    );
                } else {
                    eprintln!(
                        "{name} {layout_name}: epoch {}/{}, loss {:.4}, validation balanced accuracy {:.4} ({:.1} s)",
                        r.epoch, r.epochs, r.train_loss, r.validation_balanced_accuracy, r.train_seconds
                    );
                }
                history.push(r);
            };
            let trained = zoo::train(name, &prepared.train, &prepared.validation, &opts, &mut on_epoch)?;
            let train_seconds = started.elapsed().as_secs_f64();
            // Evaluate through the serving path: save, load back (ONNX Runtime for networks).
            let dir = tempfile::tempdir().context("cannot create a scratch directory")?;
            trained.save(dir.path())?;
            drop(trained);
            let mut served = zoo::load_files(name, dir.path(), prepared.test.n, prepared.test.channels)?;
            let predicted = predict_all(served.as_mut(), &prepared.test)?;
            let m = Metrics::compute(&prepared.test.labels, &predicted);
            let timings: Vec<f64> = (0..prepared.test.len().min(300))
                .map(|i| {
                    let t = Instant::now();
                    let _ = served.predict_proba(prepared.test.window(i));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let row = Row {
                model: name.clone(),
                layout: layout.name().into(),
                accuracy: m.accuracy * 100.0,
                balanced_accuracy: m.balanced_accuracy * 100.0,
                recall_not_swimming: m.recall_not_swimming * 100.0,
                train_seconds,
                inference_ms_median: crate::shared::median(&timings).unwrap_or(f64::NAN),
                test_windows: m.n,
                paper_accuracy: paper(name, layout),
                epochs: EpochsRun::from_history(&history),
            };
            println!(
                "{:<12} {:<6} {:>8.2} {:>8.2} {:>8.2} {:>8} {:>9.1} {:>10.3}",
                row.model,
                row.layout,
                row.accuracy,
                row.balanced_accuracy,
                row.recall_not_swimming,
                row.paper_accuracy.map_or("-".into(), |p| format!("{p:.2}")),
                row.train_seconds,
                row.inference_ms_median
            );
            rows.push(row);
        }
        println!(
            "  ({} layout: {} train / {} validation / {} test windows)",
            layout.name(),
            prepared.train.len(),
            prepared.validation.len(),
            prepared.test.len()
        );
    }
    println!("machine: {machine}; inference: batch 1, one window, median of up to 300");
    if let Some(path) = &args.json {
        let doc = serde_json::json!({
            "synthetic": true, "quick": args.quick, "seed": args.seed, "machine": machine, "datasets": args.data,
            "epochs": args.schedule.epochs, "pretrain_epochs": args.schedule.pretrain_epochs, "patience": args.schedule.patience,
            "learning_rate": args.schedule.learning_rate.unwrap_or(TrainOptions::default().learning_rate), "rows": rows,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)?).with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
