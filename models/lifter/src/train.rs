//! Training the lifter: Adam on the MPJPE loss of root-relative poses (VideoPose3D's loss),
//! exponential learning-rate decay, the best validation epoch's weights kept.
//!
//! With a motion weight, the clips come in triples of consecutive frames
//! ([`crate::clip::track_motion_clips`]) and the loss adds the mean per-joint error of the
//! predicted second difference: what the pseudo-IMU computes from the lifted poses. A network
//! trained on MPJPE alone errs independently frame by frame, and a second difference at 10 Hz
//! multiplies that jitter by about 250 (sqrt(6) / dt^2), drowning the limb motion it is to show.

use crate::clip::ClipSet;
use crate::metrics::{MotionError, Mpjpe};
use crate::net::Tcn;
use crate::{JOINTS, ROOT, Variant};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use diverwatch_nn::TrainBackend;
use diverwatch_nn::train::{SplitMix64, model_device};
use serde::{Deserialize, Serialize};

/// Clips per forward pass at evaluation; only bounds memory.
const EVAL_BATCH: usize = 512;

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LiftTrainOptions {
    pub seed: u64,
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Learning rate multiplied by this after every epoch (VideoPose3D: 0.95).
    pub lr_decay: f64,
    /// Hidden channels of the network.
    pub channels: usize,
    /// Weight of the second-difference (acceleration) error against the MPJPE, both in metres;
    /// 0 trains on MPJPE alone. Above 0 the clips must come in consecutive triples.
    #[serde(default)]
    pub motion_weight: f64,
    /// Weight of the error of each joint's acceleration magnitude alone (the norm of its second
    /// difference against the truth's, phase and direction left out), metres per frame squared.
    /// The second-difference error above is least where a kick of uncertain phase is predicted
    /// as no kick at all; this term is least where the kick keeps its size. 0: off (cards from
    /// before this field).
    #[serde(default)]
    pub magnitude_weight: f64,
    /// Weight of the skeleton's priors, metres: the mean error of the predicted bone lengths
    /// against the truth's, plus the mean difference between the predicted left and right
    /// bone of each pair (a body is symmetric; the simulator's are). 0: off (cards from before
    /// this field).
    #[serde(default)]
    pub bone_weight: f64,
    /// Weight of the velocity error: the mean per-joint error of the predicted first
    /// differences of each triple (both steps) against the truth's, metres per frame, added
    /// with the acceleration loss (needs `motion_weight` above 0). 0: off (cards from before
    /// this field).
    #[serde(default)]
    pub velocity_weight: f64,
    /// The burn backend it trains on (cards from before this field trained on flex).
    #[serde(default)]
    pub backend: TrainBackend,
    /// Receptive field in frames (one of [`crate::net::RECEPTIVE_FIELDS`]; cards from before
    /// this field are 27-frame networks).
    #[serde(default = "default_frames")]
    pub frames: usize,
    /// Whether the training clips' 2D poses went through the [`crate::swap::SwapGuard`] (cards
    /// from before this field: no).
    #[serde(default)]
    pub swap_guard: bool,
    /// Whether the network also reads each clip's log scale ([`crate::net::Tcn::with_scale_input`];
    /// cards from before this field: no).
    #[serde(default)]
    pub scale_input: bool,
}

fn default_frames() -> usize {
    crate::net::FRAMES
}

/// A loss weight [`LiftTrainOptions::check_weights`] refuses: its field, its value, and whether
/// it was refused for riding on triples without the acceleration loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightError {
    pub field: &'static str,
    pub value: f64,
    pub needs_motion: bool,
}

impl WeightError {
    /// The rule broken, with each field called by `name` (the options' field names, or the
    /// flags that set them).
    pub fn message(&self, name: impl Fn(&str) -> String) -> String {
        let triples = if self.needs_motion { format!(", and above 0 only with {} above 0", name("motion_weight")) } else { String::new() };
        format!("{} {}: must be 0 or more{triples}", name(self.field), self.value)
    }
}

impl std::fmt::Display for WeightError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message(str::to_string))
    }
}

