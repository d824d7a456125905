//! The lifter's input and output contract (SPEC section 4), as pure functions shared by training
//! and serving: undistortion, the clip normalisation, root-relative targets, the training clips
//! of one diver track, and the streaming buffer that turns a diver's 2D keypoints into clips.

use crate::swap::{SwapGuard, SwapGuardConfig, SwapStats};
use crate::{JOINTS, ROOT, Variant};
use diverwatch_core::camera::PinholeCamera;
use diverwatch_core::layout::MIRROR;
use diverwatch_core::stream_clock::{ClockEvent, StreamClock, StreamClockStats};
use diverwatch_core::timebase::{Observation, Timebase, TimebaseConfig, TimebaseEvent};
use diverwatch_core::window::WINDOW_CLOCK;
use diverwatch_proto::Keypoint2d;
use std::collections::VecDeque;

/// Longest distance (ns) from a grid time to the ground-truth samples that bracket it; a grid
/// time without truth this close on both sides gives no training clip.
const MAX_TRUTH_GAP_NS: i64 = 250_000_000;

/// Undistorted normalised image coordinates (`(u - cx) / fx`, `(v - cy) / fy`, lens
/// distortion removed) of the 12 canonical keypoints of one frame, with their confidences. A
/// keypoint whose undistortion fails (non-finite, or outside the lens model's range) gets
/// confidence 0, so the time base treats it as missing.
pub fn undistorted(camera: &PinholeCamera, t_ns: i64, keypoints: &[Keypoint2d; JOINTS]) -> Observation<2> {
    let mut points = [[f64::NAN; 2]; JOINTS];
    let mut confidence = [0.0f32; JOINTS];
    for (j, k) in keypoints.iter().enumerate() {
        let px = [f64::from(k.x), f64::from(k.y)];
        if let Ok(n) = camera.undistort_normalized(camera.normalized_from_pixel(px)) {
            points[j] = n;
            confidence[j] = if k.confidence.is_finite() { k.confidence } else { 0.0 };
        }
    }
    Observation { t_ns, points, confidence }
}

/// The network input of one clip (SPEC section 4): `frames x 12 x 2` values, frame-major, of
/// `(p - r) / s` where `r` is the reference frame's left hip and `s` the Frobenius norm of the
/// reference frame's pose minus `r`. The reference frame is the frame the network predicts: the
/// centre one for [`Variant::Centred`], the last one for [`Variant::Causal`]. Also gives the
/// clip's log scale `ln s`, which a lifter with a scale input reads (the normalisation removes
/// the diver's size in the image, and with it how large the detector's jitter is against his
/// pose). `None` for a degenerate reference pose (all joints on the hip) or non-finite input.
pub fn normalise(points: &[[[f64; 2]; JOINTS]], reference: usize) -> Option<(Vec<f32>, f32)> {
    let r = points.get(reference)?[ROOT];
    let s = points[reference].iter().map(|p| (p[0] - r[0]).powi(2) + (p[1] - r[1]).powi(2)).sum::<f64>().sqrt();
    if !(s.is_finite() && s > 1e-9) {
        return None;
    }
    let mut out = Vec::with_capacity(points.len() * JOINTS * 2);
    for frame in points {
        for p in frame {
            out.push(((p[0] - r[0]) / s) as f32);
            out.push(((p[1] - r[1]) / s) as f32);
        }
    }
    out.iter().all(|v| v.is_finite()).then_some((out, s.ln() as f32))
}

/// `pose` minus its left hip: every joint relative to the root, the root at 0.
pub fn root_relative<T: Copy + std::ops::Sub<Output = T>>(pose: &[[T; 3]; JOINTS]) -> [[T; 3]; JOINTS] {
    let r = pose[ROOT];
    std::array::from_fn(|j| std::array::from_fn(|d| pose[j][d] - r[d]))
}

