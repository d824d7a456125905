//! How `eval` scores one dive's decisions against its ground truth, and the report's figures
//! (shared with the operating-curve sweep, which scores every setting the same way).

use crate::replay::ReplayOutcome;
use crate::shared::{percentile, secs};
use anyhow::Result;
use diverwatch_core::layout::JOINTS;
use diverwatch_core::monitor::{AlertKind, MonitorConfig, MonitorEvent};
use diverwatch_proto::{DiverStateKind, GroundTruthLabel, KeyExpr, Pose3d, PoseFrame, Topic};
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
    /// For how long the diver had been doing it (ground truth): a glide's false alarm after 5 s
    /// of gliding is another thing than one 1 s into a kick.
    pub activity_for_s: f64,
    /// The diver's body pose class then (`prone_down`, `upright`, ...; ground truth).
    pub posture: String,
    /// How the camera saw the diver then (ground truth); `None` without a truth pose.
    #[serde(flatten)]
    pub view: Option<ViewGeometry>,
}

/// Where a diver was relative to the camera (from the simulator's true 3D pose, camera frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ViewGeometry {
    /// Distance from the camera to the middle of the hips, metres.
    pub range_m: f64,
    /// Angle between the body's long axis (hips to shoulders) and the line of sight, degrees:
    /// 0 = seen end-on (head or fins toward the camera, limb motion mostly in depth), 90 = side-on.
    pub end_on_deg: f64,
}

impl ViewGeometry {
    /// From a true pose in the camera frame (canonical joints: shoulders 0, 1, hips 6, 7);
    /// `None` for a degenerate one.
    pub fn of(joints: &[[f64; 3]]) -> Option<ViewGeometry> {
        if joints.len() != JOINTS {
            return None;
        }
        let mid = |a: usize, b: usize| -> [f64; 3] { std::array::from_fn(|k| 0.5 * (joints[a][k] + joints[b][k])) };
        let (hips, shoulders) = (mid(6, 7), mid(0, 1));
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let axis: [f64; 3] = std::array::from_fn(|k| shoulders[k] - hips[k]);
        let (range, length) = (norm(hips), norm(axis));
        if !(range > 1e-6 && length > 1e-6 && range.is_finite() && length.is_finite()) {
            return None;
        }
        let cos = (axis[0] * hips[0] + axis[1] * hips[1] + axis[2] * hips[2]).abs() / (range * length);
        Some(ViewGeometry { range_m: range, end_on_deg: cos.clamp(0.0, 1.0).acos().to_degrees() })
    }
}

/// False alarms per swimming diver-hour in bands of one quantity (range, view angle,
/// activity): where the alarms come from, against how much swimming was seen there.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Band {
    pub band: String,
    pub swimming_diver_hours: f64,
    pub false_alarms: usize,
    pub false_alarms_per_diver_hour: f64,
}

/// The bands of [`EvalReport::false_alarms_by`].
#[derive(Debug, Clone, Default, Serialize)]
pub struct BandTables {
    pub range: Vec<Band>,
    pub end_on: Vec<Band>,
    pub activity: Vec<Band>,
}

/// Range bands, metres (the simulated robot keeps 3-5 m from its group of divers, up to 7 m to
/// keep them all in view: `rig.distance_range_m`, `rig.max_distance_m`; a diver may be nearer or
/// farther than the group's centre).
pub(crate) const RANGE_BANDS_M: [f64; 4] = [3.0, 5.0, 7.0, 9.0];
/// View-angle bands, degrees from end-on.
const END_ON_BANDS_DEG: [f64; 2] = [30.0, 60.0];

/// The name of band `i` of `edges` (0 = below the first edge, `edges.len()` = from the last).
fn band(edges: &[f64], unit: &str, i: usize) -> String {
    match i {
        0 => format!("< {}{unit}", edges[0]),
        i if i < edges.len() => format!("{}-{}{unit}", edges[i - 1], edges[i]),
        _ => format!(">= {}{unit}", edges[edges.len() - 1]),
    }
}

