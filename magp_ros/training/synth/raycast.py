"""Vectorised numpy ray casting of a `Scene` through a pinhole camera.

Rays are cast per pixel with direction R K^-1 [u, v, 1] (not normalised), so the ray parameter
of a hit is the z-depth along the optical axis. Each primitive is only tested against the pixels
inside its projected bounding box, which keeps the cost close to the covered area.
"""

import numpy as np

from .scenes import BLOBS, BOX, CHECKER, CYLINDER, PLAIN, SPHERE, STRIPES

_EPS = 1e-6
_NEAR = 1e-3


# The 8 corners of a box as (lo or hi) choices per axis.
_CORNERS = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing='ij')).reshape(3, -1).T > 0


def _pixel_bboxes(lo, hi, K, w2c_R, w2c_t, width, height):
    """Pixel rectangles [u0, u1, v0, v1] (P,4) covering world AABBs; u0 = u1 = 0 if unseen."""
    pts = np.where(_CORNERS[None], hi[:, None], lo[:, None]) @ w2c_R.T + w2c_t  # (P,8,3)
    z = pts[..., 2]
    uv = pts @ K.T
    with np.errstate(divide='ignore', invalid='ignore'):
        u = uv[..., 0] / z
        v = uv[..., 1] / z
    box = np.stack([np.floor(u.min(1)) - 1, np.ceil(u.max(1)) + 2,
                    np.floor(v.min(1)) - 1, np.ceil(v.max(1)) + 2], 1)
    # A box straddling the camera plane may cover any pixel.
    box = np.where((z <= _NEAR).any(1)[:, None], [0, width, 0, height], box)
    box = np.clip(np.nan_to_num(box), 0, [width, width, height, height]).astype(np.int64)
    unseen = (z <= _NEAR).all(1) | (box[:, 0] >= box[:, 1]) | (box[:, 2] >= box[:, 3])
    box[unseen] = 0
    return box


# Intersections in the primitive's local frame. o and d are 3-tuples of components, each a
# scalar or an array (all broadcast together): camera rays share an origin, light rays a
# direction. Return the ray parameter t of the first hit, inf where missed.

def _hit_box(o, d, half):
    """Slab test of the box |x| <= half."""
    tmin, tmax = -np.inf, np.inf
    with np.errstate(divide='ignore', invalid='ignore'):
        for oi, di, hi in zip(o, d, half):
            inv = 1.0 / di
            ta = (-hi - oi) * inv
            tb = (hi - oi) * inv
            tmin = np.maximum(tmin, np.minimum(ta, tb))
            tmax = np.minimum(tmax, np.maximum(ta, tb))
    return np.where((tmax >= tmin) & (tmin > _EPS), tmin, np.inf)


def _hit_cylinder(o, d, half):
    """Vertical cylinder (axis local z, radius half[0], half height half[2]) with caps."""
    r, hz = half[0], half[2]
    ox, oy, oz = o
    dx, dy, dz = d
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(divide='ignore', invalid='ignore'):
        ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        side = (disc >= 0) & (a > 1e-12) & (ts > _EPS) & (np.abs(oz + ts * dz) <= hz)
        t = np.where(side, ts, np.inf)
        above = np.abs(oz) > hz  # only a ray starting beyond a cap plane can enter by a cap
        if np.any(above):
            tc = (np.where(oz > 0, hz, -hz) - oz) / dz
            xc = ox + tc * dx
            yc = oy + tc * dy
            cap = above & (tc > _EPS) & (xc * xc + yc * yc <= r * r)
            t = np.where(cap & (tc < t), tc, t)
    return t


def _hit_sphere(o, d, half):
    """Sphere of radius half[0] at the local origin."""
    ox, oy, oz = o
    dx, dy, dz = d
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - half[0] * half[0]
    disc = b * b - a * c
    with np.errstate(invalid='ignore'):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > _EPS), t, np.inf)


def _to_local(v, rot):
    """Components of world vector(s) v (3-tuple of scalars/arrays) in the frame `rot`."""
    out = []
    for j in range(3):
        acc = 0.0
        for i in range(3):
            if rot[i, j] != 0.0:  # poses are yaw-only: skip the zeros
                acc = acc + v[i] * np.float32(rot[i, j])
        out.append(acc)
    return tuple(out)


_HIT = {BOX: _hit_box, CYLINDER: _hit_cylinder, SPHERE: _hit_sphere}


