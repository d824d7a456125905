//! Which burn backend trains the networks (`--backend` of `train`, `bench`, `bench-train` and
//! `lift train`). Only the name lives here: the device behind it is `diverwatch_nn::device`, and
//! which backends a binary holds is decided by cargo features when it is built. Inference never
//! uses these: exported networks run on ONNX Runtime.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A burn backend that can train our networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainBackend {
    /// burn-flex: pure Rust, SIMD kernels, threads through rayon. Always compiled in.
    #[default]
    Flex,
    /// burn-ndarray (burn calls it deprecated in favour of flex): cargo feature `ndarray`.
    Ndarray,
    /// LibTorch's CPU kernels through burn-tch (deprecated by burn too): cargo feature `tch`,
    /// built against the libtorch of PyPI's `torch` wheel (scripts/train_backends.sh).
    Libtorch,
    /// CUDA through CubeCL on GPU `index`: cargo feature `cuda`, and an NVIDIA driver at run time.
    Cuda(usize),
}

impl TrainBackend {
    /// The CPU backends, in the order benchmarks list them.
    pub const CPU: [TrainBackend; 3] = [TrainBackend::Flex, TrainBackend::Ndarray, TrainBackend::Libtorch];

    /// The cargo feature that compiles this backend in (`None`: always there).
    pub fn feature(self) -> Option<&'static str> {
        match self {
            TrainBackend::Flex => None,
            TrainBackend::Ndarray => Some("ndarray"),
            TrainBackend::Libtorch => Some("tch"),
            TrainBackend::Cuda(_) => Some("cuda"),
        }
    }
}

impl fmt::Display for TrainBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrainBackend::Flex => f.write_str("flex"),
            TrainBackend::Ndarray => f.write_str("ndarray"),
            TrainBackend::Libtorch => f.write_str("libtorch"),
            TrainBackend::Cuda(0) => f.write_str("cuda"),
            TrainBackend::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl FromStr for TrainBackend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" => Ok(TrainBackend::Flex),
            "ndarray" => Ok(TrainBackend::Ndarray),
            "libtorch" => Ok(TrainBackend::Libtorch),
            "cuda" => Ok(TrainBackend::Cuda(0)),
            _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(i)) => Ok(TrainBackend::Cuda(i)),
                Some(Err(_)) => Err(format!("backend '{s}': the GPU index after 'cuda:' must be a number, as in cuda:0")),
                None => Err(format!("unknown backend '{s}' (flex, ndarray, libtorch, cuda or cuda:INDEX)")),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_names_are_named_in_the_error() {
        for b in [TrainBackend::Flex, TrainBackend::Ndarray, TrainBackend::Libtorch, TrainBackend::Cuda(0), TrainBackend::Cuda(3)] {
            assert_eq!(b.to_string().parse::<TrainBackend>(), Ok(b));
        }
        let e = "tch".parse::<TrainBackend>().unwrap_err();
        assert!(e.contains("'tch'") && e.contains("flex"), "{e}");
        let e = "cuda:x".parse::<TrainBackend>().unwrap_err();
        assert!(e.contains("cuda:x") && e.contains("number"), "{e}");
        assert_eq!(TrainBackend::default(), TrainBackend::Flex);
        assert_eq!(TrainBackend::Ndarray.feature(), Some("ndarray"));
    }
}
