//! How `eval` scores one dive's decisions against its ground truth, and the report's figures
//! (shared with the operating-curve sweep, which scores every setting the same way).

use crate::replay::ReplayOutcome;
use crate::shared::{percentile, secs};
use anyhow::Result;
use diverwatch_core::monitor::{AlertKind, MonitorEvent};
use diverwatch_proto::{DiverStateKind, GroundTruthLabel, KeyExpr, Topic};
use diverwatch_recording::RecordingReader;
use serde::Serialize;
use std::collections::BTreeMap;

/// One true stop and what the chain did about it.
#[derive(Debug, Clone, Serialize)]
pub struct StopResult {
    pub seed: u64,
    pub track: u32,
    pub stop_s: f64,
    /// Seconds from the true stop to the stop alert; `None`: missed.
    pub alert_after_s: Option<f64>,
    /// Seconds from the true stop to the first alert of any kind about this diver (the stop
    /// alert, or the LOST alert of a limp diver who drifted out of the camera's view): when the
    /// supervisor is first told. `None`: never.
    pub any_alert_after_s: Option<f64>,
    /// Share of the camera frames in the [`AFTER_STOP_S`] after the stop in which the diver was
    /// in view (ground truth). No camera cue exists while a limp diver is out of view.
    pub in_view_after_stop: f64,
}

/// How long after a stop [`StopResult::in_view_after_stop`] looks.
pub const AFTER_STOP_S: f64 = 30.0;

/// Alert-delay figures of a set of stops.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DelayFigures {
    pub stops: usize,
    pub missed: usize,
    pub median_s: Option<f64>,
    pub p95_s: Option<f64>,
    pub max_s: Option<f64>,
}

impl DelayFigures {
    pub(super) fn of(delays: impl Iterator<Item = Option<f64>>) -> DelayFigures {
        let all: Vec<Option<f64>> = delays.collect();
        let mut d: Vec<f64> = all.iter().flatten().copied().collect();
        d.sort_by(f64::total_cmp);
        DelayFigures { stops: all.len(), missed: all.len() - d.len(), median_s: percentile(&d, 0.5), p95_s: percentile(&d, 0.95), max_s: d.last().copied() }
    }
}