# Value noise lattice: random values looked up by a mixed integer hash of the cell corner.
# A small table stays in L1 cache; the hash is mixed, so reuse of values shows no pattern.
_TABLE = np.random.default_rng(20240607).random(1 << 12, dtype=np.float32)
_HA, _HB, _HC = np.uint32(374761393), np.uint32(668265263), np.uint32(2246822519)
_HM, _S15, _S20 = np.uint32(2654435761), np.uint32(15), np.uint32(20)


def _lattice(h):
    h = h ^ (h >> _S15)
    return _TABLE.take((h * _HM) >> _S20)


def value_noise(q, seed):
    """Smooth 3D value noise in [0, 1]; q (3,N) float32 (components contiguous), seed (N,)."""
    f = np.floor(q)
    t = q - f
    t = t * t * (3 - 2 * t)
    i = f.astype(np.int32).view(np.uint32)
    hx0 = i[0] * _HA
    hx1 = hx0 + _HA
    hy0 = i[1] * _HB
    hy1 = hy0 + _HB
    hz0 = i[2] * _HC + seed
    tx, ty, tz = t
    out = None
    for hz, wz in ((hz0, 1 - tz), (hz0 + _HC, tz)):
        a, b = hx0 + hz, hx1 + hz
        c00, c10 = _lattice(a + hy0), _lattice(b + hy0)
        c01, c11 = _lattice(a + hy1), _lattice(b + hy1)
        x0 = c00 + tx * (c10 - c00)
        x1 = c01 + tx * (c11 - c01)
        v = wz * (x0 + ty * (x1 - x0))
        out = v if out is None else out + v
    return out


def _fbm(q, seed, octaves=3):
    total = value_noise(q, seed)
    amp, norm = 0.5, 1.0
    for k in range(1, octaves):
        q = q * np.float32(2.0)
        total += amp * value_noise(q, seed + np.uint32(k * 7919))
        norm += amp
        amp *= 0.5
    return total / np.float32(norm)


def shadow_map(scene, res=160):
    """Orthographic depth map of the primitives seen from the (directional) light.

    View independent, so cast shadows agree across views. Enclosure faces do not cast.
    """
    if len(scene.shape) == 0:
        return None
    w = -scene.light_dir
    u = np.cross(w, [0.0, 0.0, 1.0])
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-6 else np.array([1.0, 0.0, 0.0])
    v = np.cross(w, u)
    basis = np.stack([u, v, w])
    lo, hi = scene.aabb
    corners = np.where(_CORNERS[None], hi[:, None], lo[:, None]) @ basis.T  # (P,8,3) in u,v,w
    cmin = corners.reshape(-1, 3).min(0) - [0.01, 0.01, 0.1]
    cmax = corners.reshape(-1, 3).max(0) + [0.01, 0.01, 0.0]
    texel = (cmax[:2] - cmin[:2]).max() / res
    nu, nv = (np.ceil((cmax[:2] - cmin[:2]) / texel).astype(int) + 1).tolist()
    origin = cmin @ basis
    buf = np.full((nv, nu), np.inf, np.float32)
    ii = ((np.arange(nu) + 0.5) * texel).astype(np.float32)
    jj = ((np.arange(nv) + 0.5) * texel).astype(np.float32)
    for k in range(len(scene.shape)):
        cu = (corners[k, :, 0] - cmin[0]) / texel
        cv = (corners[k, :, 1] - cmin[1]) / texel
        i0, i1 = max(int(cu.min()) - 1, 0), min(int(np.ceil(cu.max())) + 1, nu)
        j0, j1 = max(int(cv.min()) - 1, 0), min(int(np.ceil(cv.max())) + 1, nv)
        rk = scene.rot[k]
        ol0, ul, vl = (origin - scene.centre[k]) @ rk, u @ rk, v @ rk
        # Ray origins on the map plane, in the primitive's frame.
        ol = tuple(np.float32(ol0[c]) + ii[None, i0:i1] * np.float32(ul[c])
                   + jj[j0:j1, None] * np.float32(vl[c]) for c in range(3))
        t = _HIT[int(scene.shape[k])](ol, tuple(np.float32(x) for x in w @ rk),
                                      scene.half[k].astype(np.float32))
        np.minimum(buf[j0:j1, i0:i1], t, out=buf[j0:j1, i0:i1])
    return dict(basis=basis.astype(np.float32), origin=origin.astype(np.float32),
                texel=float(texel), buf=np.pad(buf, 1, constant_values=np.inf))


