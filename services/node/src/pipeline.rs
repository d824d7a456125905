//! Whether each robot's pipeline is alive, from heartbeats keyed by robot *and* stage (issue
//! 14: the monitor matched heartbeats by stage name only, so one robot's live `features` stage
//! hid another robot's dead one). Pure: the caller passes the wall-clock instant (the
//! pipeline's health is about processes, not the dive's clock).
//!
//! A heartbeat counts for the robot in its key, `diverwatch/<robot>/health/<stage>`. A stage
//! that serves several robots from the topside is started once under a name of its own
//! (deploy/README.md): list that name with [`PipelineWatch::shared`] and its heartbeats count
//! for every robot.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// Robots watched at most: a publisher inventing robot names cannot grow this without bound.
pub const MAX_ROBOTS: usize = 256;

#[derive(Debug)]
struct Watched {
    /// When the robot was first seen: a stage is silent from then until its first heartbeat.
    since: Instant,
    /// Last heartbeat of each required stage of this robot.
    last: BTreeMap<String, Instant>,
    /// Why the pipeline is down, while it is.
    down: Option<String>,
}

/// The upstream stages of every robot the monitor watches.
#[derive(Debug)]
pub struct PipelineWatch {
    required: Vec<String>,
    silent_after: Duration,
    shared: BTreeSet<String>,
    /// Last heartbeat of each required stage running under a shared name.
    shared_last: BTreeMap<String, Instant>,
    robots: BTreeMap<String, Watched>,
}

impl PipelineWatch {
    /// Watches `required` stages (e.g. `features`, `classify`): a robot's pipeline is down when
    /// one of them has been silent for longer than `silent_after`.
    pub fn new(required: &[&str], silent_after: Duration) -> PipelineWatch {
        PipelineWatch {
            required: required.iter().map(|s| s.to_string()).collect(),
            silent_after,
            shared: BTreeSet::new(),
            shared_last: BTreeMap::new(),
            robots: BTreeMap::new(),
        }
    }

    /// Heartbeat robot names whose stages serve every robot (a topside stage for the fleet).
    pub fn shared<I: IntoIterator<Item = S>, S: Into<String>>(mut self, names: I) -> PipelineWatch {
        self.shared = names.into_iter().map(Into::into).collect();
        self
    }

    /// The monitor has data from `robot`: its pipeline is watched from `now` on. False when
    /// [`MAX_ROBOTS`] are already watched (the caller counts the refusal).
    pub fn robot_seen(&mut self, robot: &str, now: Instant) -> bool {
        if self.robots.contains_key(robot) {
            return true;
        }
        if self.robots.len() >= MAX_ROBOTS {
            return false;
        }
        self.robots.insert(robot.to_string(), Watched { since: now, last: BTreeMap::new(), down: None });
        true
    }

    /// A heartbeat from `stage` on `diverwatch/<robot>/health/<stage>`. It is kept only for a
    /// required stage of a watched robot (or of a shared name), so heartbeats under invented
    /// names cost no memory; false when it was not kept.
    pub fn heartbeat(&mut self, robot: &str, stage: &str, now: Instant) -> bool {
        if !self.required.iter().any(|s| s == stage) {
            return false;
        }
        if self.shared.contains(robot) {
            self.shared_last.insert(stage.to_string(), now);
            return true;
        }
        match self.robots.get_mut(robot) {
            Some(w) => {
                w.last.insert(stage.to_string(), now);
                true
            }
            None => false,
        }
    }

    /// The robots whose pipeline just went down (`Some(reason)`) or just came back (`None`).
    pub fn check(&mut self, now: Instant) -> Vec<(String, Option<String>)> {
        let mut changes = Vec::new();
        for (robot, w) in &mut self.robots {
            let silent: Vec<String> = self
                .required
                .iter()
                .filter_map(|stage| {
                    let last = [w.last.get(stage), self.shared_last.get(stage)].into_iter().flatten().max().copied().unwrap_or(w.since);
                    let since = now.saturating_duration_since(last);
                    (since > self.silent_after).then(|| format!("no heartbeat from the {stage} stage of {robot} for {:.1} s", since.as_secs_f64()))
                })
                .collect();
            let down = (!silent.is_empty()).then(|| silent.join("; "));
            if down.is_some() != w.down.is_some() {
                changes.push((robot.clone(), down.clone()));
            }
            w.down = down;
        }
        changes
    }

