//! The native classifiers (TSF, MiniRocket) on synthetic problems, their files, their errors,
//! and (with DIVERWATCH_UEA_DIR set) the UEA BasicMotions comparison against aeon.

#![allow(clippy::unwrap_used)]

use diverwatch_models::uea::MultiSet;
use diverwatch_models::{Classifier, ModelError, TrainOptions, WindowSet, minirocket, tsf};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

const N: usize = 50;
const C: usize = 3;

fn noise(rng: &mut ChaCha8Rng) -> f32 {
    // Sum of uniforms: roughly normal, sd about 0.5.
    (0..3).map(|_| rng.random::<f32>() - 0.5).sum::<f32>()
}

/// Windows whose class 1 carries a sine of amplitude 1.5 in channel 1 (class 0: 0.3);
/// every channel has noise. With `shuffle`, labels are random instead.
fn amplitude_set(count: usize, seed: u64, shuffle: bool) -> WindowSet {
    amplitude_set_with(count, seed, shuffle, 0.3)
}

/// [`amplitude_set`] with class 0's amplitude `amp0`.
fn amplitude_set_with(count: usize, seed: u64, shuffle: bool, amp0: f32) -> WindowSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut set = WindowSet::new(N, C);
    for i in 0..count {
        let label = (i % 2) as u8;
        let amp = if label == 1 { 1.5 } else { amp0 };
        let phase = rng.random::<f32>() * std::f32::consts::TAU;
        let mut w = vec![0.0f32; N * C];
        for t in 0..N {
            for c in 0..C {
                let signal = if c == 1 { amp * (t as f32 * 0.5 + phase).sin() } else { 0.0 };
                w[t * C + c] = signal + noise(&mut rng);
            }
        }
        let label = if shuffle { u8::from(rng.random::<bool>()) } else { label };
        set.push(&w, label);
    }
    set
}

fn accuracy(model: &mut dyn Classifier, set: &WindowSet) -> f64 {
    let right = (0..set.len())
        .filter(|&i| {
            let p = model.predict_proba(set.window(i)).unwrap();
            u8::from(p[1] > 0.5) == set.labels[i]
        })
        .count();
    right as f64 / set.len() as f64
}

fn tsf_opts() -> TrainOptions {
    TrainOptions { trees: 25, seed: 7, ..Default::default() }
}

fn rocket_opts() -> TrainOptions {
    TrainOptions { minirocket_features: 840, seed: 7, ..Default::default() }
}

#[test]
fn tsf_learns_a_separable_problem_and_not_shuffled_labels() {
    let (train, test) = (amplitude_set(200, 1, false), amplitude_set(200, 2, false));
    let mut model = tsf::train(&train, None, &tsf_opts()).unwrap();
    let acc = accuracy(&mut model, &test);
    assert!(acc > 0.95, "separable: {acc}");

    let (train, test) = (amplitude_set(200, 3, true), amplitude_set(200, 4, true));
    let mut model = tsf::train(&train, None, &tsf_opts()).unwrap();
    let acc = accuracy(&mut model, &test);
    assert!((0.35..0.65).contains(&acc), "shuffled labels: {acc}");
}

#[test]
fn minirocket_learns_a_separable_problem_and_not_shuffled_labels() {
    let (train, test) = (amplitude_set(200, 1, false), amplitude_set(200, 2, false));
    let mut model = minirocket::train(&train, None, &rocket_opts()).unwrap();
    assert_eq!(model.features(), 840);
    let acc = accuracy(&mut model, &test);
    assert!(acc > 0.95, "separable: {acc}");

    let (train, test) = (amplitude_set(200, 3, true), amplitude_set(200, 4, true));
    let mut model = minirocket::train(&train, None, &rocket_opts()).unwrap();
    let acc = accuracy(&mut model, &test);
    assert!((0.35..0.65).contains(&acc), "shuffled labels: {acc}");
}