def _shadow(sm, pts, normal):
    """Fraction (N,) in [0, 1] of each point's light blocked, 2x2 filtered."""
    if sm is None:
        return np.zeros(len(pts), np.float32)
    texel = sm['texel']
    # Offset along the normal against self-shadowing ("acne").
    p = (pts + normal * np.float32(1.5 * texel) - sm['origin']) @ sm['basis'].T
    buf = sm['buf']  # padded by one texel of inf: lookups off the map are lit
    nv, nu = buf.shape
    a = np.clip(p[:, 0] / texel + 0.5, 0, nu - 2)  # +1 (pad) - 0.5 (texel centre)
    b = np.clip(p[:, 1] / texel + 0.5, 0, nv - 2)
    s = p[:, 2] - np.float32(texel)
    i0 = a.astype(np.int32)
    j0 = b.astype(np.int32)
    fa = a - i0
    fb = b - j0
    flat = buf.ravel()
    k = j0 * nu + i0
    o00 = flat.take(k) < s
    o10 = flat.take(k + 1) < s
    o01 = flat.take(k + nu) < s
    o11 = flat.take(k + nu + 1) < s
    return (o00 + fa * (o10.astype(np.float32) - o00)) * (1 - fb) + \
        (o01 + fa * (o11.astype(np.float32) - o01)) * fb


def texture(scene, mat, local):
    """Linear albedo (N,3) float32 of material indices `mat` (N,) at local points (N,3)."""
    M = scene.materials
    loc = np.ascontiguousarray(local.T, np.float32)
    off = M.offset32.take(mat, axis=1)
    q = loc * M.freq32.take(mat) + off
    seed = M.seed.take(mat)
    pat = M.pattern.take(mat)
    n = _fbm(q, seed)
    # Smooth noise clusters around 0.5: stretch it; the other patterns are shaped by it.
    s = np.clip((n - 0.5) * 2.2 + 0.5, 0, 1)
    if np.any(pat == CHECKER):
        chk = (np.floor(q).astype(np.int32).sum(axis=0) & 1).astype(np.float32)
        s = np.where(pat == CHECKER, 0.15 + 0.7 * chk + 0.3 * (n - 0.5), s)
    if np.any(pat == STRIPES):
        ph = (q * M.stripe32.take(mat, axis=1)).sum(axis=0) + 1.5 * n
        s = np.where(pat == STRIPES, 0.5 + 0.5 * np.sin(np.float32(2 * np.pi) * ph), s)
    s = np.where(pat == BLOBS, np.clip((n - 0.5) * 8.0 + 0.5, 0, 1), s)
    s = np.where(pat == PLAIN, 0.3 + 0.4 * n, s)
    c0 = M.c0f.take(mat, axis=1)
    col = c0 + s * (M.c1f.take(mat, axis=1) - c0)
    det = value_noise(loc * M.detail32.take(mat) + off, seed + np.uint32(104729))
    col *= 1.0 + M.detailf.take(mat) * (2 * det - 1)
    return col.T


# Linear intensity -> sRGB-ish 8 bit, by table (a power per pixel is slow).
_GAMMA_N = 4096
_GAMMA = np.round(np.linspace(0, 1, _GAMMA_N) ** (1 / 2.2) * 255).astype(np.uint8)
_GAMMA_F = np.linspace(0, 1, _GAMMA_N, dtype=np.float32) ** np.float32(1 / 2.2) * 255


