"""Quasi-dense depth for a posed pair from its verified feature matches: seeded growth.

Feature triangulation (`magp_ros.triangulate`) leaves a view of a wide-baseline rig (head +
wrist) with a few dozen to a few hundred samples, and semi-global matching fails there
(`magp_ros.stereo`: its fronto-parallel windows foreshorten). Matches are not needed
everywhere, though: a verified sample's neighbours on the same surface lie at nearly its
depth. Growth (as in Lhuillier and Quan's quasi-dense matching) tries, at each unassigned
cell of a lattice next to assigned ones, its neighbours' depths (a little nearer, the same,
a little farther) on a few surface orientations, and keeps the best when the cell's patch
correlates with the other view through that plane (ZNCC) and does so clearly better there
than half a cell nearer or farther along the epipolar line. Textureless cells are never
taken: their correlation decides nothing. A cell grown in one view is a match in the other
too, so `densify` carries it there and grows again from it.

All depths come from the given poses, so they scale exactly with the given translations.
On 40 validation scenes (2 views, 320x240, camera given, no depth) the views of non-stereo
rigs get 5-15x the samples, median error 0.3-0.5 %, and image+camera delta<1.25 went 0.692 ->
0.714; a 320x240 call costs about 1.4x.
"""
from __future__ import annotations

import numpy as np

from magp_ros import triangulate as tri

STEP = 4             # lattice step, pixels of the grey image (`triangulate.grey_image`)
RADIUS = 3           # (2r+1)^2 patches
MIN_ZNCC = 0.85      # a grown cell's patch must correlate at least this well
MIN_STD = 1.0        # grey levels: flatter patches are textureless
PEAK_MARGIN = 0.05   # ...and this much better than half a cell nearer or farther on its epipolar line
DEPTH_STEPS = (0.98, 1.0, 1.02)
MAX_ITERS = 60
ROUNDS = 2           # growth, carried into the other views, grown again from there


def _normals(rays, R):
    """Candidate surface normals (M,4,3) in camera i: fronto-parallel and the world axes
    (rows of the camera-to-world rotation R), each turned to face the camera."""
    m = len(rays)
    out = [-rays]
    for axis in R:
        n = np.broadcast_to(axis, (m, 3))
        out.append(np.where((n * rays).sum(1, keepdims=True) < 0, n, -n))
    return np.stack(out, 1)


