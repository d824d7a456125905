//! The five networks of the paper (SPEC section 6) as burn modules, each able to write itself as an
//! ONNX graph computing the same function as its eval-mode forward.
//!
//! Every network takes windows `[batch, n, channels]` (time-major, as the pseudo-IMU produces them)
//! and returns logits `[batch, 2]`. Convolutions use "same" padding (odd kernels, symmetric pads)
//! so that the window length only shrinks at the pooling layers. BatchNorm uses PyTorch's
//! convention (momentum 0.1 on the new batch, epsilon 1e-5), dropout never touches the logits.

use crate::onnx::{GraphBuilder, attr_f, attr_i, attr_ints};
use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Initializer, Linear, LinearConfig, Lstm, LstmConfig, PaddingConfig1d};
use burn::tensor::activation::{gelu, relu, softmax};
use burn::tensor::{Device, Tensor};

/// An error while writing a network as ONNX (a module in a state we never build).
pub type ExportError = String;

/// A classifier network: eval/train forward in burn, and the same function as an ONNX graph.
pub trait Network: Module {
    /// Logits `[batch, 2]` of windows `[batch, n, channels]`. Dropout and batch statistics are
    /// active when the module is in training mode on an autodiff device.
    fn forward(&self, x: Tensor<3>) -> Tensor<2>;
    /// Appends the eval-mode forward to `g`, reading the graph input `x` (`[batch, n, channels]`),
    /// and returns the name of the logits value (`[batch, 2]`).
    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError>;
}

// ---------------------------------------------------------------------------------------------
// Layers shared by several networks, with their ONNX counterparts.

fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}

/// Conv1d with "same" padding for an odd kernel.
fn conv(channels_in: usize, channels_out: usize, kernel: usize, groups: usize, device: &Device) -> Conv1d {
    Conv1dConfig::new(channels_in, channels_out, kernel).with_groups(groups).with_padding(PaddingConfig1d::Explicit(kernel / 2, kernel / 2)).init(device)
}

fn batch_norm(features: usize, device: &Device) -> BatchNorm {
    // Stated rather than defaulted: the reference's Keras-style 0.99 tracked only the last batch.
    BatchNormConfig::new(features).with_momentum(0.1).with_epsilon(1e-5).init(device)
}

fn export_conv(g: &mut GraphBuilder, x: &str, c: &Conv1d) -> Result<String, ExportError> {
    let w = c.weight.val();
    let dims = w.dims(); // [out, in / groups, kernel]
    let w = g.constant("conv_w", &dims, &floats(w));
    let b = match &c.bias {
        Some(b) => g.constant("conv_b", &[dims[0]], &floats(b.val())),
        None => return Err("convolution without bias".into()),
    };
    let pad = (c.kernel_size / 2) as i64;
    Ok(g.node(
        "Conv",
        &[x, &w, &b],
        vec![
            attr_ints("kernel_shape", &[c.kernel_size as i64]),
            attr_ints("pads", &[pad, pad]),
            attr_ints("strides", &[c.stride as i64]),
            attr_ints("dilations", &[c.dilation as i64]),
            attr_i("group", c.groups as i64),
        ],
    ))
}

/// BatchNormalization over axis 1 of `x` (`[batch, features, ...]`), eval mode (running stats).
fn export_bn(g: &mut GraphBuilder, x: &str, bn: &BatchNorm) -> String {
    let gamma = floats(bn.gamma.val());
    let k = gamma.len();
    let scale = g.constant("bn_scale", &[k], &gamma);
    let bias = g.constant("bn_bias", &[k], &floats(bn.beta.val()));
    let mean = g.constant("bn_mean", &[k], &floats(bn.running_mean.value()));
    let var = g.constant("bn_var", &[k], &floats(bn.running_var.value()));
    g.node("BatchNormalization", &[x, &scale, &bias, &mean, &var], vec![attr_f("epsilon", bn.epsilon as f32)])
}

/// Linear layer on `[batch, in]` (Gemm) or `[..., in]` (MatMul + Add).
fn export_linear(g: &mut GraphBuilder, x: &str, l: &Linear, two_d: bool) -> Result<String, ExportError> {
    let w = l.weight.val();
    let dims = w.dims(); // [in, out]: burn stores x W, not PyTorch's x W^T
    let w = g.constant("linear_w", &dims, &floats(w));
    let b = match &l.bias {
        Some(b) => g.constant("linear_b", &[dims[1]], &floats(b.val())),
        None => return Err("linear layer without bias".into()),
    };
    Ok(if two_d {
        g.node("Gemm", &[x, &w, &b], vec![])
    } else {
        let y = g.node("MatMul", &[x, &w], vec![]);
        g.node("Add", &[&y, &b], vec![])
    })
}

