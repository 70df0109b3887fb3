"""Depth the rig gives the posed views without depth: carried from depth cameras, triangulated,
grown across wide baselines, matched along stereo pairs."""
from __future__ import annotations

import numpy as np

from magp_ros.engine.tuning import TUNING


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
    (`stereo_pairs`): a pair's own views get it instead of triangulated features, the others
    carried in like a depth camera's. The sample count is the number of pixels with depth."""
    from magp_ros.engine.rig import propagate
    from magp_ros.engine.rig import triangulate as tri

    posed = [i for i in range(len(images)) if K[i] is not None and T[i] is not None]
    need = [i for i in posed if D[i] is None]
    if len(posed) < 2 or not need:
        return {}
    cache = {} if cache is None else cache
    # the views of a stereo pair get dense depth from matching along rows: no features of
    # theirs are triangulated
    dense = stereo_pairs(images, K, T, need, cache)
    rest = [i for i in need if i not in dense]
    evidence = tri.metric_evidence(images, K, T, D, rest, cache)
    for i, (uv, z) in evidence.items():
        keep = tri.neighbour_consistent(uv, z)
        evidence[i] = (uv[keep], z[keep])
    for i in dense:
        evidence[i] = (np.zeros((0, 2)), np.zeros(0))
    pairs = growth_pairs(T, D, rest, posed)
    evidence = propagate.densify(images, K, T, evidence, pairs, cache.setdefault('greys', {}))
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
        if n < TUNING.tri_min_points:
            continue
        out[i] = (d, n)
    return out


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


def stereo_pairs(images, K, T, views, cache):
    """{view: depth (H,W), NaN where unmatched} for the views in `views` (posed, without
    depth) that form a stereo pair with another of them: each view's own depth by semi-global
    matching (`magp_ros.engine.rig.stereo.pair_depth`), completed by its partner's carried over
    (`transfer_depth`). The pair's depth range (searched from a little nearer than the nearest
    sample to twice the farthest) and scale come from the left view's features triangulated
    against the right's on the images downscaled to TUNING.stereo_range_side: the range needs
    only their quantiles. A pair whose left view's matching disagrees with those features
    (`agrees_with_features`) is left out: its views are triangulated like any other posed views."""
    from magp_ros.engine.rig import stereo
    from magp_ros.engine.rig import triangulate as tri

    t = TUNING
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
                    greys[k] = tri.grey_image(images[k], max_side=t.stereo_max_side, denoise=False)
            uv, z = _range_samples(images, K, T, a, b)
            z_min = z_max = None
            if len(z) >= t.tri_min_points:
                z_min = float(np.quantile(z, t.stereo_sample_quantiles[0])) / t.stereo_near_margin
                z_max = float(np.quantile(z, t.stereo_sample_quantiles[1])) * t.stereo_max_depth_samples
            (ga, fa), (gb, _) = greys[a], greys[b]
            shapes = images[a].shape[:2], images[b].shape[:2]
            got = stereo.pair_depth(ga, gb, fa, K[a], K[b], T[a], T[b], shapes, z_min, z_max)
            if got is None or not np.isfinite(got[0]).any():
                continue
            da, db = got
            ratio = feature_ratios(da, uv, z)
            if not agrees_with_features(ratio):
                continue                # the views take the feature path of the other views
            # sub-pixel disparities are biased by a scene-dependent 0.3-0.8 %; the triangulated
            # features (sub-pixel keypoints, photometrically checked) are not, and set the scale
            if len(ratio) >= t.stereo_scale_samples:
                k = np.float32(np.median(ratio))
                da *= k
                db *= k
            ta = tri.transfer_depth(db, K[b], T[b], K[a], T[a], shapes[0])
            np.copyto(db, tri.transfer_depth(da, K[a], T[a], K[b], T[b], shapes[1]), where=np.isnan(db))
            np.copyto(da, ta, where=np.isnan(da))
            out[a] = da
            if b not in out:
                out[b] = db
    return out


def feature_ratios(depth, uv, z):
    """Feature depth over matched depth (N,) at the features (pixels uv (M,2), depth z (M,))
    that fall on matched pixels of `depth` (H,W), NaN where unmatched."""
    r, c = _pixels(uv, depth.shape)
    at = np.isfinite(depth[r, c])
    return z[at] / depth[r[at], c[at]]


def agrees_with_features(ratio):
    """Whether a stereo view's matching agrees with its verified features, given their
    `feature_ratios`: at least TUNING.tri_min_points of them on matched pixels, more than half
    of those within a depth ratio of TUNING.tri_neighbour_tol. Rows matched at a wrong
    disparity mostly agree with the partner view's matching too (the same ambiguity misleads
    both passes), so only the features, which passed the ratio test and the photometric
    check, can tell."""
    if len(ratio) < TUNING.tri_min_points:
        return False
    return bool(np.median(np.abs(np.log(ratio))) < np.log(TUNING.tri_neighbour_tol))


def _range_samples(images, K, T, a, b):
    """Features of view a triangulated against view b's (`triangulate.pair_samples`), found on
    the images downscaled to TUNING.stereo_range_side, neighbour-consistent ones only."""
    from magp_ros.engine.rig import triangulate as tri

    side = TUNING.stereo_range_side
    found = []
    for k in (a, b):
        g, f = tri.grey_image(images[k], max_side=side)
        found.append((tri.features(images[k], max_side=side, grey=(g, f)), (g.astype(np.float32), f)))
    (fa, ga), (fb, gb) = found
    uv, z = tri.pair_samples(fa, fb, ga, gb, K[a], K[b], T[a], T[b], images[a].shape[:2], max_side=side)
    keep = tri.neighbour_consistent(uv, z)
    return uv[keep], z[keep]
