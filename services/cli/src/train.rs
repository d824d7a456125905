//! `diverwatch train`: one classifier on one layout, split by diver, normalised with the
//! training set's statistics, saved with its model card.

use crate::arg_groups::{BackendArgs, ScheduleArgs};
use crate::zoo;
use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::norm::NormStats;
use diverwatch_models::card::{FORMAT_VERSION, TrainingData};
use diverwatch_models::split::{self, Part};
use diverwatch_models::{CLASS_NAMES, Classifier, EpochReport, Metrics, ModelCard, TrainOptions, WindowSet};
use diverwatch_proto::{DatasetInfo, DatasetWindow};
use diverwatch_recording::read_dataset;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Classifier: tsf, cnn, cnn_cw, cnn_lstm_dn, cnn_lstm_lw, transformer, minirocket.
    #[arg(long)]
    pub model: String,
    /// Channels to train on: trans, rot, both, cues, limbs or limbs_span (the dataset must hold them; `cues`, `limbs` and `limbs_span` hold trans, rot and both, `limbs_span` holds `limbs`).
    #[arg(long, default_value = "trans")]
    pub layout: String,
    /// Dataset files from `diverwatch features` or `diverwatch dataset`.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output model directory (card.json plus the model's files).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the split and of the training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the split by diver alone (default: --seed): trainings of several --seed values
    /// given one --split-seed are validated, early-stopped and calibrated on the same divers.
    #[arg(long)]
    pub split_seed: Option<u64>,
    /// Fraction of the divers held out for validation (early stopping).
    #[arg(long, default_value_t = 0.2)]
    pub validation: f64,
    #[command(flatten)]
    pub schedule: ScheduleArgs,
    /// Trees of the time series forest.
    #[arg(long)]
    pub trees: Option<usize>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// A dataset split by diver and normalised.
pub struct Prepared {
    pub info: DatasetInfo,
    pub layout: FeatureLayout,
    pub norm: NormStats,
    pub train: WindowSet,
    pub validation: WindowSet,
    pub test: WindowSet,
    pub datasets: Vec<String>,
    /// The datasets' pose sources, each once, in the order first met.
    pub pose_sources: Vec<diverwatch_proto::PoseSource>,
    /// The lifters of the lifted datasets, each once, in the order first met.
    pub lifters: Vec<diverwatch_proto::LifterIdentity>,
    pub divers: BTreeMap<Part, usize>,
}

/// Channels of `to` inside a window of `from`, or an error when `from` lacks them.
fn channel_range(from: FeatureLayout, to: FeatureLayout) -> Result<std::ops::Range<usize>> {
    match to.range_in(from) {
        Some(r) => Ok(r),
        None => {
            let holders: Vec<&str> = FeatureLayout::ALL.into_iter().filter(|l| to.range_in(*l).is_some()).map(FeatureLayout::name).collect();
            bail!(
                "the dataset holds {} windows, which do not contain the {} channels: recompute it with --layout {}",
                from.name(),
                to.name(),
                holders.join(" or ")
            )
        }
    }
}

/// Reads datasets, splits them by diver (validation and test fractions of the divers), keeps
/// the channels of `layout`, fits normalisation on the training part and applies it to all.
pub fn prepare(paths: &[PathBuf], layout: FeatureLayout, validation: f64, test: f64, seed: u64) -> Result<Prepared> {
    let mut info: Option<DatasetInfo> = None;
    let mut windows: Vec<DatasetWindow> = Vec::new();
    let mut pose_sources = Vec::new();
    let mut lifters = Vec::new();
    for p in paths {
        let (i, w) = read_dataset(p)?;
        if let Some(first) = &info
            && (first.layout, first.n, first.dt) != (i.layout, i.n, i.dt)
        {
            bail!(
                "{}: layout {} N {} dt {} differs from the first dataset's {} N {} dt {}",
                p.display(),
                i.layout.name(),
                i.n,
                i.dt,
                first.layout.name(),
                first.n,
                first.dt
            );
        }
        if !pose_sources.contains(&i.source) {
            pose_sources.push(i.source);
        }
        if let Some(l) = &i.lifter
            && !lifters.contains(l)
        {
            lifters.push(l.clone());
        }
        info.get_or_insert(i);
        windows.extend(w);
    }
    let Some(info) = info else { bail!("no dataset given") };
    if windows.is_empty() {
        bail!("the datasets hold no windows");
    }
    let range = channel_range(info.layout, layout)?;
    let divers: Vec<&str> = windows.iter().map(|w| w.diver.as_str()).collect();
    let parts = split::by_diver(&divers, validation, test, seed);
    let width = info.layout.channels();
    let select = |w: &DatasetWindow| -> Vec<f32> { w.data.chunks_exact(width).flat_map(|row| row[range.clone()].iter().copied()).collect() };
    let channels = layout.channels();
    let (mut train, mut val, mut tst) = (WindowSet::new(info.n, channels), WindowSet::new(info.n, channels), WindowSet::new(info.n, channels));
    for w in &windows {
        let set = match parts.get(&w.diver) {
            Some(Part::Validation) => &mut val,
            Some(Part::Test) => &mut tst,
            _ => &mut train,
        };
        set.push(&select(w), w.label);
    }
    if train.is_empty() || val.is_empty() {
        bail!("the split left {} training and {} validation windows: more divers are needed", train.len(), val.len());
    }
    let size = info.n * channels;
    let norm = NormStats::fit(train.data.chunks_exact(size), channels)?;
    for set in [&mut train, &mut val, &mut tst] {
        for w in set.data.chunks_exact_mut(size) {
            norm.apply(w)?;
        }
    }
    let mut counts = BTreeMap::new();
    for p in parts.values() {
        *counts.entry(*p).or_insert(0) += 1;
    }
    Ok(Prepared {
        info,
        layout,
        norm,
        train,
        validation: val,
        test: tst,
        datasets: paths.iter().map(|p| p.display().to_string()).collect(),
        pose_sources,
        lifters,
        divers: counts,
    })
}

