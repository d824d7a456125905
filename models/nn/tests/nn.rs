//! End-to-end tests of the neural classifiers: training, ONNX export, ONNX Runtime parity,
//! learning a separable problem, and refusal of bad inputs.

use diverwatch_models::{Classifier, ModelError, TrainOptions, WindowSet};
use diverwatch_nn::onnx::{height_one, proto::ModelProto};
use diverwatch_nn::train::SplitMix64;
use diverwatch_nn::{ARCHITECTURES, OnnxClassifier, OnnxGraph, TrainBackend, TrainedNetwork, runtime};
use prost::Message;
use std::path::Path;
use std::sync::Once;

const N: usize = 50;

/// Makes sure the ONNX Runtime library is there, fetching it with the project's script if not.
fn ensure_runtime() {
    static FETCH: Once = Once::new();
    FETCH.call_once(|| {
        if !runtime::library_path().is_file() {
            let script =
                Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("../../scripts/fetch_onnxruntime.sh");
            let status = std::process::Command::new("bash").arg(&script).status();
            assert!(matches!(status, Ok(s) if s.success()), "{} failed: {status:?}", script.display());
        }
    });
    assert!(
        runtime::library_path().is_file(),
        "no ONNX Runtime at {}; run scripts/fetch_onnxruntime.sh or set ORT_DYLIB_PATH",
        runtime::library_path().display()
    );
}

/// Separable windows: "swimming" is a per-channel sinusoid of amplitude 1.5 plus noise, "not
/// swimming" noise of standard deviation 0.3 only; balanced classes.
fn synthetic(count: usize, channels: usize, seed: u64) -> WindowSet {
    let mut rng = SplitMix64::new(seed);
    let mut set = WindowSet::new(N, channels);
    let gauss = |rng: &mut SplitMix64| {
        let (u, v) = (rng.next_f64().max(1e-12), rng.next_f64());
        ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
    };
    for i in 0..count {
        let label = (i % 2) as u8;
        let mut w = vec![0.0f32; N * channels];
        for c in 0..channels {
            let phase = rng.next_f64() * std::f64::consts::TAU;
            let freq = 0.2 + 0.3 * rng.next_f64();
            for t in 0..N {
                let s = if label == 1 { 1.5 * (phase + freq * t as f64).sin() as f32 } else { 0.0 };
                w[t * channels + c] = s + 0.3 * gauss(&mut rng);
            }
        }
        set.push(&w, label);
    }
    set
}

fn options(epochs: usize) -> TrainOptions {
    TrainOptions { seed: 3, epochs, pretrain_epochs: 1, batch_size: 16, patience: 0, ..TrainOptions::default() }
}

fn trained(arch: &str, channels: usize, epochs: usize, train_count: usize) -> TrainedNetwork {
    trained_on(TrainBackend::Flex, arch, channels, epochs, train_count)
}

/// burn's CPU backend has one random generator per process: trainings take turns, so that each
/// one's seed fixes its initial weights and dropout masks whatever the other tests do (two at
/// once drew from one generator in an order set by the scheduler, and `learns_cnn_lstm_dn` once
/// ended at chance on a loaded machine).
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn trained_on(backend: TrainBackend, arch: &str, channels: usize, epochs: usize, train_count: usize) -> TrainedNetwork {
    let _turn = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    let train = synthetic(train_count, channels, 1);
    let validation = synthetic(32, channels, 2);
    let mut epochs_seen = 0;
    let opts = TrainOptions { backend, ..options(epochs) };
    let net = diverwatch_nn::train(arch, &train, &validation, &opts, &mut |_| epochs_seen += 1).unwrap_or_else(|e| panic!("{arch} on {backend}: {e}"));
    let pre = if arch == "transformer" { 1 } else { 0 };
    assert_eq!(epochs_seen, epochs + pre, "{arch}: one report per epoch");
    net
}

/// Trains briefly on every backend this build holds (flex alone by default; `--features tch`
/// and the others add theirs), exports, and compares the trainer's eval forward with ONNX Runtime.
fn parity(arch: &str) {
    for backend in diverwatch_nn::backend::usable() {
        parity_on(backend, arch);
    }
}

