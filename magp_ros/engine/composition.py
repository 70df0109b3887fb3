"""Sparse metric samples composed with the monocular shape prior's depth."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.confidence import sample_distance
from magp_ros.engine.tuning import TUNING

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
    sigma = TUNING.scale_field_sigma * max(small)
    num, den = (cv2.GaussianBlur(cv2.resize(a, small, interpolation=cv2.INTER_AREA), (0, 0), sigma,
                                 borderType=cv2.BORDER_REFLECT) for a in (m * (lr - g), m))
    field = g + num / (den + TUNING.scale_field_floor * float(den.max()) + 1e-30)
    return cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR)


def monocular_away_from_samples(mono, full, samples, dist=None):
    """Depth (H,W) from `full` (a pass given sparse samples, bool (H,W)) and the monocular
    depth `mono` scaled to the samples by `local_scale_field`: near the samples `full`, which
    keeps them; farther out, where `full` can only extrapolate the nearest samples, the scaled
    monocular depth; a linear blend in log depth between TUNING.samples_reach's two distances.
    dist: sample_distance(samples), when the caller has it."""
    near, far = (r * max(mono.shape) for r in TUNING.samples_reach)
    dist = sample_distance(samples) if dist is None else dist
    wm = np.clip((dist - near) / (far - near), 0.0, 1.0)
    log_mono = np.log(np.maximum(mono, 1e-12)) + local_scale_field(mono, full, samples)
    return np.exp((1 - wm) * np.log(np.maximum(full, 1e-12)) + wm * log_mono).astype(np.float32)
