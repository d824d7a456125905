//! The features stage: 3D poses -> one window builder per (robot, track) -> `ImuWindow`s.

use crate::held::HeldTracks;
use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_core::layout::JOINTS;
use diverwatch_core::limits::TrackLimits;
use diverwatch_core::timebase::{Observation, TimebaseConfig};
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_proto::{FeatureLayout, ImuWindow, KeyExpr, Pose3d, Topic};

/// Converts a pose message to a time-base observation; `None` for a malformed one.
pub fn observation(p: &Pose3d) -> Option<Observation<3>> {
    if p.joints.len() != JOINTS || p.confidence.len() != JOINTS {
        return None;
    }
    Some(Observation { t_ns: p.header.capture_ns, points: std::array::from_fn(|j| p.joints[j]), confidence: std::array::from_fn(|j| p.confidence[j]) })
}

/// The time base the features stage puts served 3D poses through (the `imu` service, `replay`,
/// `eval`, `demo`, `analyse`): as training's ([`TimebaseConfig::default`]: 10 Hz, joints under
/// confidence 0.3 missing) but bridging a joint's or a whole pose's gap of up to 1 s, as the lift
/// stage does for 2D tracks ([`crate::lift::SERVING_TIMEBASE`]). A limp diver drifting at the
/// edge of the image loses a joint now and then; at training's 0.3 s each such loss restarted the
/// diver's 5 s window, so no window, and no alert, came while it lasted (issue 13, README "Safety
/// figures"). Training keeps 0.3 s for cleaner windows.
pub const SERVING_TIMEBASE: TimebaseConfig = TimebaseConfig { dt_ns: 100_000_000, max_gap_ns: 1_000_000_000, min_confidence: 0.3 };

/// After this long (ns) a lost limb joint is carried with the torso
/// ([`diverwatch_core::limb_hold::LimbHold`]) rather than resetting the diver's windows when the
/// gap limit above passes: a limp diver with one wrist off the image for seconds kept getting no
/// window at all. Shorter gaps are interpolated as before; training holds nothing.
pub const SERVING_HOLD_LIMBS_AFTER_NS: i64 = 500_000_000;

pub struct FeaturesStage {
    cfg: WindowConfig,
    /// One window builder per diver, bounded (issue 14: every new track key cost a builder,
    /// 135 MB for 20 000 of them).
    builders: HeldTracks<WindowBuilder>,
    stamp: Stamper,
}

impl FeaturesStage {
    pub fn new(layout: FeatureLayout, n: usize) -> Result<Self, StageError> {
        let cfg = WindowConfig { layout, n, stride: 1, timebase: SERVING_TIMEBASE, hold_limbs_after_ns: Some(SERVING_HOLD_LIMBS_AFTER_NS) };
        cfg.validate().map_err(|e| StageError::Config(format!("window length: {e}")))?;
        Ok(FeaturesStage { cfg, builders: HeldTracks::new(TrackLimits::default()), stamp: Stamper::default() })
    }

    /// The stage with other bounds on robots and divers than [`TrackLimits::default`].
    pub fn with_limits(mut self, limits: TrackLimits) -> Self {
        self.builders = HeldTracks::new(limits);
        self
    }

    /// Divers the stage holds a window builder for, over every robot.
    pub fn tracks_held(&self) -> usize {
        self.builders.len()
    }

    /// Poses refused because their robot or diver was beyond the limits.
    pub fn refused(&self) -> u64 {
        self.builders.refused()
    }

    pub fn config(&self) -> &WindowConfig {
        &self.cfg
    }
}

impl Stage for FeaturesStage {
    type Input = Pose3d;