fn parity_on(backend: TrainBackend, arch: &str) {
    ensure_runtime();
    let channels = 33;
    let net = trained_on(backend, arch, channels, 2, 64);
    let dir = tempfile::tempdir().expect("tempdir");
    net.save(dir.path()).expect("save");
    let mut served = OnnxClassifier::load(dir.path(), N, channels).expect("load");
    assert_eq!(served.name(), arch);
    let probe = synthetic(16, channels, 9);
    let ours = net.predict_logits(&probe);
    assert_eq!(ours.len(), probe.len());
    let mut worst = 0.0f32;
    for (i, mine) in ours.iter().enumerate() {
        let theirs = served.logits(probe.window(i)).expect("ort run");
        for k in 0..2 {
            worst = worst.max((mine[k] - theirs[k]).abs());
        }
    }
    assert!(worst <= 1e-4, "{arch} on {backend}: max |logit difference| {worst}");
    // The graph the chain runs is restated for ONNX Runtime's CPU kernels; the file as exported
    // gives the same logits.
    let form_gap = max_gap_between_forms(dir.path(), N, channels, &probe);
    assert!(form_gap <= 1e-5, "{arch} on {backend}: exported and height-one graphs differ by {form_gap}");
    let exported = ModelProto::decode(std::fs::read(dir.path().join("model.onnx")).expect("read").as_slice()).expect("decode");
    let rewritten = height_one::height_one(&exported).map(|(_, done)| done);
    match arch {
        "transformer" => assert_eq!(rewritten, None, "{arch}: nothing 1D to restate"),
        // 33 channels make a first layer of 330, no whole blocked-layout block: it stays grouped.
        "cnn_cw" => assert_eq!(rewritten, Some(height_one::Rewritten { spatial: 4, depthwise: 0 }), "{arch}"),
        _ => assert!(rewritten.is_some_and(|d| d.spatial > 0 && d.depthwise == 0), "{arch}: {rewritten:?}"),
    }
    // The weights are not trivial: the logits differ between windows.
    let spread = ours.iter().map(|l| l[1] - l[0]).fold((f32::MAX, f32::MIN), |(lo, hi), d| (lo.min(d), hi.max(d)));
    assert!(spread.1 - spread.0 > 1e-3, "{arch} on {backend}: constant logits {spread:?}");
    eprintln!("{arch} on {backend}: parity max |diff| = {worst:e}");
}

/// Largest logit difference between the exported graph and the height-one graph the chain runs.
fn max_gap_between_forms(dir: &Path, n: usize, channels: usize, probe: &WindowSet) -> f32 {
    let mut exported = OnnxClassifier::load_graph(dir, n, channels, 1, OnnxGraph::Exported).expect("load as exported");
    let mut restated = OnnxClassifier::load_graph(dir, n, channels, 1, OnnxGraph::HeightOne).expect("load height-one");
    let mut worst = 0.0f32;
    for i in 0..probe.len() {
        let (a, b) = (exported.logits(probe.window(i)).expect("run exported"), restated.logits(probe.window(i)).expect("run height-one"));
        worst = worst.max((a[0] - b[0]).abs()).max((a[1] - b[1]).abs());
    }
    worst
}

/// The shipped channel-wise CNNs give the same logits in both graph forms, on windows of their
/// own size (random, unit scale: what normalised windows look like).
#[test]
fn shipped_networks_agree_in_both_graph_forms() {
    ensure_runtime();
    let models = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("../default");
    let mut seen = 0;
    for name in ["cnn_cw-limbs", "cnn_cw-limbs-lifted", "cnn_cw-trans", "cnn_cw-cues"] {
        let dir = models.join(name);
        let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("card.json")).expect("card")).expect("card json");
        let n = card["n"].as_u64().expect("n") as usize;
        let channels = card["channels"].as_array().expect("channels").len();
        let mut rng = SplitMix64::new(17);
        let mut probe = WindowSet::new(n, channels);
        for i in 0..32 {
            let w: Vec<f32> = (0..n * channels).map(|_| (rng.next_f64() * 4.0 - 2.0) as f32).collect();
            probe.push(&w, (i % 2) as u8);
        }
        let gap = max_gap_between_forms(&dir, n, channels, &probe);
        assert!(gap <= 1e-5, "{name}: exported and height-one graphs differ by {gap}");
        // The first layer (10 maps per channel) turns depthwise where it makes whole blocks.
        let exported = ModelProto::decode(std::fs::read(dir.join("model.onnx")).expect("read").as_slice()).expect("decode");
        let done = height_one::height_one(&exported).map(|(_, d)| d);
        let depthwise = usize::from(cfg!(target_arch = "x86_64") && (channels * 10).is_multiple_of(16));
        assert_eq!(done, Some(height_one::Rewritten { spatial: 4, depthwise }), "{name}: {channels} channels");
        seen += 1;
    }
    assert_eq!(seen, 4);
}

#[test]
fn parity_cnn() {
    parity("cnn");
}

#[test]
fn parity_cnn_cw() {
    parity("cnn_cw");
}

#[test]
fn parity_cnn_lstm_dn() {
    parity("cnn_lstm_dn");
}

#[test]
fn parity_cnn_lstm_lw() {
    parity("cnn_lstm_lw");
}

#[test]
fn parity_transformer() {
    parity("transformer");
}