def _rays(K, R, width, height):
    """World ray directions (H,W,3) float32 with unit optical-axis component."""
    Ki = np.linalg.inv(K)
    u = np.arange(width, dtype=float)
    v = np.arange(height, dtype=float)
    # K^-1 [u, v, 1] is affine in u and v.
    cam = (Ki[:, 0][None, None] * u[None, :, None] + Ki[:, 1][None, None] * v[:, None, None]
           + Ki[:, 2][None, None])
    cam /= cam[..., 2:3]
    return (cam @ R.T).astype(np.float32)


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
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(T))) or abs(np.linalg.det(K)) < 1e-12:
        raise ValueError('K must be finite and invertible, cam_to_world finite')
    width, height = int(width), int(height)
    R, o = T[:3, :3], T[:3, 3]
    if np.any(o <= scene.room_lo) or np.any(o >= scene.room_hi):
        raise ValueError(f'camera centre {o} is outside the scene enclosure')
    d = _rays(K, R, width, height)
    o32 = o.astype(np.float32)

    dplanes = tuple(np.ascontiguousarray(np.moveaxis(d, -1, 0)))

    # Enclosure, seen from inside: the nearest exit face (ids 0..5: -x, +x, -y, +y, floor,
    # ceiling).
    tbuf = ibuf = None
    with np.errstate(divide='ignore', invalid='ignore'):
        for ax, di in enumerate(dplanes):
            pos = di > 0
            t = np.where(pos, np.float32(scene.room_hi[ax] - o[ax]),
                         np.float32(scene.room_lo[ax] - o[ax])) / di
            t[np.abs(di) < 1e-12] = np.inf
            face = (2 * ax + pos).astype(np.int32)
            if tbuf is None:
                tbuf, ibuf = t, face
            else:
                closer = t < tbuf
                tbuf = np.where(closer, t, tbuf)
                ibuf = np.where(closer, face, ibuf)

    lo, hi = scene.aabb
    boxes = _pixel_bboxes(lo, hi, K, R.T, -R.T @ o, width, height).tolist()
    rot32 = scene.rot.astype(np.float32)
    half32 = scene.half.astype(np.float32)
    for k, (u0, u1, v0, v1) in enumerate(boxes):
        if u1 == 0:
            continue
        ol = tuple(np.float32(x) for x in (o - scene.centre[k]) @ scene.rot[k])
        dl = _to_local(tuple(x[v0:v1, u0:u1] for x in dplanes), scene.rot[k])
        t = _HIT[int(scene.shape[k])](ol, dl, half32[k])
        tb = tbuf[v0:v1, u0:u1]
        closer = t < tb
        tb[closer] = t[closer]
        ibuf[v0:v1, u0:u1][closer] = 6 + k

    # Shading, per pixel from the winning primitive.
    depth = tbuf
    pts = (o32 + depth[..., None] * d).reshape(-1, 3)
    ids = ibuf.reshape(-1)
    n = pts.shape[0]
    normal = np.zeros((n, 3), np.float32)
    local = pts.copy()
    mat = np.empty(n, np.int64)
    obj = np.full(n, -1, np.int16)

    wall = ids < 6
    f = ids[wall]
    nw = np.zeros((f.size, 3), np.float32)
    nw[np.arange(f.size), f // 2] = np.where(f % 2 == 0, 1.0, -1.0)  # inward
    normal[wall] = nw
    mat[wall] = scene.wall_mat.take(f)

    pr = np.flatnonzero(~wall)
    k = ids[pr] - 6
    if k.size:
        rk = rot32[k]
        loc = np.einsum('nji,nj->ni', rk, pts[pr] - scene.centre.astype(np.float32)[k])
        h = half32[k]
        shp = scene.shape.take(k)
        nl = np.empty_like(loc)
        ar = np.arange(k.size)
        # Box: the face whose slab the point lies on.
        ax = np.argmax(np.abs(loc) / h, axis=1)
        nb = np.zeros_like(loc)
        nb[ar, ax] = np.sign(loc[ar, ax])
        nl[:] = nb
        cyl = np.flatnonzero(shp == CYLINDER)
        if cyl.size:
            lc, hc = loc[cyl], h[cyl]
            rho = np.hypot(lc[:, 0], lc[:, 1])
            # Cap if (relatively) closer to the cap plane than to the side.
            cap = np.abs(lc[:, 2]) / hc[:, 2] > rho / hc[:, 0]
            side = np.stack([lc[:, 0], lc[:, 1], 0 * rho], 1) / np.maximum(rho, 1e-12)[:, None]
            side[cap] = 0
            side[cap, 2] = np.sign(lc[cap, 2])
            nl[cyl] = side
        sph = np.flatnonzero(shp == SPHERE)
        if sph.size:
            nl[sph] = loc[sph] / np.linalg.norm(loc[sph], axis=1, keepdims=True)
        normal[pr] = np.einsum('nij,nj->ni', rk, nl)
        local[pr] = loc
        mat[pr] = scene.mat.take(k)
        obj[pr] = scene.obj.take(k)

    albedo = texture(scene, mat, local)
    lam = np.maximum(normal @ scene.light_dir.astype(np.float32), 0)
    if scene.shadow is None:
        # Texels about as fine as the image's pixels; built once, shared by all views.
        scene.shadow = shadow_map(scene, int(np.clip(1.25 * max(width, height), 48, 384)))
    lam *= 1 - _shadow(scene.shadow, pts, normal)
    shade = np.float32(scene.ambient) + np.float32(scene.diffuse) * lam
    lin = albedo * shade[:, None]
    idx = np.clip(lin * (_GAMMA_N - 1) + 0.5, 0, _GAMMA_N - 1).astype(np.int32)
    if rgb_noise:
        if rng is None:
            raise ValueError('rgb_noise needs an rng')
        img = _GAMMA_F.take(idx) + rng.normal(0.0, rgb_noise, idx.shape).astype(np.float32)
        rgb = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    else:
        rgb = _GAMMA.take(idx)
    ncam = (normal @ R.astype(np.float32)).reshape(height, width, 3)
    return dict(rgb=rgb.reshape(height, width, 3), depth=depth, normal=ncam,
                object_id=obj.reshape(height, width))
