//! The lifter end to end inside the crate: clips from a simulated dive (synthetic), a short
//! training that lowers the loss, burn / ONNX Runtime parity for both variants, and the
//! contract check refusing graphs of the wrong shape with clear errors.

use diverwatch_core::timebase::{Observation, TimebaseConfig};
use diverwatch_lifter::clip::{self, ClipSet, TrackData};
use diverwatch_lifter::serve::check_contract;
use diverwatch_lifter::swap::{GROUPS, SWAP_GUARD, SwapGuard};
use diverwatch_lifter::train::{LiftTrainOptions, train};
use diverwatch_lifter::{JOINTS, OnnxLifter, TrainedLifter, Variant, net};
use diverwatch_nn::onnx::GraphBuilder;
use diverwatch_nn::onnx::attr_ints;
use diverwatch_nn::runtime;
use diverwatch_sim::{Scenario, SimConfig, Simulator};
use prost::Message;
use std::path::Path;
use std::sync::Once;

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
    assert!(runtime::library_path().is_file(), "no ONNX Runtime at {}", runtime::library_path().display());
}

/// The one diver of a simulated dive (synthetic).
fn sim_track(seed: u64, duration_s: f64) -> TrackData {
    let cfg = SimConfig { seed, divers: 1, duration_s, scenario: Scenario::Trials, ..SimConfig::default() };
    let sim = Simulator::new(cfg).expect("the simulator refuses the configuration");
    let camera = sim.camera().clone();
    let mut track = TrackData::default();
    for frame in sim {
        let d = &frame.divers[0];
        track.truth.push((frame.capture_ns, d.truth_camera));
        if let Some(kp) = &d.observed_2d {
            let kp: [_; JOINTS] = kp.as_slice().try_into().expect("an observation without every joint");
            track.observations.push(clip::undistorted(&camera, frame.capture_ns, &kp));
        }
    }
    track
}

/// Clips of the one diver of a simulated dive (synthetic).
fn sim_clips(seed: u64, duration_s: f64, variant: Variant, stride: usize) -> ClipSet {
    clip::track_clips(&sim_track(seed, duration_s), variant, net::FRAMES, stride, TimebaseConfig::default(), None)
}

fn opts(epochs: usize, channels: usize) -> LiftTrainOptions {
    LiftTrainOptions { seed: 4, epochs, batch_size: 32, channels, ..LiftTrainOptions::default() }
}

/// burn's CPU backend has one random generator per process: trainings take turns.
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn simulated_clips_follow_the_contract() {
    for variant in [Variant::Centred, Variant::Causal] {
        let set = sim_clips(21, 20.0, variant, 1);
        assert!(set.len() > 50, "{variant:?}: {} clips", set.len());
        let t = variant.target(net::FRAMES);
        for i in 0..set.len() {
            let x = set.input(i);
            assert_eq!(x.len(), net::FRAMES * JOINTS * 2);
            // The predicted frame's left hip is the origin and its pose has unit norm.
            let frame = &x[t * JOINTS * 2..(t + 1) * JOINTS * 2];
            assert_eq!(&frame[diverwatch_lifter::ROOT * 2..diverwatch_lifter::ROOT * 2 + 2], &[0.0, 0.0]);
            let norm = frame.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-4, "{norm}");
            // Targets are root-relative metres of a human body.
            let y = set.target(i);
            assert_eq!(&y[diverwatch_lifter::ROOT * 3..diverwatch_lifter::ROOT * 3 + 3], &[0.0; 3]);
            assert!(y.iter().all(|v| v.abs() < 2.5), "{y:?}");
        }
    }
}