/// Trains on the separable problem and checks accuracy on fresh windows.
fn learns(arch: &str, epochs: usize) {
    let channels = 3;
    let net = trained(arch, channels, epochs, 128);
    let test = synthetic(64, channels, 5);
    let logits = net.predict_logits(&test);
    let right = logits.iter().zip(&test.labels).filter(|(l, y)| u8::from(l[1] > l[0]) == **y).count();
    let accuracy = right as f64 / test.len() as f64;
    assert!(accuracy > 0.9, "{arch}: accuracy {accuracy}");
}

#[test]
fn learns_cnn() {
    learns("cnn", 4);
}

#[test]
fn learns_cnn_cw() {
    learns("cnn_cw", 4);
}

#[test]
fn learns_cnn_lstm_dn() {
    learns("cnn_lstm_dn", 4);
}

#[test]
fn learns_cnn_lstm_lw() {
    learns("cnn_lstm_lw", 4);
}

#[test]
fn learns_transformer() {
    learns("transformer", 4);
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    ensure_runtime();
    let channels = 3;
    let mut net = trained("cnn", channels, 1, 16);
    let dir = tempfile::tempdir().expect("tempdir");
    net.save(dir.path()).expect("save");
    let mut served = OnnxClassifier::load(dir.path(), N, channels).expect("load");

    let short = vec![0.0f32; N * channels - 1];
    assert!(matches!(served.logits(&short), Err(ModelError::Shape { got, .. }) if got == N * channels - 1));
    assert!(matches!(net.predict_proba(&short), Err(ModelError::Shape { .. })));
    let mut nan = vec![0.0f32; N * channels];
    nan[7] = f32::NAN;
    assert!(matches!(served.logits(&nan), Err(ModelError::NonFinite { index: 7, .. })));
    assert!(matches!(net.predict_proba(&nan), Err(ModelError::NonFinite { index: 7, .. })));
    let p = served.predict_proba(&vec![0.1f32; N * channels]).expect("good window");
    assert!((p[0] + p[1] - 1.0).abs() < 1e-5);

    // A model for another window shape is refused at load.
    assert!(matches!(OnnxClassifier::load(dir.path(), N, 33), Err(ModelError::Layout { .. })));
    // Corrupt and missing files.
    let corrupt = dir.path().join("corrupt.onnx");
    std::fs::write(&corrupt, b"\x08\x07this is not protobuf \xff\xff\xff").expect("write");
    assert!(matches!(OnnxClassifier::load(&corrupt, N, channels), Err(ModelError::Invalid { .. })));
    let bytes = std::fs::read(dir.path().join("model.onnx")).expect("read");
    let truncated = dir.path().join("truncated.onnx");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    assert!(matches!(OnnxClassifier::load(&truncated, N, channels), Err(ModelError::Invalid { .. })));
    assert!(matches!(OnnxClassifier::load(&dir.path().join("missing.onnx"), N, channels), Err(ModelError::Io { .. })));

    // Training refuses what it cannot use.
    let empty = WindowSet::new(N, channels);
    assert!(diverwatch_nn::train("cnn", &empty, &empty, &options(1), &mut |_| {}).is_err());
    let two = synthetic(4, channels, 1);
    assert!(diverwatch_nn::train("resnet", &two, &empty, &options(1), &mut |_| {}).is_err());
    let mut poisoned = synthetic(4, channels, 1);
    poisoned.data[3] = f32::INFINITY;
    assert!(matches!(diverwatch_nn::train("cnn", &poisoned, &empty, &options(1), &mut |_| {}), Err(ModelError::NonFinite { index: 3, .. })));
}

#[test]
fn onnx_metadata_names_the_architecture_and_shape() {
    use diverwatch_nn::onnx::proto::ModelProto;
    use prost::Message;
    let net = trained("cnn_lstm_lw", 3, 1, 16);
    let model = ModelProto::decode(net.to_onnx_bytes().expect("export").as_slice()).expect("decode");
    let get = |k: &str| model.metadata_props.iter().find(|p| p.key == k).map(|p| p.value.clone());
    assert_eq!(get("architecture").as_deref(), Some("cnn_lstm_lw"));
    assert_eq!(get("n").as_deref(), Some("50"));
    assert_eq!(get("channels").as_deref(), Some("3"));
    assert_eq!(get("layout").as_deref(), Some("rot"));
    let graph = model.graph.expect("graph");
    assert_eq!(graph.input[0].name, "window");
    assert_eq!(graph.output[0].name, "logits");
    assert!(graph.node.iter().any(|n| n.op_type == "LSTM"));
}

#[test]
fn architectures_are_the_five_of_the_paper() {
    assert_eq!(ARCHITECTURES, ["cnn", "cnn_cw", "cnn_lstm_dn", "cnn_lstm_lw", "transformer"]);
}
