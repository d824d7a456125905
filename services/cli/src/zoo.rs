//! The classifier zoo behind one name: train any of the seven, save it with its card, and load
//! it back through its serving path (ONNX Runtime for the networks, native Rust otherwise).

use anyhow::{Context, Result, bail};
use diverwatch_models::{Classifier, EnsembleFile, EpochReport, LoadedModel, ModelCard, TrainOptions, WindowSet, minirocket, tsf};
use diverwatch_nn::OnnxGraph;
use std::path::Path;

/// Every classifier, in the order of the paper's Table 1, then MiniRocket.
pub const MODELS: [&str; 7] = ["tsf", "cnn", "cnn_cw", "cnn_lstm_dn", "cnn_lstm_lw", "transformer", "minirocket"];

/// Checks a model name, listing the valid ones.
pub fn check_name(name: &str) -> Result<()> {
    if !MODELS.contains(&name) {
        bail!("unknown model `{name}`: expected one of {}", MODELS.join(", "));
    }
    Ok(())
}

/// Trains `name` on normalised windows.
pub fn train(name: &str, train: &WindowSet, validation: &WindowSet, opts: &TrainOptions, on_epoch: &mut dyn FnMut(EpochReport)) -> Result<Box<dyn Classifier>> {
    check_name(name)?;
    Ok(match name {
        "tsf" => Box::new(tsf::train(train, Some(validation), opts)?),
        "minirocket" => Box::new(minirocket::train(train, Some(validation), opts)?),
        net => Box::new(diverwatch_nn::train(net, train, validation, opts, on_epoch)?),
    })
}

/// Loads the model files in `dir` for the architecture `name`, through the serving path.
pub fn load_files(name: &str, dir: &Path, n: usize, channels: usize) -> Result<Box<dyn Classifier>> {
    load_files_with(name, dir, n, channels, OnnxGraph::default())
}

/// As [`load_files`], a network's graph handed to ONNX Runtime in `graph` form.
pub fn load_files_with(name: &str, dir: &Path, n: usize, channels: usize, graph: OnnxGraph) -> Result<Box<dyn Classifier>> {
    check_name(name)?;
    Ok(match name {
        "tsf" => Box::new(tsf::load(dir)?),
        "minirocket" => Box::new(minirocket::load(dir)?),
        _ => Box::new(diverwatch_nn::OnnxClassifier::load_graph(dir, n, channels, 1, graph)?),
    })
}

/// Loads a model directory written by `diverwatch train`, through its serving path.
pub fn load_model(dir: &Path) -> Result<LoadedModel> {
    load_model_with(dir, OnnxGraph::default())
}

/// As [`load_model`], a network's graph handed to ONNX Runtime in `graph` form. A directory
/// with an `ensemble.json` loads its members, each from its own directory, as one model.
pub fn load_model_with(dir: &Path, graph: OnnxGraph) -> Result<LoadedModel> {
    let Some(ensemble) = EnsembleFile::read(dir)? else { return load_one(dir, graph) };
    let mut members = Vec::with_capacity(ensemble.members.len());
    for (i, member) in ensemble.member_dirs(dir).iter().enumerate() {
        // Refused here, before loading, and not left to LoadedModel::ensemble: an ensemble that
        // lists itself (or one that lists it) would otherwise recurse without end.
        if member.join(diverwatch_models::loaded::ENSEMBLE_FILE).exists() {
            bail!("ensemble {}: member {} ({}) is an ensemble itself: list its members instead", dir.display(), i + 1, member.display());
        }
        members.push(load_one(member, graph).with_context(|| format!("ensemble {}: member {}", dir.display(), i + 1))?);
    }
    LoadedModel::ensemble(members).with_context(|| format!("ensemble {}", dir.display()))
}

fn load_one(dir: &Path, graph: OnnxGraph) -> Result<LoadedModel> {
    let card = ModelCard::load(dir)?;
    let classifier =
        load_files_with(&card.model, dir, card.n, card.layout.channels(), graph).with_context(|| format!("cannot load model {}", dir.display()))?;
    Ok(LoadedModel::new(card, classifier))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use diverwatch_models::loaded::ENSEMBLE_FILE;
    use std::path::PathBuf;

    fn shipped(name: &str) -> PathBuf {
        Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("models/default").join(name)
    }

    fn ensemble_dir(members: &[PathBuf]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let file = serde_json::json!({ "format_version": 1, "members": members });
        std::fs::write(dir.path().join(ENSEMBLE_FILE), file.to_string()).unwrap();
        dir
    }

    #[test]
    fn an_ensemble_directory_loads_its_members_through_the_serving_path() {
        // Two copies of the shipped model: the ensemble answers what the model answers, window
        // by window (the mean of equal log-odds) and in turn.
        let limbs = shipped("cnn_cw-limbs");
        let dir = ensemble_dir(&[limbs.clone(), limbs.clone()]);
        let mut pair = load_model(dir.path()).unwrap();
        let mut one = load_model(&limbs).unwrap();
        assert_eq!((pair.members(), one.members()), (2, 1));
        assert_eq!(pair.member_cards().count(), 2);
        let window: Vec<f32> = (0..pair.card.n * pair.card.layout.channels()).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.5).collect();
        let (p, q) = (pair.predict_raw(&window).unwrap(), one.predict_raw(&window).unwrap());
        assert!((p[0] - q[0]).abs() < 1e-5, "{p:?} against {q:?}");
        for end_ns in [0, 100_000_000, 200_000_000] {
            assert_eq!(pair.predict_window(&window, end_ns).unwrap(), one.predict_window(&window, end_ns).unwrap());
        }
    }

    #[test]
    fn an_ensemble_of_models_that_read_other_windows_or_of_ensembles_is_refused() {
        let err = |dir: &Path| format!("{:#}", load_model(dir).err().unwrap());
        let mixed = ensemble_dir(&[shipped("cnn_cw-limbs"), shipped("cnn_cw-cues")]);
        let e = err(mixed.path());
        assert!(e.contains("member 2") && e.contains("layout cues against member 1's limbs"), "{e}");
        let missing = ensemble_dir(&[shipped("cnn_cw-limbs"), shipped("no-such-model")]);
        let e = err(missing.path());
        assert!(e.contains("member 2") && e.contains("no-such-model"), "{e}");
        let inner = ensemble_dir(&[shipped("cnn_cw-limbs"), shipped("cnn_cw-limbs")]);
        let nested = ensemble_dir(&[shipped("cnn_cw-limbs"), inner.path().to_path_buf()]);
        let e = err(nested.path());
        assert!(e.contains("member 2") && e.contains("is an ensemble itself"), "{e}");
    }
}
