//! Left/right swaps of the 2D detector, found and undone before lifting (issue 15 item 2).
//!
//! Detectors confuse a diver's left and right for a frame or a few: the whole body when it is
//! seen from behind, the legs when they cross in a flutter kick. Lifted, a relabelled limb jumps
//! across the body and back within 0.1-0.4 s, a spike of acceleration that makes a motionless
//! diver look as if he moved. The guard predicts every joint where it was in the last pose it
//! let through and, where exchanging the left and right labels of the arms (or of the legs)
//! explains the new pose far better than the labels given, exchanges them back, points and
//! confidences together.
//!
//! It never keeps a correction for longer than the detector's swaps last: a relabelling it has
//! undone for `max_run_ns` is taken to be the truth, so a guard that started on a swapped frame
//! cannot keep a diver mirrored for a whole dive.

use crate::JOINTS;
use diverwatch_core::timebase::Observation;

/// The groups the guard relabels, each as its (left, right) joint pairs in canonical order:
/// the arms (shoulders, elbows, wrists) and the legs (hips, knees, ankles).
pub const GROUPS: [[(usize, usize); 3]; 2] = [[(0, 1), (2, 3), (4, 5)], [(6, 7), (8, 9), (10, 11)]];

/// How the guard decides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwapGuardConfig {
    /// Longest time (ns) across which a joint's last position still predicts it.
    pub max_gap_ns: i64,
    /// Joints scored lower take no part in the decision (they are still relabelled with their
    /// group): the serving time base's threshold.
    pub min_confidence: f32,
    /// The exchanged labels must explain the pose with at most this fraction of the squared
    /// prediction error of the labels given.
    pub ratio: f64,
    /// How long after the first frame of a correction the group may still be corrected, ns:
    /// the simulated detector swaps for 1-4 frames (`noise.swap_frames`), the 4th 0.3 s after
    /// the first at 10 Hz; a relabelling that lasts longer is taken to be the truth.
    pub max_run_ns: i64,
}

/// The guard the lift stage and `lift train` use, chosen on dives with injected swaps
/// (`the_swap_guard_undoes_injected_swaps...` in `tests/lifter.rs`; README, lifter section):
/// predicting from the last position beat carrying on part of the last velocity, a looser
/// ratio undoes more swaps and relabels more right frames, and a shorter run than the
/// detector's swaps lets their last frame through and then "corrects" the right frames after it.
pub const SWAP_GUARD: SwapGuardConfig = SwapGuardConfig { max_gap_ns: 350_000_000, min_confidence: 0.1, ratio: 0.6, max_run_ns: 350_000_000 };

/// What the guard did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SwapStats {
    /// Poses seen.
    pub poses: u64,
    /// Poses whose arms were relabelled.
    pub arms: u64,
    /// Poses whose legs were relabelled.
    pub legs: u64,
}

impl std::ops::Add for SwapStats {
    type Output = SwapStats;
    fn add(self, o: SwapStats) -> SwapStats {
        SwapStats { poses: self.poses + o.poses, arms: self.arms + o.arms, legs: self.legs + o.legs }
    }
}

impl std::ops::Sub for SwapStats {
    type Output = SwapStats;
    /// What a guard counted between two of its readings (its counts only grow).
    fn sub(self, o: SwapStats) -> SwapStats {
        SwapStats { poses: self.poses.saturating_sub(o.poses), arms: self.arms.saturating_sub(o.arms), legs: self.legs.saturating_sub(o.legs) }
    }
}

/// One diver's guard (see the module documentation).
#[derive(Debug, Clone)]
pub struct SwapGuard {
    cfg: SwapGuardConfig,
    /// Per joint, its time and position in the newest pose let through where it was scored at
    /// least `min_confidence`.
    last: [Option<(i64, [f64; 2])>; JOINTS],
    /// Per group, the time of the first of the poses it has been corrected in, in a row.
    corrected_since: [Option<i64>; GROUPS.len()],
    stats: SwapStats,
}

impl SwapGuard {
    pub fn new(cfg: SwapGuardConfig) -> Self {
        SwapGuard { cfg, last: [None; JOINTS], corrected_since: [None; GROUPS.len()], stats: SwapStats::default() }
    }

    /// What the guard has done so far.
    pub fn stats(&self) -> SwapStats {
        self.stats
    }

    /// Forgets the diver's past poses (after a reset of the track's time base).
    pub fn clear(&mut self) {
        self.last = [None; JOINTS];
        self.corrected_since = [None; GROUPS.len()];
    }

    fn usable(&self, obs: &Observation<2>, j: usize) -> bool {
        obs.confidence[j] >= self.cfg.min_confidence && obs.points[j].iter().all(|v| v.is_finite())
    }

    /// Where joint `j` is expected at `t_ns`: where it last was, if that is recent.
    fn predict(&self, j: usize, t_ns: i64) -> Option<[f64; 2]> {
        let (t, p) = self.last[j]?;
        t_ns.checked_sub(t).is_some_and(|d| (0..=self.cfg.max_gap_ns).contains(&d)).then_some(p)
    }

    /// Whether `group` of `obs` carries the other side's labels: at least two of its pairs are
    /// scored and predicted, and exchanging their labels cuts the squared prediction error to
    /// under `ratio` of the given labels'.
    fn swapped(&self, obs: &Observation<2>, group: &[(usize, usize); 3]) -> bool {
        let (mut keep, mut swap, mut pairs) = (0.0, 0.0, 0usize);
        for &(l, r) in group {
            if !(self.usable(obs, l) && self.usable(obs, r)) {
                continue;
            }
            let (Some(pl), Some(pr)) = (self.predict(l, obs.t_ns), self.predict(r, obs.t_ns)) else { continue };
            let (xl, xr) = (obs.points[l], obs.points[r]);
            keep += dist2(xl, pl) + dist2(xr, pr);
            swap += dist2(xr, pl) + dist2(xl, pr);
            pairs += 1;
        }
        pairs >= 2 && swap < self.cfg.ratio * keep
    }

