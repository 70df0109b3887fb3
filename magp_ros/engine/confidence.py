"""Confidence of every output pixel, in one place.

The confidence c of a pixel is in the confidence head's terms: 1 - 1/c is the expected accuracy
exp(-10 |log(depth / true depth)|), so c = 2 means about a 7 % depth error, c = 10 about 1 %.
Where it comes from, per pixel:
- views without given depth and not composed with the shape prior: the network's head;
- views composed with the shape prior (sparse or no rig samples): the accuracy measured for
  the composition against the distance to the nearest sample (`composed_confidence`);
- views with given depth: the network's head at measured pixels, in the holes its error rate
  scaled by the measured ratio (`filled_confidence`)."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.rig.fill import SPARSE_FRACTION

# The network reads sparse samples as given depth and is as sure of its depth far from them as
# at them (validation, image+camera: its 1 - 1/confidence was 0.99 at every distance, while the
# composed depth's accuracy fell 0.95 -> 0.3; within a distance band it did not rank the
# error). So a view composed with the shape prior publishes the accuracy measured for the
# composition: exp(-10 |log error|) (what the confidence head is trained to predict, as
# 1 - 1/confidence) against the distance to the nearest sample, in the long side's fractions
# (validation scenes 10^6 + j, j < 120, image+camera, session 20's prior; flat beyond 0.125,
# where it measured 0.32-0.30), and PRIOR_ACCURACY where the prior's shape stands whole.
SAMPLE_ACCURACY = ((0.0, 0.95), (0.0125, 0.88), (0.035, 0.54), (0.075, 0.39), (0.125, 0.32),
                   (0.2, 0.32), (0.32, 0.30), (0.5, 0.30))


PRIOR_ACCURACY = 0.062


# With depth given, the network is as sure of its fill in the holes as of the measured pixels
# (validation, 40 scenes: 1 - 1/confidence 0.988 in the holes of realistic depth, whose
# measured accuracy is 0.635; 0.982 against 0.934 between sparse samples). Hole pixels keep its
# ranking with their predicted error rate 1/confidence times the measured ratio of the two
# error rates: (sparse input (< SPARSE_FRACTION valid), dense input with holes).
FILL_ERROR_FACTOR = (3.7, 30.0)


def filled_confidence(conf, valid):
    """Confidence (H,W) of a view given depth (valid: bool (H,W), where it was): the network's
    `conf` at the measured pixels, in the holes its error rate scaled by FILL_ERROR_FACTOR."""
    k = FILL_ERROR_FACTOR[0] if valid.mean() < SPARSE_FRACTION else FILL_ERROR_FACTOR[1]
    return np.where(valid, conf, np.maximum(np.float32(1.0), conf / np.float32(k))).astype(np.float32)


def sample_distance(samples):
    """Distance (H,W) of each pixel to the nearest sample (bool (H,W)), in pixels."""
    import cv2

    return cv2.distanceTransform((~samples).astype(np.uint8), cv2.DIST_L2, 3)


def composed_confidence(samples):
    """Confidence (H,W) of a view composed by `monocular_away_from_samples` (samples bool
    (H,W); none: the prior's shape whole), in the confidence head's terms: 1 / (1 - accuracy)."""
    if not samples.any():
        acc = np.full(samples.shape, PRIOR_ACCURACY, np.float32)
    else:
        knots, values = zip(*SAMPLE_ACCURACY)
        acc = np.interp(sample_distance(samples) / max(samples.shape), knots, values).astype(np.float32)
    return 1.0 / (1.0 - acc)
