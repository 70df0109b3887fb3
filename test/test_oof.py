"""Out-of-family scene generator (magp_ros.training.oof): determinism, multi-view depth
consistency, rig ranges, sensor effects, metric scale, seed ranges; and the real
Middlebury pair loader (skipped without scikit-image)."""

import numpy as np
import pytest

from magp_ros.training import oof
from magp_ros.training.oof import (KINDS, OOF_SEED_BASE, RIGS, SPLITS, generate,
                                   sample_cameras, scenes)

# One scene per kind, each kind on a different rig: every kind and every rig appears.
CASES = [(OOF_SEED_BASE + i, kind, RIGS[i]) for i, kind in enumerate(KINDS)]


@pytest.fixture(scope='module')
def rendered():
    return {c: generate(*c) for c in CASES}


def reproject(s, i, j):
    """Relative z disagreement |z_i->j - depth_j| / depth_j for the pixels of view i that land
    inside view j (nearest pixel) on a finite depth."""
    d = s['depth'][i].astype(np.float64)
    h, w = d.shape
    v, u = np.mgrid[0:h, 0:w]
    ok = np.isfinite(d)
    pix = np.stack([u[ok], v[ok], np.ones(ok.sum())], 0)
    p = np.linalg.inv(s['K'][i]) @ pix * d[ok]
    pw = s['cam_to_world'][i][:3, :3] @ p + s['cam_to_world'][i][:3, 3:]
    Tj = np.linalg.inv(s['cam_to_world'][j])
    pj = Tj[:3, :3] @ pw + Tj[:3, 3:]
    z = pj[2]
    front = z > 1e-3
    uv = (s['K'][j] @ pj)[:2, front] / z[front]
    uj, vj = np.round(uv).astype(int)
    inside = (uj >= 0) & (uj < w) & (vj >= 0) & (vj < h)
    dj = s['depth'][j][vj[inside], uj[inside]].astype(np.float64)
    zj = z[front][inside]
    fin = np.isfinite(dj)
    return np.abs(zj[fin] - dj[fin]) / dj[fin]


def test_seed_ranges_disjoint_from_training_and_in_family():
    assert OOF_SEED_BASE == 3 * 2 ** 32
    lo = min(SPLITS.values())
    hi = max(SPLITS.values()) + 2 ** 31
    assert lo >= 2 ** 33 + 2 ** 31  # above training [0, 2**31) and 2**32 + i, 2**33 + i
    assert hi <= 4 * 2 ** 32
    with pytest.raises(ValueError):
        next(scenes('train'))


def test_determinism():
    a = generate(OOF_SEED_BASE + 11, effects=True, height=96, width=128)
    b = generate(OOF_SEED_BASE + 11, effects=True, height=96, width=128)
    for key in ('images', 'K', 'cam_to_world', 'depth'):
        np.testing.assert_array_equal(a[key], b[key])
    for key in ('kind', 'rig', 'baseline_over_depth', 'axis_angle_deg', 'effects'):
        assert a[key] == b[key]
    c = generate(OOF_SEED_BASE + 12, kind=a['kind'], rig=a['rig'], effects=True, height=96,
                 width=128)
    assert not np.array_equal(a['depth'], c['depth'])


