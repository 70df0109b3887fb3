"""Primitives and vectorised ray casting for the out-of-family scenes (numpy only).

Every primitive has a local frame: centre c and rotation R (columns = local axes in world), so
a world point p has local coordinates (p - c) @ R. Shapes, in local coordinates:
  box       |x| <= hx, |y| <= hy, |z| <= hz
  cylinder  x^2 + y^2 <= r^2 (r = hx), |z| <= hz, capped
  sphere    |p| <= r (r = hx)
  rect      z = 0, |x| <= hx, |y| <= hy (a one-sided-looking, two-sided-hit rectangle)

All primitives of one shape are intersected at once against a chunk of rays, as (P, N) arrays,
so a scene of ~100 primitives costs a few numpy calls per chunk, whatever the ray count.
"""

import numpy as np

BOX, CYLINDER, SPHERE, RECT = 0, 1, 2, 3
SHAPES = (BOX, CYLINDER, SPHERE, RECT)
NEAR = 1e-4
CHUNK = 1024
_TINY = 1e-12  # float32 keeps 1e-12 (normal range to ~1e-38)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def frame(normal, xdir):
    """Rotation whose local z is `normal` and local x is `xdir` made orthogonal to it."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    x = np.asarray(xdir, float) - np.dot(xdir, n) * n
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(n, x), n], 1)


class Geometry:
    """A growing list of primitives, compiled to per-shape arrays on first cast."""

    def __init__(self):
        self.shape, self.centre, self.rot, self.half, self.mat = [], [], [], [], []
        self._compiled = None

    def __len__(self):
        return len(self.shape)

    def add(self, shape, centre, half, rot=None, mat=0):
        self.shape.append(int(shape))
        self.centre.append(np.asarray(centre, float))
        h = np.broadcast_to(np.asarray(half, float), (3,)).copy()
        self.half.append(h)
        self.rot.append(np.eye(3) if rot is None else np.asarray(rot, float))
        self.mat.append(int(mat))
        self._compiled = None
        return len(self.shape) - 1

    def compile(self):
        if self._compiled is None:
            self.S = np.array(self.shape, np.int64)
            self.C = np.array(self.centre).reshape(-1, 3)
            self.R = np.array(self.rot).reshape(-1, 3, 3)
            self.H = np.array(self.half).reshape(-1, 3)
            self.M = np.array(self.mat, np.int64)
            r = np.linalg.norm(self.H, axis=1)  # bounding-sphere radii
            r = np.where(self.S == SPHERE, self.H[:, 0], r)
            r = np.where(self.S == CYLINDER, np.hypot(self.H[:, 0], self.H[:, 2]), r)
            self.B = np.where(self.S == RECT, np.hypot(self.H[:, 0], self.H[:, 1]), r)
            self._compiled = {s: np.nonzero(self.S == s)[0] for s in SHAPES}
        return self._compiled


# Per-shape hit distances. ol: (P,N,3) or (P,1,3) local origins, dl: (P,N,3) local directions,
# h: (P,1,3) half sizes. Return (P,N) ray parameters of the first hit beyond NEAR, inf if none.

def _t_box(ol, dl, h):
    d = np.where(np.abs(dl) < _TINY, _TINY, dl)
    inv = 1.0 / d
    ta = (-h - ol) * inv
    tb = (h - ol) * inv
    lo = np.minimum(ta, tb)
    hi = np.maximum(ta, tb)
    # explicit 3-way max/min: numpy's reductions over a length-3 last axis are slow
    tn = np.maximum(np.maximum(lo[..., 0], lo[..., 1]), lo[..., 2])
    tf = np.minimum(np.minimum(hi[..., 0], hi[..., 1]), hi[..., 2])
    t = np.where(tn > NEAR, tn, tf)
    return np.where((tf >= tn) & (t > NEAR), t, np.inf)


def _t_cylinder(ol, dl, h):
    r = h[..., 0]
    hz = h[..., 2]
    ox, oy, oz = ol[..., 0], ol[..., 1], ol[..., 2]
    dx, dy, dz = dl[..., 0], dl[..., 1], dl[..., 2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    a_s = np.where(a < _TINY, _TINY, a)
    best = np.full(np.broadcast_shapes(ox.shape, dx.shape), np.inf)
    side_ok = (disc >= 0) & (a >= _TINY)
    for t in ((-b - sq) / a_s, (-b + sq) / a_s):
        ok = side_ok & (t > NEAR) & (np.abs(oz + t * dz) <= hz)
        best = np.where(ok & (t < best), t, best)
    dz_s = np.where(np.abs(dz) < _TINY, _TINY, dz)
    for zc in (hz, -hz):
        t = (zc - oz) / dz_s
        x = ox + t * dx
        y = oy + t * dy
        ok = (t > NEAR) & (x * x + y * y <= r * r)
        best = np.where(ok & (t < best), t, best)
    return best


def _t_sphere(ol, dl, h):
    r = h[..., 0]
    def dot(p, q):
        return p[..., 0] * q[..., 0] + p[..., 1] * q[..., 1] + p[..., 2] * q[..., 2]
    a = dot(dl, dl)
    b = dot(ol, dl)
    c = dot(ol, ol) - r * r
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    t = (-b - sq) / a
    t = np.where(t > NEAR, t, (-b + sq) / a)
    return np.where((disc >= 0) & (t > NEAR), t, np.inf)


def _t_rect(ol, dl, h):
    dz = np.where(np.abs(dl[..., 2]) < _TINY, _TINY, dl[..., 2])
    t = -ol[..., 2] / dz
    x = ol[..., 0] + t * dl[..., 0]
    y = ol[..., 1] + t * dl[..., 1]
    ok = (t > NEAR) & (np.abs(x) <= h[..., 0]) & (np.abs(y) <= h[..., 1])
    return np.where(ok, t, np.inf)


_HIT = {BOX: _t_box, CYLINDER: _t_cylinder, SPHERE: _t_sphere, RECT: _t_rect}


def _candidates(geo, origin, d):
    """Primitives that rays (origins, directions d) of one coherent chunk may hit: each ray's
    origin lies within a ball (m, rho) and its direction within a cone (axis a, half-angle
    alpha), so a ray from m in the same direction hits the primitive's bounding sphere grown
    by rho. Conservative; returns None (test everything) when the cone is too wide."""
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    a = u.mean(0)
    na = np.linalg.norm(a)
    if na < 1e-6:
        return None
    a /= na
    alpha = np.arccos(np.clip((u @ a).min(), -1.0, 1.0))
    if alpha > np.radians(75):
        return None
    if origin.ndim == 1:
        m, rho = origin, 0.0
    else:
        m = origin.mean(0)
        rho = np.linalg.norm(origin - m, axis=1).max()
    w = geo.C - m
    dist = np.linalg.norm(w, axis=1)
    r = geo.B + rho + 1e-6
    inside = dist <= r
    with np.errstate(invalid='ignore', divide='ignore'):
        theta = np.arccos(np.clip((w @ a) / dist, -1.0, 1.0))
        spread = np.arcsin(np.clip(r / dist, 0.0, 1.0))
    return inside | (theta - spread <= alpha)


def cast(geo, origin, dirs):
    """First hits of rays origin + t * dirs (t > NEAR). Either origin (3,) shared and dirs
    (N,3), or origins (N,3) and dirs (N,3) or (3,) shared; dirs need not be unit. Returns t
    (N,) (inf = miss) and primitive index (N,) (-1 = miss). Chunks of CHUNK consecutive rays
    are culled together: order rays coherently (image tiles). Computed in float32."""
    groups = geo.compile()
    origin = np.asarray(origin, float)
    dirs = np.asarray(dirs, float)
    n = max(len(origin) if origin.ndim == 2 else 1, len(dirs) if dirs.ndim == 2 else 1)
    t_best = np.full(n, np.inf)
    i_best = np.full(n, -1, np.int64)
    f32 = {s: (geo.C[idx].astype(np.float32), geo.R[idx].astype(np.float32),
               geo.H[idx][:, None, :].astype(np.float32)) for s, idx in groups.items()}
    for s0 in range(0, n, CHUNK):
        sl = slice(s0, min(n, s0 + CHUNK))
        o = origin if origin.ndim == 1 else origin[sl]
        d = dirs if dirs.ndim == 1 else dirs[sl]
        keep = _candidates(geo, o, np.atleast_2d(d))
        m = sl.stop - sl.start
        tb = t_best[sl]
        ib = i_best[sl]
        o32, d32 = o.astype(np.float32), d.astype(np.float32)
        for shape, idx in groups.items():
            C, R, H = f32[shape]
            if keep is not None:
                sel = keep[idx]
                idx, C, R, H = idx[sel], C[sel], R[sel], H[sel]
            if len(idx) == 0:
                continue
            ol = (o32[None] if o.ndim == 2 else o32) - C[:, None]
            ol = ol @ R  # (P,N,3) or (P,1,3)
            dl = d32[None] @ R if d.ndim == 2 else (d32 @ R)[:, None]
            t = _HIT[shape](ol, dl, H)
            if t.shape[1] != m:
                t = np.broadcast_to(t, (len(idx), m))
            k = t.argmin(0)
            tk = t[k, np.arange(m)]
            better = tk < tb
            tb[better] = tk[better]
            ib[better] = idx[k[better]]
    return t_best, i_best


def surface(geo, idx, points, dirs):
    """Normals and local coordinates at hit points. idx (N,) valid primitive indices, points
    (N,3) world hit points, dirs (N,3) ray directions. Returns world unit normals facing the
    ray (N,3), local points (N,3), local normals (N,3)."""
    geo.compile()
    S, C, R, H = geo.S[idx], geo.C[idx], geo.R[idx], geo.H[idx]
    pl = np.einsum('nk,nkj->nj', points - C, R)
    nl = np.zeros_like(pl)
    # box: the face whose slab the point is nearest to
    q = np.abs(pl) / np.maximum(H, 1e-9)
    k = q.argmax(1)
    box_n = np.zeros_like(pl)
    box_n[np.arange(len(pl)), k] = np.sign(pl[np.arange(len(pl)), k])
    # cylinder: cap or side, whichever surface the point lies closer to
    rho = np.hypot(pl[:, 0], pl[:, 1])
    cap = np.abs(np.abs(pl[:, 2]) - H[:, 2]) < np.abs(rho - H[:, 0])
    cyl_n = np.where(cap[:, None], np.stack([0 * rho, 0 * rho, np.sign(pl[:, 2])], 1),
                     np.stack([pl[:, 0], pl[:, 1], 0 * rho], 1) / np.maximum(rho, 1e-9)[:, None])
    sph_n = pl / np.maximum(np.linalg.norm(pl, axis=1), 1e-9)[:, None]
    rect_n = np.tile([0.0, 0.0, 1.0], (len(pl), 1))
    for shape, val in ((BOX, box_n), (CYLINDER, cyl_n), (SPHERE, sph_n), (RECT, rect_n)):
        m = S == shape
        nl[m] = val[m]
    nw = np.einsum('nij,nj->ni', R, nl)
    flip = (nw * dirs).sum(1) > 0
    nw[flip] *= -1
    return nw, pl, nl
