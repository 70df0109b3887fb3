"""Relative pose of two views from matched features: the pose of views given without extrinsics.

The network's camera head does not learn wide-baseline relative rotation (it predicts about
identity), while matched features pin it down. For views 0 and 1 (shapes (H, W), OpenCV optical
frames), `relative_pose` returns camera 1's rotation and position in camera 0's frame:

- both views with metric depth: the matches back-projected to 3D and aligned rigidly (3-point
  MSAC + Kabsch). Unknown focal lengths are searched on a grid: wrong focals bend the
  back-projected geometry so that no rigid motion fits it. The translation is metric.
- only view 0 with metric depth and K (a posed depth camera, or depth triangulated from a
  posed rig), or only view 1: PnP on that view's back-projected matches; unknown intrinsics
  of the other view (focal length, fy/fx, principal point) are refined with the pose. The
  translation is metric.
- otherwise: the essential matrix (5-point, USAC) with the given K, or, without K, focal
  lengths from the fundamental matrix (E = K1^T F K0 has two equal singular values), a
  vanishing-point prior per view and a joint fit of (R, t, f0, f1), then the pose once more
  from the essential matrix with those focal lengths. The translation is a unit direction.

Unknown intrinsics are fx = fy with the principal point at the image centre, except on the
PnP path. `reliable` flags estimates with enough support; below it the caller keeps its own.
Measured on the 100 held-out scenes of magp_eval (2 views, no K given): median rotation error
1.8 deg with depth, 5.0 deg from images alone; the network's is 55 deg. PnP, on 45 validation
scenes with K and depth in view 0 only: 0.9 deg (the epipolar path with K0: 5.2 deg).
"""
from __future__ import annotations

import cv2
import numpy as np

from magp_ros.engine.rig import triangulate
from magp_ros.engine.rig.fill import nn_fill
from magp_ros.engine.tuning import TUNING


def _focal_grid(W, grid):
    """Focal lengths on a log grid (low, high of the width W, count)."""
    lo, hi, n = grid
    return np.exp(np.linspace(np.log(lo * W), np.log(hi * W), n))


def features(rgb):
    """uint8 RGB or grey -> (keypoints (N,2), RootSIFT (N,128)) at full resolution, with more
    octave layers than the rig's matching (more matches across wide baselines)."""
    return triangulate.features(rgb, nfeatures=TUNING.pose_n_features, layers=TUNING.pose_sift_layers,
                                max_side=None, denoise=False)


def match(d0, d1, ratio=TUNING.pose_ratio):
    """Ratio test + mutual nearest neighbour -> (M,2) index pairs."""
    if len(d0) < 2 or len(d1) < 2:
        return np.zeros((0, 2), int)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    back = np.full(len(d1), -1)
    for m in bf.match(d1, d0):
        back[m.queryIdx] = m.trainIdx
    pairs = [(a.queryIdx, a.trainIdx) for a, b in (m for m in bf.knnMatch(d0, d1, k=2) if len(m) == 2)
             if a.distance < ratio * b.distance and back[a.trainIdx] == a.queryIdx]
    return np.array(pairs, int).reshape(-1, 2)


# --------------------------------------------------------------------------- with depth

def _sample(D, p):
    u = np.clip(np.round(p[:, 0]).astype(int), 0, D.shape[1] - 1)
    v = np.clip(np.round(p[:, 1]).astype(int), 0, D.shape[0] - 1)
    return D[v, u]


def _K(f, c):
    return np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])


def _backproject(p, d, K):
    return np.stack([(p[:, 0] - K[0, 2]) / K[0, 0] * d, (p[:, 1] - K[1, 2]) / K[1, 1] * d, d], 1)


def _kabsch(A, B, w=None):
    """Batched weighted Kabsch: A, B (h,k,3) [, w (h,k)] -> R (h,3,3), t (h,3), B ~ R A + t."""
    w = np.ones(A.shape[:2]) if w is None else w
    w = w / w.sum(1, keepdims=True)
    ca = np.einsum('hk,hki->hi', w, A)
    cb = np.einsum('hk,hki->hi', w, B)
    U, _, Vt = np.linalg.svd(np.einsum('hk,hki,hkj->hij', w, A - ca[:, None], B - cb[:, None]))
    sign = np.ones((len(A), 3))
    sign[:, 2] = np.sign(np.linalg.det(np.einsum('hji,hkj->hik', Vt, U)))
    R = np.einsum('hji,hj,hkj->hik', Vt, sign, U)
    return R, cb - np.einsum('hij,hj->hi', R, ca)