/// Training clips: inputs (`frames x 12 x 2` each, see [`normalise`]), their log scales and
/// root-relative 3D targets in metres (`12 x 3` each, camera frame), in matching order.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipSet {
    /// Frames per clip (the receptive field).
    pub frames: usize,
    /// `len x frames x 12 x 2`.
    pub inputs: Vec<f32>,
    /// `len`: each clip's log scale (see [`normalise`]).
    pub log_scales: Vec<f32>,
    /// `len x 12 x 3`, metres, root-relative.
    pub targets: Vec<f32>,
    /// `len`: the distance from the camera to each target's root (left hip) before it was made
    /// root-relative, metres; NaN where not known. `lift eval` scores the lifter by range with it.
    pub ranges_m: Vec<f32>,
}

impl ClipSet {
    /// An empty set of clips of `frames` frames.
    pub fn new(frames: usize) -> Self {
        ClipSet { frames, inputs: Vec::new(), log_scales: Vec::new(), targets: Vec::new(), ranges_m: Vec::new() }
    }

    /// Number of clips.
    pub fn len(&self) -> usize {
        self.targets.len() / (JOINTS * 3)
    }

    /// Whether there are no clips.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Values per input clip.
    pub fn input_size(&self) -> usize {
        self.frames * JOINTS * 2
    }

    /// Input `i`.
    pub fn input(&self, i: usize) -> &[f32] {
        let k = self.input_size();
        &self.inputs[i * k..(i + 1) * k]
    }

    /// Target `i` (`12 x 3`, flat).
    pub fn target(&self, i: usize) -> &[f32] {
        &self.targets[i * JOINTS * 3..(i + 1) * JOINTS * 3]
    }

    /// Appends one clip (input and log scale) whose root's range is not known.
    pub fn push(&mut self, input: &[f32], log_scale: f32, target: &[[f32; 3]; JOINTS]) {
        self.push_at(input, log_scale, target, f32::NAN);
    }

    /// Appends one clip whose target's root was `range_m` from the camera.
    pub fn push_at(&mut self, input: &[f32], log_scale: f32, target: &[[f32; 3]; JOINTS], range_m: f32) {
        debug_assert_eq!(input.len(), self.input_size());
        self.inputs.extend_from_slice(input);
        self.log_scales.push(log_scale);
        self.targets.extend(target.iter().flatten());
        self.ranges_m.push(range_m);
    }

    /// Appends every clip of `other` (same frames).
    pub fn extend(&mut self, other: &ClipSet) {
        debug_assert_eq!(self.frames, other.frames);
        self.inputs.extend_from_slice(&other.inputs);
        self.log_scales.extend_from_slice(&other.log_scales);
        self.targets.extend_from_slice(&other.targets);
        self.ranges_m.extend_from_slice(&other.ranges_m);
    }

    /// The clips cut to `frames` frames around each clip's predicted frame (`frames` odd and not
    /// above [`ClipSet::frames`]): a longer receptive field's clips become exactly the clips a
    /// `frames`-frame lifter of `variant` is fed at the same grid times, since the predicted frame
    /// normalises the clip and the time base is the same. `lift eval` scores lifters of different
    /// receptive fields on the same grid times this way.
    pub fn cropped(&self, variant: Variant, frames: usize) -> ClipSet {
        let frames = frames.min(self.frames);
        let start = (variant.target(self.frames) - variant.target(frames)) * JOINTS * 2;
        let mut out = ClipSet {
            frames,
            inputs: Vec::with_capacity(self.len() * frames * JOINTS * 2),
            log_scales: self.log_scales.clone(),
            targets: self.targets.clone(),
            ranges_m: self.ranges_m.clone(),
        };
        for i in 0..self.len() {
            out.inputs.extend_from_slice(&self.input(i)[start..start + frames * JOINTS * 2]);
        }
        out
    }

    /// The set plus its mirror image (the paper's horizontal-flip augmentation, applied to 2D and
    /// 3D together): x negated, left and right joints swapped. Twice as many clips.
    pub fn with_flips(&self) -> ClipSet {
        let mut out = self.clone();
        for i in 0..self.len() {
            let input = self.input(i);
            let mut flipped = vec![0.0f32; input.len()];
            for f in 0..self.frames {
                for (j, &mirror) in MIRROR.iter().enumerate() {
                    let src = (f * JOINTS + mirror) * 2;
                    let dst = (f * JOINTS + j) * 2;
                    flipped[dst] = -input[src];
                    flipped[dst + 1] = input[src + 1];
                }
            }
            let t = self.target(i);
            let target: [[f32; 3]; JOINTS] = std::array::from_fn(|j| {
                let k = MIRROR[j] * 3;
                [-t[k], t[k + 1], t[k + 2]]
            });
            // A mirror image has the same size: the log scale is kept.
            out.push_at(&flipped, self.log_scales[i], &target, self.ranges_m[i]);
        }
        out
    }
}