/// A step of +1 in channel 2 (of 4), second half of the window only: found only if the
/// forest reads windows time-major (the reference fed them transposed).
#[test]
fn tsf_finds_a_signal_in_channel_2_of_time_major_windows() {
    let channels = 4;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut make = |count: usize| {
        let mut set = WindowSet::new(N, channels);
        for i in 0..count {
            let label = (i % 2) as u8;
            let mut w = vec![0.0f32; N * channels];
            for t in 0..N {
                for c in 0..channels {
                    let step = if label == 1 && c == 2 && t >= N / 2 { 1.0 } else { 0.0 };
                    w[t * channels + c] = step + 0.5 * noise(&mut rng);
                }
            }
            set.push(&w, label);
        }
        set
    };
    let (train, test) = (make(200), make(200));
    let mut model = tsf::train(&train, None, &tsf_opts()).unwrap();
    let acc = accuracy(&mut model, &test);
    assert!(acc > 0.95, "{acc}");
    // The same windows read channel-major put the step in every "channel": no longer a
    // clean signal of one channel, and the model trained time-major does not transfer.
    let mut transposed = WindowSet::new(N, channels);
    for i in 0..test.len() {
        let w = test.window(i);
        let t: Vec<f32> = (0..N * channels).map(|k| w[(k % N) * channels + k / N]).collect();
        transposed.push(&t, test.labels[i]);
    }
    let acc_t = accuracy(&mut model, &transposed);
    assert!(acc_t < acc - 0.1, "time-major {acc}, transposed {acc_t}");
}

#[test]
fn both_models_learn_three_classes() {
    // Class k: sine of amplitude 1.5 in channel k.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut make = |count: usize| {
        let mut set = MultiSet { n: N, channels: C, class_names: vec!["a".into(), "b".into(), "c".into()], ..Default::default() };
        for i in 0..count {
            let label = i % 3;
            let phase = rng.random::<f32>() * std::f32::consts::TAU;
            for t in 0..N {
                for c in 0..C {
                    let s = if c == label { 1.5 * (t as f32 * 0.4 + phase).sin() } else { 0.0 };
                    set.data.push(s + noise(&mut rng));
                }
            }
            set.labels.push(label);
        }
        set
    };
    let (train, test) = (make(150), make(150));
    let w = vec![1.0; 3];
    let forest = tsf::train_multiclass(&train, &w, &tsf_opts()).unwrap();
    let rocket = minirocket::train_multiclass(&train, &w, &rocket_opts()).unwrap();
    let acc_f = (0..test.len()).filter(|&i| forest.predict_class(test.window(i)).unwrap() == test.labels[i]).count();
    let predicted = rocket.predict_classes(&test.data, test.len()).unwrap();
    let acc_r = predicted.iter().zip(&test.labels).filter(|(p, t)| p == t).count();
    assert!(acc_f >= 140 && acc_r >= 140, "tsf {acc_f}/150, minirocket {acc_r}/150");
    for (i, &p) in predicted.iter().enumerate().take(10) {
        assert_eq!(rocket.predict_class(test.window(i)).unwrap(), p, "batch and single agree");
    }
    // Three classes cannot serve the binary trait.
    let (mut forest, mut rocket) = (forest, rocket);
    assert!(matches!(forest.predict_proba(test.window(0)), Err(ModelError::Invalid { .. })));
    assert!(matches!(rocket.predict_proba(test.window(0)), Err(ModelError::Invalid { .. })));
}

fn probabilities(model: &mut dyn Classifier, set: &WindowSet) -> Vec<[f32; 2]> {
    (0..set.len()).map(|i| model.predict_proba(set.window(i)).unwrap()).collect()
}

