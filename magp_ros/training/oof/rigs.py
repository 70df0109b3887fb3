"""Camera rigs for the out-of-family scenes.

  pair        two free cameras on a common target: baseline 0.1x..3x the target's depth in view
              0, 0..60 degrees between the optical axes, each camera its own K
  head+wrist  a head camera 0.9-2.8 m from the work area looking down, and a wide-angle wrist
              camera 0.3-0.7 m from a point near it, steep and rolled
  ring        3-4 cameras of one K on an arc around a target, 25-90 degrees apart
  stereo      a rectified pair: same K and rotation, right camera along the left's +x
              (baseline 5-35 cm)

cam_to_world is OpenCV optical (x right, y down, z forward); K has pixel centres at integers.
"""

import numpy as np

from .builder import loguniform
from .geometry import cast
from .render import depth_only

RIGS = ('pair', 'head+wrist', 'ring', 'stereo')
TWO_VIEW_RIGS = ('pair', 'head+wrist', 'stereo')
MAX_TRIES = 400


class RigError(RuntimeError):
    pass


def intrinsics(rng, height, width, hfov_deg=(45.0, 95.0)):
    hf = np.radians(rng.uniform(*hfov_deg))
    fx = (width / 2) / np.tan(hf / 2)
    return np.array([[fx, 0.0, (width - 1) / 2 + rng.normal(0, 0.02 * width)],
                     [0.0, fx * rng.uniform(0.98, 1.02), (height - 1) / 2 + rng.normal(0, 0.02 * height)],
                     [0.0, 0.0, 1.0]])