#[test]
fn a_short_training_lowers_the_loss() {
    let _turn = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    let train_set = sim_clips(31, 40.0, Variant::Centred, 1);
    let val = sim_clips(32, 20.0, Variant::Centred, 2);
    let (_, history) = train(Variant::Centred, &train_set, &val, &opts(6, 32), 0.1, &mut |_| {}).unwrap();
    assert_eq!(history.len(), 6);
    let (first, last) = (history[0], history[5]);
    eprintln!("loss {:.4} -> {:.4} m, validation {:.4} -> {:.4} m", first.train_loss, last.train_loss, first.validation_mpjpe, last.validation_mpjpe);
    assert!(last.train_loss < 0.8 * first.train_loss, "{history:?}");
    // Six epochs on one 40 s dive do not generalise to another diver yet (measured: validation
    // 543 -> 556 mm): only the training loss is asserted; the shipped models show the rest.
    assert!(last.validation_mpjpe.is_finite());
}

#[test]
fn motion_training_lowers_the_acceleration_error_that_mpjpe_training_leaves() {
    let _turn = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    let motion =
        |seed, duration, stride| clip::track_motion_clips(&sim_track(seed, duration), Variant::Centred, net::FRAMES, stride, TimebaseConfig::default(), None);
    let (train_set, val) = (motion(31, 120.0, 1), motion(32, 30.0, 3));
    assert!(train_set.len() % 3 == 0 && val.len() % 3 == 0 && val.len() > 150, "{} {}", train_set.len(), val.len());
    let with_weight = |w: f64| {
        let o = LiftTrainOptions { motion_weight: w, ..opts(10, 32) };
        let (net, _) = train(Variant::Centred, &train_set, &val, &o, 0.1, &mut |_| {}).unwrap();
        diverwatch_lifter::train::evaluate_motion(&net, &val, 0.1)
    };
    let (plain_pos, plain_motion) = with_weight(0.0);
    let (pos, motion) = with_weight(4.0);
    eprintln!("MPJPE-only: {plain_pos:?} {plain_motion:?}\nwith motion loss: {pos:?} {motion:?}");
    // Measured: acceleration error 5.87 -> 1.59 m/s^2 (truth's own acceleration 0.75 m/s^2);
    // MPJPE 214 -> 280 mm at this weight and tiny training (the shipped weight is 1, not 4).
    assert!(motion.accel_error_ms2 < 0.7 * plain_motion.accel_error_ms2, "{motion:?} vs {plain_motion:?}");
    // The skeleton's priors and the velocity term train beside it (their values: unit tests in
    // src/train.rs); each adds to the training loss.
    let one_epoch = |bone_weight, velocity_weight| {
        let o = LiftTrainOptions { motion_weight: 1.0, bone_weight, velocity_weight, ..opts(1, 32) };
        let (_, history) = train(Variant::Centred, &val, &ClipSet::new(net::FRAMES), &o, 0.1, &mut |_| {}).unwrap();
        history[0].train_loss
    };
    let (plain, priors) = (one_epoch(0.0, 0.0), one_epoch(1.0, 1.0));
    assert!(plain.is_finite() && priors > plain, "{plain} {priors}");
    // Clips not in triples are refused for motion training, with the counts.
    let odd = sim_clips(31, 20.0, Variant::Centred, 5);
    let odd = if odd.len().is_multiple_of(3) {
        let mut o = odd.clone();
        o.push(odd.input(0), odd.log_scales[0], &[[0.0; 3]; JOINTS]);
        o
    } else {
        odd
    };
    let o = LiftTrainOptions { motion_weight: 1.0, ..opts(1, 8) };
    let err = train(Variant::Centred, &odd, &ClipSet::new(net::FRAMES), &o, 0.1, &mut |_| {}).unwrap_err();
    assert!(err.contains("triples"), "{err}");
}

