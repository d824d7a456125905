//! Episode plans: which segment (a swimming style, ceasing, drifting) each diver is in when.
//!
//! Plans are drawn up front from each diver's own plan stream. They are small (a few segments
//! per 10 s), so even a 5-hour dive plans in kilobytes; the frames are generated lazily.

use rand_chacha::ChaCha8Rng;

use crate::body::Posture;
use crate::config::{MotionConfig, Scenario, SimConfig};
use crate::rng::{uniform, weighted_index};
use crate::styles::{Preferences, Style, StyleParams};

/// What a segment is.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SegmentKind {
    /// Conscious and moving (or a hard negative): labelled swimming.
    Swim { style: Style, params: StyleParams },
    /// Motion ceasing: limbs ramping to limp over the segment. Not swimming.
    Cease,
    /// Limp, passive drift. Not swimming.
    Drift,
}

/// One planned segment, `[start_ns, end_ns)`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Segment {
    pub start_ns: i64,
    pub end_ns: i64,
    pub kind: SegmentKind,
    pub posture: Posture,
    /// The stop onset this segment's episode leads to or is in, when it lies inside the
    /// recording (the per-frame `stop_ns` label).
    pub stop_ns: Option<i64>,
}

impl Segment {
    /// Whether the diver is labelled swimming during this segment.
    pub fn swimming(&self) -> bool {
        matches!(self.kind, SegmentKind::Swim { .. })
    }

    /// Activity label.
    pub fn activity(&self) -> &'static str {
        match &self.kind {
            SegmentKind::Swim { style, .. } => style.activity(),
            SegmentKind::Cease => "ceasing",
            SegmentKind::Drift => "drift",
        }
    }
}

/// Seconds to nanoseconds.
pub(crate) fn ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

/// Posture weights of the dive scenario: mostly ordinary prone swimming.
const DIVE_POSTURE_WEIGHTS: [f64; 4] = [0.6, 0.1, 0.1, 0.2];

/// Appends swimming segments covering `[start_ns, end_ns)`. `posture` fixes the posture
/// (trials); `None` draws one per segment (dive).
fn fill_swim(
    rng: &mut ChaCha8Rng,
    (m, pref): (&MotionConfig, &Preferences),
    (start_ns, end_ns): (i64, i64),
    posture: Option<Posture>,
    stop_ns: Option<i64>,
    out: &mut Vec<Segment>,
) {
    let mut t = start_ns;
    let mut previous: Option<Style> = None;
    while t < end_ns {
        let mut style = Style::sample(rng, m);
        // A pause belongs between kicks, not after another hard negative or at the start.
        if style == Style::Pause && !matches!(previous, Some(Style::Flutter | Style::Frog)) {
            style = Style::Glide;
        }
        let params = StyleParams::sample(rng, style, pref, m);
        let dur = ns(uniform(rng, style.duration_range_s(&m.styles)));
        let mut end = t.saturating_add(dur).min(end_ns);
        // Never leave a sliver shorter than a second: stretch this segment over it.
        if end_ns - end < ns(1.0) {
            end = end_ns;
        }
        let posture = posture.unwrap_or_else(|| Posture::ALL[weighted_index(rng, &DIVE_POSTURE_WEIGHTS)]);
        out.push(Segment { start_ns: t, end_ns: end, kind: SegmentKind::Swim { style, params }, posture, stop_ns });
        previous = Some(style);
        t = end;
    }
}

/// Appends a stop at `stop_ns`: ceasing, then drift until `end_ns`.
fn push_stop(rng: &mut ChaCha8Rng, m: &MotionConfig, stop_ns: i64, end_ns: i64, posture: Posture, label: Option<i64>, out: &mut Vec<Segment>) {
    let cease_end = stop_ns.saturating_add(ns(uniform(rng, m.cease_s))).min(end_ns);
    out.push(Segment { start_ns: stop_ns, end_ns: cease_end, kind: SegmentKind::Cease, posture, stop_ns: label });
    if cease_end < end_ns {
        out.push(Segment { start_ns: cease_end, end_ns, kind: SegmentKind::Drift, posture, stop_ns: label });
    }
}

/// Posture at the moment a stop starts (the last segment's), for the cease / drift label.
fn last_posture(out: &[Segment], fallback: Posture) -> Posture {
    out.last().map_or(fallback, |s| s.posture)
}

