//! The temporal convolution network (Pavllo et al. 2019, VideoPose3D) as a burn module, and the
//! same function written as an ONNX graph.
//!
//! Filter widths 3, 3, 3 give a receptive field of 27 frames (the default; 3, 3, 3, 3 give 81 and
//! five widths 243, VideoPose3D's other fields: one residual block per extra width). For one
//! output frame the dilated network (dilations 1, 3, 9) computes exactly what VideoPose3D's
//! "optimised" training network computes with strides 3, 3, 3 instead, at a ninth of the cost:
//! that is the form used here, in training and in the ONNX graph alike.
//!
//! ```text
//! [b, 27, 12, 2] -> [b, 24, 27] -> Conv k3 s3 (no bias) -> BN -> ReLU -> dropout      [b, C, 9]
//!   block 1: res = x[.., off::3];  x = drop(relu(bn(conv k3 s3 x)))                    [b, C, 3]
//!            x = res + drop(relu(bn(conv k1 x)))
//!   block 2: the same                                                                  [b, C, 1]
//! -> Conv k1 (bias) [b, 36, 1] -> [b, 1, 12, 3]
//! ```
//! `off` picks the residual's frame inside each group of 3: the centre one (1) for the centred
//! network, the newest (2) for the causal one, so the skip path always carries the frame that
//! is being predicted.
//!
//! With a scale input (`lift train --scale-input`) the network also reads the clip's log scale
//! ([`crate::clip::normalise`]: the log of the predicted frame's 2D size, which falls with the
//! diver's range) through a linear map added to the first convolution's output: the normalised
//! clip alone cannot tell a small diver's detector jitter, a fixed number of pixels and so a
//! larger share of his normalised pose, from a near diver's limb motion.

use crate::{JOINTS, Variant};
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Distribution, Tensor};
use diverwatch_nn::onnx::{GraphBuilder, attr_f, attr_i, attr_ints};

/// Filter width of every layer.
pub const WIDTH: usize = 3;
/// Residual blocks after the first convolution of the default network (widths 3, 3, 3 in all).
pub const BLOCKS: usize = 2;
/// Receptive field in frames of the default network: `WIDTH^(BLOCKS + 1)` = 27.
pub const FRAMES: usize = 27;
/// Receptive fields a network can be built with: `WIDTH^k` for 2 to 5 widths (VideoPose3D's
/// 27, 81 and 243 among them).
pub const RECEPTIVE_FIELDS: [usize; 4] = [9, 27, 81, 243];

/// Residual blocks of a network whose receptive field is `frames` (one of [`RECEPTIVE_FIELDS`]).
pub fn blocks_for(frames: usize) -> Result<usize, String> {
    match RECEPTIVE_FIELDS.iter().position(|&f| f == frames) {
        Some(i) => Ok(i + 1),
        None => Err(format!("a receptive field of {frames} frames cannot be built: the network's widths are 3, so it takes one of {RECEPTIVE_FIELDS:?}")),
    }
}
/// Dropout after every ReLU (VideoPose3D: 0.25).
pub const DROPOUT: f64 = 0.25;

/// Name of the ONNX graph input, `[batch, frames, 12, 2]`.
pub const INPUT: &str = "keypoints";
/// Name of the second ONNX graph input of a network with a scale input, `[batch, 1]`: the
/// clip's log scale.
pub const LOG_SCALE_INPUT: &str = "log_scale";
/// Name of the ONNX graph output, `[batch, 1, 12, 3]`.
pub const OUTPUT: &str = "pose3d";

fn batch_norm(features: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(features).with_momentum(0.1).with_epsilon(1e-5).init(device)
}

fn conv(channels_in: usize, channels_out: usize, kernel: usize, bias: bool, device: &Device) -> Conv1d {
    Conv1dConfig::new(channels_in, channels_out, kernel).with_stride(kernel).with_bias(bias).init(device)
}

/// One residual block: a width-3 stride-3 convolution and a 1x1 convolution, each with
/// BatchNorm, ReLU and dropout, around a skip connection.
#[derive(Module, Debug)]
pub struct Block {
    conv: Conv1d,
    bn: BatchNorm,
    pointwise: Conv1d,
    bn_pointwise: BatchNorm,
}

/// The lifter network.
#[derive(Module, Debug)]
pub struct Tcn {
    expand: Conv1d,
    bn_expand: BatchNorm,
    blocks: Vec<Block>,
    shrink: Conv1d,
    /// The log scale's weights, one per hidden channel, added to the first convolution's
    /// output; none without a scale input.
    scale: Option<Linear>,
    dropout: Dropout,
    /// Residual offset inside each group of 3 frames: 1 centred, 2 causal.
    offset: usize,
}

impl Tcn {
    /// A freshly initialised network of the default 27-frame receptive field with `channels`
    /// channels in every hidden layer.
    pub fn new(variant: Variant, channels: usize, device: &Device) -> Self {
        Self::with_blocks(variant, channels, BLOCKS, device)
    }