/// One diver track of a recording: its undistorted 2D observations (see [`undistorted`]) and its
/// 3D ground truth in the camera frame (metres), both in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackData {
    pub observations: Vec<Observation<2>>,
    pub truth: Vec<(i64, [[f64; 3]; JOINTS])>,
}

/// Linear interpolation of the truth at `t`, if samples within [`MAX_TRUTH_GAP_NS`] bracket it.
fn truth_at(truth: &[(i64, [[f64; 3]; JOINTS])], t: i64) -> Option<[[f64; 3]; JOINTS]> {
    let after = truth.partition_point(|(ts, _)| *ts < t);
    let (tb, b) = truth.get(after)?;
    if *tb == t {
        return Some(*b);
    }
    let (ta, a) = truth.get(after.checked_sub(1)?)?;
    if t - ta > MAX_TRUTH_GAP_NS || tb - t > MAX_TRUTH_GAP_NS {
        return None;
    }
    let w = (t - ta) as f64 / (tb - ta) as f64;
    Some(std::array::from_fn(|j| std::array::from_fn(|d| a[j][d] + (b[j][d] - a[j][d]) * w)))
}

/// One grid time of a continuous run: the clip, its root-relative truth and the root's range
/// from the camera, `None` where no truth brackets the predicted frame.
type RunClip = Option<(Clip, [[f32; 3]; JOINTS], f32)>;

/// The clips of one track in continuous runs: the 2D observations go through the same swap guard
/// (`None`: none), time base and [`LiftBuffer`] as in serving; a run ends where the time base
/// resets or a grid time gives no clip (a degenerate pose), so neighbours in a run are one grid
/// step apart.
fn track_runs(track: &TrackData, variant: Variant, frames: usize, timebase: TimebaseConfig, guard: Option<SwapGuardConfig>) -> Vec<Vec<RunClip>> {
    let mut runs: Vec<Vec<RunClip>> = vec![Vec::new()];
    let mut buffer = LiftBuffer::new(variant, frames, timebase).with_swap_guard(guard);
    let mut last_t: Option<i64> = None;
    for obs in &track.observations {
        for req in buffer.push(obs) {
            let clip = match req {
                BufferEvent::Reset => None,
                BufferEvent::Clip(clip) => Some(clip),
            };
            let next = clip.as_ref().map(|c| c.t_ns);
            if next.is_none() || last_t.is_some_and(|t| next != Some(t + timebase.dt_ns)) {
                runs.push(Vec::new());
            }
            last_t = next;
            if let (Some(clip), Some(run)) = (clip, runs.last_mut()) {
                let target = truth_at(&track.truth, clip.t_ns).map(|truth| {
                    let r = truth[ROOT];
                    (root_relative(&truth).map(|p| p.map(|v| v as f32)), (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt() as f32)
                });
                run.push(target.map(|(t, range)| (clip, t, range)));
            }
        }
    }
    runs
}

/// Every training clip of one track ([`track_runs`]); each clip's target is the ground truth at
/// the predicted frame's grid time, root-relative. `stride` keeps every stride-th clip of each
/// continuous run.
pub fn track_clips(track: &TrackData, variant: Variant, frames: usize, stride: usize, timebase: TimebaseConfig, guard: Option<SwapGuardConfig>) -> ClipSet {
    let mut set = ClipSet::new(frames);
    for run in track_runs(track, variant, frames, timebase, guard) {
        for (clip, target, range) in run.iter().step_by(stride.max(1)).flatten() {
            set.push_at(&clip.input, clip.log_scale, target, *range);
        }
    }
    set
}

/// Training clips in consecutive triples, for the lifter's motion loss: for every stride-th clip
/// `k` of each continuous run, the clips of grid times `k - 1`, `k` and `k + 1` (in that order,
/// clips `3i`, `3i + 1`, `3i + 2` of the set), when all three have ground truth. The pseudo-IMU
/// reads the second difference of the lifted poses, so training compares the second difference of
/// three predictions with the truth's (see [`crate::train`]).
pub fn track_motion_clips(
    track: &TrackData,
    variant: Variant,
    frames: usize,
    stride: usize,
    timebase: TimebaseConfig,
    guard: Option<SwapGuardConfig>,
) -> ClipSet {
    let mut set = ClipSet::new(frames);
    for run in track_runs(track, variant, frames, timebase, guard) {
        for k in (1..run.len().saturating_sub(1)).step_by(stride.max(1)) {
            if let (Some(a), Some(b), Some(c)) = (&run[k - 1], &run[k], &run[k + 1]) {
                for (clip, target, range) in [a, b, c] {
                    set.push_at(&clip.input, clip.log_scale, target, *range);
                }
            }
        }
    }
    set
}

/// One clip ready for the network.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// Grid time of the predicted frame, ns (capture time base).
    pub t_ns: i64,
    /// `frames x 12 x 2`, normalised (see [`normalise`]).
    pub input: Vec<f32>,
    /// The clip's log scale (see [`normalise`]).
    pub log_scale: f32,
    /// Per-joint confidence of the predicted frame: the detector's, from the observation nearest
    /// to `t_ns`, but never below [`ACCEPTED_CONFIDENCE`] (nor the buffer's own threshold): the
    /// lift stage's time base already accepted or interpolated every joint of the clip, so the
    /// stages after it must not drop a lifted joint again for a low detector score.
    pub confidence: [f32; JOINTS],
    /// Grid time of the clip's newest frame minus `t_ns`: the latency the variant adds
    /// (1.3 s for the centred 27-frame clip at 10 Hz, 0 for the causal one).
    pub delay_ns: i64,
}

