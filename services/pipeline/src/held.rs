//! Per-diver state a stage keeps for track keys that arrive from outside the process, bounded
//! (issue 14): at most [`TrackLimits`] divers, and a diver with no input for
//! [`FORGET_AFTER_NS`] on its robot's clock forgotten, so that a tracker handing out new
//! identities over a long dive neither grows the stage nor fills its places. The features stage
//! (one window builder per diver) and the lift stage (one lift buffer per diver) share it.

use crate::monitor::ROBOT_CLOCK;
use crate::stage::StageError;
use diverwatch_core::limits::{TrackLimits, TrackSet};
use diverwatch_core::stream_clock::StreamClock;
use diverwatch_proto::KeyExpr;
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;

/// A diver with no input for this long, on its robot's clock, is forgotten: its state goes and
/// its place under the limits is free. A features window needs 5 s of poses and a lift clip
/// 2.7 s of 2D poses without a gap longer than the time base bridges (1 s), so a diver seen again
/// a minute later starts afresh whatever the stage kept.
pub const FORGET_AFTER_NS: i64 = 60_000_000_000;

/// One diver's state, and its robot's time when it last had an input.
struct Held<T> {
    state: T,
    seen_ns: i64,
}

/// A robot's clock: its inputs' capture times, judged against its history so that one stamp
/// far ahead cannot make every diver look idle.
struct RobotTime {
    clock: StreamClock<()>,
    swept_ns: i64,
}

/// The divers' states of one stage, keyed by (robot, track).
pub struct HeldTracks<T> {
    held: BTreeMap<(String, u32), Held<T>>,
    robots: BTreeMap<String, RobotTime>,
    tracks: TrackSet,
}

impl<T> HeldTracks<T> {
    pub fn new(limits: TrackLimits) -> Self {
        HeldTracks { held: BTreeMap::new(), robots: BTreeMap::new(), tracks: TrackSet::new(limits) }
    }

    /// Divers held, over every robot.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// Inputs refused because their robot or diver was beyond the limits.
    pub fn refused(&self) -> u64 {
        self.tracks.refused()
    }

    /// The states held, in key order.
    pub fn values(&self) -> impl Iterator<Item = &T> {
        self.held.values().map(|h| &h.state)
    }

    /// Forgets every diver and robot (a new recording starts from nothing); the limits stay.
    pub fn clear(&mut self) {
        self.held.clear();
        self.robots.clear();
        self.tracks = TrackSet::new(self.tracks.limits());
    }

    /// The state of diver `track` on `key`'s robot, for an input captured at `t_ns`, made by
    /// `make` when the diver is new. The robot's divers idle for [`FORGET_AFTER_NS`] go first
    /// (their places may be the one this diver needs). A robot or
    /// diver beyond the limits is refused (`stage` names the refusal) before anything of it is
    /// kept.
    pub fn get_or_insert(
        &mut self,
        stage: &str,
        key: &KeyExpr,
        track: u32,
        t_ns: i64,
        make: impl FnOnce() -> Result<T, StageError>,
    ) -> Result<&mut T, StageError> {
        let robot = key.robot.as_str();
        self.tracks.admit_robot(robot).map_err(|why| StageError::limit(stage, key, why, &self.tracks))?;
        let now = self.robot_time(robot, t_ns);
        if let Some(now) = now {
            self.forget_idle(robot, now);
        }
        self.tracks.admit(robot, track).map_err(|why| StageError::limit(stage, key, why, &self.tracks))?;
        let held = match self.held.entry((robot.to_string(), track)) {
            Entry::Occupied(e) => e.into_mut(),
            Entry::Vacant(e) => match make() {
                Ok(state) => e.insert(Held { state, seen_ns: i64::MIN }),
                Err(err) => {
                    self.tracks.release(robot, track);
                    return Err(err);
                }
            },
        };
        if let Some(now) = now {
            held.seen_ns = now;
        }
        Ok(&mut held.state)
    }

    /// `robot`'s clock after an input stamped `t_ns`; `None` while it has accepted none.
    fn robot_time(&mut self, robot: &str, t_ns: i64) -> Option<i64> {
        let r =
            self.robots.entry(robot.to_string()).or_insert_with(|| RobotTime { clock: StreamClock::new(ROBOT_CLOCK).unwrap_or_default(), swept_ns: i64::MIN });
        // What the clock drops or holds is the stage's to judge again; here only its time matters.
        let _ = r.clock.push(t_ns, ());
        r.clock.newest_ns()
    }

