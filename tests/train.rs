//! `diverwatch dataset`, `train`, `score` and `bench` end to end, on a small synthetic dataset.

mod support;
use sha2::Digest;
use std::path::Path;
use support::*;

fn dataset(dir: &std::path::Path) -> std::path::PathBuf {
    let data = dir.join("data.mcap");
    diverwatch_ok(&["dataset", "--recordings", "4", "--divers", "2", "--duration", "40", "--seed", "500", "--stride", "5", "--out", path_str(&data)]);
    data
}

#[test]
fn train_saves_a_card_that_score_and_the_serving_path_use() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let model = dir.path().join("tsf");
    let out = diverwatch_ok(&["train", "--model", "tsf", "--trees", "20", "--layout", "trans", "--data", path_str(&data), "--out", path_str(&model)]);
    assert!(out.contains("SYNTHETIC"), "{out}");
    let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(model.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["model"], "tsf");
    assert_eq!(card["layout"], "trans");
    assert_eq!(card["n"], 50);
    assert_eq!(card["channels"].as_array().unwrap().len(), 33);
    assert_eq!(card["normalization"]["mean"].as_array().unwrap().len(), 33);
    assert_eq!(card["training"]["synthetic"], true);
    assert!(card["training"]["split"].as_str().unwrap().starts_with("by diver"));
    assert!(card["metrics"]["validation_balanced_accuracy"].as_f64().unwrap() > 0.0);
    let score = diverwatch_ok(&["score", "--model", path_str(&model), "--data", path_str(&data)]);
    assert!(score.contains("balanced accuracy"), "{score}");

    // A network: ONNX through ONNX Runtime; its card says which backend trained it.
    let cnn = dir.path().join("cnn");
    diverwatch_ok(&[
        "train",
        "--model",
        "cnn",
        "--epochs",
        "2",
        "--patience",
        "0",
        "--layout",
        "rot",
        "--backend",
        "flex",
        "--data",
        path_str(&data),
        "--out",
        path_str(&cnn),
    ]);
    assert!(cnn.join("model.onnx").exists());
    let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(cnn.join("card.json")).unwrap()).unwrap();
    let hyper = &card["hyperparameters"];
    assert_eq!(hyper["backend"], "flex");
    // Which epochs ran and which was kept: with no patience, every epoch.
    assert_eq!(hyper["patience"], 0);
    assert_eq!(hyper["epochs_run"]["train_run"], 2, "{hyper}");
    assert!((1..=2).contains(&hyper["epochs_run"]["train_kept"].as_u64().unwrap()), "{hyper}");
    assert_eq!(hyper["epochs_run"]["pretrain_run"], 0, "{hyper}");
    diverwatch_ok(&["score", "--model", path_str(&cnn), "--data", path_str(&data)]);

    // The transformer's card counts its pre-training epochs too.
    let tst = dir.path().join("transformer");
    let args = [
        "--pretrain-epochs",
        "2",
        "--epochs",
        "1",
        "--patience",
        "0",
        "--learning-rate",
        "3e-4",
        "--layout",
        "trans",
        "--data",
        path_str(&data),
        "--out",
        path_str(&tst),
    ];
    diverwatch_ok(&[&["train", "--model", "transformer"][..], &args].concat());
    let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(tst.join("card.json")).unwrap()).unwrap();
    let run = &card["hyperparameters"]["epochs_run"];
    assert_eq!((&run["pretrain_run"], &run["train_run"], &run["train_kept"]), (&2.into(), &1.into(), &1.into()), "{run}");
    assert!((1..=2).contains(&run["pretrain_kept"].as_u64().unwrap()), "{run}");
    assert_eq!(card["hyperparameters"]["learning_rate"], 3e-4);
    assert_eq!(hyper["learning_rate"], 1e-3, "the default, when the flag is left out");
    // A card without a network has no epochs (the forest above).
    let forest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(model.join("card.json")).unwrap()).unwrap();
    assert!(forest["hyperparameters"].get("epochs_run").is_none() && forest["hyperparameters"].get("patience").is_none(), "{forest}");
}

