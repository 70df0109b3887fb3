"""Sparse metric samples composed with the monocular shape prior's depth."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.confidence import sample_distance
from magp_ros.engine.tuning import TUNING


def prior_at_sample_scale(mono, full, samples):
    """`mono` (H,W) at one scale: the median ratio of `full` to it at the samples (bool (H,W))."""
    return (mono * np.float32(np.median(full[samples] / mono[samples]))).astype(np.float32)


def monocular_away_from_samples(mono, full, samples, dist=None):
    """Depth (H,W) from `full` (a pass given sparse samples, bool (H,W)) and the monocular
    depth `mono` at the samples' median ratio of `full` to it: near the samples `full`, which
    keeps them; farther out, where `full` can only extrapolate the nearest samples, the scaled
    monocular depth; a linear blend in log depth between TUNING.samples_reach's two distances.
    dist: sample_distance(samples), when the caller has it."""
    near, far = (r * max(mono.shape) for r in TUNING.samples_reach)
    dist = sample_distance(samples) if dist is None else dist
    wm = np.clip((dist - near) / (far - near), 0.0, 1.0)
    lr = np.log(np.maximum(full[samples], 1e-12) / np.maximum(mono[samples], 1e-12))
    log_mono = np.log(np.maximum(mono, 1e-12)) + np.float32(np.median(lr))
    return np.exp((1 - wm) * np.log(np.maximum(full, 1e-12)) + wm * log_mono).astype(np.float32)