/// The lowest confidence a lifted joint carries: the default threshold of the time base the
/// features stage puts 3D poses through, so a lifted joint always counts as observed there.
pub const ACCEPTED_CONFIDENCE: f32 = 0.3;

/// What a [`LiftBuffer`] gives back.
#[derive(Debug, Clone, PartialEq)]
pub enum BufferEvent {
    /// The time base reset (a long gap): everything before is forgotten.
    Reset,
    /// A clip for the network.
    Clip(Clip),
}

/// One diver's streaming 2D buffer: the time base (resampling onto 10 Hz, interpolating short
/// gaps, resetting on long ones), then the last `frames` grid samples; every new grid sample
/// after the buffer has filled (with edge padding: once it holds the frame to predict) gives
/// one clip. The clip's predicted frame is the centre one
/// (`frames / 2` samples old: 13 frames of latency at 27) or the newest (causal).
#[derive(Debug, Clone)]
pub struct LiftBuffer {
    variant: Variant,
    frames: usize,
    /// Judges each 2D pose's capture time against the track's history before the time base
    /// sees it, as in front of the features stage's windows (issue 14): one pose stamped far
    /// ahead no longer becomes the track's newest time, after which every genuine pose was
    /// dropped as out of order and the diver was never lifted again (found by `diverwatch
    /// fuzz`, which exercises the 2D path the hardening tests did not).
    clock: StreamClock<Observation<2>>,
    timebase: Timebase<2>,
    min_confidence: f32,
    samples: VecDeque<(i64, [[f64; 2]; JOINTS])>,
    /// Raw observations' times and confidences, for the clips' confidences.
    recent: VecDeque<(i64, [f32; JOINTS])>,
    /// Undoes the detector's left/right swaps before the time base sees a pose (none: off).
    swap_guard: Option<SwapGuard>,
    /// Clips as soon as the frame to predict is held, the older frames not yet held filled
    /// with the oldest one (see [`LiftBuffer::with_edge_padding`]).
    edge_padding: bool,
}