/// The band of `edges` that `v` falls in.
pub(crate) fn band_name(edges: &[f64], unit: &str, v: f64) -> String {
    band(edges, unit, edges.iter().position(|&e| v < e).unwrap_or(edges.len()))
}

/// Every band of `edges`, in order, so that empty ones show too.
pub(crate) fn band_names(edges: &[f64], unit: &str) -> Vec<String> {
    (0..=edges.len()).map(|i| band(edges, unit, i)).collect()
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
    /// Of those, the alerts whose diver was in view (ground truth) for at least half of the
    /// monitor's time from the last sighting to the alert, before it: the camera saw him, the
    /// chain did not.
    pub lost_alerts_swimming_in_view: usize,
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
    /// False alarms per swimming diver-hour by the diver's range from the camera, by the angle
    /// of the body to the line of sight, and by activity (ground truth): where they come from.
    pub false_alarms_by: BandTables,
    /// Swimming diver-hours and false alarms gathered per band (range, angle, activity).
    #[serde(skip)]
    pub(super) band_counts: [BTreeMap<String, (f64, usize)>; 3],
    pub stop_results: Vec<StopResult>,
    pub false_alarm_list: Vec<FalseAlarm>,
}

/// One frame of a diver's ground truth.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct TruthFrame {
    pub t_ns: i64,
    pub swimming: bool,
    pub in_view: bool,
    pub activity: String,
    pub posture: String,
    pub view: Option<ViewGeometry>,
}

/// Per-diver ground truth, frame by frame.
pub(super) type Truth = BTreeMap<u32, Vec<TruthFrame>>;

pub(super) fn truth(reader: &RecordingReader) -> Result<Truth> {
    let mut out = Truth::new();
    let mut views: BTreeMap<(u32, i64), ViewGeometry> = BTreeMap::new();
    for m in reader.messages()? {
        let m = m?;
        match KeyExpr::parse(&m.topic) {
            Some(KeyExpr { topic: Topic::Label { track }, .. }) => {
                let l: GroundTruthLabel = reader.decode(&m)?;
                let frame = TruthFrame {
                    t_ns: l.header.capture_ns,
                    swimming: l.swimming == 1,
                    in_view: l.in_view,
                    activity: l.activity,
                    posture: l.posture,
                    view: None,
                };
                out.entry(track).or_default().push(frame);
            }
            Some(KeyExpr { topic: Topic::TruthPose3d { track }, .. }) => {
                let p: Pose3d = reader.decode(&m)?;
                if p.frame == PoseFrame::Camera
                    && let Some(v) = ViewGeometry::of(&p.joints)
                {
                    views.insert((track, p.header.capture_ns), v);
                }
            }
            _ => {}
        }
    }
    for (track, frames) in out.iter_mut() {
        for f in frames {
            f.view = views.get(&(*track, f.t_ns)).copied();
        }
    }
    Ok(out)
}

/// Whether the window of `steps` steps of `dt_ns` ending at `end_ns` is labelled swimming, as
/// the training set labels windows ([`crate::recorded_windows::swimming_steps`]); `None` when
/// the truth does not cover the window.
fn majority_swimming(frames: &[TruthFrame], end_ns: i64, steps: usize, dt_ns: i64) -> Option<bool> {
    let start = end_ns.checked_sub(dt_ns.checked_mul(i64::try_from(steps.checked_sub(1)?).ok()?)?)?;
    let swimming = crate::recorded_windows::swimming_steps(frames, |f| f.t_ns, |f| f.swimming, start, steps, dt_ns)?;
    Some(crate::recorded_windows::is_swimming_window(swimming, steps))
}

/// The bands frame `f` falls in: range, view angle, activity (`None` where it has no view).
fn bands_of(f: &TruthFrame) -> [Option<String>; 3] {
    [f.view.map(|v| band_name(&RANGE_BANDS_M, " m", v.range_m)), f.view.map(|v| band_name(&END_ON_BANDS_DEG, " deg", v.end_on_deg)), Some(f.activity.clone())]
}

