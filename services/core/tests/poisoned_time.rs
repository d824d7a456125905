//! Issue 14, item 2: no single capture time, and no genuine clock jump, blinds a diver.
//!
//! A diver swims for 30 s, then stops, filmed at 10 Hz; poses go through the window builder, a
//! stand-in classifier (the left wrist's acceleration) and the diver monitor, fed as the chain
//! feeds them: every frame ticks the robot's clock, every pose is a sighting, every window a
//! prediction. The robot's clock is a `StreamClock` over the frames' stamps, as the monitor
//! stage's should be. Poisoned streams must alert the stop exactly when the clean one does.
#![allow(clippy::unwrap_used)] // tests

use diverwatch_core::layout::JOINTS;
use diverwatch_core::monitor::{AlertKind, DiverMonitor, MonitorConfig, MonitorEvent};
use diverwatch_core::stream_clock::{ClockEvent, StreamClock};
use diverwatch_core::timebase::{Observation, ResetReason};
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use proptest::prelude::*;

const S: i64 = 1_000_000_000;
const H: i64 = 3600 * S;
const DT: i64 = S / 10;
/// A realistic epoch time, so that stamps an hour or an i64 away are what a robot would see.
const T0: i64 = 1_766_000_000 * S;
const STOP_AT: i64 = T0 + 30 * S;

/// The diver at true time `t_ns` (a robot clock that jumped stamps it otherwise): a fixed torso,
/// the left wrist swinging +-0.3 m at 0.5 Hz until the stop.
fn pose(t_ns: i64) -> Observation<3> {
    let torso = [[0.2, -0.5, 4.0], [-0.2, -0.5, 4.0], [0.12, 0.0, 4.0], [-0.12, 0.0, 4.0]];
    let mut points = [[0.0; 3]; JOINTS];
    for (j, p) in points.iter_mut().enumerate() {
        *p = [0.01 * j as f64, 0.05 * j as f64, 4.0];
    }
    points[0] = torso[0];
    points[1] = torso[1];
    points[6] = torso[2];
    points[7] = torso[3];
    if t_ns < STOP_AT {
        let s = (i128::from(t_ns) - i128::from(T0)) as f64 * 1e-9;
        points[4][0] += 0.3 * (std::f64::consts::PI * s).sin();
    }
    Observation { t_ns, points, confidence: [1.0; JOINTS] }
}

/// Stand-in classifier: swimming while the wrist's mean |x''| is over 0.5 m/s^2 (a swing of
/// 0.3 m at 0.5 Hz peaks at 3 m/s^2).
fn label(w: &[f32]) -> u8 {
    let rows = w.len() / 33;
    let mean = w.chunks(33).map(|r| r[12].abs() as f64).sum::<f64>() / rows as f64;
    u8::from(mean > 0.5)
}

/// One message into the chain: a frame stamped `frame_ns` with the diver's pose stamped `pose_ns`.
struct Chain {
    robot: StreamClock<()>,
    builder: WindowBuilder,
    monitor: DiverMonitor,
    windows: Vec<i64>,
    events: Vec<MonitorEvent>,
    resets: Vec<ResetReason>,
}

impl Chain {
    fn new() -> Self {
        Chain {
            robot: StreamClock::default(),
            builder: WindowBuilder::new(WindowConfig::default()).unwrap(),
            monitor: DiverMonitor::new(MonitorConfig::default()).unwrap(),
            windows: Vec::new(),
            events: Vec::new(),
            resets: Vec::new(),
        }
    }

    /// A frame at true time `true_ns`, it and its pose stamped `stamp_ns`.
    fn frame(&mut self, true_ns: i64, stamp_ns: i64) {
        let (frame_ns, pose_ns) = (stamp_ns, stamp_ns);
        // The monitor stage's robot clock: the newest frame stamp on the robot's timeline.
        self.robot.push(frame_ns, ());
        let now = self.robot.newest_ns().unwrap_or(frame_ns);
        self.events.extend(self.monitor.on_tick(now));
        self.events.extend(self.monitor.on_seen(pose_ns));
        for ev in self.builder.push(&Observation { t_ns: pose_ns, ..pose(true_ns) }) {
            match ev {
                WindowEvent::Window(w) => {
                    self.windows.push(w.newest_ns);
                    self.events.extend(self.monitor.on_prediction(w.newest_ns, label(&w.data)));
                }
                WindowEvent::Reset { reason, .. } => self.resets.push(reason),
            }
        }
    }