fn export_relu(g: &mut GraphBuilder, x: &str) -> String {
    g.node("Relu", &[x], vec![])
}

/// Exact (erf) GELU from opset-13 operators: `0.5 x (1 + erf(x / sqrt 2))`, as burn computes it.
fn export_gelu(g: &mut GraphBuilder, x: &str) -> String {
    let sqrt2 = g.constant("sqrt2", &[], &[std::f32::consts::SQRT_2]);
    let one = g.constant("one", &[], &[1.0]);
    let half = g.constant("half", &[], &[0.5]);
    let s = g.node("Div", &[x, &sqrt2], vec![]);
    let e = g.node("Erf", &[&s], vec![]);
    let e1 = g.node("Add", &[&e, &one], vec![]);
    let xe = g.node("Mul", &[x, &e1], vec![]);
    g.node("Mul", &[&xe, &half], vec![])
}

fn transpose(g: &mut GraphBuilder, x: &str, perm: &[i64]) -> String {
    g.node("Transpose", &[x], vec![attr_ints("perm", perm)])
}

fn reshape(g: &mut GraphBuilder, x: &str, shape: &[i64]) -> String {
    let s = g.constant_i64("shape", shape);
    g.node("Reshape", &[x, &s], vec![])
}

/// Pooling with kernel 2, stride 2 over the last axis of `[batch, channels, time]`; an odd last
/// step is dropped, as ONNX's floor-mode MaxPool/AveragePool do.
fn pool2(x: Tensor<3>, max: bool) -> Tensor<3> {
    let [b, c, t] = x.dims();
    let half = t / 2;
    let x = x.narrow(2, 0, 2 * half).reshape([b, c, half, 2]); // [batch, channels, time / 2, 2]
    let pooled = if max { x.max_dim(3) } else { x.mean_dim(3) };
    pooled.reshape([b, c, half])
}

fn export_pool2(g: &mut GraphBuilder, x: &str, max: bool) -> String {
    let op = if max { "MaxPool" } else { "AveragePool" };
    g.node(op, &[x], vec![attr_ints("kernel_shape", &[2]), attr_ints("strides", &[2])])
}

/// burn's LSTM: four gate controllers, each `x W_in + b_in + h W_hid + b_hid`.
fn lstm(d_input: usize, d_hidden: usize, device: &Device) -> Lstm {
    LstmConfig::new(d_input, d_hidden, true).init(device)
}

