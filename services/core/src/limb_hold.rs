//! Limb hold: a limb joint the detector has lost for a while (off the image, hidden behind the
//! body) is carried with the torso instead of ending the diver's time base.
//!
//! The time base resets when one joint stays missing longer than its gap limit, and no window,
//! so no decision, comes until 5.2 s of whole poses follow. A limp diver drifting at the edge of
//! the image often keeps one wrist or ankle out of it for many seconds while the rest of him is
//! in plain view: on the tuning range (observation path, seeds 700000-700159) one such diver,
//! in view the whole time, had no window for 24 s and was alerted 27.8 s after he stopped.
//! Here a lost limb joint keeps its last confident position in the body frame (the torso's
//! origin and axes, [`imu::body_frame`]) and moves rigidly with the torso: no motion of its own,
//! which is what a held limb shows and what a limp one nearly is. Torso joints are never held:
//! without them there is no body frame to carry anything with.

use crate::imu;
use crate::layout::{JOINTS, joint};
use crate::timebase::Observation;
use nalgebra::{Rotation3, Vector3};

/// The joints that define the body frame, never held.
pub const TORSO: [usize; 4] = [joint::LEFT_SHOULDER, joint::RIGHT_SHOULDER, joint::LEFT_HIP, joint::RIGHT_HIP];

/// One diver's limb hold.
#[derive(Debug, Clone)]
pub struct LimbHold {
    /// A joint missing for at least this long (ns) is held; shorter gaps are left to the time
    /// base's interpolation.
    after_ns: i64,
    /// Joints below this confidence count as missing (the time base's threshold); a held joint
    /// gets exactly this confidence, so the time base accepts it.
    min_confidence: f32,
    /// At most this many joints are held in one observation; when more are lost at once (the
    /// legs of a near swimmer below the image) none is, and the time base resets as before: a
    /// body with most of its limbs frozen would look still whatever it does.
    max_held: usize,
    /// An observation this long (ns) after the previous one forgets every joint first: the
    /// time base resets on such a gap, and nothing from before it is carried across.
    silence_ns: i64,
    /// Per joint: when it was last seen with confidence, and where, in body coordinates.
    last: [Option<(i64, Vector3<f64>)>; JOINTS],
    previous_ns: Option<i64>,
    held: u64,
}

/// Origin and axes of the body frame of an observation whose torso joints are all usable.
fn torso_frame(obs: &Observation<3>, min_confidence: f32) -> Option<(Vector3<f64>, Rotation3<f64>)> {
    let usable = |j: usize| obs.confidence[j] >= min_confidence && obs.points[j].iter().all(|c| c.is_finite());
    if !TORSO.iter().all(|&j| usable(j)) {
        return None;
    }
    // body_frame reads the torso joints only: the others may be anything, non-finite included.
    let origin = TORSO.iter().map(|&j| Vector3::from(obs.points[j])).sum::<Vector3<f64>>() / 4.0;
    imu::body_frame(&obs.points).map(|r| (origin, r))
}

impl LimbHold {
    /// A hold of at most `max_held` joints at once for joints missing `after_ns` or longer, with
    /// the time base's `min_confidence`, that forgets everything after `silence_ns` without an
    /// observation.
    pub fn new(after_ns: i64, max_held: usize, min_confidence: f32, silence_ns: i64) -> Self {
        LimbHold { after_ns, min_confidence, max_held, silence_ns, last: [None; JOINTS], previous_ns: None, held: 0 }
    }

    /// Joint values held so far.
    pub fn held(&self) -> u64 {
        self.held
    }

    /// Forgets every joint's last position (after the time base reset).
    pub fn clear(&mut self) {
        self.last = [None; JOINTS];
    }

