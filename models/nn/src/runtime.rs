//! Finding and loading the ONNX Runtime shared library (the `ort` crate in load-dynamic mode):
//! `ORT_DYLIB_PATH` when set, else the cache that `scripts/fetch_onnxruntime.sh` fills.

use diverwatch_models::ModelError;
use ort::environment::Environment;
use std::path::PathBuf;
use std::sync::OnceLock;

/// ONNX Runtime version that `scripts/fetch_onnxruntime.sh` fetches.
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";

/// Where the library is looked for: `ORT_DYLIB_PATH`, else
/// `$DIVERWATCH_CACHE` (default `$HOME/.cache/diverwatch`)`/onnxruntime/onnxruntime/capi/libonnxruntime.so.1.31.1`.
pub fn library_path() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let cache = std::env::var_os("DIVERWATCH_CACHE")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/diverwatch")))
        .unwrap_or_else(|| PathBuf::from(".cache/diverwatch"));
    cache.join(format!("onnxruntime/onnxruntime/capi/libonnxruntime.so.{ONNXRUNTIME_VERSION}"))
}

fn runtime_error(what: String) -> ModelError {
    ModelError::Invalid { model: "onnxruntime".into(), what }
}

/// The process-wide ONNX Runtime environment, loading the library on first use. The library can
/// be loaded once per process, so a failure is remembered and reported again.
pub fn environment() -> Result<Environment, ModelError> {
    static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();
    ENV.get_or_init(|| {
        let path = library_path();
        // ort panics on a missing library once it is asked for its API: check first.
        if !path.is_file() {
            return Err(format!("ONNX Runtime library not found at {} (set ORT_DYLIB_PATH, or run scripts/fetch_onnxruntime.sh)", path.display()));
        }
        let builder = ort::init_from(&path).map_err(|e| {
            format!("cannot load ONNX Runtime from {}: {e} (scripts/fetch_onnxruntime.sh fetches version {ONNXRUNTIME_VERSION})", path.display())
        })?;
        builder.with_name("diverwatch").build().map_err(|e| format!("cannot start ONNX Runtime from {}: {e}", path.display()))
    })
    .clone()
    .map_err(runtime_error)
}
