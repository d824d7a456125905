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
    /// Given twice (`--graph height-one --graph exported`), both chains run side by side, pose by
    /// pose, so that the machine's load falls on both alike.
    #[arg(long, value_enum, default_values_t = [GraphForm::HeightOne])]
    pub graph: Vec<GraphForm>,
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

/// One chain's figures: the graph form its classifier ran.
#[derive(Debug, Clone, Serialize)]
pub struct ChainRun {
    pub graph: GraphForm,
    pub stages: Vec<StageCost>,
}

impl ChainRun {
    fn total_median_ms(&self) -> f64 {
        self.stages.last().map_or(f64::NAN, |s| s.median_ms)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ChainBenchReport {
    pub synthetic: bool,
    pub model: String,
    pub frames_and_divers: usize,
    pub goal_total_median_ms: f64,
    /// One per `--graph`, measured side by side.
    pub runs: Vec<ChainRun>,
}

/// Per-frame stage times of one chain.
#[derive(Default)]
struct Times {
    features: Vec<f64>,
    classify: Vec<f64>,
    monitor: Vec<f64>,
    total: Vec<f64>,
}

impl Times {
    fn record(&mut self, step: &Step<'_>) {
        let spent = step.spent;
        self.features.push(ms(spent.features));
        // Frames before the first window (warm-up) have no classification: count only the
        // frames that produced one, so the classifier's median is its real cost.
        if step.outputs.iter().any(|o| matches!(o, Output::Imu(..))) {
            self.classify.push(ms(spent.classify));
            self.total.push(ms(spent.features + spent.classify + spent.monitor));
        }
        self.monitor.push(ms(spent.monitor));
    }

    fn into_stages(self) -> Vec<StageCost> {
        vec![
            cost("features (time base + pseudo-IMU window)", self.features),
            cost("classify", self.classify),
            cost("monitor (consistency check + state)", self.monitor),
            cost("total, frames with a window", self.total),
        ]
    }
}

fn form_name(g: GraphForm) -> String {
    g.to_possible_value().map_or_else(String::new, |v| v.get_name().to_string())
}

fn cost(stage: &str, mut v: Vec<f64>) -> StageCost {
    v.sort_by(f64::total_cmp);
    StageCost { stage: stage.to_string(), median_ms: percentile(&v, 0.5).unwrap_or(f64::NAN), p99_ms: percentile(&v, 0.99).unwrap_or(f64::NAN) }
}

pub fn run(a: ChainBenchArgs) -> Result<()> {
    let mut forms = a.graph.clone();
    forms.dedup();
    let mut model_name = String::new();
    let mut drivers = Vec::new();
    for &form in &forms {
        let model = load_model_with(&a.model, form.into()).with_context(|| format!("--model {}", a.model.display()))?;
        model_name.clone_from(&model.card.model);
        let chain = Chain::new(model, MonitorConfig::default())?.with_clock(WallClock::boxed());
        drivers.push((Driver::new(chain, Pacing::as_fast_as_possible()), Times::default()));
    }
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
    for pose in &poses {
        for (driver, times) in &mut drivers {
            driver.feed(pose, &mut |_| {}, &mut |step: Step<'_>| -> Result<()> {
                times.record(&step);
                Ok(())
            })?;
        }
    }
    let report = ChainBenchReport {
        synthetic: true,
        model: model_name,
        frames_and_divers: poses.len(),
        goal_total_median_ms: 0.2,
        runs: forms.iter().zip(drivers).map(|(&graph, (_, times))| ChainRun { graph, stages: times.into_stages() }).collect(),
    };
    let names: Vec<String> = forms.iter().map(|&g| form_name(g)).collect();
    println!(
        "SYNTHETIC DATA: {} poses (frames x divers) of a simulated dive, one thread, model {}, graph {}",
        report.frames_and_divers,
        report.model,
        names.join(" and ")
    );
    for (run, name) in report.runs.iter().zip(&names) {
        if report.runs.len() > 1 {
            println!("{name} graph (side by side, pose by pose)");
        }
        println!("{:<44} {:>12} {:>12}", "stage, per frame and diver", "median ms", "p99 ms");
        for s in &run.stages {
            println!("{:<44} {:>12.4} {:>12.4}", s.stage, s.median_ms, s.p99_ms);
        }
        let total = run.total_median_ms();
        println!("goal: total median <= {} ms: {}", report.goal_total_median_ms, if total <= report.goal_total_median_ms { "met" } else { "NOT MET" });
    }
    if let [first, second] = &report.runs[..] {
        println!("total median, {} / {}: {:.3}", names[0], names[1], first.total_median_ms() / second.total_median_ms());
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}
