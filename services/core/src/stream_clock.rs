//! A guard on one stream's capture times (issue 14, "time that cannot be poisoned").
//!
//! Every stage trusts the capture time of what it receives: the time base orders poses by it,
//! the monitor measures how long a diver was unseen with it. One stamp an hour ahead, from a
//! forged message or a glitching clock, used to become the stream's newest time, after which
//! every genuine pose was older and dropped as out of order: the diver's stop was never alerted.
//!
//! [`StreamClock`] judges each stamp against the stream's history instead of adopting it:
//!
//! - A stamp within [`StreamClockConfig::max_ahead_ns`] ahead of the stream's newest (or of the
//!   caller's own clock, [`StreamClock::note_now`], whichever is later) and within
//!   [`StreamClockConfig::max_behind_ns`] behind the stream's newest is on the timeline: it is
//!   released at once, unchanged. In-order streams with ordinary gaps never see anything else.
//! - A stamp further away is *held*, not adopted: it starts (or extends) a candidate timeline.
//!   The next stamp back on the old timeline abandons the candidate, and the held stamps are
//!   dropped and counted ([`ClockDrop`]): one far-future or far-past message changes nothing.
//! - [`StreamClockConfig::resync_after`] consecutive held stamps that agree with each other (each
//!   within the same bounds of the candidate's newest, or after it on the same side of the
//!   current timeline) are a genuine clock jump, forward or back: the stream resynchronises to the new timeline ([`ClockEvent::Resync`]) and the held
//!   stamps are released in arrival order, so nothing of a genuine jump is lost, only delayed by
//!   `resync_after - 1` messages.
//!
//! A diver who leaves view for longer than `max_ahead_ns` and comes back looks, to that diver's
//! own stream, like a forward jump: its first poses are held and released together on the
//! `resync_after`-th, with the same content as without the guard. A caller with a clock of its
//! own (the monitor's robot time, advanced by every frame) passes it to
//! [`StreamClock::note_now`] so that such a return is on the timeline at once.
//!
//! Arithmetic on stamps saturates: any `i64` is a valid input, none panics.

use thiserror::Error;

/// Default [`StreamClockConfig::max_ahead_ns`]: 10 s. Far above any frame interval, lifter
/// delay or pipeline latency (the monitor accepts a pose delay of at most 10 s), and equal to
/// the monitor's default lost-alert time, so a gap long enough to be questioned is one the
/// monitor has already alarmed on.
pub const MAX_AHEAD_NS: i64 = 10_000_000_000;

/// Default [`StreamClockConfig::max_behind_ns`]: 10 s. A stage's inputs legitimately lag its
/// newest by up to the lifter's delay (accepted up to 10 s): a prediction is about as old as
/// the window it judged, a centred lifter's pose 1.3 s older than the frame it came with.
pub const MAX_BEHIND_NS: i64 = 10_000_000_000;

/// Default [`StreamClockConfig::resync_after`]: 5 stamps (0.5 s at the paper's 10 Hz). More than
/// a burst of a few forged or corrupted messages, so they cannot move the clock; fewer than the
/// consistency check's delta (7), so a genuine jump costs less than the check needs to decide.
pub const RESYNC_AFTER: usize = 5;

/// Bounds of one stream's timeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamClockConfig {
    /// A stamp further than this ahead of the stream's newest (and of the caller's clock) is
    /// held, not adopted, ns.
    pub max_ahead_ns: i64,
    /// A stamp further than this behind the stream's newest is held, not adopted, ns.
    pub max_behind_ns: i64,
    /// Consecutive held stamps on one new timeline that resynchronise the stream to it.
    pub resync_after: usize,
}

impl Default for StreamClockConfig {
    fn default() -> Self {
        StreamClockConfig { max_ahead_ns: MAX_AHEAD_NS, max_behind_ns: MAX_BEHIND_NS, resync_after: RESYNC_AFTER }
    }
}

#[derive(Debug, Error, PartialEq, Eq)]
pub enum StreamClockConfigError {
    #[error("stream clock: max_ahead_ns and max_behind_ns must be positive, got {ahead_ns} and {behind_ns} ns")]
    Bounds { ahead_ns: i64, behind_ns: i64 },
    #[error("stream clock: resync_after must be at least 1, got {0}")]
    ResyncAfter(usize),
}

