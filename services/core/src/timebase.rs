//! Time base (SPEC section 3): resamples one diver's keypoints onto a uniform grid from the
//! frames' own timestamps, interpolates short gaps per joint, and resets on long ones.
//!
//! Works for 2D keypoints (`D = 2`, before lifting) and 3D poses (`D = 3`). A joint below the
//! confidence threshold, or with a non-finite coordinate, counts as missing in that frame.
//!
//! Any `i64` stamp is a valid input: time arithmetic saturates or is checked, so a stamp near
//! `i64::MIN` or `i64::MAX` is judged, never a panic. The time base itself only refuses stamps
//! that are not after the previous one; [`crate::stream_clock`] guards the stream in front of it
//! against single far-off stamps (see [`crate::window::WindowBuilder`]).

use crate::layout::{CANONICAL_NAMES, JOINTS};
use std::collections::VecDeque;

/// Time-base settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimebaseConfig {
    /// Grid spacing, ns (100 ms: the paper's 10 Hz).
    pub dt_ns: i64,
    /// Longest gap, per joint or for the whole diver, that is interpolated; longer ones reset.
    /// Gaps are compared with this plus half a grid step, so that a nominal 0.3 s gap (two
    /// frames missing at 10 Hz) survives a few milliseconds of timestamp jitter.
    pub max_gap_ns: i64,
    /// Joints with a lower confidence count as missing.
    pub min_confidence: f32,
}

impl Default for TimebaseConfig {
    fn default() -> Self {
        TimebaseConfig { dt_ns: 100_000_000, max_gap_ns: 300_000_000, min_confidence: 0.3 }
    }
}

/// One observation of one diver.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation<const D: usize> {
    pub t_ns: i64,
    pub points: [[f64; D]; JOINTS],
    pub confidence: [f32; JOINTS],
}

/// Why the buffers were reset.
#[derive(Debug, Clone, PartialEq)]
pub enum ResetReason {
    /// No observation of the diver for this long.
    DiverGap { gap_ns: i64 },
    /// This joint was missing or below the confidence threshold for this long.
    JointGap { joint: &'static str, gap_ns: i64 },
    /// The stream's clock jumped (confirmed by [`crate::stream_clock`]), from its newest stamp
    /// `from_ns` to a new timeline starting at `to_ns`.
    ClockJump { from_ns: i64, to_ns: i64 },
}

impl std::fmt::Display for ResetReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ResetReason::DiverGap { gap_ns } => write!(f, "diver not observed for {:.2} s", *gap_ns as f64 * 1e-9),
            ResetReason::JointGap { joint, gap_ns } => {
                write!(f, "{joint} missing for {:.2} s", *gap_ns as f64 * 1e-9)
            }
            ResetReason::ClockJump { from_ns, to_ns } => {
                write!(f, "clock jumped by {:.2} s", (*to_ns as i128 - *from_ns as i128) as f64 * 1e-9)
            }
        }
    }
}

/// Output of the time base.
#[derive(Debug, Clone, PartialEq)]
pub enum TimebaseEvent<const D: usize> {
    /// A pose on the uniform grid.
    Sample { t_ns: i64, points: [[f64; D]; JOINTS] },
    /// Everything before this point must be forgotten downstream.
    Reset { t_ns: i64, reason: ResetReason },
}

/// Counted skips.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimebaseStats {
    /// Observations whose timestamp was not after the previous one.
    pub out_of_order: u64,
    /// Joint values dropped for a non-finite coordinate.
    pub non_finite: u64,
    /// Joint values dropped for low confidence.
    pub low_confidence: u64,
    pub resets: u64,
}

/// Resampler for one diver track.
#[derive(Debug, Clone)]
pub struct Timebase<const D: usize> {
    cfg: TimebaseConfig,
    /// Valid samples per joint, oldest first; pruned to what the next grid point needs.
    joints: [VecDeque<(i64, [f64; D])>; JOINTS],
    next_grid_ns: Option<i64>,
    last_t_ns: Option<i64>,
    stats: TimebaseStats,
}

