//! `diverwatch bench-chain`: what one frame of one diver costs in the downstream stages
//! (features -> classify -> monitor), measured through the stage objects the services run
//! (`diverwatch_pipeline::Chain` fed by its driver, timing each stage with the wall clock), on
//! one thread (ONNX Runtime with one intra-op thread), over a simulated dive (synthetic).
//! Medians and p99 per stage and in total, per frame and diver.

use crate::shared::{DEFAULT_MODEL, WallClock, ms, percentile};
use crate::simulate::{dive_config, write_dive};
use crate::zoo::load_model_with;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_nn::OnnxGraph;
use diverwatch_pipeline::{Chain, Driver, Input, Output, Pacing, Step};
use diverwatch_proto::{KeyExpr, Topic};
use diverwatch_recording::RecordingReader;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct ChainBenchArgs {
    /// Classifier to run.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Length of the simulated dive, seconds (2 divers, 10 frames/s).
    #[arg(long, default_value_t = 120.0)]
    pub duration: f64,
    /// Seed of the simulated dive.
    #[arg(long, default_value_t = 11)]
    pub seed: u64,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The network's graph as ONNX Runtime gets it: `height-one` (what the chain runs: 1D
    /// layers restated as 2D for ONNX Runtime's CPU kernels) or `exported` (the file as written).
    #[arg(long, value_enum, default_value_t = GraphForm::HeightOne)]
    pub graph: GraphForm,
}

/// `--graph` of `bench-chain`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum GraphForm {
    HeightOne,
    Exported,
}

impl From<GraphForm> for OnnxGraph {
    fn from(g: GraphForm) -> Self {
        match g {
            GraphForm::HeightOne => OnnxGraph::HeightOne,
            GraphForm::Exported => OnnxGraph::Exported,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct StageCost {
    pub stage: String,
    pub median_ms: f64,
    pub p99_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChainBenchReport {
    pub synthetic: bool,
    pub model: String,
    pub graph: GraphForm,
    pub frames_and_divers: usize,
    pub stages: Vec<StageCost>,
    pub goal_total_median_ms: f64,
}

fn cost(stage: &str, mut v: Vec<f64>) -> StageCost {
    v.sort_by(f64::total_cmp);
    StageCost { stage: stage.to_string(), median_ms: percentile(&v, 0.5).unwrap_or(f64::NAN), p99_ms: percentile(&v, 0.99).unwrap_or(f64::NAN) }
}

pub fn run(a: ChainBenchArgs) -> Result<()> {
    let model = load_model_with(&a.model, a.graph.into()).with_context(|| format!("--model {}", a.model.display()))?;
    let model_name = model.card.model.clone();
    let dir = tempfile::tempdir().context("cannot create a temporary directory")?;
    let dive = dir.path().join("dive.mcap");
    write_dive(dive_config(a.seed, 2, a.duration, "dive")?, "sim-auv", &dive)?;
    let reader = RecordingReader::open(&dive)?;
    // Decoded beforehand: only the stages are timed.
    let mut poses: Vec<Input> = Vec::new();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        if let Topic::Pose3d { .. } = key.topic {
            poses.push(Input::Pose3d(key, reader.decode(&m)?));
        }
    }
    let chain = Chain::new(model, MonitorConfig::default())?.with_clock(WallClock::boxed());
    let mut driver = Driver::new(chain, Pacing::as_fast_as_possible());
    let (mut t_features, mut t_classify, mut t_monitor, mut t_total) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for pose in &poses {
        driver.feed(pose, &mut |_| {}, &mut |step: Step<'_>| -> Result<()> {
            let spent = step.spent;
            t_features.push(ms(spent.features));
            // Frames before the first window (warm-up) have no classification: count only the
            // frames that produced one, so the classifier's median is its real cost.
            if step.outputs.iter().any(|o| matches!(o, Output::Imu(..))) {
                t_classify.push(ms(spent.classify));
                t_total.push(ms(spent.features + spent.classify + spent.monitor));
            }
            t_monitor.push(ms(spent.monitor));
            Ok(())
        })?;
    }
    let report = ChainBenchReport {
        synthetic: true,
        model: model_name,
        graph: a.graph,
        frames_and_divers: poses.len(),
        stages: vec![
            cost("features (time base + pseudo-IMU window)", t_features),
            cost("classify", t_classify),
            cost("monitor (consistency check + state)", t_monitor),
            cost("total, frames with a window", t_total),
        ],
        goal_total_median_ms: 0.2,
    };
    println!(
        "SYNTHETIC DATA: {} poses (frames x divers) of a simulated dive, one thread, model {} ({} graph)",
        report.frames_and_divers,
        report.model,
        a.graph.to_possible_value().map_or_else(String::new, |v| v.get_name().to_string())
    );
    println!("{:<44} {:>12} {:>12}", "stage, per frame and diver", "median ms", "p99 ms");
    for s in &report.stages {
        println!("{:<44} {:>12.4} {:>12.4}", s.stage, s.median_ms, s.p99_ms);
    }
    let total = report.stages.last().map_or(f64::NAN, |s| s.median_ms);
    println!("goal: total median <= {} ms: {}", report.goal_total_median_ms, if total <= report.goal_total_median_ms { "met" } else { "NOT MET" });
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}