/// The plan of one diver for the whole recording, plus every stop onset in it.
pub(crate) fn plan(rng: &mut ChaCha8Rng, cfg: &SimConfig, track_id: u32, pref: &Preferences) -> (Vec<Segment>, Vec<i64>) {
    let m = &cfg.motion;
    let end = cfg.end_ns();
    let mut out = Vec::new();
    let mut stops = Vec::new();
    match cfg.scenario {
        Scenario::Trials => {
            let mut t = 0;
            while t < end {
                let posture = Posture::ALL[weighted_index(rng, &[1.0; 4])];
                let stop = t.saturating_add(ns(uniform(rng, m.trials_swim_s)));
                let still_end = stop.saturating_add(ns(uniform(rng, m.trials_still_s)));
                let label = (stop < end).then_some(stop);
                fill_swim(rng, (m, pref), (t, stop.min(end)), Some(posture), label, &mut out);
                if stop < end {
                    stops.push(stop);
                    push_stop(rng, m, stop, still_end.min(end), posture, label, &mut out);
                }
                t = still_end;
            }
        }
        Scenario::Dive => {
            if track_id == 0 {
                let stop_s = match cfg.stop_at_s {
                    Some(s) => s,
                    None => cfg.duration_s * uniform(rng, (1.0 / 3.0, 2.0 / 3.0)),
                };
                let stop = ns(stop_s).clamp(0, end);
                fill_swim(rng, (m, pref), (0, stop), None, Some(stop), &mut out);
                // A stop exactly at the end of the recording never happens in it.
                if stop < end {
                    stops.push(stop);
                    // Ordinary swimmers (prone) are the usual case at the moment of the event.
                    let posture = last_posture(&out, Posture::ProneDown);
                    push_stop(rng, m, stop, end, posture, Some(stop), &mut out);
                }
            } else {
                fill_swim(rng, (m, pref), (0, end), None, None, &mut out);
            }
        }
    }
    // Guard against an empty plan (cannot happen for a validated config, duration > 0).
    if out.is_empty() {
        let params = StyleParams::sample(rng, Style::Hover, pref, m);
        out.push(Segment {
            start_ns: 0,
            end_ns: end.max(1),
            kind: SegmentKind::Swim { style: Style::Hover, params },
            posture: Posture::Upright,
            stop_ns: None,
        });
    }
    // The last segment runs on past the end, so a frame whose jittered time lands on the
    // boundary still has a segment.
    if let Some(last) = out.last_mut() {
        last.end_ns = i64::MAX;
    }
    (out, stops)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;

    fn plan_for(cfg: &SimConfig, track: u32) -> (Vec<Segment>, Vec<i64>) {
        let mut rng = stream_rng(cfg.seed, 99);
        let pref = Preferences::sample(&mut rng, &cfg.motion);
        plan(&mut rng, cfg, track, &pref)
    }

    #[test]
    fn plans_are_contiguous() {
        for scenario in [Scenario::Trials, Scenario::Dive] {
            for seed in 0..20 {
                let cfg = SimConfig { seed, scenario, duration_s: 400.0, ..SimConfig::default() };
                let (segs, _) = plan_for(&cfg, 0);
                assert_eq!(segs[0].start_ns, 0);
                for w in segs.windows(2) {
                    assert_eq!(w[0].end_ns, w[1].start_ns);
                    assert!(w[0].end_ns > w[0].start_ns);
                }
            }
        }
    }

    #[test]
    fn trials_episodes_have_configured_lengths() {
        let cfg = SimConfig { scenario: Scenario::Trials, duration_s: 2000.0, ..SimConfig::default() };
        let (segs, stops) = plan_for(&cfg, 3);
        assert!(stops.len() > 40, "{}", stops.len());
        // Swim phase 8-25 s, still phase 5-15 s.
        let mut swim_start = 0;
        for (i, stop) in stops.iter().enumerate() {
            let swim = (stop - swim_start) as f64 * 1e-9;
            assert!((8.0 - 1e-6..=25.0 + 1e-6).contains(&swim), "episode {i}: swim {swim}");
            let resume = segs.iter().find(|s| s.start_ns > *stop && s.swimming()).map(|s| s.start_ns);
            if let Some(r) = resume {
                let still = (r - stop) as f64 * 1e-9;
                assert!((5.0 - 1e-6..=15.0 + 1e-6).contains(&still), "episode {i}: still {still}");
                swim_start = r;
            }
        }
    }
}
