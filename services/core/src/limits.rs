//! Bounds on the state a process keeps for keys that arrive from outside (issue 14: 20 000
//! distinct track keys grew the features stage by 135 MB, made the idle monitor republish
//! 20 000 states a second and killed the recorder). The defaults of every bound live here; the
//! stages refuse what is beyond them, count it, and say so in their log.

use std::collections::{BTreeMap, BTreeSet};
use thiserror::Error;

/// Robots a stage keeps state for (features, classify, monitor). A fleet is a handful.
pub const MAX_ROBOTS: usize = 64;
/// Divers (track ids) a stage keeps state for per robot. A camera sees a few divers at once;
/// the rest is room for the tracker's new ids over a dive, since a held track is never
/// forgotten.
pub const MAX_TRACKS_PER_ROBOT: usize = 256;
/// Divers a stage keeps state for over all its robots: what the monitor republishes every
/// second, whatever the number of robot names a flood invents.
pub const MAX_TRACKS: usize = 1024;
/// Channels of one recording file. MCAP numbers channels with 16 bits (65 535 at most, and
/// the display channels count too); an ordinary dive uses a few per diver.
pub const MAX_CHANNELS: usize = 8192;

/// How many robots, divers per robot and divers in all a stage keeps state for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackLimits {
    pub robots: usize,
    pub tracks_per_robot: usize,
    pub tracks: usize,
}

impl Default for TrackLimits {
    fn default() -> Self {
        TrackLimits { robots: MAX_ROBOTS, tracks_per_robot: MAX_TRACKS_PER_ROBOT, tracks: MAX_TRACKS }
    }
}

/// Why a key was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum Refused {
    #[error("robot `{robot}` refused: {limit} robots are already held (the limit)")]
    Robots { robot: String, limit: usize },
    #[error("diver {track} of robot `{robot}` refused: {limit} divers of `{robot}` are already held (the limit)")]
    Tracks { robot: String, track: u32, limit: usize },
    #[error("diver {track} of robot `{robot}` refused: {limit} divers of all robots are already held (the limit)")]
    AllTracks { robot: String, track: u32, limit: usize },
}

/// The (robot, track) keys a stage holds state for, within its [`TrackLimits`], and how many
/// were refused. A key once admitted stays admitted.
#[derive(Debug, Clone, Default)]
pub struct TrackSet {
    limits: TrackLimits,
    held: BTreeMap<String, BTreeSet<u32>>,
    tracks: usize,
    refused: u64,
}

impl TrackSet {
    pub fn new(limits: TrackLimits) -> TrackSet {
        TrackSet { limits, ..TrackSet::default() }
    }

    pub fn limits(&self) -> TrackLimits {
        self.limits
    }

    /// Admits `robot` (with no diver yet): Ok if it is held or there is room for it.
    pub fn admit_robot(&mut self, robot: &str) -> Result<(), Refused> {
        if self.held.contains_key(robot) {
            return Ok(());
        }
        if self.held.len() >= self.limits.robots {
            self.refused += 1;
            return Err(Refused::Robots { robot: robot.to_string(), limit: self.limits.robots });
        }
        self.held.insert(robot.to_string(), BTreeSet::new());
        Ok(())
    }

    /// Admits diver `track` of `robot`: Ok if it is held or there is room for it (and for its
    /// robot).
    pub fn admit(&mut self, robot: &str, track: u32) -> Result<(), Refused> {
        if self.held.get(robot).is_some_and(|t| t.contains(&track)) {
            return Ok(());
        }
        self.admit_robot(robot)?;
        let limit = self.limits.tracks_per_robot;
        let tracks = self.held.get_mut(robot).ok_or_else(|| Refused::Robots { robot: robot.to_string(), limit: self.limits.robots })?;
        if tracks.len() >= limit {
            self.refused += 1;
            return Err(Refused::Tracks { robot: robot.to_string(), track, limit });
        }
        if self.tracks >= self.limits.tracks {
            self.refused += 1;
            return Err(Refused::AllTracks { robot: robot.to_string(), track, limit: self.limits.tracks });
        }
        tracks.insert(track);
        self.tracks += 1;
        Ok(())
    }

