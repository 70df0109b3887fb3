"""Vectorised numpy ray casting of a `Scene` through a pinhole camera.

Rays are cast per pixel with direction R K^-1 [u, v, 1] (not normalised), so the ray parameter
of a hit is the z-depth along the optical axis. Each primitive is only tested against the pixels
inside its projected bounding box, which keeps the cost close to the covered area.
"""

import numpy as np

from .scenes import BOX, CYLINDER, NOISE, CHECKER, STRIPES, BLOBS, PLAIN  # noqa: F401

_EPS = 1e-6
_NEAR = 1e-3


def _pixel_bbox(lo, hi, K, w2c_R, w2c_t, width, height):
    """Pixel rectangle (u0, u1, v0, v1) covering a world AABB, or None if not visible."""
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing='ij')).reshape(3, -1).T
    pts = np.where(corners, hi, lo) @ w2c_R.T + w2c_t
    z = pts[:, 2]
    if np.all(z <= _NEAR):
        return None
    if np.any(z <= _NEAR):
        return 0, width, 0, height
    uv = pts @ K.T
    u = uv[:, 0] / z
    v = uv[:, 1] / z
    u0 = max(int(np.floor(u.min())) - 1, 0)
    u1 = min(int(np.ceil(u.max())) + 2, width)
    v0 = max(int(np.floor(v.min())) - 1, 0)
    v1 = min(int(np.ceil(v.max())) + 2, height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _hit_box(o, d, half):
    """Slab test in the local frame; o (3,), d (...,3). Returns t (...), inf where missed."""
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
        tmin = np.minimum(t1, t2).max(axis=-1)
        tmax = np.maximum(t1, t2).min(axis=-1)
    ok = (tmax >= tmin) & (tmin > _EPS)
    return np.where(ok, tmin, np.inf)


def _hit_cylinder(o, d, half):
    """Vertical cylinder (axis local z) with caps; o (3,), d (...,3)."""
    r, hz = half[0], half[2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = o[0] * dx + o[1] * dy
    c = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - a * c
    with np.errstate(divide='ignore', invalid='ignore'):
        ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        side = (disc >= 0) & (a > 1e-12) & (ts > _EPS) & (np.abs(o[2] + ts * dz) <= hz)
        t = np.where(side, ts, np.inf)
        if abs(o[2]) > hz:
            zc = hz if o[2] > 0 else -hz
            tc = (zc - o[2]) / dz
            xc = o[0] + tc * dx
            yc = o[1] + tc * dy
            cap = (tc > _EPS) & (xc * xc + yc * yc <= r * r)
            t = np.where(cap & (tc < t), tc, t)
    return t


def _hit_sphere(o, d, half):
    r = half[0]
    a = np.einsum('...i,...i->...', d, d)
    b = d @ o
    c = o @ o - r * r
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > _EPS), t, np.inf)


_HIT = {BOX: _hit_box, CYLINDER: _hit_cylinder, 2: _hit_sphere}


def _hash(ix, iy, iz, seed):
    """Integer lattice hash -> float in [0, 1)."""
    h = ix * np.uint32(374761393) + iy * np.uint32(668265263) + iz * np.uint32(2246822519) + seed
    h = (h ^ (h >> np.uint32(13))) * np.uint32(1274126177)
    h = h ^ (h >> np.uint32(16))
    return (h & np.uint32(0xFFFFFF)).astype(np.float32) * np.float32(1.0 / 2**24)


def value_noise(q, seed):
    """Smooth 3D value noise in [0, 1]; q (N,3) float, seed (N,) uint32."""
    f = np.floor(q)
    t = (q - f).astype(np.float32)
    t = t * t * (3 - 2 * t)
    i = f.astype(np.int64).astype(np.uint32)
    ix, iy, iz = i[:, 0], i[:, 1], i[:, 2]
    one = np.uint32(1)
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
    out = 0.0
    for cz in (0, 1):
        z = iz + one if cz else iz
        wz = tz if cz else 1 - tz
        acc = 0.0
        for cy in (0, 1):
            y = iy + one if cy else iy
            wy = ty if cy else 1 - ty
            a = _hash(ix, y, z, seed)
            b = _hash(ix + one, y, z, seed)
            acc = acc + wy * (a + tx * (b - a))
        out = out + wz * acc
    return out