def plane_zncc(grey_i, grey_j, uv, z, n, K_i, K_j, T_ij, a, na):
    """ZNCC (M,C) of view i's patches around uv (M,2) (zero-mean a (M,P), norms na (M,)) with
    view j through the planes at depth z (M,C) with normals n (M,C,3) (camera i); -1 where a
    patch leaves view j or the plane is behind a camera."""
    R, t = T_ij[:3, :3], T_ij[:3, 3]
    Ki_inv = np.linalg.inv(K_i)
    g = np.arange(-RADIUS, RADIUS + 1, dtype=np.float32)
    du, dv = (o.ravel() for o in np.meshgrid(g, g))
    x = (uv[:, :1] + du[None]).astype(np.float32)[:, None]                     # (M,1,P)
    y = (uv[:, 1:] + dv[None]).astype(np.float32)[:, None]
    ray = np.c_[uv, np.ones(len(uv))] @ Ki_inv.T                                # (M,3)
    X = ray[:, None] * z[..., None]                                             # (M,C,3)
    d = np.einsum("mck,mck->mc", n, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        gv = ((n / d[..., None]) @ Ki_inv).astype(np.float32)                    # (M,C,3)
        s = gv[..., :1] * x + gv[..., 1:2] * y + gv[..., 2:]                    # (M,C,P)
        H = (K_j @ R @ Ki_inv).astype(np.float32)
        kt = (K_j @ t).astype(np.float32)
        base = [H[k, 0] * x + H[k, 1] * y + H[k, 2] for k in range(3)]
        qz = base[2] + kt[2] * s
        qx = (base[0] + kt[0] * s) / qz
        qy = (base[1] + kt[1] * s) / qz
        bad = ~((s > 0) & (qz > 0) & np.isfinite(qx) & np.isfinite(qy))
    qx[bad] = -10.0
    qy[bad] = -10.0
    pj = tri._bilinear(grey_j, qx, qy)
    b = pj - pj.mean(2, keepdims=True)
    with np.errstate(invalid="ignore"):
        zn = (a[:, None] * b).sum(2) / (na[:, None] * np.sqrt((b * b).sum(2)) + 1e-6)
    return np.nan_to_num(zn, nan=-1.0)


def grow(grey_i, grey_j, K_i, K_j, T_i, T_j, uv, z, state=None):
    """Seeds uv (M,2) with depth z (M,) in view i (pixels of the grey images, float32 (H,W);
    K_* for those pixels) -> (uv (N,2), z (N,)) of the cells grown from them (seeds not
    included). `state`: a dict kept between calls for the same pair, so a later call with new
    seeds resumes the growth (cells already grown or tried are not tried again unless they
    gained a neighbour)."""
    h, w = grey_i.shape
    rows, cols = (h - 2 * RADIUS - 1) // STEP + 1, (w - 2 * RADIUS - 1) // STEP + 1
    if rows < 1 or cols < 1 or len(z) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    cu = RADIUS + STEP * np.arange(cols, dtype=np.float64)
    cv = RADIUS + STEP * np.arange(rows, dtype=np.float64)
    st = {} if state is None else state
    if "Z" not in st:
        # the patches of view i, once: texture and zero-mean values
        g = np.arange(-RADIUS, RADIUS + 1, dtype=np.float32)
        du, dv = (o.ravel() for o in np.meshgrid(g, g))
        U, V = np.meshgrid(cu, cv)
        px = (U.reshape(-1, 1) + du[None]).astype(np.int64)
        py = (V.reshape(-1, 1) + dv[None]).astype(np.int64)
        patches = grey_i[py, px].reshape(rows, cols, -1)
        st["A"] = patches - patches.mean(2, keepdims=True)
        st["NA"] = np.sqrt((st["A"] * st["A"]).sum(2))
        st["textured"] = patches.std(2) >= MIN_STD
        st["Z"] = np.full((rows, cols), np.nan)
        # a cell is tried again only when it has gained an assigned neighbour since its last try
        st["tried_with"] = np.zeros((rows, cols), int)
    A, NA, textured, Z, tried_with = st["A"], st["NA"], st["textured"], st["Z"], st["tried_with"]
    ci = np.clip(np.round((uv[:, 1] - RADIUS) / STEP).astype(int), 0, rows - 1)
    cj = np.clip(np.round((uv[:, 0] - RADIUS) / STEP).astype(int), 0, cols - 1)
    seeded = np.zeros((rows, cols), bool)
    for r, c, d in zip(ci, cj, z):
        if np.isnan(Z[r, c]) or seeded[r, c]:
            Z[r, c] = d if np.isnan(Z[r, c]) else min(Z[r, c], d)
            seeded[r, c] = True
    before = np.isfinite(Z)
    T_ij = np.linalg.inv(T_j) @ T_i
    Ki_inv = np.linalg.inv(K_i)
    offs = np.array([[-STEP, 0], [STEP, 0], [0, -STEP], [0, STEP]], float)      # (du, dv) to each neighbour
    steps = np.array(DEPTH_STEPS)
    for _ in range(MAX_ITERS):
        have = np.isfinite(Z)
        nb = np.full((4, rows, cols), np.nan)
        nb[0, :, 1:], nb[1, :, :-1], nb[2, 1:], nb[3, :-1] = Z[:, :-1], Z[:, 1:], Z[:-1], Z[1:]
        n_nb = np.isfinite(nb).sum(0)
        front = textured & ~have & (n_nb > tried_with)
        if not front.any():
            break
        r, c = np.nonzero(front)
        m = len(r)
        uvc = np.c_[cu[c], cv[r]]
        rays = np.c_[uvc, np.ones(m)] @ Ki_inv.T                                # (M,3), z = 1
        nrm = _normals(rays / np.linalg.norm(rays, axis=1, keepdims=True), T_i[:3, :3])   # (M,4,3)
        # one row per (cell, assigned neighbour): the neighbour's point continued on each
        # candidate plane to this cell's ray, a little nearer, there, a little farther
        nz = nb[:, r, c].T                                                          # (M,4)
        fm, fa = np.nonzero(np.isfinite(nz))                                        # sorted by cell
        X_nb = np.c_[uvc[fm] + offs[fa], np.ones(len(fm))] @ Ki_inv.T * nz[fm, fa][:, None]   # (R,3)
        with np.errstate(divide="ignore", invalid="ignore"):
            zp = np.einsum("rnk,rk->rn", nrm[fm], X_nb) / np.einsum("rnk,rk->rn", nrm[fm], rays[fm])  # (R,4)
        zc = (zp[..., None] * steps).reshape(len(fm), -1)                           # (R,4*S)
        nc = np.repeat(nrm[fm], len(steps), axis=1)                                 # (R,4*S,3)
        ok = np.isfinite(zc) & (zc > 0)
        zc = np.where(ok, zc, 1.0)
        zn = plane_zncc(grey_i, grey_j, uvc[fm], zc, nc, K_i, K_j, T_ij, A[r[fm], c[fm]], NA[r[fm], c[fm]])
        zn[~ok] = -1.0
        k = zn.argmax(1)
        rb = zn[np.arange(len(fm)), k]
        # each cell's best row
        first = np.r_[0, np.flatnonzero(np.diff(fm)) + 1]
        pick = np.lexsort((-rb, fm))[first]
        best, zb, nb_ = rb[pick], zc[pick, k[pick]], nc[pick, k[pick]]
        # the match must stand out along its epipolar line: half a cell's step of disparity
        # nearer and farther must correlate clearly worse
        off = _depth_one_step(rays * zb[:, None], K_j, T_ij)
        alt = plane_zncc(grey_i, grey_j, uvc, np.c_[zb * off[:, 0], zb * off[:, 1]],
                         np.stack([nb_, nb_], 1), K_i, K_j, T_ij, A[r, c], NA[r, c])
        take = (best >= MIN_ZNCC) & (best - alt.max(1) >= PEAK_MARGIN)
        Z[r[take], c[take]] = zb[take]
        tried_with[r, c] = n_nb[r, c]
    grown = np.isfinite(Z) & ~before
    r, c = np.nonzero(grown)
    return np.c_[cu[c], cv[r]], Z[r, c]


def _depth_one_step(X, K_j, T_ij, px=float(STEP) / 2):
    """Depth factors (M,2) that move camera-i points X (M,3) by `px` pixels along their
    epipolar line in view j, nearer and farther (finite differences)."""
    def proj(P):
        Q = P @ T_ij[:3, :3].T + T_ij[:3, 3]
        return (Q[:, :2] / Q[:, 2:]) @ np.diag([K_j[0, 0], K_j[1, 1]])
    e = 1e-3
    d = np.linalg.norm(proj(X * (1 + e)) - proj(X), axis=1) / e                  # px per unit log depth
    k = np.clip(px / np.maximum(d, 1e-6), 0.005, 0.3)
    return np.c_[1 - k, 1 + k]


def _to_view(uv, z, K_i, T_i, K_j, T_j, shape_j):
    """View i's samples (pixels uv (M,2), depth z) as view j's: (uv (N,2), z (N,)) of those
    in front of camera j and inside its image."""
    X = (np.c_[uv, np.ones(len(z))] @ np.linalg.inv(K_i).T) * z[:, None]
    Xw = X @ T_i[:3, :3].T + T_i[:3, 3]
    Xc = (Xw - T_j[:3, 3]) @ T_j[:3, :3]
    front = Xc[:, 2] > 0
    q = Xc[front] @ K_j.T
    uvj = q[:, :2] / q[:, 2:]
    h, w = shape_j
    inside = (uvj[:, 0] >= 0) & (uvj[:, 0] <= w - 1) & (uvj[:, 1] >= 0) & (uvj[:, 1] <= h - 1)
    return uvj[inside], Xc[front, 2][inside]


def densify(images, K, T, evidence, pairs, greys, rounds=None):
    """evidence {view: (uv (M,2), z (M,))} of triangulated samples (input pixels, metres) ->
    the same with the cells grown from them added, for every ordered pair (i, j) in `pairs`
    (views i in evidence, j posed). A cell grown in view i was matched in view j, so it is
    view j's sample too: each round's growth is carried into the other views of `evidence`,
    and the next round grows from there. greys: {view: (float32 grey, scale)} as
    `triangulate.grey_image` gives (filled here where missing)."""
    out = {i: (np.asarray(uv, np.float64), np.asarray(z, np.float64)) for i, (uv, z) in evidence.items()}
    for k in {k for p in pairs for k in p}:
        if k not in greys:
            g, f = tri.grey_image(images[k])
            greys[k] = g.astype(np.float32), f
    seeds = out
    states = {p: {} for p in pairs}
    for _ in range(ROUNDS if rounds is None else rounds):
        new = {i: ([], []) for i in out}
        for i, j in pairs:
            uv, z = seeds.get(i, (np.zeros((0, 2)), np.zeros(0)))
            if len(z) == 0:
                continue
            (gi, fi), (gj, fj) = greys[i], greys[j]
            guv, gz = grow(gi, gj, tri._scaled_K(K[i], fi), tri._scaled_K(K[j], fj), T[i], T[j],
                           (uv + 0.5) * fi - 0.5, z, states[(i, j)])
            if len(gz) == 0:
                continue
            guv = (guv + 0.5) / fi - 0.5
            out_i = new.setdefault(('own', i), ([], []))
            out_i[0].append(guv)
            out_i[1].append(gz)
            for k in out:
                if k != i:
                    kuv, kz = _to_view(guv, gz, K[i], T[i], K[k], T[k], images[k].shape[:2])
                    new[k][0].append(kuv)
                    new[k][1].append(kz)
        # the next round grows from what the other views' growth carried in (a view's own
        # grown cells are already in its pair's state)
        grown = {key: (np.concatenate(a), np.concatenate(b)) for key, (a, b) in new.items() if a}
        seeds = {i: v for i, v in grown.items() if not isinstance(i, tuple)}
        for key, (uv, z) in grown.items():
            i = key[1] if isinstance(key, tuple) else key
            out[i] = (np.concatenate([out[i][0], uv]), np.concatenate([out[i][1], z]))
        if not seeds:
            break
    return out