    /// Whether diver `track` of `robot` is held.
    /// Gives `track`'s place back (the stage forgot the diver); whether it was held. The robot
    /// stays held.
    pub fn release(&mut self, robot: &str, track: u32) -> bool {
        let released = self.held.get_mut(robot).is_some_and(|t| t.remove(&track));
        if released {
            self.tracks -= 1;
        }
        released
    }

    pub fn holds(&self, robot: &str, track: u32) -> bool {
        self.held.get(robot).is_some_and(|t| t.contains(&track))
    }

    /// Divers held, over every robot.
    pub fn tracks(&self) -> usize {
        self.tracks
    }

    /// Robots held.
    pub fn robots(&self) -> usize {
        self.held.len()
    }

    /// Keys refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The log line for the refusal just counted, or `None` to stay quiet: the first refusal,
    /// then the 10th, 100th, ... (a flood of new keys must not become a flood of log lines).
    pub fn log_line(&self, stage: &str, why: &Refused) -> Option<String> {
        let n = self.refused;
        let say = n >= 1 && n.checked_ilog10().is_some_and(|e| 10u64.pow(e) == n);
        say.then(|| {
            format!(
                "{stage}: {why}; no state is kept for it and its messages are dropped and counted ({n} refused so far; at most {} robots, {} divers per robot, {} in all)",
                self.limits.robots, self.limits.tracks_per_robot, self.limits.tracks
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_beyond_the_limits_are_refused_and_counted_and_held_keys_stay() {
        let mut s = TrackSet::new(TrackLimits { robots: 2, tracks_per_robot: 3, tracks: 5 });
        for t in 0..3 {
            assert!(s.admit("a", t).is_ok());
        }
        assert_eq!(s.admit("a", 3), Err(Refused::Tracks { robot: "a".into(), track: 3, limit: 3 }));
        assert!(s.admit("a", 0).is_ok(), "a held diver stays held");
        assert!(s.admit("b", 7).is_ok());
        assert!(matches!(s.admit("c", 0), Err(Refused::Robots { .. })));
        assert!(matches!(s.admit_robot("c"), Err(Refused::Robots { .. })));
        assert!(s.admit_robot("b").is_ok());
        assert_eq!((s.robots(), s.tracks(), s.refused()), (2, 4, 3));
        assert!(s.holds("a", 2) && !s.holds("a", 3) && !s.holds("c", 0));
        // Room for one more diver in all, whichever robot.
        assert!(s.admit("b", 8).is_ok());
        assert_eq!(s.admit("b", 9), Err(Refused::AllTracks { robot: "b".into(), track: 9, limit: 5 }));
        assert_eq!((s.tracks(), s.refused()), (5, 4));
        // A released place is free again, for this robot or another.
        assert!(s.release("a", 1) && !s.release("a", 1) && !s.release("z", 0));
        assert!(s.admit("b", 9).is_ok());
        assert_eq!((s.tracks(), s.refused()), (5, 4));
    }

    #[test]
    fn refusals_are_logged_at_the_first_then_at_powers_of_ten() {
        let mut s = TrackSet::new(TrackLimits { robots: 1, tracks_per_robot: 1, tracks: 1 });
        s.admit("a", 0).unwrap();
        let mut logged = Vec::new();
        for t in 1..=20_000 {
            let why = s.admit("a", t).unwrap_err();
            if let Some(line) = s.log_line("features", &why) {
                logged.push((s.refused(), line));
            }
        }
        let at: Vec<u64> = logged.iter().map(|l| l.0).collect();
        assert_eq!(at, [1, 10, 100, 1000, 10_000]);
        assert!(logged[0].1.contains("diver 1 of robot `a` refused") && logged[0].1.contains("1 refused so far"), "{}", logged[0].1);
        assert_eq!(s.tracks(), 1);
    }
}
