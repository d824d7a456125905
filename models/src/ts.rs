//! The sktime / aeon `.ts` reader: UEA / UCR archive problems as [`MultiSet`]s.

use crate::ModelError;
use crate::multiset::MultiSet;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the `.ts` reader and the UEA comparison.
#[derive(Debug, Error)]
pub enum UeaError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not a `.ts` file this reader understands; `line` counts from 1.
    #[error("{path}:{line}: {what}")]
    Parse { path: PathBuf, line: usize, what: String },
    /// Train and test files do not describe the same problem.
    #[error("{0}")]
    Mismatch(String),
    /// A model failed to train or predict.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Parses a `.ts` file (sktime / aeon format) of a classification problem, multivariate or
/// univariate, of equal length and without missing values or time stamps, into time-major
/// windows. Class indices follow the order of the `@classLabel` header.
pub fn read_ts(path: &Path) -> Result<MultiSet, UeaError> {
    let text = std::fs::read_to_string(path).map_err(|source| UeaError::Io { path: path.to_path_buf(), source })?;
    parse_ts(&text, path)
}

/// [`read_ts`] of text already read; `path` only names the source in errors.
pub fn parse_ts(text: &str, path: &Path) -> Result<MultiSet, UeaError> {
    let err = |line: usize, what: String| UeaError::Parse { path: path.to_path_buf(), line, what };
    let mut dimensions: Option<usize> = None;
    let mut series_length: Option<usize> = None;
    let mut class_names: Option<Vec<String>> = None;
    let mut in_data = false;
    let mut set = MultiSet::default();
    let parse_bool = |line: usize, tag: &str, v: Option<&str>| match v.map(str::to_ascii_lowercase).as_deref() {
        Some("true") => Ok(true),
        Some("false") => Ok(false),
        other => Err(err(line, format!("@{tag} needs true or false, got {other:?}"))),
    };
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if !in_data {
            if !line.starts_with('@') {
                return Err(err(line_no, "expected a @header or @data before data lines".into()));
            }
            let mut words = line.split_whitespace();
            let tag = words.next().unwrap_or("").to_ascii_lowercase();
            let value = words.next();
            match tag.as_str() {
                "@problemname" => {}
                "@timestamps" => {
                    if parse_bool(line_no, "timeStamps", value)? {
                        return Err(err(line_no, "time-stamped series are not supported".into()));
                    }
                }
                "@missing" => {
                    // Declared missing values are refused when one is met: the models take
                    // finite windows only.
                    parse_bool(line_no, "missing", value)?;
                }
                "@univariate" => {
                    if parse_bool(line_no, "univariate", value)? {
                        dimensions.get_or_insert(1);
                    }
                }
                "@dimensions" | "@dimension" => {
                    let d = value.and_then(|v| v.parse::<usize>().ok()).filter(|&d| d > 0);
                    dimensions = Some(d.ok_or_else(|| err(line_no, format!("@dimensions needs a positive integer, got {value:?}")))?);
                }
                "@equallength" => {
                    if !parse_bool(line_no, "equalLength", value)? {
                        return Err(err(line_no, "series of unequal length are not supported".into()));
                    }
                }
                "@serieslength" => {
                    let l = value.and_then(|v| v.parse::<usize>().ok()).filter(|&l| l > 0);
                    series_length = Some(l.ok_or_else(|| err(line_no, format!("@seriesLength needs a positive integer, got {value:?}")))?);
                }
                "@classlabel" => {
                    if !parse_bool(line_no, "classLabel", value)? {
                        return Err(err(line_no, "problems without class labels are not supported".into()));
                    }
                    let names: Vec<String> = words.map(str::to_string).collect();
                    if names.is_empty() {
                        return Err(err(line_no, "@classLabel true lists no class".into()));
                    }
                    class_names = Some(names);
                }
                "@targetlabel" => return Err(err(line_no, "regression problems (@targetLabel) are not supported".into())),
                "@data" => {
                    if class_names.is_none() {
                        return Err(err(line_no, "@data before @classLabel".into()));
                    }
                    in_data = true;
                }
                other => return Err(err(line_no, format!("unknown header {other}"))),
            }
            continue;
        }
        let classes = class_names.as_deref().unwrap_or(&[]);
        let fields: Vec<&str> = line.split(':').collect();
        let (label, dims) = match fields.split_last() {
            Some((label, dims)) if !dims.is_empty() => (label.trim(), dims),
            _ => return Err(err(line_no, "a case needs dimensions and a class label separated by `:`".into())),
        };
        let d = *dimensions.get_or_insert(dims.len());
        if dims.len() != d {
            return Err(err(line_no, format!("{} dimensions, expected {d}", dims.len())));
        }
        let mut values: Vec<Vec<f32>> = Vec::with_capacity(d);
        for (k, dim) in dims.iter().enumerate() {
            let mut series = Vec::new();
            for (t, v) in dim.split(',').enumerate() {
                let v = v.trim();
                if v == "?" || v.eq_ignore_ascii_case("nan") {
                    return Err(err(line_no, format!("missing value in dimension {k}, time step {t}: not supported")));
                }
                let x: f32 = v.parse().map_err(|_| err(line_no, format!("dimension {k}, time step {t}: `{v}` is not a number")))?;
                if !x.is_finite() {
                    return Err(err(line_no, format!("dimension {k}, time step {t}: `{v}` is not finite")));
                }
                series.push(x);
            }
            values.push(series);
        }
        let length = *series_length.get_or_insert(values[0].len());
        if let Some((k, s)) = values.iter().enumerate().find(|(_, s)| s.len() != length) {
            return Err(err(line_no, format!("dimension {k} has {} values, expected {length}", s.len())));
        }
        let class = classes.iter().position(|c| c == label).ok_or_else(|| err(line_no, format!("class label `{label}` is not declared in @classLabel")))?;
        // Time-major, as every diverwatch window.
        for t in 0..length {
            for series in &values {
                set.data.push(series[t]);
            }
        }
        set.labels.push(class);
    }
    if !in_data {
        return Err(err(text.lines().count(), "no @data section".into()));
    }
    set.n = series_length.unwrap_or(0);
    set.channels = dimensions.unwrap_or(0);
    set.class_names = class_names.unwrap_or_default();
    if set.is_empty() {
        return Err(err(text.lines().count(), "no cases after @data".into()));
    }
    Ok(set)
}