    /// The observation with each limb joint that has been missing for [`LimbHold::new`]'s
    /// `after_ns` or longer filled in from its last confident position, carried with the torso.
    /// Unchanged where the torso is not usable.
    pub fn apply(&mut self, obs: &Observation<3>) -> Observation<3> {
        if self.previous_ns.is_some_and(|p| obs.t_ns.saturating_sub(p) > self.silence_ns) {
            self.clear();
        }
        self.previous_ns = Some(obs.t_ns);
        let mut out = obs.clone();
        let Some((origin, frame)) = torso_frame(obs, self.min_confidence) else { return out };
        let to_body = frame.inverse();
        let mut due = Vec::new();
        for j in (0..JOINTS).filter(|j| !TORSO.contains(j)) {
            let p = obs.points[j];
            if obs.confidence[j] >= self.min_confidence && p.iter().all(|c| c.is_finite()) {
                self.last[j] = Some((obs.t_ns, to_body * (Vector3::from(p) - origin)));
            } else if let Some((t, body)) = self.last[j]
                && obs.t_ns.saturating_sub(t) >= self.after_ns
            {
                due.push((j, body));
            }
        }
        if due.len() <= self.max_held {
            for (j, body) in due {
                out.points[j] = (origin + frame * body).into();
                out.confidence[j] = self.min_confidence;
                self.held += 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// A body lying along x at 4 m, turned by `yaw` about the camera's y axis, shifted by `dx`.
    fn body(t_ms: i64, yaw: f64, dx: f64, confidence: f32) -> Observation<3> {
        let rest: [[f64; 3]; JOINTS] = [
            [-0.5, -0.2, 0.0],
            [-0.5, 0.2, 0.0],
            [-0.25, -0.3, 0.0],
            [-0.25, 0.3, 0.0],
            [-0.05, -0.3, 0.1],
            [-0.05, 0.3, 0.1],
            [0.0, -0.12, 0.0],
            [0.0, 0.12, 0.0],
            [0.45, -0.13, 0.0],
            [0.45, 0.13, 0.0],
            [0.9, -0.14, 0.05],
            [0.9, 0.14, 0.05],
        ];
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw);
        let points = rest.map(|p| (r * Vector3::from(p) + Vector3::new(dx, 0.0, 4.0)).into());
        Observation { t_ns: t_ms * MS, points, confidence: [confidence; JOINTS] }
    }

    #[test]
    fn a_lost_wrist_is_carried_with_the_turning_torso_after_the_hold_delay() {
        let mut hold = LimbHold::new(500 * MS, 2, 0.3, 1050 * MS);
        assert_eq!(hold.apply(&body(0, 0.0, 0.0, 0.9)), body(0, 0.0, 0.0, 0.9), "nothing to hold");
        // The right wrist is lost; the body turns and drifts.
        let lost = |t, yaw, dx| {
            let mut o = body(t, yaw, dx, 0.9);
            o.confidence[joint::RIGHT_WRIST] = 0.05;
            o.points[joint::RIGHT_WRIST] = [0.0, 0.0, 0.0];
            o
        };
        let early = hold.apply(&lost(400, 0.1, 0.05));
        assert_eq!(early.confidence[joint::RIGHT_WRIST], 0.05, "inside the delay the time base interpolates");
        let held = hold.apply(&lost(600, 0.3, 0.2));
        let truth = body(600, 0.3, 0.2, 0.9);
        let err = (Vector3::from(held.points[joint::RIGHT_WRIST]) - Vector3::from(truth.points[joint::RIGHT_WRIST])).norm();
        assert!(err < 1e-9, "the wrist moves rigidly with the torso: {err} m off");
        assert_eq!(held.confidence[joint::RIGHT_WRIST], 0.3);
        assert_eq!(held.points[joint::LEFT_WRIST], truth.points[joint::LEFT_WRIST], "seen joints are left alone");
        assert_eq!(hold.held(), 1);
        // Without a usable torso nothing is held: there is no frame to carry the wrist with.
        let mut no_torso = lost(700, 0.3, 0.2);
        no_torso.confidence[joint::LEFT_HIP] = 0.1;
        assert_eq!(hold.apply(&no_torso), no_torso);
        // After a reset, or a silence the time base resets on, the old position is forgotten.
        hold.clear();
        assert_eq!(hold.apply(&lost(800, 0.3, 0.2)).confidence[joint::RIGHT_WRIST], 0.05);
        hold.apply(&body(900, 0.0, 0.0, 0.9));
        assert_eq!(hold.apply(&lost(2000, 0.3, 0.2)).confidence[joint::RIGHT_WRIST], 0.05, "1.1 s without a pose");
    }

    #[test]
    fn nothing_is_held_when_more_limb_joints_are_lost_than_allowed() {
        let mut hold = LimbHold::new(0, 2, 0.3, 1050 * MS);
        hold.apply(&body(0, 0.0, 0.0, 0.9));
        let lose = |joints: &[usize]| {
            let mut o = body(100, 0.0, 0.0, 0.9);
            joints.iter().for_each(|&j| o.confidence[j] = 0.05);
            o
        };
        // Both legs below the image: four joints, none held.
        let legs = lose(&[8, 9, joint::LEFT_ANKLE, joint::RIGHT_ANKLE]);
        assert_eq!(hold.apply(&legs), legs);
        // One ankle and its knee: held.
        let one = hold.apply(&lose(&[9, joint::RIGHT_ANKLE]));
        assert_eq!((one.confidence[9], one.confidence[joint::RIGHT_ANKLE]), (0.3, 0.3));
    }

    #[test]
    fn torso_joints_are_never_held() {
        let mut hold = LimbHold::new(0, 2, 0.3, 1050 * MS);
        hold.apply(&body(0, 0.0, 0.0, 0.9));
        let mut o = body(1000, 0.0, 0.0, 0.9);
        o.confidence[joint::RIGHT_SHOULDER] = 0.0;
        assert_eq!(hold.apply(&o), o);
    }
}