#[test]
fn save_load_round_trip_and_determinism() {
    let (train, test) = (amplitude_set(120, 1, false), amplitude_set(40, 2, false));
    let dir = tempfile::tempdir().unwrap();

    let mut a = tsf::train(&train, None, &tsf_opts()).unwrap();
    let mut again = tsf::train(&train, None, &tsf_opts()).unwrap();
    assert_eq!(a, again, "tsf is deterministic for a seed");
    let mut other = tsf::train(&train, None, &TrainOptions { seed: 8, ..tsf_opts() }).unwrap();
    assert_ne!(a, other);
    a.save(dir.path()).unwrap();
    let mut loaded = tsf::load(dir.path()).unwrap();
    assert_eq!(probabilities(&mut a, &test), probabilities(&mut loaded, &test));
    assert_eq!(probabilities(&mut a, &test), probabilities(&mut again, &test));
    let _ = probabilities(&mut other, &test);

    let mut m = minirocket::train(&train, None, &rocket_opts()).unwrap();
    let again = minirocket::train(&train, None, &rocket_opts()).unwrap();
    assert_eq!(m, again, "minirocket is deterministic for a seed");
    assert_ne!(m, minirocket::train(&train, None, &TrainOptions { seed: 8, ..rocket_opts() }).unwrap());
    m.save(dir.path()).unwrap();
    let mut loaded = minirocket::load(dir.path()).unwrap();
    assert_eq!(loaded, m);
    assert_eq!(probabilities(&mut m, &test), probabilities(&mut loaded, &test));
    assert!(probabilities(&mut m, &test).iter().all(|p| (p[0] + p[1] - 1.0).abs() < 1e-6 && p[1] > 0.0 && p[1] < 1.0));
}

/// Rewrites one field of a saved model file.
fn edit(path: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, v.to_string()).unwrap();
}

#[test]
fn bad_files_and_bad_windows_are_clear_errors() {
    let train = amplitude_set(60, 1, false);
    let mut forest = tsf::train(&train, None, &TrainOptions { trees: 3, ..tsf_opts() }).unwrap();
    let mut rocket = minirocket::train(&train, None, &TrainOptions { minirocket_features: 84, ..rocket_opts() }).unwrap();
    let models: [&mut dyn Classifier; 2] = [&mut forest, &mut rocket];
    for model in models {
        let name = model.name().to_string();
        let file = if name == "tsf" { tsf::FILE } else { minirocket::FILE };
        let load = |dir: &Path| -> Result<(), ModelError> { if name == "tsf" { tsf::load(dir).map(|_| ()) } else { minirocket::load(dir).map(|_| ()) } };
        // Windows.
        let mut w = train.window(0).to_vec();
        w[17] = f32::NAN;
        assert!(matches!(model.predict_proba(&w), Err(ModelError::NonFinite { index: 17, .. })), "{name}");
        assert!(matches!(model.predict_proba(&w[..10]), Err(ModelError::Shape { got: 10, .. })), "{name}");
        // Files.
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(load(dir.path()), Err(ModelError::Io { .. })), "{name}: missing file");
        model.save(dir.path()).unwrap();
        load(dir.path()).unwrap();
        let path = dir.path().join(file);
        let good = std::fs::read_to_string(&path).unwrap();

        edit(&path, |v| v["version"] = 2.into());
        let e = load(dir.path()).unwrap_err();
        assert!(matches!(e, ModelError::Version { found: 2, expected: 1, .. }), "{name}: {e}");

        std::fs::write(&path, &good[..good.len() / 2]).unwrap();
        let e = load(dir.path()).unwrap_err();
        assert!(matches!(&e, ModelError::Invalid { what, .. } if what.contains("corrupt")), "{name}: {e}");

        std::fs::write(&path, &good).unwrap();
        edit(&path, |v| v["format"] = "diverwatch-other".into());
        let e = load(dir.path()).unwrap_err();
        assert!(e.to_string().contains("diverwatch-other"), "{name}: {e}");

        std::fs::write(&path, &good).unwrap();
        if name == "tsf" {
            // A child index past the end must not make prediction panic later.
            edit(&path, |v| {
                let nodes = v["trees"][0]["nodes"].as_array_mut().unwrap();
                let split = nodes.iter_mut().find(|n| n.get("s").is_some()).unwrap();
                split["s"]["l"] = 1_000_000.into();
            });
        } else {
            edit(&path, |v| {
                v["coef"].as_array_mut().unwrap().pop();
            });
        }
        let e = load(dir.path()).unwrap_err();
        assert!(matches!(&e, ModelError::Invalid { what, .. } if what.contains("inconsistent")), "{name}: {e}");
    }
}

