//! Time Series Forest (Deng, Runger, Tuv and Vladimir 2013).
//!
//! Each tree draws random intervals, summarises each by mean, standard deviation and slope,
//! and grows an unpruned decision tree on these features with entropy gain; among splits of
//! equal gain it keeps the one with the largest margin (distance from the threshold to the
//! nearest training value), the paper's tie-break. The forest predicts the fraction of tree
//! votes per class.
//!
//! Multivariate data follows aeon 1.6's `TimeSeriesForestClassifier`: a tree draws
//! `floor(sqrt(n) * sqrt(channels))` intervals (with replacement, duplicates dropped), each on
//! one random channel, with aeon's start / length scheme and a minimum length of 3. Unlike
//! aeon, which uses scikit-learn's entropy tree and averages leaf probabilities, the trees
//! here use the paper's margin tie-break and vote.
//!
//! Windows are time-major (`t * channels + c`); the reference implementation fed the forest
//! (time, channel) transposed, which a test here guards against.

use crate::model_file::{read_model_file, write_model_file};
use crate::multiset::{MultiSet, check_class_weights, check_window};
use crate::{Classifier, ModelError, TrainOptions, WindowSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Architecture name, as in the model card.
pub const NAME: &str = "tsf";
/// File of the forest inside a model directory.
pub const FILE: &str = "tsf.json";
/// `format` field of [`FILE`].
pub const FORMAT: &str = "diverwatch-tsf";
/// Version of [`FILE`]; loading another version is refused.
pub const VERSION: u32 = 1;
/// Shortest interval, as in the paper and aeon.
pub const MIN_INTERVAL_LENGTH: usize = 3;

/// Features per interval: mean, standard deviation, slope.
const FEATURES_PER_INTERVAL: usize = 3;
/// Gains closer than this are equal, and the margin decides (entropy in nats).
const GAIN_TIE: f64 = 1e-12;

/// An interval `[start, end)` of one channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
struct Interval {
    channel: u32,
    start: u32,
    end: u32,
}

/// A tree node; `Split` sends `feature <= threshold` to `left`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Node {
    #[serde(rename = "s")]
    Split { f: u32, t: f64, l: u32, r: u32 },
    #[serde(rename = "c")]
    Leaf(u32),
}

/// One tree: its intervals and its nodes (root first). Feature `f` is statistic `f % 3`
/// (mean, std, slope) of interval `f / 3`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Tree {
    intervals: Vec<Interval>,
    nodes: Vec<Node>,
}

/// A trained time series forest.
#[derive(Debug, Clone, PartialEq)]
pub struct Tsf {
    n: usize,
    channels: usize,
    class_names: Vec<String>,
    seed: u64,
    trees: Vec<Tree>,
}

/// The file [`FILE`].
#[derive(Serialize, Deserialize)]
struct TsfFile {
    format: String,
    version: u32,
    n: usize,
    channels: usize,
    class_names: Vec<String>,
    seed: u64,
    min_interval_length: usize,
    trees: Vec<Tree>,
}

/// Trains a binary forest (not swimming / swimming) of `opts.trees` trees, seeded by
/// `opts.seed`, with `opts.class_weights` in the entropy. The validation set is not needed
/// (the forest has no early stopping); when given, only its shape is checked.
pub fn train(train: &WindowSet, validation: Option<&WindowSet>, opts: &TrainOptions) -> Result<Tsf, ModelError> {
    let (set, weights) = crate::multiset::binary_set(NAME, train, validation, opts)?;
    train_multiclass(&set, &weights, opts)
}