impl StreamClockConfig {
    /// Every stamp is on the timeline: the behaviour before the guard existed, for comparisons.
    pub fn unguarded() -> Self {
        StreamClockConfig { max_ahead_ns: i64::MAX, max_behind_ns: i64::MAX, resync_after: 1 }
    }

    pub fn validate(&self) -> Result<(), StreamClockConfigError> {
        if self.max_ahead_ns <= 0 || self.max_behind_ns <= 0 {
            return Err(StreamClockConfigError::Bounds { ahead_ns: self.max_ahead_ns, behind_ns: self.max_behind_ns });
        }
        if self.resync_after == 0 {
            return Err(StreamClockConfigError::ResyncAfter(self.resync_after));
        }
        Ok(())
    }
}

/// Why a stamp was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockDrop {
    /// `ahead_ns` after the stream's newest (or the caller's clock) when it arrived.
    FarFuture { t_ns: i64, ahead_ns: i64 },
    /// `behind_ns` before the stream's newest when it arrived.
    FarPast { t_ns: i64, behind_ns: i64 },
}

impl std::fmt::Display for ClockDrop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClockDrop::FarFuture { t_ns, ahead_ns } => {
                write!(f, "capture time {t_ns} ns is {:.1} s ahead of the stream", *ahead_ns as f64 * 1e-9)
            }
            ClockDrop::FarPast { t_ns, behind_ns } => {
                write!(f, "capture time {t_ns} ns is {:.1} s behind the stream", *behind_ns as f64 * 1e-9)
            }
        }
    }
}

/// What [`StreamClock::push`] decided, in the order the caller must act on it.
#[derive(Debug, Clone, PartialEq)]
pub enum ClockEvent<T> {
    /// Use this item, stamped `t_ns`: it is on the stream's timeline.
    Use { t_ns: i64, item: T },
    /// A held stamp was abandoned: the stream went on on its old timeline.
    Dropped(ClockDrop),
    /// The stream's clock jumped from `from_ns` (its newest before) to a timeline starting at
    /// `to_ns`; the items of the new timeline follow as [`ClockEvent::Use`].
    Resync { from_ns: i64, to_ns: i64 },
}

/// Counted decisions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamClockStats {
    /// Stamps released as on the timeline (including those released by a resynchronisation).
    pub accepted: u64,
    /// Far-future stamps dropped.
    pub far_future: u64,
    /// Far-past stamps dropped.
    pub far_past: u64,
    /// Resynchronisations to a new timeline.
    pub resyncs: u64,
}

impl StreamClockStats {
    /// Stamps dropped for either reason.
    pub fn dropped(&self) -> u64 {
        self.far_future.saturating_add(self.far_past)
    }
}

impl std::ops::Add for StreamClockStats {
    type Output = StreamClockStats;
    fn add(self, o: StreamClockStats) -> StreamClockStats {
        StreamClockStats {
            accepted: self.accepted.saturating_add(o.accepted),
            far_future: self.far_future.saturating_add(o.far_future),
            far_past: self.far_past.saturating_add(o.far_past),
            resyncs: self.resyncs.saturating_add(o.resyncs),
        }
    }
}

/// The guard for one stream; `T` is what travels with a stamp while it is held.
#[derive(Debug, Clone)]
pub struct StreamClock<T> {
    cfg: StreamClockConfig,
    /// Newest stamp released, on the current timeline.
    newest_ns: Option<i64>,
    /// The caller's own clock, if it has one.
    now_ns: Option<i64>,
    /// The candidate timeline: held stamps in arrival order, each with why it was held.
    held: Vec<(i64, ClockDrop, T)>,
    held_newest_ns: i64,
    stats: StreamClockStats,
}

impl<T> Default for StreamClock<T> {
    /// A guard with the default bounds ([`MAX_AHEAD_NS`], [`MAX_BEHIND_NS`], [`RESYNC_AFTER`]).
    fn default() -> Self {
        Self::unchecked(StreamClockConfig::default())
    }
}

impl<T> StreamClock<T> {
    /// A guard with `cfg`; see [`StreamClockConfig::validate`].
    pub fn new(cfg: StreamClockConfig) -> Result<Self, StreamClockConfigError> {
        cfg.validate()?;
        Ok(Self::unchecked(cfg))
    }

