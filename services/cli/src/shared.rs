//! What several subcommands share: the shipped models, the monitor's settings from flags, how
//! states and numbers are put on screen. Subcommands import this, never each other's modules
//! for it, so no two modules depend on each other.

use anyhow::anyhow;
use anyhow::{Context, Result};
use diverwatch_core::monitor::MonitorConfig;
use diverwatch_pipeline::Clock;
use diverwatch_proto::DiverStateKind;
use diverwatch_recording::RecordingReader;
use std::time::{Duration, Instant};

/// The classifier shipped with the repository, relative to its root: trained on the simulator's
/// observation model (the demo, `replay`, the services, `eval` without a lifter).
pub const DEFAULT_MODEL: &str = "models/default/cnn_cw-limbs";

/// The feature layout of [`DEFAULT_MODEL`] and [`DEFAULT_CAMERA_MODEL`]: what the features
/// stage (`imu`) computes unless told otherwise.
pub const DEFAULT_LAYOUT: &str = "limbs";

/// The paper's layout (translational accelerations only), trained on simulated trials: what
/// `analyse` runs on real video, where the cues models do not transfer (README, "The whole
/// chain on real video": an upright walker's posture reads as a limp diver's).
pub const PAPER_LAYOUT_MODEL: &str = "models/default/cnn_cw-trans";

/// The camera path's classifier: trained on poses lifted by `lifter-causal` from the simulated
/// detector's 2D tracks (`analyse`, `eval --lifter`).
pub const DEFAULT_CAMERA_MODEL: &str = "models/default/cnn_cw-limbs-lifted";

/// The shipped default lifter (centred).
pub const DEFAULT_LIFTER: &str = "models/default/lifter-centred";

/// The monitor's settings, with the consistency check's vote interval overridden when given.
pub fn monitor_config(vote_interval_s: Option<f64>) -> Result<MonitorConfig> {
    let mut cfg = MonitorConfig::default();
    if let Some(v) = vote_interval_s {
        if !(v.is_finite() && v >= 0.0) {
            anyhow::bail!("--vote-interval-s must be a number of seconds >= 0, got {v}");
        }
        cfg.vote_interval_ns = (v * 1e9).round() as i64;
    }
    cfg.validate().context("monitor configuration")?;
    Ok(cfg)
}

pub fn state_name(s: DiverStateKind) -> &'static str {
    use DiverStateKind::*;
    match s {
        Unknown => "UNKNOWN",
        Swimming => "SWIMMING",
        NotSwimming => "NOT_SWIMMING",
        Lost => "LOST",
        Stale => "STALE",
    }
}

/// Whether the recording says it is synthetic (outputs made from it are marked so too).
pub fn is_synthetic(reader: &RecordingReader) -> bool {
    reader.metadata(diverwatch_proto::RECORDING_METADATA).ok().flatten().is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"))
}

/// Median of the finite values (mean of the middle two for an even count); `None` for none.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 { v[m] } else { (v[m - 1] + v[m]) / 2.0 })
}

/// A duration in milliseconds.
pub fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Linear-interpolated percentile `q` in [0, 1] of sorted `v`.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64))
}

/// The chain's clock where a subcommand reports what each stage cost: wall time since it
/// was made.
pub struct WallClock(Instant);

impl WallClock {
    pub fn boxed() -> Box<dyn Clock> {
        Box::new(WallClock(Instant::now()))
    }
}

impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
}

pub fn secs(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

/// Warns on stderr when a classifier is fed other poses than it was trained on: poses lifted by
/// `lifter` on the camera path (and then when the card names other lifters), the simulator's
/// observation model otherwise.
/// Every member of an ensemble is checked.
pub fn warn_pose_source(model: &diverwatch_models::LoadedModel, lifter: Option<&diverwatch_proto::LifterIdentity>) {
    let fed = if lifter.is_some() { diverwatch_proto::PoseSource::Lifted } else { diverwatch_proto::PoseSource::SimulatedObservation };
    let ensemble = model.members() > 1;
    for (i, card) in model.member_cards().enumerate() {
        let warnings = [card.pose_source_warning(fed), lifter.and_then(|l| card.lifter_warning(l))];
        for w in warnings.into_iter().flatten() {
            let member = if ensemble { format!("ensemble member {}: ", i + 1) } else { String::new() };
            eprintln!("warning: {member}{w}");
        }
    }
}

/// Fonts tried in order (Debian's fonts-dejavu-core; the set-up script installs it).
const FONTS: [&str; 2] = ["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "/usr/share/fonts/TTF/DejaVuSans.ttf"];

/// Registers the plots' font with plotters (`plot`, `calibrate`, `eval --sweep`).
pub fn register_font() -> Result<()> {
    let path = FONTS
        .iter()
        .find(|p| std::path::Path::new(p).exists())
        .ok_or_else(|| anyhow!("no font for the plot's text: install Debian's fonts-dejavu-core (scripts/setup.sh does)"))?;
    let bytes = std::fs::read(path).with_context(|| format!("cannot read font {path}"))?;
    // plotters keeps fonts for the life of the process.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes).map_err(|_| anyhow!("{path} is not a usable font"))
}

#[cfg(test)]
mod tests {
    use super::{median, percentile};

    #[test]
    fn medians_of_odd_even_and_empty_lists() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn percentiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), Some(3.0));
        assert_eq!(percentile(&v, 0.95), Some(4.8));
        assert_eq!(percentile(&v, 1.0), Some(5.0));
        assert_eq!(percentile(&[], 0.5), None);
    }

    #[test]
    fn the_default_layout_is_the_default_models_layout() {
        // The features stage computes DEFAULT_LAYOUT unless told otherwise; the shipped
        // classifiers refuse windows of another layout.
        let root = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR"));
        for model in [super::DEFAULT_MODEL, super::DEFAULT_CAMERA_MODEL] {
            let card = diverwatch_models::card::ModelCard::load(&root.join(model)).unwrap();
            assert_eq!(card.layout.name(), super::DEFAULT_LAYOUT, "{model}");
        }
    }
}
