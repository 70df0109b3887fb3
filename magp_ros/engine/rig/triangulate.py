"""Metric depth at image features, from the given cameras: the depth of views that have none.

A view with intrinsics and a pose but no depth can only get its scale from the rig's baseline.
The network's plane sweep finds it on stereo pairs but not across the wide baselines of head +
wrist rigs, where fronto-parallel windows foreshorten. Local features survive those viewpoint
changes, and with the cameras given the search is one-dimensional: SIFT keypoints are matched
only within a band around their epipolar line (mutual best, ratio test), then triangulated.
Against a posed view that has depth, its depth is carried into the view through the given
poses instead, every pixel, nearest first (`carried_depth`): it already measures what both
views see.
Across wide baselines most descriptor matches inside the band are wrong (repeated texture lies
on the same epipolar line), so each triangulated match must also look the same in both images
(`photo_consistent`): a patch around it, warped through the plane at its depth, correlates with
the other view for some surface orientation. Samples that disagree with their image neighbours
are dropped too (`neighbour_consistent`).

The Reconstructor hands the result to the network as that view's sparse depth, the input it
completes best (the prior of `magp_ros.engine.rig.fill` plus the learned correction). Nothing here is
learned, and every depth scales exactly with the given translations and depths, so
f(I, K, R, a*t, a*D) = a * f(I, K, R, t, D) still holds.
"""
from __future__ import annotations

import cv2
import numpy as np

from magp_ros.engine.tuning import TUNING


def features(rgb, nfeatures=TUNING.tri_n_features, layers=TUNING.tri_sift_layers, max_side=TUNING.tri_max_side,
             denoise=True, grey=None):
    """uint8 RGB (H,W,3) or grey -> (keypoints (N,2) float64 in input pixels, RootSIFT
    descriptors (N,128) float32), found on the image downscaled to `max_side` (None: as it is).
    Empty arrays when the image has no texture. `grey`: grey_image(rgb, max_side, denoise)
    when the caller has it."""
    grey, f = grey_image(rgb, max_side, denoise) if grey is None else grey
    sift = cv2.SIFT_create(nfeatures=nfeatures, nOctaveLayers=layers, contrastThreshold=TUNING.tri_contrast)
    kp, desc = sift.detectAndCompute(grey, None)
    if desc is None or len(kp) == 0:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    pts = cv2.KeyPoint_convert(kp).astype(np.float64)    # (the float32 positions, as k.pt has them)
    pts = (pts + 0.5) / f - 0.5                 # back to input pixel centres
    desc = np.sqrt(desc / np.maximum(desc.sum(1, keepdims=True), 1e-9)).astype(np.float32)  # RootSIFT
    return pts, desc


def fundamental(K0, K1, T0, T1):
    """F with x1^T F x0 = 0 for pixels x0 of view 0 and x1 of view 1 (cam_to_world T0, T1)."""
    T = np.linalg.inv(T1) @ T0                  # camera 0 -> camera 1
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(K1).T @ tx @ R @ np.linalg.inv(K0)