impl<const D: usize> Timebase<D> {
    pub fn new(cfg: TimebaseConfig) -> Self {
        Timebase { cfg, joints: std::array::from_fn(|_| VecDeque::new()), next_grid_ns: None, last_t_ns: None, stats: TimebaseStats::default() }
    }

    pub fn stats(&self) -> TimebaseStats {
        self.stats
    }

    /// Grid spacing; a non-positive one (refused by `WindowConfig::validate`, but `new` takes any)
    /// would never advance the grid, so it counts as 1 ns.
    fn dt_ns(&self) -> i64 {
        self.cfg.dt_ns.max(1)
    }

    /// Whether a gap of `gap_ns` resets the buffers.
    pub fn too_long(&self, gap_ns: i64) -> bool {
        gap_ns > self.cfg.max_gap_ns.saturating_add(self.dt_ns() / 2)
    }

    /// Forgets everything, the previous stamp included, and counts a reset: for a stream whose
    /// clock jumped, so that stamps before the old ones are no longer out of order.
    pub fn restart(&mut self) {
        self.clear();
        self.last_t_ns = None;
    }

    /// The stream's clock jumped from `from_ns` to `to_ns` (confirmed by a stream clock): a
    /// forward jump long enough for the time base to reset on by itself leaves it alone; a
    /// backward one, or a forward one its gap limit would interpolate across, restarts it, or
    /// it would drop the new timeline as out of order. Whether it restarted.
    pub fn restart_for_jump(&mut self, from_ns: i64, to_ns: i64) -> bool {
        let restart = to_ns <= from_ns || !self.too_long(to_ns.saturating_sub(from_ns));
        if restart {
            self.restart();
        }
        restart
    }

    fn clear(&mut self) {
        self.joints.iter_mut().for_each(VecDeque::clear);
        self.next_grid_ns = None;
        self.stats.resets += 1;
    }

    /// Feeds one observation; returns the grid samples it completes and any reset.
    pub fn push(&mut self, obs: &Observation<D>) -> Vec<TimebaseEvent<D>> {
        let mut out = Vec::new();
        let t = obs.t_ns;
        if let Some(last) = self.last_t_ns {
            if t <= last {
                self.stats.out_of_order += 1;
                return out;
            }
            let gap_ns = t.saturating_sub(last);
            if self.too_long(gap_ns) {
                self.clear();
                out.push(TimebaseEvent::Reset { t_ns: t, reason: ResetReason::DiverGap { gap_ns } });
            }
        }
        self.last_t_ns = Some(t);

        // A joint that stays missing too long makes the pose unusable: start over.
        if self.next_grid_ns.is_some() || self.joints.iter().all(|j| !j.is_empty()) {
            for (j, samples) in self.joints.iter().enumerate() {
                if let Some(&(tj, _)) = samples.back() {
                    let gap_ns = t.saturating_sub(tj);
                    if self.too_long(gap_ns) {
                        let reason = ResetReason::JointGap { joint: CANONICAL_NAMES[j], gap_ns };
                        self.clear();
                        out.push(TimebaseEvent::Reset { t_ns: t, reason });
                        break;
                    }
                }
            }
        }

        for j in 0..JOINTS {
            let p = obs.points[j];
            if p.iter().any(|c| !c.is_finite()) {
                self.stats.non_finite += 1;
            } else if obs.confidence[j].is_nan() || obs.confidence[j] < self.cfg.min_confidence {
                self.stats.low_confidence += 1;
            } else {
                self.joints[j].push_back((t, p));
            }
        }

        if self.next_grid_ns.is_none() {
            // The grid starts once every joint has been seen, at the latest first sighting.
            if self.joints.iter().any(VecDeque::is_empty) {
                return out;
            }
            self.next_grid_ns = self.joints.iter().filter_map(|s| s.front().map(|x| x.0)).max();
        }

        let Some(mut g) = self.next_grid_ns else { return out };
        let known_until = self.joints.iter().filter_map(|s| s.back().map(|x| x.0)).min().unwrap_or(i64::MIN);
        let dt = self.dt_ns();
        while g <= known_until {
            let points = std::array::from_fn(|j| interpolate(&self.joints[j], g));
            out.push(TimebaseEvent::Sample { t_ns: g, points });
            let Some(next) = g.checked_add(dt) else {
                // The grid ran into the end of i64 time: no later grid point exists. Start over
                // (every later stamp is after this one), rather than repeat or wrap.
                self.joints.iter_mut().for_each(VecDeque::clear);
                self.next_grid_ns = None;
                return out;
            };
            g = next;
        }
        self.next_grid_ns = Some(g);
        for samples in &mut self.joints {
            // Keep the last sample before g and everything after it.
            while samples.len() > 1 && samples[1].0 <= g {
                samples.pop_front();
            }
        }
        out
    }
}

