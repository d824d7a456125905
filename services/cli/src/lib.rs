//! The `diverwatch` command line: one binary, one subcommand per job. Each subcommand is a
//! thin shell over the pure core (`diverwatch-core`), the simulator (`diverwatch-sim`) and the
//! recording format (`diverwatch-recording`).

pub mod alerts;
pub mod analyse;
pub mod arg_groups;
pub mod bench;
pub mod calibrate;
pub mod chain_bench;
pub mod config;
pub mod dataset;
pub mod demo;
pub mod eval;
pub mod features;
pub mod fuzz;
pub mod inspect;
pub mod lift;
pub mod lifted_recording;
pub mod logs;
pub mod plot;
pub mod pose;
pub mod pose_bench;
pub mod recorded_windows;
pub mod recorder;
pub mod recover;
pub mod replay;
pub mod scale;
pub mod score;
pub mod service_node;
pub mod services;
pub mod shared;
pub mod simulate;
pub mod stage_service;
pub mod topside;
pub mod topside_bench;
pub mod train;
pub mod train_bench;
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
    Simulate(simulate::SimulateCommand),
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
    /// Fit a trained classifier's probability calibration (temperature scaling) on the
    /// validation divers of its training split; writes it into the card with a reliability
    /// diagram (reliability.png) beside it.
    Calibrate(calibrate::CalibrateArgs),
    /// Benchmark every classifier on every layout (the paper's Table 1 protocol), or compare
    /// with aeon on the real UEA BasicMotions data (--uea).
    Bench(bench::BenchArgs),
    /// Benchmark training: seconds per epoch of each network (the classifiers, the 128- and
    /// 1024-channel lifter) on each training backend, on synthetic windows of training's shapes.
    BenchTrain(train_bench::BenchTrainArgs),
    /// Draw one diver's joint accelerations and ground-truth label over time as a PNG.
    Plot(plot::PlotArgs),
    /// List the channels, schemas, message counts and metadata of an MCAP file.
    Inspect(inspect::InspectArgs),
    /// Run a simulated dive (synthetic) in which a diver stops through the whole chain as
    /// services over in-process Zenoh, recorded to MCAP; prints the states and the alert with
    /// the seconds since the stop.
    Demo(demo::DemoArgs),
    /// Benchmark one frame of one diver through features, classify and monitor (the stage
    /// code the services run), one thread: medians and p99.
    BenchChain(chain_bench::ChainBenchArgs),
    /// The safety figures: held-out simulated dives (synthetic) replayed through the chain;
    /// time from stop to alert, missed stops, false alarms per diver-hour, time to LOST.
    Eval(eval::EvalArgs),
    /// Replay a recording through the downstream stages (features, classify, monitor) as fast
    /// as possible or at --speed; the outputs are the same, message for message, every run.
    Replay(replay::ReplayArgs),
    /// The topside's alert database: `alerts history | acks | deliveries --db FILE` (alert
    /// history, acknowledgements, webhook delivery status); `alerts check WEBHOOKS.toml`.
    Alerts(alerts::AlertsArgs),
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
    /// Service: record every `diverwatch/**` message into MCAP until Ctrl-C / SIGTERM: synced
    /// every --flush-ms (a kill -9 loses at most that), rotated with --dir by --rotate-mb and
    /// --rotate-s, with Foxglove display channels (skeletons, keypoints, images).
    Recorder(recorder::RecorderArgs),
    /// Rebuild an MCAP file that a crash left without its summary (up to its last complete
    /// record) into a valid, indexed file.
    Recover(recover::RecoverArgs),
    /// Feed every decoder of outside bytes (each message type into the stages and the topside,
    /// MCAP reading and recovery, calibrations, configuration, tokens, webhooks, keys) mutated
    /// well-formed inputs; an input that panics is saved and fails the run.
    Fuzz(fuzz::FuzzArgs),
    /// Recordings from afar: `logs list`, `logs get NAME [--start-s --end-s --channels]` over
    /// the topside's HTTP API (bearer token) or over Zenoh; `logs serve --dir` answers over Zenoh.
    Logs(logs::LogsArgs),
    /// The 2D-to-3D lifter: `lift --model DIR` is the service (`.../pose2d` -> `.../pose3d`,
    /// source lifted); `lift train | eval | run | bench` train, score, apply and time lifters.
    Lift(lift::LiftArgs),
    /// Service: camera frames (image directory, video file, MCAP images) -> 2D pose network
    /// (MoveNet multipose, or a YOLOv8/YOLO11-pose export) -> diver tracks on `.../pose2d`,
    /// or into an MCAP file with --out.
    Pose(pose::PoseArgs),
    /// Benchmark the pose front end: our letterbox and decoding against ONNX Runtime's raw
    /// inference time on the same frames (medians).
    BenchPose(pose_bench::BenchPoseArgs),
    /// Service: the supervisor's dashboard and its API over HTTP (live streams of every robot,
    /// acknowledgements with a supervisor token, alert history, recordings), until Ctrl-C.
    Topside(topside::TopsideArgs),
    /// Benchmark the dashboard's fan-out: N event-stream clients, a robot publishing at a rate;
    /// server CPU and delivery latency.
    BenchTopside(topside_bench::BenchTopsideArgs),
    /// Benchmark: N robots (separate source processes, 2 simulated divers each) into one
    /// topside router; per-hop latency p50/p99 and CPU per stage for each N, as a table and JSON.
    BenchScale(scale::BenchScaleArgs),
    /// Camera frames (video, image directory, MCAP images) through the whole chain in one
    /// process: pose network -> tracker -> lifter -> features -> classifier -> monitor; state
    /// changes and alerts as they happen, a line per track, and each stage's cost per frame.
    Analyse(analyse::AnalyseArgs),
    /// Benchmark the whole chain on camera frames: what each stage costs per frame (median and
    /// p95), source decoding and pose inference included.
    BenchVideo(analyse::BenchVideoArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Features(a) => features::run(a),
        Command::Dataset(a) => dataset::run(a),
        Command::Train(a) => train::run(a),
        Command::Score(a) => score::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Bench(a) => bench::run(a),
        Command::BenchTrain(a) => train_bench::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Demo(a) => demo::run(a),
        Command::BenchChain(a) => chain_bench::run(a),
        Command::Eval(a) if a.sweep.sweep.is_some() => eval::sweep::run(&a),
        Command::Eval(a) => eval::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Alerts(a) => alerts::run(a),
        Command::Router(a) => services::router(a),
        Command::Source(a) => services::source(a),
        Command::Imu(a) => services::imu(a),
        Command::Classify(a) => services::classify(a),
        Command::Monitor(a) => services::monitor(a),
        Command::Recorder(a) => recorder::recorder(a),
        Command::Recover(a) => recover::run(a),
        Command::Fuzz(a) => fuzz::run(a),
        Command::Logs(a) => logs::run(a),
        Command::Lift(a) => lift::run(a),
        Command::Pose(a) => pose::run(a),
        Command::BenchPose(a) => pose_bench::run(a),
        Command::Topside(a) => topside::run(a),
        Command::BenchTopside(a) => topside_bench::bench(a),
        Command::BenchScale(a) => scale::run(a),
        Command::Analyse(a) => analyse::run(a),
        Command::BenchVideo(a) => analyse::bench(a),
    }
}
