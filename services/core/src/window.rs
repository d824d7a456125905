//! One diver's stream of 3D poses -> pseudo-IMU windows: the time base, then each grid step's
//! row ([`imu::window`] of the poses the step reads), then a window of the newest N rows every
//! `stride` grid steps. The features service and the offline dataset extraction both run
//! exactly this.
//!
//! In front of the time base, a [`StreamClock`] judges each pose's capture time against the
//! track's history (issue 14): one pose stamped an hour ahead or behind is dropped and counted
//! ([`WindowBuilder::clock_stats`]) instead of becoming the track's newest time, after which
//! every genuine pose was dropped as out of order; a genuine clock jump is followed after
//! [`crate::stream_clock::RESYNC_AFTER`] poses on the new timeline, with a
//! [`ResetReason::ClockJump`] when the time base cannot follow it by itself.

use crate::imu::{self, FeatureLayout, Pose};
use crate::limb_hold::LimbHold;
use crate::stream_clock::{ClockEvent, MAX_AHEAD_NS, RESYNC_AFTER, StreamClock, StreamClockConfig, StreamClockConfigError, StreamClockStats};
use crate::timebase::{Observation, ResetReason, Timebase, TimebaseConfig, TimebaseEvent};
use std::collections::VecDeque;
use thiserror::Error;

/// Window settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowConfig {
    pub layout: FeatureLayout,
    /// Steps per window (paper: N = 50).
    pub n: usize,
    /// Grid steps between consecutive windows.
    pub stride: usize,
    pub timebase: TimebaseConfig,
    /// A limb joint missing this long (ns) is carried with the torso ([`LimbHold`]) instead of
    /// resetting the time base once its gap limit passes; `None`: never (training's windows).
    pub hold_limbs_after_ns: Option<i64>,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig { layout: FeatureLayout::Trans, n: 50, stride: 1, timebase: TimebaseConfig::default(), hold_limbs_after_ns: None }
    }
}

/// The most limb joints the window builder holds at once ([`LimbHold`]): one limb's end and its
/// middle joint.
pub const HOLD_AT_MOST: usize = 2;

/// The longest window accepted, in steps: 10 000 (1000 s at 10 Hz, against the paper's 50). A
/// window costs N rows of memory per track and N rows of copying per window; an unchecked N from a
/// configuration (`[imu] n = 1000000000`) made the builder allocate hundreds of gigabytes.
pub const MAX_WINDOW_N: usize = 10_000;

/// The stream clock in front of every window builder: [`MAX_AHEAD_NS`] and [`RESYNC_AFTER`], and
/// 1 s behind. Poses reach the features stage in order (one publisher per track), so a pose more
/// than 1 s older than the newest is no reordering; and a forged stamp up to 10 s ahead, which
/// the stream clock cannot tell from a long gap, then freezes the track for at most about 1 s:
/// the genuine poses behind it resynchronise the clock instead of waiting for it to catch up.
pub const WINDOW_CLOCK: StreamClockConfig = StreamClockConfig { max_ahead_ns: MAX_AHEAD_NS, max_behind_ns: 1_000_000_000, resync_after: RESYNC_AFTER };

#[derive(Debug, Error, PartialEq)]
pub enum WindowConfigError {
    #[error("window length N must be at least 1, got {0}")]
    N(usize),
    #[error("window length N must be at most {MAX_WINDOW_N}, got {0}")]
    TooLong(usize),
    #[error("window stride must be at least 1, got {0}")]
    Stride(usize),
    #[error("grid spacing must be positive, got {0} ns")]
    Dt(i64),
    #[error(transparent)]
    Clock(#[from] StreamClockConfigError),
}

impl WindowConfig {
    pub fn validate(&self) -> Result<(), WindowConfigError> {
        if self.n == 0 {
            return Err(WindowConfigError::N(self.n));
        }
        if self.n > MAX_WINDOW_N {
            return Err(WindowConfigError::TooLong(self.n));
        }
        if self.stride == 0 {
            return Err(WindowConfigError::Stride(self.stride));
        }
        if self.timebase.dt_ns <= 0 {
            return Err(WindowConfigError::Dt(self.timebase.dt_ns));
        }
        Ok(())
    }

