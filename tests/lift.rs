//! `diverwatch lift` end to end: the shipped lifters on a held-out simulated dive (synthetic,
//! a seed never used in their training), a user's own ONNX with the lifter contract, clear
//! errors for the wrong shape, a tiny training and the offline run, and the lift service
//! between real processes on a Zenoh router, feeding the unchanged `imu` stage.

mod support;
use support::procs::*;
use support::*;

use diverwatch_nn::onnx::{GraphBuilder, attr_i, attr_ints};
use diverwatch_proto::{ImuWindow, KeyExpr, Pose3d, PoseSource, Topic};
use diverwatch_recording::RecordingReader;
use prost::Message;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A held-out simulated dive: seed 6100+ was never used to train or validate the shipped
/// lifters (training 5000-5029, validation 5900-5901, evaluation 6000-6004).
fn held_out(dir: &Path, seed: u64, duration: &str) -> PathBuf {
    let p = dir.join(format!("held-out-{seed}.mcap"));
    diverwatch_ok(&["simulate", "--seed", &seed.to_string(), "--divers", "1", "--duration", duration, "--scenario", "trials", "--out", path_str(&p)]);
    p
}

/// The rows of `lift eval --json`, one per model.
fn eval_rows(models: &[&Path], data: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().expect("cannot make a temporary directory");
    let json = dir.path().join("eval.json");
    let mut args = vec!["lift", "eval", "--data", path_str(data), "--json", path_str(&json), "--model"];
    args.extend(models.iter().map(|m| path_str(m)));
    args.extend_from_slice(extra);
    diverwatch_ok(&args);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("cannot read the eval JSON")).expect("the eval output is not JSON");
    v["models"].as_array().expect("no models array in the eval JSON").clone()
}

/// The figures of `lift eval --json`: (variant, clips, raw mm, aligned mm) per model.
fn eval(models: &[&Path], data: &Path, extra: &[&str]) -> Vec<(String, u64, f64, f64)> {
    eval_rows(models, data, extra)
        .iter()
        .map(|m| {
            (
                m["variant"].as_str().expect("a variant").to_string(),
                m["clips"].as_u64().expect("a clip count"),
                m["mpjpe_mm"].as_f64().expect("an MPJPE"),
                m["aligned_mpjpe_mm"].as_f64().expect("an aligned MPJPE"),
            )
        })
        .collect()
}

/// The motion figures of `lift eval --json`: (variant, acceleration error, lifted and true mean
/// acceleration, m/s^2) per model.
fn accel(models: &[&Path], data: &Path, swap_guard: &str) -> Vec<(String, f64, f64, f64)> {
    let f = |m: &serde_json::Value, k: &str| m[k].as_f64().expect("a motion figure");
    eval_rows(models, data, &["--swap-guard", swap_guard])
        .iter()
        .map(|m| (m["variant"].as_str().expect("a variant").to_string(), f(m, "accel_error_ms2"), f(m, "lifted_accel_ms2"), f(m, "true_accel_ms2")))
        .collect()
}

#[test]
fn help_names_every_lift_command() {
    let help = diverwatch_ok(&["lift", "--help"]);
    for word in ["train", "eval", "run", "bench", "--model", "--variant", "--connect"] {
        assert!(help.contains(word), "lift --help lacks {word}:\n{help}");
    }
}