def _msac3d(X0, X1, thr, samples):
    R, t = _kabsch(X0[samples], X1[samples])
    r = np.linalg.norm(np.einsum('hij,nj->hni', R, X0) + t[:, None] - X1[None], axis=2) / thr
    score = np.clip(1 - r ** 2, 0, None).sum(1)
    b = int(score.argmax())
    return score[b], R[b], t[b], r[b] < 1


def pose_from_depth(p0, p1, D0, D1, shapes, K0=None, K1=None, iters=200, maxpts=300):
    """Matched pixels p0, p1 (M,2) + metric depth maps of both views -> dict or None."""
    tn = TUNING
    rng = np.random.default_rng(0)
    (H0, W0), (H1, W1) = shapes
    c0, c1 = ((W0 - 1) / 2, (H0 - 1) / 2), ((W1 - 1) / 2, (H1 - 1) / 2)
    d0, d1 = _sample(D0, p0), _sample(D1, p1)
    ok = np.isfinite(d0) & np.isfinite(d1) & (d0 > 0) & (d1 > 0)
    a, b, d0, d1 = p0[ok], p1[ok], d0[ok], d1[ok]
    N = len(a)
    if N < 6:
        return None
    # focal candidates: the given K, or a log grid
    grid = lambda W: _focal_grid(W, tn.pose_focal_grid)  # noqa: E731
    Ks0 = [K0] if K0 is not None else [_K(f, c0) for f in grid(W0)]
    Ks1 = [K1] if K1 is not None else [_K(f, c1) for f in grid(W1)]
    sub = rng.choice(N, maxpts, replace=False) if N > maxpts else np.arange(N)
    A, B, e0, e1 = a[sub], b[sub], d0[sub], d1[sub]
    n = len(A)
    zz = np.sqrt(e0 * e1)
    samples = np.stack([rng.choice(n, 3, replace=False) for _ in range(iters)])
    if len(Ks0) * len(Ks1) > 1:
        # 1) loose MSAC at a few focal guesses -> a mostly correct match set
        guesses = lambda K, c, W: [K] if K is not None else [_K(g * W, c) for g in tn.pose_focal_guesses]  # noqa: E731
        best = (-1.0, None)
        for g0 in guesses(K0, c0, W0):
            for g1 in guesses(K1, c1, W1):
                sc, _, _, inl = _msac3d(_backproject(A, e0, g0), _backproject(B, e1, g1), tn.pose_msac_loose * zz,
                                        samples)
                if sc > best[0]:
                    best = (sc, inl)
        inl = best[1]
        if inl.sum() < 3:
            return None
        # 2) the focal pair whose back-projection fits a rigid motion best (IRLS)
        i0, i1 = (g.ravel() for g in np.meshgrid(np.arange(len(Ks0)), np.arange(len(Ks1)), indexing='ij'))
        P = np.stack([_backproject(A[inl], e0[inl], K) for K in Ks0])[i0]
        Q = np.stack([_backproject(B[inl], e1[inl], K) for K in Ks1])[i1]
        w = np.ones(P.shape[:2])
        for _ in range(3):
            R, t = _kabsch(P, Q, w)
            r = np.linalg.norm(np.einsum('hij,hnj->hni', R, P) + t[:, None] - Q, axis=2) / zz[inl]
            s = np.maximum(np.median(r, 1, keepdims=True) * tn.pose_irls_scale, tn.pose_irls_floor)
            w = 1 / (1 + (r / s) ** 2)
        cost = np.mean(np.minimum(r, tn.pose_focal_cost_clip) ** 2, 1)
        # flat directions (sideways translation leaves the focal unobservable): of the
        # near-optimal cells take the one closest to a typical focal
        near = np.nonzero(cost <= cost.min() * tn.pose_focal_near + 1e-12)[0]
        f_typ = tn.pose_typical_focal
        prior = (np.log([Ks0[i][0, 0] / (f_typ * W0) for i in i0[near]]) ** 2
                 + np.log([Ks1[i][0, 0] / (f_typ * W1) for i in i1[near]]) ** 2)
        k = near[int(np.argmin(prior))]
        K0, K1 = Ks0[i0[k]], Ks1[i1[k]]
    else:
        K0, K1 = Ks0[0], Ks1[0]
    # 3) tight MSAC on all matches at those intrinsics, then refits on the inliers
    X0, X1 = _backproject(a, d0, K0), _backproject(b, d1, K1)
    thr = tn.pose_msac_tight * np.sqrt(d0 * d1)      # relative: the estimate scales exactly with the depths
    samples = np.stack([rng.choice(N, 3, replace=False) for _ in range(iters)])
    _, R, t, inl = _msac3d(X0, X1, thr, samples)
    for _ in range(3):
        if inl.sum() < 3:
            break
        R, t = (x[0] for x in _kabsch(X0[inl][None], X1[inl][None]))
        inl = np.linalg.norm(X0 @ R.T + t - X1, axis=1) < thr
    # X1 = R X0 + t maps camera 0 to camera 1
    return dict(R=R.T, t=-R.T @ t, metric=True, K0=K0, K1=K1, n_inl=int(inl.sum()),
                reliable=int(inl.sum()) >= tn.pose_min_inliers_depth)


