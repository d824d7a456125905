//! Random streams and the small stochastic processes the simulator is built from.
//!
//! Every independent source of randomness (each diver's plan, motion and detector noise, the
//! robot, the frame clock) has its own ChaCha8 stream derived from the one seed, so adding a
//! diver or changing one noise knob does not reshuffle the others.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The random stream `stream` of seed `seed`.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Stream ids. Divers use `DIVER_BASE + 16 * track + purpose` so that diver k's streams do not
/// depend on how many divers there are.
pub(crate) mod streams {
    /// Frame clock: timestamp jitter and dropped frames.
    pub const CLOCK: u64 = 1;
    /// The robot (camera rig) motion.
    pub const RIG: u64 = 2;
    /// First diver stream.
    pub const DIVER_BASE: u64 = 1024;
    /// Per-diver purposes.
    pub const PROFILE: u64 = 0;
    /// Episode / segment plan.
    pub const PLAN: u64 = 1;
    /// Motion processes (heading, trims, tremor, ...).
    pub const MOTION: u64 = 2;
    /// Detector and lifter noise.
    pub const NOISE: u64 = 3;

    /// Stream id of `purpose` for diver `track`.
    pub fn diver(track: u32, purpose: u64) -> u64 {
        DIVER_BASE + 16 * u64::from(track) + purpose
    }
}

/// A standard normal draw.
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// A uniform draw from `[lo, hi)`; `lo` when the range is empty (validated configs only make
/// that happen for deliberately degenerate ranges such as `(0.5, 0.5)`).
pub(crate) fn uniform(rng: &mut ChaCha8Rng, range: (f64, f64)) -> f64 {
    let (lo, hi) = range;
    // Always consume one draw so that the stream position does not depend on the range.
    let u: f64 = rng.random();
    if hi > lo { lo + (hi - lo) * u } else { lo }
}

/// Uniform in `[0, 1)`.
pub(crate) fn unit(rng: &mut ChaCha8Rng) -> f64 {
    rng.random()
}

/// Picks an index with probability proportional to `weights` (all non-negative, sum > 0).
pub(crate) fn weighted_index(rng: &mut ChaCha8Rng, weights: &[f64]) -> usize {
    let total: f64 = weights.iter().sum();
    let mut x = unit(rng) * total;
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.len().saturating_sub(1)
}

/// Ornstein-Uhlenbeck process (mean-reverting random walk), exactly discretised so that any
/// step length gives the same statistics: stationary standard deviation `sigma`, correlation
/// time `tau_s`.
#[derive(Debug, Clone)]
pub(crate) struct Ou {
    /// Current value.
    pub x: f64,
    mean: f64,
    sigma: f64,
    tau_s: f64,
}

impl Ou {
    /// A process started from a draw of its stationary distribution.
    pub fn stationary(rng: &mut ChaCha8Rng, mean: f64, sigma: f64, tau_s: f64) -> Self {
        Ou { x: mean + sigma * normal(rng), mean, sigma, tau_s }
    }

    /// A process started at `x0` (e.g. a drift that begins at rest).
    pub fn starting_at(x0: f64, mean: f64, sigma: f64, tau_s: f64) -> Self {
        Ou { x: x0, mean, sigma, tau_s }
    }

    /// Advances by `dt_s` and returns the new value.
    pub fn step(&mut self, rng: &mut ChaCha8Rng, dt_s: f64) -> f64 {
        let n = normal(rng);
        if self.tau_s <= 0.0 {
            self.x = self.mean + self.sigma * n;
            return self.x;
        }
        let a = (-dt_s / self.tau_s).exp();
        self.x = self.mean + (self.x - self.mean) * a + self.sigma * (1.0 - a * a).sqrt() * n;
        self.x
    }
}

/// An OU process followed by a one-pole low-pass: a smooth random wander (its derivative is
/// bounded), for motions that a body or a robot makes, as opposed to measurement noise.
#[derive(Debug, Clone)]
pub(crate) struct SmoothOu {
    ou: Ou,
    /// Current (smoothed) value.
    pub y: f64,
    smooth_tau_s: f64,
}

impl SmoothOu {
    /// Starts from a stationary draw of the inner process.
    pub fn stationary(rng: &mut ChaCha8Rng, sigma: f64, tau_s: f64, smooth_tau_s: f64) -> Self {
        let ou = Ou::stationary(rng, 0.0, sigma, tau_s);
        let y = ou.x;
        SmoothOu { ou, y, smooth_tau_s }
    }

    /// A process at rest at 0 (e.g. a drift that begins at the moment of a stop).
    pub fn at_rest(sigma: f64, tau_s: f64, smooth_tau_s: f64) -> Self {
        SmoothOu { ou: Ou::starting_at(0.0, 0.0, sigma, tau_s), y: 0.0, smooth_tau_s }
    }

    /// Advances by `dt_s` and returns the new value.
    pub fn step(&mut self, rng: &mut ChaCha8Rng, dt_s: f64) -> f64 {
        let x = self.ou.step(rng, dt_s);
        let a = if self.smooth_tau_s > 0.0 { (-dt_s / self.smooth_tau_s).exp() } else { 0.0 };
        self.y = x + (self.y - x) * a;
        self.y
    }
}

/// Cubic ease 0 -> 1 over `u` in [0, 1] (clamped): zero slope at both ends, so ramps start and
/// end without a kink (a kink would be an acceleration spike in the pseudo-IMU).
pub(crate) fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ou_has_requested_spread() {
        let mut rng = stream_rng(7, 0);
        let mut p = Ou::stationary(&mut rng, 1.0, 0.5, 2.0);
        let n = 40_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = p.step(&mut rng, 0.1);
            s += x;
            s2 += x * x;
        }
        let mean = s / f64::from(n);
        let sd = (s2 / f64::from(n) - mean * mean).sqrt();
        assert!((mean - 1.0).abs() < 0.1, "{mean}");
        assert!((sd - 0.5).abs() < 0.08, "{sd}");
    }

    #[test]
    fn streams_are_independent_of_each_other() {
        let a: u64 = stream_rng(1, 5).random();
        let b: u64 = stream_rng(1, 6).random();
        let c: u64 = stream_rng(1, 5).random();
        assert_ne!(a, b);
        assert_eq!(a, c);
    }
}