    fn unchecked(cfg: StreamClockConfig) -> Self {
        StreamClock { cfg, newest_ns: None, now_ns: None, held: Vec::new(), held_newest_ns: 0, stats: StreamClockStats::default() }
    }

    pub fn config(&self) -> &StreamClockConfig {
        &self.cfg
    }
    pub fn stats(&self) -> StreamClockStats {
        self.stats
    }
    /// The newest stamp released on the current timeline: the stream's clock.
    pub fn newest_ns(&self) -> Option<i64> {
        self.newest_ns
    }
    /// Stamps held while a candidate timeline waits for confirmation.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// The caller's own clock reads `now_ns` (for the monitor, the robot's time): a stamp up to
    /// `max_ahead_ns` after it is on the timeline even if the stream itself was silent longer.
    pub fn note_now(&mut self, now_ns: i64) {
        self.now_ns = Some(now_ns);
    }

    /// Judges one stamp; see the module documentation.
    pub fn push(&mut self, t_ns: i64, item: T) -> Vec<ClockEvent<T>> {
        let mut out = Vec::new();
        let Some(reason) = self.off_timeline(t_ns) else {
            out.extend(self.abandon().into_iter().map(ClockEvent::Dropped));
            self.release(t_ns, item, &mut out);
            return out;
        };
        if !self.held.is_empty() && !self.agrees(t_ns, &reason) {
            out.extend(self.abandon().into_iter().map(ClockEvent::Dropped));
        }
        self.held_newest_ns = if self.held.is_empty() { t_ns } else { self.held_newest_ns.max(t_ns) };
        self.held.push((t_ns, reason, item));
        if self.held.len() >= self.cfg.resync_after {
            let to_ns = self.held[0].0;
            let from_ns = self.newest_ns.or(self.now_ns).unwrap_or(to_ns);
            self.stats.resyncs += 1;
            self.newest_ns = None;
            self.now_ns = None;
            out.push(ClockEvent::Resync { from_ns, to_ns });
            for (t, _, item) in std::mem::take(&mut self.held) {
                self.release(t, item, &mut out);
            }
        }
        out
    }

    fn release(&mut self, t_ns: i64, item: T, out: &mut Vec<ClockEvent<T>>) {
        self.newest_ns = Some(self.newest_ns.map_or(t_ns, |n| n.max(t_ns)));
        self.stats.accepted += 1;
        out.push(ClockEvent::Use { t_ns, item });
    }

    fn abandon(&mut self) -> Vec<ClockDrop> {
        let dropped: Vec<ClockDrop> = self.held.drain(..).map(|h| h.1).collect();
        for d in &dropped {
            match d {
                ClockDrop::FarFuture { .. } => self.stats.far_future += 1,
                ClockDrop::FarPast { .. } => self.stats.far_past += 1,
            }
        }
        dropped
    }

    /// Whether a stamp held for `reason` continues the candidate timeline: within the bounds of
    /// its newest, or after it on the same side of the current timeline (the new timeline had
    /// a gap of its own: a diver back for a few frames, then away again).
    fn agrees(&self, t_ns: i64, reason: &ClockDrop) -> bool {
        let same_side = matches!(
            (reason, &self.held[0].1),
            (ClockDrop::FarFuture { .. }, ClockDrop::FarFuture { .. }) | (ClockDrop::FarPast { .. }, ClockDrop::FarPast { .. })
        );
        self.within(self.held_newest_ns, t_ns) || (same_side && t_ns > self.held_newest_ns)
    }

    /// `t_ns` within the bounds of a timeline whose newest is `newest_ns`.
    fn within(&self, newest_ns: i64, t_ns: i64) -> bool {
        t_ns.saturating_sub(newest_ns) <= self.cfg.max_ahead_ns && newest_ns.saturating_sub(t_ns) <= self.cfg.max_behind_ns
    }