/// A stop alert for a diver who had not stopped.
#[derive(Debug, Clone, Serialize)]
pub struct FalseAlarm {
    pub seed: u64,
    pub track: u32,
    pub at_s: f64,
    /// What the diver was doing then (ground truth).
    pub activity: String,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EvalReport {
    pub model: String,
    /// The scenario file the dives came from (its name, e.g. `long-glides`); `None`: the
    /// command line's dives.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
    /// The lifter the 3D poses came from (`None`: the simulator's observation model).
    pub lifter: Option<String>,
    pub synthetic: bool,
    pub dives: usize,
    pub divers_per_dive: usize,
    pub dive_s: f64,
    pub vote_interval_s: f64,
    /// The decision rule when it is not the paper's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rule: Option<String>,
    pub seeds: (u64, u64),
    pub stops: usize,
    pub missed: usize,
    pub alert_delay_median_s: Option<f64>,
    pub alert_delay_p95_s: Option<f64>,
    pub alert_delay_max_s: Option<f64>,
    /// The stop alert, over the stops whose diver stayed in view for all of the
    /// [`AFTER_STOP_S`] after the stop (what a camera can judge).
    pub stops_in_view: DelayFigures,
    /// The stop alert, over the stops whose diver was out of view some of that time.
    pub stops_leaving_view: DelayFigures,
    /// The first alert of any kind (stop, or LOST), over all stops.
    pub any_alert: DelayFigures,
    pub swimming_diver_hours: f64,
    pub false_alarms: usize,
    pub false_alarms_per_diver_hour: f64,
    /// LOST alerts about a diver who had not stopped (out of view for the LOST alert time): not
    /// false stop alarms, but alarms a supervisor hears all the same.
    pub lost_alerts_swimming: usize,
    pub lost_alerts_swimming_per_diver_hour: f64,
    /// Episodes of a diver leaving view for longer than the LOST time.
    pub left_view: usize,
    pub lost_delay_median_s: Option<f64>,
    pub lost_delay_max_s: Option<f64>,
    pub stale_decisions: usize,
    /// Window predictions that match the ground truth at the window's end.
    pub window_accuracy: f64,
    /// Of the windows labelled not swimming, the fraction predicted so.
    pub window_recall_not_swimming: f64,
    /// The window's length in steps and its step, seconds (the model card's N and dt): what the
    /// majority labels below are taken over. 0 when unknown (the sweep), and then the two
    /// majority figures are not computed.
    pub window_steps: usize,
    pub window_dt_s: f64,
    /// The same two figures with each window labelled as the training set labels it: by the
    /// majority of its steps' ground truth (a tie is not swimming), not by the truth at its end.
    /// The figures above count the windows that end 0-2.5 s after a stop, still mostly
    /// swimming, as not swimming, which no classifier trained on majority labels is meant to
    /// call so.
    pub window_accuracy_majority: Option<f64>,
    pub window_recall_not_swimming_majority: Option<f64>,
    #[serde(skip)]
    pub(super) window_counts: [[u64; 2]; 2],
    #[serde(skip)]
    pub(super) window_counts_majority: [[u64; 2]; 2],
    #[serde(skip)]
    pub(super) lost_delays: Vec<f64>,
    pub stop_results: Vec<StopResult>,
    pub false_alarm_list: Vec<FalseAlarm>,
}

/// Per-diver ground truth: (capture ns, swimming, in view, activity) per frame.
pub(super) type Truth = BTreeMap<u32, Vec<(i64, bool, bool, String)>>;

pub(super) fn truth(reader: &RecordingReader) -> Result<Truth> {
    let mut out = Truth::new();
    for m in reader.messages()? {
        let m = m?;
        let Some(KeyExpr { topic: Topic::Label { track }, .. }) = KeyExpr::parse(&m.topic) else { continue };
        let l: GroundTruthLabel = reader.decode(&m)?;
        out.entry(track).or_default().push((l.header.capture_ns, l.swimming == 1, l.in_view, l.activity));
    }
    Ok(out)
}

/// Whether the window of `steps` steps of `dt_ns` ending at `end_ns` is labelled swimming, as
/// the training set labels windows ([`crate::recorded_windows::swimming_steps`]); `None` when
/// the truth does not cover the window.
fn majority_swimming(frames: &[(i64, bool, bool, String)], end_ns: i64, steps: usize, dt_ns: i64) -> Option<bool> {
    let start = end_ns.checked_sub(dt_ns.checked_mul(i64::try_from(steps.checked_sub(1)?).ok()?)?)?;
    let swimming = crate::recorded_windows::swimming_steps(frames, |f| f.0, |f| f.1, start, steps, dt_ns)?;
    Some(crate::recorded_windows::is_swimming_window(swimming, steps))
}

/// Scores one dive's decisions against its ground truth, adding to `r`.
pub(super) fn score_dive(r: &mut EvalReport, seed: u64, stops: &[(u32, i64)], truth: &Truth, outcome: &ReplayOutcome, lost_after_s: f64) {
    let is_stop_alert = |k: &AlertKind| matches!(k, AlertKind::Stopped | AlertKind::NeverSwimming);
    for (&track, frames) in truth {
        let stop = stops.iter().find(|(t, _)| *t == track).map(|&(_, s)| s);
        // Swimming time: frames labelled swimming, each worth the time to the next frame.
        for w in frames.windows(2) {
            if w[0].1 {
                r.swimming_diver_hours += secs(w[1].0 - w[0].0) / 3600.0;
            }
        }
        let alerts: Vec<i64> = outcome
            .decisions
            .iter()
            .filter(|d| d.track_id == track)
            .filter_map(|d| match &d.event {
                MonitorEvent::AlertRaised { kind, at_ns, .. } if is_stop_alert(kind) => Some(*at_ns),
                _ => None,
            })
            .collect();
        for d in outcome.decisions.iter().filter(|d| d.track_id == track) {
            if let MonitorEvent::AlertRaised { kind: AlertKind::Lost, at_ns, .. } = &d.event
                && stop.is_none_or(|s| *at_ns < s)
            {
                r.lost_alerts_swimming += 1;
            }
        }
        for &at in alerts.iter().filter(|&&at| stop.is_none_or(|s| at < s)) {
            let activity = frames.iter().rev().find(|f| f.0 <= at).map(|f| f.3.clone()).unwrap_or_default();
            r.false_alarms += 1;
            r.false_alarm_list.push(FalseAlarm { seed, track, at_s: secs(at), activity });
        }
        if let Some(s) = stop {
            let first = alerts.iter().copied().filter(|&at| at >= s).min();
            let first_any = outcome
                .decisions
                .iter()
                .filter(|d| d.track_id == track)
                .filter_map(|d| match &d.event {
                    MonitorEvent::AlertRaised { kind, at_ns, .. } if (is_stop_alert(kind) || matches!(kind, AlertKind::Lost)) && *at_ns >= s => Some(*at_ns),
                    _ => None,
                })
                .min();
            let after: Vec<bool> = frames.iter().filter(|f| f.0 >= s && secs(f.0 - s) <= AFTER_STOP_S).map(|f| f.2).collect();
            let in_view_after_stop = if after.is_empty() { 0.0 } else { after.iter().filter(|&&v| v).count() as f64 / after.len() as f64 };
            r.stops += 1;
            r.stop_results.push(StopResult {
                seed,
                track,
                stop_s: secs(s),
                alert_after_s: first.map(|a| secs(a - s)),
                any_alert_after_s: first_any.map(|a| secs(a - s)),
                in_view_after_stop,
            });
        }
        // Leaving view: a run of out-of-view frames longer than the LOST time + 1 s.
        let mut i = 0;
        while i < frames.len() {
            if frames[i].2 {
                i += 1;
                continue;
            }
            let left = frames[i].0;
            let mut j = i;
            while j < frames.len() && !frames[j].2 {
                j += 1;
            }
            let back = frames.get(j).map_or(outcome.end_ns, |f| f.0);
            if secs(back - left) > lost_after_s + 1.0 {
                r.left_view += 1;
                let lost = outcome.decisions.iter().find_map(|d| match &d.event {
                    MonitorEvent::StateChanged { to: DiverStateKind::Lost, at_ns, .. } if d.track_id == track && *at_ns >= left && *at_ns <= back => {
                        Some(secs(at_ns - left))
                    }
                    _ => None,
                });
                if let Some(l) = lost {
                    r.lost_delays.push(l);
                }
            }
            i = j;
        }
    }
    let dt_ns = (r.window_dt_s * 1e9).round() as i64;
    for (_, track, end_ns, label) in &outcome.predictions {
        let Some(frames) = truth.get(track) else { continue };
        let Some(f) = frames.iter().rev().find(|f| f.0 <= *end_ns) else { continue };
        r.window_counts[usize::from(f.1)][usize::from(*label != 0)] += 1;
        if r.window_steps > 0
            && let Some(swimming) = majority_swimming(frames, *end_ns, r.window_steps, dt_ns)
        {
            r.window_counts_majority[usize::from(swimming)][usize::from(*label != 0)] += 1;
        }
    }
    r.stale_decisions += outcome.decisions.iter().filter(|d| matches!(d.event, MonitorEvent::StateChanged { to: DiverStateKind::Stale, .. })).count();
}

impl EvalReport {
    /// The summary figures from what [`score_dive`] gathered (call once, after the last dive).
    pub(super) fn finish(&mut self) {
        let r = self;
        let mut delays: Vec<f64> = r.stop_results.iter().filter_map(|s| s.alert_after_s).collect();
        delays.sort_by(f64::total_cmp);
        r.missed = r.stops - delays.len();
        r.alert_delay_median_s = percentile(&delays, 0.5);
        r.alert_delay_p95_s = percentile(&delays, 0.95);
        r.alert_delay_max_s = delays.last().copied();
        let in_view = |s: &&StopResult| s.in_view_after_stop >= 1.0;
        r.stops_in_view = DelayFigures::of(r.stop_results.iter().filter(in_view).map(|s| s.alert_after_s));
        r.stops_leaving_view = DelayFigures::of(r.stop_results.iter().filter(|s| !in_view(s)).map(|s| s.alert_after_s));
        r.any_alert = DelayFigures::of(r.stop_results.iter().map(|s| s.any_alert_after_s));
        r.false_alarms_per_diver_hour = if r.swimming_diver_hours > 0.0 { r.false_alarms as f64 / r.swimming_diver_hours } else { f64::NAN };
        r.lost_alerts_swimming_per_diver_hour = if r.swimming_diver_hours > 0.0 { r.lost_alerts_swimming as f64 / r.swimming_diver_hours } else { f64::NAN };
        let c = r.window_counts;
        let total = (c[0][0] + c[0][1] + c[1][0] + c[1][1]).max(1) as f64;
        r.window_accuracy = (c[0][0] + c[1][1]) as f64 / total;
        r.window_recall_not_swimming = c[0][0] as f64 / (c[0][0] + c[0][1]).max(1) as f64;
        if r.window_steps > 0 {
            let m = r.window_counts_majority;
            let total = (m[0][0] + m[0][1] + m[1][0] + m[1][1]).max(1) as f64;
            r.window_accuracy_majority = Some((m[0][0] + m[1][1]) as f64 / total);
            r.window_recall_not_swimming_majority = Some(m[0][0] as f64 / (m[0][0] + m[0][1]).max(1) as f64);
        }
        let mut lost = std::mem::take(&mut r.lost_delays);
        lost.sort_by(f64::total_cmp);
        r.lost_delay_median_s = percentile(&lost, 0.5);
        r.lost_delay_max_s = lost.last().copied();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_is_labelled_by_the_majority_of_its_steps_as_training_labels_it() {
        // 10 Hz truth: swimming until 10.0 s, still after.
        let frames: Vec<(i64, bool, bool, String)> = (0..200).map(|i| (i * 100_000_000, i < 100, true, String::new())).collect();
        let dt = 100_000_000;
        // A 50-step window ending 2.0 s after the stop: 29 of its steps swimming.
        assert_eq!(majority_swimming(&frames, 12_000_000_000, 50, dt), Some(true));
        // 25 of 50: a tie, labelled not swimming (as `2 * swimming > n` in training).
        assert_eq!(majority_swimming(&frames, 12_400_000_000, 50, dt), Some(false));
        assert_eq!(majority_swimming(&frames, 12_300_000_000, 50, dt), Some(true));
        // Not covered by the truth: no label.
        assert_eq!(majority_swimming(&frames, 4_000_000_000, 50, dt), None);
        assert_eq!(majority_swimming(&frames, i64::MIN, 50, dt), None);
    }
}
