//! A classifier with its card, fed raw windows: what serving runs (the classify stage, `score`).
//! Also an ensemble of such models served as one (`ensemble.json`, [`EnsembleFile`]).

use crate::{Classifier, ModelCard, ModelError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// File name of an ensemble directory's member list.
pub const ENSEMBLE_FILE: &str = "ensemble.json";
/// Version of the ensemble file format; another version is refused.
pub const ENSEMBLE_FORMAT_VERSION: u32 = 1;
/// Most members an ensemble may have: each is one more network in memory.
pub const MAX_MEMBERS: usize = 8;

/// An ensemble directory's `ensemble.json`: model directories (each with its own card,
/// normalisation and calibration) served as one model. The classify stage runs one member per
/// window, in turn ([`LoadedModel::predict_window`]), so the chain's cost per frame stays one
/// network's while the decision rules, which pool consecutive windows, read the members'
/// mean; `score` and other window-by-window callers get the members' mean log-odds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleFile {
    pub format_version: u32,
    /// Member model directories, relative to the ensemble's directory (or absolute).
    pub members: Vec<PathBuf>,
    /// For people: what the members are and why they were put together.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub note: String,
}

impl EnsembleFile {
    /// The ensemble file of `dir`, or `None` when `dir` holds none (a plain model directory).
    pub fn read(dir: &Path) -> Result<Option<EnsembleFile>, ModelError> {
        let path = dir.join(ENSEMBLE_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(ModelError::Io { path, source }),
        };
        let file: EnsembleFile = serde_json::from_str(&text).map_err(|source| ModelError::Card { path: path.clone(), source })?;
        if file.format_version != ENSEMBLE_FORMAT_VERSION {
            return Err(ModelError::Version { path, found: file.format_version, expected: ENSEMBLE_FORMAT_VERSION });
        }
        if !(2..=MAX_MEMBERS).contains(&file.members.len()) {
            return Err(ModelError::Invalid {
                model: path.display().to_string(),
                what: format!("an ensemble needs 2 to {MAX_MEMBERS} members, this one lists {}", file.members.len()),
            });
        }
        Ok(Some(file))
    }

    /// The members' directories, relative paths taken from `dir`.
    pub fn member_dirs(&self, dir: &Path) -> Vec<PathBuf> {
        self.members.iter().map(|m| if m.is_absolute() { m.clone() } else { dir.join(m) }).collect()
    }
}

/// A model with its card: feeds it raw (un-normalised) windows. Loading one from a directory
/// needs every architecture's serving path (ONNX Runtime for the networks, in another crate),
/// so the binary's model zoo builds it from the card and the loaded classifier.
pub struct LoadedModel {
    /// The card of the model, or of an ensemble's first member.
    pub card: ModelCard,
    pub classifier: Box<dyn Classifier>,
    scratch: Vec<f32>,
    /// An ensemble's other members, after the first (empty for one model).
    others: Vec<LoadedModel>,
}

/// ln(p(not swimming) / p(swimming)), the probabilities kept off 0 and 1 so that two members
/// sure of opposite answers average to a finite value.
fn log_odds(p: [f32; 2]) -> f64 {
    let q = f64::from(p[0]).clamp(1e-9, 1.0 - 1e-9);
    (q / (1.0 - q)).ln()
}

impl LoadedModel {
    pub fn new(card: ModelCard, classifier: Box<dyn Classifier>) -> Self {
        LoadedModel { card, classifier, scratch: Vec::new(), others: Vec::new() }
    }

    /// Members served as one model: they must read the same windows (layout, length, step)
    /// and answer the same classes; an ensemble is not a member of another.
    pub fn ensemble(members: Vec<LoadedModel>) -> Result<LoadedModel, ModelError> {
        let mut members = members.into_iter();
        let Some(mut first) = members.next() else {
            return Err(ModelError::Invalid { model: "ensemble".into(), what: "no members".into() });
        };
        if !first.others.is_empty() {
            return Err(ModelError::Invalid { model: "ensemble member 1".into(), what: "an ensemble as a member".into() });
        }
        for (i, m) in members.enumerate() {
            let (a, b) = (&first.card, &m.card);
            let differs = [
                (a.layout != b.layout, format!("layout {} against member 1's {}", b.layout.name(), a.layout.name())),
                (a.n != b.n, format!("windows of {} steps against member 1's {}", b.n, a.n)),
                (a.dt != b.dt, format!("a step of {} s against member 1's {}", b.dt, a.dt)),
                (a.class_names != b.class_names, format!("classes {:?} against member 1's {:?}", b.class_names, a.class_names)),
                (!m.others.is_empty(), "an ensemble as a member".to_string()),
            ];
            if let Some((_, what)) = differs.into_iter().find(|(d, _)| *d) {
                return Err(ModelError::Invalid { model: format!("ensemble member {}", i + 2), what });
            }
            first.others.push(m);
        }
        if first.others.is_empty() {
            return Err(ModelError::Invalid { model: "ensemble".into(), what: "one member: serve the model itself".into() });
        }
        Ok(first)
    }