    /// A freshly initialised network of `blocks` residual blocks: receptive field
    /// `WIDTH^(blocks + 1)` frames ([`blocks_for`] maps a receptive field to its blocks).
    pub fn with_blocks(variant: Variant, channels: usize, blocks: usize, device: &Device) -> Self {
        let c = channels;
        Tcn {
            expand: conv(JOINTS * 2, c, WIDTH, false, device),
            bn_expand: batch_norm(c, device),
            blocks: (0..blocks)
                .map(|_| Block {
                    conv: conv(c, c, WIDTH, false, device),
                    bn: batch_norm(c, device),
                    pointwise: conv(c, c, 1, false, device),
                    bn_pointwise: batch_norm(c, device),
                })
                .collect(),
            shrink: conv(c, JOINTS * 3, 1, true, device),
            scale: None,
            dropout: DropoutConfig::new(DROPOUT).init(),
            offset: residual_offset(variant),
        }
    }

    /// The network with a scale input: it also reads each clip's log scale.
    pub fn with_scale_input(mut self, device: &Device) -> Self {
        self.scale = Some(LinearConfig::new(1, self.channels()).with_bias(false).init(device));
        self
    }

    /// Whether the network reads the clips' log scale.
    pub fn takes_log_scale(&self) -> bool {
        self.scale.is_some()
    }

    /// Hidden channels.
    pub fn channels(&self) -> usize {
        self.expand.weight.dims()[0]
    }

    /// Receptive field in frames: the clip length it takes.
    pub fn frames(&self) -> usize {
        WIDTH.pow(self.blocks.len() as u32 + 1)
    }

    /// Poses `[batch, 12, 3]` (not yet root-relative) of clips `[batch, frames, 12, 2]` with
    /// their log scales `[batch, 1]` (read only by a network with a scale input).
    pub fn forward(&self, x: Tensor<4>, log_scale: Tensor<2>) -> Tensor<3> {
        self.forward_grouped(x, log_scale, 1)
    }

    /// [`Tcn::forward`] where, in training, each run of `group` consecutive clips of the batch
    /// shares one dropout mask: the clips of a motion triple then differ only by their input, and
    /// the second difference the motion loss compares is not dropout noise (which the network
    /// could only reduce by ignoring its input). `batch` must be a multiple of `group`.
    pub fn forward_grouped(&self, x: Tensor<4>, log_scale: Tensor<2>, group: usize) -> Tensor<3> {
        let [b, t, j, d] = x.dims();
        let x = x.reshape([b, t, j * d]).swap_dims(1, 2); // [b, 24, frames]
        let mut x = self.expand.forward(x); // [b, C, frames / 3]
        if let Some(scale) = &self.scale {
            let dims = x.dims();
            x = x + scale.forward(log_scale).unsqueeze_dim::<3>(2).expand(dims);
        }
        let mut x = self.drop(relu(self.bn_expand.forward(x)), group);
        for block in &self.blocks {
            let [b, c, len] = x.dims();
            let res = x.clone().reshape([b, c, len / WIDTH, WIDTH]).narrow(3, self.offset, 1).reshape([b, c, len / WIDTH]);
            let y = self.drop(relu(block.bn.forward(block.conv.forward(x))), group);
            let y = self.drop(relu(block.bn_pointwise.forward(block.pointwise.forward(y))), group);
            x = res + y;
        }
        let y = self.shrink.forward(x); // [b, 36, 1]
        y.reshape([b, JOINTS, 3])
    }

    /// Dropout with one mask per `group` consecutive batch entries (burn's `Dropout` draws one
    /// per entry); the identity outside training, like burn's.
    fn drop(&self, x: Tensor<3>, group: usize) -> Tensor<3> {
        if group <= 1 || self.dropout.prob == 0.0 || !self.dropout.training.is_enabled() || !x.device().is_autodiff() {
            return self.dropout.forward(x);
        }
        let [b, c, len] = x.dims();
        let keep = 1.0 - self.dropout.prob;
        let mask = Tensor::<3>::random([b / group, c, len], Distribution::Bernoulli(keep), &x.device());
        let mask = mask.reshape([b / group, 1, c, len]).repeat_dim(1, group).reshape([b, c, len]);
        x * mask.mul_scalar(1.0 / keep)
    }

