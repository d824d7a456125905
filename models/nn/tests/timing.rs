//! Timing figures (not a check): training time per epoch on 6000 windows 50 x 33 and per-window
//! inference through ONNX Runtime (batch 1, one thread), for every architecture. Run with
//! `cargo test --release -p diverwatch-nn --test timing -- --ignored --nocapture`.

use diverwatch_models::{Classifier, TrainOptions, WindowSet};
use diverwatch_nn::train::SplitMix64;
use diverwatch_nn::{ARCHITECTURES, OnnxClassifier};
use std::time::Instant;

fn random_set(count: usize, n: usize, channels: usize) -> WindowSet {
    let mut rng = SplitMix64::new(11);
    let mut set = WindowSet::new(n, channels);
    for i in 0..count {
        let w: Vec<f32> = (0..n * channels).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect();
        set.push(&w, (i % 2) as u8);
    }
    set
}

#[test]
#[ignore = "timing figures; run in --release"]
fn timing() {
    let (n, channels) = (50, 33);
    let windows: usize = std::env::var("DIVERWATCH_NN_TIMING_WINDOWS").ok().and_then(|v| v.parse().ok()).unwrap_or(6000);
    let train = random_set(windows, n, channels);
    let validation = random_set(256, n, channels);
    let probe = random_set(200, n, channels);
    for arch in ARCHITECTURES {
        let opts = TrainOptions { epochs: 1, pretrain_epochs: usize::from(arch == "transformer"), patience: 0, ..TrainOptions::default() };
        let mut reports = Vec::new();
        let mut last = Instant::now();
        let net = diverwatch_nn::train(arch, &train, &validation, &opts, &mut |r| {
            reports.push((r.pretraining, last.elapsed().as_secs_f64()));
            last = Instant::now();
        })
        .expect("train");
        let dir = tempfile::tempdir().expect("tempdir");
        net.save(dir.path()).expect("save");
        let size = std::fs::metadata(dir.path().join("model.onnx")).map(|m| m.len()).unwrap_or(0);
        let mut served = OnnxClassifier::load(dir.path(), n, channels).expect("load");
        for i in 0..20 {
            served.logits(probe.window(i)).expect("warm-up");
        }
        let start = Instant::now();
        for i in 0..probe.len() {
            served.logits(probe.window(i)).expect("run");
        }
        let per_window = start.elapsed().as_secs_f64() / probe.len() as f64;
        let epochs: Vec<String> = reports.iter().map(|(p, s)| format!("{}{s:.1} s", if *p { "pretrain " } else { "" })).collect();
        println!(
            "TIMING {arch:12} epoch on {windows} windows: {:30} ort batch 1, 1 thread: {:.3} ms/window, model {:.2} MB",
            epochs.join(", "),
            per_window * 1e3,
            size as f64 / 1e6
        );
    }
}