    /// How many models answer: 1, or an ensemble's members.
    pub fn members(&self) -> usize {
        1 + self.others.len()
    }

    /// The cards of every member (one for a single model).
    pub fn member_cards(&self) -> impl Iterator<Item = &ModelCard> {
        std::iter::once(&self.card).chain(self.others.iter().map(|m| &m.card))
    }

    /// [p(not swimming), p(swimming)] of one raw window (n x channels, time-major); for an
    /// ensemble, from the mean of its members' log-odds.
    pub fn predict_raw(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        if self.others.is_empty() {
            return self.predict_one(window);
        }
        let mut sum = log_odds(self.predict_one(window)?);
        for m in &mut self.others {
            sum += log_odds(m.predict_one(window)?);
        }
        let p_not = 1.0 / (1.0 + (-sum / self.members() as f64).exp());
        Ok([p_not as f32, (1.0 - p_not) as f32])
    }

    /// As the classify stage serves a window ending at `end_ns`: a single model as
    /// [`Self::predict_raw`]; an ensemble asks one member, in turn by the window's step on the
    /// time grid (`end_ns / dt`), so consecutive windows of a diver go to each member in turn
    /// (the features stage serves stride 1) and a replay asks the same member every time.
    pub fn predict_window(&mut self, window: &[f32], end_ns: i64) -> Result<[f32; 2], ModelError> {
        if self.others.is_empty() {
            return self.predict_one(window);
        }
        let dt_ns = ((self.card.dt * 1e9).round() as i64).max(1);
        let turn = end_ns.div_euclid(dt_ns).rem_euclid(self.members() as i64) as usize;
        match turn {
            0 => self.predict_one(window),
            i => self.others[i - 1].predict_one(window),
        }
    }

