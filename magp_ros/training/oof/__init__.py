"""Out-of-family (OOF) evaluation scenes: a scene generator written independently of
magp_ros.training.synth, with its own layouts (corridor, cluttered floor, kitchen counters, street
facades), materials, lighting, renderer, rigs and sensor effects. Never train or tune on it.

    from magp_ros.training.oof import generate, scenes
    s = generate(OOF_SEED_BASE + 5, kind='kitchen', rig='pair')
    for s in scenes('test', n=24): ...

Per scene: images (V,H,W,3) uint8 RGB, K (V,3,3) float64 (OpenCV, pixel centres at integers),
cam_to_world (V,4,4) float64 (optical frame: x right, y down, z forward; world z up), depth
(V,H,W) float32 z-depth in metres (inf where a ray leaves the scene: outdoor sky). Deterministic
in the seed; the scene, the rig and the sensor effects draw from separate streams, so
effects=False gives the same ground truth and the clean images.

Seeds: scene i is seed OOF_SEED_BASE + i, in the out-of-family range of
`magp_ros.training.seeds` (disjoint from every training and in-family range). There is one
split, 'test': values are tuned on the in-family validation split, never on these scenes.
"""

import numpy as np

from magp_ros.training.seeds import OUT_OF_FAMILY
from . import effects as _effects
from .indoor import clutter, corridor, kitchen
from .outdoor import facade
from .render import render
from .rigs import RIGS, TWO_VIEW_RIGS, RigError, sample_rig

OOF_SEED_BASE = OUT_OF_FAMILY.start
SPLITS = {'test': OOF_SEED_BASE}
KINDS = ('corridor', 'clutter', 'kitchen', 'facade')
_LAYOUT = {'corridor': corridor, 'clutter': clutter, 'kitchen': kitchen, 'facade': facade}
HEIGHT, WIDTH = 192, 256

__all__ = ['generate', 'scenes', 'sample_cameras', 'OOF_SEED_BASE', 'KINDS', 'RIGS',
           'TWO_VIEW_RIGS', 'SPLITS']


def _rng(seed, stream, attempt=0):
    return np.random.default_rng(np.random.SeedSequence([int(seed), stream, attempt]))


def sample_cameras(seed, kind=None, rig=None, height=HEIGHT, width=WIDTH):
    """The scene and cameras of generate(seed, kind, rig) without rendering: (scene, K,
    cam_to_world, meta)."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f'seed must be >= 0, got {seed}')
    pick = _rng(seed, 0)
    k_draw, r_draw = KINDS[int(pick.integers(len(KINDS)))], RIGS[int(pick.integers(len(RIGS)))]
    kind = k_draw if kind is None else kind
    rig = r_draw if rig is None else rig
    if kind not in _LAYOUT:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    if rig not in RIGS:
        raise ValueError(f'rig must be one of {RIGS}, got {rig!r}')
    for attempt in range(8):  # a layout where the rig finds no valid pose is redrawn
        scene = _LAYOUT[kind](_rng(seed, 1, attempt))
        try:
            K, T, meta = sample_rig(_rng(seed, 2, attempt), scene, rig, height, width)
            break
        except RigError:
            continue
    else:
        raise RuntimeError(f'no valid {rig} rig in {kind} for seed {seed}')
    meta.update(kind=kind, rig=rig, seed=seed, n_views=len(K), attempt=attempt)
    return scene, K, T, meta


def _auto_exposure(scene, K, T, height, width):
    """One exposure for all views (photometric consistency), from a coarse view-0 render."""
    lin, _ = render(scene, K, T, height, width, step=6, raw=True)
    lum = lin @ np.array([0.2126, 0.7152, 0.0722])
    scene.exposure = float(np.clip(0.3 / max(np.percentile(lum, 60), 1e-4), 0.1, 30.0))


def generate(seed, kind=None, rig=None, effects=True, height=HEIGHT, width=WIDTH):
    """One OOF scene; see the module docstring. kind: one of KINDS or None (drawn from the
    seed), rig: one of RIGS or None. Returns a dict with images, K, cam_to_world, depth and
    metadata: kind, rig, seed, n_views, baseline_m, baseline_over_depth, axis_angle_deg
    (views 0 and 1), target_depth (view 0's look-at point), effects (names per view)."""
    scene, K, T, meta = sample_cameras(seed, kind, rig, height, width)
    _auto_exposure(scene, K[0], T[0], height, width)
    imgs, deps = zip(*(render(scene, K[i], T[i], height, width) for i in range(len(K))))
    imgs = list(imgs)
    applied = [[] for _ in imgs]
    if effects:
        fx = _rng(seed, 3)
        for i in range(len(imgs)):
            imgs[i], applied[i] = _effects.apply(imgs[i], fx)
    out = {'images': np.stack(imgs), 'K': K.astype(np.float64),
           'cam_to_world': T.astype(np.float64), 'depth': np.stack(deps).astype(np.float32),
           'effects': applied}
    out.update(meta)
    return out


def scenes(split='test', n=24, kind=None, rigs=RIGS, effects=True, height=HEIGHT, width=WIDTH):
    """Iterate a fixed list of n scenes: scene i has seed SPLITS[split] + i, kind KINDS[i % 4]
    (or `kind`) and rig rigs[(i // 4) % len(rigs)], so every kind meets every rig."""
    if split not in SPLITS:
        raise ValueError(f'split must be one of {tuple(SPLITS)}, got {split!r}')
    for i in range(int(n)):
        k = KINDS[i % len(KINDS)] if kind is None else kind
        yield generate(SPLITS[split] + i, k, rigs[(i // len(KINDS)) % len(rigs)], effects,
                       height, width)