/// Last hidden state `[batch, hidden]` of ONNX's LSTM over `x_seq` (`[time, batch, input]`).
fn export_lstm(g: &mut GraphBuilder, x_seq: &str, l: &Lstm) -> Result<String, ExportError> {
    let forget = l.forget_gate.as_ref().ok_or("LSTM with coupled input/forget gates")?;
    // ONNX orders the gates i, o, f, c and stores each gate's weights as [hidden, input].
    let gates = [&l.input_gate, &l.output_gate, forget, &l.cell_gate];
    let h = l.d_hidden;
    let [d_input, _] = l.input_gate.input_transform.weight.dims();
    let (mut w, mut r, mut wb, mut rb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for gate in gates {
        w.extend(floats(gate.input_transform.weight.val().transpose())); // [hidden, input]
        r.extend(floats(gate.hidden_transform.weight.val().transpose())); // [hidden, hidden]
        let bias = |lin: &Linear| lin.bias.as_ref().map(|b| floats(b.val())).ok_or("LSTM gate without bias");
        wb.extend(bias(&gate.input_transform)?);
        rb.extend(bias(&gate.hidden_transform)?);
    }
    wb.extend(rb);
    let w = g.constant("lstm_w", &[1, 4 * h, d_input], &w);
    let r = g.constant("lstm_r", &[1, 4 * h, h], &r);
    let b = g.constant("lstm_b", &[1, 8 * h], &wb);
    let outs = g.node_outputs("LSTM", &[x_seq, &w, &r, &b], 2, vec![attr_i("hidden_size", h as i64)]);
    // Y_h: [num_directions = 1, batch, hidden] -> [batch, hidden]
    Ok(reshape(g, &outs[1], &[-1, h as i64]))
}

fn last_hidden(l: &Lstm, x: Tensor<3>) -> Tensor<2> {
    let (_, state) = l.forward(x, None); // x: [batch, time, input]
    state.hidden // [batch, hidden]
}

// ---------------------------------------------------------------------------------------------
// 1. cnn

/// Zheng et al. 2014 CNN: 2 x [Conv1d k3 64, BN, ReLU, dropout 0.2] -> global average pool -> linear.
#[derive(Module, Debug)]
pub struct Cnn {
    conv1: Conv1d,
    bn1: BatchNorm,
    conv2: Conv1d,
    bn2: BatchNorm,
    dropout: Dropout,
    head: Linear,
}

impl Cnn {
    /// Filters per convolution.
    pub const FILTERS: usize = 64;

    /// A freshly initialised network for windows of `channels` channels.
    pub fn new(channels: usize, device: &Device) -> Self {
        let f = Self::FILTERS;
        Cnn {
            conv1: conv(channels, f, 3, 1, device),
            bn1: batch_norm(f, device),
            conv2: conv(f, f, 3, 1, device),
            bn2: batch_norm(f, device),
            dropout: DropoutConfig::new(0.2).init(),
            head: LinearConfig::new(f, 2).init(device),
        }
    }
}

impl Network for Cnn {
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let x = x.swap_dims(1, 2); // [batch, channels, time]
        let x = self.dropout.forward(relu(self.bn1.forward(self.conv1.forward(x))));
        let x = self.dropout.forward(relu(self.bn2.forward(self.conv2.forward(x)))); // [batch, 64, time]
        let [b, f, _] = x.dims();
        let x = x.mean_dim(2).reshape([b, f]); // [batch, 64]
        self.head.forward(x)
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let x = transpose(g, x, &[0, 2, 1]);
        let x = export_conv(g, &x, &self.conv1)?;
        let x = export_bn(g, &x, &self.bn1);
        let x = export_relu(g, &x);
        let x = export_conv(g, &x, &self.conv2)?;
        let x = export_bn(g, &x, &self.bn2);
        let x = export_relu(g, &x);
        let x = g.node("GlobalAveragePool", &[&x], vec![]); // [batch, 64, 1]
        let x = g.node("Flatten", &[&x], vec![attr_i("axis", 1)]);
        export_linear(g, &x, &self.head, true)
    }
}

// ---------------------------------------------------------------------------------------------
// 2. cnn_cw

/// Zheng et al. 2014 channel-wise CNN (MC-DCNN): every input channel has its own tower of grouped
/// convolutions (10 then 5 maps per channel, k5, BN, ReLU, average pool 2), then the towers meet
/// in a dense layer of 64 -> ReLU -> dropout 0.5 -> linear.
#[derive(Module, Debug)]
pub struct CnnCw {
    conv1: Conv1d,
    bn1: BatchNorm,
    conv2: Conv1d,
    bn2: BatchNorm,
    fc: Linear,
    dropout: Dropout,
    head: Linear,
}

impl CnnCw {
    /// Maps per input channel after the first convolution.
    pub const MAPS1: usize = 10;
    /// Maps per input channel after the second convolution.
    pub const MAPS2: usize = 5;
    /// Width of the dense layer.
    pub const HIDDEN: usize = 64;

    /// A freshly initialised network for windows `n x channels` (`n >= 4`).
    pub fn new(n: usize, channels: usize, device: &Device) -> Self {
        let (m1, m2) = (channels * Self::MAPS1, channels * Self::MAPS2);
        let time = n / 2 / 2;
        CnnCw {
            conv1: conv(channels, m1, 5, channels, device),
            bn1: batch_norm(m1, device),
            conv2: conv(m1, m2, 5, channels, device),
            bn2: batch_norm(m2, device),
            fc: LinearConfig::new(m2 * time, Self::HIDDEN).init(device),
            dropout: DropoutConfig::new(0.5).init(),
            head: LinearConfig::new(Self::HIDDEN, 2).init(device),
        }
    }
}

