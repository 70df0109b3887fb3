"""Quasi-dense depth for a posed pair from its verified feature matches: seeded growth.

Feature triangulation (`magp_ros.engine.rig.triangulate`) leaves a view of a wide-baseline rig (head +
wrist) with a few dozen to a few hundred samples, and semi-global matching fails there
(`magp_ros.engine.rig.stereo`: its fronto-parallel windows foreshorten). Matches are not needed
everywhere, though: a verified sample's neighbours on the same surface lie at nearly its
depth. Growth (as in Lhuillier and Quan's quasi-dense matching) tries, at each unassigned
cell of a lattice next to assigned ones, its neighbours' points continued on a few surface
orientations (then the best a little nearer and farther), and keeps the best when the cell's patch
correlates with the other view through that plane (ZNCC) and does so clearly better there
than half a cell nearer or farther along the epipolar line. Textureless cells are never
taken: their correlation decides nothing. A cell grown in one view is a match in the other
too, so `densify` carries it there as well.

All depths come from the given poses, so they scale exactly with the given translations.
Its settings are TUNING.grow_* (what growth gains and costs: doc/tuning.md).
"""
from __future__ import annotations

import numpy as np

from magp_ros.engine.rig import triangulate as tri
from magp_ros.engine.tuning import TUNING


def grow(grey_i, grey_j, K_i, K_j, T_i, T_j, uv, z):
    """Seeds uv (M,2) with depth z (M,) in view i (pixels of the grey images, float32 (H,W);
    K_* for those pixels) -> (uv (N,2), z (N,)) of the cells grown from them (seeds not
    included)."""
    t = TUNING
    rad, refine = t.grow_radius, t.grow_refine
    h, w = grey_i.shape
    step = max(3, round(max(h, w) / t.grow_cells))
    rows, cols = (h - 2 * rad - 1) // step + 1, (w - 2 * rad - 1) // step + 1
    if rows < 1 or cols < 1 or len(z) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    cu = rad + step * np.arange(cols, dtype=np.float64)
    cv = rad + step * np.arange(rows, dtype=np.float64)
    # the patches of view i, once: texture and zero-mean values
    # (the lattice's patches, raster order inside each: the windows at every step-th pixel)
    win = np.lib.stride_tricks.sliding_window_view(grey_i, (2 * rad + 1, 2 * rad + 1))
    patches = win[::step, ::step][:rows, :cols].reshape(rows, cols, -1)
    A = patches - patches.mean(2, keepdims=True)
    NA = np.sqrt((A * A).sum(2))
    textured = patches.std(2) >= t.grow_min_std
    Z = np.full((rows, cols), np.nan)
    ci = np.clip(np.round((uv[:, 1] - rad) / step).astype(int), 0, rows - 1)
    cj = np.clip(np.round((uv[:, 0] - rad) / step).astype(int), 0, cols - 1)
    np.fmin.at(Z, (ci, cj), z)                 # the nearest seed where several share a cell
    seeded = np.isfinite(Z)
    # a cell is tried again only when it has gained an assigned neighbour since its last try
    tried_with = np.zeros((rows, cols), int)
    T_ij = np.linalg.inv(T_j) @ T_i
    Ki_inv = np.linalg.inv(K_i)
    offs = np.array([[-step, 0], [step, 0], [0, -step], [0, step]], float)      # (du, dv) to each neighbour
    for _ in range(t.grow_max_iters):
        have = np.isfinite(Z)
        nb = np.full((4, rows, cols), np.nan)
        nb[0, :, 1:], nb[1, :, :-1], nb[2, 1:], nb[3, :-1] = Z[:, :-1], Z[:, 1:], Z[:-1], Z[1:]
        n_nb = np.isfinite(nb).sum(0)
        front = textured & ~have & (n_nb > tried_with)
        if not front.any():
            break
        r, c = np.nonzero(front)
        m = len(r)
        uvc = np.column_stack([cu[c], cv[r]])
        rays = tri.homogeneous(uvc) @ Ki_inv.T                                # (M,3), z = 1
        # candidate surface normals (M,4,3): fronto-parallel and the world axes, facing the camera
        ray = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        nrm = np.concatenate([-ray[:, None], tri.facing_axes(ray, T_i[:3, :3])], 1)
        # one row per (cell, assigned neighbour): the neighbour's point continued on each
        # candidate plane to this cell's ray
        nz = nb[:, r, c].T                                                          # (M,4)
        fm, fa = np.nonzero(np.isfinite(nz))                                        # sorted by cell
        X_nb = tri.homogeneous(uvc[fm] + offs[fa]) @ Ki_inv.T * nz[fm, fa][:, None]   # (R,3)
        with np.errstate(divide="ignore", invalid="ignore"):
            zc = np.einsum("rnk,rk->rn", nrm[fm], X_nb) / np.einsum("rnk,rk->rn", nrm[fm], rays[fm])  # (R,4)
        ok = np.isfinite(zc) & (zc > 0)
        zc = np.where(ok, zc, 1.0)
        zn = tri.plane_zncc(grey_i, grey_j, uvc[fm], zc, nrm[fm], K_i, K_j, T_ij, A[r[fm], c[fm]],
                            NA[r[fm], c[fm]], rad, Ki_inv)
        zn[~ok] = -1.0
        k = zn.argmax(1)
        rb = zn[np.arange(len(fm)), k]
        # each cell's best row, then its depth a little nearer and farther on the same plane
        first = np.concatenate(([0], np.flatnonzero(np.diff(fm)) + 1))
        pick = np.lexsort((-rb, fm))[first]
        best, zb, nb_ = rb[pick], zc[pick, k[pick]], nrm[fm[pick], k[pick]]
        zr = zb[:, None] * np.array(refine)
        zn = tri.plane_zncc(grey_i, grey_j, uvc, zr, np.repeat(nb_[:, None], len(refine), 1), K_i, K_j, T_ij,
                            A[r, c], NA[r, c], rad, Ki_inv)
        better = zn.max(1) > best
        zb = np.where(better, zr[np.arange(m), zn.argmax(1)], zb)
        best = np.maximum(best, zn.max(1))
        # the match must stand out along its epipolar line: half a cell's step of disparity
        # nearer and farther must correlate clearly worse
        off = _depth_one_step(rays * zb[:, None], K_j, T_ij, step / 2)
        alt = tri.plane_zncc(grey_i, grey_j, uvc, np.column_stack([zb * off[:, 0], zb * off[:, 1]]),
                             np.stack([nb_, nb_], 1), K_i, K_j, T_ij, A[r, c], NA[r, c], rad, Ki_inv)
        take = (best >= t.grow_min_zncc) & (best - alt.max(1) >= t.grow_peak_margin)
        Z[r[take], c[take]] = zb[take]
        tried_with[r, c] = n_nb[r, c]
    grown = np.isfinite(Z) & ~seeded
    r, c = np.nonzero(grown)
    return np.column_stack([cu[c], cv[r]]), Z[r, c]