/// Trains a forest of any number of classes; `class_weights` has one weight per class.
/// Uses `opts.trees` and `opts.seed` only. Trees are grown on up to two threads; each tree
/// has its own random stream, so the forest does not depend on the thread count.
pub fn train_multiclass(set: &MultiSet, class_weights: &[f64], opts: &TrainOptions) -> Result<Tsf, ModelError> {
    set.validate(NAME)?;
    check_class_weights(NAME, class_weights, set.classes())?;
    if opts.trees == 0 {
        return Err(ModelError::Invalid { model: NAME.into(), what: "a forest needs at least one tree".into() });
    }
    if set.n < MIN_INTERVAL_LENGTH {
        return Err(ModelError::Invalid {
            model: NAME.into(),
            what: format!("windows of {} steps, shorter than the minimum interval {MIN_INTERVAL_LENGTH}", set.n),
        });
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 2).min(opts.trees);
    let mut trees: Vec<Option<Tree>> = vec![None; opts.trees];
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|worker| {
                scope.spawn(move || (worker..opts.trees).step_by(threads).map(|t| (t, grow_tree(set, class_weights, opts.seed, t as u64))).collect::<Vec<_>>())
            })
            .collect();
        for h in handles {
            // A worker only panics on a bug; re-raise it rather than hide a missing tree.
            let grown = h.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
            for (t, tree) in grown {
                trees[t] = Some(tree);
            }
        }
    });
    Ok(Tsf { n: set.n, channels: set.channels, class_names: set.class_names.clone(), seed: opts.seed, trees: trees.into_iter().flatten().collect() })
}

/// Reads `dir/tsf.json`, refusing other formats and versions and inconsistent trees.
pub fn load(dir: &Path) -> Result<Tsf, ModelError> {
    let path = dir.join(FILE);
    let value = read_model_file(NAME, &path, FORMAT, VERSION)?;
    let corrupt = |what: String| ModelError::Invalid { model: NAME.into(), what: format!("{}: corrupt model file: {what}", path.display()) };
    let file: TsfFile = serde_json::from_value(value).map_err(|e| corrupt(e.to_string()))?;
    let tsf = Tsf { n: file.n, channels: file.channels, class_names: file.class_names, seed: file.seed, trees: file.trees };
    tsf.check_consistent().map_err(corrupt)?;
    Ok(tsf)
}

impl Tsf {
    /// Number of trees.
    pub fn trees(&self) -> usize {
        self.trees.len()
    }

    /// Class names, in index order.
    pub fn class_names(&self) -> &[String] {
        &self.class_names
    }

    /// Time steps and channels of the windows it takes.
    pub fn shape(&self) -> (usize, usize) {
        (self.n, self.channels)
    }

    /// Fraction of tree votes per class for one window (`n x channels`, time-major).
    pub fn predict_votes(&self, window: &[f32]) -> Result<Vec<f64>, ModelError> {
        check_window(NAME, self.n, self.channels, window)?;
        let mut votes = vec![0usize; self.class_names.len()];
        for tree in &self.trees {
            votes[tree.predict(window, self.channels)] += 1;
        }
        let total = self.trees.len().max(1) as f64;
        Ok(votes.into_iter().map(|v| v as f64 / total).collect())
    }

    /// The class with most votes (the lowest index among equals).
    pub fn predict_class(&self, window: &[f32]) -> Result<usize, ModelError> {
        let votes = self.predict_votes(window)?;
        Ok(argmax(&votes))
    }

    /// Catches files whose trees point outside themselves, so that prediction cannot panic.
    fn check_consistent(&self) -> Result<(), String> {
        if self.n < MIN_INTERVAL_LENGTH || self.channels == 0 || self.class_names.len() < 2 || self.trees.is_empty() {
            return Err(format!("{} x {} windows, {} classes, {} trees", self.n, self.channels, self.class_names.len(), self.trees.len()));
        }
        for (k, tree) in self.trees.iter().enumerate() {
            for iv in &tree.intervals {
                if iv.channel as usize >= self.channels || iv.end as usize > self.n || iv.end < iv.start + 2 {
                    return Err(format!("tree {k}: interval {iv:?} outside {} x {}", self.n, self.channels));
                }
            }
            if tree.nodes.is_empty() {
                return Err(format!("tree {k} has no node"));
            }
            for (i, node) in tree.nodes.iter().enumerate() {
                let ok = match *node {
                    // Children after their parent: no cycles.
                    Node::Split { f, t, l, r } => {
                        (f as usize) < tree.intervals.len() * FEATURES_PER_INTERVAL
                            && t.is_finite()
                            && (l as usize) > i
                            && (r as usize) > i
                            && (l as usize) < tree.nodes.len()
                            && (r as usize) < tree.nodes.len()
                    }
                    Node::Leaf(c) => (c as usize) < self.class_names.len(),
                };
                if !ok {
                    return Err(format!("tree {k}: node {i} is inconsistent"));
                }
            }
        }
        Ok(())
    }

