"""Depth prior: the given (sparse or holey) depth completed into a dense map, before the network.

The DPT head predicts a log-depth correction to this prior, so the prior sets the floor the
network has to beat. Two fills, chosen by how much of the view is measured:

- sparse input (random points, LiDAR lines; valid < `SPARSE_FRACTION`): piecewise-linear
  interpolation of *inverse* depth over a Delaunay triangulation of the samples. Inverse depth
  is linear in image coordinates on a plane, so this is exact on the floors, walls and box faces
  robots see; outside the samples' hull, nearest neighbour.
- dense input with holes (structured light, ToF): nearest-neighbour fill (OpenCV distance
  transform labels); linear interpolation across edge holes blends foreground and background.

Both return the distance to the nearest measured pixel too: the network's "how far is the
evidence" cue. numpy in, numpy out; works at any resolution (the Reconstructor fills at the
input resolution, training at the training resolution).
"""
from __future__ import annotations

import cv2
import numpy as np

SPARSE_FRACTION = 0.1


def nn_fill(depth, valid):
    """(filled (H,W) float32, distance to the nearest valid pixel (H,W) in pixels)."""
    src = np.where(valid, 0, 1).astype(np.uint8)
    dist, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # DIST_LABEL_PIXEL numbers the zero (valid) pixels 1..N in raster order
    vals = depth.reshape(-1)[np.flatnonzero(valid.reshape(-1))]
    return vals[labels - 1].astype(np.float32), dist.astype(np.float32)


def linear_inverse_fill(depth, valid, filled_nn):
    """Barycentric interpolation of 1/depth over the Delaunay triangles of the valid pixels;
    pixels outside the hull keep `filled_nn`."""
    from scipy.spatial import Delaunay

    v, u = np.nonzero(valid)
    if len(u) < 3:
        return filled_nn
    pts = np.stack([u, v], 1).astype(np.float64)
    try:
        tri = Delaunay(pts)
    except Exception:           # all samples collinear (one scan line): no triangles
        return filled_nn
    qv, qu = np.nonzero(~valid)
    q = np.stack([qu, qv], 1).astype(np.float64)
    s = tri.find_simplex(q)
    inside = s >= 0
    q, s, qu, qv = q[inside], s[inside], qu[inside], qv[inside]
    X = tri.transform[s, :2]
    b = np.einsum("nij,nj->ni", X, q - tri.transform[s, 2])
    bc = np.concatenate([b, 1 - b.sum(1, keepdims=True)], 1)
    inv = 1.0 / depth[v, u].astype(np.float64)
    val = (inv[tri.simplices[s]] * bc).sum(1)
    out = filled_nn.copy()
    ok = val > 0
    out[qv[ok], qu[ok]] = (1.0 / val[ok]).astype(np.float32)
    return out


def depth_prior(depth):
    """depth (H,W) metres, NaN or <= 0 invalid -> (prior (H,W) float32 metres, dist (H,W)
    pixels to the nearest measurement), or (None, None) when nothing is measured."""
    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    n = int(valid.sum())
    if n == 0:
        return None, None
    if n == valid.size:
        return d.copy(), np.zeros(d.shape, np.float32)
    filled, dist = nn_fill(np.where(valid, d, 0), valid)
    if n < SPARSE_FRACTION * valid.size:
        filled = linear_inverse_fill(d, valid, filled)
    return filled, dist