impl LiftTrainOptions {
    /// Every loss weight finite and 0 or more; the magnitude and velocity terms only beside the
    /// acceleration loss, whose triples of clips they read (the kept epoch is still chosen by
    /// MPJPE plus the second-difference error). The one place these rules live: `train` and
    /// `lift train`'s flags both check them here.
    pub fn check_weights(&self) -> Result<(), WeightError> {
        let motion = self.motion_weight > 0.0;
        let weights = [
            ("motion_weight", self.motion_weight, false),
            ("magnitude_weight", self.magnitude_weight, true),
            ("velocity_weight", self.velocity_weight, true),
            ("bone_weight", self.bone_weight, false),
        ];
        for (field, value, on_triples) in weights {
            let needs_motion = on_triples && value > 0.0 && !motion;
            if !(value.is_finite() && value >= 0.0) || needs_motion {
                return Err(WeightError { field, value, needs_motion: on_triples });
            }
        }
        Ok(())
    }
}

impl Default for LiftTrainOptions {
    fn default() -> Self {
        LiftTrainOptions {
            seed: 0,
            epochs: 10,
            batch_size: 256,
            learning_rate: 1e-3,
            lr_decay: 0.95,
            channels: 128,
            motion_weight: 0.0,
            magnitude_weight: 0.0,
            bone_weight: 0.0,
            velocity_weight: 0.0,
            backend: TrainBackend::Flex,
            frames: crate::net::FRAMES,
            swap_guard: false,
            scale_input: false,
        }
    }
}

/// One epoch's figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LiftEpoch {
    pub epoch: usize,
    /// Mean training loss (MPJPE, metres) over the epoch's batches, dropout active.
    pub train_loss: f64,
    /// Validation MPJPE of the eval-mode network, metres (NaN without a validation set).
    pub validation_mpjpe: f64,
    /// Validation mean per-joint acceleration error, m/s^2 (motion training only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_accel_error_ms2: Option<f64>,
    pub seconds: f64,
    /// Seconds of the training batches alone (forward, backward, optimiser step), without the
    /// validation pass: what `bench-train` compares across backends.
    #[serde(default)]
    pub train_seconds: f64,
}

/// Clips `idx` of `set` as `[batch, frames, 12, 2]`, their log scales `[batch, 1]` and targets
/// `[batch, 12, 3]`.
fn batch(set: &ClipSet, idx: &[usize], device: &Device) -> (Tensor<4>, Tensor<2>, Tensor<3>) {
    let mut x = Vec::with_capacity(idx.len() * set.input_size());
    let mut y = Vec::with_capacity(idx.len() * JOINTS * 3);
    for &i in idx {
        x.extend_from_slice(set.input(i));
        y.extend_from_slice(set.target(i));
    }
    let s: Vec<f32> = idx.iter().map(|&i| set.log_scales[i]).collect();
    (
        Tensor::from_data(TensorData::new(x, [idx.len(), set.frames, JOINTS, 2]), device),
        Tensor::from_data(TensorData::new(s, [idx.len(), 1]), device),
        Tensor::from_data(TensorData::new(y, [idx.len(), JOINTS, 3]), device),
    )
}

/// `pose - pose[root]` for `[batch, 12, 3]`.
fn rooted(pose: Tensor<3>) -> Tensor<3> {
    let root = pose.clone().narrow(1, ROOT, 1);
    pose - root
}

/// Mean per-joint Euclidean norm of `[.., 3]` differences.
fn mean_distance(d: Tensor<3>) -> Tensor<1> {
    norms(d).mean()
}

/// Second differences `p[3i] - 2 p[3i + 1] + p[3i + 2]` of poses `[3 b, 12, 3]` in triples.
fn second_difference(poses: Tensor<3>) -> Tensor<3> {
    let [n, j, d] = poses.dims();
    let p = poses.reshape([n / 3, 3, j, d]);
    let (a, b, c) = (p.clone().narrow(1, 0, 1), p.clone().narrow(1, 1, 1), p.narrow(1, 2, 1));
    (a - b.mul_scalar(2.0) + c).reshape([n / 3, j, d])
}

/// First differences `p[3i + 1] - p[3i]` and `p[3i + 2] - p[3i + 1]` of poses `[3 b, 12, 3]` in
/// triples, `[2 b, 12, 3]`.
fn first_differences(poses: Tensor<3>) -> Tensor<3> {
    let [n, j, d] = poses.dims();
    let p = poses.reshape([n / 3, 3, j, d]);
    let later = p.clone().narrow(1, 1, 2);
    let earlier = p.narrow(1, 0, 2);
    (later - earlier).reshape([2 * (n / 3), j, d])
}

