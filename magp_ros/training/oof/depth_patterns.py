"""Depth input patterns for out-of-family scenes, written apart from the in-family sensor model:
random samples, LiDAR-like scan lines and a depth camera's holes. Each maps true depth (H,W)
(inf/NaN invalid) to a sensor depth with NaN where nothing was measured."""

import cv2
import numpy as np

PATTERNS = ('random', 'scanlines', 'holes')


def _valid(depth):
    return np.isfinite(depth) & (depth > 0)


def random_samples(depth, rng, fraction=None):
    """Exact depth at a random 1-5 % (or `fraction`) of the valid pixels."""
    fraction = rng.uniform(0.01, 0.05) if fraction is None else fraction
    keep = _valid(depth) & (rng.random(depth.shape) < fraction)
    return np.where(keep, depth, np.nan).astype(np.float32)


def scan_lines(depth, rng, lines=16, max_range=None):
    """Depth along `lines` image rows (a spinning LiDAR's rings as seen by the camera: slightly
    curved, every 4th column), range-limited, with 0.3 % noise."""
    h, w = depth.shape
    max_range = rng.uniform(6.0, 30.0) if max_range is None else max_range
    rows = np.linspace(0.15 * h, 0.9 * h, lines)
    u = np.arange(0, w, 4)
    bow = rng.uniform(-0.04, 0.04) * h
    out = np.full((h, w), np.nan, np.float32)
    for r in rows:
        v = np.clip(np.round(r + bow * (1 - ((u - w / 2) / (w / 2)) ** 2)).astype(int), 0, h - 1)
        z = depth[v, u]
        ok = _valid(z) & (z < max_range)
        out[v[ok], u[ok]] = z[ok] * (1 + rng.normal(0, 0.003, ok.sum()))
    return out


def depth_camera_holes(depth, rgb, rng):
    """A structured-light camera's depth: holes beside depth edges, on dark surfaces, in a few
    blobs and beyond a range limit, with noise growing as z^2."""
    h, w = depth.shape
    z = np.where(_valid(depth), depth, 0).astype(np.float32)
    lz = np.log(np.maximum(z, 1e-3))
    edge = (np.abs(cv2.Sobel(lz, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(lz, cv2.CV_32F, 0, 1, ksize=3))) > 0.25
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(rng.integers(1, 3))) > 0
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    dark = grey < rng.uniform(15, 35)
    blobs = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(1, 5))):
        c = (int(rng.integers(w)), int(rng.integers(h)))
        axes = (int(rng.uniform(0.02, 0.08) * w), int(rng.uniform(0.02, 0.08) * h))
        cv2.ellipse(blobs, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    far = z > rng.uniform(3.0, 6.0)
    holes = edge | dark | (blobs > 0) | far | (z < 0.2)
    noisy = z * (1 + rng.normal(0, 1, z.shape) * 0.002 * z)
    return np.where(holes | ~_valid(depth), np.nan, noisy).astype(np.float32)


def apply(pattern, depth, rgb, rng):
    if pattern == 'random':
        return random_samples(depth, rng)
    if pattern == 'scanlines':
        return scan_lines(depth, rng)
    if pattern == 'holes':
        return depth_camera_holes(depth, rgb, rng)
    raise ValueError(f'pattern must be one of {PATTERNS}, got {pattern!r}')