def epipolar_matches(f0, f1, F, band_px, chunk=256):
    """Indices (i0, i1) of mutual-best descriptor matches that lie within band_px of each
    other's epipolar line and pass the ratio test among the candidates in the band. Rows go
    in chunks, so memory stays bounded for thousands of keypoints. The rows are taken in the
    order of their epipolar lines around view 1's epipole, so a chunk's lines lie close
    together and its in-band candidates are a small share of view 1's keypoints: one BLAS
    product gives those descriptor similarities, out-of-band pairs are masked, and the rows'
    two best and the columns' best so far are kept. (Every similarity, as before, cost 2.3x
    the time at 4300 keypoints a view; gathering each in-band pair's descriptors, 2 GB.)"""
    (p0, d0), (p1, d1) = f0, f1
    n0, n1 = len(p0), len(p1)
    if n0 < 2 or n1 < 2:
        return np.zeros(0, int), np.zeros(0, int)
    h0, h1 = np.c_[p0, np.ones(n0)], np.c_[p1, np.ones(n1)]

    def unit_lines(l):       # |l . x| is then the distance of pixel x to the line
        norm = np.maximum(np.linalg.norm(l[:, :2], axis=1, keepdims=True), 1e-12)
        return (l / norm).astype(np.float32)

    l0, l1 = unit_lines(h1 @ F), unit_lines(h0 @ F.T)                   # lines in view 0 / view 1
    # every line F x0 passes through view 1's epipole (the left null vector of F): in F's
    # left singular basis it is (s1 v1.x0, s2 v2.x0, 0), and its angle orders the pencil,
    # whether the epipole is in the image or at infinity
    _, sv, Vt = np.linalg.svd(F)
    order = np.argsort(np.mod(np.arctan2(sv[1] * (h0 @ Vt[1]), sv[0] * (h0 @ Vt[0])), np.pi), kind="stable")
    h0, h1 = h0.astype(np.float32), h1.astype(np.float32)
    col_best = np.full(n1, -np.inf, np.float32)                         # best similarity per column
    col_row = np.full(n1, -1)
    dist = lambda s: np.sqrt(np.maximum(2 - 2 * s, 0))                  # noqa: E731
    i0, i1 = [], []
    for a in range(0, n0, chunk):
        rows = order[a:a + chunk]
        band = np.abs(l1[rows] @ h1.T) < band_px                        # (c, n1)
        cols = np.flatnonzero(band.any(0))
        if len(cols) == 0:
            continue
        band = band[:, cols] & (np.abs(h0[rows] @ l0[cols].T) < band_px)
        S = d0[rows] @ d1[cols].T                                       # unit RootSIFT: cosines
        S[~band] = -np.inf
        ridx = np.arange(len(S))
        best = S.argmax(1)
        s1 = S[ridx, best].copy()
        S[ridx, best] = -np.inf
        s2 = S.max(1)                                                   # the runner-up in the band
        S[ridx, best] = s1
        cb = S.argmax(0)
        cv = S[cb, np.arange(len(cols))]
        better = cv > col_best[cols]
        col_best[cols[better]], col_row[cols[better]] = cv[better], rows[cb[better]]
        ok = np.isfinite(s1) & (dist(s1) < TUNING.tri_ratio * np.where(np.isfinite(s2), dist(s2), np.inf))
        i0.append(rows[ok])
        i1.append(cols[best[ok]])
    if not i0:
        return np.zeros(0, int), np.zeros(0, int)
    i0, i1 = np.concatenate(i0), np.concatenate(i1)
    mutual = col_row[i1] == i0          # the match must also be its column's best
    i0, i1 = i0[mutual], i1[mutual]
    o = np.argsort(i0, kind="stable")   # in view 0's keypoint order
    return i0[o], i1[o]


def triangulate(p0, p1, K0, K1, T0, T1):
    """Midpoint triangulation of matched pixels -> (depth in camera 0, depth in camera 1,
    ray angle in degrees), each (M,). Depths <= 0 mean the point is behind a camera."""
    r0 = np.c_[p0, np.ones(len(p0))] @ np.linalg.inv(K0).T @ T0[:3, :3].T   # world rays
    r1 = np.c_[p1, np.ones(len(p1))] @ np.linalg.inv(K1).T @ T1[:3, :3].T
    c0, c1 = T0[:3, 3], T1[:3, 3]
    # closest points c0 + a r0, c1 + b r1
    b = c1 - c0
    a00, a01, a11 = (r0 * r0).sum(1), -(r0 * r1).sum(1), (r1 * r1).sum(1)
    y0, y1 = r0 @ b, -(r1 @ b)
    det = a00 * a11 - a01 * a01
    with np.errstate(divide="ignore", invalid="ignore"):
        s0 = (y0 * a11 - a01 * y1) / det
        s1 = (a00 * y1 - a01 * y0) / det
        cos = -a01 / np.sqrt(a00 * a11)
    ang = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    # rays are (u, v, 1) K^-1 in camera coordinates, so the ray parameter is the depth
    return np.nan_to_num(s0, nan=-1.0), np.nan_to_num(s1, nan=-1.0), ang


