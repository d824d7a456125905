//! The burn device behind a [`TrainBackend`]: what `train`, `bench`, `bench-train` and
//! `lift train` run on. A backend that this binary was built without, or whose device does not
//! answer (CUDA with no GPU or driver), is an error naming what is missing, before any training.

use burn::tensor::{Device, Tensor, TensorData};
use diverwatch_models::ModelError;
pub use diverwatch_models::TrainBackend;

fn unusable(backend: TrainBackend, what: String) -> ModelError {
    ModelError::Invalid { model: "training".into(), what: format!("backend {backend}: {what}") }
}

/// The device (without autodiff) that `backend` trains on, checked with one small operation.
pub fn device(backend: TrainBackend) -> Result<Device, ModelError> {
    let device = match backend {
        TrainBackend::Flex => Device::flex(),
        #[cfg(feature = "ndarray")]
        // burn deprecates ndarray for flex; it is kept selectable to compare the two.
        #[allow(deprecated)]
        TrainBackend::Ndarray => Device::ndarray(),
        #[cfg(feature = "tch")]
        #[allow(deprecated)]
        TrainBackend::Libtorch => Device::libtorch(),
        #[cfg(feature = "cuda")]
        TrainBackend::Cuda(index) => Device::cuda(index),
        #[allow(unreachable_patterns)]
        other => {
            let feature = other.feature().unwrap_or("?");
            return Err(unusable(
                other,
                format!("this binary was built without it: rebuild with `cargo build --release --features {feature}` (compiled in: {})", compiled().join(", ")),
            ));
        }
    };
    // A GPU backend fails on first use (no driver, no device), and burn reports that by panicking:
    // turn it into an error here rather than in the middle of an epoch.
    let probe = device.clone();
    let answer = std::panic::catch_unwind(move || {
        let t = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &probe);
        t.sum().into_data().iter::<f32>().next()
    });
    match answer {
        Ok(Some(3.0)) => Ok(device),
        Ok(v) => Err(unusable(backend, format!("a test sum 1 + 2 gave {v:?}"))),
        Err(panic) => {
            let msg = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            Err(unusable(backend, format!("its device does not answer: {msg}")))
        }
    }
}

/// The backends this binary holds whose device answers: the CPU ones, then CUDA's first GPU.
pub fn usable() -> Vec<TrainBackend> {
    TrainBackend::CPU.into_iter().chain([TrainBackend::Cuda(0)]).filter(|&b| device(b).is_ok()).collect()
}

/// Names of the backends this binary holds.
pub fn compiled() -> Vec<&'static str> {
    let mut names = vec!["flex"];
    if cfg!(feature = "ndarray") {
        names.push("ndarray");
    }
    if cfg!(feature = "tch") {
        names.push("libtorch");
    }
    if cfg!(feature = "cuda") {
        names.push("cuda");
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flex_is_always_there_and_a_backend_not_built_in_names_its_feature() {
        assert!(device(TrainBackend::Flex).is_ok());
        assert!(compiled().contains(&"flex"));
        assert_eq!(usable().first(), Some(&TrainBackend::Flex));
        if !cfg!(feature = "cuda") {
            let e = device(TrainBackend::Cuda(0)).unwrap_err().to_string();
            assert!(e.contains("--features cuda") && e.contains("backend cuda"), "{e}");
        }
    }
}
