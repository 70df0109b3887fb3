"""Reconstructor: numpy in, numpy out. Resizing, metric bookkeeping and back-projection around
the MAGP network; no ROS.

    rec = Reconstructor()                              # shipped weights, CPU
    out = rec(images, K=None, cam_to_world=None, depth=None)

Given inputs are respected: returned intrinsics and extrinsics are the given ones, and where
valid depth was given the output depth is that depth (the network fills and corrects the rest).
"""
from __future__ import annotations

import concurrent.futures
import os

import numpy as np
import torch
import torch.nn.functional as F

from magp_ros.engine.rig.fill import SPARSE_FRACTION, depth_prior
from magp_ros.engine.geometry import backproject, scale_intrinsics  # noqa: F401  (backproject: the Reconstructor's API)
from magp_ros.engine.model import MAGP, MAGPConfig

DEFAULT_RESOLUTION = 192  # model input width; height follows the aspect ratio
# Largest view accepted: the outputs are at the input resolution (~20 bytes a pixel kept, a few
# times that while computing), so a bigger image is refused before anything is allocated.
MAX_PIXELS = 1 << 25  # e.g. 8192 x 4096


def limit_threads(n):
    """Give torch and every BLAS loaded in the process (numpy's, scipy's and OpenCV's OpenBLAS)
    the same n threads. A BLAS team on every core stalls whenever another process holds one:
    with one of 2 cores busy, the feature matcher of a 2-RGB-camera call at 640x480 took 540 ms
    with OpenBLAS on both cores and 30 ms on one."""
    import cv2  # noqa: F401  (each loads its own OpenBLAS: load them before limiting)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")


def _per_view(x, v, name):
    if x is None:
        return [None] * v
    if isinstance(x, np.ndarray) and x.ndim >= 1 and x.shape[0] == v and x.dtype != object:
        x = list(x)
    try:
        x = list(x)
    except TypeError:
        raise ValueError(f"{name}: expected None or a list of {v} entries (one per view), got "
                         f"{type(x).__name__}") from None
    if len(x) != v:
        raise ValueError(f"{name}: got {len(x)} entries for {v} views (give None or one entry per view)")
    return x


HOLES_AT_PIXELS = 0.25  # views with at most this share of holes are corrected at the holes only


def upsample_at(a, ys, xs, h0, w0):
    """a (h,w) float32 bilinearly upsampled to (h0,w0) as F.interpolate(align_corners=False)
    does it, but only at the pixels (ys, xs): float32 (N,)."""
    h, w = a.shape

    def taps(idx, n, n0):
        # source coordinates in float32, as PyTorch's CPU kernel computes them
        f = np.float32
        src = np.maximum(f(n / n0) * (idx.astype(f) + f(0.5)) - f(0.5), f(0))
        i0 = np.minimum(src.astype(np.int64), n - 1)
        return i0, np.minimum(i0 + 1, n - 1), src - i0.astype(f)

    y0, y1, wy = taps(ys, h, h0)
    x0, x1, wx = taps(xs, w, w0)
    top = a[y0, x0] * (1 - wx) + a[y0, x1] * wx
    bottom = a[y1, x0] * (1 - wx) + a[y1, x1] * wx
    return top * (1 - wy) + bottom * wy


def _float_array(x, i, name, dtype=np.float64):
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"view {i}: {name} is not a numeric array: {exc}") from None


def check_image(im, i):
    try:
        im = np.asarray(im)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"view {i}: image is not an array: {exc}") from None
    if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
        raise ValueError(f"view {i}: image must be uint8 RGB (H,W,3), got {im.dtype} {im.shape}")
    h, w = im.shape[:2]
    if h < 1 or w < 1:
        raise ValueError(f"view {i}: image is {w}x{h}, expected at least 1x1")
    if h * w > MAX_PIXELS:
        raise ValueError(f"view {i}: image is {w}x{h} = {h * w} pixels, more than the {MAX_PIXELS} "
                         f"a view may have (outputs are at the input size); downscale it first")
    return im


