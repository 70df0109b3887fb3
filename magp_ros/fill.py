"""Depth prior: the given (sparse or holey) depth completed into a dense map, before the network.

The DPT head predicts a log-depth correction to this prior, so the prior sets the floor the
network has to beat. Two fills, chosen by how much of the view is measured:

- sparse input (random points, LiDAR lines; valid < `SPARSE_FRACTION`): piecewise-linear
  interpolation of *inverse* depth over a Delaunay triangulation of the samples. Inverse depth
  is linear in image coordinates on a plane, so this is exact on the floors, walls and box faces
  robots see; outside the samples' hull, nearest neighbour.
- dense input with holes (structured light, ToF): nearest-neighbour fill (OpenCV distance
  transform labels), except on a hole's rim (within `RIM_PX` pixels of a measurement along a
  row or column), which takes the farthest of the nearby measurements. Such sensors lose depth
  on the far side of depth edges (the emitter's shadow), beyond their range and on grazing
  surfaces: the missing surface is behind its surroundings, not in front. Linear interpolation
  across edge holes would blend foreground and background.

Both return the distance to the nearest measured pixel too: the network's "how far is the
evidence" cue. numpy in, numpy out; works at any resolution (the Reconstructor fills at the
input resolution, training at the training resolution).
"""
from __future__ import annotations

import cv2
import numpy as np

SPARSE_FRACTION = 0.1
RIM_PX = 3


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
    # rasterise: every pixel of every triangle's bounding box, kept where its barycentric
    # coordinates are >= 0 (a per-pixel find_simplex walk is ~10x slower)
    corners = pts[tri.simplices]                                              # (T,3,2)
    lo = np.floor(corners.min(1)).astype(np.int64)
    hi = np.ceil(corners.max(1)).astype(np.int64)
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    n = bw * bh
    if n.sum() > 16 * depth.size:   # sliver triangles at the hull: keep the memory bounded
        n = np.where(n > depth.size // 4, 0, n)
    tid = np.repeat(np.arange(len(n)), n)
    local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    qu = lo[tid, 0] + local % bw[tid]
    qv = lo[tid, 1] + local // bw[tid]
    keep = (qu < depth.shape[1]) & (qv < depth.shape[0])
    keep[keep] = ~valid[qv[keep], qu[keep]]
    tid, qu, qv = tid[keep], qu[keep], qv[keep]
    # barycentric coordinates by hand: scipy's `transform` calls LAPACK per triangle
    a, e0, e1 = corners[tid, 0], corners[tid, 1] - corners[tid, 0], corners[tid, 2] - corners[tid, 0]
    r = np.stack([qu, qv], 1) - a
    den = e0[:, 0] * e1[:, 1] - e1[:, 0] * e0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (r[:, 0] * e1[:, 1] - e1[:, 0] * r[:, 1]) / den
        l2 = (e0[:, 0] * r[:, 1] - r[:, 0] * e0[:, 1]) / den
    bc = np.stack([1 - l1 - l2, l1, l2], 1)
    inside = (bc >= -1e-9).all(1) & (den != 0)
    s, qu, qv, bc = tid[inside], qu[inside], qv[inside], bc[inside]
    inv = 1.0 / depth[v, u].astype(np.float64)
    val = (inv[tri.simplices[s]] * bc).sum(1)
    out = filled_nn.copy()
    ok = val > 0
    out[qv[ok], qu[ok]] = (1.0 / val[ok]).astype(np.float32)
    return out


def _nearest_along(valid, axis, reverse):
    """Index of the nearest valid pixel before each pixel along rows (axis 1) or columns
    (axis 0), looking backwards (or forwards if `reverse`); -1 where there is none."""
    v = valid if axis == 1 else valid.T
    if reverse:
        v = v[:, ::-1]
    idx = np.maximum.accumulate(np.where(v, np.arange(v.shape[1])[None], -1), axis=1)
    if reverse:
        idx = np.where(idx >= 0, v.shape[1] - 1 - idx, -1)[:, ::-1]
    return idx if axis == 1 else idx.T


def rim_fill(depth, valid, filled_nn, rim_px=RIM_PX):
    """Hole pixels within rim_px of a measurement along a row or column take the farthest of
    the nearest measurements left, right, above and below that are about as close as the
    nearest one; the rest keep `filled_nn`."""
    h, w = depth.shape
    rows, cols = np.indices((h, w))
    vals, dists = [], []
    for axis in (1, 0):
        for reverse in (False, True):
            idx = _nearest_along(valid, axis, reverse)
            ok = idx >= 0
            src = np.clip(idx, 0, (w if axis == 1 else h) - 1)
            val = depth[rows, src] if axis == 1 else depth[src, cols]
            vals.append(np.where(ok, val, -np.inf))
            dists.append(np.where(ok, np.abs((cols if axis == 1 else rows) - idx), np.iinfo(np.int32).max))
    vals, dists = np.stack(vals), np.stack(dists)
    dmin = dists.min(0)
    near = dists <= 2 * dmin[None] + 2
    far = np.where(near, vals, -np.inf).max(0)
    rim = ~valid & (dmin <= rim_px) & np.isfinite(far)
    return np.where(rim, far, filled_nn).astype(np.float32)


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
    else:
        filled = rim_fill(np.where(valid, d, 0), valid, filled)
    return filled, dist