def look_at(eye, target, roll=0.0):
    """cam_to_world (4,4) of a camera at eye whose optical axis passes through target, image
    'up' towards world +z, then rolled by `roll` radians about the optical axis."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.995 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.stack([c * x + s * y, -s * x + c * y, z], 1)
    T[:3, 3] = eye
    return T


def unit(az, el):
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def rotate(v, axis, angle):
    """Rodrigues rotation of v about unit axis."""
    return (v * np.cos(angle) + np.cross(axis, v) * np.sin(angle)
            + axis * np.dot(axis, v) * (1 - np.cos(angle)))


def valid(scene, K, T, height, width, target=None, radius=0.0, min_depth=0.25):
    """Camera inside the free space, target (if given) in direct sight, nothing nearer than
    min_depth in most of the image, median depth 0.3-10 m, at least 45 % of pixels hit."""
    eye = T[:3, 3]
    if np.any(eye < scene.free_lo) or np.any(eye > scene.free_hi):
        return False
    if target is not None:
        v = target - eye
        dist = np.linalg.norm(v)
        t, _ = cast(scene.geo, eye, (v / dist)[None])
        if t[0] < dist - radius - 0.05:
            return False
    dep = depth_only(scene, K, T, height, width, step=8)
    fin = np.isfinite(dep)
    if fin.mean() < 0.45 or (dep[fin] < min_depth).mean() > 0.03:
        return False
    return 0.3 <= np.median(dep[fin]) <= 10.0


def _target(rng, scene):
    p, r, n = scene.targets[int(rng.integers(len(scene.targets)))]
    return p + rng.normal(0, 0.1 * r, 3), r, n


def _azimuth(rng, normal, spread_deg=70.0):
    if normal is None:
        return rng.uniform(0, 2 * np.pi)
    return np.arctan2(normal[1], normal[0]) + np.radians(rng.uniform(-spread_deg, spread_deg))


def _pair(rng, scene, h, w):
    K = np.stack([intrinsics(rng, h, w), intrinsics(rng, h, w)])
    for i in range(MAX_TRIES):
        if i % 50 == 0:
            ratio = loguniform(rng, 0.1, 3.0)
        p, rad, n = _target(rng, scene)
        th = np.radians(min(60.0, np.degrees(np.arcsin(min(ratio, 1.0)))) * np.sqrt(rng.uniform()))
        d0 = loguniform(rng, *scene.dist) * (1.0 if ratio < 1 else rng.uniform(0.35, 1.0))
        d1 = d0 * (np.cos(th) + np.sqrt(max(ratio ** 2 - np.sin(th) ** 2, 0.0)))
        if d1 > 10.0:
            continue
        u0 = unit(_azimuth(rng, n), np.radians(rng.uniform(*scene.elev_deg)))
        e1 = np.array([0.0, 0.0, 1.0]) - u0 * u0[2]  # rotating about this changes azimuth
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u0, e1)
        phi = rng.normal(0, 0.5)
        u1 = rotate(u0, np.cos(phi) * e1 + np.sin(phi) * e2, th * rng.choice([-1, 1]))
        eye0, eye1 = p + d0 * u0, p + d1 * u1
        T0 = look_at(eye0, p + rng.normal(0, 0.03 * d0, 3), rng.normal(0, np.radians(3)))
        T1 = look_at(eye1, p + rng.normal(0, 0.03 * d0, 3), rng.normal(0, np.radians(3)))
        if valid(scene, K[0], T0, h, w, p, rad) and valid(scene, K[1], T1, h, w, p, rad):
            return K, np.stack([T0, T1]), p
    raise RigError('pair')


def _head_wrist(rng, scene, h, w):
    K = np.stack([intrinsics(rng, h, w, (50, 80)), intrinsics(rng, h, w, (70, 110))])
    lo, hi = scene.elev_deg
    for _ in range(MAX_TRIES):
        p, rad, n = _target(rng, scene)
        az = _azimuth(rng, n, 50.0)
        d0 = rng.uniform(max(0.9, scene.dist[0]), max(1.2, min(2.8, scene.dist[1])))
        eye0 = p + d0 * unit(az, np.radians(rng.uniform(max(lo, 15.0), max(hi, 30.0))))
        T0 = look_at(eye0, p, rng.normal(0, np.radians(2)))
        q = p + rng.normal(0, 0.08, 3)
        eye1 = q + rng.uniform(0.3, 0.7) * unit(az + rng.uniform(-1.6, 1.6),
                                                np.radians(rng.uniform(max(lo, 20.0), 80.0)))
        T1 = look_at(eye1, q, rng.uniform(-np.pi / 2, np.pi / 2))
        if valid(scene, K[0], T0, h, w, p, rad) and \
                valid(scene, K[1], T1, h, w, q, rad + 0.1, min_depth=0.1):
            return K, np.stack([T0, T1]), p
    raise RigError('head+wrist')


def _ring(rng, scene, h, w):
    n_cams = int(rng.choice([3, 4]))
    K = intrinsics(rng, h, w, (50, 85))
    for _ in range(MAX_TRIES):
        p, rad, n = _target(rng, scene)
        r = loguniform(rng, *scene.dist)
        step = np.radians(rng.uniform(25, 90))
        az0 = _azimuth(rng, n, 40.0) - step * (n_cams - 1) / 2
        el = np.radians(rng.uniform(*scene.elev_deg))
        Ts = []
        for k in range(n_cams):
            eye = p + r * rng.uniform(0.85, 1.15) * unit(az0 + k * step,
                                                         el + np.radians(rng.normal(0, 5)))
            T = look_at(eye, p + rng.normal(0, 0.03 * r, 3), rng.normal(0, np.radians(3)))
            if not valid(scene, K, T, h, w, p, rad):
                break
            Ts.append(T)
        if len(Ts) == n_cams:
            return np.stack([K] * n_cams), np.stack(Ts), p
    raise RigError('ring')


def _stereo(rng, scene, h, w):
    K = intrinsics(rng, h, w, (50, 90))
    for _ in range(MAX_TRIES):
        p, rad, n = _target(rng, scene)
        d = loguniform(rng, *scene.dist)
        eye = p + d * unit(_azimuth(rng, n, 60.0), np.radians(rng.uniform(*scene.elev_deg)))
        T0 = look_at(eye, p, rng.normal(0, np.radians(2)))
        T1 = T0.copy()
        T1[:3, 3] += rng.uniform(0.05, 0.35) * T0[:3, 0]
        if valid(scene, K, T0, h, w, p, rad) and valid(scene, K, T1, h, w):
            return np.stack([K, K]), np.stack([T0, T1]), p
    raise RigError('stereo')


_RIG = {'pair': _pair, 'head+wrist': _head_wrist, 'ring': _ring, 'stereo': _stereo}


def sample_rig(rng, scene, rig, height, width):
    """K (V,3,3), cam_to_world (V,4,4) and metadata (baseline, baseline_over_depth and
    axis_angle_deg of views 0 and 1; the target's z-depth in view 0)."""
    if rig not in _RIG:
        raise ValueError(f'rig must be one of {RIGS}, got {rig!r}')
    K, T, p = _RIG[rig](rng, scene, height, width)
    base = float(np.linalg.norm(T[1, :3, 3] - T[0, :3, 3]))
    depth = float((p - T[0, :3, 3]) @ T[0, :3, 2])
    cosang = np.clip(T[0, :3, 2] @ T[1, :3, 2], -1.0, 1.0)
    return K, T, {'baseline_m': base, 'target_depth': depth,
                  'baseline_over_depth': base / depth,
                  'axis_angle_deg': float(np.degrees(np.arccos(cosang)))}