    pub fn dt_s(&self) -> f64 {
        self.timebase.dt_ns as f64 * 1e-9
    }

    /// Grid poses a window is computed from (`n + 2`, more for a layout with long spans).
    pub fn poses_per_window(&self) -> usize {
        imu::poses_for_window(self.layout, self.n)
    }
}

/// A finished window.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// Grid time of the first and last acceleration step.
    pub start_ns: i64,
    pub end_ns: i64,
    /// Grid time of the newest pose used (one step after `end_ns`).
    pub newest_ns: i64,
    /// N x channels, time-major, un-normalised.
    pub data: Vec<f32>,
}

/// Output of the builder.
#[derive(Debug, Clone, PartialEq)]
pub enum WindowEvent {
    Window(Window),
    Reset { t_ns: i64, reason: ResetReason },
}

/// Counted skips.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WindowStats {
    pub windows: u64,
    /// Windows dropped because a pose had no body frame (degenerate torso).
    pub degenerate: u64,
    /// Joint values filled in by the limb hold.
    pub held_joints: u64,
}

/// Per-track window builder.
#[derive(Debug, Clone)]
pub struct WindowBuilder {
    cfg: WindowConfig,
    clock: StreamClock<Observation<3>>,
    timebase: Timebase<3>,
    hold: Option<LimbHold>,
    /// The newest grid poses: as many as one step's row reads (3, more with long spans).
    poses: VecDeque<(i64, Pose)>,
    /// The newest N steps' rows, each with its grid time (the centre of its pose triple);
    /// `None` where [`imu::window`] refused the step's poses (a degenerate torso).
    rows: VecDeque<(i64, Option<Vec<f32>>)>,
    steps_since_window: usize,
    stats: WindowStats,
}

impl WindowBuilder {
    pub fn new(cfg: WindowConfig) -> Result<Self, WindowConfigError> {
        Self::with_stream_clock(cfg, WINDOW_CLOCK)
    }

    /// A builder whose poses are judged by a stream clock with `clock` bounds instead of
    /// [`WINDOW_CLOCK`] ([`StreamClockConfig::unguarded`]: as before the guard existed).
    pub fn with_stream_clock(cfg: WindowConfig, clock: StreamClockConfig) -> Result<Self, WindowConfigError> {
        cfg.validate()?;
        Ok(WindowBuilder {
            cfg,
            clock: StreamClock::new(clock)?,
            timebase: Timebase::new(cfg.timebase),
            hold: cfg
                .hold_limbs_after_ns
                .map(|after| LimbHold::new(after, HOLD_AT_MOST, cfg.timebase.min_confidence, cfg.timebase.max_gap_ns.saturating_add(cfg.timebase.dt_ns / 2))),
            poses: VecDeque::with_capacity(imu::poses_for_window(cfg.layout, 1)),
            rows: VecDeque::with_capacity(cfg.n),
            steps_since_window: 0,
            stats: WindowStats::default(),
        })
    }

    pub fn config(&self) -> &WindowConfig {
        &self.cfg
    }
    pub fn stats(&self) -> WindowStats {
        WindowStats { held_joints: self.hold.as_ref().map_or(0, LimbHold::held), ..self.stats }
    }
    pub fn timebase_stats(&self) -> crate::timebase::TimebaseStats {
        self.timebase.stats()
    }
    /// Poses dropped for a capture time far from the track's (counted when the track went on
    /// without them), and clock jumps followed.
    pub fn clock_stats(&self) -> StreamClockStats {
        self.clock.stats()
    }