def _bilinear(img, x, y):
    """img (H,W) float32 sampled at float arrays x, y of one shape; NaN outside."""
    shape, n, width = x.shape, x.size, 4096          # remap maps must stay under 32767 rows
    rows = -(-n // width)
    mx, my = np.empty(rows * width, np.float32), np.empty(rows * width, np.float32)
    mx[:n], my[:n] = x.ravel(), y.ravel()
    mx[n:] = my[n:] = -10.0                         # padding samples fall outside
    out = cv2.remap(img, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.ravel()[:n].reshape(shape)


def _plane_normals(X, R):
    """Surface orientations to try at camera-frame points X (M,3), all facing the camera, in
    the three stages `photo_consistent` tries them: (M,1,3) the ray itself, (M,3,3) the world
    axes (rooms and furniture are mostly axis-aligned; R is the camera-to-world rotation) and
    (M,28,3) tilts of 30/55/75 degrees around the ray."""
    ray = X / np.linalg.norm(X, axis=1, keepdims=True)
    a = np.where(np.abs(ray[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(ray, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(ray, e1)
    tilts = []
    for tilt, n_az in TUNING.tri_plane_tilts:
        t = np.radians(tilt)
        for az in np.linspace(0, 2 * np.pi, n_az, endpoint=False):
            tilts.append(-np.cos(t) * ray + np.sin(t) * (np.cos(az) * e1 + np.sin(az) * e2))
    return -ray[:, None], facing_axes(ray, R), np.stack(tilts, 1)


def facing_axes(ray, R):
    """The world axes as surface normals (M,3,3) at unit rays (M,3) of a camera with
    camera-to-world rotation R, each turned to face the camera."""
    R = np.asarray(R)                               # rows of R: world axes in camera coordinates
    facing = (ray[:, None, :] * R[None]).sum(2, keepdims=True) < 0          # (M,3,1)
    return np.where(facing, R[None], -R[None])


def patch_offsets(r):
    """(du, dv): the float32 pixel offsets (P,) of a (2r+1)^2 patch in raster order (shared,
    read-only)."""
    o = _PATCH_OFFSETS.get(r)
    if o is None:
        g = np.arange(-r, r + 1, dtype=np.float32)
        o = tuple(a.ravel() for a in np.meshgrid(g, g))
        for a in o:
            a.flags.writeable = False
        o = _PATCH_OFFSETS[r] = o
    return o


_PATCH_OFFSETS = {}


def homogeneous(uv):
    """(M,2) pixels -> (M,3) float64 (u, v, 1)."""
    h = np.empty((len(uv), 3))
    h[:, :2] = uv
    h[:, 2] = 1.0
    return h


def plane_zncc(grey_i, grey_j, uv, z, n, K_i, K_j, T_ij, a, na, r, Ki_inv=None):
    """ZNCC (M,C) of view i's (2r+1)^2 patches around pixels uv (M,2) (their zero-mean values
    a (M,P) and norms na (M,)) with view j's image through the planes at depth z (M,C) with
    normals n (M,C,3) in camera i (the planes' homographies; T_ij: camera i -> camera j).
    grey_*: float32 (H,W). -1 where a patch leaves view j or a plane is behind a camera.
    Ki_inv: np.linalg.inv(K_i), when the caller has it."""
    R, t = T_ij[:3, :3], T_ij[:3, 3]
    if Ki_inv is None:
        Ki_inv = np.linalg.inv(K_i)
    du, dv = patch_offsets(r)                                               # (P,) offsets
    # patch pixels as (M,1,P) planes of x and y, in float32 (numpy runs ~4x slower over a
    # trailing axis of 3)
    x = (uv[:, :1].astype(np.float32) + du[None])[:, None]
    y = (uv[:, 1:].astype(np.float32) + dv[None])[:, None]
    X = (homogeneous(uv) @ Ki_inv.T)[:, None] * z[..., None]                # (M,C,3) camera i
    d = np.einsum("mck,mck->mc", n, X)
    # Through the plane n.Y = d, the pixel (x, y) maps to K_j (R ray + t (n.ray) / d) with
    # ray = K_i^-1 (x, y, 1): the part H (x, y, 1), H = K_j R K_i^-1, is the same for every
    # plane, and only the scalar (n.ray) / d = g.(x, y, 1), g = K_i^-T n / d, varies
    H = (K_j @ R @ Ki_inv).astype(np.float32)
    kt = (K_j @ t).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        gv = ((n / d[..., None]) @ Ki_inv).astype(np.float32)               # (M,C,3) K_i^-T n / d
        s = gv[..., :1] * x + gv[..., 1:2] * y + gv[..., 2:]                # (M,C,P) (n.ray)/d
        qz = (H[2, 0] * x + H[2, 1] * y + H[2, 2]) + kt[2] * s
        qx = ((H[0, 0] * x + H[0, 1] * y + H[0, 2]) + kt[0] * s) / qz
        qy = ((H[1, 0] * x + H[1, 1] * y + H[1, 2]) + kt[1] * s) / qz
        # the plane in front of camera i along the ray ((n.ray) d > 0), and of camera j
        bad = ~((s > 0) & (qz > 0) & np.isfinite(qx) & np.isfinite(qy))
    qx[bad] = -10.0
    qy[bad] = -10.0
    pj = _bilinear(grey_j, qx, qy)
    b = pj - pj.mean(2, keepdims=True)
    with np.errstate(invalid="ignore"):
        zn = (a[:, None] * b).sum(2) / (na[:, None] * np.sqrt((b * b).sum(2)) + 1e-6)
    return zn if np.isfinite(zn).all() else np.nan_to_num(zn, nan=-1.0)


def photo_consistent(grey_i, grey_j, uv, z, K_i, K_j, T_i, T_j, r=TUNING.tri_patch_r):
    """Best ZNCC (M,) over surface orientations between the (2r+1)^2 patch of view i around
    each pixel uv (M,2) and view j's image through the plane at depth z with that orientation
    (`plane_zncc`). grey_*: float32 (H,W). -1 where a patch leaves an image.
    Fronto-parallel planes are tried first, then the world axes, then the tilts; each stage
    tries only the patches the earlier ones failed (most matches of a narrow baseline pass the
    first, most on table tops and floors the second)."""
    m = len(z)
    best = np.full(m, -1.0)
    if m == 0:
        return best
    Ki_inv = np.linalg.inv(K_i)
    X = (homogeneous(uv) @ Ki_inv.T) * z[:, None]                           # (M,3) camera i
    T = np.linalg.inv(T_j) @ T_i
    du, dv = patch_offsets(r)
    pi = _bilinear(grey_i, uv[:, :1].astype(np.float32) + du[None], uv[:, 1:].astype(np.float32) + dv[None])
    a = pi - pi.mean(1, keepdims=True)                                      # (M,P)
    na = np.sqrt((a * a).sum(1))
    todo = np.arange(m)
    # fronto-parallel first, then the world axes (table tops, floors, walls), then the tilts:
    # a patch that passes one stage is done, so the order changes the cost, not the decision
    for n in _plane_normals(X, T_i[:3, :3]):                                # (M,N,3) a stage
        if len(todo) == 0:
            break
        n = n[todo]
        zn = plane_zncc(grey_i, grey_j, uv[todo], np.repeat(z[todo, None], n.shape[1], 1), n, K_i, K_j, T,
                        a[todo], na[todo], r, Ki_inv)
        best[todo] = np.maximum(best[todo], zn.max(1))
        todo = todo[best[todo] < TUNING.tri_min_zncc]
    return best


def sensor_noise(rgb):
    """Std of the sensor noise of a uint8 RGB image, grey levels per channel (0 for grey).

    Texture, edges and shading reach every channel together; sensor noise is drawn for each
    on its own. So each channel's fine-scale response (a second-derivative filter) is predicted
    from the other two by least squares, and the spread of what is left is the noise (robust
    median, the filter's and the fit's gains divided out). On rendered views this gives
    0.14-0.58 clean and 1.99-2.45 with noise of std 2, where the grey image's own
    fine-scale response could not tell heavy clean texture from noise. Noise that the
    camera's demosaicing has spread across the channels is underestimated, erring towards
    no smoothing."""
    if rgb.ndim != 3 or rgb.shape[2] < 3 or min(rgb.shape[:2]) < 8:
        return 0.0
    x = rgb.astype(np.float32)
    h, w, s = x.shape[0] - 2, x.shape[1] - 2, TUNING.tri_noise_stride
    r = sum(_NOISE_FILTER[dy, dx] * x[dy:dy + h:s, dx:dx + w:s, :3]           # the filter at
            for dy in range(3) for dx in range(3)).reshape(-1, 3)             # every s-th pixel
    sigma = np.inf
    for c in range(3):
        others = r[:, [k for k in range(3) if k != c]]                       # (N,2)
        coef = np.linalg.solve(others.T @ others + 1e-6 * np.eye(2), others.T @ r[:, c])
        left = np.abs(r[:, c] - others @ coef)
        median = float(np.partition(left, len(left) // 2)[len(left) // 2])
        sigma = min(sigma, median * 1.4826 / float(np.sqrt(1.0 + coef @ coef)))
    return sigma


# Gain 1 on white noise, so its response's spread is the noise's std.
_NOISE_FILTER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32) / 6.0


def grey_image(rgb, max_side=TUNING.tri_max_side, denoise=True):
    """Grey uint8 image downscaled to `max_side` on its long side (None: as it is), and the
    scale factor: what features are found on and matches are checked on.

    `denoise`: smoothed where the sensor noise left after downscaling (`sensor_noise` of the
    downscaled colour image; 1-3 ms) is above TUNING.tri_denoise_sigma. At 640x480, noise of
    std 2 is averaged down to 0.9 and left alone. With noise, SIFT's low contrast threshold
    takes noise extrema for keypoints and the ZNCC check fails on low-contrast texture; clean
    images would lose detail to the blur, so they are left alone. Image-only pose estimation
    (`relpose`) passes False: its rotations get worse when smoothed (doc/tuning.md)."""
    h, w = rgb.shape[:2]
    f = min(1.0, max_side / max(h, w)) if max_side else 1.0
    g = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    if f < 1.0:
        g = cv2.resize(g, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    if denoise and rgb.ndim == 3:
        small = rgb if f >= 1.0 else cv2.resize(rgb, g.shape[::-1], interpolation=cv2.INTER_AREA)
        if sensor_noise(small) > TUNING.tri_denoise_sigma:
            g = cv2.GaussianBlur(g, (0, 0), TUNING.tri_denoise_blur)
    return g, f


def _scaled_K(K, f):
    S = np.diag([f, f, 1.0])
    S[:2, 2] = 0.5 * f - 0.5                    # pixel centres, as cv2.resize maps them
    return S @ K


def transfer_depth(depth_j, K_j, T_j, K_i, T_i, shape_i, min_neighbours=TUNING.tri_gap_neighbours):
    """View j's measured depth carried into view i -> (H,W) float32 depth in view i, NaN where
    nothing lands. Every valid pixel of j is projected and covers its footprint there: a
    square as wide as the pixel appears from view i (f_i z_j / (f_j z_i), up to
    TUNING.tri_max_footprint), so a surface view i sees closer than view j does stays whole instead of
    breaking into dots with the background showing through. Where several land on one pixel
    the nearest wins (a z-buffer: what view j sees behind a foreground object in view i is
    hidden there). Gaps left by slanted surfaces are closed with the nearest neighbour where
    at least `min_neighbours` of the 8 around are filled. (Footprints rather than single
    pixels: more of the view covered, and fewer wrong depths: doc/tuning.md.)"""
    h, w = shape_i
    # pixel (u, v) at depth z in view j lands at q = z P [u, v, 1] + p in view i (homogeneous;
    # its third coordinate is the depth in view i); on j's whole pixel grid at once
    T = np.linalg.inv(T_i) @ T_j
    P = (K_i @ T[:3, :3] @ np.linalg.inv(K_j)).astype(np.float32)
    p = (K_i @ T[:3, 3]).astype(np.float32)
    z = np.asarray(depth_j, np.float32)
    gu = np.arange(z.shape[1], dtype=np.float32)[None]
    gv = np.arange(z.shape[0], dtype=np.float32)[:, None]
    qx, qy, zi = ((P[k, 0] * gu + P[k, 1] * gv + P[k, 2]) * z + p[k] for k in range(3))
    m = TUNING.tri_max_footprint
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = qx / zi, qy / zi
        # invalid depth (NaN, 0, inf) and points behind view i or outside it land nowhere
        ok = (z > 0) & np.isfinite(z) & (zi > 0) & (x > -m) & (x < w + m) & (y > -m) & (y < h + m)
    if not ok.any():
        return np.full((h, w), np.nan, np.float32)
    x, y, zi = x[ok], y[ok], zi[ok]
    f_ratio = np.float32(np.sqrt(abs(np.linalg.det(K_i[:2, :2]) / np.linalg.det(K_j[:2, :2]))))
    # (a pixel a little over one wide stays one: the gap closing below covers what it leaves)
    size = np.clip(np.ceil(f_ratio * z[ok] / zi - TUNING.tri_footprint_slack), 1, m).astype(np.int64)
    out = np.full(h * w, np.inf, np.float32)
    counts = np.bincount(size, minlength=m + 1)             # (not np.unique: a sort, 10 ms at VGA)
    for k in np.flatnonzero(counts):
        if counts[k] == len(size):                          # one size for all: no gathering
            xk, yk, zk = x, y, zi
        else:
            sel = np.flatnonzero(size == k)
            xk, yk, zk = x[sel], y[sel], zi[sel]
        u0 = np.round(xk - (k - 1) / 2).astype(np.int64)
        v0 = np.round(yk - (k - 1) / 2).astype(np.int64)
        for dv in range(k):
            for du in range(k):
                u, v = u0 + du, v0 + dv
                inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
                np.minimum.at(out, v[inside] * w + u[inside], zk[inside])   # a z-buffer
    out = out.reshape(h, w)
    out[np.isinf(out)] = np.nan
    if min_neighbours:
        filled = np.isfinite(out)
        nearest = cv2.erode(np.where(filled, out, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
        count = cv2.boxFilter(filled.astype(np.float32), -1, (3, 3), normalize=False)
        gap = ~filled & (count >= min_neighbours) & np.isfinite(nearest)
        out[gap] = nearest[gap]
    return out


def carried_depth(K, T, depth, i, shape_i):
    """View i's depth from every other posed view that has depth (`transfer_depth`, the
    nearest where several land), or None when there is none. K, T, depth: per-view lists with
    None where not given."""
    maps = [transfer_depth(depth[j], K[j], T[j], K[i], T[i], shape_i) for j in range(len(depth))
            if j != i and depth[j] is not None and K[j] is not None and T[j] is not None]
    if not maps:
        return None
    return np.fmin.reduce(maps) if len(maps) > 1 else maps[0]


def carried_whole(depth):
    """Whether a posed view's depth (None or (H,W), NaN invalid) is dense enough (at least
    TUNING.tri_carry_only_fraction of its pixels) to be carried into other views whole rather than
    matched against."""
    return depth is not None and np.count_nonzero(np.isfinite(depth)) >= TUNING.tri_carry_only_fraction * depth.size


def metric_evidence(images, K, T, depth, views, cache=None):
    """For each view index in `views` (posed, with K, without depth): (pixels (M,2), metric depth
    (M,)) of features triangulated against every other posed view but those with dense depth
    (at least TUNING.tri_carry_only_fraction of the pixels: they give theirs through `carried_depth`).
    K, T, depth: per-view lists with None where not given. `cache`: a dict kept between calls on the same images, so their features and
    grey images are computed once."""
    posed = [i for i in range(len(images)) if K[i] is not None and T[i] is not None]
    cache = {} if cache is None else cache
    feats, greys = cache.setdefault('feats', {}), cache.setdefault('greys', {})
    out = {}
    for i in views:
        uv_all, z_all = [], []
        for j in posed:
            if j == i:
                continue
            if np.linalg.norm(T[j][:3, 3] - T[i][:3, 3]) <= 0:
                continue
            if carried_whole(depth[j]):
                # a posed depth camera's view already measures everything the two views both
                # see: `carried_depth` brings it in (matching against it too costs time and adds
                # no accuracy). Sparse depth (another view's triangulated
                # features, in the second pass for views posed by matching) carries too little
                continue
            for k in (i, j):
                if k not in feats:
                    # the grey image features are found on is the one matches are checked on
                    g, f = grey_image(images[k])
                    feats[k] = features(images[k], grey=(g, f))
                    greys.setdefault(k, (g.astype(np.float32), f))
            for k in (i, j):
                if k not in greys:
                    g, f = grey_image(images[k])
                    greys[k] = g.astype(np.float32), f
            uv, z = pair_samples(feats[i], feats[j], greys[i], greys[j], K[i], K[j], T[i], T[j],
                                 images[i].shape[:2])
            uv_all.append(uv)
            z_all.append(z)
        if uv_all:
            out[i] = (np.concatenate(uv_all), np.concatenate(z_all))
        else:
            out[i] = (np.zeros((0, 2)), np.zeros(0))
    return out


def pair_samples(feats_i, feats_j, grey_i, grey_j, K_i, K_j, T_i, T_j, shape_i, max_side=TUNING.tri_max_side):
    """(pixels (M,2), metric depth (M,)) of view i's features (`features`) matched against view
    j's within the epipolar band, triangulated and photometrically checked on the grey images
    (float32 grey, scale) they were found on (`grey_image` at `max_side`). shape_i: view i's
    (H, W) at input resolution."""
    h, w = shape_i
    band = TUNING.tri_band_px * max(h, w) / max_side if max(h, w) > max_side else TUNING.tri_band_px
    i0, i1 = epipolar_matches(feats_i, feats_j, fundamental(K_i, K_j, T_i, T_j), band)
    if not len(i0):
        return np.zeros((0, 2)), np.zeros(0)
    p0, p1 = feats_i[0][i0], feats_j[0][i1]
    z0, z1, ang = triangulate(p0, p1, K_i, K_j, T_i, T_j)
    ok = (z0 > 0) & (z1 > 0) & (ang >= TUNING.tri_min_parallax_deg)
    p0, z0 = p0[ok], z0[ok]
    (gi, fi), (gj, fj) = grey_i, grey_j
    ok = photo_consistent(gi, gj, (p0 + 0.5) * fi - 0.5, z0, _scaled_K(K_i, fi), _scaled_K(K_j, fj),
                          T_i, T_j) >= TUNING.tri_min_zncc
    return p0[ok], z0[ok]


def neighbour_consistent(uv, z, k=TUNING.tri_neighbour_k, tol=np.log(TUNING.tri_neighbour_tol)):
    """bool (M,): samples whose log depth is within tol of the median of their k nearest image
    neighbours (a wrong match lands far from the surface its neighbours agree on)."""
    from scipy.spatial import cKDTree

    if len(z) <= k:
        return np.ones(len(z), bool)
    _, nb = cKDTree(uv).query(uv, k + 1)
    lz = np.log(z)
    med = np.median(lz[nb[:, 1:]], axis=1)
    return np.abs(lz - med) < tol