def _depth_at(D, p, max_px=TUNING.pose_depth_reach_px, nearest=None):
    """Depth of D at pixels p (M,2), NaN where none or outside the image: the pixel's own
    measurement, or the nearest one within max_px (`nearest`: always; None: where D is sparse,
    under TUNING.pose_sparse_fraction of its pixels valid)."""
    h, w = D.shape
    u, v = np.round(p[:, 0]).astype(int), np.round(p[:, 1]).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v = u[inside], v[inside]
    out = np.full(len(p), np.nan)
    valid = np.isfinite(D) & (D > 0)
    if not valid.any():
        return out
    if (valid.mean() < TUNING.pose_sparse_fraction) if nearest is None else nearest:
        filled, dist = nn_fill(D, valid)
        out[inside] = np.where(dist[v, u] <= max_px, filled[v, u], np.nan)
    else:
        out[inside] = np.where(valid[v, u], D[v, u], np.nan)
    return out


def pose_from_points(p0, p1, D0, shapes, K0, K1=None, iters=300):
    """Matched pixels p0, p1 (M,2) + metric depth of view 0 and its K -> dict or None: camera 1
    by PnP on view 0's back-projected matches. Unknown K1: the focal length (on a grid) whose
    projection explains the most matches, then pose, focal lengths and principal point refined
    together. Points at several depths pin the intrinsics down, where the epipolar geometry of
    two cameras looking at one spot does not. The translation is metric."""
    from scipy.optimize import least_squares

    d0 = _depth_at(D0, p0)
    ok = np.isfinite(d0)
    X, b = _backproject(p0[ok], d0[ok], K0), p1[ok].astype(np.float64)
    if len(X) < 6:
        return None
    H1, W1 = shapes[1]
    c1 = ((W1 - 1) / 2, (H1 - 1) / 2)
    thr = max(1.0, TUNING.pose_pnp_threshold * W1)
    Ks = [K1] if K1 is not None else [_K(f, c1) for f in _focal_grid(W1, TUNING.pose_focal_grid)]
    best = None
    for K in Ks:
        try:
            found, rvec, tvec, inl = cv2.solvePnPRansac(X, b, K, None, iterationsCount=iters, reprojectionError=thr,
                                                        confidence=0.999, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            continue
        if found and inl is not None and (best is None or len(inl) > len(best[3])):
            best = (K, rvec, tvec, inl.ravel())
    if best is None or len(best[3]) < 6:
        return None
    K, rvec, tvec, inl = best

    def err(x, K):
        proj, _ = cv2.projectPoints(X, x[:3], x[3:6], K, None)
        return np.linalg.norm(proj.reshape(-1, 2) - b, axis=1)

    if K1 is None:
        # the principal point (up to 5 % of the image off centre) and fy/fx are free with a
        # weak prior: a principal point held at the centre turns into rotation error (5 % of
        # the width at f = 0.8 W: 3.6 deg). Refined on the RANSAC inliers, then once more on
        # the matches within TUNING.pose_pnp_refine_widen thresholds of that fit.
        def K_of(x):
            return np.array([[np.exp(x[6]), 0, c1[0] + x[8] * W1], [0, np.exp(x[6] + x[7]), c1[1] + x[9] * H1], [0, 0, 1.0]])

        x = np.r_[rvec.ravel(), tvec.ravel(), np.log(K[0, 0]), 0.0, 0.0, 0.0]
        sel = np.zeros(len(X), bool)
        sel[inl] = True
        for _ in range(2):
            if sel.sum() < 6:
                break
            Xi, bi = X[sel], b[sel]

            def res(x):
                proj, _ = cv2.projectPoints(Xi, x[:3], x[3:6], K_of(x), None)
                prior = np.r_[x[7] / TUNING.pose_fy_fx_sigma, x[8] / TUNING.pose_pp_sigma, x[9] / TUNING.pose_pp_sigma]
                return np.r_[(proj.reshape(-1, 2) - bi).ravel() / thr, prior]

            x = least_squares(res, x, loss='soft_l1', max_nfev=100).x
            sel = err(x, K_of(x)) < TUNING.pose_pnp_refine_widen * thr
        K = K_of(x)
    else:
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], b[inl], K, None, rvec, tvec)
        x = np.r_[np.ravel(rvec), np.ravel(tvec)]
    n_inl = int((err(x, K) < thr).sum())
    R = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
    # x1 = R X0 + t maps camera 0 to camera 1
    return dict(R=R.T, t=-R.T @ x[3:6], metric=True, K0=K0, K1=K, n_inl=n_inl,
                reliable=n_inl >= TUNING.pose_min_inliers_depth)


