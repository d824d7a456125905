//! Diver identities across frames (SPEC section 3): each frame's detections are assigned to the
//! live tracks by the Hungarian method (`pathfinding`'s Kuhn-Munkres) on a cost that mixes box
//! overlap and keypoint distance; a track is born after `birth_hits` consecutive matches and dies
//! after `death_misses` consecutive frames without one. Only confirmed tracks are reported, so a
//! diver leaving view simply stops being published (the monitor turns them LOST); the identity
//! is not reused.
//!
//! Pure: the caller passes each frame's detections in order; no clocks, no I/O.

use crate::decode::iou;
use diverwatch_proto::Detection2d;
use pathfinding::prelude::{Matrix, kuhn_munkres};

/// Settings of the [`Tracker`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Consecutive matched frames before a track is confirmed (given an identity and reported).
    pub birth_hits: u32,
    /// Consecutive frames without a match after which a confirmed track ends.
    pub death_misses: u32,
    /// Assignments costing more than this (0 = same place, 1 = nothing in common) are refused.
    pub max_cost: f32,
    /// Weight of the box term `1 - IoU` in the cost; the keypoint term gets `1 - box_weight`.
    pub box_weight: f32,
    /// Keypoints below this confidence do not enter the keypoint distance.
    pub keypoint_threshold: f32,
    /// Detections scoring below this are not tracked.
    pub min_score: f32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig { birth_hits: 3, death_misses: 5, max_cost: 0.8, box_weight: 0.5, keypoint_threshold: 0.3, min_score: 0.2 }
    }
}