def _fbm(q, seed, octaves=3):
    total = 0.0
    amp = 1.0
    norm = 0.0
    for k in range(octaves):
        total = total + amp * value_noise(q, seed + np.uint32(k * 7919))
        norm += amp
        amp *= 0.5
        q = q * 2.0
    return total / norm


def texture(scene, mat, local):
    """Linear albedo (N,3) of material indices `mat` (N,) at local 3D points (N,3)."""
    M = scene.materials
    q = local * M.freq[mat, None] + M.offset[mat]
    seed = M.seed[mat]
    pat = M.pattern[mat]
    n = _fbm(q, seed)
    s = np.ones_like(n) * 0.5
    # Contrast-stretch the smooth noise, it clusters around 0.5.
    s = np.where(pat == NOISE, np.clip((n - 0.5) * 2.2 + 0.5, 0, 1), s)
    chk = (np.floor(q).astype(np.int64).sum(axis=1) & 1).astype(np.float32)
    s = np.where(pat == CHECKER, 0.15 + 0.7 * chk + 0.3 * (n - 0.5), s)
    st = 0.5 + 0.5 * np.sin(2 * np.pi * (np.einsum('ni,ni->n', q, M.stripe_dir[mat])
                                         + 1.5 * n))
    s = np.where(pat == STRIPES, st, s)
    bl = np.clip((n - 0.5) * 8.0 + 0.5, 0, 1)
    s = np.where(pat == BLOBS, bl, s)
    s = np.where(pat == PLAIN, 0.3 + 0.4 * n, s)
    s = s.astype(np.float32)[:, None]
    col = M.c0[mat] * (1 - s) + M.c1[mat] * s
    qd = local * M.detail_freq[mat, None] + M.offset[mat]
    det = value_noise(qd, seed + np.uint32(104729))
    col = col * (1.0 + M.detail[mat, None] * (2 * det[:, None] - 1))
    return np.clip(col, 0.0, 1.0)