    /// p(class 1) of a two-class forest.
    fn binary(&self) -> Result<(), ModelError> {
        if self.class_names.len() != 2 {
            return Err(ModelError::Invalid { model: NAME.into(), what: format!("{} classes, the binary classifier needs 2", self.class_names.len()) });
        }
        Ok(())
    }
}

impl Classifier for Tsf {
    fn name(&self) -> &str {
        NAME
    }

    fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        self.binary()?;
        let votes = self.predict_votes(window)?;
        Ok([votes[0] as f32, votes[1] as f32])
    }

    fn save(&self, dir: &Path) -> Result<(), ModelError> {
        let file = TsfFile {
            format: FORMAT.into(),
            version: VERSION,
            n: self.n,
            channels: self.channels,
            class_names: self.class_names.clone(),
            seed: self.seed,
            min_interval_length: MIN_INTERVAL_LENGTH,
            trees: self.trees.clone(),
        };
        write_model_file(dir, FILE, &file)
    }
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// Mean, population standard deviation and least-squares slope (per step) of `x`, as aeon's
/// `row_mean`, `row_std`, `row_slope`.
fn stats(values: impl Iterator<Item = f32>) -> [f64; 3] {
    let (mut n, mut sy, mut syy, mut sx, mut sxx, mut sxy) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (i, v) in values.enumerate() {
        let (x, y) = (i as f64, f64::from(v));
        n += 1.0;
        sy += y;
        syy += y * y;
        sx += x;
        sxx += x * x;
        sxy += x * y;
    }
    let mean = sy / n;
    let std = (syy / n - mean * mean).max(0.0).sqrt();
    let denom = n * sxx - sx * sx;
    let slope = if denom == 0.0 { 0.0 } else { (n * sxy - sx * sy) / denom };
    [mean, std, slope]
}

impl Interval {
    fn stats(&self, window: &[f32], channels: usize) -> [f64; 3] {
        let c = self.channel as usize;
        stats((self.start as usize..self.end as usize).map(|t| window[t * channels + c]))
    }
}

impl Tree {
    fn predict(&self, window: &[f32], channels: usize) -> usize {
        let mut i = 0;
        // Features are computed on demand: a path visits a few of them.
        loop {
            match self.nodes[i] {
                Node::Leaf(c) => return c as usize,
                Node::Split { f, t, l, r } => {
                    let f = f as usize;
                    let v = self.intervals[f / FEATURES_PER_INTERVAL].stats(window, channels)[f % FEATURES_PER_INTERVAL];
                    i = if v <= t { l as usize } else { r as usize };
                }
            }
        }
    }
}

/// Draws one interval as aeon's `RandomIntervals` does: half the time a random start and
/// then a length, half the time a random end and then a length.
fn draw_interval(rng: &mut ChaCha8Rng, n: usize, channels: usize) -> Interval {
    let min = MIN_INTERVAL_LENGTH;
    let channel = rng.random_range(0..channels);
    let (start, end) = if rng.random::<f64>() < 0.5 {
        let start = if n > min { rng.random_range(0..n + 1 - min) } else { 0 };
        let range = n - start;
        let length = if range > min { rng.random_range(0..range - min) + min } else { min };
        (start, start + length)
    } else {
        let end = if n > min { rng.random_range(0..n + 1 - min) + min } else { min };
        let length = if end > min { rng.random_range(0..end - min) + min } else { min };
        (end - length, end)
    };
    Interval { channel: channel as u32, start: start as u32, end: end as u32 }
}