impl LiftBuffer {
    /// A buffer for clips of `frames` frames (odd, at least 1).
    pub fn new(variant: Variant, frames: usize, timebase: TimebaseConfig) -> Self {
        LiftBuffer {
            variant,
            frames: frames.max(1),
            // WINDOW_CLOCK's bounds are valid constants.
            clock: StreamClock::new(WINDOW_CLOCK).unwrap_or_default(),
            min_confidence: timebase.min_confidence,
            timebase: Timebase::new(timebase),
            samples: VecDeque::new(),
            recent: VecDeque::new(),
            swap_guard: None,
            edge_padding: false,
        }
    }

    /// The buffer with (or without) edge padding: after a (re)start it gives a clip as soon as
    /// it holds the frame the clip predicts (the first sample for [`Variant::Causal`], the 14th
    /// of 27 for [`Variant::Centred`]), the older frames it does not hold yet filled with its
    /// oldest one, as VideoPose3D pads a sequence's start; without, nothing until the whole clip
    /// is held (2.7 s at 27 frames), which delayed every window and sighting after a gap.
    pub fn with_edge_padding(mut self, on: bool) -> Self {
        self.edge_padding = on;
        self
    }

    /// The buffer with (or without) a [`SwapGuard`] in front of its time base.
    pub fn with_swap_guard(mut self, guard: Option<SwapGuardConfig>) -> Self {
        self.swap_guard = guard.map(SwapGuard::new);
        self
    }

    /// What the swap guard has relabelled (zeros without one).
    pub fn swap_stats(&self) -> SwapStats {
        self.swap_guard.as_ref().map(SwapGuard::stats).unwrap_or_default()
    }

    /// Counts of what the time base skipped.
    pub fn timebase_stats(&self) -> diverwatch_core::timebase::TimebaseStats {
        self.timebase.stats()
    }

    /// Capture times dropped as far from the track's, and clock jumps followed.
    pub fn clock_stats(&self) -> StreamClockStats {
        self.clock.stats()
    }

    fn confidence_at(&self, t_ns: i64) -> [f32; JOINTS] {
        // abs_diff: times come from outside, and i64::MIN - t overflows (found by `diverwatch
        // fuzz`: a 2D pose stamped near i64::MIN panicked the lift stage at its next clip).
        let nearest = self.recent.iter().min_by_key(|(t, _)| t.abs_diff(t_ns));
        let floor = self.min_confidence.max(ACCEPTED_CONFIDENCE);
        match nearest {
            Some((_, c)) => c.map(|c| if c >= floor { c } else { floor }),
            None => [floor; JOINTS],
        }
    }

    /// Feeds one observation (undistorted, see [`undistorted`]); returns resets and clips.
    pub fn push(&mut self, obs: &Observation<2>) -> Vec<BufferEvent> {
        let mut out = Vec::new();
        for ev in self.clock.push(obs.t_ns, obs.clone()) {
            match ev {
                ClockEvent::Use { item, .. } => self.feed(&item, &mut out),
                ClockEvent::Resync { from_ns, to_ns } => {
                    if self.timebase.restart_for_jump(from_ns, to_ns) {
                        self.samples.clear();
                        self.recent.clear();
                        if let Some(g) = &mut self.swap_guard {
                            g.clear();
                        }
                        out.push(BufferEvent::Reset);
                    }
                }
                // Counted in the clock's stats.
                ClockEvent::Dropped(_) => {}
            }
        }
        out
    }

