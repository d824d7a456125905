//! The one loop every stage service runs (`diverwatch pose | lift | imu | classify |
//! monitor`): subscribe to the stage's feeds, decode, call the [`Stage`], publish what it
//! wrote, count what it refused, run its timers, until Ctrl-C / SIGTERM or its input ends
//! ([`run_stage`]); and the process around it: node, metrics, heartbeat once subscribed, clean
//! close ([`serve`]).
//!
//! What differs between the services is their [`Shell`]: the keys they read (or, for the pose
//! stage, the camera frames the process reads itself), the checks made before the stage sees
//! an input (the monitor's robot limit and signed acknowledgements), what they say about a
//! refusal, their timers. A stage that reads one key and says nothing is [`OneFeed`]. Zenoh
//! itself is behind `diverwatch_node`; this file never names it.

use crate::service_node::{NodeArgs, block_on, heartbeat, open, stop};
use anyhow::Result;
use diverwatch_node::{Node, NodeError, RawSample, Subscription, shutdown_signal};
use diverwatch_pipeline::{Output, Stage, StageError};
use diverwatch_proto::KeyExpr;
use serde::de::DeserializeOwned;
use std::future::Future;
use std::sync::atomic::Ordering;
use std::task::Poll;
use std::time::Duration;
use tokio::sync::mpsc;

/// What a feed's payloads become: `None` for a payload that does not decode.
type Decoder<E> = Box<dyn Fn(&[u8]) -> Option<E> + Send + Sync>;

/// One key expression a service subscribes to, and what its payloads become.
pub struct Feed<E> {
    key_expr: String,
    decode: Decoder<E>,
}

impl<E> Feed<E> {
    /// The feed index of the events a service makes itself ([`Shell::local`]).
    pub const LOCAL: usize = usize::MAX;
}

impl<E: 'static> Feed<E> {
    /// Payloads on `key_expr` (wildcards allowed) read as JSON `T`, then `wrap`ped into the
    /// shell's event (`LiftInput::Pose2d`; `|m| m` where `T` is the event).
    pub fn json<T: DeserializeOwned + 'static>(key_expr: impl Into<String>, wrap: fn(T) -> E) -> Feed<E> {
        Feed { key_expr: key_expr.into(), decode: Box::new(move |payload| serde_json::from_slice::<T>(payload).ok().map(wrap)) }
    }
}

/// Where an event goes.
pub enum Route<I> {
    /// To the stage, as this input.
    Stage(I),
    /// Nowhere more: the shell used it (the monitor's heartbeats).
    Done,
    /// Refused before the stage saw it: counted as dropped, and refused for this reason.
    Refuse(&'static str),
}

/// What one service adds around its stage.
pub trait Shell<S: Stage> {
    /// What the feeds decode to: the stage's input, or more (the monitor also reads heartbeats).
    type Event;

    /// The subscriptions, declared in this order before the heartbeat says the stage is ready.
    fn feeds(&self) -> Vec<Feed<Self::Event>>;

    /// Events the service makes itself instead of subscribing to them (the pose service's
    /// camera frames, read by a thread of its own), each with its key; taken once, when the
    /// loop starts. The loop ends when they end.
    fn local(&mut self) -> Option<mpsc::Receiver<(KeyExpr, Self::Event)>> {
        None
    }

    /// Whether the stage's work on an input is long CPU work (the pose network): the loop then
    /// lets the runtime move its other tasks (heartbeats, publishing) off this thread meanwhile.
    fn cpu_bound(&self) -> bool {
        false
    }

    /// A well-formed event arrived on `key`: where it goes.
    fn route(&mut self, stage: &S, key: &KeyExpr, event: Self::Event) -> Route<S::Input>;

    /// The stage took `input` and wrote `out` (not yet published): what the shell keeps of it
    /// (the pose service counts and draws). An error stops the service.
    fn handled(&mut self, stage: &S, input: &S::Input, out: &[Output]) -> Result<()> {
        let _ = (stage, input, out);
        Ok(())
    }

    /// Totals the stage's own logic keeps (the lift stage's swap guard), published as the
    /// `stage_events` counters of the metrics after every input the stage took. Default: none.
    fn counts(&self, stage: &S) -> Vec<(&'static str, u64)> {
        let _ = stage;
        Vec::new()
    }

    /// The stage refused an input with `e` (it is counted as dropped if it was the input's
    /// fault, [`StageError::is_input_fault`]): what the service says about it. Default:
    /// nothing. An error stops the service (an input no later one can be better than: a
    /// camera frame the calibration does not fit).
    fn refused(&mut self, stage: &S, key: &KeyExpr, e: &StageError) -> Result<()> {
        let _ = (stage, key, e);
        Ok(())
    }

    /// Periods of the service's timers, in wall time (the first tick of each is immediate).
    fn timers(&self) -> Vec<Duration> {
        Vec::new()
    }