    /// When the stop alert was raised, if it was.
    fn stop_alert(&self) -> Option<i64> {
        self.events.iter().find_map(|e| match e {
            MonitorEvent::AlertRaised { kind: AlertKind::Stopped, at_ns, .. } => Some(*at_ns),
            _ => None,
        })
    }

    fn raised(&self) -> Vec<AlertKind> {
        self.events.iter().filter_map(|e| if let MonitorEvent::AlertRaised { kind, .. } = e { Some(*kind) } else { None }).collect()
    }
}

/// 60 s of the dive; `inject(k)` gives extra pose stamps sent after frame k.
fn dive(inject: impl Fn(i64) -> Vec<i64>) -> Chain {
    let mut c = Chain::new();
    for k in 0..600 {
        let t = T0 + k * DT;
        c.frame(t, t);
        for extra in inject(k) {
            // A forged or corrupted pose: the monitor sees it, and so does the window builder.
            c.events.extend(c.monitor.on_seen(extra));
            for ev in c.builder.push(&pose(extra)) {
                if let WindowEvent::Window(w) = ev {
                    c.windows.push(w.newest_ns);
                }
            }
        }
    }
    c
}

fn clean() -> Chain {
    dive(|_| Vec::new())
}

#[test]
fn the_clean_dive_alerts_the_stop_a_few_seconds_after_it() {
    let c = clean();
    let at = c.stop_alert().expect("stop alerted");
    assert!(at > STOP_AT && at < STOP_AT + 8 * S, "alert {:.1} s after the stop", (at - STOP_AT) as f64 * 1e-9);
    assert_eq!(c.raised(), vec![AlertKind::Stopped]);
    assert_eq!(c.builder.clock_stats().dropped(), 0);
}

#[test]
fn one_pose_an_hour_ahead_changes_nothing_and_is_counted() {
    let c = dive(|k| if k == 200 { vec![T0 + 200 * DT + H] } else { Vec::new() });
    let clean = clean();
    assert_eq!(c.stop_alert(), clean.stop_alert());
    assert_eq!(c.windows, clean.windows, "every window of the clean dive, none more");
    assert_eq!(c.raised(), vec![AlertKind::Stopped]);
    assert_eq!(c.builder.clock_stats().far_future, 1);
    assert_eq!(c.monitor.clock_stats().far_future, 1);
}

#[test]
fn one_pose_an_hour_behind_changes_nothing_and_is_counted() {
    let c = dive(|k| if k == 250 { vec![T0 - H] } else { Vec::new() });
    let clean = clean();
    assert_eq!(c.stop_alert(), clean.stop_alert());
    assert_eq!(c.windows, clean.windows);
    assert_eq!(c.builder.clock_stats().far_past, 1);
    assert_eq!(c.monitor.clock_stats().far_past, 1);
}

#[test]
fn stamps_at_the_ends_of_i64_time_are_dropped_not_panics() {
    // Reported: near i64::MIN killed the monitor, a following near i64::MAX the features stage.
    let c = dive(|k| match k {
        100 => vec![i64::MIN, i64::MIN + 1],
        101 => vec![i64::MAX, i64::MAX - 1],
        300 => vec![i64::MIN, i64::MAX, 0, -1, i64::MAX],
        _ => Vec::new(),
    });
    let clean = clean();
    assert_eq!(c.stop_alert(), clean.stop_alert());
    assert_eq!(c.windows, clean.windows);
    assert_eq!(c.builder.clock_stats().dropped(), 9);
}