    fn feed(&mut self, obs: &Observation<2>, out: &mut Vec<BufferEvent>) {
        let corrected;
        let obs = match &mut self.swap_guard {
            Some(g) => {
                corrected = g.correct(obs);
                &corrected
            }
            None => obs,
        };
        self.recent.push_back((obs.t_ns, obs.confidence));
        // The predicted frame is at most `frames` grid steps old; keep a little more.
        while self.recent.len() > 2 * self.frames + 4 {
            self.recent.pop_front();
        }
        for ev in self.timebase.push(obs) {
            match ev {
                TimebaseEvent::Reset { .. } => {
                    self.samples.clear();
                    out.push(BufferEvent::Reset);
                }
                TimebaseEvent::Sample { t_ns, points } => {
                    self.samples.push_back((t_ns, points));
                    if self.samples.len() > self.frames {
                        self.samples.pop_front();
                    }
                    let target = self.variant.target(self.frames);
                    let needed = if self.edge_padding { self.frames - target } else { self.frames };
                    if self.samples.len() < needed {
                        continue;
                    }
                    // At most `target` frames padded: the predicted frame is always one held.
                    let pad = self.frames - self.samples.len();
                    let points: Vec<[[f64; 2]; JOINTS]> = std::iter::repeat_n(self.samples[0].1, pad).chain(self.samples.iter().map(|s| s.1)).collect();
                    let Some((input, log_scale)) = normalise(&points, target) else { continue };
                    let t = self.samples[target - pad].0;
                    let delay_ns = self.samples.back().map_or(0, |s| s.0 - t);
                    out.push(BufferEvent::Clip(Clip { t_ns: t, input, log_scale, confidence: self.confidence_at(t), delay_ns }));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: f64) -> [[f64; 2]; JOINTS] {
        std::array::from_fn(|j| [0.1 * j as f64 + t, 0.05 * (j as f64).powi(2) - t])
    }

    #[test]
    fn normalised_clip_has_the_reference_hip_at_zero_and_a_unit_reference_pose() {
        let points: Vec<_> = (0..27).map(|f| pose(0.01 * f as f64)).collect();
        for reference in [13, 26] {
            let (x, log_scale) = normalise(&points, reference).unwrap();
            assert_eq!(x.len(), 27 * 12 * 2);
            // The log scale is that of the reference frame's centred pose.
            let p = &points[reference];
            let s: f64 = p.iter().map(|q| (q[0] - p[ROOT][0]).powi(2) + (q[1] - p[ROOT][1]).powi(2)).sum::<f64>().sqrt();
            assert!((f64::from(log_scale) - s.ln()).abs() < 1e-6, "{log_scale} against {}", s.ln());
            let frame = &x[reference * 24..(reference + 1) * 24];
            assert_eq!(&frame[ROOT * 2..ROOT * 2 + 2], &[0.0, 0.0]);
            let norm: f32 = frame.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-6, "{norm}");
        }
        // Translating and scaling the image changes nothing but the log scale, by the scale's log.
        let moved: Vec<_> = points.iter().map(|p| p.map(|q| [3.0 * q[0] + 7.0, 3.0 * q[1] - 2.0])).collect();
        let ((a, sa), (b, sb)) = (normalise(&points, 13).unwrap(), normalise(&moved, 13).unwrap());
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5));
        assert!((sb - sa - 3.0f32.ln()).abs() < 1e-5, "{sa} {sb}");
        // A degenerate pose gives no clip.
        assert_eq!(normalise(&vec![[[1.0, 1.0]; JOINTS]; 27], 13), None);
    }

    #[test]
    fn a_pose_stamped_at_the_ends_of_time_neither_panics_nor_blinds_the_track() {
        // Found by `diverwatch fuzz` (target stages): the clip's confidence looked for the
        // nearest raw observation by `(t - t_ns).abs()`, which overflows for such a stamp; and
        // with no stream clock in front of the time base, a stamp far ahead made every later
        // genuine pose out of order: the diver was never lifted again.
        for extreme in [i64::MIN, i64::MAX, i64::MIN + 1] {
            let mut b = LiftBuffer::new(Variant::Causal, 27, TimebaseConfig::default());
            let mut clips = 0;
            for k in 0..40i64 {
                let t_ns = if k == 5 { extreme } else { k * 100_000_000 };
                let obs = Observation { t_ns, points: pose(0.01 * k as f64), confidence: [0.9; JOINTS] };
                clips += b.push(&obs).iter().filter(|e| matches!(e, BufferEvent::Clip(_))).count();
            }
            // Every good pose after the bad one lifts: 34 of them, 27 to fill the clip.
            assert!(clips >= 34 - 26, "{extreme}: {clips} clips; the good poses around the bad one must still lift");
            assert_eq!(b.clock_stats().dropped(), 1, "{extreme}");
        }
    }