#[test]
fn the_shipped_lifters_reach_their_mpjpe_on_a_held_out_dive() {
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(dir.path(), 6100, "60");
    let centred = repo("models/default/lifter-centred");
    let causal = repo("models/default/lifter-causal");
    // Measured on this dive when the models were trained (README), without the swap guard they
    // were trained without: centred 140.06 mm, causal 144.10 mm scale-aligned; the lifted motion,
    // what the pseudo-IMU reads: trained with the acceleration loss, the lifters' second
    // differences err by 1.45 (centred) and 1.68 m/s^2 (causal) on this dive, where the truth's
    // own acceleration is 0.72 m/s^2 (the MPJPE-only lifters they replace: 5.7 m/s^2 on the
    // evaluation dives, README). With the guard (the default since): 140.36 / 143.92 mm,
    // 1.445 / 1.650 m/s^2. The tolerances cover ONNX Runtime builds, nothing else.
    let mut rows = Vec::new();
    for (guard, want) in [("off", [(CENTRED_MM, 1.4513), (CAUSAL_MM, 1.6801)]), ("on", [(140.36, 1.4454), (143.92, 1.6503)])] {
        let got = eval(&[&centred, &causal], &data, &["--swap-guard", guard]);
        let motion = accel(&[&centred, &causal], &data, guard);
        eprintln!("--swap-guard {guard}: {got:?} {motion:?}");
        assert_eq!(got.len(), 2);
        for (((variant, clips, raw, aligned), (_, err, lifted, truth)), (want_variant, (want_aligned, want_err))) in
            got.iter().zip(&motion).zip(["centred", "causal"].into_iter().zip(want))
        {
            assert_eq!(variant, want_variant);
            assert!(*clips > 300, "{variant}: {clips} clips");
            assert!((aligned - want_aligned).abs() <= 0.5, "{variant}, guard {guard}: scale-aligned MPJPE {aligned:.2} mm, measured {want_aligned} mm");
            assert!(raw >= aligned, "{variant}: raw {raw} < aligned {aligned}");
            assert!((err - want_err).abs() <= 0.01, "{variant}, guard {guard}: acceleration error {err:.4} m/s^2, measured {want_err}");
            assert!(lifted < &(2.5 * truth), "{variant}: lifted acceleration {lifted} m/s^2 against the truth's {truth}");
        }
        rows = got;
    }
    // Far better than a "lifter" that learned nothing: the 2D clip's mean pose with z = 0.
    let naive = dir.path().join("naive.onnx");
    user_onnx(&naive, 12);
    let baseline = eval(&[&naive], &data, &["--variant", "centred"]);
    eprintln!("naive: {baseline:?}");
    // Measured: 0.52 (centred) and 0.60 (causal) of the baseline's 234.3 mm.
    assert!(rows.iter().all(|r| r.3 < 0.7 * baseline[0].3), "{rows:?} vs {baseline:?}");
}

#[test]
fn lift_eval_splits_the_lifted_motion_by_range_into_bands_that_add_up() {
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(dir.path(), 6101, "60");
    let causal = repo("models/default/lifter-causal");
    let rows = eval_rows(&[&causal], &data, &[]);
    let m = &rows[0];
    let bands = m["motion_by_range"].as_array().expect("motion_by_range");
    let f = |b: &serde_json::Value, k: &str| b[k].as_f64().unwrap_or(f64::NAN);
    let n = |b: &serde_json::Value| b["triples"].as_u64().expect("a triple count");
    // Every triple of this simulated dive has a true range: the bands partition them, so their
    // triple-weighted means are the overall figures.
    let total: u64 = bands.iter().map(n).sum();
    assert_eq!(serde_json::json!(total), m["accel_triples"], "{bands:?}");
    assert!(bands.iter().filter(|b| n(b) > 0).count() >= 2, "{bands:?}");
    for key in ["lifted_accel_ms2", "true_accel_ms2", "accel_error_ms2"] {
        let weighted: f64 = bands.iter().filter(|b| n(b) > 0).map(|b| n(b) as f64 * f(b, key)).sum::<f64>() / total as f64;
        let overall = m[key].as_f64().expect("an overall figure");
        assert!((weighted - overall).abs() < 1e-6 * overall.max(1.0), "{key}: bands {weighted}, overall {overall}");
    }
    // The moving half moves more, in truth, than the still half, in every band that has both.
    for b in bands.iter().filter(|b| n(b) > 0) {
        let (moving, still) = (f(b, "moving_true_accel_ms2"), f(b, "still_true_accel_ms2"));
        if moving.is_finite() && still.is_finite() {
            assert!(moving > still, "{b}");
        }
    }
}

/// Scale-aligned MPJPE (mm) of the shipped lifters on the dive of seed 6100 (measured, without
/// the swap guard).
const CENTRED_MM: f64 = 140.06;
const CAUSAL_MM: f64 = 144.10;