    /// Feeds one observed pose; returns finished windows and resets. A pose far ahead of or
    /// behind the track is held until the track shows whether its clock jumped: dropped if not,
    /// released with those after it if so (see [`crate::stream_clock`]).
    pub fn push(&mut self, obs: &Observation<3>) -> Vec<WindowEvent> {
        let mut out = Vec::new();
        for ev in self.clock.push(obs.t_ns, obs.clone()) {
            match ev {
                ClockEvent::Use { item, .. } => self.feed(&item, &mut out),
                ClockEvent::Resync { from_ns, to_ns } => {
                    if self.timebase.restart_for_jump(from_ns, to_ns) {
                        self.poses.clear();
                        self.rows.clear();
                        self.steps_since_window = 0;
                        if let Some(h) = &mut self.hold {
                            h.clear();
                        }
                        out.push(WindowEvent::Reset { t_ns: to_ns, reason: ResetReason::ClockJump { from_ns, to_ns } });
                    }
                }
                // Counted in the clock's stats.
                ClockEvent::Dropped(_) => {}
            }
        }
        out
    }

    fn feed(&mut self, obs: &Observation<3>, out: &mut Vec<WindowEvent>) {
        let held;
        let obs = match &mut self.hold {
            Some(h) => {
                held = h.apply(obs);
                &held
            }
            None => obs,
        };
        for ev in self.timebase.push(obs) {
            match ev {
                TimebaseEvent::Reset { t_ns, reason } => {
                    self.poses.clear();
                    self.rows.clear();
                    self.steps_since_window = 0;
                    // Positions from before the reset are not carried into the new run.
                    if let Some(h) = &mut self.hold {
                        h.clear();
                    }
                    out.push(WindowEvent::Reset { t_ns, reason });
                }
                TimebaseEvent::Sample { t_ns, points } => {
                    if let Some(w) = self.on_sample(t_ns, points) {
                        out.push(WindowEvent::Window(w));
                    }
                }
            }
        }
    }