impl Network for CnnCw {
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let x = x.swap_dims(1, 2); // [batch, channels, time]
        let x = pool2(relu(self.bn1.forward(self.conv1.forward(x))), false); // [batch, 10 ch, time / 2]
        let x = pool2(relu(self.bn2.forward(self.conv2.forward(x))), false); // [batch, 5 ch, time / 4]
        let [b, m, t] = x.dims();
        let x = x.reshape([b, m * t]); // channel-major flatten, as ONNX Flatten
        let x = self.dropout.forward(relu(self.fc.forward(x))); // [batch, 64]
        self.head.forward(x)
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let x = transpose(g, x, &[0, 2, 1]);
        let x = export_conv(g, &x, &self.conv1)?;
        let x = export_bn(g, &x, &self.bn1);
        let x = export_relu(g, &x);
        let x = export_pool2(g, &x, false);
        let x = export_conv(g, &x, &self.conv2)?;
        let x = export_bn(g, &x, &self.bn2);
        let x = export_relu(g, &x);
        let x = export_pool2(g, &x, false);
        let x = g.node("Flatten", &[&x], vec![attr_i("axis", 1)]);
        let x = export_linear(g, &x, &self.fc, true)?;
        let x = export_relu(g, &x);
        export_linear(g, &x, &self.head, true)
    }
}

// ---------------------------------------------------------------------------------------------
// 3. cnn_lstm_dn

/// Karim et al. 2019 dual network (one conv block): Conv1d k3 32 -> BN -> ReLU -> global max pool,
/// beside an LSTM(128) over the raw input (last step); the two feature vectors are concatenated
/// on the feature axis (the reference concatenated on the batch axis) -> linear.
#[derive(Module, Debug)]
pub struct CnnLstmDn {
    conv: Conv1d,
    bn: BatchNorm,
    lstm: Lstm,
    head: Linear,
}

impl CnnLstmDn {
    /// Filters of the convolution branch.
    pub const FILTERS: usize = 32;
    /// Hidden size of the LSTM branch.
    pub const HIDDEN: usize = 128;

    /// A freshly initialised network for windows of `channels` channels.
    pub fn new(channels: usize, device: &Device) -> Self {
        CnnLstmDn {
            conv: conv(channels, Self::FILTERS, 3, 1, device),
            bn: batch_norm(Self::FILTERS, device),
            lstm: lstm(channels, Self::HIDDEN, device),
            head: LinearConfig::new(Self::FILTERS + Self::HIDDEN, 2).init(device),
        }
    }
}

impl Network for CnnLstmDn {
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let [b, _, _] = x.dims();
        let c = relu(self.bn.forward(self.conv.forward(x.clone().swap_dims(1, 2)))); // [batch, 32, time]
        let c = c.max_dim(2).reshape([b, Self::FILTERS]); // [batch, 32]
        let h = last_hidden(&self.lstm, x); // [batch, 128]
        self.head.forward(Tensor::cat(vec![c, h], 1)) // [batch, 160] -> [batch, 2]
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let xc = transpose(g, x, &[0, 2, 1]);
        let c = export_conv(g, &xc, &self.conv)?;
        let c = export_bn(g, &c, &self.bn);
        let c = export_relu(g, &c);
        let c = g.node("GlobalMaxPool", &[&c], vec![]); // [batch, 32, 1]
        let c = g.node("Flatten", &[&c], vec![attr_i("axis", 1)]);
        let xs = transpose(g, x, &[1, 0, 2]); // [time, batch, channels]
        let h = export_lstm(g, &xs, &self.lstm)?;
        let f = g.node("Concat", &[&c, &h], vec![attr_i("axis", 1)]);
        export_linear(g, &f, &self.head, true)
    }
}

// ---------------------------------------------------------------------------------------------
// 4. cnn_lstm_lw

/// Mutegeki and Han 2020 layer-wise CNN-LSTM: 2 x [Conv1d k3 64, BN, ReLU] -> max pool 2 ->
/// LSTM(64) over the pooled sequence -> last step -> linear.
#[derive(Module, Debug)]
pub struct CnnLstmLw {
    conv1: Conv1d,
    bn1: BatchNorm,
    conv2: Conv1d,
    bn2: BatchNorm,
    lstm: Lstm,
    head: Linear,
}

impl CnnLstmLw {
    /// Filters per convolution.
    pub const FILTERS: usize = 64;
    /// Hidden size of the LSTM.
    pub const HIDDEN: usize = 64;

    /// A freshly initialised network for windows of `channels` channels.
    pub fn new(channels: usize, device: &Device) -> Self {
        let f = Self::FILTERS;
        CnnLstmLw {
            conv1: conv(channels, f, 3, 1, device),
            bn1: batch_norm(f, device),
            conv2: conv(f, f, 3, 1, device),
            bn2: batch_norm(f, device),
            lstm: lstm(f, Self::HIDDEN, device),
            head: LinearConfig::new(Self::HIDDEN, 2).init(device),
        }
    }
}