    /// The clips of 40 frames at 10 Hz of a drifting pose, all joints 0.9 sure.
    fn forty_frames(b: &mut LiftBuffer) -> Vec<Clip> {
        (0..40i64)
            .flat_map(|k| b.push(&Observation { t_ns: k * 100_000_000, points: pose(0.01 * k as f64), confidence: [0.9; JOINTS] }))
            .filter_map(|e| match e {
                BufferEvent::Clip(c) => Some(c),
                BufferEvent::Reset => None,
            })
            .collect()
    }

    #[test]
    fn the_buffer_predicts_the_centre_or_the_last_frame() {
        let cfg = TimebaseConfig::default();
        for (variant, latency) in [(Variant::Centred, 13), (Variant::Causal, 0)] {
            let mut b = LiftBuffer::new(variant, 27, cfg);
            let clips = forty_frames(&mut b);
            assert_eq!(clips.len(), 40 - 26, "{variant:?}");
            // The first clip ends at frame 26 and predicts frame 26 - latency.
            assert_eq!(clips[0].t_ns, (26 - latency) * 100_000_000, "{variant:?}");
            assert_eq!(clips[0].confidence, [0.9; JOINTS]);
            // The delay the monitor is told about: the newest frame minus the predicted one.
            assert!(clips.iter().all(|c| c.delay_ns == latency * 100_000_000), "{variant:?}");
        }
    }

    #[test]
    fn with_edge_padding_the_first_clip_comes_once_the_predicted_frame_is_held() {
        let cfg = TimebaseConfig::default();
        for (variant, latency) in [(Variant::Centred, 13), (Variant::Causal, 0)] {
            let mut b = LiftBuffer::new(variant, 27, cfg).with_edge_padding(true);
            let clips = forty_frames(&mut b);
            // One clip per grid frame from frame 0 on (causal) or from the 14th (centred): each
            // predicts frame k - latency, every one once, with the delay it really has.
            assert_eq!(clips.len(), 40 - latency as usize, "{variant:?}");
            for (i, c) in clips.iter().enumerate() {
                assert_eq!(c.t_ns, i as i64 * 100_000_000, "{variant:?} clip {i}");
                assert_eq!(c.delay_ns, latency * 100_000_000, "{variant:?}");
            }
            // The second clip: the oldest held frame repeated over the target - 1 frames not
            // held, then the held ones. The full clips are the unpadded buffer's.
            let frame = |c: &Clip, f: usize| c.input[f * JOINTS * 2..(f + 1) * JOINTS * 2].to_vec();
            let second = &clips[1];
            let padded = variant.target(27) - 1;
            assert!((0..=padded).all(|f| frame(second, f) == frame(second, 0)), "{variant:?}: padded with the oldest frame");
            assert_ne!(frame(second, padded + 1), frame(second, 0), "{variant:?}: the held frames follow");
            let full: Vec<Vec<f32>> = forty_frames(&mut LiftBuffer::new(variant, 27, cfg)).into_iter().map(|c| c.input).collect();
            let padded_inputs: Vec<Vec<f32>> = clips.iter().map(|c| c.input.clone()).collect();
            assert_eq!(full.as_slice(), &padded_inputs[clips.len() - full.len()..], "{variant:?}");
        }
    }

    #[test]
    fn a_joint_accepted_at_a_lower_threshold_is_not_dropped_downstream() {
        // The features stage drops 3D joints below the default time base threshold; the lift
        // stage's own (lower) one already accepted these, so they come out at that threshold.
        assert_eq!(ACCEPTED_CONFIDENCE, TimebaseConfig::default().min_confidence);
        let cfg = TimebaseConfig { min_confidence: 0.1, ..TimebaseConfig::default() };
        let mut b = LiftBuffer::new(Variant::Causal, 5, cfg);
        let mut conf = [0.9; JOINTS];
        conf[4] = 0.15;
        let mut clips = Vec::new();
        for k in 0..8i64 {
            let obs = Observation { t_ns: k * 100_000_000, points: pose(0.01 * k as f64), confidence: conf };
            clips.extend(b.push(&obs).into_iter().filter_map(|e| match e {
                BufferEvent::Clip(c) => Some(c),
                BufferEvent::Reset => None,
            }));
        }
        assert_eq!(clips.len(), 4, "the 0.15 joint is not missing at a 0.1 threshold");
        assert!(clips.iter().all(|c| c.confidence[4] == ACCEPTED_CONFIDENCE && c.confidence[0] == 0.9));
    }