#[test]
fn bad_training_sets_are_refused() {
    let opts = TrainOptions { trees: 2, minirocket_features: 84, ..Default::default() };
    let mut one_class = amplitude_set(10, 1, false);
    one_class.labels.iter_mut().for_each(|l| *l = 1);
    let mut nan = amplitude_set(10, 1, false);
    nan.data[5] = f32::INFINITY;
    let mut short = WindowSet::new(5, 1);
    short.push(&[0.0; 5], 0);
    short.push(&[1.0; 5], 1);
    for (set, what) in [(WindowSet::new(N, C), "no training"), (one_class, "fewer than two"), (nan, "non-finite")] {
        let e = tsf::train(&set, None, &opts).unwrap_err();
        assert!(e.to_string().contains(what), "tsf: {e}");
        let e = minirocket::train(&set, None, &opts).unwrap_err();
        assert!(e.to_string().contains(what), "minirocket: {e}");
    }
    let e = minirocket::train(&short, None, &opts).unwrap_err();
    assert!(e.to_string().contains("at least 9"), "{e}");
    let e = tsf::train(&amplitude_set(10, 1, false), Some(&WindowSet::new(N, 4)), &opts).unwrap_err();
    assert!(e.to_string().contains("validation"), "{e}");
    let e = tsf::train(&amplitude_set(10, 1, false), None, &TrainOptions { class_weights: [0.0, 1.0], ..opts.clone() }).unwrap_err();
    assert!(e.to_string().contains("class weights"), "{e}");
}

/// Balanced class weights raise the recall of a rare class on an overlapping problem.
#[test]
fn minirocket_class_weights_raise_the_rare_class_recall() {
    let make = |count: usize, seed: u64| {
        // Blurred classes (class 0 amplitude 1.2), and 1 of 6 class-0 windows kept.
        let mut set = amplitude_set_with(count, seed, false, 1.2);
        let mut out = WindowSet::new(N, C);
        let mut zeros = 0;
        for i in 0..set.len() {
            if set.labels[i] == 0 {
                zeros += 1;
                if zeros % 6 != 0 {
                    continue;
                }
            }
            out.push(set.window(i), set.labels[i]);
        }
        set = out;
        set
    };
    let (train, test) = (make(400, 21), make(2000, 22));
    let recall0 = |model: &mut dyn Classifier| {
        let zeros: Vec<usize> = (0..test.len()).filter(|&i| test.labels[i] == 0).collect();
        zeros.iter().filter(|&&i| model.predict_proba(test.window(i)).unwrap()[0] > 0.5).count() as f64 / zeros.len() as f64
    };
    let mut plain = minirocket::train(&train, None, &rocket_opts()).unwrap();
    let weights = train.class_weights();
    let mut weighted = minirocket::train(&train, None, &TrainOptions { class_weights: weights, ..rocket_opts() }).unwrap();
    let (r_plain, r_weighted) = (recall0(&mut plain), recall0(&mut weighted));
    eprintln!("recall of the rare class: plain {r_plain}, weighted {r_weighted}");
    assert!(r_plain < 0.9, "the problem must be hard enough to show the weights: {r_plain}");
    assert!(r_weighted > r_plain + 0.05, "plain {r_plain}, weighted {r_weighted}");
}

/// `DIVERWATCH_UEA_DIR=dir cargo test --release -p diverwatch-models --test native -- --ignored`
/// (scripts/uea_compare.sh does it): the BasicMotions figures of the native models, or those
/// of the problem named by DIVERWATCH_UEA_PROBLEM.
#[test]
#[ignore = "needs DIVERWATCH_UEA_DIR with BasicMotions_TRAIN.ts and BasicMotions_TEST.ts"]
fn uea_basicmotions() {
    let dir = std::env::var("DIVERWATCH_UEA_DIR").expect("DIVERWATCH_UEA_DIR names the directory of BasicMotions_*.ts");
    let json = match std::env::var("DIVERWATCH_UEA_PROBLEM") {
        Ok(problem) => diverwatch_models::uea::compare_problem(Path::new(&dir), &problem),
        Err(_) => diverwatch_models::uea::compare_basicmotions(Path::new(&dir)),
    }
    .unwrap();
    println!("DIVERWATCH_UEA_JSON {json}");
}
