//! Without the ONNX Runtime library, loading a model is an error that names the fetch script,
//! not a panic inside `ort`. Runs itself again as a child process with ORT_DYLIB_PATH pointing
//! nowhere, because the library is loaded once per process.

use diverwatch_models::ModelError;
use diverwatch_nn::runtime;

const CHILD: &str = "DIVERWATCH_NN_MISSING_RUNTIME_CHILD";

#[test]
fn missing_runtime_is_an_error_naming_the_fetch_script() {
    if std::env::var_os(CHILD).is_some() {
        match runtime::environment() {
            Err(ModelError::Invalid { what, .. }) => {
                assert!(what.contains("scripts/fetch_onnxruntime.sh"), "{what}");
                assert!(what.contains("/nonexistent/libonnxruntime.so"), "{what}");
            }
            Err(other) => panic!("unexpected error {other}"),
            Ok(_) => panic!("loaded a library that does not exist"),
        }
        // Asked again: the same error, still no panic.
        assert!(runtime::environment().is_err());
        return;
    }
    let exe = std::env::current_exe().expect("test executable");
    let out = std::process::Command::new(exe)
        .args(["--exact", "missing_runtime_is_an_error_naming_the_fetch_script", "--nocapture"])
        .env(CHILD, "1")
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .output()
        .expect("run child");
    assert!(out.status.success(), "child failed:\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 passed"));
}