#[test]
fn a_fresh_diver_first_seen_at_the_ends_of_time_does_not_panic_the_monitor() {
    for first in [i64::MIN, i64::MIN + 1, i64::MAX] {
        let mut m = DiverMonitor::new(MonitorConfig { vote_interval_ns: S / 2, ..Default::default() }).unwrap();
        m.on_seen(first);
        m.on_prediction(first, 1);
        for now in [0, T0, i64::MIN, i64::MAX, first.wrapping_neg()] {
            m.on_tick(now);
            m.on_seen(now);
            m.on_prediction(now.wrapping_add(1), 0);
        }
    }
}

#[test]
fn a_genuine_clock_jump_is_followed_after_the_resynchronisation() {
    for jump in [H, -H] {
        let mut c = Chain::new();
        let at = 200;
        for k in 0..600 {
            let t = T0 + k * DT;
            c.frame(t, t + if k >= at { jump } else { 0 });
        }
        let first_after = T0 + at * DT + jump;
        // The time base starts over on the new timeline: the first window needs N + 2 = 52 poses.
        let after: Vec<i64> = c.windows.iter().copied().filter(|&w| (w - first_after).unsigned_abs() < H as u64 / 2).collect();
        assert_eq!(after.first(), Some(&(first_after + 51 * DT)), "jump {jump}");
        assert_eq!(after.len(), 600 - at as usize - 51);
        match jump {
            H => assert!(matches!(c.resets.last(), Some(ResetReason::DiverGap { .. })), "{:?}", c.resets),
            _ => assert!(matches!(c.resets.last(), Some(ResetReason::ClockJump { .. })), "{:?}", c.resets),
        }
        assert_eq!(c.builder.clock_stats().resyncs, 1);
        assert_eq!(c.builder.clock_stats().dropped(), 0);
        // The stop, on the new timeline, is alerted as in the clean dive, shifted by the jump.
        let clean = clean();
        let Some(got) = c.stop_alert() else { panic!("jump {jump}: no stop alert; {:?}", c.events) };
        let want = clean.stop_alert().unwrap() + jump;
        assert!((got - want).abs() <= S, "stop alerted at {got}, clean {want}");
    }
}

#[test]
fn the_robot_clock_guard_follows_frames_and_ignores_one_forged_stamp() {
    // What the monitor stage's `newest_ns = newest_ns.max(t)` should become.
    let mut robot = StreamClock::<()>::default();
    for k in 0..10 {
        robot.push(T0 + k * DT, ());
    }
    let ev = robot.push(T0 + H, ());
    assert!(ev.is_empty());
    assert!(matches!(robot.push(T0 + 10 * DT, ())[..], [ClockEvent::Dropped(_), ClockEvent::Use { .. }]));
    assert_eq!(robot.newest_ns(), Some(T0 + 10 * DT));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_stamps_never_panic_the_window_builder_or_the_monitor(
        stamps in prop::collection::vec(prop_oneof![
            any::<i64>(),
            (0i64..2000).prop_map(|k| T0 + k * DT),
            Just(i64::MIN),
            Just(i64::MAX),
        ], 0..120),
        labels in prop::collection::vec(0u8..2, 120),
        interval in prop_oneof![Just(0i64), Just(S / 2), Just(i64::MAX)],
    ) {
        let cfg = WindowConfig { n: 3, ..Default::default() };
        let mut b = WindowBuilder::new(cfg).unwrap();
        let mut m = DiverMonitor::new(MonitorConfig { vote_interval_ns: interval, ..Default::default() }).unwrap();
        let mut last_window: Option<i64> = None;
        for (i, &t) in stamps.iter().enumerate() {
            m.on_tick(t);
            m.on_seen(t);
            for ev in b.push(&pose(t)) {
                if let WindowEvent::Window(w) = ev {
                    prop_assert!(w.start_ns <= w.end_ns && w.end_ns <= w.newest_ns);
                    last_window = Some(w.newest_ns);
                    m.on_prediction(w.newest_ns, labels[i]);
                }
            }
            m.on_prediction(t, labels[i]);
        }
        let _ = last_window;
        prop_assert!(b.clock_stats().accepted <= stamps.len() as u64);
    }
}