    /// A window's rows are its steps' rows: each step's row is [`imu::window`] of the poses that
    /// step reads, so every step is computed once however many windows hold it (the same
    /// numbers as [`imu::window`] of a window's N + 2 poses: each row reads only its own poses).
    fn on_sample(&mut self, t_ns: i64, pose: Pose) -> Option<Window> {
        let n = self.cfg.n;
        // A one-step window's poses.
        let per_step = imu::poses_for_window(self.cfg.layout, 1);
        if self.poses.len() == per_step {
            self.poses.pop_front();
        }
        self.poses.push_back((t_ns, pose));
        if self.poses.len() < per_step {
            return None;
        }
        let step_poses: Vec<Pose> = self.poses.iter().map(|p| p.1).collect();
        let centre_ns = self.poses[per_step - 2].0;
        if self.rows.len() == n {
            self.rows.pop_front();
        }
        self.rows.push_back((centre_ns, imu::window(&step_poses, self.cfg.dt_s(), self.cfg.layout).ok()));
        if self.rows.len() < n {
            return None;
        }
        // The first full buffer makes a window; then every `stride` steps.
        let due = self.steps_since_window == 0 || self.steps_since_window >= self.cfg.stride;
        self.steps_since_window += 1;
        if !due {
            return None;
        }
        self.steps_since_window = 1;
        let mut data = Vec::with_capacity(n * self.cfg.layout.channels());
        for (_, row) in &self.rows {
            match row {
                Some(row) => data.extend_from_slice(row),
                None => {
                    self.stats.degenerate += 1;
                    return None;
                }
            }
        }
        self.stats.windows += 1;
        Some(Window { start_ns: self.rows[0].0, end_ns: centre_ns, newest_ns: t_ns, data })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::JOINTS;

    fn obs(i: i64, f: impl Fn(f64) -> f64) -> Observation<3> {
        let t = i as f64 * 0.1;
        let torso = [[0.2, -0.5, 4.0], [-0.2, -0.5, 4.0], [0.12, 0.0, 4.0], [-0.12, 0.0, 4.0]];
        let mut points = [[0.0; 3]; JOINTS];
        for (j, p) in points.iter_mut().enumerate() {
            *p = [0.01 * j as f64, 0.05 * j as f64, 4.0];
        }
        points[0] = torso[0];
        points[1] = torso[1];
        points[6] = torso[2];
        points[7] = torso[3];
        points[4][0] += f(t);
        Observation { t_ns: i * 100_000_000, points, confidence: [1.0; JOINTS] }
    }

    #[test]
    fn windows_come_every_stride_steps_after_n_plus_2_poses() {
        let cfg = WindowConfig { n: 10, stride: 3, ..Default::default() };
        let mut b = WindowBuilder::new(cfg).unwrap();
        let mut ends = Vec::new();
        for i in 0..30 {
            for ev in b.push(&obs(i, |t| 0.5 * 2.0 * t * t)) {
                if let WindowEvent::Window(w) = ev {
                    assert_eq!(w.data.len(), 10 * 33);
                    // x'' of the left wrist relative to the hip: 2.0 m/s^2 (channel 4 * 3).
                    assert!(w.data.chunks(33).all(|r| (r[12] - 2.0).abs() < 1e-4), "{:?}", &w.data[..33]);
                    ends.push((w.start_ns / 100_000_000, w.end_ns / 100_000_000, w.newest_ns / 100_000_000));
                }
            }
        }
        assert_eq!(ends[0], (1, 10, 11));
        assert_eq!(ends.iter().map(|e| e.2).collect::<Vec<_>>(), vec![11, 14, 17, 20, 23, 26, 29]);
    }

    #[test]
    fn a_long_span_layout_waits_18_poses_more_and_its_steps_end_where_the_others_do() {
        let cfg = WindowConfig { n: 10, stride: 3, layout: FeatureLayout::LimbsSpan, ..Default::default() };
        let mut b = WindowBuilder::new(cfg).unwrap();
        let mut ends = Vec::new();
        for i in 0..40 {
            for ev in b.push(&obs(i, |t| 0.5 * 2.0 * t * t)) {
                if let WindowEvent::Window(w) = ev {
                    assert_eq!(w.data.len(), 10 * 56);
                    // span5.left_wrist and span10.left_wrist (channels 48 and 52): 2.0 m/s^2 as well.
                    assert!(w.data.chunks(56).all(|r| (r[12] - 2.0).abs() < 1e-4 && (r[48] - 2.0).abs() < 1e-3 && (r[52] - 2.0).abs() < 1e-3));
                    ends.push((w.start_ns / 100_000_000, w.end_ns / 100_000_000, w.newest_ns / 100_000_000));
                }
            }
        }
        assert_eq!(ends[0], (19, 28, 29));
        assert_eq!(ends.iter().map(|e| e.2).collect::<Vec<_>>(), vec![29, 32, 35, 38]);
    }

    #[test]
    fn a_wrist_lost_for_3_s_resets_the_windows_unless_limbs_are_held() {
        // Poses 0..60 at 10 Hz; the right wrist is lost (confidence 0.05) from pose 20 to 50.
        let run = |hold: Option<i64>| {
            let cfg = WindowConfig {
                n: 10,
                timebase: TimebaseConfig { max_gap_ns: 1_000_000_000, ..TimebaseConfig::default() },
                hold_limbs_after_ns: hold,
                ..Default::default()
            };
            let mut b = WindowBuilder::new(cfg).unwrap();
            let mut events = Vec::new();
            for i in 0..60 {
                let mut o = obs(i, |t| (3.0 * t).sin());
                if (20..50).contains(&i) {
                    o.confidence[crate::layout::joint::RIGHT_WRIST] = 0.05;
                }
                events.extend(b.push(&o));
            }
            let resets = events.iter().filter(|e| matches!(e, WindowEvent::Reset { .. })).count();
            let windows: Vec<i64> = events.iter().filter_map(|e| if let WindowEvent::Window(w) = e { Some(w.newest_ns / 100_000_000) } else { None }).collect();
            (resets, windows, b.stats().held_joints)
        };
        // Without the hold the time base resets 1 s into the loss and the diver has no window
        // until 12 poses after the wrist is back.
        let (resets, windows, held) = run(None);
        assert_eq!((resets, held), (1, 0));
        assert!(!windows.iter().any(|&w| (31..61).contains(&w)), "{windows:?}");
        // Held from 0.5 s on, every pose from the 12th has its window.
        let (resets, windows, held) = run(Some(500_000_000));
        assert_eq!(resets, 0);
        assert_eq!(windows, (11..60).collect::<Vec<_>>());
        assert_eq!(held, 26, "poses 24..50: from 0.5 s after the last sighting at pose 19");
    }

    /// The builder keeps each step's row instead of recomputing every window from its poses:
    /// its windows are, to the bit, [`imu::window`] of each window's poses, in every layout and
    /// stride, and a pose without a body frame drops exactly the windows that hold it.
    #[test]
    fn windows_built_from_kept_rows_are_imu_window_of_their_poses_to_the_bit() {
        let moving = |i: i64| {
            let t = i as f64 * 0.1;
            let mut o = obs(i, |t| 0.3 * (2.0 * t).sin());
            for (j, p) in o.points.iter_mut().enumerate() {
                p[1] += 0.02 * (1.3 * t + j as f64).cos();
                p[2] += 0.1 * t;
            }
            o
        };
        // Pose 40's torso collapses onto a line: no body frame.
        let degenerate = 40;
        let stream: Vec<Observation<3>> = (0..90)
            .map(|i| {
                let mut o = moving(i);
                if i == degenerate {
                    for j in [0, 1, 6, 7] {
                        o.points[j] = [0.0, 0.1 * j as f64, 4.0];
                    }
                }
                o
            })
            .collect();
        let poses: Vec<Pose> = stream.iter().map(|o| o.points).collect();
        for layout in FeatureLayout::ALL {
            for stride in [1, 3] {
                let cfg = WindowConfig { layout, n: 12, stride, ..Default::default() };
                let need = cfg.poses_per_window();
                let mut b = WindowBuilder::new(cfg).unwrap();
                let mut seen = Vec::new();
                for o in &stream {
                    for ev in b.push(o) {
                        let WindowEvent::Window(w) = ev else { panic!("{layout:?}: unexpected {ev:?}") };
                        let newest = (w.newest_ns / 100_000_000) as usize;
                        let expected = imu::window(&poses[newest + 1 - need..=newest], cfg.dt_s(), layout).expect("a window without the degenerate pose");
                        assert_eq!(w.data, expected, "{layout:?} stride {stride}, window ending at pose {newest}");
                        seen.push(newest);
                    }
                }
                // Every due window but those that imu::window refuses (those holding pose 40).
                let due: Vec<usize> = (need - 1..90).filter(|k| (k + 1 - need).is_multiple_of(stride)).collect();
                let expected: Vec<usize> = due.iter().copied().filter(|&k| imu::window(&poses[k + 1 - need..=k], cfg.dt_s(), layout).is_ok()).collect();
                assert_eq!(seen, expected, "{layout:?} stride {stride}");
                assert_eq!(b.stats().degenerate as usize, due.len() - expected.len(), "{layout:?} stride {stride}");
                if layout != FeatureLayout::Trans {
                    assert!(expected.len() < due.len(), "{layout:?}: the degenerate pose dropped no window");
                }
            }
        }
    }

    #[test]
    fn a_long_gap_starts_the_buffer_over() {
        let cfg = WindowConfig { n: 5, ..Default::default() };
        let mut b = WindowBuilder::new(cfg).unwrap();
        let mut events = Vec::new();
        for i in (0..10).chain(15..22) {
            events.extend(b.push(&obs(i, |t| t)));
        }
        let resets = events.iter().filter(|e| matches!(e, WindowEvent::Reset { .. })).count();
        assert_eq!(resets, 1);
        // 0..10: windows ending with pose 6..9 (4); 15..22: 6 poses needed -> poses 21 (1).
        let windows = events.iter().filter(|e| matches!(e, WindowEvent::Window(_))).count();
        assert_eq!(windows, 4 + 1);
    }

    #[test]
    fn bad_window_settings_are_refused() {
        assert_eq!(WindowBuilder::new(WindowConfig { n: 0, ..Default::default() }).err(), Some(WindowConfigError::N(0)));
        assert_eq!(WindowBuilder::new(WindowConfig { stride: 0, ..Default::default() }).err(), Some(WindowConfigError::Stride(0)));
        // Reported: `[imu] n = 1000000000` allocated 296 GB, `n = i64::MAX` overflowed N + 2.
        for n in [MAX_WINDOW_N + 1, 1_000_000_000, i64::MAX as usize, usize::MAX] {
            assert_eq!(WindowBuilder::new(WindowConfig { n, ..Default::default() }).err(), Some(WindowConfigError::TooLong(n)));
        }
        assert!(WindowBuilder::new(WindowConfig { n: MAX_WINDOW_N, ..Default::default() }).is_ok());
        let bad = StreamClockConfig { resync_after: 0, ..WINDOW_CLOCK };
        assert!(matches!(WindowBuilder::with_stream_clock(WindowConfig::default(), bad), Err(WindowConfigError::Clock(_))));
    }

    /// Every event for `stamps` (0.1 s steps), with the given clock.
    fn run(clock: StreamClockConfig, cfg: WindowConfig, stamps: &[i64]) -> (Vec<WindowEvent>, crate::timebase::TimebaseStats) {
        let mut b = WindowBuilder::with_stream_clock(cfg, clock).unwrap();
        let events = stamps.iter().flat_map(|&i| b.push(&obs(i, |t| (3.0 * t).sin()))).collect();
        (events, b.timebase_stats())
    }

    #[test]
    fn in_order_streams_with_ordinary_gaps_give_what_they_gave_before_the_guard() {
        // Gaps of 0.2 s (interpolated), 1 s (reset), 15 s and 30 s (longer than the clock's
        // bound: held, then released together), a short return between two long gaps, and a
        // duplicate (out of order for the time base, as before).
        let mut stamps: Vec<i64> = (0..80).collect();
        stamps.extend([82, 83, 83]);
        stamps.extend(93..160);
        stamps.extend(310..313);
        stamps.extend(420..500);
        stamps.extend(800..880);
        for cfg in [WindowConfig { n: 5, ..Default::default() }, WindowConfig { n: 1, stride: 2, ..Default::default() }, WindowConfig::default()] {
            let before = run(StreamClockConfig::unguarded(), cfg, &stamps);
            let after = run(WINDOW_CLOCK, cfg, &stamps);
            assert_eq!(after, before, "n = {}", cfg.n);
            assert!(before.0.iter().any(|e| matches!(e, WindowEvent::Window(_))));
        }
    }

    #[test]
    fn one_far_future_pose_no_longer_drops_every_later_pose() {
        let cfg = WindowConfig { n: 5, ..Default::default() };
        let clean: Vec<i64> = (0..40).collect();
        let mut poisoned = clean.clone();
        poisoned.insert(20, 36_000 + 20); // one hour ahead
        poisoned.insert(30, -36_000); // one hour behind
        let (want, _) = run(WINDOW_CLOCK, cfg, &clean);
        let mut b = WindowBuilder::new(cfg).unwrap();
        let got: Vec<WindowEvent> = poisoned.iter().flat_map(|&i| b.push(&obs(i, |t| (3.0 * t).sin()))).collect();
        assert_eq!(got, want);
        assert_eq!((b.clock_stats().far_future, b.clock_stats().far_past), (1, 1));
        // Without the guard, as reported: nothing after the far-future pose.
        let (unguarded, stats) = run(StreamClockConfig::unguarded(), cfg, &poisoned);
        assert!(unguarded.len() < want.len() / 2);
        assert_eq!(stats.out_of_order, 21);
    }
}