    fn name(&self) -> &'static str {
        "features"
    }

    /// A pose arrived on `key`: the windows it completes (none until N + 2 poses without a gap).
    fn on_input(&mut self, key: &KeyExpr, pose: &Pose3d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Pose3d { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        let obs = observation(pose).ok_or_else(|| StageError::MalformedPose(key.to_string()))?;
        let cfg = self.cfg;
        // The configuration was validated in `new`, so `make` cannot fail; refuse rather than panic.
        let make = || WindowBuilder::new(cfg).map_err(|err| StageError::Window { key: key.to_string(), reason: err.to_string() });
        let builder = self.builders.get_or_insert("features", key, track, obs.t_ns, make)?;
        for ev in builder.push(&obs) {
            let WindowEvent::Window(w) = ev else { continue };
            let msg = ImuWindow {
                header: self.stamp.header(&key.robot, w.newest_ns),
                track_id: track,
                layout: self.cfg.layout,
                n: self.cfg.n,
                dt: self.cfg.dt_s(),
                start_ns: w.start_ns,
                end_ns: w.end_ns,
                data: w.data,
            };
            out.push(Output::Imu(KeyExpr::new(key.robot.clone(), Topic::Imu { track }), msg));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::{Header, PoseFrame, PoseSource};

    fn pose(robot: &str, track: u32, capture_ns: i64) -> Pose3d {
        Pose3d {
            header: Header { robot: robot.into(), seq: 0, capture_ns },
            track_id: track,
            source: PoseSource::Lifted,
            frame: PoseFrame::Camera,
            joints: vec![[0.0, 0.0, 2.0]; JOINTS],
            confidence: vec![0.9; JOINTS],
            delay_ns: 0,
        }
    }

    #[test]
    fn divers_and_robots_beyond_the_limits_get_no_builder() {
        let limits = TrackLimits { robots: 2, tracks_per_robot: 5, tracks: 100 };
        let mut s = FeaturesStage::new(FeatureLayout::Trans, 5).unwrap().with_limits(limits);
        let mut out = Vec::new();
        for track in 0..20_000 {
            let key = KeyExpr::new("r", Topic::Pose3d { track });
            let r = s.on_input(&key, &pose("r", track, 0), &mut out);
            assert_eq!(r.is_ok(), track < 5, "diver {track}: {r:?}");
            if let Err(e) = r {
                assert!(e.to_string().contains(&format!("diver {track} of robot `r` refused")), "{e}");
            }
        }
        for robot in ["a", "b"] {
            let _ = s.on_input(&KeyExpr::new(robot, Topic::Pose3d { track: 0 }), &pose(robot, 0, 0), &mut out);
        }
        assert_eq!((s.tracks_held(), s.refused()), (6, 20_000 - 5 + 1));
        // A held diver goes on being windowed.
        for k in 1..10 {
            s.on_input(&KeyExpr::new("r", Topic::Pose3d { track: 3 }), &pose("r", 3, k * 100_000_000), &mut out).unwrap();
        }
        assert!(out.iter().any(|o| matches!(o.key().topic, Topic::Imu { track: 3 })), "{out:?}");
    }

    #[test]
    fn a_joint_lost_for_under_a_second_is_bridged_and_a_longer_loss_restarts_the_window() {
        // Poses every 0.1 s; from 3 s one joint scores under the floor for `lost_s`. Windows of
        // 5 steps: with the gap bridged they go on right after it, else only after N + 2 poses.
        let windows_after = |lost_s: f64| {
            let mut s = FeaturesStage::new(FeatureLayout::Trans, 5).unwrap();
            let mut out = Vec::new();
            let end_ns = 3_000_000_000 + (lost_s * 1e9) as i64;
            let mut after = 0;
            for k in 0..100i64 {
                let t = k * 100_000_000;
                let mut p = pose("r", 0, t);
                p.joints[4][0] = (k as f64 * 0.7).sin();
                if (3_000_000_000..end_ns).contains(&t) {
                    p.confidence[4] = SERVING_TIMEBASE.min_confidence / 2.0;
                }
                out.clear();
                s.on_input(&KeyExpr::new("r", Topic::Pose3d { track: 0 }), &p, &mut out).unwrap();
                if (end_ns..end_ns + 300_000_000).contains(&t) {
                    after += out.len();
                }
            }
            after
        };
        assert!(windows_after(0.8) >= 2, "a 0.8 s loss is bridged: {}", windows_after(0.8));
        assert_eq!(windows_after(1.5), 0, "a 1.5 s loss restarts the window");
    }

    #[test]
    fn divers_idle_for_a_minute_are_forgotten_and_free_their_places() {
        let limits = TrackLimits { robots: 1, tracks_per_robot: 3, tracks: 3 };
        let mut s = FeaturesStage::new(FeatureLayout::Trans, 5).unwrap().with_limits(limits);
        let mut out = Vec::new();
        let feed = |s: &mut FeaturesStage, track: u32, t: i64, out: &mut Vec<Output>| {
            s.on_input(&KeyExpr::new("r", Topic::Pose3d { track }), &pose("r", track, t), out)
        };
        for track in 0..3 {
            feed(&mut s, track, 0, &mut out).unwrap();
        }
        assert!(feed(&mut s, 3, 0, &mut out).is_err(), "three places, three divers");
        // Diver 0 swims on; 1 and 2 are gone. One stamp far ahead (a forged or broken one) does
        // not make them look idle early.
        feed(&mut s, 0, 3_600_000_000_000, &mut out).unwrap();
        for k in 1..=590i64 {
            feed(&mut s, 0, k * 100_000_000, &mut out).unwrap();
        }
        assert_eq!(s.tracks_held(), 3, "59 s idle: kept");
        assert!(feed(&mut s, 3, 59_100_000_000, &mut out).is_err());
        for k in 592..=610i64 {
            feed(&mut s, 0, k * 100_000_000, &mut out).unwrap();
        }
        assert_eq!(s.tracks_held(), 1, "61 s idle: forgotten");
        feed(&mut s, 3, 61_100_000_000, &mut out).unwrap();
        assert_eq!(s.tracks_held(), 2);
        // The diver who stayed still has its builder: its windows go on.
        out.clear();
        for k in 612..620i64 {
            feed(&mut s, 0, k * 100_000_000, &mut out).unwrap();
        }
        assert!(out.iter().any(|o| matches!(o.key().topic, Topic::Imu { track: 0 })), "{out:?}");
    }
}