impl Network for CnnLstmLw {
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let x = x.swap_dims(1, 2); // [batch, channels, time]
        let x = relu(self.bn1.forward(self.conv1.forward(x)));
        let x = relu(self.bn2.forward(self.conv2.forward(x)));
        let x = pool2(x, true).swap_dims(1, 2); // [batch, time / 2, 64]
        self.head.forward(last_hidden(&self.lstm, x))
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let x = transpose(g, x, &[0, 2, 1]);
        let x = export_conv(g, &x, &self.conv1)?;
        let x = export_bn(g, &x, &self.bn1);
        let x = export_relu(g, &x);
        let x = export_conv(g, &x, &self.conv2)?;
        let x = export_bn(g, &x, &self.bn2);
        let x = export_relu(g, &x);
        let x = export_pool2(g, &x, true); // [batch, 64, time / 2]
        let x = transpose(g, &x, &[2, 0, 1]); // [time / 2, batch, 64]
        let h = export_lstm(g, &x, &self.lstm)?;
        export_linear(g, &h, &self.head, true)
    }
}

// ---------------------------------------------------------------------------------------------
// 5. transformer (TST)

/// One TST encoder layer (Zerveas et al. 2021, "BatchNorm" variant): post-norm self-attention and
/// feed-forward blocks, each normalised by BatchNorm over the model dimension.
#[derive(Module, Debug)]
pub struct EncoderLayer {
    wq: Linear,
    wk: Linear,
    wv: Linear,
    wo: Linear,
    bn1: BatchNorm,
    ff1: Linear,
    ff2: Linear,
    bn2: BatchNorm,
    dropout: Dropout,
    heads: usize,
}

impl EncoderLayer {
    fn new(d_model: usize, heads: usize, d_ff: usize, dropout: f64, device: &Device) -> Self {
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        EncoderLayer {
            wq: lin(d_model, d_model),
            wk: lin(d_model, d_model),
            wv: lin(d_model, d_model),
            wo: lin(d_model, d_model),
            bn1: batch_norm(d_model, device),
            ff1: lin(d_model, d_ff),
            ff2: lin(d_ff, d_model),
            bn2: batch_norm(d_model, device),
            dropout: DropoutConfig::new(dropout).init(),
            heads,
        }
    }

    /// BatchNorm of `[batch, time, d_model]` over d_model.
    fn norm(bn: &BatchNorm, x: Tensor<3>) -> Tensor<3> {
        bn.forward(x.swap_dims(1, 2)).swap_dims(1, 2)
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = x.dims();
        let (h, dk) = (self.heads, d / self.heads);
        let split = |y: Tensor<3>| y.reshape([b, t, h, dk]).swap_dims(1, 2); // [batch, heads, time, dk]
        let q = split(self.wq.forward(x.clone()));
        let k = split(self.wk.forward(x.clone()));
        let v = split(self.wv.forward(x.clone()));
        let scores = q.matmul(k.swap_dims(2, 3)).div_scalar((dk as f32).sqrt()); // [batch, heads, time, time]
        let att = softmax(scores, 3).matmul(v); // [batch, heads, time, dk]
        let att = self.wo.forward(att.swap_dims(1, 2).reshape([b, t, d])); // [batch, time, d_model]
        let x = Self::norm(&self.bn1, x + self.dropout.forward(att));
        let ff = self.ff2.forward(self.dropout.forward(gelu(self.ff1.forward(x.clone()))));
        Self::norm(&self.bn2, x + self.dropout.forward(ff))
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let [d, _] = self.wq.weight.dims();
        let (h, dk) = (self.heads as i64, (d / self.heads) as i64);
        let project = |g: &mut GraphBuilder, l: &Linear, perm: &[i64]| -> Result<String, ExportError> {
            let y = export_linear(g, x, l, false)?;
            let y = reshape(g, &y, &[0, 0, h, dk]); // [batch, time, heads, dk]
            Ok(transpose(g, &y, perm))
        };
        let q = project(g, &self.wq, &[0, 2, 1, 3])?; // [batch, heads, time, dk]
        let k = project(g, &self.wk, &[0, 2, 3, 1])?; // [batch, heads, dk, time]
        let v = project(g, &self.wv, &[0, 2, 1, 3])?;
        let scale = g.constant("sqrt_dk", &[], &[(dk as f32).sqrt()]);
        let s = g.node("MatMul", &[&q, &k], vec![]);
        let s = g.node("Div", &[&s, &scale], vec![]);
        let a = g.node("Softmax", &[&s], vec![attr_i("axis", -1)]);
        let a = g.node("MatMul", &[&a, &v], vec![]);
        let a = transpose(g, &a, &[0, 2, 1, 3]);
        let a = reshape(g, &a, &[0, 0, d as i64]);
        let a = export_linear(g, &a, &self.wo, false)?;
        let y = g.node("Add", &[x, &a], vec![]);
        let y = export_norm(g, &y, &self.bn1);
        let f = export_linear(g, &y, &self.ff1, false)?;
        let f = export_gelu(g, &f);
        let f = export_linear(g, &f, &self.ff2, false)?;
        let y = g.node("Add", &[&y, &f], vec![]);
        Ok(export_norm(g, &y, &self.bn2))
    }
}

