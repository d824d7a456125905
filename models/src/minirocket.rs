//! MiniRocket (Dempster, Schmidt and Webb 2021), multivariate as aeon 1.6's `MiniRocket`
//! transform (formerly `MiniRocketMultivariate`) followed by aeon's `MiniRocketClassifier`
//! head: standardised features and ridge regression with leave-one-out cross-validated
//! alpha over `logspace(-3, 3, 10)` (scikit-learn's `RidgeClassifierCV`).
//!
//! The transform: the 84 kernels of length 9 with six weights -1 and three weights 2, at
//! dilations spaced exponentially up to `(n - 1) / 8`; each (dilation, kernel) pair sums a
//! random set of 1 to 9 channels (`floor(2^U(0, log2(min(channels, 9) + 1)))` of them) and
//! convolves the sum; biases are quantiles (a low-discrepancy sequence) of the convolution of
//! one random training window; the features are the proportions of positive values (PPV),
//! with and without zero padding alternately, as in the paper.
//!
//! Probabilities: ridge regresses targets of -1 / +1, so its decision value `d` estimates
//! `2 p - 1` near the boundary. [`Classifier::predict_proba`] gives `p(class 1) =
//! 1 / (1 + exp(-2 d))`, a logistic with the same slope at the boundary as `(1 + d) / 2`
//! that stays inside (0, 1). It is monotone in `d`, so `p > 0.5` is ridge's own decision; it
//! is not calibrated.
//!
//! Cost: the transform is cheap; the ridge eigendecomposition is O(n^2 p + min(n, p)^3), done
//! by faer (blocked, on every core). The 6495 training windows of the Table 1 split train in
//! 105 s on 2 cores (debug build, dependencies optimised); with nalgebra's unblocked
//! eigensolver they took 667 s in a release build.

use crate::model_file::{read_model_file, write_model_file};
use crate::multiset::{MultiSet, check_class_weights, check_window};
use crate::ridge;
use crate::{Classifier, ModelError, TrainOptions, WindowSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Architecture name, as in the model card.
pub const NAME: &str = "minirocket";
/// File of the model inside a model directory.
pub const FILE: &str = "minirocket.json";
/// `format` field of [`FILE`].
pub const FORMAT: &str = "diverwatch-minirocket";
/// Version of [`FILE`]; loading another version is refused.
pub const VERSION: u32 = 1;
/// Most dilations per kernel (aeon's default).
pub const MAX_DILATIONS_PER_KERNEL: usize = 32;
/// Kernel length.
const KERNEL_LENGTH: usize = 9;
/// Kernels: the positions of the three weights 2 among nine, all 84 combinations in
/// lexicographic order (`itertools.combinations(range(9), 3)`).
const KERNELS: usize = 84;

fn kernel_indices() -> Vec<[usize; 3]> {
    let mut v = Vec::with_capacity(KERNELS);
    for a in 0..9 {
        for b in a + 1..9 {
            for c in b + 1..9 {
                v.push([a, b, c]);
            }
        }
    }
    v
}

/// The fitted transform.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Transform {
    dilations: Vec<u32>,
    features_per_dilation: Vec<u32>,
    /// Channels of each (dilation, kernel) combination, dilation-major.
    channels_per_combination: Vec<u32>,
    /// The channels themselves, concatenated.
    channel_indices: Vec<u32>,
    biases: Vec<f32>,
}

/// A trained MiniRocket classifier.
#[derive(Debug, Clone, PartialEq)]
pub struct MiniRocket {
    n: usize,
    channels: usize,
    class_names: Vec<String>,
    seed: u64,
    transform: Transform,
    feature_mean: Vec<f64>,
    feature_scale: Vec<f64>,
    alpha: f64,
    /// `targets x features`: one target for two classes, one per class otherwise.
    coef: Vec<f64>,
    intercept: Vec<f64>,
}

/// The file [`FILE`].
#[derive(Serialize, Deserialize)]
struct MiniRocketFile {
    format: String,
    version: u32,
    n: usize,
    channels: usize,
    class_names: Vec<String>,
    seed: u64,
    transform: Transform,
    feature_mean: Vec<f64>,
    feature_scale: Vec<f64>,
    alpha: f64,
    coef: Vec<f64>,
    intercept: Vec<f64>,
}