#[test]
fn burn_and_onnx_runtime_agree_for_both_variants() {
    ensure_runtime();
    // Every backend this build holds trains (flex alone by default; `--features tch` adds libtorch).
    let backends = diverwatch_nn::backend::usable();
    // The causal variant also with a scale input (`lift train --scale-input`).
    let cases = [(Variant::Centred, false), (Variant::Causal, false), (Variant::Causal, true)];
    for (variant, scale_input, backend) in cases.into_iter().flat_map(|(v, s)| backends.iter().map(move |&b| (v, s, b))) {
        let set = sim_clips(41, 20.0, variant, 3);
        let _turn = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
        let (net, _) = train(variant, &set, &ClipSet::new(net::FRAMES), &LiftTrainOptions { backend, scale_input, ..opts(1, 48) }, 0.1, &mut |_| {}).unwrap();
        assert_eq!(net.takes_log_scale(), scale_input);
        let lifter = TrainedLifter { variant, net };
        let dir = tempfile::tempdir().unwrap();
        lifter.export(dir.path()).unwrap();
        let mut served = OnnxLifter::load(dir.path(), None).unwrap();
        assert_eq!(served.variant(), variant);
        assert_eq!(served.frames(), 27);
        assert_eq!(served.takes_log_scale(), scale_input);
        let ours = lifter.predict(&set);
        let mut worst = 0.0f32;
        for (i, mine) in ours.iter().enumerate().take(32) {
            let theirs = served.lift(set.input(i), set.log_scales[i]).unwrap();
            for j in 0..JOINTS {
                for d in 0..3 {
                    worst = worst.max((mine[j][d] - theirs[j][d]).abs());
                }
            }
        }
        eprintln!("{variant:?} (scale input {scale_input}) on {backend}: parity max |diff| = {worst:e} m");
        assert!(worst <= 1e-4, "{variant:?} on {backend}: {worst}");
        // Only a network with a scale input reads the log scale; it refuses a non-finite one.
        let (x, s) = (set.input(0), set.log_scales[0]);
        let moved = served.lift(x, s + 1.0).unwrap() != served.lift(x, s).unwrap();
        assert_eq!(moved, scale_input, "the log scale changes the pose only with a scale input");
        if scale_input {
            assert!(served.lift(x, f32::NAN).unwrap_err().to_string().contains("log scale"));
        }
        // The outputs are not constant.
        assert!((ours[0][0][0] - ours[10][0][0]).abs() + (ours[0][4][1] - ours[10][4][1]).abs() > 1e-4);
        // A variant that contradicts the file's metadata is refused.
        let other = if variant == Variant::Centred { Variant::Causal } else { Variant::Centred };
        let err = OnnxLifter::load(dir.path(), Some(other)).unwrap_err().to_string();
        assert!(err.contains("but") && err.contains(other.name()), "{err}");
        // A clip of the wrong size is an error, not a panic.
        assert!(served.lift(&[0.0; 10], 0.0).unwrap_err().to_string().contains("27 x 12 x 2"));
    }
}

