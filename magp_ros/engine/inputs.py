"""Checks of the Reconstructor's inputs: each refusal is an `InputError` naming the view at fault."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.errors import InputError

# Largest view accepted: the outputs are at the input resolution (~20 bytes a pixel kept, a few
# times that while computing), so a bigger image is refused before anything is allocated.
MAX_PIXELS = 1 << 25  # e.g. 8192 x 4096


def _per_view(x, v, name):
    if x is None:
        return [None] * v
    if isinstance(x, np.ndarray) and x.ndim >= 1 and x.shape[0] == v and x.dtype != object:
        x = list(x)
    try:
        x = list(x)
    except TypeError:
        raise InputError(f"{name}: expected None or a list of {v} entries (one per view), got "
                         f"{type(x).__name__}") from None
    if len(x) != v:
        raise InputError(f"{name}: got {len(x)} entries for {v} views (give None or one entry per view)")
    return x


def _float_array(x, i, name, dtype=np.float64):
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"view {i}: {name} is not a numeric array: {exc}", view=i) from None


def check_image(im, i):
    try:
        im = np.asarray(im)
    except (TypeError, ValueError) as exc:
        raise InputError(f"view {i}: image is not an array: {exc}", view=i) from None
    if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
        raise InputError(f"view {i}: image must be uint8 RGB (H,W,3), got {im.dtype} {im.shape}", view=i)
    h, w = im.shape[:2]
    if h < 1 or w < 1:
        raise InputError(f"view {i}: image is {w}x{h}, expected at least 1x1", view=i)
    if h * w > MAX_PIXELS:
        raise InputError(f"view {i}: image is {w}x{h} = {h * w} pixels, more than the {MAX_PIXELS} "
                         f"a view may have (outputs are at the input size); downscale it first", view=i)
    return im


def check_pose(T, i):
    T = _float_array(T, i, "cam_to_world")
    if T.shape != (4, 4):
        raise InputError(f"view {i}: cam_to_world must be 4x4, got shape {T.shape}", view=i)
    if not np.all(np.isfinite(T)):
        raise InputError(f"view {i}: cam_to_world has non-finite values", view=i)
    if np.abs(T[3] - (0, 0, 0, 1)).max() > 1e-9:
        raise InputError(f"view {i}: cam_to_world bottom row is {T[3].tolist()}, expected [0, 0, 0, 1]", view=i)
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        raise InputError(f"view {i}: cam_to_world rotation is not a proper rotation (R^T R != I or det < 0)", view=i)
    return T


def check_K(K, i):
    K = _float_array(K, i, "K")
    if K.shape != (3, 3):
        raise InputError(f"view {i}: K must be 3x3, got shape {K.shape}", view=i)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-12:
        raise InputError(f"view {i}: K is singular or has fx/fy <= 0 or non-finite entries: {K.tolist()}", view=i)
    if np.abs(K[2] - (0, 0, 1)).max() > 1e-9:
        raise InputError(f"view {i}: K third row is {K[2].tolist()}, expected [0, 0, 1] (pinhole)", view=i)
    return K


def check_finite(out):
    """Refuse a result with NaN/Inf (inputs beyond float32, or given poses and depths of wildly
    different scale overflow the network) rather than return it."""
    for key in ("depth", "confidence", "K", "cam_to_world", "points", "tokens"):
        a = out[key]
        if a is None:
            continue
        bad = [i for i in range(a.shape[0]) if not np.isfinite(a[i]).all()]
        if bad:
            raise InputError(f"view {bad[0]}: the {key} computed is not finite (views {bad}); the given "
                             "K, cam_to_world or depth are out of range or of inconsistent scale "
                             "(e.g. cameras kilometres apart around depths of millimetres)", view=bad[0])
    return out


def check_inputs(images, K, cam_to_world, depth):
    """(images, K, cam_to_world, depth, (H, W)) checked and made per-view lists; depth float32
    with NaN where invalid, None for a view with no valid pixel."""
    if isinstance(images, np.ndarray) and images.ndim == 4:
        images = list(images)
    try:
        images = list(images)
    except TypeError:
        raise InputError(f"images: expected a list of uint8 RGB arrays, got {type(images).__name__}") from None
    if not images:
        raise InputError("images: need at least one view")
    v = len(images)
    h0, w0 = None, None
    images = [check_image(im, i) for i, im in enumerate(images)]
    for i, im in enumerate(images):
        if h0 is None:
            h0, w0 = im.shape[:2]
        elif im.shape[:2] != (h0, w0):
            raise InputError(f"view {i}: image size {im.shape[1]}x{im.shape[0]} differs from view 0's {w0}x{h0}", view=i)
    K = [None if k is None else check_K(k, i) for i, k in enumerate(_per_view(K, v, "K"))]
    T = [None if t is None else check_pose(t, i) for i, t in enumerate(_per_view(cam_to_world, v, "cam_to_world"))]
    D = []
    for i, d in enumerate(_per_view(depth, v, "depth")):
        if d is None:
            D.append(None)
            continue
        with np.errstate(over="ignore"):  # float64 beyond float32 -> inf -> invalid
            d = _float_array(d, i, "depth", np.float32)
        if d.shape != (h0, w0):
            raise InputError(f"view {i}: depth shape {d.shape} does not match the image ({h0}, {w0})", view=i)
        d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
        D.append(d if np.isfinite(d).any() else None)
    return images, K, T, D, (h0, w0)