#[test]
fn backends_that_do_not_exist_or_are_not_built_in_are_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    // The dataset need not exist: the backend is checked first.
    let data = dir.path().join("none.mcap");
    let e = diverwatch_err(&["train", "--model", "cnn", "--backend", "tch", "--data", path_str(&data), "--out", path_str(&out)]);
    assert!(e.contains("--backend") && e.contains("unknown backend 'tch'"), "{e}");
    let e = diverwatch_err(&["bench-train", "--backends", "cuda:x"]);
    assert!(e.contains("cuda:x") && e.contains("number"), "{e}");
    if !cfg!(feature = "cuda") {
        let e = diverwatch_err(&["lift", "train", "--backend", "cuda", "--data", path_str(&data), "--out", path_str(&out)]);
        assert!(e.contains("backend cuda") && e.contains("--features cuda"), "{e}");
    }
    // So is the learning rate, naming the flag and the value.
    for lr in ["0", "-1e-3", "nan", "2"] {
        let flag = format!("--learning-rate={lr}");
        let e = diverwatch_err(&["train", "--model", "cnn", &flag, "--data", path_str(&data), "--out", path_str(&out)]);
        assert!(e.contains("--learning-rate") && e.contains(&format!("got {}", lr.parse::<f64>().unwrap())), "{e}");
        let e = diverwatch_err(&["bench", "--models", "cnn", &flag, "--data", path_str(&data)]);
        assert!(e.contains("--learning-rate"), "{e}");
    }
    let e = diverwatch_err(&["bench-train", "--models", "resnet"]);
    assert!(e.contains("unknown network 'resnet'") && e.contains("lifterC"), "{e}");
    assert!(!out.exists(), "nothing is written for a refused run");
}

#[test]
fn bench_train_times_every_networks_epochs_on_synthetic_data() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("epochs.json");
    let out = diverwatch_ok(&[
        "bench-train",
        "--models",
        "cnn_cw,transformer,lifter16",
        "--backends",
        "flex",
        "--windows",
        "96",
        "--n",
        "20",
        "--channels",
        "6",
        "--clips",
        "96",
        "--epochs",
        "2",
        "--json",
        path_str(&json),
    ]);
    assert!(out.contains("SYNTHETIC"), "{out}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["synthetic"], true);
    let rows = report["rows"].as_array().unwrap();
    let phases: Vec<(String, String)> = rows.iter().map(|r| (r["model"].as_str().unwrap().into(), r["phase"].as_str().unwrap().into())).collect();
    let want = [("cnn_cw", "train"), ("transformer", "pretrain"), ("transformer", "train"), ("lifter16", "train")];
    assert_eq!(phases, want.map(|(m, p)| (m.to_string(), p.to_string())));
    for r in rows {
        assert_eq!(r["backend"], "flex");
        assert_eq!(r["items"], 96);
        let epochs = r["epoch_seconds"].as_array().unwrap();
        assert_eq!(epochs.len(), 2, "{r}");
        assert!(epochs.iter().all(|s| s.as_f64().unwrap() > 0.0), "{r}");
        assert!(r["parameters"].as_u64().unwrap() > 100, "{r}");
    }
    // The wider lifter has more parameters than a narrower one.
    let narrow = rows[3]["parameters"].as_u64().unwrap();
    diverwatch_ok(&["bench-train", "--models", "lifter32", "--backends", "flex", "--clips", "8", "--epochs", "1", "--json", path_str(&json)]);
    let wide: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(wide["rows"][0]["parameters"].as_u64().unwrap() > narrow);
}

#[test]
fn a_limbs_span_dataset_trains_limbs_span_and_the_limbs_it_holds() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("span.mcap");
    let out = diverwatch_ok(&[
        "dataset",
        "--recordings",
        "4",
        "--divers",
        "2",
        "--duration",
        "40",
        "--seed",
        "500",
        "--stride",
        "5",
        "--layout",
        "limbs_span",
        "--out",
        path_str(&data),
    ]);
    assert!(out.contains("windows of 50 x 56"), "{out}");
    for (layout, channels, last) in [("limbs_span", 56, "span10.right_ankle"), ("limbs", 48, "posture.right_ankle.z")] {
        let model = dir.path().join(layout);
        diverwatch_ok(&["train", "--model", "tsf", "--trees", "10", "--layout", layout, "--data", path_str(&data), "--out", path_str(&model)]);
        let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(model.join("card.json")).unwrap()).unwrap();
        assert_eq!(card["layout"], layout);
        let names = card["channels"].as_array().unwrap();
        assert_eq!((names.len(), names[channels - 1].as_str()), (channels, Some(last)));
    }
    // A layout without the long spans cannot train one with them.
    let e = diverwatch_err(&[
        "train",
        "--model",
        "tsf",
        "--layout",
        "limbs_span",
        "--data",
        path_str(&dataset(dir.path())),
        "--out",
        path_str(&dir.path().join("x")),
    ]);
    assert!(e.contains("do not contain the limbs_span channels: recompute it with --layout limbs_span"), "{e}");
}

