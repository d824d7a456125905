#!/usr/bin/env python3
"""Seconds per training epoch in PyTorch (CPU) of the networks diverwatch trains in Rust.

Each network is rebuilt layer for layer after models/nn/src/nets.rs (classifiers) and
models/lifter/src/net.rs (lifter), and one epoch is the loop of models/nn/src/train.rs `fit` /
`pretrain` and models/lifter/src/train.rs `train`: shuffle, then per batch (batches under 2
skipped) forward, loss, reading the loss, backward, Adam step. The validation pass that follows
each Rust epoch is not timed. `diverwatch bench-train` times the same loop on the burn side, so the
two sets of seconds can go side by side.

The data are synthetic random tensors (fixed seed) of the training shapes: windows
`[windows, n, channels]` (time-major, as `batch_tensor` builds them) with random 0/1 labels, and
lifter clips `[clips, 27, 12, 2]` with targets `[clips, 12, 3]`. The time of an epoch does not
depend on the values, only on the shapes.

`params` counts trainable parameters; burn's `Module::num_params` also counts BatchNorm's running
mean and variance, hence the second figure `params_incl_bn_stats`.

    python scripts/torch_epoch.py --models cnn_cw,lifter128 --epochs 3 --threads 2 --json
"""

import argparse
import json
import math
import os
import re
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

# TrainOptions::default() (models/src/lib.rs) and burn's AdamConfig defaults.
BATCH, LR, WEIGHT_DECAY, ADAM_EPS = 32, 1e-3, 1e-4, 1e-5
# LiftTrainOptions::default() (models/lifter/src/train.rs); Adam without weight decay.
LIFT_BATCH, LIFT_LR_DECAY = 256, 0.95
# Pre-training masks (train.rs `pretrain`).
MASK_RATIO, MASK_MEAN_RUN = 0.15, 3.0
# services/core/src/layout.rs: 12 joints, root = left hip; the lifter's receptive field.
JOINTS, ROOT, FRAMES = 12, 6, 27

CLASSIFIERS = ["cnn", "cnn_cw", "cnn_lstm_dn", "cnn_lstm_lw", "transformer"]
DEFAULT_MODELS = ["cnn_cw", "cnn_lstm_dn", "cnn_lstm_lw", "transformer", "cnn", "lifter128", "lifter1024"]
LIFTER = re.compile(r"lifter(\d+)(?:-(centred|centered|causal))?$")