/// Predicted labels of every window of a set.
pub fn predict_all(model: &mut dyn Classifier, set: &WindowSet) -> Result<Vec<u8>> {
    (0..set.len())
        .map(|i| {
            let p = model.predict_proba(set.window(i))?;
            Ok(diverwatch_models::label_of(&p))
        })
        .collect()
}

/// How far a network's training went: epochs run (early stopping may end either phase before
/// its cap) and the epoch kept, as 1-based numbers; pre-training's for the transformer only.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpochsRun {
    pub pretrain_run: usize,
    /// The pre-training epoch with the lowest validation masked-value MSE (fine-tuning starts
    /// from it); 0 without pre-training.
    pub pretrain_kept: usize,
    pub train_run: usize,
    /// The training epoch with the highest validation balanced accuracy (the first of equals),
    /// whose weights the model holds.
    pub train_kept: usize,
}

impl EpochsRun {
    /// From a training's epoch reports, in order; None when there were none (no network). The
    /// epoch kept is the trainer's own choice (its last report marked `kept` in each phase).
    pub fn from_history(history: &[EpochReport]) -> Option<Self> {
        if history.is_empty() {
            return None;
        }
        let phase = |pretraining: bool| {
            let reports: Vec<&EpochReport> = history.iter().filter(|r| r.pretraining == pretraining).collect();
            (reports.len(), reports.iter().rposition(|r| r.kept).map_or(0, |i| i + 1))
        };
        let ((pretrain_run, pretrain_kept), (train_run, train_kept)) = (phase(true), phase(false));
        Some(EpochsRun { pretrain_run, pretrain_kept, train_run, train_kept })
    }
}