#[test]
fn an_81_frame_network_trains_exports_and_serves_with_its_own_clip_length() {
    ensure_runtime();
    let frames = 81;
    let track = sim_track(42, 30.0);
    let set = clip::track_clips(&track, Variant::Causal, frames, 3, TimebaseConfig::default(), None);
    // Cut to 27 frames, a longer field's clips are the 27-frame lifter's clips at the same grid
    // times (`lift eval` scores both kinds on the same grid times this way), for both variants.
    for variant in [Variant::Causal, Variant::Centred] {
        let long = clip::track_clips(&track, variant, frames, 1, TimebaseConfig::default(), None);
        let short = clip::track_clips(&track, variant, net::FRAMES, 1, TimebaseConfig::default(), None);
        let bits = |s: &ClipSet, i: usize| s.input(i).iter().chain(s.target(i)).map(|v| v.to_bits()).collect::<Vec<u32>>();
        let known: std::collections::HashSet<Vec<u32>> = (0..short.len()).map(|i| bits(&short, i)).collect();
        let cut = long.cropped(variant, net::FRAMES);
        assert_eq!((cut.frames, cut.len()), (net::FRAMES, long.len()));
        assert!(long.len() > 100 && long.len() < short.len(), "{variant:?}: {} long, {} short clips", long.len(), short.len());
        assert!((0..cut.len()).all(|i| known.contains(&bits(&cut, i))), "{variant:?}: a cut clip that the 27-frame lifter is never fed");
    }
    assert!(set.len() > 20, "{} clips", set.len());
    let o = LiftTrainOptions { frames, ..opts(1, 24) };
    // Clips of another length than the network's are refused, naming both.
    let short = sim_clips(42, 30.0, Variant::Causal, 3);
    let err = train(Variant::Causal, &short, &ClipSet::new(net::FRAMES), &o, 0.1, &mut |_| {}).unwrap_err();
    assert!(err.contains("81 frames, got 27"), "{err}");
    // A receptive field the widths cannot build is refused before any training.
    let err = train(Variant::Causal, &set, &ClipSet::new(frames), &LiftTrainOptions { frames: 50, ..o }, 0.1, &mut |_| {}).unwrap_err();
    assert!(err.contains("50 frames") && err.contains("[9, 27, 81, 243]"), "{err}");
    let _turn = TRAINING.lock().unwrap_or_else(|e| e.into_inner());
    let (net, _) = train(Variant::Causal, &set, &ClipSet::new(frames), &o, 0.1, &mut |_| {}).unwrap();
    assert_eq!(net.frames(), 81);
    let lifter = TrainedLifter { variant: Variant::Causal, net };
    let dir = tempfile::tempdir().unwrap();
    lifter.export(dir.path()).unwrap();
    let mut served = OnnxLifter::load(dir.path(), None).unwrap();
    assert_eq!((served.frames(), served.variant()), (81, Variant::Causal));
    let ours = lifter.predict(&set);
    let worst = ours
        .iter()
        .enumerate()
        .take(16)
        .flat_map(|(i, mine)| {
            let theirs = served.lift(set.input(i), set.log_scales[i]).unwrap();
            (0..JOINTS).flat_map(move |j| (0..3).map(move |d| (mine[j][d] - theirs[j][d]).abs()))
        })
        .fold(0.0f32, f32::max);
    eprintln!("81 frames: parity max |diff| = {worst:e} m");
    assert!(worst <= 1e-4, "{worst}");
    // A 27-frame clip is not an 81-frame one.
    assert!(served.lift(short.input(0), short.log_scales[0]).unwrap_err().to_string().contains("81 x 12 x 2"));
}

/// A graph `Identity` from `input` dims to `output` dims (shapes as declared; never run).
fn graph(input: &[Option<usize>], output: &[Option<usize>], variant: Option<&str>) -> diverwatch_nn::onnx::proto::ModelProto {
    let mut g = GraphBuilder::new();
    let y = g.node("Transpose", &["x"], vec![attr_ints("perm", &[0, 1, 2, 3])]);
    let meta: Vec<(&str, String)> = variant.map(|v| ("variant", v.to_string())).into_iter().collect();
    g.finish_io(("x", input), &y, ("y", output), &meta)
}

