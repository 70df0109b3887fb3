"""Procedural materials: albedo as a function of a primitive's local surface coordinates.

Patterns: plain, lowtex (near-uniform, the hard case for matching), checker, stripes, noise
(random-Fourier fbm), wood (rings + grain + plank seams), brick, tiles. 2-D patterns use face
coordinates (u, v): for boxes and rectangles the two local axes other than the face normal's,
for cylinders and spheres arc length around local z and height. Colours are linear RGB.
"""

from dataclasses import dataclass, field

import numpy as np

from .geometry import CYLINDER, SPHERE

PATTERNS = ('plain', 'lowtex', 'checker', 'stripes', 'noise', 'wood', 'brick', 'tiles')


@dataclass
class Material:
    pattern: str
    c0: np.ndarray
    c1: np.ndarray
    scale: float = 0.1
    axis: int = 0
    gloss: float = 0.0
    freqs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    amps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    salt: int = 0


def hsv(h, s, v):
    """HSV in [0,1] to linear RGB (the value is treated as sRGB and linearised)."""
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return np.asarray(rgb, float) ** 2.2


def make(rng, pattern, c0, c1=None, scale=None, gloss=0.0):
    """A material with its own random noise basis."""
    c0 = np.asarray(c0, float)
    c1 = c0 * rng.uniform(0.3, 0.7) if c1 is None else np.asarray(c1, float)
    default_scale = {'plain': 1.0, 'lowtex': 2.0, 'checker': rng.uniform(0.03, 0.25),
                     'stripes': rng.uniform(0.02, 0.2), 'noise': rng.uniform(0.02, 0.4),
                     'wood': rng.uniform(0.01, 0.04), 'brick': rng.uniform(0.06, 0.09),
                     'tiles': rng.uniform(0.1, 0.6)}[pattern]
    k = 10
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    mags = 2 * np.pi * 2.0 ** np.linspace(0, 4, k) * rng.uniform(0.8, 1.25, k)
    return Material(pattern, c0, c1, float(scale or default_scale), int(rng.integers(2)),
                    float(gloss), dirs * mags[:, None], rng.uniform(0, 2 * np.pi, k),
                    mags ** -0.9, int(rng.integers(1, 2 ** 30)))


def random_material(rng, patterns=PATTERNS, hue=None, sat=(0.1, 0.8), val=(0.3, 0.95)):
    h = rng.uniform() if hue is None else (hue + rng.normal(0, 0.03)) % 1.0
    c0 = hsv(h, rng.uniform(*sat), rng.uniform(*val))
    c1 = hsv((h + rng.choice([0.0, 0.08, 0.5])) % 1.0, rng.uniform(*sat), rng.uniform(*val))
    pattern = str(rng.choice(patterns))
    if pattern == 'wood':
        c0 = hsv(rng.uniform(0.05, 0.11), rng.uniform(0.4, 0.7), rng.uniform(0.55, 0.85))
        c1 = c0 * rng.uniform(0.35, 0.6)
    return make(rng, pattern, c0, c1, gloss=rng.choice([0.0, 0.0, 0.15, 0.4]))


def fbm(mat, p, scale):
    """Zero-mean, roughly unit-variance noise at local points p (N,3), feature size ~scale."""
    arg = (p / scale) @ mat.freqs.T / 4.0 + mat.phases
    v = (np.sin(arg) * mat.amps).sum(1)
    return v / np.sqrt(0.5 * (mat.amps ** 2).sum())


def _hash2(i, j, salt):
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ salt
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF) / 65535.0


def face_uv(shape, pl, nl, half):
    """(u, v) per point: see module docstring."""
    k = np.abs(nl).argmax(1)
    u = np.where(k == 0, pl[:, 1], pl[:, 0])
    v = np.where(k == 2, pl[:, 1], pl[:, 2])
    round_ = (shape == CYLINDER) | (shape == SPHERE)
    ang = np.arctan2(pl[:, 1], pl[:, 0]) * half[:, 0]
    u = np.where(round_, ang, u)
    v = np.where(round_, pl[:, 2], v)
    return u, v


def albedo(mat, shape, pl, nl, half):
    """Linear RGB albedo (N,3) at local points pl with local normals nl."""
    u, v = face_uv(shape, pl, nl, half)
    s = mat.scale
    pat = mat.pattern
    w = None  # mix weight of c1
    tint = np.ones(len(u))
    if pat == 'plain':
        w = np.zeros(len(u))
    elif pat == 'lowtex':
        w = np.zeros(len(u))
        tint = 1.0 + 0.03 * fbm(mat, pl, s)
    elif pat == 'checker':
        w = (np.floor(u / s) + np.floor(v / s)) % 2
        tint = 1.0 + 0.05 * fbm(mat, pl, s * 0.3)
    elif pat == 'stripes':
        c = v if mat.axis else u
        w = (np.mod(c / s, 1.0) < 0.5).astype(float)
    elif pat == 'noise':
        w = 0.5 + 0.5 * np.tanh(1.2 * fbm(mat, pl, s))
    elif pat == 'wood':
        along, across = (u, v) if mat.axis == 0 else (v, u)
        stretched = np.stack([along * 0.08, across, pl[:, 0] + pl[:, 1] + pl[:, 2]], 1)
        ring = np.mod(across / s + 0.7 * fbm(mat, stretched, 0.05), 1.0)
        w = ring ** 0.6
        plank = np.mod(across / (s * 9.0), 1.0) < 0.03
        w = np.where(plank, 1.0, w)
        tint = 1.0 + 0.12 * (_hash2(np.floor(across / (s * 9.0)), 0 * u, mat.salt) - 0.5)
    elif pat == 'brick':
        row = np.floor(v / s)
        x = u / (2.2 * s) + 0.5 * (row % 2)
        mortar = (np.mod(v / s, 1.0) < 0.1) | (np.mod(x, 1.0) < 0.045)
        w = mortar.astype(float)
        tint = np.where(mortar, 1.0, 0.75 + 0.5 * _hash2(row, np.floor(x), mat.salt))
    elif pat == 'tiles':
        g = 0.04
        grout = (np.mod(u / s, 1.0) < g) | (np.mod(v / s, 1.0) < g)
        w = grout.astype(float)
        tint = np.where(grout, 1.0, 0.9 + 0.2 * _hash2(np.floor(u / s), np.floor(v / s), mat.salt))
    else:
        raise ValueError(f'unknown pattern {pat!r}')
    col = (1 - w)[:, None] * mat.c0 + w[:, None] * mat.c1
    return np.clip(col * tint[:, None], 0.0, 1.0)