    /// The pose with any left/right swap of the detector undone.
    pub fn correct(&mut self, obs: &Observation<2>) -> Observation<2> {
        self.stats.poses += 1;
        let mut out = obs.clone();
        for (g, group) in GROUPS.iter().enumerate() {
            let in_time = self.corrected_since[g].is_none_or(|t0| obs.t_ns.checked_sub(t0).is_some_and(|d| (0..self.cfg.max_run_ns).contains(&d)));
            if !(in_time && self.swapped(obs, group)) {
                self.corrected_since[g] = None;
                continue;
            }
            self.corrected_since[g].get_or_insert(obs.t_ns);
            match g {
                0 => self.stats.arms += 1,
                _ => self.stats.legs += 1,
            }
            for &(l, r) in group {
                out.points.swap(l, r);
                out.confidence.swap(l, r);
            }
        }
        for j in 0..JOINTS {
            if self.usable(&out, j) {
                self.last[j] = Some((out.t_ns, out.points[j]));
            }
        }
        out
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A diver facing the camera, arms and legs spread, moving right at `v` per second
    /// (normalised image units), at time `t` seconds.
    fn pose(t: f64, v: f64) -> Observation<2> {
        let x = v * t;
        let points = [
            [x - 0.10, -0.30],
            [x + 0.10, -0.30],
            [x - 0.18, -0.15],
            [x + 0.18, -0.15],
            [x - 0.22, 0.00],
            [x + 0.22, 0.00],
            [x - 0.08, 0.00],
            [x + 0.08, 0.00],
            [x - 0.12, 0.20],
            [x + 0.12, 0.20],
            [x - 0.15, 0.40],
            [x + 0.15, 0.40],
        ];
        Observation { t_ns: (t * 1e9) as i64, points, confidence: [0.9; JOINTS] }
    }

    fn swapped(mut obs: Observation<2>, group: usize) -> Observation<2> {
        for &(l, r) in &GROUPS[group] {
            obs.points.swap(l, r);
            obs.confidence.swap(l, r);
        }
        obs
    }

    #[test]
    fn a_short_swap_of_either_group_is_undone_and_counted() {
        for group in 0..2 {
            let mut g = SwapGuard::new(SWAP_GUARD);
            for f in 0..30 {
                let truth = pose(f64::from(f) * 0.1, 0.2);
                let seen = if (10..13).contains(&f) { swapped(truth.clone(), group) } else { truth.clone() };
                assert_eq!(g.correct(&seen), truth, "group {group}, frame {f}");
            }
            let s = g.stats();
            assert_eq!((s.poses, s.arms + s.legs), (30, 3), "{s:?}");
            assert_eq!(if group == 0 { s.arms } else { s.legs }, 3);
        }
    }

    #[test]
    fn a_relabelling_longer_than_max_run_is_taken_as_the_truth() {
        let mut g = SwapGuard::new(SWAP_GUARD);
        // 10 Hz: frames 10-13 lie within 0.35 s of the first corrected one.
        let run = 1 + (SWAP_GUARD.max_run_ns / 100_000_000) as i32;
        for f in 0..40 {
            let truth = pose(f64::from(f) * 0.1, 0.0);
            let seen = if f >= 10 { swapped(truth.clone(), 1) } else { truth.clone() };
            let out = g.correct(&seen);
            // Corrected for max_run_ns, then the detector's labels stand for good.
            let expect = if (10..10 + run).contains(&f) { truth } else { seen };
            assert_eq!(out, expect, "frame {f}");
        }
        assert_eq!(g.stats().legs, run as u64);
    }

    #[test]
    fn nothing_is_relabelled_without_a_recent_past_or_two_scored_pairs() {
        // The first pose, and the first after a gap longer than max_gap_ns, have nothing to be
        // compared with.
        let mut g = SwapGuard::new(SWAP_GUARD);
        let first = swapped(pose(0.0, 0.0), 0);
        assert_eq!(g.correct(&first), first);
        let late = pose(1.0, 0.0);
        assert_eq!(g.correct(&late), late);
        // Joints scored low take no part: with one usable pair left the legs are not judged.
        let mut g = SwapGuard::new(SWAP_GUARD);
        g.correct(&pose(3.0, 0.0));
        let mut weak = swapped(pose(3.1, 0.0), 1);
        for j in [8, 9, 10, 11] {
            weak.confidence[j] = 0.05;
        }
        assert_eq!(g.correct(&weak), weak);
        assert_eq!(g.stats().legs, 0);
        // ... and nor is a pose that the labels given explain as well as the exchanged ones.
        let mut g = SwapGuard::new(SWAP_GUARD);
        g.correct(&pose(4.0, 0.0));
        let mut crossed = pose(4.1, 0.0);
        for &(l, r) in &GROUPS[1] {
            let mid = 0.5 * (crossed.points[l][0] + crossed.points[r][0]);
            crossed.points[l][0] = mid - 0.001;
            crossed.points[r][0] = mid + 0.001;
        }
        assert_eq!(g.correct(&crossed), crossed);
    }

    #[test]
    fn times_at_the_ends_of_the_range_neither_panic_nor_predict() {
        let mut g = SwapGuard::new(SWAP_GUARD);
        for t in [i64::MAX, i64::MIN, 0, i64::MAX] {
            let mut p = swapped(pose(0.0, 0.0), 0);
            p.t_ns = t;
            assert_eq!(g.correct(&p), p);
        }
    }
}