#[test]
fn bad_models_and_layouts_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let model = dir.path().join("m");
    let d = path_str(&data);
    let e = diverwatch_err(&["train", "--model", "resnet", "--data", d, "--out", path_str(&model)]);
    assert!(e.contains("unknown model `resnet`") && e.contains("minirocket"), "{e}");
    let e = diverwatch_err(&["train", "--model", "tsf", "--layout", "euler", "--data", d, "--out", path_str(&model)]);
    assert!(e.contains("unknown feature layout"), "{e}");

    // A trans-only dataset cannot train a rot model.
    let dive = dir.path().join("dive.mcap");
    let trans = dir.path().join("trans.mcap");
    diverwatch_ok(&["simulate", "--seed", "9", "--duration", "30", "--out", path_str(&dive)]);
    diverwatch_ok(&["features", "--in", path_str(&dive), "--layout", "trans", "--out", path_str(&trans)]);
    let e = diverwatch_err(&["train", "--model", "tsf", "--layout", "rot", "--data", path_str(&trans), "--out", path_str(&model)]);
    assert!(e.contains("do not contain the rot channels") && e.contains("--layout rot or both or cues or limbs or limbs_span"), "{e}");

    // A model of another format version, or with a corrupt network, is refused by score.
    diverwatch_ok(&["train", "--model", "cnn", "--epochs", "1", "--data", d, "--out", path_str(&model)]);
    let card_path = model.join("card.json");
    let card = std::fs::read_to_string(&card_path).unwrap();
    std::fs::write(&card_path, card.replace("\"format_version\": 1", "\"format_version\": 99")).unwrap();
    let e = diverwatch_err(&["score", "--model", path_str(&model), "--data", d]);
    assert!(e.contains("format version 99"), "{e}");
    std::fs::write(&card_path, &card).unwrap();
    std::fs::write(model.join("model.onnx"), b"not a protobuf at all").unwrap();
    let e = diverwatch_err(&["score", "--model", path_str(&model), "--data", d]);
    assert!(e.contains("model.onnx") || e.contains("ONNX"), "{e}");
    // A trans model refuses a rot-only dataset.
    let rot = dir.path().join("rot.mcap");
    diverwatch_ok(&["features", "--in", path_str(&dive), "--layout", "rot", "--out", path_str(&rot)]);
    let tsf = dir.path().join("tsf");
    diverwatch_ok(&["train", "--model", "tsf", "--trees", "5", "--data", d, "--out", path_str(&tsf)]);
    let e = diverwatch_err(&["score", "--model", path_str(&tsf), "--data", path_str(&rot)]);
    assert!(e.contains("expects 50 x 33 (trans) windows but got 50 x 3 (rot)"), "{e}");
}

#[test]
fn quick_bench_prints_the_table_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let json = dir.path().join("bench.json");
    let out = diverwatch_ok(&["bench", "--data", path_str(&data), "--models", "tsf,cnn", "--layouts", "trans", "--quick", "--json", path_str(&json)]);
    assert!(out.contains("tsf") && out.contains("cnn") && out.contains("SYNTHETIC"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        let acc = r["accuracy"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&acc));
        assert!(r["inference_ms_median"].as_f64().unwrap() > 0.0);
        assert!(r["test_windows"].as_u64().unwrap() > 0);
    }
    assert_eq!(rows[0]["paper_accuracy"], 90.13);
    // The network's row says how far its training went (--quick: at most 5 epochs).
    assert!(rows[0].get("epochs").is_none(), "{}", rows[0]);
    let epochs = &rows[1]["epochs"];
    let (run, kept) = (epochs["train_run"].as_u64().unwrap(), epochs["train_kept"].as_u64().unwrap());
    assert!((1..=5).contains(&run) && (1..=run).contains(&kept), "{epochs}");
}

