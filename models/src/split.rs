//! Train / validation / test split by diver (and so by recording), never by window: windows
//! overlap by 48 of 50 steps, and the reference's random window split leaked (validation about
//! 100 %, test 62-83 %).

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, BTreeSet};

/// Which part of the split a window is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Part {
    Train,
    Validation,
    Test,
}

/// Assigns whole divers to parts, in proportions `validation` and `test` of the divers
/// (at least one diver each when asked for and there are three or more), shuffled with `seed`. A diver seen
/// in several recordings goes to one part with all of them.
pub fn by_diver(divers: &[&str], validation: f64, test: f64, seed: u64) -> BTreeMap<String, Part> {
    let mut unique: Vec<&str> = divers.iter().copied().collect::<BTreeSet<_>>().into_iter().collect();
    unique.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n = unique.len();
    let count = |f: f64| if n >= 3 && f > 0.0 { ((n as f64 * f).round() as usize).max(1) } else { 0 };
    let (n_test, n_val) = (count(test), count(validation));
    unique
        .into_iter()
        .enumerate()
        .map(|(i, d)| {
            let part = if i < n_test {
                Part::Test
            } else if i < n_test + n_val {
                Part::Validation
            } else {
                Part::Train
            };
            (d.to_string(), part)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_window_of_a_diver_lands_in_one_part() {
        let divers: Vec<String> = (0..40).flat_map(|d| std::iter::repeat_n(format!("d{d}"), 25)).collect();
        let refs: Vec<&str> = divers.iter().map(String::as_str).collect();
        let split = by_diver(&refs, 0.15, 0.15, 3);
        assert_eq!(split.len(), 40);
        let count = |p| split.values().filter(|&&x| x == p).count();
        assert_eq!((count(Part::Test), count(Part::Validation), count(Part::Train)), (6, 6, 28));
        assert_eq!(split, by_diver(&refs, 0.15, 0.15, 3), "seeded");
        assert_ne!(split, by_diver(&refs, 0.15, 0.15, 4));
    }
}