/// Grows tree `index` of a forest seeded by `seed`.
fn grow_tree(set: &MultiSet, class_weights: &[f64], seed: u64, index: u64) -> Tree {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    let count = (((set.n as f64).sqrt() * (set.channels as f64).sqrt()) as usize).max(1);
    let mut intervals: Vec<Interval> = Vec::with_capacity(count);
    for _ in 0..count {
        let iv = draw_interval(&mut rng, set.n, set.channels);
        if !intervals.contains(&iv) {
            intervals.push(iv);
        }
    }
    let cases = set.len();
    // Column-major features: features[f * cases + i].
    let n_features = intervals.len() * FEATURES_PER_INTERVAL;
    let mut features = vec![0.0f64; n_features * cases];
    for i in 0..cases {
        let w = set.window(i);
        for (k, iv) in intervals.iter().enumerate() {
            let s = iv.stats(w, set.channels);
            for (j, &v) in s.iter().enumerate() {
                features[(k * FEATURES_PER_INTERVAL + j) * cases + i] = v;
            }
        }
    }
    let weights: Vec<f64> = set.labels.iter().map(|&l| class_weights[l]).collect();
    let mut builder = Builder {
        features: &features,
        labels: &set.labels,
        weights: &weights,
        classes: set.classes(),
        cases,
        n_features,
        sorted: Vec::with_capacity(n_features * cases),
        goes_left: vec![false; cases],
        scratch: Vec::with_capacity(cases),
        nodes: Vec::new(),
    };
    builder.presort();
    builder.grow();
    Tree { intervals, nodes: builder.nodes }
}

/// Grows one tree on presorted features: every feature keeps the case indices of each node
/// in a contiguous range sorted by that feature, split stably at each node, so no node sorts.
struct Builder<'a> {
    features: &'a [f64],
    labels: &'a [usize],
    weights: &'a [f64],
    classes: usize,
    cases: usize,
    n_features: usize,
    /// `sorted[f * cases + k]`: the k-th case by feature `f` within its node's range.
    sorted: Vec<u32>,
    goes_left: Vec<bool>,
    scratch: Vec<u32>,
    nodes: Vec<Node>,
}

/// The best split found at a node.
struct Best {
    gain: f64,
    margin: f64,
    feature: usize,
    threshold: f64,
    left_count: usize,
}

/// Weighted entropy times total weight: `W ln W - sum w_c ln w_c` (nats).
fn weighted_entropy(counts: &[f64]) -> f64 {
    let total: f64 = counts.iter().sum();
    if total <= 0.0 {
        return 0.0;
    }
    let mut s = total * total.ln();
    for &c in counts {
        if c > 0.0 {
            s -= c * c.ln();
        }
    }
    s
}

