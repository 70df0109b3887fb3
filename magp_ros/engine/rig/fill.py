"""Depth prior: the given (sparse or holey) depth completed into a dense map, before the network.

A view given depth returns this prior as its depth (the network's correction of it did not
earn its place off the training renderer: doc/ablation.md); for the rig's samples
(triangulated, stereo-matched, carried from a depth view) the DPT head predicts a log-depth
correction to it. Two fills, chosen by how much of the view is measured:

- sparse input (random points, LiDAR lines; valid < `TUNING.fill_sparse_fraction`): piecewise-linear
  interpolation of *inverse* depth over a Delaunay triangulation of the samples. Inverse depth
  is linear in image coordinates on a plane, so this is exact on the floors, walls and box faces
  robots see. A triangle whose samples differ in depth by more than
  `TUNING.fill_max_triangle_ratio` spans a depth edge (an object before the wall): instead of
  a blend of both surfaces, each of its pixels takes one sample's depth, the sample whose colour
  is nearest the pixel's when the image is given (a view given depth), else the nearest one (the
  rig's samples, whose prior the network was trained to correct). Outside the samples' hull,
  nearest neighbour.
- dense input with holes (structured light, ToF): nearest-neighbour fill (OpenCV distance
  transform labels). Linear interpolation across edge holes would blend foreground and
  background. (Taking the farther of the nearby measurements on a hole's rim, as a projector's
  shadow suggests, helped only on the training renderer's own sensor model and was removed:
  doc/ablation.md.)

Both return the distance to the nearest measured pixel too: the network's "how far is the
evidence" cue. numpy in, numpy out; works at any resolution (the Reconstructor fills at the
input resolution, training at the training resolution).
"""
from __future__ import annotations

import cv2
import numpy as np

from magp_ros.engine.tuning import TUNING


def nn_fill(depth, valid):
    """(filled (H,W) float32, distance to the nearest valid pixel (H,W) in pixels)."""
    valid = np.ascontiguousarray(valid, dtype=bool)
    src = np.logical_not(valid).view(np.uint8)
    dist, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # DIST_LABEL_PIXEL numbers the zero (valid) pixels 1..N in raster order; label 0 is unused
    vals = np.concatenate([np.zeros(1, np.float32), np.asarray(depth)[valid].astype(np.float32)])
    return np.take(vals, labels), dist.astype(np.float32, copy=False)