    /// Writes the eval-mode forward as an ONNX graph reading [`INPUT`] `[batch, frames, 12, 2]`
    /// (and [`LOG_SCALE_INPUT`] `[batch, 1]` with a scale input) and writing [`OUTPUT`]
    /// `[batch, 1, 12, 3]`; returns the graph builder and the output value.
    pub fn export(&self) -> (GraphBuilder, String) {
        let mut g = GraphBuilder::new();
        let shape = g.constant_i64("shape", &[0, self.frames() as i64, (JOINTS * 2) as i64]);
        let x = g.node("Reshape", &[INPUT, &shape], vec![]);
        let x = g.node("Transpose", &[&x], vec![attr_ints("perm", &[0, 2, 1])]);
        let mut x = export_conv(&mut g, &x, &self.expand);
        if let Some(scale) = &self.scale {
            let w = scale.weight.val(); // [1, C]
            let w = g.constant("scale_w", &w.dims(), &floats(w));
            let s = g.node("MatMul", &[LOG_SCALE_INPUT, &w], vec![]); // [b, C]
            let axes = g.constant_i64("axes", &[2]);
            let s = g.node("Unsqueeze", &[&s, &axes], vec![]); // [b, C, 1]
            x = g.node("Add", &[&x, &s], vec![]);
        }
        let x = export_bn(&mut g, &x, &self.bn_expand);
        let mut x = g.node("Relu", &[&x], vec![]);
        for block in &self.blocks {
            let starts = g.constant_i64("starts", &[self.offset as i64]);
            let ends = g.constant_i64("ends", &[i64::MAX]);
            let axes = g.constant_i64("axes", &[2]);
            let steps = g.constant_i64("steps", &[WIDTH as i64]);
            let res = g.node("Slice", &[&x, &starts, &ends, &axes, &steps], vec![]);
            let y = export_conv(&mut g, &x, &block.conv);
            let y = export_bn(&mut g, &y, &block.bn);
            let y = g.node("Relu", &[&y], vec![]);
            let y = export_conv(&mut g, &y, &block.pointwise);
            let y = export_bn(&mut g, &y, &block.bn_pointwise);
            let y = g.node("Relu", &[&y], vec![]);
            x = g.node("Add", &[&res, &y], vec![]);
        }
        let y = export_conv(&mut g, &x, &self.shrink); // [b, 36, 1]
        let y = g.node("Transpose", &[&y], vec![attr_ints("perm", &[0, 2, 1])]); // [b, 1, 36]
        let shape = g.constant_i64("shape", &[0, 1, JOINTS as i64, 3]);
        let y = g.node("Reshape", &[&y, &shape], vec![]);
        (g, y)
    }
}

/// Residual offset of a variant (see the module documentation).
pub fn residual_offset(variant: Variant) -> usize {
    match variant {
        Variant::Centred => WIDTH / 2,
        Variant::Causal => WIDTH - 1,
    }
}

fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}

/// Conv with stride = kernel, no padding; the bias only where the layer has one.
fn export_conv(g: &mut GraphBuilder, x: &str, c: &Conv1d) -> String {
    let w = c.weight.val();
    let dims = w.dims(); // [out, in, kernel]
    let w = g.constant("conv_w", &dims, &floats(w));
    let b = c.bias.as_ref().map(|b| g.constant("conv_b", &[dims[0]], &floats(b.val())));
    let mut inputs = vec![x, w.as_str()];
    if let Some(b) = &b {
        inputs.push(b);
    }
    g.node(
        "Conv",
        &inputs,
        vec![
            attr_ints("kernel_shape", &[c.kernel_size as i64]),
            attr_ints("strides", &[c.stride as i64]),
            attr_ints("pads", &[0, 0]),
            attr_ints("dilations", &[c.dilation as i64]),
            attr_i("group", c.groups as i64),
        ],
    )
}

/// BatchNormalization over axis 1, eval mode (running statistics).
fn export_bn(g: &mut GraphBuilder, x: &str, bn: &BatchNorm) -> String {
    let gamma = floats(bn.gamma.val());
    let k = gamma.len();
    let scale = g.constant("bn_scale", &[k], &gamma);
    let bias = g.constant("bn_bias", &[k], &floats(bn.beta.val()));
    let mean = g.constant("bn_mean", &[k], &floats(bn.running_mean.value()));
    let var = g.constant("bn_var", &[k], &floats(bn.running_var.value()));
    g.node("BatchNormalization", &[x, &scale, &bias, &mean, &var], vec![attr_f("epsilon", bn.epsilon as f32)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn grouped_clips_share_their_dropout_masks_in_training() {
        let device = Device::default().autodiff();
        device.seed(3);
        let net = Tcn::new(Variant::Centred, 16, &device);
        // Six identical clips: in training only dropout can tell their outputs apart.
        let clip: Vec<f32> = (0..FRAMES * JOINTS * 2).map(|k| ((k * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let x = Tensor::<4>::from_data(TensorData::new(clip.repeat(6), [6, FRAMES, JOINTS, 2]), &device);
        let log_scale = Tensor::<2>::zeros([6, 1], &device);
        let out = |group: usize| -> Vec<f32> { net.forward_grouped(x.clone(), log_scale.clone(), group).into_data().iter::<f32>().collect() };
        let pose = |v: &[f32], i: usize| v[i * JOINTS * 3..(i + 1) * JOINTS * 3].to_vec();
        let grouped = out(3);
        assert_eq!(pose(&grouped, 0), pose(&grouped, 1));
        assert_eq!(pose(&grouped, 1), pose(&grouped, 2));
        assert_eq!(pose(&grouped, 3), pose(&grouped, 5));
        assert_ne!(pose(&grouped, 0), pose(&grouped, 3), "each triple draws its own mask");
        let single = out(1);
        assert_ne!(pose(&single, 0), pose(&single, 1), "ungrouped, every clip draws its own");
    }
}
