//! The training loop shared by the five networks: Adam with L2 weight decay, weighted cross
//! entropy, early stopping on validation balanced accuracy keeping the best epoch's weights; and
//! the transformer's masked-value pre-training.

use crate::nets::{Network, Tst};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, decay::WeightDecayConfig};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use diverwatch_models::metrics::Metrics;
use diverwatch_models::{EpochReport, TrainOptions, WindowSet};

/// Windows per forward pass at evaluation; only bounds memory.
const EVAL_BATCH: usize = 256;

/// SplitMix64: a tiny seeded generator for shuffling and masks, so that runs are reproducible
/// without another dependency.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed ^ 0x5DEE_CE66_D1CE_4E5B)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next_u64() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

/// Windows `idx` of `set` as a tensor `[batch, n, channels]` on `device`.
pub fn batch_tensor(set: &WindowSet, idx: &[usize], device: &Device) -> Tensor<3> {
    let size = set.n * set.channels;
    let mut data = Vec::with_capacity(idx.len() * size);
    for &i in idx {
        data.extend_from_slice(set.window(i));
    }
    Tensor::from_data(TensorData::new(data, [idx.len(), set.n, set.channels]), device)
}

/// Eval-mode logits of every window of `set` (the module must be a `valid()` copy).
pub fn logits<M: Network>(model: &M, set: &WindowSet) -> Vec<[f32; 2]> {
    let device = model_device(model).without_autodiff();
    let all: Vec<usize> = (0..set.len()).collect();
    let mut out = Vec::with_capacity(set.len());
    for chunk in all.chunks(EVAL_BATCH) {
        let y = model.forward(batch_tensor(set, chunk, &device)); // [batch, 2]
        let v: Vec<f32> = y.into_data().iter::<f32>().collect();
        out.extend(v.chunks_exact(2).map(|p| [p[0], p[1]]));
    }
    out
}

/// The device that holds `model`'s parameters: inputs must go there too.
pub fn model_device<M: burn::module::Module>(model: &M) -> Device {
    model.devices().into_iter().next().unwrap_or_default()
}

/// Balanced accuracy of the eval-mode model on `set`.
fn balanced_accuracy<M: Network>(model: &M, set: &WindowSet) -> f64 {
    let predicted: Vec<u8> = logits(model, set).iter().map(|l| u8::from(l[1] > l[0])).collect();
    Metrics::compute(&set.labels, &predicted).balanced_accuracy
}

fn adam(opts: &TrainOptions) -> ModuleOptimizer {
    // L2 added to the gradient, as torch.optim.Adam(weight_decay=...) in the reference.
    let decay = (opts.weight_decay > 0.0).then(|| WeightDecayConfig::new(opts.weight_decay as f32));
    AdamConfig::new().with_weight_decay(decay).init()
}

/// Weighted cross entropy (PyTorch's weighted mean) of logits `[batch, 2]`.
fn cross_entropy(logits: Tensor<2>, labels: &[u8], weights: [f32; 2], device: &Device) -> Tensor<1> {
    let total: f32 = labels.iter().map(|&l| weights[usize::from(l != 0)]).sum();
    let mut target = vec![0.0f32; labels.len() * 2]; // [batch, 2]: w_y / sum w on the true class
    for (i, &l) in labels.iter().enumerate() {
        let k = usize::from(l != 0);
        target[2 * i + k] = weights[k] / total.max(f32::MIN_POSITIVE);
    }
    let target = Tensor::<2>::from_data(TensorData::new(target, [labels.len(), 2]), device);
    (log_softmax(logits, 1) * target).sum().neg()
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().iter::<f32>().next().map_or(f64::NAN, f64::from)
}

/// Which way a validation figure improves.
#[derive(Debug, Clone, Copy)]
enum Better {
    Higher,
    Lower,
}

/// What [`BestEpoch::record`] made of an epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Recorded {
    /// The best so far: its weights are kept.
    kept: bool,
    /// Patience has run out.
    stop: bool,
}