    /// This model alone (an ensemble's first member).
    fn predict_one(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        self.card.check_window(window)?;
        self.scratch.clear();
        self.scratch.extend_from_slice(window);
        self.card.normalization.apply(&mut self.scratch).map_err(|e| ModelError::Invalid { model: self.card.model.clone(), what: e.to_string() })?;
        let p = self.classifier.predict_proba(&self.scratch)?;
        // A card calibrated by `diverwatch calibrate` serves calibrated probabilities.
        Ok(match &self.card.calibration {
            Some(c) => c.apply(p),
            None => p,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Answers p(not swimming) = the window's first value times `gain`, and records each call.
    struct Fixed {
        gain: f32,
        calls: std::sync::Arc<std::sync::Mutex<Vec<f32>>>,
    }

    impl Classifier for Fixed {
        fn name(&self) -> &str {
            "fixed"
        }
        fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
            self.calls.lock().unwrap().push(self.gain);
            let p = (window[0] * self.gain).clamp(0.0, 1.0);
            Ok([p, 1.0 - p])
        }
        fn save(&self, _dir: &Path) -> Result<(), ModelError> {
            Ok(())
        }
    }

    const N: usize = 4;

    fn card(layout: &str, channels: usize, n: usize) -> ModelCard {
        serde_json::from_value(serde_json::json!({
            "format_version": crate::card::FORMAT_VERSION,
            "model": "fixed",
            "layout": layout,
            "channels": (0..channels).map(|c| format!("c{c}")).collect::<Vec<_>>(),
            "dt": 0.1,
            "n": n,
            "normalization": { "mean": vec![0.0; channels], "std": vec![1.0; channels] },
            "class_names": ["not_swimming", "swimming"],
            "training": { "synthetic": true, "datasets": [], "split": "none", "train_windows": 0, "validation_windows": 0, "seed": 0 },
            "metrics": {},
            "hyperparameters": {},
        }))
        .unwrap()
    }

    fn member(gain: f32, calls: &std::sync::Arc<std::sync::Mutex<Vec<f32>>>) -> LoadedModel {
        LoadedModel::new(card("trans", 33, N), Box::new(Fixed { gain, calls: calls.clone() }))
    }

    fn window(first: f32) -> Vec<f32> {
        let mut w = vec![0.0; N * 33];
        w[0] = first;
        w
    }

    #[test]
    fn the_classify_stage_asks_each_member_in_turn_by_the_window_s_grid_step() {
        let calls = Default::default();
        let mut e = LoadedModel::ensemble(vec![member(1.0, &calls), member(0.5, &calls), member(0.25, &calls)]).unwrap();
        assert_eq!(e.members(), 3);
        // Windows of one diver, 0.1 s apart from an arbitrary grid origin (the time base starts
        // the grid at a sighting): members 1, 2, 3, 1, 2, ... in turn, whatever the origin.
        let origin = 123_456_789_i64;
        let got: Vec<f32> = (0..7).map(|k| e.predict_window(&window(0.8), origin + k * 100_000_000).unwrap()[0]).collect();
        let first = (origin / 100_000_000 % 3) as usize;
        let answers = [0.8, 0.4, 0.2];
        let want: Vec<f32> = (0..7).map(|k| answers[(first + k) % 3]).collect();
        assert_eq!(got, want);
        assert_eq!(calls.lock().unwrap().len(), 7, "one network per window");
        // The same window end asks the same member again (replays are deterministic), negative
        // times included.
        let again = e.predict_window(&window(0.8), origin + 2 * 100_000_000).unwrap();
        assert_eq!(again[0], want[2]);
        let before_zero: Vec<f32> = (-3..0).map(|k| e.predict_window(&window(0.8), k * 100_000_000).unwrap()[0]).collect();
        assert_eq!(before_zero, [0.8, 0.4, 0.2]);
    }

    #[test]
    fn window_by_window_an_ensemble_answers_its_members_mean_log_odds() {
        let calls = Default::default();
        let mut e = LoadedModel::ensemble(vec![member(1.0, &calls), member(0.25, &calls)]).unwrap();
        // p = 0.8 (log-odds ln 4) and p = 0.2 (ln 1/4): the mean is even odds.
        let p = e.predict_raw(&window(0.8)).unwrap();
        assert!((p[0] - 0.5).abs() < 1e-6 && (p[0] + p[1] - 1.0).abs() < 1e-6, "{p:?}");
        assert_eq!(calls.lock().unwrap().len(), 2, "every member");
        // Members sure of opposite answers average to a finite, even value.
        let mut sure = LoadedModel::ensemble(vec![member(2.0, &calls), member(0.0, &calls)]).unwrap();
        let p = sure.predict_raw(&window(1.0)).unwrap();
        assert!((p[0] - 0.5).abs() < 1e-6, "{p:?}");
        // A single model is served as before.
        let mut one = member(1.0, &calls);
        assert_eq!(one.predict_raw(&window(0.3)).unwrap(), one.predict_window(&window(0.3), 5).unwrap());
        assert_eq!(one.members(), 1);
    }

    #[test]
    fn members_that_read_other_windows_are_refused_naming_the_member() {
        let calls: std::sync::Arc<std::sync::Mutex<Vec<f32>>> = Default::default();
        let other = |card: ModelCard| LoadedModel::new(card, Box::new(Fixed { gain: 1.0, calls: calls.clone() }));
        let err = |members: Vec<LoadedModel>| LoadedModel::ensemble(members).err().map(|e| e.to_string()).unwrap_or_default();
        let e = err(vec![member(1.0, &calls), other(card("limbs", 48, N))]);
        assert!(e.contains("member 2") && e.contains("layout limbs against member 1's trans"), "{e}");
        let e = err(vec![member(1.0, &calls), member(1.0, &calls), other(card("trans", 33, N + 1))]);
        assert!(e.contains("member 3") && e.contains("windows of 5 steps against member 1's 4"), "{e}");
        let mut later = card("trans", 33, N);
        later.dt = 0.2;
        assert!(err(vec![member(1.0, &calls), other(later)]).contains("a step of 0.2 s against member 1's 0.1"));
        let nested = LoadedModel::ensemble(vec![member(1.0, &calls), member(1.0, &calls)]).unwrap();
        assert!(err(vec![member(1.0, &calls), nested]).contains("an ensemble as a member"));
        assert!(err(vec![member(1.0, &calls)]).contains("one member"));
        assert!(err(vec![]).contains("no members"));
    }

    #[test]
    fn the_ensemble_file_is_checked_and_its_members_found_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(EnsembleFile::read(dir.path()).unwrap(), None, "a plain model directory");
        let write = |text: &str| std::fs::write(dir.path().join(ENSEMBLE_FILE), text).unwrap();
        write(r#"{"format_version": 1, "members": ["a", "/abs/b"], "note": "two seeds"}"#);
        let file = EnsembleFile::read(dir.path()).unwrap().unwrap();
        assert_eq!(file.member_dirs(dir.path()), [dir.path().join("a"), PathBuf::from("/abs/b")]);
        write(r#"{"format_version": 1, "members": ["a"]}"#);
        assert!(EnsembleFile::read(dir.path()).unwrap_err().to_string().contains("2 to 8 members, this one lists 1"));
        write(r#"{"format_version": 2, "members": ["a", "b"]}"#);
        assert!(EnsembleFile::read(dir.path()).unwrap_err().to_string().contains("version 2"));
        write(r#"{"format_version": 1, "members": ["a", "b"], "combine": "mean"}"#);
        assert!(EnsembleFile::read(dir.path()).unwrap_err().to_string().contains("unknown field `combine`"));
        write("not json");
        assert!(EnsembleFile::read(dir.path()).unwrap_err().to_string().contains("ensemble.json"));
    }
}
