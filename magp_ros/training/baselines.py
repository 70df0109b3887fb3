"""The baselines magp_eval compares with: nearest-neighbour fill and OpenCV SGBM on rectified pairs."""
from __future__ import annotations

import math

import numpy as np

from magp_ros.engine.metrics import rotation_angle_deg

def nn_fill(depth):
    """Nearest-neighbour fill of a depth map with NaN (or <= 0) holes: every pixel takes the
    value of the nearest valid pixel. All-invalid input comes back unchanged (NaN)."""
    from magp_ros.engine.rig.fill import nn_fill as fill_nearest

    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if valid.all() or not valid.any():
        return d.copy()
    return fill_nearest(d, valid)[0]


def rectified_pair(K0, K1, T0, T1, rot_tol_deg=0.05, off_tol=0.01, k_tol=1e-3):
    """Whether views (0, 1) form a rectified stereo pair: same K, rotations equal within
    rot_tol_deg, camera 1 offset along camera 0's x axis (y, z offsets <= off_tol * |x|).
    Returns (ok, baseline_m, right) where right is True when view 1 is on the +x side."""
    if np.abs(K0 - K1).max() > k_tol * max(K0[0, 0], 1.0):
        return False, 0.0, True
    R = T0[:3, :3].T @ T1[:3, :3]
    if rotation_angle_deg(R) > rot_tol_deg:
        return False, 0.0, True
    off = T0[:3, :3].T @ (T1[:3, 3] - T0[:3, 3])                                 # in camera 0
    b = abs(off[0])
    if b < 1e-6 or np.hypot(off[1], off[2]) > off_tol * b:
        return False, 0.0, True
    return True, float(b), bool(off[0] > 0)


def sgbm_depth(left, right, fx, baseline, min_depth=0.25, block=5):
    """OpenCV StereoSGBM depth (H,W) metres for the left view of a rectified pair (NaN where
    the disparity is invalid). The disparity range covers depths >= min_depth, capped at half
    the image width."""
    import cv2

    h, w = left.shape[:2]
    dmax = fx * baseline / min_depth
    num = int(min(max(16, math.ceil(dmax / 16) * 16), max(16, (w // 2) // 16 * 16)))
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY) if right.ndim == 3 else right
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    ok = disp > 0.5
    return np.where(ok, fx * baseline / np.maximum(disp, 1e-6), np.nan).astype(np.float32)


def stereo_baseline(rgb, K, T, min_depth=0.25):
    """SGBM depth for view 0 of a 2-view set when it is a rectified pair, else None."""
    ok, b, right = rectified_pair(K[0], K[1], T[0], T[1])
    if not ok:
        return None
    if right:
        return sgbm_depth(rgb[0], rgb[1], K[0][0, 0], b, min_depth)
    # view 1 on the left: match with the images flipped so view 0 acts as the left view
    d = sgbm_depth(rgb[0][:, ::-1].copy(), rgb[1][:, ::-1].copy(), K[0][0, 0], b, min_depth)
    return d[:, ::-1].copy()