/// Linear interpolation at `t` between the samples bracketing it. The caller guarantees
/// `front.t <= t <= back.t`.
fn interpolate<const D: usize>(samples: &VecDeque<(i64, [f64; D])>, t: i64) -> [f64; D] {
    let after = samples.iter().position(|s| s.0 >= t).unwrap_or(samples.len() - 1);
    let (tb, b) = samples[after];
    if tb == t || after == 0 {
        return b;
    }
    let (ta, a) = samples[after - 1];
    // In i128: the stamps are any i64 (the same value as i64 arithmetic wherever that fits).
    let w = (i128::from(t) - i128::from(ta)) as f64 / (i128::from(tb) - i128::from(ta)) as f64;
    std::array::from_fn(|d| a[d] + (b[d] - a[d]) * w)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// Every joint at x = position(t), y = joint index.
    fn obs(t_ms: i64, position: impl Fn(f64) -> f64) -> Observation<2> {
        let x = position(t_ms as f64 / 1000.0);
        Observation { t_ns: t_ms * MS, points: std::array::from_fn(|j| [x, j as f64]), confidence: [0.9; JOINTS] }
    }

    fn samples(events: &[TimebaseEvent<2>]) -> Vec<(i64, f64)> {
        events
            .iter()
            .filter_map(|e| match e {
                TimebaseEvent::Sample { t_ns, points } => Some((*t_ns / MS, points[0][0])),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn jittered_timestamps_are_resampled_onto_the_grid_exactly_for_linear_motion() {
        let mut tb = Timebase::new(TimebaseConfig::default());
        let motion = |t: f64| 2.0 + 3.0 * t;
        let mut out = Vec::new();
        for (i, jitter) in [0, 7, -9, 13, -4, 2, 11, -6].iter().enumerate() {
            out.extend(tb.push(&obs(i as i64 * 100 + jitter, motion)));
        }
        let s = samples(&out);
        assert_eq!(s.iter().map(|x| x.0).collect::<Vec<_>>(), vec![0, 100, 200, 300, 400, 500, 600]);
        for (t, x) in s {
            assert!((x - motion(t as f64 / 1000.0)).abs() < 1e-9);
        }
    }

    #[test]
    fn a_short_gap_is_interpolated_and_a_long_one_resets() {
        let mut tb = Timebase::new(TimebaseConfig::default());
        let mut out = Vec::new();
        for t in [0, 100, 200, 503, 600] {
            out.extend(tb.push(&obs(t, |t| t)));
        }
        // 200 -> 500 is 0.3 s: interpolated, grid points 300 and 400 filled.
        assert_eq!(samples(&out).len(), 7);
        assert!(!out.iter().any(|e| matches!(e, TimebaseEvent::Reset { .. })));
        let out = tb.push(&obs(1000, |t| t));
        assert_eq!(out[0], TimebaseEvent::Reset { t_ns: 1000 * MS, reason: ResetReason::DiverGap { gap_ns: 400 * MS } });
        // The grid restarts at the first observation after the reset.
        assert_eq!(samples(&out), vec![(1000, 1.0)]);
    }

    #[test]
    fn a_low_confidence_joint_is_interpolated_over_a_short_gap_and_resets_after_a_long_one() {
        let mut tb = Timebase::new(TimebaseConfig::default());
        let mut out = Vec::new();
        for t in (0..=1000).step_by(100) {
            let mut o = obs(t, |t| 10.0 * t);
            if (100..=200).contains(&t) || t >= 600 {
                o.confidence[0] = 0.1;
                o.points[0] = [f64::NAN, f64::NAN];
            }
            out.extend(tb.push(&o));
        }
        let s = samples(&out);
        // Joint 0 missing at 100 and 200, back at 300: a 0.3 s gap, interpolated.
        assert!(s.iter().any(|&(t, x)| t == 200 && (x - 2.0).abs() < 1e-9), "{s:?}");
        assert_eq!(s.iter().filter(|x| x.0 <= 500).count(), 6, "{s:?}");
        let resets: Vec<_> = out.iter().filter(|e| matches!(e, TimebaseEvent::Reset { .. })).collect();
        assert_eq!(resets.len(), 1, "{out:?}");
        assert!(matches!(resets[0], TimebaseEvent::Reset { reason: ResetReason::JointGap { joint: "left_shoulder", .. }, .. }));
        assert_eq!(tb.stats().low_confidence + tb.stats().non_finite, 2 + 5);
    }

    #[test]
    fn out_of_order_and_nan_input_is_counted_never_a_panic() {
        let mut tb = Timebase::new(TimebaseConfig::default());
        tb.push(&obs(100, |t| t));
        assert!(tb.push(&obs(100, |t| t)).is_empty());
        assert!(tb.push(&obs(50, |t| t)).is_empty());
        let mut o = obs(200, |t| t);
        o.points = [[f64::NAN; 2]; JOINTS];
        assert!(samples(&tb.push(&o)).is_empty());
        assert_eq!(tb.stats().out_of_order, 2);
        assert_eq!(tb.stats().non_finite, 12);
    }

    #[test]
    fn stamps_at_the_ends_of_i64_time_are_judged_never_a_panic() {
        // Reported: a pose near i64::MIN, then one near i64::MAX, overflowed `t - last`.
        let at = |t_ns: i64| Observation::<2> { t_ns, ..obs(0, |t| t) };
        let mut tb = Timebase::new(TimebaseConfig::default());
        assert_eq!(samples(&tb.push(&at(i64::MIN))).len(), 1);
        let out = tb.push(&at(i64::MAX - 1));
        assert_eq!(out[0], TimebaseEvent::Reset { t_ns: i64::MAX - 1, reason: ResetReason::DiverGap { gap_ns: i64::MAX } });
        // The grid cannot go past the end of time: one sample, then it starts over.
        assert_eq!(out.len(), 2, "{out:?}");
        let out = tb.push(&at(i64::MAX));
        assert!(out.iter().all(|e| matches!(e, TimebaseEvent::Sample { t_ns: i64::MAX, .. })), "{out:?}");
        assert!(tb.push(&at(i64::MAX)).is_empty());
        assert!(tb.push(&at(0)).is_empty());
        assert_eq!(tb.stats().out_of_order, 2);
        // A restart forgets the previous stamp: earlier ones are accepted again.
        tb.restart();
        assert_eq!(samples(&tb.push(&at(0))).len(), 1);
    }

    #[test]
    fn a_grid_spacing_of_zero_from_a_hand_made_config_cannot_loop_forever() {
        let at = |t_ns: i64| Observation::<2> { t_ns, ..obs(0, |t| t) };
        let mut tb = Timebase::new(TimebaseConfig { dt_ns: 0, ..Default::default() });
        assert_eq!(tb.push(&at(0)).len(), 1);
        assert_eq!(tb.push(&at(1000)).len(), 1000);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_stamps_never_panic_and_samples_increase(stamps in proptest::collection::vec(proptest::prelude::any::<i64>(), 0..64)) {
            let mut tb = Timebase::new(TimebaseConfig::default());
            let mut last: Option<i64> = None;
            for t in stamps {
                for e in tb.push(&Observation::<2> { t_ns: t, ..obs(0, |t| t) }) {
                    if let TimebaseEvent::Sample { t_ns, .. } = e {
                        proptest::prop_assert!(last.is_none_or(|l| t_ns > l));
                        last = Some(t_ns);
                    }
                }
            }
        }
    }
}
