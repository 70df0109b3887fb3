"""The depth prior the network corrects: exact where the geometry allows it, never invented
where nothing was measured."""
import numpy as np

from magp_ros.engine.rig.fill import depth_prior
from magp_ros.engine.tuning import TUNING


def _plane_depth(h=60, w=80, fx=70.0):
    # a slanted plane n.X = 1 seen by a pinhole camera: 1/z is linear in (u, v)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = (u - w / 2) / fx, (v - h / 2) / fx
    n = np.array([0.2, -0.3, 0.6])
    return (1.0 / (n[0] * x + n[1] * y + n[2])).astype(np.float32)


def test_sparse_samples_of_a_plane_are_filled_exactly_inside_their_hull():
    gt = _plane_depth()
    rng = np.random.default_rng(0)
    d = np.where(rng.random(gt.shape) < 0.03, gt, np.nan)
    d[[0, 0, -1, -1], [0, -1, 0, -1]] = gt[[0, 0, -1, -1], [0, -1, 0, -1]]   # hull = the image
    prior, dist = depth_prior(d)
    np.testing.assert_allclose(prior, gt, rtol=1e-4)
    assert dist[np.isfinite(d)].max() == 0 and dist.max() > 1


def test_sparse_fill_beats_nearest_neighbour_on_a_plane():
    from magp_ros.training.eval import nn_fill

    gt = _plane_depth()
    d = np.where(np.random.default_rng(1).random(gt.shape) < 0.02, gt, np.nan)
    prior, _ = depth_prior(d)
    err = np.abs(prior - gt).mean()
    assert err < 0.25 * np.abs(nn_fill(d) - gt).mean()


def test_dense_input_with_holes_takes_the_nearest_measurement():
    gt = _plane_depth()
    d = gt.copy()
    d[20:30, 30:40] = np.nan                       # > TUNING.fill_sparse_fraction measured: NN fill
    assert np.isfinite(d).mean() > TUNING.fill_sparse_fraction
    prior, dist = depth_prior(d)
    assert np.array_equal(prior[np.isfinite(d)], gt[np.isfinite(d)])
    assert prior[25, 30] == gt[25, 29] and dist[25, 30] == 1


def test_measured_values_pass_through_and_nothing_measured_gives_none():
    gt = _plane_depth()
    d = np.where(np.random.default_rng(2).random(gt.shape) < 0.05, gt, 0.0)
    prior, _ = depth_prior(d)
    assert np.array_equal(prior[d > 0], gt[d > 0])
    assert depth_prior(np.full((4, 5), np.nan)) == (None, None)
    one_line = np.full((10, 10), np.nan, np.float32)
    one_line[5] = 2.0                              # collinear samples: no triangles, NN fill
    assert np.all(depth_prior(one_line)[0] == 2.0)


def test_a_hole_on_the_far_side_of_an_edge_takes_the_background():
    # a box at 1 m in front of a wall at 3 m; the sensor loses 2 px on the wall beside it
    d = np.full((40, 60), 3.0, np.float32)
    d[10:30, 10:30] = 1.0
    gt = d.copy()
    d[10:30, 30:32] = np.nan
    prior, _ = depth_prior(d)
    assert np.all(prior[10:30, 30:32] == 3.0)
    # nearest neighbour would have put half of that band on the box
    from magp_ros.training.eval import nn_fill
    assert np.any(nn_fill(d)[10:30, 30:32] == 1.0)
    assert np.array_equal(prior[np.isfinite(d)], gt[np.isfinite(d)])


# --------------------------------------------------------------------------- fast == reference
# rim_fill and linear_inverse_fill visit only the pixels that can change (hole runs, triangle
# spans); these are the straightforward full-image implementations they replaced, kept as the
# reference. The fast ones must give the same result, bit for bit.

from hypothesis import HealthCheck, given, settings, strategies as st

from magp_ros.engine.rig.fill import linear_inverse_fill, nn_fill, rim_fill


def _nearest_along_reference(valid, axis, reverse):
    v = valid if axis == 1 else valid.T
    if reverse:
        v = v[:, ::-1]
    idx = np.maximum.accumulate(np.where(v, np.arange(v.shape[1])[None], -1), axis=1)
    if reverse:
        idx = np.where(idx >= 0, v.shape[1] - 1 - idx, -1)[:, ::-1]
    return idx if axis == 1 else idx.T