#[test]
fn graphs_of_the_wrong_shape_are_refused_with_clear_errors() {
    let ok_in = [Some(1), Some(27), Some(12), Some(2)];
    let ok_out = [Some(1), Some(1), Some(12), Some(3)];
    let c = check_contract(&graph(&ok_in, &ok_out, Some("causal")), None).unwrap();
    assert_eq!((c.frames, c.variant, c.log_scale_input), (27, Variant::Causal, None));
    // A second input is the log scale, [1, 1]; anything else is refused, naming it.
    let two = |second: &[Option<usize>]| {
        let mut g = GraphBuilder::new();
        let y = g.node("Transpose", &["x"], vec![attr_ints("perm", &[0, 1, 2, 3])]);
        g.finish_inputs(&[("x", &ok_in), ("s", second)], &y, ("y", &ok_out), &[("variant", "causal".to_string())])
    };
    assert_eq!(check_contract(&two(&[None, Some(1)]), None).unwrap().log_scale_input.as_deref(), Some("s"));
    let err = check_contract(&two(&[Some(1), Some(27)]), None).unwrap_err();
    assert!(err.contains("second input `s`") && err.contains("[1, 27]") && err.contains("log scale"), "{err}");
    // A user's own export without metadata needs the variant.
    let err = check_contract(&graph(&ok_in, &ok_out, None), None).unwrap_err();
    assert!(err.contains("variant"), "{err}");
    assert_eq!(check_contract(&graph(&ok_in, &ok_out, None), Some(Variant::Centred)).unwrap().variant, Variant::Centred);
    // 17 COCO joints instead of the 12 canonical ones.
    let err = check_contract(&graph(&[Some(1), Some(27), Some(17), Some(2)], &ok_out, Some("centred")), None).unwrap_err();
    assert!(err.contains("[1, 27, 17, 2]") && err.contains("12 canonical joints"), "{err}");
    // An even receptive field has no centre frame; a symbolic one cannot be buffered.
    for bad in [[Some(1), Some(26), Some(12), Some(2)], [Some(1), None, Some(12), Some(2)]] {
        let err = check_contract(&graph(&bad, &ok_out, Some("centred")), None).unwrap_err();
        assert!(err.contains("odd, fixed number of frames"), "{err}");
    }
    // A sequence output (VideoPose3D's training graph) instead of one frame.
    let err = check_contract(&graph(&ok_in, &[Some(1), Some(27), Some(12), Some(3)], Some("centred")), None).unwrap_err();
    assert!(err.contains("output `y` has shape [1, 27, 12, 3]"), "{err}");
    // Batch 2 is not batch 1.
    let err = check_contract(&graph(&[Some(2), Some(27), Some(12), Some(2)], &ok_out, Some("centred")), None).unwrap_err();
    assert!(err.contains("[2, 27, 12, 2]"), "{err}");
    // Unknown variant names.
    let err = check_contract(&graph(&ok_in, &ok_out, Some("sideways")), None).unwrap_err();
    assert!(err.contains("sideways"), "{err}");

    // Through the loader: files that are not ONNX, and a wrong shape, before ONNX Runtime runs.
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let err = OnnxLifter::load(&junk, None).unwrap_err().to_string();
    assert!(err.contains("not an ONNX model") && err.contains("junk.onnx"), "{err}");
    let wrong = dir.path().join("wrong.onnx");
    std::fs::write(&wrong, graph(&[Some(1), Some(27), Some(17), Some(2)], &ok_out, None).encode_to_vec()).unwrap();
    let err = OnnxLifter::load(&wrong, Some(Variant::Causal)).unwrap_err().to_string();
    assert!(err.contains("wrong.onnx") && err.contains("17"), "{err}");
    let missing = OnnxLifter::load(&dir.path().join("absent"), None).unwrap_err().to_string();
    assert!(missing.contains("absent"), "{missing}");
}

/// The 2D track of the one diver of a simulated dive (synthetic) whose detector never swaps
/// left and right, with swaps injected at known frames: (observations as the detector would
/// have given them, and for each frame which groups were swapped).
fn track_with_injected_swaps(seed: u64, duration_s: f64, scenario: Scenario, rate: f64) -> (Vec<Observation<2>>, Vec<[bool; 2]>) {
    let noise = diverwatch_sim::NoiseConfig { swap_prob: 0.0, ..Default::default() };
    let cfg = SimConfig { seed, divers: 1, duration_s, scenario, noise, ..SimConfig::default() };
    let sim = Simulator::new(cfg).expect("the simulator refuses the configuration");
    let camera = sim.camera().clone();
    // A fixed xorshift stream: swaps start with probability 0.02 a frame (7x the simulator's
    // default, for enough of them), last 1-4 frames, and take the whole body half the time,
    // the legs 30 % and the arms 20 % (the simulator's mix).
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut unit = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut observations, mut swapped) = (Vec::new(), Vec::new());
    let (mut left, mut groups) = (0u32, [false; 2]);
    for frame in sim {
        let Some(kp) = &frame.divers[0].observed_2d else { continue };
        let kp: [_; JOINTS] = kp.as_slice().try_into().expect("an observation without every joint");
        let mut obs = clip::undistorted(&camera, frame.capture_ns, &kp);
        let (u, len, kind) = (unit(), unit(), unit());
        if left == 0 && u < rate {
            left = 1 + (4.0 * len) as u32;
            groups = if kind < 0.5 {
                [true, true]
            } else if kind < 0.8 {
                [false, true]
            } else {
                [true, false]
            };
        }
        let now = if left > 0 { groups } else { [false; 2] };
        left = left.saturating_sub(1);
        for (g, group) in GROUPS.iter().enumerate() {
            if now[g] {
                for &(l, r) in group {
                    obs.points.swap(l, r);
                    obs.confidence.swap(l, r);
                }
            }
        }
        observations.push(obs);
        swapped.push(now);
    }
    (observations, swapped)
}

