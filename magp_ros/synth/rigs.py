"""Camera rigs like robots carry: head camera, wrist cameras, stereo pairs, rings.

All cameras of a rig look at roughly the same region (the scene's focus), so views overlap.
Poses are cam_to_world 4x4 in the OpenCV optical convention (x right, y down, z forward).
"""

import numpy as np

from .raycast import _HIT
from .scenes import inside_any


def intrinsics(rng, width, height, hfov_deg=(45.0, 90.0)):
    """Pinhole K with horizontal FOV in range, fx ~ fy (3%), principal point near centre."""
    hfov = np.radians(rng.uniform(*hfov_deg))
    fx = (width / 2.0) / np.tan(hfov / 2.0)
    fy = fx * rng.uniform(0.97, 1.03)
    cx = (width - 1) / 2.0 + rng.uniform(-0.05, 0.05) * width
    cy = (height - 1) / 2.0 + rng.uniform(-0.05, 0.05) * height
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def look_at(eye, target, roll=0.0):
    """cam_to_world (4,4) for an optical camera at `eye` looking at `target`, world z up."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:  # looking straight up/down
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def _first_hit(scene, o, d):
    """Distance to the first primitive along unit ray d from o (inf if none)."""
    best = np.inf
    for k in range(len(scene.shape)):
        rk = scene.rot[k]
        t = _HIT[int(scene.shape[k])]((o - scene.centre[k]) @ rk, (d @ rk)[None],
                                      scene.half[k])[0]
        best = min(best, float(t))
    return best


def _valid(scene, eye, target):
    margin = 0.05 * scene.scale
    if np.any(eye <= scene.room_lo + margin) or np.any(eye >= scene.room_hi - margin):
        return False
    if inside_any(scene, eye, margin=0.02 * scene.scale):
        return False
    dist = np.linalg.norm(target - eye)
    # The target must not be hidden right behind something close to the camera.
    return _first_hit(scene, eye, (target - eye) / dist) > 0.6 * dist


def _place(rng, scene, target, dist_range, elev_deg, az_range, roll_std, tries=60):
    """Sample an eye position around `target`; shrink distance if the room is too tight."""
    for i in range(tries):
        shrink = 0.97 ** i
        dist = rng.uniform(*dist_range) * shrink
        el = np.radians(rng.uniform(*elev_deg))
        az = rng.uniform(*az_range)
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                        np.sin(el)])
        if _valid(scene, eye, target):
            return look_at(eye, target, rng.normal(0.0, roll_std))
    # Last resort: straight above the target, which is always inside a closed scene.
    eye = target + np.array([0.0, -0.05, 1.0]) * min(dist_range[0],
                                                     0.5 * (scene.room_hi[2] - target[2]))
    return look_at(eye, target)


def _target(rng, scene, spread=0.3):
    return scene.focus + rng.uniform(-1, 1, 3) * spread * scene.focus_radius * np.array(
        [1.0, 1.0, 0.3])


def _wrist_target(rng, scene):
    # Wrist cameras look at an object near the focus when there is one.
    near = [o['centre'] for o in scene.objects
            if np.linalg.norm(o['centre'] - scene.focus) < 1.2 * scene.focus_radius]
    if near and rng.random() < 0.7:
        return near[int(rng.integers(len(near)))] + rng.normal(0, 0.02 * scene.scale, 3)
    return _target(rng, scene, 0.5)


def _head(rng, scene):
    c = scene.cam
    return _place(rng, scene, _target(rng, scene), c['head'], c['elev'], c['az'], 0.03)


def _wrist(rng, scene):
    c = scene.cam
    el = (max(c['elev'][0], 10.0), min(c['elev'][1] + 10.0, 88.0))
    return _place(rng, scene, _wrist_target(rng, scene), c['wrist'], el, c['az'], 0.6)


def _stereo(rng, scene, width, height):
    c = scene.cam
    K = intrinsics(rng, width, height, (50.0, 90.0))
    left = _head(rng, scene)
    right = left.copy()
    right[:3, 3] += rng.uniform(*c['baseline']) * left[:3, 0]
    return [K, K.copy()], [left, right]


def _ring(rng, scene, n):
    c = scene.cam
    target = _target(rng, scene, 0.15)
    a0, a1 = c['az']
    span = min(a1 - a0, rng.uniform(np.radians(60), 2 * np.pi))
    start = rng.uniform(a0, a1 - span) if a1 - a0 > span else a0
    full = span >= 2 * np.pi - 1e-9
    azs = start + span * (np.arange(n) / (n if full else max(n - 1, 1)))
    Ts = []
    for az in azs:
        jit = np.radians(5.0)
        Ts.append(_place(rng, scene, target, c['ring'], c['elev'], (az - jit, az + jit), 0.03))
    return Ts


RIGS = ('head', 'wrist', 'head+wrist', 'stereo', 'stereo+wrist', 'ring')


def sample_rig(rng, scene, n_views, width, height):
    """K (V,3,3), cam_to_world (V,4,4), rig name for `n_views` cameras of a random rig."""
    n_views = int(n_views)
    if not 1 <= n_views <= 8:
        raise ValueError(f'n_views must be 1..8, got {n_views}')
    if n_views == 1:
        rig = 'head' if rng.random() < 0.6 else 'wrist'
    else:
        rig = ['head+wrist', 'stereo', 'ring', 'wrist'][int(rng.choice(4, p=[0.3, 0.3, 0.3, 0.1]))]
        if rig == 'stereo' and n_views > 2:
            rig = 'stereo+wrist'
    Ks, Ts = [], []
    if rig.startswith('stereo'):
        Ks, Ts = _stereo(rng, scene, width, height)
    elif rig in ('head', 'head+wrist'):
        Ks, Ts = [intrinsics(rng, width, height)], [_head(rng, scene)]
    elif rig == 'ring':
        Ts = _ring(rng, scene, n_views)
        Ks = [intrinsics(rng, width, height) for _ in Ts]
    while len(Ts) < n_views:
        Ks.append(intrinsics(rng, width, height))
        Ts.append(_wrist(rng, scene))
    return np.array(Ks), np.array(Ts), rig