/// Early stopping: the best epoch so far with its weights, and whether patience has run out.
/// A number beats NaN; of equal scores the first is kept.
struct BestEpoch<M> {
    best: Option<(f64, usize, M)>,
    since_best: usize,
    patience: usize,
    better: Better,
}

impl<M> BestEpoch<M> {
    fn new(patience: usize, better: Better) -> Self {
        BestEpoch { best: None, since_best: 0, patience, better }
    }

    /// Records 1-based `epoch`'s `score`, taking `snapshot` of its weights only when it is the
    /// best so far. Says whether it was, and whether `patience` epochs in a row have now not
    /// improved on the best (never with a patience of 0).
    fn record(&mut self, epoch: usize, score: f64, snapshot: impl FnOnce() -> M) -> Recorded {
        let improved = match (&self.best, self.better) {
            (None, _) => true,
            (Some((b, _, _)), _) if b.is_nan() => !score.is_nan(),
            (Some((b, _, _)), Better::Higher) => score > *b,
            (Some((b, _, _)), Better::Lower) => score < *b,
        };
        if improved {
            self.best = Some((score, epoch, snapshot()));
            self.since_best = 0;
            return Recorded { kept: true, stop: false };
        }
        self.since_best += 1;
        Recorded { kept: false, stop: self.patience > 0 && self.since_best >= self.patience }
    }

    /// The best epoch and its snapshot; None when no epoch was recorded.
    fn into_best(self) -> Option<(usize, M)> {
        self.best.map(|(_, epoch, m)| (epoch, m))
    }
}

/// Trains `model` (initialised on the autodiff `device`) for classification; returns the
/// eval-mode copy of the best epoch (by validation balanced accuracy, the training set's when
/// `validation` is empty).
pub fn fit<M: Network>(
    mut model: M,
    device: &Device,
    train: &WindowSet,
    validation: &WindowSet,
    opts: &TrainOptions,
    on_epoch: &mut dyn FnMut(EpochReport),
) -> (M, usize) {
    let mut optim = adam(opts);
    let mut rng = SplitMix64::new(opts.seed.wrapping_add(1));
    let mut order: Vec<usize> = (0..train.len()).collect();
    let batch = opts.batch_size.max(1);
    let judge = if validation.is_empty() { train } else { validation };
    let mut best = BestEpoch::new(opts.patience, Better::Higher);
    for epoch in 0..opts.epochs {
        rng.shuffle(&mut order);
        let started = std::time::Instant::now();
        let (mut loss_sum, mut seen) = (0.0, 0usize);
        for idx in order.chunks(batch) {
            // A batch of one has no batch statistics to normalise with.
            if idx.len() < 2 {
                continue;
            }
            let labels: Vec<u8> = idx.iter().map(|&i| train.labels[i]).collect();
            let y = model.forward(batch_tensor(train, idx, device));
            let loss = cross_entropy(y, &labels, opts.class_weights, device);
            loss_sum += scalar(loss.clone()) * idx.len() as f64;
            seen += idx.len();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(opts.learning_rate, model, grads);
        }
        let train_seconds = started.elapsed().as_secs_f64();
        let eval = model.valid();
        let score = balanced_accuracy(&eval, judge);
        let recorded = best.record(epoch + 1, score, move || eval);
        on_epoch(EpochReport {
            epoch: epoch + 1,
            epochs: opts.epochs,
            train_loss: if seen == 0 { f64::NAN } else { loss_sum / seen as f64 },
            validation_balanced_accuracy: score,
            validation_loss: f64::NAN,
            pretraining: false,
            kept: recorded.kept,
            train_seconds,
        });
        if recorded.stop {
            break;
        }
    }
    match best.into_best() {
        Some((epoch, m)) => (m, epoch),
        None => (model.valid(), 0),
    }
}

