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
        t = _HIT[int(scene.shape[k])](tuple((o - scene.centre[k]) @ rk), tuple(d @ rk),
                                      scene.half[k])
        best = min(best, float(t))
    return best


def _valid(scene, eye, target, sight=True):
    margin = 0.05 * scene.scale
    if np.any(eye <= scene.room_lo + margin) or np.any(eye >= scene.room_hi - margin):
        return False
    if inside_any(scene, eye, margin=0.02 * scene.scale):
        return False
    if not sight:
        return True
    dist = np.linalg.norm(target - eye)
    # The target must not be hidden right behind something close to the camera.
    return _first_hit(scene, eye, (target - eye) / dist) > 0.6 * dist


FALLBACKS = [0]  # count of placements that gave up (for diagnostics)


def _place(rng, scene, target, dist_range, elev_deg, az_range, roll_std, tries=60,
           offset=None):
    """Sample a camera looking at `target`; shrink distance if the room is too tight.

    `offset` (3,) in the camera frame, if given, must be a valid eye position too (the
    second camera of a stereo pair). Returns cam_to_world (4,4).
    """
    for i in range(tries):
        # Late tries: closer, and line of sight no longer required.
        shrink = 0.97 ** i
        dist = rng.uniform(*dist_range) * shrink
        el = np.radians(rng.uniform(*elev_deg))
        # Widen the azimuth range as tries fail (a ring camera may drift off its slot).
        a0, a1 = az_range
        grow = np.radians(3.0) * i if a1 - a0 < 2 * np.pi else 0.0
        az = rng.uniform(a0 - grow, a1 + grow)
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                        np.sin(el)])
        sight = i < tries * 2 // 3
        T = look_at(eye, target, rng.normal(0.0, roll_std))
        if _valid(scene, eye, target, sight) and (
                offset is None or _valid(scene, T[:3, :3] @ offset + eye, target, sight)):
            return T
    FALLBACKS[0] += 1
    # Last resort: any free point of the enclosure at about the wanted distance.
    cand = rng.uniform(scene.room_lo, scene.room_hi, (400, 3))
    want = float(np.mean(dist_range))
    cand = cand[np.argsort(np.abs(np.linalg.norm(cand - target, axis=1) - want))]
    for eye in cand:
        if np.linalg.norm(eye - target) > 0.05 and _valid(scene, eye, target, False) and (
                offset is None or _valid(scene, look_at(eye, target)[:3, :3] @ offset + eye,
                                         target, False)):
            return look_at(eye, target)
    raise RuntimeError(f'no free camera position found in this {scene.kind} scene')


def _target(rng, scene, spread=0.3):
    return scene.focus + rng.uniform(-1, 1, 3) * spread * scene.focus_radius * np.array(
        [1.0, 1.0, 0.3])


def _in_view(p, ref, frac=0.8):
    """True if world point p projects into the central `frac` of reference view (K,T,w,h)."""
    K, T, w, h = ref
    c = T[:3, :3].T @ (p - T[:3, 3])
    if c[2] <= 0:
        return False
    u, v = (K @ c)[:2] / c[2]
    m = (1 - frac) / 2
    return m * w <= u <= (1 - m) * w and m * h <= v <= (1 - m) * h


def _wrist_target(rng, scene, anchor, ref):
    """Target point and its object's radius for a wrist camera.

    An object near `anchor` (the reference view's look-at point) when there is one, else a
    point near it; with a reference view, the target must lie well inside it, so the views
    overlap.
    """
    near = [o for o in scene.objects
            if np.linalg.norm(o['centre'] - anchor) < 0.6 * scene.focus_radius]
    for _ in range(20):
        if near and rng.random() < 0.7:
            o = near[int(rng.integers(len(near)))]
            p = o['centre'] + rng.normal(0, 0.01 * scene.scale, 3)
            rad = 0.5 * float(o['size'].max())
        else:
            p, rad = anchor + rng.uniform(-1, 1, 3) * 0.3 * scene.focus_radius * np.array(
                [1.0, 1.0, 0.3]), 0.0
        if ref is None or _in_view(p, ref):
            return p, rad
    return anchor, 0.0


def _head(rng, scene, offset=None):
    """Head camera cam_to_world and the point it looks at."""
    c = scene.cam
    target = _target(rng, scene)
    return _place(rng, scene, target, c['head'], c['elev'], c['az'], 0.03, offset=offset), target


def _wrist(rng, scene, anchor, ref):
    c = scene.cam
    el = (max(c['elev'][0], 10.0), min(c['elev'][1] + 10.0, 88.0))
    target, rad = _wrist_target(rng, scene, anchor, ref)
    # Distances are from the object's surface, roughly.
    dist = (c['wrist'][0] + rad, c['wrist'][1] + rad)
    az = c['az']
    if ref is not None:
        # Same side as the reference camera, as a robot's head and wrist are.
        e = ref[1][:3, 3] - target
        a = np.arctan2(e[1], e[0])
        az = (a - np.radians(75), a + np.radians(75))
    return _place(rng, scene, target, dist, el, az, 0.6), target


def _stereo(rng, scene, width, height):
    """Rectified pair: same K and rotation, right camera offset along the left's x axis."""
    c = scene.cam
    K = intrinsics(rng, width, height, (50.0, 90.0))
    base = np.array([rng.uniform(*c['baseline']), 0.0, 0.0])
    left, target = _head(rng, scene, offset=base)
    right = left.copy()
    right[:3, 3] += left[:3, :3] @ base
    return [K, K.copy()], [left, right], target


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
    return Ts, target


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
    Ks, Ts, anchor = [], [], scene.focus
    if rig.startswith('stereo'):
        Ks, Ts, anchor = _stereo(rng, scene, width, height)
    elif rig in ('head', 'head+wrist'):
        T, anchor = _head(rng, scene)
        Ks, Ts = [intrinsics(rng, width, height)], [T]
    elif rig == 'ring':
        Ts, anchor = _ring(rng, scene, n_views)
        Ks = [intrinsics(rng, width, height) for _ in Ts]
    while len(Ts) < n_views:
        K = intrinsics(rng, width, height)
        ref = (Ks[0], Ts[0], width, height) if Ts else None
        T, target = _wrist(rng, scene, anchor, ref)
        if not Ts:
            anchor = target  # a wrist-only rig: later views look where the first one does
        Ks.append(K)
        Ts.append(T)
    return np.array(Ks), np.array(Ts), rig