def rim_fill_reference(depth, valid, filled_nn, rim_px=3):
    h, w = depth.shape
    rows, cols = np.indices((h, w))
    vals, dists = [], []
    for axis in (1, 0):
        for reverse in (False, True):
            idx = _nearest_along_reference(valid, axis, reverse)
            ok = idx >= 0
            src = np.clip(idx, 0, (w if axis == 1 else h) - 1)
            val = depth[rows, src] if axis == 1 else depth[src, cols]
            vals.append(np.where(ok, val, -np.inf))
            dists.append(np.where(ok, np.abs((cols if axis == 1 else rows) - idx), np.iinfo(np.int32).max))
    vals, dists = np.stack(vals), np.stack(dists)
    dmin = dists.min(0)
    near = dists <= 2 * dmin[None] + 2
    far = np.where(near, vals, -np.inf).max(0)
    rim = ~valid & (dmin <= rim_px) & np.isfinite(far)
    return np.where(rim, far, filled_nn).astype(np.float32)


def linear_inverse_fill_reference(depth, valid, filled_nn):
    from scipy.spatial import Delaunay

    v, u = np.nonzero(valid)
    if len(u) < 3:
        return filled_nn
    pts = np.stack([u, v], 1).astype(np.float64)
    try:
        tri = Delaunay(pts)
    except Exception:
        return filled_nn
    corners = pts[tri.simplices]
    lo = np.floor(corners.min(1)).astype(np.int64)
    hi = np.ceil(corners.max(1)).astype(np.int64)
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    n = bw * bh
    if n.sum() > 16 * depth.size:
        n = np.where(n > depth.size // 4, 0, n)
    tid = np.repeat(np.arange(len(n)), n)
    local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    qu = lo[tid, 0] + local % bw[tid]
    qv = lo[tid, 1] + local // bw[tid]
    keep = (qu < depth.shape[1]) & (qv < depth.shape[0])
    keep[keep] = ~valid[qv[keep], qu[keep]]
    tid, qu, qv = tid[keep], qu[keep], qv[keep]
    a, e0, e1 = corners[tid, 0], corners[tid, 1] - corners[tid, 0], corners[tid, 2] - corners[tid, 0]
    r = np.stack([qu, qv], 1) - a
    den = e0[:, 0] * e1[:, 1] - e1[:, 0] * e0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (r[:, 0] * e1[:, 1] - e1[:, 0] * r[:, 1]) / den
        l2 = (e0[:, 0] * r[:, 1] - r[:, 0] * e0[:, 1]) / den
    bc = np.stack([1 - l1 - l2, l1, l2], 1)
    inside = (bc >= -1e-9).all(1) & (den != 0)
    s, qu, qv, bc = tid[inside], qu[inside], qv[inside], bc[inside]
    inv = 1.0 / depth[v, u].astype(np.float64)
    val = (inv[tri.simplices[s]] * bc).sum(1)
    out = filled_nn.copy()
    ok = val > 0
    out[qv[ok], qu[ok]] = (1.0 / val[ok]).astype(np.float32)
    return out


def _holey(rng, h, w, hole_fraction, blobs=False, dead_rows=0, dead_cols=0, levels=False):
    """A random depth map (NaN = hole): i.i.d. holes or hole blobs, whole dead rows/columns,
    and optionally a few discrete depth levels (ties between neighbours)."""
    depth = rng.choice([0.5, 1.0, 3.0], (h, w)) if levels else rng.uniform(0.2, 8.0, (h, w))
    holes = rng.random((h, w)) < hole_fraction
    if blobs:
        import cv2
        holes = cv2.dilate(holes.astype(np.uint8), np.ones((1 + rng.integers(5), 1 + rng.integers(5)), np.uint8)) > 0
    holes[rng.integers(0, h, dead_rows)] = True
    holes[:, rng.integers(0, w, dead_cols)] = True
    return np.where(holes, np.nan, depth).astype(np.float32)


def _check_rim(d, rim_px=3):
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        return
    dz = np.where(valid, d, 0).astype(np.float32)
    filled, _ = nn_fill(dz, valid)
    ref = rim_fill_reference(dz, valid, filled, rim_px)
    for depth in (dz, d):                 # the hole values must not matter
        got = rim_fill(depth, valid, filled, rim_px)
        assert got.dtype == np.float32 and got.shape == ref.shape
        np.testing.assert_array_equal(got, ref)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 48), w=st.integers(1, 48),
       hole_fraction=st.sampled_from([0.0, 0.02, 0.1, 0.3, 0.6, 0.9, 0.99, 1.0]),
       blobs=st.booleans(), dead_rows=st.integers(0, 3), dead_cols=st.integers(0, 3),
       levels=st.booleans(), rim_px=st.sampled_from([3, 3, 1, 2, 5, 0]))