/// Squared displacement (normalised image units) of `group`'s joints in `pose` from `truth`.
fn group_error(pose: &Observation<2>, truth: &Observation<2>, group: &[(usize, usize); 3]) -> f64 {
    let d2 = |j: usize| (pose.points[j][0] - truth.points[j][0]).powi(2) + (pose.points[j][1] - truth.points[j][1]).powi(2);
    group.iter().flat_map(|&(l, r)| [l, r]).map(d2).filter(|d| d.is_finite()).sum()
}

#[test]
fn the_swap_guard_undoes_injected_swaps_on_simulated_dives_and_rarely_relabels_the_rest() {
    // Continuous dives (every swimming style, hard negatives, a stop) and trials, with the
    // detector's other noise (jitter, outliers, dropped joints, missed frames) as `eval` has it,
    // swaps injected at 7x the simulated detector's rate and at its rate.
    for rate in [0.02, 0.003] {
        let (mut undone, mut injected, mut relabelled, mut clean) = (0usize, 0usize, 0usize, 0usize);
        let (mut swap_error, mut error_left) = (0.0, 0.0);
        for (seed, scenario) in [(6110, Scenario::Dive), (6111, Scenario::Dive), (6112, Scenario::Trials), (6113, Scenario::Dive)] {
            let (observations, swapped) = track_with_injected_swaps(seed, 300.0, scenario, rate);
            assert!(!observations.is_empty(), "seed {seed}: no observations");
            let mut guard = SwapGuard::new(SWAP_GUARD);
            for (obs, truth_swapped) in observations.iter().zip(&swapped) {
                let out = guard.correct(obs);
                let mut truth = obs.clone();
                for (g, group) in GROUPS.iter().enumerate() {
                    if truth_swapped[g] {
                        for &(l, r) in group {
                            truth.points.swap(l, r);
                        }
                    }
                }
                for (g, group) in GROUPS.iter().enumerate() {
                    let changed = out.points != obs.points && group.iter().any(|&(l, _)| out.points[l] != obs.points[l]);
                    if truth_swapped[g] {
                        injected += 1;
                        undone += usize::from(changed);
                    } else {
                        clean += 1;
                        relabelled += usize::from(changed);
                    }
                    swap_error += group_error(obs, &truth, group);
                    error_left += group_error(&out, &truth, group);
                }
            }
            assert_eq!(guard.stats().poses, observations.len() as u64);
        }
        let (recall, false_rate, left) = (undone as f64 / injected as f64, relabelled as f64 / clean as f64, error_left / swap_error);
        eprintln!(
            "swap guard, swaps starting at {rate} a frame: {undone} of {injected} swapped group-frames undone ({:.1} %), {relabelled} of {clean} others relabelled ({:.2} %), {:.1} % of the swaps' displacement left (wrong relabellings included)",
            100.0 * recall,
            100.0 * false_rate,
            100.0 * left
        );
        assert!(injected > 80, "{injected} swapped group-frames");
        assert!(recall >= 0.9, "undone {:.1} %", 100.0 * recall);
        assert!(false_rate <= 0.005, "relabelled {:.2} %", 100.0 * false_rate);
        assert!(left <= 0.1, "{:.1} % of the displacement left", 100.0 * left);
    }
}
