"""Depth-sensor models turning true depth into what a robot's depth input looks like."""

import cv2
import numpy as np

MODES = ('realistic', 'sparse', 'scanlines', 'dense', 'features')


def _luma(rgb):
    rgb = np.asarray(rgb, np.float32)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def _grazing_cos(depth, normal, K):
    """|cos| of the angle between the view ray and the surface normal, per pixel."""
    h, w = depth.shape
    if normal is not None:
        normal = np.asarray(normal, np.float32)
        if normal.shape != (h, w, 3):
            raise ValueError(f'normal must be (H,W,3) = {(h, w, 3)}, got {normal.shape}')
        if K is None:
            ray = np.array([0.0, 0.0, 1.0], np.float32)
            return np.abs(normal @ ray)
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        Ki = np.linalg.inv(np.asarray(K, float)).astype(np.float32)
        ray = np.stack([u, v, np.ones_like(u)], -1) @ Ki.T
        ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
        return np.abs(np.einsum('hwi,hwi->hw', normal, ray))
    # Without normals: slope of the depth map, assuming a ~65 deg horizontal FOV.
    f = w / (2 * np.tan(np.radians(32.5)))
    gy, gx = np.gradient(depth)
    slope = np.hypot(gx, gy) * f / np.maximum(depth, 1e-6)
    return 1.0 / np.sqrt(1.0 + slope * slope)


def _blobs(rng, h, w, n):
    """Mask of n random elliptical dropout blobs."""
    m = np.zeros((h, w), np.uint8)
    for _ in range(n):
        c = (int(rng.integers(w)), int(rng.integers(h)))
        ax = (max(1, int(rng.uniform(0.02, 0.08) * w)), max(1, int(rng.uniform(0.02, 0.08) * h)))
        cv2.ellipse(m, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return m.astype(bool)


def simulate_depth_sensor(depth, rgb, rng, mode, density=None, normal=None, K=None, region=None):
    """Sensor depth (H,W) float32 metres with NaN = invalid, from true depth (H,W).

    mode:
      'realistic' - structured-light/ToF-like: holes on the far side of depth edges (1-3 px),
                    on dark and grazing surfaces, outside [0.2 m, 4-8 m], a few dropout blobs,
                    noise with std k*z^2 (k in 0.0015-0.003 /m). `normal` (H,W,3, camera frame)
                    and `K` sharpen the grazing test; without them the depth slope is used.
      'sparse'    - exact depth at random pixels, `density` (default rng-uniform 1-5%).
      'scanlines' - LiDAR-like: rows every few pixels, subsampled columns, range-limited.
      'dense'     - true depth with small noise (0.1% z).
      'features'  - what `magp_ros.engine.rig.triangulate` gives a posed view without depth: 20-400 samples
                    at textured pixels (drawn by image gradient), only inside `region` (bool
                    (H,W), the pixels another camera sees; default all), noise 0.2-2 % and
                    0-15 % gross outliers (wrong matches), `density` overriding the count.
    """
    depth = np.asarray(depth, np.float32)
    if depth.ndim != 2:
        raise ValueError(f'depth must be (H,W), got shape {depth.shape}')
    h, w = depth.shape
    if rgb is not None and np.asarray(rgb).shape[:2] != (h, w):
        raise ValueError(f'rgb must be (H,W,3) matching depth {(h, w)}, got {np.shape(rgb)}')
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0).astype(np.float32)

    if mode == 'dense':
        out = z * (1 + rng.normal(0, 0.001, z.shape)).astype(np.float32)
    elif mode == 'sparse':
        if density is None:
            density = rng.uniform(0.01, 0.05)
        if not 0 < density <= 1:
            raise ValueError(f'density must be in (0, 1], got {density}')
        valid &= rng.random((h, w)) < density
        out = z.copy()
    elif mode == 'scanlines':
        beams = int(rng.integers(8, 33))
        row_step = max(1.0, h / beams)
        rows = np.unique(np.clip(np.round(rng.uniform(0, row_step) + np.arange(beams) * row_step),
                                 0, h - 1).astype(int))
        col_step = int(rng.integers(1, 4))
        m = np.zeros((h, w), bool)
        m[rows[:, None], np.arange(int(rng.integers(col_step)), w, col_step)[None]] = True
        valid &= m & (z < rng.uniform(10.0, 30.0)) & (z > 0.1)
        out = z * (1 + rng.normal(0, 0.002, z.shape)).astype(np.float32)
    elif mode == 'features':
        g = cv2.GaussianBlur(_luma(rgb), (3, 3), 0) if rgb is not None else z
        wgt = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)).ravel()
        wgt = wgt * valid.ravel()
        if region is not None:
            wgt = wgt * np.asarray(region, bool).ravel()
        n = int(round(density * h * w)) if density is not None else int(rng.integers(20, 401))
        n = min(n, int((wgt > 0).sum()))
        valid = np.zeros((h, w), bool)
        if n > 0:
            valid.ravel()[rng.choice(h * w, n, replace=False, p=wgt / wgt.sum())] = True
        noise = rng.normal(0, rng.uniform(0.002, 0.02), z.shape)
        wrong = rng.random(z.shape) < rng.uniform(0.0, 0.15)
        noise = np.where(wrong, rng.uniform(-0.7, 0.7, z.shape), noise)
        out = z * np.exp(noise).astype(np.float32)
    elif mode == 'realistic':
        # Far side of depth edges: the projector/emitter is occluded there.
        r = int(rng.integers(1, 4))
        zmax = np.where(valid, z, np.float32(1e6))
        near_min = cv2.erode(zmax, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        # The threshold grows with the band so that steep but smooth surfaces (a floor seen
        # at a low angle) do not count as edges.
        edge = z > near_min * (1.02 + 0.025 * r) + 0.01
        valid &= ~edge
        if rgb is not None:
            # Dark surfaces return too little light; judged over a small window, so the
            # holes are patches rather than salt and pepper.
            luma = cv2.blur(_luma(rgb), (5, 5))
            valid &= luma >= rng.uniform(15.0, 35.0)
        cos = _grazing_cos(z, normal, K)
        valid &= cos > np.cos(np.radians(rng.uniform(72.0, 82.0)))
        valid &= (z >= 0.2) & (z <= rng.uniform(4.0, 8.0))
        valid &= ~_blobs(rng, h, w, int(rng.integers(0, 4)))
        valid &= rng.random((h, w)) >= rng.uniform(0.0, 0.01)  # speckle
        k = rng.uniform(0.0015, 0.003)
        out = z + (k * z * z * rng.normal(0, 1, z.shape)).astype(np.float32)
    else:
        raise ValueError(f'unknown depth sensor mode {mode!r}; expected one of {MODES}')
    out = np.asarray(out, np.float32)
    valid &= np.isfinite(out) & (out > 0)
    return np.where(valid, out, np.float32(np.nan)).astype(np.float32)