/// Trains a binary MiniRocket (not swimming / swimming) with about
/// `opts.minirocket_features` features (rounded down to a multiple of 84), seeded by
/// `opts.seed`, with `opts.class_weights` as case weights of the ridge regression. Alpha is
/// chosen by leave-one-out on the training set, so the validation set is not needed; when
/// given, only its shape is checked.
pub fn train(train: &WindowSet, validation: Option<&WindowSet>, opts: &TrainOptions) -> Result<MiniRocket, ModelError> {
    let (set, weights) = crate::multiset::binary_set(NAME, train, validation, opts)?;
    train_multiclass(&set, &weights, opts)
}

/// Trains on any number of classes; `class_weights` has one weight per class. Uses
/// `opts.minirocket_features` and `opts.seed` only.
pub fn train_multiclass(set: &MultiSet, class_weights: &[f64], opts: &TrainOptions) -> Result<MiniRocket, ModelError> {
    set.validate(NAME)?;
    check_class_weights(NAME, class_weights, set.classes())?;
    if set.n < KERNEL_LENGTH {
        return Err(ModelError::Invalid { model: NAME.into(), what: format!("windows of {} steps; MiniRocket needs at least {KERNEL_LENGTH}", set.n) });
    }
    let transform = fit_transform(set, opts.minirocket_features, opts.seed);
    let p = transform.biases.len();
    let cases = set.len();
    let raw = transform_all(&transform, &set.data, cases, set.n, set.channels);

    // Standardise: mean and population standard deviation, a constant feature scaled by 1
    // (as scikit-learn's StandardScaler).
    let mut mean = vec![0.0f64; p];
    let mut sq = vec![0.0f64; p];
    for row in raw.chunks_exact(p) {
        for j in 0..p {
            let v = f64::from(row[j]);
            mean[j] += v;
            sq[j] += v * v;
        }
    }
    let nf = cases as f64;
    let scale: Vec<f64> = (0..p)
        .map(|j| {
            mean[j] /= nf;
            let sd = (sq[j] / nf - mean[j] * mean[j]).max(0.0).sqrt();
            if sd > 1e-12 { sd } else { 1.0 }
        })
        .collect();
    let mut x = vec![0.0f64; cases * p];
    for (i, row) in raw.chunks_exact(p).enumerate() {
        for j in 0..p {
            x[i * p + j] = (f64::from(row[j]) - mean[j]) / scale[j];
        }
    }
    drop(raw);

    let classes = set.classes();
    let targets = if classes == 2 { 1 } else { classes };
    let mut y = vec![-1.0f64; cases * targets];
    for (i, &l) in set.labels.iter().enumerate() {
        if targets == 1 {
            y[i] = if l == 1 { 1.0 } else { -1.0 };
        } else {
            y[i * targets + l] = 1.0;
        }
    }
    let w: Vec<f64> = set.labels.iter().map(|&l| class_weights[l]).collect();
    let fit = ridge::fit_cv(&x, cases, p, &y, targets, &w, &ridge::default_alphas()).map_err(|what| ModelError::Invalid { model: NAME.into(), what })?;
    Ok(MiniRocket {
        n: set.n,
        channels: set.channels,
        class_names: set.class_names.clone(),
        seed: opts.seed,
        transform,
        feature_mean: mean,
        feature_scale: scale,
        alpha: fit.alpha,
        coef: fit.coef,
        intercept: fit.intercept,
    })
}

/// Reads `dir/minirocket.json`, refusing other formats and versions and inconsistent sizes.
pub fn load(dir: &Path) -> Result<MiniRocket, ModelError> {
    let path = dir.join(FILE);
    let value = read_model_file(NAME, &path, FORMAT, VERSION)?;
    let corrupt = |what: String| ModelError::Invalid { model: NAME.into(), what: format!("{}: corrupt model file: {what}", path.display()) };
    let f: MiniRocketFile = serde_json::from_value(value).map_err(|e| corrupt(e.to_string()))?;
    let m = MiniRocket {
        n: f.n,
        channels: f.channels,
        class_names: f.class_names,
        seed: f.seed,
        transform: f.transform,
        feature_mean: f.feature_mean,
        feature_scale: f.feature_scale,
        alpha: f.alpha,
        coef: f.coef,
        intercept: f.intercept,
    };
    m.check_consistent().map_err(corrupt)?;
    Ok(m)
}