/// Zerveas' masking: per channel, alternating masked / unmasked runs with geometric lengths of
/// mean `mean_run` (masked) and `mean_run (1 - ratio) / ratio` (unmasked), so that about `ratio`
/// of the values are masked. Returns `n x channels` flags (1 = masked), time-major.
pub fn geometric_mask(n: usize, channels: usize, ratio: f64, mean_run: f64, rng: &mut SplitMix64) -> Vec<f32> {
    let p_leave_masked = 1.0 / mean_run;
    let p_leave_unmasked = p_leave_masked * ratio / (1.0 - ratio);
    let mut mask = vec![0.0f32; n * channels];
    for c in 0..channels {
        let mut masked = rng.next_f64() < ratio;
        for t in 0..n {
            if masked {
                mask[t * channels + c] = 1.0;
            }
            let leave = if masked { p_leave_masked } else { p_leave_unmasked };
            if rng.next_f64() < leave {
                masked = !masked;
            }
        }
    }
    mask
}

/// Masking ratio and mean masked run of pre-training (Zerveas et al.: 15 %, 3 steps).
const MASK_RATIO: f64 = 0.15;
const MASK_MEAN_RUN: f64 = 3.0;

/// The summed squared reconstruction error over the masked values of windows `idx` of `set`,
/// their masks drawn from `rng`, and how many values were masked; None when none were.
fn masked_error(model: &Tst, set: &WindowSet, idx: &[usize], device: &Device, rng: &mut SplitMix64) -> Option<(Tensor<1>, f32)> {
    let (n, c) = (set.n, set.channels);
    let mut mask = Vec::with_capacity(idx.len() * n * c);
    for _ in idx {
        mask.extend(geometric_mask(n, c, MASK_RATIO, MASK_MEAN_RUN, rng));
    }
    let count: f32 = mask.iter().sum();
    if count == 0.0 {
        return None;
    }
    let x = batch_tensor(set, idx, device); // [batch, n, channels]
    let m = Tensor::<3>::from_data(TensorData::new(mask, [idx.len(), n, c]), device);
    let input = x.clone() * (m.clone().neg().add_scalar(1.0)); // masked values set to 0
    let err = (model.reconstruct(input) - x) * m;
    Some((err.powi_scalar(2).sum(), count))
}

/// Masked-value MSE of the eval-mode transformer on `set`, under the masks a generator seeded
/// with `mask_seed` draws window by window: the same seed gives the same masks, so epochs are
/// judged on the same task. Drawn per batch, never held for the whole set (a large set's masks
/// would take as much memory as its windows). NaN when nothing is masked.
fn masked_mse(model: &Tst, set: &WindowSet, mask_seed: u64) -> f64 {
    let device = model_device(model).without_autodiff();
    let mut rng = SplitMix64::new(mask_seed);
    let (mut error, mut masked) = (0.0, 0.0);
    let all: Vec<usize> = (0..set.len()).collect();
    for chunk in all.chunks(EVAL_BATCH) {
        if let Some((sum, count)) = masked_error(model, set, chunk, &device, &mut rng) {
            error += scalar(sum);
            masked += f64::from(count);
        }
    }
    if masked == 0.0 { f64::NAN } else { error / masked }
}

