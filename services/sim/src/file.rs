//! Scenario files: a simulator configuration as TOML (`scenarios/*.toml`, issue 13).
//!
//! A file sets any field of [`SimConfig`] by its dotted name (`duration_s`, `[motion]`
//! `cease_s = [0.3, 1.0]`, `[motion.styles.glide]` `duration_s = [10, 30]`, `[camera]`,
//! `[noise]` ...); an omitted key keeps the built-in default, so an empty file is exactly
//! `SimConfig::default()`. An optional `[eval]` table says which dives `diverwatch eval` runs
//! on it: `dives = N` gives seeds `seed`, `seed + 1`, ..., `seed + N - 1`.
//!
//! Every problem is an error naming the file and the key: an unknown key (a typo would
//! otherwise silently leave the default in place), a value of the wrong type, or a value out
//! of range (through [`SimConfig::validate`]).

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::{SimConfig, SimError};

/// Why a scenario file was refused. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{origin}: not valid TOML: {message}")]
    Syntax {
        /// The file (or what the text came from).
        origin: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A key the configuration does not have, or a value of the wrong type.
    #[error("{origin}: key `{key}`: {message}")]
    Key {
        /// The file (or what the text came from).
        origin: String,
        /// Dotted path of the key, e.g. `motion.cease_s`.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// Every key is known but a value is out of range.
    #[error("{origin}: {source}")]
    Invalid {
        /// The file (or what the text came from).
        origin: String,
        /// What [`SimConfig::validate`] refused (it names the key).
        source: SimError,
    },
}

impl ScenarioError {
    /// Dotted path of the key at fault, where there is one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ScenarioError::Key { key, .. } => Some(key),
            ScenarioError::Invalid { source, .. } => match source {
                SimError::Parameter { name, .. } => Some(name),
                SimError::Divers(_) => Some("divers"),
                SimError::Duration(_) => Some("duration_s"),
                SimError::Fps(_) => Some("fps"),
                SimError::StopAt { .. } => Some("stop_at_s"),
                SimError::UnknownScenario(_) => Some("scenario"),
                SimError::Camera(_) => Some("camera"),
            },
            ScenarioError::Read { .. } | ScenarioError::Syntax { .. } => None,
        }
    }
}

/// `[eval]`: the dives `diverwatch eval` simulates from the file.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalDives {
    /// Number of dives; dive i uses seed `seed + i` (the file's top-level `seed`).
    pub dives: u64,
}

/// A loaded, validated scenario file.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioFile {
    /// The file name without directory and extension (`long-glides` for
    /// `scenarios/long-glides.toml`): what eval's per-scenario figures are labelled with.
    pub name: String,
    /// The configuration of one dive (its `seed` is the first dive's).
    pub sim: SimConfig,
    /// The file's `[eval]` table, if it has one.
    pub eval: Option<EvalDives>,
}

/// The key of the table that is not part of [`SimConfig`].
const EVAL_TABLE: &str = "eval";

impl ScenarioFile {
    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<ScenarioFile, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read { path: path.to_path_buf(), source })?;
        let name = path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into_owned());
        ScenarioFile::parse(&text, &path.display().to_string(), &name)
    }

    /// Parses and validates scenario text; `origin` names it in errors (usually the path).
    pub fn parse(text: &str, origin: &str, name: &str) -> Result<ScenarioFile, ScenarioError> {
        let mut table: toml::Table = toml::from_str(text)
            .map_err(|e: toml::de::Error| ScenarioError::Syntax { origin: origin.to_string(), message: e.to_string().trim().to_string() })?;
        let eval = match table.remove(EVAL_TABLE) {
            Some(v) => Some(deserialize::<EvalDives>(v, origin, EVAL_TABLE)?),
            None => None,
        };
        let sim: SimConfig = deserialize(toml::Value::Table(table), origin, "")?;
        sim.validate().map_err(|source| ScenarioError::Invalid { origin: origin.to_string(), source })?;
        if let Some(e) = &eval {
            let bad = |message: String| ScenarioError::Key { origin: origin.to_string(), key: "eval.dives".into(), message };
            if e.dives == 0 {
                return Err(bad("must be at least 1".into()));
            }
            if sim.seed.checked_add(e.dives - 1).is_none() {
                return Err(bad(format!("seeds from {} overflow u64", sim.seed)));
            }
        }
        Ok(ScenarioFile { name: name.to_string(), sim, eval })
    }

    /// The seeds of the file's dives: `[eval] dives` of them from `seed`, or just `seed`.
    pub fn seeds(&self) -> Range<u64> {
        let n = self.eval.as_ref().map_or(1, |e| e.dives);
        // parse() checked that the last seed fits.
        self.sim.seed..self.sim.seed.saturating_add(n)
    }

    /// One configuration per dive of [`ScenarioFile::seeds`].
    pub fn dives(&self) -> impl Iterator<Item = SimConfig> + '_ {
        dive_configs(&self.sim, self.seeds())
    }
}