/// The skeleton's bones as joint pairs: first the left / right pairs, each left bone before its
/// right one (upper arms, forearms, thighs, shins, torso sides), then the shoulders' and the
/// hips' width.
const BONES: [(usize, usize); 12] = [(0, 2), (1, 3), (2, 4), (3, 5), (6, 8), (7, 9), (8, 10), (9, 11), (0, 6), (1, 7), (0, 1), (6, 7)];
/// The first `2 * PAIRED_BONES` of [`BONES`] are left / right pairs.
const PAIRED_BONES: usize = 5;

/// Bone lengths `[b, 12, 1]` of poses `[b, 12, 3]`, in [`BONES`] order.
fn bone_lengths(poses: Tensor<3>) -> Tensor<3> {
    let bones = BONES.iter().map(|&(a, b)| poses.clone().narrow(1, a, 1) - poses.clone().narrow(1, b, 1)).collect();
    norms(Tensor::cat(bones, 1))
}

/// The skeleton's priors: the mean bone-length error against the truth plus the mean left /
/// right difference of the predicted bones, metres.
fn bone_loss(pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    let (lp, lt) = (bone_lengths(pred), bone_lengths(target));
    let [b, _, _] = lp.dims();
    let pairs = lp.clone().narrow(1, 0, 2 * PAIRED_BONES).reshape([b, PAIRED_BONES, 2]);
    let asymmetry = (pairs.clone().narrow(2, 0, 1) - pairs.narrow(2, 1, 1)).abs().mean();
    (lp - lt).abs().mean() + asymmetry
}

/// Per-joint Euclidean norms of `[.., 3]` vectors, `[.., 1]`.
fn norms(v: Tensor<3>) -> Tensor<3> {
    // The epsilon keeps the gradient of the root joint's zero norm finite.
    v.powi_scalar(2).sum_dim(2).add_scalar(1e-12).sqrt()
}

/// The training loss: MPJPE, plus `bone_weight` times the skeleton's priors ([`bone_loss`]),
/// and, when the clips come in triples, `motion_weight` times the mean per-joint
/// second-difference error, `magnitude_weight` times the mean per-joint error of the second
/// difference's norm (both metres per frame squared) and `velocity_weight` times the mean
/// per-joint first-difference error (metres per frame).
fn training_loss(pred: Tensor<3>, target: Tensor<3>, w: &LiftTrainOptions) -> Tensor<1> {
    let pred = rooted(pred);
    let mut loss = mean_distance(pred.clone() - target.clone());
    if w.bone_weight > 0.0 {
        loss = loss + bone_loss(pred.clone(), target.clone()).mul_scalar(w.bone_weight);
    }
    if w.velocity_weight > 0.0 {
        let (vp, vt) = (first_differences(pred.clone()), first_differences(target.clone()));
        loss = loss + mean_distance(vp - vt).mul_scalar(w.velocity_weight);
    }
    if w.motion_weight > 0.0 || w.magnitude_weight > 0.0 {
        let (ap, at) = (second_difference(pred), second_difference(target));
        if w.motion_weight > 0.0 {
            loss = loss + mean_distance(ap.clone() - at.clone()).mul_scalar(w.motion_weight);
        }
        if w.magnitude_weight > 0.0 {
            loss = loss + (norms(ap) - norms(at)).abs().mean().mul_scalar(w.magnitude_weight);
        }
    }
    loss
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().iter::<f32>().next().map_or(f64::NAN, f64::from)
}

/// Root-relative poses of every clip of `set` by the eval-mode network (`valid()` copy).
pub fn predict(model: &Tcn, set: &ClipSet) -> Vec<[[f32; 3]; JOINTS]> {
    let device = model_device(model).without_autodiff();
    let all: Vec<usize> = (0..set.len()).collect();
    let mut out = Vec::with_capacity(set.len());
    for chunk in all.chunks(EVAL_BATCH) {
        let (x, s, _) = batch(set, chunk, &device);
        let y = rooted(model.forward(x, s));
        let v: Vec<f32> = y.into_data().iter::<f32>().collect();
        out.extend(v.chunks_exact(JOINTS * 3).map(|p| std::array::from_fn(|j| [p[3 * j], p[3 * j + 1], p[3 * j + 2]])));
    }
    out
}

