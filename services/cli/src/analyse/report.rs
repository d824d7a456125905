//! What `analyse` reports: per track (time in each state, predictions, alerts, how fast the
//! person crosses the image), tracks grouped by that speed, and each stage's cost per frame.

use crate::shared::{ms, percentile};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;

/// What one stage cost per frame.
#[derive(Debug, Clone, Serialize)]
pub struct StageCost {
    pub stage: String,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub total_s: f64,
}

/// One track's outcome.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackReport {
    pub track: u32,
    pub first_s: f64,
    pub last_s: f64,
    pub poses_2d: u64,
    pub lifted: u64,
    pub predictions: u64,
    /// Predictions that said "moving" (swimming).
    pub moving_predictions: u64,
    /// Seconds in each monitor state while the track was in view (from its first 2D pose to
    /// its last lifted pose).
    pub seconds: BTreeMap<String, f64>,
    /// Alerts raised, by kind.
    pub alerts: BTreeMap<String, u64>,
    /// Times the monitor turned the track LOST while the tracker still saw the person (before
    /// its last 2D pose): what a lifter delay nobody accounts for would cause.
    pub lost_in_view: u64,
    /// How fast the person moves across the image: the median, over every 1 s span of the
    /// track, of the box centre's displacement in box heights per second. Measured on the 2D
    /// boxes alone, independent of the lifter and the classifier.
    pub image_speed: f64,
}

/// Image speed (box heights per second) from which a track counts as crossing the scene: a
/// walking person at any distance from the camera; standing or shuffling people stay below.
pub const CROSSING_SPEED: f64 = 0.3;

/// The tracks with predictions of one speed class, summed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SpeedGroup {
    /// `crossing` (image speed >= [`CROSSING_SPEED`]) or `slower`.
    pub group: String,
    pub tracks: u64,
    pub predictions: u64,
    pub moving_predictions: u64,
    /// Seconds SWIMMING and NOT_SWIMMING (the decided time).
    pub seconds_swimming: f64,
    pub seconds_not_swimming: f64,
    pub alerts: BTreeMap<String, u64>,
}

/// The tracks with at least one prediction and a known image speed, in two classes: people
/// crossing the image and slower ones.
pub fn speed_groups(tracks: &[TrackReport]) -> [SpeedGroup; 2] {
    let mut groups = [SpeedGroup { group: "crossing".into(), ..SpeedGroup::default() }, SpeedGroup { group: "slower".into(), ..SpeedGroup::default() }];
    for t in tracks.iter().filter(|t| t.predictions > 0 && t.image_speed.is_finite()) {
        let g = &mut groups[usize::from(t.image_speed < CROSSING_SPEED)];
        g.tracks += 1;
        g.predictions += t.predictions;
        g.moving_predictions += t.moving_predictions;
        g.seconds_swimming += t.seconds.get("SWIMMING").copied().unwrap_or(0.0);
        g.seconds_not_swimming += t.seconds.get("NOT_SWIMMING").copied().unwrap_or(0.0);
        for (k, v) in &t.alerts {
            *g.alerts.entry(k.clone()).or_default() += v;
        }
    }
    groups
}

#[derive(Debug, Clone, Serialize)]
pub struct AnalyseReport {
    pub source: String,
    pub detector: String,
    pub lifter: String,
    pub lifter_variant: String,
    pub model: String,
    pub frames: u64,
    pub detections: u64,
    pub tracked_poses: u64,
    pub identities: u64,
    pub lifted_poses: u64,
    pub windows: u64,
    pub predictions: u64,
    pub refused: u64,
    pub tracks: Vec<TrackReport>,
    /// The tracks with predictions by image speed (see [`speed_groups`]).
    pub by_image_speed: [SpeedGroup; 2],
    /// Per frame, over every frame of the run; the lift and downstream stages summed over the
    /// people in the frame.
    pub stages: Vec<StageCost>,
    pub wall_s: f64,
}

pub(super) fn cost(stage: &str, v: &[Duration]) -> StageCost {
    let mut x: Vec<f64> = v.iter().map(|&d| ms(d)).collect();
    x.sort_by(f64::total_cmp);
    StageCost {
        stage: stage.to_string(),
        median_ms: percentile(&x, 0.5).unwrap_or(f64::NAN),
        p95_ms: percentile(&x, 0.95).unwrap_or(f64::NAN),
        total_s: v.iter().sum::<Duration>().as_secs_f64(),
    }
}

/// Median over 1 s spans of the box centre's speed in box heights per second.
pub(super) fn image_speed(boxes: &[(i64, [f32; 4])]) -> f64 {
    let centre = |b: &[f32; 4]| ((b[0] + b[2]) as f64 / 2.0, (b[1] + b[3]) as f64 / 2.0);
    let mut speeds = Vec::new();
    let mut j = 0;
    for (i, (t0, b0)) in boxes.iter().enumerate() {
        j = j.max(i);
        while j < boxes.len() && boxes[j].0 - t0 < 1_000_000_000 {
            j += 1;
        }
        let Some((t1, b1)) = boxes.get(j) else { break };
        let ((x0, y0), (x1, y1)) = (centre(b0), centre(b1));
        let height = f64::from((b0[3] - b0[1]).max(1.0));
        speeds.push((x1 - x0).hypot(y1 - y0) / height / ((t1 - t0) as f64 * 1e-9));
    }
    speeds.sort_by(f64::total_cmp);
    percentile(&speeds, 0.5).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_speed_is_box_heights_per_second() {
        // A 100 px tall box moving 50 px per 0.1 s: 5 box heights per second.
        let moving: Vec<(i64, [f32; 4])> = (0..30).map(|i| (i * 100_000_000, [50.0 * i as f32, 0.0, 50.0 * i as f32 + 40.0, 100.0])).collect();
        assert!((image_speed(&moving) - 5.0).abs() < 1e-6, "{}", image_speed(&moving));
        let still: Vec<(i64, [f32; 4])> = (0..30).map(|i| (i * 100_000_000, [10.0, 0.0, 50.0, 100.0])).collect();
        assert_eq!(image_speed(&still), 0.0);
        // Shorter than a second: no span, no speed.
        assert!(image_speed(&still[..5]).is_nan());
    }

    #[test]
    fn tracks_are_summed_by_image_speed() {
        let track = |speed: f64, predictions: u64, moving: u64, swimming: f64| TrackReport {
            predictions,
            moving_predictions: moving,
            image_speed: speed,
            seconds: [("SWIMMING".to_string(), swimming), ("NOT_SWIMMING".to_string(), 1.0), ("UNKNOWN".to_string(), 7.0)].into(),
            alerts: [("stopped".to_string(), 1)].into(),
            ..TrackReport::default()
        };
        let tracks = [track(0.5, 10, 9, 4.0), track(0.3, 20, 10, 2.0), track(0.1, 5, 1, 0.0), track(f64::NAN, 5, 5, 3.0), track(0.9, 0, 0, 0.0)];
        let [crossing, slower] = speed_groups(&tracks);
        // The NaN-speed track and the one without predictions are left out.
        assert_eq!((crossing.tracks, crossing.predictions, crossing.moving_predictions), (2, 30, 19));
        assert_eq!((crossing.seconds_swimming, crossing.seconds_not_swimming), (6.0, 2.0));
        assert_eq!(crossing.alerts["stopped"], 2);
        assert_eq!((slower.tracks, slower.predictions, slower.moving_predictions, slower.group.as_str()), (1, 5, 1, "slower"));
    }
}