    /// Why `robot`'s pipeline is down, if it is.
    pub fn down(&self, robot: &str) -> Option<&str> {
        self.robots.get(robot).and_then(|w| w.down.as_deref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SILENT: Duration = Duration::from_secs(3);

    fn s(n: u64) -> Duration {
        Duration::from_secs(n)
    }

    #[test]
    fn one_robots_live_stage_does_not_hide_another_robots_dead_one() {
        let t0 = Instant::now();
        let mut w = PipelineWatch::new(&["features", "classify"], SILENT);
        assert!(w.robot_seen("auv1", t0) && w.robot_seen("auv2", t0));
        // Both pipelines beat, then auv2's features stage dies while auv1's lives on.
        for i in 0..=2 {
            for r in ["auv1", "auv2"] {
                assert!(w.heartbeat(r, "features", t0 + s(i)));
                assert!(w.heartbeat(r, "classify", t0 + s(i)));
            }
        }
        assert!(w.check(t0 + s(3)).is_empty());
        for i in 3..=8 {
            w.heartbeat("auv1", "features", t0 + s(i));
            w.heartbeat("auv1", "classify", t0 + s(i));
            w.heartbeat("auv2", "classify", t0 + s(i));
        }
        let changes = w.check(t0 + s(8));
        assert_eq!(changes.len(), 1, "{changes:?}");
        assert_eq!(changes[0].0, "auv2");
        assert!(changes[0].1.as_deref().is_some_and(|r| r.contains("features stage of auv2")), "{changes:?}");
        assert!(w.down("auv1").is_none() && w.down("auv2").is_some());
        assert!(w.check(t0 + s(8)).is_empty(), "reported once");
        // It comes back.
        w.heartbeat("auv2", "features", t0 + s(9));
        assert_eq!(w.check(t0 + s(9)), vec![("auv2".to_string(), None)]);
    }

    #[test]
    fn a_robot_never_heard_from_goes_down_after_the_grace_and_others_are_ignored() {
        let t0 = Instant::now();
        let mut w = PipelineWatch::new(&["features"], SILENT);
        w.robot_seen("auv1", t0);
        assert!(w.check(t0 + s(3)).is_empty(), "within the grace");
        assert_eq!(w.check(t0 + s(4)).len(), 1);
        // Heartbeats of unwatched robots and unrequired stages are not kept.
        assert!(!w.heartbeat("ghost", "features", t0));
        assert!(!w.heartbeat("auv1", "recorder", t0));
    }

    #[test]
    fn a_shared_stage_counts_for_every_robot() {
        let t0 = Instant::now();
        let mut w = PipelineWatch::new(&["features", "classify"], SILENT).shared(["topside"]);
        w.robot_seen("auv1", t0);
        w.robot_seen("auv2", t0);
        for i in 0..=10 {
            w.heartbeat("topside", "features", t0 + s(i));
            w.heartbeat("auv1", "classify", t0 + s(i));
            w.heartbeat("auv2", "classify", t0 + s(i));
        }
        assert!(w.check(t0 + s(10)).is_empty());
        // The shared stage dies: both robots' pipelines are down.
        assert_eq!(w.check(t0 + s(14)).len(), 2);
    }

    #[test]
    fn the_number_of_robots_is_bounded() {
        let t0 = Instant::now();
        let mut w = PipelineWatch::new(&["features"], SILENT);
        for i in 0..MAX_ROBOTS {
            assert!(w.robot_seen(&format!("r{i}"), t0));
        }
        assert!(!w.robot_seen("one-more", t0));
        assert!(w.robot_seen("r0", t0), "a watched robot stays watched");
    }
}