def _swapped(r):
    """An estimate of camera 0 in camera 1's frame -> camera 1 in camera 0's."""
    return dict(r, R=r["R"].T, t=-r["R"].T @ r["t"], K0=r["K1"], K1=r["K0"])


# --------------------------------------------------------------------------- images only

def manhattan_focal(grey, hyps=300, tol_deg=2.0, minlen=15):
    """Focal length (principal point at the centre) for which the most line segments fit one
    orthogonal frame of vanishing points -> (f, peak) or (None, 0); peak = best / median score
    over the focal grid (> 1: a real optimum)."""
    H, W = grey.shape
    c = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    S = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(grey)[0]
    if S is None:
        return None, 0.0
    S = S.reshape(-1, 4)
    ln = np.hypot(S[:, 2] - S[:, 0], S[:, 3] - S[:, 1])
    S, ln = S[ln >= minlen], ln[ln >= minlen]
    n = len(S)
    if n < 6:
        return None, 0.0
    rng = np.random.default_rng(0)
    p, q = S[:, :2] - c, S[:, 2:] - c
    mid, u = (p + q) / 2, (q - p) / ln[:, None]
    tri = np.stack([rng.choice(n, 3, replace=False, p=ln / ln.sum()) for _ in range(hyps)])
    st = np.sin(np.radians(tol_deg))
    fs = _focal_grid(W, TUNING.pose_manhattan_grid)
    scores = []
    for f in fs:
        N = np.cross(np.c_[p, np.full(n, f)], np.c_[q, np.full(n, f)])     # segment planes
        N /= np.linalg.norm(N, axis=1, keepdims=True) + 1e-12
        d1 = np.cross(N[tri[:, 0]], N[tri[:, 1]])
        d1 /= np.linalg.norm(d1, axis=1, keepdims=True) + 1e-12
        d2 = np.cross(d1, N[tri[:, 2]])
        d2 /= np.linalg.norm(d2, axis=1, keepdims=True) + 1e-12
        V = np.stack([d1, d2, np.cross(d1, d2)], 1) * np.array([f, f, 1.0])  # vanishing points
        wv = V[:, :, None, :2] - mid[None, None] * V[:, :, None, 2:3]
        cr = np.abs(wv[..., 0] * u[:, 1] - wv[..., 1] * u[:, 0]) / (np.linalg.norm(wv, axis=-1) + 1e-12)
        scores.append(((cr.min(1) < st) * ln).sum(1).max())
    scores = np.array(scores)
    k = int(scores.argmax())
    return float(fs[k]), float(scores[k] / max(np.median(scores), 1e-9))


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _sampson(F, a, b):
    x0, x1 = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    Fx0, Ftx1 = x0 @ F.T, x1 @ F
    return np.sum(x1 * Fx0, 1) / np.sqrt(Fx0[:, 0] ** 2 + Fx0[:, 1] ** 2 + Ftx1[:, 0] ** 2 + Ftx1[:, 1] ** 2 + 1e-30)


def _E_pose(a, b, K0, K1, method=cv2.USAC_MAGSAC, thr=TUNING.pose_epipolar_px):
    n0 = cv2.undistortPoints(a.reshape(-1, 1, 2), K0, None).reshape(-1, 2)
    n1 = cv2.undistortPoints(b.reshape(-1, 1, 2), K1, None).reshape(-1, 2)
    try:   # USAC asserts on degenerate samples (e.g. matches on one line) instead of failing
        E, mask = cv2.findEssentialMat(n0, n1, np.eye(3), method=method, prob=0.999,
                                       threshold=thr / np.sqrt(K0[0, 0] * K1[0, 0]))
        if E is None or mask is None:
            return None
        mask = mask.ravel().astype(np.uint8)
        _, R, t, _ = cv2.recoverPose(E[:3], n0, n1, np.eye(3), mask=mask * 255)
    except cv2.error:
        return None
    return R, t.ravel(), mask.astype(bool)