/// The configuration `base` once per seed (only the seed differs): a held-out set of dives.
pub fn dive_configs(base: &SimConfig, seeds: Range<u64>) -> impl Iterator<Item = SimConfig> + '_ {
    seeds.map(move |seed| SimConfig { seed, ..base.clone() })
}

impl SimConfig {
    /// Loads a scenario file's simulator configuration (its `[eval]` table, if any, is checked
    /// and dropped; use [`ScenarioFile::load`] to keep it).
    pub fn from_toml_file(path: &Path) -> Result<SimConfig, ScenarioError> {
        ScenarioFile::load(path).map(|f| f.sim)
    }

    /// The same from text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<SimConfig, ScenarioError> {
        ScenarioFile::parse(text, origin, origin).map(|f| f.sim)
    }
}

/// Deserializes `value`, naming the key at fault; `prefix` is the value's own key ("" for the
/// whole file).
fn deserialize<T: serde::de::DeserializeOwned>(value: toml::Value, origin: &str, prefix: &str) -> Result<T, ScenarioError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        // serde_path_to_error writes the empty path as ".".
        let key = match (prefix, path.as_str()) {
            (p, ".") => p.to_string(),
            ("", k) => k.to_string(),
            (p, k) => format!("{p}.{k}"),
        };
        ScenarioError::Key {
            origin: origin.to_string(),
            key: if key.is_empty() { "(top level)".into() } else { key },
            message: e.into_inner().message().to_string(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Scenario, Simulator};

    fn err(text: &str) -> ScenarioError {
        SimConfig::from_toml_str(text, "test.toml").expect_err(text)
    }

    /// The error names `key` (both as `key()` and in its message) and the file.
    fn assert_names(text: &str, key: &str) -> String {
        let e = err(text);
        let msg = e.to_string();
        assert_eq!(e.key(), Some(key), "{msg}");
        assert!(msg.contains(key) && msg.contains("test.toml"), "`{msg}` should name `{key}`");
        msg
    }

    #[test]
    fn an_empty_file_is_the_default_configuration_and_dive() {
        let cfg = SimConfig::from_toml_str("", "empty.toml").expect("empty file");
        assert_eq!(cfg, SimConfig::default());
        let short = |c: SimConfig| -> Vec<crate::SimFrame> { Simulator::new(SimConfig { duration_s: 60.0, ..c }).expect("valid").collect() };
        assert_eq!(short(cfg), short(SimConfig::default()));
    }

    #[test]
    fn every_field_round_trips_through_a_file() {
        // What the serializer writes is every key of the configuration; reading it back must
        // give the same value, so no field is out of a file's reach.
        let cfg = SimConfig { seed: 42, stop_at_s: Some(100.0), ..SimConfig::default() };
        let text = toml::to_string(&cfg).expect("serializes");
        for key in ["[camera.distortion]", "[motion.styles.fin_pivot]", "[noise]", "stop_at_s"] {
            assert!(text.contains(key), "{key} missing from\n{text}");
        }
        let back = SimConfig::from_toml_str(&text, "round-trip");
        assert_eq!(back.expect("reads back"), cfg);
    }

    #[test]
    fn unknown_keys_are_refused_naming_the_key() {
        let msg = assert_names("durration_s = 10", "durration_s");
        assert!(msg.contains("unknown field"), "{msg}");
        assert_names("[motion]\ncease = [0.3, 1.0]", "motion.cease");
        assert_names("[motion.styles.glide]\nduraton_s = [1.0, 2.0]", "motion.styles.glide.duraton_s");
        assert_names("[motion.styles.swim]\nweight = 1.0", "motion.styles.swim");
        assert_names("[camera]\nfocal = 500.0", "camera.focal");
        assert_names("[rig.extra]\nx = 1", "rig.extra");
        assert_names("[eval]\ndives = 3\nseeds = 4", "eval.seeds");
        // A distortion model with a coefficient it does not have.
        let e = err("[camera.distortion]\nmodel = \"radtan\"\nk1 = 0.0\nk2 = 0.0\np1 = 0.0\np2 = 0.0\nk3 = 0.1");
        assert!(e.to_string().contains("camera.distortion") && e.to_string().contains("k3"), "{e}");
    }

    #[test]
    fn wrong_types_name_the_key() {
        assert_names("divers = \"three\"", "divers");
        assert_names("divers = -1", "divers");
        assert_names("[noise]\njitter_px = [1.0, 2.0]", "noise.jitter_px");
        assert_names("scenario = \"swim\"", "scenario");
    }

    #[test]
    fn negative_durations_are_refused_naming_the_key() {
        assert_names("duration_s = -5", "duration_s");
        assert_names("[motion]\ncease_s = [-0.5, 1.0]", "motion.cease_s");
        assert_names("[motion.styles.pause]\nduration_s = [-1.0, 2.0]", "motion.styles.pause.duration_s");
        assert_names("[rig]\nlook_away_s = [-1.0, 2.0]", "rig.look_away_s");
        assert_names("[rig]\nfollow_tau_s = -2.0", "rig.follow_tau_s");
        assert_names("stop_at_s = -1.0", "stop_at_s");
    }

    #[test]
    fn ranges_with_min_above_max_are_refused_naming_the_key() {
        let msg = assert_names("[rig]\nlook_away_s = [5.0, 1.5]", "rig.look_away_s");
        assert!(msg.contains("min above max"), "{msg}");
        assert_names("[motion.styles.glide]\nduration_s = [25.0, 8.0]", "motion.styles.glide.duration_s");
        assert_names("[body]\nheight_range_m = [1.9, 1.6]", "body.height_range_m");
        assert_names("[noise]\nswap_frames = [4, 1]", "noise.swap_frames");
    }

    #[test]
    fn probabilities_outside_0_1_and_nan_are_refused_naming_the_key() {
        assert_names("[noise]\nmiss_prob = 1.5", "noise.miss_prob");
        assert_names("[noise]\noutlier_prob = -0.1", "noise.outlier_prob");
        assert_names("[motion]\nhard_negative_fraction = 1.2", "motion.hard_negative_fraction");
        assert_names("[noise]\noutlier_prob = nan", "noise.outlier_prob");
        assert_names("fps = nan", "fps");
        assert_names("[motion]\nspeed_range_mps = [0.2, nan]", "motion.speed_range_mps");
        assert_names("[motion.styles.hover]\nweight = inf", "motion.styles.hover.weight");
        assert_names("[noise]\ndrop_prob = [0.01, 0.01, 0.015, 0.015, 0.03, 0.03, 0.01, 0.01, 0.015, 0.015, 0.03, 2.0]", "noise.drop_prob[11]");
    }

    #[test]
    fn style_weights_must_leave_something_to_draw() {
        let zero = "weight = 0.0\nduration_s = [1.0, 2.0]";
        let text = format!("[motion.styles.flutter_kick]\n{zero}\n[motion.styles.frog_kick]\n{zero}\n[motion.styles.scull]\n{zero}");
        assert_names(&text, "motion.styles");
    }

    #[test]
    fn syntax_errors_name_the_file_and_line() {
        let e = err("seed = 1\n[motion\n");
        assert!(matches!(e, ScenarioError::Syntax { .. }), "{e}");
        assert!(e.to_string().contains("test.toml") && e.to_string().contains("line 2"), "{e}");
    }

    #[test]
    fn a_missing_file_names_it() {
        let e = SimConfig::from_toml_file(Path::new("/nonexistent/scenario.toml")).expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/scenario.toml"), "{e}");
    }

    #[test]
    fn the_eval_table_gives_the_seeds() {
        let f = ScenarioFile::parse("seed = 900000\ndivers = 3\n[eval]\ndives = 4", "t", "t").expect("valid");
        assert_eq!(f.seeds(), 900_000..900_004);
        let dives: Vec<SimConfig> = f.dives().collect();
        assert_eq!(dives.len(), 4);
        assert_eq!(dives[3], SimConfig { seed: 900_003, divers: 3, ..SimConfig::default() });
        // Without [eval]: the one dive of the file.
        let one = ScenarioFile::parse("seed = 5", "t", "t").expect("valid");
        assert_eq!(one.dives().map(|c| c.seed).collect::<Vec<_>>(), vec![5]);
        assert_eq!(one.eval, None);
        let msg = ScenarioFile::parse("[eval]\ndives = 0", "t", "t").expect_err("0 dives").to_string();
        assert!(msg.contains("eval.dives"), "{msg}");
        let end =
            ScenarioFile::parse(&format!("seed = {}\n[eval]\ndives = 2", i64::MAX), "t", "t").map(|f| f.seeds().end).expect("i64::MAX + 1 still fits a u64");
        assert_eq!(end, i64::MAX as u64 + 2);
        assert_eq!(dive_configs(&SimConfig::default(), 7..9).map(|c| c.seed).collect::<Vec<_>>(), vec![7, 8]);
        assert_eq!(f.sim.scenario, Scenario::Dive);
    }
}
