"""Camera geometry shared by the engine, the ROS side and the evaluation: one copy each.
Conventions: OpenCV / ROS optical frames, pixel centres at integer coordinates, metres."""
from __future__ import annotations

import numpy as np


def scale_intrinsics(K, sx, sy):
    """K for an image resized by (sx, sy), pixel centres at integer coordinates (OpenCV)."""
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def subsampled_intrinsics(K, n):
    """K of the view subsampled as image[::n, ::n] (pixel (j, i) there is (n j, n i) here)."""
    K = np.array(K, dtype=np.float64)
    K[:2] /= n
    return K


def backproject(depth, K, cam_to_world, dtype=np.float32):
    """depth (H,W) metres, K (3,3), cam_to_world (4,4) -> world points (H,W,3) of `dtype`; NaN
    stays NaN. Each world coordinate is (R K^-1 (u, v, 1))_j z + t_j, its ray built from one row
    and one column of offsets; computed per coordinate on contiguous (H,W) planes, since numpy's
    loops over a trailing axis of 3 run ~4x slower."""
    h, w = depth.shape
    R = np.asarray(cam_to_world, np.float64)[:3, :3]
    t = np.asarray(cam_to_world, np.float64)[:3, 3].astype(dtype)
    x = (np.arange(w) - K[0, 2]) / K[0, 0]
    y = (np.arange(h) - K[1, 2]) / K[1, 1]
    z = np.asarray(depth, dtype)
    out = np.empty((h, w, 3), dtype)
    for j in range(3):
        plane = (x * R[j, 0]).astype(dtype)[None] + (y * R[j, 1] + R[j, 2]).astype(dtype)[:, None]
        plane *= z
        plane += t[j]
        out[..., j] = plane
    return out
