"""Sparse metric samples composed with the monocular shape prior's depth."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.confidence import sample_distance

SCALE_FIELD_SIGMA = 0.04   # of the image's long side: the reach of one sample's local scale


SCALE_FIELD_FLOOR = 1e-3   # sample weight (of its densest) below which the median scale takes over


SAMPLES_REACH = (0.1, 0.15)  # of the long side: the pass given the samples counts to this distance


NEAR_MONO_WEIGHT = 0.5     # near the samples: this share (in log depth) is the scaled monocular depth,


NEAR_MONO_RAMP = 0.05      # from this distance (of the long side); it rises from 0 at a sample
# (validation scenes 10^6 + j, j < 120, image+camera: the near share 0 -> 0.5 took delta<1.25
#  0.712 -> 0.717, but delta<1.03 0.459 -> 0.443 (the prior is coarser than the samples it is
#  scaled to); ramped in over 0.05, 0.716 and 0.457. A wider field, sigma 0.08, added +0.004
#  on validation but cost the room bag 0.022, so it stays 0.04)


def prior_at_sample_scale(mono, full, samples):
    """`mono` (H,W) at one scale: the median ratio of `full` to it at the samples (bool (H,W))."""
    return (mono * np.float32(np.median(full[samples] / mono[samples]))).astype(np.float32)


def local_scale_field(mono, full, samples):
    """log of the factor (H,W) that takes depth `mono` to `full` at the sample pixels
    (bool (H,W)): each pixel's Gaussian-weighted mean log ratio of the samples around it,
    their median far from every sample."""
    import cv2

    h, w = mono.shape
    lr = np.log(np.maximum(full, 1e-12) / np.maximum(mono, 1e-12)).astype(np.float32)
    g = float(np.median(lr[samples]))
    m = samples.astype(np.float32)
    # the field is smooth: built at up to 1/4 of the resolution (area sums keep the weights)
    f = max(1, int(max(h, w) // 160))
    small = (max(1, w // f), max(1, h // f))
    sigma = SCALE_FIELD_SIGMA * max(small)
    num, den = (cv2.GaussianBlur(cv2.resize(a, small, interpolation=cv2.INTER_AREA), (0, 0), sigma,
                                 borderType=cv2.BORDER_REFLECT) for a in (m * (lr - g), m))
    field = g + num / (den + SCALE_FIELD_FLOOR * float(den.max()) + 1e-30)
    return cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR)


def monocular_away_from_samples(mono, full, samples):
    """Depth (H,W) from `full` (a pass given sparse samples, bool (H,W)) and the monocular
    depth `mono` scaled to the samples by `local_scale_field`. Near the samples, where `full`
    interpolates between them as every view that sees them does, the two are averaged in log
    depth (NEAR_MONO_WEIGHT, from NEAR_MONO_RAMP on; at the samples `full` alone, which keeps
    them): their errors differ, so the mean is better than either. Farther out, where `full`
    can only extrapolate the nearest samples, the scaled monocular depth alone; a linear blend
    between SAMPLES_REACH's two distances."""
    near, far = (r * max(mono.shape) for r in SAMPLES_REACH)
    dist = sample_distance(samples)
    wm = (NEAR_MONO_WEIGHT * np.clip(dist / (NEAR_MONO_RAMP * max(mono.shape)), 0.0, 1.0)
          + (1 - NEAR_MONO_WEIGHT) * np.clip((dist - near) / (far - near), 0.0, 1.0))
    log_mono = np.log(np.maximum(mono, 1e-12)) + local_scale_field(mono, full, samples)
    return np.exp((1 - wm) * np.log(np.maximum(full, 1e-12)) + wm * log_mono).astype(np.float32)
