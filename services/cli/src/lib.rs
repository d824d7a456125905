//! The `diverwatch` command line: one binary, one subcommand per job. Each subcommand is a
//! thin shell over the pure core (`diverwatch-core`), the simulator (`diverwatch-sim`) and the
//! recording format (`diverwatch-recording`).

pub mod bench;
pub mod chain;
pub mod dataset;
pub mod demo;
pub mod features;
pub mod inspect;
pub mod plot;
pub mod score;
pub mod services;
pub mod simulate;
pub mod train;
pub mod zoo;

use clap::{Parser, Subcommand};

/// Watches scuba divers from an underwater robot's camera and alerts the dive supervisor when a
/// diver who was swimming stops moving.
#[derive(Debug, Parser)]
#[command(name = "diverwatch", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate a dive (synthetic): divers filmed by the AUV camera, written to an MCAP file
    /// with 3D ground truth, noisy 2D and 3D observations, the calibration and per-frame labels.
    Simulate(simulate::SimulateArgs),
    /// Compute labelled pseudo-IMU windows (translational, rotational or both) from MCAP
    /// recordings into a dataset file for training, plus an optional CSV dump for plotting.
    Features(features::FeaturesArgs),
    /// Simulate many dives (synthetic) and collect their labelled windows into one dataset.
    Dataset(dataset::DatasetArgs),
    /// Train one classifier (tsf, cnn, cnn_cw, cnn_lstm_dn, cnn_lstm_lw, transformer,
    /// minirocket) on one layout, split by diver, and save it with its model card.
    Train(train::TrainArgs),
    /// Score a saved model on a dataset through its serving path (accuracy, balanced
    /// accuracy, recall of each class).
    Score(score::ScoreArgs),
    /// Benchmark every classifier on every layout (the paper's Table 1 protocol), or compare
    /// with aeon on the real UEA BasicMotions data (--uea).
    Bench(bench::BenchArgs),
    /// Draw one diver's joint accelerations and ground-truth label over time as a PNG.
    Plot(plot::PlotArgs),
    /// List the channels, schemas, message counts and metadata of an MCAP file.
    Inspect(inspect::InspectArgs),
    /// Run a simulated dive in which a diver stops: simulate, record, compute the pseudo-IMU
    /// and print the features' summary and the ground-truth timeline.
    Demo(demo::DemoArgs),
    /// Service: a Zenoh router inside this binary (the topside's role), until Ctrl-C / SIGTERM.
    Router(services::RouterArgs),
    /// Service: replay a recording's poses, labels and camera frames onto Zenoh, then exit.
    Source(services::SourceArgs),
    /// Service (the features stage): 3D poses from Zenoh -> pseudo-IMU windows on `.../imu`.
    Imu(services::ImuArgs),
    /// Service: pseudo-IMU windows -> the classifier -> predictions on `.../prediction`.
    Classify(services::ClassifyArgs),
    /// Service: predictions and sightings -> diver state, alerts and the robot's LED.
    Monitor(services::MonitorArgs),
    /// Service: record every `diverwatch/**` message into an MCAP file until Ctrl-C / SIGTERM.
    Recorder(services::RecorderArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Features(a) => features::run(a),
        Command::Dataset(a) => dataset::run(a),
        Command::Train(a) => train::run(a),
        Command::Score(a) => score::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Router(a) => services::router(a),
        Command::Source(a) => services::source(a),
        Command::Imu(a) => services::imu(a),
        Command::Classify(a) => services::classify(a),
        Command::Monitor(a) => services::monitor(a),
        Command::Recorder(a) => services::recorder(a),
    }
}