/// A user's VideoPose3D-style export: input `[1, 27, joints, 2]`, output the mean over time of
/// the 2D input with z = 0 (`[1, 1, 12, 3]`), no metadata. `joints` other than 12 makes the
/// wrong shape.
fn user_onnx(path: &Path, joints: usize) {
    let mut g = GraphBuilder::new();
    let m = g.node("ReduceMean", &["keypoints"], vec![attr_ints("axes", &[1]), attr_i("keepdims", 1)]); // [1, 1, J, 2]
    let pads = g.constant_i64("pads", &[0, 0, 0, 0, 0, 0, 0, 1]);
    let y = g.node("Pad", &[&m, &pads], vec![]); // [1, 1, J, 3]
    let model = g.finish_io(("keypoints", &[Some(1), Some(27), Some(joints), Some(2)]), &y, ("pose", &[Some(1), Some(1), Some(joints), Some(3)]), &[]);
    std::fs::write(path, model.encode_to_vec()).expect("cannot write the ONNX graph");
}

#[test]
fn a_users_own_onnx_with_the_contract_runs_and_the_wrong_shape_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(dir.path(), 6102, "20");
    let user = dir.path().join("user.onnx");
    user_onnx(&user, 12);
    // Without metadata, the variant must be given.
    let err = diverwatch_err(&["lift", "eval", "--model", path_str(&user), "--data", path_str(&data)]);
    assert!(err.contains("variant") && err.contains("user.onnx"), "{err}");
    let rows = eval(&[&user], &data, &["--variant", "causal"]);
    assert_eq!(rows[0].0, "causal");
    assert!(rows[0].1 > 50 && rows[0].3.is_finite(), "{rows:?}");

    let wrong = dir.path().join("coco17.onnx");
    user_onnx(&wrong, 17);
    for args in [
        vec!["lift", "eval", "--variant", "causal", "--model", path_str(&wrong), "--data", path_str(&data)],
        vec!["lift", "bench", "--variant", "causal", "--model", path_str(&wrong)],
        vec!["lift", "--variant", "causal", "--model", path_str(&wrong)],
    ] {
        let err = diverwatch_err(&args);
        assert!(err.contains("[1, 27, 17, 2]") && err.contains("12 canonical joints") && err.contains("coco17.onnx"), "{args:?}: {err}");
    }
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"definitely not protobuf \xff\xff").unwrap();
    let err = diverwatch_err(&["lift", "bench", "--model", path_str(&junk)]);
    assert!(err.contains("not an ONNX model"), "{err}");
    let err = diverwatch_err(&["lift", "eval", "--model", path_str(&repo("models/default/lifter-centred")), "--data", path_str(&junk)]);
    assert!(err.contains("junk.onnx"), "{err}");
    let err =
        diverwatch_err(&["lift", "eval", "--model", path_str(&repo("models/default/lifter-centred")), "--variant", "sideways", "--data", path_str(&data)]);
    assert!(err.contains("sideways"), "{err}");
}