/// The `.ts` text of `set` as problem `problem` (equal length, no time stamps, no missing
/// values, class labels in `set.class_names` order), which [`parse_ts`] and aeon's
/// `load_from_ts_file` read back to the same windows. Values are written in full `f32`
/// precision (Rust's shortest representation that reads back to the same bits).
pub fn format_ts(problem: &str, set: &MultiSet) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(out, "@problemName {problem}");
    let _ = writeln!(out, "@timeStamps false\n@missing false\n@univariate {}", set.channels == 1);
    let _ = writeln!(out, "@dimensions {}\n@equalLength true\n@seriesLength {}", set.channels, set.n);
    let _ = writeln!(out, "@classLabel true {}\n@data", set.class_names.join(" "));
    for i in 0..set.len() {
        let w = set.window(i);
        for c in 0..set.channels {
            for t in 0..set.n {
                let sep = if t == 0 { "" } else { "," };
                let _ = write!(out, "{sep}{}", w[t * set.channels + c]);
            }
            out.push(':');
        }
        let _ = writeln!(out, "{}", set.class_names.get(set.labels[i]).map_or("?", String::as_str));
    }
    out
}

/// Writes [`format_ts`] of `set` to `path`.
pub fn write_ts(path: &Path, problem: &str, set: &MultiSet) -> Result<(), UeaError> {
    std::fs::write(path, format_ts(problem, set)).map_err(|source| UeaError::Io { path: path.to_path_buf(), source })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_written_file_reads_back_to_the_same_windows() {
        let set = parse_ts(TINY, Path::new("tiny.ts")).unwrap();
        let text = format_ts("Tiny", &set);
        assert!(text.starts_with("@problemName Tiny\n"), "{text}");
        assert_eq!(parse_ts(&text, Path::new("again.ts")).unwrap(), set);
        let odd = MultiSet { n: 2, channels: 1, data: vec![0.1, -3.4028235e38], labels: vec![1], class_names: vec!["a".into(), "b".into()] };
        assert_eq!(parse_ts(&format_ts("Odd", &odd), Path::new("odd.ts")).unwrap(), odd);
    }

    const TINY: &str = "# a comment\n@problemName Tiny\n@timeStamps false\n@missing false\n@univariate false\n@dimensions 2\n@equalLength true\n@seriesLength 3\n@classLabel true up down\n@data\n1,2,3:10,20,30:up\n3,2,1:30,20,10:down\n\n0.5,1e1,-2:0,0,0:up\n";

    #[test]
    fn tiny_multivariate_file_becomes_time_major() {
        let set = parse_ts(TINY, Path::new("tiny.ts")).unwrap();
        assert_eq!((set.n, set.channels, set.len()), (3, 2, 3));
        assert_eq!(set.class_names, ["up", "down"]);
        assert_eq!(set.labels, [0, 1, 0]);
        // Time-major: t0 c0, t0 c1, t1 c0, ...
        assert_eq!(set.window(0), [1.0, 10.0, 2.0, 20.0, 3.0, 30.0]);
        assert_eq!(set.window(2), [0.5, 0.0, 10.0, 0.0, -2.0, 0.0]);
    }

    #[test]
    fn univariate_without_dimension_header() {
        let text = "@problemName U\n@univariate true\n@equalLength true\n@classLabel true a b\n@data\n1,2,3,4:a\n4,3,2,1:b\n";
        let set = parse_ts(text, Path::new("u.ts")).unwrap();
        assert_eq!((set.n, set.channels, set.len()), (4, 1, 2));
    }

    fn parse_error(text: &str) -> (usize, String) {
        match parse_ts(text, Path::new("bad.ts")) {
            Err(UeaError::Parse { line, what, .. }) => (line, what),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn malformed_files_name_the_line() {
        let head = "@dimensions 2\n@seriesLength 3\n@classLabel true up down\n@data\n";
        let (line, what) = parse_error(&format!("{head}1,2,3:4,5,6:up\n1,2,3:up\n"));
        assert_eq!(line, 6);
        assert!(what.contains("1 dimensions, expected 2"), "{what}");
        let (line, what) = parse_error(&format!("{head}1,2:4,5:up\n"));
        assert_eq!(line, 5);
        assert!(what.contains("expected 3"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,x,3:4,5,6:up\n"));
        assert!(what.contains("`x` is not a number"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,?,3:4,5,6:up\n"));
        assert!(what.contains("missing value"), "{what}");
        let (_, what) = parse_error(&format!("{head}1,2,3:4,5,6:sideways\n"));
        assert!(what.contains("not declared"), "{what}");
        let (line, what) = parse_error("@timeStamps true\n@classLabel true a\n@data\n");
        assert_eq!(line, 1);
        assert!(what.contains("time-stamped"), "{what}");
        let (_, what) = parse_error("@classLabel true a b\n");
        assert!(what.contains("no @data"), "{what}");
        let (line, _) = parse_error("1,2,3:a\n");
        assert_eq!(line, 1);
        let (_, what) = parse_error("@equalLength false\n");
        assert!(what.contains("unequal length"), "{what}");
    }

    #[test]
    fn missing_file_is_an_io_error() {
        assert!(matches!(read_ts(Path::new("/nonexistent/x.ts")), Err(UeaError::Io { .. })));
    }
}