impl Builder<'_> {
    fn value(&self, f: usize, case: u32) -> f64 {
        self.features[f * self.cases + case as usize]
    }

    fn presort(&mut self) {
        for f in 0..self.n_features {
            let col = &self.features[f * self.cases..(f + 1) * self.cases];
            let mut idx: Vec<u32> = (0..self.cases as u32).collect();
            // Ties by case index: deterministic.
            idx.sort_by(|&a, &b| col[a as usize].total_cmp(&col[b as usize]).then(a.cmp(&b)));
            self.sorted.extend_from_slice(&idx);
        }
    }

    /// Grows the tree depth-first from an explicit stack (no recursion limit on deep trees).
    fn grow(&mut self) {
        // (node index, range start, range end)
        let mut stack = vec![(0usize, 0usize, self.cases)];
        self.nodes.push(Node::Leaf(0));
        while let Some((node, lo, hi)) = stack.pop() {
            let mut counts = vec![0.0f64; self.classes];
            for &case in &self.sorted[lo..hi] {
                counts[self.labels[case as usize]] += self.weights[case as usize];
            }
            let majority = counts.iter().enumerate().fold(0, |b, (i, &c)| if c > counts[b] { i } else { b });
            let pure = counts.iter().filter(|&&c| c > 0.0).count() <= 1;
            let best = if pure || hi - lo < 2 { None } else { self.best_split(lo, hi, &counts) };
            let Some(best) = best else {
                self.nodes[node] = Node::Leaf(majority as u32);
                continue;
            };
            self.partition(lo, hi, &best);
            let (l, r) = (self.nodes.len(), self.nodes.len() + 1);
            self.nodes.push(Node::Leaf(0));
            self.nodes.push(Node::Leaf(0));
            self.nodes[node] = Node::Split { f: best.feature as u32, t: best.threshold, l: l as u32, r: r as u32 };
            let mid = lo + best.left_count;
            stack.push((r, mid, hi));
            stack.push((l, lo, mid));
        }
    }

    /// Best split over every feature: largest entropy gain, then largest margin. Only
    /// boundaries between runs that are not of one and the same class are tried: for
    /// entropy the best cut lies on such a boundary (Fayyad and Irani 1992). A zero-gain
    /// split is allowed, as in scikit-learn, so that interactions can still be found deeper.
    fn best_split(&self, lo: usize, hi: usize, counts: &[f64]) -> Option<Best> {
        let parent = weighted_entropy(counts);
        let total: f64 = counts.iter().sum();
        let mut best: Option<Best> = None;
        let mut left = vec![0.0f64; self.classes];
        let mut right = vec![0.0f64; self.classes];
        for f in 0..self.n_features {
            let order = &self.sorted[f * self.cases + lo..f * self.cases + hi];
            let first = self.value(f, order[0]);
            if self.value(f, order[order.len() - 1]) == first {
                continue; // constant at this node
            }
            left.iter_mut().for_each(|c| *c = 0.0);
            // Runs of equal values: class of the previous run (None = mixed).
            let mut k = 0;
            let mut prev_class: Option<Option<usize>> = None;
            while k < order.len() {
                let v = self.value(f, order[k]);
                let run_start = k;
                let mut class = Some(self.labels[order[k] as usize]);
                while k < order.len() && self.value(f, order[k]) == v {
                    let case = order[k] as usize;
                    if class != Some(self.labels[case]) {
                        class = None;
                    }
                    k += 1;
                }
                // Cut between the previous run and this one, with `left` = cases before it.
                if let Some(pc) = prev_class {
                    let boundary = pc.is_none() || class.is_none() || pc != class;
                    if boundary {
                        let before = self.value(f, order[run_start - 1]);
                        for c in 0..self.classes {
                            right[c] = counts[c] - left[c];
                        }
                        let gain = (parent - weighted_entropy(&left) - weighted_entropy(&right)) / total;
                        let margin = (v - before) / 2.0;
                        let better = match &best {
                            None => true,
                            Some(b) => gain > b.gain + GAIN_TIE || (gain >= b.gain - GAIN_TIE && margin > b.margin),
                        };
                        if better {
                            let mut threshold = before + (v - before) / 2.0;
                            // Rounding can put the midpoint on the upper value.
                            if threshold >= v {
                                threshold = before;
                            }
                            best = Some(Best { gain, margin, feature: f, threshold, left_count: run_start });
                        }
                    }
                }
                for &case in &order[run_start..k] {
                    left[self.labels[case as usize]] += self.weights[case as usize];
                }
                prev_class = Some(class);
            }
        }
        best
    }

    /// Splits every feature's range stably into the cases going left, then right.
    fn partition(&mut self, lo: usize, hi: usize, best: &Best) {
        let f = best.feature;
        for k in lo..hi {
            let case = self.sorted[f * self.cases + k];
            self.goes_left[case as usize] = self.value(f, case) <= best.threshold;
        }
        for g in 0..self.n_features {
            let range = &mut self.sorted[g * self.cases + lo..g * self.cases + hi];
            self.scratch.clear();
            let mut write = 0;
            for k in 0..range.len() {
                let case = range[k];
                if self.goes_left[case as usize] {
                    range[write] = case;
                    write += 1;
                } else {
                    self.scratch.push(case);
                }
            }
            range[write..].copy_from_slice(&self.scratch);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn interval_stats_match_aeon() {
        let [mean, std, slope] = stats([1.0f32, 2.0, 2.0, 3.0, 3.0, 3.0].into_iter());
        assert!((mean - 14.0 / 6.0).abs() < 1e-12);
        let var = [1.0, 2.0, 2.0, 3.0, 3.0, 3.0].iter().map(|x: &f64| (x - 14.0 / 6.0).powi(2)).sum::<f64>() / 6.0;
        assert!((std - var.sqrt()).abs() < 1e-12);
        // Least squares of y on 0..6: slope = cov / var(x).
        let xm = 2.5;
        let cov: f64 = [1.0, 2.0, 2.0, 3.0, 3.0, 3.0].iter().enumerate().map(|(i, y)| (i as f64 - xm) * (y - 14.0 / 6.0)).sum();
        let vx: f64 = (0..6).map(|i| (i as f64 - xm).powi(2)).sum();
        assert!((slope - cov / vx).abs() < 1e-12);
    }

    #[test]
    fn intervals_stay_inside_and_are_at_least_three_long() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let iv = draw_interval(&mut rng, 50, 4);
            assert!(iv.end as usize <= 50 && iv.end - iv.start >= 3 && iv.channel < 4, "{iv:?}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let iv = draw_interval(&mut rng, 3, 1);
        assert_eq!((iv.start, iv.end), (0, 3));
    }

    /// A step in channel 2 of 4, second half only: the roots must split on channel-2
    /// intervals reaching into the second half. Reading windows transposed (the
    /// reference's defect) puts the roots elsewhere.
    #[test]
    fn roots_split_on_the_channel_and_time_of_the_signal() {
        let (n, channels) = (50, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut set = MultiSet { n, channels, class_names: vec!["a".into(), "b".into()], ..Default::default() };
        for i in 0..120 {
            let label = i % 2;
            for t in 0..n {
                for c in 0..channels {
                    let step = if label == 1 && c == 2 && t >= 25 { 1.0 } else { 0.0 };
                    set.data.push(step + 0.5 * (rng.random::<f32>() - 0.5));
                }
            }
            set.labels.push(label);
        }
        let forest = train_multiclass(&set, &[1.0, 1.0], &TrainOptions { trees: 40, ..Default::default() }).unwrap();
        let on_signal = forest
            .trees
            .iter()
            .filter(|tree| match tree.nodes[0] {
                Node::Split { f, .. } => {
                    let iv = tree.intervals[f as usize / FEATURES_PER_INTERVAL];
                    iv.channel == 2 && iv.end > 25
                }
                Node::Leaf(_) => false,
            })
            .count();
        assert!(on_signal >= 36, "{on_signal} of 40 roots on the signal");
    }

    #[test]
    fn margin_breaks_ties_between_equal_gain_splits() {
        // One feature, two perfectly separating cuts cannot exist, so use two features that
        // separate perfectly, one with a wide gap: its cut must win.
        let features = vec![0.0, 1.0, 2.0, 3.0, /* feature 1 */ 0.0, 0.1, 10.0, 10.1];
        let labels = vec![0, 0, 1, 1];
        let weights = vec![1.0; 4];
        let mut b = Builder {
            features: &features,
            labels: &labels,
            weights: &weights,
            classes: 2,
            cases: 4,
            n_features: 2,
            sorted: Vec::new(),
            goes_left: vec![false; 4],
            scratch: Vec::new(),
            nodes: Vec::new(),
        };
        b.presort();
        let best = b.best_split(0, 4, &[2.0, 2.0]).unwrap();
        assert_eq!(best.feature, 1);
        assert!((best.threshold - 5.05).abs() < 1e-12);
        assert!((best.gain - std::f64::consts::LN_2).abs() < 1e-12);
    }
}