def pose_from_images(p0, p1, shapes, greys, K0=None, K1=None):
    """Matched pixels -> dict (unit translation) or None."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    tn = TUNING
    if len(p0) < 8:
        return None
    if K0 is not None and K1 is not None:
        r = _E_pose(p0, p1, K0, K1, method=cv2.USAC_ACCURATE)
        if r is None:
            return None
        R, t, m = r
        return dict(R=R.T, t=-R.T @ t, metric=False, K0=K0, K1=K1, n_inl=int(m.sum()),
                    reliable=int(m.sum()) >= tn.pose_min_inliers_image, inliers=(p0[m], p1[m]))
    (H0, W0), (H1, W1) = shapes
    c = [((W0 - 1) / 2, (H0 - 1) / 2), ((W1 - 1) / 2, (H1 - 1) / 2)]
    f_lo, f_hi = tn.pose_image_focal_range
    lo, hi = np.log([f_lo * W0, f_lo * W1]), np.log([f_hi * W0, f_hi * W1])
    # per-view focal prior: the given K (firm), a vanishing-point estimate, or the range's middle
    lp, wp = np.zeros(2), np.zeros(2)
    for v, (K, g) in enumerate(((K0, greys[0]), (K1, greys[1]))):
        if K is not None:
            lp[v], wp[v] = np.log(K[0, 0]), tn.pose_prior_given
            continue
        f, peak = manhattan_focal(g)
        lp[v], wp[v] = ((np.log(f), tn.pose_prior_vanishing) if (f is not None and peak > 1.0)
                        else ((lo[v] + hi[v]) / 2, tn.pose_prior_none))
    try:
        F, fm = cv2.findFundamentalMat(p0, p1, cv2.USAC_MAGSAC, tn.pose_epipolar_px, 0.999, 10000)
    except cv2.error:    # degenerate matches: USAC asserts rather than failing
        return None
    if F is None or F.shape[0] != 3 or fm is None:
        return None
    fm = fm.ravel().astype(bool)
    a, b = p0[fm], p1[fm]
    f0s, f1s = np.exp(np.linspace(lo[0], hi[0], 30)), np.exp(np.linspace(lo[1], hi[1], 30))
    E = np.einsum('bji,jk,akl->abil', np.stack([_K(f, c[1]) for f in f1s]), F, np.stack([_K(f, c[0]) for f in f0s]))
    s = np.linalg.svd(E.reshape(-1, 3, 3), compute_uv=False).reshape(30, 30, 3)     # (f0, f1)
    C = (s[..., 0] - s[..., 1]) / (s[..., 0] + s[..., 1]) + wp[0] * (np.log(f0s) - lp[0])[:, None] ** 2 \
        + wp[1] * (np.log(f1s) - lp[1])[None] ** 2
    i, j = np.unravel_index(C.argmin(), C.shape)
    r = _E_pose(a, b, _K(f0s[i], c[0]), _K(f1s[j], c[1]), method=cv2.USAC_ACCURATE)
    if r is None or r[2].sum() < 6:
        return None
    R0, t0, m = r
    a, b = a[m], b[m]

    def unpack(x):
        th, ph = x[3], x[4]
        return (Rotation.from_rotvec(x[:3]).as_matrix(),
                np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]), np.exp(x[5:7]))

    def res(x):
        R, t, g = unpack(x)
        Fm = np.linalg.inv(_K(g[1], c[1])).T @ _skew(t) @ R @ np.linalg.inv(_K(g[0], c[0]))
        lf = x[5:7]
        hinge = np.maximum(0, lo - lf) + np.maximum(0, lf - hi)
        return np.r_[_sampson(Fm, a, b), 10 * np.sqrt(len(a)) * hinge, np.sqrt(wp * len(a)) * (lf - lp)]

    t0 = t0 / np.linalg.norm(t0)
    x0 = np.r_[Rotation.from_matrix(R0).as_rotvec(), np.arccos(np.clip(t0[2], -1, 1)),
               np.arctan2(t0[1], t0[0]), np.log(f0s[i]), np.log(f1s[j])]
    R, t, g = unpack(least_squares(res, x0, loss='soft_l1', f_scale=1.0, max_nfev=80).x)
    K0f = K0 if K0 is not None else _K(g[0], c[0])
    K1f = K1 if K1 is not None else _K(g[1], c[1])
    # the pose once more from the essential matrix with the fitted focal lengths, over all
    # matches, kept where it explains more of them: the joint fit bends the rotation to absorb
    # what the intrinsics get wrong (taken always, it throws single scenes far off; doc/tuning.md)
    # (whether the estimate is reliable stays the joint fit's decision: over all matches, a
    # dozen inliers turn up in unrelated views too)
    reliable = len(a) >= tn.pose_min_inliers_image
    e = _E_pose(p0, p1, K0f, K1f, method=cv2.USAC_ACCURATE)

    def support(R, t):         # matches near their epipolar lines under K0f, K1f
        Fm = np.linalg.inv(K1f).T @ _skew(t) @ R @ np.linalg.inv(K0f)
        return int(np.count_nonzero(np.abs(_sampson(Fm, p0, p1)) < tn.pose_epipolar_px))

    if e is not None and support(e[0], e[1]) > support(R, t):
        R, t, m = e
        R, t, a, b = R.T, -R.T @ t, p0[m], p1[m]
    else:
        R, t = R.T, -R.T @ t
    return dict(R=R, t=t, metric=False, K0=K0f, K1=K1f, n_inl=int(len(a)), reliable=reliable, inliers=(a, b))


def translation_length(r, depth0=None, depth1=None, min_samples=5):
    """The length of an image-path estimate's unit translation in metres, from depth given in
    either view: its inlier matches triangulated with the unit translation against the depth
    measured at them or within 2 px (sparse depth; median ratio), or None with fewer than
    `min_samples` such samples."""
    if r is None or r.get("metric") or "inliers" not in r:
        return None
    a, b = r["inliers"]
    T1 = np.eye(4)
    T1[:3, :3], T1[:3, 3] = r["R"], r["t"]
    z0, z1, ang = triangulate.triangulate(a, b, r["K0"], r["K1"], np.eye(4), T1)
    ratios = []
    for D, p, z in ((depth0, a, z0), (depth1, b, z1)):
        if D is None or len(p) == 0:
            continue
        d = _depth_at(D, p, nearest=True)
        ok = (z > 0) & (ang >= TUNING.tri_min_parallax_deg) & np.isfinite(d)
        ratios.append(d[ok] / z[ok])
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    return float(np.median(ratios)) if len(ratios) >= min_samples else None


def _nearest_filled(D):
    ok = np.isfinite(D) & (D > 0)
    return nn_fill(D, ok)[0] if ok.any() and not ok.all() else D


def relative_pose(rgb0, rgb1, depth0=None, depth1=None, K0=None, K1=None, feats=None):
    """Camera 1 in camera 0's frame -> dict(R (3,3), t (3,) metres if `metric` else unit,
    K0, K1 (given or estimated), n_inl, reliable), or None when nothing could be estimated.
    depth: (H,W) metres, NaN or <= 0 invalid; K: 3x3 or None; feats: precomputed `features`."""
    f0, f1 = feats if feats is not None else (features(rgb0), features(rgb1))
    m = match(f0[1], f1[1])
    p0, p1 = f0[0][m[:, 0]], f1[0][m[:, 1]]
    shapes = (rgb0.shape[:2], rgb1.shape[:2])
    if depth0 is not None and depth1 is not None:
        D0, D1 = (np.asarray(x, np.float32) for x in (depth0, depth1))
        if np.mean(np.isfinite(D0) & (D0 > 0)) < TUNING.pose_sparse_fraction:   # sparse: nearest measurement
            D0, D1 = (_nearest_filled(D) for D in (D0, D1))
        out = pose_from_depth(p0, p1, D0, D1, shapes, K0, K1)
        if out is not None:
            return out
    elif depth0 is not None and K0 is not None:
        out = pose_from_points(p0, p1, np.asarray(depth0, np.float32), shapes, K0, K1)
        if out is not None and out["reliable"]:
            return out
    elif depth1 is not None and K1 is not None:
        out = pose_from_points(p1, p0, np.asarray(depth1, np.float32), shapes[::-1], K1, K0)
        if out is not None and out["reliable"]:
            return _swapped(out)
    greys = [triangulate.grey_image(x, None, denoise=False)[0] for x in (rgb0, rgb1)]
    return pose_from_images(p0, p1, shapes, greys, K0, K1)