fn export_norm(g: &mut GraphBuilder, x: &str, bn: &BatchNorm) -> String {
    let y = transpose(g, x, &[0, 2, 1]);
    let y = export_bn(g, &y, bn);
    transpose(g, &y, &[0, 2, 1])
}

/// Zerveas et al. 2021 time series transformer: linear embedding to d_model, scaled by
/// sqrt(d_model), plus a learnable positional encoding; encoder layers with BatchNorm; GELU;
/// flatten -> linear. `reconstruct` is the masked-value pre-training head.
#[derive(Module, Debug)]
pub struct Tst {
    embed: Linear,
    pos: Param<Tensor<2>>,
    layers: Vec<EncoderLayer>,
    dropout: Dropout,
    head: Linear,
    recon: Linear,
}

impl Tst {
    /// Model width.
    pub const D_MODEL: usize = 128;
    /// Attention heads.
    pub const HEADS: usize = 8;
    /// Encoder layers.
    pub const LAYERS: usize = 3;
    /// Feed-forward width.
    pub const D_FF: usize = 256;
    /// Dropout everywhere (Zerveas' default).
    pub const DROPOUT: f64 = 0.1;

    /// A freshly initialised network for windows `n x channels`.
    pub fn new(n: usize, channels: usize, device: &Device) -> Self {
        let d = Self::D_MODEL;
        Tst {
            embed: LinearConfig::new(channels, d).init(device),
            // Zerveas' learnable encoding starts uniform in [-0.02, 0.02].
            pos: Initializer::Uniform { min: -0.02, max: 0.02 }.init([n, d], device),
            layers: (0..Self::LAYERS).map(|_| EncoderLayer::new(d, Self::HEADS, Self::D_FF, Self::DROPOUT, device)).collect(),
            dropout: DropoutConfig::new(Self::DROPOUT).init(),
            head: LinearConfig::new(n * d, 2).init(device),
            recon: LinearConfig::new(d, channels).init(device),
        }
    }

    /// Encoder output `[batch, time, d_model]` after the final GELU.
    fn features(&self, x: Tensor<3>) -> Tensor<3> {
        let x = self.embed.forward(x).mul_scalar((Self::D_MODEL as f32).sqrt()); // [batch, time, d_model]
        let x = x + self.pos.val().unsqueeze_dim::<3>(0);
        let mut x = self.dropout.forward(x);
        for layer in &self.layers {
            x = layer.forward(x);
        }
        gelu(x)
    }

    /// Reconstruction `[batch, time, channels]` of (masked) windows, for pre-training.
    pub fn reconstruct(&self, x: Tensor<3>) -> Tensor<3> {
        self.recon.forward(self.dropout.forward(self.features(x)))
    }
}

impl Network for Tst {
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let x = self.dropout.forward(self.features(x));
        let [b, t, d] = x.dims();
        self.head.forward(x.reshape([b, t * d]))
    }

    fn export(&self, g: &mut GraphBuilder, x: &str) -> Result<String, ExportError> {
        let y = export_linear(g, x, &self.embed, false)?;
        let scale = g.constant("sqrt_d_model", &[], &[(Self::D_MODEL as f32).sqrt()]);
        let y = g.node("Mul", &[&y, &scale], vec![]);
        let pos = self.pos.val();
        let pos = g.constant("pos", &pos.dims(), &floats(pos));
        let mut y = g.node("Add", &[&y, &pos], vec![]);
        for layer in &self.layers {
            y = layer.export(g, &y)?;
        }
        let y = export_gelu(g, &y);
        let y = g.node("Flatten", &[&y], vec![attr_i("axis", 1)]);
        export_linear(g, &y, &self.head, true)
    }
}