#[test]
fn a_tiny_training_writes_a_model_that_lifts_a_recording_offline() {
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(dir.path(), 6103, "30");
    let model = dir.path().join("tiny");
    let out = diverwatch_ok(&[
        "lift",
        "train",
        "--data",
        path_str(&data),
        "--validation",
        path_str(&data),
        "--variant",
        "causal",
        "--channels",
        "16",
        "--epochs",
        "2",
        "--out",
        path_str(&model),
    ]);
    assert!(out.contains("epoch   2"), "{out}");
    let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(model.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["variant"], "causal");
    assert_eq!(card["synthetic"], true);
    assert_eq!(card["options"]["backend"], "flex", "the card says which backend trained it");
    assert_eq!((card["frames"].as_u64(), card["options"]["frames"].as_u64()), (Some(27), Some(27)), "the default receptive field");
    let lifted = dir.path().join("lifted.mcap");
    let out = diverwatch_ok(&["lift", "run", "--model", path_str(&model), "--in", path_str(&data), "--out", path_str(&lifted)]);
    assert!(out.contains("lifted poses"), "{out}");
    // The simulated detector swaps left and right now and then; the guard says what it undid
    // (measured on this dive: the legs of 1 of 284 poses).
    let relabelled = out.split("the swap guard relabelled the arms of ").nth(1).expect(&out);
    let counts: Vec<u64> = relabelled.split(|c: char| !c.is_ascii_digit()).filter_map(|w| w.parse().ok()).take(3).collect();
    assert!(counts.len() == 3 && counts[0] + counts[1] > 0 && counts[2] > 250, "{out}");
    let off = diverwatch_ok(&["lift", "run", "--model", path_str(&model), "--in", path_str(&data), "--out", path_str(&lifted), "--swap-guard", "off"]);
    assert!(off.contains("swap guard off"), "{off}");
    let r = RecordingReader::open(&lifted).unwrap();
    let (mut poses, mut truth) = (0, 0);
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        match KeyExpr::parse(&m.topic).map(|k| k.topic) {
            Some(Topic::Pose3d { track: 0 }) => {
                let p: Pose3d = r.decode(&m).unwrap();
                assert_eq!(p.source, PoseSource::Lifted);
                assert_eq!(p.joints[diverwatch_core::layout::ROOT], [0.0; 3]);
                poses += 1;
            }
            Some(Topic::TruthPose3d { .. }) => truth += 1,
            _ => {}
        }
    }
    // Every simulated observation was replaced; the truth was copied.
    assert!(poses > 100 && truth > 250, "{poses} lifted, {truth} truth");
    // A longer receptive field trains too, and `lift eval` scores both on the same grid times.
    let wide = dir.path().join("tiny81");
    diverwatch_ok(&[
        "lift",
        "train",
        "--data",
        path_str(&data),
        "--variant",
        "causal",
        "--channels",
        "16",
        "--frames",
        "81",
        "--epochs",
        "1",
        "--out",
        path_str(&wide),
    ]);
    let rows = eval_rows(&[&model, &wide], &data, &[]);
    let field = |r: &serde_json::Value, k: &str| r[k].as_u64().expect("a count");
    assert_eq!((field(&rows[0], "frames"), field(&rows[1], "frames")), (27, 81));
    assert_eq!(field(&rows[0], "clips"), field(&rows[1], "clips"), "both scored on the grid times an 81-frame clip exists for");
    assert_eq!(field(&rows[0], "accel_triples"), field(&rows[1], "accel_triples"));
    assert!(field(&rows[0], "clips") < eval(&[&model], &data, &[])[0].1, "alone, the 27-frame lifter is scored on more grid times");
    // Bad settings are clear errors.
    let err = diverwatch_err(&["lift", "train", "--data", path_str(&data), "--variant", "sideways", "--out", path_str(&model)]);
    assert!(err.contains("sideways"), "{err}");
    let err = diverwatch_err(&["lift", "train", "--data", path_str(&lifted.with_extension("missing")), "--out", path_str(&model)]);
    assert!(err.contains("missing"), "{err}");
    let err = diverwatch_err(&["lift", "train", "--data", path_str(&data), "--frames", "50", "--out", path_str(&dir.path().join("f50"))]);
    assert!(err.contains("--frames") && err.contains("50 frames") && err.contains("[9, 27, 81, 243]"), "{err}");
    assert!(!dir.path().join("f50").exists(), "nothing written for a refused receptive field");
    // The magnitude term rides on the acceleration loss's triples.
    for extra in [&["--magnitude-weight", "1"][..], &["--magnitude-weight=-1", "--motion-weight", "1"]] {
        let out = dir.path().join("magnitude");
        let err = diverwatch_err(&[&["lift", "train", "--data", path_str(&data), "--out", path_str(&out)][..], extra].concat());
        assert!(err.contains("--magnitude-weight") && err.contains("--motion-weight"), "{extra:?}: {err}");
        assert!(!out.exists(), "nothing written for a refused weight");
    }
    // So does the velocity term; the skeleton's priors need no triples, only a weight of 0 or more.
    for (extra, named) in [
        (&["--velocity-weight", "1"][..], "--velocity-weight"),
        (&["--velocity-weight=nan", "--motion-weight", "1"], "--velocity-weight"),
        (&["--bone-weight=-0.5"], "--bone-weight"),
    ] {
        let out = dir.path().join("weights");
        let err = diverwatch_err(&[&["lift", "train", "--data", path_str(&data), "--out", path_str(&out)][..], extra].concat());
        assert!(err.contains(named), "{extra:?}: {err}");
        assert!(!out.exists(), "nothing written for a refused weight");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_lift_service_feeds_lifted_poses_to_the_imu_stage() {
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(dir.path(), 6104, "20");
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let model = repo("models/default/lifter-causal");
    children.spawn("lift", &["lift", "--model", path_str(&model), "--mode", "client", "--connect", &ep, "--metrics", "127.0.0.1:0"]);
    children.spawn("features", &["imu", "--layout", "trans", "--n", "50", "--mode", "client", "--connect", &ep]);
    let test = client(&ep, "test").await;
    let health = test.subscribe("diverwatch/*/health/*").await.unwrap();
    let poses = test.subscribe(&KeyExpr::any_diver("pose3d")).await.unwrap();
    let windows = test.subscribe(&KeyExpr::any_diver("imu")).await.unwrap();
    wait_for_stages(&health, &["lift", "features"], Duration::from_secs(90)).await;

    // Publish what a pose stage would: the calibration, then every 2D pose, in recorded order.
    let r = RecordingReader::open(&data).unwrap();
    let mut sent = 0;
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        if matches!(KeyExpr::parse(&m.topic).map(|k| k.topic), Some(Topic::Pose2d { .. } | Topic::CameraInfo { .. })) {
            test.publish_raw(&m.topic, m.data.into_owned()).await.unwrap();
            sent += 1;
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }
    assert!(sent > 150, "{sent}");
    let (mut lifted, mut imu) = (0, 0);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) && (lifted < 150 || imu < 50) {
        tokio::select! {
            Some(p) = poses.recv::<Pose3d>() => {
                assert_eq!(p.key.topic, Topic::Pose3d { track: 0 });
                assert_eq!(p.msg.source, PoseSource::Lifted);
                assert_eq!(p.msg.track_id, 0);
                assert_eq!(p.msg.joints.len(), 12);
                lifted += 1;
            }
            Some(w) = windows.recv::<ImuWindow>() => {
                assert_eq!(w.key.topic, Topic::Imu { track: 0 });
                assert_eq!((w.msg.n, w.msg.data.len()), (50, 50 * 33));
                assert!(w.msg.data.iter().all(|v| v.is_finite()));
                imu += 1;
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
    // 20 s at 10 Hz: about 200 grid frames, 26 of them fill the buffer, 52 more the window.
    assert!(lifted >= 150, "{lifted} lifted poses");
    assert!(imu >= 50, "{imu} pseudo-IMU windows from lifted poses");
    // The swap guard's work is on the service's metrics: every 2D pose it saw, and how many it
    // relabelled (a few, at the simulated detector's rate).
    let addr = metrics_addr(&dir.path().join("lift.log"), Duration::from_secs(10));
    let (_, _, body) = http_get(&addr, "/metrics");
    let series = |what: &str| sample(&body, &format!(r#"diverwatch_stage_events_total{{robot="sim-auv",stage="lift",what="{what}"}}"#));
    let seen = series("swap_guard_poses");
    assert!(seen >= 150.0 && seen < f64::from(sent), "{seen} poses seen of {sent} messages:\n{body}");
    let relabelled = series("swap_guard_arms_relabelled") + series("swap_guard_legs_relabelled");
    assert!(relabelled < 0.05 * seen, "{relabelled} of {seen} relabelled");
    assert!(body.contains(r#"what="swap_guard_legs_relabelled""#), "{body}");
    let status = children.terminate("lift", Duration::from_secs(10));
    assert!(status.success(), "lift exited with {status:?}");
    test.close().await;
}