def test_rim_fill_equals_the_full_image_reference(seed, h, w, hole_fraction, blobs, dead_rows, dead_cols, levels, rim_px):
    rng = np.random.default_rng(seed)
    _check_rim(_holey(rng, h, w, hole_fraction, blobs, dead_rows, dead_cols, levels), rim_px)


def test_rim_fill_edge_cases_equal_the_reference():
    rng = np.random.default_rng(3)
    base = rng.uniform(0.3, 5.0, (17, 23)).astype(np.float32)
    cases = []
    one = np.full_like(base, np.nan)
    one[8, 11] = 2.0                                          # a single valid pixel
    cases.append(one)
    corner = np.full_like(base, np.nan)
    corner[0, 0] = 1.5                                        # ... in a corner
    cases.append(corner)
    rows = base.copy()
    rows[::2] = np.nan                                        # all-invalid rows
    cases.append(rows)
    cols = base.copy()
    cols[:, 1::3] = np.nan                                    # all-invalid columns
    cases.append(cols)
    border = base.copy()
    border[:4] = border[-2:] = np.nan                         # holes touching the border
    border[:, :3] = border[:, -5:] = np.nan
    cases.append(border)
    frame = np.full_like(base, np.nan)
    frame[[0, -1]] = 1.0                                      # only the frame measured
    frame[:, [0, -1]] = 4.0
    cases.append(frame)
    cases.append(np.where(rng.random(base.shape) < 0.5, np.nan, base))
    cases.append(np.where(np.indices(base.shape).sum(0) % 2 == 0, np.nan, base))  # checkerboard
    cases.append(np.full((1, 9), np.nan, np.float32))         # 1-pixel-high / -wide images
    cases[-1][0, 4] = 1.0
    cases.append(cases[-1].T.copy())
    cases.append(np.array([[np.nan, 1.0]], np.float32))
    for d in cases:
        for rim_px in (3, 1, 8):
            _check_rim(d, rim_px)


def test_rim_fill_on_realistic_sensor_depth_equals_the_reference():
    from magp_ros.training.synth import sample_views, simulate_depth_sensor

    s = sample_views(7, 1, 160, 120, "tabletop")
    d = simulate_depth_sensor(s["depth"][0], s["rgb"][0], np.random.default_rng(0), "realistic",
                              normal=s["normal"][0], K=s["K"][0])
    _check_rim(d)
    rng = np.random.default_rng(1)
    _check_rim(np.where(_holey(rng, 120, 160, 0.01, blobs=True) > 0, d, np.nan))


def _check_linear(d):
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        return
    filled, _ = nn_fill(np.where(valid, d, 0), valid)
    ref = linear_inverse_fill_reference(d, valid, filled)
    got = linear_inverse_fill(d, valid, filled)
    assert got.dtype == ref.dtype
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=0)
    assert np.array_equal(got == filled, ref == filled)     # the same pixels filled


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(2, 60), w=st.integers(2, 60),
       density=st.sampled_from([0.005, 0.02, 0.05, 0.09]), corners=st.booleans(),
       scanlines=st.booleans())
def test_linear_inverse_fill_equals_the_bounding_box_reference(seed, h, w, density, corners, scanlines):
    rng = np.random.default_rng(seed)
    keep = rng.random((h, w)) < density
    if scanlines:                                   # LiDAR-like: rows of subsampled columns
        keep[:] = False
        keep[rng.integers(0, h, 1 + rng.integers(3)), ::1 + rng.integers(4)] = True
    if corners:
        keep[[0, 0, -1, -1], [0, -1, 0, -1]] = True
    _check_linear(np.where(keep, rng.uniform(0.2, 8.0, (h, w)), np.nan).astype(np.float32))


def test_linear_inverse_fill_on_sparse_and_scanline_sensor_depth_equals_the_reference():
    from magp_ros.training.synth import sample_views, simulate_depth_sensor

    s = sample_views(9, 1, 160, 120, "tabletop")
    rng = np.random.default_rng(2)
    for mode in ("sparse", "scanlines"):
        _check_linear(simulate_depth_sensor(s["depth"][0], s["rgb"][0], rng, mode))
    _check_linear(_plane_depth() * np.where(np.random.default_rng(4).random((60, 80)) < 0.03, 1, np.nan))