/// Errors of the eval-mode network on `set`.
pub fn evaluate(model: &Tcn, set: &ClipSet) -> Mpjpe {
    let pred = predict(model, set);
    Mpjpe::of(&pred, (0..set.len()).map(|i| set.target(i)))
}

/// Position and motion errors of the eval-mode network on `set`, clips in consecutive triples
/// `dt_s` apart.
pub fn evaluate_motion(model: &Tcn, set: &ClipSet, dt_s: f64) -> (Mpjpe, MotionError) {
    let pred = predict(model, set);
    let targets: Vec<&[f32]> = (0..set.len()).map(|i| set.target(i)).collect();
    (Mpjpe::of(&pred, targets.iter().copied()), MotionError::of(&pred, &targets, dt_s))
}

/// Trains a fresh network of `opts.channels` channels and `opts.frames` frames of receptive field
/// for `variant` on `train`; returns the eval-mode network of the best validation epoch (the last
/// epoch's when `validation` is empty) and every epoch's figures. `on_epoch` hears each epoch as it ends.
///
/// burn's CPU backend has one random generator per process, seeded here: two trainings at once
/// in one process are not reproducible.
///
/// With `opts.motion_weight > 0` both sets must hold consecutive triples of clips `dt_s` apart
/// ([`crate::clip::track_motion_clips`]); the kept epoch is then the one of the lowest validation
/// loss (MPJPE plus the weighted second-difference error), and a batch is `batch_size / 3`
/// triples.
pub fn train(
    variant: Variant,
    train: &ClipSet,
    validation: &ClipSet,
    opts: &LiftTrainOptions,
    dt_s: f64,
    on_epoch: &mut dyn FnMut(&LiftEpoch),
) -> Result<(Tcn, Vec<LiftEpoch>), String> {
    let blocks = crate::net::blocks_for(opts.frames)?;
    if train.frames != opts.frames || (!validation.is_empty() && validation.frames != train.frames) {
        return Err(format!("clips must have {} frames, got {} (train) and {} (validation)", opts.frames, train.frames, validation.frames));
    }
    if train.len() < 2 {
        return Err(format!("{} training clips; at least 2 are needed", train.len()));
    }
    if opts.channels == 0 || opts.batch_size < 2 {
        return Err(format!("channels {} and batch size {} must be at least 1 and 2", opts.channels, opts.batch_size));
    }
    opts.check_weights().map_err(|e| e.to_string())?;
    let motion = opts.motion_weight > 0.0;
    if motion && !(train.len().is_multiple_of(3) && validation.len().is_multiple_of(3) && opts.batch_size >= 6 && dt_s.is_finite() && dt_s > 0.0) {
        return Err(format!(
            "motion training needs clips in triples (got {} training and {} validation clips), a batch of at least 6 clips (got {}) and a positive frame interval (got {dt_s} s)",
            train.len(),
            validation.len(),
            opts.batch_size
        ));
    }
    // Clips drawn together: one, or a triple of consecutive frames.
    let group = if motion { 3 } else { 1 };
    if let Some(i) = train.inputs.iter().chain(&train.targets).chain(&validation.inputs).chain(&validation.targets).position(|v| !v.is_finite()) {
        return Err(format!("non-finite value at index {i} of the clips"));
    }
    if opts.scale_input
        && let Some(i) = train.log_scales.iter().chain(&validation.log_scales).position(|v| !v.is_finite())
    {
        return Err(format!("clip {i} has no finite log scale, which a network with a scale input reads"));
    }
    let device = diverwatch_nn::device(opts.backend).map_err(|e| e.to_string())?.autodiff();
    device.seed(opts.seed);
    let mut model = Tcn::with_blocks(variant, opts.channels, blocks, &device);
    if opts.scale_input {
        model = model.with_scale_input(&device);
    }
    let mut optim: ModuleOptimizer = AdamConfig::new().init();
    let mut rng = SplitMix64::new(opts.seed.wrapping_add(1));
    let mut order: Vec<usize> = (0..train.len() / group).collect();
    let mut lr = opts.learning_rate;
    let mut history = Vec::new();
    let mut best: Option<(f64, Tcn)> = None;
    for epoch in 0..opts.epochs {
        let t0 = std::time::Instant::now();
        rng.shuffle(&mut order);
        let (mut loss_sum, mut seen) = (0.0, 0usize);
        for groups in order.chunks((opts.batch_size / group).max(1)) {
            let idx: Vec<usize> = groups.iter().flat_map(|g| g * group..(g + 1) * group).collect();
            // A batch of one has no batch statistics.
            if idx.len() < 2 {
                continue;
            }
            let (x, s, y) = batch(train, &idx, &device);
            let loss = training_loss(model.forward_grouped(x, s, group), y, opts);
            loss_sum += scalar(loss.clone()) * idx.len() as f64;
            seen += idx.len();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(lr, model, grads);
        }
        let train_seconds = t0.elapsed().as_secs_f64();
        lr *= opts.lr_decay;
        let eval = model.valid();
        let (validation_mpjpe, validation_accel, objective) = if validation.is_empty() {
            (f64::NAN, None, f64::NAN)
        } else if motion {
            let (m, a) = evaluate_motion(&eval, validation, dt_s);
            // The accel error back in metres per frame squared, as in the loss.
            (m.raw_m, Some(a.accel_error_ms2), m.raw_m + opts.motion_weight * a.accel_error_ms2 * dt_s * dt_s)
        } else {
            let m = evaluate(&eval, validation).raw_m;
            (m, None, m)
        };
        let report = LiftEpoch {
            epoch: epoch + 1,
            train_loss: if seen == 0 { f64::NAN } else { loss_sum / seen as f64 },
            validation_mpjpe,
            validation_accel_error_ms2: validation_accel,
            seconds: t0.elapsed().as_secs_f64(),
            train_seconds,
        };
        on_epoch(&report);
        history.push(report);
        let better = match &best {
            None => true,
            Some((b, _)) => objective < *b || validation.is_empty(),
        };
        if better {
            best = Some((objective, eval));
        }
    }
    let model = best.map(|(_, m)| m).unwrap_or_else(|| model.valid());
    Ok((model, history))
}