impl MiniRocket {
    /// Number of features of the transform.
    pub fn features(&self) -> usize {
        self.transform.biases.len()
    }

    /// The ridge penalty chosen by leave-one-out.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Class names, in index order.
    pub fn class_names(&self) -> &[String] {
        &self.class_names
    }

    /// Time steps and channels of the windows it takes.
    pub fn shape(&self) -> (usize, usize) {
        (self.n, self.channels)
    }

    /// Ridge decision values of one window: one for two classes (> 0: class 1), else one
    /// per class.
    pub fn decision(&self, window: &[f32]) -> Result<Vec<f64>, ModelError> {
        check_window(NAME, self.n, self.channels, window)?;
        let mut features = vec![0.0f32; self.features()];
        transform_one(&self.transform, window, self.n, self.channels, &mut features);
        Ok(self.decide(&features))
    }

    /// The predicted class of one window.
    pub fn predict_class(&self, window: &[f32]) -> Result<usize, ModelError> {
        Ok(self.class_of(&self.decision(window)?))
    }

    /// Predicted classes of `count` windows laid end to end in `data`, transformed on up to
    /// two threads.
    pub fn predict_classes(&self, data: &[f32], count: usize) -> Result<Vec<usize>, ModelError> {
        let size = self.n * self.channels;
        if data.len() != count * size {
            return Err(ModelError::Shape { model: NAME.into(), n: self.n, channels: self.channels, got: data.len() / count.max(1) });
        }
        for (i, w) in data.chunks_exact(size).enumerate() {
            check_window(NAME, self.n, self.channels, w).map_err(|e| match e {
                ModelError::NonFinite { model, index } => ModelError::NonFinite { model, index: i * size + index },
                other => other,
            })?;
        }
        let features = transform_all(&self.transform, data, count, self.n, self.channels);
        Ok(features.chunks_exact(self.features()).map(|f| self.class_of(&self.decide(f))).collect())
    }

    fn decide(&self, features: &[f32]) -> Vec<f64> {
        let p = self.features();
        let z: Vec<f64> = features.iter().enumerate().map(|(j, &v)| (f64::from(v) - self.feature_mean[j]) / self.feature_scale[j]).collect();
        self.intercept.iter().enumerate().map(|(t, &b)| b + self.coef[t * p..(t + 1) * p].iter().zip(&z).map(|(c, v)| c * v).sum::<f64>()).collect()
    }

    fn class_of(&self, d: &[f64]) -> usize {
        if d.len() == 1 {
            return usize::from(d[0] > 0.0);
        }
        let mut best = 0;
        for (i, &v) in d.iter().enumerate() {
            if v > d[best] {
                best = i;
            }
        }
        best
    }

    /// Sizes that prediction relies on, so that a loaded file cannot make it panic.
    fn check_consistent(&self) -> Result<(), String> {
        let t = &self.transform;
        let classes = self.class_names.len();
        let targets = if classes == 2 { 1 } else { classes };
        let combos = t.dilations.len() * KERNELS;
        let per_kernel: usize = t.features_per_dilation.iter().map(|&f| f as usize).sum();
        let p = KERNELS * per_kernel;
        let channel_sum: usize = t.channels_per_combination.iter().map(|&c| c as usize).sum();
        let problems = [
            (classes < 2, "fewer than two classes"),
            (self.n < KERNEL_LENGTH || self.channels == 0, "window shape"),
            (t.dilations.is_empty() || t.features_per_dilation.len() != t.dilations.len(), "dilations"),
            (t.dilations.iter().any(|&d| d == 0 || 8 * d as usize >= self.n), "dilation too long for the window"),
            (t.channels_per_combination.len() != combos || channel_sum != t.channel_indices.len(), "channel combinations"),
            (t.channel_indices.iter().any(|&c| c as usize >= self.channels), "channel index"),
            (t.biases.len() != p || self.feature_mean.len() != p || self.feature_scale.len() != p, "feature count"),
            (self.feature_scale.iter().any(|&s| !(s.is_finite() && s > 0.0)), "feature scale"),
            (self.coef.len() != targets * p || self.intercept.len() != targets, "ridge coefficients"),
        ];
        match problems.iter().find(|(bad, _)| *bad) {
            Some((_, what)) => Err(format!("inconsistent {what}")),
            None => Ok(()),
        }
    }
}