    /// Why `t_ns` is off the current timeline, if it is.
    fn off_timeline(&self, t_ns: i64) -> Option<ClockDrop> {
        let ahead_of = match (self.newest_ns, self.now_ns) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        if let Some(r) = ahead_of {
            let ahead_ns = t_ns.saturating_sub(r);
            if ahead_ns > self.cfg.max_ahead_ns {
                return Some(ClockDrop::FarFuture { t_ns, ahead_ns });
            }
        }
        if let Some(n) = self.newest_ns {
            let behind_ns = n.saturating_sub(t_ns);
            if behind_ns > self.cfg.max_behind_ns {
                return Some(ClockDrop::FarPast { t_ns, behind_ns });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const S: i64 = 1_000_000_000;
    const H: i64 = 3600 * S;

    fn clock() -> StreamClock<()> {
        StreamClock::new(StreamClockConfig::default()).unwrap()
    }

    /// The stamps released, in order, for a sequence of pushes.
    fn released(c: &mut StreamClock<()>, stamps: &[i64]) -> Vec<i64> {
        stamps.iter().flat_map(|&t| c.push(t, ())).filter_map(|e| if let ClockEvent::Use { t_ns, .. } = e { Some(t_ns) } else { None }).collect()
    }

    fn frames(from: i64, count: i64) -> Vec<i64> {
        (0..count).map(|k| from + k * S / 10).collect()
    }

    #[test]
    fn in_order_stamps_with_ordinary_gaps_are_released_at_once_unchanged() {
        let mut c = clock();
        let mut stamps = frames(0, 20);
        stamps.extend(frames(5 * S, 10)); // a 3 s gap
        stamps.extend(frames(14 * S, 10)); // 8 s
        for &t in &stamps {
            assert_eq!(c.push(t, ()), vec![ClockEvent::Use { t_ns: t, item: () }]);
        }
        assert_eq!(c.stats(), StreamClockStats { accepted: 40, ..Default::default() });
    }

    #[test]
    fn one_far_future_and_one_far_past_stamp_are_dropped_and_counted() {
        let mut c = clock();
        let mut stamps = frames(0, 10);
        stamps.push(S + H);
        stamps.extend(frames(S, 5));
        stamps.push(-H);
        stamps.extend(frames(2 * S, 5));
        let mut events = Vec::new();
        for &t in &stamps {
            events.extend(c.push(t, ()));
        }
        let dropped: Vec<_> = events.iter().filter_map(|e| if let ClockEvent::Dropped(d) = e { Some(*d) } else { None }).collect();
        assert_eq!(dropped, vec![ClockDrop::FarFuture { t_ns: S + H, ahead_ns: H + S / 10 }, ClockDrop::FarPast { t_ns: -H, behind_ns: H + S + 4 * S / 10 }]);
        assert_eq!(c.stats(), StreamClockStats { accepted: 20, far_future: 1, far_past: 1, resyncs: 0 });
        assert_eq!(c.newest_ns(), Some(2 * S + 4 * S / 10));
        assert!(dropped[0].to_string().contains("3600.1 s ahead"), "{}", dropped[0]);
    }

    #[test]
    fn a_genuine_forward_jump_resynchronises_after_five_stamps_and_loses_none() {
        let mut c = clock();
        released(&mut c, &frames(0, 10));
        let jumped = frames(H, 10);
        let mut events = Vec::new();
        for (k, &t) in jumped.iter().enumerate() {
            let ev = c.push(t, ());
            if k < RESYNC_AFTER - 1 {
                assert!(ev.is_empty(), "held: {ev:?}");
            }
            events.extend(ev);
        }
        assert_eq!(events[0], ClockEvent::Resync { from_ns: 9 * S / 10, to_ns: H });
        let uses: Vec<i64> = events.iter().filter_map(|e| if let ClockEvent::Use { t_ns, .. } = e { Some(*t_ns) } else { None }).collect();
        assert_eq!(uses, jumped);
        assert_eq!(c.stats().resyncs, 1);
        assert_eq!(c.stats().dropped(), 0);
    }

    #[test]
    fn a_genuine_backward_jump_resynchronises_too() {
        let mut c = clock();
        released(&mut c, &frames(H, 10));
        assert_eq!(released(&mut c, &frames(0, 10)), frames(0, 10));
        assert_eq!(c.newest_ns(), Some(9 * S / 10));
        assert_eq!(c.stats().resyncs, 1);
    }

    #[test]
    fn held_stamps_that_disagree_with_each_other_never_resynchronise() {
        let mut c = clock();
        released(&mut c, &frames(0, 10));
        // Forged stamps an hour apart each, going back, or alternating ahead and behind.
        let mut forged: Vec<i64> = (1..=10).rev().map(|k| k * H).collect();
        forged.extend((1..=10).map(|k| if k % 2 == 0 { k * H } else { -k * H }));
        assert!(released(&mut c, &forged).is_empty());
        assert_eq!(c.stats().resyncs, 0);
        assert_eq!(c.held(), 1);
        assert_eq!(released(&mut c, &[S]), vec![S]);
        assert_eq!((c.stats().far_future, c.stats().far_past), (15, 5));
        // Ahead and moving on, with gaps of its own: one new timeline (a diver back for a
        // moment, away again, back): followed after five.
        let back = [H, H + S / 10, H + 20 * S, H + 40 * S, H + 40 * S + S / 10];
        assert_eq!(released(&mut c, &back), back.to_vec());
    }

    #[test]
    fn the_callers_clock_puts_a_long_silent_streams_return_on_the_timeline() {
        let mut c = clock();
        released(&mut c, &frames(0, 10));
        c.note_now(30 * S);
        assert_eq!(released(&mut c, &[31 * S]), vec![31 * S]);
        // Behind the caller's clock is judged against the stream only (predictions lag it).
        let mut c = clock();
        released(&mut c, &frames(0, 10));
        c.note_now(100 * S);
        assert_eq!(released(&mut c, &[S]), vec![S]);
    }

    #[test]
    fn extreme_stamps_are_held_not_panics() {
        let mut c = clock();
        assert_eq!(released(&mut c, &[0, i64::MIN, i64::MAX, 1]), vec![0, 1]);
        assert_eq!(c.stats().dropped(), 2);
        // A first stamp at the end of time is healed by the genuine stream resynchronising.
        let mut c = clock();
        assert_eq!(released(&mut c, &[i64::MAX]), vec![i64::MAX]);
        assert_eq!(released(&mut c, &frames(0, 5)), frames(0, 5));
        assert_eq!(c.newest_ns(), Some(4 * S / 10));
    }

    #[test]
    fn bad_bounds_are_refused() {
        let bad = StreamClockConfig { max_ahead_ns: 0, ..Default::default() };
        assert!(StreamClock::<()>::new(bad).is_err());
        let bad = StreamClockConfig { resync_after: 0, ..Default::default() };
        assert_eq!(StreamClock::<()>::new(bad).err(), Some(StreamClockConfigError::ResyncAfter(0)));
        assert!(StreamClock::<()>::new(StreamClockConfig::unguarded()).is_ok());
    }

    proptest! {
        #[test]
        fn arbitrary_stamps_never_panic_and_hold_at_most_resync_after(stamps in prop::collection::vec(any::<i64>(), 0..200), now in any::<i64>()) {
            let mut c = clock();
            c.note_now(now);
            let mut used = 0u64;
            let mut dropped = 0u64;
            for &t in &stamps {
                for e in c.push(t, ()) {
                    match e {
                        ClockEvent::Use { .. } => used += 1,
                        ClockEvent::Dropped(_) => dropped += 1,
                        ClockEvent::Resync { .. } => {}
                    }
                }
                prop_assert!(c.held() < RESYNC_AFTER);
            }
            prop_assert_eq!(used + dropped + c.held() as u64, stamps.len() as u64);
            prop_assert_eq!(c.stats().accepted, used);
            prop_assert_eq!(c.stats().dropped(), dropped);
        }

        #[test]
        fn one_outlier_in_a_monotone_stream_changes_nothing_else(
            steps in prop::collection::vec(1i64..2 * S, 2..60),
            at in any::<prop::sample::Index>(),
            outlier in any::<i64>(),
        ) {
            let mut stamps = Vec::new();
            let mut t = 1_700_000_000 * S;
            for s in steps {
                t += s;
                stamps.push(t);
            }
            let mut clean = clock();
            let expect = released(&mut clean, &stamps);
            prop_assert_eq!(&expect, &stamps);
            let mut poisoned = stamps.clone();
            let i = at.index(poisoned.len() - 1) + 1;
            poisoned.insert(i, outlier);
            let mut c = clock();
            let got: Vec<i64> = released(&mut c, &poisoned);
            prop_assert!(got == poisoned || got == stamps, "{got:?}");
        }
    }
}