/// `bench-chain` runs the shipped model's chain in both graph forms side by side and reports
/// every stage of each (figures are the benchmark's to print, not the test's to judge).
#[test]
fn bench_chain_times_both_graph_forms_side_by_side() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("chain.json");
    let out = diverwatch_ok(&["bench-chain", "--duration", "20", "--graph", "height-one", "--graph", "exported", "--json", path_str(&json)]);
    assert!(out.contains("SYNTHETIC") && out.contains("height-one graph") && out.contains("exported graph"), "{out}");
    assert!(out.contains("total median, height-one / exported:"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["frames_and_divers"].as_u64().unwrap() > 300, "{v}");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.iter().map(|r| r["graph"].as_str().unwrap()).collect::<Vec<_>>(), ["height-one", "exported"]);
    for r in runs {
        let stages = r["stages"].as_array().unwrap();
        assert_eq!(stages.len(), 4, "{r}");
        assert!(stages.iter().all(|s| s["median_ms"].as_f64().is_some_and(|m| m.is_finite() && m > 0.0)), "{r}");
    }
    let e = diverwatch_err(&["bench-chain", "--graph", "nchw"]);
    assert!(e.contains("nchw") && e.contains("height-one"), "{e}");
}

/// Issue 16, item 4: the split exported for aeon is the bench's own (the same test windows),
/// reads back as a `.ts` problem, and our side of the comparison runs on it.
#[test]
fn the_exported_split_is_the_benchs_and_the_comparison_runs_on_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let ts = dir.path().join("ts");
    let out = diverwatch_ok(&["bench", "--data", path_str(&data), "--layouts", "trans", "--export-ts", path_str(&ts)]);
    assert!(out.contains("DiverSimTrans_TRAIN.ts") && out.contains("SYNTHETIC"), "{out}");
    let train = diverwatch_models::uea::read_ts(&ts.join("DiverSimTrans_TRAIN.ts")).unwrap();
    let test = diverwatch_models::uea::read_ts(&ts.join("DiverSimTrans_TEST.ts")).unwrap();
    assert_eq!((train.n, train.channels, test.n, test.channels), (50, 33, 50, 33));
    assert_eq!(train.class_names, ["not_swimming", "swimming"]);
    for set in [&train, &test] {
        assert!(set.labels.contains(&0) && set.labels.contains(&1), "both classes in each part");
    }
    let bench = diverwatch_ok(&["bench", "--data", path_str(&data), "--models", "tsf", "--layouts", "trans", "--quick"]);
    let counts = bench.lines().find(|l| l.contains("trans layout:")).unwrap_or_else(|| panic!("{bench}"));
    assert!(counts.contains(&format!("/ {} test windows", test.len())), "the bench's split: {counts}; exported test: {}", test.len());
    let json = diverwatch_ok(&["bench", "--uea", path_str(&ts), "--problem", "DiverSimTrans"]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    for model in ["tsf", "minirocket"] {
        let acc = v[model]["accuracy"].as_f64().unwrap();
        assert!(acc > 0.5 && acc <= 1.0, "{model}: {v}");
    }
    let err = diverwatch_err(&["bench", "--uea", path_str(&ts), "--problem", "Nope"]);
    assert!(err.contains("Nope_TRAIN.ts"), "{err}");
}