    /// Forgets `robot`'s divers idle for [`FORGET_AFTER_NS`], at most once a second of its time.
    fn forget_idle(&mut self, robot: &str, now_ns: i64) {
        let Some(r) = self.robots.get_mut(robot) else { return };
        if now_ns.saturating_sub(r.swept_ns) < 1_000_000_000 {
            return;
        }
        r.swept_ns = now_ns;
        let idle: Vec<(String, u32)> = self
            .held
            .range((robot.to_string(), 0)..=(robot.to_string(), u32::MAX))
            .filter(|(_, h)| now_ns.saturating_sub(h.seen_ns) >= FORGET_AFTER_NS)
            .map(|(k, _)| k.clone())
            .collect();
        for key in idle {
            self.held.remove(&key);
            self.tracks.release(&key.0, key.1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Topic;

    fn key(robot: &str, track: u32) -> KeyExpr {
        KeyExpr::new(robot, Topic::Pose2d { track })
    }

    /// Diver `track`'s input at `t_ns`: its state counts the inputs it has had.
    fn feed(h: &mut HeldTracks<u32>, robot: &str, track: u32, t_ns: i64) -> Result<u32, StageError> {
        let n = h.get_or_insert("test", &key(robot, track), track, t_ns, || Ok(0))?;
        *n += 1;
        Ok(*n)
    }

    #[test]
    fn robots_and_divers_beyond_the_limits_keep_nothing_and_are_counted() {
        let mut h = HeldTracks::new(TrackLimits { robots: 2, tracks_per_robot: 3, tracks: 5 });
        for track in 0..10_000 {
            let r = feed(&mut h, "a", track, 0);
            assert_eq!(r.is_ok(), track < 3, "diver {track}: {r:?}");
        }
        feed(&mut h, "b", 0, 0).unwrap();
        for robot in 0..1000 {
            let e = feed(&mut h, &format!("flood-{robot}"), 0, 0).unwrap_err();
            assert!(e.to_string().contains("robots are already held"), "{e}");
        }
        // Refused robots got no clock either.
        assert_eq!((h.len(), h.robots.len(), h.refused()), (4, 2, 10_000 - 3 + 1000));
        assert_eq!(feed(&mut h, "a", 1, 100).unwrap(), 2, "a held diver keeps its state");
    }

    #[test]
    fn idle_divers_are_forgotten_after_a_minute_of_their_robots_time() {
        let mut h = HeldTracks::new(TrackLimits { robots: 2, tracks_per_robot: 2, tracks: 4 });
        feed(&mut h, "a", 0, 0).unwrap();
        feed(&mut h, "a", 1, 0).unwrap();
        feed(&mut h, "a", 1, 0).unwrap();
        feed(&mut h, "b", 7, 0).unwrap();
        assert!(feed(&mut h, "a", 2, 0).is_err(), "two places, two divers");
        // One stamp far ahead (forged or broken) does not make the others look idle early.
        feed(&mut h, "a", 0, 3_600_000_000_000).unwrap();
        for k in 1..=590i64 {
            feed(&mut h, "a", 0, k * 100_000_000).unwrap();
        }
        assert_eq!(h.len(), 3, "59 s idle: kept");
        for k in 591..=610i64 {
            feed(&mut h, "a", 0, k * 100_000_000).unwrap();
        }
        assert_eq!(h.len(), 2, "diver 1 forgotten after 60 s; robot b's diver is judged by b's clock, not a's");
        assert_eq!(feed(&mut h, "a", 1, 61_100_000_000).unwrap(), 1, "diver 1 back: a fresh state in its old place");
        assert_eq!(feed(&mut h, "a", 2, 61_200_000_000).ok(), None, "and no place for another");
        h.clear();
        assert_eq!((h.len(), h.refused()), (0, 0));
    }

    #[test]
    fn a_state_that_cannot_be_made_takes_no_place() {
        let mut h: HeldTracks<u32> = HeldTracks::new(TrackLimits { robots: 1, tracks_per_robot: 1, tracks: 1 });
        let refused = h.get_or_insert("test", &key("a", 0), 0, 0, || Err(StageError::Config("no".into())));
        assert!(refused.is_err());
        assert_eq!(feed(&mut h, "a", 1, 0).unwrap(), 1);
    }
}