def conv(cin, cout, k, groups=1):
    """nets.rs `conv`: "same" padding for an odd kernel, with bias."""
    return nn.Conv1d(cin, cout, k, padding=k // 2, groups=groups)


def bn(f):
    return nn.BatchNorm1d(f, eps=1e-5, momentum=0.1)


class Cnn(nn.Module):
    def __init__(self, channels, f=64):
        super().__init__()
        self.conv1, self.bn1 = conv(channels, f, 3), bn(f)
        self.conv2, self.bn2 = conv(f, f, 3), bn(f)
        self.dropout = nn.Dropout(0.2)  # one module used twice, as in burn
        self.head = nn.Linear(f, 2)

    def forward(self, x):
        x = x.transpose(1, 2)  # [batch, channels, time]
        x = self.dropout(F.relu(self.bn1(self.conv1(x))))
        x = self.dropout(F.relu(self.bn2(self.conv2(x))))
        return self.head(x.mean(2))


class CnnCw(nn.Module):
    def __init__(self, n, channels, maps1=10, maps2=5, hidden=64):
        super().__init__()
        m1, m2 = channels * maps1, channels * maps2
        self.conv1, self.bn1 = conv(channels, m1, 5, channels), bn(m1)
        self.conv2, self.bn2 = conv(m1, m2, 5, channels), bn(m2)
        self.fc = nn.Linear(m2 * (n // 2 // 2), hidden)
        self.dropout = nn.Dropout(0.5)
        self.head = nn.Linear(hidden, 2)

    def forward(self, x):
        x = x.transpose(1, 2)
        # Floor-mode pooling drops an odd last step, as burn's `pool2`.
        x = F.avg_pool1d(F.relu(self.bn1(self.conv1(x))), 2)
        x = F.avg_pool1d(F.relu(self.bn2(self.conv2(x))), 2)
        x = self.dropout(F.relu(self.fc(x.flatten(1))))  # channel-major flatten
        return self.head(x)


class CnnLstmDn(nn.Module):
    def __init__(self, channels, filters=32, hidden=128):
        super().__init__()
        self.conv, self.bn = conv(channels, filters, 3), bn(filters)
        # torch's LSTM has b_ih and b_hh per gate, like burn's input and hidden transforms.
        self.lstm = nn.LSTM(channels, hidden, batch_first=True)
        self.head = nn.Linear(filters + hidden, 2)

    def forward(self, x):
        c = F.relu(self.bn(self.conv(x.transpose(1, 2)))).amax(2)  # global max pool
        _, (h, _) = self.lstm(x)  # over the raw time-major input
        return self.head(torch.cat([c, h[-1]], 1))


class CnnLstmLw(nn.Module):
    def __init__(self, channels, f=64, hidden=64):
        super().__init__()
        self.conv1, self.bn1 = conv(channels, f, 3), bn(f)
        self.conv2, self.bn2 = conv(f, f, 3), bn(f)
        self.lstm = nn.LSTM(f, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 2)

    def forward(self, x):
        x = x.transpose(1, 2)
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.max_pool1d(x, 2).transpose(1, 2)  # [batch, time / 2, 64]
        _, (h, _) = self.lstm(x)
        return self.head(h[-1])


class EncoderLayer(nn.Module):
    """Post-norm TST layer with BatchNorm. Attention written out op by op as burn computes it
    (separate q/k/v/o projections, no dropout on the attention weights)."""

    def __init__(self, d, heads, d_ff, p):
        super().__init__()
        self.wq, self.wk, self.wv, self.wo = (nn.Linear(d, d) for _ in range(4))
        self.bn1, self.bn2 = bn(d), bn(d)
        self.ff1, self.ff2 = nn.Linear(d, d_ff), nn.Linear(d_ff, d)
        self.dropout = nn.Dropout(p)
        self.heads = heads

    @staticmethod
    def norm(b, x):  # BatchNorm of [batch, time, d] over d
        return b(x.transpose(1, 2)).transpose(1, 2)

    def forward(self, x):
        b, t, d = x.shape
        h, dk = self.heads, d // self.heads

        def split(y):
            return y.reshape(b, t, h, dk).transpose(1, 2)  # [batch, heads, time, dk]

        q, k, v = split(self.wq(x)), split(self.wk(x)), split(self.wv(x))
        att = torch.softmax(q @ k.transpose(2, 3) / math.sqrt(dk), 3) @ v
        att = self.wo(att.transpose(1, 2).reshape(b, t, d))
        x = self.norm(self.bn1, x + self.dropout(att))
        ff = self.ff2(self.dropout(F.gelu(self.ff1(x))))  # exact (erf) GELU, as burn
        return self.norm(self.bn2, x + self.dropout(ff))


class Tst(nn.Module):
    D_MODEL, HEADS, LAYERS, D_FF, DROPOUT = 128, 8, 3, 256, 0.1

    def __init__(self, n, channels):
        super().__init__()
        d = self.D_MODEL
        self.embed = nn.Linear(channels, d)
        self.pos = nn.Parameter(torch.empty(n, d).uniform_(-0.02, 0.02))
        self.layers = nn.ModuleList(EncoderLayer(d, self.HEADS, self.D_FF, self.DROPOUT) for _ in range(self.LAYERS))
        self.dropout = nn.Dropout(self.DROPOUT)
        self.head = nn.Linear(n * d, 2)
        self.recon = nn.Linear(d, channels)  # pre-training head; part of the module in burn too

    def features(self, x):
        x = self.dropout(self.embed(x) * math.sqrt(self.D_MODEL) + self.pos)
        for layer in self.layers:
            x = layer(x)
        return F.gelu(x)

    def reconstruct(self, x):
        return self.recon(self.dropout(self.features(x)))

    def forward(self, x):
        return self.head(self.dropout(self.features(x)).flatten(1))


class Tcn(nn.Module):
    """VideoPose3D lifter in its strided form (lifter/src/net.rs): convs without bias except the
    last, stride = kernel, no padding; dropout after every ReLU."""

    def __init__(self, channels, causal=False, width=3, blocks=2, p=0.25):
        super().__init__()
        c = channels
        self.expand, self.bn_expand = nn.Conv1d(JOINTS * 2, c, width, stride=width, bias=False), bn(c)
        self.blocks = nn.ModuleList(
            nn.ModuleDict(
                {
                    "conv": nn.Conv1d(c, c, width, stride=width, bias=False),
                    "bn": bn(c),
                    "pointwise": nn.Conv1d(c, c, 1, bias=False),
                    "bn_pointwise": bn(c),
                }
            )
            for _ in range(blocks)
        )
        self.shrink = nn.Conv1d(c, JOINTS * 3, 1)
        self.dropout = nn.Dropout(p)
        self.width, self.offset = width, width - 1 if causal else width // 2

    def forward(self, x):  # [b, 27, 12, 2] -> [b, 12, 3]
        b, t, j, d = x.shape
        x = x.reshape(b, t, j * d).transpose(1, 2)  # [b, 24, 27]
        x = self.dropout(F.relu(self.bn_expand(self.expand(x))))
        for blk in self.blocks:
            _, c, n = x.shape
            res = x.reshape(b, c, n // self.width, self.width)[..., self.offset]
            y = self.dropout(F.relu(blk["bn"](blk["conv"](x))))
            x = res + self.dropout(F.relu(blk["bn_pointwise"](blk["pointwise"](y))))
        return self.shrink(x).reshape(b, JOINTS, 3)


def geometric_mask(b, n, c):
    """train.rs `geometric_mask` for b windows at once: per (window, channel) alternating masked /
    unmasked runs of geometric lengths, mean 3 masked. Vectorised over windows and channels so that
    the mask costs no more here than in Rust; same law, not the same random stream."""
    p_masked = 1.0 / MASK_MEAN_RUN
    p_unmasked = p_masked * MASK_RATIO / (1.0 - MASK_RATIO)
    masked = torch.rand(b, c) < MASK_RATIO
    mask = torch.empty(b, n, c)
    for t in range(n):
        mask[:, t] = masked
        leave = torch.where(masked, p_masked, p_unmasked)
        masked ^= torch.rand(b, c) < leave
    return mask


def batches(count, size):
    # Shuffled each epoch, batches under 2 skipped (no batch statistics), as in the Rust loops.
    return [idx for idx in torch.randperm(count).split(size) if len(idx) >= 2]


def timed(epoch):
    t0 = time.perf_counter()
    epoch()
    return time.perf_counter() - t0


def fit_epoch(model, opt, x, y, weights):
    for idx in batches(len(x), BATCH):
        loss = F.cross_entropy(model(x[idx]), y[idx], weight=weights)  # weighted mean, like fit's
        loss.item()  # Rust reads the loss every batch too
        opt.zero_grad(set_to_none=True)  # unused heads keep no gradient, so Adam skips them
        loss.backward()
        opt.step()


def pretrain_epoch(model, opt, x):
    _, n, c = x.shape
    for idx in batches(len(x), BATCH):
        m = geometric_mask(len(idx), n, c)
        count = m.sum().item()
        if count == 0:
            continue
        xb = x[idx]
        err = (model.reconstruct(xb * (1 - m)) - xb) * m  # masked values zeroed, scored alone
        loss = err.pow(2).sum() / count
        loss.item()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


def mpjpe(pred, target):
    """lifter train.rs `training_loss` with motion_weight 0: MPJPE of root-relative poses."""
    pred = pred - pred[:, ROOT : ROOT + 1]
    return ((pred - target).pow(2).sum(2) + 1e-12).sqrt().mean()


def lift_epoch(model, opt, x, y):
    for idx in batches(len(x), LIFT_BATCH):
        loss = mpjpe(model(x[idx]), y[idx])
        loss.item()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


def adam(model, weight_decay):
    # torch's weight_decay adds L2 to the gradient, as burn's WeightDecayConfig does.
    return torch.optim.Adam(model.parameters(), lr=LR, eps=ADAM_EPS, weight_decay=weight_decay)


def counts(model):
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    stats = sum(m.running_mean.numel() + m.running_var.numel() for m in model.modules() if isinstance(m, nn.BatchNorm1d))
    return trainable, trainable + stats


def run_model(name, args, data):
    """Yields (phase, model, epoch seconds) for one model name."""
    torch.manual_seed(args.seed)  # same weights and draws whatever --models order
    lifter = LIFTER.match(name)
    if lifter:
        model = Tcn(int(lifter.group(1)), causal=lifter.group(2) == "causal").train()
        x, y = data["clips"]
        opt = adam(model, 0.0)
        seconds = []
        for _ in range(args.epochs):
            seconds.append(timed(lambda: lift_epoch(model, opt, x, y)))
            for g in opt.param_groups:  # VideoPose3D's per-epoch decay, outside the batch loop
                g["lr"] *= LIFT_LR_DECAY
        yield "train", model, seconds
        return
    x, y, weights = data["windows"]
    n, c = args.n, args.channels
    model = {
        "cnn": lambda: Cnn(c),
        "cnn_cw": lambda: CnnCw(n, c),
        "cnn_lstm_dn": lambda: CnnLstmDn(c),
        "cnn_lstm_lw": lambda: CnnLstmLw(c),
        "transformer": lambda: Tst(n, c),
    }[name]().train()
    if name == "transformer":
        opt = adam(model, WEIGHT_DECAY)
        yield "pretrain", model, [timed(lambda: pretrain_epoch(model, opt, x)) for _ in range(args.epochs)]
    opt = adam(model, WEIGHT_DECAY)  # fine-tuning starts a fresh optimiser, as in Rust
    yield "train", model, [timed(lambda: fit_epoch(model, opt, x, y, weights)) for _ in range(args.epochs)]


def model_list(text):
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in CLASSIFIERS and not (LIFTER.match(s) and int(LIFTER.match(s).group(1)) > 0)]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown model(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(CLASSIFIERS)}, "
            "lifter<channels> (e.g. lifter128, lifter1024) with an optional -causal or -centred"
        )
    return names


def positive(text):
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=model_list, default=DEFAULT_MODELS, help="comma-separated (default: %(default)s)")
    ap.add_argument("--windows", type=positive, default=4096, help="classifier training windows")
    ap.add_argument("--clips", type=positive, default=4096, help="lifter training clips")
    ap.add_argument("--n", type=positive, default=50, help="window length (cnn_cw needs >= 4)")
    ap.add_argument("--channels", type=positive, default=33, help="window channels")
    ap.add_argument("--epochs", type=positive, default=3, help="timed epochs per model (per phase)")
    ap.add_argument("--threads", type=positive, default=os.cpu_count(), help="torch threads (default: all CPUs)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="one JSON object per line on stdout (the table goes to stderr)")
    args = ap.parse_args()
    if args.n < 4:
        ap.error("--n must be at least 4 (cnn_cw pools twice)")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    x = torch.randn(args.windows, args.n, args.channels)
    labels = torch.randint(0, 2, (args.windows,))
    ones = labels.sum().item()
    zeros = args.windows - ones
    # WindowSet::class_weights, which the CLI trains with.
    w = [args.windows / (2 * zeros), args.windows / (2 * ones)] if ones and zeros else [1.0, 1.0]
    clips = torch.randn(args.clips, FRAMES, JOINTS, 2)
    targets = torch.randn(args.clips, JOINTS, 3)
    targets = targets - targets[:, ROOT : ROOT + 1]  # root-relative, as the ClipSet targets
    data = {"windows": (x, labels, torch.tensor(w)), "clips": (clips, targets)}

    for name in args.models:
        for phase, model, seconds in run_model(name, args, data):
            params, with_stats = counts(model)
            median = statistics.median(seconds)
            lifter = LIFTER.match(name) is not None
            line = (
                f"{name:<18} {params:>9} params ({with_stats} with BN stats)  {phase:<8} "
                f"{median:8.3f} s/epoch median  [{', '.join(f'{s:.3f}' for s in seconds)}]"
            )
            if not args.json:
                print(line, flush=True)
                continue
            print(line, file=sys.stderr, flush=True)
            record = {
                "framework": "pytorch",
                "version": torch.__version__,
                "threads": args.threads,
                "model": name,
                "phase": phase,
                "params": params,
                "params_incl_bn_stats": with_stats,
                **({"clips": args.clips} if lifter else {"windows": args.windows, "n": args.n, "channels": args.channels}),
                "batch": LIFT_BATCH if lifter else BATCH,
                "epoch_seconds": seconds,
                "median_seconds": median,
            }
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
