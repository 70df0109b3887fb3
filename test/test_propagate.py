"""magp_ros.engine.rig.propagate: quasi-dense growth from a wide-baseline pair's verified samples.
Checked against the synthetic ground truth: grown cells lie on the surface, they scale with
the baseline, flat images grow nothing, and rig_depth gives head + wrist views more metric
samples with it than without."""

import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.engine.rig import propagate as pg
from magp_ros.engine.rig import triangulate as tri
from magp_ros.engine.rig.depth import rig_depth


def _seeds(s):
    """View 0's triangulated, checked samples against view 1, and both grey images."""
    K, T = list(s["K"]), list(s["cam_to_world"])
    cache = {}
    uv, z = tri.metric_evidence(list(s["rgb"]), K, T, [None, None], [0], cache)[0]
    keep = tri.neighbour_consistent(uv, z)
    (g0, f0), (g1, f1) = cache["greys"][0], cache["greys"][1]
    return uv[keep], z[keep], g0, g1, tri._scaled_K(K[0], f0), tri._scaled_K(K[1], f1)


def _rel_err(uv, z, gt):
    r = np.clip(np.round(uv[:, 1]).astype(int), 0, gt.shape[0] - 1)
    c = np.clip(np.round(uv[:, 0]).astype(int), 0, gt.shape[1] - 1)
    return np.abs(z / gt[r, c] - 1)


@pytest.mark.parametrize("i", [3, 9, 16])       # held-out head+wrist, head+wrist, ring
def test_grown_cells_lie_on_the_surface_and_outnumber_the_seeds(i):
    s = ev.heldout_scene(i)
    uv, z, g0, g1, K0, K1 = _seeds(s)
    T0, T1 = s["cam_to_world"]
    guv, gz = pg.grow(g0, g1, K0, K1, T0, T1, uv, z)        # (320x240: grey pixels are input pixels)
    assert s["rig"] in ("head+wrist", "ring")
    assert len(gz) >= 100, (len(gz), len(z))
    e = _rel_err(guv, gz, s["depth"][0])
    assert np.median(e) < 0.01 and np.mean(e < 0.05) > 0.95, (np.median(e), np.mean(e < 0.05))


def test_growth_scales_with_the_baseline():
    s = ev.heldout_scene(9)
    uv, z, g0, g1, K0, K1 = _seeds(s)
    T0, T1 = s["cam_to_world"].copy()
    a, b = pg.grow(g0, g1, K0, K1, T0, T1, uv, z)
    T0[:3, 3] *= 3.0
    T1[:3, 3] *= 3.0
    a3, b3 = pg.grow(g0, g1, K0, K1, T0, T1, uv, 3.0 * z)
    np.testing.assert_array_equal(a3, a)
    np.testing.assert_allclose(b3, 3.0 * b, rtol=1e-6)


def test_flat_images_grow_nothing():
    s = ev.heldout_scene(9)
    uv, z, _, _, K0, K1 = _seeds(s)
    flat = np.full((240, 320), 128.0, np.float32)
    guv, gz = pg.grow(flat, flat, K0, K1, *s["cam_to_world"], uv, z)
    assert len(gz) == 0


def test_rig_depth_of_a_wide_baseline_rig_has_more_metric_samples_with_growth(monkeypatch):
    """Held-out head+wrist and ring scenes: both views gain many samples (each also the
    cells grown in the other, carried through the poses) and they stay about as metric as the
    triangulated ones (scene 9's 1-2 % of wrong samples grow too: 3-4 % after)."""
    for i in (3, 9, 16):
        s = ev.heldout_scene(i)
        K, T = list(s["K"]), list(s["cam_to_world"])
        after = rig_depth(list(s["rgb"]), K, T, [None, None])
        with monkeypatch.context() as m:
            m.setattr(pg, "densify", lambda images, K, T, evidence, pairs, greys: evidence)
            before = rig_depth(list(s["rgb"]), K, T, [None, None])
        for v in (0, 1):
            assert after[v][1] >= 5 * before[v][1], (i, v, before[v][1], after[v][1])
            e0, e1 = (np.abs(r[v][0] / s["depth"][v] - 1) for r in (before, after))
            e0, e1 = e0[np.isfinite(e0)], e1[np.isfinite(e1)]
            assert np.median(e1) < 0.01, (i, v, np.median(e1))
            assert np.mean(e1 < 0.05) > np.mean(e0 < 0.05) - 0.06, (i, v, np.mean(e0 < 0.05), np.mean(e1 < 0.05))
            assert np.mean(e1 > 0.25) < 0.05, (i, v, np.mean(e1 > 0.25))


def test_stereo_pairs_and_depth_cameras_are_not_grown_against():
    from magp_ros.engine.rig.depth import growth_pairs

    stereo = ev.heldout_scene(1)                       # a stereo pair: semi-global matching's
    assert stereo["rig"] == "stereo"
    T = list(stereo["cam_to_world"])
    assert growth_pairs(T, [None, None], [0, 1], [0, 1]) == []
    hw = ev.heldout_scene(9)
    T = list(hw["cam_to_world"])
    assert growth_pairs(T, [None, None], [0, 1], [0, 1]) == [(0, 1), (1, 0)]
    # a posed depth camera is carried in whole; a view with sparse depth is still a partner
    assert growth_pairs(T, [None, hw["depth"][1]], [0], [0, 1]) == []
    sparse = np.full((240, 320), np.nan, np.float32)
    sparse[::20, ::20] = 1.0
    assert growth_pairs(T, [None, sparse], [0], [0, 1]) == [(0, 1)]
    # three views: each is grown against the one whose optical axis is nearest its own
    rig = ev.heldout_scene(ev.RIG_INDEX_BASE + 1, 3)
    T = list(rig["cam_to_world"])
    pairs = growth_pairs(T, [None] * 3, [0, 1, 2], [0, 1, 2])
    assert [i for i, _ in pairs] == [0, 1, 2]
    for i, j in pairs:
        others = [k for k in range(3) if k != i]
        assert j == max(others, key=lambda k: float(np.dot(T[i][:3, 2], T[k][:3, 2])))