    /// Timer `timer` (an index into [`Shell::timers`]) ticked: what the stage decides now.
    fn on_timer(&mut self, stage: &mut S, timer: usize, out: &mut Vec<Output>) {
        let _ = (stage, timer, out);
    }

    /// After each event or tick, before its outputs are published.
    fn after(&mut self, stage: &mut S) {
        let _ = stage;
    }

    /// The loop ended, for whatever reason: the service's last words.
    fn closing(&mut self, stage: &S) {
        let _ = stage;
    }
}

/// The shell of a stage that reads one key expression as its input and says nothing of what
/// it drops, or (`say_refusals`) says each refusal as `<stage>: dropped: <why>`.
pub struct OneFeed {
    pub key_expr: String,
    pub say_refusals: bool,
}

impl<S: Stage> Shell<S> for OneFeed
where
    S::Input: DeserializeOwned + 'static,
{
    type Event = S::Input;

    fn feeds(&self) -> Vec<Feed<S::Input>> {
        vec![Feed::json(self.key_expr.clone(), |m| m)]
    }

    fn route(&mut self, _: &S, _: &KeyExpr, input: S::Input) -> Route<S::Input> {
        Route::Stage(input)
    }

    fn refused(&mut self, stage: &S, _: &KeyExpr, e: &StageError) -> Result<()> {
        // Limit refusals are said (rate-limited) by the loop itself.
        if self.say_refusals && !matches!(e, StageError::Limit { .. }) {
            eprintln!("{}: dropped: {e}", stage.name());
        }
        Ok(())
    }
}

/// `diverwatch <stage>` as a process: the node (metrics, the first connect retried), the
/// stage's subscriptions, then its heartbeat (a heartbeat means ready), [`run_stage`]'s loop
/// until Ctrl-C / SIGTERM, and the session closed.
pub fn serve<S: Stage, H: Shell<S>>(args: &NodeArgs, stage: S, mut shell: H) -> Result<()> {
    let name = stage.name();
    block_on(async move {
        let (node, server) = open(args, name).await?;
        let feeds = Feeds::subscribe(&node, shell.feeds()).await;
        let hb = heartbeat(node.clone(), server);
        let r = match feeds {
            Ok(mut feeds) => {
                feeds.local = shell.local();
                run_subscribed(&node, stage, shell, feeds, shutdown_signal(name)).await
            }
            Err(e) => Err(e.into()),
        };
        stop(node, hb).await;
        r
    })
}

/// A stage's loop on `node` until `shutdown` or the session closes: subscribes to the shell's
/// feeds, then hands each well-formed event to the shell and the stage, each timer tick to the
/// shell, and publishes what they wrote. Malformed payloads and refused inputs are counted in
/// the node's `dropped` (and its metrics), and the loop goes on.
pub async fn run_stage<S: Stage, H: Shell<S>>(node: &Node, stage: S, mut shell: H, shutdown: impl Future<Output = Result<(), NodeError>>) -> Result<()> {
    let mut feeds = Feeds::subscribe(node, shell.feeds()).await?;
    feeds.local = shell.local();
    run_subscribed(node, stage, shell, feeds, shutdown).await
}

async fn run_subscribed<S: Stage, H: Shell<S>>(
    node: &Node,
    mut stage: S,
    mut shell: H,
    feeds: Feeds<H::Event>,
    shutdown: impl Future<Output = Result<(), NodeError>>,
) -> Result<()> {
    let r = run_loop(node, &mut stage, &mut shell, feeds, shutdown).await;
    shell.closing(&stage);
    r
}

async fn run_loop<S: Stage, H: Shell<S>>(
    node: &Node,
    stage: &mut S,
    shell: &mut H,
    mut feeds: Feeds<H::Event>,
    shutdown: impl Future<Output = Result<(), NodeError>>,
) -> Result<()> {
    let mut timers: Vec<tokio::time::Interval> = shell.timers().into_iter().map(tokio::time::interval).collect();
    // Long CPU work may leave its thread only on a runtime with others to take over.
    let may_block = shell.cpu_bound() && tokio::runtime::Handle::current().runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread;
    let mut out = Vec::new();
    tokio::pin!(shutdown);
    loop {
        out.clear();
        let mut local = false;
        tokio::select! {
            m = feeds.recv() => {
                let Some((feed, key, event)) = m else {
                    if feeds.local.is_some() {
                        // The service's own input is over: let the queued puts drain before the session closes.
                        tokio::time::sleep(Duration::from_millis(500)).await;
                    }
                    return Ok(());
                };
                local = feed == Feed::<H::Event>::LOCAL;
                match shell.route(stage, &key, event) {
                    Route::Stage(input) => {
                        let r = if may_block { tokio::task::block_in_place(|| stage.on_input(&key, &input, &mut out)) } else { stage.on_input(&key, &input, &mut out) };
                        match r {
                            Ok(()) => {
                                shell.handled(stage, &input, &out)?;
                                for (what, total) in shell.counts(stage) {
                                    node.metrics().stage_count(what, total);
                                }
                            }
                            Err(e) => {
                                // A clip the lifter failed on is not a dropped input: it stays buffered.
                                if e.is_input_fault() {
                                    feeds.drop_one(node, feed);
                                }
                                // The stage decides which limit refusals are due for the log.
                                if let StageError::Limit { log: Some(line), .. } = &e {
                                    eprintln!("{line}");
                                }
                                shell.refused(stage, &key, &e)?;
                            }
                        }
                    }
                    Route::Done => {}
                    Route::Refuse(reason) => feeds.refuse(node, feed, reason),
                }
            }
            timer = next_tick(&mut timers) => shell.on_timer(stage, timer, &mut out),
            r = &mut shutdown => return r.map_err(anyhow::Error::from),
        }
        shell.after(stage);
        publish_all(node, &out).await?;
        if local {
            // Not received, so not counted on arrival: the heartbeat's clock is what it produced.
            for o in &out {
                node.produced(o.capture_ns());
            }
        }
    }
}

/// Publishes what a stage decided, in its order.
pub async fn publish_all(node: &Node, outputs: &[Output]) -> Result<()> {
    for o in outputs {
        node.publish_raw(&o.key().to_string(), o.to_json_bytes()?).await?;
    }
    Ok(())
}

/// A service's subscriptions, each with its decoder, and the events it makes itself.
struct Feeds<E> {
    subs: Vec<Subscription>,
    decoders: Vec<Feed<E>>,
    local: Option<mpsc::Receiver<(KeyExpr, E)>>,
    /// The subscription polled first on the next receive ([`recv_any`]).
    first: usize,
}

impl<E> Feeds<E> {
    async fn subscribe(node: &Node, feeds: Vec<Feed<E>>) -> Result<Feeds<E>, NodeError> {
        let mut subs = Vec::with_capacity(feeds.len());
        for f in &feeds {
            subs.push(node.subscribe(&f.key_expr).await?);
        }
        Ok(Feeds { subs, decoders: feeds, local: None, first: 0 })
    }

