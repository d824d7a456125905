//! The native models' own files (`tsf.json`, `minirocket.json`): versioned JSON, checked
//! before the body is read.

use crate::ModelError;
use std::path::Path;

/// Reads a versioned model file: checks `format` and `version` before the body, so that a
/// file of another version is refused with a clear message rather than a serde error.
pub(crate) fn read_model_file(model: &str, path: &Path, format: &str, version: u32) -> Result<serde_json::Value, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.to_path_buf(), source })?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| ModelError::Invalid { model: model.to_string(), what: format!("{}: corrupt model file: {e}", path.display()) })?;
    let found_format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
    if found_format != format {
        return Err(ModelError::Invalid { model: model.to_string(), what: format!("{}: format `{found_format}`, expected `{format}`", path.display()) });
    }
    let found = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0);
    if found != u64::from(version) {
        return Err(ModelError::Version { path: path.to_path_buf(), found: found.min(u64::from(u32::MAX)) as u32, expected: version });
    }
    Ok(value)
}

/// Writes a model file, creating `dir`.
pub(crate) fn write_model_file(dir: &Path, file: &str, value: &impl serde::Serialize) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.to_path_buf(), source })?;
    let path = dir.join(file);
    let text = serde_json::to_string(value).map_err(|e| ModelError::Invalid { model: file.to_string(), what: format!("cannot serialise: {e}") })?;
    std::fs::write(&path, text).map_err(|source| ModelError::Io { path, source })
}