/// A network's parameter count.
pub fn parameters(model: &Tcn) -> usize {
    model.num_params()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three poses `[3, 12, 3]`: every joint but the root at `x(k)` in x, k = 0, 1, 2.
    fn triple(x: impl Fn(usize) -> f32) -> Tensor<3> {
        let data: Vec<f32> = (0..3).flat_map(|k| (0..JOINTS).flat_map(|j| [if j == ROOT { 0.0 } else { x(k) }, 0.0, 0.0]).collect::<Vec<_>>()).collect();
        Tensor::from_data(TensorData::new(data, [3, JOINTS, 3]), &Device::flex())
    }

    fn loss(pred: &Tensor<3>, target: &Tensor<3>, motion: f64, magnitude: f64) -> f64 {
        let w = LiftTrainOptions { motion_weight: motion, magnitude_weight: magnitude, ..LiftTrainOptions::default() };
        scalar(training_loss(pred.clone(), target.clone(), &w))
    }

    /// A T-shaped skeleton `[1, 12, 3]` (left hip at the origin), its left forearm `forearm` long.
    fn skeleton(forearm: f32) -> Tensor<3> {
        let p: [[f32; 3]; JOINTS] = [
            [0.0, -0.5, 0.0],
            [0.3, -0.5, 0.0],
            [-0.3, -0.5, 0.0],
            [0.6, -0.5, 0.0],
            [-0.3 - forearm, -0.5, 0.0],
            [0.85, -0.5, 0.0],
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.0, 0.4, 0.0],
            [0.3, 0.4, 0.0],
            [0.0, 0.8, 0.0],
            [0.3, 0.8, 0.0],
        ];
        Tensor::from_data(TensorData::new(p.iter().flatten().copied().collect::<Vec<f32>>(), [1, JOINTS, 3]), &Device::flex())
    }

    #[test]
    fn the_skeleton_prior_measures_bone_length_errors_and_asymmetry() {
        let truth = skeleton(0.25);
        assert!(scalar(bone_loss(truth.clone(), truth.clone())) < 1e-6);
        // A left forearm 0.1 m too long: its length is wrong in 1 of 12 bones and it differs
        // from the right one by 0.1 m in 1 of 5 pairs.
        let long = scalar(bone_loss(skeleton(0.35), truth.clone()));
        assert!((long - (0.1 / 12.0 + 0.1 / 5.0)).abs() < 1e-5, "{long}");
        // Moving a whole pose keeps its bones: no prior is violated, though its MPJPE grows.
        let shifted = truth.clone() + Tensor::<3>::ones([1, JOINTS, 3], &Device::flex()).mul_scalar(0.2);
        assert!(scalar(bone_loss(shifted, truth.clone())) < 1e-6);
        let weighted = LiftTrainOptions { bone_weight: 2.0, ..LiftTrainOptions::default() };
        let plain = LiftTrainOptions::default();
        let extra = scalar(training_loss(skeleton(0.35), truth.clone(), &weighted)) - scalar(training_loss(skeleton(0.35), truth, &plain));
        assert!((extra - 2.0 * long).abs() < 1e-5, "{extra}");
    }

    #[test]
    fn loss_weights_are_checked_in_one_place_naming_the_field() {
        let o = |motion_weight, magnitude_weight, velocity_weight, bone_weight| {
            LiftTrainOptions { motion_weight, magnitude_weight, velocity_weight, bone_weight, ..LiftTrainOptions::default() }.check_weights()
        };
        assert_eq!(o(1.0, 1.0, 1.0, 1.0), Ok(()));
        assert_eq!(o(0.0, 0.0, 0.0, 0.5), Ok(()), "the skeleton's priors need no triples");
        assert_eq!(o(0.0, 0.0, 1.0, 0.0).map_err(|e| (e.field, e.needs_motion)), Err(("velocity_weight", true)));
        assert_eq!(o(0.0, 1.0, 0.0, 0.0).map_err(|e| e.field), Err("magnitude_weight"));
        assert_eq!(o(f64::NAN, 0.0, 0.0, 0.0).map_err(|e| e.field), Err("motion_weight"));
        assert_eq!(o(1.0, 0.0, 0.0, -1.0).map_err(|e| (e.field, e.needs_motion)), Err(("bone_weight", false)));
    }

    #[test]
    fn the_velocity_term_is_the_error_of_both_steps_of_a_triple() {
        // The truth moves 0.1 m per frame; a prediction stands still at the middle position.
        let truth = triple(|k| 0.1 * k as f32);
        let still = triple(|_| 0.1);
        let w = LiftTrainOptions { velocity_weight: 1.0, motion_weight: 1e-9, ..LiftTrainOptions::default() };
        let base = LiftTrainOptions { motion_weight: 1e-9, ..LiftTrainOptions::default() };
        let velocity = scalar(training_loss(still.clone(), truth.clone(), &w)) - scalar(training_loss(still, truth, &base));
        // Both steps miss 0.1 m on the 11 joints that move (the root does not).
        assert!((velocity - 0.1 * 11.0 / 12.0).abs() < 1e-5, "{velocity}");
    }

    #[test]
    fn the_magnitude_term_prefers_a_kick_of_the_right_size_to_no_kick() {
        // The truth kicks one way (second difference +0.2 m), a prediction kicks the other way
        // (same size, opposite phase), another does not kick at all.
        let truth = triple(|k| if k == 1 { 0.0 } else { 0.1 });
        let opposite = triple(|k| if k == 1 { 0.2 } else { 0.1 });
        let still = triple(|_| 0.1);
        // The second-difference error alone prefers no kick (0.2 against 0.4 m)...
        assert!(loss(&still, &truth, 1.0, 0.0) < loss(&opposite, &truth, 1.0, 0.0));
        // ... the magnitude term is 0 for the kick of the right size and 0.2 m for none.
        let kick = loss(&opposite, &truth, 0.0, 1.0) - loss(&opposite, &truth, 0.0, 0.0);
        let none = loss(&still, &truth, 0.0, 1.0) - loss(&still, &truth, 0.0, 0.0);
        assert!(kick.abs() < 1e-5 && (none - 0.2 * 11.0 / 12.0).abs() < 1e-4, "kick {kick}, none {none}");
        assert!(loss(&opposite, &truth, 1.0, 2.0) < loss(&still, &truth, 1.0, 2.0), "weighted enough, the kick wins");
    }
}