def _depth_one_step(X, K_j, T_ij, px):
    """Depth factors (M,2) that move camera-i points X (M,3) by `px` pixels along their
    epipolar line in view j, nearer and farther (finite differences)."""
    def proj(P):
        Q = P @ T_ij[:3, :3].T + T_ij[:3, 3]
        return (Q[:, :2] / Q[:, 2:]) @ np.diag([K_j[0, 0], K_j[1, 1]])
    e = 1e-3
    d = np.linalg.norm(proj(X * (1 + e)) - proj(X), axis=1) / e                  # px per unit log depth
    k = np.clip(px / np.maximum(d, 1e-6), 0.005, 0.3)
    return np.column_stack([1 - k, 1 + k])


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


def densify(images, K, T, evidence, pairs, greys):
    """evidence {view: (uv (M,2), z (M,))} of triangulated samples (input pixels, metres) ->
    the same with the cells grown from them added, for every ordered pair (i, j) in `pairs`
    (views i in evidence, j posed). A cell grown in view i was matched in view j, so it is
    also carried into the other views of `evidence`. greys: {view: (float32 grey, scale)} as
    `triangulate.grey_image` gives (filled here where missing)."""
    out = {i: ([np.asarray(uv, np.float64)], [np.asarray(z, np.float64)]) for i, (uv, z) in evidence.items()}
    for k in {k for p in pairs for k in p}:
        if k not in greys:
            g, f = tri.grey_image(images[k])
            greys[k] = g.astype(np.float32), f
    for i, j in pairs:
        uv, z = evidence.get(i, (np.zeros((0, 2)), np.zeros(0)))
        if len(z) == 0:
            continue
        (gi, fi), (gj, fj) = greys[i], greys[j]
        guv, gz = grow(gi, gj, tri._scaled_K(K[i], fi), tri._scaled_K(K[j], fj), T[i], T[j], (uv + 0.5) * fi - 0.5, z)
        guv = (guv + 0.5) / fi - 0.5
        for k in out:
            kuv, kz = (guv, gz) if k == i else _to_view(guv, gz, K[i], T[i], K[k], T[k], images[k].shape[:2])
            out[k][0].append(kuv)
            out[k][1].append(kz)
    return {i: (np.concatenate(a), np.concatenate(b)) for i, (a, b) in out.items()}