#[test]
fn a_lifted_cues_dataset_trains_any_layout_and_the_card_names_its_pose_source() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("lifted.mcap");
    let lifter_dir = repo("models/default/lifter-causal");
    let lifter = path_str(&lifter_dir);
    diverwatch_ok(&[
        "dataset",
        "--scenario",
        "trials",
        "--recordings",
        "3",
        "--divers",
        "2",
        "--duration",
        "40",
        "--seed",
        "600",
        "--stride",
        "5",
        "--layout",
        "cues",
        "--lifter",
        lifter,
        "--out",
        path_str(&data),
    ]);
    let info = diverwatch_ok(&["inspect", path_str(&data)]);
    assert!(info.contains(r#""layout":"cues""#) && info.contains(r#""source":"lifted""#), "{info}");
    // The dataset names its lifter by the SHA-256 of its ONNX file, and the swap guard it ran.
    let onnx = std::fs::read(Path::new(lifter).join("model.onnx")).unwrap();
    let sha = hex::encode(sha2::Sha256::digest(&onnx));
    assert!(info.contains(&format!(r#""sha256":"{sha}","swap_guard":true"#)), "{info}");
    // The paper's trans channels are a block of cues: a trans model trains from it.
    for layout in ["trans", "cues"] {
        let model = dir.path().join(layout);
        diverwatch_ok(&["train", "--model", "tsf", "--trees", "10", "--layout", layout, "--data", path_str(&data), "--out", path_str(&model)]);
        let card: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(model.join("card.json")).unwrap()).unwrap();
        assert_eq!(card["layout"], layout);
        assert_eq!(card["training"]["pose_sources"], serde_json::json!(["lifted"]), "{}", card["training"]);
        assert_eq!(
            card["training"]["lifters"],
            serde_json::json!([{ "model": lifter, "sha256": sha, "swap_guard": true, "edge_padding": true }]),
            "{}",
            card["training"]
        );
        diverwatch_ok(&["score", "--model", path_str(&model), "--data", path_str(&data)]);
    }
    // Fed by another lifter, the camera path says so (and not by the one it was trained on).
    let trans = dir.path().join("trans");
    let eval = |with: &str| {
        let out = diverwatch(&["eval", "--dives", "1", "--divers", "1", "--duration", "30", "--model", path_str(&trans), "--lifter", with]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let centred_dir = repo("models/default/lifter-centred");
    let centred = path_str(&centred_dir);
    let err = eval(centred);
    assert!(
        err.contains(&format!("trained on poses lifted by {lifter} (sha256 {})", &sha[..12])) && err.contains(&format!("fed poses lifted by {centred}")),
        "{err}"
    );
    assert!(!eval(lifter).contains("lifted by"), "the lifter it was trained on");
    // A cues model is not in a both dataset.
    let both = dataset(dir.path());
    let err =
        diverwatch_err(&["train", "--model", "tsf", "--trees", "10", "--layout", "cues", "--data", path_str(&both), "--out", path_str(&dir.path().join("x"))]);
    assert!(err.contains("do not contain the cues channels"), "{err}");
}

/// `train --split-seed`: training seeds compared on one split; `calibrate` takes the card's
/// split seed, and a dataset that does not reproduce the split is refused.
#[test]
fn training_seeds_share_a_split_seed_and_calibrate_finds_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let card_of = |m: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(m.join("card.json")).unwrap()).unwrap() };
    let train = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let args = ["train", "--model", "cnn", "--epochs", "1", "--layout", "trans", "--data", path_str(&data), "--out", path_str(&out)];
        diverwatch_ok(&[&args[..], extra].concat());
        out
    };
    let seed0 = train("seed0", &["--seed", "0"]);
    let seed5 = train("seed5", &["--seed", "5"]);
    let seed5_split0 = train("seed5-split0", &["--seed", "5", "--split-seed", "0"]);
    let (c0, c5, c50) = (card_of(&seed0), card_of(&seed5), card_of(&seed5_split0));
    // The same divers in validation as seed 0's, whatever the training seed.
    assert_eq!(c50["training"]["split"], c0["training"]["split"]);
    assert_eq!(c50["training"]["validation_windows"], c0["training"]["validation_windows"]);
    assert_eq!(c50["normalization"], c0["normalization"]);
    assert_eq!((&c50["training"]["seed"], &c50["training"]["split_seed"]), (&5.into(), &0.into()));
    // Without the flag the training seed splits, and the card says nothing more.
    assert!(c0["training"].get("split_seed").is_none() && c5["training"].get("split_seed").is_none());
    assert_ne!(c5["normalization"], c0["normalization"], "seed 5 should split the 8 divers otherwise");
    // calibrate reproduces the split from the card's split seed.
    let out = diverwatch_ok(&["calibrate", "--model", path_str(&seed5_split0), "--data", path_str(&data)]);
    assert!(out.contains("temperature"), "{out}");
    assert!(card_of(&seed5_split0)["calibration"]["temperature"].as_f64().unwrap() > 0.0);
    // Other data than the model's is refused, naming what does not match.
    let other = dir.path().join("other.mcap");
    diverwatch_ok(&["dataset", "--recordings", "3", "--divers", "2", "--duration", "40", "--seed", "900", "--stride", "5", "--out", path_str(&other)]);
    let err = diverwatch_err(&["calibrate", "--model", path_str(&seed5_split0), "--data", path_str(&other)]);
    assert!(err.contains("does not reproduce the model's training split"), "{err}");
}