impl TrackerConfig {
    /// Checks that the settings make sense.
    pub fn validate(&self) -> Result<(), String> {
        if self.birth_hits == 0 {
            return Err("birth hits must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.box_weight) {
            return Err(format!("box weight {} must be in [0, 1]", self.box_weight));
        }
        if !(self.max_cost > 0.0 && self.max_cost <= 1.0) {
            return Err(format!("max cost {} must be in (0, 1]", self.max_cost));
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Track {
    /// Identity, once confirmed.
    id: Option<u32>,
    bbox: [f32; 4],
    keypoints: Vec<diverwatch_proto::Keypoint2d>,
    /// Box centre velocity, pixels per frame (smoothed).
    velocity: [f32; 2],
    hits: u32,
    misses: u32,
}

impl Track {
    /// Where the track is expected this frame: last position moved on by its velocity for every
    /// frame since it was last seen.
    fn predicted_shift(&self) -> [f32; 2] {
        let n = (self.misses + 1) as f32;
        [self.velocity[0] * n, self.velocity[1] * n]
    }
}

/// One confirmed track matched in this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Assignment {
    /// The diver's identity, stable across frames.
    pub track_id: u32,
    /// Index of the detection in this frame's slice.
    pub detection: usize,
}

/// Multi-person tracker. See the module documentation.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    tracks: Vec<Track>,
    next_id: u32,
}

/// Cost of matching a detection to a track (predicted by `shift`) in [0, 1].
fn cost(cfg: &TrackerConfig, t: &Track, shift: [f32; 2], d: &Detection2d) -> f32 {
    let b = t.bbox;
    let pb = [b[0] + shift[0], b[1] + shift[1], b[2] + shift[0], b[3] + shift[1]];
    let box_term = 1.0 - iou(&pb, &d.bbox);
    // Keypoint term: mean distance of the joints both see, in units of the track's box size,
    // saturating at one box size.
    let scale = ((b[2] - b[0]).max(1.0) * (b[3] - b[1]).max(1.0)).sqrt();
    let (mut sum, mut n) = (0.0f32, 0usize);
    if t.keypoints.len() == d.keypoints.len() {
        for (a, k) in t.keypoints.iter().zip(&d.keypoints) {
            if a.confidence >= cfg.keypoint_threshold && k.confidence >= cfg.keypoint_threshold {
                sum += (a.x + shift[0] - k.x).hypot(a.y + shift[1] - k.y);
                n += 1;
            }
        }
    }
    if n == 0 {
        return box_term;
    }
    let kp_term = (sum / n as f32 / scale).min(1.0);
    cfg.box_weight * box_term + (1.0 - cfg.box_weight) * kp_term
}

fn centre(b: &[f32; 4]) -> [f32; 2] {
    [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0]
}

impl Tracker {
    /// A tracker with no tracks. Call [`TrackerConfig::validate`] first for user input.
    pub fn new(cfg: TrackerConfig) -> Tracker {
        Tracker { cfg, tracks: Vec::new(), next_id: 0 }
    }

    /// Identities handed out so far.
    pub fn identities(&self) -> u32 {
        self.next_id
    }

    /// Confirmed tracks alive now (seen, or missed for at most `death_misses` frames).
    pub fn live(&self) -> usize {
        self.tracks.iter().filter(|t| t.id.is_some()).count()
    }

    /// Takes one frame's detections; returns the confirmed tracks matched in it, by identity.
    pub fn update(&mut self, detections: &[Detection2d]) -> Vec<Assignment> {
        let cfg = &self.cfg;
        let usable: Vec<usize> = (0..detections.len()).filter(|&i| detections[i].score >= cfg.min_score).collect();
        let (nt, nd) = (self.tracks.len(), usable.len());
        // matched[track] = Some(detection index)
        let mut matched: Vec<Option<usize>> = vec![None; nt];
        if nt > 0 && nd > 0 {
            let costs: Vec<Vec<f32>> = self
                .tracks
                .iter()
                .map(|t| {
                    let shift = t.predicted_shift();
                    usable.iter().map(|&d| cost(cfg, t, shift, &detections[d])).collect()
                })
                .collect();
            // Kuhn-Munkres maximises integer weights over a matrix with no more rows than
            // columns: weight = how far under the gate a pair is, in millionths (0 for a pair
            // over the gate, which is then unmatched whatever the assignment says).
            let weight = |c: f32| (((cfg.max_cost - c).max(0.0)) * 1e6) as i64;
            let transpose = nt > nd;
            let (rows, cols) = if transpose { (nd, nt) } else { (nt, nd) };
            let m = Matrix::from_fn(rows, cols, |(r, c)| if transpose { weight(costs[c][r]) } else { weight(costs[r][c]) });
            let (_, assign) = kuhn_munkres(&m);
            for (r, &c) in assign.iter().enumerate() {
                let (t, d) = if transpose { (c, r) } else { (r, c) };
                if costs[t][d] <= cfg.max_cost {
                    matched[t] = Some(usable[d]);
                }
            }
        }
        let mut taken = vec![false; detections.len()];
        let mut out = Vec::new();
        for (t, m) in self.tracks.iter_mut().zip(&matched) {
            match *m {
                Some(d) => {
                    let det = &detections[d];
                    taken[d] = true;
                    let (c0, c1) = (centre(&t.bbox), centre(&det.bbox));
                    let steps = (t.misses + 1) as f32;
                    let v = [(c1[0] - c0[0]) / steps, (c1[1] - c0[1]) / steps];
                    t.velocity = [0.5 * t.velocity[0] + 0.5 * v[0], 0.5 * t.velocity[1] + 0.5 * v[1]];
                    t.bbox = det.bbox;
                    t.keypoints = det.keypoints.clone();
                    t.hits += 1;
                    t.misses = 0;
                    if t.id.is_none() && t.hits >= self.cfg.birth_hits {
                        t.id = Some(self.next_id);
                        self.next_id += 1;
                    }
                    if let Some(id) = t.id {
                        out.push(Assignment { track_id: id, detection: d });
                    }
                }
                None => {
                    t.misses += 1;
                    // A tentative track must be matched in consecutive frames.
                    if t.id.is_none() {
                        t.hits = 0;
                    }
                }
            }
        }
        let death = self.cfg.death_misses;
        self.tracks.retain(|t| if t.id.is_some() { t.misses <= death } else { t.hits > 0 });
        for &d in &usable {
            if !taken[d] {
                let det = &detections[d];
                let mut t = Track { id: None, bbox: det.bbox, keypoints: det.keypoints.clone(), velocity: [0.0, 0.0], hits: 1, misses: 0 };
                if self.cfg.birth_hits <= 1 {
                    t.id = Some(self.next_id);
                    self.next_id += 1;
                    out.push(Assignment { track_id: self.next_id - 1, detection: d });
                }
                self.tracks.push(t);
            }
        }
        out.sort_by_key(|a| a.track_id);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Keypoint2d;

    /// A person whose box is 40 x 100 with its top-left corner at (x, y), 17 keypoints on a
    /// vertical line down the middle.
    fn person(x: f32, y: f32) -> Detection2d {
        Detection2d {
            bbox: [x, y, x + 40.0, y + 100.0],
            score: 0.8,
            keypoints: (0..17).map(|k| Keypoint2d { x: x + 20.0, y: y + 5.0 * k as f32 + 10.0, confidence: 0.9 }).collect(),
        }
    }

    fn ids(a: &[Assignment]) -> Vec<u32> {
        a.iter().map(|a| a.track_id).collect()
    }

    #[test]
    fn birth_after_k_hits_and_death_after_m_misses() {
        let mut t = Tracker::new(TrackerConfig { birth_hits: 3, death_misses: 2, ..TrackerConfig::default() });
        assert!(t.update(&[person(0.0, 0.0)]).is_empty());
        assert!(t.update(&[person(2.0, 0.0)]).is_empty());
        assert_eq!(t.update(&[person(4.0, 0.0)]), vec![Assignment { track_id: 0, detection: 0 }]);
        // Two missed frames are bridged; the identity survives.
        assert!(t.update(&[]).is_empty());
        assert!(t.update(&[]).is_empty());
        assert_eq!(t.live(), 1);
        assert_eq!(ids(&t.update(&[person(10.0, 0.0)])), vec![0]);
        // Three misses end it: the person coming back is a new track, born after 3 hits again.
        for _ in 0..3 {
            t.update(&[]);
        }
        assert_eq!(t.live(), 0);
        assert!(t.update(&[person(10.0, 0.0)]).is_empty());
        assert!(t.update(&[person(10.0, 0.0)]).is_empty());
        assert_eq!(ids(&t.update(&[person(10.0, 0.0)])), vec![1]);
        assert_eq!(t.identities(), 2);
    }

    #[test]
    fn a_one_frame_false_positive_never_gets_an_identity() {
        let mut t = Tracker::new(TrackerConfig::default());
        t.update(&[person(300.0, 0.0)]);
        t.update(&[]);
        t.update(&[person(300.0, 0.0)]);
        t.update(&[]);
        assert_eq!(t.identities(), 0);
    }

    #[test]
    fn two_people_walking_past_each_other_keep_their_identities() {
        // A walks right and B walks left at 6 px per frame on the same row, 20 px apart
        // vertically; they cross around frame 25. The detector lists them in a random-looking
        // order each frame.
        let mut t = Tracker::new(TrackerConfig::default());
        let mut first_seen: Option<(u32, u32)> = None;
        for f in 0..50 {
            let a = person(f as f32 * 6.0, 0.0);
            let b = person(300.0 - f as f32 * 6.0, 20.0);
            let swap = (f * 7) % 3 == 0;
            let dets = if swap { vec![b.clone(), a.clone()] } else { vec![a.clone(), b.clone()] };
            let out = t.update(&dets);
            if f < 2 {
                assert!(out.is_empty());
                continue;
            }
            assert_eq!(out.len(), 2, "frame {f}");
            let id_of = |want: &Detection2d| out.iter().find(|x| dets[x.detection].bbox == want.bbox).map(|x| x.track_id).unwrap();
            let now = (id_of(&a), id_of(&b));
            let first = *first_seen.get_or_insert(now);
            assert_eq!(now, first, "identities swapped at frame {f}");
        }
        assert_eq!(t.identities(), 2);
    }

    #[test]
    fn a_far_jump_is_a_new_person_not_the_old_one() {
        let mut t = Tracker::new(TrackerConfig { birth_hits: 1, ..TrackerConfig::default() });
        assert_eq!(ids(&t.update(&[person(0.0, 0.0)])), vec![0]);
        assert_eq!(ids(&t.update(&[person(400.0, 300.0)])), vec![1]);
    }

    #[test]
    fn low_scores_are_not_tracked_and_bad_settings_are_refused() {
        let mut t = Tracker::new(TrackerConfig { birth_hits: 1, min_score: 0.5, ..TrackerConfig::default() });
        let mut weak = person(0.0, 0.0);
        weak.score = 0.3;
        assert!(t.update(&[weak]).is_empty());
        assert!(TrackerConfig { birth_hits: 0, ..TrackerConfig::default() }.validate().is_err());
        assert!(TrackerConfig { max_cost: 0.0, ..TrackerConfig::default() }.validate().is_err());
        assert!(TrackerConfig { box_weight: 1.5, ..TrackerConfig::default() }.validate().is_err());
        assert!(TrackerConfig::default().validate().is_ok());
    }

    #[test]
    fn more_tracks_than_detections_still_assigns() {
        let mut t = Tracker::new(TrackerConfig { birth_hits: 1, ..TrackerConfig::default() });
        t.update(&[person(0.0, 0.0), person(200.0, 0.0), person(400.0, 0.0)]);
        // Only the middle one is seen: it keeps identity 1.
        let out = t.update(&[person(202.0, 0.0)]);
        assert_eq!(out, vec![Assignment { track_id: 1, detection: 0 }]);
    }
}