impl Classifier for MiniRocket {
    fn name(&self) -> &str {
        NAME
    }

    fn predict_proba(&mut self, window: &[f32]) -> Result<[f32; 2], ModelError> {
        if self.class_names.len() != 2 {
            return Err(ModelError::Invalid { model: NAME.into(), what: format!("{} classes, the binary classifier needs 2", self.class_names.len()) });
        }
        let d = self.decision(window)?[0];
        let p1 = 1.0 / (1.0 + (-2.0 * d).exp());
        Ok([(1.0 - p1) as f32, p1 as f32])
    }

    fn save(&self, dir: &Path) -> Result<(), ModelError> {
        let file = MiniRocketFile {
            format: FORMAT.into(),
            version: VERSION,
            n: self.n,
            channels: self.channels,
            class_names: self.class_names.clone(),
            seed: self.seed,
            transform: self.transform.clone(),
            feature_mean: self.feature_mean.clone(),
            feature_scale: self.feature_scale.clone(),
            alpha: self.alpha,
            coef: self.coef.clone(),
            intercept: self.intercept.clone(),
        };
        write_model_file(dir, FILE, &file)
    }
}

/// aeon's `_fit_dilations`: exponentially spaced dilations, duplicates merged, the features
/// of each kernel shared out over them.
fn fit_dilations(n: usize, features: usize) -> (Vec<u32>, Vec<u32>) {
    let per_kernel = (features / KERNELS).max(1);
    let true_max = per_kernel.min(MAX_DILATIONS_PER_KERNEL);
    let multiplier = per_kernel as f64 / true_max as f64;
    let max_exponent = ((n - 1) as f64 / (KERNEL_LENGTH - 1) as f64).log2();
    let mut dilations: Vec<u32> = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    for i in 0..true_max {
        // numpy.logspace(0, max_exponent, true_max, base=2), cast to int.
        let e = if true_max == 1 { 0.0 } else { max_exponent * i as f64 / (true_max - 1) as f64 };
        let d = 2f64.powf(e) as u32;
        if dilations.last() == Some(&d) {
            if let Some(c) = counts.last_mut() {
                *c += 1;
            }
        } else {
            dilations.push(d);
            counts.push(1);
        }
    }
    let mut per_dilation: Vec<u32> = counts.iter().map(|&c| (c as f64 * multiplier) as u32).collect();
    let mut remainder = per_kernel as i64 - per_dilation.iter().map(|&c| i64::from(c)).sum::<i64>();
    let mut i = 0;
    while remainder > 0 {
        per_dilation[i] += 1;
        remainder -= 1;
        i = (i + 1) % per_dilation.len();
    }
    (dilations, per_dilation)
}

/// The low-discrepancy quantiles `(i * golden ratio) mod 1`, i = 1..=count.
fn quantiles(count: usize) -> Vec<f32> {
    let phi = (5f64.sqrt() + 1.0) / 2.0;
    (1..=count).map(|i| ((i as f64 * phi) % 1.0) as f32).collect()
}

/// numpy's default (linear) quantile of sorted values.
fn quantile_sorted(sorted: &[f32], q: f64) -> f32 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let frac = pos - lo as f64;
    (f64::from(sorted[lo]) + (f64::from(sorted[hi]) - f64::from(sorted[lo])) * frac) as f32
}

