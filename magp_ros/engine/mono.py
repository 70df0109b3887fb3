"""Monocular shape prior: a small convolutional encoder-decoder (U-Net) that reads one image and
returns its depth up to scale.

The MAGP transformer's own depth from an image alone is barely better than a constant: on 120
validation scenes (magp_eval's 10^6 + j), per-image median aligned δ<1.25 is 0.550 for its first
pass, 0.511 for a constant and 0.514 for the mean training depth map (MODEL_CARD, "Monocular
shape prior"). Sixteen-pixel patch tokens trained mostly to carry metric inputs leave little
for perspective cues; a convolutional net at full resolution learns them (floors and tables
receding, box faces, occlusion edges) from the same synthetic scenes in about three and a half
hours on one core (10400 steps, in three resumed runs). It has no unit: the Reconstructor scales it to metric evidence (triangulated samples,
the network's depth) and uses it only where that evidence does not reach.

    net = load_mono()                                  # shipped weights, or None when absent
    rel = relative_depth(net, images)                  # (V, H, W) float32, median 1 per view
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from magp_ros.engine.tuning import TUNING
from magp_ros.weights import DEFAULT_MONO_WEIGHTS  # noqa: E402


@dataclass
class MonoConfig:
    widths: tuple = (16, 32, 64, 96, 128)   # channels per level; each level after the first halves the size
    width: int = 128                         # input width the net runs at; height follows the aspect

    def to_dict(self):
        return asdict(self)

    @staticmethod
    def from_dict(d):
        d = dict(d)
        if "widths" in d:
            d["widths"] = tuple(int(c) for c in d["widths"])
        return MonoConfig(**d)


def _conv(ci, co, stride=1):
    return nn.Sequential(nn.Conv2d(ci, co, 3, stride, 1, bias=False), nn.BatchNorm2d(co), nn.ReLU(inplace=True))


class MonoDepth(nn.Module):
    """(B,3,H,W) RGB in [0,1] -> (B,H,W) log depth up to an additive constant (a scale)."""

    def __init__(self, cfg: MonoConfig = MonoConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.encoder = nn.ModuleList(
            nn.Sequential(_conv(3 if i == 0 else w[i - 1], c, 1 if i == 0 else 2), _conv(c, c))
            for i, c in enumerate(w))
        self.decoder = nn.ModuleList(
            nn.Sequential(_conv(w[i] + w[i - 1], w[i - 1]), _conv(w[i - 1], w[i - 1]))
            for i in range(len(w) - 1, 0, -1))
        self.out = nn.Conv2d(w[0], 1, 3, 1, 1)

    def forward(self, x):
        skips = []
        for level in self.encoder:
            x = level(x)
            skips.append(x)                                   # (B, w[i], H/2^i, W/2^i)
        x = skips[-1]
        for k, level in enumerate(self.decoder):
            skip = skips[-2 - k]
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = level(torch.cat([x, skip], 1))
        return self.out(x)[:, 0]                              # (B, H, W)


def scale_free_loss(log_pred, log_gt):
    """Scale-invariant log-depth loss: the RMS of the log error after removing its per-image
    mean, plus the L1 of that error's gradients over three scales (sharp, consistent edges)."""
    e = log_pred - log_gt
    e = e - e.mean((1, 2), keepdim=True)
    loss = e.pow(2).mean((1, 2)).add(1e-8).sqrt().mean()
    for _ in range(3):
        loss = loss + 0.5 * ((e[:, :, 1:] - e[:, :, :-1]).abs().mean() + (e[:, 1:] - e[:, :-1]).abs().mean())
        e = F.avg_pool2d(e[:, None], 2)[:, 0]
    return loss


def model_size(cfg: MonoConfig, aspect):
    """(W, H) the net runs at for an image of width/height `aspect` (multiples of its stride)."""
    m = 2 ** (len(cfg.widths) - 1)
    w = max(m, int(round(cfg.width / m)) * m)
    return w, max(m, int(round(cfg.width / aspect / m)) * m)


def load_mono(path=None):
    """The shape prior from a safetensors file (default: shipped), in eval mode; None when the
    default file is absent. A given path that is missing or does not fit raises WeightsError."""
    from magp_ros.weights import load_state

    if path is None and not os.path.isfile(DEFAULT_MONO_WEIGHTS):
        return None
    state, cfg_d, _ = load_state(path or DEFAULT_MONO_WEIGHTS, lambda d: MonoDepth(MonoConfig.from_dict(d)),
                                 "monocular prior", "train it with `magp_train_mono`")
    net = MonoDepth(MonoConfig.from_dict(cfg_d))
    net.load_state_dict(state)
    # for inference: batch norm folded into its convolution, maps channels-last (2 views at
    # 128x96, one thread: 48 -> 33 ms; same outputs to 1e-5)
    return fold_batchnorm(net.eval()).to(memory_format=torch.channels_last)


@torch.no_grad()
def fold_batchnorm(net):
    """Each (Conv2d, BatchNorm2d) pair of `net` (in eval mode) as one Conv2d with a bias."""
    for m in net.modules():
        if isinstance(m, nn.Sequential) and len(m) >= 2 and isinstance(m[0], nn.Conv2d) \
                and isinstance(m[1], nn.BatchNorm2d):
            conv, bn = m[0], m[1]
            k = bn.weight / torch.sqrt(bn.running_var + bn.eps)            # (C_out,)
            bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                              conv.padding, bias=True)
            fused.weight.copy_(conv.weight * k[:, None, None, None])
            fused.bias.copy_((bias - bn.running_mean) * k + bn.bias)
            m[0], m[1] = fused, nn.Identity()
    return net


@torch.inference_mode()
def relative_depth(net, images):
    """V uint8 RGB images of one size (H,W,3) -> (V,H,W) float32 depth up to scale, each view's
    median 1 (the caller scales it to metric evidence)."""
    import cv2

    h0, w0 = images[0].shape[:2]
    w, h = model_size(net.cfg, w0 / h0)
    # point samples, as the training renders are (one ray per pixel at the net's size): area
    # averaging gives it smoother images than it was trained on
    interpolation = getattr(cv2, "INTER_" + TUNING.mono_resize.upper())
    x = np.stack([cv2.resize(im, (w, h), interpolation=interpolation) for im in images])
    x = torch.from_numpy(x).permute(0, 3, 1, 2).float().div_(255.0)            # (V,3,h,w) channels-last
    log_d = net(x.contiguous(memory_format=torch.channels_last))             # (V, h, w)
    log_d = log_d - log_d.flatten(1).median(1).values[:, None, None]
    log_d = F.interpolate(log_d[:, None], size=(h0, w0), mode="bilinear", align_corners=False)[:, 0]
    return torch.exp(log_d).numpy().astype(np.float32)