/// A progress bar for epochs.
pub fn epoch_bar(name: &str) -> (ProgressBar, impl FnMut(EpochReport)) {
    let bar = ProgressBar::new(0)
        .with_style(ProgressStyle::with_template("{prefix} {msg} [{bar:25}] epoch {pos}/{len}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar.set_prefix(name.to_string());
    let b = bar.clone();
    let on_epoch = move |r: EpochReport| {
        b.set_length(r.epochs as u64);
        b.set_position(r.epoch as u64);
        b.set_message(if r.pretraining {
            format!("pre-training loss {:.4} val masked MSE {:.4}", r.train_loss, r.validation_loss)
        } else {
            format!("training loss {:.4} val bal.acc {:.3}", r.train_loss, r.validation_balanced_accuracy)
        });
    };
    (bar, on_epoch)
}

/// The card of a model trained on `prepared`.
pub fn card(name: &str, prepared: &Prepared, opts: &TrainOptions, metrics: BTreeMap<String, f64>, split: &str) -> ModelCard {
    let mut hyper = BTreeMap::new();
    hyper.insert("epochs".into(), serde_json::json!(opts.epochs));
    hyper.insert("batch_size".into(), serde_json::json!(opts.batch_size));
    hyper.insert("learning_rate".into(), serde_json::json!(opts.learning_rate));
    hyper.insert("weight_decay".into(), serde_json::json!(opts.weight_decay));
    hyper.insert("class_weights".into(), serde_json::json!(opts.class_weights));
    match name {
        "tsf" => {
            hyper.insert("trees".into(), serde_json::json!(opts.trees));
        }
        "minirocket" => {
            hyper.insert("features".into(), serde_json::json!(opts.minirocket_features));
        }
        "transformer" => {
            hyper.insert("pretrain_epochs".into(), serde_json::json!(opts.pretrain_epochs));
        }
        _ => {}
    }
    if diverwatch_nn::ARCHITECTURES.contains(&name) {
        hyper.insert("patience".into(), serde_json::json!(opts.patience));
        hyper.insert("backend".into(), serde_json::json!(opts.backend.to_string()));
    }
    ModelCard {
        format_version: FORMAT_VERSION,
        model: name.to_string(),
        layout: prepared.layout,
        channels: diverwatch_core::imu::channel_names(prepared.layout),
        dt: prepared.info.dt,
        n: prepared.info.n,
        normalization: prepared.norm.clone(),
        class_names: CLASS_NAMES.iter().map(|s| s.to_string()).collect(),
        training: TrainingData {
            synthetic: prepared.info.synthetic,
            datasets: prepared.datasets.clone(),
            split: split.to_string(),
            train_windows: prepared.train.len(),
            validation_windows: prepared.validation.len(),
            seed: opts.seed,
            split_seed: None,
            pose_sources: prepared.pose_sources.clone(),
            lifters: prepared.lifters.clone(),
        },
        metrics,
        hyperparameters: hyper,
        calibration: None,
    }
}

pub fn metrics_map(prefix: &str, m: &Metrics) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    out.insert(format!("{prefix}_accuracy"), m.accuracy);
    out.insert(format!("{prefix}_balanced_accuracy"), m.balanced_accuracy);
    out.insert(format!("{prefix}_recall_not_swimming"), m.recall_not_swimming);
    out.insert(format!("{prefix}_recall_swimming"), m.recall_swimming);
    out.insert(format!("{prefix}_windows"), m.n as f64);
    out
}

pub fn run(args: TrainArgs) -> Result<()> {
    zoo::check_name(&args.model)?;
    let backend = args.backend.backend()?;
    let layout: FeatureLayout = args.layout.parse().map_err(|e: String| anyhow::anyhow!("--layout: {e}"))?;
    let split_seed = args.split_seed.unwrap_or(args.seed);
    let mut opts = TrainOptions { seed: args.seed, backend, ..TrainOptions::default() };
    args.schedule.apply(&mut opts)?;
    let prepared = prepare(&args.data, layout, args.validation, 0.0, split_seed)?;
    opts.class_weights = prepared.train.class_weights();
    if let Some(t) = args.trees {
        opts.trees = t;
    }
    println!(
        "training {} on {} windows ({} divers), validating on {} windows ({} divers){}",
        args.model,
        prepared.train.len(),
        prepared.divers.get(&Part::Train).unwrap_or(&0),
        prepared.validation.len(),
        prepared.divers.get(&Part::Validation).unwrap_or(&0),
        if prepared.info.synthetic { ", SYNTHETIC data" } else { "" }
    );
    let (bar, mut on_epoch) = epoch_bar(&args.model);
    let started = std::time::Instant::now();
    let mut history = Vec::new();
    let mut model = zoo::train(&args.model, &prepared.train, &prepared.validation, &opts, &mut |r| {
        history.push(r);
        on_epoch(r);
    })?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let val = Metrics::compute(&prepared.validation.labels, &predict_all(model.as_mut(), &prepared.validation)?);
    let mut metrics = metrics_map("validation", &val);
    metrics.insert("training_seconds".into(), seconds);
    let split = format!("by diver: {:.0} % of divers for validation, seed {split_seed}", args.validation * 100.0);
    let mut card = card(&args.model, &prepared, &opts, metrics, &split);
    card.training.split_seed = (split_seed != args.seed).then_some(split_seed);
    if let Some(run) = EpochsRun::from_history(&history) {
        card.hyperparameters.insert("epochs_run".into(), serde_json::to_value(run)?);
    }
    save(&args.out, model.as_ref(), &card)?;
    println!(
        "validation: accuracy {:.2} %, balanced accuracy {:.2} %, not-swimming recall {:.2} % ({:.1} s training)\nwrote {}",
        val.accuracy * 100.0,
        val.balanced_accuracy * 100.0,
        val.recall_not_swimming * 100.0,
        seconds,
        args.out.display()
    );
    Ok(())
}

/// Writes a model directory.
pub fn save(dir: &Path, model: &dyn Classifier, card: &ModelCard) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    model.save(dir)?;
    card.save(dir)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(pretraining: bool, kept: bool) -> EpochReport {
        EpochReport {
            epoch: 0,
            epochs: 0,
            train_loss: 0.0,
            validation_balanced_accuracy: f64::NAN,
            validation_loss: f64::NAN,
            pretraining,
            kept,
            train_seconds: 0.0,
        }
    }

    #[test]
    fn epochs_run_counts_both_phases_and_names_the_epochs_the_trainer_kept() {
        assert_eq!(EpochsRun::from_history(&[]), None);
        let history = [
            report(true, true),
            report(true, true),
            report(true, true),
            report(true, false),
            report(false, true),
            report(false, true),
            report(false, false),
            report(false, false),
        ];
        assert_eq!(EpochsRun::from_history(&history), Some(EpochsRun { pretrain_run: 4, pretrain_kept: 3, train_run: 4, train_kept: 2 }));
        let plain = [report(false, true), report(false, false)];
        assert_eq!(EpochsRun::from_history(&plain), Some(EpochsRun { pretrain_run: 0, pretrain_kept: 0, train_run: 2, train_kept: 1 }));
    }
}