def linear_inverse_fill(depth, valid, filled_nn, max_ratio=None, image=None):
    """Barycentric interpolation of 1/depth over the Delaunay triangles of the valid pixels
    whose far/near depth ratio is at most `max_ratio` (None: TUNING.fill_max_triangle_ratio).
    A pixel of another triangle (one spanning a depth edge) takes the depth of the vertex
    whose colour in `image` (H,W,3) is nearest its own, or keeps `filled_nn` without an image;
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
    # rasterise by spans: the vertices are integer pixels, so each barycentric numerator is an
    # integer affine function of (u, v), and a triangle row's inside pixels (all three >= 0,
    # the exact form of the former float test bc >= -1e-9) are one span found by integer
    # division. Pixels come in bounding-box scan order, as when every pixel of the bounding
    # boxes was tested (3x the image on sparse input); a find_simplex walk is slower still.
    max_ratio = TUNING.fill_max_triangle_ratio if max_ratio is None else max_ratio
    zt = depth[v, u].astype(np.float64)[tri.simplices]                        # (T,3)
    smooth = zt.max(1) <= max_ratio * zt.min(1)                               # no depth edge inside
    corners = pts[tri.simplices]                                              # (T,3,2)
    lo = np.floor(corners.min(1)).astype(np.int64)
    hi = np.ceil(corners.max(1)).astype(np.int64)
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    n = bw * bh
    if n.sum() > 16 * depth.size:   # sliver triangles at the hull: as before, left to NN
        n = np.where(n > depth.size // 4, 0, n)
    c = corners.astype(np.int64)
    a, e0, e1 = c[:, 0], c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    den = e0[:, 0] * e1[:, 1] - e1[:, 0] * e0[:, 1]
    t_ok = np.flatnonzero((n > 0) & (den != 0) & (smooth | (image is not None)))
    # one entry per (triangle, bounding-box row)
    rows = bh[t_ok]
    rt = np.repeat(t_ok, rows)
    y = lo[rt, 1] + np.arange(int(rows.sum())) - np.repeat(np.cumsum(rows) - rows, rows)
    sg = np.sign(den[rt])
    ax, ay = a[rt, 0], a[rt, 1]
    e0x, e0y, e1x, e1y = e0[rt, 0], e0[rt, 1], e1[rt, 0], e1[rt, 1]
    ry = y - ay
    # sg * numerator_i = A_i * u + B_i >= 0 for l1 = n1 / den, l2 = n2 / den, 1 - l1 - l2
    A1, B1 = sg * e1y, sg * (-ax * e1y - e1x * ry)
    A2, B2 = -sg * e0y, sg * (e0x * ry + ax * e0y)
    A0, B0 = -(A1 + A2), sg * den[rt] - B1 - B2
    xl, xr = lo[rt, 0], hi[rt, 0]
    for A, B in ((A1, B1), (A2, B2), (A0, B0)):
        q = np.floor_divide(B, np.where(A == 0, 1, np.abs(A)))
        xl = np.where(A > 0, np.maximum(xl, -q), xl)
        xr = np.where(A < 0, np.minimum(xr, q), xr)
        xr = np.where((A == 0) & (B < 0), xl - 1, xr)
    span = np.maximum(xr - xl + 1, 0)
    # along a span 1/depth is affine in u: val = c0 + c1 u, from the barycentric numerators at
    # the span's row (exact integers) divided by the triangle's doubled area
    inv = (1.0 / depth[v, u].astype(np.float64))[tri.simplices]             # (T,3)
    g1, g2 = inv[rt, 1] - inv[rt, 0], inv[rt, 2] - inv[rt, 0]
    d = den[rt].astype(np.float64)
    c1 = (g1 * e1y - g2 * e0y) / d
    c0 = inv[rt, 0] + (g2 * (e0x * ry) - g1 * (e1x * ry)) / d - c1 * ax
    w = depth.shape[1]
    pr = np.repeat(np.arange(len(span)), span)
    qu = xl[pr] + np.arange(int(span.sum())) - np.repeat(np.cumsum(span) - span, span)
    idx = y[pr] * w + qu
    val = c0[pr] + c1[pr] * qu
    if image is not None:
        # across a depth edge a blend belongs to neither surface; the pixel is on the side of
        # the vertex that looks like it
        edge = np.flatnonzero(~smooth[rt[pr]])
        if len(edge):
            rgb = np.asarray(image, np.float32).reshape(-1, 3)
            s = rt[pr[edge]]
            corner = tri.simplices[s]                                         # (E,3) sample indices
            diff = rgb[v[corner] * w + u[corner]] - rgb[idx[edge]][:, None]
            pick = np.einsum("ekc,ekc->ek", diff, diff).argmin(1)
            val[edge] = inv[s, pick]
    out = filled_nn.copy()
    flat = out.reshape(-1)
    ok = val > 0
    flat[idx[ok]] = (1.0 / val[ok]).astype(np.float32)
    flat[valid.reshape(-1)] = filled_nn[valid]       # measured pixels stay as measured
    return out


def depth_prior(depth, image=None):
    """depth (H,W) metres, NaN or <= 0 invalid -> (prior (H,W) float32 metres, dist (H,W)
    pixels to the nearest measurement), or (None, None) when nothing is measured. image: the
    view's (H,W,3) colours, which decide the side of a depth edge in sparse input (None: the
    nearest sample's, as the network was trained)."""
    d = np.asarray(depth, np.float32)
    valid = (d > 0) & (d < np.inf)                  # finite and > 0 (NaN fails both)
    n = np.count_nonzero(valid)
    if n == 0:
        return None, None
    if n == valid.size:
        return d.copy(), np.zeros(d.shape, np.float32)
    # the fills read depth only where it is valid: no need to zero the holes first
    filled, dist = nn_fill(d, valid)
    if n < TUNING.fill_sparse_fraction * valid.size:
        filled = linear_inverse_fill(d, valid, filled, image=image)
    return filled, dist