    /// Counts a dropped event of feed `feed` ([`Feed::LOCAL`]: the service's own).
    fn drop_one(&self, node: &Node, feed: usize) {
        match self.subs.get(feed) {
            Some(sub) => sub.drop_one(),
            None => {
                node.counters().dropped.fetch_add(1, Ordering::Relaxed);
                node.metrics().dropped("local");
            }
        }
    }

    /// Counts an event of feed `feed` the shell refused, for `reason`.
    fn refuse(&self, node: &Node, feed: usize, reason: &'static str) {
        match self.subs.get(feed) {
            Some(sub) => sub.refuse(reason),
            None => {
                self.drop_one(node, feed);
                node.metrics().refused("local", reason);
            }
        }
    }

    /// The next well-formed event of any feed: its feed's index ([`Feed::LOCAL`] for the
    /// service's own), its key and the event. A key outside the scheme or a payload that does
    /// not decode is counted as dropped and skipped. `None` once the session is closed, or
    /// once the service's own events end.
    async fn recv(&mut self) -> Option<(usize, KeyExpr, E)> {
        loop {
            let (i, s) = match &mut self.local {
                Some(local) => {
                    let subs = recv_any(&self.subs, &mut self.first);
                    tokio::select! {
                        m = local.recv() => return m.map(|(k, e)| (Feed::<E>::LOCAL, k, e)),
                        s = subs => s?,
                    }
                }
                None => recv_any(&self.subs, &mut self.first).await?,
            };
            match (KeyExpr::parse(&s.key), (self.decoders[i].decode)(&s.payload)) {
                (Some(key), Some(event)) => return Some((i, key, event)),
                _ => self.subs[i].drop_one(),
            }
        }
    }
}

/// The next sample of any of `subs`, with its index; never, without subscriptions. `first` is
/// the subscription polled first, and turns round, so a busy feed cannot starve the others (as
/// `tokio::select!`'s random start did).
async fn recv_any(subs: &[Subscription], first: &mut usize) -> Option<(usize, RawSample)> {
    let n = subs.len();
    if n == 0 {
        return std::future::pending().await;
    }
    let start = *first;
    *first = (start + 1) % n;
    let mut pending: Vec<_> = (0..n).map(|k| (start + k) % n).map(|i| (i, Box::pin(subs[i].recv_raw()))).collect();
    std::future::poll_fn(|cx| {
        for (i, f) in &mut pending {
            if let Poll::Ready(s) = f.as_mut().poll(cx) {
                return Poll::Ready(s.map(|s| (*i, s)));
            }
        }
        Poll::Pending
    })
    .await
}

/// The index of the next timer to tick; never, without timers.
async fn next_tick(timers: &mut [tokio::time::Interval]) -> usize {
    std::future::poll_fn(|cx| {
        for (i, t) in timers.iter_mut().enumerate() {
            if t.poll_tick(cx).is_ready() {
                return Poll::Ready(i);
            }
        }
        Poll::Pending
    })
    .await
}
