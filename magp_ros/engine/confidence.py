"""Confidence of every output pixel, in one place.

The confidence c of a pixel is in the confidence head's terms: 1 - 1/c is the expected accuracy
exp(-10 |log(depth / true depth)|), so c = 2 means about a 7 % depth error, c = 10 about 1 %.
Where it comes from, per pixel:
- views without given depth and not composed with the shape prior: the network's head;
- views composed with the shape prior (sparse or no rig samples): the accuracy measured for
  the composition against the distance to the nearest sample (`composed_confidence`);
- views with given depth: the network's head at measured pixels, in the holes its error rate
  scaled by the measured ratio (`filled_confidence`);
- views whose metric scale is not reliable (`scale_reliable`): any of the above with its
  accuracy scaled down to at most a shape without its scale's (`unreliable_confidence`)."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.tuning import TUNING

def filled_confidence(conf, valid):
    """Confidence (H,W) of a view given depth (valid: bool (H,W), where it was): the network's
    `conf` at the measured pixels, in the holes its error rate scaled by TUNING.fill_error_factor."""
    k = TUNING.fill_error_factor[0] if valid.mean() < TUNING.fill_sparse_fraction else TUNING.fill_error_factor[1]
    return np.where(valid, conf, np.maximum(np.float32(1.0), conf / np.float32(k))).astype(np.float32)


def sample_distance(samples):
    """Distance (H,W) of each pixel to the nearest sample (bool (H,W)), in pixels."""
    import cv2

    return cv2.distanceTransform((~samples).astype(np.uint8), cv2.DIST_L2, 3)


def composed_confidence(samples, dist=None):
    """Confidence (H,W) of a view composed by `monocular_away_from_samples` (samples bool
    (H,W); none: the prior's shape whole), in the confidence head's terms: 1 / (1 - accuracy).
    dist: sample_distance(samples), when the caller has it."""
    if not samples.any():
        acc = np.full(samples.shape, TUNING.prior_accuracy, np.float32)
    else:
        knots, values = zip(*TUNING.sample_accuracy)
        dist = sample_distance(samples) if dist is None else dist
        acc = np.interp(dist / max(samples.shape), knots, values).astype(np.float32)
    return 1.0 / (1.0 - acc)


def unreliable_confidence(conf):
    """Confidence (H,W) of a view whose scale is not reliable: each pixel's accuracy 1 - 1/c
    times TUNING.prior_accuracy (a shape whose scale is unknown), so the view ranks its
    pixels as before but none claims more than that."""
    acc = (1.0 - 1.0 / np.maximum(conf, np.float32(1.0))) * np.float32(TUNING.prior_accuracy)
    return (1.0 / (1.0 - acc)).astype(np.float32)

