//! The classifier zoo behind one name: train any of the seven, save it with its card, and load
//! it back through its serving path (ONNX Runtime for the networks, native Rust otherwise).

use anyhow::{Context, Result, bail};
use diverwatch_models::{Classifier, EpochReport, LoadedModel, ModelCard, TrainOptions, WindowSet, minirocket, tsf};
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

/// As [`load_model`], a network's graph handed to ONNX Runtime in `graph` form.
pub fn load_model_with(dir: &Path, graph: OnnxGraph) -> Result<LoadedModel> {
    let card = ModelCard::load(dir)?;
    let classifier =
        load_files_with(&card.model, dir, card.n, card.layout.channels(), graph).with_context(|| format!("cannot load model {}", dir.display()))?;
    Ok(LoadedModel::new(card, classifier))
}