/// Convolution of window `w`'s sum over `channels_of` with kernel `kernel` at `dilation`,
/// zero padded to the window's length, into `out` (n values). `sum` is scratch of n values.
#[allow(clippy::too_many_arguments)] // a hot inner function: plain slices, no struct
fn convolve(w: &[f32], n: usize, channels: usize, channels_of: &[u32], kernel: [usize; 3], dilation: usize, sum: &mut [f32], out: &mut [f32]) {
    // The kernel is linear, so convolving the channel sum equals summing the convolutions.
    for t in 0..n {
        let row = &w[t * channels..(t + 1) * channels];
        sum[t] = channels_of.iter().map(|&c| row[c as usize]).sum();
    }
    out[..n].iter_mut().for_each(|o| *o = 0.0);
    let half = KERNEL_LENGTH / 2;
    // Tap by tap over the valid range of t (zero padding outside), so the inner loop is a
    // plain vectorisable axpy.
    for k in 0..KERNEL_LENGTH {
        let weight = if kernel.contains(&k) { 2.0f32 } else { -1.0 };
        let shift = (k as isize - half as isize) * dilation as isize;
        let (t0, t1) = if shift >= 0 { (0, n.saturating_sub(shift as usize)) } else { (((-shift) as usize).min(n), n) };
        if t0 >= t1 {
            continue;
        }
        let src = &sum[(t0 as isize + shift) as usize..(t1 as isize + shift) as usize];
        for (o, &x) in out[t0..t1].iter_mut().zip(src) {
            *o += weight * x;
        }
    }
}

/// Proportion of `values` above `bias`.
fn ppv(values: &[f32], bias: f32) -> f32 {
    // A sum of 0 / 1 rather than filter().count(): the compiler vectorises it.
    values.iter().map(|&v| u32::from(v > bias)).sum::<u32>() as f32 / values.len() as f32
}

/// Fits dilations, channel combinations and biases (aeon's `_static_fit`).
fn fit_transform(set: &MultiSet, features: usize, seed: u64) -> Transform {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (dilations, features_per_dilation) = fit_dilations(set.n, features);
    let per_kernel: usize = features_per_dilation.iter().map(|&f| f as usize).sum();
    let q = quantiles(KERNELS * per_kernel);
    let combos = dilations.len() * KERNELS;
    let max_exponent = ((set.channels.min(9) + 1) as f64).log2();
    let channels_per_combination: Vec<u32> =
        (0..combos).map(|_| (2f64.powf(rng.random::<f64>() * max_exponent) as u32).clamp(1, set.channels.min(9) as u32)).collect();
    let mut channel_indices = Vec::new();
    for &c in &channels_per_combination {
        let chosen = rand::seq::index::sample(&mut rng, set.channels, c as usize);
        channel_indices.extend(chosen.iter().map(|i| i as u32));
    }
    let kernels = kernel_indices();
    let mut biases = Vec::with_capacity(KERNELS * per_kernel);
    let (mut sum, mut conv) = (vec![0.0f32; set.n], vec![0.0f32; set.n]);
    let (mut combo, mut channel_start, mut feature_start) = (0usize, 0usize, 0usize);
    for (di, &d) in dilations.iter().enumerate() {
        let count = features_per_dilation[di] as usize;
        for &kernel in &kernels {
            let c = channels_per_combination[combo] as usize;
            let chosen = &channel_indices[channel_start..channel_start + c];
            let example = rng.random_range(0..set.len());
            convolve(set.window(example), set.n, set.channels, chosen, kernel, d as usize, &mut sum, &mut conv);
            let mut sorted = conv.clone();
            sorted.sort_by(f32::total_cmp);
            for f in 0..count {
                biases.push(quantile_sorted(&sorted, f64::from(q[feature_start + f])));
            }
            feature_start += count;
            channel_start += c;
            combo += 1;
        }
    }
    Transform { dilations, features_per_dilation, channels_per_combination, channel_indices, biases }
}

/// The PPV features of one window (aeon's `_static_transform_multi`).
fn transform_one(t: &Transform, w: &[f32], n: usize, channels: usize, out: &mut [f32]) {
    let kernels = kernel_indices();
    let (mut sum, mut conv) = (vec![0.0f32; n], vec![0.0f32; n]);
    let (mut combo, mut channel_start, mut feature) = (0usize, 0usize, 0usize);
    for (di, &d) in t.dilations.iter().enumerate() {
        let d = d as usize;
        let count = t.features_per_dilation[di] as usize;
        let padding = (KERNEL_LENGTH - 1) * d / 2;
        for (ki, &kernel) in kernels.iter().enumerate() {
            let c = t.channels_per_combination[combo] as usize;
            convolve(w, n, channels, &t.channel_indices[channel_start..channel_start + c], kernel, d, &mut sum, &mut conv);
            // Alternate features use the whole output (zero padding) or only the part
            // computed without padding.
            let part = if (di + ki) % 2 == 0 { &conv[..] } else { &conv[padding..n - padding] };
            for f in 0..count {
                out[feature + f] = ppv(part, t.biases[feature + f]);
            }
            feature += count;
            channel_start += c;
            combo += 1;
        }
    }
}