/// Masked-value pre-training of the transformer: MSE of the reconstruction on masked values only.
///
/// After each epoch the masked-value MSE on `validation` (the training set's when it is empty),
/// under one fixed set of masks, judges it: the best epoch's weights are kept, and
/// `opts.patience` epochs without improvement end pre-training early (0: run all
/// `opts.pretrain_epochs`). Returns the best epoch's module in training mode, ready for
/// fine-tuning, and that epoch (1-based; 0 when none ran).
pub fn pretrain(
    mut model: Tst,
    device: &Device,
    train: &WindowSet,
    validation: &WindowSet,
    opts: &TrainOptions,
    on_epoch: &mut dyn FnMut(EpochReport),
) -> (Tst, usize) {
    let mut optim = adam(opts);
    let mut rng = SplitMix64::new(opts.seed.wrapping_add(2));
    let judge = if validation.is_empty() { train } else { validation };
    let judge_masks = opts.seed.wrapping_add(3);
    let mut order: Vec<usize> = (0..train.len()).collect();
    let batch = opts.batch_size.max(1);
    let mut best = BestEpoch::new(opts.patience, Better::Lower);
    for epoch in 0..opts.pretrain_epochs {
        rng.shuffle(&mut order);
        let started = std::time::Instant::now();
        let (mut loss_sum, mut seen) = (0.0, 0usize);
        for idx in order.chunks(batch) {
            if idx.len() < 2 {
                continue;
            }
            let Some((sum, masked_count)) = masked_error(&model, train, idx, device, &mut rng) else { continue };
            let loss = sum.div_scalar(masked_count);
            loss_sum += scalar(loss.clone()) * idx.len() as f64;
            seen += idx.len();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(opts.learning_rate, model, grads);
        }
        let train_seconds = started.elapsed().as_secs_f64();
        let validation_loss = masked_mse(&model.valid(), judge, judge_masks);
        // A snapshot, not a clone: a clone shares the batch norms' running statistics (burn's
        // RunningState is behind an Arc), which later epochs would go on updating.
        let recorded = best.record(epoch + 1, validation_loss, || model.valid());
        on_epoch(EpochReport {
            epoch: epoch + 1,
            epochs: opts.pretrain_epochs,
            train_loss: if seen == 0 { f64::NAN } else { loss_sum / seen as f64 },
            validation_balanced_accuracy: f64::NAN,
            validation_loss,
            pretraining: true,
            kept: recorded.kept,
            train_seconds,
        });
        if recorded.stop {
            break;
        }
    }
    match best.into_best() {
        // Back to training mode on the autodiff device, for fine-tuning.
        Some((epoch, m)) => (m.train(), epoch),
        None => (model, 0),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::backend::{TrainBackend, device};

    /// Sinusoids of random phase and frequency per channel plus noise: something a masked
    /// value can be predicted from its neighbours in.
    fn waves(count: usize, n: usize, channels: usize, seed: u64) -> WindowSet {
        let mut rng = SplitMix64::new(seed);
        let mut set = WindowSet::new(n, channels);
        for i in 0..count {
            let mut w = vec![0.0f32; n * channels];
            for c in 0..channels {
                let (phase, freq) = (rng.next_f64() * std::f64::consts::TAU, 0.2 + 0.3 * rng.next_f64());
                for t in 0..n {
                    w[t * channels + c] = (phase + freq * t as f64).sin() as f32 + 0.2 * (rng.next_f64() as f32 - 0.5);
                }
            }
            set.push(&w, (i % 2) as u8);
        }
        set
    }

    #[test]
    fn early_stopping_keeps_the_first_best_and_stops_after_patience() {
        let mut higher = BestEpoch::new(2, Better::Higher);
        let got: Vec<(bool, bool)> =
            [f64::NAN, 0.5, 0.7, 0.7, 0.6].iter().enumerate().map(|(i, &v)| higher.record(i + 1, v, || i + 1)).map(|r| (r.kept, r.stop)).collect();
        assert_eq!(got, [(true, false), (true, false), (true, false), (false, false), (false, true)]);
        assert_eq!(higher.into_best(), Some((3, 3)));
        let mut lower = BestEpoch::new(0, Better::Lower);
        let stops: Vec<bool> = [0.5, 0.4, 0.6, 0.7, 0.8].iter().enumerate().map(|(i, &v)| lower.record(i + 1, v, || i + 1).stop).collect();
        assert_eq!(stops, [false; 5], "a patience of 0 never stops");
        assert_eq!(lower.into_best(), Some((2, 2)));
        // The snapshot is taken only for a new best.
        let mut taken = 0;
        let mut once = BestEpoch::new(1, Better::Lower);
        for (i, v) in [0.3, 0.3].into_iter().enumerate() {
            once.record(i + 1, v, || taken += 1);
        }
        assert_eq!(taken, 1);
        assert!(BestEpoch::<()>::new(1, Better::Higher).into_best().is_none());
    }

    #[test]
    fn pretraining_stops_early_on_the_validation_loss_and_keeps_its_best_epoch() {
        let (n, channels) = (20, 3);
        let (train, validation) = (waves(64, n, channels, 1), waves(32, n, channels, 2));
        let opts = TrainOptions { seed: 5, pretrain_epochs: 60, patience: 3, batch_size: 16, learning_rate: 3e-2, ..TrainOptions::default() };
        let device = device(TrainBackend::Flex).unwrap().autodiff();
        device.seed(opts.seed);
        let mut reports = Vec::new();
        let (model, kept) = pretrain(Tst::new(n, channels, &device), &device, &train, &validation, &opts, &mut |r| reports.push(r));
        let losses: Vec<f64> = reports.iter().map(|r| r.validation_loss).collect();
        assert!(reports.iter().all(|r| r.pretraining && r.validation_balanced_accuracy.is_nan()));
        assert!(losses.iter().all(|l| l.is_finite() && *l > 0.0), "{losses:?}");
        // It ran out of patience: the last `patience` epochs did not beat the one kept.
        assert!(losses.len() < 60, "ran every epoch: {losses:?}");
        let best = losses.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(losses[kept - 1], best, "kept epoch {kept} of {losses:?}");
        assert_eq!(kept + opts.patience, losses.len(), "{losses:?}");
        // The reports say so: the last one marked kept is the epoch returned.
        assert_eq!(reports.iter().rposition(|r| r.kept).map(|i| i + 1), Some(kept));
        // What comes back is that epoch's weights, on the autodiff device for fine-tuning,
        // judged on the same masks again.
        assert!(model_device(&model).is_autodiff());
        assert_eq!(masked_mse(&model.valid(), &validation, opts.seed.wrapping_add(3)), best);
        // Another mask seed is another task: the figure depends on the masks drawn.
        assert_ne!(masked_mse(&model.valid(), &validation, 99), best);
    }

    #[test]
    fn pretraining_without_patience_runs_every_epoch() {
        let (n, channels) = (20, 3);
        let train = waves(32, n, channels, 1);
        let opts = TrainOptions { seed: 5, pretrain_epochs: 4, patience: 0, batch_size: 16, ..TrainOptions::default() };
        let device = device(TrainBackend::Flex).unwrap().autodiff();
        let mut reports = Vec::new();
        // No validation windows: the training set judges.
        let (_, kept) = pretrain(Tst::new(n, channels, &device), &device, &train, &WindowSet::new(n, channels), &opts, &mut |r| reports.push(r));
        assert_eq!(reports.len(), 4);
        assert!((1..=4).contains(&kept));
        assert!(reports.iter().all(|r| r.validation_loss.is_finite()));
    }

    #[test]
    fn geometric_mask_hits_the_ratio_and_the_run_length() {
        let mut rng = SplitMix64::new(7);
        let (n, c) = (50, 40);
        let mut masked = 0.0;
        let mut runs = 0usize;
        for _ in 0..50 {
            let m = geometric_mask(n, c, 0.15, 3.0, &mut rng);
            masked += m.iter().sum::<f32>() as f64;
            for ch in 0..c {
                for t in 0..n {
                    let here = m[t * c + ch] == 1.0;
                    let before = t > 0 && m[(t - 1) * c + ch] == 1.0;
                    runs += usize::from(here && !before);
                }
            }
        }
        let ratio = masked / (50.0 * (n * c) as f64);
        assert!((ratio - 0.15).abs() < 0.02, "ratio {ratio}");
        let mean_run = masked / runs as f64;
        assert!((mean_run - 3.0).abs() < 0.4, "mean run {mean_run}");
    }
}