/// Seconds the diver of `frames` had been doing what frame `i` says when it was taken.
fn activity_for_s(frames: &[TruthFrame], i: usize) -> f64 {
    let start = frames[..=i].iter().rev().take_while(|f| f.activity == frames[i].activity).last().map_or(frames[i].t_ns, |f| f.t_ns);
    secs(frames[i].t_ns - start)
}

/// The fraction of `frames` from `from_ns` to `to_ns` in which the diver was in view; 0 when none.
fn in_view_fraction(frames: &[TruthFrame], from_ns: i64, to_ns: i64) -> f64 {
    let here: Vec<bool> = frames.iter().filter(|f| f.t_ns >= from_ns && f.t_ns <= to_ns).map(|f| f.in_view).collect();
    if here.is_empty() { 0.0 } else { here.iter().filter(|&&v| v).count() as f64 / here.len() as f64 }
}

/// Scores one dive's decisions against its ground truth, adding to `r`.
/// `monitor` is the configuration the decisions were made with (its LOST times).
pub(super) fn score_dive(r: &mut EvalReport, seed: u64, stops: &[(u32, i64)], truth: &Truth, outcome: &ReplayOutcome, monitor: &MonitorConfig) {
    let lost_after_s = secs(monitor.lost_after_ns);
    let is_stop_alert = |k: &AlertKind| matches!(k, AlertKind::Stopped | AlertKind::NeverSwimming);
    for (&track, frames) in truth {
        let stop = stops.iter().find(|(t, _)| *t == track).map(|&(_, s)| s);
        // Swimming time: frames labelled swimming, each worth the time to the next frame.
        for w in frames.windows(2) {
            if w[0].swimming {
                let hours = secs(w[1].t_ns - w[0].t_ns) / 3600.0;
                r.swimming_diver_hours += hours;
                for (counts, band) in r.band_counts.iter_mut().zip(bands_of(&w[0])) {
                    if let Some(b) = band {
                        counts.entry(b).or_default().0 += hours;
                    }
                }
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
                if in_view_fraction(frames, at_ns.saturating_sub(monitor.lost_alert_after_ns), *at_ns) >= 0.5 {
                    r.lost_alerts_swimming_in_view += 1;
                }
            }
        }
        for &at in alerts.iter().filter(|&&at| stop.is_none_or(|s| at < s)) {
            r.false_alarms += 1;
            let Some(i) = frames.iter().rposition(|f| f.t_ns <= at) else {
                r.false_alarm_list.push(FalseAlarm {
                    seed,
                    track,
                    at_s: secs(at),
                    activity: String::new(),
                    activity_for_s: 0.0,
                    posture: String::new(),
                    view: None,
                });
                continue;
            };
            let f = &frames[i];
            for (counts, band) in r.band_counts.iter_mut().zip(bands_of(f)) {
                if let Some(b) = band {
                    counts.entry(b).or_default().1 += 1;
                }
            }
            r.false_alarm_list.push(FalseAlarm {
                seed,
                track,
                at_s: secs(at),
                activity: f.activity.clone(),
                activity_for_s: activity_for_s(frames, i),
                posture: f.posture.clone(),
                view: f.view,
            });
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
            let in_view_after_stop = in_view_fraction(frames, s, s + (AFTER_STOP_S * 1e9) as i64);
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
            if frames[i].in_view {
                i += 1;
                continue;
            }
            let left = frames[i].t_ns;
            let mut j = i;
            while j < frames.len() && !frames[j].in_view {
                j += 1;
            }
            let back = frames.get(j).map_or(outcome.end_ns, |f| f.t_ns);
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
        let Some(f) = frames.iter().rev().find(|f| f.t_ns <= *end_ns) else { continue };
        r.window_counts[usize::from(f.swimming)][usize::from(*label != 0)] += 1;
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
        let table = |counts: &BTreeMap<String, (f64, usize)>, order: Vec<String>| -> Vec<Band> {
            // The bands in `order` first (empty ones too), then any other in name order.
            let mut names = order;
            names.extend(counts.keys().filter(|k| !names.contains(k)).cloned().collect::<Vec<_>>());
            names
                .into_iter()
                .map(|band| {
                    let (hours, alarms) = counts.get(&band).copied().unwrap_or_default();
                    Band {
                        band,
                        swimming_diver_hours: hours,
                        false_alarms: alarms,
                        false_alarms_per_diver_hour: if hours > 0.0 { alarms as f64 / hours } else { f64::NAN },
                    }
                })
                .collect()
        };
        r.false_alarms_by = BandTables {
            range: table(&r.band_counts[0], band_names(&RANGE_BANDS_M, " m")),
            end_on: table(&r.band_counts[1], band_names(&END_ON_BANDS_DEG, " deg")),
            activity: table(&r.band_counts[2], Vec::new()),
        };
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
        let frames: Vec<TruthFrame> = (0..200)
            .map(|i| TruthFrame { t_ns: i * 100_000_000, swimming: i < 100, in_view: true, activity: String::new(), posture: String::new(), view: None })
            .collect();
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

    /// A pose of canonical joints: shoulders at `shoulders`, hips at `hips`, the rest at the hips.
    fn body(shoulders: [f64; 3], hips: [f64; 3]) -> Vec<[f64; 3]> {
        (0..JOINTS).map(|j| if j < 2 { shoulders } else { hips }).collect()
    }

    #[test]
    fn the_view_is_measured_from_the_true_pose_in_the_camera_frame() {
        // Swimming straight at the camera, 4 m out: end-on.
        let v = ViewGeometry::of(&body([0.0, 0.0, 3.4], [0.0, 0.0, 4.0])).unwrap();
        assert!((v.range_m - 4.0).abs() < 1e-9 && v.end_on_deg.abs() < 1e-6, "{v:?}");
        // Crossing the image, 6 m out: side-on.
        let v = ViewGeometry::of(&body([0.6, 0.0, 6.0], [0.0, 0.0, 6.0])).unwrap();
        assert!((v.range_m - 6.0).abs() < 1e-9 && (v.end_on_deg - 90.0).abs() < 1e-6, "{v:?}");
        // Head away from the camera at 45 degrees.
        let v = ViewGeometry::of(&body([0.0, 0.5, 5.5], [0.0, 0.0, 5.0])).unwrap();
        assert!((v.end_on_deg - 45.0).abs() < 1e-6, "{v:?}");
        assert_eq!(ViewGeometry::of(&body([0.0; 3], [0.0; 3])), None, "degenerate");
        assert_eq!(ViewGeometry::of(&[[0.0, 0.0, 1.0]; 3]), None, "not 12 joints");
        assert_eq!(ViewGeometry::of(&body([f64::NAN; 3], [0.0, 0.0, 2.0])), None);
    }

    #[test]
    fn bands_are_named_by_their_edges_and_all_listed() {
        assert_eq!(band_name(&RANGE_BANDS_M, " m", 2.0), "< 3 m");
        assert_eq!(band_name(&RANGE_BANDS_M, " m", 3.0), "3-5 m");
        assert_eq!(band_name(&RANGE_BANDS_M, " m", 12.0), ">= 9 m");
        assert_eq!(band_names(&END_ON_BANDS_DEG, " deg"), ["< 30 deg", "30-60 deg", ">= 60 deg"]);
        assert_eq!(band_names(&RANGE_BANDS_M, " m").len(), 5);
    }

    #[test]
    fn an_activity_is_timed_from_its_first_frame() {
        let frame = |t: i64, activity: &str| TruthFrame {
            t_ns: t * 100_000_000,
            swimming: true,
            in_view: true,
            activity: activity.into(),
            posture: String::new(),
            view: None,
        };
        let frames: Vec<TruthFrame> = (0..10).map(|t| frame(t, "flutter_kick")).chain((10..40).map(|t| frame(t, "glide"))).collect();
        assert!((activity_for_s(&frames, 35) - 2.5).abs() < 1e-9);
        assert!((activity_for_s(&frames, 9) - 0.9).abs() < 1e-9);
        assert_eq!(activity_for_s(&frames, 0), 0.0);
    }
}
