"""Accuracy of depth, points and poses against ground truth: what magp_eval and the replay's
--eval report (definitions in magp_ros.training.eval)."""
from __future__ import annotations

import math

import numpy as np

from magp_ros.engine.geometry import backproject


def depth_metrics(pred, gt, mask=None):
    """Abs (m), AbsRel, delta<1.03, delta<1.25 over pixels where mask (and gt > 0, both finite).
    Returns dict with those keys and n (pixel count); NaN figures when no pixel counts."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    ok = np.isfinite(gt) & (gt > 0) & np.isfinite(pred)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    n = int(ok.sum())
    if n == 0:
        return {"abs": math.nan, "absrel": math.nan, "d1.03": math.nan, "d1.25": math.nan, "n": 0}
    p, g = pred[ok], gt[ok]
    err = np.abs(p - g)
    with np.errstate(divide="ignore"):
        ratio = np.maximum(p / g, g / np.maximum(p, 1e-12))
    ratio[p <= 0] = np.inf
    return {"abs": float(err.mean()), "absrel": float((err / g).mean()),
            "d1.03": float((ratio < 1.03).mean()), "d1.25": float((ratio < 1.25).mean()), "n": n}


def point_metrics(pred, gt, centres, mask=None):
    """3D point metrics. pred, gt (..., 3) world points; centres (..., 3) the gt camera centre
    of each point (broadcastable); e = |pred - gt|, r = |gt - centre|.
    Abs = mean e (m), AbsRel = mean e / r, delta<t = fraction with e / r < t - 1."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    e = np.linalg.norm(pred - gt, axis=-1)
    r = np.linalg.norm(gt - np.asarray(centres, np.float64), axis=-1)
    ok = np.isfinite(e) & np.isfinite(r) & (r > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    n = int(ok.sum())
    if n == 0:
        return {"abs": math.nan, "absrel": math.nan, "d1.03": math.nan, "d1.25": math.nan, "n": 0}
    rel = e[ok] / r[ok]
    return {"abs": float(e[ok].mean()), "absrel": float(rel.mean()),
            "d1.03": float((rel < 0.03).mean()), "d1.25": float((rel < 0.25).mean()), "n": n}


def scale_error(pred, gt, mask=None):
    """(|median(pred/gt) - 1|, median |pred/gt - 1|) over valid pixels."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    ok = np.isfinite(pred) & np.isfinite(gt) & (gt > 0)
    if mask is not None:
        ok &= mask
    r = pred[ok] / gt[ok]
    if r.size == 0:
        return math.nan, math.nan
    return float(abs(np.median(r) - 1)), float(np.median(np.abs(r - 1)))


def confident_half(conf):
    """Pixels at or above the median of `conf` (any shape): the more confident half."""
    return conf >= np.median(conf)


def median_align(pred, gt, mask=None):
    """Factor k with median(k * pred) = median(gt) over valid pixels (1 when none)."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    ok = np.isfinite(pred) & np.isfinite(gt) & (pred > 0) & (gt > 0)
    if mask is not None:
        ok &= mask
    if not ok.any():
        return 1.0
    return float(np.median(gt[ok]) / np.median(pred[ok]))


def rotation_angle_deg(R):
    """Angle of rotation matrix R (deg)."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def relative_pose_errors(T_pred, T_gt, i, j):
    """Errors of the relative pose view i -> view j (cam_j expressed in cam_i):
    rotation (deg), translation (m), translation direction (deg)."""
    Rp = np.linalg.inv(T_pred[i]) @ T_pred[j]
    Rg = np.linalg.inv(T_gt[i]) @ T_gt[j]
    rot = rotation_angle_deg(Rp[:3, :3].T @ Rg[:3, :3])
    tp, tg = Rp[:3, 3], Rg[:3, 3]
    trans = float(np.linalg.norm(tp - tg))
    npn, ngn = np.linalg.norm(tp), np.linalg.norm(tg)
    if npn < 1e-12 or ngn < 1e-12:
        ang = math.nan
    else:
        ang = float(np.degrees(np.arccos(np.clip(tp @ tg / (npn * ngn), -1, 1))))
    return rot, trans, ang


def covisible(gt_depth, K, T, i, j, rel_tol=0.01):
    """Pixels of view i visible in view j per ground truth: flat indices into view i and the
    nearest pixel of view j (both (N,) into an (H*W) image)."""
    h, w = gt_depth.shape[1:]
    P = backproject(gt_depth[i], K[i], T[i], np.float64).reshape(-1, 3)
    cam = (P - T[j][:3, 3]) @ T[j][:3, :3]                                      # world -> cam j
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[j][0, 0] * cam[:, 0] / z + K[j][0, 2]
        v = K[j][1, 1] * cam[:, 1] / z + K[j][1, 2]
    ok = (z > 0) & np.isfinite(u) & np.isfinite(v)
    ui = np.full(z.shape, -1, np.int64)
    vi = np.full(z.shape, -1, np.int64)
    ui[ok] = np.round(u[ok]).astype(np.int64)
    vi[ok] = np.round(v[ok]).astype(np.int64)
    ok &= (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    src = np.flatnonzero(ok)
    dst = vi[src] * w + ui[src]
    zj = gt_depth[j].reshape(-1)[dst]
    vis = np.abs(z[src] - zj) <= rel_tol * zj
    return src[vis], dst[vis]


def cross_view_consistency(points, pairs):
    """Median distance (m) between paired points of different views: points (V,H,W,3);
    pairs: list of (i, j, src, dst) from `covisible`. NaN when nothing is covisible."""
    d = []
    for i, j, src, dst in pairs:
        if len(src):
            a = points[i].reshape(-1, 3)[src].astype(np.float64)
            b = points[j].reshape(-1, 3)[dst].astype(np.float64)
            d.append(np.linalg.norm(a - b, axis=1))
    if not d:
        return math.nan
    d = np.concatenate(d)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else math.nan