/// Features of `count` windows (row-major `count x features`), on up to two threads.
fn transform_all(t: &Transform, data: &[f32], count: usize, n: usize, channels: usize) -> Vec<f32> {
    let p = t.biases.len();
    let size = n * channels;
    let mut out = vec![0.0f32; count * p];
    if count == 0 {
        return out;
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 2);
    let per = count.div_ceil(threads);
    std::thread::scope(|scope| {
        for (chunk_out, chunk_in) in out.chunks_mut(per * p).zip(data.chunks(per * size)) {
            scope.spawn(move || {
                for (o, w) in chunk_out.chunks_exact_mut(p).zip(chunk_in.chunks_exact(size)) {
                    transform_one(t, w, n, channels, o);
                }
            });
        }
    });
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn dilations_as_aeon_for_50_and_100_steps() {
        // numpy: logspace(0, log2(49/8), 32, base=2).astype(int32), unique with counts.
        let (d, f) = fit_dilations(50, 10_000);
        assert_eq!(d, [1, 2, 3, 4, 5, 6]);
        assert_eq!(f.iter().sum::<u32>(), 119);
        let (d, f) = fit_dilations(100, 10_000);
        assert_eq!(*d.last().unwrap(), 12);
        assert_eq!(f.iter().sum::<u32>(), 119);
        let (d, f) = fit_dilations(9, 84);
        assert_eq!((d, f), (vec![1], vec![1]));
    }

    #[test]
    fn kernels_are_the_84_combinations() {
        let k = kernel_indices();
        assert_eq!(k.len(), 84);
        assert_eq!(k[0], [0, 1, 2]);
        assert_eq!(k[83], [6, 7, 8]);
    }

    #[test]
    fn quantiles_follow_the_golden_ratio() {
        let q = quantiles(3);
        assert!((q[0] - 0.618_034).abs() < 1e-6 && (q[1] - 0.236_068).abs() < 1e-6);
        assert_eq!(quantile_sorted(&[0.0, 1.0, 2.0, 3.0], 0.5), 1.5);
    }

    #[test]
    fn convolution_weights_and_zero_padding() {
        // One channel, impulse at t = 4, dilation 1, weights 2 at 0, 1, 2.
        let mut w = vec![0.0f32; 9];
        w[4] = 1.0;
        let (mut s, mut c) = (vec![0.0; 9], vec![0.0; 9]);
        convolve(&w, 9, 1, &[0], [0, 1, 2], 1, &mut s, &mut c);
        // out[t] = sum_k weight_k x[t + k - 4]: x[4] is tap k = 8 - t.
        assert_eq!(c, [-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 2.0, 2.0, 2.0]);
    }

    #[test]
    fn convolution_matches_the_definition() {
        // Two of three channels, dilation 3: out[t] = sum_k w_k (x0 + x2)[t + (k - 4) 3].
        let (n, ch) = (20, 3);
        let w: Vec<f32> = (0..n * ch).map(|i| ((i * 37 % 11) as f32) - 5.0).collect();
        let kernel = [1, 4, 8];
        let (mut s, mut c) = (vec![0.0; n], vec![0.0; n]);
        convolve(&w, n, ch, &[2, 0], kernel, 3, &mut s, &mut c);
        for (t, &got) in c.iter().enumerate() {
            let mut expected = 0.0f32;
            for k in 0..9 {
                let src = t as isize + (k as isize - 4) * 3;
                if (0..n as isize).contains(&src) {
                    let x = w[src as usize * ch] + w[src as usize * ch + 2];
                    expected += if kernel.contains(&k) { 2.0 } else { -1.0 } * x;
                }
            }
            assert_eq!(got, expected, "t = {t}");
        }
        assert_eq!(ppv(&[1.0, 2.0, 3.0, 4.0], 2.0), 0.5);
    }
}