def check_pose(T, i):
    T = _float_array(T, i, "cam_to_world")
    if T.shape != (4, 4):
        raise ValueError(f"view {i}: cam_to_world must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"view {i}: cam_to_world has non-finite values")
    if np.abs(T[3] - (0, 0, 0, 1)).max() > 1e-9:
        raise ValueError(f"view {i}: cam_to_world bottom row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        raise ValueError(f"view {i}: cam_to_world rotation is not a proper rotation (R^T R != I or det < 0)")
    return T


def check_K(K, i):
    K = _float_array(K, i, "K")
    if K.shape != (3, 3):
        raise ValueError(f"view {i}: K must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-12:
        raise ValueError(f"view {i}: K is singular or has fx/fy <= 0 or non-finite entries: {K.tolist()}")
    if np.abs(K[2] - (0, 0, 1)).max() > 1e-9:
        raise ValueError(f"view {i}: K third row is {K[2].tolist()}, expected [0, 0, 1] (pinhole)")
    return K


def check_finite(out):
    """Refuse a result with NaN/Inf (inputs beyond float32, or given poses and depths of wildly
    different scale overflow the network) rather than return it."""
    for key in ("depth", "confidence", "K", "cam_to_world", "points", "tokens"):
        a = out[key]
        if a is None:
            continue
        bad = [i for i in range(a.shape[0]) if not np.isfinite(a[i]).all()]
        if bad:
            raise ValueError(f"view {bad[0]}: the {key} computed is not finite (views {bad}); the given "
                             "K, cam_to_world or depth are out of range or of inconsistent scale "
                             "(e.g. cameras kilometres apart around depths of millimetres)")
    return out


def cpu_has_bf16():
    """True on CPUs with native bf16 matrix instructions (AVX512-BF16 or AMX), where bf16 autocast
    is faster; on others it is emulated and slower."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


GRID = 2.0 ** -32      # inputs in the metric unit are rounded to this (about 2e-10 of the unit)


def _grid(x):
    return np.round(np.asarray(x, np.float64) / GRID) * GRID


def metric_unit(T, D):
    """The scene's own unit of length, from the given metric inputs only (so it scales with
    them): the median of the given depths, else the mean distance of the posed cameras from
    their centroid, else 1 (no metric input: nothing to normalise)."""
    ds = [d.ravel() for d in D if d is not None]
    if ds:
        step = max(1, sum(len(d) for d in ds) // 40000)     # which pixels: not the scale
        z = np.concatenate([d[::step] for d in ds])
        z = z[np.isfinite(z)]
        if len(z) == 0:                                      # all valid samples between the stride
            z = np.concatenate([d[np.isfinite(d)] for d in ds])
        return float(np.median(z))
    c = np.array([t[:3, 3] for t in T if t is not None])
    if len(c) >= 2:
        spread = float(np.linalg.norm(c - c.mean(0), axis=1).mean())
        if spread > 0:
            return spread
    return 1.0


def _in_unit(T, unit):
    out = np.array(T, np.float64)
    out[:3, 3] = _grid(out[:3, 3] / unit)
    return out


def depth_to_model(d, w, h):
    """Depth (H0,W0) NaN-invalid -> (h,w) float32 at the model's resolution, 0 = invalid.
    Resized by nearest neighbour: measured values stay unblended (no invented depths at
    edges), and the density stays the sensor's, as in training. Samples so sparse that none
    sits on a pixel nearest resizing picks (a few triangulated features) are splatted instead,
    each into the model pixel it falls in (the nearer wins), so their evidence is not lost."""
    import cv2

    h0, w0 = d.shape
    out = np.nan_to_num(cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST), nan=0.0)
    if (out > 0).any():
        return out
    v, u = np.nonzero(np.isfinite(d))
    z = d[v, u]
    o = np.argsort(-z)                                  # far first: the nearest write wins
    um = np.clip(np.round((u[o] + 0.5) * (w / w0) - 0.5).astype(int), 0, w - 1)
    vm = np.clip(np.round((v[o] + 0.5) * (h / h0) - 0.5).astype(int), 0, h - 1)
    out = np.zeros((h, w), np.float32)
    out[vm, um] = z[o]
    return out


def _pixels(uv, shape):
    """(rows, cols) of the pixels nearest the points uv (M,2), clipped to an image of `shape`."""
    h, w = shape
    return np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1), np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)


def rig_depth(images, K, T, D, cache=None):
    """{view: (depth (H,W) float32 metres, NaN elsewhere, sample count)} for the views
    that have K and a pose but no depth, when another view is posed: every pixel of the posed
    depth views carried in (nearest first), features triangulated against the other posed
    views where none landed (`magp_ros.engine.rig.triangulate`; `cache` as for its `metric_evidence`)
    and grown from there across wide baselines (`magp_ros.engine.rig.propagate`, `growth_pairs`),
    and where still nothing is, the depth of stereo pairs among the views without depth
    (`stereo_pairs`): a pair's own views get it directly, the others carried in like a depth
    camera's. The sample count is the number of pixels with depth."""
    from magp_ros.engine.rig import propagate
    from magp_ros.engine.rig import triangulate as tri

    posed = [i for i in range(len(images)) if K[i] is not None and T[i] is not None]
    need = [i for i in posed if D[i] is None]
    if len(posed) < 2 or not need:
        return {}
    cache = {} if cache is None else cache
    evidence = tri.metric_evidence(images, K, T, D, need, cache)
    for i, (uv, z) in evidence.items():
        keep = tri.neighbour_consistent(uv, z)
        evidence[i] = (uv[keep], z[keep])
    pairs = growth_pairs(T, D, need, posed)
    evidence = propagate.densify(images, K, T, evidence, pairs, cache.setdefault('greys', {}))
    dense = stereo_pairs(images, K, T, need, evidence, cache)
    out = {}
    for i, (uv, z) in evidence.items():
        h, w = images[i].shape[:2]
        d = tri.carried_depth(K, T, D, i, (h, w))
        d = np.full((h, w), np.nan, np.float32) if d is None else d
        # triangulated samples where no depth view's measurement landed
        r, c = _pixels(uv, (h, w))
        free = np.isnan(d[r, c])
        d[r[free], c[free]] = z[free]
        if i in dense:
            np.copyto(d, dense[i], where=np.isnan(d))
        elif dense:
            # a view beside a stereo pair (a wrist camera) gets the pair's depth carried in,
            # as from a depth camera
            carried = tri.carried_depth(K, T, [dense.get(j) for j in range(len(images))], i, (h, w))
            if carried is not None:
                np.copyto(d, carried, where=np.isnan(d))
        n = int(np.isfinite(d).sum())
        if n < tri.MIN_POINTS:
            continue
        out[i] = (d, n)
    return out


SCALE_FIELD_SIGMA = 0.04   # of the image's long side: the reach of one sample's local scale
SCALE_FIELD_FLOOR = 1e-3   # sample weight (of its densest) below which the median scale takes over
SAMPLES_REACH = (0.1, 0.15)  # of the long side: the pass given the samples counts to this distance
                             # from a sample, the monocular depth alone from this one
NEAR_MONO_WEIGHT = 0.5     # near the samples: this share (in log depth) is the scaled monocular depth,
NEAR_MONO_RAMP = 0.05      # from this distance (of the long side); it rises from 0 at a sample
# (validation scenes 10^6 + j, j < 120, image+camera: the near share 0 -> 0.5 took delta<1.25
#  0.712 -> 0.717, but delta<1.03 0.459 -> 0.443 (the prior is coarser than the samples it is
#  scaled to); ramped in over 0.05, 0.716 and 0.457. A wider field, sigma 0.08, added +0.004
#  on validation but cost the room bag 0.022, so it stays 0.04)


# The network reads sparse samples as given depth and is as sure of its depth far from them as
# at them (validation, image+camera: its 1 - 1/confidence was 0.99 at every distance, while the
# composed depth's accuracy fell 0.95 -> 0.3; within a distance band it did not rank the
# error). So a view composed with the shape prior publishes the accuracy measured for the
# composition: exp(-10 |log error|) (what the confidence head is trained to predict, as
# 1 - 1/confidence) against the distance to the nearest sample, in the long side's fractions
# (validation scenes 10^6 + j, j < 120, image+camera, session 20's prior; flat beyond 0.125,
# where it measured 0.32-0.30), and PRIOR_ACCURACY where the prior's shape stands whole.
SAMPLE_ACCURACY = ((0.0, 0.95), (0.0125, 0.88), (0.035, 0.54), (0.075, 0.39), (0.125, 0.32),
                   (0.2, 0.32), (0.32, 0.30), (0.5, 0.30))
PRIOR_ACCURACY = 0.062


# With depth given, the network is as sure of its fill in the holes as of the measured pixels
# (validation, 40 scenes: 1 - 1/confidence 0.988 in the holes of realistic depth, whose
# measured accuracy is 0.635; 0.982 against 0.934 between sparse samples). Hole pixels keep its
# ranking with their predicted error rate 1/confidence times the measured ratio of the two
# error rates: (sparse input (< SPARSE_FRACTION valid), dense input with holes).
FILL_ERROR_FACTOR = (3.7, 30.0)


def filled_confidence(conf, valid):
    """Confidence (H,W) of a view given depth (valid: bool (H,W), where it was): the network's
    `conf` at the measured pixels, in the holes its error rate scaled by FILL_ERROR_FACTOR."""
    k = FILL_ERROR_FACTOR[0] if valid.mean() < SPARSE_FRACTION else FILL_ERROR_FACTOR[1]
    return np.where(valid, conf, np.maximum(np.float32(1.0), conf / np.float32(k))).astype(np.float32)


def sample_distance(samples):
    """Distance (H,W) of each pixel to the nearest sample (bool (H,W)), in pixels."""
    import cv2

    return cv2.distanceTransform((~samples).astype(np.uint8), cv2.DIST_L2, 3)


def composed_confidence(samples):
    """Confidence (H,W) of a view composed by `monocular_away_from_samples` (samples bool
    (H,W); none: the prior's shape whole), in the confidence head's terms: 1 / (1 - accuracy)."""
    if not samples.any():
        acc = np.full(samples.shape, PRIOR_ACCURACY, np.float32)
    else:
        knots, values = zip(*SAMPLE_ACCURACY)
        acc = np.interp(sample_distance(samples) / max(samples.shape), knots, values).astype(np.float32)
    return 1.0 / (1.0 - acc)


def prior_at_sample_scale(mono, full, samples):
    """`mono` (H,W) at one scale: the median ratio of `full` to it at the samples (bool (H,W))."""
    return (mono * np.float32(np.median(full[samples] / mono[samples]))).astype(np.float32)


def local_scale_field(mono, full, samples):
    """log of the factor (H,W) that takes depth `mono` to `full` at the sample pixels
    (bool (H,W)): each pixel's Gaussian-weighted mean log ratio of the samples around it,
    their median far from every sample."""
    import cv2

    h, w = mono.shape
    lr = np.log(np.maximum(full, 1e-12) / np.maximum(mono, 1e-12)).astype(np.float32)
    g = float(np.median(lr[samples]))
    m = samples.astype(np.float32)
    # the field is smooth: built at up to 1/4 of the resolution (area sums keep the weights)
    f = max(1, int(max(h, w) // 160))
    small = (max(1, w // f), max(1, h // f))
    sigma = SCALE_FIELD_SIGMA * max(small)
    num, den = (cv2.GaussianBlur(cv2.resize(a, small, interpolation=cv2.INTER_AREA), (0, 0), sigma,
                                 borderType=cv2.BORDER_REFLECT) for a in (m * (lr - g), m))
    field = g + num / (den + SCALE_FIELD_FLOOR * float(den.max()) + 1e-30)
    return cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR)


def monocular_away_from_samples(mono, full, samples):
    """Depth (H,W) from `full` (a pass given sparse samples, bool (H,W)) and the monocular
    depth `mono` scaled to the samples by `local_scale_field`. Near the samples, where `full`
    interpolates between them as every view that sees them does, the two are averaged in log
    depth (NEAR_MONO_WEIGHT, from NEAR_MONO_RAMP on; at the samples `full` alone, which keeps
    them): their errors differ, so the mean is better than either. Farther out, where `full`
    can only extrapolate the nearest samples, the scaled monocular depth alone; a linear blend
    between SAMPLES_REACH's two distances."""
    near, far = (r * max(mono.shape) for r in SAMPLES_REACH)
    dist = sample_distance(samples)
    wm = (NEAR_MONO_WEIGHT * np.clip(dist / (NEAR_MONO_RAMP * max(mono.shape)), 0.0, 1.0)
          + (1 - NEAR_MONO_WEIGHT) * np.clip((dist - near) / (far - near), 0.0, 1.0))
    log_mono = np.log(np.maximum(mono, 1e-12)) + local_scale_field(mono, full, samples)
    return np.exp((1 - wm) * np.log(np.maximum(full, 1e-12)) + wm * log_mono).astype(np.float32)


STEREO_SCALE_SAMPLES = 20     # triangulated features on a stereo view that set its scale


def growth_pairs(T, D, need, posed):
    """Ordered pairs (i, j) whose triangulated samples in view i are grown against view j
    (`magp_ros.engine.rig.propagate`): i without depth, j posed without dense depth (a depth camera's is
    carried in whole), not a stereo pair (semi-global matching covers those), and of those
    the j whose optical axis is nearest i's: the most overlap and the least foreshortening.
    (Every partner, on validation rigs at 320x240: 3 views δ<1.25 0.703 -> 0.707 for 0.36 ->
    0.46 s a call, 4 views 0.773 -> 0.777 for 0.6 -> 0.9 s; the growth is carried into every
    view anyway.)"""
    from magp_ros.engine.rig import stereo
    from magp_ros.engine.rig import triangulate as tri

    pairs = []
    for i in need:
        cand = [j for j in posed
                if j != i and not tri.carried_whole(D[j]) and np.linalg.norm(T[j][:3, 3] - T[i][:3, 3]) > 0
                and not stereo.side_by_side(T[i], T[j]) and not stereo.side_by_side(T[j], T[i])]
        if cand:
            pairs.append((i, max(cand, key=lambda j: float(np.dot(T[i][:3, 2], T[j][:3, 2])))))
    return pairs


def stereo_pairs(images, K, T, views, evidence, cache):
    """{view: depth (H,W), NaN where unmatched} for the views in `views` (posed, without
    depth) that form a stereo pair with another of them: the left view's depth by semi-global
    matching (`magp_ros.engine.rig.stereo.pair_depth`, searched from a little nearer than its nearest
    triangulated sample to twice its farthest) and scaled to its triangulated features where
    at least STEREO_SCALE_SAMPLES lie on it, the right view's that depth carried over
    (`transfer_depth`)."""
    from magp_ros.engine.rig import stereo
    from magp_ros.engine.rig import triangulate as tri

    # not the feature matching's denoised greys: semi-global matching aggregates its own
    # costs, and smoothing only blunts it (noise std 2, 46 validation stereo scenes: depth
    # delta<1.03 0.687 smoothed, 0.691 not)
    greys = cache.setdefault('stereo_greys', {})
    out = {}
    for a in views:
        for b in views:
            if a == b or a in out or not stereo.side_by_side(T[a], T[b]):
                continue
            for k in (a, b):
                if k not in greys:
                    greys[k] = tri.grey_image(images[k], denoise=False)
            (ga, fa), (gb, _) = greys[a], greys[b]
            uv, z = evidence.get(a, (np.zeros((0, 2)), np.zeros(0)))
            z_min = z_max = None
            if len(z) >= tri.MIN_POINTS:
                z_min = float(np.quantile(z, 0.01)) / 1.5
                z_max = float(np.quantile(z, 0.99)) * stereo.MAX_DEPTH_SAMPLES
            shape = images[a].shape[:2]
            d = stereo.pair_depth(ga, gb, fa, K[a], K[b], T[a], T[b], shape, z_min, z_max)
            if d is None or not np.isfinite(d).any():
                continue
            # sub-pixel disparities are biased by a scene-dependent 0.3-0.8 %; the triangulated
            # features (sub-pixel keypoints, photometrically checked) are not, and set the scale
            r, c = _pixels(uv, shape)
            at = np.isfinite(d[r, c])
            if at.sum() >= STEREO_SCALE_SAMPLES:
                d *= np.float32(np.median(z[at] / d[r[at], c[at]]))
            out[a] = d
            if b not in out:
                out[b] = tri.transfer_depth(d, K[a], T[a], K[b], T[b], images[b].shape[:2])
    return out


class Reconstructor:
    """MAGP inference on numpy arrays. `weights`: path, None (shipped) or 'random' (untrained,
    for development only). `triangulate`: give views that have a camera but no depth the
    depth triangulated from the rig (`rig_depth`), and views posed by matching the depth
    triangulated with those poses (a second network pass; from images alone, scaled to the
    first pass's depth, the network's guess of a scale images cannot give); False leaves them
    to the network alone.
    `relpose`: give views without extrinsics the pose found from matched features
    (`magp_ros.engine.rig.relpose`) where it is well supported; False keeps the camera head's.
    `mono`: the monocular shape prior (`magp_ros.engine.mono`) for views without depth: far from
    sparse samples, averaged in near them, and whole where there are none; a weights path,
    None (shipped, if present) or False (the network's depth there).
    `bf16`: autocast the network to bfloat16 (None: where the CPU has native bf16; the plane
    sweep and all geometry stay float32; magp_eval's figures are the same to 4 digits).
    `num_threads`: torch's and the BLAS libraries' threads (`limit_threads`; for the whole
    process); None leaves both as they are."""

    def __init__(self, weights=None, device="cpu", resolution=None, num_threads=None, bf16=None,
                 triangulate=True, relpose=True, mono=None):
        if num_threads:
            limit_threads(int(num_threads))
        self.device = torch.device(device)
        if weights == "random":
            cfg, meta, state = MAGPConfig(), {}, None
        else:
            from magp_ros.weights import load_state

            state, cfg_d, meta = load_state(weights)
            cfg = MAGPConfig(**cfg_d)
        self.model = MAGP(cfg)
        if state is not None:
            self.model.load_state_dict(state)
        self.model.eval().to(self.device)
        self.meta = meta
        self.cfg = cfg
        self.resolution = int(resolution or meta.get("resolution", DEFAULT_RESOLUTION))
        self.bf16 = bool(bf16) if bf16 is not None else (self.device.type == "cpu" and cpu_has_bf16())
        if self.bf16:
            self._cast_weights_bf16()
        # the DPT head's convolutions take NHWC maps (see DPTHead.forward); NHWC weights keep
        # mkldnn from reordering both: 2 views at the default size, forward 38 -> 30 ms in fp32,
        # 31 -> 28 ms in bf16 (2 threads)
        self.model.dpt_head.to(memory_format=torch.channels_last)
        self._pool, self._pool_pid = None, None
        self.triangulate = bool(triangulate)
        self.relpose = bool(relpose)
        if mono is False:
            self.mono = None
        else:
            from magp_ros.engine.mono import load_mono

            self.mono = load_mono(mono)
        w, h = self.model_size(4 / 3)
        self.input_size = (w, h)
        self.token_dim = cfg.dim + 4          # learned features + (x, y, z, depth) in metres
        self.tokens_per_view = 1 + (w // cfg.patch) * (h // cfg.patch)

    def _prior_pool(self):
        """One helper thread, made in the process that uses it (a pool inherited through fork
        has no thread and would never run the work)."""
        if self._pool_pid != os.getpid():
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="magp_prior")
            self._pool_pid = os.getpid()
        return self._pool

    def _cast_weights_bf16(self):
        """Store the Linear and Conv2d weights that run under bf16 autocast in bf16, so autocast
        does not cast them again on every call (~200 copies a forward); the layers kept in fp32
        (camera head, the DPT head's output layer) stay fp32. Same values, same outputs."""
        keep = {id(m) for m in self.model.camera_head.modules()} | {id(self.model.dpt_head.out[-1])}
        for m in self.model.modules():
            if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d)) and id(m) not in keep:
                m.to(torch.bfloat16)

    def model_size(self, aspect):
        """(W, H) the network runs at for an image of width/height `aspect`."""
        p = self.cfg.patch
        w = max(p, int(round(self.resolution / p)) * p)
        h = max(p, int(round(self.resolution / aspect / p)) * p)
        return w, h

    # ------------------------------------------------------------------ validation
    def _check(self, images, K, cam_to_world, depth):
        if isinstance(images, np.ndarray) and images.ndim == 4:
            images = list(images)
        try:
            images = list(images)
        except TypeError:
            raise ValueError(f"images: expected a list of uint8 RGB arrays, got {type(images).__name__}") from None
        if not images:
            raise ValueError("images: need at least one view")
        v = len(images)
        h0, w0 = None, None
        images = [check_image(im, i) for i, im in enumerate(images)]
        for i, im in enumerate(images):
            if h0 is None:
                h0, w0 = im.shape[:2]
            elif im.shape[:2] != (h0, w0):
                raise ValueError(f"view {i}: image size {im.shape[1]}x{im.shape[0]} differs from view 0's {w0}x{h0}")
        K = [None if k is None else check_K(k, i) for i, k in enumerate(_per_view(K, v, "K"))]
        T = [None if t is None else check_pose(t, i) for i, t in enumerate(_per_view(cam_to_world, v, "cam_to_world"))]
        D = []
        for i, d in enumerate(_per_view(depth, v, "depth")):
            if d is None:
                D.append(None)
                continue
            with np.errstate(over="ignore"):  # float64 beyond float32 -> inf -> invalid
                d = _float_array(d, i, "depth", np.float32)
            if d.shape != (h0, w0):
                raise ValueError(f"view {i}: depth shape {d.shape} does not match the image ({h0}, {w0})")
            d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
            D.append(d if np.isfinite(d).any() else None)
        return images, K, T, D, (h0, w0)

    # ------------------------------------------------------------------ inference
    @torch.inference_mode()
    def __call__(self, images, K=None, cam_to_world=None, depth=None, points=True):
        """See the module docstring; `points=False` skips the full-resolution point maps
        (`points` is then None) for callers that back-project a subsample themselves."""
        images, K_in, T_given, D_given, (h0, w0) = self._check(images, K, cam_to_world, depth)
        v = len(images)
        # everything below runs in a unit measured from the metric inputs, with translations
        # rounded to a fine grid of it: scaling the given translations and depths by any alpha
        # then gives the same numbers to work on, so every threshold (feature checks, the plane
        # sweep, bf16 rounding) decides the same way and f(I, K, R, a t, a D) = a f(I, K, R, t, D)
        # holds to float precision, not only approximately
        unit = metric_unit(T_given, D_given)
        T_in = [None if t is None else _in_unit(t, unit) for t in T_given]
        # (depth: float64 division, then float32; the caller's own float32 rounding of a scaled
        # depth is below what any grid could undo)
        D_in = [None if d is None else (d.astype(np.float64) / unit).astype(np.float32) for d in D_given]
        given_depth = np.array([d is not None for d in D_in])
        k_mask = np.array([k is not None for k in K_in])
        p_mask = np.array([t is not None for t in T_in])
        rig_points = {}
        tri_cache = {}      # features and grey images, shared by both rig triangulations
        if self.triangulate:
            rig_points = rig_depth(images, K_in, T_in, D_in, cache=tri_cache)
            D_in = [rig_points[i][0] if i in rig_points else D_in[i] for i in range(v)]
        net = self._infer(images, K_in, T_in, D_in, (h0, w0))
        K_out, T_out, ref = net["K"], net["cam_to_world"], net["ref"]
        # the shape prior's depth for the views without depth whose samples are sparse or absent
        sparse = [i for i in range(v) if D_given[i] is None
                  and (i not in rig_points or rig_points[i][1] < SPARSE_FRACTION * h0 * w0)]
        shape = self._monocular_shape(images, net["depth"], sparse)
        first = net
        matched = self._poses_from_matches(images, K_in, T_in, D_in, K_out, T_out, ref) if self.relpose else {}
        if self.triangulate and matched:
            # views posed by matching can be triangulated like a given rig (in the unit of the
            # matched translations): their depth from those poses, then the network once more
            # with it; poses and intrinsics stay the ones the depth was triangulated with
            # (views with rig points have depth now: only the newly posed ones are triangulated)
            extra = rig_depth(images, list(K_out), list(T_out), D_in, cache=tri_cache)
            if extra:
                rig_points.update(extra)
                D_in = [extra[i][0] if i in extra else D_in[i] for i in range(v)]
                net = self._infer(images, K_in, T_in, D_in, (h0, w0))
                # the evidence the inputs carried, not the pass's
                net["K"], net["cam_to_world"], net["scale_mode"] = K_out, T_out, first["scale_mode"]
        # Sparse samples (wide baselines: not a stereo pair's dense matching) pin the network
        # only near them; farther out it extrapolates the nearest ones, and the shape prior,
        # scaled to the samples around, is better. Views without samples take the prior's
        # shape whole, at the network's median depth. Without a prior, from images alone, the
        # first pass's shape stands in (MODEL_CARD, "Monocular shape prior"). From images alone
        # the samples rest on matched poses, a few degrees off: bent to them locally the prior's
        # shape got worse, so there it keeps its shape whole at their median scale (validation,
        # aligned delta 0.760 -> 0.797; one factor per scene 0.647 -> 0.663).
        images_alone_twice = first is not net and not (p_mask.sum() >= 2 or given_depth.any())
        whole_at_sample_scale = images_alone_twice and bool(shape)
        if not shape and images_alone_twice:
            shape = {i: first["depth"][i] for i in sparse if i in rig_points}
        for i, mono in shape.items():
            samples = np.isfinite(rig_points[i][0]) if i in rig_points else np.zeros((h0, w0), bool)
            if i not in rig_points:
                net["depth"][i] = mono
            elif rig_points[i][1] >= SPARSE_FRACTION * h0 * w0:
                continue
            elif whole_at_sample_scale:
                net["depth"][i] = prior_at_sample_scale(mono, net["depth"][i], samples)
                samples = np.zeros_like(samples)        # its confidence: the prior's shape whole
            else:
                net["depth"][i] = monocular_away_from_samples(mono, net["depth"][i], samples)
            net["conf"][i] = composed_confidence(samples)
        if images_alone_twice:
            # a second pass from images alone: the matched translations' length is the camera
            # head's guess; the network's depth is the better-founded guess of the scale (as
            # one pass would give it)
            guess = np.stack([shape[i] if i in shape else first["depth"][i] for i in range(v)])
            k = float(np.median(guess) / np.median(net["depth"]))
            net["depth"] = net["depth"] * np.float32(k)
            rel = np.linalg.inv(T_out[ref]) @ T_out            # about the reference view
            rel[:, :3, 3] *= k
            T_out = T_out[ref] @ rel
        # back to metres; given inputs come back exactly as given
        depth_out = net["depth"] * np.float32(unit)
        T_out = T_out.copy()
        T_out[:, :3, 3] *= unit
        for i in range(v):
            if T_given[i] is not None:
                T_out[i] = T_given[i]
            if D_given[i] is not None:
                valid = np.isfinite(D_given[i])
                np.copyto(depth_out[i], D_given[i], where=valid)
                net["conf"][i] = filled_confidence(net["conf"][i], valid)

        if points:
            points = np.stack([backproject(depth_out[i], K_out[i], T_out[i]) for i in range(v)]).astype(np.float32, copy=False)
        else:
            points = None
        tokens = self._geometry_tokens(net["tokens"], depth_out, K_out, T_out)
        return check_finite({
            "depth": depth_out,
            "confidence": net["conf"],
            "K": K_out,
            "cam_to_world": T_out,
            "points": points,
            "tokens": tokens,
            "scale": net["scale"] * unit,
            "scale_mode": net["scale_mode"],
            "rig_points": {i: int(n) for i, (_, n) in rig_points.items()},
            "pose_matches": matched,
            "given": {"K": k_mask, "pose": p_mask, "depth": given_depth},
        })

    def _infer(self, images, K_in, T_in, D_in, size):
        """One network pass at the model's resolution, brought back to the input resolution:
        depth, confidence, K and cam_to_world (given ones kept), tokens, scale; lengths in the
        unit T_in and D_in are in."""
        h0, w0 = size
        v = len(images)
        w, h = self.model_size(w0 / h0)
        sx, sy = w / w0, h / h0
        import cv2

        ims = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != (w0, h0) else im for im in images])
        Km = np.stack([scale_intrinsics(k, sx, sy) if k is not None else np.eye(3) for k in K_in])
        Tm = np.stack([t if t is not None else np.eye(4) for t in T_in])
        Dm = np.zeros((v, h, w), np.float32)
        Pm = np.zeros((v, h, w), np.float32)
        Qm = np.zeros((v, h, w), np.float32)
        full = []
        for i, d in enumerate(D_in):
            if d is not None:
                Dm[i] = depth_to_model(d, w, h)
                # the network sees the prior completed at its own resolution, as in training;
                # the output is built on the prior completed at the input resolution, from
                # every measurement
                pm, qm = depth_prior(Dm[i])
                if pm is not None:
                    Pm[i], Qm[i] = pm, qm
                    full.append(i)
        # the full-resolution priors are not needed before the network's output: filled on a
        # helper thread while it runs (OpenCV and numpy release the GIL) when the network leaves
        # a core free. With one model thread, as magp_node runs it, a 2-view 640x480 RGB-D call
        # takes 50 ms instead of 57; with a thread on every core the helper only stalls the
        # network's OpenMP team (46 -> 53 ms), so then they are filled after it
        fill_full = lambda: {i: depth_prior(D_in[i])[0] for i in full}  # noqa: E731
        pending = None
        if full and torch.get_num_threads() < (os.cpu_count() or 1):
            pending = self._prior_pool().submit(fill_full)
        k_mask = np.array([k is not None for k in K_in])
        p_mask = np.array([t is not None for t in T_in])

        dev = self.device
        tens = lambda a, dt=torch.float32: torch.from_numpy(np.ascontiguousarray(a)).to(dev, dt)[None]  # noqa: E731
        # poses go in relative to the first posed view, in float64, so a world frame far from
        # the origin costs no float32 precision
        ref = int(np.argmax(p_mask)) if p_mask.any() else 0
        T_ref = Tm[ref] if p_mask.any() else np.eye(4)
        Tm_rel = np.linalg.inv(T_ref) @ Tm
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16 and dev.type == "cpu"):
            out = self.model(tens(ims).permute(0, 1, 4, 2, 3) / 255.0, tens(Km), tens(k_mask, torch.bool),
                             tens(Tm_rel), tens(p_mask, torch.bool), tens(Dm), tens(Pm), tens(Qm))

        # ---- back to the input resolution
        logd = out["log_depth"].float()[0]                                     # (V,h,w) units of s
        s = float(out["scale"][0])
        # where depth was given, the network's correction to the prior is upsampled and applied
        # to the full-resolution prior, so the output keeps the detail of every measurement
        # (views whose given depth is valid everywhere are that depth: nothing to compute)
        priors = pending.result() if pending is not None else fill_full()
        priors = [priors.get(i) for i in range(v)]
        holes = [None if d is None else ~np.isfinite(d) for d in D_in]
        n_holes = [None if m is None else int(np.count_nonzero(m)) for m in holes]
        dense = [n == 0 for n in n_holes]
        # views with a few holes (a depth camera's) get the correction at their holes only:
        # the rest of the view is the given depth
        few = [priors[i] is not None and 0 < n_holes[i] <= HOLES_AT_PIXELS * h0 * w0 for i in range(v)]
        rest = [i for i in range(v) if not (dense[i] or few[i])]
        depth_out = np.empty((v, h0, w0), np.float32)
        for i in range(v):
            if dense[i] or few[i]:
                depth_out[i] = D_in[i]
            if few[i]:
                idx = np.flatnonzero(holes[i])          # (2x faster than a 2-D nonzero)
                ys, xs = np.divmod(idx, w0)
                corr = (logd[i] - torch.log(torch.from_numpy(Pm[i]).clamp(min=1e-6) / s)).cpu().numpy()
                p = np.maximum(priors[i].reshape(-1)[idx], np.float32(1e-6 * s))
                depth_out[i].reshape(-1)[idx] = p * np.exp(upsample_at(corr, ys, xs, h0, w0))
        if rest:
            lg = logd[rest]
            for k, i in enumerate(rest):
                if priors[i] is not None:
                    lg[k] = lg[k] - torch.log(torch.from_numpy(Pm[i]).clamp(min=1e-6) / s)
            lg = F.interpolate(lg[:, None], size=(h0, w0), mode="bilinear", align_corners=False)[:, 0]
            for k, i in enumerate(rest):
                if priors[i] is not None:
                    lg[k] = lg[k] + torch.log(torch.from_numpy(priors[i]).clamp(min=1e-6) / s)
            depth_out[rest] = (torch.exp(lg) * s).cpu().numpy()
        conf = F.interpolate(out["conf"].float()[0][:, None], size=(h0, w0), mode="bilinear", align_corners=False)[:, 0]
        conf = conf.cpu().numpy().astype(np.float32)
        for i in rest:
            if D_in[i] is not None:
                np.copyto(depth_out[i], D_in[i], where=~holes[i])

        K_pred = out["K"].float()[0].cpu().numpy().astype(np.float64)
        K_out = np.stack([K_in[i] if K_in[i] is not None else scale_intrinsics(K_pred[i], 1 / sx, 1 / sy) for i in range(v)])
        T_pred = out["cam_to_ref"].float()[0].cpu().numpy().astype(np.float64)
        T_pred[ref] = np.eye(4)     # the reference view defines the frame
        T_out = np.stack([T_in[i] if T_in[i] is not None else T_ref @ T_pred[i] for i in range(v)])
        return {"depth": depth_out, "conf": conf, "K": K_out, "cam_to_world": T_out, "ref": ref,
                "tokens": out["tokens"].float()[0].cpu().numpy(), "scale": s, "scale_mode": int(out["scale_mode"][0])}

    def _monocular_shape(self, images, depth, views):
        """{view: depth (H,W)} for `views`: the shape prior's (`magp_ros.engine.mono`) at the median
        of the network's depth `depth` (V,H,W), its guess of the unit; {} without a shape prior."""
        if self.mono is None or not views:
            return {}
        from magp_ros.engine.mono import relative_depth

        rel = relative_depth(self.mono, [images[i] for i in views])
        return {i: rel[k] * np.float32(np.median(depth[i])) for k, i in enumerate(views)}

    @staticmethod
    def _poses_from_matches(images, K_in, T_in, D, K_out, T_out, ref):
        """Views without extrinsics get their pose from matched features (`magp_ros.engine.rig.relpose`)
        against each posed view, where enough matches support it: of the supported estimates,
        a metric one (the posed view or this one has depth) before one known only in
        direction, then the one with the most matches. The camera head's prediction stays
        otherwise. A translation known only in direction takes its length from the depth
        either view has (`relpose.translation_length`), else keeps the network's. Views without K
        take the focal length the estimate found. Updates K_out and T_out in place; returns
        {view: supporting matches}."""
        import cv2

        from magp_ros.engine.rig import relpose

        done = {}
        feats = {}
        anchors = [ref] + [j for j in range(len(images)) if j != ref and T_in[j] is not None]
        for i in range(len(images)):
            if i == ref or T_in[i] is not None:
                continue
            best = None
            for j in anchors:
                for k in (j, i):
                    if k not in feats:
                        feats[k] = relpose.features(images[k])
                try:
                    r = relpose.relative_pose(images[j], images[i], D[j], D[i], K_in[j], K_in[i],
                                              feats=(feats[j], feats[i]))
                except (cv2.error, np.linalg.LinAlgError, ValueError):
                    r = None     # an estimator failed on degenerate matches
                if r is not None and r["reliable"]:
                    # a translation known in direction only: its length from depth either view has
                    k = None if r["metric"] else relpose.translation_length(r, D[j], D[i])
                    key = (r["metric"] or k is not None, r["n_inl"])
                    if best is None or key > best[0]:
                        best = (key, j, r, k)
            if best is None:
                continue
            _, j, r, k = best
            t = r["t"]
            if not r["metric"]:
                # exactly metric where depth gave the length, else the network's
                t = t * (k if k is not None else np.linalg.norm((np.linalg.inv(T_out[j]) @ T_out[i])[:3, 3]))
            T_rel = np.eye(4)
            T_rel[:3, :3], T_rel[:3, 3] = r["R"], t
            T_out[i] = T_out[j] @ T_rel
            if K_in[i] is None:
                K_out[i] = r["K1"]
            if j == ref and K_in[ref] is None and not done:
                K_out[ref] = r["K0"]
            done[i] = r["n_inl"]
        return done

    def _geometry_tokens(self, feats, depth, K, T):
        """Geometry tokens (V, T, C+4): the network's final tokens followed by each token's
        metric anchor in the world frame: (x, y, z, depth) in metres of its patch centre (camera
        token: camera centre, depth 0). The network works in a normalised unit; the anchor is
        what makes the tokens metric for a policy."""
        v, t, c = feats.shape
        p = self.cfg.patch
        h0, w0 = depth.shape[1:]
        w, h = self.model_size(w0 / h0)
        hp, wp = h // p, w // p
        # patch centres at the input resolution
        uc = ((np.arange(wp) + 0.5) * p) * (w0 / w) - 0.5
        vc = ((np.arange(hp) + 0.5) * p) * (h0 / h) - 0.5
        ui = np.clip(np.round(uc).astype(int), 0, w0 - 1)
        vi = np.clip(np.round(vc).astype(int), 0, h0 - 1)
        out = np.zeros((v, t, c + 4), np.float32)
        out[..., :c] = feats
        for i in range(v):
            d = depth[i][np.ix_(vi, ui)]                                        # (hp,wp)
            x = (ui[None, :] - K[i, 0, 2]) / K[i, 0, 0] * d
            y = (vi[:, None] - K[i, 1, 2]) / K[i, 1, 1] * d
            pc = np.stack([x, y, d], -1).reshape(-1, 3)
            pw = pc @ T[i][:3, :3].T + T[i][:3, 3]
            out[i, 0, c:c + 3] = T[i][:3, 3]
            out[i, 1:, c:c + 3] = pw
            out[i, 1:, c + 3] = d.reshape(-1)
        return out
