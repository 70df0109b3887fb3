"""Dense metric depth of a posed stereo pair: semi-global matching on the pair rectified with
the given cameras.

Feature triangulation (`magp_ros.engine.rig.triangulate`) gives a view a few hundred to a few thousand
samples, and the network completes the rest from them. Two cameras side by side that look
the same way (a stereo head, two cameras on one bar) can do much better: rectified with the
given poses, every textured pixel is matched along its row. Depth is then f B / disparity
(B the baseline), so it scales exactly with the given translations, as everything in the
Reconstructor must.

The pair is matched on grey images (`triangulate.grey_image`, downscaled to
TUNING.stereo_max_side on the long side), without the smoothing noisy images get for feature
matching. On magp_eval's stereo pairs, OpenCV's StereoSGBM gives depth at about two thirds of
the pixels with AbsRel 0.027, where the network completing triangulated samples got 0.061 on
the same pixels. Wide baselines (head + wrist) fail its fronto-parallel windows, so pairs are
only taken when their optical axes are nearly parallel and the baseline mostly sideways.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from magp_ros.engine.tuning import TUNING


def _rot_between_deg(a, b):
    return math.degrees(math.acos(float(np.clip(np.dot(a, b), -1.0, 1.0))))


def side_by_side(T0, T1):
    """Whether view 1 (cam_to_world T1) is view 0's right-hand stereo partner: optical axes
    within TUNING.stereo_max_axis_deg, the baseline sideways (at most TUNING.stereo_max_forward
    of it along the view), and
    view 1 to the right of view 0 rather than above or below it."""
    z0, z1 = T0[:3, 2], T1[:3, 2]
    b = T1[:3, 3] - T0[:3, 3]
    B = float(np.linalg.norm(b))
    if B <= 0 or _rot_between_deg(z0, z1) > TUNING.stereo_max_axis_deg:
        return False
    z = (z0 + z1) / np.linalg.norm(z0 + z1)
    off = T0[:3, :3].T @ b                                  # the baseline in camera 0
    return abs(np.dot(b / B, z)) <= TUNING.stereo_max_forward and off[0] > 0 and abs(off[1]) <= off[0]


def paired_views(T, views):
    """The views among `views` (cam_to_world T[i] given) that form a side-by-side pair with
    another of them, either way round."""
    return {a for a in views for b in views if a != b and T[a] is not None and T[b] is not None
            and (side_by_side(T[a], T[b]) or side_by_side(T[b], T[a]))}


def rectification(K0, K1, T0, T1):
    """Rectifying a side-by-side pair (view 0 left, view 1 right): (H0, H1, K_new, R_new,
    baseline), with H_k the homography from view k's pixels to the rectified image, K_new the
    rectified intrinsics and R_new its camera-to-world rotation (x along the baseline, z the
    mean optical axis made perpendicular to it)."""
    b = T1[:3, 3] - T0[:3, 3]
    B = float(np.linalg.norm(b))
    x = b / B
    z = T0[:3, 2] + T1[:3, 2]
    z = z - np.dot(z, x) * x
    z /= np.linalg.norm(z)
    R_new = np.stack([x, np.cross(z, x), z], 1)             # columns: rectified axes in the world
    f = np.mean([K0[0, 0], K1[0, 0], K0[1, 1], K1[1, 1]])
    K_new = np.array([[f, 0, 0.5 * (K0[0, 2] + K1[0, 2])], [0, f, 0.5 * (K0[1, 2] + K1[1, 2])], [0, 0, 1.0]])
    H0 = K_new @ R_new.T @ T0[:3, :3] @ np.linalg.inv(K0)
    H1 = K_new @ R_new.T @ T1[:3, :3] @ np.linalg.inv(K1)
    return H0, H1, K_new, R_new, B


def _disparity(left, right, num):
    """Disparity (H,W) float32 px of the left image of a rectified pair, NaN where unmatched,
    by semi-global matching over 0..num px."""
    t = TUNING
    block = t.stereo_block
    # (3-way SGBM: on validation stereo pairs more accurate than the 5-direction mode and
    # twice as fast; doc/tuning.md)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=block,
                                 P1=t.stereo_p1 * block * block, P2=t.stereo_p2 * block * block,
                                 disp12MaxDiff=t.stereo_disp12_max_diff, uniquenessRatio=t.stereo_uniqueness,
                                 speckleWindowSize=t.stereo_speckle_window, speckleRange=t.stereo_speckle_range,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(left, right).astype(np.float32) / 16.0
    disp[disp <= t.stereo_min_disparity] = np.nan
    return disp


def pair_depth(grey0, grey1, scale, K0, K1, T0, T1, shapes, z_min=None, z_max=None):
    """Depth of both views of a stereo pair, view 1 view 0's right-hand partner: (depth0,
    depth1), each (H,W) = shapes[k] float32, NaN where unmatched; None when the views are not
    a side-by-side pair. grey0, grey1: the grey images downscaled by `scale`
    (`triangulate.grey_image`); K0, K1 at the input resolution. `z_min`: the nearest depth to
    search (None: a few baselines); `z_max`: depths beyond it are dropped (None: none).
    View 0 is matched as the left image, view 1 as the left image of the mirrored pair, so
    each view's own pixels are matched (semi-global matching leaves a border as wide as the
    disparity range unmatched on the left image's left)."""
    t = TUNING
    S = np.diag([scale, scale, 1.0])
    S[:2, 2] = 0.5 * scale - 0.5                            # pixel centres, as cv2.resize maps them
    hk, wk = grey0.shape[:2]
    if not side_by_side(T0, T1):
        return None
    H0, H1, K_new, R_new, B = rectification(S @ K0, S @ K1, T0, T1)
    r0, r1 = (cv2.warpPerspective(g, H, (wk, hk), flags=cv2.INTER_LINEAR) for g, H in ((grey0, H0), (grey1, H1)))
    f = K_new[0, 0]
    z_min = t.stereo_min_depth_baselines * B if z_min is None or not z_min > 0 else z_min
    num = int(min(max(16, math.ceil(f * B / z_min / 16) * 16), max(16, (wk // 2) // 16 * 16)))
    if wk <= num + t.stereo_block or hk < t.stereo_block:
        return None                      # too small to search a single disparity range

    def depth_of(disp, H, T, K, shape):
        h, w = shape
        if z_max is not None and z_max > 0:
            disp[disp < f * B / z_max] = np.nan         # far beyond everything triangulated: a mismatch
        # back to the view's own pixels: each samples the disparity of the rectified pixel it
        # maps to (nearest: no blending across depth edges)
        d = cv2.warpPerspective(disp, H @ S, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        # the rectified depth is f B / disparity along the rectified axis; along the view's own
        # axis it is that divided by the third coordinate of its unit-depth ray in the rectified frame
        M = (R_new.T @ T[:3, :3] @ np.linalg.inv(K))[2]
        ray_z = M[0] * np.arange(w)[None] + M[1] * np.arange(h)[:, None] + M[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (np.float32(f * B) / d) / ray_z.astype(np.float32)
        z[~(np.isfinite(z) & (z > 0))] = np.nan
        return z.astype(np.float32)

    disp1 = _disparity(cv2.flip(r1, 1), cv2.flip(r0, 1), num)[:, ::-1].copy()
    return depth_of(_disparity(r0, r1, num), H0, T0, K0, shapes[0]), depth_of(disp1, H1, T1, K1, shapes[1])