def render(scene, K, cam_to_world, width, height, rng=None, rgb_noise=0.0):
    """Ray-cast `scene` through pinhole K (3,3) at pose cam_to_world (4,4, OpenCV optical).

    Returns dict: rgb (H,W,3) uint8, depth (H,W) float32 z-depth in metres (finite, > 0),
    normal (H,W,3) float32 unit normals in the camera frame, object_id (H,W) int16
    (-1 background/static, else index into scene.objects). `rgb_noise` adds Gaussian sensor
    noise of that std (0..255 units), drawn from `rng`.
    """
    K = np.asarray(K, float)
    T = np.asarray(cam_to_world, float)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise ValueError(f'K must be 3x3 and cam_to_world 4x4, got {K.shape} and {T.shape}')
    width, height = int(width), int(height)
    R, o = T[:3, :3], T[:3, 3]
    if np.any(o <= scene.room_lo) or np.any(o >= scene.room_hi):
        raise ValueError(f'camera centre {o} is outside the scene enclosure')
    w2c_R, w2c_t = R.T, -R.T @ o

    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    dcam = pix @ np.linalg.inv(K).T
    dcam /= dcam[..., 2:3]
    d = dcam @ R.T  # (H,W,3) world directions with unit optical-axis component

    # Enclosure, seen from inside: the nearest exit face.
    with np.errstate(divide='ignore', invalid='ignore'):
        tt = np.where(d > 0, (scene.room_hi - o) / d, (scene.room_lo - o) / d)
    tt = np.where(np.abs(d) < 1e-12, np.inf, tt)
    axis = np.argmin(tt, axis=-1)
    tbuf = np.take_along_axis(tt, axis[..., None], -1)[..., 0]
    dax = np.take_along_axis(d, axis[..., None], -1)[..., 0]
    ibuf = (2 * axis + (dax > 0)).astype(np.int64)  # face ids 0..5

    lo, hi = scene.aabb
    for k in range(len(scene.shape)):
        bb = _pixel_bbox(lo[k], hi[k], K, w2c_R, w2c_t, width, height)
        if bb is None:
            continue
        u0, u1, v0, v1 = bb
        rk = scene.rot[k]
        dl = d[v0:v1, u0:u1] @ rk
        ol = (o - scene.centre[k]) @ rk
        t = _HIT[int(scene.shape[k])](ol, dl, scene.half[k])
        tb = tbuf[v0:v1, u0:u1]
        closer = t < tb
        tb[closer] = t[closer]
        ibuf[v0:v1, u0:u1][closer] = 6 + k

    # Shading, per pixel from the winning primitive.
    depth = tbuf
    pts = (o + depth[..., None] * d).reshape(-1, 3)
    ids = ibuf.reshape(-1)
    n = pts.shape[0]
    normal = np.zeros((n, 3))
    local = pts.copy()
    mat = np.empty(n, np.int64)
    obj = np.full(n, -1, np.int16)

    wall = ids < 6
    f = ids[wall]
    nw = np.zeros((f.size, 3))
    nw[np.arange(f.size), f // 2] = np.where(f % 2 == 0, 1.0, -1.0)  # inward
    normal[wall] = nw
    mat[wall] = scene.wall_mat[f]

    pr = ~wall
    k = ids[pr] - 6
    if k.size:
        rk = scene.rot[k]
        loc = np.einsum('nji,nj->ni', rk, pts[pr] - scene.centre[k])
        h = scene.half[k]
        shp = scene.shape[k]
        # Box: the face whose slab the point lies on.
        ax = np.argmax(np.abs(loc) / h, axis=1)
        nb = np.zeros_like(loc)
        nb[np.arange(k.size), ax] = np.sign(loc[np.arange(k.size), ax])
        # Cylinder: cap if closer (relatively) to the cap plane than to the side.
        rho = np.hypot(loc[:, 0], loc[:, 1])
        cap = np.abs(loc[:, 2]) / h[:, 2] > rho / h[:, 0]
        nc = np.where(cap[:, None], np.stack([0 * rho, 0 * rho, np.sign(loc[:, 2])], 1),
                      np.stack([loc[:, 0], loc[:, 1], 0 * rho], 1) / np.maximum(rho, 1e-12)[:, None])
        ns = loc / np.linalg.norm(loc, axis=1, keepdims=True)
        nl = np.where((shp == BOX)[:, None], nb, np.where((shp == CYLINDER)[:, None], nc, ns))
        normal[pr] = np.einsum('nij,nj->ni', rk, nl)
        local[pr] = loc
        mat[pr] = scene.mat[k]
        obj[pr] = scene.obj[k]

    albedo = texture(scene, mat, local)
    lam = np.maximum(normal @ scene.light_dir, 0.0)
    shade = (scene.ambient + scene.diffuse * lam).astype(np.float32)
    lin = albedo * shade[:, None]
    img = np.clip(lin, 0, 1) ** (1 / 2.2) * 255.0
    if rgb_noise:
        if rng is None:
            raise ValueError('rgb_noise needs an rng')
        img = img + rng.normal(0.0, rgb_noise, img.shape)
    rgb = np.clip(img + 0.5, 0, 255).astype(np.uint8).reshape(height, width, 3)
    ncam = (normal @ R).astype(np.float32).reshape(height, width, 3)
    return dict(rgb=rgb, depth=depth.astype(np.float32), normal=ncam,
                object_id=obj.reshape(height, width))
