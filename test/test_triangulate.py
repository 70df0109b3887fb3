"""magp_ros.engine.rig.triangulate: metric depth for views that have a camera but no depth, from the rig.
Checked against the synthetic ground truth: the geometry is exact, matches land on the right
surface, and the Reconstructor's camera-only depth gets its scale from the baseline."""

import cv2
import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.engine.rig import triangulate as tri
from magp_ros.engine import composition, confidence, reconstructor
from magp_ros.engine.composition import monocular_away_from_samples
from magp_ros.engine.reconstructor import Reconstructor
from magp_ros.engine.rig.depth import rig_depth
from magp_ros.engine.tuning import TUNING


def _scene(i):
    return ev.heldout_scene(i)          # 2 views, 320x240, seed outside training's range


def _project(X, K, T):
    Xc = X @ np.linalg.inv(T)[:3, :3].T + np.linalg.inv(T)[:3, 3]
    uv = Xc @ K.T
    return uv[:, :2] / uv[:, 2:], Xc[:, 2]


def test_triangulate_recovers_exact_depths():
    rng = np.random.default_rng(0)
    K0 = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    K1 = np.array([[250.0, 0, 150], [0, 260, 125], [0, 0, 1]])
    s = ev.heldout_scene(3)                             # a real head+wrist pose pair
    T0, T1 = s["cam_to_world"]
    X = T0[:3, 3] + (T0[:3, :3] @ np.c_[rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(0.5, 2, 50)].T).T
    p0, z0 = _project(X, K0, T0)
    p1, z1 = _project(X, K1, T1)
    e0, e1, ang = tri.triangulate(p0, p1, K0, K1, T0, T1)
    np.testing.assert_allclose(e0, z0, rtol=1e-6)
    np.testing.assert_allclose(e1, z1, rtol=1e-6)
    assert (ang > 0).all()
    # the epipolar constraint the matcher searches along
    F = tri.fundamental(K0, K1, T0, T1)
    lines = np.c_[p0, np.ones(50)] @ F.T                 # epipolar lines in view 1
    dist = np.abs((lines * np.c_[p1, np.ones(50)]).sum(1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert dist.max() < 1e-6                             # pixels


@pytest.mark.parametrize("i", [1, 9, 16])       # stereo, head+wrist, ring (110 deg apart)
def test_epipolar_matches_land_on_the_surface(i):
    s = _scene(i)
    K, T, gt = s["K"], s["cam_to_world"], s["depth"]
    f0, f1 = tri.features(s["rgb"][0]), tri.features(s["rgb"][1])
    i0, i1 = tri.epipolar_matches(f0, f1, tri.fundamental(K[0], K[1], T[0], T[1]), TUNING.tri_band_px)
    assert len(i0) >= 50, (s["rig"], len(i0))
    assert len(set(i0.tolist())) == len(i0) and len(set(i1.tolist())) == len(i1)   # one-to-one
    z0, _, _ = tri.triangulate(f0[0][i0], f1[0][i1], K[0], K[1], T[0], T[1])
    uv = np.round(f0[0][i0]).astype(int)
    r = z0 / gt[0][uv[:, 1].clip(0, 239), uv[:, 0].clip(0, 319)]
    assert np.mean(np.abs(r - 1) < 0.05) > 0.6, (s["rig"], np.mean(np.abs(r - 1) < 0.05))
    assert abs(np.median(r) - 1) < 0.02


def _matches_by_definition(f0, f1, F, band):
    """epipolar_matches' contract, pair by pair: in-band candidates (both epipolar distances
    < band), ratio test against the row's runner-up, and the row must be its column's best."""
    (p0, d0), (p1, d1) = f0, f1
    h0, h1 = np.c_[p0, np.ones(len(p0))], np.c_[p1, np.ones(len(p1))]
    l1, l0 = h0 @ F.T, h1 @ F
    e1 = np.abs(l1 @ h1.T) / np.linalg.norm(l1[:, :2], axis=1)[:, None]
    e0 = np.abs(h0 @ l0.T) / np.linalg.norm(l0[:, :2], axis=1)[None]
    dist = np.sqrt(np.maximum(2 - 2 * d0.astype(np.float64) @ d1.T.astype(np.float64), 0))
    dist[(e1 >= band) | (e0 >= band)] = np.inf
    out = set()
    for i in range(len(p0)):
        order = np.argsort(dist[i])
        j = order[0]
        if not np.isfinite(dist[i, j]) or not dist[i, j] < TUNING.tri_ratio * dist[i, order[1]]:
            continue
        if np.argmin(dist[:, j]) == i:
            out.add((i, int(j)))
    return out


@pytest.mark.parametrize("chunk", [1024, 7])    # one chunk / column bests carried across chunks
def test_epipolar_matches_follow_their_definition(chunk):
    s = _scene(9)
    K, T = s["K"], s["cam_to_world"]
    f0, f1 = tri.features(s["rgb"][0]), tri.features(s["rgb"][1])
    f0, f1 = (f0[0][:300], f0[1][:300]), (f1[0][:250], f1[1][:250])
    F = tri.fundamental(K[0], K[1], T[0], T[1])
    i0, i1 = tri.epipolar_matches(f0, f1, F, 4.0, chunk=chunk)
    want = _matches_by_definition(f0, f1, F, 4.0)
    assert len(want) >= 20
    assert set(zip(i0.tolist(), i1.tolist())) == want


@pytest.mark.parametrize("i", [9, 16])          # head+wrist, ring: wide baselines
def test_photo_consistency_tells_right_depth_from_wrong(i):
    """A match at its true depth correlates with the other view through some plane; the same
    pixels at a wrong depth (what a wrong match along the epipolar line triangulates to) don't."""
    s = _scene(i)
    K, T, gt = s["K"], s["cam_to_world"], s["depth"]
    uv, _ = tri.features(s["rgb"][0])
    z = gt[0][np.round(uv[:, 1]).astype(int).clip(0, 239), np.round(uv[:, 0]).astype(int).clip(0, 319)].astype(np.float64)
    seen = tri.transfer_depth(gt[1], K[1], T[1], K[0], T[0], gt.shape[1:])     # only co-visible pixels
    from scipy.spatial import cKDTree
    v, u = np.nonzero(np.isfinite(seen))
    d, _ = cKDTree(np.c_[u, v]).query(uv)
    uv, z = uv[d < 2][:400], z[d < 2][:400]
    g0, g1 = (tri.grey_image(im)[0].astype(np.float32) for im in s["rgb"][:2])
    right = tri.photo_consistent(g0, g1, uv, z, K[0], K[1], T[0], T[1]) >= TUNING.tri_min_zncc
    wrong = tri.photo_consistent(g0, g1, uv, z * 1.25, K[0], K[1], T[0], T[1]) >= TUNING.tri_min_zncc
    assert right.mean() > 0.5, right.mean()
    assert wrong.mean() < 0.5 * right.mean(), (wrong.mean(), right.mean())


@pytest.mark.parametrize("i", [9, 16])          # head+wrist, ring (110 deg apart)
def test_transfer_depth_agrees_with_the_other_views_depth(i):
    s = _scene(i)
    K, T, gt = s["K"], s["cam_to_world"], s["depth"]
    m = tri.transfer_depth(gt[1], K[1], T[1], K[0], T[0], gt.shape[1:])
    ok = np.isfinite(m)
    assert m.shape == gt.shape[1:] and ok.mean() > 0.05
    err = np.abs(m[ok] / gt[0][ok] - 1)
    # nearest first: what view 1 sees behind view 0's foreground does not land on it; the
    # pixel grid (rounding, silhouettes, closed splat gaps) leaves a few per cent off
    assert np.median(err) < 0.005 and np.mean(err < 0.02) > 0.9, (np.median(err), np.mean(err < 0.02))
    # without the z-buffer's nearest-wins order the far surfaces would show through
    naive = np.full_like(m, np.nan)
    v, u = np.nonzero(np.isfinite(gt[1]) & (gt[1] > 0))
    X = (np.c_[u, v, np.ones(len(u))] @ np.linalg.inv(K[1]).T) * gt[1][v, u][:, None]
    Xi = X @ (np.linalg.inv(T[0]) @ T[1])[:3, :3].T + (np.linalg.inv(T[0]) @ T[1])[:3, 3]
    q = Xi @ K[0].T
    qu, qv = np.round(q[:, 0] / q[:, 2]).astype(int), np.round(q[:, 1] / q[:, 2]).astype(int)
    inb = (Xi[:, 2] > 0) & (qu >= 0) & (qu < m.shape[1]) & (qv >= 0) & (qv < m.shape[0])
    naive[qv[inb], qu[inb]] = Xi[inb, 2]                    # raster order, last write wins
    nok = np.isfinite(naive)
    assert np.mean(np.abs(naive[nok] / gt[0][nok] - 1) < 0.02) < np.mean(err < 0.02)


def test_transfer_depth_covers_a_surface_the_view_sees_closer():
    # a wall 2 m in front of view j; view i 1.5 m closer to it sees every wall pixel 4x as
    # wide: carried pixel by pixel it would be dots a quarter of the width apart
    K = np.array([[300.0, 0, 159.5], [0, 300, 119.5], [0, 0, 1]])
    Tj, Ti = np.eye(4), np.eye(4)
    Ti[:3, 3] = [0.05, -0.02, 1.5]
    m = tri.transfer_depth(np.full((240, 320), 2.0, np.float32), K, Tj, K, Ti, (240, 320))
    assert np.isfinite(m).all()
    np.testing.assert_allclose(m, 0.5, rtol=1e-5)


def test_transfer_depth_into_a_close_up_wrist_view():
    # a stereo head's two views carried into the wrist camera of the same rig (held-out scene
    # 1 with 3 views): the wrist is 0.26 m from what it sees, the head 1.6 m
    from magp_ros.training.synth import sample_views

    s = sample_views(ev.HELDOUT_SEED_BASE + 1, 3, 320, 240, ev.KINDS[1])
    assert s["rig"] == "stereo+wrist"
    K, T, gt = list(s["K"]), list(s["cam_to_world"]), s["depth"]
    m = tri.carried_depth(K, T, [gt[0], gt[1], None], 2, (240, 320))
    ok = np.isfinite(m)
    err = np.abs(m[ok] / gt[2][ok] - 1)
    # (single-pixel splats: 24 % covered, 64 % of it off by > 25 %: the background between them)
    assert ok.mean() > 0.8, ok.mean()
    assert np.mean(err > 0.25) < 0.2 and np.median(err) < 0.01, (np.mean(err > 0.25), np.median(err))


def test_neighbour_consistency_drops_a_wrong_sample():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 100, (200, 2))
    z = 2.0 + 0.01 * uv[:, 0]                  # a slanted plane
    z[17] = 5.0                                # a mismatch far off the surface
    keep = tri.neighbour_consistent(uv, z)
    assert not keep[17] and keep.sum() >= 195


def test_textureless_views_give_no_rig_depth():
    s = _scene(9)
    flat = [np.full_like(s["rgb"][0], 128), np.full_like(s["rgb"][1], 128)]
    assert rig_depth(flat, list(s["K"]), list(s["cam_to_world"]), [None, None]) == {}
    out = Reconstructor(num_threads=1)(flat, K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
    assert np.isfinite(out["depth"]).all() and out["rig_points"] == {}


def test_camera_only_depth_takes_its_scale_from_the_baseline():
    """The point of the module: with K and poses but no depth, the median scale error over
    held-out head+wrist, ring and wrist rigs drops below 10 % (it is ~20 % without)."""
    on, off = Reconstructor(num_threads=1), Reconstructor(num_threads=1, triangulate=False)
    err_on, err_off, found = [], [], 0
    for i in (9, 11, 12, 14, 16, 25, 27, 29):     # non-stereo rigs, 37-110 deg apart
        s = _scene(i)
        args = (list(s["rgb"]),)
        kw = dict(K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
        o = on(*args, **kw)
        found += bool(o["rig_points"])             # scene 14 has too few verified matches
        assert not o["given"]["depth"].any()       # triangulated depth is not reported as given
        err_on.append(ev.scale_error(o["depth"], s["depth"])[0])
        err_off.append(ev.scale_error(off(*args, **kw)["depth"], s["depth"])[0])
    assert found >= 6
    assert np.median(err_on) < 0.10, err_on
    assert np.median(err_on) < 0.5 * np.median(err_off), (err_on, err_off)


def _aligned_delta(d, gt):
    k = np.median(gt.reshape(len(gt), -1) / d.reshape(len(d), -1), 1)[:, None, None]
    r = np.maximum(k * d / gt, gt / (k * d))
    return float((r < 1.25).mean())


def test_image_only_views_posed_by_matching_get_triangulated_structure():
    """From images alone, the views posed by feature matching are triangulated with those poses
    and the network runs again with that depth: the depth's shape (after the median scale
    alignment image-only output needs) gets better, and nothing is reported as given. (Without
    the shape prior, which takes the views' shape far from the samples whichever way.)"""
    on, off = Reconstructor(num_threads=1, mono=False), Reconstructor(num_threads=1, triangulate=False, mono=False)
    gain = []
    for i in (1, 3, 5, 27):                      # stereo, head+wrist, stereo, head+wrist
        s = _scene(i)
        o = on(list(s["rgb"]))
        assert o["pose_matches"] and len(o["rig_points"]) == 2, (s["rig"], o["pose_matches"], o["rig_points"])
        assert not o["given"]["depth"].any() and not o["given"]["pose"].any()
        first = off(list(s["rgb"]))["depth"]
        # images carry no scale: the second pass keeps the first pass's (the network's) guess
        assert abs(np.median(o["depth"]) / np.median(first) - 1) < 1e-3
        gain.append(_aligned_delta(o["depth"], s["depth"]) - _aligned_delta(first, s["depth"]))
    assert np.mean(gain) > 0.1, gain


def test_far_from_sparse_samples_the_monocular_shape_takes_their_scale():
    """Sparse samples on the left third of a view. Near them the output is the pass that was
    given them; far from them it is the monocular depth's shape times the samples' median
    scale. The monocular depth's scale drifts, as the network's guess away from the rig's
    samples does; where the samples reach, the pass stands, and nothing jumps between."""
    gt = ev.heldout_scene(3)["depth"][0].astype(np.float32)          # (240, 320) metres
    h, w = gt.shape
    _, xx = np.mgrid[0:h, 0:w]
    drift = np.exp(0.3 * xx / w).astype(np.float32)                   # up to 35 % off, smoothly
    mono = 3.0 * gt * drift                                           # wrong unit, drifting scale
    rng = np.random.default_rng(0)
    samples = np.zeros((h, w), bool)
    samples[rng.integers(0, h, 300), rng.integers(0, w // 3, 300)] = True
    full = np.where(samples, gt, np.median(gt[samples])).astype(np.float32)   # a crude prior
    out = monocular_away_from_samples(mono, full, samples)
    d = cv2.distanceTransform((~samples).astype(np.uint8), cv2.DIST_L2, 3)   # px to the nearest sample
    near = d < TUNING.samples_reach[0] * w - 1
    assert near.mean() > 0.2
    np.testing.assert_allclose(out[near], full[near], rtol=1e-5)
    np.testing.assert_allclose(out[samples], full[samples], rtol=1e-6)     # the samples are kept
    # the right third, far from every sample: mono's shape (drift included) at one scale, the
    # samples' median ratio (about 1/3, over the drift where they are)
    far = (xx > 2 * w // 3) & (d > TUNING.samples_reach[1] * w + 1)
    assert far.mean() > 0.2
    k = out[far] / mono[far]
    assert k.std() / k.mean() < 0.01
    assert abs(k.mean() * 3.0 - 1 / np.median(drift[samples])) < 0.03
    assert np.isfinite(out).all() and (out > 0).all()
    # lengths scale with the samples
    np.testing.assert_allclose(monocular_away_from_samples(mono, 2.0 * full, samples), 2.0 * out, rtol=1e-5)


def test_image_only_views_with_sparse_rig_samples_keep_the_prior_shape_whole():
    """Across a wide baseline, from images alone, the views' rig samples are sparse and rest on
    matched poses: each view keeps the shape prior's shape whole (what it is without the rig),
    at the samples' median scale, then all rescaled to the first pass's median depth."""
    on, off = Reconstructor(num_threads=1), Reconstructor(num_threads=1, triangulate=False)
    s = _scene(3)                                                      # head+wrist
    o = on(list(s["rgb"]))
    prior = off(list(s["rgb"]))["depth"]                               # the prior's shape whole
    assert all(0 < n < 0.1 * 320 * 240 for n in o["rig_points"].values()) and len(o["rig_points"]) == 2
    for v in range(2):
        r = o["depth"][v] / prior[v]
        assert r.std() / r.mean() < 1e-5
    mono = np.linspace(1.0, 2.0, 12, dtype=np.float32).reshape(3, 4)
    samples = np.zeros((3, 4), bool)
    samples[0, :3] = True
    full = mono * np.float32([[2.0, 3.0, 5.0, 9.0]])                  # sample ratios 2, 3, 5
    np.testing.assert_allclose(composition.prior_at_sample_scale(mono, full, samples), 3.0 * mono, rtol=1e-6)


def test_image_only_views_with_sparse_rig_samples_take_the_first_pass_shape_far_from_them(monkeypatch):
    """Without the shape prior: across a wide baseline, from images alone, each view's output
    is `monocular_away_from_samples` of the first pass (the network without rig depth) and the
    second, rescaled to the first pass's median depth as before."""
    calls = []

    def spy(mono, full, samples, dist=None):
        out = monocular_away_from_samples(mono, full, samples, dist)
        calls.append((mono, samples.mean(), out))
        return out

    monkeypatch.setattr(reconstructor, "monocular_away_from_samples", spy)
    on, off = Reconstructor(num_threads=1, mono=False), Reconstructor(num_threads=1, triangulate=False, mono=False)
    s = _scene(3)                                                      # head+wrist
    assert s["rig"] == "head+wrist"
    o = on(list(s["rgb"]))
    first = off(list(s["rgb"]))["depth"]
    assert len(calls) == 2 and all(0 < f < 0.1 for _, f, _ in calls), [f for _, f, _ in calls]
    for v, (mono, _, out) in enumerate(calls):
        # (the first pass in the unit the passes run in, and the output rescaled: one factor each)
        for r in (mono / first[v], o["depth"][v] / out):
            assert r.std() / r.mean() < 1e-5
    assert abs(np.median(o["depth"]) / np.median(first) - 1) < 1e-3


def test_sensor_noise_is_told_from_texture():
    """The noise estimate reads what the colour channels do not share: heavy clean texture
    stays near 0, noise of std 2 per channel reads about 2, a grey image 0."""
    clean, noisy = [], []
    for i in range(8):
        clean += [tri.sensor_noise(x) for x in ev.heldout_scene(i)["rgb"]]
        noisy += [tri.sensor_noise(x) for x in ev.heldout_scene(i, rgb_noise=2.0)["rgb"]]
    assert max(clean) < 0.7, clean
    assert 1.8 < min(noisy) and max(noisy) < 2.6, noisy
    grey = np.repeat(ev.heldout_scene(0, rgb_noise=2.0)["rgb"][0][..., :1], 3, axis=2)
    assert tri.sensor_noise(grey) < 0.1


def test_only_noisy_views_are_smoothed_for_matching():
    s, n = ev.heldout_scene(3), ev.heldout_scene(3, rgb_noise=2.0)
    plain = tri.grey_image(s["rgb"][0], denoise=False)[0]
    np.testing.assert_array_equal(tri.grey_image(s["rgb"][0])[0], plain)
    noisy, smoothed = (tri.grey_image(n["rgb"][0], denoise=d)[0].astype(float) for d in (False, True))
    # the second difference, which noise dominates, falls by more than half
    lap = lambda g: np.abs(np.diff(g, 2, axis=1)).mean()     # noqa: E731
    assert lap(smoothed) < 0.5 * lap(noisy)
    assert abs(smoothed.mean() - noisy.mean()) < 0.5


def test_composed_views_publish_the_accuracy_measured_for_the_composition():
    """The network reads the rig's sparse samples as given depth and is sure of its depth
    everywhere; where the shape prior composed a view, the published confidence is the
    accuracy measured for the composition, falling with the distance to the nearest sample.
    A user who keeps the more confident half of the pixels keeps the better depth."""
    h, w = 240, 320
    samples = np.zeros((h, w), bool)
    samples[120, 20] = True
    c = confidence.composed_confidence(samples)
    acc = 1 - 1 / c                                         # the confidence head's terms
    assert acc[120, 20] == pytest.approx(TUNING.sample_accuracy[0][1], abs=1e-6)
    row = acc[120, 20:]
    assert (np.diff(row) <= 1e-6).all() and row[-1] < 0.35  # falls along the row, away from it
    none = confidence.composed_confidence(np.zeros((h, w), bool))
    np.testing.assert_allclose(1 - 1 / none, TUNING.prior_accuracy, rtol=1e-5)

    s = _scene(3)                                            # head+wrist: sparse rig samples
    calls = []
    orig = reconstructor.monocular_away_from_samples

    def spy(mono, full, smp, dist=None):
        calls.append(smp.copy())
        return orig(mono, full, smp, dist)

    rec = Reconstructor(num_threads=1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(reconstructor, "monocular_away_from_samples", spy)
        o = rec(list(s["rgb"]), K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
    assert len(calls) == 2
    for v in range(2):
        np.testing.assert_allclose(o["confidence"][v], confidence.composed_confidence(calls[v]), rtol=1e-6)
    gt = s["depth"].astype(np.float64)
    half = ev.confident_half(o["confidence"])
    kept, dropped = (ev.depth_metrics(o["depth"], gt, m) for m in (half, ~half))
    assert kept["absrel"] < dropped["absrel"] / 3, (kept, dropped)      # 0.017 against 0.111
    assert kept["d1.25"] > dropped["d1.25"], (kept, dropped)