    #[test]
    fn a_long_gap_empties_the_buffer() {
        let mut b = LiftBuffer::new(Variant::Causal, 5, TimebaseConfig::default());
        let mut events = Vec::new();
        for k in (0..10i64).chain(20..23) {
            let obs = Observation { t_ns: k * 100_000_000, points: pose(0.0), confidence: [0.9; JOINTS] };
            events.extend(b.push(&obs));
        }
        let clips = events.iter().filter(|e| matches!(e, BufferEvent::Clip(_))).count();
        assert!(events.contains(&BufferEvent::Reset));
        // 6 clips before the gap (frames 4..9), none after it: 3 samples < 5 frames.
        assert_eq!(clips, 6);
    }

    #[test]
    fn motion_clips_come_in_consecutive_triples() {
        let cfg = TimebaseConfig::default();
        let dt = cfg.dt_ns;
        let observations: Vec<_> = (0..40i64).map(|k| Observation { t_ns: k * dt, points: pose(0.01 * k as f64), confidence: [0.9; JOINTS] }).collect();
        let truth: Vec<_> = (0..40i64).map(|k| (k * dt, std::array::from_fn(|j| [k as f64 * j as f64, 0.0, 0.0]))).collect();
        let track = TrackData { observations, truth };
        let set = track_motion_clips(&track, Variant::Causal, 5, 2, cfg, None);
        // Clips for grid times 4..=39 (36 of them); centres 5, 7, ..., 37: 17 triples.
        assert_eq!(set.len(), 3 * 17);
        let plain = track_clips(&track, Variant::Causal, 5, 1, cfg, None);
        for i in 0..set.len() / 3 {
            // Triple i is centred on grid time 5 + 2i: the plain clips 2i, 2i + 1, 2i + 2.
            for d in 0..3 {
                assert_eq!(set.input(3 * i + d), plain.input(2 * i + d), "triple {i} clip {d}");
                assert_eq!(set.target(3 * i + d), plain.target(2 * i + d), "triple {i} clip {d}");
            }
        }
        // A gap longer than the time base's breaks a run: no triple spans it.
        let mut gappy = track.clone();
        gappy.observations.retain(|o| !(20 * dt..25 * dt).contains(&o.t_ns));
        let set = track_motion_clips(&gappy, Variant::Causal, 5, 1, cfg, None);
        let before_gap = 20 - 4 - 2; // clips 4..=19, triples centred 5..=18
        let after_gap = 40 - 29 - 2; // clips 29..=39, triples centred 30..=38
        assert_eq!(set.len(), 3 * (before_gap + after_gap));
    }

    #[test]
    fn flips_mirror_x_and_swap_sides() {
        let mut set = ClipSet::new(1);
        let input: Vec<f32> = (0..24).map(|v| v as f32).collect();
        let target: [[f32; 3]; JOINTS] = std::array::from_fn(|j| [j as f32, 1.0, 2.0]);
        set.push(&input, -2.5, &target);
        let f = set.with_flips();
        assert_eq!(f.len(), 2);
        assert_eq!(f.log_scales, [-2.5, -2.5], "a mirror image is as large");
        // Joint 0 (left shoulder) of the flip is the mirrored right shoulder (joint 1).
        assert_eq!(&f.input(1)[0..2], &[-2.0, 3.0]);
        assert_eq!(&f.target(1)[0..3], &[-1.0, 1.0, 2.0]);
    }

    #[test]
    fn truth_is_interpolated_only_across_short_gaps() {
        let a = [[0.0; 3]; JOINTS];
        let b = [[1.0; 3]; JOINTS];
        let truth = vec![(0, a), (100_000_000, b), (1_000_000_000, a)];
        assert_eq!(truth_at(&truth, 50_000_000).unwrap()[3], [0.5; 3]);
        assert_eq!(truth_at(&truth, 500_000_000), None);
        assert_eq!(truth_at(&truth, 1_000_000_000).unwrap()[0], [0.0; 3]);
    }
}
