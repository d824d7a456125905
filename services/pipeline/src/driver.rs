//! The one loop that feeds a chain: inputs in recorded order (a recording, a simulated dive,
//! camera frames), each paced, fed through the [`Chain`], and what it produced handed to a
//! sink. `replay`, `eval`, `analyse` and `bench-chain` differ only in their inputs and sinks.
//!
//! The driver keeps no clock: pacing says how long after the first input each one is due, and
//! the caller's `wait` sleeps (or does nothing, as fast as possible).

use crate::chain::{Chain, Input, StageTimes};
use crate::monitor::Decision;
use crate::stage::{Output, StageError};
use std::time::Duration;

/// When each input is due: as fast as possible, or at `speed` times the recorded rate counted
/// from the first input's capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacing {
    speed: Option<f64>,
    first_ns: Option<i64>,
}

impl Pacing {
    pub fn as_fast_as_possible() -> Self {
        Pacing { speed: None, first_ns: None }
    }

    /// `speed` times the recorded rate (1: as recorded); `None` as fast as possible. The
    /// caller checks that a speed is a positive number (its flag's message names the flag).
    pub fn new(speed: Option<f64>) -> Self {
        Pacing { speed, first_ns: None }
    }

    /// How long after the first input the one captured at `capture_ns` is due; `None`: now.
    pub fn due(&mut self, capture_ns: i64) -> Option<Duration> {
        let speed = self.speed?;
        let first = *self.first_ns.get_or_insert(capture_ns);
        Some(Duration::from_secs_f64(capture_ns.saturating_sub(first).max(0) as f64 * 1e-9 / speed))
    }
}

/// What one input came to.
pub struct Step<'a> {
    pub input: &'a Input,
    /// Every message the stages published for it, in order.
    pub outputs: &'a [Output],
    /// Every monitor decision it caused, in order.
    pub decisions: &'a [Decision],
    /// What each stage cost on it (zero unless the chain has a clock).
    pub spent: StageTimes,
}

pub struct Driver {
    chain: Chain,
    pacing: Pacing,
    outputs: Vec<Output>,
}

impl Driver {
    pub fn new(chain: Chain, pacing: Pacing) -> Self {
        Driver { chain, pacing, outputs: Vec::new() }
    }

    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    pub fn into_chain(self) -> Chain {
        self.chain
    }

    /// One input: `wait` is told how long after the first input it is due (when paced), then
    /// the chain takes it and `sink` gets the [`Step`]. An error of the chain (it cannot go on)
    /// or of the sink ends the run.
    pub fn feed<E: From<StageError>>(
        &mut self,
        input: &Input,
        wait: &mut dyn FnMut(Duration),
        sink: &mut dyn FnMut(Step<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        if let Some(due) = self.pacing.due(input.capture_ns()) {
            wait(due);
        }
        self.outputs.clear();
        self.chain.clear_decisions();
        self.chain.on_input(input, &mut self.outputs)?;
        let spent = self.chain.take_spent();
        sink(Step { input, outputs: &self.outputs, decisions: self.chain.decisions(), spent })?;
        self.chain.clear_decisions();
        Ok(())
    }

    /// Every input in order through [`Driver::feed`]; the first error ends the run.
    pub fn run<E: From<StageError>>(
        &mut self,
        inputs: impl IntoIterator<Item = Result<Input, E>>,
        wait: &mut dyn FnMut(Duration),
        sink: &mut dyn FnMut(Step<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        for input in inputs {
            self.feed(&input?, wait, sink)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::tests::{chain, pose};

    #[test]
    fn pacing_counts_from_the_first_input() {
        let mut fast = Pacing::as_fast_as_possible();
        assert_eq!(fast.due(5_000_000_000), None);
        let mut paced = Pacing::new(Some(2.0));
        assert_eq!(paced.due(10_000_000_000), Some(Duration::ZERO));
        // 1 s of dive later at twice the speed: half a second after the first input.
        assert_eq!(paced.due(11_000_000_000), Some(Duration::from_millis(500)));
        // An input older than the first is due at once, not before it.
        assert_eq!(paced.due(9_000_000_000), Some(Duration::ZERO));
    }

    #[test]
    fn the_driver_hands_over_what_the_chain_makes_of_each_input() {
        let (mut direct, mut expected) = (chain(), Vec::new());
        for k in 0..30 {
            direct.on_input(&pose(k), &mut expected).unwrap();
        }
        let mut driver = Driver::new(chain(), Pacing::as_fast_as_possible());
        let (mut got, mut decisions, mut waits) = (Vec::new(), 0, 0);
        driver
            .run((0..30).map(|k| Ok::<_, StageError>(pose(k))), &mut |_| waits += 1, &mut |step: Step<'_>| {
                got.extend_from_slice(step.outputs);
                decisions += step.decisions.len();
                Ok(())
            })
            .unwrap();
        assert_eq!(got, expected);
        assert_eq!(decisions, direct.decisions().len());
        // As fast as possible: nobody is asked to wait.
        assert_eq!(waits, 0);
        // The driver passed the decisions on and cleared them.
        assert!(driver.chain().decisions().is_empty());
    }
}