@pytest.mark.parametrize('case', CASES, ids=[f'{k}-{r}' for _, k, r in CASES])
def test_format_and_conventions(rendered, case):
    s = rendered[case]
    v = len(s['K'])
    assert s['images'].shape == (v, 192, 256, 3) and s['images'].dtype == np.uint8
    assert s['depth'].shape == (v, 192, 256) and s['depth'].dtype == np.float32
    assert s['K'].dtype == np.float64 and s['cam_to_world'].dtype == np.float64
    assert s['K'].shape == (v, 3, 3) and s['cam_to_world'].shape == (v, 4, 4)
    np.testing.assert_allclose(s['K'][:, 2], [[0, 0, 1]] * v)
    R = s['cam_to_world'][:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_allclose(s['cam_to_world'][:, 3], [[0, 0, 0, 1]] * v)
    assert s['kind'] == case[1] and s['rig'] == case[2] and s['n_views'] == v
    assert v == (len(s['K']) if case[2] == 'ring' else 2) and v >= 2


@pytest.mark.parametrize('case', CASES, ids=[f'{k}-{r}' for _, k, r in CASES])
def test_depth_consistent_across_views(rendered, case):
    s = rendered[case]
    for j in range(1, len(s['K'])):
        rel = reproject(s, 0, j)
        assert rel.size > 2000, f'view 0 barely overlaps view {j}'
        assert np.median(rel) < 0.01, (j, np.median(rel))
        assert np.mean(rel < 0.03) > 0.5


def test_depth_consistency_detects_a_wrong_pose(rendered):
    s = dict(rendered[CASES[0]])
    T = s['cam_to_world'].copy()
    T[1, :3, 3] += 0.2 * T[1, :3, 0]  # 20 cm sideways
    s['cam_to_world'] = T
    assert np.median(reproject(s, 0, 1)) > 0.01


@pytest.mark.parametrize('case', CASES, ids=[f'{k}-{r}' for _, k, r in CASES])
def test_depths_are_metres(rendered, case):
    s = rendered[case]
    for d in s['depth']:
        fin = d[np.isfinite(d)]
        assert fin.size > 0.45 * d.size
        assert 0.3 <= np.median(fin) <= 10.0
        assert np.percentile(fin, 1) > 0.05 and np.percentile(fin, 99) < 60.0
    assert 0.2 < s['target_depth'] < 10.0


def test_effects_change_images_not_ground_truth(rendered):
    seed, kind, rig = CASES[1]
    noisy = rendered[CASES[1]]
    clean = generate(seed, kind, rig, effects=False)
    for key in ('K', 'cam_to_world', 'depth'):
        np.testing.assert_array_equal(noisy[key], clean[key])
    assert clean['effects'] == [[]] * len(clean['K'])
    for a, b, fx in zip(noisy['images'], clean['images'], noisy['effects']):
        assert fx and set(fx) <= set(oof.effects.EFFECTS)
        assert np.abs(a.astype(int) - b.astype(int)).mean() > 0.3, fx


def test_effects_each_alter_an_image():
    img = generate(OOF_SEED_BASE + 3, 'facade', 'stereo', effects=False)['images'][0]
    for name in oof.effects.EFFECTS:
        out, chosen = oof.effects.apply(img, np.random.default_rng(0), only=[name])
        assert chosen == [name]
        assert out.shape == img.shape and out.dtype == np.uint8
        assert np.abs(out.astype(int) - img.astype(int)).mean() > 0.2, name


def test_pair_rig_covers_baseline_and_angle_ranges():
    ratios, angles = [], []
    for i in range(48):
        _, K, T, m = sample_cameras(OOF_SEED_BASE + 1000 + i, KINDS[i % 4], 'pair')
        ratios.append(m['baseline_over_depth'])
        angles.append(m['axis_angle_deg'])
        assert len(K) == 2
    ratios, angles = np.array(ratios), np.array(angles)
    assert ratios.min() >= 0.09 and ratios.max() <= 3.3
    assert ratios.min() < 0.15 and ratios.max() > 2.0
    assert np.mean(ratios > 1.0) > 0.15
    assert angles.max() <= 62.0 and angles.max() > 45.0 and angles.min() < 5.0


def test_stereo_rig_is_rectified_and_other_rigs_have_their_shape():
    for i in range(8):
        _, K, T, m = sample_cameras(OOF_SEED_BASE + 2000 + i, KINDS[i % 4], 'stereo')
        np.testing.assert_array_equal(K[0], K[1])
        np.testing.assert_allclose(T[0, :3, :3], T[1, :3, :3], atol=1e-12)
        off = T[0, :3, :3].T @ (T[1, :3, 3] - T[0, :3, 3])  # right camera along left's +x
        assert 0.05 <= off[0] <= 0.35 and np.allclose(off[1:], 0, atol=1e-9)
        _, K, T, m = sample_cameras(OOF_SEED_BASE + 2000 + i, KINDS[i % 4], 'ring')
        assert len(K) in (3, 4)
        _, K, T, m = sample_cameras(OOF_SEED_BASE + 2000 + i, KINDS[i % 4], 'head+wrist')
        assert K[1, 0, 0] < K[0, 0, 0] * 1.2  # the wrist camera is the wide one, or near it


def test_scenes_is_a_fixed_balanced_list():
    got = [(s['seed'], s['kind'], s['rig']) for s in scenes('test', n=5, height=48, width=64)]
    assert [g[0] for g in got] == [OOF_SEED_BASE + i for i in range(5)]
    assert [g[1] for g in got] == list(KINDS) + [KINDS[0]]
    assert [g[2] for g in got] == [RIGS[0]] * 4 + [RIGS[1]]


def test_real_middlebury_pair():
    pytest.importorskip('skimage', reason='scikit-image not installed (requirements-eval.txt); '
                                          'it ships the Middlebury Motorcycle pair')
    from magp_ros.training.oof.real import middlebury_motorcycle
    s = middlebury_motorcycle()
    assert s['images'].shape == (2, 500, 741, 3) and s['images'].dtype == np.uint8
    d0 = s['depth'][0]
    fin = np.isfinite(d0)
    assert fin.mean() > 0.8 and 1.0 < np.median(d0[fin]) < 6.0
    # the right view's depth is the left's warped: it agrees where both are known
    rel = reproject(s, 0, 1)
    assert np.median(rel) < 0.01
    # gt depth + calibration warp the right image onto the left better than no disparity
    L, Rr = (s['images'][k].astype(np.float64).mean(-1) for k in (0, 1))
    h, w = d0.shape
    v, u = np.mgrid[0:h, 0:w]
    K0, K1 = s['K']
    base = s['cam_to_world'][1][0, 3]
    ur = (u - K0[0, 2]) * K1[0, 0] / K0[0, 0] + K1[0, 2] - K1[0, 0] * base / d0
    ok = fin & (ur >= 0) & (ur <= w - 1)
    warped = Rr[v[ok], np.round(ur[ok]).astype(int)]
    assert np.abs(L[ok] - warped).mean() < 0.6 * np.abs(L[ok] - Rr[ok]).mean()
    s2 = middlebury_motorcycle(size=(192, 256))
    assert s2['images'].shape == (2, 192, 256, 3) and s2['depth'].shape == (2, 192, 256)


def test_depth_patterns_measure_only_where_a_sensor_would():
    from magp_ros.training.oof.depth_patterns import PATTERNS, apply

    s = generate(OOF_SEED_BASE + 3, kind='kitchen', rig='pair', effects=False)
    gt, rgb = s['depth'][0], s['images'][0]
    valid = np.isfinite(gt) & (gt > 0)
    for p in PATTERNS:
        d = apply(p, gt, rgb, np.random.default_rng(0))
        have = np.isfinite(d)
        assert have.any() and (have <= valid).all(), p              # never where nothing is
        assert have.mean() < valid.mean(), p                          # always fewer than all
        rel = np.abs(d[have] / gt[have] - 1)
        assert np.median(rel) < 0.01, p                              # measurements, not guesses
    rnd = apply('random', gt, rgb, np.random.default_rng(1))
    assert 0.005 < np.isfinite(rnd).sum() / valid.sum() < 0.06
    np.testing.assert_array_equal(rnd[np.isfinite(rnd)], gt[np.isfinite(rnd)])     # exact samples
    lines = apply('scanlines', gt, rgb, np.random.default_rng(2))
    assert 0 < np.isfinite(lines).sum() <= 16 * len(range(0, gt.shape[1], 4))     # 16 rings, every 4th column
    with pytest.raises(ValueError):
        apply('lidar', gt, rgb, np.random.default_rng(0))
